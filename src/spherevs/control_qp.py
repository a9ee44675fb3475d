r"""Constrained visual servoing: the law (19) as a quadratic program with visibility and joint limits.

The paper's conclusion names as future work taking "explicitly into account the visibility of the
marks of the special sphere, as well as joint limits constraints". This module gives one control
step of such a law for one run: the camera twist ``v = (v, w)`` (current camera frame, m/s and rad/s)
that best realises the classical exponential decrease of the error while keeping, to first order
over the next period ``T``, the sphere inside the image, each mark on the visible dome hat and inside
the image, and the arm's joints inside their limits.

QP law
------
With ``e = s - s*``, the estimated interaction matrix ``L^`` ``(n, 6)`` and the gain ``lambda``,
the classical law (19) ``v = -lambda L^+ e`` is the least-squares solution of ``L^ v = -lambda e``
(the twist whose predicted feature rate is the desired exponential decrease). The QP law solves

    minimise   (1/2) |L^ v + lambda e|_W^2 + (eps/2) |v|^2 + (sigma_r^2/2) |P0 v|^2
               subject to   A v <= b                                                       (Q1)

i.e. ``(1/2) v^T H v + c^T v`` with ``H = L^T W L + eps I6 + sigma_r^2 P0``, ``c = lambda L^T W e``,
where ``W`` is a diagonal (or full, positive semi-definite) weight on the feature errors (default
``I``), ``sigma_r`` the smallest singular value of ``W^1/2 L^`` above the rank cut-off (1e-6 of the
largest) and ``eps = regularisation * sigma_r^2``, which makes ``H`` positive definite while biasing the
task by at most ``regularisation`` (relative). ``P0`` projects onto the null space of ``W^1/2 L^`` (zero
for a full-rank ``L^``): for a rank-deficient ``L^`` (the 3-feature sets on 6 DOF) a twist the features
do not observe costs as much as one along their least observed direction. Without that term (the law
until 2026-12-22) those directions cost ``eps |v|^2`` only, and a constraint the task could not meet was
met through them: twists of up to 4e3 m/s (ellipse), and a problem so ill-conditioned (1e5 from ``x`` to
``v`` below) that rounding moved the twist by up to 4e-6. Unconstrained, the optimum is still the
minimum-norm solution ``-lambda L^+ e``: (Q1) extends (19) rather than changes it.

A non-finite ``L^`` or ``e`` (a feature at its singularity, e.g. sp's angle at ``rho = 0``) poses no
(Q1): the classical twist if it keeps the rows, else the zero twist with status ``"failed"``.

Numerics: with ``W^1/2 L^ = U Sigma V^T`` and ``D = Sigma^T Sigma + eps I`` (``sigma_r^2 + eps`` on the
null space), the solver sees the
variables ``x = D^1/2 V^T v``, in which the Hessian is the identity (``v = V D^-1/2 x``; rows
re-normalised); this makes the solution accurate even when ``L^`` mixes 1/R-scaled translations with
unit rotations or has a null space.

Unconstrained step: the classical twist ``v0 = -lambda (W^1/2 L^)^+ W^1/2 e`` (``= -lambda L^+ e`` for
``W = I``; or the twist the caller passes as ``v_classical``) is computed first; when it satisfies every
constraint (to ``tol``) it is returned unchanged with status ``"unconstrained"``: away from the
constraints the QP law *is* the classical law, bit for bit. Otherwise (Q1) is solved by the built-in
dense dual active-set solver :mod:`spherevs.qp_solver` (Goldfarb-Idnani, exact to rounding, numba-compiled
when ``spherevs[fast]`` is installed; optionally warm-started from the previous step's active rows), or
with ``solver="proxsuite"`` (or another ``qpsolvers`` name) through ``qpsolvers``, the reference of the
tests; status ``"constrained"`` (or ``"unconstrained"`` if no row ends up active).

Infeasible constraints (e.g. a mark already inside its angular margin that cannot be brought back in
one step within the twist bounds): every constraint is either *hard* (twist bounds and joint limits,
built so that ``v = 0`` always satisfies them) or *soft* (image and mark visibility). When (Q1) has no
solution, the elastic problem

    minimise   (1/2) v^T H v + c^T v + (rho/2) |t|^2   s.t.  A_soft v - t <= b_soft,  t >= 0,
               A_hard v <= b_hard                                                         (Q2)

is solved (``rho = relax_penalty`` in the variables ``x`` above, where the task Hessian is ``I``): it
is always feasible (``v = 0``), and its twist (approximately) minimises the squared violations of the
soft rows -- rows scaled to unit norm, so that ``t_i`` is the Euclidean distance, in twist space, from
``v`` to the half-space of row ``i`` -- and then the task. Status ``"relaxed"``. It may be abrupt (it
goes as far towards the soft rows as the hard rows allow): ``gamma < 1`` below makes recovery gradual.
If the solver fails even then, the zero twist is returned with status ``"failed"`` (it satisfies every
hard row and every soft row that holds now).

First-order constraints
-----------------------
Every constraint bounds a scalar ``g`` of the current image / configuration whose rate is linear in
the twist, ``g_dot = G v`` (``G`` ``(1, 6)``, an interaction-matrix row). Predicting one period ahead,
``g(k+1) ~= g(k) + T G v``, and asking ``g(k+1) <= g_max`` gives the row

    T G v <= gamma (g_max - g(k))                                                         (C1)

(``>=`` bounds change sign). ``gamma`` in ``(0, 1]`` lets the quantity close at most that fraction of
its remaining distance to the bound in one period: ``gamma = 1`` is the plain first-order prediction;
``gamma < 1`` absorbs the second-order error and approaches the bound geometrically (a velocity
damper). Motion of scene points seen from the moving camera (derivations §1): a fixed point ``X`` moves as
``X_dot = -v - w x X = [-I3, [X]x] v``.

(a) Image of a point (:func:`point_pixel_interaction`). Unified camera (eqs 10, 20),
    ``m = (X, Y) / (Z + xi |X|)``, ``(u, v) = (u0 + ax mx, v0 + ay my)``, so
    ``d(u, v)/dt = K_p (dm/dX) [-I3, [X]x] v`` with ``K_p = diag(ax, ay)`` and
    ``dm/dX = [[1, 0, 0], [0, 1, 0]] / D - (X, Y)^T (e3 + xi X/|X|)^T / D^2``, ``D = Z + xi |X|``.
    For ``xi = 0`` this is the classical point interaction matrix
    ``L_x = [[-1/Z, 0, x/Z, xy, -(1+x^2), y], [0, -1/Z, y/Z, 1+y^2, -xy, -x]]`` (times ``ax``, ``ay``).
    Fisheye: ``d(u, v)/dX`` by central differences of ``camera.project``.

(b) The sphere inside the image with a margin ``m`` px: its four image extremes
    ``u_min >= m``, ``u_max <= width - m``, ``v_min >= m``, ``v_max <= height - m`` (the whole contour
    inside the margin box iff its bounding box is). At an extreme the image contour is tangent to the
    side; the contour point there images a tangent point ``X*`` of the sphere (contour generator).
    Although the contour generator slides on the sphere as the camera moves, the sliding lies in the
    tangent plane at ``X*``, spanned by the viewing ray (which does not move the image point) and the
    generator's tangent (which moves it along the image contour, i.e. along the side). So the rate of
    the extreme equals that of the image of ``X*`` held fixed: ``u_max_dot = [(a) row u at X*] v``,
    exact to first order (the envelope theorem for the max over the contour).
    Perspective camera, exact extremes: the planes through ``C`` containing the image vertical
    ``x = const`` and tangent to the sphere satisfy ``|Ox - x Oz| = R sqrt(1 + x^2)``, so

        x_min,max = (Ox Oz -+ R sqrt(Ox^2 + Oz^2 - R^2)) / (Oz^2 - R^2)                     (C2)

    (and the same with ``Oy`` for ``y``; it needs ``Oz > R``, the tangent cone in front of the camera),
    the same box as ``gx +- 2 sqrt(n20)`` from the moments; ``X*`` is the foot of the perpendicular from
    ``O`` to that plane. Other cameras: ``X*`` is the extreme of ``n_contour`` sampled tangent points
    ``K_O ms_j`` (eq 6, ``K_O = sqrt(|O|^2 - R^2)``), refined by a parabola through the extreme sample
    and its neighbours (error ~1e-8 of the image size for 64 samples). The paracatadioptric dead zone
    and ``msz + xi > 0`` are not constrained.

(c) Each mark ``P`` on the visible dome hat with an angular margin (:func:`mark_visibility_constraints`).
    With the outward normal ``n = (P - O)/R`` and the direction to the camera ``-P/|P|``,
    ``c = cos(angle) = -(P - O)^T P / (R |P|)``; the mark faces the camera iff ``c > 0`` (the test of
    :func:`spherevs.measurement.mark_visibility`) and ``angle <= 90 deg - margin`` iff
    ``c >= sin(margin)``. With ``a = P - O`` (a free vector, ``a_dot = -w x a``),
    ``P_dot = -v - w x P`` and ``rho = |P|``:

        c_dot = (1 / (R rho)) (a - (a^T p) p)^T v,     p = P / rho                         (C3)

    -- the rotation terms cancel (the angle depends only on where the camera is). For the CC target,
    P3 lies in the tangent plane at P1, so P1 facing the camera implies that the ball does not hide P3:
    constraining P1 suffices for occlusion; P3 gets the image rows of (a).

(d) Joint limits (:func:`joint_limit_constraints`), over ``v`` with the bounds mapped through the
    plant's own resolution ``q_dot = M(q) v`` (``M = J^+`` or the DLS inverse,
    :meth:`spherevs.plants.ArmPlant.resolution_matrix`), so the joint velocities the plant will
    actually command are bounded:

        lo_i <= (M v)_i <= hi_i,  hi_i = min(q_dot_max_i, max(0, gamma (q_max_i - delta - q_i) / T)),
                                  lo_i = max(-q_dot_max_i, min(0, gamma (q_min_i + delta - q_i) / T))   (C4)

    (``delta`` a position margin, rad). Inside the margin band a joint may not move further towards its
    limit, but is not forced back, so ``v = 0`` is feasible: these rows are hard. With ``v = J q_dot``
    and ``M`` the plant's inverse, optimising over ``v`` is the same as optimising over ``q_dot`` with
    ``L^ J`` for a square full-rank ``J``.

Twist bounds (:func:`twist_bound_constraints`) ``|v_i| <= v_max``, ``|w_i| <= w_max`` (hard) replace
ViSP's saturation (which would rescale a constrained twist and break its rows).

Compiled path: in a closed loop (:func:`spherevs.simulation.run_batch`) the six-DOF sets under this law
run in :mod:`spherevs.fastqp`, which builds the same rows and solves the same (Q1)-(Q2) in compiled code
(tested against this module to 1e-9); the functions here stay the reference and serve every other case.

What to pass: the controller knows ``s = O/R`` and, from the marks, ``P/R``
(:func:`spherevs.features.sixdof.points_over_R`); the builders take ``O^ = R^ s`` and ``P^ = R^ (P/R)``
with the estimated radius and the controller's (estimated) camera. The image extremes (C2) depend on
``s`` only; the rates, like ``Ls``, scale their translation part with ``1/R^``.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .cameras import ContourCamera
from .projection import _orthonormal_basis
from .qp_solver import QP_SOLVER_STATUSES, solve_prepared

__all__ = ["LinearConstraint", "QPSolution", "QP_STATUSES", "qp_velocity", "solve_velocity_qp",
           "point_pixel_interaction", "sphere_image_extremes", "image_constraints",
           "mark_visibility_cosine", "mark_visibility_margin", "mark_visibility_constraints",
           "joint_limit_constraints", "twist_bound_constraints", "stack_constraints", "default_solver"]

#: statuses of one QP step (see the module docstring)
QP_STATUSES = ("unconstrained", "constrained", "relaxed", "failed")


@dataclass
class LinearConstraint:
    """Rows ``A v <= b`` on the camera twist ``v`` ``(6,)``.

    Attributes
    ----------
    A : ndarray, shape (m, 6)
    b : ndarray, shape (m,)
    names : tuple of str
        One label per row (e.g. ``"sphere u_max"``, ``"mark P1 visibility"``, ``"joint 3 upper"``).
    hard : bool
        Hard rows are never relaxed (they must admit ``v = 0``); soft rows may be, see (Q2).
    """

    A: np.ndarray
    b: np.ndarray
    names: tuple = ()
    hard: bool = False

    def __post_init__(self):
        self.A = np.atleast_2d(np.asarray(self.A, float)).reshape(-1, 6)
        self.b = np.asarray(self.b, float).reshape(-1)
        if self.A.shape[0] != self.b.shape[0]:
            raise ValueError(f"LinearConstraint: A has {self.A.shape[0]} rows, b has {self.b.shape[0]}")
        if not self.names:
            self.names = tuple(f"row {i}" for i in range(self.b.shape[0]))
        if len(self.names) != self.b.shape[0]:
            raise ValueError("LinearConstraint: one name per row")

    def __len__(self):
        return self.b.shape[0]

    def residual(self, v):
        """``A v - b`` ``(m,)``: positive entries are violations."""
        return self.A @ np.asarray(v, float) - self.b


def stack_constraints(constraints):
    """``(A, b, names, hard)`` of a list of :class:`LinearConstraint`, rows concatenated."""
    constraints = [c for c in constraints if c is not None and len(c)]
    if not constraints:
        return np.zeros((0, 6)), np.zeros(0), (), np.zeros(0, bool)
    A = np.concatenate([c.A for c in constraints])
    b = np.concatenate([c.b for c in constraints])
    names = tuple(n for c in constraints for n in c.names)
    hard = np.concatenate([np.full(len(c), c.hard) for c in constraints])
    return A, b, names, hard


# -- (a) image of a point ----------------------------------------------------------------------------
# (each row written once, elementwise: on arrays here, on scalars in the compiled kernel, fastqp)
def perspective_point_rows(X0, X1, X2):
    """The rows ``(u, v)`` of a fixed point's pixel interaction for a perspective camera before the
    scale ``(ax, ay)``: the classical ``L_x`` of the normalised point, 6 terms each (module docstring (a))."""
    iz = 1.0 / X2
    x, y = X0 * iz, X1 * iz
    z = 0.0 * iz
    return (-iz, z, x * iz, x * y, -(1 + x * x), y), (z, -iz, y * iz, 1 + y * y, -x * y, -x)


def unified_point_jacobian(X0, X1, X2, xi):
    """``d(mx, my)/dX`` of the unified model's normalised projection ``m = (X, Y)/(Z + xi |X|)`` (before
    the distortion and the scale ``(ax, ay)``): two rows of 3 (module docstring (a))."""
    rho = np.sqrt(X0 * X0 + X1 * X1 + X2 * X2)
    D = X2 + xi * rho
    g0, g1, g2 = xi * X0 / rho, xi * X1 / rho, 1.0 + xi * X2 / rho        # dD/dX
    DD = D * D
    return ((1.0 / D - X0 * g0 / DD, 0.0 - X0 * g1 / DD, 0.0 - X0 * g2 / DD),
            (0.0 - X1 * g0 / DD, 1.0 / D - X1 * g1 / DD, 0.0 - X1 * g2 / DD))


def motion_row(d0, d1, d2, X0, X1, X2):
    """A fixed point's rate row ``d [-I3, [X]x]`` from a gradient ``d = d(.)/dX``: 6 terms (module
    docstring (a): ``X_dot = -v - w x X``)."""
    return -d0, -d1, -d2, d1 * X2 - d2 * X1, -d0 * X2 + d2 * X0, d0 * X1 - d1 * X0


def perspective_extreme(c, Oz, R, sign):
    """(C2) for a perspective camera: the normalised extreme ``x`` (``sign`` -1: min, +1: max) of the
    sphere's image along the axis of the centre's coordinate ``c``, and the unit normal ``(n_c, n_z)`` of
    the tangent plane ``X_c = x Z`` that images it."""
    a = Oz * Oz - R * R
    x = (c * Oz + sign * R * np.sqrt(c * c + a)) / a
    nn = np.sqrt(1.0 + x * x)
    return x, 1.0 / nn, -x / nn


def mark_visibility_row(O0, O1, O2, P0, P1, P2):
    """(C3) of a surface mark ``P`` on the sphere of centre ``O`` (camera frame): the cosine
    ``c = -(P - O)^T P / (|P - O| |P|)`` and its gradient in the camera's translation (3 terms; the
    rotation does not change it)."""
    a0, a1, a2 = P0 - O0, P1 - O1, P2 - O2
    Rm = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    rho = np.sqrt(P0 * P0 + P1 * P1 + P2 * P2)
    p0, p1, p2 = P0 / rho, P1 / rho, P2 / rho
    c = -(a0 * P0 + a1 * P1 + a2 * P2) / (Rm * rho)
    ap = a0 * p0 + a1 * p1 + a2 * p2
    return c, (a0 - ap * p0) / (Rm * rho), (a1 - ap * p1) / (Rm * rho), (a2 - ap * p2) / (Rm * rho)


def _projection_jacobian(camera, X):
    """``d(u, v)/dX`` ``(..., 2, 3)`` of the camera's pixel projection at camera-frame points ``X``."""
    X = np.asarray(X, float)
    if isinstance(camera, ContourCamera):
        h = 1e-7 * np.linalg.norm(X, axis=-1)[..., None, None] * np.eye(3)
        Xp = X[..., None, :] + h
        Xm = X[..., None, :] - h
        d = (camera.project(Xp) - camera.project(Xm)) / (2 * h.sum(-1)[..., None])   # (..., 3, 2)
        return np.swapaxes(d, -1, -2)
    du, dv = unified_point_jacobian(X[..., 0], X[..., 1], X[..., 2], camera.xi)
    dm = np.stack([np.stack(du, -1), np.stack(dv, -1)], -2)
    return dm * np.array([camera.ax, camera.ay])[:, None]


