"""The compiled six-DOF kernel (spherevs.fast6) gives the NumPy path's summaries and traces to 1e-12.

The kernel repeats the NumPy path's image and features in NumPy's own order of operations (its
einsum and BLAS summations), so both see the same features at the same pose; the linear solves
(LAPACK there, an in-kernel LU here) differ by rounding only. Where ``Lscc`` nears its singularity
(cond(L^T L) ~ 1e13, as in the Table I runs that lose the mark) the NumPy result is itself only
rounding: there the outcome, not the digits, is compared.
"""
import dataclasses

import numpy as np
import pytest
from helpers import scenario_dict

from spherevs.geometry import exp_so3, make_pose
from spherevs.scenario import scenario_from_dict
from spherevs.simulation import RunParams, goal_view, observe, run_batch, view_of

pytest.importorskip("numba")
UNIFIED = {"model": "unified", "xi": 0.8, "phi": 1.6, "px": 300.0, "py": 300.0, "u0": 320.0, "v0": 240.0,
           "width": 640, "height": 480}


def _case(kind, features, camera, N=40, seed=3, spread=0.35, goal=(0.0, 0.0, 0.35), **control):
    d = scenario_dict(camera=camera, features=features, goal=goal, iterations=300,
                      stop_relative=1e-4, **control)
    d["target"] = {"kind": kind, "radius": 0.02}
    d["start"]["cMo"] = make_pose(exp_so3([0.3, -0.2, 0.4]), [0.03 + goal[0], -0.02 + goal[1], 0.4]).tolist()
    d["calibration_error"] = {"px": 0.1, "v0": -0.05}
    sc = scenario_from_dict(d)
    rng = np.random.default_rng(seed)
    starts = make_pose(exp_so3(rng.normal(size=(N, 3)) * spread),
                       np.stack([rng.uniform(-0.06, 0.06, N), rng.uniform(-0.05, 0.05, N),
                                 rng.uniform(0.25, 0.6, N)], 1))
    hat = dataclasses.replace(sc.camera_hat, px=(sc.camera_hat.px * (1 + rng.uniform(-0.2, 0.2, N)))[:, None])
    prm = RunParams(0.02 * np.exp(rng.uniform(-0.7, 0.7, N)), rng.uniform(0.3, 0.9, N), hat)   # R^ != R
    return sc, starts, prm


def _assert_same(a, b, tol=1e-12):
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.iterations, b.iterations)
    assert a.reason == b.reason
    # the same image and features (to the last bits of NumPy's and libm's sin, tan, arctan2)
    np.testing.assert_allclose(b.initial_error_norm, a.initial_error_norm, rtol=1e-14, atol=1e-15,
                               equal_nan=True)
    # |e| at the end, relative to the batch's error scale
    np.testing.assert_allclose(b.final_error_norm, a.final_error_norm, rtol=tol,
                               atol=tol * np.nanmax(a.initial_error_norm), equal_nan=True)
    for k in ("path_length", "final_cMo"):
        x, y = getattr(a, k), getattr(b, k)
        np.testing.assert_allclose(y, x, rtol=tol, atol=tol * np.nanmax(np.abs(x)), equal_nan=True)


@pytest.mark.parametrize("kind", ["cc", "special"])
@pytest.mark.parametrize("features,camera,control", [
    ("sn", None, {}),
    ("sn", UNIFIED, {"interaction": "mean", "max_linear_velocity": 0.05, "max_angular_velocity": 0.3}),
    ("scc", None, {"max_linear_velocity": 0.05, "max_angular_velocity": 0.3}),
    ("scc", UNIFIED, {"interaction": "desired"}),
    ("st", None, {"interaction": "desired", "max_angular_velocity": 0.3}),
    ("st", UNIFIED, {}),
    ("sn", None, {"interaction": "desired"}),
    ("scc", None, {"interaction": "mean"}),
])
def test_compiled_kernel_equals_numpy(kind, features, camera, control):
    from spherevs import fast6
    sc, starts, prm = _case(kind, features, camera, **control)
    assert fast6.applies(sc, prm, "summary")
    a = run_batch(sc, starts, prm, record="summary", compiled=False)
    b = run_batch(sc, starts, prm, record="summary")
    assert len(set(a.status.tolist())) >= 2                 # max_iterations, lost (converged, diverged)
    assert any("mark" in r for r in a.reason)               # a mark is lost (hidden or invalid root)
    _assert_same(a, b)


