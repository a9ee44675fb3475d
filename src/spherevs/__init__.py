"""spherevs: visual servoing from spherical targets with a spherical projection model.

Tatsambon Fomena & Chaumette, IEEE T-RO 25(4) 2009. See the README for the architecture.

The public names at the top level:

- targets: :class:`Sphere`, :class:`CCTarget`, :class:`SpecialSphere`, :class:`Ellipsoid` (their
  constructors have the scenario files' defaults: ``SpecialSphere(0.02)`` carries the default marks);
- cameras: :class:`PerspectiveCamera`, :class:`UnifiedCamera`, :class:`FisheyeCamera`,
  :class:`DoubleSphereCamera`, :class:`EUCMCamera` (the last three on the contour route: :class:`ContourCamera`);
- scenarios and runs: :func:`load_scenario`, :func:`scenario_from_dict`, :class:`Scenario`,
  :class:`Simulation` (``Simulation(scenario).run()`` gives a result with ``plot_*`` methods);
- images (OpenCV needed, imported on first use): :func:`render`, :func:`measure`;
- poses from numpy, spatialmath, scipy or ViSP: :func:`as_pose` (see :mod:`spherevs.interop`).

- the streaming servo for a real camera (imported on first use): :class:`Servo`, :class:`Command`.

Importing spherevs selects no matplotlib backend and imports neither matplotlib nor OpenCV.
"""
from . import cameras, control, features, geometry, projection
from .cameras import (ContourCamera, DoubleSphereCamera, EUCMCamera, FisheyeCamera, PerspectiveCamera,
                      UnifiedCamera)
from .interop import as_pose
from .scenario import Scenario, ScenarioError, load_scenario, scenario_from_dict
from .simulation import RunResult, Simulation
from .targets import CCTarget, Ellipsoid, SpecialSphere, Sphere


def _version():
    try:
        from importlib.metadata import PackageNotFoundError, version
        try:
            return version("spherevs")
        except PackageNotFoundError:          # a source tree on sys.path, not installed
            pass
    except ImportError:                       # pragma: no cover
        pass
    return "0.1.0+unknown"


# names served on first use (they import OpenCV): module attribute -> (module, name)
_LAZY = {"render": ("spherevs.imaging.render", "render"), "measure": ("spherevs.imaging.measure", "measure"),
         "imaging": ("spherevs.imaging", None), "Servo": ("spherevs.servo", "Servo"),
         "Command": ("spherevs.servo", "Command")}


def __getattr__(name):
    if name == "__version__":                 # importlib.metadata costs an import: on first use
        v = globals()["__version__"] = _version()
        return v
    if name in _LAZY:
        import importlib
        mod, attr = _LAZY[name]
        try:
            m = importlib.import_module(mod)
        except ModuleNotFoundError as exc:
            if exc.name != "cv2":
                raise
            raise ModuleNotFoundError(f"spherevs.{name} needs OpenCV (any build): pip install 'spherevs[opencv]', "
                                      "or opencv-python / a system python3-opencv", name="cv2") from None
        value = m if attr is None else getattr(m, attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'spherevs' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY) | {"__version__"})


__all__ = ["__version__", "cameras", "control", "features", "geometry", "projection", "FisheyeCamera",
           "PerspectiveCamera", "UnifiedCamera", "Scenario", "ScenarioError", "load_scenario",
           "scenario_from_dict", "Simulation", "RunResult", "Sphere", "CCTarget", "SpecialSphere",
           "Ellipsoid", "as_pose", "render", "measure", "Servo", "Command", "DoubleSphereCamera", "EUCMCamera",
           "ContourCamera"]
