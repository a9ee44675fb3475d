"""Central camera models, batch-first: perspective, unified (xi, phi), Kannala-Brandt fisheye, double
sphere and extended unified.

Each camera maps a 3-D direction (any non-zero point, camera frame, metres) to pixels, and lifts
pixels back to the unit sphere. Pixel coordinates are OpenCV's: u the column, v the row, pixel
centres at integer coordinates.

Unified model (derivations §3): ``ms = X/|X|``, ``m = (msx, msy)/(msz + xi)`` (eq 10),
``u = u0 + px (phi - xi) mx``, ``v = v0 + py (phi - xi) my`` (inverse of eq 20). ``xi = 0, phi = 1``
is the perspective camera, ``xi = 1`` the paracatadioptric one. It equals OpenCV's
``cv2.omnidir`` model with focal lengths ``px (phi - xi)``, ``py (phi - xi)``. Optional radial-tangential
distortion (OpenCV's ``k1, k2, p1, p2, k3`` and rational ``k4, k5, k6``; all 0 by default, which is the
undistorted model above) acts
on ``m`` between eq (10) and eq (20), as in ``cv2.omnidir`` (``k1, k2, p1, p2``) and OpenCV's pinhole
model (``k1, k2, p1, p2, k3``). With distortion the image of a sphere is no longer a conic: only the
contour (plane-fit) route applies, and ``lift`` undistorts iteratively.

Fisheye (derivations §12.1): OpenCV's ``cv2.fisheye`` (Kannala-Brandt)
``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)``, ``u = u0 + px theta_d cos(ph)``.

Double sphere (Usenko, Demmel, Cremers 2018, parameters ``xi, alpha``) and extended unified (Khomutenko,
Garcia, Martinet 2016, parameters ``alpha, beta``): closed-form projection and lift, each with the
papers' validity region (a cone of half-angle ``theta_max`` about the optical axis). The image of a
sphere through the fisheye, the double sphere and the extended unified cameras is not a conic: they
are :class:`ContourCamera` s, measured by lifting the image contour and fitting its plane
(derivations §12.2).

Each model's projection and lift is written once, as plain elementwise functions of coordinates and
parameters (:data:`EQUATIONS`: ``unified_image``, ``unified_lift``, ``rt_distort``, ``rt_undistort``,
``fisheye_image``, ``fisheye_lift``, ``ds_*``, ``eucm_*``): the classes call them on arrays and the
compiled engine (``spherevs.fast``) calls the same functions per point, compiled by numba. Their
Newton loops (``rt_undistort``, ``fisheye_lift``) stop each point on its own step, so that a batch
and a single point give the same bits.
"""
from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["UnifiedCamera", "PerspectiveCamera", "FisheyeCamera", "DoubleSphereCamera", "EUCMCamera",
           "ContourCamera", "camera_from_config", "CameraError"]


# -- the equations, one description each ---------------------------------------------------------------
# Plain elementwise arithmetic: the classes below call them on arrays (broadcasting), and the compiled
# engine (spherevs.fast) registers them with numba (register_jitable) and calls them per point, so that
# NumPy and the compiled loop run the same operations in the same order (the Newton loops included:
# each point iterates until its own step is negligible, in both). Branches are written with
# :func:`_where` and :func:`_any`, which fast.py overloads for scalars.

def _where(c, a, b):
    """``np.where(c, a, b)`` (for scalars, compiled: ``a if c else b``)."""
    return np.where(c, a, b)


def _any(c):
    """``np.any(c)`` (for a scalar, compiled: ``c``)."""
    return np.any(c)


def unit_direction(x, y, z):
    """``X / |X|`` (the norm summed as ``np.linalg.norm``: ``(x^2 + y^2) + z^2``)."""
    n = np.sqrt((x * x + y * y) + z * z)
    return x / n, y / n, z / n


def rt_radial(r2, k1, k2, k3, k4, k5, k6):
    """``(R, dR/dr2)`` of OpenCV's rational radial factor ``R = (1 + k1 r2 + k2 r2^2 + k3 r2^3) /
    (1 + k4 r2 + k5 r2^2 + k6 r2^3)``."""
    num = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    den = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
    dnum = k1 + r2 * (2 * k2 + 3 * k3 * r2)
    dden = k4 + r2 * (2 * k5 + 3 * k6 * r2)
    return num / den, (dnum * den - num * dden) / (den * den)


def rt_distort(x, y, k1, k2, p1, p2, k3, k4, k5, k6):
    """Radial-tangential distortion of a normalised point (OpenCV's model, :class:`UnifiedCamera`)."""
    r2 = x * x + y * y
    radial = rt_radial(r2, k1, k2, k3, k4, k5, k6)[0]
    xy = x * y
    return (x * radial + 2 * p1 * xy + p2 * (r2 + 2 * x * x),
            y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * xy)


