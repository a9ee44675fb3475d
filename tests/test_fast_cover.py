"""The cases the compiled engine (spherevs.fast6, spherevs.fastqp) took over from the NumPy path, each
against the NumPy path (run_batch(compiled=False)) on seeded random batches, summary and trace:

* the ``ellipse`` set and ``sr`` with the mean ``L^`` (the SVD pseudo-inverse: LAPACK there, a one-sided
  Jacobi SVD here, so equal to rounding; where the mean ``Lsr`` nears its rank drop the twists are
  compared step by step at the same features, to rounding times the condition number);
* the classical law on the arm plant (UR5, eye-in-hand; the compiled kinematics against pinocchio's);
* the QP law with pixel noise, a dead zone, ``h2 = lambda_min`` and the contour route.
"""
import numpy as np
import pytest
from test_fast import UNIFIED, _assert_same_summary, _assert_same_trace, _batch_case, _both_paths

from spherevs.control import control_law
from spherevs.features import get_feature_set
from spherevs.simulation import STATUSES, goal_view, observe, run_batch, view_of

pytest.importorskip("numba")


def _features_at_rows(sc, b, prm):
    """The NumPy path's features at the poses of the compiled trace's rows (compared at the same pose:
    the poses of both engines differ by rounding)."""
    kk, ii = np.nonzero(b.valid)
    p = prm.take(ii)
    ref, star = goal_view(sc, p.camera_hat, len(ii))
    want = view_of(sc, observe(sc, b.cMo[kk, ii]), p.camera_hat, ref).f
    np.testing.assert_allclose(b.f[kk, ii], want, rtol=1e-12, atol=1e-12 * np.nanmax(np.abs(want)))
    np.testing.assert_allclose(b.e[kk, ii], want - star.f, rtol=1e-12, atol=1e-12 * np.nanmax(np.abs(want)))


@pytest.mark.parametrize("control,noise", [
    (dict(stop_relative=1e-3), False),
    (dict(stop_relative=1e-3, interaction="mean", max_linear_velocity=0.05, max_angular_velocity=0.2), False),
    (dict(stop_tolerance=1e-4, interaction="desired"), True),
    (dict(stop_relative=1e-3, route="contour"), False)])
def test_compiled_ellipse_equals_numpy(control, noise):
    # the five moments (gx, gy, n20, n11, n02), rank 3: L^+ by the SVD on both paths (LAPACK's there)
    sc, starts, prm, a, b = _both_paths(None, dict(control, features="ellipse"), noise)
    assert b.f.shape == a.f.shape == (a.iterations.max() + 1, 60, 5)
    assert len(set(a.status.tolist())) >= 2
    _assert_same_summary(a, b, 1e-10)
    _assert_same_trace(a, b, 1e-10)
    if not noise:
        _features_at_rows(sc, b, prm)
    s = run_batch(sc, starts, prm, record="summary")
    _assert_same_summary(a, s, 1e-10)


def test_compiled_sr_mean_equals_numpy():
    sc, starts, prm, a, b = _both_paths(None, dict(stop_relative=1e-3, features="sr", interaction="mean"))
    assert len(set(a.status.tolist())) >= 2
    _assert_same_summary(a, b, 1e-10)
    _assert_same_trace(a, b, 1e-10)
    _assert_same_summary(a, run_batch(sc, starts, prm, record="summary"), 1e-10)


def test_compiled_sr_mean_near_its_rank_drop_equals_numpy_step_by_step():
    # the mean of Lsr(sr) and Lsr(sr*) (4 x 6) loses its 4th singular value as sr -> sr*: both
    # engines give the same outcome, and each step's twist is the NumPy law's at the same features to
    # rounding times the condition number of the kept singular values (with pixel noise: the same
    # draws on both paths)
    sc, starts, prm = _batch_case(UNIFIED, dict(stop_relative=1e-2, features="sr", interaction="mean"), N=60)
    prm.noise_px, prm.seed = np.full(60, 0.3), 4
    a = run_batch(sc, starts, prm, record="trace", compiled=False)
    b = run_batch(sc, starts, prm, record="trace")
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.iterations, b.iterations)
    assert a.reason == b.reason
    fs = get_feature_set("sr")
    kk, ii = np.nonzero(b.valid & (np.abs(b.v).max(-1) > 0))
    _, star = goal_view(sc, prm.take(ii).camera_hat, len(ii))
    L = fs.interaction_estimate(b.f[kk, ii], star.f, prm.radius_estimate[ii], "mean")
    S = np.linalg.svd(L, compute_uv=False)
    kept = np.where(S > 1e-6 * S[:, :1], S, np.inf).min(-1)
    assert (S[:, 0] / kept).max() > 1e5                                      # near the rank drop
    w, _ = control_law(fs, b.f[kk, ii], star.f, prm.radius_estimate[ii], prm.gain[ii], "mean")
    rel = np.abs(w - b.v[kk, ii]).max(-1) / np.abs(w).max(-1)
    assert np.all(rel <= 1e-14 * S[:, 0] / kept)


@pytest.mark.parametrize("control,plant,noise", [
    ({}, {}, False),                                                                  # sn, pinv
    ({"features": "s"}, {"joint_velocity_limits": 0.3, "method": "dls"}, True),      # DLS, velocity limits, noise
    ({"features": "scc", "interaction": "mean", "max_linear_velocity": 0.05}, {"joint_position_limits": "tight"},
     False)])                                                                         # the joints reach a limit
