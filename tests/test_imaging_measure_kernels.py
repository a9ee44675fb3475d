"""Measurement from pixels: calibration independence of the pixel moments, and the compiled kernels
(spherevs.imaging._measure_kernels, numba) against the NumPy/OpenCV path."""
import sys

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from test_imaging_measure import (
    CAMS,
    CC,
    DIAMETERS,
    FUZZ_CAM,
    FUZZ_CAM_FISH,
    PIXELS,
    SPECIAL,
    R,
    fuzz_images,
    pose,
)

from spherevs.imaging import _measure_kernels as K
from spherevs.imaging.measure import MeasureOptions, measure
from spherevs.imaging.render import RenderOptions, render
from spherevs.measurement import visibility
from spherevs.projection import pixel_moments

ME = sys.modules["spherevs.imaging.measure"]
#: the paper's Fig 10 calibration errors: px +35%, py -47%, u0 -25%, v0 +57%
FIG10 = dict(px=0.35, py=-0.47, u0=-0.25, v0=0.57)


def moment_error(m, ref):
    """Largest relative deviation of pixel moments: centroid over the size, n_ij over their trace."""
    tr = ref[2] + ref[4]
    return max(np.max(np.abs(m[:2] - ref[:2])) / np.sqrt(tr), np.max(np.abs(m[2:] - ref[2:])) / tr)


@pytest.fixture(params=["compiled", "numpy"])
def path(request, monkeypatch):
    if request.param == "compiled" and not K.available():
        pytest.skip("numba is not installed")
    if request.param == "numpy":
        monkeypatch.setattr(K, "ENABLED", False)
    return request.param


@pytest.mark.parametrize("name", ["perspective", "unified_xi0.8", "paracatadioptric"])
def test_pixel_moments_do_not_depend_on_the_calibration(name, path):
    """The pixel moments of the ball region are a property of the image: measured with the Fig 10
    calibration errors they equal those measured with the true camera (to 1e-4 relative; they are in
    fact the same numbers) and the analytic pixel moments of the true camera (derivations §4)."""
    cam = CAMS[name]
    bad = cam.with_errors(**FIG10)
    worst_true, worst_bad, n = 0.0, 0.0, 0
    for k, (px, diam) in enumerate((p, d) for p in PIXELS for d in DIAMETERS):
        M = pose(cam, px, diam)
        if visibility(cam, M[:3, 3], R) != 0:
            continue
        for noise in (0.0, 2.0):
            img = render(cam, M, R, RenderOptions(noise_sigma=noise, noise_seed=k))
            # (the limb check is off for the wrong camera: lifted with it, the limb is no small circle)
            rt, rb = measure(img, cam, R), measure(img, bad, R, MeasureOptions(limb=False))
            if not rt.ok:                                          # e.g. near the dead zone
                continue
            if not rb.ok:                                          # the wrong dead zone may clip it
                assert rb.reason == "ball_clipped" and name == "paracatadioptric"
                continue
            n += 1
            worst_bad = max(worst_bad, moment_error(rb.moments, rt.moments))
            if noise == 0.0:
                worst_true = max(worst_true, moment_error(rt.moments, pixel_moments(M[:3, 3], R, cam)))
    assert n >= 30
    assert worst_bad <= 1e-4
    assert worst_true <= 1e-3
    print(f"\n{name} ({path}): wrong calibration vs true {worst_bad:.1e}, true vs analytic {worst_true:.1e}")


def test_wrong_calibration_changes_only_the_step_to_s():
    """With the wrong camera only eq (20) and eqs (13)-(16) differ: s from the same moments."""
    from spherevs.features import s_from_moments
    from spherevs.projection import moments_to_normalised
    cam = CAMS["perspective"]
    bad = cam.with_errors(**FIG10)
    M = pose(cam, PIXELS[4], 120)
    rb = measure(render(cam, M, R), bad, R, MeasureOptions(limb=False))
    s = s_from_moments(moments_to_normalised(rb.moments, bad.ax, bad.ay, bad.u0, bad.v0), bad.xi)
    np.testing.assert_allclose(rb.s, s, rtol=1e-12)


# --------------------------------------------------------------------------------------------------
# compiled kernels = NumPy/OpenCV path
needs_numba = pytest.mark.skipif(K.numba is None, reason="numba is not installed")


def both(monkeypatch, *args, **kw):
    """The measurement by the compiled kernels and by the NumPy path."""
    a = measure(*args, **kw)
    monkeypatch.setattr(K, "ENABLED", False)
    b = measure(*args, **kw)
    monkeypatch.setattr(K, "ENABLED", True)
    return a, b


