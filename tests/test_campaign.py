"""Campaigns: config validation, rows = single runs, summary and plots, tables, local workers and a Dask
scheduler = local run (no server for local workers), --scheduler errors, batch = single."""
import csv
import importlib.util
import json
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from typer.testing import CliRunner

from helpers import scenario_dict
from spherevs.campaign import (campaign_figures, campaign_from_dict, chunk_draws, load, run_campaign, run_chunk,
                               summarise)
from spherevs.cli import app
from spherevs.geometry import exp_so3, make_pose
from spherevs.scenario import ScenarioError, scenario_from_dict
from spherevs.simulation import STATUSES, RunParams, Simulation, result_of, run_batch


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


def test_chunk_rows_are_the_single_runs_of_their_parameters():
    """Rows 9 and 12 (chunk 1) equal one scenario simulated alone with that run's start, R^, gain and
    calibration error; the grid gives run i point i mod 2; draws stay in their bounds."""
    sweep = {"radius_ratio": {"loguniform": [0.3, 3.0]}, "calibration_error.px": {"uniform": [-0.3, 0.3]},
             "gain": {"grid": [0.5, 1.0]}}
    cfg = campaign_from_dict(small(**sweep))
    rows = run_chunk(cfg, 1)
    assert [r["run"] for r in rows[:8]] == list(range(8, 16))
    assert [r["gain"] for r in rows if r["features"] == "s"] == [0.5, 1.0] * 4
    rr = np.array([r["radius_ratio"] for r in rows])
    assert rr.min() >= 0.3 and rr.max() <= 3.0
    _, starts, _, _ = chunk_draws(cfg, 1)
    R = 0.02
    for r in rows:
        if r["run"] not in (9, 12):
            continue
        j = r["run"] - 8
        one = scenario_from_dict({**scenario_dict(goal=(0.02, 0.01, 0.3), iterations=300, stop_relative=1e-3,
                                                  features=r["features"], gain=r["gain"],
                                                  radius_estimate=R * r["radius_ratio"]),
                                  "calibration_error": {"px": r["calibration_error.px"]}})
        res = Simulation(one.replace(start_cMo=starts[j])).run()
        s = res.summary()
        assert (s["status"], s["iterations"]) == (r["status"], r["iterations"])
        assert s["final_error_norm"] == pytest.approx(r["final_error"], rel=1e-9, abs=1e-15)
        C = np.linalg.inv(starts[j])[:3, 3]
        assert (r["start_x"], r["start_y"], r["start_z"]) == pytest.approx(tuple(C), abs=1e-12)


