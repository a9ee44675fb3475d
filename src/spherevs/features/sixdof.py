"""Six-DOF features from a marked sphere (Section V; derivations §8-10).

* cRo from the image of s and the marks: special sphere (two points on the surface, eqs 29-37 with
  the sign of eq 36 corrected, sigma = -1) and CC target (a point and a tangent vector);
* ``sn = (s, theta u)`` of ``c*Rc`` (eqs 27-28), ``st = (s* - c*Rc s, theta u)`` (eqs 38-39);
* ``scc = (r, os, zeta)`` of Cowan & Chang (eqs 25-26), ``zeta = theta u (V V*^T)``, with the exact
  interaction matrix (derivations §9: the left factor ``J_l^-1(zeta)`` that the printed row omits).

Marks are unit vectors ``p`` ``(..., 3)`` of their image points lifted to the sphere. All functions
are batch-first.
"""
from __future__ import annotations

import numpy as np

from ..geometry import cross, exp_so3, norm, skew, thetau

__all__ = ["mark_depths", "points_over_R", "cRo_from_marks", "cowan_chang_V", "L_omega", "J_l_inv",
           "interaction_sn", "interaction_st", "interaction_scc", "omega_translation"]


def _dot(a, b):
    return np.einsum("...i,...i->...", a, b)


def _unit(a):
    return a / norm(a, keepdims=True)


def mark_depths(s, p):
    """``|P|/R = K/r`` of marks on the sphere (eqs 31-32, sigma = -1) and their validity.

    ``K = cos(phi) - sqrt(r^2 - sin^2(phi))`` with ``cos(phi) = os^T p``; valid iff
    ``r^2 > sin^2(phi)`` (the mark projects strictly inside the dome; otherwise the root is invalid
    and no value is computed from it: the returned depth is NaN).

    Parameters
    ----------
    s : ndarray (..., 3)
    p : ndarray (..., 3) or (..., m, 3)

    Returns
    -------
    depth : ndarray (...) or (..., m)
    valid : ndarray of bool, same shape
    """
    s = np.asarray(s, float)
    p = np.asarray(p, float)
    if p.ndim == s.ndim + 1:
        s = s[..., None, :]
    n = norm(s)
    r = 1.0 / n
    cphi = _dot(s, p) * r
    root = r * r - 1.0 + cphi * cphi                        # r^2 - sin^2(phi)
    valid = root > 0
    K = np.where(valid, cphi - np.sqrt(np.where(valid, root, 0.0)), np.nan)   # (32), T12
    return K / r, valid


def points_over_R(s, p1, p2, kind):
    """Marks' positions over R in the camera frame, ``(P1/R, P2/R)``, and their validity.

    ``kind = "special"`` (or ``"ellipsoid"``, modelled as a special sphere): both on the sphere,
    ``P_i/R = (K_i/r) p_i`` (eqs 32, 34).
    ``kind = "cc"``: P1 on the sphere, P3 off it on the tangent through P1:
    ``mu = ((P1/R)^T r3) / (p3^T r3)``, ``P3/R = mu p3`` with ``r3 = s - P1/R`` (derivations §8.2).
    """
    d1, ok1 = mark_depths(s, p1)
    P1 = d1[..., None] * p1
    if kind in ("special", "ellipsoid"):
        d2, ok2 = mark_depths(s, p2)
        return P1, d2[..., None] * p2, ok1 & ok2
    r3 = s - P1                                                                   # (33), R r3 = O - P1
    mu = _dot(P1, r3) / _dot(p2, r3)
    return P1, mu[..., None] * p2, ok1 & np.isfinite(mu) & (mu > 0)


def cRo_from_marks(s, p1, p2, kind):
    """Object orientation ``cRo = [r1 r2 r3]`` from s and the marks (eqs 29-37; derivations §8.1-8.2).

    ``r3 = (O - P1)/R``; special sphere ``r2 = unit(Phi_r3 a12)`` with ``a12 = P2 - P1`` (eq 36 with
    the corrected sign, T10); CC target ``r2 = unit(P3 - P1)``; ``r1 = r2 x r3``.

    Returns
    -------
    cRo : ndarray (..., 3, 3)
    valid : ndarray (...) of bool
    """
    P1, P2, ok = points_over_R(s, p1, p2, kind)
    r3 = s - P1                                                                   # (33)
    a = P2 - P1                                                                   # (36) a12/R or a13/R
    r2 = _unit(a - _dot(a, r3)[..., None] * r3)                                   # (37), T11
    r1 = cross(r2, r3)
    return np.stack([r1, r2, r3], -1), ok


def cowan_chang_V(p1, p2):
    """``V = [v1 v2 v3]`` (columns) of eq (25): ``v1 = p1``, ``v2 = unit(Phi_v1 p2)``, ``v3 = v1 x v2``."""
    v1 = np.asarray(p1, float)
    v2 = _unit(p2 - _dot(v1, p2)[..., None] * v1)
    return np.stack([v1, v2, cross(v1, v2)], -1)


def _sinc_coeff(tu):
    """``K = [theta u]x`` and ``c(theta)/theta^2`` with ``c = 1 - sinc(theta)/sinc^2(theta/2)`` (series near 0).

    ``c = 1 - (theta/2) cot(theta/2)``: the same value as ``1 - theta sin(theta)/(2(1 - cos theta))``
    without the rounding of ``1 - cos theta`` (which made ``c/theta^2`` wrong by up to 600% just above
    the series threshold).
    """
    tu = np.asarray(tu, float)
    t = norm(tu)
    small = t < 1e-4
    ts = np.where(small, 1.0, t)
    c = np.where(small, 1 / 12 + t * t / 720,
                 (1 - 0.5 * ts / np.tan(0.5 * ts)) / (ts * ts))
    return skew(tu), c[..., None, None]


