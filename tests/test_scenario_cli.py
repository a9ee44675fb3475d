"""Scenario validation (errors name the field) and the command line contracts."""
import json
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from helpers import scenario_dict
from spherevs.cli import app
from spherevs.scenario import ScenarioError, scenario_from_dict

runner = CliRunner()


def _toml(d):
    def val(v):
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, bool):
            return "true" if v else "false"
        return repr(v) if not isinstance(v, list) else "[" + ", ".join(val(x) for x in v) + "]"
    out = []
    for sec, tab in d.items():
        out.append(f"[{sec}]")
        out += [f"{k} = {val(v)}" for k, v in tab.items()]
    return "\n".join(out) + "\n"


BAD = [
    (("target", "radius"), -0.02, "target.radius"),
    (("control", "radius_estimate"), 0.0, "control.radius_estimate"),
    (("camera", "px"), -800.0, "camera.px"),
    (("camera", "py"), 0.0, "camera.py"),
    (("camera", "model"), "orthographic", "camera.model"),
    (("control", "features"), "st", "control.features"),
    (("control", "interaction"), "average", "control.interaction"),
    (("control", "gain"), "fast", "control.gain"),
    (("start", "cMo"), [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "start.cMo"),
    (("start", "cMo"), [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.5], [0, 0, 0, 1]], "start.cMo"),
    (("start", "cMo"), [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.01], [0, 0, 0, 1]], "start.cMo"),   # inside
    (("start", "cMo"), [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, -0.5], [0, 0, 0, 1]], "start.cMo"),   # behind
    (("goal", "cMo"), [[1, 0, 0, 0.3], [0, 1, 0, 0], [0, 0, 1, 0.3], [0, 0, 0, 1]], "goal.cMo"),    # out of view
]


