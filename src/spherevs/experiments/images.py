"""Image-based rows of the reproduction: the paper's set-ups closed through rendered images
(``spherevs.imaging``: ray-cast render, measurement from pixels), against the analytic loop."""
from __future__ import annotations

import copy
import dataclasses
import math
import warnings

import numpy as np

from ..cameras import UnifiedCamera
from ..geometry import thetau
from ..imaging.accuracy import ACCURACY_CAMERAS, ACCURACY_DIAMETERS, accuracy_sweep
from ..scenario import Scenario, scenario_from_dict
from ..simulation import RunParams, result_of, run_batch
from . import setups
from .claims import claim, run
from .views import camera_views

__all__ = ["claims_images", "accuracy_claim", "IMAGE_EPS", "fit_unified", "ModelErrorScenario"]

#: the image-based runs stop once |e| <= IMAGE_EPS |e_0| (the analytic run is compared over the same rows)
IMAGE_EPS = 1e-3
IMG = "images"


def _pair(d, eps=IMAGE_EPS):
    """The analytic run and the run from pixels of one set-up, each until |e| <= eps |e_0|."""
    d = copy.deepcopy(d)
    d["control"]["stop_relative"] = eps
    _, a = run(d)
    n = a.iterations_to(eps)
    d["control"]["iterations"] = int(1.5 * n) if n else d["control"]["iterations"]
    d["images"] = {}
    sc, b = run(d)
    return sc, a, b


@dataclasses.dataclass(frozen=True)
class ModelErrorScenario(Scenario):
    """A scenario whose controller uses another camera *model* (``hat``) than the one that images the
    scene (``camera``): Fig 20's camera-model errors."""

    hat: object = None

    @property
    def camera_hat(self):
        return self.hat


def fit_unified(cam, field_deg=60.0, n=400):
    """The unified (xi) model fitted to a Kannala-Brandt fisheye ``cam`` over the central field of
    half-angle ``field_deg``: the radial pixel distance ``a sin(t) / (cos(t) + xi)`` least-squares
    matched to ``px theta_d(t)`` (``phi = 1 + xi``, so that ``a = px``).

    Returns
    -------
    UnifiedCamera, float
        The fitted camera and the largest radial gap over the fitted field, px.
    """
    t = np.linspace(1e-4, min(cam.theta_max, math.radians(field_deg)), n)
    rd = cam.px * cam._theta_d(t)
    best = None
    for xi in np.linspace(0.0, 1.0, 1001):
        g = np.sin(t) / (np.cos(t) + xi)
        a = float(rd @ g / (g @ g))
        err = float(np.max(np.abs(a * g - rd)))
        if best is None or err < best[0]:
            best = (err, xi, a)
    err, xi, a = best
    hat = UnifiedCamera(px=a, py=a * cam.py / cam.px, u0=cam.u0, v0=cam.v0, width=cam.width,
                        height=cam.height, xi=float(xi), phi=1.0 + float(xi))
    return hat, err


def _with_hat(sc, hat):
    return ModelErrorScenario(**{f.name: getattr(sc, f.name) for f in dataclasses.fields(Scenario)}, hat=hat)


def fig20():
    """Fig 20: a special sphere (soccer ball, R = 9.5 cm) seen by a fisheye camera, sn, converges."""
    R = 0.095
    cam = {"model": "fisheye", "px": 250.0, "py": 250.0, "u0": 320.0, "v0": 240.0, "width": 640, "height": 480,
           "k1": -0.02, "k2": 0.003}
    return {"camera": cam, "target": {"kind": "special", "radius": R},
            "control": {"features": "sn", "gain": 0.5, "radius_estimate": R, "period": 0.04, "iterations": 1500,
                        "stop_relative": 1e-3},
            "start": {"cMo": [[0.9950041652780258, 0, 0.09983341664682815, 0.25],
                              [0, 1, 0, -0.1], [-0.09983341664682815, 0, 0.9950041652780258, 0.7],
                              [0, 0, 0, 1]]},
            "goal": {"cMo": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.6], [0, 0, 0, 1]]}}