def rt_undistort(xd, yd, k1, k2, p1, p2, k3, k4, k5, k6, iterations=50):
    """Inverse of :func:`rt_distort` by Newton's method on its 2x2 Jacobian, from ``(xd, yd)``; each
    point stops once its step is below ``1e-15 (1 + |m|)`` in both coordinates."""
    x, y = xd, yd
    active = x == x                                   # (all True, NaN points aside)
    for _ in range(iterations):
        r2 = x * x + y * y
        radial, drad = rt_radial(r2, k1, k2, k3, k4, k5, k6)       # R and dR / d r2
        dx, dy = rt_distort(x, y, k1, k2, p1, p2, k3, k4, k5, k6)
        rx, ry = dx - xd, dy - yd
        a = radial + 2 * x * x * drad + 2 * p1 * y + 6 * p2 * x       # d xd / dx
        b = 2 * x * y * drad + 2 * p1 * x + 2 * p2 * y                # d xd / dy = d yd / dx
        d = radial + 2 * y * y * drad + 6 * p1 * y + 2 * p2 * x       # d yd / dy
        det = a * d - b * b
        sx, sy = (d * rx - b * ry) / det, (a * ry - b * rx) / det
        x = _where(active, x - sx, x)
        y = _where(active, y - sy, y)
        active = active & ((np.abs(sx) > 1e-15 * (1 + np.abs(x))) | (np.abs(sy) > 1e-15 * (1 + np.abs(y))))
        if not _any(active):
            break
    return x, y


def unified_image(x, y, z, xi, ax, ay, u0, v0, distorted, k1, k2, p1, p2, k3, k4, k5, k6):
    """Pixel ``(u, v)`` of the point ``(x, y, z)`` (camera frame) by the unified model, and whether its
    direction is imaged at all (``msz + xi > 0``): ``ms = X/|X|``, ``m = (msx, msy)/(msz + xi)`` (eq 10),
    distorted when ``distorted`` (:func:`rt_distort`), ``u = u0 + ax mx`` (inverse of eq 20)."""
    s0, s1, s2 = unit_direction(x, y, z)
    den = s2 + xi
    mx, my = s0 / den, s1 / den
    if distorted:
        mx, my = rt_distort(mx, my, k1, k2, p1, p2, k3, k4, k5, k6)
    return u0 + ax * mx, v0 + ay * my, den > 0


def unified_lift_normalised(mx, my, xi):
    """Unit-sphere point of the normalised point ``(mx, my)`` (exact inverse of eq 10)."""
    rho2 = mx * mx + my * my
    w = (xi + np.sqrt(1.0 + (1.0 - xi * xi) * rho2)) / (rho2 + 1.0)
    return w * mx, w * my, w - xi


def unified_lift(u, v, xi, ax, ay, u0, v0, distorted, k1, k2, p1, p2, k3, k4, k5, k6):
    """Unit ray through pixel ``(u, v)`` by the unified model: eq (20), :func:`rt_undistort` when
    ``distorted``, then :func:`unified_lift_normalised`."""
    mx, my = (u - u0) / ax, (v - v0) / ay
    if distorted:
        mx, my = rt_undistort(mx, my, k1, k2, p1, p2, k3, k4, k5, k6)
    return unified_lift_normalised(mx, my, xi)


def fisheye_theta_d(t, k1, k2, k3, k4):
    """Kannala-Brandt ``theta_d(theta) = theta (1 + k1 t^2 + k2 t^4 + k3 t^6 + k4 t^8)``."""
    t2 = t * t
    return t * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))


def fisheye_dtheta_d(t, k1, k2, k3, k4):
    """``d theta_d / d theta``."""
    t2 = t * t
    return 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))


def fisheye_image(x, y, z, px, py, u0, v0, k1, k2, k3, k4, theta_max):
    """Pixel of ``(x, y, z)`` by the Kannala-Brandt model (``cv2.fisheye``) and whether its incidence
    angle ``theta = atan2(|(x, y)|, z)`` is below ``theta_max``."""
    rxy = np.hypot(x, y)
    theta = np.arctan2(rxy, z)
    td = fisheye_theta_d(theta, k1, k2, k3, k4)
    pos = rxy > 0
    scale = _where(pos, td / _where(pos, rxy, 1.0), 0.0)
    return u0 + px * scale * x, v0 + py * scale * y, theta < theta_max


def fisheye_lift(u, v, px, py, u0, v0, k1, k2, k3, k4, theta_max, iterations=30):
    """Unit ray through pixel ``(u, v)`` (Kannala-Brandt): Newton on ``theta_d(theta) = r`` from
    ``min(r, theta_max)``, each point until its step is below 1e-15."""
    x, y = (u - u0) / px, (v - v0) / py
    rr = np.hypot(x, y)
    theta = _where(rr < theta_max, rr, theta_max)
    active = theta == theta
    for _ in range(iterations):
        step = (fisheye_theta_d(theta, k1, k2, k3, k4) - rr) / fisheye_dtheta_d(theta, k1, k2, k3, k4)
        theta = _where(active, theta - step, theta)
        active = active & (np.abs(step) >= 1e-15)
        if not _any(active):
            break
    ph = np.arctan2(y, x)
    st = np.sin(theta)
    return st * np.cos(ph), st * np.sin(ph), np.cos(theta)


def into_disc(mx, my, r2, r2_max):
    """Normalised pixels ``(mx, my)`` (``r2 = mx^2 + my^2``) beyond the valid disc ``r^2 <= r2_max``
    moved onto its edge, in their direction (DS and EUCM lifts); ``(mx, my, r2)``."""
    out = r2 > r2_max
    shrink = _where(out, np.sqrt(r2_max / r2), 1.0)
    return mx * shrink, my * shrink, _where(out, r2_max, r2)


def ds_image(x, y, z, px, py, u0, v0, xi, alpha, c_min):
    """Pixel of ``(x, y, z)`` by the double sphere model and whether its direction is valid
    (``z > c_min |X|``, :class:`DoubleSphereCamera`)."""
    d1 = np.sqrt((x * x + y * y) + z * z)
    zeta = xi * d1 + z
    d2 = np.sqrt(x * x + y * y + zeta * zeta)
    k = 1.0 / (alpha * d2 + (1.0 - alpha) * zeta)
    return u0 + px * k * x, v0 + py * k * y, z > c_min * d1


