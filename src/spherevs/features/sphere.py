"""The paper's features for a sphere: s = O/R (eqs 7, 13-16) and sp = (rho, theta, sz) (eq 17).

Batch-first; ``s`` is ``(..., 3)``, moments ``(..., 5)`` = ``(gx, gy, n20, n11, n02)``.
"""
from __future__ import annotations

import numpy as np

from ..geometry import skew, stack, unstack

__all__ = ["s_from_moments", "s_from_directions", "interaction_s", "pinv_s_times",
           "sp_from_s", "s_from_sp", "interaction_sp", "sp_error", "wrap_angle", "pinv_sp_times"]


def s_from_moments(mn, xi=0.0, h2="paper"):
    """Feature ``s = O/R`` from the normalised moments of the image ellipse (eqs 13-16).

    Parameters
    ----------
    mn : array_like, shape (..., 5)
        ``(gx, gy, n20, n11, n02)``, normalised coordinates, ``n_ij = mu_ij / area``.
    xi : float
        Mirror parameter in [0, 1] (0: perspective).
    h2 : {"paper", "lambda_min"}
        ``"paper"``: eq (13), ``(gx^2 + gy^2) / (4 n20 gy^2 + 4 n02 gx^2 - 8 n11 gx gy)``, with the
        isotropic limit ``1 / (2 (n20 + n02))`` at g = 0 (as ViSP does); ``"lambda_min"``:
        ``1 / (4 lambda_min(N))`` (exact, derivations §5).

    Returns
    -------
    ndarray, shape (..., 3)
    """
    gx, gy, n20, n11, n02 = unstack(mn)
    if h2 == "paper":
        num = gx * gx + gy * gy
        den = 4 * n20 * gy * gy + 4 * n02 * gx * gx - 8 * n11 * gx * gy
        c = num == 0   # at g = 0 the isotropic limit 1 / (2 (n20 + n02)) (T4), without a branch
        H2 = (num + c / (2 * (n20 + n02))) / (den + c)                             # (13)
    elif h2 == "lambda_min":
        lmin = 0.5 * (n20 + n02) - np.sqrt(0.25 * (n20 - n02) ** 2 + n11 * n11)
        H2 = 1.0 / (4 * lmin)                                                    # derivations §5
    else:
        raise ValueError(f"h2: expected 'paper' or 'lambda_min', got {h2!r}")
    h1 = np.sqrt(H2 + 1 - xi * xi)                                               # (13), T1
    sx = gx * H2 / h1
    sy = gy * H2 / h1
    rho2 = sx * sx + sy * sy
    sz = (H2 + 1 - xi * xi * rho2) / (h1 + xi * np.sqrt(H2 + (1 - xi * xi) * rho2))  # (15) rationalised
    return stack([sx, sy, sz])


def s_from_directions(ms):
    """Feature ``s`` from contour points lifted to the unit sphere, by a plane fit (derivations §12.2).

    Total least squares plane ``n^T ms = d`` (``d > 0``); ``os = n``, ``r = sqrt(1 - d^2)``,
    ``s = n / sqrt(1 - d^2)``. Valid for any central camera.

    Parameters
    ----------
    ms : array_like, shape (..., n, 3)
        At least 3 unit vectors on the dome-hat contour.

    Returns
    -------
    ndarray, shape (..., 3)
    """
    ms = np.asarray(ms, float)
    c = ms.mean(axis=-2)
    X = ms - c[..., None, :]
    _, vecs = np.linalg.eigh(np.einsum("...ki,...kj->...ij", X, X))
    n = vecs[..., :, 0]
    d = np.einsum("...i,...i->...", n, c)
    n = np.where(d[..., None] < 0, -n, n)
    d = np.abs(d)
    return n / np.sqrt(1 - d * d)[..., None]


def interaction_s(s, R):
    """``Ls = [-(1/R) I3, [s]x]`` (eq 8). ``(..., 3) -> (..., 3, 6)``."""
    s = np.asarray(s, float)
    Rr = np.asarray(R, float)
    L = np.zeros(s.shape[:-1] + (3, 6))
    L[..., :3, :3] = -np.eye(3) / Rr[..., None, None]
    L[..., :3, 3:] = skew(s)
    return L


