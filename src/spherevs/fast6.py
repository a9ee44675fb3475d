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
the classical law; ``sp`` with the mean ``L^`` by ``L^T (L L^T)^-1 e``; ``sr`` (Cowan and Chang's,
current or desired ``L^``) by ``Lsr^+ = Ls^+ T^+`` in closed form; the ``ellipse`` moments
(``features.ellipse.ellipse_terms``, the same scalar function as the NumPy path) and ``sr`` with the
mean ``L^`` by the SVD pseudo-inverse (a one-sided Jacobi SVD, :func:`_svd`, where NumPy calls LAPACK:
equal to rounding times the condition number).
The plant: a free camera (``vpSimulatorCamera``) or an arm (:class:`spherevs.plants.ArmPlant`, eye-in-hand,
whose chain ``ArmPlant.chain`` reads): the joints move by ``ArmPlant.step`` (``q_dot = alpha M v``,
``M = J^+`` (P2) or the DLS inverse (P3) by the Jacobi SVD, the scale ``alpha`` keeping the velocity and
position limits, the joint_limit and singular statuses), ``J`` and the camera pose by
:func:`spherevs.plants.arm_kinematics` (P4) where the NumPy path asks pinocchio (equal to rounding).
Not covered (the NumPy path runs them): the QP law with the 3-DOF sets (:mod:`spherevs.fastqp` runs
the six-DOF ones) and the image loop. ``run_batch`` dispatches here when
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
from .features.ellipse import ellipse_terms as _ellipse_terms  # one description, compiled here
from .features.sr import lsr_terms as _lsr_terms                # one description, compiled here
from . import plants
from .plants import arm_kinematics
from .fast import (MODES, _cam_image, _cam_lift, _contour_centre, _contour_pixels, _contour_visibility, _edot,
                   _fma, _law_s, _law_sp, _law_sr, _law_tail, _lsp_into, _polygon_moments, _record, _s_of,
                   _s_of_contour, _s_of_lmin, _solve, _sphere_image, _verdict, camera_args, camera_vector,
                   common_case, gain_args, in_box, noise_args, run_steps, trace_arrays, trace_of)

__all__ = ["FEATURES", "KINDS", "MODES", "applies", "available", "run", "run_summary", "step_6dof"]

#: feature sets, target kinds and interaction modes of the kernel (its integer codes are the indices)
FEATURES = ("sn", "st", "scc", "s", "sp", "sr", "ellipse")
KINDS = ("cc", "special")
SN, ST, SCC, S, SP, SR, ELL = 0, 1, 2, 3, 4, 5, 6
#: the number of features of each set (by code); the codes from ``S`` on are the 3-DOF sets
NF = (6, 6, 7, 3, 3, 4, 5)
CC, SPECIAL = 0, 1
CURRENT, DESIRED, MEAN = 0, 1, 2
#: the sets without marks (3-DOF)
THREE = ("s", "sp", "sr", "ellipse")


def available():
    """Whether numba is installed (the kernel can run at all)."""
    return numba is not None


