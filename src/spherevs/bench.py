"""Benchmarks, reported as ratios against baselines measured in the same invocation."""
from __future__ import annotations

import timeit

import numpy as np

from .cameras import PerspectiveCamera
from .control import control_law
from .features import get_feature_set, s_from_moments
from .projection import moments_to_normalised, pixel_moments

__all__ = ["step_3dof", "numpy_baseline_step_3dof", "bench"]


def step_3dof(mp, cam_hat, s_star, R_hat, gain, fs=None):
    """One 3-DOF control step, pixel moments -> twist, with the library's functions (eqs 20, 13-16, 19, 21)."""
    mn = moments_to_normalised(mp, cam_hat.ax, cam_hat.ay, cam_hat.u0, cam_hat.v0)
    s = s_from_moments(mn, cam_hat.xi)
    return control_law(fs or get_feature_set("s"), s, s_star, R_hat, gain)[0]


def numpy_baseline_step_3dof(mp, cam_hat, s_star, R_hat, gain):
    """The same step written plainly with numpy: eq (16) and ``v = -lambda pinv(Ls) e``."""
    gx = (mp[0] - cam_hat.u0) / cam_hat.px
    gy = (mp[1] - cam_hat.v0) / cam_hat.py
    n20 = mp[2] / cam_hat.px ** 2
    n11 = mp[3] / (cam_hat.px * cam_hat.py)
    n02 = mp[4] / cam_hat.py ** 2
    h2 = (gx ** 2 + gy ** 2) / (4 * n20 * gy ** 2 + 4 * n02 * gx ** 2 - 8 * n11 * gx * gy)
    s = np.array([gx * h2 / np.sqrt(h2 + 1), gy * h2 / np.sqrt(h2 + 1), np.sqrt(h2 + 1)])
    S = np.array([[0, -s[2], s[1]], [s[2], 0, -s[0]], [-s[1], s[0], 0]])
    L = np.hstack([-np.eye(3) / R_hat, S])
    return -gain * np.linalg.pinv(L) @ (s - s_star)


def _best_us(fn, repeat=7, number=2000):
    return min(timeit.repeat(fn, repeat=repeat, number=number)) / number * 1e6


def bench(quick=False):
    """Time one 3-DOF step (moments -> v) of the library and of the plain-numpy baseline.

    Returns
    -------
    dict
        ``{"step_us": {"3dof": float}, "baseline_us": {"numpy": {"3dof": float}}}``
    """
    cam = PerspectiveCamera(800.0, 800.0, 320.0, 240.0)
    R = 0.02
    mp = pixel_moments(np.array([0.12, -0.08, 0.8]), R, cam)
    s_star = np.array([0.0, 0.0, 20.0])
    fs = get_feature_set("s")
    v1 = step_3dof(mp, cam, s_star, R, 0.5, fs)
    v2 = numpy_baseline_step_3dof(mp, cam, s_star, R, 0.5)
    assert np.allclose(v1, v2, rtol=1e-9, atol=1e-12), "library and baseline steps disagree"
    number = 200 if quick else 2000
    ours = _best_us(lambda: step_3dof(mp, cam, s_star, R, 0.5, fs), number=number)
    base = _best_us(lambda: numpy_baseline_step_3dof(mp, cam, s_star, R, 0.5), number=number)
    return {"step_us": {"3dof": ours}, "baseline_us": {"numpy": {"3dof": base}}}
