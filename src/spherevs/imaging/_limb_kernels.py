"""Optional compiled kernels (numba) of the limb fit near a known limb (:func:`spherevs.imaging.limb.fit_limb`
with ``hypotheses=0`` and :func:`spherevs.imaging.limb.fit_near_limb`: the check of a region result and
the tracking mode).

:func:`_fit_near` does in one call what the NumPy path of ``fit_limb`` does in about fifty: the
bilinear profiles along the search segments, the edge candidates, the narrowing passes of Huber
IRLS plane fits on the unit sphere, the blurred-profile model of each inlier edge and the summary
(fraction of the limb used, span, grouping of the misses, concentric edges outside). :func:`near`
adds what was Python around it: the pixel scale at the seed's limb, the search segments (the
camera's projection compiled for the unified model without distortion and the fisheye), the
tracking mode's short refit around the first fit and the clipping test of the result; with
:func:`limb_box` (the window of the grey image the samples need, converted alone), a tracking frame
is two compiled calls. Same numbers as the NumPy path (``tests/test_limb_track.py`` and
``tests/test_detection_scenes.py`` compare them), one specialisation per function (counters typed
``int64``, never a literal 0, which would make numba compile a helper twice; no array expressions,
which cost seconds of compile time each), compiled on first use and cached on disk. The cameras
that these kernels do not cover take the NumPy path.

Where the time goes (640 x 480, the bench's 100 px ball, one core): the check of a region result
about 0.1 ms (the profile model of 64 inlier edges about half of it: 25 offsets x 5 bases x 23
samples each), a tracking frame about 0.2 ms (an 8 px wide search without the model, then 3 px
with it), the Python around them some 20-40 us.
"""
from __future__ import annotations

import math

import numpy as np

from . import _measure_kernels as _MK

try:
    import numba
except ImportError:
    numba = None

__all__ = ["available", "near", "limb_box", "bilinear"]


def available():
    """Whether the compiled kernel can be used (numba installed and the measurement's kernels enabled)."""
    return numba is not None and _MK.ENABLED


def bilinear(win, X, Y):
    """Bilinear grey levels of the float32 window ``win`` at ``(X, Y)`` (window px, float32 arrays of any
    shape); nan where a sample is outside ``[0, w - 1] x [0, h - 1]`` (NumPy; :func:`_bil` compiled)."""
    h, w = win.shape
    x = X.astype(np.float64)
    y = Y.astype(np.float64)
    inside = (x >= 0) & (y >= 0) & (x <= w - 1) & (y <= h - 1)
    xi = np.clip(np.floor(x).astype(np.intp), 0, max(w - 2, 0))
    yi = np.clip(np.floor(y).astype(np.intp), 0, max(h - 2, 0))
    fx = x - xi
    fy = y - yi
    xj = np.minimum(xi + 1, w - 1)
    yj = np.minimum(yi + 1, h - 1)
    v = ((1 - fy) * ((1 - fx) * win[yi, xi] + fx * win[yi, xj]) + fy * ((1 - fx) * win[yj, xi] + fx * win[yj, xj]))
    return np.where(inside, v, np.nan)


def _bil(win, x, y):
    h, w = win.shape
    if not (x >= 0 and y >= 0 and x <= w - 1 and y <= h - 1):
        return np.nan
    xi = min(max(np.int64(math.floor(x)), 0), max(w - 2, 0))
    yi = min(max(np.int64(math.floor(y)), 0), max(h - 2, 0))
    fx = x - xi
    fy = y - yi
    xj = min(xi + 1, w - 1)
    yj = min(yi + 1, h - 1)
    return ((1 - fy) * ((1 - fx) * win[yi, xi] + fx * win[yi, xj]) + fy * ((1 - fx) * win[yj, xi] + fx * win[yj, xj]))


def _plane(X, w, idx, k):
    """Weighted total least squares plane ``n . x = d`` (d >= 0) of ``X[idx[:k]]`` (limb._plane_fit)."""
    c0 = c1 = c2 = sw = 0.0
    for j in range(k):
        i = idx[j]
        c0 += w[j] * X[i, 0]
        c1 += w[j] * X[i, 1]
        c2 += w[j] * X[i, 2]
        sw += w[j]
    c0, c1, c2 = c0 / sw, c1 / sw, c2 / sw
    M = np.zeros((3, 3))
    for j in range(k):
        i = idx[j]
        y0, y1, y2 = X[i, 0] - c0, X[i, 1] - c1, X[i, 2] - c2
        M[0, 0] += w[j] * y0 * y0
        M[0, 1] += w[j] * y0 * y1
        M[0, 2] += w[j] * y0 * y2
        M[1, 1] += w[j] * y1 * y1
        M[1, 2] += w[j] * y1 * y2
        M[2, 2] += w[j] * y2 * y2
    M[1, 0], M[2, 0], M[2, 1] = M[0, 1], M[0, 2], M[1, 2]
    n = _smallest_eigvec(M)
    d = n[0] * c0 + n[1] * c1 + n[2] * c2
    if d < 0:
        n = _scaled(n, -1.0)
        d = -d
    return n, d


