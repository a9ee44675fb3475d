"""Tests of spherevs.control: the law (19), ViSP's velocity saturation and adaptive gain, and the
closed-loop eigenvalues under a radius error (derivations §7)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from spherevs import control, projection
from spherevs.control import AdaptiveGain, control_law, saturate
from spherevs.features import FEATURE_SETS, INTERACTION_MODES, get_feature_set
from spherevs.features.ellipse import interaction_ellipse
from spherevs.features.sphere import interaction_s, interaction_sp
from spherevs.features.sr import interaction_sr

INTERACTION = {"s": interaction_s, "sp": interaction_sp, "ellipse": interaction_ellipse, "sr": interaction_sr}


def features(name, O, R):
    fset = get_feature_set(name)
    return fset.value(np.asarray(O) / R, projection.normalised_moments(O, R))


def reference_pinv_e(name, f, fst, R_hat, mode):
    fset = get_feature_set(name)
    e = fset.error(f, fst)
    Lc, Ld = INTERACTION[name](f, R_hat), INTERACTION[name](fst, R_hat)
    L = {"current": Lc, "desired": Ld, "mean": 0.5 * (Lc + Ld)}[mode]
    return np.linalg.pinv(L, rtol=1e-6) @ e, e


O_CUR = np.array([0.12, -0.08, 0.8])
O_DES = np.array([0.02, 0.03, 0.4])
R_TRUE = 0.02


# ------------------------------------------------------------------------------------------------
# the law v = -lambda L^+ e
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", INTERACTION_MODES)
@pytest.mark.parametrize("name", sorted(FEATURE_SETS))
@pytest.mark.parametrize("gain", [0.5, 1.7])
@pytest.mark.parametrize("R_hat", [R_TRUE, 10 * R_TRUE, 0.1 * R_TRUE])
def test_control_law_is_minus_lambda_pinv_e(name, mode, gain, R_hat):
    f, fst = features(name, O_CUR, R_TRUE), features(name, O_DES, R_TRUE)
    u, e_ref = reference_pinv_e(name, f, fst, R_hat, mode)
    v, e = control_law(get_feature_set(name), f, fst, R_hat, gain=gain, interaction=mode)
    assert v.shape == (6,)
    np.testing.assert_allclose(e, e_ref, rtol=0, atol=0)
    np.testing.assert_allclose(v, -gain * u, rtol=1e-9, atol=1e-12 * np.abs(u).max())


def test_control_law_s_closed_form_eq42():
    """v = lambda (R^ r^2/(r^2+R^^2)) (R^^2 s s^T + I3) e and w = lambda (R^^2 r^2/(r^2+R^^2)) [s]x e."""
    s, s_star = O_CUR / R_TRUE, O_DES / R_TRUE
    lam, Rh = 0.5, 0.03
    e = s - s_star
    r2 = 1 / (s @ s)
    v_ref = lam * Rh * r2 / (r2 + Rh**2) * (Rh**2 * np.outer(s, s) + np.eye(3)) @ e
    w_ref = lam * Rh**2 * r2 / (r2 + Rh**2) * np.cross(s, e)
    v, _ = control_law(FEATURE_SETS["s"], s, s_star, Rh, gain=lam)
    np.testing.assert_allclose(v, np.r_[v_ref, w_ref], rtol=1e-12)


def test_control_law_zero_error_gives_zero_twist():
    for name in FEATURE_SETS:
        f = features(name, O_CUR, R_TRUE)
        v, e = control_law(get_feature_set(name), f, f, R_TRUE, gain=0.5)
        np.testing.assert_array_equal(e, 0.0)
        assert np.abs(v).max() <= 1e-15


@pytest.mark.parametrize("name", sorted(FEATURE_SETS))
def test_control_law_batch(name):
    rng = np.random.default_rng(0)
    O = np.stack([rng.uniform(-0.1, 0.1, 6), rng.uniform(-0.1, 0.1, 6), rng.uniform(0.3, 1.0, 6)], -1)
    Os = np.stack([rng.uniform(-0.1, 0.1, 6), rng.uniform(-0.1, 0.1, 6), rng.uniform(0.3, 1.0, 6)], -1)
    f = features(name, O, R_TRUE).reshape(2, 3, -1)
    fst = features(name, Os, R_TRUE).reshape(2, 3, -1)
    lam = rng.uniform(0.1, 2.0, (2, 3))
    R_hat = rng.uniform(0.01, 0.05, (2, 3))
    v, e = control_law(get_feature_set(name), f, fst, R_hat, gain=lam, interaction="mean")
    assert v.shape == (2, 3, 6) and e.shape == f.shape
    for i in range(2):
        for j in range(3):
            u, _ = reference_pinv_e(name, f[i, j], fst[i, j], R_hat[i, j], "mean")
            np.testing.assert_allclose(v[i, j], -lam[i, j] * u, rtol=1e-8, atol=1e-12 * np.abs(u).max())


def test_control_law_sp_wraps_theta():
    """A current theta just below pi and a desired one just above -pi: a small rotation about z."""
    fset = FEATURE_SETS["sp"]
    f, fst = np.array([2.0, np.pi - 0.05, 20.0]), np.array([2.0, -np.pi + 0.05, 20.0])
    v, e = control_law(fset, f, fst, R_TRUE, gain=1.0)
    np.testing.assert_allclose(e, [0.0, -0.1, 0.0], atol=1e-14)
    u = np.linalg.pinv(interaction_sp(f, R_TRUE)) @ e
    np.testing.assert_allclose(v, -u, rtol=1e-10, atol=1e-14)
    assert abs(v[5]) < 0.2                     # not a rotation by about 2 pi


# ------------------------------------------------------------------------------------------------
# saturation as vpRobot::saturateVelocities
# ------------------------------------------------------------------------------------------------
def visp_saturate(v, vmax):
    """Transcription of ViSP's vpRobot::saturateVelocities (one 6-vector)."""
    scale = 1.0
    for vi, mi in zip(v, vmax):
        vi, mi = abs(vi), abs(mi)
        if vi > mi:
            scale = min(scale, mi / vi)
    return [x * scale for x in v]