def test_compiled_classical_law_on_the_arm_equals_numpy(control, plant, noise):
    # eye-in-hand on the UR5: the NumPy path's ArmPlant.step (pinocchio's kinematics, LAPACK's SVD) against
    # the kernel's (plants.arm_kinematics, the Jacobi SVD): the same joint steps, statuses and poses
    pytest.importorskip("pinocchio")
    from spherevs import fast6
    from spherevs.geometry import exp_so3, make_pose
    from spherevs.scenario import load_scenario
    from spherevs.simulation import RunParams
    sc = load_scenario("examples/arm_ur5.toml")
    q0 = np.array(sc.plant_config["q0"])
    if plant.get("joint_position_limits") == "tight":
        plant = {"joint_position_limits": [(q0 - 0.2).tolist(), (q0 + 0.2).tolist()]}
    sc = sc.replace(control={"law": "classical", "iterations": 250, **control},
                    plant_config={**sc.plant_config, **plant})
    rng = np.random.default_rng(2)
    N = 8
    starts = make_pose(exp_so3(rng.normal(size=(N, 3)) * 0.25),
                       np.stack([rng.uniform(-0.06, 0.06, N), rng.uniform(-0.05, 0.05, N), rng.uniform(0.35, 0.6, N)], 1))
    prm = RunParams.of(sc, N)
    if noise:
        prm.noise_px, prm.seed = np.full(N, 0.3), 5
    assert fast6.applies(sc, prm, "trace")
    a = run_batch(sc, starts, prm, record="trace", compiled=False)
    b = run_batch(sc, starts, prm, record="trace")
    if "joint_position_limits" in plant:
        assert "joint_limit" in {STATUSES[s] for s in a.status}
    _assert_same_summary(a, b, 1e-10)
    _assert_same_trace(a, b, 1e-10)
    _assert_same_summary(a, run_batch(sc, starts, prm, record="summary"), 1e-10)


@pytest.mark.parametrize("features,margin,gain,control,noise,dead_zone", [
    ("sn", 200.0, 0.5, {}, 0.3, 0.0),                                             # pixel noise
    ("scc", 60.0, 0.1, {"h2": "lambda_min"}, 0.0, 0.0),                           # h2 = lambda_min
    ("sn", 200.0, 0.5, {"route": "contour"}, 0.0, 0.0),                           # the contour route
    ("st", 150.0, 0.5, {}, 0.0, 40.0),                                            # a dead zone
    ("scc", 60.0, 0.1, {"route": "contour", "interaction": "mean"}, 0.2, 0.0)])   # contour, noise, mean L^
def test_compiled_qp_law_noise_dead_zone_h2_contour_equal_numpy(features, margin, gain, control, noise, dead_zone):
    # the QP kernel observes through fast6._observe (the classical kernel's observation): the NumPy
    # path's rows and solve_velocity_qp at each step, the same noise draws (one step at a time)
    import dataclasses
    from spherevs import fastqp
    from spherevs.experiments.table1 import Table1Config, draw_starts, table1_scenario
    from spherevs.simulation import RunParams
    from helpers import constrained_share
    from test_fastqp import _same
    starts = draw_starts(Table1Config(runs=6))
    sc = table1_scenario(Table1Config(runs=6, iterations=120, law="qp", gain=gain), features)
    sc = sc.replace(control={"margin_px": margin, "mark_margin_deg": 20.0, **control})
    if dead_zone:
        sc = dataclasses.replace(sc, camera=dataclasses.replace(sc.camera, dead_zone_radius=dead_zone))
    prm = RunParams.of(sc, len(starts))
    if noise:
        prm.noise_px, prm.seed = np.full(len(starts), noise), 4
    assert fastqp.applies(sc, prm, "trace")
    ref, share = constrained_share(sc, starts, prm)
    assert share > 0.02                                                    # the QP is solved
    if dead_zone:
        assert any(r.startswith("sphere dead_zone") for r in ref.reason)
    _same(run_batch(sc, starts, prm, record="trace"), ref)
    _same(run_batch(sc, starts, prm, record="summary"), run_batch(sc, starts, prm, record="summary", compiled=False))


def test_compiled_qp_law_on_the_arm_with_noise_and_lambda_min_equals_numpy():
    # the arm's joints and the warm start live in per-run arrays between the one-step calls of the noisy loop
    pytest.importorskip("pinocchio")
    from spherevs import fastqp
    from spherevs.geometry import exp_so3, make_pose
    from spherevs.scenario import load_scenario
    from spherevs.simulation import RunParams
    from helpers import constrained_share
    from test_fastqp import _same
    sc = load_scenario("examples/arm_ur5.toml")
    sc = sc.replace(control={"iterations": 60, "margin_px": 200.0, "h2": "lambda_min"})
    starts = np.stack([sc.start_cMo, make_pose(exp_so3([0.1, 0.2, -0.1]), [0.05, 0.02, 0.5])])
    prm = RunParams.of(sc, 2)
    prm.noise_px, prm.seed = np.full(2, 0.3), 7
    assert fastqp.applies(sc, prm, "trace")
    ref, share = constrained_share(sc, starts, prm)
    assert share > 0.5
    _same(run_batch(sc, starts, prm, record="trace"), ref)
