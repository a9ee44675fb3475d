"""ROS 2 bags in and out (spherevs.rosbag_io, `spherevs servo BAG`), message conversions, and that
importing spherevs never imports rclpy.

The bags are written here with rosbags itself (messages built field by field from ROS 2 Humble's
type store, not with spherevs' converters) and the output bags are read back with rosbags' Reader.
"""
import json
import pathlib
import subprocess
import sys

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

pytest.importorskip("rosbags")
from rosbags.rosbag2 import Reader, StoragePlugin, Writer  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from spherevs import rosbag_io as rb  # noqa: E402
from spherevs.cameras import FisheyeCamera, PerspectiveCamera, UnifiedCamera  # noqa: E402
from spherevs.cli import app  # noqa: E402
from spherevs.imaging.render import RenderOptions, render  # noqa: E402
from spherevs.servo import Servo  # noqa: E402
from spherevs.targets import SpecialSphere, default_marks  # noqa: E402
from helpers import approaching_frames  # noqa: E402

runner = CliRunner()
TS = get_typestore(Stores.ROS2_HUMBLE)
T = TS.types
R = 0.02
KMAT = [800.0, 0.0, 320.0, 0.0, 800.0, 240.0, 0.0, 0.0, 1.0]
T0 = 1_700_000_000_123_000_000


def header(ns, frame="cam_optical"):
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
                                    frame_id=frame)


def image_msg(img, ns, enc, pad=0, big=False):
    img = np.asarray(img)
    if enc == "bgr8":
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    elif enc == "rgba8":
        img = np.dstack([img, np.full(img.shape[:2], 200, np.uint8)])
    elif enc == "bgra8":
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGRA)
    elif enc == "mono16":
        img = img.astype(">u2" if big else "<u2")
    H, W = img.shape[:2]
    row = img.reshape(H, -1).view(np.uint8)
    step = row.shape[1] + pad
    data = np.zeros((H, step), np.uint8)
    data[:, :row.shape[1]] = row
    return T["sensor_msgs/msg/Image"](header=header(ns), height=H, width=W, encoding=enc, is_bigendian=int(big),
                                      step=step, data=data.ravel())


def info_msg(K=KMAT, D=(0.0,) * 5, model="plumb_bob", W=640, H=480, ns=T0, binning=0, roi=(0, 0, 0, 0)):
    P = [K[0], K[1], K[2], 0.0, K[3], K[4], K[5], 0.0, 0.0, 0.0, 1.0, 0.0]
    return T["sensor_msgs/msg/CameraInfo"](
        header=header(ns), height=H, width=W, distortion_model=model, d=np.array(D, float), k=np.array(K, float),
        r=np.eye(3).ravel(), p=np.array(P, float), binning_x=binning, binning_y=binning,
        roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=roi[0], y_offset=roi[1], height=roi[2], width=roi[3],
                                                  do_rectify=False))


def write_bag(folder, frames, storage="mcap", info=True, topics=("/cam/image_raw",), enc="mono8"):
    """A rosbag2 folder with CameraInfo (on /cam/camera_info) and images; returns the folder."""
    w = Writer(folder, version=9, storage_plugin=StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3)
    w.open()
    ci = w.add_connection("/cam/camera_info", "sensor_msgs/msg/CameraInfo", typestore=TS) if info else None
    ims = [w.add_connection(t, "sensor_msgs/msg/Image", typestore=TS) for t in topics]
    for ns, img in frames:
        if ci is not None:
            w.write(ci, ns, TS.serialize_cdr(info_msg(ns=ns), "sensor_msgs/msg/CameraInfo"))
        for c in ims:
            w.write(c, ns + 1000, TS.serialize_cdr(image_msg(img, ns, enc), "sensor_msgs/msg/Image"))
    w.close()
    return folder


CAM = PerspectiveCamera(800.0, 800.0, 320.0, 240.0, 640, 480)


def frames_along(n=6, lost_at=4):
    return approaching_frames(CAM, R, T0, n, lost_at, 0.005, 33_000_000)


