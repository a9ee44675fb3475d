"""The ROS 2 node (`python -m spherevs.ros2`) run for real: a second process publishes CameraInfo and
Images over ROS 2 (rclpy, Fast DDS), the node answers each image with a TwistStamped and a status.

ROS 2 here comes from the registries' wheels (extra `ros-node`: rclpy and the standard messages built
for CPython). Both processes use Fast DDS's shared-memory transport only
(`FASTDDS_BUILTIN_TRANSPORTS=SHM`), so the test opens no network socket (checked), and a domain id of
its own. The truth for the commands is :class:`spherevs.servo.Servo` fed the same frames as arrays:
the messages in and out (encodings, stamps, frame ids, QoS) must not change a bit of them.
"""
import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from geometry_msgs.msg import TwistStamped  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from spherevs.cameras import PerspectiveCamera  # noqa: E402
from helpers import approaching_frames  # noqa: E402
from spherevs.servo import Servo  # noqa: E402

R = 0.02
CAM = PerspectiveCamera(800.0, 800.0, 320.0, 240.0, 640, 480)
T0 = 1_700_000_000_123_000_000
SRC = pathlib.Path(__file__).parents[1] / "src"


def frames(n=5, lost_at=3):
    return approaching_frames(CAM, R, T0, n, lost_at, 0.006, 40_000_000)


