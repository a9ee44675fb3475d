"""Camera calibrations from files: spherevs TOML, OpenCV ``cv2.FileStorage`` YAML/XML, Kalibr camchain
YAML, ROS ``CameraInfo`` YAML and ViSP camera XML.

:func:`load_camera` reads the file through :func:`spherevs.fileio.read_bytes` (a regular file of at
most :data:`MAX_CALIBRATION_BYTES`), requires UTF-8 text and detects the format from the extension
and the content:

* ``.toml`` -- a spherevs camera: the ``[camera]`` table of a scenario file (or a file whose top level is
  that table), read by :func:`spherevs.cameras.camera_from_config` (every model, ``double_sphere`` and
  ``eucm`` included).
* OpenCV ``cv2.FileStorage`` YAML (``%YAML:1.0`` header, or ``%YAML 1.2`` with ``!!opencv-matrix``
  nodes) or XML (``<opencv_storage>`` root), parsed from memory: a camera matrix ``K`` (alias
  ``camera_matrix``, ``cameraMatrix``), distortion ``D`` (alias ``distortion_coefficients``,
  ``dist_coeffs``, ``distCoeffs``), for ``cv2.omnidir`` also ``xi``, and the image size
  ``image_width`` / ``image_height`` (alias ``width`` / ``height``). The model is given by a string
  ``model`` (or ``camera_model``): ``omnidir`` | ``fisheye`` | ``pinhole``; without it, ``xi`` means
  ``omnidir`` and a ``D`` of 5, 8, 12 or 14 coefficients means ``pinhole``; 4 coefficients are
  ambiguous (``cv2.fisheye`` or pinhole) and need ``model`` (or the ``model`` argument).

  - ``omnidir`` (Mei's unified model, as ``cv2.omnidir``): :class:`UnifiedCamera` with ``xi``,
    ``phi = 1 + xi`` and ``px = fx`` (only ``px (phi - xi) = fx`` matters, eq 20), ``D = (k1, k2, p1, p2)``;
  - ``fisheye`` (``cv2.fisheye``): :class:`FisheyeCamera` with ``D = (k1, k2, k3, k4)``;
  - ``pinhole``: :class:`PerspectiveCamera` with ``D = (k1, k2, p1, p2[, k3[, k4, k5, k6]])`` (OpenCV's
    rational model is represented exactly); thin-prism and tilt terms (``s1..s4``, ``tau``) must be 0.
* Kalibr camchain YAML (``cam0: {camera_model, intrinsics, distortion_model, distortion_coeffs,
  resolution}``): ``pinhole`` + ``none`` / ``radtan`` -> :class:`PerspectiveCamera`; ``pinhole`` +
  ``equidistant`` (``equi``) -> :class:`FisheyeCamera` (Kalibr's equidistant model is ``cv2.fisheye``'s);
  ``omni`` (intrinsics ``[xi, fu, fv, pu, pv]``) + ``none`` / ``radtan`` -> :class:`UnifiedCamera`;
  ``ds`` (``[xi, alpha, fu, fv, pu, pv]``) + ``none`` -> :class:`DoubleSphereCamera`; ``eucm``
  (``[alpha, beta, fu, fv, pu, pv]``) + ``none`` -> :class:`EUCMCamera`. Other combinations (``omni`` +
  ``equidistant``, ``ds`` / ``eucm`` with a distortion, ``fov``) raise :class:`CalibrationError`.
* ROS ``CameraInfo`` YAML (``camera_info_manager``'s format: ``image_width``, ``image_height``,
  ``camera_matrix {rows, cols, data}``, ``distortion_model``, ``distortion_coefficients``,
  ``rectification_matrix``, ``projection_matrix``): ``plumb_bob`` (``k1, k2, p1, p2, k3``) and
  ``rational_polynomial`` (``k1, k2, p1, p2, k3, k4, k5, k6``, exactly) ->
  :class:`PerspectiveCamera`; ``equidistant`` (``k1..k4``) -> :class:`FisheyeCamera`. The camera is the
  model of the *raw* image (``K``, ``D``); the rectification and projection matrices, which describe the
  rectified image, are checked (3x3 / 3x4, finite) but not used.
* ViSP camera XML (``<root><camera><model><type>``, ``px``, ``py``, ``u0``, ``v0``, with
  ``image_width`` / ``image_height``): ``perspectiveProjWithoutDistortion`` -> :class:`PerspectiveCamera`;
  ``ProjWithKannalaBrandtDistortion`` (``k1..k5``; ViSP's projection uses ``k1..k4`` as
  ``cv2.fisheye``, ``k5`` must be 0) -> :class:`FisheyeCamera`. ViSP's ``perspectiveProjWithDistortion``
  (``kud``, ``kdu``) is a different distortion model and is accepted only when both are 0.

A skewed camera matrix (``K[0, 1] != 0``) cannot be represented and raises :class:`CalibrationError`.
Every failure -- unreadable, binary, empty or malformed file, missing or non-numeric field, NaN,
infinite or out-of-range value, a lens whose projection overflows or folds within its field -- is one
:class:`CalibrationError` line naming the file and the field.
"""
from __future__ import annotations

