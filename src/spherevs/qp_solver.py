r"""A dense solver for small strictly convex quadratic programs (the QP law's 6 unknowns).

Problem
-------

    minimise   (1/2) x^T H x + g^T x      subject to   A x <= b,   lb <= x <= ub           (QP)

with ``H`` ``(n, n)`` symmetric positive definite (``n`` a handful: 6 for the twist, 6 + m for the
elastic problem of :mod:`spherevs.control_qp`) and ``m`` up to a few dozen rows. ``H`` must be
positive definite: a rank-deficient task (``L^`` with fewer than 6 independent rows) is made so by
the caller's Tikhonov term ``eps I`` (in :mod:`spherevs.control_qp`'s (Q1), which extends the
law (19) of derivations §7: ``eps`` is ``regularisation`` times the smallest non-zero squared singular
value of the task, 1e-10 by default, which biases the task by that relative amount); a ``H`` whose Cholesky factorisation fails is reported with status
``"not_convex"``, never silently regularised here.

Method: the dual active-set method of Goldfarb and Idnani (Math. Programming 27, 1983), which suits a
strictly convex ``H`` and needs no feasible starting point:

1. With ``H = L L^T`` (Cholesky) and ``z = L^T x`` the problem becomes
   ``min (1/2)|z|^2 + gt^T z`` s.t. ``N z <= c``, ``gt = L^-1 g``, rows ``N_i = L^-1 a_i / |L^-1 a_i|``
   and ``c_i = b_i / |L^-1 a_i|`` (unit rows: violations are distances in ``z``).
   A zero row ``0 <= b_i`` is dropped, or makes the problem infeasible when ``b_i < 0``.
2. Start from the unconstrained minimum ``z = -gt`` with an empty active set ``W`` (or from a warm
   start, 5.), which is *dual feasible*: ``z`` minimises the objective subject to the rows of ``W``
   held as equalities, with multipliers ``u_W >= 0``.
3. Pick the most violated row ``p`` (``N_p z - c_p > tol (1 + |c_p|)``); none: ``z`` is optimal.
   With ``N_W^T = Q R`` (thin QR, Gram-Schmidt twice), the primal direction is
   ``d = -(I - Q Q^T) N_p^T`` (the part of the row normal outside the active normals) and the dual
   one ``r = R^-1 Q^T N_p^T``: moving ``t`` along them keeps the rows of ``W`` at equality, lowers
   ``u_W`` by ``t r``, raises ``u_p`` by ``t`` and lowers ``p``'s violation by ``t |d|^2``.
   The full step ``t2 = violation / |d|^2`` (``inf`` when ``d = 0``: ``N_p`` depends linearly on
   ``W``) and the partial step ``t1 = min over r_j > 0 of u_j / r_j`` (``inf`` if no ``r_j > 0``).
   ``t = min(t1, t2)``; ``t = inf``: **infeasible** (the violated row is a non-negative combination
   of active rows that cannot be relaxed: Farkas). ``t = t2``: ``p`` joins ``W``, back to 3.
   ``t = t1``: the blocking row leaves ``W``, repeat 3. with the same ``p``.
   Each full step strictly increases the objective, so an active set never recurs: the method ends
   in a finite number of steps (an iteration cap reports ``"max_iter"`` for safety).
4. ``x = L^-T z``; the multipliers of the original rows are ``u_i / |L^-1 a_i|``.
5. Warm start: a list of rows (e.g. the previous control step's active set). The linearly independent
   ones are held as equalities, ``u_W = -(N_W N_W^T)^-1 (N_W gt + c_W)``, and the row with the most
   negative multiplier is dropped until ``u_W >= 0``: a dual feasible start from which 3. proceeds.
   When the guess is right, the solve takes no iteration beyond this check.

The core (:func:`_gi_solve`) is written with explicit loops: it is compiled with numba when it is
installed (``spherevs[fast]``), and the very same function runs in the interpreter otherwise, giving
the same numbers (to rounding, checked in tests/test_qp_solver.py). A compiled caller may call
``_gi_solve`` directly (all its arguments are arrays or scalars).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .linalg import cholesky as _cholesky    # (the factor of step 1; fastqp's equality-free step too)

try:                                                            # optional: spherevs[fast]
    import numba
    from numba.extending import register_jitable as _jitable    # plain Python, and compilable when called
except ImportError:                                             # pragma: no cover - depends on extras
    numba = None

    def _jitable(f):
        return f

__all__ = ["QPResult", "QP_SOLVER_STATUSES", "solve_qp", "solve_prepared", "compiled"]

OPTIMAL, INFEASIBLE, MAX_ITER, NOT_CONVEX = 0, 1, 2, 3
#: Status names, indexed by the core's integer status.
QP_SOLVER_STATUSES = ("optimal", "infeasible", "max_iter", "not_convex")


@_jitable
def _qr(N, act, q, Q, R, w):
    """Thin QR of ``N[act[:q]]^T`` (``Q`` ``(n, q)`` orthonormal columns, ``R`` upper triangular) by
    modified Gram-Schmidt applied twice; returns the smallest ``R_jj``."""
    n = Q.shape[0]
    small = np.inf
    for j in range(q):
        a = act[j]
        for i in range(n):
            w[i] = N[a, i]
        for k in range(q):
            R[k, j] = 0.0
        for _ in range(2):
            for k in range(j):
                s = 0.0
                for i in range(n):
                    s += Q[i, k] * w[i]
                R[k, j] += s
                for i in range(n):
                    w[i] -= s * Q[i, k]
        nr = 0.0
        for i in range(n):
            nr += w[i] * w[i]
        nr = math.sqrt(nr)
        R[j, j] = nr
        small = min(small, nr)
        for i in range(n):
            Q[i, j] = w[i] / nr if nr > 0.0 else 0.0
    return small


@_jitable
def _project(N, p, Q, q, y, d):
    """``y = Q^T N_p``, ``d = N_p - Q y`` (twice, for orthogonality); returns ``|d|^2``."""
    n = Q.shape[0]
    for i in range(n):
        d[i] = N[p, i]
    for k in range(q):
        y[k] = 0.0
    for _ in range(2):
        for k in range(q):
            s = 0.0
            for i in range(n):
                s += Q[i, k] * d[i]
            y[k] += s
            for i in range(n):
                d[i] -= s * Q[i, k]
    s = 0.0
    for i in range(n):
        s += d[i] * d[i]
    return s


@_jitable
def _back(R, q, y, r):
    """``r = R^-1 y`` (upper triangular ``R`` ``(q, q)``)."""
    for j in range(q - 1, -1, -1):
        s = y[j]
        for k in range(j + 1, q):
            s -= R[j, k] * r[k]
        r[j] = s / R[j, j]


def _gi_solve(H, g, A, b, warm, tol, dep_tol, max_iter, x, lam, act, info):
    """Goldfarb-Idnani dual active set for (QP) without bounds (module docstring, steps 1-5).

    Parameters
    ----------
    H : (n, n) float array, symmetric positive definite.
    g : (n,) float array.
    A : (m, n) float array.
    b : (m,) float array.
    warm : (k,) int array, row indices to try first as the active set (may be empty).
    tol : float, feasibility tolerance on unit rows, relative to ``1 + |c_i|``.
    dep_tol : float, a row whose normal lies within this (unit-row) distance of the active normals'
        span is treated as linearly dependent on them.
    max_iter : int, cap on the number of steps.
    x : (n,) float array, out: the solution (the last iterate when not optimal).
    lam : (m,) float array, out: the multipliers of the rows (0 for inactive rows).
    act : (n,) int array, out: the active rows ``act[:info[1]]``.
    info : (3,) int array, out: ``(status, number of active rows, iterations)``.
    """
    n = g.shape[0]
    m = b.shape[0]
    # 1. Cholesky H = L L^T (lower L)
    L = np.zeros((n, n))
    if not _cholesky(H, L, n):
        info[0] = NOT_CONVEX
        info[1] = 0
        info[2] = 0
        for i in range(n):
            x[i] = np.nan
        return
    gt = np.empty(n)                                            # L^-1 g
    for i in range(n):
        s = g[i]
        for k in range(i):
            s -= L[i, k] * gt[k]
        gt[i] = s / L[i, i]
    N = np.empty((m, n))                                        # rows L^-1 a_i, unit
    c = np.empty(m)
    scale = np.empty(m)
    usable = np.zeros(m, np.bool_)
    status = OPTIMAL
    for r_ in range(m):
        nr = 0.0
        for i in range(n):
            s = A[r_, i]
            for k in range(i):
                s -= L[i, k] * N[r_, k]
            N[r_, i] = s / L[i, i]
            nr += N[r_, i] * N[r_, i]
        nr = math.sqrt(nr)
        scale[r_] = nr
        amax = 0.0
        for i in range(n):
            amax = max(amax, abs(A[r_, i]))
        if nr > 1e-14 * amax and nr > 0.0:
            for i in range(n):
                N[r_, i] /= nr
            c[r_] = b[r_] / nr
            usable[r_] = True
        else:                                                   # a zero row: 0 <= b_r
            c[r_] = 0.0
            if b[r_] < -tol * (1.0 + abs(b[r_])):
                status = INFEASIBLE
    z = np.empty(n)
    for i in range(n):
        z[i] = -gt[i]
    Q = np.zeros((n, n))
    R = np.zeros((n, n))
    w = np.empty(n)
    y = np.empty(n)
    d = np.empty(n)
    r = np.empty(n)
    u = np.zeros(n + 1)
    inact = np.zeros(m, np.bool_)
    q = 0
    iters = 0
    # 5. warm start: independent rows of the guess at equality, then drop negative multipliers
    if status == OPTIMAL and warm.shape[0] > 0:
        for jw in range(warm.shape[0]):
            p = warm[jw]
            if q >= n or p < 0 or p >= m or not usable[p] or inact[p]:
                continue
            if _project(N, p, Q, q, y, d) > dep_tol * dep_tol:
                act[q] = p
                inact[p] = True
                q += 1
                _qr(N, act, q, Q, R, w)
        while q > 0:
            for j in range(q):                                  # y = R^-T c_W, t = -Q^T gt - y
                s = c[act[j]]
                for k in range(j):
                    s -= R[k, j] * y[k]
                y[j] = s / R[j, j]
            for j in range(q):
                s = 0.0
                for i in range(n):
                    s += Q[i, j] * gt[i]
                y[j] = -s - y[j]
            _back(R, q, y, u)                                   # u_W = R^-1 t
            kmin = -1
            umin = 0.0
            for j in range(q):
                if u[j] < umin:
                    umin = u[j]
                    kmin = j
            if kmin < 0:
                for i in range(n):                              # z = -gt - Q t
                    s = 0.0
                    for k in range(q):
                        s += Q[i, k] * y[k]
                    z[i] = -gt[i] - s
                break
            inact[act[kmin]] = False
            for j in range(kmin, q - 1):
                act[j] = act[j + 1]
            q -= 1
            _qr(N, act, q, Q, R, w)
        if q == 0:
            for i in range(n):
                z[i] = -gt[i]
    # 3. main loop
    while status == OPTIMAL:
        p = -1
        worst = 0.0
        for i in range(m):
            if usable[i] and not inact[i]:
                s = -c[i]
                for k in range(n):
                    s += N[i, k] * z[k]
                if s > tol * (1.0 + abs(c[i])) and s > worst:
                    worst = s
                    p = i
        if p < 0:
            break
        up = 0.0
        while True:
            iters += 1
            if iters > max_iter:
                status = MAX_ITER
                break
            dn2 = _project(N, p, Q, q, y, d)
            _back(R, q, y, r)
            t1 = np.inf
            kb = -1
            for j in range(q):
                if r[j] > 1e-14:
                    ratio = u[j] / r[j]
                    if ratio < t1:
                        t1 = ratio
                        kb = j
            viol = -c[p]
            for k in range(n):
                viol += N[p, k] * z[k]
            t2 = viol / dn2 if dn2 > dep_tol * dep_tol else np.inf
            t = min(t1, t2)
            if t == np.inf:
                status = INFEASIBLE
                break
            if t2 < np.inf:
                for i in range(n):
                    z[i] -= t * d[i]
            for j in range(q):
                u[j] -= t * r[j]
            up += t
            if t2 <= t1:                                        # full step: p joins the active set
                act[q] = p
                u[q] = up
                inact[p] = True
                q += 1
                _qr(N, act, q, Q, R, w)
                break
            inact[act[kb]] = False                              # partial step: the blocking row leaves
            for j in range(kb, q - 1):
                act[j] = act[j + 1]
                u[j] = u[j + 1]
            q -= 1
            u[q] = 0.0
            _qr(N, act, q, Q, R, w)
    # 4. back to x = L^-T z and the original rows' multipliers
    for i in range(n - 1, -1, -1):
        s = z[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]
    for i in range(m):
        lam[i] = 0.0
    for j in range(q):
        lam[act[j]] = u[j] / scale[act[j]]
    info[0] = status
    info[1] = q
    info[2] = iters


_jit = {}


def compiled():
    """The numba-compiled core (compiled on first use, cached on disk), or None without numba."""
    if numba is None:
        return None
    if "gi" not in _jit:
        from . import jitcache, linalg
        _jit["gi"] = jitcache.track(numba.njit(cache=True, nogil=True, error_model="numpy")(_gi_solve), linalg)
    return _jit["gi"]


_NO_WARM = np.zeros(0, np.int64)


def solve_prepared(H, g, A, b, warm=None, tol=1e-12, dep_tol=1e-10, max_iter=None, use_numba=True):
    """The core of :func:`solve_qp` without its checks and bounds, for callers whose arrays are
    already C-contiguous float64 ``H`` ``(n, n)``, ``g`` ``(n,)``, ``A`` ``(m, n)``, finite ``b`` ``(m,)``
    (and ``warm`` an int64 array or None): ``(x, multipliers, status code, active rows, iterations)``
    (status codes index :data:`QP_SOLVER_STATUSES`)."""
    n, m = g.shape[0], b.shape[0]
    x = np.empty(n)
    lam = np.empty(m)
    act = np.zeros(n, np.int64)
    info = np.zeros(3, np.int64)
    core = compiled() if use_numba else None
    (core or _gi_solve)(H, g, A, b, _NO_WARM if warm is None else warm, float(tol), float(dep_tol),
                        int(10 * (m + n) + 20 if max_iter is None else max_iter), x, lam, act, info)
    return x, lam, int(info[0]), act[:int(info[1])].copy(), int(info[2])


@dataclass
class QPResult:
    """Result of :func:`solve_qp`.

    Attributes
    ----------
    x : ndarray (n,)
        Solution (the last iterate when the status is not ``"optimal"``; NaN for ``"not_convex"``).
    status : str
        One of :data:`QP_SOLVER_STATUSES`.
    active : ndarray of int
        Indices of the active rows of the stacked ``[A; I; -I]`` (the ``A`` rows first, then the
        finite upper bounds, then the finite lower bounds, in their order), in the order they joined.
    multipliers : ndarray (m,)
        Lagrange multipliers ``>= 0`` of the rows of ``A`` (0 for an inactive row).
    bound_multipliers : ndarray (n,)
        Multipliers of the bounds: ``> 0`` for an active upper bound, ``< 0`` for an active lower one.
    objective : float
        ``(1/2) x^T H x + g^T x``.
    iterations : int
        Steps of the dual method (0 when the warm start or the unconstrained minimum was optimal).
    """

    x: np.ndarray
    status: str
    active: np.ndarray
    multipliers: np.ndarray
    bound_multipliers: np.ndarray
    objective: float
    iterations: int


def solve_qp(H, g, A=None, b=None, lb=None, ub=None, warm_start=None, tol=1e-12, dep_tol=1e-10,
             max_iter=None, use_numba=True):
    """Solve (QP) (module docstring) by the Goldfarb-Idnani dual active-set method.

    Parameters
    ----------
    H : array_like, shape (n, n)
        Symmetric positive definite Hessian (only its lower triangle is read).
    g : array_like, shape (n,)
        Linear term.
    A : array_like, shape (m, n), optional
        Inequality rows ``A x <= b``.
    b : array_like, shape (m,), optional
    lb, ub : array_like, shape (n,), optional
        Bounds (``-inf`` / ``inf`` entries for none).
    warm_start : sequence of int, optional
        Rows of the stacked ``[A; upper bounds; lower bounds]`` (numbered as ``QPResult.active``)
        to start from, e.g. the previous solve's ``active``.
    tol : float
        Feasibility tolerance, on rows scaled to unit norm in the metric of ``H``, relative to
        ``1 + |b_i|`` (scaled likewise).
    dep_tol : float
        Linear-dependence threshold of a row on the active rows (unit rows).
    max_iter : int, optional
        Default ``10 (m + n) + 20``.
    use_numba : bool
        Use the compiled core when numba is installed (default).

    Returns
    -------
    QPResult
        Status ``"optimal"``, ``"infeasible"`` (no ``x`` satisfies the rows: a certificate was found),
        ``"max_iter"`` or ``"not_convex"`` (``H`` not positive definite).

    Raises
    ------
    ValueError
        Shapes that do not match, or non-finite ``H``, ``g``, ``A``, ``b``.
    """
    H = np.ascontiguousarray(H, dtype=float)
    g = np.ascontiguousarray(g, dtype=float).reshape(-1)
    n = g.shape[0]
    if H.shape != (n, n):
        raise ValueError(f"solve_qp: H must be ({n}, {n}), got {H.shape}")
    if A is None:
        A = np.zeros((0, n))
        b = np.zeros(0)
    A = np.ascontiguousarray(A, dtype=float).reshape(-1, n) if np.size(A) else np.zeros((0, n))
    b = np.ascontiguousarray(b, dtype=float).reshape(-1)
    m_rows = A.shape[0]
    if b.shape != (m_rows,):
        raise ValueError(f"solve_qp: b must be ({m_rows},), got {b.shape}")
    if not math.isfinite(H.sum() + g.sum() + A.sum()) or math.isnan(b.sum()):    # one cheap test first
        if not (np.isfinite(H).all() and np.isfinite(g).all() and np.isfinite(A).all()
                and not np.isnan(b).any()):
            raise ValueError("solve_qp: H, g, A must be finite and b not NaN")
    nb_up = 0
    up_idx = lo_idx = np.zeros(0, np.int64)
    if lb is not None or ub is not None:
        ubv = np.full(n, np.inf) if ub is None else np.broadcast_to(np.asarray(ub, float), (n,))
        lbv = np.full(n, -np.inf) if lb is None else np.broadcast_to(np.asarray(lb, float), (n,))
        up_idx = np.nonzero(np.isfinite(ubv))[0]
        lo_idx = np.nonzero(np.isfinite(lbv))[0]
        nb_up = up_idx.size
        eye = np.eye(n)
        A = np.concatenate([A, eye[up_idx], -eye[lo_idx]])
        b = np.concatenate([b, ubv[up_idx], -lbv[lo_idx]])
    # an infinite b_i is no constraint: drop it (the core needs finite c)
    finite = None if math.isfinite(b.sum()) else np.isfinite(b)
    if finite is not None:
        if np.any(b == -np.inf):
            return QPResult(np.full(n, np.nan), "infeasible", np.zeros(0, np.int64), np.zeros(m_rows),
                            np.zeros(n), np.nan, 0)
        keep = np.nonzero(finite)[0]
        A2, b2 = np.ascontiguousarray(A[keep]), np.ascontiguousarray(b[keep])
    else:
        keep = None
        A2, b2 = A, b
    if warm_start is None or len(warm_start) == 0:
        warm = np.zeros(0, np.int64)
    else:
        warm = np.asarray(warm_start, np.int64).reshape(-1)
        if keep is not None:
            where = np.full(b.shape[0], -1, np.int64)
            where[keep] = np.arange(keep.size)
            warm = where[np.clip(warm, 0, b.shape[0] - 1)]
    x, lam, status, active, iters = solve_prepared(H, g, A2, b2, warm, tol, dep_tol, max_iter, use_numba)
    lam_all = np.zeros(b.shape[0])
    if keep is not None:
        active = keep[active]
        lam_all[keep] = lam
    else:
        lam_all = lam
    bound = np.zeros(n)
    bound[up_idx] += lam_all[m_rows:m_rows + nb_up]
    bound[lo_idx] -= lam_all[m_rows + nb_up:]
    obj = float(0.5 * x @ H @ x + g @ x) if status != NOT_CONVEX else np.nan
    return QPResult(x, QP_SOLVER_STATUSES[status], active, lam_all[:m_rows].copy(), bound, obj, iters)
