"""Tests of spherevs.cameras: unified / perspective / Kannala-Brandt models against OpenCV, lifting,
configuration validation and calibration errors (derivations §3 and 12.1)."""
from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spherevs.cameras import (CameraError, FisheyeCamera, PerspectiveCamera, UnifiedCamera,
                              camera_from_config)

SETTINGS = settings(max_examples=25, deadline=None)

seeds = st.integers(0, 2**32 - 1)
intrinsics = st.fixed_dictionaries({
    "px": st.floats(50.0, 2000.0), "py": st.floats(50.0, 2000.0),
    "u0": st.floats(-100.0, 900.0), "v0": st.floats(-100.0, 700.0),
})
XIS = [0.0, 0.5, 0.8, 1.0]


def _directions(rng, n, min_z=None, max_angle=None):
    """Random points (not unit) whose directions have msz > min_z / polar angle < max_angle."""
    X = rng.normal(size=(4 * n + 16, 3))
    ms = X / np.linalg.norm(X, axis=-1, keepdims=True)
    keep = np.ones(len(X), bool)
    if min_z is not None:
        keep &= ms[:, 2] > min_z
    if max_angle is not None:
        keep &= np.arccos(np.clip(ms[:, 2], -1, 1)) < max_angle
    X = X[keep][:n] * rng.uniform(0.1, 10.0, size=(min(n, keep.sum()), 1))
    assert len(X) >= n // 2
    return X


def _cv_omnidir(X, cam):
    uv, _ = cv2.omnidir.projectPoints(np.ascontiguousarray(X, np.float64).reshape(-1, 1, 3),
                                      np.zeros(3), np.zeros(3), cam.K.astype(np.float64),
                                      float(cam.xi), np.zeros(4))
    return uv.reshape(-1, 2)


def _cv_fisheye(X, cam):
    K = np.array([[cam.px, 0, cam.u0], [0, cam.py, cam.v0], [0, 0, 1.0]])
    D = np.array([cam.k1, cam.k2, cam.k3, cam.k4], np.float64)
    uv, _ = cv2.fisheye.projectPoints(np.ascontiguousarray(X, np.float64).reshape(-1, 1, 3),
                                      np.zeros(3), np.zeros(3), K, D)
    return uv.reshape(-1, 2)


# --------------------------------------------------------------------------------------------------
# projection against OpenCV
# --------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("xi", XIS)
@SETTINGS
@given(intrinsics, st.floats(0.05, 3.0), seeds)
def test_unified_project_matches_cv2_omnidir(xi, intr, dphi, seed):
    cam = UnifiedCamera(**intr, xi=xi, phi=xi + dphi).validate()
    np.testing.assert_allclose(cam.K, [[intr["px"] * dphi, 0, intr["u0"]],
                                       [0, intr["py"] * dphi, intr["v0"]], [0, 0, 1]], rtol=1e-12)
    rng = np.random.default_rng(seed)
    X = _directions(rng, 60, min_z=0.1 - xi)
    uv = cam.project(X)
    assert uv.shape == X.shape[:-1] + (2,)
    np.testing.assert_allclose(uv, _cv_omnidir(X, cam), atol=1e-9, rtol=0)


@SETTINGS
@given(intrinsics, seeds)
def test_perspective_project_matches_cv2(intr, seed):
    cam = PerspectiveCamera(**intr).validate()
    rng = np.random.default_rng(seed)
    X = _directions(rng, 60, min_z=0.1)
    uv = cam.project(X)
    np.testing.assert_allclose(uv, _cv_omnidir(X, cam), atol=1e-9, rtol=0)
    uv_pin, _ = cv2.projectPoints(X.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, np.zeros(5))
    np.testing.assert_allclose(uv, uv_pin.reshape(-1, 2), atol=1e-9, rtol=0)
    # pinhole formula
    np.testing.assert_allclose(uv[:, 0], intr["u0"] + intr["px"] * X[:, 0] / X[:, 2], atol=1e-9)
    np.testing.assert_allclose(uv[:, 1], intr["v0"] + intr["py"] * X[:, 1] / X[:, 2], atol=1e-9)


