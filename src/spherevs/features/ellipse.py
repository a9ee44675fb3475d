"""Baseline: the five ellipse moments (gx, gy, n20, n11, n02) of a sphere's perspective image.

Interaction matrix of Chaumette (T-RO 2004), as ViSP's ``vpFeatureEllipse``, for normalised centred
moments ``n_ij = mu_ij / area``. The contour of a sphere's image is the image of the planar limb
circle, in the plane ``1/Z = A x + B y + C`` with ``(A, B, C) = O / (|O|^2 - R^2)``.
"""
from __future__ import annotations

import numpy as np

from .sphere import s_from_moments

__all__ = ["limb_plane", "ellipse_terms", "interaction_ellipse"]


def limb_plane(s, R):
    """``(A, B, C) = O / K_O^2`` of the limb plane, from ``s = O/R`` and ``R``. ``(..., 3)``."""
    s = np.asarray(s, float)
    R = np.asarray(R, float)
    return s / (R * (np.einsum("...i,...i->...", s, s) - 1.0))[..., None]


def ellipse_terms(xg, yg, n20, n11, n02, A, B, C):
    """The 30 entries (row by row) of the interaction matrix of ``(gx, gy, n20, n11, n02)`` (Chaumette,
    T-RO 2004; ViSP's ``vpFeatureEllipse``) at the moments and the limb plane ``(A, B, C)``. Plain
    arithmetic: the one description for :func:`interaction_ellipse` (arrays) and the compiled kernel
    (floats, :mod:`spherevs.fast6`)."""
    iZ = A * xg + B * yg + C            # 1/Zg
    z = 0.0
    return (-iZ, z, xg * iZ + 4 * (A * n20 + B * n11), xg * yg + 4 * n11, -(1 + xg * xg + 4 * n20), yg,
            z, -iZ, yg * iZ + 4 * (A * n11 + B * n02), 1 + yg * yg + 4 * n02, -xg * yg - 4 * n11, -xg,
            -2 * (A * n20 + B * n11), z, 2 * ((iZ + A * xg) * n20 + B * xg * n11),
            2 * (yg * n20 + xg * n11), -4 * xg * n20, 2 * n11,
            -(A * n11 + B * n02), -(A * n20 + B * n11), A * yg * n20 + (3 * iZ - C) * n11 + B * xg * n02,
            3 * yg * n11 + xg * n02, -yg * n20 - 3 * xg * n11, n02 - n20,
            z, -2 * (A * n11 + B * n02), 2 * ((iZ + B * yg) * n02 + A * yg * n11),
            4 * yg * n02, -2 * (yg * n11 + xg * n02), -2 * n11)


def interaction_ellipse(mn, R):
    """Interaction matrix of ``(gx, gy, n20, n11, n02)`` for a sphere of radius ``R`` (perspective).

    The limb plane is estimated from the moments themselves (``s`` by eq 16) and ``R``; the entries
    are :func:`ellipse_terms`.

    Parameters
    ----------
    mn : array_like, shape (..., 5)
    R : float or array_like, shape (...)

    Returns
    -------
    ndarray, shape (..., 5, 6)
    """
    mn = np.asarray(mn, float)
    xg, yg, n20, n11, n02 = np.moveaxis(mn, -1, 0)
    A, B, C = np.moveaxis(limb_plane(s_from_moments(mn, 0.0), R), -1, 0)
    terms = np.broadcast_arrays(*ellipse_terms(xg, yg, n20, n11, n02, A, B, C))
    return np.stack(terms, -1).reshape(terms[0].shape + (5, 6))
