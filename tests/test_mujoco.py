"""MuJoCo's images (a renderer spherevs did not write) measured by spherevs, and in the loop.

The truth is the pose given to MuJoCo (s = O / R, the marks' directions from the target's geometry),
independent of both the renderer and the measurement. Skipped when mujoco or an offscreen OpenGL
(EGL, OSMesa) is missing.
"""
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")

from spherevs.cameras import FisheyeCamera, PerspectiveCamera, UnifiedCamera  # noqa: E402
from spherevs.imaging import measure  # noqa: E402
from spherevs.imaging.measure import MeasureOptions  # noqa: E402
from spherevs.imaging.mujoco_render import MujocoRoom, MujocoScene, mujoco_available, render_mujoco  # noqa: E402
from spherevs.imaging.render import RenderOptions  # noqa: E402
from spherevs.targets import CCTarget, Ellipsoid, SpecialSphere  # noqa: E402

_OK, _WHY = mujoco_available()
pytestmark = pytest.mark.skipif(not _OK, reason=f"no MuJoCo offscreen rendering: {_WHY}")

CAM = PerspectiveCamera(800.0, 800.0, 320.0, 240.0, 640, 480)
# px != py and an off-centre principal point (MuJoCo's focalpixel / principalpixel)
CAM_OFF = PerspectiveCamera(700.0, 760.0, 301.3, 262.7, 640, 480)
R = 0.02
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "mujoco_fig7.toml"


def _pose(t, rx=0.0, ry=0.0):
    cx, sx, cy, sy = math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry)
    M = np.eye(4)
    M[:3, :3] = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]]) @ np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    M[:3, 3] = t
    return M


_SCENES = {}


def _scene(camera, target=R, room=("uniform", False, 3), options=None):
    key = (camera, repr(target), room, options)
    if key not in _SCENES:
        _SCENES.clear()
        _SCENES[key] = MujocoScene(camera, target, options or RenderOptions(),
                                   MujocoRoom(room[0], shadows=room[1], supersample=room[2]))
    return _SCENES[key]


# ball images from 40 px (0.8 m) to 200 px (0.16 m) across, on and off the axis
POSES = [(0.0, 0.0, 0.8), (0.1, 0.08, 0.8), (-0.05, 0.03, 0.45), (0.06, -0.05, 0.3), (0.01, 0.012, 0.16)]


@pytest.mark.parametrize("camera", [CAM, CAM_OFF], ids=["centred", "off_centre"])
def test_s_from_mujoco_images_within_1e3(camera):
    sc = _scene(camera)
    errs = []
    for t in POSES:
        M = _pose(t, 0.2, -0.1)                                 # the ball's rotation does not matter
        m = measure(sc.render(M), camera)
        assert m.ok, (t, m.reason)
        s_true = M[:3, 3] / R
        errs.append(np.linalg.norm(m.s - s_true) / np.linalg.norm(s_true))
    # measured (supersample 3 below 64 px across, 2 above): at most 7.7e-4 (40 px across, off the
    # axis), 3e-4 to 5e-4 elsewhere
    ks = [sc.supersample_at(_pose(t)) for t in POSES]
    assert ks[:2] == [3, 3] and ks[-2:] == [2, 2]                # 40 px across: 3; 106 px and more: 2
    assert max(errs) <= 1e-3, errs


def test_larger_ball_images_use_a_smaller_viewport_of_the_same_frustum():
    """A frame rendered with k = 2 in the k = 3 buffer is the frame of a scene built with k = 2
    (within one grey level), and the BGRA read-back is MuJoCo's own mjr_readPixels."""
    import mujoco
    a = _scene(CAM, room=("uniform", False, 3))
    M = _pose((0.03, -0.02, 0.35), 0.2, -0.1)                    # 91 px across
    assert a.supersample_at(M) == 2
    img = a.render(M)
    rgb = np.empty((2 * 480, 2 * 640, 3), np.uint8)
    mujoco.mjr_readPixels(rgb, None, a._rect, a._con)
    assert np.array_equal(a._read(), rgb)
    b = MujocoScene(CAM, R, RenderOptions(), MujocoRoom("uniform", shadows=False, supersample=2))
    try:
        assert np.abs(img.astype(int) - b.render(M)).max() <= 1
    finally:
        b.close()
    with pytest.raises(ValueError, match="supersample_large"):
        MujocoRoom(supersample_large=0).validate()


