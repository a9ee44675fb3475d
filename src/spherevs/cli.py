"""Command line: ``spherevs simulate | reproduce | stability | bench``."""
from __future__ import annotations

import json
import pathlib
import sys
import warnings

import typer
from typer.core import TyperGroup

try:                                    # typer >= 0.2x vendors click; its no-args-help signal
    from typer._click.exceptions import NoArgsIsHelpError as _NoArgsHelp
except ImportError:                     # pragma: no cover - older typer on the real click
    from click.exceptions import NoArgsIsHelpError as _NoArgsHelp


class _OneLineErrors(TyperGroup):
    """Bad options and arguments end with exit 2 and ONE line on stderr (``error: ...`` naming the
    option and the value), not click's usage box."""

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except _NoArgsHelp as exc:                            # bare `spherevs`: the help
            exc.show()
            sys.exit(exc.exit_code)
        except typer.Abort:
            typer.echo("error: aborted", err=True)
            sys.exit(1)
        except typer.TyperException as exc:                  # usage errors: bad option, value...
            where = f"{exc.ctx.command_path}: " if getattr(exc, "ctx", None) is not None else ""
            typer.echo(f"error: {_one_line(where + exc.format_message())}", err=True)
            sys.exit(getattr(exc, "exit_code", 2))
        sys.exit(rv if isinstance(rv, int) else 0)


app = typer.Typer(add_completion=False, no_args_is_help=True, cls=_OneLineErrors,
                  help="Visual servoing from spherical targets (Tatsambon Fomena & Chaumette, T-RO 2009).")


def _one_line(msg):
    """``msg`` on one printable line: control characters (newlines, separators, in a file name too)
    are shown escaped."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(msg))


def _fail(msg):
    typer.echo(f"error: {_one_line(msg)}", err=True)
    raise typer.Exit(2)


def _load(path):
    from .scenario import ScenarioError, load_scenario
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            sc = load_scenario(path)
        except ScenarioError as exc:
            _fail(str(exc))
    for w in caught:
        typer.echo(f"warning: {w.message}", err=True)
    return sc


def _check_out_folder(out, option="--out"):
    """Fail (one line) before any work when the output folder cannot be a folder."""
    if out.exists() and not out.is_dir():
        _fail(f"{option}: {out} exists and is not a folder")
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                _fail(f"{option}: {out}: {parent} is not a folder")
            break


def _check_out_file(path, option="--out"):
    """Fail (one line) before any work when ``path`` cannot be written as a regular file."""
    if path.exists() and not path.is_file():
        _fail(f"{option}: {path} exists and is not a regular file")
    _check_out_folder(path.parent, option)


@app.command()
def simulate(scenario: pathlib.Path = typer.Argument(..., help="Scenario TOML file."),
             out: pathlib.Path = typer.Option(None, "--out", help="Output folder (default results/<name>)."),
             plot: bool = typer.Option(False, "--plot", help="Also write run.png (paper-style panels)."),
             images: bool = typer.Option(False, "--images", help="Close the loop through rendered images "
                                         "(render, measure from pixels, control, move)."),
             video: pathlib.Path = typer.Option(None, "--video", help="Save the camera view with overlays "
                                                "(FILE.gif, or .mp4 with imageio-ffmpeg).")):
    """Run one closed loop; write DIR/trace.csv and DIR/summary.json."""
    from .fileio import FileError
    from .scenario import ScenarioError, check_budgets
    from .simulation import Simulation
    if video is not None and video.suffix.lower() not in (".gif", ".mp4"):
        _fail(f"--video: expected a .gif or .mp4 file name, got {video}")
    out = out or pathlib.Path("results") / scenario.stem
    _check_out_folder(out)
    if video is not None:
        _check_out_file(video, "--video")
    sc = _load(scenario)
    if images and sc.images_config is None:
        sc = sc.replace(images_config={})
    try:
        check_budgets(sc, images=images or video is not None or sc.images_config is not None)
        res = Simulation(sc).run()
    except ScenarioError as exc:            # e.g. a target that only the image loop can image
        _fail(f"{scenario}: {exc}")
    try:
        res.write(out)
    except FileError as exc:
        _fail(f"--out: {exc}")
    if plot:
        from .plotting import run_figure
        try:
            run_figure(res, sc.camera, scenario.stem, out / "run.png")
        except (FileError, OSError) as exc:
            _fail(f"--plot: {out / 'run.png'}: cannot write ({getattr(exc, 'strerror', None) or exc})")
    if video is not None:
        from .plotting import save_video
        try:
            save_video(res, sc if sc.images_config is not None else sc.replace(images_config={}), video)
        except ValueError as exc:           # FileError included
            _fail(str(exc))
    s = res.summary()
    typer.echo(f"{s['status']}: {s['iterations']} iterations, final |e| = {s['final_error_norm']:.3e}"
               + (f" ({s['reason']})" if s["reason"] else "") + f"; wrote {out}/trace.csv, summary.json")


@app.command()
def reproduce(out: pathlib.Path = typer.Option(pathlib.Path("results"), "--out",
                                               help="Output folder.")):
    """Reproduce the paper's results: figures, report.md and claims.json."""
    from rich.console import Console
    from .experiments import reproduce as run
    console = Console(stderr=True)
    with console.status("reproducing") as status:
        claims = run(out, progress=lambda t: status.update(t))
    held = sum(c.holds for c in claims)
    for c in claims:
        console.print(f"[{'green' if c.holds else 'red'}]{'holds' if c.holds else 'FAILS'}[/] {c.id}")
    typer.echo(f"{held} of {len(claims)} claims hold; wrote {out}/report.md, {out}/claims.json")


