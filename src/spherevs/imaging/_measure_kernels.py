"""Optional compiled kernels (numba, extra ``spherevs[fast]``) of :mod:`spherevs.imaging.measure`.

Each kernel computes what a NumPy/OpenCV function of ``measure`` computes (named in its docstring);
``tests/test_imaging_measure_kernels.py`` checks them against each other. ``measure`` uses them when
numba is installed and :data:`ENABLED` is true; compiled on first use and cached on disk.

* :func:`blobs` — Otsu's threshold and the 8-connected blobs of the subsampled image (detection).
* :func:`region_levels`, :func:`shape_deviation` — the region's levels and threshold, the shape test.
* :func:`zone` — the pixel sets of the region's window: the morphology of ``measure._zone`` on row
  runs (exactly OpenCV's ``erode`` / ``dilate`` with the same structuring elements and borders), the
  edge band, the candidates of the brightness and background fits, the interior's moments.
* :func:`coverage_pass` — one pass of the sub-pixel edge coverage (module doc of ``measure``,
  item 3): per-pixel edge geometry, the fits of the ball's brightness next to the limb and of the
  background, the coverage of each band pixel and the band's moment sums.
* :func:`contour_points`, :func:`lift`, :func:`plane_s` — the contour route: sub-pixel edge points,
  their rays, the plane fit (derivations §12.2). :func:`contour_fit` does the three (and the coverage map and the
  contour's deviation from an ellipse) in one call for a ball that is not clipped.

Compile time: every helper has one specialisation (int64 counters and indices, no literal
arguments), only the per-pixel geometry of the coverage pass is inlined at the Numba IR level, the
helpers have no CPython or C wrapper and no cache of their own (see ``_get``), and the mean-levels
pass is its own small kernel.
* :func:`marks` — the marks' candidates and directions.

Pixel lists (``lists``): ``(L, n_fit, n_background, n_band)`` with ``L`` an int32 ``(6, n)`` array of
rows ``(y, x)`` of the brightness candidates (zone and core), the background candidates (zone,
outside the region) and the band pixels, each in row-major order. Flags (uint8 window): :data:`BAND`,
:data:`HOLE` (a band pixel of a mark), :data:`INTERIOR` (coverage 1).

Geometry modes (``mode``): :data:`MODE_IMAGE`, the region's edge is the ellipse of its pixel moments
``par = (gu, gv, q11, q12, q22)`` (window coordinates, ``Q = N^-1 / 4``: the boundary is
``p^T Q p = 1``); :data:`MODE_CAMERA`, the silhouette cone of an estimate ``s`` from the camera's ray
table, ``par = (os, e1, e2, |s|, asin(1/|s|), 1/|s|, sqrt(1 - 1/|s|^2))``; :data:`MODE_LEVELS`, no
geometry, the mean levels ``par = (B, F)``.
"""
from __future__ import annotations

import math

import numpy as np

from ..linalg import cholesky, cholesky_solve, sym3_min_eigvec   # compiled into the kernels that call them

try:
    import numba
except ImportError:               # the NumPy/OpenCV path of measure serves everywhere
    numba = None

__all__ = ["available", "region_levels", "shape_deviation", "blobs", "zone", "coverage_pass", "contour_points",
           "set_band", "lift", "lift_params", "contour_fit", "plane_s", "marks", "covered_np", "covered_moments_np", "BAND", "HOLE", "INTERIOR",
           "MODE_IMAGE", "MODE_CAMERA", "MODE_LEVELS", "ENABLED"]

BAND, HOLE, INTERIOR = 2, 16, 32
MODE_IMAGE, MODE_CAMERA, MODE_LEVELS = 0, 1, 2
#: use the compiled kernels when numba is installed (tests switch it off to run the NumPy path)
ENABLED = True

_GX, _GW = np.polynomial.legendre.leggauss(3)
_SQ12 = 1.0 / math.sqrt(12.0)


def available():
    """Whether the compiled kernels can be used (numba installed and :data:`ENABLED`)."""
    return numba is not None and ENABLED


# --------------------------------------------------------------------------------------------------
# morphology on row runs (binary masks as sorted disjoint [start, end] pixel intervals per row)
def _mask_runs(M, N, S, E, o):
    """Runs of the nonzero pixels of each row of ``M`` into set ``o`` of the workspace ``N, S, E``."""
    h, w = M.shape
    for y in range(h):
        k = 0
        prev = 0
        for x in range(w):
            v = M[y, x] != 0
            if v != prev:
                if v:
                    S[o, y, k] = x
                else:
                    E[o, y, k] = x - 1
                    k += 1
                prev = v
        if prev:
            E[o, y, k] = w - 1
            k += 1
        N[o, y] = k


def _intersect(s1, e1, n1, s2, e2, n2, so, eo):
    """Intersection of two run lists into ``so, eo``; returns its length."""
    i, j, n = 0, 0, 0
    while i < n1 and j < n2:
        lo = max(s1[i], s2[j])
        hi = min(e1[i], e2[j])
        if lo <= hi:
            so[n] = lo
            eo[n] = hi
            n += 1
        if e1[i] < e2[j]:
            i += 1
        else:
            j += 1
    return n


def _subtract(s1, e1, n1, s2, e2, n2, so, eo):
    """Runs of list 1 minus list 2 into ``so, eo``; returns its length."""
    n, j = 0, 0
    for i in range(n1):
        a, b = s1[i], e1[i]
        cur = a
        while j < n2 and e2[j] < cur:
            j += 1
        jj = j
        while jj < n2 and s2[jj] <= b:
            if s2[jj] > cur:
                so[n] = cur
                eo[n] = s2[jj] - 1
                n += 1
            cur = max(cur, e2[jj] + 1)
            jj += 1
        if cur <= b:
            so[n] = cur
            eo[n] = b
            n += 1
    return n


def _erode(N, S, E, i, o, hw, w, T):
    """Set ``o`` = set ``i`` eroded by a symmetric element whose row ``dy`` (``-k..k``) is the centred
    interval of half-width ``hw[dy + k]`` (-1: empty row); outside the window counts as set (OpenCV's
    default border for ``erode``). ``T`` (6, C) int32 scratch."""
    h = N.shape[1]
    k = (len(hw) - 1) // 2
    for y in range(h):
        T[0, 0], T[1, 0] = 0, w - 1
        m = np.int64(1)                                        # (np.int64: no literal specialisations)
        for dy in range(-k, k + 1):
            r = hw[dy + k]
            yy = y + dy
            if r < 0 or yy < 0 or yy >= h:
                continue
            u = np.int64(0)
            for j in range(N[i, yy]):
                a, b = S[i, yy, j], E[i, yy, j]
                a2 = a + r if a > 0 else 0
                b2 = b - r if b < w - 1 else w - 1
                if a2 <= b2:
                    T[2, u] = a2
                    T[3, u] = b2
                    u += 1
            m = _intersect(T[0], T[1], m, T[2], T[3], u, T[4], T[5])
            for j in range(m):
                T[0, j] = T[4, j]
                T[1, j] = T[5, j]
            if m == 0:
                break
        N[o, y] = m
        for j in range(m):
            S[o, y, j] = T[0, j]
            E[o, y, j] = T[1, j]


def _dilate(N, S, E, i, o, hw, w, bs, be):
    """Set ``o`` = set ``i`` dilated by the element of :func:`_erode` (outside the window: unset);
    ``bs, be`` scratch of ``(2k + 1) C`` int32."""
    h = N.shape[1]
    k = (len(hw) - 1) // 2
    for y in range(h):
        u = 0
        for dy in range(-k, k + 1):
            r = hw[dy + k]
            yy = y + dy
            if r < 0 or yy < 0 or yy >= h:
                continue
            for j in range(N[i, yy]):
                a, b = max(S[i, yy, j] - r, 0), min(E[i, yy, j] + r, w - 1)
                q = u                                          # insertion by start
                while q > 0 and bs[q - 1] > a:
                    bs[q] = bs[q - 1]
                    be[q] = be[q - 1]
                    q -= 1
                bs[q] = a
                be[q] = b
                u += 1
        m = 0
        for q in range(u):                                     # merge overlapping or touching runs
            if m > 0 and bs[q] <= E[o, y, m - 1] + 1:
                E[o, y, m - 1] = max(E[o, y, m - 1], be[q])
            else:
                S[o, y, m] = bs[q]
                E[o, y, m] = be[q]
                m += 1
        N[o, y] = m


def _binop(N, S, E, a, b, o, op):
    """Set ``o`` = set ``a`` intersected with (``op`` 0) or minus (1) set ``b``, row by row."""
    for y in range(N.shape[1]):
        if op == 0:
            N[o, y] = _intersect(S[a, y], E[a, y], N[a, y], S[b, y], E[b, y], N[b, y], S[o, y], E[o, y])
        else:
            N[o, y] = _subtract(S[a, y], E[a, y], N[a, y], S[b, y], E[b, y], N[b, y], S[o, y], E[o, y])


