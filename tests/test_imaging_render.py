"""The ray-casting renderer (spherevs.imaging.render), its compiled kernels and the per-camera ray tables."""
import importlib
import sys

import cv2
import numpy as np

from spherevs.imaging.bench import R as BENCH_R, bench_pose
import pytest

from spherevs.cameras import FisheyeCamera, PerspectiveCamera, UnifiedCamera
from spherevs.imaging import _render_kernels as render_kernels
from spherevs.imaging.rays import lift_points, tables
from spherevs.imaging.render import Distractor, RenderOptions, Scene, render, supersampling_offsets, truth
from spherevs.projection import contour_on_sphere, pixel_moments
from spherevs.targets import CCTarget, SpecialSphere, default_marks

R = 0.02
CAMS = {
    "perspective": PerspectiveCamera(800.0, 800.0, 320.0, 240.0),
    "unified": UnifiedCamera(480.0, 480.0, 320.0, 240.0, xi=0.8, phi=1.8),
    "para": UnifiedCamera(300.0, 300.0, 320.0, 240.0, xi=1.0, phi=2.0, dead_zone_radius=30.0),
    "fisheye": FisheyeCamera(300.0, 300.0, 320.0, 240.0, k1=-0.03, k2=0.002),
}
CC = CCTarget(R, marks=np.array(default_marks("cc", R))).validate()
SPECIAL = SpecialSphere(R, marks=np.array(default_marks("special", R))).validate()


def facing_pose(cam, pixel, diameter):
    """Ball (R = 2 cm) centred near ``pixel``, ``diameter`` px across, its -z side (the marks) facing
    the camera: the benchmark's pose."""
    assert R == BENCH_R
    return bench_pose(cam, pixel, diameter)


@pytest.mark.parametrize("name", list(CAMS))
def test_ray_table_is_the_exact_lift(name):
    cam = CAMS[name]
    tab = tables(cam)
    v, u = np.mgrid[0:480:37, 0:640:41]
    uv = np.stack([u, v], -1).astype(float)
    np.testing.assert_allclose(tab.rays[v, u], cam.lift(uv), atol=1e-7)          # float32 table
    sub = uv + np.random.default_rng(0).uniform(-0.5, 0.5, uv.shape)
    np.testing.assert_allclose(lift_points(cam, sub), cam.lift(sub), atol=1e-12)  # sub-pixel rays
    assert tables(cam) is tab                                                     # cached


def test_valid_pixels_dead_zone_and_lens_field():
    para = CAMS["para"]
    tab = tables(para)
    assert not tab.valid[240, 320] and tab.valid[240, 351] and not tab.all_valid
    assert tab.edge_distance[0, 100] == pytest.approx(1.0)
    fish = FisheyeCamera(200.0, 200.0, 320.0, 240.0, max_angle=1.0)          # field radius 200 px
    tf = tables(fish)
    assert tf.valid[240, 320 + 195] and not tf.valid[240, 320 + 205] and not tf.valid[0, 0]
    img = render(fish, facing_pose(fish, (320, 240), 80), R, RenderOptions(background_colour=(0.5, 0.5, 0.5)))
    assert img[0, 0] == 0 and img[240, 320 + 205] == 0 and img[240, 320 + 195] > 0


def flat_options(**kw):
    return RenderOptions(colour=(1.0, 1.0, 1.0), ambient=1.0, background_colour=(0.0, 0.0, 0.0), **kw)


