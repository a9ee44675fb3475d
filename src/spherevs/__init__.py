"""spherevs: visual servoing from spherical targets with a spherical projection model.

Tatsambon Fomena & Chaumette, IEEE T-RO 25(4) 2009. See the README for the architecture.
"""
from . import cameras, control, features, geometry, projection
from .cameras import FisheyeCamera, PerspectiveCamera, UnifiedCamera
from .scenario import Scenario, ScenarioError, load_scenario, scenario_from_dict
from .simulation import Simulation
from .targets import Sphere

__version__ = "0.1.0"


def __getattr__(name):
    # ``spherevs.Servo`` (the streaming API) is imported on first use: it brings in the imaging stack.
    if name == "Servo":
        from .servo import Servo
        return Servo
    raise AttributeError(f"module 'spherevs' has no attribute {name!r}")
__all__ = ["cameras", "control", "features", "geometry", "projection", "FisheyeCamera",
           "PerspectiveCamera", "UnifiedCamera", "Scenario", "ScenarioError", "load_scenario",
           "scenario_from_dict", "Simulation", "Sphere", "Servo"]
