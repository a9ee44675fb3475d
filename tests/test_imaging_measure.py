"""Measurement from pixels (spherevs.imaging.measure), the CLI helpers (commands) and the benchmark."""
import json
import math
import time

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from spherevs.cameras import FisheyeCamera, PerspectiveCamera
from spherevs.imaging import commands
from spherevs.imaging.accuracy import ACCURACY_CAMERAS, ACCURACY_DIAMETERS, ACCURACY_PIXELS, accuracy_sweep
from spherevs.imaging.bench import bench_imaging, bench_pose
from spherevs.imaging.measure import LOST_REASONS, MeasureOptions, measure
from spherevs.imaging.render import Distractor, RenderOptions, render, truth
from spherevs.targets import CCTarget, SpecialSphere, default_marks

R = 0.02
CAMS = ACCURACY_CAMERAS
CC = CCTarget(R, marks=np.array(default_marks("cc", R))).validate()
SPECIAL = SpecialSphere(R, marks=np.array(default_marks("special", R))).validate()
PIXELS = list(ACCURACY_PIXELS)
DIAMETERS = list(ACCURACY_DIAMETERS)


def pose(cam, pixel, diameter, facing=False):
    """Ball centred near ``pixel``, about ``diameter`` px across; identity rotation (as the scenario
    files), or with the target's -z side (the marks) facing the camera."""
    return bench_pose(cam, pixel, diameter, radius=R, facing=facing)


def rel_err(res, M):
    s = M[:3, 3] / R
    return float(np.linalg.norm(res.s - s) / np.linalg.norm(s))


ACCURACY = {}


@pytest.mark.parametrize("name", list(CAMS))
def test_accuracy_noise_free_and_with_noise(name, record_property):
    """|s_image - O/R| / |O/R| <= 1e-3 on noise-free renders (balls 40-200 px across); the figure
    with sigma = 2 grey levels is recorded (printed, and as a junit property)."""
    r = accuracy_sweep(CAMS[name], R, noise_sigma=2.0)
    for M, rc, rn in r["results"]:
        assert rc.ok and rn.ok, (name, rc.reason, rc.message, rn.reason)
        assert rc.route == ("contour" if name == "fisheye" else "moments")
        np.testing.assert_allclose(rc.O, rc.s * R)
    clean, noisy = r["clean"], r["noisy"]
    assert len(clean) >= 20
    ACCURACY[name] = {"noise_free_max": clean.max(), "noise_free_median": float(np.median(clean)),
                      "sigma2_max": noisy.max(), "sigma2_median": float(np.median(noisy)),
                      "sigma2_rms": float(np.sqrt(np.mean(noisy ** 2)))}
    for k, v in ACCURACY[name].items():
        record_property(f"{name}_{k}", f"{v:.3g}")
    print(f"\n{name}: " + ", ".join(f"{k} {v:.2e}" for k, v in ACCURACY[name].items()))
    assert clean.max() <= 1e-3
    assert noisy.max() <= 1e-2


def test_contour_route_on_unified_cameras_and_lambda_min():
    for name in ("perspective", "unified_xi0.8", "paracatadioptric"):
        cam = CAMS[name]
        for px, diam in ((PIXELS[0], 60), (PIXELS[3], 150)):
            M = pose(cam, px, diam)
            img = render(cam, M, R)
            r = measure(img, cam, R, MeasureOptions(route="contour"))
            assert r.ok and r.route == "contour" and r.contour.shape[1] == 2
            assert rel_err(r, M) < 1.5e-3
            assert rel_err(measure(img, cam, R, MeasureOptions(h2="lambda_min")), M) < 1.5e-3


@pytest.mark.parametrize("target", [CC, SPECIAL], ids=["cc", "special"])
@pytest.mark.parametrize("name", list(CAMS))
def test_marks_found_and_lifted(name, target):
    cam = CAMS[name]
    worst = 0.0
    for px, diam in ((PIXELS[1], 90), (PIXELS[2], 160), (PIXELS[5], 120)):
        M = pose(cam, px, diam, facing=True)
        res = measure(render(cam, M, target), cam, R,
                      MeasureOptions(marks=2, mark_on_surface=tuple(target.on_surface)))
        assert res.ok, res.message
        t = truth(cam, M, target)
        for i, m in enumerate(res.marks):
            ang = math.degrees(math.acos(min(1.0, float(m.direction @ t["mark_directions"][i]))))
            worst = max(worst, ang)
            assert np.linalg.norm(m.pixel - t["mark_pixels"][i]) < 3.0
        assert res.marks[0].area > res.marks[1].area
    print(f"\n{name} {target.kind}: worst mark direction error {worst:.3f} deg")
    assert worst < 0.3


