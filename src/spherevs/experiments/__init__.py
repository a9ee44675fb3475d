"""Reproduction of the paper's results: each claim is run, measured and judged.

``reproduce(out_dir)`` writes ``report.md`` (per section a table *paper | measured | criterion |
verdict*), ``claims.json`` (the same rows as data: ``id``, ``section``, ``figure``, ``statement``,
``paper``, ``measured``, ``criterion``, ``verdict``, ``holds``, ``why``, ``figure_file``) and the
figures; ``reproduce(out_dir, quick=True)`` runs a cut-down subset (the tests of the machinery).
"""
from .claims import Claim, evaluate
from .report import reproduce

__all__ = ["Claim", "evaluate", "reproduce"]
