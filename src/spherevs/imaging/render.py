"""Ray-casting renderer: images of a (marked) ball, or of an ellipsoid, for every central camera model.

Each pixel's ray is the exact lift of its centre (``camera.lift``, cached per camera in
:func:`spherevs.imaging.rays.tables`); it is intersected with the sphere analytically, so the image is
exact for perspective, unified (xi, phi, dead zone) and Kannala-Brandt fisheye cameras alike. Work is
restricted to the bounding box of the ball's image. Anti-aliasing is a box filter (what a sensor
pixel integrates): on the ball's silhouette the covered fraction of each pixel comes from a local
second-order model of the exact cone function (about 1e-4 px) and the colour of the covered part from
a quadrature in depth; pixels up to ``LIMB_PX`` px inside the silhouette, where the shading varies
fast, are averaged over the pixel; mark borders (and beads) are supersampled on an ``n x n`` rotated
grid of exactly lifted rays.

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
  levels, seeded), then 8-bit quantisation. Pixels that see nothing (the unified camera's dead zone,
  beyond the fisheye's field) are black.

Output: ``uint8``, ``(H, W)`` grey (luma 0.299 R + 0.587 G + 0.114 B of the colours) or ``(H, W, 3)``
in **RGB** order (convert with ``cv2.cvtColor(img, cv2.COLOR_RGB2BGR)`` before ``cv2.imwrite``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..cameras import FisheyeCamera
from ..projection import contour_on_sphere, min_msz_on_contour, pixel_moments
from ..targets import Ellipsoid, Sphere
from .rays import check_camera, covered_depths, lift_uv, tables

__all__ = ["RenderOptions", "Distractor", "Scene", "render", "truth", "default_mark_radii",
           "BACKGROUNDS", "supersampling_offsets"]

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
        Seed of the noise; frame ``k`` of a sequence uses the seed ``(noise_seed, k)``.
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
    if isinstance(camera, FisheyeCamera):
        beta = math.acos(max(-1.0, min(1.0, C[2] / dist)))
        if beta + math.asin(r / dist) >= camera.theta_max - 1e-6:
            return "full"
    elif float(min_msz_on_contour(C, r)) + camera.xi <= 1e-6:
        return "full"
    elif not camera.distorted:                                    # the image is the conic of eq (12)
        g = pixel_moments(C, r, camera)
        hu, hv = 2 * math.sqrt(max(g[2], 0.0)), 2 * math.sqrt(max(g[4], 0.0))
        if not (math.isfinite(hu) and math.isfinite(hv) and math.isfinite(g[0]) and math.isfinite(g[1])):
            return "full"
        return _clip_box(g[0] - hu, g[1] - hv, g[0] + hu, g[1] + hv, pad, W, H)
    return _contour_box(camera, C, r, pad, W, H)


def _contour_box(camera, C, r, pad, W, H):
    pts = camera.project(contour_on_sphere(C, r, 64))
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

    Rays at the pixel and its 8 neighbours (exact float64 lifts where ``exact``, the pixels the edge
    may cross; the float32 table elsewhere) give second-order Taylor models of the
    ray field and of the cone function ``g = d . O/|O| - cos(alpha)`` (> 0 inside; SPEC 2:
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
    Hh, Ww = tab.valid.shape
    flat = tab.rays_t.reshape(3, -1)                               # table rays for the inner limb pixels,
    D = np.take(flat, (np.clip(vv, 0, Hh - 1) * Ww + np.clip(uu, 0, Ww - 1)).ravel(), axis=1)
    D = D.astype(np.float64).reshape(3, n, 9)
    if exact.any():                                                # exact float64 ones where the edge is
        D[:, exact] = lift_uv(camera, uu[exact].ravel().astype(float),
                              vv[exact].ravel().astype(float)).reshape(3, -1, 9)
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
        total = np.zeros(e.size)
        gb_safe = np.where(gb == 0, 1e-300, gb)
        for k in range(slices):
            x = (k + 0.5) / slices - 0.5
            a2 = 0.5 * gbb
            b1 = gb + gxy * x
            c0 = ge0 + ga * x + 0.5 * gaa * x * x
            r = -c0 / gb_safe                                      # linear root, then 2 Newton steps
            for _ in range(2):
                f = (a2 * r + b1) * r + c0
                fp = 2 * a2 * r + b1
                r = r - f / np.where(fp == 0, 1e-300, fp)
            length = np.where(b1 > 0, np.clip(0.5 - r, 0.0, 1.0), np.clip(r + 0.5, 0.0, 1.0))
            total += np.where(np.isfinite(length), length, (c0 > 0).astype(float))
        cover[e] = total / slices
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
    wz = wdir[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = (opt.background_distance - cam[2]) / wz
    on = np.isfinite(lam) & (lam > 0)
    lam = np.where(on, lam, 0)
    x = cam[0] + lam * wdir[:, 0]
    y = cam[1] + lam * wdir[:, 1]
    rng = np.random.default_rng(opt.background_seed)
    per = rng.uniform(0.03, 0.09, 3)
    ph = rng.uniform(0, 2 * np.pi, 3)
    tex = (0.5 * np.sin(2 * np.pi * x / per[0] + ph[0]) * np.cos(2 * np.pi * y / per[1] + ph[1])
           + 0.3 * np.sin(2 * np.pi * (x + 0.6 * y) / per[2] + ph[2]))
    val = 1.0 + 0.8 * tex                                            # in [0.36, 1.64] times the mean
    grey = np.where(on, val, 1.0)[:, None] * base[None, :]
    if opt.background == "cluttered":
        for _ in range(24):
            cx, cy = rng.uniform(-0.35, 0.35, 2)
            level = _colour(rng.uniform(0.05, 0.75, 3) if opt.rgb else [rng.uniform(0.05, 0.75)] * 3, opt.rgb)
            if rng.random() < 0.6:                                   # a rectangle
                a, b = rng.uniform(0.005, 0.05, 2)
                th = rng.uniform(0, np.pi)
                c, s = math.cos(th), math.sin(th)
                px_, py_ = (x - cx) * c + (y - cy) * s, -(x - cx) * s + (y - cy) * c
                inside = on & (np.abs(px_) <= a) & (np.abs(py_) <= b)
            else:                                                    # a small disc
                rr = rng.uniform(0.002, 0.008)
                inside = on & ((x - cx) ** 2 + (y - cy) ** 2 <= rr * rr)
            grey[inside] = level
    h4, w4 = tab.coarse_rays.shape[:2]
    small = grey.reshape(h4, w4, C).astype(np.float32)
    big = cv2.resize(small, (w4 * 4, h4 * 4), interpolation=cv2.INTER_LINEAR)
    if big.ndim == 2:
        big = big[..., None]
    return np.ascontiguousarray(big[:H, :W])


# --------------------------------------------------------------------------------------------------
def _as_target(target):
    if isinstance(target, (int, float)) and not isinstance(target, bool):
        return Sphere(float(target)).validate()
    if not hasattr(target, "radius"):
        raise ValueError(f"render: expected a target (Sphere, CCTarget, SpecialSphere, Ellipsoid) or a radius, "
                         f"got {target!r}")
    return target


def _check_pose(cMo):
    M = np.asarray(cMo, float)
    if M.shape != (4, 4) or not np.all(np.isfinite(M)):
        raise ValueError(f"render: cMo must be a finite 4x4 matrix, got shape {M.shape}")
    if not np.allclose(M[:3, :3] @ M[:3, :3].T, np.eye(3), atol=1e-6):
        raise ValueError("render: the rotation block of cMo is not orthonormal")
    return M


def render(camera, cMo, target, options=None, frame=0):
    """Image of ``target`` seen from the pose ``cMo`` by ``camera``.

    Parameters
    ----------
    camera : PerspectiveCamera, UnifiedCamera or FisheyeCamera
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
    opt = (options or RenderOptions()).validate()
    check_camera(camera)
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
    offsets = supersampling_offsets(opt.supersampling)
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
    if opt.noise_sigma > 0:
        cv2.setRNGSeed((int(opt.noise_seed) * 1000003 + int(frame)) % (2 ** 31 - 1))
        noise = np.empty((img.shape[0], img.shape[1] * C), np.float32)
        cv2.randn(noise, 0.0, float(opt.noise_sigma))
        img += noise.reshape(img.shape)
    if not tab.all_valid:
        img[~tab.valid] = 0.0                                     # the dead zone / outside the lens field
    out = cv2.add(img.reshape(img.shape[0], -1), 0.0, dtype=cv2.CV_8U)   # round and saturate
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
    camera : PerspectiveCamera, UnifiedCamera or FisheyeCamera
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
