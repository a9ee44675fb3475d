"""ROS 2 node: camera images in, ``geometry_msgs/msg/TwistStamped`` out (see docs/ros2.md).

A thin layer over :class:`spherevs.servo.Servo`: it subscribes to ``sensor_msgs/msg/Image`` and
``sensor_msgs/msg/CameraInfo`` and publishes, for each image, the camera twist on
``/spherevs/cmd_vel`` (stamped with the image's stamp, in the image's frame) and a JSON
``std_msgs/msg/String`` status on ``/spherevs/status``. The message conversions are those of
:mod:`spherevs.rosbag_io`, tested on real bag files.

``rclpy`` is imported only by :func:`main` (``python -m spherevs.ros2``), so importing this module,
and :class:`ServoNodeCore` (the node's logic on plain message objects, tested without ROS 2), needs
no ROS 2 install.
"""
from __future__ import annotations

import pathlib
import signal
import sys

import numpy as np

from . import rosbag_io as rb
from .servo import Goal, Servo, ServoError

__all__ = ["ServoNodeCore", "main", "PARAMETERS"]

#: node parameters and their defaults
PARAMETERS = {"radius": 0.0, "goal": "", "camera": "", "marks": 0, "polarity": "bright", "smoothing": 0.0,
              "image_topic": "image_raw", "camera_info_topic": "camera_info",
              "cmd_topic": rb.CMD_TOPIC, "status_topic": rb.STATUS_TOPIC}


class ServoNodeCore:
    """The node without ROS: CameraInfo and Image messages in, command data out.

    Parameters
    ----------
    radius : float
        Ball radius, m.
    goal : str or path-like
        Goal TOML (see :func:`spherevs.imaging.commands.load_goal`).
    camera : camera, optional
        A calibration; otherwise the first CameraInfo message gives it.
    marks : int
        0 (features ``s``) or 2 (``sn``; the goal gives ``kind``).
    polarity : {"bright", "dark"}
    smoothing : float
        Start smoothing ``mu``, 1/s (see :mod:`spherevs.servo`).
    """

    def __init__(self, radius, goal, camera=None, marks=0, polarity="bright", smoothing=0.0):
        if isinstance(radius, bool) or not (isinstance(radius, (int, float)) and radius > 0):
            raise ServoError(f"radius: expected a ball radius > 0 (m), got {radius!r}")
        if marks not in (0, 2):
            raise ServoError(f"marks: expected 0 or 2, got {marks!r}")
        self.radius, self.goal_path, self.marks = float(radius), pathlib.Path(goal), int(marks)
        self.polarity, self.smoothing = polarity, float(smoothing)
        self.camera = camera
        self._fixed = camera is not None
        self.servo = None

    def on_camera_info(self, msg):
        """Take the calibration from a CameraInfo message (unless one was given); a changed one
        rebuilds the servo. Raises :class:`spherevs.rosbag_io.BagError` for a calibration that
        cannot be used (skew, binning, ...)."""
        if self._fixed:
            return
        cam = rb.camera_from_info(msg)
        if cam != self.camera:
            self.camera, self.servo = cam, None

    def _build(self):
        from .imaging import commands
        from .imaging.measure import MeasureOptions
        from .targets import CCTarget, SpecialSphere, default_marks
        try:
            g = commands.load_goal(str(self.goal_path), self.camera, self.radius, self.marks, self.polarity)
        except ServoError:
            raise
        except Exception as exc:             # load_goal's user errors
            raise ServoError(str(exc)) from None
        target = self.radius
        if self.marks:
            cls = CCTarget if g["kind"] == "cc" else SpecialSphere
            target = cls(self.radius, marks=np.array(default_marks(g["kind"], self.radius)))
        self.servo = Servo(self.camera, target, Goal.precomputed(g["f_star"], g["ref"]),
                           features=g["feature_set"].name, gain=g["gain"], radius_estimate=g["radius_estimate"],
                           smoothing=self.smoothing, options=MeasureOptions(polarity=self.polarity)).warm_up()

    def on_image(self, msg):
        """One image message -> ``(stamp_ns, twist (6,), status dict, frame_id)``, or None while no
        calibration has arrived. A bad image gives a zero twist and ``status: "error"``."""
        if self.camera is None:
            return None
        if self.servo is None:
            self._build()
        ns = rb.stamp_to_ns(msg.header.stamp)
        frame_id = str(msg.header.frame_id)
        try:
            img = rb.image_from_msg(msg)
            cmd = self.servo.step(img, ns * 1e-9)
        except (rb.BagError, ServoError) as exc:
            return ns, np.zeros(6), {"status": "error", "reason": str(exc), "latency": None}, frame_id
        status = {"status": cmd.status, "reason": cmd.reason, "latency": cmd.latency,
                  "error_norm": None if cmd.error is None else float(np.linalg.norm(cmd.error))}
        return ns, cmd.twist, status, frame_id


