"""Benchmarks, reported against baselines measured in the same invocation.

* one control step (pixel moments [and marks] -> twist) of the library for 3 and 6 DOF, next to a
  plain-numpy baseline and, where Debian's libvisp-dev is installed, ViSP's ``vpServo`` (a small
  C++ program in ``bench/``);
* batched throughput (run-steps per second) for N = 1, 1e2, 1e4, 1e5 runs, with peak memory;
* a 1e5-run campaign end to end, and the Table I campaign (100 runs, both feature sets).
"""
from __future__ import annotations

import json
import pathlib
import shutil
import subprocess
import tempfile
import time
import timeit
import tracemalloc

import numpy as np

from .cameras import PerspectiveCamera
from .control import control_law
from .features import get_feature_set, s_from_moments
from .projection import moments_to_normalised, pixel_moments

__all__ = ["step_3dof", "step_6dof", "numpy_baseline_step_3dof", "numpy_baseline_step_6dof",
           "visp_baseline", "throughput", "bench"]


def step_3dof(mp, cam_hat, s_star, R_hat, gain, fs=None):
    """One 3-DOF control step, pixel moments -> twist, with the library's functions (eqs 20, 13-16, 19, 21)."""
    mn = moments_to_normalised(mp, cam_hat.ax, cam_hat.ay, cam_hat.u0, cam_hat.v0)
    s = s_from_moments(mn, cam_hat.xi)
    return control_law(fs or get_feature_set("s"), s, s_star, R_hat, gain)[0]


def step_6dof(mp, marks_px, cam_hat, fs, ref, f_star, R_hat, gain):
    """One 6-DOF step with the library's NumPy functions: moments and two mark pixels -> twist.

    Eqs 20, 13-16, 29-37, then sn (27, 40), st (38-40) or scc (25-26, derivations §9) and the law (19) with
    L^ at the current features; ``fs`` is the feature set (the benchmark's: sn, special sphere).
    The compiled step is :func:`spherevs.fast6.step_6dof`.
    """
    mn = moments_to_normalised(mp, cam_hat.ax, cam_hat.ay, cam_hat.u0, cam_hat.v0)
    s = s_from_moments(mn, cam_hat.xi)
    p = cam_hat.lift(marks_px)
    f = fs.value(s, mn, p, ref)
    return control_law(fs, f, f_star, R_hat, gain, aux=fs.aux(s, p))[0]


def _skew(a):
    return np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])


def _s_plain(mp, cam):
    gx = (mp[0] - cam.u0) / cam.px
    gy = (mp[1] - cam.v0) / cam.py
    n20 = mp[2] / cam.px ** 2
    n11 = mp[3] / (cam.px * cam.py)
    n02 = mp[4] / cam.py ** 2
    h2 = (gx ** 2 + gy ** 2) / (4 * n20 * gy ** 2 + 4 * n02 * gx ** 2 - 8 * n11 * gx * gy)
    return np.array([gx * h2 / np.sqrt(h2 + 1), gy * h2 / np.sqrt(h2 + 1), np.sqrt(h2 + 1)])


def numpy_baseline_step_3dof(mp, cam_hat, s_star, R_hat, gain):
    """The same step written plainly with numpy: eq (16) and ``v = -lambda pinv(Ls) e``."""
    s = _s_plain(mp, cam_hat)
    L = np.hstack([-np.eye(3) / R_hat, _skew(s)])
    return -gain * np.linalg.pinv(L) @ (s - s_star)


