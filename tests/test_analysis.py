"""Section IV: eigenvalues, E*, the exact linearisation."""
import warnings

import numpy as np
import pytest

from helpers import scenario_dict
from spherevs import analysis
from spherevs.cameras import PerspectiveCamera, UnifiedCamera
from spherevs.features import interaction_s
from spherevs.measurement import controller_measurement, image_sphere
from spherevs.scenario import scenario_from_dict

R = 0.02
CAM = PerspectiveCamera(800.0, 800.0, 320.0, 240.0)


def test_modeling_eigenvalues_spec_example():
    s = np.array([0, 0, 0.4 / R])
    np.testing.assert_allclose(analysis.modeling_eigenvalues(s, R, 10 * R), [1.5294117647, 1.5294117647, 10], rtol=1e-9)
    np.testing.assert_allclose(analysis.modeling_eigenvalues(s, R, 0.1 * R), [0.1, 0.1014377, 0.1014377], rtol=1e-6)   # derivations §7.2: {0.1, 0.1014 (x2)}


def test_e_star_paper_errors_match_spec():
    hat = CAM.with_errors(px=0.35, py=-0.47, u0=-0.25, v0=0.57)
    E, ev = analysis.e_star_perspective(CAM, hat, R, np.array([0, 0, 0.4]))
    np.testing.assert_allclose(ev, [0.894857, 1.002401, 1.053138], atol=1e-6)


def test_eq23_closed_form():
    hat = CAM.with_errors(px=0.2, py=0.1, u0=0.05, v0=-0.03)
    O = np.array([0, 0, 0.4])
    E, _ = analysis.e_star_perspective(CAM, hat, R, O)
    s = O / R
    Es = E @ s
    rh2 = 1 / (Es @ Es)
    c = rh2 / (rh2 + R * R)
    M = c * (R * R * np.outer(Es, Es) + np.eye(3)) @ E \
        - R * R * c * (np.outer(Es, s) - (s @ Es) * np.eye(3)) @ E          # eq (23), derivations §11.1
    ref = interaction_s(s, R) @ np.linalg.pinv(interaction_s(Es, R)) @ E
    np.testing.assert_allclose(M, ref, atol=1e-12)


@pytest.mark.parametrize("err", [{"u0": 1e-4}, {"v0": -1e-4}, {"px": 1e-4, "py": 1e-4}])
def test_e_star_is_first_order_of_estimated_features(err):
    O = np.array([0, 0, 0.4])
    hat = CAM.with_errors(**err)
    E, _ = analysis.e_star_perspective(CAM, hat, R, O)
    s_hat, _ = controller_measurement(image_sphere(CAM, O, R), hat)
    s = O / R
    d_true, d_model = s_hat - s, E @ s - s
    assert np.linalg.norm(d_true - d_model) < 1e-3 * np.linalg.norm(d_true)


def test_true_linearisation_detects_negative_focal():
    d = scenario_dict(start=(0.12, -0.08, 0.8), goal=(0, 0, 0.4))
    d["calibration_error"] = {"px": -1.9}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rep = analysis.stability_report(scenario_from_dict(d))
    assert rep.e_star_eigenvalues.min() > 0        # E* cannot show it (derivations §11.1)
    assert rep.true_eigenvalues.real.min() < -1.0
    assert not rep.locally_stable


def test_true_linearisation_ideal_and_modeling():
    d = scenario_dict(goal=(0.05, -0.03, 0.4), radius_estimate=10 * R)
    ev = analysis.true_linearisation(scenario_from_dict(d)).real
    s = np.array([0.05, -0.03, 0.4]) / R
    np.testing.assert_allclose(np.sort(ev), analysis.modeling_eigenvalues(s, R, 10 * R), rtol=1e-6)


def test_para_focal_eigenvalues():
    cam = UnifiedCamera(300.0, 300.0, 320.0, 240.0, xi=1.0, phi=1.5)
    for af in (-0.4, 0.5):
        _, ev = analysis.e_star_paracatadioptric(cam, cam.with_errors(px=af, py=af), 0.04, 5.0)
        a, b = analysis.para_focal_eigenvalues_closed_form(0.04, 5.0, af)
        np.testing.assert_allclose(ev, np.sort([a, b, b]), atol=1e-12)


