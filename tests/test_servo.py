"""The streaming servo (spherevs.servo.Servo) and `spherevs servo` on folders and videos."""
import csv
import json
import math

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from helpers import pose, scenario_dict
from spherevs.cameras import PerspectiveCamera
from spherevs.cli import app
from spherevs.imaging import commands
from spherevs.imaging.render import render
from spherevs.scenario import scenario_from_dict
import spherevs
from spherevs.servo import Command, Goal, Servo, ServoError, servo_latency_us
from spherevs.simulation import Simulation, move_camera
from spherevs.targets import SpecialSphere, default_marks

runner = CliRunner()
R = 0.02
CAM = PerspectiveCamera(800.0, 800.0, 320.0, 240.0, 640, 480)
FISHEYE = {"model": "fisheye", "px": 250.0, "py": 250.0, "u0": 320.0, "v0": 240.0, "width": 640,
           "height": 480, "k1": -0.02, "k2": 0.003}
CAM_TOML = ('[camera]\nmodel = "perspective"\npx = 800.0\npy = 800.0\nu0 = 320.0\nv0 = 240.0\n'
            'width = 640\nheight = 480\n')


def M_(x, y, z):
    return np.array(pose(x, y, z), float)


def _loop(servo, camera, target, M, n, T, t0=0.0):
    """Close the loop through rendered images: render at M, step, move the camera for T."""
    out = []
    for k in range(n):
        c = servo.step(render(camera, M, target), t0 + k * T)
        out.append(c)
        M = move_camera(M, c.twist, T)
    return out, M


@pytest.mark.parametrize("camera", [None, FISHEYE])
def test_closed_loop_through_images_follows_the_analytic_simulation(camera):
    d = scenario_dict(camera=camera, start=(0.1, -0.08, 0.48) if camera is None else (0.25, 0.1, 0.3),
                      goal=(0.0, 0.0, 0.3), iterations=80)
    sc = scenario_from_dict(d)
    a = Simulation(sc).run()                      # the analytic loop: exact projection, no pixels
    sv = Servo(sc.camera, R, M_(0.0, 0.0, 0.3), gain=0.5)
    cmds, _ = _loop(sv, sc.camera, R, np.asarray(sc.start_cMo, float), len(a.f), 0.04)
    f = np.array([c.features for c in cmds])
    assert all(c.ok for c in cmds)
    # the image loop reproduces the analytic trace: first and final features within 1e-3
    assert np.max(np.abs(f[0] - a.f[0])) <= 1e-3 * np.abs(a.f[0]).max()
    assert np.max(np.abs(f[-1] - a.f[-1])) <= 1e-3 * np.abs(a.f[-1]).max()
    assert np.linalg.norm(a.e[-1]) < 0.25 * np.linalg.norm(a.e[0])       # it did move towards the goal
    np.testing.assert_allclose(cmds[0].twist, a.v[0], rtol=0, atol=2e-3 * np.abs(a.v[0]).max())


def test_six_dof_closed_loop_through_images_follows_the_analytic_simulation():
    d = scenario_dict(features="sn", start=(0.03, -0.02, 0.42), goal=(0.0, 0.0, 0.4), iterations=100,
                      radius_estimate=0.03)
    d["target"] = {"kind": "special", "radius": 0.03}
    sc = scenario_from_dict(d)
    a = Simulation(sc).run()
    tg = SpecialSphere(0.03, marks=np.array(default_marks("special", 0.03)))
    sv = Servo(sc.camera, tg, M_(0.0, 0.0, 0.4))
    assert sv.feature_set.name == "sn" and sv.columns()[4:10] == [
        "f_s_x", "f_s_y", "f_s_z", "f_thetau_x", "f_thetau_y", "f_thetau_z"]
    cmds, _ = _loop(sv, sc.camera, tg, np.asarray(sc.start_cMo, float), len(a.f), 0.04)
    f = np.array([c.features for c in cmds])
    assert all(c.ok for c in cmds)
    assert np.max(np.abs(f[0] - a.f[0])) <= 1e-3 * np.abs(a.f[0]).max()
    assert np.max(np.abs(f[-1] - a.f[-1])) <= 1e-3 * np.abs(a.f[-1]).max()