def applies(scenario, params, record):
    """Whether the compiled engine runs this batch exactly as the NumPy path: this kernel (the classical
    law) or :mod:`spherevs.fastqp` (the QP law), as ``run_batch`` dispatches.

    Covered: summary or trace recording, every feature set (s, sp, sr, ellipse, and sn, st, scc on a CC
    target or a special sphere) under either law, current, desired or mean ``L^``, a constant, per-run or
    adaptive gain, saturation, pixel noise, the moment route with either h2 or the contour route, a dead
    zone, a free camera or an arm (the chain :meth:`~spherevs.plants.ArmPlant.chain` reads), and every
    camera model. What remains on the NumPy path: the image loop (``[images]``: render and measure, a
    loop of its own), an arm with a joint other than a revolute or prismatic one about a fixed axis
    (none that :class:`~spherevs.plants.ArmPlant` accepts: a URDF's continuous, planar and floating
    joints are refused at load), and running without numba.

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
    marked = c.features in FEATURES[:3] and getattr(scenario.target, "kind", None) in KINDS   # sn, st, scc
    plant = scenario.plant_config.get("kind", "free")
    return (common_case(scenario, params, record) and c.interaction in MODES
            and (marked or c.features in THREE)
            and (plant == "free" or (plant == "arm" and scenario.plant.chain() is not None)))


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


# -- a small SVD -------------------------------------------------------------------------------------------------
def _svd(A, m, n, U, S, V):
    """Thin SVD ``A[:m, :n] = U S V^T`` (``m >= n``; ``U`` (m, n), ``S`` (n,) decreasing, ``V`` (n, n)) by
    one-sided Jacobi rotations (Hestenes): columns rotated pairwise until orthogonal to 1e-15 relative;
    the singular values are their norms. Zero singular values get zero ``U`` columns."""
    for i in range(m):
        for j in range(n):
            U[i, j] = A[i, j]
    for i in range(n):
        for j in range(n):
            V[i, j] = 1.0 if i == j else 0.0
    for _ in range(60):
        rotated = False
        for p in range(n - 1):
            for q in range(p + 1, n):
                alpha, beta, gamma = 0.0, 0.0, 0.0
                for i in range(m):
                    alpha += U[i, p] * U[i, p]
                    beta += U[i, q] * U[i, q]
                    gamma += U[i, p] * U[i, q]
                if gamma == 0.0 or abs(gamma) <= 1e-15 * math.sqrt(alpha * beta):
                    continue
                rotated = True
                zeta = (beta - alpha) / (2.0 * gamma)
                t = (1.0 if zeta >= 0 else -1.0) / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                c = 1.0 / math.sqrt(1.0 + t * t)
                sn = c * t
                for i in range(m):
                    up, uq = U[i, p], U[i, q]
                    U[i, p], U[i, q] = c * up - sn * uq, sn * up + c * uq
                for i in range(n):
                    vp, vq = V[i, p], V[i, q]
                    V[i, p], V[i, q] = c * vp - sn * vq, sn * vp + c * vq
        if not rotated:
            break
    for j in range(n):
        nr = 0.0
        for i in range(m):
            nr += U[i, j] * U[i, j]
        S[j] = math.sqrt(nr)
    for j in range(n):                                          # decreasing order (selection sort)
        k = j
        for jj in range(j + 1, n):
            if S[jj] > S[k]:
                k = jj
        if k != j:
            S[j], S[k] = S[k], S[j]
            for i in range(m):
                U[i, j], U[i, k] = U[i, k], U[i, j]
            for i in range(n):
                V[i, j], V[i, k] = V[i, k], V[i, j]
    for j in range(n):
        for i in range(m):
            U[i, j] = U[i, j] / S[j] if S[j] > 0 else 0.0


# -- the 3-DOF sets whose L^+ is the SVD pseudo-inverse: ellipse (5 moments, rank 3), sr with the mean L^
def _lsr_into(f, R_, L, r0):
    """Rows ``r0:r0 + 4`` of ``L`` get ``Lsr`` at ``sr = f[:4]`` (``features.sr.interaction_sr``: its
    ``lsr_terms``, then ``[os]x``)."""
    o0, o1, o2 = f[1], f[2], f[3]
    t = _lsr_terms(f[0], o0, o1, o2, R_)
    for q in range(3):
        L[r0, q] = t[q]
        L[r0, 3 + q] = 0.0
        for p in range(3):
            L[r0 + 1 + p, q] = t[3 + 3 * p + q]
    L[r0 + 1, 3], L[r0 + 1, 4], L[r0 + 1, 5] = 0.0, -o2, o1                 # [os]x
    L[r0 + 2, 3], L[r0 + 2, 4], L[r0 + 2, 5] = o2, 0.0, -o0
    L[r0 + 3, 3], L[r0 + 3, 4], L[r0 + 3, 5] = -o1, o0, 0.0


def _lell_into(mn, R_, L, r0):
    """Rows ``r0:r0 + 5`` of ``L`` get the ellipse moments' interaction matrix at ``mn = f[:5]``
    (``features.ellipse.interaction_ellipse``: the limb plane from ``s`` of eq 16 with xi = 0, then
    ``ellipse_terms``)."""
    s0, s1, s2 = _s_of(mn[0], mn[1], mn[2], mn[3], mn[4], 0.0, 0.0, 1.0, 1.0, 0.0)   # (x - 0) / 1: exact
    d = R_ * (_edot(s0, s1, s2, s0, s1, s2) - 1.0)                                 # limb_plane
    t = _ellipse_terms(mn[0], mn[1], mn[2], mn[3], mn[4], s0 / d, s1 / d, s2 / d)
    for p in range(5):
        for q in range(6):
            L[r0 + p, q] = t[6 * p + q]


def _interaction3(fsid, f, R_, L):
    """Rows ``0:nf`` of ``L`` get the interaction matrix of a 3-DOF set at ``f``: ``Ls`` (eq 8,
    ``features.sphere.interaction_s``), ``Lsp`` (eq 18), ``Lsr`` or the ellipse moments'."""
    if fsid == S:
        for p in range(3):
            for q in range(3):
                L[p, q] = -1.0 / R_ if p == q else 0.0
        L[0, 3], L[0, 4], L[0, 5] = 0.0, -f[2], f[1]                         # [s]x
        L[1, 3], L[1, 4], L[1, 5] = f[2], 0.0, -f[0]
        L[2, 3], L[2, 4], L[2, 5] = -f[1], f[0], 0.0
    elif fsid == SP:
        _lsp_into(f, R_, L, 0)
    elif fsid == SR:
        _lsr_into(f, R_, L, 0)
    else:
        _lell_into(f, R_, L, 0)


def _error_into(f, fst, nf, e):
    """``e = f - f*`` over the first ``nf`` features; returns ``|e|`` as geometry.norm sums it (einsum's
    two lanes: even and odd indices)."""
    lane0, lane1 = 0.0, 0.0
    for j in range(nf):
        e[j] = f[j] - fst[j]
        if j % 2 == 0:
            lane0 += e[j] * e[j]
        else:
            lane1 += e[j] * e[j]
    return math.sqrt(lane0 + lane1)


