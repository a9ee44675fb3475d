"""Rows of the reproduction closed through MuJoCo's images (a renderer spherevs did not write).

Three set-ups, each closed through MuJoCo images of a lit room with shadows (``[images] renderer =
"mujoco"``, :mod:`spherevs.imaging.mujoco_render`) and measured from pixels by
:func:`spherevs.imaging.measure`:

* Fig 7 (perspective camera, ping-pong ball R = 2 cm, s; the set-up of
  :func:`spherevs.experiments.setups.fig7`);
* a Table-I-like six-DOF set-up (the CC target of :mod:`spherevs.experiments.table1`, R = 3 cm,
  sn, goal 0.5 m ahead, a start 0.7 m away, 35 deg off the goal's axis and rolled 30 deg, above the
  ball), the camera flying freely;
* the same six-DOF set-up with the camera carried by the shipped UR5 (:class:`spherevs.plants.ArmPlant`,
  pinocchio's kinematics, the camera 5 cm in front of the flange): the twist becomes joint
  velocities ``q_dot = J(q)^+ v`` (plants (P1), (P2)), the joints move, and MuJoCo renders the scene
  from the camera pose of the arm's forward kinematics ``wMc(q)``; a step the arm cannot follow
  (joint limit, singularity) ends the run.

All three use ``lambda T = 0.1`` per frame (``lambda = 2.5``, T = 0.04 s; Fig 7 has 0.02 and Table I
0.004) so that a run is about 70 rendered frames; the six-DOF ones saturate the twist at 0.25 m/s
and 0.5 rad/s (the UR5's joints follow it within their velocity limits).

Rooms: each row's loop is closed in the ``"cluttered"`` room (:data:`ROOM_ORDER`: boxes, cylinders,
a shelf and a table; two spot lights from above, the key one casting shadows, and the camera's
headlight); the row reports the room it ran in, and a loop that loses the ball there is reported as
not converged (status, frame, reason). :func:`run_in_rooms` closes a loop in several rooms in turn
(until one converges), every attempt kept for the row. The other rooms (``"textured"``: checkered
floor and walls; ``"uniform"``: plain walls and floor) are used for the detection statistics.

Each run stops at ``|e| <= 1e-3 |e_0|`` (Table I's success test). Detection statistics: every frame
of a run is measured before it is used and a lost frame stops the run, so "frames measured ok /
frames rendered" comes from the run's length and status; on top of that, every ``DETECTION_EVERY``-th
pose of the run is rendered again in each other room and measured, with the error of s against the
true pose and the frames lost.
"""
from __future__ import annotations

import copy
import math

import numpy as np

from ..geometry import thetau
from . import setups
from .claims import claim
from .table1 import Table1Config, table1_scenario_dict

__all__ = ["claims_mujoco", "fig7_mujoco", "sixdof_mujoco", "detection_along", "load", "run", "DETECTION_EVERY",
           "ROOM_ORDER", "UR5_PLANT"]

#: every how many poses of a run the detection is re-checked in each other room
DETECTION_EVERY = 5
STOP_RELATIVE = 1e-3
#: lambda (1/s): lambda T = 0.1 per frame at T = 0.04 s
GAIN = 2.5
#: the six-DOF twist saturation (m/s, rad/s)
SIX_DOF_SATURATION = (0.25, 0.5)
#: the rooms each row's loop is closed in, in turn until one converges
ROOM_ORDER = ("cluttered",)
#: the arm of the UR5 row: the shipped UR5, an elbow-up configuration, the camera 5 cm along the flange's z
UR5_PLANT = {"kind": "arm", "urdf": "ur5", "q0": [0.0, -1.9, 1.9, -1.57, -1.57, 0.0],
             "eMc": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.05], [0, 0, 0, 1]]}


def _images(room="textured"):
    return {"renderer": "mujoco", "background": room, "background_seed": 0}


def fig7_mujoco(room="cluttered"):
    """Fig 7's scenario dictionary closed through MuJoCo images (lambda = 2.5)."""
    d = setups.fig7()
    d["control"]["stop_relative"] = STOP_RELATIVE
    d["control"]["gain"] = GAIN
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


