"""``spherevs reproduce``: run every claim group, write ``report.md``, ``claims.json`` and figures."""
from __future__ import annotations

import json
import pathlib
import time

from .claims import Claim
from .paper3dof import claims_paracatadioptric, claims_perspective, claims_stability
from .beyond import claims_qp
from .images import claims_images
from .paper6dof import claims_sixdof

__all__ = ["Claim", "reproduce", "CLAIM_GROUPS"]


CLAIM_GROUPS = [("Section VI-A: perspective camera (Figs 7-10)", claims_perspective),
                ("Sections VI-B and VI-C: paracatadioptric camera (Figs 12-14)", claims_paracatadioptric),
                ("Section IV: stability analysis", claims_stability),
                ("Sections V and VI-D: six DOF, CC target and special sphere (Table I, Figs 16-18)",
                 claims_sixdof),
                ("Images in the loop: rendered images, measurement from pixels (Figs 7-14, 19, 20; accuracy)",
                 claims_images),
                ("Beyond the paper: visibility-constrained QP law (the paper's future work)", claims_qp)]


def _cell(text):
    """Text for a Markdown table cell (norms such as |e| would split the row)."""
    return text.replace("|", "\\|")


def reproduce(out_dir="results", progress=None):
    """Run every claim group; write ``report.md``, ``claims.json`` and figures into ``out_dir``.

    Parameters
    ----------
    out_dir : path
    progress : callable(str) or None
        Called with the name of each group before it runs.

    Returns
    -------
    list of Claim
    """
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    sections = []
    for title, fn in CLAIM_GROUPS:
        if progress:
            progress(title)
        sections.append((title, fn(out)))
    elapsed = time.perf_counter() - t0
    claims = [c for _, rows in sections for c in rows]
    (out / "claims.json").write_text(json.dumps([c.public() for c in claims], indent=2) + "\n")
    lines = ["# spherevs: reproduction of Tatsambon Fomena & Chaumette, T-RO 25(4) 2009", "",
             f"{sum(c.holds for c in claims)} of {len(claims)} claims hold "
             f"({elapsed:.1f} s). Simulated with the exact analytic image of the sphere, except the "
             "'Images in the loop' rows (rendered images measured from pixels); the set-ups (poses, "
             "cameras) are in `spherevs/experiments/`.", ""]
    for title, rows in sections:
        lines += [f"## {title}", "", "| paper claim | measured | holds? |", "|---|---|---|"]
        for c in rows:
            fig = f" ([figure]({c.figure}))" if c.figure else ""
            lines.append(f"| {_cell(c.claim)}{fig} | {_cell(c.measured)} | {'yes' if c.holds else '**no**'} |")
        lines.append("")
        figs = sorted({c.figure for c in rows if c.figure})
        lines += [f"![{f}]({f})" for f in figs] + [""]
    (out / "report.md").write_text("\n".join(lines))
    return claims
