"""The closed loop: ViSP's vpSimulatorCamera semantics, statuses, batch = single runs."""
import numpy as np
import pytest

from helpers import pose, scenario_dict
from spherevs.geometry import exp_se3, inv_pose, make_pose, exp_so3
from spherevs.scenario import scenario_from_dict
from spherevs.simulation import Simulation, run_batch, result_of, move_camera


def test_step_is_vpsimulatorcamera():
    """Each row: s_k measured at pose k, v_k = -lambda Ls^+ e_k, then wMc(k+1) = wMc(k) expSE3(v_k T)."""
    sc = scenario_from_dict(scenario_dict(iterations=30))
    res = Simulation(sc).run()
    wMo = np.eye(4)
    wMc = inv_pose(np.array(sc.start_cMo))
    R = sc.target.radius
    s_star = np.array([0, 0, 0.3 / R])
    for k in range(30):
        cMo = inv_pose(wMc) @ wMo
        s = cMo[:3, 3] / R
        assert np.allclose(res.f[k], s, rtol=1e-11, atol=0)
        L = np.hstack([-np.eye(3) / R, [[0, -s[2], s[1]], [s[2], 0, -s[0]], [-s[1], s[0], 0]]])
        v = -0.5 * np.linalg.pinv(L) @ (s - s_star)
        assert np.allclose(res.v[k], v, rtol=1e-9, atol=1e-15)
        wMc = wMc @ exp_se3(v, 0.04)
    assert res.status == "max_iterations" and res.iterations == 30
    assert res.k[-1] == 30 and np.all(res.v[-1] == 0)           # final-state row


def test_ideal_iteration_count_matches_spec():
    # derivations §7.3: O0 = (0.12, -0.08, 0.8), Z* = 0.4, T = 0.04: 114 / 228 / 342 iterations (1e-1, 1e-2, 1e-3)
    sc = scenario_from_dict(scenario_dict(start=(0.12, -0.08, 0.8), goal=(0, 0, 0.4), iterations=400))
    res = Simulation(sc).run()
    assert [res.iterations_to(e) for e in (1e-1, 1e-2, 1e-3)] == [114, 228, 342]
    sc = sc.replace(control={"radius_estimate": 0.2})
    assert [Simulation(sc).run().iterations_to(e) for e in (1e-1, 1e-2, 1e-3)] == [22, 96, 170]


def test_converged_status_and_stop():
    sc = scenario_from_dict(scenario_dict(iterations=2000, stop_tolerance=1e-6))
    res = Simulation(sc).run()
    assert res.status == "converged"
    assert res.final_error_norm <= 1e-6
    assert np.linalg.norm(res.e[-2]) > 1e-6
    assert res.iterations == len(res.k) - 1


def test_target_lost_stops_with_zero_velocity_and_no_nan():
    # px^ = -0.25 px: the lateral error is pushed the wrong way until the ball leaves the image
    d = scenario_dict(iterations=500)
    d["calibration_error"] = {"px": -1.25}
    with pytest.warns(UserWarning, match="calibration_error.px"):
        sc = scenario_from_dict(d)
    res = Simulation(sc).run()
    assert res.status == "target_lost"
    assert "outside_image" in res.reason
    assert np.all(np.isfinite(res.v)) and np.all(np.isfinite(res.e))
    # the trace ends with the last valid measurement: its pose still sees the whole ball
    from spherevs.measurement import visibility
    assert visibility(sc.camera, res.o[-1], 0.02) == 0
    last = move_camera(res.cMo[-1], res.v[-1], 0.04)
    assert visibility(sc.camera, last[:3, 3], 0.02) != 0


def test_diverged_status():
    d = scenario_dict(iterations=200, divergence_factor=1.0000001)
    d["calibration_error"] = {"px": -1.25}
    with pytest.warns(UserWarning):
        res = Simulation(scenario_from_dict(d)).run()
    assert res.status == "diverged"