def test_goal_as_pose_image_or_s_star_agree():
    G = M_(0.01, -0.01, 0.3)
    by_pose = Servo(CAM, R, G).f_star
    by_image = Servo(CAM, R, render(CAM, G, R)).f_star
    by_s = Servo(CAM, R, np.array([0.5, -0.5, 15.0])).f_star
    np.testing.assert_allclose(by_pose, [0.5, -0.5, 15.0], rtol=1e-12)
    np.testing.assert_allclose(by_image, by_pose, rtol=1e-3)
    np.testing.assert_allclose(by_s, by_pose, rtol=1e-12)
    # six DOF: s* with the goal's mark rays = the goal pose
    tg = SpecialSphere(R, marks=np.array(default_marks("special", R)))
    G6 = M_(0.0, 0.0, 0.3)
    rays = (G6[:3, :3] @ tg.marks.T).T + G6[:3, 3]
    a = Servo(CAM, tg, Goal.features(G6[:3, 3] / R, rays))
    b = Servo(CAM, tg, G6)
    c = Servo(CAM, tg, render(CAM, G6, tg))
    np.testing.assert_allclose(a.f_star, b.f_star, atol=1e-12)
    np.testing.assert_allclose(c.f_star, b.f_star, atol=2e-2)            # thetau* = 0, s* = (0, 0, 15)


def test_lost_target_gives_a_zero_twist_and_the_reason_then_resumes():
    M = M_(0.05, 0.0, 0.4)
    sv = Servo(CAM, R, M_(0.0, 0.0, 0.3))
    c0 = sv.step(render(CAM, M, R), 0.0)
    assert c0.ok and np.linalg.norm(c0.twist) > 0
    c1 = sv.step(np.zeros((480, 640), np.uint8), 0.04)
    assert (c1.status, c1.reason) == ("lost", "no_ball")
    assert np.array_equal(c1.twist, np.zeros(6)) and c1.features is None and c1.error is None
    assert c1.row(1, "x")[2:4] == ["lost", "no_ball"] and c1.row(1, "x")[4:10] == [""] * 6
    assert c1.row(1, "x")[-6:] == [0.0] * 6
    clipped = M_(0.16, 0.0, 0.4)                                    # the ball's centre on the right border
    assert CAM.project(clipped[:3, 3])[0] == pytest.approx(640)
    c2 = sv.step(render(CAM, clipped, R), 0.08)
    assert (c2.status, c2.reason) == ("lost", "ball_clipped") and not c2.twist.any()
    c3 = sv.step(render(CAM, M, R), 0.12)
    np.testing.assert_allclose(c3.twist, c0.twist, rtol=1e-9)       # same image, same command
    # six DOF: the marks turned away from the camera -> mark_missing
    tg = SpecialSphere(R, marks=np.array(default_marks("special", R)))
    sv6 = Servo(CAM, tg, M_(0.0, 0.0, 0.3))
    away = M_(0.0, 0.0, 0.35)
    away[:3, :3] = np.diag([1.0, -1.0, -1.0])                        # target's -z side faces away
    c = sv6.step(render(CAM, away, tg), 0.0)
    assert (c.status, c.reason) == ("lost", "mark_missing") and not c.twist.any() and c.s is not None


