"""What a reproduced claim is, and the helpers that measure runs for it."""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from ..scenario import scenario_from_dict
from ..simulation import Simulation

__all__ = ["Claim", "run", "decay", "straightness", "figure"]


@dataclass
class Claim:
    """One row of the report: what the paper says, what we measured, and whether it holds."""

    id: str
    claim: str
    measured: str
    holds: bool
    figure: str | None = None

    def public(self):
        return {"id": self.id, "claim": self.claim, "measured": self.measured, "holds": bool(self.holds)}


def run(d):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = scenario_from_dict(d)
    sim = Simulation(sc)
    return sc, sim.run()


def decay(res, lam, T):
    """Per-step ratios |e_k+1| / |e_k| while |e| > 1e-6 |e_0|, and the first-order prediction."""
    en = res.error_norm()
    keep = en > 1e-6 * en[0]
    q = en[1:][keep[1:]] / en[:-1][keep[1:]]
    return q, 1 - lam * T


def straightness(res):
    p = res.camera_path
    return res.path_length / np.linalg.norm(p[-1] - p[0])


def figure(out, name, res, sc, title):
    from ..plotting import run_figure
    return run_figure(res, sc.camera, title, out / name).name


