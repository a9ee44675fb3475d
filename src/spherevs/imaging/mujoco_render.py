"""Images of the ball rendered by MuJoCo (a renderer this project did not write), for the image loop.

``render_mujoco(camera, cMo, target, options, scene)`` has :func:`spherevs.imaging.render.render`'s
output conventions: ``uint8`` ``(H, W)`` grey (luma) or ``(H, W, 3)`` RGB, OpenCV pixel convention
(u the column, v the row, pixel centres at integer coordinates). It needs the optional extra
``spherevs[mujoco]`` (``mujoco >= 3``) and an offscreen OpenGL: EGL (``MUJOCO_GL=egl``, the default
here) or OSMesa (tried when EGL fails and ``MUJOCO_GL`` was not set by the user).

Scene (an MJCF model built in code, one model, data and GL context per camera/target/options/room;
only the camera moves between frames, by writing its world pose into ``mjData``):

* the world frame is the target frame (the target is static, the camera moves), as in ``render``;
* the ball: a sphere geom of radius ``R``, matte (no specular, no reflection), albedo
  ``options.colour``. MuJoCo draws spheres as a faceted mesh; ``numslices x numstacks = 256 x 128``
  (``<visual><quality>``) keeps the silhouette within about 1e-4 of the true limb, and MSAA
  (``offsamples``) anti-aliases the edges;
* the marks: a surface mark is a thin dark disc (a cylinder tangent to the ball at the mark, of
  radius ``R sin(rho / R)`` for a geodesic radius ``rho``); the CC target's off-surface P3 is a dark
  bead (a sphere of radius ``mark_radius``) centred on the mark, as in ``render``;
* the room (:class:`MujocoRoom`, from ``options.background`` when not given): ``"uniform"``: a dark
  empty room (walls, floor); ``"textured"``: a checkered floor and walls; ``"cluttered"``: the
  textured room plus seeded boxes and cylinders (32-sided prism meshes) on the floor, a shelf and a
  table; every room is lit from above by two spot lights, the key light (or both) casting shadows
  (shadow maps), plus MuJoCo's camera-mounted headlight;
* the camera: the spherevs perspective camera's intrinsics are given to MuJoCo as
  ``focalpixel = (px, py)``, ``principalpixel``, ``sensorsize`` and ``resolution``, so ``px != py`` and
  an off-centre principal point are exact. MuJoCo's principal point with a zero ``principalpixel``
  is the image centre ``((W - 1) / 2, (H - 1) / 2)`` in OpenCV's convention, and its offset is
  measured towards the left and the bottom: ``principalpixel = ((W-1)/2 - u0, (H-1)/2 - v0)`` (checked
  by ``tests/test_mujoco.py`` against :func:`spherevs.imaging.measure`). OpenGL's rows are bottom-up:
  the image is flipped. The MuJoCo camera looks along its ``-z`` with ``y`` up, spherevs' along ``z``
  with ``y`` down: ``R_mujoco = oRc diag(1, -1, -1)``;
* sampling: ``supersample`` (3) samples per pixel side, or ``supersample_large`` (2) once the ball's
  image is at least ``large_px`` (64 px) wide (both keep s within 1e-3); the pixels are read back
  as BGRA (Mesa's native layout) and box-filtered;
* after MuJoCo: optional Gaussian blur (``blur_sigma``) and sensor noise (``noise_sigma``,
  :func:`spherevs.imaging.render.sensor_noise`), then 8-bit quantisation.

Only perspective cameras without distortion (the others are refused with a clear message), and
the ball targets (the ellipsoid is refused).
"""
from __future__ import annotations

import math
import os
from collections import OrderedDict
from dataclasses import dataclass

import cv2
import numpy as np

from ..cameras import PerspectiveCamera, UnifiedCamera
from ..targets import Ellipsoid
from .render import RenderOptions, default_mark_radii, sensor_noise

__all__ = ["MujocoRoom", "MujocoScene", "render_mujoco", "mujoco_available", "ROOMS"]