def test_start_smoothing_starts_at_zero_and_joins_the_classical_law():
    lam, mu, T = 0.7, 4.0, 0.04
    img = render(CAM, M_(0.05, -0.03, 0.45), R)
    plain = Servo(CAM, R, M_(0.0, 0.0, 0.3), gain=lam)
    smooth = Servo(CAM, R, M_(0.0, 0.0, 0.3), gain=lam, smoothing=mu)
    u = None
    stamps = 1.0 + np.cumsum(np.random.default_rng(3).uniform(0.01, 0.07, 60)) - 0.04   # uneven frame times
    for k, t in enumerate(stamps):
        a, b = plain.step(img, t), smooth.step(img, t)
        if k == 0:
            assert np.array_equal(b.twist, np.zeros(6)) and b.ok          # no jump at start
            u = -a.twist / lam                                            # L^+ e of this image
        # a fixed image: v(t) = -lambda L^+e (1 - exp(-mu (t - t0))) (ViSP's computeControlLaw(t))
        np.testing.assert_allclose(b.twist, -lam * u * (1 - math.exp(-mu * (t - stamps[0]))), rtol=1e-9,
                                   atol=1e-15)
    assert np.linalg.norm(b.twist - a.twist) < 1e-3 * np.linalg.norm(a.twist)
    # the smoothing restarts after a loss (the target comes back without a jump)
    smooth.step(np.zeros((480, 640), np.uint8), 4.0)
    assert not smooth.step(img, 4.04).twist.any()
    np.testing.assert_allclose(smooth.step(img, 4.09).twist, -lam * u * (1 - math.exp(-mu * 0.05)), rtol=1e-9)
    # in the loop: the smoothed twist grows from zero, then converges like the classical one
    sv = Servo(CAM, R, M_(0.0, 0.0, 0.3), smoothing=mu)
    cmds, M = _loop(sv, CAM, R, M_(0.05, -0.03, 0.45), 120, T)
    n = [np.linalg.norm(c.twist) for c in cmds]
    assert n[0] == 0 and n[1] < n[2] < n[3] and np.linalg.norm(cmds[-1].error) < 0.2 * np.linalg.norm(cmds[0].error)


def test_stamps_drive_the_period():
    sv = Servo(CAM, R, M_(0.0, 0.0, 0.3), period=0.05)
    img = render(CAM, M_(0.0, 0.0, 0.4), R)
    periods = [sv.step(img, t).period for t in (10.0, 10.03, 10.1, 10.1001)]
    np.testing.assert_allclose(periods, [0.05, 0.03, 0.07, 1e-4], rtol=1e-9)
    sv.reset()
    assert sv.step(img, 0.0).period == 0.05                      # after reset, a first frame again


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.one_of(st.just(float("nan")), st.just(float("inf")), st.just(True), st.text(max_size=3), st.none(),
                 st.floats(max_value=0.999, allow_nan=False)))
def test_bad_stamp_is_refused_naming_it(stamp):
    sv = Servo(CAM, R, M_(0.0, 0.0, 0.3))
    img = np.zeros((480, 640), np.uint8)
    sv.step(img, 1.0)
    with pytest.raises(ServoError, match=r"servo\.stamp"):
        sv.step(img, stamp)


@settings(max_examples=20, deadline=None)
@given(st.one_of(st.tuples(st.integers(1, 50), st.integers(1, 50)).map(lambda s: np.zeros(s, np.uint8)),
                 st.just(np.zeros((480, 640), np.int64)), st.just(np.full((480, 640), np.nan)),
                 st.just(None), st.just("image.png"), st.just(np.zeros((480, 640, 2), np.uint8))))
def test_bad_image_is_refused_naming_it(img):
    sv = Servo(CAM, R, M_(0.0, 0.0, 0.3))
    with pytest.raises(ServoError, match=r"servo\.image"):
        sv.step(img, 0.0)


@pytest.mark.parametrize("kw, match", [
    ({"gain": 0.0}, r"servo\.gain"), ({"gain": float("nan")}, r"servo\.gain"), ({"features": "sn"}, r"servo\.features"),
    ({"features": "ellipse"}, r"servo\.features"), ({"goal": np.array([0.0, 0.0, 0.5])}, r"servo\.goal"),
    ({"goal": np.zeros((2, 2))}, r"servo\.goal"), ({"goal": "goal.toml"}, r"servo\.goal"),
    ({"target": -1.0}, r"servo\.target"), ({"smoothing": -1.0}, r"servo\.smoothing"),
    ({"interaction": "both"}, r"servo\.interaction"), ({"max_linear": 0.0}, r"servo\.max_linear"),
    ({"camera": "cam.toml"}, r"servo\.camera"), ({"goal": np.zeros((480, 640), np.uint8)}, r"servo\.goal"),
])
def test_bad_arguments_are_refused_naming_them(kw, match):
    args = dict(camera=CAM, target=R, goal=M_(0.0, 0.0, 0.3))
    args.update(kw)
    with pytest.raises(ServoError, match=match):
        Servo(**args)


