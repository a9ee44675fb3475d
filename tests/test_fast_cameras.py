"""Every camera model on the compiled engine (spherevs.fast6): distorted unified, fisheye, double
sphere and EUCM cameras give the NumPy path's summaries and traces.

The kernel projects and lifts each point with the same functions the camera classes call
(``cameras.unified_image`` / ``unified_lift`` with ``rt_distort`` / ``rt_undistort``, ``fisheye_*``,
``ds_*``, ``eucm_*``), Newton loops included: per point they are checked bit for bit against the
classes. The loops then agree to the rounding of the plane fit of the contour route (LAPACK's
eigenvector there, Jacobi rotations here), which ``s = n / sqrt(1 - d^2)`` amplifies by ``|s|^2``.
The independent references of the models themselves (OpenCV's ``cv2.omnidir`` / ``cv2.fisheye``,
the papers' closed forms) are in ``test_cameras.py`` and ``test_cameras_ds_eucm.py``.
"""
import dataclasses

import numpy as np
import pytest
from helpers import scenario_dict

from spherevs.cameras import UnifiedCamera, camera_from_config
from spherevs.geometry import exp_so3, make_pose
from spherevs.scenario import scenario_from_dict
from spherevs.simulation import RunParams, run_batch

pytest.importorskip("numba")

BASE = {"px": 300.0, "py": 300.0, "u0": 320.0, "v0": 240.0, "width": 640, "height": 480}
DISTORTED = dict(BASE, xi=0.8, phi=1.6, k1=-0.05, k2=0.01, p1=1e-3, p2=-6e-4, k3=-0.001)
CAMERAS = {
    "distorted": DISTORTED,
    "distorted_perspective": dict(BASE, k1=-0.2, k2=0.05, p1=5e-4, p2=1e-3, k4=0.01),
    "fisheye": dict(BASE, model="fisheye", px=250.0, py=250.0, k1=0.05, k2=-0.01, max_angle=0.9),
    "double_sphere": dict(BASE, model="double_sphere", px=200.0, py=200.0, xi=-0.2, alpha=0.6),
    "eucm": dict(BASE, model="eucm", px=250.0, py=250.0, alpha=0.6, beta=1.1),
}


def _camera(name):
    cfg = dict(CAMERAS[name])
    if name.startswith("distorted"):          # (a scenario file refuses them: the simulator's image has none)
        cfg.pop("model", None)
        return UnifiedCamera(**cfg).validate()
    return camera_from_config(cfg)


def _case(name, features, kind="cc", N=30, seed=3, spread=0.3, xy=0.06, **control):
    d = scenario_dict(features=features, goal=(0.0, 0.0, 0.35), iterations=200, stop_relative=1e-4, **control)
    if features != "s":
        d["target"] = {"kind": kind, "radius": 0.02}
    d["calibration_error"] = {"px": 0.1, "v0": -0.05}
    sc = scenario_from_dict(d)
    cam = _camera(name)
    sc = dataclasses.replace(sc, camera=cam)
    rng = np.random.default_rng(seed)
    starts = make_pose(exp_so3(rng.normal(size=(N, 3)) * spread),
                       np.stack([rng.uniform(-xy, xy, N), rng.uniform(-xy, xy, N), rng.uniform(0.25, 0.6, N)], 1))
    hat = sc.camera_hat
    hat = dataclasses.replace(hat, px=(hat.px * (1 + rng.uniform(-0.2, 0.2, N)))[:, None])
    prm = RunParams(0.02 * np.exp(rng.uniform(-0.7, 0.7, N)), rng.uniform(0.3, 0.9, N), hat)
    return sc, starts, prm


def _assert_same(a, b, tol, first=None):
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.iterations, b.iterations)
    assert a.reason == b.reason
    np.testing.assert_allclose(b.initial_error_norm, a.initial_error_norm, rtol=first or tol, equal_nan=True)
    np.testing.assert_allclose(b.final_error_norm, a.final_error_norm, rtol=tol,
                               atol=tol * np.nanmax(a.initial_error_norm), equal_nan=True)
    for k in ("path_length", "final_cMo"):
        x, y = getattr(a, k), getattr(b, k)
        np.testing.assert_allclose(y, x, rtol=tol, atol=tol * np.nanmax(np.abs(x)), equal_nan=True, err_msg=k)
    if a.f is not None:
        np.testing.assert_array_equal(b.valid, a.valid)
        for k in ("f", "e", "v", "cMo", "centre"):
            x, y = getattr(a, k), getattr(b, k)
            np.testing.assert_array_equal(np.isnan(y), np.isnan(x), err_msg=k)
            np.testing.assert_allclose(y, x, rtol=tol, atol=tol * np.nanmax(np.abs(x)), equal_nan=True, err_msg=k)


