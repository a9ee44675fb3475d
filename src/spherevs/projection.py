"""Projection of a sphere: dome-hat contour (eqs 1-6), image ellipse (eq 12), analytic moments.

All functions are batch-first: ``O`` is ``(..., 3)`` (sphere centre, camera frame, m), ``R`` a
scalar or ``(...)`` (radius, m). Moments are ``(gx, gy, n20, n11, n02)`` with ``n_ij = mu_ij / area``
(derivations §4), in normalised coordinates or in pixels.
"""
from __future__ import annotations

import numpy as np

from .geometry import cross, norm, stack, unstack

__all__ = [
    "contour_on_sphere", "ellipse_coefficients", "moments_from_conic", "normalised_moments",
    "moments_to_pixel", "moments_to_normalised", "pixel_moments", "ellipse_points",
    "min_msz_on_contour", "polygon_moments",
]


def _orthonormal_basis(os):
    """Two unit vectors e1, e2 with (e1, e2, os) orthonormal, ``(..., 3)`` each."""
    a = np.where(np.abs(os[..., 0:1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    e1 = cross(os, a)
    e1 /= norm(e1, keepdims=True)
    return e1, cross(os, e1)


def contour_on_sphere(O, R, n=64):
    """Points of the dome-hat contour delta on the unit sphere (eq 6, derivations §2).

    ``ms(t) = sqrt(1 - r^2) os + r (cos t e1 + sin t e2)``, ``t = 2 pi j / n``.

    Returns
    -------
    ndarray, shape (..., n, 3)
    """
    O = np.asarray(O, float)
    d = norm(O, keepdims=True)
    os = O / d
    r = np.asarray(R, float)[..., None] / d
    e1, e2 = _orthonormal_basis(os)
    t = 2 * np.pi * np.arange(n) / n
    c, s = np.cos(t), np.sin(t)
    return (np.sqrt(1 - r * r) * os)[..., None, :] + r[..., None, :] * (
        c[:, None] * e1[..., None, :] + s[:, None] * e2[..., None, :])


def min_msz_on_contour(O, R):
    """Smallest ``msz`` over the dome-hat cap (on delta unless the cap holds -z), ``cos(min(beta + alpha, pi))``.

    derivations §3 (visibility); shape ``(...)``.

    The image is a bounded ellipse iff this exceeds ``-xi``.
    """
    O = np.asarray(O, float)
    d = norm(O)
    beta = np.arccos(np.clip(O[..., 2] / d, -1, 1))
    alpha = np.arcsin(np.clip(np.asarray(R, float) / d, 0, 1))
    return np.cos(np.minimum(beta + alpha, np.pi))


def ellipse_coefficients(O, R, xi=0.0):
    """Coefficients ``(k0, ..., k5)`` of the image conic in normalised coordinates (eq 12).

    ``k0 mx^2 + k1 my^2 + 2 k2 mx my + 2 k3 mx + 2 k4 my + k5 = 0``, with ``D = K_O + xi Oz``.

    Returns
    -------
    ndarray, shape (..., 6)
    """
    O = np.asarray(O, float)
    Ox, Oy, Oz = O[..., 0], O[..., 1], O[..., 2]
    KO = np.sqrt(np.einsum("...i,...i->...", O, O) - np.asarray(R, float) ** 2)
    D = KO + xi * Oz
    c = xi * xi - 1.0
    D2 = D * D
    return np.stack([
        D2 + c * Ox * Ox,
        D2 + c * Oy * Oy,
        c * Ox * Oy,
        Ox * (c * Oz - xi * D),
        Oy * (c * Oz - xi * D),
        D2 + c * Oz * Oz - 2 * xi * Oz * D,
    ], -1)


def moments_from_conic(k):
    """Centre, normalised centred moments and area of the region bounded by a conic (derivations §4).

    ``g = -M^-1 b``, ``kappa = g^T M g - k5``, ``N = (kappa/4) M^-1``, ``a = pi |kappa| / sqrt(det M)``.

    Returns
    -------
    moments : ndarray, shape (..., 5)
        ``(gx, gy, n20, n11, n02)``.
    area : ndarray, shape (...)
    """
    k = np.asarray(k, float)
    k0, k1, k2, k3, k4, k5 = np.moveaxis(k, -1, 0)
    det = k0 * k1 - k2 * k2
    gx = -(k1 * k3 - k2 * k4) / det
    gy = -(k0 * k4 - k2 * k3) / det
    kappa = k0 * gx * gx + 2 * k2 * gx * gy + k1 * gy * gy - k5
    f = kappa / (4 * det)
    area = np.pi * np.abs(kappa) / np.sqrt(np.abs(det))
    return np.stack([gx, gy, f * k1, -f * k2, f * k0], -1), area


def normalised_moments(O, R, xi=0.0):
    """Analytic moments ``(gx, gy, n20, n11, n02)`` of the sphere image, normalised coordinates."""
    return moments_from_conic(ellipse_coefficients(O, R, xi))[0]


def moments_to_pixel(mn, ax, ay, u0, v0):
    """Normalised moments -> pixel moments (inverse of eq 20). ``(..., 5) -> (..., 5)``."""
    mn = np.asarray(mn, float)
    return np.stack([u0 + ax * mn[..., 0], v0 + ay * mn[..., 1],
                     ax * ax * mn[..., 2], ax * ay * mn[..., 3], ay * ay * mn[..., 4]], -1)


def moments_to_normalised(mp, ax, ay, u0, v0):
    """Pixel moments -> normalised moments, eq (20): ``gx = (gxp - u0)/ax``, ``n20 = n20p/ax^2``, ...

    The intrinsics are scalars or arrays ``(...)`` (one per run)."""
    mp = np.asarray(mp, float)
    if np.ndim(ax) == 0 and np.ndim(u0) == 0:
        return (mp - (u0, v0, 0.0, 0.0, 0.0)) / (ax, ay, ax * ax, ax * ay, ay * ay)
    gu, gv, m20, m11, m02 = unstack(mp)
    return stack([(gu - u0) / ax, (gv - v0) / ay, m20 / (ax * ax), m11 / (ax * ay), m02 / (ay * ay)])


def polygon_moments(pts):
    """Moments ``(gx, gy, n20, n11, n02)`` (``n_ij = mu_ij / area``) of polygons ``(..., n, 2)``,
    exact, by Green's theorem (derivations §4)."""
    x, y = pts[..., 0], pts[..., 1]
    x1, y1 = np.roll(x, -1, -1), np.roll(y, -1, -1)
    c = x * y1 - x1 * y
    a = 0.5 * c.sum(-1)
    gx = ((x + x1) * c).sum(-1) / (6 * a)
    gy = ((y + y1) * c).sum(-1) / (6 * a)
    m20 = ((x * x + x * x1 + x1 * x1) * c).sum(-1) / (12 * a)
    m02 = ((y * y + y * y1 + y1 * y1) * c).sum(-1) / (12 * a)
    m11 = ((x * y1 + 2 * x * y + 2 * x1 * y1 + x1 * y) * c).sum(-1) / (24 * a)
    return np.stack([gx, gy, m20 - gx * gx, m11 - gx * gy, m02 - gy * gy], -1)


def pixel_moments(O, R, camera):
    """Analytic pixel moments of the sphere image for a unified (or perspective) camera."""
    return moments_to_pixel(normalised_moments(O, R, camera.xi), camera.ax, camera.ay,
                            camera.u0, camera.v0)


def ellipse_points(moments, n=128):
    """Points of the ellipse with moments ``(gx, gy, n20, n11, n02)`` (any units), ``(..., n, 2)``.

    The boundary is ``g + A (cos t, sin t)`` with ``A A^T = 4 N`` (Cholesky factor): semi-axes
    ``2 sqrt(eig(N))``.
    """
    m = np.asarray(moments, float)
    a11 = np.sqrt(4 * m[..., 2])
    a21 = 4 * m[..., 3] / a11
    a22 = np.sqrt(np.maximum(4 * m[..., 4] - a21 * a21, 0.0))
    t = 2 * np.pi * np.arange(n) / n
    c, s = np.cos(t), np.sin(t)
    x = m[..., 0, None] + a11[..., None] * c
    y = m[..., 1, None] + a21[..., None] * c + a22[..., None] * s
    return np.stack([x, y], -1)
