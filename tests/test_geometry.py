"""Tests of spherevs.geometry (derivations §1: twists, exp_SE3, theta-u, poses)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spherevs import geometry as g

SETTINGS = settings(max_examples=40, deadline=None)

unit = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(unit, unit, unit).map(np.array)


def _unit_vector(a):
    a = np.asarray(a, float)
    n = np.linalg.norm(a)
    return a / n if n > 1e-3 else np.array([0.0, 0.0, 1.0])


def _rk4_point(X, v, w, T, steps=1000):
    """Integrate Xdot = -v - w x X over [0, T] with classical RK4 (vectorised over leading dims)."""
    X = np.array(X, float)
    h = T / steps

    def f(Y):
        return -v - np.cross(w, Y)

    for _ in range(steps):
        k1 = f(X)
        k2 = f(X + 0.5 * h * k1)
        k3 = f(X + 0.5 * h * k2)
        k4 = f(X + h * k3)
        X = X + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return X


def _expm(A, terms=30):
    """Matrix exponential by scaling and squaring of a Taylor series (independent of the library)."""
    A = np.asarray(A, float)
    norm = np.max(np.sum(np.abs(A), axis=-1))
    squarings = max(0, int(math.ceil(math.log2(norm))) + 1) if norm > 0.5 else 0
    A = A / 2.0**squarings
    E = np.eye(A.shape[-1])
    term = np.eye(A.shape[-1])
    for k in range(1, terms):
        term = term @ A / k
        E = E + term
    for _ in range(squarings):
        E = E @ E
    return E


def _twist_matrix(v, w):
    M = np.zeros((4, 4))
    M[:3, :3] = g.skew(w)
    M[:3, 3] = v
    return M


# --------------------------------------------------------------------------------------------------
# skew
# --------------------------------------------------------------------------------------------------

def test_skew_is_cross_product_and_antisymmetric():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(2, 3, 3))
    b = rng.normal(size=(2, 3, 3))
    S = g.skew(a)
    assert S.shape == (2, 3, 3, 3)
    np.testing.assert_allclose(np.einsum("...ij,...j->...i", S, b), np.cross(a, b), atol=1e-15)
    np.testing.assert_array_equal(S, -np.swapaxes(S, -1, -2))
    np.testing.assert_array_equal(g.skew([1.0, 2.0, 3.0]),
                                  [[0, -3, 2], [3, 0, -1], [-2, 1, 0]])


# --------------------------------------------------------------------------------------------------
# exp_so3
# --------------------------------------------------------------------------------------------------

def test_exp_so3_known_values():
    Rz = g.exp_so3([0.0, 0.0, math.pi / 2])
    np.testing.assert_allclose(Rz, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    np.testing.assert_array_equal(g.exp_so3(np.zeros(3)), np.eye(3))
    Rx = g.exp_so3([math.pi, 0.0, 0.0])
    np.testing.assert_allclose(Rx, np.diag([1.0, -1.0, -1.0]), atol=1e-15)


@SETTINGS
@given(vec3, st.floats(0.0, 3 * math.pi))
def test_exp_so3_orthonormal_and_matches_expm(axis, angle):
    p = _unit_vector(axis) * angle
    R = g.exp_so3(p)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)
    np.testing.assert_allclose(R, _expm(g.skew(p)), atol=1e-13)
    # the axis is fixed by the rotation
    np.testing.assert_allclose(R @ p, p, atol=1e-13)


@pytest.mark.parametrize("scale", [0.0, 1e-12, 1e-9, 1e-6, 1e-4 * (1 - 1e-9), 1e-4, 1e-4 * (1 + 1e-9), 1e-2])
def test_exp_so3_small_angles_series(scale):
    """The Taylor branch (theta < 1e-4) and the closed form agree with expm on both sides of the switch."""
    p = scale * _unit_vector([0.3, -0.5, 0.8])
    R = g.exp_so3(p)
    np.testing.assert_allclose(R, _expm(g.skew(p)), atol=2e-16, rtol=0)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-15)


def test_exp_so3_batch_shape():
    rng = np.random.default_rng(1)
    p = rng.normal(size=(2, 3, 3))
    p[0, 1] = 0.0
    R = g.exp_so3(p)
    assert R.shape == (2, 3, 3, 3)
    for idx in np.ndindex(2, 3):
        np.testing.assert_allclose(R[idx], g.exp_so3(p[idx]), atol=1e-15)
    np.testing.assert_allclose(R[0, 1], np.eye(3), atol=0)


# --------------------------------------------------------------------------------------------------
# exp_se3 and the motion model X' = Rd^T (X - td)
# --------------------------------------------------------------------------------------------------

twist_strategy = st.tuples(vec3, vec3, st.floats(0.0, 3.0), st.floats(0.0, 2.0), st.floats(0.05, 1.5))


@settings(max_examples=15, deadline=None)
@given(twist_strategy, vec3)
def test_exp_se3_is_exact_solution_of_point_motion(tw, X):
    """apply_twist_to_point equals RK4 integration of Xdot = -v - w x X over T (derivations §1)."""
    vdir, wdir, wnorm, vnorm, T = tw
    v = _unit_vector(vdir) * vnorm
    w = _unit_vector(wdir) * wnorm / T          # |T w| up to 3 rad
    X = 2.0 * X
    twist = np.concatenate([v, w])
    Xp = g.apply_twist_to_point(X, twist, T)
    Xrk = _rk4_point(X, v, w, T)
    np.testing.assert_allclose(Xp, Xrk, atol=1e-10, rtol=0)
    # and explicitly through (Rd, td)
    D = g.exp_se3(twist, T)
    np.testing.assert_allclose(D[:3, :3].T @ (X - D[:3, 3]), Xrk, atol=1e-10)


@SETTINGS
@given(twist_strategy)
def test_exp_se3_matches_matrix_exponential(tw):
    vdir, wdir, wnorm, vnorm, T = tw
    v = _unit_vector(vdir) * vnorm
    w = _unit_vector(wdir) * wnorm / T
    D = g.exp_se3(np.concatenate([v, w]), T)
    np.testing.assert_allclose(D, _expm(_twist_matrix(v, w) * T), atol=1e-12)
    np.testing.assert_array_equal(D[3], [0, 0, 0, 1])
    R = D[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(R, g.exp_so3(w * T), atol=1e-15)
    # V(p) formula of derivations §1
    p = w * T
    th = np.linalg.norm(p)
    if th > 1e-6:
        K = g.skew(p)
        V = np.eye(3) + (1 - math.cos(th)) / th**2 * K + (th - math.sin(th)) / th**3 * K @ K
        np.testing.assert_allclose(D[:3, 3], V @ v * T, atol=1e-13)


def test_exp_se3_pure_translation_and_pure_rotation():
    D = g.exp_se3([0.1, -0.2, 0.3, 0, 0, 0], 2.0)
    np.testing.assert_allclose(D[:3, :3], np.eye(3), atol=0)
    np.testing.assert_allclose(D[:3, 3], [0.2, -0.4, 0.6], atol=1e-16)
    # a point seen from a camera translating by +td moves by -td
    np.testing.assert_allclose(g.apply_twist_to_point([1.0, 1.0, 1.0], [0.1, -0.2, 0.3, 0, 0, 0], 2.0),
                               [0.8, 1.4, 0.4], atol=1e-15)
    D = g.exp_se3([0, 0, 0, 0, 0, math.pi / 2], 1.0)
    np.testing.assert_allclose(D[:3, 3], 0.0, atol=0)
    # camera rotates +90 deg about its optical axis: a point on +x appears on -y
    np.testing.assert_allclose(g.apply_twist_to_point([1.0, 0, 2.0], [0, 0, 0, 0, 0, math.pi / 2], 1.0),
                               [0.0, -1.0, 2.0], atol=1e-15)


def test_exp_se3_one_parameter_subgroup_and_inverse():
    twist = np.array([0.3, -0.1, 0.5, 0.7, -0.4, 0.9])
    D1 = g.exp_se3(twist, 0.4)
    D2 = g.exp_se3(twist, 0.7)
    np.testing.assert_allclose(D1 @ D2, g.exp_se3(twist, 1.1), atol=1e-14)
    np.testing.assert_allclose(g.exp_se3(twist, -0.4), g.inv_pose(D1), atol=1e-14)
    np.testing.assert_allclose(g.exp_se3(-twist, 0.4), g.inv_pose(D1), atol=1e-14)
    np.testing.assert_array_equal(g.exp_se3(twist, 0.0), np.eye(4))


@pytest.mark.parametrize("wscale", [0.0, 1e-12, 1e-8, 1e-5, 1e-4, 2e-4])
def test_exp_se3_small_rotation_series(wscale):
    v = np.array([0.2, 0.5, -0.3])
    w = wscale * _unit_vector([1.0, 2.0, -0.5])
    D = g.exp_se3(np.concatenate([v, w]), 1.0)
    # the closed form of (1 - cos t)/t^2 just above the series switch (t = 1e-4) loses ~1e-8 relative,
    # which shows up as <= 1e-13 in td; the rotation part stays at rounding level
    np.testing.assert_allclose(D[:3, :3], _expm(g.skew(w)), atol=2e-16, rtol=0)
    np.testing.assert_allclose(D, _expm(_twist_matrix(v, w)), atol=2e-13, rtol=0)


def test_exp_se3_and_apply_twist_batch_shapes():
    rng = np.random.default_rng(2)
    tw = rng.normal(size=(2, 3, 6))
    dt = rng.uniform(0.1, 1.0, size=(2, 3))
    X = rng.normal(size=(2, 3, 3))
    D = g.exp_se3(tw, dt)
    Xp = g.apply_twist_to_point(X, tw, dt)
    assert D.shape == (2, 3, 4, 4)
    assert Xp.shape == (2, 3, 3)
    for idx in np.ndindex(2, 3):
        np.testing.assert_allclose(D[idx], g.exp_se3(tw[idx], dt[idx]), atol=1e-15)
        np.testing.assert_allclose(Xp[idx], _rk4_point(X[idx], tw[idx][:3], tw[idx][3:], dt[idx], 300),
                                   atol=1e-9)
    # scalar dt broadcasts over the batch
    np.testing.assert_allclose(g.exp_se3(tw, 0.5)[1, 2], g.exp_se3(tw[1, 2], 0.5), atol=1e-15)
    # many points, one twist
    Xp1 = g.apply_twist_to_point(X, tw[0, 0], 0.3)
    D1 = g.exp_se3(tw[0, 0], 0.3)
    np.testing.assert_allclose(Xp1, (X - D1[:3, 3]) @ D1[:3, :3], atol=1e-15)


def test_camera_pose_update_consistent_with_point_motion():
    """Moving the camera pose g -> g exp_SE3 and re-expressing a world point gives X' = Rd^T (X - td)."""
    rng = np.random.default_rng(3)
    wMc = g.make_pose(g.exp_so3(rng.normal(size=3)), rng.normal(size=3))
    Xw = np.append(rng.normal(size=3), 1.0)
    twist = rng.normal(size=6)
    X = (g.inv_pose(wMc) @ Xw)[:3]
    wMc2 = wMc @ g.exp_se3(twist, 0.3)
    X2 = (g.inv_pose(wMc2) @ Xw)[:3]
    np.testing.assert_allclose(X2, g.apply_twist_to_point(X, twist, 0.3), atol=1e-14)


