"""Camera calibrations from files: spherevs TOML, OpenCV ``cv2.FileStorage`` YAML/XML, Kalibr camchain
YAML and ViSP camera XML.

:func:`load_camera` detects the format from the file's extension and content:

* ``.toml`` -- a spherevs camera: the ``[camera]`` table of a scenario file (or a file whose top level is
  that table), read by :func:`spherevs.cameras.camera_from_config`.
* OpenCV ``cv2.FileStorage`` YAML (``%YAML:1.0`` header) or XML (``<opencv_storage>`` root): a camera
  matrix ``K`` (alias ``camera_matrix``, ``cameraMatrix``), distortion ``D`` (alias
  ``distortion_coefficients``, ``dist_coeffs``, ``distCoeffs``), for ``cv2.omnidir`` also ``xi``, and
  the image size ``image_width`` / ``image_height`` (alias ``width`` / ``height``). The model is given by
  a string ``model`` (or ``camera_model``): ``omnidir`` | ``fisheye`` | ``pinhole``; without it, ``xi``
  means ``omnidir`` and a ``D`` of 5, 8, 12 or 14 coefficients means ``pinhole``; 4 coefficients are
  ambiguous (``cv2.fisheye`` or pinhole) and need ``model`` (or the ``model`` argument).

  - ``omnidir`` (Mei's unified model, as ``cv2.omnidir``): :class:`UnifiedCamera` with ``xi``,
    ``phi = 1 + xi`` and ``px = fx`` (only ``px (phi - xi) = fx`` matters, eq 20), ``D = (k1, k2, p1, p2)``;
  - ``fisheye`` (``cv2.fisheye``): :class:`FisheyeCamera` with ``D = (k1, k2, k3, k4)``;
  - ``pinhole``: :class:`PerspectiveCamera` with ``D = (k1, k2, p1, p2[, k3])``; rational or thin-prism
    terms (``k4..k6``, ``s1..s4``, ``tau``) must be 0.
* Kalibr camchain YAML (``cam0: {camera_model, intrinsics, distortion_model, distortion_coeffs,
  resolution}``): ``pinhole`` + ``none`` / ``radtan`` -> :class:`PerspectiveCamera`; ``pinhole`` +
  ``equidistant`` -> :class:`FisheyeCamera` (Kalibr's equidistant model is ``cv2.fisheye``'s);
  ``omni`` (intrinsics ``[xi, fu, fv, pu, pv]``) + ``none`` / ``radtan`` -> :class:`UnifiedCamera`. Other
  combinations (``omni`` + ``equidistant``, ``ds``, ``eucm``, ``fov``) raise :class:`CalibrationError`.
* ViSP camera XML (``<root><camera><model><type>perspectiveProjWithoutDistortion``, ``px``, ``py``,
  ``u0``, ``v0``, with ``image_width`` / ``image_height``): :class:`PerspectiveCamera`. ViSP's
  ``perspectiveProjWithDistortion`` (``kud``, ``kdu``) is a different distortion model and is accepted
  only when both are 0.

A skewed camera matrix (``K[0, 1] != 0``) cannot be represented and raises :class:`CalibrationError`.
"""
from __future__ import annotations

import math
import pathlib
import tomllib
import xml.etree.ElementTree as ET

import cv2
import numpy as np

from ..cameras import CameraError, FisheyeCamera, PerspectiveCamera, UnifiedCamera, camera_from_config

__all__ = ["CalibrationError", "load_camera", "camera_from_opencv", "FORMATS"]

FORMATS = ("toml", "opencv", "kalibr", "visp")