def ds_lift(u, v, px, py, u0, v0, xi, alpha, r2_max):
    """Unit ray through pixel ``(u, v)`` by the double sphere model (the paper's closed form; a pixel
    beyond the valid disc gets the ray of the disc's edge in its direction)."""
    mx, my = (u - u0) / px, (v - v0) / py
    r2 = mx * mx + my * my
    mx, my, r2 = into_disc(mx, my, r2, r2_max)
    q = 1.0 - (2 * alpha - 1) * r2
    mz = (1.0 - alpha * alpha * r2) / (alpha * np.sqrt(_where(q > 0.0, q, 0.0)) + 1.0 - alpha)
    k = (mz * xi + np.sqrt(mz * mz + (1.0 - xi * xi) * r2)) / (mz * mz + r2)
    return unit_direction(k * mx, k * my, k * mz - xi)


def eucm_image(x, y, z, px, py, u0, v0, alpha, beta, w):
    """Pixel of ``(x, y, z)`` by the extended unified model and whether its direction is valid
    (``z > -w d``, :class:`EUCMCamera`)."""
    d = np.sqrt(beta * (x * x + y * y) + z * z)
    k = 1.0 / (alpha * d + (1.0 - alpha) * z)
    return u0 + px * k * x, v0 + py * k * y, z > -w * d


def eucm_lift(u, v, px, py, u0, v0, alpha, beta, r2_max):
    """Unit ray through pixel ``(u, v)`` by the extended unified model (closed form; a pixel beyond the
    valid disc gets the ray of the disc's edge in its direction)."""
    mx, my = (u - u0) / px, (v - v0) / py
    r2 = mx * mx + my * my
    mx, my, r2 = into_disc(mx, my, r2, r2_max)
    q = 1.0 - (2 * alpha - 1) * beta * r2
    mz = (1.0 - beta * alpha * alpha * r2) / (alpha * np.sqrt(_where(q > 0.0, q, 0.0)) + 1.0 - alpha)
    return unit_direction(mx, my, mz)


def in_box(u, v, width, height):
    """Pixels inside ``[0, width] x [0, height]``."""
    return (u >= 0) & (u <= width) & (v >= 0) & (v <= height)


#: the shared functions above, in dependency order (what spherevs.fast registers with numba)
EQUATIONS = ("_where", "_any", "unit_direction", "rt_radial", "rt_distort", "rt_undistort", "unified_image",
             "unified_lift_normalised", "unified_lift", "fisheye_theta_d", "fisheye_dtheta_d", "fisheye_image",
             "fisheye_lift", "into_disc", "ds_image", "ds_lift", "eucm_image", "eucm_lift", "in_box")


class CameraError(ValueError):
    """Invalid camera parameters (the message names the field)."""


_NO_CONTEXT = contextlib.nullcontext()

#: largest magnitude (px) accepted for a focal length or a principal point coordinate
MAX_PIXEL_VALUE = 1e8

#: radial-tangential distortion fields of the unified and perspective cameras (OpenCV's order)
_DISTORTION = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")


def _check_common(cam, strict):
    for f in ("width", "height"):
        val = getattr(cam, f)
        if not (val > 0):
            raise CameraError(f"camera.{f} must be > 0, got {val}")
    for f in ("px", "py", "u0", "v0"):
        if not math.isfinite(getattr(cam, f)):
            raise CameraError(f"camera.{f} must be finite, got {getattr(cam, f)}")
        if abs(getattr(cam, f)) > MAX_PIXEL_VALUE:
            raise CameraError(f"camera.{f} = {getattr(cam, f):g} is beyond +-{MAX_PIXEL_VALUE:g} px")
    if strict:
        for f in ("px", "py"):
            if not getattr(cam, f) > 0:
                raise CameraError(f"camera.{f} must be > 0, got {getattr(cam, f)}")