def test_rows_top_down_and_rgb_grey():
    sc_rgb = _scene(CAM, options=RenderOptions(rgb=True, colour=(0.9, 0.5, 0.2)), room=("uniform", False, 2))
    M = _pose((0.06, -0.06, 0.5))                               # up and to the right in the image
    rgb = sc_rgb.render(M)
    assert rgb.shape == (480, 640, 3) and rgb.dtype == np.uint8
    v, u = np.nonzero(rgb[..., 0] > 100)
    # the centre projects to u = 320 + 800 * 0.12 = 416, v = 240 - 96 = 144
    assert abs(u.mean() - 416) < 2 and abs(v.mean() - 144) < 2
    r, g, b = (rgb[v, u, i].astype(float).mean() for i in range(3))
    assert r > g > b                                            # orange
    sc = _scene(CAM, options=RenderOptions(colour=(0.9, 0.5, 0.2)), room=("uniform", False, 2))
    grey = sc.render(M)
    assert grey.shape == (480, 640)
    luma = rgb.astype(float) @ np.array([0.299, 0.587, 0.114])
    assert np.abs(grey - luma).max() <= 1.0


@pytest.mark.parametrize("kind", ["cc", "special"])
def test_mark_directions(kind):
    if kind == "cc":
        tg = CCTarget(0.03, marks=np.array([[0.0, 0.0, -0.03], [0.015, 0.0, -0.03]])).validate()
        on = (True, False)
    else:
        a = math.radians(40.0)
        tg = SpecialSphere(0.03, marks=np.array([[0.0, 0.0, -0.03],
                                                 [0.03 * math.sin(a), 0.0, -0.03 * math.cos(a)]])).validate()
        on = tuple(tg.on_surface)
    sc = _scene(CAM, tg)
    opt = MeasureOptions(marks=2, mark_on_surface=on)
    worst = 0.0
    for t, rx, ry in [((0.0, 0.0, 0.5), 0.1, -0.15), ((0.05, -0.03, 0.45), -0.2, 0.25), ((-0.04, 0.02, 0.6), 0.3, 0.1)]:
        M = _pose(t, rx, ry)
        m = measure(sc.render(M), CAM, None, opt)
        assert m.ok, (t, m.reason)
        P = (M[:3, :3] @ np.asarray(tg.marks, float).T).T + M[:3, 3]
        for j in range(2):
            d = P[j] / np.linalg.norm(P[j])
            worst = max(worst, math.degrees(math.acos(min(1.0, float(d @ m.marks[j].direction)))))
    assert worst < 0.1, worst


def test_refuses_what_mujoco_cannot_draw():
    M = _pose((0, 0, 0.5))
    with pytest.raises(ValueError, match="perspective"):
        render_mujoco(UnifiedCamera(300.0, 300.0, 320.0, 240.0, 640, 480, xi=0.8, phi=1.6), M, R)
    with pytest.raises(ValueError, match="perspective"):
        render_mujoco(FisheyeCamera(250.0, 250.0, 320.0, 240.0, 640, 480), M, R)
    with pytest.raises(ValueError, match="distortion"):
        render_mujoco(PerspectiveCamera(800.0, 800.0, 320.0, 240.0, 640, 480, k1=0.1), M, R)
    with pytest.raises(ValueError, match="ball targets"):
        render_mujoco(CAM, M, Ellipsoid(0.03, 0.02, 0.02))
    with pytest.raises(ValueError, match="mujoco.room"):
        MujocoRoom("jungle").validate()
    with pytest.raises(ValueError, match="shadow_lights"):
        MujocoRoom(shadow_lights=3).validate()
    with pytest.raises(ValueError, match="cMo"):
        render_mujoco(CAM, np.eye(3), R)


