"""Streaming visual servoing: one camera frame in, one velocity command out.

:class:`Servo` is the per-frame form of the closed loop of :mod:`spherevs.simulation`, for a real
camera: ``Servo(camera, target, goal).step(image, stamp) -> Command``. Each call measures the ball
(:func:`spherevs.imaging.measure`), computes the features of the chosen set (``s`` for a plain ball,
``sn = (s, theta u)`` with the two marks of a CC target or a special sphere, derivations §5, §8;
paper eqs 7, 13-16, 27-28) and the camera twist of the control law (19) ``v = -lambda L^+ e``
(derivations §7), with the optional saturation and start smoothing below.

Start smoothing (ViSP's ``vpServo::computeControlLaw(t)``, the task-sequencing start): with ``mu > 0``,

    ``v(t) = -lambda (L^+ e)(t) + lambda exp(-mu (t - t0)) (L^+ e)(t0)``

where ``t0`` is the stamp of the first frame with a measurement (and again of the first one after
the target was lost) and ``lambda`` the current gain. At ``t = t0`` the twist is exactly zero, and
it joins the classical law (19) as ``exp(-mu (t - t0))`` vanishes, without the jump of the
classical law at start. ``mu = 0`` (the default) is the classical law.

The frame stamps (seconds, strictly increasing) drive the time: ``Command.period`` is the time
since the previous frame (``period`` for the first one), ``t - t0`` the smoothing time. A lost target
(no ball, a clipped or ambiguous ball, a missing or invalid mark, a degenerate step) gives a zero
twist and its reason: the robot stops.

The output rows (:meth:`Servo.columns`, :meth:`Command.row`) are exactly those of
``spherevs track``'s CSV. This module also reads the frame sources of ``spherevs servo`` and
``spherevs track`` (:func:`open_source`, the one frame reader of both) and writes the command
streams of ``spherevs servo`` (:class:`CommandWriter`); ROS 2 bags go through
:mod:`spherevs.rosbag_io` (extra ``ros``), imported only when a bag is used.
"""
from __future__ import annotations

import csv
import json
import math
import os
import pathlib
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, replace

import numpy as np

from .control import AdaptiveGain, saturate
from .features import get_feature_set
from .imaging.measure import MeasureOptions, measure
from .targets import SpecialSphere, Sphere

__all__ = ["Servo", "Command", "Goal", "ServoError", "FEATURES", "open_source", "CommandWriter",
           "servo_latency_us", "Frame"]

#: feature sets a :class:`Servo` can use (from ``s`` and the marks alone)
FEATURES = {"sphere": ("s", "sp", "sr"), "marked": ("sn", "st", "scc")}
_TWIST = ("v_x", "v_y", "v_z", "w_x", "w_y", "w_z")


class ServoError(ValueError):
    """A bad servo input (option, goal, frame or source); the message names it."""


def _num(name, v, low=0.0, strict=True, allow_none=False):
    if v is None and allow_none:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v) \
            or (v <= low if strict else v < low):
        raise ServoError(f"servo.{name} must be a finite number {'>' if strict else '>='} {low:g}, got {v!r}")
    return float(v)


# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Goal:
    """The desired features, given one of three ways (use the class methods).

    Attributes
    ----------
    s : ndarray (3,) or None
        ``s* = O*/R``.
    mark_directions : ndarray (m, 3) or None
        Unit rays to the marks in the goal view (six-DOF sets).
    f_star, ref : optional
        Already computed desired features and reference (``c*Ro``, ...), e.g. from
        :func:`spherevs.imaging.commands.load_goal`; then ``s`` is ignored.
    """

    s: np.ndarray | None = None
    mark_directions: np.ndarray | None = None
    f_star: np.ndarray | None = None
    ref: object = None

    @classmethod
    def features(cls, s, mark_directions=None):
        """Goal ``s*`` ``(3,)`` (and the goal's mark rays ``(m, 3)``, any length: they are normalised)."""
        s = np.asarray(s, float)
        if s.shape != (3,) or not np.all(np.isfinite(s)):
            raise ServoError(f"servo.goal: s* must be 3 finite numbers, got {s.tolist()!r}")
        md = None
        if mark_directions is not None:
            md = np.asarray(mark_directions, float)
            if md.ndim != 2 or md.shape[1] != 3 or not np.all(np.isfinite(md)) \
                    or not np.all(np.linalg.norm(md, axis=1) > 0):
                raise ServoError("servo.goal: mark_directions must be non-zero finite (m, 3) rays")
            md = md / np.linalg.norm(md, axis=1, keepdims=True)
        return cls(s, md)

    @classmethod
    def pose(cls, cdMo, target):
        """Goal pose ``c*Mo`` ``(4, 4)`` (target frame in the desired camera frame, m) of ``target``."""
        M = np.asarray(cdMo, float)
        if M.shape != (4, 4) or not np.all(np.isfinite(M)):
            raise ServoError("servo.goal: a goal pose must be a finite 4x4 matrix")
        Rm = M[:3, :3]
        if not np.allclose(Rm @ Rm.T, np.eye(3), atol=1e-6) or not np.linalg.det(Rm) > 0:
            raise ServoError("servo.goal: the goal pose's rotation is not a rotation matrix")
        tg = _target(target)
        md = None
        if tg.marks is not None:
            P = (Rm @ np.asarray(tg.marks, float).T).T + M[:3, 3]
            md = P
        return cls.features(M[:3, 3] / tg.radius, md)

    @classmethod
    def image(cls, image, camera, target, options=None):
        """Goal image (measured like the frames, with ``options``)."""
        tg = _target(target)
        opt = _measure_options(tg, options)
        try:
            res = measure(image, camera, None, opt)
        except ValueError as exc:
            raise ServoError(f"servo.goal: goal image: {exc}") from None
        if not res.ok:
            raise ServoError(f"servo.goal: the goal image gives no measurement ({res.reason}: {res.message})")
        md = np.array([m.direction for m in res.marks]) if opt.marks else None
        return cls.features(res.s, md)

    @classmethod
    def precomputed(cls, f_star, ref=None):
        """Desired features ``f*`` ``(n,)`` (and reference) already computed for the feature set."""
        f = np.asarray(f_star, float).ravel()
        if not np.all(np.isfinite(f)):
            raise ServoError("servo.goal: f* must be finite")
        return cls(None, None, f, ref)


def _target(target):
    if isinstance(target, Sphere):
        try:
            return target.validate()
        except ValueError as exc:
            raise ServoError(f"servo.target: {exc}") from None
    if isinstance(target, (int, float)) and not isinstance(target, bool):
        return Sphere(_num("target (radius, m)", target)).validate()
    raise ServoError(f"servo.target: expected a Sphere, CCTarget, SpecialSphere or a radius (m), got "
                     f"{type(target).__name__}")


def _measure_options(target, options):
    m = 0 if target.marks is None else len(target.marks)
    opt = options if options is not None else MeasureOptions()
    if not isinstance(opt, MeasureOptions):
        raise ServoError(f"servo.options: expected a MeasureOptions, got {type(opt).__name__}")
    opt = replace(opt, marks=m, mark_on_surface=tuple(target.on_surface) if m else None)
    try:
        return opt.validate()
    except ValueError as exc:
        raise ServoError(f"servo.options: {exc}") from None


# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Command:
    """One velocity command (the result of :meth:`Servo.step`).

    Attributes
    ----------
    twist : ndarray (6,)
        ``(v, w)``: camera twist, m/s and rad/s, in the current camera frame; zeros when lost.
    status : {"ok", "lost"}
    reason : str or None
        Why the target is lost: a measurement reason (``no_ball``, ``ball_clipped``,
        ``mark_missing``, ``ambiguous``), ``mark_invalid`` (a mark outside the ball's image, eq 32) or
        ``degenerate`` (a non-finite step).
    s : ndarray (3,) or None
        ``s = O/R`` measured in the frame.
    features : ndarray (n,) or None
        The feature vector ``f``.
    error : ndarray (n,) or None
        ``e = f - f*``.
    stamp : float
        The frame's stamp, s.
    period : float
        Time since the previous frame (the default period for the first), s.
    latency : float
        Wall time of the step (measure + control), s.
    size : int
        Number of features of the set (the empty cells of a lost frame's row).
    """

    twist: np.ndarray
    status: str
    reason: str | None
    s: np.ndarray | None
    features: np.ndarray | None
    error: np.ndarray | None
    stamp: float
    period: float
    latency: float
    size: int = 3

    @property
    def ok(self):
        return self.status == "ok"

    def row(self, frame, name):
        """The row of ``spherevs track``'s CSV (see :meth:`Servo.columns`): features, errors as
        ``repr`` floats (empty when lost) and the twist."""
        n = self.size
        out = [frame, name, self.status, self.reason or ""]
        if self.features is None:
            out += [""] * (2 * n) + [0.0] * 6
        else:
            out += [repr(float(x)) for x in self.features] + [repr(float(x)) for x in self.error] \
                + [repr(float(x)) for x in self.twist]
        return out

    def to_dict(self):
        """JSON-ready dict: status, reason, stamp, period, latency, s, features, error, twist."""
        def lst(a):
            return None if a is None else [float(x) for x in a]
        return {"status": self.status, "reason": self.reason, "stamp": self.stamp, "period": self.period,
                "latency": self.latency, "s": lst(self.s), "features": lst(self.features),
                "error": lst(self.error), "twist": lst(self.twist)}