def read_out(path):
    """(stamp header ns, bag ns, twist, frame_id) and the statuses of an output bag, with rosbags alone."""
    cmds, status = [], []
    with Reader(path) as r:
        types = {c.topic: c.msgtype for c in r.connections}
        assert types == {"/spherevs/cmd_vel": "geometry_msgs/msg/TwistStamped",
                         "/spherevs/status": "std_msgs/msg/String"}
        for c, t, raw in r.messages():
            m = TS.deserialize_cdr(raw, c.msgtype)
            if c.topic == "/spherevs/cmd_vel":
                ns = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
                tw = m.twist
                cmds.append((ns, t, [tw.linear.x, tw.linear.y, tw.linear.z, tw.angular.x, tw.angular.y,
                                     tw.angular.z], m.header.frame_id))
            else:
                status.append((t, json.loads(m.data)))
    return cmds, status


# --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("where", ["mcap_file", "db3_file", "mcap_folder", "db3_folder"])
@pytest.mark.parametrize("out_kind", ["out.mcap", "outbag"])
def test_bag_in_bag_out(tmp_path, where, out_kind):
    storage = where.split("_")[0]
    frames = frames_along()
    folder = write_bag(tmp_path / "in", frames, storage)
    src = folder / f"in.{storage}" if where.endswith("file") else folder
    goal = tmp_path / "goal.toml"
    goal.write_text("s = [0.0, 0.0, 15.0]\n[control]\ngain = 0.7\n")
    out = tmp_path / out_kind
    r = runner.invoke(app, ["servo", str(src), "--radius", str(R), "--goal", str(goal), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "wrote 6 commands" in r.stderr and "(1 lost)" in r.stderr
    assert out.is_file() if out_kind.endswith(".mcap") else (out / "metadata.yaml").is_file()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]          # no temporary left
    cmds, status = read_out(out)
    assert len(cmds) == len(frames) == len(status)
    assert [c[0] for c in cmds] == [f[0] for f in frames]                          # the images' stamps
    assert [c[1] for c in cmds] == [f[0] for f in frames]
    assert {c[3] for c in cmds} == {"cam_optical"}
    # the twists equal Servo's on the same images (camera from K; stamps in seconds)
    sv = Servo(CAM, R, np.array([0.0, 0.0, 15.0]), gain=0.7)
    for (ns, img), c, (_, stt) in zip(frames, cmds, status):
        want = sv.step(img, ns * 1e-9)
        np.testing.assert_allclose(c[2], want.twist, rtol=1e-12, atol=1e-15)
        assert stt["status"] == want.status and stt["reason"] == want.reason and stt["latency"] > 0
    assert status[4][1]["reason"] == "no_ball" and cmds[4][2] == [0.0] * 6
    # spherevs' own reader agrees
    back = rb.read_commands(out)
    assert [b[0] for b in back] == [f[0] for f in frames] and back[4][2]["status"] == "lost"


def test_bag_colour_images_and_csv_out(tmp_path):
    frames = [(ns, cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)) for ns, img in frames_along(3, lost_at=None)]
    write_bag(tmp_path / "in", frames, "mcap", enc="bgr8")
    goal = tmp_path / "goal.toml"
    goal.write_text("s = [0.0, 0.0, 15.0]\n")
    r = runner.invoke(app, ["servo", str(tmp_path / "in"), "--radius", str(R), "--goal", str(goal), "--out",
                            str(tmp_path / "o.csv")])
    assert r.exit_code == 0, r.output
    rows = (tmp_path / "o.csv").read_text().splitlines()
    assert len(rows) == 4 and rows[1].split(",")[1] == str(frames[0][0]) and ",ok," in rows[1]


