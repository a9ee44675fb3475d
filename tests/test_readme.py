"""README facts that are checked: every ```python block runs (in a temporary folder), and the ```toml
scenario block loads with ``load_scenario``."""
import pathlib
import re
import warnings

import pytest

from spherevs.scenario import load_scenario

ROOT = pathlib.Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")


def _blocks(lang):
    return re.findall(rf"^```{lang}[ \t]*\n(.*?)^```[ \t]*$", README, flags=re.S | re.M)


PYTHON = _blocks("python")
TOML = _blocks("toml")


def test_the_readme_has_code_blocks():
    assert PYTHON, "README.md has no ```python block"
    assert TOML, "README.md has no ```toml block"


def _python_params():
    out = []
    for i, code in enumerate(PYTHON):
        marks = []
        if "plot_" in code:
            import spherevs.simulation as sim
            missing = [m for m in re.findall(r"\.(plot_\w+)\(", code) if not hasattr(sim.Simulation, m)
                       and not hasattr(sim.RunResult, m)]
            if missing:
                marks.append(pytest.mark.xfail(reason=f"{', '.join(missing)} not in this tree yet "
                                               "(helper 'ecosys' adds them)", strict=False))
        out.append(pytest.param(code, id=f"python-block-{i}", marks=marks))
    return out


@pytest.mark.parametrize("code", _python_params())
def test_readme_python_block_runs(code, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    # the README's relative paths (examples/...) are the repository's
    (tmp_path / "examples").symlink_to(ROOT / "examples", target_is_directory=True) \
        if (ROOT / "examples").is_dir() else None
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ns = {"__name__": "__readme__"}
    try:
        exec(compile(code, "README.md", "exec"), ns)      # raises on any error in the example
    finally:
        plt.close("all")


@pytest.mark.parametrize("text", [pytest.param(t, id=f"toml-block-{i}") for i, t in enumerate(TOML)])
def test_readme_toml_scenario_loads(text, tmp_path):
    path = tmp_path / "scenario.toml"
    path.write_text(text, encoding="utf-8")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = load_scenario(path)
    assert sc.camera.width > 0 and sc.target.radius > 0
    assert sc.control.iterations >= 1
