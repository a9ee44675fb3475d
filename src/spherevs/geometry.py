"""Rigid-body geometry, batch-first.

Every function accepts arrays with any number of leading batch dimensions: a vector is ``(..., 3)``,
a rotation ``(..., 3, 3)``, a homogeneous pose ``(..., 4, 4)`` and a twist ``(..., 6)`` ordered
``(v, w)`` in the current camera frame (derivations §1).
"""
from __future__ import annotations

import numpy as np

from .interop import as_pose

__all__ = [
    "unstack", "stack", "skew", "cross", "norm", "exp_so3", "exp_se3", "thetau", "inv_pose", "make_pose", "check_pose",
    "apply_twist_to_point", "apply_inverse_twist", "exp_parts",
]

def unstack(x):
    """Components of ``x`` ``(..., n)`` along the last axis, each ``(...)``.

    A single vector gives numpy scalars, whose arithmetic is several times cheaper than that of
    0-d arrays: this keeps one batch-first formula fast for one control step.
    """
    x = np.asarray(x, float)
    return tuple(x) if x.ndim == 1 else tuple(np.moveaxis(x, -1, 0))


def stack(components):
    """Inverse of :func:`unstack`: ``n`` arrays ``(...)`` -> ``(..., n)``."""
    if np.ndim(components[0]) == 0 and all(np.ndim(c) == 0 for c in components):
        return np.array(components, dtype=float)
    return np.stack(np.broadcast_arrays(*components), -1)


def skew(a):
    """Skew matrix ``[a]x`` with ``[a]x b = a x b``.

    Parameters
    ----------
    a : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    a = np.asarray(a, dtype=float)
    S = np.zeros(a.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -a[..., 2], a[..., 1]
    S[..., 1, 0], S[..., 1, 2] = a[..., 2], -a[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -a[..., 1], a[..., 0]
    return S


def cross(a, b):
    """``a x b`` for ``(..., 3)`` arrays (``np.cross`` without its axis handling: cheaper in loops)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def norm(a, keepdims=False):
    """Euclidean norm over the last axis (``np.linalg.norm`` without its generality)."""
    a = np.asarray(a, float)
    return np.sqrt(np.einsum("...i,...i->...", a, a))[..., None] if keepdims else \
        np.sqrt(np.einsum("...i,...i->...", a, a))


def _so3_coeffs(theta):
    """sin(t)/t, (1-cos t)/t^2, (t - sin t)/t^3, exact with Taylor series near 0."""
    t2 = theta * theta
    small = theta < 1e-4
    ts = np.where(small, 1.0, theta)
    a = np.where(small, 1 - t2 / 6 + t2 * t2 / 120, np.sin(ts) / ts)
    b = np.where(small, 0.5 - t2 / 24 + t2 * t2 / 720, 2 * (np.sin(ts / 2) / ts) ** 2)  # (1-cos t)/t^2
    c = np.where(small, 1 / 6 - t2 / 120 + t2 * t2 / 5040, (ts - np.sin(ts)) / ts**3)
    return a, b, c