@dataclass(frozen=True)
class UnifiedCamera:
    """Unified central catadioptric camera (Geyer-Daniilidis / Barreto model, eqs 10 and 20).

    Parameters
    ----------
    px, py : float
        Pixel scale factors, px/m of the normalised plane before the mirror factor; the effective
        focal lengths are ``px (phi - xi)``, ``py (phi - xi)``.
    u0, v0 : float
        Principal point, px.
    width, height : int
        Image size, px.
    xi : float
        Mirror parameter in [0, 1]; 0 is perspective, 1 paracatadioptric.
    phi : float
        Mirror parameter, ``phi > xi``.
    dead_zone_radius : float
        Radius (px) of the central disc around (u0, v0) that sees nothing (the paracatadioptric
        dead angle); 0 for none.
    k1, k2, p1, p2, k3, k4, k5, k6 : float
        Optional radial-tangential distortion of the normalised point ``m`` (OpenCV's model, with
        ``r^2 = mx^2 + my^2``): ``md = m R + (2 p1 mx my + p2 (r^2 + 2 mx^2), p1 (r^2 + 2 my^2) + 2 p2 mx my)``,
        ``R = (1 + k1 r^2 + k2 r^4 + k3 r^6) / (1 + k4 r^2 + k5 r^4 + k6 r^6)`` (OpenCV's rational model;
        ``k4..k6 = 0`` is the plain radial polynomial). All 0 by default (no distortion). ``validate``
        refuses a distortion whose radial map ``r R(r^2)`` folds back or has a vanishing denominator
        before it reaches the image's corners.
    """

    px: float
    py: float
    u0: float
    v0: float
    width: int = 640
    height: int = 480
    xi: float = 0.0
    phi: float = 1.0
    dead_zone_radius: float = 0.0
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0
    k4: float = 0.0
    k5: float = 0.0
    k6: float = 0.0
    model = "unified"

    # -- construction -------------------------------------------------------------------------
    def validate(self, strict=True):
        """Raise :class:`CameraError` naming the bad field; ``strict=False`` allows px, py <= 0."""
        _check_common(self, strict)
        if not (0.0 <= self.xi <= 1.0):
            raise CameraError(f"camera.xi must be in [0, 1], got {self.xi}")
        if not (self.phi > self.xi):
            raise CameraError(f"camera.phi must be > xi = {self.xi}, got {self.phi}")
        if not (self.dead_zone_radius >= 0):
            raise CameraError(f"camera.dead_zone_radius must be >= 0, got {self.dead_zone_radius}")
        for f in _DISTORTION:
            if not np.all(np.isfinite(getattr(self, f))):
                raise CameraError(f"camera.{f} must be finite, got {getattr(self, f)}")
        if strict and self.distorted:
            self._check_radial_map()
        return self

    def _radial(self, r2):
        """``(R, dR/dr2)`` of the radial factor at ``r2`` (:func:`rt_radial`)."""
        return rt_radial(r2, self.k1, self.k2, self.k3, self.k4, self.k5, self.k6)

    @property
    def _rt(self):
        """The distortion coefficients in :func:`rt_distort`'s order."""
        return self.k1, self.k2, self.p1, self.p2, self.k3, self.k4, self.k5, self.k6

    def _check_radial_map(self):
        """The radial map ``r -> r R(r^2)`` must increase, with a positive denominator, from the
        centre until it reaches the image's farthest corner (otherwise pixels there have no ray, or two)."""
        corners = np.array([[0, 0], [self.width, 0], [0, self.height], [self.width, self.height]], float)
        rc = float(np.max(np.hypot((corners[:, 0] - self.u0) / self.ax, (corners[:, 1] - self.v0) / self.ay)))
        r = np.linspace(0.0, 1.0, 8193)[1:] * max(8.0 * rc, 1e-9)
        r2 = r * r
        with np.errstate(all="ignore"):
            den = 1 + r2 * (self.k4 + r2 * (self.k5 + r2 * self.k6))
            rd = r * self._radial(r2)[0]
        reach = np.nonzero(rd >= rc)[0]
        end = reach[0] + 1 if reach.size else r.size
        ok = np.isfinite(rd[:end]) & (den[:end] > 0) & (np.diff(rd[:end], prepend=0.0) > 0)
        if not reach.size or not ok.all():
            bad = r[np.argmin(ok)] if not ok.all() else r[-1]
            raise CameraError(f"camera.k1..k6: the radial distortion folds back (or its denominator vanishes) at "
                              f"r = {bad:.3g} before reaching the image corners (r_d = {rc:.3g})")

    @property
    def distorted(self):
        """True when any radial-tangential coefficient is non-zero."""
        for f in _DISTORTION:
            v = getattr(self, f)
            if (v != 0) if isinstance(v, (int, float)) else np.any(np.asarray(v) != 0):
                return True
        return False

    def distort(self, m):
        """Radial-tangential distortion of normalised points (OpenCV's model). ``(..., 2) -> (..., 2)``."""
        m = np.asarray(m, float)
        return np.stack(rt_distort(m[..., 0], m[..., 1], *self._rt), -1)

    def undistort(self, md, iterations=50):
        """Inverse of :meth:`distort` by Newton's method on the 2x2 Jacobian (:func:`rt_undistort`).
        ``(..., 2) -> (..., 2)``."""
        md = np.asarray(md, float)
        with np.errstate(all="ignore"):
            return np.stack(rt_undistort(md[..., 0], md[..., 1], *self._rt, iterations), -1)

    def with_errors(self, px=0.0, py=0.0, u0=0.0, v0=0.0, xi=0.0):
        """The same camera with each listed intrinsic multiplied by ``1 + error``."""
        return dataclasses.replace(
            self, px=self.px * (1 + px), py=self.py * (1 + py), u0=self.u0 * (1 + u0),
            v0=self.v0 * (1 + v0), xi=min(1.0, self.xi * (1 + xi)))

    @property
    def ax(self):
        """Horizontal scale of eq (20), ``px (phi - xi)``, px."""
        return self.px * (self.phi - self.xi)

    @property
    def ay(self):
        """Vertical scale of eq (20), ``py (phi - xi)``, px."""
        return self.py * (self.phi - self.xi)

    @property
    def K(self):
        """3x3 matrix of eq (20) scales, as OpenCV's ``K`` for ``cv2.omnidir``."""
        return np.array([[self.ax, 0, self.u0], [0, self.ay, self.v0], [0, 0, 1.0]])

    # -- pixels <-> normalised (eq 20) ---------------------------------------------------------
    def pixel_to_normalised(self, uv):
        """``(u, v) -> (mx, my)``, shape (..., 2) (eq 20)."""
        uv = np.asarray(uv, float)
        return np.stack([(uv[..., 0] - self.u0) / self.ax, (uv[..., 1] - self.v0) / self.ay], -1)

    def normalised_to_pixel(self, m):
        """``(mx, my) -> (u, v)``, shape (..., 2) (inverse of eq 20)."""
        m = np.asarray(m, float)
        return np.stack([self.u0 + self.ax * m[..., 0], self.v0 + self.ay * m[..., 1]], -1)

    # -- projection ------------------------------------------------------------------------------
    def project_normalised(self, X):
        """Normalised image point of 3-D points, eq (10). ``(..., 3) -> (..., 2)``."""
        X = np.asarray(X, float)
        s0, s1, s2 = unit_direction(X[..., 0], X[..., 1], X[..., 2])
        den = s2 + self.xi
        return np.stack([s0 / den, s1 / den], -1)

    def _image(self, X):
        """:func:`unified_image` of 3-D points ``(..., 3)``: ``(u, v, direction imaged)``."""
        X = np.asarray(X, float)
        return unified_image(X[..., 0], X[..., 1], X[..., 2], self.xi, self.ax, self.ay, self.u0, self.v0,
                             self.distorted, *self._rt)

    def project(self, X):
        """Pixel coordinates of 3-D points (camera frame). ``(..., 3) -> (..., 2)``."""
        u, v, _ = self._image(X)
        return np.stack([u, v], -1)

    def lift_normalised(self, m):
        """Unit-sphere point of normalised image points (exact inverse of eq 10). ``(..., 2) -> (..., 3)``."""
        m = np.asarray(m, float)
        return np.stack(unified_lift_normalised(m[..., 0], m[..., 1], self.xi), -1)

    def lift(self, uv):
        """Unit vectors (camera frame) of the rays through pixels (:func:`unified_lift`). ``(..., 2) -> (..., 3)``."""
        uv = np.asarray(uv, float)
        with np.errstate(all="ignore") if self.distorted else _NO_CONTEXT:
            return np.stack(unified_lift(uv[..., 0], uv[..., 1], self.xi, self.ax, self.ay, self.u0, self.v0,
                                         self.distorted, *self._rt), -1)

    def visible_directions(self, ms):
        """Directions that the camera can image at all: ``msz + xi > 0``. ``(..., 3) -> (...)``."""
        ms = np.asarray(ms, float)
        return unit_direction(ms[..., 0], ms[..., 1], ms[..., 2])[2] + self.xi > 0

    def in_image(self, uv):
        """Pixels inside ``[0, width] x [0, height]`` and outside the dead zone. ``(..., 2) -> (...)``."""
        uv = np.asarray(uv, float)
        ok = (uv[..., 0] >= 0) & (uv[..., 0] <= self.width) & (uv[..., 1] >= 0) & (uv[..., 1] <= self.height)
        if self.dead_zone_radius > 0:
            ok &= np.hypot(uv[..., 0] - self.u0, uv[..., 1] - self.v0) > self.dead_zone_radius
        return ok

    def sees(self, X):
        """Points that project inside the image. ``(..., 3) -> (...)`` bool."""
        with np.errstate(divide="ignore", invalid="ignore"):
            u, v, ok = self._image(X)
        return ok & self.in_image(np.stack([u, v], -1))

    def to_config(self):
        """The ``[camera]`` table of a scenario file for this camera (zero distortion terms omitted)."""
        d = {"model": self.model}
        d.update({f.name: getattr(self, f.name) for f in dataclasses.fields(self)})
        if not self.distorted:
            for k in _DISTORTION:
                d.pop(k)
        return d