# --- the exact linearisation for every set and camera (issue 11 item 4) ---------------------------

import json
import math

from typer.testing import CliRunner

from spherevs.cli import app
from spherevs.simulation import move_camera, run_batch

PARA = {"model": "unified", "xi": 1.0, "phi": 1.5, "px": 300.0, "py": 300.0, "u0": 320.0, "v0": 240.0,
        "width": 640, "height": 480, "dead_zone_radius": 30.0}
FISHEYE = {"model": "fisheye", "px": 250.0, "py": 250.0, "u0": 320.0, "v0": 240.0, "width": 640,
           "height": 480, "k1": -0.02, "k2": 0.003}
CAMERAS = {"perspective": None, "unified_0.5": {**PARA, "xi": 0.5, "dead_zone_radius": 0.0},
           "paracatadioptric": {**PARA, "dead_zone_radius": 0.0}, "fisheye": FISHEYE}
ERRORS = {"px": 0.1, "py": -0.08, "u0": 0.03, "v0": -0.04}


def _strict_json(text):
    def no_constant(name):
        raise AssertionError(f"not strict JSON: {name}")
    return json.loads(text, parse_constant=no_constant)


def _simulated_modes(sc, n_runs=8, steps=6, offset=1e-6, seed=1):
    """Independent route: run the real closed loop (run_batch) from tiny random offsets of the goal
    pose, fit the one-step map e_(k+1) = M e_k by least squares over all runs and steps, and return
    the continuous-time modes (1 - eig(M)) / (lambda T)."""
    rng = np.random.default_rng(seed)
    starts = move_camera(np.broadcast_to(sc.goal_cMo, (n_runs, 4, 4)), rng.normal(size=(n_runs, 6)) * offset, 1.0)
    b = run_batch(sc, starts, record="trace", compiled=False)
    assert b.valid.all()
    X, Y = b.e[:-1].reshape(-1, b.e.shape[-1]), b.e[1:].reshape(-1, b.e.shape[-1])
    Mt = np.linalg.lstsq(X, Y, rcond=None)[0]
    g = (1 - np.linalg.eigvals(Mt.T)) / (sc.control.gain * sc.control.period)
    return g[np.lexsort((g.imag, g.real))]


def _fisheye_cc(**control):
    d = scenario_dict(camera=FISHEYE, radius=0.095, start=(0.05, -0.03, 0.7), goal=(0.0, 0.0, 0.6),
                      radius_estimate=0.19, features="sn", **control)
    d["target"] = {"kind": "cc", "radius": 0.095}
    d["calibration_error"] = {"px": -0.25, "py": 0.25, "u0": -0.3, "v0": 0.2}
    return scenario_from_dict(d)


def test_fisheye_cc_with_calibration_errors_is_not_the_error_free_spectrum():
    sc = _fisheye_cc(gain=5.0, iterations=6)
    rep = analysis.stability_report(sc)
    # the error-free eigenvalues of eq (41) with R^ = 2R are 1 (x3) and 2 (x3) ...
    np.testing.assert_allclose(np.sort(rep.modeling_numeric.real), [1, 1, 1, 2, 2, 2], atol=1e-9)
    # ... the loop's are not: calibration errors and the fisheye model move (and rotate) them
    assert np.max(np.abs(rep.modes - np.array([1, 1, 1, 2, 2, 2]))) > 0.3
    assert np.max(np.abs(rep.modes.imag)) > 0.1
    # independent route: the per-step contraction of the simulated loop near the goal
    np.testing.assert_allclose(rep.modes, _simulated_modes(sc), rtol=1e-4, atol=1e-5)
    assert rep.locally_stable and rep.discrete_stable


@pytest.mark.parametrize("h2, modes", [("paper", [0.807 - 0.309j, 0.807 + 0.309j, 2.894]),
                                       ("lambda_min", [0.917, 1.284, 2.471])])
