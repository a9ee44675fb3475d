"""Closed-loop simulation of a free-flying camera and a fixed target, exactly as ViSP's
``vpSimulatorCamera``: at iteration k, measure s_k at pose k, compute v_k, apply
``wMc(k+1) = wMc(k) expSE3(v_k T)``.

``run_batch`` advances N independent runs together over a leading batch axis (per-run stop and
failure); :class:`Simulation` is the one-run object layer on top of the same step functions.
"""
from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from .control import control_law
from .features import get_feature_set
from .geometry import exp_se3, inv_pose
from .measurement import LOST_REASONS, MARK_REASONS, controller_measurement, image_marks, image_sphere

__all__ = ["STATUSES", "desired_features", "observe", "move_camera", "run_batch", "Simulation",
           "RunResult"]

STATUSES = ("running", "converged", "max_iterations", "target_lost", "diverged")
RUNNING, CONVERGED, MAX_ITERATIONS, TARGET_LOST, DIVERGED = range(5)


def feature_set_of(scenario):
    """The scenario's feature set (for its target kind)."""
    return get_feature_set(scenario.control.features, scenario.target.kind)


def observe(scenario, cMo, with_marks=None):
    """True image of the target at poses ``cMo`` ``(..., 4, 4)``: a :class:`SphereImage` (with the
    marks when the feature set uses them)."""
    c, tg = scenario.control, scenario.target
    img = image_sphere(scenario.camera, cMo[..., :3, 3], tg.radius, c.route)
    if with_marks is None:
        with_marks = feature_set_of(scenario).needs_marks
    if with_marks:
        img.marks, img.marks_lost = image_marks(scenario.camera, cMo, tg.radius, tg.marks, tg.on_surface)
    return img


@dataclass
class ControllerView:
    """What the controller computes from one image: features, interaction data, mark validity."""

    f: np.ndarray
    aux: object
    bad_mark: np.ndarray      # (...,) index of a mark with an invalid eq-32 root, or -1


def view_of(scenario, image, camera_hat, ref):
    """Features (and the rest) of an image as the controller computes them with its intrinsics."""
    c = scenario.control
    fs = feature_set_of(scenario)
    s, mn = controller_measurement(image, camera_hat, c.route, c.h2)
    marks = camera_hat.lift(image.marks) if fs.needs_marks else None
    bad = fs.marks_valid(s, marks) if fs.needs_marks else np.full(np.shape(s)[:-1], -1)
    return ControllerView(fs.value(s, mn, marks, ref), fs.aux(s, marks), bad)


def goal_view(scenario):
    """The controller's reference (``c*Ro`` / ``V*``) and its view of the goal image (``s*``)."""
    fs = feature_set_of(scenario)
    hat = scenario.camera_hat
    img = observe(scenario, scenario.goal_cMo)
    s, mn = controller_measurement(img, hat, scenario.control.route, scenario.control.h2)
    marks = hat.lift(img.marks) if fs.needs_marks else None
    ref = fs.reference(s, mn, marks)
    return ref, view_of(scenario, img, hat, ref)


def features_of(scenario, image, camera_hat=None, ref=None):
    """The controller's features ``(..., n)`` of an image, with its estimated intrinsics."""
    hat = scenario.camera_hat if camera_hat is None else camera_hat
    return view_of(scenario, image, hat, ref).f


def desired_features(scenario):
    """``s*``: the features of the goal image measured with the estimated intrinsics."""
    return goal_view(scenario)[1].f


def move_camera(cMo, v, T):
    """Target pose after the camera applied twist ``v`` ``(..., 6)`` for ``T`` s:
    ``cMo(k+1) = expSE3(v T)^-1 cMo(k)`` (the same as ``wMc(k+1) = wMc(k) expSE3(v T)``)."""
    return inv_pose(exp_se3(v, T)) @ cMo


@dataclass
class BatchResult:
    """Traces of N runs over K+1 measurement instants (index k = 0..K).

    ``valid[k, i]`` marks the rows of run i (a measurement was made and the run was still going);
    ``v`` is the twist applied at step k (zero on a run's final row).
    """

    f: np.ndarray          # (K+1, N, n) features
    e: np.ndarray          # (K+1, N, n) errors
    v: np.ndarray          # (K+1, N, 6) applied twists
    cMo: np.ndarray        # (K+1, N, 4, 4) true target poses
    centre: np.ndarray     # (K+1, N, 2) true image centre, px
    valid: np.ndarray      # (K+1, N) bool
    status: np.ndarray     # (N,) index into STATUSES
    reason: list           # (N,) str
    iterations: np.ndarray  # (N,) control steps applied
    final_error_norm: np.ndarray  # (N,)


