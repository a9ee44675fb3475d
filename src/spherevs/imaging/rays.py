"""Per-camera ray tables and exact lifting of arbitrary (sub-)pixel points.

The renderer and the measurement share, for each camera, the ray of every pixel centre (the exact
``camera.lift`` of the integer pixel grid, computed once and cached), the mask of pixels that see
the scene at all (outside the unified camera's dead zone, inside the fisheye's, the double
sphere's or the extended unified camera's valid region) and each
pixel's distance to the nearest pixel that does not (or to the image border).

Pixels are OpenCV's: ``u`` the column, ``v`` the row, pixel centres at integer coordinates.
"""
from __future__ import annotations

import dataclasses
from collections import OrderedDict
from dataclasses import dataclass

import cv2
import numpy as np

from ..cameras import ContourCamera, FisheyeCamera, UnifiedCamera

__all__ = ["CameraTables", "tables", "lift_points", "camera_key", "check_camera"]

_CACHE: "OrderedDict[tuple, CameraTables]" = OrderedDict()
_CACHE_SIZE = 6


def check_camera(camera):
    """Raise ``ValueError`` unless ``camera`` is one unbatched spherevs camera with a sane image size."""
    if not isinstance(camera, (UnifiedCamera, ContourCamera)):
        raise ValueError(f"imaging: expected a spherevs camera, got {type(camera).__name__}")
    for f in dataclasses.fields(camera):
        v = getattr(camera, f.name)
        if isinstance(v, np.ndarray) and v.ndim > 0:
            raise ValueError(f"imaging: camera.{f.name} is batched (an array); image functions take one camera")
    w, h = camera.width, camera.height
    if not (isinstance(w, (int, np.integer)) and isinstance(h, (int, np.integer)) and 0 < w <= 16384
            and 0 < h <= 16384):
        raise ValueError(f"imaging: camera width x height must be integers in [1, 16384], got {w} x {h}")
    camera.validate()
    return camera


def camera_key(camera):
    """Hashable key of a camera (its model and every field)."""
    return (type(camera).__name__,) + tuple(
        None if getattr(camera, f.name) is None else float(getattr(camera, f.name))
        for f in dataclasses.fields(camera))


@dataclass(frozen=True)
class CameraTables:
    """What the imaging functions precompute once per camera.

    Attributes
    ----------
    rays_t : ndarray, shape (3, H, W), float32
        Unit ray (camera frame) of every pixel centre, ``camera.lift``, channel first (contiguous
        rows for vectorised dot products); ``rays`` is the same table as an ``(H, W, 3)`` view.
    valid : ndarray, shape (H, W), bool
        Pixels that image the scene: not in the unified camera's dead zone, not beyond the
        fisheye's largest incidence angle.
    edge_distance : ndarray, shape (H, W), float32
        Euclidean distance (px) from each pixel centre to the nearest invalid pixel centre, or to the
        first pixel centre outside the image (so 1 on the image's outermost rows and columns).
    coarse_rays : ndarray, shape (ceil(H/4), ceil(W/4), 3), float32
        Rays at the centres of the 4 x 4 pixel blocks, ``(4 i + 1.5, 4 j + 1.5)`` (for backgrounds
        drawn at a quarter of the resolution and upsampled with ``cv2.resize``).
    reach : ndarray, shape (H, W), float32
        Largest angle (rad) between a pixel's centre ray and the rays of its four corners: every
        ray through the pixel's square is within about this angle of the centre ray.
    all_valid : bool
        True when every pixel sees the scene.
    """

    rays_t: np.ndarray
    valid: np.ndarray
    edge_distance: np.ndarray
    coarse_rays: np.ndarray
    reach: np.ndarray
    all_valid: bool

    @property
    def rays(self):
        """``(H, W, 3)`` view of :attr:`rays_t`."""
        return self.rays_t.transpose(1, 2, 0)


