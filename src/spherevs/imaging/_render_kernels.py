"""Optional compiled kernels (numba, extra ``spherevs[fast]``) of the ball renderer.

:func:`spherevs.imaging.render.render` draws each ball (the target, its marks and beads, the distractors)
with these kernels when numba is installed, and with its NumPy code otherwise. The kernels compute
the same quantities by the same formulas, pixel by pixel and in float64 (the NumPy path casts the
whole box of rays in float32), so the two images differ by float rounding only: about 1e-2 grey
level before quantisation (up to 0.2 on a pixel at the inner limit of the silhouette band, which
float32 rounding puts on the other side), a grey level on a few pixels of the 8-bit image.

* ``ball_pass`` (:func:`_py_ball_pass` compiled) casts the ray of every pixel of the ball's box
  (the float32 table), finds the edge pixels (the silhouette band, the bead bands, label changes
  in the 3 x 3 neighbourhood) and writes the colour of the others into the image;
* ``ball_edges`` (:func:`_py_ball_edges` compiled) shades the edge pixels: silhouette pixels by the
  exact cone coverage and a quadrature in depth (``render._silhouette_pixels``), mark borders and
  beads by supersampling with exactly lifted rays (lifted here for the unified cameras without
  distortion and the fisheye, passed in otherwise), and blends them over what is already drawn.

Compilation is lazy (on the first render, a few seconds; then cached on disk). Set :data:`ENABLED`
to ``False`` (or the environment variable ``SPHEREVS_RENDER_KERNELS=0`` before the import) to force
the NumPy path.
"""
from __future__ import annotations

import math
import os

import numpy as np

__all__ = ["ENABLED", "available", "kernels", "GEO", "DISC_COLS", "BEAD_COLS"]

#: use the compiled kernels when numba is installed (False: always the NumPy path)
ENABLED = os.environ.get("SPHEREVS_RENDER_KERNELS", "1").strip() not in ("0", "false", "no", "off")

#: indices into the ``geo`` vector of one ball
GEO = {"ox": 0, "oy": 1, "oz": 2, "oo_r2": 3, "inv_r": 4, "at_camera": 5, "lx": 6, "ly": 7, "lz": 8, "ol": 9,
       "ambient": 10, "inv_dist": 11, "ca": 12, "sa": 13, "limb": 14}
#: columns of a disc row: axis M (3), O . M, R^2 cos(rho / R)
DISC_COLS = 5
#: columns of a bead row: centre P (3), |P|^2 - r^2, 1 / r, P . light, P / |P| (3), cos and sin of its cone
BEAD_COLS = 11

_STATE = {}


def available():
    """True when the compiled kernels are enabled and numba can be imported."""
    return ENABLED and kernels() is not None


def kernels():
    """``(ball_pass, ball_edges)`` compiled (on the first call), or None without numba."""
    if "k" not in _STATE:
        try:
            import numba
        except ImportError:                                       # pragma: no cover - depends on the install
            _STATE["k"] = None
        else:
            from .. import jitcache
            jitcache.listen()
            jit = numba.njit(cache=True, nogil=True, error_model="numpy")
            # the helpers are called from compiled code only: no CPython or C wrapper, no cache of their
            # own (the kernels' cached code holds them), as spherevs.fast.HELPER_OPTIONS; but _lift1,
            # which the tests call from Python too
            inner = numba.njit(nogil=True, error_model="numpy", no_cpython_wrapper=True, no_cfunc_wrapper=True)
            g = globals()
            for name in ("_shade1", "_lift1", "_theta_d", "_dtheta_d", "_silhouette1"):
                g[name] = (jit if name == "_lift1" else inner)(g["_py" + name])
            _STATE["k"] = (jit(_py_ball_pass), jit(_py_ball_edges))
    return _STATE["k"]


