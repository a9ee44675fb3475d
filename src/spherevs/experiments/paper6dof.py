"""The paper's six-DOF results: Table I (Section VI-D1, over seeds, failure mechanisms, sensitivity to
the start distribution), Figs 15-17 (CC target, scc vs sn), Fig 18 (special sphere, modelling and
calibration errors), and Section V-D (eigenvalues, measured convergence domain of sn with R^ != R)."""
from __future__ import annotations

import math

import numpy as np

from ..features.sixdof import interaction_sn
from ..fileio import savefig_atomic
from ..geometry import exp_so3, inv_pose, make_pose
from ..scenario import scenario_from_dict
from ..simulation import CONVERGED, MAX_ITERATIONS, result_of, run_batch
from ..starts import visible_starts
from .claims import binomial_interval, claim, figure, run
from .setups import PERSPECTIVE
from .table1 import Table1Config, draw_starts, run_table1, table1_scenario_dict
from .views import camera_views, image_tracks_figure

__all__ = ["claims_sixdof", "claims_table1", "fig18", "failure_mechanism", "TABLE1_SEEDS", "table1_note"]

#: Section VI-D2: special sphere (soccer ball, R = 9.5 cm), R^ = 2R, -25% px, +25% py, -47% u0, +20% v0
FIG18_ERRORS = {"px": -0.25, "py": 0.25, "u0": -0.47, "v0": 0.20}
#: seeds of the Table I repetitions (100 runs each)
TABLE1_SEEDS = tuple(range(10))
VID, VD = "VI-D", "V-D"


def table1_note(cfg=Table1Config(), seeds=len(TABLE1_SEEDS)):
    """The Table I start distribution, in words (the paper does not publish its own)."""
    return (f"Table I start distribution (ours; the paper's is not published): R = {cfg.radius * 100:g} cm CC "
            f"target (P1 on the surface, P3 tangent at P1, |P1P3| = R/2), perspective 640 x 480 camera "
            f"(px = py = 800), goal {cfg.goal_distance:g} m ahead on the axis; start camera centre on a cap of "
            f"half-angle {cfg.cap_half_angle_deg:g} deg about the target's -z axis at {cfg.distance_min:g}-"
            f"{cfg.distance_max:g} m, roll uniform in +-{cfg.roll_deg:g} deg, the ball's centre uniform over the "
            f"image, starts with the ball or a mark not visible redrawn; lambda = {cfg.gain:g}, T = {cfg.period:g} s, "
            f"L^ at the current features, at most {cfg.iterations} steps; success = |e| <= {cfg.success_ratio:g} "
            f"|e_0| with nothing lost. {seeds} seeds x {cfg.runs} runs.")


def fig18():
    """Scenario of Fig 18: 40 deg rotation and about 0.15 m translation from a goal 0.6 m ahead."""
    R = 0.095
    a = math.radians(35.0)
    start = make_pose(exp_so3(math.radians(40.0) * np.array([0.6, -0.48, 0.64])), [0.08, -0.06, 0.72])
    return {"camera": dict(PERSPECTIVE),
            "target": {"kind": "special", "radius": R,
                       "marks": [[0.0, 0.0, -R], [0.0, R * math.sin(a), -R * math.cos(a)]]},
            "control": {"features": "sn", "gain": 0.1, "radius_estimate": 2 * R, "period": 0.04,
                        "iterations": 5000, "stop_relative": 1e-6},
            "calibration_error": dict(FIG18_ERRORS),
            "start": {"cMo": start.tolist()},
            "goal": {"cMo": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.6], [0, 0, 0, 1]]}}


def failure_mechanism(reason):
    """The failure class of a run's ``reason``: ``mark_hidden`` (behind the limb), ``mark_out_of_image``,
    ``sphere_lost``, ``invalid_root``, ``diverged``, ``slow`` (still converging at the cap), or ``""``."""
    if not reason:
        return ""
    if reason.startswith("mark") and "hidden" in reason:
        return "mark_hidden"
    if reason.startswith("mark") and "outside_image" in reason:
        return "mark_out_of_image"
    if "invalid eq-32 root" in reason:
        return "invalid_root"
    if reason.startswith("sphere"):
        return "sphere_lost"
    if "|e| >" in reason:
        return "diverged"
    return "other"