def test_saturation_applied_as_vispsimulator():
    sc = scenario_from_dict(scenario_dict(iterations=5, max_linear_velocity=0.01, max_angular_velocity=0.005))
    res = Simulation(sc).run()
    v = res.v[:-1]
    assert np.all(np.abs(v[:, :3]) <= 0.01 + 1e-15) and np.all(np.abs(v[:, 3:]) <= 0.005 + 1e-15)
    free = Simulation(sc.replace(control={"max_linear_velocity": None, "max_angular_velocity": None})).run()
    # direction unchanged at k = 0 (whole-vector scaling)
    a, b = v[0], free.v[0]
    assert np.allclose(a / np.linalg.norm(a), b / np.linalg.norm(b), atol=1e-12)


@pytest.mark.parametrize("features", ["s", "sp", "ellipse", "sr"])
@pytest.mark.parametrize("mode", ["current", "desired", "mean"])
def test_every_feature_set_and_mode_converges(features, mode):
    # off-centre goal: sp is singular at rho = 0 (theta undefined), so L^(sp*) needs rho* > 0
    sc = scenario_from_dict(scenario_dict(features=features, interaction=mode, iterations=1200,
                                          goal=(0.03, 0.02, 0.3)))
    res = Simulation(sc).run()
    assert res.status == "max_iterations"
    assert np.linalg.norm(res.o[-1] - [0.03, 0.02, 0.3]) < 1e-5


def test_batch_equals_single_runs():
    sc = scenario_from_dict(scenario_dict(iterations=60, stop_tolerance=0.5))
    starts = np.stack([np.array(pose(*p), float) for p in
                       [(0.1, -0.08, 0.48), (0.02, 0.03, 0.35), (-0.05, 0.05, 0.6)]])
    batch = run_batch(sc, starts)
    for i in range(3):
        single = Simulation(sc.replace(start_cMo=starts[i])).run()
        r = result_of(batch, sc, i)
        assert r.status == single.status and r.iterations == single.iterations
        np.testing.assert_allclose(r.f, single.f, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(r.v, single.v, rtol=1e-12, atol=1e-15)


def test_rotated_goal_and_unified_camera():
    cam = {"model": "unified", "xi": 0.8, "phi": 1.6, "px": 300.0, "py": 300.0, "u0": 320.0, "v0": 240.0,
           "width": 640, "height": 480}
    d = scenario_dict(camera=cam, start=(0.2, 0.1, 0.3), goal=(0.1, -0.1, 0.2), iterations=600)
    d["start"]["cMo"] = make_pose(exp_so3([0.2, -0.1, 0.4]), [0.2, 0.1, 0.3]).tolist()
    res = Simulation(scenario_from_dict(d)).run()
    assert np.linalg.norm(res.o[-1] - [0.1, -0.1, 0.2]) < 1e-5


def test_fisheye_contour_route_converges():
    cam = {"model": "fisheye", "px": 250.0, "py": 250.0, "u0": 320.0, "v0": 240.0, "width": 640,
           "height": 480, "k1": -0.02, "k2": 0.003}
    sc = scenario_from_dict(scenario_dict(camera=cam, start=(0.3, 0.1, 0.3), goal=(0, 0, 0.3), iterations=800))
    res = Simulation(sc).run()
    np.testing.assert_allclose(res.f[0], np.array([0.3, 0.1, 0.3]) / 0.02, rtol=1e-9)
    assert np.linalg.norm(res.o[-1] - [0, 0, 0.3]) < 1e-5


def test_calibration_error_reaches_true_goal():
    d = scenario_dict(start=(0.12, -0.08, 0.8), goal=(0, 0, 0.4), iterations=1500)
    d["calibration_error"] = {"px": 0.35, "py": -0.47, "u0": -0.25, "v0": 0.57}
    res = Simulation(scenario_from_dict(d)).run()
    assert np.linalg.norm(res.o[-1] - [0, 0, 0.4]) < 1e-8
    # the features are the estimated ones: at the goal they differ from O*/R
    assert abs(res.f[-1][0]) > 1e-3
