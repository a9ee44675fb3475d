"""Baseline: ``sr = (r, os)`` of Cowan & Chang, ``r = R/|O|``, ``os = O/|O|`` (derivations §9)."""
from __future__ import annotations

import numpy as np

from ..geometry import skew

__all__ = ["sr_from_s", "lsr_terms", "interaction_sr", "pinv_sr_times", "sr_error_to_s"]


def sr_from_s(s):
    """``(r, os)`` from ``s = O/R``: ``r = 1/|s|``, ``os = s/|s|``. ``(..., 3) -> (..., 4)``."""
    s = np.asarray(s, float)
    n = np.linalg.norm(s, axis=-1, keepdims=True)
    return np.concatenate([1.0 / n, s / n], -1)


def lsr_terms(r, o0, o1, o2, R):
    """The translational entries of ``Lsr`` at ``sr = (r, os)`` (derivations §9): the first row
    ``(r^2/R) os^T`` (3 values), then ``-(r/R)(I3 - os os^T)`` row by row (9 values). Plain arithmetic:
    the one description for :func:`interaction_sr` (arrays) and the compiled kernel (floats,
    :mod:`spherevs.fast6`)."""
    a = r * r / R
    b = -(r / R)
    return (a * o0, a * o1, a * o2,
            b * (1.0 - o0 * o0), b * (0.0 - o0 * o1), b * (0.0 - o0 * o2),
            b * (0.0 - o1 * o0), b * (1.0 - o1 * o1), b * (0.0 - o1 * o2),
            b * (0.0 - o2 * o0), b * (0.0 - o2 * o1), b * (1.0 - o2 * o2))


def interaction_sr(sr, R):
    """``[[ (r^2/R) os^T, 0 ], [ -(r/R)(I3 - os os^T), [os]x ]]``, ``(..., 4) -> (..., 4, 6)``
    (:func:`lsr_terms`, then ``[os]x``).

    Rank 3: the four features are bound by ``|os| = 1``.
    """
    sr = np.asarray(sr, float)
    R = np.asarray(R, float)
    t = lsr_terms(sr[..., 0], sr[..., 1], sr[..., 2], sr[..., 3], R)
    L = np.zeros(np.broadcast_shapes(sr.shape[:-1], R.shape) + (4, 6))
    L[..., 0, :3] = np.stack(np.broadcast_arrays(*t[:3]), -1)
    L[..., 1:, :3] = np.stack(np.broadcast_arrays(*t[3:]), -1).reshape(L.shape[:-2] + (3, 3))
    L[..., 1:, 3:] = skew(sr[..., 1:])
    return L


def sr_error_to_s(r, o0, o1, o2, e0, e1, e2, e3):
    """``T^+ e`` for ``Lsr = T Ls`` (derivations §9): ``T = d sr / d s = [-r^2 os^T; r (I - os os^T)]``
    (4x3, full column rank) at ``sr = (r, os)``, so ``Lsr^+ = Ls^+ T^+`` and
    ``T^+ e = -(e_r / r^2) os + (e_os - os (os . e_os)) / r``. Plain arithmetic: the one description
    for :func:`pinv_sr_times` (arrays) and the compiled kernel (floats). Returns 3 values."""
    d = (o0 * e1 + o1 * e2) + o2 * e3
    a = -e0 / (r * r)
    return a * o0 + (e1 - o0 * d) / r, a * o1 + (e2 - o1 * d) / r, a * o2 + (e3 - o2 * d) / r


def pinv_sr_times(sr, R, e):
    """``Lsr(sr, R)^+ e`` in closed form, ``Ls^+ T^+ e`` (:func:`sr_error_to_s`, then eq 21 at
    ``s = os / r``), the SVD pseudo-inverse's value without the SVD. ``(..., 4) -> (..., 6)``."""
    from .sphere import pinv_s_times
    sr = np.asarray(sr, float)
    e = np.asarray(e, float)
    es = np.stack(sr_error_to_s(sr[..., 0], sr[..., 1], sr[..., 2], sr[..., 3],
                                e[..., 0], e[..., 1], e[..., 2], e[..., 3]), -1)
    return pinv_s_times(sr[..., 1:] / sr[..., 0:1], R, es)
