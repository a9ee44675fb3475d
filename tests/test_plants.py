"""Plants: free-flying camera and the UR5 arm (pinocchio) with an eye-in-hand camera."""
import numpy as np
import pytest

from spherevs.geometry import exp_se3, exp_so3, inv_pose, make_pose, skew, thetau
from spherevs.plants import ArmPlant, FreeCamera, PLANT_STATUSES, ur5_urdf_path


def _has_pinocchio():
    try:
        import pinocchio  # noqa: F401
    except ImportError:
        return False
    return True


# the free camera needs nothing; every arm test needs the optional pinocchio ("pin")
needs_pin = pytest.mark.skipif(not _has_pinocchio(), reason="pinocchio (pip install pin) is not installed")

# UR5 standard DH table (d, a, alpha), theta_i = q_i
DH = [(0.089159, 0.0, np.pi / 2), (0.0, -0.425, 0.0), (0.0, -0.39225, 0.0),
      (0.10915, 0.0, np.pi / 2), (0.09465, 0.0, -np.pi / 2), (0.0823, 0.0, 0.0)]
HOME = np.array([0.3, -1.2, 1.4, -1.8, -1.4, 0.5])
EMC = make_pose(exp_so3([0.1, -0.2, 0.3]), [0.02, -0.01, 0.05])


def dh_flange(q):
    """Independent forward kinematics: product of Rz(q) Tz(d) Tx(a) Rx(alpha)."""
    M = np.eye(4)
    for qi, (d, a, al) in zip(q, DH):
        ct, st, ca, sa = np.cos(qi), np.sin(qi), np.cos(al), np.sin(al)
        M = M @ np.array([[ct, -st * ca, st * sa, a * ct],
                          [st, ct * ca, -ct * sa, a * st],
                          [0.0, sa, ca, d],
                          [0.0, 0.0, 0.0, 1.0]])
    return M


def log_se3(M):
    """Twist (v, w) with exp_se3(twist) = M (inverse of the derivations §1 exponential)."""
    w = thetau(M[:3, :3])
    t = np.linalg.norm(w)
    K = skew(w)
    if t < 1e-8:
        V = np.eye(3) + K / 2 + K @ K / 6
    else:
        V = np.eye(3) + (1 - np.cos(t)) / t**2 * K + (t - np.sin(t)) / t**3 * K @ K
    return np.concatenate([np.linalg.solve(V, M[:3, 3]), w])


@pytest.fixture(scope="module")
def arm():
    if not _has_pinocchio():
        pytest.skip("pinocchio (pip install pin) is not installed")
    return ArmPlant.ur5(eMc=EMC, q0=HOME)


def test_statuses_and_free_camera():
    assert PLANT_STATUSES == ("ok", "joint_limit", "singular")
    wMc = make_pose(exp_so3([0.2, 0.1, -0.3]), [0.1, 0.2, 0.3])
    cam = FreeCamera(wMc)
    v = np.array([0.1, -0.2, 0.05, 0.3, -0.1, 0.2])
    x, status = cam.step(cam.initial_state, v, 0.04)
    assert status == "ok"
    np.testing.assert_allclose(x, wMc @ exp_se3(v, 0.04), atol=1e-15)
    np.testing.assert_allclose(cam.camera_pose(x), x)
    # batch-first
    xb, _ = cam.step(np.stack([wMc, wMc]), np.stack([v, -v]), 0.04)
    np.testing.assert_allclose(xb[1], wMc @ exp_se3(-v, 0.04), atol=1e-15)


@needs_pin
def test_urdf_is_shipped_and_kinematics_only():
    text = open(ur5_urdf_path()).read()
    assert "<mesh" not in text and "package://" not in text
    arm = ArmPlant.ur5()
    assert arm.n == 6
    np.testing.assert_allclose(arm.upper, 2 * np.pi)
    np.testing.assert_allclose(arm.lower, -2 * np.pi)
    np.testing.assert_allclose(arm.velocity_limits, 3.15)


