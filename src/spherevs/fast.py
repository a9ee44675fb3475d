"""Compiled scalar helpers (numba, extra ``spherevs[fast]``) shared by the batched engine of
:mod:`spherevs.fast6` and the compiled 3-DOF step :func:`step_s`.

The camera vector of every model (:func:`camera_vector`) and the per-point projection and lift
(:func:`_cam_image`, :func:`_cam_lift`: the camera classes' own equations, ``cameras.EQUATIONS``,
registered with numba), the sphere's image and visibility (eqs 12, 20, the dead zone; the contour
cameras' field and image), the sampled contour with pixel noise
and its polygon's moments in NumPy's summation order (derivations §4, §12.4), s from the moments
(eqs 13-16) or from the lifted contour (derivations §12.2), the laws for s, sp (eqs 19, 21; eq 18
from ``features.sphere.lsp_terms`` for the mean ``L^``) and sr (``features.sr.sr_error_to_s``), the
gain (``control.adaptive_gain``, compiled here), the verdict of a step and the trace rows, the LU
solve and ``llvm.fma`` of both kernels, and the runners: :func:`run_chunks` (slices of runs on
threads) and :func:`run_steps` (one call, or one step at a time with the NumPy path's noise draws
between the steps).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from . import cameras as _cameras
from .cameras import (ds_image, ds_lift, eucm_image, eucm_lift, fisheye_image, fisheye_lift, in_box,  # the
                      unified_image, unified_lift)          # camera models' equations: one description, compiled here
from .control import adaptive_gain as _adaptive      # vpAdaptiveGain: one description, compiled here
from .features.sphere import lsp_terms as _lsp_terms  # eq 18: one description, compiled here
from .features.sr import sr_error_to_s as _sr_error_to_s  # Lsr^+ = Ls^+ T^+: one description, compiled here
from .linalg import sym3_min_eigvec                  # the contour route's plane normal (also the image kernels')

try:
    import numba
except ImportError:           # the NumPy path serves everywhere
    numba = None

#: interaction modes of the kernels (their integer codes are the indices)
MODES = ("current", "desired", "mean")

__all__ = ["applies", "available", "step_s", "trace_arrays", "trace_of"]


def available():
    return numba is not None


def applies(scenario, params, record):
    """Whether the compiled kernel can run this batch exactly like the NumPy path."""
    c = scenario.control
    return (common_case(scenario, params, record) and c.features == "s" and c.interaction in MODES
            and c.law == "classical" and scenario.plant_config.get("kind", "free") == "free")


def common_case(scenario, params, record):
    """What the compiled engine (:mod:`spherevs.fast6`, :mod:`spherevs.fastqp`) needs: numba, summary or
    trace recording, the moment route (h2 of the paper or lambda_min) or the contour route, no images
    (a constant, per-run or adaptive gain; pixel noise or none). Every camera model runs
    (:func:`camera_vector`: unified or perspective with or without distortion and dead zone, fisheye,
    double sphere, EUCM), the estimated camera of the true one's model, with per-run ``px, py, u0, v0``
    (and ``xi``) but one value of its other parameters. The law and the plant are each kernel's own
    check (:func:`spherevs.fast6.applies`, :func:`spherevs.fastqp.applies`)."""
    c = scenario.control
    return (numba is not None and record in ("summary", "trace")
            and c.route in ("moments", "contour") and c.h2 in ("paper", "lambda_min")
            and cameras_apply(scenario.camera, params.camera_hat)
            and scenario.images_config is None)


def cameras_apply(cam, hat):
    """Whether :func:`camera_vector` describes the true camera ``cam`` and the estimated one ``hat``:
    the same model, the true camera's fields scalars, the estimated one's per-run arrays only in
    ``px, py, u0, v0, xi``."""
    model = getattr(cam, "model", None)
    same = {"perspective": "unified"}.get(model, model) == {"perspective": "unified"}.get(
        getattr(hat, "model", None), getattr(hat, "model", None))
    if not same or model not in CAMERA_MODELS + ("perspective",):
        return False
    fixed = [f.name for f in dataclasses.fields(hat) if f.name not in ("px", "py", "u0", "v0", "xi")]
    return (all(np.ndim(getattr(cam, f.name)) == 0 for f in dataclasses.fields(cam))
            and all(np.ndim(getattr(hat, f)) == 0 for f in fixed))


def _coeffs(theta):
    """sin(t)/t, (1 - cos t)/t^2, (t - sin t)/t^3 with the series near 0 (geometry._so3_coeffs)."""
    t2 = theta * theta
    if theta < 1e-4:
        return (1 - t2 / 6 + t2 * t2 / 120, 0.5 - t2 / 24 + t2 * t2 / 720, 1 / 6 - t2 / 120 + t2 * t2 / 5040)
    s = math.sin(theta)
    h = math.sin(theta / 2) / theta
    return s / theta, 2 * h * h, (theta - s) / theta ** 3


def _s_of(gu, gv, m20, m11, m02, hu0, hv0, hax, hay, hxi):
    """s from pixel moments with the estimated intrinsics: eq (20), eqs (13)-(16) (the paper's h2);
    shared by the 3-DOF and six-DOF kernels (derivations §3, §5)."""
    qx, qy = (gu - hu0) / hax, (gv - hv0) / hay
    q20, q11, q02 = m20 / (hax * hax), m11 / (hax * hay), m02 / (hay * hay)
    num = qx * qx + qy * qy
    den = 4 * q20 * qy * qy + 4 * q02 * qx * qx - 8 * q11 * qx * qy
    cc = 1.0 if num == 0 else 0.0
    return _s_of_h2(qx, qy, (num + cc / (2 * (q20 + q02))) / (den + cc), hxi)     # (13)


def _s_of_lmin(gu, gv, m20, m11, m02, hu0, hv0, hax, hay, hxi):
    """s from pixel moments with ``h2 = 1 / (4 lambda_min(N))`` (``h2 = "lambda_min"``, exact:
    derivations §5), then eqs (13)-(16) as :func:`_s_of`."""
    qx, qy = (gu - hu0) / hax, (gv - hv0) / hay
    q20, q11, q02 = m20 / (hax * hax), m11 / (hax * hay), m02 / (hay * hay)
    dq = q20 - q02
    lmin = 0.5 * (q20 + q02) - math.sqrt(0.25 * (dq * dq) + q11 * q11)
    return _s_of_h2(qx, qy, 1.0 / (4 * lmin), hxi)


def _s_of_h2(qx, qy, h2, hxi):
    """s from the normalised centre ``(qx, qy)`` and h2 (eqs 13-16, features.s_from_moments)."""
    h1 = math.sqrt(h2 + 1 - hxi * hxi)
    sx, sy = qx * h2 / h1, qy * h2 / h1
    rho2 = sx * sx + sy * sy
    sz = (h2 + 1 - hxi * hxi * rho2) / (h1 + hxi * math.sqrt(h2 + (1 - hxi * hxi) * rho2))   # (15)
    return sx, sy, sz



def _gain_of(u, n, lam, ag):
    """The gain of the law (19): ``lam``, or with ``ag = (1, l0, linf, l0')`` the adaptive gain at
    ``x = |u[:n]|_inf`` (``u = L^+ e``), as ``control.control_law``."""
    if ag[0] == 0:
        return lam
    x = 0.0
    for j in range(n):
        a = abs(u[j])
        x = a if a > x else x                       # max(x, a), without numba's overload of max
    return _adaptive(x, ag[1], ag[2], ag[3])


def _law_s(sx, sy, sz, s0, s1, s2, mode, R_, lam, ag, vmax, v):
    """The law (19) for s with the closed form (21) of ``Ls^+`` (derivations §7.1) at the current s
    (``mode`` 0), at s* (1) or at their mean (2; Ls is affine in s), the gain of :func:`_gain_of`,
    ViSP saturation; writes v (6,), returns |e|."""
    ex, ey, ez = sx - s0, sy - s1, sz - s2
    if mode == 0:
        tx, ty, tz = sx, sy, sz
    elif mode == 1:
        tx, ty, tz = s0, s1, s2
    else:
        tx, ty, tz = 0.5 * (sx + s0), 0.5 * (sy + s1), 0.5 * (sz + s2)
    _law_pinv_s(tx, ty, tz, ex, ey, ez, R_, lam, ag, vmax, v)
    return math.sqrt(_edot(ex, ey, ez, ex, ey, ez))             # geometry.norm's order


def _law_pinv_s(tx, ty, tz, ex, ey, ez, R_, lam, ag, vmax, v):
    """``v = -lambda Ls(t)^+ e`` with the closed form (21) (``features.pinv_s_times``), the gain of
    :func:`_gain_of` and ViSP's saturation; writes v (6,)."""
    r2 = 1.0 / (tx * tx + ty * ty + tz * tz)
    cf = r2 / (r2 + R_ * R_)
    a_, b_ = -R_ * cf, -R_ * R_ * cf
    kk = R_ * R_ * (tx * ex + ty * ey + tz * ez)
    v[0] = a_ * (kk * tx + ex)                      # u = Ls^+ e (21)
    v[1] = a_ * (kk * ty + ey)
    v[2] = a_ * (kk * tz + ez)
    v[3] = b_ * (ty * ez - tz * ey)
    v[4] = b_ * (tz * ex - tx * ez)
    v[5] = b_ * (tx * ey - ty * ex)
    _law_tail(v, lam, ag, vmax)


def _law_tail(v, lam, ag, vmax):
    """``v <- -lambda v`` (the law (19), ``v = L^+ e`` on entry), the gain of :func:`_gain_of`, then
    ViSP's saturation (every component scaled by one factor); shared by every law of the kernels."""
    g = _gain_of(v, 6, lam, ag)
    scale = 1.0
    for j in range(6):
        v[j] = -g * v[j]                            # (19)
        aj = abs(v[j])
        if aj > vmax[j]:
            r = vmax[j] / aj
            scale = r if r < scale else scale       # min(scale, r)
    for j in range(6):
        v[j] *= scale


def _lsp_into(sp, R_, L, r0):
    """Rows ``r0:r0 + 3`` of ``L`` get ``Lsp`` (eq 18) at ``sp`` (``features.sphere.lsp_terms``)."""
    a00, a01, a03, a04, a10, a11, a13, a14, a22, a23, a24 = _lsp_terms(
        sp[0], math.cos(sp[1]), math.sin(sp[1]), sp[2], 1.0 / R_)
    L[r0, 0], L[r0, 1], L[r0, 2], L[r0, 3], L[r0, 4], L[r0, 5] = a00, a01, 0.0, a03, a04, 0.0
    L[r0 + 1, 0], L[r0 + 1, 1], L[r0 + 1, 2], L[r0 + 1, 3], L[r0 + 1, 4], L[r0 + 1, 5] = a10, a11, 0.0, a13, a14, -1.0
    L[r0 + 2, 0], L[r0 + 2, 1], L[r0 + 2, 2], L[r0 + 2, 3], L[r0 + 2, 4], L[r0 + 2, 5] = 0.0, 0.0, a22, a23, a24, 0.0


def _law_sp_mean(f, e, fst, R_, lam, ag, vmax, L, A, v):
    """The law (19) for sp with ``L^ = (Lsp(sp) + Lsp(sp*)) / 2`` (ViSP's MEAN; not a product
    ``Ls^+ Tp^-1`` any more): ``L^+ e = L^T (L L^T)^-1 e`` as ``features.full_rank_pinv_times`` (the
    3x3 solve by LU with partial pivoting, as LAPACK's); writes v (6,)."""
    _lsp_into(f, R_, L, 0)
    _lsp_into(fst, R_, L, 3)
    for q in range(6):
        for p in range(3):
            L[p, q] = 0.5 * (L[p, q] + L[3 + p, q])
    for p in range(3):                              # L L^T (NumPy's @: fused multiply-adds), y = e
        v[p] = e[p]
        for q in range(3):
            acc = L[p, 0] * L[q, 0]
            for j in range(1, 6):
                acc = _fma(L[p, j], L[q, j], acc)
            A[p, q] = acc
    _solve(A, v, 3)
    y0, y1, y2 = v[0], v[1], v[2]
    for q in range(6):                              # L^T y
        v[q] = _fma(L[2, q], y2, _fma(L[1, q], y1, L[0, q] * y0))
    _law_tail(v, lam, ag, vmax)


def _law_sp(sx, sy, sz, f, e, fst, mode, R_, lam, ag, vmax, L, A, v):
    """The law (19) for ``sp = (rho, theta, sz)`` (eq 17; ``features.SphereSp``): ``f``, ``e`` (>= 3,)
    get sp and its error (theta's wrapped to (-pi, pi], ``features.sphere.wrap_angle``), ``Lsp^+ e =
    Ls^+ Tp^-1 e`` in closed form at sp (``mode`` 0) or sp* (1) (``pinv_sp_times``, derivations §6), or
    with the mean of both (2: :func:`_law_sp_mean`, ``L`` (>= 6, 6) and ``A`` (>= 3, >= 3) scratch);
    writes v (6,), returns |e|."""
    f[0], f[1], f[2] = math.hypot(sx, sy), math.atan2(sy, sx), sz
    e[0], e[1], e[2] = f[0] - fst[0], f[1] - fst[1], f[2] - fst[2]
    w = math.pi - (math.pi - e[1]) % (2 * math.pi)
    e[1] = w + 2 * math.pi * (1.0 if w <= -math.pi else 0.0)
    if mode == 2:
        _law_sp_mean(f, e, fst, R_, lam, ag, vmax, L, A, v)
        return math.sqrt(_edot(e[0], e[1], e[2], e[0], e[1], e[2]))
    rho, th, tz = (f[0], f[1], f[2]) if mode == 0 else (fst[0], fst[1], fst[2])
    c, sn = math.cos(th), math.sin(th)
    ex, ey = c * e[0] - rho * sn * e[1], sn * e[0] + rho * c * e[1]
    _law_pinv_s(rho * c, rho * sn, tz, ex, ey, e[2], R_, lam, ag, vmax, v)
    return math.sqrt(_edot(e[0], e[1], e[2], e[0], e[1], e[2]))


def _law_sr(sx, sy, sz, f, e, fst, mode, R_, lam, ag, vmax, v):
    """The law (19) for Cowan and Chang's ``sr = (r, os)`` (``features.CowanChangSr``): ``f``, ``e``
    (>= 4,) get sr (``features.sr_from_s``) and its error, ``Lsr^+ e = Ls^+ T^+ e`` in closed form at
    sr (``mode`` 0) or sr* (1) (``features.sr.sr_error_to_s``, then (21)); writes v (6,), returns |e|."""
    n = math.sqrt((sx * sx + sy * sy) + sz * sz)                  # np.linalg.norm
    f[0], f[1], f[2], f[3] = 1.0 / n, sx / n, sy / n, sz / n
    for j in range(4):
        e[j] = f[j] - fst[j]
    t = f if mode == 0 else fst
    r, o0, o1, o2 = t[0], t[1], t[2], t[3]
    x0, x1, x2 = _sr_error_to_s(r, o0, o1, o2, e[0], e[1], e[2], e[3])
    _law_pinv_s(o0 / r, o1 / r, o2 / r, x0, x1, x2, R_, lam, ag, vmax, v)
    return math.sqrt((e[0] * e[0] + e[2] * e[2]) + (e[1] * e[1] + e[3] * e[3]))   # einsum's two lanes


def _control(gu, gv, m20, m11, m02, hu0, hv0, hax, hay, hxi, s0, s1, s2, mode, R_, lam, ag, vmax, v):
    """One control step from pixel moments: :func:`_s_of` then :func:`_law_s`; writes v (6,), returns |e|.
    (Every argument comes from the caller: a module-level array read inside compiled code would be a
    read-only constant, another signature and another compile of :func:`_law_s`.)"""
    sx, sy, sz = _s_of(gu, gv, m20, m11, m02, hu0, hv0, hax, hay, hxi)
    return _law_s(sx, sy, sz, s0, s1, s2, mode, R_, lam, ag, vmax, v)


def _record(TF, TE, TV, TP, TG, TOK, k, i, M, gu, gv, f, e, n, v, going):
    """Trace row ``k`` of run ``i`` (as ``run_batch``'s NumPy path keeps it): features ``f[:n]``, errors
    ``e[:n]``, the applied twist (zero unless the run goes on), the pose ``M`` (4, 4) at the
    measurement and the image centre ``(gu, gv)`` px; shared by both kernels."""
    for j in range(n):
        TF[k, i, j] = f[j]
        TE[k, i, j] = e[j]
    if going:
        for j in range(6):
            TV[k, i, j] = v[j]
    for r in range(4):
        for q in range(4):
            TP[k, i, r, q] = M[r, q]
    TG[k, i, 0] = gu
    TG[k, i, 1] = gv
    TOK[k, i] = True


def trace_arrays(record, K, N, n):
    """The trace buffers of a kernel: ``F, E`` (K+1, N, n) NaN, ``V`` (K+1, N, 6) and ``P``
    (K+1, N, 4, 4) zero, ``G`` (K+1, N, 2) NaN, ``valid`` (K+1, N) False (the NumPy path's initial
    values); empty (0 rows) unless ``record == "trace"``."""
    m = K + 1 if record == "trace" else 0
    return (np.full((m, N, n), np.nan), np.full((m, N, n), np.nan), np.zeros((m, N, 6)),
            np.zeros((m, N, 4, 4)), np.full((m, N, 2), np.nan), np.zeros((m, N), np.bool_))


def trace_of(buffers, iterations):
    """The kept rows of the trace buffers: up to the last step any run reached (the NumPy path's
    ``k + 1`` rows, ``k`` the step where its last run ended)."""
    last = int(iterations.max()) + 1 if iterations.size else 1
    return tuple(b[:last] for b in buffers)


def _verdict(en, v, e0, k, K, stop_tol, stop_rel, div_factor):
    """After step ``k`` with error norm ``en`` and twist ``v`` (6,): 0 go on, 1 converged, 4 diverged (or
    not finite), 2 out of iterations (``k == K``); the order of the NumPy path's checks."""
    if en <= stop_tol or en <= stop_rel * e0:
        return 1
    finite = math.isfinite(en)
    for j in range(6):
        finite = finite and math.isfinite(v[j])
    if (not finite) or en > div_factor * (1e-300 if 1e-300 > e0 else e0):
        return 4
    return 2 if k == K else 0


def _sphere_image(Ox, Oy, Oz, dd, dc, R, xi, c, ax, ay, u0, v0, W, H, dz, csd):
    """Visibility and pixel moments of the sphere image (shared by the 3-DOF and six-DOF kernels).

    ``dd`` is ``|O|^2`` and ``dc`` ``|O|`` as the caller's NumPy path sums them; ``c = xi^2 - 1``;
    ``dz`` the dead zone's radius (px, 0 for none) and ``csd`` (2, n) the cosines and sines of the
    ellipse points ``measurement.visibility`` tests against it.
    Returns ``(code, gu, gv, m20, m11, m02)``: code 0 (in view) or the ``measurement.visibility``
    code (1 inside the sphere, 2 behind, msz + xi <= 0, 3 outside the image, 4 dead zone)."""
    if math.sqrt(dd) <= R:
        return 1, 0.0, 0.0, 0.0, 0.0, 0.0
    # min and max written out as Python's (b if b < a else a): numba's overloads of them cost compile time
    c_ = Oz / dc
    c_ = c_ if c_ > -1.0 else -1.0
    beta = math.acos(c_ if c_ < 1.0 else 1.0)
    r_ = R / dc
    r_ = r_ if r_ > 0.0 else 0.0
    alpha = math.asin(r_ if r_ < 1.0 else 1.0)
    ba = beta + alpha
    if math.cos(math.pi if math.pi < ba else ba) + xi <= 0:
        return 2, 0.0, 0.0, 0.0, 0.0, 0.0
    KO = math.sqrt(dd - R * R)                                      # eq 12
    D = KO + xi * Oz
    D2 = D * D
    k0 = D2 + c * Ox * Ox
    k1 = D2 + c * Oy * Oy
    k2 = c * Ox * Oy
    k3 = Ox * (c * Oz - xi * D)
    k4 = Oy * (c * Oz - xi * D)
    k5 = D2 + c * Oz * Oz - 2 * xi * Oz * D
    det = k0 * k1 - k2 * k2                                         # derivations §4
    gx = -(k1 * k3 - k2 * k4) / det
    gy = -(k0 * k4 - k2 * k3) / det
    kappa = k0 * gx * gx + 2 * k2 * gx * gy + k1 * gy * gy - k5
    f = kappa / (4 * det)
    n20, n11, n02 = f * k1, -f * k2, f * k0
    gu, gv = u0 + ax * gx, v0 + ay * gy                             # pixel moments (eq 20)
    m20, m11, m02 = ax * ax * n20, ax * ay * n11, ay * ay * n02
    hu, hv = 2 * math.sqrt(m20), 2 * math.sqrt(m02)
    if not (gu - hu >= 0 and gu + hu <= W and gv - hv >= 0 and gv + hv <= H):
        return 3, gu, gv, m20, m11, m02
    if dz > 0 and _in_dead_zone(gu, gv, m20, m11, m02, u0, v0, dz, csd):
        return 4, gu, gv, m20, m11, m02
    return 0, gu, gv, m20, m11, m02


def _in_dead_zone(gu, gv, m20, m11, m02, u0, v0, dz, csd):
    """Whether the image ellipse (pixel moments) touches the dead zone (the disc of radius ``dz``
    around ``(u0, v0)``) as ``measurement.visibility`` decides it: one of its points
    (``projection.ellipse_points`` at ``csd``, the Cholesky factor of ``4 N``) within ``dz`` of the
    centre, or the centre inside the ellipse."""
    a11 = math.sqrt(4 * m20)
    a21 = 4 * m11 / a11
    d22 = 4 * m02 - a21 * a21
    a22 = math.sqrt(0.0 if 0.0 > d22 else d22)
    near = math.inf
    for j in range(csd.shape[1]):
        x = gu + a11 * csd[0, j]
        y = (gv + a21 * csd[0, j]) + a22 * csd[1, j]
        h = math.hypot(x - u0, y - v0)
        near = h if h < near else near
    du, dv = u0 - gu, v0 - gv
    q = (m02 * du * du - 2 * m11 * du * dv + m20 * dv * dv) / (4 * (m20 * m02 - m11 * m11))   # < 1: centre inside
    return near <= dz or q < 1


def _edot(a0, a1, a2, b0, b1, b2):
    """``a . b`` in the order of NumPy's ``einsum("...i,...i")`` over 3 (its two SIMD lanes: 0 + 2, then 1),
    which ``geometry.norm`` and ``features.sixdof._dot`` use."""
    return (a0 * b0 + a2 * b2) + a1 * b1


def _pairwise_block(a, lo, n):
    """``a[lo:lo + n].sum()`` for ``n <= 128`` in NumPy's order (8 partial sums, then the rest)."""
    if n < 8:
        res = 0.0
        for j in range(lo, lo + n):
            res += a[j]
        return res
    r0, r1, r2, r3, r4, r5, r6, r7 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3], a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - n % 8:
        j = lo + i
        r0, r1, r2, r3 = r0 + a[j], r1 + a[j + 1], r2 + a[j + 2], r3 + a[j + 3]
        r4, r5, r6, r7 = r4 + a[j + 4], r5 + a[j + 5], r6 + a[j + 6], r7 + a[j + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


def _pairwise_sum(a, n, stack):
    """``a[:n].sum()`` in NumPy's order: its pairwise summation (blocks of up to 128 as
    :func:`_pairwise_block`, longer pieces halved at a multiple of 8, left + right), the halving
    walked with ``stack`` ``(64, 4)`` rows ``(start, length, stage, left sum)`` (compiled code: no recursion)."""
    sp, val = 0, 0.0
    if n <= 128:                                    # (sp, not a literal 0: one signature of the block)
        return _pairwise_block(a, sp, n)
    stack[0, 0], stack[0, 1], stack[0, 2] = 0.0, n, 0.0
    while sp >= 0:
        lo, m, stage = int(stack[sp, 0]), int(stack[sp, 1]), stack[sp, 2]
        h = m // 2
        h -= h % 8
        if m <= 128 or stage == 2.0:
            val = _pairwise_block(a, lo, m) if m <= 128 else stack[sp, 3] + val
            sp -= 1
            if sp >= 0:
                if stack[sp, 2] == 0.0:             # a left half is done: keep it, go right
                    stack[sp, 2], stack[sp, 3] = 1.0, val
                else:                               # a right half is done: add it next
                    stack[sp, 2] = 2.0
            continue
        if stage == 1.0:                            # left half kept in stack[sp, 3]: do the right one
            sp += 1
            stack[sp, 0], stack[sp, 1], stack[sp, 2] = lo + h, m - h, 0.0
        else:
            sp += 1
            stack[sp, 0], stack[sp, 1], stack[sp, 2] = lo, h, 0.0
    return val


def _contour_frame(Ox, Oy, Oz, d, R, F):
    """Into ``F`` (>= 10,): the frame of the dome-hat contour (``projection.contour_on_sphere``, eq 6)
    of the sphere ``(O, R)``, ``d = |O|`` summed as the caller's NumPy path sums it: ``F[0:3]`` its
    centre ``sqrt(1 - r^2) os``, ``F[3:6]`` ``r e1``-direction ``e1``, ``F[6:9]`` ``e2``, ``F[9]`` ``r = R/d``;
    its point at ``(c, s) = (cos t, sin t)`` is :func:`_contour_point`."""
    o0, o1, o2 = Ox / d, Oy / d, Oz / d
    r = R / d
    a0, a1 = (1.0, 0.0) if abs(o0) < 0.9 else (0.0, 1.0)
    e0, e1, e2 = o1 * 0.0 - o2 * a1, o2 * a0 - o0 * 0.0, o0 * a1 - o1 * a0        # os x a
    ne = math.sqrt(_edot(e0, e1, e2, e0, e1, e2))
    e0, e1, e2 = e0 / ne, e1 / ne, e2 / ne
    q = math.sqrt(1 - r * r)
    F[0], F[1], F[2] = q * o0, q * o1, q * o2
    F[3], F[4], F[5] = e0, e1, e2
    F[6], F[7], F[8] = o1 * e2 - o2 * e1, o2 * e0 - o0 * e2, o0 * e1 - o1 * e0    # os x e1
    F[9] = r


def _contour_point(F, c, s):
    """The contour point ``sqrt(1 - r^2) os + r (c e1 + s e2)`` of the frame ``F`` (:func:`_contour_frame`)."""
    r = F[9]
    return (F[0] + r * (c * F[3] + s * F[6]), F[1] + r * (c * F[4] + s * F[7]), F[2] + r * (c * F[5] + s * F[8]))


def _cam_image(cam, x, y, z):
    """``(u, v, direction valid)`` of the point ``(x, y, z)`` (camera frame) by the camera ``cam``
    (:func:`camera_args`' vector): the model's ``cameras.*_image`` equation."""
    m = cam[9]
    if m == 0.0:
        return unified_image(x, y, z, cam[4], cam[10], cam[11], cam[2], cam[3], cam[12] != 0.0, cam[13], cam[14],
                             cam[15], cam[16], cam[17], cam[18], cam[19], cam[20])
    if m == 1.0:
        return fisheye_image(x, y, z, cam[0], cam[1], cam[2], cam[3], cam[13], cam[14], cam[15], cam[16], cam[17])
    if m == 2.0:
        return ds_image(x, y, z, cam[0], cam[1], cam[2], cam[3], cam[13], cam[14], cam[15])
    return eucm_image(x, y, z, cam[0], cam[1], cam[2], cam[3], cam[13], cam[14], cam[15])


def _cam_lift(cam, u, v):
    """The unit ray through pixel ``(u, v)`` by the camera ``cam`` (:func:`camera_args`' vector): the
    model's ``cameras.*_lift`` equation (Newton loops included)."""
    m = cam[9]
    if m == 0.0:
        return unified_lift(u, v, cam[4], cam[10], cam[11], cam[2], cam[3], cam[12] != 0.0, cam[13], cam[14],
                            cam[15], cam[16], cam[17], cam[18], cam[19], cam[20])
    if m == 1.0:
        return fisheye_lift(u, v, cam[0], cam[1], cam[2], cam[3], cam[13], cam[14], cam[15], cam[16], cam[17], 30)
    if m == 2.0:
        return ds_lift(u, v, cam[0], cam[1], cam[2], cam[3], cam[13], cam[14], cam[16])
    return eucm_lift(u, v, cam[0], cam[1], cam[2], cam[3], cam[13], cam[14], cam[16])


def _contour_visibility(Ox, Oy, Oz, d, R, cam, csd, F):
    """``measurement.visibility`` of a contour camera (fisheye, double sphere, EUCM) for a sphere
    outside which the camera is: 5 when a point of the dome-hat contour at ``csd`` (2, 128) lies out
    of the lens's field, else 3 when one projects outside the image, else 0. ``d = |O|`` as
    ``projection.contour_on_sphere`` sums it there (``F`` (>= 10,) scratch)."""
    _contour_frame(Ox, Oy, Oz, d, R, F)
    field, img = True, True
    for j in range(csd.shape[1]):
        X0, X1, X2 = _contour_point(F, csd[0, j], csd[1, j])
        u, v, ok = _cam_image(cam, X0, X1, X2)
        field = field and ok
        img = img and in_box(u, v, cam[6], cam[7])
    return 5 if not field else (3 if not img else 0)


def _contour_pixels(Ox, Oy, Oz, d, R, cam, cs, noisy, sig, Z, row, W, F):
    """The image contour as ``simulation.observe`` has it, into ``W[0], W[1]`` (u, v px): the dome-hat
    contour sampled at ``cs = (cos t_j, sin t_j)`` (2, n) (``projection.contour_on_sphere``, eq 6),
    projected by the camera ``cam`` (:func:`_cam_image`) and, with ``noisy``, each point moved by
    ``sig Z[row, j]`` px; in NumPy's order of operations. ``d`` is ``|O|``; ``F`` (>= 10,) is scratch."""
    n = cs.shape[1]
    _contour_frame(Ox, Oy, Oz, d, R, F)
    for j in range(n):
        X0, X1, X2 = _contour_point(F, cs[0, j], cs[1, j])
        W[0, j], W[1, j], _ = _cam_image(cam, X0, X1, X2)
        if noisy:
            W[0, j] += sig * Z[row, j, 0]
            W[1, j] += sig * Z[row, j, 1]


def _contour_centre(W, n):
    """The centre ``(gu, gv)`` of the contour ``W[0:2, :n]`` (``SphereImage.centre``: NumPy's mean over
    the points, a strided axis: summed in order)."""
    a, b = 0.0, 0.0
    for j in range(n):
        a += W[0, j]
        b += W[1, j]
    return a / n, b / n


def _polygon_moments(W, n, S):
    """Pixel moments ``(gu, gv, m20, m11, m02)`` of the polygon ``W[0:2, :n]`` by Green's theorem
    (``projection.polygon_moments``, derivations §4, §12.4), its sums in NumPy's order; ``W`` (8, n)
    holds the terms in rows 2-7, ``S`` (64, 4) is scratch."""
    for j in range(n):                      # the terms of projection.polygon_moments
        x, y = W[0, j], W[1, j]
        x1, y1 = W[0, (j + 1) % n], W[1, (j + 1) % n]
        c = x * y1 - x1 * y
        W[2, j] = c
        W[3, j] = (x + x1) * c
        W[4, j] = (y + y1) * c
        W[5, j] = ((x * x + x * x1) + x1 * x1) * c
        W[6, j] = ((y * y + y * y1) + y1 * y1) * c
        W[7, j] = (((x * y1 + 2 * x * y) + 2 * x1 * y1) + x1 * y) * c
    for r in range(2, 8):                   # their sums (one call site: one inlined copy)
        W[r, 0] = _pairwise_sum(W[r], n, S)
    area = 0.5 * W[2, 0]
    gx = W[3, 0] / (6 * area)
    gy = W[4, 0] / (6 * area)
    m20 = W[5, 0] / (12 * area)
    m02 = W[6, 0] / (12 * area)
    m11 = W[7, 0] / (24 * area)
    return gx, gy, m20 - gx * gx, m11 - gx * gy, m02 - gy * gy


def _s_of_contour(W, n, hat, A, V):
    """s from the contour pixels ``W[0:2, :n]`` by the contour route (``measurement.controller_measurement``
    with ``route="contour"``, derivations §12.2): each pixel lifted to the unit sphere by the
    estimated camera ``hat`` (:func:`_cam_lift`), the total least squares plane ``n^T ms = d``
    (``features.s_from_directions``: the scatter's eigenvector of least eigenvalue, here by Jacobi
    rotations where NumPy calls LAPACK, so equal to rounding), ``s = n / sqrt(1 - d^2)``.
    ``A``, ``V`` (3, 3) are scratch."""
    c0, c1, c2 = 0.0, 0.0, 0.0
    for j in range(n):                      # lift, in place in rows 2-4 (camera.lift)
        W[2, j], W[3, j], W[4, j] = _cam_lift(hat, W[0, j], W[1, j])
        c0, c1, c2 = c0 + W[2, j], c1 + W[3, j], c2 + W[4, j]
    c0, c1, c2 = c0 / n, c1 / n, c2 / n     # the mean (NumPy sums over the points in order)
    for p in range(3):
        for q in range(3):
            A[p, q] = 0.0
    for j in range(n):                      # the scatter sum_j X_j X_j^T, X = ms - c
        x0, x1, x2 = W[2, j] - c0, W[3, j] - c1, W[4, j] - c2
        A[0, 0] += x0 * x0
        A[0, 1] += x0 * x1
        A[0, 2] += x0 * x2
        A[1, 1] += x1 * x1
        A[1, 2] += x1 * x2
        A[2, 2] += x2 * x2
    A[1, 0], A[2, 0], A[2, 1] = A[0, 1], A[0, 2], A[1, 2]
    n0, n1, n2 = sym3_min_eigvec(A, V)      # its eigenvector of least eigenvalue (the plane's normal)
    dd = _edot(n0, n1, n2, c0, c1, c2)
    if dd < 0:
        n0, n1, n2, dd = -n0, -n1, -n2, -dd
    h = math.sqrt(1 - dd * dd)
    return n0 / h, n1 / h, n2 / h


def _fma(a, b, c):
    """``a b + c`` (rounded once where compiled: ``llvm.fma``, as OpenBLAS's kernels behind NumPy's ``@``)."""
    return a * b + c


def _solve(A, b, n):
    """``b <- A^-1 b`` by LU with partial pivoting (what np.linalg.solve does); A is overwritten."""
    for j in range(n):
        p, best = j, abs(A[j, j])
        for r in range(j + 1, n):
            if abs(A[r, j]) > best:
                p, best = r, abs(A[r, j])
        if p != j:
            for q in range(n):
                A[j, q], A[p, q] = A[p, q], A[j, q]
            b[j], b[p] = b[p], b[j]
        for r in range(j + 1, n):
            m = A[r, j] / A[j, j]
            for q in range(j + 1, n):
                A[r, q] -= m * A[j, q]
            b[r] -= m * b[j]
    for r in range(n - 1, -1, -1):
        acc = b[r]
        for q in range(r + 1, n):
            acc -= A[r, q] * b[q]
        b[r] = acc / A[r, r]


_compiled = {}

if numba is not None:
    from llvmlite import ir as _ir
    from numba.extending import intrinsic as _intrinsic

    @_intrinsic
    def _fma_llvm(typingctx, a, b, c):
        """``llvm.fma.f64``: ``a b + c`` with one rounding."""
        sig = numba.types.float64(numba.types.float64, numba.types.float64, numba.types.float64)

        def codegen(context, builder, signature, args):
            d = _ir.DoubleType()
            fn = builder.module.declare_intrinsic("llvm.fma", [d], _ir.FunctionType(d, [d, d, d]))
            return builder.call(fn, args)
        return sig, codegen


#: the options of every compiled function of both kernels (one set: a helper shared by the two
#: kernels is compiled once); NumPy's inf/nan rather than Python exceptions
JIT_OPTIONS = {"cache": True, "nogil": True, "error_model": "numpy"}
#: the options of the helpers, called only from compiled code: no CPython or C wrapper (each is one more
#: function to lower per helper, about a quarter of the first-use compile) and no cache of their own (the
#: kernels' cached code holds them)
HELPER_OPTIONS = {"nogil": True, "error_model": "numpy", "no_cpython_wrapper": True, "no_cfunc_wrapper": True}
#: the options of the helpers that allocate no array (nor call one that does): no reference counting
#: (numba's NRT increments and decrements, atomically, the count of every array a function receives, per
#: call: measured with perf, 45 % of the batched loop's time went to them, for a loop step of some 30
#: array arguments)
LEAN_OPTIONS = dict(HELPER_OPTIONS, _nrt=False)
#: the helpers :mod:`spherevs.fast6` calls too (jitted here, once)
SHARED = ("_coeffs", "_s_of_h2", "_s_of", "_s_of_lmin", "_adaptive", "_gain_of", "_law_tail", "_law_pinv_s", "_law_s",
          "_lsp_terms", "_lsp_into", "_law_sp_mean", "_law_sp", "_sr_error_to_s", "_law_sr",
          "_record", "_sphere_image", "_verdict", "_edot",
          "_pairwise_block", "_pairwise_sum", "_contour_frame", "_contour_point", "_cam_image", "_cam_lift",
          "_contour_visibility", "_contour_pixels", "_contour_centre", "_polygon_moments", "_s_of_contour",
          "_in_dead_zone", "_solve")


def _register_cameras():
    """The camera models' equations (``cameras.EQUATIONS``) made callable from compiled code, once per
    process (numba's ``register_jitable``: they stay the plain functions the camera classes call), with
    ``cameras._where`` and ``cameras._any`` overloaded for scalars."""
    if "cameras" in _compiled:
        return
    from numba.extending import overload, register_jitable

    @overload(_cameras._where, jit_options=HELPER_OPTIONS)
    def _where_scalar(c, a, b):
        def impl(c, a, b):
            return a if c else b
        return impl

    @overload(_cameras._any, jit_options=HELPER_OPTIONS)
    def _any_scalar(c):
        def impl(c):
            return c
        return impl

    for name in _cameras.EQUATIONS[2:]:
        register_jitable(**HELPER_OPTIONS)(getattr(_cameras, name))
    _compiled["cameras"] = True


def _get():
    """Jit the shared helpers and the 3-DOF step (compiled on first use, cached on disk by numba); the
    batched loop of every feature set is :mod:`spherevs.fast6`'s kernel."""
    if "k" not in _compiled:
        _register_cameras()
        g = globals()
        g["_fma"] = _fma_llvm
        for name in SHARED:
            g[name] = numba.njit(**LEAN_OPTIONS)(getattr(g[name], "py_func", g[name]))
        from . import control, jitcache
        from .features import sphere, sr
        g["_control"] = jitcache.track(numba.njit(**JIT_OPTIONS)(getattr(_control, "py_func", _control)),
                                       control, sphere, sr)   # (helpers of other files: numba tracks only this one)
        _compiled["k"] = True
    return _compiled["k"]


def python_callable(helper):
    """A compiled helper (after :func:`_get`) callable from Python, as the tests call them: the same
    function compiled once more with a CPython wrapper (the helpers have none)."""
    return numba.njit(nogil=True, error_model="numpy")(helper.py_func)


_pool = []


def run_chunks(kernel, N, *args, per_thread=4):
    """``kernel(lo, hi, *args)`` over runs ``0:N`` in slices on a pool of threads (the kernels release
    the GIL; one pool for the process), ``per_thread`` slices per thread to even out runs that end early."""
    import os
    workers = min(os.cpu_count() or 1, int(numba.config.NUMBA_NUM_THREADS), max(1, N // 16))
    if workers <= 1:
        kernel(0, N, *args)
        return
    if not _pool:
        from concurrent.futures import ThreadPoolExecutor
        _pool.append(ThreadPoolExecutor(min(os.cpu_count() or 1, int(numba.config.NUMBA_NUM_THREADS))))
    bounds = np.linspace(0, N, per_thread * workers + 1).astype(np.int64)
    for f in [_pool[0].submit(kernel, int(a), int(b), *args) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]:
        f.result()


def noise_args(scenario, N, m=0, noise_px=None):
    """The kernels' noise argument ``(noisy, sig (N,), cs (2, n), Zc (rows, n, 2), Zm (rows, m, 2),
    rows (N,))``: off (no rows) unless ``noise_px`` has a positive entry; :func:`run_noisy` fills the
    draws of each step."""
    n = int(scenario.control.n_contour)
    noisy = noise_px is not None and bool(np.any(np.asarray(noise_px) > 0))
    t = 2 * np.pi * np.arange(n) / n                      # projection.contour_on_sphere's angles
    sig = np.array(np.broadcast_to(np.asarray(0.0 if noise_px is None else noise_px, float), (N,)), float)
    return (noisy, sig, np.ascontiguousarray(np.stack([np.cos(t), np.sin(t)])), np.zeros((0, n, 2)),
            np.zeros((0, m, 2)), np.zeros(N, np.int64))


def run_steps(kernel, N, K, noise, seed, head, tail):
    """``kernel(lo, hi, k0, k1, *head, noise, *tail)`` over all steps ``0..K``: in one call without
    noise; with noise, one step at a time, drawing the noise of the runs still going as
    ``simulation.observe`` does (``rng.standard_normal`` of the contour points, then of the marks, in
    run order, from ``default_rng(seed)``), so that the compiled and NumPy runs see the same pixels."""
    noisy, sig, cs, _, _, rows = noise
    status = tail[0]
    if not noisy:
        run_chunks(kernel, N, 0, K + 1, *head, noise, *tail)
        return
    rng = np.random.default_rng(seed)
    n, m = cs.shape[1], noise[4].shape[1]
    for k in range(K + 1):
        alive = np.nonzero(status == 0)[0]
        if alive.size == 0:
            break
        rows[alive] = np.arange(alive.size)
        Zc = rng.standard_normal((alive.size, n, 2))
        Zm = rng.standard_normal((alive.size, m, 2)) if m else noise[4]
        run_chunks(kernel, N, k, k + 1, *head, (True, sig, cs, Zc, Zm, rows), *tail, per_thread=1)   # one step


#: the camera models of the kernels (their codes are the indices; "perspective" is "unified")
CAMERA_MODELS = ("unified", "fisheye", "double_sphere", "eucm")
#: length of a camera vector (:func:`camera_vector`)
CAMERA_SIZE = 21
#: the model parameters in slots 13.. of a camera vector, per model (slot 12: unified's ``distorted``)
_CAMERA_SLOTS = {"unified": ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"),
                 "fisheye": ("k1", "k2", "k3", "k4", "theta_max"),
                 "double_sphere": ("xi", "alpha", "c_min", "r2_max"),
                 "eucm": ("alpha", "beta", "w", "r2_max")}


def camera_vector(cam, N=None):
    """A camera as the kernels' parameter vector ``(21,)``, or ``(N, 21)`` rows for a camera whose fields
    are per run (arrays of N, or (N, 1), values): slots 0-8 ``px, py, u0, v0, xi, phi, width, height,
    dead zone radius`` (``xi, phi = 0, 1`` and no dead zone for the contour cameras), 9 the model's index
    in :data:`CAMERA_MODELS`, 10-11 ``ax, ay`` of eq (20) (``px, py`` for the contour cameras), 12 1.0
    when a unified camera is distorted, 13.. the model's parameters (``_CAMERA_SLOTS``: distortion;
    ``k1..k4, theta_max``; ``xi, alpha, c_min, r2_max``; ``alpha, beta, w, r2_max``)."""
    model = "unified" if cam.model == "perspective" else cam.model
    unified = model == "unified"
    shape = () if N is None else (N,)

    def col(x):
        return np.broadcast_to(np.ravel(np.asarray(x, float)) if np.ndim(x) else np.asarray(x, float), shape)

    v = np.zeros(shape + (CAMERA_SIZE,))
    for j, name in enumerate(("px", "py", "u0", "v0")):
        v[..., j] = col(getattr(cam, name))
    v[..., 4], v[..., 5] = (col(cam.xi), col(cam.phi)) if unified else (0.0, 1.0)
    v[..., 6], v[..., 7] = cam.width, cam.height
    v[..., 8] = col(cam.dead_zone_radius) if unified else 0.0
    v[..., 9] = CAMERA_MODELS.index(model)
    v[..., 10], v[..., 11] = (col(cam.ax), col(cam.ay)) if unified else (col(cam.px), col(cam.py))
    v[..., 12] = 1.0 if unified and cam.distorted else 0.0
    for j, name in enumerate(_CAMERA_SLOTS[model]):
        if name in ("c_min", "w") and N is not None:    # (the direction test: the true camera's only)
            continue
        v[..., 13 + j] = col(getattr(cam, name))
    return v


def camera_args(cam):
    """The kernels' true-camera arguments: its vector (:func:`camera_vector`) and the cosines and sines
    (2, 128) of the contour points ``measurement.visibility`` tests (the dead zone's ellipse points, the
    contour cameras' field and image)."""
    t = 2 * np.pi * np.arange(128) / 128
    return camera_vector(cam), np.ascontiguousarray(np.stack([np.cos(t), np.sin(t)]))


def gain_args(gain, N):
    """The kernels' gain arguments: per-run lambda ``(N,)`` and ``ag = (adaptive, l0, linf, l0')`` (4,)."""
    from .control import AdaptiveGain
    if isinstance(gain, AdaptiveGain):
        return np.zeros(N), np.array([1.0, gain.gain_zero, gain.gain_inf, gain.slope_zero], float)
    return np.array(np.broadcast_to(np.asarray(gain, float), (N,)), float), np.zeros(4)


def step_s(mp, cam_hat, s_star, R_hat, gain, vmax=None):
    """One 3-DOF step, pixel moments ``(5,)`` -> twist ``(6,)``, compiled (the kernel's own step)."""
    _get()
    v = np.empty(6)
    _control(mp[0], mp[1], mp[2], mp[3], mp[4], cam_hat.u0, cam_hat.v0, cam_hat.ax, cam_hat.ay, cam_hat.xi,
             s_star[0], s_star[1], s_star[2], 0, R_hat, gain, _NO_ADAPT, _NO_BOUND if vmax is None else vmax, v)
    return v


_NO_BOUND = np.full(6, np.inf)
_NO_ADAPT = np.zeros(4)