def _mean_ci(x):
    """Mean and 95% Student interval of the mean of ``x``."""
    x = np.asarray(x, float)
    n = len(x)
    t = {1: 12.71, 2: 4.30, 3: 3.18, 4: 2.78, 5: 2.57, 6: 2.45, 7: 2.36, 8: 2.31, 9: 2.26, 10: 2.23}.get(n - 1, 1.96)
    h = t * x.std(ddof=1) / math.sqrt(n) if n > 1 else float("nan")
    return float(x.mean()), [float(x.mean() - h), float(x.mean() + h)]


def claims_table1(out, quick=False):
    """Table I over seeds: failure counts with their intervals, mechanisms, paths, sensitivity."""
    rows = []
    seeds = TABLE1_SEEDS[:2] if quick else TABLE1_SEEDS
    cfg0 = Table1Config()
    per = []
    for sd in seeds:
        summary, detail = run_table1(cfg0.replace(seed=sd))
        per.append((summary, detail))
    n_runs = cfg0.runs * len(seeds)
    f_scc = np.array([s["scc"]["failures"] for s, _ in per])
    f_sn = np.array([s["sn"]["failures"] for s, _ in per])
    k_scc, k_sn = int(f_scc.sum()), int(f_sn.sum())
    p = k_scc / n_runs
    half = 100 * 1.96 * math.sqrt(0.49 * 0.51 / 100 + p * (1 - p) / n_runs)   # two-proportion 95%, per 100
    lo_b, hi_b = binomial_interval(k_scc, n_runs)
    m_scc, ci_scc = _mean_ci(f_scc)
    fig = _table1_figure(out, per, seeds)
    rows.append(claim("table1_scc", VID, "Table I", "with scc the simple law (19) fails almost half the time",
                      "49 failures / 100 (51 successes)",
                      {"seeds": len(seeds), "runs_per_seed": cfg0.runs, "failures_per_seed": f_scc.tolist(),
                       "failures_per_100_mean": m_scc, "failures_per_100_ci95_over_seeds": ci_scc,
                       "pooled_failure_rate_per_100": 100 * p,
                       "pooled_binomial_ci95_per_100": [100 * lo_b / n_runs, 100 * hi_b / n_runs]},
                      [{"of": "pooled_failure_rate_per_100", "low": 49 - half, "high": 49 + half,
                        "basis": "two-proportion 95% interval: the paper's 49/100 against our pooled runs"}],
                      figure_file=fig,
                      why="our failure rate is lower than the paper's beyond the sampling error of its 100 runs: "
                      "the start distribution is not published (ours is stated below); the count depends on it "
                      "(sensitivity rows)" if abs(100 * p - 49) > half else None))
    up = 100 * binomial_interval(0, 100)[1] / 100
    rows.append(claim("table1_sn", VID, "Table I", "with sn the simple law (19) fails in no case",
                      "0 failures / 100", {"failures_per_seed": f_sn.tolist(), "pooled_failures": k_sn,
                                           "pooled_runs": n_runs, "pooled_failure_rate_per_100": 100 * k_sn / n_runs},
                      [{"of": "pooled_failure_rate_per_100", "high": round(up, 2),
                        "basis": "upper end of the 95% Wilson interval of the paper's 0/100"}], figure_file=fig))
    mech = {}
    for name in ("scc", "sn"):
        for _, d in per:
            for ok, r in zip(d[name]["success"], d[name]["reason"]):
                if not ok:
                    key = f"{name}_{failure_mechanism(r) or 'slow'}"
                    mech[key] = mech.get(key, 0) + 1
    meas = {k: mech.get(k, 0) for k in ("scc_mark_hidden", "scc_mark_out_of_image", "scc_sphere_lost", "scc_slow",
                                         "scc_invalid_root", "scc_diverged")}
    meas.update({k: v for k, v in mech.items() if k not in meas})
    rows.append(claim("table1_mechanism", VID, "Table I", "scc failures: the side motion makes P1 leave the "
                      "camera's field of view", "P1 leaves the camera FOV (large side motion)",
                      meas, [{"of": "scc_mark_out_of_image", "above": "scc_mark_hidden"}], figure_file=fig,
                      verdict=None if meas["scc_mark_out_of_image"] > meas["scc_mark_hidden"] else "partly",
                      why="the side motion is there, but in our runs P1 is lost by going behind the limb (hidden "
                      "by the ball itself) before it reaches the image border; the paper does not separate the two"))
    ratios, sn_paths, scc_paths = [], [], []
    for s, d in per:
        both = d["scc"]["success"] & d["sn"]["success"]
        ratios.append(d["scc"]["path"][both].mean() / d["sn"]["path"][both].mean())
        sn_paths.append(s["sn"]["mean_path_length_m"])
        scc_paths.append(s["scc"]["mean_path_length_m"])
    mr, cir = _mean_ci(ratios)
    ms, cis = _mean_ci(sn_paths)
    mc, cic = _mean_ci(scc_paths)
    holds_paths = cir[0] <= 1.88 <= cir[1] and cis[0] <= 0.56 <= cis[1]
    rows.append(claim("table1_paths", VID, "Table I", "scc camera paths are longer than sn's",
                      "scc paths 88% longer than sn's mean of 0.56 m (ratio 1.88)",
                      {"ratio_scc_over_sn_mean": mr, "ratio_ci95": cir, "sn_mean_path_m": ms, "sn_mean_path_ci95_m": cis,
                       "scc_mean_path_m": mc, "scc_mean_path_ci95_m": cic},
                      [{"of": "ratio_scc_over_sn_mean", "low": 1.88 - (cir[1] - mr), "high": 1.88 + (mr - cir[0]),
                        "basis": "the paper's 1.88 inside our 95% interval over seeds"},
                       {"of": "sn_mean_path_m", "low": 0.56 - (cis[1] - ms), "high": 0.56 + (ms - cis[0]),
                        "basis": "the paper's 0.56 m inside our 95% interval over seeds"}], figure_file=fig,
                      why=None if holds_paths else "scc paths are longer, but by less than the paper's 88% (and sn's "
                      "mean differs from 0.56 m): path lengths follow the start distances and angles, which the "
                      "paper does not publish"))
    rows.append(_sensitivity(out, cfg0, quick))
    return rows


