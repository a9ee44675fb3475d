"""Campaigns: thousands to millions of closed loops, swept over start poses and parameters.

A campaign file (TOML) holds a scenario, the sweep axes, the start distribution and the chunking::

    [campaign]
    runs = 10000            # closed loops per feature set
    seed = 0
    chunk = 2000            # runs per chunk (memory grows with the chunk, not with runs)
    features = ["s", "sp"]  # optional: several sets on the same draws (default: the scenario's)
    success_ratio = 1e-3    # success: |e_k| <= ratio |e_0| within the iterations, nothing lost
    [scenario]              # a scenario, inline (same tables as a scenario file) or file = "x.toml"
    file = "../fig7.toml"
    [sweep]                 # each axis: a number, {uniform = [a, b]}, {loguniform = [a, b]} or {grid = [...]}
    radius_ratio = {loguniform = [0.1, 10.0]}      # R^ / R
    gain = {grid = [0.1, 0.5, 1.0]}
    "calibration_error.px" = {uniform = [-0.5, 0.5]}   # also py, u0, v0, xi
    noise_px = {uniform = [0.0, 1.0]}              # Gaussian pixel noise on contour and marks
    [start]                 # "scenario" (its start), "box" or "table1" (the Table I cap distribution)
    kind = "box"
    translation = [0.1, 0.1, 0.2]                  # half-widths (m) of a uniform offset of the target
    rotation_deg = 20.0                            # rotation of the camera about a random axis

Grid axes are crossed; run i takes grid point i mod (number of points). Each chunk draws from its own
generator seeded by ``(seed, chunk)``, so a chunk is reproducible alone: a campaign run on a Dask
cluster gives the local result, and ``--resume`` recomputes only the chunks that have no file yet.
Each chunk is written atomically (temporary file, then rename) to ``DIR/chunks/``; at the end
``DIR/runs.csv``, ``DIR/summary.json``, ``DIR/summary.md`` and the robustness plots are written.
"""
from __future__ import annotations

import csv
import dataclasses
import io
import itertools
import json
import math
import os
import pathlib
import warnings

import numpy as np

from .geometry import inv_pose
from .scenario import ScenarioError, read_toml, scenario_from_dict
from .simulation import CONVERGED, STATUSES, RunParams, run_batch
from .starts import draw_starts

__all__ = ["CampaignConfig", "load_campaign", "campaign_from_dict", "run_campaign", "run_chunk",
           "chunk_draws", "read_rows", "AXES", "COLUMNS"]

#: sweepable axes
AXES = ("radius_ratio", "gain", "calibration_error.px", "calibration_error.py", "calibration_error.u0",
        "calibration_error.v0", "calibration_error.xi", "noise_px")
#: per-run output columns (after the swept axes)
COLUMNS = ("run", "chunk", "features", "start_x", "start_y", "start_z", "status", "reason", "success",
           "iterations", "initial_error", "final_error", "path_length_m", "final_position_error_m",
           "final_rotation_error_deg")


@dataclasses.dataclass
class CampaignConfig:
    """A parsed, validated campaign."""

    scenario_dict: dict
    runs: int = 1000
    seed: int = 0
    chunk: int = 2000
    features: tuple = ()
    success_ratio: float = 1e-3
    sweep: dict = dataclasses.field(default_factory=dict)
    start: dict = dataclasses.field(default_factory=lambda: {"kind": "scenario"})

    @property
    def n_chunks(self):
        return math.ceil(self.runs / self.chunk)

    def scenario(self, features):
        d = json.loads(json.dumps(self.scenario_dict))
        d.setdefault("control", {})
        d["control"]["features"] = features
        d["control"]["stop_relative"] = self.success_ratio
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return scenario_from_dict(d)

    def to_dict(self):
        return dataclasses.asdict(self)