def _estimate3(fsid, f, fst, mode, R_, nf, L, L2):
    """``L^`` of a 3-DOF set (``FeatureSet.interaction_estimate``) into ``L``: at f, at f* or their mean."""
    for t in range(2 if mode == MEAN else 1):                             # L at f, at f*, or both
        star = mode == DESIRED or t == 1
        _interaction3(fsid, fst if star else f, R_, L2 if t == 1 else L)
    if mode == MEAN:                                                      # ViSP's MEAN
        for p in range(nf):
            for q in range(6):
                L[p, q] = 0.5 * (L[p, q] + L2[p, q])


def _law3(fsid, s0, s1, s2, gu, gv, m20, m11, m02, hu0, hv0, hax, hay, f, e, fst, mode, R_, lam, ag, vmax, L, L2,
          A, Z, v):
    """The classical law (19) of a 3-DOF set from the controller's s (and the pixel moments, ellipse):
    ``f``, ``e`` get the features and the error; writes v (6,), returns |e|."""
    if fsid == S:               # the law (19) with Ls^+ in closed form (21)
        en = _law_s(s0, s1, s2, fst[0], fst[1], fst[2], mode, R_, lam, ag, vmax, v)
        f[0], f[1], f[2] = s0, s1, s2
        e[0], e[1], e[2] = s0 - fst[0], s1 - fst[1], s2 - fst[2]
        return en
    if fsid == SP:              # sp (eq 17) and the law (19) with Lsp^+ = Ls^+ Tp^-1
        return _law_sp(s0, s1, s2, f, e, fst, mode, R_, lam, ag, vmax, L, A, v)
    if fsid == SR and mode != MEAN:   # Cowan and Chang's sr, Lsr^+ = Ls^+ T^+ (features.sr)
        return _law_sr(s0, s1, s2, f, e, fst, mode, R_, lam, ag, vmax, v)
    # ellipse, sr with the mean L^: the SVD pseudo-inverse
    return _law_svd(fsid, s0, s1, s2, gu, gv, m20, m11, m02, hu0, hv0, hax, hay, f, e, fst, mode, R_, lam, ag, vmax,
                    L, L2, Z, v)


def _law_svd(fsid, s0, s1, s2, gu, gv, m20, m11, m02, hu0, hv0, hax, hay, f, e, fst, mode, R_, lam, ag, vmax,
             L, L2, Z, v):
    """The law (19) with ``L^+`` the SVD pseudo-inverse (``np.linalg.pinv`` with ``FeatureSet.pinv_rtol``
    1e-6) for ``ellipse`` (``f`` the normalised moments, eq 20, with the estimated intrinsics) and ``sr``
    (``features.sr_from_s``; the closed form :func:`fast._law_sr` serves the current and desired
    ``L^``); ``L^`` at f, f* or their mean; ``Z`` (6 + 6 + 1 + 6, 7) scratch; writes v (6,), returns |e|."""
    if fsid == SR:
        n = math.sqrt((s0 * s0 + s1 * s1) + s2 * s2)                      # np.linalg.norm
        f[0], f[1], f[2], f[3] = 1.0 / n, s0 / n, s1 / n, s2 / n
        nf = 4
    else:                                                                 # projection.moments_to_normalised
        f[0], f[1], f[2] = (gu - hu0) / hax, (gv - hv0) / hay, m20 / (hax * hax)
        f[3], f[4] = m11 / (hax * hay), m02 / (hay * hay)
        nf = 5
    en = _error_into(f, fst, nf, e)
    _estimate3(fsid, f, fst, mode, R_, nf, L, L2)
    # L^T = U S W^T (Hestenes on the 6 x nf transpose), so L^+ e = U S^+ W^T e
    Lt, U, S, Wm = Z[0:6], Z[6:12], Z[12], Z[13:20]
    for p in range(6):
        for j in range(nf):
            Lt[p, j] = L[j, p]
    _svd(Lt, Lt.shape[0], nf, U, S, Wm)                      # (no literal: one signature)
    cut = 1e-6 * S[0]                           # np.linalg.pinv's rtol * max(S) (FeatureSet.pinv_rtol)
    for k in range(nf):
        acc = 0.0
        for j in range(nf):
            acc += Wm[j, k] * e[j]
        S[k] = acc / S[k] if S[k] > cut else 0.0
    for p in range(6):
        acc = 0.0
        for k in range(nf):
            acc += U[p, k] * S[k]
        v[p] = acc
    _law_tail(v, lam, ag, vmax)
    return en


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
    en = _error_into(f, fst, nf, e)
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
    return -1, en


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


