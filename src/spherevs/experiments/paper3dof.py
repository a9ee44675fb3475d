"""The paper's 3-DOF results: Section VI-A (perspective), VI-B/VI-C (paracatadioptric), Section IV."""
from __future__ import annotations

import copy
import warnings

import numpy as np

from .. import analysis
from ..features import interaction_sp
from ..features.sphere import sp_from_s
from ..fileio import savefig_atomic
from ..geometry import apply_twist_to_point
from ..scenario import scenario_from_dict
from ..simulation import CONVERGED, RunParams, run_batch
from . import setups
from .claims import claim, decay, figure, run, straightness
from .views import camera_views

__all__ = ["claims_perspective", "claims_paracatadioptric", "claims_stability", "component_iterations",
           "feature_space_loop"]

VIA, VIB, VIC, IVA, IVB = "VI-A", "VI-B", "VI-C", "IV-A", "IV-B"


def component_iterations(res, eps=0.05):
    """Per feature component, the first k after which ``|e_i|`` stays <= ``eps |e_i(0)|`` (None if never)."""
    out = []
    for i in range(res.e.shape[1]):
        a = np.abs(res.e[:, i])
        bad = np.nonzero(a > eps * a[0])[0]
        out.append(int(bad[-1] + 1) if bad.size and bad[-1] + 1 < len(a) else (0 if not bad.size else None))
    return out


def _count(d, eps):
    """Iterations to ``|e| <= eps |e_0|`` of a scenario dict, from a summary run (None if not reached)."""
    d = copy.deepcopy(d)
    d["control"]["stop_relative"] = eps
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = scenario_from_dict(d)
    b = run_batch(sc, record="summary")
    return int(b.iterations[0]) if b.status[0] == CONVERGED else None


def _peak_v(res):
    return float(np.abs(res.v[:, :3]).max())


