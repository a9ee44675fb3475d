"""Ray-casting renderer: images of a (marked) ball, or of an ellipsoid, for every central camera model.

Each pixel's ray is the exact lift of its centre (``camera.lift``, cached per camera in
:func:`spherevs.imaging.rays.tables`); it is intersected with the sphere analytically, so the image is
exact for perspective, unified (xi, phi, dead zone), Kannala-Brandt fisheye, double sphere and extended
unified cameras alike. Work is
restricted to the bounding box of the ball's image. Anti-aliasing is a box filter (what a sensor
pixel integrates): on the ball's silhouette the covered fraction of each pixel comes from a local
second-order model of the exact cone function (about 1e-4 px) and the colour of the covered part from
a quadrature in depth; pixels up to ``LIMB_PX`` px inside the silhouette, where the shading varies
fast, are averaged over the pixel; mark borders (and beads) are supersampled on an ``n x n`` rotated
grid of exactly lifted rays.

Speed: the balls (target, marks, beads, distractors) are drawn by compiled kernels
(:mod:`spherevs.imaging._render_kernels`, numba, the optional extra ``spherevs[fast]``) when numba is
installed, and by NumPy otherwise; both evaluate the same formulas (the kernels in float64 pixel by
pixel, the NumPy path on a float32 box of rays), so their images agree to a grey level on a few
pixels next to a rounding boundary. About 1 ms (plain ball) to 2 ms (CC target, noise, texture) per
640 x 480 frame with the kernels, 2 to 3.5 ms without (``spherevs.imaging.bench``).

Scene model (all positions in the target frame, which is also the world frame: the target is static
and the camera moves):

* the ball: radius ``R``, albedo ``colour``, Lambert + ambient shading
  ``colour * (ambient + (1 - ambient) max(0, n . l))``, with a light at the camera centre (default) or a
  directional light ``l`` fixed to the world;
* marks on the surface (``target.on_surface``): dark discs of geodesic radius ``mark_radius[i]`` (m,
  measured along the surface) centred on the mark;
* a mark off the surface (the CC target's P3): a small dark *bead*, a sphere of radius
  ``mark_radius[i]`` centred on the mark itself, so that the ray to its image centre is the
  direction of P3 (what the CC features use); it hides the ball where it is in front of it;
* a non-spherical target, the :class:`spherevs.targets.Ellipsoid` (semi-axes ``a, b, c`` along the
  target frame's axes): each ray is cast exactly in the ellipsoid's unit-sphere frame
  ``x' = D^-1 R^T (x - O)`` (``D = diag(a, b, c)``, a closed-form quadratic), shaded as the ball with
  the ellipsoid's normal ``R D^-2 R^T (x - O)``; its surface marks are dark discs, the parts of the
  surface cut off by a plane normal to the surface at the mark (a spherical cap of angle
  ``mark_radius[i] / r`` in the unit-sphere frame, ``r`` the mean semi-axis). Its silhouette, its
  mark borders and a band of ``LIMB_PX`` px inside the silhouette are box-filtered by supersampling
  on a rotated grid of at least ``ELLIPSOID_EDGE_SUPERSAMPLING`` squared exactly lifted rays per
  pixel (the sphere's exact cone coverage does not apply);
* optional distractor balls (:class:`Distractor`), drawn far to near (painter's order);
* a background: ``"uniform"``, ``"textured"`` (smooth sinusoidal texture) or ``"cluttered"`` (the
  texture plus random rectangles and discs, some brighter than their surroundings), painted on the
  plane ``z = background_distance`` of the target frame, so fixed to the world; rays that miss the
  plane see the uniform colour. Textures are drawn at a quarter of the resolution and upsampled;
* optical blur (Gaussian, ``blur_sigma`` px), then Gaussian sensor noise (``noise_sigma`` grey
  levels, seeded; independent normal samples, a window of a fixed bank: :func:`sensor_noise`), then
  8-bit quantisation. Pixels that see nothing (the unified camera's dead zone, beyond the fisheye's
  field) are black.

Output: ``uint8``, ``(H, W)`` grey (luma 0.299 R + 0.587 G + 0.114 B of the colours) or ``(H, W, 3)``
in **RGB** order (convert with ``cv2.cvtColor(img, cv2.COLOR_RGB2BGR)`` before ``cv2.imwrite``).
"""
from __future__ import annotations

import math
import operator
from collections import OrderedDict
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..cameras import ContourCamera, FisheyeCamera
from ..interop import as_pose
from ..targets import Ellipsoid, Sphere
from . import _render_kernels as _rk
from .rays import _fisheye_inverse_table, camera_key, check_camera, covered_depths, lift_points, lift_uv, tables

__all__ = ["RenderOptions", "Distractor", "Scene", "render", "truth", "default_mark_radii",
           "BACKGROUNDS", "supersampling_offsets", "sensor_noise", "NOISE_BANK_SIZE"]

BACKGROUNDS = ("uniform", "textured", "cluttered")
#: pixels up to this depth (px) inside the silhouette are shaded as pixel averages (box filter)
LIMB_PX = 2.0
#: smallest ``n`` of the ``n x n`` supersampling of the ellipsoid's edge pixels (silhouette, marks, limb band)
ELLIPSOID_EDGE_SUPERSAMPLING = 6
_LUMA = np.array([0.299, 0.587, 0.114])


@dataclass(frozen=True)
class Distractor:
    """A plain ball in the scene that is not the target.

    Parameters
    ----------
    centre : tuple of 3 float
        Centre in the target (world) frame, m.
    radius : float
        m.
    colour : tuple of 3 float
        Albedo (RGB in [0, 1]).
    """

    centre: tuple
    radius: float
    colour: tuple = (0.92, 0.92, 0.92)


