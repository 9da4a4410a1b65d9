"""numba kernels of the stereo stage (private: call them through the validated public modules).

Conventions: images are float32 (H, W) grey levels, NaN where a pixel is unknown (outside the
rectified field, masked). A window touching an unknown pixel or leaving the image has no value (NaN).
Each kernel has a plain numpy reference in tests/stereo/.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# ---------------------------------------------------------------- sliding window sums


@njit(cache=True)
def box_sum(img, h):
    """Sum over the (2h+1) x (2h+1) window centred on each pixel, by sliding sums.

    float64 (H, W); NaN where the window leaves the image or holds a NaN pixel.
    """
    H, W = img.shape
    out = np.full((H, W), np.nan)
    side = 2 * h + 1
    if side > H or side > W:
        return out
    col = np.zeros(W)  # vertical window sums of the current row
    bad = np.zeros(W, dtype=np.int32)  # NaN pixels inside them
    for y in range(side):
        for x in range(W):
            v = img[y, x]
            if math.isnan(v):
                bad[x] += 1
            else:
                col[x] += v
    for y in range(h, H - h):
        if y > h:
            for x in range(W):
                v_in = img[y + h, x]
                v_out = img[y - h - 1, x]
                if math.isnan(v_in):
                    bad[x] += 1
                else:
                    col[x] += v_in
                if math.isnan(v_out):
                    bad[x] -= 1
                else:
                    col[x] -= v_out
        s = 0.0
        nb = 0
        for x in range(side):
            s += col[x]
            nb += bad[x]
        if nb == 0:
            out[y, h] = s
        for x in range(h + 1, W - h):
            s += col[x + h] - col[x - h - 1]
            nb += bad[x + h] - bad[x - h - 1]
            if nb == 0:
                out[y, x] = s
    return out


@njit(cache=True)
def box_sum_rows(img, h, rows):
    """box_sum on the listed rows only: the correlator needs the sums on the feature rows alone.

    rows: int64 row indices (any order, repeats allowed). Listed rows hold box_sum's values (NaN
    where undefined); the other rows are left uninitialised and must not be read.
    """
    H, W = img.shape
    out = np.empty((H, W))
    side = 2 * h + 1
    for j in range(rows.shape[0]):
        y = rows[j]
        if 0 <= y < H:
            out[y, :] = np.nan
    if side > H or side > W:
        return out
    col = np.empty(W)
    bad = np.empty(W)
    done = np.zeros(H, dtype=np.bool_)
    for j in range(rows.shape[0]):
        y = rows[j]
        if y < h or y >= H - h or done[y]:
            continue
        done[y] = True
        for x in range(W):
            col[x] = 0.0
            bad[x] = 0.0
        for r in range(y - h, y + h + 1):
            row = img[r]
            for x in range(W):
                v = row[x]
                isn = v != v
                col[x] += 0.0 if isn else v
                bad[x] += 1.0 if isn else 0.0
        s = 0.0
        nb = 0.0
        for x in range(side):
            s += col[x]
            nb += bad[x]
        o = out[y]
        if nb == 0.0:
            o[h] = s
        for x in range(h + 1, W - h):
            s += col[x + h] - col[x - h - 1]
            nb += bad[x + h] - bad[x - h - 1]
            if nb == 0.0:
                o[x] = s
    return out


# ---------------------------------------------------------------- interest operator


@njit(cache=True)
def interest_raw(img, w, full):
    """Raw interest of each non-overlapping w x w window: (H // w, W // w) float64.

    Mean squared difference of adjacent pixels inside the window, horizontally (full=False) or the
    minimum over the horizontal, vertical and two diagonal directions (full=True). NaN when the
    window holds a NaN pixel.
    """
    H, W = img.shape
    ny = H // w
    nx = W // w
    out = np.full((ny, nx), np.nan)
    n_hv = w * (w - 1)
    n_dg = (w - 1) * (w - 1)
    for by in range(ny):
        y0 = by * w
        for bx in range(nx):
            x0 = bx * w
            sh = 0.0
            for y in range(y0, y0 + w):
                for x in range(x0, x0 + w - 1):
                    d = img[y, x + 1] - img[y, x]
                    sh += d * d
            if math.isnan(sh):
                continue
            if not full:
                out[by, bx] = sh / n_hv
                continue
            sv = 0.0
            sd1 = 0.0
            sd2 = 0.0
            for y in range(y0, y0 + w - 1):
                for x in range(x0, x0 + w):
                    d = img[y + 1, x] - img[y, x]
                    sv += d * d
                for x in range(x0, x0 + w - 1):
                    d1 = img[y + 1, x + 1] - img[y, x]
                    d2 = img[y + 1, x] - img[y, x + 1]
                    sd1 += d1 * d1
                    sd2 += d2 * d2
            v = sh / n_hv
            v = min(v, sv / n_hv)
            v = min(v, sd1 / n_dg)
            v = min(v, sd2 / n_dg)
            out[by, bx] = v
    return out


@njit(cache=True)
def highpass(raw):
    """Each window's raw interest minus the mean of its (up to 8) finite neighbours.

    NaN where the window is NaN or has no finite neighbour.
    """
    ny, nx = raw.shape
    out = np.full((ny, nx), np.nan)
    for i in range(ny):
        for j in range(nx):
            v = raw[i, j]
            if math.isnan(v):
                continue
            s = 0.0
            n = 0
            for di in range(-1, 2):
                for dj in range(-1, 2):
                    if di == 0 and dj == 0:
                        continue
                    ii = i + di
                    jj = j + dj
                    if 0 <= ii < ny and 0 <= jj < nx:
                        u = raw[ii, jj]
                        if not math.isnan(u):
                            s += u
                            n += 1
            if n > 0:
                out[i, j] = v - s / n
    return out


# ---------------------------------------------------------------- correlator


@njit(cache=True)
def match_curves(src, dst, sum_src, sum_dst, px, py, d_lo, n_d, sign, h, thr_sum, adjusted, out):
    """Match curve of each feature over disparities d_lo .. d_lo + n_d - 1.

    The feature's (2h+1)^2 window at (px[i], py[i]) in src is compared with the window at
    (px[i] + sign * d, py[i]) in dst. out[i, k] (float32) = measure / n for d = d_lo + k:
    adjusted: sum (a-b)^2 - (sum a - sum b)^2 / n; else sum (a-b)^2. NaN where not computed:
    window outside dst, unknown pixels, or window sums differing by more than thr_sum (when
    thr_sum > 0). Returns (computed, rejected by means, outside).
    """
    H, W = dst.shape
    n = float((2 * h + 1) * (2 * h + 1))
    computed = 0
    rejected = 0
    outside = 0
    for i in range(px.shape[0]):
        x = px[i]
        y = py[i]
        for k in range(n_d):
            out[i, k] = np.nan
        if y < h or y >= H - h or x < h or x >= src.shape[1] - h:
            outside += n_d
            continue
        sa = sum_src[y, x]
        if math.isnan(sa):
            continue
        for k in range(n_d):
            xb = x + sign * (d_lo + k)
            if xb < h or xb >= W - h:
                outside += 1
                continue
            sb = sum_dst[y, xb]
            if math.isnan(sb):
                continue
            if thr_sum > 0.0 and abs(sa - sb) > thr_sum:
                rejected += 1
                continue
            ssd = 0.0
            for dy in range(-h, h + 1):
                for dx in range(-h, h + 1):
                    diff = src[y + dy, x + dx] - dst[y + dy, xb + dx]
                    ssd += diff * diff
            if adjusted:
                ds = sa - sb
                ssd -= ds * ds / n
                if ssd < 0.0:
                    ssd = 0.0
            out[i, k] = ssd / n
            computed += 1
    return computed, rejected, outside


@njit(cache=True)
def match_volume_2d(
    src, dst, sum_src, sum_dst, px, py, d_lo, n_d, sign, h, max_dy, thr_sum, adjusted, out
):
    """The 2D correlator: out[i, k, j] = measure / n at disparity d_lo + k, vertical offset
    j - max_dy (the dst window sits max_dy rows lower for j = 2 max_dy). NaN where not computed.
    """
    H, W = dst.shape
    n = float((2 * h + 1) * (2 * h + 1))
    ndy = 2 * max_dy + 1
    for i in range(px.shape[0]):
        x = px[i]
        y = py[i]
        for k in range(n_d):
            for j in range(ndy):
                out[i, k, j] = np.nan
        if y < h or y >= src.shape[0] - h or x < h or x >= src.shape[1] - h:
            continue
        sa = sum_src[y, x]
        if math.isnan(sa):
            continue
        for k in range(n_d):
            xb = x + sign * (d_lo + k)
            if xb < h or xb >= W - h:
                continue
            for j in range(ndy):
                yb = y + j - max_dy
                if yb < h or yb >= H - h:
                    continue
                sb = sum_dst[yb, xb]
                if math.isnan(sb):
                    continue
                if thr_sum > 0.0 and abs(sa - sb) > thr_sum:
                    continue
                ssd = 0.0
                for dy in range(-h, h + 1):
                    for dx in range(-h, h + 1):
                        diff = src[y + dy, x + dx] - dst[yb + dy, xb + dx]
                        ssd += diff * diff
                if adjusted:
                    ds = sa - sb
                    ssd -= ds * ds / n
                    if ssd < 0.0:
                        ssd = 0.0
                out[i, k, j] = ssd / n


# ---------------------------------------------------------------- peaks and probabilities


@njit(cache=True, inline="always")
def _subpixel_d(c, kb, best, d_lo, subpixel):
    """The disparity of curve c's minimum at position kb, value `best` (parabolic sub-pixel when
    asked and both neighbours exist)."""
    D = c.shape[0]
    d = float(d_lo + kb)
    if subpixel and 0 < kb < D - 1:
        a = c[kb - 1]
        b = c[kb + 1]
        if not (math.isnan(a) or math.isnan(b)):
            den = a - 2.0 * best + b
            if den > 0.0:
                off = 0.5 * (a - b) / den
                if off > 0.5:
                    off = 0.5
                elif off < -0.5:
                    off = -0.5
                d += off
    return d


@njit(cache=True)
def extract_peaks(
    curves,
    d_lo,
    K,
    cscale,
    min_p,
    subpixel,
    out_d,
    out_w,
    out_m,
    out_npeaks,
    null_measure=-1.0,
    merge_px=0,
    rel_offset=-1.0,
    uniq_ratio=0.0,
    uniq_margin=0.5,
    max_best=0.0,
):
    """Peaks (local minima) of each match curve as up to K weighted hypotheses.

    p_rel = exp(-(m/n) / cscale) for every peak, normalised over all peaks of the curve; the K most
    probable with p >= min_p are kept, best first. out_d: disparity (parabolic sub-pixel when
    subpixel and both neighbours exist), out_w: normalised probability, out_m: m/n at the peak,
    out_npeaks: number of peaks found. Unused slots hold NaN (d, m) and 0 (w). Returns the number
    of hypotheses per curve.

    null_measure > 0 adds a "no true match among the peaks" term exp(-null_measure / cscale) to the
    normalisation, so a feature whose best match is poor keeps less than all of its probability.
    merge_px > 0 folds a peak lying within merge_px positions of a better peak into that peak
    (its p_rel is added to it): two minima a pixel or two apart are one distance hypothesis.
    rel_offset > 0 makes the scale relative to the curve's best match: p_rel = exp(-(m/n) / C)
    with C = cscale * (m_best/n + rel_offset) (cscale then dimensionless), the same C in the null
    term: a low-texture feature's small absolute gaps between peaks count as much as a textured
    feature's large ones.

    Feature selection (before any weighting): with m1 the curve's lowest value and m2 the lowest
    peak more than merge_px positions from m1's first position (inf when none), a curve with
    uniq_ratio > 0 and not m2 >= uniq_ratio * m1 + uniq_margin (not distinct), or with
    max_best > 0 and m1 > max_best (a poor best match), keeps no hypothesis and returns -1.
    """
    N, D = curves.shape
    kept = np.zeros(N, dtype=np.int32)
    pk = np.empty(D, dtype=np.int64)
    pv = np.empty(D)
    acc_k = np.empty(D, dtype=np.int64)
    acc_v = np.empty(D)
    acc_w = np.empty(D)
    order = np.empty(D, dtype=np.int64)
    for i in range(N):
        for s in range(K):
            out_d[i, s] = np.nan
            out_w[i, s] = 0.0
            out_m[i, s] = np.nan
        c = curves[i]
        npk = 0
        cmin = np.inf
        for k in range(D):
            v = c[k]
            if math.isnan(v):
                continue
            left_ok = k == 0 or math.isnan(c[k - 1]) or v < c[k - 1]
            right_ok = k == D - 1 or math.isnan(c[k + 1]) or v <= c[k + 1]
            if left_ok and right_ok:
                pk[npk] = k
                pv[npk] = v
                npk += 1
                if v < cmin:
                    cmin = v
        out_npeaks[i] = npk
        if npk == 0:
            continue
        if max_best > 0.0 and cmin > max_best:
            kept[i] = -1
            continue
        if uniq_ratio > 0.0:
            kb = -1
            for o in range(npk):
                if pv[o] == cmin:
                    kb = pk[o]
                    break
            m2 = np.inf
            for o in range(npk):
                if abs(pk[o] - kb) > merge_px and pv[o] < m2:
                    m2 = pv[o]
            if not (m2 >= uniq_ratio * cmin + uniq_margin):
                kept[i] = -1
                continue
        cs = cscale * (cmin + rel_offset) if rel_offset > 0.0 else cscale
        total = 0.0
        # stable insertion sort of the (few) peaks by measure (as a mergesort argsort, without
        # allocating per curve)
        for o in range(npk):
            order[o] = o
        for o in range(1, npk):
            q = order[o]
            vq = pv[q]
            j = o - 1
            while j >= 0 and pv[order[j]] > vq:
                order[j + 1] = order[j]
                j -= 1
            order[j + 1] = q
        nacc = 0
        for o in range(npk):
            p = order[o]
            z = (pv[p] - cmin) / cs
            pr = math.exp(-z) if z < 40.0 else 0.0  # exp(-40): beyond float32 resolution
            total += pr
            target = -1
            if merge_px > 0:
                dist = merge_px + 1
                for a in range(nacc):
                    dd = abs(acc_k[a] - pk[p])
                    if dd <= merge_px and dd < dist:
                        dist = dd
                        target = a
            if target >= 0:
                acc_w[target] += pr
            else:
                acc_k[nacc] = pk[p]
                acc_v[nacc] = pv[p]
                acc_w[nacc] = pr
                nacc += 1
        if null_measure > 0.0:
            z = (null_measure - cmin) / cs
            total += math.exp(-z) if z > -40.0 else math.exp(40.0)
        nsel = 0
        for a in range(min(K, nacc)):
            w = acc_w[a] / total
            if w < min_p:
                break
            bestv = acc_v[a]
            out_d[i, nsel] = _subpixel_d(c, acc_k[a], bestv, d_lo, subpixel)
            out_w[i, nsel] = w
            out_m[i, nsel] = bestv
            nsel += 1
        kept[i] = nsel
    return kept


@njit(cache=True)
def match_curves_shiftable(
    src, dst, sum_src, sum_dst, px, py, d_lo, n_d, sign, h, sx, sy, thr_sum, adjusted, out
):
    """As match_curves, but each position's measure is the best over the windows of side 2h+1
    that contain the feature pixel, offset by -sx .. sx columns and -sy .. sy rows (shiftable
    windows: a window need not straddle a depth edge). Pre-rejection uses the centred windows;
    windows holding a NaN pixel are skipped.
    """
    H, W = dst.shape
    ws = 2 * h + 1
    n = float(ws * ws)
    rx = h + sx
    ry = h + sy
    cols = 2 * rx + 1
    rows = 2 * ry + 1
    dif = np.empty((rows, cols))
    colq = np.empty(cols)
    cold = np.empty(cols)
    computed = 0
    rejected = 0
    outside = 0
    for i in range(px.shape[0]):
        x = px[i]
        y = py[i]
        for k in range(n_d):
            out[i, k] = np.nan
        if y < ry or y >= H - ry or x < rx or x >= src.shape[1] - rx:
            outside += n_d
            continue
        sa = sum_src[y, x]
        if math.isnan(sa):
            continue
        for k in range(n_d):
            xb = x + sign * (d_lo + k)
            if xb < rx or xb >= W - rx:
                outside += 1
                continue
            sb = sum_dst[y, xb]
            if math.isnan(sb):
                continue
            if thr_sum > 0.0 and abs(sa - sb) > thr_sum:
                rejected += 1
                continue
            for dy in range(rows):
                for dx in range(cols):
                    dif[dy, dx] = src[y - ry + dy, x - rx + dx] - dst[y - ry + dy, xb - rx + dx]
            best = np.inf
            for oy in range(2 * sy + 1):
                for c in range(cols):
                    q = 0.0
                    e = 0.0
                    for rr in range(oy, oy + ws):
                        v = dif[rr, c]
                        q += v * v
                        e += v
                    colq[c] = q
                    cold[c] = e
                for ox in range(2 * sx + 1):
                    q = 0.0
                    e = 0.0
                    for c in range(ox, ox + ws):
                        q += colq[c]
                        e += cold[c]
                    m = q - e * e / n if adjusted else q
                    if m < best:
                        best = m
            if best == np.inf:
                continue
            if best < 0.0:
                best = 0.0
            out[i, k] = best / n
            computed += 1
    return computed, rejected, outside


@njit(cache=True, fastmath={"reassoc", "contract", "arcp", "nsz"})
def match_curves_strip(
    src,
    dst,
    sum_src,
    sum_dst,
    px,
    py,
    d_lo,
    n_d,
    sign,
    h,
    sx,
    thr_sum,
    adjusted,
    out,
    slide=False,
    best_k=None,
):
    """The production correlator: match_curves_shiftable with horizontal shifts 0 .. sx, computed
    along the search strip so the inner loops run over consecutive candidate positions (SIMD).

    For each feature, the squared differences are accumulated per window column for all candidate
    positions at once (the candidate windows of one column are a contiguous run of the dst row);
    then each shifted window's measure, its means adjustment from the sliding sums, the window-mean
    pre-rejection and the minimum over shifts. Same values and NaN rules as match_curves_shiftable
    (sy = 0); sx = 0 is the report's centred window (match_curves). sum_src and sum_dst may be
    float32 (exact for integer images).

    best_k: when given, best_k[i] = the position of curve i's lowest value (the first on a tie;
    -1 for a curve without one), found while it is written (argmin_disparity turns it into the
    disparity curve_argmin gives).

    slide=True: each shifted window's sum from the previous one (one column in, one out) rather
    than from its 2h+1 columns, for every feature whose windows hold no unknown pixel (all the box
    sums of its shifted windows finite: a NaN column would poison the running sum); the others
    are summed directly. Same values (exact for integer images).
    """
    H, W = dst.shape
    ws = 2 * h + 1
    n = np.float32(ws * ws)
    inv_n = np.float32(1.0) / n
    rx = h + sx
    cols = 2 * rx + 1
    colq = np.empty((cols, n_d), dtype=np.float32)
    acc = np.empty(n_d, dtype=np.float32)
    best = np.empty(n_d, dtype=np.float32)
    thr = np.float32(thr_sum)
    computed = 0
    rejected = 0
    outside = 0
    for i in range(px.shape[0]):
        x = px[i]
        y = py[i]
        for k in range(n_d):
            out[i, k] = np.nan
        if best_k is not None:
            best_k[i] = -1
        if y < h or y >= H - h or x < rx or x >= src.shape[1] - rx:
            outside += n_d
            continue
        sa = np.float32(sum_src[y, x])
        if math.isnan(sa):
            continue
        # candidate centres xb(t) = x0 + t, t = 0 .. n_d - 1, ascending
        x0 = x - (d_lo + n_d - 1) if sign < 0 else x + d_lo
        t_lo = max(0, rx - x0)
        t_hi = min(n_d, W - rx - x0)  # exclusive
        if t_hi <= t_lo:
            outside += n_d
            continue
        nt = t_hi - t_lo
        outside += n_d - nt
        xs0 = x0 + t_lo  # centre of the first valid candidate
        for c in range(cols):
            cq = colq[c, :nt]
            for t in range(nt):
                cq[t] = 0.0
        for r in range(ws):
            ys = y - h + r
            srow = src[ys]
            drow = dst[ys, xs0 - rx : xs0 - rx + nt + cols - 1]
            for c in range(cols):
                s = srow[x - rx + c]
                seg = drow[c : c + nt]
                cq = colq[c, :nt]
                for t in range(nt):
                    v = s - seg[t]
                    cq[t] += v * v
        bst = best[:nt]
        for t in range(nt):
            bst[t] = np.inf
        ac = acc[:nt]
        known = slide
        if slide:  # every window known: the box sums of all shifted windows are finite
            chk = 0.0
            for xx in range(x - sx, x + sx + 1):
                chk += sum_src[y, xx]
            for xx in range(xs0 - sx, xs0 + nt + sx):
                chk += sum_dst[y, xx]
            known = not math.isnan(chk)
        for ox in range(2 * sx + 1):
            if known and ox > 0:  # one column in, one out
                cin = colq[ox + ws - 1, :nt]
                cout = colq[ox - 1, :nt]
                for t in range(nt):
                    ac[t] += cin[t] - cout[t]
            else:
                for t in range(nt):
                    ac[t] = 0.0
                for c in range(ox, ox + ws):
                    cq = colq[c, :nt]
                    for t in range(nt):
                        ac[t] += cq[t]
            if adjusted:
                ea = np.float32(sum_src[y, x - sx + ox])
                sd = sum_dst[y, xs0 - sx + ox : xs0 - sx + ox + nt]
                for t in range(nt):
                    e = ea - np.float32(sd[t])
                    m = ac[t] - e * e * inv_n
                    bst[t] = m if m < bst[t] else bst[t]
            else:
                for t in range(nt):
                    m = ac[t]
                    bst[t] = m if m < bst[t] else bst[t]
        sdc = sum_dst[y, xs0 : xs0 + nt]
        # branch-free over the candidates (SIMD): the value, or NaN where the dst window is
        # unknown, the means differ too much or no shifted window had a value
        vals = acc[:nt]
        for t in range(nt):
            sb = np.float32(sdc[t])
            b = bst[t]
            known = sb == sb
            rej = known and thr > 0.0 and abs(sa - sb) > thr
            ok = known and (not rej) and b != np.inf
            v = (b if b > 0.0 else np.float32(0.0)) * inv_n
            vals[t] = v if ok else np.float32(np.nan)
            rejected += 1 if rej else 0
            computed += 1 if ok else 0
        low = np.float32(np.inf)
        kb = -1
        if sign < 0:
            for t in range(nt):
                out[i, n_d - 1 - t_lo - t] = vals[t]
            # the first position on a tie: k falls as t rises
            for t in range(nt):
                v = vals[t]
                if v <= low:
                    low = v
                    kb = n_d - 1 - t_lo - t
        else:
            for t in range(nt):
                out[i, t_lo + t] = vals[t]
            for t in range(nt):
                v = vals[t]
                if v < low:
                    low = v
                    kb = t_lo + t
        if best_k is not None:
            best_k[i] = kb
    return computed, rejected, outside


@njit(cache=True)
def curve_argmin(curves, d_lo, subpixel, out):
    """The best (lowest) position of each match curve as a disparity (parabolic sub-pixel when
    asked and both neighbours exist); NaN for a curve with no value. The same disparity as
    extract_peaks' first hypothesis."""
    N, D = curves.shape
    for i in range(N):
        c = curves[i]
        best = np.inf
        kb = -1
        for k in range(D):
            v = c[k]
            if v < best:
                best = v
                kb = k
        if kb < 0:
            out[i] = np.nan
            continue
        out[i] = _subpixel_d(c, kb, best, d_lo, subpixel)


@njit(cache=True)
def argmin_disparity(curves, best_k, d_lo, subpixel, out):
    """curve_argmin's disparities from positions already known (match_curves_strip's best_k)."""
    for i in range(curves.shape[0]):
        kb = best_k[i]
        if kb < 0:
            out[i] = np.nan
            continue
        c = curves[i]
        out[i] = _subpixel_d(c, kb, float(c[kb]), d_lo, subpixel)