fisheye_k = st.tuples(st.floats(-0.05, 0.05), st.floats(-0.005, 0.005),
                      st.floats(-1e-4, 1e-4), st.floats(-1e-4, 1e-4))


@SETTINGS
@given(intrinsics, fisheye_k, seeds)
def test_fisheye_project_matches_cv2_fisheye(intr, ks, seed):
    cam = FisheyeCamera(**intr, k1=ks[0], k2=ks[1], k3=ks[2], k4=ks[3]).validate()
    rng = np.random.default_rng(seed)
    X = _directions(rng, 60, min_z=0.02)                  # OpenCV uses atan(r): z > 0 only
    X[0] = [0.0, 0.0, 2.0]                               # on the optical axis
    np.testing.assert_allclose(cam.project(X), _cv_fisheye(X, cam), atol=1e-9, rtol=0)
    np.testing.assert_allclose(cam.project([0.0, 0.0, 3.0]), [intr["u0"], intr["v0"]], atol=0)


def test_fisheye_project_explicit_formula_beyond_90_degrees():
    cam = FisheyeCamera(px=300.0, py=310.0, u0=320.0, v0=240.0, k1=-0.03, k2=0.002)
    for theta in [0.3, math.pi / 2, 1.9]:
        for ph in [0.0, 1.0, -2.5]:
            X = 2.5 * np.array([math.sin(theta) * math.cos(ph), math.sin(theta) * math.sin(ph),
                                math.cos(theta)])
            td = theta * (1 - 0.03 * theta**2 + 0.002 * theta**4)
            np.testing.assert_allclose(cam.project(X), [320 + 300 * td * math.cos(ph),
                                                        240 + 310 * td * math.sin(ph)], atol=1e-10)


def test_unified_known_values():
    cam = UnifiedCamera(px=400.0, py=300.0, u0=320.0, v0=240.0, xi=1.0, phi=3.0)
    assert cam.ax == pytest.approx(800.0) and cam.ay == pytest.approx(600.0)
    # paracatadioptric: a point on the horizon maps at normalised radius 1
    np.testing.assert_allclose(cam.project_normalised([2.0, 0.0, 0.0]), [1.0, 0.0], atol=1e-16)
    np.testing.assert_allclose(cam.project([0.0, -5.0, 0.0]), [320.0, 240.0 - 600.0], atol=1e-12)
    # a point behind the camera (msz = -0.6) is still imaged for xi = 1
    np.testing.assert_allclose(cam.project_normalised([0.8, 0.0, -0.6]), [2.0, 0.0], atol=1e-15)
    # eq (10) explicitly
    cam = UnifiedCamera(px=400.0, py=300.0, u0=320.0, v0=240.0, xi=0.5, phi=1.5)
    X = np.array([1.0, 2.0, 2.0])          # |X| = 3
    np.testing.assert_allclose(cam.project_normalised(X), [1 / 3 / (2 / 3 + 0.5), 2 / 3 / (2 / 3 + 0.5)],
                               rtol=1e-15)
    np.testing.assert_allclose(cam.normalised_to_pixel(cam.pixel_to_normalised([[10.0, 20.0]])),
                               [[10.0, 20.0]], atol=1e-12)


def test_project_batch_shapes():
    rng = np.random.default_rng(5)
    X = rng.normal(size=(2, 3, 4, 3))
    X[..., 2] = np.abs(X[..., 2]) + 0.5
    for cam in [PerspectiveCamera(500, 500, 320, 240), UnifiedCamera(500, 500, 320, 240, xi=0.8, phi=1.2),
                FisheyeCamera(300, 300, 320, 240, k1=0.01)]:
        uv = cam.project(X)
        assert uv.shape == (2, 3, 4, 2)
        np.testing.assert_allclose(uv[1, 2], cam.project(X[1, 2]), atol=0)
        ms = cam.lift(uv)
        assert ms.shape == (2, 3, 4, 3)
        assert cam.sees(X).shape == (2, 3, 4)