def _axis_spec(name, spec):
    if name not in AXES:
        raise ScenarioError(f"sweep.{name}: unknown axis (expected one of {list(AXES)})")
    if isinstance(spec, (int, float)) and not isinstance(spec, bool):
        return {"const": float(spec)}
    if isinstance(spec, dict) and len(spec) == 1:
        (kind, val), = spec.items()
        if kind in ("uniform", "loguniform") and isinstance(val, list) and len(val) == 2:
            a, b = (float(x) for x in val)
            if kind == "loguniform" and not (a > 0 and b > 0):
                raise ScenarioError(f"sweep.{name}: loguniform bounds must be > 0, got {val}")
            return {kind: [a, b]}
        if kind == "grid" and isinstance(val, list) and val:
            return {"grid": [float(x) for x in val]}
    raise ScenarioError(f"sweep.{name}: expected a number, {{uniform = [a, b]}}, {{loguniform = [a, b]}} "
                        f"or {{grid = [...]}}, got {spec!r}")


def campaign_from_dict(d, base_dir="."):
    """Validated :class:`CampaignConfig` from a parsed campaign file."""
    unknown = sorted(set(d) - {"campaign", "scenario", "sweep", "start"})
    if unknown:
        raise ScenarioError(f"[{unknown[0]}]: unknown table")
    camp = dict(d.get("campaign", {}))
    sc = dict(d.get("scenario", {}))
    if "file" in sc:
        path = pathlib.Path(base_dir) / sc.pop("file")
        try:
            sc = {**read_toml(path), **sc}
        except ScenarioError as exc:
            raise ScenarioError(f"scenario.file: {exc}") from None
    if not sc:
        raise ScenarioError("[scenario]: missing (inline tables or file = ...)")
    kw = {}
    for key, kind in (("runs", int), ("seed", int), ("chunk", int)):
        if key in camp:
            v = camp.pop(key)
            if not isinstance(v, int) or isinstance(v, bool) or (key != "seed" and v < 1):
                raise ScenarioError(f"campaign.{key} must be a positive integer, got {v!r}")
            kw[key] = v
    if "success_ratio" in camp:
        v = camp.pop("success_ratio")
        if not isinstance(v, (int, float)) or not 0 < v < 1:
            raise ScenarioError(f"campaign.success_ratio must be in (0, 1), got {v!r}")
        kw["success_ratio"] = float(v)
    if "iterations" in camp:
        sc.setdefault("control", {})["iterations"] = camp.pop("iterations")
    feats = camp.pop("features", None)
    if camp:
        raise ScenarioError(f"campaign.{sorted(camp)[0]}: unknown key")
    if feats is None:
        feats = [sc.get("control", {}).get("features", "s")]
    if isinstance(feats, str):
        feats = [feats]
    kw["features"] = tuple(feats)
    kw["sweep"] = {k: _axis_spec(k, v) for k, v in d.get("sweep", {}).items()}
    start = dict(d.get("start", {"kind": "scenario"}))
    if start.get("kind", "scenario") not in ("scenario", "box", "table1"):
        raise ScenarioError(f"start.kind: expected 'scenario', 'box' or 'table1', got {start.get('kind')!r}")
    start.setdefault("kind", "scenario")
    kw["start"] = start
    cfg = CampaignConfig(sc, **kw)
    for f in cfg.features:                       # validates the scenario for every set
        cfg.scenario(f)
    return cfg


def load_campaign(path):
    """Read and validate a campaign TOML file."""
    return campaign_from_dict(read_toml(path), pathlib.Path(path).parent)


# -- drawing ------------------------------------------------------------------------------------------
def _grid_points(cfg):
    names = [k for k, v in cfg.sweep.items() if "grid" in v]
    return names, list(itertools.product(*(cfg.sweep[k]["grid"] for k in names)))


def _draw_axes(cfg, rng, runs_idx):
    """Values of every swept axis for the runs ``runs_idx`` ``(n,)``: dict name -> ``(n,)``."""
    n = len(runs_idx)
    out = {}
    names, pts = _grid_points(cfg)
    for name, spec in cfg.sweep.items():
        if "const" in spec:
            out[name] = np.full(n, spec["const"])
        elif "uniform" in spec:
            out[name] = rng.uniform(*spec["uniform"], n)
        elif "loguniform" in spec:
            a, b = spec["loguniform"]
            out[name] = np.exp(rng.uniform(math.log(a), math.log(b), n))
    if names:
        g = np.array(pts)[runs_idx % len(pts)]
        for j, name in enumerate(names):
            out[name] = g[:, j]
    return out


