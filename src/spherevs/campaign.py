"""Campaigns: thousands to millions of closed loops, swept over start poses and parameters.

A campaign file (TOML) holds a scenario, the sweep axes, the start distribution and the chunking::

    [campaign]
    runs = 10000            # closed loops per feature set
    seed = 0                # >= 0
    chunk = 2000            # runs per chunk (memory grows with the chunk, not with runs)
    features = ["s", "sp"]  # optional: several sets on the same draws (default: the scenario's)
    success_ratio = 1e-3    # success: |e_k| <= ratio |e_0| within the iterations, nothing lost
    [scenario]              # a scenario, inline (same tables as a scenario file) or file = "x.toml"
    file = "../fig7.toml"
    [sweep]                 # each axis: a number, {uniform = [a, b]}, {loguniform = [a, b]} or {grid = [...]}
    radius_ratio = {loguniform = [0.1, 10.0]}      # R^ / R
    gain = {grid = [0.1, 0.5, 1.0]}
    "calibration_error.px" = {uniform = [-0.5, 0.5]}   # also py, u0, v0, xi (xi: unified camera only)
    noise_px = {uniform = [0.0, 1.0]}              # Gaussian pixel noise on contour and marks
    [start]                 # "scenario" (its start), "box" or "table1" (the Table I cap distribution)
    kind = "box"
    translation = [0.1, 0.1, 0.2]                  # half-widths (m) of a uniform offset of the target
    rotation_deg = 20.0                            # rotation of the camera about a random axis

Every value is checked when the file is read: a swept axis obeys the rule of the scenario field it
sets (``radius_ratio`` gives ``control.radius_estimate``, ``gain`` gives ``control.gain``, a
``calibration_error.*`` axis gives that key of ``[calibration_error]``): its bounds or grid points are
tried on the scenario itself, so what a scenario file refuses, a sweep refuses too.

Grid axes are crossed; run i takes grid point i mod (number of points), the last axis varying fastest.
Each chunk draws from its own generator seeded by ``(seed, chunk)``, so a chunk is reproducible alone:
a campaign run on a Dask cluster or on local worker processes gives the local result.

Results. Each chunk is written atomically to ``DIR/chunks/chunk_NNNNNN.csv``; its last line is a
trailer ``#spherevs-chunk {...}`` recording its chunk index, row count, the SHA-256 of the CSV text
above it and the campaign's fingerprint (SHA-256 of the normalised configuration). ``--resume`` keeps a
chunk only if all four match (a truncated, emptied, edited, duplicated-line or foreign chunk is
recomputed, and reported); it refuses (exit 2) a campaign whose configuration differs from the one in
``DIR/campaign.json``. ``DIR/runs.csv`` (and ``DIR/runs.parquet`` when pyarrow is installed),
``DIR/summary.json``, ``DIR/summary.md`` and the robustness plots are written at the end, atomically,
from the chunks once every one is validated. A lock file ``DIR/.campaign.lock`` (``flock``, holding
the PID) keeps a second campaign out of the same folder; the lock of a dead process is taken over.
"""
from __future__ import annotations

import collections
import concurrent.futures
import contextlib
import csv
import dataclasses
import errno
import fcntl
import hashlib
import io
import json
import math
import os
import pathlib
import re
import tomllib
import warnings

import numpy as np

from .fileio import FileError, atomic_path, json_safe, read_bytes, read_text, savefig_atomic, write_atomic
from .geometry import inv_pose
from .scenario import ScenarioError, scenario_from_dict
from .simulation import CONVERGED, STATUSES, RunParams, run_batch
from .starts import BOX_START, TABLE1_START, draw_starts

__all__ = ["CampaignConfig", "load_campaign", "campaign_from_dict", "run_campaign", "run_chunk",
           "chunk_draws", "read_rows", "summarise", "load", "campaign_figures", "plot_campaign", "fingerprint", "AXES", "COLUMNS",
           "chunk_columns",
           "MAX_ROWS", "MAX_CHUNKS", "MAX_CHUNK", "CampaignSummary"]

#: sweepable axes
AXES = ("radius_ratio", "gain", "calibration_error.px", "calibration_error.py", "calibration_error.u0",
        "calibration_error.v0", "calibration_error.xi", "noise_px")
#: per-run output columns (after the swept axes)
COLUMNS = ("run", "chunk", "features", "start_x", "start_y", "start_z", "status", "reason", "success",
           "iterations", "initial_error", "final_error", "path_length_m", "final_position_error_m",
           "final_rotation_error_deg")
#: Most rows (runs x feature sets) a campaign holds: runs.csv and the summary are built from them.
MAX_ROWS = 10_000_000
#: Most chunks (chunk files) of a campaign.
MAX_CHUNKS = 100_000
#: Most runs of one chunk (a chunk's memory grows with it).
MAX_CHUNK = 100_000
#: Most points drawn in a scatter plot (the first runs).
MAX_PLOTTED = 20_000
#: Version of the chunk file format (part of the fingerprint).
CHUNK_FORMAT = 1
TRAILER = "#spherevs-chunk "
LOCK_NAME = ".campaign.lock"


