"""Tests of spherevs.projection (dome-hat contour, image conic eq 12, analytic moments) and of
spherevs.measurement (visibility reason codes, image_sphere). derivations §2-4 and 12."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from spherevs import projection as pj
from spherevs.cameras import FisheyeCamera, PerspectiveCamera, UnifiedCamera
from spherevs.measurement import LOST_REASONS, image_sphere, visibility

XIS = [0.0, 0.5, 0.8, 1.0]


# --------------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------------

def sphere_from(r, dist, beta, az):
    """Sphere centre O with |O| = dist, angle beta to the optical axis and azimuth az; radius r*dist."""
    O = dist * np.array([math.sin(beta) * math.cos(az), math.sin(beta) * math.sin(az), math.cos(beta)])
    return O, r * dist


def visible_sphere(xi, r, dist, beta_frac, az, margin=0.1, beta_cap=math.pi):
    """A sphere whose whole contour has msz > -xi + margin (bounded image ellipse)."""
    alpha = math.asin(r)
    beta_max = min(math.acos(min(1.0, -xi + margin)) - alpha, beta_cap)
    assume(beta_max > 0)
    return sphere_from(r, dist, beta_frac * beta_max, az)


sphere_params = st.tuples(st.floats(0.02, 0.7), st.floats(0.1, 5.0), st.floats(0.0, 1.0),
                          st.floats(-math.pi, math.pi))


def conic_matrix(k):
    k0, k1, k2, k3, k4, k5 = k
    return np.array([[k0, k2, k3], [k2, k1, k4], [k3, k4, k5]])


def conic_residual(C, pts):
    """|x^T C x| / sum |terms| for homogeneous points x = (p, 1): 0 on the conic, scale-free."""
    x = np.concatenate([pts, np.ones(pts.shape[:-1] + (1,))], -1)
    val = np.einsum("...i,ij,...j->...", x, C, x)
    mag = np.einsum("...i,ij,...j->...", np.abs(x), np.abs(C), np.abs(x))
    return np.abs(val) / mag


def pixel_conic(k, cam):
    """C_p = A^T C_m A (derivations §3)."""
    A = np.array([[1 / cam.ax, 0, -cam.u0 / cam.ax], [0, 1 / cam.ay, -cam.v0 / cam.ay], [0, 0, 1.0]])
    return A.T @ conic_matrix(k) @ A


def polygon_moments(p):
    """Exact region moments of a closed polygon (Green's theorem): (gx, gy, n20, n11, n02), area."""
    x, y = p[:, 0], p[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    c = x * yn - xn * y
    a = c.sum() / 2
    m10 = ((x + xn) * c).sum() / 6
    m01 = ((y + yn) * c).sum() / 6
    m20 = ((x * x + x * xn + xn * xn) * c).sum() / 12
    m02 = ((y * y + y * yn + yn * yn) * c).sum() / 12
    m11 = ((x * yn + 2 * x * y + 2 * xn * yn + xn * y) * c).sum() / 24
    gx, gy = m10 / a, m01 / a
    return np.array([gx, gy, m20 / a - gx * gx, m11 / a - gx * gy, m02 / a - gy * gy]), abs(a)


def raster_moments(C, box, h):
    """Moments of {x : x^T C x has the sign it has at the box centre} sampled on an h-spaced grid."""
    (u_lo, u_hi), (v_lo, v_hi) = box
    u = np.arange(math.floor(u_lo / h) * h, u_hi + h, h)
    v = np.arange(math.floor(v_lo / h) * h, v_hi + h, h)
    U, V = np.meshgrid(u, v)
    Q = C[0, 0] * U * U + 2 * C[0, 1] * U * V + C[1, 1] * V * V + 2 * C[0, 2] * U + 2 * C[1, 2] * V + C[2, 2]
    uc, vc = 0.5 * (u_lo + u_hi), 0.5 * (v_lo + v_hi)
    qc = C[0, 0] * uc * uc + 2 * C[0, 1] * uc * vc + C[1, 1] * vc * vc + 2 * C[0, 2] * uc + 2 * C[1, 2] * vc + C[2, 2]
    mask = np.sign(Q) == np.sign(qc)
    # the region must not touch the sampled box (the whole ellipse is rasterised)
    assert not (mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())
    Um, Vm = U[mask], V[mask]
    gx, gy = Um.mean(), Vm.mean()
    du, dv = Um - gx, Vm - gy
    mom = np.array([gx, gy, np.mean(du * du), np.mean(du * dv), np.mean(dv * dv)])
    return mom, mask.sum() * h * h, mask, (u[0], v[0])


def assert_moments_close(a, b, rtol, what=""):
    """Relative agreement with the ellipse size as floor (so that n11 ~ 0 or g ~ 0 is fair)."""
    a, b = np.asarray(a), np.asarray(b)
    size2 = b[2] + b[4]                       # n20 + n02 = (semi-axes^2 sum)/4
    scale = np.array([math.sqrt(size2), math.sqrt(size2), size2, size2, size2])
    err = np.abs(a - b) / np.maximum(np.abs(b), scale)
    assert np.all(err < rtol), f"{what}: relative errors {err} (rtol {rtol})"


# --------------------------------------------------------------------------------------------------
# contour on the sphere (eqs 4-6)
# --------------------------------------------------------------------------------------------------

@settings(max_examples=50, deadline=None)
@given(st.floats(0.01, 0.99), st.floats(0.05, 50.0), st.floats(0.0, math.pi), st.floats(-math.pi, math.pi))
def test_contour_on_sphere_geometry(r, dist, beta, az):
    O, R = sphere_from(r, dist, beta, az)
    ms = pj.contour_on_sphere(O, R, n=97)
    assert ms.shape == (97, 3)
    KO = math.sqrt(O @ O - R * R)
    np.testing.assert_allclose(np.linalg.norm(ms, axis=-1), 1.0, atol=1e-14)            # |ms| = 1
    np.testing.assert_allclose(ms @ O, KO, rtol=1e-13, atol=1e-14 * dist)               # plane (5)
    # tangency: zero discriminant (4) and ray-to-centre distance R
    np.testing.assert_allclose((ms @ O) ** 2 - KO**2, 0.0, atol=1e-12 * dist**2)
    perp = O - (ms @ O)[:, None] * ms
    np.testing.assert_allclose(np.linalg.norm(perp, axis=-1), R, rtol=1e-9)
    # tangent point M = K_O ms lies on the sphere and OM is orthogonal to the ray
    M = KO * ms
    np.testing.assert_allclose(np.linalg.norm(M - O, axis=-1), R, rtol=1e-9)
    np.testing.assert_allclose(np.einsum("ij,ij->i", M - O, ms), 0.0, atol=1e-9 * dist)
    # circle of centre sqrt(1 - r^2) os and radius r; evenly spaced
    os = O / dist
    centre = math.sqrt(1 - r * r) * os
    np.testing.assert_allclose(np.linalg.norm(ms - centre, axis=-1), r, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(ms.mean(axis=0), centre, atol=1e-14)
    chords = np.linalg.norm(ms - np.roll(ms, 1, axis=0), axis=-1)
    np.testing.assert_allclose(chords, 2 * r * math.sin(math.pi / 97), rtol=1e-10)


def test_contour_on_sphere_batch_and_radius_array():
    O = np.array([[[0.0, 0.0, 1.0], [0.3, -0.2, 0.8], [1.0, 0.0, 0.0]],
                  [[0.0, 1.0, 0.0], [-0.5, 0.1, -0.2], [0.0, 0.0, -2.0]]])
    R = np.array([[0.1, 0.2, 0.3], [0.05, 0.1, 0.5]])
    ms = pj.contour_on_sphere(O, R, n=16)
    assert ms.shape == (2, 3, 16, 3)
    for idx in np.ndindex(2, 3):
        np.testing.assert_allclose(ms[idx], pj.contour_on_sphere(O[idx], R[idx], 16), atol=1e-15)
        KO = math.sqrt(O[idx] @ O[idx] - R[idx] ** 2)
        np.testing.assert_allclose(ms[idx] @ O[idx], KO, atol=1e-14)
    # scalar radius broadcasts
    np.testing.assert_allclose(pj.contour_on_sphere(O, 0.1, 8)[1, 2], pj.contour_on_sphere(O[1, 2], 0.1, 8))


@settings(max_examples=30, deadline=None)
@given(sphere_params)
def test_min_msz_on_contour(params):
    r, dist, beta_frac, az = params
    O, R = sphere_from(r, dist, beta_frac * math.pi, az)
    got = pj.min_msz_on_contour(O, R)
    # smallest msz over the whole dome cap (the directions within alpha of os): the quantity the
    # visibility test needs; it equals the contour minimum unless the cap contains -z (beta + alpha > pi)
    alpha, beta = math.asin(r), beta_frac * math.pi
    caps = np.concatenate([pj.contour_on_sphere(O, R * f, n=4000) for f in np.linspace(0.0, 1.0, 200)[1:]])
    cap_min = min(caps[:, 2].min(), -1.0 if beta + alpha >= math.pi else 1.0)
    assert got == pytest.approx(cap_min, abs=1e-5)
    if beta + alpha <= math.pi:
        ms = pj.contour_on_sphere(O, R, n=20000)
        assert got == pytest.approx(ms[:, 2].min(), abs=1e-7)
    else:
        assert got == -1.0


# --------------------------------------------------------------------------------------------------
# image conic (eq 12)
# --------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("xi", XIS)
@settings(max_examples=30, deadline=None)
@given(sphere_params, st.floats(0.05, 2.0))
def test_projected_contour_lies_on_conic(xi, params, dphi):
    O, R = visible_sphere(xi, *params)
    k = pj.ellipse_coefficients(O, R, xi)
    assert k.shape == (6,)
    cam = UnifiedCamera(px=700.0, py=650.0, u0=320.0, v0=240.0, xi=xi, phi=xi + dphi)
    ms = pj.contour_on_sphere(O, R, n=64)
    m = cam.project_normalised(ms)
    assert np.all(conic_residual(conic_matrix(k), m) < 1e-10)
    # the conic is an ellipse (derivations §3 visibility) and h1 = sz + xi q > 0
    assert k[0] * k[1] - k[2] ** 2 > 0
    s = O / R
    assert s[2] + xi * math.sqrt(s @ s - 1) > 0
    # also in pixels, with C_p = A^T C_m A
    uv = cam.project(ms)
    assert np.all(conic_residual(pixel_conic(k, cam), uv) < 1e-10)
    # a point off the contour is not on the conic: scale the contour about its centre
    g = pj.moments_from_conic(k)[0][:2]
    off = g + 1.1 * (m - g)
    assert np.all(conic_residual(conic_matrix(k), off) > 1e-7)


def test_conic_coefficients_printed_form():
    """Eq (12) coefficients for one hand-computed case (xi = 0.5, O = (0.1, -0.2, 1), R = 0.3)."""
    O, R, xi = np.array([0.1, -0.2, 1.0]), 0.3, 0.5
    KO = math.sqrt(0.01 + 0.04 + 1 - 0.09)
    D = KO + 0.5
    c = 0.25 - 1
    expected = [D * D + c * 0.01, D * D + c * 0.04, c * 0.1 * -0.2, 0.1 * (c - 0.5 * D),
                -0.2 * (c - 0.5 * D), D * D + c - 2 * 0.5 * D]
    np.testing.assert_allclose(pj.ellipse_coefficients(O, R, xi), expected, rtol=1e-15)


def test_conic_batch_shape():
    rng = np.random.default_rng(7)
    O = rng.normal(size=(2, 3, 3)) * 0.2 + [0, 0, 1.0]
    R = rng.uniform(0.02, 0.1, size=(2, 3))
    k = pj.ellipse_coefficients(O, R, 0.8)
    assert k.shape == (2, 3, 6)
    mom, area = pj.moments_from_conic(k)
    assert mom.shape == (2, 3, 5) and area.shape == (2, 3)
    for idx in np.ndindex(2, 3):
        np.testing.assert_allclose(k[idx], pj.ellipse_coefficients(O[idx], R[idx], 0.8), rtol=1e-15)
        np.testing.assert_allclose(mom[idx], pj.moments_from_conic(k[idx])[0], rtol=1e-14)
    np.testing.assert_allclose(pj.normalised_moments(O, R, 0.8), mom, rtol=1e-15)


@settings(max_examples=40, deadline=None)
@given(sphere_params)
def test_paracatadioptric_image_is_a_circle(params):
    O, R = visible_sphere(1.0, *params, margin=0.05)
    k = pj.ellipse_coefficients(O, R, 1.0)
    D = math.sqrt(O @ O - R * R) + O[2]
    np.testing.assert_allclose(k[:3], [D * D, D * D, 0.0], rtol=1e-14, atol=1e-15 * D * D)
    centre, rad = O[:2] / D, R / D
    cam = UnifiedCamera(px=300.0, py=300.0, u0=0.0, v0=0.0, xi=1.0, phi=2.0)
    m = cam.project_normalised(pj.contour_on_sphere(O, R, n=50))
    np.testing.assert_allclose(np.linalg.norm(m - centre, axis=-1), rad, rtol=1e-11)
    mom, area = pj.moments_from_conic(k)
    np.testing.assert_allclose(mom, [centre[0], centre[1], rad * rad / 4, 0.0, rad * rad / 4],
                               rtol=1e-11, atol=1e-13 * (1 + np.abs(centre).max()))
    assert area == pytest.approx(math.pi * rad * rad, rel=1e-11)


def test_paracatadioptric_circle_is_ellipse_in_pixels_when_px_ne_py():
    O, R = np.array([0.2, -0.1, 0.5]), 0.1
    cam = UnifiedCamera(px=400.0, py=300.0, u0=320.0, v0=240.0, xi=1.0, phi=2.0)
    mp = pj.pixel_moments(O, R, cam)
    D = math.sqrt(O @ O - R * R) + O[2]
    rad = R / D
    np.testing.assert_allclose(mp, [320 + 400 * O[0] / D, 240 + 300 * O[1] / D, (400 * rad) ** 2 / 4, 0.0,
                                    (300 * rad) ** 2 / 4], rtol=1e-12, atol=1e-10)


@pytest.mark.parametrize("Z, R", [(1.0, 0.1), (0.5, 0.2), (3.0, 0.01), (0.25, 0.2)])
def test_perspective_on_axis_disc(Z, R):
    """xi = 0, O on the axis: a disc of radius tan(alpha) = R / K_O, n20 = n02 = rd^2 / 4."""
    rd = R / math.sqrt(Z * Z - R * R)
    mom, area = pj.moments_from_conic(pj.ellipse_coefficients([0.0, 0.0, Z], R, 0.0))
    np.testing.assert_allclose(mom, [0, 0, rd * rd / 4, 0, rd * rd / 4], atol=1e-15, rtol=1e-13)
    assert area == pytest.approx(math.pi * rd * rd, rel=1e-13)


# --------------------------------------------------------------------------------------------------
# moments from a conic (derivations §4)
# --------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("gx, gy, a, b, ang", [(0.0, 0.0, 1.0, 1.0, 0.0), (2.0, -1.0, 3.0, 0.5, 0.7),
                                               (-0.1, 0.3, 0.02, 0.01, -1.2), (5.0, 5.0, 2.0, 1.0, math.pi / 2)])
@pytest.mark.parametrize("scale", [1.0, -3.0, 1e-6])
def test_moments_from_conic_of_known_ellipse(gx, gy, a, b, ang, scale):
    """Ellipse of semi-axes a, b rotated by ang: N = R diag(a^2, b^2)/4 R^T, area pi a b, any conic scale."""
    Rm = np.array([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]])
    M = Rm @ np.diag([1 / a**2, 1 / b**2]) @ Rm.T
    g = np.array([gx, gy])
    bvec = -M @ g
    k5 = g @ M @ g - 1.0
    k = scale * np.array([M[0, 0], M[1, 1], M[0, 1], bvec[0], bvec[1], k5])
    mom, area = pj.moments_from_conic(k)
    N = Rm @ np.diag([a * a, b * b]) @ Rm.T / 4
    np.testing.assert_allclose(mom, [gx, gy, N[0, 0], N[0, 1], N[1, 1]], rtol=1e-10, atol=1e-12 * a * a)
    assert area == pytest.approx(math.pi * a * b, rel=1e-10)
    # semi-axes are 2 sqrt(eig(N)); area = 4 pi sqrt(det N)
    Nm = np.array([[mom[2], mom[3]], [mom[3], mom[4]]])
    np.testing.assert_allclose(np.sort(2 * np.sqrt(np.linalg.eigvalsh(Nm))), sorted([a, b]), rtol=1e-9)
    assert area == pytest.approx(4 * math.pi * math.sqrt(np.linalg.det(Nm)), rel=1e-9)


