"""Cluttered test scenes with known truth, and the detection table (``python -m spherevs.imaging.scenes [N|A:B] [--lost]``:
N seeds per type and renderer (0 to N-1; ``A:B``: seeds A to B-1); ``--lost`` lists the scenes not found and why).

Each scene is one image of a plain ball of radius ``R`` with its true ``s = O/R`` and the true
fraction of its limb hidden by objects in front of it. Three renderers:

* ``"render"``: the project's :func:`spherevs.imaging.render.render` (every camera model) composed
  with objects drawn here: behind the ball, through the ball's coverage ``alpha`` (a render of a
  white ball, ambient 1, on black), ``out = full + beta ((1 - alpha) C - (full - ball))`` where
  ``full`` is the render over its background, ``ball`` the render over black and ``beta``, ``C`` the
  object's coverage and colour (so the ball's anti-aliased edge is kept exactly); in front of it,
  ``out = gamma C + (1 - gamma) out``. Objects are anti-aliased OpenCV polygons and Gaussian blobs.
* ``"raycast"``: an independent, differently written ray-caster (:func:`raycast`): a perspective
  camera, a textured back wall, boxes and vertical cylinders and the ball, Lambert shading with a
  directional light, ambient term and cast shadows; one ray per pixel centre, then 16 x 16 rays on
  every pixel whose neighbourhood sees more than one surface or texture cell.
* ``"mujoco"`` (optional, ``pip install mujoco``; ``MUJOCO_GL=egl``): MuJoCo's offscreen renderer
  of a lit room with boxes, cylinders and shadows; sphere drawn with 256 x 128 slices; fovy camera,
  principal point ``((W - 1)/2, (H - 1)/2)``, rows top-down after the vertical flip (issue 12 item 4).

Scene types (:data:`SCENE_TYPES`): ``clutter``, ``textured``, ``soft_blob``, ``touching``,
``occluded`` (20-40 % of the limb hidden), ``uneven_light``, ``coloured``, ``blur``, ``fisheye``,
``catadioptric``. Sensor noise sigma = 1.5 grey levels everywhere.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..cameras import FisheyeCamera, PerspectiveCamera, UnifiedCamera
from .limb import limb_directions
from .measure import MeasureOptions, measure
from .render import RenderOptions, render

__all__ = ["limb_timings", "SCENE_TYPES", "RAYCAST_TYPES", "RENDERERS", "TestScene", "make_scene", "raycast", "evaluate",
           "detection_table", "lost_scenes", "scene_set", "relative",
           "scene_cameras"]

SCENE_TYPES = ("clutter", "textured", "soft_blob", "touching", "occluded", "uneven_light", "coloured", "blur",
               "fisheye", "catadioptric")
#: scene types of the ray-caster and of MuJoCo (perspective cameras)
RAYCAST_TYPES = ("clutter", "touching", "occluded", "uneven_light", "coloured")
RENDERERS = ("render", "raycast", "mujoco")
R = 0.02
NOISE = 1.5


def scene_cameras():
    """The cameras of the scenes: ``{"perspective", "fisheye", "catadioptric"}``, 640 x 480."""
    return {"perspective": PerspectiveCamera(600.0, 600.0, 320.0, 240.0),
            "fisheye": FisheyeCamera(300.0, 300.0, 320.0, 240.0, k1=-0.03, k2=0.002),
            "catadioptric": UnifiedCamera(300.0, 300.0, 320.0, 240.0, xi=1.0, phi=2.0, dead_zone_radius=30.0)}


@dataclass
class TestScene:
    """One test image and its truth.

    Attributes
    ----------
    kind, renderer : str
    image : ndarray (H, W) or (H, W, 3) uint8
    camera : camera model
    s : ndarray (3,)
        True ``O / R``.
    hidden : float
        True fraction of the limb hidden by objects in front of the ball.
    options : MeasureOptions
        What a user would tell the measurement (the optics' known blur).
    seed : int
    """

    __test__ = False
    kind: str
    renderer: str
    image: np.ndarray
    camera: object
    s: np.ndarray
    hidden: float = 0.0
    options: MeasureOptions = field(default_factory=MeasureOptions)
    seed: int = 0


# --------------------------------------------------------------------------------------------------
# composition over the project's renderer
def _pose(camera, rng, diam=(50.0, 140.0), margin=40.0):
    """A ball pose ``cMo`` (identity rotation) at a random place, ``diam`` px across (about)."""
    W, H = camera.width, camera.height
    for _ in range(100):
        d = rng.uniform(*diam)
        uv = np.array([rng.uniform(margin + d / 2, W - margin - d / 2), rng.uniform(margin + d / 2, H - margin - d / 2)])
        ray = camera.lift(uv)
        da = float(np.linalg.norm(camera.lift(uv + (1.0, 0.0)) - ray))
        dist = R / math.sin(0.5 * d * da)
        M = np.eye(4)
        M[:3, 3] = ray * dist
        lim = camera.project(limb_directions(M[:3, 3] / R, 64) * 1.0)
        if np.all(np.isfinite(lim)) and lim[:, 0].min() > margin and lim[:, 1].min() > margin and \
                lim[:, 0].max() < W - margin and lim[:, 1].max() < H - margin and \
                (not isinstance(camera, UnifiedCamera) or camera.dead_zone_radius == 0 or
                 np.hypot(lim[:, 0] - camera.u0, lim[:, 1] - camera.v0).min() > camera.dead_zone_radius + margin):
            return M
    raise RuntimeError("scenes: no pose found")


def _ball_geometry(camera, s):
    """Image centre (the projection of ``s``), limb pixels (256, 2) and mean radius, px."""
    c = camera.project(s)
    lim = camera.project(limb_directions(s, 256))
    return c, lim, float(np.mean(np.linalg.norm(lim - c, axis=1)))


def _poly_mask(shape, pts):
    """Anti-aliased coverage (float32 in [0, 1]) of the polygon ``pts`` (k, 2), px."""
    m = np.zeros(shape, np.uint8)
    cv2.fillPoly(m, [np.round(np.asarray(pts) * 16).astype(np.int32)], 255, cv2.LINE_AA, shift=4)
    return m.astype(np.float32) / 255.0


def _rect(c, u, half_len, half_wid):
    u = np.asarray(u, float) / np.linalg.norm(u)
    v = np.array([-u[1], u[0]])
    c = np.asarray(c, float)
    return np.array([c - half_len * u - half_wid * v, c + half_len * u - half_wid * v,
                     c + half_len * u + half_wid * v, c - half_len * u + half_wid * v])


def _layer(shape, C, colour):
    col = np.asarray(colour, np.float32) * 255.0
    return col if C == 3 else np.float32(col.mean() if col.ndim else col)


def _behind(out, full, ball, alpha, beta, colour):
    """Put an object (coverage ``beta``, colour ``colour``: grey or RGB, or an image) behind the ball."""
    b = beta[..., None] if out.ndim == 3 else beta
    a = alpha[..., None] if out.ndim == 3 else alpha
    out += b * ((1.0 - a) * colour - (full - ball))
    full += b * ((1.0 - a) * colour - (full - ball))     # later objects go over this one
    return out


def _front(out, gamma, colour):
    g = gamma[..., None] if out.ndim == 3 else gamma
    out *= 1.0 - g
    out += g * colour
    return out


def _colour(rng, rgb, lo=0.05, hi=0.95):
    c = rng.uniform(lo, hi, 3) if rgb else np.full(3, rng.uniform(lo, hi))
    return c.astype(np.float32) * 255.0 if rgb else np.float32(c[0] * 255.0)


def _clutter_objects(shape, rng, c, r, n, rgb, keep_out=4.0):
    """``n`` objects (coverage, colour) away from the disc ``(c, r + keep_out)``: rectangles, bars,
    elongated ellipses, some brighter than the ball."""
    H, W = shape
    objs = []
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    dist = np.hypot(xx - c[0], yy - c[1])
    tries = 0
    while len(objs) < n and tries < 10 * n:
        tries += 1
        kind = rng.integers(3)
        p = np.array([rng.uniform(0, W), rng.uniform(0, H)])
        if kind == 0:
            m = _poly_mask((H, W), _rect(p, rng.normal(size=2), rng.uniform(10, 80), rng.uniform(5, 40)))
        elif kind == 1:
            m = _poly_mask((H, W), _rect(p, rng.normal(size=2), rng.uniform(40, 200), rng.uniform(1.5, 4)))
        else:
            m = np.zeros((H, W), np.uint8)                      # an elongated ellipse (a flat disc seen
            a = rng.uniform(5, 30)                               # face-on would be a ball look-alike)
            cv2.ellipse(m, tuple(int(round(v * 16)) for v in p), (int(a * 16), int(a * rng.uniform(0.25, 0.6) * 16)),
                        float(rng.uniform(0, 180)), 0, 360, 255, -1, cv2.LINE_AA, shift=4)
            m = m.astype(np.float32) / 255.0
        if np.any(m[dist < r + keep_out] > 0):
            continue
        objs.append((m, _colour(rng, rgb)))
    return objs


def _gain(shape, rng):
    """A smooth multiplicative illumination field (0.55 to 1.35)."""
    H, W = shape
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    a = rng.uniform(0, 2 * np.pi)
    t = ((xx - W / 2) * math.cos(a) + (yy - H / 2) * math.sin(a)) / (0.5 * math.hypot(W, H))
    return (0.95 + 0.4 * t).astype(np.float32)


def _finish_image(out, rng, blur=0.0):
    if blur > 0:
        out = cv2.GaussianBlur(out, (0, 0), blur, borderType=cv2.BORDER_REPLICATE)
    out = out + rng.normal(0.0, NOISE, out.shape).astype(np.float32)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def _make_render(kind, seed):
    rng = np.random.default_rng(1000 + SCENE_TYPES.index(kind) * 7919 + seed)
    cams = scene_cameras()
    camera = cams["fisheye" if kind == "fisheye" else "catadioptric" if kind == "catadioptric" else "perspective"]
    rgb = kind == "coloured"
    M = _pose(camera, rng)
    s = M[:3, 3] / R
    bgname = "textured" if kind == "textured" else "cluttered"
    colour = tuple(rng.uniform(0.2, 1.0, 3)) if rgb else (0.92,) * 3
    light = "camera"
    ambient = 0.6
    if kind == "uneven_light":
        light, ambient = (float(rng.uniform(-1.5, 1.5)), float(rng.uniform(-1.5, 1.5)), -1.0), 0.3
    bgc = tuple(rng.uniform(0.1, 0.45, 3)) if rgb else (0.12, 0.12, 0.12)
    base = RenderOptions(rgb=rgb, colour=colour, ambient=ambient, light=light, background=bgname,
                         background_colour=bgc, background_seed=seed)
    full = render(camera, M, R, base).astype(np.float32)
    ball = render(camera, M, R, RenderOptions(rgb=rgb, colour=colour, ambient=ambient, light=light,
                                              background_colour=(0.0, 0.0, 0.0))).astype(np.float32)
    alpha = render(camera, M, R, RenderOptions(colour=(1.0, 1.0, 1.0), ambient=1.0,
                                               background_colour=(0.0, 0.0, 0.0))).astype(np.float32) / 255.0
    H, W = alpha.shape
    c, lim, r = _ball_geometry(camera, s)
    out = full.copy()
    hidden = 0.0
    opts = MeasureOptions(limb=True)
    n_obj = 0 if kind == "textured" else int(rng.integers(4, 9))
    for m, col in _clutter_objects((H, W), rng, c, r, n_obj, rgb):
        _behind(out, full, ball, alpha, m, col)
    if kind == "soft_blob":                                     # a soft bright blob beside the ball
        a = rng.uniform(0, 2 * np.pi)
        sig = rng.uniform(0.3, 0.7) * r
        p = c + (r + rng.uniform(0.5, 1.5) * sig) * np.array([math.cos(a), math.sin(a)])
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
        g = np.exp(-((xx - p[0]) ** 2 + (yy - p[1]) ** 2) / (2 * sig * sig)).astype(np.float32)
        _behind(out, full, ball, alpha, g * rng.uniform(0.7, 1.0), np.float32(255.0))
    if kind == "touching":                                      # a shaded cylinder touching the silhouette
        a = rng.uniform(0, 2 * np.pi)
        u = np.array([math.cos(a), math.sin(a)])
        wd = rng.uniform(0.25, 0.6) * r
        centre = c + (r + wd) * u                                # its near side touches the limb
        m = _poly_mask((H, W), _rect(centre, [-u[1], u[0]], 4 * r, wd))
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
        across = ((xx - centre[0]) * u[0] + (yy - centre[1]) * u[1]) / wd
        shade = (0.35 + 0.6 * np.sqrt(np.clip(1 - across ** 2, 0, 1))) * 255.0 * rng.uniform(0.6, 1.0)
        _behind(out, full, ball, alpha, m, shade[..., None] if rgb else shade)
    if kind == "occluded":                                      # a bar in front hiding 20-40 % of the limb
        frac = rng.uniform(0.2, 0.4)
        h = r * math.cos(math.pi * frac)
        a = rng.uniform(0, 2 * np.pi)
        u = np.array([math.cos(a), math.sin(a)])
        m = _poly_mask((H, W), _rect(c + (h + 2 * r) * u, u, 2 * r, 3 * r))
        _front(out, m, _colour(rng, rgb, 0.05, 0.6))
        iu = np.clip(np.rint(lim[:, 0]).astype(int), 0, W - 1)
        iv = np.clip(np.rint(lim[:, 1]).astype(int), 0, H - 1)
        hidden = float(np.mean(m[iv, iu] > 0.5))
    if kind == "uneven_light":
        out *= _gain((H, W), rng)[..., None] if rgb else _gain((H, W), rng)
    blur = 0.0
    if kind == "blur":
        blur = float(rng.uniform(1.0, 2.0))
        opts = MeasureOptions(limb=True, psf_sigma=blur)
    img = _finish_image(out, rng, blur)
    if not (isinstance(camera, PerspectiveCamera)) and kind in ("fisheye", "catadioptric"):
        from .rays import tables
        tab = tables(camera)
        img = img.copy()
        img[~tab.valid] = 0
    return TestScene(kind, "render", img, camera, s, hidden, opts, seed)


# --------------------------------------------------------------------------------------------------
# an independent ray-caster
def _hit_sphere(o, d, c, r):
    oc = o - c
    b = np.einsum("ij,ij->i", d, oc)
    disc = b * b - (np.einsum("ij,ij->i", oc, oc) - r * r)
    t = -b - np.sqrt(np.maximum(disc, 0.0))
    return np.where((disc > 0) & (t > 1e-9), t, np.inf)


def _hit_box(o, d, lo, hi):
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / np.where(d == 0, 1e-300, d)
        t1 = (lo - o) * inv
        t2 = (hi - o) * inv
    tmin = np.max(np.minimum(t1, t2), axis=-1)
    tmax = np.min(np.maximum(t1, t2), axis=-1)
    return np.where((tmax >= tmin) & (tmin > 1e-9), tmin, np.inf)


def _hit_cylinder(o, d, c, r, y0, y1):
    """Vertical (y axis) cylinder of axis through ``c`` (x, z), radius ``r``, ``y0 <= y <= y1``; side only."""
    ox, oz = o[..., 0] - c[0], o[..., 2] - c[1]
    dx, dz = d[..., 0], d[..., 2]
    a = dx * dx + dz * dz
    b = ox * dx + oz * dz
    cc = ox * ox + oz * oz - r * r
    disc = b * b - a * cc
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
    y = o[..., 1] + t * d[..., 1]
    return np.where((disc > 0) & (a > 0) & (t > 1e-9) & (y >= y0) & (y <= y1), t, np.inf)


def raycast(camera, world, light=(0.4, -0.8, -0.6), ambient=0.35, edge_samples=16):
    """Render ``world`` with an independent ray-caster (perspective camera at the origin looking down +z,
    y down, as the camera frame).

    Parameters
    ----------
    camera : PerspectiveCamera
    world : dict
        ``ball``: (centre (3,), radius, albedo (3,)); ``boxes``: list of (lo (3,), hi (3,), albedo (3,));
        ``cylinders``: list of ((x, z), radius, y0, y1, albedo (3,)); ``wall``: z of the textured back wall
        (``wall_albedo``: a plain wall of this albedo instead).
    light : tuple
        Direction towards the distant light (camera frame).
    ambient : float
    edge_samples : int
        ``n``: the ``n x n`` rays of the pixels near the ball's silhouette (``ceil(n/4)`` squared near
        the other surface or texture boundaries).

    Returns
    -------
    ndarray (H, W, 3) float32, RGB in [0, 255]
    """
    W, H = int(camera.width), int(camera.height)
    L = np.asarray(light, float)
    L = L / np.linalg.norm(L)

    def shade(uv):
        d = camera.lift(uv)                                      # (k, 3) unit rays
        o = np.zeros_like(d)
        ts = [np.full(len(d), float(world["wall"]) / np.maximum(d[:, 2], 1e-9))]
        kinds = [0]
        bc, br, _ = world["ball"]
        ts.append(_hit_sphere(o, d, np.asarray(bc, float), br))
        kinds.append(1)
        for lo, hi, _ in world.get("boxes", []):
            ts.append(_hit_box(o, d, np.asarray(lo, float), np.asarray(hi, float)))
            kinds.append(2)
        for cxz, cr, y0, y1, _ in world.get("cylinders", []):
            ts.append(_hit_cylinder(o, d, cxz, cr, y0, y1))
            kinds.append(3)
        T = np.stack(ts, 1)
        k = np.argmin(T, 1)
        t = T[np.arange(len(d)), k]
        P = d * t[:, None]
        N = np.zeros_like(P)
        alb = np.zeros_like(P)
        cell = np.zeros(len(d), np.int64)
        N[k == 0] = (0.0, 0.0, -1.0)
        wall = k == 0
        tex = 0.5 + 0.25 * np.sin(P[wall, 0] * 90) * np.cos(P[wall, 1] * 70)
        chk = (np.floor(P[wall, 0] / 0.03) + np.floor(P[wall, 1] / 0.03)) % 2
        alb[wall] = (np.where(chk, 0.25, 0.12) * (0.6 + 0.8 * tex))[:, None] * np.array([0.9, 1.0, 0.8])
        if "wall_albedo" in world:                               # a plain wall
            alb[wall] = world["wall_albedo"]
            chk[:] = 0
        cell[wall] = 10 + chk.astype(np.int64)
        ball = k == 1
        N[ball] = (P[ball] - np.asarray(bc)) / br
        alb[ball] = world["ball"][2]
        cell[ball] = 1
        j = 2
        for i, (lo, hi, ab) in enumerate(world.get("boxes", [])):
            sel = k == j
            lo, hi = np.asarray(lo, float), np.asarray(hi, float)
            q = P[sel]
            dl, dh = np.abs(q - lo), np.abs(q - hi)
            dmin = np.minimum(dl, dh)
            ax = np.argmin(dmin, 1)
            n = np.zeros_like(q)
            n[np.arange(len(q)), ax] = np.where(dl[np.arange(len(q)), ax] < dh[np.arange(len(q)), ax], -1.0, 1.0)
            N[sel] = n
            alb[sel] = ab
            cell[sel] = 100 + i * 10 + ax
            j += 1
        for i, (cxz, cr, y0, y1, ab) in enumerate(world.get("cylinders", [])):
            sel = k == j
            q = P[sel]
            n = np.stack([q[:, 0] - cxz[0], np.zeros(len(q)), q[:, 2] - cxz[1]], 1) / cr
            N[sel] = n
            alb[sel] = ab
            cell[sel] = 200 + i
            j += 1
        lam = np.clip(N @ L, 0.0, None)
        # cast shadows: is the light hidden from P?
        lit = lam > 0
        if lit.any():
            Ps = P[lit] + 1e-6 * N[lit]
            Ld = np.broadcast_to(L, Ps.shape)
            blocked = np.isfinite(_hit_sphere(Ps, Ld, np.asarray(bc, float), br)) & (k[lit] != 1)
            for lo, hi, _ in world.get("boxes", []):
                blocked |= np.isfinite(_hit_box(Ps, Ld, np.asarray(lo, float), np.asarray(hi, float)))
            for cxz, cr, y0, y1, _ in world.get("cylinders", []):
                blocked |= np.isfinite(_hit_cylinder(Ps, Ld, cxz, cr, y0, y1))
            lam[np.flatnonzero(lit)[blocked]] = 0.0
        col = alb * (ambient + (1 - ambient) * lam)[:, None] * 255.0
        return col, cell

    v, u = np.mgrid[0:H, 0:W].astype(float)
    col, cell = shade(np.stack([u.ravel(), v.ravel()], 1))
    img = col.reshape(H, W, 3)
    cell = cell.reshape(H, W).astype(np.float32)
    box = np.ones((5, 5), np.uint8)
    edge = cv2.dilate(cell, box) != cv2.erode(cell, box)
    ball = (cell == 1).astype(np.uint8)
    limb = cv2.dilate(ball, box) != cv2.erode(ball, box)        # the ball's silhouette: the truth's edge
    # n x n rays on the ball's limb; the other boundaries (clutter, the wall's texture) need only
    # anti-aliasing, with ceil(n / 4) x ceil(n / 4) rays
    for sel, n in ((limb, edge_samples), (edge & ~limb, max(1, -(-edge_samples // 4)))):
        ey, ex = np.nonzero(sel)
        if len(ey) == 0:
            continue
        off = (np.arange(n) + 0.5) / n - 0.5
        ou, ov = np.meshgrid(off, off)
        uv = np.stack([(ex[:, None] + ou.ravel()[None, :]).ravel(),
                       (ey[:, None] + ov.ravel()[None, :]).ravel()], 1)
        per = max(1, (1 << 19) // (n * n))                      # pixels per block: bounded memory
        for a in range(0, len(ey), per):
            c2, _ = shade(uv[a * n * n:(a + per) * n * n])
            img[ey[a:a + per], ex[a:a + per]] = c2.reshape(-1, n * n, 3).mean(1)
    return img.astype(np.float32)


def _make_raycast(kind, seed):
    rng = np.random.default_rng(5000 + SCENE_TYPES.index(kind) * 7919 + seed)
    camera = scene_cameras()["perspective"]
    M = _pose(camera, rng)
    O = M[:3, 3]
    s = O / R
    rgb = kind == "coloured"
    albedo = tuple(rng.uniform(0.3, 1.0, 3)) if rgb else (0.9, 0.9, 0.9)
    wall = float(O[2] + rng.uniform(0.05, 0.2))
    world = {"ball": (O, R, np.asarray(albedo)), "boxes": [], "cylinders": [], "wall": wall}
    _, _, rpx = _ball_geometry(camera, s)
    # clutter: boxes and cylinders behind the ball, away from its line of sight
    for _ in range(int(rng.integers(3, 7))):
        for _ in range(20):
            z = rng.uniform(O[2] + 2 * R, wall - 0.005)
            x, y = rng.uniform(-0.6, 0.6) * z, rng.uniform(-0.45, 0.45) * z
            half = rng.uniform(0.005, 0.03, 3)
            dirs = camera.lift(camera.project(np.array([[x, y, z]])))[0]
            ang = math.acos(min(1.0, float(dirs @ (O / np.linalg.norm(O)))))
            if ang > math.asin(R / np.linalg.norm(O)) * 1.2 + np.linalg.norm(half) / z:
                world["boxes"].append((np.array([x, y, z]) - half, np.array([x, y, z]) + half,
                                       rng.uniform(0.1, 1.0, 3) if rgb else np.full(3, rng.uniform(0.1, 1.0))))
                break
    hidden = 0.0
    light = (float(rng.uniform(-0.5, 0.5)), float(rng.uniform(-0.5, 0.5)), -1.0)
    ambient = 0.5
    if kind == "uneven_light":
        light, ambient = (float(rng.uniform(-1.5, 1.5)), float(rng.uniform(-1.5, 1.5)), -0.6), 0.25
    if kind == "touching":                                       # a cylinder just behind, touching in the image
        a = rng.uniform(0, 2 * np.pi)
        zc = O[2] + R * rng.uniform(1.5, 3.0)
        rc = R * rng.uniform(0.3, 0.6)
        # axis direction in the image: vertical; place it sideways so that its silhouette meets the ball's
        side = 1.0 if math.cos(a) >= 0 else -1.0
        xc = (O[0] / O[2] + side * (math.asin(R / np.linalg.norm(O)) * 1.0)) * zc + side * rc * 0.9
        world["cylinders"].append(((xc, zc), rc, O[1] - 0.3, O[1] + 0.3, np.full(3, rng.uniform(0.6, 0.95))))
    if kind == "occluded":                                       # a box in front hiding 20-40 % of the limb
        frac = rng.uniform(0.2, 0.4)
        a = rng.uniform(0, 2 * np.pi)
        zf = O[2] * rng.uniform(0.5, 0.8)
        h = R * math.cos(math.pi * frac)
        edge = O + h * np.array([math.cos(a), math.sin(a), 0.0])    # the box's edge, in the ball's plane
        u = np.array([math.cos(a), math.sin(a), 0.0])
        e = edge * zf / O[2]                                     # seen from the camera: same image line
        far = e + u * 0.2 * zf / O[2]
        lo = np.minimum(e, far) - np.abs(np.array([-u[1], u[0], 0.0])) * 0.2 * zf / O[2]
        hi = np.maximum(e, far) + np.abs(np.array([-u[1], u[0], 0.0])) * 0.2 * zf / O[2]
        # an axis-aligned box cannot be rotated: use a big slab beyond a half-plane x' > h instead,
        # approximated by a box for a = 0, 90, 180, 270 degrees
        q = int(np.round(a / (np.pi / 2))) % 4
        u = np.array([[1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]][q], float)
        edge = O + h * u
        e = edge * zf / O[2]
        big = 0.5 * zf / O[2]
        lo = np.where(u > 0, e, np.where(u < 0, e - big, e - big))
        hi = np.where(u > 0, e + big, np.where(u < 0, e, e + big))
        lo[2], hi[2] = zf - 0.01, zf + 0.01
        world["boxes"].append((lo, hi, rng.uniform(0.05, 0.5, 3) if rgb else np.full(3, rng.uniform(0.05, 0.5))))
    img = raycast(camera, world, light=light, ambient=ambient)
    if kind == "occluded":
        lim = camera.project(limb_directions(s, 256))
        d = camera.lift(lim)
        lo, hi, _ = world["boxes"][-1]
        hidden = float(np.mean(np.isfinite(_hit_box(np.zeros_like(d), d, lo, hi))))
    if kind == "uneven_light":
        img *= _gain(img.shape[:2], rng)[..., None]
    out = _finish_image(img if rgb else img @ np.array([0.299, 0.587, 0.114], np.float32), rng)
    return TestScene(kind, "raycast", out, camera, s, hidden, MeasureOptions(limb=True), seed)


# --------------------------------------------------------------------------------------------------
_MJ_RENDERER = {}


def _mujoco_renders():
    from .mujoco_render import mujoco_available       # the one check: MuJoCo imports and draws offscreen
    return mujoco_available()[0]


def _make_mujoco(kind, seed):
    """A MuJoCo scene: camera at the origin with MuJoCo's axes ``xyaxes = (1 0 0, 0 -1 0)`` (it looks
    down its -z, i.e. our +z; rows top-down), fovy from ``f``, principal point ``((W-1)/2, (H-1)/2)``;
    a room (back wall, floor), boxes and cylinders, the ball drawn with 256 x 128 slices, a
    directional light with shadows and the headlight."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import mujoco
    rng = np.random.default_rng(9000 + SCENE_TYPES.index(kind) * 7919 + seed)
    W, H, f = 640, 480, 600.0
    camera = PerspectiveCamera(f, f, (W - 1) / 2.0, (H - 1) / 2.0)
    M = _pose(camera, rng)
    O = M[:3, 3]
    s = O / R
    rgb = kind == "coloured"
    col = tuple(rng.uniform(0.3, 1.0, 3)) if rgb else (0.85, 0.85, 0.85)
    fovy = math.degrees(2 * math.atan(0.5 * H / f))
    wall = O[2] + rng.uniform(0.1, 0.25)
    geoms = [f'<geom type="plane" size="3 3 0.1" pos="0 0 {wall:.4f}" xyaxes="1 0 0 0 -1 0" rgba="0.3 0.32 0.28 1"/>',
             f'<geom type="sphere" size="{R}" pos="{O[0]:.6f} {O[1]:.6f} {O[2]:.6f}" '
             f'rgba="{col[0]:.3f} {col[1]:.3f} {col[2]:.3f} 1"/>']
    ang = math.asin(R / np.linalg.norm(O))
    for _ in range(int(rng.integers(3, 7))):
        for _ in range(20):
            z = rng.uniform(O[2] + 2 * R, wall - 0.02)
            x, y = rng.uniform(-0.5, 0.5) * z, rng.uniform(-0.4, 0.4) * z
            half = rng.uniform(0.005, 0.025, 3)
            d = np.array([x, y, z]) / np.linalg.norm([x, y, z])
            if math.acos(min(1.0, float(d @ O) / np.linalg.norm(O))) > 1.2 * ang + np.linalg.norm(half) / z:
                c = rng.uniform(0.1, 1.0, 3) if rgb else np.full(3, rng.uniform(0.1, 1.0))
                kindg = "box" if rng.random() < 0.6 else "cylinder"
                size = f"{half[0]:.4f} {half[1]:.4f} {half[2]:.4f}" if kindg == "box" else f"{half[0]:.4f} {half[1]:.4f}"
                geoms.append(f'<geom type="{kindg}" size="{size}" pos="{x:.4f} {y:.4f} {z:.4f}" '   # upright
                             f'xyaxes="1 0 0 0 0 1" rgba="{c[0]:.3f} {c[1]:.3f} {c[2]:.3f} 1"/>')
                break
    hidden_box = None
    if kind == "touching":                                       # a vertical cylinder just behind, beside it
        side = 1.0 if rng.random() < 0.5 else -1.0
        zc = O[2] + R * rng.uniform(1.5, 3.0)
        rc = R * rng.uniform(0.3, 0.6)
        xc = (O[0] / O[2] + side * ang) * zc + side * rc * 0.9
        geoms.append(f'<geom type="cylinder" size="{rc:.4f} 0.3" pos="{xc:.4f} {O[1]:.4f} {zc:.4f}" '
                     f'xyaxes="1 0 0 0 0 1" rgba="0.8 0.8 0.8 1"/>')
    if kind == "occluded":                                       # a box in front hiding 20-40 % of the limb
        frac = rng.uniform(0.2, 0.4)
        q = int(rng.integers(4))
        u = np.array([[1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]][q], float)
        zf = O[2] * rng.uniform(0.5, 0.8)
        e = (O + R * math.cos(math.pi * frac) * u) * zf / O[2]
        big = 0.5 * zf / O[2]
        lo = np.where(u > 0, e, e - big)
        hi = np.where(u < 0, e, e + big)
        lo[2], hi[2] = zf - 0.01, zf + 0.01
        c, h = 0.5 * (lo + hi), 0.5 * (hi - lo)
        g = rng.uniform(0.05, 0.5)
        geoms.append(f'<geom type="box" size="{h[0]:.4f} {h[1]:.4f} {h[2]:.4f}" pos="{c[0]:.4f} {c[1]:.4f} '
                     f'{c[2]:.4f}" rgba="{g:.3f} {g:.3f} {g:.3f} 1"/>')
        hidden_box = (lo, hi)
    lx, ly = rng.uniform(-0.6, 0.6, 2)
    if kind == "uneven_light":
        lx, ly = rng.uniform(-1.5, 1.5, 2)
    xml = (f'<mujoco><visual><quality numslices="256" numstacks="128" shadowsize="2048"/>'
           f'<global offwidth="{W}" offheight="{H}"/><headlight ambient="0.25 0.25 0.25" diffuse="0.3 0.3 0.3"/>'
           f'</visual><worldbody><light directional="true" castshadow="true" pos="0 0 -1" '
           f'dir="{lx:.3f} {ly:.3f} 1" diffuse="0.6 0.6 0.6"/>'
           f'<camera name="c" pos="0 0 0" xyaxes="1 0 0 0 -1 0" fovy="{fovy:.6f}"/>' + "".join(geoms) +
           '</worldbody></mujoco>')
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    ren = mujoco.Renderer(model, H, W)
    try:
        ren.update_scene(data, camera="c")
        img = ren.render().astype(np.float32)
    finally:
        ren.close()
    hidden = 0.0
    if hidden_box is not None:
        d = camera.lift(camera.project(limb_directions(s, 256)))
        hidden = float(np.mean(np.isfinite(_hit_box(np.zeros_like(d), d, *hidden_box))))
    out = _finish_image(img if rgb else img @ np.array([0.299, 0.587, 0.114], np.float32), rng)
    return TestScene(kind, "mujoco", out, camera, s, hidden, MeasureOptions(limb=True), seed)


