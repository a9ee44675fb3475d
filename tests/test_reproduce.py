"""The reproduction's machinery on its quick subset (the full reproduction is the main job,
``spherevs reproduce``): claims.json rows carry every field, the criteria re-evaluate to ``holds``,
claims with a paper number carry it, report.md sets the paper beside us, files are written whole."""
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from typer.testing import CliRunner

from spherevs.cli import app
from spherevs.experiments import evaluate
from spherevs.experiments.claims import binomial_interval, claim
from spherevs.experiments.paper3dof import component_iterations, feature_space_loop

FIELDS = {"id", "section", "figure", "statement", "paper", "measured", "criterion", "verdict", "holds", "why",
          "figure_file", "extra_files"}
VERDICTS = {"reproduced", "partly", "not reproduced", "beyond the paper"}
#: the paper's own numbers (T-RO 25(4) 2009, Section VI), typed here from the paper's text
PAPER_NUMBERS = {"fig8_9_ratio": ["50", "500"], "fig8_9_converge": ["50", "500"], "table1_scc": ["49"],
                 "table1_sn": ["0"], "table1_paths": ["88%", "0.56"]}


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    r = CliRunner().invoke(app, ["reproduce", "--quick", "--out", str(out)])
    assert r.exit_code == 0, r.output
    return out, json.loads((out / "claims.json").read_text()), (out / "report.md").read_text(), r.output


def test_every_claim_has_all_fields_and_a_consistent_verdict(quick_run):
    out, claims, _, _ = quick_run
    assert len(claims) >= 10
    assert len({c["id"] for c in claims}) == len(claims)
    for c in claims:
        assert set(c) == FIELDS, c["id"]
        assert c["verdict"] in VERDICTS, c
        assert isinstance(c["measured"], dict) and c["measured"], c["id"]
        assert isinstance(c["criterion"], list) and c["criterion"], c["id"]
        for cond in c["criterion"]:
            assert cond["of"] in c["measured"], (c["id"], cond)
        assert evaluate(c["criterion"], c["measured"]) is c["holds"], c["id"]     # holds follows from the data
        assert (c["paper"] is None) == (c["verdict"] == "beyond the paper"), c["id"]
        if c["verdict"] in ("partly", "not reproduced"):
            assert c["why"], c["id"]
        if c["verdict"] == "reproduced":
            assert c["holds"], c["id"]
        if c["figure_file"]:
            assert (out / c["figure_file"]).stat().st_size > 5_000, c["figure_file"]


def test_claims_with_a_paper_number_carry_it(quick_run):
    _, claims, _, _ = quick_run
    by_id = {c["id"]: c for c in claims}
    present = [k for k in PAPER_NUMBERS if k in by_id]
    assert "fig8_9_ratio" in present
    for k in present:
        for number in PAPER_NUMBERS[k]:
            assert number in by_id[k]["paper"], (k, by_id[k]["paper"])


def test_figs_8_9_ratio_is_judged_against_the_papers_ratio(quick_run):
    _, claims, _, _ = quick_run
    c = {c["id"]: c for c in claims}["fig8_9_ratio"]
    m = c["measured"]
    assert m["ratio"] == pytest.approx(m["iterations_R01"] / m["iterations_R10"], rel=1e-3)
    # the paper's ~500 / ~50: the bounds bracket 10, and our ratio of about 20 is not hidden by them
    bounds = [cond for cond in c["criterion"] if cond["of"] == "ratio"][0]
    assert bounds["low"] < 10 < bounds["high"] < 20
    assert (c["verdict"] == "reproduced") == (bounds["low"] <= m["ratio"] <= bounds["high"])


def test_report_sets_the_paper_beside_the_measurement(quick_run):
    out, claims, report, output = quick_run
    assert "| claim | paper | measured | criterion | verdict |" in report
    for c in claims:
        assert c["id"] in output
    rows = [ln for ln in report.splitlines() if ln.startswith("| ") and not ln.startswith("| claim")]
    assert len(rows) == len(claims)
    for ln in rows:   # escaped norms keep each row at five cells
        assert len([p for p in ln.replace("\\|", "").split("|")[1:-1]]) == 5, ln
    assert "quick subset" in report
    assert not list(out.glob(".*tmp"))                     # atomic writes leave no temporary behind


def test_quick_measurements_against_an_independent_route(quick_run):
    _, claims, _, _ = quick_run
    c = {c["id"]: c for c in claims}
    # Fig 7: ideal case decays as 1 - lambda T per step (lambda = 0.5, T = 0.04)
    assert c["fig7_exponential"]["measured"]["prediction_1_minus_lambda_T"] == pytest.approx(0.98)
    n = c["fig7_exponential"]["measured"]["iterations_to_1e-3"]
    assert n == math.ceil(math.log(1e-3) / math.log(0.98))
    # R^ < 0 diverges in every closed loop; R^ > 0 converges in feature space
    m = c["IVA_closed_loops"]["measured"]
    assert m["R_hat_minus_R_diverged"] == m["runs"] == m["feature_space_converged_to_1e-3"]
    # the caveat: with R^ = 16.5R the camera passes inside the ball (|s| < 1), at every period; not with R^ = R
    assert m["caveat_min_abs_s_T0.04"] < 1 and m["caveat_min_abs_s_T0.004"] < 1 < m["caveat_min_abs_s_ideal"]
    assert "Caveat" in c["IVA_closed_loops"]["why"]