@needs_pin
def test_forward_kinematics_matches_dh():
    rng = np.random.default_rng(0)
    arm0 = ArmPlant.ur5()                     # eMc = I: the camera frame is the flange (DH frame 6)
    arm1 = ArmPlant.ur5(eMc=EMC)
    # the classical zero-configuration flange position of the UR5
    np.testing.assert_allclose(arm0.camera_pose(np.zeros(6))[:3, 3],
                               [-0.425 - 0.39225, -0.10915 - 0.0823, 0.089159 - 0.09465], atol=1e-12)
    for q in rng.uniform(-np.pi, np.pi, (20, 6)):
        np.testing.assert_allclose(arm0.camera_pose(q), dh_flange(q), atol=1e-12)
        np.testing.assert_allclose(arm1.camera_pose(q), dh_flange(q) @ EMC, atol=1e-12)
    base = make_pose(exp_so3([0.0, 0.0, 0.7]), [1.0, 2.0, 0.5])
    arm2 = ArmPlant.ur5(eMc=EMC, base_pose=base)
    np.testing.assert_allclose(arm2.camera_pose(HOME), base @ dh_flange(HOME) @ EMC, atol=1e-12)


def test_camera_jacobian_against_finite_differences(arm):
    rng = np.random.default_rng(1)
    h = 1e-6
    for q in [HOME] + list(rng.uniform(-np.pi, np.pi, (5, 6))):
        J = arm.camera_jacobian(q)
        assert J.shape == (6, 6)
        M0inv = inv_pose(arm.camera_pose(q))
        Jfd = np.zeros((6, 6))
        for i in range(6):
            dq = np.zeros(6)
            dq[i] = h
            tp = log_se3(M0inv @ arm.camera_pose(q + dq))
            tm = log_se3(M0inv @ arm.camera_pose(q - dq))
            Jfd[:, i] = (tp - tm) / (2 * h)
        np.testing.assert_allclose(J, Jfd, atol=1e-8)


def test_pinv_follows_twist_exactly_to_first_order(arm):
    v = np.array([0.05, -0.03, 0.02, 0.1, -0.2, 0.15])
    q_dot, status = arm.joint_velocities(HOME, v)
    assert status == "ok"
    np.testing.assert_allclose(arm.camera_jacobian(HOME) @ q_dot, v, atol=1e-12)
    dls = ArmPlant.ur5(eMc=EMC, method="dls", damping=1e-3)
    q_dot2, _ = dls.joint_velocities(HOME, v)
    np.testing.assert_allclose(dls.camera_jacobian(HOME) @ q_dot2, v, atol=1e-4 * np.linalg.norm(v))
    np.testing.assert_allclose(arm.resolution_matrix(HOME), np.linalg.inv(arm.camera_jacobian(HOME)),
                               atol=1e-10)


def test_constant_twist_followed_as_exp_se3(arm):
    """Integrating q_dot = J^+ v with step() moves the camera as exp_SE3(v t); the error is O(T)."""
    v = np.array([0.04, -0.02, 0.03, 0.2, -0.1, 0.15])
    t_end = 0.4
    errs = []
    for T in (0.01, 0.005):
        q = HOME.copy()
        for _ in range(round(t_end / T)):
            q, status = arm.step(q, v, T)
            assert status == "ok"
        expect = arm.camera_pose(HOME) @ exp_se3(v, t_end)
        errs.append(np.linalg.norm(log_se3(inv_pose(expect) @ arm.camera_pose(q))))
    assert errs[0] < 2e-3                     # a 1e-3-level drift of a ~0.1-unit motion
    assert 1.7 < errs[0] / errs[1] < 2.3      # first order in T
    # one small step: camera displacement equals exp_SE3(v T) to second order
    T = 1e-4
    q1, _ = arm.step(HOME, v, T)
    D = inv_pose(arm.camera_pose(HOME)) @ arm.camera_pose(q1)
    np.testing.assert_allclose(log_se3(D) / T, v, atol=1e-5)


