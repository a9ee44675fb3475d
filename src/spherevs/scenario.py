"""Scenario files (TOML): camera, target, control, calibration error, start and goal poses.

``load_scenario(path)`` / ``scenario_from_dict(d)`` validate at the boundary and raise
:class:`ScenarioError` with a message naming the bad field.
"""
from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from . import fileio
from .cameras import CameraError, ContourCamera, camera_from_config
from .control import AdaptiveGain
from .features import INTERACTION_MODES, get_feature_set
from .geometry import check_pose
from .measurement import (LOST_REASONS, MARK_REASONS, ROUTES, controller_measurement, image_marks,
                          image_sphere, visibility)
from .targets import target_from_config

__all__ = ["ControlConfig", "Scenario", "ScenarioError", "load_scenario", "scenario_from_dict",
           "require_analytic_image", "check_budgets", "run_memory", "MAX_TRACE_BYTES", "read_toml"]


class ScenarioError(ValueError):
    """Invalid scenario; the message names the field."""


@dataclass(frozen=True)
class ControlConfig:
    """The ``[control]`` table.

    Parameters
    ----------
    features : {"s", "sp", "ellipse", "sr"}
    gain : float
        lambda (used when no adaptive gain is given).
    radius_estimate : float
        R^, m.
    interaction : {"current", "desired", "mean"}
    period : float
        Control period T, s.
    iterations : int
        Number of control steps (unless ``stop_tolerance`` stops the run earlier).
    stop_tolerance : float or None
        Stop with status ``converged`` once ``|e| <= stop_tolerance``.
    stop_relative : float or None
        Stop with status ``converged`` once ``|e| <= stop_relative |e_0|``.
    max_linear_velocity, max_angular_velocity : float or None
        ViSP-style saturation, m/s and rad/s.
    adaptive_gain : AdaptiveGain or None
        From keys ``gain_zero``, ``gain_inf``, ``gain_slope``.
    h2 : {"paper", "lambda_min"}
    route : {"moments", "contour"}
        How ``s`` is computed from the image (the fisheye always uses the contour).
    divergence_factor : float
        A run whose ``|e|`` exceeds this multiple of ``|e_0|`` ends as ``diverged``.
    n_contour : int
        Contour points sampled for the contour route and the noisy measurement.
    law : {"classical", "qp"}
        The law (19), or the constrained QP law of ``spherevs.control_qp`` (visibility of the sphere
        and the marks, twist bounds, the arm's joint limits).
    margin_px, mark_margin_deg, qp_gamma : float
        QP law: image margin (px), angular margin of the marks below the limb (deg), and the
        fraction of the distance to a bound that one step may close.
    """

    features: str = "s"
    gain: float = 0.5
    radius_estimate: float = 0.02
    interaction: str = "current"
    period: float = 0.04
    iterations: int = 1500
    stop_tolerance: float | None = None
    stop_relative: float | None = None
    max_linear_velocity: float | None = None
    max_angular_velocity: float | None = None
    adaptive_gain: AdaptiveGain | None = None
    h2: str = "paper"
    route: str = "moments"
    divergence_factor: float = 1e3
    n_contour: int = 64
    law: str = "classical"
    margin_px: float = 10.0
    mark_margin_deg: float = 5.0
    qp_gamma: float = 1.0

    @property
    def gain_law(self):
        return self.adaptive_gain if self.adaptive_gain is not None else self.gain


@dataclass(frozen=True)
class Scenario:
    """A whole simulation set-up. ``camera_hat`` is the controller's (estimated) camera."""

    camera: object
    target: object
    control: ControlConfig
    start_cMo: np.ndarray
    goal_cMo: np.ndarray
    calibration_error: dict = field(default_factory=dict)
    plant_config: dict = field(default_factory=lambda: {"kind": "free"})
    images_config: dict | None = None

    def image_options(self):
        """``(RenderOptions, MeasureOptions)`` of the loop from pixels (the ``[images]`` table)."""
        from .imaging import MeasureOptions, RenderOptions
        return split_image_options(self.images_config or {}, RenderOptions, MeasureOptions)

    @property
    def plant(self):
        """The plant: None for the free-flying camera, else an ``spherevs.plants.ArmPlant``."""
        return make_plant(self.plant_config)

    @property
    def camera_hat(self):
        return self.camera.with_errors(**self.calibration_error)

    def replace(self, **kw):
        """Copy with fields replaced; ``control`` may be given as a dict of control fields."""
        if isinstance(kw.get("control"), dict):
            kw["control"] = dataclasses.replace(self.control, **kw["control"])
        return dataclasses.replace(self, **kw)


