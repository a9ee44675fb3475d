"""Double sphere (Usenko, Demmel, Cremers 2018) and extended unified (Khomutenko, Garcia, Martinet
2016) cameras: projection against a transcription of the published formulas written here point by
point, closed-form lifts, the papers' validity regions, the unified special cases against
``cv2.omnidir``, configuration round trips and closed loops (analytic and through images)."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from helpers import scenario_dict
from spherevs.cameras import (CameraError, ContourCamera, DoubleSphereCamera, EUCMCamera, UnifiedCamera,
                              camera_from_config)
from spherevs.imaging.rays import tables
from spherevs.scenario import scenario_from_dict
from spherevs.simulation import Simulation

SETTINGS = settings(max_examples=30, deadline=None)
seeds = st.integers(0, 2**32 - 1)
intrinsics = st.fixed_dictionaries({
    "px": st.floats(50.0, 2000.0), "py": st.floats(50.0, 2000.0),
    "u0": st.floats(-100.0, 900.0), "v0": st.floats(-100.0, 700.0)})


# -- the papers' formulas, transcribed independently (scalar, one point at a time) -------------------
def ds_paper_project(p, fx, fy, cx, cy, xi, alpha):
    """Usenko et al. 2018, double sphere projection: d1, d2, then the shifted pinhole."""
    x, y, z = (float(c) for c in p)
    d1 = math.sqrt(x * x + y * y + z * z)
    d2 = math.sqrt(x * x + y * y + (xi * d1 + z) ** 2)
    den = alpha * d2 + (1 - alpha) * (xi * d1 + z)
    return fx * x / den + cx, fy * y / den + cy


def ds_paper_valid(p, xi, alpha):
    """The double sphere's valid projection region: z > -w2 d1."""
    x, y, z = (float(c) for c in p)
    w1 = alpha / (1 - alpha) if alpha <= 0.5 else (1 - alpha) / alpha
    w2 = (w1 + xi) / math.sqrt(2 * w1 * xi + xi * xi + 1)
    return z > -w2 * math.sqrt(x * x + y * y + z * z)


def eucm_paper_project(p, fx, fy, cx, cy, alpha, beta):
    """Khomutenko et al. 2016 (as written by Usenko et al. 2018): d = sqrt(beta (x^2 + y^2) + z^2)."""
    x, y, z = (float(c) for c in p)
    d = math.sqrt(beta * (x * x + y * y) + z * z)
    den = alpha * d + (1 - alpha) * z
    return fx * x / den + cx, fy * y / den + cy


def eucm_paper_valid(p, alpha, beta):
    x, y, z = (float(c) for c in p)
    w = alpha / (1 - alpha) if alpha <= 0.5 else (1 - alpha) / alpha
    return z > -w * math.sqrt(beta * (x * x + y * y) + z * z)


def _points(rng, n, valid, margin=0.0, theta_max=None):
    """``n`` random non-unit points accepted by ``valid`` (and with incidence below theta_max - margin)."""
    out = []
    while len(out) < n:
        X = rng.normal(size=3) * rng.uniform(0.1, 10.0)
        th = math.acos(X[2] / np.linalg.norm(X))
        if valid(X) and (theta_max is None or th < theta_max - margin):
            out.append(X)
    return np.array(out)


def _cv_omnidir(X, f, cx, cy, xi, fy=None):
    K = np.array([[f, 0, cx], [0, f if fy is None else fy, cy], [0, 0, 1.0]])
    uv, _ = cv2.omnidir.projectPoints(np.ascontiguousarray(X, np.float64).reshape(-1, 1, 3), np.zeros(3),
                                      np.zeros(3), K, float(xi), np.zeros(4))
    return uv.reshape(-1, 2)


ds_params = st.tuples(st.floats(-0.9, 1.0), st.floats(0.0, 1.0))
eucm_params = st.tuples(st.floats(0.0, 1.0), st.floats(0.05, 5.0))


# --------------------------------------------------------------------------------------------------
@SETTINGS
@given(intrinsics, ds_params, seeds)
def test_double_sphere_projection_matches_the_paper(intr, par, seed):
    xi, alpha = par
    cam = DoubleSphereCamera(**intr, xi=xi, alpha=alpha).validate()
    rng = np.random.default_rng(seed)
    X = _points(rng, 40, cam.visible_directions)
    assert all(ds_paper_valid(p, xi, alpha) for p in X)
    want = np.array([ds_paper_project(p, intr["px"], intr["py"], intr["u0"], intr["v0"], xi, alpha) for p in X])
    np.testing.assert_allclose(cam.project(X), want, rtol=1e-12, atol=1e-9)
    # the camera's region is inside the paper's, and is the paper's wherever the denominator of the
    # paper's projection stays positive on it (it is negative in the rest: class docstring)
    Y = rng.normal(size=(400, 3))
    mine = cam.visible_directions(Y)
    paper = np.array([ds_paper_valid(p, xi, alpha) for p in Y])
    assert not np.any(mine & ~paper)
    for p in Y[paper & ~mine]:
        x, y, z = p / np.linalg.norm(p)
        w1 = alpha / (1 - alpha) if alpha <= 0.5 else (1 - alpha) / alpha
        assert (xi + z) / math.sqrt(x * x + y * y + (xi + z) ** 2) <= -w1 + 1e-12    # beyond the 2nd sphere's edge