import math
import os
import pathlib
import re
import tomllib
import xml.etree.ElementTree as ET

import cv2
import numpy as np

from ..cameras import (CameraError, DoubleSphereCamera, EUCMCamera, FisheyeCamera, PerspectiveCamera,
                       UnifiedCamera, camera_from_config)
from ..fileio import FileError, read_bytes

__all__ = ["CalibrationError", "load_camera", "camera_from_opencv", "FORMATS", "MAX_CALIBRATION_BYTES"]

FORMATS = ("toml", "opencv", "kalibr", "camera_info", "visp")
#: largest calibration file read, bytes (a calibration is a few kB)
MAX_CALIBRATION_BYTES = 1 << 20
#: largest magnitude accepted for any number of a calibration
_MAX_VALUE = 1e12


class CalibrationError(ValueError):
    """A calibration file that cannot be read or represented (the message names the file and field)."""


def _one_line(msg, limit=300):
    """``msg`` on one line (parser messages span several), at most ``limit`` characters."""
    text = "; ".join(x.strip() for x in str(msg).splitlines() if x.strip())
    return text if len(text) <= limit else text[:limit - 3] + "..."


def load_camera(path, model=None, width=None, height=None, camera="cam0"):
    """Camera from a calibration file (see the module docstring for the formats).

    Parameters
    ----------
    path : str or path-like
    model : {"omnidir", "fisheye", "pinhole"}, optional
        Model of an OpenCV FileStorage file that does not say it (overrides the file's ``model``).
    width, height : int, optional
        Image size (px) when the file does not give it; a size in the file must agree.
    camera : str
        Camera of a Kalibr camchain (``cam0``, ``cam1``, ...).

    Returns
    -------
    PerspectiveCamera, UnifiedCamera, FisheyeCamera, DoubleSphereCamera or EUCMCamera

    Raises
    ------
    CalibrationError
        Unreadable or malformed file, unknown format, missing or bad field, or a model / distortion
        combination that spherevs cannot represent; the message is one line naming the file.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise CalibrationError(f"calibration: the path must be a file name, got {_short(path)}")
    p = pathlib.Path(path)
    try:
        return _load(p, model, width, height, camera)
    except CalibrationError as exc:
        raise CalibrationError(_one_line(exc)) from None
    except (CameraError, FileError) as exc:
        raise CalibrationError(_one_line(exc if str(exc).startswith(str(p)) else f"{p}: {exc}")) from None
    except (ValueError, TypeError, KeyError, IndexError, AttributeError, OverflowError, RecursionError,
            MemoryError, SystemError, cv2.error) as exc:               # a parser's own failure
        raise CalibrationError(_one_line(f"{p}: cannot parse the calibration ({type(exc).__name__}: {exc})")) \
            from None


def _load(p, model, width, height, camera):
    if not p.exists():
        raise CalibrationError(f"{p}: no such calibration file")
    data = read_bytes(p, MAX_CALIBRATION_BYTES, "calibration file")
    size = (width, height)
    for name, v in zip(("width", "height"), size):
        if v is not None and (not isinstance(v, (int, np.integer)) or isinstance(v, bool) or not 0 < v <= 1 << 16):
            raise CalibrationError(f"{p}: {name} must be a positive integer, got {v!r}")
    if model is not None and not isinstance(model, str):
        raise CalibrationError(f"{p}: model must be a string, got {model!r}")
    if not isinstance(camera, str):
        raise CalibrationError(f"{p}: camera must be a string such as 'cam0', got {camera!r}")
    if not data.strip():
        raise CalibrationError(f"{p}: empty calibration file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CalibrationError(f"{p}: not a text calibration file (not UTF-8 at byte {exc.start})") from None
    head = text[:2048].lstrip("\ufeff \t\r\n")
    suffix = p.suffix.lower()
    if suffix == ".toml":
        cam = _from_toml(p, text, size)
    elif "\x00" in text:
        raise CalibrationError(f"{p}: unknown calibration format (binary data: NUL bytes)")
    elif head.startswith("%YAML:") or (head.startswith("%YAML") and "!!opencv-" in text):
        cam = _from_filestorage(p, text, model, size)               # OpenCV 4 writes %YAML:1.0, 5 %YAML 1.2
    elif head.startswith("<"):
        cam = _from_xml(p, text, model, size)
    elif suffix in (".yaml", ".yml"):
        cam = _from_yaml(p, text, camera, size)
    else:
        raise CalibrationError(f"{p}: unknown calibration format (expected a spherevs .toml, an OpenCV "
                               "FileStorage YAML/XML, a Kalibr camchain or ROS camera_info .yaml, or a ViSP "
                               "camera XML)")
    return cam.validate()


# -- numbers from parsed files -------------------------------------------------------------------------
_FLOAT12 = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?")


def _num(p, field, v, lo=-_MAX_VALUE, hi=_MAX_VALUE):
    """A finite number in ``[lo, hi]`` (not a bool, not a string), else :class:`CalibrationError`."""
    if isinstance(v, np.ndarray) and v.size == 1:
        v = v.ravel()[0]
    if isinstance(v, str) and _FLOAT12.fullmatch(v.strip()):      # "1e-5": a float in YAML 1.2, a string
        v = float(v.strip())                                       # for PyYAML's YAML 1.1
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise CalibrationError(f"{p}: {field} must be a number, got {_short(v)}")
    try:
        f = float(v)
    except OverflowError:
        raise CalibrationError(f"{p}: {field} = {_short(v)} is out of range") from None
    if not math.isfinite(f):
        raise CalibrationError(f"{p}: {field} must be finite, got {f}")
    if not lo <= f <= hi:
        raise CalibrationError(f"{p}: {field} = {f:g} is outside [{lo:g}, {hi:g}]")
    return f


def _vec(p, field, v, sizes=None, max_len=16):
    """A flat list of numbers (``len in sizes`` when given) as a float array."""
    if isinstance(v, np.ndarray):
        v = v.ravel().tolist()
    if not isinstance(v, (list, tuple)):
        raise CalibrationError(f"{p}: {field} must be a list of numbers, got {_short(v)}")
    if len(v) > max_len:
        raise CalibrationError(f"{p}: {field} has {len(v)} values (at most {max_len})")
    out = np.array([_num(p, f"{field}[{i}]", x) for i, x in enumerate(v)], float)
    if sizes is not None and out.size not in sizes:
        want = " or ".join(str(n) for n in sizes)
        raise CalibrationError(f"{p}: {field} must have {want} values, got {out.size}")
    return out


def _int(p, field, v):
    f = _num(p, field, v, 1, 1 << 16)
    if not f.is_integer():
        raise CalibrationError(f"{p}: {field} must be a whole number of pixels, got {f:g}")
    return int(f)


def _short(v):
    r = repr(v)
    return r if len(r) <= 60 else r[:57] + "..."


# --------------------------------------------------------------------------------------------------
def _from_toml(p, text, size):
    if "\x00" in text:
        raise CalibrationError(f"{p}: not valid TOML: binary data (NUL bytes)")
    try:
        cfg = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, RecursionError) as exc:
        raise CalibrationError(f"{p}: not valid TOML: {exc}") from None
    table = cfg.get("camera", cfg)
    if not isinstance(table, dict) or not table:
        raise CalibrationError(f"{p}: no [camera] table")
    table = dict(table)
    if size[0] is not None or size[1] is not None or "width" in table or "height" in table:
        w, h = _size(p, table.get("width"), table.get("height"), size, default=(640, 480))
        table["width"], table["height"] = w, h
    return camera_from_config(table)


def _size(p, w, h, size=(None, None), default=None):
    """Image size from the file (``w``, ``h``) and from the caller (``size``), which must agree."""
    out = []
    for k, (name, v, given) in enumerate((("width", w, size[0]), ("height", h, size[1]))):
        if isinstance(v, np.ndarray):
            v = v.ravel()[0] if v.size else None
        if v is not None:
            v = _int(p, f"image {name}", v)
            if given is not None and v != given:
                raise CalibrationError(f"{p}: the file says image {name} {v}, not {given}")
        else:
            v = given
        if v is None and default is not None:
            v = default[k]
        if v is None:
            raise CalibrationError(f"{p}: the image size (image_width, image_height) is missing; pass width and "
                                   "height")
        out.append(int(v))
    return tuple(out)


def camera_from_opencv(K, D=None, xi=None, model=None, width=None, height=None, source="calibration",
                       size=(None, None)):
    """Camera from OpenCV intrinsics.

    Parameters
    ----------
    K : array_like (3, 3)
        Camera matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` (``s`` must be 0).
    D : array_like or None
        Distortion coefficients (see the module docstring for each model).
    xi : float or None
        ``cv2.omnidir``'s mirror parameter.
    model : {"omnidir", "fisheye", "pinhole"} or None
        Inferred when None (see the module docstring).
    width, height : int
        Image size, px.
    source : str
        Name used in error messages.
    size : tuple
        Image size asked by the caller, checked against ``width``, ``height``.
    """
    try:
        K = np.asarray(K, float).reshape(3, 3)
    except (TypeError, ValueError, OverflowError):
        raise CalibrationError(f"{source}: K must be a 3x3 matrix of numbers") from None
    if not np.all(np.isfinite(K)) or np.any(np.abs(K) > _MAX_VALUE):
        raise CalibrationError(f"{source}: K has a value that is not finite or beyond {_MAX_VALUE:g}")
    if abs(K[0, 1]) > 1e-9 * abs(K[0, 0]):
        raise CalibrationError(f"{source}: K has a skew K[0,1] = {K[0, 1]:g}; skewed pixels are not "
                               "representable")
    if np.any(np.abs(K[2] - (0, 0, 1)) > 1e-9) or abs(K[1, 0]) > 1e-12:
        raise CalibrationError(f"{source}: K is not of the form [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]")
    try:
        D = np.zeros(0) if D is None else np.asarray(D, float).ravel()
    except (TypeError, ValueError, OverflowError):
        raise CalibrationError(f"{source}: D must be a list of numbers") from None
    if not np.all(np.isfinite(D)) or np.any(np.abs(D) > _MAX_VALUE):
        raise CalibrationError(f"{source}: D has a value that is not finite or beyond {_MAX_VALUE:g}")
    if model is None:
        if xi is not None:
            model = "omnidir"
        elif D.size in (0, 5, 8, 12, 14):
            model = "pinhole"
        else:
            raise CalibrationError(f"{source}: D has {D.size} coefficients: say model: fisheye or pinhole")
    if not isinstance(model, str):
        raise CalibrationError(f"{source}: model must be a string, got {_short(model)}")
    model = model.lower()
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    w, h = _size(source, width, height, size)
    if model in ("omnidir", "omni", "mei", "unified"):
        if xi is None:
            raise CalibrationError(f"{source}: an omnidir calibration needs xi")
        xi = _num(source, "xi", xi)
        if not 0.0 <= xi <= 1.0:
            raise CalibrationError(f"{source}: xi = {xi:g} is outside [0, 1] (spherevs' unified model)")
        if D.size not in (0, 4):
            raise CalibrationError(f"{source}: cv2.omnidir's D has 4 coefficients (k1, k2, p1, p2), got {D.size}")
        k = np.zeros(4) if D.size == 0 else D
        return UnifiedCamera(float(fx), float(fy), float(cx), float(cy), w, h, xi=xi, phi=1.0 + xi,
                             k1=float(k[0]), k2=float(k[1]), p1=float(k[2]), p2=float(k[3]))
    if model in ("fisheye", "equidistant", "kannala-brandt", "kb"):
        if D.size not in (0, 4):
            raise CalibrationError(f"{source}: cv2.fisheye's D has 4 coefficients (k1..k4), got {D.size}")
        k = np.zeros(4) if D.size == 0 else D
        return FisheyeCamera(float(fx), float(fy), float(cx), float(cy), w, h, *map(float, k))
    if model in ("pinhole", "perspective"):
        if D.size not in (0, 4, 5, 8, 12, 14):
            raise CalibrationError(f"{source}: a pinhole D has 4, 5, 8, 12 or 14 coefficients, got {D.size}")
        k = np.zeros(14)
        k[:D.size] = D
        if np.any(k[8:] != 0):
            raise CalibrationError(f"{source}: pinhole distortion terms beyond k1, k2, p1, p2, k3, k4, k5, k6 (thin "
                                   "prism s1..s4, tilt tau_x, tau_y) are not representable")
        return PerspectiveCamera(float(fx), float(fy), float(cx), float(cy), w, h, k1=float(k[0]),
                                 k2=float(k[1]), p1=float(k[2]), p2=float(k[3]), k3=float(k[4]), k4=float(k[5]),
                                 k5=float(k[6]), k6=float(k[7]))
    raise CalibrationError(f"{source}: unknown model {model!r} (expected omnidir, fisheye or pinhole)")


_K_NAMES = ("K", "camera_matrix", "cameraMatrix", "CameraMatrix")
_D_NAMES = ("D", "distortion_coefficients", "dist_coeffs", "distCoeffs", "DistCoeffs")
_W_NAMES = ("image_width", "width", "imageWidth")
_H_NAMES = ("image_height", "height", "imageHeight")


def _fs_node(fs, names):
    for n in names:
        node = fs.getNode(n)
        if not node.empty():
            return node
    return None


def _fs_value(node):
    if node is None:
        return None
    if node.isString():
        return node.string()
    if node.isReal() or node.isInt():
        return node.real()
    if node.isSeq():
        if node.size() > 64:
            return None
        return np.array([node.at(i).real() for i in range(node.size())])
    if node.isMap():
        if node.getNode("data").empty():
            return None
        dims = [node.getNode(k) for k in ("rows", "cols")]
        if any(d.empty() or not (d.isInt() or d.isReal()) for d in dims):
            return None
        rows, cols = (d.real() for d in dims)
        if not (0 < rows <= 16 and 0 < cols <= 16):            # checked before OpenCV allocates it
            return None
    m = node.mat()
    return None if m is None else np.asarray(m, float)


def _from_filestorage(p, text, model, size):
    """OpenCV FileStorage YAML/XML, parsed from memory (OpenCV raises ``cv2.error`` or, from its Python
    binding, ``SystemError`` on malformed input: both are reported)."""
    fs = None
    try:
        fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
        if not fs.isOpened():
            raise CalibrationError(f"{p}: OpenCV cannot open it as a FileStorage file")
        K = _fs_value(_fs_node(fs, _K_NAMES))
        D = _fs_value(_fs_node(fs, _D_NAMES))
        xi = _fs_value(_fs_node(fs, ("xi", "Xi")))
        w = _fs_value(_fs_node(fs, _W_NAMES))
        h = _fs_value(_fs_node(fs, _H_NAMES))
        if model is None:
            model = _fs_value(_fs_node(fs, ("model", "camera_model", "cameraModel")))
    except (cv2.error, SystemError) as exc:
        raise CalibrationError(f"{p}: malformed OpenCV FileStorage file: {_one_line(exc, 160)}") from None
    finally:
        if fs is not None:
            fs.release()
    if K is None or isinstance(K, str) or np.size(K) != 9:
        raise CalibrationError(f"{p}: no 3x3 camera matrix K (or camera_matrix)")
    if isinstance(D, str):
        raise CalibrationError(f"{p}: D (distortion) must be numbers, got {_short(D)}")
    if xi is not None:
        xi = _num(p, "xi", np.ravel(xi)[0] if isinstance(xi, np.ndarray) and xi.size else xi)
    if model is not None and not isinstance(model, str):
        model = None
    for name, v in (("image_width", w), ("image_height", h)):
        if isinstance(v, str):
            raise CalibrationError(f"{p}: {name} must be a number, got {_short(v)}")
    return camera_from_opencv(K, D, xi, model, w, h, source=str(p), size=size)


_DTD = re.compile(r"<!\s*(DOCTYPE|ENTITY)", re.IGNORECASE)


def _from_xml(p, text, model, size):
    if _DTD.search(text):
        raise CalibrationError(f"{p}: XML with a DOCTYPE or ENTITY declaration is refused (a calibration needs none)")
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise CalibrationError(f"{p}: malformed XML: {exc}") from None
    if root.tag == "opencv_storage":
        return _from_filestorage(p, text, model, size)
    cams = root.findall("camera") if root.tag != "camera" else [root]
    if not cams:
        raise CalibrationError(f"{p}: unknown XML calibration (expected <opencv_storage> or ViSP's <root><camera>)")
    c = cams[0]

    def num(el, tag, required=True):
        e = el.find(tag)
        if e is None or e.text is None or not e.text.strip():
            if required:
                raise CalibrationError(f"{p}: ViSP camera: missing <{tag}>")
            return None
        try:
            v = float(e.text.strip())
        except ValueError:
            raise CalibrationError(f"{p}: ViSP camera: <{tag}> is not a number: {_short(e.text.strip())}") from None
        return _num(p, f"ViSP camera <{tag}>", v)
    models = c.findall("model")
    if not models:
        raise CalibrationError(f"{p}: ViSP camera: missing <model>")
    chosen, kind = None, None
    types = [(m.findtext("type") or "").strip() for m in models]
    for want in ("perspectiveProjWithoutDistortion", "ProjWithKannalaBrandtDistortion",
                 "perspectiveProjWithDistortion"):
        if want in types:
            chosen, kind = models[types.index(want)], want
            break
    if chosen is None:
        raise CalibrationError(f"{p}: ViSP camera model {types[0]!r} is not supported (expected "
                               "perspectiveProjWithoutDistortion or ProjWithKannalaBrandtDistortion)")
    w, h = num(c, "image_width", False), num(c, "image_height", False)
    wh = _size(p, w, h, size)
    px, py, u0, v0 = (num(chosen, t) for t in ("px", "py", "u0", "v0"))
    if kind == "perspectiveProjWithDistortion":
        kud, kdu = num(chosen, "kud", False) or 0.0, num(chosen, "kdu", False) or 0.0
        if kud or kdu:
            raise CalibrationError(f"{p}: ViSP perspectiveProjWithDistortion (kud = {kud:g}, kdu = {kdu:g}) "
                                   "is not representable (ViSP's distortion model differs from OpenCV's)")
    if kind == "ProjWithKannalaBrandtDistortion":
        k = [num(chosen, f"k{i}", False) or 0.0 for i in range(1, 6)]
        if k[4]:
            raise CalibrationError(f"{p}: ViSP Kannala-Brandt <k5> = {k[4]:g}: ViSP's projection uses k1..k4 "
                                   "only; a non-zero k5 is refused")
        return FisheyeCamera(px, py, u0, v0, *wh, *k[:4])
    return PerspectiveCamera(px, py, u0, v0, *wh)


# -- YAML: Kalibr camchains and ROS camera_info ----------------------------------------------------
#: deepest nesting of YAML flow collections or block indentation (columns) accepted
_MAX_NESTING = 64


def _too_deep(text):
    """True when ``text`` nests flow collections deeper than :data:`_MAX_NESTING` or indents a line by
    more than ``8 * _MAX_NESTING`` columns (the parser recurses per level: refused before parsing)."""
    depth = top = 0
    for ch in re.findall(r"[\[\]{}]", text):
        depth = depth + 1 if ch in "[{" else max(depth - 1, 0)
        top = max(top, depth)
        if top > _MAX_NESTING:
            return True
    return any(len(m) > 8 * _MAX_NESTING for m in re.findall(r"(?m)^[ \t]+", text))


def _yaml_doc(p, text):
    if _too_deep(text):
        raise CalibrationError(f"{p}: malformed YAML: nested deeper than {_MAX_NESTING} levels")
    try:
        import yaml
    except ImportError:
        raise CalibrationError(f"{p}: reading a Kalibr / camera_info YAML needs PyYAML (pip install pyyaml)") \
            from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise CalibrationError(f"{p}: malformed YAML: {_one_line(exc, 200)}") from None
    except RecursionError:
        raise CalibrationError(f"{p}: malformed YAML: nested too deeply") from None


_CAMERA_INFO_KEYS = {"image_width", "image_height", "camera_matrix", "distortion_model"}


def _from_yaml(p, text, camera, size):
    doc = _yaml_doc(p, text)
    if isinstance(doc, dict) and text.lstrip("\ufeff \t\r\n").startswith("%YAML") and any(k in doc for k in _K_NAMES):
        return _from_filestorage(p, text, None, size)                  # an OpenCV file without a matrix tag
    if isinstance(doc, dict) and _CAMERA_INFO_KEYS & set(k for k in doc if isinstance(k, str)):
        return _from_camera_info(p, doc, size)
    if not isinstance(doc, dict) or camera not in doc:
        raise CalibrationError(f"{p}: no camera {camera!r} in the Kalibr camchain (and not a ROS camera_info "
                               "YAML: no camera_matrix)")
    if not isinstance(doc[camera], dict):
        raise CalibrationError(f"{p}: {camera} must be a table of camera_model, intrinsics, ...")
    return _from_kalibr(p, camera, doc[camera], size)


def _ros_matrix(p, doc, key, rows, cols, required=True):
    m = doc.get(key)
    if m is None:
        if required:
            raise CalibrationError(f"{p}: {key}: missing")
        return None
    if not isinstance(m, dict) or "data" not in m:
        raise CalibrationError(f"{p}: {key} must be a table {{rows, cols, data}}")
    for k, want in (("rows", rows), ("cols", cols)):
        if k in m and (isinstance(m[k], bool) or m[k] != want):
            raise CalibrationError(f"{p}: {key}.{k} must be {want}, got {_short(m[k])}")
    return _vec(p, f"{key}.data", m["data"], (rows * cols,)).reshape(rows, cols)


def _from_camera_info(p, doc, size):
    w = doc.get("image_width")
    h = doc.get("image_height")
    K = _ros_matrix(p, doc, "camera_matrix", 3, 3)
    _ros_matrix(p, doc, "rectification_matrix", 3, 3, required=False)
    _ros_matrix(p, doc, "projection_matrix", 3, 4, required=False)
    dm = doc.get("distortion_model", "plumb_bob")
    if not isinstance(dm, str):
        raise CalibrationError(f"{p}: distortion_model must be a string, got {_short(dm)}")
    dc = doc.get("distortion_coefficients")
    if dc is None:
        D = np.zeros(0)
    elif isinstance(dc, dict) and "data" in dc:
        D = _vec(p, "distortion_coefficients.data", dc["data"] if dc["data"] is not None else [])
        cols = dc.get("cols")
        if cols is not None and D.size and (isinstance(cols, bool) or cols != D.size):
            raise CalibrationError(f"{p}: distortion_coefficients.cols = {_short(cols)} but data has "
                                   f"{D.size} values")
    else:
        raise CalibrationError(f"{p}: distortion_coefficients must be a table {{rows, cols, data}}")
    for name, v in (("image_width", w), ("image_height", h)):
        if v is not None:
            _int(p, name, v)
    src = str(p)
    if dm == "plumb_bob":
        if D.size not in (0, 4, 5):
            raise CalibrationError(f"{p}: plumb_bob distortion_coefficients are k1, k2, p1, p2, k3 (5 values), "
                                   f"got {D.size}")
        return camera_from_opencv(K, D, None, "pinhole", w, h, src, size)
    if dm == "rational_polynomial":
        if D.size not in (0, 5, 8):
            raise CalibrationError(f"{p}: rational_polynomial distortion_coefficients are k1, k2, p1, p2, k3, k4, "
                                   f"k5, k6 (8 values), got {D.size}")
        return camera_from_opencv(K, D, None, "pinhole", w, h, src, size)
    if dm in ("equidistant", "fisheye"):
        if D.size not in (0, 4):
            raise CalibrationError(f"{p}: equidistant distortion_coefficients are k1..k4 (4 values), got {D.size}")
        return camera_from_opencv(K, D, None, "fisheye", w, h, src, size)
    raise CalibrationError(f"{p}: distortion_model {dm!r} is not supported (expected plumb_bob, "
                           "rational_polynomial or equidistant)")


_KALIBR_SUPPORTED = "pinhole + none/radtan/equidistant, omni + none/radtan, ds + none, eucm + none"


def _from_kalibr(p, camera, d, size=(None, None)):
    cm, dm = d.get("camera_model"), d.get("distortion_model", "none")
    for key, v in (("camera_model", cm), ("distortion_model", dm)):
        if v is not None and not isinstance(v, str):
            raise CalibrationError(f"{p}: {camera}.{key} must be a string, got {_short(v)}")
    cm, dm = (cm or "").strip(), (dm or "none").strip()
    if d.get("intrinsics") is None or d.get("resolution") is None or cm == "":
        raise CalibrationError(f"{p}: {camera}: a Kalibr camera needs camera_model, intrinsics and resolution")
    intr = _vec(p, f"{camera}.intrinsics", d["intrinsics"])
    res = _vec(p, f"{camera}.resolution", d["resolution"], (2,))
    coeffs = d.get("distortion_coeffs")
    coeffs = np.zeros(0) if coeffs is None else _vec(p, f"{camera}.distortion_coeffs", coeffs)
    w, h = _int(p, f"{camera}.resolution[0]", res[0]), _int(p, f"{camera}.resolution[1]", res[1])
    combo = f"{cm} + {dm}"
    src = str(p)
    if dm == "equi":
        dm = "equidistant"
    if cm == "pinhole":
        if intr.size != 4:
            raise CalibrationError(f"{p}: {camera}.intrinsics: pinhole intrinsics are [fu, fv, pu, pv]")
        fu, fv, pu, pv = intr
        K = [[fu, 0, pu], [0, fv, pv], [0, 0, 1]]
        if dm in ("none", ""):
            return camera_from_opencv(K, None, None, "pinhole", w, h, src, size)
        if dm == "radtan":
            return camera_from_opencv(K, _n(coeffs, 4, p, combo), None, "pinhole", w, h, src, size)
        if dm == "equidistant":
            return camera_from_opencv(K, _n(coeffs, 4, p, combo), None, "fisheye", w, h, src, size)
    elif cm == "omni":
        if intr.size != 5:
            raise CalibrationError(f"{p}: {camera}.intrinsics: omni intrinsics are [xi, fu, fv, pu, pv]")
        xi, fu, fv, pu, pv = intr
        K = [[fu, 0, pu], [0, fv, pv], [0, 0, 1]]
        if dm in ("none", ""):
            return camera_from_opencv(K, None, xi, "omnidir", w, h, src, size)
        if dm == "radtan":
            return camera_from_opencv(K, _n(coeffs, 4, p, combo), xi, "omnidir", w, h, src, size)
    elif cm in ("ds", "eucm") and dm in ("none", ""):
        if intr.size != 6:
            names = "[xi, alpha, fu, fv, pu, pv]" if cm == "ds" else "[alpha, beta, fu, fv, pu, pv]"
            raise CalibrationError(f"{p}: {camera}.intrinsics: {cm} intrinsics are {names}")
        a, b, fu, fv, pu, pv = (float(x) for x in intr)
        wh = _size(p, w, h, size)
        if cm == "ds":
            return DoubleSphereCamera(fu, fv, pu, pv, *wh, xi=a, alpha=b)
        return EUCMCamera(fu, fv, pu, pv, *wh, alpha=a, beta=b)
    raise CalibrationError(f"{p}: {camera}: Kalibr model {combo!r} is not representable (supported: "
                           f"{_KALIBR_SUPPORTED})")


def _n(c, n, p, combo):
    if c.size != n:
        raise CalibrationError(f"{p}: {combo} needs {n} distortion_coeffs, got {c.size}")
    return c
