"""Feature sets: value, error, interaction matrix and ``L^+ e`` for each set, batch-first.

``get_feature_set(name)`` returns one of ``s``, ``sp`` (the paper's), ``ellipse`` and ``sr`` (the
baselines it argues against). All take the controller's measurement of the sphere: ``s`` (from the
moments or the plane fit) and, for ``ellipse``, the normalised moments.
"""
from __future__ import annotations

import numpy as np

from .ellipse import interaction_ellipse
from .sphere import (interaction_s, interaction_sp, pinv_s_times, pinv_sp_times, s_from_directions,
                     s_from_moments, sp_error, sp_from_s)
from .sr import interaction_sr, sr_from_s

__all__ = ["FeatureSet", "get_feature_set", "FEATURE_SETS", "s_from_moments", "s_from_directions",
           "interaction_s", "interaction_sp", "interaction_ellipse", "interaction_sr"]

INTERACTION_MODES = ("current", "desired", "mean")


def full_row_rank_pinv_times(L, e):
    """``L^+ e = L^T (L L^T)^-1 e`` for full-row-rank ``L`` ``(..., n, 6)``, by a linear solve."""
    y = np.linalg.solve(L @ np.swapaxes(L, -1, -2), e[..., None])
    return np.einsum("...ji,...jk->...i", L, y)


class FeatureSet:
    """One feature set. Subclasses set ``name``, ``labels`` and the formulas."""

    name = ""
    labels: tuple = ()
    needs_moments = False
    full_row_rank = True
    #: relative singular-value threshold of the SVD pseudo-inverse (ViSP's default 1e-6)
    pinv_rtol = 1e-6

    @property
    def size(self):
        return len(self.labels)

    def value(self, s, mn=None):
        """Feature vector ``(..., n)`` from ``s`` ``(..., 3)`` (and moments ``(..., 5)``)."""
        raise NotImplementedError

    def error(self, f, f_star):
        """``e = f - f*`` ``(..., n)``."""
        return np.asarray(f, float) - np.asarray(f_star, float)

    def interaction(self, f, R):
        """Interaction matrix ``(..., n, 6)`` at ``f`` for radius ``R``."""
        raise NotImplementedError

    def interaction_estimate(self, f, f_star, R, mode="current"):
        """``L^`` at the current features, the desired ones, or their mean (ViSP's CURRENT/DESIRED/MEAN)."""
        if mode == "current":
            return self.interaction(f, R)
        if mode == "desired":
            return self.interaction(f_star, R)
        return 0.5 * (self.interaction(f, R) + self.interaction(f_star, R))

    def pinv_times(self, f, f_star, e, R, mode="current"):
        """``L^+ e`` ``(..., 6)`` with ``L^`` chosen by ``mode``."""
        L = self.interaction_estimate(f, f_star, R, mode)
        if self.full_row_rank:
            return full_row_rank_pinv_times(L, e)
        return np.einsum("...ij,...j->...i", np.linalg.pinv(L, rtol=self.pinv_rtol), e)


class SphereS(FeatureSet):
    """``s = O/R`` (eq 7), ``Ls`` (eq 8), closed-form ``Ls^+`` (eq 21)."""

    name = "s"
    labels = ("s_x", "s_y", "s_z")

    def value(self, s, mn=None):
        return np.asarray(s, float)

    def interaction(self, f, R):
        return interaction_s(f, R)

    def pinv_times(self, f, f_star, e, R, mode="current"):
        # Ls is affine in s, so the MEAN estimate is Ls at the mean of s and s*.
        at = {"current": f, "desired": f_star}.get(mode)
        if at is None:
            at = 0.5 * (np.asarray(f, float) + np.asarray(f_star, float))
        return pinv_s_times(at, R, e)


class SphereSp(FeatureSet):
    """``sp = (rho, theta, sz)`` (eq 17), ``Lsp`` (eq 18); theta error wrapped to (-pi, pi]."""

    name = "sp"
    labels = ("rho", "theta", "s_z")

    def value(self, s, mn=None):
        return sp_from_s(s)

    def error(self, f, f_star):
        return sp_error(f, f_star)

    def interaction(self, f, R):
        return interaction_sp(f, R)

    def pinv_times(self, f, f_star, e, R, mode="current"):
        if mode == "current":
            return pinv_sp_times(f, R, e)
        if mode == "desired":
            return pinv_sp_times(f_star, R, e)
        return super().pinv_times(f, f_star, e, R, mode)


class Ellipse(FeatureSet):
    """Baseline: ``(gx, gy, n20, n11, n02)`` with Chaumette's interaction matrix (perspective only)."""

    name = "ellipse"
    labels = ("g_x", "g_y", "n_20", "n_11", "n_02")
    needs_moments = True
    full_row_rank = False      # 5 moments of a sphere's image, rank 3

    def value(self, s, mn=None):
        if mn is None:
            raise ValueError("control.features: 'ellipse' needs image moments (a perspective camera)")
        return np.asarray(mn, float)

    def interaction(self, f, R):
        return interaction_ellipse(f, R)


class CowanChangSr(FeatureSet):
    """Baseline: ``sr = (r, os)`` of Cowan & Chang; 4 features of rank 3."""

    name = "sr"
    labels = ("r", "os_x", "os_y", "os_z")
    full_row_rank = False      # bound by |os| = 1, rank 3

    def value(self, s, mn=None):
        return sr_from_s(s)

    def interaction(self, f, R):
        return interaction_sr(f, R)


FEATURE_SETS = {c.name: c() for c in (SphereS, SphereSp, Ellipse, CowanChangSr)}


def get_feature_set(name):
    """The feature set called ``name``; ``ValueError`` naming ``control.features`` otherwise."""
    try:
        return FEATURE_SETS[name]
    except KeyError:
        raise ValueError(f"control.features: unknown feature set {name!r} "
                         f"(expected one of {sorted(FEATURE_SETS)})") from None