def feature_set_of(scenario):
    """The scenario's feature set (for its target kind)."""
    return get_feature_set(scenario.control.features, scenario.target.kind)


def _number(d, key, section, positive=False, allow_none=False, integer=False):
    v = d[key]
    if v is None and allow_none:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (integer and not isinstance(v, int)):
        kind = "an integer" if integer else "a number"
        raise ScenarioError(f"{section}.{key} must be {kind}, got {v!r}")
    if not math.isfinite(v):
        raise ScenarioError(f"{section}.{key} must be finite, got {v!r}")
    if positive and not v > 0:
        raise ScenarioError(f"{section}.{key} must be > 0, got {v!r}")
    return v if integer else float(v)


def control_from_config(cfg, radius, target_kind="sphere"):
    cfg = dict(cfg)
    names = {f.name for f in dataclasses.fields(ControlConfig)} - {"adaptive_gain"}
    ag = {k: cfg.pop(k) for k in ("gain_zero", "gain_inf", "gain_slope") if k in cfg}
    unknown = sorted(set(cfg) - names)
    if unknown:
        raise ScenarioError(f"control.{unknown[0]}: unknown key")
    out = {}
    if "features" in cfg:
        if not isinstance(cfg["features"], str):
            raise ScenarioError(f"control.features: must be a string, got {_short(cfg['features'])}")
        try:
            get_feature_set(cfg["features"], target_kind)
        except ValueError as exc:
            raise ScenarioError(str(exc)) from None
        out["features"] = cfg["features"]
    for key, choices in (("interaction", INTERACTION_MODES), ("h2", ("paper", "lambda_min")),
                         ("route", ROUTES), ("law", ("classical", "qp"))):
        if key in cfg:
            if cfg[key] not in choices:
                raise ScenarioError(f"control.{key}: expected one of {list(choices)}, got {cfg[key]!r}")
            out[key] = cfg[key]
    for key in ("gain", "radius_estimate", "period", "divergence_factor", "margin_px", "mark_margin_deg",
                "qp_gamma"):
        if key in cfg:
            out[key] = _number(cfg, key, "control", positive=True)
    out.setdefault("radius_estimate", radius)
    for key in ("iterations", "n_contour"):
        if key in cfg:
            out[key] = _number(cfg, key, "control", positive=True, integer=True)
    for key in ("stop_tolerance", "stop_relative", "max_linear_velocity", "max_angular_velocity"):
        if key in cfg:
            out[key] = _number(cfg, key, "control", positive=True, allow_none=True)
    if ag:
        missing = sorted({"gain_zero", "gain_inf", "gain_slope"} - set(ag))
        if missing:
            raise ScenarioError(f"control.{missing[0]}: missing (adaptive gain needs gain_zero, gain_inf, gain_slope)")
        vals = {k: _number(ag, k, "control", positive=True) for k in ag}
        if vals["gain_zero"] < vals["gain_inf"]:
            raise ScenarioError(f"control.gain_zero must be >= gain_inf = {vals['gain_inf']}, "
                                f"got {vals['gain_zero']}")
        out["adaptive_gain"] = AdaptiveGain(vals["gain_zero"], vals["gain_inf"], vals["gain_slope"])
    return ControlConfig(**out)


def _pose(d, section):
    if not isinstance(d, dict) or "cMo" not in d:
        raise ScenarioError(f"{section}.cMo: missing")
    try:
        return check_pose(d["cMo"], f"{section}.cMo")
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None


def check_visible(camera, R, cMo, section):
    """Raise naming ``section.cMo`` when the sphere is not wholly and validly in view."""
    code = int(visibility(camera, cMo[:3, 3], R))
    if code:
        what = {"camera_inside_sphere": "the camera is inside the sphere",
                "behind_camera": "the sphere is (partly) behind the camera (msz + xi <= 0 on its contour)",
                "outside_image": "the sphere is not wholly inside the image",
                "dead_zone": "the sphere's image touches the dead zone",
                "outside_field": "the sphere is not wholly inside the lens's field of view"}[LOST_REASONS[code]]
        raise ScenarioError(f"{section}.cMo: {what}")