def _zone(I, filled, raw, ed, all_valid, scan, interior, hw_disk, hw_out, hw_disk1, hw1, hw3, hw4, hw7):
    """Compiled ``measure._zone`` (see :func:`zone`)."""
    h, w = filled.shape
    C = w // 2 + 2
    N = np.zeros((17, h), np.int64)
    S = np.empty((17, h, C), np.int32)
    E = np.empty((17, h, C), np.int32)
    T = np.empty((6, C), np.int32)
    kmax = max(len(hw_disk), len(hw_out), len(hw4), 15)
    bs, be = np.empty(kmax * C, np.int32), np.empty(kmax * C, np.int32)
    # set indices and operations as int64 variables (literal constants would compile one specialisation
    # of each helper per value)
    FI, RW, ER, DR, T1, T2, ZN, CO, HO, BA, FT, BG, LV, HB, MK, AND, SUB = np.arange(17)
    AND, SUB = AND - AND, SUB - SUB + 1
    _mask_runs(filled, N, S, E, FI)
    _mask_runs(raw, N, S, E, RW)
    _erode(N, S, E, FI, ER, hw_disk, w, T)                     # interior
    _dilate(N, S, E, FI, DR, hw_out, w, bs, be)                # band's outer side
    _dilate(N, S, E, DR, T1, hw4, w, bs, be)
    _erode(N, S, E, ER, T2, hw7, w, T)
    _binop(N, S, E, T1, T2, ZN, SUB)                             # zone
    _erode(N, S, E, RW, CO, hw1, w, T)                         # core
    _binop(N, S, E, FI, RW, HO, SUB)                             # holes (marks)
    nho = 0
    for y in range(h):
        nho += N[HO, y]
    if nho > 0:
        _dilate(N, S, E, HO, T1, hw3, w, bs, be)
        _binop(N, S, E, CO, T1, T2, SUB)
        CO = T2
    _binop(N, S, E, DR, ER, BA, SUB)                             # band
    _binop(N, S, E, ZN, CO, FT, AND)                             # brightness candidates
    _binop(N, S, E, ZN, FI, BG, SUB)                             # background candidates
    _binop(N, S, E, FT, ER, LV, AND)
    _binop(N, S, E, BA, HO, HB, AND)
    _erode(N, S, E, FI, T1, hw_disk1, w, T)                    # the marks' candidates: holes of the
    _binop(N, S, E, T1, RW, MK, SUB)                             # region eroded by a 3 x 3 disc
    nh = 0
    for y in range(h):
        nh += N[MK, y]
    holes = np.empty((nh, 3), np.int32)
    nh = 0
    for y in range(h):
        for j in range(N[MK, y]):
            holes[nh, 0], holes[nh, 1], holes[nh, 2] = y, S[MK, y, j], E[MK, y, j]
            nh += 1
    nf, nb, nn = 0, 0, 0
    for y in range(h):
        for j in range(N[FT, y]):
            nf += E[FT, y, j] - S[FT, y, j] + 1
        for j in range(N[BG, y]):
            nb += E[BG, y, j] - S[BG, y, j] + 1
        for j in range(N[BA, y]):
            nn += E[BA, y, j] - S[BA, y, j] + 1
    L = np.empty((6, max(nf, nb, nn, 1)), np.int32)
    flags = np.zeros((h, w), np.uint8)
    ME = np.zeros(6)
    kf, kb, kn = 0, 0, 0
    sF, cF = 0.0, 0
    dmin = np.inf
    for y in range(h):
        for j in range(N[FT, y]):
            for x in range(S[FT, y, j], E[FT, y, j] + 1):
                L[0, kf] = y
                L[1, kf] = x
                kf += 1
        for j in range(N[BG, y]):
            for x in range(S[BG, y, j], E[BG, y, j] + 1):
                L[2, kb] = y
                L[3, kb] = x
                kb += 1
        for j in range(N[BA, y]):
            for x in range(S[BA, y, j], E[BA, y, j] + 1):
                L[4, kn] = y
                L[5, kn] = x
                kn += 1
                flags[y, x] = 2
        for j in range(N[HB, y]):
            for x in range(S[HB, y, j], E[HB, y, j] + 1):
                flags[y, x] |= 16
        for j in range(N[LV, y]):
            for x in range(S[LV, y, j], E[LV, y, j] + 1):
                sF += I[y, x]
                cF += 1
        for j in range(N[ER, y]):                              # interior: coverage 1
            a, b = S[ER, y, j], E[ER, y, j]
            if interior:
                for x in range(a, b + 1):
                    flags[y, x] = 32
            m = b - a + 1                                      # its moments in closed form
            sx = 0.5 * (a + b) * m
            sxx = (b * (b + 1.0) * (2.0 * b + 1.0) - (a - 1.0) * a * (2.0 * a - 1.0)) / 6.0
            ME[0] += m
            ME[1] += sx
            ME[2] += y * m
            ME[3] += sxx
            ME[4] += y * sx
            ME[5] += y * y * m
        for j in range(N[DR, y]):                              # nearest invalid pixel to the band
            if not scan:
                break
            if all_valid:                                      # (the image border: at a run's end)
                dmin = min(dmin, ed[y, S[DR, y, j]], ed[y, E[DR, y, j]])
                continue
            for x in range(S[DR, y, j], E[DR, y, j] + 1):
                dmin = min(dmin, ed[y, x])
    return flags, L, nf, nb, nn, sF / cF if cF else np.nan, ME, dmin, holes


# --------------------------------------------------------------------------------------------------
# detection
def _otsu(s8):
    """Otsu's threshold of a uint8 image, as OpenCV's ``THRESH_OTSU`` (the same arithmetic)."""
    h, w = s8.shape
    h4 = np.zeros((4, 256), np.int32)                          # 4 interleaved histograms: no store-load
    for y in range(h):                                         # chains on runs of equal values
        x = 0
        while x + 4 <= w:
            h4[0, s8[y, x]] += 1
            h4[1, s8[y, x + 1]] += 1
            h4[2, s8[y, x + 2]] += 1
            h4[3, s8[y, x + 3]] += 1
            x += 4
        while x < w:
            h4[0, s8[y, x]] += 1
            x += 1
    hist = np.empty(256, np.int64)
    for i in range(256):
        hist[i] = h4[0, i] + h4[1, i] + h4[2, i] + h4[3, i]
    scale = 1.0 / (h * w)
    mu = 0.0
    for i in range(256):
        mu += i * float(hist[i])
    mu *= scale
    mu1, q1, max_sigma, max_val = 0.0, 0.0, 0.0, 0
    eps = 1.1920928955078125e-07                               # FLT_EPSILON
    for i in range(256):
        p_i = hist[i] * scale
        mu1 *= q1
        q1 += p_i
        q2 = 1.0 - q1
        if min(q1, q2) < eps or max(q1, q2) > 1.0 - eps:
            continue
        mu1 = (mu1 + i * p_i) / q1
        mu2 = (mu - q1 * mu1) / q2
        sigma = q1 * q2 * (mu1 - mu2) * (mu1 - mu2)
        if sigma > max_sigma:
            max_sigma = sigma
            max_val = i
    return max_val


def _find(par, i):
    while par[i] != i:
        par[i] = par[par[i]]
        i = par[i]
    return i



def _link_runs(par, ra, rb, j, prev1, a, b, n):
    """Union the run ``n`` = ``[a, b]`` of a row with the runs ``j..prev1-1`` of the row above that
    touch it (8-connected: overlap with one px of slack); returns where the next run's scan starts."""
    while j < prev1 and rb[j] < a - 1:                        # runs of the row above that end too early
        j += 1
    k = j
    while k < prev1 and ra[k] <= b + 1:
        r1, r2 = _find(par, k), _find(par, n)
        if r1 != r2:
            if r1 < r2:
                par[r2] = r1
            else:
                par[r1] = r2
        k += 1
    return k - 1 if k > j else j

