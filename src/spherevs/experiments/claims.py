"""What a reproduced claim is (data, checked by a criterion), and the helpers that measure runs for it.

A claim is one of the paper's statements set beside our measurement:

* ``paper``: the paper's own number or statement (``None`` only for rows beyond the paper);
* ``measured``: a flat dict ``name -> number | bool | str | list``; units are in the names
  (``_m``, ``_deg``, ``_s``, ``_px``, ``iterations`` ...);
* ``criterion``: the test applied, as data: a list of conditions on ``measured`` (see
  :func:`evaluate`), so that ``holds`` can be re-computed by a program from claims.json;
* ``verdict``: ``reproduced`` | ``partly`` | ``not reproduced`` | ``beyond the paper``, with ``why``
  where our number differs from the paper's.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass, field

import numpy as np

from ..scenario import scenario_from_dict
from ..simulation import Simulation

__all__ = ["Claim", "claim", "evaluate", "VERDICTS", "run", "decay", "straightness", "figure",
           "binomial_interval", "num"]

VERDICTS = ("reproduced", "partly", "not reproduced", "beyond the paper")


def evaluate(criterion, measured):
    """Whether every condition of ``criterion`` holds for ``measured``.

    Each condition is a dict with ``"of"`` (a key of ``measured``) and one or more of:
    ``"low"`` / ``"high"`` (inclusive bounds on a number), ``"below"`` / ``"above"`` (strictly less /
    greater than another measured key), ``"equals"`` (a value), ``"in"`` (a list of values).
    A missing or non-finite number fails its bounds.
    """
    ok = True
    for c in criterion:
        x = measured.get(c["of"])
        if "equals" in c:
            ok &= x == c["equals"]
        if "in" in c:
            ok &= x in c["in"]
        for key, cmp in (("low", lambda a, b: a >= b), ("high", lambda a, b: a <= b),
                         ("below", lambda a, b: a < b), ("above", lambda a, b: a > b)):
            if key not in c:
                continue
            ref = measured.get(c[key]) if key in ("below", "above") else c[key]
            if not _finite(x) or not _finite(ref):
                ok = False
            else:
                ok &= bool(cmp(float(x), float(ref)))
    return bool(ok)


def _finite(x):
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool) \
        and math.isfinite(float(x))


def num(x, digits=4):
    """A JSON-ready number: ints stay ints, floats rounded to ``digits`` significant digits, None kept."""
    if x is None:
        return None
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    x = float(x)
    if not math.isfinite(x):
        return None
    return float(f"{x:.{digits}g}")


def _jsonable(v):
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_jsonable(x) for x in list(v)]
    if isinstance(v, (float, int, np.floating, np.integer, np.bool_)) and not isinstance(v, bool):
        return num(v, 6)
    return v


@dataclass
class Claim:
    """One row of the report: the paper's statement and number, our measurement, the test, the verdict."""

    id: str
    section: str
    figure: str | None
    statement: str
    paper: object
    measured: dict
    criterion: list
    verdict: str
    holds: bool
    why: str | None = None
    figure_file: str | None = None
    extra_files: list = field(default_factory=list)

    def public(self):
        d = asdict(self)
        d["measured"] = _jsonable(self.measured)
        d["criterion"] = _jsonable(self.criterion)
        d["holds"] = bool(self.holds)
        return d


def claim(id, section, figure, statement, paper, measured, criterion, *, verdict=None, why=None,
          figure_file=None, extra_files=(), partly_if_fails=True):
    """Build a :class:`Claim`; ``holds`` is :func:`evaluate` of the criterion.

    Without an explicit ``verdict``: ``beyond the paper`` when ``paper`` is None, else ``reproduced``
    when it holds and ``partly`` (or ``not reproduced`` with ``partly_if_fails=False``) when not.
    """
    measured = _jsonable(dict(measured))
    holds = evaluate(criterion, measured)
    if verdict is None:
        if paper is None:
            verdict = "beyond the paper"
        elif holds:
            verdict = "reproduced"
        else:
            verdict = "partly" if partly_if_fails else "not reproduced"
    assert verdict in VERDICTS, verdict
    if verdict != "reproduced" and verdict != "beyond the paper" and not why:
        why = "the criterion does not hold (see measured)"
    return Claim(id, section, figure, statement, paper, measured, list(criterion), verdict, holds, why,
                 figure_file, list(extra_files))


def binomial_interval(k, n, z=1.96):
    """Wilson 95% interval of a proportion ``k / n`` (as counts out of ``n``)."""
    if n == 0:
        return (0.0, float(n))
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, min(float(k), (c - h) * n)), min(float(n), max(float(k), (c + h) * n)))   # rounding at k = 0, n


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
    from ..fileio import atomic_path
    with atomic_path(out / name, suffix=".png") as tmp:
        run_figure(res, sc.camera, title, tmp)
    return name