def point_pixel_interaction(camera, X):
    """Pixel interaction matrix of fixed 3-D points: ``d(u, v)/dt = L v``, ``(..., 3) -> (..., 2, 6)``.

    ``L = d(u, v)/dX [-I3, [X]x]`` (module docstring (a)); for a perspective camera this is
    ``diag(px, py)`` times the classical ``L_x`` of the normalised point.

    Parameters
    ----------
    camera : UnifiedCamera, PerspectiveCamera or FisheyeCamera
    X : array_like, shape (..., 3)
        Points in the camera frame, m.

    Returns
    -------
    ndarray, shape (..., 2, 6)
        px per (m/s) and px per (rad/s).
    """
    X = np.asarray(X, float)
    X0, X1, X2 = X[..., 0], X[..., 1], X[..., 2]
    closed = not isinstance(camera, ContourCamera) and camera.xi == 0.0          # the closed form L_x
    if closed:
        lu, lv = perspective_point_rows(X0, X1, X2)
    else:
        J = _projection_jacobian(camera, X)                                       # (..., 2, 3), in px
        lu, lv = (motion_row(J[..., r, 0], J[..., r, 1], J[..., r, 2], X0, X1, X2) for r in (0, 1))
    L = np.stack([np.stack(np.broadcast_arrays(*lu), -1), np.stack(np.broadcast_arrays(*lv), -1)], -2)
    return L * np.array([camera.ax, camera.ay])[:, None] if closed else L


