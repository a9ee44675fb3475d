"""Measurement of ``s = O/R`` (and of the marks) from an image of a ball.

Pipeline (:func:`measure`):

1. **Detection** on the image subsampled by 4 (2 or 1 for small images): Otsu threshold and 8-connected
   components; the candidates are the blobs of at least ``min_area`` px (full resolution), largest first
   (up to six, and not those too small to matter).
2. **Region** at full resolution in a window around a candidate: threshold just above the background
   of the window's border, outer contour (holes, i.e. the marks, filled), and a shape test (an ellipse
   fitted to the contour points away from invalid pixels must fit them to ``shape_tolerance``). The
   largest region that passes is the ball; if another one of at least ``ambiguity`` times its area
   also passes, the result is ``lost`` / ``ambiguous`` (two balls: never a blend).
3. **Sub-pixel coverage** of the pixels of the band around the region's edge (the region dilated by
   a disc of ``ceil(w)`` px minus the region eroded by the same disc, ``w = 1.5 + 2.5 psf_sigma``):
   ``alpha = (I - B) / (F - B)``, the fraction of the pixel covered by
   the ball, with the background ``B`` and the ball's level ``F`` over the covered part. A first pass
   uses the mean levels; each geometric pass (up to ``refine``, until the moments settle) then takes
   the edge geometry and fits the ball's brightness next to the limb (pixels 1.5 to 7.5 px deep) with
   ``F = a + b(phi) mu + c(phi) q`` (b, c: order-2 Fourier series of the azimuth; ``q`` the sine and
   ``mu`` the cosine of the angle between the surface normal and the ray, ``mu ~ sqrt(depth)`` at the
   occluding contour), with Lambert's ``max(0, .)`` when the fit finds a shadow, and the background
   (1.5 to 4.5 px outside) with ``B = d(phi) + e(phi) depth``; the covered part of each edge pixel
   is integrated in depth (closed form; a quadrature with a shadow). This is exact for a matte
   (Lambertian) ball under ambient and distant or camera-mounted light, and the generic first terms
   of any shading that depends on the normal. The edge geometry is **model-free** for a ball that is
   not clipped: its edge is the ellipse of the region's own pixel moments (for a camera without
   distortion the image of a sphere is a conic, eq 12; derivations §4: ``(x - g)^T N^-1 (x - g) = 4``), each
   pixel's depth is its distance to that ellipse and ``q = 1 - depth / r`` with ``r`` the local
   radius, i.e. the orthographic view of a sphere (the difference from the true ``mu(depth)`` is
   smooth and is absorbed by b, c). So the pixel moments are a property of the image alone: the same
   numbers whatever the camera given, and only eq (20) and eqs (13)-(16) use the calibration. For a
   clipped ball, a distorted camera or the fisheye (not a conic), the final passes take the exact
   silhouette cone of the current ``s`` from the camera's ray table (derivations §2: angular depth inside the
   cone, ``q = |s| sin(theta)``); for an unclipped ball, only when the contour after the image-mode
   passes is farther than ``ELLIPSE_PX`` from their ellipse (then ``refine - 1`` more passes, at least
   one). Outside the band alpha = 0, inside 1.
4. **Moment route** (unified and perspective cameras without distortion, the default): moments of
   alpha (sampling the box-filtered indicator of the region at pixel centres keeps the area and the
   centroid and adds ``1/12 px^2`` to ``n20`` and ``n02``, plus ``psf_sigma^2`` for a Gaussian blur,
   which are removed) -> pixel moments ``(gu, gv, n20, n11, n02)`` ->
   :func:`spherevs.projection.moments_to_normalised` (eq 20) -> :func:`spherevs.features.s_from_moments`
   (eqs 13-16).
   **Contour route** (always for the fisheye and for distorted cameras, on request for all): one
   sub-pixel edge point per row where the edge is closer to vertical (per column elsewhere), from the
   sum of alpha across the edge (exact for a straight edge at any angle), lifted with the camera
   (exact) and fitted by :func:`spherevs.features.s_from_directions` (derivations §12.2).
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

7. **Limb check and search** (``limb=True``, the default; :mod:`spherevs.imaging.limb`, the fit near a
   known limb compiled by :mod:`spherevs.imaging._limb_kernels`): an ``ok``
   region result is checked by a limb fit within 3 px of its limb (sub-pixel edges on ``limb_rays``
   segments, lifted with the camera, plane ``n . x = d`` on the unit sphere, ``s = n / sqrt(1 - d^2)``,
   derivations §2, eqs 5-7); it stands when the fit uses at least ``clear_limb`` of the limb and
   agrees within ``limb_agree_px`` and 5e-3. Otherwise (clutter merged with the ball, a touching
   object, an occluder, a clipped ball, a region result that disagrees) seeds from the bright blobs'
   largest inscribed discs (two thresholds) start RANSAC limb fits over a wide search, and a second
   one on the rising edges only out to 3.5 times the seed's cone angle (a matte ball whose limb is
   darker than the wall, ``mu -> 0``: its bright blob is only the lit cap), each refitted near its
   own limb when it is not acceptable or uses less than ``clear_limb``; acceptable fits (``min_limb``
   of the limb, rms <= 0.35 px, spanning ``min_arc``, brighter inside on 80 % of the points by the
   edge's sign or by the ball's own shading rising inwards, misses in one or two arcs, at least
   ``min_area``, no concentric edge 1 to 0.3 r px outside on 15 % of the limb: the inside of a dark
   limb) are ranked largest first, one per ball (:func:`_one_per_ball`: of two fits whose axes are
   within half a cone angle, e.g. the limb and a fit that trades its dark side for an occluder's
   edge, the one that uses 0.1 more of the limb or has at most 2/3 of the other's rms; two that
   differ by 2e-2 in ``s`` without being so told apart are ``ambiguous``); ``ambiguous`` when another
   ball is as large within ``ambiguity``, unless just one of those alike is clear or has its missing
   arc explained by a straight edge (:func:`_explained`: an edge crossing its disc with all its limb
   points on the centre's side and ``clear_limb`` of that side used; a circle on a cylinder's
   outline misses limb on the seen side too);
   When no seed gives an acceptable fit, more seeds (:func:`_local_seeds`: blobs of local contrast, a
   white top-hat that removes a lit wall's smooth falloff, and OpenCV's gradient Hough circles) are
   each fitted first as a tracking prediction (narrowing searches around their limb) and by RANSAC
   within 0.3 times their cone angle, then as above;
   there a fit with a concentric edge just outside is replaced by the limb found on the rising edges
   0.5 to ``0.3 r`` px outside it (the inside of a dark limb or a one-pixel dark rim,
   :func:`_ring`), or, when no limb lies there and its rms is at most 0.35 px, kept (the edges outside
   are the background's texture). A fit on ``clear_limb`` of the limb without such an edge may have an
   rms up to 0.45 px (shadow speckle).
   When these find nothing acceptable either, or only a clipped limb, each seed (of both kinds, at
   least four times ``min_area``) is searched again beside a straight occluding edge
   (:func:`_occluded_search`): the strongest Hough line of the Canny edges near its disc that is a
   step (one sign across it on 80 % of its length there) and passes within 1.1 radii of its centre;
   the pixels beyond it (from 1.5 px on the seed's side) are not searched, so the occluder's texture
   and edge no longer scatter the fit, which is acceptable on ``clear_limb`` of the limb left and at
   least half the limb (then as a clear fit: rms up to 0.45 px). Such a fit's limb is not clipped
   (the occluder is no invalid pixel).
   The region route is run again in a window around the best fit and
   kept when it agrees (with marks asked for, also with its region cut at the fitted limb, a brighter
   object behind the ball: the marks from that region, ``s`` from the fit), else the fit itself is
   the result (``route="limb"``). ``occlusion`` is
   ``"clear"`` (at least ``clear_limb`` of the limb used) or ``"partly_occluded"``, ``limb_fraction``
   the fraction used. A region result whose own edge (the ellipse of its pixel moments, or its
   contour) lies on image edges on ``clear_limb`` of its normals stands when no limb fit is found or
   marks are asked for (only the region route finds them; then it is decided before the search, which
   could not change it): the edges are not on a small circle of
   the given camera (a calibration or camera-model error, Figs 10 and 20, or a target that is not a
   sphere, Fig 19), which the limb fit cannot absorb; a region result without that support is
   ``lost``. Tracking (``prediction=``): a limb fit
   searched within ``track_px`` of the predicted limb (widening passes: ``track_px``, half of it, 2
   and 1 px), refitted on short segments around it; the full search when it fails.

Accuracy (see ``tests/test_imaging_measure.py``): better than 3e-4 relative on ``s`` for balls 40-200 px
across on noise-free renders (camera-mounted light) for every camera model; about 1e-3 at worst with
sigma = 2 grey-level noise (rms 3e-4). Speed: the compiled kernels of
:mod:`spherevs.imaging._measure_kernels` (numba) where installed, else NumPy/OpenCV (the same
numbers, about 4 to 8 times slower). Limits: a ball that is not a sphere, a shading that does not depend on the
normal alone (specular highlights at the limb, strong inter-reflections), marks that touch the limb
and clutter touching the ball bias the edge.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from ..cameras import UnifiedCamera
from ..features import s_from_directions, s_from_moments
from ..projection import moments_to_normalised
from . import _measure_kernels as _K
from .limb import (edge_candidates, fit_limb, fit_near_limb, limb_clipped, limb_directions, orthonormal_frame,
                   px_scale)
from .rays import check_camera, lift_points, tables

__all__ = ["MeasureOptions", "BallMeasurement", "MarkMeasurement", "measure", "LOST_REASONS",
           "as_gray"]

#: reasons of a ``lost`` result
LOST_REASONS = ("no_ball", "ball_clipped", "mark_missing", "ambiguous")
#: the ``occlusion`` of a result: the whole limb is seen, or only part of it (limb fit)
OCCLUSION = ("clear", "partly_occluded")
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
        Moment route (eqs 13-16) or contour plane fit (derivations §12.2); the fisheye and distorted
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
        Largest number of geometric passes of the edge coverage (0: mean levels only, about 2e-2
        accurate; 1: about 4e-4; see the module doc).
    refine_tol : float
        The passes stop once the pixel moments (image mode) or ``s`` (camera mode) change by less
        than this (relative).
    mark_on_surface : tuple of bool or None
        Per mark (target order): a disc painted on the surface (True, the default for all) or a bead
        off the surface (False: the CC target's P3 as the renderer draws it, ``(True, False)``).
    limb : bool
        Check the result against a robust fit of the limb (:mod:`spherevs.imaging.limb`) and, when
        the region route fails or disagrees (clutter, occlusion), search the limb from region seeds
        (module doc, item 7). On by default; ``False``: the region route alone.
    limb_rays : int
        Number of search segments around the limb.
    min_limb : float
        Smallest fraction of the limb (inlier segments) for an ``ok`` limb-fit result.
    clear_limb : float
        A fit that uses at least this fraction of the limb is ``clear``; below, ``partly_occluded``.
    limb_agree_px : float
        The region route's ``s`` stands when its limb is within this distance (px, about) of the limb fit.
    track_px : float
        Tracking mode (``measure(..., prediction=s)``): half-width of the search around the predicted limb, px.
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
    limb: bool = True
    limb_rays: int = 64
    min_limb: float = 0.55
    clear_limb: float = 0.85
    limb_agree_px: float = 0.4
    track_px: float = 8.0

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
        if not (isinstance(self.limb_rays, (int, np.integer)) and 16 <= self.limb_rays <= 1024):
            raise ValueError(f"measure.limb_rays must be an integer in [16, 1024], got {self.limb_rays!r}")
        for f in ("min_limb", "clear_limb"):
            v = getattr(self, f)
            if not (isinstance(v, (int, float)) and 0 < v <= 1):
                raise ValueError(f"measure.{f} must be a number in (0, 1], got {v!r}")
        for f in ("refine_tol", "min_area", "limb_agree_px", "track_px", "ambiguity", "shape_tolerance", "psf_sigma", "clip_margin", "min_arc",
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
    occlusion : {"clear", "partly_occluded"}
        The whole limb was seen, or only part of it (see the module doc, item 7).
    limb_fraction : float
        Fraction of the limb found by the limb fit (nan: not checked).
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
    occlusion: str = "clear"
    limb_fraction: float = math.nan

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
    """The valid pixels of the subsampled image and the flat indices of the others (cached)."""
    key = (id(tab), f)
    v = _SMALL_VALID.get(key)
    if v is None or v[0] is not tab:
        o = f // 2
        sv = np.ascontiguousarray(tab.valid[o::f, o::f])
        v = (tab, sv, np.flatnonzero(~sv))
        _SMALL_VALID[key] = v
        if len(_SMALL_VALID) > 16:
            _SMALL_VALID.pop(next(iter(_SMALL_VALID)))
    return v[1], v[2]


# --------------------------------------------------------------------------------------------------
# region
@functools.lru_cache(maxsize=32)
def _element(shape, r):
    """OpenCV's ``(2r+1)^2`` structuring element of ``shape`` (cv2.MORPH_ELLIPSE or MORPH_RECT), cached."""
    return cv2.getStructuringElement(shape, (2 * r + 1, 2 * r + 1))


