"""Constrained QP law: first-order constraint rows (finite differences) and the QP step."""
import numpy as np
import pytest

from spherevs import PerspectiveCamera
from spherevs.cameras import FisheyeCamera, UnifiedCamera
from spherevs.control import AdaptiveGain
from spherevs.control_qp import (QP_STATUSES, LinearConstraint, image_constraints, joint_limit_constraints,
                                 mark_visibility_constraints, mark_visibility_cosine, mark_visibility_margin,
                                 point_pixel_interaction, qp_velocity, solve_velocity_qp,
                                 sphere_image_extremes, twist_bound_constraints)
from spherevs.features import interaction_s
from spherevs.features.sixdof import interaction_scc, interaction_sn
from spherevs.geometry import make_pose
from spherevs.measurement import mark_visibility
from spherevs.projection import contour_on_sphere, pixel_moments
from spherevs.simulation import move_camera

CAM = PerspectiveCamera(px=800.0, py=800.0, u0=320.0, v0=240.0, width=640, height=480)
UNI = UnifiedCamera(px=300.0, py=310.0, u0=320.0, v0=240.0, xi=0.8, phi=1.2)
FISH = FisheyeCamera(px=300.0, py=300.0, u0=320.0, v0=240.0, k1=0.01, k2=-0.002)
R = 0.02
T = 0.04
TWISTS = np.array([[0.1, -0.2, 0.05, 0.3, -0.2, 0.4], [-0.05, 0.02, -0.1, -0.1, 0.5, 0.05]])


def _reference_solvers():
    """qpsolvers' solvers installed here (proxsuite first: the reference)."""
    try:
        import qpsolvers
    except ImportError:
        return []
    names = {"proxqp": "proxsuite", "quadprog": "quadprog", "daqp": "daqp"}
    return [names[s] for s in ("proxqp", "quadprog", "daqp") if s in qpsolvers.available_solvers]


REFERENCE = _reference_solvers()
SOLVERS = ["active_set"] + REFERENCE                 # the built-in solver needs no extra
needs_qp = pytest.mark.skipif(not REFERENCE, reason="qpsolvers with proxsuite (or quadprog) not installed")
solver_param = pytest.mark.parametrize("solver", SOLVERS)


def moved(X, v, h):
    """Fixed points X (camera frame) seen after the camera applied v for h seconds."""
    cMo = make_pose(np.eye(3), np.zeros(3))
    M = move_camera(cMo, np.asarray(v, float), h)
    return np.einsum("ij,...j->...i", M[:3, :3], X) + M[:3, 3]


def bbox_moments(O):
    mp = pixel_moments(O, R, CAM)
    hu, hv = 2 * np.sqrt(mp[2]), 2 * np.sqrt(mp[4])
    return np.array([mp[0] - hu, mp[0] + hu, mp[1] - hv, mp[1] + hv])


def bbox_dense(cam, O, n=100000):
    uv = cam.project(np.sqrt(O @ O - R * R) * contour_on_sphere(O, R, n))
    return np.array([uv[:, 0].min(), uv[:, 0].max(), uv[:, 1].min(), uv[:, 1].max()])


def rates_of(cons):
    """Rates (d/dt of u_min, u_max, v_min, v_max) from rows built with T = 1."""
    return cons.A[:4] * np.array([-1, 1, -1, 1])[:, None]


# -- constraint rows ---------------------------------------------------------------------------------
def test_point_interaction_is_classical_for_perspective_and_matches_fd():
    X = np.array([0.1, -0.07, 0.6])
    x, y, Z = X[0] / X[2], X[1] / X[2], X[2]
    Lx = np.array([[-1 / Z, 0, x / Z, x * y, -(1 + x * x), y], [0, -1 / Z, y / Z, 1 + y * y, -x * y, -x]])
    np.testing.assert_allclose(point_pixel_interaction(CAM, X), Lx * 800.0, rtol=1e-12, atol=1e-9)
    h = 1e-6
    for cam in (CAM, UNI, FISH):
        L = point_pixel_interaction(cam, X)
        for v in TWISTS:
            fd = (cam.project(moved(X, v, h)) - cam.project(moved(X, v, -h))) / (2 * h)
            np.testing.assert_allclose(L @ v, fd, atol=1e-4 * max(1.0, np.abs(fd).max()))