def test_six_dof_bag(tmp_path):
    tg = SpecialSphere(R, marks=np.array(default_marks("special", R)))
    frames = []
    for k in range(3):
        M = np.eye(4)
        M[:3, 3] = (0.01 * k, 0.0, 0.35)
        frames.append((T0 + k * 40_000_000, render(CAM, M, tg, RenderOptions())))
    write_bag(tmp_path / "in", frames, "mcap")
    goal = tmp_path / "goal.toml"
    goal.write_text('cMo = [[1,0,0,0],[0,1,0,0],[0,0,1,0.3],[0,0,0,1]]\nkind = "special"\n'
                    "marks_target = [[0.0, 0.0, -0.02], [0.0, 0.01532088886, -0.01285575219]]\n")
    r = runner.invoke(app, ["servo", str(tmp_path / "in"), "--radius", str(R), "--goal", str(goal), "--marks", "2",
                            "--out", str(tmp_path / "o.mcap")])
    assert r.exit_code == 0, r.output
    cmds, status = read_out(tmp_path / "o.mcap")
    assert len(cmds) == 3 and all(s["status"] == "ok" for _, s in status)
    M = np.eye(4)
    M[:3, 3] = (0.0, 0.0, 0.3)
    sv = Servo(CAM, tg, M)
    for (ns, img), c in zip(frames, cmds):
        np.testing.assert_allclose(c[2], sv.step(img, ns * 1e-9).twist, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("case, match", [
    ("two_image_topics", "--image-topic"), ("no_such_topic", "--image-topic /nope"),
    ("topic_of_wrong_type", "expected sensor_msgs/msg/Image"), ("no_camera_info", "--camera"),
    ("garbage_mcap", "cannot open the bag"), ("out_exists", "exists"), ("skewed_camera", "skew"),
    ("bad_info_topic", "--camera-info-topic"), ("no_frames", "no frames"),
])
def test_bad_bags_exit_2_with_one_line(tmp_path, case, match):
    frames = frames_along(2, lost_at=None)
    src = tmp_path / "in"
    extra = []
    if case == "two_image_topics":
        write_bag(src, frames, topics=("/a/image", "/b/image"))
    elif case == "no_such_topic":
        write_bag(src, frames)
        extra = ["--image-topic", "/nope"]
    elif case == "topic_of_wrong_type":
        write_bag(src, frames)
        extra = ["--image-topic", "/cam/camera_info"]
    elif case == "no_camera_info":
        write_bag(src, frames, info=False)
    elif case == "garbage_mcap":
        src = tmp_path / "x.mcap"
        src.write_bytes(b"\x89MCAP0\r\nnot really" * 10)
    elif case == "out_exists":
        write_bag(src, frames)
        (tmp_path / "outbag").mkdir()
    elif case == "skewed_camera":
        w = Writer(src, version=9, storage_plugin=StoragePlugin.MCAP)
        w.open()
        c = w.add_connection("/cam/camera_info", "sensor_msgs/msg/CameraInfo", typestore=TS)
        i = w.add_connection("/cam/image_raw", "sensor_msgs/msg/Image", typestore=TS)
        K = list(KMAT)
        K[1] = 0.5
        w.write(c, T0, TS.serialize_cdr(info_msg(K=K), "sensor_msgs/msg/CameraInfo"))
        w.write(i, T0, TS.serialize_cdr(image_msg(frames[0][1], T0, "mono8"), "sensor_msgs/msg/Image"))
        w.close()
    elif case == "no_frames":                      # camera_info, and an image topic without messages
        w = Writer(src, version=9, storage_plugin=StoragePlugin.MCAP)
        w.open()
        c = w.add_connection("/cam/camera_info", "sensor_msgs/msg/CameraInfo", typestore=TS)
        w.add_connection("/cam/image_raw", "sensor_msgs/msg/Image", typestore=TS)
        w.write(c, T0, TS.serialize_cdr(info_msg(), "sensor_msgs/msg/CameraInfo"))
        w.close()
    else:
        write_bag(src, frames)
        extra = ["--camera-info-topic", "/cam/image_raw"]
    goal = tmp_path / "goal.toml"
    goal.write_text("s = [0.0, 0.0, 15.0]\n")
    out = tmp_path / "outbag"
    r = runner.invoke(app, ["servo", str(src), "--radius", str(R), "--goal", str(goal), "--out", str(out), *extra])
    assert r.exit_code == 2, r.output
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and match in err[0], err
    assert case == "out_exists" or not out.exists()


def test_bag_without_camera_info_takes_camera_option(tmp_path):
    write_bag(tmp_path / "in", frames_along(2, lost_at=None), info=False)
    (tmp_path / "cam.toml").write_text('[camera]\nmodel = "perspective"\npx = 800.0\npy = 800.0\nu0 = 320.0\n'
                                       'v0 = 240.0\nwidth = 640\nheight = 480\n')
    (tmp_path / "goal.toml").write_text("s = [0.0, 0.0, 15.0]\n")
    r = runner.invoke(app, ["servo", str(tmp_path / "in"), "--camera", str(tmp_path / "cam.toml"), "--radius", str(R),
                            "--goal", str(tmp_path / "goal.toml"), "--format", "jsonl"])
    assert r.exit_code == 0, r.output
    rows = [json.loads(x) for x in r.stdout.splitlines() if x.startswith("{")]
    assert len(rows) == 2 and rows[1]["stamp"] == pytest.approx((T0 + 34_000_000) * 1e-9, abs=1e-6)


# --------------------------------------------------------------------------------------------------
# conversions
@pytest.mark.parametrize("enc", ["mono8", "rgb8", "bgr8", "rgba8", "bgra8", "mono16"])
@pytest.mark.parametrize("pad", [0, 3])
def test_image_encodings(enc, pad):
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, (5, 7, 3), dtype=np.uint8)
    grey = rgb[..., 0]
    src = grey if enc == "mono8" else rgb
    if enc == "mono16":
        src = (rng.integers(0, 65536, (5, 7))).astype(np.uint16)
        for big in (False, True):
            out = rb.image_from_msg(image_msg(src, T0, enc, pad, big))
            assert out.dtype == np.float32
            np.testing.assert_allclose(out, src / 257.0, rtol=1e-6)             # scaled to grey levels 0-255
        return
    out = rb.image_from_msg(image_msg(src, T0, enc, pad))
    assert out.dtype == np.uint8 and np.array_equal(out, src)