def test_saturate_worked_examples():
    v = np.array([0.2, -0.05, 0.01, 0.5, 0.1, -0.3])
    # ratios over the exceeding components: 0.1/0.2 = 0.5, 0.25/0.5 = 0.5, 0.25/0.3 = 0.83
    np.testing.assert_allclose(saturate(v, 0.1, 0.25), 0.5 * v, rtol=1e-15)
    # only one component exceeds: the whole vector is scaled by its ratio
    np.testing.assert_allclose(saturate(v, 0.1, 1.0), 0.5 * v, rtol=1e-15)
    np.testing.assert_allclose(saturate(v, 1.0, 0.4), (0.4 / 0.5) * v, rtol=1e-15)
    # the smallest ratio wins, whichever block it comes from
    np.testing.assert_allclose(saturate(v, 0.04, 0.25), (0.04 / 0.2) * v, rtol=1e-15)
    # nothing exceeds, or a component exactly at its bound: unchanged
    np.testing.assert_array_equal(saturate(v, 1.0, 1.0), v)
    np.testing.assert_array_equal(saturate(v, 0.2, 0.5), v)
    # no bound at all, or one side unbounded
    np.testing.assert_array_equal(saturate(v), v)
    np.testing.assert_allclose(saturate(v, None, 0.05), 0.1 * v, rtol=1e-15)
    np.testing.assert_allclose(saturate(v, 0.01, None), 0.05 * v, rtol=1e-15)


def test_saturate_keeps_direction_not_componentwise_clip():
    v = np.array([3.0, 1.0, 0.0, 0.0, 0.0, 0.0])
    out = saturate(v, 1.0, 1.0)
    np.testing.assert_allclose(out, [1.0, 1 / 3, 0.0, 0.0, 0.0, 0.0], rtol=1e-15)
    assert not np.allclose(out, np.clip(v, -1, 1))


vel = st.floats(-5.0, 5.0, allow_subnormal=False)


bound = st.one_of(st.none(), st.just(0.0), st.floats(1e-6, 3.0))


@settings(max_examples=300, deadline=None)
@given(v=st.lists(vel, min_size=6, max_size=6), ml=bound, ma=bound)
@example(v=[0.0] * 6, ml=0.1, ma=0.1)
@example(v=[1.0, -1.0, 0.5, 0.0, 0.0, 2.0], ml=0.0, ma=1.0)
def test_saturate_matches_visp(v, ml, ma):
    v = np.array(v)
    vmax = [np.inf if ml is None else ml] * 3 + [np.inf if ma is None else ma] * 3
    out = saturate(v, ml, ma)
    np.testing.assert_allclose(out, visp_saturate(v, vmax), rtol=1e-15, atol=0)
    assert np.all(np.abs(out[:3]) <= vmax[0] * (1 + 1e-15))
    assert np.all(np.abs(out[3:]) <= vmax[3] * (1 + 1e-15))


def test_saturate_batch_rows_independent():
    rng = np.random.default_rng(3)
    v = rng.normal(size=(2, 3, 6))
    out = saturate(v, 0.5, 0.8)
    assert out.shape == (2, 3, 6)
    for i in range(2):
        for j in range(3):
            np.testing.assert_allclose(out[i, j], visp_saturate(v[i, j], [0.5] * 3 + [0.8] * 3), rtol=1e-15)