# ------------------------------------------------------------------------------------------------
# scalar helpers (plain Python here; compiled by kernels())
def _py_shade1(d0, d1, d2, geo, discs, beads):
    """One ray ``d`` on one ball (``render._shade``): ``(label, shade, d . O)``."""
    b = geo[0] * d0 + geo[1] * d1 + geo[2] * d2
    disc = b * b - geo[3]
    hit = disc >= 0.0 and b > 0.0
    sq = math.sqrt(disc) if disc > 0.0 else 0.0
    t = b - sq
    at_camera = geo[5] != 0.0
    if at_camera:
        ndotl = sq * geo[4]
    else:
        dl = geo[6] * d0 + geo[7] * d1 + geo[8] * d2
        ndotl = (t * dl - geo[9]) * geo[4]
    label = 1 if hit else 0
    for i in range(discs.shape[0]):
        if hit and (t * (discs[i, 0] * d0 + discs[i, 1] * d1 + discs[i, 2] * d2) - discs[i, 3]) >= discs[i, 4]:
            label = 2 + i
    k0 = 2 + discs.shape[0]
    for j in range(beads.shape[0]):
        b3 = beads[j, 0] * d0 + beads[j, 1] * d1 + beads[j, 2] * d2
        disc3 = b3 * b3 - beads[j, 3]
        sq3 = math.sqrt(disc3) if disc3 > 0.0 else 0.0
        t3 = b3 - sq3
        if disc3 >= 0.0 and b3 > 0.0 and ((not hit) or t3 < t):   # the bead hides the ball
            label = k0 + j
            if at_camera:
                ndotl = sq3 * beads[j, 4]
            else:
                ndotl = (t3 * (geo[6] * d0 + geo[7] * d1 + geo[8] * d2) - beads[j, 5]) * beads[j, 4]
    amb = geo[10]
    return label, amb + (1.0 - amb) * max(ndotl, 0.0), b


def _py_theta_d(t, cam):
    t2 = t * t
    return t * (1 + t2 * (cam[6] + t2 * (cam[7] + t2 * (cam[8] + t2 * cam[9]))))


def _py_dtheta_d(t, cam):
    t2 = t * t
    return 1 + t2 * (3 * cam[6] + t2 * (5 * cam[7] + t2 * (7 * cam[8] + t2 * 9 * cam[9])))


def _py_lift1(u, v, cam, tu):
    """Exact unit ray of the pixel point ``(u, v)`` (``rays.lift_uv``); ``cam`` from ``render._extras``
    (model 0: unified without distortion, 1: fisheye, whose Newton iterations start from the table
    ``tu`` of ``theta`` on a uniform grid of ``theta_d``)."""
    if cam[0] == 1.0:
        x = (u - cam[1]) * (1.0 / cam[3])
        y = (v - cam[2]) * (1.0 / cam[4])
        rr = math.hypot(x, y)
        if rr >= cam[12]:
            theta = cam[10]                                        # beyond the field: clamped, as np.interp
        else:
            f = rr * cam[11]
            i = min(int(f), tu.shape[0] - 2)
            theta = tu[i] + (f - i) * (tu[i + 1] - tu[i])
        for _ in range(3):
            theta = theta - (_theta_d(theta, cam) - rr) / _dtheta_d(theta, cam)
        theta = min(max(theta, 0.0), cam[10])
        k = math.sin(theta) / rr if rr > 0 else 0.0
        return k * x, k * y, math.cos(theta)
    xi = cam[5]
    mx = (u - cam[1]) * (1.0 / cam[3])
    my = (v - cam[2]) * (1.0 / cam[4])
    rho2 = mx * mx + my * my
    if xi == 0.0:
        w = 1.0 / math.sqrt(1.0 + rho2)
    else:
        w = (xi + math.sqrt(1.0 + (1.0 - xi * xi) * rho2)) / (rho2 + 1.0)
    return w * mx, w * my, w - xi


# kernels() replaces these names by the compiled versions (the plain ones can be called for debugging)
_shade1, _lift1, _theta_d, _dtheta_d = _py_shade1, _py_lift1, _py_theta_d, _py_dtheta_d


# Gauss-Legendre, 4 nodes on [-1, 1] (rays.covered_depths)
_GX = np.polynomial.legendre.leggauss(4)[0]
_GW = np.polynomial.legendre.leggauss(4)[1]


