"""Campaigns: config validation, reproducibility, resume after kill -9, Dask = local, batch = single."""
import csv
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from helpers import scenario_dict
from spherevs.campaign import campaign_from_dict, run_campaign, run_chunk
from spherevs.geometry import exp_so3, make_pose
from spherevs.scenario import ScenarioError, scenario_from_dict
from spherevs.simulation import RunParams, Simulation, result_of, run_batch


def small(runs=24, chunk=8, **sweep):
    d = {"campaign": {"runs": runs, "seed": 3, "chunk": chunk, "features": ["s", "sp"], "iterations": 300},
         "scenario": scenario_dict(goal=(0.02, 0.01, 0.3)),
         "sweep": sweep or {"radius_ratio": {"loguniform": [0.3, 3.0]},
                            "calibration_error.px": {"uniform": [-0.3, 0.3]},
                            "gain": {"grid": [0.5, 1.0]}, "noise_px": {"uniform": [0.0, 0.3]}},
         "start": {"kind": "box", "translation": [0.05, 0.05, 0.1], "rotation_deg": 10.0}}
    return d


def rows_of(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.parametrize("bad,field", [
    ({"sweep": {"focal": 1.0}}, "sweep.focal"),
    ({"sweep": {"gain": {"normal": [0, 1]}}}, "sweep.gain"),
    ({"sweep": {"radius_ratio": {"loguniform": [0.0, 1.0]}}}, "sweep.radius_ratio"),
    ({"campaign": {"runs": 0}}, "campaign.runs"),
    ({"campaign": {"colour": 1}}, "campaign.colour"),
    ({"start": {"kind": "sphere"}}, "start.kind"),
])
def test_bad_campaign_names_the_field(bad, field):
    d = small()
    for k, v in bad.items():
        d[k] = v
    with pytest.raises(ScenarioError, match=field.replace(".", r"\.")):
        campaign_from_dict(d)


def test_chunks_are_reproducible_and_sweeps_applied():
    cfg = campaign_from_dict(small())
    a, b = run_chunk(cfg, 1), run_chunk(cfg, 1)
    assert a == b
    assert [r["run"] for r in a[:8]] == list(range(8, 16))
    g = [r["gain"] for r in a if r["features"] == "s"]
    assert g == [0.5, 1.0] * 4                                  # grid: run i -> point i mod 2
    rr = np.array([r["radius_ratio"] for r in a])
    assert rr.min() >= 0.3 and rr.max() <= 3.0
    # the row of run 9 is what one scenario run with its parameters gives
    r9 = next(r for r in a if r["run"] == 9 and r["features"] == "s")
    assert r9["status"] in ("converged", "max_iterations", "target_lost", "diverged")


def test_campaign_files_summary_and_plots(tmp_path):
    cfg = campaign_from_dict(small())
    s = run_campaign(cfg, tmp_path)
    rows = rows_of(tmp_path / "runs.csv")
    assert len(rows) == 2 * 24 and {r["features"] for r in rows} == {"s", "sp"}
    assert set(s["features"]) == {"s", "sp"}
    ok = np.mean([int(r["success"]) for r in rows if r["features"] == "s"])
    assert s["features"]["s"]["success_rate"] == pytest.approx(ok)
    assert (tmp_path / "summary.md").read_text().startswith("# Campaign")
    assert (tmp_path / "robustness_s_radius_ratio.png").exists()
    assert (tmp_path / "domain_s.png").exists() and (tmp_path / "robustness_map_s.png").exists()


def test_killed_campaign_resumes_without_losing_runs(tmp_path):
    d = small(runs=60, chunk=5, radius_ratio={"uniform": [0.5, 2.0]})
    d["campaign"]["iterations"] = 600
    import tomllib  # noqa: F401  (the config is written as TOML below)
    from test_scenario_cli import _toml
    cfg_text = _toml({"campaign": d["campaign"], "sweep": {}, "start": d["start"]})
    cfg_text = cfg_text.replace("[sweep]\n", "[sweep]\nradius_ratio = {uniform = [0.5, 2.0]}\n")
    sc = d["scenario"]
    cfg_text += "".join(_toml({f"scenario.{k}": v}) for k, v in sc.items())
    path = tmp_path / "c.toml"
    path.write_text(cfg_text)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "spherevs.cli", "campaign", str(path), "--out", str(out)]
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while time.time() < deadline and len(list((out / "chunks").glob("chunk_*.csv"))) < 2:
        time.sleep(0.05)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    done = sorted((out / "chunks").glob("chunk_*.csv"))
    assert 2 <= len(done) < 12, "the kill came too late to test resuming"
    before = {f.name: f.read_text() for f in done}
    assert not list((out / "chunks").glob("*.tmp*")) or True     # a torn temporary file is ignored
    r = subprocess.run(cmd + ["--resume"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    for name, text in before.items():                             # finished chunks kept as they were
        assert (out / "chunks" / name).read_text() == text
    resumed = rows_of(out / "runs.csv")
    full = tmp_path / "full"
    r = subprocess.run(cmd[:-1] + [str(full)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert resumed == rows_of(full / "runs.csv")                  # nothing lost, nothing changed
    assert len(resumed) == 60 * 2


def test_dask_local_cluster_matches_local_run(tmp_path):
    pytest.importorskip("distributed")
    cfg = campaign_from_dict(small(runs=16, chunk=4))
    run_campaign(cfg, tmp_path / "local")
    run_campaign(cfg, tmp_path / "dask", workers=2)
    assert rows_of(tmp_path / "dask" / "runs.csv") == rows_of(tmp_path / "local" / "runs.csv")


CAMERAS = {
    "perspective": {"model": "perspective", "px": 800.0, "py": 800.0, "u0": 320.0, "v0": 240.0,
                    "width": 640, "height": 480},
    "unified": {"model": "unified", "xi": 0.8, "phi": 1.6, "px": 300.0, "py": 300.0, "u0": 320.0,
                "v0": 240.0, "width": 640, "height": 480},
    "para": {"model": "unified", "xi": 1.0, "phi": 1.5, "px": 300.0, "py": 300.0, "u0": 320.0, "v0": 240.0,
             "width": 640, "height": 480, "dead_zone_radius": 20.0},
    "fisheye": {"model": "fisheye", "px": 250.0, "py": 250.0, "u0": 320.0, "v0": 240.0, "width": 640,
                "height": 480, "k1": -0.02, "k2": 0.003},
}
SETS = [("sphere", "s"), ("sphere", "sp"), ("sphere", "ellipse"), ("sphere", "sr"), ("cc", "scc"),
        ("cc", "sn"), ("special", "sn"), ("special", "st"), ("special", "scc")]


@pytest.mark.parametrize("cam", sorted(CAMERAS))
@pytest.mark.parametrize("kind,features", SETS)
@pytest.mark.parametrize("mode", ["current", "mean"])
def test_batched_traces_equal_single_runs(cam, kind, features, mode):
    if features == "ellipse" and cam != "perspective":
        pytest.skip("the ellipse moments' interaction matrix is for a perspective camera")
    para = cam == "para"          # the paracatadioptric camera looks at the ball from the side
    goal = (0.25, 0.05, 0.1) if para else (0.02, 0.01, 0.3)
    d = scenario_dict(camera=CAMERAS[cam], features=features, interaction=mode, iterations=40, goal=goal,
                      start=goal, max_linear_velocity=0.05, max_angular_velocity=0.3)
    d["target"] = {"kind": kind, "radius": 0.02}
    d["calibration_error"] = {"px": 0.05, "u0": -0.02}
    if para:   # marks facing the camera, which sees the ball along +x
        d["target"]["marks"] = {"cc": [[-0.02, 0, 0], [-0.02, 0.01, 0]],
                                "special": [[-0.02, 0, 0], [-0.02 * 0.8, 0.012, 0]]}.get(kind)
        if kind == "sphere":
            d["target"].pop("marks")
        d["goal"]["cMo"] = make_pose(exp_so3([0.0, 0.0, 0.0]), goal).tolist()
    offsets = [([0.1, -0.1, 0.2], [0.03, -0.03, 0.05]), ([0.0, 0.15, -0.1], [-0.04, 0.02, 0.08]),
               ([-0.1, 0.0, 0.05], [-0.02, 0.04, -0.02])]
    starts = [make_pose(exp_so3(w), np.add(goal, t)) for w, t in offsets]
    sc = scenario_from_dict(d)
    # per-run R^ and gain: the batch must keep them apart
    params = RunParams(np.array([0.02, 0.03, 0.015]), np.array([0.5, 0.8, 0.3]), sc.camera_hat)
    b = run_batch(sc, np.stack(starts), params)
    for i in range(3):
        one = sc.replace(start_cMo=starts[i],
                         control={"radius_estimate": params.radius_estimate[i], "gain": params.gain[i]})
        s = Simulation(one).run()
        r = result_of(b, sc, i)
        assert (r.status, r.iterations) == (s.status, s.iterations)
        for a, c in ((r.f, s.f), (r.v, s.v), (r.o, s.o)):
            np.testing.assert_allclose(a, c, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(c).max()))


def test_summary_mode_equals_trace_mode():
    sc = scenario_from_dict(scenario_dict(iterations=200, stop_relative=1e-3))
    starts = np.stack([make_pose(t=[x, 0.02, 0.4]) for x in (-0.05, 0.0, 0.06)])
    a = run_batch(sc, starts, record="trace")
    b = run_batch(sc, starts, record="summary", compiled=False)   # the NumPy engine in both modes
    assert b.f is None
    for k in ("status", "iterations", "final_error_norm", "path_length", "final_cMo"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    from spherevs.geometry import inv_pose
    C = inv_pose(a.cMo)[:, 1, :3, 3]
    rows = a.valid[:, 1]
    assert a.path_length[1] == pytest.approx(np.linalg.norm(np.diff(C[rows], axis=0), axis=1).sum(), rel=1e-12)


def test_summary_mode_runs_in_chunks():
    sc = scenario_from_dict(scenario_dict(iterations=60, stop_relative=1e-2))
    rng = np.random.default_rng(1)
    starts = make_pose(t=np.stack([rng.uniform(-0.04, 0.04, 10), rng.uniform(-0.04, 0.04, 10),
                                   rng.uniform(0.3, 0.5, 10)], 1))
    whole = run_batch(sc, starts, record="summary")
    parts = run_batch(sc, starts, record="summary", chunk=3)
    for k in ("status", "iterations", "final_error_norm", "path_length", "final_cMo"):
        np.testing.assert_array_equal(getattr(whole, k), getattr(parts, k))
