r"""Optional compiled kernel (numba, extra ``spherevs[fast]``) of the batched loop under the QP law.

It runs the same loop as :func:`spherevs.simulation.run_batch` with ``law = "qp"`` for every feature
set: the six-DOF ``sn``, ``st``, ``scc`` on a CC target or a special sphere, and the 3-DOF ``s``, ``sp``,
``sr``, ``ellipse`` (no marks), with a free camera or an arm (:class:`spherevs.plants.ArmPlant` whose
joints are revolute or prismatic), summary or trace recording:

* the image, the marks, the features, ``L^`` and the classical twist of one step are those of the
  compiled classical kernel: :mod:`spherevs.fast6`'s ``_observe`` (the sphere's image and the marks with
  their visibility, the dead zone, pixel noise drawn as the NumPy path draws it, s by the moments with
  either h2 or by the contour route), ``_control6s`` and ``_interaction`` (the 3-DOF sets: ``_law3`` and
  ``_estimate3``; ``L^`` rank 3, padded with zero rows for the SVD); the move of the free camera
  its ``_move``;
* the constraint rows of the QP law are :mod:`spherevs.control_qp`'s (its module docstring, (a)-(d),
  (C1)-(C4)), built from its elementwise row functions compiled here (the point rows, the perspective
  extremes (C2), the mark visibility (C3), the variables of (Q1)), for every camera model: the sphere's
  four image extremes (C2) (exact for a perspective estimated camera, sampled on the contour through the
  estimated camera's projection, ``fast._cam_image``, and refined by a parabola for the others) and each
  mark's pixel inside the margin box through the pixel interaction of a point (a) (the unified closed
  form, or the contour cameras' central differences of their projection, as ``control_qp``), the surface
  marks on the visible dome hat (C3), the twist bounds, and for an arm the joint rows (C4) over the
  plant's resolution ``M = J^+`` or the DLS inverse, ``J`` from :func:`spherevs.plants.arm_kinematics`
  (P4);
* the law (Q1)-(Q2) as :func:`spherevs.control_qp.solve_velocity_qp` with the built-in solver: the
  classical twist when it keeps every row (to ``tol``), else (Q1) in the variables where the task
  Hessian is the identity (a one-sided Jacobi SVD of ``L^``), solved by :mod:`spherevs.qp_solver`'s
  Goldfarb-Idnani core, else the elastic (Q2) -- solved on the 6 twist unknowns by an active set over
  the violated soft rows (:func:`_elastic`; the same optimum, the KKT conditions of (Q2)), with (Q2) as
  written (slacks as unknowns) when that does not settle -- else the zero twist. The core may be
  warm-started from the previous step's active rows (``warm=True``): that changes the work, not the
  solution (to rounding);
* the arm's step is :meth:`spherevs.plants.ArmPlant.step` (joint velocities ``M v``, the common scale
  ``alpha`` keeping the velocity and position limits, the statuses), the camera pose from the new
  joints, the path from the camera centres (``fast6._arm_step``, ``_arm_follow``: the classical
  kernel's).

The kernel takes slices of runs and steps as ``fast6._kernel`` (``fast.run_steps``: one call, or one
step at a time with the noise draws between the steps); each run's state between the calls (the arm's
joints, the warm start) lives in per-run arrays.

``run_batch`` dispatches here when :func:`applies` says so; ``tests/test_fastqp.py`` checks it against
the NumPy path (``compiled=False``) to 1e-9 (1e-7 over whole runs with many relaxed steps, whose
penalty 1e6 amplifies rounding), one step against the NumPy step and proxsuite;
``tests/test_fast_cover.py`` with noise, a dead zone, ``h2 = lambda_min`` and the contour route,
``tests/test_fast_cameras.py`` on the distorted and contour cameras.
"""
from __future__ import annotations

import math

import numpy as np

try:
    import numba
except ImportError:           # the NumPy path serves everywhere
    numba = None

from . import fast6, qp_solver
from .fast import (_cam_image, _contour_frame, _contour_point, _gain_of, _record, _s_of, _verdict, camera_vector,
                   noise_args, run_steps, trace_of)
from .fast6 import (NF, S, _close_step, _control6, _control6s, _end_step, _interaction, _move,
                    _observe, _run_start, _scratch, _svd)
from . import plants
from .control_qp import (mark_visibility_row, motion_row, perspective_extreme, perspective_point_rows, task_scales,
                         unified_point_jacobian)
from .linalg import cholesky, cholesky_solve

__all__ = ["applies", "available", "run", "qp_step"]

TOL, REGULARISATION, RELAX_PENALTY = 1e-9, 1e-10, 1e6     # control_qp.qp_velocity's defaults
#: extra exit codes of the kernel's ``err`` (the NumPy path raises ValueError there)
ERR_CONE, ERR_INSIDE = 1, 2
_ERRORS = {ERR_CONE: "image_constraints: the sphere's tangent cone is not in front of the camera: its image "
                     "is unbounded",
           ERR_INSIDE: "image_constraints: the camera is inside the sphere"}


def available():
    """Whether numba is installed (the kernel can run at all)."""
    return numba is not None


