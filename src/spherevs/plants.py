"""Plants: what carries the camera and turns the commanded camera twist into motion.

Two plants share one small interface (:class:`Plant`): a state ``x``, the camera pose
``camera_pose(x) -> wMc`` and one control period ``step(x, v, T) -> (x_next, status)``, with ``v``
the camera twist ``(v, w)`` in the current camera frame (derivations §1) and ``T`` the period, s.

* :class:`FreeCamera` -- the free-flying camera of :mod:`spherevs.simulation` (ViSP's
  ``vpSimulatorCamera``): the state is the pose itself and ``wMc(k+1) = wMc(k) exp_SE3(v T)``.
  It always follows (status ``"ok"``).
* :class:`ArmPlant` -- a serial arm with the camera on its flange (eye-in-hand), built with
  pinocchio from a URDF. The state is the joint vector ``q`` ``(n,)``; the camera pose is
  ``wMc(q) = wMb bMe(q) eMc`` (``wMb`` the pose of the robot base in the world, ``eMc`` the hand-eye
  pose). The camera twist is resolved into joint velocities with the camera Jacobian

      J(q) = cVe eJe(q),       v = J(q) q_dot                                         (P1)

  (ViSP's ``EYEINHAND_L_cVe_eJe``), where ``eJe`` is the flange Jacobian in the flange frame and
  ``cVe`` the twist transform from the flange to the camera frame. Pinocchio gives ``J`` directly
  as the ``LOCAL`` Jacobian of a frame attached at ``eMc``.

Joint velocity resolution (:meth:`ArmPlant.resolution_matrix`), from the SVD ``J = U S V^T``
(singular values ``sigma_i``):

* ``method="pinv"``: ``q_dot = J^+ v``, ``J^+ = V diag(1/sigma_i) U^T`` with the singular values
  below ``pinv_rtol * sigma_max`` dropped;                                           (P2)
* ``method="dls"``: damped least squares ``q_dot = J^T (J J^T + mu^2 I)^-1 v
  = V diag(sigma_i / (sigma_i^2 + mu^2)) U^T v``, ``mu = damping``.                   (P3)

Rule of :meth:`ArmPlant.joint_velocities` (exactly this, in this order):

1. ``q_dot_raw = M(q) v`` with ``M`` of (P2) or (P3).
2. The largest ``alpha`` in ``[0, 1]`` such that ``|alpha q_dot_raw_i| <= q_dot_max_i`` for every
   joint and, when a period ``T`` is given, ``q_min_i <= q_i + alpha q_dot_raw_i T <= q_max_i``;
   ``q_dot = alpha q_dot_raw``. The whole vector is scaled (its direction, hence that of the camera
   twist, is kept), as ViSP's velocity saturation does. A joint at a limit and pushed into it gives
   ``alpha = 0``: the arm stops.
3. Status: ``"singular"`` if ``sigma_min(J) < singular_threshold`` (default 1e-2: for the UR5
   ``sigma_min ~ 0.27 |q5|`` near the wrist singularity, so ``|q5| < ~2 deg``) or ``q_dot_raw`` is
   not finite (then ``q_dot = 0``; otherwise ``q_dot`` is still that of step 2); else
   ``"joint_limit"`` if ``alpha < 1 - limit_tolerance``; else ``"ok"``.
   ``sigma_min`` is the ``min(6, n)``-th singular value of the ``6 x n`` Jacobian; its unit mixes
   m/rad (translation rows) and rad/rad (rotation rows), as the twist does. ``"ok"`` means the
   camera moves with the commanded twist (exactly to first order for ``pinv`` and a full-rank ``J``;
   ``dls`` tracks it with a relative error ``mu^2 / (sigma^2 + mu^2)`` along each singular
   direction).

:meth:`ArmPlant.step` integrates ``q_next = q (+) q_dot T`` (``pinocchio.integrate``: ``q + q_dot T``
for revolute joints) with the ``q_dot`` of this rule for the same ``T``, then clips to the position
limits (a guard against rounding only: the rule already keeps the joints inside).

Units: metres, radians, seconds. The methods above work on one run (pinocchio, the reference).

Batched kinematics (:meth:`ArmPlant.kinematics`, :meth:`ArmPlant.resolution_matrices`,
:meth:`ArmPlant.joint_limit_terms`, :meth:`ArmPlant.step_batch`): the same quantities for ``N``
configurations at once, from the chain read once out of the pinocchio model (:meth:`ArmPlant.chain`:
each joint's placement in its parent ``pMi``, its unit axis ``a_i`` and whether it is revolute or
prismatic). Forward kinematics ``oMi = oM_parent(i) pMi X_i(q_i)`` with ``X_i = (exp([a_i]x q_i), 0)``
(revolute) or ``(I, a_i q_i)`` (prismatic), the camera ``oMc = oM_j jMc`` (``j`` the joint carrying
the camera frame), and the ``LOCAL`` camera Jacobian of (P1), column by column for each joint ``i`` on
the path to ``j`` (``R_c``, ``p_c`` the camera's rotation and origin, ``w_i = R_i a_i``, ``p_i`` the
joint origin, all in the base frame):

    J_i = (R_c^T (w_i x (p_c - p_i)), R_c^T w_i)  (revolute),    J_i = (R_c^T w_i, 0)  (prismatic)   (P4)

The per-configuration core (:func:`arm_kinematics`) is written with explicit loops: numba compiles it
into the compiled QP loop (:mod:`spherevs.fastqp`) and for :meth:`ArmPlant.kinematics` when it is
installed; the same function runs in the interpreter otherwise.
"""
from __future__ import annotations

