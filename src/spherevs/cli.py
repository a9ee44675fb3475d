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


def _use_agg():
    """The command line writes figures to files: select matplotlib's Agg backend before any command
    imports pyplot (the library itself never selects a backend, so notebooks keep theirs)."""
    import os
    mpl = sys.modules.get("matplotlib")
    if mpl is None:
        os.environ["MPLBACKEND"] = "Agg"           # read when matplotlib is first imported
    else:
        mpl.use("Agg")


def _version(value: bool):
    if value:
        from . import __version__
        typer.echo(f"spherevs {__version__}")
        raise typer.Exit()


@app.callback()
def _main(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="Print the version and exit.")):
    """Visual servoing from spherical targets (Tatsambon Fomena & Chaumette, T-RO 2009)."""
    _use_agg()
    _compile_notices()


def _compile_notices():
    """On a terminal, say on stderr when a numba kernel compiles (the first use in a fresh clone, or
    after an edit: up to a minute per kernel, silent otherwise); piped or captured output stays clean."""
    if sys.stderr.isatty():
        from . import jitcache
        jitcache.notify_compiles(_compile_notice)


def _compile_notice(name, seconds):
    name = name.removeprefix("spherevs.")
    text = (f"compiling {name} (numba, once: then cached on disk) ..." if seconds is None
            else f"compiled {name} in {seconds:.0f} s")
    # a line of its own: the carriage return and erase-line clear a spinner drawn on the terminal's
    # current line (a worker process's too); within a rich live display, rich prints it above
    print("\r\x1b[2K" + text, file=sys.stderr, flush=True)


