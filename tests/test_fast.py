"""The compiled 3-DOF kernel (spherevs.fast) gives the NumPy path's summaries and traces to 1e-12."""
import dataclasses

import numpy as np
import pytest

from helpers import scenario_dict
from spherevs.geometry import exp_so3, make_pose
from spherevs.scenario import scenario_from_dict
from spherevs.simulation import RunParams, run_batch

pytest.importorskip("numba")
UNIFIED = {"model": "unified", "xi": 0.8, "phi": 1.6, "px": 300.0, "py": 300.0, "u0": 320.0, "v0": 240.0,
           "width": 640, "height": 480}


def _batch_case(camera, control, N=120):
    d = scenario_dict(camera=camera, iterations=300, goal=(0.02, 0.01, 0.3), **control)
    d["calibration_error"] = {"px": 0.1, "v0": -0.05}
    sc = scenario_from_dict(d)
    rng = np.random.default_rng(4)
    starts = make_pose(exp_so3(rng.normal(size=(N, 3)) * 0.1),
                       np.stack([rng.uniform(-0.08, 0.08, N), rng.uniform(-0.08, 0.08, N), rng.uniform(0.2, 0.6, N)], 1))
    hat = dataclasses.replace(sc.camera_hat, px=(sc.camera_hat.px * (1 + rng.uniform(-0.3, 0.3, N)))[:, None])
    prm = RunParams(0.02 * np.exp(rng.uniform(-1.5, 1.5, N)), rng.uniform(0.2, 0.9, N), hat)
    return sc, starts, prm


def _both_paths(camera, control, noise=False, seed=4, N=60):
    """A seeded batch (:func:`_batch_case`; with ``noise``, 0.3 px drawn from ``seed``) that the compiled
    engine covers, run on the NumPy path and compiled, traced: ``(sc, starts, prm, numpy, compiled)``."""
    from spherevs import fast6
    sc, starts, prm = _batch_case(camera, control, N=N)
    if noise:
        prm.noise_px, prm.seed = np.full(N, 0.3), seed
    assert fast6.applies(sc, prm, "trace")
    a = run_batch(sc, starts, prm, record="trace", compiled=False)
    return sc, starts, prm, a, run_batch(sc, starts, prm, record="trace")


def _assert_same_summary(a, b, tol=1e-12):
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.iterations, b.iterations)
    assert a.reason == b.reason
    for k in ("final_error_norm", "initial_error_norm", "path_length", "final_cMo"):
        x, y = getattr(a, k), getattr(b, k)
        np.testing.assert_allclose(y, x, rtol=tol, atol=tol * np.nanmax(np.abs(x)), equal_nan=True)


CONTROLS = [dict(stop_relative=1e-3), dict(stop_tolerance=1e-4, max_linear_velocity=0.05, max_angular_velocity=0.2)]


@pytest.mark.parametrize("camera", [None, UNIFIED])
@pytest.mark.parametrize("control", CONTROLS)
def test_compiled_kernel_equals_numpy(camera, control):
    from spherevs import fast
    sc, starts, prm = _batch_case(camera, control)
    assert fast.applies(sc, prm, "summary")
    a = run_batch(sc, starts, prm, record="summary", compiled=False)
    b = run_batch(sc, starts, prm, record="summary")
    assert len(set(a.status.tolist())) >= 2            # several outcomes are covered
    _assert_same_summary(a, b)


@pytest.mark.parametrize("camera", [None, UNIFIED])
@pytest.mark.parametrize("control", CONTROLS)
def test_compiled_trace_equals_numpy(camera, control):
    from spherevs import fast
    sc, starts, prm = _batch_case(camera, control, N=60)
    assert fast.applies(sc, prm, "trace")
    a = run_batch(sc, starts, prm, record="trace", compiled=False)
    b = run_batch(sc, starts, prm, record="trace")
    assert b.f is not None and b.f.shape == a.f.shape == (a.iterations.max() + 1, 60, 3)
    assert len(set(a.status.tolist())) >= 2 and not a.valid.all()    # runs end at different steps
    _assert_same_summary(a, b)
    _assert_same_trace(a, b)
    # a run's rows end with the zero twist of its last measurement, as the NumPy path leaves them
    last = b.iterations
    assert np.all(b.v[last, np.arange(60)] == 0) and np.all(b.valid[last[b.status != 3], np.nonzero(b.status != 3)[0]])


def _assert_same_trace(a, b, tol=1e-12):
    np.testing.assert_array_equal(b.valid, a.valid)
    for k in ("f", "e", "v", "cMo", "centre"):
        x, y = getattr(a, k), getattr(b, k)
        np.testing.assert_array_equal(np.isnan(y), np.isnan(x))       # the same rows are unset
        np.testing.assert_allclose(y, x, rtol=tol, atol=tol * np.nanmax(np.abs(x)), equal_nan=True, err_msg=k)


