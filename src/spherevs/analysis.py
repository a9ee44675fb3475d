"""Stability analysis of Section IV: modelling error (IV-A) and calibration errors (IV-B).

* ``modeling_eigenvalues``: eigenvalues of ``Ls Ls^+`` (R^ != R), numerically and in closed form
  (SPEC 7.2): ``R^/R`` once and ``R^ (r^2 + R R^) / (R (r^2 + R^^2))`` twice.
* ``e_star_perspective`` / ``e_star_paracatadioptric``: the paper's calibration-error matrices E*
  (SPEC 11.1, 11.2) and the eigenvalues of ``Ls* Ls^*^+ E*`` (eq 23).
* ``true_linearisation``: the exact Jacobian of the closed loop at the goal, for any camera, feature
  set and calibration error, ``A = (d f^/d O) [-I3, [O]x] L^(f^*)^+`` with ``d f^/d O`` by central
  differences through the whole image pipeline; local stability iff every eigenvalue has Re > 0.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .features import get_feature_set, interaction_s, interaction_sp
from .features.sphere import sp_from_s
from .geometry import skew
from .measurement import controller_measurement, image_sphere
from .projection import pixel_moments

__all__ = ["modeling_eigenvalues", "modeling_eigenvalues_closed_form", "e_star_perspective",
           "e_star_paracatadioptric", "para_focal_eigenvalues_closed_form", "true_linearisation",
           "sixdof_eigenvalues",
           "StabilityReport", "stability_report"]


def modeling_eigenvalues(s, R, R_hat):
    """Eigenvalues (sorted, real parts) of ``Ls(s, R) Ls(s, R^)^+``; ``s`` ``(..., 3)`` -> ``(..., 3)``."""
    M = interaction_s(s, R) @ np.linalg.pinv(interaction_s(s, R_hat))
    return np.sort(np.linalg.eigvals(M).real, axis=-1)


def modeling_eigenvalues_closed_form(s, R, R_hat):
    """``(R^/R, R^ (r^2 + R R^) / (R (r^2 + R^^2)))`` with ``r = 1/|s|`` (SPEC 7.2, T8)."""
    r2 = 1.0 / np.einsum("...i,...i->...", np.asarray(s, float), np.asarray(s, float))
    return R_hat / R, R_hat * (r2 + R * R_hat) / (R * (r2 + R_hat * R_hat))


def e_star_perspective(camera, camera_hat, R, O_star):
    """E* of Section IV-B1 (SPEC 11.1) at the desired sphere centre ``O_star`` (centred).

    Returns
    -------
    E : ndarray (3, 3)
    eig : ndarray (3,)
        Eigenvalues of ``Ls* Ls(E* s*)^+ E*`` (eq 23, R^ = R), sorted.
    """
    px, py = camera.px, camera.py
    mp = pixel_moments(O_star, R, camera)
    k = px * px + py * py + 4 * mp[2] + 4 * mp[4]
    a_u0 = -(camera_hat.u0 - camera.u0) * (px * px + py * py) / (px * k)
    a_v0 = -(camera_hat.v0 - camera.v0) * (px * px + py * py) / (py * k)
    a_p = (px * (camera_hat.px - px) + py * (camera_hat.py - py)) / k
    E = np.array([[1.0, 0, a_u0], [0, 1.0, a_v0], [0, 0, 1 + a_p]])
    s_star = np.asarray(O_star, float) / R
    M = interaction_s(s_star, R) @ np.linalg.pinv(interaction_s(E @ s_star, R)) @ E    # (23)
    return E, np.sort(np.linalg.eigvals(M).real)


def e_star_paracatadioptric(camera, camera_hat, R, sz_star):
    """E* of Section IV-B2 for sp at ``sp* = (1, 0, sz*)``, with ``f = px (phi - xi) / 2`` (SPEC 11.2, T16).

    Returns ``(E, eig)``, eig the sorted real parts of the eigenvalues of ``Lsp* Lsp(E* sp*)^+ E*``.
    """
    f, f_hat = camera.ax / 2, camera_hat.ax / 2
    a_u0 = -(camera_hat.u0 - camera.u0) / f
    a_v0 = -(camera_hat.v0 - camera.v0) / f
    a_f = (f_hat - f) / f
    E = np.array([[1.0, 0, a_u0], [0, 1.0, a_v0], [-a_u0 / 2, 0, 1 + a_f]])
    sp_star = np.array([1.0, 0.0, sz_star])
    M = interaction_sp(sp_star, R) @ np.linalg.pinv(interaction_sp(E @ sp_star, R)) @ E
    return E, np.sort(np.linalg.eigvals(M).real)


def para_focal_eigenvalues_closed_form(R, sz_star, a_f):
    """Paracatadioptric, focal error only, R^ = R: ``1 + a_f`` once and
    ``(R^2 sz^2 (1 + a_f) + R^2 + 1) / (R^2 sz^2 (1 + a_f)^2 + R^2 + 1)`` twice (SPEC 11.2, T17)."""
    R2, z2 = R * R, sz_star * sz_star
    return 1 + a_f, (R2 * z2 * (1 + a_f) + R2 + 1) / (R2 * z2 * (1 + a_f) ** 2 + R2 + 1)


def _features_at(scenario, O, camera_hat):
    c = scenario.control
    img = image_sphere(scenario.camera, O, scenario.target.radius, c.route)
    s, mn = controller_measurement(img, camera_hat, c.route, c.h2)
    return get_feature_set(c.features).value(s, mn)    # 3-DOF sets: the marks play no part


def true_linearisation(scenario, step=1e-6):
    """Eigenvalues (sorted by real part) of the exact linearised closed loop at the goal.

    ``e_dot = -lambda A e`` with ``A = (d f^/d O) [-I3, [O*]x] L^(f^*, R^)^+``; ``d f^/d O`` by central
    differences through imaging with the true camera and measurement with the estimated one.
    The loop is locally asymptotically stable iff every eigenvalue of A has a positive real part
    (zero eigenvalues of redundant sets such as ``ellipse``/``sr`` are constraint directions).
    """
    fs = get_feature_set(scenario.control.features)
    hat = scenario.camera_hat
    O = scenario.goal_cMo[:3, 3]
    h = step * max(1.0, np.linalg.norm(O))
    Ds = [(_features_at(scenario, O + h * d, hat) - _features_at(scenario, O - h * d, hat)) / (2 * h)
          for d in np.eye(3)]
    if fs.name == "sp":
        for D in Ds:
            D[1] = (D[1] + np.pi) % (2 * np.pi) - np.pi if abs(D[1]) > 1 / h else D[1]
    J = np.stack(Ds, -1)                                            # d f^ / d O, (n, 3)
    LO = np.concatenate([-np.eye(3), skew(O)], 1)                   # O_dot = -v + [O]x w
    f_star = _features_at(scenario, O, hat)
    Lh = fs.interaction(f_star, scenario.control.radius_estimate)
    A = J @ LO @ np.linalg.pinv(Lh, rtol=1e-6)
    ev = np.linalg.eigvals(A)
    return ev[np.argsort(ev.real)]


@dataclass
class StabilityReport:
    """What ``spherevs stability`` prints."""

    modeling_numeric: np.ndarray
    modeling_closed_form: tuple
    e_star: np.ndarray | None
    e_star_eigenvalues: np.ndarray | None
    true_eigenvalues: np.ndarray

    @property
    def locally_stable(self):
        return bool(np.all(self.true_eigenvalues.real > -1e-9)
                    and np.any(self.true_eigenvalues.real > 1e-9))

    def as_dict(self):
        def c(x):
            x = np.asarray(x)
            return np.round(x.real, 12).tolist() if np.all(np.abs(x.imag) < 1e-12) else \
                [[float(z.real), float(z.imag)] for z in x.ravel()]
        return {"modeling_eigenvalues": c(self.modeling_numeric),
                "modeling_closed_form": {"along_s": float(self.modeling_closed_form[0]),
                                         "orthogonal_x2": float(self.modeling_closed_form[1])},
                "E_star": None if self.e_star is None else c(self.e_star),
                "E_star_eigenvalues": None if self.e_star_eigenvalues is None else c(self.e_star_eigenvalues),
                "true_linearisation_eigenvalues": c(self.true_eigenvalues),
                "locally_stable": self.locally_stable}


def sixdof_eigenvalues(s_star, R, R_hat):
    """Eigenvalues (sorted) of ``Lsn* Lsn^*^-1`` at ``sn* = (s*, 0)`` (eq 41): R^/R (x3) and 1 (x3)."""
    from .features.sixdof import interaction_sn
    sn = np.concatenate([np.asarray(s_star, float), np.zeros(3)])
    return np.sort(np.linalg.eigvals(interaction_sn(sn, R) @ np.linalg.inv(interaction_sn(sn, R_hat))).real)


def stability_report(scenario):
    """Section IV quantities at the scenario's goal (Section V-D for the six-DOF sets)."""
    from .scenario import require_analytic_image
    require_analytic_image(scenario)
    R, Rh = scenario.target.radius, scenario.control.radius_estimate
    O = scenario.goal_cMo[:3, 3]
    s_star = O / R
    if get_feature_set(scenario.control.features, scenario.target.kind).needs_marks:
        ev = sixdof_eigenvalues(s_star, R, Rh)
        return StabilityReport(ev, (Rh / R, 1.0), None, None, ev.astype(complex))
    E = Ee = None
    cam, hat = scenario.camera, scenario.camera_hat
    if getattr(cam, "model", "") == "perspective":
        E, Ee = e_star_perspective(cam, hat, R, O)
    elif getattr(cam, "model", "") == "unified" and cam.xi == 1.0 and scenario.control.features == "sp":
        E, Ee = e_star_paracatadioptric(cam, hat, R, sp_from_s(s_star)[2])
    return StabilityReport(modeling_eigenvalues(s_star, R, Rh),
                           modeling_eigenvalues_closed_form(s_star, R, Rh), E, Ee,
                           true_linearisation(scenario))