def _one_line(msg):
    """``msg`` on one printable line: control characters (newlines, separators, in a file name too)
    are shown escaped."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(msg))


def _step_log(what, every_s=5.0):
    """``progress(k, K)`` for a long loop: plain, timestamped lines on stderr (a log file or a
    terminal alike) at the first step and then at most every ``every_s`` seconds."""
    import time
    t0 = time.monotonic()
    last = [None]

    def progress(k, K):
        now = time.monotonic()
        if last[0] is None or now - last[0] >= every_s:
            last[0] = now
            print(f"[{now - t0:7.1f} s] {what}: step {k} of at most {K}", file=sys.stderr, flush=True)
    return progress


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
    if video is not None:                   # before the run: a missing video writer is said now, not after
        from .plotting import check_video_writer
        try:
            check_video_writer(video)
        except ValueError as exc:
            _fail(str(exc))
    out = out or pathlib.Path("results") / scenario.stem
    _check_out_folder(out)
    if video is not None:
        _check_out_file(video, "--video")
    sc = _load(scenario)
    if images and sc.images_config is None:
        sc = sc.replace(images_config={})
    try:
        check_budgets(sc, images=images or video is not None or sc.images_config is not None)
        res = Simulation(sc).run(progress=_step_log("image loop") if sc.images_config is not None else None)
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
                                               help="Output folder."),
              quick: bool = typer.Option(False, "--quick", help="A cut-down subset (checks the machinery; "
                                         "its verdicts are not the reproduction's)."),
              groups: str = typer.Option(None, "--groups", help="Comma-separated claim groups to run (default "
                                         "all): perspective, paracatadioptric, stability, table1, sixdof, "
                                         "images, mujoco, beyond.")):
    """Reproduce the paper's results: figures, report.md and claims.json."""
    from rich.console import Console
    from .experiments import reproduce as run
    from .experiments.report import CLAIM_GROUPS
    names = [g[0] for g in CLAIM_GROUPS]
    want = None
    if groups is not None:
        want = [g.strip() for g in groups.split(",") if g.strip()]
        bad = [g for g in want if g not in names] or ([] if want else [groups])
        if bad:
            _fail(f"--groups: unknown group {bad[0]!r} (one of {', '.join(names)})")
    kw = {} if want is None else {"groups": want}
    console = Console(stderr=True)
    if console.is_terminal:
        with console.status("reproducing") as status:
            claims = run(out, progress=lambda t: status.update(t), quick=quick, **kw)
    else:                   # a log file or a pipe: one plain, timestamped line per step, flushed
        import time
        t0 = time.monotonic()

        def log(text):
            print(f"[{time.monotonic() - t0:7.1f} s] {text}", file=sys.stderr, flush=True)
        log("reproducing")
        claims = run(out, progress=log, quick=quick, **kw)
    colour = {"reproduced": "green", "partly": "yellow", "not reproduced": "red", "beyond the paper": "cyan"}
    for c in claims:
        console.print(f"[{colour.get(c.verdict, 'white')}]{c.verdict}[/] {c.id}")
    counts = {v: sum(c.verdict == v for c in claims) for v in colour}
    typer.echo(f"{len(claims)} claims: " + ", ".join(f"{n} {v}" for v, n in counts.items())
               + f"; wrote {out}/report.md, {out}/claims.json")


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
def track(video: pathlib.Path = typer.Argument(..., help="Video file, folder of images, camera device index or ROS 2 bag."),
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


def _int_option(value, opt, low):
    """``value`` (str or None) of an integer option, >= ``low``; one-line exit 2 otherwise."""
    if value is None:
        return None
    try:
        v = int(str(value).strip())
    except ValueError:
        _fail(f"{opt}: expected an integer, got {value!r}")
    if v < low:
        _fail(f"{opt} must be >= {low}, got {v}")
    return v


@app.command()
def servo(source: str = typer.Argument(..., help="Camera device index, video, folder of images, or ROS 2 bag "
                                       "(.mcap / .db3 file or rosbag2 folder)."),
          camera: pathlib.Path = typer.Option(None, "--camera", help="Camera file (as for measure); optional "
                                              "for a bag with camera_info."),
          radius: float = typer.Option(..., "--radius", help="Ball radius, m."),
          goal: pathlib.Path = typer.Option(..., "--goal", help="Goal TOML: s = [...], image = ..., or cMo."),
          out: pathlib.Path = typer.Option(None, "--out", help="FILE.csv, FILE.jsonl, FILE.mcap or a rosbag2 "
                                           "folder (default: CSV on stdout)."),
          fmt: str = typer.Option(None, "--format", help="csv | jsonl on stdout (default csv)."),
          image_topic: str = typer.Option(None, "--image-topic", help="Bag: the sensor_msgs/msg/Image topic."),
          camera_info_topic: str = typer.Option(None, "--camera-info-topic",
                                                help="Bag: the sensor_msgs/msg/CameraInfo topic."),
          marks: int = typer.Option(0, "--marks", min=0, help="Number of marks to expect (0, or 2: sn)."),
          polarity: str = typer.Option("bright", "--polarity", help="bright | dark ball."),
          smoothing: float = typer.Option(0.0, "--smoothing", help="Start smoothing mu, 1/s (0: none)."),
          period: float = typer.Option(0.04, "--period", help="Frame period of sources without stamps, and "
                                       "of the first frame, s."),
          max_frames: int = typer.Option(None, "--max-frames", min=1, help="Stop after N frames.")):
    """One velocity command per frame (s, e, twist, latency) from a camera, video, images or ROS 2 bag."""
    import math
    from .fileio import FileError
    from .imaging import commands as cmds
    from .imaging.calibration_io import CalibrationError, load_camera
    from .servo import CommandWriter, Servo, ServoError, open_source
    user_errors = (ServoError, FileError, CalibrationError, getattr(cmds, "_Fail", ServoError))
    try:
        from .rosbag_io import BagError
        user_errors += (BagError,)
    except ImportError:                      # without the extra 'ros': bags are refused by open_source
        pass
    writer = src = None
    n = lost = 0
    try:
        if not (math.isfinite(radius) and radius > 0):
            raise ServoError(f"--radius must be a number > 0 (m), got {radius!r}")
        if polarity not in ("bright", "dark"):
            raise ServoError(f"--polarity must be 'bright' or 'dark', got {polarity!r}")
        if marks not in (0, 2):
            raise ServoError(f"--marks: expected 0 (features s) or 2 (features sn), got {marks}")
        if not (math.isfinite(period) and period > 0):
            raise ServoError(f"--period must be a number > 0 (s), got {period!r}")
        if not (math.isfinite(smoothing) and smoothing >= 0):
            raise ServoError(f"--smoothing must be a number >= 0 (1/s), got {smoothing!r}")
        cam = None
        if camera is not None:
            try:
                cam = load_camera(camera)
            except CalibrationError as exc:
                raise ServoError(f"bad calibration: {exc}") from None
        src = open_source(source, period=period, image_topic=image_topic, camera_info_topic=camera_info_topic, max_frames=max_frames)
        cam = cam or src.camera
        if cam is None:
            raise ServoError(f"--camera: needed ({source} has no camera_info)")
        g = cmds.load_goal(str(goal), cam, radius, marks, polarity)
        sv = Servo.for_goal(cam, radius, g, marks, polarity, smoothing=smoothing, period=period).warm_up()
        writer = CommandWriter(sv, None if out is None else str(out), fmt)
        try:
            for frame in src:
                try:
                    cmd = sv.step(frame.image, frame.stamp)
                except ServoError as exc:
                    raise ServoError(f"{source} frame {frame.name}: {exc}") from None
                writer.write(frame, cmd)
        except KeyboardInterrupt:            # a live camera: Ctrl-C ends the stream, the output is kept
            pass
        if writer.n == 0:
            raise ServoError(f"{source}: no frames (no image messages on the topic, or none read)")
        writer.close()
        n, lost = writer.n, writer.lost
    except user_errors as exc:
        if writer is not None:
            writer.abort()
        if src is not None and hasattr(src, "close"):
            src.close()
        _fail(str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
    typer.echo(f"wrote {n} commands to {out if out is not None else 'stdout'} ({lost} lost)", err=True)


@app.command()
def campaign(name: str = typer.Argument(..., help="A campaign TOML file, or 'table1' (the paper's Table I)."),
             out: pathlib.Path = typer.Option(pathlib.Path("results"), "--out", help="Output folder."),
             resume: bool = typer.Option(False, "--resume", help="Keep the valid chunks already written in "
                                         "--out (damaged or foreign ones are recomputed; a changed campaign "
                                         "is refused)."),
             scheduler: str = typer.Option(None, "--scheduler", help="Dask scheduler address tcp://HOST:PORT "
                                           "or tls://HOST:PORT (a scheduler runs tasks from anyone who can "
                                           "reach it: use TLS on shared machines)."),
             tls_ca_file: pathlib.Path = typer.Option(None, "--tls-ca-file", help="--scheduler over TLS: CA "
                                                      "certificate file."),
             tls_cert: pathlib.Path = typer.Option(None, "--tls-cert", help="--scheduler over TLS: client "
                                                   "certificate file."),
             tls_key: pathlib.Path = typer.Option(None, "--tls-key", help="--scheduler over TLS: client key file."),
             workers: str = typer.Option(None, "--workers", help="Run the chunks on N local worker processes "
                                         "(no server, no socket)."),
             plots: bool = typer.Option(True, "--plots/--no-plots", help="Draw the robustness plots."),
             runs: str = typer.Option(None, "--runs", help="table1: number of random starts (100)."),
             seed: str = typer.Option(None, "--seed", help="table1: random seed (0, >= 0)."),
             law: str = typer.Option("classical", "--law", help="table1: control law, classical (19) or qp."),
             setting: list[str] = typer.Option([], "--set", help="table1: override a parameter, KEY=VALUE "
                                               "(e.g. cap_half_angle_deg=45).")):
    """Run a campaign of closed loops, chunk by chunk (resumable, on local workers or a Dask cluster)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
    from .campaign import check_scheduler, dask_security, load_campaign, run_campaign
    from .fileio import FileError
    from .scenario import ScenarioError
    cols = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    n_workers = _int_option(workers, "--workers", 1)
    runs = _int_option(runs, "--runs", 1)
    seed = _int_option(seed, "--seed", 0)
    notice = lambda msg: typer.echo(f"warning: {msg}", err=True)  # noqa: E731
    try:
        security = dask_security(tls_ca_file, tls_cert, tls_key)
        if scheduler is not None and n_workers is not None:
            _fail("--scheduler and --workers: give one (a remote Dask cluster, or local worker processes)")
        if security is not None and scheduler is None:
            _fail("--tls-ca-file, --tls-cert, --tls-key apply to --scheduler")
        if scheduler is not None:
            check_scheduler(scheduler, tls=security is not None)
        par = dict(scheduler=scheduler, workers=n_workers, resume=resume, security=security, notice=notice,
                   plots=plots)
        if name == "table1":
            import dataclasses
            from .experiments.table1 import Table1Config, json_safe, run_table1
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
            try:
                t1 = Table1Config(**kw).validate()
            except ScenarioError as exc:
                key = str(exc).split(" ")[0]
                _fail(f"--{key} {str(exc).split(' ', 1)[1]}" if key in ("runs", "seed") else f"--set {exc}")
            with Progress(*cols, transient=True) as prog:
                task = prog.add_task("Table I chunks", total=None)
                summary, _ = run_table1(t1, out, progress=lambda d, n: prog.update(task, completed=d, total=n),
                                        **par)
            typer.echo(json.dumps(json_safe(summary), indent=2, allow_nan=False))
            typer.echo(f"wrote {out}/table1.json, {out}/table1_paths.png, {out}/runs.csv")
            return
        if runs is not None or seed is not None or setting or law != "classical":
            _fail("--runs, --seed, --set and --law apply to 'table1'; a campaign file sets them in [campaign]")
        cfg = load_campaign(name)
        with Progress(*cols, transient=True) as prog:
            task = prog.add_task("chunks", total=cfg.n_chunks)
            summary = run_campaign(cfg, out, progress=lambda d, n: prog.update(task, completed=d, total=n),
                                   **par)
    except (ScenarioError, FileError) as exc:
        _fail(str(exc))
    for f, d in summary["features"].items():
        typer.echo(f"{f}: success rate {d['success_rate']:.3f} ({d['failures']} of {d['runs']} not converged: "
                   f"{d['slow']} slow, still converging at the iteration cap; {d['failed']} failed)")
    typer.echo(f"wrote {out}/runs.csv, {out}/summary.json, {out}/summary.md" + (" and plots" if plots else ""))


@app.command()
def stability(scenario: pathlib.Path = typer.Argument(..., help="Scenario TOML file."),
              as_json: bool = typer.Option(False, "--json", help="Print JSON (complex values as {re, im}).")):
    """The closed loop linearised at the scenario's goal, for every feature set and camera model:
    eigenvalues with the calibration errors (exact, by finite differences through the pipeline), with
    modelling error only (closed form), and the paper's E* model where it applies."""
    from .analysis import stability_report
    from .scenario import ScenarioError
    try:
        rep = stability_report(_load(scenario))
    except ScenarioError as exc:
        _fail(str(exc))
    typer.echo(rep.json() if as_json else rep.text())


@app.command()
def bench(as_json: bool = typer.Option(False, "--json", help="Print JSON."),
          quick: bool = typer.Option(False, "--quick", help="Step times only, fewer repetitions."),
          out: pathlib.Path = typer.Option(pathlib.Path("results"), "--out",
                                           help="Folder for bench.json (and bench_scaling.png).")):
    """Time the control step against plain numpy (and ViSP where installed), the batched throughput,
    a 1e5-run campaign and Table I, in one invocation."""
    from .bench import bench as run, ratio_text
    from .fileio import FileError, json_safe, write_atomic
    res = run(quick=quick, out_dir=None if quick else out)
    try:
        write_atomic(out / "bench.json", json.dumps(json_safe(res), indent=2) + "\n")
    except FileError as exc:
        _fail(f"--out: {exc}")
    if as_json:
        typer.echo(json.dumps(json_safe(res)))
        return
    m = res["machine"]
    typer.echo(f"machine: {m['cores']} cores, load {m['load_average_1_5_15']}, {m['platform']}, "
               f"numpy {m['numpy']}, numba {m['numba']}, {m['date']}")
    st, nb, vi = res["step_us"], res["baseline_us"]["numpy"], res["baseline_us"]["visp"]
    bp = res["step_us_by_path"]
    for k in ("3dof", "6dof"):
        path = "compiled" if bp[k]["compiled"] is not None else "NumPy"
        line = (f"{k} step (moments -> v): {st[k]:.2f} us ({path}; NumPy path {bp[k]['numpy']:.2f} us); "
                f"{ratio_text(st[k], nb[k], 'plain numpy')}")
        if vi:
            line += f"; {ratio_text(st[k], vi[k], 'ViSP')} (ViSP vpServo {vi[k]:.2f} us)"
        typer.echo(line)
    if not vi:
        typer.echo(f"ViSP baseline skipped: {res['visp_skipped_because']}")
    else:
        typer.echo("ViSP baseline: the generic vpServo API (an SVD pseudo-inverse per step), "
                   "bench/visp_step.cpp")
    if res.get("qp_step_us"):
        q = res["qp_step_us"]
        typer.echo(f"6dof QP law step: {q['qp_unconstrained']:.1f} us (no constraint active), "
                   f"{q['qp_constrained']:.1f} us (QP solved), {q['qp_relaxed']:.1f} us (relaxed); "
                   f"classical law through the NumPy control_law {q['classical']:.1f} us")
        if q.get("loop"):
            typer.echo("  in the compiled batch loop, per run-step: " + ", ".join(
                f"{k} {v:.1f} us" for k, v in q["loop"].items()))
    if res.get("table1_qp_s") is not None:
        typer.echo(f"Table I with the QP law (100 runs x 2 sets): {res['table1_qp_s']:.2f} s")
    im = res.get("imaging")
    if im:
        typer.echo("imaging, 640x480 frame, ms (a full-frame cv2.moments on the same images: "
                   f"{im['baseline_ms']['cv2_moments_full']:.3f} ms):")
        typer.echo(f"  {'camera':<18}{'render ball':>12}{'render CC+noise':>16}{'measure ball':>14}"
                   f"{'region only':>13}{'tracking':>10}{'measure marks':>15}")
        for name, r in im["render_ms"].items():
            ms = im["measure_ms"][name]
            typer.echo(f"  {name:<18}{r['ball']:>12.3f}{r['cc_noise']:>16.3f}{ms['ball']:>14.3f}"
                       f"{ms['ball_region_only']:>13.3f}{ms['ball_tracking']:>10.3f}{ms['marks']:>15.3f}")
    sl = res.get("servo_latency_us")
    if sl:
        typer.echo("servo (spherevs.Servo.step: measure + control, 640x480 frame, perspective): "
                   + "; ".join(f"{k} {v['step_us'] / 1e3:.3f} ms (measure {v['measure_us'] / 1e3:.3f} ms, "
                               f"control {v['control_us'] / 1e3:.3f} ms)" for k, v in sl.items()))
    if res["throughput_steps_per_s"]["1"] is not None:
        for n, v in res["throughput_steps_per_s"].items():
            typer.echo(f"batched N = {n}: {v:.3g} run-steps/s, peak {res['peak_memory_mb'][n]:.1f} MB")
        typer.echo(f"1e5-run campaign: {res['campaign_1e5_s']:.1f} s; Table I (100 runs x 2 sets): "
                   f"{res['table1_s']:.2f} s")
    typer.echo(f"wrote {out}/bench.json")


def main():
    try:
        app()
    except KeyboardInterrupt:
        sys.exit(130)
    except ModuleNotFoundError as exc:      # an optional dependency this command needs
        if exc.name != "cv2":
            raise
        typer.echo("error: this command needs OpenCV (any build): pip install 'spherevs[opencv]', "
                   "or opencv-python / a system python3-opencv", err=True)
        sys.exit(2)


if __name__ == "__main__":
    main()