def test_marked_goal_needs_its_marks():
    tg = SpecialSphere(R, marks=np.array(default_marks("special", R)))
    with pytest.raises(ServoError, match="mark directions"):
        Servo(CAM, tg, np.array([0.0, 0.0, 15.0]))


def test_latency_function_reports_measure_and_control():
    r = servo_latency_us(number=2, repeat=1)
    assert set(servo_latency_us(number=1, repeat=1, marks=True, camera="fisheye")) == set(r)
    with pytest.raises(ServoError, match="camera"):
        servo_latency_us(camera="pinhole")
    assert set(r) == {"step_us", "measure_us", "control_us", "step_cpu_us", "measure_cpu_us"}
    assert all(v >= 0 for v in r.values())


def test_command_json_and_row():
    sv = Servo(CAM, R, M_(0.0, 0.0, 0.3))
    c = sv.step(render(CAM, M_(0.0, 0.0, 0.4), R), 2.0)
    d = c.to_dict()
    assert set(d) == {"status", "reason", "stamp", "period", "latency", "s", "features", "error", "twist"}
    assert isinstance(c, Command) and d["stamp"] == 2.0 and len(d["twist"]) == 6
    row = c.row(0, "a.png")
    assert len(row) == len(sv.columns()) and [float(x) for x in row[-6:]] == list(c.twist)


# --------------------------------------------------------------------------------------------------
# the command
@pytest.fixture
def folder(tmp_path):
    (tmp_path / "cam.toml").write_text(CAM_TOML)
    fr = tmp_path / "frames"
    fr.mkdir()
    for k in range(4):
        cv2.imwrite(str(fr / f"f{k:03d}.png"), render(CAM, M_(0.02 * k, -0.01, 0.4 + 0.02 * k), R))
    cv2.imwrite(str(fr / "f004.png"), np.zeros((480, 640), np.uint8))          # a lost frame
    (tmp_path / "goal.toml").write_text("s = [0.0, 0.0, 15.0]\n[control]\ngain = 0.6\n")
    return tmp_path


def test_servo_command_rows_are_track_rows(folder):
    t = folder
    assert commands.track_command(t / "frames", t / "cam.toml", R, t / "goal.toml", t / "track.csv") == 0
    r = runner.invoke(app, ["servo", str(t / "frames"), "--camera", str(t / "cam.toml"), "--radius", str(R),
                            "--goal", str(t / "goal.toml"), "--out", str(t / "servo.csv")])
    assert r.exit_code == 0, r.output
    track = list(csv.reader((t / "track.csv").open()))
    servo = list(csv.reader((t / "servo.csv").open()))
    assert servo[0] == track[0] + ["stamp", "latency"]
    assert [row[:len(track[0])] for row in servo] == track                 # a drop-in for track's CSV
    assert [float(row[-2]) for row in servo[1:]] == pytest.approx([0.0, 0.04, 0.08, 0.12, 0.16])
    assert all(float(row[-1]) > 0 for row in servo[1:])
    assert not list(t.glob(".servo.csv*"))                                   # no temporary file left


def test_servo_command_jsonl_stdout_and_video(folder):
    t = folder
    base = ["--camera", str(t / "cam.toml"), "--radius", str(R), "--goal", str(t / "goal.toml")]
    r = runner.invoke(app, ["servo", str(t / "frames"), *base, "--format", "jsonl", "--smoothing", "4"])
    assert r.exit_code == 0, r.output
    lines = [json.loads(x) for x in r.stdout.splitlines() if x.startswith("{")]
    assert len(lines) == 5 and lines[0]["twist"] == [0.0] * 6 and lines[0]["status"] == "ok"
    assert lines[4]["status"] == "lost" and lines[4]["reason"] == "no_ball" and lines[1]["name"] == "f001.png"
    r = runner.invoke(app, ["servo", str(t / "frames"), *base])                      # CSV on stdout
    assert r.exit_code == 0 and r.stdout.splitlines()[0].startswith("frame,name,status,reason,f_s_x")
    video = t / "clip.avi"
    vw = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 25, (640, 480))
    for f in sorted((t / "frames").glob("*.png"))[:4]:
        vw.write(cv2.imread(str(f)))
    vw.release()
    r = runner.invoke(app, ["servo", str(video), *base, "--out", str(t / "v.jsonl")])
    assert r.exit_code == 0, r.output
    rows = [json.loads(x) for x in (t / "v.jsonl").read_text().splitlines()]
    assert len(rows) == 4 and all(x["status"] == "ok" for x in rows)
    st_ = [x["stamp"] for x in rows]
    assert all(b > a for a, b in zip(st_, st_[1:]))
    r = runner.invoke(app, ["servo", str(t / "frames"), *base, "--max-frames", "2", "--out", str(t / "m.csv")])
    assert r.exit_code == 0 and len((t / "m.csv").read_text().splitlines()) == 3