@pytest.mark.parametrize("xi", XIS)
@settings(max_examples=20, deadline=None)
@given(sphere_params)
def test_analytic_moments_equal_polygon_moments_of_dense_contour(xi, params):
    """Green's-theorem moments of the projected contour (4096 vertices) converge to the analytic ones."""
    O, R = visible_sphere(xi, *params, margin=0.2)
    mom, area = pj.moments_from_conic(pj.ellipse_coefficients(O, R, xi))
    cam = UnifiedCamera(px=700.0, py=650.0, u0=320.0, v0=240.0, xi=xi, phi=xi + 1.0)
    m = cam.project_normalised(pj.contour_on_sphere(O, R, n=4096))
    pm, parea = polygon_moments(m)
    assume(np.all(np.isfinite(pm)))
    assert_moments_close(pm, mom, 2e-5, "normalised polygon")
    assert parea == pytest.approx(area, rel=2e-5)


# --------------------------------------------------------------------------------------------------
# analytic moments vs rasterised region (pixels), converted by eq (20)
# --------------------------------------------------------------------------------------------------

RASTER_H = 0.2   # px


def _raster_case(cam, O, R, h=RASTER_H, use_cv2=False):
    k = pj.ellipse_coefficients(O, R, cam.xi)
    mp = pj.pixel_moments(O, R, cam)
    hu, hv = 2 * math.sqrt(mp[2]), 2 * math.sqrt(mp[4])        # half extents of the ellipse
    box = ((mp[0] - hu - 2, mp[0] + hu + 2), (mp[1] - hv - 2, mp[1] + hv + 2))
    rm, rarea, mask, (u_first, v_first) = raster_moments(pixel_conic(k, cam), box, h)
    if use_cv2:
        cm = cv2.moments(mask.astype(np.uint8), binaryImage=True)
        rm_cv = np.array([u_first + h * cm["m10"] / cm["m00"], v_first + h * cm["m01"] / cm["m00"],
                          h * h * cm["mu20"] / cm["m00"], h * h * cm["mu11"] / cm["m00"],
                          h * h * cm["mu02"] / cm["m00"]])
        np.testing.assert_allclose(rm_cv, rm, rtol=1e-9, atol=1e-9)
        assert cm["m00"] * h * h == pytest.approx(rarea, rel=1e-12)
    return k, mp, rm, rarea


