"""Feature sets: value, error, interaction matrix and ``L^+ e`` for each set, batch-first.

``get_feature_set(name, target)`` returns one of ``s``, ``sp`` (the paper's 3-DOF sets), ``ellipse``
and ``sr`` (the baselines it argues against), and the six-DOF sets ``sn``, ``st`` (the paper's) and
``scc`` (Cowan & Chang) for a ``"cc"`` or ``"special"`` target. All take the controller's
measurement: ``s`` (from the moments or the plane fit), the normalised moments (``ellipse``) and the
marks lifted to the unit sphere (six-DOF sets), plus, for the six-DOF sets, a reference computed
once from the goal image (``c*Ro`` or ``V*``).
"""
from __future__ import annotations

import numpy as np

from .ellipse import interaction_ellipse
from .sphere import (interaction_s, interaction_sp, pinv_s_times, pinv_sp_times, s_from_directions,
                     s_from_moments, sp_error, sp_from_s)
from .sixdof import (cowan_chang_V, cRo_from_marks, interaction_scc, interaction_sn, interaction_st,
                     L_omega, mark_depths, points_over_R, zeta_of)
from .sr import interaction_sr, pinv_sr_times, sr_from_s
from ..geometry import cross, thetau

__all__ = ["FeatureSet", "get_feature_set", "FEATURE_SETS", "s_from_moments", "s_from_directions",
           "interaction_s", "interaction_sp", "interaction_ellipse", "interaction_sr"]

INTERACTION_MODES = ("current", "desired", "mean")


def full_rank_pinv_times(L, e):
    """``L^+ e`` for a full-rank ``L`` ``(..., n, 6)`` by linear solves, no SVD:
    ``L^T (L L^T)^-1 e`` (n < 6), ``L^-1 e`` (n = 6), ``(L^T L)^-1 L^T e`` (n > 6)."""
    n = L.shape[-2]
    if n == 6:
        return np.linalg.solve(L, e[..., None])[..., 0]
    Lt = np.swapaxes(L, -1, -2)
    if n > 6:
        return np.linalg.solve(Lt @ L, (Lt @ e[..., None]))[..., 0]
    y = np.linalg.solve(L @ Lt, e[..., None])
    return (Lt @ y)[..., 0]


class FeatureSet:
    """One feature set. Subclasses set ``name``, ``labels`` and the formulas.

    ``aux`` arguments carry what an interaction matrix needs beyond the feature values (the marks'
    positions for ``scc``); ``ref`` what the value needs from the goal image.
    """

    name = ""
    labels: tuple = ()
    needs_moments = False
    needs_marks = False
    full_rank = True
    #: relative singular-value threshold of the SVD pseudo-inverse (ViSP's default 1e-6)
    pinv_rtol = 1e-6

    @property
    def size(self):
        return len(self.labels)

    def value(self, s, mn=None, marks=None, ref=None):
        """Feature vector ``(..., n)`` from ``s`` ``(..., 3)`` (moments ``(..., 5)``, marks ``(..., m, 3)``)."""
        raise NotImplementedError

    def reference(self, s, mn=None, marks=None):
        """What :meth:`value` needs from the goal image (None for the 3-DOF sets)."""
        return None

    def aux(self, s, marks=None):
        """What :meth:`interaction` needs beyond the feature values (None for most sets)."""
        return None

    def marks_valid(self, s, marks):
        """Index of the first mark whose eq-32 root is invalid, or -1, ``(...)`` (six-DOF sets)."""
        return np.full(np.shape(s)[:-1], -1)

    def error(self, f, f_star):
        """``e = f - f*`` ``(..., n)``."""
        return np.asarray(f, float) - np.asarray(f_star, float)

    def interaction(self, f, R, aux=None):
        """Interaction matrix ``(..., n, 6)`` at ``f`` for radius ``R``."""
        raise NotImplementedError

    def interaction_estimate(self, f, f_star, R, mode="current", aux=None, aux_star=None):
        """``L^`` at the current features, the desired ones, or their mean (ViSP's CURRENT/DESIRED/MEAN)."""
        if mode == "current":
            return self.interaction(f, R, aux)
        if mode == "desired":
            return self.interaction(f_star, R, aux_star)
        return 0.5 * (self.interaction(f, R, aux) + self.interaction(f_star, R, aux_star))

    def pinv_times(self, f, f_star, e, R, mode="current", aux=None, aux_star=None):
        """``L^+ e`` ``(..., 6)`` with ``L^`` chosen by ``mode``."""
        L = self.interaction_estimate(f, f_star, R, mode, aux, aux_star)
        if self.full_rank:
            return full_rank_pinv_times(L, e)
        return np.einsum("...ij,...j->...i", np.linalg.pinv(L, rtol=self.pinv_rtol), e)


