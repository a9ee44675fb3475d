"""Six DOF in the loop: every target x feature set from the command line, loss of marks, Table I."""
import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from helpers import scenario_dict
from spherevs.cli import app
from spherevs.experiments.table1 import Table1Config, draw_starts, table1_scenario
from spherevs.geometry import exp_so3, make_pose
from spherevs.scenario import ScenarioError, scenario_from_dict
from spherevs.simulation import Simulation, result_of, run_batch
from test_scenario_cli import _toml

runner = CliRunner()
START = make_pose(exp_so3([0.3, -0.2, 0.4]), [0.05, -0.03, 0.45]).tolist()
SIZES = {"s": 3, "sp": 3, "ellipse": 5, "sr": 4, "sn": 6, "st": 6, "scc": 7}


def six_dof(kind, features, **control):
    d = scenario_dict(features=features, goal=(0.0, 0.0, 0.4), **control)
    d["target"] = {"kind": kind, "radius": 0.02}
    d["start"]["cMo"] = START
    return d


@pytest.mark.parametrize("kind", ["sphere", "cc", "special"])
@pytest.mark.parametrize("features", sorted(SIZES))
def test_every_target_and_feature_set_from_the_command_line(kind, features, tmp_path):
    d = six_dof(kind, features, iterations=400)
    p = tmp_path / "s.toml"
    p.write_text(_toml(d))
    r = runner.invoke(app, ["simulate", str(p), "--out", str(tmp_path / "o")])
    if kind == "sphere" and features in ("sn", "st", "scc"):
        assert r.exit_code == 2 and "control.features" in r.output
        return
    assert r.exit_code == 0, r.output
    head = (tmp_path / "o" / "trace.csv").read_text().splitlines()[0].split(",")
    n = SIZES[features]
    assert head[2:2 + 2 * n] == [f"s_{i}" for i in range(1, n + 1)] + [f"e_{i}" for i in range(1, n + 1)]
    data = np.loadtxt(tmp_path / "o" / "trace.csv", delimiter=",", skiprows=1)
    assert np.all(np.isfinite(data))
    # all converge from this start: the ball centre reaches the goal
    np.testing.assert_allclose(data[-1, -3:], [0, 0, 0.4], atol=1e-4)
    if features in ("sn", "st", "scc"):          # the six DOF: the goal orientation too
        # 400 steps of (1 - lambda T) = 0.98: 3.1e-4 of the start error
        assert np.linalg.norm(data[-1, 2 + n:2 + 2 * n]) < 1e-3 * np.linalg.norm(data[0, 2 + n:2 + 2 * n])


def test_sn_reaches_the_true_pose_with_modelling_and_calibration_errors():
    d = six_dof("special", "sn", iterations=1500, radius_estimate=0.04)
    d["calibration_error"] = {"px": -0.25, "py": 0.25, "u0": -0.47, "v0": 0.2}
    res = Simulation(scenario_from_dict(d)).run()
    np.testing.assert_allclose(res.cMo[-1], np.array(d["goal"]["cMo"], float), atol=1e-8)


def test_mark_leaving_the_view_ends_the_run():
    # the CC Table I start set: scc loses P1 on some starts, with the mark named in the reason
    cfg = Table1Config(runs=12, seed=3)
    starts = draw_starts(cfg, table1_scenario(cfg, "scc"))
    b = run_batch(table1_scenario(cfg, "scc"), starts, record="trace")
    lost = [r for r in b.reason if r]
    assert lost and all(r.startswith("mark P1 hidden") or r.startswith("mark P") for r in lost)
    i = next(i for i, r in enumerate(b.reason) if r)
    res = result_of(b, table1_scenario(cfg, "scc"), i)
    assert res.status == "target_lost" and np.all(np.isfinite(res.f)) and np.all(np.isfinite(res.v))


def test_invalid_root_is_reported_never_used():
    # P2 70 deg from P1: visible, but with p^x = 0.9 px its lifted ray falls outside the estimated
    # dome when the ball is seen head-on (r^2 <= sin^2 phi)
    R = 0.02
    a = math.radians(70.0)
    d = six_dof("special", "sn")
    d["target"]["marks"] = [[0.0, 0.0, -R], [R * math.sin(a), 0.0, -R * math.cos(a)]]
    d["calibration_error"] = {"px": -0.1}
    head_on = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.4], [0, 0, 0, 1]], float)
    d["start"]["cMo"] = head_on.tolist()
    with pytest.raises(ScenarioError, match=r"start\.cMo: mark P2 .*invalid eq-32 root"):
        scenario_from_dict(d)
    turned = make_pose(exp_so3([0.0, 0.6, 0.0]), [0.0, 0.0, 0.4])       # P2 turned towards the camera
    d["start"]["cMo"] = d["goal"]["cMo"] = turned.tolist()
    sc = scenario_from_dict(d)
    b = run_batch(sc, head_on[None])
    assert b.status[0] == 3 and b.reason[0] == "mark P2: invalid eq-32 root (r^2 <= sin^2 phi) at k=0"
    assert not b.valid.any()          # no row, no theta u from the invalid root


def test_start_with_hidden_mark_is_an_input_error():
    d = six_dof("special", "sn")
    d["start"]["cMo"] = make_pose(exp_so3([math.pi, 0, 0]), [0, 0, 0.4]).tolist()   # P1 on the far side
    with pytest.raises(ScenarioError, match=r"start\.cMo: mark P1 is hidden"):
        scenario_from_dict(d)


def test_marks_off_the_surface_are_an_input_error():
    d = six_dof("special", "sn")
    d["target"]["marks"] = [[0.0, 0.0, -0.0201], [0.0, 0.02, 0.0]]
    with pytest.raises(ScenarioError, match=r"target\.marks: P1"):
        scenario_from_dict(d)


def test_campaign_table1_command(tmp_path):
    r = runner.invoke(app, ["campaign", "table1", "--runs", "8", "--seed", "1", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    t = json.loads((tmp_path / "table1.json").read_text())
    assert set(t) == {"runs", "seed", "scc", "sn", "path_length_ratio_scc_over_sn"}
    assert t["runs"] == 8 and t["seed"] == 1
    assert set(t["scc"]) == {"failures", "mean_path_length_m"}
    assert t["sn"]["failures"] == 0 and 0.2 < t["sn"]["mean_path_length_m"] < 2.0
    assert (tmp_path / "table1_paths.png").exists()
    again = runner.invoke(app, ["campaign", "table1", "--runs", "8", "--seed", "1", "--out", str(tmp_path / "b")])
    assert again.exit_code == 0, again.output
    assert json.loads((tmp_path / "b" / "table1.json").read_text()) == t      # reproducible from the seed


def test_table1_starts_follow_the_distribution():
    cfg = Table1Config(runs=300, seed=5)
    sc = table1_scenario(cfg, "sn")
    starts = draw_starts(cfg, sc)
    from spherevs.geometry import inv_pose
    C = inv_pose(starts)[:, :3, 3]
    d = np.linalg.norm(C, axis=1)
    assert d.min() >= 0.4 and d.max() <= 0.9
    cos_a = -C[:, 2] / d
    assert cos_a.min() >= math.cos(math.radians(60)) - 1e-12
    uv = sc.camera.project(starts[:, :3, 3])
    assert uv[:, 0].min() >= 0 and uv[:, 0].max() <= 639 and uv[:, 1].max() <= 479
    assert np.std(uv[:, 0]) > 120          # spread over the image (uniform: 185 px)