@pytest.mark.parametrize("enc", ["bayer_rggb8", "32FC1", "yuv422", "jpeg"])
def test_unsupported_encodings_are_refused_by_name(enc):
    m = image_msg(np.zeros((4, 4), np.uint8), T0, "mono8")
    m.encoding = enc
    with pytest.raises(rb.BagError, match=enc):
        rb.image_from_msg(m)


@settings(max_examples=60, deadline=None)
@given(st.integers(-2, 9), st.integers(-2, 9), st.integers(-3, 40), st.integers(0, 120),
       st.sampled_from(["mono8", "rgb8", "bgra8", "mono16", "8UC3"]))
def test_malformed_image_messages_raise_bag_error_only(h, w, step, n, enc):
    m = T["sensor_msgs/msg/Image"](header=header(0), height=max(h, 0), width=max(w, 0), encoding=enc,
                                   is_bigendian=0, step=max(step, 0), data=np.zeros(n, np.uint8))
    try:
        out = rb.image_from_msg(m)
    except rb.BagError:
        return
    assert out.shape[:2] == (m.height, m.width)


def test_camera_info_plumb_bob_and_rational_project_like_opencv():
    D = [-0.2, 0.05, 0.001, -0.002, 0.01]
    cam = rb.camera_from_info(info_msg(D=D))
    assert isinstance(cam, PerspectiveCamera) and (cam.width, cam.height) == (640, 480)
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(-0.2, 0.2, (50, 2)), rng.uniform(0.5, 1.0, 50)])
    ref, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), np.array(KMAT).reshape(3, 3), np.array(D))
    np.testing.assert_allclose(cam.project(X), ref[:, 0], atol=1e-6)
    cam8 = rb.camera_from_info(info_msg(D=D + [0.0, 0.0, 0.0], model="rational_polynomial"))
    np.testing.assert_allclose(cam8.project(X), ref[:, 0], atol=1e-6)
    D8 = D + [0.1, -0.02, 0.005]                     # k4..k6: OpenCV's rational model, kept exactly
    cam8 = rb.camera_from_info(info_msg(D=D8, model="rational_polynomial"))
    ref8, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), np.array(KMAT).reshape(3, 3), np.array(D8))
    np.testing.assert_allclose(cam8.project(X), ref8[:, 0], atol=1e-6)
    back = rb.camera_from_info(rb.camera_info_to_msg(cam8))
    assert (back.k4, back.k5, back.k6) == (0.1, -0.02, 0.005)