def numpy_baseline_step_6dof(mp, marks_px, cam_hat, cdRo, R_hat, gain):
    """The 6-DOF step written plainly: s, marks lifted, cRo (eqs 29-37), theta u, ``pinv(Lsn)``."""
    s = _s_plain(mp, cam_hat)
    x = (marks_px[:, 0] - cam_hat.u0) / cam_hat.px
    y = (marks_px[:, 1] - cam_hat.v0) / cam_hat.py
    p = np.stack([x, y, np.ones(2)], 1)
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    r = 1 / np.linalg.norm(s)
    c = (p @ s) * r
    K = c - np.sqrt(r * r - 1 + c * c)
    P1, P2 = (K[0] / r) * p[0], (K[1] / r) * p[1]
    r3 = s - P1
    a = P2 - P1
    r2 = a - (a @ r3) * r3
    r2 /= np.linalg.norm(r2)
    cRo = np.stack([np.cross(r2, r3), r2, r3], 1)
    Rm = cdRo @ cRo.T
    th = np.arccos(np.clip((np.trace(Rm) - 1) / 2, -1, 1))
    w = np.array([Rm[2, 1] - Rm[1, 2], Rm[0, 2] - Rm[2, 0], Rm[1, 0] - Rm[0, 1]]) / 2
    tu = w * (th / np.sin(th)) if th > 1e-12 else w
    U = _skew(tu)
    Lw = np.eye(3) + U / 2 + (1 - th * np.sin(th) / (2 * (1 - np.cos(th)))) / th ** 2 * U @ U
    L = np.block([[-np.eye(3) / R_hat, _skew(s)], [np.zeros((3, 3)), Lw]])
    e = np.concatenate([s - np.array([0, 0, 20.0]), tu])
    return -gain * np.linalg.pinv(L) @ e


def visp_baseline(build_dir=None):
    """Times (us) of ViSP's step for 3 and 6 DOF from ``bench/visp_step.cpp``, or None where
    libvisp-dev (pkg-config ``visp``) or a C++ compiler is missing (see :func:`visp_status`)."""
    res, _ = _visp(build_dir)
    return res


def visp_status(build_dir=None):
    """``(times, why)``: ViSP's step times (or None) and, when None, why it was skipped and how to
    enable it."""
    return _visp(build_dir)


def _visp(build_dir=None):
    hint = "install Debian's libvisp-dev (apt-get install libvisp-dev) and a C++ compiler"
    src = pathlib.Path(__file__).resolve().parents[2] / "bench" / "visp_step.cpp"
    if not src.exists():
        return None, "bench/visp_step.cpp is not in this installation (run from a source checkout)"
    if shutil.which("g++") is None:
        return None, f"no g++ on PATH; {hint}"
    if shutil.which("pkg-config") is None:
        return None, f"no pkg-config on PATH; {hint}"
    if subprocess.run(["pkg-config", "--exists", "visp"]).returncode != 0:
        return None, f"pkg-config finds no 'visp'; {hint}"
    build = pathlib.Path(build_dir or tempfile.mkdtemp(prefix="spherevs-visp-"))
    exe = build / "visp_step"
    flags = subprocess.run(["pkg-config", "--cflags", "--libs", "visp"], capture_output=True, text=True).stdout.split()
    r = subprocess.run(["g++", "-O2", "-std=c++17", "-o", str(exe), str(src)] + flags, capture_output=True, text=True)
    if r.returncode != 0:
        return None, "bench/visp_step.cpp did not compile against this ViSP: " + (r.stderr.strip().splitlines() or [""])[-1]
    out = subprocess.run([str(exe)], capture_output=True, text=True, timeout=300)
    if out.returncode != 0:
        return None, f"the ViSP baseline exited with {out.returncode}"
    return json.loads(out.stdout.strip().splitlines()[-1]), None


def machine():
    """The machine the figures were measured on: cores, load averages, Python, numpy, numba."""
    import os
    import platform
    try:
        load = list(os.getloadavg())
    except OSError:
        load = None
    try:
        import numba
        nb = numba.__version__
    except ImportError:
        nb = None
    return {"cores": os.cpu_count(), "load_average_1_5_15": load, "platform": platform.platform(),
            "python": platform.python_version(), "numpy": np.__version__, "numba": nb,
            "date": time.strftime("%Y-%m-%d %H:%M:%S %Z")}


def ratio_text(ours, theirs, name):
    """``"0.59x ViSP (faster)"``: our time over the baseline's, and which is faster."""
    r = ours / theirs
    return f"{r:.2f}x {name} ({'faster' if r < 1 else 'slower' if r > 1 else 'same'})"


