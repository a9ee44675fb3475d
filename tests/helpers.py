"""Shared builders for tests."""
import copy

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