RASTER_CASES = [
    (0.0, [0.0, 0.0, 1.0], 0.08),
    (0.0, [0.15, -0.1, 0.8], 0.05),
    (0.0, [-0.3, 0.2, 0.9], 0.06),
    (0.5, [0.2, 0.1, 0.6], 0.06),
    (0.5, [-0.5, 0.4, 0.3], 0.1),
    (0.8, [0.6, -0.3, -0.1], 0.12),          # centre behind the image plane, still imaged
    (0.8, [0.1, 0.1, 0.7], 0.1),
    (1.0, [0.3, 0.4, -0.2], 0.1),
    (1.0, [-0.2, 0.1, 0.6], 0.1),
]


@pytest.mark.parametrize("xi, O, R", RASTER_CASES)
def test_analytic_moments_match_rasterised_ellipse(xi, O, R):
    O = np.array(O)
    cam = UnifiedCamera(px=600.0, py=520.0, u0=320.0, v0=240.0, width=2000, height=2000,
                        xi=xi, phi=xi + 1.0)
    assert pj.min_msz_on_contour(O, R) + xi > 0
    k, mp, rm, rarea = _raster_case(cam, O, R, use_cv2=(xi == 0.8))
    assert min(mp[2], mp[4]) > 50          # semi-axes > 14 px: the raster resolves the region
    assert_moments_close(rm, mp, 1e-3, "pixel")
    # stricter than the requested 1e-3: the 0.2 px raster is accurate to a few 1e-4 (derivations §4)
    assert_moments_close(rm, mp, 5e-4, "pixel")
    # converted to normalised coordinates by eq (20) they match the normalised analytic moments
    rn = pj.moments_to_normalised(rm, cam.ax, cam.ay, cam.u0, cam.v0)
    mn, area = pj.moments_from_conic(k)
    assert_moments_close(rn, mn, 1e-3, "normalised")
    assert rarea / (cam.ax * cam.ay) == pytest.approx(area, rel=1e-3)