ROOMS = ("uniform", "textured", "cluttered")
#: MuJoCo sphere tessellation (slices around the pole, stacks pole to pole)
NUM_SLICES, NUM_STACKS = 256, 128
#: sides of the clutter's cylinders (prism meshes)
PRISM_SIDES = 32
#: MSAA samples of the offscreen buffer: 0, since llvmpipe's 4x MSAA shrinks the ball's image by
#: about 1e-3 (measured); the edges are box-filtered by rendering ``supersample`` times larger instead
OFF_SAMPLES = 0
#: the room frame (z up, x towards the back wall) in the target frame: x_r = z_t, y_r = -x_t, z_r = -y_t
_T_R_ROOM = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
_FLIP = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class MujocoRoom:
    """The room around the ball.

    Parameters
    ----------
    kind : {"uniform", "textured", "cluttered"}
        Dark empty room; checkered floor and walls; textured room with boxes and cylinders.
    shadows : bool
        Spot lights from above cast shadows (shadow maps).
    shadow_lights : {1, 2}
        How many of the two spot lights cast shadows: the key light (default), or both (each
        shadow-casting light is one more depth pass and one more lit pass of the scene: about
        +40 % of a frame's time on llvmpipe, measured).
    seed : int
        Seed of the clutter (positions, sizes, colours).
    n_objects : int
        Number of boxes and cylinders of the cluttered room.
    floor : float
        Height of the floor below the ball, m (the ball floats above it).
    back_wall : float
        Distance of the back wall behind the ball (along the target's z), m.
    shadow_size : int
        Side of each light's shadow map, texels.
    supersample : int
        ``k``: MuJoCo renders ``k W x k H`` pixels (point-sampled) that are averaged by ``k x k``
        blocks, a box filter of ``k^2`` samples per pixel.
    supersample_large, large_px : int, float
        A frame whose ball image is at least ``large_px`` wide (``2 min(px, py) R / sqrt(|O|^2 - R^2)``,
        its on-axis width) is rendered with ``k = min(supersample_large, supersample)`` instead: the same frustum in a ``k W x k H`` viewport of the buffer. The
        defaults (3 below 64 px, 2 above) keep s within 1e-3 (``tests/test_mujoco.py``, measured
        with today's detector: at most 8.7e-4 at 40 px across, 5e-4 from 64 px on), for 4/9 of
        the fragments on the larger images.
    """

    kind: str = "cluttered"
    shadows: bool = True
    seed: int = 0
    n_objects: int = 14
    floor: float = 0.35
    back_wall: float = 1.6
    supersample: int = 3
    shadow_size: int = 2048
    supersample_large: int = 2
    large_px: float = 64.0
    shadow_lights: int = 1

    def validate(self):
        """Raise ``ValueError`` naming the first bad field."""
        if self.kind not in ROOMS:
            raise ValueError(f"mujoco.room: expected one of {ROOMS}, got {self.kind!r}")
        if not (isinstance(self.n_objects, int) and 0 <= self.n_objects <= 200):
            raise ValueError(f"mujoco.n_objects must be an integer in [0, 200], got {self.n_objects!r}")
        if not (isinstance(self.supersample, int) and 1 <= self.supersample <= 4):
            raise ValueError(f"mujoco.supersample must be an integer in [1, 4], got {self.supersample!r}")
        if not (isinstance(self.supersample_large, int) and 1 <= self.supersample_large <= 4):
            raise ValueError(f"mujoco.supersample_large must be an integer in [1, 4], got {self.supersample_large!r}")
        if not (isinstance(self.large_px, (int, float)) and self.large_px > 0):
            raise ValueError(f"mujoco.large_px must be > 0, got {self.large_px!r}")
        if self.shadow_lights not in (1, 2):
            raise ValueError(f"mujoco.shadow_lights must be 1 or 2, got {self.shadow_lights!r}")
        if not (isinstance(self.shadow_size, int) and 64 <= self.shadow_size <= 8192):
            raise ValueError(f"mujoco.shadow_size must be an integer in [64, 8192], got {self.shadow_size!r}")
        for f in ("floor", "back_wall"):
            v = getattr(self, f)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 < v < 100):
                raise ValueError(f"mujoco.{f} must be in (0, 100) m, got {v!r}")
        return self