def make_scene(kind, seed=0, renderer="render"):
    """One :class:`TestScene` of type ``kind`` (:data:`SCENE_TYPES`) drawn from ``seed``."""
    if kind not in SCENE_TYPES:
        raise ValueError(f"scenes: unknown scene type {kind!r} (expected one of {SCENE_TYPES})")
    if renderer == "render":
        return _make_render(kind, seed)
    if renderer in ("raycast", "mujoco"):
        if kind not in RAYCAST_TYPES:
            raise ValueError(f"scenes: the {renderer} renderer draws only {RAYCAST_TYPES}, not {kind!r}")
        return _make_raycast(kind, seed) if renderer == "raycast" else _make_mujoco(kind, seed)
    raise ValueError(f"scenes: unknown renderer {renderer!r} (expected one of {RENDERERS})")


def relative(s, truth):
    return float(np.linalg.norm(np.asarray(s) - truth) / np.linalg.norm(truth))


def evaluate(scenes):
    """Detection rate and accuracy per (renderer, kind).

    Returns
    -------
    dict
        ``{(renderer, kind): {"n", "ok", "rate", "median", "max", "bad_ok", "occluded_flag", "results"}}``:
        ``ok`` results, their median and largest relative error on ``s``, ``bad_ok`` the number of
        ``ok`` results with an error above 1e-2, ``occluded_flag`` the number reported ``partly_occluded``.
    """
    table = {}
    for sc in scenes:
        res = measure(sc.image, sc.camera, R, sc.options)
        row = table.setdefault((sc.renderer, sc.kind), {"n": 0, "errors": [], "results": [], "occluded_flag": 0})
        row["n"] += 1
        row["results"].append((sc, res))
        if res.ok:
            row["errors"].append(relative(res.s, sc.s))
            row["occluded_flag"] += res.occlusion == "partly_occluded"
    for row in table.values():
        e = np.array(row["errors"])
        row["ok"] = len(e)
        row["rate"] = len(e) / row["n"]
        row["median"] = float(np.median(e)) if len(e) else math.nan
        row["max"] = float(e.max()) if len(e) else math.nan
        row["bad_ok"] = int(np.sum(e > 1e-2))
    return table