# --------------------------------------------------------------------------------------------------
# lifting
# --------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("xi", XIS)
@SETTINGS
@given(intrinsics, st.floats(0.05, 3.0), seeds)
def test_unified_lift_inverts_project(xi, intr, dphi, seed):
    cam = UnifiedCamera(**intr, xi=xi, phi=xi + dphi)
    rng = np.random.default_rng(seed)
    X = _directions(rng, 80, min_z=0.02 - xi)
    X[0] = [0.0, 0.0, 1.5]
    ms = cam.lift(cam.project(X))
    np.testing.assert_allclose(ms, X / np.linalg.norm(X, axis=-1, keepdims=True), atol=1e-12, rtol=0)
    np.testing.assert_allclose(np.linalg.norm(ms, axis=-1), 1.0, atol=1e-15)
    # and the normalised route
    m = cam.project_normalised(X)
    np.testing.assert_allclose(cam.project_normalised(cam.lift_normalised(m)), m, rtol=1e-12, atol=1e-12)


@SETTINGS
@given(intrinsics, seeds)
def test_perspective_lift_inverts_project(intr, seed):
    cam = PerspectiveCamera(**intr)
    rng = np.random.default_rng(seed)
    X = _directions(rng, 80, min_z=0.05)
    ms = cam.lift(cam.project(X))
    np.testing.assert_allclose(ms, X / np.linalg.norm(X, axis=-1, keepdims=True), atol=1e-12, rtol=0)


@settings(max_examples=40, deadline=None)
@given(intrinsics, fisheye_k, seeds)
def test_fisheye_lift_inverts_project_up_to_100_degrees(intr, ks, seed):
    cam = FisheyeCamera(**intr, k1=ks[0], k2=ks[1], k3=ks[2], k4=ks[3]).validate()
    max_angle = math.radians(100)
    assert cam.theta_max > max_angle               # the k ranges keep theta_d monotonic to 100 deg
    rng = np.random.default_rng(seed)
    X = _directions(rng, 80, max_angle=max_angle)
    X[0] = [0.0, 0.0, 1.0]
    t = max_angle * (1 - 1e-9)
    X[1] = [math.sin(t), 0.0, math.cos(t)]        # on the edge of the tested field
    ms = cam.lift(cam.project(X))
    np.testing.assert_allclose(ms, X / np.linalg.norm(X, axis=-1, keepdims=True), atol=1e-12, rtol=0)


def test_fisheye_lift_includes_rays_behind_the_image_plane():
    cam = FisheyeCamera(px=320.0, py=320.0, u0=320.0, v0=240.0, k1=-0.03, k2=0.002, k3=1e-4, k4=-1e-5)
    th = np.radians(np.linspace(0.0, 100.0, 101))
    ph = np.linspace(-math.pi, math.pi, 101)
    ms = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1)
    assert np.sum(ms[:, 2] < 0) >= 10
    np.testing.assert_allclose(cam.lift(cam.project(3.0 * ms)), ms, atol=1e-12, rtol=0)


def test_fisheye_theta_max_and_field():
    cam = FisheyeCamera(px=300.0, py=300.0, u0=320.0, v0=240.0, k1=-0.2)
    # theta_d = t - 0.2 t^3 stops increasing at t = sqrt(1/0.6)
    assert cam.theta_max == pytest.approx(math.sqrt(1 / 0.6), abs=1e-3)
    assert FisheyeCamera(300, 300, 320, 240).theta_max == pytest.approx(math.pi)
    assert FisheyeCamera(300, 300, 320, 240, max_angle=1.2).theta_max == 1.2
    vis = cam.visible_directions(np.array([[0, 0, 1.0], [1.0, 0, 0.0], [0.0, 1.0, 1.0]]))
    np.testing.assert_array_equal(vis, [True, False, True])
    cam = FisheyeCamera(px=300.0, py=300.0, u0=320.0, v0=240.0, width=640, height=480, max_angle=1.0)
    np.testing.assert_array_equal(cam.sees(np.array([[0, 0, 1.0], [0.1, 0, 1.0], [2.0, 0, 1.0],
                                                     [0.0, 0.0, -1.0]])),
                                  [True, True, False, False])