# -- (b) sphere inside the image ---------------------------------------------------------------------
def _perspective_tangent_points(O, R):
    """Normalised extremes ``(x_min, x_max, y_min, y_max)`` (C2) and their tangent points ``X*`` ``(4, 3)``."""
    Oz = O[2]
    a = Oz * Oz - R * R
    if not a > 0 or not Oz > 0:
        raise ValueError("image_constraints: the sphere's tangent cone is not in front of the camera "
                         f"(Oz = {Oz:.6g} m <= R = {R:.6g} m): its image is unbounded")
    x, nc, nz = perspective_extreme(O[[0, 0, 1, 1]], Oz, R, np.array([-1.0, 1.0, -1.0, 1.0]))   # (C2)
    n = np.zeros((4, 3))                                      # unit normals of the planes X_i = x Z
    n[[0, 1, 2, 3], [0, 0, 1, 1]] = nc
    n[:, 2] = nz
    return x, O - (n @ O)[:, None] * n                        # feet of the perpendiculars from O


def sphere_image_extremes(camera, O, R, n_contour=64):
    """Image extremes of a sphere and the tangent points that image them.

    Parameters
    ----------
    camera : UnifiedCamera, PerspectiveCamera or FisheyeCamera
    O : array_like, shape (3,)
        Sphere centre, camera frame, m.
    R : float
        Radius, m.
    n_contour : int
        Samples of the contour for non-perspective cameras.

    Returns
    -------
    extremes : ndarray, shape (4,)
        ``(u_min, u_max, v_min, v_max)``, px.
    points : ndarray, shape (4, 3)
        The tangent points ``X*`` (camera frame, m) imaged at those extremes.
    """
    O = np.asarray(O, float)
    R = float(R)
    if not isinstance(camera, ContourCamera) and camera.xi == 0.0:
        x, X = _perspective_tangent_points(O, R)
        return np.array([camera.u0, camera.u0, camera.v0, camera.v0]) + np.repeat(
            [camera.ax, camera.ay], 2) * x, X
    d = np.linalg.norm(O)
    if not d > R:
        raise ValueError("image_constraints: the camera is inside the sphere")
    # tangent points K_O ms(t), ms(t) = sqrt(1 - r^2) os + r (cos t e1 + sin t e2)  (eq 6)
    os = O / d
    r = R / d
    e1, e2 = _orthonormal_basis(os)

    def points(t):
        t = np.asarray(t, float)[..., None]
        return d * np.sqrt(1 - r * r) * (np.sqrt(1 - r * r) * os + r * (np.cos(t) * e1 + np.sin(t) * e2))

    n = int(n_contour)
    t = 2 * np.pi * np.arange(n) / n
    uv = camera.project(points(t))
    ext, best = np.zeros(4), np.zeros(4)
    for k, (col, sign) in enumerate(((0, -1.0), (0, 1.0), (1, -1.0), (1, 1.0))):
        f = sign * uv[:, col]
        j = int(np.argmax(f))
        fm, f0, fp = f[j - 1], f[j], f[(j + 1) % n]
        curv = fm - 2 * f0 + fp
        delta = 0.5 * (fm - fp) / curv if curv < 0 else 0.0                       # parabolic refinement
        best[k] = t[j] + np.clip(delta, -1.0, 1.0) * (2 * np.pi / n)
    X = points(best)
    uv = camera.project(X)
    ext = np.array([uv[0, 0], uv[1, 0], uv[2, 1], uv[3, 1]])
    return ext, X