# -- running --------------------------------------------------------------------------------------------
def _params(scenario, axes, n, seed):
    R = scenario.target.radius
    c = scenario.control
    hat = scenario.camera
    ce = dict(scenario.calibration_error)
    per = {}
    for f in ("px", "py", "u0", "v0", "xi"):
        e = axes.get(f"calibration_error.{f}")
        base = ce.get(f, 0.0)
        if e is not None or base:
            val = getattr(hat, f, None)
            if val is None:
                raise ScenarioError(f"sweep.calibration_error.{f}: the camera has no {f}")
            err = (e if e is not None else 0.0) + (base if e is None else 0.0)
            per[f] = (val * (1 + np.broadcast_to(err, (n,))))[:, None]
    if "xi" in per:
        per["xi"] = np.minimum(per["xi"], 1.0)
    cam_hat = dataclasses.replace(hat, **per) if per else hat
    Rh = R * axes["radius_ratio"] if "radius_ratio" in axes else np.full(n, float(c.radius_estimate))
    gain = axes["gain"] if "gain" in axes else (c.gain_law if not np.isscalar(c.gain_law)
                                               else np.full(n, float(c.gain_law)))
    noise = axes.get("noise_px")
    return RunParams(np.asarray(Rh, float), gain, cam_hat, noise, seed)


def chunk_draws(cfg, chunk):
    """Run indices, start poses, axis values and noise seed of chunk ``chunk`` (reproducible alone)."""
    rng = np.random.default_rng([cfg.seed, chunk])
    runs = np.arange(chunk * cfg.chunk, min(cfg.runs, (chunk + 1) * cfg.chunk))
    starts = draw_starts(cfg.start, cfg.scenario(cfg.features[0]), rng, len(runs))
    return runs, starts, _draw_axes(cfg, rng, runs), int(rng.integers(2**63))


def run_chunk(cfg, chunk):
    """Run chunk ``chunk`` of a campaign: one row (dict) per run and feature set."""
    runs, starts, axes, noise_seed = chunk_draws(cfg, chunk)
    C0 = inv_pose(starts)[:, :3, 3]
    rows = []
    for feats in cfg.features:
        sc = cfg.scenario(feats)
        b = run_batch(sc, starts, _params(sc, axes, len(runs), noise_seed), record="summary")
        G = sc.goal_cMo
        dpos = np.linalg.norm(b.final_cMo[:, :3, 3] - G[:3, 3], axis=1)
        Rrel = b.final_cMo[:, :3, :3] @ G[:3, :3].T
        drot = np.degrees(np.arccos(np.clip((np.trace(Rrel, axis1=1, axis2=2) - 1) / 2, -1, 1)))
        for j, i in enumerate(runs):
            row = {name: float(axes[name][j]) for name in cfg.sweep}
            row.update(run=int(i), chunk=chunk, features=feats, start_x=C0[j, 0], start_y=C0[j, 1],
                       start_z=C0[j, 2], status=STATUSES[b.status[j]], reason=b.reason[j],
                       success=int(b.status[j] == CONVERGED), iterations=int(b.iterations[j]),
                       initial_error=b.initial_error_norm[j], final_error=b.final_error_norm[j],
                       path_length_m=b.path_length[j], final_position_error_m=dpos[j],
                       final_rotation_error_deg=drot[j])
            rows.append(row)
    return rows


def _columns(cfg):
    return list(cfg.sweep) + list(COLUMNS)


def _write_atomic(path, text):
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    with open(tmp, "w", newline="") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _csv_text(rows, cols):
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{v:.17g}" if isinstance(v, float) else v) for k, v in r.items()})
    return buf.getvalue()


def chunk_path(out, chunk):
    return pathlib.Path(out) / "chunks" / f"chunk_{chunk:06d}.csv"