def test_unified_visibility_helpers():
    cam = UnifiedCamera(px=200.0, py=200.0, u0=320.0, v0=240.0, width=640, height=480, xi=0.5, phi=1.5,
                        dead_zone_radius=10.0)
    ms = np.array([[0, 0, 1.0], [1, 0, -0.4], [1, 0, -1.0], [0, 0, -1.0]])
    np.testing.assert_array_equal(cam.visible_directions(ms), [True, True, False, False])
    np.testing.assert_array_equal(cam.in_image(np.array([[0.0, 0.0], [640, 480], [641, 10], [10, -1e-9],
                                                         [320, 240], [320, 251]])),
                                  [True, True, False, False, False, True])
    np.testing.assert_array_equal(cam.sees(np.array([[0, 0, 1.0], [0.1, 0.0, 1.0], [0.0, 0.3, 1.0],
                                                     [0.0, 0.0, -1.0]])),
                                  [False, True, True, False])


# --------------------------------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------------------------------

BASE = {"px": 800.0, "py": 780.0, "u0": 320.0, "v0": 240.0}


def test_camera_from_config_models():
    cam = camera_from_config(BASE)
    assert isinstance(cam, PerspectiveCamera) and cam.xi == 0.0 and cam.phi == 1.0
    assert (cam.px, cam.py, cam.u0, cam.v0, cam.width, cam.height) == (800, 780, 320, 240, 640, 480)
    cam = camera_from_config({"model": "unified", **BASE, "xi": 0.8, "phi": 1, "width": 1024,
                              "height": 768, "dead_zone_radius": 12})
    assert type(cam) is UnifiedCamera
    assert (cam.xi, cam.phi, cam.width, cam.height, cam.dead_zone_radius) == (0.8, 1.0, 1024, 768, 12.0)
    assert isinstance(cam.phi, float)
    cam = camera_from_config({"model": "fisheye", **BASE, "k1": -0.03, "k2": 0.002, "max_angle": 1.5})
    assert type(cam) is FisheyeCamera
    assert (cam.k1, cam.k2, cam.k3, cam.k4, cam.max_angle) == (-0.03, 0.002, 0.0, 0.0, 1.5)


@pytest.mark.parametrize("cam", [
    PerspectiveCamera(800.0, 780.0, 320.0, 240.0, width=800, height=600),
    UnifiedCamera(500.0, 510.0, 400.0, 300.0, xi=0.9, phi=1.3, dead_zone_radius=5.0),
    UnifiedCamera(500.0, 510.0, 400.0, 300.0, xi=1.0, phi=2.0),
    FisheyeCamera(300.0, 310.0, 320.0, 240.0, k1=-0.03, k2=0.002, k3=1e-4, k4=-1e-5),
    FisheyeCamera(300.0, 310.0, 320.0, 240.0, max_angle=1.4),
])
def test_to_config_round_trip(cam):
    cfg = cam.to_config()
    assert cfg["model"] == cam.model
    assert camera_from_config(cfg) == cam
    if cam.model == "perspective":
        assert "xi" not in cfg and "phi" not in cfg and "dead_zone_radius" not in cfg