def scene_set(seeds=range(8), renderers=("render", "raycast")):
    """The scenes of the table: every type for ``render``, :data:`RAYCAST_TYPES` for the others."""
    for rd in renderers:
        for kind in (SCENE_TYPES if rd == "render" else RAYCAST_TYPES):
            for sd in seeds:
                yield make_scene(kind, sd, rd)


def detection_table(seeds=range(8), renderers=("render", "raycast"), file=None):
    """Print (and return) the table of :func:`evaluate` over :func:`scene_set`."""
    tab = evaluate(scene_set(seeds, renderers))
    lines = [f"{'renderer':9s} {'scene':13s} {'n':>3s} {'ok':>3s} {'rate':>6s} {'median':>9s} {'max':>9s} "
             f"{'ok>1e-2':>7s} {'occl.':>5s}"]
    for (rd, kind), row in tab.items():
        lines.append(f"{rd:9s} {kind:13s} {row['n']:3d} {row['ok']:3d} {row['rate']:6.2f} {row['median']:9.2e} "
                     f"{row['max']:9.2e} {row['bad_ok']:7d} {row['occluded_flag']:5d}")
    print("\n".join(lines), file=file)
    return tab


def lost_scenes(tab, file=None):
    """Print the scenes of a :func:`detection_table` / :func:`evaluate` table that are not ``ok``: the
    renderer, type and seed, the reason and message, and the truth (image centre and radius, px)."""
    for (rd, kind), row in tab.items():
        for sc, res in row["results"]:
            if res.ok:
                continue
            c, _, r = _ball_geometry(sc.camera, sc.s)
            print(f"{rd:9s} {kind:13s} seed {sc.seed}: {res.reason} ({res.message}); truth centre "
                  f"({c[0]:.0f}, {c[1]:.0f}) px, radius {r:.1f} px, hidden {sc.hidden:.0%}", file=file)


