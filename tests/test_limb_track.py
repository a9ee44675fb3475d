"""The limb fit near a known limb in one call (spherevs.imaging.limb.fit_near_limb): the check of a
region result and the tracking mode, compiled and NumPy routes, and the tracking mode of measure()."""
import math

import numpy as np
import pytest

from spherevs.cameras import PerspectiveCamera
from spherevs.imaging.accuracy import ACCURACY_CAMERAS
from spherevs.imaging.bench import bench_pose
from spherevs.imaging.limb import fit_near_limb, px_scale
from spherevs.imaging.measure import MeasureOptions, measure
from spherevs.imaging.rays import tables
from spherevs.imaging.render import RenderOptions, render

R = 0.02


def rel(a, b):
    return float(np.linalg.norm(np.asarray(a) - b) / np.linalg.norm(b))


def _gray(img):
    def win(x0, y0, x1, y1):
        return np.ascontiguousarray(img[y0:y1, x0:x1], np.float32)
    return win


def _both(monkeypatch, *args, **kw):
    from spherevs.imaging import _measure_kernels
    out = []
    for enabled in (True, False):
        monkeypatch.setattr(_measure_kernels, "ENABLED", enabled)
        out.append(fit_near_limb(*args, **kw))
    return out


def _assert_same(a, b):
    (f, ra, ca), (g, rb, cb) = a, b
    assert ra == pytest.approx(rb, rel=1e-12) and ca == cb
    assert (f.s is None) == (g.s is None)
    if f.s is None:
        return
    assert rel(f.s, g.s) < 1e-11
    for k in ("used", "visible", "falling", "span", "grouped", "outer"):
        assert getattr(f, k) == pytest.approx(getattr(g, k), abs=1e-12), k
    for k in ("rms", "contrast", "radius_px"):
        assert getattr(f, k) == pytest.approx(getattr(g, k), rel=1e-9), k
    np.testing.assert_allclose(f.points, g.points, atol=1e-9)


def limb_frames(cam):
    """The camera's tables, the truth s, a blurred noisy 90 px ball, the same ball with a dark bar over
    a third of it, and a prediction of the ball 4 px away."""
    tab = tables(cam)
    M = bench_pose(cam, (300.0, 220.0), 90.0, radius=R, facing=False)
    s = M[:3, 3] / R
    img = render(cam, M, R, RenderOptions(noise_sigma=1.5, blur_sigma=1.0)).astype(np.float32)
    occ = img.copy()
    occ[:, int(cam.project(s)[0]) + 25:] = 20.0
    moved = bench_pose(cam, (296.0, 222.0), 90.0, radius=R, facing=False)[:3, 3] / R
    return tab, s, img, occ, moved


@pytest.mark.parametrize("name", list(ACCURACY_CAMERAS))
def test_compiled_near_fit_equals_the_numpy_route(name, monkeypatch):
    """One compiled call (pixel scale, segments, fit, short refit, clipping) gives the NumPy route's
    numbers: the check of a region result (3 px, profile model), the tracking search (8 px without
    the model, then 3 px with it) from a prediction 4 px off, an occluded ball, and a ball cut by the
    image border (clipped); each lands within 3e-3 of the truth."""
    from spherevs.imaging import _limb_kernels
    if not _limb_kernels.available():
        pytest.skip("numba is not installed")
    cam = ACCURACY_CAMERAS[name]
    tab, s, img, occ, moved = limb_frames(cam)
    Me = bench_pose(cam, (600.0, 240.0), 90.0, radius=R, facing=False)
    se = Me[:3, 3] / R
    edge = render(cam, Me, R, RenderOptions(noise_sigma=1.5, blur_sigma=1.0)).astype(np.float32)
    common = dict(min_step=4.0, psf_sigma=1.0)
    track = dict(passes=(8.0, 4.0, 2.0, 1.0), model=False, refit_px=3.0, **common)
    cases = [(img, s * 1.003, s, 3.0, common, False), (occ, s * 0.998, s, 3.0, common, False),
             (img, moved, s, 8.0, track, False), (edge, se * 1.002, se, 8.0, track, True)]
    for im, s0, truth, w, kw, clipped in cases:
        a, b = _both(monkeypatch, _gray(im), cam, tab.valid, tab.edge_distance, s0, w, **kw)
        _assert_same(a, b)
        assert b[0].s is not None and rel(b[0].s, truth) < 3e-3
        if clipped:                                              # (the others may touch a dead zone)
            assert b[2]


def test_near_fit_when_the_limb_does_not_project(monkeypatch):
    """A seed behind a perspective camera: no fit, no pixel scale (both routes)."""
    cam = PerspectiveCamera(800.0, 800.0, 320.0, 240.0)
    tab = tables(cam)
    img = np.zeros((480, 640), np.float32)
    for f, rpx, clipped in _both(monkeypatch, _gray(img), cam, tab.valid, tab.edge_distance,
                                 np.array([0.0, 0.0, -5.0]), 8.0):
        assert (f is None or f.s is None) and clipped