@dataclass(frozen=True)
class RenderOptions:
    """How to draw the scene (see the module docstring for the model).

    Parameters
    ----------
    rgb : bool
        ``(H, W, 3)`` RGB output instead of ``(H, W)`` grey.
    colour : tuple of 3 float
        Ball albedo, RGB in [0, 1].
    ambient : float
        Fraction of the albedo seen where the light does not reach, in [0, 1].
    light : "camera" or tuple of 3 float
        ``"camera"`` (default): a point light at the camera centre (a ring light or flash on an
        eye-in-hand camera), so ``n . l`` is the cosine between the normal and the viewing ray and no
        shadow is visible. A tuple: the direction from the scene towards a distant light fixed to the
        world (target frame; need not be unit), whose shadow (the terminator) may reach the limb.
    mark_radius : tuple of float or None
        Per mark, m: the geodesic radius of a surface disc, or the radius of an off-surface bead. The
        default is :func:`default_mark_radii` (mark 0 larger than mark 1, so the measurement tells
        them apart by size).
    mark_colour : tuple of RGB tuples
        Albedo of each mark.
    background : {"uniform", "textured", "cluttered"}
    background_colour : tuple of 3 float
        Uniform background colour, and mean colour of the textures (RGB in [0, 1]).
    background_distance : float
        The textured plane is ``z = background_distance`` in the target frame, m.
    background_seed : int
        Seed of the texture and the clutter.
    distractors : tuple of Distractor
    supersampling : int
        ``n``: each edge pixel (silhouette or mark border) is shaded with ``n x n`` exactly lifted
        rays on a rotated grid. On the ball's silhouette the covered fraction itself is computed
        from the exact cone function (see ``_cone_coverage``), to about 1e-4 px, whatever ``n``. The
        ellipsoid's edge pixels use ``max(n, ELLIPSOID_EDGE_SUPERSAMPLING)`` (coverage and colour).
    noise_sigma : float
        Standard deviation of the additive Gaussian noise, grey levels (of 255).
    noise_seed : int
        Seed of the noise; frame ``k`` of a sequence uses the seed ``(noise_seed, k)``
        (:func:`sensor_noise`).
    blur_sigma : float
        Standard deviation of the Gaussian optical blur, px (0: none).
    """

    rgb: bool = False
    colour: tuple = (0.92, 0.92, 0.92)
    ambient: float = 0.6
    light: object = "camera"
    mark_radius: tuple | None = None
    mark_colour: tuple = ((0.06, 0.06, 0.06), (0.06, 0.06, 0.06))
    background: str = "uniform"
    background_colour: tuple = (0.12, 0.12, 0.12)
    background_distance: float = 0.5
    background_seed: int = 0
    distractors: tuple = field(default_factory=tuple)
    supersampling: int = 3
    noise_sigma: float = 0.0
    noise_seed: int = 0
    blur_sigma: float = 0.0

    def validate(self):
        """Raise ``ValueError`` naming the first bad field."""
        def rgb(name, c):
            a = np.asarray(c, float)
            if a.shape != (3,) or not np.all(np.isfinite(a)) or np.any(a < 0) or np.any(a > 1):
                raise ValueError(f"render.{name}: expected an RGB triple in [0, 1], got {c!r}")
        rgb("colour", self.colour)
        rgb("background_colour", self.background_colour)
        for c in self.mark_colour:
            rgb("mark_colour", c)
        if not (0.0 <= self.ambient <= 1.0):
            raise ValueError(f"render.ambient must be in [0, 1], got {self.ambient!r}")
        if isinstance(self.light, str):
            if self.light != "camera":
                raise ValueError(f"render.light: expected 'camera' or a non-zero 3-vector, got {self.light!r}")
        else:
            lt = np.asarray(self.light, float)
            if lt.shape != (3,) or not np.all(np.isfinite(lt)) or not np.linalg.norm(lt) > 0:
                raise ValueError(f"render.light: expected 'camera' or a non-zero 3-vector, got {self.light!r}")
        if self.background not in BACKGROUNDS:
            raise ValueError(f"render.background: expected one of {BACKGROUNDS}, got {self.background!r}")
        if not (isinstance(self.supersampling, int) and 1 <= self.supersampling <= 16):
            raise ValueError(f"render.supersampling must be an integer in [1, 16], got {self.supersampling!r}")
        for f in ("noise_sigma", "blur_sigma"):
            v = getattr(self, f)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"render.{f} must be a finite number >= 0, got {v!r}")
        if not (math.isfinite(self.background_distance) and self.background_distance > 0):
            raise ValueError(f"render.background_distance must be > 0, got {self.background_distance!r}")
        if self.mark_radius is not None:
            for r in self.mark_radius:
                if not (isinstance(r, (int, float)) and math.isfinite(r) and r > 0):
                    raise ValueError(f"render.mark_radius: each radius must be > 0, got {self.mark_radius!r}")
        for d in self.distractors:
            if not isinstance(d, Distractor) or np.shape(d.centre) != (3,) or not d.radius > 0:
                raise ValueError(f"render.distractors: expected Distractor(centre, radius > 0), got {d!r}")
            rgb("distractors.colour", d.colour)
        return self


def default_mark_radii(target):
    """Default mark sizes, m: ``(0.2 R, 0.1 R)`` (P1 a surface disc; P2 a disc or P3 a bead)."""
    R = target.radius
    return (0.2 * R, 0.1 * R)


def supersampling_offsets(n):
    """Sub-pixel offsets ``(n*n, 2)`` of the rotated-grid pattern: every sample has its own column and
    row on the ``n^2 x n^2`` sub-grid (so a straight edge gives up to ``n^2 + 1`` coverage levels)."""
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    ox = (i + (j + 0.5) / n) / n - 0.5
    oy = (j + (i + 0.5) / n) / n - 0.5
    return np.stack([ox.ravel(), oy.ravel()], -1)


_OFFSETS = {}


def _offsets(n):
    """Cached :func:`supersampling_offsets` (read-only)."""
    o = _OFFSETS.get(n)
    if o is None:
        o = supersampling_offsets(n)
        o.setflags(write=False)
        _OFFSETS[n] = o
    return o


# --------------------------------------------------------------------------------------------------
# per-camera data of the renderer (next to rays.tables)
@dataclass(frozen=True)
class _CameraExtras:
    theta_max: float               # a ContourCamera's largest imaged angle (pi for unified cameras)
    cam: np.ndarray                # camera vector of the compiled lift (_render_kernels._lift1)
    tu: np.ndarray                 # fisheye: theta on a uniform grid of theta_d (initial guesses), or empty
    invalid: np.ndarray            # flat indices of the pixels that see nothing
    rays64: list                   # [padded float64 ray table (3, H + 2, W + 2)], filled on first use (_rays64)


_EXTRAS: "OrderedDict[tuple, _CameraExtras]" = OrderedDict()
_EXTRAS_SIZE = 4
_FISHEYE_GRID = 4096
_LAST_EXTRAS = [(None, None)]                                      # (camera, extras) of the last call


def _extras(camera, tab=None):
    """The renderer's per-camera data (cached, like :func:`spherevs.imaging.rays.tables`; ``tab`` is
    ``tables(camera)``, looked up when not given)."""
    last = _LAST_EXTRAS[0]
    if last[0] is camera:                                          # the same (frozen) camera as last time
        return last[1]
    key = camera_key(camera)
    ex = _EXTRAS.get(key)
    if ex is not None:
        _EXTRAS.move_to_end(key)
        _LAST_EXTRAS[0] = (camera, ex)
        return ex
    if tab is None:
        tab = tables(camera)
    if isinstance(camera, FisheyeCamera):
        tmax = float(camera.theta_max)
        td, th = _fisheye_inverse_table(camera)
        rmax = float(td[-1])
        r = np.linspace(0.0, rmax, _FISHEYE_GRID + 1)
        tu = np.interp(r, td, th)
        for _ in range(4):                                         # Newton, as rays.lift_uv
            tu = np.clip(tu - (camera._theta_d(tu) - r) / camera._dtheta_d(tu), 0.0, tmax)
        cam = np.array([1.0, camera.u0, camera.v0, camera.px, camera.py, 0.0, camera.k1, camera.k2, camera.k3,
                        camera.k4, tmax, _FISHEYE_GRID / rmax, rmax], float)
    elif isinstance(camera, ContourCamera):                       # double sphere, EUCM: lifted in NumPy
        tmax, tu = float(camera.theta_max), np.zeros(2)
        cam = np.array([2.0, camera.u0, camera.v0, camera.px, camera.py, 0, 0, 0, 0, 0, 0, 0, 0], float)
    else:
        tmax, tu = math.pi, np.zeros(2)
        cam = np.array([2.0 if camera.distorted else 0.0, camera.u0, camera.v0, camera.ax, camera.ay, camera.xi,
                        0, 0, 0, 0, 0, 0, 0], float)
    invalid = np.flatnonzero(~tab.valid)
    ex = _CameraExtras(tmax, cam, np.ascontiguousarray(tu, float), invalid, [])
    _EXTRAS[key] = ex
    if len(_EXTRAS) > _EXTRAS_SIZE:
        _EXTRAS.popitem(last=False)
    _LAST_EXTRAS[0] = (camera, ex)
    return ex


#: cameras with more pixels than this lift the rays of each ball's box on demand instead of keeping a
#: float64 table of the whole image (24 bytes a pixel)
RAYS64_MAX_PIXELS = 1 << 21


def _rays64(camera, tab, u0=-1, v0=-1, u1=None, v1=None):
    """Exact float64 rays of the pixel centres of ``[u0, u1) x [v0, v1)`` (default: the image padded by
    one pixel on each side): ``(rays, ou, ov)`` with ``rays[:, v - ov, u - ou]`` the lift of ``(u, v)``.

    The silhouette's Taylor models read these instead of lifting each pixel's neighbours again: the
    padded table of the whole image, cached per camera, or for cameras of more than
    :data:`RAYS64_MAX_PIXELS` pixels the lift of the requested region.
    """
    W, H = int(camera.width), int(camera.height)
    if W * H > RAYS64_MAX_PIXELS:
        u1, v1 = W + 1 if u1 is None else u1, H + 1 if v1 is None else v1
        v, u = np.mgrid[v0:v1, u0:u1].astype(float)
        return np.ascontiguousarray(np.moveaxis(lift_points(camera, np.stack([u, v], -1)), -1, 0)), u0, v0
    ex = _extras(camera, tab)
    if not ex.rays64:
        v, u = np.mgrid[-1:H + 1, -1:W + 1].astype(float)
        r = np.ascontiguousarray(np.moveaxis(lift_points(camera, np.stack([u, v], -1)), -1, 0))
        r.setflags(write=False)
        ex.rays64.append(r)
    return ex.rays64[0], -1, -1


