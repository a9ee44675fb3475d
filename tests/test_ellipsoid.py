"""The non-spherical target of Fig 19 (an ellipsoid with two surface marks): validation, exact ray-cast
images (silhouette = the projected conic, marks at their pixels), and the loop from images with the
sphere model."""
import csv
import pathlib

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from helpers import PERSPECTIVE, pose
from spherevs.cameras import camera_from_config
from spherevs.cli import app
from spherevs.features import get_feature_set
from spherevs.geometry import exp_so3
from spherevs.imaging import RenderOptions, render, truth
from spherevs.measurement import visibility
from spherevs.scenario import ScenarioError, load_scenario, scenario_from_dict
from spherevs.simulation import Simulation
from spherevs.targets import Ellipsoid, default_ellipsoid_marks, target_from_config

runner = CliRunner()
AXES = (0.06, 0.065, 0.069)
EXAMPLE = pathlib.Path(__file__).parent.parent / "examples" / "fig19_balloon.toml"
UNIFIED = {"model": "unified", "xi": 0.8, "phi": 1.6, "px": 300.0, "py": 300.0, "u0": 320.0, "v0": 240.0,
           "width": 640, "height": 480}
FISHEYE = {"model": "fisheye", "px": 250.0, "py": 250.0, "u0": 320.0, "v0": 240.0, "width": 640,
           "height": 480, "k1": -0.02, "k2": 0.003}
B_LEVEL, F_LEVEL = round(0.12 * 255), round(0.92 * 255)     # default background and flat ball levels
FLAT = RenderOptions(ambient=1.0, mark_colour=((0.92, 0.92, 0.92),) * 2)   # flat shading, marks invisible


def _ellipsoid(axes=AXES):
    return Ellipsoid(tuple(axes), np.array(default_ellipsoid_marks(axes))).validate()


def _pose(seed, spread=0.6, depth=(0.45, 0.8), lateral=0.08):
    rng = np.random.default_rng(seed)
    M = np.eye(4)
    M[:3, :3] = exp_so3(rng.normal(size=3) * spread)
    M[:3, 3] = [rng.uniform(-lateral, lateral), rng.uniform(-lateral, lateral), rng.uniform(*depth)]
    return M


def _cone(M, axes):
    """Q with d^T Q d >= 0 for the rays d (camera frame) that meet the ellipsoid (its tangent cone)."""
    Rc, O = M[:3, :3], M[:3, 3]
    A = Rc @ np.diag(1.0 / np.square(axes)) @ Rc.T          # (X - O)^T A (X - O) = 1 on the surface
    return A @ np.outer(O, O) @ A - (O @ A @ O - 1.0) * A, A @ O


def _image_conic(cam, M, axes):
    """Area, centre and centred second moments (px) of the exact image ellipse (perspective camera)."""
    Q, _ = _cone(M, axes)
    Ki = np.linalg.inv(np.array([[cam.px, 0, cam.u0], [0, cam.py, cam.v0], [0, 0, 1.0]]))
    C = Ki.T @ Q @ Ki                                       # p^T C p = 0 on the image conic, p = (u, v, 1)
    A2, b, c = C[:2, :2], C[:2, 2], C[2, 2]
    pc = -np.linalg.solve(A2, b)
    M2 = A2 / (pc @ A2 @ pc - c)                            # (p - pc)^T M2 (p - pc) = 1
    assert np.all(np.linalg.eigvalsh(M2) > 0)
    return np.pi / np.sqrt(np.linalg.det(M2)), pc, np.linalg.inv(M2) / 4


# --------------------------------------------------------------------------------------------------
# the target and its configuration
def test_target_from_config_and_defaults():
    t = target_from_config({"kind": "ellipsoid", "semi_axes": list(AXES)})
    assert t.kind == "ellipsoid" and t.mark_names == ("P1", "P2") and t.on_surface == (True, True)
    assert t.radius == pytest.approx(np.mean(AXES)) and t.bounding_radius == pytest.approx(max(AXES))
    assert not t.analytic_image
    P1, P2 = t.marks
    np.testing.assert_allclose(P1, [0, 0, -AXES[2]])
    assert P2[0] == 0 and np.sum((P2 / AXES) ** 2) == pytest.approx(1, abs=1e-12)
    cosang = P1 @ P2 / np.linalg.norm(P1) / np.linalg.norm(P2)
    assert np.degrees(np.arccos(cosang)) == pytest.approx(40.0)
    marks = [[AXES[0], 0, 0], [0, -AXES[1], 0]]
    t2 = target_from_config({"kind": "ellipsoid", "semi_axes": list(AXES), "marks": marks})
    np.testing.assert_array_equal(t2.marks, marks)