def run_campaign(cfg, out_dir, resume=False, scheduler=None, workers=None, progress=None):
    """Run a campaign, chunk by chunk; write the results and the summary into ``out_dir``.

    Parameters
    ----------
    cfg : CampaignConfig
    out_dir : path
    resume : bool
        Keep the chunks already written (from an interrupted run of the same campaign).
    scheduler : str, optional
        Address of a Dask scheduler (``tcp://HOST:PORT``).
    workers : int, optional
        Start a local Dask cluster of this many worker processes, bound to 127.0.0.1.
    progress : callable(done, total), optional

    Returns
    -------
    dict
        The summary (also in ``summary.json``).
    """
    out = pathlib.Path(out_dir)
    (out / "chunks").mkdir(parents=True, exist_ok=True)
    stamp = json.dumps(cfg.to_dict(), sort_keys=True)
    cfg_file = out / "campaign.json"
    if resume and cfg_file.exists() and cfg_file.read_text() != stamp:
        raise ScenarioError(f"--resume: {cfg_file} holds a different campaign; use another --out")
    if not resume:
        for p in (out / "chunks").glob("chunk_*.csv"):
            p.unlink()
    _write_atomic(cfg_file, stamp)
    todo = [c for c in range(cfg.n_chunks) if not chunk_path(out, c).exists()]
    done = cfg.n_chunks - len(todo)
    cols = _columns(cfg)
    if progress:
        progress(done, cfg.n_chunks)

    def store(c, rows):
        nonlocal done
        _write_atomic(chunk_path(out, c), _csv_text(rows, cols))
        done += 1
        if progress:
            progress(done, cfg.n_chunks)

    if scheduler or workers:
        _run_dask(cfg, todo, store, scheduler, workers)
    else:
        for c in todo:
            store(c, run_chunk(cfg, c))
    rows = read_rows(out, cfg)
    _write_atomic(out / "runs.csv", _csv_text(rows, cols) if rows else ",".join(cols) + "\n")
    summary = summarise(cfg, rows)
    _write_atomic(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    _write_atomic(out / "summary.md", summary_markdown(summary))
    plot_campaign(cfg, rows, out)
    return summary


def read_rows(out, cfg):
    """The rows of every chunk file of a campaign in ``out``, in run order."""
    rows = []
    for c in range(cfg.n_chunks):
        with open(chunk_path(out, c), newline="") as fh:
            rows += list(csv.DictReader(fh))
    return rows


def _run_dask(cfg, todo, store, scheduler, workers):
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise ScenarioError("--scheduler/--workers need the optional extra: pip install 'spherevs[cluster]'") from None
    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None)
        client = Client(cluster)
    try:
        futs = {client.submit(run_chunk, cfg, c, pure=False): c for c in todo}
        for fut in as_completed(futs):
            store(futs[fut], fut.result())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


# -- summary ---------------------------------------------------------------------------------------------
def _f(rows, key):
    return np.array([float(r[key]) for r in rows])


def summarise(cfg, rows):
    """Success rate, convergence time and path length per feature set, and per bin of each swept axis."""
    out = {"runs": cfg.runs, "seed": cfg.seed, "chunks": cfg.n_chunks, "features": {}}
    for feats in cfg.features:
        rs = [r for r in rows if r["features"] == feats]
        if not rs:
            continue
        ok = _f(rs, "success") > 0
        it = _f(rs, "iterations")
        L = _f(rs, "path_length_m")
        reasons = {}
        for r in rs:
            if not int(r["success"]):
                key = r["reason"].split(" at k=")[0] if r["reason"] else r["status"]
                reasons[key] = reasons.get(key, 0) + 1
        d = {"success_rate": float(ok.mean()), "failures": int((~ok).sum()),
             "mean_iterations_to_converge": float(it[ok].mean()) if ok.any() else None,
             "mean_path_length_m": float(L[ok].mean()) if ok.any() else None,
             "failure_reasons": reasons, "axes": {}}
        for name in cfg.sweep:
            x = _f(rs, name)
            if np.ptp(x) == 0:
                continue
            spec = cfg.sweep[name]
            if "grid" in spec:
                centres = np.array(sorted(set(spec["grid"])))
                which = np.searchsorted(centres, x)
                labels = centres
            else:
                edges = (np.geomspace if "loguniform" in spec else np.linspace)(x.min(), x.max(), 11)
                which = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, 9)
                labels = 0.5 * (edges[1:] + edges[:-1])
            bins = []
            for b, lab in enumerate(labels):
                m = which == b
                if m.any():
                    bins.append({"value": float(lab), "runs": int(m.sum()),
                                 "success_rate": float(ok[m].mean()),
                                 "mean_iterations": float(it[m & ok].mean()) if (m & ok).any() else None})
            d["axes"][name] = bins
        out["features"][feats] = d
    return out


