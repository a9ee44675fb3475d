"""Image-based rows of the reproduction: the paper's set-ups closed through rendered images
(``spherevs.imaging``: ray-cast render, measurement from pixels), against the analytic loop."""
from __future__ import annotations

import copy

import numpy as np

from . import setups
from .claims import Claim, run

__all__ = ["claims_images", "IMAGE_STEPS"]

#: iterations of each image-based run (the analytic run is cut to the same length)
IMAGE_STEPS = 300


def _pair(d, steps=IMAGE_STEPS):
    d = copy.deepcopy(d)
    d["control"]["iterations"] = steps
    _, a = run(d)
    d["images"] = {}
    sc, b = run(d)
    return sc, a, b


def fig20():
    """Fig 20: a special sphere (soccer ball, R = 9.5 cm) seen by a fisheye camera, sn, converges."""
    R = 0.095
    cam = {"model": "fisheye", "px": 250.0, "py": 250.0, "u0": 320.0, "v0": 240.0, "width": 640, "height": 480,
           "k1": -0.02, "k2": 0.003}
    return {"camera": cam, "target": {"kind": "special", "radius": R},
            "control": {"features": "sn", "gain": 0.5, "radius_estimate": R, "period": 0.04, "iterations": 500},
            "start": {"cMo": [[0.9950041652780258, 0, 0.09983341664682815, 0.25],
                              [0, 1, 0, -0.1], [-0.09983341664682815, 0, 0.9950041652780258, 0.7],
                              [0, 0, 0, 1]]},
            "goal": {"cMo": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.6], [0, 0, 0, 1]]}}


def claims_images(out):
    rows = []
    cases = [("fig7", "Fig 7 (perspective, ideal)", setups.fig7()),
             ("fig8", "Fig 8 (R^ = 10R)", setups.fig8()),
             ("fig9", "Fig 9 (R^ = 0.1R)", setups.fig9()),
             ("fig10", "Fig 10 (calibration errors)", setups.fig10()),
             ("fig12", "Fig 12 (paracatadioptric, ideal)", setups.fig12()),
             ("fig13", "Fig 13 (paracatadioptric, R^ = 5R)", setups.fig13()),
             ("fig14", "Fig 14 (paracatadioptric, sp, mirror start)", setups.fig14("sp"))]
    for key, title, d in cases:
        sc, a, b = _pair(d)
        ea, eb = a.error_norm(), b.error_norm()
        n = min(len(ea), len(eb))
        # |e| traces (sp's theta error starts at pi exactly: from pixels it may go round the other side)
        dev = float(np.max(np.abs(eb[:n] - ea[:n])) / ea[0])
        measured = (f"{IMAGE_STEPS} iterations from pixels ({b.status}): largest gap between the |e| traces "
                    f"{dev:.1e} of |e_0|; |e| {eb[0]:.3g} -> {eb[-1]:.3g} (analytic {ea[0]:.3g} -> {ea[-1]:.3g})")
        if sc.calibration_error:
            # the sub-pixel edge model of the measurement uses the (wrong) calibration: the features
            # differ from the analytic ones, but the loop must still reach the true goal
            pos = float(np.linalg.norm(b.o[-1] - sc.goal_cMo[:3, 3]))
            rows.append(Claim(f"{key}_images", f"{title} closed through rendered images (measured with the "
                              "wrong intrinsics): converges to the true goal",
                              measured + f"; true position error at the end {pos:.1e} m (analytic "
                              f"{np.linalg.norm(a.o[-1] - sc.goal_cMo[:3, 3]):.1e} m)",
                              b.status == a.status and pos < 5e-3 and eb[-1] < 0.05 * eb[0]))
            continue
        rows.append(Claim(f"{key}_images", f"{title} closed through rendered images: the same behaviour as "
                          "the analytic loop", measured, b.status == a.status and dev < 1e-2))
    sc, r = run(dict(fig20(), images={}))
    n = r.iterations_to(1e-2)
    pos = float(np.linalg.norm(r.o[-1] - sc.goal_cMo[:3, 3]))
    rows.append(Claim("fig20_fisheye_images", "Fig 20 (special sphere, fisheye camera, from images): the "
                      "loop converges",
                      f"{r.status}, {n} iterations to 1e-2 |e_0|, final |e| = {r.final_error_norm:.2e}, "
                      f"true position error at the end {pos:.1e} m",
                      n is not None and pos < 1e-3 and r.status != "target_lost"))
    return rows