def test_sphere_extremes_perspective_exact():
    for O in ([0.12, -0.08, 0.6], [-0.2, 0.1, 0.45], [0.0, 0.0, 0.3]):
        O = np.array(O)
        ext, X = sphere_image_extremes(CAM, O, R)
        np.testing.assert_allclose(ext, bbox_moments(O), atol=1e-9)                 # (C2) = g +- 2 sqrt(n)
        np.testing.assert_allclose(np.linalg.norm(X - O, axis=1), R, rtol=1e-12)     # on the sphere
        np.testing.assert_allclose(np.einsum("ij,ij->i", X, X - O), 0, atol=1e-15)  # tangent to the ray
        rates = rates_of(image_constraints(CAM, O, R, margin_px=0.0, T=1.0))
        for v in TWISTS:
            h = 1e-6
            fd = (bbox_moments(moved(O, v, h)) - bbox_moments(moved(O, v, -h))) / (2 * h)
            np.testing.assert_allclose(rates @ v, fd, rtol=1e-6, atol=1e-5)
    with pytest.raises(ValueError, match="unbounded"):
        sphere_image_extremes(CAM, np.array([0.5, 0.0, 0.01]), R)


@pytest.mark.parametrize("cam", [UNI, FISH], ids=["unified", "fisheye"])
def test_sphere_extremes_sampled_cameras(cam):
    O = np.array([0.12, -0.08, 0.5])
    ext, _ = sphere_image_extremes(cam, O, R)
    np.testing.assert_allclose(ext, bbox_dense(cam, O), atol=1e-4)
    rates = rates_of(image_constraints(cam, O, R, margin_px=0.0, T=1.0))
    h = 1e-5
    for v in TWISTS:
        fd = (bbox_dense(cam, moved(O, v, h)) - bbox_dense(cam, moved(O, v, -h))) / (2 * h)
        np.testing.assert_allclose(rates @ v, fd, atol=2e-3 * max(1.0, np.abs(fd).max()))


def test_image_constraint_rows_layout():
    O = np.array([0.05, 0.02, 0.5])
    P = O + R * np.array([[0.0, 0.0, -1.0], [0.0, np.sin(0.8), -np.cos(0.8)]])
    c = image_constraints(CAM, O, R, P, margin_px=12.0, T=T, gamma=0.5, mark_names=["P1", "P2"])
    assert len(c) == 12 and not c.hard
    assert c.names[:4] == ("sphere u_min", "sphere u_max", "sphere v_min", "sphere v_max")
    assert c.names[4] == "mark P1 u_min" and c.names[-1] == "mark P2 v_max"
    uv = CAM.project(P)
    np.testing.assert_allclose(c.b[4:8], 0.5 * np.array([uv[0, 0] - 12, 640 - 12 - uv[0, 0],
                                                         uv[0, 1] - 12, 480 - 12 - uv[0, 1]]))
    L = point_pixel_interaction(CAM, P[1])
    np.testing.assert_allclose(c.A[8:], T * np.stack([-L[0], L[0], -L[1], L[1]]))
    assert np.all(c.residual(np.zeros(6)) < 0)                                      # v = 0 keeps all