class Servo:
    """Per-frame visual servo: ``step(image, stamp) -> Command``.

    Parameters
    ----------
    camera : PerspectiveCamera, UnifiedCamera or FisheyeCamera
        The calibration of the camera that takes the frames.
    target : float, Sphere, CCTarget or SpecialSphere
        The ball (a float: its radius, m). A CC target or a special sphere brings its two marks and
        a six-DOF feature set.
    goal : Goal, or array
        A :class:`Goal`; or an array: ``(4, 4)`` float the goal pose ``c*Mo``, ``(3,)`` ``s*``, or a
        goal image of the camera's size.
    features : str, optional
        ``s`` (default for a plain ball), ``sp``, ``sr``; ``sn`` (default with marks), ``st``, ``scc``.
    gain : float or AdaptiveGain
        ``lambda`` of (19), 1/s.
    radius_estimate : float, optional
        ``R^``, m (default: the target's radius).
    interaction : {"current", "desired", "mean"}
        Where ``L^`` is evaluated.
    max_linear, max_angular : float, optional
        Saturation of each component, m/s and rad/s (:func:`spherevs.control.saturate`).
    smoothing : float
        ``mu`` of the start smoothing, 1/s (0: none; ViSP's default for task sequencing is 4).
    period : float
        The period assumed for the first frame, s.
    options : MeasureOptions, optional
        Measurement options (its ``marks`` and ``mark_on_surface`` are set from ``target``).

    Raises
    ------
    ServoError
        A bad argument (the message names it).
    """

    def __init__(self, camera, target, goal, features=None, gain=0.5, radius_estimate=None,
                 interaction="current", max_linear=None, max_angular=None, smoothing=0.0, period=0.04,
                 options=None):
        from .imaging.rays import check_camera
        try:
            check_camera(camera)
        except (ValueError, TypeError, AttributeError) as exc:
            raise ServoError(f"servo.camera: {exc}") from None
        self.camera = camera
        self.target = _target(target)
        marked = self.target.marks is not None
        name = features or ("sn" if marked else "s")
        allowed = FEATURES["marked" if marked else "sphere"]
        if name not in allowed:
            raise ServoError(f"servo.features: {name!r} is not available for a "
                             f"{self.target.kind} target (expected one of {list(allowed)})")
        self.feature_set = get_feature_set(name, self.target.kind)
        if isinstance(gain, AdaptiveGain):
            for f in ("gain_zero", "gain_inf"):
                _num(f"gain.{f}", getattr(gain, f))
            self.gain = gain
        else:
            self.gain = _num("gain", gain)
        self.radius_estimate = _num("radius_estimate", self.target.radius if radius_estimate is None
                                    else radius_estimate)
        if interaction not in ("current", "desired", "mean"):
            raise ServoError(f"servo.interaction: expected 'current', 'desired' or 'mean', got {interaction!r}")
        self.interaction = interaction
        self.max_linear = _num("max_linear", max_linear, allow_none=True)
        self.max_angular = _num("max_angular", max_angular, allow_none=True)
        self.smoothing = _num("smoothing", smoothing, strict=False)
        self.default_period = _num("period", period)
        self.options = _measure_options(self.target, options)
        self._aux_star = None
        self.goal = self._goal(goal)
        self.f_star, self.ref = self._desired(self.goal)
        self.reset()

    @classmethod
    def for_goal(cls, camera, radius, goal, marks=0, polarity="bright", **kw):
        """The servo of a goal file read by :func:`spherevs.imaging.commands.load_goal` (a dict with
        ``feature_set``, ``f_star``, ``ref``, ``kind``, ``gain``, ``radius_estimate``), as ``spherevs
        track`` and ``spherevs servo`` build it: the ball of ``radius`` (m), with the default marks of
        the goal's target ``kind`` when ``marks`` is 2; other keywords go to :class:`Servo`."""
        from .targets import CCTarget, SpecialSphere, default_marks
        target = radius
        if marks:
            target = (CCTarget if goal["kind"] == "cc" else SpecialSphere)(
                radius, marks=np.array(default_marks(goal["kind"], radius)))
        return cls(camera, target, Goal.precomputed(goal["f_star"], goal["ref"]),
                   features=goal["feature_set"].name, gain=goal["gain"],
                   radius_estimate=goal["radius_estimate"], options=MeasureOptions(polarity=polarity), **kw)

    # -- set-up ---------------------------------------------------------------------------------
    def _goal(self, goal):
        if isinstance(goal, Goal):
            return goal
        if isinstance(goal, dict) and "f_star" in goal:                     # load_goal's result
            return Goal.precomputed(goal["f_star"], goal.get("ref"))
        if not isinstance(goal, (np.ndarray, list, tuple)):
            raise ServoError(f"servo.goal: expected a Goal, a pose, s* or an image, got {type(goal).__name__}")
        a = np.asarray(goal)
        if a.shape == (3,) and a.dtype.kind in "fiu":
            return Goal.features(a)
        if a.shape == (4, 4) and a.dtype.kind == "f":
            return Goal.pose(a, self.target)
        if a.ndim in (2, 3) and a.shape[:2] == (int(self.camera.height), int(self.camera.width)):
            return Goal.image(a, self.camera, self.target, self.options)
        raise ServoError(f"servo.goal: an array goal must be a 4x4 pose, s* (3,) or an image of "
                         f"{self.camera.width}x{self.camera.height} px, got shape {a.shape}")

    def _desired(self, goal):
        fs = self.feature_set
        if goal.f_star is not None:
            if goal.f_star.shape != (fs.size,):
                raise ServoError(f"servo.goal: f* has {goal.f_star.size} values, the set {fs.name!r} has "
                                 f"{fs.size}")
            if fs.needs_marks and goal.ref is None:
                raise ServoError(f"servo.goal: the set {fs.name!r} needs the goal's reference")
            if fs.name == "scc":
                raise ServoError("servo.goal: 'scc' needs the goal's s* and mark directions, not f*")
            return goal.f_star, goal.ref
        s = goal.s
        if not float(s @ s) > 1:
            raise ServoError("servo.goal: |s*| <= 1 (the camera inside the ball)")
        if not fs.needs_marks:
            return np.asarray(fs.value(s), float), None
        md = goal.mark_directions
        if md is None or md.shape != (2, 3):
            raise ServoError(f"servo.goal: the set {fs.name!r} needs the goal's 2 mark directions")
        if fs.marks_valid(s, md) >= 0:
            raise ServoError("servo.goal: a goal mark does not project inside the ball's image (eq 32 has no root)")
        ref = fs.reference(s, None, md)
        self._aux_star = fs.aux(s, md)
        return np.asarray(fs.value(s, None, md, ref), float), ref

    def warm_up(self):
        """Build the camera's ray tables and load the compiled kernels now (a blank frame is
        measured), so that the first real frame's latency is a normal one. Returns ``self``."""
        measure(np.zeros((int(self.camera.height), int(self.camera.width)), np.uint8), self.camera, None,
                self.options)
        return self

    def reset(self):
        """Forget the previous frames (the next one is a first frame)."""
        self._last_stamp = None
        self._t0 = None
        self._u0 = None

    # -- rows -----------------------------------------------------------------------------------
    def columns(self):
        """``spherevs track``'s CSV columns: ``frame, name, status, reason``, ``f_<label>``,
        ``e_<label>`` and ``v_x, v_y, v_z, w_x, w_y, w_z``."""
        lab = list(self.feature_set.labels)
        return ["frame", "name", "status", "reason"] + [f"f_{x}" for x in lab] + [f"e_{x}" for x in lab] \
            + list(_TWIST)

    # -- the step -------------------------------------------------------------------------------
    def step(self, image, stamp):
        """Measure one frame and compute its command.

        Parameters
        ----------
        image : ndarray
            ``(H, W)`` grey or ``(H, W, 3|4)`` RGB(A), uint8, uint16 or float, of the camera's size.
        stamp : float
            The frame's time, s; strictly larger than the previous frame's.

        Returns
        -------
        Command

        Raises
        ------
        ServoError
            Not an image of the camera's size, or a stamp that is not finite or does not increase.
        """
        t_start = time.perf_counter()
        if isinstance(stamp, bool) or not isinstance(stamp, (int, float, np.integer, np.floating)) \
                or not math.isfinite(stamp):
            raise ServoError(f"servo.stamp must be a finite number (s), got {stamp!r}")
        stamp = float(stamp)
        if self._last_stamp is not None and not stamp > self._last_stamp:
            raise ServoError(f"servo.stamp: {stamp!r} s does not follow the previous frame's "
                             f"{self._last_stamp!r} s")
        period = self.default_period if self._last_stamp is None else stamp - self._last_stamp
        try:
            res = measure(image, self.camera, None, self.options)
        except ValueError as exc:
            raise ServoError(f"servo.image: {exc}") from None
        self._last_stamp = stamp
        fs = self.feature_set
        f = e = v = None
        status, reason = res.status, res.reason
        if res.ok:
            if fs.needs_marks:
                md = np.array([m.direction for m in res.marks])
                if fs.marks_valid(res.s, md) >= 0:
                    status, reason = "lost", "mark_invalid"
                else:
                    f = fs.value(res.s, None, md, self.ref)
            else:
                md = None
                f = fs.value(res.s)
            if status == "ok":
                aux = fs.aux(res.s, md)
                aux_star = self._aux_star
                with np.errstate(all="ignore"):
                    e = fs.error(f, self.f_star)
                    u = fs.pinv_times(f, self.f_star, e, self.radius_estimate, self.interaction, aux,
                                      aux_star)                                          # L^+ e
                    lam = self.gain(np.max(np.abs(u))) if isinstance(self.gain, AdaptiveGain) else self.gain
                    lam = float(lam)
                    if self._t0 is None:                       # start (or restart after a loss)
                        self._t0, self._u0 = stamp, u
                    v = -lam * u                                                          # (19)
                    if self.smoothing > 0:
                        v = v + lam * math.exp(-self.smoothing * (stamp - self._t0)) * self._u0
                    v = saturate(v, self.max_linear, self.max_angular)
                if not (np.all(np.isfinite(v)) and np.all(np.isfinite(f))):
                    status, reason, v = "lost", "degenerate", None
        if v is None:
            self._t0 = self._u0 = None
            f = e = None
            v = np.zeros(6)
        s = None if res.s is None else np.asarray(res.s, float)
        return Command(np.asarray(v, float), status, reason, s, None if f is None else np.asarray(f, float),
                       None if e is None else np.asarray(e, float), stamp, float(period),
                       time.perf_counter() - t_start, fs.size)


