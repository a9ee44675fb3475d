"""The numba kernels compiled ahead of a job, or loaded from numba's disk cache when they are there.

A kernel that is not in the cache compiles on its first call, for up to half a minute, and two processes
that meet it at the same time both compile it (numba keeps no lock across processes). ``spherevs
reproduce`` runs its groups in two processes: left alone, both compile the image kernels at the start,
since each begins with a group of images. :func:`warm` runs tiny versions of what the groups do, so that
each process compiles one kind of kernel first (the worker the control kernels, the main process the
image kernels), once.
``tools/compile_times.py`` times the same stages (and ``make test`` fills the cache with them).

The stages take ``stage(name, fn)``, which calls ``fn()`` (and may time it).
"""
from __future__ import annotations

import importlib.util

import numpy as np


def control_stages(stage, classical=True, qp=True, step=False):
    """The classical (``classical``) and the QP law's (``qp``) batched kernels on two Table I starts,
    and (``step``) the single compiled QP step of ``spherevs bench``."""
    from ..scenario import feature_set_of
    from ..simulation import RunParams, goal_view, observe, run_batch
    from .table1 import Table1Config, draw_starts, table1_scenario
    cfg = Table1Config(runs=2, iterations=3)
    starts = draw_starts(cfg)
    if classical:
        stage("fast6 kernel (classical sn)", lambda: run_batch(table1_scenario(cfg, "sn"), starts))
    if not (qp or step):
        return
    sc = table1_scenario(cfg.replace(law="qp"), "sn").replace(control={"margin_px": 200.0})
    if qp:
        stage("fastqp kernel, free camera", lambda: run_batch(sc, starts))
    if step:
        from .. import fastqp
        from ..projection import pixel_moments
        ref, star = goal_view(sc, RunParams.of(sc, 1).camera_hat, 1)
        cMo = starts[0]
        img = observe(sc, cMo[None], True)
        c = sc.control
        stage("fastqp step (bench)", lambda: fastqp.qp_step(
            pixel_moments(cMo[:3, 3], sc.target.radius, sc.camera), img.marks[0], sc.camera_hat,
            feature_set_of(sc), ref[0], star.f[0], c.radius_estimate, c.gain_law, c, sc.target.on_surface))


def imaging_stages(stage, check=True):
    """Per camera of ``imaging.bench.BENCH_CAMERAS``: the render of a ball and of the CC target with two
    marks and noise, and the measure of the ball by the region route alone, by default (the limb
    check), of the CC target's two marks and by the contour route.

    Raises
    ------
    RuntimeError
        With ``check``, when one of these images is not measured (the kernels would be compiled, the
        pipeline broken: ``make test``'s compile step stops there).
    """
    from ..imaging.bench import BENCH_CAMERAS, R, bench_pose
    from ..imaging.measure import MeasureOptions, measure
    from ..imaging.render import RenderOptions, render
    from ..targets import CCTarget
    tg = CCTarget(R, marks=np.array([[0.0, 0.0, -R], [R / 2, 0.0, -R]])).validate()
    noisy = RenderOptions(noise_sigma=2.0)
    res = []
    for name, cam in BENCH_CAMERAS.items():
        M = bench_pose(cam)
        img, img_cc = [], []
        stage(f"{name}: render ball", lambda: img.append(render(cam, M, R)))
        stage(f"{name}: render CC, noise", lambda: img_cc.append(render(cam, M, tg, noisy)))
        for what, im, opt in (("ball, region route", img, MeasureOptions(limb=False)),
                              ("ball, default (limb)", img, MeasureOptions()),
                              ("CC, 2 marks", img_cc, MeasureOptions(marks=2)),
                              ("ball, contour route", img, MeasureOptions(route="contour", limb=False))):
            stage(f"{name}: measure {what}", lambda: res.append((name, what, measure(im[0], cam, R, opt))))
    bad = [f"{n} {w}: {r.reason}" for n, w, r in res if not r.ok]
    if bad and check:
        raise RuntimeError("not measured: " + "; ".join(bad))


def warm(kind, qp=True):
    """Compile the kernels of ``kind`` ("control": the classical law's and, with ``qp``, the QP law's;
    "imaging": render, measure, limb fit) or load them from numba's cache. Nothing without numba (the
    NumPy path needs no warming)."""
    if importlib.util.find_spec("numba") is None:
        return
    if kind == "control":
        control_stages(lambda name, fn: fn(), qp=qp)
    elif kind == "imaging":
        imaging_stages(lambda name, fn: fn(), check=False)      # (the job's own rows say what fails)
    else:
        raise ValueError(f"kind: {kind!r} (control or imaging)")