def claims_perspective(out, quick=False):
    """Section VI-A, Figs 6-10 (perspective camera, ping-pong ball, lambda = 0.5)."""
    rows = []
    sc7, r7 = run(setups.fig7())
    f6 = camera_views(out, "fig6_views.png", sc7, r7, "Fig 6: initial and desired images (perspective, "
                      "ping-pong ball), ball centre's image path")
    rows.append(claim("fig6_views", VIA, "Fig 6", "initial and desired images of the centring task",
                      "images (a) initial, (b) desired; the ball is centred in the desired image",
                      {"desired_centre_px": r7.centre[-1].round(2).tolist(),
                       "centre_offset_px": float(np.hypot(*(r7.centre[-1] - [320, 240])))},
                      [{"of": "centre_offset_px", "high": 0.5}], figure_file=f6))
    q, pred = decay(r7, 0.5, 0.04)
    f7 = figure(out, "fig7_ideal.png", r7, sc7, "Fig 7: ideal case (perspective, s)")
    n1 = r7.iterations_to(1e-3)
    rows.append(claim("fig7_exponential", VIA, "Fig 7", "ideal case R^ = R: pure exponential decrease of the error",
                      "a pure exponential decrease of the error (no number)",
                      {"ratio_min": float(q.min()), "ratio_max": float(q.max()), "steps": int(q.size),
                       "prediction_1_minus_lambda_T": pred, "max_relative_deviation": float(np.max(np.abs(q / pred - 1))),
                       "iterations_to_1e-3": n1},
                      [{"of": "max_relative_deviation", "high": 1e-2}], figure_file=f7))
    rows.append(claim("fig7_straight", VIA, "Fig 7(c)", "the camera path is almost a straight line",
                      "almost a pure straight line", {"path_over_distance": straightness(r7)},
                      [{"of": "path_over_distance", "low": 1.0, "high": 1.02}], figure_file=f7))
    if quick:      # iteration counts only (compiled summary runs), no traces nor figures
        n8, n9 = _count(setups.fig8(), 1e-3), _count(setups.fig9(), 1e-3)
        r8 = r9 = None
        f8 = f9 = None
    else:
        sc8, r8 = run(setups.fig8())
        f8 = figure(out, "fig8_R10.png", r8, sc8, "Fig 8: modelling error R^ = 10 R")
        sc9, r9 = run(setups.fig9())
        f9 = figure(out, "fig9_R01.png", r9, sc9, "Fig 9: modelling error R^ = 0.1 R")
        n8, n9 = r8.iterations_to(1e-3), r9.iterations_to(1e-3)
    rows.append(claim("fig8_9_converge", VIA, "Figs 8-9", "with R^ = 10R and R^ = 0.1R the system converges; "
                      "10R faster, 0.1R slower than the ideal case",
                      "converges in both cases (50 iterations with 10R, 500 with 0.1R)",
                      {"iterations_R10": n8, "iterations_ideal": n1, "iterations_R01": n9,
                       "threshold": "|e| <= 1e-3 |e_0|"},
                      [{"of": "iterations_R10", "below": "iterations_ideal"},
                       {"of": "iterations_ideal", "below": "iterations_R01"}], figure_file=f8,
                      extra_files=[f9] if f9 else []))
    ratios = {}
    for eps in (1e-1, 1e-2, 1e-3):
        if quick:
            a, b = (n8, n9) if eps == 1e-3 else (_count(setups.fig8(), eps), _count(setups.fig9(), eps))
        else:
            a, b = r8.iterations_to(eps), r9.iterations_to(eps)
        ratios[f"ratio_at_{eps:g}"] = (b / a) if a and b else None
    rows.append(claim("fig8_9_ratio", VIA, "Figs 8-9", "iterations with R^ = 0.1R over R^ = 10R",
                      "about 500 / 50 iterations: a ratio of about 10",
                      {"iterations_R10": n8, "iterations_R01": n9, "ratio": (n9 / n8) if n8 and n9 else None,
                       **ratios, "R01_over_ideal": (n9 / n1) if n9 else None},
                      [{"of": "ratio", "low": 10 / 1.5, "high": 10 * 1.5}], figure_file=f9,
                      why="both converge in the paper's order, but our ratio (at 1e-3 |e_0|) is about 20, not 10: "
                      "the paper gives neither the start pose, nor the period, nor its stopping rule, and the ratio "
                      "depends on all three (13 to 29 at 1e-3 over the set-ups of derivations §7.3); R^ = 0.1R is "
                      "about 10x slower than the ideal case, as the eigenvalues R^/R = 0.1 predict"))
    if quick:
        return rows
    rows.append(claim("fig8_9_speed", VIA, "Figs 8(b)-9(b)", "high translational speed with R^ = 10R, low with 0.1R",
                      "Fig 8(b) a high speed on the translational velocities, Fig 9(b) a low speed",
                      {"peak_v_R10_m_s": _peak_v(r8), "peak_v_ideal_m_s": _peak_v(r7), "peak_v_R01_m_s": _peak_v(r9)},
                      [{"of": "peak_v_ideal_m_s", "below": "peak_v_R10_m_s"},
                       {"of": "peak_v_R01_m_s", "below": "peak_v_ideal_m_s"}], figure_file=f8))
    sc10, r10 = run(setups.fig10())
    f10 = figure(out, "fig10_calibration.png", r10, sc10,
                 "Fig 10: calibration errors +35% px, -47% py, -25% u0, +57% v0")
    n10 = r10.iterations_to(1e-3)
    rows.append(claim("fig10_calibration", VIA, "Fig 10", "with +35% px, -47% py, -25% u0, +57% v0 the system "
                      "converges (to the true desired pose)", "the system converges",
                      {"iterations_to_1e-3": n10, "final_error": r10.final_error_norm,
                       "true_position_error_m": float(np.linalg.norm(r10.o[-1] - sc10.goal_cMo[:3, 3])),
                       "h2": sc10.control.h2},
                      [{"of": "iterations_to_1e-3", "low": 1}, {"of": "true_position_error_m", "high": 1e-4}],
                      figure_file=f10))
    it = component_iterations(r10, 0.05)
    rows.append(claim("fig10_sy_first", VIA, "Fig 10(a)", "the error on s_y decreases fastest (the largest error "
                      "is on py)", "rapid decrease of the error on s_y compared with the other features",
                      {"iterations_to_5pct_sx": it[0], "iterations_to_5pct_sy": it[1], "iterations_to_5pct_sz": it[2]},
                      [{"of": "iterations_to_5pct_sy", "below": "iterations_to_5pct_sx"},
                       {"of": "iterations_to_5pct_sy", "below": "iterations_to_5pct_sz"}], figure_file=f10))
    for axis, err in (("x", {"px": -1.25}), ("y", {"py": -1.25})):
        scn, rn = run(setups.fig7(calibration_error=err, iterations=600))
        en = rn.error_norm()
        fn = figure(out, f"fig10_p{axis}_negative.png", rn, scn, f"p^{axis} = -0.25 p{axis}: divergence")
        rows.append(claim(f"fig10_p{axis}_negative", VIA, "VI-A3", f"with p^{axis} <= 0 the system diverges",
                          "if p^x <= 0 or p^y <= 0, the system diverges",
                          {f"p{axis}_hat_over_p{axis}": -0.25, "status": rn.status, "reason": rn.reason or "",
                           "error_start": float(en[0]), "error_end": float(en[-1]), "error_max": float(en.max()),
                           "iterations": rn.iterations},
                          [{"of": "status", "in": ["target_lost", "diverged"]}, {"of": "error_end", "above": "error_start"}],
                          figure_file=fn))
    return rows