# --------------------------------------------------------------------------------------------------
# scene objects in the camera frame
@dataclass
class _Ball:
    O: np.ndarray                  # centre, camera frame (3,)
    R: float
    colour: np.ndarray             # (C,) in grey levels (0..255)
    discs: list                    # [(axis M (3,) from O with |M| = R, cos(geodesic angle), colour)]
    beads: list                    # [(centre P (3,), radius, colour)]


def _to_camera(cMo, p):
    return cMo[:3, :3] @ np.asarray(p, float) + cMo[:3, 3]


def _colour(c, rgb):
    c = np.asarray(c, float) * 255.0
    return c if rgb else np.array([_LUMA @ c])


def _scene_balls(cMo, target, opt):
    R = float(target.radius)
    O = cMo[:3, 3].astype(float)
    discs, beads = [], []
    marks = getattr(target, "marks", None)
    if marks is not None:
        radii = opt.mark_radius or default_mark_radii(target)
        if len(radii) < len(marks):
            raise ValueError(f"render.mark_radius: {len(marks)} marks need {len(marks)} radii, got {radii!r}")
        cols = opt.mark_colour
        if len(cols) < len(marks):
            raise ValueError(f"render.mark_colour: {len(marks)} marks need {len(marks)} colours")
        for i, m in enumerate(np.asarray(marks, float)):
            col = _colour(cols[i], opt.rgb)
            if target.on_surface[i]:
                M = cMo[:3, :3] @ (m / np.linalg.norm(m) * R)
                discs.append((M, math.cos(min(radii[i] / R, math.pi)), col))
            else:
                beads.append((_to_camera(cMo, m), float(radii[i]), col))
    balls = [_Ball(O, R, _colour(opt.colour, opt.rgb), discs, beads)]
    for d in opt.distractors:
        balls.append(_Ball(_to_camera(cMo, d.centre), float(d.radius), _colour(d.colour, opt.rgb), [], []))
    return balls


def _shade(D, ball, light, ambient):
    """Rays ``D`` ``(3, n)`` (camera frame) cast on one ball.

    Returns
    -------
    label : ndarray (n,) uint8
        0 miss, 1 ball, ``2 + i`` mark i (the discs first, then the beads).
    shade : ndarray (n,)
        Lambert + ambient factor.
    cos_theta : ndarray (n,)
        Cosine of the angle between each ray and the centre direction ``O / |O|``.
    """
    O, R = ball.O, ball.R
    at_camera = light is None
    if at_camera:
        light = np.zeros(3)
    V = np.stack([O, light] + [m[0] for m in ball.discs] + [b[0] for b in ball.beads])
    G = V.astype(D.dtype) @ D                                     # every dot product in one product
    b = G[0]
    disc = b * b - float(O @ O - R * R)                          # ray-sphere: t^2 - 2 b t + |O|^2 - R^2 = 0
    hit = (disc >= 0) & (b > 0)
    t = b - np.sqrt(np.maximum(disc, 0))                         # nearest intersection
    if at_camera:                                                 # a light at the camera centre: n . (-d)
        ndotl = np.sqrt(np.maximum(disc, 0)) * (1.0 / R)
    else:
        ndotl = (t * G[1] - float(O @ light)) * (1.0 / R)        # Lambert: n = (t d - O) / R
    label = hit.view(np.uint8)
    for i, (M, cosr, _) in enumerate(ball.discs):
        inside = hit & ((t * G[2 + i] - float(O @ M)) >= R * R * cosr)   # geodesic angle to the mark < rho / R
        label = np.where(inside, np.uint8(2 + i), label)
    k0 = 2 + len(ball.discs)
    for j, (P, rb, _) in enumerate(ball.beads):
        b3 = G[k0 + j]
        disc3 = b3 * b3 - float(P @ P - rb * rb)
        t3 = b3 - np.sqrt(np.maximum(disc3, 0))
        front = (disc3 >= 0) & (b3 > 0) & (~hit | (t3 < t))      # the bead hides the ball
        label = np.where(front, np.uint8(k0 + j), label)
        nl3 = (np.sqrt(np.maximum(disc3, 0)) if at_camera else t3 * G[1] - float(P @ light)) * (1.0 / rb)
        ndotl = np.where(front, nl3, ndotl)
    shade = ambient + (1 - ambient) * np.maximum(ndotl, 0)
    return label, shade, b * (1.0 / math.sqrt(float(O @ O)))


def _lut(ball):
    """Colour of each label ``(labels, C)``."""
    return np.stack([ball.colour * 0, ball.colour] + [m[2] for m in ball.discs] + [b[2] for b in ball.beads])


def _silhouette_band(cos_t, C, r, delta, delta_in=None):
    """Rays whose pixel square the silhouette of the sphere (C, r) (a cone of half-angle alpha) may
    cross: ``cos(alpha + delta) <= cos_theta <= cos(alpha - delta_in)``, with bounds that only widen
    it (``delta_in`` defaults to ``delta``)."""
    sa = r / math.sqrt(float(C @ C))
    ca = math.sqrt(max(0.0, 1 - sa * sa))
    din = delta if delta_in is None else delta_in
    return (cos_t >= ca - sa * delta - 0.5 * delta * delta) & (cos_t <= ca + sa * din)


def _sphere_bbox(camera, C, r, pad=2):
    """Pixel box ``(x0, y0, x1, y1)`` (half-open) holding the image of the sphere (C, r), ``None`` when it
    is certainly out of the image, or ``"full"`` when its image is not bounded by its contour."""
    W, H = int(camera.width), int(camera.height)
    dist = float(np.linalg.norm(C))
    if dist <= r * (1 + 1e-9):
        return "full"
    if isinstance(camera, ContourCamera):                       # fisheye, double sphere, EUCM
        beta = math.acos(max(-1.0, min(1.0, C[2] / dist)))
        if beta + math.asin(r / dist) >= _extras(camera).theta_max - 1e-6:
            return "full"
    elif _min_msz(C, r, dist) + camera.xi <= 1e-6:
        return "full"
    elif not camera.distorted:                                    # the image is the conic of eq (12)
        g = _conic_box_moments(C, r, camera)
        if g is None:
            return "full"
        hu, hv = 2 * math.sqrt(max(g[2], 0.0)), 2 * math.sqrt(max(g[3], 0.0))
        if not (math.isfinite(hu) and math.isfinite(hv) and math.isfinite(g[0]) and math.isfinite(g[1])):
            return "full"
        return _clip_box(g[0] - hu, g[1] - hv, g[0] + hu, g[1] + hv, pad, W, H)
    return _contour_box(camera, C, r, pad, W, H)


def _min_msz(C, r, dist):
    """:func:`spherevs.projection.min_msz_on_contour` of one sphere, in scalar arithmetic."""
    beta = math.acos(max(-1.0, min(1.0, float(C[2]) / dist)))
    alpha = math.asin(max(0.0, min(1.0, r / dist)))
    return math.cos(min(beta + alpha, math.pi))


