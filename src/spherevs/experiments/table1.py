"""Table I of the paper: scc versus sn on the CC target from the same random starts (Section VI-D1).

The paper does not give its start distribution; the default below (its parameters overridable) is
in the paper's setting: R = 3 cm, perspective 640 x 480 camera, goal 0.5 m ahead, starts on a cap
of half-angle 60 deg at 0.4-0.9 m, any roll, the ball anywhere in the image; lambda = 0.1,
T = 0.04 s, L^ at the current features, 2500 steps at most; success = |e_k| <= 1e-3 |e_0| with
nothing lost.
"""
from __future__ import annotations

import dataclasses
import json
import math
import pathlib
from dataclasses import dataclass

import numpy as np

from ..fileio import json_safe
from ..fileio import savefig_atomic, write_atomic
from ..geometry import inv_pose
from ..scenario import ScenarioError, scenario_from_dict
from ..simulation import run_batch
from ..starts import TABLE1_START, visible_starts
from .setups import PERSPECTIVE

__all__ = ["Table1Config", "table1_scenario", "table1_scenario_dict", "table1_campaign", "draw_starts",
           "run_table1", "visible_starts", "json_safe"]


@dataclass(frozen=True)
class Table1Config:
    """Parameters of the Table I campaign (defaults: the issue's distribution)."""

    runs: int = 100
    seed: int = 0
    radius: float = 0.03
    goal_distance: float = 0.5
    distance_min: float = TABLE1_START["distance_min"]
    distance_max: float = TABLE1_START["distance_max"]
    cap_half_angle_deg: float = TABLE1_START["cap_half_angle_deg"]
    roll_deg: float = TABLE1_START["roll_deg"]
    gain: float = 0.1
    period: float = 0.04
    iterations: int = 2500
    success_ratio: float = 1e-3
    radius_ratio: float = 1.0
    law: str = "classical"

    def replace(self, **kw):
        return dataclasses.replace(self, **kw)

    def validate(self):
        """Check every field (:class:`ScenarioError` whose message starts with the field's name);
        returns ``self``."""
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "law":
                if v not in ("classical", "qp"):
                    raise ScenarioError(f"law: expected 'classical' or 'qp', got {v!r}")
                continue
            if f.type in (int, "int"):
                if not isinstance(v, int) or isinstance(v, bool):
                    raise ScenarioError(f"{f.name} must be an integer, got {v!r}")
                low = 0 if f.name == "seed" else 1
                if v < low:
                    raise ScenarioError(f"{f.name} must be >= {low}, got {v!r}")
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ScenarioError(f"{f.name} must be a finite number, got {v!r}")
            if f.name == "roll_deg":
                if not 0 <= v <= 180:
                    raise ScenarioError(f"roll_deg must be in [0, 180], got {v!r}")
            elif f.name == "cap_half_angle_deg":
                if not 0 < v <= 180:
                    raise ScenarioError(f"cap_half_angle_deg must be in (0, 180], got {v!r}")
            elif f.name == "success_ratio":
                if not 0 < v < 1:
                    raise ScenarioError(f"success_ratio must be in (0, 1), got {v!r}")
            elif not v > 0:
                raise ScenarioError(f"{f.name} must be > 0, got {v!r}")
        if self.distance_max < self.distance_min:
            raise ScenarioError(f"distance_max must be >= distance_min = {self.distance_min}, "
                                f"got {self.distance_max!r}")
        if not self.distance_min > self.radius:
            raise ScenarioError(f"distance_min must be > radius = {self.radius} (the camera outside the ball), "
                                f"got {self.distance_min!r}")
        return self


def table1_scenario_dict(cfg, features):
    """The CC-target scenario of Table I for ``features`` ("scc" or "sn"), as a scenario dictionary."""
    R = cfg.radius
    P1 = [0.0, 0.0, -R]
    goal = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, cfg.goal_distance], [0, 0, 0, 1]]
    return {"camera": dict(PERSPECTIVE),
            "target": {"kind": "cc", "radius": R, "marks": [P1, [R / 2, 0.0, -R]]},
            "control": {"features": features, "gain": cfg.gain, "radius_estimate": cfg.radius_ratio * R,
                        "interaction": "current", "period": cfg.period, "iterations": cfg.iterations,
                        "stop_relative": cfg.success_ratio, "law": cfg.law},
            "start": {"cMo": goal}, "goal": {"cMo": goal}}


def table1_scenario(cfg, features):
    """The CC-target scenario of Table I for ``features`` ("scc" or "sn")."""
    return scenario_from_dict(table1_scenario_dict(cfg, features))