def _disk(r):
    return _element(cv2.MORPH_ELLIPSE, r)


def _rect(r):
    return _element(cv2.MORPH_RECT, r)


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
    if _K.available():
        na, F0, B0, sB, mid, raw = _K.region_levels(roi, thr_hint, opt.min_contrast)
        if not math.isfinite(mid):
            return None
    else:
        above = (roi > thr_hint).view(np.uint8)
        na = int(np.count_nonzero(above))
        if na == 0 or na == above.size:
            return None
        F0 = float(np.mean(roi[above.view(bool)], dtype=np.float64))
        edge = np.concatenate([roi[0], roi[-1], roi[1:-1, 0], roi[1:-1, -1]])   # the window's border
        edge = edge[edge <= thr_hint].astype(np.float64)
        if edge.size < 8:
            return None
        B0 = _median(edge)
        sB = 1.4826 * _median(np.abs(edge - B0))                 # robust spread (noise, texture)
        if F0 - B0 < opt.min_contrast:
            return None
        mid = B0 + max(opt.min_contrast, 3.0 * sB, 0.1 * (F0 - B0))    # just above the background
        raw = (roi > mid).view(np.uint8)
    return _region_of(raw, x0, y0, roi, mid, B0)


def _region_of(raw, x0, y0, roi, mid, background):
    """The :class:`_Region` of the largest outer contour of the mask ``raw`` (uint8 0/1) of the window
    ``roi`` at ``(x0, y0)``, thresholded at ``mid``; None without a contour of 5 points."""
    contours, _ = cv2.findContours(raw, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    c = max(contours, key=cv2.contourArea)
    if len(c) < 5:
        return None
    filled = np.zeros_like(raw)
    cv2.drawContours(filled, [c], -1, 1, thickness=cv2.FILLED)
    return _Region(x0, y0, roi, raw, filled, c[:, 0, :], float(np.count_nonzero(filled)), mid, background)


def _median(x):
    """Median of a 1-d array (as ``np.median``, by partition)."""
    n = len(x)
    k = n // 2
    if n % 2:
        return float(np.partition(x, k)[k])
    p = np.partition(x, (k - 1, k))
    return 0.5 * (float(p[k - 1]) + float(p[k]))


def _shape_ok(pts, opt):
    """Does an ellipse fit the contour points ``(n, 2)`` to ``shape_tolerance`` (relative radius)?"""
    if len(pts) < 6:
        return False
    (cx, cy), (d1, d2), ang = cv2.fitEllipseAMS(pts.astype(np.float32))
    a, b = 0.5 * d1, 0.5 * d2
    # OpenCV jitters nearly collinear points with its global RNG (a fit about 1 px wide): such a
    # blob is no ball, and rejecting it keeps the decision independent of that RNG's state
    if not (a > 1.0 and b > 1.0 and math.isfinite(a + b + cx + cy)):
        return False
    t = math.radians(ang)
    c, s = math.cos(t), math.sin(t)
    if _K.available():
        emean, emax = _K.shape_deviation(pts, cx, cy, c, s, a, b)
    else:
        A = np.array([[c / a, -s / b], [s / a, c / b]])        # to the ellipse's unit circle
        e = np.abs(np.sqrt(np.square((pts - (cx, cy)) @ A).sum(1)) - 1.0)   # relative radial deviation
        emean, emax = float(e.mean()), float(e.max())
    tol = opt.shape_tolerance + 1.5 / min(a, b)                # integer contour points: about 1 px
    return bool(emean <= 0.5 * tol and emax <= 2 * tol)


def _valid_contour_points(reg, tab, margin):
    """Integer contour points (window coords) away from invalid pixels."""
    H, W = tab.valid.shape
    h, w = reg.roi.shape
    if tab.all_valid and min(reg.x0, reg.y0, W - reg.x0 - w, H - reg.y0 - h) >= margin:
        return reg.contour                                           # the window is away from the border
    if cv2.minMaxLoc(tab.edge_distance[reg.y0:reg.y0 + h, reg.x0:reg.x0 + w])[0] > margin:
        return reg.contour                                           # no invalid pixel near the window
    ed = tab.edge_distance[reg.y0 + reg.contour[:, 1], reg.x0 + reg.contour[:, 0]]
    return reg.contour[ed > margin]


# --------------------------------------------------------------------------------------------------
# sub-pixel coverage (derivations §4 moments of a box-filtered region) and the two routes
@dataclass
class _Zone:
    """The pixel sets of a region's window (see :mod:`spherevs.imaging._measure_kernels`)."""

    I: np.ndarray            # grey window (float32)
    flags: np.ndarray        # uint8: BAND, HOLE (band pixels of marks), INTERIOR (coverage 1)
    lists: tuple             # the brightness candidates, the background candidates and the band
    level: float             # mean level of the core next to the edge, inside the interior
    ME: np.ndarray           # moment sums (m00, m10, m01, m20, m11, m02) of the interior
    dmin: float              # distance from the band's outer side to the nearest invalid pixel
    w: float                 # half-width of the band, px
    holes: np.ndarray = None  # compiled: row runs of the marks' candidates
    alpha: np.ndarray = None  # coverage map (contour route)

    @property
    def n_band(self):
        return int(self.lists[3]) if _K.available() else len(self.lists[2][0])


def _zone(reg, tab, opt, interior=True):
    """The pixel sets: the band of half-width ``w = 1.5 + 2.5 psf_sigma`` around the region's edge
    (``D - E``: the region dilated and eroded by a disc; coverage estimated), the interior ``E``
    (coverage 1), the zone (the band and some 7 px on either side) and in it the candidates of the
    brightness fit (bright ball pixels away from the marks) and of the background fit (outside the
    region)."""
    w = 1.5 + 2.5 * opt.psf_sigma
    kb = kd = int(math.ceil(w))                                        # (a dim, shadowed limb may lie
    filled, raw = reg.filled, reg.raw                                  # outside the region: 2 px out)
    h, wd = filled.shape
    ed = tab.edge_distance[reg.y0:reg.y0 + h, reg.x0:reg.x0 + wd]
    if _K.available():
        known = None
        if not tab.all_valid:                                        # far from invalid pixels: not clipped
            known = float(cv2.minMaxLoc(ed)[0])
            known = known if known > opt.clip_margin else None
        flags, lists, level, ME, dmin, holes = _K.zone(reg.roi, filled, raw, ed, kb, kd, tab.all_valid, interior,
                                                       known)
        return _Zone(reg.roi, flags, lists, level, ME, dmin, w, holes)
    E = cv2.erode(filled, _disk(kb))
    D = cv2.dilate(filled, _disk(kd))
    zone = cv2.dilate(D, _rect(4 + kb - kd)) & (1 - cv2.erode(E, _rect(7)))
    core = cv2.erode(raw, _rect(1))
    holes = filled & (1 - raw)
    if cv2.countNonZero(holes):
        core &= 1 - cv2.dilate(holes, _rect(3))
    band = D & (1 - E)
    flags = (band << 1) | ((band & holes) << 4) | (E << 5)
    fit = zone & core
    lv = fit & E
    level = float(cv2.mean(reg.roi, lv)[0]) if cv2.countNonZero(lv) else math.nan
    m = cv2.moments(E, binaryImage=True)
    ME = np.array([m["m00"], m["m10"], m["m01"], m["m20"], m["m11"], m["m02"]])
    dmin = float(cv2.minMaxLoc(ed, mask=D)[0])
    lists = (np.nonzero(fit), np.nonzero(zone & (1 - filled)), np.nonzero(band))
    return _Zone(reg.roi, flags, lists, level, ME, dmin, w)


def _levels(z, reg):
    """Mean levels ``(background, ball)``: the window border's and the core's next to the edge."""
    B, F = reg.background, z.level
    return (B, F) if F - B > 0 else None


def _basis(c1, s1):
    """Fourier basis of order 2 in the azimuth, from its cosine and sine, ``(n, 5)``."""
    return np.stack([np.ones_like(c1), c1, s1, c1 * c1 - s1 * s1, 2 * c1 * s1], -1)


def _solve(A, b):
    """Least squares by the normal equations, with a tiny ridge."""
    AtA = A.T @ A
    AtA.flat[::AtA.shape[0] + 1] += 1e-9 * (np.trace(AtA) / len(AtA) + 1e-30)
    return np.linalg.solve(AtA, A.T @ b)


def _ellipse_par(mom, reg):
    """Image-mode geometry ``(gu, gv, q11, q12, q22)``: the region's edge is the ellipse
    ``(x - g)^T Q (x - g) = 1``, ``Q = N^-1 / 4``, of its pixel moments ``mom`` (image coordinates;
    the result in the window's of ``reg``, derivations §4: semi-axes ``2 sqrt(eig(N))``); None if N is not
    positive definite."""
    gu, gv, n20, n11, n02 = mom.tolist()
    gu, gv = gu - reg.x0, gv - reg.y0
    det = n20 * n02 - n11 * n11
    if not (det > 0 and n20 > 0):
        return None
    return np.array([gu, gv, n02 / (4 * det), -n11 / (4 * det), n20 / (4 * det)])


#: image mode also for a camera whose edge is not a conic (fisheye, distortion) when the edge is
#: within this distance of the ellipse of the region's moments, px (the coverage is then as accurate)
ELLIPSE_PX = 0.15


def _ellipse_deviation(pts, par):
    """Largest distance (px) of points ``(n, 2)`` from the ellipse of :func:`_ellipse_par` (first order)."""
    gu, gv, q11, q12, q22 = par
    px_, py_ = pts[:, 0] - gu, pts[:, 1] - gv
    qx, qy = q11 * px_ + q12 * py_, q12 * px_ + q22 * py_
    h = np.sqrt(np.maximum(px_ * qx + py_ * qy, 0.0))
    return float(np.max(np.abs((1.0 - h) * h / np.maximum(np.hypot(qx, qy), 1e-30))))


def _cone_par(s):
    """Camera-mode geometry ``(os, e1, e2, |s|, alpha, sin alpha, cos alpha)`` of the silhouette cone
    of ``s``, half-angle ``alpha = asin(1/|s|)`` (derivations §2)."""
    n = math.sqrt(float(s @ s))
    os_ = s / n
    e1, e2 = orthonormal_frame(os_)
    return np.concatenate([os_, e1, e2, [n, math.asin(1.0 / n), 1.0 / n, math.sqrt(1.0 - 1.0 / (n * n))]])


def _radial_np(mode, d, k, qs):
    """NumPy :func:`_measure_kernels._radial`: ``(q, mu)`` at depths ``d`` with scales ``k``."""
    q = 1.0 - d * k if mode == _K.MODE_IMAGE else np.abs(np.cos(d * k) - qs * np.sin(d * k))
    q = np.clip(q, 0.0, 1.0)
    return q, np.sqrt(1.0 - q * q)


def _geometry_np(mode, par, tab, reg, iy, ix):
    """NumPy :func:`_measure_kernels._geom` at window pixels ``(iy, ix)``: depth inside the edge (px),
    the scale of :func:`_radial_np`, the unit normal towards the inside, the azimuth's cosine and sine."""
    if mode == _K.MODE_IMAGE:                                        # edge = ellipse of the moments (derivations §4)
        gu, gv, q11, q12, q22 = par
        px_, py_ = ix - gu, iy - gv
        qx, qy = q11 * px_ + q12 * py_, q12 * px_ + q22 * py_
        h = np.sqrt(np.maximum(px_ * qx + py_ * qy, 1e-30))          # 1 on the edge
        qn = np.maximum(np.sqrt(qx * qx + qy * qy), 1e-30)
        ux, uy = qx / qn, qy / qn                                    # outward normal; its angle is the azimuth
        return (1.0 - h) * h / qn, qn / h, -ux, -uy, ux, uy        # depth = (1 - h) / |grad h|
    os_, e1, e2 = par[0:3], par[3:6], par[6:9]                       # silhouette cone of s (derivations §2)
    Ht, Wt = tab.valid.shape
    gy, gx = iy + reg.y0, ix + reg.x0
    flat = tab.rays_t.reshape(3, -1)

    def ray(i):
        return np.take(flat, i, axis=1).astype(np.float64)
    r = ray(gy * Wt + gx)
    c, ex, ey = os_ @ r, e1 @ r, e2 @ r
    cu = os_ @ (ray(gy * Wt + np.minimum(gx + 1, Wt - 1)) - ray(gy * Wt + np.maximum(gx - 1, 0)))
    cv = os_ @ (ray(np.minimum(gy + 1, Ht - 1) * Wt + gx) - ray(np.maximum(gy - 1, 0) * Wt + gx))
    st = np.maximum(np.hypot(ex, ey), 1e-12)
    gn = np.maximum(0.5 * np.hypot(cu, cv), 1e-20)                   # |grad cos(theta)| per px
    sa, ca = par[11], par[12]                                        # sin, cos of the cone's half-angle
    depth = np.arctan2(sa * c - ca * st, ca * c + sa * st) * st / gn   # px inside the cone
    return depth, gn / st, cu / (2 * gn), cv / (2 * gn), ex / st, ey / st


def _pass_np(z, mode, par, tab, reg, caps, shadow):
    """NumPy path of :func:`_measure_kernels.coverage_pass` (same samples, same model): the band's
    coverage and moment sums, or an int code."""
    fl = z.flags
    (fy, fx), (gy, gx), (by, bx) = z.lists
    I = z.I
    Ib = I[by, bx].astype(np.float64)
    hole = (fl[by, bx] & _K.HOLE) != 0
    if mode == _K.MODE_LEVELS:                                       # mean levels
        B, F = par
        a = (Ib - B) / (F - B)
    else:
        qs = math.sqrt(par[9] * par[9] - 1.0) if mode == _K.MODE_CAMERA else 0.0
        w = z.w
        sf = max(1, fy.size // caps[0]) if caps[0] > 0 else 1
        sb = max(1, gy.size // caps[1]) if caps[1] > 0 else 1
        fy, fx, gy, gx = fy[::sf], fx[::sf], gy[::sb], gx[::sb]
        df, kf, _, _, cf_, sf_ = _geometry_np(mode, par, tab, reg, fy, fx)
        keep = (df > w) & (df < w + 6.0)                             # next to the limb
        db, _, _, _, cb_, sb_ = _geometry_np(mode, par, tab, reg, gy, gx)
        keepb = (db < -w) & (db > -w - 3.0)
        if keep.sum() < 60 or keepb.sum() < 30:
            return 1
        # pixel averages of the basis (a pixel's depths have variance 1/12: 2-point Gauss rule)
        q2, mu2 = _radial_np(mode, df[keep, None] + np.array([-1.0, 1.0]) * _K._SQ12, kf[keep, None], qs)
        mu, q = mu2.mean(1), q2.mean(1)
        Pf = _basis(cf_[keep], sf_[keep])
        Af = np.concatenate([np.ones((len(mu), 1)), Pf * mu[:, None], Pf * q[:, None]], 1)
        If = I[fy[keep], fx[keep]].astype(np.float64)

        def fit(lit):
            c = _solve(np.concatenate([Af[:, :1], Af[:, 1:] * lit[:, None]], 1), If)
            Lc = Af[:, 1:] @ c[1:]
            return c, Lc, float(np.sqrt(np.mean((If - c[0] - np.where(lit, Lc, 0.0)) ** 2)))
        cf, _, rms = fit(np.ones(len(If), bool))                    # no shadow: F = a + L (a shadow, and
        # only then, leaves residuals above the 8-bit quantisation's 0.3 grey level)
        clamp = False
        if shadow and rms > 1.0:
            srt = np.sort(If)
            a0 = float(srt[len(If) // 50])                          # a shadow would sit at the ambient level
            lit = If > a0 + max(2.0, 0.05 * (float(srt[-1]) - a0))
            if 0.05 < (~lit).mean() < 0.7:                           # F = a + max(0, L): Lambert + ambient
                rms2, c2 = np.inf, cf
                for _ in range(4):
                    c2, L2, rms2 = fit(lit)
                    new = L2 > 0
                    if new.mean() < 0.3 or np.array_equal(new, lit):
                        break
                    lit = new
                if rms2 < 0.7 * rms:                                 # a real shadow, not an over-fit
                    cf, clamp = c2, True
        Pb, dbk = _basis(cb_[keepb], sb_[keepb]), db[keepb]
        cb = _solve(np.concatenate([Pb, Pb * dbk[:, None]], 1), I[gy[keepb], gx[keepb]].astype(np.float64))
        dd, kb, nx, ny, c1, s1 = _geometry_np(mode, par, tab, reg, by, bx)
        Pk = _basis(c1, s1)
        fb, fc = Pk @ cf[1:6], Pk @ cf[6:]

        def shade(q_, mu_, sel):
            L = fb[sel, None] * mu_ + fc[sel, None] * q_
            return cf[0] + (np.maximum(L, 0.0) if clamp else L)
        F = np.empty_like(dd)
        part = np.abs(dd) < 0.5 * (np.abs(nx) + np.abs(ny))           # the pixels the edge crosses
        if part.any() and not clamp:                                 # closed form of the covered part (camera
            G = kb[part] if mode == _K.MODE_IMAGE else qs * kb[part]  # mode: q to first order in depth)
            cW, cD, cM = _K.covered_moments_np(dd[part], nx[part], ny[part], G)
            ok = cW > 1e-12
            cWs = np.where(ok, cW, 1.0)
            F[part] = cf[0] + np.where(ok, (fb[part] * cM + fc[part] * (cW - G * cD)) / cWs, fc[part])
        elif part.any():
            dk, wk = _K.covered_np(dd[part], nx[part], ny[part])      # the covered part, in depth
            Fk = shade(*_radial_np(mode, dk, kb[part, None], qs), part)
            sw = wk.sum(1)
            lim = cf[0] + (np.maximum(fc[part], 0.0) if clamp else fc[part])   # at the limb: mu = 0, q = 1
            F[part] = np.where(sw > 1e-12, (Fk * wk).sum(1) / np.where(sw > 1e-12, sw, 1.0), lim)
        full = ~part
        if full.any():                                               # inside or outside: pixel averages
            d0 = np.maximum(dd[full], 0.0)[:, None] + np.array([-1.0, 1.0]) * _K._SQ12
            F[full] = shade(*_radial_np(mode, np.maximum(d0, 0.0), kb[full, None], qs), full).mean(1)
        B = Pk @ cb[:5] + dd * (Pk @ cb[5:])
        with np.errstate(invalid="ignore", divide="ignore"):
            a = (Ib - B) / (F - B)
    if not np.all(np.isfinite(a)):
        return 2
    a = np.where(hole, 1.0, np.clip(a, -0.5, 1.5))                  # marks at the edge count as ball
    y, x = by.astype(np.float64), bx.astype(np.float64)
    return a, np.array([a.sum(), a @ x, a @ y, a @ (x * x), a @ (x * y), a @ (y * y)]), \
        mode != _K.MODE_LEVELS and clamp


#: about the largest numbers of brightness and background candidates of a coverage pass (every k-th,
#: row-major; those at the right depth are the samples): a first geometric pass needs fewer
CAPS_FIRST, CAPS = (400, 300), (1000, 600)
_NO_RAYS = np.zeros((3, 1, 1), np.float32)


def _pass(z, mode, par, tab, reg, caps=CAPS, shadow=True):
    """One coverage pass (compiled kernel or NumPy): ``(band coverage, band moment sums (m00, m10,
    m01, m20, m11, m02) in window coordinates, a shadow was modelled)``, or None. ``shadow``: test
    for a shadow next to the limb."""
    par = np.asarray(par, np.float64)
    if _K.available():
        ab = np.empty(z.n_band)
        sums = np.empty(6)
        rays = tab.rays_t if mode == _K.MODE_CAMERA else _NO_RAYS
        code = _K.coverage_pass(z.I, z.flags, z.lists, mode, par, rays, reg.x0, reg.y0, float(z.w), caps, shadow,
                                ab, sums)
        return (ab, sums, code == 3) if code in (0, 3) else None
    out = _pass_np(z, mode, par, tab, reg, caps, shadow)
    return None if isinstance(out, int) else out


def _alpha_map(z, ab):
    """Coverage map of the window (float64): 1 on the interior, ``ab`` on the band (None: left as it
    is), 0 elsewhere (one array per zone, updated in place)."""
    if z.alpha is None:
        z.alpha = ((z.flags & _K.INTERIOR) != 0).astype(np.float64)
    if ab is None:
        return z.alpha
    if _K.available():
        _K.set_band(z.alpha, z.lists, ab)
    else:
        z.alpha[z.lists[2]] = ab
    return z.alpha


_lift_params = _K.cached_lift_params


def _s_from_pixel_moments(mom, camera, h2):
    """``s_from_moments(moments_to_normalised(mom, ax, ay, u0, v0), xi, h2)`` (eqs 20, 13-16) on
    Python floats: the same operations, the same numbers, without the small-array overhead."""
    gu, gv, m20, m11, m02 = mom.tolist()
    ax, ay, xi = float(camera.ax), float(camera.ay), float(camera.xi)
    gx, gy = (gu - float(camera.u0)) / ax, (gv - float(camera.v0)) / ay
    n20, n11, n02 = m20 / (ax * ax), m11 / (ax * ay), m02 / (ay * ay)
    if h2 == "paper":
        num = gx * gx + gy * gy
        den = 4 * n20 * gy * gy + 4 * n02 * gx * gx - 8 * n11 * gx * gy
        c = float(num == 0)
        with np.errstate(all="ignore"):
            H2 = float(np.float64(num + c / (2 * (n20 + n02)) if c else num) / np.float64(den + c))   # (13)
    else:
        lmin = 0.5 * (n20 + n02) - math.sqrt(0.25 * (n20 - n02) ** 2 + n11 * n11)
        H2 = float(np.float64(1.0) / np.float64(4 * lmin))
    t = H2 + 1 - xi * xi
    if not t > 0 or not math.isfinite(H2):
        return s_from_moments(moments_to_normalised(mom, camera.ax, camera.ay, camera.u0, camera.v0), camera.xi, h2)
    h1 = math.sqrt(t)
    sx = gx * H2 / h1
    sy = gy * H2 / h1
    rho2 = sx * sx + sy * sy
    u = H2 + (1 - xi * xi) * rho2
    if not u >= 0:
        return s_from_moments(moments_to_normalised(mom, camera.ax, camera.ay, camera.u0, camera.v0), camera.xi, h2)
    sz = (H2 + 1 - xi * xi * rho2) / (h1 + xi * math.sqrt(u))
    return np.array([sx, sy, sz])


def _moments(ME, sums, reg, opt):
    """Pixel moments ``(gu, gv, n20, n11, n02)`` (image coordinates) and area of the coverage:
    interior pixels (moment sums ``ME``) plus the band's sums.

    Sampling the box-filtered indicator of the region at pixel centres keeps the area and the
    centroid and adds ``1/12`` px^2 (plus ``psf_sigma^2``) to n20 and n02, which is removed.
    """
    m = (ME + sums).tolist()
    m00 = m[0]
    if not m00 > 0:
        return None
    gu, gv = m[1] / m00, m[2] / m00
    corr = 1.0 / 12.0 + opt.psf_sigma ** 2                         # pixel box + Gaussian blur variance
    mom = np.array([gu + reg.x0, gv + reg.y0, m[3] / m00 - gu * gu - corr, m[4] / m00 - gu * gv,
                    m[5] / m00 - gv * gv - corr])
    return mom, m00


def _moment_change(m1, m0):
    """Relative change of pixel moments: centroid over the size, second moments over their trace."""
    a = m1.tolist()
    b = m0.tolist()
    tr = abs(a[2] + a[4]) + 1e-30
    return max(max(abs(a[0] - b[0]), abs(a[1] - b[1])) / math.sqrt(tr),
               max(abs(a[2] - b[2]), abs(a[3] - b[3]), abs(a[4] - b[4])) / tr)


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
    ok = (np.abs(sa) >= sb * (1.0 - 1e-9)) & (end > start)          # (a tie, 45 degrees: both directions)
    # the run must go from outside (alpha ~ 0) to inside (alpha ~ 1)
    a_first, a_last = a[ys, xs], a[ye, np.maximum(xe - 1, 0)]
    left = sa > 0                                                    # alpha increases: ball to the right
    ok &= np.where(left, (a_first < 0.4) & (a_last > 0.6), (a_first > 0.6) & (a_last < 0.4))
    x = np.where(left, end + 0.5 - total, start - 0.5 + total)
    return x[ok], ys[ok].astype(float)


def _contour_points(alpha, z):
    """Sub-pixel edge points ``(n, 2)`` (window coordinates) from the coverage map ``alpha`` (float64)
    over the band pixels: one per row where the edge is closer to vertical and one per column
    elsewhere (see :func:`_runs_edge`)."""
    if _K.available():
        return _K.contour_points(alpha, z.lists)
    band = (z.flags & _K.BAND) != 0
    gx = cv2.Sobel(alpha, cv2.CV_64F, 1, 0, ksize=3)
    gy = cv2.Sobel(alpha, cv2.CV_64F, 0, 1, ksize=3)
    xr, yr = _runs_edge(alpha, band, gx, gy)
    yc, xc = _runs_edge(alpha.T, band.T, gy.T, gx.T)
    return np.concatenate([np.stack([xr, yr], -1), np.stack([xc, yc], -1)])


def _arc_span(ms, s):
    """Angle (rad) spanned around the circle by unit vectors ``ms`` ``(n, 3)`` of a contour with ``s``."""
    e1, e2 = orthonormal_frame(s / np.linalg.norm(s))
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


def _mark_candidates_np(reg, tab, img, s, opt):
    """The dark blobs inside the region that pass as marks: ``(area, colour, surface direction, bead
    direction)`` each (module doc, item 6), in the order of their labels."""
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
        win = roi[ya:yb, xa:xb].astype(np.float64)
        if not ring.any():
            continue
        Fl = float(np.median(win[ring]))                              # the ball's level around the blob
        dark = float(win[blob.astype(bool)].min())
        if Fl - dark < opt.min_contrast:
            continue
        wgt = np.where(near.astype(bool), np.maximum(Fl - win, 0.0), 0.0)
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
        colour = None
        if opt.mark_identify == "colour" and img.image.ndim == 3 and img.image.shape[2] >= 3:
            core = blob.astype(bool)
            colour = img.image[reg.y0 + ya:reg.y0 + yb, reg.x0 + xa:reg.x0 + xb, :3][core].astype(float).mean(0)
        found.append((area, colour, direction, bead_dir))
    return found


def _find_marks(reg, z, camera, tab, img, s, opt):
    if z.holes is not None and opt.mark_identify == "size":
        rows = _K.marks(reg.roi, z.holes, reg.raw, tab.rays_t, reg.x0, reg.y0, s, max(1.0, 0.5 * opt.min_mark_area),
                        opt.min_contrast, opt.min_mark_area)
        found = [(r[0], None, r[1:4], r[4:7] if math.isfinite(r[4]) else None) for r in rows.tolist()]
    else:
        found = _mark_candidates_np(reg, tab, img, s, opt)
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
                if m[1] is None:
                    continue
                c = m[1] + 1e-3
                d = float(np.linalg.norm(c / c.sum() - w))
                if d < bd:
                    best, bd = m, d
            if best is None:
                return None, "marks: colour identification needs an RGB image"
            pool.remove(best)
            chosen.append(best)
    dirs = []
    for i, m in enumerate(chosen):
        on = True if opt.mark_on_surface is None or i >= len(opt.mark_on_surface) else bool(opt.mark_on_surface[i])
        dirs.append(m[2] if on or m[3] is None else m[3])
    dirs = np.array(dirs, float)
    with np.errstate(all="ignore"):
        pix = np.atleast_2d(camera.project(dirs))                      # lifting it gives the direction back
        out = []
        for i, m in enumerate(chosen):
            p = pix[i]
            if not (math.isfinite(p[0]) and math.isfinite(p[1])):      # the surface direction's image
                p = np.asarray(camera.project(np.asarray(m[2], float)), float)
            out.append(MarkMeasurement(p.copy(), dirs[i], float(m[0])))
    return out, ""


# --------------------------------------------------------------------------------------------------
def measure(image, camera, radius=None, options=None, prediction=None):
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
    prediction : array_like (3,), optional
        Tracking mode: the predicted ``s`` (e.g. the previous frame's). The limb is searched within
        ``options.track_px`` px of the predicted one; when that fails, the whole image is searched.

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
    opt = options or _DEFAULT_OPTIONS
    if opt is not _VALIDATED.get(id(opt)):                        # (frozen: validated once per object)
        opt.validate()
        _VALIDATED[id(opt)] = opt
        if len(_VALIDATED) > 32:
            _VALIDATED.pop(next(iter(_VALIDATED)))
    tab = _camera_tables(camera)
    _check_image(image, camera)
    if radius is not None and not (isinstance(radius, (int, float)) and math.isfinite(radius) and radius > 0):
        raise ValueError(f"measure: radius must be a number > 0, got {radius!r}")
    if prediction is not None:
        prediction = np.asarray(prediction, float)
        q = float(prediction @ prediction) if prediction.shape == (3,) else math.nan   # (nan or inf: not finite)
        if not 1.0 < q < math.inf:
            raise ValueError(f"measure: prediction must be 3 finite numbers with |s| > 1, got {prediction!r}")
    try:
        with np.errstate(all="ignore"):                           # degenerate cases end as lost, not warnings
            if prediction is not None and opt.limb:
                r = _track(image, camera, tab, radius, opt, prediction)
                if r is not None:
                    return r
            r0 = _measure(image, camera, tab, radius, opt)
            return _limb_stage(r0, image, camera, tab, radius, opt) if opt.limb else r0
    except cv2.error as exc:                                      # never let OpenCV's errors escape
        return _lost("no_ball", f"OpenCV could not process the image: {str(exc).splitlines()[-1][:200]}")


_CHECKED = {}
_VALIDATED = {}
_DEFAULT_OPTIONS = MeasureOptions()


def _camera_tables(camera):
    """:func:`~spherevs.imaging.rays.check_camera` and the ray tables of ``camera``, remembered for the
    last few camera objects (frozen dataclasses; the object is kept so its id is not reused)."""
    hit = _CHECKED.get(id(camera))
    if hit is not None and hit[0] is camera:
        return hit[1]
    check_camera(camera)
    tab = tables(camera)
    _CHECKED[id(camera)] = (camera, tab)
    if len(_CHECKED) > 8:
        _CHECKED.pop(next(iter(_CHECKED)))
    return tab


def _measure(image, camera, tab, radius, opt):
    H, W = image.shape[:2]
    img = _Image(image, opt)
    f = 4 if min(H, W) >= 240 else (2 if min(H, W) >= 60 else 1)
    plain = image.dtype == np.uint8 and image.ndim == 2 and opt.polarity == "bright"
    o = f // 2
    small = np.ascontiguousarray(image[o::f, o::f]) if plain else img.small(f)
    if not tab.all_valid:
        sv, bad = _small_valid(camera, tab, f)
        if sv.shape == small.shape and len(bad) < sv.size:          # pixels that see nothing: the darkest level
            small = small.copy() if small.base is not None or not small.flags.writeable else small
            small.ravel()[bad] = cv2.minMaxLoc(small, sv.view(np.uint8))[0]
    lo, hi = (float(v) for v in cv2.minMaxLoc(small)[:2])
    if not hi - lo >= opt.min_contrast:
        return _lost("no_ball", "the image has no contrast")
    if plain:                                                        # 8-bit grey: Otsu on the grey levels
        s8, lo, hi = small, 0.0, 255.0
    else:
        s8 = cv2.convertScaleAbs(small, alpha=255.0 / (hi - lo), beta=-lo * 255.0 / (hi - lo))
    if _K.available():
        t8, stats = _K.blobs(s8)                                     # Otsu and 8-connected blobs
    else:
        t8, binary = cv2.threshold(s8, 0, 1, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        stats = cv2.connectedComponentsWithStats(binary, connectivity=8)[2]
    thr = lo + (t8 + 0.5) * (hi - lo) / 255.0
    amin = opt.min_area / (f * f)                                    # largest first (then by position)
    big = [(-r[4], r[1], r[0], r[2], r[3], i + 1) for i, r in enumerate(stats[1:].tolist()) if r[4] >= amin]
    order = [b[5] for b in sorted(big)][:6]
    if not order:
        return _lost("no_ball", "no bright blob large enough")
    pad = 4 + int(math.ceil(3 * opt.psf_sigma))
    margin = opt.clip_margin
    found = []                                                       # the plausible balls
    for i in order:
        if found and stats[i, 4] * f * f < 0.5 * opt.ambiguity * found[0].area:
            break                                                    # too small to be the ball or a rival
        reg = _region(img, _window(stats[i], f, pad + 3, W, H), thr, opt)
        if reg is None or reg.area < opt.min_area:
            continue
        pts = _valid_contour_points(reg, tab, margin + 1)
        if len(pts) < 0.25 * len(reg.contour) or not _shape_ok(pts, opt):
            continue
        found.append(reg)
        found.sort(key=lambda r: (-r.area, r.y0, r.x0))              # the largest first, whatever the order
    if not found:
        return _lost("no_ball", "no elliptical blob")
    if len(found) > 1 and found[1].area >= opt.ambiguity * found[0].area:
        return _lost("ambiguous", "two plausible balls of similar size", bbox=_bbox(found[0]))
    return _finish(found[0], img, camera, tab, radius, opt)


def _bbox(reg):
    return (reg.x0, reg.y0, reg.roi.shape[1], reg.roi.shape[0])


def _finish(reg, img, camera, tab, radius, opt):
    exact_camera = isinstance(camera, UnifiedCamera) and not camera.distorted
    route = "contour" if (not exact_camera or opt.route == "contour") else "moments"
    z = _zone(reg, tab, opt, interior=route == "contour")            # (the interior: for the coverage map)
    levels = _levels(z, reg)
    if levels is None:
        return _lost("no_ball", "no background or ball pixels around the edge", bbox=_bbox(reg))
    if levels[1] - levels[0] < opt.min_contrast:
        return _lost("no_ball", "too little contrast", bbox=_bbox(reg), levels=levels)
    clipped = z.dmin <= opt.clip_margin                            # the ball may touch invalid pixels
    common = dict(bbox=_bbox(reg), levels=levels, route=route, clipped=clipped, area=0.0)
    if route == "moments" and clipped:
        return _lost("ball_clipped", "the ball touches the image border or the dead zone "
                     "(the contour route can use the visible arc)", **common)
    out = _pass(z, _K.MODE_LEVELS, levels, tab, reg)                 # first pass: the mean levels
    if out is None:
        return _lost("no_ball", "no coverage", **common)
    ab, sums, _ = out
    mom = area = s = contour = None
    if not clipped:
        mm = _moments(z.ME, sums, reg, opt)
        if mm is None:
            return _lost("no_ball", "empty region", **common)
        mom, area = mm
    # image mode: the edge of an unclipped ball is close to the ellipse of the region's own pixel
    # moments, exactly so (a conic, eq 12) for a camera without distortion: the coverage then uses the
    # image alone. Otherwise (distortion, fisheye) the image-mode passes are tentative: the final
    # contour tells how far the edge is from the ellipse of the moments: closer than ELLIPSE_PX, they
    # stand; else (and for a clipped ball) the edge is the silhouette cone of the current s, from the
    # camera (derivations §2), for refine - 1 more passes (at least one).
    exact_image = exact_camera and not clipped
    tentative = not exact_image and not clipped and opt.refine > 1
    image_mode = exact_image or tentative
    fresh = False                                                    # s and contour are from ab
    k, budget = 0, opt.refine
    while k < budget:                                                # geometric passes, until they settle
        k += 1
        if image_mode:
            par = _ellipse_par(mom, reg)
        else:
            if not fresh:
                est = _contour_estimate(ab, z, reg, camera, tab, clipped, opt)
                if isinstance(est[0], str):
                    return _lost(est[0], est[1], moments=mom, **common)
                s, contour = est[:2]
            par = _cone_par(s)
        if par is None:
            break
        out = _pass(z, _K.MODE_IMAGE if image_mode else _K.MODE_CAMERA, par, tab, reg,
                    CAPS_FIRST if k < budget else CAPS)
        if out is None:
            break
        mm = None if clipped else _moments(z.ME, out[1], reg, opt)
        if not clipped and mm is None:
            break
        if image_mode:
            change = _moment_change(mm[0], mom)
            fresh = False
        else:
            est = _contour_estimate(out[0], z, reg, camera, tab, clipped, opt)
            if isinstance(est[0], str):
                break
            change = float(np.linalg.norm(est[0] - s) / np.linalg.norm(est[0]))
            s, contour = est[:2]
            fresh = True
        ab, sums = out[0], out[1]
        if mm is not None:
            mom, area = mm
        if tentative and (k == budget or change < opt.refine_tol):   # is the edge an ellipse, nearly?
            est = _contour_estimate(ab, z, reg, camera, tab, clipped, opt, _ellipse_par(mom, reg))
            if isinstance(est[0], str):
                return _lost(est[0], est[1], moments=mom, **common)
            s, contour, dev = est
            fresh, tentative = True, False
            if dev < ELLIPSE_PX:
                exact_image = True
                break
            image_mode = False                                       # no: the cone of s
            budget = k + max(1, opt.refine - 1)
            continue
        if change < opt.refine_tol:
            break
    if route == "moments":
        s = _s_from_pixel_moments(mom, camera, opt.h2)                   # eqs (20), (13)-(16)
    elif not fresh:
        est = _contour_estimate(ab, z, reg, camera, tab, clipped, opt)
        if isinstance(est[0], str):
            return _lost(est[0], est[1], moments=mom, **common)
        s, contour = est[:2]
    if clipped:
        area = float(z.ME[0] + ab.sum())
    if not (np.all(np.isfinite(s)) and float(s @ s) > 1.0):
        return _lost("no_ball", "degenerate moments (s is not finite or |s| <= 1)", **common)
    common["area"] = area
    O = None if radius is None else radius * s
    marks = []
    if opt.marks:
        marks, why = _find_marks(reg, z, camera, tab, img, s, opt)
        if marks is None:
            return _lost("mark_missing", why, s=s, O=O, moments=mom, contour=contour, **common)
    return BallMeasurement("ok", None, s=s, O=O, moments=mom, contour=contour, marks=marks, **common)


def _contour_estimate(ab, z, reg, camera, tab, clipped, opt, epar=None):
    """Contour route (derivations §12.2): ``(s, contour px, deviation)`` from the band's coverage ``ab``, or
    ``(reason, message)``; the deviation is that of the contour from the ellipse ``epar`` (window
    coordinates, see :func:`_ellipse_deviation`), nan without it."""
    lp = _lift_params(camera) if _K.available() else None
    if lp is not None and not clipped:                               # compiled, in one call
        pts, s, dev, z.alpha = _K.contour_fit(z.flags, z.lists, ab, reg.x0, reg.y0, lp, epar)
        if len(pts) < 8:
            return "no_ball", "too few contour points"
        sx, sy, sz = s.tolist()
        if not math.isfinite(sx + sy + sz):
            return "no_ball", "degenerate contour"
        if not sx * sx + sy * sy + sz * sz > 1.0:
            return "no_ball", "degenerate contour (|s| <= 1)"
        return s, pts, dev
    pts = _contour_points(_alpha_map(z, ab), z)
    dev = math.nan if epar is None or len(pts) == 0 else _ellipse_deviation(pts, epar)
    pts = pts + (reg.x0, reg.y0)
    if clipped and len(pts):                                         # only the points away from invalid pixels
        iu = np.clip(np.rint(pts[:, 0]).astype(int), 0, tab.edge_distance.shape[1] - 1)
        iv = np.clip(np.rint(pts[:, 1]).astype(int), 0, tab.edge_distance.shape[0] - 1)
        pts = pts[tab.edge_distance[iv, iu] > opt.clip_margin + z.w + 1.5]
    if len(pts) < 8:
        return ("ball_clipped" if clipped else "no_ball"), "too few contour points"
    ms = _K.lift(camera, pts) if _K.available() else None
    if ms is None:
        ms = lift_points(camera, pts)
    s = _K.plane_s(ms) if _K.available() else s_from_directions(ms)                    # derivations §12.2
    if not np.all(np.isfinite(s)):
        return "no_ball", "degenerate contour"
    if clipped and _arc_span(ms, s) < opt.min_arc:
        return "ball_clipped", "the visible arc of the contour is too short"
    if not float(s @ s) > 1.0:
        return "no_ball", "degenerate contour (|s| <= 1)"
    return s, pts, dev


# --------------------------------------------------------------------------------------------------
# the limb: check, search from seeds, tracking (module doc, item 7)
def _window_fn(img):
    return img.gray


def _px_scale(camera, s):
    """About how many radians of cone angle one pixel is at the limb of ``s``, and the limb radius, px
    (:func:`spherevs.imaging.limb.px_scale`)."""
    return px_scale(camera, s)


def _agree(f_s, s, camera):
    """Distance (px, about) between the limbs of two ``s``: the relative difference times the limb radius."""
    _, rpx = _px_scale(camera, s)
    return float(np.linalg.norm(f_s - s) / np.linalg.norm(s)) * rpx


def _agrees(f_s, s, camera, opt, rpx=None):
    """The region route's ``s`` stands next to a limb fit ``f_s``: limbs within ``limb_agree_px`` and
    ``s`` within 5e-3 (relative; the limb fit itself is within about 0.1 px / radius px)."""
    rel = float(np.linalg.norm(f_s - s) / np.linalg.norm(s))
    if rpx is None:
        rpx = _px_scale(camera, s)[1]
    return rel <= 5e-3 and rel * rpx <= opt.limb_agree_px


def _limb_result(f, camera, radius, opt, r0=None, tab=None, clipped=None):
    """The result of an acceptable limb fit ``f``; ``clipped``: known already (:func:`fit_near_limb`), else
    tested here (with ``tab``: :func:`spherevs.imaging.limb.limb_clipped`; without, the segments alone)."""
    if clipped is None:
        clipped = f.visible < 0.999
        if tab is not None and not clipped:                         # the limb near invalid pixels
            clipped = limb_clipped(f, camera, tab.edge_distance, opt.clip_margin)
    exact = isinstance(camera, UnifiedCamera) and not camera.distorted
    if clipped and exact and opt.route == "moments":              # as the region route (module doc, item 5)
        return _lost("ball_clipped", "the ball touches the image border or the dead zone (the limb fit "
                     "on its visible arc is given with route='contour')", s=f.s, route="limb", contour=f.points)
    occl = "clear" if f.used >= opt.clear_limb else "partly_occluded"
    return BallMeasurement("ok", None, s=f.s, O=None if radius is None else radius * f.s, contour=f.points,
                           route="limb", clipped=clipped, occlusion=occl, limb_fraction=f.used,
                           bbox=None if r0 is None else r0.bbox, levels=None if r0 is None else r0.levels,
                           message=f"limb fit on {f.used:.0%} of the limb, rms {f.rms:.2f} px")


def _limb_clipped(f, camera, tab, opt):
    """The limb of the fit ``f`` is clipped (as :func:`_limb_result` tells)."""
    return f.visible < 0.999 or limb_clipped(f, camera, tab.edge_distance, opt.clip_margin)


def _limb_ok(f, opt, hidden=False):
    """An acceptable limb fit: enough of the limb, all around enough, small residuals, mostly
    brighter inside than outside (the working grey image is brighter on the ball), at least
    ``min_area`` large and no concentric edge just outside it. ``hidden``: the fit's segments beyond
    an occluding edge are marked unseen (:func:`_occluded_search`); enough of the limb is then
    ``clear_limb`` of the seen part and at least half the limb."""
    enough = f.used >= max(0.5, opt.clear_limb * f.visible) if hidden else f.used >= opt.min_limb
    return (f.s is not None and enough and f.rms <= _rms_max(f, opt, hidden) and f.span >= opt.min_arc
            and f.falling >= 0.8 and (f.used >= opt.clear_limb or f.grouped >= 0.7) and float(f.s @ f.s) > 1.0
            and math.pi * f.radius_px ** 2 >= opt.min_area and f.outer < 0.15)


def _rms_max(f, opt, hidden=False):
    """Largest rms residual (px) of an acceptable limb fit: 0.35 px, and 0.45 px for a fit on at least
    ``clear_limb`` of the limb without a concentric edge just outside it (``outer < 0.15``: shadow speckle
    scatters the edge points by some 0.4 px, and a wrong circle cannot meet the image edges all around
    the limb; with such an edge, points on both sides of a one-pixel dark rim give the same rms).
    ``hidden`` (:func:`_limb_ok`): ``clear_limb`` of the seen part of the limb counts as clear."""
    clear = f.used >= opt.clear_limb * (f.visible if hidden else 1.0)
    return 0.45 if clear and f.outer < 0.15 else 0.35


def _edge_support(r, img, tab, opt, n=64):
    """Fraction of ``n`` normals to the region's edge carrying an image edge within 1 px of it, whatever
    the calibration: the ellipse of the region's pixel moments (moment route), or ``n`` of its contour
    points with the normals from their centroid (contour route)."""
    if r.moments is not None:
        gu, gv, n20, n11, n02 = (float(x) for x in r.moments)
        Nm = np.array([[n20, n11], [n11, n02]])
        w, V = np.linalg.eigh(Nm)
        if not (np.all(np.isfinite(w)) and w.min() > 0):
            return 0.0
        t = np.arange(n) * (2 * np.pi / n)
        q = 2.0 * (np.stack([np.cos(t), np.sin(t)], 1) * np.sqrt(w)) @ V.T   # (x - g)^T N^-1 (x - g) = 4
        nrm = q @ np.linalg.inv(Nm)
        p = q + (gu, gv)
    elif r.contour is not None and len(r.contour) >= n:
        p = np.asarray(r.contour, float)[np.linspace(0, len(r.contour) - 1, n).astype(int)]
        nrm = p - p.mean(0)
    else:
        return 0.0
    nrm = nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    tc, _, ri, _, _, _ = edge_candidates(_window_fn(img), tab.valid, p - 3.0 * nrm, p + 3.0 * nrm, 0.5,
                                         0.5 * opt.min_contrast, 3)
    return float(len(np.unique(ri[np.abs(tc - 3.0) < 1.0]))) / n


def _verify(r, img, camera, tab, opt):
    """Limb fit within 3 px of an ``ok`` region result's limb: ``(fit, limb radius px)``, or None."""
    f, rpx, _ = fit_near_limb(_window_fn(img), camera, tab.valid, tab.edge_distance, r.s, 3.0, passes=(1.5, 1.0),
                              n_rays=opt.limb_rays, min_step=0.5 * opt.min_contrast, psf_sigma=opt.psf_sigma,
                              clip_margin=opt.clip_margin)
    return None if f is None else (f, rpx)


def _seeds(image, img, camera, tab, opt):
    """Seeds ``s0`` from the bright blobs of the subsampled image: the centre and radius of the largest
    disc inside each (distance transform), lifted with the camera."""
    H, W = image.shape[:2]
    f = 4 if min(H, W) >= 240 else (2 if min(H, W) >= 60 else 1)
    small = img.small(f)
    if not tab.all_valid:
        sv, bad = _small_valid(camera, tab, f)
        if sv.shape == small.shape and len(bad) < sv.size:
            small = small.copy()
            small.ravel()[bad] = cv2.minMaxLoc(small, sv.view(np.uint8))[0]
    lo, hi = (float(v) for v in cv2.minMaxLoc(small)[:2])
    if not hi - lo >= opt.min_contrast:
        return []
    s8 = cv2.convertScaleAbs(small, alpha=255.0 / (hi - lo), beta=-lo * 255.0 / (hi - lo))
    t8, _ = cv2.threshold(s8, 0, 1, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    amin = opt.min_area / (f * f)
    rmin = max(1.0, 0.5 * math.sqrt(amin / math.pi))
    picks = []
    for thr in (t8, 0.5 * (t8 + 255.0)):                          # Otsu's threshold, and one above it
        binary = (s8 > thr).view(np.uint8)
        d = cv2.distanceTransform(np.pad(binary, 1), cv2.DIST_L2, 3)[1:-1, 1:-1]
        for _ in range(8):                                        # the largest inscribed discs, greedily
            _, mx, _, (x, y) = cv2.minMaxLoc(d)
            if mx < rmin:
                break
            cv2.circle(d, (x, y), int(math.ceil(mx)), 0, -1)
            if any(math.hypot(x - a, y - b) < 0.5 * max(mx, m) and abs(mx - m) < 0.3 * max(mx, m)
                   for a, b, m in picks):
                continue
            picks.append((x, y, mx))
    return _disc_seeds(camera, picks, f)


def _disc_seeds(camera, discs, f):
    """Seeds ``s0`` from discs ``(x, y, r)`` of an image subsampled by ``f`` (pixel ``i`` of it is pixel
    ``f i + f // 2`` of the image): the centre and four rim points lifted with the camera, the mean
    angle between them the cone angle."""
    o = f // 2
    seeds = []
    for x, y, mx in discs:
        uv = np.array([x * f + o, y * f + o], float)
        r = mx * f
        ms = np.asarray(lift_points(camera, np.array([uv, uv + (r, 0.0), uv - (r, 0.0), uv + (0.0, r),
                                                        uv - (0.0, r)])), float)
        ang = float(np.mean(np.arccos(np.clip(ms[1:] @ ms[0], -1, 1))))
        if not (math.isfinite(ang) and 0 < ang < 0.5 * math.pi):
            continue
        seeds.append(ms[0] / math.sin(ang))
    return seeds


def _local_seeds(image, img, camera, tab, opt):
    """More seeds, for a scene where those of :func:`_seeds` give no acceptable limb: (1) the largest
    discs inside the blobs of local contrast (the image subsampled by 4 minus its morphological
    opening by a disc of 20 px, i.e. 80 px at full resolution, box-smoothed: a white top-hat, which
    removes the wall's smooth light falloff that joins the ball to a lit wall in the global Otsu
    threshold), holes of shadow speckle closed; (2) circles of OpenCV's gradient Hough transform
    (``HOUGH_GRADIENT_ALT``) on the image subsampled by 2, which need no polarity (a coloured ball
    darker than its background in grey) and no closed blob (an occluded or touching ball)."""
    H, W = image.shape[:2]
    if min(H, W) < 60:
        return []
    rmin = max(1.0, 0.5 * math.sqrt(opt.min_area / 16.0 / math.pi))    # px of the image subsampled by 4
    seeds = []
    small = img.small(4)
    if not tab.all_valid:
        sv, bad = _small_valid(camera, tab, 4)
        if sv.shape == small.shape and len(bad) < sv.size:
            small = small.copy()
            small.ravel()[bad] = cv2.minMaxLoc(small, sv.view(np.uint8))[0]
    top = small - cv2.blur(cv2.morphologyEx(small, cv2.MORPH_OPEN, _disk(20)), (9, 9))
    lo, hi = (float(v) for v in cv2.minMaxLoc(top)[:2])
    if hi - lo >= opt.min_contrast:
        t8 = cv2.convertScaleAbs(top, alpha=255.0 / (hi - lo), beta=-lo * 255.0 / (hi - lo))
        thr, _ = cv2.threshold(t8, 0, 1, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        binary = cv2.morphologyEx((t8 > thr).view(np.uint8), cv2.MORPH_CLOSE, _rect(1))
        d = cv2.distanceTransform(np.pad(binary, 1), cv2.DIST_L2, 3)[1:-1, 1:-1]
        discs = []
        for _ in range(6):
            _, mx, _, (x, y) = cv2.minMaxLoc(d)
            if mx < rmin:
                break
            cv2.circle(d, (x, y), int(math.ceil(mx)), 0, -1)
            discs.append((x, y, mx))
        seeds += _disc_seeds(camera, discs, 4)
    half = img.small(2)
    lo, hi = (float(v) for v in cv2.minMaxLoc(half)[:2])
    if hi - lo >= opt.min_contrast:
        h8 = cv2.convertScaleAbs(half, alpha=255.0 / (hi - lo), beta=-lo * 255.0 / (hi - lo))
        cs = cv2.HoughCircles(h8, cv2.HOUGH_GRADIENT_ALT, dp=1.5, minDist=4, param1=150, param2=0.6,
                              minRadius=int(max(2, 2 * rmin)), maxRadius=0)
        if cs is not None:
            seeds += _disc_seeds(camera, [tuple(c) for c in cs[0][:8].tolist()], 2)
    return seeds


@dataclass(frozen=True)
class _Masked:
    """A camera table whose ``valid`` pixels exclude the far side of an occluding edge."""
    valid: np.ndarray
    edge_distance: np.ndarray
    all_valid: bool = False


def _straight_edges(img, c, r, opt, k=1):
    """Straight image edges near a disc (centre ``c``, radius ``r``, px): the ``k`` strongest lines
    ``(n, d)`` (``n . x = d``, px, ``|n| = 1``) of the Hough transform of the Canny edges (thresholds
    of an edge of ``min_contrast / 2`` grey levels per px) in a window 1.6 r either side of ``c``,
    with at least ``r`` edge pixels and a step across them near ``c`` (of the 16 strongest)."""
    H, W = img.image.shape[:2]
    h = 1.6 * r
    x0, y0 = int(max(0, c[0] - h)), int(max(0, c[1] - h))
    x1, y1 = int(min(W, c[0] + h + 1)), int(min(H, c[1] + h + 1))
    if x1 - x0 < 8 or y1 - y0 < 8:
        return []
    g = img.gray(x0, y0, x1, y1)
    lo, hi = (float(v) for v in cv2.minMaxLoc(g)[:2])
    if not hi - lo >= opt.min_contrast:
        return []
    sc = 255.0 / (hi - lo)
    e = cv2.Canny(cv2.convertScaleAbs(g, alpha=sc, beta=-lo * sc), 4.0 * sc * opt.min_contrast,
                  8.0 * sc * opt.min_contrast, L2gradient=True)     # Sobel: 8 times the slope
    L = cv2.HoughLines(e, 1, math.pi / 180, int(max(8, r)))
    out = []
    for rho, th in ([] if L is None else L[:16, 0, :].tolist()):   # (the strongest, by votes)
        n = np.array([math.cos(th), math.sin(th)])
        d = rho + float(n @ (x0, y0))
        if any(abs(float(n @ m)) > 0.998 and abs(d - math.copysign(1.0, float(n @ m)) * e_) < 3.0
               for m, e_ in out):                                   # the same edge again
            continue
        # a step edge: levels 2 px either side differ by min_contrast / 2, one way, on 80 % of it
        # within max(r, 12) px of the foot of c (not a chance alignment of texture or noise)
        tv = np.array([-n[1], n[0]])
        lam = np.arange(-max(r, 12.0), max(r, 12.0) + 0.5, 1.0)
        p = np.asarray(c, float) - (float(n @ c) - d) * n + np.outer(lam, tv)   # about the foot of c
        q = np.concatenate([p + 2.0 * n, p - 2.0 * n]) - (x0, y0)
        ins = np.all((q >= 0) & (q <= (x1 - x0 - 1, y1 - y0 - 1)), 1)
        ins = ins[:len(p)] & ins[len(p):]
        if ins.sum() < 0.5 * len(p):
            continue
        q = q.reshape(2, -1, 2)[:, ins].astype(np.float32)
        v = cv2.remap(g, q[..., 0], q[..., 1], cv2.INTER_LINEAR)
        dv = v[0] - v[1]
        big = np.abs(dv) >= 0.5 * opt.min_contrast
        if max(np.mean(big & (dv > 0)), np.mean(big & (dv < 0))) < 0.8:
            continue
        out.append((n, d))
        if len(out) >= k:
            break
    return out


def _occluded_search(seeds, img, camera, tab, opt):
    """Limb fits of a ball partly hidden along a straight edge (a box in front): for each seed, the
    straight edge (:func:`_straight_edges`) that crosses its disc (within 1.1 times its radius of its
    centre) hides its far side (from 1.5 px on the seed's side of the edge); the search of
    :func:`_search` (``near``) there, acceptable on ``clear_limb`` of the seen limb (``_limb_ok``'s
    ``hidden``): the occluder's texture and edge, whose points scatter a fit on the whole circle, are
    not searched. The fits, seen whole again (the occluder is not an invalid pixel), largest first."""
    H, W = img.image.shape[:2]
    fits = []
    for s0 in seeds:
        with np.errstate(all="ignore"):
            c = np.asarray(camera.project(s0), float)
        _, rpx = _px_scale(camera, s0)
        if not (np.all(np.isfinite(c)) and math.isfinite(rpx)) or math.pi * rpx ** 2 < 4 * opt.min_area:
            continue                                                # (a seed that small: not a hidden ball)
        for n, d in _straight_edges(img, c, rpx, opt):
            e = float(n @ c) - d                                    # the seed's side: sign of e
            if abs(e) >= 1.1 * rpx:
                continue
            side = -1.0 if e >= 0 else 1.0
            t = np.array([-n[1], n[0]])
            p0 = (d - side * 1.5) * n
            B = 4.0 * (H + W)
            poly = np.array([p0 - B * t, p0 + B * t, p0 + B * t + side * B * n, p0 - B * t + side * B * n])
            m = np.zeros((H, W), np.uint8)
            cv2.fillPoly(m, [np.round(poly).astype(np.int32)], 1)
            masked = _Masked(tab.valid & ~m.view(bool), tab.edge_distance)
            fits += [replace(f, visible=1.0)
                     for f in _search([s0], img, camera, masked, opt, near=True, hidden=True)]
    fits.sort(key=lambda g: (-_size(g.s), -g.used))
    return fits


def _explained(f, img, camera, opt):
    """A partly occluded fit ``f`` whose hidden part a straight edge explains: an edge of
    :func:`_straight_edges` crossing its disc with all of its limb points on the centre's side and
    ``clear_limb`` of that side of the limb used (an occluder in front; a circle fitted to a
    non-spherical object misses limb on the seen side too)."""
    with np.errstate(all="ignore"):
        c = np.asarray(camera.project(f.s), float)
        q = np.asarray(camera.project(limb_directions(f.s, opt.limb_rays)), float)
    r = f.radius_px
    if not (np.all(np.isfinite(c)) and math.isfinite(r)) or len(f.points) < 5:
        return False
    q = q[np.all(np.isfinite(q), 1)]
    for n, d in _straight_edges(img, c, r, opt):
        e = float(n @ c) - d
        if abs(e) >= r:
            continue
        sd = math.copysign(1.0, e)
        seen = float(np.mean(sd * (q @ n - d) > 0))
        if np.all(sd * (f.points @ n - d) > -1.0) and f.used >= opt.clear_limb * seen:
            return True
    return False


def _apart(s, t):
    """``(angle between the axes, cone angle of s, cone angle of t)`` of two balls' ``s`` (rad; the cone
    angle ``asin(1 / |s|)``)."""
    ns, nt = math.sqrt(float(s @ s)), math.sqrt(float(t @ t))
    return math.acos(min(1.0, float(s @ t) / (ns * nt))), math.asin(1.0 / ns), math.asin(1.0 / nt)


def _distinct(seeds, done, tol=0.1):
    """The ``seeds`` that differ from those of ``done`` and from each other: axes more than ``tol`` of
    the cone angle apart or cone angles more than ``tol`` (relative) apart (the same blob found twice
    gives the same fits)."""
    out = []
    for s in seeds:
        if not any(ang < tol * a and abs(b - a) < tol * a
                   for ang, a, b in (_apart(s, t) for t in list(done) + out)):
            out.append(s)
    return out


def _search(seeds, img, camera, tab, opt, near=False, hidden=False):
    """Robust limb fits from the seeds (RANSAC, wide search), the acceptable ones, best first.

    Each seed is searched twice: with both edge signs over ``0.4`` to ``2`` times its cone angle, and
    with the rising edges only (darker inside, outwards) out to ``3.5`` times it, which finds the limb
    of a matte ball whose limb is darker than its background (``mu -> 0`` at the occluding contour,
    derivations §2) when the seed is only its highlight. A fit that is not acceptable is fitted again
    near its own limb (both signs, as :func:`_verify`). Brighter inside (``falling``) is the edge's sign
    or, where that fails, the ball's own shading (:func:`_ball_side`).

    ``near``: each seed is first fitted as a prediction of the tracking mode (narrowing searches
    ``max(4, 0.35 r)`` px, half of it, 2 and 1 px around its limb, then refitted on segments 3 px
    wide) and by RANSAC within 0.3 times its cone angle of its limb: the seeds of :func:`_local_seeds`
    are close to the limb (within some 0.3 r) but the wide RANSAC search around them can prefer the
    strong edges of shadow speckle or clutter; ``_search_ok`` then looks outside a fit that has a
    concentric edge just outside it (:func:`_ring`)."""
    fits = []
    for k, s0 in enumerate(seeds):
        a0 = math.asin(1.0 / math.sqrt(float(s0 @ s0)))
        tries = [(None, 0.6 * a0, 1.0 * a0), (1, 0.5 * a0, min(2.5 * a0, 1.2 - a0))]
        if near:
            tries[:0] = [("near", 0.0, 1.0), (None, 0.3 * a0, 0.3 * a0)]
        for sign, inner, outer in tries:
            if outer <= 0:
                continue
            if sign == "near":
                _, rpx = _px_scale(camera, s0)
                if not math.isfinite(rpx):
                    continue
                w = max(4.0, 0.35 * rpx)
                f, _, _ = fit_near_limb(_window_fn(img), camera, tab.valid, tab.edge_distance, s0, w,
                                        passes=(w, 0.5 * w, 2.0, 1.0), refit_px=3.0, refit_passes=(1.5, 1.0),
                                        n_rays=opt.limb_rays, min_step=0.5 * opt.min_contrast,
                                        psf_sigma=opt.psf_sigma, clip_margin=opt.clip_margin)
                if f is None:
                    continue
            else:
                f = fit_limb(_window_fn(img), camera, tab.valid, s0, inner, outer, n_rays=opt.limb_rays,
                             hypotheses=256, rng=k, min_step=0.5 * opt.min_contrast, psf_sigma=opt.psf_sigma,
                             sign=sign)
            f = _search_ok(f, img, camera, tab, opt, ring=near, hidden=hidden)
            if f is None or any(np.linalg.norm(f.s - g.s) / np.linalg.norm(g.s) < 0.02 for g in fits):
                continue
            fits.append(f)
    fits.sort(key=lambda g: (-_size(g.s), -g.used))                # the largest first (as the region route)
    return fits


def _search_ok(f, img, camera, tab, opt, ring=False, hidden=False):
    """The search's fit ``f`` or its refit near its own limb (both signs, 3 px: the wide search's
    candidates per segment can miss a weaker limb beside a background edge): the acceptable one that
    uses more of the limb, or None."""
    def accept(g):
        if g.s is None or not float(g.s @ g.s) > 1.0:
            return None
        if g.falling < 0.8:
            g = replace(g, falling=max(g.falling, _ball_side(g, img, camera)))
        return g if _limb_ok(g, opt, hidden) else None
    if f.s is None or not float(f.s @ f.s) > 1.0:
        return None
    a = accept(f)
    if a is not None and a.used >= opt.clear_limb:
        return a
    sc, _ = _px_scale(camera, f.s)
    if not math.isfinite(sc):
        return a
    g = fit_limb(_window_fn(img), camera, tab.valid, f.s, 3.0 * sc, 3.0 * sc, n_rays=opt.limb_rays,
                 hypotheses=0, refine_px=1.5, min_step=0.5 * opt.min_contrast, psf_sigma=opt.psf_sigma)
    b = accept(g)
    if a is None and b is None and ring:                          # the inside of a dark limb?
        for h in (f, g):
            if h.s is not None and h.outer >= 0.15 and float(h.s @ h.s) > 1.0:
                c = _ring(h, img, camera, tab, opt, accept)
                if c is not None:
                    return c
        for h in (g, f):    # no limb outside: the concentric edges are the background's (texture, stripes)
            if h.s is not None and h.outer >= 0.15 and h.rms <= 0.35 and float(h.s @ h.s) > 1.0:
                c = accept(replace(h, outer=0.0))
                if c is not None:
                    return replace(c, outer=h.outer)
    if a is None or (b is not None and b.used > a.used):
        return b
    return a


def _ring(f, img, camera, tab, opt, accept):
    """The limb just outside a fit ``f`` that has a concentric edge 1 to ``0.3 r`` px outside it (its
    ``outer``): a ball rendered or lit so that its limb is darker than the wall (``mu -> 0`` at the
    occluding contour, derivations §2, or a one-pixel dark rim) shows a falling edge inside its limb
    and a rising one on it. RANSAC on the rising edges (darker inside) 0.5 to ``max(4, 0.3 r)`` px
    outside ``f``'s limb, refitted near its own limb (3 px, both signs) when that uses more of the
    limb; the acceptable one (``accept``) or None."""
    sc, rpx = _px_scale(camera, f.s)
    if not (math.isfinite(sc) and math.isfinite(rpx)):
        return None
    r = fit_limb(_window_fn(img), camera, tab.valid, f.s, -0.5 * sc, max(4.0, 0.3 * rpx) * sc,
                 n_rays=opt.limb_rays, hypotheses=128, rng=1, min_step=0.5 * opt.min_contrast,
                 psf_sigma=opt.psf_sigma, sign=1)
    if r.s is None or not float(r.s @ r.s) > 1.0:
        return None
    a = accept(r)
    sc1, _ = _px_scale(camera, r.s)
    if (a is not None and a.used >= opt.clear_limb) or not math.isfinite(sc1):
        return a
    b = accept(fit_limb(_window_fn(img), camera, tab.valid, r.s, 3.0 * sc1, 3.0 * sc1, n_rays=opt.limb_rays,
                        hypotheses=0, refine_px=1.5, min_step=0.5 * opt.min_contrast, psf_sigma=opt.psf_sigma))
    return b if a is None or (b is not None and b.used > a.used) else a


def _ball_side(f, img, camera):
    """Fraction of the limb points of the fit ``f`` whose inner side looks like a ball's: brighter
    ``max(3, 0.2 r)`` px inside than 2 px outside, or than 1.5 px inside (a matte ball's shading rises
    inwards from its limb, ``mu ~ sqrt(depth)``, whatever the background: derivations §2)."""
    p = np.asarray(f.points, float)
    if len(p) < 5:
        return 0.0
    with np.errstate(all="ignore"):
        c = np.asarray(camera.project(f.s), float)
    if not np.all(np.isfinite(c)):
        return 0.0
    u = c - p
    L = np.linalg.norm(u, axis=1)
    u /= np.maximum(L, 1e-9)[:, None]
    deep = max(3.0, 0.2 * float(np.median(L)))
    q = np.concatenate([p + deep * u, p + 1.5 * u, p - 2.0 * u])
    H, W = img.image.shape[:2]
    x0, y0 = (int(max(0, math.floor(v) - 1)) for v in q.min(0))
    x1, y1 = int(min(W, math.ceil(q[:, 0].max()) + 2)), int(min(H, math.ceil(q[:, 1].max()) + 2))
    if x1 - x0 < 2 or y1 - y0 < 2:
        return 0.0
    q = (np.clip(q, 0, (W - 1, H - 1)) - (x0, y0)).astype(np.float32)
    v = cv2.remap(img.gray(x0, y0, x1, y1), q[:, 0].reshape(1, -1), q[:, 1].reshape(1, -1),
                  cv2.INTER_LINEAR).reshape(3, -1)
    return float(np.mean((v[0] > v[2]) | (v[0] > v[1])))


def _same_ball(f, g):
    """Two fits of one ball: the axis of either within half the larger cone angle of the other's
    (two balls' images do not overlap so, unless one hides the other)."""
    ang, a, b = _apart(f.s, g.s)
    return ang < 0.5 * max(a, b)


def _one_per_ball(fits):
    """The fits (largest first) with one per ball, and which of those stand for two unlike fits of
    it: of two fits of the same ball (:func:`_same_ball`; e.g. the limb, and a fit that trades part of
    it for an occluder's or a shadow's edge), the one clearly better (0.1 more of the limb, or at most
    2/3 of the rms on no less than 0.1 less of it), else the one with the smaller rms when their
    ``s`` are within 2e-2 (one limb), else both alike (``tied``). ``(fits, tied)``: the fits kept, in
    the order of the first of each ball, and a bool per fit."""
    def better(f, g):
        return f.used >= g.used + 0.1 or (f.used > g.used - 0.1 and f.rms <= 2.0 / 3.0 * g.rms)
    out, tied = [], []
    for f in fits:
        k = next((i for i, g in enumerate(out) if _same_ball(f, g)), None)
        if k is None:
            out.append(f)
            tied.append(False)
            continue
        g = out[k]
        if better(f, g):
            out[k] = f
        elif better(g, f):
            continue
        elif float(np.linalg.norm(f.s - g.s) / np.linalg.norm(g.s)) < 0.02:
            out[k] = f if f.rms < g.rms else g
        else:
            tied[k] = True
    return out, tied


def _size(s):
    """Solid-angle size of the ball image of ``s``: ``1 - cos(alpha) ~ alpha^2 / 2``."""
    return 1.0 - math.sqrt(max(0.0, 1.0 - 1.0 / float(s @ s)))


def _limb_stage(r0, image, camera, tab, radius, opt):
    """Check an ``ok`` result against the limb; else search the limb (module doc, item 7)."""
    img = _Image(image, opt)
    v = None
    if r0.ok or r0.reason == "mark_missing":
        v = _verify(r0, img, camera, tab, opt)
        f = None if v is None else v[0]
        if f is not None and _limb_ok(f, opt) and f.used >= opt.clear_limb and _agrees(f.s, r0.s, camera, opt,
                                                                                       v[1]):
            r0.limb_fraction = f.used
            return r0
    # the region's own edge on the image edges (computed once, asked up to twice below)
    supported = functools.cache(lambda: _edge_support(r0, img, tab, opt) >= opt.clear_limb)
    if opt.marks and v is not None and r0.ok and supported():
        # only the region route finds marks: its result, when its edge is on the image edges (the limb
        # fit differs by a calibration or model error, or a target that is not a sphere). The search
        # below comes back to this result whatever it finds: decided before it (a balloon's frame,
        # Fig 19, took 130 ms in limb fits that could not change the result)
        r0.message = "the limb's edges are not on a circle of the unit sphere (calibration?)"
        return r0
    seeds = ([r0.s] if r0.s is not None else []) + _seeds(image, img, camera, tab, opt)
    fits = _search(seeds, img, camera, tab, opt)
    if not fits:                                                    # local contrast and circles
        more = _distinct(_local_seeds(image, img, camera, tab, opt), seeds)
        fits = _search(more, img, camera, tab, opt, near=True)
        if not fits or _limb_clipped(fits[0], camera, tab, opt):     # a straight occluding edge?
            fits = sorted(fits + _occluded_search(seeds + more, img, camera, tab, opt),
                          key=lambda g: (-_size(g.s), -g.used))
    if not fits:
        if r0.ok and v is not None and supported():                # edges all
            r0.limb_fraction = math.nan                             # along the region's edge, not on a small
            # circle of the camera: a calibration that is not the camera's
            r0.message = "the limb's edges are not on a circle of the unit sphere (calibration?)"
            return r0
        if r0.ok:                                                   # the region result is not confirmed
            return _lost("no_ball", "the region's limb is not confirmed by the edges", bbox=r0.bbox)
        if r0.reason == "ball_clipped":     # a clipped ball, or a region that is no ball (a pole, a wall)
            r0.message = ("the region taken for the ball touches the image border or the dead zone, and no "
                          "limb fit confirms a ball there (the contour route can use the visible arc)")
        return r0
    fits, tied = _one_per_ball(fits)
    best = fits[0]
    if opt.marks and r0.ok and supported():                         # (when v is None; with v: above)
        r0.message = "the limb's edges are not on a circle of the unit sphere (calibration?)"
        return r0
    alike = [k for k, g in enumerate(fits) if _size(g.s) >= opt.ambiguity * _size(best.s)]
    if len(alike) > 1:              # two of similar size: the one whose occlusion an edge explains?
        alike = [k for k in alike if fits[k].used >= opt.clear_limb or _explained(fits[k], img, camera, opt)]
        if len(alike) != 1:
            return _lost("ambiguous", "two limb fits of similar size")
    k = alike[0]
    best = fits[k]
    if tied[k]:
        return _lost("ambiguous", "two unlike limb fits of the ball, alike")
    # the region route seeded by the limb: precise when it agrees with the limb fit
    if best.used >= opt.clear_limb:
        r1 = _region_at(best, img, image, camera, tab, radius, opt)
        if r1 is not None and r1.s is not None and _agrees(best.s, r1.s, camera, opt):
            r1.limb_fraction = best.used
            return r1
    if opt.marks:
        return _lost("mark_missing", "marks are looked for in the region route only",
                     s=best.s, O=None if radius is None else radius * best.s, contour=best.points, route="limb",
                     occlusion="clear" if best.used >= opt.clear_limb else "partly_occluded",
                     limb_fraction=best.used)
    return _limb_result(best, camera, radius, opt, tab=tab)


def _region_at(f, img, image, camera, tab, radius, opt):
    """The region route in a window around the limb fit ``f``: its result when it agrees with ``f``
    (:func:`_agrees`), on the window's own threshold, and when marks are asked for, then cut at the
    fitted limb (:func:`_region_cut`; without marks the limb fit itself is the better result); or None."""
    H, W = image.shape[:2]
    p = f.points
    pad = 6 + int(math.ceil(3 * opt.psf_sigma))
    x0, y0 = int(max(0, math.floor(p[:, 0].min()) - pad)), int(max(0, math.floor(p[:, 1].min()) - pad))
    x1, y1 = int(min(W, math.ceil(p[:, 0].max()) + pad + 1)), int(min(H, math.ceil(p[:, 1].max()) + pad + 1))
    if x1 - x0 < 8 or y1 - y0 < 8:
        return None
    roi = img.gray(x0, y0, x1, y1)
    inside = _poly_inside(p - (x0, y0), roi.shape)
    if inside is None:
        return None
    Fin = float(np.median(roi[inside]))
    Bout = float(np.median(roi[~cv2.dilate(inside.view(np.uint8), _disk(3)).view(bool)]))
    reg = _region(img, (x0, y0, x1, y1), 0.5 * (Fin + Bout), opt)
    for k in range(2 if opt.marks else 1):  # marks: only the region route finds them, so the region
        if k:                      # cut at the fitted limb + 1 px (a brighter background beside it)
            reg = _region_cut(reg, p - (x0, y0))
        if reg is None or reg.area < opt.min_area:
            continue
        pts = _valid_contour_points(reg, tab, opt.clip_margin + 1)
        if len(pts) < 0.25 * len(reg.contour) or not _shape_ok(pts, opt):
            continue
        r = _finish(reg, img, camera, tab, radius, opt)
        if r.ok and _agrees(f.s, r.s, camera, opt):
            if k:              # the cut region's marks, and s from the limb fit (the cut edge is the fit's)
                return replace(r, s=f.s, O=None if radius is None else radius * f.s, moments=None,
                               contour=f.points, route="limb",
                               message=f"limb fit on {f.used:.0%} of the limb, rms {f.rms:.2f} px; marks from "
                                       "the region cut at the fitted limb")
            return r
    return None


def _region_cut(reg, p):
    """``reg`` with its above-threshold pixels limited to the disc of the limb points ``p`` (k, 2,
    window px) dilated by 1 px: where the background beside the ball is above the region's threshold
    (the edge of a brighter object behind it), the region's edge is then the limb's, within 1 px, and
    the coverage band (2 px either side) still holds the limb; or None."""
    if reg is None or len(p) < 5:
        return None
    c = p.mean(0)
    order = np.argsort(np.arctan2(p[:, 1] - c[1], p[:, 0] - c[0]))
    m = np.zeros(reg.raw.shape, np.uint8)
    cv2.fillPoly(m, [np.round(p[order]).astype(np.int32)], 1)
    return _region_of(reg.raw & cv2.dilate(m, _disk(1)), reg.x0, reg.y0, reg.roi, reg.mid, reg.background)


def _poly_inside(p, shape):
    """Pixels inside the closed polygon of the limb points ``p`` (k, 2) ordered by angle (bool, ``shape``)."""
    if len(p) < 5:
        return None
    c = p.mean(0)
    order = np.argsort(np.arctan2(p[:, 1] - c[1], p[:, 0] - c[0]))
    m = np.zeros(shape, np.uint8)
    cv2.fillPoly(m, [np.round(p[order]).astype(np.int32)], 1)
    m = cv2.erode(m, _disk(2))
    return m.view(bool) if m.any() else None


def _track(image, camera, tab, radius, opt, prediction):
    """Tracking mode: the limb fit within ``track_px`` of the prediction (narrowing passes ``track_px``,
    half of it, 2 and 1 px), then on segments 3 px wide around that fit (:func:`~spherevs.imaging.limb.fit_near_limb`:
    one compiled call); None (search the whole image) when it fails or marks are asked for (only the
    region route finds them)."""
    if opt.marks:
        return None
    f, _, clipped = fit_near_limb(_Image(image, opt).gray, camera, tab.valid, tab.edge_distance, prediction,
                                  opt.track_px, passes=(opt.track_px, 0.5 * opt.track_px, 2.0, 1.0),
                                  refit_px=3.0, refit_passes=(1.5, 1.0), n_rays=opt.limb_rays,
                                  min_step=0.5 * opt.min_contrast, psf_sigma=opt.psf_sigma, clip_margin=opt.clip_margin)
    if f is None or not _limb_ok(f, opt):
        return None
    return _limb_result(f, camera, radius, opt, tab=tab, clipped=clipped)