def test_marks_by_colour():
    cam = CAMS["perspective"]
    M = pose(cam, (320, 240), 150, facing=True)
    opt = RenderOptions(rgb=True, mark_colour=((0.02, 0.02, 0.3), (0.3, 0.02, 0.02)), mark_radius=(0.003, 0.004))
    img = render(cam, M, SPECIAL, opt)                               # mark 0 is now the smaller one
    res = measure(img, cam, R, MeasureOptions(marks=2, mark_identify="colour",
                                              mark_colours=((0, 0, 1), (1, 0, 0))))
    assert res.ok
    t = truth(cam, M, SPECIAL)
    for i in range(2):
        assert math.degrees(math.acos(min(1.0, res.marks[i].direction @ t["mark_directions"][i]))) < 0.3


def test_lost_reasons_on_hand_made_cases():
    cam = CAMS["perspective"]
    assert LOST_REASONS == ("no_ball", "ball_clipped", "mark_missing", "ambiguous")
    black = np.zeros((480, 640), np.uint8)
    assert measure(black, cam, R).reason == "no_ball"
    assert measure(black + 77, cam, R).reason == "no_ball"
    noise = np.random.default_rng(1).integers(0, 256, (480, 640)).astype(np.uint8)
    assert measure(noise, cam, R).reason == "no_ball"
    square = black.copy()
    square[100:200, 100:200] = 200                                   # bright but not a ball
    assert measure(square, cam, R).reason == "no_ball"
    # clipped at the image border
    M = np.eye(4)
    M[:3, 3] = cam.lift(np.array([630.0, 240.0])) * 0.3
    r = measure(render(cam, M, R), cam, R, MeasureOptions(limb=False))
    assert r.status == "lost" and r.reason == "ball_clipped" and r.s is None
    # ... the limb fit uses the visible part of the limb (about 75 % here): given with the contour
    # route; the moment route says ball_clipped, as without the limb check (with the fit's s)
    r = measure(render(cam, M, R), cam, R, MeasureOptions(limb=True))
    assert r.status == "lost" and r.reason == "ball_clipped" and r.s is not None
    assert "limb fit on its visible arc" in r.message
    # a bright bar across the image is a clipped region but no ball: the message says no limb fit confirms one
    bar = black.copy()
    bar[200:280, :] = 220
    r = measure(bar, cam, R)
    assert r.reason == "ball_clipped" and r.s is None and "no limb fit confirms a ball there" in r.message
    r = measure(render(cam, M, R), cam, R, MeasureOptions(limb=True, route="contour"))
    assert r.ok and r.route == "limb" and r.clipped and 0.55 < r.limb_fraction < 0.85
    assert r.occlusion == "partly_occluded" and rel_err(r, M) < 3e-3
    # the contour route uses the visible arc only
    M[:3, 3] = cam.lift(np.array([610.0, 240.0])) * 0.3
    r = measure(render(cam, M, R), cam, R, MeasureOptions(route="contour"))
    assert r.ok and r.clipped and rel_err(r, M) < 3e-3
    # clipped by the dead zone of the paracatadioptric camera
    para = CAMS["paracatadioptric"]
    Mp = pose(para, (365, 240), 60)
    r = measure(render(para, Mp, R), para, R, MeasureOptions(limb=False))
    assert r.reason == "ball_clipped"
    r = measure(render(para, Mp, R), para, R, MeasureOptions(limb=True))
    assert (r.ok and r.clipped and rel_err(r, Mp) < 1e-2) or r.reason == "ball_clipped"
    # a missing mark: a plain ball, or the CC target turned away
    Mf = pose(cam, (320, 240), 120, facing=True)
    r = measure(render(cam, Mf, R), cam, R, MeasureOptions(marks=2))
    assert r.reason == "mark_missing" and r.s is not None and rel_err(r, Mf) < 1e-3
    Mb = Mf.copy()
    Mb[:3, :3] = Mf[:3, :3] @ np.diag([1.0, -1.0, -1.0])            # marks on the far side
    assert measure(render(cam, Mb, CC), cam, R, MeasureOptions(marks=2)).reason == "mark_missing"


