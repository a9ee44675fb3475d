"""Tests of spherevs.features: s and sp (eqs 7, 13-18, 21), the baselines (ellipse moments, sr) and
the FeatureSet registry, checked through the full image pipeline (derivations §3-6, 9, 12).
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

from spherevs import features as F
from spherevs import measurement, projection
from spherevs.cameras import FisheyeCamera, PerspectiveCamera, UnifiedCamera
from spherevs.features import ellipse as fe
from spherevs.features import sphere as fs
from spherevs.features import sr as fsr
from spherevs.geometry import apply_twist_to_point, make_pose
from spherevs.simulation import move_camera

XIS = (0.0, 0.5, 0.8, 1.0)
FAST = settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# ------------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------------
def unified_camera(xi, px=800.0, py=650.0, u0=331.0, v0=237.0, dphi=1.2):
    return UnifiedCamera(px=px, py=py, u0=u0, v0=v0, xi=xi, phi=xi + dphi).validate()


def pose_from(d, r, beta, az):
    """Centre O at distance d, polar angle beta from the optical axis, azimuth az; radius R = r d."""
    O = d * np.array([np.sin(beta) * np.cos(az), np.sin(beta) * np.sin(az), np.cos(beta)])
    return O, r * d


def visible_beta_max(xi, r, margin):
    """Largest beta with cos(beta + alpha) >= -xi + margin (derivations §3, visibility)."""
    return np.arccos(min(1.0, -xi + margin)) - np.arcsin(r)


def random_visible_poses(rng, xi, n, margin=1e-3, r_range=(0.01, 0.7)):
    """n random (O, R) with the whole contour imageable, min_msz + xi >= margin (vectorised)."""
    d = rng.uniform(0.05, 5.0, n)
    r = rng.uniform(*r_range, n)
    bmax = np.arccos(np.minimum(1.0, -xi + margin)) - np.arcsin(r)
    beta = rng.uniform(0, 1, n) * bmax
    az = rng.uniform(-np.pi, np.pi, n)
    O = d[:, None] * np.stack([np.sin(beta) * np.cos(az), np.sin(beta) * np.sin(az), np.cos(beta)], -1)
    return O, r * d


def measure(O, R, cam, h2="paper"):
    """The full pixel pipeline: pixel moments -> eq (20) with the same intrinsics -> eqs (13)-(16)."""
    mp = projection.pixel_moments(O, R, cam)
    mn = projection.moments_to_normalised(mp, cam.ax, cam.ay, cam.u0, cam.v0)
    return fs.s_from_moments(mn, cam.xi, h2), mn


def rel_err(a, b):
    return np.linalg.norm(np.asarray(a) - b, axis=-1) / np.linalg.norm(b, axis=-1)


def finite_difference(feature_of_O, O, dt=None, move="point"):
    """(f(+dt e_k) - f(-dt e_k)) / (2 dt) for each unit twist e_k, by moving the camera.

    Returns the 12 perturbed feature vectors and the (n, 6) estimate of the interaction matrix.
    """
    O = np.asarray(O, float)
    if dt is None:
        dt = 1e-5 * min(1.0, np.linalg.norm(O))
    tw = np.concatenate([np.eye(6), -np.eye(6)]) * dt
    if move == "point":
        Op = apply_twist_to_point(np.broadcast_to(O, (12, 3)), tw, 1.0)
    else:   # move the camera pose (simulation.move_camera), read the new sphere centre
        cMo = move_camera(np.broadcast_to(make_pose(t=O), (12, 4, 4)), tw, 1.0)
        Op = cMo[..., :3, 3]
    f = feature_of_O(Op)
    return f, (f[:6] - f[6:]).T / (2 * dt)


def assert_jacobian_close(FD, L, rtol=1e-6):
    """Row-wise relative comparison (rows of very different scales, e.g. centre vs moments)."""
    assert FD.shape == L.shape
    big = np.max(np.abs(L))
    assert big > 0
    # each row against its own size, with a floor for (nearly) vanishing rows, where the
    # finite-difference rounding noise dominates
    scale = np.max(np.abs(L), axis=-1, keepdims=True) + 1e-4 * big
    err = np.max(np.abs(FD - L) / scale)
    assert err <= rtol, f"relative error {err:.3g}\nFD=\n{FD}\nL=\n{L}"


@st.composite
def visible_pose(draw, xi, margin=0.02):
    d = draw(st.floats(0.1, 3.0))
    r = draw(st.floats(0.02, 0.6))
    u = draw(st.floats(0.0, 1.0))
    az = draw(st.floats(-np.pi, np.pi))
    return pose_from(d, r, u * visible_beta_max(xi, r, margin), az)


@st.composite
def camera_params(draw):
    return dict(px=draw(st.floats(200, 1500)), py=draw(st.floats(200, 1500)),
                u0=draw(st.floats(100, 600)), v0=draw(st.floats(100, 500)),
                dphi=draw(st.floats(0.3, 3.0)))


# ------------------------------------------------------------------------------------------------
# s from the moments (eqs 13-16) through the pixel pipeline
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("h2", ["paper", "lambda_min"])
@pytest.mark.parametrize("xi", XIS)
def test_s_from_moments_pixel_pipeline_many_poses(xi, h2):
    rng = np.random.default_rng(int(100 * xi) + (7 if h2 == "paper" else 0))
    cam = unified_camera(xi, px=rng.uniform(300, 1200), py=rng.uniform(300, 1200),
                         u0=rng.uniform(200, 400), v0=rng.uniform(150, 300), dphi=rng.uniform(0.5, 2))
    O, R = random_visible_poses(rng, xi, 3000)
    assert np.all(projection.min_msz_on_contour(O, R) + xi > 0)
    if xi > 0:
        assert np.sum(O[:, 2] < 0) > 100          # sphere centres behind the camera plane are covered
    s, _ = measure(O, R, cam, h2)
    err = rel_err(s, O / R[:, None])
    assert np.all(np.isfinite(s))
    assert err.max() <= 1e-9, err.max()


@pytest.mark.parametrize("xi", XIS)
@FAST
@given(data=st.data())
def test_s_from_moments_pixel_pipeline_hypothesis(xi, data):
    O, R = data.draw(visible_pose(xi))
    cam = unified_camera(xi, **data.draw(camera_params()))
    for h2 in ("paper", "lambda_min"):
        s, _ = measure(O, R, cam, h2)
        assert rel_err(s, O / R) <= 1e-9


@pytest.mark.parametrize("xi", XIS)
def test_s_from_moments_on_poses_the_measurement_calls_visible(xi):
    rng = np.random.default_rng(5 + int(10 * xi))
    cam = UnifiedCamera(px=300.0, py=280.0, u0=800.0, v0=600.0, width=1600, height=1200, xi=xi,
                        phi=xi + 1.0).validate()
    d = rng.uniform(0.15, 3.0, 4000)
    O = rng.normal(size=(4000, 3))
    O *= (d / np.linalg.norm(O, axis=-1))[:, None]
    R = 0.1                                    # measurement.visibility takes one radius
    vis = measurement.visibility(cam, O, R) == 0
    assert vis.sum() > 200
    if xi > 0:
        assert np.any(O[vis, 2] < 0)
    for h2 in ("paper", "lambda_min"):
        s, _ = measure(O[vis], R, cam, h2)
        assert rel_err(s, O[vis] / R).max() <= 1e-9


@pytest.mark.parametrize("xi", XIS)
@pytest.mark.parametrize("h2", ["paper", "lambda_min"])
def test_s_from_moments_on_optical_axis(xi, h2):
    """g = 0: the image is a circle centred at the principal point; both h2 are exact, no 0/0."""
    cam = unified_camera(xi)
    for Z, R in [(0.4, 0.02), (1.0, 0.3), (0.15, 0.1)]:
        O = np.array([0.0, 0.0, Z])
        s, mn = measure(O, R, cam, h2)
        np.testing.assert_array_equal(mn[:2], 0.0)
        assert np.all(np.isfinite(s))
        np.testing.assert_array_equal(s[:2], 0.0)
        assert abs(s[2] - Z / R) <= 1e-13 * Z / R
    # directly on normalised moments: (16) with h2 = 1/(4 n20) gives sz = sqrt(h2 + 1)
    n = 0.01
    s = fs.s_from_moments([0.0, 0.0, n, 0.0, n], 0.0, h2)
    np.testing.assert_allclose(s, [0.0, 0.0, np.sqrt(1 / (4 * n) + 1)], rtol=1e-15, atol=0)


@pytest.mark.parametrize("xi", [0.0, 1.0])
def test_s_from_moments_continuous_near_axis(xi):
    cam = unified_camera(xi)
    R = 0.05
    for eps in (1e-10, 1e-7, 1e-4):
        O = np.array([eps, -0.5 * eps, 0.6])
        for h2 in ("paper", "lambda_min"):
            s, _ = measure(O, R, cam, h2)
            assert rel_err(s, O / R) <= 1e-9


def test_s_from_moments_xi0_matches_eq16():
    rng = np.random.default_rng(3)
    O, R = random_visible_poses(rng, 0.0, 200)
    mn = projection.normalised_moments(O, R, 0.0)
    gx, gy, n20, n11, n02 = mn.T
    h2 = (gx**2 + gy**2) / (4 * n20 * gy**2 + 4 * n02 * gx**2 - 8 * n11 * gx * gy)
    s16 = np.stack([gx * h2 / np.sqrt(h2 + 1), gy * h2 / np.sqrt(h2 + 1), np.sqrt(h2 + 1)], -1)
    np.testing.assert_allclose(fs.s_from_moments(mn, 0.0), s16, rtol=1e-12)


def test_s_from_moments_unknown_h2_raises():
    mn = projection.normalised_moments([0.1, 0.0, 0.5], 0.05)
    with pytest.raises(ValueError, match="h2"):
        fs.s_from_moments(mn, 0.0, h2="nonsense")
    with pytest.raises(ValueError):
        F.s_from_moments(mn, 0.5, "LAMBDA_MIN")


def test_s_from_moments_batch_shape():
    rng = np.random.default_rng(11)
    O, R = random_visible_poses(rng, 0.5, 6)
    O, R = O.reshape(2, 3, 3), R.reshape(2, 3)
    mn = projection.normalised_moments(O, R, 0.5)
    for h2 in ("paper", "lambda_min"):
        s = fs.s_from_moments(mn, 0.5, h2)
        assert s.shape == (2, 3, 3)
        for i in range(2):
            for j in range(3):
                np.testing.assert_allclose(s[i, j], fs.s_from_moments(mn[i, j], 0.5, h2), rtol=1e-15)
        np.testing.assert_allclose(s, O / R[..., None], rtol=1e-10)


# ------------------------------------------------------------------------------------------------
# s from lifted contour points (plane fit, derivations §12.2)
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("xi", XIS)
def test_s_from_directions_unified(xi):
    rng = np.random.default_rng(21 + int(10 * xi))
    cam = unified_camera(xi, px=700.0, py=720.0)
    O, R = random_visible_poses(rng, xi, 300, margin=0.02)
    ms = cam.lift(cam.project(projection.contour_on_sphere(O, R, 64)))
    s = fs.s_from_directions(ms)
    assert s.shape == (300, 3)
    assert rel_err(s, O / R[:, None]).max() <= 1e-9


FISHEYE = FisheyeCamera(px=320.0, py=300.0, u0=640.0, v0=480.0, width=1280, height=960,
                        k1=-0.03, k2=0.002).validate()


@FAST
@given(d=st.floats(0.1, 3.0), r=st.floats(0.02, 0.6), u=st.floats(0.0, 1.0),
       az=st.floats(-np.pi, np.pi))
@example(d=0.6, r=0.2, u=1.0, az=0.3)
def test_s_from_directions_fisheye(d, r, u, az):
    """Rays up to 100 degrees off axis (contour), including centres with Oz < 0."""
    beta = u * (np.deg2rad(100) - np.arcsin(r))
    O, R = pose_from(d, r, beta, az)
    ms_true = projection.contour_on_sphere(O, R, 64)
    ms = FISHEYE.lift(FISHEYE.project(ms_true))
    np.testing.assert_allclose(ms, ms_true, atol=1e-11)
    assert rel_err(fs.s_from_directions(ms), O / R) <= 1e-9


def test_s_from_directions_fisheye_oz_negative_and_arc_only():
    O, R = np.array([0.35, 0.1, -0.05]), 0.1
    ms = FISHEYE.lift(FISHEYE.project(projection.contour_on_sphere(O, R, 64)))
    assert rel_err(fs.s_from_directions(ms), O / R) <= 1e-9
    # a partly occluded contour (an arc of 12 points) or 3 points still determine the plane
    assert rel_err(fs.s_from_directions(ms[5:17]), O / R) <= 1e-9
    assert rel_err(fs.s_from_directions(ms[[0, 20, 41]]), O / R) <= 1e-9
    # the order of the points does not matter
    assert rel_err(fs.s_from_directions(ms[::-1]), O / R) <= 1e-9


def test_s_from_directions_batch_shape():
    rng = np.random.default_rng(8)
    O, R = random_visible_poses(rng, 0.0, 6, margin=0.05)
    ms = projection.contour_on_sphere(O, R, 32).reshape(2, 3, 32, 3)
    s = fs.s_from_directions(ms)
    assert s.shape == (2, 3, 3)
    np.testing.assert_allclose(s, (O / R[:, None]).reshape(2, 3, 3), rtol=1e-10)
    np.testing.assert_allclose(s[1, 2], fs.s_from_directions(ms[1, 2]), rtol=1e-14)


# ------------------------------------------------------------------------------------------------
# interaction matrices against finite differences through the image pipeline
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("xi", [0.0, 0.5, 1.0])
@settings(max_examples=50, deadline=None)
@given(data=st.data())
def test_interaction_s_finite_differences(xi, data):
    O, R = data.draw(visible_pose(xi, margin=0.05))
    cam = unified_camera(xi, **data.draw(camera_params()))
    s, _ = measure(O, R, cam)
    _, FD = finite_difference(lambda Op: measure(Op, R, cam)[0], O)
    L = fs.interaction_s(s, R)
    assert L.shape == (3, 6)
    assert_jacobian_close(FD, L)


@pytest.mark.parametrize("xi", [0.0, 0.5, 1.0])
def test_interaction_s_finite_differences_oz_negative_and_move_camera(xi):
    cam = unified_camera(xi)
    O, R = (np.array([0.3, -0.2, -0.05]), 0.08) if xi > 0 else (np.array([0.1, 0.05, 0.5]), 0.02)
    assert projection.min_msz_on_contour(O, R) + xi > 0
    s, _ = measure(O, R, cam)
    for move in ("point", "pose"):
        _, FD = finite_difference(lambda Op: measure(Op, R, cam)[0], O, move=move)
        assert_jacobian_close(FD, fs.interaction_s(s, R))


def test_interaction_s_structure():
    s, R = np.array([1.5, -2.0, 8.0]), 0.03
    L = fs.interaction_s(s, R)
    np.testing.assert_array_equal(L[:, :3], -np.eye(3) / R)
    w = np.array([0.3, -0.1, 0.7])
    np.testing.assert_allclose(L[:, 3:] @ w, np.cross(s, w), rtol=1e-15)


@pytest.mark.parametrize("xi", [0.0, 0.5, 1.0])
@settings(max_examples=50, deadline=None)
@given(data=st.data())
def test_interaction_sp_finite_differences(xi, data):
    O, R = data.draw(visible_pose(xi, margin=0.05))
    sin_beta = np.hypot(O[0], O[1]) / np.linalg.norm(O)
    # theta is undefined on the optical axis (Lsp singular at rho = 0); below sin(beta) = 1e-2 the step
    # dt this needs makes the difference quotient's rounding (~1e-16 |sp| / dt) reach the 1e-6 tolerance
    assume(sin_beta > 1e-2)
    cam = unified_camera(xi, **data.draw(camera_params()))
    sp = fs.sp_from_s(measure(O, R, cam)[0])
    dt = 1e-4 * min(1.0, sin_beta) * min(1.0, np.linalg.norm(O))   # theta curvature ~ 1/sin(beta)^2
    def central(h):
        fp, _ = finite_difference(lambda Op: fs.sp_from_s(measure(Op, R, cam)[0]), O, dt=h)
        return fs.sp_error(fp[:6], fp[6:]).T / (2 * h)       # theta difference wrapped
    FD = (4 * central(dt) - central(2 * dt)) / 3             # Richardson: O(dt^4) truncation
    assert_jacobian_close(FD, fs.interaction_sp(sp, R))


def test_interaction_sp_finite_differences_across_theta_pi():
    """theta = atan2(sy, sx) jumps from pi to -pi here; the wrapped difference is smooth."""
    cam = unified_camera(0.5)
    O, R = np.array([-0.3, 1e-7, 0.6]), 0.05
    sp = fs.sp_from_s(measure(O, R, cam)[0])
    fp, _ = finite_difference(lambda Op: fs.sp_from_s(measure(Op, R, cam)[0]), O, move="pose")
    assert np.ptp(fp[:, 1]) > np.pi                          # the raw theta does jump
    FD = fs.sp_error(fp[:6], fp[6:]).T / (2e-5 * min(1.0, np.linalg.norm(O)))
    assert_jacobian_close(FD, fs.interaction_sp(sp, R))


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_interaction_ellipse_finite_differences(data):
    O, R = data.draw(visible_pose(0.0, margin=0.1))
    cam = PerspectiveCamera(**{k: v for k, v in data.draw(camera_params()).items() if k != "dphi"})
    _, mn = measure(O, R, cam)
    _, FD = finite_difference(lambda Op: measure(Op, R, cam)[1], O)
    L = fe.interaction_ellipse(mn, R)
    assert L.shape == (5, 6)
    assert_jacobian_close(FD, L)
    assert np.linalg.matrix_rank(L, tol=1e-10 * np.abs(L).max()) == 3


def test_interaction_ellipse_limb_plane():
    """1/Z = A x + B y + C on the limb circle, (A, B, C) = O/K_O^2."""
    O, R = np.array([0.1, -0.07, 0.45]), 0.04
    A = fe.limb_plane(O / R, R)
    np.testing.assert_allclose(A, O / (O @ O - R * R), rtol=1e-13)
    P = np.linalg.norm(O) * projection.contour_on_sphere(O, R, 16) * np.sqrt(1 - (R / np.linalg.norm(O))**2)
    x, y = P[:, 0] / P[:, 2], P[:, 1] / P[:, 2]
    np.testing.assert_allclose(A[0] * x + A[1] * y + A[2], 1 / P[:, 2], rtol=1e-12)


@pytest.mark.parametrize("xi", [0.0, 0.5, 1.0])
@settings(max_examples=50, deadline=None)
@given(data=st.data())
def test_interaction_sr_finite_differences(xi, data):
    O, R = data.draw(visible_pose(xi, margin=0.05))
    cam = unified_camera(xi, **data.draw(camera_params()))
    sr = fsr.sr_from_s(measure(O, R, cam)[0])
    assert rel_err(sr, np.r_[R / np.linalg.norm(O), O / np.linalg.norm(O)]) <= 1e-9
    _, FD = finite_difference(lambda Op: fsr.sr_from_s(measure(Op, R, cam)[0]), O)
    L = fsr.interaction_sr(sr, R)
    assert L.shape == (4, 6)
    assert_jacobian_close(FD, L)
    assert np.linalg.matrix_rank(L) == 3


# ------------------------------------------------------------------------------------------------
# closed-form pseudo-inverses
# ------------------------------------------------------------------------------------------------
def s_vectors():
    return st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(-200, 200)).map(np.array).filter(
        lambda s: np.linalg.norm(s) > 1.01)


vec3 = st.tuples(*[st.floats(-10, 10)] * 3).map(np.array)


@settings(max_examples=200, deadline=None)
@given(s=s_vectors(), R=st.floats(1e-3, 10.0), e=vec3)
@example(s=np.array([0.0, 0.0, 20.0]), R=0.02, e=np.array([0.1, -0.2, 0.3]))
def test_pinv_s_times_matches_numpy(s, R, e):
    ref = np.linalg.pinv(fs.interaction_s(s, R)) @ e
    got = fs.pinv_s_times(s, R, e)
    assert got.shape == (6,)
    assert np.linalg.norm(got - ref) <= 1e-10 * max(np.linalg.norm(ref), 1e-300)


@settings(max_examples=200, deadline=None)
@given(rho=st.floats(0.01, 100.0), theta=st.floats(-np.pi, np.pi), sz=st.floats(-100, 200),
       R=st.floats(1e-3, 10.0), e=vec3)
def test_pinv_sp_times_matches_numpy(rho, theta, sz, R, e):
    sp = np.array([rho, theta, sz])
    ref = np.linalg.pinv(fs.interaction_sp(sp, R)) @ e
    got = fs.pinv_sp_times(sp, R, e)
    assert np.linalg.norm(got - ref) <= 1e-10 * max(np.linalg.norm(ref), 1e-300)


def test_pinv_closed_forms_batch():
    rng = np.random.default_rng(4)
    s = rng.normal(size=(2, 3, 3)) * 5 + [0, 0, 10]
    e = rng.normal(size=(2, 3, 3))
    for R in (0.05, rng.uniform(0.01, 0.2, (2, 3))):
        Rb = np.broadcast_to(R, (2, 3))
        got = fs.pinv_s_times(s, R, e)
        sp = fs.sp_from_s(s)
        got_p = fs.pinv_sp_times(sp, R, e)
        assert got.shape == got_p.shape == (2, 3, 6)
        L = fs.interaction_s(s, R)
        Lp = fs.interaction_sp(sp, R)
        assert L.shape == Lp.shape == (2, 3, 3, 6)
        for i in range(2):
            for j in range(3):
                np.testing.assert_allclose(L[i, j], fs.interaction_s(s[i, j], Rb[i, j]), rtol=1e-15)
                np.testing.assert_allclose(Lp[i, j], fs.interaction_sp(sp[i, j], Rb[i, j]), rtol=1e-15)
                np.testing.assert_allclose(got[i, j], np.linalg.pinv(L[i, j]) @ e[i, j], rtol=1e-10,
                                           atol=1e-12 * np.abs(got[i, j]).max())
                np.testing.assert_allclose(got_p[i, j], np.linalg.pinv(Lp[i, j]) @ e[i, j], rtol=1e-10,
                                           atol=1e-12 * np.abs(got_p[i, j]).max())


def test_lsp_is_tp_times_ls():
    """Lsp = (d sp / d s) Ls (derivations §6)."""
    s, R = np.array([0.7, -1.3, 9.0]), 0.04
    rho, th = np.hypot(s[0], s[1]), np.arctan2(s[1], s[0])
    Tp = np.array([[np.cos(th), np.sin(th), 0], [-np.sin(th) / rho, np.cos(th) / rho, 0], [0, 0, 1]])
    np.testing.assert_allclose(fs.interaction_sp(fs.sp_from_s(s), R), Tp @ fs.interaction_s(s, R),
                               rtol=1e-13, atol=1e-13)


# ------------------------------------------------------------------------------------------------
# FeatureSet.pinv_times for every set and every mode
# ------------------------------------------------------------------------------------------------
def reference_interaction(name, f, R):
    if name == "s":
        return fs.interaction_s(f, R)
    if name == "sp":
        return fs.interaction_sp(f, R)
    if name == "ellipse":
        return fe.interaction_ellipse(f, R)
    if name == "sr":
        return fsr.interaction_sr(f, R)
    raise AssertionError(name)


def test_feature_set_registry():
    assert set(F.FEATURE_SETS) == {"s", "sp", "ellipse", "sr"}
    for name, fset in F.FEATURE_SETS.items():
        assert F.get_feature_set(name) is fset
        assert fset.name == name
    assert [F.FEATURE_SETS[k].size for k in ("s", "sp", "ellipse", "sr")] == [3, 3, 5, 4]
    with pytest.raises(ValueError, match="control.features"):
        F.get_feature_set("st")
    with pytest.raises(ValueError, match="moments"):
        F.FEATURE_SETS["ellipse"].value(np.array([0.0, 0.0, 10.0]))


def test_feature_set_values():
    O, R = np.array([-0.1, 0.05, 0.5]), 0.03
    s = O / R
    mn = projection.normalised_moments(O, R)
    np.testing.assert_array_equal(F.FEATURE_SETS["s"].value(s), s)
    np.testing.assert_allclose(F.FEATURE_SETS["sp"].value(s),
                               [np.hypot(s[0], s[1]), np.arctan2(s[1], s[0]), s[2]], rtol=1e-15)
    np.testing.assert_array_equal(F.FEATURE_SETS["ellipse"].value(s, mn), mn)
    np.testing.assert_allclose(F.FEATURE_SETS["sr"].value(s), np.r_[R / np.linalg.norm(O), O / np.linalg.norm(O)],
                               rtol=1e-14)
    # the sp error wraps theta, the others are plain differences
    a, b = np.array([1.0, np.pi - 0.1, 3.0]), np.array([1.0, -np.pi + 0.1, 2.0])
    np.testing.assert_allclose(F.FEATURE_SETS["sp"].error(a, b), [0.0, -0.2, 1.0], atol=1e-14)
    np.testing.assert_allclose(F.FEATURE_SETS["s"].error(a, b), a - b, rtol=0)


def two_poses(rng, n=None):
    shape = () if n is None else (n,)
    O = np.stack([rng.uniform(-0.25, 0.25, shape), rng.uniform(-0.2, 0.2, shape),
                  rng.uniform(0.35, 1.2, shape)], -1)
    Os = np.stack([rng.uniform(-0.25, 0.25, shape), rng.uniform(-0.2, 0.2, shape),
                   rng.uniform(0.35, 1.2, shape)], -1)
    return O, Os


def feature_pair(name, O, Os, R):
    fset = F.FEATURE_SETS[name]
    f = fset.value(O / R, projection.normalised_moments(O, R))
    fst = fset.value(Os / R, projection.normalised_moments(Os, R))
    return fset, f, fst


def numpy_pinv_applies(L):
    """numpy's default cut-off and the feature set's (1e-6) select the same singular values."""
    sv = np.linalg.svd(L, compute_uv=False)
    rel = sv / sv[0]
    return not np.any((rel > 1e-12) & (rel < 1e-5))


@pytest.mark.parametrize("mode", F.INTERACTION_MODES)
@pytest.mark.parametrize("name", sorted(F.FEATURE_SETS))
@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), R_hat=st.floats(0.005, 0.3))
def test_feature_set_pinv_times_matches_numpy(name, mode, seed, R_hat):
    rng = np.random.default_rng(seed)
    O, Os = two_poses(rng)
    fset, f, fst = feature_pair(name, O, Os, 0.04)        # features of a sphere of true radius 0.04
    Lc, Ld = reference_interaction(name, f, R_hat), reference_interaction(name, fst, R_hat)
    L_hat = {"current": Lc, "desired": Ld, "mean": 0.5 * (Lc + Ld)}[mode]
    np.testing.assert_allclose(fset.interaction_estimate(f, fst, R_hat, mode), L_hat, rtol=1e-13,
                               atol=1e-13 * np.abs(L_hat).max())
    if not numpy_pinv_applies(L_hat):
        return
    for e in (fset.error(f, fst), rng.normal(size=fset.size)):
        ref = np.linalg.pinv(L_hat) @ e
        got = fset.pinv_times(f, fst, e, R_hat, mode)
        assert got.shape == (6,)
        tol = 1e-8 if name == "ellipse" and mode == "mean" else 1e-10
        assert np.linalg.norm(got - ref) <= tol * np.linalg.norm(ref)


@pytest.mark.parametrize("mode", F.INTERACTION_MODES)
@pytest.mark.parametrize("name", ["ellipse", "sr"])
def test_rank_deficient_sets_use_the_1e6_cutoff(name, mode):
    rng = np.random.default_rng(17)
    O, Os = two_poses(rng)
    fset, f, fst = feature_pair(name, O, Os, 0.04)
    assert fset.pinv_rtol == 1e-6
    L = fset.interaction_estimate(f, fst, 0.04, mode)
    e = fset.error(f, fst)
    ref = np.linalg.pinv(L, rtol=1e-6) @ e
    np.testing.assert_allclose(fset.pinv_times(f, fst, e, 0.04, mode), ref, rtol=1e-9,
                               atol=1e-12 * np.abs(ref).max())


@pytest.mark.parametrize("mode", F.INTERACTION_MODES)
@pytest.mark.parametrize("name", sorted(F.FEATURE_SETS))
def test_feature_set_batch(name, mode):
    rng = np.random.default_rng(hash((name, mode)) % 2**32)
    O, Os = two_poses(rng, 6)
    O, Os = O.reshape(2, 3, 3), Os.reshape(2, 3, 3)
    R = rng.uniform(0.02, 0.05, (2, 3))
    fset = F.FEATURE_SETS[name]
    f = fset.value(O / R[..., None], projection.normalised_moments(O, R))
    fst = fset.value(Os / R[..., None], projection.normalised_moments(Os, R))
    assert f.shape == (2, 3, fset.size)
    e = fset.error(f, fst)
    L = fset.interaction(f, R)
    assert L.shape == (2, 3, fset.size, 6)
    u = fset.pinv_times(f, fst, e, R, mode)
    assert u.shape == (2, 3, 6)
    for i in range(2):
        for j in range(3):
            np.testing.assert_allclose(L[i, j], fset.interaction(f[i, j], R[i, j]), rtol=1e-14)
            uij = fset.pinv_times(f[i, j], fst[i, j], e[i, j], R[i, j], mode)
            np.testing.assert_allclose(u[i, j], uij, rtol=1e-9, atol=1e-12 * np.abs(uij).max())
    # a scalar radius broadcasts over the batch
    u0 = fset.pinv_times(f, fst, e, 0.03, mode)
    np.testing.assert_allclose(u0[1, 2], fset.pinv_times(f[1, 2], fst[1, 2], e[1, 2], 0.03, mode),
                               rtol=1e-9, atol=1e-12 * np.abs(u0[1, 2]).max())


def test_batch_shapes_of_feature_functions():
    rng = np.random.default_rng(2)
    s = rng.normal(size=(2, 3, 3)) + [0, 0, 6]
    sp = fs.sp_from_s(s)
    sr = fsr.sr_from_s(s)
    assert sp.shape == (2, 3, 3) and sr.shape == (2, 3, 4)
    assert fs.s_from_sp(sp).shape == (2, 3, 3)
    assert fsr.interaction_sr(sr, 0.1).shape == (2, 3, 4, 6)
    np.testing.assert_allclose(fsr.interaction_sr(sr, 0.1)[1, 0], fsr.interaction_sr(sr[1, 0], 0.1), rtol=1e-15)
    np.testing.assert_allclose(fs.sp_from_s(s)[0, 2], fs.sp_from_s(s[0, 2]), rtol=0)
    mn = projection.normalised_moments(s * 0.02, 0.02)
    assert fe.interaction_ellipse(mn, 0.02).shape == (2, 3, 5, 6)
    np.testing.assert_allclose(fe.interaction_ellipse(mn, 0.02)[1, 1], fe.interaction_ellipse(mn[1, 1], 0.02),
                               rtol=1e-14)
    e = fs.sp_error(sp, sp[::-1])
    assert e.shape == (2, 3, 3)
    np.testing.assert_array_equal(e[0, 1], fs.sp_error(sp[0, 1], sp[1, 1]))


# ------------------------------------------------------------------------------------------------
# sp: conversions and the theta error
# ------------------------------------------------------------------------------------------------
def test_sp_from_s_uses_atan2():
    np.testing.assert_allclose(fs.sp_from_s([-1.0, -1.0, 2.0]), [np.sqrt(2), -3 * np.pi / 4, 2.0], rtol=1e-15)
    np.testing.assert_allclose(fs.sp_from_s([-3.0, 4.0, -1.0]), [5.0, np.arctan2(4, -3), -1.0], rtol=1e-15)
    assert fs.sp_from_s([-2.0, 0.0, 5.0])[1] == np.pi


@settings(max_examples=200, deadline=None)
@given(rho=st.floats(1e-3, 1e3), theta=st.floats(-np.pi, np.pi, exclude_min=True), sz=st.floats(-1e3, 1e3))
def test_sp_s_roundtrip(rho, theta, sz):
    sp = np.array([rho, theta, sz])
    s = fs.s_from_sp(sp)
    assert np.hypot(s[0], s[1]) == pytest.approx(rho, rel=1e-14)
    back = fs.sp_from_s(s)
    assert back[0] == pytest.approx(rho, rel=1e-14)
    assert abs(fs.wrap_angle(back[1] - theta)) <= 1e-14
    assert back[2] == sz
    s2 = fs.s_from_sp(fs.sp_from_s(s))
    np.testing.assert_allclose(s2, s, rtol=1e-13, atol=1e-13 * rho)


@settings(max_examples=300, deadline=None)
@given(a=st.floats(-50.0, 50.0))
@example(a=np.pi)
@example(a=-np.pi)
@example(a=3 * np.pi)
@example(a=float(np.nextafter(np.pi, 4.0)))
@example(a=float(np.nextafter(-np.pi, -4.0)))
@example(a=0.0)
def test_wrap_angle_range(a):
    w = float(fs.wrap_angle(a))
    assert -np.pi < w <= np.pi
    k = (a - w) / (2 * np.pi)
    assert abs(k - round(k)) <= 1e-12 * max(1.0, abs(a))


@settings(max_examples=200, deadline=None)
@given(t=st.floats(-np.pi, np.pi), ts=st.floats(-np.pi, np.pi),
       rho=st.floats(0.01, 10), rhos=st.floats(0.01, 10))
def test_sp_error_wraps_theta(t, ts, rho, rhos):
    sp, sps = np.array([rho, t, 4.0]), np.array([rhos, ts, 5.5])
    before = sp.copy(), sps.copy()
    e = fs.sp_error(sp, sps)
    np.testing.assert_array_equal(sp, before[0])          # inputs untouched
    np.testing.assert_array_equal(sps, before[1])
    assert e[0] == rho - rhos and e[2] == -1.5
    assert -np.pi < e[1] <= np.pi
    assert abs(np.sin(e[1]) - np.sin(t - ts)) <= 1e-12 and abs(np.cos(e[1]) - np.cos(t - ts)) <= 1e-12


def test_sp_error_examples():
    e = fs.sp_error([1.0, np.pi, 0.0], [1.0, -np.pi, 0.0])
    assert e[1] == 0.0
    e = fs.sp_error([[1.0, 3.0, 0.0], [1.0, -3.0, 0.0]], [[1.0, -3.0, 0.0], [1.0, 3.0, 0.0]])
    np.testing.assert_allclose(e[:, 1], [6.0 - 2 * np.pi, 2 * np.pi - 6.0], atol=1e-15)
    # a difference of exactly +-pi maps to +pi
    assert fs.sp_error([1.0, np.pi / 2, 0.0], [1.0, -np.pi / 2, 0.0])[1] == np.pi
    assert fs.sp_error([1.0, -np.pi / 2, 0.0], [1.0, np.pi / 2, 0.0])[1] == np.pi