def _sensitivity(out, cfg0, quick):
    """scc failures (per 100) against the roll range and the cap half-angle of the start distribution."""
    import matplotlib.pyplot as plt
    rolls = (0.0, 45.0, 90.0, 180.0) if not quick else (0.0, 180.0)
    caps = (20.0, 40.0, 60.0, 80.0) if not quick else (20.0, 60.0)
    seeds = (100, 101) if not quick else (100,)
    def count(**kw):
        f = [run_table1(cfg0.replace(seed=s, **kw))[0]["scc"]["failures"] for s in seeds]
        return float(np.mean(f)), [round(x) for x in binomial_interval(int(sum(f)), 100 * len(seeds))]
    by_roll = [count(roll_deg=r) for r in rolls]
    by_cap = [count(cap_half_angle_deg=c) for c in caps]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    for a, xs, ys, lab in ((ax[0], rolls, by_roll, "roll range +- (deg), cap 60 deg"),
                           (ax[1], caps, by_cap, "cap half-angle (deg), roll +-180 deg")):
        m = np.array([y[0] for y in ys])
        lo = np.array([y[1][0] for y in ys]) / len(seeds)
        hi = np.array([y[1][1] for y in ys]) / len(seeds)
        a.errorbar(xs, m, yerr=[m - lo, hi - m], marker="o", capsize=3, label="scc (ours), 95% binomial")
        a.axhline(49, color="k", ls="--", lw=0.8, label="paper: 49")
        a.set_xlabel(lab)
        a.set_ylabel("scc failures per 100")
        a.legend(fontsize=7)
    fig.tight_layout()
    savefig_atomic(fig, out / "table1_sensitivity.png", dpi=80)
    plt.close(fig)
    meas = {f"failures_roll_{r:g}deg": y[0] for r, y in zip(rolls, by_roll)}
    meas.update({f"failures_cap_{c:g}deg": y[0] for c, y in zip(caps, by_cap)})
    meas["runs_per_point"] = 100 * len(seeds)
    meas["max_failures"] = max(y[0] for y in by_roll + by_cap)
    meas["min_failures"] = min(y[0] for y in by_roll + by_cap)
    return claim("table1_sensitivity", VID, "Table I", "how the scc failure count depends on the start "
                 "distribution (roll range, cap half-angle)", None, meas,
                 [{"of": "max_failures", "above": "min_failures"}], figure_file="table1_sensitivity.png")