def _example_scenario(**control):
    """The example with its [images] table (``renderer`` passed after validation when this branch's
    scenario.py does not know the key yet)."""
    from spherevs.scenario import ScenarioError, scenario_from_dict
    d = tomllib.loads(EXAMPLE.read_text())
    d["control"].update(control)
    try:
        return scenario_from_dict(d)
    except ScenarioError as exc:
        if "renderer" not in str(exc):
            raise
    images = d.pop("images")
    d["images"] = {k: v for k, v in images.items() if k != "renderer"}
    sc = scenario_from_dict(d)
    return sc.replace(images_config={**sc.images_config, "renderer": images["renderer"]})


def test_loop_through_mujoco_images_starts_right():
    """The first frames of Fig 7 through MuJoCo images: measured s close to the truth, error falls."""
    from spherevs.simulation import Simulation
    sc = _example_scenario(iterations=3, gain=0.5, period=0.2)
    assert sc.images_config["renderer"] == "mujoco"
    r = Simulation(sc).run()
    assert r.status == "max_iterations"
    e = r.error_norm()
    assert e[-1] < 0.8 * e[0]
    # the s of the first frame, from MuJoCo's pixels, against the start pose: 1e-3 (textured room)
    s0 = sc.start_cMo[:3, 3] / R
    assert np.linalg.norm(r.e[0][:3] - (s0 - sc.goal_cMo[:3, 3] / R)) <= 3e-3 * np.linalg.norm(s0)


@pytest.mark.slow
def test_fig7_converges_through_mujoco_images():
    from spherevs.simulation import Simulation
    sc = _example_scenario(gain=0.5, period=0.2, iterations=200, stop_tolerance=0.01)
    r = Simulation(sc).run()
    assert r.status == "converged", r.summary()
    assert np.allclose(r.cMo[-1][:3, 3], sc.goal_cMo[:3, 3], atol=2e-3)


def test_report_setups_are_valid_and_measured():
    from spherevs.experiments.mujoco_loop import detection_along, fig7_mujoco, load, sixdof_mujoco
    sc7 = load(fig7_mujoco())
    assert sc7.images_config["renderer"] == "mujoco" and sc7.control.features == "s"
    sc6 = load(sixdof_mujoco())                     # the start passes the scenario's visibility checks
    assert sc6.target.kind == "cc" and sc6.control.features == "sn"
    poses = np.stack([sc6.start_cMo, sc6.goal_cMo])
    ok, total, worst, why = detection_along(sc6, poses, "textured", every=1)
    assert (ok, total, why) == (2, 2, {}) and worst < 2e-3


def test_the_ur5_carries_the_camera_in_the_mujoco_loop():
    """The UR5 row's set-up: the arm's first steps through MuJoCo images move the camera as the arm's
    forward kinematics say (pinocchio, the shipped URDF), and the error falls."""
    pytest.importorskip("pinocchio")
    from spherevs.experiments.mujoco_loop import run, sixdof_mujoco
    from spherevs.plants import ArmPlant
    d = sixdof_mujoco("uniform", arm=True)
    d["control"]["iterations"] = 3
    sc, r = run(d)
    assert sc.plant_config["kind"] == "arm" and r.status == "max_iterations", r.summary()
    e = r.error_norm()
    assert np.all(np.diff(e) < 0) and e[-1] < 0.95 * e[0]            # saturated at start: 7% in 3 steps
    # replay the twists on an independent ArmPlant: the camera poses of the run are wMc(q)^-1 wMo
    arm = ArmPlant.ur5(eMc=np.array(d["plant"]["eMc"], float), q0=np.array(d["plant"]["q0"], float))
    q = arm.initial_state
    wMo = arm.camera_pose(q) @ sc.start_cMo
    for k in range(3):
        q, st = arm.step(q, r.v[k], sc.control.period)
        assert st == "ok"
        assert np.allclose(np.linalg.inv(arm.camera_pose(q)) @ wMo, r.cMo[k + 1], atol=1e-9)