@pytest.mark.parametrize("name", ["perspective", "unified", "para"])
def test_flat_ball_coverage_has_the_conic_moments(name):
    """A white, unshaded ball on black: the image / 255 is the pixel coverage; its moments are the
    analytic ellipse's (projection.pixel_moments) once the pixel box (1/12 px^2) is removed."""
    cam = CAMS[name]
    for pixel, diam in (((200, 300), 50), ((430, 190), 120)):
        M = facing_pose(cam, pixel, diam)
        img = render(cam, M, R, flat_options()).astype(float) / 255.0
        m = cv2.moments(img.astype(np.float32))
        mp = pixel_moments(M[:3, 3], R, cam)
        area = 4 * np.pi * np.sqrt(mp[2] * mp[4] - mp[3] ** 2)
        assert m["m00"] == pytest.approx(area, rel=2e-3)                     # 8-bit quantisation
        g = np.array([m["m10"], m["m01"]]) / m["m00"]
        np.testing.assert_allclose(g, mp[:2], atol=0.02)
        n = np.array([m["mu20"], m["mu11"], m["mu02"]]) / m["m00"] - [1 / 12, 0, 1 / 12]
        np.testing.assert_allclose(n, mp[2:], atol=0.01 * mp[2])


def test_fisheye_flat_ball_area_matches_the_projected_contour():
    cam = CAMS["fisheye"]
    M = facing_pose(cam, (470, 330), 110)
    img = render(cam, M, R, flat_options()).astype(float) / 255.0
    poly = cam.project(contour_on_sphere(M[:3, 3], R, 2000)).astype(np.float32)
    assert img.sum() == pytest.approx(cv2.contourArea(poly), rel=2e-3)


def test_supersampling_gives_partial_edge_pixels():
    cam = CAMS["perspective"]
    M = facing_pose(cam, (320, 240), 80)
    img = render(cam, M, R, flat_options())
    partial = np.count_nonzero((img > 5) & (img < 250))
    assert 150 < partial < 600                                   # about one pixel per pixel of perimeter
    hard = render(cam, M, R, flat_options(supersampling=1))
    assert np.count_nonzero((hard > 5) & (hard < 250)) == pytest.approx(partial, rel=0.2)  # exact coverage
    off = supersampling_offsets(4)
    assert len(np.unique(off[:, 0])) == 16 and len(np.unique(off[:, 1])) == 16
    assert np.all(np.abs(off) < 0.5)


@pytest.mark.parametrize("target", [CC, SPECIAL])
@pytest.mark.parametrize("name", list(CAMS))
def test_marks_are_dark_discs_of_two_sizes(name, target):
    cam = CAMS[name]
    check_marks(cam, facing_pose(cam, (420, 180), 140), target)


