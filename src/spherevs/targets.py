"""Targets: the sphere (later issues add the CC target and the special sphere)."""
from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Sphere", "target_from_config"]


@dataclass(frozen=True)
class Sphere:
    """A sphere of radius ``radius`` (m) centred at the origin of the target frame."""

    radius: float
    kind = "sphere"

    def validate(self):
        if not (isinstance(self.radius, (int, float)) and math.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"target.radius must be > 0, got {self.radius!r}")
        return self


_KINDS = {"sphere": Sphere}


def target_from_config(cfg):
    """Target from a ``[target]`` table; ``ValueError`` naming the bad field."""
    cfg = dict(cfg)
    kind = cfg.pop("kind", "sphere")
    if kind not in _KINDS:
        raise ValueError(f"target.kind: unknown kind {kind!r} (expected one of {sorted(_KINDS)})")
    if "radius" not in cfg:
        raise ValueError("target.radius: missing")
    r = cfg.pop("radius")
    if cfg:
        raise ValueError(f"target.{sorted(cfg)[0]}: unknown key")
    if isinstance(r, bool) or not isinstance(r, (int, float)):
        raise ValueError(f"target.radius must be a number, got {r!r}")
    return _KINDS[kind](float(r)).validate()