def _blobs(s8):
    """Otsu's threshold ``t`` of ``s8`` and the 8-connected components of ``s8 > t``, as
    ``cv2.connectedComponentsWithStats``: stats rows ``(x, y, w, h, area)``, row 0 for the
    background, components in the raster order of their first pixel."""
    t = _otsu(s8)
    h, w = s8.shape
    cap = h * ((w + 1) // 2) + 1
    ry = np.empty(cap, np.int32)
    ra = np.empty(cap, np.int32)
    rb = np.empty(cap, np.int32)
    par = np.empty(cap, np.int64)
    n = np.int64(0)
    prev0, prev1 = n, n                                        # runs of the previous row (int64, not
    for y in range(h):                                         # literals: one signature of _link_runs)
        cur0 = n
        x = n - n
        j = prev0
        while x < w:
            if s8[y, x] > t:
                a = x
                while x < w and s8[y, x] > t:
                    x += 1
                b = x - 1
                ry[n], ra[n], rb[n] = y, a, b
                par[n] = n
                j = _link_runs(par, ra, rb, j, prev1, a, b, n)
                n += 1
            else:
                x += 1
        prev0, prev1 = cur0, n
    lab = np.empty(n, np.int64)                                # (loops: np.full compiles slowly)
    for i in range(n):
        lab[i] = -1
    m = 0
    for i in range(n):                                         # roots in the order of their first run
        r = _find(par, i)
        if lab[r] < 0:
            lab[r] = m
            m += 1
    st = np.zeros((m + 1, 5), np.int32)
    for c in range(1, m + 1):
        st[c, 0], st[c, 1] = w, h
    for i in range(n):
        c = lab[_find(par, i)] + 1
        st[c, 0] = min(st[c, 0], ra[i])
        st[c, 1] = min(st[c, 1], ry[i])
        st[c, 2] = max(st[c, 2], rb[i])                        # max x for now
        st[c, 3] = max(st[c, 3], ry[i])
        st[c, 4] += rb[i] - ra[i] + 1
    tot = 0
    for c in range(1, m + 1):
        st[c, 2] = st[c, 2] - st[c, 0] + 1
        st[c, 3] = st[c, 3] - st[c, 1] + 1
        tot += st[c, 4]
    st[0, 0], st[0, 1], st[0, 2], st[0, 3], st[0, 4] = 0, 0, w, h, h * w - tot
    return t, st


def _sorted(a):
    """Sorted copy of a 1-d float array (heapsort: compiles faster than ``np.sort``)."""
    v = a.copy()
    n = len(v)
    for start in range(n // 2 - 1, -1, -1):
        _sift(v, start, n)
    for end in range(n - 1, 0, -1):
        v[0], v[end] = v[end], v[0]
        _sift(v, np.int64(0), end)
    return v


def _sift(v, i, n):
    while True:
        c = 2 * i + 1
        if c >= n:
            return
        if c + 1 < n and v[c + 1] > v[c]:
            c += 1
        if v[c] <= v[i]:
            return
        v[i], v[c] = v[c], v[i]
        i = c


def _kth_smallest(v, n, k):
    """The k-th smallest (0-based) of ``v[:n]`` (``np.sort(v[:n])[k]``) and the largest, for a small k:
    a sorted buffer of the k + 1 smallest."""
    buf = np.empty(k + 1)
    m = 0
    vmax = -np.inf
    for i in range(n):
        x = v[i]
        vmax = max(vmax, x)
        if m == k + 1 and x >= buf[k]:
            continue
        j = m if m < k + 1 else k                              # insert, dropping the largest if full
        while j > 0 and buf[j - 1] > x:
            if j < k + 1:
                buf[j] = buf[j - 1]
            j -= 1
        buf[j] = x
        if m < k + 1:
            m += 1
    return buf[k], vmax


def _median_sorted(v, n):
    return v[n // 2] if n % 2 else 0.5 * (v[n // 2 - 1] + v[n // 2])


def _region_levels(roi, thr, min_contrast):
    """``measure._region``'s levels: the pixels above ``thr`` (count, mean F0), the window border's
    pixels at or below it (median B0, robust spread sB) and the threshold ``mid`` with its mask
    ``raw`` (None-like empty mask when the window cannot hold a ball)."""
    h, w = roi.shape
    na, sF = 0, 0.0
    for y in range(h):
        for x in range(w):
            v = roi[y, x]
            if v > thr:
                na += 1
                sF += v
    raw = np.zeros((h, w), np.uint8)
    nb = 2 * w + 2 * max(h - 2, 0) if h > 1 else w
    edge = np.empty(nb)
    k = np.int64(0)
    for x in range(w):                                         # the window's border, as measure._region
        if roi[0, x] <= thr:
            edge[k] = roi[0, x]
            k += 1
    if h > 1:
        for x in range(w):
            if roi[h - 1, x] <= thr:
                edge[k] = roi[h - 1, x]
                k += 1
    for y in range(1, h - 1):
        if roi[y, 0] <= thr:
            edge[k] = roi[y, 0]
            k += 1
    for y in range(1, h - 1):
        if roi[y, w - 1] <= thr:
            edge[k] = roi[y, w - 1]
            k += 1
    if na == 0 or na == h * w or k < 8:
        return na, np.nan, np.nan, np.nan, np.nan, raw
    F0 = sF / na
    srt = _sorted(edge[:k])
    B0 = _median_sorted(srt, k)
    dev = np.empty(k)
    for i in range(k):
        dev[i] = abs(srt[i] - B0)
    sB = 1.4826 * _median_sorted(_sorted(dev), k)              # robust spread (noise, texture)
    if F0 - B0 < min_contrast:
        return na, F0, B0, sB, np.nan, raw
    mid = B0 + max(min_contrast, 3.0 * sB, 0.1 * (F0 - B0))    # just above the background
    for y in range(h):
        for x in range(w):
            raw[y, x] = roi[y, x] > mid
    return na, F0, B0, sB, mid, raw


def _shape_dev(pts, cx, cy, c, s, a, b):
    """Mean and largest relative radial deviation of the points ``(n, 2)`` from an ellipse."""
    n = pts.shape[0]
    sm, mx = 0.0, 0.0
    for i in range(n):
        dx, dy = pts[i, 0] - cx, pts[i, 1] - cy
        p = (dx * c + dy * s) / a
        q = (-dx * s + dy * c) / b
        e = abs(math.sqrt(p * p + q * q) - 1.0)
        sm += e
        mx = max(mx, e)
    return sm / n, mx


# --------------------------------------------------------------------------------------------------
# coverage
def _sin_cos(x):
    """``(sin x, cos x)``; Taylor series for |x| < 0.05 (error below 1e-17)."""
    if abs(x) < 0.05:
        x2 = x * x
        return (x * (1.0 - x2 / 6.0 * (1.0 - x2 / 20.0 * (1.0 - x2 / 42.0))),
                1.0 - x2 / 2.0 * (1.0 - x2 / 12.0 * (1.0 - x2 / 30.0 * (1.0 - x2 / 56.0))))
    return math.sin(x), math.cos(x)


def _atan2(y, x):
    """``atan2(y, x)``; Taylor series of ``atan(y / x)`` for x > 0, |y| < 0.05 x (error below 1e-18)."""
    if x > 0.0 and abs(y) < 0.05 * x:
        t = y / x
        t2 = t * t
        return t * (1.0 - t2 * (1.0 / 3.0 - t2 * (0.2 - t2 * (1.0 / 7.0 - t2 * (1.0 / 9.0 - t2 / 11.0)))))
    return math.atan2(y, x)


def _radial(mode, d, k, qs):
    """``q``, the sine of the angle between the surface normal and the ray at depth ``d`` px (1 at
    the limb; image mode: the ellipse's normalised radius ``1 - d k``; camera mode:
    ``|s| sin(asin(1/|s|) - d k) = cos(d k) - q_s sin(d k)``, ``q_s = sqrt(|s|^2 - 1)``, derivations §2),
    clipped to [0, 1], and ``mu = sqrt(1 - q^2)``."""
    if mode == 0:
        q = 1.0 - d * k
    else:
        sn, cs = _sin_cos(d * k)
        q = abs(cs - qs * sn)
    if q > 1.0:
        q = 1.0
    elif q < 0.0:
        q = 0.0
    return q, math.sqrt(1.0 - q * q)


def _chol_solve(A, b):
    """Least squares through the normal matrix ``A`` (m, m) and ``b`` (m,), with the tiny ridge of
    ``measure._solve``, by :func:`spherevs.linalg.cholesky` in place (A is overwritten); NaN when A is
    not positive definite."""
    m = A.shape[0]
    tr = 0.0
    for i in range(m):
        tr += A[i, i]
    ridge = 1e-9 * (tr / m + 1e-30)
    for i in range(m):
        A[i, i] += ridge
    x = np.empty(m)
    if not cholesky(A, A, m):
        for i in range(m):
            x[i] = np.nan
        return x
    cholesky_solve(A, b, x, m)
    return x


def _gram(At, m, n, y, A, b):
    """Normal matrix ``A`` (m, m) and right-hand side ``b`` of the design whose columns are the rows
    of ``At`` (first n entries) and the data ``y``."""
    for j in range(m):
        for p in range(j + 1):
            acc = 0.0
            for i in range(n):
                acc += At[j, i] * At[p, i]
            A[j, p] = acc
            A[p, j] = acc
        acc = 0.0
        for i in range(n):
            acc += At[j, i] * y[i]
        b[j] = acc


def _lit_fit(At, If, n, lit, G0, b0):
    """The brightness fit ``F = a + L`` on the lit samples (``L`` zeroed elsewhere), design columns
    ``At`` (11, >= n): coefficients, ``L`` of every sample and the rms residual. ``G0, b0``: the
    normal matrix and right-hand side of all the samples lit (the unlit rows are taken off them)."""
    m = At.shape[0]
    A = G0.copy()
    b = b0.copy()
    for i in range(n):
        if lit[i]:
            continue
        for j in range(1, m):                                  # the row (1, a) becomes (1, 0)
            aj = At[j, i]
            b[j] -= aj * If[i]
            A[j, 0] -= aj
            for p in range(1, j + 1):
                A[j, p] -= aj * At[p, i]
    for j in range(m):
        for p in range(j):
            A[p, j] = A[j, p]
    c = _chol_solve(A, b)
    L = np.empty(n)
    ss = 0.0
    for i in range(n):
        acc = 0.0
        for j in range(1, m):
            acc += At[j, i] * c[j]
        L[i] = acc
        r = If[i] - c[0] - (acc if lit[i] else 0.0)
        ss += r * r
    return c, L, math.sqrt(ss / n)


def _covered(dc, mx, my, dk, wk):
    """Nodes ``dk`` and weights ``wk`` (9,) of the quadrature in depth over the covered part of a
    pixel crossed by a straight edge; ``dc`` is the depth of the pixel centre (px, positive inside)
    and ``(mx, my)`` the unit normal towards the inside. The depth of a point of the unit square is
    ``dc + o . m``, distributed as a trapezoid (the sum of two uniform variables of widths ``|mx|``,
    ``|my|``); it is split at its kinks, each piece clipped at depth 0 and mapped by ``depth = x^2``
    (the shading turns like ``sqrt(depth)`` at an occluding contour), then integrated by
    Gauss-Legendre with 3 nodes: exact for integrands polynomial of degree 5 in ``sqrt(depth)``, and
    ``sum(wk)`` is the covered fraction. Returns the number of nodes used (empty pieces are skipped)."""
    ax, ay = abs(mx), abs(my)
    a = max(max(ax, ay), 1e-12)
    b = min(ax, ay)
    bb = max(b, 1e-12)
    h1, h2 = 0.5 * (a + b), 0.5 * (a - b)
    k = 0
    for piece in range(3):
        if piece == 0:
            lo, hi = -h1, -h2
        elif piece == 1:
            lo, hi = -h2, h2
        else:
            lo, hi = h2, h1
        if dc + hi <= 0.0 or hi <= lo:
            continue
        x0 = math.sqrt(max(dc + lo, 0.0))
        x1 = math.sqrt(dc + hi)
        half = 0.5 * (x1 - x0)
        for g in range(3):
            x = x0 + half * (_GX[g] + 1.0)
            d = x * x
            tau = d - dc
            if piece == 0:
                p = (tau + h1) / (a * bb) if b > 1e-9 else 0.0
            elif piece == 1:
                p = 1.0 / a
            else:
                p = (h1 - tau) / (a * bb) if b > 1e-9 else 0.0
            dk[k] = d
            wk[k] = max(p, 0.0) * 2.0 * x * half * _GW[g]
            k += 1
    return k


#: series of sqrt(1 - x/2), x = G d (mu^2 = G d (2 - G d) in image mode): 1 - x/4 - x^2/32 - x^3/128
_MU_SERIES = (1.0, -0.25, -1.0 / 32.0, -1.0 / 128.0)


def _covered_moments(dc, mx, my, G):
    """Image mode, the integrals over the covered part of a pixel crossed by a straight edge (see
    :func:`_covered`) of 1, the depth d and ``mu = sqrt(G d (2 - G d))`` (``q = 1 - G d``): closed
    forms of the trapezoid's pieces (density linear in d; ``mu`` as ``sqrt(2 G d)`` times its series
    in ``G d``, to ``(G d)^3``). Returns ``(W, Md, Mmu)``; ``W`` is the covered fraction."""
    ax, ay = abs(mx), abs(my)
    a = max(max(ax, ay), 1e-12)
    b = min(ax, ay)
    h1, h2 = 0.5 * (a + b), 0.5 * (a - b)
    ramp = b > 1e-9
    ia = 1.0 / a
    iab = ia / b if ramp else 0.0
    c1, c2, c3 = -0.25 * G, -G * G / 32.0, -G * G * G / 128.0
    W, Md, Mm = 0.0, 0.0, 0.0
    for piece in range(3):
        if piece == 0:
            lo, hi, al, be = dc - h1, dc - h2, -(dc - h1) * iab, iab       # the rising ramp
        elif piece == 1:
            lo, hi, al, be = dc - h2, dc + h2, ia, 0.0                     # the flat part
        else:
            lo, hi, al, be = dc + h2, dc + h1, (dc + h1) * iab, -iab       # the falling ramp
        if (piece != 1 and not ramp) or hi <= 0.0 or hi <= lo:
            continue
        lo = max(lo, 0.0)
        lo2, hi2 = lo * lo, hi * hi
        W += al * (hi - lo) + 0.5 * be * (hi2 - lo2)
        Md += 0.5 * al * (hi2 - lo2) + (1.0 / 3.0) * be * (hi2 * hi - lo2 * lo)
        # int d^(m + 1/2) (al + be d) dd, m = 0..3, from the powers d^(k/2), k = 3, 5, ..., 11
        xl, xu = math.sqrt(lo), math.sqrt(hi)
        p3 = xu * hi - xl * lo
        p5 = xu * hi2 - xl * lo2
        p7 = xu * hi2 * hi - xl * lo2 * lo
        p9 = xu * hi2 * hi2 - xl * lo2 * lo2
        p11 = xu * hi2 * hi2 * hi - xl * lo2 * lo2 * lo
        Mm += (al * (p3 * (1.0 / 1.5) + c1 * p5 * (1.0 / 2.5) + c2 * p7 * (1.0 / 3.5) + c3 * p9 * (1.0 / 4.5))
               + be * (p5 * (1.0 / 2.5) + c1 * p7 * (1.0 / 3.5) + c2 * p9 * (1.0 / 4.5) + c3 * p11 * (1.0 / 5.5)))
    return W, Md, math.sqrt(2.0 * G) * Mm


def covered_moments_np(dc, mx, my, G):
    """NumPy :func:`_covered_moments` for arrays ``(n,)``."""
    dc = np.asarray(dc, float)[:, None]
    ax, ay = np.abs(mx), np.abs(my)
    a = np.maximum(np.maximum(ax, ay), 1e-12)[:, None]
    b = np.minimum(ax, ay)[:, None]
    G = np.asarray(G, float)[:, None]
    h1, h2 = 0.5 * (a + b), 0.5 * (a - b)
    ramp = b > 1e-9
    iab = np.where(ramp, 1.0 / (a * np.where(ramp, b, 1.0)), 0.0)
    lo = np.concatenate([dc - h1, dc - h2, dc + h2], 1)                   # (n, 3) pieces
    hi = np.concatenate([dc - h2, dc + h2, dc + h1], 1)
    al = np.concatenate([-(dc - h1) * iab, np.broadcast_to(1.0 / a, dc.shape), (dc + h1) * iab], 1)
    be = np.concatenate([iab, np.zeros_like(dc), -iab], 1)
    used = (hi > 0.0) & (hi > lo) & np.concatenate([ramp, np.ones_like(ramp), ramp], 1)
    lo = np.maximum(lo, 0.0)
    hi = np.where(used, hi, lo)
    lo2, hi2 = lo * lo, hi * hi
    W = al * (hi - lo) + 0.5 * be * (hi2 - lo2)
    Md = 0.5 * al * (hi2 - lo2) + be * (hi2 * hi - lo2 * lo) / 3.0
    pl, pu = np.sqrt(lo) * lo, np.sqrt(hi) * hi
    acc, gm = 0.0, 1.0
    for m in range(4):
        e = m + 1.5
        pl2, pu2 = pl * lo, pu * hi
        acc = acc + _MU_SERIES[m] * gm * (al * (pu - pl) / e + be * (pu2 - pl2) / (e + 1.0))
        gm = gm * G
        pl, pu = pl2, pu2
    z = np.where(used, 1.0, 0.0)
    return (W * z).sum(1), (Md * z).sum(1), np.sqrt(2.0 * G[:, 0]) * (acc * z).sum(1)


def covered_np(dc, mx, my):
    """NumPy :func:`_covered` for arrays ``(n,)``: nodes and weights ``(n, 9)`` (zero weights on
    empty pieces)."""
    dc = np.asarray(dc, float)[:, None, None]
    ax, ay = np.abs(mx), np.abs(my)
    a = np.maximum(np.maximum(ax, ay), 1e-12)[:, None, None]
    b = np.minimum(ax, ay)[:, None, None]
    bb = np.maximum(b, 1e-12)
    h1, h2 = 0.5 * (a + b), 0.5 * (a - b)
    lo = np.concatenate([-h1, -h2, h2], 1)                                 # (n, 3, 1) pieces
    hi = np.concatenate([-h2, h2, h1], 1)
    used = (dc + hi > 0.0) & (hi > lo)
    x0 = np.sqrt(np.maximum(dc + lo, 0.0))
    x1 = np.sqrt(np.maximum(dc + hi, 0.0))
    half = 0.5 * (x1 - x0)
    x = x0 + half * (_GX + 1.0)                                            # (n, 3, 3)
    d = x * x
    tau = d - dc
    rise = np.where(b > 1e-9, (tau + h1) / (a * bb), 0.0)
    fall = np.where(b > 1e-9, (h1 - tau) / (a * bb), 0.0)
    p = np.concatenate([rise[:, :1], np.broadcast_to(1.0 / a, rise[:, 1:2].shape), fall[:, 2:]], 1)
    wgt = np.where(used, np.maximum(p, 0.0) * 2.0 * x * half * _GW, 0.0)
    n = d.shape[0]
    return d.reshape(n, 9), wgt.reshape(n, 9)


def _shade(L, clamp):
    return max(L, 0.0) if clamp else L


def _geom(mode, par, rays, tx0, ty0, y, x):
    """Edge geometry at window pixel ``(y, x)``: depth inside the edge (px), the scale of
    :func:`_radial`, the unit normal towards the inside and the azimuth's cosine and sine."""
    if mode == 0:                                              # edge = ellipse of the moments (derivations §4)
        px_, py_ = x - par[0], y - par[1]
        qx = par[2] * px_ + par[3] * py_
        qy = par[3] * px_ + par[4] * py_
        hh = math.sqrt(max(px_ * qx + py_ * qy, 1e-30))
        qn = max(math.sqrt(qx * qx + qy * qy), 1e-30)
        iq = 1.0 / qn
        ux, uy = qx * iq, qy * iq                              # outward normal; its angle is the azimuth
        return (1.0 - hh) * hh * iq, qn / hh, -ux, -uy, ux, uy
    Ht, Wt = rays.shape[1], rays.shape[2]                      # silhouette cone of s (derivations §2)
    o0, o1, o2 = par[0], par[1], par[2]
    gy, gx = ty0 + y, tx0 + x
    r0, r1, r2 = float(rays[0, gy, gx]), float(rays[1, gy, gx]), float(rays[2, gy, gx])
    c = o0 * r0 + o1 * r1 + o2 * r2
    ex = par[3] * r0 + par[4] * r1 + par[5] * r2
    ey = par[6] * r0 + par[7] * r1 + par[8] * r2
    xp, xm = min(gx + 1, Wt - 1), max(gx - 1, 0)
    yp, ym = min(gy + 1, Ht - 1), max(gy - 1, 0)
    cu = (o0 * (float(rays[0, gy, xp]) - float(rays[0, gy, xm]))
          + o1 * (float(rays[1, gy, xp]) - float(rays[1, gy, xm]))
          + o2 * (float(rays[2, gy, xp]) - float(rays[2, gy, xm])))
    cv = (o0 * (float(rays[0, yp, gx]) - float(rays[0, ym, gx]))
          + o1 * (float(rays[1, yp, gx]) - float(rays[1, ym, gx]))
          + o2 * (float(rays[2, yp, gx]) - float(rays[2, ym, gx])))
    st = max(math.sqrt(ex * ex + ey * ey), 1e-12)
    gn = max(0.5 * math.sqrt(cu * cu + cv * cv), 1e-20)       # |grad cos(theta)| per px
    ist, ign = 1.0 / st, 1.0 / gn
    sa, ca = par[11], par[12]                                  # sin, cos of the cone's half-angle
    dth = _atan2(sa * c - ca * st, ca * c + sa * st)           # half-angle minus the ray's angle
    return dth * st * ign, gn * ist, 0.5 * cu * ign, 0.5 * cv * ign, ex * ist, ey * ist


def _levels_pass(I, flags, L, nn, B, F, ab, sums):
    """The coverage pass of the mean levels (``par = (B, F)``, see :func:`coverage_pass`)."""
    for j in range(nn):
        y, x = L[4, j], L[5, j]
        a = (I[y, x] - B) / (F - B)
        if not math.isfinite(a):
            return 2
        ab[j] = 1.0 if flags[y, x] & 16 else min(max(a, -0.5), 1.5)
    _band_sums(L, nn, ab, sums)
    return 0


def _coverage_pass(I, flags, L, nf, nb, nn, mode, par, rays, tx0, ty0, w, fcap, bcap, shadow, ab, sums):
    """One geometric coverage pass (see :func:`coverage_pass`). Returns 0 (done), 3 (done, with a
    shadow), 1 (too few fit samples) or 2 (a coverage is not finite)."""
    qs = math.sqrt(par[9] * par[9] - 1.0) if mode == 1 else 0.0
    stf = max(1, nf // fcap) if fcap > 0 else 1
    stb = max(1, nb // bcap) if bcap > 0 else 1
    # samples of the ball's brightness next to the limb (pixel averages: 2-point rule in depth)
    At = np.empty((11, (nf + stf - 1) // stf))
    If = np.empty(At.shape[1])
    mf = np.int64(0)
    for j in range(0, nf, stf):
        y, x = L[0, j], L[1, j]
        d, k, _, _, c1, s1 = _geom(mode, par, rays, tx0, ty0, y, x)
        if not (d > w and d < w + 6.0):
            continue
        q_a, mu_a = _radial(mode, d - _SQ12, k, qs)
        q_b, mu_b = _radial(mode, d + _SQ12, k, qs)
        mu, q = 0.5 * (mu_a + mu_b), 0.5 * (q_a + q_b)
        P1, P2, P3, P4 = c1, s1, c1 * c1 - s1 * s1, 2.0 * c1 * s1
        At[0, mf] = 1.0
        At[1, mf], At[2, mf], At[3, mf], At[4, mf], At[5, mf] = mu, P1 * mu, P2 * mu, P3 * mu, P4 * mu
        At[6, mf], At[7, mf], At[8, mf], At[9, mf], At[10, mf] = q, P1 * q, P2 * q, P3 * q, P4 * q
        If[mf] = I[y, x]
        mf += 1
    # and of the background: B = d(phi) + e(phi) depth
    Bt = np.empty((10, (nb + stb - 1) // stb))
    Ib = np.empty(Bt.shape[1])
    mb = np.int64(0)
    for j in range(0, nb, stb):
        y, x = L[2, j], L[3, j]
        d, k, _, _, c1, s1 = _geom(mode, par, rays, tx0, ty0, y, x)
        if not (d < -w and d > -w - 3.0):
            continue
        P1, P2, P3, P4 = c1, s1, c1 * c1 - s1 * s1, 2.0 * c1 * s1
        Bt[0, mb], Bt[1, mb], Bt[2, mb], Bt[3, mb], Bt[4, mb] = 1.0, P1, P2, P3, P4
        Bt[5, mb], Bt[6, mb], Bt[7, mb], Bt[8, mb], Bt[9, mb] = d, P1 * d, P2 * d, P3 * d, P4 * d
        Ib[mb] = I[y, x]
        mb += 1
    if mf < 60 or mb < 30:
        return 1
    # F = a + L (no shadow); or a + max(0, L) when a shadow (Lambert's terminator) fits markedly better
    lit = np.ones(mf, np.bool_)
    G0 = np.empty((11, 11))
    b0 = np.empty(11)
    _gram(At, np.int64(11), mf, If, G0, b0)
    cf, _, rms = _lit_fit(At, If, mf, lit, G0, b0)
    clamp = False
    if shadow and rms > 1.0:
        a0, imax = _kth_smallest(If, mf, mf // 50)             # a shadow would sit at the ambient level
        thr = a0 + max(2.0, 0.05 * (imax - a0))
        nl = 0
        for i in range(mf):
            lit[i] = If[i] > thr
            if not lit[i]:
                nl += 1
        if 0.05 < nl / mf < 0.7:
            rms2 = np.inf
            c2 = cf
            for _ in range(4):
                c2, L2, rms2 = _lit_fit(At, If, mf, lit, G0, b0)
                nnew, same = 0, True
                for i in range(mf):
                    nw = L2[i] > 0
                    if nw:
                        nnew += 1
                    if nw != lit[i]:
                        same = False
                if nnew / mf < 0.3 or same:
                    break
                for i in range(mf):
                    lit[i] = L2[i] > 0
            if rms2 < 0.7 * rms:
                cf, clamp = c2, True
    Ab = np.empty((10, 10))
    bb_ = np.empty(10)
    _gram(Bt, np.int64(10), mb, Ib, Ab, bb_)
    cb = _chol_solve(Ab, bb_)
    dk = np.empty(9)
    wk = np.empty(9)
    for j in range(nn):
        y, x = L[4, j], L[5, j]
        d, k, nx, ny, c1, s1 = _geom(mode, par, rays, tx0, ty0, y, x)
        P1, P2, P3, P4 = c1, s1, c1 * c1 - s1 * s1, 2.0 * c1 * s1
        fb = cf[1] + cf[2] * P1 + cf[3] * P2 + cf[4] * P3 + cf[5] * P4
        fc = cf[6] + cf[7] * P1 + cf[8] * P2 + cf[9] * P3 + cf[10] * P4
        if abs(d) < 0.5 * (abs(nx) + abs(ny)) and not clamp:   # crossed: closed form (camera mode: q to
            G = k if mode == 0 else qs * k                     # first order in depth, mu^2 to 1e-3 relative)
            cW, cD, cM = _covered_moments(d, nx, ny, G)
            F = cf[0] + (fb * cM + fc * (cW - G * cD)) / cW if cW > 1e-12 else cf[0] + fc
        elif abs(d) < 0.5 * (abs(nx) + abs(ny)):               # crossed: quadrature
            nk = _covered(d, nx, ny, dk, wk)
            swk, sfk = 0.0, 0.0
            for i in range(nk):
                q, mu = _radial(mode, dk[i], k, qs)
                swk += wk[i]
                sfk += (cf[0] + _shade(fb * mu + fc * q, clamp)) * wk[i]
            F = sfk / swk if swk > 1e-12 else cf[0] + _shade(fc, clamp)   # (at the limb: mu = 0, q = 1)
        else:                                                  # inside or outside: pixel average
            d0 = max(d, 0.0)
            qa, mua = _radial(mode, max(d0 - _SQ12, 0.0), k, qs)
            qb, mub = _radial(mode, d0 + _SQ12, k, qs)
            F = cf[0] + 0.5 * (_shade(fb * mua + fc * qa, clamp) + _shade(fb * mub + fc * qb, clamp))
        B = (cb[0] + cb[1] * P1 + cb[2] * P2 + cb[3] * P3 + cb[4] * P4
             + d * (cb[5] + cb[6] * P1 + cb[7] * P2 + cb[8] * P3 + cb[9] * P4))
        a = (I[y, x] - B) / (F - B)
        if not math.isfinite(a):
            return 2
        ab[j] = 1.0 if flags[y, x] & 16 else min(max(a, -0.5), 1.5)
    _band_sums(L, nn, ab, sums)
    return 3 if clamp else 0


def _band_sums(L, nn, ab, sums):
    """Moment sums ``(m00, m10, m01, m20, m11, m02)`` of the band's coverage ``ab``."""
    s0, s1, s2, s3, s4, s5 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    for j in range(nn):
        a = ab[j]
        y, x = float(L[4, j]), float(L[5, j])
        ax = a * x
        s0 += a
        s1 += ax
        s2 += a * y
        s3 += ax * x
        s4 += ax * y
        s5 += a * y * y
    sums[0], sums[1], sums[2], sums[3], sums[4], sums[5] = s0, s1, s2, s3, s4, s5


# --------------------------------------------------------------------------------------------------
# contour route
def _px(a, y, x):
    """``a[y, x]`` with the border reflected as OpenCV's default (BORDER_REFLECT_101)."""
    h, w = a.shape
    if y < 0:
        y = -y
    elif y >= h:
        y = 2 * h - 2 - y
    if x < 0:
        x = -x
    elif x >= w:
        x = 2 * w - 2 - x
    return a[y, x]


def _sobel(a, y, x):
    """3x3 Sobel derivatives ``(d/dx, d/dy)`` of ``a`` at ``(y, x)`` (as ``cv2.Sobel``, ksize 3)."""
    h, w = a.shape
    if y > 0 and x > 0 and y < h - 1 and x < w - 1:
        gx = ((a[y - 1, x + 1] - a[y - 1, x - 1]) + 2.0 * (a[y, x + 1] - a[y, x - 1])
              + (a[y + 1, x + 1] - a[y + 1, x - 1]))
        gy = ((a[y + 1, x - 1] - a[y - 1, x - 1]) + 2.0 * (a[y + 1, x] - a[y - 1, x])
              + (a[y + 1, x + 1] - a[y - 1, x + 1]))
        return gx, gy
    gx = ((_px(a, y - 1, x + 1) - _px(a, y - 1, x - 1)) + 2.0 * (_px(a, y, x + 1) - _px(a, y, x - 1))
          + (_px(a, y + 1, x + 1) - _px(a, y + 1, x - 1)))
    gy = ((_px(a, y + 1, x - 1) - _px(a, y - 1, x - 1)) + 2.0 * (_px(a, y + 1, x) - _px(a, y - 1, x))
          + (_px(a, y + 1, x + 1) - _px(a, y - 1, x + 1)))
    return gx, gy


def _run_point(alpha, total, sa, sb, ys, xs, ye, xe, start, end, r, transpose, out, n):
    """Appends the edge point of one run (see ``measure._runs_edge``) to ``out``; returns the count."""
    if abs(sa) >= abs(sb) * (1.0 - 1e-9) and end > start:     # (a tie, 45 degrees: both directions)
        a_first, a_last = alpha[ys, xs], alpha[ye, xe]
        left = sa > 0
        good = (a_first < 0.4 and a_last > 0.6) if left else (a_first > 0.6 and a_last < 0.4)
        if good:
            pos = end + 0.5 - total if left else start - 0.5 + total
            if transpose:
                out[n, 0], out[n, 1] = r, pos
            else:
                out[n, 0], out[n, 1] = pos, r
            n += 1
    return n


def _contour_list(alpha, L, nn):
    """Sub-pixel edge points of the band runs along rows, then along columns (``measure._runs_edge``),
    from the row-major band list."""
    w = alpha.shape[1]
    out = np.empty((nn + 1, 2))
    gx = np.empty(nn)
    gy = np.empty(nn)
    for j in range(nn):
        gx[j], gy[j] = _sobel(alpha, np.int64(L[4, j]), np.int64(L[5, j]))
    n = np.int64(0)
    rows, cols = np.arange(2) == 1                             # (non-literal flags: one specialisation)
    j = 0
    while j < nn:                                              # rows: consecutive x in the list
        y, x = np.int64(L[4, j]), np.int64(L[5, j])
        start = x
        total, sa, sb = 0.0, 0.0, 0.0
        while True:
            total += alpha[y, x]
            sa += gx[j]
            sb += gy[j]
            if j + 1 < nn and L[4, j + 1] == y and L[5, j + 1] == x + 1:
                j += 1
                x += 1
            else:
                break
        n = _run_point(alpha, total, sa, sb, y, start, y, x, start, x, y, rows, out, n)
        j += 1
    cnt = np.zeros(w + 1, np.int64)                            # columns: counting sort by x (stable)
    for j in range(nn):
        cnt[L[5, j] + 1] += 1
    for x in range(w):
        cnt[x + 1] += cnt[x]
    order = np.empty(nn, np.int64)
    for j in range(nn):
        x = L[5, j]
        order[cnt[x]] = j
        cnt[x] += 1
    j = 0
    while j < nn:
        i = order[j]
        y, x = np.int64(L[4, i]), np.int64(L[5, i])
        start = y
        total, sa, sb = 0.0, 0.0, 0.0
        while True:
            total += alpha[y, x]
            sa += gy[i]
            sb += gx[i]
            if j + 1 < nn and L[5, order[j + 1]] == x and L[4, order[j + 1]] == y + 1:
                j += 1
                i = order[j]
                y += 1
            else:
                break
        n = _run_point(alpha, total, sa, sb, start, x, y, x, start, y, x, cols, out, n)
        j += 1
    return out[:n]


def _lift(u, v, kind, p):
    """Exact unit rays of pixel points (``rays.lift_points``): ``kind`` 0, the unified model without
    distortion, ``p = (ax, ay, u0, v0, xi)`` (inverse of eqs 10, 20, derivations §3); 1, Kannala-Brandt,
    ``p = (px, py, u0, v0, k1, k2, k3, k4, theta_max)`` (Newton on ``theta_d(theta) = r``, derivations §12.1)."""
    n = len(u)
    out = np.empty((n, 3))
    prev, prev_rr = 0.0, 0.0
    for i in range(n):
        if kind == 0:
            mx, my = (u[i] - p[2]) / p[0], (v[i] - p[3]) / p[1]           # eq (20)
            xi = p[4]
            r2 = mx * mx + my * my
            wv = (xi + math.sqrt(1.0 + (1.0 - xi * xi) * r2)) / (r2 + 1.0)   # inverse of eq (10)
            out[i, 0], out[i, 1], out[i, 2] = wv * mx, wv * my, wv - xi
        else:
            x, y = (u[i] - p[2]) / p[0], (v[i] - p[3]) / p[1]
            rr = math.sqrt(x * x + y * y)
            k1, k2, k3, k4, tmax = p[4], p[5], p[6], p[7], p[8]
            th = min(rr, tmax) if i == 0 else min(prev * rr / prev_rr, tmax) if prev_rr > 0 else min(rr, tmax)
            for _ in range(30):
                t2 = th * th
                f = th * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - rr
                df = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
                step = f / df
                th -= step
                if abs(step) < 1e-15:
                    break
            th = min(max(th, 0.0), tmax)
            prev, prev_rr = th, rr                             # (the next point starts from this one)
            k = math.sin(th) / rr if rr > 0 else 0.0
            out[i, 0], out[i, 1], out[i, 2] = k * x, k * y, math.cos(th)
    return out


def _plane_s(ms):
    """``s`` from unit vectors on the contour: total-least-squares plane ``n^T ms = d`` (the scatter's
    eigenvector of the smallest eigenvalue: :func:`spherevs.linalg.sym3_min_eigvec`), ``s = n / sqrt(1 - d^2)``
    (derivations §12.2)."""
    n = ms.shape[0]
    c0, c1, c2 = 0.0, 0.0, 0.0
    for i in range(n):
        c0 += ms[i, 0]
        c1 += ms[i, 1]
        c2 += ms[i, 2]
    c0, c1, c2 = c0 / n, c1 / n, c2 / n
    A = np.zeros((3, 3))
    for i in range(n):
        a, b, c = ms[i, 0] - c0, ms[i, 1] - c1, ms[i, 2] - c2
        A[0, 0] += a * a
        A[0, 1] += a * b
        A[0, 2] += a * c
        A[1, 1] += b * b
        A[1, 2] += b * c
        A[2, 2] += c * c
    A[1, 0], A[2, 0], A[2, 1] = A[0, 1], A[0, 2], A[1, 2]
    n0, n1, n2 = sym3_min_eigvec(A, np.empty((3, 3)))
    nn_ = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    n0, n1, n2 = n0 / nn_, n1 / nn_, n2 / nn_
    d = n0 * c0 + n1 * c1 + n2 * c2
    if d < 0:
        n0, n1, n2, d = -n0, -n1, -n2, -d
    k = 1.0 / math.sqrt(1.0 - d * d)
    out = np.empty(3)
    out[0], out[1], out[2] = n0 * k, n1 * k, n2 * k
    return out


def _set_band(alpha, L, nn, ab):
    for j in range(nn):
        alpha[L[4, j], L[5, j]] = ab[j]


def _ellipse_dev(pts, epar):
    """``measure._ellipse_deviation``: largest distance (px, first order) of the points from the
    ellipse ``epar = (gu, gv, q11, q12, q22)``."""
    gu, gv, q11, q12, q22 = epar[0], epar[1], epar[2], epar[3], epar[4]
    dmax = 0.0
    for i in range(pts.shape[0]):
        px_, py_ = pts[i, 0] - gu, pts[i, 1] - gv
        qx, qy = q11 * px_ + q12 * py_, q12 * px_ + q22 * py_
        h = math.sqrt(max(px_ * qx + py_ * qy, 0.0))
        dmax = max(dmax, abs((1.0 - h) * h / max(math.hypot(qx, qy), 1e-30)))
    return dmax


def _contour_fit(flags, L, nn, ab, x0, y0, kind, p, epar):
    """The contour route in one call (``measure._contour_estimate`` of a ball that is not clipped): the
    coverage map ``alpha`` (1 on the interior flagged in ``flags``, ``ab`` on the band, 0 elsewhere),
    the sub-pixel edge points (image coordinates), their deviation from the ellipse ``epar`` (window
    coordinates; nan if ``epar[0]`` is nan), and, from 8 points, their rays (:func:`_lift`) and the
    plane fit's ``s`` (:func:`_plane_s`; nan otherwise)."""
    h, w = flags.shape
    alpha = np.empty((h, w))
    for y in range(h):
        for x in range(w):
            alpha[y, x] = 1.0 if flags[y, x] & 32 else 0.0
    _set_band(alpha, L, nn, ab)
    pts = _contour_list(alpha, L, nn)
    n = pts.shape[0]
    dev = np.nan if np.isnan(epar[0]) else _ellipse_dev(pts, epar)
    for i in range(n):
        pts[i, 0] += x0
        pts[i, 1] += y0
    s = np.empty(3)
    s[0], s[1], s[2] = np.nan, np.nan, np.nan
    if n < 8:
        return pts, s, dev, alpha
    ms = _lift(np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1]), kind, p)
    return pts, _plane_s(ms), dev, alpha


# --------------------------------------------------------------------------------------------------
# marks
def _ray(rays, y, x):
    Ht, Wt = rays.shape[1], rays.shape[2]
    y = min(max(y, 0), Ht - 1)
    x = min(max(x, 0), Wt - 1)
    return float(rays[0, y, x]), float(rays[1, y, x]), float(rays[2, y, x])


def _stamp(src, dst, hw):
    """``dst |= src`` dilated by the symmetric element of row half-widths ``hw`` (clipped)."""
    h, w = src.shape
    k = (len(hw) - 1) // 2
    for y in range(h):
        for x in range(w):
            if src[y, x]:
                for dy in range(-k, k + 1):
                    yy = y + dy
                    r = hw[dy + k]
                    if yy < 0 or yy >= h or r < 0:
                        continue
                    for xx in range(max(x - r, 0), min(x + r, w - 1) + 1):
                        dst[yy, xx] = 1


def _marks(I, holes, raw, rays, x0, y0, s, amin, min_contrast, min_mark_area, hw2, hw3):
    """Compiled ``measure._mark_candidates_np``: for each dark blob inside the region (``holes``, row
    runs of :func:`_zone`), its area and the directions of its centre as a surface disc and as a bead
    (see ``measure._mark_direction``)."""
    h, w = raw.shape
    n = holes.shape[0]
    ry = holes[:, 0]
    ra, rb = np.empty(n, np.int32), np.empty(n, np.int32)     # (contiguous, as _blobs' runs: one
    for i in range(n):                                         # signature of _link_runs)
        ra[i], rb[i] = holes[i, 1], holes[i, 2]
    par = np.empty(n, np.int64)
    prev0 = prev1 = cur0 = np.int64(0)
    for i in range(n):                                         # 8-connected components of the runs
        if i == 0 or ry[i] != ry[i - 1]:
            if i > 0 and ry[i] == ry[i - 1] + 1:
                prev0, prev1 = cur0, i
            else:
                prev0, prev1 = i, i
            cur0 = i
            j = prev0
        par[i] = i
        j = _link_runs(par, ra, rb, j, prev1, np.int64(ra[i]), np.int64(rb[i]), i)
    for i in range(n):
        par[i] = _find(par, i)
    s2 = s[0] * s[0] + s[1] * s[1] + s[2] * s[2]
    out = np.empty((n, 7))                                     # area, surface direction, bead direction
    for i in range(n):
        for j in range(7):
            out[i, j] = np.nan
    m = 0
    for i in range(n):
        if par[i] != i:
            continue                                           # one component per root
        bx0, by0, bx1, by1, area = w, h, -1, -1, 0
        for q in range(n):
            if par[q] == i:
                bx0, bx1 = min(bx0, ra[q]), max(bx1, rb[q])
                by0, by1 = min(by0, ry[q]), max(by1, ry[q])
                area += rb[q] - ra[q] + 1
        if area < amin:
            continue
        xa, ya = max(0, bx0 - 3), max(0, by0 - 3)
        xb, yb = min(w, bx1 + 4), min(h, by1 + 4)
        hh, ww = yb - ya, xb - xa
        blob = np.zeros((hh, ww), np.uint8)
        for q in range(n):
            if par[q] == i:
                for x in range(ra[q], rb[q] + 1):
                    blob[ry[q] - ya, x - xa] = 1
        near = np.zeros((hh, ww), np.uint8)
        _stamp(blob, near, hw2)
        far = np.zeros((hh, ww), np.uint8)
        _stamp(blob, far, hw3)
        vals = np.empty(hh * ww)
        nv = 0
        dark = np.inf
        for y in range(hh):
            for x in range(ww):
                if far[y, x] and not near[y, x] and raw[ya + y, xa + x]:
                    vals[nv] = I[ya + y, xa + x]
                    nv += 1
                if blob[y, x]:
                    dark = min(dark, float(I[ya + y, xa + x]))
        if nv == 0:
            continue
        srt = _sorted(vals[:nv])
        Fl = srt[nv // 2] if nv % 2 else 0.5 * (srt[nv // 2 - 1] + srt[nv // 2])   # the ring's median
        if Fl - dark < min_contrast:
            continue
        mass = 0.0
        for y in range(hh):
            for x in range(ww):
                if near[y, x]:
                    mass += max(Fl - float(I[ya + y, xa + x]), 0.0)
        if not mass > 0:
            continue
        if mass / (Fl - dark) < min_mark_area:
            continue
        # rays, weights (darkness times the pixel's solid angle), back-projection onto the sphere s
        cnt, nhit = 0, 0
        d0, d1, d2 = 0.0, 0.0, 0.0
        c0, c1, c2, cw = 0.0, 0.0, 0.0, 0.0
        for y in range(hh):
            for x in range(ww):
                if not near[y, x]:
                    continue
                wv = max(Fl - float(I[ya + y, xa + x]), 0.0)
                if not wv > 0:
                    continue
                Y, X = y0 + ya + y, x0 + xa + x
                r0, r1, r2 = _ray(rays, Y, X)
                a0, a1, a2 = _ray(rays, Y, X + 1)
                b0, b1, b2 = _ray(rays, Y, X - 1)
                u0, u1, u2 = 0.5 * (a0 - b0), 0.5 * (a1 - b1), 0.5 * (a2 - b2)
                a0, a1, a2 = _ray(rays, Y + 1, X)
                b0, b1, b2 = _ray(rays, Y - 1, X)
                v0, v1, v2 = 0.5 * (a0 - b0), 0.5 * (a1 - b1), 0.5 * (a2 - b2)
                x_, y_, z_ = u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0
                wt = wv * math.sqrt(x_ * x_ + y_ * y_ + z_ * z_)     # darkness times solid angle
                cnt += 1
                d0 += wt * r0
                d1 += wt * r1
                d2 += wt * r2
                bb = r0 * s[0] + r1 * s[1] + r2 * s[2]
                disc = bb * bb - (s2 - 1.0)
                if disc > 0 and bb > 0:                         # the ray meets the sphere s
                    nhit += 1
                    t = bb - math.sqrt(disc)
                    X0, X1, X2 = t * r0, t * r1, t * r2
                    cosi = abs((X0 - s[0]) * r0 + (X1 - s[1]) * r1 + (X2 - s[2]) * r2)
                    wsurf = wt * t * t / max(cosi, 0.05)
                    c0 += wsurf * X0
                    c1 += wsurf * X1
                    c2 += wsurf * X2
                    cw += wsurf
        nd = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if nhit >= max(3.0, 0.8 * cnt):
            nc = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2) / cw
            if nc > 0:
                out[m, 1], out[m, 2], out[m, 3] = c0 / cw / nc, c1 / cw / nc, c2 / cw / nc
        if np.isnan(out[m, 1]) and nd > 0:
            out[m, 1], out[m, 2], out[m, 3] = d0 / nd, d1 / nd, d2 / nd
        if np.isnan(out[m, 1]):
            continue
        if nd > 0:
            out[m, 4], out[m, 5], out[m, 6] = d0 / nd, d1 / nd, d2 / nd
        out[m, 0] = mass / (Fl - dark)
        m += 1
    return out[:m]


# --------------------------------------------------------------------------------------------------
_compiled = {}
#: the helpers, called only from compiled code: no CPython or C wrapper and no cache of their own (the
#: kernels' cached code holds them), as ``spherevs.fast.HELPER_OPTIONS``
_HELPERS = ("_kth_smallest", "_sift", "_sorted", "_median_sorted", "_otsu", "_find", "_link_runs", "_band_sums", "_mask_runs", "_intersect", "_subtract", "_erode",
            "_dilate", "_binop", "_radial", "_chol_solve", "_gram", "_lit_fit", "_sin_cos", "_atan2", "_run_point", "_ray",
            "_stamp", "_covered", "_covered_moments", "_shade", "_geom", "_px", "_sobel", "_ellipse_dev")
#: the helpers inlined at the Numba IR level (it multiplies their compile time by their call sites):
#: the per-pixel geometry of the coverage pass only; without it the region route is 3-5 % slower
_INLINE = ("_geom", "_radial")
#: helpers that are kernels too (called from Python as well, and from ``_limb_kernels``' compiled code)
_SHARED = ("_lift", "_plane_s", "_contour_list", "_set_band")


def _get():
    if not _compiled:
        kw = dict(nogil=True, error_model="numpy")               # x / 0 gives inf or nan, as NumPy
        from .. import jitcache, linalg

        def jit(f):                                             # (the brightness fits link linalg's Cholesky)
            return jitcache.track(numba.njit(cache=True, **kw)(f), linalg)
        inner = numba.njit(no_cpython_wrapper=True, no_cfunc_wrapper=True, **kw)
        g = globals()
        inl = numba.njit(inline="always", no_cpython_wrapper=True, no_cfunc_wrapper=True, **kw)
        for name in _HELPERS:
            g[name] = (numba.njit(fastmath={"reassoc", "contract"}, no_cpython_wrapper=True, no_cfunc_wrapper=True, **kw)
                       if name == "_gram" else inl if name in _INLINE else inner)(g[name])
        for name in _SHARED:
            g[name] = jit(g[name])
        for key, name in (("levels", "_region_levels"), ("shape", "_shape_dev"), ("clist", "_contour_list"), ("lift", "_lift"), ("plane", "_plane_s"),
                          ("setband", "_set_band"), ("marks", "_marks"), ("blobs", "_blobs"), ("zone", "_zone"),
                          ("pass", "_coverage_pass"), ("levpass", "_levels_pass"),
                          ("cfit", "_contour_fit")):
            _compiled[key] = g[name] if name in _SHARED else jit(g[name])   # (one dispatcher each)
    return _compiled


def _half_widths(k):
    """Row half-widths of the ``(2k+1)^2`` OpenCV ellipse structuring element (its rows are centred
    intervals)."""
    import cv2
    e = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))
    return (e.sum(1).astype(np.int64) - 1) // 2


_HW = {}
def region_levels(roi, thr, min_contrast):
    """Compiled levels and mask of ``measure._region``: ``(n_above, F0, B0, sB, mid, raw)`` (nan where
    the window cannot hold a ball)."""
    na, F0, B0, sB, mid, raw = _get()["levels"](roi, float(thr), float(min_contrast))
    return int(na), float(F0), float(B0), float(sB), float(mid), raw


def shape_deviation(pts, cx, cy, c, s, a, b):
    """Compiled mean and largest relative radial deviation of contour points from an ellipse."""
    return _get()["shape"](pts, float(cx), float(cy), float(c), float(s), float(a), float(b))


def blobs(s8):
    """Compiled Otsu threshold and connected components of a uint8 image: ``(t, stats)`` as
    ``cv2.threshold(..., THRESH_OTSU)`` and ``cv2.connectedComponentsWithStats(s8 > t, 8)``'s stats
    (see :func:`_blobs`)."""
    t, st = _get()["blobs"](s8)
    return int(t), st


def zone(I, filled, raw, ed, kb, kd, all_valid=False, interior=True, dmin=None):
    """Pixel sets of a region's window, compiled (``measure._zone`` and ``measure._lists_np``).

    Parameters
    ----------
    I : ndarray (h, w) float32
        Grey window.
    filled, raw : ndarray (h, w) uint8
        The region (marks filled) and its pixels above the threshold (0/1).
    ed : ndarray (h, w) float32
        Distance of each pixel to the nearest invalid pixel (the window of
        :attr:`spherevs.imaging.rays.CameraTables.edge_distance`).
    kb, kd : int
        Radii of the disc elements of the band's inner and outer sides (the interior is the region
        eroded by the first, the band's outer side the region dilated by the second; the zone
        extends ``4 + kb - kd`` px further out).
    all_valid : bool
        Every pixel of the camera sees the scene (``ed`` is the distance to the image border).
    interior : bool
        Mark the interior in ``flags`` (for the coverage map of the contour route).
    dmin : float or None
        The smallest ``ed`` over the window, when known: if it exceeds the clipping margin the band
        cannot be clipped, the scan of ``ed`` is skipped and this is the returned ``dmin``.

    Returns
    -------
    flags : ndarray (h, w) uint8
    lists : tuple
        See the module doc.
    level : float
        Mean grey level of the core pixels of the zone inside the interior (nan if none).
    ME : ndarray (6,)
        Moment sums ``(m00, m10, m01, m20, m11, m02)`` of the interior (window coordinates).
    dmin : float
        Smallest ``ed`` over the dilated region (the band's outer side).
    holes : ndarray (n, 3) int32
        Row runs ``(y, x_start, x_end)`` of the marks' candidates (:func:`marks`).
    """
    for k in (kb, kd):
        if k not in _HW:
            _HW[k] = _half_widths(k)
    r4 = 4 + kb - kd
    r = (np.ones(3, np.int64), np.full(7, 3, np.int64), np.full(2 * r4 + 1, r4, np.int64), np.full(15, 7, np.int64))
    if 1 not in _HW:
        _HW[1] = _half_widths(1)
    flags, L, nf, nb, nn, level, ME, dm, holes = _get()["zone"](I, filled, raw, ed, bool(all_valid), dmin is None,
                                                                bool(interior), _HW[kb], _HW[kd], _HW[1], *r)
    return flags, (L, nf, nb, nn), float(level), ME, float(dm if dmin is None else dmin), holes


def marks(I, holes, raw, rays, x0, y0, s, amin, min_contrast, min_mark_area):
    """Compiled mark candidates (``measure._mark_candidates_np``): ``(n, 7)`` rows of the area
    (px^2) and the unit directions of the centre as a surface disc and as a bead (nan if none), in the
    raster order of the blobs' first pixels.

    Parameters
    ----------
    I : ndarray (h, w) float32
        Grey window of the ball region.
    holes : ndarray (n, 3) int32
        The candidates' row runs (the last output of :func:`zone`).
    raw : ndarray (h, w) uint8
        The region's pixels above the threshold.
    rays : ndarray (3, H, W) float32
        The camera's ray table.
    x0, y0 : int
        Window origin in the image.
    s : ndarray (3,)
        The ball's ``s``.
    amin, min_contrast, min_mark_area : float
        Smallest blob (px), darkness (grey levels) and mark area (px^2).
    """
    for k in (2, 3):
        if k not in _HW:
            _HW[k] = _half_widths(k)
    return _get()["marks"](I, holes, raw, rays, int(x0), int(y0), np.asarray(s, np.float64), float(amin),
                           float(min_contrast), float(min_mark_area), _HW[2], _HW[3])


def coverage_pass(I, flags, lists, mode, par, rays, tx0, ty0, w, caps, shadow, ab, sums):
    """Compiled coverage pass (``measure._pass_np``).

    Parameters
    ----------
    I : ndarray (h, w) float32
        Grey window.
    flags : ndarray (h, w) uint8
        See the module doc.
    lists : tuple
        See the module doc.
    mode : int
        :data:`MODE_IMAGE`, :data:`MODE_CAMERA` or :data:`MODE_LEVELS`.
    par : ndarray float64
        Geometry parameters of the mode.
    rays : ndarray (3, H, W) float32
        The camera's ray table (camera mode; any (3, 1, 1) array otherwise).
    tx0, ty0 : int
        Window origin in the image.
    w : float
        Half-width of the edge band, px.
    caps : tuple of 2 int
        About the largest numbers of brightness and background candidates (every k-th, row-major;
        0: all); those at the right depth are the samples.
    shadow : bool
        Test for a shadow next to the limb (Lambert's terminator).
    ab : ndarray (n_band,) float64
        Written: the coverage of each band pixel.
    sums : ndarray (6,) float64
        Written: the band's moment sums ``(m00, m10, m01, m20, m11, m02)`` (window coordinates).

    Returns
    -------
    int
        0 (done), 3 (done, a shadow was modelled), 1 (too few samples for the fits), 2 (a coverage
        is not finite).
    """
    L, nf, nb, nn = lists
    if mode == MODE_LEVELS:
        return _get()["levpass"](I, flags, L, nn, float(par[0]), float(par[1]), ab, sums)
    return _get()["pass"](I, flags, L, nf, nb, nn, mode, par, rays, tx0, ty0, w, int(caps[0]), int(caps[1]),
                          bool(shadow), ab, sums)


def contour_points(alpha, lists):
    """Sub-pixel edge points ``(n, 2)`` (window coordinates, u v) of the coverage map (compiled
    ``measure._contour_points``: rows first, then columns), from the band list."""
    L, _, _, nn = lists
    return _get()["clist"](alpha, L, nn)


def set_band(alpha, lists, ab):
    """``alpha[band] = ab`` (compiled)."""
    L, _, _, nn = lists
    _get()["setband"](alpha, L, nn, ab)


_NAN5 = np.full(5, np.nan)


def contour_fit(flags, lists, ab, x0, y0, lp, epar=None):
    """Compiled contour route of a ball that is not clipped (:func:`_contour_fit`): ``(pts (n, 2) image
    coordinates, s (3,) or nan, deviation from the ellipse epar or nan, coverage map)``;
    ``lp = lift_params(camera)``."""
    L, _, _, nn = lists
    pts, s, dev, alpha = _get()["cfit"](flags, L, nn, ab, float(x0), float(y0), lp[0], lp[1],
                                        _NAN5 if epar is None else np.asarray(epar, np.float64))
    return pts, s, float(dev), alpha


_LIFT_PARAMS = {}


def cached_lift_params(camera):
    """:func:`lift_params` of ``camera``, remembered for the last few camera objects (frozen dataclasses;
    the object is kept so that its id is not reused): the per-frame calls of measure and the limb fit."""
    hit = _LIFT_PARAMS.get(id(camera))
    if hit is not None and hit[0] is camera:
        return hit[1]
    lp = lift_params(camera)
    _LIFT_PARAMS[id(camera)] = (camera, lp)
    if len(_LIFT_PARAMS) > 8:
        _LIFT_PARAMS.pop(next(iter(_LIFT_PARAMS)))
    return lp


def lift_params(camera):
    """``(kind, p)`` of :func:`_lift` for a unified camera without distortion or a fisheye, else None."""
    from ..cameras import FisheyeCamera, UnifiedCamera
    if isinstance(camera, FisheyeCamera):
        return 1, np.array([camera.px, camera.py, camera.u0, camera.v0, camera.k1, camera.k2, camera.k3, camera.k4,
                            camera.theta_max], float)
    if isinstance(camera, UnifiedCamera) and not camera.distorted:
        return 0, np.array([camera.ax, camera.ay, camera.u0, camera.v0, camera.xi], float)
    return None


def lift(camera, pts):
    """Compiled ``rays.lift_points`` for unified cameras without distortion and fisheyes, or None
    for other cameras. ``(n, 2) -> (n, 3)``."""
    from ..cameras import FisheyeCamera, UnifiedCamera
    pts = np.asarray(pts, np.float64)
    if isinstance(camera, FisheyeCamera):
        p = np.array([camera.px, camera.py, camera.u0, camera.v0, camera.k1, camera.k2, camera.k3, camera.k4,
                      camera.theta_max], float)
        kind = 1
    elif isinstance(camera, UnifiedCamera) and not camera.distorted:
        p = np.array([camera.ax, camera.ay, camera.u0, camera.v0, camera.xi], float)
        kind = 0
    else:
        return None
    return _get()["lift"](np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1]), kind, p)


def plane_s(ms):
    """Compiled ``features.s_from_directions`` of one contour ``(n, 3) -> (3,)``."""
    return _get()["plane"](np.ascontiguousarray(ms, np.float64))