# --------------------------------------------------------------------------------------------------
@dataclass
class Frame:
    """One frame of a source: index, name, stamp (s) and image."""

    index: int
    name: str
    stamp: float
    image: np.ndarray


class _Source:
    """A frame source: iterate :class:`Frame`; ``camera`` from the source (a bag's CameraInfo) or None."""

    camera = None

    def __iter__(self):
        return iter(())

    def close(self):
        pass


def _user_error(exc):
    """The one-line message of a reader's user error (``ValueError`` or image_files' ``_Fail``)."""
    return ServoError(str(exc).splitlines()[0] if str(exc) else type(exc).__name__)


class _FolderSource(_Source):
    """The image files of a folder, in sorted name order, stamped ``k * period``."""

    def __init__(self, folder, period, max_frames):
        from .imaging.image_files import IMAGE_SUFFIXES
        try:
            files = sorted(f for f in folder.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES and f.is_file())
        except OSError as exc:
            raise ServoError(f"{folder}: cannot list the folder ({exc.strerror})") from None
        if not files:
            raise ServoError(f"{folder}: no image files in the folder")
        self.files = files[:max_frames]
        self.period = period

    def __iter__(self):
        from .imaging import image_files
        for i, f in enumerate(self.files):
            try:
                img = image_files.read_image(f)
            except (ValueError, image_files._Fail) as exc:
                raise _user_error(exc) from None
            yield Frame(i, f.name, i * self.period, img)


