"""Detection in cluttered scenes (spherevs.imaging.scenes) and the robust limb fit (spherevs.imaging.limb)."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spherevs.cameras import PerspectiveCamera
from spherevs.imaging.accuracy import ACCURACY_CAMERAS
from spherevs.imaging.bench import bench_pose
from spherevs.imaging.limb import fit_limb, limb_directions, plane_to_s, s_to_plane
from spherevs.imaging.measure import MeasureOptions, measure

LIMB = MeasureOptions(limb=True)      # the robust limb detector (opt-in)
from spherevs.imaging.rays import tables
from spherevs.imaging.render import RenderOptions, render
from spherevs.imaging.scenes import (RAYCAST_TYPES, SCENE_TYPES, evaluate, make_scene, parse_args, parse_seeds,
                                     raycast)

R = 0.02


def rel(a, b):
    return float(np.linalg.norm(np.asarray(a) - b) / np.linalg.norm(b))


@given(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(0.1, 2.0), st.floats(1.05, 40.0))
@settings(max_examples=60, deadline=None)
def test_plane_of_the_limb_circle_gives_s(x, y, z, norm):
    """s -> plane -> s, and the plane written independently: the limb's unit vectors x satisfy
    x . os = cos(alpha) with sin(alpha) = R/|O| = 1/|s| (derivations §2, eqs 5-7)."""
    s = np.array([x, y, z])
    s = s / np.linalg.norm(s) * norm
    n, d = s_to_plane(s)
    np.testing.assert_allclose(plane_to_s(n, d), s, rtol=1e-12)
    X = limb_directions(s, 37)
    alpha = math.asin(1.0 / norm)
    np.testing.assert_allclose(X @ (s / norm), math.cos(alpha), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(X, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(d, math.cos(alpha), atol=1e-12)


@pytest.mark.parametrize("name", list(ACCURACY_CAMERAS))
def test_limb_fit_on_clean_renders(name):
    """From a seed 5 % off, the RANSAC + profile-model fit lands within 1.5e-3 of the truth on balls
    50-160 px across, the whole limb used, for every camera model."""
    cam = ACCURACY_CAMERAS[name]
    tab = tables(cam)
    for diam, px in ((50, (250, 300)), (160, (420, 200))):
        M = bench_pose(cam, px, diam, radius=R, facing=False)
        s = M[:3, 3] / R
        img = render(cam, M, R).astype(np.float32)
        s0 = s * 1.05
        a0 = math.asin(1 / np.linalg.norm(s0))
        f = fit_limb(img, cam, tab.valid, s0, 0.4 * a0, 0.6 * a0)
        assert f.s is not None and rel(f.s, s) < 1.5e-3, (name, diam, f)
        assert f.used > 0.85 and f.rms < 0.3 and f.falling > 0.95


@pytest.mark.parametrize("name", list(ACCURACY_CAMERAS))
def test_compiled_limb_fit_equals_the_numpy_path(name, monkeypatch):
    """The compiled fit near a known limb (fit_limb without RANSAC: _limb_kernels.near) gives the
    NumPy path's numbers: s to 1e-11, the same fractions, span and grouping, rms and strength to 1e-9; on a blurred noisy ball, an
    occluded one (a dark bar over a third of it) and with a tracking prediction 4 px off."""
    from spherevs.imaging import _limb_kernels, _measure_kernels
    if not _limb_kernels.available():
        pytest.skip("numba is not installed")
    from test_limb_track import limb_frames
    cam = ACCURACY_CAMERAS[name]
    tab, s, img, occ, moved = limb_frames(cam)
    a = math.asin(1 / np.linalg.norm(s))
    sc = a / (0.5 * 90.0)                                        # about one px of cone angle
    cases = [(img, s * 1.003, 3 * sc, None), (occ, s * 0.998, 3 * sc, None),
             (img, moved, 8 * sc, (8.0, 4.0, 2.0, 1.0))]
    for im, s0, w, passes in cases:
        out = []
        for enabled in (True, False):
            monkeypatch.setattr(_measure_kernels, "ENABLED", enabled)
            out.append(fit_limb(im, cam, tab.valid, s0, w, w, hypotheses=0, psf_sigma=1.0, passes=passes))
        f, g = out
        assert g.s is not None and rel(g.s, s) < 3e-3
        np.testing.assert_allclose(f.s, g.s, rtol=1e-11)
        for k in ("used", "visible", "falling", "span", "grouped", "outer"):
            assert getattr(f, k) == pytest.approx(getattr(g, k), abs=1e-12), k
        for k in ("rms", "contrast", "radius_px"):
            assert getattr(f, k) == pytest.approx(getattr(g, k), rel=1e-9), k
        np.testing.assert_allclose(f.points, g.points, atol=1e-9)


@pytest.mark.parametrize("blur", [0.0, 1.0, 2.0])
def test_limb_fit_profile_model_under_blur_and_shading(blur):
    """The profile model absorbs a known blur and the limb's shading: within 5e-3 (50 px ball,
    ambient 0.3, sigma 2) where the gradient peak alone is off by more than 1e-2."""
    cam = PerspectiveCamera(600.0, 600.0, 320.0, 240.0)
    tab = tables(cam)
    M = bench_pose(cam, (300, 220), 50, radius=R, facing=False)
    s = M[:3, 3] / R
    img = render(cam, M, R, RenderOptions(blur_sigma=blur, ambient=0.3)).astype(np.float32)
    a = math.asin(1 / np.linalg.norm(s))
    f = fit_limb(img, cam, tab.valid, s, 0.1 * a, 0.1 * a, psf_sigma=blur)
    assert rel(f.s, s) < 5e-3
    if blur == 2.0:
        g = fit_limb(img, cam, tab.valid, s, 0.1 * a, 0.1 * a, model=False)
        assert rel(g.s, s) > 1e-2


def test_raycaster_agrees_with_the_project_renderer():
    """The independent ray-caster's silhouette matches render()'s exact cone coverage: a white,
    unshaded ball on a black wall; the edge pixels within 1.5 grey levels on average (16 x 16 edge
    rays: coverage steps of 1/256), the inside equal, the covered area within 0.1 %."""
    cam = PerspectiveCamera(300.0, 300.0, 160.0, 120.0, width=320, height=240)
    M = bench_pose(cam, (140, 110), 70, radius=R, facing=False)
    ref = render(cam, M, R, RenderOptions(colour=(1.0, 1.0, 1.0), ambient=1.0,
                                          background_colour=(0.0, 0.0, 0.0))).astype(float)
    world = {"ball": (M[:3, 3], R, np.ones(3)), "wall": 10.0, "wall_albedo": 0.0}
    img = raycast(cam, world, light=(0.0, 0.0, -1.0), ambient=1.0)[..., 0].astype(float)
    edge = (ref > 0) & (ref < 255)
    assert edge.sum() > 100
    assert np.abs(ref[edge] - img[edge]).mean() < 1.5
    assert np.abs(img[ref == 255] - 255).max() < 1.5 and img[ref == 0].max() < 255 / 32
    assert abs(img.sum() / ref.sum() - 1) < 1e-3


@pytest.mark.parametrize("kind", SCENE_TYPES)
def test_detection_rate_and_accuracy_per_scene_type(kind):
    """Two seeded scenes of each type (the project's renderer composed with clutter): both found
    (rate 1, except two types at 1/2), never ``ok`` with an error above 1e-2, median error below 3e-3
    (coloured: 6e-3, the mean of the two: seed 0 is a ball of the textured wall's hue, its limb at
    low contrast, found by the limb fit within 6e-3)."""
    tab = evaluate(make_scene(kind, sd) for sd in range(2))
    row = tab[("render", kind)]
    assert row["bad_ok"] == 0, [(r.route, r.occlusion, rel(r.s, sc.s)) for sc, r in row["results"] if r.ok]
    assert row["rate"] >= (0.5 if kind in ("coloured", "blur") else 1.0), [r.reason for _, r in row["results"]]
    assert row["median"] < (6e-3 if kind == "coloured" else 3e-3)
    if kind == "occluded":
        for sc, r in row["results"]:
            assert r.occlusion == "partly_occluded"
            assert abs(r.limb_fraction - (1 - sc.hidden)) < 0.2


@pytest.mark.parametrize("kind", RAYCAST_TYPES)
def test_detection_on_the_independent_raycaster(kind):
    """The same on the ray-caster's scenes (boxes, cylinders, shadows): never ok above 1e-2."""
    tab = evaluate(make_scene(kind, sd, "raycast") for sd in range(2))
    row = tab[("raycast", kind)]
    assert row["bad_ok"] == 0
    assert row["rate"] >= 0.5
    assert row["median"] < 3e-3


def test_tracking_mode_follows_the_ball_and_falls_back():
    """With the previous frame's s as prediction the limb is searched near it; a prediction 40 px
    off is not followed (the full search takes over)."""
    cam = PerspectiveCamera(600.0, 600.0, 320.0, 240.0)
    prev = None
    for k, u in enumerate((300.0, 304.0, 309.0)):
        M = bench_pose(cam, (u, 240.0), 100, radius=R, facing=False)
        img = render(cam, M, R, RenderOptions(noise_sigma=1.0, noise_seed=k))
        r = measure(img, cam, R, LIMB, prediction=prev)
        assert r.ok and rel(r.s, M[:3, 3] / R) < 1.5e-3, (k, r.reason)
        if prev is not None:
            assert r.route == "limb"
        prev = r.s
    far = prev + np.array([1.0, 0.0, 0.0]) * 0.07 * np.linalg.norm(prev)
    r = measure(img, cam, R, LIMB, prediction=far)
    assert r.ok and rel(r.s, M[:3, 3] / R) < 1e-3 and r.route == "moments"


def test_bad_prediction_and_limb_options_raise():
    cam = PerspectiveCamera(600.0, 600.0, 320.0, 240.0)
    img = np.zeros((480, 640), np.uint8)
    for bad in ([1.0, 2.0], [0.0, 0.0, 0.5], [np.nan, 0, 3]):
        with pytest.raises(ValueError, match="prediction"):
            measure(img, cam, R, LIMB, prediction=bad)
    with pytest.raises(ValueError, match="limb_rays"):
        measure(img, cam, R, MeasureOptions(limb=True, limb_rays=3))
    with pytest.raises(ValueError, match="min_limb"):
        measure(img, cam, R, MeasureOptions(limb=True, min_limb=0.0))


@pytest.mark.parametrize("ambient,wall,light", [(0.1, 0.35, "camera"), (0.1, 0.45, "camera"),
                                                (0.15, 0.4, (0.5, -0.3, -1.0)), (0.05, 0.3, (0.6, 0.2, -1.0))])
def test_matte_ball_whose_limb_is_darker_than_the_wall(ambient, wall, light):
    """A matte ball with little ambient light before a brighter wall (MuJoCo's look: mu -> 0 at the
    limb, so the limb is darker than the wall and the bright blob is only the lit cap): the seeds'
    rising-edge search and the ball's own shading find the limb; ok and within 2e-3 of the pose's s
    (the region route alone is off by several 1e-2 or lost on these)."""
    cam = PerspectiveCamera(600.0, 600.0, 320.0, 240.0)
    for diam, px in ((90, (300, 220)), (130, (420, 260))):
        M = bench_pose(cam, px, diam, radius=R, facing=False)
        img = render(cam, M, R, RenderOptions(ambient=ambient, background_colour=(wall,) * 3, light=light,
                                              noise_sigma=1.5))
        c = cam.project(M[:3, 3])
        assert img[int(c[1]), int(c[0] + diam / 2 - 2)] < img[int(c[1]), int(c[0] + diam / 2 + 3)] or light != "camera"
        r = measure(img, cam, R, LIMB)
        assert r.ok and rel(r.s, M[:3, 3] / R) < 2e-3, (diam, r.reason, r.route, r.s)


def _lit_wall_scene(px, diam, seed, ambient, w0, w1, light=(0.5, -0.3, -1.0)):
    """A matte ball before a wall lit by a broad spot (``w0`` at the corners, ``w1`` in the middle) as
    bright as the ball's lit half, with shadow acne on the ball (short dark dashes, as MuJoCo's shadow
    map draws them). Composed here: ``ball + (1 - alpha) wall`` with the renderer's coverage ``alpha``."""
    import cv2
    rng = np.random.default_rng(seed)
    cam = PerspectiveCamera(600.0, 600.0, 320.0, 240.0)
    M = bench_pose(cam, px, diam, radius=R, facing=False)
    ball = render(cam, M, R, RenderOptions(ambient=ambient, background_colour=(0, 0, 0), light=light)).astype(float)
    alpha = render(cam, M, R, RenderOptions(ambient=1.0, colour=(1, 1, 1), background_colour=(0, 0, 0))) / 255.0
    yy, xx = np.mgrid[0:480, 0:640].astype(float)
    img = ball + (1 - alpha) * (w0 + (w1 - w0) * np.exp(-((xx - 320) ** 2 + (yy - 240) ** 2) / (2 * 200.0 ** 2)))
    dash = np.zeros((480, 640), np.uint8)
    c = cam.project(M[:3, 3])
    for _ in range(int(0.03 * diam * diam)):
        p = rng.uniform(-0.5, 0.5, 2) * diam + c
        cv2.line(dash, tuple(int(v) for v in p), tuple(int(v) for v in p + (rng.integers(1, 4), 0)), 1, 1)
    img[(alpha > 0.99) & (dash > 0)] *= 0.55
    img += rng.normal(0.0, 1.5, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8), cam, M[:3, 3] / R


@pytest.mark.parametrize("ambient,w0,w1", [(0.3, 90.0, 160.0), (0.2, 100.0, 150.0)])
def test_ball_joined_to_a_lit_wall_and_speckled(ambient, w0, w1):
    """The wall's lit middle is above the global Otsu threshold with the ball (subsampled by 4, the
    ball's dark limb no longer parts them: one blob of the ball and the wall) and the speckle breaks
    the ball's own bright blob, so neither the region route nor the bright blobs' seeds give a limb
    (the MuJoCo misses of issue 12): the local-contrast and Hough seeds do. ok and within 2e-3 of
    the pose's s for balls 60 to 120 px across."""
    for x, y, d, sd in [(160, 290, 70, 0), (470, 200, 100, 1), (250, 150, 60, 2), (420, 330, 120, 3)]:
        img, cam, s = _lit_wall_scene((x, y), d, sd, ambient, w0, w1)
        r = measure(img, cam, R, LIMB)
        assert r.ok and rel(r.s, s) < 2e-3, ((x, y, d), r.reason, r.message, r.s)


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=12) | st.from_regex(r"-?[0-9]{1,7}(:-?[0-9]{1,7})?", fullmatch=True))
def test_scene_seeds_argument(arg):
    # N or A:B: a non-empty range from 0 up; anything else one ValueError naming the argument
    try:
        seeds = parse_seeds(arg)
    except ValueError as exc:
        assert repr(arg) in str(exc) and str(exc).startswith("scenes: seeds")
        return
    a, _, b = arg.partition(":")
    assert list(seeds) == (list(range(int(a), int(b))) if b else list(range(int(a))))
    assert 0 < len(seeds) <= 100_000 and seeds.start >= 0


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from(["--lost", "--timing", "--help", "-h", "3", "2:5", "--bogus", "-x", "-", "5:2", "",
                                 "-4"]) | st.text(max_size=6), max_size=4))