def image_constraints(camera, O, R, marks_P=None, margin_px=10.0, T=0.04, gamma=1.0,
                      mark_names=None, n_contour=64, sphere=True):
    """Rows keeping the sphere and the marks inside the image with a margin (module docstring (a)-(b)).

    Parameters
    ----------
    camera : UnifiedCamera, PerspectiveCamera or FisheyeCamera
        The controller's camera (estimated intrinsics).
    O : array_like, shape (3,)
        Sphere centre, camera frame, m (the controller's ``R^ s``).
    R : float
        Radius, m (``R^``).
    marks_P : array_like, shape (m, 3), optional
        Marks, camera frame, m; each gets four rows (its pixel inside the margin box).
    margin_px : float
        Margin from the image border, px.
    T : float
        Period, s.
    gamma : float
        Fraction of the remaining distance that may be closed in one period, (C1).
    mark_names : sequence of str, optional
        Labels of the marks (default ``P1``, ``P2``, ...).
    n_contour : int
        Contour samples for non-perspective cameras.
    sphere : bool
        Include the four sphere rows.

    Returns
    -------
    LinearConstraint
        Soft rows, px units: ``4 (sphere) + 4 m`` rows.
    """
    # each row bounds one image coordinate of one point: (point X, coordinate 0/1, side -1 min/+1 max)
    pts, vals, coord, side, names = [], [], [], [], []
    if sphere:
        ext, X = sphere_image_extremes(camera, O, R, n_contour)
        pts.append(X), vals.append(ext)
        names += ["sphere u_min", "sphere u_max", "sphere v_min", "sphere v_max"]
    if marks_P is not None:
        P = np.atleast_2d(np.asarray(marks_P, float))
        labels = mark_names or [f"P{i + 1}" for i in range(P.shape[0])]
        uv = camera.project(P)
        pts.append(np.repeat(P, 4, 0))
        vals.append(uv[:, [0, 0, 1, 1]].reshape(-1))
        names += [f"mark {lab} {c}" for lab in labels for c in ("u_min", "u_max", "v_min", "v_max")]
    if not pts:
        return LinearConstraint(np.zeros((0, 6)), np.zeros(0), ())
    X = np.concatenate(pts)
    vals = np.concatenate(vals)
    m = X.shape[0] // 4
    coord = np.tile([0, 0, 1, 1], m)
    side = np.tile([-1.0, 1.0, -1.0, 1.0], m)
    Lp = point_pixel_interaction(camera, X)                                          # (4m, 2, 6)
    A = T * side[:, None] * Lp[np.arange(4 * m), coord]                              # (C1)
    size = np.where(coord == 0, camera.width, camera.height)
    b = gamma * np.where(side < 0, vals - margin_px, size - margin_px - vals)
    return LinearConstraint(A, b, tuple(names))