def test_camera_info_equidistant_projects_like_opencv_fisheye():
    D = [-0.02, 0.003, 0.0005, -0.0001]
    K = [280.0, 0.0, 321.0, 0.0, 282.0, 239.0, 0.0, 0.0, 1.0]
    cam = rb.camera_from_info(info_msg(K=K, D=D, model="equidistant"))
    assert isinstance(cam, FisheyeCamera)
    rng = np.random.default_rng(2)
    X = np.column_stack([rng.uniform(-0.6, 0.6, (50, 2)), rng.uniform(0.4, 1.0, 50)])
    ref, _ = cv2.fisheye.projectPoints(X[:, None], np.zeros(3), np.zeros(3), np.array(K).reshape(3, 3), np.array(D))
    np.testing.assert_allclose(cam.project(X), ref[:, 0], atol=1e-6)


@pytest.mark.parametrize("kw, match", [
    ({"K": [800.0, 0.3, 320.0, 0.0, 800.0, 240.0, 0.0, 0.0, 1.0]}, "skew"), ({"K": [0.0] * 9}, "not calibrated"),
    ({"binning": 2}, "binning"), ({"roi": (10, 0, 100, 100)}, "region of interest"),
    ({"model": "fov"}, "unknown distortion model"), ({"model": "plumb_bob", "D": [0.1] * 6}, "coefficients"),
    ({"W": 0}, "width"),
])
def test_camera_info_refusals_are_clear(kw, match):
    with pytest.raises(rb.BagError, match=match):
        rb.camera_from_info(info_msg(**kw))


def test_camera_info_round_trip_and_twist_round_trip():
    for cam in (PerspectiveCamera(700.0, 710.0, 300.0, 250.0, 600, 500, k1=-0.1, p2=0.001),
                FisheyeCamera(250.0, 251.0, 320.0, 240.0, 640, 480, k1=-0.02, k4=0.0001)):
        m = rb.camera_info_to_msg(cam, T0)
        raw = TS.serialize_cdr(m, "sensor_msgs/msg/CameraInfo")           # a valid message for Humble too
        assert rb.camera_from_info(TS.deserialize_cdr(raw, "sensor_msgs/msg/CameraInfo")) == cam
    with pytest.raises(rb.BagError, match="xi"):
        rb.camera_info_to_msg(UnifiedCamera(300.0, 300.0, 320.0, 240.0, xi=0.8, phi=1.6))
    tw = np.array([0.1, -0.2, 0.3, -0.01, 0.02, -0.03])
    m = TS.deserialize_cdr(TS.serialize_cdr(rb.twist_to_msg(tw, T0 + 5, "c"), "geometry_msgs/msg/TwistStamped"),
                           "geometry_msgs/msg/TwistStamped")
    assert m.header.frame_id == "c" and (m.header.stamp.sec, m.header.stamp.nanosec) == (T0 // 10**9, T0 % 10**9 + 5)
    ns, back = rb.twist_from_msg(m)
    assert ns == T0 + 5 and np.array_equal(back, tw)


def test_importing_spherevs_never_imports_rclpy():
    code = ("import sys, spherevs, spherevs.servo, spherevs.rosbag_io, spherevs.cli, spherevs.imaging; "
            "import spherevs.ros2; "
            "assert 'rclpy' not in sys.modules, 'rclpy imported'; print('ok')")
    src = pathlib.Path(rb.__file__).parents[1]
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       env={"PYTHONPATH": str(src), "PATH": "/usr/bin:/bin"})
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr[-2000:]