def summary_markdown(summary):
    lines = [f"# Campaign: {summary['runs']} runs, seed {summary['seed']}", "",
             "| features | success rate | failures | mean iterations | mean path (m) | failure reasons |",
             "|---|---|---|---|---|---|"]
    for f, d in summary["features"].items():
        it = "-" if d["mean_iterations_to_converge"] is None else f"{d['mean_iterations_to_converge']:.1f}"
        L = "-" if d["mean_path_length_m"] is None else f"{d['mean_path_length_m']:.3f}"
        why = ", ".join(f"{k}: {v}" for k, v in d["failure_reasons"].items()) or "-"
        lines.append(f"| {f} | {d['success_rate']:.3f} | {d['failures']} | {it} | {L} | {why} |")
    for f, d in summary["features"].items():
        for name, bins in d["axes"].items():
            lines += ["", f"## {f}: {name}", "", "| value | runs | success rate | mean iterations |",
                      "|---|---|---|---|"]
            for b in bins:
                mi = "-" if b["mean_iterations"] is None else f"{b['mean_iterations']:.1f}"
                lines.append(f"| {b['value']:.4g} | {b['runs']} | {b['success_rate']:.3f} | {mi} |")
    return "\n".join(lines) + "\n"


def plot_campaign(cfg, rows, out):
    """Robustness maps: success rate and convergence time over each swept axis, the 2-D map of the
    first two axes, and the convergence domain over start positions."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    summary = summarise(cfg, rows)
    for feats, d in summary["features"].items():
        for name, bins in d["axes"].items():
            fig, ax = plt.subplots(figsize=(5, 3.4))
            xs = [b["value"] for b in bins]
            ax.plot(xs, [b["success_rate"] for b in bins], "o-", label="success rate")
            ax.set_xlabel(name)
            ax.set_ylabel("success rate")
            ax.set_ylim(-0.05, 1.05)
            if "loguniform" in cfg.sweep[name]:
                ax.set_xscale("log")
            ax2 = ax.twinx()
            ax2.plot(xs, [b["mean_iterations"] if b["mean_iterations"] is not None else np.nan for b in bins],
                     "s--", c="tab:orange", label="iterations to converge")
            ax2.set_ylabel("iterations to converge")
            ax.set_title(f"{feats}: robustness over {name}")
            fig.tight_layout()
            fig.savefig(out / f"robustness_{feats}_{name.replace('.', '_')}.png", dpi=90)
            plt.close(fig)
        rs = [r for r in rows if r["features"] == feats]
        ok = _f(rs, "success") > 0
        swept = [n for n in cfg.sweep if np.ptp(_f(rs, n)) > 0]
        if len(swept) >= 2:
            fig, ax = plt.subplots(figsize=(5, 4))
            x, y = _f(rs, swept[0]), _f(rs, swept[1])
            ax.scatter(x[ok], y[ok], s=6, c="tab:blue", label="converged")
            ax.scatter(x[~ok], y[~ok], s=6, c="tab:red", label="failed")
            ax.set_xlabel(swept[0])
            ax.set_ylabel(swept[1])
            ax.legend(fontsize=7)
            ax.set_title(f"{feats}: robustness map")
            fig.tight_layout()
            fig.savefig(out / f"robustness_map_{feats}.png", dpi=90)
            plt.close(fig)
        P = np.stack([_f(rs, "start_x"), _f(rs, "start_y"), _f(rs, "start_z")], 1)
        if np.ptp(P, axis=0).max() > 0:
            fig = plt.figure(figsize=(5, 4.5))
            ax = fig.add_subplot(111, projection="3d")
            ax.scatter(*P[ok].T, s=5, c="tab:blue", label="converged")
            ax.scatter(*P[~ok].T, s=5, c="tab:red", label="failed")
            ax.scatter(0, 0, 0, c="gray", s=40)
            ax.set_xlabel("x (m)")
            ax.set_ylabel("y (m)")
            ax.set_zlabel("z (m)")
            ax.legend(fontsize=7)
            ax.set_title(f"{feats}: convergence domain (start camera positions)")
            fig.tight_layout()
            fig.savefig(out / f"domain_{feats}.png", dpi=90)
            plt.close(fig)