class _VideoSource(_Source):
    """Frames of a ``cv2.VideoCapture`` (a video file or a camera device), converted to RGB (or kept
    grey). The declared frame size is checked against the pixel budget and the first frame is read
    when the source is opened, so that a video without a readable frame is refused before any output.
    Stamps: a device's monotonic clock from the first frame; a file's decoder positions, else
    ``k * period`` (forced strictly increasing)."""

    def __init__(self, cap, label, period, live, max_frames):
        import cv2

        from .imaging import image_files
        self.cap, self.label, self.period, self.live, self.max_frames = cap, label, period, live, max_frames
        try:
            w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
            image_files._check_pixels(w, h, label, "a video frame")   # declared size, nothing decoded yet
            ok, first = cap.read()
        except image_files._Fail as exc:
            cap.release()
            raise _user_error(exc) from None
        if not ok or first is None:
            cap.release()
            raise ServoError(f"{label}: no readable frame")
        self._first, self._t0 = first, time.monotonic()

    def _stamp(self, i, last):
        import cv2
        if self.live:
            stamp = time.monotonic() - self._t0
        else:
            ms = self.cap.get(cv2.CAP_PROP_POS_MSEC) if i else 0.0
            stamp = ms / 1e3 if ms and math.isfinite(ms) else i * self.period
        if last is not None and not stamp > last:
            stamp = last + self.period if not self.live else math.nextafter(last, math.inf)
        return stamp

    def __iter__(self):
        i, last, frame = 0, None, self._first
        self._first = None
        try:
            while frame is not None and (self.max_frames is None or i < self.max_frames):
                last = self._stamp(i, last)
                yield Frame(i, str(i), last, _bgr_to_rgb(frame, self.label))
                i += 1
                ok, frame = self.cap.read()
                if not ok:
                    frame = None
        finally:
            self.cap.release()

    def close(self):
        self.cap.release()


