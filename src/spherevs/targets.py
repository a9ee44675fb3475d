"""Targets: the sphere, the CC target (a point and a tangent vector) and the special sphere (two points).

Marks are given in the target frame, whose origin is the sphere centre.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Sphere", "CCTarget", "SpecialSphere", "target_from_config", "default_marks"]


@dataclass(frozen=True)
class Sphere:
    """A sphere of radius ``radius`` (m) centred at the origin of the target frame."""

    radius: float
    kind = "sphere"
    marks = None
    mark_names: tuple = ()
    on_surface: tuple = ()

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


@dataclass(frozen=True)
class _Marked(Sphere):
    marks: np.ndarray = field(default=None)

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
    """Cowan-Chang target: a sphere with P1 on its surface and a tangent vector P1P3 (OP1 perpendicular to P1P3)."""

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
    """Special sphere: a sphere with two points P1, P2 on its surface."""

    kind = "special"
    mark_names: tuple = ("P1", "P2")
    on_surface: tuple = (True, True)


_KINDS = {"sphere": Sphere, "cc": CCTarget, "special": SpecialSphere}


def target_from_config(cfg):
    """Target from a ``[target]`` table; ``ValueError`` naming the bad field."""
    cfg = dict(cfg)
    kind = cfg.pop("kind", "sphere")
    if kind not in _KINDS:
        raise ValueError(f"target.kind: unknown kind {kind!r} (expected one of {sorted(_KINDS)})")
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
