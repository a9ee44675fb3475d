"""Accuracy of the measurement on rendered images: ``s`` from the pixels against the true ``O/R``.

The sweep of issue 4's accuracy criterion: 640 x 480 frames, balls 40-200 px across at six places
in the image, for a perspective camera, a unified camera (xi = 0.8), a paracatadioptric camera
(with its dead zone) and a fisheye; each pose rendered noise-free and with Gaussian sensor noise.
Used by the tests (the 1e-3 bound) and by the reproduction report (the figures).
"""
from __future__ import annotations

import numpy as np

from ..cameras import FisheyeCamera, PerspectiveCamera, UnifiedCamera
from ..measurement import visibility
from .bench import bench_pose
from .measure import measure
from .render import RenderOptions, render

__all__ = ["ACCURACY_CAMERAS", "ACCURACY_PIXELS", "ACCURACY_DIAMETERS", "accuracy_sweep", "relative_error"]

#: the cameras of the sweep
ACCURACY_CAMERAS = {
    "perspective": PerspectiveCamera(800.0, 800.0, 320.0, 240.0),
    "unified_xi0.8": UnifiedCamera(480.0, 480.0, 320.0, 240.0, xi=0.8, phi=1.8),
    "paracatadioptric": UnifiedCamera(300.0, 300.0, 320.0, 240.0, xi=1.0, phi=2.0, dead_zone_radius=30.0),
    "fisheye": FisheyeCamera(300.0, 300.0, 320.0, 240.0, k1=-0.03, k2=0.002),
}
#: image centres of the ball (u, v), px, and its diameters, px
ACCURACY_PIXELS = ((170, 130), (470, 130), (170, 350), (470, 350), (250, 300), (420, 200))
ACCURACY_DIAMETERS = (40, 70, 120, 200)


def relative_error(s, cMo, radius):
    """``|s - O/R| / |O/R|`` of a measured ``s`` (3,) against the pose ``cMo`` (4, 4) of a ball of ``radius``."""
    t = np.asarray(cMo)[:3, 3] / radius
    return float(np.linalg.norm(np.asarray(s) - t) / np.linalg.norm(t))


def accuracy_sweep(camera, radius=0.02, noise_sigma=2.0):
    """Measure ``s`` on rendered images of a plain ball over the sweep's poses.

    Parameters
    ----------
    camera : PerspectiveCamera, UnifiedCamera or FisheyeCamera
        A 640 x 480 camera (e.g. one of :data:`ACCURACY_CAMERAS`).
    radius : float
        Ball radius, m.
    noise_sigma : float
        Standard deviation of the sensor noise of the noisy renders, grey levels (seeded per pose).

    Returns
    -------
    dict
        ``{"clean": (n,) relative errors, "noisy": (n,) relative errors, "results": [(cMo, clean
        result, noisy result)], "skipped": int}``; poses whose ball is not wholly in view (e.g. on the
        dead zone) are skipped. A pose whose image is not measured ``ok`` has the error ``inf``.
    """
    clean, noisy, results, skipped = [], [], [], 0
    for k, (px, diam) in enumerate((p, d) for p in ACCURACY_PIXELS for d in ACCURACY_DIAMETERS):
        M = bench_pose(camera, px, diam, radius=radius, facing=False)
        if visibility(camera, M[:3, 3], radius) != 0:
            skipped += 1
            continue
        rc = measure(render(camera, M, radius), camera, radius)
        rn = measure(render(camera, M, radius, RenderOptions(noise_sigma=noise_sigma, noise_seed=k)), camera, radius)
        clean.append(relative_error(rc.s, M, radius) if rc.ok else np.inf)
        noisy.append(relative_error(rn.s, M, radius) if rn.ok else np.inf)
        results.append((M, rc, rn))
    return {"clean": np.array(clean), "noisy": np.array(noisy), "results": results, "skipped": skipped}
