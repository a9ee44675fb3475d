"""The paper's 3-DOF results: Section VI-A (perspective), VI-B/VI-C (paracatadioptric), Section IV."""
from __future__ import annotations

import warnings

import numpy as np

from .. import analysis
from ..features import interaction_sp
from ..features.sphere import sp_from_s
from ..scenario import scenario_from_dict
from . import setups
from .claims import Claim, decay, figure, run, straightness

__all__ = ["claims_perspective", "claims_paracatadioptric", "claims_stability"]


def claims_perspective(out):
    """Section VI-A, Figs 7-10 (perspective camera, ping-pong ball, lambda = 0.5)."""
    rows = []
    sc7, r7 = run(setups.fig7())
    q, pred = decay(r7, 0.5, 0.04)
    f7 = figure(out, "fig7_ideal.png", r7, sc7, "Fig 7: ideal case (perspective, s)")
    dev = float(np.max(np.abs(q / pred - 1)))
    rows.append(Claim("fig7_exponential", "Fig 7 (ideal case R^ = R): the feature error decreases as a "
                      "pure exponential",
                      f"|e_k+1|/|e_k| in [{q.min():.6f}, {q.max():.6f}] over {q.size} steps; first-order "
                      f"prediction 1 - lambda T = {pred:.6f} (max relative deviation {dev:.1e}); "
                      f"{r7.iterations_to(1e-3)} iterations to 1e-3 |e_0|", dev < 1e-2, f7))
    st = straightness(r7)
    rows.append(Claim("fig7_straight", "Fig 7: the camera path is almost a straight line",
                      f"path length / start-goal distance = {st:.5f}", st < 1.02, f7))
    n1 = r7.iterations_to(1e-3)
    sc8, r8 = run(setups.fig8())
    f8 = figure(out, "fig8_R10.png", r8, sc8, "Fig 8: modelling error R^ = 10 R")
    n8 = r8.iterations_to(1e-3)
    rows.append(Claim("fig8_faster", "Fig 8: with R^ = 10R the loop converges, faster than the ideal case",
                      f"iterations to 1e-3 |e_0|: {n8} (R^ = 10R) vs {n1} (R^ = R); peak |v| = "
                      f"{np.abs(r8.v[:, :3]).max():.3f} m/s vs {np.abs(r7.v[:, :3]).max():.3f} m/s",
                      n8 is not None and n8 < n1, f8))
    sc9, r9 = run(setups.fig9())
    f9 = figure(out, "fig9_R01.png", r9, sc9, "Fig 9: modelling error R^ = 0.1 R")
    n9 = r9.iterations_to(1e-3)
    ratio = (n9 / n1) if n9 else float("inf")
    rows.append(Claim("fig9_slower", "Fig 9: with R^ = 0.1R the loop converges, about ten times slower",
                      f"iterations to 1e-3 |e_0|: {n9} (R^ = 0.1R) vs {n1} (R^ = R), ratio {ratio:.2f}; "
                      f"0.1R / 10R ratio {n9 / n8 if n9 and n8 else float('nan'):.1f}",
                      n9 is not None and 5 <= ratio <= 20, f9))
    sc10, r10 = run(setups.fig10())
    f10 = figure(out, "fig10_calibration.png", r10, sc10,
               "Fig 10: calibration errors +35% px, -47% py, -25% u0, +57% v0")
    n10 = r10.iterations_to(1e-3)
    pos_err = float(np.linalg.norm(r10.o[-1] - sc10.goal_cMo[:3, 3]))
    rows.append(Claim("fig10_calibration", "Fig 10: with +35% px, -47% py, -25% u0, +57% v0 the loop "
                      "converges", f"{n10} iterations to 1e-3 |e_0|; final |e| = {r10.final_error_norm:.2e}; "
                      f"true target position error at the end {pos_err:.2e} m ({r10.status})",
                      n10 is not None and pos_err < 1e-4, f10))
    scn, rn = run(setups.fig10_px_negative())
    fn = figure(out, "fig10_px_negative.png", rn, scn, "p^x = -0.25 px: divergence")
    en = rn.error_norm()
    rows.append(Claim("fig10_px_negative", "Section VI-A3: with p^x <= 0 the system diverges",
                      f"p^x = -0.25 px: status {rn.status} ({rn.reason}); |e| went from {en[0]:.3g} "
                      f"to {en[-1]:.3g} (max {en.max():.3g}) in {rn.iterations} iterations",
                      rn.status in ("target_lost", "diverged") and en[-1] > en[0], fn))
    return rows


