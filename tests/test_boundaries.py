"""Boundaries (issue 10): every bad scenario, goal or image file and every bad option value gives
exit 2 and ONE line on stderr naming the file and the field (or the option), never a traceback;
inputs whose size would exhaust memory are refused before anything is allocated; outputs are
written atomically; a run that loses the target ends its trace with the final-state row.

The commands run in-process (typer's CliRunner); the memory cases run in a subprocess under
``RLIMIT_AS = 4 GB``."""
import errno
import json
import math
import os
import pathlib
import resource
import struct
import subprocess
import sys
import zlib

import cv2
import numpy as np
import pytest
import scipy.linalg
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from spherevs.cli import app

runner = CliRunner()
# modest example counts keep the file under a minute; SPHEREVS_FUZZ_EXAMPLES=500 for a deeper search
FUZZ = settings(max_examples=int(os.environ.get("SPHEREVS_FUZZ_EXAMPLES", 40)), deadline=None,
                derandomize="SPHEREVS_FUZZ_EXAMPLES" not in os.environ,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

BASE = {
    "camera": {"model": "perspective", "px": 800.0, "py": 800.0, "u0": 320.0, "v0": 240.0,
               "width": 640, "height": 480},
    "target": {"kind": "sphere", "radius": 0.02},
    "control": {"features": "s", "gain": 0.5, "iterations": 20},
    "start": {"cMo": [[1, 0, 0, 0.1], [0, 1, 0, -0.08], [0, 0, 1, 0.48], [0, 0, 0, 1]]},
    "goal": {"cMo": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.3], [0, 0, 0, 1]]},
}


# -- a TOML writer written for the tests (any value, nan / inf, top-level scalars first) ----------
def _val(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {_val(x)}" for k, x in v.items()) + "}"
    return "[" + ", ".join(_val(x) for x in v) + "]"


def toml_text(d):
    out = [f"{json.dumps(k)} = {_val(v)}" for k, v in d.items() if not isinstance(v, dict)]
    for sec, tab in d.items():
        if isinstance(tab, dict):
            out.append(f"[{json.dumps(sec)}]")
            out += [f"{json.dumps(k)} = {_val(v)}" for k, v in tab.items()]
    return "\n".join(out) + "\n"


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
    """Generated option values may be relative paths: they land in the test's folder."""
    monkeypatch.chdir(tmp_path)


def one_error_line(r, code=2):
    """The single ``error:`` line of a failed command (warnings aside), after checking the contract."""
    assert r.exit_code == code, (r.exit_code, r.output, repr(r.exception))
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    assert "Traceback" not in r.output and "Traceback" not in r.stderr
    err = [ln for ln in r.stderr.splitlines() if ln.strip() and not ln.startswith("warning:")]
    assert len(err) == 1 and err[0].startswith("error: "), r.stderr
    return err[0]


def simulate(path, out):
    return runner.invoke(app, ["simulate", str(path), "--out", str(out)])


# -- scenario files --------------------------------------------------------------------------------
scalars = st.one_of(st.integers(-5, 50), st.integers(10 ** 12, 10 ** 30), st.integers(-10 ** 30, -1),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=6), st.booleans())
values = st.one_of(scalars, st.lists(scalars, max_size=5),
                   st.lists(st.lists(st.floats(-2, 2) | st.integers(-2, 2), max_size=5), max_size=5),
                   st.dictionaries(st.sampled_from(["a", "px", "kind", "cMo"]), scalars, max_size=2))
FIELDS = [(sec, key) for sec, tab in BASE.items() for key in tab] + [
    ("control", k) for k in ("route", "interaction", "n_contour", "stop_tolerance", "law", "radius_estimate",
                             "period", "gain_zero", "max_linear_velocity", "divergence_factor")] + [
    ("calibration_error", k) for k in ("px", "u0", "xi", "k1")] + [
    ("target", "marks"), ("camera", "xi"), ("camera", "phi"), ("plant", "kind"), ("plant", "q0"),
    ("images", "noise"), ("name", None), ("bogus", None)] + [(sec, None) for sec in BASE]