def check_marks(cam, M, target):
    """The two marks are dark blobs inside the ball, mark 0 the larger, centred on their projections."""
    img = render(cam, M, target)
    t = truth(cam, M, target)
    ball = img > 60
    region = np.zeros(img.shape, np.uint8)
    cs, _ = cv2.findContours(ball.view(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(region, [max(cs, key=cv2.contourArea)], -1, 1, cv2.FILLED)
    dark = (region > 0) & ~ball
    n, lab, stats, cent = cv2.connectedComponentsWithStats(dark.view(np.uint8))
    assert n == 3                                                 # background + two marks
    order = np.argsort(-stats[1:, 4]) + 1
    for i, k in enumerate(order):                                 # mark 0 larger than mark 1
        assert np.linalg.norm(cent[k] - t["mark_pixels"][i]) < 0.1 * np.sqrt(stats[k, 4])
    assert stats[order[0], 4] > 2 * stats[order[1], 4]


def test_backgrounds_distractors_rgb_noise_blur():
    cam = CAMS["perspective"]
    M = facing_pose(cam, (320, 240), 90)
    uni = render(cam, M, R)
    tex = render(cam, M, R, RenderOptions(background="textured"))
    clu = render(cam, M, R, RenderOptions(background="cluttered", background_seed=3))
    assert np.ptp(uni[:40, :40]) == 0 and np.ptp(tex[:, :200]) > 10 and not np.array_equal(tex, clu)
    assert np.array_equal(clu, render(cam, M, R, RenderOptions(background="cluttered", background_seed=3)))
    M2 = M.copy()
    M2[:3, 3] += [0.01, 0.0, 0.0]                                 # the camera moved: the background too
    assert not np.array_equal(tex[:, :150], render(cam, M2, R, RenderOptions(background="textured"))[:, :150])
    dis = render(cam, M, R, RenderOptions(distractors=(Distractor((0.05, 0.0, 0.0), 0.01, (0.5, 0.5, 0.5)),)))
    assert np.count_nonzero(dis != uni) > 300
    red = render(cam, M, R, RenderOptions(rgb=True, colour=(0.9, 0.1, 0.1)))
    assert red.shape == (480, 640, 3) and red.dtype == np.uint8
    assert red[240, 320, 0] > 150 and red[240, 320, 2] < 60           # RGB order
    o = RenderOptions(noise_sigma=2.0, noise_seed=5)
    a, b, c = render(cam, M, R, o), render(cam, M, R, o), render(cam, M, R, o, frame=1)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert np.std(a[:100, :100].astype(float) - uni[:100, :100]) == pytest.approx(2.0, rel=0.1)
    blur = render(cam, M, R, RenderOptions(blur_sigma=1.5))
    steepest = [np.abs(np.diff(x.astype(int), axis=1)).max() for x in (blur, uni)]
    assert steepest[0] < 0.6 * steepest[1]


def test_scene_wrapper_and_truth():
    cam = CAMS["unified"]
    M = facing_pose(cam, (300, 260), 100)
    sc = Scene(cam, CC, RenderOptions(rgb=True))
    assert np.array_equal(sc.render(M), render(cam, M, CC, RenderOptions(rgb=True)))
    t = sc.truth(M)
    np.testing.assert_allclose(t["s"], M[:3, 3] / R)
    np.testing.assert_allclose(np.linalg.norm(t["mark_directions"], axis=1), 1.0)


@pytest.mark.parametrize("kw, field", [
    (dict(ambient=1.5), "ambient"), (dict(colour=(2, 0, 0)), "colour"), (dict(light=(0, 0, 0)), "light"),
    (dict(background="stars"), "background"), (dict(supersampling=0), "supersampling"),
    (dict(noise_sigma=-1.0), "noise_sigma"), (dict(blur_sigma=float("nan")), "blur_sigma"),
    (dict(mark_radius=(0.0, 1.0)), "mark_radius"), (dict(distractors=("ball",)), "distractors"),
])
def test_bad_options(kw, field):
    with pytest.raises(ValueError, match=field):
        render(CAMS["perspective"], facing_pose(CAMS["perspective"], (320, 240), 80), R, RenderOptions(**kw))


def test_bad_pose_camera_target():
    cam = CAMS["perspective"]
    with pytest.raises(ValueError, match="cMo"):
        render(cam, np.eye(3), R)
    bad = np.eye(4)
    bad[:3, :3] *= 2
    with pytest.raises(ValueError, match="orthonormal"):
        render(cam, bad, R)
    with pytest.raises(ValueError, match="batched"):
        render(PerspectiveCamera(np.array([800.0, 810.0]), 800.0, 320.0, 240.0), np.eye(4), R)
    with pytest.raises(ValueError, match="target"):
        render(cam, np.eye(4), "ball")


def test_ball_out_of_view_and_camera_inside():
    cam = CAMS["perspective"]
    M = np.eye(4)
    M[:3, 3] = [0, 0, -1.0]                                       # behind the camera
    assert np.ptp(render(cam, M, R)) == 0
    M[:3, 3] = [0, 0, 0.01]                                       # the camera inside the ball
    assert render(cam, M, R).min() > 100


# --------------------------------------------------------------------------------------------------
# the compiled kernels (numba, optional) and the NumPy path
render_module = importlib.import_module("spherevs.imaging.render")   # the package attribute is the function
HAVE_NUMBA = render_kernels.kernels() is not None
DISTORTED = UnifiedCamera(500.0, 500.0, 320.0, 240.0, xi=0.3, phi=1.3, k1=-0.1, k2=0.01, p1=0.001)


@pytest.fixture(params=["compiled", "numpy"])
def engine(request, monkeypatch):
    """Run a test with the compiled kernels (skipped without numba) and with the NumPy path."""
    if request.param == "compiled" and not HAVE_NUMBA:
        pytest.skip("numba is not installed")
    monkeypatch.setattr(render_kernels, "ENABLED", request.param == "compiled")
    return request.param


def render_with(enabled, *args, **kw):
    old = render_kernels.ENABLED
    render_kernels.ENABLED = enabled
    try:
        return render(*args, **kw)
    finally:
        render_kernels.ENABLED = old


@pytest.mark.parametrize("name", list(CAMS) + ["distorted"])
def test_engine_coverage_and_marks(name, engine):
    """Both engines: a flat ball's coverage has the analytic area, and the two marks are found."""
    cam = DISTORTED if name == "distorted" else CAMS[name]
    M = facing_pose(cam, (450, 330), 110)
    img = render(cam, M, R, flat_options()).astype(float) / 255.0
    poly = cam.project(contour_on_sphere(M[:3, 3], R, 2000)).astype(np.float32)
    assert img.sum() == pytest.approx(cv2.contourArea(poly), rel=2e-3)
    check_marks(cam, M, CC)
    check_marks(cam, M, SPECIAL)
    tex = render(cam, M, CC, RenderOptions(background="cluttered", rgb=True, light=(0.2, -0.3, -1.0)))
    assert tex.shape == (480, 640, 3) and np.ptp(tex) > 100


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba is not installed")
@pytest.mark.parametrize("name", list(CAMS) + ["distorted"])
def test_compiled_kernels_equal_the_numpy_path(name):
    """Same formulas, float64 pixel by pixel instead of a float32 box: the images agree to a grey level,
    on a few pixels next to a rounding boundary."""
    cam = DISTORTED if name == "distorted" else CAMS[name]
    cases = [(R, None), (CC, None), (SPECIAL, RenderOptions(rgb=True, colour=(0.9, 0.3, 0.2))),
             (CC, RenderOptions(light=(0.3, -0.5, -1.0), supersampling=4)),
             (CC, RenderOptions(supersampling=1, ambient=0.3, background="textured",
                                distractors=(Distractor((0.03, 0.01, 0.02), 0.01, (0.5, 0.5, 0.5)),)))]
    for pixel, diam in (((400, 200), 100), ((120, 380), 45), ((3, 240), 80), ((600, 30), 150)):
        M = facing_pose(cam, pixel, diam)
        for target, opt in cases:
            a = render_with(True, cam, M, target, opt).astype(int)
            b = render_with(False, cam, M, target, opt).astype(int)
            d = np.abs(a - b)
            assert d.max() <= 1 and np.count_nonzero(d) <= 60, (pixel, diam, opt, np.count_nonzero(d))


def test_renders_without_numba(monkeypatch):
    """With numba absent (its import fails) the NumPy path draws the same image as ENABLED = False."""
    monkeypatch.setitem(sys.modules, "numba", None)
    monkeypatch.setattr(render_kernels, "_STATE", {})
    assert render_kernels.kernels() is None and not render_kernels.available()
    cam = CAMS["fisheye"]
    M = facing_pose(cam, (400, 200), 100)
    img = render(cam, M, CC, RenderOptions(noise_sigma=2.0))
    monkeypatch.setattr(render_kernels, "ENABLED", False)
    assert np.array_equal(img, render(cam, M, CC, RenderOptions(noise_sigma=2.0)))


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba is not installed")
@pytest.mark.parametrize("name", list(CAMS))
def test_compiled_lift_is_exact(name):
    cam = CAMS[name]
    ext = render_module._extras(cam)
    lift1 = render_kernels._lift1
    rng = np.random.default_rng(1)
    uv = rng.uniform([-1, -1], [640, 480], (300, 2))
    got = np.array([lift1(u, v, ext.cam, ext.tu) for u, v in uv])
    np.testing.assert_allclose(got, lift_points(cam, uv), atol=1e-13)


@pytest.mark.parametrize("name", list(CAMS) + ["distorted"])
def test_padded_float64_ray_table(name):
    cam = DISTORTED if name == "distorted" else CAMS[name]
    r64, ou, ov = render_module._rays64(cam, tables(cam))
    assert r64.shape == (3, 482, 642) and r64.dtype == np.float64 and ou == ov == -1
    for u, v in ((-1, -1), (640, 480), (0, 0), (639, 479), (321, 17), (-1, 300)):
        np.testing.assert_allclose(r64[:, v - ov, u - ou], lift_points(cam, np.array([u, v], float)), atol=1e-15)
    reg, ou, ov = render_module._rays64(cam, tables(cam), 300, 200, 340, 230)   # the same, region by region
    assert reg is r64


def test_large_cameras_lift_each_box(engine, monkeypatch):
    """Above RAYS64_MAX_PIXELS the exact rays of each ball's box are lifted on demand: the same image."""
    cam = CAMS["fisheye"]
    M = facing_pose(cam, (400, 200), 100)
    full = render(cam, M, CC)
    monkeypatch.setattr(render_module, "RAYS64_MAX_PIXELS", 1000)
    reg, ou, ov = render_module._rays64(cam, tables(cam), 300, 200, 340, 230)
    assert reg.shape == (3, 30, 40) and (ou, ov) == (300, 200)
    np.testing.assert_allclose(reg[:, 7, 5], lift_points(cam, np.array([305.0, 207.0])), atol=1e-15)
    assert np.array_equal(render(cam, M, CC), full)


# --------------------------------------------------------------------------------------------------
# sensor noise
def test_sensor_noise_is_standard_normal_and_reproducible():
    """The noise bank's windows: i.i.d. standard normal within a frame (moments, quantiles, no
    correlation with the neighbours or with the next frame at the same pixel), reproducible from
    (seed, frame)."""
    from spherevs.imaging.render import NOISE_BANK_SIZE, sensor_noise
    shape = (480, 640)
    z = sensor_noise(shape, 5, 0).astype(float)
    n = z.size
    assert z.shape == shape
    assert abs(z.mean()) < 4 / np.sqrt(n)                          # mean 0
    assert z.std() == pytest.approx(1.0, abs=5 / np.sqrt(2 * n))   # std 1
    assert np.mean((z - z.mean()) ** 4) / z.var() ** 2 == pytest.approx(3.0, abs=0.05)   # kurtosis
    for q, p in ((1.0, 0.682689), (2.0, 0.954500), (3.0, 0.997300)):
        assert np.mean(np.abs(z) < q) == pytest.approx(p, abs=4 * np.sqrt(p * (1 - p) / n))
    assert abs(np.mean(z[:, 1:] * z[:, :-1])) < 4 / np.sqrt(n)     # neighbours uncorrelated
    assert abs(np.mean(z[1:] * z[:-1])) < 4 / np.sqrt(n)
    frames = np.stack([sensor_noise(shape, 5, k) for k in range(1, 40)]).astype(float)
    assert abs(np.mean(frames[1:] * frames[:-1])) < 4 / np.sqrt(frames[1:].size)   # frame to frame
    assert abs(np.mean(frames.mean(0))) < 4 / np.sqrt(frames.size)
    assert frames.mean(0).std() == pytest.approx(1 / np.sqrt(39), rel=0.02)   # the pixels' means average out
    assert np.array_equal(sensor_noise(shape, 5, 0), z) and not np.array_equal(sensor_noise(shape, 6, 0), z)
    big = (NOISE_BANK_SIZE // 2 // 1000 + 1, 1000)                 # more than half the bank: fresh samples
    zb = sensor_noise(big, 1, 2).astype(float)
    assert abs(zb.mean()) < 4 / np.sqrt(zb.size) and zb.std() == pytest.approx(1.0, abs=0.01)
    assert np.array_equal(sensor_noise(big, 1, 2), zb)


@pytest.mark.parametrize("sigma", [0.5, 2.0, 8.0])
def test_rendered_noise_has_the_given_sigma(sigma):
    """On a uniform background of an integer grey level (102): the image minus the noise-free image
    has mean 0 and the standard deviation sqrt(sigma^2 + 1/12) (the 8-bit rounding); frames differ,
    seeds reproduce."""
    cam = CAMS["perspective"]
    M = facing_pose(cam, (600, 40), 40)
    o = RenderOptions(background_colour=(0.4, 0.4, 0.4), noise_sigma=sigma, noise_seed=9)
    clean = render(cam, M, R, RenderOptions(background_colour=(0.4, 0.4, 0.4)))[200:, :500].astype(float)
    assert np.all(clean == 102)
    for frame in (0, 1, 7):
        d = render(cam, M, R, o, frame)[200:, :500] - clean
        assert abs(d.mean()) < 5 * sigma / np.sqrt(d.size) + 0.01
        assert d.std() == pytest.approx(np.sqrt(sigma ** 2 + 1 / 12), rel=0.02)
    assert np.array_equal(render(cam, M, R, o, 3), render(cam, M, R, o, 3))
    assert not np.array_equal(render(cam, M, R, o, 3), render(cam, M, R, o, 4))


# --------------------------------------------------------------------------------------------------
# helpers of the fast paths
def test_clutter_tiles_equal_the_brute_force():
    """The clutter is painted tile by tile (culled by bounding boxes): the same as testing every pixel."""
    from spherevs.geometry import exp_so3
    rng = np.random.default_rng(1)
    odd = PerspectiveCamera(500.0, 500.0, 150.0, 100.0, width=301, height=203)   # tiles cut by the border
    painted = 0
    for cam in (CAMS["perspective"], CAMS["fisheye"], odd):
        tab = tables(cam)
        h4, w4 = tab.coarse_rays.shape[:2]
        for _ in range(6):
            M = facing_pose(cam, rng.uniform([0, 0], [cam.width, cam.height]), rng.uniform(30, 200))
            M[:3, :3] = M[:3, :3] @ exp_so3(rng.normal(size=3) * 0.5)
            wdir = tab.coarse_rays.reshape(-1, 3) @ M[:3, :3].astype(np.float32)
            c = -M[:3, :3].T @ M[:3, 3]
            with np.errstate(all="ignore"):
                lam = np.float32(0.5 - c[2]) / wdir[:, 2]
            on = np.isfinite(lam) & (lam > 0)
            lam[~on] = 0
            x, y = wdir[:, 0] * lam + np.float32(c[0]), wdir[:, 1] * lam + np.float32(c[1])
            for seed in range(3):
                _, _, shapes, boxes = render_module._texture(seed, False)
                a = np.zeros((x.size, 1), np.float32)
                b = a.copy()
                render_module._clutter(a, x, y, on, shapes, boxes, h4, w4)
                for kind, prm, level in shapes:
                    xs, ys = x - prm[0], y - prm[1]
                    if kind == "rect":
                        aa, bb, co, si = prm[2:]
                        inside = (np.abs(xs * co + ys * si) <= aa) & (np.abs(-xs * si + ys * co) <= bb)
                    else:
                        inside = xs ** 2 + ys ** 2 <= prm[2] ** 2
                    b[inside & on] = level
                assert np.array_equal(a, b)
                painted += np.count_nonzero(b)
    assert painted > 1000


def test_scalar_bounding_box_helpers_equal_projection():
    from spherevs.projection import min_msz_on_contour
    rng = np.random.default_rng(3)
    for cam in (CAMS["perspective"], CAMS["unified"], CAMS["para"]):
        for _ in range(300):
            C = rng.normal(size=3) * 0.3 + [0, 0, 0.2]
            r = rng.uniform(0.005, 0.05)
            d = float(np.linalg.norm(C))
            if d <= r:
                continue
            assert render_module._min_msz(C, r, d) == pytest.approx(float(min_msz_on_contour(C, r)), abs=1e-12)
            if float(min_msz_on_contour(C, r)) + cam.xi <= 1e-6:
                continue
            g = pixel_moments(C, r, cam)
            np.testing.assert_allclose(render_module._conic_box_moments(C, r, cam), g[[0, 1, 2, 4]],
                                       rtol=1e-9, atol=1e-9)
    C = np.array([0.05, -0.02, 0.3])
    np.testing.assert_allclose(render_module._contour64(C, 0.02), contour_on_sphere(C, 0.02, 64), atol=1e-15)