def run_batch(scenario, start_cMo=None):
    """Run N closed loops together.

    Parameters
    ----------
    scenario : Scenario
    start_cMo : ndarray (N, 4, 4), optional
        Start poses (default: the scenario's single start).

    Returns
    -------
    BatchResult
    """
    c = scenario.control
    fs = feature_set_of(scenario)
    hat = scenario.camera_hat
    names = scenario.target.mark_names
    cMo = np.array(scenario.start_cMo if start_cMo is None else start_cMo, float).reshape(-1, 4, 4)
    N, K = cMo.shape[0], c.iterations
    ref, star = goal_view(scenario)
    f_star = np.broadcast_to(star.f, (N, fs.size))
    F = np.full((K + 1, N, fs.size), np.nan)
    E = np.full_like(F, np.nan)
    V = np.zeros((K + 1, N, 6))
    P = np.zeros((K + 1, N, 4, 4))
    G = np.full((K + 1, N, 2), np.nan)
    valid = np.zeros((K + 1, N), bool)
    status = np.zeros(N, np.int8)
    reason = [""] * N
    iterations = np.zeros(N, int)
    final = np.full(N, np.nan)
    e0 = None
    active = np.ones(N, bool)
    for k in range(K + 1):
        img = observe(scenario, cMo, fs.needs_marks)
        with np.errstate(all="ignore"):
            view = view_of(scenario, img, hat, ref)
            lost = img.lost != 0
            if fs.needs_marks:
                mark_lost = img.marks_lost.max(-1) != 0
                lost = lost | mark_lost | (view.bad_mark >= 0)
            for i in np.nonzero(active & lost)[0]:
                status[i] = TARGET_LOST
                if img.lost[i]:
                    reason[i] = f"sphere {LOST_REASONS[img.lost[i]]} at k={k}"
                elif fs.needs_marks and mark_lost[i]:
                    j = int(np.argmax(img.marks_lost[i] != 0))
                    reason[i] = f"mark {names[j]} {MARK_REASONS[img.marks_lost[i, j]]} at k={k}"
                else:
                    reason[i] = (f"mark {names[view.bad_mark[i]]}: invalid eq-32 root "
                                 f"(r^2 <= sin^2 phi) at k={k}")
            active &= ~lost
            f = np.where(active[:, None], view.f, f_star)       # nothing is computed from a lost view
            aux = None if view.aux is None else tuple(np.where(active[:, None], a, 1.0) for a in view.aux)
            v, e = control_law(fs, f, f_star, c.radius_estimate, c.gain_law, c.interaction,
                               c.max_linear_velocity, c.max_angular_velocity, aux, star.aux)
        en = np.linalg.norm(e, axis=-1)
        if e0 is None:
            e0 = en.copy()
        ending = np.zeros(N, bool)
        if c.stop_tolerance is not None or c.stop_relative is not None:
            conv = active & (en <= (-np.inf if c.stop_tolerance is None else c.stop_tolerance))
            if c.stop_relative is not None:
                conv |= active & (en <= c.stop_relative * e0)
            status[conv] = CONVERGED
            ending |= conv
        div = active & ~ending & (~np.isfinite(en) | ~np.all(np.isfinite(v), -1)
                                  | (en > c.divergence_factor * np.maximum(e0, 1e-300)))
        for i in np.nonzero(div)[0]:
            status[i], reason[i] = DIVERGED, f"|e| = {en[i]:.3g} > {c.divergence_factor:g} |e_0| at k={k}"
        ending |= div
        if k == K:
            status[active & ~ending] = MAX_ITERATIONS
            ending |= active
        v = np.where((active & ~ending)[:, None], v, 0.0)
        F[k], E[k], V[k], P[k], G[k], valid[k] = f, e, v, cMo, img.centre, active
        final = np.where(active, en, final)
        iterations += active & ~ending
        active &= ~ending
        if not active.any():
            break
        cMo = np.where(active[:, None, None], move_camera(cMo, v, c.period), cMo)
    last = k + 1
    return BatchResult(F[:last], E[:last], V[:last], P[:last], G[:last], valid[:last], status,
                       reason, iterations, final)