def test_scene_command_arguments(argv):
    # the options and at most one SEEDS; anything else one ValueError naming the first bad argument
    options = {"--lost", "--timing", "--help", "-h"}
    rest = [a for a in argv if a not in options]
    try:
        seeds, lost, timing, want_help = parse_args(argv)
    except ValueError as exc:
        msg = str(exc)
        assert msg.startswith("scenes: ")
        unknown = [a for a in rest if a.startswith("-") and not a[1:2].isdigit()]
        if unknown:
            assert repr(unknown[0]) in msg
        elif len(rest) > 1:
            assert repr(rest[1]) in msg
        else:
            assert repr(rest[0]) in msg
        return
    assert len(rest) <= 1
    assert list(seeds) == list(parse_seeds(rest[0] if rest else "8"))
    assert (lost, timing, want_help) == ("--lost" in argv, "--timing" in argv, "--help" in argv or "-h" in argv)


def test_scene_command_help_and_unknown_option():
    import subprocess
    import sys
    run = lambda *a: subprocess.run([sys.executable, "-m", "spherevs.imaging.scenes", *a], capture_output=True,
                                    text=True, timeout=120)
    h = run("--help")
    assert h.returncode == 0 and h.stdout.startswith("usage: python -m spherevs.imaging.scenes") and h.stderr == ""
    p = run("--bogus")
    assert p.returncode == 2 and p.stdout == ""
    assert p.stderr.strip().splitlines() == ["error: scenes: unknown option '--bogus' (--lost, --timing, --help)"]


def test_scene_table_command_refuses_bad_seeds_with_one_line():
    import subprocess
    import sys
    p = subprocess.run([sys.executable, "-m", "spherevs.imaging.scenes", "5:2"], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 2 and p.stdout == ""
    assert p.stderr.strip().splitlines() == ["error: scenes: seeds must be N or A:B with 0 <= A < B (at most "
                                             "100000 seeds), got '5:2'"]