# -- per point: the kernel's dispatch is the classes' equations, bit for bit ---------------------------
@pytest.mark.parametrize("name", list(CAMERAS))
def test_compiled_projection_and_lift_are_the_classes(name):
    from spherevs import fast
    cam = _camera(name)
    fast._get()
    image, lift = fast.python_callable(fast._cam_image), fast.python_callable(fast._cam_lift)
    camv = fast.camera_vector(cam)
    rng = np.random.default_rng(2)
    X = np.stack([rng.uniform(-1, 1, 500), rng.uniform(-1, 1, 500), rng.uniform(-0.3, 1, 500)], 1)
    got = np.array([image(camv, *x) for x in X])
    np.testing.assert_array_equal(got[:, :2], cam.project(X))
    np.testing.assert_array_equal(got[:, 2] != 0, cam.visible_directions(X))
    uv = np.stack([rng.uniform(0, 640, 500), rng.uniform(0, 480, 500)], 1)
    np.testing.assert_array_equal(np.array([lift(camv, *p) for p in uv]), cam.lift(uv))


# -- visibility of the sphere and of the marks --------------------------------------------------------
@pytest.mark.parametrize("name", ["fisheye", "double_sphere", "eucm"])
def test_compiled_contour_camera_visibility_equals_measurement(name):
    from spherevs import fast
    from spherevs.measurement import visibility
    cam = _camera(name)
    fast._get()
    camv, csd = fast.camera_args(cam)
    vis = fast.python_callable(fast._contour_visibility)
    rng = np.random.default_rng(3)
    n, R = 2000, 0.02
    O = np.stack([rng.uniform(-0.5, 0.5, n), rng.uniform(-0.4, 0.4, n), rng.uniform(-0.1, 0.5, n)], 1)
    want = visibility(cam, O, R)
    F = np.zeros(10)
    got = np.array([vis(*o, np.sqrt((o[0] * o[0] + o[2] * o[2]) + o[1] * o[1]), R, camv, csd, F) for o in O])
    assert ({0, 5} if name == "fisheye" else {0, 3, 5}) <= set(want.tolist())   # (its field ends first)
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("name", list(CAMERAS))
def test_compiled_mark_visibility_equals_measurement(name):
    from helpers import mark_codes
    want, got, uv, uv_numpy = mark_codes(_camera(name), half=(0.4, 0.3), n=2000)
    assert set(want.tolist()) == {0, 1, 2}
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(uv, uv_numpy)


# -- whole loops: compiled=False against the compiled engine ------------------------------------------
@pytest.mark.parametrize("features,route,record,noise", [
    ("s", "moments", "summary", False),
    ("s", "contour", "trace", False),
    ("sn", "moments", "trace", False),
    ("sn", "contour", "summary", False),
    ("sn", "moments", "trace", True),
    ("s", "moments", "trace", True),
])
def test_distorted_unified_equals_numpy(features, route, record, noise):
    # the NumPy path's moments are the analytic conic of eq (12) (the simulator's image has no
    # distortion); the contour, the noisy contour and the marks are projected with it, and the
    # estimated camera undistorts them (the same Newton loop in both engines)
    from spherevs import fast6
    # (wide starts lose marks; with noise narrow ones)
    sc, starts, prm = _case("distorted", features, route=route, **({} if features == "s" or noise else
                                                                    {"spread": 0.5, "xy": 0.15}))
    if noise:
        prm.noise_px, prm.seed = np.random.default_rng(1).uniform(0.05, 0.5, 30), 5
    assert fast6.applies(sc, prm, record)
    a = run_batch(sc, starts, prm, record=record, compiled=False)
    b = run_batch(sc, starts, prm, record=record)
    assert len(set(a.status.tolist())) >= 2 or features == "s" or noise
    contour = route == "contour" or noise
    three = features == "s"
    # moments: 3-DOF 1e-12, six-DOF 1e-10 (LAPACK's solves); contour / noise: the plane fit's rounding.
    # Six-DOF with noise: the first step to 1e-13, then 200 noisy steps carry the solves' rounding
    # (1e-16 on the twist at step 0, 1e-10 from step 1) to 3e-8 on |e|, as for the same runs with
    # an undistorted camera (measured 3.0e-8 there, 3.6e-8 here): 1e-7
    tol = 1e-7 if noise and not three else (1e-10 if (contour or not three) else 1e-12)
    _assert_same(a, b, tol, first=1e-11 if contour and three else None)
    if record == "trace":
        np.testing.assert_allclose(b.f[0], a.f[0], rtol=1e-11 if contour else 1e-13, atol=1e-13)
    if features == "sn" and not noise:
        assert any("mark" in r for r in a.reason)


