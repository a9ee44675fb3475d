"""``spherevs reproduce``: run every claim group, write ``report.md``, ``claims.json`` and figures.

report.md sets the paper beside us: one table per section, *paper | measured | criterion | verdict*
(with the reason where our number differs from the paper's); claims.json holds the same rows as data
(see :mod:`spherevs.experiments.claims`).
"""
from __future__ import annotations

import json
import pathlib
import time

from ..fileio import write_atomic
from .claims import Claim
from .paper3dof import claims_paracatadioptric, claims_perspective, claims_stability
from .beyond import claims_qp
from .images import claims_images
from .mujoco_loop import claims_mujoco
from .paper6dof import TABLE1_SEEDS, claims_sixdof, claims_table1, table1_note

__all__ = ["Claim", "reproduce", "CLAIM_GROUPS", "QUICK_GROUPS", "LONGEST_FIRST", "format_measured",
           "format_criterion"]


CLAIM_GROUPS = [("perspective", "Section VI-A: perspective camera (Figs 6-10)", claims_perspective),
                ("paracatadioptric", "Sections VI-B and VI-C: paracatadioptric camera (Figs 11-14)",
                 claims_paracatadioptric),
                ("stability", "Section IV: stability analysis (eigenvalues and closed loops)", claims_stability),
                ("table1", "Section VI-D1: Table I, scc versus sn from random starts", claims_table1),
                ("sixdof", "Sections V and VI-D: six DOF, CC target and special sphere (Figs 15-18, V-D)",
                 claims_sixdof),
                ("images", "Images in the loop: rendered images, measurement from pixels (Figs 7-14, 19, 20; "
                 "accuracy)", claims_images),
                ("mujoco", "Images from a renderer the project did not write: MuJoCo (Fig 7, six-DOF CC target "
                 "with sn, the camera flying and on the UR5)", claims_mujoco),
                ("beyond", "Beyond the paper: visibility-constrained QP law (the paper's future work)", claims_qp)]

#: ``reproduce(parallel=True)`` runs the groups in two processes (this one and a spawned worker),
#: each taking the next group of this order when it is free: the longest first (CPU seconds of
#: each group alone, measured on 2026-12-22 on the loaded machine: mujoco 66, images 54, beyond 47,
#: table1 25, perspective 19, the others 5 to 6), so that the two processes finish together
LONGEST_FIRST = ("mujoco", "images", "beyond", "table1", "perspective", "paracatadioptric", "stability", "sixdof")

#: the groups of ``reproduce(quick=True)``: the report machinery on a cheap subset (each group is
#: also cut down: fewer seeds and starts)
QUICK_GROUPS = ("perspective", "stability")


def _cell(text):
    """Text for a Markdown table cell (norms such as |e| would split the row)."""
    return str(text).replace("|", "\\|").replace("\n", " ")


def _fmt(v):
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if v is None:
        return "n/a"
    return str(v)


def format_measured(measured):
    """``measured`` dict as ``name = value; ...``."""
    return "; ".join(f"{k} = {_fmt(v)}" for k, v in measured.items())


def format_criterion(criterion):
    """The criterion's conditions in words (``a in [lo, hi]``, ``a < b``, ``a = v``)."""
    parts = []
    for c in criterion:
        k = c["of"]
        if "low" in c and "high" in c:
            parts.append(f"{k} in [{_fmt(c['low'])}, {_fmt(c['high'])}]")
        elif "low" in c:
            parts.append(f"{k} >= {_fmt(c['low'])}")
        elif "high" in c:
            parts.append(f"{k} <= {_fmt(c['high'])}")
        if "below" in c:
            parts.append(f"{k} < {c['below']}")
        if "above" in c:
            parts.append(f"{k} > {c['above']}")
        if "equals" in c:
            parts.append(f"{k} = {_fmt(c['equals'])}")
        if "in" in c:
            parts.append(f"{k} in {{{', '.join(_fmt(x) for x in c['in'])}}}")
        if "basis" in c:
            parts[-1] += f" ({c['basis']})"
    return "; ".join(parts)


def _row(c):
    fig = f" ([figure]({c.figure_file}))" if c.figure_file else ""
    where = " ".join(x for x in (c.section, c.figure) if x)
    verdict = f"**{c.verdict}**" if c.verdict in ("partly", "not reproduced") else c.verdict
    if c.why:
        verdict += f": {c.why}"
    paper = "(beyond the paper)" if c.paper is None else c.paper
    return (f"| {_cell(where)}: {_cell(c.statement)}{fig} | {_cell(paper)} | {_cell(format_measured(c.measured))} "
            f"| {_cell(format_criterion(c.criterion))} | {_cell(verdict)} |")


def render_report(sections, elapsed, quick=False, notes=None):
    """The text of report.md for ``[(title, [Claim])]``; ``notes`` maps a title to a paragraph shown
    under its heading (e.g. the Table I start distribution)."""
    notes = notes or {}
    claims = [c for _, rows in sections for c in rows]
    counts = {v: sum(c.verdict == v for c in claims) for v in ("reproduced", "partly", "not reproduced",
                                                               "beyond the paper")}
    lines = ["# spherevs: reproduction of Tatsambon Fomena & Chaumette, T-RO 25(4) 2009", "",
             f"{len(claims)} claims{' (quick subset)' if quick else ''}: " + ", ".join(
                 f"{n} {v}" for v, n in counts.items()) + f"; {sum(c.holds for c in claims)} meet their "
             f"criterion ({elapsed:.1f} s). Simulated with the exact analytic image of the sphere, except the "
             "'Images in the loop' rows and the camera views (rendered images measured from pixels). The "
             "paper does not publish its start and goal poses: ours are in `spherevs/experiments/` "
             "(`setups.py`, `paper6dof.py`, `images.py`) and the Table I start distribution is stated in its "
             "section. The criterion of each row is in claims.json as data; a row whose number differs from "
             "the paper's says so (verdict `partly` or `not reproduced`) and why.", ""]
    for title, rows in sections:
        lines += [f"## {title}", ""]
        if title in notes:
            lines += [notes[title], ""]
        lines += ["| claim | paper | measured | criterion | verdict |", "|---|---|---|---|---|"]
        lines += [_row(c) for c in rows]
        lines.append("")
        figs = []
        for c in rows:
            for f in [c.figure_file] + list(c.extra_files):
                if f and f not in figs:
                    figs.append(f)
        lines += [f"![{f}]({f})" for f in figs] + [""]
    return "\n".join(lines)