def applies(scenario, params, record):
    """Whether this kernel runs the batch exactly as the NumPy path: :func:`spherevs.fast6.applies` (what
    the compiled engine covers) under ``law = "qp"``: every feature set and camera model (the rows project
    and differentiate with the estimated camera's own equations, :func:`_pixel_row`)."""
    return scenario.control.law == "qp" and fast6.applies(scenario, params, record)


# -- the constraint rows (control_qp, module docstring (a)-(d)) ------------------------------------------------
def _pixel_row(X0, X1, X2, coord, hat, out):
    """Row ``coord`` (0: u, 1: v) of the pixel interaction of the fixed point X (control_qp (a)) into ``out``
    (6,), for the estimated camera ``hat`` (``fast.camera_vector``): ``d(u, v)/dX [-I3, [X]x]`` by
    control_qp's own row functions (``perspective_point_rows``, ``unified_point_jacobian`` -- a distorted
    camera's too, as ``control_qp._projection_jacobian`` -- and ``motion_row``) or, for the contour
    cameras, the central differences of the camera's projection (steps ``1e-7 |X|``, as control_qp)."""
    ax, ay, xi = hat[10], hat[11], hat[4]
    if hat[9] != 0.0:                                           # a contour camera: central differences
        h = 1e-7 * math.sqrt(X0 * X0 + X1 * X1 + X2 * X2)
        d0, d1, d2 = 0.0, 0.0, 0.0
        for k in range(3):
            up, vp, _ = _cam_image(hat, X0 + (h if k == 0 else 0.0), X1 + (h if k == 1 else 0.0),
                                   X2 + (h if k == 2 else 0.0))
            um, vm, _ = _cam_image(hat, X0 - (h if k == 0 else 0.0), X1 - (h if k == 1 else 0.0),
                                   X2 - (h if k == 2 else 0.0))
            dk = ((up - um) if coord == 0 else (vp - vm)) / (2 * h)
            if k == 0:
                d0 = dk
            elif k == 1:
                d1 = dk
            else:
                d2 = dk
    elif xi == 0.0:                                             # the classical L_x, times ax / ay
        lu, lv = _perspective_point_rows(X0, X1, X2)
        row, scale = (lu, ax) if coord == 0 else (lv, ay)
        for q in range(6):
            out[q] = row[q] * scale
        return
    else:
        du, dv = _unified_point_jacobian(X0, X1, X2, xi)
        row, scale = (du, ax) if coord == 0 else (dv, ay)
        d0, d1, d2 = row[0] * scale, row[1] * scale, row[2] * scale
    r = _motion_row(d0, d1, d2, X0, X1, X2)                     # [-I3, [X]x]
    for q in range(6):
        out[q] = r[q]


def _sphere_extremes(O, R, hat, n_contour, ext, X):
    """``(u_min, u_max, v_min, v_max)`` into ``ext`` (4,) and their tangent points into ``X`` (4, 3), as
    ``control_qp.sphere_image_extremes`` (the estimated camera ``hat``: ``fast.camera_vector``); returns 0
    or an ``ERR_*`` code."""
    u0, v0, ax, ay = hat[2], hat[3], hat[10], hat[11]
    if hat[9] == 0.0 and hat[4] == 0.0:                         # (C2), exact (a perspective camera)
        Oz = O[2]
        a = Oz * Oz - R * R
        if not a > 0 or not Oz > 0:
            return ERR_CONE
        for k in range(4):
            c = O[0] if k < 2 else O[1]
            sg = -1.0 if k % 2 == 0 else 1.0
            x, nc, nz = _perspective_extreme(c, Oz, R, sg)
            n0, n1, n2 = (nc if k < 2 else 0.0), (0.0 if k < 2 else nc), nz
            dot = n0 * O[0] + n1 * O[1] + n2 * O[2]
            X[k, 0], X[k, 1], X[k, 2] = O[0] - dot * n0, O[1] - dot * n1, O[2] - dot * n2
            ext[k] = (u0 + ax * x) if k < 2 else (v0 + ay * x)
        return 0
    d = math.sqrt(O[0] * O[0] + O[1] * O[1] + O[2] * O[2])
    if not d > R:
        return ERR_INSIDE
    F = np.empty(10)
    _contour_frame(O[0], O[1], O[2], d, R, F)                   # the dome-hat contour's frame (eq 6)
    kO = d * math.sqrt(1 - F[9] * F[9])                         # tangent points K_O ms(t), K_O = d sqrt(1 - r^2)
    n = n_contour
    U = np.empty(n)
    V = np.empty(n)
    for j in range(n):
        t = 2 * math.pi * j / n
        m0, m1, m2 = _contour_point(F, math.cos(t), math.sin(t))
        U[j], V[j], _ = _cam_image(hat, kO * m0, kO * m1, kO * m2)
    for k in range(4):
        col = U if k < 2 else V
        sg = -1.0 if k % 2 == 0 else 1.0
        j = 0
        for jj in range(1, n):                                  # argmax (the first of equal values)
            if sg * col[jj] > sg * col[j]:
                j = jj
        fm, f0, fp = sg * col[j - 1 if j > 0 else n - 1], sg * col[j], sg * col[(j + 1) % n]
        curv = fm - 2 * f0 + fp
        delta = 0.5 * (fm - fp) / curv if curv < 0 else 0.0    # parabolic refinement
        best = 2 * math.pi * j / n + min(1.0, max(-1.0, delta)) * (2 * math.pi / n)
        m0, m1, m2 = _contour_point(F, math.cos(best), math.sin(best))
        X[k, 0], X[k, 1], X[k, 2] = kO * m0, kO * m1, kO * m2
        uu, vv, _ = _cam_image(hat, X[k, 0], X[k, 1], X[k, 2])
        ext[k] = uu if k < 2 else vv
    return 0