@pytest.mark.parametrize("interaction,adaptive", [("desired", False), ("mean", False), ("current", True),
                                                  ("desired", True)])
def test_compiled_interaction_modes_and_adaptive_gain_equal_numpy(interaction, adaptive):
    from spherevs import fast
    from spherevs.control import AdaptiveGain
    sc, starts, prm = _batch_case(UNIFIED if adaptive else None, dict(stop_relative=1e-3, interaction=interaction,
                                                                    max_linear_velocity=0.05), N=60)
    if adaptive:         # vpAdaptiveGain: 1.2 at |L^+ e| = 0 down to 0.2, over the range of |L^+ e|_inf here
        prm = RunParams(prm.radius_estimate, AdaptiveGain(1.2, 0.2, 15.0), prm.camera_hat)
    assert fast.applies(sc, prm, "trace") and fast.applies(sc, prm, "summary")
    a = run_batch(sc, starts, prm, record="trace", compiled=False)
    b = run_batch(sc, starts, prm, record="trace")
    assert len(set(a.status.tolist())) >= 2
    _assert_same_summary(a, b)
    _assert_same_trace(a, b)
    c = run_batch(sc, starts, prm, record="summary")
    _assert_same_summary(a, c)


@pytest.mark.parametrize("camera,control", [(UNIFIED, dict(stop_relative=1e-3)),
                                            (None, dict(stop_tolerance=1e-4, max_linear_velocity=0.05))])
def test_compiled_pixel_noise_equals_numpy(camera, control):
    # pixel noise (some runs without): the kernel draws nothing itself; fast.run_steps draws what
    # simulation.observe draws, step by step for the runs still going, and the kernel moves the
    # sampled contour's points by them and takes the polygon's moments in NumPy's order
    sc, starts, prm = _batch_case(camera, control, N=60)
    prm.noise_px = np.where(np.arange(60) % 7 == 0, 0.0, np.random.default_rng(1).uniform(0.05, 0.6, 60))
    prm.seed = 11
    a = run_batch(sc, starts, prm, record="trace", compiled=False)
    b = run_batch(sc, starts, prm, record="trace")
    assert len(set(a.status.tolist())) >= 2 and not a.valid.all()
    _assert_same_summary(a, b)
    _assert_same_trace(a, b)
    # the noise moved the image: not the noise-free runs
    c = run_batch(sc, starts, dataclasses.replace(prm, noise_px=None), record="trace")
    assert np.nanmax(np.abs(c.centre[1:] - b.centre[1:])) > 1e-3
    # chunked summaries (the noise of chunk j seeded by (seed, j)): the same pixels, the same outcomes
    a = run_batch(sc, starts, prm, record="summary", chunk=25, compiled=False)
    b = run_batch(sc, starts, prm, record="summary", chunk=25)
    _assert_same_summary(a, b)


@pytest.mark.parametrize("camera,control,noise", [
    (None, dict(stop_relative=1e-3), False),
    (UNIFIED, dict(stop_tolerance=1e-4, interaction="desired", max_linear_velocity=0.05), False),
    (UNIFIED, dict(stop_relative=1e-3), True),
    (None, dict(stop_relative=1e-3, interaction="mean"), False),
    (UNIFIED, dict(stop_relative=1e-2, interaction="mean", max_angular_velocity=0.2), True)])
def test_compiled_sp_equals_numpy(camera, control, noise):
    # sp = (rho, theta, sz) (eq 17), theta's error wrapped, Lsp^+ = Ls^+ Tp^-1 at sp or sp*; with the
    # mean L^ = (Lsp(sp) + Lsp(sp*)) / 2, L^T (L L^T)^-1 e (LAPACK's solve there, an LU here: the
    # twists differ by rounding, ~3e-16 relative, the poses by ~1e-16, which the image and s = O/R^
    # (R^ down to 0.005) turn into ~4e-12 in the next features; the loop keeps it near 1e-10, 1e-8
    # with noise; the outcomes exactly)
    _, _, _, a, b = _both_paths(camera, dict(control, features="sp"), noise)
    assert len(set(a.status.tolist())) >= 2
    tol = (1e-8 if noise else 1e-10) if control.get("interaction") == "mean" else 1e-12
    _assert_same_summary(a, b, tol)
    _assert_same_trace(a, b, tol)


@pytest.mark.parametrize("camera,control,noise", [
    (None, dict(stop_relative=1e-3), False),
    (UNIFIED, dict(stop_tolerance=1e-4, interaction="desired", max_linear_velocity=0.05), False),
    (UNIFIED, dict(stop_relative=1e-2), True)])