def _run_group(name, out, quick):
    """``(rows, warnings)`` of the claim group ``name`` (the function a second process runs: the
    warnings it raised travel back as text)."""
    import warnings
    fn = {g[0]: g[2] for g in CLAIM_GROUPS}[name]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rows = fn(out, quick=quick)
    return rows, [(str(w.message), w.category) for w in caught]


def _run_two(order, out, quick, progress, results):
    """Run the groups of ``order`` in this process and in one spawned worker process, into
    ``results`` (name -> rows): each takes the next group of ``order`` when it is free (the
    worker first)."""
    import collections
    import concurrent.futures
    import multiprocessing
    import threading
    import warnings
    titles = {g[0]: g[1] for g in CLAIM_GROUPS}
    fns = {g[0]: g[2] for g in CLAIM_GROUPS}
    here = there = collections.deque(order)
    lock, futures = threading.Lock(), {}
    from .. import jitcache
    from . import warmup
    pool = concurrent.futures.ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                                  initializer=jitcache.notify_compiles,   # the same compile notices there
                                                  initargs=(jitcache.compile_callback(),))

    def feed(_=None):                   # the worker's next group (also its futures' callback)
        with lock:
            if not there:
                return
            name = there.popleft()
            if progress:
                progress(f"{titles[name]} (second process)")
            futures[name] = fut = pool.submit(_run_group, name, out, quick)
        fut.add_done_callback(feed)

    def take():
        with lock:
            return here.popleft() if here else None
    try:
        # each process compiles one kind of kernel first, loaded from numba's cache when they are there:
        # the worker the control kernels, this process the image kernels, which its first group (images,
        # the longest) needs at once (left alone, both processes compiled the image kernels at the start)
        images = {"images", "mujoco"}
        if set(order) - images:
            pool.submit(warmup.warm, "control", qp="beyond" in order)
        feed()
        if images & set(order):
            if progress:
                progress("the image kernels (numba: compiled on first use, then loaded from its cache)")
            warmup.warm("imaging")
        while (name := take()) is not None:
            if progress:
                progress(titles[name])
            results[name] = fns[name](out, quick=quick)
        while True:                     # every group is taken: wait for the worker's
            with lock:
                pending = [f for f in futures.values() if not f.done()]
            if not pending:
                break
            if progress:
                progress("waiting for the second process")
            concurrent.futures.wait(pending)
        for name, fut in futures.items():
            rows, caught = fut.result()
            for message, category in caught:
                warnings.warn(message, category, stacklevel=3)
            results[name] = rows
    finally:
        with lock:
            there.clear()
        pool.shutdown(wait=True, cancel_futures=True)


def reproduce(out_dir="results", progress=None, quick=False, groups=None, parallel=None):
    """Run the claim groups; write ``report.md``, ``claims.json`` and figures into ``out_dir``.

    Parameters
    ----------
    out_dir : path
    progress : callable(str) or None
        Called with the title of each group before it runs.
    quick : bool
        Run only :data:`QUICK_GROUPS`, each cut down (the tests of the report machinery); the
        verdicts of a quick run are not the reproduction's.
    groups : sequence of str, optional
        Names of the groups to run (default: all, or :data:`QUICK_GROUPS` when ``quick``).
    parallel : bool, optional
        Run the groups in two processes, this one and a spawned worker, each taking the next group
        of :data:`LONGEST_FIRST` when it is free; default: when the machine has two cores or more and
        two groups or more are run. The rows, their order and the files written are those of a
        serial run.

    Returns
    -------
    list of Claim
    """
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = [g[0] for g in CLAIM_GROUPS]
    want = list(groups) if groups is not None else (list(QUICK_GROUPS) if quick else names)
    unknown = [g for g in want if g not in names]
    if unknown:
        raise ValueError(f"groups: unknown group {unknown[0]!r} (one of {', '.join(names)})")
    t0 = time.perf_counter()
    results, notes = {}, {}
    if parallel is None:
        import os
        parallel = (os.cpu_count() or 1) >= 2 and len(want) >= 2
    if parallel:
        _run_two([g for g in LONGEST_FIRST if g in want] + [g for g in want if g not in LONGEST_FIRST],
                 out, quick, progress, results)
    else:
        for name, title, fn in CLAIM_GROUPS:
            if name in want:
                if progress:
                    progress(title)
                results[name] = fn(out, quick=quick)
    sections = []
    for name, title, _ in CLAIM_GROUPS:
        if name in results:
            sections.append((title, results[name]))
            if name == "table1":
                notes[title] = table1_note(seeds=2 if quick else len(TABLE1_SEEDS))
    elapsed = time.perf_counter() - t0
    claims = [c for _, rows in sections for c in rows]
    write_atomic(out / "claims.json", json.dumps([c.public() for c in claims], indent=2) + "\n")
    write_atomic(out / "report.md", render_report(sections, elapsed, quick, notes))
    return claims
