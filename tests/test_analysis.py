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
    np.testing.assert_allclose(analysis.modeling_eigenvalues(s, R, 0.1 * R), [0.1, 0.1014377, 0.1014377], rtol=1e-6)   # SPEC 7.2: {0.1, 0.1014 (x2)}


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
        - R * R * c * (np.outer(Es, s) - (s @ Es) * np.eye(3)) @ E          # eq (23), SPEC 11.1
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
    assert rep.e_star_eigenvalues.min() > 0        # E* cannot show it (SPEC 11.1)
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