@dataclass(frozen=True)
class PerspectiveCamera(UnifiedCamera):
    """Pinhole camera: the unified model with ``xi = 0``, ``phi = 1`` (so ``px, py`` are the focal lengths)."""

    model = "perspective"

    def validate(self, strict=True):
        super().validate(strict)
        if self.xi != 0.0 or self.phi != 1.0:
            raise CameraError("camera: a perspective camera has xi = 0 and phi = 1")
        return self

    def with_errors(self, px=0.0, py=0.0, u0=0.0, v0=0.0, xi=0.0):
        if xi:
            raise CameraError("calibration_error.xi: a perspective camera has no xi")
        return super().with_errors(px, py, u0, v0)

    def to_config(self):
        d = super().to_config()
        for k in ("xi", "phi", "dead_zone_radius"):
            d.pop(k)
        return d


@dataclass(frozen=True)
class ContourCamera:
    """Base of the central cameras whose image of a sphere is not a conic (fisheye, double sphere,
    extended unified): the simulator and the image pipeline measure them by lifting the image contour
    to the unit sphere and fitting its plane (derivations §12.2).

    It holds the pinhole fields ``px, py, u0, v0`` (px) and the image size ``width, height`` (px);
    subclasses are frozen dataclasses that add their model's parameters after these and define
    ``project``, ``lift``, ``validate``, :attr:`theta_max` and :meth:`valid_pixels`.
    """

    px: float
    py: float
    u0: float
    v0: float
    width: int = 640
    height: int = 480
    model = ""

    def with_errors(self, px=0.0, py=0.0, u0=0.0, v0=0.0, xi=0.0):
        """The same camera with each listed intrinsic multiplied by ``1 + error``."""
        if xi:
            raise CameraError(f"calibration_error.xi: a {self.model} camera has no xi error axis")
        return dataclasses.replace(self, px=self.px * (1 + px), py=self.py * (1 + py),
                                   u0=self.u0 * (1 + u0), v0=self.v0 * (1 + v0))

    def _normalised(self, uv):
        uv = np.asarray(uv, float)
        return (uv[..., 0] - self.u0) / self.px, (uv[..., 1] - self.v0) / self.py

    def _image(self, X):
        """The model's ``*_image`` function of 3-D points ``(..., 3)``: ``(u, v, direction valid)``."""
        raise NotImplementedError

    def project(self, X):
        """Pixel coordinates of 3-D points (camera frame). ``(..., 3) -> (..., 2)``."""
        with np.errstate(divide="ignore", invalid="ignore"):
            u, v, _ = self._image(X)
        return np.stack([u, v], -1)

    def visible_directions(self, ms):
        """Directions within the lens's field (below ``theta_max``; DS and EUCM: their valid region).
        ``(..., 3) -> (...)``."""
        with np.errstate(all="ignore"):
            return self._image(ms)[2]

    def in_image(self, uv):
        """Pixels inside ``[0, width] x [0, height]``. ``(..., 2) -> (...)``."""
        uv = np.asarray(uv, float)
        return in_box(uv[..., 0], uv[..., 1], self.width, self.height)

    def sees(self, X):
        """Points that project inside the image. ``(..., 3) -> (...)`` bool."""
        with np.errstate(all="ignore"):
            u, v, ok = self._image(X)
            return ok & in_box(u, v, self.width, self.height)

    def valid_pixels(self, uv):
        """Pixels that image the scene: in the lift's domain (``r^2 < r2_max``) with a ray in the valid
        region (beyond the image of the region's edge, a double sphere's lift leaves it). ``(..., 2) -> (...)``."""
        mx, my = self._normalised(uv)
        with np.errstate(all="ignore"):
            return (mx * mx + my * my < self.r2_max) & self.visible_directions(self.lift(uv))

    def to_config(self):
        """The ``[camera]`` table of a scenario file for this camera."""
        d = {"model": self.model}
        d.update({f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                  if getattr(self, f.name) is not None})
        return d