@pytest.mark.parametrize("kind,features,camera,control,adaptive", [
    ("cc", "sn", None, {"max_linear_velocity": 0.05, "max_angular_velocity": 0.3}, False),
    ("special", "st", UNIFIED, {}, False),
    ("special", "scc", None, {"max_linear_velocity": 0.05, "max_angular_velocity": 0.3}, False),
    ("cc", "scc", UNIFIED, {"interaction": "desired"}, False),
    ("cc", "st", None, {"interaction": "mean"}, False),
    ("special", "sn", UNIFIED, {"max_linear_velocity": 0.05}, True),
    ("cc", "scc", None, {"interaction": "mean"}, True),
])
def test_compiled_trace_equals_numpy(kind, features, camera, control, adaptive):
    from spherevs import fast6
    from spherevs.control import AdaptiveGain
    sc, starts, prm = _case(kind, features, camera, N=30, **control)
    if adaptive:         # vpAdaptiveGain from 0.9 down to 0.3 over the range of |L^+ e|_inf here
        prm = RunParams(prm.radius_estimate, AdaptiveGain(0.9, 0.3, 20.0), prm.camera_hat)
    assert fast6.applies(sc, prm, "trace")
    a = run_batch(sc, starts, prm, record="trace", compiled=False)
    b = run_batch(sc, starts, prm, record="trace")
    n = 7 if features == "scc" else 6
    assert b.f is not None and b.f.shape == a.f.shape == (a.iterations.max() + 1, 30, n)
    assert len(set(a.status.tolist())) >= 2 and not a.valid.all()    # runs end at different steps
    _assert_same(a, b)
    np.testing.assert_array_equal(b.valid, a.valid)
    # sn, st: well-conditioned solves; scc: the twist from the normal equations (cond^2, LAPACK
    # there), to the step test's 1e-10
    tol = 1e-10 if features == "scc" else 1e-12
    for k in ("v", "cMo", "centre"):
        x, y = getattr(a, k), getattr(b, k)
        np.testing.assert_array_equal(np.isnan(y), np.isnan(x))       # the same rows are unset
        np.testing.assert_allclose(y, x, rtol=tol, atol=tol * np.nanmax(np.abs(x)), equal_nan=True, err_msg=k)
    # the features and errors of every row are the NumPy path's at that row's pose (compared at the
    # same pose: near a mark's limb they vary 1e7 times faster than the pose, and the poses of both
    # engines differ by rounding)
    assert np.isnan(b.f[~b.valid]).all() and np.isnan(b.e[~b.valid]).all()
    kk, ii = np.nonzero(b.valid)
    p = prm.take(ii)
    ref, star = goal_view(sc, p.camera_hat, len(ii))
    want = view_of(sc, observe(sc, b.cMo[kk, ii]), p.camera_hat, ref).f
    for got, x in ((b.f[kk, ii], want), (b.e[kk, ii], want - star.f)):
        np.testing.assert_allclose(got, x, rtol=1e-12, atol=1e-12 * np.nanmax(np.abs(x)), equal_nan=True)


@pytest.mark.parametrize("kind,features,camera,control", [
    ("cc", "sn", None, {}),
    ("special", "st", None, {"max_angular_velocity": 0.3}),
    ("special", "scc", None, {"interaction": "mean"}),
])
def test_compiled_pixel_noise_equals_numpy(kind, features, camera, control):
    # noisy contour and marks, from the draws simulation.observe makes (fast.run_steps): the first
    # step is NumPy's to the last bit; afterwards the solves' rounding (LU here, LAPACK there, 1e-14
    # on the twist) is carried by the noisy loop to 1e-11 on the poses, hence 1e-10, outcomes exactly
    sc, starts, prm = _case(kind, features, camera, N=30, **control)
    prm.noise_px = np.random.default_rng(1).uniform(0.05, 0.5, 30)
    prm.seed = 5
    a = run_batch(sc, starts, prm, record="trace", compiled=False)
    b = run_batch(sc, starts, prm, record="trace")
    assert len(set(a.status.tolist())) >= 2
    _assert_same(a, b, tol=1e-10)
    np.testing.assert_array_equal(b.valid, a.valid)
    np.testing.assert_array_equal(b.f[0], a.f[0])
    np.testing.assert_array_equal(b.centre[0], a.centre[0])
    for k in ("f", "e", "v", "cMo", "centre"):
        x, y = getattr(a, k), getattr(b, k)
        np.testing.assert_array_equal(np.isnan(y), np.isnan(x))
        np.testing.assert_allclose(y, x, rtol=1e-10, atol=1e-10 * np.nanmax(np.abs(x)), equal_nan=True, err_msg=k)