def _rows(O, R, Pm, surf, hat, margin_px, sin_margin, T, gamma, n_contour, vlin, vang,
          Mres, hi, lo, nj, A, b, hard):
    """The rows ``A v <= b`` of one step in ``control_qp``'s order (image: sphere, marks; mark visibility;
    twist bounds; joint limits (``nj`` joints, ``Mres`` ``(nj, 6)``)); returns their number, or ``-code``."""
    ext = np.empty(4)
    X = np.empty((4, 3))
    code = _sphere_extremes(O, R, hat, n_contour, ext, X)
    if code != 0:
        return -code
    m = 0
    for pt in range(4 + 4 * Pm.shape[0]):                       # (a), (b), (C1): 4 rows per point
        k = pt % 4
        if pt < 4:
            X0, X1, X2, val = X[k, 0], X[k, 1], X[k, 2], ext[k]
        else:
            mk = (pt - 4) // 4
            X0, X1, X2 = Pm[mk, 0], Pm[mk, 1], Pm[mk, 2]
            uu, vv, _ = _cam_image(hat, X0, X1, X2)
            val = uu if k < 2 else vv
        coord = 0 if k < 2 else 1
        side = -1.0 if k % 2 == 0 else 1.0
        _pixel_row(X0, X1, X2, coord, hat, A[m])
        for q in range(6):
            A[m, q] = T * side * A[m, q]
        size = hat[6] if coord == 0 else hat[7]                  # (the estimated camera's image size)
        b[m] = gamma * (val - margin_px) if side < 0 else gamma * (size - margin_px - val)
        hard[m] = False
        m += 1
    for mk in range(Pm.shape[0]):                               # (C3), the surface marks
        if not surf[mk]:
            continue
        c, g0, g1, g2 = _mark_visibility_row(O[0], O[1], O[2], Pm[mk, 0], Pm[mk, 1], Pm[mk, 2])
        A[m, 0], A[m, 1], A[m, 2] = -T * g0, -T * g1, -T * g2
        A[m, 3], A[m, 4], A[m, 5] = 0.0, 0.0, 0.0
        b[m] = gamma * (c - sin_margin)
        hard[m] = False
        m += 1
    for off in range(2):                                        # twist bounds (hard)
        lim = vlin if off == 0 else vang
        if not lim < math.inf:
            continue
        for i in range(3):
            for sg in (1.0, -1.0):
                for q in range(6):
                    A[m, q] = 0.0
                A[m, 3 * off + i] = sg
                b[m] = lim
                hard[m] = True
                m += 1
    for sg in (1.0, -1.0):                                      # (C4), hard
        for i in range(nj):
            for q in range(6):
                A[m, q] = sg * Mres[i, q]
            b[m] = hi[i] if sg > 0 else -lo[i]
            hard[m] = True
            m += 1
    return m


# -- the law (Q1)-(Q2) (control_qp.solve_velocity_qp) -----------------------------------------------------------
def _task(L, nf, e, lam, ag, Tm, cx):
    """The variables of (Q1) where the task Hessian is the identity: from the SVD ``L^ = U Sigma V^T``,
    ``Tm = V D^-1/2`` (``v = Tm x``) and ``cx = lambda D^-1/2 Sigma U^T e`` (``D = Sigma^2 + eps``, and
    ``sigma_r^2 + eps`` on the null space of ``L^``), as ``control_qp.solve_velocity_qp`` (the adaptive gain
    at ``|(L^)^+ e|_inf``)."""
    m = max(nf, 6)                                              # a 3-DOF set's L^ padded with zero rows
    for r in range(nf, m):
        for q in range(6):
            L[r, q] = 0.0
    U = np.empty((m, 6))
    sig6 = np.empty(6)
    Vm = np.empty((6, 6))
    _svd(L, m, L.shape[1], U, sig6, Vm)                                   # W^1/2 L^ = U Sigma V^T (W = I)
    rank = 0
    for q in range(6):
        if sig6[q] > 1e-6 * max(sig6[0], 1e-300):
            rank += 1
    for q in range(rank, 6):                                    # below the cut-off: the null space of L^
        sig6[q] = 0.0
    Uew = np.zeros(6)
    for q in range(min(nf, 6)):
        s = 0.0
        for j in range(nf):
            s += U[j, q] * e[j]
        Uew[q] = s
    if ag[0] != 0:                                              # adaptive gain at |(L^)^+ e|_inf
        u = np.zeros(6)
        for p in range(6):
            s = 0.0
            for q in range(rank):
                s += Vm[p, q] * (Uew[q] / sig6[q])
            u[p] = s
        lam = _gain_of(u, 6, lam, ag)
    d = np.empty(6)
    _task_scales(sig6, rank, REGULARISATION, d)                 # control_qp.task_scales: D^-1/2 of (Q1)
    for q in range(6):
        dq = d[q]
        cx[q] = lam * dq * sig6[q] * Uew[q]
        for p in range(6):
            Tm[p, q] = Vm[p, q] * dq


