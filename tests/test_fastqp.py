"""The compiled QP-law loop (spherevs.fastqp) against the NumPy path (run_batch(compiled=False)), which
builds the rows with spherevs.control_qp and solves each step with solve_velocity_qp."""
import numpy as np
import pytest
from helpers import constrained_share

from spherevs import fastqp
from spherevs.experiments.table1 import Table1Config, draw_starts, table1_scenario
from spherevs.geometry import exp_so3, make_pose
from spherevs.scenario import load_scenario, scenario_from_dict
from spherevs.simulation import RunParams, run_batch

pytestmark = pytest.mark.skipif(not fastqp.available(), reason="numba (spherevs[fast]) is not installed")

CFG = Table1Config(runs=6, iterations=120)
STARTS = draw_starts(Table1Config(runs=6))


def _same(a, b, tol=1e-9):
    """Two BatchResults with the same outcome and the same numbers to ``tol`` (relative to 1)."""
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.iterations, b.iterations)
    assert a.reason == b.reason
    for name in ("final_error_norm", "initial_error_norm", "path_length", "final_cMo"):
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        np.testing.assert_array_equal(np.isnan(x), np.isnan(y), err_msg=name)
        ok = ~np.isnan(y)
        assert np.max(np.abs(x[ok] - y[ok]) / np.maximum(1.0, np.abs(y[ok])), initial=0.0) <= tol, name
    if b.v is not None:
        np.testing.assert_array_equal(a.valid, b.valid)
        for name in ("f", "e", "v", "cMo", "centre"):
            x, y = getattr(a, name), getattr(b, name)
            assert x.shape == y.shape, name
            ok = np.isfinite(y)
            np.testing.assert_array_equal(np.isfinite(x), ok, err_msg=name)
            scale = np.maximum(1.0, np.abs(y[ok]))
            assert np.max(np.abs(x[ok] - y[ok]) / scale, initial=0.0) <= tol, name


@pytest.mark.parametrize("features,margin,gain", [("scc", 60.0, 0.1), ("sn", 200.0, 0.5)])
def test_table1_qp_runs_equal_the_numpy_path(features, margin, gain):
    sc = table1_scenario(CFG.replace(law="qp", gain=gain), features)
    sc = sc.replace(control={"margin_px": margin, "mark_margin_deg": 20.0})    # rows active on many steps
    ref, share = constrained_share(sc, STARTS)
    assert share > 0.1                                                     # the QP is really solved
    assert fastqp.applies(sc, RunParams.of(sc, len(STARTS)), "trace")
    _same(run_batch(sc, STARTS, record="trace"), ref)
    _same(run_batch(sc, STARTS, record="summary"), run_batch(sc, STARTS, record="summary", compiled=False))


@pytest.mark.parametrize("features,interaction,margin,noise,adaptive", [
    ("s", "current", 170.0, 0.2, False), ("sp", "mean", 170.0, 0.3, False), ("sr", "desired", 170.0, 0.0, True),
    ("ellipse", "current", 190.0, 0.0, False)])