# -- (c) marks on the visible dome hat ---------------------------------------------------------------
def mark_visibility_cosine(O, P):
    """``c = cos`` of the angle between a surface mark's outward normal and the direction to the camera.

    ``c = -(P - O)^T P / (|P - O| |P|)``; the mark faces the camera iff ``c > 0``.
    Shapes ``O`` ``(..., 3)``, ``P`` ``(..., 3)`` or ``(..., m, 3)``; returns ``(...)`` or ``(..., m)``.
    """
    O = np.asarray(O, float)
    P = np.asarray(P, float)
    if P.ndim == O.ndim + 1:
        O = O[..., None, :]
    return mark_visibility_row(O[..., 0], O[..., 1], O[..., 2], P[..., 0], P[..., 1], P[..., 2])[0]


def mark_visibility_margin(O, P):
    """Angle (rad) from a surface mark's viewing angle to the visibility limit, ``asin(c)``:
    90 deg minus the angle between its normal and the direction to the camera; ``< 0`` when hidden."""
    return np.arcsin(np.clip(mark_visibility_cosine(O, P), -1.0, 1.0))


def mark_visibility_constraints(O, P_marks, margin_rad=np.radians(10.0), T=0.04, gamma=1.0,
                                mark_names=None):
    """Rows keeping each surface mark on the visible dome hat with an angular margin, (C3).

    ``c(k+1) >= sin(margin)``: ``-T c_dot_row v <= gamma (c - sin(margin))``.

    Parameters
    ----------
    O : array_like, shape (3,)
        Sphere centre, camera frame, m.
    P_marks : array_like, shape (m, 3)
        Marks ON THE SURFACE, camera frame, m (their radius is ``|P - O|``); pass only surface marks
        (P1 of the CC target; P1, P2 of the special sphere).
    margin_rad : float
        Angular margin below 90 deg, rad.
    T : float
        Period, s.
    gamma : float
        See (C1).
    mark_names : sequence of str, optional

    Returns
    -------
    LinearConstraint
        Soft rows (unitless cosines), one per mark, with a zero rotational part.
    """
    O = np.asarray(O, float)
    P = np.atleast_2d(np.asarray(P_marks, float))
    c, g0, g1, g2 = mark_visibility_row(O[0], O[1], O[2], P[:, 0], P[:, 1], P[:, 2])   # (C3)
    A = np.zeros((P.shape[0], 6))
    A[:, 0], A[:, 1], A[:, 2] = -T * g0, -T * g1, -T * g2
    b = gamma * (c - np.sin(margin_rad))
    labels = mark_names or [f"P{i + 1}" for i in range(P.shape[0])]
    return LinearConstraint(A, b, tuple(f"mark {n} visibility" for n in labels))


