"""Stability analysis of Section IV (3-DOF sets) and Section V-D (six-DOF sets) at a scenario's goal.

* ``modeling_eigenvalues``: eigenvalues of ``Ls Ls^+`` (R^ != R), numerically and in closed form
  (derivations §7.2): ``R^/R`` once and ``R^ (r^2 + R R^) / (R (r^2 + R^^2))`` twice; for the six-DOF sets
  ``R^/R`` (x3, translation) and 1 (x3, rotation) (eq 41, derivations §8.4).
* ``e_star_perspective`` / ``e_star_paracatadioptric``: the paper's first-order models E* of the
  calibration errors (derivations §11.1, 11.2) and the eigenvalues of ``Ls* Ls^*^+ E*`` (eqs 23-24). They are
  models, not the loop: E* omits the lateral ``p/p^`` scaling (derivations §11.1).
* ``closed_loop_jacobian`` / ``true_linearisation``: the exact linearisation of the closed loop at the
  goal for every feature set, camera model and calibration error. The camera pose is perturbed by
  small twists; the true camera images the target analytically, the controller converts that image
  with its estimated camera (sphere and marks); ``A = J B`` with ``J = d f^/d(pose)`` by central
  differences of the controller's error and ``B`` the controller's ``L^+`` at the goal. Near the goal
  ``e_dot = -lambda A e`` and, with period T, ``e_(k+1) = (I - lambda T A) e_k``.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np

from .control import AdaptiveGain
from .features import interaction_s, interaction_sp
from .features.sphere import sp_from_s
from .projection import pixel_moments
from .scenario import ScenarioError, feature_set_of
from .simulation import goal_view, move_camera, observe, view_of

__all__ = ["modeling_eigenvalues", "modeling_eigenvalues_closed_form", "e_star_perspective",
           "e_star_paracatadioptric", "para_focal_eigenvalues_closed_form", "closed_loop_jacobian",
           "true_linearisation", "sixdof_eigenvalues", "StabilityReport", "stability_report"]


def _by_real(ev):
    """Eigenvalues sorted by real part, then imaginary part (complex array)."""
    ev = np.asarray(ev, complex)
    return ev[np.lexsort((ev.imag, ev.real))]


def modeling_eigenvalues(s, R, R_hat):
    """Eigenvalues (sorted, real parts) of ``Ls(s, R) Ls(s, R^)^+``; ``s`` ``(..., 3)`` -> ``(..., 3)``."""
    M = interaction_s(s, R) @ np.linalg.pinv(interaction_s(s, R_hat))
    return np.sort(np.linalg.eigvals(M).real, axis=-1)


def modeling_eigenvalues_closed_form(s, R, R_hat):
    """``(R^/R, R^ (r^2 + R R^) / (R (r^2 + R^^2)))`` with ``r = 1/|s|`` (derivations §7.2, T8)."""
    r2 = 1.0 / np.einsum("...i,...i->...", np.asarray(s, float), np.asarray(s, float))
    return R_hat / R, R_hat * (r2 + R * R_hat) / (R * (r2 + R_hat * R_hat))


def e_star_perspective(camera, camera_hat, R, O_star, R_hat=None, full=False):
    """E* of Section IV-B1 (derivations §11.1) at the desired sphere centre ``O_star`` (the paper's is centred).

    Returns
    -------
    E : ndarray (3, 3)
    eig : ndarray (3,)
        Eigenvalues of ``Ls* Ls(E* s*, R^)^+ E*`` (eq 23; the paper has R^ = R, the default): their
        sorted real parts, or with ``full`` the complex values sorted by real part.
    """
    px, py = camera.px, camera.py
    mp = pixel_moments(O_star, R, camera)
    k = px * px + py * py + 4 * mp[2] + 4 * mp[4]
    a_u0 = -(camera_hat.u0 - camera.u0) * (px * px + py * py) / (px * k)
    a_v0 = -(camera_hat.v0 - camera.v0) * (px * px + py * py) / (py * k)
    a_p = (px * (camera_hat.px - px) + py * (camera_hat.py - py)) / k
    E = np.array([[1.0, 0, a_u0], [0, 1.0, a_v0], [0, 0, 1 + a_p]])
    s_star = np.asarray(O_star, float) / R
    Rh = R if R_hat is None else R_hat
    M = interaction_s(s_star, R) @ np.linalg.pinv(interaction_s(E @ s_star, Rh)) @ E    # (23)
    ev = _by_real(np.linalg.eigvals(M))
    return E, ev if full else np.sort(ev.real)


def e_star_paracatadioptric(camera, camera_hat, R, sz_star, R_hat=None, full=False):
    """E* of Section IV-B2 for sp at ``sp* = (1, 0, sz*)``, with ``f = px (phi - xi) / 2`` (derivations §11.2, T16).

    Returns ``(E, eig)``, eig the eigenvalues of ``Lsp* Lsp(E* sp*, R^)^+ E*`` (eq 24; the paper has
    R^ = R, the default): sorted real parts, or with ``full`` the complex values sorted by real part.
    """
    f, f_hat = camera.ax / 2, camera_hat.ax / 2
    a_u0 = -(camera_hat.u0 - camera.u0) / f
    a_v0 = -(camera_hat.v0 - camera.v0) / f
    a_f = (f_hat - f) / f
    E = np.array([[1.0, 0, a_u0], [0, 1.0, a_v0], [-a_u0 / 2, 0, 1 + a_f]])
    sp_star = np.array([1.0, 0.0, sz_star])
    Rh = R if R_hat is None else R_hat
    M = interaction_sp(sp_star, R) @ np.linalg.pinv(interaction_sp(E @ sp_star, Rh)) @ E
    ev = _by_real(np.linalg.eigvals(M))
    return E, ev if full else np.sort(ev.real)


def para_focal_eigenvalues_closed_form(R, sz_star, a_f):
    """Paracatadioptric, focal error only, R^ = R: ``1 + a_f`` once and
    ``(R^2 sz^2 (1 + a_f) + R^2 + 1) / (R^2 sz^2 (1 + a_f)^2 + R^2 + 1)`` twice (derivations §11.2, T17)."""
    R2, z2 = R * R, sz_star * sz_star
    return 1 + a_f, (R2 * z2 * (1 + a_f) + R2 + 1) / (R2 * z2 * (1 + a_f) ** 2 + R2 + 1)


def _analytic(scenario):
    """The scenario imaged analytically (the linearisation needs exact images, not rendered pixels)."""
    from .scenario import require_analytic_image
    require_analytic_image(scenario)
    return scenario if scenario.images_config is None else scenario.replace(images_config=None)


def _rank(fs):
    """Number of independent features of a set: 6 for the six-DOF sets, 3 for the sphere's."""
    return 6 if fs.needs_marks else 3


def _check_views(img, view, fs, what):
    lost = np.asarray(img.lost) != 0
    if fs.needs_marks:
        lost = lost | (np.asarray(img.marks_lost).max(-1) != 0) | (np.asarray(view.bad_mark) >= 0)
    if np.any(lost) or not np.all(np.isfinite(view.f)):
        raise ScenarioError(f"goal.cMo: the target (or a mark) is not validly seen {what}: the loop "
                            "cannot be linearised there")


def closed_loop_jacobian(scenario, step=1e-6):
    """The two factors of the linearised closed loop at the goal, ``A = J B`` (derivations §18).

    The camera pose is moved from the goal by the body twists ``+-h e_i`` (``i = 1..6``, ``h = step``
    m or rad); the true camera images the target analytically and the controller computes its
    features with its estimated intrinsics (``spherevs.simulation.observe`` / ``view_of``, the loop's
    own functions). The central difference of the controller's error (its ``error`` method: the
    theta difference of ``sp`` is wrapped, not the derivative) gives ``J = d f^ / d(pose)``.

    Returns
    -------
    J : ndarray (n, 6)
        ``d f^/dt = J vc`` at the goal (vc the camera twist).
    B : ndarray (6, n)
        The controller's ``L^+`` at the goal image, ``vc = -lambda B e`` (eq 19, its own pinv route).
    f_star : ndarray (n,)
        The controller's goal features.
    """
    scenario = _analytic(scenario)
    fs = feature_set_of(scenario)
    hat = scenario.camera_hat
    n = fs.size
    ref, star = goal_view(scenario, hat, 12)
    _check_views(observe(scenario, np.broadcast_to(scenario.goal_cMo, (12, 4, 4)).copy()), star, fs, "at the goal")
    d = np.concatenate([np.eye(6), -np.eye(6)]) * step
    cMo = move_camera(np.broadcast_to(scenario.goal_cMo, (12, 4, 4)), d, 1.0)
    with np.errstate(all="ignore"):
        img = observe(scenario, cMo)
        view = view_of(scenario, img, hat, ref)
    _check_views(img, view, fs, f"within {step:g} of the goal")
    J = (fs.error(view.f[:6], view.f[6:]) / (2 * step)).T            # (n, 6)
    f_star = star.f[0]
    R_hat = scenario.control.radius_estimate
    _, stars = goal_view(scenario, hat, n)
    F = np.broadcast_to(f_star, (n, n)).copy()
    B = fs.pinv_times(F, F, np.eye(n), np.full(n, R_hat), scenario.control.interaction,
                      stars.aux, stars.aux).T                              # (6, n)
    return J, B, f_star


def _split_modes(ev, r):
    """The ``r`` eigenvalues of largest modulus (the loop's modes) and the others (a redundant set's
    constraint directions, zero by construction), each sorted by real part."""
    order = np.argsort(-np.abs(ev), kind="stable")
    return _by_real(ev[order[:r]]), _by_real(ev[order[r:]])


def true_linearisation(scenario, step=1e-6):
    """Eigenvalues of ``A = J B`` (see :func:`closed_loop_jacobian`), sorted by real part, ``(n,)`` complex.

    ``e_dot = -lambda A e`` near the goal: locally asymptotically stable iff the modes (the 3 or 6
    eigenvalues of largest modulus) have ``Re > 0``; a redundant set (``ellipse``, ``sr``, ``scc``)
    adds ``n - 3`` or ``n - 6`` zero eigenvalues (constraint directions the error cannot take).
    """
    J, B, _ = closed_loop_jacobian(scenario, step)
    return _by_real(np.linalg.eigvals(J @ B))


def sixdof_eigenvalues(s_star, R, R_hat):
    """Eigenvalues (sorted) of ``Lsn* Lsn^*^-1`` at ``sn* = (s*, 0)`` (eq 41): R^/R (x3) and 1 (x3)."""
    from .features.sixdof import interaction_sn
    sn = np.concatenate([np.asarray(s_star, float), np.zeros(3)])
    return np.sort(np.linalg.eigvals(interaction_sn(sn, R) @ np.linalg.inv(interaction_sn(sn, R_hat))).real)


#: names of the closed-form modelling-error eigenvalues, per kind of set
CLOSED_FORM_LABELS = {3: ("along_s", "orthogonal_to_s_x2"), 6: ("translation_x3", "rotation_x3")}


@dataclass
class StabilityReport:
    """What ``spherevs stability`` prints (see :func:`stability_report`).

    Attributes
    ----------
    features, labels, target, camera : str, tuple of str, str, str
        The feature set, its feature names, the target kind and the camera model.
    modeling_numeric : ndarray (n,) complex
        Eigenvalues of ``L(f*, R) L(f*, R^)^+`` with exact intrinsics (modelling error only).
    modeling_closed_form : tuple (2,)
        3-DOF sets: ``R^/R`` (along s) and the double eigenvalue orthogonal to s (derivations §7.2); six-DOF
        sets: ``R^/R`` (x3, translation) and 1 (x3, rotation) (eq 41).
    e_star, e_star_model_eigenvalues : ndarray or None
        The paper's first-order calibration model E* and the eigenvalues of eq (23) (perspective, s)
        or eq (24) (paracatadioptric, sp, evaluated at ``sp* = (1, 0, sz*)``); None elsewhere.
    true_eigenvalues : ndarray (n,) complex
        Eigenvalues of the exact linearisation ``A`` (calibration errors and camera model included).
    rank : int
        3 or 6: the number of modes among ``true_eigenvalues`` (the rest are constraint directions).
    gain, period : float
        lambda at zero error and T, s: the discrete loop contracts each mode by ``|1 - lambda T gamma|``.
    """

    modeling_numeric: np.ndarray
    modeling_closed_form: tuple
    e_star: np.ndarray | None
    e_star_model_eigenvalues: np.ndarray | None
    true_eigenvalues: np.ndarray
    features: str = "s"
    labels: tuple = ("s_x", "s_y", "s_z")
    target: str = "sphere"
    camera: str = "perspective"
    rank: int = 3
    gain: float = 0.5
    period: float = 0.04
    radius_ratio: float = 1.0
    e_star_equation: str | None = None
    goal_features: np.ndarray | None = None
    e_star_note: str | None = None

    @property
    def e_star_eigenvalues(self):
        """Old name of :attr:`e_star_model_eigenvalues` (real parts)."""
        return None if self.e_star_model_eigenvalues is None else self.e_star_model_eigenvalues.real

    @property
    def modes(self):
        return _split_modes(np.asarray(self.true_eigenvalues, complex), self.rank)[0]

    @property
    def constraint_eigenvalues(self):
        return _split_modes(np.asarray(self.true_eigenvalues, complex), self.rank)[1]

    @property
    def locally_stable(self):
        """Every mode of the continuous-time linearisation has a positive real part."""
        m = self.modes
        return bool(np.all(np.isfinite(m)) and np.all(m.real > 1e-9))

    @property
    def step_factors(self):
        """``|1 - lambda T gamma|`` for each mode: the per-step contraction of the discrete loop."""
        return np.abs(1 - self.gain * self.period * self.modes)

    @property
    def discrete_stable(self):
        f = self.step_factors
        return bool(np.all(np.isfinite(f)) and np.all(f < 1))

    @property
    def iterations_per_decade(self):
        """Steps for the slowest mode to shrink 10 times, ``ln 10 / -ln max|1 - lambda T gamma|`` (None
        when the discrete loop does not contract)."""
        m = float(np.max(self.step_factors)) if self.modes.size else math.nan
        return math.log(10) / -math.log(m) if 0 < m < 1 else None

    def as_dict(self):
        """JSON-ready dictionary (complex numbers as ``{"re", "im"}``, no NaN: null)."""
        a, b = CLOSED_FORM_LABELS[self.rank]
        return _finite({
            "features": self.features, "labels": list(self.labels), "target": self.target,
            "camera": self.camera, "radius_ratio": self.radius_ratio,
            "goal_features": None if self.goal_features is None else np.asarray(self.goal_features).tolist(),
            "true_linearisation": {
                "what": "eigenvalues of A = (d f^/d pose) L^(f^*)^+, e_dot = -lambda A e: finite differences "
                        "through imaging with the true camera and measurement with the estimated one",
                "eigenvalues": _cplx(self.modes), "constraint_eigenvalues": _cplx(self.constraint_eigenvalues),
                "locally_stable": self.locally_stable, "gain": self.gain, "period": self.period,
                "step_factors": np.asarray(self.step_factors).tolist(), "discrete_stable": self.discrete_stable,
                "iterations_per_decade": self.iterations_per_decade},
            "modeling_error_only": {
                "what": "eigenvalues of L(f*, R) L(f*, R^)^+ with exact intrinsics",
                "eigenvalues": _cplx(_split_modes(np.asarray(self.modeling_numeric, complex), self.rank)[0]),
                "closed_form": {a: float(self.modeling_closed_form[0]), b: float(self.modeling_closed_form[1])}},
            "E_star_model": None if self.e_star is None else {
                "what": f"the paper's first-order calibration model, eigenvalues of eq ({self.e_star_equation})",
                "equation": self.e_star_equation, "E_star": (np.asarray(self.e_star) + 0.0).tolist(),
                "eigenvalues": _cplx(self.e_star_model_eigenvalues), "note": self.e_star_note},
            "locally_stable": self.locally_stable})

    def text(self):
        """A readable report (what ``spherevs stability`` prints without ``--json``)."""
        a, b = CLOSED_FORM_LABELS[self.rank]
        lines = [f"stability at the goal: features {self.features} ({', '.join(self.labels)}), "
                 f"{self.target} target, {self.camera} camera, R^/R = {_num(self.radius_ratio)}"]
        if self.goal_features is not None:
            lines.append("  goal features (controller's): " + ", ".join(
                f"{k} = {_num(v)}" for k, v in zip(self.labels, np.asarray(self.goal_features))))
        lines += ["exact linearisation (calibration errors and camera model included), e_dot = -lambda A e:",
                  "  eigenvalues of A: " + _cplx_text(self.modes)]
        if self.constraint_eigenvalues.size:
            lines.append("  constraint directions of the redundant set (zero by construction): "
                         + _cplx_text(self.constraint_eigenvalues))
        lines.append("  locally asymptotically stable: " + ("yes (every eigenvalue has Re > 0)" if self.locally_stable
                                                            else "NO (an eigenvalue has Re <= 0)"))
        ipd = self.iterations_per_decade
        lines.append(f"  discrete loop, lambda = {_num(self.gain)}, T = {_num(self.period)} s: per-step factors "
                     f"|1 - lambda T gamma| = {', '.join(_num(x) for x in self.step_factors)}; "
                     + (f"the slowest mode shrinks 10x in {ipd:.1f} steps" if ipd else "it does NOT contract"))
        lines += ["modelling error only (exact intrinsics): eigenvalues " + _cplx_text(
                      _split_modes(np.asarray(self.modeling_numeric, complex), self.rank)[0]),
                  f"  closed form: {a} = {_num(self.modeling_closed_form[0])}, {b} = "
                  f"{_num(self.modeling_closed_form[1])}"]
        if self.e_star is not None:
            lines += [f"paper's first-order calibration model E* (eq {self.e_star_equation}, a model, not the loop):",
                      "  E* = " + str((np.round(np.asarray(self.e_star), 6) + 0.0).tolist()),
                      "  eigenvalues: " + _cplx_text(self.e_star_model_eigenvalues)]
            if self.e_star_note:
                lines.append("  note: " + self.e_star_note)
        return "\n".join(lines)

    def json(self):
        """Strict JSON text (``allow_nan=False``)."""
        return json.dumps(self.as_dict(), indent=2, allow_nan=False)


def _camera_name(cam):
    model = getattr(cam, "model", type(cam).__name__)
    if model == "unified":
        return "paracatadioptric (unified, xi = 1)" if cam.xi == 1.0 else f"unified (xi = {cam.xi:g})"
    return model


def _num(x):
    x = float(x)
    return f"{x:.6g}" if math.isfinite(x) else "undefined"


def _cplx(z):
    """Complex values as ``[{"re", "im"}]`` (JSON); non-finite parts become None."""
    return [{"re": float(v.real), "im": float(v.imag)} for v in np.asarray(z, complex).ravel()]


def _cplx_text(z):
    out = []
    for v in np.asarray(z, complex).ravel():
        if not (math.isfinite(v.real) and math.isfinite(v.imag)):
            out.append("undefined")
        elif abs(v.imag) <= 1e-12 * max(1.0, abs(v)):
            out.append(_num(v.real))
        else:
            out.append(f"{v.real:.6g} {'+' if v.imag > 0 else '-'} {abs(v.imag):.6g}i")
    return ", ".join(out) if out else "(none)"


def _finite(x):
    """Replace NaN and infinities (anywhere in nested lists and dicts) by None."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def _modeling_numeric(scenario, fs):
    """Eigenvalues of ``L(f*, R) L(f*, R^)^+`` at the true goal features (exact intrinsics)."""
    sc = scenario.replace(calibration_error={})
    _, star = goal_view(sc, sc.camera_hat, 1)
    f, aux = star.f[0], None if star.aux is None else tuple(a[0] for a in star.aux)
    R, Rh = scenario.target.radius, scenario.control.radius_estimate
    L = fs.interaction(f, R, aux)
    Lh = fs.interaction(f, Rh, aux)
    return _by_real(np.linalg.eigvals(L @ np.linalg.pinv(Lh, rtol=1e-9)))


def stability_report(scenario, step=1e-6):
    """Section IV (3-DOF sets) or V-D (six-DOF sets) at the scenario's goal, for any camera model.

    The exact linearisation (:func:`closed_loop_jacobian`) includes the calibration errors and the
    camera model for every set; the modelling-error eigenvalues use exact intrinsics; the paper's
    E* model is added where the paper derives it (perspective camera with ``s``, paracatadioptric
    camera with ``sp``).
    """
    scenario = _analytic(scenario)
    fs = feature_set_of(scenario)
    R, Rh = scenario.target.radius, scenario.control.radius_estimate
    cam, hat = scenario.camera, scenario.camera_hat
    O = scenario.goal_cMo[:3, 3]
    s_star = O / R
    r = _rank(fs)
    closed = (Rh / R, 1.0) if r == 6 else modeling_eigenvalues_closed_form(s_star, R, Rh)
    E = Ee = eq = note = None
    model = getattr(cam, "model", "")
    if model == "perspective" and fs.name == "s":
        E, Ee = e_star_perspective(cam, hat, R, O, Rh, full=True)
        eq = "23"
        if np.hypot(s_star[0], s_star[1]) > 1e-9 * np.linalg.norm(s_star):
            note = "the paper derives E* at a centred goal s* = (0, 0, sz*); this goal is off-centre"
    elif model == "unified" and cam.xi == 1.0 and fs.name == "sp":
        sp_star = sp_from_s(s_star)
        E, Ee = e_star_paracatadioptric(cam, hat, R, sp_star[2], Rh, full=True)
        eq = "24, at sp* = (1, 0, sz*)"
        if abs(sp_star[0] - 1) > 1e-9 or abs(sp_star[1]) > 1e-9:
            note = (f"the paper's model holds at rho* = 1, theta* = 0 only; this goal has rho* = "
                    f"{sp_star[0]:.6g}, theta* = {sp_star[1]:.6g} (the exact linearisation above applies)")
    J, B, f_star = closed_loop_jacobian(scenario, step)
    g = scenario.control.gain_law
    gain = float(g(0.0)) if isinstance(g, AdaptiveGain) else float(g)
    return StabilityReport(_modeling_numeric(scenario, fs), tuple(float(x) for x in closed), E, Ee,
                           _by_real(np.linalg.eigvals(J @ B)), features=fs.name, labels=tuple(fs.labels),
                           target=scenario.target.kind, camera=_camera_name(cam), rank=r, gain=gain,
                           period=float(scenario.control.period), radius_ratio=Rh / R, e_star_equation=eq,
                           goal_features=f_star, e_star_note=note)
