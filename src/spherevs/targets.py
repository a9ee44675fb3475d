"""Targets: the sphere, the CC target (a point and a tangent vector), the special sphere (two points)
and a non-spherical target, the ellipsoid with two surface marks (Fig 19's balloon).

Marks are given in the target frame, whose origin is the sphere (ellipsoid) centre.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Sphere", "CCTarget", "SpecialSphere", "Ellipsoid", "target_from_config", "default_marks",
           "default_ellipsoid_marks"]


@dataclass(frozen=True)
class Sphere:
    """A sphere of radius ``radius`` (m) centred at the origin of the target frame."""

    radius: float
    kind = "sphere"
    marks = None
    mark_names: tuple = ()
    on_surface: tuple = ()
    #: the analytic simulator (``spherevs.measurement``) images it exactly
    analytic_image = True

    @property
    def bounding_radius(self):
        """Radius of the smallest sphere centred at the origin that holds the target, m."""
        return self.radius

    def validate(self):
        if not (isinstance(self.radius, (int, float)) and math.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"target.radius must be > 0, got {self.radius!r}")
        return self


def default_marks(kind, radius):
    """Marks used when a scenario gives none: P1 = (0, 0, -R) (facing a camera on the -z side) and
    P2 = R (0, sin 50 deg, -cos 50 deg) (special), or P3 = P1 + (R/2)(1, 0, 0) (CC)."""
    P1 = [0.0, 0.0, -radius]
    if kind == "special":
        a = math.radians(50.0)
        return [P1, [0.0, radius * math.sin(a), -radius * math.cos(a)]]
    return [P1, [radius / 2, 0.0, -radius]]


def _as_marks(marks):
    """Marks as a float array when they convert (else as given, for ``validate`` to name them)."""
    try:
        return np.array(marks, dtype=float)
    except (TypeError, ValueError):
        return marks


def _valid_number(x):
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool) and math.isfinite(x) \
        and x > 0


@dataclass(frozen=True)
class _Marked(Sphere):
    marks: np.ndarray = field(default=None)

    def __post_init__(self):
        # the scenario files' default marks when none are given (``default_marks``), as arrays
        if self.marks is None and _valid_number(self.radius):
            object.__setattr__(self, "marks", np.array(default_marks(self.kind, float(self.radius))))
        elif self.marks is not None:
            object.__setattr__(self, "marks", _as_marks(self.marks))

    def validate(self):
        super().validate()
        R = self.radius
        m = self.marks
        if m is None or np.shape(m) != (2, 3) or not np.all(np.isfinite(m)):
            raise ValueError(f"target.marks: expected two marks [[x, y, z], [x, y, z]] (m), got {m!r}")
        for i, on in enumerate(self.on_surface):
            if on and abs(np.linalg.norm(m[i]) - R) > 1e-6 * R:
                raise ValueError(f"target.marks: {self.mark_names[i]} = {m[i].tolist()} is not on the sphere "
                                 f"(|P| = {np.linalg.norm(m[i]):.9g} m, R = {R:g} m)")
        if np.linalg.norm(m[1] - m[0]) < 1e-9 * R:
            raise ValueError("target.marks: the two marks coincide")
        return self


@dataclass(frozen=True)
class CCTarget(_Marked):
    """Cowan-Chang target: a sphere with P1 on its surface and a tangent vector P1P3 (OP1 perpendicular to P1P3).

    ``CCTarget(radius)`` has the scenario files' default marks (:func:`default_marks`)."""

    kind = "cc"
    mark_names: tuple = ("P1", "P3")
    on_surface: tuple = (True, False)

    def validate(self):
        super().validate()
        P1, P3 = self.marks
        d = P3 - P1
        if abs(P1 @ d) > 1e-6 * self.radius * np.linalg.norm(d):
            raise ValueError(f"target.marks: P1P3 is not tangent to the sphere at P1 "
                             f"(OP1 . P1P3 = {P1 @ d:.3g})")
        return self


@dataclass(frozen=True)
class SpecialSphere(_Marked):
    """Special sphere: a sphere with two points P1, P2 on its surface.

    ``SpecialSphere(radius)`` has the scenario files' default marks (:func:`default_marks`)."""

    kind = "special"
    mark_names: tuple = ("P1", "P2")
    on_surface: tuple = (True, True)


def _surface_scale(axes, p):
    """``sqrt((x/a)^2 + (y/b)^2 + (z/c)^2)`` of points ``p`` ``(..., 3)``: 1 on the ellipsoid's surface."""
    return np.sqrt(np.sum((np.asarray(p, float) / np.asarray(axes, float)) ** 2, -1))


def default_ellipsoid_marks(semi_axes):
    """Marks of an ellipsoid when a scenario gives none: P1 = (0, 0, -c) (facing a camera on the -z side)
    and P2 on the surface, in the y-z plane, 40 deg from P1 as seen from the centre:
    ``P2 = k (0, sin 40 deg, -cos 40 deg)`` with ``k`` putting it on the surface."""
    a, b, c = (float(x) for x in semi_axes)
    th = math.radians(40.0)
    u = np.array([0.0, math.sin(th), -math.cos(th)])
    P2 = u / float(_surface_scale((a, b, c), u))
    return [[0.0, 0.0, -c], P2.tolist()]