@pytest.mark.parametrize("name", ["fisheye", "double_sphere", "eucm", "distorted_perspective"])
@pytest.mark.parametrize("features,record,noise", [("s", "trace", False), ("sn", "summary", False),
                                                   ("sn", "trace", True)])
def test_contour_cameras_equal_numpy(name, features, record, noise):
    from spherevs import fast6
    sc, starts, prm = _case(name, features, route="contour", N=30, spread=0.5, xy=0.45 if features == "sn" else 0.12)
    if noise:
        prm.noise_px, prm.seed = np.random.default_rng(1).uniform(0.05, 0.5, 30), 7
    assert fast6.applies(sc, prm, record)
    a = run_batch(sc, starts, prm, record=record, compiled=False)
    b = run_batch(sc, starts, prm, record=record)
    assert len(set(a.status.tolist())) >= 2
    _assert_same(a, b, 1e-10, first=1e-11)
    if features == "sn":
        assert any(r.startswith("mark") for r in a.reason)
        assert name != "fisheye" or any(r.startswith("sphere outside_field") for r in a.reason)


@pytest.mark.parametrize("name", list(CAMERAS))
def test_qp_law_on_every_camera_equals_numpy(name):
    # the QP rows with the estimated camera's own projection (the contour cameras' pixel interaction by
    # its central differences, as control_qp): margins wide enough that the QP is solved on many steps
    from helpers import constrained_share

    from spherevs import fastqp
    contour = not name.startswith("distorted")
    sc, starts, prm = _case(name, "sn", N=12, spread=0.3, xy=0.05, law="qp", margin_px=225.0, mark_margin_deg=30.0,
                            route="contour" if contour else "moments")
    assert fastqp.applies(sc, prm, "trace")
    a, share = constrained_share(sc, starts, prm)
    assert share > 0.03, share                 # (4.5 % of the steps for the distorted camera, 47 % for fisheye)
    b = run_batch(sc, starts, prm, record="trace")
    # measured: the distorted cameras' twists to 2.4e-12; the contour cameras' to 7.7e-8 (already at
    # the first step): the central differences (steps 1e-7 |X|) divide the projections' last-bit
    # differences (libm's atan / pow against NumPy's), and relaxed steps (the elastic (Q2), penalty 1e6)
    # amplify that, as in test_fastqp
    _assert_same(a, b, 5e-7 if contour else 1e-9)


@pytest.mark.parametrize("name", list(CAMERAS))
def test_3dof_qp_law_on_every_camera_equals_numpy(name):
    # sr (rank-3 L^ with a weak third direction) under the QP law, twist bounds set; tolerances as above
    from helpers import constrained_share

    from spherevs import fastqp
    contour = not name.startswith("distorted")
    sc, starts, prm = _case(name, "sr", N=12, spread=0.3, xy=0.05, law="qp", margin_px=225.0,
                            route="contour" if contour else "moments", max_linear_velocity=0.5,
                            max_angular_velocity=1.0)
    assert fastqp.applies(sc, prm, "trace")
    a, share = constrained_share(sc, starts, prm)
    assert name == "distorted" or share > 0.2, share    # (none for the distorted unified camera: 0 %)
    _assert_same(a, run_batch(sc, starts, prm, record="trace"), 5e-7 if contour else 1e-9)


def test_field_loss_is_the_numpy_reason():
    # a fisheye whose lens images 0.9 rad: the sphere leaves the field (code 5) before the image
    sc, starts, prm = _case("fisheye", "s", route="contour", N=40, spread=0.1, xy=0.3)
    a = run_batch(sc, starts, prm, record="summary", compiled=False)
    b = run_batch(sc, starts, prm, record="summary")
    assert any(r.startswith("sphere outside_field") for r in a.reason), set(a.reason)
    _assert_same(a, b, 1e-10, first=1e-11)
