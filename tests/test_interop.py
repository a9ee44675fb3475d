"""Poses and twists from other libraries (spherevs.interop), and spherevs.geometry's SE(3)
exponential and theta-u cross-checked against scipy and pytransform3d (independent implementations)."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from spherevs import geometry as g
from spherevs.interop import as_pose, exp_coords_to_twist, twist_to_exp_coords

_transform = pytest.importorskip("scipy.spatial.transform")
Rotation = _transform.Rotation
RT = getattr(_transform, "RigidTransform", None)          # scipy >= 1.16


def _random_poses(rng, n):
    R = Rotation.random(n, random_state=rng).as_matrix()
    M = np.zeros((n, 4, 4))
    M[:, :3, :3], M[:, :3, 3], M[:, 3, 3] = R, rng.normal(0, 0.5, (n, 3)), 1.0
    return M


def _angles():
    """Rotation angles from 0 to pi, with the hard ends: exactly 0, tiny, and pi from below."""
    return np.array([0.0, 1e-12, 1e-9, 1e-6, 1e-4, 1e-3, 0.1, 1.0, 2.0, 3.0, np.pi - 1e-3, np.pi - 1e-6,
                     np.pi - 1e-9, np.pi])


def _rotvecs(rng):
    th = np.concatenate([_angles(), rng.uniform(0, np.pi, 40)])
    u = rng.normal(size=(th.size, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    u[:3] = np.eye(3)                      # axis-aligned ones too (the near-pi branch picks a column)
    return th[:, None] * u


# ---------------------------------------------------------------- as_pose
def test_as_pose_numpy_and_lists():
    M = _random_poses(np.random.default_rng(0), 3)
    np.testing.assert_array_equal(as_pose(M[0]), M[0])
    np.testing.assert_array_equal(as_pose(M), M)
    np.testing.assert_array_equal(as_pose(M[0].tolist()), M[0])
    np.testing.assert_array_equal(as_pose([M[0], M[1]]), M[:2])
    assert as_pose(M.astype(np.float32), check=False).dtype == np.float64


@pytest.mark.parametrize("bad, fragment", [
    (np.eye(3), "4x4"), (np.zeros((2, 4, 3)), "4x4"), ("eye", "numeric"), (None, "4x4"),
    (np.diag([1.0, 1.0, -1.0, 1.0]), "rotation"), (np.full((4, 4), np.nan), "non-finite"),
    (np.stack([np.eye(4), np.diag([2.0, 1, 1, 1])]), "pose [1]"),
    (np.array([[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [1, 0, 0, 1]]), "last row"),
])
def test_as_pose_errors_name_the_field(bad, fragment):
    with pytest.raises(ValueError) as exc:
        as_pose(bad, "goal.cMo")
    assert str(exc.value).startswith("goal.cMo: ") and fragment in str(exc.value)
    assert "\n" not in str(exc.value)


@settings(max_examples=60, deadline=None)
@given(st.one_of(st.none(), st.text(max_size=5), st.floats(), st.lists(st.floats(), max_size=5),
                 st.lists(st.lists(st.floats(allow_nan=True), min_size=4, max_size=4), min_size=4, max_size=4),
                 st.dictionaries(st.text(max_size=2), st.integers(), max_size=2)))
def test_as_pose_bad_inputs_raise_value_error_only(x):
    try:
        M = as_pose(x, "start.cMo")
    except ValueError as exc:
        assert str(exc).startswith("start.cMo: ")
    else:                                   # only a rigid 4x4 gets through
        R = M[:3, :3]
        assert M.shape == (4, 4) and np.allclose(R.T @ R, np.eye(3), atol=1e-6)


def test_as_pose_spatialmath_one_and_many():
    sm = pytest.importorskip("spatialmath")
    T = sm.SE3.Rx(0.3) * sm.SE3.Trans(0.1, -0.2, 0.8) * sm.SE3.Rz(-1.2)
    np.testing.assert_allclose(as_pose(T), T.A, atol=0)
    many = sm.SE3([sm.SE3.Ry(0.2), T, sm.SE3.Trans(0, 0, 1)])
    out = as_pose(many)
    assert out.shape == (3, 4, 4)
    for i in range(3):
        np.testing.assert_allclose(out[i], many[i].A, atol=0)


def test_as_pose_scipy_rigid_transform_one_and_many():
    if RT is None:
        pytest.skip("scipy < 1.16 has no RigidTransform")
    M = _random_poses(np.random.default_rng(1), 5)
    np.testing.assert_allclose(as_pose(RT.from_matrix(M[0])), M[0], atol=1e-12)
    np.testing.assert_allclose(as_pose(RT.from_matrix(M)), M, atol=1e-12)
    # a scipy Rotation (3x3) is not a pose
    with pytest.raises(ValueError, match="4x4"):
        as_pose(Rotation.from_rotvec([0.1, 0, 0]), "cMo")


class _VispLike:
    """ViSP's HomogeneousMatrix as the Python bindings show it: ``numpy()`` (a view) and ``M[i, j]``."""

    def __init__(self, M):
        self._M = np.array(M)

    def numpy(self):
        return self._M


class _IndexOnly:
    def __init__(self, M):
        self._M = np.array(M)

    def __getitem__(self, ij):
        i, j = ij
        return float(self._M[i, j])


def test_as_pose_visp_duck_types():
    M = _random_poses(np.random.default_rng(2), 2)
    np.testing.assert_array_equal(as_pose(_VispLike(M[0])), M[0])
    np.testing.assert_array_equal(as_pose(_IndexOnly(M[1])), M[1])
    np.testing.assert_array_equal(as_pose([_VispLike(M[0]), _IndexOnly(M[1])]), M)
    out = as_pose(_VispLike(M[0]))
    out[0, 3] = 99.0                             # a copy: the ViSP matrix is not modified
    assert _VispLike(M[0]).numpy()[0, 3] != 99.0


