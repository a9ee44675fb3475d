"""Optional compiled kernel (numba, extra ``spherevs[fast]``): the one batched loop of every
compiled scenario.

It runs the same step as :func:`spherevs.simulation.run_batch` for the 3-DOF feature sets ``s``
(eq 7, law with the closed-form ``Ls^+`` (21)) and ``sp`` (eq 17, ``Lsp^+ = Ls^+ Tp^-1``), and the
six-DOF sets ``sn``, ``st`` (eqs 27-28, 38-40) and ``scc`` (eqs 25-26, derivations §9) on a CC
target or a special sphere:

* the analytic image of the sphere by the unified model (eqs 12, 20), or for the contour cameras
  (fisheye, double sphere, EUCM) its sampled contour, and the pixels of the two marks, every point
  projected (and lifted) by the camera classes' own equations (``cameras.unified_image``,
  ``fisheye_image``, ...: ``fast._cam_image``, ``fast._cam_lift``), with the visibility of the sphere
  and of each mark exactly as ``spherevs.measurement`` decides it (hidden, outside the image or the
  lens's field, in the dead zone);
* optional pixel noise (``fast.run_steps`` draws what ``simulation.observe`` draws): the contour
  sampled (eq 6), each point and mark moved, the noisy polygon's moments (derivations §12.4);
* s from the moments with the estimated intrinsics (eqs 20, 13-16, the paper's h2), or by the
  contour route (the contour lifted with the estimated intrinsics, the plane fit: derivations
  §12.2); the marks lifted to the unit sphere, the eq-32 roots (an invalid root ends the run as
  the NumPy path does);
* cRo from the marks (eqs 29-37) and theta u of ``c*Rc`` (sn, st), or ``V`` and zeta (scc);
* the exact interaction matrix at the current or desired features or their mean, and ``L^+ e`` by
  the NumPy path's linear solves (block solve (40) for sn/st at the current features, else a
  6x6 LU solve of ``L`` (n = 6) or of the normal equations ``L^T L`` (scc, n = 7));
* the law (19), a constant, per-run or adaptive gain, optional ViSP saturation, and the SE(3)
  update of ``vpSimulatorCamera``.

Covered: summary or trace recording, every camera model (unified or perspective with or without
radial-tangential distortion and dead zone, fisheye, double sphere, EUCM: ``fast.camera_vector``),
the classical law, a free camera; ``sp`` with the mean ``L^`` by ``L^T (L L^T)^-1 e``;
``sr`` (Cowan and Chang's, current or desired ``L^``) by ``Lsr^+ = Ls^+ T^+`` in closed form.
Not covered (the NumPy path runs them): the feature set ``ellipse``, ``sr`` with the mean, the QP law
(:mod:`spherevs.fastqp`), the arm plant and the image loop. ``run_batch`` dispatches here when
:func:`applies` says so; ``tests/test_fast6.py`` and ``tests/test_fast.py`` check it against the
NumPy path (to 1e-12; 1e-10 where the NumPy path's LAPACK calls, eigh or solve, round otherwise and
the loop carries it; sp with the mean ``L^`` to 1e-10, 1e-8 with noise).

The kernel is serial over a slice of runs (``fast.run_chunks`` threads the slices: a numba parfor
doubles the first-use compile time) and every helper has one call site per caller where it could
(each call site is one more inlined copy to compile). The first-use compile is mostly numba's
lowering and typing, in proportion to the code (array subscripts cost most, about three scalar
operations each); so the helpers have no CPython or C wrapper and no cache of their own
(``fast.HELPER_OPTIONS``), a slice allocates one flat scratch array, no call passes a literal int
(a literal is a signature of its own), and min/max/np.zeros are written out (numba compiles an
overload for each).

The sums follow NumPy's own order (``einsum``'s two SIMD lanes, the fused multiply-adds of the
BLAS behind ``@``, in-order sums over strided views), so that the image and the features at a pose
are NumPy's to the last bits (up to libm's sin/tan/atan2); only the linear solves (LAPACK there)
differ by rounding. Near the singularity of ``Lscc`` (cond(L^T L) up to 1e13 in the Table I runs
that lose the mark) that rounding is all the NumPy result is made of: there both give the same
outcome, not the same digits.
"""
from __future__ import annotations

import math

import numpy as np

try:
    import numba
except ImportError:           # the NumPy path serves everywhere
    numba = None

from .cameras import unified_lift
from .fast import _coeffs as _so3_coeffs  # helpers jitted below
from .fast import (MODES, _cam_image, _cam_lift, _contour_centre, _contour_pixels, _contour_visibility, _edot,
                   _fma, _law_s, _law_sp, _law_sr, _law_tail, _polygon_moments, _record, _s_of, _s_of_contour,
                   _s_of_lmin, _solve, _sphere_image, _verdict, camera_args, camera_vector, common_case, gain_args,
                   in_box, noise_args, run_steps, trace_arrays, trace_of)

__all__ = ["FEATURES", "KINDS", "MODES", "applies", "available", "run", "run_summary", "step_6dof"]

#: feature sets, target kinds and interaction modes of the kernel (its integer codes are the indices)
FEATURES = ("sn", "st", "scc", "s", "sp", "sr")
KINDS = ("cc", "special")
SN, ST, SCC, S, SP, SR = 0, 1, 2, 3, 4, 5
CC, SPECIAL = 0, 1
CURRENT, DESIRED, MEAN = 0, 1, 2


def available():
    """Whether numba is installed (the kernel can run at all)."""
    return numba is not None


def applies(scenario, params, record):
    """Whether the compiled six-DOF kernel runs this batch exactly like the NumPy path.

    Parameters
    ----------
    scenario : Scenario
    params : RunParams
    record : {"trace", "summary"}

    Returns
    -------
    bool
    """
    c = scenario.control
    return (common_case(scenario, params, record) and c.features in FEATURES and c.interaction in MODES
            and not (c.features == "sr" and c.interaction == "mean")     # (the SVD pseudo-inverse)
            and (c.features in ("s", "sp", "sr") or getattr(scenario.target, "kind", None) in KINDS))


