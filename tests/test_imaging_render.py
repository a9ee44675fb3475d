"""The ray-casting renderer (spherevs.imaging.render) and the per-camera ray tables."""
import time

import cv2
import numpy as np

from spherevs.imaging.bench import R as BENCH_R, bench_pose
import pytest

from spherevs.cameras import FisheyeCamera, PerspectiveCamera, UnifiedCamera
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
    M = facing_pose(cam, (420, 180), 140)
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


def test_render_time_is_reported():
    cam = CAMS["perspective"]
    M = facing_pose(cam, (320, 240), 100)
    render(cam, M, CC)
    ts = []
    for _ in range(15):
        t0 = time.perf_counter()
        render(cam, M, CC)
        ts.append(time.perf_counter() - t0)
    print(f"\nrender 640x480, CC target 100 px: {1e3 * min(ts):.2f} ms (best of 15)")
    assert min(ts) < 0.05                                         # a loose bound; the budget is in bench
