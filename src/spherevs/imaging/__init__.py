"""Images in the loop: a ray-casting renderer, measurement of s (and marks) from pixels, camera
calibration import, command-line helpers and benchmarks.

* :mod:`.render` -- ``render(camera, cMo, target, RenderOptions(...)) -> uint8 image``
* :mod:`.measure` -- ``measure(image, camera, radius, MeasureOptions(...)) -> BallMeasurement``
* :mod:`.calibration_io` -- ``load_camera(path)`` for spherevs TOML, OpenCV, Kalibr and ViSP files
* :mod:`.commands` -- ``measure_command`` and ``track_command`` (plain functions for the CLI)
* :mod:`.bench` -- ``bench_imaging()``: render / measure timings next to ``cv2.moments``
* :mod:`.rays` -- per-camera ray tables and exact sub-pixel lifting, shared by render and measure

Note: the package attributes ``render`` and ``measure`` are the functions; import the modules' other
names with ``from spherevs.imaging.measure import MeasureOptions`` (``import spherevs.imaging.measure as m``
gives the function).
"""
from .render import Distractor, RenderOptions, Scene, render, truth
from .measure import BallMeasurement, MarkMeasurement, MeasureOptions, measure, LOST_REASONS
from .calibration_io import CalibrationError, load_camera

__all__ = ["Distractor", "RenderOptions", "Scene", "render", "truth", "BallMeasurement",
           "MarkMeasurement", "MeasureOptions", "measure", "LOST_REASONS", "CalibrationError",
           "load_camera"]