def test_public_entry_points_take_other_libraries_poses():
    """Scenario construction (check_pose), run_batch's start poses and render take an SE3."""
    sm = pytest.importorskip("spatialmath")
    from spherevs import scenario_from_dict
    from spherevs.scenario import read_toml
    from spherevs.simulation import run_batch
    d = read_toml("examples/fig7.toml")
    d["control"]["iterations"] = 20
    ref = scenario_from_dict(d)
    start = sm.SE3.Trans(0.12, -0.08, 0.8)
    d["start"]["cMo"] = start
    sc = scenario_from_dict(d)
    np.testing.assert_array_equal(sc.start_cMo, ref.start_cMo)
    b0 = run_batch(ref, record="summary")
    b1 = run_batch(ref, start_cMo=sm.SE3([start, start]), record="summary")
    assert b1.final_cMo.shape == (2, 4, 4)
    np.testing.assert_allclose(b1.final_cMo[1], b0.final_cMo[0], atol=1e-12)
    pytest.importorskip("cv2")
    from spherevs import render
    np.testing.assert_array_equal(render(ref.camera, start, ref.target), render(ref.camera, start.A, ref.target))


# ---------------------------------------------------------------- twists and exponentials
def _twists(rng):
    w = _rotvecs(rng)
    v = rng.normal(0, 0.3, w.shape)
    return np.concatenate([v, w], 1)


def test_exp_se3_matches_scipy_rigid_transform():
    if RT is None:
        pytest.skip("scipy < 1.16 has no RigidTransform")
    tw = _twists(np.random.default_rng(3))
    dt = 0.04
    ours = g.exp_se3(tw / dt, dt)                       # twist (v, w) held dt seconds
    theirs = RT.from_exp_coords(twist_to_exp_coords(tw / dt, dt)).as_matrix()
    np.testing.assert_allclose(ours, theirs, atol=1e-12)


def test_exp_se3_matches_pytransform3d():
    pt = pytest.importorskip("pytransform3d.transformations")
    tw = _twists(np.random.default_rng(4))
    xi = twist_to_exp_coords(tw)
    ours = g.exp_se3(tw)
    for i in range(len(tw)):
        np.testing.assert_allclose(ours[i], pt.transform_from_exponential_coordinates(xi[i]), atol=1e-12)


def test_exp_se3_matches_spatialmath_twist_order():
    sm = pytest.importorskip("spatialmath")
    tw = _twists(np.random.default_rng(5))[:20]
    for t in tw:                                         # spatialmath orders a twist (v, w) as spherevs
        np.testing.assert_allclose(g.exp_se3(t), sm.SE3.Exp(t).A, atol=1e-12)


def test_exp_coords_round_trip_with_scipy_log():
    if RT is None:
        pytest.skip("scipy < 1.16 has no RigidTransform")
    rng = np.random.default_rng(6)
    tw = _twists(rng)
    tw = tw[np.linalg.norm(tw[:, 3:], axis=1) < np.pi - 1e-3]   # the log is unique below pi
    dt = 0.5
    M = g.exp_se3(tw, dt)
    back = exp_coords_to_twist(RT.from_matrix(M).as_exp_coords(), dt)
    np.testing.assert_allclose(back, tw, atol=1e-9)
    # the conversions are exact inverses, batch-first
    np.testing.assert_array_equal(exp_coords_to_twist(twist_to_exp_coords(tw, dt), dt), tw)
    with pytest.raises(ValueError, match="6"):
        twist_to_exp_coords(np.zeros(5))


# ---------------------------------------------------------------- theta-u (log of SO(3))
def _same_rotation_vector(a, b, atol):
    """Equal, or (at theta = pi, where u and -u give the same rotation) opposite."""
    if np.allclose(a, b, atol=atol):
        return True
    return abs(np.linalg.norm(a) - np.pi) < 1e-6 and np.allclose(a, -b, atol=atol)


def test_thetau_matches_scipy_rotvec():
    rng = np.random.default_rng(7)
    p = _rotvecs(rng)
    R = Rotation.from_rotvec(p).as_matrix()
    ours = g.thetau(R)                                   # batch
    theirs = Rotation.from_matrix(R).as_rotvec()
    for i in range(len(p)):
        assert _same_rotation_vector(ours[i], theirs[i], 1e-8), (p[i], ours[i], theirs[i])
    # and the rotation it gives back is R (scipy's exponential)
    np.testing.assert_allclose(Rotation.from_rotvec(ours).as_matrix(), R, atol=1e-12)


def test_thetau_matches_pytransform3d():
    pr = pytest.importorskip("pytransform3d.rotations")
    rng = np.random.default_rng(8)
    p = _rotvecs(rng)
    R = np.stack([pr.matrix_from_compact_axis_angle(x) for x in p])
    ours = g.thetau(R)
    for i in range(len(p)):
        theirs = pr.compact_axis_angle_from_matrix(R[i])
        assert _same_rotation_vector(ours[i], theirs, 1e-7), (p[i], ours[i], theirs)
        np.testing.assert_allclose(g.exp_so3(ours[i]), R[i], atol=1e-12)


def test_exp_so3_matches_scipy_near_zero_and_pi():
    p = _rotvecs(np.random.default_rng(9))
    np.testing.assert_allclose(g.exp_so3(p), Rotation.from_rotvec(p).as_matrix(), atol=1e-14)