def _import_mujoco():
    """Import mujoco with an offscreen GL backend (EGL by default); raise ImportError with a hint."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
    try:
        import mujoco
    except ImportError:
        raise ImportError("images.renderer = 'mujoco' needs the optional extra: pip install 'spherevs[mujoco]'") from None
    return mujoco


def _gl_context(width, height):
    """An offscreen GL context: the backend of MUJOCO_GL (EGL by default), else OSMesa."""
    backend = os.environ.get("MUJOCO_GL", "egl")
    tried = []
    for name in dict.fromkeys([backend, "osmesa"] if backend == "egl" else [backend]):
        try:
            if name == "egl":
                from mujoco.egl import GLContext
            elif name == "osmesa":
                from mujoco.osmesa import GLContext
            else:
                from mujoco.glfw import GLContext
            ctx = GLContext(width, height)
            ctx.make_current()
            return ctx
        except Exception as exc:                                   # noqa: BLE001 (any GL failure)
            tried.append(f"{name}: {str(exc).splitlines()[0][:120] if str(exc) else type(exc).__name__}")
    raise RuntimeError("mujoco: no offscreen OpenGL (" + "; ".join(tried) + ")")


def mujoco_available():
    """``(True, "")`` when MuJoCo can render offscreen here, else ``(False, reason)``."""
    try:
        cam = PerspectiveCamera(100.0, 100.0, 15.5, 11.5, 32, 24)
        sc = MujocoScene(cam, 0.02, RenderOptions(), MujocoRoom("uniform", shadows=False, supersample=1))
        img = sc.render(np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.5], [0, 0, 0, 1.0]]))
        sc.close()
    except (ImportError, RuntimeError) as exc:
        return False, str(exc)
    if not img[12, 16] > img[0, 0]:                                 # the ball must be drawn
        return False, "mujoco: the offscreen renderer returned a blank image"
    return True, ""


def _check_camera(camera):
    if not isinstance(camera, UnifiedCamera) or camera.xi != 0.0 or camera.phi != 1.0:
        raise ValueError(f"render_mujoco: only perspective cameras (MuJoCo's pinhole), got "
                         f"{getattr(camera, 'model', type(camera).__name__)!r}")
    if camera.distorted:
        raise ValueError("render_mujoco: a camera with distortion (k1, k2, p1, p2, k3) is not supported")
    camera.validate()
    if not (1 <= int(camera.width) <= 8192 and 1 <= int(camera.height) <= 8192):
        raise ValueError(f"render_mujoco: image size {camera.width}x{camera.height} out of [1, 8192]")


def _rgba(c, a=1.0):
    return " ".join(f"{float(x):.6g}" for x in (*c, a))


def _vec(v):
    return " ".join(f"{float(x):.9g}" for x in v)


def _quat_of(Rm):
    """Unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method)."""
    Rm = np.asarray(Rm, float)
    t = np.trace(Rm)
    if t > 0:
        w = math.sqrt(1.0 + t) / 2
        q = (w, (Rm[2, 1] - Rm[1, 2]) / (4 * w), (Rm[0, 2] - Rm[2, 0]) / (4 * w), (Rm[1, 0] - Rm[0, 1]) / (4 * w))
    else:
        i = int(np.argmax(np.diag(Rm)))
        j, k = (i + 1) % 3, (i + 2) % 3
        r = math.sqrt(1.0 + Rm[i, i] - Rm[j, j] - Rm[k, k])
        q = [0.0] * 4
        q[0] = (Rm[k, j] - Rm[j, k]) / (2 * r)
        q[1 + i] = r / 2
        q[1 + j] = (Rm[j, i] + Rm[i, j]) / (2 * r)
        q[1 + k] = (Rm[k, i] + Rm[i, k]) / (2 * r)
    q = np.asarray(q)
    return q / np.linalg.norm(q)


def _marks_xml(target, opt):
    marks = getattr(target, "marks", None)
    if marks is None or len(marks) == 0:
        return "", ""
    R = float(target.radius)
    radii = opt.mark_radius if opt.mark_radius is not None else default_mark_radii(target)
    out, mats = [], []
    for i, (P, on) in enumerate(zip(np.asarray(marks, float), target.on_surface)):
        rho = float(radii[min(i, len(radii) - 1)])
        col = opt.mark_colour[min(i, len(opt.mark_colour) - 1)]
        if on:                                                     # a disc tangent to the ball at P
            n = P / np.linalg.norm(P)
            a = R * math.sin(min(rho / R, math.pi / 2))
            h = max(2e-4 * R, 1e-6)                                # half-thickness
            z = n
            x = np.cross(z, [1.0, 0, 0] if abs(z[0]) < 0.9 else [0, 1.0, 0])
            x /= np.linalg.norm(x)
            Rm = np.column_stack([x, np.cross(z, x), z])
            out.append(f"<geom name='mark{i}' type='cylinder' size='{a:.9g} {h:.9g}' pos='{_vec(n * (R + h * 0.5))}' "
                       f"quat='{_vec(_quat_of(Rm))}' material='mark{i}' contype='0' conaffinity='0'/>")
        else:                                                      # a bead centred on the mark
            out.append(f"<geom name='mark{i}' type='sphere' size='{rho:.9g}' pos='{_vec(P)}' material='mark{i}' "
                       f"contype='0' conaffinity='0'/>")
        mats.append(f"<material name='mark{i}' rgba='{_rgba(col)}' specular='0' shininess='0' reflectance='0'/>")
    return "\n".join(out), "\n".join(mats)


def _prism_mesh(name, r, h, sides):
    """A mesh asset: the prism of ``sides`` sides, circumradius ``r`` and half-height ``h``, about z
    (its convex hull: MuJoCo builds the faces). A mesh draws its faces once, where a cylinder geom is
    tessellated like the ball (``numslices x numstacks`` quads, the bulk of a cluttered frame's
    cost on a software renderer)."""
    a = np.arange(sides) * (2 * math.pi / sides)
    ring = np.column_stack([r * np.cos(a), r * np.sin(a)])
    v = np.concatenate([np.column_stack([ring, np.full(sides, -h)]), np.column_stack([ring, np.full(sides, h)])])
    return f"<mesh name='{name}' vertex='{' '.join(f'{x:.5g}' for x in v.ravel())}'/>"


def _room_xml(room):
    """Room geoms and lights, in the room frame (z up, the ball at the origin), and the mesh assets
    they use: ``(geoms, meshes)``."""
    meshes = []
    fz, bx = -float(room.floor), float(room.back_wall)
    textured = room.kind != "uniform"
    floor_mat = "floor" if textured else "plain"
    wall_mat = "wall" if textured else "plain"
    g = [f"<geom name='floor' type='plane' pos='0 0 {fz:.6g}' size='6 6 0.1' material='{floor_mat}'/>",
         f"<geom name='back' type='box' pos='{bx:.6g} 0 1' size='0.02 6 3' material='{wall_mat}'/>",
         "<geom name='left' type='box' pos='0 3 1' size='6 0.02 3' material='" + wall_mat + "'/>",
         "<geom name='right' type='box' pos='0 -3 1' size='6 0.02 3' material='" + wall_mat + "'/>",
         "<geom name='front' type='box' pos='-4 0 1' size='0.02 6 3' material='" + wall_mat + "'/>"]
    if room.kind == "cluttered":
        rng = np.random.default_rng(room.seed)
        for k in range(room.n_objects):
            # low objects anywhere behind the ball (tops at least 0.12 m below its centre); tall ones
            # on the sides (|y| >= 0.7 m), so that the ball is seen beside them, not merged with them
            tall = k % 2 == 1
            x = rng.uniform(0.5, bx - 0.15)
            y = rng.uniform(0.7, 1.6) * rng.choice([-1, 1]) if tall else rng.uniform(-1.4, 1.4)
            top = rng.uniform(0.1, 0.9) if tall else rng.uniform(0.05, max(0.06, -fz - 0.12))
            c = rng.uniform(0.08, 0.38, 3)
            if k % 3 == 2:                                         # a cylinder: a 32-sided prism mesh
                r = rng.uniform(0.03, 0.1)
                meshes.append(_prism_mesh(f"cyl{k}", r, top / 2, PRISM_SIDES))
                g.append(f"<geom type='mesh' mesh='cyl{k}' pos='{x:.4g} {y:.4g} {fz + top / 2:.4g}' "
                         f"rgba='{_rgba(c)}' material='matte'/>")
            else:
                s = np.array([*rng.uniform(0.04, 0.16, 2), top / 2])
                yaw = rng.uniform(0, math.pi)
                g.append(f"<geom type='box' size='{_vec(s)}' pos='{x:.4g} {y:.4g} {fz + s[2]:.4g}' "
                         f"euler='0 0 {yaw:.4g}' rgba='{_rgba(c)}' material='matte'/>")
        # a shelf on the back wall and a table edge: long horizontal structures
        g.append(f"<geom type='box' size='0.12 0.9 0.015' pos='{bx - 0.12:.4g} 0.3 0.55' rgba='0.35 0.25 0.18 1' material='matte'/>")
        g.append(f"<geom type='box' size='0.3 0.5 0.02' pos='{min(0.9, bx - 0.4):.4g} -0.8 {fz + 0.35:.4g}' rgba='0.4 0.3 0.2 1' material='matte'/>")
    cast = "true" if room.shadows else "false"
    cast2 = "true" if room.shadows and room.shadow_lights == 2 else "false"
    g.append(f"<light name='top1' pos='0.3 0.8 2.4' dir='0 -0.3 -1' diffuse='0.35 0.35 0.33' specular='0 0 0' "
             f"castshadow='{cast}' cutoff='60' exponent='2'/>")
    g.append(f"<light name='top2' pos='0.8 -0.9 2.2' dir='-0.2 0.35 -1' diffuse='0.25 0.25 0.27' specular='0 0 0' "
             f"castshadow='{cast2}' cutoff='60' exponent='2'/>")
    return "\n".join(g), "\n".join(meshes)


def _mjcf(camera, target, opt, room):
    k = room.supersample                                           # x_k = k x + (k - 1) / 2 (pixel centres)
    W, H = k * int(camera.width), k * int(camera.height)
    R = float(target.radius)
    pu = (W - 1) / 2.0 - (k * float(camera.u0) + (k - 1) / 2)
    pv = (H - 1) / 2.0 - (k * float(camera.v0) + (k - 1) / 2)
    pix = 1e-5                                                     # nominal pixel pitch, m (only ratios matter)
    marks, mats = _marks_xml(target, opt)
    room_geoms, meshes = _room_xml(room)
    room_quat = _vec(_quat_of(_T_R_ROOM))
    return f"""<mujoco model='spherevs'>