def L_omega(tu):
    """``L_omega = I3 + (theta/2)[u]x + (1 - sinc(theta)/sinc^2(theta/2))[u]x^2`` (eq 28, + sign, T13):
    ``d(theta u)/dt = L_omega w`` for theta u of ``c*Rc``."""
    K, c = _sinc_coeff(tu)
    return np.eye(3) + 0.5 * K + c * (K @ K)


def J_l_inv(tu):
    """``J_l^-1(theta u) = I3 - (theta/2)[u]x + (1 - sinc/sinc^2)[u]x^2``: ``d(zeta)/dt = J_l^-1 Omega``
    for a rotation ``exp([zeta]x)`` whose rate is ``[Omega]x`` on the left (derivations §9)."""
    K, c = _sinc_coeff(tu)
    return np.eye(3) - 0.5 * K + c * (K @ K)


def interaction_sn(sn, R):
    """``Lsn = [[-(1/R) I3, [s]x], [0, L_omega]]`` (eq 27), ``(..., 6) -> (..., 6, 6)``."""
    sn = np.asarray(sn, float)
    L = np.zeros(sn.shape[:-1] + (6, 6))
    L[..., :3, :3] = -np.eye(3) / np.asarray(R, float)[..., None, None]
    L[..., :3, 3:] = skew(sn[..., :3])
    L[..., 3:, 3:] = L_omega(sn[..., 3:])
    return L


def interaction_st(st, R):
    """``L(st, theta u) = [[(1/R) c*Rc, 0], [0, L_omega]]`` (eq 39), c*Rc = exp(theta u)."""
    st = np.asarray(st, float)
    L = np.zeros(st.shape[:-1] + (6, 6))
    L[..., :3, :3] = exp_so3(st[..., 3:]) / np.asarray(R, float)[..., None, None]
    L[..., 3:, 3:] = L_omega(st[..., 3:])
    return L


def omega_translation(P1, P2):
    """Translational part ``Omega_v`` (3x3) of the rate of ``V``: ``Omega = Omega_v v - w``.

    ``V`` is built from the directions of two fixed points P1, P2 (camera frame, any common unit);
    ``d/dt V = [Omega]x V``. With ``v1 = P1/|P1|`` and ``u = Phi_v1 P2``:
    ``v1' = D1 v``, ``D1 = -Phi_v1/|P1|``; ``u' = U v``, ``U = -I3 - (v1^T P2) D1 - v1 P2^T D1 + v1 v1^T``;
    ``v2' = D2 v``, ``D2 = Phi_v2 U / |u|``; ``v3' = (-[v2]x D1 + [v1]x D2) v``;
    ``Omega_v = (1/2) sum_i [v_i]x D_i``. For the CC target it equals derivations §9's
    ``(1/|P1|)(alpha' v1 v3^T + v2 v3^T - v3 v2^T)``. Divide by the length unit (R) for P/R inputs.
    """
    P1 = np.asarray(P1, float)
    P2 = np.asarray(P2, float)
    n1 = norm(P1)[..., None, None]
    v1 = P1 / n1[..., 0]
    eye = np.eye(3)
    Phi1 = eye - v1[..., :, None] * v1[..., None, :]
    D1 = -Phi1 / n1
    u = P2 - _dot(v1, P2)[..., None] * v1
    nu = norm(u)[..., None, None]
    v2 = u / nu[..., 0]
    U = (-eye - _dot(v1, P2)[..., None, None] * D1 - v1[..., :, None] * (P2[..., None, :] @ D1)
         + v1[..., :, None] * v1[..., None, :])
    D2 = (eye - v2[..., :, None] * v2[..., None, :]) @ U / nu
    S1, S2 = skew(v1), skew(v2)
    D3 = -S2 @ D1 + S1 @ D2
    return 0.5 * (S1 @ D1 + S2 @ D2 + skew(cross(v1, v2)) @ D3)


def interaction_scc(scc, R, P1, P2):
    """Exact interaction matrix of ``scc = (r, os, zeta)`` (derivations §9), ``(..., 7, 6)``.

    Parameters
    ----------
    scc : ndarray (..., 7)
    R : float
        Sphere radius (or its estimate), m.
    P1, P2 : ndarray (..., 3)
        Positions over R of the marks (P1 and P3 for the CC target), camera frame.
    """
    scc = np.asarray(scc, float)
    Rr = np.asarray(R, float)[..., None, None]
    r = scc[..., 0, None, None]
    os = scc[..., 1:4]
    L = np.zeros(scc.shape[:-1] + (7, 6))
    L[..., 0:1, :3] = (r * r / Rr) * os[..., None, :]                           # r' = (r^2/R) os^T v
    L[..., 1:4, :3] = -(r / Rr) * (np.eye(3) - os[..., :, None] * os[..., None, :])
    L[..., 1:4, 3:] = skew(os)                                                  # os' = ... + [os]x w
    J = J_l_inv(scc[..., 4:])
    L[..., 4:, :3] = J @ omega_translation(P1, P2) / Rr                         # zeta' = J_l^-1 Omega
    L[..., 4:, 3:] = -J
    return L


def zeta_of(V, V_star):
    """``zeta = theta u (V V*^T)`` (eq 25)."""
    return thetau(V @ np.swapaxes(V_star, -1, -2))
