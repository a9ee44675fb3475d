"""Start distributions of the campaigns: the scenario's own start, a box around it, or the Table I
cap (the paper does not publish its distribution; ours is stated in ``docs/derivations.md``).

This module sits below both the campaigns and the experiments: each draws its start poses here.
"""
from __future__ import annotations

import math

import numpy as np

from .geometry import exp_so3, inv_pose, make_pose
from .measurement import controller_measurement, image_marks, image_sphere, visibility
from .scenario import ScenarioError, feature_set_of

__all__ = ["TABLE1_START", "BOX_START", "draw_table1", "draw_box", "visible_starts", "draw_starts"]

#: Table I start distribution: camera on a cap of the given half-angle about the target's -z axis,
#: at a distance in [distance_min, distance_max] (m), any roll in [-roll_deg, roll_deg], the ball
#: anywhere in the image.
TABLE1_START = {"distance_min": 0.4, "distance_max": 0.9, "cap_half_angle_deg": 60.0, "roll_deg": 180.0}
#: Box start distribution: a uniform offset of the target within +-translation (m), the camera
#: turned about a random axis by up to rotation_deg.
BOX_START = {"translation": [0.05, 0.05, 0.1], "rotation_deg": 0.0}


def _min_rotation(a, b):
    """Smallest rotations taking unit vectors ``a`` to ``b`` ``(..., 3)``."""
    axis = np.cross(a, b)
    s = np.linalg.norm(axis, axis=-1)
    c = np.einsum("...i,...i->...", a, b)
    ang = np.arctan2(s, c)
    return exp_so3(np.where(s[..., None] > 1e-15, axis / np.maximum(s, 1e-300)[..., None], 0.0) * ang[..., None])


def draw_table1(rng, n, cam, distance_min, distance_max, cap_half_angle_deg, roll_deg):
    """``n`` poses ``cMo`` ``(n, 4, 4)`` of the Table I distribution (see :data:`TABLE1_START`)."""
    d = rng.uniform(distance_min, distance_max, n)
    cos_a = rng.uniform(np.cos(np.radians(cap_half_angle_deg)), 1.0, n)
    b = rng.uniform(0, 2 * np.pi, n)
    sin_a = np.sqrt(1 - cos_a ** 2)
    C = d[:, None] * np.stack([sin_a * np.cos(b), sin_a * np.sin(b), -cos_a], -1)   # camera centre, target frame
    ez = np.array([0.0, 0.0, 1.0])
    oRc = _min_rotation(ez, -C / d[:, None])                                          # look at the ball
    psi = np.radians(rng.uniform(-roll_deg, roll_deg, n))
    oRc = oRc @ exp_so3(psi[:, None] * ez)                                            # roll about the axis
    u = rng.uniform(0, cam.width - 1, n)
    v = rng.uniform(0, cam.height - 1, n)
    m = np.stack([(u - cam.u0) / cam.px, (v - cam.v0) / cam.py, np.ones(n)], -1)
    Q = _min_rotation(ez, m / np.linalg.norm(m, axis=-1, keepdims=True))              # ball at pixel (u, v)
    oRc = oRc @ np.swapaxes(Q, -1, -2)
    return inv_pose(make_pose(oRc, C))


def draw_box(rng, n, start_cMo, translation, rotation_deg):
    """``n`` poses around ``start_cMo`` (see :data:`BOX_START`)."""
    t = np.asarray(translation, float)
    rot = math.radians(float(rotation_deg))
    M = np.broadcast_to(start_cMo, (n, 4, 4)).copy()
    M[:, :3, 3] += rng.uniform(-1, 1, (n, 3)) * t
    ax = rng.standard_normal((n, 3))
    ax /= np.linalg.norm(ax, axis=1, keepdims=True)
    Rd = exp_so3(ax * rng.uniform(0, rot, n)[:, None])
    return make_pose(np.swapaxes(Rd, -1, -2)) @ M      # the camera turned by Rd


def visible_starts(scenario, cMo):
    """Mask ``(N,)`` of start poses whose sphere (and, for a six-DOF set, every mark) is visible
    with a valid eq-32 root."""
    cam, tg = scenario.camera, scenario.target
    ok = visibility(cam, cMo[:, :3, 3], tg.radius) == 0
    fs = feature_set_of(scenario)
    if fs.needs_marks:
        px, code = image_marks(cam, cMo, tg.radius, tg.marks, tg.on_surface)
        ok &= np.all(code == 0, axis=-1)
        with np.errstate(all="ignore"):
            hat = scenario.camera_hat
            s, _ = controller_measurement(image_sphere(cam, cMo[:, :3, 3], tg.radius), hat)
            ok &= fs.marks_valid(s, hat.lift(px)) < 0
    return ok


def draw_starts(start, scenario, rng, n):
    """``n`` start poses from the distribution ``start`` (a dict with ``kind`` = "scenario" | "box" |
    "table1" and that kind's parameters), visible at start (rejection sampling)."""
    kind = start["kind"]
    if kind == "scenario":
        return np.broadcast_to(scenario.start_cMo, (n, 4, 4)).copy()
    if kind == "table1":
        p = {k: start.get(k, v) for k, v in TABLE1_START.items()}
        draw = lambda m: draw_table1(rng, m, scenario.camera, **p)  # noqa: E731
    else:
        p = {k: start.get(k, v) for k, v in BOX_START.items()}
        draw = lambda m: draw_box(rng, m, scenario.start_cMo, **p)  # noqa: E731
    out, got = [], 0
    for _ in range(1000):
        cand = draw(4 * n)
        cand = cand[visible_starts(scenario, cand)]
        out.append(cand)
        got += len(cand)
        if got >= n:
            return np.concatenate(out)[:n]
    raise ScenarioError("start: fewer than 1 in 1000 draws is visible; widen the image or narrow the distribution")