def claims_paracatadioptric(out, quick=False):
    """Section VI-B (Figs 11-13) and VI-C (Fig 14), paracatadioptric camera."""
    rows = []
    sc12, r12 = run(setups.fig12())
    f11 = camera_views(out, "fig11_views.png", sc12, r12, "Fig 11: initial and desired images "
                       "(paracatadioptric, 4 cm ball), ball centre's image path")
    rows.append(claim("fig11_views", VIB, "Fig 11", "initial and desired images of the paracatadioptric task",
                      "images (a) initial, (b) desired", {"start_centre_px": r12.centre[0].round(1).tolist(),
                                                           "desired_centre_px": r12.centre[-1].round(1).tolist(),
                                                           "status": r12.status},
                      [{"of": "status", "in": ["converged", "max_iterations"]}], figure_file=f11))
    f12 = figure(out, "fig12_para_ideal.png", r12, sc12, "Fig 12: paracatadioptric, ideal case, lambda = 0.1")
    q, pred = decay(r12, 0.1, 0.04)
    n12 = r12.iterations_to(1e-3)
    rows.append(claim("fig12_para_ideal", VIB, "Fig 12", "paracatadioptric, lambda = 0.1, ideal case: pure "
                      "exponential decrease of the error", "a pure exponential decrease (no number)",
                      {"ratio_min": float(q.min()), "ratio_max": float(q.max()), "prediction_1_minus_lambda_T": pred,
                       "max_relative_deviation": float(np.max(np.abs(q / pred - 1))), "iterations_to_1e-3": n12},
                      [{"of": "max_relative_deviation", "high": 1e-2}, {"of": "iterations_to_1e-3", "low": 1}],
                      figure_file=f12))
    sc13, r13 = run(setups.fig13())
    f13 = figure(out, "fig13_para_R5.png", r13, sc13, "Fig 13: paracatadioptric, R^ = 5 R")
    n13 = r13.iterations_to(1e-3)
    rows.append(claim("fig13_para_R5", VIB, "Fig 13", "paracatadioptric, R^ = 5R: converges, faster and with a "
                      "higher speed than the ideal case (the comments of VI-A2)",
                      "the same comments as in VI-A2 (converges; high translational speed, fast convergence)",
                      {"iterations_R5": n13, "iterations_ideal": n12, "peak_v_R5_m_s": _peak_v(r13),
                       "peak_v_ideal_m_s": _peak_v(r12), "final_error": r13.final_error_norm},
                      [{"of": "iterations_R5", "below": "iterations_ideal"},
                       {"of": "peak_v_ideal_m_s", "below": "peak_v_R5_m_s"}], figure_file=f13))
    _, rs_free = run(setups.fig14("s", dead_zone=False))
    sc_s, rs_dz = run(setups.fig14("s", dead_zone=True))
    sc_p, rp = run(setups.fig14("sp", dead_zone=True))
    cam = sc_p.camera
    c = np.array([cam.u0, cam.v0])
    f14 = _fig14(out, rs_free, rp, cam)
    rows.append(claim("fig14_s_dead_angle", VIC, "Fig 14(c)", "mirror-image start and goal: with s the centre "
                      "draws a straight line through the image centre, into the dead angle",
                      "s: a straight line through the image centre (the target would get lost in the dead angle)",
                      {"closest_approach_px": float(np.min(np.linalg.norm(rs_free.centre - c, axis=1))),
                       "dead_zone_radius_px": float(cam.dead_zone_radius), "status_with_dead_zone": rs_dz.status,
                       "reason": rs_dz.reason or ""},
                      [{"of": "closest_approach_px", "below": "dead_zone_radius_px"},
                       {"of": "status_with_dead_zone", "equals": "target_lost"}], figure_file=f14))
    rho = np.linalg.norm(rp.centre - c, axis=1)
    rows.append(claim("fig14_sp_around", VIC, "Fig 14(c)", "with sp the centre goes round the dead angle on a "
                      "circle and the loop converges", "sp: a circular trajectory",
                      {"centre_distance_min_px": float(rho.min()), "centre_distance_max_px": float(rho.max()),
                       "dead_zone_radius_px": float(cam.dead_zone_radius), "status": rp.status,
                       "iterations_to_1e-3": rp.iterations_to(1e-3)},
                      [{"of": "centre_distance_min_px", "above": "dead_zone_radius_px"},
                       {"of": "iterations_to_1e-3", "low": 1}], figure_file=f14))
    return rows