def _py_silhouette1(rays64, ou, ov, x, y, exact, centre_shade, geo, discs, beads, lut, slices, gx, gw, colour, D,
                    g, T, nodes_t, nodes_w):
    """Covered fraction of the silhouette pixel ``(x, y)`` and the mean colour of its covered part
    (into ``colour``), as ``render._silhouette_pixels`` (``rays64[:, v - ov, u - ou]``: the exact ray of
    ``(u, v)``, ``render._rays64``; ``D`` (3, 9), ``g`` (9,), ``T`` (3, 6), ``nodes_t``, ``nodes_w``
    (12,): scratch space)."""
    for k in range(9):
        yy = y - 1 + k // 3 - ov                                 # the neighbour (x + du, y + dv)
        xx = x - 1 + k % 3 - ou
        D[0, k] = rays64[0, yy, xx]
        D[1, k] = rays64[1, yy, xx]
        D[2, k] = rays64[2, yy, xx]
        g[k] = (geo[0] * D[0, k] + geo[1] * D[1, k] + geo[2] * D[2, k]) * geo[11] - geo[12]
    g0 = g[4]
    gu = 0.5 * (g[5] - g[3])
    gv = 0.5 * (g[7] - g[1])
    guu = g[5] - 2 * g[4] + g[3]
    gvv = g[7] - 2 * g[4] + g[1]
    guv = 0.25 * (g[8] - g[6] - g[2] + g[0])
    gn = max(math.hypot(gu, gv), 1e-300)
    mx = gu / gn
    my = gv / gn
    cover = 1.0
    if exact:
        if abs(gu) > abs(gv):                                      # solve along the steeper axis
            ga, gb, gaa, gbb = gv, gu, gvv, guu
        else:
            ga, gb, gaa, gbb = gu, gv, guu, gvv
        gb_safe = 1e-300 if gb == 0 else gb
        total = 0.0
        for k in range(slices):
            xs = (k + 0.5) / slices - 0.5
            a2 = 0.5 * gbb
            b1 = gb + guv * xs
            c0 = g0 + ga * xs + 0.5 * gaa * xs * xs
            r = -c0 / gb_safe
            for _ in range(2):
                f = (a2 * r + b1) * r + c0
                fp = 2 * a2 * r + b1
                r = r - f / (1e-300 if fp == 0 else fp)
            if math.isnan(r):                                      # the slice is all in or all out
                total += 1.0 if c0 > 0 else 0.0
            elif b1 > 0:
                total += min(max(0.5 - r, 0.0), 1.0)
            else:
                total += min(max(r + 0.5, 0.0), 1.0)
        cover = total / slices
        gmm = guu * mx * mx + 2 * guv * mx * my + gvv * my * my
        se = -g0 / gn
        for _ in range(3):
            den = gn + gmm * se
            se = se - (g0 + gn * se + 0.5 * gmm * se * se) / (1e-300 if den == 0 else den)
        dc = -se
        # rays.covered_depths: the trapezoid of depths, split at its kinks, clipped, depth = x^2
        a = max(max(abs(mx), abs(my)), 1e-12)
        bm = min(abs(mx), abs(my))
        bb = max(bm, 1e-12)
        lo = (-(a + bm) / 2, -(a - bm) / 2, (a - bm) / 2)
        hi = (-(a - bm) / 2, (a - bm) / 2, (a + bm) / 2)
        for p in range(3):
            x0 = math.sqrt(max(dc + lo[p], 0.0))
            x1 = math.sqrt(max(dc + hi[p], 0.0))
            half = 0.5 * (x1 - x0)
            for q in range(4):
                xq = x0 + half * (gx[q] + 1)
                d = xq * xq
                tau = d - dc
                if p == 0:
                    dens = (tau + (a + bm) / 2) / (a * bb) if bm > 1e-9 else 0.0
                elif p == 1:
                    dens = 1.0 / a
                else:
                    dens = ((a + bm) / 2 - tau) / (a * bb) if bm > 1e-9 else 0.0
                nodes_t[4 * p + q] = d - dc
                nodes_w[4 * p + q] = max(dens, 0.0) * 2 * xq * half * gw[q]
        K = 12
    else:                                                          # just inside: 2-point rule along the normal
        nodes_t[0] = -1.0 / math.sqrt(12.0)
        nodes_t[1] = 1.0 / math.sqrt(12.0)
        nodes_w[0] = 0.5
        nodes_w[1] = 0.5
        K = 2
    # second-order Taylor model of the rays over the pixel; the mean colour over the nodes
    for i in range(3):
        T[i, 0] = D[i, 4]
        T[i, 1] = 0.5 * (D[i, 5] - D[i, 3])
        T[i, 2] = 0.5 * (D[i, 7] - D[i, 1])
        T[i, 3] = D[i, 5] - 2 * D[i, 4] + D[i, 3]
        T[i, 4] = D[i, 7] - 2 * D[i, 4] + D[i, 1]
        T[i, 5] = 0.25 * (D[i, 8] - D[i, 6] - D[i, 2] + D[i, 0])
    C = lut.shape[1]
    sw = 0.0
    for c in range(C):
        colour[c] = 0.0
    for k in range(K):
        su = nodes_t[k] * mx                                       # the node's offset from the centre, px
        sv = nodes_t[k] * my
        r0 = (T[0, 0] + T[0, 1] * su + T[0, 2] * sv + 0.5 * T[0, 3] * su * su + 0.5 * T[0, 4] * sv * sv
              + T[0, 5] * su * sv)
        r1 = (T[1, 0] + T[1, 1] * su + T[1, 2] * sv + 0.5 * T[1, 3] * su * su + 0.5 * T[1, 4] * sv * sv
              + T[1, 5] * su * sv)
        r2 = (T[2, 0] + T[2, 1] * su + T[2, 2] * sv + 0.5 * T[2, 3] * su * su + 0.5 * T[2, 4] * sv * sv
              + T[2, 5] * su * sv)
        nr = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        lab, sh, _ = _shade1(r0 / nr, r1 / nr, r2 / nr, geo, discs, beads)
        lab = max(lab, 1)                                          # inside the cone: the ball (or a mark)
        wk = nodes_w[k]
        sw += wk
        for c in range(C):
            colour[c] += lut[lab, c] * sh * wk
    if sw > 1e-9:
        for c in range(C):
            colour[c] /= max(sw, 1e-12)
    else:
        for c in range(C):
            colour[c] = lut[1, c] * centre_shade
    return cover