def _bag(folder, frames):
    """A rosbag2 (mcap) folder of mono8 sensor_msgs/Image messages, written with rosbags itself."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    w = Writer(folder, version=9, storage_plugin=StoragePlugin.MCAP)
    w.open()
    c = w.add_connection("/cam/image_raw", "sensor_msgs/msg/Image", typestore=ts)
    for k, img in enumerate(frames):
        ns = 1_700_000_000_000_000_000 + k * 50_000_000                    # 20 Hz
        hdr = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
                                       frame_id="cam")
        msg = T["sensor_msgs/msg/Image"](header=hdr, height=img.shape[0], width=img.shape[1], encoding="mono8",
                                         is_bigendian=0, step=img.shape[1], data=np.ascontiguousarray(img).ravel())
        w.write(c, ns, ts.serialize_cdr(msg, "sensor_msgs/msg/Image"))
    w.close()
    return folder


@pytest.mark.parametrize("kind", ["video", "bag"])
def test_track_and_servo_share_one_frame_reader(folder, kind):
    """track reads every source servo reads (here a video and a ROS 2 bag): the same frames, so the same
    rows; the frames' content is checked against the measurement of the images written."""
    t = folder
    imgs = [cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in sorted((t / "frames").glob("*.png"))]
    if kind == "video":
        src = t / "v.avi"
        vw = cv2.VideoWriter(str(src), cv2.VideoWriter_fourcc(*"FFV1"), 25, (640, 480), False)   # lossless
        assert vw.isOpened()
        for im in imgs:
            vw.write(im)
        vw.release()
    else:
        pytest.importorskip("rosbags")
        src = _bag(t / "bag", imgs)
    assert commands.track_command(src, t / "cam.toml", R, t / "goal.toml", t / "track.csv") == 0
    r = runner.invoke(app, ["servo", str(src), "--camera", str(t / "cam.toml"), "--radius", str(R),
                            "--goal", str(t / "goal.toml"), "--out", str(t / "servo.csv")])
    assert r.exit_code == 0, r.output
    track = list(csv.reader((t / "track.csv").open()))
    servo = list(csv.reader((t / "servo.csv").open()))
    assert len(track) == 1 + len(imgs) and [row[:len(track[0])] for row in servo] == track
    assert commands.track_command(t / "frames", t / "cam.toml", R, t / "goal.toml", t / "ref.csv") == 0
    ref = list(csv.reader((t / "ref.csv").open()))
    # the folder's rows (frame names aside: the video's and the bag's frames are named by index); a
    # video decoded to BGR is measured through its luma, which rounds differently: 1e-6 relative
    assert track[0] == ref[0] and [row[2:4] for row in track] == [row[2:4] for row in ref]
    for a, b in zip(track[1:], ref[1:]):
        assert [float(x) if x else math.nan for x in a[4:]] == pytest.approx(
            [float(x) if x else math.nan for x in b[4:]], rel=1e-6, abs=1e-9, nan_ok=True)
    if kind == "bag":                                                  # the bag's stamps, 50 ms apart
        assert [float(row[-2]) for row in servo[2:]] == pytest.approx([1.7e9 + 0.05 * k for k in range(1, 5)])


