"""Image-based rows of the reproduction: the paper's set-ups closed through rendered images
(``spherevs.imaging``: ray-cast render, measurement from pixels), against the analytic loop."""
from __future__ import annotations

import copy

import numpy as np

from ..geometry import thetau
from ..imaging.accuracy import ACCURACY_CAMERAS, ACCURACY_DIAMETERS, accuracy_sweep
from . import setups
from .claims import Claim, run

__all__ = ["claims_images", "accuracy_claim", "IMAGE_STEPS"]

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


def fig19():
    """Fig 19: a non-spherical target (a decoration balloon: an ellipsoid whose semi-axes differ by 15%,
    with two surface marks) servoed with the sphere model, R^ = 6.5 cm, sn, from images.

    The controller's ``h2`` is ``lambda_min`` (SPEC 5): the paper's eq (13) takes the moment across the
    centroid's direction, which for an elongated blob jumps at the image centre (where the goal image
    is). The measurement's edge model takes its geometry from the blob's own moment ellipse, which
    an ellipsoid's silhouette (a conic too) also fits. Also ``examples/fig19_balloon.toml``."""
    start = [[0.968639698531532, -0.039649054564399, 0.245285725024699, 0.05],   # 0.102 m, 15 deg away
             [0.057741536180823, 0.996079962316441, -0.067012115853442, -0.04],
             [-0.241667228701414, 0.079073770264392, 0.967131991730163, 0.68],
             [0, 0, 0, 1]]
    return {"camera": {"model": "perspective", "px": 800.0, "py": 800.0, "u0": 320.0, "v0": 240.0,
                       "width": 640, "height": 480},
            "target": {"kind": "ellipsoid", "semi_axes": [0.06, 0.065, 0.069],
                       "marks": [[0.0, 0.0, -0.069], [0.0, 0.043233723178413, -0.051523944919097]]},
            "control": {"features": "sn", "gain": 0.5, "radius_estimate": 0.065, "interaction": "current",
                        "period": 0.04, "iterations": 300, "h2": "lambda_min"},
            "images": {},
            "start": {"cMo": start},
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
            # the pixel moments do not depend on the calibration; the wrong intrinsics enter at eq 20
            pos = float(np.linalg.norm(b.o[-1] - sc.goal_cMo[:3, 3]))
            rows.append(Claim(f"{key}_images", f"{title} closed through rendered images (measured with the "
                              "wrong intrinsics): the same behaviour as the analytic loop, towards the true goal",
                              measured + f"; true position error at the end {pos:.1e} m (analytic "
                              f"{np.linalg.norm(a.o[-1] - sc.goal_cMo[:3, 3]):.1e} m)",
                              b.status == a.status and dev < 1e-2 and pos < 5e-3 and eb[-1] < 0.05 * eb[0]))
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
    sc, r = run(fig19())
    en = r.error_norm()
    pos = float(np.linalg.norm(r.o[-1] - sc.goal_cMo[:3, 3]))
    rot = float(np.degrees(np.linalg.norm(thetau(r.cMo[-1][:3, :3] @ sc.goal_cMo[:3, :3].T))))
    rows.append(Claim("fig19_balloon_images", "Fig 19 (non-spherical target: an ellipsoid with semi-axes 15% "
                      "apart, servoed with the sphere model, R^ = 6.5 cm, sn, from images): the loop converges",
                      f"{r.status}, |e| {en[0]:.3g} -> {en[-1]:.2e} (x{en[0] / en[-1]:.0f}) in {len(en) - 1} "
                      f"iterations; true position error at the end {pos * 1e3:.2f} mm (start "
                      f"{np.linalg.norm(r.o[0] - sc.goal_cMo[:3, 3]) * 1e3:.0f} mm), rotation {rot:.3f} deg",
                      r.status not in ("target_lost", "diverged") and en[-1] * 100 <= en[0] and pos < 3e-3))
    rows.append(accuracy_claim())
    return rows


def accuracy_claim(noise_sigma=2.0):
    """Issue 4's accuracy row: s from rendered 640 x 480 images against the true O/R, noise-free
    (bound 1e-3) and with sensor noise (reported), for each camera of the sweep."""
    parts, ok = [], True
    for name, cam in ACCURACY_CAMERAS.items():
        r = accuracy_sweep(cam, noise_sigma=noise_sigma)
        c, n = r["clean"], r["noisy"]
        ok &= bool(len(c) >= 20 and c.max() <= 1e-3)
        parts.append(f"{name} ({len(c)} poses): max {c.max():.1e}, median {np.median(c):.1e}; sigma = "
                     f"{noise_sigma:g}: max {n.max():.1e}, rms {np.sqrt(np.mean(n ** 2)):.1e}")
    return Claim("measurement_accuracy", "Measurement from pixels: on rendered 640 x 480 images of a ball "
                 f"{ACCURACY_DIAMETERS[0]}-{ACCURACY_DIAMETERS[-1]} px across, |s - O/R| / |O/R| <= 1e-3 "
                 f"without noise (with sigma = {noise_sigma:g} grey levels: reported)", "; ".join(parts), ok)
