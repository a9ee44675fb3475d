"""The public API: version, top-level names, constructors' defaults, figures and notebook display,
no matplotlib backend chosen by the library, the CLI's Agg, progress lines and optional extras."""
import importlib.metadata
import math
import pathlib
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

import spherevs
from spherevs import cli, plotting
from spherevs.features import get_feature_set

ROOT = pathlib.Path(__file__).resolve().parents[1]
SRC = str(pathlib.Path(spherevs.__file__).resolve().parents[1])
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _py(code, **env):
    import os
    e = {**os.environ, "PYTHONPATH": SRC, **env}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=e, cwd=ROOT,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    return r.stdout.strip()


# ---------------------------------------------------------------- version and names
def test_version_is_the_distributions_and_the_cli_prints_it():
    try:
        expected = importlib.metadata.version("spherevs")
    except importlib.metadata.PackageNotFoundError:
        expected = spherevs.__version__
    assert spherevs.__version__ == expected
    import tomllib
    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert spherevs.__version__.split("+")[0] == declared
    r = CliRunner().invoke(cli.app, ["--version"])
    assert r.exit_code == 0 and r.stdout.strip() == f"spherevs {spherevs.__version__}"


def test_top_level_names():
    from spherevs.imaging.measure import measure
    from spherevs.imaging.render import render
    for name in ("Sphere", "CCTarget", "SpecialSphere", "Ellipsoid", "PerspectiveCamera", "UnifiedCamera",
                 "FisheyeCamera", "DoubleSphereCamera", "EUCMCamera", "Simulation", "RunResult", "load_scenario",
                 "as_pose", "render", "measure", "Servo", "Command"):
        assert name in spherevs.__all__ and name in dir(spherevs), name
    from spherevs.servo import Command, Servo
    assert spherevs.render is render and spherevs.measure is measure
    assert spherevs.Servo is Servo and spherevs.Command is Command
    with pytest.raises(AttributeError):
        spherevs.NoSuchThing


def test_library_chooses_no_backend_and_the_cli_selects_agg(tmp_path):
    # one interpreter (a fresh one: the import state is what is tested), the user's backend svg:
    # importing spherevs imports neither matplotlib nor OpenCV; the modules that draw leave the
    # backend alone, on import and when drawing; the command line switches to Agg
    out = _py("import sys, spherevs\n"
              "print('matplotlib' in sys.modules, 'cv2' in sys.modules)\n"
              "import spherevs.plotting, spherevs.bench, spherevs.campaign, spherevs.simulation\n"
              "from spherevs import load_scenario, Simulation\n"
              "sc = load_scenario('examples/fig7.toml').replace(control={'iterations': 5})\n"
              "r = Simulation(sc).run(); r.plot_features(); r._repr_png_()\n"
              "import matplotlib; print(matplotlib.get_backend().lower())\n"
              "from typer.testing import CliRunner; from spherevs.cli import app\n"
              f"r = CliRunner().invoke(app, ['simulate', 'examples/fig7.toml', '--plot', '--out', r'{tmp_path}'])\n"
              "assert r.exit_code == 0, r.output\n"
              "print(matplotlib.get_backend().lower())", MPLBACKEND="svg")
    assert out.splitlines() == ["False False", "svg", "agg"]
    assert (tmp_path / "run.png").read_bytes().startswith(PNG_MAGIC)


# ---------------------------------------------------------------- constructors' defaults
def test_marked_targets_default_to_the_scenario_marks():
    R = 0.02
    a = math.radians(50.0)
    sp = spherevs.SpecialSphere(R).validate()              # written independently: P1 = (0, 0, -R),
    np.testing.assert_allclose(sp.marks, [[0, 0, -R], [0, R * math.sin(a), -R * math.cos(a)]])   # P2 at 50 deg
    cc = spherevs.CCTarget(R).validate()
    np.testing.assert_allclose(cc.marks, [[0, 0, -R], [R / 2, 0, -R]])
    ax = (0.03, 0.02, 0.025)
    el = spherevs.Ellipsoid(ax).validate()
    assert np.allclose(np.sum((el.marks / np.array(ax)) ** 2, 1), 1.0)        # on the surface
    th = np.degrees(np.arccos(el.marks[0] @ el.marks[1] / np.linalg.norm(el.marks, axis=1).prod()))
    assert th == pytest.approx(40.0)
    # the scenario file without marks gives the same target as the constructor
    from spherevs.targets import target_from_config
    np.testing.assert_array_equal(target_from_config({"kind": "special", "radius": R}).marks, sp.marks)
    # marks given as lists become arrays
    assert isinstance(spherevs.SpecialSphere(R, marks=sp.marks.tolist()).marks, np.ndarray)


def test_special_sphere_without_marks_renders_its_marks():
    pytest.importorskip("cv2")
    cam = spherevs.PerspectiveCamera(px=800, py=800, u0=320, v0=240, width=640, height=480)
    cMo = np.eye(4)
    cMo[2, 3] = 0.4
    plain = spherevs.render(cam, cMo, spherevs.Sphere(0.02))
    marked = spherevs.render(cam, cMo, spherevs.SpecialSphere(0.02))
    assert np.count_nonzero(plain != marked) > 20            # the marks are drawn, not a plain ball


# ---------------------------------------------------------------- figures
def _result(features="s", iterations=30):
    sc = spherevs.load_scenario(ROOT / "examples/fig7.toml").replace(control={"iterations": iterations})
    return spherevs.Simulation(sc).run()