@SETTINGS
@given(intrinsics, eucm_params, seeds)
def test_eucm_projection_matches_the_paper(intr, par, seed):
    alpha, beta = par
    cam = EUCMCamera(**intr, alpha=alpha, beta=beta).validate()
    rng = np.random.default_rng(seed)
    X = _points(rng, 40, lambda p: eucm_paper_valid(p, alpha, beta))
    want = np.array([eucm_paper_project(p, intr["px"], intr["py"], intr["u0"], intr["v0"], alpha, beta)
                     for p in X])
    np.testing.assert_allclose(cam.project(X), want, rtol=1e-12, atol=1e-9)
    Y = rng.normal(size=(200, 3))
    assert list(cam.visible_directions(Y)) == [eucm_paper_valid(p, alpha, beta) for p in Y]


@SETTINGS
@given(intrinsics, ds_params, seeds)
def test_double_sphere_lift_inverts_project(intr, par, seed):
    cam = DoubleSphereCamera(**intr, xi=par[0], alpha=par[1]).validate()
    rng = np.random.default_rng(seed)
    X = _points(rng, 60, cam.visible_directions, 0.05, cam.theta_max)
    uv = cam.project(X)
    assert cam.valid_pixels(uv).all()
    np.testing.assert_allclose(cam.lift(uv), X / np.linalg.norm(X, axis=-1, keepdims=True), rtol=0, atol=1e-12)


@SETTINGS
@given(intrinsics, eucm_params, seeds)
def test_eucm_lift_inverts_project(intr, par, seed):
    cam = EUCMCamera(**intr, alpha=par[0], beta=par[1]).validate()
    rng = np.random.default_rng(seed)
    X = _points(rng, 60, cam.visible_directions, 0.05, cam.theta_max)
    uv = cam.project(X)
    assert cam.valid_pixels(uv).all()
    np.testing.assert_allclose(cam.lift(uv), X / np.linalg.norm(X, axis=-1, keepdims=True), rtol=0, atol=1e-12)


@pytest.mark.parametrize("cam", [DoubleSphereCamera(300.0, 300.0, 320.0, 240.0, xi=-0.2, alpha=0.6),
                                 DoubleSphereCamera(300.0, 300.0, 320.0, 240.0, xi=0.9, alpha=0.8),
                                 DoubleSphereCamera(300.0, 300.0, 320.0, 240.0, xi=0.3, alpha=0.4),
                                 EUCMCamera(300.0, 300.0, 320.0, 240.0, alpha=0.6, beta=1.2),
                                 EUCMCamera(300.0, 300.0, 320.0, 240.0, alpha=0.3, beta=0.5)])
def test_validity_region_is_the_cone_theta_max_and_projection_is_monotonic(cam):
    rng = np.random.default_rng(3)
    ms = rng.normal(size=(20000, 3))
    ms /= np.linalg.norm(ms, axis=-1, keepdims=True)
    theta = np.arccos(ms[:, 2])
    vis = cam.visible_directions(ms)
    near = np.abs(theta - cam.theta_max) < 1e-9
    assert np.array_equal(vis[~near], (theta < cam.theta_max)[~near])
    # along a meridian the image radius grows strictly up to theta_max (the region is where it is injective)
    t = np.linspace(0.0, cam.theta_max, 3001)[:-1]
    r = cam.project(np.stack([np.sin(t), 0 * t, np.cos(t)], -1))[:, 0] - cam.u0
    assert np.all(np.diff(r) > 0)
    # pixels beyond the image of the region's edge do not image the scene, those inside do; the EUCM
    # with alpha <= 1/2 images its whole region on an unbounded plane (every pixel images the scene)
    te = cam.theta_max - 1e-10
    r_edge = (cam.project([math.sin(te), 0.0, math.cos(te)])[0] - cam.u0) / cam.px
    uv = np.stack([cam.u0 + cam.px * np.array([0.5, 0.999, 1.001, 2.0]) * r_edge, np.full(4, cam.v0)], -1)
    if isinstance(cam, EUCMCamera) and cam.alpha <= 0.5:
        assert r_edge > 1e4
        assert cam.valid_pixels(uv[:2]).all()
    else:
        assert list(cam.valid_pixels(uv)) == [True, True, False, False]