def test_campaign_files_summary_and_plots(tmp_path):
    d = small(runs=12, chunk=6, radius_ratio={"loguniform": [0.3, 3.0]}, noise_px={"uniform": [0.0, 0.3]})
    d["campaign"]["features"] = ["s"]
    cfg = campaign_from_dict(d)
    s = run_campaign(cfg, tmp_path)
    rows = rows_of(tmp_path / "runs.csv")
    assert len(rows) == 12 and {r["features"] for r in rows} == {"s"}
    ok = np.mean([int(r["success"]) for r in rows])
    assert s["features"]["s"]["success_rate"] == pytest.approx(ok)
    assert s["runs"] == 12 and s["features"]["s"]["runs"] == 12
    assert (tmp_path / "summary.md").read_text().startswith("# Campaign")
    assert json.loads((tmp_path / "summary.json").read_text()) == s
    for name in ("robustness_s_radius_ratio.png", "domain_s.png", "robustness_map_s.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_summary_counts_the_rows_it_reads():
    cfg = campaign_from_dict(small(runs=24, chunk=8))
    rows = [{"radius_ratio": 1.0, "calibration_error.px": 0.0, "gain": 0.5, "noise_px": 0.0, "run": i,
             "features": "s", "success": int(i % 3 == 0), "iterations": 10 + i, "path_length_m": 0.1,
             "start_x": 0.0, "start_y": 0.0, "start_z": 0.0, "status": "converged" if i % 3 == 0 else
             "max_iterations", "reason": ""} for i in range(5)]
    s = summarise(cfg, rows)
    assert s["runs"] == 5 and s["runs_configured"] == 24
    f = s["features"]["s"]
    assert f["runs"] == 5 and f["failures"] == 3 and f["success_rate"] == pytest.approx(2 / 5)
    assert f["mean_iterations_to_converge"] == pytest.approx((10 + 13) / 2)
    assert f["failure_reasons"] == {"max_iterations": 3} and "sp" not in s["features"]


def test_log_uniform_sweeps_are_drawn_on_log_axes():
    d = small(radius_ratio={"loguniform": [0.01, 10.0]}, gain={"uniform": [0.1, 1.0]})
    d["campaign"]["features"] = ["s"]
    cfg = campaign_from_dict(d)
    rng = np.random.default_rng(0)
    ratio = np.exp(rng.uniform(np.log(0.01), np.log(10.0), 200))
    rows = [{"radius_ratio": x, "gain": g, "run": i, "features": "s", "success": int(x > 0.3),
             "iterations": 5, "path_length_m": 0.1, "start_x": 0.0, "start_y": 0.0, "start_z": i * 1e-3,
             "status": "converged" if x > 0.3 else "diverged", "reason": ""}
            for i, (x, g) in enumerate(zip(ratio, rng.uniform(0.1, 1.0, 200)))]
    figs = campaign_figures(cfg, rows)
    ax = figs["robustness_map_s.png"].axes[0]
    assert ax.get_xscale() == "log" and ax.get_yscale() == "linear"
    failed = ax.collections[1].get_offsets()[:, 0]
    assert len(failed) == (ratio <= 0.3).sum() and failed.min() >= 0.01
    # on the log axis the failures (ratio 0.01-0.3) spread over half the width; on a linear axis from 0
    # to 10 all of them would sit within 3 % of the left edge
    xpix = ax.transData.transform(np.stack([failed, np.full_like(failed, 0.5)], 1))[:, 0]
    x0, x1 = ax.transData.transform([[0.01, 0.5], [10.0, 0.5]])[:, 0]
    assert (xpix.max() - xpix.min()) / (x1 - x0) > 0.3
    assert figs["robustness_s_radius_ratio.png"].axes[0].get_xscale() == "log"
    assert figs["robustness_s_gain.png"].axes[0].get_xscale() == "linear"


def test_load_gives_typed_columns(tmp_path):
    pd = pytest.importorskip("pandas")
    d = small(runs=6, chunk=3, gain={"grid": [0.5, 1.0]})
    d["campaign"]["features"] = ["s"]
    run_campaign(campaign_from_dict(d), tmp_path, plots=False)
    raw = rows_of(tmp_path / "runs.csv")
    frames = [load(tmp_path)]
    if importlib.util.find_spec("pyarrow"):
        assert (tmp_path / "runs.parquet").is_file()
        frames.append(load(tmp_path, prefer="csv"))
    for df in frames:
        assert len(df) == len(raw) == 6
        for c in ("run", "chunk", "success", "iterations"):
            assert df[c].dtype == np.int64
            assert df[c].tolist() == [int(r[c]) for r in raw]
        for c in ("gain", "final_error", "start_z"):
            assert df[c].dtype == np.float64
            assert df[c].tolist() == [float(r[c]) for r in raw]
        assert isinstance(df["status"].dtype, pd.CategoricalDtype)
        assert list(df["status"].cat.categories) == list(STATUSES)
        assert df["status"].astype(str).tolist() == [r["status"] for r in raw]
    if len(frames) == 2:
        pd.testing.assert_frame_equal(frames[0], frames[1])


def _listening(procs):
    """(pid, port) of every listening inet socket of the given processes."""
    out = []
    for p in procs:
        try:
            out += [(p.pid, c.laddr.port) for c in p.net_connections(kind="inet") if c.status == "LISTEN"]
        except Exception:                    # noqa: BLE001 (a worker that already ended)
            pass
    return out


def test_local_workers_match_local_run_and_bind_no_socket(tmp_path):
    psutil = pytest.importorskip("psutil")
    cfg = campaign_from_dict(small(runs=8, chunk=4, noise_px={"uniform": [0.0, 0.3]}))
    run_campaign(cfg, tmp_path / "local", plots=False)
    seen = []
    me = psutil.Process()

    def watch(done, total):
        kids = me.children(recursive=True)
        seen.append((len(kids), _listening([me, *kids])))
    run_campaign(cfg, tmp_path / "pool", workers=2, plots=False, progress=watch)
    assert (tmp_path / "pool" / "runs.csv").read_bytes() == (tmp_path / "local" / "runs.csv").read_bytes()
    assert any(n >= 1 for n, _ in seen)              # the workers were watched while they ran
    assert all(not ports for _, ports in seen)       # no dashboard (8787), no scheduler: nothing listens


def test_dask_scheduler_matches_local_run(tmp_path):
    pytest.importorskip("distributed")
    from distributed import LocalCluster
    cfg = campaign_from_dict(small(runs=8, chunk=4))
    run_campaign(cfg, tmp_path / "local", plots=False)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp", host="127.0.0.1",
                      dashboard_address="127.0.0.1:0") as cluster:
        run_campaign(cfg, tmp_path / "dask", scheduler=cluster.scheduler_address, plots=False)
    assert (tmp_path / "dask" / "runs.csv").read_bytes() == (tmp_path / "local" / "runs.csv").read_bytes()


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("args,what", [
    (["--scheduler", "not an address"], "--scheduler"),
    (["--scheduler", "tcp://127.0.0.1:99999"], "--scheduler"),
    (["--scheduler", "http://127.0.0.1:8786"], "--scheduler"),
    (["--scheduler", "tcp://127.0.0.1:8786", "--workers", "2"], "--workers"),
    (["--workers", "two"], "--workers"),
    (["--workers", "100000"], "--workers"),
    (["--tls-ca-file", "ca.pem"], "--tls-cert"),
    (["--scheduler", "tcp://127.0.0.1:8786", "--tls-ca-file", "x", "--tls-cert", "x", "--tls-key", "x"],
     "--tls-ca-file"),
])
def test_bad_cluster_options_exit_2_one_line(args, what, tmp_path):
    p = tmp_path / "c.toml"
    p.write_text(_campaign_toml(small(runs=4, chunk=2)))
    r = CliRunner().invoke(app, ["campaign", str(p), "--out", str(tmp_path / "o"), *args])
    assert r.exit_code == 2, r.output
    assert len(r.stderr.strip().splitlines()) == 1 and what in r.stderr, r.stderr