def assert_same(a, b, rtol=1e-9):
    assert (a.status, a.reason, a.route, a.clipped) == (b.status, b.reason, b.route, b.clipped)
    for f in ("s", "moments", "contour"):
        x, y = getattr(a, f), getattr(b, f)
        assert (x is None) == (y is None), f
        if x is not None:
            assert x.shape == y.shape, f
            np.testing.assert_allclose(x, y, rtol=rtol, atol=rtol * max(1.0, float(np.abs(y).max())), err_msg=f)
    assert len(a.marks) == len(b.marks)
    for m, n in zip(a.marks, b.marks):
        np.testing.assert_allclose(m.direction, n.direction, rtol=rtol, atol=rtol)
        np.testing.assert_allclose(m.pixel, n.pixel, rtol=rtol, atol=1e-7)
    np.testing.assert_allclose(a.area, b.area, rtol=rtol)


@needs_numba
@pytest.mark.parametrize("name", list(CAMS))
def test_compiled_equals_numpy_on_renders(name, monkeypatch):
    cam = CAMS[name]
    cases = [(pose(cam, PIXELS[0], 60), R, RenderOptions(), MeasureOptions()),
             (pose(cam, PIXELS[3], 150), R, RenderOptions(noise_sigma=2.0), MeasureOptions()),
             (pose(cam, PIXELS[1], 90, facing=True), CC, RenderOptions(noise_sigma=2.0),
              MeasureOptions(marks=2, mark_on_surface=(True, False))),
             (pose(cam, PIXELS[5], 120, facing=True), SPECIAL, RenderOptions(), MeasureOptions(marks=2)),
             (pose(cam, PIXELS[2], 110), R, RenderOptions(blur_sigma=1.0), MeasureOptions(psf_sigma=1.0)),
             (pose(cam, PIXELS[4], 80), R, RenderOptions(background="textured"), MeasureOptions(route="contour")),
             (pose(cam, PIXELS[4], 80), R, RenderOptions(light=(1.0, -2.0, -1.0), ambient=0.2), MeasureOptions()),
             (pose(cam, PIXELS[0], 70), R, RenderOptions(), MeasureOptions(refine=1, h2="lambda_min"))]
    for M, target, ro, mo in cases:
        img = render(cam, M, target, ro)
        a, b = both(monkeypatch, img, cam, R, mo)
        assert_same(a, b)
    # clipped at the border (the contour route on the visible arc)
    M = np.eye(4)
    M[:3, 3] = cam.lift(np.array([615.0, 240.0])) * 0.3 if name != "fisheye" else cam.lift(np.array([600.0, 240.0])) * 0.3
    a, b = both(monkeypatch, render(cam, M, R), cam, R, MeasureOptions(route="contour"))
    assert_same(a, b)


@needs_numba
@settings(max_examples=80, deadline=None, suppress_health_check=list(HealthCheck))
@given(fuzz_images())
def test_compiled_equals_numpy_fuzz(img):
    for cam in (FUZZ_CAM, FUZZ_CAM_FISH):
        for opt in (MeasureOptions(min_area=20.0), MeasureOptions(min_area=20.0, marks=2, route="contour")):
            try:
                a = measure(img, cam, R, opt)
            except ValueError:
                continue
            K.ENABLED = False
            try:
                b = measure(img, cam, R, opt)
            finally:
                K.ENABLED = True
            # a limb-route result comes out of an iterative robust fit (IRLS + the profile model) whose
            # sums the two routes order differently; on these tiny, ill-conditioned fuzz frames (a 48 x 36
            # ball cut by blobs, rms ~0.3 px) that rounding reaches ~2e-5 px: 1e-6 there, 1e-7 elsewhere
            # (the rendered balls of test_limb_track agree to 1e-11)
            assert_same(a, b, rtol=1e-6 if a.route == "limb" else 1e-7)