def claims_paracatadioptric(out):
    """Section VI-B (Figs 12-13) and VI-C (Fig 14), paracatadioptric camera."""
    rows = []
    sc12, r12 = run(setups.fig12())
    f12 = figure(out, "fig12_para_ideal.png", r12, sc12, "Fig 12: paracatadioptric, ideal case, lambda = 0.1")
    q, pred = decay(r12, 0.1, 0.04)
    dev = float(np.max(np.abs(q / pred - 1)))
    n12 = r12.iterations_to(1e-3)
    rows.append(Claim("fig12_para_ideal", "Fig 12 (paracatadioptric, lambda = 0.1, ideal): pure "
                      "exponential decrease of the error",
                      f"|e_k+1|/|e_k| in [{q.min():.6f}, {q.max():.6f}], prediction {pred:.6f} (max "
                      f"relative deviation {dev:.1e}); {n12} iterations to 1e-3 |e_0|; {r12.status}",
                      dev < 1e-2 and n12 is not None, f12))
    sc13, r13 = run(setups.fig13())
    f13 = figure(out, "fig13_para_R5.png", r13, sc13, "Fig 13: paracatadioptric, R^ = 5 R")
    n13 = r13.iterations_to(1e-3)
    rows.append(Claim("fig13_para_R5", "Fig 13 (paracatadioptric, R^ = 5R): the loop converges",
                      f"{n13} iterations to 1e-3 |e_0| (ideal: {n12}); final |e| = {r13.final_error_norm:.2e}",
                      n13 is not None, f13))
    # Fig 14: mirror-image start and goal
    _, rs_free = run(setups.fig14("s", dead_zone=False))
    sc_s, rs_dz = run(setups.fig14("s", dead_zone=True))
    sc_p, rp = run(setups.fig14("sp", dead_zone=True))
    cam = sc_p.camera
    c = np.array([cam.u0, cam.v0])
    dmin_s = float(np.min(np.linalg.norm(rs_free.centre - c, axis=1)))
    dmin_p = float(np.min(np.linalg.norm(rp.centre - c, axis=1)))
    f14 = _fig14(out, rs_free, rp, cam)
    rows.append(Claim("fig14_s_dead_angle", "Fig 14 (paracatadioptric, mirror-image start and goal): with "
                      "s the ellipse centre draws a straight line through the image centre, into the dead angle",
                      f"closest approach of the centre to the image centre {dmin_s:.2f} px (dead zone radius "
                      f"{cam.dead_zone_radius:g} px); with the dead zone simulated: {rs_dz.status} "
                      f"({rs_dz.reason})",
                      dmin_s < cam.dead_zone_radius and rs_dz.status == "target_lost", f14))
    n14 = rp.iterations_to(1e-3)
    rho = np.linalg.norm(rp.centre - c, axis=1)
    rows.append(Claim("fig14_sp_around", "Fig 14: with sp the centre goes round the dead angle on a "
                      "circle and the loop converges",
                      f"centre distance to the image centre in [{rho.min():.1f}, {rho.max():.1f}] px; "
                      f"{rp.status}, {n14} iterations to 1e-3 |e_0|, never in the dead zone",
                      dmin_p > cam.dead_zone_radius and n14 is not None and rp.status != "target_lost", f14))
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
    fig.savefig(out / "fig14_mirror.png", dpi=90)
    plt.close(fig)
    return "fig14_mirror.png"