def exp_so3(p):
    """Rotation ``exp([p]x)`` of a rotation vector (Rodrigues).

    Parameters
    ----------
    p : array_like, shape (..., 3)
        Rotation vector theta*u, rad.

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    p = np.asarray(p, dtype=float)
    theta = norm(p)
    a, b, _ = _so3_coeffs(theta)
    K = skew(p)
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def exp_parts(twist, dt):
    """``(Rd, td)`` of ``exp_SE3(dt v, dt w)`` with ``[p]x^2 = p p^T - |p|^2 I`` (no matrix products)."""
    twist = np.asarray(twist, dtype=float) * np.asarray(dt, dtype=float)[..., None]
    v, p = twist[..., :3], twist[..., 3:]
    t2 = np.einsum("...i,...i->...", p, p)
    a, b, c = _so3_coeffs(np.sqrt(t2))
    K = skew(p)
    ppT = p[..., :, None] * p[..., None, :]
    eye = np.eye(3)
    R = (1 - b * t2)[..., None, None] * eye + a[..., None, None] * K + b[..., None, None] * ppT
    # V = I + b K + c K^2, applied to v: v + b (p x v) + c (p (p.v) - |p|^2 v)
    pv = np.einsum("...i,...i->...", p, v)[..., None]
    td = v + b[..., None] * cross(p, v) + c[..., None] * (p * pv - t2[..., None] * v)
    return R, td


def exp_se3(twist, dt=1.0):
    """SE(3) exponential of a twist held constant for ``dt`` seconds (derivations §1).

    ``(Rd, td) = exp_SE3(dt v, dt w)``, ``Rd = exp([dt w]x)``, ``td = V(dt w) dt v`` with
    ``V(p) = I + (1-cos|p|)/|p|^2 [p]x + (|p|-sin|p|)/|p|^3 [p]x^2`` -- identical to ViSP's
    ``vpExponentialMap::direct``.

    Parameters
    ----------
    twist : array_like, shape (..., 6)
        ``(v, w)`` in m/s and rad/s, expressed in the frame being moved.
    dt : float or array_like, shape (...)
        Duration, s.

    Returns
    -------
    ndarray, shape (..., 4, 4)
        Homogeneous transform ``c(k) M c(k+1)``.
    """
    R, td = exp_parts(twist, dt)
    out = np.zeros(R.shape[:-2] + (4, 4))
    out[..., :3, :3] = R
    out[..., :3, 3] = td
    out[..., 3, 3] = 1.0
    return out


def apply_inverse_twist(M, twist, dt, parts=None):
    """``exp_SE3(dt twist)^-1 M`` for poses ``M`` ``(..., 4, 4)``: ``[Rd^T R, Rd^T (t - td)]``.

    ``parts``: ``(Rd, td)`` if already computed (see :func:`exp_parts`)."""
    Rd, td = exp_parts(twist, dt) if parts is None else parts
    out = np.empty_like(M)
    RdT = np.swapaxes(Rd, -1, -2)
    out[..., :3, :3] = RdT @ M[..., :3, :3]
    out[..., :3, 3] = np.einsum("...ij,...j->...i", RdT, M[..., :3, 3] - td)
    out[..., 3, :] = (0.0, 0.0, 0.0, 1.0)
    return out


def thetau(Rm):
    """Rotation vector ``theta u`` of a rotation matrix (log of SO(3)), theta in [0, pi].

    Exact near 0 (series) and near pi (axis from the symmetric part), batch-first.

    Parameters
    ----------
    Rm : array_like, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (..., 3)
    """
    Rm = np.asarray(Rm, dtype=float)
    tr = np.trace(Rm, axis1=-2, axis2=-1)
    w = 0.5 * np.stack([Rm[..., 2, 1] - Rm[..., 1, 2],
                        Rm[..., 0, 2] - Rm[..., 2, 0],
                        Rm[..., 1, 0] - Rm[..., 0, 1]], -1)   # sin(theta) u
    sin_t = norm(w)
    cos_t = np.clip(0.5 * (tr - 1.0), -1.0, 1.0)
    theta = np.arctan2(sin_t, cos_t)
    # regular and small-angle branch: theta u = theta / sin(theta) * w
    small = sin_t < 1e-12
    ratio = np.where(small, 1.0 + theta**2 / 6.0, theta / np.where(small, 1.0, sin_t))
    out = ratio[..., None] * w
    # near pi: sin(theta) is small and loses the axis; use R + R^T = 2 cos I + 2(1-cos) u u^T
    near_pi = cos_t < -0.9
    if np.any(near_pi):
        S = 0.5 * (Rm + np.swapaxes(Rm, -1, -2)) - cos_t[..., None, None] * np.eye(3)
        S = S / np.where(near_pi, 1.0 - cos_t, 1.0)[..., None, None]   # = u u^T (where near_pi)
        diag = np.diagonal(S, axis1=-2, axis2=-1)
        i = np.argmax(diag, axis=-1)
        col = np.take_along_axis(S, i[..., None, None].repeat(3, -1), axis=-1)[..., 0]
        u = col / np.sqrt(np.maximum(np.take_along_axis(diag, i[..., None], -1), 1e-300))
        # sign of u from the antisymmetric part (sin(theta) u = w), exact up to theta = pi
        sgn = np.where(np.einsum("...i,...i->...", u, w) < 0, -1.0, 1.0)
        u = u * sgn[..., None]
        out = np.where(near_pi[..., None], theta[..., None] * u, out)
    return out


def make_pose(R=None, t=None):
    """Homogeneous pose from a rotation ``(..., 3, 3)`` and a translation ``(..., 3)``."""
    t = np.zeros(3) if t is None else np.asarray(t, dtype=float)
    R = np.broadcast_to(np.eye(3), t.shape[:-1] + (3, 3)) if R is None else np.asarray(R, float)
    shape = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    M = np.zeros(shape + (4, 4))
    M[..., :3, :3] = R
    M[..., :3, 3] = t
    M[..., 3, 3] = 1.0
    return M


def inv_pose(M):
    """Inverse of homogeneous poses ``(..., 4, 4)``."""
    M = np.asarray(M, dtype=float)
    Rt = np.swapaxes(M[..., :3, :3], -1, -2)
    out = np.zeros_like(M)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, M[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def check_pose(M, name="pose", tol=1e-6):
    """Validate one rigid 4x4 pose at the public boundary.

    ``M`` may be anything :func:`spherevs.interop.as_pose` accepts (numpy, spatialmath ``SE3``, scipy
    ``RigidTransform``, ViSP ``HomogeneousMatrix``).

    Returns
    -------
    ndarray, shape (4, 4), float64

    Raises
    ------
    ValueError
        Naming ``name`` when ``M`` is not 4x4, not finite, or not a rigid transform.
    """
    M = as_pose(M, name, check=False)
    if M.shape != (4, 4):
        raise ValueError(f"{name}: expected a 4x4 matrix, got shape {M.shape}")
    return as_pose(M, name, tol=tol)


def apply_twist_to_point(X, twist, dt):
    """Point fixed in the world seen from the camera after it applied ``twist`` for ``dt``.

    ``X' = Rd^T (X - td)`` (derivations §1). Shapes ``(..., 3)``, ``(..., 6)``.
    """
    D = exp_se3(twist, dt)
    Rd, td = D[..., :3, :3], D[..., :3, 3]
    return np.einsum("...ji,...j->...i", Rd, np.asarray(X, float) - td)
