"""Measurement of ``s = O/R`` (and of the marks) from an image of a ball.

Pipeline (:func:`measure`):

1. **Detection** on the image subsampled by 4 (2 or 1 for small images): Otsu threshold and 8-connected
   components; the candidates are the blobs of at least ``min_area`` px (full resolution), largest first.
2. **Region** at full resolution in a window around a candidate: threshold at the local mid-level
   between the background and the ball, outer contour (holes, i.e. the marks, filled), and a shape
   test (an ellipse fitted to the contour points must fit them to ``shape_tolerance``). The first
   candidate that passes is the ball; if another one of at least ``ambiguity`` times its area also
   passes, the result is ``lost`` / ``ambiguous`` (two balls: never a blend).
3. **Sub-pixel coverage**: in a band of half-width ``1.5 + 2.5 psf_sigma`` px around the region's edge
   every pixel gets the fraction ``alpha = (I - B) / (F - B)`` of its area covered by the ball, with the
   background ``B`` and ball ``F`` levels estimated locally (box-filtered means of the pixels just
   outside and just inside the band); inside the band alpha = 1, outside 0. Sampling the
   box-filtered indicator of the region at pixel centres keeps the area and the centroid and adds
   ``1/12 px^2`` to ``n20`` and ``n02`` (plus ``psf_sigma^2`` for a Gaussian blur), which is removed.
4. **Moment route** (unified and perspective cameras without distortion, the default):
   ``cv2.moments`` of alpha on the window -> pixel moments ``(gu, gv, n20, n11, n02)`` ->
   :func:`spherevs.projection.moments_to_normalised` (eq 20) -> :func:`spherevs.features.s_from_moments`
   (eqs 13-16).
   **Contour route** (always for the fisheye and for distorted cameras, on request for all): the
   sub-pixel points where alpha crosses 1/2 (linear interpolation along rows where the edge is
   closer to vertical, along columns elsewhere), lifted with the camera (exact) and fitted by
   :func:`spherevs.features.s_from_directions` (SPEC 12.2).
5. **Clipping**: a ball whose edge band comes within ``clip_margin`` px of the image border or of a
   pixel that sees nothing (dead zone, beyond the fisheye's field) is ``clipped``. The moment route
   then returns ``lost`` / ``ball_clipped``; the contour route keeps only the contour points away from
   invalid pixels and is ``ok`` (``clipped=True``) if they span at least ``min_arc`` of the circle.
6. **Marks** (``marks > 0``): dark blobs inside the ball region (below the mid-level between the ball
   and the darkest mark pixel), sub-pixel centroids weighted by darkness ``max(F_local - I, 0)``, told
   apart by size (target order = decreasing area: mark 0 is the largest, as the renderer's default
   sizes) or by colour (``mark_colours``, RGB images), lifted to the unit sphere with the camera.

Accuracy (see ``tests/test_imaging_measure.py``): better than 1e-3 relative on ``s`` for balls 40-200 px
across on noise-free rendered images for every camera model. The coverage model assumes the ball's
brightness is locally uniform across the last 1-2 pixels inside its edge; strong limb darkening
(a Lambert ball lit from the camera with little ambient light) biases the edge inwards.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..cameras import FisheyeCamera
from ..features import s_from_directions, s_from_moments
from ..projection import moments_to_normalised
from .rays import check_camera, lift_points, tables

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
        for f in ("min_area", "ambiguity", "shape_tolerance", "psf_sigma", "clip_margin", "min_arc",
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
        Sub-pixel centroid (u, v), px.
    direction : ndarray (3,)
        Unit ray (camera frame) of ``pixel``: the mark lifted to the unit sphere.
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


@dataclass
class _Region:
    x0: int
    y0: int
    roi: np.ndarray          # grey window (float32)
    raw: np.ndarray          # above the mid-level (uint8 0/1)
    filled: np.ndarray       # outer contour filled (uint8 0/1)
    contour: np.ndarray      # (n, 2) integer contour points, window coordinates
    area: float              # px^2 (filled pixels)
    mid: float


def _window(stats_row, f, pad, W, H):
    x, y, w, h = (int(v) for v in stats_row[:4])
    o = f // 2
    x0 = max(0, x * f + o - f - pad)
    y0 = max(0, y * f + o - f - pad)
    x1 = min(W, (x + w) * f + o + f + pad)
    y1 = min(H, (y + h) * f + o + f + pad)
    return x0, y0, x1, y1


def _region(img, box, thr_hint, opt):
    """Full-resolution region of a candidate blob in the window ``box`` (or None)."""
    x0, y0, x1, y1 = box
    roi = img.gray(x0, y0, x1, y1)
    above = roi > thr_hint
    if not above.any() or above.all():
        return None
    F0 = float(roi[above].mean())
    B0 = float(roi[~above].mean())
    if F0 - B0 < opt.min_contrast:
        return None
    mid = 0.5 * (F0 + B0)                                      # local mid-level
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
    return _Region(x0, y0, roi, raw, filled, c[:, 0, :], area, mid)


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
    return bool(np.percentile(np.abs(r - 1), 95) <= tol)


def _valid_contour_points(reg, tab, margin):
    """Integer contour points (window coords) away from invalid pixels."""
    ed = tab.edge_distance[reg.y0 + reg.contour[:, 1], reg.x0 + reg.contour[:, 0]]
    return reg.contour[ed > margin]


# --------------------------------------------------------------------------------------------------
# sub-pixel coverage and routes
def _box_mean(img, mask, k):
    num = cv2.boxFilter(img * mask, -1, (k, k), normalize=False, borderType=cv2.BORDER_CONSTANT)
    den = cv2.boxFilter(mask, -1, (k, k), normalize=False, borderType=cv2.BORDER_CONSTANT)
    return num, den


def _coverage(reg, opt):
    """Sub-pixel coverage alpha (float32 window), band mask and (B, F) mean levels."""
    kb = int(math.ceil(1.5 + 2.5 * opt.psf_sigma))
    filled = reg.filled
    inner = cv2.erode(filled, _disk(kb), borderType=cv2.BORDER_CONSTANT, borderValue=1)
    outer = cv2.dilate(filled, _disk(kb))
    ring_b = cv2.dilate(filled, _disk(kb + 3)) & (1 - outer)      # just outside the band
    deep = cv2.erode(filled, _disk(kb + 3), borderType=cv2.BORDER_CONSTANT, borderValue=1)
    ring_f = inner & (1 - deep) & cv2.erode(reg.raw, _disk(1))    # just inside, away from marks
    band = outer & (1 - inner)
    roi = reg.roi
    k = 4 * kb + 7
    mb = ring_b.astype(np.float32)
    mf = ring_f.astype(np.float32)
    nb, db = _box_mean(roi, mb, k)
    nf, df = _box_mean(roi, mf, k)
    sb, sf = float(mb.sum()), float(mf.sum())
    if sb == 0 or sf == 0:
        return None
    Bg = float((roi * mb).sum()) / sb
    Fg = float((roi * mf).sum()) / sf
    with np.errstate(invalid="ignore", divide="ignore"):
        B = np.where(db > 0, nb / np.maximum(db, 1e-6), Bg)
        F = np.where(df > 0, nf / np.maximum(df, 1e-6), Fg)
        alpha = (roi - B) / (F - B)
    alpha = np.clip(np.nan_to_num(alpha, nan=0.0), -0.5, 1.5)
    holes = filled & (1 - reg.raw)                                # marks: dark pixels inside the ball
    if holes.any():
        inside_marks = cv2.dilate(holes, _disk(2)) & filled
        alpha[inside_marks.astype(bool)] = 1.0
    a = np.where(band.astype(bool), alpha, inner.astype(np.float32)).astype(np.float32)
    return a, band, (Bg, Fg), F


def _moments(alpha, reg, opt):
    m = cv2.moments(alpha)
    m00 = m["m00"]
    if not m00 > 0:
        return None
    corr = 1.0 / 12.0 + opt.psf_sigma ** 2                        # box (pixel) + Gaussian blur variance
    return np.array([m["m10"] / m00 + reg.x0, m["m01"] / m00 + reg.y0,
                     m["mu20"] / m00 - corr, m["mu11"] / m00, m["mu02"] / m00 - corr]), m00


def _contour_points(alpha, band):
    """Sub-pixel points where alpha crosses 1/2 (window coordinates), ``(n, 2)``."""
    gx = cv2.Sobel(alpha, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(alpha, cv2.CV_32F, 0, 1, ksize=3)
    b = band.astype(bool)
    out = []
    # along rows: crossing between (y, x) and (y, x + 1), where the edge is closer to vertical
    a0, a1 = alpha[:, :-1], alpha[:, 1:]
    sel = ((a0 - 0.5) * (a1 - 0.5) < 0) & (b[:, :-1] | b[:, 1:])
    sel &= np.abs(gx[:, :-1] + gx[:, 1:]) >= np.abs(gy[:, :-1] + gy[:, 1:])
    yy, xx = np.nonzero(sel)
    if yy.size:
        t = (0.5 - a0[yy, xx]) / (a1[yy, xx] - a0[yy, xx])
        out.append(np.stack([xx + t, yy.astype(np.float64)], -1))
    a0, a1 = alpha[:-1, :], alpha[1:, :]
    sel = ((a0 - 0.5) * (a1 - 0.5) < 0) & (b[:-1, :] | b[1:, :])
    sel &= np.abs(gy[:-1, :] + gy[1:, :]) > np.abs(gx[:-1, :] + gx[1:, :])
    yy, xx = np.nonzero(sel)
    if yy.size:
        t = (0.5 - a0[yy, xx]) / (a1[yy, xx] - a0[yy, xx])
        out.append(np.stack([xx.astype(np.float64), yy + t], -1))
    return np.concatenate(out) if out else np.zeros((0, 2))


def _arc_span(ms, s):
    """Angle (rad) spanned around the circle by unit vectors ``ms`` ``(n, 3)`` of a contour with ``s``."""
    os_ = s / np.linalg.norm(s)
    a = np.array([1.0, 0, 0]) if abs(os_[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = np.cross(os_, a)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(os_, e1)
    ang = np.sort(np.arctan2(ms @ e2, ms @ e1))
    gaps = np.diff(np.concatenate([ang, ang[:1] + 2 * np.pi]))
    return 2 * np.pi - float(gaps.max())


# --------------------------------------------------------------------------------------------------
# marks
def _find_marks(reg, alpha_F, camera, img, opt):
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
        vv, uu = np.mgrid[ya:yb, xa:xb]
        pu = float((wgt * uu).sum() / mass) + reg.x0
        pv = float((wgt * vv).sum() / mass) + reg.y0
        colour = None
        if opt.mark_identify == "colour" and img.image.ndim == 3 and img.image.shape[2] >= 3:
            core = blob.astype(bool)
            colour = img.image[reg.y0 + ya:reg.y0 + yb, reg.x0 + xa:reg.x0 + xb, :3][core].astype(float).mean(0)
        found.append((area, pu, pv, colour))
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
    px = np.array([[m[1], m[2]] for m in chosen])
    dirs = lift_points(camera, px)
    return [MarkMeasurement(px[i], dirs[i], float(chosen[i][0])) for i in range(len(chosen))], ""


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
    cov = _coverage(reg, opt)
    if cov is None:
        return _lost("no_ball", "no background or ball pixels around the edge", bbox=_bbox(reg))
    alpha, band, levels, Fmap = cov
    if levels[1] - levels[0] < opt.min_contrast:
        return _lost("no_ball", "too little contrast", bbox=_bbox(reg), levels=levels)
    h, w = alpha.shape
    ed = tab.edge_distance[reg.y0:reg.y0 + h, reg.x0:reg.x0 + w]
    kb = int(math.ceil(1.5 + 2.5 * opt.psf_sigma))
    reach = cv2.dilate(reg.filled, _disk(kb + 1)).astype(bool)
    clipped = bool(ed[reach].min() <= opt.clip_margin) if reach.any() else True
    route = "contour" if (isinstance(camera, FisheyeCamera) or camera.distorted or opt.route == "contour") \
        else "moments"
    common = dict(bbox=_bbox(reg), levels=levels, route=route, clipped=clipped, area=0.0)
    mom = None
    if not clipped:
        mm = _moments(alpha, reg, opt)
        if mm is None:
            return _lost("no_ball", "empty region", **common)
        mom, common["area"] = mm
    else:
        common["area"] = float(alpha.sum())
    contour = None
    if route == "moments":
        if clipped:
            return _lost("ball_clipped", "the ball touches the image border or the dead zone "
                         "(the contour route can use the visible arc)", **common)
        mn = moments_to_normalised(mom, camera.ax, camera.ay, camera.u0, camera.v0)   # eq (20)
        s = s_from_moments(mn, camera.xi, opt.h2)                                       # eqs (13)-(16)
    else:
        pts = _contour_points(alpha, band) + (reg.x0, reg.y0)
        if clipped and len(pts):
            iu = np.clip(np.rint(pts[:, 0]).astype(int), 0, tab.edge_distance.shape[1] - 1)
            iv = np.clip(np.rint(pts[:, 1]).astype(int), 0, tab.edge_distance.shape[0] - 1)
            pts = pts[tab.edge_distance[iv, iu] > opt.clip_margin + kb + 1]
        if len(pts) < 8:
            return _lost("ball_clipped" if clipped else "no_ball", "too few contour points", **common)
        ms = lift_points(camera, pts)
        s = s_from_directions(ms)                                                       # SPEC 12.2
        if not np.all(np.isfinite(s)):
            return _lost("no_ball", "degenerate contour", **common)
        if clipped and _arc_span(ms, s) < opt.min_arc:
            return _lost("ball_clipped", "the visible arc of the contour is too short", **common)
        contour = pts
    if not (np.all(np.isfinite(s)) and float(s @ s) > 1.0):
        return _lost("no_ball", "degenerate moments (s is not finite or |s| <= 1)", **common)
    O = None if radius is None else radius * s
    marks = []
    if opt.marks:
        marks, why = _find_marks(reg, Fmap, camera, img, opt)
        if marks is None:
            return _lost("mark_missing", why, s=s, O=O, moments=mom, contour=contour, **common)
    return BallMeasurement("ok", None, s=s, O=O, moments=mom, contour=contour, marks=marks, **common)