# --------------------------------------------------------------------------------------------------
# thetau
# --------------------------------------------------------------------------------------------------

@settings(max_examples=80, deadline=None)
@given(vec3, st.floats(0.0, math.pi, exclude_max=True))
def test_thetau_inverts_exp_so3(axis, angle):
    p = _unit_vector(axis) * angle
    tu = g.thetau(g.exp_so3(p))
    np.testing.assert_allclose(tu, p, atol=1e-12, rtol=0)


@pytest.mark.parametrize("angle", [0.0, 1e-15, 1e-12, 1e-9, 1e-6, 1e-4, 0.5, 2.0, 2.69, 2.7,
                                   math.pi - 1e-3, math.pi - 1e-6, math.pi - 1e-9, math.pi - 1e-12])
@pytest.mark.parametrize("axis", [[1, 0, 0], [0, 1, 0], [0, 0, -1], [0.3, -0.5, 0.8], [-1, -1, 1e-3]])
def test_thetau_edge_angles(angle, axis):
    p = _unit_vector(axis) * angle
    tu = g.thetau(g.exp_so3(p))
    # relative accuracy near 0, absolute accuracy elsewhere
    np.testing.assert_allclose(tu, p, atol=1e-12 if angle > 1e-3 else 1e-15 * max(angle, 1e-3), rtol=1e-10)
    assert np.linalg.norm(tu) <= math.pi + 1e-15


