"""Measurement of ``s = O/R`` (and of the marks) from an image of a ball.

Pipeline (:func:`measure`):

1. **Detection** on the image subsampled by 4 (2 or 1 for small images): Otsu threshold and 8-connected
   components; the candidates are the blobs of at least ``min_area`` px (full resolution), largest first.
2. **Region** at full resolution in a window around a candidate: threshold just above the background
   of the window's border, outer contour (holes, i.e. the marks, filled), and a shape test (an ellipse
   fitted to the contour points away from invalid pixels must fit them to ``shape_tolerance``). The
   first candidate that passes is the ball; if another one of at least ``ambiguity`` times its area
   also passes, the result is ``lost`` / ``ambiguous`` (two balls: never a blend).
3. **Sub-pixel coverage** of the pixels of a band of half-width ``1.5 + 2.5 psf_sigma`` px around the
   region's edge: ``alpha = (I - B) / (F - B)``, the fraction of the pixel covered by the ball, with the
   background ``B`` and the ball's level ``F`` over the covered part. A first pass uses the mean
   levels; each geometric pass (up to ``refine``, until ``s`` settles) then takes the edge geometry of the current
   ``s`` (exact, from the camera's ray table: every pixel's angular depth inside the silhouette cone,
   SPEC 2) and fits the ball's brightness next to the limb with
   ``F = a + b(phi) mu + c(phi) sqrt(1 - mu^2)`` (``mu``: cosine between the surface normal at a
   pixel's ray and the ray; b, c: order-2 Fourier series of the azimuth), with Lambert's
   ``max(0, .)`` when the fit finds a shadow, and the background with a linear model in depth. This
   is exact for a matte (Lambertian) ball under ambient and distant or camera-mounted light, and the
   generic first terms of any shading that depends on the normal, which turns like ``sqrt(depth)``
   at an occluding contour; the covered part of each edge pixel is integrated in depth
   (:func:`spherevs.imaging.rays.covered_depths`). Inside the band alpha = 1, outside 0.
4. **Moment route** (unified and perspective cameras without distortion, the default): moments of
   alpha (sampling the box-filtered indicator of the region at pixel centres keeps the area and the
   centroid and adds ``1/12 px^2`` to ``n20`` and ``n02``, plus ``psf_sigma^2`` for a Gaussian blur,
   which are removed) -> pixel moments ``(gu, gv, n20, n11, n02)`` ->
   :func:`spherevs.projection.moments_to_normalised` (eq 20) -> :func:`spherevs.features.s_from_moments`
   (eqs 13-16).
   **Contour route** (always for the fisheye and for distorted cameras, on request for all): one
   sub-pixel edge point per row where the edge is closer to vertical (per column elsewhere), from the
   sum of alpha across the edge (exact for a straight edge at any angle), lifted with the camera
   (exact) and fitted by :func:`spherevs.features.s_from_directions` (SPEC 12.2).
5. **Clipping**: a ball whose edge band comes within ``clip_margin`` px of the image border or of a
   pixel that sees nothing (dead zone, beyond the fisheye's field) is ``clipped``. The moment route
   then returns ``lost`` / ``ball_clipped``; the contour route keeps only the contour points away from
   invalid pixels and is ``ok`` (``clipped=True``) if they span at least ``min_arc`` of the circle.
6. **Marks** (``marks > 0``): dark blobs inside the ball region (the holes of the thresholded region).
   Each one's pixels, weighted by darkness ``max(F_local - I, 0)`` and solid angle, are back-projected
   onto the ball ``s``; the surface-area-weighted centroid lies on the axis of a disc painted on the
   ball, and gives its direction. An off-surface bead (``mark_on_surface``; the CC target's P3) uses
   the solid-angle-weighted centroid of its rays, whose image on the unit sphere is a circle around
   its centre's direction. ``pixel`` is the projection of the direction (or the darkness centroid).
   Marks are told apart by size (target order = decreasing area: mark 0 is the largest, as the
   renderer's default sizes) or by colour (``mark_colours``, RGB images).

Accuracy (see ``tests/test_imaging_measure.py``): better than 5e-4 relative on ``s`` for balls 40-200 px
across on noise-free renders (camera-mounted light) for every camera model; about 1e-3 at worst with
sigma = 2 grey-level noise. Limits: a ball that is not a sphere, a shading that does not depend on the
normal alone (specular highlights at the limb, strong inter-reflections), marks that touch the limb
and clutter touching the ball bias the edge.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..cameras import FisheyeCamera
from ..features import s_from_directions, s_from_moments
from ..projection import moments_to_normalised
from .rays import check_camera, covered_depths, lift_points, tables

__all__ = ["MeasureOptions", "BallMeasurement", "MarkMeasurement", "measure", "LOST_REASONS",
           "as_gray"]

#: reasons of a ``lost`` result
LOST_REASONS = ("no_ball", "ball_clipped", "mark_missing", "ambiguous")
_LUMA = (0.299, 0.587, 0.114)


@dataclass(frozen=True)
class MeasureOptions:
    """Options of :func:`measure`.

    Parameters
    ----------
    polarity : {"bright", "dark"}
        The ball is brighter (default) or darker than its surroundings.
    marks : int
        Number of marks to find (0: none). Fewer found gives ``lost`` / ``mark_missing``.
    route : {"moments", "contour"}
        Moment route (eqs 13-16) or contour plane fit (SPEC 12.2); the fisheye and distorted
        cameras always use the contour route.
    h2 : {"paper", "lambda_min"}
        The h2 formula of the moment route (see :func:`spherevs.features.s_from_moments`).
    channel_weights : tuple of 3 float or None
        RGB -> grey weights (default: luma 0.299, 0.587, 0.114); e.g. ``(1, -0.5, -0.5)`` for a red ball.
    mark_identify : {"size", "colour"}
        Order the marks by decreasing area, or by the nearest of ``mark_colours`` (RGB images).
    mark_colours : tuple of RGB tuples or None
        Colours of the marks in the target's order (for ``mark_identify="colour"``), in [0, 1].
    min_area : float
        Smallest ball image, px^2.
    ambiguity : float
        Two plausible balls whose areas are within this ratio give ``ambiguous``.
    shape_tolerance : float
        Largest relative radial deviation of the region's contour from its fitted ellipse.
    psf_sigma : float
        Standard deviation of a known Gaussian blur of the optics, px (widens the edge band and is
        removed from n20, n02).
    clip_margin : float
        A ball whose edge band comes within this distance (px) of an invalid pixel is clipped.
    min_arc : float
        Contour route on a clipped ball: the kept points must span at least this angle of the
        circle (rad).
    min_contrast : float
        Smallest ball-background contrast, grey levels.
    min_mark_area : float
        Smallest mark, px^2.
    refine : int
        Largest number of geometric passes of the edge coverage (0: mean levels only, about twice
        as fast and about 5e-3 accurate; see the module doc).
    refine_tol : float
        The passes stop once ``s`` changes by less than this (relative).
    mark_on_surface : tuple of bool or None
        Per mark (target order): a disc painted on the surface (True, the default for all) or a bead
        off the surface (False: the CC target's P3 as the renderer draws it, ``(True, False)``).
    """

    polarity: str = "bright"
    marks: int = 0
    route: str = "moments"
    h2: str = "paper"
    channel_weights: tuple | None = None
    mark_identify: str = "size"
    mark_colours: tuple | None = None
    min_area: float = 50.0
    ambiguity: float = 0.75
    shape_tolerance: float = 0.1
    psf_sigma: float = 0.0
    clip_margin: float = 1.5
    min_arc: float = math.radians(120.0)
    min_contrast: float = 8.0
    min_mark_area: float = 2.0
    refine: int = 2
    refine_tol: float = 3e-4
    mark_on_surface: tuple | None = None

    def validate(self):
        """Raise ``ValueError`` naming the first bad field."""
        if self.polarity not in ("bright", "dark"):
            raise ValueError(f"measure.polarity: expected 'bright' or 'dark', got {self.polarity!r}")
        if self.route not in ("moments", "contour"):
            raise ValueError(f"measure.route: expected 'moments' or 'contour', got {self.route!r}")
        if self.h2 not in ("paper", "lambda_min"):
            raise ValueError(f"measure.h2: expected 'paper' or 'lambda_min', got {self.h2!r}")
        if self.mark_identify not in ("size", "colour"):
            raise ValueError(f"measure.mark_identify: expected 'size' or 'colour', got {self.mark_identify!r}")
        if not (isinstance(self.marks, (int, np.integer)) and 0 <= self.marks <= 16):
            raise ValueError(f"measure.marks must be an integer in [0, 16], got {self.marks!r}")
        if self.mark_identify == "colour" and self.marks and (
                self.mark_colours is None or len(self.mark_colours) < self.marks):
            raise ValueError("measure.mark_colours: one colour per mark is needed to identify marks by colour")
        if not (isinstance(self.refine, (int, np.integer)) and 0 <= self.refine <= 5):
            raise ValueError(f"measure.refine must be an integer in [0, 5], got {self.refine!r}")
        for f in ("refine_tol", "min_area", "ambiguity", "shape_tolerance", "psf_sigma", "clip_margin", "min_arc",
                  "min_contrast", "min_mark_area"):
            v = getattr(self, f)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"measure.{f} must be a finite number >= 0, got {v!r}")
        if self.channel_weights is not None and (np.shape(self.channel_weights) != (3,)
                                                 or not np.all(np.isfinite(self.channel_weights))):
            raise ValueError(f"measure.channel_weights: expected 3 numbers, got {self.channel_weights!r}")
        return self


@dataclass
class MarkMeasurement:
    """One mark found in the image.

    Attributes
    ----------
    pixel : ndarray (2,)
        Sub-pixel image of the mark's centre (u, v), px: the projection of ``direction``, so that
        ``camera.lift(pixel)`` gives ``direction`` back.
    direction : ndarray (3,)
        Unit ray (camera frame) to the mark's centre (see the module docstring, item 6).
    area : float
        Apparent area, px^2.
    """

    pixel: np.ndarray
    direction: np.ndarray
    area: float


@dataclass
class BallMeasurement:
    """Result of :func:`measure`.

    Attributes
    ----------
    status : {"ok", "lost"}
    reason : str or None
        One of :data:`LOST_REASONS` when lost.
    s : ndarray (3,) or None
        ``O / R`` from the image alone; also given for ``mark_missing`` (the ball was measured).
    O : ndarray (3,) or None
        ``radius * s``, m (when a radius was given).
    moments : ndarray (5,) or None
        Pixel moments ``(gu, gv, n20, n11, n02)`` of the ball region (sub-pixel, ``n_ij = mu_ij /
        area``), when the ball is not clipped.
    area : float
        Area of the ball region, px^2.
    contour : ndarray (n, 2) or None
        Sub-pixel contour points used by the contour route, px.
    route : str
        ``"moments"`` or ``"contour"``.
    clipped : bool
        The ball touches the image border or invalid pixels (contour route on the visible arc).
    marks : list of MarkMeasurement
        In the target's order.
    bbox : tuple (x, y, w, h) or None
        Window of the ball region, px.
    levels : tuple (background, ball) or None
        Mean grey levels around the edge.
    message : str
        Human-readable detail.
    """

    status: str
    reason: str | None = None
    s: np.ndarray | None = None
    O: np.ndarray | None = None
    moments: np.ndarray | None = None
    area: float = 0.0
    contour: np.ndarray | None = None
    route: str = "moments"
    clipped: bool = False
    marks: list = field(default_factory=list)
    bbox: tuple | None = None
    levels: tuple | None = None
    message: str = ""

    @property
    def ok(self):
        return self.status == "ok"

    def to_dict(self):
        """The JSON object of ``spherevs measure --json``."""
        def lst(a):
            return None if a is None else [float(x) for x in np.ravel(a)]
        return {"status": self.status, "reason": self.reason, "s": lst(self.s), "O": lst(self.O),
                "marks": [{"pixel": lst(m.pixel), "direction": lst(m.direction)} for m in self.marks]}


def _lost(reason, message="", **kw):
    return BallMeasurement("lost", reason, message=message, **kw)


# --------------------------------------------------------------------------------------------------
# input
def _check_image(image, camera):
    if not isinstance(image, np.ndarray):
        raise ValueError(f"measure: expected a numpy array image, got {type(image).__name__}")
    if image.size == 0:
        raise ValueError("measure: the image is empty")
    if image.ndim == 3 and image.shape[2] in (1, 3, 4):
        pass
    elif image.ndim != 2:
        raise ValueError(f"measure: expected an (H, W) grey or (H, W, 3|4) RGB image, got shape {image.shape}")
    if image.dtype not in (np.uint8, np.uint16, np.float32, np.float64):
        raise ValueError(f"measure: unsupported image dtype {image.dtype} (expected uint8, uint16, float32 "
                         "or float64)")
    H, W = image.shape[:2]
    if (H, W) != (int(camera.height), int(camera.width)):
        raise ValueError(f"measure: the image is {W}x{H} px but the camera is {camera.width}x{camera.height}")
    if image.dtype.kind == "f" and not np.isfinite(image).all():
        raise ValueError("measure: the image contains NaN or infinite values")


def as_gray(image, weights=None, polarity="bright"):
    """Working grey image (float32), brighter on the ball: RGB(A) -> ``weights`` . RGB (luma by
    default), inverted for ``polarity="dark"``. ``(H, W[, C]) -> (H, W)``."""
    img = image
    if img.ndim == 3:
        if img.shape[2] == 1:
            img = img[..., 0]
        else:
            w = np.asarray(weights if weights is not None else _LUMA, np.float32)
            img = img[..., :3].astype(np.float32) @ w
    g = img.astype(np.float32, copy=False)
    return -g if polarity == "dark" else g


class _Image:
    """The input image with lazily converted grey windows."""

    def __init__(self, image, opt):
        self.image = image
        self.opt = opt

    def gray(self, x0, y0, x1, y1):
        return np.ascontiguousarray(as_gray(self.image[y0:y1, x0:x1], self.opt.channel_weights,
                                            self.opt.polarity), dtype=np.float32)

    def small(self, f):
        o = f // 2
        return np.ascontiguousarray(as_gray(self.image[o::f, o::f], self.opt.channel_weights,
                                            self.opt.polarity), dtype=np.float32)


_SMALL_VALID = {}


def _small_valid(camera, tab, f):
    key = (id(tab), f)
    v = _SMALL_VALID.get(key)
    if v is None or v[0] is not tab:
        o = f // 2
        v = (tab, np.ascontiguousarray(tab.valid[o::f, o::f]))
        _SMALL_VALID[key] = v
        if len(_SMALL_VALID) > 16:
            _SMALL_VALID.pop(next(iter(_SMALL_VALID)))
    return v[1]


# --------------------------------------------------------------------------------------------------
# region
_DISKS = {}


def _disk(r):
    k = _DISKS.get(r)
    if k is None:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        _DISKS[r] = k
    return k


_RECTS = {}


def _rect(r):
    k = _RECTS.get(r)
    if k is None:
        k = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * r + 1, 2 * r + 1))
        _RECTS[r] = k
    return k


@dataclass
class _Region:
    x0: int
    y0: int
    roi: np.ndarray          # grey window (float32)
    raw: np.ndarray          # above the mid-level (uint8 0/1)
    filled: np.ndarray       # outer contour filled (uint8 0/1)
    contour: np.ndarray      # (n, 2) integer contour points, window coordinates
    area: float              # px^2 (filled pixels)
    mid: float               # threshold
    background: float        # background level on the window's border


def _window(stats_row, f, pad, W, H):
    x, y, w, h = (int(v) for v in stats_row[:4])
    o = f // 2
    x0 = max(0, x * f + o - f - pad)
    y0 = max(0, y * f + o - f - pad)
    x1 = min(W, (x + w) * f + o + f + pad)
    y1 = min(H, (y + h) * f + o + f + pad)
    return x0, y0, x1, y1


def _region(img, box, thr_hint, opt):
    """Full-resolution region of a candidate blob in the window ``box`` (or None).

    The threshold is just above the background on the window's border (its median plus the largest of ``min_contrast``,
    3 robust standard deviations and a tenth of the contrast), low enough to keep a dim (shaded) limb in the
    region; the edge itself is located later at sub-pixel level, so the threshold only has to
    separate the ball from the background.
    """
    x0, y0, x1, y1 = box
    roi = img.gray(x0, y0, x1, y1)
    above = (roi > thr_hint).view(np.uint8)
    na = int(np.count_nonzero(above))
    if na == 0 or na == above.size:
        return None
    F0 = cv2.mean(roi, above)[0]
    edge = np.concatenate([roi[0], roi[-1], roi[1:-1, 0], roi[1:-1, -1]])   # the window's border
    edge = edge[edge <= thr_hint]
    if edge.size < 8:
        return None
    B0 = float(np.median(edge))
    sB = 1.4826 * float(np.median(np.abs(edge - B0)))             # robust spread (noise, texture)
    if F0 - B0 < opt.min_contrast:
        return None
    mid = B0 + max(opt.min_contrast, 3.0 * sB, 0.1 * (F0 - B0))    # just above the background
    raw = (roi > mid).view(np.uint8)
    contours, _ = cv2.findContours(raw, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    c = max(contours, key=cv2.contourArea)
    if len(c) < 5:
        return None
    filled = np.zeros_like(raw)
    cv2.drawContours(filled, [c], -1, 1, thickness=cv2.FILLED)
    area = float(np.count_nonzero(filled))
    return _Region(x0, y0, roi, raw, filled, c[:, 0, :], area, mid, B0)


def _shape_ok(pts, opt):
    """Does an ellipse fit the contour points ``(n, 2)`` to ``shape_tolerance`` (relative radius)?"""
    if len(pts) < 6:
        return False
    (cx, cy), (d1, d2), ang = cv2.fitEllipse(pts.astype(np.float32))
    a, b = 0.5 * d1, 0.5 * d2
    if not (a > 0.5 and b > 0.5 and math.isfinite(a + b + cx + cy)):
        return False
    t = math.radians(ang)
    c, s = math.cos(t), math.sin(t)
    dx, dy = pts[:, 0] - cx, pts[:, 1] - cy
    p = (dx * c + dy * s) / a
    q = (-dx * s + dy * c) / b
    r = np.sqrt(p * p + q * q)
    tol = opt.shape_tolerance + 1.5 / min(a, b)                # integer contour points: about 1 px
    return bool(np.mean(np.abs(r - 1)) <= 0.5 * tol and np.max(np.abs(r - 1)) <= 2 * tol)


def _valid_contour_points(reg, tab, margin):
    """Integer contour points (window coords) away from invalid pixels."""
    ed = tab.edge_distance[reg.y0 + reg.contour[:, 1], reg.x0 + reg.contour[:, 0]]
    return reg.contour[ed > margin]


# --------------------------------------------------------------------------------------------------
# sub-pixel coverage (SPEC 4 moments of a box-filtered region) and the two routes
@dataclass
class _Zone:
    """Pixels near the region's edge as flat arrays (window coordinates), and the interior mask."""

    iy: np.ndarray
    ix: np.ndarray
    I: np.ndarray            # grey levels (float64)
    band: np.ndarray         # edge pixels: coverage in [0, 1] to be estimated
    filled: np.ndarray       # inside the region (marks filled)
    core: np.ndarray         # bright ball pixels away from the marks
    hole: np.ndarray         # dark pixels inside the region (marks)
    E: np.ndarray            # window mask (uint8) of the interior pixels, coverage 1
    w: float                 # half-width of the band, px