def _slacks(cx, Axc, bx, nx, hard, mk, x):
    """(Q2) as written (the elastic slacks of the soft rows as unknowns, control_qp's), solved by the
    Goldfarb-Idnani core: the twist's variables into ``x`` (6,); returns 0, or 1 when it failed."""
    tol = TOL
    info = np.zeros(3, np.int64)
    ms = 0                                                      # (Q2) as written: slacks on the soft rows
    for r in range(mk):
        if not hard[r]:
            ms += 1
    nv = 6 + ms
    P2 = np.zeros((nv, nv))
    for j in range(nv):
        P2[j, j] = 1.0 if j < 6 else RELAX_PENALTY
    c2 = np.zeros(nv)
    for q in range(6):
        c2[q] = cx[q]
    G2 = np.zeros((mk + ms, nv))
    h2 = np.zeros(mk + ms)
    j = 0
    for r in range(mk):
        for q in range(6):
            G2[r, q] = Axc[r, q]
        h2[r] = bx[r] - tol
        if not hard[r]:
            G2[r, 6 + j] = -1.0 / nx[r]
            j += 1
    for j in range(ms):
        G2[mk + j, 6 + j] = -1.0
    z = np.empty(nv)
    mult2 = np.empty(mk + ms)
    act2 = np.zeros(nv, np.int64)
    _gi(P2, c2, G2, h2, np.zeros(0, np.int64), 1e-12, 1e-10, 10 * (mk + ms + nv) + 20, z, mult2, act2, info)
    fin = True
    for q in range(nv):
        fin = fin and math.isfinite(z[q])
    for q in range(6):
        x[q] = z[q]
    return 0 if info[0] == 0 and fin else 1


def _chol_solve(H, g, x):
    """``x = -H^-1 g`` for a symmetric positive definite ``H`` (6, 6), by Cholesky; False if it is not."""
    n = g.shape[0]
    Lc = np.zeros((n, n))
    if not cholesky(H, Lc, n):
        return False
    for i in range(n):
        x[i] = -g[i]
    cholesky_solve(Lc, x, x, n)
    return True


def _elastic(cx, Ax, h, nx, hard, m, x):
    """The elastic problem (Q2) without its slacks: at the optimum ``t_i = nx_i max(0, Ax_i x - h_i)``, so
    (Q2) is ``min (1/2)|x|^2 + cx^T x + (rho/2) sum_soft nx_i^2 max(0, Ax_i x - h_i)^2`` s.t. the hard rows.
    On a guess ``S`` of the soft rows that are violated the penalty is the quadratic
    ``(rho/2) sum_S nx_i^2 (Ax_i x - h_i)^2``: solve that QP on the hard rows (6 unknowns), take ``S`` anew
    from its solution, and stop when ``S`` repeats -- then the KKT conditions of (Q2) hold (the
    multiplier of soft row ``i`` is ``rho nx_i t_i``). Into ``x`` (6,); returns 0, or 1 when ``S`` did not
    settle in 30 rounds or a QP failed (the caller then solves (Q2) as written)."""
    rho = RELAX_PENALTY
    mh = 0
    for r in range(m):
        if hard[r]:
            mh += 1
    Ah = np.empty((mh, 6))
    bh = np.empty(mh)
    j = 0
    for r in range(m):
        if hard[r]:
            for q in range(6):
                Ah[j, q] = Ax[r, q]
            bh[j] = h[r]
            j += 1
    inS = np.zeros(m, np.bool_)
    for r in range(m):                                          # first guess: violated at -cx
        s = -h[r]
        for q in range(6):
            s -= Ax[r, q] * cx[q]
        inS[r] = (not hard[r]) and s > 0
    Hs = np.empty((6, 6))
    gs = np.empty(6)
    mult = np.empty(mh)
    act = np.zeros(6, np.int64)
    info = np.zeros(3, np.int64)
    no_warm = np.zeros(0, np.int64)
    for _ in range(30):
        for p in range(6):
            gs[p] = cx[p]
            for q in range(6):
                Hs[p, q] = 1.0 if p == q else 0.0
        for r in range(m):
            if inS[r]:
                w = rho * nx[r] * nx[r]
                for p in range(6):
                    gs[p] -= w * h[r] * Ax[r, p]
                    for q in range(6):
                        Hs[p, q] += w * Ax[r, p] * Ax[r, q]
        if mh == 0:                                             # no hard row: x = -Hs^-1 gs (Cholesky)
            if not _chol_solve(Hs, gs, x):
                return 1
        else:
            _gi(Hs, gs, Ah, bh, no_warm, 1e-12, 1e-10, 10 * (mh + 6) + 20, x, mult, act, info)
            if info[0] != 0:
                return 1
        same = True
        for r in range(m):
            if hard[r]:
                continue
            s = -h[r]
            for q in range(6):
                s += Ax[r, q] * x[q]
            tol = 1e-12 * (1.0 + abs(h[r]))
            if (inS[r] and s < -tol) or (not inS[r] and s > tol):
                same = False
                inS[r] = not inS[r]
        if same:
            return 0
    return 1