<statistic extent='1' center='0 0 0'/>
<visual>
  <global offwidth='{W}' offheight='{H}'/>
  <quality shadowsize='{room.shadow_size}' offsamples='{OFF_SAMPLES}' numslices='{NUM_SLICES}' numstacks='{NUM_STACKS}'/>
  <headlight ambient='0.3 0.3 0.3' diffuse='0.45 0.45 0.45' specular='0 0 0'/>
  <map znear='0.002' zfar='40' haze='0'/>
</visual>
<asset>
  <texture name='checker' type='2d' builtin='checker' rgb1='0.27 0.25 0.24' rgb2='0.2 0.2 0.22' width='256' height='256'/>
  <texture name='wallgrain' type='2d' builtin='gradient' rgb1='0.26 0.25 0.24' rgb2='0.12 0.13 0.15' width='256' height='256'/>
  <material name='floor' texture='checker' texrepeat='8 8' specular='0' shininess='0' reflectance='0'/>
  <material name='wall' texture='wallgrain' texrepeat='2 2' specular='0' shininess='0' reflectance='0'/>
  <material name='plain' rgba='0.1 0.1 0.1 1' specular='0' shininess='0' reflectance='0'/>
  <material name='matte' specular='0' shininess='0' reflectance='0'/>
  <material name='ball' rgba='{_rgba(opt.colour)}' specular='0' shininess='0' reflectance='0'/>
  {mats}
  {meshes}