def require_analytic_image(scen):
    """Raise naming ``target.kind`` when the analytic simulator cannot image the scenario's target (the
    ellipsoid: only the loop through rendered images, an ``[images]`` table or ``--images``, can)."""
    tg = scen.target
    if not getattr(tg, "analytic_image", True):
        raise ScenarioError(f"target.kind: {tg.kind!r} has no analytic image; close the loop through rendered "
                            "images (an [images] table in the scenario, or spherevs simulate --images)")


def check_ellipsoid_marks(scen, cMo, section):
    """Raise naming ``section.cMo`` when a mark of the ellipsoid does not face the camera (its outward
    normal ``R D^-2 P_o`` points away from the camera: the ellipsoid is convex, so it is then the only
    way to hide it) or does not project inside the image. The eq-32 root is checked by the loop, on the
    measured ``s`` (the analytic model cannot give it)."""
    tg = scen.target
    Rc, O = cMo[:3, :3], cMo[:3, 3]
    marks = np.asarray(tg.marks, float)
    P = marks @ Rc.T + O
    n = (marks / np.asarray(tg.semi_axes, float) ** 2) @ Rc.T
    with np.errstate(all="ignore"):
        sees = np.asarray(scen.camera.sees(P), bool)
    for j in range(len(marks)):
        if not float(P[j] @ n[j]) < 0:
            raise ScenarioError(f"{section}.cMo: mark {tg.mark_names[j]} is hidden")
        if not sees[j]:
            raise ScenarioError(f"{section}.cMo: mark {tg.mark_names[j]} is outside image")


PLANT_KEYS = {"kind", "urdf", "q0", "eMc", "method", "damping", "joint_velocity_limits",
              "joint_position_limits", "singular_threshold", "base_pose"}


def plant_from_config(cfg):
    """Validated ``[plant]`` table (a dict); the arm itself is built by :func:`make_plant`."""
    cfg = dict(cfg or {"kind": "free"})
    kind = cfg.get("kind", "free")
    if kind not in ("free", "arm"):
        raise ScenarioError(f"plant.kind: expected 'free' or 'arm', got {kind!r}")
    unknown = sorted(set(cfg) - PLANT_KEYS)
    if unknown:
        raise ScenarioError(f"plant.{unknown[0]}: unknown key")
    cfg["kind"] = kind
    if kind == "arm":
        make_plant(cfg)                        # validates (names the field) and checks the extra
    return cfg


def make_plant(cfg):
    if cfg.get("kind", "free") == "free":
        return None
    try:
        from .plants import ArmPlant, ur5_urdf_path
    except ImportError:
        raise ScenarioError("plant.kind: 'arm' needs the optional extra: pip install 'spherevs[robot]'") from None
    urdf = cfg.get("urdf", "ur5")
    kw = {k: cfg[k] for k in ("q0", "eMc", "method", "damping", "joint_velocity_limits",
                              "singular_threshold", "base_pose") if k in cfg}
    if "joint_position_limits" in cfg:
        kw["joint_position_limits"] = tuple(cfg["joint_position_limits"])
    try:
        return ArmPlant(ur5_urdf_path() if urdf == "ur5" else urdf, **kw)
    except ImportError:
        raise ScenarioError("plant.kind: 'arm' needs the optional extra: pip install 'spherevs[robot]'") from None
    except (ValueError, OSError, RuntimeError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ScenarioError(msg if msg.startswith("plant.") else f"plant.urdf: {msg}") from None


#: renderers of the image loop: spherevs' own ray caster, or MuJoCo (extra ``mujoco``; perspective cameras)
RENDERERS = ("spherevs", "mujoco")


def split_image_options(cfg, render_cls, measure_cls):
    """Split an ``[images]`` table into render and measure options by field name."""
    rf = {f.name for f in dataclasses.fields(render_cls)}
    mf = {f.name for f in dataclasses.fields(measure_cls)} - {"marks", "route", "h2"}
    r, m = {}, {}
    for k, v in cfg.items():
        if k == "renderer":                 # who renders the loop's images (not a render option)
            if v not in RENDERERS:
                raise ScenarioError(f"images.renderer: expected one of {list(RENDERERS)}, got {v!r}")
            continue
        if k in rf:
            r[k] = tuple(tuple(x) if isinstance(x, list) else x for x in v) if isinstance(v, list) else v
        elif k in mf:
            m[k] = tuple(v) if isinstance(v, list) else v
        else:
            raise ScenarioError(f"images.{k}: unknown key (render options: {sorted(rf)}; "
                                f"measure options: {sorted(mf)})")
    try:
        return render_cls(**r).validate(), measure_cls(**m).validate()
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"images: {exc}") from None


