"""ROS 2 messages and bags, with the pure-Python ``rosbags`` package (the extra ``ros``).

Message conversions (shared by the bag path and the ROS 2 node :mod:`spherevs.ros2`), on message
objects of a ``rosbags`` type store (``rclpy`` messages have the same fields):

* ``sensor_msgs/msg/Image`` -> array (:func:`image_from_msg`): ``mono8`` / ``8UC1`` grey, ``rgb8``,
  ``bgr8``, ``rgba8``, ``bgra8`` (-> RGB uint8), ``mono16`` / ``16UC1`` scaled to grey levels 0-255
  (float32, ``value / 257``); other encodings are refused with their name;
* ``sensor_msgs/msg/CompressedImage`` (``jpeg``, ``png``) -> array (:func:`compressed_image_from_msg`);
* ``sensor_msgs/msg/CameraInfo`` -> camera (:func:`camera_from_info`): ``plumb_bob`` and
  ``rational_polynomial`` (OpenCV's eight coefficients, as the perspective model has them) as :class:`spherevs.cameras.PerspectiveCamera`, ``equidistant`` as
  :class:`spherevs.cameras.FisheyeCamera` (OpenCV's fisheye model, the same ``k1..k4``); the image
  is the raw one (``K`` and ``D``; ``R`` and ``P`` are the rectification, not used). A skewed ``K``,
  binning and a region of interest are refused with a clear message;
* camera twists -> ``geometry_msgs/msg/TwistStamped`` (:func:`twist_to_msg`), and a JSON status in
  ``std_msgs/msg/String`` (:func:`status_to_msg`).

Bags: :class:`BagSource` reads the images (and the first CameraInfo) of a ``.mcap`` or ``.db3`` file
or a rosbag2 folder, one message at a time; :class:`CommandBagWriter` writes the commands into a
rosbag2 folder (MCAP storage); :func:`read_commands` reads them back.
"""
from __future__ import annotations

import functools
import json
import pathlib
from dataclasses import dataclass

import numpy as np

from .cameras import CameraError, FisheyeCamera, PerspectiveCamera, UnifiedCamera

__all__ = ["BagError", "typestore", "image_from_msg", "image_to_msg", "camera_from_info", "camera_info_to_msg",
           "twist_to_msg", "twist_from_msg", "status_to_msg", "stamp_to_ns", "ns_to_stamp", "BagSource",
           "CommandBagWriter", "read_commands", "BagFrame", "compressed_image_from_msg", "IMAGE_TYPE", "COMPRESSED_TYPE", "CAMERA_INFO_TYPE", "TWIST_TYPE", "STATUS_TYPE",
           "CMD_TOPIC", "STATUS_TOPIC", "IMAGE_ENCODINGS"]

IMAGE_TYPE = "sensor_msgs/msg/Image"
COMPRESSED_TYPE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
TWIST_TYPE = "geometry_msgs/msg/TwistStamped"
STATUS_TYPE = "std_msgs/msg/String"
#: topics of the commands and of their status
CMD_TOPIC = "/spherevs/cmd_vel"
STATUS_TOPIC = "/spherevs/status"
#: encodings read: name -> (channels, bytes per channel)
IMAGE_ENCODINGS = {"mono8": (1, 1), "8UC1": (1, 1), "rgb8": (3, 1), "bgr8": (3, 1), "rgba8": (4, 1),
                   "bgra8": (4, 1), "mono16": (1, 2), "16UC1": (1, 2)}
#: largest image read, pixels
MAX_PIXELS = 64 * 1024 * 1024


class BagError(ValueError):
    """A bag or message that cannot be read or written; the message names it."""


@functools.lru_cache(maxsize=1)
def typestore():
    """The ``rosbags`` type store (ROS 2 Jazzy's standard messages)."""
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def _types(types=None):
    """Message classes by type name: ``types`` (e.g. rclpy's, see :mod:`spherevs.ros2`) or rosbags'."""
    return types if types is not None else typestore().types