def _conic_box_moments(C, r, camera):
    """``(gu, gv, n20, n02)``: centre and second moments (px) of the image ellipse of the sphere (C, r)
    for an undistorted unified camera, as :func:`spherevs.projection.pixel_moments` (eq 12) in
    scalar arithmetic; None when the conic is degenerate."""
    Ox, Oy, Oz = float(C[0]), float(C[1]), float(C[2])
    xi = float(camera.xi)
    KO = math.sqrt(max(Ox * Ox + Oy * Oy + Oz * Oz - r * r, 0.0))
    D = KO + xi * Oz
    c = xi * xi - 1.0
    D2 = D * D
    k0, k1, k2 = D2 + c * Ox * Ox, D2 + c * Oy * Oy, c * Ox * Oy
    k3, k4 = Ox * (c * Oz - xi * D), Oy * (c * Oz - xi * D)
    k5 = D2 + c * Oz * Oz - 2 * xi * Oz * D
    det = k0 * k1 - k2 * k2
    if det == 0.0:
        return None
    gx = -(k1 * k3 - k2 * k4) / det
    gy = -(k0 * k4 - k2 * k3) / det
    f = (k0 * gx * gx + 2 * k2 * gx * gy + k1 * gy * gy - k5) / (4 * det)
    ax, ay = float(camera.ax), float(camera.ay)
    return float(camera.u0) + ax * gx, float(camera.v0) + ay * gy, ax * ax * f * k1, ay * ay * f * k0


_CIRCLE64 = np.stack([np.cos(2 * np.pi * np.arange(64) / 64), np.sin(2 * np.pi * np.arange(64) / 64)], 1)


def _contour64(C, r):
    """The 64 points of :func:`spherevs.projection.contour_on_sphere` ``(C, r, 64)``, with the same basis,
    for one sphere (scalar set-up)."""
    C = np.asarray(C, float)
    d = math.sqrt(float(C @ C))
    os_ = C / d
    a = np.array([1.0, 0.0, 0.0]) if abs(os_[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(os_, a)
    e1 /= math.sqrt(float(e1 @ e1))
    e2 = np.cross(os_, e1)
    rr = r / d
    return math.sqrt(1 - rr * rr) * os_ + (rr * _CIRCLE64) @ np.stack([e1, e2])


def _contour_box(camera, C, r, pad, W, H):
    pts = camera.project(_contour64(C, r))
    if not np.all(np.isfinite(pts)):
        return "full"
    lo, hi = pts.min(0), pts.max(0)
    p = pad + 0.0025 * float(np.max(hi - lo))                    # chord sagitta of the 64-gon
    return _clip_box(lo[0], lo[1], hi[0], hi[1], p, W, H)


def _clip_box(u0, v0, u1, v1, pad, W, H):
    x0 = max(0, int(math.floor(u0 - pad)))
    y0 = max(0, int(math.floor(v0 - pad)))
    x1 = min(W, int(math.ceil(u1 + pad)) + 1)
    y1 = min(H, int(math.ceil(v1 + pad)) + 1)
    if x0 >= x1 or y0 >= y1:
        return None
    return x0, y0, x1, y1


def _union(a, b):
    if a is None:
        return b
    if b is None:
        return a
    if a == "full" or b == "full":
        return "full"
    return min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])


def _pixel_box(camera, box):
    """A ``_sphere_bbox`` result as pixel bounds ``(x0, y0, x1, y1)``: None stays None, "full" is the image."""
    return (0, 0, int(camera.width), int(camera.height)) if box == "full" else box


def _draw_ball(img, camera, tab, ball, light, ambient, offsets):
    box = _sphere_bbox(camera, ball.O, ball.R)
    for P, rb, _ in ball.beads:
        box = _union(box, _sphere_bbox(camera, P, rb))
    box = _pixel_box(camera, box)
    if box is None:
        return
    if _rk.available():
        return _draw_ball_compiled(img, camera, tab, ball, light, ambient, offsets, box)
    x0, y0, x1, y1 = box
    h, w = y1 - y0, x1 - x0
    D = tab.rays_t[:, y0:y1, x0:x1].reshape(3, -1)
    label, shade, cos_t = _shade(D, ball, None if light is None else light.astype(np.float32), ambient)
    valid = tab.valid[y0:y1, x0:x1].ravel()
    label = np.where(valid, label, np.uint8(0))
    delta = tab.reach[y0:y1, x0:x1].ravel() * np.float32(1.05)
    # the silhouette's pixels, and those up to about 3 px inside it, where the shading varies fast
    # (the normal turns like sqrt(depth)): they are box-filtered by quadrature in depth
    sil_band = _silhouette_band(cos_t, ball.O, ball.R, delta, delta * np.float32(LIMB_PX * 1.42)) & valid
    partial = (_silhouette_band(cos_t, ball.O, ball.R, delta) & valid).reshape(h, w)   # the edge crosses them
    edge = sil_band.copy()
    for P, rb, _ in ball.beads:
        cos_b = (P.astype(np.float32) / np.float32(np.linalg.norm(P))) @ D
        edge |= _silhouette_band(cos_b, P, rb, delta)
    edge = edge.reshape(h, w)
    lab2 = np.maximum(label, np.uint8(1)).reshape(h, w)            # misses as ball: mark borders only
    k = np.ones((3, 3), np.uint8)
    edge |= cv2.dilate(lab2, k) != cv2.erode(lab2, k)
    edge &= valid.reshape(h, w)
    label = label.reshape(h, w)
    inner = (label > 0) & ~edge
    lut = _lut(ball).astype(np.float32)
    sub = img[y0:y1, x0:x1]
    shade = shade.reshape(h, w)
    for c in range(sub.shape[2]):
        np.copyto(sub[..., c], np.take(lut[:, c], label) * shade, where=inner)
    ey, ex = np.nonzero(edge)
    if ey.size == 0:
        return
    behind = sub[ey, ex]                                         # what is already there (background)
    sil = sil_band.reshape(h, w)[ey, ex]
    if ball.beads:                                               # a bead near the pixel: generic path
        k0 = 2 + len(ball.discs)
        near_bead = cv2.dilate((label >= k0).view(np.uint8), np.ones((3, 3), np.uint8))
        sil &= ~near_bead[ey, ex].astype(bool)
    C = sub.shape[2]
    cover = np.empty(ey.size)
    colour = np.empty((ey.size, C))
    if sil.any():                                                 # the ball's silhouette
        exact = partial[ey, ex]
        cover[sil], colour[sil] = _silhouette_pixels(camera, ball, ex[sil] + x0, ey[sil] + y0, light, ambient,
                                                     lut, shade[ey[sil], ex[sil]], exact[sil], tab)
    gen = ~sil
    if gen.any():                                                 # mark borders (and beads)
        S = offsets.shape[0]
        gy_, gx_ = ey[gen], ex[gen]
        u = (gx_ + float(x0))[:, None] + offsets[:, 0]
        v = (gy_ + float(y0))[:, None] + offsets[:, 1]
        Ds = lift_uv(camera, u.ravel(), v.ravel())                # exact sub-pixel rays (3, n S)
        lab_s, shade_s, _ = _shade(Ds, ball, light, ambient)
        lab_s = lab_s.reshape(gy_.size, S)
        hit_s = lab_s > 0
        nhit = hit_s.sum(1)
        cover[gen] = nhit / S
        for c in range(C):
            col_s = (np.take(lut[:, c], lab_s.ravel()) * shade_s).reshape(gy_.size, S)
            colour[gen, c] = np.where(nhit > 0, (col_s * hit_s).sum(1) / np.maximum(nhit, 1),
                                      lut[1, c] * shade[gy_, gx_])
    sub[ey, ex] = cover[:, None] * colour + (1 - cover[:, None]) * behind


