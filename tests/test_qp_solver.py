"""The dense dual active-set QP solver (spherevs.qp_solver) against proxsuite, quadprog / daqp (when
installed), problems with a known optimum, and the KKT conditions checked here independently."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spherevs import qp_solver
from spherevs.qp_solver import QP_SOLVER_STATUSES, solve_qp

proxsuite = pytest.importorskip("proxsuite")


def _prox(H, g, A, b):
    """proxsuite's dense solver at eps_abs = 1e-13 (its x then agrees with exact solvers to ~1e-10;
    at 1e-9 it differs by up to 1e-7); returns (x, solved?)."""
    n, m = g.size, b.size
    qp = proxsuite.proxqp.dense.QP(n, 0, m)
    qp.settings.eps_abs = 1e-13
    qp.settings.eps_rel = 0.0
    qp.settings.verbose = False
    qp.settings.max_iter = 1000
    qp.init(H, g, None, None, A if m else None, None, b if m else None)
    qp.solve()
    status = str(qp.results.info.status)
    return qp.results.x.copy(), status.endswith("PROXQP_SOLVED")


def _others():
    try:
        import qpsolvers
    except ImportError:
        return []
    return [s for s in ("quadprog", "daqp") if s in qpsolvers.available_solvers]


OTHERS = _others()


def _hessian(rng, n, spread=1.0):
    M = rng.normal(size=(n, n))
    H = M @ M.T + rng.uniform(0.05, 1.0) * np.eye(n)
    return H * 10.0 ** rng.uniform(-spread, spread)


def _feasible(rng, spread=1.0):
    """Random H, g and rows, with b such that a random point satisfies every row (some at equality);
    H and the rows' scales spread over 10^(+-spread) and 10^(+-2 spread)."""
    n = 6 if rng.random() < 0.7 else int(rng.integers(1, 13))
    m = int(rng.integers(0, 41))
    H = _hessian(rng, n, spread)
    g = rng.normal(size=n) * 10.0 ** rng.uniform(-1, 1)
    A = rng.normal(size=(m, n)) * 10.0 ** rng.uniform(-2 * spread, 2 * spread, size=(m, 1))
    x0 = rng.normal(size=n)
    slack = rng.exponential(size=m) * (rng.random(m) < 0.8)
    b = A @ x0 + slack * np.linalg.norm(A, axis=1)
    return H, g, A, b


def _degenerate(rng):
    """A known optimum x0 at which more rows than unknowns are active: duplicated, scaled and
    linearly combined rows, some active rows with zero multiplier (weakly active)."""
    n = 6 if rng.random() < 0.7 else int(rng.integers(2, 9))
    H = _hessian(rng, n)
    x0 = rng.normal(size=n)
    k = int(rng.integers(1, n + 1))
    base = rng.normal(size=(k, n))
    extra = [base[rng.integers(k)] * rng.uniform(0.1, 10) for _ in range(int(rng.integers(0, 4)))]   # scaled copies
    extra += [rng.uniform(0, 1, k) @ base for _ in range(int(rng.integers(0, 4)))]                   # combinations
    act = np.concatenate([base, np.array(extra).reshape(-1, n)])
    lam = rng.exponential(size=act.shape[0]) * (rng.random(act.shape[0]) < 0.7)
    inactive = rng.normal(size=(int(rng.integers(0, 15)), n))
    A = np.concatenate([act, inactive])
    b = np.concatenate([act @ x0, inactive @ x0 + rng.exponential(size=inactive.shape[0]) + 0.1])
    g = -H @ x0 - act.T @ lam                                   # KKT holds at x0 with multipliers lam
    perm = rng.permutation(A.shape[0])
    return H, g, A[perm], b[perm], x0


def _infeasible(rng):
    """Feasible rows plus one that contradicts a positive combination of some of them (Farkas)."""
    H, g, A, b = _feasible(rng)
    n = g.size
    if A.shape[0] == 0:
        A, b = rng.normal(size=(1, n)), rng.normal(size=1)
    k = int(rng.integers(1, min(A.shape[0], n + 1) + 1))
    idx = rng.choice(A.shape[0], k, replace=False)
    y = rng.uniform(0.1, 2.0, k)
    a_new = -(y @ A[idx])
    b_new = -(y @ b[idx]) - rng.uniform(1e-3, 1.0) * (1 + np.abs(y @ b[idx]))
    pos = int(rng.integers(A.shape[0] + 1))
    return H, g, np.insert(A, pos, a_new, axis=0), np.insert(b, pos, b_new)