def test_fig10_errors_linearisation_depends_on_h2(h2, modes):
    """derivations §11.1: under the Fig 10 errors the two h2 forms give different closed loops."""
    d = scenario_dict(start=(0.12, -0.08, 0.8), goal=(0, 0, 0.4), gain=5.0, iterations=6, h2=h2)
    d["calibration_error"] = {"px": 0.35, "py": -0.47, "u0": -0.25, "v0": 0.57}
    sc = scenario_from_dict(d)
    rep = analysis.stability_report(sc)
    np.testing.assert_allclose(rep.modes, modes, atol=2e-3)
    np.testing.assert_allclose(rep.modes, _simulated_modes(sc), rtol=1e-4, atol=1e-5)
    # the E* model does not depend on h2 and is real
    np.testing.assert_allclose(rep.e_star_model_eigenvalues, [0.894857, 1.002401, 1.053138], atol=1e-6)


def test_sp_goal_at_theta_pi_is_stable_and_the_loop_converges():
    """The theta difference is wrapped (not the derivative): theta* = pi gave {-0.885, 1, 1}."""
    d = scenario_dict(camera=PARA, radius=0.04, start=(0.15, 0.30, 0.15), goal=(-0.30, 0.0, 0.05),
                      features="sp", gain=0.5, iterations=1500, stop_relative=1e-6)
    sc = scenario_from_dict(d)
    rep = analysis.stability_report(sc)
    assert abs(rep.goal_features[1]) == pytest.approx(math.pi)
    np.testing.assert_allclose(rep.modes, [1, 1, 1], atol=1e-6)
    assert rep.locally_stable
    b = run_batch(sc, record="summary", compiled=False)      # independent route: the loop itself
    assert b.status[0] == 1                                   # converged
    np.testing.assert_allclose(b.final_cMo[0][:3, 3], [-0.30, 0.0, 0.05], atol=1e-5)   # 3 DOF: the centre


def _any_scenario(camera, features, kind, errors, R_hat_ratio=2.0):
    goal = (0.05, -0.03, 0.4)
    d = scenario_dict(camera=CAMERAS[camera], start=(0.06, -0.02, 0.42), goal=goal, features=features,
                      radius_estimate=0.02 * R_hat_ratio)
    d["target"] = {"kind": kind, "radius": 0.02}
    if errors:
        d["calibration_error"] = dict(ERRORS)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return scenario_from_dict(d)


CASES = ([(cam, f, "sphere") for cam in CAMERAS for f in ("s", "sp", "sr")] + [("perspective", "ellipse", "sphere")]
         + [(cam, f, k) for cam in CAMERAS for f in ("sn", "st", "scc") for k in ("cc", "special")])


@pytest.mark.parametrize("camera, features, kind", CASES)
def test_every_set_and_camera_gets_a_report(camera, features, kind):
    # without calibration errors the exact linearisation is the closed form of the modelling error
    rep = analysis.stability_report(_any_scenario(camera, features, kind, errors=False))
    a, b = rep.modeling_closed_form
    want = [a, a, a, b, b, b] if rep.rank == 6 else [a, b, b]
    np.testing.assert_allclose(np.sort(rep.modes.real), np.sort(want), rtol=1e-6)
    np.testing.assert_allclose(rep.modes.imag, 0, atol=1e-6)
    assert rep.constraint_eigenvalues.size == rep.true_eigenvalues.size - rep.rank
    np.testing.assert_allclose(rep.constraint_eigenvalues, 0, atol=1e-6)     # redundant sets only
    # with calibration errors: a full report, strict JSON, labels of the set
    rep = analysis.stability_report(_any_scenario(camera, features, kind, errors=True))
    d = _strict_json(rep.json())
    assert d["labels"] == list(rep.labels) and d["features"] == features
    assert len(d["true_linearisation"]["eigenvalues"]) == rep.rank
    assert all(set(z) == {"re", "im"} for z in d["true_linearisation"]["eigenvalues"])
    words = set(d["modeling_error_only"]["closed_form"])
    assert words == ({"translation_x3", "rotation_x3"} if rep.rank == 6 else {"along_s", "orthogonal_to_s_x2"})
    assert "eigenvalues of A" in rep.text()