@FUZZ
@given(field=st.sampled_from(FIELDS), value=values)
def test_fuzzed_scenario_fields(tmp_path, field, value):
    """One field (or a whole table) of a valid scenario replaced by a generated value: the run either
    goes (exit 0) or stops with exit 2 and one line naming the file."""
    d = json.loads(json.dumps(BASE))
    sec, key = field
    if key is None:
        d[sec] = value
    else:
        d.setdefault(sec, {})
        if not isinstance(d[sec], dict):
            d[sec] = {}
        d[sec][key] = value
    p = tmp_path / "fuzz.toml"
    p.write_text(toml_text(d))
    r = simulate(p, tmp_path / "out")
    if r.exit_code != 0:
        line = one_error_line(r)
        assert str(p) in line


TABLE_SCALARS = [5, "x", 3.5, True, [1, 2]]


@pytest.mark.parametrize("table", ["camera", "target", "control", "start", "goal", "calibration_error",
                                   "plant", "images"])
@pytest.mark.parametrize("scalar", TABLE_SCALARS, ids=repr)
def test_table_given_as_scalar_names_the_table(tmp_path, table, scalar):
    d = json.loads(json.dumps(BASE))
    d[table] = scalar
    p = tmp_path / "s.toml"
    p.write_text(toml_text(d))
    line = one_error_line(simulate(p, tmp_path / "o"))
    assert f"{p}: [{table}]: must be a table" in line


@FUZZ
@given(data=st.binary(max_size=300))
def test_fuzzed_binary_scenario(tmp_path, data):
    p = tmp_path / "bin.toml"
    p.write_bytes(data)
    r = simulate(p, tmp_path / "o")
    line = one_error_line(r)
    assert str(p) in line


@pytest.mark.parametrize("kind", ["array", "inline", "dotted", "header"])
@pytest.mark.parametrize("depth", [65, 5000])
def test_deep_nesting_is_refused(tmp_path, kind, depth):
    text = {"array": "x = " + "[" * depth + "]" * depth,
            "inline": "x = " + "{a = " * depth + "1" + "}" * depth,
            "dotted": ".".join(["a"] * depth) + " = 1",
            "header": "[" + ".".join(["a"] * depth) + "]"}[kind]
    p = tmp_path / "deep.toml"
    p.write_text(text + "\n")
    line = one_error_line(simulate(p, tmp_path / "o"))
    assert "nested too deeply" in line and str(p) in line


@pytest.mark.parametrize("case", ["empty", "latin1", "folder", "device", "missing", "oversize", "fifo"])
def test_unreadable_scenario_files(tmp_path, case):
    p = tmp_path / "s.toml"
    if case == "empty":
        p.write_text("")
    elif case == "latin1":
        p.write_bytes(toml_text(BASE).replace("sphere", "sph\xe9re").encode("latin-1"))
    elif case == "folder":
        p.mkdir()
    elif case == "device":
        p = pathlib.Path("/dev/zero")
    elif case == "oversize":
        with open(p, "wb") as fh:            # sparse: 9 MB without writing them
            fh.truncate(9 * 1024 * 1024)
    elif case == "fifo":
        os.mkfifo(p)
    line = one_error_line(simulate(p, tmp_path / "o"))
    assert str(p) in line
    expect = {"empty": "[camera]: missing table", "latin1": "not UTF-8", "folder": "not a regular file",
              "device": "not a regular file", "missing": "cannot read", "oversize": "larger than the limit",
              "fifo": "not a regular file"}[case]
    assert expect in line


def test_calibration_xi_on_a_perspective_camera(tmp_path):
    d = json.loads(json.dumps(BASE))
    d["calibration_error"] = {"xi": 0.1}
    p = tmp_path / "s.toml"
    p.write_text(toml_text(d))
    assert "calibration_error.xi" in one_error_line(simulate(p, tmp_path / "o"))