def _kernel(lo, hi, k0, k1, cMo, R, cam, csd, marks, on_surf, hat, fsid, kind, mode, route, ref, sref, fstar,
            astar, Rh, gain, ag, vmax, K, T, stop_tol, stop_rel, div_factor, qpp, n_contour, noise, status, why,
            iterations, final, e0, path, err, trace, TF, TE, TV, TP, TG, TOK, arm, warm, nwarm):
    """In place over the runs ``lo:hi`` still going, steps ``k0:k1`` (as ``fast6._kernel``, whose
    observation ``fast6._observe`` and arm helpers it calls), under the QP law: ``err`` (N,) gets an
    ``ERR_*`` code where the rows cannot be built; ``warm`` (N, 6), ``nwarm`` (N, 1) the warm start of
    each run (``nwarm`` -1: none)."""
    noisy, sig, cs, Zc, Zm, rows = noise
    nc = cs.shape[1]
    on_arm, Qa, MR = arm[0], arm[11], arm[12]
    lower, upper, vlim = arm[7], arm[8], arm[9]
    nj = Qa.shape[1]
    three, nf = fsid >= S, NF[fsid]                 # the 3-DOF sets: no marks
    mmax = 4 + 4 * 2 + 2 + 12 + 2 * nj
    f, e, L, L2, A6, b6, Q, v = _scratch()
    Z = np.zeros((20, 7))                          # _law3's scratch
    mk, ms = np.zeros((2, 2)), np.zeros((2, 3))    # the marks' pixels and rays
    P, F = np.zeros(3), np.zeros(10)
    Wn = np.zeros((8, nc))
    Sn = np.zeros((64, 4))
    Ar = np.zeros((mmax, 6))
    br = np.zeros(mmax)
    hard = np.zeros(mmax, np.bool_)
    hi_, lo_ = np.zeros(max(nj, 1)), np.zeros(max(nj, 1))
    qn = np.zeros(nj)
    Jc = np.zeros((6, nj))
    wMc = np.zeros((4, 4))
    oM = np.zeros((nj + 2, 4, 4))
    for i in range(lo, hi):
        if status[i] != 0 or err[i] != 0:
            continue
        M, hat_i, fst_i, ref_i, sref_i, ast_i = cMo[i], hat[i], fstar[i], ref[i], sref[i], astar[i]   # (views once per run)
        hu0, hv0, hax, hay = hat_i[2], hat_i[3], hat_i[10], hat_i[11]        # (fast.camera_vector)
        if k0 == 0:                             # (the arm's start state, |f* - f*|)
            e0[i] = _run_start(i, M, fst_i, nf, arm, wMc, Jc, oM)
        for k in range(k0, k1):
            lost, detail, gu, gv, m20, m11, m02, s0, s1, s2 = _observe(
                M, R, cam, csd, marks, on_surf, 0 if three else marks.shape[0], hat_i, route, noisy, sig[i], cs, Zc,
                Zm, rows[i], Wn, Sn, Q, P, mk, F, ms)
            if lost != 0:
                status[i] = 3
                why[i, 0], why[i, 1], why[i, 2] = lost, detail, k
                break
            # the classical twist as fast6's kernel computes it (written out in both: fast6._kernel says why)
            if three:                   # s, sp, sr, ellipse: the classical twist of fast6's kernel (_law3)
                en = _law3(fsid, s0, s1, s2, gu, gv, m20, m11, m02, hu0, hv0, hax, hay, f, e, fst_i, mode, Rh[i],
                           gain[i], ag, vmax, L, L2, A6, Z, v)
                bad = -1
            else:
                bad, en = _control6s(s0, s1, s2, ms, fsid, kind, mode, ref_i, sref_i, fst_i, ast_i, Rh[i],
                                     gain[i], ag, vmax, f, e, L, L2, A6, b6, Q, v)
            if bad >= 0:
                status[i] = 3
                why[i, 0], why[i, 1], why[i, 2] = 3, bad, k
                break
            if k == 0:
                e0[i] = en
            final[i] = en
            verdict = _verdict(en, v, e0[i], k, K, stop_tol, stop_rel, div_factor)
            going = verdict == 0
            if going:                           # the QP law (simulation._qp_step)
                if on_arm:
                    for j in range(nj):         # (C4) with margin 0, gamma 1
                        hi_[j] = min(vlim[j], max(0.0, (upper[j] - Qa[i, j]) / T))
                        lo_[j] = max(-vlim[j], min(0.0, (lower[j] - Qa[i, j]) / T))
                m = _law(s0, s1, s2, hat_i, fsid, mode, f, e, fst_i, ast_i,
                         Rh[i], gain[i], ag, vmax, qpp, n_contour, on_surf, L, L2, Q, MR[i], hi_, lo_, nj, Ar, br, hard,
                         warm[i], nwarm[i], v)
                if m < 0:
                    err[i] = -m
                    break
            if on_arm:
                if not _end_step(i, k, verdict, v, T, M, arm, qn, wMc, Jc, oM, status, why, iterations, path, trace,
                                 TF, TE, TV, TP, TG, TOK, gu, gv, f, e, nf):
                    break
            elif _close_step(i, k, verdict, going, v, M, status, why, iterations, trace, TF, TE, TV, TP, TG, TOK,
                             gu, gv, f, e, nf):
                path[i] += _move(M, v, T)
            else:
                break