@pytest.mark.parametrize("axis", [[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.3, -0.5, 0.8], [-1, 2, 3]])
def test_thetau_exactly_pi_axis_up_to_sign(axis):
    u = _unit_vector(axis)
    tu = g.thetau(g.exp_so3(math.pi * u))
    assert np.linalg.norm(tu) == pytest.approx(math.pi, abs=1e-12)
    assert min(np.linalg.norm(tu - math.pi * u), np.linalg.norm(tu + math.pi * u)) < 1e-12
    # also from the exact matrix 2 u u^T - I
    tu = g.thetau(2 * np.outer(u, u) - np.eye(3))
    assert min(np.linalg.norm(tu - math.pi * u), np.linalg.norm(tu + math.pi * u)) < 1e-12


@settings(max_examples=40, deadline=None)
@given(vec3, st.floats(0.0, 20.0))
def test_exp_so3_of_thetau_is_identity_map(axis, angle):
    """For any rotation (angles beyond pi included), exp(thetau(R)) = R and |thetau| <= pi."""
    R = g.exp_so3(_unit_vector(axis) * angle)
    tu = g.thetau(R)
    assert np.linalg.norm(tu) <= math.pi + 1e-12
    np.testing.assert_allclose(g.exp_so3(tu), R, atol=1e-12)
    expected = math.acos(np.clip(0.5 * (np.trace(R) - 1), -1, 1))
    assert np.linalg.norm(tu) == pytest.approx(expected, abs=1e-7)