def _table1_figure(out, per, seeds):
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    f_scc = [s["scc"]["failures"] for s, _ in per]
    f_sn = [s["sn"]["failures"] for s, _ in per]
    ax[0].plot(seeds, f_scc, "o-", label="scc")
    ax[0].plot(seeds, f_sn, "s-", label="sn")
    ax[0].axhline(49, color="k", ls="--", lw=0.8, label="paper scc: 49")
    ax[0].set_xlabel("seed (100 runs each)")
    ax[0].set_ylabel("failures")
    ax[0].legend(fontsize=7)
    d = per[0][1]
    both = d["scc"]["success"] & d["sn"]["success"]
    ax[1].hist([d["sn"]["path"][d["sn"]["success"]], d["scc"]["path"][d["scc"]["success"]]], bins=20,
               label=["sn", "scc"])
    ax[1].axvline(0.56, color="k", ls="--", lw=0.8, label="paper sn mean 0.56 m")
    ax[1].set_xlabel(f"camera path length (m), seed {seeds[0]} ({int(both.sum())} runs both solve)")
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    savefig_atomic(fig, out / "table1_seeds.png", dpi=80)
    plt.close(fig)
    return "table1_seeds.png"


def _side_motion(res):
    """Largest distance (m) of the camera centre from the straight segment start-end."""
    p = res.camera_path
    a, b = p[0], p[-1]
    d = (b - a) / np.linalg.norm(b - a)
    rel = p - a
    return float(np.max(np.linalg.norm(rel - np.outer(rel @ d, d), axis=1)))


def _sign_changes(x, floor):
    """Number of sign changes of each column of ``x`` ignoring values below ``floor``."""
    out = []
    for col in x.T:
        c = col[np.abs(col) > floor]
        out.append(int(np.sum(np.signbit(c[1:]) != np.signbit(c[:-1]))))
    return out


def _image_length(p):
    p = p[np.all(np.isfinite(p), axis=1)]
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))