def stamp(ns):
    from builtin_interfaces.msg import Time
    return Time(sec=ns // 10**9, nanosec=ns % 10**9)


def image_msg(img, ns, encoding):
    m = Image()
    m.header.stamp, m.header.frame_id = stamp(ns), "cam_optical"
    m.height, m.width = img.shape[:2]
    if encoding == "rgb8":
        img = np.dstack([img] * 3)
    m.encoding, m.is_bigendian = encoding, 0
    m.step = int(img.shape[1] * (3 if encoding == "rgb8" else 1))
    m.data = np.ascontiguousarray(img, np.uint8).tobytes()
    return m


def info_msg(ns):
    m = CameraInfo()
    m.header.stamp, m.header.frame_id = stamp(ns), "cam_optical"
    m.height, m.width, m.distortion_model = 480, 640, "plumb_bob"
    m.d = [0.0] * 5
    m.k = [800.0, 0.0, 320.0, 0.0, 800.0, 240.0, 0.0, 0.0, 1.0]
    m.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    m.p = [800.0, 0.0, 320.0, 0.0, 0.0, 800.0, 240.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    return m


def inet_sockets(pid):
    """The (family, local address) of every IPv4/IPv6 socket that process ``pid`` holds."""
    import psutil
    return [(c.family.name, c.laddr) for c in psutil.Process(pid).net_connections(kind="inet")]


@pytest.fixture
def ros_env(monkeypatch):
    env = {"FASTDDS_BUILTIN_TRANSPORTS": "SHM", "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp",
           "ROS_DOMAIN_ID": str(100 + os.getpid() % 100), "ROS_LOG_DIR": "/tmp/spherevs_ros_log"}
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    return env


def spin_until(node, cond, timeout):
    t = time.monotonic()
    while not cond() and time.monotonic() - t < timeout:
        rclpy.spin_once(node, timeout_sec=0.05)
    return cond()


@pytest.mark.slow
def test_node_answers_each_image_with_the_servo_twist(tmp_path, ros_env):
    goal = tmp_path / "goal.toml"
    goal.write_text("s = [0.0, 0.0, 15.0]\n")
    env = dict(os.environ, PYTHONPATH=str(SRC))
    node_proc = subprocess.Popen(
        [sys.executable, "-m", "spherevs.ros2", "--ros-args", "-p", f"radius:={R}", "-p", f"goal:={goal}",
         "-r", "image_raw:=/cam/image_raw", "-r", "camera_info:=/cam/camera_info"],
        env=env, stdout=open(tmp_path / "node.out", "w"), stderr=open(tmp_path / "node.err", "w"))
    rclpy.init()
    try:
        node = rclpy.create_node("spherevs_test_camera")
        from rclpy.qos import qos_profile_sensor_data
        pub_img = node.create_publisher(Image, "/cam/image_raw", qos_profile_sensor_data)
        pub_info = node.create_publisher(CameraInfo, "/cam/camera_info", 10)
        cmds, status = {}, []
        node.create_subscription(TwistStamped, "/spherevs/cmd_vel", lambda m: cmds.setdefault(
            m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, m), 10)
        node.create_subscription(String, "/spherevs/status", lambda m: status.append(json.loads(m.data)), 10)
        assert spin_until(node, lambda: pub_img.get_subscription_count() > 0 and pub_info.get_subscription_count() > 0
                          and node.count_publishers("/spherevs/cmd_vel") > 0, 60), "the node never appeared"
        fr = frames()
        for k, (ns, img) in enumerate(fr):
            # best-effort images (sensor-data QoS; the first may go out before the node's reader has
            # matched the publisher): publish again every 2 s until answered (the node answers a repeated
            # stamp with an error, which keeps the first answer), for up to 240 s (the first may compile)
            t_end = time.monotonic() + (240 if k == 0 else 20)
            while time.monotonic() < t_end:
                pub_info.publish(info_msg(ns))
                pub_img.publish(image_msg(img, ns, "rgb8" if k % 2 else "mono8"))
                if spin_until(node, lambda: ns in cmds, 2):
                    break
            assert ns in cmds, (k, node_proc.poll(), status, (tmp_path / "node.err").read_text()[-2000:])
        assert inet_sockets(node_proc.pid) == [] and inet_sockets(os.getpid()) == []
        sv = Servo(CAM, R, np.array([0.0, 0.0, 15.0]))
        for k, (ns, img) in enumerate(fr):
            m = cmds[ns]
            want = sv.step(np.dstack([img] * 3) if k % 2 else img, ns * 1e-9)     # what was sent
            got = np.array([m.twist.linear.x, m.twist.linear.y, m.twist.linear.z,
                            m.twist.angular.x, m.twist.angular.y, m.twist.angular.z])
            assert m.header.frame_id == "cam_optical"
            np.testing.assert_array_equal(got, want.twist)
            assert (k == 3) == (want.status == "lost") and ((k == 3) == (not got.any()))
        # the status of a frame goes out after its twist: wait for the lost frame's (it came late under load)
        spin_until(node, lambda: any(s["status"] == "lost" for s in status), 20)
        seen = [s["status"] for s in status]
        assert seen.count("lost") >= 1 and "ok" in seen and all(s["latency"] is None or s["latency"] > 0
                                                                  for s in status)
        # Ctrl-C: the node stops the robot with a zero twist, and exits 0
        stops = []
        node.create_subscription(TwistStamped, "/spherevs/cmd_vel", lambda m: stops.append(m), 10)
        node_proc.send_signal(signal.SIGINT)
        spin_until(node, lambda: node_proc.poll() is not None and stops, 30)
        assert node_proc.wait(30) == 0, (tmp_path / "node.err").read_text()[-2000:]
        assert stops and not any([stops[-1].twist.linear.x, stops[-1].twist.linear.y, stops[-1].twist.linear.z,
                                  stops[-1].twist.angular.x, stops[-1].twist.angular.y, stops[-1].twist.angular.z])
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
        if node_proc.poll() is None:
            node_proc.kill()
            node_proc.wait(10)


def test_node_with_bad_parameters_exits_2_with_one_line(tmp_path, ros_env):
    env = dict(os.environ, PYTHONPATH=str(SRC))
    r = subprocess.run([sys.executable, "-m", "spherevs.ros2", "--ros-args", "-p", "radius:=-1.0",
                        "-p", f"goal:={tmp_path / 'none.toml'}"], env=env, capture_output=True, text=True, timeout=120)
    err = [line for line in r.stderr.strip().splitlines() if line.strip()]
    assert r.returncode == 2 and len(err) == 1 and "radius" in err[0] and "-1.0" in err[0], r.stderr


@pytest.mark.parametrize("argv", [["--bogus"], ["goal.toml"], ["--ros-args", "-p", "radius:=0.02", "--", "extra"]])
def test_node_with_an_argument_that_is_not_a_ros_one_exits_2_with_one_line(argv, tmp_path, ros_env):
    env = dict(os.environ, PYTHONPATH=str(SRC))
    r = subprocess.run([sys.executable, "-m", "spherevs.ros2", *argv], env=env, capture_output=True, text=True,
                       timeout=120)
    err = [line for line in r.stderr.strip().splitlines() if line.strip()]
    bad = argv[-1] if argv[0] == "--ros-args" else argv[0]
    assert r.returncode == 2 and len(err) == 1 and repr(bad) in err[0] and r.stdout == "", r.stderr
