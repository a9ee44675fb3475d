"""Closed-loop simulation of a free-flying camera and a fixed target, exactly as ViSP's
``vpSimulatorCamera``: at iteration k, measure s_k at pose k, compute v_k, apply
``wMc(k+1) = wMc(k) expSE3(v_k T)``.

``run_batch`` advances N independent runs together over a leading batch axis (per-run stop and
failure); :class:`Simulation` is the one-run object layer on top of the same step functions.
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass

import numpy as np

from .control import AdaptiveGain, control_law
from .scenario import feature_set_of, split_image_options
from .geometry import apply_inverse_twist, exp_parts, inv_pose, norm
from .interop import as_pose
from .measurement import LOST_REASONS, MARK_REASONS, controller_measurement, image_marks, image_sphere
from .projection import polygon_moments

__all__ = ["STATUSES", "desired_features", "observe", "move_camera", "run_batch", "Simulation",
           "RunResult"]

STATUSES = ("running", "converged", "max_iterations", "target_lost", "diverged", "joint_limit", "singular")
RUNNING, CONVERGED, MAX_ITERATIONS, TARGET_LOST, DIVERGED, JOINT_LIMIT, SINGULAR = range(7)


def observe(scenario, cMo, with_marks=None, noise_px=None, rng=None):
    """True image of the target at poses ``cMo`` ``(N, 4, 4)``: a :class:`SphereImage` (with the
    marks when the feature set uses them).

    With ``noise_px`` ``(N,)`` (Gaussian pixel noise, px), the contour is sampled, each of its points
    and each mark is perturbed, and the moments become those of the noisy polygon (Green's theorem),
    as in derivations §12.4.
    """
    c, tg = scenario.control, scenario.target
    if not getattr(tg, "analytic_image", True):      # the ellipsoid: only the image loop can image it
        from .scenario import require_analytic_image
        require_analytic_image(scenario)
    noisy = noise_px is not None
    img = image_sphere(scenario.camera, cMo[..., :3, 3], tg.radius, "contour" if noisy else c.route,
                       c.n_contour)
    if with_marks is None:
        with_marks = feature_set_of(scenario).needs_marks
    if with_marks:
        img.marks, img.marks_lost = image_marks(scenario.camera, cMo, tg.radius, tg.marks, tg.on_surface)
    if noisy:
        sig = np.asarray(noise_px, float)[:, None, None]
        img.contour = img.contour + sig * rng.standard_normal(img.contour.shape)
        if img.moments is not None:
            img.moments = polygon_moments(img.contour)
        if with_marks:
            img.marks = img.marks + sig * rng.standard_normal(img.marks.shape)
    return img


def observe_images(scenario, cMo, frame=0):
    """The loop from pixels: render each run's view (``spherevs.imaging.render``, the true camera)
    and measure it (``spherevs.imaging.measure``, with the controller's camera, as a user would):
    a :class:`SphereImage` of the measured pixel moments or contour and marks, whose lost codes are
    the measurement's (``no_ball``, ``ball_clipped``, ``mark_missing``, ``ambiguous``)."""
    from .imaging import MeasureOptions, RenderOptions, measure
    from .measurement import SphereImage
    cfg = dict(scenario.images_config or {})
    if cfg.pop("renderer", "spherevs") == "mujoco":     # [images] renderer = "mujoco": MuJoCo's images
        from .imaging.mujoco_render import render_mujoco as render
    else:
        from .imaging import render
    ro, mo = split_image_options(cfg, RenderOptions, MeasureOptions)
    fs = feature_set_of(scenario)
    m = len(scenario.target.mark_names) if fs.needs_marks else 0
    mo = dataclasses.replace(mo, marks=m, route=scenario.control.route, h2=scenario.control.h2,
                             mark_on_surface=tuple(scenario.target.on_surface) if m else None)
    hat = scenario.camera_hat
    N = cMo.shape[0]
    moments = np.full((N, 5), np.nan)
    contours, lost = [], np.zeros(N, np.int8)
    marks = np.full((N, m, 2), np.nan)
    for i in range(N):
        img = render(scenario.camera, cMo[i], scenario.target, ro, frame=frame)
        meas = measure(img, hat, None, mo)
        if not meas.ok:
            lost[i] = LOST_REASONS.index(meas.reason)
        if meas.moments is not None and meas.route == "moments":
            moments[i] = meas.moments
        contours.append(meas.contour)
        for j, mk in enumerate(meas.marks[:m]):
            marks[i, j] = mk.pixel
    use_contour = any(c is not None for c in contours) and (np.isnan(moments).any() or
                                                            scenario.control.route == "contour")
    contour = None
    if use_contour:
        if N != 1:
            raise ValueError("images: the contour route runs one loop at a time")
        contour = contours[0][None] if contours[0] is not None else np.full((1, 8, 2), np.nan)
    return SphereImage(None if use_contour and np.isnan(moments).all() else moments, contour, lost,
                       marks if m else None, np.zeros((N, m), np.int8) if m else None)


@dataclass
class ControllerView:
    """What the controller computes from one image: features, interaction data, mark validity."""

    f: np.ndarray
    aux: object
    bad_mark: np.ndarray      # (...,) index of a mark with an invalid eq-32 root, or -1
    s: np.ndarray = None      # (..., 3) the controller's s
    marks: np.ndarray = None  # (..., m, 3) marks lifted with the controller's intrinsics


def view_of(scenario, image, camera_hat, ref):
    """Features (and the rest) of an image as the controller computes them with its intrinsics."""
    c = scenario.control
    fs = feature_set_of(scenario)
    s, mn = controller_measurement(image, camera_hat, c.route, c.h2)
    marks = camera_hat.lift(image.marks) if fs.needs_marks else None
    bad = fs.marks_valid(s, marks) if fs.needs_marks else np.full(np.shape(s)[:-1], -1)
    return ControllerView(fs.value(s, mn, marks, ref), fs.aux(s, marks), bad, s, marks)


def goal_view(scenario, camera_hat=None, n=None):
    """The controller's reference (``c*Ro`` / ``V*``) and its view of the goal image (``s*``);
    with ``n``, for ``n`` runs (per-run estimated intrinsics in ``camera_hat``)."""
    fs = feature_set_of(scenario)
    hat = scenario.camera_hat if camera_hat is None else camera_hat
    goal = scenario.goal_cMo if n is None else np.broadcast_to(scenario.goal_cMo, (n, 4, 4))
    if scenario.images_config is not None:
        # the loop from pixels: the goal image is rendered and measured, as the loop's are (and as a
        # user measures s* from a goal image)
        img = observe_images(scenario, np.array(goal, float).reshape(-1, 4, 4))
        if n is None:
            img = dataclasses.replace(img, **{f.name: None if getattr(img, f.name) is None else getattr(img, f.name)[0]
                                             for f in dataclasses.fields(img)})
    else:
        img = observe(scenario, goal)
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
    return apply_inverse_twist(cMo, v, T)


def _take(x, idx):
    """``x[idx]`` for arrays, tuples of arrays and None (per-run quantities)."""
    if x is None:
        return None
    if isinstance(x, tuple):
        return tuple(_take(a, idx) for a in x)
    return x[idx]


@dataclass
class RunParams:
    """Per-run parameters of a batch (each ``(N,)``, or a per-run camera).

    Attributes
    ----------
    radius_estimate : ndarray (N,)
        R^, m.
    gain : ndarray (N,) or AdaptiveGain
    camera_hat : camera
        The controller's intrinsics; its px, py, u0, v0, xi may be ``(N, 1)`` arrays.
    noise_px : ndarray (N,) or None
        Gaussian pixel noise on the contour points and marks, px.
    seed : int or list of int
        Seed of the noise.
    """

    radius_estimate: np.ndarray
    gain: object
    camera_hat: object
    noise_px: np.ndarray | None = None
    seed: object = 0

    @classmethod
    def of(cls, scenario, n):
        c = scenario.control
        gain = c.gain_law if not np.isscalar(c.gain_law) else np.full(n, float(c.gain_law))
        return cls(np.full(n, float(c.radius_estimate)), gain, scenario.camera_hat)

    def take(self, idx):
        hat = self.camera_hat
        per_run = {f.name: getattr(hat, f.name)[idx] for f in dataclasses.fields(hat)
                   if isinstance(getattr(hat, f.name), np.ndarray)}
        return RunParams(self.radius_estimate[idx],
                         self.gain if isinstance(self.gain, AdaptiveGain) else self.gain[idx],
                         dataclasses.replace(hat, **per_run) if per_run else hat,
                         None if self.noise_px is None else self.noise_px[idx], self.seed)


@dataclass
class BatchResult:
    """N runs: the summary of each, and (``record="trace"``) their traces over K+1 instants.

    ``valid[k, i]`` marks the rows of run i (a measurement was made and the run was still going);
    ``v`` is the twist applied at step k (zero on a run's final row).
    """

    status: np.ndarray            # (N,) index into STATUSES
    reason: list                  # (N,) str
    iterations: np.ndarray        # (N,) control steps applied
    final_error_norm: np.ndarray  # (N,) |e| at the last valid measurement
    initial_error_norm: np.ndarray  # (N,)
    path_length: np.ndarray       # (N,) length of the camera centre's path, m
    final_cMo: np.ndarray         # (N, 4, 4) true pose at the end
    f: np.ndarray | None = None          # (K+1, N, n) features
    e: np.ndarray | None = None          # (K+1, N, n) errors
    v: np.ndarray | None = None          # (K+1, N, 6) applied twists
    cMo: np.ndarray | None = None        # (K+1, N, 4, 4) true target poses
    centre: np.ndarray | None = None     # (K+1, N, 2) true image centre, px
    valid: np.ndarray | None = None      # (K+1, N) bool


def run_batch(scenario, start_cMo=None, params=None, record="trace", chunk=50_000, compiled=None, progress=None):
    """Run N closed loops together (the same step functions as one run).

    Finished, lost or diverged runs leave the batch; the others go on. In summary mode, more than
    ``chunk`` runs are advanced ``chunk`` at a time (memory ``O(chunk)``; the noise of chunk j is
    seeded by ``(seed, j)``).

    Parameters
    ----------
    scenario : Scenario
    start_cMo : ndarray (N, 4, 4), optional
        Start poses (default: the scenario's single start).
    params : RunParams, optional
        Per-run R^, gain, estimated intrinsics and noise (default: the scenario's, for every run).
    record : {"trace", "summary"}
        Keep the full traces (memory ``O(N K)``) or only the per-run summary (``O(N)``).
    compiled : bool or None
        ``False`` forces the NumPy path; otherwise the numba kernels run the batch, summary or trace,
        when ``fast6.applies`` says so (it names the few cases left to the NumPy path):
        :mod:`spherevs.fast6` the classical law, :mod:`spherevs.fastqp` the QP law.
    progress : callable, optional
        ``progress(k, K)`` before step ``k`` of at most ``K`` on the NumPy path (the image loop runs
        there); the compiled kernels do not call it.

    Returns
    -------
    BatchResult
    """
    c = scenario.control
    fs = feature_set_of(scenario)
    names = scenario.target.mark_names
    # start poses from numpy, spatialmath, scipy or ViSP (spherevs.interop.as_pose)
    cMo = np.array(scenario.start_cMo if start_cMo is None else as_pose(start_cMo, "start_cMo", check=False),
                   float).reshape(-1, 4, 4)
    N, K = cMo.shape[0], c.iterations
    params = RunParams.of(scenario, N) if params is None else params
    if record == "summary" and N > chunk:
        parts = []
        for j, lo in enumerate(range(0, N, chunk)):
            sl = np.arange(lo, min(N, lo + chunk))
            p = params.take(sl)
            p.seed = [params.seed, j]
            parts.append(run_batch(scenario, cMo[sl], p, "summary", chunk, compiled))
        return BatchResult(*(np.concatenate([getattr(b, f) for b in parts]) if f != "reason"
                             else sum((b.reason for b in parts), [])
                             for f in ("status", "reason", "iterations", "final_error_norm",
                                       "initial_error_norm", "path_length", "final_cMo")))
    noisy = params.noise_px is not None and np.any(params.noise_px > 0)
    rng = np.random.default_rng(params.seed) if noisy else None
    ref, star = goal_view(scenario, params.camera_hat, N)
    f_star, aux_star = star.f, star.aux
    if compiled is not False:
        from . import fast6, fastqp
        out = None
        if fast6.applies(scenario, params, record):     # the same loop, compiled (spherevs[fast]); the QP law in fastqp
            out = (fastqp if c.law == "qp" else fast6).run(scenario, cMo, params, ref, f_star, aux_star, record)
        if out is not None:
            st, why, its, fin, e0, path, fM, tr = out
            res = BatchResult(st, [_reason(w, names, c.divergence_factor) if w[0] else "" for w in why],
                              its, fin, e0, path, fM)
            if tr is not None:
                res.f, res.e, res.v, res.cMo, res.centre, res.valid = tr
            return res
    trace = record == "trace"
    if trace:
        F = np.full((K + 1, N, fs.size), np.nan)
        E = np.full_like(F, np.nan)
        V = np.zeros((K + 1, N, 6))
        P = np.zeros((K + 1, N, 4, 4))
        G = np.full((K + 1, N, 2), np.nan)
        valid = np.zeros((K + 1, N), bool)
    status = np.zeros(N, np.int8)
    why = np.zeros((N, 3), int)       # (kind, detail, k): 1 sphere lost, 2 mark lost, 3 invalid root, 4 diverged
    iterations = np.zeros(N, int)
    final = np.full(N, np.nan)
    e0 = np.full(N, np.nan)
    path = np.zeros(N)
    final_cMo = cMo.copy()
    idx = np.arange(N)                # the runs still going
    prm, rf, fst, axs = params, ref, f_star, aux_star
    arm = scenario.plant
    if arm is not None:                 # eye-in-hand: the target sits at wMo = wMc(q0) cMo(0)
        q = np.broadcast_to(arm.q0, (N, arm.n)).copy()
        wMo = arm.camera_pose(arm.q0) @ cMo
    qp = c.law == "qp"
    images = scenario.images_config is not None
    for k in range(K + 1):
        if progress is not None:
            progress(k, K)
        if images:
            img = observe_images(scenario, cMo, frame=k)
            img.lost = np.where(norm(cMo[:, :3, 3]) <= scenario.target.bounding_radius, 1,
                                img.lost).astype(np.int8)
        else:
            img = observe(scenario, cMo, fs.needs_marks, prm.noise_px if noisy else None, rng)
        with np.errstate(all="ignore"):
            view = view_of(scenario, img, prm.camera_hat, rf)
            lost = img.lost != 0
            if fs.needs_marks:
                mark_code = img.marks_lost.max(-1)
                lost = lost | (mark_code != 0) | (view.bad_mark >= 0)
            if lost.any():
                for j in np.nonzero(lost)[0]:
                    i = idx[j]
                    status[i] = TARGET_LOST
                    if img.lost[j]:
                        why[i] = (1, img.lost[j], k)
                    elif fs.needs_marks and mark_code[j]:
                        m = int(np.argmax(img.marks_lost[j] != 0))
                        why[i] = (2, m * 10 + img.marks_lost[j, m], k)
                    else:
                        why[i] = (3, view.bad_mark[j], k)
            ok = ~lost
            f = np.where(ok[:, None], view.f, fst)       # nothing is computed from a lost view
            aux = None if view.aux is None else tuple(np.where(ok[:, None], a, 1.0) for a in view.aux)
            v, e = control_law(fs, f, fst, prm.radius_estimate, prm.gain, c.interaction,
                               c.max_linear_velocity, c.max_angular_velocity, aux, axs)
        en = norm(e)
        if k == 0:
            e0[:] = en
        e0i = e0[idx]
        ending = np.zeros(len(idx), bool)
        if c.stop_tolerance is not None:
            ending |= ok & (en <= c.stop_tolerance)
        if c.stop_relative is not None:
            ending |= ok & (en <= c.stop_relative * e0i)
        status[idx[ending]] = CONVERGED
        div = ok & ~ending & (~np.isfinite(en) | ~np.all(np.isfinite(v), -1)
                              | (en > c.divergence_factor * np.maximum(e0i, 1e-300)))
        status[idx[div]] = DIVERGED
        why[idx[div], 0], why[idx[div], 2] = 4, k
        ending |= div
        if k == K:
            status[idx[ok & ~ending]] = MAX_ITERATIONS
            ending |= ok
        going = ok & ~ending
        if qp:
            for j in np.nonzero(going)[0]:
                v[j] = _qp_step(scenario, fs, view, j, f, fst, e, v[j], prm, axs, aux,
                                None if arm is None else (arm, q[j]))
        if arm is not None:
            q_next = q.copy()
            for j in np.nonzero(going)[0]:
                q_next[j], st = arm.step(q[j], v[j], c.period)
                assert np.all(q_next[j] >= arm.lower - 1e-9) and np.all(q_next[j] <= arm.upper + 1e-9), \
                    "joint limits violated"
                if st != "ok":                   # the arm cannot follow this twist: the run ends here
                    status[idx[j]] = JOINT_LIMIT if st == "joint_limit" else SINGULAR
                    why[idx[j]] = (5, status[idx[j]], k)
                    going[j] = False
        v = np.where(going[:, None], v, 0.0)
        if trace:
            rows = idx[ok]
            F[k, rows], E[k, rows], V[k, rows] = f[ok], e[ok], v[ok]
            P[k, rows], G[k, rows], valid[k, rows] = cMo[ok], img.centre[ok], True
        final[idx[ok]] = en[ok]
        final_cMo[idx] = cMo
        iterations[idx[going]] += 1
        if not going.any():
            break
        keep = np.nonzero(going)[0]
        if len(keep) < len(idx):
            cMo, v = cMo[keep], v[keep]
        if arm is None:
            parts = exp_parts(v, c.period)
            cMo_next = apply_inverse_twist(cMo, v, c.period, parts)    # = move_camera(cMo, v, T)
            # the camera centre c = -R^T t (target frame) moves by R^T td, td the translation of
            # exp(v T): the path grows by |td|
            path[idx[keep]] += norm(parts[1])
        else:
            q, wMo = q_next[keep], wMo[keep]
            wMc = np.stack([arm.camera_pose(qi) for qi in q])
            cMo_next = inv_pose(wMc) @ wMo
            c0 = -np.einsum("...ji,...j->...i", cMo[:, :3, :3], cMo[:, :3, 3])
            c1 = -np.einsum("...ji,...j->...i", cMo_next[:, :3, :3], cMo_next[:, :3, 3])
            path[idx[keep]] += norm(c1 - c0)
        if len(keep) < len(idx):
            idx = idx[keep]
            prm = params.take(idx)
            rf, fst, axs = _take(ref, idx), f_star[idx], _take(aux_star, idx)
        cMo = cMo_next
    reason = [_reason(w, names, c.divergence_factor) if w[0] else "" for w in why]
    out = BatchResult(status, reason, iterations, final, e0, path, final_cMo)
    if trace:
        last = k + 1
        out.f, out.e, out.v, out.cMo = F[:last], E[:last], V[:last], P[:last]
        out.centre, out.valid = G[:last], valid[:last]
    return out


def _reason(w, names, factor):
    kind, d, k = (int(x) for x in w)
    if kind == 1:
        return f"sphere {LOST_REASONS[d]} at k={k}"
    if kind == 2:
        return f"mark {names[d // 10]} {MARK_REASONS[d % 10]} at k={k}"
    if kind == 3:
        return f"mark {names[d]}: invalid eq-32 root (r^2 <= sin^2 phi) at k={k}"
    if kind == 4:
        return f"|e| > {factor:g} |e_0| or not finite at k={k}"
    if kind == 5:
        return f"the arm cannot follow the twist ({STATUSES[d]}) at k={k}"
    return ""


def _camera_of_run(cam, j):
    """The run-``j`` camera of a camera whose intrinsics may be per-run ``(N, 1)`` arrays."""
    per = {f.name: float(np.ravel(getattr(cam, f.name))[j]) for f in dataclasses.fields(cam)
           if isinstance(getattr(cam, f.name), np.ndarray)}
    return dataclasses.replace(cam, **per) if per else cam


def _qp_step(scenario, fs, view, j, f, fst, e, v_classical, prm, axs, aux, arm_q):
    """Twist of run ``j`` under the QP law (``spherevs.control_qp``): the classical twist when it
    keeps every constraint, else the constrained optimum. Constraints use the controller's estimates
    ``O^ = R^ s`` and ``P^ = R^ (P/R)`` from the image."""
    from . import control_qp as cq
    from .features.sixdof import points_over_R
    c = scenario.control
    Rh = float(prm.radius_estimate[j])
    L = fs.interaction_estimate(f[j], fst[j], Rh, c.interaction, _take(aux, j), _take(axs, j))
    O = Rh * view.s[j]
    P = marks_surface = None
    if fs.needs_marks:
        P1, P2, _ = points_over_R(view.s[j], view.marks[j, 0], view.marks[j, 1], fs.kind)
        P = Rh * np.stack([P1, P2])
        marks_surface = P[list(np.nonzero(scenario.target.on_surface)[0])]
    cam = _camera_of_run(prm.camera_hat, j)
    cons = [cq.image_constraints(cam, O, Rh, P, margin_px=c.margin_px, T=c.period, gamma=c.qp_gamma,
                                 mark_names=scenario.target.mark_names or None)]
    if marks_surface is not None:
        cons.append(cq.mark_visibility_constraints(O, marks_surface, np.radians(c.mark_margin_deg), c.period,
                                                   c.qp_gamma))
    if c.max_linear_velocity is not None or c.max_angular_velocity is not None:
        cons.append(cq.twist_bound_constraints(c.max_linear_velocity, c.max_angular_velocity))
    if arm_q is not None:
        cons.append(cq.joint_limit_constraints(arm_q[0], arm_q[1], c.period))
    gain = prm.gain if isinstance(prm.gain, AdaptiveGain) else float(prm.gain[j])
    return cq.qp_velocity(L, e[j], gain, cons, v_classical=v_classical)[0]


@dataclass
class RunResult:
    """One run: the trace rows (k = 0 .. last) and the summary.

    The rows are those where the target was measured. A run that lost the target at step k has no
    row there; ``lost_row = (k, t, cMo)`` keeps its final state (the true pose where it stopped), and
    :meth:`write` ends ``trace.csv`` with it: ``s`` and ``e`` nan (nothing measured), a zero twist
    (the camera stops), ``o`` the true target centre.
    """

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
    lost_row: tuple | None = None     # (k, t, cMo (4, 4)) of the step where the target was lost
    #: the true camera (for :meth:`plot_image_path`); None when built by hand
    camera: object = dataclasses.field(default=None, repr=False, compare=False)

    def __repr__(self):
        return (f"RunResult(status={self.status!r}, iterations={self.iterations}, "
                f"final_error_norm={self.final_error_norm:.3e}, features={tuple(self.labels)})")

    # -- figures (each a matplotlib Figure outside pyplot: shown once in a notebook, saved with
    # fig.savefig in a script) --
    def _figure(self, draw, projection=None, figsize=(5, 3.6)):
        from .plotting import new_figure
        fig = new_figure(figsize)
        draw(fig.add_subplot(111, projection=projection))
        fig.tight_layout()
        return fig

    def plot_features(self):
        """Feature error ``e = s - s*`` against the iteration; a :class:`matplotlib.figure.Figure`."""
        from .plotting import plot_error
        return self._figure(lambda ax: plot_error(self, ax))

    def plot_velocities(self):
        """Camera twist (m/s, rad/s) against the iteration; a Figure."""
        from .plotting import plot_velocity
        return self._figure(lambda ax: plot_velocity(self, ax))

    def plot_camera_path(self):
        """3-D path of the camera centre in the target frame (m, equal scales); a Figure."""
        from .plotting import plot_camera_path
        return self._figure(lambda ax: plot_camera_path([self], ax=ax), "3d", (5, 4.5))

    def plot_image_path(self, camera=None):
        """Image path of the sphere's centre (px) in ``camera`` (default: the run's camera); a Figure."""
        from .plotting import plot_image_path
        camera = camera if camera is not None else self.camera
        if camera is None:
            raise ValueError("plot_image_path: this result has no camera; pass camera=...")
        return self._figure(lambda ax: plot_image_path([self], camera, ax=ax))

    def figure(self):
        """The four panels (error, velocities, camera path and, with a camera, image path); a Figure."""
        from .plotting import new_figure, plot_camera_path, plot_error, plot_image_path, plot_velocity
        fig = new_figure((10, 7.5))
        plot_error(self, fig.add_subplot(221))
        plot_velocity(self, fig.add_subplot(222))
        plot_camera_path([self], ax=fig.add_subplot(223, projection="3d"))
        if self.camera is not None:
            plot_image_path([self], self.camera, ax=fig.add_subplot(224))
        fig.tight_layout()
        return fig

    # -- notebook display --
    def _summary_rows(self):
        en = self.error_norm()
        return [("status", self.status + (f" ({self.reason})" if self.reason else "")),
                ("iterations", self.iterations), ("features", ", ".join(self.labels)),
                ("initial |e|", f"{en[0]:.4g}" if en.size else "-"),
                ("final |e|", f"{self.final_error_norm:.4g}"),
                ("duration (s)", f"{self.t[-1]:.4g}" if len(self.t) else "-"),
                ("camera path length (m)", f"{self.path_length:.4g}")]

    def _repr_png_(self):
        png = self.__dict__.get("_png")
        if png is None:
            from .plotting import figure_png
            png = self.__dict__["_png"] = figure_png(self.figure())
        return png

    def _repr_html_(self):
        import base64
        from .plotting import html_table
        img = base64.b64encode(self._repr_png_()).decode("ascii")
        return (html_table(self._summary_rows(), caption="spherevs run")
                + f"<img src='data:image/png;base64,{img}' alt='run panels' style='max-width:100%'/>")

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

    def trace_table(self):
        """``(columns, rows)`` of ``trace.csv``: one row per measured step, and for a run that lost
        the target a final-state row (k where it was lost, s and e nan, zero twist, true ``o``)."""
        n = self.f.shape[1]
        cols = (["k", "t"] + [f"s_{i + 1}" for i in range(n)] + [f"e_{i + 1}" for i in range(n)]
                + ["v_x", "v_y", "v_z", "w_x", "w_y", "w_z", "o_x", "o_y", "o_z"])
        data = np.column_stack([self.k, self.t, self.f, self.e, self.v, self.o]).reshape(-1, len(cols))
        if self.lost_row is not None:
            k, t, M = self.lost_row
            end = np.concatenate([[k, t], np.full(2 * n, np.nan), np.zeros(6), np.asarray(M, float)[:3, 3]])
            data = np.vstack([data, end])
        return cols, data

    def write(self, out_dir):
        """Write ``trace.csv`` and ``summary.json`` into ``out_dir``, each atomically (a failure
        leaves the previous file or none); :class:`spherevs.fileio.FileError` names the file that
        could not be written."""
        import pathlib
        from .fileio import FileError, atomic_path, write_atomic
        out = pathlib.Path(out_dir)
        if out.exists() and not out.is_dir():
            raise FileError(f"{out}: cannot write the results (exists and is not a folder)")
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise FileError(f"{out}: cannot create the results folder ({exc.strerror})") from None
        cols, data = self.trace_table()
        with atomic_path(out / "trace.csv") as tmp, open(tmp, "w") as fh:
            fh.write(",".join(cols) + "\n")
            for lo in range(0, len(data), 4096):      # streamed: the text never sits in memory whole
                fh.write("".join(str(int(row[0])) + "," + ",".join(f"{x:.17g}" for x in row[1:]) + "\n"
                                 for row in data[lo:lo + 4096]))
        write_atomic(out / "summary.json", json.dumps(_json_safe(self.summary()), indent=2, allow_nan=False) + "\n")


def _json_safe(d):
    """A summary dict with non-finite floats as None (valid JSON)."""
    return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in d.items()}


def result_of(batch, scenario, i=0):
    """The :class:`RunResult` of run ``i`` of a :class:`BatchResult`."""
    rows = np.nonzero(batch.valid[:, i])[0]
    lost_row = None
    if STATUSES[batch.status[i]] == "target_lost":   # lost at the step after its last measured row
        k = int(rows[-1]) + 1 if rows.size else 0
        lost_row = (k, k * scenario.control.period, batch.final_cMo[i].copy())
    return RunResult(
        k=rows, t=rows * scenario.control.period, f=batch.f[rows, i], e=batch.e[rows, i],
        v=batch.v[rows, i], cMo=batch.cMo[rows, i], centre=batch.centre[rows, i],
        labels=feature_set_of(scenario).labels,
        status=STATUSES[batch.status[i]], reason=batch.reason[i] or None,
        iterations=int(batch.iterations[i]), final_error_norm=float(batch.final_error_norm[i]),
        goal_cMo=scenario.goal_cMo, camera=scenario.camera, lost_row=lost_row)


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

    def run(self, progress=None):
        """Run the loop; ``progress(k, K)`` is called before each step of the NumPy path (e.g. the
        image loop). Returns the :class:`RunResult` (also kept as ``history``)."""
        self.history = result_of(run_batch(self.scenario, progress=progress), self.scenario)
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