def _observe(M, R, cam, csd, marks, on_surf, nm, hat, route, noisy, sig, cs, Zc, Zm, row, Wn, Sn, Q, P, mk, F, ms):
    """What the controller measures of one run at one step (:func:`_kernel` and :mod:`spherevs.fastqp`
    call it): the sphere's image and visibility (the conic of eq (12) for a unified camera, a distorted
    one's too as the NumPy path; the contour's points in the lens's field and the image for the contour
    cameras), the ``nm`` marks' pixels into ``mk`` and their visibility, the sampled contour with pixel
    noise (``sig Zc[row]``, ``sig Zm[row]``), s by the moments (``route`` 0: eq 13's h2, 2: lambda_min) or
    by the contour (route 1, and every contour camera: derivations §12.2) with the estimated camera
    ``hat`` (``fast.camera_vector``), and the marks' rays lifted by it into ``ms`` (nm, 3). Returns
    ``(lost, detail, gu, gv, m20, m11, m02, s0, s1, s2)``: ``lost`` 0, 1 (the sphere; ``detail`` its
    visibility code) or 2 (a mark; ``detail`` as run_batch's ``why``: 10 j + code)."""
    px, py, u0, v0, xi, phi, W, H = cam[0], cam[1], cam[2], cam[3], cam[4], cam[5], cam[6], cam[7]
    ax, ay, c, dz, model = px * (phi - xi), py * (phi - xi), xi * xi - 1.0, cam[8], cam[9]
    contour, lmin = route == 1 or model != 0.0, route == 2     # (a contour camera's image is not a conic)
    Ox, Oy, Oz = M[0, 3], M[1, 3], M[2, 3]
    # NumPy sums |O|^2 of the strided view cMo[:, :3, 3] in order, that of a copy by einsum's lanes
    dd = (Ox * Ox + Oy * Oy) + Oz * Oz
    dc = math.sqrt(_edot(Ox, Oy, Oz, Ox, Oy, Oz))
    gu, gv, m20, m11, m02 = 0.0, 0.0, 0.0, 0.0, 0.0
    if model == 0.0:
        code, gu, gv, m20, m11, m02 = _sphere_image(Ox, Oy, Oz, dd, dc, R, xi, c, ax, ay, u0, v0, W, H, dz, csd)
    else:
        code = 1 if math.sqrt(dd) <= R else _contour_visibility(Ox, Oy, Oz, dc, R, cam, csd, F)
    if code != 0:                           # the sphere (measurement.visibility)
        return 1, code, gu, gv, m20, m11, m02, 0.0, 0.0, 0.0
    for j in range(nm):                     # the marks (measurement.image_marks): P = cRo P_o + t
        for r in range(3):
            P[r] = _edot(M[r, 0], M[r, 1], M[r, 2], marks[j, 0], marks[j, 1], marks[j, 2]) + M[r, 3]
        cj = _mark_code(P, Ox, Oy, Oz, R, on_surf[j], cam, mk[j])
        if cj != 0:                         # the first mark lost
            return 2, 10 * j + cj, gu, gv, m20, m11, m02, 0.0, 0.0, 0.0
    n = cs.shape[1]
    s0, s1, s2 = 0.0, 0.0, 0.0
    if noisy or contour:                    # the sampled contour (observe), noisy or not
        _contour_pixels(Ox, Oy, Oz, math.sqrt(dd), R, cam, cs, noisy, sig, Zc, row, Wn, F)
        if model != 0.0:                    # no moments: the image's centre is the contour's
            gu, gv = _contour_centre(Wn, n)
    if contour:                             # s by the plane through the lifted contour
        s0, s1, s2 = _s_of_contour(Wn, n, hat, Q[0], Q[1])
    if noisy:                               # the noisy polygon's moments, noisy marks
        if model == 0.0:
            gu, gv, m20, m11, m02 = _polygon_moments(Wn, n, Sn)
        for j in range(nm):
            mk[j, 0] += sig * Zm[row, j, 0]
            mk[j, 1] += sig * Zm[row, j, 1]
    if not contour:                         # s from the moments (eqs 20, 13-16; h2 of eq 13 or derivations §5)
        hxi = hat[4]
        hax, hay = hat[0] * (hat[5] - hxi), hat[1] * (hat[5] - hxi)
        if lmin:
            s0, s1, s2 = _s_of_lmin(gu, gv, m20, m11, m02, hat[2], hat[3], hax, hay, hxi)
        else:
            s0, s1, s2 = _s_of(gu, gv, m20, m11, m02, hat[2], hat[3], hax, hay, hxi)
    for j in range(nm):                     # the marks' rays by the estimated camera (camera_hat.lift)
        ms[j, 0], ms[j, 1], ms[j, 2] = _cam_lift(hat, mk[j, 0], mk[j, 1])
    return 0, 0, gu, gv, m20, m11, m02, s0, s1, s2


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


# -- the arm plant (plants.ArmPlant, eye-in-hand; shared with spherevs.fastqp) ----------------------------
def _resolution(J, method, pinv_rtol, damping, Mres):
    """``M`` (P2) or (P3) of ``J`` ``(6, n)`` into ``Mres`` ``(n, 6)``; returns ``sigma_min`` (the
    ``min(6, n)``-th singular value)."""
    n = J.shape[1]
    k = min(6, n)
    S = np.empty(k)
    if n <= 6:                                                  # J = U S V^T, U (6, n), V (n, n)
        U = np.empty((6, n))
        V = np.empty((n, n))
        _svd(J, J.shape[0], n, U, S, V)
    else:                                                       # J^T = V S U^T
        Jt = np.empty((n, 6))
        for i in range(n):
            for q in range(6):
                Jt[i, q] = J[q, i]
        U = np.empty((6, 6))
        V = np.empty((n, 6))
        _svd(Jt, n, J.shape[0], V, S, U)
    for i in range(n):
        for q in range(6):
            acc = 0.0
            for j in range(k):
                if method == 0:
                    inv = 1.0 / S[j] if S[j] > pinv_rtol * S[0] else 0.0
                else:
                    inv = S[j] / (S[j] * S[j] + damping * damping)
                acc += V[i, j] * inv * U[q, j]
            Mres[i, q] = acc
    return S[k - 1]


