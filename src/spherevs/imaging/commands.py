"""Plain functions behind ``spherevs measure`` and ``spherevs track`` (registered on the CLI elsewhere).

Both return a process exit code: 0 whenever a result was produced (``ok`` or ``lost`` frames alike), 2
with a one- or two-line message on stderr (no traceback) for unreadable or malformed images, videos,
goal files and calibrations.

Images are read with ``cv2.imdecode(..., IMREAD_UNCHANGED)``: 8- or 16-bit grey, BGR or BGRA (converted
to RGB, alpha ignored). Before decoding, the file (a regular file of at most :data:`MAX_IMAGE_BYTES`)
has its header read (``PIL.Image.open`` reads only the header) and is refused when it declares more
than :data:`MAX_IMAGE_PIXELS` pixels (the same budget holds for video frames, read from
``CAP_PROP_FRAME_WIDTH/HEIGHT`` before the first frame is decoded, and for the calibration's image
size): measuring costs about 165 bytes per pixel, so the budget keeps one image under about 2 GB.
"""
from __future__ import annotations

import csv
import json
import math
import pathlib
import sys

import numpy as np

from .. import fileio
from ..geometry import check_pose

from ..features import get_feature_set
from .calibration_io import CalibrationError, load_camera
from .image_files import (IMAGE_SUFFIXES, MAX_IMAGE_BYTES, MAX_IMAGE_PIXELS, _check_pixels, _Fail, read_image)
from .measure import MeasureOptions, measure

__all__ = ["measure_command", "track_command", "read_image", "load_goal", "IMAGE_SUFFIXES",
           "MAX_IMAGE_PIXELS", "MAX_IMAGE_BYTES", "GOAL_KEYS"]

def _fail(msg):
    line = "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(msg))   # one printable line
    print(f"error: {line}", file=sys.stderr)
    return 2


def _camera(camera_path):
    try:
        cam = load_camera(camera_path)
    except CalibrationError as exc:
        raise _Fail(f"bad calibration: {exc}") from None
    _check_pixels(int(cam.width), int(cam.height), camera_path, "the calibration's image size")
    return cam


def _radius(radius):
    if isinstance(radius, bool) or not isinstance(radius, (int, float)) or not math.isfinite(radius) or radius <= 0:
        raise _Fail(f"--radius must be a number > 0 (m), got {radius!r}")
    return float(radius)


def _check_size(img, cam, src):
    if img.shape[:2] != (int(cam.height), int(cam.width)):
        raise _Fail(f"{src}: the image is {img.shape[1]}x{img.shape[0]} px but the calibration is "
                    f"{cam.width}x{cam.height}")


def _options(marks, polarity, kind=None):
    if polarity not in ("bright", "dark"):
        raise _Fail(f"--polarity must be 'bright' or 'dark', got {polarity!r}")
    if isinstance(marks, bool) or not isinstance(marks, int) or not 0 <= marks <= 16:
        raise _Fail(f"--marks must be an integer in [0, 16], got {marks!r}")
    if kind not in (None, "cc", "special"):
        raise _Fail(f"kind must be 'cc' or 'special', got {kind!r}")
    on = (True, False) if kind == "cc" else None                  # the CC target's P3 is off the surface
    return MeasureOptions(marks=marks, polarity=polarity, mark_on_surface=on)