def test_feature_space_loop_matches_the_eigenvalue_rates():
    """The eq-42 loop near s* decays at the rates the eigenvalues of Ls Ls^+ predict (closed form of
    IV-A, typed independently here)."""
    R, Rh, lam, T = 0.02, 0.2, 0.5, 0.01
    s_star = np.array([0.0, 0.0, 20.0])
    r2 = 1 / 400
    along = Rh / R
    ortho = Rh * (r2 + R * Rh) / (R * (r2 + Rh ** 2))
    s0 = np.array([[0.0, 0.0, 20.0 + 1e-4], [1e-4, 0.0, 20.0]])      # along s*, orthogonal to s*
    en = feature_space_loop(s0, s_star, R, np.array([Rh, Rh]), lam, T, 20)
    rate = (en[20] / en[0]) ** (1 / 20)
    assert rate[0] == pytest.approx(1 - lam * T * along, abs=1e-5)
    assert rate[1] == pytest.approx(1 - lam * T * ortho, abs=1e-5)


def test_component_iterations_counts_the_last_exit():
    class R:
        e = np.array([[1.0, 1.0], [0.5, 0.01], [0.04, 0.2], [0.01, 0.01]])
    assert component_iterations(R(), 0.05) == [2, 3]


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 1000), st.integers(1, 1000))
def test_binomial_interval_contains_the_estimate(k, n):
    k = min(k, n)
    lo, hi = binomial_interval(k, n)
    assert 0 <= lo <= k <= hi <= n


def test_binomial_interval_known_value():
    # Wilson 95% interval for 49/100: 0.3942 .. 0.5865 (by hand: centre 0.49037, half-width 0.09615)
    lo, hi = binomial_interval(49, 100)
    assert lo == pytest.approx(39.42, abs=0.01) and hi == pytest.approx(58.65, abs=0.01)


@settings(max_examples=60, deadline=None)
@given(st.floats(-1e6, 1e6, allow_nan=False), st.floats(-1e6, 1e6, allow_nan=False),
       st.floats(-1e6, 1e6, allow_nan=False))
def test_evaluate_bounds_and_comparisons(x, lo, other):
    lo, hi = min(lo, other), max(lo, other)
    assert evaluate([{"of": "x", "low": lo, "high": hi}], {"x": x}) == (lo <= x <= hi)
    assert evaluate([{"of": "x", "below": "y"}], {"x": x, "y": other}) == (x < other)
    assert evaluate([{"of": "x", "low": lo}], {"x": None}) is False           # a missing number fails
    assert evaluate([{"of": "x", "low": lo}], {"x": float("nan")}) is False


def test_claim_verdicts():
    ok = claim("a", "S", None, "t", "p", {"x": 1.0}, [{"of": "x", "high": 2}])
    bad = claim("b", "S", None, "t", "p", {"x": 3.0}, [{"of": "x", "high": 2}], why="because")
    beyond = claim("c", "S", None, "t", None, {"x": 3.0}, [{"of": "x", "high": 2}])
    assert (ok.verdict, ok.holds) == ("reproduced", True)
    assert (bad.verdict, bad.holds, bad.why) == ("partly", False, "because")
    assert (beyond.verdict, beyond.holds) == ("beyond the paper", False)
    assert json.loads(json.dumps(ok.public()))["measured"] == {"x": 1.0}


def test_groups_run_in_a_second_process_give_the_serial_rows(tmp_path):
    """reproduce(parallel=True) runs groups in a spawned worker process (here the only one): the same
    rows, in the same order, and the same files as the serial run (the quick groups are deterministic)."""
    from spherevs.experiments import reproduce
    serial = reproduce(tmp_path / "a", quick=True, groups=["stability"], parallel=False)
    seen = []
    par = reproduce(tmp_path / "b", quick=True, groups=["stability"], parallel=True, progress=seen.append)
    assert [c.public() for c in par] == [c.public() for c in serial]
    assert any("(second process)" in t for t in seen)
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == sorted(p.name for p in (tmp_path / "a").iterdir())


def test_reproduce_groups_option(tmp_path):
    r = CliRunner().invoke(app, ["reproduce", "--groups", "stability,nope", "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and r.stderr.strip().splitlines() == [
        "error: --groups: unknown group 'nope' (one of perspective, paracatadioptric, stability, table1, sixdof, "
        "images, mujoco, beyond)"]
    assert not (tmp_path / "x").exists()
    r = CliRunner().invoke(app, ["reproduce", "--quick", "--groups", "stability", "--out", str(tmp_path / "s")])
    assert r.exit_code == 0, r.output
    sections = [ln for ln in (tmp_path / "s" / "report.md").read_text().splitlines() if ln.startswith("## ")]
    assert sections == ["## Section IV: stability analysis (eigenvalues and closed loops)"]
