"""Robust fit of a ball's limb on the unit sphere, for any central camera.

The limb (occluding contour) of a sphere S(O, R) seen from the projection centre is the small circle
``{x : |x| = 1, x . O/|O| = sqrt(1 - R^2/|O|^2)}`` (derivations §2, eqs 5-6), i.e. the unit vectors
on the plane ``n . x = d`` with ``n = O/|O|`` and ``d = sqrt(1 - r^2)``, ``r = R/|O|``. So a plane
``(n, d)`` fitted to limb points lifted to the unit sphere gives (eq 7)

    ``s = O / R = n / r = n / sqrt(1 - d^2)``,

from any part of the limb that is visible, whatever the camera (the lifting ``camera.lift`` is the
only place where the camera model enters).

Pipeline of :func:`fit_limb`, from a seed ``s0`` (a previous frame's ``s``, or a blob's centre and
radius):

1. **Search segments**: ``n_rays`` great-circle arcs through the seed's limb, from the cone angle
   ``alpha0 - inner`` to ``alpha0 + outer`` (``alpha0 = asin(1/|s0|)``), projected to pixels; each
   is sampled every ``step`` px (bilinear). Samples on invalid pixels (outside the image, the dead
   zone, beyond the fisheye's field) end the segment.
2. **Edge candidates**: local extrema of the central difference of each profile whose magnitude is
   at least ``min_step`` grey levels per px; the sub-pixel position is the vertex of the parabola
   through the extremum and its neighbours (a blurred step's steepest point). Both signs are kept
   (a ball in front of a brighter object has a dark-to-bright limb), the strongest few per segment.
3. **RANSAC** on approximate directions (interpolated along the arc): planes through three
   candidates of three different segments, scored by the number of segments with a candidate within
   ``inlier_px`` of the plane's circle (angular residual converted to px with each segment's scale).
4. **M-estimation**: the inliers are lifted exactly with the camera and the plane is refitted by
   iteratively reweighted total least squares with Huber weights (scale ``huber_px``); a second
   narrow search around the fitted limb (``refine_px``) picks, per segment, the candidate nearest
   to it, and the plane is fitted again.

The result gives ``s``, the fraction of the segments that carry an inlier (the part of the limb
used), the rms residual (px), the runner-up hypothesis' support (to tell ambiguous scenes) and the
support of a concentric edge just outside the fit (``outer``: a fit on the inner side of a dark limb,
a matte ball lit from the front before a brighter background, where ``mu -> 0`` at the occluding
contour). Near a known limb (``hypotheses=0``: the check of a region result, the tracking mode) the
whole fit runs compiled (:mod:`spherevs.imaging._limb_kernels`, same numbers) for the cameras whose
lifting is compiled (unified without distortion, fisheye).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import _limb_kernels as _LK
from . import _measure_kernels as _MK
from ._limb_kernels import bilinear
from .rays import lift_points

__all__ = ["LimbFit", "edge_candidates", "fit_limb", "fit_near_limb", "limb_clipped", "limb_directions",
           "orthonormal_frame", "plane_to_s", "px_scale", "s_to_plane"]


@dataclass
class LimbFit:
    """Result of :func:`fit_limb`.

    Attributes
    ----------
    s : ndarray (3,) or None
        ``O / R`` from the fitted plane (None: no fit).
    points : ndarray (k, 2)
        Pixels of the inlier limb points, px.
    used : float
        Fraction of the search segments (of the whole limb) carrying an inlier point, in [0, 1].
    visible : float
        Fraction of the segments that lie on valid pixels (the rest is clipped by the image border,
        the dead zone or the lens's field).
    rms : float
        Rms residual of the inliers, px.
    runner_up : float
        Fraction of the segments supporting the best RANSAC hypothesis that differs clearly from the
        result (0 when none): close to ``used`` for two alike candidates.
    contrast : float
        Median edge strength of the inliers, grey levels per px.
    falling : float
        Fraction of the inliers whose grey level decreases outwards (a ball brighter than what is
        around it: 1).
    span : float
        Angle spanned around the limb by the inlier segments, rad (2 pi: all around).
    grouped : float
        Share of the segments without an inlier that lie in the two largest gaps (an occluder or
        the image border hides one or two arcs: close to 1; scattered misses: less).
    outer : float
        Fraction of the segments carrying a strong edge on one circle concentric with the fit and
        1 to ``0.3 r`` px outside it (a fit on a shading ring inside a ball whose limb is darker
        than its background: close to ``used``; a ball's true limb: about 0).
    radius_px : float
        Radius of the fitted limb in the image, px (about).
    """

    s: np.ndarray | None
    points: np.ndarray
    used: float
    visible: float
    rms: float
    runner_up: float = 0.0
    contrast: float = 0.0
    falling: float = 0.0
    span: float = 0.0
    grouped: float = 1.0
    outer: float = 0.0
    radius_px: float = 0.0


def s_to_plane(s):
    """Plane ``(n, d)`` of the limb circle of ``s`` (3,), ``|s| > 1``: ``n = s/|s|``, ``d = sqrt(1 - 1/|s|^2)``."""
    s = np.asarray(s, float)
    ns = float(np.linalg.norm(s))
    return s / ns, math.sqrt(1.0 - 1.0 / (ns * ns))


def plane_to_s(n, d):
    """``s = n / sqrt(1 - d^2)`` (eq 7 with ``r = sqrt(1 - d^2)``) of a plane ``n . x = d``, ``|n| = 1``, ``0 < d < 1``."""
    return np.asarray(n, float) / math.sqrt(1.0 - d * d)


def orthonormal_frame(n):
    """Two unit vectors ``(e1, e2)`` completing the unit vector ``n`` (3,) to a direct orthonormal frame:
    ``e1 = n x (1, 0, 0)`` normalised (``n x (0, 1, 0)`` when ``|n_x| >= 0.9``), ``e2 = n x e1``."""
    ox, oy, oz = (float(v) for v in n)
    if abs(ox) < 0.9:
        e1 = np.array([0.0, oz, -oy])
    else:
        e1 = np.array([-oz, 0.0, ox])
    e1 /= math.sqrt(float(e1 @ e1))
    return e1, np.array([oy * e1[2] - oz * e1[1], oz * e1[0] - ox * e1[2], ox * e1[1] - oy * e1[0]])


def limb_directions(s, n, theta=None):
    """Unit vectors ``(n, 3)`` on the circle of cone angle ``theta`` (default: the limb of ``s``,
    ``asin(1/|s|)``) around ``s/|s|``, at azimuths ``2 pi k / n``."""
    os_, d = s_to_plane(s)
    th = math.acos(d) if theta is None else theta
    e1, e2 = orthonormal_frame(os_)
    t = np.arange(n) * (2 * np.pi / n)
    return (math.cos(th) * os_[None, :] + math.sin(th) * (np.cos(t)[:, None] * e1 + np.sin(t)[:, None] * e2))


def _plane_fit(X, w=None):
    """Weighted total least squares plane ``n . x = d`` of points ``X`` (k, 3), ``d >= 0``."""
    if w is None:
        c = X.mean(0)
        Y = X - c
        M = Y.T @ Y
    else:
        c = (w @ X) / w.sum()
        Y = X - c
        M = (Y * w[:, None]).T @ Y
    _, vec = np.linalg.eigh(M)
    n = vec[:, 0]
    d = float(n @ c)
    if d < 0:
        n, d = -n, -d
    return n, d


def _profiles(gray, valid, P0, u, T):
    """Grey levels (bilinear) at ``P0 + T u`` px, ``T`` (m, K) along the unit directions ``u`` (m, 2) from
    the points ``P0`` (m, 2); nan where the sample is outside the image or its nearest pixel invalid.
    ``gray``: an (H, W) float32 image, or a function ``(x0, y0, x1, y1) -> float32 window`` (only the
    window the samples need is converted). The sample coordinates are rounded to float32 (as the
    compiled kernel's)."""
    X = (P0[:, None, 0] + T * u[:, None, 0]).astype(np.float32)
    Y = (P0[:, None, 1] + T * u[:, None, 1]).astype(np.float32)
    H, W = valid.shape
    if callable(gray):
        x0 = int(max(0, math.floor(float(X.min())) - 1))
        y0 = int(max(0, math.floor(float(Y.min())) - 1))
        x1 = int(min(W, math.ceil(float(X.max())) + 2))
        y1 = int(min(H, math.ceil(float(Y.max())) + 2))
        if x1 - x0 < 2 or y1 - y0 < 2:
            return np.full(X.shape, np.nan)
        prof = bilinear(gray(x0, y0, x1, y1), X - np.float32(x0), Y - np.float32(y0))
    else:
        prof = bilinear(gray, X, Y)
    iu = np.clip(np.rint(X).astype(np.intp), 0, W - 1)
    iv = np.clip(np.rint(Y).astype(np.intp), 0, H - 1)
    return np.where(valid[iv, iu], prof, np.nan)


def edge_candidates(gray, valid, P0, P1, step, min_step, per_ray):
    """Edge candidates along the pixel segments ``P0 -> P1`` (m, 2): ``(t px from P0, strength, ray)``.
    ``gray``: an (H, W) float32 image, or a function ``(x0, y0, x1, y1) -> float32 window``."""
    L = np.linalg.norm(P1 - P0, axis=1)
    K = int(min(400, max(8, math.ceil(float(L.max()) / step) + 1)))
    t = np.arange(K) * step
    u = (P1 - P0) / np.maximum(L, 1e-12)[:, None]
    prof = _profiles(gray, valid, P0, u, np.broadcast_to(t, (len(P0), K)))
    ok = np.isfinite(prof) & (t[None, :] <= L[:, None])
    prof = np.where(ok, prof, np.nan)
    D = (prof[:, 2:] - prof[:, :-2]) * (0.5 / step)               # grey levels per px, at samples 1..K-2
    A = np.abs(D)
    A = np.where(np.isfinite(A), A, 0.0)
    peak = np.zeros_like(A, bool)
    peak[:, 1:-1] = (A[:, 1:-1] >= A[:, :-2]) & (A[:, 1:-1] > A[:, 2:]) & (A[:, 1:-1] >= min_step)
    if per_ray and peak.any():                                    # the strongest few per segment
        Ap = np.where(peak, A, 0.0)
        k = min(per_ray, Ap.shape[1])
        thr = -np.partition(-Ap, k - 1, axis=1)[:, k - 1:k]
        peak &= Ap >= np.maximum(thr, 1e-300)
    ri, ci = np.nonzero(peak)
    a0, a1, a2 = A[ri, ci - 1], A[ri, ci], A[ri, ci + 1]
    den = a0 - 2 * a1 + a2
    off = np.where(den < 0, 0.5 * (a0 - a2) / np.where(den < 0, den, -1.0), 0.0)
    tc = (ci + 1 + np.clip(off, -0.5, 0.5)) * step
    sgn = np.sign(D[ri, ci])
    return tc, a1, ri, sgn, ok.any(1), L


def fit_limb(gray, camera, valid, s0, inner, outer, n_rays=96, step=0.5, min_step=3.0, per_ray=3,
             inlier_px=1.0, huber_px=0.5, refine_px=2.0, hypotheses=96, rng=0, sign=None, model=True,
             psf_sigma=0.0, passes=None):
    """Fit the limb near a seed ``s0`` (see the module docstring).

    Parameters
    ----------
    gray : ndarray (H, W) float32
        Working grey image.
    camera : PerspectiveCamera, UnifiedCamera or FisheyeCamera
    valid : ndarray (H, W) bool
        Pixels that see the scene.
    s0 : ndarray (3,)
        Seed, ``|s0| > 1``.
    inner, outer : float
        Search range inside and outside the seed's cone angle, rad (both > 0).
    n_rays : int
        Number of search segments around the limb.
    step : float
        Sampling step along the segments, px.
    min_step : float
        Smallest edge strength, grey levels per px.
    per_ray : int
        Largest number of candidates kept per segment.
    inlier_px, huber_px, refine_px : float
        RANSAC inlier threshold, Huber scale, and half-width of the refining search, px.
    hypotheses : int
        RANSAC hypotheses (0: no RANSAC, the seed is taken as the hypothesis, for tracking).
    rng : int
        Seed of the RANSAC sampling (deterministic results).
    sign : {+1, -1} or None
        Keep only edges whose grey level decreases (-1) or increases (+1) outwards.
    model : bool
        Refine each inlier edge by fitting its profile (:func:`_profile_edges`).
    psf_sigma : float
        Known Gaussian blur of the optics, px (for the profile model).
    passes : sequence of float, optional
        Without RANSAC (``hypotheses=0``): the half-widths (px) of the successive searches around the
        current plane, from the seed's (default ``(refine_px, inlier_px)``; the tracking mode starts wider).

    Returns
    -------
    LimbFit
    """
    os0, d0 = s_to_plane(s0)
    a0 = math.acos(d0)
    ti, to = max(1e-6, a0 - inner), min(math.pi - 1e-6, a0 + outer)
    e1, e2 = orthonormal_frame(os0)
    az = np.arange(n_rays) * (2 * np.pi / n_rays)
    rad = np.cos(az)[:, None] * e1 + np.sin(az)[:, None] * e2        # (m, 3) unit, normal to os0
    Min = math.cos(ti) * os0 + math.sin(ti) * rad
    Mout = math.cos(to) * os0 + math.sin(to) * rad
    with np.errstate(all="ignore"):
        P01 = np.asarray(camera.project(np.concatenate([Min, Mout])), float)
        P0, P1 = P01[:n_rays], P01[n_rays:]
        vis = np.asarray(camera.visible_directions(Min), bool)
    good = vis & np.all(np.isfinite(P0), 1) & np.all(np.isfinite(P1), 1)
    none = LimbFit(None, np.zeros((0, 2)), 0.0, 0.0, math.inf)
    if good.sum() < 6:
        return none
    gi = np.flatnonzero(good)
    lp = _MK.lift_params(camera) if (hypotheses == 0 and _LK.available()) else None
    if lp is not None:                                              # compiled (same numbers)
        return _fit_near_compiled(gray, valid, P0[gi], P1[gi], np.asarray(s0, float), n_rays, inner, outer, step,
                                  min_step, per_ray, inlier_px, huber_px, passes or (refine_px, inlier_px), sign, model,
                                  psf_sigma, lp)
    tc, strength, ri, sgn, seen, L = edge_candidates(gray, valid, P0[gi], P1[gi], step, min_step, per_ray)
    visible = float(seen.sum()) / n_rays
    if sign is not None and len(tc):
        keep = sgn == sign
        tc, strength, ri, sgn = tc[keep], strength[keep], ri[keep], sgn[keep]
    if len(tc) < 3:
        return LimbFit(None, np.zeros((0, 2)), 0.0, visible, math.inf)
    ray = gi[ri]
    # approximate cone angle of each candidate along its arc (exact lifting comes later)
    frac = np.clip(tc / np.maximum(L[ri], 1e-12), 0.0, 1.0)
    th = ti + frac * (to - ti)
    X = np.cos(th)[:, None] * os0 + np.sin(th)[:, None] * rad[ray]
    scale = (to - ti) / np.maximum(L[ri], 1e-12)                    # rad per px along each segment
    runner = 0.0
    if hypotheses:
        n, d, runner = _ransac(X, ray, scale, strength, n_rays, inlier_px, hypotheses, rng, os0, inner + outer)
        if n is None:
            return LimbFit(None, np.zeros((0, 2)), 0.0, visible, math.inf)
    else:
        n, d = os0, d0
    # exact lifting of the candidates near the hypothesis, then M-estimation and a narrow re-search
    P = P0[ray] + (tc / np.maximum(L[ri], 1e-12))[:, None] * (P1[ray] - P0[ray])
    Xe = None
    if not hypotheses:                                           # near a known limb: all lifted exactly
        Xe = lift_points(camera, P)
    if passes is None or hypotheses:
        passes = (max(inlier_px, refine_px), refine_px, inlier_px) if hypotheses else (refine_px, inlier_px)
    for it, tol in enumerate(passes):
        res = (np.arccos(np.clip(X @ n, -1, 1)) - math.acos(min(d, 1.0))) / scale
        near = np.abs(res) < tol
        if near.sum() < 5:
            return LimbFit(None, np.zeros((0, 2)), 0.0, visible, math.inf)
        # one point per segment: the candidate nearest to the circle
        idx = np.flatnonzero(near)
        order = np.lexsort((np.abs(res[idx]), ray[idx]))
        idx = idx[order]
        first = np.ones(len(idx), bool)
        first[1:] = ray[idx][1:] != ray[idx][:-1]
        idx = idx[first]
        if Xe is None:
            Xe = np.full_like(X, np.nan)
        need = idx[~np.isfinite(Xe[idx, 0])]
        if len(need):
            Xe[need] = lift_points(camera, P[need])
        Xi = Xe[idx]
        w = None
        for _ in range(3 if hypotheses else 2):                    # Huber IRLS
            n, d = _plane_fit(Xi, w)
            r = (np.arccos(np.clip(Xi @ n, -1, 1)) - math.acos(min(d, 1.0))) / scale[idx]
            a = np.abs(r)
            w = np.where(a <= huber_px, 1.0, huber_px / np.maximum(a, 1e-12))
        X[idx] = Xi
    r = (np.arccos(np.clip(Xi @ n, -1, 1)) - math.acos(min(d, 1.0))) / scale[idx]
    inl = np.abs(r) < inlier_px
    if inl.sum() < 5 or not (0.0 < d < 1.0):
        return LimbFit(None, np.zeros((0, 2)), 0.0, visible, math.inf)
    n, d = _plane_fit(Xi[inl])
    r = (np.arccos(np.clip(Xi[inl] @ n, -1, 1)) - math.acos(min(d, 1.0))) / scale[idx][inl]
    if not (0.0 < d < 1.0):
        return LimbFit(None, np.zeros((0, 2)), 0.0, visible, math.inf)
    if model:                                                    # model fit of each inlier's profile
        sel = idx[inl]
        ri_sel = np.searchsorted(gi, ray[sel])
        e = _profile_edges(gray, valid, P0[ray[sel]], P1[ray[sel]], tc[sel], step, psf_sigma)
        ok = np.isfinite(e)
        if ok.sum() >= 5:
            sel, e = sel[ok], e[ok]
            Pm = P0[ray[sel]] + (e / np.maximum(L[ri_sel[ok]], 1e-12))[:, None] * (P1[ray[sel]] - P0[ray[sel]])
            Xm = lift_points(camera, Pm)
            w = None
            for _ in range(3):
                n2, d2 = _plane_fit(Xm, w)
                rr = (np.arccos(np.clip(Xm @ n2, -1, 1)) - math.acos(min(d2, 1.0))) / scale[sel]
                a = np.abs(rr)
                w = np.where(a <= huber_px, 1.0, huber_px / np.maximum(a, 1e-12))
            if 0.0 < d2 < 1.0:
                # a blurred disc's edge (the straight-edge model's) lies sigma^2 / (2 r) inside it
                var = psf_sigma ** 2 + _KERNEL_VAR
                a2 = math.acos(d2)
                rpx = math.sin(a2) / float(np.median(scale[sel])) if a2 < 0.5 * math.pi else math.inf
                a2 = a2 + var / (2 * rpx) * float(np.median(scale[sel]))
                n, d = n2, math.cos(a2)
                P = P.copy()
                P[sel] = Pm
                r_ = rr[a <= 3 * huber_px] if np.any(a <= 3 * huber_px) else rr
                r = r_
    used = ray[idx][inl]
    rpx = math.sin(math.acos(min(d, 1.0))) / float(np.median(scale[idx][inl]))
    outer = _outer_support(X, ray, scale, strength, n, d, n_rays, float(np.median(strength[idx][inl])), rpx)
    gaps = np.diff(np.concatenate([np.sort(used), [np.min(used) + n_rays]]))
    span = 2 * np.pi * (1.0 - (float(gaps.max()) - 1.0) / n_rays)
    miss = np.sort(gaps - 1.0)[::-1]
    grouped = float(miss[:2].sum() / miss.sum()) if miss.sum() > 0 else 1.0
    return LimbFit(plane_to_s(n, d), P[idx][inl], float(inl.sum()) / n_rays, visible,
                   float(np.sqrt(np.mean(r * r))), runner, float(np.median(strength[idx][inl])),
                   float(np.mean(sgn[idx][inl] < 0)), span, grouped, outer, rpx)


def px_scale(camera, s):
    """About how many radians of cone angle one pixel is at the limb of ``s`` (3,), and the limb radius,
    px: from the limb points at two azimuths and their neighbours 1e-3 rad outwards; ``(nan, nan)``
    when they do not project."""
    ns = math.sqrt(float(s @ s))
    os_ = s / ns
    e = orthonormal_frame(os_)
    a = math.asin(1.0 / ns)
    dirs = [os_]
    for rad in (e[0], e[1]):
        for th in (a, a + 1e-3):
            dirs.append(math.cos(th) * os_ + math.sin(th) * rad)
    with np.errstate(all="ignore"):
        p = np.asarray(camera.project(np.array(dirs)), float)
    c = p[0]
    d = 0.5 * (math.hypot(*(p[2] - p[1])) + math.hypot(*(p[4] - p[3])))
    rpx = 0.5 * (math.hypot(*(p[1] - c)) + math.hypot(*(p[3] - c)))
    if not (math.isfinite(d) and d > 0):
        return math.nan, math.nan
    return 1e-3 / d, rpx if math.isfinite(rpx) else math.nan


def limb_clipped(f, camera, edge_distance, clip_margin):
    """Whether the limb of the fit ``f`` (:class:`LimbFit` with ``s``) is clipped: a segment off the valid
    pixels, or the limb (its points when every segment has one, else 64 points of the circle of ``s``)
    outside the image or within ``clip_margin`` px of an invalid pixel (``edge_distance``, (H, W) px)."""
    if f.visible < 0.999:
        return True
    H, W = edge_distance.shape
    if f.used >= 0.999:                                         # an edge point on every segment
        p = f.points
    else:
        with np.errstate(all="ignore"):
            p = np.asarray(camera.project(limb_directions(f.s, 64)), float)
    ok = np.all(np.isfinite(p), 1)
    iu = np.clip(np.rint(p[ok, 0]).astype(int), 0, W - 1)
    iv = np.clip(np.rint(p[ok, 1]).astype(int), 0, H - 1)
    out = (~ok).any() or np.any((p[ok] < -0.5).any(1) | (p[ok, 0] > W - 0.5) | (p[ok, 1] > H - 0.5))
    return bool(out or np.any(edge_distance[iv, iu] <= clip_margin))


def fit_near_limb(gray, camera, valid, edge_distance, s0, width_px, passes=(1.5, 1.0), model=True, refit_px=0.0,
                  refit_passes=(1.5, 1.0), n_rays=64, min_step=3.0, psf_sigma=0.0, clip_margin=1.5):
    """The limb fit near a known limb (``fit_limb`` without RANSAC), its pixel scale and clipping, in one
    call: the check of a region result and the tracking mode.

    Parameters
    ----------
    gray : callable
        ``(x0, y0, x1, y1) -> float32 window`` of the working grey image (only the window that the
        samples need is converted).
    camera, valid
        As :func:`fit_limb`'s.
    edge_distance : ndarray (H, W)
        Distance of each pixel to the nearest invalid one, px (``rays.CameraTables.edge_distance``).
    s0 : ndarray (3,)
        Seed (a region result's ``s``, a prediction), ``|s0| > 1``.
    width_px : float
        Half-width of the search segments across the limb of ``s0``, px (converted to cone angle with
        :func:`px_scale`).
    passes : sequence of float
        Half-widths (px) of the successive narrowing searches (``fit_limb``'s ``passes``).
    model : bool
        The profile model on this fit's inliers (``fit_limb``'s ``model``). With a refit, the first fit
        is made without it first, and again with it only when that fit uses less than 85 % of the
        limb or its rms exceeds 0.25 px (it only seeds the refit).
    refit_px : float
        When > 0 and the fit succeeds: fit again on segments ``refit_px`` wide across the fitted limb,
        with ``refit_passes`` and the profile model (the tracking mode's short refit).
    n_rays, min_step, psf_sigma
        As :func:`fit_limb`'s.
    clip_margin : float
        See :func:`limb_clipped`.

    Returns
    -------
    (LimbFit or None, float, bool)
        The fit (None when ``s0``'s limb does not project), the limb radius of ``s0`` (px) and whether
        the fitted limb is clipped. Compiled in one call (:func:`spherevs.imaging._limb_kernels.near`)
        for the cameras whose lifting is compiled, the same numbers as the NumPy route.
    """
    s0 = np.asarray(s0, float)
    lp = _lift_params(camera) if _LK.available() else None
    if lp is not None:
        return _near_compiled(gray, camera, valid, edge_distance, s0, width_px, passes, model, refit_px, refit_passes,
                              n_rays, min_step, psf_sigma, clip_margin, lp)
    sc, rpx = px_scale(camera, s0)
    if not math.isfinite(sc):
        return None, rpx, True
    w = width_px * sc
    kw = dict(n_rays=n_rays, hypotheses=0, min_step=min_step, psf_sigma=psf_sigma)
    f = fit_limb(gray, camera, valid, s0, w, w, model=model and refit_px <= 0, passes=tuple(passes), **kw)
    if model and refit_px > 0 and not (f.s is not None and f.used >= _LK._SEED_USED and f.rms <= _LK._SEED_RMS):
        f = fit_limb(gray, camera, valid, s0, w, w, model=True, passes=tuple(passes), **kw)   # (the seed of the refit)
    if refit_px > 0 and f.s is not None and float(f.s @ f.s) > 1.0:   # again on short segments around the fit
        sc1, _ = px_scale(camera, f.s)
        if math.isfinite(sc1):
            w1 = refit_px * sc1
            f = fit_limb(gray, camera, valid, f.s, w1, w1, passes=tuple(refit_passes), **kw)
    if f.s is None:
        return f, rpx, True
    return f, rpx, limb_clipped(f, camera, edge_distance, clip_margin)


def _near_compiled(gray, camera, valid, edge_distance, s0, width_px, passes, model, refit_px, refit_passes, n_rays,
                   min_step, psf_sigma, clip_margin, lp):
    """:func:`fit_near_limb` by :func:`spherevs.imaging._limb_kernels.near` (one window of the grey image
    around the limb of ``s0``, wide enough for the widest search, the refit and the profile samples)."""
    sig = math.sqrt(_KERNEL_VAR + psf_sigma ** 2)
    half = max(4.0, 3.0 * sig + 2.0)
    tt = _tt(half)
    H, W = valid.shape
    reach = width_px + max(refit_px, 0.0)
    x0, y0, x1, y1 = _LK.limb_box(s0, lp, 1.5 * reach, reach + max(7.0, half) + 4.0, W, H)
    if x1 - x0 < 2 or y1 - y0 < 2:
        return LimbFit(None, np.zeros((0, 2)), 0.0, 0.0, math.inf), math.nan, True
    win = np.ascontiguousarray(gray(x0, y0, x1, y1), np.float32)
    status, n, d, visible, st, pts, rpx, clipped = _LK.near(
        win, x0, y0, valid, edge_distance, s0, n_rays, width_px, width_px, True, passes, model, refit_px, refit_passes,
        0.5, min_step,
        3, 1.0, 0.5, None, psf_sigma ** 2, _KERNEL_VAR, _projectors(sig, tt), tt, _PROFILE_OFFSETS, clip_margin, lp)
    if status == 4 and not math.isfinite(rpx):
        return None, rpx, True
    if status != 0:
        return LimbFit(None, np.zeros((0, 2)), 0.0, float(visible), math.inf), rpx, True
    return (LimbFit(plane_to_s(n, d), pts, float(st[0]), float(visible), float(st[1]), 0.0, float(st[2]),
                    float(st[3]), float(st[4]), float(st[5]), float(st[6]), float(st[7])), rpx, bool(clipped))


_TT = {}


def _tt(half):
    """Sample offsets of the profile model, px (cached)."""
    tt = _TT.get(half)
    if tt is None:
        tt = _TT[half] = np.arange(-7.0, half + 1e-9, 0.5)
    return tt


_lift_params = _MK.cached_lift_params


def _outer_support(X, ray, scale, strength, n, d, n_rays, contrast, rpx):
    """Largest fraction of the segments with a strong candidate (half the fit's median strength) in
    one 1 px wide ring concentric with the plane ``(n, d)``, 1 to ``max(4, 0.3 rpx)`` px outside it."""
    res = (np.arccos(np.clip(X @ n, -1, 1)) - math.acos(min(d, 1.0))) / scale
    sel = (res > 1.0) & (res < max(4.0, 0.3 * rpx)) & (strength >= 0.5 * contrast)
    if not sel.any():
        return 0.0
    b = np.floor(res[sel] * 2.0).astype(np.intp)                   # half-pixel bins
    hit = np.zeros((int(b.max()) + 2, n_rays), bool)
    hit[b, ray[sel]] = True
    hit[1:] |= hit[:-1].copy()                                   # 1 px windows
    return float(hit.sum(1).max()) / n_rays


def _fit_near_compiled(gray, valid, P0, P1, s0, n_rays, inner, outer, step, min_step, per_ray, inlier_px, huber_px,
                       passes, sign, model, psf_sigma, lp):
    """:func:`fit_limb` with ``hypotheses=0`` by :func:`spherevs.imaging._limb_kernels.near` (the segments
    ``P0 -> P1`` only give the window of ``gray`` that the samples need)."""
    sig = math.sqrt(_KERNEL_VAR + psf_sigma ** 2)
    half = max(4.0, 3.0 * sig + 2.0)
    tt = _tt(half)
    H, W = valid.shape
    if callable(gray):                                           # one window for every sample
        m = max(7.0, half) + 2.0
        lo = np.minimum(P0.min(0), P1.min(0)).tolist()
        hi = np.maximum(P0.max(0), P1.max(0)).tolist()
        x0, y0 = int(max(0, math.floor(lo[0] - m))), int(max(0, math.floor(lo[1] - m)))
        x1, y1 = int(min(W, math.ceil(hi[0] + m) + 1)), int(min(H, math.ceil(hi[1] + m) + 1))
        if x1 - x0 < 2 or y1 - y0 < 2:
            return LimbFit(None, np.zeros((0, 2)), 0.0, 0.0, math.inf)
        win = gray(x0, y0, x1, y1)
    else:
        win, x0, y0 = gray, 0, 0
    win = np.ascontiguousarray(win, np.float32)
    status, n, d, visible, st, pts, _, _ = _LK.near(
        win, x0, y0, valid, _NO_EDGES, s0, n_rays, inner, outer, False, passes, model, 0.0, passes, step, min_step,
        per_ray, inlier_px, huber_px, sign, psf_sigma ** 2, _KERNEL_VAR, _projectors(sig, tt), tt, _PROFILE_OFFSETS,
        0.0, lp)
    if status != 0:
        return LimbFit(None, np.zeros((0, 2)), 0.0, float(visible), math.inf)
    return LimbFit(plane_to_s(n, d), pts, float(st[0]), float(visible), float(st[1]), 0.0, float(st[2]),
                   float(st[3]), float(st[4]), float(st[5]), float(st[6]), float(st[7]))


#: the clipping test's distance map when only the fit is wanted (of the type of ``rays.CameraTables.edge_distance``,
#: a read-only float32 view that is not contiguous: one compiled specialisation)
_NO_EDGES = np.full((1, 4), np.inf, np.float32)[:, ::2]
_NO_EDGES.setflags(write=False)


def _ransac(X, ray, scale, strength, n_rays, inlier_px, hypotheses, rng, os0, spread):
    """Best plane through three candidates of different segments ``(n, d, runner-up support)``."""
    g = np.random.default_rng(rng)
    N = len(X)
    wgt = strength * strength
    wgt = wgt / wgt.sum()
    idx = g.choice(N, size=(hypotheses * 2, 3), p=wgt)
    r = ray[idx]
    # three different segments, well apart around the limb
    sep = np.minimum(np.abs(r[:, 0] - r[:, 1]), n_rays - np.abs(r[:, 0] - r[:, 1]))
    sep = np.minimum(sep, np.minimum(np.abs(r[:, 1] - r[:, 2]), n_rays - np.abs(r[:, 1] - r[:, 2])))
    sep = np.minimum(sep, np.minimum(np.abs(r[:, 0] - r[:, 2]), n_rays - np.abs(r[:, 0] - r[:, 2])))
    idx = idx[sep >= max(2, n_rays // 16)][:hypotheses]
    if len(idx) == 0:
        return None, None, 0.0
    A, B, C = X[idx[:, 0]], X[idx[:, 1]], X[idx[:, 2]]
    n = np.cross(B - A, C - A)
    nn = np.linalg.norm(n, axis=1)
    n = n / np.maximum(nn, 1e-300)[:, None]
    d = np.einsum("ij,ij->i", n, A)
    flip = d < 0
    n[flip] *= -1
    d = np.abs(d)
    ok = (nn > 1e-12) & (d < 1.0) & (d > 0.0) & (n @ os0 > math.cos(min(math.pi, 2 * spread + 0.05)))
    if not ok.any():
        return None, None, 0.0
    n, d = n[ok], d[ok]
    res = (np.arccos(np.clip(n @ X.T, -1, 1)) - np.arccos(d)[:, None]) / scale[None, :]   # (h, N) px
    inl = np.abs(res) < inlier_px
    # support = number of distinct segments with an inlier
    sup = np.zeros((len(n), n_rays), bool)
    hh, jj = np.nonzero(inl)
    sup[hh, ray[jj]] = True
    score = sup.sum(1)
    b = int(np.argmax(score))
    s_all = n / np.sqrt(1 - d * d)[:, None]
    sb = s_all[b]
    diff = np.linalg.norm(s_all - sb, axis=1) / np.linalg.norm(sb)
    # a clearly different hypothesis: sharing under half of the best's segments
    overlap = (sup & sup[b]).sum(1) / max(1, score[b])
    other = (diff > 0.05) & (overlap < 0.5)
    runner = float(score[other].max()) / n_rays if other.any() else 0.0
    return n[b], float(d[b]), runner


#: variance (px^2) of the sampling kernel of a profile: the pixel's box (1/12) and the bilinear
#: interpolation's triangle (1/6), seen along the profile
_KERNEL_VAR = 0.25
_PROFILE_OFFSETS = np.linspace(-1.2, 1.2, 25)


def _tables(sigma):
    """Blurred step ``H``, square-root ramp ``S`` and ramp ``Q`` of depth ``x`` (px, > 0 inside), tabulated."""
    key = round(float(sigma), 4)
    hit = _TABLES.get(key)
    if hit is not None:
        return hit
    x = np.array([-12.0, 12.0])
    y = np.arange(-12.0 - 6 * sigma, 12.0 + 6 * sigma + 1e-9, 0.02)
    k = np.exp(-0.5 * (np.arange(-6 * sigma, 6 * sigma + 1e-9, 0.02) / sigma) ** 2)
    k /= k.sum()
    pos = np.maximum(y, 0.0)
    H = np.convolve((y > 0).astype(float), k, "same")
    S = np.convolve(np.sqrt(pos), k, "same")
    Q = np.convolve(pos, k, "same")
    inner = (y >= x[0] - 1e-9) & (y <= x[-1] + 1e-9)            # away from the convolution's ends
    out = (y[inner], H[inner], S[inner], Q[inner])
    _TABLES[key] = out
    return out


_TABLES = {}


def _profile_edges(gray, valid, P0, P1, tc, step, psf_sigma):
    """Sub-pixel edges (px from ``P0`` along ``P0 -> P1``) by fitting each profile near its candidate
    ``tc`` with the blurred model ``I = c0 + c1 min(x, 0) + c2 H(x) + c3 S(x) + c4 Q(x)`` of the depth
    ``x = e - t`` (px inside the edge ``e``): background level and slope, the ball's level at the limb,
    its square-root rise (``mu ~ sqrt(depth)`` at an occluding contour) and a linear term, all blurred
    by the sampling kernel and ``psf_sigma``. ``e`` is the least-squares best over a grid of offsets,
    refined by a parabola; nan where the fit fails."""
    sig = math.sqrt(_KERNEL_VAR + psf_sigma ** 2)
    xt, Ht, St, Qt = _tables(sig)
    half = max(4.0, 3.0 * sig + 2.0)
    tt = np.arange(-7.0, half + 1e-9, 0.5)                       # samples around the candidate, px
    L = np.linalg.norm(P1 - P0, axis=1)
    u = (P1 - P0) / np.maximum(L, 1e-12)[:, None]
    prof = _profiles(gray, valid, P0, u, tc[:, None] + tt[None, :])
    good = np.isfinite(prof)
    full = good.all(1)                                           # (profiles that reach invalid pixels: none)
    prof = np.where(good, prof, 0.0)
    off = _PROFILE_OFFSETS
    Q = _projectors(sig, tt)                                     # (K, o*5): orthonormal bases per offset
    # residual of the least-squares fit at each offset: |p|^2 - |Q_o^T p|^2 (the same design for all rays)
    proj = (prof @ Q).reshape(len(tc), len(off), 5)
    sse = np.einsum("nk,nk->n", prof, prof)[:, None] - np.einsum("nop,nop->no", proj, proj)
    k = np.argmin(sse, 1)
    kk = np.clip(k, 1, len(off) - 2)
    r = np.arange(len(tc))
    s0, s1, s2 = sse[r, kk - 1], sse[r, kk], sse[r, kk + 1]
    den = s0 - 2 * s1 + s2
    dk = np.where(den > 0, 0.5 * (s0 - s2) / np.where(den > 0, den, 1.0), 0.0)
    e = tc + off[kk] + np.clip(dk, -1.0, 1.0) * (off[1] - off[0])
    bad = (k == 0) | (k == len(off) - 1) | ~full
    return np.where(bad, np.nan, e)


_PROJ = {}


def _projectors(sig, tt):
    """Orthonormal bases ``(K, o * 5)`` of the profile model's design at each offset (cached per blur)."""
    key = (round(float(sig), 4), len(tt), float(tt[0]))
    hit = _PROJ.get(key)
    if hit is not None:
        return hit
    xt, Ht, St, Qt = _tables(sig)
    cols = []
    for o in _PROFILE_OFFSETS:
        x = o - tt
        A = np.stack([np.ones_like(x), np.minimum(x, 0.0), np.interp(x, xt, Ht), np.interp(x, xt, St),
                      np.interp(x, xt, Qt)], -1)
        q, _ = np.linalg.qr(A)
        cols.append(q)
    out = np.ascontiguousarray(np.concatenate(cols, 1))
    _PROJ[key] = out
    return out