def check_marks(scen, cMo, section):
    """Raise naming ``section.cMo`` when a mark is not visible or its eq-32 root is invalid."""
    from .features import get_feature_set
    tg = scen.target
    px, code = image_marks(scen.camera, cMo, tg.radius, tg.marks, tg.on_surface)
    for j, cd in enumerate(code):
        if cd:
            raise ScenarioError(f"{section}.cMo: mark {tg.mark_names[j]} is {MARK_REASONS[cd].replace('_', ' ')}")
    hat = scen.camera_hat
    s, _ = controller_measurement(image_sphere(scen.camera, cMo[:3, 3], tg.radius, scen.control.route),
                                  hat, scen.control.route, scen.control.h2)
    bad = int(get_feature_set(scen.control.features, tg.kind).marks_valid(s, hat.lift(px)))
    if bad >= 0:
        raise ScenarioError(f"{section}.cMo: mark {tg.mark_names[bad]} is too close to the limb "
                            "(r^2 <= sin^2 phi: invalid eq-32 root)")


TABLES = ("camera", "target", "control", "calibration_error", "start", "goal", "plant", "images")


def _check_tables(d):
    if not isinstance(d, dict):
        raise ScenarioError(f"a scenario must be a TOML table, got {type(d).__name__}")
    for sec in ("camera", "target", "start", "goal"):
        if sec not in d:
            raise ScenarioError(f"[{sec}]: missing table")
    unknown = sorted(set(d) - set(TABLES) - {"name", "description"})
    if unknown:
        raise ScenarioError(f"[{unknown[0]}]: unknown table")
    for sec in TABLES:
        if sec in d and not isinstance(d[sec], dict):
            raise ScenarioError(f"[{sec}]: must be a table, got {_short(d[sec])}")
    for key in ("name", "description"):
        if key in d and not isinstance(d[key], str):
            raise ScenarioError(f"{key}: must be a string, got {_short(d[key])}")


def _short(v, n=60):
    r = repr(v)
    return r if len(r) <= n else r[:n] + "..."


#: Memory budget of one run's trace and working arrays, bytes (``spherevs simulate``).
MAX_TRACE_BYTES = 2 * 1024 ** 3


def run_memory(control, n_features):
    """Estimated bytes of one traced run: ``(trace, contour)``.

    The trace keeps, per step, features and errors, the twist, the pose, the image centre (the
    arrays of ``run_batch``, copied once by ``result_of`` and once into the CSV table): about
    ``48 n + 480`` bytes for ``n`` features. Sampling the contour costs about 200 bytes per point
    (measured peak: 195 for the unified model, 120 for the fisheye).
    """
    return (int(control.iterations) + 1) * (48 * n_features + 480), int(control.n_contour) * 200


def check_budgets(scen, images=False):
    """Raise naming the field when one run would exceed :data:`MAX_TRACE_BYTES` (``control.iterations``,
    ``control.n_contour``), or, with ``images`` (the loop through rendered images, a video), when the
    camera is beyond the pixel budget ``spherevs.fileio.MAX_IMAGE_PIXELS``."""
    trace, contour = run_memory(scen.control, feature_set_of(scen).size)
    gb = 2 ** 30
    for key, need in (("iterations", trace), ("n_contour", contour)):
        if need > MAX_TRACE_BYTES:
            raise ScenarioError(f"control.{key} = {getattr(scen.control, key)}: one run would need about "
                                f"{need / gb:.1f} GB, more than the budget of {MAX_TRACE_BYTES / gb:g} GB")
    if images:
        w, h = int(scen.camera.width), int(scen.camera.height)
        if w * h > fileio.MAX_IMAGE_PIXELS:
            raise ScenarioError(f"camera.width, camera.height: {w}x{h} px = {w * h / 1e6:.1f} Mpx is beyond the "
                                f"image budget of {fileio.MAX_IMAGE_PIXELS / 1e6:g} Mpx (rendering needs about "
                                f"{w * h * 165 / gb:.1f} GB)")