def test_control_law_saturates_the_law():
    fset = FEATURE_SETS["s"]
    s, s_star = O_CUR / R_TRUE, O_DES / R_TRUE
    v_free, _ = control_law(fset, s, s_star, R_TRUE, gain=0.5)
    v_sat, e = control_law(fset, s, s_star, R_TRUE, gain=0.5, max_linear=0.05, max_angular=0.1)
    np.testing.assert_allclose(v_sat, visp_saturate(v_free, [0.05] * 3 + [0.1] * 3), rtol=1e-15)
    assert np.abs(v_free[:3]).max() > 0.05           # the bound is active in this example
    np.testing.assert_array_equal(e, s - s_star)


# ------------------------------------------------------------------------------------------------
# adaptive gain as vpAdaptiveGain
# ------------------------------------------------------------------------------------------------
# (l0, linf, l0'): a decreasing gain (l0 > linf, l0' > 0, the usual case) or an increasing one
# (l0 < linf, l0' < 0); l0' (l0 - linf) > 0 is what makes lambda(inf) = linf.
gains = st.tuples(st.floats(0.1, 10.0), st.floats(0.01, 5.0), st.floats(0.1, 100.0)).filter(
    lambda g: abs(g[0] - g[1]) > 1e-3).map(lambda g: (g[0], g[1], math.copysign(g[2], g[0] - g[1])))


@settings(max_examples=200, deadline=None)
@given(g=gains)
@example(g=(4.0, 0.4, 30.0))
@example(g=(0.2, 2.0, -3.0))
def test_adaptive_gain_limits_and_slope(g):
    l0, linf, slope = g
    lam = AdaptiveGain(gain_zero=l0, gain_inf=linf, slope_zero=slope)
    assert float(lam(0.0)) == pytest.approx(l0, rel=1e-15)
    x_big = 60 * abs((l0 - linf) / slope)             # exp(-60) ~ 1e-26
    assert float(lam(x_big)) == pytest.approx(linf, rel=1e-12, abs=1e-12)
    assert float(lam(1e12)) == pytest.approx(linf, rel=1e-15)
    h = 1e-6 * abs((l0 - linf) / slope)
    d0 = (float(lam(h)) - float(lam(-h))) / (2 * h)
    assert d0 == pytest.approx(-slope, rel=1e-6)
    # monotone between the two limits
    xs = np.linspace(0.0, x_big, 50)
    vals = lam(xs)
    assert vals.shape == (50,)
    d = np.diff(vals)
    assert np.all(d <= 0) if l0 > linf else np.all(d >= 0)


def test_adaptive_gain_values():
    """lambda(x) = (l0 - linf) exp(-l0' x/(l0 - linf)) + linf (ViSP's vpAdaptiveGain)."""
    lam = AdaptiveGain(4.0, 0.4, 30.0)
    for x in (0.0, 0.01, 0.1, 1.0):
        assert float(lam(x)) == pytest.approx(3.6 * math.exp(-30 * x / 3.6) + 0.4, rel=1e-15)
    np.testing.assert_allclose(lam(np.array([[0.0, 0.1], [1.0, 10.0]])),
                               3.6 * np.exp(-30 * np.array([[0.0, 0.1], [1.0, 10.0]]) / 3.6) + 0.4,
                               rtol=1e-15)
    const = AdaptiveGain(0.7, 0.7, 5.0)
    np.testing.assert_array_equal(const(np.array([0.0, 1.0, 100.0])), 0.7)


@pytest.mark.parametrize("name", sorted(FEATURE_SETS))
def test_control_law_adaptive_gain_uses_inf_norm_of_pinv_e(name):
    f, fst = features(name, O_CUR, R_TRUE), features(name, O_DES, R_TRUE)
    u, e = reference_pinv_e(name, f, fst, R_TRUE, "current")
    slope = 0.5 * 3.6 / np.abs(u).max()      # puts x = |L^+ e|_inf in the transition of the gain
    gain = AdaptiveGain(gain_zero=4.0, gain_inf=0.4, slope_zero=slope)
    lam = 3.6 * math.exp(-slope * np.abs(u).max() / 3.6) + 0.4
    # the test discriminates: other norms would give a clearly different gain
    for x in (np.abs(e).max(), np.linalg.norm(u), np.linalg.norm(e)):
        assert abs(float(gain(x)) - lam) > 1e-3 * lam
    v, _ = control_law(get_feature_set(name), f, fst, R_TRUE, gain=gain)
    np.testing.assert_allclose(v, -lam * u, rtol=1e-9, atol=1e-12 * np.abs(u).max())