@app.command()
def measure(image: pathlib.Path = typer.Argument(..., help="Image file (8-bit grey or RGB)."),
            camera: pathlib.Path = typer.Option(..., "--camera", help="Camera: spherevs TOML, OpenCV "
                                                "FileStorage YAML/XML, Kalibr camchain YAML or ViSP XML."),
            radius: float = typer.Option(..., "--radius", help="Ball radius, m."),
            marks: int = typer.Option(0, "--marks", min=0, help="Number of marks to expect."),
            polarity: str = typer.Option("bright", "--polarity", help="bright | dark ball."),
            kind: str = typer.Option(None, "--kind", help="Target kind for the marks: cc | special."),
            as_json: bool = typer.Option(False, "--json", help="Print JSON.")):
    """Measure s = O/R (and the marks) in one image file."""
    from .imaging.commands import measure_command
    raise typer.Exit(measure_command(str(image), str(camera), radius, marks=marks, polarity=polarity,
                                     as_json=as_json, kind=kind))


@app.command()
def track(video: pathlib.Path = typer.Argument(..., help="Video file or folder of images."),
          camera: pathlib.Path = typer.Option(..., "--camera", help="Camera file (as for measure)."),
          radius: float = typer.Option(..., "--radius", help="Ball radius, m."),
          goal: pathlib.Path = typer.Option(..., "--goal", help="Goal TOML: s = [...], image = ..., or cMo."),
          out: pathlib.Path = typer.Option(pathlib.Path("results/track.csv"), "--out", help="Output CSV."),
          marks: int = typer.Option(0, "--marks", min=0, help="Number of marks to expect."),
          polarity: str = typer.Option("bright", "--polarity", help="bright | dark ball.")):
    """Per-frame s, e and the velocity command of a video, to CSV."""
    from .imaging.commands import track_command
    _check_out_file(out)
    raise typer.Exit(track_command(str(video), str(camera), radius, str(goal), str(out), marks=marks,
                                   polarity=polarity))