def test_mark_visibility_cosine_and_rate():
    O = np.array([0.1, -0.05, 0.5])
    rng = np.random.default_rng(4)
    d = rng.normal(size=(200, 3))
    P = O + R * d / np.linalg.norm(d, axis=1, keepdims=True)
    c = mark_visibility_cosine(O, P)
    code = mark_visibility(CAM, O, R, P[None], on_surface=np.ones(200, bool))[0]
    assert np.all((c > 0) == (code != 1))                                           # hidden iff c <= 0
    np.testing.assert_allclose(mark_visibility_margin(O, P), np.arcsin(c))
    front = P[c > 0.2][:5]
    cons = mark_visibility_constraints(O, front, margin_rad=0.0, T=1.0)
    np.testing.assert_allclose(cons.A[:, 3:], 0.0)                                  # no rotation term
    h = 1e-6
    for v in TWISTS:
        fd = (mark_visibility_cosine(moved(O, v, h), moved(front, v, h))
              - mark_visibility_cosine(moved(O, v, -h), moved(front, v, -h))) / (2 * h)
        np.testing.assert_allclose(-cons.A @ v, fd, atol=1e-8)


# -- the QP step -------------------------------------------------------------------------------------
def _sn_case(seed=0):
    rng = np.random.default_rng(seed)
    O = np.array([0.1, -0.05, 0.5])
    L = interaction_sn(np.r_[O / R, rng.normal(size=3) * 0.3], R)
    e = np.r_[rng.normal(size=3) * 2, rng.normal(size=3) * 0.2]
    return O, L, e


@solver_param
def test_no_active_constraint_equals_classical_law(solver):
    O, L, e = _sn_case()
    P = O + R * np.array([[0.0, 0.0, -1.0], [0.0, np.sin(0.8), -np.cos(0.8)]])
    cons = [image_constraints(CAM, O, R, P, 10.0, T), mark_visibility_constraints(O, P, np.radians(5), T),
            twist_bound_constraints(1.0, 2.0)]
    Ls = interaction_s(O / R, R)
    s3 = np.array([1.0, -2.0, 0.5])
    r = R / np.linalg.norm(O)
    Lscc = interaction_scc(np.r_[r, O / np.linalg.norm(O), 0.1, -0.2, 0.05], R, P[0] / R, P[1] / R)
    for LL, ee in ((L, e), (Ls, s3), (Lscc, np.r_[0.002, 0.01, -0.01, 0.005, 0.02, -0.03, 0.01])):
        classical = -0.5 * np.linalg.pinv(LL) @ ee
        for check in (True, False):                       # the shortcut, and the solver itself
            for cc in ([], cons):
                v, status = qp_velocity(LL, ee, 0.5, cc, solver=solver, check_classical=check)
                assert status == "unconstrained"
                np.testing.assert_allclose(v, classical, atol=1e-8)
    # v_classical and an adaptive gain as in control_law
    g = AdaptiveGain(1.0, 0.2, 5.0)
    u = np.linalg.solve(L, e)
    v, status = qp_velocity(L, e, g, cons, solver=solver)
    np.testing.assert_allclose(v, -g(np.max(np.abs(u))) * u, atol=1e-12)
    v, _ = qp_velocity(L, e, 0.5, cons, v_classical=np.full(6, 1e-3), solver=solver)
    np.testing.assert_allclose(v, 1e-3)
    # a weight on the errors gives the weighted least-squares law when unconstrained (7 x 6)
    W = np.linspace(0.5, 2.0, 7)
    vw, _ = qp_velocity(Lscc, np.arange(7) * 0.1, 0.5, [], weights=W, solver=solver, check_classical=False)
    Sw = np.sqrt(W)[:, None]
    np.testing.assert_allclose(vw, -0.5 * np.linalg.lstsq(Sw * Lscc, Sw[:, 0] * np.arange(7) * 0.1,
                                                          rcond=None)[0], atol=1e-8)