@pytest.mark.parametrize("key,value,need", [("iterations", 10 ** 9, "GB"), ("n_contour", 10 ** 9, "GB")])
def test_trace_beyond_the_memory_budget(tmp_path, key, value, need):
    d = json.loads(json.dumps(BASE))
    d["control"][key] = value
    p = tmp_path / "s.toml"
    p.write_text(toml_text(d))
    line = one_error_line(simulate(p, tmp_path / "o"))
    # (iterations + 1) x (48 n + 480) bytes with n = 3; 200 bytes per contour point
    gb = (value + 1) * (48 * 3 + 480) / 2 ** 30 if key == "iterations" else value * 200 / 2 ** 30
    assert f"control.{key} = {value}" in line and f"about {gb:.1f} GB" in line


def test_images_camera_beyond_the_pixel_budget(tmp_path):
    d = json.loads(json.dumps(BASE))
    d["camera"].update(width=8000, height=6000, u0=4000.0, v0=3000.0)
    p = tmp_path / "s.toml"
    p.write_text(toml_text(d))
    line = one_error_line(runner.invoke(app, ["simulate", str(p), "--images", "--out", str(tmp_path / "o")]))
    assert "camera.width, camera.height: 8000x6000" in line and "Mpx" in line
    # without images the analytic simulator does not render: the same camera runs
    assert simulate(p, tmp_path / "o").exit_code == 0