def fig19():
    """Fig 19: a non-spherical target (a decoration balloon: an ellipsoid whose semi-axes differ by 15%,
    with two surface marks) servoed with the sphere model, R^ = 6.5 cm, sn, from images.

    The controller's ``h2`` is ``lambda_min`` (derivations §5): the paper's eq (13) takes the moment across the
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


def claims_images(out, quick=False):
    rows = []
    cases = [("fig7", "Fig 7", "perspective, ideal", setups.fig7()),
             ("fig8", "Fig 8", "R^ = 10R", setups.fig8()),
             ("fig9", "Fig 9", "R^ = 0.1R", setups.fig9()),
             ("fig10", "Fig 10", "calibration errors", setups.fig10()),
             ("fig12", "Fig 12", "paracatadioptric, ideal", setups.fig12()),
             ("fig13", "Fig 13", "paracatadioptric, R^ = 5R", setups.fig13()),
             ("fig14", "Fig 14", "paracatadioptric, sp, mirror start", setups.fig14("sp"))]
    if quick:
        cases = cases[:1]
    for key, fig, title, d in cases:
        sc, a, b = _pair(d)
        ea, eb = a.error_norm(), b.error_norm()
        n = min(len(ea), len(eb))
        # |e| traces (sp's theta error starts at pi exactly: from pixels it may go round the other side)
        meas = {"status_images": b.status, "status_analytic": a.status,
                "iterations_images": b.iterations_to(IMAGE_EPS), "iterations_analytic": a.iterations_to(IMAGE_EPS),
                "largest_trace_gap_over_e0": float(np.max(np.abs(eb[:n] - ea[:n])) / ea[0]),
                "error_start": float(eb[0]), "error_end_images": float(eb[-1]),
                "stop": f"|e| <= {IMAGE_EPS:g} |e_0|"}
        crit = [{"of": "status_images", "equals": "converged"}, {"of": "largest_trace_gap_over_e0", "high": 1e-2}]
        if sc.calibration_error:
            # the pixel moments do not depend on the calibration; the wrong intrinsics enter at eq 20
            meas["true_position_error_m"] = float(np.linalg.norm(b.o[-1] - sc.goal_cMo[:3, 3]))
            crit.append({"of": "true_position_error_m", "high": 5e-3})
        rows.append(claim(f"{key}_images", IMG, fig, f"{title}, closed through rendered images: the behaviour of the "
                          "analytic loop", "(the paper's loops run on real images)", meas, crit,
                          verdict="reproduced" if _ok(crit, meas) else "partly",
                          why=None if _ok(crit, meas) else "the loop from pixels departs from the analytic loop"))
    if quick:
        return rows
    rows += _fig20(out)
    d19 = fig19()      # examples/fig19_balloon.toml, run here until it converges
    d19["control"] = dict(d19["control"], iterations=800, stop_relative=IMAGE_EPS)
    sc, r = run(d19)
    en = r.error_norm()
    pos = float(np.linalg.norm(r.o[-1] - sc.goal_cMo[:3, 3]))
    rot = float(np.degrees(np.linalg.norm(thetau(r.cMo[-1][:3, :3] @ sc.goal_cMo[:3, :3].T))))
    f19 = camera_views(out, "fig19_views.png", sc, r, "Fig 19 (a-b): non-spherical balloon (ellipsoid), initial "
                       "and desired images, image paths of the centre and marks")
    rows.append(claim("fig19_balloon_images", "VI-D3", "Fig 19", "non-spherical target (an ellipsoid with semi-axes "
                      "15% apart) servoed with the sphere model, R^ = 6.5 cm, sn, from images: the loop converges",
                      "the system converges (decoration balloon, R^ = 6.5 cm)",
                      {"status": r.status, "error_start": float(en[0]), "error_end": float(en[-1]),
                       "error_reduction": float(en[0] / en[-1]), "iterations": len(en) - 1,
                       "true_position_error_mm": pos * 1e3,
                       "start_offset_mm": float(np.linalg.norm(r.o[0] - sc.goal_cMo[:3, 3]) * 1e3),
                       "true_rotation_error_deg": rot},
                      [{"of": "status", "equals": "converged"}, {"of": "error_reduction", "low": 100},
                       {"of": "true_position_error_mm", "high": 3.0}], figure_file=f19))
    rows.append(accuracy_claim())
    return rows


def _ok(crit, meas):
    from .claims import evaluate
    return evaluate(crit, meas)


def _fig20(out):
    """Fig 20: the soccer ball seen by a fisheye camera, sn. The scene is imaged by the true
    Kannala-Brandt model; the controller uses (i) the same model, (ii) perturbed k1..k4, (iii) a
    unified (xi) model fitted to it (a camera-model error, as the paper's mapping of the fisheye image
    on the sphere [30])."""
    rows = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc0 = scenario_from_dict(dict(fig20(), control=dict(fig20()["control"], route="contour")))
    cam = sc0.camera
    uni, fit_err = fit_unified(cam)
    pert = dataclasses.replace(cam, k1=cam.k1 * 1.5, k2=cam.k2 * 0.5, k3=0.001, k4=-0.0002)
    hats = {"same_model": cam, "perturbed_k": pert, "unified_fit": uni}
    meas = {"unified_fit_xi": uni.xi, "unified_fit_field_deg": 60.0, "unified_fit_radial_gap_px": fit_err,
            "perturbed_k": [pert.k1, pert.k2, pert.k3, pert.k4], "true_k": [cam.k1, cam.k2, cam.k3, cam.k4]}
    crit = []
    for name, hat in hats.items():
        sc = _with_hat(sc0, hat)
        r = result_of(run_batch(sc, None, dataclasses.replace(RunParams.of(sc, 1), camera_hat=hat)), sc)
        meas[f"{name}_status"] = r.status
        meas[f"{name}_iterations_to_1e-3"] = r.iterations_to(1e-3)
        meas[f"{name}_true_position_error_mm"] = float(np.linalg.norm(r.o[-1] - sc.goal_cMo[:3, 3]) * 1e3)
        crit += [{"of": f"{name}_iterations_to_1e-3", "low": 1}, {"of": f"{name}_true_position_error_mm", "high": 1.0}]
    rows.append(claim("fig20_model_errors", "VI-D4", "Fig 20", "special soccer ball, fisheye camera, sn: robust to "
                      "camera-model errors (analytic image of the true fisheye; controller with another model)",
                      "the system converges with the fisheye mapped on the sphere by an adequate (approximate) model",
                      meas, crit))
    d = dict(fig20(), images={})
    d["control"] = dict(d["control"], route="contour", stop_relative=IMAGE_EPS, iterations=1500)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sci = _with_hat(scenario_from_dict(d), uni)
    r = result_of(run_batch(sci, None, dataclasses.replace(RunParams.of(sci, 1), camera_hat=uni)), sci)
    f20 = camera_views(out, "fig20_views.png", sci, r, "Fig 20 (a-b): special soccer ball, fisheye camera "
                       "(controller: unified model fitted to it), image paths of the centre and marks")
    pos = float(np.linalg.norm(r.o[-1] - sci.goal_cMo[:3, 3]))
    rows.append(claim("fig20_fisheye_images", "VI-D4", "Fig 20", "special soccer ball, fisheye camera, from rendered "
                      "images, the controller with a unified model fitted to the fisheye: the loop converges",
                      "the system converges", {"status": r.status, "iterations_to_1e-3": r.iterations_to(1e-3),
                                               "final_error": r.final_error_norm, "true_position_error_mm": pos * 1e3,
                                               "unified_fit_xi": uni.xi},
                      [{"of": "status", "equals": "converged"}, {"of": "true_position_error_mm", "high": 1.0}],
                      figure_file=f20))
    return rows


def accuracy_claim(noise_sigma=2.0):
    """Issue 4's accuracy row: s from rendered 640 x 480 images against the true O/R, noise-free
    (bound 1e-3) and with sensor noise (reported), for each camera of the sweep."""
    meas, ok = {}, True
    for name, cam in ACCURACY_CAMERAS.items():
        r = accuracy_sweep(cam, noise_sigma=noise_sigma)
        c, n = r["clean"], r["noisy"]
        ok &= bool(len(c) >= 20 and c.max() <= 1e-3)
        meas.update({f"{name}_poses": len(c), f"{name}_clean_max": float(c.max()),
                     f"{name}_clean_median": float(np.median(c)), f"{name}_noisy_max": float(n.max()),
                     f"{name}_noisy_rms": float(np.sqrt(np.mean(n ** 2)))})
    meas["all_clean_within_1e-3"] = bool(ok)
    return claim("measurement_accuracy", IMG, None, "measurement from pixels: on rendered 640 x 480 images of a ball "
                 f"{ACCURACY_DIAMETERS[0]}-{ACCURACY_DIAMETERS[-1]} px across, |s - O/R| / |O/R| <= 1e-3 without "
                 f"noise (with sigma = {noise_sigma:g} grey levels: reported)", None, meas,
                 [{"of": "all_clean_within_1e-3", "equals": True}])