# -- the unified special cases, against cv2.omnidir -------------------------------------------------
@SETTINGS
@given(intrinsics, st.floats(0.0, 0.95), seeds)
def test_eucm_beta_one_is_the_unified_model(intr, alpha, seed):
    cam = EUCMCamera(**intr, alpha=alpha, beta=1.0).validate()
    xi = alpha / (1 - alpha)
    rng = np.random.default_rng(seed)
    X = _points(rng, 40, lambda p: p[2] / np.linalg.norm(p) > 0.05 - min(xi, 1 / xi if xi else 1))
    want = _cv_omnidir(X, intr["px"] / (1 - alpha), intr["u0"], intr["v0"], xi, intr["py"] / (1 - alpha))
    np.testing.assert_allclose(cam.project(X), want, rtol=1e-10, atol=1e-8)
    if xi <= 1:
        uni = UnifiedCamera(intr["px"] / (1 - alpha), intr["py"] / (1 - alpha), intr["u0"], intr["v0"],
                            xi=xi, phi=1 + xi)
        np.testing.assert_allclose(cam.project(X), uni.project(X), rtol=1e-10, atol=1e-8)
        uv = cam.project(X)
        np.testing.assert_allclose(cam.lift(uv), uni.lift(uv), atol=1e-11)


@SETTINGS
@given(intrinsics, st.floats(0.0, 0.95), seeds)
def test_double_sphere_xi_zero_is_the_unified_model(intr, alpha, seed):
    cam = DoubleSphereCamera(**intr, xi=0.0, alpha=alpha).validate()
    xi = alpha / (1 - alpha)
    rng = np.random.default_rng(seed)
    X = _points(rng, 40, lambda p: p[2] / np.linalg.norm(p) > 0.05 - min(xi, 1 / xi if xi else 1))
    want = _cv_omnidir(X, intr["px"] / (1 - alpha), intr["u0"], intr["v0"], xi, intr["py"] / (1 - alpha))
    np.testing.assert_allclose(cam.project(X), want, rtol=1e-10, atol=1e-8)
    eu = EUCMCamera(**intr, alpha=alpha, beta=1.0)
    uv = cam.project(X)
    np.testing.assert_allclose(cam.lift(uv), eu.lift(uv), atol=1e-11)


# -- configuration ----------------------------------------------------------------------------------
@pytest.mark.parametrize("cam", [DoubleSphereCamera(310.0, 300.0, 321.0, 239.0, 800, 600, xi=-0.17, alpha=0.59),
                                 EUCMCamera(310.0, 300.0, 321.0, 239.0, 800, 600, alpha=0.62, beta=1.1)])
def test_config_round_trip_and_interface(cam):
    cfg = cam.to_config()
    assert cfg["model"] in ("double_sphere", "eucm")
    assert camera_from_config(cfg) == cam
    assert isinstance(cam, ContourCamera)
    e = cam.with_errors(px=0.1, py=-0.1, u0=0.2, v0=-0.2)
    assert (e.px, e.py, e.u0, e.v0) == pytest.approx((341.0, 270.0, 385.2, 191.2))
    assert cam.sees(np.array([0.0, 0.0, 1.0])) and not cam.sees(np.array([0.0, 0.0, -1.0]))
    with pytest.raises(AttributeError):
        cam.px = 1.0


@pytest.mark.parametrize("cfg,field", [
    ({"model": "double_sphere", "px": 300, "py": 300, "u0": 320, "v0": 240, "xi": 0.1}, "camera.alpha"),
    ({"model": "double_sphere", "px": 300, "py": 300, "u0": 320, "v0": 240, "alpha": 0.5}, "camera.xi"),
    ({"model": "double_sphere", "px": 300, "py": 300, "u0": 320, "v0": 240, "xi": 1.5, "alpha": 0.5}, "camera.xi"),
    ({"model": "double_sphere", "px": 300, "py": 300, "u0": 320, "v0": 240, "xi": -1.0, "alpha": 0.5}, "camera.xi"),
    ({"model": "double_sphere", "px": 300, "py": 300, "u0": 320, "v0": 240, "xi": 0, "alpha": 1.2}, "camera.alpha"),
    ({"model": "double_sphere", "px": 300, "py": 300, "u0": 320, "v0": 240, "xi": 0, "alpha": "a"}, "camera.alpha"),
    ({"model": "eucm", "px": 300, "py": 300, "u0": 320, "v0": 240, "alpha": 0.5}, "camera.beta"),
    ({"model": "eucm", "px": 300, "py": 300, "u0": 320, "v0": 240, "alpha": 0.5, "beta": 0}, "camera.beta"),
    ({"model": "eucm", "px": 300, "py": 300, "u0": 320, "v0": 240, "alpha": float("nan"), "beta": 1}, "camera.alpha"),
    ({"model": "eucm", "px": 300, "py": 300, "u0": 320, "v0": 240, "alpha": 0.5, "beta": 1, "xi": 0}, "camera.xi"),
    ({"model": "eucm", "px": 1e300, "py": 300, "u0": 320, "v0": 240, "alpha": 0.5, "beta": 1}, "camera.px"),
])
def test_config_errors_name_the_field(cfg, field):
    with pytest.raises(CameraError, match=field.replace(".", r"\.")):
        camera_from_config(cfg)


