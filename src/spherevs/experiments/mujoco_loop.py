"""Rows of the reproduction closed through MuJoCo's images (a renderer spherevs did not write).

Two set-ups, each closed through MuJoCo images of a lit room with shadows (``[images] renderer =
"mujoco"``, :mod:`spherevs.imaging.mujoco_render`) and measured from pixels by
:func:`spherevs.imaging.measure`:

* Fig 7 (perspective camera, ping-pong ball R = 2 cm, s, lambda = 0.5, T = 0.04 s; the set-up of
  :func:`spherevs.experiments.setups.fig7`), the room ``"textured"`` (checkered floor, walls, two
  spot lights casting shadows);
* a Table-I-like six-DOF set-up (the CC target of :mod:`spherevs.experiments.table1`, R = 3 cm,
  sn, goal 0.5 m ahead, a start 0.7 m away, 35 deg off the goal's axis and rolled 30 deg, above the
  ball; lambda = 0.5 instead of Table I's 0.1 to keep the number of rendered frames small), the
  room ``"uniform"`` (plain walls and floor, the same lights and shadows): looking down at the
  checkered floor, today's detector (Otsu on the whole image) loses the ball in 1 to 2 of 13 frames
  of this path in the textured room and 3 of 13 in the cluttered one.

Each run stops at ``|e| <= 1e-3 |e_0|`` (Table I's success test). Detection statistics: every frame
of a run is measured before it is used and a lost frame stops the run, so "frames measured ok /
frames rendered" comes from the run's length and status; on top of that, every ``DETECTION_EVERY``-th
pose of the run is rendered again in the textured and in the cluttered room (boxes and cylinders,
seed 0) and measured, with the error of s against the true pose.
"""
from __future__ import annotations

import copy
import math

import numpy as np

from ..geometry import thetau
from . import setups
from .claims import claim
from .table1 import Table1Config, table1_scenario_dict

__all__ = ["claims_mujoco", "fig7_mujoco", "sixdof_mujoco", "detection_along", "load", "run", "DETECTION_EVERY"]

#: every how many poses of a run the detection is re-checked in each room
DETECTION_EVERY = 10
STOP_RELATIVE = 1e-3


def _images(room="textured"):
    return {"renderer": "mujoco", "background": room, "background_seed": 0}


def fig7_mujoco(room="textured"):
    """Fig 7's scenario dictionary closed through MuJoCo images."""
    d = setups.fig7()
    d["control"]["stop_relative"] = STOP_RELATIVE
    d["images"] = _images(room)
    return d