@pytest.mark.parametrize("features", ["sn", "scc"])
def test_compiled_dead_zone_equals_numpy(features):
    # the sphere or a mark in the central disc that sees nothing: lost as the NumPy path decides
    cam = dict(UNIFIED, dead_zone_radius=15.0)
    sc, starts, prm = _case("special", features, cam, N=60, goal=(0.1, 0.07, 0.35), spread=0.6)
    a = run_batch(sc, starts, prm, record="trace", compiled=False)
    b = run_batch(sc, starts, prm, record="trace")
    assert any(r.startswith("sphere dead_zone") for r in a.reason), set(a.reason)
    _assert_same(a, b, tol=1e-10)
    np.testing.assert_array_equal(b.valid, a.valid)


@pytest.mark.parametrize("kind,features", [("cc", "sn"), ("special", "scc")])
def test_compiled_contour_route_equals_numpy(kind, features):
    # s by the plane through the lifted limb points (eigenvector: LAPACK there, Jacobi here)
    # (s to 1e-12 relative: the plane's 1/sqrt(1 - d^2) amplifies the rounding of its normal)
    sc, starts, prm = _case(kind, features, UNIFIED, N=30, route="contour")
    a = run_batch(sc, starts, prm, record="trace", compiled=False)
    b = run_batch(sc, starts, prm, record="trace")
    assert len(set(a.status.tolist())) >= 2
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.iterations, b.iterations)
    assert a.reason == b.reason
    np.testing.assert_array_equal(b.valid, a.valid)
    for k in ("initial_error_norm", "final_error_norm", "path_length", "final_cMo", "f", "v", "cMo"):
        x, y = getattr(a, k), getattr(b, k)
        np.testing.assert_allclose(y, x, rtol=1e-10, atol=1e-10 * np.nanmax(np.abs(x)), equal_nan=True, err_msg=k)


def test_lost_sphere_and_marks_give_the_numpy_reasons():
    # wide starts: the ball and the marks leave the image, marks hide behind the ball, roots fail
    seen = set()
    for kind in ("cc", "special"):
        sc, starts, prm = _case(kind, "sn", None, N=200, seed=2, spread=1.5)
        rng = np.random.default_rng(0)
        starts[:, 0, 3], starts[:, 1, 3] = rng.uniform(-0.11, 0.11, 200), rng.uniform(-0.08, 0.08, 200)
        a = run_batch(sc, starts, prm, record="summary", compiled=False)
        b = run_batch(sc, starts, prm, record="summary")
        seen |= {r.split(" at")[0] for r in a.reason if r}
        # runs leaving the view have a fast-growing error: one ulp on a start moves the NumPy path's
        # own end pose by 2.5e-12 here, so the values are compared to 1e-10, the outcomes exactly
        _assert_same(a, b, tol=1e-10)
    assert {"sphere outside_image", "mark P1 hidden", "mark P2 hidden", "mark P3 outside_image",
            "mark P1: invalid eq-32 root (r^2 <= sin^2 phi)"} <= seen, seen


@pytest.mark.parametrize("camera", [None, UNIFIED, dict(UNIFIED, dead_zone_radius=60.0)])
def test_compiled_mark_visibility_equals_numpy(camera):
    from helpers import PERSPECTIVE, mark_codes

    from spherevs.cameras import camera_from_config
    want, got, _, _ = mark_codes(camera_from_config(camera or PERSPECTIVE))
    assert set(want.tolist()) == {0, 1, 2}
    np.testing.assert_array_equal(got, want)


def test_table1_outcomes_and_sn_values_equal_numpy():
    from spherevs.experiments.table1 import Table1Config, draw_starts, table1_scenario
    cfg = Table1Config(runs=40)
    starts = draw_starts(cfg)
    out = {}
    for name in ("scc", "sn"):
        sc = table1_scenario(cfg, name)
        a = run_batch(sc, starts, record="summary", compiled=False)
        b = run_batch(sc, starts, record="summary")
        np.testing.assert_array_equal(a.status, b.status)
        np.testing.assert_array_equal(a.iterations, b.iterations)
        assert a.reason == b.reason
        out[name] = a, b
    _assert_same(*out["sn"])
    a, b = out["scc"]
    assert any(r.startswith("mark P1 hidden") for r in a.reason)