def sixdof_mujoco(room="cluttered", arm=False):
    """A Table-I-like six-DOF scenario dictionary (CC target, sn) closed through MuJoCo images; with
    ``arm``, the camera is carried by the UR5 (:data:`UR5_PLANT`)."""
    cfg = Table1Config(gain=GAIN)
    d = table1_scenario_dict(cfg, "sn")
    off, az = math.radians(35.0), math.radians(-60.0)              # az < 0: above the ball (target -y)
    c = 0.7 * np.array([math.sin(off) * math.cos(az), math.sin(off) * math.sin(az), -math.cos(off)])
    d["start"] = {"cMo": _look_at(c, 30.0).tolist()}
    d["control"]["iterations"] = 600
    d["control"]["max_linear_velocity"], d["control"]["max_angular_velocity"] = SIX_DOF_SATURATION
    if arm:
        d["plant"] = copy.deepcopy(UR5_PLANT)
    d["images"] = _images(room)
    return d


def _render_options(scenario, room):
    """The render and measure options of ``scenario``'s images in ``room`` (as the loop builds them,
    so that the loop's MuJoCo scene is reused)."""
    import dataclasses

    from ..imaging.measure import MeasureOptions
    from ..imaging.render import RenderOptions
    from ..scenario import split_image_options
    cfg = {k: v for k, v in (scenario.images_config or {}).items() if k != "renderer"}
    ro, mo = split_image_options({**cfg, "background": room}, RenderOptions, MeasureOptions)
    tg = scenario.target
    m = len(tg.mark_names) if tg.mark_names else 0
    return ro, dataclasses.replace(mo, marks=m, mark_on_surface=tuple(tg.on_surface) if m else None)


def detection_along(scenario, cMo, room, every=DETECTION_EVERY):
    """Re-render every ``every``-th pose of ``cMo`` ``(K, 4, 4)`` in ``room`` and measure it.

    Returns
    -------
    ok, total : int
        Frames measured ``ok``, frames rendered.
    worst : float
        Largest ``|s - O/R| / |O/R|`` over the frames measured ok (nan if none).
    reasons : dict
        Lost reasons and the indices of the poses lost with each.
    """
    from ..imaging import measure
    from ..imaging.mujoco_render import render_mujoco
    ro, mo = _render_options(scenario, room)
    tg = scenario.target
    ok, worst, reasons = 0, float("nan"), {}
    idx = list(range(0, len(cMo), every))
    for i in idx:
        res = measure(render_mujoco(scenario.camera, cMo[i], tg, ro, frame=i), scenario.camera, None, mo)
        if res.ok:
            ok += 1
            s = cMo[i][:3, 3] / tg.radius
            err = float(np.linalg.norm(res.s - s) / np.linalg.norm(s))
            worst = err if not (worst >= err) else worst
        else:
            reasons.setdefault(res.reason, []).append(i)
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


def run_in_rooms(d, rooms):
    """Close the loop of ``d`` in each room of ``rooms`` in turn until one converges.

    Returns
    -------
    list of (room, scenario, result)
        The attempts, the last one the row's loop.
    """
    out = []
    for room in rooms:
        e = copy.deepcopy(d)
        e["images"] = _images(room)
        sc, r = run(e)
        out.append((room, sc, r))
        if r.status == "converged":
            break
    return out


def _figure(out, name, runs):
    """|e| against the iteration, and the first and last MuJoCo frames, of each run."""
    import textwrap

    from matplotlib.figure import Figure

    from ..fileio import savefig_atomic
    from ..imaging.mujoco_render import render_mujoco
    fig = Figure(figsize=(12, 3.6 * len(runs)))
    for j, (title, room, sc, r) in enumerate(runs):
        ax = fig.add_subplot(len(runs), 3, 3 * j + 1)
        ax.semilogy(r.k, r.error_norm())
        ax.set_xlabel("iteration")
        ax.set_ylabel("|e|")
        ax.set_title(textwrap.fill(title, 60), fontsize=8)
        ro = _render_options(sc, room)[0]
        for c, (lab, M) in enumerate((("first frame", r.cMo[0]), ("last frame", r.cMo[-1]))):
            a = fig.add_subplot(len(runs), 3, 3 * j + 2 + c)
            a.imshow(render_mujoco(sc.camera, M, sc.target, ro), cmap="gray", vmin=0, vmax=255)
            a.set_title(f"MuJoCo, {room} room, {lab}", fontsize=9)
            a.axis("off")
    fig.tight_layout()
    path = out / name
    savefig_atomic(fig, path, dpi=80)
    return path.name


def _lost_text(why, n=6):
    """``reason x count (poses i, j, ...)`` for the lost frames of :func:`detection_along`."""
    def poses(ix):
        return ", ".join(str(i) for i in ix[:n]) + (", ..." if len(ix) > n else "")
    return ", ".join(f"{k} x{len(v)} (poses {poses(v)})" for k, v in sorted(why.items()))