def test_two_balls_ambiguous_or_the_larger_one():
    cam = CAMS["perspective"]
    M = pose(cam, (220, 240), 80)
    twin = Distractor(tuple(np.linalg.inv(M)[:3, :3] @ (cam.lift(np.array([430.0, 240.0])) * M[2, 3]
                                                     / cam.lift(np.array([430.0, 240.0]))[2] - M[:3, 3])), R)
    img = render(cam, M, R, RenderOptions(distractors=(twin,)))
    r = measure(img, cam, R)
    assert r.status == "lost" and r.reason == "ambiguous"
    small = Distractor(twin.centre, 0.5 * R)                         # a smaller ball: the larger is taken
    r = measure(render(cam, M, R, RenderOptions(distractors=(small,))), cam, R)
    assert r.ok and rel_err(r, M) < 1e-3


def test_polarity_colour_weights_dtypes_blur_texture():
    cam = CAMS["perspective"]
    M = pose(cam, (300, 220), 110)
    dark = render(cam, M, R, RenderOptions(colour=(0.1, 0.1, 0.1), ambient=1.0, background_colour=(0.8,) * 3))
    assert measure(dark, cam, R).reason == "no_ball"
    assert rel_err(measure(dark, cam, R, MeasureOptions(polarity="dark")), M) < 1e-3
    rg = render(cam, M, R, RenderOptions(rgb=True, colour=(0.9, 0.2, 0.1), background_colour=(0.1, 0.5, 0.1)))
    assert rel_err(measure(rg, cam, R, MeasureOptions(channel_weights=(1.0, -0.5, -0.5))), M) < 1e-3
    rgba = np.dstack([rg, np.full(rg.shape[:2], 255, np.uint8)])
    assert measure(rgba, cam, R, MeasureOptions(channel_weights=(1.0, -0.5, -0.5))).ok
    img = render(cam, M, R)
    for conv in (lambda a: a.astype(np.uint16) * 257, lambda a: a.astype(np.float32), lambda a: a[..., None]):
        assert rel_err(measure(conv(img), cam, R), M) < 1e-3
    blurred = render(cam, M, R, RenderOptions(blur_sigma=1.0))
    assert rel_err(measure(blurred, cam, R, MeasureOptions(psf_sigma=1.0)), M) < 2e-3
    tex = render(cam, M, R, RenderOptions(background="textured", background_colour=(0.2,) * 3))
    e = rel_err(measure(tex, cam, R), M)
    print(f"\ntextured background: {e:.2e}")
    assert e < 3e-3


@pytest.mark.parametrize("bad, match", [
    ([[1, 2], [3, 4]], "numpy array"),
    (np.zeros((0, 640), np.uint8), "empty"),
    (np.zeros((480, 640), np.int64), "dtype"),
    (np.zeros((480, 640), bool), "dtype"),
    (np.zeros((480, 640, 2), np.uint8), "shape"),
    (np.zeros((2, 480, 640, 3), np.uint8), "shape"),
    (np.zeros((240, 320), np.uint8), "320x240"),
    (np.full((480, 640), np.nan, np.float32), "NaN"),
])
def test_bad_images_raise_value_error(bad, match):
    with pytest.raises(ValueError, match=match):
        measure(bad, CAMS["perspective"], R)


def test_bad_options_raise_value_error():
    img = np.zeros((480, 640), np.uint8)
    for kw, field in ((dict(polarity="grey"), "polarity"), (dict(route="x"), "route"), (dict(marks=-1), "marks"),
                      (dict(min_area=float("nan")), "min_area"), (dict(mark_identify="colour", marks=2), "colour")):
        with pytest.raises(ValueError, match=field):
            measure(img, CAMS["perspective"], R, MeasureOptions(**kw))
    with pytest.raises(ValueError, match="radius"):
        measure(img, CAMS["perspective"], -1.0)


FUZZ_CAM = PerspectiveCamera(60.0, 60.0, 23.5, 17.5, width=48, height=36)
FUZZ_CAM_FISH = FisheyeCamera(20.0, 20.0, 23.5, 17.5, width=48, height=36, k1=-0.02)