@pytest.mark.parametrize("where,value,field", BAD)
def test_bad_input_names_the_field(where, value, field, tmp_path):
    d = scenario_dict()
    d[where[0]][where[1]] = value
    with pytest.raises(ScenarioError, match=field.replace(".", r"\.")):
        scenario_from_dict(d)
    p = tmp_path / "bad.toml"
    p.write_text(_toml(d))
    r = runner.invoke(app, ["simulate", str(p), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2
    msg = r.stderr.strip() if hasattr(r, "stderr") else r.output.strip()
    assert field in msg and len(msg.splitlines()) == 1 and "Traceback" not in r.output


def test_xi_out_of_range_and_crossing():
    cam = {"model": "unified", "xi": 1.2, "phi": 2.0, "px": 300.0, "py": 300.0, "u0": 320.0, "v0": 240.0}
    with pytest.raises(ScenarioError, match=r"camera\.xi"):
        scenario_from_dict(scenario_dict(camera=cam))
    cam["xi"] = 0.5
    # sphere centre behind the camera, contour crossing msz + xi <= 0
    d = scenario_dict(camera=cam, start=(0.0, 0.0, -0.3))
    with pytest.raises(ScenarioError, match=r"start\.cMo.*behind"):
        scenario_from_dict(d)


def test_estimated_focal_negative_is_a_warning():
    d = scenario_dict()
    d["calibration_error"] = {"px": -1.5}
    with pytest.warns(UserWarning, match="calibration_error.px"):
        scenario_from_dict(d)


@pytest.mark.parametrize("features", ["s", "sp", "sr", "ellipse"])
def test_qp_law_with_a_3dof_set_and_no_twist_bound_is_a_warning(features):
    """README, Status: the QP law leaves a 3-DOF set's unobserved directions almost free; with both twist
    bounds set there is no warning, and the hard bound rows keep every applied twist inside them."""
    import warnings
    from spherevs.simulation import run_batch
    with pytest.warns(UserWarning, match=f"control.law: 'qp' with the 3-DOF set '{features}'"):
        scenario_from_dict(scenario_dict(features=features, law="qp"))
    with pytest.warns(UserWarning, match="control.law"):
        scenario_from_dict(scenario_dict(features=features, law="qp", max_linear_velocity=0.5))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sc = scenario_from_dict(scenario_dict(features=features, law="qp", margin_px=60.0, iterations=60,
                                              max_linear_velocity=0.05, max_angular_velocity=0.2))
        scenario_from_dict(scenario_dict(features=features))             # the classical law: none
    starts = np.repeat(sc.start_cMo[None], 4, 0)
    starts[:, :3, 3] += np.random.default_rng(3).uniform(-0.06, 0.06, (4, 3)) * [1, 1, 0.5]
    v = run_batch(sc, starts, record="trace", compiled=False).v
    assert np.nanmax(np.abs(v[..., :3])) <= 0.05 + 1e-9 and np.nanmax(np.abs(v[..., 3:])) <= 0.2 + 1e-9
    assert np.nanmax(np.abs(v[..., :3])) > 0.04                          # the bound is met, not idle


def test_simulate_writes_contract_files(tmp_path):
    p = tmp_path / "s.toml"
    d = scenario_dict(features="sp", iterations=50)
    d["calibration_error"] = {"px": 0.35}
    p.write_text(_toml(d))
    r = runner.invoke(app, ["simulate", str(p), "--out", str(tmp_path / "out")])
    assert r.exit_code == 0, r.output
    lines = (tmp_path / "out" / "trace.csv").read_text().splitlines()
    head = lines[0].split(",")
    assert head == ["k", "t", "s_1", "s_2", "s_3", "e_1", "e_2", "e_3", "v_x", "v_y", "v_z", "w_x", "w_y",
                    "w_z", "o_x", "o_y", "o_z"]
    assert len(lines) == 1 + 51
    row = lines[2].split(",")
    assert row[0] == "1" and len(row[2].replace("-", "").replace(".", "").lstrip("0")) >= 12
    summ = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summ["status"] == "max_iterations" and summ["iterations"] == 50 and summ["reason"] is None
    data = np.loadtxt(tmp_path / "out" / "trace.csv", delimiter=",", skiprows=1)
    assert np.isclose(summ["final_error_norm"], np.linalg.norm(data[-1, 5:8]))
    np.testing.assert_allclose(data[0, 14:17], [0.1, -0.08, 0.48])


def test_console_script_entry_point(tmp_path):
    r = subprocess.run([sys.executable, "-m", "spherevs.cli", "simulate", str(tmp_path / "missing.toml")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "cannot read" in r.stderr and "Traceback" not in r.stderr


def test_bench_json_keys():
    r = runner.invoke(app, ["bench", "--json", "--quick"])
    assert r.exit_code == 0
    d = json.loads(r.stdout)
    assert d["step_us"]["3dof"] > 0 and d["baseline_us"]["numpy"]["3dof"] > 0


def test_stability_command(tmp_path):
    d = scenario_dict(start=(0.12, -0.08, 0.8), goal=(0, 0, 0.4))
    d["calibration_error"] = {"px": 0.35, "py": -0.47, "u0": -0.25, "v0": 0.57}
    p = tmp_path / "s.toml"
    p.write_text(_toml(d))
    r = runner.invoke(app, ["stability", str(p), "--json"])
    assert r.exit_code == 0, r.output
    rep = json.loads(r.stdout)
    np.testing.assert_allclose([z["re"] for z in rep["E_star_model"]["eigenvalues"]], [0.8949, 1.0024, 1.0531],
                               atol=1e-4)
    assert rep["locally_stable"] is True


def test_adaptive_gain_keys():
    d = scenario_dict(gain_zero=2.0, gain_inf=0.5, gain_slope=30.0)
    sc = scenario_from_dict(d)
    assert sc.control.adaptive_gain.gain_zero == 2.0
    d = scenario_dict(gain_zero=0.1, gain_inf=0.5, gain_slope=30.0)
    with pytest.raises(ScenarioError, match=r"control\.gain_zero"):
        scenario_from_dict(d)
    with pytest.raises(ScenarioError, match=r"control\.gain_slope"):
        scenario_from_dict(scenario_dict(gain_zero=2.0, gain_inf=0.5))