def test_wrist_singularity_reports_singular(arm):
    q = HOME.copy()
    q[4] = 0.0                                # q5 = 0: axes of joints 4 and 6 aligned
    assert arm.singular_values(q)[-1] < 1e-12
    assert arm.manipulability(q) < 1e-12
    v = np.array([0.02, 0.01, 0.0, 0.0, 0.1, 0.0])
    q_dot, status = arm.joint_velocities(q, v, 0.04)
    assert status == "singular"
    assert np.all(np.isfinite(q_dot)) and np.all(np.abs(q_dot) <= arm.velocity_limits)
    q[4] = 0.01                               # sigma_min ~ 0.27 q5 = 2.7e-3 < 1e-2
    assert arm.joint_velocities(q, v, 0.04)[1] == "singular"
    q[4] = 0.2
    assert arm.joint_velocities(q, 0.01 * v, 0.04)[1] == "ok"
    # elbow singularity q3 = 0 (arm stretched)
    q = HOME.copy()
    q[2] = 0.0
    assert arm.step(q, v, 0.04)[1] == "singular"


def test_velocity_limits_scale_whole_vector(arm):
    v = np.array([2.0, -1.0, 1.5, 3.0, -2.0, 2.5])       # far too fast
    raw = arm.resolution_matrix(HOME) @ v
    q_dot, status = arm.joint_velocities(HOME, v)
    assert status == "joint_limit"
    assert np.max(np.abs(q_dot) / arm.velocity_limits) == pytest.approx(1.0)
    np.testing.assert_allclose(q_dot / np.linalg.norm(q_dot), raw / np.linalg.norm(raw), atol=1e-12)


@needs_pin
def test_step_never_exceeds_joint_limits():
    lo = HOME - np.array([0.05, 0.1, 0.02, 0.3, 0.05, 0.1])
    hi = HOME + np.array([0.1, 0.05, 0.03, 0.02, 0.4, 0.1])
    arm = ArmPlant.ur5(eMc=EMC, q0=HOME, joint_position_limits=(lo, hi), joint_velocity_limits=1.0)
    rng = np.random.default_rng(3)
    q = HOME.copy()
    seen = set()
    for k in range(300):
        v = rng.normal(size=6) * np.array([0.3, 0.3, 0.3, 1.0, 1.0, 1.0])
        T = rng.choice([0.01, 0.04, 0.2])
        q_dot, _ = arm.joint_velocities(q, v, T)
        assert np.all(np.abs(q_dot) <= arm.velocity_limits * (1 + 1e-12))
        q, status = arm.step(q, v, T)
        seen.add(status)
        assert np.all(q >= lo) and np.all(q <= hi), k
    assert "joint_limit" in seen
    # a joint exactly at its limit and pushed into it stops the arm
    at = HOME.copy()
    at[3] = hi[3]
    J = arm.camera_jacobian(at)
    q_dot, status = arm.joint_velocities(at, J[:, 3] * 0.1, 0.04)
    assert status == "joint_limit" and np.allclose(q_dot, 0.0)
    # and is free to move away from it
    q_dot, status = arm.joint_velocities(at, -J[:, 3] * 0.1, 0.04)
    assert status == "ok"
    np.testing.assert_allclose(q_dot, -0.1 * np.eye(6)[3], atol=1e-10)


@needs_pin
def test_invalid_inputs_name_the_field():
    with pytest.raises(ValueError, match="plant.q0"):
        ArmPlant.ur5(q0=[0.0] * 5)
    with pytest.raises(ValueError, match="joint 2"):
        ArmPlant.ur5(q0=[0.0, 7.0, 0, 0, 0, 0])
    with pytest.raises(ValueError, match="plant.eMc"):
        ArmPlant.ur5(eMc=np.ones((4, 4)))
    with pytest.raises(ValueError, match="plant.method"):
        ArmPlant.ur5(method="jt")
    with pytest.raises(ValueError, match="flange_frame"):
        ArmPlant.ur5(flange_frame="nope")


