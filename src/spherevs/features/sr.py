"""Baseline: ``sr = (r, os)`` of Cowan & Chang, ``r = R/|O|``, ``os = O/|O|`` (derivations §9)."""
from __future__ import annotations

import numpy as np

from ..geometry import skew

__all__ = ["sr_from_s", "interaction_sr"]


def sr_from_s(s):
    """``(r, os)`` from ``s = O/R``: ``r = 1/|s|``, ``os = s/|s|``. ``(..., 3) -> (..., 4)``."""
    s = np.asarray(s, float)
    n = np.linalg.norm(s, axis=-1, keepdims=True)
    return np.concatenate([1.0 / n, s / n], -1)


def interaction_sr(sr, R):
    """``[[ (r^2/R) os^T, 0 ], [ -(r/R)(I3 - os os^T), [os]x ]]``, ``(..., 4) -> (..., 4, 6)``.

    Rank 3: the four features are bound by ``|os| = 1``.
    """
    sr = np.asarray(sr, float)
    R = np.asarray(R, float)[..., None, None]
    r = sr[..., 0, None, None]
    os = sr[..., 1:]
    L = np.zeros(sr.shape[:-1] + (4, 6))
    L[..., 0:1, :3] = (r * r / R) * os[..., None, :]
    P = np.eye(3) - os[..., :, None] * os[..., None, :]
    L[..., 1:, :3] = -(r / R) * P
    L[..., 1:, 3:] = skew(os)
    return L