def _smallest_eigvec(M):
    """Unit eigenvector of the smallest eigenvalue of a symmetric 3x3 ``M``: the eigenvalue in closed
    form (trigonometric solution of the characteristic cubic), the vector as the longest cross product
    of two rows of ``M - lambda I``, as ``numpy.linalg.eigh``'s first column,
    up to rounding and sign."""
    q = (M[0, 0] + M[1, 1] + M[2, 2]) / 3.0
    p1 = M[0, 1] ** 2 + M[0, 2] ** 2 + M[1, 2] ** 2
    p2 = (M[0, 0] - q) ** 2 + (M[1, 1] - q) ** 2 + (M[2, 2] - q) ** 2 + 2.0 * p1
    p = math.sqrt(p2 / 6.0)
    if p == 0.0:
        out = np.zeros(3)
        out[0] = 1.0
        return out
    B = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            B[i, j] = ((M[i, j] - q) if i == j else M[i, j]) / p
    r = 0.5 * (B[0, 0] * (B[1, 1] * B[2, 2] - B[1, 2] * B[2, 1]) - B[0, 1] * (B[1, 0] * B[2, 2] - B[1, 2] * B[2, 0])
               + B[0, 2] * (B[1, 0] * B[2, 1] - B[1, 1] * B[2, 0]))
    r = min(max(r, -1.0), 1.0)
    lam = q + 2.0 * p * math.cos(math.acos(r) / 3.0 + 2.0 * math.pi / 3.0)
    A = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            A[i, j] = (M[i, j] - lam) if i == j else M[i, j]
    best0 = best1 = best2 = 0.0
    bn = -1.0
    for t in range(3):
        a = 0 if t < 2 else 1
        b = 1 if t == 0 else 2
        c0 = A[a, 1] * A[b, 2] - A[a, 2] * A[b, 1]
        c1 = A[a, 2] * A[b, 0] - A[a, 0] * A[b, 2]
        c2 = A[a, 0] * A[b, 1] - A[a, 1] * A[b, 0]
        nc = c0 * c0 + c1 * c1 + c2 * c2
        if nc > bn:
            bn, best0, best1, best2 = nc, c0, c1, c2
    v = np.empty(3)
    k = 1.0 / math.sqrt(bn) if bn > 0 else 1.0
    v[0], v[1], v[2] = best0 * k, best1 * k, best2 * k
    return v


def _scaled(v, k):
    """``v * k`` for a 3-vector, as a loop (an array expression costs seconds of compile time)."""
    out = np.empty(3)
    for i in range(3):
        out[i] = v[i] * k
    return out


def _isort(a, n):
    """``a[:n]`` sorted in place (insertion sort: the arrays are short)."""
    for i in range(1, n):
        v = a[i]
        j = i - 1
        while j >= 0 and a[j] > v:
            a[j + 1] = a[j]
            j -= 1
        a[j + 1] = v