def _zone(reg, opt):
    w = 1.5 + 2.5 * opt.psf_sigma
    kb = int(math.ceil(w))
    filled, raw = reg.filled, reg.raw
    E = cv2.erode(filled, _disk(kb))
    D = cv2.dilate(filled, _disk(kb))
    zone = cv2.dilate(D, _rect(4)) & (1 - cv2.erode(E, _rect(7)))
    iy, ix = np.nonzero(zone)
    f1 = filled[iy, ix].astype(bool)
    r1 = raw[iy, ix].astype(bool)
    band = D[iy, ix].astype(bool) & ~E[iy, ix].astype(bool)
    hole = f1 & ~r1
    core = cv2.erode(raw, _rect(1))[iy, ix].astype(bool)
    if hole.any():
        holes = filled & (1 - raw)
        core &= ~cv2.dilate(holes, _rect(3))[iy, ix].astype(bool)
    return _Zone(iy, ix, reg.roi[iy, ix].astype(np.float64), band, f1, core, hole, E, w), D


def _alpha_pass1(z, reg):
    """Coverage of the band pixels with the region's mean levels (first estimate)."""
    B = reg.background
    sel = z.core & z.E[z.iy, z.ix].astype(bool)
    if not sel.any():
        return None
    F = float(z.I[sel].mean())
    if not F - B > 0:
        return None
    a = (z.I[z.band] - B) / (F - B)
    return a, (B, F)


