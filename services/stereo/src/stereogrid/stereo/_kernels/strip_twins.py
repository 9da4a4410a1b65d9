"""strip_lanes' plain twins: the same names, arguments (a Strip of arrays, a Feature, a Plan, the
chunk's place) and values (no intrinsics).

Each twin does the vector code's float32 operations in its order, candidate by candidate: the
column sums over the rows as multiply-adds (contracted to the fused multiply-adds the vector code
calls where the target has FMA: FASTMATH is the driver's), the window sums in the same order (the
unrolled chunks' sums of four columns, the general chunks' column by column), the same means
adjustment, pre-rejection, store order and running lowest. The column sums go through colq rows
(the unrolled chunks' vector code holds them in registers).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from stereogrid.stereo._kernels.lanes import CHUNK, RUN_STEP
from stereogrid.stereo._kernels.strip_lanes import Feature

# match_curves_strip's float flags (no "reassoc": every sum keeps its order)
FASTMATH = {"contract", "arcp", "nsz"}


@njit(cache=True, fastmath=FASTMATH)
def column_chunk(src, dst, colq, xs, y0, ws, base, c, t0):
    """colq[c, t0 + m] = sum over r < ws of (src[y0 + r, xs] - dst[y0 + r, base + t0 + m])^2,
    m < CHUNK, in float32, rows in order."""
    q = colq[c]
    for m in range(CHUNK):
        q[t0 + m] = 0.0
    for r in range(ws):
        s = np.float32(src[y0 + r, xs])
        drow = dst[y0 + r]
        for m in range(CHUNK):
            v = s - np.float32(drow[base + t0 + m])
            q[t0 + m] = v * v + q[t0 + m]


@njit(cache=True, fastmath=FASTMATH)
def _finish_lane(out, state, b, sd, e, feat, plan, t0, m, first):
    """The end of lane m (strip_lanes' _finish_chunk): the pre-rejection of the candidate whose
    lowest measure is b (inf: none), dst window sum sd and window sum difference e; its value
    (NaN where none) stored in out[feat.i] in k order; the running lowest in state (where
    plan.track). Returns (rejected << 32) | computed, counted where m >= first."""
    n_d, sign, _, _, thr, inv_n, _, track = plan
    known = sd == sd
    rej = known and thr > 0.0 and abs(e) > thr
    ok = known and (not rej) and b != np.inf
    v = (b if b > 0.0 else np.float32(0.0)) * inv_n
    val = v if ok else np.float32(np.nan)
    k = feat.t_lo + t0 + m if sign > 0 else n_d - 1 - feat.t_lo - t0 - m
    out[feat.i, k] = val
    if track:
        kf = np.float32(k)
        bv = state[0, m]
        if val < bv or (val == bv and kf < state[1, m]):
            state[0, m] = val
            state[1, m] = kf
    if m < first:
        return 0
    return ((1 if rej else 0) << 32) | (1 if ok else 0)


@njit(cache=True, fastmath=FASTMATH)
def _rejected_chunk(sum_dst, out, feat, plan, t0, first):
    """A chunk whose candidates are all unknown or pre-rejected: NaN values, the rejected count
    << 32; -1 where some candidate is live."""
    n_d, sign, _, _, thr, _, _, _ = plan
    n_rej = 0
    for m in range(CHUNK):
        sd = np.float32(sum_dst[feat.y, feat.xs0 + t0 + m])
        e = feat.sa - sd
        known = sd == sd
        rej = known and thr > 0.0 and abs(e) > thr
        if known and not rej:
            return -1
        n_rej += 1 if rej and m >= first else 0
    for m in range(CHUNK):
        k = feat.t_lo + t0 + m if sign > 0 else n_d - 1 - feat.t_lo - t0 - m
        out[feat.i, k] = np.nan
    return n_rej << 32


@njit(cache=True, fastmath=FASTMATH)
def _window(h, sx, src, dst, sum_src, sum_dst, colq, out, state, feat, plan, t0, first):
    """The unrolled chunks' values for window half side h (3 or 4) and shifts -sx .. sx (0 or h),
    every chunk computed (window_chunk skips the all-rejected ones): the column sums
    into colq[:, t0 .. t0 + CHUNK), each shifted window's sum from sums of four columns then
    single ones (the vector code's order), its means adjustment, the lowest over the shifts."""
    adjusted = plan.adjusted
    inv_n = plan.inv_n
    ws = 2 * h + 1
    rx = h + sx
    x, y, xs0 = feat.x, feat.y, feat.xs0
    for c in range(2 * rx + 1):
        column_chunk(src, dst, colq, x - rx + c, y - h, ws, xs0 - rx + c, c, t0)
    total = 0
    for m in range(CHUNK):
        t = t0 + m
        bst = np.float32(np.inf)
        for ox in range(2 * sx + 1):
            a = (colq[ox, t] + colq[ox + 1, t]) + (colq[ox + 2, t] + colq[ox + 3, t])
            c = ox + 4
            while c + 4 <= ox + ws:
                a = a + ((colq[c, t] + colq[c + 1, t]) + (colq[c + 2, t] + colq[c + 3, t]))
                c += 4
            while c < ox + ws:
                a = a + colq[c, t]
                c += 1
            ea = np.float32(sum_src[y, x + ox - sx])
            e = ea - np.float32(sum_dst[y, xs0 + ox - sx + t])
            mm = a - e * e * inv_n if adjusted else a
            bst = mm if mm < bst else bst
        sd = np.float32(sum_dst[y, xs0 + t])
        total += _finish_lane(out, state, bst, sd, feat.sa - sd, feat, plan, t0, m, first)
    return total


@njit(cache=True, fastmath=FASTMATH)
def _window_chunk(h, sx, src, dst, sum_src, sum_dst, colq, out, state, feat, plan, t0, first):
    """strip_lanes' window chunk for h, sx: the all-rejected chunk first, then the values."""
    r = _rejected_chunk(sum_dst, out, feat, plan, t0, first)
    if r >= 0:
        return r
    return _window(h, sx, src, dst, sum_src, sum_dst, colq, out, state, feat, plan, t0, first)


def _make_window_chunk(h, sx):
    @njit(cache=True, fastmath=FASTMATH)
    def window_chunk(strip, feat, plan, t0, first):
        src, dst, sum_src, sum_dst, colq, out, state = strip
        return _window_chunk(
            h, sx, src, dst, sum_src, sum_dst, colq, out, state, feat, plan, t0, first
        )

    return window_chunk


def _make_window_run(h, sx, n):
    """n features of one row, feature k + 1 RUN_STEP px right of feature k (twice that where bit
    k + 1 of wide is set), out rows feat.i .. feat.i + n - 1, state[k] feature k's."""

    @njit(cache=True, fastmath=FASTMATH)
    def window_run(strip, feat, plan, t0, first, wide):
        src, dst, sum_src, sum_dst, colq, out, state = strip
        total = 0
        x, xs0 = feat.x, feat.xs0
        for k in range(n):
            if k > 0:
                off = 2 * RUN_STEP if (wide >> k) & 1 else RUN_STEP
                x += off
                xs0 += off
            sa = np.float32(sum_src[feat.y, x])
            member = Feature(feat.i + k, x, feat.y, xs0, feat.t_lo, sa, feat.slide)
            total += _window(
                h, sx, src, dst, sum_src, sum_dst, colq, out, state[k], member, plan, t0, first
            )
        return total

    return window_run


window_chunk_3_0 = _make_window_chunk(3, 0)
window_chunk_3_3 = _make_window_chunk(3, 3)
window_chunk_4_0 = _make_window_chunk(4, 0)
window_chunk_4_4 = _make_window_chunk(4, 4)
window_run_4_0_2 = _make_window_run(4, 0, 2)
window_run_4_0_3 = _make_window_run(4, 0, 3)
window_run_4_0_4 = _make_window_run(4, 0, 4)
window_run_4_4_2 = _make_window_run(4, 4, 2)
window_run_4_4_3 = _make_window_run(4, 4, 3)
window_run_4_4_4 = _make_window_run(4, 4, 4)


@njit(cache=True, fastmath=FASTMATH)
def centred_chunk(strip, feat, plan, t0, first):
    """A centred window of any size: each candidate's squared differences summed per window
    column over the rows, then over the columns in order."""
    src, dst, sum_dst, out, state = strip.src, strip.dst, strip.sum_dst, strip.out, strip.state
    h = plan.h
    ws = 2 * h + 1
    x, y, xs0 = feat.x, feat.y, feat.xs0
    total = 0
    for m in range(CHUNK):
        t = t0 + m
        a = np.float32(0.0)
        for lc in range(ws):
            acc = np.float32(0.0)
            s_col = x - h + lc
            d_col = xs0 - h + t + lc
            for lr in range(ws):
                yr = y - h + lr
                v = np.float32(src[yr, s_col]) - np.float32(dst[yr, d_col])
                acc = v * v + acc
            a = a + acc
        sd = np.float32(sum_dst[y, xs0 + t])
        e = feat.sa - sd
        mm = a - e * e * plan.inv_n if plan.adjusted else a
        b = mm if mm < np.inf else np.float32(np.inf)
        total += _finish_lane(out, state, b, sd, e, feat, plan, t0, m, first)
    return total


@njit(cache=True, fastmath=FASTMATH)
def shifted_chunk(strip, feat, plan, t0, first):
    """Windows shifted by -sx .. sx columns of any size, from the column sums colq: each shift's
    window sum (with feat.slide, from the one before: one column in, one out; otherwise its
    columns in order), its means adjustment, the lowest over the shifts."""
    sum_src, sum_dst, colq, out, state = strip[2:]
    h, sx = plan.h, plan.sx
    ws = 2 * h + 1
    x, y, xs0 = feat.x, feat.y, feat.xs0
    total = 0
    for m in range(CHUNK):
        t = t0 + m
        bst = np.float32(np.inf)
        ac = np.float32(0.0)
        for ox in range(2 * sx + 1):
            if feat.slide and ox > 0:  # one column in, one out
                ac = ac + (colq[ox + ws - 1, t] - colq[ox - 1, t])
            else:
                ac = np.float32(0.0)
                for lc in range(ws):
                    ac = ac + colq[ox + lc, t]
            shift = ox - sx
            e = np.float32(sum_src[y, x + shift]) - np.float32(sum_dst[y, xs0 + shift + t])
            mm = ac - e * e * plan.inv_n if plan.adjusted else ac
            bst = mm if mm < bst else bst
        sd = np.float32(sum_dst[y, xs0 + t])
        total += _finish_lane(out, state, bst, sd, feat.sa - sd, feat, plan, t0, m, first)
    return total


@njit(cache=True)
def lowest_lane(state):
    """The k of the lowest value over the chunk lanes' running lowest (state rows 0: value, NaN
    never lowest; 1: its k as float32; ties: the lower k), or -1 when no lane has a value."""
    low = np.float32(np.inf)
    for m in range(CHUNK):
        v = state[0, m]
        low = v if v < low else low
    if low == np.inf:
        return -1
    k = np.float32(np.inf)
    for m in range(CHUNK):
        if state[0, m] == low and state[1, m] < k:
            k = state[1, m]
    return int(k)