@solver_param
def test_sphere_kept_inside_the_image(solver):
    """The classical step would push the ball across the right margin; the QP step stops at it."""
    O = np.array([0.17, 0.0, 0.5])               # ball near the right border
    margin = 10.0
    u_max = sphere_image_extremes(CAM, O, R)[0][1]
    assert 600 < u_max < 640 - margin
    v_des = np.array([-0.3, 0.05, 0.0, 0.0, 0.1, 0.0])  # sends the ball to the right
    L, e = np.eye(6), -v_des / 0.5                      # task: follow v_des
    cons = [image_constraints(CAM, O, R, margin_px=margin, T=T), twist_bound_constraints(1.0, 1.0)]
    assert cons[0].residual(v_des).max() > 0
    assert bbox_moments(move_camera(make_pose(np.eye(3), O), v_des, T)[:3, 3])[1] > 640 - margin
    sol = solve_velocity_qp(L, e, 0.5, cons, solver=solver)
    assert sol.status == "constrained" and "sphere u_max" in sol.active
    for c in cons:
        assert np.all(c.residual(sol.v) <= 1e-8 * np.maximum(1.0, np.abs(c.b)))
    O1 = move_camera(make_pose(np.eye(3), O), sol.v, T)[:3, 3]
    ext = bbox_moments(O1)
    assert ext[1] <= 640 - margin + 0.05                # first order: within 0.05 px (2nd-order term)
    assert ext[1] > 640 - margin - 0.5                  # and it does go up to the margin
    assert np.linalg.norm(sol.v - v_des) < np.linalg.norm(v_des)


def _marks_near_limb(O, angle_deg):
    """P1 facing the camera, P2 at ``angle_deg`` from P1 on the sphere (towards +y in the image)."""
    d = -O / np.linalg.norm(O)
    perp = np.cross(d, [1.0, 0.0, 0.0])
    perp /= np.linalg.norm(perp)
    a = np.radians(angle_deg)
    return np.array([O + R * d, O + R * (np.cos(a) * d + np.sin(a) * perp)])


@solver_param
def test_mark_kept_on_the_visible_dome(solver):
    """sn task on a special sphere whose P2 is near the limb; the classical step turns it past the margin."""
    O, L, _ = _sn_case(1)
    P = _marks_near_limb(O, 70.0)
    before = mark_visibility_margin(O, P)
    assert np.degrees(before[1]) == pytest.approx(17.87, abs=0.01)
    v_des = np.array([0.0, 0.15, 0.02, 0.05, 0.0, 0.05])    # translating along +y hides P2
    e = -L @ v_des / 0.5                                    # the sn error whose classical twist is v_des
    classical = -0.5 * np.linalg.solve(L, e)
    np.testing.assert_allclose(classical, v_des, atol=1e-12)
    after_classical = mark_visibility_margin(moved(O, classical, T), moved(P, classical, T))
    margin = 0.5 * (before[1] + after_classical[1])          # halfway: the classical step overshoots
    assert before[1] - after_classical[1] > np.radians(0.5)
    cons = [mark_visibility_constraints(O, P, margin, T, mark_names=["P1", "P2"]),
            image_constraints(CAM, O, R, P, 10.0, T), twist_bound_constraints(0.5, 1.0)]
    sol = solve_velocity_qp(L, e, 0.5, cons, solver=solver)
    assert sol.status == "constrained" and sol.active == ("mark P2 visibility",)
    assert np.all(cons[0].residual(sol.v) <= 1e-9)
    after = mark_visibility_margin(moved(O, sol.v, T), moved(P, sol.v, T))
    assert after[1] >= margin - 1e-5                    # rad: the second-order term only
    assert after[1] <= margin + 1e-4                    # and it does use the room it has
    # optimal: no worse for the task than the classical twist scaled down to meet the row
    A, b = cons[0].A[1], cons[0].b[1]
    scaled = classical * min(1.0, b / (A @ classical))
    cost = lambda v: np.linalg.norm(L @ v + 0.5 * e)
    assert cost(sol.v) < cost(scaled)