@dataclass(frozen=True)
class FisheyeCamera(ContourCamera):
    """Kannala-Brandt fisheye as OpenCV's ``cv2.fisheye`` (derivations §12.1).

    Parameters
    ----------
    px, py : float
        Focal lengths, px/rad.
    u0, v0 : float
        Principal point, px.
    width, height : int
        Image size, px.
    k1, k2, k3, k4 : float
        Coefficients of ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)``.
    max_angle : float or None
        Largest incidence angle theta (rad) that the lens images; by default the smallest of pi and
        the angle where ``theta_d(theta)`` stops increasing.
    """

    k1: float = 0.0
    k2: float = 0.0
    k3: float = 0.0
    k4: float = 0.0
    max_angle: float | None = None
    model = "fisheye"

    def validate(self, strict=True):
        """Raise :class:`CameraError` naming the bad field: also when ``theta_d`` overflows or stops
        increasing before 0.1 rad (a lens that images no field)."""
        _check_common(self, strict)
        for f in ("k1", "k2", "k3", "k4"):
            if not math.isfinite(getattr(self, f)):
                raise CameraError(f"camera.{f} must be finite, got {getattr(self, f)}")
        if self.max_angle is not None and not (0 < self.max_angle <= math.pi):
            raise CameraError(f"camera.max_angle must be in (0, pi], got {self.max_angle}")
        with np.errstate(all="ignore"):
            t = np.linspace(0.0, self.max_angle or math.pi, 4001)
            rd = self._theta_d(t) * max(abs(self.px), abs(self.py))
        if not np.all(np.isfinite(rd[t <= self.theta_max])):
            raise CameraError("camera.k1..k4: theta_d(theta) overflows within the field of view")
        if self.theta_max < 0.1:
            raise CameraError("camera.k1..k4: theta_d(theta) is not increasing near the axis")
        return self

    @functools.cached_property              # the instance is frozen: computed once per camera
    def theta_max(self):
        """Largest incidence angle that is imaged, rad (monotonic, finite part of ``theta_d``)."""
        if self.max_angle is not None:
            return float(self.max_angle)
        t = np.linspace(0.0, math.pi, 4001)
        with np.errstate(all="ignore"):
            td = self._theta_d(t)
            d = np.diff(td)
        bad = np.nonzero(~(d > 0) | ~np.isfinite(td[1:]))[0]          # NaN / overflow count as the end
        return float(t[bad[0]]) if bad.size else math.pi

    def _theta_d(self, t):
        return fisheye_theta_d(t, self.k1, self.k2, self.k3, self.k4)

    def _dtheta_d(self, t):
        return fisheye_dtheta_d(t, self.k1, self.k2, self.k3, self.k4)

    def _image(self, X):
        X = np.asarray(X, float)
        return fisheye_image(X[..., 0], X[..., 1], X[..., 2], self.px, self.py, self.u0, self.v0,
                             self.k1, self.k2, self.k3, self.k4, self.theta_max)

    def lift(self, uv, iterations=30):
        """Unit vectors of the rays through pixels (Newton on ``theta_d(theta) = r``, :func:`fisheye_lift`).
        ``(..., 2) -> (..., 3)``."""
        uv = np.asarray(uv, float)
        with np.errstate(all="ignore"):
            return np.stack(fisheye_lift(uv[..., 0], uv[..., 1], self.px, self.py, self.u0, self.v0, self.k1,
                                         self.k2, self.k3, self.k4, self.theta_max, iterations), -1)

    def valid_pixels(self, uv):
        """Pixels whose ray is within the field (``r < theta_d(theta_max)``). ``(..., 2) -> (...)``."""
        x, y = self._normalised(uv)
        return np.hypot(x, y) < self._theta_d(self.theta_max)