def _random_masks(rng, h, w):
    filled = np.zeros((h, w), np.uint8)
    for _ in range(rng.integers(1, 4)):
        c = (int(rng.integers(-5, w + 5)), int(rng.integers(-5, h + 5)))
        ax = (int(rng.integers(1, w)), int(rng.integers(1, h)))
        cv2.ellipse(filled, c, ax, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    filled |= (rng.random((h, w)) < 0.02).astype(np.uint8)
    raw = filled & (rng.random((h, w)) > rng.choice([0.0, 0.05, 0.3])).astype(np.uint8)
    raw |= (rng.random((h, w)) < 0.01).astype(np.uint8)
    return filled, raw


@needs_numba
@pytest.mark.parametrize("psf", [0.0, 0.5, 1.3])
def test_zone_kernel_equals_opencv_morphology(psf, monkeypatch):
    """The run-based morphology gives OpenCV's erode/dilate exactly (borders included)."""
    rng = np.random.default_rng(int(10 * psf))
    opt = MeasureOptions(psf_sigma=psf)
    for trial in range(60):
        h, w = int(rng.integers(3, 70)), int(rng.integers(3, 70))
        filled, raw = _random_masks(rng, h, w)
        if not filled.any():
            continue
        roi = rng.uniform(0, 255, (h, w)).astype(np.float32)
        reg = ME._Region(int(rng.integers(0, 5)), int(rng.integers(0, 5)), roi, raw, filled, None, 0.0, 0.0, 0.0)
        tab = ME.tables(CAMS["paracatadioptric"] if trial % 2 else CAMS["perspective"])
        for interior in (True, False):
            a = ME._zone(reg, tab, opt, interior)
            monkeypatch.setattr(K, "ENABLED", False)
            b = ME._zone(reg, tab, opt, interior)
            monkeypatch.setattr(K, "ENABLED", True)
            keep = np.uint8(0xFF if interior else 0xFF ^ K.INTERIOR)
            fa, fb = a.flags & keep, b.flags & keep
            np.testing.assert_array_equal(fa, fb)
            L, nf, nb, nn = a.lists
            for k, (iy, ix) in enumerate(b.lists):
                np.testing.assert_array_equal(L[2 * k, :(nf, nb, nn)[k]], iy)
                np.testing.assert_array_equal(L[2 * k + 1, :(nf, nb, nn)[k]], ix)
            np.testing.assert_allclose(a.ME, b.ME, rtol=1e-12)
            m = opt.clip_margin                                    # the clipping decision, and the distance
            assert (a.dmin <= m) == (b.dmin <= m)                  # when it is clipped
            assert a.dmin == b.dmin or a.dmin > m
            assert (np.isnan(a.level) and np.isnan(b.level)) or abs(a.level - b.level) <= 1e-4 * abs(b.level)


@needs_numba
def test_blob_kernel_equals_opencv():
    """Otsu's threshold and the 8-connected components as OpenCV (up to the label order)."""
    rng = np.random.default_rng(3)

    def canon(st):
        s = st[1:]
        return s[np.lexsort((s[:, 3], s[:, 2], s[:, 0], s[:, 1], -s[:, 4]))]
    for trial in range(400):
        h, w = int(rng.integers(1, 60)), int(rng.integers(1, 60))
        kind = trial % 3
        if kind == 0:
            img = rng.integers(0, 256, (h, w)).astype(np.uint8)
        elif kind == 1:
            img = ((rng.random((h, w)) < rng.random()) * rng.integers(1, 256)).astype(np.uint8)
        else:
            img = np.zeros((h, w), np.uint8)
            for _ in range(int(rng.integers(0, 6))):
                cv2.circle(img, (int(rng.integers(-5, w + 5)), int(rng.integers(-5, h + 5))), int(rng.integers(1, 15)),
                           int(rng.integers(0, 256)), -1)
            img = np.clip(img + rng.normal(0, 3, (h, w)), 0, 255).astype(np.uint8)
        t8, b = cv2.threshold(img, 0, 1, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        st = cv2.connectedComponentsWithStats(b, connectivity=8)[2]
        t, st2 = K.blobs(img)
        assert t == int(t8)
        assert st.shape == st2.shape
        np.testing.assert_array_equal(canon(st), canon(st2))


def test_covered_part_closed_form_equals_quadrature():
    """Image mode: the closed-form integrals over a pixel's covered part (1, depth, mu) equal the
    quadrature of rays.covered_depths / _measure_kernels.covered_np."""
    from spherevs.imaging.rays import covered_depths
    rng = np.random.default_rng(0)
    n = 5000
    t = rng.uniform(0, 2 * np.pi, n)
    mx, my = np.cos(t), np.sin(t)
    mx[:50], my[:50] = 1.0, 0.0
    dc = rng.uniform(-1, 1, n) * 0.5 * (np.abs(mx) + np.abs(my))
    G = 1 / rng.uniform(5, 200, n)
    W, Md, Mmu = K.covered_moments_np(dc, mx, my, G)
    for dk, wk in (covered_depths(dc, mx, my), K.covered_np(dc, mx, my)):
        np.testing.assert_allclose(W, wk.sum(1), atol=1e-12)
        np.testing.assert_allclose(Md, (wk * dk).sum(1), atol=1e-12)
        q = 1 - G[:, None] * dk
        np.testing.assert_allclose(Mmu, (wk * np.sqrt(np.clip(1 - q * q, 0, None))).sum(1), atol=5e-5)