def stamp_to_ns(stamp):
    """``builtin_interfaces/msg/Time`` -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns, types=None):
    """Integer nanoseconds -> ``builtin_interfaces/msg/Time``."""
    ns = int(ns)
    return _types(types)["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _header(ns, frame_id, types=None):
    return _types(types)["std_msgs/msg/Header"](stamp=ns_to_stamp(ns, types), frame_id=str(frame_id))


# --------------------------------------------------------------------------------------------------
def image_from_msg(msg, what="image"):
    """``sensor_msgs/msg/Image`` -> ``(H, W)`` grey or ``(H, W, 3)`` RGB array.

    8-bit encodings give uint8 (BGR and alpha converted to RGB); 16-bit ones float32 grey levels
    ``value / 257`` (0-255, the scale of the measurement's thresholds).

    Raises
    ------
    BagError
        An encoding not in :data:`IMAGE_ENCODINGS`, or sizes and data that disagree.
    """
    enc = str(msg.encoding)
    if enc not in IMAGE_ENCODINGS:
        raise BagError(f"{what}: unsupported encoding {enc!r} (expected one of {sorted(IMAGE_ENCODINGS)})")
    ch, bpc = IMAGE_ENCODINGS[enc]
    H, W, step = int(msg.height), int(msg.width), int(msg.step)
    if H <= 0 or W <= 0 or H * W > MAX_PIXELS:
        raise BagError(f"{what}: bad image size {W}x{H}")
    if step < W * ch * bpc:
        raise BagError(f"{what}: step {step} is smaller than width x pixel size = {W * ch * bpc}")
    d = msg.data
    if isinstance(d, np.ndarray):
        data = d.ravel().view(np.uint8) if d.dtype.itemsize == 1 else d.astype(np.uint8).ravel()
    elif isinstance(d, (bytes, bytearray, memoryview)) or hasattr(d, "typecode"):   # rclpy: array.array('B')
        data = np.frombuffer(d, np.uint8)
    else:
        data = np.asarray(d, np.uint8).ravel()
    if data.size < step * (H - 1) + W * ch * bpc:
        raise BagError(f"{what}: {data.size} bytes of data for a {W}x{H} {enc} image of step {step}")
    rows = np.lib.stride_tricks.as_strided(data, (H, W * ch * bpc), (step, 1))
    if bpc == 2:
        dt = np.dtype(">u2" if msg.is_bigendian else "<u2")
        img = np.ascontiguousarray(rows).view(dt).reshape(H, W).astype(np.float32) / np.float32(257.0)
        return img
    img = np.ascontiguousarray(rows).reshape(H, W, ch) if ch > 1 else np.ascontiguousarray(rows).reshape(H, W)
    if enc.startswith("bgr"):
        img = np.ascontiguousarray(img[..., 2::-1])
    elif enc == "rgba8":
        img = np.ascontiguousarray(img[..., :3])
    return img


def image_to_msg(image, stamp_ns, frame_id="camera"):
    """Array -> ``sensor_msgs/msg/Image``: ``(H, W)`` uint8 ``mono8``, ``(H, W, 3)`` uint8 ``rgb8``,
    ``(H, W)`` uint16 ``mono16`` (little-endian)."""
    a = np.asarray(image)
    if a.dtype == np.uint8 and a.ndim == 2:
        enc, ch = "mono8", 1
    elif a.dtype == np.uint8 and a.ndim == 3 and a.shape[2] == 3:
        enc, ch = "rgb8", 3
    elif a.dtype == np.uint16 and a.ndim == 2:
        enc, ch, a = "mono16", 2, a.astype("<u2")
    else:
        raise BagError(f"image_to_msg: expected (H, W) uint8/uint16 or (H, W, 3) uint8, got {a.dtype} {a.shape}")
    H, W = a.shape[:2]
    return _types()[IMAGE_TYPE](header=_header(stamp_ns, frame_id), height=H, width=W, encoding=enc,
                                is_bigendian=0, step=W * ch,
                                data=np.frombuffer(np.ascontiguousarray(a).tobytes(), np.uint8))


def compressed_image_from_msg(msg, what="image"):
    """``sensor_msgs/msg/CompressedImage`` (``jpeg`` or ``png``, as ``image_transport``'s compressed
    plugin writes them) -> ``(H, W)`` grey or ``(H, W, 3)`` RGB array (uint8; 16-bit PNG as float32
    grey levels ``value / 257``). ``compressedDepth`` and other formats are refused."""
    import cv2
    fmt = str(msg.format).lower()
    if "compresseddepth" in fmt.replace(" ", "") or not ("jpeg" in fmt or "jpg" in fmt or "png" in fmt or fmt == ""):
        raise BagError(f"{what}: unsupported compressed format {msg.format!r} (expected jpeg or png)")
    d = msg.data
    buf = np.frombuffer(d, np.uint8) if not isinstance(d, np.ndarray) else d.ravel().view(np.uint8)
    if buf.size == 0 or buf.size > MAX_PIXELS * 4:
        raise BagError(f"{what}: {buf.size} bytes of compressed data")
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise BagError(f"{what}: the {msg.format!r} data cannot be decoded")
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)
    if img.dtype == np.uint16:
        img = img.astype(np.float32) / np.float32(257.0)
    elif img.dtype != np.uint8:
        raise BagError(f"{what}: unsupported decoded pixel type {img.dtype}")
    return img


def camera_from_info(msg, what="camera_info"):
    """``sensor_msgs/msg/CameraInfo`` -> :class:`PerspectiveCamera` or :class:`FisheyeCamera`.

    Raises
    ------
    BagError
        An uncalibrated (zero) ``K``, a skew ``K[0, 1] != 0``, binning, a region of interest or an
        unknown distortion model.
    """
    K = np.asarray(msg.k, float).ravel()
    D = np.asarray(msg.d, float).ravel()
    W, H = int(msg.width), int(msg.height)
    if K.size != 9 or not np.all(np.isfinite(K)) or not np.all(np.isfinite(D)):
        raise BagError(f"{what}: K must be 9 finite numbers and D finite")
    if K[0] == 0 or K[4] == 0:
        raise BagError(f"{what}: K is zero (the camera is not calibrated)")
    if K[1] != 0:
        raise BagError(f"{what}: skewed K (K[0][1] = {K[1]:g}) is not representable by spherevs' cameras; "
                       f"recalibrate without skew")
    if K[3] != 0 or K[6] != 0 or K[7] != 0 or K[8] != 1:
        raise BagError(f"{what}: K is not an upper-triangular camera matrix with K[2][2] = 1")
    bx, by = int(msg.binning_x), int(msg.binning_y)
    if bx > 1 or by > 1:
        raise BagError(f"{what}: binning {bx}x{by} is not supported (calibrate the binned camera)")
    roi = msg.roi
    if (int(roi.width), int(roi.height)) not in ((0, 0), (W, H)) or int(roi.x_offset) or int(roi.y_offset):
        raise BagError(f"{what}: a region of interest is not supported")
    model = str(msg.distortion_model)
    common = dict(px=float(K[0]), py=float(K[4]), u0=float(K[2]), v0=float(K[5]), width=W, height=H)
    try:
        if model in ("plumb_bob", "rational_polynomial", "", "none"):
            n = {"plumb_bob": 5, "rational_polynomial": 8}.get(model, 0)
            if D.size > n and np.any(D[n:] != 0):
                raise BagError(f"{what}: distortion model {model!r} with {D.size} non-zero coefficients "
                               f"(expected at most {n})")
            d = np.zeros(8)
            d[:min(D.size, 8)] = D[:8]
            cam = PerspectiveCamera(**common, k1=d[0], k2=d[1], p1=d[2], p2=d[3], k3=d[4],
                                    k4=d[5], k5=d[6], k6=d[7])
        elif model == "equidistant":
            if D.size > 4 and np.any(D[4:] != 0):
                raise BagError(f"{what}: equidistant with {D.size} coefficients (expected k1..k4)")
            d = np.zeros(4)
            d[:min(D.size, 4)] = D[:4]
            cam = FisheyeCamera(**common, k1=d[0], k2=d[1], k3=d[2], k4=d[3])
        else:
            raise BagError(f"{what}: unknown distortion model {model!r} (expected plumb_bob, "
                           f"rational_polynomial or equidistant)")
        return cam.validate()
    except CameraError as exc:
        raise BagError(f"{what}: {exc}") from None


def camera_info_to_msg(camera, stamp_ns=0, frame_id="camera"):
    """:class:`PerspectiveCamera` (``plumb_bob``) or :class:`FisheyeCamera` (``equidistant``) ->
    ``sensor_msgs/msg/CameraInfo`` (``R`` the identity, ``P = [K | 0]``)."""
    if isinstance(camera, FisheyeCamera):
        model, D = "equidistant", [camera.k1, camera.k2, camera.k3, camera.k4]
    elif isinstance(camera, UnifiedCamera) and camera.xi == 0 and camera.phi == 1:
        model, D = "plumb_bob", [camera.k1, camera.k2, camera.p1, camera.p2, camera.k3]
        rational = [getattr(camera, k, 0.0) for k in ("k4", "k5", "k6")]
        if any(rational):                       # OpenCV's rational model: 8 coefficients
            model, D = "rational_polynomial", D + rational
    else:
        raise BagError(f"camera_info_to_msg: a {camera.model} camera with xi = {getattr(camera, 'xi', 0)} "
                       f"has no ROS distortion model")
    K = np.array([camera.px, 0, camera.u0, 0, camera.py, camera.v0, 0, 0, 1], float)
    P = np.array([camera.px, 0, camera.u0, 0, 0, camera.py, camera.v0, 0, 0, 0, 1, 0], float)
    T = _types()
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return T[CAMERA_INFO_TYPE](header=_header(stamp_ns, frame_id), height=int(camera.height),
                               width=int(camera.width), distortion_model=model, d=np.array(D, float), k=K,
                               r=np.eye(3).ravel(), p=P, binning_x=0, binning_y=0, roi=roi)


def twist_to_msg(twist, stamp_ns, frame_id="camera", types=None):
    """Camera twist ``(v, w)`` ``(6,)`` (m/s, rad/s) -> ``geometry_msgs/msg/TwistStamped``.

    ``types``: the message classes by name (default: rosbags'; the node passes rclpy's)."""
    T = _types(types)
    v = [float(x) for x in np.asarray(twist, float).ravel()]
    if len(v) != 6:
        raise BagError(f"twist_to_msg: expected 6 numbers, got {len(v)}")
    V3 = T["geometry_msgs/msg/Vector3"]
    tw = T["geometry_msgs/msg/Twist"](linear=V3(x=v[0], y=v[1], z=v[2]), angular=V3(x=v[3], y=v[4], z=v[5]))
    return T[TWIST_TYPE](header=_header(stamp_ns, frame_id, types), twist=tw)


def twist_from_msg(msg):
    """``geometry_msgs/msg/TwistStamped`` -> ``(stamp_ns, twist (6,))``."""
    a, b = msg.twist.linear, msg.twist.angular
    return stamp_to_ns(msg.header.stamp), np.array([a.x, a.y, a.z, b.x, b.y, b.z], float)


def status_to_msg(status, types=None):
    """A JSON-ready dict (status, reason, latency, ...) -> ``std_msgs/msg/String`` of its JSON."""
    return _types(types)[STATUS_TYPE](data=json.dumps(status))


# --------------------------------------------------------------------------------------------------
def _reader(path):
    from rosbags.rosbag2 import Reader
    try:
        r = Reader(path)
        r.open()
        return r
    except Exception as exc:          # rosbags raises its own errors, FileNotFoundError, sqlite, yaml ...
        raise BagError(f"{path}: cannot open the bag: {str(exc).splitlines()[0][:200] if str(exc) else type(exc).__name__}") from None


def _pick(conns, msgtypes, topic, option, path):
    """The topics of ``msgtypes`` (no ``topic``), or check that ``topic`` is one of them."""
    topics = sorted({c.topic for c in conns if c.msgtype in msgtypes})
    if topic is not None:
        sel = [c for c in conns if c.topic == topic]
        if not sel:
            raise BagError(f"{option} {topic}: no such topic in {path} (its {' or '.join(msgtypes)} topics: "
                           f"{topics or 'none'})")
        if not any(c.msgtype in msgtypes for c in sel):
            raise BagError(f"{option} {topic}: the topic has type {sel[0].msgtype}, expected {' or '.join(msgtypes)}")
        return [topic]
    return topics


@dataclass
class BagFrame:
    """One image of a bag: index, name (the stamp in ns), stamp (s), image, stamp_ns, frame_id
    (the fields of :class:`spherevs.servo.Frame`, and the exact stamp and the header's frame)."""

    index: int
    name: str
    stamp: float
    image: np.ndarray
    stamp_ns: int
    frame_id: str


class BagSource:
    """The images of a ROS 2 bag, in time order, as :class:`BagFrame` objects.

    Parameters
    ----------
    path : path-like
        A ``.mcap`` or ``.db3`` file, or a rosbag2 folder.
    image_topic : str, optional
        The ``sensor_msgs/msg/Image`` or ``CompressedImage`` topic (default: the only Image topic in
        the bag, else the only CompressedImage one).
    camera_info_topic : str, optional
        The ``sensor_msgs/msg/CameraInfo`` topic (default: ``<image topic's namespace>/camera_info``,
        else the only one); its first message gives :attr:`camera` (None when the bag has none).
    max_frames : int, optional

    Each frame's stamp is the image header's (the bag's receive time when the header is zero), in
    seconds; ``stamp_ns`` keeps the exact integer, ``frame_id`` the header's.

    Raises
    ------
    BagError
        An unreadable bag, a missing or ambiguous topic, a bad CameraInfo.
    """

    def __init__(self, path, image_topic=None, camera_info_topic=None, max_frames=None):
        self.path = pathlib.Path(path)
        self.reader = _reader(self.path)
        try:
            conns = self.reader.connections
            im = _pick(conns, (IMAGE_TYPE,), image_topic, "--image-topic", self.path)
            if image_topic is None and not im:                 # no raw images: compressed ones
                im = _pick(conns, (COMPRESSED_TYPE,), None, "--image-topic", self.path)
            else:
                im = _pick(conns, (IMAGE_TYPE, COMPRESSED_TYPE), image_topic, "--image-topic", self.path) \
                    if image_topic is not None else im
            if image_topic is None:
                if len(im) != 1:
                    raise BagError(f"{self.path}: {'no' if not im else 'several'} {IMAGE_TYPE} topics "
                                   f"({im or 'none'}); choose one with --image-topic")
                image_topic = im[0]
            self.image_topic = image_topic
            self._image_conns = [c for c in conns if c.topic == image_topic
                                 and c.msgtype in (IMAGE_TYPE, COMPRESSED_TYPE)]
            ci = _pick(conns, (CAMERA_INFO_TYPE,), camera_info_topic, "--camera-info-topic", self.path)
            if camera_info_topic is None:
                base = image_topic[:-len("/compressed")] if image_topic.endswith("/compressed") else image_topic
                beside = base.rsplit("/", 1)[0] + "/camera_info"
                camera_info_topic = beside if beside in ci else (ci[0] if len(ci) == 1 else None)
                if camera_info_topic is None and len(ci) > 1:
                    raise BagError(f"{self.path}: several {CAMERA_INFO_TYPE} topics ({ci}); choose one with "
                                   f"--camera-info-topic")
            self.camera_info_topic = camera_info_topic
            self.camera = None
            if camera_info_topic is not None:
                cc = [c for c in conns if c.topic == camera_info_topic and c.msgtype == CAMERA_INFO_TYPE]
                for _, _, raw in self.reader.messages(connections=cc):
                    msg = self._decode(raw, CAMERA_INFO_TYPE, camera_info_topic)
                    self.camera = camera_from_info(msg, f"{self.path} {camera_info_topic}")
                    break
            self.max_frames = max_frames
        except BaseException:
            self.close()
            raise

    def _decode(self, raw, msgtype, topic):
        try:
            return typestore().deserialize_cdr(raw, msgtype)
        except Exception as exc:
            raise BagError(f"{self.path} {topic}: cannot decode a {msgtype} message: {exc}") from None

    def __iter__(self):
        i = 0
        try:
            for c, t_ns, raw in self.reader.messages(connections=self._image_conns):
                if self.max_frames is not None and i >= self.max_frames:
                    return
                msg = self._decode(raw, c.msgtype, self.image_topic)
                ns = stamp_to_ns(msg.header.stamp) or int(t_ns)
                what = f"{self.path} {self.image_topic} message {i}"
                img = (image_from_msg if c.msgtype == IMAGE_TYPE else compressed_image_from_msg)(msg, what)
                yield BagFrame(i, str(ns), ns * 1e-9, img, ns, str(msg.header.frame_id))
                i += 1
        finally:
            self.close()

    def close(self):
        if getattr(self, "reader", None) is not None and self.reader.is_open:
            self.reader.close()


class CommandBagWriter:
    """Writes commands into a new rosbag2 folder (MCAP storage, ``<folder>/<folder name>.mcap`` and
    ``metadata.yaml``): ``TwistStamped`` on :data:`CMD_TOPIC` and a JSON ``String`` on :data:`STATUS_TOPIC`."""

    def __init__(self, folder):
        from rosbags.rosbag2 import StoragePlugin, Writer
        self.folder = pathlib.Path(folder)
        try:
            self.writer = Writer(self.folder, version=9, storage_plugin=StoragePlugin.MCAP)
            self.writer.open()
            ts = typestore()
            self._cmd = self.writer.add_connection(CMD_TOPIC, TWIST_TYPE, typestore=ts)
            self._status = self.writer.add_connection(STATUS_TOPIC, STATUS_TYPE, typestore=ts)
        except Exception as exc:
            raise BagError(f"{self.folder}: cannot write the bag: {exc}") from None

    def write(self, stamp_ns, twist, status, frame_id="camera"):
        """One command: the twist stamped ``stamp_ns`` (the image's stamp) and its status dict."""
        ts = typestore()
        self.writer.write(self._cmd, int(stamp_ns),
                          ts.serialize_cdr(twist_to_msg(twist, stamp_ns, frame_id), TWIST_TYPE))
        self.writer.write(self._status, int(stamp_ns), ts.serialize_cdr(status_to_msg(status), STATUS_TYPE))

    def close(self):
        self.writer.close()

    def abort(self):
        try:
            self.writer.abort()
        except Exception:         # nothing more to do: the caller removes the folder
            pass


def read_commands(path):
    """The commands of a bag written by :class:`CommandBagWriter` (or any bag with TwistStamped on
    :data:`CMD_TOPIC`): a list of ``(stamp_ns, twist (6,), status dict or None)`` in time order."""
    r = _reader(path)
    try:
        ts = typestore()
        out, status = [], {}
        conns = [c for c in r.connections if c.topic in (CMD_TOPIC, STATUS_TOPIC)]
        for c, t_ns, raw in r.messages(connections=conns):
            if c.topic == CMD_TOPIC:
                out.append(twist_from_msg(ts.deserialize_cdr(raw, TWIST_TYPE)))
            else:
                status.setdefault(int(t_ns), []).append(json.loads(ts.deserialize_cdr(raw, STATUS_TYPE).data))
        return [(ns, tw, (status.get(ns) or [None]).pop(0) if status.get(ns) else None) for ns, tw in out]
    finally:
        r.close()