import contextlib
import math
import os
from importlib import resources
from typing import Protocol

import numpy as np

from .geometry import check_pose, exp_se3
from .fileio import read_text

try:                                                            # optional: spherevs[fast]
    import numba
except ImportError:                                             # pragma: no cover - depends on extras
    numba = None

__all__ = ["Plant", "FreeCamera", "ArmPlant", "PLANT_STATUSES", "ur5_urdf_path", "arm_kinematics"]

#: statuses a plant's step reports: the twist was followed, a joint limit stopped or slowed it,
#: the arm is at (or too near) a singular configuration
PLANT_STATUSES = ("ok", "joint_limit", "singular")


@contextlib.contextmanager
def _quiet_stderr():
    """Silence the process's fd 2 (C libraries' messages) for the block; the error raised says why."""
    try:
        saved = os.dup(2)
    except OSError:                            # no fd 2: nothing to silence
        yield
        return
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def ur5_urdf_path():
    """Path of the shipped UR5 URDF (kinematics only, from the UR5 DH parameters), a ``str``."""
    return str(resources.files("spherevs") / "data" / "ur5.urdf")


class Plant(Protocol):
    """What the closed loop needs from a plant."""

    kind: str

    @property
    def initial_state(self):
        """The state at k = 0 (a pose ``(4, 4)`` for :class:`FreeCamera`, ``q`` ``(n,)`` for an arm)."""

    def camera_pose(self, x):
        """Camera pose ``wMc`` ``(4, 4)`` in the world frame for state ``x``."""

    def step(self, x, v_camera, T):
        """State after applying the camera twist ``v_camera`` ``(6,)`` for ``T`` seconds, and a status
        from :data:`PLANT_STATUSES`."""