def _kkt(H, g, A, b, res, tol):
    """KKT conditions of min 1/2 x'Hx + g'x s.t. Ax <= b at res.x with res.multipliers, checked
    directly (scaled by the problem's size)."""
    x, lam = res.x, res.multipliers
    scale = 1 + np.abs(H).max() * (1 + np.abs(x).max()) + np.abs(g).max()
    rows = np.linalg.norm(A, axis=1) if A.size else np.zeros(0)
    assert np.all(A @ x - b <= tol * (1 + rows * (1 + np.abs(x).max()) + np.abs(b))), "primal feasibility"
    assert np.all(lam >= 0), "dual feasibility"
    grad = H @ x + g + A.T @ lam
    assert np.abs(grad).max() <= tol * scale * (1 + np.abs(lam).max(initial=0.0)), "stationarity"
    assert np.all(np.abs(lam * (A @ x - b)) <= tol * scale * (1 + np.abs(x).max())), "complementarity"
    assert np.all(lam[np.setdiff1d(np.arange(b.size), res.active)] == 0)


def _objective(H, g, x):
    return 0.5 * x @ H @ x + g @ x


def test_random_feasible_problems_match_proxsuite_and_kkt():
    rng = np.random.default_rng(2026)
    iters, unsolved = [], 0
    for _ in range(1000):
        H, g, A, b = _feasible(rng, 0.5)
        res = solve_qp(H, g, A, b)
        assert res.status == "optimal"
        _kkt(H, g, A, b, res, 1e-9)
        x, ok = _prox(H, g, A, b)
        if not ok:                      # proxsuite did not reach 1e-13 in 1000 iterations: KKT above only
            unsolved += 1
            continue
        sx = 1 + np.abs(x).max()
        np.testing.assert_allclose(res.x, x, atol=1e-8 * sx, rtol=0)
        assert abs(res.objective - _objective(H, g, x)) <= 1e-8 * (1 + abs(res.objective))
        assert res.objective == pytest.approx(_objective(H, g, res.x), rel=1e-12, abs=1e-12)
        iters.append(res.iterations)
    assert unsolved <= 50
    assert max(iters) > 3                                       # the set includes non-trivial solves


def test_degenerate_active_sets_reach_the_known_optimum():
    rng = np.random.default_rng(7)
    unsolved = 0
    for _ in range(200):
        H, g, A, b, x0 = _degenerate(rng)
        res = solve_qp(H, g, A, b)
        assert res.status == "optimal"
        np.testing.assert_allclose(res.x, x0, atol=1e-8 * (1 + np.abs(x0).max()), rtol=0)
        _kkt(H, g, A, b, res, 1e-9)
        x, ok = _prox(H, g, A, b)
        if not ok:                      # dependent active rows slow proxsuite down: the known x0 above
            unsolved += 1
            continue
        np.testing.assert_allclose(res.x, x, atol=1e-8 * (1 + np.abs(x).max()), rtol=0)
        assert abs(res.objective - _objective(H, g, x)) <= 1e-8 * (1 + abs(res.objective))
    assert unsolved <= 100


def test_infeasible_problems_are_reported():
    rng = np.random.default_rng(11)
    for _ in range(200):
        H, g, A, b = _infeasible(rng)
        res = solve_qp(H, g, A, b)
        assert res.status == "infeasible"
        assert not _prox(H, g, A, b)[1]
    # a zero row with a negative right-hand side, and b = -inf
    assert solve_qp(np.eye(2), np.zeros(2), np.zeros((1, 2)), [-1.0]).status == "infeasible"
    assert solve_qp(np.eye(2), np.zeros(2), np.ones((1, 2)), [-np.inf]).status == "infeasible"
    # a zero row with b >= 0 and b = +inf are no constraint
    res = solve_qp(np.eye(2), -np.ones(2), np.array([[0.0, 0.0], [1.0, 0.0]]), [0.0, np.inf])
    assert res.status == "optimal"
    np.testing.assert_allclose(res.x, [1.0, 1.0])


@pytest.mark.skipif(not OTHERS, reason="quadprog / daqp not installed")
def test_random_problems_match_exact_active_set_solvers():
    import qpsolvers
    rng = np.random.default_rng(3)
    compared = 0
    for i in range(300):
        H, g, A, b = _feasible(rng, 2.0) if i % 3 else _degenerate(rng)[:4]
        res = solve_qp(H, g, A, b)
        assert res.status == "optimal"
        for name in OTHERS:
            x = qpsolvers.solve_qp(H, g, A if b.size else None, b if b.size else None, solver=name)
            if x is None:               # quadprog refuses some dependent active sets
                continue
            compared += 1
            np.testing.assert_allclose(res.x, x, atol=1e-9 * (1 + np.abs(x).max()), rtol=0)
    assert compared >= 250 * len(OTHERS)


