"""The paper's six-DOF results: Table I, Figs 16-17 (CC target, scc vs sn), Fig 18 (special sphere,
modelling and calibration errors) and the eigenvalues of Section V-D."""
from __future__ import annotations

import math

import numpy as np

from ..features.sixdof import interaction_sn
from ..geometry import exp_so3, inv_pose, make_pose
from ..simulation import result_of, run_batch
from .claims import Claim, figure, run
from .setups import PERSPECTIVE
from .table1 import Table1Config, run_table1

__all__ = ["claims_sixdof", "fig18"]

#: Section VI-D2: special sphere (soccer ball, R = 9.5 cm), R^ = 2R, -25% px, +25% py, -47% u0, +20% v0
FIG18_ERRORS = {"px": -0.25, "py": 0.25, "u0": -0.47, "v0": 0.20}


def fig18():
    """Scenario of Fig 18: 40 deg rotation and about 0.15 m translation from a goal 0.6 m ahead."""
    R = 0.095
    a = math.radians(35.0)
    start = make_pose(exp_so3(math.radians(40.0) * np.array([0.6, -0.48, 0.64])), [0.08, -0.06, 0.72])
    return {"camera": dict(PERSPECTIVE),
            "target": {"kind": "special", "radius": R,
                       "marks": [[0.0, 0.0, -R], [0.0, R * math.sin(a), -R * math.cos(a)]]},
            "control": {"features": "sn", "gain": 0.1, "radius_estimate": 2 * R, "period": 0.04,
                        "iterations": 5000},
            "calibration_error": dict(FIG18_ERRORS),
            "start": {"cMo": start.tolist()},
            "goal": {"cMo": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.6], [0, 0, 0, 1]]}}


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


def claims_sixdof(out):
    rows = []
    cfg = Table1Config()
    summary, detail = run_table1(cfg, out)
    scc, sn = summary["scc"], summary["sn"]
    reasons = sorted({r.split(" at")[0] for r in detail["scc"]["reason"] if r})
    rows.append(Claim("table1_sn", "Table I: with sn the simple law (19) fails in no case",
                      f"{sn['failures']} failures / {cfg.runs} (seed {cfg.seed}); paper: 0 / 100",
                      sn["failures"] == 0, "table1_paths.png"))
    rows.append(Claim("table1_scc", "Table I: with scc it fails almost half the time (a mark leaves the view)",
                      f"{scc['failures']} failures / {cfg.runs} ({', '.join(reasons) or 'none'}); "
                      f"paper: 49 / 100", 0.2 * cfg.runs <= scc["failures"] <= 0.8 * cfg.runs,
                      "table1_paths.png"))
    ratio = summary["path_length_ratio_scc_over_sn"]
    rows.append(Claim("table1_paths", "Table I: scc camera paths are longer (paper: 88% longer than sn's "
                      "mean of 0.56 m)",
                      f"mean path scc {scc['mean_path_length_m']:.3f} m, sn {sn['mean_path_length_m']:.3f} m; "
                      f"ratio over the runs both sets solve {ratio:.2f} (+{100 * (ratio - 1):.0f}%)",
                      ratio > 1.2, "table1_paths.png"))
    # Figs 16-17: a typical start, the run both sets solve with the median path ratio
    both = np.nonzero(detail["scc"]["success"] & detail["sn"]["success"])[0]
    r = detail["scc"]["path"][both] / detail["sn"]["path"][both]
    i = int(both[np.argsort(r)[len(r) // 2]])
    res = {n: result_of(run_batch(detail[n]["scenario"], detail["starts"][i:i + 1]), detail[n]["scenario"])
           for n in ("scc", "sn")}
    f16 = _fig16(out, res)
    side = {n: _side_motion(res[n]) for n in res}
    rows.append(Claim("fig16_side_motion", "Fig 16 (CC target, ideal case): scc makes a large side motion of "
                      "the camera, sn a shorter path",
                      f"start #{i} of Table I: largest distance from the straight start-goal segment scc "
                      f"{side['scc']:.3f} m vs sn {side['sn']:.3f} m; path length {res['scc'].path_length:.3f} m "
                      f"vs {res['sn'].path_length:.3f} m", side["scc"] > side["sn"]
                      and res["scc"].path_length > res["sn"].path_length, f16))
    w = np.linalg.norm(res["sn"].v[:-1, 3:], axis=1)
    keep = w > 1e-9 * w[0]
    q = w[1:][keep[1:]] / w[:-1][keep[1:]]
    floor = 1e-6
    sc_scc = sum(_sign_changes(res["scc"].v[:-1, :3], floor * np.abs(res["scc"].v[:, :3]).max()))
    sc_sn = sum(_sign_changes(res["sn"].v[:-1, :3], floor * np.abs(res["sn"].v[:, :3]).max()))
    rows.append(Claim("fig17_velocities", "Fig 17: with sn the rotational velocity decreases exponentially, with "
                      "fewer overshoots of the translational velocities than with scc",
                      f"sn: |w_k+1|/|w_k| in [{q.min():.6f}, {q.max():.6f}] (1 - lambda T = "
                      f"{1 - cfg.gain * cfg.period:.6f}); sign changes of v_x, v_y, v_z: scc {sc_scc}, sn {sc_sn}",
                      float(np.max(np.abs(q - (1 - cfg.gain * cfg.period)))) < 1e-6 and sc_sn <= sc_scc, f16))
    # Fig 18
    sc18, r18 = run(fig18())
    f18 = figure(out, "fig18_special.png", r18, sc18,
                 "Fig 18: special sphere, R^ = 2R, -25% px, +25% py, -47% u0, +20% v0")
    n18 = r18.iterations_to(1e-3)
    M = r18.cMo[-1] @ inv_pose(sc18.goal_cMo)
    terr = float(np.linalg.norm(r18.o[-1] - sc18.goal_cMo[:3, 3]))
    rerr = float(np.degrees(np.arccos(np.clip((np.trace(M[:3, :3]) - 1) / 2, -1, 1))))
    rows.append(Claim("fig18_special", "Fig 18 (special sphere, R^ = 2R, -25% px, +25% py, -47% u0, +20% v0): "
                      "the loop converges",
                      f"{r18.status}, {n18} iterations to 1e-3 |e_0|; at the end the true pose is off the "
                      f"goal by {terr:.1e} m and {rerr:.1e} deg", n18 is not None and terr < 1e-4 and rerr < 1e-3,
                      f18))
    # Section V-D: Lsn* Lsn^*^-1 (eq 41)
    worst = 0.0
    rng = np.random.default_rng(1)
    for _ in range(20):
        s_star = rng.normal(size=3) * 10
        sn_star = np.r_[s_star, 0, 0, 0]
        for k in (0.1, 0.5, 2.0, 10.0):
            ev = np.sort(np.linalg.eigvals(interaction_sn(sn_star, 1.0)
                                           @ np.linalg.inv(interaction_sn(sn_star, k))).real)
            worst = max(worst, float(np.max(np.abs(ev - np.sort([k] * 3 + [1.0] * 3)))))
    rows.append(Claim("VD_eigenvalues", "V-D: Lsn* Lsn^*^-1 has eigenvalues R^/R (three times) and 1 (three "
                      "times): locally asymptotically stable iff R^ > 0",
                      f"max gap to {{R^/R x3, 1 x3}} {worst:.1e} (20 random s*, R^/R in {{0.1, 0.5, 2, 10}})",
                      worst < 1e-9))
    return rows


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
    fig.savefig(out / "fig16_17_cc.png", dpi=90)
    plt.close(fig)
    return "fig16_17_cc.png"