def claims_stability(out):
    """Section IV: eigenvalue claims (modelling error, calibration errors)."""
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
    e10 = analysis.modeling_eigenvalues(s_star, R, 10 * R)
    e01 = analysis.modeling_eigenvalues(s_star, R, 0.1 * R)
    rows.append(Claim("IVA_eigenvalues", "IV-A: the eigenvalues of Ls L^s+ are R^/R (once) and "
                      "R^(r^2 + R R^)/(R(r^2 + R^^2)) (twice): positive iff R^ > 0, so GAS for any R^ > 0",
                      f"max relative gap numeric vs closed form {worst:.1e} (50 random s, R^/R in "
                      f"[0.05, 20]); R^ = -R gives a negative eigenvalue in every draw: {neg}; at s* = (0, 0, 20): "
                      f"R^ = 10R -> {np.round(e10, 4).tolist()}, R^ = 0.1R -> {np.round(e01, 4).tolist()}",
                      worst < 1e-9 and neg))
    # sp: Lsp Lsp^+ = Tp (Ls Ls^+) Tp^-1, the same eigenvalues
    gap = 0.0
    for _ in range(20):
        s = rng.normal(size=3) * 10
        for k in (0.1, 5.0):
            a = np.sort(np.linalg.eigvals(interaction_sp(sp_from_s(s), R)
                                          @ np.linalg.pinv(interaction_sp(sp_from_s(s), k * R))).real)
            b = analysis.modeling_eigenvalues(s, R, k * R)
            gap = max(gap, float(np.max(np.abs(a - b))))
    rows.append(Claim("IVA_sp", "IV-A: the same eigenvalues hold for sp, so the sp law is GAS iff R^ > 0",
                      f"max |eig(Lsp Lsp^+) - eig(Ls Ls^+)| = {gap:.1e} over 20 random s", gap < 1e-9))
    # IV-B1 perspective
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = scenario_from_dict(setups.fig10())
        rep = analysis.stability_report(sc)
        sc_neg = scenario_from_dict(setups.fig7(calibration_error={"px": -1.9}))
        rep_neg = analysis.stability_report(sc_neg)
    rows.append(Claim("IVB_perspective", "IV-B1: with the errors of Fig 10 the eigenvalues of "
                      "Ls* Ls^*+ E* are positive (local asymptotic stability)",
                      f"E* eigenvalues {np.round(rep.e_star_eigenvalues, 4).tolist()}; exact linearisation "
                      f"eigenvalues (real parts) {np.round(rep.true_eigenvalues.real, 4).tolist()}",
                      bool(np.all(rep.e_star_eigenvalues > 0) and np.all(rep.true_eigenvalues.real > 0))))
    rows.append(Claim("IVB_px_necessary", "IV-B1: p^x > 0 and p^y > 0 are necessary",
                      f"p^x = -0.9 px: E* eigenvalues {np.round(rep_neg.e_star_eigenvalues, 4).tolist()} "
                      f"(E* omits the lateral px/p^x scaling, SPEC 11.1), exact linearisation real parts "
                      f"{np.round(rep_neg.true_eigenvalues.real, 4).tolist()}: unstable",
                      bool(rep_neg.true_eigenvalues.real.min() < 0)))
    # sufficiency, sampled
    worst = np.inf
    base = setups.fig7()
    for _ in range(100):
        ce = {"px": float(np.exp(rng.uniform(-1.5, 1.5)) - 1), "py": float(np.exp(rng.uniform(-1.5, 1.5)) - 1),
              "u0": float(rng.uniform(-0.6, 0.6)), "v0": float(rng.uniform(-0.6, 0.6))}
        d = dict(base, calibration_error=ce)
        d["goal"] = {"cMo": setups.translation(*(rng.uniform(-0.1, 0.1, 2).tolist() + [rng.uniform(0.3, 1.0)]))}
        try:
            sc = scenario_from_dict(d)
        except ValueError:
            continue
        worst = min(worst, float(analysis.true_linearisation(sc).real.min()))
    rows.append(Claim("IVB_px_sufficient", "IV-B1: p^x > 0 and p^y > 0 suffice for local stability "
                      "(sampled, not proven)",
                      f"100 random draws |ln(p^/p)| <= 1.5, |du0|, |dv0| <= 60%, random goals: smallest "
                      f"real part of the exact linearisation {worst:.3f}", worst > 0))
    # IV-B2 paracatadioptric, focal error only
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
    rows.append(Claim("IVB_para", "IV-B2 (paracatadioptric, sp, focal error): eigenvalues (f+Df)/f once "
                      "and the printed ratio twice; f^ > 0 necessary and sufficient",
                      f"max gap numeric vs closed form {gap:.1e} for Df/f in {{-0.5, -0.2, 0.3, 1}}; "
                      f"f^ = -0.5 f gives {np.round(evn, 4).tolist()}", gap < 1e-9 and evn.min() < 0))
    return rows


