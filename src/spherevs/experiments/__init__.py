"""Reproduction of the paper's results: each claim is run, measured and judged.

``reproduce(out_dir)`` writes ``report.md`` (table: paper claim | measured | holds?), ``claims.json``
(a list of ``{"id", "claim", "measured", "holds"}``) and the figures.
"""
from .report import Claim, reproduce

__all__ = ["Claim", "reproduce"]