def _fig14(out, rs, rp, cam):
    import matplotlib.pyplot as plt
    from ..plotting import plot_error, plot_image_path
    fig = plt.figure(figsize=(12, 4))
    plot_error(rp, fig.add_subplot(131)).set_title("sp error")
    plot_error(rs, fig.add_subplot(132)).set_title("s error")
    plot_image_path([rs, rp], cam, ["s", "sp"], ax=fig.add_subplot(133)).set_title("image path of the centre")
    fig.suptitle("Fig 14: paracatadioptric, start and goal mirror images")
    fig.tight_layout()
    savefig_atomic(fig, out / "fig14_mirror.png", dpi=90)
    plt.close(fig)
    return "fig14_mirror.png"


def feature_space_loop(s0, s_star, R, R_hat, gain, T, steps, with_s=False):
    """The law (19) with the closed form (42) of ``Ls^+``, closed through the exact motion of the
    sphere centre (no image, no field of view, no physical domain): ``|e|`` ``(steps + 1, N)``
    (and, ``with_s``, ``|s|`` ``(steps + 1, N)``: below 1 the camera is inside the ball).

    ``s0`` ``(N, 3)``, ``R_hat`` ``(N,)`` (m; may be negative).
    """
    O = np.asarray(s0, float) * R
    Rh = np.asarray(R_hat, float)[:, None]
    out = np.empty((steps + 1, len(O)))
    ns = np.empty_like(out)
    with np.errstate(all="ignore"):
        for k in range(steps + 1):
            s = O / R
            e = s - s_star
            out[k] = np.linalg.norm(e, axis=1)
            ns[k] = np.linalg.norm(s, axis=1)
            if k == steps:
                break
            r2 = 1.0 / np.einsum("ij,ij->i", s, s)[:, None]
            c = r2 / (r2 + Rh ** 2)
            v = gain * Rh * c * (Rh ** 2 * s * np.einsum("ij,ij->i", s, e)[:, None] + e)     # eq (42)
            w = gain * Rh ** 2 * c * np.cross(s, e)
            O = apply_twist_to_point(O, np.concatenate([v, w], 1), T)
    return (out, ns) if with_s else out


def _random_starts(rng, n, R):
    """Sphere centres in front of the camera: depth 0.25-1.5 m, within 35 deg of the axis."""
    d = rng.uniform(0.25, 1.5, n)
    a = np.radians(rng.uniform(0, 35, n))
    b = rng.uniform(0, 2 * np.pi, n)
    return np.stack([np.sin(a) * np.cos(b), np.sin(a) * np.sin(b), np.cos(a)], 1) * d[:, None]