@pytest.mark.parametrize("name", list(ACCURACY_CAMERAS))
def test_px_scale_against_the_projected_limb(name):
    """The limb radius of px_scale is the mean distance (px) from the projected centre to projected
    limb points written here independently (at azimuths 0 and 90 degrees, from cross products); its
    angle per px is the finite difference of the projected limb radius over the cone angle."""
    cam = ACCURACY_CAMERAS[name]
    s = bench_pose(cam, (330.0, 250.0), 80.0, radius=R, facing=False)[:3, 3] / R
    sc, rpx = px_scale(cam, s)
    o = s / np.linalg.norm(s)
    a = math.asin(1 / np.linalg.norm(s))
    u = np.cross(o, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(o, u)
    c = cam.project(o)
    radius = [np.linalg.norm(cam.project(math.cos(a) * o + math.sin(a) * e) - c) for e in (u, v)]
    assert rpx == pytest.approx(np.mean(radius), rel=1e-9)
    h = 1e-4
    grow = [np.linalg.norm(cam.project(math.cos(a + h) * o + math.sin(a + h) * e)
                           - cam.project(math.cos(a) * o + math.sin(a) * e)) for e in (u, v)]
    assert sc == pytest.approx(h / np.mean(grow), rel=2e-2)


@pytest.mark.parametrize("name", list(ACCURACY_CAMERAS))
def test_tracking_mode_finds_the_ball_from_a_prediction(name):
    """measure(..., prediction=) from a prediction about 5 px off: the limb fit (route 'limb', clear),
    within 1.5e-3 of the pose's s on a clean 100 px ball; with marks asked for, the region route."""
    cam = ACCURACY_CAMERAS[name]
    M = bench_pose(cam, (400.0, 200.0), 100.0, radius=R, facing=False)
    s = M[:3, 3] / R
    pred = bench_pose(cam, (404.0, 203.0), 97.0, radius=R, facing=False)[:3, 3] / R
    img = render(cam, M, R)
    r = measure(img, cam, R, prediction=pred)
    assert r.ok and r.route == "limb" and r.occlusion == "clear", r
    assert rel(r.s, s) < 1.5e-3
    np.testing.assert_allclose(r.O, R * r.s)
    m = measure(img, cam, R, MeasureOptions(marks=1), prediction=pred)
    assert m.route != "limb"


def test_tracking_mode_far_prediction_falls_back_to_the_full_search():
    """A prediction 40 px away from the ball (outside the 8 px search): the full search still finds it."""
    cam = ACCURACY_CAMERAS["perspective"]
    M = bench_pose(cam, (400.0, 200.0), 100.0, radius=R, facing=False)
    s = M[:3, 3] / R
    pred = bench_pose(cam, (300.0, 260.0), 100.0, radius=R, facing=False)[:3, 3] / R
    r = measure(render(cam, M, R), cam, R, prediction=pred)
    assert r.ok and r.route != "limb" and rel(r.s, s) < 1e-3


def test_near_fit_seeds_its_refit_with_the_model_when_needed(monkeypatch):
    """A ball 5 px from the prediction (sigma 1 noise): the search without the profile model does not
    settle (rms above 0.25 px), so the first fit is made again with it; both routes give the same
    numbers, within 1e-3 of the truth, on the whole limb."""
    from spherevs.imaging import _limb_kernels
    from spherevs.imaging.limb import fit_limb
    if not _limb_kernels.available():
        pytest.skip("numba is not installed")
    cam = PerspectiveCamera(600.0, 600.0, 320.0, 240.0)
    tab = tables(cam)
    prev = bench_pose(cam, (304.0, 240.0), 100, radius=R, facing=False)[:3, 3] / R
    M = bench_pose(cam, (309.0, 240.0), 100, radius=R, facing=False)
    s = M[:3, 3] / R
    img = render(cam, M, R, RenderOptions(noise_sigma=1.0, noise_seed=2)).astype(np.float32)
    sc, _ = px_scale(cam, prev)
    bare = fit_limb(img, cam, tab.valid, prev, 8 * sc, 8 * sc, n_rays=64, hypotheses=0, min_step=4.0,
                    passes=(8.0, 4.0, 2.0, 1.0), model=False)
    assert bare.rms > 0.25 or bare.used < 0.85
    a, b = _both(monkeypatch, _gray(img), cam, tab.valid, tab.edge_distance, prev, 8.0, passes=(8.0, 4.0, 2.0, 1.0),
                 refit_px=3.0, min_step=4.0)
    _assert_same(a, b)
    assert rel(b[0].s, s) < 1e-3 and b[0].used > 0.95 and not b[2]
