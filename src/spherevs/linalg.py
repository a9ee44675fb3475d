"""Small dense solves written once for NumPy-side callers and numba's compiled code.

Each function is registered with ``numba.extending.register_jitable``: plain Python where it is
called from Python, compiled into every kernel that calls it (the QP solver's core, :mod:`spherevs.fastqp`'s
step, the image kernels' brightness fits). A kernel that calls these from another file keeps its cache
true with :func:`spherevs.jitcache.track`. The lowest floor: imports nothing from spherevs.
"""
import math

try:                                                            # optional: spherevs[fast]
    from numba.extending import register_jitable as _jitable
except ImportError:                                             # pragma: no cover - depends on extras
    def _jitable(f):
        return f

__all__ = ["cholesky", "cholesky_solve"]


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