@st.composite
def fuzz_images(draw):
    kind = draw(st.sampled_from(["blobs", "random", "wrong", "render", "render"]))
    dtype = draw(st.sampled_from([np.uint8, np.uint16, np.float32, np.float64]))
    if kind == "wrong":
        shape = draw(st.sampled_from([(36, 48, 2), (35, 48), (36, 48, 5), (0, 48), (36,), (1, 36, 48)]))
        return np.zeros(shape, dtype)
    chans = draw(st.sampled_from([None, 1, 3, 4]))
    shape = (36, 48) if chans is None else (36, 48, chans)
    seed = draw(st.integers(0, 2 ** 31 - 1))
    rng = np.random.default_rng(seed)
    top = 255.0 if dtype in (np.uint8, np.float32, np.float64) else 65535.0
    if kind == "render":                                            # a small rendered ball, maybe clipped
        M = np.eye(4)
        M[:3, 3] = [rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3), 1.0]
        M[:3, 3] *= rng.uniform(0.05, 0.4)
        opt = RenderOptions(rgb=chans in (3, 4), noise_sigma=float(rng.choice([0.0, 2.0, 20.0])),
                            blur_sigma=float(rng.choice([0.0, 1.0])), noise_seed=int(seed % 1000),
                            background=str(rng.choice(["uniform", "textured", "cluttered"])))
        img = render(FUZZ_CAM, M, CC if rng.random() < 0.5 else R, opt).astype(float) * top / 255.0
        if chans == 1:
            img = img[..., None]
        elif chans == 4:
            img = np.dstack([img, np.full(img.shape[:2], top)])
    elif kind == "random":
        img = rng.uniform(0, top, shape) * draw(st.sampled_from([0.0, 0.01, 1.0]))
    else:
        img = np.full(shape, rng.uniform(0, top), float)
        for _ in range(draw(st.integers(0, 4))):
            c = (int(rng.integers(-5, 53)), int(rng.integers(-5, 41)))
            cv2.circle(img, c, int(rng.integers(1, 20)), float(rng.uniform(0, top)), -1, cv2.LINE_AA)
        img += rng.normal(0, draw(st.sampled_from([0.0, 2.0, 30.0])), shape)
    img = np.clip(img, 0, top)
    if dtype in (np.float32, np.float64) and draw(st.booleans()) and draw(st.booleans()):
        img[rng.integers(0, 36), rng.integers(0, 48)] = np.nan
    return img.astype(dtype)


@settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck))
@given(fuzz_images(), st.sampled_from([0, 2]), st.sampled_from(["bright", "dark"]), st.booleans(),
       st.sampled_from(["moments", "contour"]))
def test_fuzz_measure(img, marks, polarity, fisheye, route):
    cam = FUZZ_CAM_FISH if fisheye else FUZZ_CAM
    opt = MeasureOptions(marks=marks, polarity=polarity, route=route, min_area=20.0)
    try:
        res = measure(img, cam, R, opt)
    except ValueError:
        return
    assert res.status in ("ok", "lost")
    if res.ok:
        assert res.reason is None and np.all(np.isfinite(res.s)) and float(res.s @ res.s) > 1
        assert np.all(np.isfinite(res.O)) and len(res.marks) == marks
        for m in res.marks:
            assert np.all(np.isfinite(m.direction)) and np.all(np.isfinite(m.pixel))
    else:
        assert res.reason in LOST_REASONS
        assert res.s is None or np.all(np.isfinite(res.s))
    json.dumps(res.to_dict())


def test_measure_time_is_reported():
    cam = CAMS["perspective"]
    M = pose(cam, (320, 240), 100, facing=True)
    img, img_cc = render(cam, M, R), render(cam, M, CC)
    for label, im, opt in (("ball", img, MeasureOptions()), ("marks", img_cc, MeasureOptions(marks=2))):
        measure(im, cam, R, opt)
        ts = []
        for _ in range(15):
            t0 = time.perf_counter()
            measure(im, cam, R, opt)
            ts.append(time.perf_counter() - t0)
        print(f"\nmeasure 640x480, 100 px ball, {label}: {1e3 * min(ts):.2f} ms (best of 15)")
        assert min(ts) < 0.05


def test_limb_check_keeps_a_wrong_calibration():
    """With the limb check, a clean ball measured with intrinsics far from the camera's
    (Fig 10's: focal lengths 1080 / 424 px for 800, principal point 80 / 137 px off) is not refused
    because its edges do not lie on a small circle of that camera: the region's ellipse is on the
    image edges, and the result is the region route's (the same s as with ``limb=False``)."""
    cam = PerspectiveCamera(800.0, 800.0, 320.0, 240.0)
    hat = PerspectiveCamera(1080.0, 424.0, 240.0, 376.8)
    img = render(cam, pose(cam, (250, 300), 40, facing=False), R)
    plain = measure(img, hat, R, MeasureOptions(limb=False))
    r = measure(img, hat, R, MeasureOptions(limb=True))
    assert plain.ok and r.ok and r.route == "moments" and "calibration" in r.message
    np.testing.assert_allclose(r.s, plain.s, rtol=1e-12)