class FreeCamera:
    """Free-flying camera: ``wMc(k+1) = wMc(k) exp_SE3(v T)`` (derivations §1, ViSP's ``vpSimulatorCamera``).

    The state is the camera pose itself. Batch-first: ``x`` ``(..., 4, 4)``, ``v`` ``(..., 6)``.

    Parameters
    ----------
    wMc0 : array_like, shape (4, 4), optional
        Initial camera pose in the world frame (default identity).
    """

    kind = "free"

    def __init__(self, wMc0=None):
        self.wMc0 = np.eye(4) if wMc0 is None else check_pose(wMc0, "plant.wMc0")

    @property
    def initial_state(self):
        return self.wMc0.copy()

    def camera_pose(self, x):
        """``wMc`` ``(..., 4, 4)``: the state itself."""
        return np.asarray(x, float)

    def camera_jacobian(self, x=None):
        """The identity ``(6, 6)``: the commanded twist is the camera twist."""
        return np.eye(6)

    def step(self, x, v_camera, T):
        """``(wMc exp_SE3(v T), "ok")``; ``x`` ``(..., 4, 4)``, ``v_camera`` ``(..., 6)`` (m/s, rad/s), ``T`` s."""
        return np.asarray(x, float) @ exp_se3(v_camera, T), "ok"


def arm_kinematics(q, parents, placements, axes, prismatic, cols, frame_joint, frame_placement, base, pose, J, oM):
    """Camera pose ``wMc`` and LOCAL camera Jacobian (P1) of one configuration, by (P4).

    Parameters
    ----------
    q : (n,) float array, joint positions (rad or m), indexed by ``cols``.
    parents : (nj,) int array, parent joint of each joint (-1 for the base), parents first.
    placements : (nj, 4, 4) float array, ``pMi``: joint frame in its parent's at q = 0.
    axes : (nj, 3) float array, unit joint axes in the joint frames.
    prismatic : (nj,) bool array.
    cols : (nj,) int array, index of each joint's velocity in ``q`` and the Jacobian's columns.
    frame_joint : int, joint carrying the camera frame.
    frame_placement : (4, 4) float array, the camera frame in that joint's frame.
    base : (4, 4) float array, ``wMb``.
    pose : (4, 4) float array, out: ``wMc``.
    J : (6, n) float array, out: the Jacobian (m/s and rad/s per unit joint velocity).
    oM : (nj + 2, 4, 4) float array, scratch (the joints' poses in the base frame, then the camera's).
    """
    nj = parents.shape[0]
    X = oM[nj + 1]
    for i in range(nj):
        a = axes[i]
        x = q[cols[i]]
        for r in range(4):
            for k in range(4):
                X[r, k] = 1.0 if r == k else 0.0
        if prismatic[i]:
            X[0, 3], X[1, 3], X[2, 3] = a[0] * x, a[1] * x, a[2] * x
        else:                           # Rodrigues: I + sin [a]x + (1 - cos) [a]x^2, [a]x^2 = a a^T - I
            s, c = math.sin(x), math.cos(x)
            X[0, 1], X[0, 2], X[1, 2] = -s * a[2], s * a[1], -s * a[0]
            X[1, 0], X[2, 0], X[2, 1] = s * a[2], -s * a[1], s * a[0]
            for r in range(3):
                for k in range(3):
                    X[r, k] += (1.0 - c) * (a[r] * a[k] - (1.0 if r == k else 0.0))
        P = placements[i]
        p = parents[i]
        for r in range(4):                                      # oM_i = oM_parent pMi X
            for k in range(4):
                acc = 0.0
                for t in range(4):
                    acc += P[r, t] * X[t, k]
                oM[nj, r, k] = acc
        for r in range(4):
            for k in range(4):
                if p < 0:
                    oM[i, r, k] = oM[nj, r, k]
                else:
                    acc = 0.0
                    for t in range(4):
                        acc += oM[p, r, t] * oM[nj, t, k]
                    oM[i, r, k] = acc
    C = oM[nj]                                                  # the camera in the base frame
    for r in range(4):
        for k in range(4):
            acc = 0.0
            for t in range(4):
                acc += oM[frame_joint, r, t] * frame_placement[t, k]
            C[r, k] = acc
    for r in range(4):
        for k in range(4):
            acc = 0.0
            for t in range(4):
                acc += base[r, t] * C[t, k]
            pose[r, k] = acc
    for r in range(6):
        for k in range(J.shape[1]):
            J[r, k] = 0.0
    i = frame_joint
    while i >= 0:                                               # the joints on the path to the camera
        R = oM[i]
        w0 = R[0, 0] * axes[i, 0] + R[0, 1] * axes[i, 1] + R[0, 2] * axes[i, 2]
        w1 = R[1, 0] * axes[i, 0] + R[1, 1] * axes[i, 1] + R[1, 2] * axes[i, 2]
        w2 = R[2, 0] * axes[i, 0] + R[2, 1] * axes[i, 1] + R[2, 2] * axes[i, 2]
        if prismatic[i]:
            l0, l1, l2, g0, g1, g2 = w0, w1, w2, 0.0, 0.0, 0.0
        else:
            d0, d1, d2 = C[0, 3] - R[0, 3], C[1, 3] - R[1, 3], C[2, 3] - R[2, 3]
            l0, l1, l2 = w1 * d2 - w2 * d1, w2 * d0 - w0 * d2, w0 * d1 - w1 * d0
            g0, g1, g2 = w0, w1, w2
        j = cols[i]
        for r in range(3):                                      # R_c^T (.)
            J[r, j] = C[0, r] * l0 + C[1, r] * l1 + C[2, r] * l2
            J[3 + r, j] = C[0, r] * g0 + C[1, r] * g1 + C[2, r] * g2
        i = parents[i]