def claims_sixdof(out, quick=False):
    rows = []
    cfg = Table1Config()
    _, detail = run_table1(cfg)
    both = np.nonzero(detail["scc"]["success"] & detail["sn"]["success"])[0]
    r = detail["scc"]["path"][both] / detail["sn"]["path"][both]
    i = int(both[np.argsort(r)[len(r) // 2]])
    res = {n: result_of(run_batch(detail[n]["scenario"], detail["starts"][i:i + 1]), detail[n]["scenario"])
           for n in ("scc", "sn")}
    sc_sn = detail["sn"]["scenario"].replace(start_cMo=detail["starts"][i])
    f15 = camera_views(out, "fig15_views.png", sc_sn, res["sn"], f"Fig 15: CC target, initial and desired "
                       f"images (Table I start #{i}), image paths with sn")
    rows.append(claim("fig15_views", VID, "Fig 15", "initial and desired images of the CC target",
                      "images (a) initial, (b) desired", {"start": i, "status_sn": res["sn"].status},
                      [{"of": "status_sn", "equals": "converged"}], figure_file=f15))
    f16 = _fig16(out, res)
    side = {n: _side_motion(res[n]) for n in res}
    rows.append(claim("fig16_side_motion", VID, "Fig 16(a)", "CC target, ideal case: scc makes a large side "
                      "motion of the camera, sn a shorter path", "the trajectories using sn are shorter (Cartesian)",
                      {"start": i, "side_motion_scc_m": side["scc"], "side_motion_sn_m": side["sn"],
                       "path_scc_m": res["scc"].path_length, "path_sn_m": res["sn"].path_length},
                      [{"of": "side_motion_sn_m", "below": "side_motion_scc_m"}, {"of": "path_sn_m", "below": "path_scc_m"}],
                      figure_file=f16))
    tracks = {}
    for n in res:
        from .views import mark_tracks
        t = mark_tracks(sc_sn, res[n])
        tracks[n] = [_image_length(res[n].centre)] + [_image_length(t[:, j]) for j in range(t.shape[1])]
    fbd = image_tracks_figure(out, "fig16_image_paths.png", sc_sn, [res["scc"], res["sn"]], ["scc", "sn"],
                              f"Fig 16 (b-d): image trajectories, Table I start #{i}")
    rows.append(claim("fig16_image_paths", VID, "Fig 16(b-d)", "in the image the trajectories of the dome hat "
                      "summit, P1 and P3 are shorter with sn than with scc",
                      "either in the image plane or in the Cartesian space, the trajectories using sn are shorter",
                      {"centre_path_scc_px": tracks["scc"][0], "centre_path_sn_px": tracks["sn"][0],
                       "P1_path_scc_px": tracks["scc"][1], "P1_path_sn_px": tracks["sn"][1],
                       "P3_path_scc_px": tracks["scc"][2], "P3_path_sn_px": tracks["sn"][2]},
                      [{"of": "centre_path_sn_px", "below": "centre_path_scc_px"},
                       {"of": "P1_path_sn_px", "below": "P1_path_scc_px"},
                       {"of": "P3_path_sn_px", "below": "P3_path_scc_px"}], figure_file=fbd))
    w = np.linalg.norm(res["sn"].v[:-1, 3:], axis=1)
    keep = w > 1e-9 * w[0]
    q = w[1:][keep[1:]] / w[:-1][keep[1:]]
    floor = 1e-6
    sc_scc = sum(_sign_changes(res["scc"].v[:-1, :3], floor * np.abs(res["scc"].v[:, :3]).max()))
    sc_snv = sum(_sign_changes(res["sn"].v[:-1, :3], floor * np.abs(res["sn"].v[:, :3]).max()))
    rows.append(claim("fig17_velocities", VID, "Fig 17", "with sn the rotational velocity decreases exponentially, "
                      "with fewer overshoots of the translational velocities than with scc",
                      "exponential decrease of the rotational velocities, fewer overshoots (sn)",
                      {"sn_w_ratio_max_gap_to_1_minus_lambda_T": float(np.max(np.abs(q - (1 - cfg.gain * cfg.period)))),
                       "sign_changes_v_scc": sc_scc, "sign_changes_v_sn": sc_snv},
                      [{"of": "sn_w_ratio_max_gap_to_1_minus_lambda_T", "high": 1e-6},
                       {"of": "sign_changes_v_sn", "high": sc_scc}], figure_file=f16))
    sc18, r18 = run(fig18())
    f18 = figure(out, "fig18_special.png", r18, sc18,
                 "Fig 18: special sphere, R^ = 2R, -25% px, +25% py, -47% u0, +20% v0")
    f18v = camera_views(out, "fig18_views.png", sc18, r18, "Fig 18 (a-b): special sphere, initial and desired "
                        "images, image paths of the centre and marks")
    n18 = r18.iterations_to(1e-3)
    M = r18.cMo[-1] @ inv_pose(sc18.goal_cMo)
    rows.append(claim("fig18_special", VID, "Fig 18", "special sphere, R^ = 2R, -25% px, +25% py, -47% u0, +20% v0: "
                      "the system converges", "the system converges",
                      {"status": r18.status, "iterations_to_1e-3": n18,
                       "true_position_error_m": float(np.linalg.norm(r18.o[-1] - sc18.goal_cMo[:3, 3])),
                       "true_rotation_error_deg": float(np.degrees(np.arccos(np.clip((np.trace(M[:3, :3]) - 1) / 2,
                                                                                   -1, 1))))},
                      [{"of": "iterations_to_1e-3", "low": 1}, {"of": "true_position_error_m", "high": 1e-4},
                       {"of": "true_rotation_error_deg", "high": 1e-3}], figure_file=f18, extra_files=[f18v]))
    worst = 0.0
    rng = np.random.default_rng(1)
    for _ in range(20):
        s_star = rng.normal(size=3) * 10
        sn_star = np.r_[s_star, 0, 0, 0]
        for k in (0.1, 0.5, 2.0, 10.0):
            ev = np.sort(np.linalg.eigvals(interaction_sn(sn_star, 1.0)
                                           @ np.linalg.inv(interaction_sn(sn_star, k))).real)
            worst = max(worst, float(np.max(np.abs(ev - np.sort([k] * 3 + [1.0] * 3)))))
    rows.append(claim("VD_eigenvalues", VD, None, "Lsn* Lsn^*^-1 has eigenvalues R^/R (x3) and 1 (x3): "
                      "locally asymptotically stable iff R^ > 0", "triple eigenvalues R^/R and 1 (eq 41)",
                      {"max_gap": worst, "draws": 20, "R_hat_over_R": [0.1, 0.5, 2, 10]},
                      [{"of": "max_gap", "high": 1e-9}]))
    rows.append(_domain(out, cfg, quick))
    return rows


def _domain(out, cfg0, quick):
    """V-D: sn's convergence domain with R^ != R, measured on Table I's start distribution for the CC
    target and for a special sphere, by cap half-angle; failed = lost or diverged, slow = at the cap."""
    import matplotlib.pyplot as plt
    ratios = (0.5, 1.0, 2.0, 5.0) if not quick else (2.0,)
    caps = (30.0, 60.0) if not quick else (60.0,)
    runs = 100 if not quick else 30
    meas, curves = {}, {}
    for kind in ("cc", "special"):
        for k in ratios:
            ys = []
            for cap in caps:
                cfg = cfg0.replace(runs=runs, seed=200, cap_half_angle_deg=cap, radius_ratio=k, iterations=8000)
                d = table1_scenario_dict(cfg, "sn")
                if kind == "special":
                    R = cfg.radius
                    d["target"] = {"kind": "special", "radius": R,
                                   "marks": [[0.0, 0.0, -R], [0.0, R * math.sin(0.6), -R * math.cos(0.6)]]}
                sc = scenario_from_dict(d)
                st = draw_starts(cfg)
                st = st[visible_starts(sc, st)]
                b = run_batch(sc, st, record="summary")
                ok = b.status == CONVERGED
                slow = b.status == MAX_ITERATIONS
                fail = ~ok & ~slow
                meas[f"{kind}_R{k:g}_cap{cap:g}_failed"] = int(fail.sum())
                fov = np.array([failure_mechanism(r) in ("sphere_lost", "mark_out_of_image")
                                and "outside_image" in r for r in b.reason])
                meas["failed_out_of_image"] = meas.get("failed_out_of_image", 0) + int((fail & fov).sum())
                meas[f"{kind}_R{k:g}_cap{cap:g}_slow"] = int(slow.sum())
                meas[f"{kind}_R{k:g}_cap{cap:g}_runs"] = int(len(st))
                ys.append(100 * ok.mean())
            curves[kind, k] = ys
    fails = [v for kk, v in meas.items() if kk.endswith("_failed")]
    meas["failed_other"] = int(sum(fails)) - meas.get("failed_out_of_image", 0)
    runs_all = [v for kk, v in meas.items() if kk.endswith("_runs")]
    meas["failed_total"] = int(sum(fails))
    meas["runs_total"] = int(sum(runs_all))
    meas["failed_fraction"] = sum(fails) / max(1, sum(runs_all))
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for (kind, k), ys in curves.items():
        ax.plot(caps, ys, "o-" if kind == "cc" else "s--", label=f"{kind}, R^ = {k:g} R")
    ax.set_xlabel("cap half-angle of the starts (deg)")
    ax.set_ylabel("converged (%)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=7)
    fig.tight_layout()
    savefig_atomic(fig, out / "VD_domain.png", dpi=80)
    plt.close(fig)
    return claim("VD_domain", VD, "VI-D2", "sn with R^ != R: the convergence domain is very large in practice",
                 "even if the robustness domain is theoretically limited near the desired pose, the convergence "
                 "domain is very large in practice", meas, [{"of": "failed_fraction", "high": 0.05}],
                 figure_file="VD_domain.png",
                 why="with R^ = R no Table I start fails, but with R^ != R the ball (started anywhere in the image) "
                 "leaves the field of view in a large share of the starts, more with a wider cap and a worse R^: "
                 "the domain is limited by the image border, which the stability analysis leaves out, not by "
                 "divergence" if meas["failed_fraction"] > 0.05 else None)


def _fig16(out, res):
    import matplotlib.pyplot as plt
    from ..plotting import plot_camera_path, plot_error, plot_velocity
    fig = plt.figure(figsize=(13, 8))
    plot_camera_path([res["scc"], res["sn"]], ["scc", "sn"], ax=fig.add_subplot(231, projection="3d"))
    plot_error(res["scc"], fig.add_subplot(232)).set_title("scc error")
    plot_error(res["sn"], fig.add_subplot(233)).set_title("sn error")
    plot_velocity(res["scc"], fig.add_subplot(235)).set_title("scc velocities")
    plot_velocity(res["sn"], fig.add_subplot(236)).set_title("sn velocities")
    ax = fig.add_subplot(234)
    for n in ("scc", "sn"):
        ax.plot(res[n].centre[:, 0], res[n].centre[:, 1], label=f"{n}: ball centre")
    ax.set_xlim(0, 640)
    ax.set_ylim(480, 0)
    ax.set_aspect("equal")
    ax.legend(fontsize=7)
    ax.set_title("image path")
    fig.suptitle("Figs 16-17: CC target, ideal case, scc vs sn")
    fig.tight_layout()
    savefig_atomic(fig, out / "fig16_17_cc.png", dpi=90)
    plt.close(fig)
    return "fig16_17_cc.png"