def _arm_step(q, v, T, Mres, smin, lower, upper, vlim, singular_threshold, limit_tolerance, q_next):
    """:meth:`ArmPlant.step` with the resolution ``Mres`` at ``q``: ``q_next`` and the status (0 ok,
    1 joint_limit, 2 singular)."""
    n = q.shape[0]
    raw = np.empty(n)
    finite = True
    for i in range(n):
        s = 0.0
        for p in range(6):
            s += Mres[i, p] * v[p]
        raw[i] = s
        finite = finite and math.isfinite(s)
    if not finite:
        for i in range(n):
            q_next[i] = min(max(q[i], lower[i]), upper[i])
        return 2
    alpha = 1.0
    for i in range(n):
        a = abs(raw[i])
        if a > 0:
            ratio = vlim[i] / a
            if T > 0:
                room = upper[i] - q[i] if raw[i] > 0 else lower[i] - q[i]
                ratio = min(ratio, max(room / (raw[i] * T), 0.0))
            alpha = min(alpha, ratio)
    for i in range(n):
        q_next[i] = min(max(q[i] + alpha * raw[i] * T, lower[i]), upper[i])
    if smin < singular_threshold:
        return 2
    if alpha < 1.0 - limit_tolerance:
        return 1
    return 0


def _inv_times(C, W, out):
    """``out = C^-1 W`` for poses ``C``, ``W`` (4, 4)."""
    for r in range(3):
        for k in range(4):
            acc = 0.0
            for t in range(3):
                acc += C[t, r] * W[t, k]
            if k == 3:
                for t in range(3):
                    acc -= C[t, r] * C[t, 3]
            out[r, k] = acc
    out[3, 0], out[3, 1], out[3, 2], out[3, 3] = 0.0, 0.0, 0.0, 1.0


def _centre(M):
    """Norm-ready camera centre ``-R^T t`` of a pose (target frame)."""
    return (-(M[0, 0] * M[0, 3] + M[1, 0] * M[1, 3] + M[2, 0] * M[2, 3]),
            -(M[0, 1] * M[0, 3] + M[1, 1] * M[1, 3] + M[2, 1] * M[2, 3]),
            -(M[0, 2] * M[0, 3] + M[1, 2] * M[1, 3] + M[2, 2] * M[2, 3]))


def _arm_pose(q, arm, wMc, Jc, oM, Mres):
    """``wMc(q)`` (``plants.arm_kinematics``, (P4)) and the resolution ``Mres`` (P2)/(P3) at ``q``; returns
    ``sigma_min``. ``arm`` is the kernel's arm tuple (:func:`_arm_args`)."""
    chain_i, placements, axes, prismatic, fpl, base, armp = arm[1], arm[2], arm[3], arm[4], arm[5], arm[6], arm[10]
    arm_kinematics(q, chain_i[0], placements, axes, prismatic, chain_i[1], chain_i[2, 0], fpl, base, wMc, Jc, oM)
    return _resolution(Jc, int(armp[0]), armp[1], armp[2], Mres)


def _arm_start(q, M, wMo, arm, wMc, Jc, oM, Mres):
    """At the start (``q = q0``, ``M = cMo(0)``): ``wMo = wMc(q0) M`` (where the target sits), ``Mres`` at
    ``q``; returns ``sigma_min``."""
    smin = _arm_pose(q, arm, wMc, Jc, oM, Mres)
    for r in range(4):
        for k in range(4):
            wMo[r, k] = ((wMc[r, 0] * M[0, k] + wMc[r, 1] * M[1, k]) + wMc[r, 2] * M[2, k]) + wMc[r, 3] * M[3, k]
    return smin


def _arm_follow(q, M, wMo, arm, wMc, Jc, oM, Mres):
    """After the joints moved to ``q``: ``M <- wMc(q)^-1 wMo`` (the target seen from the camera), ``Mres``
    at ``q``; returns ``(sigma_min, |c' - c|)``, the camera centre's move (run_batch's path)."""
    c00, c01, c02 = _centre(M)
    smin = _arm_pose(q, arm, wMc, Jc, oM, Mres)
    _inv_times(wMc, wMo, M)
    c10, c11, c12 = _centre(M)
    d0, d1, d2 = c10 - c00, c11 - c01, c12 - c02
    return smin, math.sqrt(_edot(d0, d1, d2, d0, d1, d2))