# -- small pieces (compiled by _get; plain Python otherwise) ---------------------------------------------
def _skew_into(a0, a1, a2, out):
    """``out = [a]x`` (3x3)."""
    out[0, 0], out[0, 1], out[0, 2] = 0.0, -a2, a1
    out[1, 0], out[1, 1], out[1, 2] = a2, 0.0, -a0
    out[2, 0], out[2, 1], out[2, 2] = -a1, a0, 0.0


def _mm3(A, B, out):
    """``out = A @ B`` (3x3), accumulated with fused multiply-adds as NumPy's ``@`` (BLAS)."""
    for r in range(3):
        for q in range(3):
            out[r, q] = _fma(A[r, 2], B[2, q], _fma(A[r, 1], B[1, q], A[r, 0] * B[0, q]))


def _mmt3(A, B, out):
    """``out = A @ B^T`` (3x3), as :func:`_mm3`."""
    for r in range(3):
        for q in range(3):
            out[r, q] = _fma(A[r, 2], B[q, 2], _fma(A[r, 1], B[q, 1], A[r, 0] * B[q, 0]))


def _thetau(Rm):
    """theta u of a rotation, theta in [0, pi], with the small-angle and near-pi branches of
    ``geometry.thetau`` (log of SO(3))."""
    tr = Rm[0, 0] + Rm[1, 1] + Rm[2, 2]
    w0 = 0.5 * (Rm[2, 1] - Rm[1, 2])
    w1 = 0.5 * (Rm[0, 2] - Rm[2, 0])
    w2 = 0.5 * (Rm[1, 0] - Rm[0, 1])                     # sin(theta) u
    sin_t = math.sqrt(_edot(w0, w1, w2, w0, w1, w2))
    cos_t = 0.5 * (tr - 1.0)
    cos_t = cos_t if cos_t > -1.0 else -1.0        # min(1, max(-1, .)) as Python's
    cos_t = cos_t if cos_t < 1.0 else 1.0
    theta = math.atan2(sin_t, cos_t)
    ratio = 1.0 + theta * theta / 6.0 if sin_t < 1e-12 else theta / sin_t
    if not cos_t < -0.9:
        return ratio * w0, ratio * w1, ratio * w2
    # near pi: the axis from R + R^T = 2 cos I + 2 (1 - cos) u u^T, its sign from w
    den = 1.0 - cos_t
    d0 = (0.5 * (Rm[0, 0] + Rm[0, 0]) - cos_t) / den
    d1 = (0.5 * (Rm[1, 1] + Rm[1, 1]) - cos_t) / den
    d2 = (0.5 * (Rm[2, 2] + Rm[2, 2]) - cos_t) / den
    i = 0 if (d0 >= d1 and d0 >= d2) else (1 if d1 >= d2 else 2)
    dg = d0 if i == 0 else (d1 if i == 1 else d2)
    c0 = d0 if i == 0 else 0.5 * (Rm[0, i] + Rm[i, 0]) / den
    c1 = d1 if i == 1 else 0.5 * (Rm[1, i] + Rm[i, 1]) / den
    c2 = d2 if i == 2 else 0.5 * (Rm[2, i] + Rm[i, 2]) / den
    q = math.sqrt(1e-300 if 1e-300 > dg else dg)
    u0, u1, u2 = c0 / q, c1 / q, c2 / q
    sg = -1.0 if _edot(u0, u1, u2, w0, w1, w2) < 0 else 1.0
    return theta * (u0 * sg), theta * (u1 * sg), theta * (u2 * sg)


def _jac_into(t0, t1, t2, sign, K, KK, out):
    """``out = I3 + sign (1/2) [tu]x + c [tu]x^2``, ``c = (1 - (theta/2) cot(theta/2))/theta^2``:
    L_omega (sign +1, eq 28) or J_l^-1 (sign -1, derivations §9)."""
    t = math.sqrt(_edot(t0, t1, t2, t0, t1, t2))
    c = 1 / 12 + t * t / 720 if t < 1e-4 else (1 - 0.5 * t / math.tan(0.5 * t)) / (t * t)
    _skew_into(t0, t1, t2, K)
    _mm3(K, K, KK)
    for r in range(3):
        for q in range(3):
            out[r, q] = ((1.0 if r == q else 0.0) + sign * 0.5 * K[r, q]) + c * KK[r, q]


def _exp_so3_into(t0, t1, t2, K, KK, out):
    """``out = exp([tu]x)`` (Rodrigues, geometry.exp_so3)."""
    a, b, _ = _so3_coeffs(math.sqrt(_edot(t0, t1, t2, t0, t1, t2)))
    _skew_into(t0, t1, t2, K)
    _mm3(K, K, KK)
    for r in range(3):
        for q in range(3):
            out[r, q] = ((1.0 if r == q else 0.0) + a * K[r, q]) + b * KK[r, q]