def test_3dof_qp_runs_equal_the_numpy_path(features, interaction, margin, noise, adaptive):
    """The QP law with a 3-DOF set (rank-3 L^: its null space priced by sigma_r^2, control_qp) on the
    compiled engine: the same runs as the NumPy path, with pixel noise, the adaptive gain, every L^ mode."""
    import warnings
    from helpers import scenario_dict
    control = {"gain_zero": 1.0, "gain_inf": 0.3, "gain_slope": 5.0} if adaptive else {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")                    # no twist bound (scenario: a warning)
        sc = scenario_from_dict(scenario_dict(features=features, law="qp", margin_px=margin, interaction=interaction,
                                              iterations=120, goal=(0.03, -0.02, 0.3), start=(0.12, -0.1, 0.5),
                                              **control))
    starts = np.repeat(sc.start_cMo[None], 6, 0)
    starts[:, :3, 3] += np.random.default_rng(3).uniform(-0.04, 0.04, (6, 3)) * [1, 1, 0.5]
    prm = RunParams.of(sc, len(starts))
    if noise:
        prm.noise_px, prm.seed = np.full(len(starts), noise), 5
    assert fastqp.applies(sc, prm, "trace")
    ref, share = constrained_share(sc, starts, prm)
    assert share > 0.1                                                     # the QP is really solved
    _same(run_batch(sc, starts, prm, record="trace"), ref)
    _same(run_batch(sc, starts, prm, record="summary"), run_batch(sc, starts, prm, record="summary", compiled=False))


def test_qp_law_with_a_non_finite_interaction_fails_to_the_zero_twist():
    """sp with L^ at the desired features, the goal at the image centre (rho* = 0: theta's row is
    infinite): no (Q1) can be posed, so a step whose classical twist breaks a row gets the zero twist
    ("failed"), on both paths -- before, the NumPy path raised LinAlgError and the compiled one moved the
    camera by a NaN twist."""
    import warnings
    from helpers import scenario_dict
    from spherevs import control_qp as cq
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = scenario_from_dict(scenario_dict(features="sp", law="qp", margin_px=60.0, interaction="desired",
                                              iterations=40))
    starts = np.repeat(sc.start_cMo[None], 3, 0)
    starts[:, :3, 3] += np.array([[0.03, -0.02, 0.0], [-0.04, 0.03, 0.02], [0.05, 0.05, -0.02]])
    real, seen = cq.solve_velocity_qp, []
    def spy(*a, **kw):
        sol = real(*a, **kw)
        seen.append(sol.status)
        return sol
    cq.solve_velocity_qp = spy
    try:
        ref = run_batch(sc, starts, record="trace", compiled=False)
    finally:
        cq.solve_velocity_qp = real
    assert "failed" in seen
    applied = np.concatenate([ref.v[:n, i] for i, n in enumerate(ref.iterations)])   # the steps' twists
    assert np.all(np.isfinite(applied))
    assert np.sum(np.all(applied == 0.0, axis=-1)) == seen.count("failed")         # each failed step: zero
    _same(run_batch(sc, starts, record="trace"), ref)


@pytest.mark.parametrize("features,interaction", [("st", "current"), ("sn", "desired"), ("scc", "mean")])
def test_special_sphere_unified_camera_bounds_and_modes(features, interaction):
    R = 0.03
    d = {"camera": {"model": "unified", "px": 300.0, "py": 310.0, "u0": 320.0, "v0": 240.0, "xi": 0.6, "phi": 1.1},
         "target": {"kind": "special", "radius": R},
         "control": {"features": features, "gain": 0.6, "radius_estimate": 0.9 * R, "iterations": 80,
                     "interaction": interaction, "law": "qp", "margin_px": 150.0, "mark_margin_deg": 45.0,
                     "max_linear_velocity": 0.05, "max_angular_velocity": 0.4, "qp_gamma": 0.7},
         "calibration_error": {"px": 0.05, "u0": -0.03, "xi": 0.1},
         "start": {"cMo": make_pose(exp_so3([0.2, -0.3, 0.4]), [0.06, -0.04, 0.5]).tolist()},
         "goal": {"cMo": make_pose(np.eye(3), [0.0, 0.0, 0.4]).tolist()}}
    sc = scenario_from_dict(d)
    rng = np.random.default_rng(3)
    starts = np.stack([make_pose(exp_so3(rng.normal(0, 0.3, 3)), [*rng.uniform(-0.05, 0.05, 2), rng.uniform(0.4, 0.6)])
                       for _ in range(4)])
    ref, share = constrained_share(sc, starts)
    assert share > 0.2
    # relaxed steps (the elastic (Q2), penalty 1e6) amplify rounding by up to ~1e6 over a run: the
    # twists agree to 1e-12 for most steps, to ~1e-8 after a few relaxed ones (one step: test_one_step_...)
    _same(run_batch(sc, starts, record="trace"), ref, tol=1e-7)


def test_warm_start_changes_the_work_not_the_twists():
    sc = table1_scenario(CFG.replace(law="qp"), "sn").replace(control={"margin_px": 60.0})
    from spherevs.simulation import goal_view
    prm = RunParams.of(sc, len(STARTS))
    ref, star = goal_view(sc, prm.camera_hat, len(STARTS))
    a = fastqp.run(sc, STARTS, prm, ref, star.f, star.aux, "trace", warm=True)
    b = fastqp.run(sc, STARTS, prm, ref, star.f, star.aux, "trace", warm=False)
    np.testing.assert_array_equal(a[2], b[2])
    np.testing.assert_allclose(a[7][2], b[7][2], rtol=0, atol=1e-12)


pin = pytest.importorskip("pinocchio")


@pytest.mark.parametrize("control,plant", [
    ({"margin_px": 200.0}, {}),                                                   # image rows bind
    ({}, {"joint_velocity_limits": 0.1, "method": "dls"}),                        # joint velocity rows bind
    ({}, {"joint_position_limits": "tight"})])                                    # joint position rows bind
def test_arm_qp_runs_equal_the_numpy_path(control, plant):
    sc = load_scenario("examples/arm_ur5.toml")
    q0 = np.array(sc.plant_config["q0"])
    if plant.get("joint_position_limits") == "tight":
        plant = {"joint_position_limits": [(q0 - 0.05).tolist(), (q0 + 0.05).tolist()]}
    sc = sc.replace(control={"iterations": 60, **control}, plant_config={**sc.plant_config, **plant})
    starts = np.stack([sc.start_cMo, make_pose(exp_so3([0.1, 0.2, -0.1]), [0.05, 0.02, 0.5])])
    assert fastqp.applies(sc, RunParams.of(sc, 2), "trace")
    ref, share = constrained_share(sc, starts)
    assert share > 0.5
    _same(run_batch(sc, starts, record="trace"), ref)


@pytest.mark.parametrize("features,control,plant", [
    ("s", {"margin_px": 200.0}, {}), ("sp", {}, {"joint_velocity_limits": 0.1, "method": "dls"})])
def test_arm_3dof_qp_runs_equal_the_numpy_path(features, control, plant):
    sc = load_scenario("examples/arm_ur5.toml")
    sc = sc.replace(control={"iterations": 60, "features": features, **control},
                    plant_config={**sc.plant_config, **plant})
    starts = np.stack([sc.start_cMo, make_pose(exp_so3([0.1, 0.2, -0.1]), [0.05, 0.02, 0.5])])
    assert fastqp.applies(sc, RunParams.of(sc, 2), "trace")
    ref, share = constrained_share(sc, starts)
    assert share > 0.5
    _same(run_batch(sc, starts, record="trace"), ref)


def _numpy_step(sc, cMo, solver=None):
    """The NumPy path's QP step at pose cMo: (twist, status) through simulation._qp_step's rows."""
    from spherevs import control_qp as cq
    from spherevs.control import control_law
    from spherevs.scenario import feature_set_of
    from spherevs.simulation import _qp_step, goal_view, observe, view_of
    fs = feature_set_of(sc)
    prm = RunParams.of(sc, 1)
    ref, star = goal_view(sc, prm.camera_hat, 1)
    img = observe(sc, cMo[None], True)
    view = view_of(sc, img, prm.camera_hat, ref)
    v, e = control_law(fs, view.f, star.f, prm.radius_estimate, prm.gain)
    seen = {}
    real = cq.qp_velocity

    def spy(*a, **kw):
        seen["status"] = cq.solve_velocity_qp(*a, **kw).status
        if solver:
            kw["solver"] = solver
        return real(*a, **kw)
    cq.qp_velocity = spy
    try:
        w = _qp_step(sc, fs, view, 0, view.f, star.f, e, v[0], prm, star.aux, view.aux, None)
    finally:
        cq.qp_velocity = real
    return w, seen["status"], img, ref[0], star.f[0]


def test_one_step_equals_the_numpy_step_and_proxsuite():
    """fastqp.qp_step (features, rows, law, twist) against the NumPy step on random poses, every status."""
    from spherevs.projection import pixel_moments
    from spherevs.scenario import feature_set_of
    try:
        import qpsolvers
        prox = "proxqp" in qpsolvers.available_solvers
    except ImportError:
        prox = False
    rng = np.random.default_rng(11)
    base = table1_scenario(CFG.replace(law="qp", gain=0.5), "sn")
    seen = set()
    for trial in range(40):
        margin = [10.0, 150.0, 200.0, 260.0][trial % 4]
        sc = base.replace(control={"margin_px": margin, "max_linear_velocity": 0.2 if trial % 3 == 0 else None})
        cMo = make_pose(exp_so3(rng.normal(0, 0.25, 3)), [*rng.uniform(-0.06, 0.06, 2), rng.uniform(0.4, 0.7)])
        w, status, img, ref, fst = _numpy_step(sc, cMo)
        if img.lost[0] or img.marks_lost[0].any() or not np.isfinite(w).all():
            continue
        fs = feature_set_of(sc)
        c = sc.control
        v, code = fastqp.qp_step(pixel_moments(cMo[:3, 3], sc.target.radius, sc.camera), img.marks[0],
                                 sc.camera_hat, fs, ref, fst, c.radius_estimate, c.gain_law, c,
                                 sc.target.on_surface, np.array([c.max_linear_velocity or np.inf] * 3 + [np.inf] * 3))
        assert ("unconstrained", "constrained", "relaxed", "failed")[code] == status
        seen.add(status)
        np.testing.assert_allclose(v, w, rtol=0, atol=1e-9 * max(1.0, np.abs(w).max()))
        if prox and status == "constrained":                              # the same law, another solver
            wp = _numpy_step(sc, cMo, solver="proxsuite")[0]
            np.testing.assert_allclose(v, wp, rtol=0, atol=1e-6 * max(1.0, np.abs(w).max()))
    assert seen >= {"unconstrained", "constrained", "relaxed"}


def test_small_svd_equals_lapack():
    from spherevs import fast, fast6
    fast6._get()
    _svd = fast.python_callable(fast6._svd)      # (compiled without a CPython wrapper: the kernels' helper)
    rng = np.random.default_rng(5)
    for m, n in ((6, 6), (7, 6), (9, 6), (6, 3)):
        for rank in (n, n - 2):
            A = rng.normal(size=(m, rank)) @ rng.normal(size=(rank, n)) * rng.uniform(0.01, 50, n)
            U, S, V = np.empty((m, n)), np.empty(n), np.empty((n, n))
            _svd(A, m, n, U, S, V)
            np.testing.assert_allclose(S, np.linalg.svd(A, compute_uv=False), rtol=1e-12, atol=1e-12 * S[0])
            np.testing.assert_allclose((U * S) @ V.T, A, rtol=0, atol=1e-12 * S[0])
            np.testing.assert_allclose(V.T @ V, np.eye(n), atol=1e-12)
            keep = S > 1e-9 * S[0]
            np.testing.assert_allclose(U[:, keep].T @ U[:, keep], np.eye(keep.sum()), atol=1e-10)


def test_adaptive_gain_and_per_run_estimates_equal_the_numpy_path():
    """Adaptive gain (the law's lambda at |L^+ e|_inf), per-run R^ and per-run estimated intrinsics."""
    import dataclasses
    d = {"camera": {"model": "perspective", "px": 800.0, "py": 800.0, "u0": 320.0, "v0": 240.0},
         "target": {"kind": "cc", "radius": 0.03, "marks": [[0.0, 0.0, -0.03], [0.015, 0.0, -0.03]]},
         "control": {"features": "scc", "gain_zero": 1.0, "gain_inf": 0.2, "gain_slope": 5.0,
                     "radius_estimate": 0.03, "iterations": 80, "law": "qp", "margin_px": 200.0},
         "start": {"cMo": make_pose(exp_so3([0.3, -0.2, 0.5]), [0.08, -0.05, 0.55]).tolist()},
         "goal": {"cMo": make_pose(np.eye(3), [0.0, 0.0, 0.5]).tolist()}}
    sc = scenario_from_dict(d)
    starts = STARTS[:4]
    prm = RunParams.of(sc, 4)
    prm.radius_estimate = np.array([0.03, 0.027, 0.033, 0.03])
    hat = prm.camera_hat
    prm.camera_hat = dataclasses.replace(hat, px=hat.px * np.array([[1.0], [1.05], [0.95], [1.02]]),
                                         u0=hat.u0 + np.array([[0.0], [5.0], [-4.0], [2.0]]))
    assert fastqp.applies(sc, prm, "trace")
    ref, share = constrained_share(sc, starts, prm)
    assert share > 0.1
    _same(run_batch(sc, starts, prm, record="trace"), ref)