def test_compiled_sr_equals_numpy(camera, control, noise):
    # Cowan and Chang's sr = (r, os): Lsr^+ = Ls^+ T^+ (features.sr.sr_error_to_s, then eq 21), the
    # same closed form on both paths (tests/test_features.py checks it against the SVD pseudo-inverse)
    _, _, _, a, b = _both_paths(camera, dict(control, features="sr"), noise)
    assert len(set(a.status.tolist())) >= 2
    _assert_same_summary(a, b)
    _assert_same_trace(a, b)


@pytest.mark.parametrize("camera,noise", [(None, False), (UNIFIED, True)])
def test_compiled_h2_lambda_min_equals_numpy(camera, noise):
    # h2 = 1 / (4 lambda_min(N)) (derivations §5) instead of eq (13)
    _, _, _, a, b = _both_paths(camera, dict(stop_relative=1e-3, h2="lambda_min"), noise, seed=9)
    assert len(set(a.status.tolist())) >= 2
    _assert_same_summary(a, b)
    _assert_same_trace(a, b)


@pytest.mark.parametrize("noise", [False, True])
def test_compiled_dead_zone_equals_numpy(noise):
    # a paracatadioptric-like camera whose central disc sees nothing: runs whose image crosses the
    # image centre are lost there ("dead_zone"), as measurement.visibility decides
    cam = dict(UNIFIED, dead_zone_radius=25.0)
    d = scenario_dict(camera=cam, iterations=300, goal=(0.09, 0.06, 0.35), stop_relative=1e-3)
    d["calibration_error"] = {"px": 0.1}
    sc = scenario_from_dict(d)
    N = 80
    rng = np.random.default_rng(6)
    starts = make_pose(exp_so3(rng.normal(size=(N, 3)) * 0.1),
                       np.stack([rng.uniform(-0.12, 0.12, N), rng.uniform(-0.1, 0.1, N), rng.uniform(0.25, 0.6, N)], 1))
    prm = RunParams(0.02 * np.exp(rng.uniform(-1, 1, N)), rng.uniform(0.2, 0.9, N), sc.camera_hat,
                    noise_px=np.full(N, 0.3) if noise else None, seed=3)
    a = run_batch(sc, starts, prm, record="trace", compiled=False)
    b = run_batch(sc, starts, prm, record="trace")
    assert any(r.startswith("sphere dead_zone") for r in a.reason) and (a.status == 1).any()
    _assert_same_summary(a, b)
    _assert_same_trace(a, b)


@pytest.mark.parametrize("dz", [0.0, 30.0])
def test_compiled_sphere_visibility_equals_measurement(dz):
    from spherevs import fast
    from spherevs.cameras import camera_from_config
    from spherevs.measurement import visibility
    cam = camera_from_config(dict(UNIFIED, dead_zone_radius=dz))
    fast._get()
    camv, csd = fast.camera_args(cam)
    rng = np.random.default_rng(3)
    n, R = 3000, 0.02
    O = np.stack([rng.uniform(-0.4, 0.4, n), rng.uniform(-0.3, 0.3, n), rng.uniform(-0.2, 0.6, n)], 1)
    O[:20] *= 0.015 / np.linalg.norm(O[:20], axis=1, keepdims=True)         # the camera inside the sphere
    want = visibility(cam, O, R)
    sphere_image = fast.python_callable(fast._sphere_image)
    got = np.array([sphere_image(*o, o @ o, np.sqrt(o @ o), R, cam.xi, cam.xi ** 2 - 1, cam.ax, cam.ay,
                                 cam.u0, cam.v0, 640.0, 480.0, dz, csd)[0] for o in O])
    assert set(want.tolist()) >= ({0, 1, 2, 3, 4} if dz else {0, 1, 2, 3})
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("noise", [False, True])
def test_compiled_contour_route_equals_numpy(noise):
    # route = "contour": the limb's sample points projected, lifted with the estimated camera, the
    # plane fit (an eigenvector: LAPACK there, Jacobi rotations here, equal to rounding, which the
    # loop carries to a few 1e-12): values to 1e-10, outcomes exactly
    sc, starts, prm = _batch_case(UNIFIED, dict(stop_relative=1e-3, route="contour"), N=40)
    if noise:
        prm.noise_px, prm.seed = np.full(40, 0.2), 2
    a = run_batch(sc, starts, prm, record="trace", compiled=False)
    b = run_batch(sc, starts, prm, record="trace")
    assert len(set(a.status.tolist())) >= 2
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.iterations, b.iterations)
    np.testing.assert_array_equal(b.valid, a.valid)
    for k in ("final_error_norm", "path_length", "final_cMo"):
        x, y = getattr(a, k), getattr(b, k)
        np.testing.assert_allclose(y, x, rtol=1e-10, atol=1e-10 * np.nanmax(np.abs(x)), equal_nan=True, err_msg=k)
    for k in ("f", "e", "v", "cMo", "centre"):
        x, y = getattr(a, k), getattr(b, k)
        np.testing.assert_allclose(y, x, rtol=1e-10, atol=1e-10 * np.nanmax(np.abs(x)), equal_nan=True, err_msg=k)