def test_control_law_adaptive_gain_batch():
    gain = AdaptiveGain(2.0, 0.3, 5.0)
    rng = np.random.default_rng(9)
    O = np.stack([rng.uniform(-0.1, 0.1, 6), rng.uniform(-0.1, 0.1, 6), rng.uniform(0.3, 1.0, 6)], -1)
    s = (O / R_TRUE).reshape(2, 3, 3)
    s_star = np.broadcast_to(O_DES / R_TRUE, (2, 3, 3))
    v, _ = control_law(FEATURE_SETS["s"], s, s_star, R_TRUE, gain=gain)
    assert v.shape == (2, 3, 6)
    for i in range(2):
        for j in range(3):
            u = np.linalg.pinv(interaction_s(s[i, j], R_TRUE)) @ (s[i, j] - s_star[i, j])
            lam = float(gain(np.abs(u).max()))
            np.testing.assert_allclose(v[i, j], -lam * u, rtol=1e-10)


# ------------------------------------------------------------------------------------------------
# closed-loop eigenvalues with a radius error (derivations §7.2)
# ------------------------------------------------------------------------------------------------
def expected_eigs(s, R, R_hat):
    r2 = 1.0 / (s @ s)
    return R_hat / R, R_hat * (r2 + R * R_hat) / (R * (r2 + R_hat**2))


RATIOS = [0.05, 0.1, 0.5, 1.0, 2.0, 10.0, 20.0]


@pytest.mark.parametrize("ratio", RATIOS)
@pytest.mark.parametrize("pinv", ["numpy", "closed_form"])
def test_closed_loop_eigenvalues(ratio, pinv):
    rng = np.random.default_rng(int(ratio * 100))
    for _ in range(20):
        R = rng.uniform(0.005, 0.2)
        O = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 2.0)])
        if np.linalg.norm(O) <= 1.2 * R:
            continue
        s, R_hat = O / R, ratio * R
        if pinv == "numpy":
            P = np.linalg.pinv(interaction_s(s, R_hat))
        else:   # the library's closed form (21), column by column
            P = np.stack([FEATURE_SETS["s"].pinv_times(s, s, np.eye(3)[k], R_hat) for k in range(3)], -1)
        M = interaction_s(s, R) @ P
        np.testing.assert_allclose(M, M.T, atol=1e-12 * np.abs(M).max())    # symmetric
        l1, l2 = expected_eigs(s, R, R_hat)
        np.testing.assert_allclose(np.sort(np.linalg.eigvalsh(0.5 * (M + M.T))), np.sort([l1, l2, l2]),
                                   rtol=1e-10)
        # eigenvector s for R^/R, and the plane orthogonal to s for the double one
        np.testing.assert_allclose(M @ s, l1 * s, rtol=1e-10, atol=1e-12 * l1 * np.linalg.norm(s))
        u = np.cross(s, rng.normal(size=3))
        np.testing.assert_allclose(M @ u, l2 * u, rtol=1e-10, atol=1e-12 * l2 * np.linalg.norm(u))


@pytest.mark.parametrize("ratio, values, printed", [(10.0, (10.0, 0.0065 / 0.00425), 1.529),
                                                   (0.1, (0.1, 0.00254 / 0.02504), 0.1014),
                                                   (1.0, (1.0, 1.0), 1.0)])
def test_closed_loop_eigenvalues_spec_example(ratio, values, printed):
    """derivations §7.2: R = 0.02 m, Z* = 0.4 m (r* = 0.05): {10, 1.529 (x2)} and {0.1, 0.1014 (x2)}."""
    assert round(values[1], len(str(printed).split(".")[1])) == printed
    R = 0.02
    s = np.array([0.0, 0.0, 0.4 / R])
    M = interaction_s(s, R) @ np.linalg.pinv(interaction_s(s, ratio * R))
    ev = np.sort(np.linalg.eigvalsh(0.5 * (M + M.T)))
    np.testing.assert_allclose(ev, np.sort([values[0], values[1], values[1]]), rtol=1e-9)


def test_closed_loop_error_decays_at_the_predicted_rates():
    """One small step of the law: de = -lambda T Ls Ls^^+ e, exponential rates from 7.2."""
    R, R_hat, lam, T = 0.02, 0.2, 0.5, 1e-4
    s_star = np.array([0.0, 0.0, 20.0])
    for direction, rate in ((s_star / 20.0, 10.0), (np.array([1.0, 0.0, 0.0]), expected_eigs(s_star, R, R_hat)[1])):
        s = s_star + 1e-3 * direction
        v, e = control_law(FEATURE_SETS["s"], s, s_star, R_hat, gain=lam)
        s_next = s + T * interaction_s(s, R) @ v
        ratio = np.linalg.norm(s_next - s_star) / np.linalg.norm(e)
        assert ratio == pytest.approx(1 - lam * T * rate, abs=1e-6 * lam * T * rate + 1e-12)


def test_public_names():
    assert set(control.__all__) == {"AdaptiveGain", "adaptive_gain", "saturate", "control_law"}