def test_bench_quick():
    out = bench_imaging(quick=True)
    for key in ("render_ms", "measure_ms", "ratio_to_cv2_moments"):
        assert set(out[key]) == {"perspective", "paracatadioptric", "fisheye"}
    for v in out["measure_ms"].values():
        assert set(v) == {"ball", "marks", "ball_region_only", "ball_tracking", "ball_tracking_moved"} and min(v.values()) > 0
    assert out["baseline_ms"]["cv2_moments_full"] > 0
    assert all(abs(d - 100) < 10 for d in out["ball_diameter_px"].values())


# --------------------------------------------------------------------------------------------------
# commands
@pytest.fixture()
def files(tmp_path):
    cam = CAMS["perspective"]
    cam_file = tmp_path / "cam.toml"
    cam_file.write_text('[camera]\nmodel = "perspective"\npx = 800.0\npy = 800.0\nu0 = 320.0\nv0 = 240.0\n'
                        'width = 640\nheight = 480\n')
    M = pose(cam, (300, 250), 100, facing=True)
    img = tmp_path / "ball.png"
    cv2.imwrite(str(img), cv2.cvtColor(render(cam, M, CC, RenderOptions(rgb=True)), cv2.COLOR_RGB2BGR))
    return cam, cam_file, M, img, tmp_path


def test_measure_command_json_and_text(files, capsys):
    cam, cam_file, M, img, tmp = files
    assert commands.measure_command(img, cam_file, R, marks=2, as_json=True) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"status", "reason", "s", "O", "marks"} and out["status"] == "ok" and out["reason"] is None
    np.testing.assert_allclose(out["s"], M[:3, 3] / R, rtol=1e-3)
    np.testing.assert_allclose(out["O"], M[:3, 3], rtol=1e-3)
    assert len(out["marks"]) == 2 and set(out["marks"][0]) == {"pixel", "direction"}
    t = truth(cam, M, CC)
    np.testing.assert_allclose(out["marks"][0]["direction"], t["mark_directions"][0], atol=5e-3)
    assert commands.measure_command(img, cam_file, R) == 0
    text = capsys.readouterr().out
    assert "status: ok" in text and "s = [" in text
    # a lost result still exits 0
    blank = tmp / "blank.png"
    cv2.imwrite(str(blank), np.zeros((480, 640), np.uint8))
    assert commands.measure_command(blank, cam_file, R, as_json=True) == 0
    out = json.loads(capsys.readouterr().out)
    assert out == {"status": "lost", "reason": "no_ball", "s": None, "O": None, "marks": []}


@pytest.mark.parametrize("case", ["missing", "garbage", "wrong_size", "bad_calib", "bad_radius", "bad_polarity"])
def test_measure_command_bad_input_exits_2(files, capsys, case):
    cam, cam_file, M, img, tmp = files
    args = dict(image_path=img, camera_path=cam_file, radius=R)
    if case == "missing":
        args["image_path"] = tmp / "nope.png"
    elif case == "garbage":
        g = tmp / "garbage.png"
        g.write_bytes(b"not a png at all")
        args["image_path"] = g
    elif case == "wrong_size":
        s = tmp / "small.png"
        cv2.imwrite(str(s), np.zeros((100, 100), np.uint8))
        args["image_path"] = s
    elif case == "bad_calib":
        b = tmp / "bad.yaml"
        b.write_text("%YAML:1.0\n---\nfoo: 1\n")
        args["camera_path"] = b
    elif case == "bad_radius":
        args["radius"] = -0.02
    else:
        args["polarity"] = "grey"
    assert commands.measure_command(**args) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and len(err.strip().splitlines()) <= 2 and "Traceback" not in err