def test_json_is_strict_when_the_discrete_loop_does_not_contract():
    # lambda T gamma = 2.4 > 2: the continuous loop is stable, the sampled one is not
    sc = scenario_from_dict(scenario_dict(goal=(0, 0, 0.4), gain=60.0))
    rep = analysis.stability_report(sc)
    assert rep.locally_stable and not rep.discrete_stable
    d = _strict_json(rep.json())
    assert d["true_linearisation"]["iterations_per_decade"] is None
    assert "does NOT contract" in rep.text()


def test_stability_command_text_and_json(tmp_path):
    from test_scenario_cli import _toml
    p = tmp_path / "s.toml"
    d = scenario_dict(camera=FISHEYE, radius=0.095, start=(0.05, -0.03, 0.7), goal=(0.0, 0.0, 0.6),
                      radius_estimate=0.19, features="sn")
    d["target"] = {"kind": "cc", "radius": 0.095}
    d["calibration_error"] = {"px": -0.25, "py": 0.25, "u0": -0.3, "v0": 0.2}
    p.write_text(_toml(d))
    r = CliRunner().invoke(app, ["stability", str(p)])
    assert r.exit_code == 0, r.output
    assert "eigenvalues of A" in r.output and "translation_x3 = 2" in r.output and "i," in r.output
    r = CliRunner().invoke(app, ["stability", str(p), "--json"])
    assert r.exit_code == 0, r.output
    d = _strict_json(r.stdout)
    ev = np.array([complex(z["re"], z["im"]) for z in d["true_linearisation"]["eigenvalues"]])
    assert np.max(np.abs(ev - np.array([1, 1, 1, 2, 2, 2]))) > 0.3 and np.abs(ev.imag).max() > 0.1


from hypothesis import given, settings
from hypothesis import strategies as st

from spherevs.scenario import ScenarioError

_err = st.floats(-0.95, 1.5, allow_nan=False)


@settings(max_examples=25, deadline=None)
@given(px=_err, py=_err, u0=st.floats(-0.6, 0.6), v0=st.floats(-0.6, 0.6), ratio=st.floats(0.05, 20.0),
       features=st.sampled_from(["s", "sp", "ellipse", "sr"]))
def test_report_is_strict_json_or_a_named_error(px, py, u0, v0, ratio, features):
    d = scenario_dict(goal=(0.03, -0.02, 0.4), start=(0.05, -0.03, 0.45), features=features,
                      radius_estimate=ratio * R)
    d["calibration_error"] = {"px": px, "py": py, "u0": u0, "v0": v0}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            rep = analysis.stability_report(scenario_from_dict(d))
        except ScenarioError as exc:
            assert str(exc).split(":")[0] in ("goal.cMo", "start.cMo")
            return
    d = _strict_json(rep.json())
    assert isinstance(d["locally_stable"], bool) and len(d["true_linearisation"]["eigenvalues"]) == 3


@pytest.mark.parametrize("h2, slopes", [("lambda_min", (19.95, 0.0)), ("paper", (9.975, 9.975))])
def test_e_star_33_is_the_isotropic_model_at_a_centred_goal(h2, slopes):
    """derivations §11.1: with a px error alone at g = 0, s^z has one-sided slopes 19.95 and 0 with
    lambda_min; the paper form (isotropic limit at g = 0) has 9.975 on both sides, which is E*33."""
    O = np.array([0, 0, 0.4])
    img = image_sphere(CAM, O, R)
    got = [(controller_measurement(img, CAM.with_errors(px=e), "moments", h2)[0][2] - O[2] / R) / e
           for e in (1e-6, -1e-6)]
    np.testing.assert_allclose(got, slopes, atol=1e-4)
    E, _ = analysis.e_star_perspective(CAM, CAM.with_errors(px=1e-6), R, O)
    assert (E[2, 2] - 1) / 1e-6 * O[2] / R == pytest.approx(9.975, abs=1e-5)