# -- (d) joint limits and twist bounds ---------------------------------------------------------------
def joint_limit_constraints(plant, q, T, margin=0.0, gamma=1.0):
    """Hard rows (C4): joint position limits over one period and velocity limits, on the twist.

    Parameters
    ----------
    plant : spherevs.plants.ArmPlant
        Anything with ``resolution_matrix(q)`` ``(n, 6)``, ``lower``, ``upper`` ``(n,)`` (rad) and
        ``velocity_limits`` ``(n,)`` (rad/s).
    q : array_like, shape (n,)
        Joint positions, rad.
    T : float
        Period, s.
    margin : float
        Position margin ``delta`` inside the limits, rad.
    gamma : float
        See (C1).

    Returns
    -------
    LinearConstraint
        ``2 n`` hard rows ``M v <= hi``, ``-M v <= -lo`` (rad/s units).
    """
    q = np.asarray(q, float)
    M = plant.resolution_matrix(q)
    vmax = np.asarray(plant.velocity_limits, float)
    hi = np.minimum(vmax, np.maximum(0.0, gamma * (plant.upper - margin - q) / T))
    lo = np.maximum(-vmax, np.minimum(0.0, gamma * (plant.lower + margin - q) / T))
    n = M.shape[0]
    names = tuple(f"joint {i + 1} upper" for i in range(n)) + tuple(f"joint {i + 1} lower" for i in range(n))
    return LinearConstraint(np.concatenate([M, -M]), np.concatenate([hi, -lo]), names, hard=True)


def twist_bound_constraints(max_linear=None, max_angular=None):
    """Hard box rows ``|v_i| <= max_linear`` (m/s), ``|w_i| <= max_angular`` (rad/s); None for no bound."""
    rows, b, names = [], [], []
    for lim, offset, label in ((max_linear, 0, "v"), (max_angular, 3, "w")):
        if lim is None:
            continue
        for i in range(3):
            e = np.zeros(6)
            e[offset + i] = 1.0
            rows += [e, -e]
            b += [lim, lim]
            names += [f"|{label}_{'xyz'[i]}| upper", f"|{label}_{'xyz'[i]}| lower"]
    if not rows:
        return LinearConstraint(np.zeros((0, 6)), np.zeros(0), (), hard=True)
    return LinearConstraint(np.array(rows), np.array(b), tuple(names), hard=True)


# -- the QP --------------------------------------------------------------------------------------------
@dataclass
class QPSolution:
    """One QP step.

    Attributes
    ----------
    v : ndarray (6,)
        Camera twist, m/s and rad/s.
    status : str
        One of :data:`QP_STATUSES`.
    v_classical : ndarray (6,)
        The unconstrained candidate ``-lambda L^+ e`` (or the one passed in).
    active : tuple of str
        Names of the rows at their bound (normalised residual above ``-active_tol``).
    violation : float
        Largest normalised residual of ``A v - b`` (twist units; ``<= tol`` unless relaxed/failed).
    gain : float
        The ``lambda`` used.
    solve_time : float
        Wall time of the whole step, s.
    info : dict
        ``solver``, ``unfixable_rows`` (zero rows that can never hold), ``message``; when (Q1) was
        solved: ``active_rows`` (names of the rows the solver held active: a warm start for the next
        step) and ``qp`` = ``(H, c, A, b)``, the last problem solved, in the solver's variables ((Q1):
        ``H = I``; (Q2) when relaxed).
    """

    v: np.ndarray
    status: str
    v_classical: np.ndarray
    active: tuple = ()
    violation: float = 0.0
    gain: float = 0.0
    solve_time: float = 0.0
    info: dict = field(default_factory=dict)


def _weight_matrix(weights, n):
    if weights is None:
        return None
    w = np.asarray(weights, float)
    if w.ndim == 1:
        if w.shape != (n,) or np.any(w < 0):
            raise ValueError(f"qp_velocity: weights must be {n} non-negative values")
        return np.diag(w)
    if w.shape != (n, n):
        raise ValueError(f"qp_velocity: weights must be ({n},) or ({n}, {n})")
    return 0.5 * (w + w.T)


#: The built-in solver (:mod:`spherevs.qp_solver`, Goldfarb-Idnani dual active set, no extra needed).
ACTIVE_SET = "active_set"


def _solve(P, q, G, h, solver, tol, warm=None):
    """``argmin (1/2) x^T P x + q^T x`` s.t. ``G x <= h``; ``(x or None, message, active rows)``.

    ``solver`` is :data:`ACTIVE_SET` (:func:`spherevs.qp_solver.solve_qp`, warm-started from the rows
    ``warm``), ``"proxsuite"`` (= qpsolvers' ``"proxqp"``) or another qpsolvers name."""
    if solver == ACTIVE_SET:                                     # arrays built here: finite, float64
        x, _, status, active, _ = solve_prepared(
            np.ascontiguousarray(P), np.ascontiguousarray(q), np.ascontiguousarray(G),
            np.ascontiguousarray(h), None if not warm else np.asarray(warm, np.int64))
        if status != 0 or not np.isfinite(x).all():
            return None, QP_SOLVER_STATUSES[status], ()
        return x, "solved", tuple(active.tolist())
    import qpsolvers
    name = "proxqp" if solver == "proxsuite" else solver
    problem = qpsolvers.Problem(P, q, G if G.shape[0] else None, h if h.shape[0] else None)
    opts = {"eps_abs": tol, "eps_rel": 0.0} if name == "proxqp" else {}
    try:
        sol = qpsolvers.solve_problem(problem, solver=name, **opts)
    except Exception as exc:                                    # solver errors -> handled as failure
        return None, f"{type(exc).__name__}: {exc}", ()
    if not sol.found or sol.x is None or not np.all(np.isfinite(sol.x)):
        return None, "no solution found", ()
    return np.asarray(sol.x, float), "solved", ()


def default_solver():
    """The default QP solver: :data:`ACTIVE_SET` (built in, always available)."""
    return ACTIVE_SET