def test_math_labels():
    import matplotlib.mathtext as mt
    parser = mt.MathTextParser("agg")
    cases = {"s_x": "$s_{x}$", "thetau_y": r"$\theta u_{y}$", "rho": r"$\rho$", "os_z": "$o_{s,z}$",
             "n_20": "$n_{20}$", "zeta_x": r"$\zeta_{x}$"}
    for raw, tex in cases.items():
        assert plotting.math_label(raw) == tex
    for name, kind in (("s", "sphere"), ("sp", "sphere"), ("ellipse", "sphere"), ("sr", "sphere"), ("sn", "special"),
                       ("st", "special"), ("scc", "cc")):
        for lab in get_feature_set(name, kind).labels:
            parser.parse(plotting.math_label(lab))            # every feature label is valid mathtext
            assert "thetau" not in plotting.math_label(lab)


def test_run_result_figures_have_labelled_axes_and_equal_3d_scales():
    from matplotlib.figure import Figure
    res = _result()
    figs = [res.plot_features(), res.plot_velocities(), res.plot_camera_path(), res.plot_image_path()]
    for fig in figs:
        assert isinstance(fig, Figure) and len(fig.axes) == 1
        ax = fig.axes[0]
        assert ax.get_xlabel() and ax.get_ylabel()
        assert fig._repr_png_().startswith(PNG_MAGIC)
    legend = [t.get_text() for t in figs[0].axes[0].get_legend().get_texts()]
    assert legend == ["$s_{x}$ error", "$s_{y}$ error", "$s_{z}$ error"]
    ax3 = figs[2].axes[0]
    assert ax3.get_zlabel() == "z (m)"
    spans = [np.ptp(lim) for lim in (ax3.get_xlim(), ax3.get_ylim(), ax3.get_zlim())]
    assert np.allclose(spans, spans[0])
    assert np.allclose(ax3.get_box_aspect(), ax3.get_box_aspect()[0])
    # the camera path drawn is the run's (independent route: the inverse of cMo by numpy)
    line = ax3.lines[0]
    xs, ys, zs = line.get_data_3d()
    want = np.linalg.inv(res.cMo)[:, :3, 3]
    np.testing.assert_allclose(np.c_[xs, ys, zs], want, atol=1e-12)


def test_run_result_displays_itself():
    res = _result()
    html = res._repr_html_()
    assert "<table>" in html and res.status in html and f"<td style='text-align:left'>{res.iterations}</td>" in html
    assert "data:image/png;base64," in html
    assert res._repr_png_().startswith(PNG_MAGIC)
    assert "RunResult(status=" in repr(res) and len(repr(res)) < 300
    bare = spherevs.RunResult(**{**{f: getattr(res, f) for f in res.__dataclass_fields__}, "camera": None})
    with pytest.raises(ValueError, match="camera"):
        bare.plot_image_path()
    assert isinstance(bare._repr_png_(), bytes)              # three panels without a camera


def test_html_table_escapes_and_flattens():
    assert plotting.html_table([("a<b", "<script>")]) == \
        "<table><tr><th style='text-align:left'>a&lt;b</th><td style='text-align:left'>&lt;script&gt;</td></tr></table>"
    html = plotting.html_table({"runs": 100, "features": {"s": {"success_rate": 0.971234, "failures": 3}}}, "c")
    assert html.startswith("<table><caption>c</caption>")
    assert "<th style='text-align:left'>features.s.success_rate</th><td style='text-align:left'>0.9712</td>" in html


# ---------------------------------------------------------------- extras and progress
def test_check_video_writer(monkeypatch, tmp_path):
    assert plotting.check_video_writer(tmp_path / "a.gif") == tmp_path / "a.gif"
    with pytest.raises(ValueError, match=r"^--video: expected a \.gif or \.mp4"):
        plotting.check_video_writer(tmp_path / "a.avi")
    import importlib.util
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda n, *a: None if n.startswith("imageio") else real(n, *a))
    with pytest.raises(ValueError) as exc:
        plotting.check_video_writer(tmp_path / "a.mp4")
    assert "spherevs[video]" in str(exc.value) and "imageio" in str(exc.value) and "\n" not in str(exc.value)


def test_reproduce_logs_plain_lines_off_a_terminal(monkeypatch, tmp_path):
    import spherevs.experiments as ex

    class Claim:
        def __init__(self, id, verdict):
            self.id, self.verdict = id, verdict

    def fake(out, progress=None, quick=False):
        for step in ("Fig 7", "Table I"):
            progress(step)
        return [Claim("fig7", "reproduced"), Claim("table1", "partly")]

    monkeypatch.setattr(ex, "reproduce", fake)
    r = CliRunner().invoke(cli.app, ["reproduce", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    lines = r.stderr.strip().splitlines()
    assert [ln.split("] ", 1)[1] for ln in lines[:3]] == ["reproducing", "Fig 7", "Table I"]
    assert all(ln.startswith("[") and " s] " in ln for ln in lines[:3])
    assert "2 claims: 1 reproduced, 1 partly" in r.stdout


def test_missing_opencv_is_one_line(monkeypatch, capsys):
    def boom():
        raise ModuleNotFoundError("No module named 'cv2'", name="cv2")
    monkeypatch.setattr(cli, "app", boom)
    with pytest.raises(SystemExit) as exc:
        cli.main()
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "spherevs[opencv]" in err and "\n" not in err


def test_simulate_images_logs_progress_lines(tmp_path):
    sc = tmp_path / "s.toml"
    sc.write_text((ROOT / "examples" / "fig7.toml").read_text().replace("iterations = 1500", "iterations = 3"))
    r = CliRunner().invoke(cli.app, ["simulate", str(sc), "--images", "--out", str(tmp_path / "o")])
    assert r.exit_code == 0, r.output
    lines = [ln for ln in r.stderr.splitlines() if "image loop" in ln]
    assert lines and lines[0].endswith("image loop: step 0 of at most 3") and lines[0].startswith("[")