def test_report_row_has_the_claims_fields(tmp_path):
    """A MuJoCo row of the reproduction (cut to a few steps: the verdict says it did not converge)
    carries the claims-as-data fields."""
    import copy

    from spherevs.experiments import mujoco_loop
    d = copy.deepcopy(mujoco_loop.fig7_mujoco())
    d["control"]["iterations"] = 3
    attempts = mujoco_loop.run_in_rooms(d, ("cluttered", "textured"))
    assert [a[0] for a in attempts][-1] == "textured" and attempts[-1][2].status == "max_iterations"
    row = mujoco_loop._row("fig7_mujoco", "Fig 7", "s converges", attempts, tmp_path, False).public()
    for k in ("id", "section", "figure", "paper", "measured", "criterion", "verdict", "holds", "why", "figure_file"):
        assert k in row, k
    m = row["measured"]
    assert row["verdict"] == "not reproduced" and not row["holds"] and m["iterations"] == 3
    assert m["room"] == "textured" and "cluttered room: " in m["loops_lost"] and m["plant"] == "free-flying camera"
    assert m["detection_other_rooms"].startswith("cluttered room ")
    assert (tmp_path / row["figure_file"]).exists()


def test_six_dof_frame_before_a_box_edge_in_the_cluttered_room():
    """The six-DOF row's frame that lost a mark at k = 25 in the cluttered room: the CC target in
    front of a box's edge (dark above, lighter below), so the window's threshold merges the ball with
    the lighter part and the region route alone finds no ellipse. The limb fit's region, cut at the
    fitted limb, gives both marks; s within 1e-3 of the pose's and each mark's pixel within 0.5 px of
    the projection of the mark's true direction (the target's geometry)."""
    from spherevs.experiments.mujoco_loop import _render_options, load, sixdof_mujoco
    M = np.array([[0.991719001566913, 0.126038211936336, 0.024653418890996, -0.015761043047817],
                  [-0.119018415239578, 0.974095463191967, -0.192282722631773, -0.000565864430885],
                  [-0.048249754040649, 0.187756218860306, 0.981029848431890, 0.564543321141491],
                  [0.0, 0.0, 0.0, 1.0]])
    sc = load(sixdof_mujoco("cluttered"))
    ro, mo = _render_options(sc, "cluttered")
    img = render_mujoco(sc.camera, M, sc.target, ro)
    r = measure(img, sc.camera, None, mo)
    s = M[:3, 3] / sc.target.radius
    assert r.ok and np.linalg.norm(r.s - s) / np.linalg.norm(s) < 1e-3, (r.reason, r.message)
    assert len(r.marks) == 2
    P = np.asarray(sc.target.marks, float) @ M[:3, :3].T + M[:3, 3]      # the marks in the camera frame
    for mk, p in zip(r.marks, P):
        assert np.linalg.norm(mk.pixel - sc.camera.project(p / np.linalg.norm(p))) < 0.5


def test_mujoco_scene_set_detection():
    """MuJoCo's cluttered scenes (spherevs.imaging.scenes, one seed of each type: a matte ball whose
    limb is darker than the wall, shadows, objects touching or hiding it): never ``ok`` with an error
    above 1e-2 against the pose's s, and at least 3 of the 5 found, within 8e-3."""
    from spherevs.imaging.scenes import RAYCAST_TYPES, evaluate, make_scene
    tab = evaluate(make_scene(kind, 1, "mujoco") for kind in RAYCAST_TYPES)
    assert sum(row["bad_ok"] for row in tab.values()) == 0
    assert sum(row["ok"] for row in tab.values()) >= 3, {k: [r.reason for _, r in v["results"]] for k, v in tab.items()}
    assert all(row["max"] < 8e-3 for row in tab.values() if row["ok"])


# --------------------------------------------------------------------------------------------------
# the cluttered MuJoCo scenes of spherevs.imaging.scenes that the detector used to miss (issue 12 item 1)
def _mujoco_scene(kind, seed):
    from spherevs.imaging.scenes import make_scene
    return make_scene(kind, seed, "mujoco")


def _rel(a, b):
    return float(np.linalg.norm(np.asarray(a) - b) / np.linalg.norm(b))