@solver_param
def test_joint_limits_mapped_through_the_plant(solver):
    pytest.importorskip("pinocchio", reason="pinocchio (pip install pin) is not installed")
    from spherevs.plants import ArmPlant
    q0 = np.array([0.3, -1.2, 1.4, -1.8, -1.4, 0.5])
    lo, hi = q0 - 0.5, q0 + 0.5
    hi[4] = q0[4] + 0.01                                # joint 5 close to its upper limit
    arm = ArmPlant.ur5(q0=q0, joint_position_limits=(lo, hi), joint_velocity_limits=1.0)
    J = arm.camera_jacobian(q0)
    v_des = J @ np.array([0.2, -0.1, 0.3, 0.1, 0.8, -0.2])   # joint 5 at 0.8 rad/s: 0.032 rad per step
    q_dot, status = arm.joint_velocities(q0, v_des, T)
    assert status == "joint_limit"
    cons = [joint_limit_constraints(arm, q0, T)]
    assert cons[0].hard and len(cons[0]) == 12
    assert np.all(cons[0].residual(np.zeros(6)) <= 0)
    sol = solve_velocity_qp(np.eye(6), -v_des / 0.5, 0.5, cons, solver=solver)
    assert sol.status == "constrained" and sol.active == ("joint 5 upper",)
    q_dot, status = arm.joint_velocities(q0, sol.v, T)
    assert status == "ok"                               # the plant follows the QP twist unscaled
    q1, _ = arm.step(q0, sol.v, T)
    assert q1[4] == pytest.approx(hi[4], abs=1e-9)
    assert np.all(q1 <= hi) and np.all(q1 >= lo)
    # inside a margin band the joint may not go further, but is not pushed back: v = 0 stays feasible
    c = joint_limit_constraints(arm, q0, T, margin=0.02)
    assert np.all(c.residual(np.zeros(6)) <= 0)
    assert c.b[4] == 0.0


@solver_param
def test_infeasible_soft_rows_are_relaxed_and_hard_rows_kept(solver):
    O, L, e = _sn_case(2)
    P = _marks_near_limb(O, 75.0)[1:]
    assert np.degrees(mark_visibility_margin(O, P)[0]) == pytest.approx(12.82, abs=0.01)
    cons = [mark_visibility_constraints(O, P, np.radians(30.0), T),    # needs 17 deg back in one step
            twist_bound_constraints(0.1, 0.5)]
    sol = solve_velocity_qp(L, e, 0.5, cons, solver=solver)
    assert sol.status == "relaxed"
    assert np.all(cons[1].residual(sol.v) <= 1e-7)                    # hard rows hold
    assert sol.violation > 0
    # the relaxed twist does the most it can for the mark: more than the classical step, and more than
    # standing still
    gain = lambda v: (mark_visibility_margin(moved(O, v, T), moved(P, v, T)) - mark_visibility_margin(O, P))[0]
    assert gain(sol.v) > max(0.0, gain(-0.5 * np.linalg.solve(L, e))) + np.radians(0.1)
    # contradictory hard rows: nothing is feasible, the zero twist is returned
    bad = LinearConstraint(np.array([np.eye(6)[0], -np.eye(6)[0]]), [-1.0, -1.0], ("a", "b"), hard=True)
    v, status = qp_velocity(L, e, 0.5, [bad], solver=solver)
    assert status == "failed" and np.all(v == 0.0)
    assert set(QP_STATUSES) == {"unconstrained", "constrained", "relaxed", "failed"}


def test_linear_constraint_validation():
    with pytest.raises(ValueError, match="rows"):
        LinearConstraint(np.zeros((2, 6)), np.zeros(3))
    c = LinearConstraint(np.ones(6), 1.0)
    assert len(c) == 1 and c.names == ("row 0",)
    with pytest.raises(ValueError, match="L must be"):
        qp_velocity(np.zeros((3, 5)), np.zeros(3), 0.5)
    # the classical shortcut needs no solver; an unknown one is refused, not silently replaced
    v, status = qp_velocity(np.eye(6), np.ones(6), 0.5, [c], solver="no-such-solver")
    assert status == "unconstrained"
    if REFERENCE:
        with pytest.raises(ValueError, match="not installed"):
            qp_velocity(np.eye(6), np.ones(6), 0.5, [c], solver="no-such-solver", check_classical=False)