@pytest.mark.parametrize("cfg,field", [
    ({"kind": "ellipsoid"}, "target.semi_axes"),
    ({"kind": "ellipsoid", "semi_axes": [0.06, 0.065]}, "target.semi_axes"),
    ({"kind": "ellipsoid", "semi_axes": 0.06}, "target.semi_axes"),
    ({"kind": "ellipsoid", "semi_axes": [0.06, -0.065, 0.069]}, "target.semi_axes"),
    ({"kind": "ellipsoid", "semi_axes": [0.06, True, 0.069]}, "target.semi_axes"),
    ({"kind": "ellipsoid", "semi_axes": [0.06, "a", 0.069]}, "target.semi_axes"),
    ({"kind": "ellipsoid", "semi_axes": [0.06, 0.065, float("inf")]}, "target.semi_axes"),
    ({"kind": "ellipsoid", "semi_axes": list(AXES), "radius": 0.065}, "target.radius"),
    ({"kind": "ellipsoid", "semi_axes": list(AXES), "colour": 1}, "target.colour"),
    ({"kind": "ellipsoid", "semi_axes": list(AXES), "marks": [[0, 0, -0.069]]}, "target.marks"),
    ({"kind": "ellipsoid", "semi_axes": list(AXES), "marks": [[0, 0, -0.069], [0, 0, -0.06]]}, "target.marks"),
    ({"kind": "ellipsoid", "semi_axes": list(AXES), "marks": [[0, 0, -0.069], [0, 0, -0.069]]}, "target.marks"),
    ({"kind": "ellipsoid", "semi_axes": list(AXES), "marks": "P1"}, "target.marks"),
    ({"kind": "sphere", "radius": 0.02, "semi_axes": list(AXES)}, "target.semi_axes"),
])
def test_bad_ellipsoid_config_names_the_field(cfg, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        target_from_config(cfg)


def test_marks_must_be_on_the_surface_to_1e6():
    P2 = np.array(default_ellipsoid_marks(AXES)[1])
    target_from_config({"kind": "ellipsoid", "semi_axes": list(AXES),
                        "marks": [[0, 0, -AXES[2]], (P2 * (1 + 5e-7)).tolist()]})
    with pytest.raises(ValueError, match=r"target\.marks: P2 .* not on the ellipsoid"):
        target_from_config({"kind": "ellipsoid", "semi_axes": list(AXES),
                            "marks": [[0, 0, -AXES[2]], (P2 * (1 + 5e-6)).tolist()]})


@pytest.mark.parametrize("name", ["sn", "st", "scc"])
def test_six_dof_sets_treat_the_ellipsoid_as_the_special_sphere(name):
    rng = np.random.default_rng(3)
    s = np.array([0.4, -0.3, 9.0]) + 0.1 * rng.normal(size=(4, 3))
    os_ = s / np.linalg.norm(s, axis=-1, keepdims=True)
    marks = os_[:, None, :] + 0.02 * rng.normal(size=(4, 2, 3))       # rays near the centre: valid roots
    marks /= np.linalg.norm(marks, axis=-1, keepdims=True)
    fe, fs = get_feature_set(name, "ellipsoid"), get_feature_set(name, "special")
    np.testing.assert_array_equal(fe.marks_valid(s, marks), fs.marks_valid(s, marks))
    ref_e, ref_s = fe.reference(s[:1], None, marks[:1]), fs.reference(s[:1], None, marks[:1])
    ve, vs = fe.value(s, None, marks, ref_e), fs.value(s, None, marks, ref_s)
    np.testing.assert_array_equal(ve, vs)
    Le = fe.interaction(ve, 0.065, fe.aux(s, marks))
    np.testing.assert_array_equal(Le, fs.interaction(vs, 0.065, fs.aux(s, marks)))
    with pytest.raises(ValueError, match=r"control\.features"):
        get_feature_set(name, "sphere")


# --------------------------------------------------------------------------------------------------
# rendering
@pytest.mark.parametrize("seed", range(4))
def test_silhouette_is_the_projected_conic(seed):
    """Flat shading, invisible marks: the coverage image has the exact conic's area, centre and second
    moments (box-filtered pixels sampled at their centres add 1/12 px^2 to n20 and n02)."""
    cam = camera_from_config(dict(PERSPECTIVE, py=780.0))
    M = _pose(seed)
    img = render(cam, M, _ellipsoid(), FLAT).astype(float)
    a = np.clip((img - B_LEVEL) / (F_LEVEL - B_LEVEL), 0, 1)
    v, u = np.mgrid[:cam.height, :cam.width]
    m00 = a.sum()
    gu, gv = (a * u).sum() / m00, (a * v).sum() / m00
    n20 = (a * (u - gu) ** 2).sum() / m00 - 1 / 12
    n02 = (a * (v - gv) ** 2).sum() / m00 - 1 / 12
    n11 = (a * (u - gu) * (v - gv)).sum() / m00
    area, pc, cov = _image_conic(cam, M, AXES)
    assert area > 5000
    assert abs(m00 / area - 1) < 1e-3
    assert np.hypot(gu - pc[0], gv - pc[1]) < 1e-2                       # px
    scale = np.trace(cov)
    assert np.max(np.abs(np.array([n20, n11, n02]) - cov.ravel()[[0, 1, 3]])) < 1e-3 * scale
    # not the sphere of the mean radius: the ellipsoid's conic is elongated
    ev = np.linalg.eigvalsh(cov)
    assert ev[1] / ev[0] > 1.05


@pytest.mark.parametrize("camera", [PERSPECTIVE, UNIFIED, FISHEYE])
def test_pixels_well_inside_and_outside_the_exact_silhouette(camera):
    cam = camera_from_config(camera)
    depth = (0.2, 0.3) if camera is not PERSPECTIVE else (0.5, 0.8)
    M = _pose(7, depth=depth, lateral=0.05)
    img = render(cam, M, _ellipsoid(), FLAT).astype(int)
    v, u = np.mgrid[:cam.height, :cam.width].astype(float)
    with np.errstate(all="ignore"):
        d = cam.lift(np.stack([u, v], -1))
    Q, AO = _cone(M, AXES)
    inside = (np.einsum("...i,ij,...j->...", d, Q, d) >= 0) & (d @ AO > 0)
    inside = inside.astype(np.uint8)
    k = np.ones((5, 5), np.uint8)
    deep_in = cv2.erode(inside, k).astype(bool)                       # 2 px or more inside
    deep_out = cv2.erode(1 - inside, k).astype(bool)
    assert deep_in.sum() > 2000 and (inside.sum() - deep_in.sum()) > 200
    assert np.all(img[deep_in] == F_LEVEL)
    valid = np.isfinite(d).all(-1)
    if camera is FISHEYE:                                             # pixels beyond the lens's field are black
        from spherevs.imaging.rays import tables
        valid &= tables(cam).valid
    assert np.all(img[deep_out & valid] == B_LEVEL)
    # the band in between is anti-aliased: intermediate levels
    band = inside.astype(bool) ^ deep_in
    assert np.mean((img[band] > B_LEVEL) & (img[band] < F_LEVEL)) > 0.2


def test_shading_uses_the_ellipsoid_normal():
    """Light at the camera: the level at a pixel is ``colour (ambient + (1 - ambient) n . (-d))`` with
    the ellipsoid's normal at the ray's hit point (not the sphere's)."""
    cam = camera_from_config(PERSPECTIVE)
    M = _pose(2, depth=(0.5, 0.6))
    tg = Ellipsoid(AXES, np.array([[0, 0, -AXES[2]], [0, 0, AXES[2]]])).validate()   # P2 hidden
    opt = RenderOptions(mark_colour=((0.92,) * 3,) * 2)
    img = render(cam, M, tg, opt).astype(float)
    Rc, O = M[:3, :3], M[:3, 3]
    A = Rc @ np.diag(1.0 / np.square(AXES)) @ Rc.T
    gu, gv = truth(cam, M, tg)["mark_pixels"][0]
    rng = np.random.default_rng(0)
    for du, dv in rng.uniform(-40, 40, (20, 2)):
        p = np.array([round(gu + du), round(gv + dv)])
        d = cam.lift(p.astype(float))
        a, b, c = d @ A @ d, d @ A @ O, O @ A @ O - 1                  # t^2 a - 2 t b + c = 0
        disc = b * b - a * c
        if disc < 0.05 * b * b:                                         # keep away from the limb
            continue
        t = (b - np.sqrt(disc)) / a
        n = A @ (t * d - O)
        level = 0.92 * 255 * (0.6 + 0.4 * max(0.0, -(n @ d) / np.linalg.norm(n)))
        assert abs(img[p[1], p[0]] - level) <= 0.6


def test_marks_are_dark_discs_at_their_pixels():
    cam = camera_from_config(PERSPECTIVE)
    tg = _ellipsoid()
    for seed in range(3):
        M = _pose(seed, spread=0.2, depth=(0.45, 0.6), lateral=0.04)
        img = render(cam, M, tg, RenderOptions(ambient=1.0)).astype(float)
        px = truth(cam, M, tg)["mark_pixels"]
        dark_level = round(0.06 * 255)
        inside = (img > 0.5 * (B_LEVEL + F_LEVEL)).astype(np.uint8)
        filled = np.zeros_like(inside)
        cnts, _ = cv2.findContours(inside, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(filled, cnts, -1, 1, -1)
        holes = filled.astype(bool) & (img < 0.5 * (dark_level + F_LEVEL))
        n, lab = cv2.connectedComponents(holes.astype(np.uint8))
        assert n == 3                                                 # two marks
        blobs = []
        for i in range(1, n):
            sel = lab == i
            near = cv2.dilate(sel.astype(np.uint8), np.ones((3, 3), np.uint8))
            w = np.clip((F_LEVEL - img) / (F_LEVEL - dark_level), 0, 1) * near
            yy, xx = np.nonzero(w)
            blobs.append((w.sum(), np.array([(w[yy, xx] * xx).sum(), (w[yy, xx] * yy).sum()]) / w.sum()))
        blobs.sort(key=lambda b: -b[0])                              # P1 (0.2 r) larger than P2 (0.1 r)
        assert blobs[0][0] > 2.5 * blobs[1][0]
        for j in range(2):
            assert np.linalg.norm(blobs[j][1] - px[j]) < 0.6          # the disc's centroid: its centre's image
            u, v = np.round(px[j]).astype(int)
            assert img[v, u] == dark_level


def test_options_distractors_noise_blur_rgb():
    cam = camera_from_config(PERSPECTIVE)
    M = _pose(1, spread=0.3)
    tg = _ellipsoid()
    from spherevs.imaging import Distractor
    base = render(cam, M, tg)
    assert base.dtype == np.uint8 and base.shape == (480, 640)
    rgb = render(cam, M, tg, RenderOptions(rgb=True, colour=(0.9, 0.3, 0.2)))
    assert rgb.shape == (480, 640, 3) and rgb[..., 0].max() > rgb[..., 2].max() + 50
    tex = render(cam, M, tg, RenderOptions(background="textured", noise_sigma=2.0, blur_sigma=0.8))
    assert tex.std() > 5 and not np.array_equal(tex, base)
    on_ray = M[:3, 3] * (0.3 / M[2, 3])                               # camera frame, on the ray to the centre
    front = Distractor(tuple((np.linalg.inv(M) @ np.append(on_ray, 1.0))[:3]), 0.01, (0.3, 0.3, 0.3))
    img = render(cam, M, tg, RenderOptions(distractors=(front,)))
    g = truth(cam, M, tg)["O"]
    u, v = np.round(cam.project(g)).astype(int)
    assert img[v, u] == round(0.3 * 255)                              # the nearer distractor hides it
    assert img[v, u] != base[v, u]


# --------------------------------------------------------------------------------------------------
# scenarios and the loop
def _scenario(start=None, images=None, **control):
    R = np.eye(4)
    R[:3, :3] = exp_so3(np.radians(15) * np.array([0.3, 1.0, 0.2]) / np.linalg.norm([0.3, 1.0, 0.2]))
    R[:3, 3] = [0.05, -0.04, 0.68]
    d = {"camera": dict(PERSPECTIVE), "target": {"kind": "ellipsoid", "semi_axes": list(AXES)},
         "control": {"features": "sn", "gain": 0.5, "radius_estimate": 0.065, "period": 0.04,
                     "iterations": 300, "h2": "lambda_min"},
         "start": {"cMo": R.tolist() if start is None else start}, "goal": {"cMo": pose(0, 0, 0.6)}}
    d["control"].update(control)
    if images is not None:
        d["images"] = images
    return d


def test_analytic_loop_refuses_the_ellipsoid():
    sc = scenario_from_dict(_scenario(iterations=5))       # loads: --images may still close it from images
    with pytest.raises(ScenarioError, match=r"target\.kind: 'ellipsoid'"):
        Simulation(sc).run()
    Simulation(sc.replace(images_config={"refine": 0}, control={"iterations": 2})).run()


def test_start_goal_checks_use_the_bounding_sphere_and_the_true_normals():
    cam = camera_from_config(PERSPECTIVE)
    r_mean, r_max = np.mean(AXES), max(AXES)
    y = next(y for y in np.arange(0.0, 0.2, 0.001)                     # the mean sphere fits, the bounding one not
             if visibility(cam, np.array([0, y, 0.3]), r_mean) == 0
             and visibility(cam, np.array([0, y, 0.3]), r_max) != 0)
    with pytest.raises(ScenarioError, match=r"start\.cMo: the sphere is not wholly inside the image"):
        scenario_from_dict(_scenario(start=pose(0, float(y), 0.3), images={}))
    flip = [[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 0.6], [0, 0, 0, 1]]   # P1 on the far side
    with pytest.raises(ScenarioError, match=r"start\.cMo: mark P1 is hidden"):
        scenario_from_dict(_scenario(start=flip, images={}))
    d = _scenario(images={})
    d["target"]["marks"] = [[0, 0, -AXES[2]], [0, AXES[1], 0]]          # P2 on the limb, facing sideways
    with pytest.raises(ScenarioError, match=r"(start|goal)\.cMo: mark P2 is hidden"):
        scenario_from_dict(d)


def test_example_file_is_the_claims_scenario():
    from spherevs.experiments.images import fig19
    sc = load_scenario(EXAMPLE)
    ref = scenario_from_dict(fig19())
    assert sc.target.kind == "ellipsoid" and sc.control.radius_estimate == 0.065
    np.testing.assert_allclose(sc.target.marks, ref.target.marks, atol=1e-12)
    np.testing.assert_allclose(sc.start_cMo, ref.start_cMo, atol=1e-12)
    np.testing.assert_array_equal(sc.goal_cMo, ref.goal_cMo)
    assert sc.control == ref.control and sc.images_config == ref.images_config


def test_simulate_balloon_from_images_converges(tmp_path):
    """Fig 19: the ellipsoid (semi-axes 15% apart), the sphere model with R^ = 6.5 cm and sn, closed
    through rendered images: |e| falls by more than 100x and the camera reaches the goal. The example's
    300 steps at lambda T = 0.02 are run here as 55 steps at lambda T = 0.1 (the same decay per second
    of the image loop's cost: each step renders the ellipsoid); `spherevs reproduce` runs Fig 19 itself."""
    text = open(EXAMPLE).read()
    assert "\ngain = 0.5\n" in text and "\niterations = 300\n" in text
    example = tmp_path / "fig19_fast.toml"
    example.write_text(text.replace("\ngain = 0.5\n", "\ngain = 2.5\n").replace("\niterations = 300\n", "\niterations = 55\n"))
    out = tmp_path / "o"
    r = runner.invoke(app, ["simulate", str(example), "--out", str(out)])
    assert r.exit_code == 0, r.output
    rows = list(csv.DictReader(open(out / "trace.csv")))
    e = np.array([[float(row[f"e_{i}"]) for i in range(1, 7)] for row in rows])
    o = np.array([[float(row[f"o_{c}"]) for c in "xyz"] for row in rows])
    en = np.linalg.norm(e, axis=1)
    assert len(rows) == 56
    assert en[-1] < en[0] / 100
    assert np.linalg.norm(o[-1] - [0, 0, 0.6]) < 2e-3
    assert np.linalg.norm(o[0] - [0, 0, 0.6]) > 0.1


def test_ellipsoid_without_images_is_a_one_line_error(tmp_path):
    from typer.testing import CliRunner
    from spherevs.cli import app
    text = open("examples/fig19_balloon.toml").read()
    a, b = text.index("\n[images]"), text.index("\n[start]")
    p = tmp_path / "no_images.toml"
    p.write_text(text[:a] + text[b:])
    for cmd in (["simulate", str(p), "--out", str(tmp_path / "o")], ["stability", str(p)]):
        r = CliRunner().invoke(app, cmd)
        assert r.exit_code == 2 and "target.kind" in r.output and "Traceback" not in r.output
