"""Shared builders for tests."""
import copy

import numpy as np

PERSPECTIVE = {"model": "perspective", "px": 800.0, "py": 800.0, "u0": 320.0, "v0": 240.0,
               "width": 640, "height": 480}


def pose(x, y, z):
    return [[1, 0, 0, x], [0, 1, 0, y], [0, 0, 1, z], [0, 0, 0, 1]]


def scenario_dict(camera=None, radius=0.02, start=(0.1, -0.08, 0.48), goal=(0.0, 0.0, 0.3), **control):
    d = {"camera": copy.deepcopy(camera or PERSPECTIVE), "target": {"kind": "sphere", "radius": radius},
         "control": {"features": "s", "gain": 0.5, "radius_estimate": radius, "period": 0.04,
                     "iterations": 100},
         "start": {"cMo": pose(*start)}, "goal": {"cMo": pose(*goal)}}
    d["control"].update(control)
    return d


def mark_codes(cam, half=(0.3, 0.2), n=4000, seed=1, R=0.02):
    """Random marks near a sphere (on its surface or off it) seen by ``cam``: the visibility codes of
    ``measurement.mark_visibility`` and of the compiled ``fast6._mark_code``, and the last pixel the
    compiled one wrote with the NumPy projection of that mark: ``(want, got, uv, cam.project(P[-1]))``."""
    from spherevs import fast, fast6
    from spherevs.measurement import mark_visibility
    fast6._get()
    rng = np.random.default_rng(seed)
    O = np.stack([rng.uniform(-half[0], half[0], n), rng.uniform(-half[1], half[1], n),
                  rng.uniform(-0.1, 0.6, n)], 1)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    on = rng.uniform(size=n) < 0.5
    P = O + R * u * np.where(on, 1.0, rng.uniform(1.0, 2.0, n))[:, None]     # on the sphere, or off it
    want = np.array([mark_visibility(cam, O[i], R, P[i][None], [bool(on[i])])[0] for i in range(n)])
    uv = np.zeros(2)
    mark_code = fast.python_callable(fast6._mark_code)
    camv = fast.camera_vector(cam)
    got = np.array([mark_code(P[i], O[i, 0], O[i, 1], O[i, 2], R, int(on[i]), camv, uv) for i in range(n)])
    with np.errstate(all="ignore"):
        return want, got, uv, cam.project(P[-1])


def constrained_share(scenario, starts, params=None):
    """The NumPy path's traced runs and the fraction of their steps where the classical twist broke a
    row (the QP was solved)."""
    from spherevs import control_qp as cq
    from spherevs.simulation import run_batch
    real, seen = cq.solve_velocity_qp, []

    def spy(*a, **kw):
        sol = real(*a, **kw)
        seen.append(sol.status != "unconstrained")
        return sol
    cq.solve_velocity_qp = spy
    try:
        res = run_batch(scenario, starts, params, record="trace", compiled=False)
    finally:
        cq.solve_velocity_qp = real
    return res, float(np.mean(seen))


def approaching_frames(camera, radius, t0_ns, n, lost_at, dx, dt_ns):
    """``n`` stamped frames ``(ns, image)`` of a ball rendered by ``camera`` coming 1 cm closer per frame
    (and ``dx`` m sideways), an empty frame at ``lost_at``; the stamps ``t0 + k dt + k^2 ms`` (an uneven
    frame rate)."""
    from spherevs.imaging.render import render
    out = []
    for k in range(n):
        M = np.eye(4)
        M[:3, 3] = (0.04 - dx * k, 0.02, 0.42 - 0.01 * k)
        img = np.zeros((camera.height, camera.width), np.uint8) if k == lost_at else render(camera, M, radius)
        out.append((t0_ns + k * dt_ns + k * k * 1_000_000, img))
    return out