@needs_pin
@pytest.mark.parametrize("method", ["pinv", "dls"])
def test_batched_kinematics_and_limit_terms_equal_pinocchio(method):
    """ArmPlant.kinematics / resolution_matrices / joint_limit_terms / step_batch (the chain read once,
    (P4)) against the per-run pinocchio methods, the reference."""
    from spherevs.control_qp import joint_limit_constraints
    arm = ArmPlant.ur5(eMc=EMC, q0=HOME, method=method, joint_velocity_limits=1.5,
                       base_pose=make_pose(exp_so3([0.3, -0.1, 0.2]), [0.1, -0.2, 0.3]))
    rng = np.random.default_rng(7)
    Q = rng.uniform(arm.lower, arm.upper, (40, arm.n))
    Q[0, 4] = 1e-4                                                    # at the wrist singularity
    Q[1, 2] = arm.upper[2]                                            # at a position limit
    poses, J = arm.kinematics(Q)
    assert poses.shape == (40, 4, 4) and J.shape == (40, 6, 6)
    M, S = arm.resolution_matrices(J)
    lo, hi = arm.joint_limit_terms(Q, 0.04, margin=0.01, gamma=0.5)
    V = rng.normal(0, 0.3, (40, 6))
    Qn, st = arm.step_batch(Q, V, 0.04)
    for k, q in enumerate(Q):
        np.testing.assert_allclose(poses[k], arm.camera_pose(q), rtol=0, atol=1e-13)
        np.testing.assert_allclose(J[k], arm.camera_jacobian(q), rtol=0, atol=1e-13)
        np.testing.assert_allclose(S[k], arm.singular_values(q), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(M[k], arm.resolution_matrix(q), rtol=0, atol=1e-9 * np.abs(M[k]).max())
        rows = joint_limit_constraints(arm, q, 0.04, margin=0.01, gamma=0.5)
        np.testing.assert_allclose(rows.b, np.concatenate([hi[k], -lo[k]]), rtol=0, atol=1e-12)
        q_next, status = arm.step(q, V[k], 0.04)
        np.testing.assert_allclose(Qn[k], q_next, rtol=0, atol=1e-9)
        assert PLANT_STATUSES[st[k]] == status
    assert {PLANT_STATUSES[s] for s in st} >= {"ok", "joint_limit", "singular"}


@needs_pin
def test_kinematics_of_a_prismatic_chain_equal_pinocchio(tmp_path):
    """A chain with a prismatic joint and unaligned axes (P4's other case), against pinocchio."""
    urdf = tmp_path / "rp.urdf"
    urdf.write_text("""<robot name="rp">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="tool0"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0.1 0 0.2" rpy="0.1 0.2 0.3"/><axis xyz="0.6 0 0.8"/>
    <limit lower="-3" upper="3" velocity="2" effort="1"/></joint>
  <joint name="j2" type="prismatic"><parent link="l1"/><child link="l2"/>
    <origin xyz="0 0.3 0" rpy="-0.2 0 0.4"/><axis xyz="0 1 0"/>
    <limit lower="-0.5" upper="0.5" velocity="1" effort="1"/></joint>
  <joint name="j3" type="revolute"><parent link="l2"/><child link="tool0"/>
    <origin xyz="0 0 0.1" rpy="0 0.3 0"/><axis xyz="1 0 0"/>
    <limit lower="-3" upper="3" velocity="2" effort="1"/></joint>
</robot>""")
    arm = ArmPlant(str(urdf), eMc=EMC)
    assert arm.chain() is not None and arm.chain()[3].tolist() == [False, True, False]
    Q = np.random.default_rng(2).uniform(arm.lower, arm.upper, (10, 3))
    poses, J = arm.kinematics(Q)
    for k, q in enumerate(Q):
        np.testing.assert_allclose(poses[k], arm.camera_pose(q), rtol=0, atol=1e-13)
        np.testing.assert_allclose(J[k], arm.camera_jacobian(q), rtol=0, atol=1e-13)