@app.command()
def campaign(name: str = typer.Argument(..., help="A campaign TOML file, or 'table1' (the paper's Table I)."),
             out: pathlib.Path = typer.Option(pathlib.Path("results"), "--out", help="Output folder."),
             resume: bool = typer.Option(False, "--resume", help="Keep the chunks already written in --out."),
             scheduler: str = typer.Option(None, "--scheduler", help="Dask scheduler address tcp://HOST:PORT."),
             workers: int = typer.Option(None, "--workers", min=1,
                                         help="Local Dask cluster of N worker processes (127.0.0.1)."),
             runs: int = typer.Option(None, "--runs", min=1, help="table1: number of random starts (100)."),
             seed: int = typer.Option(None, "--seed", help="table1: random seed (0)."),
             law: str = typer.Option("classical", "--law", help="table1: control law, classical (19) or qp."),
             setting: list[str] = typer.Option([], "--set", help="table1: override a parameter, KEY=VALUE "
                                               "(e.g. cap_half_angle_deg=45).")):
    """Run a campaign of closed loops, chunk by chunk (resumable, optionally on a Dask cluster)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
    from .campaign import load_campaign, run_campaign
    from .scenario import ScenarioError
    cols = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    try:
        if name == "table1":
            import dataclasses
            from .experiments.table1 import Table1Config, run_table1
            if law not in ("classical", "qp"):
                _fail(f"--law: unknown law {law!r} (expected 'classical' or 'qp')")
            fields = {f.name: f.type for f in dataclasses.fields(Table1Config) if f.name != "law"}
            kw = {k: v for k, v in (("runs", runs), ("seed", seed)) if v is not None}
            kw["law"] = law
            for item in setting:
                key, _, val = item.partition("=")
                if key not in fields or key in ("runs", "seed"):
                    _fail(f"--set {key}: unknown parameter (expected one of "
                          f"{sorted(set(fields) - {'runs', 'seed'})})")
                try:
                    kw[key] = int(val) if fields[key] in (int, "int") else float(val)
                except ValueError:
                    _fail(f"--set {key}: not a number: {val!r}")
            with Progress(*cols, transient=True) as prog:
                task = prog.add_task("Table I chunks", total=None)
                summary, _ = run_table1(Table1Config(**kw), out, scheduler=scheduler, workers=workers,
                                        resume=resume,
                                        progress=lambda d, n: prog.update(task, completed=d, total=n))
            typer.echo(json.dumps(summary, indent=2))
            typer.echo(f"wrote {out}/table1.json, {out}/table1_paths.png, {out}/runs.csv")
            return
        if runs is not None or seed is not None or setting or law != "classical":
            _fail("--runs, --seed, --set and --law apply to 'table1'; a campaign file sets them in [campaign]")
        cfg = load_campaign(name)
        with Progress(*cols, transient=True) as prog:
            task = prog.add_task("chunks", total=cfg.n_chunks)
            summary = run_campaign(cfg, out, resume=resume, scheduler=scheduler, workers=workers,
                                   progress=lambda d, n: prog.update(task, completed=d, total=n))
    except ScenarioError as exc:
        _fail(str(exc))
    for f, d in summary["features"].items():
        typer.echo(f"{f}: success rate {d['success_rate']:.3f} ({d['failures']} failures of "
                   f"{summary['runs']})")
    typer.echo(f"wrote {out}/runs.csv, {out}/summary.json, {out}/summary.md and plots")


@app.command()
def stability(scenario: pathlib.Path = typer.Argument(..., help="Scenario TOML file."),
              as_json: bool = typer.Option(False, "--json", help="Print JSON.")):
    """Section IV at the scenario's goal: eigenvalues under modelling and calibration errors."""
    from .analysis import stability_report
    from .scenario import ScenarioError
    try:
        rep = stability_report(_load(scenario)).as_dict()
    except ScenarioError as exc:
        _fail(str(exc))
    if as_json:
        typer.echo(json.dumps(rep, indent=2))
        return
    for k, v in rep.items():
        typer.echo(f"{k}: {v}")


@app.command()
def bench(as_json: bool = typer.Option(False, "--json", help="Print JSON."),
          quick: bool = typer.Option(False, "--quick", help="Step times only, fewer repetitions."),
          out: pathlib.Path = typer.Option(pathlib.Path("results"), "--out",
                                           help="Folder for bench.json and bench_scaling.png.")):
    """Time the control step against plain numpy (and ViSP where installed), the batched throughput,
    a 1e5-run campaign and Table I, in one invocation."""
    from .bench import bench as run
    res = run(quick=quick, out_dir=None if quick else out)
    if not quick:
        out.mkdir(parents=True, exist_ok=True)
        (out / "bench.json").write_text(json.dumps(res, indent=2) + "\n")
    if as_json:
        typer.echo(json.dumps(res))
        return
    st, nb, vi = res["step_us"], res["baseline_us"]["numpy"], res["baseline_us"]["visp"]
    bp = res["step_us_by_path"]["3dof"]
    if bp["compiled"] is not None:
        typer.echo(f"3dof step: compiled (spherevs.fast) {bp['compiled']:.2f} us, NumPy path {bp['numpy']:.2f} us")
    for k in ("3dof", "6dof"):
        line = f"{k} step (moments -> v): {st[k]:.2f} us; numpy baseline {nb[k]:.2f} us (x{st[k] / nb[k]:.2f})"
        if vi:
            line += f"; ViSP {vi[k]:.2f} us (x{st[k] / vi[k]:.2f})"
        typer.echo(line)
    if res.get("qp_step_us"):
        q = res["qp_step_us"]
        typer.echo(f"6dof QP law step: {q['qp_unconstrained']:.1f} us (no constraint active), "
                   f"{q['qp_constrained']:.1f} us (QP solved); classical law step {q['classical']:.1f} us")
    if res.get("imaging"):
        typer.echo(f"imaging (640x480): {json.dumps(res['imaging'])}")
    if res["throughput_steps_per_s"]["1"] is not None:
        for n, v in res["throughput_steps_per_s"].items():
            typer.echo(f"batched N = {n}: {v:.3g} run-steps/s, peak {res['peak_memory_mb'][n]:.1f} MB")
        typer.echo(f"1e5-run campaign: {res['campaign_1e5_s']:.1f} s; Table I (100 runs x 2 sets): "
                   f"{res['table1_s']:.2f} s")


def main():
    try:
        app()
    except KeyboardInterrupt:
        sys.exit(130)


if __name__ == "__main__":
    main()