@pytest.mark.parametrize("xi", XIS)
@settings(max_examples=4, deadline=None)
@given(st.floats(0.06, 0.15), st.floats(0.3, 2.0), st.floats(0.0, 1.0), st.floats(-math.pi, math.pi))
def test_analytic_moments_match_rasterised_ellipse_random(xi, r, dist, beta_frac, az):
    O, R = visible_sphere(xi, r, dist, beta_frac, az, margin=0.3, beta_cap=1.0)
    cam = UnifiedCamera(px=450.0, py=400.0, u0=320.0, v0=240.0, xi=xi, phi=xi + 1.0)
    mp = pj.pixel_moments(O, R, cam)
    assume(50 < min(mp[2], mp[4]) and max(mp[2], mp[4]) < 1e4)      # semi-axes 14 .. 200 px
    k, mp, rm, rarea = _raster_case(cam, O, R)
    assert_moments_close(rm, mp, 1e-3, "pixel")
    rn = pj.moments_to_normalised(rm, cam.ax, cam.ay, cam.u0, cam.v0)
    assert_moments_close(rn, pj.normalised_moments(O, R, xi), 1e-3, "normalised")


def test_pixel_moment_conversions_are_inverse():
    cam = UnifiedCamera(px=600.0, py=520.0, u0=321.0, v0=239.0, xi=0.5, phi=1.7)
    O, R = np.array([[0.1, 0.2, 0.9], [0.3, -0.1, 0.5]]), 0.05
    mn = pj.normalised_moments(O, R, 0.5)
    mp = pj.pixel_moments(O, R, cam)
    ax, ay = 600 * 1.2, 520 * 1.2
    np.testing.assert_allclose(mp[..., 0], 321 + ax * mn[..., 0], rtol=1e-14)
    np.testing.assert_allclose(mp[..., 3], ax * ay * mn[..., 3], rtol=1e-14)
    np.testing.assert_allclose(mp[..., 4], ay * ay * mn[..., 4], rtol=1e-14)
    np.testing.assert_allclose(pj.moments_to_normalised(mp, cam.ax, cam.ay, cam.u0, cam.v0), mn,
                               rtol=1e-13, atol=1e-16)
    np.testing.assert_allclose(pj.moments_to_pixel(mn, cam.ax, cam.ay, cam.u0, cam.v0), mp, rtol=1e-15)