def _bgr_to_rgb(frame, label):
    """A decoded BGR / BGRA / grey frame as RGB or grey (image_files' conversion of image files)."""
    from .imaging import image_files
    try:
        return image_files._to_rgb(frame, label)
    except image_files._Fail as exc:
        raise _user_error(exc) from None


def is_bag(path):
    """A ROS 2 bag: a ``.mcap`` / ``.db3`` file or a folder with ``metadata.yaml``."""
    p = pathlib.Path(path)
    return (p.is_file() and p.suffix.lower() in (".mcap", ".db3")) or (p.is_dir() and (p / "metadata.yaml").is_file())


def open_source(source, period=0.04, image_topic=None, camera_info_topic=None, max_frames=None):
    """The frames of a source: the one frame reader of ``spherevs servo`` and ``spherevs track``.

    Parameters
    ----------
    source : str or path-like
        A camera device index (digits: ``cv2.VideoCapture(index)``, stamped with the monotonic clock),
        a ROS 2 bag (``.mcap`` / ``.db3`` file or rosbag2 folder: the image messages' header stamps),
        a folder of images (sorted by name; stamps ``k * period``) or a video (the decoder's
        positions, else ``k * period``).
    period : float
        Frame period where the source has no stamps, s.
    image_topic, camera_info_topic : str, optional
        Bag topics (default: the only ``sensor_msgs/msg/Image`` topic, and the CameraInfo topic
        beside it).
    max_frames : int, optional
        Stop after this many frames.

    Returns
    -------
    iterable of Frame, with a ``camera`` attribute (the bag's CameraInfo camera, or None) and ``close()``

    Raises
    ------
    ServoError
        A source that cannot be opened, or (while iterating) a frame that cannot be read; the one-line
        message names the source (and the frame).
    """
    s = str(source)
    if (image_topic or camera_info_topic) and not is_bag(s):
        raise ServoError(f"--image-topic/--camera-info-topic: {s} is not a ROS 2 bag")
    if s.isdigit():
        import cv2
        cap = cv2.VideoCapture(int(s))
        if not cap.isOpened():
            cap.release()
            raise ServoError(f"camera device {s}: cannot open it")
        return _VideoSource(cap, f"camera device {s}", period, True, max_frames)
    p = pathlib.Path(s)
    if is_bag(p):
        try:
            from . import rosbag_io
        except ImportError as exc:
            raise ServoError(f"{p}: reading ROS 2 bags needs the extra 'ros' (pip install rosbags): {exc}") from None
        try:
            return rosbag_io.BagSource(p, image_topic, camera_info_topic, max_frames)
        except rosbag_io.BagError as exc:
            raise ServoError(str(exc)) from None
    if p.is_dir():
        return _FolderSource(p, period, max_frames)
    if not p.is_file():
        raise ServoError(f"{p}: no such camera device, bag, folder or video")
    import cv2
    cap = cv2.VideoCapture(str(p))
    if not cap.isOpened():
        cap.release()
        raise ServoError(f"{p}: cannot open the video")
    return _VideoSource(cap, str(p), period, False, max_frames)