# -- outputs -------------------------------------------------------------------------------------
def _base_file(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(toml_text(BASE))
    return p


@pytest.mark.parametrize("case", ["device", "file", "under_file", "read_only_fs"])
def test_simulate_bad_out_folder(tmp_path, case):
    p = _base_file(tmp_path)
    (tmp_path / "f").write_text("keep")
    out = {"device": "/dev/full", "file": tmp_path / "f", "under_file": tmp_path / "f" / "sub",
           "read_only_fs": "/proc/spherevs-test-out"}[case]
    line = one_error_line(simulate(p, out))
    assert "--out" in line and str(out) in line
    assert (tmp_path / "f").read_text() == "keep"


def test_simulate_full_disk_keeps_the_previous_files(tmp_path, monkeypatch):
    p = _base_file(tmp_path)
    out = tmp_path / "o"
    assert simulate(p, out).exit_code == 0
    before = {f: (out / f).read_bytes() for f in ("trace.csv", "summary.json")}
    umask = os.umask(0o022)
    os.umask(umask)
    assert (out / "trace.csv").stat().st_mode & 0o777 == 0o666 & ~umask     # not mkstemp's 0600

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    monkeypatch.setattr(os, "fsync", full)
    d = json.loads(json.dumps(BASE))
    d["control"]["iterations"] = 5
    p.write_text(toml_text(d))
    line = one_error_line(simulate(p, out))
    assert "No space left on device" in line and "trace.csv" in line
    assert {f: (out / f).read_bytes() for f in before} == before
    assert sorted(x.name for x in out.iterdir()) == ["summary.json", "trace.csv"]    # no temporary left


def test_lost_run_ends_with_the_final_state_and_zero_twist(tmp_path):
    # a negative estimated focal length sends the camera the wrong way: the target leaves the image
    d = json.loads(json.dumps(BASE))
    d["control"]["iterations"] = 200
    d["calibration_error"] = {"px": -1.5, "py": -1.5}
    p = tmp_path / "s.toml"
    p.write_text(toml_text(d))
    r = simulate(p, tmp_path / "o")
    assert r.exit_code == 0, r.output
    summ = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summ["status"] == "target_lost"
    data = np.genfromtxt(tmp_path / "o" / "trace.csv", delimiter=",", skip_header=1)
    last, prev = data[-1], data[-2]
    assert int(last[0]) == summ["iterations"] == int(prev[0]) + 1
    assert f"k={int(last[0])}" in summ["reason"]
    assert np.all(np.isnan(last[2:8])) and np.all(last[8:14] == 0) and np.any(prev[8:14] != 0)
    # the final o is where the previous row's twist took the camera: cMo(k+1) = expm(-[v] T) cMo(k)
    v, w = prev[8:11], prev[11:14]
    X = np.zeros((4, 4))
    X[:3, :3] = [[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]
    X[:3, 3] = v
    A = scipy.linalg.expm(-X * 0.04)
    np.testing.assert_allclose(last[14:17], A[:3, :3] @ prev[14:17] + A[:3, 3], rtol=1e-9, atol=1e-12)
    # and the sphere there is no longer wholly in the 640 x 480 image: its centre's projection
    # plus the image radius bound (px R / (z - R)) crosses a border
    o = last[14:17]
    u, vv, rad = 800 * o[0] / o[2] + 320, 800 * o[1] / o[2] + 240, 800 * 0.02 / (o[2] - 0.02)
    assert u + rad > 640 or u - rad < 0 or vv + rad > 480 or vv - rad < 0


# -- images, calibration sizes, goal files and the track / measure commands ------------------------
W, H = 160, 120


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    d = tmp_path_factory.mktemp("scene")
    cam = d / "cam.toml"
    cam.write_text(f'[camera]\nmodel = "perspective"\npx = 200.0\npy = 200.0\nu0 = 80.0\nv0 = 60.0\n'
                   f'width = {W}\nheight = {H}\n')
    img = np.full((H, W), 30, np.uint8)
    cv2.circle(img, (84, 58), 14, 220, -1, cv2.LINE_AA)
    frames = d / "frames"
    frames.mkdir()
    cv2.imwrite(str(frames / "000.png"), img)
    cv2.imwrite(str(d / "ball.png"), img)
    goal = d / "goal.toml"
    goal.write_text("s = [0.0, 0.0, 10.0]\n")
    return d, cam, frames, goal


def png_declaring(w, h, rows=4):
    """A PNG whose IHDR declares w x h (grey, 8 bit) with only ``rows`` rows of data."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    raw = zlib.compress(b"\x00" * ((w + 1) * rows))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0))
            + chunk(b"IDAT", raw) + chunk(b"IEND", b""))


def jpeg_declaring(w, h):
    """A JPEG header (SOI, SOF0 declaring w x h, 1 component) with nothing after it."""
    sof = b"\xff\xc0" + struct.pack(">HBHHB", 11, 8, h, w, 1) + b"\x01\x11\x00"
    return b"\xff\xd8" + sof + b"\xff\xd9"


def measure(scene, image, *extra):
    d, cam, _, _ = scene
    return runner.invoke(app, ["measure", str(image), "--camera", str(cam), "--radius", "0.02", *extra])


@pytest.mark.parametrize("kind", ["png", "jpeg"])
def test_image_header_beyond_the_pixel_budget(scene, tmp_path, kind):
    p = tmp_path / f"huge.{'png' if kind == 'png' else 'jpg'}"
    p.write_bytes(png_declaring(30000, 30000) if kind == "png" else jpeg_declaring(20000, 20000))
    line = one_error_line(measure(scene, p))
    assert str(p) in line and "budget" in line


@FUZZ
@given(data=st.binary(max_size=200), prefix=st.sampled_from([b"", b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff",
                                                               b"BM", b"P5\n", b"II*\x00"]))
def test_fuzzed_image_files(scene, tmp_path, data, prefix):
    p = tmp_path / "x.png"
    p.write_bytes(prefix + data)
    line = one_error_line(measure(scene, p))
    assert str(p) in line


@FUZZ
@given(cut=st.integers(0, 400))
def test_truncated_image(scene, tmp_path, cut):
    good = (scene[0] / "ball.png").read_bytes()
    p = tmp_path / "cut.png"
    p.write_bytes(good[:min(cut, len(good) - 1)])
    r = measure(scene, p)
    if r.exit_code != 0:                   # a cut in the trailing chunks may still decode
        assert str(p) in one_error_line(r)


def test_folder_frame_beyond_the_budget(scene, tmp_path):
    d, cam, _, goal = scene
    frames = tmp_path / "frames"
    frames.mkdir()
    (frames / "a.png").write_bytes(png_declaring(30000, 30000))
    r = runner.invoke(app, ["track", str(frames), "--camera", str(cam), "--radius", "0.02", "--goal", str(goal),
                            "--out", str(tmp_path / "t.csv")])
    assert "budget" in one_error_line(r)
    assert not (tmp_path / "t.csv").exists()


@pytest.mark.parametrize("source", ["video", "folder"])
def test_frames_over_a_lowered_budget(scene, tmp_path, monkeypatch, source):
    """With the budget lowered below 160 x 120, a video is refused from its declared frame size and a
    folder from its first file's header; the calibration is checked first, so it is given room."""
    from spherevs.imaging import commands
    d, cam, frames, goal = scene
    src = frames
    if source == "video":
        src = tmp_path / "v.avi"
        vw = cv2.VideoWriter(str(src), cv2.VideoWriter_fourcc(*"MJPG"), 10, (W, H))
        for _ in range(3):
            vw.write(cv2.imread(str(frames / "000.png")))
        vw.release()
    from spherevs.imaging import image_files as _imf
    real = _imf._check_pixels

    def lowered(w, h, where, what="the image"):
        if what == "the calibration's image size":
            return real(w, h, where, what)
        from spherevs.imaging import image_files
        monkeypatch.setattr(image_files, "MAX_IMAGE_PIXELS", W * H - 1)
        try:
            return real(w, h, where, what)
        finally:
            monkeypatch.setattr(image_files, "MAX_IMAGE_PIXELS", 12_000_000)
    from spherevs.imaging import image_files
    monkeypatch.setattr(commands, "_check_pixels", lowered)          # video frames (declared size)
    monkeypatch.setattr(image_files, "_check_pixels", lowered)       # image files (header)
    r = runner.invoke(app, ["track", str(src), "--camera", str(cam), "--radius", "0.02", "--goal", str(goal),
                            "--out", str(tmp_path / "t.csv")])
    line = one_error_line(r)
    assert f"{W}x{H} px" in line and "budget" in line
    assert ("a video frame" in line) == (source == "video")


def test_calibration_beyond_the_budget(scene, tmp_path):
    cam = tmp_path / "big.toml"
    cam.write_text('[camera]\nmodel = "perspective"\npx = 9000.0\npy = 9000.0\nu0 = 4000.0\nv0 = 3000.0\n'
                   'width = 8000\nheight = 6000\n')
    r = runner.invoke(app, ["measure", str(scene[0] / "ball.png"), "--camera", str(cam), "--radius", "0.02"])
    assert "8000x6000" in one_error_line(r)


def test_measure_json_is_valid_json_with_nan(scene, monkeypatch):
    from spherevs.imaging import commands
    from spherevs.imaging.measure import BallMeasurement
    real = commands.measure

    def nan_result(*a, **k):
        res = real(*a, **k)
        assert res.ok
        return BallMeasurement(res.status, res.reason, s=np.array([np.nan, np.inf, 1.0]),
                               O=np.array([-np.inf, 0.0, np.nan]))
    monkeypatch.setattr(commands, "measure", nan_result)
    r = measure(scene, scene[0] / "ball.png", "--json")
    assert r.exit_code == 0, r.output

    def refuse(c):
        raise AssertionError(f"not JSON: {c}")
    out = json.loads(r.stdout, parse_constant=refuse)
    assert out["s"] == [None, None, 1.0] and out["O"] == [None, 0.0, None]


goal_values = st.one_of(scalars, st.lists(scalars, max_size=4),
                        st.lists(st.lists(st.floats(-2, 2) | st.integers(-1, 1), min_size=4, max_size=4),
                                 min_size=0, max_size=4))


@FUZZ
@given(goal=st.dictionaries(st.sampled_from(["s", "image", "cMo", "mark_directions", "marks_target", "kind",
                                             "control", "gain", "bogus"]), goal_values, max_size=3),
       ctl=st.none() | st.dictionaries(st.sampled_from(["gain", "radius_estimate", "period"]), scalars,
                                       max_size=2))
def test_fuzzed_goal_files(scene, tmp_path, goal, ctl):
    d, cam, frames, _ = scene
    if ctl is not None:
        goal = {**goal, "control": ctl}
    p = tmp_path / "goal.toml"
    p.write_text(toml_text(goal))
    out = tmp_path / "t.csv"
    out.unlink(missing_ok=True)
    r = runner.invoke(app, ["track", str(frames), "--camera", str(cam), "--radius", "0.02", "--goal", str(p),
                            "--out", str(out)])
    if r.exit_code != 0:
        line = one_error_line(r)
        assert str(p) in line or "--" in line
        assert not out.exists()


@pytest.mark.parametrize("text,expect", [
    ("s = [0, 0, 10]\nbogus = 1\n", "bogus: unknown key"),
    ("s = [0, 0, 10]\ncontrol = 5\n", "[control] must be a table"),
    ("s = [0, 0, 10]\n[control]\nperiod = 1\n", "control.period: unknown key"),
    ("s = 5\n", "s must be an array"),
    ("image = 5\n", "image must be a file name"),
    ("cMo = [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.3], [0, 0, 0, 1]]\n", "cMo"),
    ("x = " + "[" * 3000 + "]" * 3000 + "\n", "nested too deeply"),
])
def test_goal_file_errors_name_the_field(scene, tmp_path, text, expect):
    d, cam, frames, _ = scene
    p = tmp_path / "g.toml"
    p.write_text(text)
    r = runner.invoke(app, ["track", str(frames), "--camera", str(cam), "--radius", "0.02", "--goal", str(p),
                            "--out", str(tmp_path / "t.csv")])
    line = one_error_line(r)
    assert str(p) in line and expect in line


def test_goal_device_file(scene, tmp_path):
    d, cam, frames, _ = scene
    r = runner.invoke(app, ["track", str(frames), "--camera", str(cam), "--radius", "0.02", "--goal", "/dev/zero",
                            "--out", str(tmp_path / "t.csv")])
    assert "not a regular file" in one_error_line(r)


@pytest.mark.parametrize("out", ["/dev/full", "DIR", "FILE/x.csv"])
def test_track_bad_out(scene, tmp_path, out):
    d, cam, frames, goal = scene
    (tmp_path / "FILE").write_text("x")
    (tmp_path / "DIR").mkdir()
    o = out if out.startswith("/") else str(tmp_path / out)
    r = runner.invoke(app, ["track", str(frames), "--camera", str(cam), "--radius", "0.02", "--goal", str(goal),
                            "--out", o])
    assert "--out" in one_error_line(r)


def test_track_default_out_creates_its_folder_and_is_atomic(scene, tmp_path, monkeypatch):
    d, cam, frames, goal = scene
    monkeypatch.chdir(tmp_path)
    args = ["track", str(frames), "--camera", str(cam), "--radius", "0.02", "--goal", str(goal)]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    rows = (tmp_path / "results" / "track.csv").read_text().splitlines()
    assert len(rows) == 2 and rows[1].split(",")[2] == "ok"
    good = (tmp_path / "results" / "track.csv").read_bytes()
    (frames.parent / "frames_bad").mkdir(exist_ok=True)
    bad = frames.parent / "frames_bad"
    cv2.imwrite(str(bad / "000.png"), cv2.imread(str(frames / "000.png")))
    (bad / "001.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")          # fails after one row
    r = runner.invoke(app, ["track", str(bad), *args[2:]])
    assert "001.png" in one_error_line(r)
    assert (tmp_path / "results" / "track.csv").read_bytes() == good      # the previous file is kept
    assert [x.name for x in (tmp_path / "results").iterdir()] == ["track.csv"]


# -- option values ----------------------------------------------------------------------------------
option_text = st.one_of(st.text(max_size=8), st.sampled_from(["nan", "inf", "-1", "0", "-0.0", "1e400", "",
                                                              "--", "-", "1e-400", "abc", "17"]))


@FUZZ
@given(opt=st.sampled_from(["--radius", "--marks", "--polarity", "--kind"]), value=option_text)
def test_fuzzed_measure_options(scene, opt, value):
    r = measure(scene, scene[0] / "ball.png", opt, value)
    if r.exit_code != 0:
        line = one_error_line(r)
        assert opt in line or "radius" in line or "marks" in line or "polarity" in line or "kind" in line


@FUZZ
@given(opt=st.sampled_from(["--radius", "--marks", "--polarity", "--out", "--goal", "--camera"]),
       value=option_text)
def test_fuzzed_track_options(scene, tmp_path, opt, value):
    d, cam, frames, goal = scene
    base = {"--camera": str(cam), "--radius": "0.02", "--goal": str(goal), "--out": str(tmp_path / "t.csv")}
    base[opt] = value
    args = ["track", str(frames)] + [x for kv in base.items() for x in kv]
    r = runner.invoke(app, args)
    if r.exit_code != 0:
        one_error_line(r)


@FUZZ
@given(opt=st.sampled_from(["--out", "--video", "--plot", "--images", "--bogus"]), value=option_text)
def test_fuzzed_simulate_options(tmp_path, opt, value):
    p = _base_file(tmp_path)
    d = json.loads(json.dumps(BASE))
    d["control"]["iterations"] = 3
    p.write_text(toml_text(d))
    args = ["simulate", str(p), "--out", str(tmp_path / "o")]
    args += [opt] if opt in ("--plot", "--images") else [opt, value]
    if opt == "--video" and value.lower().endswith((".gif", ".mp4")):
        return                              # a valid video name renders frames: not an option test
    r = runner.invoke(app, args)
    if r.exit_code != 0:
        one_error_line(r)


@FUZZ
@given(value=option_text, opt=st.sampled_from(["--json", "--bogus", ""]))
def test_fuzzed_stability_arguments(tmp_path, value, opt):
    args = ["stability", str(tmp_path / value) if value else ""] + ([opt] if opt else [])
    r = runner.invoke(app, args)
    one_error_line(r)


# -- memory: subprocesses under RLIMIT_AS = 4 GB ----------------------------------------------------
def _limited(args, cwd):
    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (4 * 1024 ** 3, 4 * 1024 ** 3))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    return subprocess.run([sys.executable, "-m", "spherevs.cli", *args], capture_output=True, text=True,
                          preexec_fn=limit, cwd=cwd, env=env, timeout=120)


def test_huge_png_is_refused_within_4_gb(scene, tmp_path):
    p = tmp_path / "huge.png"
    p.write_bytes(png_declaring(30000, 30000, rows=30000))      # all rows present: 2.6 MB compressed
    d, cam, _, _ = scene
    r = _limited(["measure", str(p), "--camera", str(cam), "--radius", "0.02"], tmp_path)
    assert r.returncode == 2, r.stderr[-2000:]
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "budget" in lines[0] and "Traceback" not in r.stderr


def test_deep_nesting_is_refused_within_4_gb(tmp_path):
    p = tmp_path / "deep.toml"
    p.write_text("[camera]\nmodel = " + "[" * 100_000 + "]" * 100_000 + "\n")
    r = _limited(["simulate", str(p), "--out", str(tmp_path / "o")], tmp_path)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "nested too deeply" in lines[0]


def test_images_renderer_is_checked(tmp_path):
    base = pathlib.Path(__file__).resolve().parents[1] / "examples" / "mujoco_fig7.toml"
    text = base.read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace('renderer = "mujoco"', 'renderer = "povray"'))
    line = one_error_line(runner.invoke(app, ["simulate", str(bad), "--out", str(tmp_path / "o")]))
    assert "images.renderer" in line and "povray" in line
    fish = tmp_path / "fish.toml"
    fish.write_text(text.replace('model = "perspective"', 'model = "fisheye"'))
    line = one_error_line(runner.invoke(app, ["simulate", str(fish), "--out", str(tmp_path / "o")]))
    assert "images.renderer" in line and "perspective" in line