def _check_solver(solver):
    if solver == ACTIVE_SET:
        return
    try:
        import qpsolvers
    except ImportError:
        raise ImportError(f"qp_velocity: solver {solver!r} needs qpsolvers (pip install qpsolvers proxsuite); "
                          f"the built-in {ACTIVE_SET!r} needs nothing") from None
    name = "proxqp" if solver == "proxsuite" else solver
    if name not in qpsolvers.available_solvers:
        raise ValueError(f"qp_velocity: solver {solver!r} is not installed "
                         f"(available: {[ACTIVE_SET] + list(qpsolvers.available_solvers)})")


def task_scales(sig6, rank, regularisation, d):
    """``D^-1/2`` of (Q1)'s variables into ``d`` (6,) from the singular values ``sig6`` (6,) of ``W^1/2 L^``
    (zero from ``rank`` on): ``D = sigma^2 + eps`` on the task directions and ``sigma_r^2 + eps`` on the
    null space, ``eps = regularisation * sigma_r^2`` (module docstring, (Q1)). One description for this
    module and the compiled QP kernel (``fastqp._task``)."""
    sr2 = max(sig6[rank - 1] ** 2 if rank else 1.0, 1e-300)
    eps = regularisation * sr2
    for q in range(6):
        d[q] = 1.0 / math.sqrt((sig6[q] ** 2 if q < rank else sr2) + eps)


def solve_velocity_qp(L, e, gain, constraints=(), weights=None, regularisation=1e-10,
                      v_classical=None, solver=None, tol=1e-9, active_tol=1e-7,
                      relax_penalty=1e6, check_classical=True, warm_start=None):
    """One step of the QP law (Q1)-(Q2), with details: a :class:`QPSolution`. See :func:`qp_velocity`."""
    t0 = time.perf_counter()
    L = np.asarray(L, float)
    e = np.asarray(e, float)
    n = L.shape[0]
    if L.shape != (n, 6) or e.shape != (n,):
        raise ValueError(f"qp_velocity: L must be (n, 6) and e (n,), got {L.shape} and {e.shape}")
    W = _weight_matrix(weights, n)
    if W is None:
        Lw, ew = L, e
    else:
        lw, Q = np.linalg.eigh(W)
        if np.min(lw) < -1e-12 * max(1.0, np.max(np.abs(lw))):
            raise ValueError("qp_velocity: weights must be positive semi-definite")
        S = np.sqrt(np.maximum(lw, 0.0))[:, None] * Q.T         # S^T S = W
        Lw, ew = S @ L, S @ e                                   # |S (L v + lambda e)|^2 = |.|_W^2
    def task_svd():
        """SVD of the weighted task: (W^1/2 L)^+ W^1/2 e and the preconditioner of (Q1)."""
        U, sig, Vt = np.linalg.svd(Lw, full_matrices=True)
        sig6 = np.zeros(6)
        sig6[:sig.size] = sig
        rank = int(np.sum(sig6 > 1e-6 * max(sig6[0], 1e-300)))
        sig6[rank:] = 0.0                   # below the cut-off: the null space of L^ (not rounding's 1e-17)
        Uew = U.T @ ew
        y = np.zeros(6)
        y[:rank] = Uew[:rank] / sig6[:rank]
        return Vt, sig6, rank, Uew, Vt.T @ y

    # the classical twist given with a constant gain: the SVD is only needed if (Q1) must be solved; a
    # non-finite L^ or e (a feature at its singularity, e.g. sp's theta at rho = 0) poses no (Q1): below,
    # the classical twist if it keeps the rows, else the zero twist ("failed")
    finite = bool(np.isfinite(Lw).all() and np.isfinite(ew).all())
    svd = None if (v_classical is not None and not callable(gain)) or not finite else task_svd()
    if svd is None:
        lam = float("nan") if callable(gain) else float(gain)
        u = np.full(6, np.nan)
    else:
        u = svd[4]
        lam = float(gain(np.max(np.abs(u)))) if callable(gain) else float(gain)
    v0 = -lam * u if v_classical is None else np.asarray(v_classical, float)

    A, b, names, hard = stack_constraints(constraints)
    norms = np.linalg.norm(A, axis=1)
    keep = norms > 1e-12
    dropped = tuple(nm for nm, k, bi in zip(names, keep, b) if not k and bi < 0)
    A, b, hard = A[keep] / norms[keep, None], b[keep] / norms[keep], hard[keep]
    names = tuple(nm for nm, k in zip(names, keep) if k)
    solver = solver or default_solver()

    def finish(v, status, **info):
        r = A @ v - b if len(b) else np.zeros(0)
        act = tuple(nm for nm, ri in zip(names, r) if ri > -active_tol)
        if status == "constrained" and not act:
            status = "unconstrained"
        info.update(unfixable_rows=dropped, solver=solver)
        return QPSolution(v, status, v0, act, float(r.max()) if r.size else 0.0, lam,
                          time.perf_counter() - t0, info)

    if check_classical and (not len(b) or np.all(A @ v0 - b <= tol)):
        return finish(v0.copy(), "unconstrained")
    if not finite:
        return finish(np.zeros(6), "failed", message="L^ or e is not finite: no (Q1) to solve")
    _check_solver(solver)
    Vt, sig6, rank, Uew, _ = task_svd() if svd is None else svd

    # (Q1) in preconditioned variables x: v = V D^-1/2 x, D = sigma^2 + eps, so that H becomes I:
    # (1/2)|x|^2 + (lambda D^-1/2 Sigma U^T W^1/2 e)^T x, rows A V D^-1/2 (renormalised).
    d = np.empty(6)
    task_scales(sig6, rank, regularisation, d)
    Tm = Vt.T * d                                               # v = Tm x
    Uew6 = np.zeros(6)
    Uew6[:min(n, 6)] = Uew[:6]
    cx = lam * d * sig6 * Uew6
    Ax = A @ Tm
    nx = np.linalg.norm(Ax, axis=1)
    nx = np.where(nx > 0, nx, 1.0)
    Ax, bx = Ax / nx[:, None], b / nx
    # rows tightened by tol, so that an iterative solver's tolerance does not leave A v > b
    warm = None
    if warm_start:
        pos = {nm: i for i, nm in enumerate(names)}
        warm = [pos[nm] for nm in warm_start if nm in pos]
    x, msg, rows = _solve(np.eye(6), cx, Ax, bx - tol, solver, tol, warm)
    if x is not None:
        worst = float(np.max(Ax @ x - bx)) if len(b) else 0.0      # in the solver's variables
        if worst <= 10 * tol * max(1.0, np.abs(bx).max(initial=0.0)):
            return finish(Tm @ x, "constrained", message=msg, active_rows=tuple(names[i] for i in rows),
                          qp=(np.eye(6), cx, Ax, bx - tol))
        msg = f"solution violates the rows by {worst:.3g}"
    # (Q2): elastic slacks on the soft rows (unit-normalised in v space, so t is a twist distance)
    soft = ~hard
    ms = int(soft.sum())
    rho = relax_penalty
    P2 = np.eye(6 + ms)
    P2[6:, 6:] *= rho
    c2 = np.concatenate([cx, np.zeros(ms)])
    G2 = np.zeros((len(b) + ms, 6 + ms))
    G2[:len(b), :6] = Ax
    G2[np.nonzero(soft)[0], 6 + np.arange(ms)] = -1.0 / nx[soft]
    G2[len(b):, 6:] = -np.eye(ms)
    h2 = np.concatenate([bx - tol, np.zeros(ms)])
    z, msg2, _ = _solve(P2, c2, G2, h2, solver, tol)
    if z is not None:
        return finish(Tm @ z[:6], "relaxed", message=f"{msg}; elastic: {msg2}", slack=z[6:],
                      qp=(P2, c2, G2, h2))
    return finish(np.zeros(6), "failed", message=f"{msg}; elastic: {msg2}")


