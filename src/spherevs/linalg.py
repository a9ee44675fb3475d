"""Small dense solves written once for NumPy-side callers and numba's compiled code.

Each function is registered with ``numba.extending.register_jitable``: plain Python where it is
called from Python, compiled into every kernel that calls it (the QP solver's core, :mod:`spherevs.fastqp`'s
step, the image kernels' brightness fits, the contour route's plane fit in the loop and in the
image kernels). A kernel that calls these from another file keeps its cache
true with :func:`spherevs.jitcache.track`. The lowest floor: imports nothing from spherevs.
"""
import math

try:                                                            # optional: spherevs[fast]
    from numba.extending import register_jitable as _jitable
except ImportError:                                             # pragma: no cover - depends on extras
    def _jitable(f):
        return f

__all__ = ["cholesky", "cholesky_solve", "sym3_min_eigvec"]


@_jitable
def cholesky(H, L, n):
    """``H = L L^T`` for the leading ``n x n`` block: the lower factor into ``L`` (which may be ``H``
    itself: factored in place; the upper triangle is not written). Returns False when ``H`` is not
    positive definite (``L`` then partly written)."""
    for j in range(n):
        s = H[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return False
        L[j, j] = math.sqrt(s)
        for i in range(j + 1, n):
            t = H[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / L[j, j]
    return True


@_jitable
def cholesky_solve(L, b, x, n):
    """``x = (L L^T)^-1 b`` from the lower factor of :func:`cholesky` (``L y = b``, then ``L^T x = y``);
    ``x`` may be ``b`` (solved in place)."""
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * x[k]
        x[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]


@_jitable
def sym3_min_eigvec(A, V):
    """The unit eigenvector of the smallest eigenvalue of a symmetric ``A`` (3, 3), by cyclic Jacobi
    rotations (``A <- J^T A J``, ``V <- V J``, pairs (0, 1), (0, 2), (1, 2), until the off-diagonal is
    1e-18 of the diagonal); ``A`` ends diagonal and ``V`` (3, 3, scratch) holds the eigenvectors.
    Returns its three components (the first of equal smallest eigenvalues): the normal of a total
    least squares plane when ``A`` is a scatter matrix (derivations §12.2)."""
    for p in range(3):
        for q in range(3):
            V[p, q] = 1.0 if p == q else 0.0
    for sweep in range(50):
        off = A[0, 1] * A[0, 1] + A[0, 2] * A[0, 2] + A[1, 2] * A[1, 2]
        if off <= 1e-36 * (A[0, 0] * A[0, 0] + A[1, 1] * A[1, 1] + A[2, 2] * A[2, 2]) or off == 0.0:
            break
        for k in range(3):
            p, q = (0, 1) if k == 0 else ((0, 2) if k == 1 else (1, 2))
            if A[p, q] == 0.0:
                continue
            th = (A[q, q] - A[p, p]) / (2.0 * A[p, q])
            t = (1.0 if th >= 0 else -1.0) / (abs(th) + math.sqrt(th * th + 1.0))
            c = 1.0 / math.sqrt(t * t + 1.0)
            s = t * c
            for r in range(3):
                ap, aq = A[r, p], A[r, q]
                A[r, p], A[r, q] = c * ap - s * aq, s * ap + c * aq
            for r in range(3):
                ap, aq = A[p, r], A[q, r]
                A[p, r], A[q, r] = c * ap - s * aq, s * ap + c * aq
            for r in range(3):
                vp, vq = V[r, p], V[r, q]
                V[r, p], V[r, q] = c * vp - s * vq, s * vp + c * vq
    k = 0 if (A[0, 0] <= A[1, 1] and A[0, 0] <= A[2, 2]) else (1 if A[1, 1] <= A[2, 2] else 2)
    return V[0, k], V[1, k], V[2, k]
