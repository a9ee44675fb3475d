"""spherevs: visual servoing from spherical targets with a spherical projection model.

Tatsambon Fomena & Chaumette, IEEE T-RO 25(4) 2009. See the README for the architecture.
"""
from . import cameras, control, features, geometry, projection
from .cameras import FisheyeCamera, PerspectiveCamera, UnifiedCamera
from .scenario import Scenario, ScenarioError, load_scenario, scenario_from_dict
from .simulation import Simulation
from .targets import Sphere

__version__ = "0.1.0"
__all__ = ["cameras", "control", "features", "geometry", "projection", "FisheyeCamera",
           "PerspectiveCamera", "UnifiedCamera", "Scenario", "ScenarioError", "load_scenario",
           "scenario_from_dict", "Simulation", "Sphere"]