class SphereS(FeatureSet):
    """``s = O/R`` (eq 7), ``Ls`` (eq 8), closed-form ``Ls^+`` (eq 21)."""

    name = "s"
    labels = ("s_x", "s_y", "s_z")

    def value(self, s, mn=None, marks=None, ref=None):
        return np.asarray(s, float)

    def interaction(self, f, R, aux=None):
        return interaction_s(f, R)

    def pinv_times(self, f, f_star, e, R, mode="current", aux=None, aux_star=None):
        # Ls is affine in s, so the MEAN estimate is Ls at the mean of s and s*.
        at = {"current": f, "desired": f_star}.get(mode)
        if at is None:
            at = 0.5 * (np.asarray(f, float) + np.asarray(f_star, float))
        return pinv_s_times(at, R, e)


class SphereSp(FeatureSet):
    """``sp = (rho, theta, sz)`` (eq 17), ``Lsp`` (eq 18); theta error wrapped to (-pi, pi]."""

    name = "sp"
    labels = ("rho", "theta", "s_z")

    def value(self, s, mn=None, marks=None, ref=None):
        return sp_from_s(s)

    def error(self, f, f_star):
        return sp_error(f, f_star)

    def interaction(self, f, R, aux=None):
        return interaction_sp(f, R)

    def pinv_times(self, f, f_star, e, R, mode="current", aux=None, aux_star=None):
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
    full_rank = False      # 5 moments of a sphere's image, rank 3

    def value(self, s, mn=None, marks=None, ref=None):
        if mn is None:
            raise ValueError("control.features: 'ellipse' needs image moments (a perspective camera)")
        return np.asarray(mn, float)

    def interaction(self, f, R, aux=None):
        return interaction_ellipse(f, R)


class CowanChangSr(FeatureSet):
    """Baseline: ``sr = (r, os)`` of Cowan & Chang; 4 features of rank 3."""

    name = "sr"
    labels = ("r", "os_x", "os_y", "os_z")
    full_rank = False      # bound by |os| = 1, rank 3

    def value(self, s, mn=None, marks=None, ref=None):
        return sr_from_s(s)

    def interaction(self, f, R, aux=None):
        return interaction_sr(f, R)

    def pinv_times(self, f, f_star, e, R, mode="current", aux=None, aux_star=None):
        # Lsr = T Ls with T = d sr / d s of full column rank: Lsr^+ = Ls^+ T^+ in closed form (the
        # mean of two Lsr is no such product: the SVD pseudo-inverse there)
        if mode in ("current", "desired"):
            return pinv_sr_times(f if mode == "current" else f_star, R, e)
        return super().pinv_times(f, f_star, e, R, mode)


class SixDof(FeatureSet):
    """Common part of the six-DOF sets: a target ``kind`` ("cc", "special", or "ellipsoid": a
    non-spherical target with two surface marks, modelled as a special sphere) and its two marks."""

    needs_marks = True

    def __init__(self, kind):
        if kind not in ("cc", "special", "ellipsoid"):
            raise ValueError(f"control.features: {self.name!r} needs a marked target "
                             f"(target.kind 'cc', 'special' or 'ellipsoid'), got {kind!r}")
        self.kind = kind

    def marks_valid(self, s, marks):
        _, ok = mark_depths(s, marks[..., : (1 if self.kind == "cc" else 2), :])
        bad = ~ok
        return np.where(bad.any(-1), np.argmax(bad, -1), -1)

    def rotation(self, s, marks):
        """``cRo`` from the image (eqs 29-37)."""
        return cRo_from_marks(s, marks[..., 0, :], marks[..., 1, :], self.kind)[0]