def _look_at(centre, roll_deg, tilt_deg=4.0):
    """``cMo`` of a camera at ``centre`` (target frame, m) looking at the target's centre, its image
    rolled by ``roll_deg`` and the ball off the image centre by ``tilt_deg``."""
    z = -np.asarray(centre, float) / np.linalg.norm(centre)
    up = np.array([0.0, -1.0, 0.0])                                # the room's up is the target's -y
    x = np.cross(-up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    oRc = np.column_stack([x, y, z])
    a, t = math.radians(roll_deg), math.radians(tilt_deg)
    roll = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    tilt = np.array([[math.cos(t), 0, math.sin(t)], [0, 1, 0], [-math.sin(t), 0, math.cos(t)]])
    oRc = oRc @ roll @ tilt
    M = np.eye(4)
    M[:3, :3] = oRc.T
    M[:3, 3] = -oRc.T @ np.asarray(centre, float)
    return M


def sixdof_mujoco(room="uniform"):
    """A Table-I-like six-DOF scenario dictionary (CC target, sn) closed through MuJoCo images."""
    cfg = Table1Config(gain=0.5)
    d = table1_scenario_dict(cfg, "sn")
    off, az = math.radians(35.0), math.radians(-60.0)              # az < 0: above the ball (target -y)
    c = 0.7 * np.array([math.sin(off) * math.cos(az), math.sin(off) * math.sin(az), -math.cos(off)])
    d["start"] = {"cMo": _look_at(c, 30.0).tolist()}
    d["control"]["iterations"] = 1500
    d["images"] = _images(room)
    return d


def detection_along(scenario, cMo, room, every=DETECTION_EVERY):
    """Re-render every ``every``-th pose of ``cMo`` ``(K, 4, 4)`` in ``room`` and measure it.

    Returns
    -------
    ok, total : int
        Frames measured ``ok``, frames rendered.
    worst : float
        Largest ``|s - O/R| / |O/R|`` over the frames measured ok (nan if none).
    reasons : dict
        Lost reasons and their counts.
    """
    import dataclasses

    from ..imaging import measure
    from ..imaging.mujoco_render import render_mujoco
    from ..scenario import split_image_options
    from ..imaging.measure import MeasureOptions
    from ..imaging.render import RenderOptions
    cfg = {k: v for k, v in (scenario.images_config or {}).items() if k != "renderer"}
    ro, mo = split_image_options({**cfg, "background": room}, RenderOptions, MeasureOptions)
    tg = scenario.target
    m = len(tg.mark_names) if tg.mark_names else 0
    mo = dataclasses.replace(mo, marks=m, mark_on_surface=tuple(tg.on_surface) if m else None)
    idx = list(range(0, len(cMo), every))
    ok, worst, reasons = 0, float("nan"), {}
    for i in idx:
        res = measure(render_mujoco(scenario.camera, cMo[i], tg, ro, frame=i), scenario.camera, None, mo)
        if res.ok:
            ok += 1
            s = cMo[i][:3, 3] / tg.radius
            err = float(np.linalg.norm(res.s - s) / np.linalg.norm(s))
            worst = err if not (worst >= err) else worst
        else:
            reasons[res.reason] = reasons.get(res.reason, 0) + 1
    return ok, len(idx), worst, reasons


def load(d):
    """The validated scenario of ``d`` (its warnings silenced)."""
    import warnings

    from ..scenario import scenario_from_dict
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return scenario_from_dict(d)


def run(d):
    """``(scenario, result)`` of the scenario dictionary ``d``."""
    from ..simulation import Simulation
    sc = load(d)
    return sc, Simulation(sc).run()


def _figure(out, name, runs):
    """|e| against the iteration, and the first and last MuJoCo frames, of each run."""
    from matplotlib.figure import Figure

    from ..fileio import savefig_atomic
    from ..imaging.mujoco_render import render_mujoco
    from ..imaging.render import RenderOptions
    fig = Figure(figsize=(12, 3.6 * len(runs)))
    for j, (title, sc, r) in enumerate(runs):
        ax = fig.add_subplot(len(runs), 3, 3 * j + 1)
        ax.semilogy(r.k, r.error_norm())
        ax.set_xlabel("iteration")
        ax.set_ylabel("|e|")
        ax.set_title(title, fontsize=9)
        ro = RenderOptions(background=sc.images_config.get("background", "textured"))
        for c, (lab, M) in enumerate((("first frame", r.cMo[0]), ("last frame", r.cMo[-1]))):
            a = fig.add_subplot(len(runs), 3, 3 * j + 2 + c)
            a.imshow(render_mujoco(sc.camera, M, sc.target, ro), cmap="gray", vmin=0, vmax=255)
            a.set_title(f"MuJoCo, {lab}", fontsize=9)
            a.axis("off")
    fig.tight_layout()
    path = out / name
    savefig_atomic(fig, path, dpi=80)
    return path.name


def _row(key, title, paper, sc, r, out, six_dof):
    en = r.error_norm()
    n_frames = len(r.k) + 1                                        # the goal image, then one per iteration
    ok_frames = n_frames - (1 if r.status == "target_lost" else 0)
    pos = float(np.linalg.norm(r.o[-1] - sc.goal_cMo[:3, 3]))
    rot = float(np.degrees(np.linalg.norm(thetau(r.cMo[-1][:3, :3] @ sc.goal_cMo[:3, :3].T))))
    stats = []
    for room in dict.fromkeys((sc.images_config.get("background", "uniform"), "textured", "cluttered")):
        ok, tot, worst, why = detection_along(sc, r.cMo, room)
        w = f", worst |s| error {worst:.1e}" if ok else ""
        lost = (", lost: " + ", ".join(f"{k} x{v}" for k, v in sorted(why.items()))) if why else ""
        stats.append(f"{room} room {ok}/{tot} measured ok{w}{lost}")
    # the position of the ball in the camera frame (s); six DOF: the rotation too (3 features do not fix it)
    meas = {"status": r.status, "iterations": int(len(en) - 1), "error_start": float(en[0]),
            "error_end": float(en[-1]), "ball_position_error_m": pos,
            "frames_measured_ok": int(ok_frames), "frames": int(n_frames),
            "detection_every_pose": int(DETECTION_EVERY), "detection_rooms": "; ".join(stats)}
    crit = [{"of": "status", "equals": "converged"}, {"of": "ball_position_error_m", "high": 5e-3}]
    if six_dof:
        meas["rotation_error_deg"] = rot
        crit.append({"of": "rotation_error_deg", "high": 0.5})
    fig = _figure(out, f"{key}.png", [(title, sc, r)])
    return claim(key, "VI (images)", "Fig 7" if not six_dof else "Table I", f"{title} closed through MuJoCo "
                 "images (a renderer spherevs did not write; lit room, shadows), measured from pixels",
                 paper, meas, crit, partly_if_fails=False,
                 why=None if r.status == "converged" else "the loop from MuJoCo's images did not converge",
                 figure_file=fig)


def claims_mujoco(out, quick=False):
    """The MuJoCo rows (empty when MuJoCo cannot render here: the reason is in the warning; not run
    in the quick subset)."""
    import pathlib
    import warnings

    from ..imaging.mujoco_render import mujoco_available
    if quick:
        return []
    ok, why = mujoco_available()
    if not ok:
        warnings.warn(f"MuJoCo rows skipped: {why}", stacklevel=2)
        return []
    out = pathlib.Path(out)
    rows = []
    sc, r = run(copy.deepcopy(fig7_mujoco()))
    rows.append(_row("fig7_mujoco", "Fig 7 (perspective camera, ping-pong ball, s, R^ = R)",
                     "s converges with exponentially decreasing error and a straight camera path", sc, r, out,
                     False))
    sc, r = run(copy.deepcopy(sixdof_mujoco()))
    rows.append(_row("sixdof_cc_sn_mujoco", "Table-I-like six DOF (CC target R = 3 cm, sn, lambda = 0.5)",
                     "sn converges from Table I's starts (six DOF, CC target)", sc, r, out, True))
    return rows