def _rclpy_types():
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import Twist, TwistStamped, Vector3
    from std_msgs.msg import Header, String
    return {"builtin_interfaces/msg/Time": Time, "std_msgs/msg/Header": Header, "geometry_msgs/msg/Vector3": Vector3,
            "geometry_msgs/msg/Twist": Twist, rb.TWIST_TYPE: TwistStamped, rb.STATUS_TYPE: String}


def main(argv=None):
    """Run the node: ``python -m spherevs.ros2 --ros-args -p radius:=0.02 -p goal:=goal.toml``."""
    try:
        import rclpy                                      # the only import of rclpy in spherevs
        from rclpy.node import Node
        from rclpy.duration import Duration
        from rclpy.executors import ExternalShutdownException
        from rclpy.qos import qos_profile_sensor_data
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import CameraInfo, Image
        types = _rclpy_types()
    except ImportError as exc:
        print(f"error: spherevs.ros2 needs ROS 2 (rclpy and the standard messages; source "
              f"/opt/ros/<distro>/setup.bash): {exc}", file=sys.stderr)
        return 2
    from rclpy.utilities import remove_ros_args
    extra = remove_ros_args(args=sys.argv if argv is None else argv)[1:]
    if extra:                              # the node takes ROS parameters only (--ros-args -p name:=value)
        print(f"error: spherevs.ros2: unknown argument {extra[0]!r} (parameters go after --ros-args: "
              f"-p radius:=0.02 -p goal:=goal.toml)", file=sys.stderr)
        return 2

    class SpherevsServo(Node):
        def __init__(self):
            super().__init__("spherevs_servo")
            p = {k: self.declare_parameter(k, v).value for k, v in PARAMETERS.items()}
            cam = None
            if p["camera"]:
                from .imaging.calibration_io import load_camera
                cam = load_camera(p["camera"])
            self.core = ServoNodeCore(p["radius"], p["goal"], cam, p["marks"], p["polarity"], p["smoothing"])
            self.cmd = self.create_publisher(types[rb.TWIST_TYPE], p["cmd_topic"], 10)
            self.status = self.create_publisher(types[rb.STATUS_TYPE], p["status_topic"], 10)
            self.create_subscription(CameraInfo, p["camera_info_topic"], self.on_camera_info, 10)
            self.create_subscription(Image, p["image_topic"], self.on_image, qos_profile_sensor_data)

        def on_camera_info(self, msg):
            try:
                self.core.on_camera_info(msg)
            except rb.BagError as exc:
                self.get_logger().error(str(exc), throttle_duration_sec=5.0)

        def stop(self):
            """The robot stops with the node: a zero twist, delivered before the node goes."""
            try:
                self.cmd.publish(rb.twist_to_msg(np.zeros(6), self.get_clock().now().nanoseconds, "", types))
                self.cmd.wait_for_all_acked(Duration(seconds=1.0))
            except Exception as exc:                     # e.g. the context was shut down from outside
                print(f"warning: spherevs.ros2: the stopping zero twist was not sent: {exc}", file=sys.stderr)

        def on_image(self, msg):
            try:
                out = self.core.on_image(msg)
            except ServoError as exc:                    # a goal that cannot be used: log, send nothing
                self.get_logger().error(str(exc), throttle_duration_sec=5.0)
                return
            if out is None:
                self.get_logger().warning("no camera_info yet: image skipped", throttle_duration_sec=2.0)
                return
            ns, twist, status, frame_id = out
            self.cmd.publish(rb.twist_to_msg(twist, ns, frame_id, types))
            self.status.publish(rb.status_to_msg(status, types))

    from .imaging.calibration_io import CalibrationError
    # rclpy's own SIGINT handler shuts the context down before the node can send its zero twist:
    # SIGINT and SIGTERM (what `ros2 launch` sends) end the spin here instead
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)

    def _interrupt(signum, frame):
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        node = SpherevsServo()
    except (ServoError, CalibrationError, ValueError) as exc:   # bad parameters: one line, no traceback
        print(f"error: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    try:
        while rclpy.ok():                  # short waits: the Python signal handlers run between them
            rclpy.spin_once(node, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.stop()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