@pytest.mark.filterwarnings("error")
def test_thetau_batch_shape_with_mixed_branches():
    u = _unit_vector([0.2, -0.7, 0.4])
    angles = np.array([[0.0, 1e-9, 0.3], [2.0, math.pi - 1e-9, math.pi - 0.05]])
    p = angles[..., None] * u
    tu = g.thetau(g.exp_so3(p))
    assert tu.shape == (2, 3, 3)
    np.testing.assert_allclose(tu, p, atol=1e-12)
    for idx in np.ndindex(2, 3):
        np.testing.assert_allclose(tu[idx], g.thetau(g.exp_so3(p[idx])), atol=1e-15)


# --------------------------------------------------------------------------------------------------
# poses
# --------------------------------------------------------------------------------------------------

def test_make_pose_and_inv_pose():
    rng = np.random.default_rng(4)
    R = g.exp_so3(rng.normal(size=(2, 3, 3)))
    t = rng.normal(size=(2, 3, 3))
    M = g.make_pose(R, t)
    assert M.shape == (2, 3, 4, 4)
    np.testing.assert_array_equal(M[..., :3, :3], R)
    np.testing.assert_array_equal(M[..., :3, 3], t)
    np.testing.assert_array_equal(M[..., 3, :], np.broadcast_to([0, 0, 0, 1.0], (2, 3, 4)))
    Mi = g.inv_pose(M)
    assert Mi.shape == (2, 3, 4, 4)
    np.testing.assert_allclose(Mi @ M, np.broadcast_to(np.eye(4), M.shape), atol=1e-14)
    np.testing.assert_allclose(M @ Mi, np.broadcast_to(np.eye(4), M.shape), atol=1e-14)
    np.testing.assert_allclose(Mi, np.linalg.inv(M), atol=1e-13)
    np.testing.assert_allclose(g.inv_pose(Mi), M, atol=1e-14)
    # defaults and broadcasting
    np.testing.assert_array_equal(g.make_pose(), np.eye(4))
    np.testing.assert_array_equal(g.make_pose(t=[1.0, 2.0, 3.0])[:3, 3], [1, 2, 3])
    assert g.make_pose(R=np.eye(3), t=np.zeros((5, 3))).shape == (5, 4, 4)
    assert g.make_pose(R=R, t=np.zeros(3)).shape == (2, 3, 4, 4)