def _median(a, n):
    b = a[:n].copy()
    _isort(b, n)
    return b[n // 2] if n % 2 else 0.5 * (b[n // 2 - 1] + b[n // 2])


def _resid(X, i, n, ad, sc):
    """Angular residual (px) of ``X[i]`` from the circle of the plane ``(n, d)``, ``ad = acos(min(d, 1))``."""
    c = X[i, 0] * n[0] + X[i, 1] * n[1] + X[i, 2] * n[2]
    c = min(max(c, -1.0), 1.0)
    return (math.acos(c) - ad) / sc


def _irls(X, idx, k, sc_of, n_iter, huber, n, d):
    w = np.ones(k)
    for _ in range(n_iter):
        n, d = _plane(X, w, idx, k)
        ad = math.acos(min(d, 1.0))
        for j in range(k):
            a = abs(_resid(X, idx[j], n, ad, sc_of[idx[j]]))
            w[j] = 1.0 if a <= huber else huber / max(a, 1e-12)
    return n, d


def _sse(pv, Q, nt, no, sse, acc):
    """Residual of the least-squares profile fit at each offset, ``|p|^2 - |Q_o^T p|^2`` (``Q`` (K, o * 5):
    the orthonormal bases side by side), the projections accumulated row by row (contiguous: the loop
    vectorises, each sum in the order of the plain dot product)."""
    pp = 0.0
    for q in range(nt):
        pp += pv[q] * pv[q]
    nc = no * 5
    for c in range(nc):
        acc[c] = 0.0
    for q in range(nt):
        pq = pv[q]
        for c in range(nc):
            acc[c] += pq * Q[q, c]
    for o in range(no):
        s2 = 0.0
        for b in range(5):
            a = acc[o * 5 + b]
            s2 += a * a
        sse[o] = pp - s2





def _fit_near(win, wx0, wy0, valid, P0, P1, gi, n_rays, os0, d0, rad, ti, to, step, min_step, per_ray,
              inlier_px, huber_px, passes, sign, model, psf_var, kernel_var, Q, tt, off, kind, lp):
    """The fit from the segments ``P0 -> P1`` (``limb.fit_limb`` with ``hypotheses=0``). Returns ``(status,
    n (3), d, visible, stats (8,), points (k, 2))``:
    status 0 fit, 1 too few candidates, 2 too few points near the limb, 3 bad plane."""
    H, W = valid.shape
    m = P0.shape[0]
    L = np.empty(m)
    lmax = 0.0
    for i in range(m):
        L[i] = math.hypot(P1[i, 0] - P0[i, 0], P1[i, 1] - P0[i, 1])
        lmax = max(lmax, L[i])
    K = np.int64(min(400, max(8, math.ceil(lmax / step) + 1)))
    prof = np.empty(K)
    A = np.empty(K)
    Dv = np.empty(K)
    cap = m * K
    tc = np.empty(cap)
    stg = np.empty(cap)
    rr = np.empty(cap, np.int64)
    sg = np.empty(cap)
    nc = np.int64(0)                # (not a literal 0: numba would compile the helpers twice)
    seen = np.int64(0)
    ap = np.empty(K)
    for i in range(m):
        ux = (P1[i, 0] - P0[i, 0]) / max(L[i], 1e-12)
        uy = (P1[i, 1] - P0[i, 1]) / max(L[i], 1e-12)
        anyok = False
        for k in range(K):
            t = k * step
            xs = np.float32(P0[i, 0] + t * ux)
            ys = np.float32(P0[i, 1] + t * uy)
            iu = min(max(np.int64(np.rint(xs)), 0), W - 1)
            iv = min(max(np.int64(np.rint(ys)), 0), H - 1)
            ok = valid[iv, iu] and xs >= 0 and ys >= 0 and xs <= W - 1 and ys <= H - 1 and t <= L[i]
            if ok:
                anyok = True
                prof[k] = _bil(win, np.float64(xs - np.float32(wx0)), np.float64(ys - np.float32(wy0)))
            else:
                prof[k] = np.nan
        if anyok:
            seen += 1
        for k in range(K - 2):
            Dv[k] = (prof[k + 2] - prof[k]) * (0.5 / step)
            a = abs(Dv[k])
            A[k] = a if math.isfinite(a) else 0.0
        npk = np.int64(0)
        for k in range(1, K - 3):
            if A[k] >= A[k - 1] and A[k] > A[k + 1] and A[k] >= min_step:
                ap[npk] = A[k]
                npk += 1
        thr = 1e-300
        if per_ray > 0 and npk > per_ray:
            _isort(ap, npk)
            thr = max(ap[npk - per_ray], 1e-300)
        for k in range(1, K - 3):
            if A[k] >= A[k - 1] and A[k] > A[k + 1] and A[k] >= min_step and A[k] >= thr:
                s_ = 1.0 if Dv[k] > 0 else (-1.0 if Dv[k] < 0 else 0.0)
                if sign != 0 and s_ != sign:
                    continue
                a0, a1, a2 = A[k - 1], A[k], A[k + 1]
                den = a0 - 2 * a1 + a2
                o = 0.5 * (a0 - a2) / den if den < 0 else 0.0
                tc[nc] = (k + 1 + min(max(o, -0.5), 0.5)) * step
                stg[nc] = a1
                rr[nc] = i
                sg[nc] = s_
                nc += 1
    visible = seen / n_rays
    pts = np.zeros((0, 2))
    st = np.zeros(8)
    nn = os0.copy()
    if nc < 3:
        return 1, nn, d0, visible, st, pts
    # approximate directions along the arcs, px scale, pixel positions
    X = np.empty((nc, 3))
    scale = np.empty(nc)
    P = np.empty((nc, 2))
    for j in range(nc):
        i = rr[j]
        fr = min(max(tc[j] / max(L[i], 1e-12), 0.0), 1.0)
        th = ti + fr * (to - ti)
        g = gi[i]
        for c in range(3):
            X[j, c] = math.cos(th) * os0[c] + math.sin(th) * rad[g, c]
        scale[j] = (to - ti) / max(L[i], 1e-12)
        f2 = tc[j] / max(L[i], 1e-12)
        P[j, 0] = P0[i, 0] + f2 * (P1[i, 0] - P0[i, 0])
        P[j, 1] = P0[i, 1] + f2 * (P1[i, 1] - P0[i, 1])
    uu = np.empty(nc)                                    # near a known limb: every candidate lifted
    vv = np.empty(nc)
    for j in range(nc):
        uu[j], vv[j] = P[j, 0], P[j, 1]
    Xe = _MK._lift(uu, vv, kind, lp)
    d = d0
    res = np.empty(nc)
    best = np.empty(m, np.int64)
    bres = np.empty(m)
    idx = np.empty(m, np.int64)
    k = np.int64(0)
    for it in range(len(passes)):
        tol = passes[it]
        cnt = np.int64(0)
        for i in range(m):
            best[i] = -1
        ad = math.acos(min(d, 1.0))
        for j in range(nc):
            res[j] = _resid(X, j, nn, ad, scale[j])
            if abs(res[j]) < tol:
                cnt += 1
                i = rr[j]
                if best[i] < 0 or abs(res[j]) < bres[i]:
                    best[i] = j
                    bres[i] = abs(res[j])
        if cnt < 5:
            return 2, nn, d, visible, st, pts
        k = np.int64(0)
        for i in range(m):
            if best[i] >= 0:
                idx[k] = best[i]
                k += 1
        for j in range(k):
            c = idx[j]
            X[c, 0], X[c, 1], X[c, 2] = Xe[c, 0], Xe[c, 1], Xe[c, 2]
        nn, d = _irls(X, idx, k, scale, 2, huber_px, nn, d)
    # final inliers, plain fit
    inl = np.empty(k, np.int64)
    ni = np.int64(0)
    ad = math.acos(min(d, 1.0))
    for j in range(k):
        if abs(_resid(X, idx[j], nn, ad, scale[idx[j]])) < inlier_px:
            inl[ni] = idx[j]
            ni += 1
    if ni < 5 or not (0.0 < d < 1.0):
        return 3, nn, d, visible, st, pts
    nn, d = _plane(X, np.ones(ni), inl, ni)
    r = np.empty(ni)
    ad = math.acos(min(d, 1.0))
    for j in range(ni):
        r[j] = _resid(X, inl[j], nn, ad, scale[inl[j]])
    nr = ni
    if not (0.0 < d < 1.0):
        return 3, nn, d, visible, st, pts
    if model:
        nt = len(tt)
        no = len(off)
        e = np.empty(ni)
        pv = np.empty(nt)
        sse = np.empty(no)
        acc = np.empty(no * 5)
        ok = np.int64(0)
        for j in range(ni):
            c = inl[j]
            i = rr[c]
            ux = (P1[i, 0] - P0[i, 0]) / max(L[i], 1e-12)
            uy = (P1[i, 1] - P0[i, 1]) / max(L[i], 1e-12)
            full = True
            for q in range(nt):
                T = tc[c] + tt[q]
                Xq = np.float32(P0[i, 0] + T * ux)
                Yq = np.float32(P0[i, 1] + T * uy)
                iu = min(max(np.int64(np.rint(Xq)), 0), W - 1)
                iv = min(max(np.int64(np.rint(Yq)), 0), H - 1)
                v = _bil(win, np.float64(Xq - np.float32(wx0)), np.float64(Yq - np.float32(wy0)))
                if valid[iv, iu] and math.isfinite(v):
                    pv[q] = v
                else:
                    pv[q] = 0.0
                    full = False
            _sse(pv, Q, nt, no, sse, acc)
            bk = np.int64(0)
            for o in range(1, no):
                if sse[o] < sse[bk]:
                    bk = o
            kk = min(max(bk, 1), no - 2)
            s0, s1, s2_ = sse[kk - 1], sse[kk], sse[kk + 1]
            den = s0 - 2 * s1 + s2_
            dk = 0.5 * (s0 - s2_) / den if den > 0 else 0.0
            if bk == 0 or bk == no - 1 or not full:
                e[j] = np.nan
            else:
                e[j] = tc[c] + off[kk] + min(max(dk, -1.0), 1.0) * (off[1] - off[0])
                ok += 1
        if ok >= 5:
            sel = np.empty(ok, np.int64)
            uu = np.empty(ok)
            vv = np.empty(ok)
            q = np.int64(0)
            for j in range(ni):
                if math.isfinite(e[j]):
                    c = inl[j]
                    i = rr[c]
                    f2 = e[j] / max(L[i], 1e-12)
                    sel[q] = c
                    uu[q] = P0[i, 0] + f2 * (P1[i, 0] - P0[i, 0])
                    vv[q] = P0[i, 1] + f2 * (P1[i, 1] - P0[i, 1])
                    q += 1
            Xm = _MK._lift(uu, vv, kind, lp)
            seq = np.arange(ok)
            scm = np.empty(ok)
            for q in range(ok):
                scm[q] = scale[sel[q]]
            w = np.ones(ok)
            n2, d2 = nn, d
            rr2 = np.empty(ok)
            for _ in range(3):
                n2, d2 = _plane(Xm, w, seq, ok)
                ad2 = math.acos(min(d2, 1.0))
                for q in range(ok):
                    rr2[q] = _resid(Xm, q, n2, ad2, scm[q])
                    a = abs(rr2[q])
                    w[q] = 1.0 if a <= huber_px else huber_px / max(a, 1e-12)
            if 0.0 < d2 < 1.0:
                med = _median(scm, ok)
                a2 = math.acos(d2)
                rpx = math.sin(a2) / med if a2 < 0.5 * math.pi else np.inf
                a2 = a2 + (psf_var + kernel_var) / (2 * rpx) * med
                nn, d = n2, math.cos(a2)
                for q in range(ok):
                    P[sel[q], 0], P[sel[q], 1] = uu[q], vv[q]
                nr = np.int64(0)
                for q in range(ok):
                    if abs(rr2[q]) <= 3 * huber_px:
                        r[nr] = rr2[q]
                        nr += 1
                if nr == 0:
                    for q in range(ok):
                        r[q] = rr2[q]
                    nr = ok
    # summary (limb.fit_limb's)
    used = np.empty(ni)
    msc = np.empty(ni)
    mst = np.empty(ni)
    fall = np.int64(0)
    pts = np.empty((ni, 2))
    for j in range(ni):
        c = inl[j]
        used[j] = gi[rr[c]]
        msc[j] = scale[c]
        mst[j] = stg[c]
        if sg[c] < 0:
            fall += 1
        pts[j, 0], pts[j, 1] = P[c, 0], P[c, 1]
    contrast = _median(mst, ni)
    rpx = math.sin(math.acos(min(d, 1.0))) / _median(msc, ni)
    # concentric edges outside (limb._outer_support)
    lim = max(4.0, 0.3 * rpx)
    nb = np.int64(math.floor(lim * 2.0)) + 2
    hit = np.zeros((nb, n_rays), np.bool_)
    anyh = False
    ad = math.acos(min(d, 1.0))
    for j in range(nc):
        rs = _resid(X, j, nn, ad, scale[j])
        if rs > 1.0 and rs < lim and stg[j] >= 0.5 * contrast:
            hit[np.int64(math.floor(rs * 2.0)), gi[rr[j]]] = True
            anyh = True
    outer = 0.0
    if anyh:
        bestc = np.int64(0)
        for b in range(nb):
            c2 = np.int64(0)
            for i in range(n_rays):
                if hit[b, i] or (b > 0 and hit[b - 1, i]):
                    c2 += 1
            bestc = max(bestc, c2)
        outer = bestc / n_rays
    us = used.copy()
    _isort(us, ni)
    gmax = 0.0
    gsum = 0.0
    gaps = np.empty(ni)
    for j in range(ni):
        nxt = us[j + 1] if j + 1 < ni else us[0] + n_rays
        gaps[j] = nxt - us[j]
        gmax = max(gmax, nxt - us[j])
        gsum += gaps[j] - 1.0
    span = 2 * np.pi * (1.0 - (gmax - 1.0) / n_rays)
    grouped = 1.0
    if gsum > 0:
        gs = np.empty(ni)
        for j in range(ni):
            gs[j] = gaps[j] - 1.0
        _isort(gs, ni)
        top = gs[ni - 1] + (gs[ni - 2] if ni >= 2 else 0.0)
        grouped = top / gsum
    ss = 0.0
    for q in range(nr):
        ss += r[q] * r[q]
    st[0] = ni / n_rays
    st[1] = math.sqrt(ss / nr)
    st[2] = contrast
    st[3] = fall / ni
    st[4] = span
    st[5] = grouped
    st[6] = outer
    st[7] = rpx
    return 0, nn, d, visible, st, pts




def _project(x, y, z, kind, p):
    """Pixel of the direction ``(x, y, z)`` (``camera.project``): ``kind`` 0, the unified model without
    distortion (eqs 10, 20), 1, Kannala-Brandt (derivations §12.1); ``p`` as ``_measure_kernels._lift``'s."""
    if kind == 0:
        nr = math.sqrt(x * x + y * y + z * z)
        mx, my, mz = x / nr, y / nr, z / nr
        den = mz + p[4]
        return p[2] + p[0] * (mx / den), p[3] + p[1] * (my / den)
    rxy = math.hypot(x, y)
    th = math.atan2(rxy, z)
    t2 = th * th
    td = th * (1 + t2 * (p[4] + t2 * (p[5] + t2 * (p[6] + t2 * p[7]))))
    sc = td / rxy if rxy > 0 else 0.0
    return p[2] + p[0] * (sc * x), p[3] + p[1] * (sc * y)


def _visible(x, y, z, kind, p):
    """``camera.visible_directions`` of one direction."""
    if kind == 0:
        return z / math.sqrt(x * x + y * y + z * z) + p[4] > 0
    return math.atan2(math.hypot(x, y), z) < p[8]


def _frame(o):
    """``limb.orthonormal_frame``: ``(e1, e2)`` completing the unit vector ``o``."""
    e1 = np.empty(3)
    if abs(o[0]) < 0.9:
        e1[0], e1[1], e1[2] = 0.0, o[2], -o[1]
    else:
        e1[0], e1[1], e1[2] = -o[2], 0.0, o[0]
    k = math.sqrt(e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2])
    e1[0], e1[1], e1[2] = e1[0] / k, e1[1] / k, e1[2] / k
    e2 = np.empty(3)
    e2[0] = o[1] * e1[2] - o[2] * e1[1]
    e2[1] = o[2] * e1[0] - o[0] * e1[2]
    e2[2] = o[0] * e1[1] - o[1] * e1[0]
    return e1, e2


