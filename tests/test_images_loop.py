"""The loop from pixels: render, measure, control, move — the same trace as the analytic loop."""
import numpy as np
import pytest
from typer.testing import CliRunner

from helpers import scenario_dict
from spherevs.cli import app
from spherevs.scenario import ScenarioError, scenario_from_dict
from spherevs.simulation import Simulation

runner = CliRunner()
UNIFIED = {"model": "unified", "xi": 0.8, "phi": 1.6, "px": 300.0, "py": 300.0, "u0": 320.0, "v0": 240.0,
           "width": 640, "height": 480}
PARA = {"model": "unified", "xi": 1.0, "phi": 1.5, "px": 300.0, "py": 300.0, "u0": 320.0, "v0": 240.0,
        "width": 640, "height": 480, "dead_zone_radius": 30.0}
FISHEYE = {"model": "fisheye", "px": 250.0, "py": 250.0, "u0": 320.0, "v0": 240.0, "width": 640,
           "height": 480, "k1": -0.02, "k2": 0.003}


@pytest.mark.parametrize("camera,start,goal,it", [
    (None, (0.1, -0.08, 0.48), (0.0, 0.0, 0.3), 250),
    (UNIFIED, (0.1, -0.05, 0.25), (0.03, 0.02, 0.2), 250),
    (PARA, (0.15, 0.30, 0.15), (0.30, 0.0, 0.05), 250),
    (FISHEYE, (0.25, 0.1, 0.3), (0.0, 0.0, 0.3), 250),
])
def test_image_loop_follows_the_analytic_loop(camera, start, goal, it):
    d = scenario_dict(camera=camera, start=start, goal=goal, iterations=it, radius=0.04 if camera is PARA else 0.02,
                      radius_estimate=0.04 if camera is PARA else 0.02)
    a = Simulation(scenario_from_dict(d)).run()
    d["images"] = {}
    b = Simulation(scenario_from_dict(d)).run()
    assert b.status == a.status == "max_iterations"
    assert b.f.shape == a.f.shape
    # the features from pixels track the analytic ones; the final ones agree to 1e-3
    assert np.max(np.abs(b.f[-1] - a.f[-1])) <= 1e-3 * np.abs(a.f[-1]).max()
    assert np.max(np.abs(b.f[0] - a.f[0])) <= 1e-3 * np.abs(a.f[0]).max()


def test_image_loop_six_dof_special_sphere():
    d = scenario_dict(features="sn", start=(0.03, -0.02, 0.42), goal=(0.0, 0.0, 0.4), iterations=150)
    d["target"] = {"kind": "special", "radius": 0.03}
    a = Simulation(scenario_from_dict(d)).run()
    d["images"] = {}
    b = Simulation(scenario_from_dict(d)).run()
    assert b.status == a.status
    # measured here: 6.4e-5 (s_z) and 1.7e-5 (theta u) of max|f|
    assert np.max(np.abs(b.f[-1] - a.f[-1])) <= 1e-3 * np.abs(a.f[-1]).max()
    assert np.max(np.abs(b.f[0] - a.f[0])) <= 1e-3 * np.abs(a.f[0]).max()


def test_images_table_is_validated():
    d = scenario_dict()
    d["images"] = {"noise_sigma": 2.0, "supersampling": 2}
    scenario_from_dict(d)
    d["images"] = {"glitter": 1}
    with pytest.raises(ScenarioError, match=r"images\.glitter"):
        scenario_from_dict(d)


def test_simulate_images_and_video(tmp_path):
    import tomllib  # noqa: F401
    from test_scenario_cli import _toml
    p = tmp_path / "s.toml"
    p.write_text(_toml(scenario_dict(iterations=30)))
    gif = tmp_path / "v.gif"
    r = runner.invoke(app, ["simulate", str(p), "--images", "--video", str(gif), "--out", str(tmp_path / "o")])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "o" / "trace.csv").exists() and gif.stat().st_size > 1000
    from PIL import Image
    im = Image.open(gif)
    assert im.size == (640, 480) and getattr(im, "n_frames", 1) > 5
    r = runner.invoke(app, ["simulate", str(p), "--video", str(tmp_path / "v.avi")])
    assert r.exit_code == 2 and "--video" in r.output


def test_balloon_with_marks_is_decided_before_the_limb_search(monkeypatch):
    """Fig 19's balloon: no sphere's limb fits it, and with marks the region result is kept when its edge
    is on the image edges, whatever a search would find; so the search is not run (it made a frame
    130 ms; the traces were the same bit for bit before and after)."""
    import importlib
    m = importlib.import_module("spherevs.imaging.measure")
    from spherevs.scenario import load_scenario
    from spherevs.simulation import observe_images
    sc = load_scenario("examples/fig19_balloon.toml")

    def no_search(*a, **k):
        raise AssertionError("limb search run")
    monkeypatch.setattr(m, "_search", no_search)
    img = observe_images(sc, np.stack([sc.start_cMo, sc.goal_cMo]))
    assert list(img.lost) == [0, 0] and np.isfinite(img.moments).all() and np.isfinite(img.marks).all()