def test_ray_table_marks_pixels_beyond_the_valid_region():
    cam = DoubleSphereCamera(150.0, 150.0, 320.0, 240.0, 640, 480, xi=-0.2, alpha=0.6)   # r_max = 335 px
    tab = tables(cam)
    v, u = np.mgrid[0:480, 0:640]
    r = np.hypot(u - 320.0, v - 240.0) / 150.0
    r_edge = (cam.project([math.sin(cam.theta_max - 1e-9), 0.0, math.cos(cam.theta_max - 1e-9)])[0] - 320) / 150
    clear = np.abs(r - r_edge) > 1e-6
    assert np.array_equal(tab.valid[clear], (r < r_edge)[clear])
    assert not tab.valid.all() and tab.valid[240, 320]
    assert np.all(np.isfinite(tab.rays))


# -- closed loops -----------------------------------------------------------------------------------
DS = {"model": "double_sphere", "px": 200.0, "py": 200.0, "u0": 320.0, "v0": 240.0, "width": 640,
      "height": 480, "xi": -0.2, "alpha": 0.6}
EUCM = {"model": "eucm", "px": 220.0, "py": 220.0, "u0": 320.0, "v0": 240.0, "width": 640, "height": 480,
        "alpha": 0.6, "beta": 1.1}


@pytest.mark.parametrize("cam", [DS, EUCM])
def test_analytic_loop_converges(cam):
    sc = scenario_from_dict(scenario_dict(camera=cam, start=(0.25, 0.1, 0.3), goal=(0, 0, 0.3), iterations=800))
    res = Simulation(sc).run()
    np.testing.assert_allclose(res.f[0], np.array([0.25, 0.1, 0.3]) / 0.02, rtol=1e-9)   # s = O/R
    assert np.linalg.norm(res.o[-1] - [0, 0, 0.3]) < 1e-6


@pytest.mark.parametrize("cam", [DS, EUCM])
def test_image_loop_follows_the_analytic_loop(cam):
    d = scenario_dict(camera=cam, start=(0.25, 0.1, 0.3), goal=(0, 0, 0.3), iterations=25)
    a = Simulation(scenario_from_dict(d)).run()
    d["images"] = {}
    b = Simulation(scenario_from_dict(d)).run()
    assert b.status == a.status == "max_iterations"
    # measured after 60 steps: 1.5e-4 (double sphere), 1.4e-4 (EUCM) of max|s|
    assert np.max(np.abs(b.f[-1] - a.f[-1])) <= 1e-3 * np.abs(a.f[-1]).max()
    assert np.max(np.abs(b.f[0] - a.f[0])) <= 1e-3 * np.abs(a.f[0]).max()
    # it moves towards s* (to 0.60 of the initial error here)
    assert np.linalg.norm(b.f[-1] - [0, 0, 15]) < 0.65 * np.linalg.norm(b.f[0] - [0, 0, 15])


def test_qp_law_projection_jacobian_is_generic():
    from spherevs.control_qp import point_pixel_interaction
    cam = camera_from_config(EUCM)
    X = np.array([0.1, -0.05, 0.4])
    L = point_pixel_interaction(cam, X)
    h = 1e-6
    for k in range(3):                                    # translation part: d(u, v)/dt = -d(u, v)/dX
        e = np.zeros(3)
        e[k] = h
        fd = -(cam.project(X + e) - cam.project(X - e)) / (2 * h)
        np.testing.assert_allclose(L[:, k], fd, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("cam", [DS, EUCM])
def test_compiled_kernel_runs_these_cameras_as_numpy(cam):
    # the compiled engine runs them with the classes' own equations (tests/test_fast_cameras.py has the
    # batches): one run's summary equals the NumPy path's
    pytest.importorskip("numba")
    from spherevs import fast6
    from spherevs.simulation import RunParams, run_batch
    sc = scenario_from_dict(scenario_dict(camera=cam, iterations=10))
    prm = RunParams.of(sc, 1)
    assert fast6.applies(sc, prm, "summary")
    a, b = run_batch(sc, params=prm, record="summary", compiled=False), run_batch(sc, params=prm, record="summary")
    assert a.status.tolist() == b.status.tolist() and a.iterations.tolist() == b.iterations.tolist()
    np.testing.assert_allclose(b.final_cMo, a.final_cMo, rtol=1e-10, atol=1e-12)