@dataclass(frozen=True)
class Ellipsoid:
    """A non-spherical target: the ellipsoid ``(x/a)^2 + (y/b)^2 + (z/c)^2 = 1`` of the target frame, with
    two marks P1, P2 on its surface (treated as the special sphere's by the controller).

    The controller models it as a sphere (the method's robustness to a wrong model, the paper's
    Fig 19); ``radius`` (the mean semi-axis) is its nominal scale, ``bounding_radius`` (the largest)
    the radius of the smallest centred sphere that holds it. Only the image loop (the renderer) can
    image it: ``analytic_image`` is False.

    Parameters
    ----------
    semi_axes : tuple of 3 float
        ``(a, b, c)``, m, along the target frame's x, y, z axes.
    marks : ndarray, shape (2, 3), optional
        P1, P2 in the target frame, m, on the surface (to 1e-6 in ``sqrt((x/a)^2 + ...)``); default
        :func:`default_ellipsoid_marks` (as in scenario files).
    """

    semi_axes: tuple
    marks: np.ndarray = field(default=None)
    kind = "ellipsoid"
    mark_names: tuple = ("P1", "P2")
    on_surface: tuple = (True, True)
    analytic_image = False

    def __post_init__(self):
        # the scenario files' default marks when none are given (``default_ellipsoid_marks``)
        ax = self.semi_axes
        if self.marks is None:
            if (isinstance(ax, (list, tuple, np.ndarray)) and len(ax) == 3
                    and all(_valid_number(x) for x in ax)):
                object.__setattr__(self, "marks", np.array(default_ellipsoid_marks(ax)))
        else:
            object.__setattr__(self, "marks", _as_marks(self.marks))

    @property
    def radius(self):
        """Mean semi-axis, m."""
        return float(np.mean(np.asarray(self.semi_axes, float)))

    @property
    def bounding_radius(self):
        """Largest semi-axis, m."""
        return float(np.max(np.asarray(self.semi_axes, float)))

    def validate(self):
        ax = self.semi_axes
        if (not isinstance(ax, (list, tuple, np.ndarray)) or len(ax) != 3
                or not all(isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)
                           for x in ax)):
            raise ValueError(f"target.semi_axes: expected three semi-axes [a, b, c] (m), got {ax!r}")
        arr = np.array(ax, dtype=float)
        if not (np.all(np.isfinite(arr)) and np.all(arr > 0)):
            raise ValueError(f"target.semi_axes must be finite and > 0, got {ax!r}")
        m = self.marks
        if m is None or np.shape(m) != (2, 3) or not np.all(np.isfinite(m)):
            raise ValueError(f"target.marks: expected two marks [[x, y, z], [x, y, z]] (m), got {m!r}")
        for i in range(2):
            q = float(_surface_scale(arr, m[i]))
            if abs(q - 1.0) > 1e-6:
                raise ValueError(f"target.marks: {self.mark_names[i]} = {np.asarray(m[i]).tolist()} is not on the "
                                 f"ellipsoid (sqrt((x/a)^2 + (y/b)^2 + (z/c)^2) = {q:.9g}, expected 1)")
        if np.linalg.norm(m[1] - m[0]) < 1e-9 * float(arr.mean()):
            raise ValueError("target.marks: the two marks coincide")
        return self


_KINDS = {"sphere": Sphere, "cc": CCTarget, "special": SpecialSphere, "ellipsoid": Ellipsoid}


def _ellipsoid_from_config(cfg):
    if "radius" in cfg:
        raise ValueError("target.radius: an ellipsoid is given by semi_axes = [a, b, c] (its radius is their mean)")
    if "semi_axes" not in cfg:
        raise ValueError("target.semi_axes: missing (an ellipsoid needs semi_axes = [a, b, c], m)")
    ax = cfg.pop("semi_axes")
    marks = cfg.pop("marks", None)
    if cfg:
        raise ValueError(f"target.{sorted(cfg)[0]}: unknown key")
    if not isinstance(ax, (list, tuple)):
        raise ValueError(f"target.semi_axes: expected three semi-axes [a, b, c] (m), got {ax!r}")
    try:                                           # the semi-axes first (the default marks need them)
        Ellipsoid(tuple(ax), marks=None).validate()
    except ValueError as exc:
        if str(exc).startswith("target.semi_axes"):
            raise
    axes = tuple(float(x) for x in ax)
    if marks is None:
        marks = default_ellipsoid_marks(axes)
    try:
        arr = np.array(marks, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"target.marks: expected two marks [[x, y, z], [x, y, z]] (m), got {marks!r}") from None
    return Ellipsoid(axes, marks=arr).validate()


def target_from_config(cfg):
    """Target from a ``[target]`` table; ``ValueError`` naming the bad field."""
    cfg = dict(cfg)
    kind = cfg.pop("kind", "sphere")
    if not isinstance(kind, str) or kind not in _KINDS:
        raise ValueError(f"target.kind: unknown kind {kind!r} (expected one of {sorted(_KINDS)})")
    if kind == "ellipsoid":
        return _ellipsoid_from_config(cfg)
    if "semi_axes" in cfg:
        raise ValueError(f"target.semi_axes: only an ellipsoid has semi-axes (kind = 'ellipsoid'), not {kind!r}")
    if "radius" not in cfg:
        raise ValueError("target.radius: missing")
    r = cfg.pop("radius")
    if isinstance(r, bool) or not isinstance(r, (int, float)):
        raise ValueError(f"target.radius must be a number, got {r!r}")
    marks = cfg.pop("marks", None)
    if cfg:
        raise ValueError(f"target.{sorted(cfg)[0]}: unknown key")
    if kind == "sphere":
        if marks is not None:
            raise ValueError("target.marks: a plain sphere has no marks (use kind 'cc' or 'special')")
        return Sphere(float(r)).validate()
    Sphere(float(r)).validate()
    if marks is None:
        marks = default_marks(kind, float(r))
    try:
        arr = np.array(marks, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"target.marks: expected two marks [[x, y, z], [x, y, z]] (m), got {marks!r}") from None
    return _KINDS[kind](float(r), marks=arr).validate()