class SixDofSn(SixDof):
    """``sn = (s, theta u)``, theta u of ``c*Rc = c*Ro cRo^T`` (eqs 27-28); ``sn* = (s*, 0)``."""

    name = "sn"
    labels = ("s_x", "s_y", "s_z", "thetau_x", "thetau_y", "thetau_z")

    def reference(self, s, mn=None, marks=None):
        return self.rotation(s, marks)                                     # c*Ro

    def value(self, s, mn=None, marks=None, ref=None):
        cdRc = ref @ np.swapaxes(self.rotation(s, marks), -1, -2)
        return np.concatenate([np.asarray(s, float), thetau(cdRc)], -1)

    def interaction(self, f, R, aux=None):
        return interaction_sn(f, R)

    def pinv_times(self, f, f_star, e, R, mode="current", aux=None, aux_star=None):
        if mode != "current":
            return super().pinv_times(f, f_star, e, R, mode)
        # block-triangular Lsn (27): L_omega u_w = e_theta, u_v = -R (e_s - [s]x u_w)   (40)
        uw = np.linalg.solve(L_omega(f[..., 3:]), e[..., 3:, None])[..., 0]
        R = np.asarray(R, float)[..., None]
        return np.concatenate([-R * (e[..., :3] - cross(f[..., :3], uw)), uw], -1)


class SixDofSt(SixDofSn):
    """``st = (s* - c*Rc s, theta u)`` (eqs 38-39); ``st* = 0``."""

    name = "st"
    labels = ("st_x", "st_y", "st_z", "thetau_x", "thetau_y", "thetau_z")

    def reference(self, s, mn=None, marks=None):
        return self.rotation(s, marks), np.asarray(s, float)               # c*Ro, s*

    def value(self, s, mn=None, marks=None, ref=None):
        cdRo, s_star = ref
        cdRc = cdRo @ np.swapaxes(self.rotation(s, marks), -1, -2)
        st = s_star - np.einsum("...ij,...j->...i", cdRc, s)              # (38)
        return np.concatenate([st, thetau(cdRc)], -1)

    def interaction(self, f, R, aux=None):
        return interaction_st(f, R)

    def pinv_times(self, f, f_star, e, R, mode="current", aux=None, aux_star=None):
        if mode != "current":
            return FeatureSet.pinv_times(self, f, f_star, e, R, mode)
        # block-diagonal (39): u_v = R c*Rc^T e_t, L_omega u_w = e_theta
        from ..geometry import exp_so3
        uw = np.linalg.solve(L_omega(f[..., 3:]), e[..., 3:, None])[..., 0]
        uv = np.asarray(R, float)[..., None] * np.einsum("...ji,...j->...i", exp_so3(f[..., 3:]), e[..., :3])
        return np.concatenate([uv, uw], -1)


class SixDofScc(SixDof):
    """``scc = (r, os, zeta)`` of Cowan & Chang (eqs 25-26), ``zeta = theta u(V V*^T)``; 7 features, rank 6."""

    name = "scc"
    labels = ("r", "os_x", "os_y", "os_z", "zeta_x", "zeta_y", "zeta_z")

    def reference(self, s, mn=None, marks=None):
        return cowan_chang_V(marks[..., 0, :], marks[..., 1, :])           # V*

    def value(self, s, mn=None, marks=None, ref=None):
        V = cowan_chang_V(marks[..., 0, :], marks[..., 1, :])
        return np.concatenate([sr_from_s(s), zeta_of(V, ref)], -1)

    def aux(self, s, marks=None):
        P1, P2, _ = points_over_R(s, marks[..., 0, :], marks[..., 1, :], self.kind)
        return P1, P2

    def interaction(self, f, R, aux=None):
        return interaction_scc(f, R, *aux)


FEATURE_SETS = {c.name: c() for c in (SphereS, SphereSp, Ellipse, CowanChangSr)}
SIX_DOF_SETS = {c.name: c for c in (SixDofSn, SixDofSt, SixDofScc)}
FEATURE_NAMES = sorted(FEATURE_SETS) + sorted(SIX_DOF_SETS)


def get_feature_set(name, target="sphere"):
    """The feature set called ``name`` for a target of kind ``target``.

    Raises
    ------
    ValueError
        Naming ``control.features`` for an unknown set, or a six-DOF set on an unmarked sphere.
    """
    if name in FEATURE_SETS:
        return FEATURE_SETS[name]
    if name in SIX_DOF_SETS:
        return SIX_DOF_SETS[name](target)
    raise ValueError(f"control.features: unknown feature set {name!r} (expected one of {FEATURE_NAMES})")
