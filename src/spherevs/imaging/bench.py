"""Timings of the renderer and the measurement on 640 x 480 frames, next to OpenCV's full-frame
``cv2.moments`` on the same images (measured in the same invocation, reported as ratios)."""
from __future__ import annotations

import time

import cv2
import numpy as np

from ..cameras import FisheyeCamera, PerspectiveCamera, UnifiedCamera
from ..targets import CCTarget
from .measure import MeasureOptions, measure
from .render import RenderOptions, render

__all__ = ["bench_imaging", "bench_pose", "BENCH_CAMERAS"]

R = 0.02

#: the cameras timed
BENCH_CAMERAS = {
    "perspective": PerspectiveCamera(800.0, 800.0, 320.0, 240.0),
    "paracatadioptric": UnifiedCamera(300.0, 300.0, 320.0, 240.0, xi=1.0, phi=2.0, dead_zone_radius=20.0),
    "fisheye": FisheyeCamera(300.0, 300.0, 320.0, 240.0, k1=-0.03, k2=0.002),
}


def bench_pose(camera, pixel=(400.0, 200.0), diameter=100.0, radius=R, facing=True):
    """A pose ``cMo`` whose ball (of ``radius``, m) is imaged centred near ``pixel``, about ``diameter`` px
    across; with the target's ``-z`` axis (where the default marks are) facing the camera, or
    (``facing=False``) the identity rotation, as in the scenario files."""
    d = camera.lift(np.asarray(pixel, float))
    da = float(np.linalg.norm(camera.lift(np.asarray(pixel, float) + (1.0, 0.0)) - d))
    M = np.eye(4)
    if facing:
        x = np.cross([0.0, 1.0, 0.0], d)
        x /= np.linalg.norm(x)
        M[:3, :3] = np.column_stack([x, np.cross(d, x), d])
    M[:3, 3] = d * radius / np.sin(0.5 * diameter * da)
    return M


def _best_ms(fn, number, repeat=5):
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t) / number)
    return best * 1e3


def bench_imaging(quick=False):
    """Time render and measure on 640 x 480 frames.

    For each camera of :data:`BENCH_CAMERAS`, with a ball about 100 px across (:func:`bench_pose`):
    ``render`` of a plain ball and of the CC target (P1 disc
    and P3 bead) with sigma = 2 noise, ``measure`` of the ball alone (default options: the region
    route checked by the limb fit), with its 2 marks, by the region route alone (``limb=False``) and
    in tracking mode (``prediction=`` the ball's ``s`` 0.2 % off, and that of a ball 3-4 px away: both
    must be followed by the limb fit), and ``cv2.moments`` of the whole uint8 frame (the baseline).
    Best of 5 repeats (7 for the ball's measurements).

    Parameters
    ----------
    quick : bool
        Fewer iterations (for tests).

    Returns
    -------
    dict
        ``{"render_ms": {cam: {"ball", "cc_noise"}}, "measure_ms": {cam: {"ball", "marks",
        "ball_region_only", "ball_tracking", "ball_tracking_moved"}},
        "baseline_ms": {"cv2_moments_full": float}, "ratio_to_cv2_moments": {cam: {"render_ball",
        "measure_ball", "measure_marks"}}, "ball_diameter_px": {cam: float}}``
    """
    number = 3 if quick else 30
    tg = CCTarget(R, marks=np.array([[0.0, 0.0, -R], [R / 2, 0.0, -R]])).validate()
    out = {"render_ms": {}, "measure_ms": {}, "baseline_ms": {}, "ratio_to_cv2_moments": {},
           "ball_diameter_px": {}}
    noisy = RenderOptions(noise_sigma=2.0)
    base = []
    for name, cam in BENCH_CAMERAS.items():
        M = bench_pose(cam)
        img = render(cam, M, R)
        img_cc = render(cam, M, tg, noisy)
        r_ball = measure(img, cam, R)
        r_cc = measure(img_cc, cam, R, MeasureOptions(marks=2))
        if not (r_ball.ok and r_cc.ok):
            raise RuntimeError(f"bench: the {name} frames are not measured ({r_ball.reason}, {r_cc.reason})")
        out["render_ms"][name] = {"ball": _best_ms(lambda: render(cam, M, R), number),
                                  "cc_noise": _best_ms(lambda: render(cam, M, tg, noisy), number)}
        mo = MeasureOptions(marks=2)
        region = MeasureOptions(limb=False)
        pred = r_ball.s * 1.002                                   # the previous frame's s, about
        moved = bench_pose(cam, (403.0, 198.0))[:3, 3] / R          # a ball that moved 3-4 px since
        if not (measure(img, cam, R, prediction=pred).route == "limb"
                and measure(img, cam, R, prediction=moved).route == "limb"):
            raise RuntimeError(f"bench: the {name} frame is not tracked")
        out["measure_ms"][name] = {"ball": _best_ms(lambda: measure(img, cam, R), number, 7),
                                   "marks": _best_ms(lambda: measure(img_cc, cam, R, mo), number),
                                   "ball_region_only": _best_ms(lambda: measure(img, cam, R, region), number, 7),
                                   "ball_tracking": _best_ms(lambda: measure(img, cam, R, prediction=pred), number, 7),
                                   "ball_tracking_moved": _best_ms(lambda: measure(img, cam, R, prediction=moved),
                                                                   number, 7)}
        base.append(_best_ms(lambda: cv2.moments(img), number))
        out["ball_diameter_px"][name] = float(2 * np.sqrt(r_ball.area / np.pi))
    b = min(base)
    out["baseline_ms"]["cv2_moments_full"] = b
    for name in BENCH_CAMERAS:
        out["ratio_to_cv2_moments"][name] = {
            "render_ball": out["render_ms"][name]["ball"] / b,
            "measure_ball": out["measure_ms"][name]["ball"] / b,
            "measure_marks": out["measure_ms"][name]["marks"] / b}
    return out