def claims_stability(out, quick=False):
    """Section IV: eigenvalue claims (modelling error, calibration errors) and closed loops."""
    rows = []
    rng = np.random.default_rng(0)
    R = setups.PING_PONG
    worst, neg = 0.0, True
    for _ in range(50):
        s = rng.normal(size=3)
        s *= rng.uniform(2, 60) / np.linalg.norm(s)
        for k in (0.05, 0.1, 0.5, 2.0, 5.0, 10.0, 20.0):
            ev = analysis.modeling_eigenvalues(s, R, k * R)
            a, b = analysis.modeling_eigenvalues_closed_form(s, R, k * R)
            worst = max(worst, float(np.max(np.abs(ev - np.sort([a, b, b])) / np.abs(ev))))
        neg &= bool(analysis.modeling_eigenvalues(s, R, -R).min() < 0)
    s_star = np.array([0, 0, 0.4 / R])
    rows.append(claim("IVA_eigenvalues", IVA, None, "the eigenvalues of Ls L^s+ are R^/R (once) and "
                      "R^(r^2 + R R^)/(R(r^2 + R^^2)) (twice): positive iff R^ > 0",
                      "eigenvalues R^/R and R^(r^2 + R R^)/(R(r^2 + R^^2)) (x2); GAS iff R^ > 0",
                      {"max_relative_gap_numeric_vs_closed_form": worst, "draws": 50, "R_hat_over_R_range": [0.05, 20],
                       "negative_eigenvalue_for_R_hat_minus_R_every_draw": neg,
                       "eig_R10_at_s_star": np.round(analysis.modeling_eigenvalues(s_star, R, 10 * R), 4).tolist(),
                       "eig_R01_at_s_star": np.round(analysis.modeling_eigenvalues(s_star, R, 0.1 * R), 4).tolist()},
                      [{"of": "max_relative_gap_numeric_vs_closed_form", "high": 1e-9},
                       {"of": "negative_eigenvalue_for_R_hat_minus_R_every_draw", "equals": True}]))
    rows.append(_gas_closed_loops(out, np.random.default_rng(10), quick))
    gap = 0.0
    for _ in range(20):
        s = rng.normal(size=3) * 10
        for k in (0.1, 5.0):
            a = np.sort(np.linalg.eigvals(interaction_sp(sp_from_s(s), R)
                                          @ np.linalg.pinv(interaction_sp(sp_from_s(s), k * R))).real)
            b = analysis.modeling_eigenvalues(s, R, k * R)
            gap = max(gap, float(np.max(np.abs(a - b))))
    rows.append(claim("IVA_sp", IVA, None, "the same eigenvalues hold for sp, so the sp law is GAS iff R^ > 0",
                      "Lsp Lsp^+ has the eigenvalues of Ls Ls^+", {"max_eigenvalue_gap": gap, "draws": 20},
                      [{"of": "max_eigenvalue_gap", "high": 1e-9}]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = scenario_from_dict(setups.fig10())
        rep = analysis.stability_report(sc)
        sc_neg = scenario_from_dict(setups.fig7(calibration_error={"px": -1.9}))
        rep_neg = analysis.stability_report(sc_neg)
    e_star = np.asarray(getattr(rep, "e_star_eigenvalues", np.full(3, np.nan)))
    true = np.asarray(rep.true_eigenvalues)
    rows.append(claim("IVB_perspective", IVB, "IV-B1", "with the errors of Fig 10 the eigenvalues of "
                      "Ls* Ls^*+ E* are positive (local asymptotic stability)",
                      "positive eigenvalues: locally asymptotically stable",
                      {"E_star_model_eigenvalues": np.round(e_star.real, 4).tolist(),
                       "true_linearisation_real_parts": np.round(true.real, 4).tolist(),
                       "min_E_star": float(e_star.real.min()), "min_true_real": float(true.real.min())},
                      [{"of": "min_E_star", "low": 1e-12}, {"of": "min_true_real", "low": 1e-12}]))
    rows.append(claim("IVB_px_necessary", IVB, "IV-B1", "p^x > 0 and p^y > 0 are necessary",
                      "p^x > 0 and p^y > 0 necessary and sufficient",
                      {"px_hat_over_px": -0.9, "min_true_real": float(np.asarray(rep_neg.true_eigenvalues).real.min()),
                       "E_star_model_eigenvalues": np.round(np.asarray(rep_neg.e_star_eigenvalues).real, 4).tolist()},
                      [{"of": "min_true_real", "high": 0.0}],
                      why=None))
    rng = np.random.default_rng(20)
    worst = {"paper": np.inf, "lambda_min": np.inf}
    unstable = {"paper": 0, "lambda_min": 0}
    draws = 30 if quick else 150
    for _ in range(draws):
        ce = {"px": float(np.exp(rng.uniform(-1.5, 1.5)) - 1), "py": float(np.exp(rng.uniform(-1.5, 1.5)) - 1),
              "u0": float(rng.uniform(-0.6, 0.6)), "v0": float(rng.uniform(-0.6, 0.6))}
        goal = rng.uniform(-0.1, 0.1, 2).tolist() + [rng.uniform(0.3, 1.0)]
        for h2 in worst:
            d = setups.fig7(calibration_error=ce, h2=h2)
            d["goal"] = {"cMo": setups.translation(*goal)}
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    sc = scenario_from_dict(d)
            except ValueError:
                continue
            m = float(analysis.true_linearisation(sc).real.min())
            worst[h2] = min(worst[h2], m)
            unstable[h2] += m <= 0
    rows.append(claim("IVB_px_sufficient", IVB, "IV-B1", "p^x > 0 and p^y > 0 suffice for local stability "
                      "(sampled over calibration errors and goals, both h2 forms)",
                      "p^x > 0 and p^y > 0 necessary and sufficient (shown with E* at the centred goal)",
                      {"draws": draws, "log_focal_ratio_bound": 1.5, "principal_point_error_bound": 0.6,
                       "goal_offset_m": 0.1, "min_true_real_h2_paper": worst["paper"],
                       "unstable_draws_h2_paper": unstable["paper"],
                       "min_true_real_h2_lambda_min": worst["lambda_min"],
                       "unstable_draws_h2_lambda_min": unstable["lambda_min"]},
                      [{"of": "min_true_real_h2_lambda_min", "low": 1e-12}, {"of": "min_true_real_h2_paper", "low": 1e-12}],
                      why="with h2 = 1/(4 lambda_min) every draw is stable; with the paper's h2 (eq 13) large "
                      "anisotropic focal errors and an off-centre goal give unstable linearisations (e.g. +228% py, "
                      "-8% px, goal (0, 4, 52) cm: eigenvalues -2.13, -0.47, 2.05; the loop does not converge, "
                      "it does with lambda_min): the paper's proof uses the E* model at the centred goal "
                      "(derivations §11.1)" if unstable["paper"] else None))
    gap = 0.0
    para = scenario_from_dict(setups.fig12())
    sz = 5.0
    for af in (-0.5, -0.2, 0.3, 1.0):
        hat = para.camera.with_errors(px=af, py=af)
        _, ev = analysis.e_star_paracatadioptric(para.camera, hat, setups.POLYSTYRENE, sz)
        a, b = analysis.para_focal_eigenvalues_closed_form(setups.POLYSTYRENE, sz, af)
        gap = max(gap, float(np.max(np.abs(ev - np.sort([a, b, b])))))
    hat = para.camera.with_errors(px=-1.5, py=-1.5)
    _, evn = analysis.e_star_paracatadioptric(para.camera, hat, setups.POLYSTYRENE, sz)
    rows.append(claim("IVB_para", IVB, "IV-B2", "paracatadioptric, sp, focal error: eigenvalues (f+Df)/f once "
                      "and the printed ratio twice; f^ > 0 necessary and sufficient",
                      "eigenvalues (f + Df)/f and (R^2 f (f+Df) + 4 n20* (1+R^2))/(R^2 (f+Df)^2 + 4 n20* (1+R^2)) (x2)",
                      {"max_gap_numeric_vs_closed_form": gap, "focal_errors": [-0.5, -0.2, 0.3, 1.0],
                       "eig_f_hat_minus_half_f": np.round(evn, 4).tolist(), "min_eig_f_hat_negative": float(np.min(evn))},
                      [{"of": "max_gap_numeric_vs_closed_form", "high": 1e-9}, {"of": "min_eig_f_hat_negative", "high": 0.0}]))
    return rows


def _gas_closed_loops(out, rng, quick):
    """IV-A in closed loop: random starts, R^/R log-uniform in [0.05, 20] (and R^ = -R), in feature
    space (eq 42 through the exact motion) and through the simulator (physical: the camera must stay
    outside the ball; the image is unbounded here so that only the physical domain can stop a run)."""
    R = setups.PING_PONG
    n = 40 if quick else 200
    O0 = _random_starts(rng, n, R)
    k = np.exp(rng.uniform(np.log(0.05), np.log(20.0), n))
    s_star = np.array([0.0, 0.0, 0.4 / R])
    gain, T, steps = 0.5, 0.1, 3000
    en = feature_space_loop(O0 / R, s_star, R, k * R, gain, T, steps)
    ratio = en[-1] / en[0]
    conv = ratio <= 1e-3
    en_neg = feature_space_loop(O0 / R, s_star, R, -R * np.ones(n), gain, T, 200)
    div = ~np.isfinite(en_neg[-1]) | (en_neg[-1] > 10 * en_neg[0])
    # the simulator: physical domain (camera outside the ball); an image plane large enough never to clip
    d = setups.fig7(period=T, iterations=steps, stop_relative=1e-3)
    d["camera"] = dict(d["camera"], width=400000, height=400000, u0=200000.0, v0=200000.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = scenario_from_dict(d)
    starts = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    starts[:, :3, 3] = O0
    prm = RunParams(k * R, np.full(n, gain), sc.camera_hat)
    b = run_batch(sc, starts, prm, record="summary")
    inside = np.array(["camera_inside_sphere" in r for r in b.reason])
    sim_conv = b.status == CONVERGED
    other = ~sim_conv & ~inside
    measured = {"runs": n, "R_hat_over_R_range": [0.05, 20.0], "period_s": T, "gain": gain, "steps": steps,
                "feature_space_converged_to_1e-3": int(conv.sum()),
                "feature_space_worst_final_ratio": float(ratio.max()),
                "R_hat_minus_R_diverged": int(div.sum()),
                "simulator_converged": int(sim_conv.sum()),
                "simulator_camera_entered_sphere": int(inside.sum()),
                "simulator_other_failures": int(other.sum()),
                "smallest_R_hat_over_R_entering_sphere": float(k[inside].min()) if inside.any() else None}
    # the caveat (a case found by a random search in feature space): with a large R^ the fast mode
    # along s pulls |s| below 1 (the camera inside the ball) on the way, however small the period
    s0, sg, kc = np.array([[40.5, -28.4, 8.5]]), np.array([-2.8, 2.6, 0.6]), 16.5
    for Tc in ((0.04, 0.004) if quick else (0.04, 0.004, 0.0004)):
        _, ns = feature_space_loop(s0, sg, R, np.array([kc * R]), gain, Tc, int(round(6.0 / Tc)), with_s=True)
        measured[f"caveat_min_abs_s_T{Tc:g}"] = float(ns.min())
    _, ns = feature_space_loop(s0, sg, R, np.array([R]), gain, 0.004, 1500, with_s=True)
    measured["caveat_min_abs_s_ideal"] = float(ns.min())
    f = _gas_figure(out, k, en, inside)
    return claim("IVA_closed_loops", IVA, None, "GAS for any R^ > 0, divergence for R^ < 0, shown by closed loops "
                 "from random starts", "globally asymptotically stable iff R^ > 0 (Lyapunov proof)", measured,
                 [{"of": "feature_space_converged_to_1e-3", "equals": n}, {"of": "R_hat_minus_R_diverged", "equals": n},
                  {"of": "simulator_other_failures", "equals": 0}],
                 why="holds in feature space, which is what the proof covers. Caveat: the proof ignores the physical "
                     "domain |s| > 1 (camera outside the ball): from s0 = (40.5, -28.4, 8.5) to s* = (-2.8, 2.6, 0.6) "
                     "with R^ = 16.5R the loop converges but |s| falls below 1 on the way (caveat_ rows), for "
                     "T = 0.04, 0.004 and 0.0004 s alike, while R^ = R stays outside; "
                     + ("some random starts above entered the ball too" if inside.any()
                        else "none of the random starts above (0.25-1.5 m ahead) did"),
                 verdict="partly" if inside.any() else None, figure_file=f)


def _gas_figure(out, k, en, inside):
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(11, 3.8))
    for j in np.argsort(k)[:: max(1, len(k) // 25)]:
        ax[0].semilogy(en[:, j] / en[0, j], lw=0.7, color=plt.cm.viridis(np.log(k[j] / 0.05) / np.log(400)))
    ax[0].set_xlabel("iteration")
    ax[0].set_ylabel("|e| / |e_0| (feature space)")
    ax[0].set_title("eq (42) loops, colour: R^/R from 0.05 (dark) to 20")
    ax[1].hist([np.log10(k[~inside]), np.log10(k[inside])], bins=20, stacked=True,
               label=["simulator: converged", "simulator: camera entered the ball"])
    ax[1].set_xlabel("log10 R^/R")
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    savefig_atomic(fig, out / "IVA_closed_loops.png", dpi=80)
    plt.close(fig)
    return "IVA_closed_loops.png"