def _ball_vectors(ball, light, ambient):
    """The ball as the compiled kernels take it: ``geo`` (see ``_render_kernels.GEO``), ``discs`` and
    ``beads`` (rows of ``DISC_COLS`` and ``BEAD_COLS`` numbers)."""
    O, R = ball.O, ball.R
    lt = np.zeros(3) if light is None else np.asarray(light, float)
    dist = math.sqrt(float(O @ O))
    sa = R / dist
    geo = np.array([O[0], O[1], O[2], float(O @ O) - R * R, 1.0 / R, 1.0 if light is None else 0.0,
                    lt[0], lt[1], lt[2], float(O @ lt), ambient, 1.0 / dist, math.sqrt(max(0.0, 1 - sa * sa)),
                    sa, LIMB_PX * 1.42], float)
    discs = np.array([[M[0], M[1], M[2], float(O @ M), R * R * cosr] for M, cosr, _ in ball.discs],
                     float).reshape(-1, _rk.DISC_COLS)
    rows = []
    for P, rb, _ in ball.beads:
        dP = math.sqrt(float(P @ P))
        sb = rb / dP
        rows.append([P[0], P[1], P[2], float(P @ P) - rb * rb, 1.0 / rb, float(P @ lt), P[0] / dP, P[1] / dP,
                     P[2] / dP, math.sqrt(max(0.0, 1 - sb * sb)), sb])
    beads = np.array(rows, float).reshape(-1, _rk.BEAD_COLS)
    return geo, discs, beads


_NO_RAYS = np.zeros((3, 0))


def _draw_ball_compiled(img, camera, tab, ball, light, ambient, offsets, box):
    """:func:`_draw_ball` by the compiled kernels (:mod:`spherevs.imaging._render_kernels`)."""
    x0, y0, x1, y1 = box
    geo, discs, beads = _ball_vectors(ball, light, ambient)
    lut = _lut(ball).astype(np.float32).astype(np.float64)
    ball_pass, ball_edges = _rk.kernels()
    n, ey, ex, flags, eshade = ball_pass(img, tab.rays_t, tab.valid, tab.reach, x0, y0, x1, y1, geo, discs,
                                         beads, lut)
    if n == 0:
        return
    ext = _extras(camera, tab)
    gen_rays = _NO_RAYS
    if ext.cam[0] == 2.0:                                          # the kernels do not lift through distortion
        gen = (flags & 1) == 0
        if gen.any():
            u = (ex[gen] + float(x0))[:, None] + offsets[:, 0]
            v = (ey[gen] + float(y0))[:, None] + offsets[:, 1]
            gen_rays = lift_uv(camera, u.ravel(), v.ravel())
    rays64, ou, ov = _rays64(camera, tab, x0 - 1, y0 - 1, x1 + 1, y1 + 1)
    ball_edges(img, x0, y0, ey, ex, flags, eshade, rays64, ou, ov, geo, discs, beads, lut, ext.cam, ext.tu,
               offsets, gen_rays, 8)


def _mean_colour(ball, light, ambient, lut, ou, ov, w, taylor_rays, fallback):
    """Weighted mean colour ``(n, C)`` of the rays at offsets ``(ou, ov)`` ``(n, K)`` (weights ``w``) from
    the pixel centres, interpolated with the second-order ray model ``taylor_rays``."""
    d0, du_, dv_, duu, dvv, duv = taylor_rays
    n, K = ou.shape
    rays = (d0[..., None] + du_[..., None] * ou + dv_[..., None] * ov + 0.5 * duu[..., None] * ou * ou
            + 0.5 * dvv[..., None] * ov * ov + duv[..., None] * ou * ov)          # (3, n, K)
    rays /= np.sqrt(np.einsum("inj,inj->nj", rays, rays))
    lab, sh, _ = _shade(rays.reshape(3, -1), ball, light, ambient)
    lab = np.maximum(lab, 1).reshape(n, K)                        # inside the cone: the ball (or a mark)
    sh = sh.reshape(n, K)
    sw = w.sum(1)
    out = np.empty((n, lut.shape[1]))
    for c in range(lut.shape[1]):
        col = np.take(lut[:, c], lab) * sh
        out[:, c] = np.where(sw > 1e-9, (col * w).sum(1) / np.maximum(sw, 1e-12), lut[1, c] * fallback)
    return out


def _silhouette_pixels(camera, ball, u, v, light, ambient, lut, centre_shade, exact, tab, slices=8):
    """Covered fraction and mean colour of the covered part of pixels (centres ``u``, ``v`` ``(n,)``,
    integer) on the silhouette of ``ball``.

    The exact float64 rays at the pixel and its 8 neighbours (the padded table of :func:`_rays64`)
    give second-order Taylor models of the
    ray field and of the cone function ``g = d . O/|O| - cos(alpha)`` (> 0 inside; derivations §2:
    ``sin(alpha) = R/|O|``) over the pixel. The coverage integrates the model of ``g`` with ``slices``
    slices across the steeper axis, each solved for its crossing (about 1e-4 px); the colour is the
    mean over the covered part, by a quadrature in depth along the normal through the centre
    (:func:`spherevs.imaging.rays.covered_depths`, 12 interpolated rays).
    """
    n = u.size
    du = np.array([-1, 0, 1, -1, 0, 1, -1, 0, 1], float)
    dv = np.array([-1, -1, -1, 0, 0, 0, 1, 1, 1], float)
    uu = (u[:, None] + du).astype(np.intp)
    vv = (v[:, None] + dv).astype(np.intp)
    rays64, ou, ov = _rays64(camera, tab, int(uu.min()), int(vv.min()), int(uu.max()) + 1, int(vv.max()) + 1)
    D = rays64[:, vv - ov, uu - ou]                                # exact float64 rays (3, n, 9)
    dist = math.sqrt(float(ball.O @ ball.O))
    sa = ball.R / dist
    g = np.einsum("i,inj->nj", ball.O / dist, D) - math.sqrt(max(0.0, 1 - sa * sa))

    def taylor(q):                                               # value, d/du, d/dv, d2/du2, d2/dv2, d2/dudv
        return (q[..., 4], 0.5 * (q[..., 5] - q[..., 3]), 0.5 * (q[..., 7] - q[..., 1]),
                q[..., 5] - 2 * q[..., 4] + q[..., 3], q[..., 7] - 2 * q[..., 4] + q[..., 1],
                0.25 * (q[..., 8] - q[..., 6] - q[..., 2] + q[..., 0]))
    g0, gu, gv, guu, gvv, guv = taylor(g)
    d0, du_, dv_, duu, dvv, duv = taylor(D)                        # (3, n) each
    gn = np.maximum(np.hypot(gu, gv), 1e-300)
    mx, my = gu / gn, gv / gn                                      # unit normal, inwards (g grows inside)
    cover = np.ones(n)
    colour = np.empty((n, lut.shape[1]))
    # the pixels the edge crosses: coverage, and the colour of the covered part
    e = np.flatnonzero(exact)
    if e.size:
        swap = np.abs(gu[e]) > np.abs(gv[e])                        # solve along the steeper axis
        ga, gb = np.where(swap, gv[e], gu[e]), np.where(swap, gu[e], gv[e])
        gaa, gbb = np.where(swap, gvv[e], guu[e]), np.where(swap, guu[e], gvv[e])
        ge0, gxy = g0[e], guv[e]
        gb_safe = np.where(gb == 0, 1e-300, gb)[:, None]
        x = (np.arange(slices) + 0.5) / slices - 0.5               # the slices' centres (slices,)
        a2 = 0.5 * gbb[:, None]
        b1 = gb[:, None] + gxy[:, None] * x                        # (n, slices)
        c0 = ge0[:, None] + ga[:, None] * x + 0.5 * gaa[:, None] * x * x
        r = -c0 / gb_safe                                          # linear root, then 2 Newton steps
        for _ in range(2):
            f = (a2 * r + b1) * r + c0
            fp = 2 * a2 * r + b1
            r = r - f / np.where(fp == 0, 1e-300, fp)
        length = np.where(b1 > 0, np.clip(0.5 - r, 0.0, 1.0), np.clip(r + 0.5, 0.0, 1.0))
        cover[e] = np.where(np.isfinite(length), length, (c0 > 0).astype(float)).sum(1) / slices
        gmm = guu[e] * mx[e] ** 2 + 2 * guv[e] * mx[e] * my[e] + gvv[e] * my[e] ** 2
        se = -ge0 / gn[e]                                          # the edge on the normal line: g = 0
        for _ in range(3):
            den = gn[e] + gmm * se
            se = se - (ge0 + gn[e] * se + 0.5 * gmm * se * se) / np.where(den == 0, 1e-300, den)
        dc = -se                                                   # depth of the centre, px
        dk, wk = covered_depths(dc, mx[e], my[e])                  # quadrature in depth along the normal
        t = dk - dc[:, None]
        colour[e] = _mean_colour(ball, light, ambient, lut, t * mx[e, None], t * my[e, None], wk,
                                 [q[:, e] for q in (d0, du_, dv_, duu, dvv, duv)], centre_shade[e])
    # the pixels just inside: box average of the shading, 2-point Gauss rule along the normal
    i = np.flatnonzero(~exact)
    if i.size:
        t = np.array([-1.0, 1.0]) / math.sqrt(12.0)                 # the depth variance over a pixel is 1/12
        colour[i] = _mean_colour(ball, light, ambient, lut, mx[i, None] * t, my[i, None] * t,
                                 np.full((i.size, 2), 0.5), [q[:, i] for q in (d0, du_, dv_, duu, dvv, duv)],
                                 centre_shade[i])
    return cover, colour