def test_track_bad_sources_exit_2_with_one_line(folder, capsys):
    t = folder
    (t / "empty").mkdir()
    (t / "bad.mp4").write_bytes(b"\x00" * 100)
    for src, match in (("97", "camera device"), (t / "nope", "no such"), (t / "empty", "no image files"),
                       (t / "bad.mp4", "bad.mp4")):
        assert commands.track_command(src, t / "cam.toml", R, t / "goal.toml", t / "o.csv") == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and match in err[0], (src, err)
        assert not (t / "o.csv").exists()


@pytest.mark.parametrize("case, match", [
    ("missing_source", "no such"), ("no_camera", "--camera"), ("bad_radius", "--radius"),
    ("bad_out", "--out"), ("bad_goal", "exactly one"), ("wrong_size", "640x480"), ("topic_on_folder", "--image-topic"),
    ("bad_marks", "--marks"), ("bad_format", "--format"), ("device", "camera device"),
    ("bad_period", "--period"), ("bad_smoothing", "--smoothing"),
])
def test_servo_command_bad_input_exits_2_with_one_line(folder, case, match):
    t = folder
    args = {"src": str(t / "frames"), "--camera": str(t / "cam.toml"), "--radius": str(R),
            "--goal": str(t / "goal.toml"), "--out": str(t / "o.csv")}
    extra = []
    if case == "missing_source":
        args["src"] = str(t / "nope")
    elif case == "no_camera":
        del args["--camera"]
    elif case == "bad_radius":
        args["--radius"] = "-1"
    elif case == "bad_out":
        args["--out"] = str(t / "o.txt")
    elif case == "bad_goal":
        (t / "goal.toml").write_text("")
    elif case == "wrong_size":
        cv2.imwrite(str(t / "frames" / "f002.png"), np.zeros((100, 120), np.uint8))
    elif case == "topic_on_folder":
        extra = ["--image-topic", "/cam/image"]
    elif case == "bad_marks":
        extra = ["--marks", "3"]
    elif case == "bad_format":
        del args["--out"]
        extra = ["--format", "xml"]
    elif case == "bad_period":
        extra = ["--period", "0"]
    elif case == "bad_smoothing":
        extra = ["--smoothing", "-2"]
    else:
        args["src"] = "97"                      # no such video device here
    cmd = ["servo", args.pop("src")] + [x for kv in args.items() for x in kv] + extra
    r = runner.invoke(app, cmd)
    assert r.exit_code == 2, r.output
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and match in err[0], err
    assert not (t / "o.csv").exists() and not list(t.glob(".o.csv*"))     # nothing half-written


def test_servo_is_spherevs_servo():
    assert spherevs.Servo is Servo


def test_failed_run_keeps_the_previous_output(folder):
    t = folder
    (t / "o.csv").write_text("previous\n")
    cv2.imwrite(str(t / "frames" / "f003.png"), np.zeros((100, 120), np.uint8))      # fails at frame 3
    r = runner.invoke(app, ["servo", str(t / "frames"), "--camera", str(t / "cam.toml"), "--radius", str(R),
                            "--goal", str(t / "goal.toml"), "--out", str(t / "o.csv")])
    assert r.exit_code == 2 and "f003.png" in r.stderr
    assert (t / "o.csv").read_text() == "previous\n" and not list(t.glob(".o.csv*"))


@pytest.mark.parametrize("features", ["sp", "sr", "st", "scc"])
def test_other_feature_sets_converge_in_the_image_loop(features):
    marked = features in ("st", "scc")
    tg = SpecialSphere(R, marks=np.array(default_marks("special", R))) if marked else R
    sv = Servo(CAM, tg, M_(0.0, 0.0, 0.3), features=features, gain=1.0)
    assert sv.feature_set.name == features
    start = M_(0.02, -0.015, 0.36)
    cmds, M = _loop(sv, CAM, tg, start, 60, 0.04)
    assert all(c.ok for c in cmds)
    e = [np.linalg.norm(c.error) for c in cmds]
    assert e[-1] < 0.25 * e[0]
    # the pose it reaches is nearer the goal's (0, 0, 0.3) than the start's
    assert np.linalg.norm(M[:3, 3] - [0, 0, 0.3]) < 0.4 * np.linalg.norm(start[:3, 3] - [0, 0, 0.3])