def limb_timings(number=50, file=None):
    """Time :func:`measure` on a 640 x 480 frame of a 100 px ball (perspective): the region route alone
    (``limb=False``), with the limb check (default) and in tracking mode; best of 5, wall and CPU ms."""
    import time

    from .bench import bench_pose
    cam = scene_cameras()["perspective"]
    M = bench_pose(cam, (400.0, 200.0), 100.0, radius=R, facing=False)
    img = render(cam, M, R, RenderOptions(noise_sigma=1.0))
    pred = M[:3, 3] / R * 1.002
    cases = {"region only": dict(options=MeasureOptions(limb=False)), "with limb check": dict(options=MeasureOptions(limb=True)),
             "tracking": dict(options=MeasureOptions(limb=True), prediction=pred)}
    out = {}
    for name, kw in cases.items():
        measure(img, cam, R, **kw)
        wall, cpu = math.inf, math.inf
        for _ in range(5):
            t0, c0 = time.perf_counter(), time.process_time()
            for _ in range(number):
                measure(img, cam, R, **kw)
            wall = min(wall, (time.perf_counter() - t0) / number * 1e3)
            cpu = min(cpu, (time.process_time() - c0) / number * 1e3)
        out[name] = (wall, cpu)
        print(f"{name:16s} {wall:7.3f} ms wall {cpu:7.3f} ms cpu", file=file)
    return out


