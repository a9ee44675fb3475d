"""Tests of the six-DOF features (derivations §1, 8, 9, 10): cRo from the image of a marked sphere,
sn = (s, theta u), st = (s* - c*Rc s, theta u) and scc = (r, os, zeta) with their interaction
matrices, checked through the image pipeline (pixel moments -> s, marks -> pixels -> unit sphere),
and the marked targets' validation and visibility.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as hst

from spherevs import measurement, projection
from spherevs.cameras import PerspectiveCamera, UnifiedCamera
from spherevs.features import get_feature_set
from spherevs.features import sixdof as sd
from spherevs.features.sphere import s_from_moments
from spherevs.geometry import exp_so3, make_pose, skew, thetau
from spherevs.simulation import move_camera
from spherevs.targets import CCTarget, SpecialSphere, target_from_config

KINDS = ("special", "cc")
ON_SURFACE = {"special": (True, True), "cc": (True, False)}
XIS = (0.0, 0.5, 1.0)


# ------------------------------------------------------------------------------------------------
# helpers: cameras, random scenes, the image pipeline
# ------------------------------------------------------------------------------------------------
def camera(xi, big=True):
    """A perspective (xi = 0) or unified camera; ``big``: an image large enough for every draw."""
    size = dict(width=4000, height=4000, u0=2013.0, v0=1987.0) if big else dict(u0=320.0, v0=240.0)
    if xi == 0:
        return PerspectiveCamera(px=800.0, py=760.0, **size).validate()
    return UnifiedCamera(px=800.0, py=760.0, xi=xi, phi=xi + 1.2, **size).validate()


def unit(a):
    return a / np.linalg.norm(a, axis=-1, keepdims=True)


def random_rotation(rng):
    q = unit(rng.normal(size=4))
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def tilt(rng, a, angle):
    """``a`` (unit) rotated by ``angle`` about a random axis perpendicular to it."""
    k = unit(np.cross(a, rng.normal(size=3)))
    return exp_so3(angle * k) @ a


def object_frame(marks, R, kind):
    """The fixed object-frame convention of derivations §8.1, in target coordinates (origin = centre O):
    ``r3 = (O - P1)/R``, ``r2 = unit(Phi_r3 (P2 - P1))`` (special) or ``unit(P3 - P1)`` (cc), ``r1 = r2 x r3``."""
    P1, P2 = marks
    r3 = -P1 / R
    a = P2 - P1
    r2 = unit(a - (a @ r3) * r3) if kind == "special" else unit(a)
    return np.stack([np.cross(r2, r3), r2, r3], -1)


def image(cam, cMo, R, marks, kind):
    """What the controller computes from one image: ``s`` from the pixel moments (eqs 20, 13-16)
    and the marks' pixels lifted to the unit sphere; plus the marks' reason codes.
    Batch-first in ``cMo`` ``(..., 4, 4)``."""
    O = cMo[..., :3, 3]
    mp = projection.pixel_moments(O, R, cam)
    mn = projection.moments_to_normalised(mp, cam.ax, cam.ay, cam.u0, cam.v0)
    s = s_from_moments(mn, cam.xi, "lambda_min")
    uv, lost = measurement.image_marks(cam, cMo, R, marks, ON_SURFACE[kind])
    return s, cam.lift(uv), lost


def marks_in_camera(cMo, marks):
    return np.einsum("ij,mj->mi", cMo[:3, :3], marks) + cMo[:3, 3]


def random_scene(rng, cam, kind, hat=0.6, beta_max=None):
    """A random pose cMo (random rotation), a radius R and marks (target frame) on the visible dome
    hat: each mark on the surface at an angle <= ``hat`` x (the limb angle arccos r) from the point
    facing the camera, so that r^2 - sin^2(phi) stays away from 0. All marks are visible."""
    if beta_max is None:
        beta_max = 0.45 if cam.xi == 0 else 1.1
    while True:
        d = rng.uniform(0.25, 2.0)
        r = rng.uniform(0.05, 0.4)
        R = r * d
        os = tilt(rng, np.array([0.0, 0.0, 1.0]), rng.uniform(0, beta_max))
        O = d * os
        cRo = random_rotation(rng)
        limb = np.arccos(r)
        n1 = tilt(rng, -os, rng.uniform(0, hat) * limb)
        P1 = O + R * n1
        if kind == "special":
            n2 = tilt(rng, -os, rng.uniform(0, hat) * limb)
            if np.arccos(np.clip(n1 @ n2, -1, 1)) < 0.15:
                continue
            P2 = O + R * n2
        else:
            t = unit(np.cross(n1, rng.normal(size=3)))
            P2 = P1 + rng.uniform(0.3, 1.5) * R * t
        marks = np.stack([cRo.T @ (P1 - O), cRo.T @ (P2 - O)])
        cMo = make_pose(cRo, O)
        if projection.min_msz_on_contour(O, R) + cam.xi < 0.05:
            continue
        if np.any(unit(np.stack([P1, P2]))[:, 2] + cam.xi < 0.05):
            continue
        _, lost = measurement.image_marks(cam, cMo, R, marks, ON_SURFACE[kind])
        if np.any(lost != 0):
            continue
        return cMo, R, marks


def desired_pose(rng, cam, cMo, R, marks, kind, angle, axis_noise=0.1, shift=0.0):
    """A goal pose cdMo whose camera is rotated from the current one by about ``angle`` rad about
    (nearly) the line of sight, and shifted by about ``shift`` x |O|; all marks visible from it."""
    O = cMo[:3, 3]
    os = unit(O)
    while True:
        E = exp_so3(angle * unit(os + axis_noise * rng.normal(size=3)))     # c*Rc = E
        t = shift * np.linalg.norm(O) * rng.normal(size=3) / np.sqrt(3)
        cdMo = make_pose(E @ cMo[:3, :3], E @ O + t)
        Od = cdMo[:3, 3]
        if np.linalg.norm(Od) < 1.5 * R or projection.min_msz_on_contour(Od, R) + cam.xi < 0.05:
            continue
        _, lost = measurement.image_marks(cam, cdMo, R, marks, ON_SURFACE[kind])
        s, p, _ = image(cam, cdMo, R, marks, kind)
        depth_ok = np.all(sd.mark_depths(s, p[:1] if kind == "cc" else p)[1])
        if np.all(lost == 0) and depth_ok:
            return cdMo


def twists(h):
    return np.concatenate([np.eye(6), -np.eye(6)]) * h


def assert_jacobian_close(FD, L, rtol=1e-6):
    """Row-wise relative comparison (rows of different units: 1/m, rad/m, rad/rad)."""
    assert FD.shape == L.shape
    big = np.max(np.abs(L))
    scale = np.max(np.abs(L), axis=-1, keepdims=True) + 1e-4 * big
    err = np.max(np.abs(FD - L) / scale)
    assert err <= rtol, f"relative error {err:.3g}\nFD=\n{FD}\nL=\n{L}"


def fd_through_images(fset, cam, cMo, cdMo, R, marks, kind, h=1e-5):
    """Interaction matrix at cMo and its central-difference estimate, both from images only."""
    s_d, p_d, _ = image(cam, cdMo, R, marks, kind)
    ref = fset.reference(s_d, None, p_d)
    s, p, lost = image(cam, cMo, R, marks, kind)
    assert np.all(lost == 0)
    f0 = fset.value(s, None, p, ref)
    L = fset.interaction(f0, R, fset.aux(s, p))
    moved = move_camera(np.broadcast_to(cMo, (12, 4, 4)), twists(h), 1.0)
    sm, pm, lost_m = image(cam, moved, R, marks, kind)
    assert np.all(lost_m == 0) and np.all(fset.marks_valid(sm, pm) == -1)
    f = fset.value(sm, None, pm, ref)
    return f0, L, (f[:6] - f[6:]).T / (2 * h)


# ------------------------------------------------------------------------------------------------
# 1. cRo from the image (derivations §8.1-8.2), |P1|/R = K1/r
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("xi", XIS)
def test_cRo_from_marks_recovers_the_object_frame(xi, kind):
    rng = np.random.default_rng(1000 + int(10 * xi) + (0 if kind == "cc" else 1))
    cam = camera(xi)
    n = 60
    scenes = [random_scene(rng, cam, kind) for _ in range(n)]
    cMo = np.stack([c for c, _, _ in scenes])
    R = np.array([r for _, r, _ in scenes])
    marks = np.stack([m for _, _, m in scenes])
    s = np.empty((n, 3))
    p = np.empty((n, 2, 3))
    for i in range(n):
        s[i], p[i], lost = image(cam, cMo[i], R[i], marks[i], kind)
        assert np.all(lost == 0)
    if xi > 0:
        assert np.any(cMo[:, 2, 3] < 0.6 * np.linalg.norm(cMo[:, :3, 3], axis=-1))   # wide angles
    true = np.stack([cMo[i, :3, :3] @ object_frame(marks[i], R[i], kind) for i in range(n)])
    cRo, ok = sd.cRo_from_marks(s, p[:, 0], p[:, 1], kind)         # batch of n
    assert cRo.shape == (n, 3, 3) and ok.shape == (n,) and ok.all()
    np.testing.assert_allclose(cRo, true, rtol=0, atol=1e-10)
    np.testing.assert_allclose(cRo @ np.swapaxes(cRo, -1, -2), np.broadcast_to(np.eye(3), (n, 3, 3)),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(cRo), 1.0, atol=1e-12)
    # the FeatureSet's rotation is the same function
    fset = get_feature_set("sn", kind)
    np.testing.assert_allclose(fset.rotation(s, p), cRo, rtol=0, atol=1e-15)
    # |P1|/R = K1/r (eqs 31-32), and the second mark (on the sphere or on the tangent) over R
    P1_cam = np.stack([marks_in_camera(cMo[i], marks[i]) for i in range(n)])
    depth, valid = sd.mark_depths(s, p[:, 0])
    assert valid.all()
    np.testing.assert_allclose(depth, np.linalg.norm(P1_cam[:, 0], axis=-1) / R, rtol=1e-10)
    P1R, P2R, ok2 = sd.points_over_R(s, p[:, 0], p[:, 1], kind)
    assert ok2.all()
    np.testing.assert_allclose(P1R, P1_cam[:, 0] / R[:, None], rtol=0, atol=1e-10 * np.max(1 / R))
    np.testing.assert_allclose(P2R, P1_cam[:, 1] / R[:, None], rtol=0, atol=1e-10 * np.max(1 / R))
    # depths of both marks at once (..., m, 3)
    d2, v2 = sd.mark_depths(s, p[:, : (2 if kind == "special" else 1)])
    assert d2.shape == (n, 2 if kind == "special" else 1) and v2.all()
    np.testing.assert_allclose(d2[:, 0], depth, rtol=1e-15)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("xi", XIS)
def test_relative_rotation_from_two_images(xi, kind):
    """c*Rc = c*Ro cRo^T from two images equals cdMo_R cMo_R^T, for any relative rotation."""
    rng = np.random.default_rng(2000 + int(10 * xi) + (0 if kind == "cc" else 1))
    cam = camera(xi)
    for angle in (0.0, 0.4, 1.5, 3.0, np.pi - 1e-3):
        cMo, R, marks = random_scene(rng, cam, kind)
        cdMo = desired_pose(rng, cam, cMo, R, marks, kind, angle, axis_noise=0.3, shift=0.05)
        s, p, _ = image(cam, cMo, R, marks, kind)
        s_d, p_d, _ = image(cam, cdMo, R, marks, kind)
        cdRo = sd.cRo_from_marks(s_d, p_d[0], p_d[1], kind)[0]
        cRo = sd.cRo_from_marks(s, p[0], p[1], kind)[0]
        true = cdMo[:3, :3] @ cMo[:3, :3].T
        np.testing.assert_allclose(cdRo @ cRo.T, true, rtol=0, atol=1e-10)
        # and the theta u of the FeatureSet value
        fset = get_feature_set("sn", kind)
        f = fset.value(s, None, p, fset.reference(s_d, None, p_d))
        np.testing.assert_allclose(f[:3], cMo[:3, 3] / R, rtol=1e-10)
        np.testing.assert_allclose(exp_so3(f[3:]), true, atol=1e-10)
        assert abs(np.linalg.norm(f[3:]) - np.linalg.norm(thetau(true))) < 1e-9


def test_printed_eq36_sign_flips_r1_r2():
    """T10: the printed a12 = (K1/r) p1 - (K2/r) p2 gives cRo diag(-1, -1, 1), the corrected one cRo."""
    rng = np.random.default_rng(7)
    cam = camera(0.5)
    cMo, R, marks = random_scene(rng, cam, "special")
    s, p, _ = image(cam, cMo, R, marks, "special")
    cRo = sd.cRo_from_marks(s, p[0], p[1], "special")[0]
    P1, P2, _ = sd.points_over_R(s, p[0], p[1], "special")
    r3 = s - P1
    a = P1 - P2                                                       # the printed sign
    r2 = unit(a - (a @ r3) * r3)
    printed = np.stack([np.cross(r2, r3), r2, r3], -1)
    np.testing.assert_allclose(printed, cRo @ np.diag([-1.0, -1.0, 1.0]), atol=1e-12)
    assert np.max(np.abs(printed - cMo[:3, :3] @ object_frame(marks, R, "special"))) > 0.1


# ------------------------------------------------------------------------------------------------
# 2. Interaction matrices against finite differences through the image pipeline
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("name", ["sn", "st"])
@pytest.mark.parametrize("xi", [0.0, 1.0])
def test_interaction_sn_st_finite_differences(name, kind, xi):
    rng = np.random.default_rng(3000 + 10 * int(xi) + (0 if kind == "cc" else 1) + (0 if name == "sn" else 2))
    cam = camera(xi)
    fset = get_feature_set(name, kind)
    thetas = []
    for angle in (0.05, 0.7, 1.8, 3.0, 3.0):
        cMo, R, marks = random_scene(rng, cam, kind)
        cdMo = desired_pose(rng, cam, cMo, R, marks, kind, angle, axis_noise=0.05, shift=0.03)
        f0, L, FD = fd_through_images(fset, cam, cMo, cdMo, R, marks, kind)
        assert L.shape == (6, 6) and f0.shape == (6,)
        assert_jacobian_close(FD, L, 1e-6)
        thetas.append(np.linalg.norm(f0[3:]))
    assert max(thetas) > 2.9                             # theta of c*Rc near 3 rad covered
    # structure: (27) and (39)
    if name == "sn":
        np.testing.assert_allclose(L[:3, :3], -np.eye(3) / R, rtol=1e-15)
        np.testing.assert_allclose(L[:3, 3:], skew(f0[:3]), rtol=1e-15)
    else:
        np.testing.assert_allclose(L[:3, :3], exp_so3(f0[3:]) / R, rtol=1e-14)
        np.testing.assert_array_equal(L[:3, 3:], 0.0)
    np.testing.assert_array_equal(L[3:, :3], 0.0)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("name", ["sn", "st", "scc"])
def test_six_dof_sets_batch_equals_single(name, kind):
    """value / aux / interaction / marks_valid on a batch of poses (per-pose radii) = one by one."""
    rng = np.random.default_rng(71 + (kind == "cc") + 2 * ("sn", "st", "scc").index(name))
    cam = camera(0.5)
    fset = get_feature_set(name, kind)
    n = 5
    rows = []
    for _ in range(n):
        cMo, R, marks = random_scene(rng, cam, kind)
        cdMo = desired_pose(rng, cam, cMo, R, marks, kind, 1.0, axis_noise=0.3, shift=0.05)
        rows.append((R, image(cam, cMo, R, marks, kind)[:2], image(cam, cdMo, R, marks, kind)[:2]))
    R = np.array([r for r, _, _ in rows])
    s = np.stack([a[0] for _, a, _ in rows])
    p = np.stack([a[1] for _, a, _ in rows])
    s_d = np.stack([b[0] for _, _, b in rows])
    p_d = np.stack([b[1] for _, _, b in rows])
    ref = fset.reference(s_d, None, p_d)
    f = fset.value(s, None, p, ref)
    L = fset.interaction(f, R, fset.aux(s, p))
    assert f.shape == (n, fset.size) and L.shape == (n, fset.size, 6)
    np.testing.assert_array_equal(fset.marks_valid(s, p), -1)
    for i in range(n):
        ref_i = fset.reference(s_d[i], None, p_d[i])
        f_i = fset.value(s[i], None, p[i], ref_i)
        np.testing.assert_allclose(f[i], f_i, rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(L[i], fset.interaction(f_i, R[i], fset.aux(s[i], p[i])), rtol=1e-12,
                                   atol=1e-12)


@pytest.mark.parametrize("kind", KINDS)
def test_st_is_camera_position_in_desired_frame(kind):
    """st = s* - c*Rc s = c*tc / R (derivations §10), and st* = 0."""
    rng = np.random.default_rng(31 + (kind == "cc"))
    cam = camera(0.5)
    cMo, R, marks = random_scene(rng, cam, kind)
    cdMo = desired_pose(rng, cam, cMo, R, marks, kind, 1.0, axis_noise=0.2, shift=0.1)
    fset = get_feature_set("st", kind)
    s_d, p_d, _ = image(cam, cdMo, R, marks, kind)
    ref = fset.reference(s_d, None, p_d)
    s, p, _ = image(cam, cMo, R, marks, kind)
    f = fset.value(s, None, p, ref)
    cdMc = cdMo @ np.linalg.inv(cMo)
    np.testing.assert_allclose(f[:3], cdMc[:3, 3] / R, rtol=0, atol=1e-9 * np.linalg.norm(s))
    np.testing.assert_allclose(fset.value(s_d, None, p_d, ref), 0.0, atol=1e-9)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("xi", [0.0, 0.5])
def test_interaction_scc_finite_differences(kind, xi):
    rng = np.random.default_rng(4000 + int(10 * xi) + (0 if kind == "cc" else 1))
    cam = camera(xi)
    fset = get_feature_set("scc", kind)
    printed_dev = []
    for angle, shift in ((0.0, 0.0), (0.2, 0.02), (0.6, 0.05), (0.6, 0.05), (0.6, 0.1)):
        cMo, R, marks = random_scene(rng, cam, kind)
        if angle == 0:
            cdMo = cMo                                                        # zeta = 0
        else:
            while True:
                cdMo = desired_pose(rng, cam, cMo, R, marks, kind, angle, axis_noise=0.3, shift=shift)
                s_d, p_d, _ = image(cam, cdMo, R, marks, kind)
                s, p, _ = image(cam, cMo, R, marks, kind)
                z = np.linalg.norm(sd.zeta_of(sd.cowan_chang_V(p[0], p[1]), sd.cowan_chang_V(p_d[0], p_d[1])))
                if angle < 0.5 or 0.5 < z < 0.7:
                    break
        f0, L, FD = fd_through_images(fset, cam, cMo, cdMo, R, marks, kind)
        assert L.shape == (7, 6) and f0.shape == (7,)
        assert_jacobian_close(FD, L, 1e-6)
        assert np.linalg.matrix_rank(L) == 6
        # the paper's printed third row: the rate Omega of V V*^T, without J_l^-1(zeta)
        L_printed = L.copy()
        s, p, _ = image(cam, cMo, R, marks, kind)
        L_printed[4:, :3] = sd.omega_translation(*fset.aux(s, p)) / R
        L_printed[4:, 3:] = -np.eye(3)
        zeta = np.linalg.norm(f0[4:])
        dev = np.linalg.norm(FD[4:] - L_printed[4:]) / np.linalg.norm(FD[4:])
        if zeta < 1e-12:
            assert_jacobian_close(FD, L_printed, 1e-6)       # exact at zeta = 0
            np.testing.assert_allclose(L_printed, L, rtol=0, atol=1e-10 * np.max(np.abs(L)))
        elif zeta > 0.5:
            printed_dev.append(dev)
    assert len(printed_dev) == 3
    assert min(printed_dev) > 0.1, printed_dev               # the printed row fails at |zeta| ~ 0.6


def test_scc_printed_row_with_alpha_beta_at_zeta_zero():
    """derivations §9: at zeta = 0 the printed row -(1/(R beta))(alpha v1 v3^T - v2 v3^T + v3 v2^T), -I3 with
    beta = K1/r and alpha = (v2^T os)/sqrt(r^2 - sin^2 phi1) is the zeta rows of the FD matrix."""
    rng = np.random.default_rng(41)
    cam = camera(0.5)
    fset = get_feature_set("scc", "cc")
    for _ in range(3):
        cMo, R, marks = random_scene(rng, cam, "cc")
        f0, L, FD = fd_through_images(fset, cam, cMo, cMo, R, marks, "cc")
        s, p, _ = image(cam, cMo, R, marks, "cc")
        r, os = 1 / np.linalg.norm(s), unit(s)
        V = sd.cowan_chang_V(p[0], p[1])
        v1, v2, v3 = V.T
        cphi = os @ v1
        root = np.sqrt(r * r - (1 - cphi * cphi))
        beta = (cphi - root) / r
        alpha = (v2 @ os) / root
        row = -(np.outer(alpha * v1, v3) - np.outer(v2, v3) + np.outer(v3, v2)) / (R * beta)
        assert_jacobian_close(FD[4:], np.hstack([row, -np.eye(3)]), 1e-6)
        np.testing.assert_allclose(L[4:, :3], row, rtol=0, atol=1e-10 * np.max(np.abs(row)))


# ------------------------------------------------------------------------------------------------
# 3. omega_translation against derivations §9's closed form (CC target)
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("xi", XIS)
def test_omega_translation_cc_closed_form(xi):
    rng = np.random.default_rng(5000 + int(10 * xi))
    cam = camera(xi)
    for _ in range(40):
        cMo, R, marks = random_scene(rng, cam, "cc")
        O = cMo[:3, 3]
        P1, P3 = marks_in_camera(cMo, marks)
        r, os = R / np.linalg.norm(O), unit(O)
        v1 = unit(P1)
        a13 = P3 - P1
        v2 = unit(a13 - (v1 @ a13) * v1)
        v3 = np.cross(v1, v2)
        sin2 = 1 - (os @ v1) ** 2
        alpha_p = -(v2 @ os) / np.sqrt(r * r - sin2)
        # the three expressions of alpha' in derivations §9 agree
        r3 = (O - P1) / R
        assert alpha_p == pytest.approx((v1 @ a13) / np.linalg.norm(a13 - (v1 @ a13) * v1), rel=1e-9, abs=1e-12)
        assert alpha_p == pytest.approx(-(v2 @ r3) / (v1 @ r3), rel=1e-9, abs=1e-12)
        closed = (np.outer(alpha_p * v1, v3) + np.outer(v2, v3) - np.outer(v3, v2)) / np.linalg.norm(P1)
        got = sd.omega_translation(P1, P3)                    # metres in -> 1/m out
        np.testing.assert_allclose(got, closed, rtol=0, atol=1e-10 * np.max(np.abs(closed)))
        # P/R inputs give R Omega_v (the unit of derivations §9's 1/(R beta))
        np.testing.assert_allclose(sd.omega_translation(P1 / R, P3 / R), R * closed, rtol=0,
                                   atol=1e-10 * R * np.max(np.abs(closed)))
        # and from the image alone (through the pipeline)
        s, p, _ = image(cam, cMo, R, marks, "cc")
        P1R, P3R, _ = sd.points_over_R(s, p[0], p[1], "cc")
        np.testing.assert_allclose(sd.omega_translation(P1R, P3R) / R, closed, rtol=0,
                                   atol=1e-9 * np.max(np.abs(closed)))


def test_omega_translation_batch_and_rate_of_V():
    """Batch shape, and d/dt V = [Omega_v v]x V for a pure translation (special sphere: P2 not tangent)."""
    rng = np.random.default_rng(51)
    P1 = rng.normal(size=(4, 3)) + [0, 0, 3]
    P2 = rng.normal(size=(4, 3)) + [0, 0, 3]
    Om = sd.omega_translation(P1, P2)
    assert Om.shape == (4, 3, 3)
    np.testing.assert_allclose(Om[2], sd.omega_translation(P1[2], P2[2]), rtol=1e-14)
    h = 1e-6
    for i in range(4):
        v = rng.normal(size=3)
        Vp = sd.cowan_chang_V(unit(P1[i] - h * v), unit(P2[i] - h * v))
        Vm = sd.cowan_chang_V(unit(P1[i] + h * v), unit(P2[i] + h * v))
        V = sd.cowan_chang_V(unit(P1[i]), unit(P2[i]))
        dV = (Vp - Vm) / (2 * h)
        np.testing.assert_allclose(dV, skew(Om[i] @ v) @ V, atol=1e-8)


# ------------------------------------------------------------------------------------------------
# 4. L_omega and J_l^-1 (eq 28, derivations §8.4 and 9)
# ------------------------------------------------------------------------------------------------
def c_reference(t):
    """(1 - sinc(t)/sinc^2(t/2)) / t^2 = (1 - (t/2) cot(t/2)) / t^2, series for small t."""
    if t < 0.3:
        return 1 / 12 + t**2 / 720 + t**4 / 30240 + t**6 / 1209600 + t**8 / 47900160
    return (1 - t * np.sin(t) / (2 * (1 - np.cos(t)))) / t**2


@pytest.mark.parametrize("theta", [0.0, 1e-9, 1e-6, 5e-5, 9.99e-5, 1.0001e-4, 3e-4, 1e-3, 1e-2, 0.1, 0.5,
                                   1.0, 2.0, 3.0, 3.14, np.pi])
def test_L_omega_and_J_l_inv_closed_form(theta):
    rng = np.random.default_rng(int(1e3 * theta) + 3)
    u = unit(rng.normal(size=3))
    tu = theta * u
    U = skew(u)
    c = c_reference(theta) * theta**2
    Lw = np.eye(3) + 0.5 * theta * U + c * U @ U
    Jl = np.eye(3) - 0.5 * theta * U + c * U @ U
    np.testing.assert_allclose(sd.L_omega(tu), Lw, rtol=0, atol=1e-14)
    np.testing.assert_allclose(sd.J_l_inv(tu), Jl, rtol=0, atol=1e-14)
    np.testing.assert_allclose(sd.L_omega(tu) @ tu, tu, rtol=0, atol=1e-14 * theta)
    np.testing.assert_allclose(sd.J_l_inv(tu) @ tu, tu, rtol=0, atol=1e-14 * theta)
    # J_l^-1(theta u) = L_omega(-theta u)
    np.testing.assert_allclose(sd.J_l_inv(tu), sd.L_omega(-tu), rtol=0, atol=1e-15)


def test_L_omega_batch():
    rng = np.random.default_rng(6)
    tu = rng.normal(size=(2, 5, 3))
    tu[0, 0] = 0.0
    tu[1, 1] *= 1e-6
    L = sd.L_omega(tu)
    assert L.shape == (2, 5, 3, 3)
    for idx in np.ndindex(2, 5):
        np.testing.assert_allclose(L[idx], sd.L_omega(tu[idx]), rtol=0, atol=1e-15)
        np.testing.assert_allclose(L[idx] @ tu[idx], tu[idx], atol=1e-14)
    np.testing.assert_array_equal(L[0, 0], np.eye(3))


FD_SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@FD_SETTINGS
@given(theta=hst.one_of(hst.floats(1e-3, 3.0), hst.just(3.0), hst.just(1e-6)),
       seed=hst.integers(0, 2**32 - 1))
def test_L_omega_finite_differences(theta, seed):
    """d/dt thetau(c*Rc exp([w]x t)) = L_omega w (eq 28, + sign), theta up to 3 rad and near 0."""
    rng = np.random.default_rng(seed)
    tu = theta * unit(rng.normal(size=3))
    w = rng.normal(size=3)
    M = exp_so3(tu)
    h = 1e-6 if theta > 1e-3 else 1e-7
    FD = (thetau(M @ exp_so3(h * w)) - thetau(M @ exp_so3(-h * w))) / (2 * h)
    np.testing.assert_allclose(FD, sd.L_omega(tu) @ w, rtol=0, atol=1e-6 * np.linalg.norm(w))
    # the '-theta/2' variant (= J_l^-1) is wrong here, except at theta ~ 0
    if theta > 0.5:
        assert np.linalg.norm(FD - sd.J_l_inv(tu) @ w) > 1e-3 * np.linalg.norm(w)


@FD_SETTINGS
@given(theta=hst.one_of(hst.floats(1e-3, 3.0), hst.just(3.0), hst.just(1e-6)),
       seed=hst.integers(0, 2**32 - 1))
def test_J_l_inv_finite_differences(theta, seed):
    """d/dt thetau(exp([Omega]x t) M) = J_l^-1(thetau(M)) Omega (left rate, derivations §9)."""
    rng = np.random.default_rng(seed)
    tu = theta * unit(rng.normal(size=3))
    Om = rng.normal(size=3)
    M = exp_so3(tu)
    h = 1e-6 if theta > 1e-3 else 1e-7
    FD = (thetau(exp_so3(h * Om) @ M) - thetau(exp_so3(-h * Om) @ M)) / (2 * h)
    np.testing.assert_allclose(FD, sd.J_l_inv(tu) @ Om, rtol=0, atol=1e-6 * np.linalg.norm(Om))
    # rotating V: zeta of (exp([Omega]x dt) V) V*^T, with zeta_of
    V_star = random_rotation(rng)
    V = M @ V_star
    np.testing.assert_allclose(sd.zeta_of(V, V_star), tu, atol=1e-12)
    FDz = (sd.zeta_of(exp_so3(h * Om) @ V, V_star) - sd.zeta_of(exp_so3(-h * Om) @ V, V_star)) / (2 * h)
    np.testing.assert_allclose(FDz, sd.J_l_inv(tu) @ Om, rtol=0, atol=1e-6 * np.linalg.norm(Om))


def test_L_omega_inverse_rotation_variant():
    """For cRc* (theta' u' = -theta u) the rate is -(I - (theta'/2)[u']x + c [u']x^2) w (T13)."""
    rng = np.random.default_rng(9)
    for theta in (0.3, 1.5, 2.9):
        tu = theta * unit(rng.normal(size=3))
        w = rng.normal(size=3)
        M = exp_so3(tu)
        h = 1e-6
        inv_tu = lambda A: thetau(A.T)                        # noqa: E731
        FD = (inv_tu(M @ exp_so3(h * w)) - inv_tu(M @ exp_so3(-h * w))) / (2 * h)
        np.testing.assert_allclose(FD, -sd.J_l_inv(-tu) @ w, atol=1e-6)


# ------------------------------------------------------------------------------------------------
# 5. Section V-D: the modelling error on R (eq 41) and the pseudo-inverses
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("ratio", [0.3, 0.5, 1.0, 2.0, 5.0])
def test_eq41_eigenvalues_and_matrix(ratio):
    rng = np.random.default_rng(int(10 * ratio))
    for _ in range(5):
        s_star = rng.normal(size=3) + [0, 0, 8]
        R = rng.uniform(0.01, 0.2)
        R_hat = ratio * R
        sn_star = np.concatenate([s_star, np.zeros(3)])
        M = sd.interaction_sn(sn_star, R) @ np.linalg.inv(sd.interaction_sn(sn_star, R_hat))
        expected = np.block([[ratio * np.eye(3), (1 - ratio) * skew(s_star)],
                             [np.zeros((3, 3)), np.eye(3)]])
        np.testing.assert_allclose(M, expected, rtol=0, atol=1e-12 * np.max(np.abs(s_star)))
        ev = np.sort_complex(np.linalg.eigvals(M))
        np.testing.assert_allclose(ev, np.sort_complex(np.array([ratio] * 3 + [1.0] * 3, complex)),
                                   atol=1e-6)        # a defective eigenvalue: the computed ones spread
        np.testing.assert_allclose(np.sort(np.diag(M)), np.sort([ratio] * 3 + [1.0] * 3), rtol=1e-14)
        # closed-form inverse (40)
        sn = np.concatenate([s_star, rng.normal(size=3)])
        inv = np.block([[-R_hat * np.eye(3), R_hat * skew(s_star) @ np.linalg.inv(sd.L_omega(sn[3:]))],
                        [np.zeros((3, 3)), np.linalg.inv(sd.L_omega(sn[3:]))]])
        np.testing.assert_allclose(np.linalg.inv(sd.interaction_sn(sn, R_hat)), inv, atol=1e-10)


@pytest.mark.parametrize("kind", KINDS)
def test_pinv_times(kind):
    rng = np.random.default_rng(61 + (kind == "cc"))
    cam = camera(0.5)
    for _ in range(4):
        cMo, R, marks = random_scene(rng, cam, kind)
        cdMo = desired_pose(rng, cam, cMo, R, marks, kind, 1.2, axis_noise=0.3, shift=0.05)
        s_d, p_d, _ = image(cam, cdMo, R, marks, kind)
        s, p, _ = image(cam, cMo, R, marks, kind)
        R_hat = 1.7 * R
        for name in ("sn", "st", "scc"):
            fset = get_feature_set(name, kind)
            ref = fset.reference(s_d, None, p_d)
            f, f_star = fset.value(s, None, p, ref), fset.value(s_d, None, p_d, ref)
            aux, aux_star = fset.aux(s, p), fset.aux(s_d, p_d)
            e = fset.error(f, f_star)
            assert e.shape == (fset.size,)
            L = fset.interaction(f, R_hat, aux)
            got = fset.pinv_times(f, f_star, e, R_hat, "current", aux, aux_star)
            want = np.linalg.pinv(L) @ e if name == "scc" else np.linalg.solve(L, e)
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-10 * np.linalg.norm(want))
            # the other modes: pseudo-inverse of the chosen estimate
            for mode in ("desired", "mean"):
                Lm = fset.interaction_estimate(f, f_star, R_hat, mode, aux, aux_star)
                want = np.linalg.pinv(Lm) @ e
                got = fset.pinv_times(f, f_star, e, R_hat, mode, aux, aux_star)
                np.testing.assert_allclose(got, want, rtol=0, atol=1e-9 * np.linalg.norm(want))
            # batch of 3 poses (the same one repeated) gives the same answer
            fb = np.broadcast_to(f, (3, fset.size))
            eb = np.broadcast_to(e, (3, fset.size))
            auxb = None if aux is None else tuple(np.broadcast_to(a, (3, 3)) for a in aux)
            gotb = fset.pinv_times(fb, fb, eb, R_hat, "current", auxb, auxb)
            np.testing.assert_allclose(gotb, np.broadcast_to(fset.pinv_times(f, f, e, R_hat, "current", aux, aux),
                                                             (3, 6)), rtol=1e-12, atol=1e-15)


def test_sn_control_closed_form():
    """vc = -lambda Lsn^-1 e with sn* = (s*, 0): w = -lambda thetau, v = lambda R^ ((s - s*) - [s]x thetau)."""
    rng = np.random.default_rng(62)
    fset = get_feature_set("sn", "special")
    for _ in range(5):
        f = np.concatenate([rng.normal(size=3) + [0, 0, 6], rng.normal(size=3)])
        f_star = np.concatenate([rng.normal(size=3) + [0, 0, 6], np.zeros(3)])
        R_hat = 0.05
        e = fset.error(f, f_star)
        vc = -0.5 * fset.pinv_times(f, f_star, e, R_hat)
        np.testing.assert_allclose(vc[3:], -0.5 * f[3:], atol=1e-12)
        np.testing.assert_allclose(vc[:3], 0.5 * R_hat * ((f[:3] - f_star[:3]) - np.cross(f[:3], f[3:])),
                                   atol=1e-12)


# ------------------------------------------------------------------------------------------------
# 6. Validity of the marks near the limb (T12: invalid, never clamped)
# ------------------------------------------------------------------------------------------------
def dome_direction(os, phi, k):
    """Unit direction at angle phi from os, towards k (perpendicular to os)."""
    return np.cos(phi) * os + np.sin(phi) * k


@pytest.mark.parametrize("kind", KINDS)
def test_marks_valid_and_nan_depths_near_the_limb(kind):
    s = np.array([0.3, -0.2, 5.0])
    r, os = 1 / np.linalg.norm(s), unit(s)
    alpha = np.arcsin(r)                                   # the limb: sin^2 phi = r^2
    k1 = unit(np.cross(os, [1.0, 0, 0]))
    k2 = np.cross(os, k1)
    inside = dome_direction(os, 0.5 * alpha, k1)
    inside2 = dome_direction(os, 0.4 * alpha, k2)
    fset = get_feature_set("sn", kind)
    cases = {
        "ok": (inside, inside2, -1),
        "p1 at limb": (dome_direction(os, alpha * (1 + 1e-10), k1), inside2, 0),
        "p1 beyond limb": (dome_direction(os, 1.2 * alpha, k1), inside2, 0),
        "p1 far away": (dome_direction(os, 1.5, k1), inside2, 0),
        "p2 beyond limb": (inside, dome_direction(os, 1.1 * alpha, k2), 1 if kind == "special" else -1),
        "both beyond": (dome_direction(os, 1.1 * alpha, k1), dome_direction(os, 1.3 * alpha, k2), 0),
    }
    marks = np.stack([np.stack(c[:2]) for c in cases.values()])
    want = np.array([c[2] for c in cases.values()])
    got = fset.marks_valid(np.broadcast_to(s, (len(cases), 3)), marks)
    np.testing.assert_array_equal(got, want)
    for p1, p2, idx in cases.values():
        assert fset.marks_valid(s, np.stack([p1, p2])) == idx
    # mark_depths: NaN and invalid where r^2 <= sin^2 phi, finite and valid inside
    d, ok = sd.mark_depths(np.broadcast_to(s, (len(cases), 3)), marks[:, 0])
    bad = want == 0
    assert np.all(np.isnan(d[bad])) and not np.any(ok[bad])
    assert np.all(np.isfinite(d[~bad])) and np.all(ok[~bad])
    # at the limb a clamped root would give |P|/R = cos(alpha)/r (the tangent length): NaN here
    d_limb, ok_limb = sd.mark_depths(s, dome_direction(os, alpha * (1 + 1e-10), k1))
    assert np.isnan(d_limb) and not ok_limb
    # just inside the limb: valid and close to the tangent length sqrt(|s|^2 - 1)
    d_in, ok_in = sd.mark_depths(s, dome_direction(os, alpha * (1 - 1e-9), k1))
    assert ok_in and d_in == pytest.approx(np.sqrt(s @ s - 1), rel=1e-3)
    # invalid marks make cRo invalid and the features NaN (not a clamped, wrong value)
    cRo, okR = sd.cRo_from_marks(s, dome_direction(os, 1.2 * alpha, k1), inside2, kind)
    assert not okR and np.all(np.isnan(cRo))
    f = fset.value(s, None, np.stack([dome_direction(os, 1.2 * alpha, k1), inside2]), np.eye(3))
    assert np.all(np.isfinite(f[:3])) and np.all(np.isnan(f[3:]))


def test_surface_mark_turning_past_the_limb():
    """A surface mark is hidden (code 1) exactly when it stops facing the camera. Its lifted direction
    then still lies inside the dome (a point on the sphere never projects outside it), so the eq-32
    root stays valid but gives the near intersection, not the mark: hiding is mark_visibility's job."""
    cam = camera(0.0)
    R = 0.1
    O = np.array([0.05, -0.02, 0.8])
    os = unit(O)
    k = unit(np.cross(os, [0.0, 1.0, 0.0]))
    limb = np.arccos(R / np.linalg.norm(O))                 # angle of the limb normal from -os
    fset = get_feature_set("sn", "special")
    s = O / R
    for frac, want_code in ((0.3, 0), (0.9, 0), (0.99, 0), (1.01, 1), (1.5, 1), (2.5, 1)):
        n1 = np.cos(frac * limb) * -os + np.sin(frac * limb) * k
        P = np.stack([O + R * n1, O - R * os])
        codes = measurement.mark_visibility(cam, O, R, P, (True, True))
        np.testing.assert_array_equal(codes, [want_code, 0])
        p = cam.lift(cam.project(P))
        depth, ok = sd.mark_depths(s, p)
        assert ok.all() and fset.marks_valid(s, p) == -1
        true = np.linalg.norm(P, axis=-1) / R
        assert depth[1] == pytest.approx(true[1], rel=1e-12)
        if want_code == 0:
            assert depth[0] == pytest.approx(true[0], rel=1e-7)
        else:
            assert depth[0] < true[0] - 1e-3


def test_six_dof_sets_need_a_marked_target():
    for name in ("sn", "st", "scc"):
        with pytest.raises(ValueError, match="control.features"):
            get_feature_set(name, "sphere")
        assert get_feature_set(name, "cc").kind == "cc"
        assert get_feature_set(name, "special").size == (7 if name == "scc" else 6)


# ------------------------------------------------------------------------------------------------
# 7. Target validation and mark visibility
# ------------------------------------------------------------------------------------------------
R0 = 0.1


def special_cfg(P1, P2, radius=R0):
    return {"kind": "special", "radius": radius, "marks": [list(P1), list(P2)]}


def cc_cfg(P1, P3, radius=R0):
    return {"kind": "cc", "radius": radius, "marks": [list(P1), list(P3)]}


def test_targets_defaults_and_valid_marks():
    for kind, cls in (("special", SpecialSphere), ("cc", CCTarget)):
        t = target_from_config({"kind": kind, "radius": 0.02})
        assert isinstance(t, cls) and t.kind == kind and t.marks.shape == (2, 3)
        assert abs(np.linalg.norm(t.marks[0]) - 0.02) < 1e-15
    P2 = R0 * np.array([0, np.sin(1.0), -np.cos(1.0)])
    t = target_from_config(special_cfg([0, 0, -R0], P2))
    np.testing.assert_allclose(t.marks, [[0, 0, -R0], P2])
    # within 1e-6 R of the sphere is accepted
    target_from_config(special_cfg([0, 0, -R0 * (1 + 0.9e-6)], P2))
    z1 = -R0 * (1 - 0.9e-6)
    target_from_config(cc_cfg([0, 0, z1], [0.05, 0.02, z1]))
    assert target_from_config({"kind": "sphere", "radius": 0.02}).marks is None


@pytest.mark.parametrize("cfg, field", [
    (special_cfg([0, 0, -R0 * (1 + 2e-6)], [0, R0, 0]), "P1"),
    (special_cfg([0, 0, -R0], [0, R0 * (1 - 2e-6), 0]), "P2"),
    (special_cfg([0, 0, -0.5 * R0], [0, R0, 0]), "P1"),
    (cc_cfg([0, 0, -R0 * (1 + 2e-6)], [0.05, 0, -R0]), "P1"),
    (cc_cfg([0, 0, -R0], [0.05, 0, -R0 * 0.99]), "P1P3"),
    (cc_cfg([0, 0, -R0], [0.0, 0.0, -2 * R0]), "P1P3"),
    (special_cfg([0, 0, -R0], [0, 0, -R0]), "coincide"),
])
def test_target_errors_name_the_field(cfg, field):
    with pytest.raises(ValueError, match="target.marks") as exc:
        target_from_config(cfg)
    assert field in str(exc.value)


@pytest.mark.parametrize("marks", [
    [[0, 0, -R0]],                                          # one mark
    [[0, 0, -R0], [0, R0, 0], [R0, 0, 0]],                  # three marks
    [[0, 0, -R0, 0], [0, R0, 0, 0]],                        # 4-vectors
    [[0, 0], [0, R0]],                                      # 2-vectors
    [[0, 0, -R0], [0, R0]],                                 # ragged
    [["a", 0, 0], [0, R0, 0]],                              # not numbers
    [[0, 0, float("nan")], [0, R0, 0]],                     # not finite
    [0, 0, -R0],                                            # flat
])
@pytest.mark.parametrize("kind", KINDS)
def test_target_marks_wrong_shape(kind, marks):
    with pytest.raises(ValueError, match="target.marks"):
        target_from_config({"kind": kind, "radius": R0, "marks": marks})


def test_target_marks_on_a_plain_sphere_and_other_fields():
    with pytest.raises(ValueError, match="target.marks.*plain sphere"):
        target_from_config({"kind": "sphere", "radius": R0, "marks": [[0, 0, -R0], [0, R0, 0]]})
    with pytest.raises(ValueError, match="target.kind"):
        target_from_config({"kind": "cube", "radius": R0})
    with pytest.raises(ValueError, match="target.radius"):
        target_from_config({"kind": "cc", "radius": -1.0})
    with pytest.raises(ValueError, match="target.radius"):
        target_from_config({"kind": "special"})
    with pytest.raises(ValueError, match="target.colour"):
        target_from_config({"kind": "cc", "radius": R0, "colour": "red"})


def test_mark_visibility_codes():
    cam = camera(0.0, big=False)                           # 640 x 480, px 800
    R = 0.1
    O = np.array([0.0, 0.0, 1.0])
    near = O - [0, 0, R]                                  # faces the camera
    far = O + [0, 0, R]                                   # far side of the ball
    side = O + R * unit(np.array([1.0, 0.0, -0.3]))       # on the visible dome, off-centre
    back_side = O + R * unit(np.array([1.0, 0.0, 0.3]))   # on the hidden half
    P = np.stack([near, far, side, back_side])
    np.testing.assert_array_equal(measurement.mark_visibility(cam, O, R, P, (True,) * 4), [0, 1, 0, 1])
    # off-surface marks: hidden behind the ball, beside it, in front of it
    behind = O + [0.01, 0.0, 2 * R]                       # the ray from C crosses the ball first
    beside = O + [2 * R, 0.0, 0.5 * R]
    front = near - [0.0, 0.0, 0.2]                         # between the camera and the ball
    tangent_tip = near + [0.5 * R, 0.0, 0.0]               # P3 of a CC target facing the camera
    P = np.stack([behind, beside, front, tangent_tip])
    np.testing.assert_array_equal(measurement.mark_visibility(cam, O, R, P, (False,) * 4), [1, 0, 0, 0])
    # a mark outside the image (sphere to the side: u = 320 + 800 x / z > 640), or behind the camera
    O2 = np.array([0.6, 0.0, 1.0])
    near2 = O2 - R * unit(O2)
    assert cam.project(near2)[0] > cam.width
    np.testing.assert_array_equal(measurement.mark_visibility(cam, O2, R, near2[None], (True,)), [2])
    np.testing.assert_array_equal(
        measurement.mark_visibility(cam, O2, R, (O2 + R * unit(O2))[None], (True,)), [1])   # hidden wins
    np.testing.assert_array_equal(
        measurement.mark_visibility(cam, O, R, np.array([[0.0, 0.0, -0.5]]), (False,)), [2])
    # batch (poses x marks) through image_marks with a target
    t = target_from_config({"kind": "cc", "radius": R})
    cMo = np.stack([make_pose(t=[0, 0, 1.0]), make_pose(exp_so3([np.pi, 0, 0]), [0, 0, 1.0]),
                    make_pose(t=[0.6, 0, 1.0])])
    uv, codes = measurement.image_marks(cam, cMo, R, t.marks, t.on_surface)
    assert uv.shape == (3, 2, 2) and codes.shape == (3, 2)
    np.testing.assert_array_equal(codes, [[0, 0], [1, 1], [2, 2]])
    np.testing.assert_allclose(uv[0, 0], [cam.u0, cam.v0])
