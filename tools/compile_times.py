"""First-use compile time of the QP-law kernel (spherevs.fastqp) and the batched arm kinematics, or
(``--imaging``) of the image kernels (spherevs.imaging: render, measure, limb).

Run with an empty numba cache, e.g.::

    NUMBA_CACHE_DIR=$(mktemp -d) PYTHONPATH=src python tools/compile_times.py [--step] [--six]
    NUMBA_CACHE_DIR=$(mktemp -d) PYTHONPATH=src python tools/compile_times.py --imaging

Prints the wall seconds of each stage (a tiny free-camera batch, a tiny arm batch, the single step;
with ``--imaging``: per camera of ``imaging.bench.BENCH_CAMERAS``, the render of a ball and of the CC
target with 2 marks, and the measure of the ball by the region route alone, by default (the limb
check), of the CC target's 2 marks and by the contour route)
and, per compiled function, its inclusive and exclusive compile seconds (numba's "numba:compile"
events; exclusive = inclusive minus the nested compiles of its callees).

With ``--quiet`` it only compiles (no timing, no output): ``make test`` so fills numba's on-disk cache
first, the two groups in two processes, instead of each test worker and each command-line subprocess
compiling the kernels it meets on its own.
"""
import argparse
import sys
import time
from collections import defaultdict

import numpy as np
from numba.core import event


class Recorder(event.Listener):
    """Exclusive thread-CPU seconds of the nested events of one kind (``key`` names an event)."""

    def __init__(self, key):
        self.key, self.stack = key, []
        self.incl, self.excl, self.count = defaultdict(float), defaultdict(float), defaultdict(int)

    def on_start(self, ev):
        self.stack.append([self.key(ev), time.thread_time(), 0.0])

    def on_end(self, ev):
        name, t0, inner = self.stack.pop()
        dt = time.thread_time() - t0
        self.incl[name] += dt
        self.excl[name] += dt - inner
        self.count[name] += 1
        if self.stack:
            self.stack[-1][2] += dt


def _fname(ev):
    f = ev.data["dispatcher"].py_func
    return f"{f.__module__.split('.')[-1]}.{f.__name__}"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--six", action="store_true", help="compile the classical six-DOF kernel first")
    ap.add_argument("--step", action="store_true", help="also the single compiled QP step (bench)")
    ap.add_argument("--imaging", action="store_true", help="the image kernels instead (render, measure)")
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--quiet", action="store_true", help="only compile (fill numba's cache; make test does)")
    a = ap.parse_args()
    if a.quiet:
        def stage(name, fn):
            fn()
        return _imaging_stages(stage) if a.imaging else _control_stages(stage, a)
    rec, passes, llvm = Recorder(_fname), Recorder(lambda ev: ev.data["name"].split(" [")[0]), Recorder(lambda ev: "llvm")
    event.register("numba:compile", rec)
    event.register("numba:run_pass", passes)
    event.register("numba:llvm_lock", llvm)
    stages = []

    def stage(name, fn):
        t0, c0 = time.perf_counter(), time.thread_time()
        fn()
        stages.append((name, time.perf_counter() - t0, time.thread_time() - c0))

    if a.imaging:
        _imaging_stages(stage)
    else:
        _control_stages(stage, a)

    _print(stages, rec, passes, llvm, a.top)


def _imaging_stages(stage):
    from spherevs.experiments.warmup import imaging_stages
    imaging_stages(stage)


def _control_stages(stage, a):
    from spherevs.experiments.warmup import control_stages
    from spherevs.scenario import load_scenario
    from spherevs.simulation import run_batch
    control_stages(stage, classical=a.six, qp=True)
    arm = load_scenario("examples/arm_ur5.toml").replace(control={"iterations": 3})
    stage("fastqp kernel, arm", lambda: run_batch(arm, arm.start_cMo[None]))
    plant = arm.plant
    stage("ArmPlant.kinematics (batched)", lambda: plant.kinematics(np.array(plant.q0, float)[None]))
    if a.step:
        control_stages(stage, classical=False, qp=False, step=True)


def _print(stages, rec, passes, llvm, top):
    print(f"{'wall s':>8} {'cpu s':>8}")
    for name, dt, dc in stages:
        print(f"{dt:8.2f} {dc:8.2f}  {name}")
    print(f"{sum(s[1] for s in stages):8.2f} {sum(s[2] for s in stages):8.2f}  total")
    print(f"  of which LLVM (numba:llvm_lock, cpu): {sum(llvm.incl.values()):.2f} s")
    print("\ncompiler passes (exclusive cpu s):")
    for name in sorted(passes.excl, key=passes.excl.get, reverse=True)[:12]:
        print(f"{passes.excl[name]:8.2f}  {name}")
    print(f"\n{'incl s':>8} {'excl s':>8}  n  function (cpu)")
    for name in sorted(rec.excl, key=rec.excl.get, reverse=True)[:top]:
        print(f"{rec.incl[name]:8.2f} {rec.excl[name]:8.2f} {rec.count[name]:2d}  {name}")
    print(f"{sum(rec.excl.values()):8.2f}  sum of exclusive")
    mods = defaultdict(float)
    for name, t in rec.excl.items():
        mods[name.split(".")[0]] += t
    print("\nper module (sum of exclusive cpu s): " + ", ".join(f"{m} {t:.2f}" for m, t in
                                                          sorted(mods.items(), key=lambda kv: -kv[1])))


if __name__ == "__main__":
    sys.exit(main())