@pytest.mark.parametrize("kind,seed", [("clutter", 0), ("clutter", 4), ("coloured", 3)])
def test_ball_joined_to_a_lit_wall_is_seeded_by_local_contrast(kind, seed):
    """The wall's light falloff is as bright as the ball in the global Otsu threshold (one blob of
    the ball and half the wall: the region route and the bright blobs' seeds fail) and shadow
    speckle breaks the ball's blob: the local-contrast (top-hat) and Hough seeds find it. ``s``
    within 2e-3 of the pose given to MuJoCo, the whole limb seen."""
    sc = _mujoco_scene(kind, seed)
    r = measure(sc.image, sc.camera, R, sc.options)
    assert r.ok, (r.reason, r.message)
    assert _rel(r.s, sc.s) < 2e-3 and r.occlusion == "clear" and r.limb_fraction > 0.85


def test_limb_fit_beside_a_striped_wall_is_kept():
    """A coloured ball before a wall striped by shadow aliasing: the edges of the stripes just outside
    the limb look like the limb of a dark-rimmed ball (``outer``); no limb lies there (the rising-edge
    search outside finds none), so the fit on the whole limb stands, within 2e-3 of the pose."""
    sc = _mujoco_scene("coloured", 7)
    r = measure(sc.image, sc.camera, R, sc.options)
    assert r.ok, (r.reason, r.message)
    assert _rel(r.s, sc.s) < 2e-3 and r.limb_fraction > 0.85


def test_speckled_ball_touching_a_cylinder():
    """A ball beside a lit cylinder, its limb points scattered by shadow speckle (rms about 0.4 px on
    the whole limb, no concentric edge outside it): found within 5e-3 of the pose."""
    sc = _mujoco_scene("touching", 1)
    r = measure(sc.image, sc.camera, R, sc.options)
    assert r.ok, (r.reason, r.message)
    assert _rel(r.s, sc.s) < 5e-3


def test_ball_whose_own_shadow_continues_its_dark_limb_is_not_ok_far_off():
    """A ball partly hidden by a bar, its dark side next to its own shadow on the wall: a limb fit
    that trades its dark side for the bar's edge is 3e-2 off, beside the fit on the limb; two fits
    of one ball are not two balls (the one with the smaller residuals): within 5e-3, partly occluded."""
    sc = _mujoco_scene("occluded", 7)
    r = measure(sc.image, sc.camera, R, sc.options)
    assert r.ok, (r.reason, r.message)
    assert _rel(r.s, sc.s) < 5e-3 and r.occlusion == "partly_occluded"


@pytest.mark.parametrize("seed,bound", [(2, 5e-3), (8, 7e-3), (9, 5e-3), (10, 5e-3)])
def test_ball_hidden_along_a_straight_edge(seed, bound):
    """A box in front hides 35-46 % of the limb along a straight edge: the occluder's texture and
    edge scatter the fits on the whole circle (2, 8, 10; 8: a one-pixel dark rim too, rms 0.4 px)
    and a cylinder's outline is a fit of the same size (9). The limb searched on the near side of
    the edge, and of two fits alike the one whose missing arc the edge explains: ``ok`` within 5e-3
    (7e-3), partly occluded, not clipped."""
    sc = _mujoco_scene("occluded", seed)
    r = measure(sc.image, sc.camera, R, sc.options)
    assert r.ok, (r.reason, r.message)
    assert _rel(r.s, sc.s) < bound and r.occlusion == "partly_occluded" and not r.clipped


@pytest.mark.parametrize("kind,seed", [("occluded", 0), ("occluded", 3), ("touching", 8)])
def test_speckled_ball_seeded_near_its_limb(kind, seed):
    """A ball partly hidden by a box in front (33 and 38 % of its limb) or before a wall striped by
    shadow aliasing: the seeds are some 0.1 r off and the wide RANSAC search around them prefers the
    speckle's and the stripes' edges; the RANSAC within 0.3 times the seed's cone angle finds the
    limb. ``s`` within 3e-3 of the pose; an occluded ball is ``partly_occluded`` with about the
    visible fraction of its limb used."""
    sc = _mujoco_scene(kind, seed)
    r = measure(sc.image, sc.camera, R, sc.options)
    assert r.ok, (r.reason, r.message)
    assert _rel(r.s, sc.s) < 3e-3
    if kind == "occluded":
        assert r.occlusion == "partly_occluded" and 0.5 < r.limb_fraction <= 1 - sc.hidden + 0.05