def pinv_s_times(s, R, e):
    """``Ls(s, R)^+ e`` in closed form (eq 21), no matrix inverse.

    ``Ls^+ = [-(R r^2/(r^2 + R^2)) (R^2 s s^T + I3); -(R^2 r^2/(r^2 + R^2)) [s]x]``, ``r = 1/|s|``.

    Returns
    -------
    ndarray, shape (..., 6)
    """
    sx, sy, sz = unstack(s)
    ex, ey, ez = unstack(e)
    r2 = 1.0 / (sx * sx + sy * sy + sz * sz)
    c = r2 / (r2 + R * R)
    a, b = -R * c, -R * R * c
    k = R * R * (sx * ex + sy * ey + sz * ez)
    return stack([a * (k * sx + ex), a * (k * sy + ey), a * (k * sz + ez),            # (21), v
                  b * (sy * ez - sz * ey), b * (sz * ex - sx * ez), b * (sx * ey - sy * ex)])  # (21), w


def sp_from_s(s):
    """``sp = (rho, theta, sz)``, ``rho = sqrt(sx^2 + sy^2)``, ``theta = atan2(sy, sx)`` (eq 17, T6)."""
    s = np.asarray(s, float)
    return np.stack([np.hypot(s[..., 0], s[..., 1]), np.arctan2(s[..., 1], s[..., 0]), s[..., 2]], -1)


def s_from_sp(sp):
    """Inverse of :func:`sp_from_s`."""
    sp = np.asarray(sp, float)
    return np.stack([sp[..., 0] * np.cos(sp[..., 1]), sp[..., 0] * np.sin(sp[..., 1]), sp[..., 2]], -1)


def wrap_angle(a):
    """Angle wrapped to (-pi, pi]."""
    w = np.pi - np.mod(np.pi - np.asarray(a, float), 2 * np.pi)
    return w + 2 * np.pi * (w <= -np.pi)   # np.mod may round up to 2 pi (a just above pi): -pi -> pi


def sp_error(sp, sp_star):
    """``sp - sp*`` with the theta error wrapped to (-pi, pi]."""
    e = np.asarray(sp, float) - np.asarray(sp_star, float)
    e[..., 1] = wrap_angle(e[..., 1])
    return e


def lsp_terms(rho, c, sn, sz, iR):
    """The entries of ``Lsp`` (eq 18) that are neither 0 nor -1, from ``rho``, ``cos(theta)``,
    ``sin(theta)``, ``sz`` and ``1/R``: row 0 ``(-c/R, -sn/R, ., sn sz, -c sz, .)``, row 1
    ``(sn/(R rho), -c/(R rho), ., c sz/rho, sn sz/rho, -1)``, row 2 ``(., ., -1/R, -rho sn, rho c, .)``.
    Plain arithmetic: the one description of eq 18 for :func:`interaction_sp` (arrays) and the
    compiled kernel (floats)."""
    return (-c * iR, -sn * iR, sn * sz, -c * sz,
            sn * iR / rho, -c * iR / rho, c * sz / rho, sn * sz / rho,
            -iR, -rho * sn, rho * c)


def interaction_sp(sp, R):
    """``Lsp`` (eq 18) at ``sp = (rho, theta, sz)``. ``(..., 3) -> (..., 3, 6)``."""
    sp = np.asarray(sp, float)
    R = np.asarray(R, float)
    rho, th, sz = np.moveaxis(sp, -1, 0)
    z = np.zeros_like(rho)
    a00, a01, a03, a04, a10, a11, a13, a14, a22, a23, a24 = lsp_terms(
        rho, np.cos(th), np.sin(th), sz, np.broadcast_to(1.0 / R, rho.shape))
    rows = [[a00, a01, z, a03, a04, z], [a10, a11, z, a13, a14, z - 1], [z, z, a22, a23, a24, z]]
    return np.stack([np.stack(r, -1) for r in rows], -2)


def pinv_sp_times(sp, R, e):
    """``Lsp(sp, R)^+ e`` in closed form: ``Lsp = Tp Ls`` with ``Tp = d sp / d s`` invertible, so
    ``Lsp^+ = Ls^+ Tp^-1`` (derivations §6) and eq (21) applies. Returns ``(..., 6)``."""
    sp = np.asarray(sp, float)
    e = np.asarray(e, float)
    rho, th = sp[..., 0], sp[..., 1]
    c, sn = np.cos(th), np.sin(th)
    es = np.stack([c * e[..., 0] - rho * sn * e[..., 1], sn * e[..., 0] + rho * c * e[..., 1], e[..., 2]], -1)
    return pinv_s_times(s_from_sp(sp), R, es)