def table1_campaign(cfg, chunk=None):
    """Table I as a campaign: scc and sn on the same draws of the Table I start distribution."""
    from ..campaign import CampaignConfig
    start = {"kind": "table1"}
    start.update({f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)
                  if f.name.startswith(("distance", "cap", "roll"))})
    return CampaignConfig(table1_scenario_dict(cfg, "sn"), runs=cfg.runs, seed=cfg.seed,
                          chunk=chunk or min(cfg.runs, 2000), features=("scc", "sn"),
                          success_ratio=cfg.success_ratio, start=start)


def draw_starts(cfg, scenario=None):
    """The ``cfg.runs`` start poses ``cMo`` ``(N, 4, 4)`` of the Table I campaign (seeded per chunk;
    the same for both laws)."""
    from ..campaign import chunk_draws
    camp = table1_campaign(cfg.replace(law="classical"))
    return np.concatenate([chunk_draws(camp, c)[1] for c in range(camp.n_chunks)])


def run_table1(cfg=Table1Config(), out_dir=None, progress=None, scheduler=None, workers=None, resume=False,
               security=None, notice=None, plots=True):
    """Run the Table I campaign; with ``out_dir``, write ``table1.json`` and ``table1_paths.png`` there
    (and the campaign's files: ``runs.csv``, ``summary.json``, robustness plots), atomically.
    ``scheduler``, ``workers``, ``resume``, ``security``, ``notice`` and ``plots`` are those of
    :func:`spherevs.campaign.run_campaign`.

    Returns
    -------
    summary : dict
        The ``table1.json`` content.
    detail : dict
        Start poses, and per set: success mask, path lengths, scenario.
    """
    from ..campaign import read_rows, run_campaign, run_chunk
    camp = table1_campaign(cfg.validate()).validate()
    if out_dir is not None:
        run_campaign(camp, out_dir, resume=resume, scheduler=scheduler, workers=workers, progress=progress,
                     security=security, notice=notice, plots=plots)
        rows = read_rows(out_dir, camp)
    else:
        rows = [r for c in range(camp.n_chunks) for r in run_chunk(camp, c)]
    summary = {"runs": int(cfg.runs), "seed": int(cfg.seed)}
    detail = {"starts": draw_starts(cfg)}
    for name in ("scc", "sn"):
        rs = sorted((r for r in rows if r["features"] == name), key=lambda r: int(r["run"]))
        ok = np.array([int(r["success"]) == 1 for r in rs])
        L = np.array([float(r["path_length_m"]) for r in rs])
        detail[name] = {"success": ok, "path": L, "scenario": table1_scenario(cfg, name),
                        "reason": [r["reason"] for r in rs]}
        summary[name] = {"failures": int((~ok).sum()),
                         "mean_path_length_m": float(L[ok].mean()) if ok.any() else float("nan")}
    both = detail["scc"]["success"] & detail["sn"]["success"]
    summary["path_length_ratio_scc_over_sn"] = (float(detail["scc"]["path"][both].mean()
                                                      / detail["sn"]["path"][both].mean())
                                                if both.any() else float("nan"))
    if out_dir is not None:
        out = pathlib.Path(out_dir)
        write_atomic(out / "table1.json", json.dumps(json_safe(summary), indent=2, allow_nan=False) + "\n")
        plot_table1(detail, out / "table1_paths.png")
    return summary, detail


def plot_table1(detail, path, max_paths=30):
    """Camera paths of both sets (target frame) for the first ``max_paths`` starts, failures dashed;
    written atomically (drawn without pyplot: no backend is selected)."""
    from matplotlib.figure import Figure
    fig = Figure(figsize=(11, 5))
    for j, name in enumerate(("scc", "sn")):
        ax = fig.add_subplot(1, 2, j + 1, projection="3d")
        # traces of the same runs, on the compiled engine where it applies (run_batch's dispatch)
        b = run_batch(detail[name]["scenario"], detail["starts"][:max_paths], record="trace")
        C = inv_pose(b.cMo)[..., :3, 3]
        for i in range(min(max_paths, C.shape[1])):
            rows = b.valid[:, i]
            ok = detail[name]["success"][i]
            ax.plot(*C[rows, i].T, lw=0.8, ls="-" if ok else "--", color="tab:blue" if ok else "tab:red")
        ax.scatter(0, 0, 0, c="gray", s=30)
        n_fail = int((~detail[name]["success"]).sum())
        ax.set_title(f"{name}: {n_fail} failures / {len(detail[name]['success'])} (first {max_paths} paths)")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
    fig.tight_layout()
    savefig_atomic(fig, path, dpi=90)