def test_track_command_folder_video_and_goals(files, capsys):
    cam, cam_file, M, img, tmp = files
    frames = tmp / "frames"
    frames.mkdir()
    poses = []
    for k in range(4):
        Mk = M.copy()
        Mk[:3, 3] = M[:3, 3] * (1 + 0.1 * k)
        poses.append(Mk)
        cv2.imwrite(str(frames / f"f{k:03d}.png"), render(cam, Mk, CC))
    cv2.imwrite(str(frames / "f004.png"), np.zeros((480, 640), np.uint8))   # a lost frame
    goal = tmp / "goal.toml"
    goal.write_text("s = [0.0, 0.0, 15.0]\n[control]\ngain = 0.5\n")
    out = tmp / "track.csv"
    assert commands.track_command(frames, cam_file, R, goal, out) == 0
    assert "wrote 5 frames" in capsys.readouterr().out
    rows = list(__import__("csv").DictReader(out.open()))
    assert [r["status"] for r in rows] == ["ok"] * 4 + ["lost"]
    from spherevs.control import control_law
    from spherevs.features import get_feature_set
    s0 = np.array([float(rows[0][f"f_s_{c}"]) for c in "xyz"])
    np.testing.assert_allclose(s0, poses[0][:3, 3] / R, rtol=1e-3)
    v, e = control_law(get_feature_set("s"), s0, [0, 0, 15.0], R, 0.5)
    np.testing.assert_allclose([float(rows[0][k]) for k in ("v_x", "v_y", "v_z", "w_x", "w_y", "w_z")], v)
    np.testing.assert_allclose([float(rows[0][f"e_s_{c}"]) for c in "xyz"], e)
    assert [float(rows[4][k]) for k in ("v_x", "w_z")] == [0.0, 0.0] and rows[4]["f_s_x"] == ""
    # six DOF: a goal image with its marks, and a video file
    gimg = tmp / "goal.png"
    cv2.imwrite(str(gimg), render(cam, poses[1], CC))
    goal6 = tmp / "goal6.toml"
    goal6.write_text('image = "goal.png"\nkind = "cc"\n')
    video = tmp / "clip.avi"
    vw = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (640, 480))
    for Mk in poses:
        vw.write(cv2.cvtColor(render(cam, Mk, CC), cv2.COLOR_GRAY2BGR))
    vw.release()
    out6 = tmp / "track6.csv"
    assert commands.track_command(video, cam_file, R, goal6, out6, marks=2) == 0
    rows = list(__import__("csv").DictReader(out6.open()))
    assert len(rows) == 4 and all(r["status"] == "ok" for r in rows)
    assert "f_thetau_x" in rows[0] and abs(float(rows[1]["e_s_z"])) < 0.05       # frame 1 is the goal
    # a goal pose
    goalp = tmp / "goalp.toml"
    goalp.write_text("cMo = [[1,0,0,0],[0,1,0,0],[0,0,1,0.3],[0,0,0,1]]\n")
    assert commands.track_command(frames, cam_file, R, goalp, tmp / "p.csv") == 0


@pytest.mark.parametrize("goal_text, match", [
    ("", "exactly one"), ("s = [0, 0]\n", "3 finite"), ("s = [0, 0, 0.5]\n", "s\\*"),
    ('s = [0, 0, 15]\n[control]\ngain = -1\n', "gain"), ("s = [0, 0, 15\n", "TOML"),
])
def test_track_command_bad_goal_exits_2(files, capsys, goal_text, match):
    cam, cam_file, M, img, tmp = files
    goal = tmp / "goal.toml"
    goal.write_text(goal_text)
    frames = tmp / "fr"
    frames.mkdir()
    cv2.imwrite(str(frames / "a.png"), cv2.imread(str(img)))
    assert commands.track_command(frames, cam_file, R, goal, tmp / "o.csv") == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) <= 2 and __import__("re").search(match, err)


def test_track_command_bad_video_exits_2(files, capsys):
    cam, cam_file, M, img, tmp = files
    goal = tmp / "goal.toml"
    goal.write_text("s = [0, 0, 15]\n")
    bad = tmp / "bad.mp4"
    bad.write_bytes(b"\x00" * 100)
    for video in (bad, tmp / "missing.avi", tmp):                    # tmp has one png of the wrong... fine
        code = commands.track_command(video, cam_file, R, goal, tmp / "o.csv")
        assert code in (0, 2)
    assert commands.track_command(bad, cam_file, R, goal, tmp / "o.csv") == 2
    assert commands.track_command(tmp / "missing.avi", cam_file, R, goal, tmp / "o.csv") == 2
    empty = tmp / "empty"
    empty.mkdir()
    assert commands.track_command(empty, cam_file, R, goal, tmp / "o.csv") == 2
    assert "Traceback" not in capsys.readouterr().err
