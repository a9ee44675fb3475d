"""Campaign faults: damaged chunks, kill -9, concurrent campaigns, stale locks; the independence of
chunks (seeds, grid indexing, noise streams); a resume that refuses a modified campaign and re-runs
nothing finished; generated bad campaign files (exit 2, one line naming the file and the field)."""
import csv
import itertools
import json
import math
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

import spherevs.campaign as campaign_mod
from helpers import scenario_dict
from spherevs.campaign import (LOCK_NAME, campaign_from_dict, chunk_draws, chunk_path, folder_lock,
                               run_campaign)
from spherevs.cli import app
from spherevs.geometry import inv_pose
from spherevs.scenario import ScenarioError

SRC = str(pathlib.Path(__file__).resolve().parents[1] / "src")


def tiny(runs=12, chunk=3, seed=5, **over):
    d = {"campaign": {"runs": runs, "seed": seed, "chunk": chunk, "features": ["s"], "iterations": 80},
         "scenario": scenario_dict(goal=(0.02, 0.01, 0.3)),
         "sweep": {"gain": {"grid": [0.5, 1.0]}, "noise_px": {"uniform": [0.0, 0.3]}},
         "start": {"kind": "box", "translation": [0.05, 0.05, 0.1], "rotation_deg": 10.0}}
    for k, v in over.items():
        d[k] = v
    return d