# --------------------------------------------------------------------------------------------------
OUT_FORMATS = ("csv", "jsonl", "mcap", "bag")


def out_format(out, fmt=None):
    """``csv``, ``jsonl``, ``mcap`` (one .mcap file) or ``bag`` (a rosbag2 folder) for ``--out``."""
    if out is None:
        f = fmt or "csv"
        if f not in ("csv", "jsonl"):
            raise ServoError(f"--format: stdout takes 'csv' or 'jsonl', got {f!r}")
        return f
    suf = pathlib.Path(out).suffix.lower()
    f = {".csv": "csv", ".jsonl": "jsonl", ".mcap": "mcap"}.get(suf, "bag")
    if f == "bag" and suf:
        raise ServoError(f"--out: {out}: expected FILE.csv, FILE.jsonl, FILE.mcap or a rosbag2 folder name "
                         f"without a suffix")
    if fmt is not None and fmt != f:
        raise ServoError(f"--format {fmt} does not match --out {out}")
    return f


class CommandWriter:
    """Writes one command per frame: CSV rows (``track``'s columns then ``stamp, latency``), JSON
    lines (:meth:`Command.to_dict` with ``frame`` and ``name``), or a ROS 2 bag of
    ``geometry_msgs/msg/TwistStamped`` on ``/spherevs/cmd_vel`` (stamped with the image's stamp)
    plus a ``std_msgs/msg/String`` JSON status (status, reason, latency) on ``/spherevs/status``.

    Files are written under a temporary name beside ``out`` and renamed when :meth:`close` succeeds
    (a bag folder: a temporary folder, renamed); on :meth:`abort` nothing is left.
    """

    def __init__(self, servo, out=None, fmt=None, stream=None):
        self.servo = servo
        self.format = out_format(out, fmt)
        self.out = None if out is None else pathlib.Path(out)
        self.n = self.lost = 0
        self._tmp = None
        self._bag = None
        if self.out is not None and self.out.exists():
            if self.format == "bag" or self.out.is_dir():
                raise ServoError(f"--out: {self.out} exists (a bag folder is never overwritten; remove it first)")
        if self.format in ("csv", "jsonl"):
            if self.out is None:
                self._fh = stream or sys.stdout
            else:
                from .fileio import FileError, atomic_path
                self._ctx = atomic_path(self.out)
                try:
                    self._tmp = self._ctx.__enter__()
                    self._fh = open(self._tmp, "w", newline="")
                except (FileError, OSError) as exc:
                    raise ServoError(f"--out: {getattr(exc, 'strerror', None) or exc}") from None
            if self.format == "csv":
                self._csv = csv.writer(self._fh)
                self._csv.writerow(servo.columns() + ["stamp", "latency"])
        else:
            try:
                from . import rosbag_io
            except ImportError as exc:
                raise ServoError(f"--out {self.out}: writing ROS 2 bags needs the extra 'ros' "
                                 f"(pip install rosbags): {exc}") from None
            try:
                self.out.parent.mkdir(parents=True, exist_ok=True)
                self._tmpdir = pathlib.Path(tempfile.mkdtemp(prefix=f".{self.out.name}.", dir=self.out.parent))
            except OSError as exc:
                raise ServoError(f"--out: {self.out}: cannot write ({exc.strerror})") from None
            self._bagdir = self._tmpdir / (self.out.stem if self.format == "mcap" else self.out.name)
            try:
                self._bag = rosbag_io.CommandBagWriter(self._bagdir)
            except rosbag_io.BagError as exc:
                shutil.rmtree(self._tmpdir, ignore_errors=True)
                raise ServoError(f"--out: {exc}") from None

    def write(self, frame, cmd):
        """Write the command ``cmd`` of :class:`Frame` ``frame``."""
        self.n += 1
        self.lost += not cmd.ok
        if self.format == "csv":
            self._csv.writerow(cmd.row(frame.index, frame.name) + [repr(cmd.stamp), repr(cmd.latency)])
        elif self.format == "jsonl":
            d = {"frame": frame.index, "name": frame.name}
            d.update(cmd.to_dict())
            self._fh.write(json.dumps(d) + "\n")
        else:
            self._bag.write(getattr(frame, "stamp_ns", None) or int(round(cmd.stamp * 1e9)), cmd.twist,
                            {"status": cmd.status, "reason": cmd.reason, "latency": cmd.latency,
                             "frame": frame.index}, getattr(frame, "frame_id", None) or "camera")
        if self.out is None:
            self._fh.flush()

    def close(self):
        """Finish: fsync and rename the output into place."""
        if self.format in ("csv", "jsonl"):
            if self._tmp is None:
                self._fh.flush()
                return
            from .fileio import FileError
            try:
                self._fh.close()
                self._ctx.__exit__(None, None, None)          # fsync and rename (spherevs.fileio)
            except (FileError, OSError) as exc:
                self._tmp.unlink(missing_ok=True)
                raise ServoError(f"--out: {exc}") from None
            return
        try:
            self._bag.close()
            if self.format == "mcap":
                inner = self._bagdir / f"{self._bagdir.name}.mcap"
                _fsync(inner)
                os.replace(inner, self.out)
                shutil.rmtree(self._tmpdir, ignore_errors=True)
            else:
                for f in self._bagdir.iterdir():
                    _fsync(f)
                os.replace(self._bagdir, self.out)
                shutil.rmtree(self._tmpdir, ignore_errors=True)
        except OSError as exc:
            self.abort()
            raise ServoError(f"--out: {self.out}: cannot write ({exc.strerror})") from None

    def abort(self):
        """Drop the output (nothing is left at ``out``)."""
        if self.format in ("csv", "jsonl"):
            if self._tmp is not None:
                try:
                    self._fh.close()
                except OSError:
                    pass
                err = ServoError("aborted")
                self._ctx.__exit__(ServoError, err, None)      # removes the temporary file
            return
        if self._bag is not None:
            self._bag.abort()
        shutil.rmtree(self._tmpdir, ignore_errors=True)