def _pxscale(s, kind, p):
    """``limb.px_scale``: cone angle (rad) per px at the limb of ``s``, and the limb radius (px)."""
    ns = math.sqrt(s[0] * s[0] + s[1] * s[1] + s[2] * s[2])
    o = _scaled(s, 1.0 / ns)
    e1, e2 = _frame(o)
    a = math.asin(1.0 / ns)
    cu, cv = _project(o[0], o[1], o[2], kind, p)
    d = 0.0
    rpx = 0.0
    for t in range(2):
        e = e1 if t == 0 else e2
        ca, sa = math.cos(a), math.sin(a)
        u1, v1 = _project(ca * o[0] + sa * e[0], ca * o[1] + sa * e[1], ca * o[2] + sa * e[2], kind, p)
        cb, sb = math.cos(a + 1e-3), math.sin(a + 1e-3)
        u2, v2 = _project(cb * o[0] + sb * e[0], cb * o[1] + sb * e[1], cb * o[2] + sb * e[2], kind, p)
        d += math.hypot(u2 - u1, v2 - v1)
        rpx += math.hypot(u1 - cu, v1 - cv)
    d *= 0.5
    rpx *= 0.5
    if not (math.isfinite(d) and d > 0):
        return np.nan, np.nan
    return 1e-3 / d, rpx if math.isfinite(rpx) else np.nan