def _kinematics_loop(Q, parents, placements, axes, prismatic, cols, frame_joint, frame_placement, base, poses, Js):
    oM = np.zeros((parents.shape[0] + 2, 4, 4))
    for k in range(Q.shape[0]):
        _kin(Q[k], parents, placements, axes, prismatic, cols, frame_joint, frame_placement, base, poses[k], Js[k], oM)


_kin = arm_kinematics           # the compiled arm_kinematics once numba has compiled it (_kinematics_core)
_compiled_loops = {}


def compiled_kinematics():
    """:func:`arm_kinematics` compiled (one dispatcher: the batched loop here and the compiled QP loop of
    :mod:`spherevs.fastqp` call the same compiled function, with the same argument types), or None
    without numba."""
    if numba is None:
        return None
    if "arm" not in _compiled_loops:
        from . import jitcache
        jitcache.listen()
        _compiled_loops["arm"] = numba.njit(cache=True, nogil=True, error_model="numpy")(arm_kinematics)
    return _compiled_loops["arm"]


def _kinematics_core():
    """The batched loop of :func:`arm_kinematics`, compiled (cached on disk) when numba is installed."""
    if numba is None:
        return _kinematics_loop
    if "kin" not in _compiled_loops:
        global _kin
        _kin = compiled_kinematics()
        _compiled_loops["kin"] = numba.njit(cache=True, nogil=True, error_model="numpy")(_kinematics_loop)
    return _compiled_loops["kin"]


def _as_vector(value, n, name):
    a = np.broadcast_to(np.asarray(value, float), (n,)).copy()
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: must be finite, got {a.tolist()}")
    return a