def _run_start(i, M, fst, nf, arm, wMc, Jc, oM):
    """A run's first step (``M = cMo(0)``): on the arm (eye-in-hand) the target's ``wMo = wMc(q0) M`` and
    the resolution at ``q0`` into its state (:func:`_arm_start`); returns the error norm of a view lost
    at k = 0, as the NumPy path's ``f* - f*`` (0, or NaN if f* is: a goal image whose root is invalid
    with this run's intrinsics)."""
    if arm[0]:
        arm[13][i] = _arm_start(arm[11][i], M, arm[14][i], arm, wMc, Jc, oM, arm[12][i])
    z = 0.0
    for j in range(nf):
        z += (fst[j] - fst[j]) * (fst[j] - fst[j])
    return math.sqrt(z)


def _end_step(i, k, verdict, v, T, M, arm, qn, wMc, Jc, oM, status, why, iterations, path, trace, TF, TE, TV, TP,
              TG, TOK, gu, gv, f, e, nf):
    """The end of step ``k`` of run ``i`` on the arm under either law (the twist ``v`` computed, ``verdict``
    of ``fast._verdict``): ``ArmPlant.step`` (``q_dot = alpha M v`` within the limits, or the run ends:
    joint_limit, singular), the trace row and the verdict (:func:`_close_step`), then the move (the arm's
    joints, the camera where the arm puts it). Returns whether the run goes on. (A free camera's kernels
    call :func:`_close_step` and :func:`_move` themselves.)"""
    going = verdict == 0
    if going:
        st = _arm_step(arm[11][i], v, T, arm[12][i], arm[13][i], arm[7], arm[8], arm[9], arm[10][3], arm[10][4], qn)
        if st != 0:
            status[i] = 5 if st == 1 else 6
            why[i, 0], why[i, 1], why[i, 2] = 5, status[i], k
            going = False
    if not _close_step(i, k, verdict, going, v, M, status, why, iterations, trace, TF, TE, TV, TP, TG, TOK, gu, gv,
                       f, e, nf):
        return False
    Qa = arm[11]
    for j in range(Qa.shape[1]):
        Qa[i, j] = qn[j]
    arm[13][i], dp = _arm_follow(Qa[i], M, arm[14][i], arm, wMc, Jc, oM, arm[12][i])
    path[i] += dp
    return True


def _close_step(i, k, verdict, going, v, M, status, why, iterations, trace, TF, TE, TV, TP, TG, TOK, gu, gv, f, e, nf):
    """The part of :func:`_end_step` a free camera's kernels call themselves (without the arm's arrays):
    the trace row, the verdict (``going``: no plant limit ended the run); returns whether it goes on (then
    ``iterations[i] + 1``, and the caller moves the camera)."""
    if trace:
        _record(TF, TE, TV, TP, TG, TOK, k, i, M, gu, gv, f, e, nf, v, going)
    if verdict != 0:
        status[i] = verdict
        if verdict == 4:
            why[i, 0], why[i, 2] = 4, k
        return False
    if not going:
        return False
    iterations[i] += 1
    return True


def _scratch():
    """The scratch arrays of :func:`_control6`: f, e (7,), L, L2 (7, 6), A (6, 6), b, v (6,), Q (17, 3, 3)."""
    return (np.zeros(7), np.zeros(7), np.zeros((7, 6)), np.zeros((7, 6)), np.zeros((6, 6)), np.zeros(6),
            np.zeros((17, 3, 3)), np.zeros(6))