# --------------------------------------------------------------------------------------------------
# the ellipsoid (a non-spherical target)
@dataclass
class _Ell:
    O: np.ndarray                  # centre, camera frame (3,)
    Rb: float                      # bounding radius (largest semi-axis)
    M: np.ndarray                  # (3, 3) D^-1 R^T: camera-frame directions -> unit-sphere frame
    b: np.ndarray                  # (3,) M O: a ray t d is at x' = t M d - b in the unit-sphere frame
    N: np.ndarray                  # (3, 3) R D^-1: unit-sphere point -> outward normal (camera frame)
    colour: np.ndarray             # (C,) grey levels
    discs: list                    # [(unit axis in the unit-sphere frame (3,), cos(cap angle), colour)]


def _scene_ellipsoid(cMo, target, opt):
    Rc = cMo[:3, :3]
    O = cMo[:3, 3].astype(float)
    ax = np.asarray(target.semi_axes, float)
    M = (Rc / ax[None, :]).T                                       # D^-1 R^T
    discs = []
    marks = np.asarray(target.marks, float)
    radii = opt.mark_radius or default_mark_radii(target)
    if len(radii) < len(marks):
        raise ValueError(f"render.mark_radius: {len(marks)} marks need {len(marks)} radii, got {radii!r}")
    if len(opt.mark_colour) < len(marks):
        raise ValueError(f"render.mark_colour: {len(marks)} marks need {len(marks)} colours")
    r = float(target.radius)
    for i, m in enumerate(marks):
        u = m / ax
        discs.append((u / np.linalg.norm(u), math.cos(min(radii[i] / r, math.pi)),
                      _colour(opt.mark_colour[i], opt.rgb)))
    return _Ell(O, float(target.bounding_radius), M, M @ O, Rc / ax[None, :], _colour(opt.colour, opt.rgb), discs)


def _shade_ellipsoid(D, ell, light, ambient):
    """Rays ``D`` ``(3, n)`` (camera frame, float64) cast on the ellipsoid: ``label`` (0 miss, 1 surface,
    ``2 + i`` mark i) and the Lambert + ambient ``shade``, as :func:`_shade`."""
    A = ell.M @ D                                                  # ray directions, unit-sphere frame
    aa = np.einsum("in,in->n", A, A)
    ab = ell.b @ A
    bb = float(ell.b @ ell.b)
    disc = ab * ab - aa * (bb - 1.0)                              # |t A - b|^2 = 1
    sq = np.sqrt(np.maximum(disc, 0.0))
    t = (ab - sq if bb > 1.0 else ab + sq) / aa                   # the nearest hit in front (far one from inside)
    hit = (disc >= 0) & (t > 0)
    Y = t * A - ell.b[:, None]                                     # hit points on the unit sphere
    n = ell.N @ Y
    n /= np.maximum(np.sqrt(np.einsum("in,in->n", n, n)), 1e-300)
    ndotl = -np.einsum("in,in->n", n, D) if light is None else light @ n
    label = hit.astype(np.uint8)
    for i, (u, cosr, _) in enumerate(ell.discs):
        label = np.where(hit & (u @ Y >= cosr), np.uint8(2 + i), label)
    shade = ambient + (1 - ambient) * np.maximum(ndotl, 0)
    return label, shade