def _lift(u, v, hu0, hv0, hax, hay, hxi):
    """Unit vector of the ray through pixel (u, v) with the estimated undistorted unified intrinsics
    (``cameras.unified_lift``: eq 20, inverse of eq 10)."""
    return unified_lift(u, v, hxi, hax, hay, hu0, hv0, False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def _depth(s0, s1, s2, p0, p1, p2):
    """``(valid, |P|/R)`` of a mark on the sphere: ``K = cos(phi) - sqrt(r^2 - sin^2(phi))`` (eqs 31-32)."""
    r = 1.0 / math.sqrt(_edot(s0, s1, s2, s0, s1, s2))
    cphi = _edot(s0, s1, s2, p0, p1, p2) * r
    root = r * r - 1.0 + cphi * cphi                      # r^2 - sin^2(phi)
    if not root > 0:
        return False, math.nan
    return True, (cphi - math.sqrt(root)) / r             # (32)


def _omega_translation(P1, P2, Q, out):
    """``Omega_v`` (features.sixdof.omega_translation): the translational part of the rate of V
    built from P1, P2 ``(3,)``; ``Q`` is a ``(>=8, 3, 3)`` scratch."""
    n1 = math.sqrt(_edot(P1[0], P1[1], P1[2], P1[0], P1[1], P1[2]))
    v1a, v1b, v1c = P1[0] / n1, P1[1] / n1, P1[2] / n1
    v1 = (v1a, v1b, v1c)
    D1, U, Pr, D2, S1, S2, T1, T2 = Q[0], Q[1], Q[2], Q[3], Q[4], Q[5], Q[6], Q[7]
    for r in range(3):
        for q in range(3):
            D1[r, q] = -((1.0 if r == q else 0.0) - v1[r] * v1[q]) / n1       # -Phi_v1 / |P1|
    vp = _edot(v1a, v1b, v1c, P2[0], P2[1], P2[2])
    ua, ub, uc = P2[0] - vp * v1a, P2[1] - vp * v1b, P2[2] - vp * v1c
    nu = math.sqrt(_edot(ua, ub, uc, ua, ub, uc))
    v2 = (ua / nu, ub / nu, uc / nu)
    for q in range(3):
        pd = _fma(P2[2], D1[2, q], _fma(P2[1], D1[1, q], P2[0] * D1[0, q]))   # P2^T D1 (NumPy's @)
        for r in range(3):
            U[r, q] = ((-(1.0 if r == q else 0.0) - vp * D1[r, q]) - v1[r] * pd) + v1[r] * v1[q]
    for r in range(3):
        for q in range(3):
            Pr[r, q] = (1.0 if r == q else 0.0) - v2[r] * v2[q]
    _mm3(Pr, U, D2)
    for r in range(3):
        for q in range(3):
            D2[r, q] /= nu
    _skew_into(v1[0], v1[1], v1[2], S1)
    _skew_into(v2[0], v2[1], v2[2], S2)
    _mm3(S2, D1, T1)
    _mm3(S1, D2, T2)
    for r in range(3):
        for q in range(3):
            Pr[r, q] = -T1[r, q] + T2[r, q]                                   # D3 = -[v2]x D1 + [v1]x D2
    _mm3(S1, D1, T1)
    _mm3(S2, D2, T2)
    for r in range(3):
        for q in range(3):
            out[r, q] = T1[r, q] + T2[r, q]
    v3 = (v1[1] * v2[2] - v1[2] * v2[1], v1[2] * v2[0] - v1[0] * v2[2], v1[0] * v2[1] - v1[1] * v2[0])
    _skew_into(v3[0], v3[1], v3[2], S1)
    _mm3(S1, Pr, T1)
    for r in range(3):
        for q in range(3):
            out[r, q] = 0.5 * (out[r, q] + T1[r, q])


def _interaction(fsid, f, R, P1, P2, L, Q):
    """Interaction matrix at ``f`` for radius ``R`` into ``L`` ``(>=n, 6)``: Lsn (eq 27), Lst (eq 39)
    or the exact Lscc (derivations §9, with the marks' P1, P2 over R). (One call site per helper.)"""
    for r in range(L.shape[0]):
        for q in range(6):
            L[r, q] = 0.0
    scc = fsid == SCC
    j = 4 if scc else 3
    J = Q[9]
    _jac_into(f[j], f[j + 1], f[j + 2], -1.0 if scc else 1.0, Q[10], Q[11], J)   # J_l^-1(zeta) or L_omega (28)
    j = 1 if scc else 0
    _skew_into(f[j], f[j + 1], f[j + 2], Q[8])                                # [os]x (scc) or [s]x (27)
    if scc:
        rr, o0, o1, o2 = f[0], f[1], f[2], f[3]
        os = (o0, o1, o2)
        a = rr * rr / R
        b = -(rr / R)
        for q in range(3):
            L[0, q] = a * os[q]                                               # r' = (r^2/R) os^T v
            for p in range(3):
                L[1 + p, q] = b * ((1.0 if p == q else 0.0) - os[p] * os[q])
        for p in range(3):
            for q in range(3):
                L[1 + p, 3 + q] = Q[8][p, q]                                  # os' = ... + [os]x w
        _omega_translation(P1, P2, Q, Q[12])
        _mm3(J, Q[12], Q[13])
        for p in range(3):
            for q in range(3):
                L[4 + p, q] = Q[13][p, q] / R                                 # zeta' = J_l^-1 Omega
                L[4 + p, 3 + q] = -J[p, q]
        return
    if fsid == SN:
        for p in range(3):
            L[p, p] = -1.0 / R
    else:
        _exp_so3_into(f[3], f[4], f[5], Q[10], Q[11], Q[8])                   # (39), c*Rc = exp(theta u)
        for p in range(3):
            for q in range(3):
                L[p, q] = Q[8][p, q] / R
        for p in range(3):
            for q in range(3):
                Q[8][p, q] = 0.0
    for p in range(3):
        for q in range(3):
            L[p, 3 + q] = Q[8][p, q]
            L[3 + p, 3 + q] = J[p, q]


def _control6(gu, gv, m20, m11, m02, mk, hu0, hv0, hax, hay, hxi, fsid, kind, mode, ref, sref, fst, ast,
              R_, lam, ag, vmax, f, e, L, L2, A, b, Q, v):
    """One six-DOF control step from the pixel moments and the marks' pixels ``mk`` ``(2, 2)``.

    Writes the twist into ``v`` (6,) and returns ``(bad, |e|)``: ``bad`` the index of the first mark
    whose eq-32 root is invalid (then nothing else is computed), or -1. ``ref`` is ``c*Ro`` (sn, st)
    or ``V*`` (scc), ``sref`` s* (st), ``fst`` f*, ``ast`` the goal's P1/R, P2/R (scc, desired/mean).
    The other arrays are scratch.
    """
    s0, s1, s2 = _s_of(gu, gv, m20, m11, m02, hu0, hv0, hax, hay, hxi)
    ms = Q[0]
    ms[0, 0], ms[0, 1], ms[0, 2] = _lift(mk[0, 0], mk[0, 1], hu0, hv0, hax, hay, hxi)
    ms[1, 0], ms[1, 1], ms[1, 2] = _lift(mk[1, 0], mk[1, 1], hu0, hv0, hax, hay, hxi)
    return _control6s(s0, s1, s2, ms, fsid, kind, mode, ref, sref, fst, ast, R_, lam, ag,
                      vmax, f, e, L, L2, A, b, Q, v)


def _control6s(s0, s1, s2, ms, fsid, kind, mode, ref, sref, fst, ast, R_, lam, ag, vmax, f,
               e, L, L2, A, b, Q, v):
    """:func:`_control6` from the controller's ``s`` (by the moment or the contour route) and the
    marks' rays ``ms`` (2, 3) lifted with its intrinsics (it may be ``Q[0]``: read first)."""
    a0, a1, a2 = ms[0, 0], ms[0, 1], ms[0, 2]
    c0, c1, c2 = ms[1, 0], ms[1, 1], ms[1, 2]
    ok1, d1 = _depth(s0, s1, s2, a0, a1, a2)
    if not ok1:
        return 0, math.nan
    P1, P2 = Q[14][0], Q[14][1]
    P1[0], P1[1], P1[2] = d1 * a0, d1 * a1, d1 * a2                           # (32), (34)
    if kind == SPECIAL:
        ok2, d2 = _depth(s0, s1, s2, c0, c1, c2)
        if not ok2:
            return 1, math.nan
        P2[0], P2[1], P2[2] = d2 * c0, d2 * c1, d2 * c2
    else:                                       # CC: P3 on the tangent through P1 (derivations §8.2)
        r0, r1, r2 = s0 - P1[0], s1 - P1[1], s2 - P1[2]
        mu = _edot(P1[0], P1[1], P1[2], r0, r1, r2) / _edot(c0, c1, c2, r0, r1, r2)
        P2[0], P2[1], P2[2] = mu * c0, mu * c1, mu * c2
    # -- the features
    if fsid == SCC:
        n = math.sqrt((s0 * s0 + s1 * s1) + s2 * s2)                         # np.linalg.norm
        f[0], f[1], f[2], f[3] = 1.0 / n, s0 / n, s1 / n, s2 / n                 # sr = (r, os)
        V = Q[15]
        pv = _edot(a0, a1, a2, c0, c1, c2)
        t0, t1, t2 = c0 - pv * a0, c1 - pv * a1, c2 - pv * a2
        nt = math.sqrt(_edot(t0, t1, t2, t0, t1, t2))
        t0, t1, t2 = t0 / nt, t1 / nt, t2 / nt
        V[0, 0], V[1, 0], V[2, 0] = a0, a1, a2                                 # (25): v1 = p1,
        V[0, 1], V[1, 1], V[2, 1] = t0, t1, t2                                 # v2 = unit(Phi_v1 p2),
        V[0, 2], V[1, 2], V[2, 2] = a1 * t2 - a2 * t1, a2 * t0 - a0 * t2, a0 * t1 - a1 * t0   # v3 = v1 x v2
        _mmt3(V, ref, Q[16])
        f[4], f[5], f[6] = _thetau(Q[16])                                      # zeta = theta u(V V*^T)
        nf = 7
    else:
        r0, r1, r2 = s0 - P1[0], s1 - P1[1], s2 - P1[2]                        # (33) r3 = (O - P1)/R
        g0, g1, g2 = P2[0] - P1[0], P2[1] - P1[1], P2[2] - P1[2]                # (36) a12/R or a13/R
        ar = _edot(g0, g1, g2, r0, r1, r2)
        t0, t1, t2 = g0 - ar * r0, g1 - ar * r1, g2 - ar * r2
        nt = math.sqrt(_edot(t0, t1, t2, t0, t1, t2))
        t0, t1, t2 = t0 / nt, t1 / nt, t2 / nt                                 # (37) r2
        C = Q[15]
        C[0, 0], C[1, 0], C[2, 0] = t1 * r2 - t2 * r1, t2 * r0 - t0 * r2, t0 * r1 - t1 * r0   # r1 = r2 x r3
        C[0, 1], C[1, 1], C[2, 1] = t0, t1, t2
        C[0, 2], C[1, 2], C[2, 2] = r0, r1, r2
        D = Q[16]
        _mmt3(ref, C, D)                                                       # c*Rc = c*Ro cRo^T
        f[3], f[4], f[5] = _thetau(D)
        if fsid == SN:
            f[0], f[1], f[2] = s0, s1, s2                                      # (27)
        else:
            for p in range(3):                                                 # (38) st = s* - c*Rc s
                f[p] = sref[p] - _edot(D[p, 0], D[p, 1], D[p, 2], s0, s1, s2)
        nf = 6
    lane0, lane1 = 0.0, 0.0                     # |e| as geometry.norm (einsum's two lanes: even, odd)
    for j in range(nf):
        e[j] = f[j] - fst[j]
        if j % 2 == 0:
            lane0 += e[j] * e[j]
        else:
            lane1 += e[j] * e[j]
    # -- u = L^+ e (one call site of each helper: every call site is one more inlined copy to compile)
    u = b
    block = fsid != SCC and mode == CURRENT     # sn, st at the current features: the block solve (40)
    if block:
        Lw = Q[9]
        _jac_into(f[3], f[4], f[5], 1.0, Q[10], Q[11], Lw)                    # L_omega (28)
        for p in range(3):
            u[p] = e[3 + p]
            for q in range(3):
                A[p, q] = Lw[p, q]
        nsolve = 3                                                             # L_omega u_w = e_theta
    else:
        for t in range(2 if mode == MEAN else 1):                              # L at f, at f*, or both
            star = mode == DESIRED or t == 1
            _interaction(fsid, fst if star else f, R_, ast[0] if star else P1, ast[1] if star else P2,
                         L2 if t == 1 else L, Q)
        if mode == MEAN:                                                       # ViSP's MEAN
            for p in range(nf):
                for q in range(6):
                    L[p, q] = 0.5 * (L[p, q] + L2[p, q])
        if nf == 6:                                                            # L^-1 e
            for p in range(6):
                u[p] = e[p]
                for q in range(6):
                    A[p, q] = L[p, q]
        else:                                                                  # (L^T L)^-1 L^T e
            for p in range(6):
                acc = 0.0
                for j in range(nf):
                    acc += L[j, p] * e[j]
                u[p] = acc
                for q in range(6):
                    acc = L[0, p] * L[0, q]
                    for j in range(1, nf):
                        acc = _fma(L[j, p], L[j, q], acc)                      # L^T L as NumPy's @
                    A[p, q] = acc
        nsolve = 6
    _solve(A, u, nsolve)
    if block:
        w0, w1, w2 = u[0], u[1], u[2]
        u[3], u[4], u[5] = w0, w1, w2
        if fsid == SN:                                                         # (40)
            u[0] = -R_ * (e[0] - (s1 * w2 - s2 * w1))
            u[1] = -R_ * (e[1] - (s2 * w0 - s0 * w2))
            u[2] = -R_ * (e[2] - (s0 * w1 - s1 * w0))
        else:                                                                  # (39): u_v = R c*Rc^T e_t
            E = Q[8]
            _exp_so3_into(f[3], f[4], f[5], Q[10], Q[11], E)
            for p in range(3):
                u[p] = R_ * (E[0, p] * e[0] + E[1, p] * e[1] + E[2, p] * e[2])
    # -- the law (19) (constant or adaptive gain) and ViSP's saturation
    for j in range(6):
        v[j] = u[j]
    _law_tail(v, lam, ag, vmax)
    return -1, math.sqrt(lane0 + lane1)


def _mark_code(P, O0, O1, O2, R, on_surface, cam, uv):
    """Reason code of a mark at ``P`` (camera frame) as ``measurement.mark_visibility``: 1 hidden by
    the sphere, 2 outside the image (or the lens's field, or in the dead zone), else 0; writes its
    pixel by the camera ``cam`` (``fast.camera_vector``; ``fast._cam_image``) into ``uv``."""
    PO = (P[0] * O0 + P[1] * O1) + P[2] * O2                                  # O: a strided view in NumPy
    PP = _edot(P[0], P[1], P[2], P[0], P[1], P[2])
    uv[0], uv[1], ok = _cam_image(cam, P[0], P[1], P[2])
    if on_surface:
        hidden = not (_edot(P[0], P[1], P[2], P[0] - O0, P[1] - O1, P[2] - O2) < 0)   # faces the camera
    else:                                       # the segment camera-mark crosses the sphere
        disc = PO * PO - PP * (((O0 * O0 + O1 * O1) + O2 * O2) - R * R)
        t1 = (PO - math.sqrt(0.0 if 0.0 > disc else disc)) / PP
        hidden = not (disc <= 0 or t1 >= 1 or t1 <= 0)
    if hidden:
        return 1
    dz = cam[8]                                 # camera.sees: the direction, the image, the dead zone
    sees = ok and in_box(uv[0], uv[1], cam[6], cam[7]) and (dz <= 0 or math.hypot(uv[0] - cam[2], uv[1] - cam[3]) > dz)
    return 0 if sees else 2


def _move(M, v, T):
    """``M <- exp_SE3(v T)^-1 M`` (``[Rd^T R, Rd^T (t - td)]``, geometry.apply_inverse_twist); returns |td|."""
    p0, p1, p2 = v[3] * T, v[4] * T, v[5] * T
    w0, w1, w2 = v[0] * T, v[1] * T, v[2] * T
    t2 = _edot(p0, p1, p2, p0, p1, p2)
    ca, cb, cc3 = _so3_coeffs(math.sqrt(t2))
    Pm = (p0, p1, p2)
    Kx = ((0.0, -p2, p1), (p2, 0.0, -p0), (-p1, p0, 0.0))
    pv = _edot(p0, p1, p2, w0, w1, w2)
    cx0, cx1, cx2 = p1 * w2 - p2 * w1, p2 * w0 - p0 * w2, p0 * w1 - p1 * w0
    td0 = w0 + cb * cx0 + cc3 * (p0 * pv - t2 * w0)
    td1 = w1 + cb * cx1 + cc3 * (p1 * pv - t2 * w1)
    td2 = w2 + cb * cx2 + cc3 * (p2 * pv - t2 * w2)
    t0, t1, t2b = M[0, 3] - td0, M[1, 3] - td1, M[2, 3] - td2
    # Rd = (1 - b t^2) I + a [p]x + b p p^T; new rows of M from the old columns
    c00, c10, c20 = M[0, 0], M[1, 0], M[2, 0]
    c01, c11, c21 = M[0, 1], M[1, 1], M[2, 1]
    c02, c12, c22 = M[0, 2], M[1, 2], M[2, 2]
    for r in range(3):
        d0 = (1 - cb * t2) * (1.0 if r == 0 else 0.0) + ca * Kx[0][r] + cb * Pm[0] * Pm[r]   # Rd[0, r]
        d1 = (1 - cb * t2) * (1.0 if r == 1 else 0.0) + ca * Kx[1][r] + cb * Pm[1] * Pm[r]
        d2 = (1 - cb * t2) * (1.0 if r == 2 else 0.0) + ca * Kx[2][r] + cb * Pm[2] * Pm[r]
        M[r, 0] = _fma(d2, c20, _fma(d1, c10, d0 * c00))                     # Rd^T R (NumPy's @)
        M[r, 1] = _fma(d2, c21, _fma(d1, c11, d0 * c01))
        M[r, 2] = _fma(d2, c22, _fma(d1, c12, d0 * c02))
        M[r, 3] = d0 * t0 + d1 * t1 + d2 * t2b                                # Rd^T (t - td)
    return math.sqrt(_edot(td0, td1, td2, td0, td1, td2))


def _scratch():
    """The scratch arrays of :func:`_control6`: f, e (7,), L, L2 (7, 6), A (6, 6), b, v (6,), Q (17, 3, 3)."""
    return (np.zeros(7), np.zeros(7), np.zeros((7, 6)), np.zeros((7, 6)), np.zeros((6, 6)), np.zeros(6),
            np.zeros((17, 3, 3)), np.zeros(6))


def _kernel(lo, hi, k0, k1, cMo, R, cam, csd, marks, on_surf, hat, fsid, kind, mode, route, ref, sref, fstar, astar,
            Rh, gain, ag, vmax, K, T, stop_tol, stop_rel, div_factor, noise, status, why, iterations, final, e0, path,
            trace, TF, TE, TV, TP, TG, TOK):
    """In place over the runs ``lo:hi`` of N still going (``status`` 0), steps ``k0:k1``: cMo (N,4,4)
    ends as the final pose; why (N,3) as in run_batch; with ``trace``, the rows of each run go into
    the buffers of ``fast.trace_arrays``; ``noise`` as ``fast.noise_args`` gives (pixel noise on)."""
    px, py, u0, v0, xi, phi, W, H = cam[0], cam[1], cam[2], cam[3], cam[4], cam[5], cam[6], cam[7]
    dz = cam[8]
    ax, ay = px * (phi - xi), py * (phi - xi)
    c = xi * xi - 1.0
    noisy, sig, cs, Zc, Zm, rows = noise
    contour, lmin = route == 1, route == 2
    nc = cs.shape[1]
    model = cam[9]                     # fast.CAMERA_MODELS: 0 unified, else a contour camera
    contour = contour or model != 0.0  # (their image is not a conic: the contour route)
    buf = np.empty(8 * nc + 256 + 7 + 7 + 42 + 42 + 36 + 6 + 153 + 6 + 4 + 3 + 10)   # the scratch of a slice
    for j in range(buf.size):          # (zeroed by hand: np.zeros is one more overload to compile)
        buf[j] = 0.0
    Wn = buf[:8 * nc].reshape((8, nc))
    Sn = buf[8 * nc:8 * nc + 256].reshape((64, 4))
    o = 8 * nc + 256
    f, e = buf[o:o + 7], buf[o + 7:o + 14]
    L, L2 = buf[o + 14:o + 56].reshape((7, 6)), buf[o + 56:o + 98].reshape((7, 6))
    A, b = buf[o + 98:o + 134].reshape((6, 6)), buf[o + 134:o + 140]
    Q = buf[o + 140:o + 293].reshape((17, 3, 3))
    v, mk, P = buf[o + 293:o + 299], buf[o + 299:o + 303].reshape((2, 2)), buf[o + 303:o + 306]
    F = buf[o + 306:o + 316]
    for i in range(lo, hi):            # runs are independent (threads take slices: fast.run_chunks)
        if status[i] != 0:
            continue
        code0, code1 = 0, 0
        hpx, hpy, hu0, hv0, hxi, hphi = hat[i, 0], hat[i, 1], hat[i, 2], hat[i, 3], hat[i, 4], hat[i, 5]
        hax, hay = hpx * (hphi - hxi), hpy * (hphi - hxi)
        M = cMo[i]
        # as the NumPy path, where a view lost at k = 0 has e = f* - f* (0, or NaN if f* is: a goal
        # image whose root is invalid with this run's intrinsics)
        three = fsid == S or fsid == SP or fsid == SR   # the 3-DOF sets
        nf = (4 if fsid == SR else 3) if three else (7 if fsid == SCC else 6)
        if k0 == 0:
            z = 0.0
            for j in range(nf):
                z += (fstar[i, j] - fstar[i, j]) * (fstar[i, j] - fstar[i, j])
            e0[i] = math.sqrt(z)
        for k in range(k0, k1):
            Ox, Oy, Oz = M[0, 3], M[1, 3], M[2, 3]
            # NumPy sums |O|^2 of the strided view cMo[:, :3, 3] in order, that of a copy by einsum's lanes
            dd = (Ox * Ox + Oy * Oy) + Oz * Oz
            dc = math.sqrt(_edot(Ox, Oy, Oz, Ox, Oy, Oz))
            if model == 0.0:            # the conic of eq (12) (a distorted camera's too, as the NumPy path)
                code, gu, gv, m20, m11, m02 = _sphere_image(Ox, Oy, Oz, dd, dc, R, xi, c, ax, ay, u0, v0, W, H, dz,
                                                            csd)
            else:                       # the contour's points in the field and in the image
                code = 1 if math.sqrt(dd) <= R else _contour_visibility(Ox, Oy, Oz, dc, R, cam, csd, F)
            if code != 0:               # visibility of the sphere (measurement.visibility)
                status[i] = 3
                why[i, 0], why[i, 1], why[i, 2] = 1, code, k
                break
            # the marks (measurement.image_marks): P = cRo P_o + t, pixel and visibility
            for j in range(0 if three else 2):
                for r in range(3):
                    P[r] = _edot(M[r, 0], M[r, 1], M[r, 2], marks[j, 0], marks[j, 1], marks[j, 2]) + M[r, 3]
                cj = _mark_code(P, Ox, Oy, Oz, R, on_surf[j], cam, mk[j])
                if j == 0:
                    code0 = cj
                else:
                    code1 = cj
            if code0 != 0 or code1 != 0:
                status[i] = 3
                why[i, 0], why[i, 1], why[i, 2] = 2, (code0 if code0 != 0 else 10 + code1), k
                break
            if noisy or contour:        # the sampled contour (observe), noisy or not
                _contour_pixels(Ox, Oy, Oz, math.sqrt(dd), R, cam, cs, noisy, sig[i], Zc, rows[i], Wn, F)
                if model != 0.0:        # no moments: the image's centre is the contour's
                    gu, gv = _contour_centre(Wn, nc)
            if contour:                 # s by the plane through the lifted contour (derivations §12.2)
                s0, s1, s2 = _s_of_contour(Wn, nc, hat[i], Q[0], Q[1])
            if noisy:                   # the noisy polygon's moments, noisy marks
                if model == 0.0:
                    gu, gv, m20, m11, m02 = _polygon_moments(Wn, nc, Sn)
                for j in range(0 if three else 2):
                    mk[j, 0] += sig[i] * Zm[rows[i], j, 0]
                    mk[j, 1] += sig[i] * Zm[rows[i], j, 1]
            if not contour:             # s from the moments (eqs 20, 13-16; h2 of eq 13 or derivations §5)
                if lmin:
                    s0, s1, s2 = _s_of_lmin(gu, gv, m20, m11, m02, hu0, hv0, hax, hay, hxi)
                else:
                    s0, s1, s2 = _s_of(gu, gv, m20, m11, m02, hu0, hv0, hax, hay, hxi)
            if fsid == S:               # 3-DOF: the law (19) with Ls^+ in closed form (21)
                en = _law_s(s0, s1, s2, fstar[i, 0], fstar[i, 1], fstar[i, 2], mode, Rh[i], gain[i], ag, vmax, v)
                f[0], f[1], f[2] = s0, s1, s2
                e[0], e[1], e[2] = s0 - fstar[i, 0], s1 - fstar[i, 1], s2 - fstar[i, 2]
                bad = -1
            elif fsid == SP:            # sp (eq 17) and the law (19) with Lsp^+ = Ls^+ Tp^-1
                en = _law_sp(s0, s1, s2, f, e, fstar[i], mode, Rh[i], gain[i], ag, vmax, L, A, v)
                bad = -1
            elif fsid == SR:            # Cowan and Chang's sr, Lsr^+ = Ls^+ T^+ (features.sr)
                en = _law_sr(s0, s1, s2, f, e, fstar[i], mode, Rh[i], gain[i], ag, vmax, v)
                bad = -1
            else:                       # the marks' rays by the estimated camera (camera_hat.lift)
                ms = Q[0]
                ms[0, 0], ms[0, 1], ms[0, 2] = _cam_lift(hat[i], mk[0, 0], mk[0, 1])
                ms[1, 0], ms[1, 1], ms[1, 2] = _cam_lift(hat[i], mk[1, 0], mk[1, 1])
                bad, en = _control6s(s0, s1, s2, ms, fsid, kind, mode, ref[i], sref[i], fstar[i], astar[i], Rh[i],
                                     gain[i], ag, vmax, f, e, L, L2, A, b, Q, v)
            if bad >= 0:
                status[i] = 3
                why[i, 0], why[i, 1], why[i, 2] = 3, bad, k
                break
            if k == 0:
                e0[i] = en
            final[i] = en
            verdict = _verdict(en, v, e0[i], k, K, stop_tol, stop_rel, div_factor)
            if trace:
                _record(TF, TE, TV, TP, TG, TOK, k, i, M, gu, gv, f, e, nf, v, verdict == 0)
            if verdict != 0:
                status[i] = verdict
                if verdict == 4:
                    why[i, 0], why[i, 2] = 4, k
                break
            iterations[i] += 1
            path[i] += _move(M, v, T)  # vpSimulatorCamera: wMc <- wMc exp(v T)


def _step(mp, mk, hu0, hv0, hax, hay, hxi, fsid, kind, mode, ref, sref, fst, ast, R_, lam, ag, vmax):
    """One step, allocating its scratch: the twist (6,) (nan if a root is invalid). (Every array comes
    from the caller: a module-level one would be a read-only constant, another compile of _control6.)"""
    f, e, L, L2, A, b, Q, v = _scratch()
    bad, _ = _control6(mp[0], mp[1], mp[2], mp[3], mp[4], mk, hu0, hv0, hax, hay, hxi, fsid, kind, mode,
                       ref, sref, fst, ast, R_, lam, ag, vmax, f, e, L, L2, A, b, Q, v)
    if bad >= 0:
        v[:] = math.nan
    return v


_HELPERS = ("_skew_into", "_mm3", "_mmt3", "_thetau", "_jac_into", "_exp_so3_into",
            "_lift", "_depth", "_omega_translation", "_interaction", "_control6s", "_control6", "_mark_code",
            "_move", "_scratch")
_compiled = {}

def _get():
    """The compiled kernel and step (compiled once, cached on disk by numba)."""
    if not _compiled:
        from . import fast
        fast._get()                     # the helpers shared with fast.py, compiled there once
        g = globals()
        for name in fast.SHARED:
            g[name if name != "_coeffs" else "_so3_coeffs"] = getattr(fast, name)
        g["_fma"] = fast._fma           # llvm.fma (fast._get)
        opts = fast.JIT_OPTIONS
        for name in _HELPERS:           # (n of _solve is a plain int64: one signature for 3 and 6)
            g[name] = numba.njit(**fast.HELPER_OPTIONS)(getattr(g[name], "py_func", g[name]))
        from . import cameras, control, jitcache
        from .features import sphere, sr
        deps = (fast, control, sphere, sr, cameras)   # the files of the helpers it links (numba tracks only this one)
        _compiled["kernel"] = jitcache.track(numba.njit(**opts)(_kernel), *deps)   # serial: fast.run_chunks threads it
        _compiled["step"] = jitcache.track(numba.njit(**opts)(_step), *deps)
    return _compiled


def _per_run(x, shape):
    """A writable C-contiguous float copy of ``x`` broadcast to ``shape`` (one compiled signature)."""
    return np.array(np.broadcast_to(np.asarray(x, float), shape), float, order="C")


def run_summary(scenario, cMo, params, ref, f_star, aux_star=None):
    """The summary of N six-DOF runs (``BatchResult`` fields): :func:`run` without its trace."""
    return run(scenario, cMo, params, ref, f_star, aux_star)[:7]


def run(scenario, cMo, params, ref, f_star, aux_star=None, record="summary"):
    """N six-DOF runs computed by the compiled kernel.

    Parameters
    ----------
    scenario : Scenario
    cMo : ndarray (N, 4, 4)
        Start poses.
    params : RunParams
    ref : ndarray (N, 3, 3) or tuple
        The controller's reference from the goal image (``simulation.goal_view``): ``c*Ro`` (sn),
        ``(c*Ro, s*)`` (st) or ``V*`` (scc).
    f_star : ndarray (N, n)
    aux_star : tuple of ndarray (N, 3), optional
        The goal's ``(P1/R, P2/R)`` (scc with L^ at the desired features or the mean).
    record : {"summary", "trace"}

    Returns
    -------
    tuple
        ``status, why, iterations, final, e0, path, final_cMo, trace`` (the fields of ``BatchResult``): ``trace`` is
        ``(f, e, v, cMo, centre, valid)`` (``(K', N, n)``, ..., ``(K', N)``) or None.
    """
    c, cam, tg = scenario.control, scenario.camera, scenario.target
    N = cMo.shape[0]
    fsid, mode = FEATURES.index(c.features), MODES.index(c.interaction)
    three = fsid in (S, SP, SR)
    kind = 0 if three else KINDS.index(tg.kind)
    hat = params.camera_hat
    Hh = camera_vector(hat, N)                          # (N, 21): scalar or per-run intrinsics
    camv, csd = camera_args(cam)
    vl = np.inf if c.max_linear_velocity is None else c.max_linear_velocity
    va = np.inf if c.max_angular_velocity is None else c.max_angular_velocity
    vmax = np.array([vl] * 3 + [va] * 3, float)
    cdRo, s_ref = ref if fsid == ST else (np.eye(3) if three else ref, np.zeros(3))
    fst = np.zeros((N, 7))
    fst[:, :np.shape(f_star)[-1]] = f_star
    ast = np.zeros((N, 2, 3))
    if aux_star is not None:
        ast[:, 0], ast[:, 1] = aux_star
    M = np.array(cMo, float, copy=True)
    status = np.zeros(N, np.int8)
    why = np.zeros((N, 3), np.int64)
    iterations = np.zeros(N, np.int64)
    final = np.full(N, np.nan)
    e0 = np.full(N, np.nan)
    path = np.zeros(N)
    buffers = trace_arrays(record, int(c.iterations), N, {SR: 4, SCC: 7}.get(fsid, 3 if three else 6))
    nm = 0 if three else len(tg.marks)
    marks = np.zeros((2, 3)) if three else np.ascontiguousarray(tg.marks, float)   # one signature
    on_surf = np.zeros(2, np.int64) if three else np.array(tg.on_surface, np.int64)
    head = (M, float(tg.radius), camv, csd, marks, on_surf, Hh, fsid, kind, mode,
            1 if c.route == "contour" else (2 if c.h2 == "lambda_min" else 0), _per_run(cdRo, (N, 3, 3)),
            _per_run(s_ref, (N, 3)), fst, ast, _per_run(params.radius_estimate, (N,)),
            *gain_args(params.gain, N), vmax, int(c.iterations), float(c.period),
            -np.inf if c.stop_tolerance is None else float(c.stop_tolerance),
            -np.inf if c.stop_relative is None else float(c.stop_relative), float(c.divergence_factor))
    run_steps(_get()["kernel"], N, int(c.iterations), noise_args(scenario, N, nm, params.noise_px), params.seed, head,
              (status, why, iterations, final, e0, path, record == "trace", *buffers))
    tr = trace_of(buffers, iterations) if record == "trace" else None
    return status, why, iterations, final, e0, path, M, tr


_NO_BOUND = np.full(6, np.inf)
_NO_ADAPT = np.zeros(4)
_NO_S = np.zeros(3)
_NO_AUX = np.zeros((2, 3))


def step_6dof(mp, marks_px, cam_hat, fs, ref, f_star, R_hat, gain, vmax=None, interaction="current",
              aux_star=None):
    """One six-DOF step, compiled: pixel moments ``(5,)`` and the marks' pixels ``(2, 2)`` -> twist ``(6,)``.

    The kernel's own step, the same as :func:`spherevs.bench.step_6dof` (``control_law`` on the
    features of ``fs``): eqs 20, 13-16, 29-37, then sn/st (27-28, 38-40) or scc (25-26, derivations §9) and
    the law (19).

    Parameters
    ----------
    mp : ndarray (5,)
    marks_px : ndarray (2, 2)
    cam_hat : UnifiedCamera
        The controller's intrinsics (scalars).
    fs : FeatureSet
        ``sn``, ``st`` or ``scc`` for a "cc" or "special" target.
    ref : ndarray (3, 3) or tuple
        ``c*Ro`` (sn), ``(c*Ro, s*)`` (st), ``V*`` (scc), as ``fs.reference``.
    f_star : ndarray (n,)
    R_hat, gain : float
    vmax : ndarray (6,), optional
        Saturation bounds (ViSP's), none by default.
    interaction : {"current", "desired", "mean"}
    aux_star : tuple of 2 ndarray (3,), optional
        The goal's marks over R (scc with ``"desired"`` or ``"mean"``).

    Returns
    -------
    ndarray (6,)
        NaN where a mark's eq-32 root is invalid.
    """
    fsid = FEATURES.index(fs.name)
    cdRo, s_ref = ref if fsid == ST else (ref, _NO_S)
    return _get()["step"](mp, marks_px, cam_hat.u0, cam_hat.v0, cam_hat.ax, cam_hat.ay, cam_hat.xi, fsid,
                          KINDS.index(fs.kind), MODES.index(interaction), cdRo, s_ref, f_star,
                          _NO_AUX if aux_star is None else np.array(aux_star, float), R_hat, gain, _NO_ADAPT,
                          _NO_BOUND if vmax is None else vmax)