@dataclasses.dataclass
class CampaignConfig:
    """A parsed campaign; :meth:`validate` checks it (``campaign_from_dict`` does)."""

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
        return -(-self.runs // self.chunk)

    def scenario(self, features, **override):
        """The scenario of feature set ``features``; ``override`` maps dotted scenario fields
        (``"control.gain"``) to values."""
        d = json.loads(json.dumps(self.scenario_dict))
        d.setdefault("control", {})
        d["control"]["features"] = features
        d["control"]["stop_relative"] = self.success_ratio
        for key, val in override.items():
            sec, name = key.split(".")
            d.setdefault(sec, {})[name] = val
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return scenario_from_dict(d)

    def to_dict(self):
        d = dataclasses.asdict(self)
        d["features"] = list(d["features"])
        return d

    def validate(self):
        """Check every value (raise :class:`ScenarioError` naming the field); returns ``self``."""
        _check_counts(self)
        if not self.features:
            raise ScenarioError("campaign.features: empty (give a feature-set name or a list of names)")
        for f in self.features:                       # validates the scenario for every set
            try:
                self.scenario(f)
            except ScenarioError as exc:
                if "features" in str(exc).split(":")[0]:
                    raise ScenarioError(f"campaign.features: {f!r}: {exc}") from None
                raise ScenarioError(f"scenario: {exc}") from None
        _check_start(self.start)
        for name, spec in self.sweep.items():
            _check_axis_rule(self, name, spec)
        return self


# -- validation -----------------------------------------------------------------------------------------
def _is_num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _finite(v, where):
    if not _is_num(v) or not math.isfinite(v):
        raise ScenarioError(f"{where} must be a finite number, got {v!r}")
    return float(v)


def _int(v, where, low):
    if not isinstance(v, int) or isinstance(v, bool):
        raise ScenarioError(f"{where} must be an integer, got {v!r}")
    if v < low:
        raise ScenarioError(f"{where} must be >= {low}, got {v!r}")
    return v


def _check_counts(cfg):
    _int(cfg.runs, "campaign.runs", 1)
    _int(cfg.seed, "campaign.seed", 0)
    if cfg.seed >= 2 ** 64:
        raise ScenarioError(f"campaign.seed must be < 2**64, got {cfg.seed}")
    _int(cfg.chunk, "campaign.chunk", 1)
    if cfg.chunk > MAX_CHUNK:
        raise ScenarioError(f"campaign.chunk = {cfg.chunk} is more than {MAX_CHUNK} runs per chunk "
                            "(a chunk's memory grows with it)")
    rows = cfg.runs * max(1, len(cfg.features))
    if rows > MAX_ROWS:
        raise ScenarioError(f"campaign.runs = {cfg.runs} x {max(1, len(cfg.features))} feature set(s) is "
                            f"{rows:.3g} rows, more than the {MAX_ROWS} a campaign holds (runs.csv and its "
                            "summary); split it into campaigns with different seeds")
    if cfg.n_chunks > MAX_CHUNKS:
        raise ScenarioError(f"campaign.runs = {cfg.runs} in chunks of {cfg.chunk} makes {cfg.n_chunks} chunk "
                            f"files, more than {MAX_CHUNKS}; raise campaign.chunk")
    if not _is_num(cfg.success_ratio) or not 0 < cfg.success_ratio < 1:
        raise ScenarioError(f"campaign.success_ratio must be in (0, 1), got {cfg.success_ratio!r}")


_START_KEYS = {"scenario": set(), "box": set(BOX_START), "table1": set(TABLE1_START)}


def _check_start(start):
    if not isinstance(start, dict):
        raise ScenarioError(f"[start] must be a table, got {start!r}")
    kind = start.get("kind", "scenario")
    if kind not in _START_KEYS:
        raise ScenarioError(f"start.kind: expected 'scenario', 'box' or 'table1', got {kind!r}")
    unknown = sorted(set(start) - _START_KEYS[kind] - {"kind"})
    if unknown:
        raise ScenarioError(f"start.{unknown[0]}: unknown key for kind {kind!r} "
                            f"(expected {sorted(_START_KEYS[kind])})")
    if kind == "box":
        t = start.get("translation", BOX_START["translation"])
        if not isinstance(t, list) or len(t) != 3:
            raise ScenarioError(f"start.translation must be 3 half-widths [x, y, z] (m), got {t!r}")
        for v in t:
            if _finite(v, "start.translation") < 0:
                raise ScenarioError(f"start.translation must be >= 0, got {t!r}")
        r = _finite(start.get("rotation_deg", 0.0), "start.rotation_deg")
        if not 0 <= r <= 180:
            raise ScenarioError(f"start.rotation_deg must be in [0, 180], got {r!r}")
    elif kind == "table1":
        p = {k: _finite(start.get(k, v), f"start.{k}") for k, v in TABLE1_START.items()}
        if not 0 < p["distance_min"] <= p["distance_max"]:
            raise ScenarioError(f"start.distance_min, distance_max: need 0 < distance_min <= distance_max, "
                                f"got {p['distance_min']!r}, {p['distance_max']!r}")
        if not 0 < p["cap_half_angle_deg"] <= 180:
            raise ScenarioError(f"start.cap_half_angle_deg must be in (0, 180], got {p['cap_half_angle_deg']!r}")
        if not 0 <= p["roll_deg"] <= 180:
            raise ScenarioError(f"start.roll_deg must be in [0, 180], got {p['roll_deg']!r}")


def _axis_spec(name, spec):
    """Parse one ``[sweep]`` entry (types and shape); the scenario rule is checked by
    :func:`_check_axis_rule`."""
    if name not in AXES:
        raise ScenarioError(f"sweep.{name}: unknown axis (expected one of {list(AXES)})")
    if _is_num(spec):
        return {"const": _finite(spec, f"sweep.{name}")}
    if isinstance(spec, dict) and len(spec) == 1:
        (kind, val), = spec.items()
        if kind in ("uniform", "loguniform"):
            if not (isinstance(val, list) and len(val) == 2 and all(_is_num(x) and math.isfinite(x) for x in val)):
                raise ScenarioError(f"sweep.{name}: {kind} bounds must be two finite numbers [low, high], "
                                    f"got {val!r}")
            a, b = (float(x) for x in val)
            if a > b:
                raise ScenarioError(f"sweep.{name}: {kind} bounds must be [low, high] with low <= high, got {val!r}")
            if kind == "loguniform" and not a > 0:
                raise ScenarioError(f"sweep.{name}: loguniform bounds must be > 0, got {val!r}")
            return {kind: [a, b]}
        if kind == "grid":
            if not isinstance(val, list) or not val:
                raise ScenarioError(f"sweep.{name}: grid must be a non-empty list of numbers, got {val!r}")
            bad = [x for x in val if not (_is_num(x) and math.isfinite(x))]
            if bad:
                raise ScenarioError(f"sweep.{name}: grid values must be finite numbers, got {bad[0]!r}")
            return {"grid": [float(x) for x in val]}
    raise ScenarioError(f"sweep.{name}: expected a number, {{uniform = [a, b]}}, {{loguniform = [a, b]}} "
                        f"or {{grid = [...]}}, got {spec!r}")


def _axis_values(spec):
    """The values an axis takes at its extremes: the constant, the two bounds, or the grid's
    smallest and largest points."""
    if "const" in spec:
        return [spec["const"]]
    v = spec.get("uniform") or spec.get("loguniform") or spec["grid"]
    return sorted({min(v), max(v)})


def _check_axis_rule(cfg, name, spec):
    """A swept value obeys the rule of the scenario field it sets: each extreme of the axis is set in
    the scenario, which is then validated as a scenario file would be (the fields' rules are
    intervals, so the extremes decide)."""
    R = cfg.scenario(cfg.features[0]).target.radius
    for val in _axis_values(spec):
        if name == "noise_px":
            if val < 0:
                raise ScenarioError(f"sweep.noise_px: a pixel noise must be >= 0, got {val!r}")
            continue
        if name == "radius_ratio":
            if not val > 0:
                raise ScenarioError(f"sweep.radius_ratio: R^ / R must be > 0, got {val!r}")
            override = {"control.radius_estimate": val * R}
        elif name == "gain":
            override = {"control.gain": val}
        else:
            override = {name: val}
        for f in cfg.features:
            try:
                cfg.scenario(f, **override)
            except ScenarioError as exc:
                raise ScenarioError(f"sweep.{name} = {val!r}: {exc}") from None


def _table(d, key):
    v = d.get(key, {})
    if not isinstance(v, dict):
        raise ScenarioError(f"[{key}] must be a table, got {v!r}")
    return dict(v)


def campaign_from_dict(d, base_dir="."):
    """Validated :class:`CampaignConfig` from a parsed campaign file (:class:`ScenarioError` naming
    the field otherwise)."""
    if not isinstance(d, dict):
        raise ScenarioError(f"campaign file: expected tables, got {type(d).__name__}")
    unknown = sorted(set(d) - {"campaign", "scenario", "sweep", "start"})
    if unknown:
        raise ScenarioError(f"[{unknown[0]}]: unknown table")
    for key in ("campaign", "scenario", "sweep", "start"):
        _table(d, key)
    camp = _table(d, "campaign")
    sc = _table(d, "scenario")
    if "file" in sc:
        f = sc.pop("file")
        if not isinstance(f, str) or not f:
            raise ScenarioError(f"scenario.file must be a file name (a string), got {f!r}")
        path = pathlib.Path(base_dir) / f
        try:
            sc = {**_read_toml(path, "scenario file"), **sc}
        except ScenarioError as exc:
            raise ScenarioError(f"scenario.file: {exc}") from None
    if not sc:
        raise ScenarioError("[scenario]: missing (inline tables or file = ...)")
    kw = {}
    for key in ("runs", "seed", "chunk"):
        if key in camp:
            kw[key] = camp.pop(key)
    if "success_ratio" in camp:
        kw["success_ratio"] = camp.pop("success_ratio")
    if "iterations" in camp:
        ctl = sc.get("control", {})
        if not isinstance(ctl, dict):
            raise ScenarioError(f"scenario.control must be a table, got {ctl!r}")
        sc["control"] = {**ctl, "iterations": camp.pop("iterations")}
    feats = camp.pop("features", None)
    if camp:
        raise ScenarioError(f"campaign.{sorted(camp)[0]}: unknown key")
    if feats is None:
        ctl = sc.get("control", {})
        feats = [ctl.get("features", "s") if isinstance(ctl, dict) else "s"]
    if isinstance(feats, str):
        feats = [feats]
    if not isinstance(feats, list) or not feats or not all(isinstance(f, str) for f in feats):
        raise ScenarioError(f"campaign.features must be a feature-set name or a non-empty list of names, "
                            f"got {feats!r}")
    if len(set(feats)) != len(feats):
        raise ScenarioError(f"campaign.features: a set is listed twice in {feats!r}")
    kw["features"] = tuple(feats)
    kw["sweep"] = {k: _axis_spec(k, v) for k, v in _table(d, "sweep").items()}
    start = _table(d, "start") if "start" in d else {"kind": "scenario"}
    start.setdefault("kind", "scenario")
    kw["start"] = start
    for key, low in (("runs", 1), ("seed", 0), ("chunk", 1)):      # types first: a float runs = 1e12
        if key in kw:
            _int(kw[key], f"campaign.{key}", low)
    return CampaignConfig(sc, **kw).validate()


def _read_toml(path, what):
    """A TOML file as a dict, read within :data:`spherevs.fileio.MAX_INPUT_BYTES` (a regular, UTF-8
    file); :class:`ScenarioError` naming the file otherwise."""
    try:
        return tomllib.loads(read_text(path, what=what))
    except FileError as exc:
        raise ScenarioError(str(exc)) from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: invalid TOML ({exc})") from None
    except RecursionError:
        raise ScenarioError(f"{path}: invalid TOML (nested too deeply)") from None


def load_campaign(path):
    """Read and validate a campaign TOML file; :class:`ScenarioError` naming the file and the field."""
    d = _read_toml(path, "campaign file")
    try:
        return campaign_from_dict(d, pathlib.Path(path).parent)
    except ScenarioError as exc:
        raise ScenarioError(f"{path}: {exc}") from None
    except RecursionError:
        raise ScenarioError(f"{path}: nested too deeply") from None


def fingerprint(cfg):
    """SHA-256 (hex) of the normalised campaign configuration: what makes two campaigns the same."""
    text = json.dumps({"format": CHUNK_FORMAT, **cfg.to_dict()}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


# -- drawing ------------------------------------------------------------------------------------------
def _grid_values(cfg, runs_idx):
    """Grid axes' values of runs ``runs_idx``: point ``i mod P`` of the crossed grids (the order of
    ``itertools.product``: last axis fastest), computed by mixed-radix digits, without listing them."""
    names = [k for k, v in cfg.sweep.items() if "grid" in v]
    p = np.asarray(runs_idx, np.int64) % math.prod(len(cfg.sweep[k]["grid"]) for k in names) if names else None
    out = {}
    for name in reversed(names):
        g = np.asarray(cfg.sweep[name]["grid"])
        out[name] = g[p % len(g)]
        p = p // len(g)
    return out


def _draw_axes(cfg, rng, runs_idx):
    """Values of every swept axis for the runs ``runs_idx`` ``(n,)``: dict name -> ``(n,)``."""
    n = len(runs_idx)
    out = {}
    for name, spec in cfg.sweep.items():
        if "const" in spec:
            out[name] = np.full(n, spec["const"])
        elif "uniform" in spec:
            out[name] = rng.uniform(*spec["uniform"], n)
        elif "loguniform" in spec:
            a, b = spec["loguniform"]
            out[name] = np.exp(rng.uniform(math.log(a), math.log(b), n))
    out.update(_grid_values(cfg, runs_idx))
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


def chunk_runs(cfg, chunk):
    """Run indices ``(n,)`` of chunk ``chunk``."""
    return np.arange(chunk * cfg.chunk, min(cfg.runs, (chunk + 1) * cfg.chunk))


def chunk_draws(cfg, chunk):
    """Run indices, start poses, axis values and noise seed of chunk ``chunk`` (reproducible alone:
    its generator is seeded by ``(seed, chunk)``)."""
    rng = np.random.default_rng([cfg.seed, chunk])
    runs = chunk_runs(cfg, chunk)
    starts = draw_starts(cfg.start, cfg.scenario(cfg.features[0]), rng, len(runs))
    return runs, starts, _draw_axes(cfg, rng, runs), int(rng.integers(2**63))


def chunk_columns(cfg, chunk):
    """Run chunk ``chunk`` of a campaign: its columns (``_columns(cfg)`` order), one entry per run and
    feature set, as Python lists (floats, ints, strings)."""
    runs, starts, axes, noise_seed = chunk_draws(cfg, chunk)
    C0 = inv_pose(starts)[:, :3, 3]
    parts = {k: [] for k in _columns(cfg)}
    n = len(runs)
    for feats in cfg.features:
        sc = cfg.scenario(feats)
        b = run_batch(sc, starts, _params(sc, axes, n, noise_seed), record="summary")
        G = sc.goal_cMo
        dpos = np.linalg.norm(b.final_cMo[:, :3, 3] - G[:3, 3], axis=1)
        Rrel = b.final_cMo[:, :3, :3] @ G[:3, :3].T
        drot = np.degrees(np.arccos(np.clip((np.trace(Rrel, axis1=1, axis2=2) - 1) / 2, -1, 1)))
        col = {name: np.asarray(axes[name], float) for name in cfg.sweep}
        col.update(run=runs.astype(int), chunk=np.full(n, chunk), features=[feats] * n, start_x=C0[:, 0],
                   start_y=C0[:, 1], start_z=C0[:, 2], status=[STATUSES[k] for k in b.status],
                   reason=list(b.reason), success=(b.status == CONVERGED).astype(int),
                   iterations=np.asarray(b.iterations, int), initial_error=b.initial_error_norm,
                   final_error=b.final_error_norm, path_length_m=b.path_length,
                   final_position_error_m=dpos, final_rotation_error_deg=drot)
        for k, v in col.items():
            parts[k] += v.tolist() if isinstance(v, np.ndarray) else v
    return parts


def run_chunk(cfg, chunk):
    """Run chunk ``chunk`` of a campaign: one row (dict) per run and feature set."""
    cols = chunk_columns(cfg, chunk)
    names = list(cols)
    return [dict(zip(names, vals)) for vals in zip(*cols.values())]


def _columns(cfg):
    return list(cfg.sweep) + list(COLUMNS)


def _csv_text(columns, cols):
    """CSV text (header, then one line per entry) of ``columns`` (name -> list), floats written
    with ``repr`` (the shortest text that reads back to the same double)."""
    text = [list(map(repr, v)) if v and isinstance(v[0], float) else list(map(str, v))
            for v in (columns[c] for c in cols)]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    w.writerows(zip(*text))
    return buf.getvalue()


def chunk_path(out, chunk):
    return pathlib.Path(out) / "chunks" / f"chunk_{chunk:06d}.csv"


def chunk_text(cfg, chunk, columns, fp=None):
    """The text of a chunk file: the CSV of ``columns`` (:func:`chunk_columns`), then the trailer line
    (chunk, rows, SHA-256 of the CSV text, campaign fingerprint)."""
    cols = _columns(cfg)
    body = _csv_text(columns, cols)
    meta = {"chunk": chunk, "rows": len(columns[cols[0]]), "sha256": hashlib.sha256(body.encode()).hexdigest(),
            "campaign": fp or fingerprint(cfg)}
    return body + TRAILER + json.dumps(meta, sort_keys=True) + "\n"


class ChunkError(ValueError):
    """A chunk file that cannot be used (the message says why)."""


def _chunk_limit(cfg):
    return 4096 * cfg.chunk * len(cfg.features) + (1 << 20)


def check_chunk(cfg, chunk, path, fp=None):
    """The CSV text of chunk ``chunk``'s file ``path`` if it is complete and belongs to this campaign;
    :class:`ChunkError` saying why not (missing, truncated, checksum, foreign, rows)."""
    try:
        data = read_bytes(path, _chunk_limit(cfg), "chunk file")
    except FileError as exc:
        raise ChunkError(str(exc).split(": ", 1)[-1]) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise ChunkError("not UTF-8 text") from None
    if not text.endswith("\n"):
        raise ChunkError("truncated (no final line)")
    cut = text.rfind("\n", 0, len(text) - 1) + 1
    body, last = text[:cut], text[cut:-1]
    if not last.startswith(TRAILER):
        raise ChunkError("no trailer line (truncated or not written by spherevs)")
    try:
        meta = json.loads(last[len(TRAILER):])
        m_chunk, m_rows, m_sha, m_fp = meta["chunk"], meta["rows"], meta["sha256"], meta["campaign"]
    except (ValueError, KeyError, TypeError):
        raise ChunkError("unreadable trailer line") from None
    if m_fp != (fp or fingerprint(cfg)):
        raise ChunkError("written by another campaign (fingerprint differs)")
    if m_chunk != chunk:
        raise ChunkError(f"holds chunk {m_chunk!r}, not {chunk}")
    if hashlib.sha256(body.encode()).hexdigest() != m_sha:
        raise ChunkError("checksum mismatch (the file was changed or damaged)")
    runs = chunk_runs(cfg, chunk)
    want = len(runs) * len(cfg.features)
    if m_rows != want or body.count("\n") != want + 1:
        raise ChunkError(f"holds {body.count(chr(10)) - 1} rows, expected {want}")
    header, _, rest = body.partition("\n")
    if header != ",".join(_columns(cfg)):
        raise ChunkError("unexpected columns")
    return body


# -- the folder: lock and temporary files ------------------------------------------------------------------
@contextlib.contextmanager
def folder_lock(out):
    """Hold the exclusive lock of campaign folder ``out`` (``flock`` on ``out/.campaign.lock``, which
    names the holder's PID); :class:`ScenarioError` naming the PID if another process holds it. A
    dead holder's lock is released by the kernel, so it is taken over."""
    path = pathlib.Path(out) / LOCK_NAME
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise ScenarioError(f"--out {out}: cannot create the lock file ({exc.strerror})") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise ScenarioError(f"--out {out}: cannot lock ({exc.strerror})") from None
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
            raise ScenarioError(f"--out {out}: another campaign (PID {holder}) is writing there; wait for it "
                                "or use another --out") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        os.fsync(fd)
        try:
            yield
        finally:
            os.ftruncate(fd, 0)
    finally:
        os.close(fd)          # releases the lock


def _remove_temporaries(out):
    """Temporary files left by an interrupted write (ours only: the folder is locked)."""
    out = pathlib.Path(out)
    pats = [(out / "chunks", ".chunk_*.tmp"), (out / "chunks", "chunk_*.csv.tmp*"), (out, ".runs.*.tmp"),
            (out, ".summary.*.tmp"), (out, ".campaign.json.*.tmp"), (out, ".*.png.tmp"),
            (out, ".table1.json.*.tmp")]
    for folder, pat in pats:
        for p in folder.glob(pat):
            with contextlib.suppress(OSError):
                if p.is_file():
                    p.unlink()


# -- running a campaign ---------------------------------------------------------------------------------
def run_campaign(cfg, out_dir, resume=False, scheduler=None, workers=None, progress=None, notice=None,
                 security=None, plots=True):
    """Run a campaign, chunk by chunk; write the results and the summary into ``out_dir``.

    Parameters
    ----------
    cfg : CampaignConfig
    out_dir : path
    resume : bool
        Keep the valid chunks already written (by an interrupted run of the same campaign); refused
        (:class:`ScenarioError`) when ``out_dir/campaign.json`` holds a different campaign.
    scheduler : str, optional
        Address of a Dask scheduler (``tcp://HOST:PORT`` or ``tls://HOST:PORT``).
    workers : int, optional
        Run the chunks on this many local worker processes (no server, no socket).
    progress : callable(done, total), optional
    notice : callable(str), optional
        Told of each chunk found damaged or foreign on ``resume`` (and recomputed).
    security : distributed.Security, optional
        TLS credentials for ``scheduler``.
    plots : bool
        Draw the robustness plots.

    Returns
    -------
    dict
        The summary (also in ``summary.json``).
    """
    cfg.validate()
    if scheduler and workers:
        raise ScenarioError("--scheduler and --workers: give one (a remote cluster, or local workers)")
    if workers is not None:
        cap = 4 * (os.cpu_count() or 1)
        if not isinstance(workers, int) or isinstance(workers, bool) or not 1 <= workers <= cap:
            raise ScenarioError(f"--workers must be an integer in [1, {cap}] (4 per core), got {workers!r}")
    out = pathlib.Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ScenarioError(f"--out {out}: exists and is not a folder")
    try:
        (out / "chunks").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ScenarioError(f"--out {out}: cannot create ({exc.strerror})") from None
    with folder_lock(out):
        try:
            return _run_locked(cfg, out, resume, scheduler, workers, progress, notice, security, plots)
        except FileError as exc:
            raise ScenarioError(str(exc)) from None


def _run_locked(cfg, out, resume, scheduler, workers, progress, notice, security, plots):
    _remove_temporaries(out)
    stamp = json.dumps(cfg.to_dict(), sort_keys=True)
    cfg_file = out / "campaign.json"
    fp = fingerprint(cfg)
    if resume and cfg_file.exists():
        try:
            old = json.loads(read_bytes(cfg_file, what="campaign record"))
        except (FileError, ValueError):
            old = None
        if old != json.loads(stamp):
            raise ScenarioError(f"--resume: {cfg_file} holds a different campaign (its configuration "
                                "changed); use another --out, or run without --resume to start over")
    if not resume:
        for p in (out / "chunks").glob("chunk_*.csv"):
            p.unlink()
    write_atomic(cfg_file, stamp)
    n = cfg.n_chunks
    cols = _columns(cfg)
    state = {"done": 0}

    def pending():                       # lazily: never lists the chunks
        for c in range(n):
            p = chunk_path(out, c)
            if p.exists():
                try:
                    check_chunk(cfg, c, p, fp)
                    state["done"] += 1
                    if progress:
                        progress(state["done"], n)
                    continue
                except ChunkError as exc:
                    if notice:
                        notice(f"{p}: {exc}; recomputed")
            yield c

    def store(c, columns):
        write_atomic(chunk_path(out, c), chunk_text(cfg, c, columns, fp))
        state["done"] += 1
        if progress:
            progress(state["done"], n)

    if progress:
        progress(0, n)
    if scheduler:
        _run_dask(cfg, pending(), store, scheduler, security)
    elif workers:
        _run_pool(cfg, pending(), store, workers)
    else:
        for c in pending():
            store(c, chunk_columns(cfg, c))
    if progress:
        progress(n, n)
    cols_data = _assemble(cfg, out, cols, fp)
    summary = _summarise_columns(cfg, cols_data)
    write_atomic(out / "summary.json", json.dumps(json_safe(summary), indent=2, allow_nan=False) + "\n")
    write_atomic(out / "summary.md", summary_markdown(summary))
    if plots:
        _plot_columns(cfg, cols_data, summary, out)
    return CampaignSummary(summary, out)


class CampaignSummary(dict):
    """A campaign's summary (the dict written to ``summary.json``) that shows itself in a notebook:
    ``_repr_html_`` is a table of its figures; ``folder`` is where the campaign wrote its files."""

    def __init__(self, summary, folder=None):
        super().__init__(summary)
        self.folder = folder

    def _repr_html_(self):
        from .plotting import html_table
        return html_table(dict(self), caption=f"campaign summary ({self.folder})" if self.folder else
                          "campaign summary")


def _assemble(cfg, out, cols, fp):
    """Validate every chunk and stream them into ``runs.csv`` (atomically: the previous file stays
    until every chunk is read); the columns the summary needs, as arrays."""
    acc = _Columns(cfg)
    pq = out / "runs.parquet"
    with atomic_path(out / "runs.csv") as tmp:
        with open(tmp, "w", newline="") as fh:
            fh.write(",".join(cols) + "\n")
            for c in range(cfg.n_chunks):
                try:
                    body = check_chunk(cfg, c, chunk_path(out, c), fp)
                except ChunkError as exc:
                    raise ScenarioError(f"{chunk_path(out, c)}: {exc}") from None
                rest = body.partition("\n")[2]
                fh.write(rest)
                acc.add_csv(body)
    try:
        _write_parquet(out / "runs.csv", pq)
    except ImportError:
        pq.unlink(missing_ok=True)                 # never leave a stale table beside a new runs.csv
    return acc.arrays()


def _run_pool(cfg, todo, store, workers):
    """Chunks on ``workers`` local processes (spawned; no server, no socket: nothing another user
    could reach)."""
    import multiprocessing
    ex = concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
    try:
        _windowed(lambda c: ex.submit(chunk_columns, cfg, c), todo, store, 2 * workers,
                  lambda fs: concurrent.futures.wait(fs, return_when=concurrent.futures.FIRST_COMPLETED)[0])
    except BaseException:
        ex.shutdown(wait=False, cancel_futures=True)
        raise
    ex.shutdown()


def _windowed(submit, todo, store, window, wait_first):
    """Submit the chunks of the (lazy) iterator ``todo``, at most ``window`` at a time."""
    pending = {}
    it = iter(todo)
    while True:
        while len(pending) < window:
            c = next(it, None)
            if c is None:
                break
            pending[submit(c)] = c
        if not pending:
            return
        for f in wait_first(list(pending)):
            store(pending.pop(f), f.result())


_ADDRESS = re.compile(r"^(?:(tcp|tls)://)?(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+):(\d{1,5})$")
#: Seconds to wait for a Dask scheduler to answer.
CONNECT_TIMEOUT_S = 4


def check_scheduler(address, tls=False):
    """Validate a ``--scheduler`` address ``[tcp|tls]://HOST:PORT`` (:class:`ScenarioError` otherwise)."""
    m = _ADDRESS.match(address or "")
    if not m or not 0 < int(m.group(3)) < 65536:
        raise ScenarioError(f"--scheduler: expected tcp://HOST:PORT or tls://HOST:PORT, got {address!r}")
    if tls and m.group(1) != "tls":
        raise ScenarioError(f"--scheduler: the TLS options need a tls:// address, got {address!r}")
    return address if m.group(1) else f"{'tls' if tls else 'tcp'}://{address}"


def dask_security(ca_file=None, cert=None, key=None):
    """A ``distributed.Security`` for mutual TLS from the three files (all given, each readable)."""
    given = {"--tls-ca-file": ca_file, "--tls-cert": cert, "--tls-key": key}
    if not any(given.values()):
        return None
    missing = [k for k, v in given.items() if not v]
    if missing:
        raise ScenarioError(f"{missing[0]}: missing (TLS needs --tls-ca-file, --tls-cert and --tls-key)")
    for opt, p in given.items():
        try:
            read_bytes(p, what="TLS file")
        except FileError as exc:
            raise ScenarioError(f"{opt}: {exc}") from None
    try:
        from distributed.security import Security
    except ImportError:
        raise ScenarioError("--scheduler needs the optional extra: pip install 'spherevs[cluster]'") from None
    return Security(tls_ca_file=str(ca_file), tls_client_cert=str(cert), tls_client_key=str(key),
                    require_encryption=True)


def _run_dask(cfg, todo, store, scheduler, security=None):
    address = check_scheduler(scheduler, tls=security is not None)
    try:
        import logging

        from dask.distributed import Client, wait
    except ImportError:
        raise ScenarioError("--scheduler needs the optional extra: pip install 'spherevs[cluster]'") from None
    quiet = logging.getLogger("distributed")
    level = quiet.level
    quiet.setLevel(logging.CRITICAL)
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT_S, security=security)
    except Exception as exc:                      # noqa: BLE001 (any failure to connect is one line)
        why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ScenarioError(f"--scheduler {scheduler}: cannot connect within {CONNECT_TIMEOUT_S} s "
                            f"({why[:200]})") from None
    finally:
        quiet.setLevel(level)
    try:
        n = sum(client.nthreads().values()) or 1
        _windowed(lambda c: client.submit(chunk_columns, cfg, c, pure=False), todo, store, 2 * n,
                  lambda fs: wait(fs, return_when="FIRST_COMPLETED").done)
    finally:
        client.close()


# -- reading the results -----------------------------------------------------------------------------
def read_rows(out, cfg):
    """The rows (dicts of strings) of every chunk file of a campaign in ``out``, in run order; each
    chunk is checked (:class:`ScenarioError` naming a damaged or foreign one)."""
    rows = []
    fp = fingerprint(cfg)
    for c in range(cfg.n_chunks):
        try:
            body = check_chunk(cfg, c, chunk_path(out, c), fp)
        except ChunkError as exc:
            raise ScenarioError(f"{chunk_path(out, c)}: {exc}") from None
        rows += list(csv.DictReader(io.StringIO(body)))
    return rows


_INT_COLS = ("run", "chunk", "success", "iterations")
_STR_COLS = ("features", "status", "reason")


def _write_parquet(csv_path, path):
    df = load(csv_path.parent, prefer="csv")
    with atomic_path(path) as tmp:
        df.to_parquet(tmp, index=False)


def load(out_dir, prefer="parquet"):
    """A campaign's runs as a pandas DataFrame with typed columns: ``run``, ``chunk``, ``success``,
    ``iterations`` int64; ``features`` and ``status`` categorical (``status`` with every status as a
    category); ``reason`` string; the swept axes and the measures float64.

    Reads ``out_dir/runs.parquet`` when present and pyarrow is installed, else ``out_dir/runs.csv``.
    Needs pandas (``pip install 'spherevs[tables]'``).
    """
    import pandas as pd
    out = pathlib.Path(out_dir)
    pq = out / "runs.parquet"
    if prefer == "parquet" and pq.is_file():
        try:
            return _typed(pd, pd.read_parquet(pq))
        except ImportError:
            pass
    path = out / "runs.csv"
    if not path.is_file():
        raise FileError(f"{path}: no campaign results (runs.csv missing)")
    with open(path, newline="") as fh:
        header = next(csv.reader(fh), [])
    dtype = {c: ("int64" if c in _INT_COLS else "string" if c in _STR_COLS else "float64") for c in header}
    df = pd.read_csv(path, dtype=dtype, keep_default_na=False, na_values={c: ["nan", "NaN"] for c in header
                                                                          if dtype[c] == "float64"})
    return _typed(pd, df)


def _typed(pd, df):
    df["reason"] = df["reason"].astype("string")
    df["features"] = pd.Categorical(df["features"].astype(str))
    df["status"] = pd.Categorical(df["status"].astype(str), categories=list(STATUSES))
    return df


# -- summary ---------------------------------------------------------------------------------------------
class _Columns:
    """The columns the summary and the plots need, accumulated chunk by chunk (bounded: floats only,
    reasons counted)."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.num = {k: [] for k in (*cfg.sweep, "success", "iterations", "path_length_m", "start_x",
                                    "start_y", "start_z", "run")}
        self.feat = []
        self.reasons = {f: {} for f in cfg.features}
        self.statuses = {f: {} for f in cfg.features}
        self.code = {f: i for i, f in enumerate(cfg.features)}

    def add(self, rows):
        """Add rows (dicts, as :func:`read_rows` or :func:`run_chunk` give)."""
        rows = list(rows)
        return self.add_columns({k: [r[k] for r in rows] for k in (*self.num, "features", "status",
                                                                    "reason")})

    def add_csv(self, body):
        """Add the rows of a chunk's CSV text (header first), column by column."""
        it = csv.reader(io.StringIO(body))
        header = next(it)
        cols = list(zip(*it)) or [()] * len(header)
        return self.add_columns(dict(zip(header, cols)))

    def add_columns(self, col):
        for k in self.num:
            self.num[k].append(np.array(col[k], dtype=float))
        feats, status, reason = col["features"], col["status"], col["reason"]
        self.feat.append(np.array([self.code.get(f, -1) for f in feats], np.int16))
        for (f, st), m in collections.Counter(zip(feats, status)).items():
            d = self.statuses.setdefault(f, {})
            d[st] = d.get(st, 0) + m
        ok = np.array(col["success"], dtype=float) != 0
        fails = [(f, (r.split(" at k=")[0] if r else st))
                 for f, st, r, good in zip(feats, status, reason, ok) if not good]
        for (f, key), m in collections.Counter(fails).items():
            d = self.reasons.setdefault(f, {})
            d[key] = d.get(key, 0) + m
        return self

    def arrays(self):
        d = {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in self.num.items()}
        d["features"] = np.concatenate(self.feat) if self.feat else np.zeros(0, np.int16)
        d["reasons"] = self.reasons
        d["statuses"] = self.statuses
        return d


def summarise(cfg, rows):
    """Success rate, convergence time and path length per feature set, and per bin of each swept axis,
    from ``rows`` (dicts, as :func:`read_rows` gives); the run counts are those of the rows given."""
    return _summarise_columns(cfg, _Columns(cfg).add(rows).arrays())


def _bins(spec, x):
    """Bin index ``(n,)`` and label of each bin of one axis's values ``x``."""
    if "grid" in spec:
        centres = np.array(sorted(set(spec["grid"])))
        return np.searchsorted(centres, x), centres
    if "loguniform" in spec:
        edges = np.geomspace(x.min(), x.max(), 11)
        labels = np.sqrt(edges[1:] * edges[:-1])                # geometric centres
    else:
        edges = np.linspace(x.min(), x.max(), 11)
        labels = 0.5 * (edges[1:] + edges[:-1])
    return np.clip(np.searchsorted(edges, x, side="right") - 1, 0, 9), labels


def _summarise_columns(cfg, col):
    fcode = col["features"]
    n_rows = int(len(fcode))
    runs_read = int(len(np.unique(col["run"]))) if n_rows else 0
    out = {"runs": runs_read, "rows": n_rows, "runs_configured": cfg.runs, "seed": cfg.seed,
           "chunks": cfg.n_chunks, "features": {}}
    for code, feats in enumerate(cfg.features):
        m_f = fcode == code
        if not m_f.any():
            continue
        ok = col["success"][m_f] > 0
        it = col["iterations"][m_f]
        L = col["path_length_m"][m_f]
        d = {"runs": int(m_f.sum()), "success_rate": float(ok.mean()), "failures": int((~ok).sum()),
             "mean_iterations_to_converge": float(it[ok].mean()) if ok.any() else None,
             "mean_path_length_m": float(L[ok].mean()) if ok.any() else None,
             "failure_reasons": dict(col["reasons"].get(feats, {})), "axes": {}}
        st = dict(col.get("statuses", {}).get(feats, {}))
        # a run still converging at the iteration cap is slow, not a failure of the law
        d["statuses"] = st
        d["slow"] = int(st.get("max_iterations", 0))
        d["failed"] = int(sum(v for k, v in st.items() if k not in ("converged", "max_iterations")))
        for name in cfg.sweep:
            x = col[name][m_f]
            if np.ptp(x) == 0:
                continue
            which, labels = _bins(cfg.sweep[name], x)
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
             "| features | runs | success rate | not converged | of which slow (at the iteration cap) | "
             "of which failed (lost, diverged, arm) | mean iterations | mean path (m) | failure reasons |",
             "|---|---|---|---|---|---|---|---|---|"]
    for f, d in summary["features"].items():
        it = "-" if d["mean_iterations_to_converge"] is None else f"{d['mean_iterations_to_converge']:.1f}"
        L = "-" if d["mean_path_length_m"] is None else f"{d['mean_path_length_m']:.3f}"
        why = ", ".join(f"{k}: {v}" for k, v in d["failure_reasons"].items()) or "-"
        lines.append(f"| {f} | {d['runs']} | {d['success_rate']:.3f} | {d['failures']} | {d.get('slow', '-')} | "
                     f"{d.get('failed', '-')} | {it} | {L} | {why} |")
    for f, d in summary["features"].items():
        for name, bins in d["axes"].items():
            lines += ["", f"## {f}: {name}", "", "| value | runs | success rate | mean iterations |",
                      "|---|---|---|---|"]
            for b in bins:
                mi = "-" if b["mean_iterations"] is None else f"{b['mean_iterations']:.1f}"
                lines.append(f"| {b['value']:.4g} | {b['runs']} | {b['success_rate']:.3f} | {mi} |")
    return "\n".join(lines) + "\n"