def _segments(os0, d0, inner, outer, n_rays, kind, p):
    """``fit_limb``'s search segments: ``(P0, P1)`` of the usable ones (k, 2), their indices ``gi``,
    the radial unit vectors ``rad`` (n_rays, 3) and the cone angles ``ti, to``."""
    a0 = math.acos(d0)
    ti, to = max(1e-6, a0 - inner), min(math.pi - 1e-6, a0 + outer)
    e1, e2 = _frame(os0)
    rad = np.empty((n_rays, 3))
    P0 = np.empty((n_rays, 2))
    P1 = np.empty((n_rays, 2))
    gi = np.empty(n_rays, np.int64)
    ci, si, co, so = math.cos(ti), math.sin(ti), math.cos(to), math.sin(to)
    k = np.int64(0)
    for r in range(n_rays):
        az = r * (2 * np.pi / n_rays)
        c, s_ = math.cos(az), math.sin(az)
        for j in range(3):
            rad[r, j] = c * e1[j] + s_ * e2[j]
        x, y, z = ci * os0[0] + si * rad[r, 0], ci * os0[1] + si * rad[r, 1], ci * os0[2] + si * rad[r, 2]
        u0, v0 = _project(x, y, z, kind, p)
        vis = _visible(x, y, z, kind, p)
        u1, v1 = _project(co * os0[0] + so * rad[r, 0], co * os0[1] + so * rad[r, 1], co * os0[2] + so * rad[r, 2],
                          kind, p)
        if vis and math.isfinite(u0) and math.isfinite(v0) and math.isfinite(u1) and math.isfinite(v1):
            P0[k, 0], P0[k, 1], P1[k, 0], P1[k, 1] = u0, v0, u1, v1
            gi[k] = r
            k += 1
    return P0[:k].copy(), P1[:k].copy(), gi[:k].copy(), rad, ti, to


