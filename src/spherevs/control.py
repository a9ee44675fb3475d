"""Control law (19): ``v = -lambda L^+ (s - s*)``, with ViSP's saturation and adaptive gain.

Batch-first: features ``(..., n)``, twists ``(..., 6)`` = ``(v, w)`` in the current camera frame.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["AdaptiveGain", "adaptive_gain", "saturate", "control_law"]


@dataclass(frozen=True)
class AdaptiveGain:
    """ViSP's ``vpAdaptiveGain``: ``lambda(x) = (l0 - linf) exp(-l0' x / (l0 - linf)) + linf``.

    Parameters
    ----------
    gain_zero : float
        ``l0``, the gain at ``x = 0``.
    gain_inf : float
        ``linf``, the gain as ``x -> inf``.
    slope_zero : float
        ``l0'``, the slope of the gain at ``x = 0``.
    """

    gain_zero: float
    gain_inf: float
    slope_zero: float

    def __call__(self, x):
        x = np.asarray(x, float)
        return adaptive_gain(x, self.gain_zero, self.gain_inf, self.slope_zero) + np.zeros_like(x)


def adaptive_gain(x, gain_zero, gain_inf, slope_zero):
    """ViSP's ``vpAdaptiveGain`` at ``x``: ``lambda(x) = (l0 - linf) exp(-l0' x / (l0 - linf)) + linf``
    (derivations §7.1). One description for the NumPy path (arrays) and the compiled kernels
    (scalars: :mod:`spherevs.fast` compiles this function)."""
    a = gain_zero - gain_inf
    if a == 0:
        return gain_inf
    return a * np.exp(-slope_zero * x / a) + gain_inf


def saturate(v, max_linear=None, max_angular=None):
    """Scale each whole twist by ``min(1, min_i vmax_i / |v_i|)``, as ViSP's ``vpRobot::saturateVelocities``.

    Parameters
    ----------
    v : ndarray, shape (..., 6)
    max_linear, max_angular : float or None
        Bounds on each translational (m/s) and rotational (rad/s) component; None for no bound.
    """
    if max_linear is None and max_angular is None:
        return v
    vmax = np.array([np.inf if max_linear is None else max_linear] * 3
                    + [np.inf if max_angular is None else max_angular] * 3)
    a = np.abs(v)
    with np.errstate(divide="ignore"):
        ratio = np.where(a > vmax, vmax / np.where(a > 0, a, 1.0), 1.0)
    return v * ratio.min(axis=-1, keepdims=True)


def control_law(feature_set, f, f_star, R_hat, gain=0.5, interaction="current",
                max_linear=None, max_angular=None, aux=None, aux_star=None):
    """Camera twist of the law (19), ``v = -lambda L^+ e`` with ``e = f - f*``.

    Parameters
    ----------
    feature_set : spherevs.features.FeatureSet
    f, f_star : ndarray, shape (..., n)
        Current and desired features, as the controller measures them.
    R_hat : float or ndarray, shape (...)
        Estimated sphere radius, m.
    gain : float, ndarray (...) or AdaptiveGain
        ``lambda``; an :class:`AdaptiveGain` is evaluated at ``x = |L^+ e|_inf``.
    interaction : {"current", "desired", "mean"}
        Where ``L^`` is evaluated.
    max_linear, max_angular : float or None
        Optional saturation (see :func:`saturate`).
    aux, aux_star : optional
        Interaction data of the current and desired images (see ``FeatureSet.aux``).

    Returns
    -------
    v : ndarray, shape (..., 6)
    e : ndarray, shape (..., n)
    """
    e = feature_set.error(f, f_star)
    u = feature_set.pinv_times(f, f_star, e, R_hat, interaction, aux, aux_star)  # L^+ e
    if isinstance(gain, AdaptiveGain):
        lam = gain(np.max(np.abs(u), axis=-1))
    else:
        lam = np.asarray(gain, float)
    v = -lam[..., None] * u if np.ndim(lam) else -float(lam) * u                 # (19)
    return saturate(v, max_linear, max_angular), e