def _law(s0, s1, s2, hat, fsid, mode, f, e, fst, ast, Rh, lam, ag, vmax, qpp,
         n_contour, on_surf, L, L2, Q, Mres, hi, lo, nj, Ar, br, hard, warm, nwarm, v):
    """The QP law after ``_control6s`` (as ``simulation._qp_step``): ``O^ = R^ s`` (the controller's s),
    ``P^ = R^ (P/R)`` (``Q[14]``, left there by ``_control6``), ``L^`` at the current or desired features
    or their mean, the rows (the arm's joint rows from ``Mres``, ``lo``, ``hi``; ``nj = 0``: none) and the
    law, for the estimated camera ``hat`` (``fast.camera_vector``). ``v`` holds the classical twist on
    entry, the QP law's on exit; returns the law's code (0-3) or ``-ERR_*`` when the rows cannot be
    built. ``qpp`` = (margin px, sin(mark margin), gamma, T)."""
    three, nf = fsid >= S, NF[fsid]
    O = np.empty(3)
    O[0], O[1], O[2] = Rh * s0, Rh * s1, Rh * s2
    Pm = np.empty((0 if three else 2, 3))
    for j in range(Pm.shape[0]):
        for r in range(3):
            Pm[j, r] = Rh * Q[14][j, r]
    if three:
        _estimate3(fsid, f, fst, mode, Rh, nf, L, L2)
    elif mode == 1:
        _interaction(fsid, fst, Rh, ast[0], ast[1], L, Q)
    else:
        _interaction(fsid, f, Rh, Q[14][0], Q[14][1], L, Q)
        if mode == 2:
            _interaction(fsid, fst, Rh, ast[0], ast[1], L2, Q)
            for p in range(nf):
                for q in range(6):
                    L[p, q] = 0.5 * (L[p, q] + L2[p, q])
    m = _rows(O, Rh, Pm, on_surf, hat, qpp[0], qpp[1], qpp[3], qpp[2],
              n_contour, vmax[0], vmax[3], Mres, hi, lo, nj, Ar, br, hard)
    if m < 0:
        return m
    v0 = np.empty(6)
    for j in range(6):
        v0[j] = v[j]
    # the law (Q1)-(Q2) (control_qp.solve_velocity_qp), written here rather than in a function of its own
    # (one library less for numba to optimise again): the rows normalised in place, 0 when the classical
    # twist keeps them, else (Q1) in the variables where the task Hessian is the identity (_task), else the
    # elastic (Q2) (_elastic), else (Q2) with slacks (_slacks), else the zero twist; ``warm[:nwarm[0]]``
    # holds the rows of the last (Q1) active set and is updated (``nwarm[0] = -1``: no warm start)
    A, b = Ar, br
    tol = TOL
    mk = 0
    for r in range(m):                                          # unit rows; zero rows dropped
        nr = math.sqrt(A[r, 0] * A[r, 0] + A[r, 1] * A[r, 1] + A[r, 2] * A[r, 2]
                       + A[r, 3] * A[r, 3] + A[r, 4] * A[r, 4] + A[r, 5] * A[r, 5])
        if nr > 1e-12:
            for q in range(6):
                A[mk, q] = A[r, q] / nr
            b[mk] = b[r] / nr
            hard[mk] = hard[r]
            mk += 1
    ok = True
    for r in range(mk):
        s = -b[r]
        for q in range(6):
            s += A[r, q] * v0[q]
        if not s <= tol:
            ok = False
            break
    if ok:
        for q in range(6):
            v[q] = v0[q]
        return 0
    for p in range(nf):                 # a non-finite L^ or e poses no (Q1): the zero twist, "failed"
        fin = math.isfinite(e[p])
        for q in range(6):
            fin = fin and math.isfinite(L[p, q])
        if not fin:
            for q in range(6):
                v[q] = 0.0
            return 3
    Tm = np.empty((6, 6))                                       # v = Tm x
    cx = np.empty(6)
    _task(L, nf, e, lam, ag, Tm, cx)
    Ax = np.empty((mk, 6))
    bx = np.empty(mk)
    nx = np.empty(mk)
    hq = np.empty(mk)
    bmax = 0.0
    for r in range(mk):
        s2 = 0.0
        for q in range(6):
            s = 0.0
            for p in range(6):
                s += A[r, p] * Tm[p, q]
            Ax[r, q] = s
            s2 += s * s
        nr = math.sqrt(s2)
        nx[r] = nr if nr > 0 else 1.0
        for q in range(6):
            Ax[r, q] /= nx[r]
        bx[r] = b[r] / nx[r]
        hq[r] = bx[r] - tol
        bmax = max(bmax, abs(bx[r]))
    Axc = Ax
    x = np.empty(6)
    mult = np.empty(mk)
    act = np.zeros(6, np.int64)
    info = np.zeros(3, np.int64)
    wv = np.empty(max(nwarm[0], 0), np.int64)
    for j in range(wv.shape[0]):
        wv[j] = warm[j]
    I6 = np.zeros((6, 6))
    for j in range(6):
        I6[j, j] = 1.0
    _gi(I6, cx, Axc, hq, wv, 1e-12, 1e-10, 10 * (mk + 6) + 20, x, mult, act, info)
    if nwarm[0] >= 0:
        nwarm[0] = info[1] if info[0] == 0 else 0
        for j in range(info[1]):
            warm[j] = act[j]
    fin = True
    for q in range(6):
        fin = fin and math.isfinite(x[q])
    code = 3
    if info[0] == 0 and fin:
        worst = -math.inf if mk else 0.0
        for r in range(mk):
            s = -bx[r]
            for q in range(6):
                s += Axc[r, q] * x[q]
            worst = max(worst, s)
        if worst <= 10 * tol * max(1.0, bmax):
            code = 1
    # else (Q2) on 6 unknowns, else (Q2) as written (slacks as unknowns), else the zero twist
    if code == 3 and (_elastic(cx, Axc, hq, nx, hard, Axc.shape[0], x) == 0
                      or _slacks(cx, Axc, bx, nx, hard, Axc.shape[0], x) == 0):
        code = 2
    for p in range(6):                  # the twist v = T x of the solved problem's variables
        s = 0.0
        if code != 3:
            for q in range(6):
                s += Tm[p, q] * x[q]
        v[p] = s
    return code