def _limb_box(s0, kind, p, width_px, margin, W, H):
    """Pixel window ``(x0, y0, x1, y1)`` holding the limb of ``s0`` widened by ``width_px`` outwards and
    ``margin`` px (the whole image when a point does not project)."""
    sc, _ = _pxscale(s0, kind, p)
    ns = math.sqrt(s0[0] * s0[0] + s0[1] * s0[1] + s0[2] * s0[2])
    o = _scaled(s0, 1.0 / ns)
    a = math.asin(1.0 / ns) + width_px * (sc if math.isfinite(sc) else np.nan)
    e1, e2 = _frame(o)
    lo0, lo1, hi0, hi1 = np.inf, np.inf, -np.inf, -np.inf
    ok = math.isfinite(a) and a < math.pi
    if ok:
        ca, sa = math.cos(a), math.sin(a)
        for r in range(32):
            az = r * (2 * np.pi / 32)
            c, s_ = math.cos(az), math.sin(az)
            x = ca * o[0] + sa * (c * e1[0] + s_ * e2[0])
            y = ca * o[1] + sa * (c * e1[1] + s_ * e2[1])
            z = ca * o[2] + sa * (c * e1[2] + s_ * e2[2])
            u, v = _project(x, y, z, kind, p)
            if not (_visible(x, y, z, kind, p) and math.isfinite(u) and math.isfinite(v)):
                ok = False
                break
            lo0, lo1, hi0, hi1 = min(lo0, u), min(lo1, v), max(hi0, u), max(hi1, v)
    if not ok:
        return 0, 0, W, H
    x0 = max(0, np.int64(math.floor(lo0 - margin)))
    y0 = max(0, np.int64(math.floor(lo1 - margin)))
    x1 = min(W, np.int64(math.ceil(hi0 + margin)) + 1)
    y1 = min(H, np.int64(math.ceil(hi1 + margin)) + 1)
    return x0, y0, max(x1, x0), max(y1, y0)