def _kernel(lo, hi, k0, k1, cMo, R, cam, csd, marks, on_surf, hat, fsid, kind, mode, route, ref, sref, fstar, astar,
            Rh, gain, ag, vmax, K, T, stop_tol, stop_rel, div_factor, noise, status, why, iterations, final, e0, path,
            trace, TF, TE, TV, TP, TG, TOK, arm):
    """In place over the runs ``lo:hi`` of N still going (``status`` 0), steps ``k0:k1``: cMo (N,4,4)
    ends as the final pose; why (N,3) as in run_batch; with ``trace``, the rows of each run go into
    the buffers of ``fast.trace_arrays``; ``noise`` as ``fast.noise_args`` gives (pixel noise on);
    ``arm`` as :func:`_arm_args` gives (``arm[0]``: the camera on the arm, its state per run in ``arm[11:]``)."""
    noisy, sig, cs, Zc, Zm, rows = noise
    nc = cs.shape[1]
    buf = np.empty(8 * nc + 256 + 7 + 7 + 42 + 42 + 36 + 6 + 153 + 6 + 4 + 3 + 10 + 140)   # the scratch of a slice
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
    Z = buf[o + 316:o + 456].reshape((20, 7))
    nj = arm[11].shape[1]
    abuf = np.empty(6 * nj + 16 + 16 * (nj + 2) + nj)            # the arm's scratch
    Jc, wMc = abuf[:6 * nj].reshape((6, nj)), abuf[6 * nj:6 * nj + 16].reshape((4, 4))
    oM, qn = abuf[6 * nj + 16:6 * nj + 16 + 16 * (nj + 2)].reshape((nj + 2, 4, 4)), abuf[6 * nj + 16 + 16 * (nj + 2):]
    on_arm, ms = arm[0], Q[0]          # (views made once: each is a reference count per use)
    for i in range(lo, hi):            # runs are independent (threads take slices: fast.run_chunks)
        if status[i] != 0:
            continue
        hpx, hpy, hu0, hv0, hxi, hphi = hat[i, 0], hat[i, 1], hat[i, 2], hat[i, 3], hat[i, 4], hat[i, 5]
        hax, hay = hpx * (hphi - hxi), hpy * (hphi - hxi)
        M, hat_i, fst_i = cMo[i], hat[i], fstar[i]
        three, nf = fsid >= S, NF[fsid]   # the 3-DOF sets
        if k0 == 0:
            e0[i] = _run_start(i, M, fst_i, nf, arm, wMc, Jc, oM)
        for k in range(k0, k1):
            lost, detail, gu, gv, m20, m11, m02, s0, s1, s2 = _observe(
                M, R, cam, csd, marks, on_surf, 0 if three else 2, hat_i, route, noisy, sig[i], cs, Zc, Zm, rows[i],
                Wn, Sn, Q, P, mk, F, ms)
            if lost != 0:               # the sphere or a mark out of view (measurement.visibility)
                status[i] = 3
                why[i, 0], why[i, 1], why[i, 2] = lost, detail, k
                break
            # (written out here and in fastqp's kernel: a shared helper for these two calls, measured,
            # halved this loop's throughput for the 3-DOF sets, 6.0e6 -> 3.0e6 run-steps/s at N = 1e4)
            if three:                   # s, sp, sr, ellipse: the law (19) with their L^+ (_law3)
                en = _law3(fsid, s0, s1, s2, gu, gv, m20, m11, m02, hu0, hv0, hax, hay, f, e, fst_i, mode, Rh[i],
                           gain[i], ag, vmax, L, L2, A, Z, v)
                bad = -1
            else:                       # six-DOF: the marks' rays in Q[0] (_observe)
                bad, en = _control6s(s0, s1, s2, ms, fsid, kind, mode, ref[i], sref[i], fst_i, astar[i], Rh[i],
                                     gain[i], ag, vmax, f, e, L, L2, A, b, Q, v)
            if bad >= 0:
                status[i] = 3
                why[i, 0], why[i, 1], why[i, 2] = 3, bad, k
                break
            if k == 0:
                e0[i] = en
            final[i] = en
            verdict = _verdict(en, v, e0[i], k, K, stop_tol, stop_rel, div_factor)
            if on_arm:
                if not _end_step(i, k, verdict, v, T, M, arm, qn, wMc, Jc, oM, status, why, iterations, path, trace,
                                 TF, TE, TV, TP, TG, TOK, gu, gv, f, e, nf):
                    break
            elif _close_step(i, k, verdict, verdict == 0, v, M, status, why, iterations, trace, TF, TE, TV, TP, TG,
                             TOK, gu, gv, f, e, nf):
                path[i] += _move(M, v, T)   # vpSimulatorCamera: wMc <- wMc exp(v T)
            else:
                break


def _step(mp, mk, hu0, hv0, hax, hay, hxi, fsid, kind, mode, ref, sref, fst, ast, R_, lam, ag, vmax):
    """One step, allocating its scratch: the twist (6,) (nan if a root is invalid). (Every array comes
    from the caller: a module-level one would be a read-only constant, another compile of _control6.)"""
    f, e, L, L2, A, b, Q, v = _scratch()
    bad, _ = _control6(mp[0], mp[1], mp[2], mp[3], mp[4], mk, hu0, hv0, hax, hay, hxi, fsid, kind, mode,
                       ref, sref, fst, ast, R_, lam, ag, vmax, f, e, L, L2, A, b, Q, v)
    if bad >= 0:
        v[:] = math.nan
    return v


_HELPERS = ("_ellipse_terms", "_lsr_terms", "_svd", "_lsr_into", "_lell_into", "_interaction3", "_error_into", "_estimate3", "_law_svd", "_law3",
            "_skew_into", "_mm3", "_mmt3", "_thetau", "_jac_into", "_exp_so3_into",
            "_lift", "_depth", "_omega_translation", "_interaction", "_control6s", "_control6", "_mark_code",
            "_move", "_observe", "_scratch", "_resolution", "_arm_step", "_inv_times", "_centre", "_arm_pose", "_arm_start", "_arm_follow", "_run_start", "_close_step", "_end_step")
#: the helpers that allocate arrays or call one that does (the others run without reference counts:
#: fast.LEAN_OPTIONS)
_ALLOCATING = ("_scratch", "_resolution", "_arm_step", "_arm_pose", "_arm_start", "_arm_follow", "_run_start",
               "_end_step")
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
        g["arm_kinematics"] = plants.compiled_kinematics()     # the one ArmPlant.kinematics calls
        opts = fast.JIT_OPTIONS
        for name in _HELPERS:           # (n of _solve is a plain int64: one signature for 3 and 6)
            o = fast.HELPER_OPTIONS if name in _ALLOCATING else fast.LEAN_OPTIONS
            g[name] = numba.njit(**o)(getattr(g[name], "py_func", g[name]))
        from . import cameras, control, jitcache, linalg
        from .features import ellipse, sphere, sr
        deps = (fast, control, sphere, sr, ellipse, plants, cameras, linalg)   # the files of the helpers it links (numba tracks only this one)
        _compiled["kernel"] = jitcache.track(numba.njit(**opts)(_kernel), *deps)   # serial: fast.run_chunks threads it
        _compiled["step"] = jitcache.track(numba.njit(**opts)(_step), *deps)
    return _compiled