def parse_seeds(arg):
    """The seeds of ``N`` (0 to N-1) or ``A:B`` (A to B-1), a non-empty range of non-negative integers;
    ValueError naming the argument otherwise."""
    a, colon, b = arg.partition(":")
    try:
        seeds = range(int(a), int(b)) if colon else range(int(a))
    except ValueError:
        seeds = range(0)
    if len(seeds) == 0 or seeds.start < 0 or len(seeds) > 100_000:
        raise ValueError(f"scenes: seeds must be N or A:B with 0 <= A < B (at most 100000 seeds), got {arg!r}")
    return seeds


USAGE = ("usage: python -m spherevs.imaging.scenes [SEEDS] [--lost] | --timing | --help\n"
         "  SEEDS    N (seeds 0 to N-1) or A:B (A to B-1); default 8\n"
         "  --lost   also list the scenes not found, and why\n"
         "  --timing the limb fit's timings instead of the detection table")


def parse_args(argv):
    """``(seeds, lost, timing, help)`` from the command's arguments; ValueError naming the first bad one
    (an unknown option, a second SEEDS, a bad SEEDS: :func:`parse_seeds`)."""
    flags, rest = {"--lost": False, "--timing": False, "--help": False}, []
    for a in argv:
        a = "--help" if a == "-h" else a
        if a in flags:
            flags[a] = True
        elif a.startswith("-") and not a[1:2].isdigit():
            raise ValueError(f"scenes: unknown option {a!r} (--lost, --timing, --help)")
        else:
            rest.append(a)
    if len(rest) > 1:
        raise ValueError(f"scenes: one SEEDS argument at most, got {rest[1]!r} after {rest[0]!r}")
    return parse_seeds(rest[0] if rest else "8"), flags["--lost"], flags["--timing"], flags["--help"]


if __name__ == "__main__":
    import sys
    try:
        seeds, lost, timing, want_help = parse_args(sys.argv[1:])
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
    if want_help:
        print(USAGE)
    elif timing:
        limb_timings()
    else:
        rds = ("render", "raycast") + (("mujoco",) if _mujoco_renders() else ())
        tab = detection_table(seeds, rds)
        if lost:                                                  # the scenes not found, and why
            lost_scenes(tab)