def _basis(c1, s1):
    """Fourier basis of order 2 in the azimuth, from its cosine and sine, ``(n, 5)``."""
    return np.stack([np.ones_like(c1), c1, s1, c1 * c1 - s1 * s1, 2 * c1 * s1], -1)


def _solve(A, b):
    """Least squares by the normal equations, with a tiny ridge."""
    AtA = A.T @ A
    AtA.flat[::AtA.shape[0] + 1] += 1e-9 * (np.trace(AtA) / len(AtA) + 1e-30)
    return np.linalg.solve(AtA, A.T @ b)


def _frame(os_):
    """Two unit vectors completing the unit vector ``os_`` to an orthonormal frame."""
    ox, oy, oz = (float(v) for v in os_)
    if abs(ox) < 0.9:                                                # e1 = os x (1, 0, 0)
        e1 = np.array([0.0, oz, -oy])
    else:                                                            # e1 = os x (0, 1, 0)
        e1 = np.array([-oz, 0.0, ox])
    e1 /= math.sqrt(float(e1 @ e1))
    e2 = np.array([oy * e1[2] - oz * e1[1], oz * e1[0] - ox * e1[2], ox * e1[1] - oy * e1[0]])
    return e1, e2


def _alpha_geometric(z, reg, s, camera, tab, opt):
    """Coverage of the band pixels given the edge geometry of an estimate ``s`` (SPEC 2).

    Each zone pixel gets its depth inside the silhouette cone of ``s`` (exact angular depth from the
    ray table, divided by the angular size of a pixel across the edge, from the neighbouring rays),
    in px, and, inside, the cosine ``mu = sqrt(1 - |s|^2 sin^2(theta))`` between the surface normal at
    its ray's hit point and the ray. The ball's brightness next to the limb (pixels 1.5 to 7.5 px
    deep, as pixel averages) is fitted by ``F = a + L``, ``L = b(phi) mu + c(phi) sqrt(1 - mu^2)`` (b,
    c: order-2 Fourier series of the azimuth phi around the centre direction), or by
    ``F = a + max(0, L)`` when that fits markedly better (a shadow: Lambert's terminator). This is
    exact for a Lambertian ball under ambient light and a distant or camera-mounted light, and the
    generic first terms of any shading that depends on the normal, which turns like ``sqrt(depth)`` at
    an occluding contour. The background is fitted by ``B = d(phi) + e(phi) depth``. Each band pixel's
    coverage is ``(I - B) / (F averaged over its covered part - B)``. None if it cannot fit.
    """
    n = math.sqrt(float(s @ s))
    os_ = s / n
    e1, e2 = _frame(os_)
    Hh, W = tab.valid.shape
    gy, gx = z.iy + reg.y0, z.ix + reg.x0
    flat = tab.rays_t.reshape(3, -1)
    R3 = np.stack([os_, e1, e2]).astype(np.float32)
    c, x, y = R3 @ np.take(flat, gy * W + gx, axis=1)               # cos(theta), and the azimuth frame
    cu = os_.astype(np.float32) @ (np.take(flat, gy * W + np.minimum(gx + 1, W - 1), axis=1)
                                    - np.take(flat, gy * W + np.maximum(gx - 1, 0), axis=1))
    cv = os_.astype(np.float32) @ (np.take(flat, np.minimum(gy + 1, Hh - 1) * W + gx, axis=1)
                                    - np.take(flat, np.maximum(gy - 1, 0) * W + gx, axis=1))
    st = np.maximum(np.hypot(x, y), 1e-12)
    gnorm = np.maximum(0.5 * np.hypot(cu, cv), 1e-20)                # |grad cos(theta)| per px
    theta = np.arctan2(st, c)
    depth = ((math.asin(1.0 / n) - theta) * st / gnorm).astype(np.float64)   # px inside the cone (SPEC 2)
    w = z.w
    fr = np.flatnonzero(z.core & (depth > w) & (depth < w + 6.0))
    br = np.flatnonzero(~z.filled & (depth < -w) & (depth > -w - 3.0))
    if fr.size < 60 or br.size < 30:
        return None
    fr = fr[::max(1, fr.size // 300)]                                # a few hundred samples suffice
    br = br[::max(1, br.size // 200)]
    cph, sph = (x / st).astype(np.float64), (y / st).astype(np.float64)
    P = _basis(cph, sph)

    def radial(sin_t):
        """mu = cos of the angle between the surface normal at the ray's hit point and the ray (its
        sine is |s| sin(theta), SPEC 2), and sqrt(1 - mu^2)."""
        mu2 = np.clip(1.0 - (n * sin_t) ** 2, 0.0, 1.0)
        return np.sqrt(mu2), np.sqrt(1.0 - mu2)
    Pf = P[fr]
    alpha_c = math.asin(1.0 / n)
    ang = (gnorm / st).astype(np.float64)                             # rad per px across the edge
    # pixel averages of the basis (a pixel's depths have variance 1/12: 2-point Gauss rule)
    dkf = depth[fr, None] + np.array([-1.0, 1.0]) / math.sqrt(12.0)
    muf, qf = radial(np.sin(alpha_c - dkf * ang[fr, None]))
    mu, q = muf.mean(1), qf.mean(1)
    Af = np.concatenate([np.ones((len(fr), 1)), Pf * mu[:, None], Pf * q[:, None]], 1)
    If = z.I[fr]

    def fit(lit):
        c = _solve(np.concatenate([Af[:, :1], Af[:, 1:] * lit[:, None]], 1), If)
        Lc = Af[:, 1:] @ c[1:]
        return c, Lc, float(np.sqrt(np.mean((If - c[0] - np.where(lit, Lc, 0.0)) ** 2)))
    cf, _, rms = fit(np.ones(len(fr), bool))                     # no shadow: F = a + L (a shadow, and
    # only then, leaves residuals above the 8-bit quantisation's 0.3 grey level)
    clamp = False
    a0 = float(np.partition(If, len(If) // 50)[len(If) // 50])    # a shadow would sit at the ambient level
    lit = If > a0 + max(2.0, 0.05 * (float(If.max()) - a0))
    if rms > 1.0 and 0.05 < (~lit).mean() < 0.7:                  # F = a + max(0, L): Lambert + ambient
        for _ in range(4):
            c2, L2, rms2 = fit(lit)
            new = L2 > 0
            if new.mean() < 0.3 or np.array_equal(new, lit):
                break
            lit = new
        if rms2 < 0.7 * rms:                                      # a real shadow, not an over-fit
            cf, clamp = c2, True
    Pb, db = P[br], depth[br]
    cb = _solve((Pb[:, None, :] * np.stack([np.ones_like(db), db], 1)[:, :, None]).reshape(len(br), 10),
                z.I[br])
    bi = z.band
    Pk = P[bi]
    dd = depth[bi]
    fa, fb, fc = cf[0], Pk @ cf[1:6], Pk @ cf[6:]
    F = np.empty_like(dd)
    part = np.abs(dd) < 0.75                                          # the pixels the edge crosses
    if part.any():
        gn = 2 * gnorm[bi][part]
        mu_, mv_ = (cu[bi][part] / gn).astype(np.float64), (cv[bi][part] / gn).astype(np.float64)
        dk, wk = covered_depths(dd[part], mu_, mv_)                   # the covered part, in depth
        mu_k, q_k = radial(np.sin(alpha_c - dk * ang[bi][part, None]))
        Lk = fb[part, None] * mu_k + fc[part, None] * q_k
        Fk = fa + (np.maximum(Lk, 0.0) if clamp else Lk)
        sw = wk.sum(1)
        F[part] = np.where(sw > 1e-9, (Fk * wk).sum(1) / np.maximum(sw, 1e-12), Fk[:, 0])
    full = ~part
    if full.any():                                                    # inside or outside: pixel averages
        dk = np.maximum(dd[full], 0.0)[:, None] + np.array([-1.0, 1.0]) / math.sqrt(12.0)
        mu_k, q_k = radial(np.sin(alpha_c - np.maximum(dk, 0.0) * ang[bi][full, None]))
        Lk = fb[full, None] * mu_k + fc[full, None] * q_k
        F[full] = fa + (np.maximum(Lk, 0.0) if clamp else Lk).mean(1)
    B = Pk @ cb[:5] + dd * (Pk @ cb[5:])
    with np.errstate(invalid="ignore", divide="ignore"):
        a = (z.I[bi] - B) / (F - B)
    return a if np.all(np.isfinite(a)) else None


def _band_moments(z, a, ME, opt):
    """Pixel moments ``(gu, gv, n20, n11, n02)`` (window coordinates) and area of the coverage:
    interior pixels (binary moments ``ME`` of ``z.E``) plus the band's coverage ``a``.

    Sampling the box-filtered indicator of the region at pixel centres keeps the area and the
    centroid and adds ``1/12`` px^2 (plus ``psf_sigma^2``) to n20 and n02, which is removed.
    """
    a = np.where(z.hole[z.band], 1.0, np.clip(a, -0.5, 1.5))       # marks at the edge count as ball
    x = z.ix[z.band].astype(np.float64)
    y = z.iy[z.band].astype(np.float64)
    m00 = ME["m00"] + a.sum()
    if not m00 > 0:
        return None
    m10 = ME["m10"] + (a * x).sum()
    m01 = ME["m01"] + (a * y).sum()
    m20 = ME["m20"] + (a * x * x).sum()
    m11 = ME["m11"] + (a * x * y).sum()
    m02 = ME["m02"] + (a * y * y).sum()
    gu, gv = m10 / m00, m01 / m00
    corr = 1.0 / 12.0 + opt.psf_sigma ** 2                         # pixel box + Gaussian blur variance
    return np.array([gu, gv, m20 / m00 - gu * gu - corr, m11 / m00 - gu * gv,
                     m02 / m00 - gv * gv - corr]), m00


def _runs_edge(alpha, band, g_along, g_across):
    """Edge positions along the rows of ``alpha`` (transpose the inputs for columns).

    In each row, a run of band pixels that crosses the edge holds all the partial coverage there: for
    a straight edge, the sum of alpha over the run is the covered length, so the edge is at
    ``x_end + 1/2 - sum`` (ball to the right) or ``x_start - 1/2 + sum`` (ball to the left), at any
    edge angle. Runs where the edge is closer to horizontal (``|g_across| > |g_along|``) are left to
    the other direction. Returns ``(x, y)`` arrays.
    """
    h, w = band.shape
    m = np.zeros((h, w + 2), bool)
    m[:, 1:-1] = band
    d = np.diff(m.view(np.int8), axis=1)
    ys, xs = np.nonzero(d == 1)                                      # run starts (x index)
    ye, xe = np.nonzero(d == -1)                                     # one past the run ends
    if ys.size == 0:
        return np.zeros(0), np.zeros(0)
    flat = np.zeros(h * (w + 1))
    a = np.where(band, alpha, 0.0)
    flat.reshape(h, w + 1)[:, 1:] = a
    cs = np.cumsum(flat)
    ga = np.zeros(h * (w + 1))
    ga.reshape(h, w + 1)[:, 1:] = np.where(band, g_along, 0.0)
    gb = np.zeros(h * (w + 1))
    gb.reshape(h, w + 1)[:, 1:] = np.where(band, g_across, 0.0)
    csa, csb = np.cumsum(ga), np.cumsum(gb)
    i0 = ys * (w + 1) + xs                                           # flat index before the run
    i1 = ye * (w + 1) + xe                                           # flat index of the run's last pixel
    total = cs[i1] - cs[i0]
    sa = csa[i1] - csa[i0]
    sb = np.abs(csb[i1] - csb[i0])
    start, end = xs.astype(float), xe.astype(float) - 1.0
    ok = (np.abs(sa) >= sb) & (end > start)
    # the run must go from outside (alpha ~ 0) to inside (alpha ~ 1)
    a_first, a_last = a[ys, xs], a[ye, np.maximum(xe - 1, 0)]
    left = sa > 0                                                    # alpha increases: ball to the right
    ok &= np.where(left, (a_first < 0.4) & (a_last > 0.6), (a_first > 0.6) & (a_last < 0.4))
    x = np.where(left, end + 0.5 - total, start - 0.5 + total)
    return x[ok], ys[ok].astype(float)


def _contour_points(alpha, band):
    """Sub-pixel edge points ``(n, 2)`` (window coordinates) from the coverage map: one per row where
    the edge is closer to vertical and one per column elsewhere (see :func:`_runs_edge`)."""
    alpha = alpha.astype(np.float64)
    gx = cv2.Sobel(alpha, cv2.CV_64F, 1, 0, ksize=3)
    gy = cv2.Sobel(alpha, cv2.CV_64F, 0, 1, ksize=3)
    xr, yr = _runs_edge(alpha, band, gx, gy)
    yc, xc = _runs_edge(alpha.T, band.T, gy.T, gx.T)
    return np.concatenate([np.stack([xr, yr], -1), np.stack([xc, yc], -1)])


def _arc_span(ms, s):
    """Angle (rad) spanned around the circle by unit vectors ``ms`` ``(n, 3)`` of a contour with ``s``."""
    e1, e2 = _frame(s / np.linalg.norm(s))
    ang = np.sort(np.arctan2(ms @ e2, ms @ e1))
    gaps = np.diff(np.concatenate([ang, ang[:1] + 2 * np.pi]))
    return 2 * np.pi - float(gaps.max())


# --------------------------------------------------------------------------------------------------
# marks
def _mark_direction(rays, wgt, s, surface=True):
    """Direction of the centre of a mark on the ball ``s`` (units of R) from its pixels' rays ``(n, 3)``
    and weights ``(n,)`` (darkness times solid angle): the pixels are back-projected onto the sphere and the
    surface-area-weighted centroid of those points (weight ``wgt t^2 / cos(incidence)``), which lies on
    the axis of a disc-shaped mark just below its centre, gives the direction (for the CC target's
    bead, the points lie behind it along its rays). Rays that miss the sphere (a bead seen beyond the
    limb) fall back to the centroid on the unit sphere. ``surface=False`` (a bead, i.e. a small
    sphere, whose image is a circle on the unit sphere around its centre's direction): that centroid."""
    b = rays @ s
    disc = b * b - (float(s @ s) - 1.0)
    hit = (disc > 0) & (b > 0)
    if surface and hit.sum() >= max(3, 0.8 * len(b)):
        t = b[hit] - np.sqrt(disc[hit])
        X = t[:, None] * rays[hit]                                    # points on the sphere
        cosi = np.abs(np.einsum("ij,ij->i", X - s, rays[hit]))        # |n . d|
        w = wgt[hit] * t * t / np.maximum(cosi, 0.05)
        C = (w @ X) / w.sum()                                         # on the mark's axis, just inside
        nc = float(np.linalg.norm(C))
        if nc > 0:
            return C / nc
    dsum = wgt @ rays
    nd = float(np.linalg.norm(dsum))
    return dsum / nd if nd > 0 else None


def _find_marks(reg, camera, tab, img, s, opt):
    filled = reg.filled
    inner = cv2.erode(filled, _disk(1), borderType=cv2.BORDER_CONSTANT, borderValue=1)
    holes = inner & (1 - reg.raw)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(holes, connectivity=8)
    roi = reg.roi
    found = []
    for i in range(1, n):
        x, y, w, h, a = (int(v) for v in stats[i])
        if a < max(1.0, 0.5 * opt.min_mark_area):
            continue
        xa, ya = max(0, x - 3), max(0, y - 3)
        xb, yb = min(roi.shape[1], x + w + 3), min(roi.shape[0], y + h + 3)
        blob = (lab[ya:yb, xa:xb] == i).view(np.uint8)
        near = cv2.dilate(blob, _disk(2))
        ring = (cv2.dilate(blob, _disk(3)) & (1 - near) & reg.raw[ya:yb, xa:xb]).astype(bool)
        win = roi[ya:yb, xa:xb]
        if not ring.any():
            continue
        Fl = float(np.median(win[ring]))
        dark = float(win[blob.astype(bool)].min())
        if Fl - dark < opt.min_contrast:
            continue
        wgt = np.where(near.astype(bool), np.maximum(Fl - win, 0), 0).astype(np.float64)
        mass = float(wgt.sum())
        if not mass > 0:
            continue
        area = mass / (Fl - dark)
        if area < opt.min_mark_area:
            continue
        sel = wgt > 0
        Y0, X0 = reg.y0 + ya, reg.x0 + xa
        Hh, Ww = tab.valid.shape
        rt = tab.rays                                                 # (H, W, 3) view
        pad = rt[max(Y0 - 1, 0):min(reg.y0 + yb + 1, Hh), max(X0 - 1, 0):min(reg.x0 + xb + 1, Ww)]
        oy, ox = Y0 - max(Y0 - 1, 0), X0 - max(X0 - 1, 0)
        pad = np.pad(pad.astype(np.float64), ((oy == 0, (reg.y0 + yb + 1 > Hh)), (ox == 0, (reg.x0 + xb + 1 > Ww)),
                                             (0, 0)), mode="edge")
        hh, ww = yb - ya, xb - xa
        rays = pad[1:1 + hh, 1:1 + ww]
        ddu = 0.5 * (pad[1:1 + hh, 2:2 + ww] - pad[1:1 + hh, 0:ww])
        ddv = 0.5 * (pad[2:2 + hh, 1:1 + ww] - pad[0:hh, 1:1 + ww])
        domega = np.linalg.norm(np.cross(ddu, ddv), axis=-1)          # solid angle of each pixel
        direction = _mark_direction(rays[sel], (wgt * domega)[sel], s, surface=True)
        bead_dir = _mark_direction(rays[sel], (wgt * domega)[sel], s, surface=False)
        if direction is None:
            continue
        with np.errstate(all="ignore"):
            pu, pv = (float(v) for v in camera.project(direction))
        colour = None
        if opt.mark_identify == "colour" and img.image.ndim == 3 and img.image.shape[2] >= 3:
            core = blob.astype(bool)
            colour = img.image[reg.y0 + ya:reg.y0 + yb, reg.x0 + xa:reg.x0 + xb, :3][core].astype(float).mean(0)
        found.append((area, pu, pv, colour, direction, bead_dir))
    if len(found) < opt.marks:
        return None, f"found {len(found)} of {opt.marks} marks"
    found.sort(key=lambda m: -m[0])
    if opt.mark_identify == "size":
        chosen = found[:opt.marks]
    else:
        chosen = []
        pool = list(found)
        for want in opt.mark_colours[:opt.marks]:
            w = np.asarray(want, float) + 1e-3
            w = w / w.sum()
            best, bd = None, np.inf
            for m in pool:
                if m[3] is None:
                    continue
                c = m[3] + 1e-3
                d = float(np.linalg.norm(c / c.sum() - w))
                if d < bd:
                    best, bd = m, d
            if best is None:
                return None, "marks: colour identification needs an RGB image"
            pool.remove(best)
            chosen.append(best)
    out = []
    for i, m in enumerate(chosen):
        on = True if opt.mark_on_surface is None or i >= len(opt.mark_on_surface) else bool(opt.mark_on_surface[i])
        d = m[4] if on else m[5]
        with np.errstate(all="ignore"):
            pix = np.array([float(v) for v in camera.project(d)])   # lifting it gives the direction back
        if not np.all(np.isfinite(pix)):
            pix = np.array([m[1], m[2]])
        out.append(MarkMeasurement(pix, d, float(m[0])))
    return out, ""


# --------------------------------------------------------------------------------------------------
def measure(image, camera, radius=None, options=None):
    """Measure ``s = O/R`` (and the marks) from one image.

    Parameters
    ----------
    image : ndarray
        ``(H, W)`` grey or ``(H, W, 3|4)`` RGB(A) (alpha ignored), uint8, uint16 or float (grey levels),
        of the camera's size.
    camera : PerspectiveCamera, UnifiedCamera or FisheyeCamera
    radius : float, optional
        Ball radius, m; gives ``O = radius * s``.
    options : MeasureOptions, optional

    Returns
    -------
    BallMeasurement
        ``ok``, or ``lost`` with a reason in :data:`LOST_REASONS`. An ``ok`` result always has a finite s
        with ``|s| > 1``.

    Raises
    ------
    ValueError
        Not an image (wrong type, dtype or shape, empty, NaN), an image whose size differs from the
        camera's, or bad options.
    """
    opt = (options or MeasureOptions()).validate()
    check_camera(camera)
    _check_image(image, camera)
    if radius is not None and not (isinstance(radius, (int, float)) and math.isfinite(radius) and radius > 0):
        raise ValueError(f"measure: radius must be a number > 0, got {radius!r}")
    try:
        with np.errstate(all="ignore"):                           # degenerate cases end as lost, not warnings
            return _measure(image, camera, radius, opt)
    except cv2.error as exc:                                      # never let OpenCV's errors escape
        return _lost("no_ball", f"OpenCV could not process the image: {str(exc).splitlines()[-1][:200]}")


def _measure(image, camera, radius, opt):
    tab = tables(camera)
    H, W = image.shape[:2]
    img = _Image(image, opt)
    f = 4 if min(H, W) >= 240 else (2 if min(H, W) >= 60 else 1)
    small = img.small(f)
    if not tab.all_valid:
        sv = _small_valid(camera, tab, f)
        if sv.shape == small.shape and sv.any():
            small = np.where(sv, small, np.float32(small[sv].min()))
    lo, hi = float(small.min()), float(small.max())
    if not hi - lo >= opt.min_contrast:
        return _lost("no_ball", "the image has no contrast")
    s8 = cv2.convertScaleAbs(small, alpha=255.0 / (hi - lo), beta=-lo * 255.0 / (hi - lo))
    t8, binary = cv2.threshold(s8, 0, 1, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    thr = lo + (t8 + 0.5) * (hi - lo) / 255.0
    n, _, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
    order = [i for i in np.argsort(-stats[1:, 4]) + 1 if stats[i, 4] * f * f >= opt.min_area][:6]
    if not order:
        return _lost("no_ball", "no bright blob large enough")
    pad = 4 + int(math.ceil(3 * opt.psf_sigma))
    margin = opt.clip_margin
    best = None
    for rank, i in enumerate(order):
        reg = _region(img, _window(stats[i], f, pad + 3, W, H), thr, opt)
        if reg is None or reg.area < opt.min_area:
            continue
        pts = _valid_contour_points(reg, tab, margin + 1)
        if len(pts) < 0.25 * len(reg.contour) or not _shape_ok(pts, opt):
            continue
        if best is None:
            best = reg
            continue
        if reg.area >= opt.ambiguity * best.area:
            return _lost("ambiguous", "two plausible balls of similar size", bbox=_bbox(best))
        break
    if best is None:
        return _lost("no_ball", "no elliptical blob")
    return _finish(best, img, camera, tab, radius, opt)


def _bbox(reg):
    return (reg.x0, reg.y0, reg.roi.shape[1], reg.roi.shape[0])


def _finish(reg, img, camera, tab, radius, opt):
    z, D = _zone(reg, opt)
    p1 = _alpha_pass1(z, reg)
    if p1 is None:
        return _lost("no_ball", "no background or ball pixels around the edge", bbox=_bbox(reg))
    a, levels = p1
    if levels[1] - levels[0] < opt.min_contrast:
        return _lost("no_ball", "too little contrast", bbox=_bbox(reg), levels=levels)
    h, w = reg.filled.shape
    ed = tab.edge_distance[reg.y0:reg.y0 + h, reg.x0:reg.x0 + w]
    clipped = bool(cv2.minMaxLoc(ed, mask=D)[0] <= opt.clip_margin)   # the ball may touch invalid pixels
    route = "contour" if (isinstance(camera, FisheyeCamera) or camera.distorted or opt.route == "contour") \
        else "moments"
    common = dict(bbox=_bbox(reg), levels=levels, route=route, clipped=clipped, area=0.0)
    if route == "moments" and clipped:
        return _lost("ball_clipped", "the ball touches the image border or the dead zone "
                     "(the contour route can use the visible arc)", **common)
    ME = cv2.moments(z.E, binaryImage=True)
    res = _estimate(z, a, ME, reg, camera, tab, route, clipped, opt)
    if isinstance(res[0], str):
        return _lost(res[0], res[1], **common)
    for _ in range(opt.refine):                                      # geometric passes, until s settles
        a2 = _alpha_geometric(z, reg, res[0], camera, tab, opt)
        if a2 is None:
            break
        res2 = _estimate(z, a2, ME, reg, camera, tab, route, clipped, opt)
        if isinstance(res2[0], str):
            break
        change = float(np.linalg.norm(res2[0] - res[0]) / np.linalg.norm(res2[0]))
        res = res2
        if change < opt.refine_tol:
            break
    s, mom, contour, area = res
    common["area"] = area
    O = None if radius is None else radius * s
    marks = []
    if opt.marks:
        marks, why = _find_marks(reg, camera, tab, img, s, opt)
        if marks is None:
            return _lost("mark_missing", why, s=s, O=O, moments=mom, contour=contour, **common)
    return BallMeasurement("ok", None, s=s, O=O, moments=mom, contour=contour, marks=marks, **common)


def _estimate(z, a, ME, reg, camera, tab, route, clipped, opt):
    """``(s, pixel moments, contour, area)`` from the band coverage ``a``, or ``(reason, message)``."""
    mom, area, contour = None, 0.0, None
    if not clipped:
        mm = _band_moments(z, a, ME, opt)
        if mm is None:
            return "no_ball", "empty region"
        mom, area = mm
        mom = mom + (reg.x0, reg.y0, 0.0, 0.0, 0.0)
    if route == "moments":
        mn = moments_to_normalised(mom, camera.ax, camera.ay, camera.u0, camera.v0)   # eq (20)
        s = s_from_moments(mn, camera.xi, opt.h2)                                       # eqs (13)-(16)
    else:
        alpha = z.E.astype(np.float32)
        aa = np.where(z.hole[z.band], 1.0, np.clip(a, -0.5, 1.5))
        alpha[z.iy[z.band], z.ix[z.band]] = aa
        band = np.zeros(alpha.shape, bool)
        band[z.iy[z.band], z.ix[z.band]] = True
        if clipped:
            area = float(alpha.sum())
        pts = _contour_points(alpha, band) + (reg.x0, reg.y0)
        if clipped and len(pts):
            iu = np.clip(np.rint(pts[:, 0]).astype(int), 0, tab.edge_distance.shape[1] - 1)
            iv = np.clip(np.rint(pts[:, 1]).astype(int), 0, tab.edge_distance.shape[0] - 1)
            pts = pts[tab.edge_distance[iv, iu] > opt.clip_margin + z.w + 1.5]
        if len(pts) < 8:
            return ("ball_clipped" if clipped else "no_ball"), "too few contour points"
        ms = lift_points(camera, pts)
        s = s_from_directions(ms)                                                       # SPEC 12.2
        if not np.all(np.isfinite(s)):
            return "no_ball", "degenerate contour"
        if clipped and _arc_span(ms, s) < opt.min_arc:
            return "ball_clipped", "the visible arc of the contour is too short"
        contour = pts
    if not (np.all(np.isfinite(s)) and float(s @ s) > 1.0):
        return "no_ball", "degenerate moments (s is not finite or |s| <= 1)"
    return s, mom, contour, area