def _draw_ellipsoid(img, camera, tab, ell, light, ambient, n_ss):
    box = _pixel_box(camera, _sphere_bbox(camera, ell.O, ell.Rb))  # the bounding sphere's image holds it
    if box is None:
        return
    x0, y0, x1, y1 = box
    h, w = y1 - y0, x1 - x0
    D = tab.rays_t[:, y0:y1, x0:x1].reshape(3, -1).astype(np.float64)
    label, shade = _shade_ellipsoid(D, ell, light, ambient)
    valid = tab.valid[y0:y1, x0:x1]
    label = np.where(valid.ravel(), label, np.uint8(0)).reshape(h, w)
    shade = shade.reshape(h, w)
    # edge pixels: a label change in the 3 x 3 neighbourhood (the silhouette, whose pixels a straight edge
    # crosses are all caught so, and the mark borders), and the band up to LIMB_PX px inside the silhouette
    k3 = np.ones((3, 3), np.uint8)
    edge = cv2.dilate(label, k3) != cv2.erode(label, k3)
    hit = (label > 0).view(np.uint8)
    kl = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * int(math.ceil(LIMB_PX)) + 1,) * 2)
    edge |= (hit > 0) & (cv2.erode(hit, kl, borderType=cv2.BORDER_REPLICATE) == 0)
    edge &= valid
    inner = (label > 0) & ~edge
    lut = np.stack([ell.colour * 0, ell.colour] + [m[2] for m in ell.discs]).astype(np.float32)
    sub = img[y0:y1, x0:x1]
    for c in range(sub.shape[2]):
        np.copyto(sub[..., c], (np.take(lut[:, c], label) * shade).astype(np.float32), where=inner)
    ey, ex = np.nonzero(edge)
    if ey.size == 0:
        return
    offsets = supersampling_offsets(max(int(n_ss), ELLIPSOID_EDGE_SUPERSAMPLING))
    S = offsets.shape[0]
    behind = sub[ey, ex].astype(np.float64)
    C = sub.shape[2]
    cover = np.empty(ey.size)
    colour = np.empty((ey.size, C))
    step = max(1, 200_000 // S)                                   # bounded memory: about 2e5 rays at a time
    for lo in range(0, ey.size, step):
        sl = slice(lo, min(ey.size, lo + step))
        u = (ex[sl] + float(x0))[:, None] + offsets[:, 0]
        v = (ey[sl] + float(y0))[:, None] + offsets[:, 1]
        lab_s, shade_s = _shade_ellipsoid(lift_uv(camera, u.ravel(), v.ravel()), ell, light, ambient)
        n = u.shape[0]
        lab_s = lab_s.reshape(n, S)
        hit_s = lab_s > 0
        nhit = hit_s.sum(1)
        cover[sl] = nhit / S
        for c in range(C):
            col_s = (np.take(lut[:, c], lab_s.ravel()) * shade_s).reshape(n, S)
            colour[sl, c] = np.where(nhit > 0, (col_s * hit_s).sum(1) / np.maximum(nhit, 1), 0.0)
    sub[ey, ex] = cover[:, None] * colour + (1 - cover[:, None]) * behind


# --------------------------------------------------------------------------------------------------
# background
def _sin_turns(c):
    """``sin(2 pi c)`` of a float32 array ``c`` (turns), reduced to one turn first (NumPy's float32
    sine is vectorised, some 30 times faster than its float64 one)."""
    f = c - np.floor(c)
    f *= np.float32(2 * np.pi)
    return np.sin(f, out=f)


_TEXTURES: "OrderedDict[tuple, tuple]" = OrderedDict()


def _texture(seed, rgb):
    """``(per, turns, shapes, boxes)`` of the background drawn from ``seed`` (cached): the texture's
    periods (m) and phases (turns), the clutter's 24 shapes ``(kind, params, level)`` in drawing order
    and their bounding boxes (:func:`_shape_box`, ``(24, 4)``)."""
    key = (seed, bool(rgb))
    try:
        t = _TEXTURES.get(key)
    except TypeError:                                                # an unhashable seed: no cache
        key, t = None, None
    if t is not None:
        return t
    rng = np.random.default_rng(seed)
    per = rng.uniform(0.03, 0.09, 3)
    turns = rng.uniform(0, 2 * np.pi, 3) / (2 * np.pi)
    shapes = []
    for _ in range(24):
        cx, cy = rng.uniform(-0.35, 0.35, 2)
        level = _colour(rng.uniform(0.05, 0.75, 3) if rgb else [rng.uniform(0.05, 0.75)] * 3, rgb)
        if rng.random() < 0.6:                                       # a rectangle
            a, b = rng.uniform(0.005, 0.05, 2)
            th = rng.uniform(0, np.pi)
            shapes.append(("rect", (cx, cy, a, b, math.cos(th), math.sin(th)), level))
        else:                                                        # a small disc
            shapes.append(("disc", (cx, cy, rng.uniform(0.002, 0.008)), level))
    t = (per, turns, shapes, np.array([_shape_box(kind, prm) for kind, prm, _ in shapes]))
    if key is None:
        return t
    _TEXTURES[key] = t
    if len(_TEXTURES) > 32:
        _TEXTURES.popitem(last=False)
    return t


_TILE = 8
_TILE_PIXELS = {}


def _tile_pixels(h4, w4):
    """Flat indices ``(ht, wt, 64)`` of the coarse pixels of each 8 x 8 tile (clipped to the grid at its
    far edges, so some tiles repeat pixels), cached per grid size."""
    t = _TILE_PIXELS.get((h4, w4))
    if t is None:
        T = _TILE
        ht, wt = -(-h4 // T), -(-w4 // T)
        rows = np.minimum(np.arange(ht * T), h4 - 1).reshape(ht, 1, T, 1)
        cols = np.minimum(np.arange(wt * T), w4 - 1).reshape(1, wt, 1, T)
        t = (rows * w4 + cols).reshape(ht, wt, T * T)
        t.setflags(write=False)
        _TILE_PIXELS[(h4, w4)] = t
    return t


def _tile_bounds(q, tiles):
    """Smallest and largest value of ``q`` (flat coarse grid) on each tile: ``(ht, wt)`` each."""
    v = q[tiles]                                                     # (ht, wt, 64)
    return v.min(-1), v.max(-1)


def _shape_box(kind, prm):
    """Centre and half extents ``(cx, cy, ex, ey)`` of a clutter shape's bounding box on the plane (m),
    widened by 1e-6 m against rounding (it only culls)."""
    if kind == "rect":
        a, b, co, si = prm[2:]
        ex, ey = a * abs(co) + b * abs(si), a * abs(si) + b * abs(co)
    else:
        ex = ey = prm[2]
    return prm[0], prm[1], ex + 1e-6, ey + 1e-6


def _clutter(grey, x, y, on, shapes, box, h4, w4):
    """Paint the clutter ``shapes`` (bounding boxes ``box``, see :func:`_texture`) into ``grey``
    ``(h4 w4, C)``, given the plane coordinates ``x``, ``y`` of the coarse pixels (``on``: the rays that
    meet the plane). Each shape is tested only on the 8 x 8 tiles of coarse pixels whose plane
    bounding box meets its own."""
    tiles = _tile_pixels(h4, w4)
    xlo, xhi = _tile_bounds(x, tiles)
    ylo, yhi = _tile_bounds(y, tiles)
    cx, cy, ex, ey = (box[:, i, None, None] for i in range(4))
    hits = (xlo <= cx + ex) & (xhi >= cx - ex) & (ylo <= cy + ey) & (yhi >= cy - ey)   # (n, ht, wt)
    for k in np.flatnonzero(hits.any(axis=(1, 2))):                  # in drawing order
        kind, prm, level = shapes[k]
        hit = hits[k]
        cx, cy = prm[0], prm[1]
        idx = tiles[hit].ravel()
        xs, ys = x[idx] - cx, y[idx] - cy
        if kind == "rect":
            a, b, co, si = prm[2:]
            inside = (np.abs(xs * co + ys * si) <= a) & (np.abs(-xs * si + ys * co) <= b)
        else:
            inside = xs ** 2 + ys ** 2 <= prm[2] * prm[2]
        grey[idx[inside & on[idx]]] = level


def _background(camera, tab, cMo, opt, C):
    W, H = int(camera.width), int(camera.height)
    base = _colour(opt.background_colour, opt.rgb).astype(np.float32)
    if opt.background == "uniform":
        img = np.empty((H, W, C), np.float32)
        img[...] = base
        return img
    Rc, O = cMo[:3, :3], cMo[:3, 3]
    wdir = tab.coarse_rays.reshape(-1, 3) @ Rc.astype(np.float32)   # ray directions, target frame
    cam = -Rc.T @ O                                                  # camera centre, target frame
    f32 = np.float32
    with np.errstate(divide="ignore", invalid="ignore"):           # float32 throughout (1e-7 m on the plane)
        lam = f32(opt.background_distance - cam[2]) / wdir[:, 2]
    on = np.isfinite(lam) & (lam > 0)
    lam[~on] = 0
    x = wdir[:, 0] * lam
    x += f32(cam[0])
    y = wdir[:, 1] * lam
    y += f32(cam[1])
    per, turns, shapes, boxes = _texture(opt.background_seed, opt.rgb)
    tex = _sin_turns(x * f32(1 / per[0]) + f32(turns[0]))
    tex *= _sin_turns(y * f32(1 / per[1]) + f32(turns[1] + 0.25))   # the cosine
    tex *= f32(0.5 * 0.8)
    tex += f32(0.3 * 0.8) * _sin_turns((x + f32(0.6) * y) * f32(1 / per[2]) + f32(turns[2]))
    tex += f32(1.0)                                                # in [0.36, 1.64] times the mean
    tex[~on] = 1.0
    grey = tex[:, None] * base[None, :]
    h4, w4 = tab.coarse_rays.shape[:2]
    if opt.background == "cluttered":
        _clutter(grey, x, y, on, shapes, boxes, h4, w4)
    small = grey.reshape(h4, w4, C)
    big = cv2.resize(small, (w4 * 4, h4 * 4), interpolation=cv2.INTER_LINEAR)
    if big.ndim == 2:
        big = big[..., None]
    return np.ascontiguousarray(big[:H, :W])


# --------------------------------------------------------------------------------------------------
# sensor noise
#: size of the bank of standard normal samples that the sensor noise is drawn from
NOISE_BANK_SIZE = 1 << 21
_NOISE_BANK = []


def _noise_bank():
    if not _NOISE_BANK:
        bank = np.random.default_rng(0x5EED_0F_5A11).standard_normal(NOISE_BANK_SIZE, dtype=np.float32)
        bank.setflags(write=False)
        _NOISE_BANK.append(bank)
    return _NOISE_BANK[0]


def _noise_window(shape, seed, frame):
    """``(array, sign)``: the frame's noise is ``sign * array`` (see :func:`sensor_noise`)."""
    n = int(np.prod(shape))
    rng = np.random.default_rng([int(seed) % 2 ** 64, int(frame) % 2 ** 64])
    if n > NOISE_BANK_SIZE // 2:
        return rng.standard_normal(n, dtype=np.float32).reshape(shape), 1.0
    k = int(rng.integers(0, 2 * (NOISE_BANK_SIZE - n + 1)))
    return _noise_bank()[(k >> 1):(k >> 1) + n].reshape(shape), (-1.0 if k & 1 else 1.0)


def sensor_noise(shape, seed, frame=0):
    """Standard normal noise of one frame, float32, reproducible from ``(seed, frame)``.

    Drawing 3e5 normal numbers costs about 1 ms, a third of the frame budget, so the noise of a
    frame is a window of a fixed bank of :data:`NOISE_BANK_SIZE` independent standard normal
    samples (drawn once, from a fixed seed), at an offset and with a sign drawn from
    ``(seed, frame)``. Within a frame the values are independent standard normal samples. Two frames
    share samples only when their windows overlap, and then at a shift of position (the same pixels
    see the same noise only when the two offsets coincide, probability about ``1 / NOISE_BANK_SIZE``);
    nothing computed on one frame depends on it. Frames of more than half the bank's size draw
    fresh samples instead.

    Parameters
    ----------
    shape : tuple of int
        Shape of the noise array.
    seed, frame : int
        Any integers (``RenderOptions.noise_seed`` and the frame index).

    Returns
    -------
    ndarray of float32
        Of the given ``shape``.
    """
    a, sign = _noise_window(tuple(shape), seed, frame)
    return a * np.float32(sign)


# --------------------------------------------------------------------------------------------------
def _as_target(target):
    if isinstance(target, (int, float)) and not isinstance(target, bool):
        return Sphere(float(target)).validate()
    if not hasattr(target, "radius"):
        raise ValueError(f"render: expected a target (Sphere, CCTarget, SpecialSphere, Ellipsoid) or a radius, "
                         f"got {target!r}")
    return target


def _check_pose(cMo):
    M = np.asarray(cMo if isinstance(cMo, np.ndarray) else as_pose(cMo, "render: cMo", check=False), float)
    if M.shape != (4, 4) or not np.all(np.isfinite(M)):
        raise ValueError(f"render: cMo must be a finite 4x4 matrix, got shape {M.shape}")
    E = M[:3, :3] @ M[:3, :3].T
    E -= _EYE3
    if not (np.abs(E) <= _ORTHO_TOL).all():                      # np.allclose(E, I, atol=1e-6)
        raise ValueError("render: the rotation block of cMo is not orthonormal")
    return M


_EYE3 = np.eye(3)
_ORTHO_TOL = 1e-6 + 1e-5 * np.eye(3)
_CHECKED: "OrderedDict[int, object]" = OrderedDict()


def _checked(obj, check):
    """``check(obj)`` once per object (cameras and options are frozen dataclasses): later calls with
    the same object skip it."""
    if _CHECKED.get(id(obj)) is obj:
        return obj
    check(obj)
    _CHECKED[id(obj)] = obj                                       # the reference keeps the id unique
    if len(_CHECKED) > 32:
        _CHECKED.popitem(last=False)
    return obj


_DEFAULT_OPTIONS = RenderOptions()
_validate = operator.methodcaller("validate")


def render(camera, cMo, target, options=None, frame=0):
    """Image of ``target`` seen from the pose ``cMo`` by ``camera``.

    Parameters
    ----------
    camera : PerspectiveCamera, UnifiedCamera or ContourCamera (fisheye, double sphere, EUCM)
        One camera (not batched). Its ray table is computed on the first call and cached.
    cMo : array_like, shape (4, 4)
        Target (world) pose in the camera frame, metres.
    target : Sphere, CCTarget, SpecialSphere, Ellipsoid or float
        The target (a float is the radius of a plain ball, m).
    options : RenderOptions, optional
    frame : int
        Frame index, for frame-to-frame varying noise: the noise seed is ``(options.noise_seed, frame)``.

    Returns
    -------
    ndarray of uint8
        ``(H, W)`` grey, or ``(H, W, 3)`` RGB when ``options.rgb``.

    Raises
    ------
    ValueError
        Bad camera, pose, target or option (the message names the field).
    """
    opt = _checked(options or _DEFAULT_OPTIONS, _validate)
    _checked(camera, check_camera)
    target = _as_target(target)
    M = _check_pose(cMo)
    tab = tables(camera)
    C = 3 if opt.rgb else 1
    img = _background(camera, tab, M, opt, C)
    if isinstance(opt.light, str):                                # "camera": a light at the camera centre
        light = None
    else:
        light = M[:3, :3] @ np.asarray(opt.light, float)
        light /= np.linalg.norm(light)
    offsets = _offsets(opt.supersampling)
    if isinstance(target, Ellipsoid):                              # a non-spherical target, and the distractors
        objs = [_scene_ellipsoid(M, target, opt)] + [
            _Ball(_to_camera(M, d.centre), float(d.radius), _colour(d.colour, opt.rgb), [], [])
            for d in opt.distractors]
        for ob in sorted(objs, key=lambda b: -float(np.linalg.norm(b.O))):  # painter's order, far first
            if isinstance(ob, _Ell):
                _draw_ellipsoid(img, camera, tab, ob, light, float(opt.ambient), opt.supersampling)
            else:
                _draw_ball(img, camera, tab, ob, light, float(opt.ambient), offsets)
    else:
        balls = _scene_balls(M, target, opt)
        for ball in sorted(balls, key=lambda b: -float(np.linalg.norm(b.O))):   # painter's order, far first
            _draw_ball(img, camera, tab, ball, light, float(opt.ambient), offsets)
    if opt.blur_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), float(opt.blur_sigma), borderType=cv2.BORDER_REPLICATE)
        img = img.reshape(int(camera.height), int(camera.width), C)
    flat = img.reshape(img.shape[0], -1)
    if opt.noise_sigma > 0:
        noise, sign = _noise_window(flat.shape, opt.noise_seed, frame)
        flat = cv2.scaleAdd(noise, sign * float(opt.noise_sigma), flat, dst=flat)
    out = cv2.add(flat, 0.0, dtype=cv2.CV_8U)                    # round and saturate
    if not tab.all_valid:                                         # the dead zone / outside the lens field
        out.reshape(-1, C)[_extras(camera, tab).invalid] = 0
    return out.reshape(img.shape) if opt.rgb else out.reshape(img.shape[:2])


