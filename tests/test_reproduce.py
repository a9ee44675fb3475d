"""The main job: every claim of the 3-DOF reproduction holds, files follow the contract."""
import json

from typer.testing import CliRunner

from spherevs.cli import app


def test_reproduce_writes_report_and_all_claims_hold(tmp_path):
    r = CliRunner().invoke(app, ["reproduce", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    claims = json.loads((tmp_path / "claims.json").read_text())
    assert {c["id"] for c in claims} >= {"fig7_exponential", "fig7_straight", "fig8_faster", "fig9_slower",
                                         "fig10_calibration", "fig10_px_negative", "fig12_para_ideal",
                                         "fig13_para_R5", "fig14_s_dead_angle", "fig14_sp_around",
                                         "IVA_eigenvalues", "IVB_perspective", "fig10_images",
                                         "fig19_balloon_images", "fig20_fisheye_images", "measurement_accuracy"}
    for c in claims:
        assert set(c) == {"id", "claim", "measured", "holds"}
        assert c["holds"] is True, c
    report = (tmp_path / "report.md").read_text()
    assert "| paper claim | measured | holds? |" in report
    for png in ("fig7_ideal.png", "fig9_R01.png", "fig14_mirror.png"):
        assert (tmp_path / png).stat().st_size > 10_000