_silhouette1 = _py_silhouette1


# ------------------------------------------------------------------------------------------------
# kernels
def _py_ball_pass(img, rays32, valid, reach, x0, y0, x1, y1, geo, discs, beads, lut):
    """Cast the box ``[x0, x1) x [y0, y1)`` of the float32 ray table on one ball.

    Writes the colour of the pixels that are not edge pixels and hit the ball (or a mark) into
    ``img`` ``(H, W, C)`` float32, and returns the edge pixels: ``(n, ey, ex, flags, shade)`` (box
    coordinates; ``flags`` bit 1: on the silhouette, handled by the cone coverage; bit 2: the
    silhouette may cross the pixel; ``shade`` the shading at the centre).

    Edge pixels are those of the silhouette band and of the bead bands (as ``render._draw_ball``)
    and those with a label change in their 3 x 3 neighbourhood (mark borders; misses count as the
    ball). The pixels outside every band that hit something are written at once: when a label change
    later makes one of them an edge pixel, the edge shading covers it fully (the pixel's square is
    inside the cone of the ball or of a bead) and does not read what was there.
    """
    h = y1 - y0
    w = x1 - x0
    label = np.empty((h, w), np.uint8)
    shade = np.empty((h, w))
    band = np.zeros((h, w), np.uint8)
    ca, sa, limb = geo[12], geo[13], geo[14]
    nb = beads.shape[0]
    k0 = 2 + discs.shape[0]
    C = lut.shape[1]
    nband = 0
    bi = np.empty(h * w, np.int32)                                 # the band pixels, in row-major order
    bj = np.empty(h * w, np.int32)
    mi0, mi1, mj0, mj1 = h, -1, w, -1                              # the box of the mark and bead pixels
    for i in range(h):
        y = y0 + i
        for j in range(w):
            x = x0 + j
            d0 = np.float64(rays32[0, y, x])
            d1 = np.float64(rays32[1, y, x])
            d2 = np.float64(rays32[2, y, x])
            lab, sh, b = _shade1(d0, d1, d2, geo, discs, beads)
            ok = valid[y, x]
            f = 0
            if not ok:
                lab = 0
            else:
                delta = np.float64(reach[y, x]) * 1.05
                cos_t = b * geo[11]
                if cos_t >= ca - sa * delta - 0.5 * delta * delta:
                    if cos_t <= ca + sa * delta * limb:
                        f |= 1                                     # the silhouette band (box-filtered)
                    if cos_t <= ca + sa * delta:
                        f |= 2                                     # the silhouette may cross the pixel
                for q in range(nb):
                    cb = beads[q, 6] * d0 + beads[q, 7] * d1 + beads[q, 8] * d2
                    if cb >= beads[q, 9] - beads[q, 10] * delta - 0.5 * delta * delta and \
                            cb <= beads[q, 9] + beads[q, 10] * delta:
                        f |= 4                                     # a bead's silhouette
            if lab >= 2:
                mi0 = min(mi0, i)
                mi1 = max(mi1, i)
                mj0 = min(mj0, j)
                mj1 = max(mj1, j)
            label[i, j] = lab
            shade[i, j] = sh
            band[i, j] = f
            if f != 0:
                bi[nband] = i
                bj[nband] = j
                nband += 1
            elif lab > 0:
                for c in range(C):
                    img[y, x, c] = np.float32(lut[lab, c] * sh)
    # the region where labels may change: the marks' box and one pixel around it
    ri0, ri1 = max(mi0 - 1, 0), min(mi1 + 2, h)
    rj0, rj1 = max(mj0 - 1, 0), min(mj1 + 2, w)
    n = 0
    ey = np.empty(h * w, np.int32)
    ex = np.empty(h * w, np.int32)
    flags = np.empty(h * w, np.uint8)
    eshade = np.empty(h * w)
    for k in range(nband):                                         # band pixels outside the region
        i = bi[k]
        j = bj[k]
        if ri0 <= i < ri1 and rj0 <= j < rj1:
            continue
        f = band[i, j]
        ey[n] = i
        ex[n] = j
        flags[n] = (1 if (f & 1) != 0 else 0) | (2 if (f & 2) != 0 else 0)
        eshade[n] = shade[i, j]
        n += 1
    for i in range(ri0, ri1):                                      # the region: label changes, beads nearby
        for j in range(rj0, rj1):
            if not valid[y0 + i, x0 + j]:
                continue
            lo_ = 255
            hi_ = 0
            near_bead = False
            for a in range(max(i - 1, 0), min(i + 2, h)):
                for c in range(max(j - 1, 0), min(j + 2, w)):
                    la = label[a, c]
                    if la >= k0:
                        near_bead = True
                    la = max(la, 1)                                 # misses as the ball: mark borders only
                    lo_ = min(lo_, la)
                    hi_ = max(hi_, la)
            f = band[i, j]
            if (f & 5) != 0 or lo_ != hi_:
                ey[n] = i
                ex[n] = j
                sil = (f & 1) != 0 and not (nb > 0 and near_bead)
                flags[n] = (1 if sil else 0) | (2 if (f & 2) != 0 else 0)
                eshade[n] = shade[i, j]
                n += 1
    return n, ey[:n], ex[:n], flags[:n], eshade[:n]