def truth(camera, cMo, target):
    """Ground truth of a rendered view, for tests and overlays.

    Returns
    -------
    dict
        ``O`` (3,) centre in the camera frame (m), ``s`` (3,) = O / R (R: ``target.radius``, the mean
        semi-axis of an ellipsoid), ``radius``, ``mark_directions``
        ``(m, 3)`` unit rays to the mark centres (surface marks, and the bead centre for an
        off-surface mark) and ``mark_pixels`` ``(m, 2)`` their projections (empty for a plain ball).
    """
    target = _as_target(target)
    M = _check_pose(cMo)
    O = M[:3, 3].copy()
    marks = getattr(target, "marks", None)
    if marks is None:
        dirs = np.zeros((0, 3))
    else:
        P = (M[:3, :3] @ np.asarray(marks, float).T).T + O
        dirs = P / np.linalg.norm(P, axis=-1, keepdims=True)
    with np.errstate(all="ignore"):
        pix = camera.project(dirs) if len(dirs) else np.zeros((0, 2))
    return {"O": O, "s": O / target.radius, "radius": float(target.radius),
            "mark_directions": dirs, "mark_pixels": pix}


@dataclass
class Scene:
    """A camera, a target and how to draw them: ``Scene(cam, target).render(cMo)``.

    Parameters
    ----------
    camera : PerspectiveCamera, UnifiedCamera or ContourCamera (fisheye, double sphere, EUCM)
    target : Sphere, CCTarget, SpecialSphere, Ellipsoid or float
    options : RenderOptions
    """

    camera: object
    target: object
    options: RenderOptions = field(default_factory=RenderOptions)

    def render(self, cMo, frame=0):
        """See :func:`render`."""
        return render(self.camera, cMo, self.target, self.options, frame)

    def truth(self, cMo):
        """See :func:`truth`."""
        return truth(self.camera, cMo, self.target)