# --------------------------------------------------------------------------------------------------
# ellipse_points
# --------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("xi", XIS)
@settings(max_examples=20, deadline=None)
@given(sphere_params)
def test_ellipse_points_lie_on_conic(xi, params):
    O, R = visible_sphere(xi, *params)
    k = pj.ellipse_coefficients(O, R, xi)
    mn = pj.normalised_moments(O, R, xi)
    pts = pj.ellipse_points(mn, n=100)
    assert pts.shape == (100, 2)
    assert np.all(conic_residual(conic_matrix(k), pts) < 1e-9)
    np.testing.assert_allclose(pts.mean(axis=0), mn[:2], atol=1e-12 * (1 + np.abs(mn[:2]).max()))
    cam = UnifiedCamera(px=700.0, py=650.0, u0=320.0, v0=240.0, xi=xi, phi=xi + 0.6)
    ptp = pj.ellipse_points(pj.pixel_moments(O, R, cam), n=100)
    assert np.all(conic_residual(pixel_conic(k, cam), ptp) < 1e-9)
    np.testing.assert_allclose(ptp, cam.normalised_to_pixel(pts), rtol=1e-9, atol=1e-7)


def test_ellipse_points_known_ellipse_and_batch():
    # axis-aligned ellipse with semi-axes 4 and 2 centred at (1, -1): n20 = 4, n02 = 1
    pts = pj.ellipse_points([1.0, -1.0, 4.0, 0.0, 1.0], n=8)
    np.testing.assert_allclose(pts[0], [5.0, -1.0], atol=1e-15)
    np.testing.assert_allclose(pts[2], [1.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(((pts[:, 0] - 1) / 4) ** 2 + ((pts[:, 1] + 1) / 2) ** 2, 1.0, rtol=1e-14)
    mom = np.array([[[0, 0, 1.0, 0.5, 2.0], [3, 4, 0.2, -0.1, 0.3]]])
    pts = pj.ellipse_points(mom, n=64)
    assert pts.shape == (1, 2, 64, 2)
    # the polygon of 64 points has almost the moments it was built from
    for j in range(2):
        pm, _ = polygon_moments(pts[0, j])
        assert_moments_close(pm, mom[0, j], 5e-3, "ellipse_points")


# --------------------------------------------------------------------------------------------------
# measurement.visibility reason codes
# --------------------------------------------------------------------------------------------------

PERSP = PerspectiveCamera(px=800.0, py=800.0, u0=320.0, v0=240.0, width=640, height=480)


def test_lost_reasons_table():
    assert LOST_REASONS[0] == ""
    assert LOST_REASONS[1:] == ("camera_inside_sphere", "behind_camera", "outside_image", "dead_zone",
                                "outside_field", "no_ball", "ball_clipped", "mark_missing", "ambiguous")


@pytest.mark.parametrize("O, code", [
    ([0.0, 0.0, 1.0], 0),                       # centred, radius ~40 px
    ([0.1, 0.05, 0.8], 0),
    ([0.0, 0.0, 0.03], 1),                      # camera inside the sphere
    ([0.05, 0.0, 0.0], 1),                      # |O| = R exactly
    ([0.0, 0.0, 0.0], 1),
    ([0.0, 0.0, -1.0], 2),                      # behind
    ([0.3, 0.0, 0.01], 2),                      # tangent cone crosses z = 0
    ([0.0, 0.5, 0.0], 2),                       # centre in the image plane
    ([0.4, 0.0, 1.0], 3),                       # off the right edge
    ([0.0, -0.35, 1.0], 3),                     # off the top edge
    ([0.0, 0.0, 0.07], 3),                      # in front but far too large for the image
    ([-0.5, 0.0, 1.0], 3),                      # fully outside on the left
])
def test_visibility_perspective(O, code):
    got = visibility(PERSP, np.array(O), 0.05)
    assert got.dtype == np.int8 and got.shape == ()
    assert int(got) == code, LOST_REASONS[int(got)]


def test_visibility_edge_of_image_is_exact():
    """A disc that just fits ([0, width]) is visible; a hair further it is out of the image."""
    R = 0.05
    Z = 1.0
    rd = 800 * R / math.sqrt(Z * Z - R * R)            # image radius in px, on the axis
    # move the sphere sideways keeping the axis-aligned extent u0 + ... : use a centred sphere with a
    # camera whose width is just 2 rd
    cam = PerspectiveCamera(px=800.0, py=800.0, u0=rd, v0=240.0, width=2 * rd * (1 + 1e-9), height=480)
    assert int(visibility(cam, np.array([0.0, 0.0, Z]), R)) == 0
    cam = PerspectiveCamera(px=800.0, py=800.0, u0=rd, v0=240.0, width=2 * rd * (1 - 1e-6), height=480)
    assert int(visibility(cam, np.array([0.0, 0.0, Z]), R)) == 3


def test_visibility_batch_and_given_moments():
    O = np.array([[[0.0, 0.0, 1.0], [0.0, 0.0, 0.03], [0.0, 0.0, -1.0]],
                  [[0.4, 0.0, 1.0], [0.1, 0.05, 0.8], [0.3, 0.0, 0.01]]])
    codes = visibility(PERSP, O, 0.05)
    assert codes.shape == (2, 3) and codes.dtype == np.int8
    np.testing.assert_array_equal(codes, [[0, 1, 2], [3, 0, 2]])
    with np.errstate(all="ignore"):
        mp = pj.pixel_moments(O, 0.05, PERSP)
    np.testing.assert_array_equal(visibility(PERSP, O, 0.05, mp=mp), codes)


def test_visibility_unified_centre_behind_image_plane_is_visible():
    cam = UnifiedCamera(px=300.0, py=300.0, u0=1000.0, v0=1000.0, width=2000, height=2000, xi=0.8, phi=1.0)
    O = np.array([0.6, 0.0, -0.2])
    assert pj.min_msz_on_contour(O, 0.1) + 0.8 > 0
    assert int(visibility(cam, O, 0.1)) == 0
    # the same sphere is "behind" for a smaller xi, and a perspective camera
    cam2 = UnifiedCamera(px=300.0, py=300.0, u0=1000.0, v0=1000.0, width=2000, height=2000, xi=0.3, phi=1.0)
    assert int(visibility(cam2, O, 0.1)) == 2
    # xi = 1: everything but the exact back direction is imaged
    cam3 = UnifiedCamera(px=300.0, py=300.0, u0=1000.0, v0=1000.0, width=2000, height=2000, xi=1.0, phi=2.0)
    assert int(visibility(cam3, np.array([0.6, 0.0, -0.2]), 0.1)) == 0
    assert int(visibility(cam3, np.array([0.0, 0.0, -0.6]), 0.1)) == 2


@pytest.mark.parametrize("O, code", [
    ([0.0, 0.0, 1.0], 4),                 # centred: (u0, v0) inside the ellipse
    ([0.03, 0.0, 1.0], 4),                # the ellipse contains the dead-zone centre
    ([0.12, 0.0, 1.0], 4),                # the ellipse crosses the dead-zone circle, centre outside
    ([0.0, 0.0, 0.15], 4),                # 51 px disc around the 30 px dead zone: only the centre test
    ([0.3, 0.0, 1.0], 0),                 # clear of the dead zone
    ([0.0, -0.3, 1.0], 0),
    ([1.0, 0.0, -0.5], 3),                # beyond the horizon circle (300 px): off the image
    ([0.0, 0.0, 0.01], 1),
])
def test_visibility_dead_zone(O, code):
    cam = UnifiedCamera(px=300.0, py=300.0, u0=320.0, v0=240.0, width=640, height=480, xi=1.0, phi=2.0,
                        dead_zone_radius=30.0)
    O = np.array(O)
    R = 0.05
    got = int(visibility(cam, O, R))
    assert got == code, LOST_REASONS[got]
    # cross-check the geometric reading with dense contour points
    if code in (0, 4):
        uv = cam.project(pj.contour_on_sphere(O, R, 2000))
        near = np.hypot(uv[:, 0] - 320, uv[:, 1] - 240).min()
        centre_inside = _point_in_polygon(uv, (320.0, 240.0))
        assert (code == 4) == bool(near <= 30.0 or centre_inside)


def _point_in_polygon(poly, pt):
    c = cv2.pointPolygonTest(poly.astype(np.float32).reshape(-1, 1, 2), pt, False)
    return c > 0


def test_visibility_without_dead_zone_on_axis():
    cam = UnifiedCamera(px=300.0, py=300.0, u0=320.0, v0=240.0, width=640, height=480, xi=1.0, phi=2.0)
    assert int(visibility(cam, np.array([0.0, 0.0, 1.0]), 0.05)) == 0


FISH = FisheyeCamera(px=300.0, py=300.0, u0=320.0, v0=240.0, width=640, height=480, k1=-0.03, k2=0.002,
                     max_angle=math.radians(80))


@pytest.mark.parametrize("theta_deg, dist, code", [
    (0.0, 1.0, 0),
    (20.0, 1.0, 0),
    (35.0, 1.0, 0),                 # u = 320 + 300*0.61 ~ 503 px, radius ~ 15 px
    (65.0, 1.0, 3),                 # inside the field (< 80 deg) but beyond the image edge
    (78.0, 1.0, 5),                 # the contour crosses the 80 deg field limit
    (95.0, 1.0, 5),                 # fully outside the field
    (180.0, 1.0, 5),
    (0.0, 0.04, 1),
])
def test_visibility_fisheye(theta_deg, dist, code):
    O, R = sphere_from(0.05 / dist, dist, math.radians(theta_deg), 0.0)
    got = int(visibility(FISH, O, R))
    assert got == code, LOST_REASONS[got]


def test_visibility_fisheye_wide_image():
    cam = FisheyeCamera(px=300.0, py=300.0, u0=750.0, v0=750.0, width=1500, height=1500,
                        k1=-0.03, k2=0.002)
    # 100 deg off axis: behind the image plane, inside the (180 deg) field and the image
    O, R = sphere_from(0.1, 1.0, math.radians(100), 0.0)
    assert O[2] < 0
    assert int(visibility(cam, O, R)) == 0
    O = np.stack([sphere_from(0.1, 1.0, math.radians(t), 0.0)[0] for t in (0, 100, 160)])
    np.testing.assert_array_equal(visibility(cam, O, 0.1), [0, 0, 3])


# --------------------------------------------------------------------------------------------------
# measurement.image_sphere
# --------------------------------------------------------------------------------------------------

def test_image_sphere_unified_and_fisheye():
    O = np.array([[0.0, 0.0, 1.0], [0.4, 0.0, 1.0], [0.0, 0.0, -1.0]])
    im = image_sphere(PERSP, O, 0.05)
    np.testing.assert_allclose(im.moments[:2], pj.pixel_moments(O[:2], 0.05, PERSP), rtol=1e-15)
    np.testing.assert_array_equal(im.lost, [0, 3, 2])
    assert im.contour is None
    np.testing.assert_allclose(im.centre[0], [320.0, 240.0], atol=1e-12)
    im = image_sphere(PERSP, O[:1], 0.05, route="contour", n_contour=32)
    assert im.contour.shape == (1, 32, 2)
    assert np.all(conic_residual(pixel_conic(pj.ellipse_coefficients(O[0], 0.05), PERSP), im.contour[0]) < 1e-10)
    Of = np.stack([O[0], sphere_from(0.05, 1.0, math.radians(65), 0.0)[0]])
    im = image_sphere(FISH, Of, 0.05, n_contour=40)
    assert im.moments is None
    np.testing.assert_allclose(im.contour, FISH.project(pj.contour_on_sphere(Of, 0.05, 40)), atol=0)
    np.testing.assert_array_equal(im.lost, [0, 3])
    np.testing.assert_allclose(im.centre[0], [320.0, 240.0], atol=1e-9)