@pytest.mark.parametrize("cfg, field", [
    ({**BASE, "px": 0.0}, "camera.px"),
    ({**BASE, "px": -5.0}, "camera.px"),
    ({**BASE, "py": -1.0}, "camera.py"),
    ({"model": "unified", **BASE, "py": 0}, "camera.py"),
    ({"model": "fisheye", **BASE, "px": -300.0}, "camera.px"),
    ({**BASE, "px": float("nan")}, "camera.px"),
    ({**BASE, "u0": float("inf")}, "camera.u0"),
    ({"model": "unified", **BASE, "xi": 1.2}, "camera.xi"),
    ({"model": "unified", **BASE, "xi": -0.1}, "camera.xi"),
    ({"model": "unified", **BASE, "xi": float("nan")}, "camera.xi"),
    ({"model": "unified", **BASE, "xi": 0.8, "phi": 0.8}, "camera.phi"),
    ({"model": "unified", **BASE, "dead_zone_radius": -1.0}, "camera.dead_zone_radius"),
    ({"model": "orthographic", **BASE}, "camera.model"),
    ({"model": "Fisheye", **BASE}, "camera.model"),
    ({"py": 1.0, "u0": 1.0, "v0": 1.0}, "camera.px"),
    ({"model": "unified", "px": 1.0, "py": 1.0, "u0": 1.0}, "camera.v0"),
    ({"model": "fisheye", "px": 1.0, "u0": 1.0, "v0": 1.0}, "camera.py"),
    ({**BASE, "xi": 0.5}, "camera.xi"),                       # perspective has no xi
    ({**BASE, "focal": 1.0}, "camera.focal"),
    ({"model": "fisheye", **BASE, "xi": 0.5}, "camera.xi"),
    ({**BASE, "width": 640.5}, "camera.width"),
    ({**BASE, "height": True}, "camera.height"),
    ({**BASE, "width": 0}, "camera.width"),
    ({**BASE, "height": -480}, "camera.height"),
    ({**BASE, "px": "800"}, "camera.px"),
    ({**BASE, "v0": None}, "camera.v0"),
    ({**BASE, "u0": True}, "camera.u0"),
    ({"model": "fisheye", **BASE, "k1": float("nan")}, "camera.k1"),
    ({"model": "fisheye", **BASE, "k3": "x"}, "camera.k3"),
    ({"model": "fisheye", **BASE, "max_angle": 0.0}, "camera.max_angle"),
    ({"model": "fisheye", **BASE, "max_angle": 3.5}, "camera.max_angle"),
    ({"model": "fisheye", **BASE, "k1": -100.0}, "camera.k1"),    # theta_d not increasing
])
def test_camera_from_config_errors_name_the_field(cfg, field):
    with pytest.raises(CameraError) as exc:
        camera_from_config(cfg)
    assert field in str(exc.value)
    assert isinstance(exc.value, ValueError)


def test_camera_from_config_does_not_mutate_input():
    cfg = {"model": "unified", **BASE, "xi": 0.5, "phi": 1.5}
    before = dict(cfg)
    camera_from_config(cfg)
    assert cfg == before


def test_validate_non_strict_allows_negative_focal():
    cam = UnifiedCamera(px=-800.0, py=780.0, u0=320.0, v0=240.0)
    assert cam.validate(strict=False) is cam
    with pytest.raises(CameraError, match="camera.px"):
        cam.validate()
    with pytest.raises(CameraError, match="camera"):
        PerspectiveCamera(800.0, 800.0, 320.0, 240.0, xi=0.5, phi=1.5).validate()


# --------------------------------------------------------------------------------------------------
# calibration errors
# --------------------------------------------------------------------------------------------------

def test_with_errors_unified():
    cam = UnifiedCamera(px=500.0, py=400.0, u0=320.0, v0=240.0, width=800, height=600, xi=0.8, phi=1.4,
                        dead_zone_radius=7.0)
    e = cam.with_errors(px=0.1, py=-0.2, u0=0.05, v0=-0.5, xi=0.1)
    assert type(e) is UnifiedCamera
    assert e.px == pytest.approx(550.0) and e.py == pytest.approx(320.0)
    assert e.u0 == pytest.approx(336.0) and e.v0 == pytest.approx(120.0)
    assert e.xi == pytest.approx(0.88)
    assert (e.phi, e.width, e.height, e.dead_zone_radius) == (1.4, 800, 600, 7.0)
    assert cam.px == 500.0                      # frozen original unchanged
    assert cam.with_errors() == cam
    # xi is clipped to the model's range
    assert cam.with_errors(xi=0.5).xi == 1.0
    assert cam.with_errors(xi=-0.5).xi == pytest.approx(0.4)
    # the erroneous camera projects with its own intrinsics
    X = np.array([0.1, -0.2, 1.0])
    np.testing.assert_allclose(e.project(X), _cv_omnidir(X[None], e)[0], atol=1e-9)