def test_compiled_plane_fit_equals_s_from_directions():
    from spherevs import fast
    from spherevs.cameras import camera_from_config
    from spherevs.features import s_from_directions
    from spherevs.projection import contour_on_sphere
    fast._get()
    cam = camera_from_config(UNIFIED)
    hat = cam.with_errors(px=0.05, u0=-0.03, xi=-0.1)
    rng = np.random.default_rng(8)
    W, A, V = np.empty((8, 64)), np.empty((3, 3)), np.empty((3, 3))
    s_of_contour = fast.python_callable(fast._s_of_contour)
    for _ in range(200):
        O = np.array([rng.uniform(-0.15, 0.15), rng.uniform(-0.1, 0.1), rng.uniform(0.2, 0.8)])
        uv = cam.project(contour_on_sphere(O, 0.02, 64)) + rng.normal(0, 0.3, (64, 2))
        W[0], W[1] = uv[:, 0], uv[:, 1]
        want = s_from_directions(hat.lift(uv))
        got = s_of_contour(W, 64, fast.camera_vector(hat), A, V)
        # s = n / sqrt(1 - d^2), d = cos(dome half-angle) near 1: the rounding of n (eigh's or Jacobi's)
        # grows by |s|^2 ~ 1e3 here
        np.testing.assert_allclose(got, want, rtol=1e-10)


@pytest.mark.parametrize("n", [1, 5, 8, 9, 64, 127, 128, 129, 200, 1000, 4100])
def test_pairwise_sum_is_numpys(n):
    from spherevs import fast
    fast._get()
    rng = np.random.default_rng(n)
    pairwise_sum = fast.python_callable(fast._pairwise_sum)
    for _ in range(20):
        x = rng.standard_normal(n) * 10.0 ** rng.uniform(-4, 4, n)
        assert pairwise_sum(x, n, np.empty((64, 4))) == x.sum()


def test_kernel_does_not_apply_outside_its_case():
    from spherevs import fast
    sc = scenario_from_dict(scenario_dict(features="sp"))
    assert not fast.applies(sc, RunParams.of(sc, 1), "summary")
    sc = scenario_from_dict(scenario_dict())
    assert fast.applies(sc, RunParams.of(sc, 1), "trace")
    assert not fast.applies(sc.replace(control={"law": "qp"}), RunParams.of(sc, 1), "trace")


def test_compiled_step_equals_numpy_step():
    from spherevs import fast
    from spherevs.bench import step_3dof
    from spherevs.cameras import UnifiedCamera
    from spherevs.projection import pixel_moments
    rng = np.random.default_rng(2)
    for xi in (0.0, 0.5, 1.0):
        cam = UnifiedCamera(300.0, 320.0, 320.0, 240.0, xi=xi, phi=1.0 + xi + 0.3)
        hat = cam.with_errors(px=0.1, u0=-0.05)
        for _ in range(20):
            O = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.3, 0.8)])
            mp = pixel_moments(O, 0.02, cam)
            s_star = np.array([0.2, -0.1, 15.0])
            np.testing.assert_allclose(fast.step_s(mp, hat, s_star, 0.03, 0.7), step_3dof(mp, hat, s_star, 0.03, 0.7),
                                       rtol=1e-12, atol=1e-15)


@pytest.mark.slow
def test_noisy_campaign_rows_are_the_same_compiled_or_not(tmp_path, monkeypatch):
    # runs.csv of a campaign with pixel noise (features s and sp, chunked seeds): the same text
    import csv

    from test_campaign import small

    from spherevs import fast6
    from spherevs.campaign import campaign_from_dict, run_campaign
    cfg = campaign_from_dict(small(runs=16, chunk=8))
    run_campaign(cfg, tmp_path / "compiled", workers=1)
    monkeypatch.setattr(fast6, "applies", lambda *a, **k: False)
    run_campaign(cfg, tmp_path / "numpy", workers=1)
    rows = []
    for d in ("compiled", "numpy"):
        with open(tmp_path / d / "runs.csv", newline="") as fh:
            rows.append(list(csv.reader(fh)))
    assert len(rows[0]) == 33 and any(float(r[rows[0][0].index("noise_px")]) > 0 for r in rows[0][1:])
    assert rows[0] == rows[1]