@dataclass
class RunResult:
    """One run: the trace rows (k = 0 .. last) and the summary."""

    k: np.ndarray
    t: np.ndarray
    f: np.ndarray
    e: np.ndarray
    v: np.ndarray
    cMo: np.ndarray
    centre: np.ndarray
    labels: tuple
    status: str
    reason: str | None
    iterations: int
    final_error_norm: float
    goal_cMo: np.ndarray

    @property
    def o(self):
        """True target centre in the camera frame ``(K, 3)``, m."""
        return self.cMo[:, :3, 3]

    @property
    def camera_path(self):
        """Camera centre in the target frame ``(K, 3)``, m (the world frame is the target's)."""
        return inv_pose(self.cMo)[:, :3, 3]

    @property
    def path_length(self):
        return float(np.sum(np.linalg.norm(np.diff(self.camera_path, axis=0), axis=1)))

    def error_norm(self):
        return np.linalg.norm(self.e, axis=1)

    def iterations_to(self, eps):
        """First k with ``|e_k| <= eps |e_0|`` (None if never)."""
        en = self.error_norm()
        hit = np.nonzero(en <= eps * en[0])[0]
        return int(hit[0]) if hit.size else None

    def summary(self):
        return {"status": self.status, "reason": self.reason, "iterations": int(self.iterations),
                "final_error_norm": float(self.final_error_norm)}

    def write(self, out_dir):
        """Write ``trace.csv`` and ``summary.json`` into ``out_dir``."""
        import pathlib
        out = pathlib.Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        n = self.f.shape[1]
        cols = (["k", "t"] + [f"s_{i + 1}" for i in range(n)] + [f"e_{i + 1}" for i in range(n)]
                + ["v_x", "v_y", "v_z", "w_x", "w_y", "w_z", "o_x", "o_y", "o_z"])
        data = np.column_stack([self.k, self.t, self.f, self.e, self.v, self.o])
        with open(out / "trace.csv", "w") as fh:
            fh.write(",".join(cols) + "\n")
            for row in data:
                fh.write(str(int(row[0])) + "," + ",".join(f"{x:.17g}" for x in row[1:]) + "\n")
        (out / "summary.json").write_text(json.dumps(self.summary(), indent=2) + "\n")


def result_of(batch, scenario, i=0):
    """The :class:`RunResult` of run ``i`` of a :class:`BatchResult`."""
    rows = np.nonzero(batch.valid[:, i])[0]
    return RunResult(
        k=rows, t=rows * scenario.control.period, f=batch.f[rows, i], e=batch.e[rows, i],
        v=batch.v[rows, i], cMo=batch.cMo[rows, i], centre=batch.centre[rows, i],
        labels=feature_set_of(scenario).labels,
        status=STATUSES[batch.status[i]], reason=batch.reason[i] or None,
        iterations=int(batch.iterations[i]), final_error_norm=float(batch.final_error_norm[i]),
        goal_cMo=scenario.goal_cMo)


class Simulation:
    """One closed-loop run, for people: ``Simulation(scenario).run()`` then ``history`` / ``plot_*``.

    Examples
    --------
    >>> sim = Simulation(load_scenario("examples/fig7.toml"))   # doctest: +SKIP
    >>> result = sim.run(); result.status                       # doctest: +SKIP
    'max_iterations'
    """

    def __init__(self, scenario):
        self.scenario = scenario
        self.history = None

    def run(self):
        self.history = result_of(run_batch(self.scenario), self.scenario)
        return self.history

    def _need(self):
        if self.history is None:
            self.run()
        return self.history

    def plot_features(self, ax=None):
        from .plotting import plot_error
        return plot_error(self._need(), ax=ax)

    def plot_velocities(self, ax=None):
        from .plotting import plot_velocity
        return plot_velocity(self._need(), ax=ax)

    def plot_camera_path(self, ax=None):
        from .plotting import plot_camera_path
        return plot_camera_path([self._need()], ax=ax)

    def plot_image_path(self, ax=None):
        from .plotting import plot_image_path
        return plot_image_path([self._need()], self.scenario.camera, ax=ax)