def test_unreachable_scheduler_is_one_line(tmp_path):
    pytest.importorskip("distributed")
    p = tmp_path / "c.toml"
    p.write_text(_campaign_toml(small(runs=4, chunk=2)))
    cmd = [sys.executable, "-m", "spherevs.cli", "campaign", str(p), "--out", str(tmp_path / "o"),
           "--scheduler", f"tcp://127.0.0.1:{_free_port()}"]
    t0 = time.monotonic()
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    elapsed = time.monotonic() - t0
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "cannot connect" in r.stderr, r.stderr
    print(f"unreachable scheduler reported in {elapsed:.1f} s")


def test_scheduler_over_tls(tmp_path):
    pytest.importorskip("distributed")
    pytest.importorskip("cryptography")
    from distributed import LocalCluster
    from distributed.security import Security
    sec = Security.temporary()
    files = {}
    for name, pem in (("ca", sec.tls_ca_file), ("cert", sec.tls_client_cert), ("key", sec.tls_client_key)):
        files[name] = tmp_path / f"{name}.pem"
        files[name].write_text(pem)
    p = tmp_path / "c.toml"
    d = small(runs=4, chunk=2)
    d["campaign"]["features"] = ["s"]
    p.write_text(_campaign_toml(d))
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tls", host="127.0.0.1", security=sec,
                      dashboard_address="127.0.0.1:0") as cluster:
        assert cluster.scheduler_address.startswith("tls://")
        base = ["campaign", str(p), "--no-plots", "--scheduler", cluster.scheduler_address]
        plain = CliRunner().invoke(app, base[:-1] + [cluster.scheduler_address.replace("tls://", "tcp://"),
                                                     "--out", str(tmp_path / "plain")])
        assert plain.exit_code == 2                        # no credentials: refused, one line
        assert len(plain.stderr.strip().splitlines()) == 1
        r = CliRunner().invoke(app, base + ["--out", str(tmp_path / "tls"), "--tls-ca-file", str(files["ca"]),
                                            "--tls-cert", str(files["cert"]), "--tls-key", str(files["key"])])
        assert r.exit_code == 0, r.output
    run_campaign(campaign_from_dict(d), tmp_path / "local", plots=False)
    assert (tmp_path / "tls" / "runs.csv").read_bytes() == (tmp_path / "local" / "runs.csv").read_bytes()


def _campaign_toml(d):
    from test_campaign_faults import to_toml
    return to_toml(d)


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
    a = run_batch(sc, starts, record="trace", compiled=False)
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


def test_campaign_summary_shows_itself_in_a_notebook(tmp_path):
    from spherevs.campaign import CampaignSummary
    s = CampaignSummary({"runs": 3, "features": {"s": {"success_rate": 0.5, "failures": 1}}}, tmp_path)
    html = s._repr_html_()
    assert "<table>" in html and "features.s.success_rate" in html and "0.5" in html
    assert s["runs"] == 3 and s.folder == tmp_path


def test_summary_tells_slow_runs_from_failures():
    from spherevs.campaign import campaign_from_dict, summarise
    cfg = campaign_from_dict({"campaign": {"runs": 4, "seed": 0},
                              "scenario": {"camera": {"model": "perspective", "px": 800.0, "py": 800.0,
                                                      "u0": 320.0, "v0": 240.0},
                                           "target": {"kind": "sphere", "radius": 0.02},
                                           "control": {"gain": 0.5, "radius_estimate": 0.02},
                                           "start": {"cMo": [[1, 0, 0, 0.05], [0, 1, 0, 0], [0, 0, 1, 0.5],
                                                             [0, 0, 0, 1]]},
                                           "goal": {"cMo": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.4],
                                                            [0, 0, 0, 1]]}}})
    base = {"chunk": 0, "features": "s", "start_x": 0.0, "start_y": 0.0, "start_z": 0.0, "iterations": 10,
            "path_length_m": 0.1, "reason": ""}
    rows = [dict(base, run=0, status="converged", success=1), dict(base, run=1, status="max_iterations", success=0),
            dict(base, run=2, status="max_iterations", success=0),
            dict(base, run=3, status="target_lost", success=0, reason="sphere outside the image at k=3")]
    d = summarise(cfg, rows)["features"]["s"]
    assert (d["failures"], d["slow"], d["failed"]) == (3, 2, 1)
    assert d["statuses"] == {"converged": 1, "max_iterations": 2, "target_lost": 1}