def test_kernel_does_not_apply_outside_its_case():
    from spherevs import fast6
    d = scenario_dict(features="sn")
    d["target"] = {"kind": "special", "radius": 0.02}
    sc = scenario_from_dict(d)
    prm = RunParams.of(sc, 1)
    assert fast6.applies(sc, prm, "summary")
    assert fast6.applies(sc, prm, "trace")
    from spherevs import fastqp
    assert not fastqp.applies(sc, prm, "summary")
    assert fastqp.applies(sc.replace(control={"law": "qp"}), prm, "summary")       # fastqp runs it
    with pytest.warns(UserWarning, match="control.law"):                            # (no twist bound)
        qp3 = scenario_from_dict(scenario_dict(features="s", law="qp"))
    assert fast6.applies(qp3, prm, "summary") and fastqp.applies(qp3, prm, "summary")   # the 3-DOF QP too
    noisy = RunParams(prm.radius_estimate, prm.gain, prm.camera_hat, noise_px=np.ones(1))
    assert fast6.applies(sc, noisy, "summary")
    assert fast6.applies(scenario_from_dict(scenario_dict(features="s")), prm, "summary")   # one engine
    assert fast6.applies(scenario_from_dict(scenario_dict(features="sp")), prm, "summary")
    assert fast6.applies(scenario_from_dict(scenario_dict(features="sp", interaction="mean")), prm, "summary")
    assert fast6.applies(scenario_from_dict(scenario_dict(features="sr")), prm, "summary")
    assert fast6.applies(scenario_from_dict(scenario_dict(features="sr", interaction="mean")), prm, "summary")
    assert fast6.applies(scenario_from_dict(scenario_dict(features="ellipse")), prm, "summary")


@pytest.mark.parametrize("features", ["sn", "st", "scc"])
@pytest.mark.parametrize("kind", ["cc", "special"])
def test_compiled_step_equals_numpy_step(features, kind):
    from spherevs import fast6
    from spherevs.bench import step_6dof
    from spherevs.cameras import PerspectiveCamera, UnifiedCamera
    from spherevs.features import get_feature_set
    from spherevs.measurement import SphereImage, controller_measurement, image_marks
    from spherevs.projection import pixel_moments
    from spherevs.targets import default_marks
    R = 0.02
    marks = np.array(default_marks(kind, R))
    on = (True, False) if kind == "cc" else (True, True)
    fs = get_feature_set(features, kind)
    rng = np.random.default_rng(2)
    for cam in (PerspectiveCamera(800.0, 800.0, 320.0, 240.0), UnifiedCamera(300.0, 320.0, 320.0, 240.0, xi=0.8,
                                                                              phi=1.6)):
        hat = cam.with_errors(px=0.1, u0=-0.05)
        goal = make_pose(t=[0.0, 0.0, 0.4])
        img = SphereImage(pixel_moments(goal[:3, 3], R, cam), None, 0)
        p = hat.lift(image_marks(cam, goal, R, marks, on)[0])
        s, mn = controller_measurement(img, hat)
        ref = fs.reference(s, mn, p)
        f_star = fs.value(s, mn, p, ref)
        n = 0
        while n < 20:
            M = make_pose(exp_so3(rng.normal(size=3) * 0.3), [rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05),
                                                                rng.uniform(0.25, 0.6)])
            px, code = image_marks(cam, M, R, marks, on)
            v = fast6.step_6dof(pixel_moments(M[:3, 3], R, cam), px, hat, fs, ref, f_star, 0.03, 0.7)
            if code.any() or np.isnan(v).any():                # a mark not seen or an invalid root
                continue
            n += 1
            w = step_6dof(pixel_moments(M[:3, 3], R, cam), px, hat, fs, ref, f_star, 0.03, 0.7)
            # sn, st: the same features, a well-conditioned solve; scc: normal equations (cond^2)
            tol = 1e-12 if features != "scc" else 1e-10
            np.testing.assert_allclose(v, w, rtol=tol, atol=tol * np.abs(w).max())