</asset>
<worldbody>
  <geom name='ball' type='sphere' size='{R:.12g}' material='ball' contype='0' conaffinity='0'/>
  {marks}
  <body name='room' quat='{room_quat}'>
  {room_geoms}
  </body>
  <camera name='eye' pos='0 0 -1' resolution='{W} {H}' focalpixel='{k * float(camera.px):.12g} {k * float(camera.py):.12g}'
          principalpixel='{pu:.12g} {pv:.12g}' sensorsize='{W * pix:.12g} {H * pix:.12g}'/>
</worldbody>
</mujoco>"""


class MujocoScene:
    """One MuJoCo model, data and offscreen GL context for a camera, a target and a room.

    ``MujocoScene(camera, target, options, room).render(cMo, frame)``; only the camera's pose changes
    between frames. Not thread-safe (one GL context, made current per call).
    """

    def __init__(self, camera, target, options=None, room=None):
        if isinstance(target, (int, float)) and not isinstance(target, bool):
            from ..targets import Sphere
            target = Sphere(float(target)).validate()
        if isinstance(target, Ellipsoid) or not hasattr(target, "radius"):
            raise ValueError(f"render_mujoco: only ball targets (Sphere, CCTarget, SpecialSphere), got "
                             f"{type(target).__name__}")
        _check_camera(camera)
        opt = (options or RenderOptions()).validate()
        room = (room or MujocoRoom(opt.background)).validate()
        self.camera, self.target, self.options, self.room = camera, target, opt, room
        mujoco = _import_mujoco()
        self._mj = mujoco
        self.xml = _mjcf(camera, target, opt, room)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, self.data)
        W, H = room.supersample * int(camera.width), room.supersample * int(camera.height)
        self._ctx = _gl_context(W, H)
        self._con = mujoco.MjrContext(self.model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._scn = mujoco.MjvScene(self.model, maxgeom=max(64, self.model.ngeom + 16))
        self._opt = mujoco.MjvOption()
        self._pert = mujoco.MjvPerturb()
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = 0
        self._rect = mujoco.MjrRect(0, 0, W, H)
        self._rgb = np.empty((H * W, 3), np.uint8)                  # flat: a frame uses its first k^2 W H
        self._bgra = np.empty((H * W, 4), np.uint8)
        try:
            from OpenGL import GL                                  # PyOpenGL, a dependency of mujoco's GL contexts
            self._gl = GL if OFF_SAMPLES == 0 else None           # multisampled: mjr_readPixels resolves it
        except ImportError:
            self._gl = None
        fl = self._scn.flags
        fl[mujoco.mjtRndFlag.mjRND_SHADOW] = int(room.shadows)
        fl[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        fl[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0
        fl[mujoco.mjtRndFlag.mjRND_FOG] = 0
        fl[mujoco.mjtRndFlag.mjRND_HAZE] = 0

    def render(self, cMo, frame=0):
        """Image of the scene from the pose ``cMo`` (target in camera, 4x4, m); see :func:`render_mujoco`."""
        mj = self._mj
        M = np.asarray(cMo, float)
        if M.shape != (4, 4) or not np.all(np.isfinite(M)):
            raise ValueError(f"render_mujoco: cMo must be a finite 4x4 matrix, got shape {M.shape}")
        Rc = M[:3, :3]
        if not np.allclose(Rc @ Rc.T, np.eye(3), atol=1e-6):
            raise ValueError("render_mujoco: the rotation block of cMo is not orthonormal")
        oRc = Rc.T
        self.data.cam_xpos[0] = -oRc @ M[:3, 3]
        self.data.cam_xmat[0] = (oRc @ _FLIP).ravel()
        k = self.supersample_at(M)
        W, H = int(self.camera.width), int(self.camera.height)
        self._rect.width, self._rect.height = k * W, k * H
        self._ctx.make_current()
        mj.mjv_updateScene(self.model, self.data, self._opt, self._pert, self._cam,
                           mj.mjtCatBit.mjCAT_ALL, self._scn)
        mj.mjr_render(self._rect, self._scn, self._con)
        img = self._read()[::-1]                                   # OpenGL rows are bottom-up
        if k > 1:                                                  # box filter of k x k samples
            img = cv2.resize(img, (int(self.camera.width), int(self.camera.height)), interpolation=cv2.INTER_AREA)
        opt = self.options
        if not opt.rgb:
            img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)
        if opt.blur_sigma > 0 or opt.noise_sigma > 0:
            f = img.astype(np.float32)
            if opt.blur_sigma > 0:
                f = cv2.GaussianBlur(f, (0, 0), float(opt.blur_sigma), borderType=cv2.BORDER_REPLICATE)
            if opt.noise_sigma > 0:
                flat = f.reshape(f.shape[0], -1)
                flat += float(opt.noise_sigma) * sensor_noise(flat.shape, opt.noise_seed, frame).astype(np.float32)
            img = np.clip(np.rint(f), 0, 255).astype(np.uint8)
        return np.ascontiguousarray(img)

    def supersample_at(self, cMo):
        """The ``k`` of a frame at ``cMo`` (see :class:`MujocoRoom`)."""
        room = self.room
        d2 = float(np.dot(cMo[:3, 3], cMo[:3, 3]))
        R = float(self.target.radius)
        if d2 <= R * R:
            return room.supersample
        width = 2 * min(float(self.camera.px), float(self.camera.py)) * R / math.sqrt(d2 - R * R)
        return min(room.supersample_large, room.supersample) if width >= room.large_px else room.supersample

    def _read(self):
        """The RGB pixels of the offscreen buffer, ``(H, W, 3)`` bottom-up. Read as BGRA, the native
        layout of Mesa's buffers (a copy; ``mjr_readPixels``' RGB costs a conversion per pixel, 30
        to 60 times slower on llvmpipe), with ``mjr_readPixels`` as the fallback."""
        if self._gl is not None:
            GL = self._gl
            try:
                GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, self._con.offFBO)
                GL.glReadBuffer(GL.GL_COLOR_ATTACHMENT0)
                GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 4)
                w, h = self._rect.width, self._rect.height
                buf = self._bgra[:h * w].reshape(h, w, 4)
                GL.glReadPixels(0, 0, w, h, GL.GL_BGRA, GL.GL_UNSIGNED_BYTE, buf)
                return buf[..., 2::-1]
            except Exception:                                     # noqa: BLE001 (any GL error: fall back)
                self._gl = None
        w, h = self._rect.width, self._rect.height
        rgb = self._rgb[:h * w].reshape(h, w, 3)
        self._mj.mjr_readPixels(rgb, None, self._rect, self._con)
        return rgb

    def close(self):
        """Free the GL resources."""
        if getattr(self, "_con", None) is not None:
            self._ctx.make_current()
            self._con.free()
            self._con = None
            self._ctx.free()


_SCENES: "OrderedDict[tuple, MujocoScene]" = OrderedDict()


def render_mujoco(camera, cMo, target, options=None, scene=None, frame=0):
    """Image of ``target`` seen from ``cMo`` by ``camera``, rendered by MuJoCo.

    Parameters
    ----------
    camera : PerspectiveCamera
        A pinhole camera without distortion (``px != py`` and any principal point are exact).
    cMo : array_like, shape (4, 4)
        Target (world) pose in the camera frame, m.
    target : Sphere, CCTarget, SpecialSphere or float
    options : RenderOptions, optional
        Used: ``rgb``, ``colour``, ``mark_radius``, ``mark_colour``, ``background`` (the room kind
        when ``scene`` is None), ``noise_sigma``, ``noise_seed``, ``blur_sigma``.
    scene : MujocoRoom, optional
        The room; default ``MujocoRoom(options.background)``.
    frame : int
        Frame index of the sensor noise.

    Returns
    -------
    ndarray of uint8
        ``(H, W)`` grey or ``(H, W, 3)`` RGB.

    Notes
    -----
    The MuJoCo model and GL context are cached per (camera, target, options, room), four at a time
    (each holds its GL buffers: about 60 MB at 640 x 480 with ``supersample = 3``).
    """
    opt = options or RenderOptions()
    key = (camera, repr(target), opt, scene)
    sc = _SCENES.get(key)
    if sc is None:
        sc = MujocoScene(camera, target, opt, scene)
        _SCENES[key] = sc
        while len(_SCENES) > 4:
            _SCENES.popitem(last=False)[1].close()
    else:
        _SCENES.move_to_end(key)
    return sc.render(cMo, frame)