def qp_velocity(L, e, gain, constraints=(), weights=None, regularisation=1e-10, v_classical=None,
                solver=None, tol=1e-9, relax_penalty=1e6, check_classical=True, warm_start=None):
    """Camera twist of the constrained law (Q1) (module docstring), for one run.

    Parameters
    ----------
    L : array_like, shape (n, 6)
        Estimated interaction matrix ``L^`` (as ``FeatureSet.interaction_estimate`` gives it).
    e : array_like, shape (n,)
        Feature error ``s - s*``.
    gain : float or callable
        ``lambda`` (1/s), or an :class:`spherevs.control.AdaptiveGain` evaluated at ``|L^+ e|_inf``
        as :func:`spherevs.control.control_law` does.
    constraints : sequence of LinearConstraint
        From :func:`image_constraints`, :func:`mark_visibility_constraints`,
        :func:`joint_limit_constraints`, :func:`twist_bound_constraints` (or your own).
    weights : array_like, shape (n,) or (n, n), optional
        ``W`` of (Q1) (default identity).
    regularisation : float
        ``eps / sigma_r^2`` of (Q1) (``sigma_r`` the smallest non-zero singular value of ``W^1/2 L^``).
    v_classical : array_like, shape (6,), optional
        Candidate twist returned as is when it satisfies every row (default ``-lambda L^+ e``);
        pass the classical law's output to keep its exact twist away from the constraints.
    solver : str, optional
        ``"active_set"`` (default: the built-in dual active-set solver :mod:`spherevs.qp_solver`, exact
        to rounding, no extra package), ``"proxsuite"`` (qpsolvers + proxsuite, the ``qp`` extra) or any
        other ``qpsolvers`` solver name. Only used when the classical twist is infeasible.
    tol : float
        Feasibility tolerance on the unit-normalised rows (twist units), and the solver's ``eps_abs``.
    relax_penalty : float
        ``rho`` of the elastic problem (Q2), relative to the (unit) task Hessian of the solver's variables.
    check_classical : bool
        Return the classical twist when it is feasible (default); False always solves (Q1).
    warm_start : sequence of str, optional
        Names of the rows to try first as the active set of (Q1) (``"active_set"`` solver only), e.g.
        the previous step's ``QPSolution.info["active_rows"]``; names not in this step's rows are ignored.
        A warm start changes the work, not the solution (to rounding).

    Returns
    -------
    v : ndarray, shape (6,)
        Camera twist ``(v, w)``, m/s and rad/s.
    status : str
        ``"unconstrained"`` (classical twist, feasible), ``"constrained"`` (QP solved, A v <= b),
        ``"relaxed"`` (infeasible soft rows, elastic solution (Q2)) or ``"failed"`` (zero twist).

    Raises
    ------
    ValueError
        Bad shapes or weights, or a solver that is not installed.
    ImportError
        The QP must be solved but qpsolvers (or any solver) is missing.

    Examples
    --------
    >>> from spherevs.features.sixdof import interaction_sn
    >>> L = interaction_sn(np.array([2.0, 1.0, 20.0, 0.1, 0.0, 0.0]), 0.02)
    >>> v, status = qp_velocity(L, np.array([0.1, 0, 0, 0, 0, 0]), 0.5,
    ...                         [twist_bound_constraints(0.5, 1.0)])
    >>> status
    'unconstrained'
    """
    sol = solve_velocity_qp(L, e, gain, constraints, weights, regularisation, v_classical, solver,
                            tol, relax_penalty=relax_penalty, check_classical=check_classical,
                            warm_start=warm_start)
    return sol.v, sol.status