def _finite_or_null(obj):
    """``obj`` with every NaN / infinite float replaced by None (valid JSON: null, never NaN)."""
    if isinstance(obj, dict):
        return {k: _finite_or_null(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_or_null(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def measure_command(image_path, camera_path, radius, marks=0, polarity="bright", as_json=False, kind=None):
    """Measure ``s = O/R`` (and the marks) in one image file and print it.

    Parameters
    ----------
    image_path : str or path-like
        Image file (8/16-bit grey, colour or with alpha).
    camera_path : str or path-like
        Calibration (see :func:`spherevs.imaging.calibration_io.load_camera`).
    radius : float
        Ball radius, m (gives ``O = radius * s``).
    marks : int
        Number of marks expected (fewer found: ``lost`` / ``mark_missing``).
    polarity : {"bright", "dark"}
        The ball is brighter (default) or darker than its surroundings.
    as_json : bool
        Print exactly ``{"status": "ok"|"lost", "reason": str|null, "s": [sx, sy, sz], "O": [x, y, z],
        "marks": [{"pixel": [u, v], "direction": [x, y, z]}, ...]}`` (``s`` and ``O`` are null when the
        ball was not measured; marks in the target's order, ``direction`` the unit ray).
    kind : {None, "cc", "special"}
        Optional target kind: ``"cc"`` treats mark 2 (P3) as a bead off the surface (see
        :class:`spherevs.imaging.measure.MeasureOptions`); otherwise every mark is a disc on the surface.

    Returns
    -------
    int
        0 when a result (ok or lost) was printed, 2 on bad input (message on stderr).
    """
    try:
        R = _radius(radius)
        opt = _options(marks, polarity, kind)
        cam = _camera(camera_path)
        try:
            img = read_image(image_path)
        except ValueError as exc:
            raise _Fail(str(exc)) from None
        _check_size(img, cam, image_path)
        try:
            res = measure(img, cam, R, opt)
        except ValueError as exc:
            raise _Fail(f"{image_path}: {exc}") from None
    except _Fail as exc:
        return _fail(exc)
    if as_json:
        print(json.dumps(_finite_or_null(res.to_dict()), allow_nan=False))
        return 0
    print(f"status: {res.status}" + (f" ({res.reason}: {res.message})" if res.reason else ""))
    if res.s is not None:
        print("s = [{:.9g}, {:.9g}, {:.9g}]".format(*res.s))
        print("O = [{:.9g}, {:.9g}, {:.9g}] m".format(*res.O))
    for i, m in enumerate(res.marks):
        print("mark {}: pixel ({:.3f}, {:.3f})  direction ({:.9g}, {:.9g}, {:.9g})".format(i + 1, *m.pixel,
                                                                                           *m.direction))
    return 0


# --------------------------------------------------------------------------------------------------
def load_goal(goal_path, camera, radius, marks, polarity="bright"):
    """Desired features from a goal TOML file.

    The file gives the goal in one of three ways (relative paths are relative to the goal file)::

        s = [0.0, 0.0, 15.0]         # the desired s* = O*/R directly ...
        # mark_directions = [[x, y, z], [x, y, z]]   # ... and, with marks, the desired unit rays
        image = "goal.png"           # ... or a goal image, measured like the video frames
        cMo = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.3], [0, 0, 0, 1]]   # ... or the goal pose
        # marks_target = [[0, 0, -0.02], [0.01, 0, -0.02]]  # with cMo and marks: marks in the target frame

        kind = "cc"                  # with marks: "cc" (P1, tangent point P3) or "special" (P1, P2)

        [control]                    # optional
        gain = 0.5                   # lambda
        radius_estimate = 0.02       # R^, m (default: --radius)

    Without marks the feature set is ``s``; with marks it is ``sn = (s, theta u)`` (eqs 27-28, 40).

    Returns
    -------
    dict
        ``feature_set``, ``f_star``, ``ref`` (``c*Ro`` for ``sn``), ``gain``, ``radius_estimate``, ``kind``.
    """
    p = pathlib.Path(goal_path)
    cfg = _goal_table(p)
    ways = [k for k in ("s", "image", "cMo") if k in cfg]
    if len(ways) != 1:
        raise _Fail(f"{p}: give exactly one of s, image or cMo (got {ways or 'none'})")
    ctl = cfg.get("control", {})
    gain = ctl.get("gain", 0.5)
    R_hat = ctl.get("radius_estimate", radius)
    for name, v in (("control.gain", gain), ("control.radius_estimate", R_hat)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise _Fail(f"{p}: {name} must be a number > 0, got {_short(v)}")
    kind = cfg.get("kind")
    if marks:
        if marks != 2:
            raise _Fail("--marks: the six-DOF features use exactly 2 marks")
        if kind not in ("cc", "special"):
            raise _Fail(f"{p}: with marks, kind must be 'cc' or 'special', got {kind!r}")
        fs = get_feature_set("sn", kind)
    else:
        fs = get_feature_set("s")
    mdirs = None
    way = ways[0]
    if way == "s":
        s_star = _vec(cfg["s"], 3, p, "s")
        if marks:
            mdirs = _mat(cfg.get("mark_directions"), (2, 3), p, "mark_directions")
            nrm = np.linalg.norm(mdirs, axis=1, keepdims=True)
            if not np.all(nrm > 0) or not np.all(np.isfinite(nrm)):
                raise _Fail(f"{p}: mark_directions must be two non-zero finite 3-vectors")
            mdirs = mdirs / nrm
    elif way == "image":
        if not isinstance(cfg["image"], str) or not cfg["image"]:
            raise _Fail(f"{p}: image must be a file name (a string), got {_short(cfg['image'])}")
        ip = pathlib.Path(cfg["image"])
        ip = ip if ip.is_absolute() else p.parent / ip
        try:
            img = read_image(ip)
        except ValueError as exc:
            raise _Fail(f"{p}: goal image: {exc}") from None
        _check_size(img, camera, ip)
        try:
            res = measure(img, camera, radius, _options(marks, polarity, kind if marks else None))
        except ValueError as exc:
            raise _Fail(f"{p}: goal image {ip}: {exc}") from None
        if not res.ok:
            raise _Fail(f"{p}: the goal image gives no measurement ({res.reason}: {res.message})")
        s_star = res.s
        if marks:
            mdirs = np.array([m.direction for m in res.marks])
    else:
        M = _mat(cfg["cMo"], (4, 4), p, "cMo")
        try:
            M = check_pose(M, "cMo")
        except ValueError as exc:
            raise _Fail(f"{p}: {exc}") from None
        s_star = M[:3, 3] / radius
        if marks:
            mt = _mat(cfg.get("marks_target"), (2, 3), p, "marks_target")
            P = (M[:3, :3] @ mt.T).T + M[:3, 3]
            mdirs = P / np.linalg.norm(P, axis=1, keepdims=True)
    if not float(s_star @ s_star) > 1:
        raise _Fail(f"{p}: the goal has |s*| <= 1 (the camera inside the ball)")
    ref = None
    if marks:
        if fs.marks_valid(s_star, mdirs) >= 0:
            raise _Fail(f"{p}: a goal mark does not project inside the ball's image (eq 32 has no root)")
        ref = fs.reference(s_star, None, mdirs)
        f_star = fs.value(s_star, None, mdirs, ref)
    else:
        f_star = fs.value(s_star)
    return {"feature_set": fs, "f_star": np.asarray(f_star, float), "ref": ref, "gain": float(gain),
            "radius_estimate": float(R_hat), "kind": kind if marks else None}


#: Keys of a goal file (``control`` is a table of ``gain`` and ``radius_estimate``).
GOAL_KEYS = ("s", "image", "cMo", "mark_directions", "marks_target", "kind", "control")


def _short(v, n=60):
    r = repr(v)
    return r if len(r) <= n else r[:n] + "..."


def _goal_table(p):
    """The goal file parsed (bounded read, nesting checked), its keys and their types validated."""
    if not p.exists():
        raise _Fail(f"{p}: no such goal file")
    try:
        cfg = fileio.read_toml(p, what="goal file")
    except fileio.FileError as exc:
        raise _Fail(str(exc)) from None
    unknown = sorted(set(cfg) - set(GOAL_KEYS))
    if unknown:
        raise _Fail(f"{p}: {unknown[0]}: unknown key (a goal file has {', '.join(GOAL_KEYS)})")
    ctl = cfg.get("control", {})
    if not isinstance(ctl, dict):
        raise _Fail(f"{p}: [control] must be a table, got {_short(ctl)}")
    bad = sorted(set(ctl) - {"gain", "radius_estimate"})
    if bad:
        raise _Fail(f"{p}: control.{bad[0]}: unknown key (a goal's [control] has gain, radius_estimate)")
    if "kind" in cfg and cfg["kind"] not in ("cc", "special"):
        raise _Fail(f"{p}: kind must be 'cc' or 'special', got {_short(cfg['kind'])}")
    for key in ("s", "cMo", "mark_directions", "marks_target"):
        if key in cfg and not isinstance(cfg[key], list):
            raise _Fail(f"{p}: {key} must be an array, got {_short(cfg[key])}")
    return cfg


def _vec(v, n, p, name):
    try:
        a = np.asarray(v, float).ravel()
    except (TypeError, ValueError):
        raise _Fail(f"{p}: {name} must be {n} numbers") from None
    if a.size != n or not np.all(np.isfinite(a)):
        raise _Fail(f"{p}: {name} must be {n} finite numbers")
    return a


def _mat(v, shape, p, name):
    if v is None:
        raise _Fail(f"{p}: {name} is missing")
    try:
        a = np.asarray(v, float)
    except (TypeError, ValueError):
        raise _Fail(f"{p}: {name} must be a {shape[0]}x{shape[1]} array") from None
    if a.shape != shape or not np.all(np.isfinite(a)):
        raise _Fail(f"{p}: {name} must be a finite {shape[0]}x{shape[1]} array")
    return a


def track_command(video_path, camera_path, radius, goal_path, out_csv, marks=0, polarity="bright"):
    """Measure every frame of a video (or a folder of images) and write s, e and the velocity
    command ``v = -lambda L^+ e`` (:func:`spherevs.control.control_law`, eq 19) to a CSV file.

    Parameters
    ----------
    video_path : str or path-like
        Any source of ``spherevs servo`` (:func:`spherevs.servo.open_source`, the one frame reader of
        both commands): a video file read with ``cv2.VideoCapture``, a folder of image files (sorted
        by name), a camera device index or a ROS 2 bag (its image topic, if it has only one).
    camera_path : str or path-like
        Calibration (see :func:`spherevs.imaging.calibration_io.load_camera`).
    radius : float
        Ball radius, m.
    goal_path : str or path-like
        Goal TOML (see :func:`load_goal`): ``s``, ``image`` or ``cMo``, and ``[control]``.
    out_csv : str or path-like
        Output: one row per frame, columns ``frame, name, status, reason``, the features
        ``f_<label>`` (``s_x, s_y, s_z`` for ``s``; plus ``thetau_x..z`` for ``sn``), the errors
        ``e_<label>`` and the twist ``v_x, v_y, v_z, w_x, w_y, w_z`` (m/s, rad/s, camera frame). A lost
        frame (or one whose marks give no valid rotation) has empty features and errors and a zero
        twist (the robot stops); its ``reason`` says why.
    marks : int
        0 (feature set ``s``) or 2 (feature set ``sn``; the goal then needs ``kind``).
    polarity : {"bright", "dark"}

    Returns
    -------
    int
        0 when the CSV was written, 2 on bad input (message on stderr).
    """
    try:
        R = _radius(radius)
        _options(marks, polarity)
        cam = _camera(camera_path)
        goal = load_goal(goal_path, cam, R, marks, polarity)
        _options(marks, polarity, goal["kind"])
        sv = _servo(cam, R, goal, marks, polarity)
        frames = _source(video_path, sv.default_period)
        out = pathlib.Path(out_csv)
        n = lost = 0
        try:
            with fileio.atomic_path(out) as tmp:       # a failure leaves the previous file or none
                n, lost = _track_rows(tmp, frames, cam, sv, video_path)
        except fileio.FileError as exc:
            raise _Fail(str(exc)) from None
        finally:
            frames.close()
    except _Fail as exc:
        return _fail(exc)
    print(f"wrote {n} frames to {out} ({lost} lost)")
    return 0


def _servo(cam, R, goal, marks, polarity):
    from ..servo import Servo, ServoError
    try:
        return Servo.for_goal(cam, R, goal, marks, polarity)
    except ServoError as exc:
        raise _Fail(str(exc)) from None


def _source(video_path, period):
    """The frames of ``video_path`` (:func:`spherevs.servo.open_source`); a source that cannot be
    opened is a ``_Fail`` naming it."""
    from ..servo import ServoError, open_source
    try:
        return open_source(video_path, period=period)
    except ServoError as exc:
        raise _Fail(str(exc)) from None


def _track_rows(tmp, frames, cam, sv, video_path):
    """Step the :class:`spherevs.Servo` ``sv`` on each frame (the source's stamps), write its row to
    ``tmp``; ``(frames, lost frames)``."""
    from ..servo import ServoError
    n = lost = 0
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(sv.columns())
        it = iter(frames)
        while True:
            try:
                fr = next(it)
            except StopIteration:
                break
            except (ServoError, ValueError, _Fail) as exc:          # a frame that cannot be read
                raise _Fail(str(exc).splitlines()[0] if str(exc) else type(exc).__name__) from None
            _check_size(fr.image, cam, f"{video_path} frame {fr.name}")
            try:
                cmd = sv.step(fr.image, fr.stamp)
            except (ServoError, ValueError) as exc:
                raise _Fail(f"{video_path} frame {fr.name}: {exc}") from None
            lost += not cmd.ok
            w.writerow(cmd.row(fr.index, fr.name))
            n += 1
    if n == 0:
        raise _Fail(f"{video_path}: no frames")
    return n, lost