# -- plots -------------------------------------------------------------------------------------------------
def plot_campaign(cfg, rows, out):
    """Write the robustness figures of :func:`campaign_figures` into ``out`` (atomically)."""
    col = _Columns(cfg).add(rows).arrays()
    _plot_columns(cfg, col, _summarise_columns(cfg, col), pathlib.Path(out))


def campaign_figures(cfg, rows):
    """Robustness maps, as matplotlib figures by file name: success rate and convergence time over each
    swept axis (``robustness_SET_AXIS.png``), the 2-D map of the first two swept axes
    (``robustness_map_SET.png``; log axes for log-uniform sweeps) and the convergence domain over start
    positions (``domain_SET.png``). Drawn without pyplot: no backend is selected."""
    col = _Columns(cfg).add(rows).arrays()
    return dict(_figures(cfg, col, _summarise_columns(cfg, col)))


def _plot_columns(cfg, col, summary, out):
    for name, fig in _figures(cfg, col, summary):
        savefig_atomic(fig, out / name, dpi=90)


def _figures(cfg, col, summary):
    from matplotlib.figure import Figure
    for code, feats in enumerate(cfg.features):
        if feats not in summary["features"]:
            continue
        for name, bins in summary["features"][feats]["axes"].items():
            fig = Figure(figsize=(5, 3.4))
            ax = fig.add_subplot(111)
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
            yield f"robustness_{feats}_{name.replace('.', '_')}.png", fig
        m_f = np.flatnonzero(col["features"] == code)[:MAX_PLOTTED]
        ok = col["success"][m_f] > 0
        swept = [n for n in cfg.sweep if np.ptp(col[n][m_f]) > 0]
        if len(swept) >= 2:
            fig = Figure(figsize=(5, 4))
            ax = fig.add_subplot(111)
            x, y = col[swept[0]][m_f], col[swept[1]][m_f]
            ax.scatter(x[ok], y[ok], s=6, c="tab:blue", label="converged")
            ax.scatter(x[~ok], y[~ok], s=6, c="tab:red", label="failed")
            if "loguniform" in cfg.sweep[swept[0]]:
                ax.set_xscale("log")
            if "loguniform" in cfg.sweep[swept[1]]:
                ax.set_yscale("log")
            ax.set_xlabel(swept[0])
            ax.set_ylabel(swept[1])
            ax.legend(fontsize=7)
            ax.set_title(f"{feats}: robustness map")
            fig.tight_layout()
            yield f"robustness_map_{feats}.png", fig
        P = np.stack([col["start_x"][m_f], col["start_y"][m_f], col["start_z"][m_f]], 1)
        if len(P) and np.ptp(P, axis=0).max() > 0:
            fig = Figure(figsize=(5, 4.5))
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
            yield f"domain_{feats}.png", fig