def test_with_errors_perspective_and_fisheye():
    cam = PerspectiveCamera(800.0, 780.0, 320.0, 240.0)
    e = cam.with_errors(px=0.1, v0=0.2)
    assert type(e) is PerspectiveCamera
    assert (e.px, e.py, e.u0, e.v0, e.xi, e.phi) == (pytest.approx(880.0), 780.0, 320.0,
                                                      pytest.approx(288.0), 0.0, 1.0)
    e.validate()
    with pytest.raises(CameraError, match="calibration_error.xi"):
        cam.with_errors(xi=0.1)
    fe = FisheyeCamera(300.0, 310.0, 320.0, 240.0, k1=-0.03, max_angle=1.5)
    e = fe.with_errors(px=-0.1, py=0.1, u0=0.01, v0=-0.01)
    assert type(e) is FisheyeCamera
    assert (e.px, e.py, e.u0, e.v0) == (pytest.approx(270.0), pytest.approx(341.0),
                                        pytest.approx(323.2), pytest.approx(237.6))
    assert (e.k1, e.max_angle) == (-0.03, 1.5)
    with pytest.raises(CameraError, match="calibration_error.xi"):
        fe.with_errors(xi=0.1)


def test_cameras_are_frozen():
    cam = PerspectiveCamera(800.0, 780.0, 320.0, 240.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cam.px = 1.0


@pytest.mark.parametrize("ks,match", [({"k1": 1e308}, "overflows"), ({"k1": -1e308}, "overflows|not increasing"),
                                      ({"k2": 1e305}, "overflows"),
                                      ({"k1": -50.0}, "not increasing")])
def test_fisheye_overflowing_or_folding_lens_is_refused(ks, match):
    cfg = {"model": "fisheye", "px": 300.0, "py": 300.0, "u0": 320.0, "v0": 240.0, **ks}
    with pytest.raises(CameraError, match=match):
        camera_from_config(cfg)


def test_huge_focal_or_principal_point_is_refused():
    for f in ("px", "u0"):
        cfg = {"model": "perspective", "px": 800.0, "py": 800.0, "u0": 320.0, "v0": 240.0, f: 1e300}
        with pytest.raises(CameraError, match=f"camera.{f}"):
            camera_from_config(cfg)


def test_rational_distortion_matches_cv2_and_lifts():
    D = np.array([2.1, 0.35, 1e-3, -2e-3, 0.01, 2.4, 0.9, 0.05])
    cam = PerspectiveCamera(420.0, 418.0, 322.5, 241.5, k1=D[0], k2=D[1], p1=D[2], p2=D[3], k3=D[4], k4=D[5],
                            k5=D[6], k6=D[7]).validate()
    rng = np.random.default_rng(5)
    X = _directions(rng, 60, min_z=0.6)
    K = np.array([[420.0, 0, 322.5], [0, 418.0, 241.5], [0, 0, 1]])
    uv, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), K, D)
    np.testing.assert_allclose(cam.project(X), uv[:, 0], atol=1e-8)
    np.testing.assert_allclose(cam.lift(uv[:, 0]), X / np.linalg.norm(X, axis=1, keepdims=True), atol=1e-10)
    assert camera_from_config(cam.to_config()) == cam
    with pytest.raises(CameraError, match="folds back"):
        dataclasses.replace(cam, k1=-3.0, k4=0.0).validate()


@pytest.mark.parametrize("model", ["distorted", "fisheye"])
def test_newton_lifts_iterate_each_point_on_its_own(model):
    # undistort and the fisheye lift stop per point (the compiled engine lifts one point at a time
    # with the same functions): a batch gives each point's own result, to the bit
    cam = (UnifiedCamera(300.0, 300.0, 320.0, 240.0, xi=0.8, phi=1.6, k1=-0.05, k2=0.01, p1=1e-3, p2=-6e-4)
           if model == "distorted" else FisheyeCamera(250.0, 250.0, 320.0, 240.0, k1=0.05, k2=-0.01).validate())
    rng = np.random.default_rng(4)
    uv = np.stack([rng.uniform(0, 640, 300), rng.uniform(0, 480, 300)], 1)
    uv[:5] = cam.u0, cam.v0                       # (the centre: converged at once)
    batch = cam.lift(uv)
    np.testing.assert_array_equal(batch, np.stack([cam.lift(p) for p in uv]))
    np.testing.assert_allclose(cam.project(batch), uv, atol=1e-9)