class CalibrationError(ValueError):
    """A calibration file that cannot be read or represented (the message names the file and field)."""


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
    PerspectiveCamera, UnifiedCamera or FisheyeCamera

    Raises
    ------
    CalibrationError
        Unreadable or malformed file, unknown format, missing field, or a model / distortion
        combination that spherevs cannot represent.
    """
    p = pathlib.Path(path)
    if not p.is_file():
        raise CalibrationError(f"{p}: no such calibration file")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise CalibrationError(f"{p}: cannot read: {exc.strerror}") from None
    head = data[:2048].lstrip()
    size = (width, height)
    for name, v in zip(("width", "height"), size):
        if v is not None and (not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v <= 0):
            raise CalibrationError(f"{p}: {name} must be a positive integer, got {v!r}")
    try:
        if p.suffix.lower() == ".toml":
            cam = _from_toml(p, data, size)
        elif head.startswith(b"%YAML"):
            cam = _from_filestorage(p, model, size)
        elif head.startswith(b"<"):
            cam = _from_xml(p, data, model, size)
        elif p.suffix.lower() in (".yaml", ".yml"):
            cam = _from_kalibr(p, camera, size)
        else:
            raise CalibrationError(f"{p}: unknown calibration format (expected a spherevs .toml, an OpenCV "
                                   "FileStorage YAML/XML, a Kalibr camchain YAML or a ViSP camera XML)")
        return cam.validate()
    except CameraError as exc:
        raise CalibrationError(f"{p}: {exc}") from None


# --------------------------------------------------------------------------------------------------
def _from_toml(p, data, size):
    try:
        cfg = tomllib.loads(data.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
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
            v = float(v.ravel()[0]) if v.size else None
        if v is None:
            v = given
        elif given is not None and float(v) != given:
            raise CalibrationError(f"{p}: the file says image {name} {float(v):g}, not {given}")
        if v is None and default is not None:
            v = default[k]
        if v is None:
            raise CalibrationError(f"{p}: the image size (image_width, image_height) is missing; pass width and "
                                   "height")
        try:
            fv = float(v)
        except (TypeError, ValueError):
            raise CalibrationError(f"{p}: image {name} must be a number, got {v!r}") from None
        if not (math.isfinite(fv) and fv.is_integer() and fv > 0):
            raise CalibrationError(f"{p}: bad image {name} {v!r}")
        out.append(int(fv))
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
    except (TypeError, ValueError):
        raise CalibrationError(f"{source}: K must be a 3x3 matrix") from None
    if not np.all(np.isfinite(K)):
        raise CalibrationError(f"{source}: K is not finite")
    if abs(K[0, 1]) > 1e-9 * abs(K[0, 0]):
        raise CalibrationError(f"{source}: K has a skew K[0,1] = {K[0, 1]:g}; skewed pixels are not "
                               "representable")
    if np.any(np.abs(K[2] - (0, 0, 1)) > 1e-9) or abs(K[1, 0]) > 1e-12:
        raise CalibrationError(f"{source}: K is not of the form [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]")
    D = np.zeros(0) if D is None else np.asarray(D, float).ravel()
    if not np.all(np.isfinite(D)):
        raise CalibrationError(f"{source}: D is not finite")
    if model is None:
        if xi is not None:
            model = "omnidir"
        elif D.size in (0, 5, 8, 12, 14):
            model = "pinhole"
        else:
            raise CalibrationError(f"{source}: D has {D.size} coefficients: say model: fisheye or pinhole")
    model = str(model).lower()
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    w, h = _size(source, width, height, size)
    if model in ("omnidir", "omni", "mei", "unified"):
        if xi is None:
            raise CalibrationError(f"{source}: an omnidir calibration needs xi")
        xi = float(xi)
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
        if np.any(k[5:] != 0):
            raise CalibrationError(f"{source}: pinhole distortion terms beyond k1, k2, p1, p2, k3 (rational "
                                   "k4..k6, thin prism s1..s4, tilt) are not representable")
        return PerspectiveCamera(float(fx), float(fy), float(cx), float(cy), w, h, k1=float(k[0]),
                                 k2=float(k[1]), p1=float(k[2]), p2=float(k[3]), k3=float(k[4]))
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
        return np.array([node.at(i).real() for i in range(node.size())])
    m = node.mat()
    return None if m is None else np.asarray(m, float)


def _from_filestorage(p, model, size):
    try:
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
        opened = fs.isOpened()
    except cv2.error as exc:
        raise CalibrationError(f"{p}: OpenCV cannot parse it: {str(exc).splitlines()[-1][:160]}") from None
    if not opened:
        raise CalibrationError(f"{p}: OpenCV cannot open it")
    try:
        K = _fs_value(_fs_node(fs, _K_NAMES))
        D = _fs_value(_fs_node(fs, _D_NAMES))
        xi = _fs_value(_fs_node(fs, ("xi", "Xi")))
        w = _fs_value(_fs_node(fs, _W_NAMES))
        h = _fs_value(_fs_node(fs, _H_NAMES))
        if model is None:
            model = _fs_value(_fs_node(fs, ("model", "camera_model", "cameraModel")))
        if xi is None and _fs_node(fs, ("cam0",)) is not None:
            fs.release()
            return _from_kalibr(p, "cam0", size)
    except cv2.error as exc:
        raise CalibrationError(f"{p}: malformed OpenCV file: {str(exc).splitlines()[-1][:160]}") from None
    finally:
        fs.release()
    if K is None or np.size(K) != 9:
        raise CalibrationError(f"{p}: no 3x3 camera matrix K (or camera_matrix)")
    if xi is not None:
        xi = float(np.ravel(xi)[0])
    if isinstance(model, np.ndarray):
        model = None
    return camera_from_opencv(K, D, xi, model, w, h, source=str(p), size=size)


def _from_xml(p, data, model, size):
    try:
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        raise CalibrationError(f"{p}: malformed XML: {exc}") from None
    if root.tag == "opencv_storage":
        return _from_filestorage(p, model, size)
    cams = root.findall("camera") if root.tag != "camera" else [root]
    if not cams:
        raise CalibrationError(f"{p}: unknown XML calibration (expected <opencv_storage> or ViSP's <root><camera>)")
    c = cams[0]

    def num(el, tag, required=True):
        e = el.find(tag)
        if e is None or e.text is None:
            if required:
                raise CalibrationError(f"{p}: ViSP camera: missing <{tag}>")
            return None
        try:
            return float(e.text.strip())
        except ValueError:
            raise CalibrationError(f"{p}: ViSP camera: <{tag}> is not a number: {e.text.strip()!r}") from None
    models = c.findall("model")
    if not models:
        raise CalibrationError(f"{p}: ViSP camera: missing <model>")
    chosen = None
    for m in models:
        t = (m.findtext("type") or "").strip()
        if t == "perspectiveProjWithoutDistortion":
            chosen = m
            break
    if chosen is None:
        m = models[0]
        t = (m.findtext("type") or "").strip()
        if t == "perspectiveProjWithDistortion":
            kud, kdu = num(m, "kud", False) or 0.0, num(m, "kdu", False) or 0.0
            if kud or kdu:
                raise CalibrationError(f"{p}: ViSP perspectiveProjWithDistortion (kud = {kud:g}, kdu = {kdu:g}) "
                                       "is not representable (ViSP's distortion model differs from OpenCV's)")
            chosen = m
        else:
            raise CalibrationError(f"{p}: ViSP camera model {t!r} is not supported "
                                   "(expected perspectiveProjWithoutDistortion)")
    w, h = num(c, "image_width", False), num(c, "image_height", False)
    wh = _size(p, w, h, size)
    return PerspectiveCamera(num(chosen, "px"), num(chosen, "py"), num(chosen, "u0"), num(chosen, "v0"), *wh)


def _kalibr_dict(p, camera):
    try:
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_FORMAT_YAML)
        ok = fs.isOpened()
    except cv2.error:
        ok, fs = False, None
    if ok:
        try:
            node = fs.getNode(camera)
            if node.empty():
                raise CalibrationError(f"{p}: no camera {camera!r} in the Kalibr camchain")
            out = {}
            for key in ("camera_model", "distortion_model"):
                n = node.getNode(key)
                out[key] = None if n.empty() else n.string()
            for key in ("intrinsics", "distortion_coeffs", "resolution"):
                n = node.getNode(key)
                out[key] = None if n.empty() else _fs_value(n)
            return out
        except cv2.error as exc:
            raise CalibrationError(f"{p}: malformed Kalibr YAML: {str(exc).splitlines()[-1][:160]}") from None
        finally:
            fs.release()
    try:
        import yaml
    except ImportError:
        raise CalibrationError(f"{p}: cannot parse this YAML (OpenCV failed and PyYAML is not installed)") from None
    try:
        doc = yaml.safe_load(p.read_text())
    except Exception as exc:                                       # noqa: BLE001 - any parser error
        raise CalibrationError(f"{p}: malformed YAML: {exc}") from None
    if not isinstance(doc, dict) or camera not in doc or not isinstance(doc[camera], dict):
        raise CalibrationError(f"{p}: no camera {camera!r} in the Kalibr camchain")
    return doc[camera]


def _from_kalibr(p, camera, size=(None, None)):
    d = _kalibr_dict(p, camera)
    cm = (d.get("camera_model") or "").strip()
    dm = (d.get("distortion_model") or "none").strip()
    intr = d.get("intrinsics")
    res = d.get("resolution")
    coeffs = d.get("distortion_coeffs")
    if intr is None or res is None or cm == "":
        raise CalibrationError(f"{p}: {camera}: a Kalibr camera needs camera_model, intrinsics and resolution")
    intr = np.asarray(intr, float).ravel()
    res = np.asarray(res, float).ravel()
    if res.size != 2:
        raise CalibrationError(f"{p}: {camera}.resolution must be [width, height]")
    coeffs = np.zeros(0) if coeffs is None else np.asarray(coeffs, float).ravel()
    w, h = res
    combo = f"{cm} + {dm}"
    if cm == "pinhole":
        if intr.size != 4:
            raise CalibrationError(f"{p}: {camera}: pinhole intrinsics are [fu, fv, pu, pv]")
        fu, fv, pu, pv = intr
        K = [[fu, 0, pu], [0, fv, pv], [0, 0, 1]]
        if dm in ("none", ""):
            return camera_from_opencv(K, None, None, "pinhole", w, h, str(p), size)
        if dm == "radtan":
            return camera_from_opencv(K, _n(coeffs, 4, p, combo), None, "pinhole", w, h, str(p), size)
        if dm == "equidistant":
            return camera_from_opencv(K, _n(coeffs, 4, p, combo), None, "fisheye", w, h, str(p), size)
    elif cm == "omni":
        if intr.size != 5:
            raise CalibrationError(f"{p}: {camera}: omni intrinsics are [xi, fu, fv, pu, pv]")
        xi, fu, fv, pu, pv = intr
        K = [[fu, 0, pu], [0, fv, pv], [0, 0, 1]]
        if dm in ("none", ""):
            return camera_from_opencv(K, None, xi, "omnidir", w, h, str(p), size)
        if dm == "radtan":
            return camera_from_opencv(K, _n(coeffs, 4, p, combo), xi, "omnidir", w, h, str(p), size)
    raise CalibrationError(f"{p}: {camera}: Kalibr model {combo!r} is not representable (supported: pinhole + "
                           "none/radtan/equidistant, omni + none/radtan)")


def _n(c, n, p, combo):
    if c.size != n:
        raise CalibrationError(f"{p}: {combo} needs {n} distortion_coeffs, got {c.size}")
    return c