def _fsync(path):
    with open(path, "rb") as fh:
        os.fsync(fh.fileno())


# --------------------------------------------------------------------------------------------------
def servo_latency_us(number=200, repeat=5, marks=False, camera="perspective"):
    """Per-frame latency of :meth:`Servo.step` (measure + control) on a 640 x 480 frame, us.

    One of :data:`spherevs.imaging.bench.BENCH_CAMERAS` (``perspective``: 800 px focal length;
    ``paracatadioptric``, ``fisheye``) and a ball about 100 px across
    (:func:`spherevs.imaging.bench.bench_pose`); ``marks=True``: the special sphere and ``sn``.
    Best of ``repeat`` means over ``number`` steps.

    Returns
    -------
    dict
        ``step_us`` (the whole step), ``measure_us`` (:func:`spherevs.imaging.measure` alone) and
        ``control_us`` (their difference), wall-clock; ``step_cpu_us`` and ``measure_cpu_us`` the same
        in process CPU time (less sensitive to a loaded machine).
    """
    from .imaging.bench import BENCH_CAMERAS, bench_pose
    from .imaging.render import render
    from .targets import default_marks
    if camera not in BENCH_CAMERAS:
        raise ServoError(f"camera: expected one of {sorted(BENCH_CAMERAS)}, got {camera!r}")
    cam = BENCH_CAMERAS[camera]
    R = 0.02
    target = SpecialSphere(R, marks=np.array(default_marks("special", R))) if marks else Sphere(R)
    M = bench_pose(cam)
    img = render(cam, M, target)
    goal = M.copy()
    goal[:3, 3] *= 0.8
    sv = Servo(cam, target, goal).warm_up()
    first = sv.step(img, 0.0)
    if not first.ok:                                  # time the real work, not a lost frame's shortcut
        raise ServoError(f"servo_latency_us: the bench frame is {first.reason}")
    opt = sv.options
    best = {"step": math.inf, "measure": math.inf, "step_cpu": math.inf, "measure_cpu": math.inf}
    t = 0.0
    for _ in range(repeat):
        for key in ("step", "measure"):
            w0, c0 = time.perf_counter(), time.process_time()
            for _ in range(number):
                if key == "step":
                    t += 0.04
                    sv.step(img, t)
                else:
                    measure(img, cam, None, opt)
            w1, c1 = time.perf_counter(), time.process_time()
            best[key] = min(best[key], (w1 - w0) / number)
            best[key + "_cpu"] = min(best[key + "_cpu"], (c1 - c0) / number)
    return {"step_us": best["step"] * 1e6, "measure_us": best["measure"] * 1e6,
            "control_us": max(0.0, best["step"] - best["measure"]) * 1e6,
            "step_cpu_us": best["step_cpu"] * 1e6, "measure_cpu_us": best["measure_cpu"] * 1e6}