def _w_alpha(alpha):
    """``w`` of the EUCM / DS validity regions: ``alpha/(1-alpha)`` for alpha <= 1/2, else
    ``(1-alpha)/alpha`` (Usenko et al. 2018)."""
    return alpha / (1.0 - alpha) if alpha <= 0.5 else (1.0 - alpha) / alpha


def _check_params(cam, names):
    for f in names:
        v = getattr(cam, f)
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v):
            raise CameraError(f"camera.{f} must be a finite number, got {v!r}")


@dataclass(frozen=True)
class DoubleSphereCamera(ContourCamera):
    """Double sphere camera (Usenko, Demmel and Cremers, 3DV 2018).

    A point is projected on a unit sphere, then on a second unit sphere shifted by ``xi`` along the
    axis, then by a pinhole shifted by ``alpha / (1 - alpha)``::

        d1 = |X|,  d2 = sqrt(x^2 + y^2 + (xi d1 + z)^2),
        u = u0 + px x / (alpha d2 + (1 - alpha)(xi d1 + z))   (v likewise with py, y).

    Valid directions: the paper's ``z > -w2 d1``, ``w2 = (w1 + xi) / sqrt(2 w1 xi + xi^2 + 1)``, ``w1``
    as :func:`_w_alpha`, intersected with the exact condition of the second projection,
    ``(xi d1 + z) / d2 > -w1`` (i.e. ``z > c* d1``, ``c* = -xi (1 - w1^2) - w1 sqrt(1 - xi^2 (1 - w1^2))``,
    the root of the quadratic this condition gives on the unit sphere). The paper's ``w2`` is the
    direction, seen from the first centre, of the edge point on the *second* sphere; it is
    conservative for ``xi >= 0`` but admits, for ``xi < 0`` and alpha near 0 or 1, directions whose
    denominator is negative (``xi = -0.5, alpha = 0``: up to 63.4 deg where the model ends at 60 deg).
    Valid pixels: ``r^2 <= 1 / (2 alpha - 1)`` when ``alpha > 1/2`` (``r^2 = mx^2 + my^2``,
    ``m = ((u - u0)/px, (v - v0)/py)``) whose lift is a valid direction. The lift is the paper's
    closed form.
    With ``xi = 0`` it is the unified model with ``xi' = alpha / (1 - alpha)`` and focal lengths
    ``px / (1 - alpha)``.

    Parameters
    ----------
    px, py : float
        Focal lengths ``fx, fy``, px.
    u0, v0 : float
        Principal point ``cx, cy``, px.
    width, height : int
        Image size, px.
    xi : float
        Shift of the second sphere, in (-1, 1].
    alpha : float
        In [0, 1].
    """

    xi: float = 0.0
    alpha: float = 0.5
    model = "double_sphere"

    def validate(self, strict=True):
        """Raise :class:`CameraError` naming the bad field."""
        _check_common(self, strict)
        _check_params(self, ("xi", "alpha"))
        if not (-1.0 < self.xi <= 1.0):
            raise CameraError(f"camera.xi must be in (-1, 1], got {self.xi}")
        if not (0.0 <= self.alpha <= 1.0):
            raise CameraError(f"camera.alpha must be in [0, 1], got {self.alpha}")
        if self.theta_max < 0.1:
            raise CameraError(f"camera.xi, alpha: the valid field is only {self.theta_max:.3g} rad")
        return self

    def with_errors(self, px=0.0, py=0.0, u0=0.0, v0=0.0, xi=0.0):
        """The same camera with each listed intrinsic (here also ``xi``) multiplied by ``1 + error``."""
        cam = ContourCamera.with_errors(self, px, py, u0, v0)
        return dataclasses.replace(cam, xi=min(1.0, self.xi * (1 + xi)))

    @property
    def w2(self):
        """``w2`` of the validity region ``z > -w2 |X|``."""
        w1, xi = _w_alpha(self.alpha), self.xi
        return (w1 + xi) / math.sqrt(2 * w1 * xi + xi * xi + 1)

    @property
    def c_min(self):
        """Cosine bound of the valid directions, ``z > c_min |X|``: ``max(-w2, c*)`` (class docstring)."""
        w1, xi = _w_alpha(self.alpha), self.xi
        q = 1.0 - w1 * w1
        cstar = -xi * q - w1 * math.sqrt(max(0.0, 1.0 - xi * xi * q))
        return max(-self.w2, cstar)

    @property
    def theta_max(self):
        """Largest valid incidence angle, ``arccos(c_min)``, rad."""
        return math.acos(max(-1.0, min(1.0, self.c_min)))

    @property
    def r2_max(self):
        """Largest valid ``r^2`` of the normalised pixel, ``1 / (2 alpha - 1)`` (inf for alpha <= 1/2)."""
        return 1.0 / (2 * self.alpha - 1) if self.alpha > 0.5 else math.inf

    def _image(self, X):
        """:func:`ds_image`: pixels and the valid directions ``z > c_min |X|`` (the paper's region, made exact)."""
        X = np.asarray(X, float)
        return ds_image(X[..., 0], X[..., 1], X[..., 2], self.px, self.py, self.u0, self.v0, self.xi, self.alpha,
                        self.c_min)

    def lift(self, uv):
        """Unit rays through pixels, the paper's closed form (:func:`ds_lift`); a pixel beyond the valid
        disc gets the ray of the disc's edge in its direction. ``(..., 2) -> (..., 3)``."""
        uv = np.asarray(uv, float)
        with np.errstate(all="ignore"):
            return np.stack(ds_lift(uv[..., 0], uv[..., 1], self.px, self.py, self.u0, self.v0, self.xi, self.alpha,
                                    self.r2_max), -1)