def _best_us(fn, repeat=7, number=2000):
    return min(timeit.repeat(fn, repeat=repeat, number=number)) / number * 1e6


def _six_dof_case():
    from .scenario import scenario_from_dict
    from .scenario import feature_set_of
    from .simulation import goal_view
    from .measurement import image_marks
    R = 0.02
    d = {"camera": {"model": "perspective", "px": 800.0, "py": 800.0, "u0": 320.0, "v0": 240.0},
         "target": {"kind": "special", "radius": R},
         "control": {"features": "sn", "gain": 0.5, "radius_estimate": R},
         "start": {"cMo": [[1, 0, 0, 0.05], [0, 1, 0, -0.03], [0, 0, 1, 0.45], [0, 0, 0, 1]]},
         "goal": {"cMo": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.4], [0, 0, 0, 1]]}}
    sc = scenario_from_dict(d)
    from .geometry import exp_so3
    cMo = np.array(sc.start_cMo)
    cMo[:3, :3] = exp_so3([0.1, -0.2, 0.3])
    ref, star = goal_view(sc)
    mp = pixel_moments(cMo[:3, 3], R, sc.camera)
    px, _ = image_marks(sc.camera, cMo, R, sc.target.marks, sc.target.on_surface)
    return sc, feature_set_of(sc), ref, star.f, mp, px