def _step(mp, mk, hat, fsid, kind, mode, ref, sref, fst, ast, R_, lam, vmax, qpp, n_contour, on_surf, v):
    """One free-camera QP-law step from the pixel moments ``mp`` (5,) and the marks' pixels ``mk`` (2, 2):
    the twist into ``v`` (6,); returns the law's status (0-3) or -1 (an invalid root), -2 (rows error)."""
    f, e, L, L2, A6, b6, Q, v0 = _scratch()
    ag = np.zeros(4)                           # a constant gain (an array, as the kernel's: one compiled _law)
    hu0, hv0, hax, hay, hxi = hat[2], hat[3], hat[10], hat[11], hat[4]     # (fast.camera_vector)
    bad, _ = _control6(mp[0], mp[1], mp[2], mp[3], mp[4], mk, hu0, hv0, hax, hay, hxi, fsid, kind, mode,
                       ref, sref, fst, ast, R_, lam, ag, vmax, f, e, L, L2, A6, b6, Q, v0)
    if bad >= 0:
        return -1
    mmax = 4 + 4 * 2 + 2 + 12
    nwarm = np.zeros(1, np.int64)
    nwarm[0] = -1
    z1 = np.zeros(1)
    none = np.zeros((1, 6))                  # no joint rows (a non-literal 0: the kernel's compiled _law)
    s0, s1, s2 = _s_of(mp[0], mp[1], mp[2], mp[3], mp[4], hu0, hv0, hax, hay, hxi)
    code = _law(s0, s1, s2, hat, fsid, mode, f, e, fst, ast, R_,
                lam, ag, vmax, qpp, n_contour, on_surf, L, L2, Q, none, z1, z1, none.shape[0] - 1,
                np.zeros((mmax, 6)), np.zeros(mmax), np.zeros(mmax, np.bool_), np.zeros(6, np.int64), nwarm, v0)
    for j in range(6):
        v[j] = v0[j]
    return -2 if code < 0 else code


#: the helpers compiled as functions of their own. Each is one more library that its callers link and
#: optimise again (no CPython wrapper: they are called from the jitted code only).
_HELPERS = ("_law", "_pixel_row", "_sphere_extremes", "_rows")
#: the helpers inlined into their one caller, :func:`_law` (numba ``inline="always"``: measured, that
#: saves more than numba's inliner costs here; inlining into larger callers, or nested, costs more than it saves)
_INLINED = ("_task", "_slacks", "_chol_solve", "_elastic")
_compiled = {}


#: the compiled six-DOF kernel's helpers this kernel calls (compiled by fast6._get)
_SHARED = ("_law3", "_estimate3", "_cam_image", "_contour_frame", "_contour_point", "_gain_of", "_record", "_s_of", "_verdict", "_control6", "_control6s", "_interaction", "_move", "_observe",
           "_scratch", "_svd", "_run_start", "_close_step", "_end_step")