def _attempt_text(room, r):
    n = len(r.k) + 1
    ok = n - (1 if r.status == "target_lost" else 0)
    why = f" ({r.reason})" if getattr(r, "reason", None) else ""
    return f"{room} room: {r.status}{why}, {ok}/{n} frames measured ok"


def _row(key, title, paper, attempts, out, six_dof, figure_label=None):
    """The claim of the last of ``attempts`` (``[(room, scenario, result)]``), the others reported."""
    room, sc, r = attempts[-1]
    en = r.error_norm()
    n_frames = len(r.k) + 1                                        # the goal image, then one per iteration
    ok_frames = n_frames - (1 if r.status == "target_lost" else 0)
    pos = float(np.linalg.norm(r.o[-1] - sc.goal_cMo[:3, 3]))
    rot = float(np.degrees(np.linalg.norm(thetau(r.cMo[-1][:3, :3] @ sc.goal_cMo[:3, :3].T))))
    stats = []
    for other in dict.fromkeys(("cluttered", "textured", "uniform") if six_dof else ("cluttered", "textured")):
        if other == room:
            continue
        ok, tot, worst, why = detection_along(sc, r.cMo, other)
        w = f", worst |s| error {worst:.1e}" if ok else ""
        lost = f", lost: {_lost_text(why)}" if why else ""
        stats.append(f"{other} room {ok}/{tot} measured ok{w}{lost}")
    arm = (sc.plant_config or {}).get("kind") == "arm"
    followed = "the arm could not follow a step" if r.status in ("joint_limit", "singular") else "every step followed"
    meas = {"room": room, "plant": f"UR5 arm (shipped URDF, pinocchio; q_dot = J^+ v, {followed})"
            if arm else "free-flying camera", "status": r.status, "iterations": int(len(en) - 1), "error_start": float(en[0]),
            "error_end": float(en[-1]), "ball_position_error_m": pos,
            "frames_measured_ok": int(ok_frames), "frames": int(n_frames)}
    if len(attempts) > 1:
        meas["loops_lost"] = "; ".join(_attempt_text(a[0], a[2]) for a in attempts[:-1])
    meas["detection_every_pose"] = int(DETECTION_EVERY)
    meas["detection_other_rooms"] = "; ".join(stats)
    crit = [{"of": "status", "equals": "converged"}, {"of": "ball_position_error_m", "high": 5e-3}]
    if six_dof:
        meas["rotation_error_deg"] = rot
        crit.append({"of": "rotation_error_deg", "high": 0.5})
    fig = _figure(out, f"{key}.png", [(title, room, sc, r)])
    lit = "lit room, shadows" + (", clutter" if room == "cluttered" else "")
    return claim(key, "VI (images)", "Fig 7" if not six_dof else "Table I", f"{title} closed through MuJoCo "
                 f"images (a renderer spherevs did not write; {lit}), measured from pixels",
                 paper, meas, crit, partly_if_fails=False,
                 why=None if r.status == "converged" else "the loop from MuJoCo's images did not converge",
                 figure_file=fig)


#: the rows: key, title, paper, scenario dictionary builder (of the room), six DOF
ROWS = (
    ("fig7_mujoco", "Fig 7 (perspective camera, ping-pong ball, s, R^ = R, lambda = 2.5)",
     "s converges with exponentially decreasing error and a straight camera path", fig7_mujoco, False),
    ("sixdof_cc_sn_mujoco", "Table-I-like six DOF (CC target R = 3 cm, sn, lambda = 2.5, saturated)",
     "sn converges from Table I's starts (six DOF, CC target)", sixdof_mujoco, True),
    ("sixdof_ur5_sn_mujoco", "Table-I-like six DOF on the UR5 (the arm carries the camera; CC target, sn, "
     "lambda = 2.5, saturated)", "sn converges from Table I's starts (six DOF, CC target)",
     lambda room: sixdof_mujoco(room, arm=True), True),
)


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
    for key, title, paper, make, six in ROWS:
        if six and key.startswith("sixdof_ur5"):
            import importlib.util
            if importlib.util.find_spec("pinocchio") is None:
                warnings.warn("MuJoCo UR5 row skipped: needs the extra 'robot' (pinocchio)", stacklevel=2)
                continue
        attempts = run_in_rooms(make(ROOM_ORDER[0]), ROOM_ORDER)
        rows.append(_row(key, title, paper, attempts, out, six))
    return rows