# -- a TOML writer of our own (nested tables as [a.b], dicts inside lists/values as inline tables) ------
def _val(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v == math.inf else "-inf" if v == -math.inf else repr(v))
    if isinstance(v, int):
        return str(v)
    if isinstance(v, list):
        return "[" + ", ".join(_val(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k), ensure_ascii=False)} = {_val(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def to_toml(d, inline_under=("sweep",)):
    lines = []

    def table(prefix, t):
        simple = {k: v for k, v in t.items() if not isinstance(v, dict) or prefix in inline_under}
        lines.append(f"[{prefix}]")
        lines.extend(f"{json.dumps(k)} = {_val(v)}" for k, v in simple.items())
        for k, v in t.items():
            if k not in simple:
                table(f"{prefix}.{k}", v)
    for sec, t in d.items():
        if isinstance(t, dict):
            table(sec, t)
        else:
            lines.insert(0, f"{json.dumps(sec)} = {_val(t)}")
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted run of the tiny campaign: its folder and its runs.csv bytes."""
    out = tmp_path_factory.mktemp("ref") / "out"
    run_campaign(campaign_from_dict(tiny()), out, plots=False)
    return out, (out / "runs.csv").read_bytes()


def _copy(reference, tmp_path):
    dst = tmp_path / "out"
    shutil.copytree(reference[0], dst)
    return dst


def _count_runs(monkeypatch):
    calls = []
    real = campaign_mod.chunk_columns

    def counting(cfg, c):
        calls.append(c)
        return real(cfg, c)
    monkeypatch.setattr(campaign_mod, "chunk_columns", counting)
    return calls


def _damage(kind, p, other):
    text = p.read_bytes()
    if kind == "truncated":
        p.write_bytes(text[: len(text) // 2])
    elif kind == "empty":
        p.write_bytes(b"")
    elif kind == "duplicated_line":
        lines = text.splitlines(keepends=True)
        p.write_bytes(b"".join(lines[:2] + lines[1:]))
    elif kind == "garbage":
        p.write_bytes(bytes(np.random.default_rng(0).integers(0, 256, 700, dtype=np.uint8)))
    elif kind == "edited_value":
        lines = text.splitlines(keepends=True)
        lines[1] = lines[1].replace(b",converged,", b",diverged,").replace(b",max_iterations,", b",converged,")
        p.write_bytes(b"".join(lines))
    elif kind == "no_trailer":                 # a chunk of the old format, or cut at a line end
        p.write_bytes(b"".join(text.splitlines(keepends=True)[:-1]))
    elif kind == "foreign":                    # the same chunk of another campaign (another seed)
        p.write_bytes(other.read_bytes())


@pytest.fixture(scope="module")
def foreign(tmp_path_factory):
    out = tmp_path_factory.mktemp("foreign") / "out"
    run_campaign(campaign_from_dict(tiny(seed=6)), out, plots=False)
    return out


@pytest.mark.parametrize("kind", ["truncated", "empty", "duplicated_line", "garbage", "edited_value",
                                  "no_trailer", "foreign"])
def test_damaged_chunk_is_recomputed_on_resume(kind, reference, foreign, tmp_path, monkeypatch):
    out = _copy(reference, tmp_path)
    bad = chunk_path(out, 2)
    _damage(kind, bad, chunk_path(foreign, 2))
    (out / "runs.csv").unlink()
    others = {c: chunk_path(out, c).stat().st_mtime_ns for c in (0, 1, 3)}
    calls = _count_runs(monkeypatch)
    told = []
    run_campaign(campaign_from_dict(tiny()), out, resume=True, plots=False, notice=told.append)
    assert calls == [2]                                           # only the damaged chunk re-ran
    assert len(told) == 1 and "chunk_000002.csv" in told[0]
    assert (out / "runs.csv").read_bytes() == reference[1]       # as an uninterrupted run
    assert {c: chunk_path(out, c).stat().st_mtime_ns for c in (0, 1, 3)} == others


def test_finished_campaign_resumed_reruns_nothing(reference, tmp_path, monkeypatch):
    out = _copy(reference, tmp_path)
    calls = _count_runs(monkeypatch)
    s = run_campaign(campaign_from_dict(tiny()), out, resume=True, plots=False)
    assert calls == []
    assert (out / "runs.csv").read_bytes() == reference[1]
    # the summary counts the rows it read: 12 runs of one set
    rows = list(csv.DictReader(open(out / "runs.csv", newline="")))
    assert s["runs"] == len({r["run"] for r in rows}) == 12 and s["features"]["s"]["runs"] == len(rows)


def test_failed_run_keeps_the_previous_runs_csv(reference, tmp_path, monkeypatch):
    out = _copy(reference, tmp_path)
    chunk_path(out, 1).unlink()

    def broken(cfg, c):
        raise RuntimeError("disk on fire")
    monkeypatch.setattr(campaign_mod, "chunk_columns", broken)
    with pytest.raises(RuntimeError):
        run_campaign(campaign_from_dict(tiny()), out, resume=True, plots=False)
    assert (out / "runs.csv").read_bytes() == reference[1]       # untouched until everything is valid
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")]


def test_resume_of_a_modified_campaign_is_refused(reference, tmp_path):
    out = _copy(reference, tmp_path)
    for change in ({"campaign": {**tiny()["campaign"], "seed": 9}},
                   {"sweep": {"gain": {"grid": [0.5, 0.9]}, "noise_px": {"uniform": [0.0, 0.3]}}}):
        with pytest.raises(ScenarioError, match="different campaign"):
            run_campaign(campaign_from_dict(tiny(**change)), out, resume=True, plots=False)
    assert (out / "runs.csv").read_bytes() == reference[1]
    p = tmp_path / "c.toml"
    d = tiny()
    d["campaign"]["seed"] = 9
    p.write_text(to_toml(d))
    r = CliRunner().invoke(app, ["campaign", str(p), "--out", str(out), "--resume", "--no-plots"])
    assert r.exit_code == 2 and "different campaign" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_temporary_files_are_removed(reference, tmp_path):
    out = _copy(reference, tmp_path)
    junk = [out / "chunks" / ".chunk_000001.csv.abc123.csv.tmp", out / ".runs.csv.x1y2.csv.tmp",
            out / "chunks" / "chunk_000003.csv.tmp4242"]
    for p in junk:
        p.write_text("torn")
    keep = out / "notes.txt"
    keep.write_text("mine")
    run_campaign(campaign_from_dict(tiny()), out, resume=True, plots=False)
    assert not any(p.exists() for p in junk) and keep.read_text() == "mine"
    assert (out / "runs.csv").read_bytes() == reference[1]


def _cli(path, out, *extra):
    env = {**os.environ, "PYTHONPATH": SRC + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return [sys.executable, "-m", "spherevs.cli", "campaign", str(path), "--out", str(out), "--no-plots",
            *extra], env


def test_killed_campaign_resumes_to_the_uninterrupted_result(tmp_path):
    d = tiny(runs=12, chunk=2)
    d["campaign"]["iterations"] = 150
    path = tmp_path / "c.toml"
    path.write_text(to_toml(d))
    out = tmp_path / "out"
    cmd, env = _cli(path, out)
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and len(list((out / "chunks").glob("chunk_*.csv"))) < 2:
        time.sleep(0.005)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    done = sorted((out / "chunks").glob("chunk_*.csv"))
    assert 2 <= len(done) < 6, "the kill came too late to test resuming"
    assert (out / LOCK_NAME).read_text().strip() == str(p.pid)    # a stale lock of a dead process
    before = {f.name: f.read_bytes() for f in done}
    r = subprocess.run(cmd + ["--resume"], env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    for name, data in before.items():                             # finished chunks kept as they were
        assert (out / "chunks" / name).read_bytes() == data
    assert not [q for q in out.rglob("*") if ".tmp" in q.name]   # the torn temporary file is gone
    full = tmp_path / "full"
    run_campaign(campaign_from_dict(d), full, plots=False)
    assert (out / "runs.csv").read_bytes() == (full / "runs.csv").read_bytes()
    assert len((out / "runs.csv").read_text().splitlines()) == 12 + 1


def test_second_concurrent_campaign_is_refused_naming_the_pid(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from spherevs.campaign import folder_lock\n"
         f"with folder_lock({str(out)!r}):\n    print('locked', flush=True); time.sleep(60)"],
        env={**os.environ, "PYTHONPATH": SRC}, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(ScenarioError, match=f"PID {holder.pid}"):
            run_campaign(campaign_from_dict(tiny()), out, plots=False)
        path = tmp_path / "c.toml"
        path.write_text(to_toml(tiny()))
        r = CliRunner().invoke(app, ["campaign", str(path), "--out", str(out), "--no-plots"])
        assert r.exit_code == 2 and f"PID {holder.pid}" in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1
        assert not (out / "runs.csv").exists()
    finally:
        holder.kill()
        holder.wait()
    with folder_lock(out):                 # the dead holder's lock is taken over
        assert (out / LOCK_NAME).read_text().strip() == str(os.getpid())


def test_two_real_campaigns_at_once(tmp_path, reference):
    path = tmp_path / "c.toml"
    path.write_text(to_toml(tiny()))
    out = tmp_path / "out"
    cmd, env = _cli(path, out)
    first = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    lock = out / LOCK_NAME
    while time.time() < deadline and not (lock.exists() and lock.read_text().strip() == str(first.pid)):
        time.sleep(0.005)
    r = CliRunner().invoke(app, ["campaign", str(path), "--out", str(out), "--no-plots"])
    first_rc = first.wait()
    assert first_rc == 0, first.stderr.read()
    if r.exit_code == 0:
        pytest.fail("the second campaign ran while the first held the folder")
    assert r.exit_code == 2 and f"PID {first.pid}" in r.stderr
    assert (out / "runs.csv").read_bytes() == reference[1]


# -- independence of the chunks ------------------------------------------------------------------------
def test_chunks_draw_from_distinct_streams():
    cfg = campaign_from_dict(tiny(runs=12, chunk=3,
                                  sweep={"radius_ratio": {"uniform": [0.5, 2.0]}, "noise_px": 0.2}))
    draws = [chunk_draws(cfg, c) for c in range(4)]
    C = np.concatenate([inv_pose(d[1])[:, :3, 3] for d in draws])
    ratio = np.concatenate([d[2]["radius_ratio"] for d in draws])
    # no start and no drawn value repeats across chunks (a shared seed would repeat each chunk)
    assert len(np.unique(np.round(C, 12), axis=0)) == 12 and len(np.unique(ratio)) == 12
    assert len({d[3] for d in draws}) == 4                         # one noise seed per chunk
    # each start lies in the box: target offset within +-translation (no rotation here: rotation_deg = 0)
    cfg0 = campaign_from_dict(tiny(start={"kind": "box", "translation": [0.05, 0.05, 0.1]}))
    S = np.concatenate([chunk_draws(cfg0, c)[1] for c in range(4)])
    off = S[:, :3, 3] - np.asarray(scenario_dict()["start"]["cMo"])[:3, 3]
    assert np.all(np.abs(off) <= [0.05, 0.05, 0.1]) and np.all(S[:, :3, :3] == np.eye(3))


def test_noise_differs_between_chunks(tmp_path):
    """All runs start from the scenario's start: only the noise tells them apart, so with distinct
    streams per chunk no two runs end alike, and without noise all end alike."""
    rows = {}
    for noise in (0.0, 0.5):
        d = tiny(runs=8, chunk=4, sweep={"noise_px": noise}, start={"kind": "scenario"})
        d["campaign"]["iterations"] = 30
        run_campaign(campaign_from_dict(d), tmp_path / f"n{noise}", plots=False)
        rows[noise] = list(csv.DictReader(open(tmp_path / f"n{noise}" / "runs.csv", newline="")))
    assert len({r["final_error"] for r in rows[0.0]}) == 1
    noisy = [float(r["final_error"]) for r in rows[0.5]]
    assert len(set(noisy)) == 8
    assert noisy[:4] != noisy[4:]                                 # chunk 1 is not chunk 0 again


def test_grid_is_indexed_by_run_not_within_the_chunk():
    sweep = {"gain": {"grid": [0.2, 0.4, 0.8]}, "radius_ratio": {"grid": [0.5, 2.0]}}
    cfg = campaign_from_dict(tiny(runs=20, chunk=4, sweep=sweep))
    points = list(itertools.product([0.2, 0.4, 0.8], [0.5, 2.0]))   # last axis fastest
    for c in range(cfg.n_chunks):
        runs, _, axes, _ = chunk_draws(cfg, c)
        assert list(runs) == list(range(4 * c, 4 * c + 4))
        assert [(g, r) for g, r in zip(axes["gain"], axes["radius_ratio"])] == [points[i % 6] for i in runs]


# -- generated bad campaign files -----------------------------------------------------------------------
def _bad_numbers(low_ok):
    return st.one_of(st.text(max_size=5), st.booleans(), st.floats(allow_nan=True, allow_infinity=True),
                     st.lists(st.integers(), max_size=3), st.integers(max_value=low_ok - 1))


BAD_FIELDS = {
    ("campaign", "runs"): st.one_of(_bad_numbers(1), st.integers(min_value=10**7 + 1, max_value=2**70)),
    ("campaign", "seed"): _bad_numbers(0),
    ("campaign", "chunk"): st.one_of(_bad_numbers(1), st.integers(min_value=10**5 + 1, max_value=2**70)),
    ("campaign", "features"): st.one_of(st.integers(), st.just([]), st.lists(st.integers(), min_size=1, max_size=2),
                                        st.sampled_from(["nope", "xyz", ""])),
    ("campaign", "success_ratio"): st.one_of(st.text(max_size=3), st.floats().filter(lambda v: not 0 < v < 1)),
    ("sweep", "gain"): st.one_of(st.floats(max_value=0.0), st.text(max_size=3),
                                 st.builds(lambda a: {"grid": [a]}, st.one_of(st.text(max_size=3),
                                                                              st.floats(max_value=0.0))),
                                 st.builds(lambda a: {"uniform": [a, 1.0]}, st.sampled_from(
                                     [math.nan, -1.0, math.inf, 0.0])),
                                 st.builds(lambda v: {"uniform": v}, st.lists(st.floats(0.1, 1), max_size=4)
                                           .filter(lambda v: len(v) != 2))),
    ("sweep", "radius_ratio"): st.one_of(st.floats(max_value=0.0),
                                         st.builds(lambda a: {"loguniform": [a, 2.0]}, st.floats(max_value=0.0)),
                                         st.builds(lambda a: {"grid": [1.0, a]}, st.floats(max_value=0.0))),
    ("sweep", "calibration_error.xi"): st.floats(-0.5, 0.5),       # a perspective camera has no xi
    ("sweep", "noise_px"): st.floats(max_value=-1e-9),
    ("start", "translation"): st.one_of(st.text(max_size=3), st.lists(st.floats(0, 1), max_size=2),
                                        st.lists(st.floats(0, 1), min_size=4, max_size=5),
                                        st.builds(lambda a: [a, 0.1, 0.1], st.sampled_from([math.nan, -0.1]))),
    ("start", "rotation_deg"): st.one_of(st.text(max_size=3), st.floats().filter(lambda v: not 0 <= v <= 180)),
    ("scenario", "file"): st.one_of(st.integers(), st.booleans(), st.just(""), st.just("missing.toml")),
}


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                 HealthCheck.too_slow])
@given(field=st.sampled_from(sorted(BAD_FIELDS)), data=st.data())
def test_generated_bad_campaign_values_exit_2_one_line(field, data, tmp_path):
    value = data.draw(BAD_FIELDS[field])
    d = tiny()
    if field == ("scenario", "file"):
        d["scenario"] = {"file": value}
    else:
        d[field[0]] = {**d[field[0]], field[1]: value}
    path = tmp_path / "bad.toml"
    path.write_text(to_toml(d))
    r = CliRunner().invoke(app, ["campaign", str(path), "--out", str(tmp_path / "o"), "--no-plots"])
    msg = r.stderr.strip()
    assert r.exit_code == 2, (field, value, r.output)
    assert len(msg.splitlines()) == 1 and "Traceback" not in r.output
    assert str(path) in msg and (".".join(field) in msg or f"[{field[0]}]" in msg), msg
    assert not (tmp_path / "o" / "runs.csv").exists()


@pytest.mark.parametrize("args,what", [
    (["--seed", "-1"], "--seed"), (["--runs", "0"], "--runs"), (["--runs", "1e12"], "--runs"),
    (["--runs", "1000000000000"], "campaign.runs"), (["--set", "radius_ratio=-1"], "--set radius_ratio"),
    (["--set", "gain=nan"], "--set gain"), (["--set", "cap_half_angle_deg=270"], "--set cap_half_angle_deg"),
    (["--workers", "0"], "--workers"), (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "--scheduler"),
])
def test_table1_bad_options_exit_2_one_line(args, what, tmp_path):
    r = CliRunner().invoke(app, ["campaign", "table1", "--out", str(tmp_path / "o"), *args])
    assert r.exit_code == 2, r.output
    assert len(r.stderr.strip().splitlines()) == 1 and what in r.stderr, r.stderr


@pytest.mark.parametrize("text,what", [
    ('campaign = 5\n[scenario]\nfile = "x.toml"\n', "[campaign]"),
    ('sweep = "gain"\n[scenario]\nfile = "x.toml"\n', "[sweep]"),
    ('[campaign]\nruns = 4\n', "[scenario]"),
    ('[campaign]\nruns = 4\n[scenario]\nfile = "x.toml"\n[stuff]\na = 1\n', "[stuff]"),
    ('a = ' + '[' * 3000 + ']' * 3000 + '\n', "nested"),
    ('[campaign\n', "invalid TOML"),
])
def test_malformed_campaign_files_exit_2_one_line(text, what, tmp_path):
    p = tmp_path / "c.toml"
    p.write_text(text)
    r = CliRunner().invoke(app, ["campaign", str(p), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2, r.output
    msg = r.stderr.strip()
    assert len(msg.splitlines()) == 1 and str(p) in msg and what in msg, msg


def test_campaign_selects_no_matplotlib_backend(tmp_path):
    """A notebook keeps its backend: running and plotting a campaign neither imports pyplot nor
    selects a backend."""
    code = ("import sys, matplotlib\n"
            "sys.path.insert(0, %r)\n"
            "from test_campaign_faults import tiny\n"
            "from spherevs.campaign import campaign_from_dict, run_campaign\n"
            "d = tiny(runs=2, chunk=2)\n"
            "run_campaign(campaign_from_dict(d), %r)\n"
            "assert 'matplotlib.pyplot' not in sys.modules\n"
            "print(matplotlib.rcParams._get_backend_or_none())\n") % (str(pathlib.Path(__file__).parent),
                                                                   str(tmp_path / "o"))
    r = subprocess.run([sys.executable, "-c", code], env={**os.environ, "PYTHONPATH": SRC, "MPLBACKEND": ""},
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "None"
    assert (tmp_path / "o" / "domain_s.png").is_file()
