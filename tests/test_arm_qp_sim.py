"""The arm plant and the QP law in the closed loop (the scenario file, the CLI, Table I starts)."""
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from spherevs.cli import app
from spherevs.scenario import ScenarioError, load_scenario, scenario_from_dict
from spherevs.simulation import CONVERGED, Simulation, run_batch

pytest.importorskip("pinocchio")
pytest.importorskip("qpsolvers")

runner = CliRunner()
EXAMPLE = "examples/arm_ur5.toml"


def arm_dict(**plant):
    import tomllib
    with open(EXAMPLE, "rb") as fh:
        d = tomllib.load(fh)
    d["plant"].update(plant)
    return d


def test_arm_scenario_from_the_command_line(tmp_path):
    r = runner.invoke(app, ["simulate", EXAMPLE, "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["status"] == "converged" and s["final_error_norm"] <= 1e-4       # the example stops at 1e-4
    data = np.loadtxt(tmp_path / "trace.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(data[-1, -3:], [0, 0, 0.4], atol=1e-5)


def test_arm_follows_like_the_free_camera():
    sc = load_scenario(EXAMPLE)
    arm = Simulation(sc).run()
    free = Simulation(sc.replace(plant_config={"kind": "free"})).run()
    # the same law; the arm integrates q + q_dot T instead of expSE3(v T): second-order differences
    assert np.max(np.abs(arm.f[:50] - free.f[:50])) < 1e-2 * np.abs(free.f[:50]).max()
    np.testing.assert_allclose(arm.cMo[-1], free.cMo[-1], atol=1e-5)


def test_tight_joint_limits_classical_stops_qp_respects_them():
    sc = load_scenario(EXAMPLE)
    q0 = np.array(sc.plant_config["q0"])
    lim = [(q0 - 0.05).tolist(), (q0 + 0.05).tolist()]
    d = arm_dict(joint_position_limits=lim)
    d["control"]["law"] = "classical"
    res = Simulation(scenario_from_dict(d)).run()
    assert res.status == "joint_limit" and "cannot follow" in res.reason
    d["control"]["law"] = "qp"
    res = Simulation(scenario_from_dict(d)).run()           # the engine asserts the limits each step
    assert res.status in ("max_iterations", "joint_limit")
    assert res.status == "max_iterations" or res.iterations > 10


@pytest.mark.parametrize("plant,field", [({"kind": "hexapod"}, "plant.kind"), ({"q0": [0.0, 1.0]}, "plant.q0"),
                                         ({"colour": 1}, "plant.colour")])
def test_bad_plant_names_the_field(plant, field):
    with pytest.raises(ScenarioError, match=field.replace(".", r"\.")):
        scenario_from_dict(arm_dict(**plant))


def test_qp_law_saves_a_table1_start_that_scc_loses():
    from spherevs.experiments.table1 import Table1Config, draw_starts, table1_scenario
    cfg = Table1Config(runs=12)
    starts = draw_starts(cfg)
    classical = run_batch(table1_scenario(cfg, "scc"), starts, record="summary")
    lost = np.nonzero(classical.status != CONVERGED)[0]
    assert lost.size
    i = lost[:2]
    qp = run_batch(table1_scenario(cfg.replace(law="qp"), "scc"), starts[i], record="summary")
    assert np.all(qp.status == CONVERGED)