def test_node_core_on_messages_equals_servo(tmp_path):
    """The ROS 2 node's logic (spherevs.ros2.ServoNodeCore) on CameraInfo and Image messages, with
    the image data as rclpy gives it (array.array('B')) and rclpy-like message classes for the output."""
    import array
    from spherevs.ros2 import ServoNodeCore
    goal = tmp_path / "goal.toml"
    goal.write_text("s = [0.0, 0.0, 15.0]\n")
    core = ServoNodeCore(R, goal)
    frames = frames_along(3, lost_at=2)
    assert core.on_image(image_msg(frames[0][1], frames[0][0], "mono8")) is None      # no camera_info yet
    core.on_camera_info(info_msg())
    sv = Servo(CAM, R, np.array([0.0, 0.0, 15.0]))
    for ns, img in frames:
        m = image_msg(img, ns, "mono8")
        m.data = array.array("B", m.data.tobytes())
        got_ns, twist, status, frame_id = core.on_image(m)
        want = sv.step(img, ns * 1e-9)
        assert got_ns == ns and frame_id == "cam_optical" and status["status"] == want.status
        np.testing.assert_allclose(twist, want.twist, rtol=1e-12, atol=1e-15)
    assert status["reason"] == "no_ball"
    bad = image_msg(frames[0][1], T0 + 10**9, "mono8")
    bad.encoding = "bayer_rggb8"
    _, tw, st_, _ = core.on_image(bad)
    assert st_["status"] == "error" and "bayer_rggb8" in st_["reason"] and not tw.any()

    class Msg:                                      # rclpy's messages take their fields as keywords
        def __init__(self, **kw):
            self.__dict__.update(kw)
    names = ["builtin_interfaces/msg/Time", "std_msgs/msg/Header", "geometry_msgs/msg/Vector3",
             "geometry_msgs/msg/Twist", "geometry_msgs/msg/TwistStamped", "std_msgs/msg/String"]
    types = {n: type(n.rsplit("/", 1)[1], (Msg,), {}) for n in names}
    m = rb.twist_to_msg(np.arange(6.0), T0 + 7, "cam_optical", types)
    assert type(m).__name__ == "TwistStamped" and m.twist.angular.z == 5.0 and m.header.stamp.nanosec == T0 % 10**9 + 7
    assert json.loads(rb.status_to_msg({"status": "ok"}, types).data) == {"status": "ok"}


def test_node_without_ros2_exits_2_with_one_line():
    src = pathlib.Path(rb.__file__).parents[1]
    code = ("import sys, runpy; sys.modules['rclpy'] = None; "        # as if ROS 2 were not installed
            "runpy.run_module('spherevs.ros2', run_name='__main__')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       env={"PYTHONPATH": str(src), "PATH": "/usr/bin:/bin"})
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(err) == 1 and err[0].startswith("error:") and "rclpy" in err[0], r.stderr


@pytest.mark.parametrize("fmt", ["png", "jpeg"])
def test_compressed_image_bag(tmp_path, fmt):
    frames = frames_along(3, lost_at=None)
    w = Writer(tmp_path / "in", version=9, storage_plugin=StoragePlugin.MCAP)
    w.open()
    ci = w.add_connection("/cam/camera_info", "sensor_msgs/msg/CameraInfo", typestore=TS)
    im = w.add_connection("/cam/image_raw/compressed", "sensor_msgs/msg/CompressedImage", typestore=TS)
    for ns, img in frames:
        ok, buf = cv2.imencode("." + ("jpg" if fmt == "jpeg" else fmt), img)
        m = T["sensor_msgs/msg/CompressedImage"](header=header(ns), format=f"mono8; {fmt} compressed mono8",
                                                 data=buf.ravel())
        w.write(ci, ns, TS.serialize_cdr(info_msg(ns=ns), "sensor_msgs/msg/CameraInfo"))
        w.write(im, ns, TS.serialize_cdr(m, "sensor_msgs/msg/CompressedImage"))
    w.close()
    goal = tmp_path / "goal.toml"
    goal.write_text("s = [0.0, 0.0, 15.0]\n")
    r = runner.invoke(app, ["servo", str(tmp_path / "in"), "--radius", str(R), "--goal", str(goal), "--out",
                            str(tmp_path / "o.mcap")])
    assert r.exit_code == 0, r.output
    cmds, status = read_out(tmp_path / "o.mcap")
    assert [c[0] for c in cmds] == [f[0] for f in frames] and all(s["status"] == "ok" for _, s in status)
    if fmt == "png":                                # lossless: the same commands as from the raw images
        sv = Servo(CAM, R, np.array([0.0, 0.0, 15.0]))
        for (ns, img), c in zip(frames, cmds):
            np.testing.assert_allclose(c[2], sv.step(img, ns * 1e-9).twist, rtol=1e-12, atol=1e-15)
    m = T["sensor_msgs/msg/CompressedImage"](header=header(0), format="16UC1; compressedDepth", data=buf.ravel())
    with pytest.raises(rb.BagError, match="compressedDepth"):
        rb.compressed_image_from_msg(m)