class ArmPlant:
    """Serial arm carrying the camera on its flange (eye-in-hand), kinematics from a URDF via pinocchio.

    Parameters
    ----------
    urdf_path : str or path-like
        URDF of a fixed-base arm whose joints are all 1-DOF revolute or prismatic (``nq == nv``).
    eMc : array_like, shape (4, 4), optional
        Hand-eye pose: the camera frame in the flange frame (default identity: the optical axis is
        the flange's z axis).
    q0 : array_like, shape (n,), optional
        Initial joint positions, rad (default zeros). Must lie within the position limits.
    joint_velocity_limits : float or array_like (n,), optional
        ``q_dot_max``, rad/s (default: the URDF's ``velocity`` limits).
    joint_position_limits : tuple (lower, upper) of float or array_like (n,), optional
        ``(q_min, q_max)``, rad (default: the URDF's).
    method : {"pinv", "dls"}
        Velocity resolution (P2) or (P3).
    damping : float
        ``mu`` of the damped least squares (P3), in the unit of ``sigma`` (m/rad for translations).
    singular_threshold : float
        Status ``"singular"`` when ``sigma_min(J) <`` this.
    pinv_rtol : float
        Relative cut-off of the singular values in (P2).
    limit_tolerance : float
        Relative slack before a scaling counts as ``"joint_limit"`` (so that a command computed
        exactly at a limit, e.g. by a QP, does not report one).
    flange_frame : str
        Name of the URDF frame that carries the camera (default ``"tool0"``).
    base_pose : array_like, shape (4, 4), optional
        ``wMb``: the robot base in the world frame (default identity).

    Attributes
    ----------
    n : int
        Number of joints.
    lower, upper : ndarray (n,)
        Position limits, rad.
    velocity_limits : ndarray (n,)
        Velocity limits, rad/s.
    """

    kind = "arm"

    def __init__(self, urdf_path=None, eMc=None, q0=None, joint_velocity_limits=None,
                 joint_position_limits=None, method="pinv", damping=0.01, singular_threshold=1e-2,
                 pinv_rtol=1e-6, limit_tolerance=1e-6, flange_frame="tool0", base_pose=None):
        import pinocchio as pin
        self._pin = pin
        self.urdf_path = str(urdf_path) if urdf_path is not None else ur5_urdf_path()
        # a regular UTF-8 file of bounded size (spherevs.fileio), parsed from the text
        xml = read_text(self.urdf_path, what="URDF file")
        if "<robot" not in xml:
            raise ValueError(f"plant.urdf: {self.urdf_path}: not a URDF file (no <robot> element)")
        try:
            with _quiet_stderr():              # urdfdom prints its parse errors on fd 2
                self.model = pin.buildModelFromXML(xml)
        except (ValueError, RuntimeError) as exc:
            msg = str(exc).strip().splitlines()[0][:160] if str(exc).strip() else type(exc).__name__
            raise ValueError(f"plant.urdf: {self.urdf_path}: not a valid URDF ({msg})") from None
        if self.model.nq != self.model.nv:
            raise ValueError(f"plant.urdf: joints with nq != nv are not supported "
                             f"(nq = {self.model.nq}, nv = {self.model.nv})")
        self.n = self.model.nv
        if method not in ("pinv", "dls"):
            raise ValueError(f"plant.method: expected 'pinv' or 'dls', got {method!r}")
        self.method = method
        if not damping >= 0:
            raise ValueError(f"plant.damping must be >= 0, got {damping}")
        self.damping = float(damping)
        self.singular_threshold = float(singular_threshold)
        self.pinv_rtol = float(pinv_rtol)
        self.limit_tolerance = float(limit_tolerance)
        self.eMc = np.eye(4) if eMc is None else check_pose(eMc, "plant.eMc")
        self.base_pose = np.eye(4) if base_pose is None else check_pose(base_pose, "plant.base_pose")
        if not self.model.existFrame(flange_frame):
            raise ValueError(f"plant.flange_frame: no frame {flange_frame!r} in {self.urdf_path}")
        fid = self.model.getFrameId(flange_frame)
        flange = self.model.frames[fid]
        placement = flange.placement * pin.SE3(self.eMc[:3, :3].copy(), self.eMc[:3, 3].copy())
        self.camera_frame = self.model.addFrame(
            pin.Frame("spherevs_camera", flange.parentJoint, fid, placement, pin.FrameType.OP_FRAME))
        self.data = self.model.createData()
        if joint_position_limits is None:
            lo, hi = self.model.lowerPositionLimit, self.model.upperPositionLimit
        else:
            lo, hi = joint_position_limits
        self.lower = _as_vector(lo, self.n, "plant.joint_position_limits (lower)")
        self.upper = _as_vector(hi, self.n, "plant.joint_position_limits (upper)")
        if np.any(self.lower >= self.upper):
            raise ValueError("plant.joint_position_limits: lower must be < upper for every joint")
        vmax = self.model.velocityLimit if joint_velocity_limits is None else joint_velocity_limits
        self.velocity_limits = _as_vector(vmax, self.n, "plant.joint_velocity_limits")
        if np.any(self.velocity_limits <= 0):
            raise ValueError("plant.joint_velocity_limits must be > 0")
        self.q0 = self.check_q(np.zeros(self.n) if q0 is None else q0, "plant.q0")

    @classmethod
    def ur5(cls, eMc=None, q0=None, **kwargs):
        """The shipped UR5 (:func:`ur5_urdf_path`) with the camera at ``eMc`` on ``tool0``."""
        return cls(ur5_urdf_path(), eMc=eMc, q0=q0, **kwargs)

    # -- state ------------------------------------------------------------------------------------
    @property
    def initial_state(self):
        return self.q0.copy()

    def check_q(self, q, name="q"):
        """``q`` as a float array ``(n,)``; ``ValueError`` naming ``name`` if it has the wrong size,
        is not finite or lies outside the position limits."""
        q = np.asarray(q, float)
        if q.shape != (self.n,):
            raise ValueError(f"{name}: expected {self.n} joint values, got shape {q.shape}")
        if not np.all(np.isfinite(q)):
            raise ValueError(f"{name}: must be finite")
        bad = np.nonzero((q < self.lower) | (q > self.upper))[0]
        if bad.size:
            i = int(bad[0])
            raise ValueError(f"{name}: joint {i + 1} = {q[i]:.6g} rad is outside its limits "
                             f"[{self.lower[i]:.6g}, {self.upper[i]:.6g}]")
        return q

    # -- kinematics -------------------------------------------------------------------------------
    def camera_pose(self, q):
        """Camera pose ``wMc = wMb bMe(q) eMc`` ``(4, 4)`` (m)."""
        pin = self._pin
        q = np.asarray(q, float)
        pin.forwardKinematics(self.model, self.data, q)
        M = pin.updateFramePlacement(self.model, self.data, self.camera_frame)
        return self.base_pose @ M.homogeneous

    def camera_jacobian(self, q):
        """``J(q) = cVe eJe(q)`` ``(6, n)`` of (P1): ``(v, w)`` of the camera in its current frame
        (m/s, rad/s) per unit joint velocity."""
        pin = self._pin
        return pin.computeFrameJacobian(self.model, self.data, np.asarray(q, float),
                                        self.camera_frame, pin.ReferenceFrame.LOCAL).copy()

    def singular_values(self, q):
        """Singular values of :meth:`camera_jacobian`, decreasing, ``(min(6, n),)``."""
        return np.linalg.svd(self.camera_jacobian(q), compute_uv=False)

    def manipulability(self, q):
        """Yoshikawa's ``sqrt(det(J J^T))`` (the product of the singular values)."""
        return float(np.prod(self.singular_values(q)))

    def _resolution(self, J):
        U, S, Vt = np.linalg.svd(J, full_matrices=False)
        if self.method == "pinv":
            keep = S > self.pinv_rtol * (S[0] if S.size else 0.0)
            inv = np.where(keep, 1.0 / np.where(keep, S, 1.0), 0.0)
        else:
            inv = S / (S * S + self.damping ** 2)
        return (Vt.T * inv) @ U.T, S

    def resolution_matrix(self, q):
        """``M(q)`` ``(n, 6)`` with ``q_dot_raw = M v``: ``J^+`` (P2) or the DLS inverse (P3)."""
        return self._resolution(self.camera_jacobian(q))[0]

    # -- batched kinematics (module docstring, (P4)) ------------------------------------------------
    def chain(self):
        """The kinematic chain read from the pinocchio model, for :func:`arm_kinematics`: a tuple
        ``(parents, placements, axes, prismatic, cols, frame_joint, frame_placement, base)`` (see there),
        or None when a joint is neither revolute nor prismatic about a fixed axis."""
        if "_chain" not in self.__dict__:
            self._chain = self._read_chain()
        return self._chain

    def _read_chain(self):
        pin, model = self._pin, self.model
        data = model.createData()
        pin.forwardKinematics(model, data, pin.neutral(model))
        nj = model.njoints - 1
        parents = np.array([model.parents[i] - 1 for i in range(1, nj + 1)], np.int64)
        placements = np.array([model.jointPlacements[i].homogeneous for i in range(1, nj + 1)], float)
        axes, prismatic = np.zeros((nj, 3)), np.zeros(nj, np.bool_)
        for i in range(1, nj + 1):
            S = np.asarray(data.joints[i].S, float).reshape(6, -1)          # motion subspace (v; w)
            if S.shape[1] != 1:
                return None
            lin, ang = S[:3, 0], S[3:, 0]
            if np.allclose(lin, 0.0, atol=1e-14) and abs(np.linalg.norm(ang) - 1.0) < 1e-12:
                axes[i - 1] = ang
            elif np.allclose(ang, 0.0, atol=1e-14) and abs(np.linalg.norm(lin) - 1.0) < 1e-12:
                axes[i - 1], prismatic[i - 1] = lin, True
            else:
                return None
        cols = np.array([model.joints[i].idx_v for i in range(1, nj + 1)], np.int64)
        frame = model.frames[self.camera_frame]
        return (parents, placements, axes, prismatic, cols, int(frame.parentJoint) - 1,
                np.array(frame.placement.homogeneous, float), np.array(self.base_pose, float))

    def kinematics(self, Q):
        """Camera poses ``wMc`` ``(N, 4, 4)`` and Jacobians ``J`` ``(N, 6, n)`` of (P1) for joint vectors
        ``Q`` ``(N, n)``, by (P4) (compiled when numba is installed; pinocchio run by run when the chain
        has other joints). The same as :meth:`camera_pose` and :meth:`camera_jacobian`, batched."""
        Q = np.ascontiguousarray(np.asarray(Q, float).reshape(-1, self.n))
        ch = self.chain()
        if ch is None:
            return (np.stack([self.camera_pose(q) for q in Q]).reshape(-1, 4, 4),
                    np.stack([self.camera_jacobian(q) for q in Q]).reshape(-1, 6, self.n))
        poses, Js = np.zeros((Q.shape[0], 4, 4)), np.zeros((Q.shape[0], 6, self.n))
        _kinematics_core()(Q, *ch, poses, Js)
        return poses, Js

    def resolution_matrices(self, J):
        """``M`` ``(N, n, 6)`` of (P2) or (P3) and the singular values ``(N, min(6, n))`` of ``J`` ``(N, 6, n)``."""
        U, S, Vt = np.linalg.svd(np.asarray(J, float), full_matrices=False)
        if self.method == "pinv":
            keep = S > self.pinv_rtol * S[..., :1]
            inv = np.where(keep, 1.0 / np.where(keep, S, 1.0), 0.0)
        else:
            inv = S / (S * S + self.damping ** 2)
        return np.swapaxes(Vt, -1, -2) * inv[..., None, :] @ np.swapaxes(U, -1, -2), S

    def joint_limit_terms(self, Q, T, margin=0.0, gamma=1.0):
        """Bounds ``(lo, hi)`` ``(N, n)`` (rad/s) on ``q_dot = M v`` over one period ``T`` (s) for joint
        vectors ``Q`` ``(N, n)``: ``hi = min(q_dot_max, max(0, gamma (q_max - margin - q) / T))``,
        ``lo = max(-q_dot_max, min(0, gamma (q_min + margin - q) / T))`` (the joint-limit rows (C4) of
        :mod:`spherevs.control_qp`)."""
        Q = np.asarray(Q, float)
        vmax = self.velocity_limits
        hi = np.minimum(vmax, np.maximum(0.0, gamma * (self.upper - margin - Q) / T))
        lo = np.maximum(-vmax, np.minimum(0.0, gamma * (self.lower + margin - Q) / T))
        return lo, hi

    def step_batch(self, Q, V, T):
        """:meth:`step` for ``N`` runs: ``Q`` ``(N, n)``, camera twists ``V`` ``(N, 6)``; returns
        ``Q_next`` ``(N, n)`` and the status codes ``(N,)`` (indices into :data:`PLANT_STATUSES`)."""
        Q = np.asarray(Q, float).reshape(-1, self.n)
        V = np.asarray(V, float).reshape(-1, 6)
        M, S = self.resolution_matrices(self.kinematics(Q)[1])
        raw = np.einsum("nij,nj->ni", M, V)
        a = np.abs(raw)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(a > 0, self.velocity_limits / a, np.inf)
            if T > 0:
                room = np.where(raw > 0, self.upper - Q, self.lower - Q)
                ratio = np.minimum(ratio, np.where(a > 0, np.maximum(room / (raw * T), 0.0), np.inf))
        alpha = np.minimum(1.0, ratio.min(-1))
        finite = np.isfinite(raw).all(-1)
        q_dot = np.where(finite[:, None], alpha[:, None] * raw, 0.0)
        smin = S[:, -1] if S.shape[-1] >= min(6, self.n) else np.zeros(len(Q))
        status = np.where(~finite | (smin < self.singular_threshold), 2,
                          np.where(alpha < 1.0 - self.limit_tolerance, 1, 0)).astype(np.int8)
        return np.clip(Q + q_dot * T, self.lower, self.upper), status

    # -- control ----------------------------------------------------------------------------------
    def limit_scale(self, q, q_dot, T=None):
        """The ``alpha`` of rule step 2: the largest scale in ``[0, 1]`` keeping ``alpha q_dot`` within
        the velocity limits and, for a period ``T``, ``q + alpha q_dot T`` within the position limits."""
        q = np.asarray(q, float)
        a = np.abs(q_dot)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(a > 0, self.velocity_limits / a, np.inf)
            if T is not None and T > 0:
                room = np.where(q_dot > 0, self.upper - q, self.lower - q)     # signed distance to the limit
                ratio = np.minimum(ratio, np.where(a > 0, np.maximum(room / (q_dot * T), 0.0), np.inf))
        return float(min(1.0, np.min(ratio)))

    def joint_velocities(self, q, v_camera, T=None):
        """Joint velocities for a camera twist, by the rule in the module docstring.

        Parameters
        ----------
        q : array_like, shape (n,)
            Joint positions, rad.
        v_camera : array_like, shape (6,)
            Camera twist ``(v, w)`` in the current camera frame, m/s and rad/s.
        T : float, optional
            Period, s; when given, the joints must also stay inside their position limits over it.

        Returns
        -------
        q_dot : ndarray, shape (n,)
            rad/s, within the velocity limits (and, with ``T``, the position limits after ``T``).
        status : str
            ``"ok"``, ``"joint_limit"`` or ``"singular"``.
        """
        q = np.asarray(q, float)
        v = np.asarray(v_camera, float)
        M, S = self._resolution(self.camera_jacobian(q))
        raw = M @ v
        smin = S[-1] if S.size >= min(6, self.n) else 0.0
        if not np.all(np.isfinite(raw)):
            return np.zeros(self.n), "singular"
        alpha = self.limit_scale(q, raw, T)
        q_dot = alpha * raw
        if smin < self.singular_threshold:
            return q_dot, "singular"
        if alpha < 1.0 - self.limit_tolerance:
            return q_dot, "joint_limit"
        return q_dot, "ok"

    def step(self, q, v_camera, T):
        """One period: ``q_next = q (+) q_dot T`` (``pinocchio.integrate``), clipped to the limits.

        Returns
        -------
        q_next : ndarray, shape (n,)
        status : str
            As :meth:`joint_velocities` with the same ``T``.
        """
        q = np.asarray(q, float)
        q_dot, status = self.joint_velocities(q, v_camera, T)
        q_next = self._pin.integrate(self.model, q, q_dot * T)
        return np.clip(q_next, self.lower, self.upper), status