def _limb_clipped(s, pts, used, visible, kind, p, edist, clip_margin):
    """``measure._limb_result``'s clipping test: the fitted limb (its points when every segment has one,
    else 64 points of the circle of ``s``) off the image or within ``clip_margin`` of an invalid pixel."""
    if visible < 0.999:
        return True
    H, W = edist.shape
    if used >= 0.999:
        n = pts.shape[0]
        P = pts
    else:
        n = 64
        P = np.empty((n, 2))
        ns = math.sqrt(s[0] * s[0] + s[1] * s[1] + s[2] * s[2])
        o = _scaled(s, 1.0 / ns)
        d = math.sqrt(1.0 - 1.0 / (ns * ns))
        th = math.acos(d)
        e1, e2 = _frame(o)
        for k in range(n):
            t = k * (2 * np.pi / n)
            c, s_ = math.cos(t), math.sin(t)
            P[k, 0], P[k, 1] = _project(math.cos(th) * o[0] + math.sin(th) * (c * e1[0] + s_ * e2[0]),
                                        math.cos(th) * o[1] + math.sin(th) * (c * e1[1] + s_ * e2[1]),
                                        math.cos(th) * o[2] + math.sin(th) * (c * e1[2] + s_ * e2[2]), kind, p)
    for k in range(n):
        u, v = P[k, 0], P[k, 1]
        if not (math.isfinite(u) and math.isfinite(v)):
            return True
        if u < -0.5 or v < -0.5 or u > W - 0.5 or v > H - 0.5:
            return True
        iu = min(max(np.int64(np.rint(u)), 0), W - 1)
        iv = min(max(np.int64(np.rint(v)), 0), H - 1)
        if edist[iv, iu] <= clip_margin:
            return True
    return False


#: with a refit to follow, the first fit's profile model is skipped when the fit without it uses this
#: much of the limb with this small an rms (px): it only seeds the refit
_SEED_USED = 0.85
_SEED_RMS = 0.25


def _near(win, wx0, wy0, valid, edist, s0, n_rays, inner, outer, in_px, passes, model, refit_px, refit_passes, step,
          min_step, per_ray, inlier_px, huber_px, sign, psf_var, kernel_var, Q, tt, off, clip_margin, kind, lp):
    """See :func:`near`."""
    st = np.zeros(8)
    pts = np.zeros((0, 2))
    nn = np.zeros(3)
    sc, rpx0 = _pxscale(s0, kind, lp)
    if in_px and not math.isfinite(sc):
        return 4, nn, 0.0, 0.0, st, pts, rpx0, True
    ns = math.sqrt(s0[0] * s0[0] + s0[1] * s0[1] + s0[2] * s0[2])
    os0 = _scaled(s0, 1.0 / ns)
    d0 = math.sqrt(1.0 - 1.0 / (ns * ns))
    wi, wo = (inner * sc, outer * sc) if in_px else (inner, outer)
    P0, P1, gi, rad, ti, to = _segments(os0, d0, wi, wo, n_rays, kind, lp)
    if len(gi) < 6:
        return 4, nn, 0.0, 0.0, st, pts, rpx0, True
    status, nn, d, visible, st, pts = _fit_near(win, wx0, wy0, valid, P0, P1, gi, n_rays, os0, d0, rad, ti, to, step,
                                                min_step, per_ray, inlier_px, huber_px, passes, sign,
                                                model and refit_px <= 0, psf_var, kernel_var, Q, tt, off, kind, lp)
    if model and refit_px > 0 and not (status == 0 and st[0] >= _SEED_USED and st[1] <= _SEED_RMS):
        status, nn, d, visible, st, pts = _fit_near(win, wx0, wy0, valid, P0, P1, gi, n_rays, os0, d0, rad, ti, to,
                                                    step, min_step, per_ray, inlier_px, huber_px, passes, sign, model,
                                                    psf_var, kernel_var, Q, tt, off, kind, lp)
    if refit_px > 0 and status == 0:                     # again on short segments around the fit
        r2 = 1.0 - d * d
        s1 = _scaled(nn, 1.0 / math.sqrt(r2) if r2 > 0 else np.nan)
        if s1[0] * s1[0] + s1[1] * s1[1] + s1[2] * s1[2] > 1.0:
            sc1, _ = _pxscale(s1, kind, lp)
            if math.isfinite(sc1):
                ns1 = math.sqrt(s1[0] * s1[0] + s1[1] * s1[1] + s1[2] * s1[2])
                os1 = _scaled(s1, 1.0 / ns1)
                d1 = math.sqrt(1.0 - 1.0 / (ns1 * ns1))
                w1 = refit_px * sc1
                P0, P1, gi, rad, ti, to = _segments(os1, d1, w1, w1, n_rays, kind, lp)
                if len(gi) < 6:
                    return 4, nn, 0.0, 0.0, st, np.zeros((0, 2)), rpx0, True
                status, nn, d, visible, st, pts = _fit_near(win, wx0, wy0, valid, P0, P1, gi, n_rays, os1, d1, rad, ti,
                                                            to, step, min_step, per_ray, inlier_px, huber_px,
                                                            refit_passes, sign, refit_px > 0, psf_var, kernel_var, Q,
                                                            tt, off,
                                                            kind, lp)
    clipped = True
    if status == 0 and 0.0 < d < 1.0:
        clipped = _limb_clipped(_scaled(nn, 1.0 / math.sqrt(1.0 - d * d)), pts, st[0], visible, kind, lp, edist, clip_margin)
    return status, nn, d, visible, st, pts, rpx0, clipped