def test_check_pose_accepts_rigid_and_returns_array():
    M = g.make_pose(g.exp_so3([0.1, 0.2, 0.3]), [1.0, 2.0, 3.0])
    out = g.check_pose(M.tolist(), name="cMo")
    assert isinstance(out, np.ndarray)
    np.testing.assert_array_equal(out, M)
    # within tolerance
    g.check_pose(M + 1e-9, name="cMo")


@pytest.mark.parametrize("bad, fragment", [
    (np.eye(3), "4x4"),
    (np.eye(4)[None], "4x4"),
    ("not a matrix", "numeric"),
    ([[1, 0, 0, 0], [0, 1, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "numeric"),
    (np.where(np.eye(4) == 1, np.nan, 0.0), "non-finite"),
    (np.diag([1.0, 1.0, 1.0, 1.0]) * np.array([1, 1, 1, 1.0]) + np.diag([np.inf, 0, 0, 0]), "non-finite"),
    (np.diag([2.0, 1.0, 1.0, 1.0]), "rotation"),
    (np.diag([-1.0, 1.0, 1.0, 1.0]), "rotation"),                    # reflection, det = -1
    (np.array([[1, 0.1, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]]), "rotation"),
    (np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1.0]]), "last row"),
    (np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 2.0]]), "last row"),
])
def test_check_pose_errors_name_the_field(bad, fragment):
    with pytest.raises(ValueError) as exc:
        g.check_pose(bad, name="scenario.start_pose")
    msg = str(exc.value)
    assert msg.startswith("scenario.start_pose:")
    assert fragment in msg


def test_check_pose_default_name_and_tolerance():
    with pytest.raises(ValueError, match=r"^pose: "):
        g.check_pose(np.zeros((4, 4)))
    M = np.eye(4)
    M[0, 1] = 1e-4
    g.check_pose(M, tol=1e-3)
    with pytest.raises(ValueError, match="rotation"):
        g.check_pose(M, tol=1e-6)


# --------------------------------------------------------------------------------------------------
# unstack / stack
# --------------------------------------------------------------------------------------------------

def test_unstack_and_stack_round_trip():
    x = np.arange(24.0).reshape(2, 4, 3)
    comps = g.unstack(x)
    assert len(comps) == 3 and all(c.shape == (2, 4) for c in comps)
    np.testing.assert_array_equal(comps[1], x[..., 1])
    np.testing.assert_array_equal(g.stack(comps), x)
    one = g.unstack([1.0, 2.0, 3.0])
    assert len(one) == 3 and all(np.ndim(c) == 0 for c in one)
    out = g.stack(one)
    assert out.shape == (3,) and out.dtype == float
    np.testing.assert_array_equal(out, [1.0, 2.0, 3.0])
    # mixed scalar / batch components broadcast
    np.testing.assert_array_equal(g.stack([1.0, np.array([2.0, 3.0])]), [[1.0, 2.0], [1.0, 3.0]])