def _short_batches_us(fn, number):
    """Best per-call time (us) over ``number`` calls split in short batches of ``number // 30`` (at
    least 3): a short batch is less likely to be cut by another process's time slice."""
    k = max(3, number // 30)
    return min(timeit.repeat(fn, repeat=max(7, number // k), number=k)) / k * 1e6


def qp_step_us(number=300):
    """Time (us) of one QP-law step (6 DOF, sn, special sphere: constraint rows built from the image and
    solved; unconstrained, constrained and relaxed cases) next to the classical law's step on the same view.

    Keys: ``classical``; ``qp_unconstrained`` / ``qp_constrained`` / ``qp_relaxed``: the whole step
    (features, constraint rows, the law, the twist) compiled (:func:`spherevs.fastqp`'s step, its
    arguments built once) with margin 10 px (no row active), 200 px ((Q1) solved, two image rows active)
    and 300 px (the soft rows infeasible: (Q1) tried, then the elastic (Q2)); the NumPy step's where numba
    is missing. ``numpy``: the same three through ``simulation._qp_step`` (the NumPy path's rows and
    :func:`spherevs.control_qp.qp_velocity`). ``loop``: time per run-step of the compiled batch loop
    (:mod:`spherevs.fastqp`, summary mode, including the image, the marks and the move) on 20 Table I starts
    with sn and gain 0.5, margins 10 / 200 / 240 px: every step unconstrained / (Q1) / relaxed (None
    without numba). Two dicts, ``constrained`` (margin 200 px, (Q1) solved) and ``relaxed`` (300 px, (Q1)
    then (Q2)), each with ``law`` / ``law_proxsuite``: the law alone (:func:`spherevs.control_qp.solve_velocity_qp` on the
    step's rows) with the built-in solver / with proxsuite (None without the ``qp`` extra); ``solve``:
    the last QP alone through :func:`spherevs.qp_solver.solve_qp` (``solve_warm``: warm-started from
    its own active set; ``solve_prepared``: through ``solve_prepared``, as the law calls it;
    ``solve_core``: the compiled core alone, None without numba); ``rows``: ``[rows, unknowns]``."""
    from . import control_qp as cq
    from . import qp_solver

    def _best_us(fn, number):            # many short batches: the best one on a loaded machine
        return _short_batches_us(fn, number)
    from .simulation import RunParams, _qp_step, observe, view_of
    sc, fs, ref, f_star, mp, px = _six_dof_case()
    cMo = np.array(sc.start_cMo)
    from .geometry import exp_so3
    cMo[:3, :3] = exp_so3([0.1, -0.2, 0.3])
    img = observe(sc, cMo[None], True)
    prm = RunParams.of(sc, 1)
    ref1 = ref[None]
    view = view_of(sc, img, prm.camera_hat, ref1)
    fst = np.broadcast_to(f_star, (1, fs.size))
    v, e = control_law(fs, view.f, fst, prm.radius_estimate, prm.gain)
    out = {"classical": _best_us(lambda: control_law(fs, view.f, fst, prm.radius_estimate, prm.gain), number=number)}
    margins = {"unconstrained": 10.0, "constrained": 200.0, "relaxed": 300.0}
    out["numpy"] = {}
    for key, margin in margins.items():
        scm = sc.replace(control={"margin_px": margin})
        out["numpy"][key] = _best_us(lambda: _qp_step(scm, fs, view, 0, view.f, fst, e, v[0], prm, None, None, None),
                                     number=max(50, number // 3))
    from . import fastqp
    if fastqp.available():
        for key, margin in margins.items():
            run = _compiled_qp_step(sc.replace(control={"margin_px": margin}), fs, ref, f_star, mp, px)
            out["qp_" + key] = _best_us(run, number=10 * number)
        out["loop"] = _qp_loop_us(iterations=50 if number < 100 else 200)
    else:
        for key in margins:
            out["qp_" + key] = out["numpy"][key]
        out["loop"] = None
    # the law alone and the solve alone, on the rows of that step: margin 200 px (two image rows
    # active, (Q1) solved) and 300 px (infeasible soft rows: (Q1) tried, then the elastic (Q2))
    n_law = max(50, number // 3)
    core = qp_solver.compiled()
    for key, margin in (("constrained", 200.0), ("relaxed", 300.0)):
        seen = {}
        real = cq.qp_velocity

        def spy(*args, **kw):
            seen["args"], seen["kw"] = args, kw
            return real(*args, **kw)
        cq.qp_velocity = spy
        try:
            _qp_step(sc.replace(control={"margin_px": margin}), fs, view, 0, view.f, fst, e, v[0], prm, None, None,
                     None)
        finally:
            cq.qp_velocity = real
        args, kw = seen["args"], seen["kw"]
        sol = cq.solve_velocity_qp(*args, **kw)
        d = {"margin_px": margin, "status": sol.status, "active": list(sol.active)}
        d["law"] = _best_us(lambda: cq.solve_velocity_qp(*args, **kw), number=n_law)
        try:
            cq._check_solver("proxsuite")
            d["law_proxsuite"] = _best_us(lambda: cq.solve_velocity_qp(*args, solver="proxsuite", **kw),
                                          number=n_law)
        except (ImportError, ValueError):
            d["law_proxsuite"] = None
        H, cx, Ax, bx = sol.info["qp"]
        d["rows"] = list(Ax.shape)
        res = qp_solver.solve_qp(H, cx, Ax, bx)
        d["solve"] = _best_us(lambda: qp_solver.solve_qp(H, cx, Ax, bx), number=number)
        d["solve_warm"] = _best_us(lambda: qp_solver.solve_qp(H, cx, Ax, bx, warm_start=res.active), number=number)
        d["solve_prepared"] = _best_us(lambda: qp_solver.solve_prepared(H, cx, Ax, bx), number=number)
        if core is None:
            d["solve_core"] = None
        else:
            A_, b_ = np.ascontiguousarray(Ax), np.ascontiguousarray(bx)
            nv = len(cx)
            x, lam, act, info = np.empty(nv), np.empty(len(b_)), np.zeros(nv, np.int64), np.zeros(3, np.int64)
            w0 = np.zeros(0, np.int64)
            d["solve_core"] = _best_us(lambda: core(H, cx, A_, b_, w0, 1e-12, 1e-10, 1000, x, lam, act, info),
                                       number=number)
        out[key] = d
    return out


def _compiled_qp_step(sc, fs, ref, f_star, mp, px):
    """A no-argument call of the compiled QP-law step (spherevs.fastqp) on this view, its arguments built once."""
    import math
    from . import fast, fast6, fastqp
    c, hat = sc.control, sc.camera_hat
    fsid = fast6.FEATURES.index(fs.name)
    fst = np.zeros(7)
    fst[:fs.size] = f_star
    args = (np.asarray(mp, float), np.asarray(px, float), fast.camera_vector(hat), fsid, fast6.KINDS.index(fs.kind),
            fast6.MODES.index(c.interaction), np.asarray(ref, float), np.zeros(3), fst, np.zeros((2, 3)),
            float(c.radius_estimate), float(c.gain_law), np.full(6, np.inf),
            np.array([c.margin_px, math.sin(math.radians(c.mark_margin_deg)), c.qp_gamma, c.period]),
            int(c.n_contour), np.array(sc.target.on_surface, np.int64), np.zeros(6))
    step = fastqp._get()["step"]
    step(*args)
    return lambda: step(*args)


def _qp_loop_us(runs=20, iterations=200):
    """Per run-step time (us) of the compiled QP loop on Table I starts (sn, gain 0.5), margins 10 / 200 /
    240 px: ``{"unconstrained", "constrained", "relaxed"}`` (each step of each run in that case)."""
    from .experiments.table1 import Table1Config, draw_starts, table1_scenario
    from .simulation import run_batch
    cfg = Table1Config(runs=runs, iterations=iterations, gain=0.5, law="qp")
    starts = draw_starts(cfg)
    out = {}
    for key, margin in (("unconstrained", 10.0), ("constrained", 200.0), ("relaxed", 240.0)):
        sc = table1_scenario(cfg, "sn").replace(control={"margin_px": margin})
        run_batch(sc, starts[:1], record="summary")
        best = np.inf
        for _ in range(3):
            t0 = time.perf_counter()
            res = run_batch(sc, starts, record="summary")
            best = min(best, time.perf_counter() - t0)
        out[key] = best / max(1, int(res.iterations.sum())) * 1e6
    return out


def _table1_qp_s(runs=100):
    """Wall time (s) of ``spherevs campaign table1 --law qp --runs 100`` (files in a temporary folder)."""
    import tempfile
    from .experiments.table1 import Table1Config, run_table1
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run_table1(Table1Config(runs=runs, law="qp"), tmp)
        return time.perf_counter() - t0


def throughput(sizes=(1, 100, 10_000, 100_000), steps=None, features="s"):
    """Run-steps per second and peak memory (MB) of the batched engine for each N (summary mode);
    ``steps`` per run (default: 200 for N <= 1e4, else 100), no early stop; the compiled kernel
    (``spherevs[fast]``) runs where it applies, as in a campaign."""
    from .scenario import scenario_from_dict
    from .simulation import run_batch
    from .geometry import make_pose
    d = {"camera": {"model": "perspective", "px": 800.0, "py": 800.0, "u0": 320.0, "v0": 240.0},
         "target": {"kind": "sphere", "radius": 0.02},
         "control": {"features": features, "gain": 0.5, "radius_estimate": 0.02, "iterations": steps},
         "start": {"cMo": [[1, 0, 0, 0.05], [0, 1, 0, -0.03], [0, 0, 1, 0.45], [0, 0, 0, 1]]},
         "goal": {"cMo": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.4], [0, 0, 0, 1]]}}
    out = {}
    d["control"]["iterations"] = 2
    run_batch(scenario_from_dict(d), record="summary")          # compile / warm up the kernels once
    for N in sizes:
        d["control"]["iterations"] = steps or (200 if N <= 10_000 else 100)
        sc = scenario_from_dict(d)
        rng = np.random.default_rng(0)
        t = np.stack([rng.uniform(-0.05, 0.05, N), rng.uniform(-0.05, 0.05, N), rng.uniform(0.35, 0.6, N)], 1)
        starts = make_pose(t=t)
        t0 = time.perf_counter()
        run_batch(sc, starts, record="summary")
        dt = time.perf_counter() - t0
        tracemalloc.start()                       # memory in a second run: tracing slows Python down
        run_batch(sc.replace(control={"iterations": 2}), starts, record="summary")
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        out[N] = {"steps_per_s": N * sc.control.iterations / dt, "seconds": dt, "peak_mb": peak / 1e6,
                  "steps": sc.control.iterations}
    return out


def _campaign_1e5(runs=100_000):
    from .campaign import campaign_from_dict, run_campaign
    d = {"campaign": {"runs": runs, "seed": 0, "chunk": 20_000, "features": ["s"], "iterations": 600,
                      "success_ratio": 1e-3},
         "scenario": {"camera": {"model": "perspective", "px": 800.0, "py": 800.0, "u0": 320.0, "v0": 240.0},
                      "target": {"kind": "sphere", "radius": 0.02},
                      "control": {"gain": 0.5, "radius_estimate": 0.02},
                      "start": {"cMo": [[1, 0, 0, 0.05], [0, 1, 0, -0.03], [0, 0, 1, 0.6], [0, 0, 0, 1]]},
                      "goal": {"cMo": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.4], [0, 0, 0, 1]]}},
         "sweep": {"radius_ratio": {"loguniform": [0.5, 2.0]}, "calibration_error.px": {"uniform": [-0.2, 0.2]}},
         "start": {"kind": "box", "translation": [0.05, 0.05, 0.15], "rotation_deg": 10.0}}
    cfg = campaign_from_dict(d)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run_campaign(cfg, tmp)
        return time.perf_counter() - t0


def _table1_s():
    from .experiments.table1 import Table1Config, run_table1
    t0 = time.perf_counter()
    run_table1(Table1Config())
    return time.perf_counter() - t0


def bench(quick=False, out_dir=None):
    """Run the benchmarks (``quick``: the step times only, fewer repetitions; the rest ``None``).

    ``step_us["3dof"]`` and ``step_us["6dof"]`` are the compiled steps (:func:`spherevs.fast.step_s`,
    :func:`spherevs.fast6.step_6dof`) where numba is installed, else the NumPy ones
    (:func:`step_3dof`, :func:`step_6dof`); ``step_us_by_path`` gives both.

    Returns
    -------
    dict
        ``{"step_us": {"3dof", "6dof"}, "baseline_us": {"numpy": {"3dof", "6dof"}, "visp": {...} or
        None}, "throughput_steps_per_s": {"1", "100", "10000", "100000"}, "campaign_1e5_s",
        "table1_s"}`` (and ``"peak_memory_mb"`` per N).
    """
    cam = PerspectiveCamera(800.0, 800.0, 320.0, 240.0)
    R = 0.02
    mp = pixel_moments(np.array([0.12, -0.08, 0.8]), R, cam)
    s_star = np.array([0.0, 0.0, 20.0])
    fs = get_feature_set("s")
    assert np.allclose(step_3dof(mp, cam, s_star, R, 0.5, fs), numpy_baseline_step_3dof(mp, cam, s_star, R, 0.5),
                       rtol=1e-9, atol=1e-12), "library and baseline 3-DOF steps disagree"
    sc, fs6, ref, f_star, mp6, px6 = _six_dof_case()
    assert np.allclose(step_6dof(mp6, px6, cam, fs6, ref, f_star, R, 0.5),
                       numpy_baseline_step_6dof(mp6, px6, cam, ref, R, 0.5), rtol=1e-8, atol=1e-12), \
        "library and baseline 6-DOF steps disagree"
    number = 200 if quick else 2000
    from . import fast
    numpy_3dof = _best_us(lambda: step_3dof(mp, cam, s_star, R, 0.5, fs), number=number)
    if fast.available():               # the compiled step of the batched kernel (spherevs[fast])
        assert np.allclose(fast.step_s(mp, cam, s_star, R, 0.5), step_3dof(mp, cam, s_star, R, 0.5, fs),
                           rtol=1e-12, atol=1e-15), "compiled and NumPy 3-DOF steps disagree"
        compiled_3dof = _best_us(lambda: fast.step_s(mp, cam, s_star, R, 0.5), number=10 * number)
    else:
        compiled_3dof = None
    numpy_6dof = _best_us(lambda: step_6dof(mp6, px6, cam, fs6, ref, f_star, R, 0.5), number=number)
    compiled_6dof = None
    if fast.available():               # the compiled step of the six-DOF kernel
        from . import fast6
        assert np.allclose(fast6.step_6dof(mp6, px6, cam, fs6, ref, f_star, R, 0.5),
                           step_6dof(mp6, px6, cam, fs6, ref, f_star, R, 0.5), rtol=1e-12, atol=1e-15), \
            "compiled and NumPy 6-DOF steps disagree"
        compiled_6dof = _best_us(lambda: fast6.step_6dof(mp6, px6, cam, fs6, ref, f_star, R, 0.5),
                                 number=10 * number)
    visp, visp_why = (None, "skipped with --quick") if quick else visp_status()
    res = {"machine": machine(),
           "step_us": {"3dof": compiled_3dof if compiled_3dof is not None else numpy_3dof,
                       "6dof": compiled_6dof if compiled_6dof is not None else numpy_6dof},
           "baseline_us": {"numpy": {
               "3dof": _best_us(lambda: numpy_baseline_step_3dof(mp, cam, s_star, R, 0.5), number=number),
               "6dof": _best_us(lambda: numpy_baseline_step_6dof(mp6, px6, cam, ref, R, 0.5), number=number)},
               "visp": visp},
           "visp_skipped_because": visp_why,
           "qp_step_us": qp_step_us(50 if quick else 300),
           "step_us_by_path": {"3dof": {"numpy": numpy_3dof, "compiled": compiled_3dof},
                               "6dof": {"numpy": numpy_6dof, "compiled": compiled_6dof}}}
    try:
        from .imaging.bench import bench_imaging
        res["imaging"] = bench_imaging(quick=quick)
    except ImportError:
        res["imaging"] = None
    try:                              # the streaming servo: one 640 x 480 frame -> command
        from .servo import servo_latency_us
        n = 20 if quick else 200
        res["servo_latency_us"] = {"ball_s": servo_latency_us(number=n),
                                   "marks_sn": servo_latency_us(number=n, marks=True)}
    except ImportError:
        res["servo_latency_us"] = None
    sizes = (1, 100, 10_000, 100_000)
    if quick:
        res["throughput_steps_per_s"] = {str(n): None for n in sizes}
        res["campaign_1e5_s"] = res["table1_s"] = res["table1_qp_s"] = None
        return res
    tp = throughput(sizes)
    res["throughput_steps_per_s"] = {str(n): tp[n]["steps_per_s"] for n in sizes}
    res["peak_memory_mb"] = {str(n): tp[n]["peak_mb"] for n in sizes}
    res["campaign_1e5_s"] = _campaign_1e5()
    res["table1_s"] = _table1_s()
    res["table1_qp_s"] = _table1_qp_s()
    if out_dir is not None:
        _plot_scaling(tp, pathlib.Path(out_dir))
    return res


def _plot_scaling(tp, out):
    from .fileio import savefig_atomic
    from .plotting import new_figure           # outside pyplot: no backend chosen
    N = np.array(sorted(tp))
    fig = new_figure((9, 3.5))
    ax = fig.subplots(1, 2)
    ax[0].loglog(N, [tp[n]["seconds"] / tp[n]["steps"] for n in N], "o-")
    ax[0].set_xlabel("runs N")
    ax[0].set_ylabel("time per step (s)")
    ax[1].loglog(N, [tp[n]["peak_mb"] for n in N], "o-")
    ax[1].set_xlabel("runs N")
    ax[1].set_ylabel("peak memory (MB)")
    fig.suptitle("batched engine: time and memory against N")
    fig.tight_layout()
    savefig_atomic(fig, out / "bench_scaling.png", dpi=90)