def _py_ball_edges(img, x0, y0, ey, ex, flags, eshade, rays64, ou, ov, geo, discs, beads, lut, cam, tu, offsets,
                   gen_rays, slices):
    """Shade the edge pixels found by :func:`_py_ball_pass` and blend them over ``img``.

    ``rays64[:, v - ov, u - ou]`` is the exact float64 ray of the pixel ``(u, v)`` (``render._rays64``,
    for the edge pixels and their neighbours). ``gen_rays`` ``(3, m S)``: the exact rays of the
    supersampled pixels (those without flag bit 1, in order), for cameras that :func:`_lift1` does not
    lift (``cam[0] == 2``); empty otherwise.
    """
    C = lut.shape[1]
    S = offsets.shape[0]
    colour = np.empty(C)
    gx = _GX
    gw = _GW
    D = np.empty((3, 9))
    gs = np.empty(9)
    T = np.empty((3, 6))
    nodes_t = np.empty(12)
    nodes_w = np.empty(12)
    g = 0
    for k in range(ey.shape[0]):
        y = y0 + ey[k]
        x = x0 + ex[k]
        if (flags[k] & 1) != 0:
            cover = _silhouette1(rays64, ou, ov, x, y, (flags[k] & 2) != 0, eshade[k], geo, discs, beads, lut,
                                 slices, gx, gw, colour, D, gs, T, nodes_t, nodes_w)
        else:                                                      # mark borders, beads: supersampling
            nhit = 0
            for c in range(C):
                colour[c] = 0.0
            for s in range(S):
                if cam[0] == 2.0:
                    r0 = gen_rays[0, g * S + s]
                    r1 = gen_rays[1, g * S + s]
                    r2 = gen_rays[2, g * S + s]
                else:
                    r0, r1, r2 = _lift1(x + offsets[s, 0], y + offsets[s, 1], cam, tu)
                lab, sh, _ = _shade1(r0, r1, r2, geo, discs, beads)
                if lab > 0:
                    nhit += 1
                    for c in range(C):
                        colour[c] += lut[lab, c] * sh
            g += 1
            cover = nhit / S
            for c in range(C):
                colour[c] = colour[c] / nhit if nhit > 0 else lut[1, c] * eshade[k]
        for c in range(C):
            img[y, x, c] = np.float32(cover * colour[c] + (1 - cover) * np.float64(img[y, x, c]))