def tables(camera):
    """The (cached) :class:`CameraTables` of ``camera``; about 10 ms (unified) to 40 ms (fisheye) at
    640 x 480 the first time, a dictionary look-up afterwards."""
    key = camera_key(camera)
    t = _CACHE.get(key)
    if t is not None:
        _CACHE.move_to_end(key)
        return t
    check_camera(camera)
    W, H = int(camera.width), int(camera.height)
    v, u = np.mgrid[0:H, 0:W].astype(float)
    uv = np.stack([u, v], -1)
    rays64 = lift_points(camera, uv)
    rays = np.ascontiguousarray(np.moveaxis(rays64, -1, 0), dtype=np.float32)
    reach = np.zeros((H, W))
    for du, dv in ((-0.5, -0.5), (0.5, -0.5), (-0.5, 0.5), (0.5, 0.5)):
        c = np.einsum("...i,...i->...", rays64, lift_points(camera, uv + (du, dv)))
        reach = np.maximum(reach, np.arccos(np.clip(c, -1.0, 1.0)))
    reach = reach.astype(np.float32)
    del rays64
    valid = _valid_pixels(camera, uv)
    padded = np.zeros((H + 2, W + 2), np.uint8)
    padded[1:-1, 1:-1] = valid
    dist = cv2.distanceTransform(padded, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    cv, cu = np.mgrid[0:(H + 3) // 4, 0:(W + 3) // 4].astype(float) * 4 + 1.5
    coarse = lift_points(camera, np.stack([cu, cv], -1)).astype(np.float32)
    rays.setflags(write=False)
    valid.setflags(write=False)
    dist.setflags(write=False)
    coarse.setflags(write=False)
    reach.setflags(write=False)
    t = CameraTables(rays, valid, dist, coarse, reach, bool(valid.all()))
    _CACHE[key] = t
    if len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return t


def _valid_pixels(camera, uv):
    """Pixels that see the scene (see :attr:`CameraTables.valid`)."""
    if isinstance(camera, ContourCamera):
        return np.asarray(camera.valid_pixels(uv), bool)
    ok = np.ones(uv.shape[:-1], bool)
    if camera.dead_zone_radius > 0:
        ok &= np.hypot(uv[..., 0] - camera.u0, uv[..., 1] - camera.v0) > camera.dead_zone_radius
    return ok


_FISHEYE_INV: "OrderedDict[tuple, tuple]" = OrderedDict()


def _fisheye_inverse_table(camera):
    """``(theta_d samples, theta samples)`` on ``[0, theta_max]`` for an initial guess of the inverse."""
    key = camera_key(camera)
    tab = _FISHEYE_INV.get(key)
    if tab is None:
        th = np.linspace(0.0, camera.theta_max, 4097)
        tab = (camera._theta_d(th), th)
        _FISHEYE_INV[key] = tab
        if len(_FISHEYE_INV) > 16:
            _FISHEYE_INV.popitem(last=False)
    return tab


def lift_points(camera, uv):
    """Exact unit rays of arbitrary pixel points, as ``camera.lift`` but faster for the fisheye.

    Unified/perspective cameras without distortion: the closed form of derivations §3 (lifting); with
    distortion: ``camera.lift`` (iterative undistortion). Fisheye: Newton's method on
    ``theta_d(theta) = r`` (derivations §12.1) from a tabulated initial guess, to machine precision.
    Double sphere and extended unified: ``camera.lift`` (closed forms).

    Parameters
    ----------
    camera : UnifiedCamera or ContourCamera
    uv : array_like, shape (..., 2)
        Pixel points (u, v), px.

    Returns
    -------
    ndarray, shape (..., 3), float64
    """
    uv = np.asarray(uv, float)
    shape = uv.shape[:-1]
    r = lift_uv(camera, uv[..., 0].ravel(), uv[..., 1].ravel())
    return r.T.reshape(shape + (3,))


def lift_uv(camera, u, v):
    """:func:`lift_points` for flat arrays ``u``, ``v`` ``(n,)``; returns ``(3, n)`` float64 (contiguous rows)."""
    u = np.asarray(u, float)
    v = np.asarray(v, float)
    out = np.empty((3,) + u.shape)
    if isinstance(camera, FisheyeCamera):
        x = (u - camera.u0) * (1.0 / camera.px)
        y = (v - camera.v0) * (1.0 / camera.py)
        rr = np.hypot(x, y)
        td, th = _fisheye_inverse_table(camera)
        theta = np.interp(rr, td, th)                       # clamps to theta_max beyond the field
        for _ in range(3):                                  # Newton, quadratic from a 4096-entry guess
            theta = theta - (camera._theta_d(theta) - rr) / camera._dtheta_d(theta)
        theta = np.clip(theta, 0.0, camera.theta_max)
        with np.errstate(invalid="ignore", divide="ignore"):
            k = np.where(rr > 0, np.sin(theta) / np.where(rr > 0, rr, 1.0), 0.0)
        out[0] = k * x
        out[1] = k * y
        out[2] = np.cos(theta)
        return out
    if isinstance(camera, ContourCamera) or camera.distorted:     # double sphere, EUCM: closed forms
        return np.ascontiguousarray(camera.lift(np.stack([u, v], -1)).T)
    xi = float(camera.xi)
    mx = (u - float(camera.u0)) * (1.0 / float(camera.ax))        # eq (20)
    my = (v - float(camera.v0)) * (1.0 / float(camera.ay))
    rho2 = mx * mx + my * my
    if xi == 0.0:
        w = 1.0 / np.sqrt(1.0 + rho2)
    else:
        w = (xi + np.sqrt(1.0 + (1.0 - xi * xi) * rho2)) / (rho2 + 1.0)   # inverse of eq (10), derivations §3
    np.multiply(w, mx, out=out[0])
    np.multiply(w, my, out=out[1])
    np.subtract(w, xi, out=out[2])
    return out


_GL4 = np.polynomial.legendre.leggauss(4)


def covered_depths(dc, mx, my):
    """Quadrature over the part of a pixel square inside a straight edge, in depth.

    A pixel (unit square centred on 0) is crossed by a straight edge; ``dc`` ``(n,)`` is the depth of
    the pixel centre (its signed distance to the edge, px, positive inside) and ``(mx, my)`` the unit
    normal towards the inside. The depth of a point ``o`` of the square is ``dc + o . m``, whose
    distribution is a trapezoid (the sum of two uniform variables of widths ``|mx|``, ``|my|``). This
    returns nodes and weights such that ``sum(w f(d))`` integrates ``f(depth)`` over the covered part
    (``depth > 0``) of the square, exact for ``f`` polynomial in ``sqrt(depth)`` of low degree (the
    trapezoid is split at its kinks, each piece clipped at depth 0 and mapped by ``depth = x^2``, then
    Gauss-Legendre with 4 nodes): ``sum(w)`` is the covered fraction.

    Returns
    -------
    depth, weight : ndarray, shape (n, 12)
    """
    dc = np.asarray(dc, float)[:, None, None]
    a = np.maximum(np.maximum(np.abs(mx), np.abs(my)), 1e-12)[:, None, None]
    b = np.minimum(np.abs(mx), np.abs(my))[:, None, None]
    lo = np.concatenate([-(a + b) / 2, -(a - b) / 2, (a - b) / 2], 1)       # (n, 3, 1) pieces in tau
    hi = np.concatenate([-(a - b) / 2, (a - b) / 2, (a + b) / 2], 1)
    x0 = np.sqrt(np.maximum(dc + lo, 0.0))                                 # clipped to the covered side
    x1 = np.sqrt(np.maximum(dc + hi, 0.0))
    half = 0.5 * (x1 - x0)
    xg, wg = _GL4
    x = x0 + half * (xg + 1)                                               # (n, 3, 4)
    d = x * x
    tau = d - dc
    bb = np.maximum(b, 1e-12)
    rise = np.where(b > 1e-9, (tau + (a + b) / 2) / (a * bb), 0.0)         # the trapezoid's density
    fall = np.where(b > 1e-9, ((a + b) / 2 - tau) / (a * bb), 0.0)
    p = np.concatenate([rise[:, :1], np.broadcast_to(1.0 / a, rise[:, 1:2].shape), fall[:, 2:]], 1)
    w = np.clip(p, 0, None) * 2 * x * half * wg
    n = d.shape[0]
    return d.reshape(n, 12), w.reshape(n, 12)