def _built(sec, build, cfg):
    """``build(cfg)``; any error of a malformed table becomes one :class:`ScenarioError` naming it."""
    try:
        return build(cfg)
    except (CameraError, ValueError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ScenarioError(msg if msg.startswith(f"{sec}.") else f"{sec}: {msg}") from None
    except (TypeError, KeyError, AttributeError, IndexError) as exc:   # a value of the wrong type
        raise ScenarioError(f"{sec}: invalid value ({type(exc).__name__}: {str(exc)[:120]})") from None


def scenario_from_dict(d):
    """Validated :class:`Scenario` from a parsed scenario file."""
    _check_tables(d)
    for sec, key in (("camera", "model"), ("target", "kind")):
        if key in d[sec] and not isinstance(d[sec][key], str):
            raise ScenarioError(f"{sec}.{key}: must be a string, got {_short(d[sec][key])}")
    camera = _built("camera", camera_from_config, d["camera"])
    target = _built("target", target_from_config, d["target"])
    if getattr(camera, "distorted", False):
        raise ScenarioError("camera.k1..k3, p1, p2: lens distortion is handled by the image pipeline "
                            "(spherevs measure / track) only; the simulator's analytic image has none")
    control = _built("control", lambda c: control_from_config(c, target.radius, target.kind), d.get("control", {}))
    if control.features == "ellipse" and (isinstance(camera, ContourCamera) or camera.xi != 0):
        raise ScenarioError("control.features: 'ellipse' needs a perspective camera (xi = 0)")
    ce = dict(d.get("calibration_error", {}))
    allowed = {"px", "py", "u0", "v0"} | ({"xi"} if camera.model == "unified" else set())
    for k in ce:
        if k not in allowed:
            raise ScenarioError(f"calibration_error.{k}: unknown key for model {camera.model!r}")
        ce[k] = _number(ce, k, "calibration_error")
    plant = _built("plant", plant_from_config, d.get("plant"))
    scen = Scenario(camera, target, control, _pose(d["start"], "start"), _pose(d["goal"], "goal"), ce, plant,
                    None if "images" not in d else dict(d["images"]))
    check_budgets(scen, images=scen.images_config is not None)
    if scen.images_config is not None:
        _built("images", lambda _: scen.image_options(), None)     # validates the [images] table
        if scen.images_config.get("renderer") == "mujoco" and (camera.model != "perspective"
                                                               or getattr(camera, "distorted", False)):
            raise ScenarioError(f"images.renderer: 'mujoco' renders perspective cameras without distortion "
                                f"only (camera.model is {camera.model!r})")
    try:
        hat = scen.camera_hat
    except (CameraError, ValueError) as exc:
        msg = str(exc)
        raise ScenarioError(msg if msg.startswith("calibration_error.") else f"calibration_error: {msg}") from None
    for f in ("px", "py"):
        if getattr(hat, f) <= 0:
            warnings.warn(f"calibration_error.{f}: the estimated {f} = {getattr(hat, f):g} is <= 0; "
                          "the loop is expected to diverge", stacklevel=2)
    fs = get_feature_set(control.features, target.kind)
    if control.law == "qp" and not fs.needs_marks and (control.max_linear_velocity is None
                                                       or control.max_angular_velocity is None):
        # a 3-DOF set: a constraint is met along the directions it observes weakly (README, Status)
        warnings.warn(f"control.law: 'qp' with the 3-DOF set {control.features!r} and no bound on the "
                      "linear or angular twist: a constraint may be met along directions the features observe "
                      "weakly or not at all, with very large twists; set control.max_linear_velocity and "
                      "control.max_angular_velocity", stacklevel=2)
    for sec, M in (("start", scen.start_cMo), ("goal", scen.goal_cMo)):
        # a non-spherical target: its bounding sphere (largest semi-axis), whose image holds its image
        check_visible(camera, target.bounding_radius, M, sec)
        if fs.needs_marks:
            if target.analytic_image:
                check_marks(scen, M, sec)
            else:
                check_ellipsoid_marks(scen, M, sec)
    return scen


def read_toml(path, what="scenario"):
    """A TOML file as a dict; :class:`ScenarioError` naming the file when unreadable or invalid
    (:func:`spherevs.fileio.read_toml`: a regular UTF-8 file of at most ``MAX_INPUT_BYTES``, nested
    at most ``MAX_TOML_DEPTH`` levels)."""
    try:
        return fileio.read_toml(path, what=what)
    except fileio.FileError as exc:
        raise ScenarioError(str(exc)) from None


def load_scenario(path):
    """Read and validate a scenario TOML file; a :class:`ScenarioError` names the file and the field."""
    d = read_toml(path)
    try:
        return scenario_from_dict(d)
    except ScenarioError as exc:
        raise ScenarioError(f"{path}: {exc}") from None