def _per_run(x, shape):
    """A writable C-contiguous float copy of ``x`` broadcast to ``shape`` (one compiled signature)."""
    return np.array(np.broadcast_to(np.asarray(x, float), shape), float, order="C")


def _arm_args(arm, N):
    """The kernels' arm argument: ``(on, chain_i (3, nj), placements, axes, prismatic, frame placement, base,
    lower, upper, velocity limits, (method, pinv_rtol, damping, singular threshold, limit tolerance),
    q (N, nj), M (N, nj, 6), sigma_min (N,), wMo (N, 4, 4))`` for an :class:`~spherevs.plants.ArmPlant`
    (``ArmPlant.chain``; the last four are the state of each run, q starting at q0), or the same
    types with no joints for a free camera (None): one compiled signature."""
    if arm is None:
        z = np.zeros(0)
        return (False, np.zeros((3, 1), np.int64), np.zeros((0, 4, 4)), np.zeros((0, 3)), np.zeros(0, np.bool_),
                np.eye(4), np.eye(4), z, z, z, np.zeros(5), np.zeros((N, 0)), np.zeros((N, 0, 6)), z,
                np.zeros((0, 4, 4)))          # (sigma_min, wMo: read only on the arm)
    parents, placements, axes, prismatic, cols, fj, fpl, base = arm.chain()
    nj = len(parents)
    chain_i = np.zeros((3, nj), np.int64)
    chain_i[0], chain_i[1], chain_i[2, 0] = parents, cols, fj
    armp = np.array([0.0 if arm.method == "pinv" else 1.0, arm.pinv_rtol, arm.damping, arm.singular_threshold,
                     arm.limit_tolerance])
    f = lambda x: np.ascontiguousarray(x, float)       # noqa: E731
    return (True, chain_i, f(placements), f(axes), np.ascontiguousarray(prismatic, np.bool_), f(fpl), f(base),
            f(arm.lower), f(arm.upper), f(arm.velocity_limits), armp, np.tile(np.asarray(arm.q0, float), (N, 1)),
            np.zeros((N, nj, 6)), np.zeros(N), np.zeros((N, 4, 4)))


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
    head, state, buffers, nm = _inputs(scenario, cMo, params, ref, f_star, aux_star, record)
    N, c = cMo.shape[0], scenario.control
    status, why, iterations, final, e0, path = state
    run_steps(_get()["kernel"], N, int(c.iterations), noise_args(scenario, N, nm, params.noise_px), params.seed, head,
              (*state, record == "trace", *buffers, _arm_args(scenario.plant, N)))
    tr = trace_of(buffers, iterations) if record == "trace" else None
    return status, why, iterations, final, e0, path, head[0], tr


def _inputs(scenario, cMo, params, ref, f_star, aux_star, record):
    """The arguments both kernels share (this one's and ``fastqp``'s): ``head`` (the pose copy ``cMo``
    (N, 4, 4) first, which the kernel moves to the final pose, up to the stopping rule), ``state``
    (``status, why, iterations, final, e0, path``), the trace ``buffers`` (``fast.trace_arrays``) and
    the number of marks the kernel observes (0 for the 3-DOF sets)."""
    c, cam, tg = scenario.control, scenario.camera, scenario.target
    N = cMo.shape[0]
    fsid, mode = FEATURES.index(c.features), MODES.index(c.interaction)
    three = fsid >= S
    kind = 0 if three else KINDS.index(tg.kind)
    Hh = camera_vector(params.camera_hat, N)            # (N, 21): scalar or per-run intrinsics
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
    state = (np.zeros(N, np.int8), np.zeros((N, 3), np.int64), np.zeros(N, np.int64), np.full(N, np.nan),
             np.full(N, np.nan), np.zeros(N))           # status, why, iterations, final, e0, path
    buffers = trace_arrays(record, int(c.iterations), N, NF[fsid])
    nm = 0 if three else len(tg.marks)
    marks = np.zeros((2, 3)) if three else np.ascontiguousarray(tg.marks, float)   # one signature
    on_surf = np.zeros(2, np.int64) if three else np.array(tg.on_surface, np.int64)
    head = (M, float(tg.radius), camv, csd, marks, on_surf, Hh, fsid, kind, mode,
            1 if c.route == "contour" else (2 if c.h2 == "lambda_min" else 0), _per_run(cdRo, (N, 3, 3)),
            _per_run(s_ref, (N, 3)), fst, ast, _per_run(params.radius_estimate, (N,)),
            *gain_args(params.gain, N), vmax, int(c.iterations), float(c.period),
            -np.inf if c.stop_tolerance is None else float(c.stop_tolerance),
            -np.inf if c.stop_relative is None else float(c.stop_relative), float(c.divergence_factor))
    return head, state, buffers, nm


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