@dataclass(frozen=True)
class EUCMCamera(ContourCamera):
    """Extended unified camera model (Khomutenko, Garcia and Martinet, RA-L 2016), as written by
    Usenko et al. 2018::

        d = sqrt(beta (x^2 + y^2) + z^2),  u = u0 + px x / (alpha d + (1 - alpha) z)   (v likewise).

    Valid directions: ``z > -w d`` (``w`` as :func:`_w_alpha`); valid pixels:
    ``r^2 <= 1 / (beta (2 alpha - 1))`` when ``alpha > 1/2``. The lift is the closed form
    ``(mx, my, mz)`` normalised, ``mz = (1 - beta alpha^2 r^2) / (alpha sqrt(1 - (2 alpha - 1) beta r^2)
    + 1 - alpha)``. With ``beta = 1`` it is the unified model with ``xi = alpha / (1 - alpha)`` and focal
    lengths ``px / (1 - alpha)``.

    Parameters
    ----------
    px, py : float
        Focal lengths ``fx, fy``, px.
    u0, v0 : float
        Principal point ``cx, cy``, px.
    width, height : int
        Image size, px.
    alpha : float
        In [0, 1].
    beta : float
        > 0.
    """

    alpha: float = 0.5
    beta: float = 1.0
    model = "eucm"

    def validate(self, strict=True):
        """Raise :class:`CameraError` naming the bad field."""
        _check_common(self, strict)
        _check_params(self, ("alpha", "beta"))
        if not (0.0 <= self.alpha <= 1.0):
            raise CameraError(f"camera.alpha must be in [0, 1], got {self.alpha}")
        if not (0.0 < self.beta <= 1e6):
            raise CameraError(f"camera.beta must be in (0, 1e6], got {self.beta}")
        return self

    @property
    def w(self):
        """``w`` of the validity region ``z > -w sqrt(beta (x^2 + y^2) + z^2)``."""
        return _w_alpha(self.alpha)

    @property
    def theta_max(self):
        """Largest valid incidence angle, rad: ``pi - atan2(sqrt(1 - w^2), w sqrt(beta))`` (the cone
        ``z = -w d`` in polar form)."""
        w = self.w
        return math.pi - math.atan2(math.sqrt(max(0.0, 1 - w * w)), w * math.sqrt(self.beta))

    @property
    def r2_max(self):
        """Largest valid ``r^2``, ``1 / (beta (2 alpha - 1))`` (inf for alpha <= 1/2)."""
        return 1.0 / (self.beta * (2 * self.alpha - 1)) if self.alpha > 0.5 else math.inf

    def _image(self, X):
        """:func:`eucm_image`: pixels and the paper's valid directions ``z > -w d``."""
        X = np.asarray(X, float)
        return eucm_image(X[..., 0], X[..., 1], X[..., 2], self.px, self.py, self.u0, self.v0, self.alpha,
                          self.beta, self.w)

    def lift(self, uv):
        """Unit rays through pixels (closed form, :func:`eucm_lift`); a pixel beyond the valid disc gets
        the ray of the disc's edge in its direction. ``(..., 2) -> (..., 3)``."""
        uv = np.asarray(uv, float)
        with np.errstate(all="ignore"):
            return np.stack(eucm_lift(uv[..., 0], uv[..., 1], self.px, self.py, self.u0, self.v0, self.alpha,
                                      self.beta, self.r2_max), -1)



_MODELS = {"perspective": PerspectiveCamera, "unified": UnifiedCamera, "fisheye": FisheyeCamera,
           "double_sphere": DoubleSphereCamera, "eucm": EUCMCamera}
#: fields each model needs besides px, py, u0, v0
_REQUIRED = {"double_sphere": ("xi", "alpha"), "eucm": ("alpha", "beta")}


def camera_from_config(cfg):
    """Camera from a ``[camera]`` table (a dict); raises :class:`CameraError` naming the bad field."""
    cfg = dict(cfg)
    model = cfg.pop("model", "perspective")
    if not isinstance(model, str) or model not in _MODELS:
        raise CameraError(f"camera.model: unknown model {model!r} (expected one of {sorted(_MODELS)})")
    cls = _MODELS[model]
    names = {f.name for f in dataclasses.fields(cls)}
    if model == "perspective":
        names -= {"xi", "phi", "dead_zone_radius"}
    unknown = sorted(set(cfg) - names)
    if unknown:
        raise CameraError(f"camera.{unknown[0]}: unknown key for model {model!r}")
    for req in ("px", "py", "u0", "v0") + _REQUIRED.get(model, ()):
        if req not in cfg:
            raise CameraError(f"camera.{req}: missing")
    vals = {}
    for k, v in cfg.items():
        if k in ("width", "height"):
            if not isinstance(v, int) or isinstance(v, bool):
                raise CameraError(f"camera.{k} must be an integer, got {v!r}")
            vals[k] = v
        elif k == "max_angle" and v is None:
            vals[k] = None
        else:
            if not isinstance(v, (int, float)) or isinstance(v, bool):
                raise CameraError(f"camera.{k} must be a number, got {v!r}")
            vals[k] = float(v)
    return cls(**vals).validate()
