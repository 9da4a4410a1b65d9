"""The production correlator: shiftable windows computed along each feature's search strip."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from stereogrid.stereo._kernels import strip_lanes, strip_twins
from stereogrid.stereo._kernels.lanes import CHUNK, RUN_MAX, RUN_STEP
from stereogrid.stereo._kernels.strip_lanes import Feature, Plan, Strip
from stereogrid.stereo._kernels.strip_twins import FASTMATH


def _make_match_curves_strip(lanes):
    """match_curves_strip(src, dst, sum_src, sum_dst, px, py, search, out, best_k=None) over
    the lanes module given (strip_lanes or strip_twins: the same values).

    The production correlator: match_curves_shiftable with horizontal shifts 0 .. sx, computed
    along the search strip so the inner loops run over consecutive candidate positions (SIMD).

    For each feature, the squared differences are accumulated per window column for all candidate
    positions at once (the candidate windows of one column are a contiguous run of the dst row);
    then each shifted window's measure, its means adjustment from the sliding sums, the window-mean
    pre-rejection and the minimum over shifts. Same values and NaN rules as match_curves_shiftable
    (sy = 0); sx = 0 is the report's centred window (match_curves). sum_src and sum_dst may be
    float32 (exact for integer images).

    search: a Search (curves.make_search; sy must be 0). best_k: when given, best_k[i] = the
    position of curve i's lowest value (the first on a tie; -1 for a curve without one), found
    while it is written (argmin_disparity turns it into the disparity curve_argmin gives).

    search.slide: each shifted window's sum from the previous one (one column in, one out) rather
    than from its 2h+1 columns, for every feature whose windows hold no unknown pixel (all the box
    sums of its shifted windows finite: a NaN column would poison the running sum); the others
    are summed directly. Same values (exact for integer images).

    search.runs: consecutive features of one row spaced RUN_STEP or twice that apart, each with
    its whole search inside the image, go through the 9 x 9 window's chunks (shifted by 4 or
    centred) up to RUN_MAX together (each shares the one before's window columns). Same values.
    """

    # no "reassoc": the optimiser would order a run member's sums and a lone feature's differently
    @njit(cache=True, fastmath=FASTMATH)
    def match_curves_strip(src, dst, sum_src, sum_dst, px, py, search, out, best_k=None):
        d_lo, n_d, sign, h, thr_sum, adjusted = search[:6]
        sx, slide, runs = search.sx, search.slide, search.runs
        H, W = dst.shape
        ws = 2 * h + 1
        n = np.float32(ws * ws)
        inv_n = np.float32(1.0) / n
        rx = h + sx
        cols = 2 * rx + 1
        colq = np.empty((cols, n_d), dtype=np.float32)  # column sums (the twins': every chunk's)
        acc = np.empty(n_d, dtype=np.float32)
        best = np.empty(n_d, dtype=np.float32)
        state = np.empty((2, CHUNK), dtype=np.float32)  # _centred_chunk's lowest value per lane
        state_run = np.empty((RUN_MAX, 2, CHUNK), dtype=np.float32)  # the same, per run member
        skip_to = 0  # the features before it went through a run
        track = best_k is not None  # the chunks keep each lane's running lowest
        thr = np.float32(thr_sum)
        plan = Plan(n_d, sign, h, sx, thr, inv_n, adjusted, track)
        arrays = Strip(src, dst, sum_src, sum_dst, colq, out, state)
        run_arrays = Strip(src, dst, sum_src, sum_dst, colq, out, state_run)
        computed = 0
        rejected = 0
        outside = 0
        for i in range(px.shape[0]):
            if i < skip_to:
                continue
            x = px[i]
            y = py[i]
            if best_k is not None:
                best_k[i] = -1
            if y < h or y >= H - h or x < rx or x >= src.shape[1] - rx:
                out[i, :] = np.nan
                outside += n_d
                continue
            sa = np.float32(sum_src[y, x])
            if math.isnan(sa):
                out[i, :] = np.nan
                continue
            # candidate centres xb(t) = x0 + t, t = 0 .. n_d - 1, ascending
            x0 = x - (d_lo + n_d - 1) if sign < 0 else x + d_lo
            t_lo = max(0, rx - x0)
            t_hi = min(n_d, W - rx - x0)  # exclusive
            if t_hi <= t_lo:
                out[i, :] = np.nan
                outside += n_d
                continue
            nt = t_hi - t_lo
            outside += n_d - nt
            xs0 = x0 + t_lo  # centre of the first valid candidate
            vector = nt >= CHUNK
            # the unrolled sizes' chunks sum their window columns themselves; the others read colq
            unrolled = vector and (h == 3 or h == 4) and (sx == 0 or sx == h)
            if not (unrolled and t_lo == 0 and nt == n_d):  # else its chunks write every position
                out[i, :] = np.nan
            n_run = 1
            wide = 0  # bit j: run member j lies two steps right of member j - 1
            if runs and vector and h == 4 and (sx == 4 or sx == 0) and t_lo == 0 and nt == n_d:
                xr = x
                while n_run < RUN_MAX and i + n_run < px.shape[0]:
                    dx = px[i + n_run] - xr
                    if not (
                        py[i + n_run] == y
                        and (dx == RUN_STEP or dx == 2 * RUN_STEP)
                        and xr + dx < src.shape[1] - rx
                        and W - rx - (x0 + xr + dx - x) >= n_d
                        and not math.isnan(sum_src[y, xr + dx])
                    ):
                        break
                    if dx == 2 * RUN_STEP:
                        wide |= 1 << n_run
                    xr += dx
                    n_run += 1
            if n_run > 1:
                feat = Feature(i, x, y, xs0, t_lo, sa, False)
                if track:  # else the chunks' running lowest is never read
                    for j in range(n_run):
                        for m in range(CHUNK):
                            state_run[j, 0, m] = np.inf
                            state_run[j, 1, m] = -1.0
                t0 = 0
                counted = 0
                while t0 < nt:
                    if t0 + CHUNK > nt:
                        t0 = nt - CHUNK
                    first = counted - t0
                    if sx == 0 and n_run == 2:
                        r = lanes.window_run_4_0_2(run_arrays, feat, plan, t0, first, wide)
                    elif sx == 0 and n_run == 3:
                        r = lanes.window_run_4_0_3(run_arrays, feat, plan, t0, first, wide)
                    elif sx == 0:
                        r = lanes.window_run_4_0_4(run_arrays, feat, plan, t0, first, wide)
                    elif n_run == 2:
                        r = lanes.window_run_4_4_2(run_arrays, feat, plan, t0, first, wide)
                    elif n_run == 3:
                        r = lanes.window_run_4_4_3(run_arrays, feat, plan, t0, first, wide)
                    else:
                        r = lanes.window_run_4_4_4(run_arrays, feat, plan, t0, first, wide)
                    rejected += r >> 32
                    computed += r & 0xFFFFFFFF
                    counted = t0 + CHUNK
                    t0 += CHUNK
                if best_k is not None:
                    for j in range(n_run):
                        best_k[i + j] = lanes.lowest_lane(state_run[j])
                skip_to = i + n_run
                continue
            if vector and not unrolled and sx > 0:
                # colq[c, t] for t < nt, CHUNK candidates at a time; the last chunk ends at nt,
                # overlapping the one before it (each value is computed whole: twice, the same)
                for c in range(cols):
                    t0 = 0
                    while t0 < nt:
                        if t0 + CHUNK > nt:
                            t0 = nt - CHUNK
                        lanes.column_chunk(
                            src, dst, colq, x - rx + c, y - h, ws, xs0 - rx + c, c, t0
                        )
                        t0 += CHUNK
            elif not vector:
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
            # sliding needs every shifted window known (its box sums all finite)
            known = slide
            if slide and sx > 0 and not unrolled:
                chk = 0.0
                for xx in range(x - sx, x + sx + 1):
                    chk += sum_src[y, xx]
                for xx in range(xs0 - sx, xs0 + nt + sx):
                    chk += sum_dst[y, xx]
                known = not math.isnan(chk)
            if vector:
                feat = Feature(i, x, y, xs0, t_lo, sa, known)
                # CHUNK candidates at a time, the last chunk overlapping the one before (its lanes
                # already counted are masked off): the defaults unrolled, other sizes in general chunks
                if track:
                    for m in range(CHUNK):
                        state[0, m] = np.inf
                        state[1, m] = -1.0
                t0 = 0
                counted = 0
                while t0 < nt:
                    if t0 + CHUNK > nt:
                        t0 = nt - CHUNK
                    first = counted - t0
                    if h == 3 and sx == 0:
                        r = lanes.window_chunk_3_0(arrays, feat, plan, t0, first)
                    elif h == 3 and sx == 3:
                        r = lanes.window_chunk_3_3(arrays, feat, plan, t0, first)
                    elif h == 4 and sx == 0:
                        r = lanes.window_chunk_4_0(arrays, feat, plan, t0, first)
                    elif h == 4 and sx == 4:
                        r = lanes.window_chunk_4_4(arrays, feat, plan, t0, first)
                    elif sx == 0:
                        r = lanes.centred_chunk(arrays, feat, plan, t0, first)
                    else:
                        r = lanes.shifted_chunk(arrays, feat, plan, t0, first)
                    rejected += r >> 32
                    computed += r & 0xFFFFFFFF
                    counted = t0 + CHUNK
                    t0 += CHUNK
                if best_k is not None:
                    best_k[i] = lanes.lowest_lane(state)
                continue
            bst = best[:nt]
            for t in range(nt):
                bst[t] = np.inf
            ac = acc[:nt]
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

    return match_curves_strip


match_curves_strip = _make_match_curves_strip(strip_lanes)
match_curves_strip_portable = _make_match_curves_strip(strip_twins)
