"""The set-ups of the paper's 3-DOF results (Section VI-A to VI-C), as scenario dictionaries.

The paper gives gains, radii and error percentages but not the start and goal poses; those below
are ours (derivations §7.3 uses the same perspective ones).
"""
from __future__ import annotations

import copy

from ..scenario import scenario_from_dict

#: perspective camera of the simulations (px = py = 800, 640 x 480)
PERSPECTIVE = {"model": "perspective", "px": 800.0, "py": 800.0, "u0": 320.0, "v0": 240.0,
               "width": 640, "height": 480}
#: paracatadioptric camera (xi = 1): scale px (phi - xi) = 150 px, dead angle of 30 px radius
PARACATADIOPTRIC = {"model": "unified", "xi": 1.0, "phi": 1.5, "px": 300.0, "py": 300.0,
                    "u0": 320.0, "v0": 240.0, "width": 640, "height": 480, "dead_zone_radius": 30.0}

PING_PONG = 0.02      # Section VI-A: 2 cm radius ping-pong ball
POLYSTYRENE = 0.04    # Section VI-B: 4 cm radius polystyrene ball


def translation(x, y, z):
    """cMo for a target at (x, y, z) in the camera frame, no rotation."""
    return [[1, 0, 0, x], [0, 1, 0, y], [0, 0, 1, z], [0, 0, 0, 1]]


def make(camera, radius, start, goal, calibration_error=None, **control):
    """Scenario dictionary with a sphere target."""
    d = {"camera": copy.deepcopy(camera), "target": {"kind": "sphere", "radius": radius},
         "control": {"features": "s", "gain": 0.5, "radius_estimate": radius, "interaction": "current",
                     "period": 0.04, "iterations": 1500},
         "start": {"cMo": translation(*start)}, "goal": {"cMo": translation(*goal)}}
    d["control"].update(control)
    if calibration_error:
        d["calibration_error"] = dict(calibration_error)
    return d


# Section VI-A (Figs 7-10): perspective camera, ping-pong ball, lambda = 0.5
PERSP_START, PERSP_GOAL = (0.12, -0.08, 0.8), (0.0, 0.0, 0.4)
# Section VI-B (Figs 12-13): paracatadioptric camera, 4 cm ball, lambda = 0.1
PARA_START, PARA_GOAL = (0.15, 0.30, 0.15), (0.30, 0.0, 0.05)
# Section VI-C (Fig 14): start and goal images are each other's mirror image through the centre
MIRROR_GOAL = (0.30, 0.10, 0.05)
MIRROR_START = (-0.30, -0.10, 0.05)


def fig7(**kw):
    return make(PERSPECTIVE, PING_PONG, PERSP_START, PERSP_GOAL, **kw)


def fig8():
    return fig7(radius_estimate=10 * PING_PONG)


def fig9():
    return fig7(radius_estimate=0.1 * PING_PONG, iterations=4000)


#: Fig 10: +35% px, -47% py, -25% u0, +57% v0
FIG10_ERRORS = {"px": 0.35, "py": -0.47, "u0": -0.25, "v0": 0.57}


def fig10():
    return fig7(calibration_error=FIG10_ERRORS)


def fig10_px_negative():
    """p^x = -0.25 px (<= 0): the paper observes divergence."""
    return fig7(calibration_error={"px": -1.25}, iterations=600)


def fig12(**kw):
    return make(PARACATADIOPTRIC, POLYSTYRENE, PARA_START, PARA_GOAL, gain=0.1, iterations=2500, **kw)


def fig13():
    return fig12(radius_estimate=5 * POLYSTYRENE)


def fig14(features, dead_zone=True):
    cam = dict(PARACATADIOPTRIC)
    if not dead_zone:
        cam["dead_zone_radius"] = 0.0
    return make(cam, POLYSTYRENE, MIRROR_START, MIRROR_GOAL, features=features, iterations=800)


def scenario(d):
    return scenario_from_dict(d)