def test_bounds_match_proxsuite_with_bound_rows():
    rng = np.random.default_rng(5)
    solved = 0
    for _ in range(200):
        H, g, A, b = _feasible(rng, 0.5)
        n = g.size
        lb = np.where(rng.random(n) < 0.5, -np.inf, -rng.exponential(size=n) - 0.1)
        ub = np.where(rng.random(n) < 0.5, np.inf, rng.exponential(size=n) + 0.1)
        res = solve_qp(H, g, A, b, lb=lb, ub=ub)
        eye = np.eye(n)
        up, lo = np.isfinite(ub), np.isfinite(lb)
        A2 = np.concatenate([A, eye[up], -eye[lo]])
        b2 = np.concatenate([b, ub[up], -lb[lo]])
        x, ok = _prox(H, g, A2, b2)
        if res.status == "infeasible":
            assert not ok
        if ok:
            np.testing.assert_allclose(res.x, x, atol=1e-8 * (1 + np.abs(x).max()), rtol=0)
            assert np.all(res.x <= ub + 1e-9) and np.all(res.x >= lb - 1e-9)
            # stationarity with the bound multipliers (+ upper, - lower), checked directly
            grad = H @ res.x + g + A.T @ res.multipliers + res.bound_multipliers
            assert np.abs(grad).max() <= 1e-8 * (1 + np.abs(H).max() * (1 + np.abs(res.x).max()))
            solved += 1
    assert solved >= 100                # the rest: infeasible with the bounds, or proxsuite not converged


def test_warm_start_gives_the_same_solution():
    rng = np.random.default_rng(13)
    for _ in range(200):
        H, g, A, b, x0 = _degenerate(rng)
        cold = solve_qp(H, g, A, b)
        m = b.size
        guesses = [cold.active, cold.active[:1], rng.choice(m, min(m, 4), replace=False),
                   np.arange(m), [m + 5, -1, 0, 0]]
        for guess in guesses:
            warm = solve_qp(H, g, A, b, warm_start=guess)
            assert warm.status == "optimal"
            np.testing.assert_allclose(warm.x, cold.x, atol=1e-9 * (1 + np.abs(x0).max()), rtol=0)
        # the right guess needs no step beyond the multiplier check
        H, g, A, b = _feasible(rng)
        cold = solve_qp(H, g, A, b)
        assert solve_qp(H, g, A, b, warm_start=cold.active).iterations == 0


@pytest.mark.skipif(qp_solver.numba is None, reason="numba not installed")
def test_compiled_and_interpreted_cores_agree():
    rng = np.random.default_rng(17)
    for i in range(60):
        prob = _feasible(rng) if i % 3 == 0 else _degenerate(rng)[:4] if i % 3 == 1 else _infeasible(rng)
        a = solve_qp(*prob, use_numba=True)
        p = solve_qp(*prob, use_numba=False)
        assert a.status == p.status and a.iterations == p.iterations
        np.testing.assert_array_equal(a.active, p.active)
        np.testing.assert_allclose(a.x, p.x, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(a.multipliers, p.multipliers, rtol=1e-12, atol=1e-12)


def test_not_convex_and_statuses():
    res = solve_qp(np.diag([1.0, -1.0]), np.zeros(2))
    assert res.status == "not_convex" and np.all(np.isnan(res.x))
    assert solve_qp(np.diag([1.0, 0.0]), np.ones(2)).status == "not_convex"      # semi-definite: caller regularises
    assert QP_SOLVER_STATUSES == ("optimal", "infeasible", "max_iter", "not_convex")
    # an iteration cap is reported, not hidden
    rng = np.random.default_rng(1)
    H, g, A, b, _ = _degenerate(rng)
    while solve_qp(H, g, A, b).iterations < 2:
        H, g, A, b, _ = _degenerate(rng)
    assert solve_qp(H, g, A, b, max_iter=1).status == "max_iter"


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 7), m=st.integers(0, 6), where=st.sampled_from(["H", "g", "A", "b", "shape_b", "shape_H"]),
       bad=st.sampled_from([np.nan, np.inf, -np.inf]))
def test_bad_inputs_are_refused(n, m, where, bad):
    H, g, A, b = np.eye(n), np.zeros(n), np.ones((m, n)), np.ones(m)
    if where == "shape_b":
        b = np.ones(m + 1)
    elif where == "shape_H":
        H = np.eye(n + 1)
    elif where == "b":
        if m == 0 or bad != bad:                                 # NaN b is an error; +-inf b are rows
            b = np.full(m, np.nan) if m else np.ones(1)
        else:
            b = np.full(m, bad)
            res = solve_qp(H, g, A, b)
            assert res.status == ("infeasible" if bad < 0 else "optimal")
            return
    elif where == "A" and m == 0:
        A = np.full((1, n), bad)
        b = np.ones(1)
    else:
        {"H": H, "g": g, "A": A}[where].flat[0] = bad
    with pytest.raises(ValueError, match="solve_qp"):
        solve_qp(H, g, A, b)