_compiled = {}
_HELPERS = ("_scaled", "_sse", "_bil", "_smallest_eigvec", "_isort", "_median", "_plane", "_resid", "_irls", "_project", "_visible",
            "_frame", "_pxscale", "_segments", "_limb_clipped", "_fit_near")


def _get():
    if not _compiled:
        _MK._get()                                       # (its _lift, compiled)
        kw = dict(cache=True, nogil=True, error_model="numpy")
        jit = numba.njit(**kw)
        g = globals()
        inner = numba.njit(no_cpython_wrapper=True, no_cfunc_wrapper=True, **kw)   # (called from compiled code
        for name in _HELPERS:                                                      # only: no wrapper to compile)
            g[name] = inner(g[name])
        from .. import jitcache
        _compiled["track"] = jitcache.track(jit(g["_near"]), _MK)   # (it links _measure_kernels' _lift)
        _compiled["box"] = jitcache.track(jit(g["_limb_box"]), _MK)
    return _compiled


def limb_box(s0, lp, width_px, margin, W, H):
    """Compiled window ``(x0, y0, x1, y1)`` around the limb of ``s0`` (see :func:`_limb_box`)."""
    return _get()["box"](np.asarray(s0, np.float64), int(lp[0]), lp[1], float(width_px), float(margin), int(W), int(H))


def near(win, wx0, wy0, valid, edist, s0, n_rays, inner, outer, in_px, passes, model, refit_px, refit_passes, step,
         min_step, per_ray, inlier_px, huber_px, sign, psf_var, kernel_var, Q, tt, off, clip_margin, lp):
    """The limb fit near ``s0`` in one call (:func:`spherevs.imaging.limb.fit_near_limb`, and ``fit_limb``
    with ``hypotheses=0``): the pixel scale, the search segments from ``inner`` inside to ``outer``
    outside the limb of ``s0`` (px when ``in_px``, else rad), the fit (:func:`_fit_near`) with
    ``passes``, optionally (``refit_px > 0``) again on segments ``refit_px`` wide around that fit
    (``refit_passes``, with the profile model), and the clipping test of the result (``edist``: the
    distance of each pixel to an invalid one). ``win``: the float32 grey window at ``(wx0, wy0)``
    covering every sample; ``lp = _measure_kernels.lift_params(camera)``. Returns ``(status, n, d,
    visible, stats (8,), points, limb radius px of s0, clipped)``; status 0 fit, 1 too few
    candidates, 2 too few points near the limb, 3 bad plane, 4 no usable segments."""
    return _get()["track"](win, int(wx0), int(wy0), valid, edist, np.asarray(s0, np.float64), int(n_rays),
                           float(inner), float(outer), bool(in_px), np.asarray(passes, np.float64), bool(model),
                           float(refit_px),
                           np.asarray(refit_passes, np.float64), float(step), float(min_step), int(per_ray),
                           float(inlier_px), float(huber_px), float(0 if sign is None else sign), float(psf_var),
                           float(kernel_var), Q, tt, off, float(clip_margin), int(lp[0]), lp[1])
