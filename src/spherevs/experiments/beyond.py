"""Beyond the paper: the constrained QP law (visibility of the sphere and the marks) against the
classical law (19) on the same Table I starts, and on a harder set where the classical sn fails too
(the paper's future work, Section VIII)."""
from __future__ import annotations

import numpy as np

from ..simulation import CONVERGED, result_of, run_batch
from ..fileio import savefig_atomic
from .claims import claim
from .table1 import Table1Config, draw_starts, table1_scenario

__all__ = ["claims_qp", "QP_RUNS", "HARDER"]

#: Table I starts used here (the first ones of the 100: the QP step costs about 1 ms, so the main job runs
#: a few; `spherevs campaign table1 --law qp` runs all)
QP_RUNS = 10
#: the harder set: starts nearer the visibility boundary (cap of 80 deg, 0.3-0.6 m) and a coarse
#: radius estimate R^ = 3R, which drives the ball out of the image under the classical sn law
HARDER = Table1Config(runs=8, seed=1, cap_half_angle_deg=80.0, distance_min=0.3, distance_max=0.6,
                      radius_ratio=3.0)


def _run(cfg, features, law, starts):
    return run_batch(table1_scenario(cfg.replace(law=law), features), starts, record="summary")


def claims_qp(out, quick=False):
    rows = []
    cfg = Table1Config(runs=10 if quick else QP_RUNS)
    starts = draw_starts(cfg)
    res = {(f, law): _run(cfg, f, law, starts) for f in ("scc", "sn") for law in ("classical", "qp")}
    fail = {k: int((b.status != CONVERGED).sum()) for k, b in res.items()}
    mean = {k: float(b.path_length[b.status == CONVERGED].mean()) for k, b in res.items()}
    _figure(out, cfg, starts, res)
    rows.append(claim("beyond_qp_table1", "VIII", "Table I", "the QP law (sphere and marks kept in view) cuts "
                      "Table I's scc failures to at most a tenth of the classical law's, without raising sn's", None,
                      {"starts": cfg.runs, "scc_failures_classical": fail["scc", "classical"],
                       "scc_failures_qp": fail["scc", "qp"], "scc_failures_classical_over_10": fail["scc", "classical"] / 10,
                       "sn_failures_classical": fail["sn", "classical"], "sn_failures_qp": fail["sn", "qp"],
                       "mean_path_scc_classical_m": mean["scc", "classical"], "mean_path_scc_qp_m": mean["scc", "qp"],
                       "mean_path_sn_classical_m": mean["sn", "classical"], "mean_path_sn_qp_m": mean["sn", "qp"]},
                      [{"of": "scc_failures_classical", "low": 1},
                       {"of": "scc_failures_qp", "high": fail["scc", "classical"] / 10},
                       {"of": "sn_failures_qp", "high": fail["sn", "classical"]}],
                      figure_file="beyond_qp_mark_angle.png"))
    if quick:
        return rows
    hs = draw_starts(HARDER)
    hc, hq = _run(HARDER, "sn", "classical", hs), _run(HARDER, "sn", "qp", hs)
    fc, fq = int((hc.status != CONVERGED).sum()), int((hq.status != CONVERGED).sum())
    why = sorted({r.split(" at")[0] for r in hc.reason if r})
    rows.append(claim("beyond_qp_harder", "VIII", None, "on a harder set (starts near the visibility boundary, "
                      "R^ = 3R) the classical sn fails too; the QP law keeps the target in view", None,
                      {"starts": HARDER.runs, "cap_half_angle_deg": HARDER.cap_half_angle_deg,
                       "distance_m": [HARDER.distance_min, HARDER.distance_max], "R_hat_over_R": HARDER.radius_ratio,
                       "sn_failures_classical": fc, "sn_failures_qp": fq,
                       "classical_failure_reasons": ", ".join(why) or "none"},
                      [{"of": "sn_failures_classical", "low": 1}, {"of": "sn_failures_qp", "below": "sn_failures_classical"}]))
    return rows


def _figure(out, cfg, starts, res):
    """A typical case: the angle of P1 to its visibility limit over time, with and without constraints."""
    import matplotlib.pyplot as plt
    from ..control_qp import mark_visibility_margin
    lost = np.nonzero(res["scc", "classical"].status != CONVERGED)[0]
    i = int(lost[0]) if lost.size else 0
    fig, ax = plt.subplots(1, 2, figsize=(11, 3.8))
    for law, ls in (("classical", "--"), ("qp", "-")):
        sc = table1_scenario(cfg.replace(law=law), "scc")
        r = result_of(run_batch(sc, starts[i:i + 1]), sc)
        P1 = np.einsum("kij,j->ki", r.cMo[:, :3, :3], sc.target.marks[0]) + r.o
        m = np.degrees([mark_visibility_margin(o, p) for o, p in zip(r.o, P1)])
        ax[0].plot(r.k, np.ravel(m), ls, label=f"{law}: {r.status}")
        ax[1].plot(r.camera_path[:, 0], r.camera_path[:, 1], ls, label=law)
    ax[0].axhline(0, c="k", lw=0.8)
    ax[0].set_xlabel("iteration")
    ax[0].set_ylabel("P1: angle to the visibility limit (deg)")
    ax[0].legend(fontsize=8)
    ax[0].set_title(f"scc, Table I start #{i}")
    ax[1].set_xlabel("x (m)")
    ax[1].set_ylabel("y (m)")
    ax[1].set_title("camera path (target frame, top view)")
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    savefig_atomic(fig, out / "beyond_qp_mark_angle.png", dpi=90)
    plt.close(fig)