def _get():
    """The compiled kernel and step (compiled once, cached on disk by numba)."""
    if not _compiled:
        g = globals()
        fast6._get()
        for name in _SHARED:
            g[name] = getattr(fast6, name)
        g["_gi"] = qp_solver.compiled()
        opts = {"cache": True, "nogil": True, "error_model": "numpy"}
        inner = dict(opts, no_cpython_wrapper=True, no_cfunc_wrapper=True)
        lean = dict(inner, _nrt=False)
        for name, fn in (("_task_scales", task_scales), ("_perspective_point_rows", perspective_point_rows),
                         ("_unified_point_jacobian", unified_point_jacobian), ("_motion_row", motion_row),
                         ("_perspective_extreme", perspective_extreme), ("_mark_visibility_row", mark_visibility_row)):
            g[name] = numba.njit(**lean)(fn)                      # control_qp's rows: one description, compiled here
        for name in _HELPERS:
            g[name] = numba.njit(**inner)(getattr(g[name], "py_func", g[name]))
        for name in _INLINED:
            g[name] = numba.njit(inline="always", **inner)(getattr(g[name], "py_func", g[name]))
        from . import cameras, control, control_qp, fast, jitcache, linalg
        from .features import sphere, sr
        deps = (fast, fast6, qp_solver, plants, control, control_qp, sphere, sr, cameras, linalg)   # the files of the helpers it links
        _compiled["kernel"] = jitcache.track(numba.njit(**opts)(_kernel), *deps)   # serial: fast.run_chunks threads it
        _compiled["step"] = jitcache.track(numba.njit(**opts)(_step), *deps)
    return _compiled


_gi = qp_solver._gi_solve
_task_scales, _perspective_point_rows, _unified_point_jacobian = task_scales, perspective_point_rows, unified_point_jacobian
_motion_row, _perspective_extreme, _mark_visibility_row = motion_row, perspective_extreme, mark_visibility_row


def _qp_args(scenario):
    c = scenario.control
    return np.array([c.margin_px, math.sin(np.radians(c.mark_margin_deg)), c.qp_gamma, c.period], float)


def run(scenario, cMo, params, ref, f_star, aux_star=None, record="summary", warm=False):
    """N runs of the QP law computed by the compiled kernel (arguments and result as :func:`spherevs.fast6.run`).

    ``warm`` warm-starts each (Q1) from the previous step's active rows (the same twists, to rounding;
    off by default: measured on Table I starts it saves nothing, the problems being tiny).

    Raises
    ------
    ValueError
        As the NumPy path: the sphere's tangent cone behind the estimated camera, or the estimated
        camera inside the sphere, when the rows are built.
    """
    head, state, buffers, nm = fast6._inputs(scenario, cMo, params, ref, f_star, aux_star, record)
    N, c = cMo.shape[0], scenario.control
    status, why, iterations, final, e0, path = state
    err = np.zeros(N, np.int64)
    tail = (*state, err, record == "trace", *buffers, fast6._arm_args(scenario.plant, N), np.zeros((N, 6), np.int64),
            np.full((N, 1), 0 if warm else -1, np.int64))
    run_steps(_get()["kernel"], N, int(c.iterations), noise_args(scenario, N, nm, params.noise_px),
              params.seed, (*head, _qp_args(scenario), int(c.n_contour)), tail)
    if err.any():
        raise ValueError(_ERRORS[int(err[np.nonzero(err)[0][0]])])
    tr = trace_of(buffers, iterations) if record == "trace" else None
    return status, why, iterations, final, e0, path, head[0], tr


def qp_step(mp, marks_px, cam_hat, fs, ref, f_star, R_hat, gain, control, target_on_surface, vmax=None,
            interaction="current", aux_star=None):
    """One free-camera QP-law step, compiled: pixel moments ``(5,)`` and the marks' pixels ``(2, 2)`` ->
    ``(twist (6,), law status)`` (status 0 unconstrained, 1 (Q1), 2 relaxed (Q2), 3 failed; NaN twist
    when a mark's eq-32 root is invalid). ``control`` is the scenario's ``ControlConfig`` (margins, gamma,
    period, contour samples); the rest as :func:`spherevs.fast6.step_6dof`."""
    fsid = fast6.FEATURES.index(fs.name)
    cdRo, s_ref = ref if fsid == fast6.ST else (ref, np.zeros(3))
    hat = camera_vector(cam_hat)
    qpp = np.array([control.margin_px, math.sin(np.radians(control.mark_margin_deg)), control.qp_gamma,
                    control.period], float)
    fst = np.zeros(7)
    fst[:len(f_star)] = f_star
    v = np.zeros(6)
    code = _get()["step"](np.asarray(mp, float), np.asarray(marks_px, float), hat, fsid, fast6.KINDS.index(fs.kind),
                          fast6.MODES.index(interaction), np.asarray(cdRo, float), np.asarray(s_ref, float), fst,
                          np.zeros((2, 3)) if aux_star is None else np.array(aux_star, float), float(R_hat),
                          float(gain), np.full(6, np.inf) if vmax is None else np.asarray(vmax, float), qpp,
                          int(control.n_contour), np.array(target_on_surface, np.int64), v)
    if code == -1:
        v[:] = np.nan
    elif code == -2:
        raise ValueError("qp_step: the sphere's image is unbounded in the estimated camera")
    return v, int(code)