@needs_qp
def test_built_in_solver_gives_proxsuites_twists():
    """The law with the built-in solver returns the twists it returned with proxsuite (the solver of
    the first version) to 1e-8, constrained and relaxed, on random sn steps with image, mark and
    twist rows; a warm start from the previous step's active rows changes nothing."""
    statuses, failed_ref = set(), 0
    for seed in range(40):
        rng = np.random.default_rng(seed)
        O = np.array([rng.uniform(-0.15, 0.15), rng.uniform(-0.1, 0.1), rng.uniform(0.35, 0.6)])
        L = interaction_sn(np.r_[O / R, rng.normal(size=3) * 0.3], R)
        e = np.r_[rng.normal(size=3) * 3, rng.normal(size=3) * 0.3]
        P = _marks_near_limb(O, rng.uniform(40, 85))
        cons = [image_constraints(CAM, O, R, P, rng.uniform(5, 120), T),
                mark_visibility_constraints(O, P, np.radians(rng.uniform(0, 30)), T),
                twist_bound_constraints(rng.uniform(0.05, 0.5), rng.uniform(0.2, 1.0))]
        ref = solve_velocity_qp(L, e, 0.5, cons, solver="proxsuite")
        got = solve_velocity_qp(L, e, 0.5, cons)
        if ref.status == "failed" and got.status == "relaxed":   # proxsuite missed the elastic problem's
            assert np.all(cons[2].residual(got.v) <= 1e-9)       # 1e-9 tolerance; the hard rows hold
            failed_ref += 1
            continue
        assert got.status == ref.status
        statuses.add(got.status)
        np.testing.assert_allclose(got.v, ref.v, atol=1e-8 * max(1.0, np.abs(ref.v).max()), rtol=0)
        if got.status == "constrained":
            warm = solve_velocity_qp(L, e, 0.5, cons, warm_start=got.info["active_rows"])
            np.testing.assert_allclose(warm.v, got.v, atol=1e-12, rtol=0)
            assert set(got.info["active_rows"]) <= set(got.active)
    assert {"constrained", "relaxed"} <= statuses and failed_ref <= 10


@needs_qp
def test_rank_deficient_qp_is_q1_solved_in_twist_space():
    """(Q1) for a rank-3 L^ (s: 3 features, 6 DOF), against proxsuite on the problem written directly in
    twist space, ``H = L^T L + eps I + sigma_r^2 P0`` (``P0`` the projector on the null space of L^, from
    NumPy's SVD), ``c = lambda L^T e``, the rows as built: the law's preconditioned solve gives its optimum."""
    import qpsolvers
    seen = 0
    for seed in range(30):
        rng = np.random.default_rng(seed)
        O = np.array([rng.uniform(-0.15, 0.15), rng.uniform(-0.1, 0.1), rng.uniform(0.3, 0.6)])
        L = interaction_s(O / R, R)
        e = rng.normal(size=3) * 3
        cons = [image_constraints(CAM, O, R, margin_px=rng.uniform(60, 200), T=T),
                twist_bound_constraints(0.3, 1.0)]
        sol = solve_velocity_qp(L, e, 0.5, cons)
        if sol.status != "constrained":
            continue
        seen += 1
        U, sig, Vt = np.linalg.svd(L)
        V0 = Vt[3:].T                                                 # null space (rank 3)
        eps = 1e-10 * sig[2] ** 2
        H = L.T @ L + eps * np.eye(6) + sig[2] ** 2 * V0 @ V0.T
        A = np.concatenate([c.A for c in cons])
        b = np.concatenate([c.b for c in cons])
        v = qpsolvers.solve_qp(H, 0.5 * L.T @ e, A, b, solver="proxqp", eps_abs=1e-12, eps_rel=0)
        np.testing.assert_allclose(sol.v, v, atol=1e-6 * max(1.0, np.abs(v).max()), rtol=0)
    assert seen >= 10
