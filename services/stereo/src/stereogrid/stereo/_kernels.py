"""numba kernels of the stereo stage (private: call them through the validated public modules).

Conventions: images are float32 (H, W) grey levels, NaN where a pixel is unknown (outside the
rectified field, masked). A window touching an unknown pixel or leaving the image has no value (NaN).
Each kernel has a plain numpy reference in tests/stereo/.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core.extending import intrinsic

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


@njit(cache=True, inline="always")
def _mark_rows(on, px):
    for j in range(px.shape[0]):
        y = px[j, 1]
        if 0 <= y < on.shape[0]:
            on[y] = True


@njit(cache=True)
def feature_rows(px_a, px_b, H):
    """The distinct rows 0 .. H - 1 holding a feature of px_a or px_b ((F, 2) (x, y)), ascending
    (int64): the rows box_sum_rows sums. Rows outside the image (given features) are left out."""
    on = np.zeros(H, np.bool_)
    _mark_rows(on, px_a)
    _mark_rows(on, px_b)
    rows = np.empty(H, np.int64)
    n = 0
    for y in range(H):
        rows[n] = y
        n += 1 if on[y] else 0
    return rows[:n].copy()


@njit(cache=True)
def box_sum_rows(img, h, rows):
    """box_sum on the listed rows only: the correlator needs the sums on the feature rows alone.

    rows: int64 row indices (any order, repeats allowed). Listed rows hold box_sum's values (NaN
    where undefined); the other rows are left uninitialised and must not be read.

    Each window sum is added up from its 2h+1 column sums in vector loops rather than slid along
    the row (a running sum's chain of dependent additions was most of the time); a NaN pixel
    makes exactly the sums of the windows holding it NaN. The same values for integer images.

    float32 (H, W): the sums are added in float64 and stored rounded to float32, the precision
    the correlator reads them in (half the memory to write and read).
    """
    H, W = img.shape
    out = np.empty((H, W), dtype=np.float32)
    side = 2 * h + 1
    for j in range(rows.shape[0]):
        y = rows[j]
        if 0 <= y < H:
            out[y, :] = np.nan
    if side > H or side > W:
        return out
    n = W - 2 * h  # windows along a row
    col = np.empty(W)
    done = np.zeros(H, dtype=np.bool_)
    for j in range(rows.shape[0]):
        y = rows[j]
        if y < h or y >= H - h or done[y]:
            continue
        done[y] = True
        o = out[y, h : W - h]
        if side == 9:  # the default window: each sum one expression (the loop's order)
            # the column sums in two passes of 5 and 4 rows (one loop over the ten rows took
            # longer: 93 against 86 us for an office image's 119 rows)
            r0, r1, r2, r3, r4 = img[y - 4], img[y - 3], img[y - 2], img[y - 1], img[y]
            for x in range(W):
                col[x] = (((np.float64(r0[x]) + r1[x]) + r2[x]) + r3[x]) + r4[x]
            r5, r6, r7, r8 = img[y + 1], img[y + 2], img[y + 3], img[y + 4]
            for x in range(W):
                col[x] = (((col[x] + r5[x]) + r6[x]) + r7[x]) + r8[x]
            for x in range(n):
                v = col[x] + col[x + 1]
                v = (((v + col[x + 2]) + col[x + 3]) + col[x + 4]) + col[x + 5]
                o[x] = ((v + col[x + 6]) + col[x + 7]) + col[x + 8]
            continue
        first = img[y - h]
        for x in range(W):
            col[x] = first[x]
        for r in range(y - h + 1, y + h + 1):
            row = img[r]
            for x in range(W):
                col[x] += row[x]
        for x in range(n):
            v = col[x]
            for q in range(1, side):
                v += col[x + q]
            o[x] = v
    return out


# ---------------------------------------------------------------- interest operator


@njit(cache=True)
def interest_raw(img, w, full, x_off=0, nx_max=-1):
    """Raw interest of each non-overlapping w x w window: (H // w, W // w) float64.

    Mean squared difference of adjacent pixels inside the window, horizontally (full=False) or the
    minimum over the horizontal, vertical and two diagonal directions (full=True). NaN when the
    window holds a NaN pixel.

    x_off, nx_max: the windows from column x_off on, at most nx_max of them (< 0: all), the same
    values as for the view img[:, x_off:] (whose strides cost the loops their vectors: 50 against
    31 us for the office's half image).
    """
    H, W = img.shape
    if x_off < 0:
        raise ValueError("interest_raw: x_off must not be negative")
    ny = H // w
    nx = max(W - x_off, 0) // w
    if nx_max >= 0:
        nx = min(nx, nx_max)
    out = np.full((ny, nx), np.nan)
    n_hv = w * (w - 1)
    n_dg = (w - 1) * (w - 1)
    if not full and w == 4:
        # the default: each window's three differences per row as one expression, its rows
        # added in order; the loop over the windows of a row reads them as strided vectors
        for by in range(ny):
            r0, r1, r2, r3 = img[4 * by], img[4 * by + 1], img[4 * by + 2], img[4 * by + 3]
            o = out[by]
            for bx in range(nx):
                x = x_off + 4 * bx
                acc = 0.0
                for row in (r0, r1, r2, r3):
                    d0 = row[x + 1] - row[x]
                    d1 = row[x + 2] - row[x + 1]
                    d2 = row[x + 3] - row[x + 2]
                    acc += (np.float64(d0 * d0) + np.float64(d1 * d1)) + np.float64(d2 * d2)
                o[bx] = acc / n_hv
        return out
    if not full and nx > 0:
        # row by row: the row's squared differences in one (vector) pass, then each window's
        # share of them; NaN pixels make their windows' sums NaN
        span = nx * w
        dsq = np.empty(span)
        acc = np.empty(nx)
        q = dsq.reshape(nx, w)  # q[bx, k]: the k-th difference of window bx
        for by in range(ny):
            acc[:] = 0.0
            for y in range(by * w, by * w + w):
                row = img[y, x_off : x_off + span]
                for x in range(span - 1):
                    d = row[x + 1] - row[x]
                    dsq[x] = d * d
                for bx in range(nx):
                    sh = 0.0
                    for k in range(w - 1):
                        sh += q[bx, k]
                    acc[bx] += sh
            for bx in range(nx):
                out[by, bx] = acc[bx] / n_hv
        return out
    for by in range(ny):
        y0 = by * w
        for bx in range(nx):
            x0 = x_off + bx * w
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


@njit(cache=True, inline="always")
def _highpass_at(raw, i, j):
    """highpass' value at window (i, j), any window (the edges' fewer neighbours included)."""
    ny, nx = raw.shape
    v = raw[i, j]
    if math.isnan(v):
        return np.nan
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
    return v - s / n if n > 0 else np.nan


@njit(cache=True)
def highpass(raw):
    """Each window's raw interest minus the mean of its (up to 8) finite neighbours.

    NaN where the window is NaN or has no finite neighbour.
    """
    ny, nx = raw.shape
    out = np.empty((ny, nx))
    for i in range(ny):
        if i == 0 or i == ny - 1 or nx < 3:
            for j in range(nx):
                out[i, j] = _highpass_at(raw, i, j)
            continue
        a, b, c = raw[i - 1], raw[i], raw[i + 1]
        o = out[i]
        o[0] = _highpass_at(raw, i, 0)
        o[nx - 1] = _highpass_at(raw, i, nx - 1)
        # inside: every neighbour exists; a NaN one adds 0.0 (no change: s is never -0.0) and
        # no count, branch-free, in _highpass_at's order (the same sums)
        for j in range(1, nx - 1):
            s = 0.0
            n = 0
            for u in (a[j - 1], a[j], a[j + 1], b[j - 1], b[j + 1], c[j - 1], c[j], c[j + 1]):
                known = u == u
                s += u if known else 0.0
                n += 1 if known else 0
            v = b[j]
            o[j] = v - s / n if (n > 0) & (v == v) else np.nan
    return out


@njit(cache=True)
def chosen_windows(raw, hp, min_raw, w, off, x_off, x_lo, x_hi):
    """The windows the interest operator keeps, in row-major order: high-pass > 0, raw interest
    >= min_raw and the centre pixel (bx * w + off + x_off, by * w + off) with x_lo <= x < x_hi.

    Returns (px (F, 2) int32, strength (F,) float32 high-pass, raw (F,) float32).
    """
    ny, nx = hp.shape
    n = 0
    for by in range(ny):
        for bx in range(nx):
            x = bx * w + off + x_off
            n += (
                1 if (hp[by, bx] > 0.0) & (raw[by, bx] >= min_raw) & (x_lo <= x) & (x < x_hi) else 0
            )
    px = np.empty((n, 2), dtype=np.int32)
    strength = np.empty(n, dtype=np.float32)
    rawv = np.empty(n, dtype=np.float32)
    j = 0
    for by in range(ny):
        for bx in range(nx):
            x = bx * w + off + x_off
            if (hp[by, bx] > 0.0) & (raw[by, bx] >= min_raw) & (x_lo <= x) & (x < x_hi):
                px[j, 0] = x
                px[j, 1] = by * w + off
                strength[j] = hp[by, bx]
                rawv[j] = raw[by, bx]
                j += 1
    return px, strength, rawv


@njit(cache=True)
def strong_windows(strength, factor):
    """strength >= factor * median(strength) (the interest operator's strong features); numpy's
    median (the two middle values' float32 mean for an even count)."""
    n = strength.shape[0]
    out = np.empty(n, np.bool_)
    if n == 0:
        return out
    t = factor * float(np.median(strength))
    for i in range(n):
        out[i] = strength[i] >= t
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
def _subpixel_d(curves, i, kb, best, d_lo, subpixel):
    """The disparity of curve i's minimum at position kb, value `best` (parabolic sub-pixel when
    asked and both neighbours exist). The curves are indexed in place: a row view per curve
    costs its reference counting (argmin_disparity 27 -> 6 us on 1,900 curves)."""
    D = curves.shape[1]
    d = float(d_lo + kb)
    if subpixel and 0 < kb < D - 1:
        a = curves[i, kb - 1]
        b = curves[i, kb + 1]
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


# ---------------------------------------------------------------- vector helpers

# Lanes per vector (<16 x float>: one AVX-512 register, two AVX2 ones): the strip correlator's
# candidates and extract_peaks' positions are taken this many at a time.
_CHUNK = 16


def _vec_intrinsic(builder, name, vec, nargs):
    try:
        return builder.module.get_global(name)
    except KeyError:
        return ir.Function(builder.module, ir.FunctionType(vec, [vec] * nargs), name=name)


def _splat(builder, x, n):
    """<n x T> with every lane x."""
    v = ir.Constant(ir.VectorType(x.type, n), ir.Undefined)
    for m in range(n):
        v = builder.insert_element(v, x, ir.Constant(ir.IntType(32), m))
    return v


def _as_i1(builder, flag):
    """A numba boolean argument (i1 or i8) as an i1."""
    if flag.type == ir.IntType(1):
        return flag
    return builder.icmp_unsigned("!=", flag, ir.Constant(flag.type, 0))


def _bool_vec(builder, flag, n):
    """A scalar boolean (i1, or numba's i8) splat to <n x i1>."""
    return _splat(builder, _as_i1(builder, flag), n)


def _require_rows(*arrays):
    """The vector loads read _CHUNK consecutive elements of a row: C-contiguous arrays only."""
    from numba.core.errors import TypingError

    for a in arrays:
        if not isinstance(a, types.Array) or a.layout != "C":
            raise TypingError(f"the strip correlator's vectors need C-contiguous arrays, got {a}")


def _chunk_ptr(context, builder, ty, ary, i, k0):
    """Pointer to curves[i, k0 .. k0 + _CHUNK) as one <_CHUNK x float>."""
    from numba.core import cgutils

    p_ = cgutils.get_item_pointer(context, builder, ty, ary, [i, k0])
    return builder.bitcast(p_, ir.VectorType(ir.FloatType(), _CHUNK).as_pointer())


@intrinsic
def _peak_mask(typingctx, curves, i, k0, D):
    """Bit m set where curves[i, k0 + m] (m < _CHUNK, k0 + _CHUNK <= D) is a peak: a value, lower
    than its left neighbour and not above its right one, a missing (NaN) or absent neighbour
    counting as higher (extract_peaks' rule)."""
    _require_rows(curves)
    i8 = types.int64
    sig = types.int64(curves, i8, i8, i8)

    def codegen(context, builder, signature, args):
        ty = signature.args[0]
        ary = context.make_array(ty)(context, builder, args[0])
        _, i, k0, D = args
        L = _CHUNK
        f32, i32, i64 = ir.FloatType(), ir.IntType(32), ir.IntType(64)
        vec = ir.VectorType(f32, L)

        def vload(k):
            return builder.load(_chunk_ptr(context, builder, ty, ary, i, k), align=4)

        nan = ir.Constant(vec, [float("nan")] * L)
        one = ir.Constant(i64, 1)
        v = vload(k0)
        first = builder.icmp_signed("==", k0, ir.Constant(i64, 0))
        last = builder.icmp_signed("==", builder.add(k0, ir.Constant(i64, L)), D)
        # neighbours: loaded one position over, or shifted in from NaN at the curve's ends (the
        # load's index clamped so that it stays inside the curve either way)
        lv_end = builder.shuffle_vector(
            nan, v, ir.Constant(ir.VectorType(i32, L), [L - 1, *range(L, 2 * L - 1)])
        )
        rv_end = builder.shuffle_vector(
            v, nan, ir.Constant(ir.VectorType(i32, L), [*range(1, L), L])
        )
        lv = builder.select(first, lv_end, vload(builder.select(first, k0, builder.sub(k0, one))))
        rv = builder.select(last, rv_end, vload(builder.select(last, k0, builder.add(k0, one))))
        ok = builder.and_(
            builder.fcmp_ordered("==", v, v),
            builder.and_(
                builder.or_(
                    builder.fcmp_unordered("uno", lv, lv), builder.fcmp_ordered("<", v, lv)
                ),
                builder.or_(
                    builder.fcmp_unordered("uno", rv, rv), builder.fcmp_ordered("<=", v, rv)
                ),
            ),
        )
        return builder.zext(builder.bitcast(ok, ir.IntType(L)), i64)

    return sig, codegen


@intrinsic
def _lowest_bit(typingctx, m):
    """The position of m's lowest set bit (m != 0)."""
    sig = types.int64(types.int64)

    def codegen(context, builder, signature, args):
        i64 = ir.IntType(64)
        try:
            cttz = builder.module.get_global("llvm.cttz.i64")
        except KeyError:
            cttz = ir.Function(
                builder.module, ir.FunctionType(i64, [i64, ir.IntType(1)]), name="llvm.cttz.i64"
            )
        return builder.call(cttz, [args[0], ir.Constant(ir.IntType(1), 1)])

    return sig, codegen


def _lowest_of(builder, v):
    """The lowest lane of a float vector holding no NaN (a halving tree of compares and selects:
    exact)."""
    i32 = ir.IntType(32)
    n = v.type.count
    while n > 1:
        n //= 2
        lo = builder.shuffle_vector(v, v, ir.Constant(ir.VectorType(i32, n), list(range(n))))
        hi = builder.shuffle_vector(v, v, ir.Constant(ir.VectorType(i32, n), list(range(n, 2 * n))))
        v = builder.select(builder.fcmp_ordered("<", hi, lo), hi, lo)
    return builder.extract_element(v, ir.Constant(i32, 0))


@intrinsic
def _masked_min(typingctx, curves, i, k0, mask):
    """The lowest of curves[i, k0 + m] over the lanes m set in mask (+inf when none); the lanes
    must hold no NaN (peak lanes never do)."""
    _require_rows(curves)
    i8 = types.int64
    sig = types.float32(curves, i8, i8, i8)

    def codegen(context, builder, signature, args):
        ty = signature.args[0]
        ary = context.make_array(ty)(context, builder, args[0])
        _, i, k0, mask = args
        L = _CHUNK
        vec = ir.VectorType(ir.FloatType(), L)
        v = builder.load(_chunk_ptr(context, builder, ty, ary, i, k0), align=4)
        lanes = builder.bitcast(builder.trunc(mask, ir.IntType(L)), ir.VectorType(ir.IntType(1), L))
        v = builder.select(lanes, v, ir.Constant(vec, [float("inf")] * L))
        return _lowest_of(builder, v)

    return sig, codegen


def _make_compare_mask(op):
    @intrinsic
    def compare_mask(typingctx, curves, i, k0, value):
        _require_rows(curves)
        i8 = types.int64
        sig = types.int64(curves, i8, i8, types.float32)

        def codegen(context, builder, signature, args):
            ty = signature.args[0]
            ary = context.make_array(ty)(context, builder, args[0])
            _, i, k0, value = args
            v = builder.load(_chunk_ptr(context, builder, ty, ary, i, k0), align=4)
            hit = builder.fcmp_ordered(op, v, _splat(builder, value, _CHUNK))
            return builder.zext(builder.bitcast(hit, ir.IntType(_CHUNK)), ir.IntType(64))

        return sig, codegen

    return compare_mask


# bit m set where curves[i, k0 + m] == value, resp. < value (float32 compares; NaN never)
_equal_mask = _make_compare_mask("==")
_less_mask = _make_compare_mask("<")


@intrinsic
def _bit_count(typingctx, m):
    """The number of set bits of m."""
    sig = types.int64(types.int64)

    def codegen(context, builder, signature, args):
        ctpop = builder.module.declare_intrinsic("llvm.ctpop", [ir.IntType(64)])
        return builder.call(ctpop, [args[0]])

    return sig, codegen


@njit(cache=True, inline="always")
def _band_bits(k0, kb, merge_px):
    """Bits of the chunk starting at k0 for the positions within merge_px of kb."""
    lo = max(kb - merge_px - k0, 0)
    hi = min(kb + merge_px - k0, _CHUNK - 1)
    if lo > hi:
        return 0
    return ((1 << (hi - lo + 1)) - 1) << lo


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
    outlier_p=0.0,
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

    outlier_p: the probability, before looking at the curve, that none of its peaks is the true
    match (an occlusion, a depth edge, a repeated texture); every weight is scaled by 1 - outlier_p.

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
    n_chunks = (D + _CHUNK - 1) // _CHUNK
    masks = np.empty(n_chunks, dtype=np.int64)
    starts = np.empty(n_chunks, dtype=np.int64)
    selecting = uniq_ratio > 0.0 or max_best > 0.0
    out_d[:, :K] = np.nan  # the unused slots, all at once (a curve's own stores took longer)
    out_w[:, :K] = 0.0
    out_m[:, :K] = np.nan
    for i in range(N):
        npk = 0
        cmin = np.inf
        tested = False
        if D >= _CHUNK:  # the peaks of _CHUNK positions at a time, as bit masks
            nch = 0
            k0 = 0
            done = 0
            count = 0
            low = np.float32(np.inf)
            while k0 < D:
                if k0 + _CHUNK > D:
                    k0 = D - _CHUNK  # overlaps the chunk before: its lanes are shifted out below
                m = _peak_mask(curves, i, k0, D)
                masks[nch] = m
                starts[nch] = k0
                count += _bit_count(m >> (done - k0))
                v = _masked_min(curves, i, k0, m)  # a lane seen twice changes no minimum
                low = v if v < low else low
                nch += 1
                done = k0 + _CHUNK
                k0 += _CHUNK
            if count == 0:
                out_npeaks[i] = 0
                continue
            cmin = float(low)
            if selecting:
                # the selection from the masks, before any peak is listed: most curves fail it
                drop = max_best > 0.0 and cmin > max_best
                if not drop and uniq_ratio > 0.0:
                    kb = -1  # the first position of the lowest peak
                    for ch in range(nch):
                        e = _equal_mask(curves, i, starts[ch], low) & masks[ch]
                        if e:
                            kb = starts[ch] + _lowest_bit(e)
                            break
                    m2 = np.float32(np.inf)
                    for ch in range(nch):
                        far = masks[ch] & ~_band_bits(starts[ch], kb, merge_px)
                        v = _masked_min(curves, i, starts[ch], far)
                        m2 = v if v < m2 else m2
                    drop = not (m2 >= uniq_ratio * cmin + uniq_margin)
                if drop:
                    out_npeaks[i] = count
                    kept[i] = -1
                    continue
                tested = True
            # with min_p > 0, only the peaks that can get a weight are listed (see below): a
            # float32 bound a little above the exact test's, which the listed peaks then pass
            # (curves from the correlator are >= 0; other values are listed whole)
            live = np.float32(np.inf)
            if min_p > 0.0 and cmin >= 0.0:
                cs = cscale * (cmin + rel_offset) if rel_offset > 0.0 else cscale
                if cs > 0.0:
                    live = np.float32((cmin + 40.0 * cs) * (1.0 + 1e-6) + 1e-30)
            done = 0
            for ch in range(nch):
                k0 = starts[ch]
                m = masks[ch]
                if live < np.inf:
                    m &= _less_mask(curves, i, k0, live)
                m >>= done - k0
                while m:
                    b = _lowest_bit(m)
                    m &= m - 1
                    k = done + b
                    pk[npk] = k
                    pv[npk] = curves[i, k]
                    npk += 1
                done = k0 + _CHUNK
        else:
            # branch-free: every position is written, and the count moves on only past a peak
            for k in range(D):
                v = curves[i, k]
                lv = curves[i, k - 1] if k > 0 else np.float32(np.nan)
                rv = curves[i, k + 1] if k < D - 1 else np.float32(np.nan)
                is_peak = (v == v) & ((lv != lv) | (v < lv)) & ((rv != rv) | (v <= rv))
                pk[npk] = k
                pv[npk] = v
                npk += 1 if is_peak else 0
                cmin = v if (is_peak & (v < cmin)) else cmin
            count = npk
        out_npeaks[i] = count  # every peak, listed or not
        if npk == 0:
            continue
        if not tested and max_best > 0.0 and cmin > max_best:
            kept[i] = -1
            continue
        if not tested and uniq_ratio > 0.0:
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
        if min_p > 0.0:
            # A peak with z >= 40 (below) has p_rel 0: it adds nothing to the total or to the peak
            # it merges into, and its own entry comes after every positive one and is never kept
            # (w = 0 < min_p). Only the others are weighed (the same hypotheses, less sorting).
            n_live = 0
            for o in range(npk):
                if (pv[o] - cmin) / cs < 40.0:
                    pk[n_live] = pk[o]
                    pv[n_live] = pv[o]
                    n_live += 1
            npk = n_live
        total = 0.0
        # the (few) peaks in order of measure, ties in position order (a stable argsort): each
        # peak's rank counted without branches (an insertion sort's mispredicted branches took
        # longer), no allocation per curve
        for o in range(npk):
            v = pv[o]
            r = 0
            for q in range(npk):
                u = pv[q]
                r += 1 if (u < v) | ((u == v) & (q < o)) else 0
            order[r] = o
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
            w = acc_w[a] / total * (1.0 - outlier_p)
            if w < min_p:
                break
            bestv = acc_v[a]
            out_d[i, nsel] = _subpixel_d(curves, i, acc_k[a], bestv, d_lo, subpixel)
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


@intrinsic
def _column_chunk(typingctx, src, dst, colq, xs, y0, ws, base, c, t0):
    """colq[c, t0 + m] = sum over r < ws of (src[y0 + r, xs] - dst[y0 + r, base + t0 + m])^2,
    m < _CHUNK, in float32, rows in order (the scalar loop's sum, fused multiply-adds)."""
    _require_rows(src, dst, colq)
    i8 = types.int64
    sig = types.void(src, dst, colq, i8, i8, i8, i8, i8, i8)

    def codegen(context, builder, signature, args):
        from numba.core import cgutils

        s_ty, d_ty, q_ty = signature.args[:3]
        sa = context.make_array(s_ty)(context, builder, args[0])
        da = context.make_array(d_ty)(context, builder, args[1])
        qa = context.make_array(q_ty)(context, builder, args[2])
        _, _, _, xs, y0, ws, base, c, t0 = args
        f32 = ir.FloatType()
        vec = ir.VectorType(f32, _CHUNK)
        fma = _vec_intrinsic(builder, f"llvm.fma.v{_CHUNK}f32", vec, 3)
        acc = cgutils.alloca_once(builder, vec)
        builder.store(ir.Constant(vec, [0.0] * _CHUNK), acc)
        col = builder.add(base, t0)
        with cgutils.for_range(builder, ws) as loop:
            y = builder.add(y0, loop.index)
            sp = cgutils.get_item_pointer(context, builder, s_ty, sa, [y, xs])
            dp = cgutils.get_item_pointer(context, builder, d_ty, da, [y, col])
            dv = builder.load(builder.bitcast(dp, vec.as_pointer()), align=4)
            v = builder.fsub(_splat(builder, builder.load(sp), _CHUNK), dv)
            builder.store(builder.call(fma, [v, v, builder.load(acc)]), acc)
        qp = cgutils.get_item_pointer(context, builder, q_ty, qa, [c, t0])
        builder.store(builder.load(acc), builder.bitcast(qp, vec.as_pointer()), align=4)
        return context.get_dummy_value()

    return sig, codegen


def _finish_chunk(context, builder, o_ty, oa_, s_ty, st_, b, sd, e, thr, inv_n, first, sign, t_lo,
                  t0, n_d, i, state_at=(), track=None):  # fmt: skip
    """The end of a chunk (codegen): from each candidate's lowest measure b (inf: none), its dst
    window's sum sd (NaN: unknown) and the feature's window sum minus it, e: the pre-rejection,
    the values (NaN where none), their store in out[i] in k order, the running lowest per lane in
    state (state[*state_at] when given: one feature's of several), and the counts
    (rejected << 32) | computed over the lanes m >= first."""
    from numba.core import cgutils

    L = _CHUNK
    f32, i32, i64 = ir.FloatType(), ir.IntType(32), ir.IntType(64)
    vec = ir.VectorType(f32, L)
    fabs = _vec_intrinsic(builder, f"llvm.fabs.v{L}f32", vec, 1)
    zero = ir.Constant(vec, [0.0] * L)
    inf = ir.Constant(vec, [float("inf")] * L)

    def splat(v):
        return _splat(builder, v, L)

    def vptr(aty, ary, inds, ety):
        p_ = cgutils.get_item_pointer(context, builder, aty, ary, inds)
        return builder.bitcast(p_, ir.VectorType(ety, L).as_pointer())

    known = builder.fcmp_ordered("==", sd, sd)
    thr_on = builder.fcmp_ordered(">", thr, ir.Constant(f32, 0.0))
    rej = builder.and_(
        builder.and_(known, _bool_vec(builder, thr_on, L)),
        builder.fcmp_ordered(">", builder.call(fabs, [e]), splat(thr)),
    )
    ok = builder.and_(builder.and_(known, builder.not_(rej)), builder.fcmp_ordered("!=", b, inf))
    val = builder.fmul(builder.select(builder.fcmp_ordered(">", b, zero), b, zero), splat(inv_n))
    nan = ir.Constant(vec, [float("nan")] * L)
    vals = builder.select(ok, val, nan)
    # lanes counted here: m >= first
    lane = ir.Constant(ir.VectorType(i64, L), list(range(L)))
    fresh = builder.icmp_signed(">=", lane, _splat(builder, first, L))
    ctpop = builder.module.declare_intrinsic("llvm.ctpop", [ir.IntType(L)])
    n_rej = builder.call(ctpop, [builder.bitcast(builder.and_(rej, fresh), ir.IntType(L))])
    n_ok = builder.call(ctpop, [builder.bitcast(builder.and_(ok, fresh), ir.IntType(L))])
    # k of each lane, and the store in k order
    up = builder.icmp_signed(">", sign, ir.Constant(i64, 0))
    k_up = builder.add(t_lo, t0)
    k_dn = builder.sub(builder.sub(builder.sub(n_d, ir.Constant(i64, 1)), t_lo), t0)
    kf = builder.select(
        _bool_vec(builder, up, L),
        builder.add(_splat(builder, k_up, L), lane),
        builder.sub(_splat(builder, k_dn, L), lane),
    )
    rev = builder.shuffle_vector(
        vals, vals, ir.Constant(ir.VectorType(i32, L), list(range(L - 1, -1, -1)))
    )
    pos = builder.select(up, k_up, builder.sub(k_dn, ir.Constant(i64, L - 1)))
    builder.store(builder.select(up, vals, rev), vptr(o_ty, oa_, [i, pos], f32), align=4)
    # running lowest per lane (NaN never wins; ties to the lower k), where it is kept (track:
    # an i1, None: always)
    with builder.if_then(track if track is not None else ir.Constant(ir.IntType(1), 1)):
        kfl = builder.sitofp(kf, vec)
        bvp = vptr(s_ty, st_, [*state_at, ir.Constant(i64, 0), ir.Constant(i64, 0)], f32)
        bkp = vptr(s_ty, st_, [*state_at, ir.Constant(i64, 1), ir.Constant(i64, 0)], f32)
        bv = builder.load(bvp, align=4)
        bk = builder.load(bkp, align=4)
        lower = builder.fcmp_ordered("<", kfl, bk)
        win = builder.or_(
            builder.fcmp_ordered("<", vals, bv),
            builder.and_(builder.fcmp_ordered("==", vals, bv), lower),
        )
        builder.store(builder.select(win, vals, bv), bvp, align=4)
        builder.store(builder.select(win, kfl, bk), bkp, align=4)
    res = builder.or_(
        builder.shl(builder.zext(n_rej, i64), ir.Constant(i64, 32)), builder.zext(n_ok, i64)
    )
    return res


@intrinsic
def _centred_chunk(
    typingctx, src, dst, sum_dst, out, state, x, y, h, xs0, t0, i, n_d, t_lo, sign, sa, thr,
    inv_n, adjusted, first,
):  # fmt: skip
    """match_curves_strip's whole work for candidates t0 .. t0 + _CHUNK - 1 of a centred window
    (no shift), in vectors: each candidate's (2h+1)^2 squared differences summed per window column
    over the rows and then over the columns (the strip loop's order), the means adjustment, the
    pre-rejection and unknown windows (NaN), the values written to out[i] (in k order), and the
    running lowest value per lane in state (rows 0: value, 1: its k, as float32; ties to the lower
    k). Returns (rejected << 32) | computed over the lanes m >= first (the others were counted by
    an earlier, overlapping chunk)."""
    _require_rows(src, dst, sum_dst, out, state)
    i8, f4 = types.int64, types.float32
    sig = types.int64(src, dst, sum_dst, out, state, i8, i8, i8, i8, i8, i8, i8, i8, i8, f4, f4,
                      f4, types.boolean, i8)  # fmt: skip

    def codegen(context, builder, signature, args):
        from numba.core import cgutils

        tys = signature.args
        arrs = [context.make_array(tys[k])(context, builder, args[k]) for k in range(5)]
        sa_, da_, ua_, oa_, st_ = arrs
        (x, y, h, xs0, t0, i, n_d, t_lo, sign, sa, thr, inv_n, adjusted, first) = args[5:]
        L = _CHUNK
        f32, i64 = ir.FloatType(), ir.IntType(64)
        vec = ir.VectorType(f32, L)
        fma = _vec_intrinsic(builder, f"llvm.fma.v{L}f32", vec, 3)

        def splat(v):
            return _splat(builder, v, L)

        def vptr(aty, ary, inds, ety):
            p_ = cgutils.get_item_pointer(context, builder, aty, ary, inds)
            return builder.bitcast(p_, ir.VectorType(ety, L).as_pointer())

        ws = builder.add(builder.add(h, h), ir.Constant(i64, 1))
        y0 = builder.sub(y, h)
        x0 = builder.sub(x, h)
        col0 = builder.add(builder.sub(xs0, h), t0)
        zero = ir.Constant(vec, [0.0] * L)
        ac = cgutils.alloca_once(builder, vec)
        builder.store(zero, ac)
        acc = cgutils.alloca_once(builder, vec)
        with cgutils.for_range(builder, ws) as lc:
            builder.store(zero, acc)
            xs = builder.add(x0, lc.index)
            col = builder.add(col0, lc.index)
            with cgutils.for_range(builder, ws) as lr:
                yr = builder.add(y0, lr.index)
                sp = cgutils.get_item_pointer(context, builder, tys[0], sa_, [yr, xs])
                dv = builder.load(vptr(tys[1], da_, [yr, col], f32), align=4)
                v = builder.fsub(splat(builder.load(sp)), dv)
                builder.store(builder.call(fma, [v, v, builder.load(acc)]), acc)
            builder.store(builder.fadd(builder.load(ac), builder.load(acc)), ac)
        a = builder.load(ac)
        # the dst windows' sums (float32 or float64 arrays)
        sty = context.get_data_type(tys[2].dtype)
        sd = builder.load(vptr(tys[2], ua_, [y, builder.add(xs0, t0)], sty), align=4)
        if sty != f32:
            sd = builder.fptrunc(sd, vec)
        e = builder.fsub(splat(sa), sd)
        adj = builder.fsub(a, builder.fmul(builder.fmul(e, e), splat(inv_n)))
        m_ = builder.select(_bool_vec(builder, adjusted, L), adj, a)
        inf = ir.Constant(vec, [float("inf")] * L)
        b = builder.select(builder.fcmp_ordered("<", m_, inf), m_, inf)
        return _finish_chunk(
            context, builder, tys[3], oa_, tys[4], st_, b, sd, e, thr, inv_n, first, sign, t_lo,
            t0, n_d, i,
        )  # fmt: skip

    return sig, codegen


@intrinsic
def _shifted_chunk(
    typingctx, colq, sum_src, sum_dst, out, state, x, y, sx, ws, xs0, t0, i, n_d, t_lo, sign, sa,
    thr, inv_n, adjusted, slide, first,
):  # fmt: skip
    """_centred_chunk for windows shifted by -sx .. sx columns, from the column sums colq: each
    shift's window sum (with slide, from the one before: one column in, one out; otherwise its
    ws columns in order), its means adjustment, the lowest over the shifts, then the same end."""
    _require_rows(colq, sum_src, sum_dst, out, state)
    i8, f4 = types.int64, types.float32
    sig = types.int64(colq, sum_src, sum_dst, out, state, i8, i8, i8, i8, i8, i8, i8, i8, i8, i8,
                      f4, f4, f4, types.boolean, types.boolean, i8)  # fmt: skip

    def codegen(context, builder, signature, args):
        from numba.core import cgutils

        tys = signature.args
        qa_, ea_, ua_, oa_, st_ = [
            context.make_array(tys[k])(context, builder, args[k]) for k in range(5)
        ]
        (x, y, sx, ws, xs0, t0, i, n_d, t_lo, sign, sa, thr, inv_n, adjusted, slide, first) = args[
            5:
        ]
        L = _CHUNK
        f32, i64 = ir.FloatType(), ir.IntType(64)
        vec = ir.VectorType(f32, L)
        one = ir.Constant(i64, 1)

        def vload(aty, ary, inds, ety):
            p_ = cgutils.get_item_pointer(context, builder, aty, ary, inds)
            v = builder.load(builder.bitcast(p_, ir.VectorType(ety, L).as_pointer()), align=4)
            return v if ety == f32 else builder.fptrunc(v, vec)

        def sload(aty, ary, inds):
            v = builder.load(cgutils.get_item_pointer(context, builder, aty, ary, inds))
            return v if v.type == f32 else builder.fptrunc(v, f32)

        qt, et, ut = tys[0], tys[1], tys[2]
        uty = context.get_data_type(ut.dtype)
        inf = ir.Constant(vec, [float("inf")] * L)
        ac = cgutils.alloca_once(builder, vec)
        bst = cgutils.alloca_once(builder, vec)
        builder.store(inf, bst)
        sliding = _as_i1(builder, slide)
        adj_on = _bool_vec(builder, adjusted, L)
        n_ox = builder.add(builder.add(sx, sx), one)
        with cgutils.for_range(builder, n_ox) as lo_:
            ox = lo_.index
            cond = builder.and_(sliding, builder.icmp_signed(">", ox, ir.Constant(i64, 0)))
            with builder.if_else(cond) as (then, otherwise):
                with then:  # one column in, one out
                    cin = vload(qt, qa_, [builder.sub(builder.add(ox, ws), one), t0], f32)
                    cout = vload(qt, qa_, [builder.sub(ox, one), t0], f32)
                    builder.store(builder.fadd(builder.load(ac), builder.fsub(cin, cout)), ac)
                with otherwise:
                    builder.store(ir.Constant(vec, [0.0] * L), ac)
                    with cgutils.for_range(builder, ws) as lc:
                        cq = vload(qt, qa_, [builder.add(ox, lc.index), t0], f32)
                        builder.store(builder.fadd(builder.load(ac), cq), ac)
            a = builder.load(ac)
            shift = builder.sub(ox, sx)
            ea = sload(et, ea_, [y, builder.add(x, shift)])
            sd = vload(ut, ua_, [y, builder.add(builder.add(xs0, shift), t0)], uty)
            e = builder.fsub(_splat(builder, ea, L), sd)
            adj = builder.fsub(a, builder.fmul(builder.fmul(e, e), _splat(builder, inv_n, L)))
            m_ = builder.select(adj_on, adj, a)
            b = builder.load(bst)
            builder.store(builder.select(builder.fcmp_ordered("<", m_, b), m_, b), bst)
        sd_c = vload(ut, ua_, [y, builder.add(xs0, t0)], uty)
        e_c = builder.fsub(_splat(builder, sa, L), sd_c)
        return _finish_chunk(
            context, builder, tys[3], oa_, tys[4], st_, builder.load(bst), sd_c, e_c, thr, inv_n,
            first, sign, t_lo, t0, n_d, i,
        )  # fmt: skip

    return sig, codegen


class _WindowCode:
    """Codegen shared by the unrolled chunks: the window columns' sums over the rows (each in its
    own vector register) and each candidate's lowest measure over the shifts, for one window size
    h and shift sx, reading the arrays src, dst, sum_src, sum_dst (numba structs ar, types tys)."""

    def __init__(self, context, builder, tys, ar, h, sx, adjusted, inv_n):
        self.context, self.builder, self.tys, self.ar = context, builder, tys, ar
        self.h, self.sx, self.ws, self.rx = h, sx, 2 * h + 1, h + sx
        self.cols = 2 * (h + sx) + 1
        L = _CHUNK
        self.f32, self.i64 = ir.FloatType(), ir.IntType(64)
        self.vec = ir.VectorType(self.f32, L)
        self.fma = _vec_intrinsic(builder, f"llvm.fma.v{L}f32", self.vec, 3)
        self.zero = ir.Constant(self.vec, [0.0] * L)
        self.inf = ir.Constant(self.vec, [float("inf")] * L)
        self.adj_on = _bool_vec(builder, adjusted, L)
        self.inv = _splat(builder, inv_n, L)

    def const(self, v):
        return ir.Constant(self.i64, v)

    def vload(self, k, inds):
        from numba.core import cgutils

        aty = self.tys[k]
        p_ = cgutils.get_item_pointer(self.context, self.builder, aty, self.ar[k], inds)
        ety = self.context.get_data_type(aty.dtype)
        v = self.builder.load(
            self.builder.bitcast(p_, ir.VectorType(ety, _CHUNK).as_pointer()), align=4
        )
        return v if ety == self.f32 else self.builder.fptrunc(v, self.vec)

    def sload(self, k, inds):
        from numba.core import cgutils

        p_ = cgutils.get_item_pointer(self.context, self.builder, self.tys[k], self.ar[k], inds)
        v = self.builder.load(p_)
        return v if v.type == self.f32 else self.builder.fptrunc(v, self.f32)

    def columns(self, x, y, xs0, t0, which):
        """{c: the sum over the window rows of (src[., x - rx + c] - dst[., xs0 - rx + t0 + c + t])^2
        for the chunk's candidates t} for the column indices c in which."""
        b, h = self.builder, self.h
        acc = {c: self.zero for c in which}
        base = b.add(b.sub(xs0, self.const(self.rx)), t0)
        xl = b.sub(x, self.const(self.rx))
        for r in range(self.ws):
            yr = b.add(y, self.const(r - h))
            for c in which:
                sv = _splat(b, self.sload(0, [yr, b.add(xl, self.const(c))]), _CHUNK)
                dv = self.vload(1, [yr, b.add(base, self.const(c))])
                v = b.fsub(sv, dv)
                acc[c] = b.call(self.fma, [v, v, acc[c]])
        return acc

    def lowest_over_shifts(self, acc, x, y, xs0, t0):
        """Each candidate's lowest measure over the shifted windows, from the column sums acc."""
        b = self.builder
        bst = self.inf
        # each window's column total from sums of 2 and 4 columns shared between the shifts
        pair = {c: b.fadd(acc[c], acc[c + 1]) for c in range(self.cols - 1)}
        quad = {c: b.fadd(pair[c], pair[c + 2]) for c in range(self.cols - 3)}
        for ox in range(2 * self.sx + 1):
            a = None
            c = ox
            while c + 4 <= ox + self.ws:
                a = quad[c] if a is None else b.fadd(a, quad[c])
                c += 4
            while c < ox + self.ws:
                a = acc[c] if a is None else b.fadd(a, acc[c])
                c += 1
            shift = self.const(ox - self.sx)
            ea = _splat(b, self.sload(2, [y, b.add(x, shift)]), _CHUNK)
            sd = self.vload(3, [y, b.add(b.add(xs0, shift), t0)])
            e = b.fsub(ea, sd)
            m_ = b.select(self.adj_on, b.fsub(a, b.fmul(b.fmul(e, e), self.inv)), a)
            bst = b.select(b.fcmp_ordered("<", m_, bst), m_, bst)
        return bst


def _make_window_chunk(h, sx):
    """_centred_chunk / _shifted_chunk for one window size and shift, unrolled: each window
    column's sum over the rows stays in its own vector register (no column sums in memory), and
    each shifted window is summed from them directly (what sliding gives for integer images)."""
    cols = 2 * (h + sx) + 1

    @intrinsic
    def window_chunk(
        typingctx, src, dst, sum_src, sum_dst, out, state, x, y, xs0, t0, i, n_d, t_lo, sign, sa,
        thr, inv_n, adjusted, first, track,
    ):  # fmt: skip
        _require_rows(src, dst, sum_src, sum_dst, out, state)
        i8, f4 = types.int64, types.float32
        sig = types.int64(src, dst, sum_src, sum_dst, out, state, i8, i8, i8, i8, i8, i8, i8, i8,
                          f4, f4, f4, types.boolean, i8, types.boolean)  # fmt: skip

        def codegen(context, builder, signature, args):
            from numba.core import cgutils

            tys = signature.args
            ar = [context.make_array(tys[k])(context, builder, args[k]) for k in range(6)]
            (x, y, xs0, t0, i, n_d, t_lo, sign, sa, thr, inv_n, adjusted, first) = args[6:19]
            track = _as_i1(builder, args[19])
            code = _WindowCode(context, builder, tys, ar, h, sx, adjusted, inv_n)
            L = _CHUNK
            f32, i64 = ir.FloatType(), ir.IntType(64)
            vec = ir.VectorType(f32, L)

            def window(bst, sd_c, e_c):
                return _finish_chunk(
                    context, builder, tys[4], ar[4], tys[5], ar[5], bst, sd_c, e_c, thr, inv_n,
                    first, sign, t_lo, t0, n_d, i, track=track,
                )  # fmt: skip

            # The pre-rejection first: a chunk whose candidates are all rejected or unknown has
            # nothing to compute (its values are NaN), only counts.
            sd_c = code.vload(3, [y, builder.add(xs0, t0)])
            e_c = builder.fsub(_splat(builder, sa, L), sd_c)
            known = builder.fcmp_ordered("==", sd_c, sd_c)
            thr_on = _bool_vec(builder, builder.fcmp_ordered(">", thr, ir.Constant(f32, 0.0)), L)
            fabs = _vec_intrinsic(builder, f"llvm.fabs.v{L}f32", vec, 1)
            rej = builder.and_(
                builder.and_(known, thr_on),
                builder.fcmp_ordered(">", builder.call(fabs, [e_c]), _splat(builder, thr, L)),
            )
            live = builder.and_(known, builder.not_(rej))
            any_live = builder.icmp_unsigned(
                "!=", builder.bitcast(live, ir.IntType(L)), ir.Constant(ir.IntType(L), 0)
            )
            result = cgutils.alloca_once(builder, i64)
            with builder.if_else(any_live, likely=True) as (then, otherwise):
                with then:
                    acc = code.columns(x, y, xs0, t0, range(cols))
                    bst = code.lowest_over_shifts(acc, x, y, xs0, t0)
                    builder.store(window(bst, sd_c, e_c), result)
                with otherwise:
                    lane = ir.Constant(ir.VectorType(i64, L), list(range(L)))
                    fresh = builder.icmp_signed(">=", lane, _splat(builder, first, L))
                    ctpop = builder.module.declare_intrinsic("llvm.ctpop", [ir.IntType(L)])
                    n_rej = builder.call(
                        ctpop, [builder.bitcast(builder.and_(rej, fresh), ir.IntType(L))]
                    )
                    builder.store(builder.shl(builder.zext(n_rej, i64), code.const(32)), result)
                    # the chunk's values NaN (out[i] is not filled beforehand)
                    up = builder.icmp_signed(">", sign, code.const(0))
                    k_up = builder.add(t_lo, t0)
                    k_dn = builder.sub(builder.sub(builder.sub(n_d, code.const(1)), t_lo), t0)
                    pos = builder.select(up, k_up, builder.sub(k_dn, code.const(L - 1)))
                    p_ = cgutils.get_item_pointer(context, builder, tys[4], ar[4], [i, pos])
                    builder.store(
                        ir.Constant(vec, [float("nan")] * L),
                        builder.bitcast(p_, vec.as_pointer()),
                        align=4,
                    )
            return builder.load(result)

        return sig, codegen

    return window_chunk


# Features of one row spaced by one or two interest windows (4 or 8 px at the default) share
# most window columns at the same candidates: feature k + 1's column c is feature k's c + step.
_RUN_STEP = 4


def _make_window_run(h, sx, n):
    """_make_window_chunk's chunk for n features of one row (out rows i .. i + n - 1, state[k]
    feature k's running lowest), feature k + 1 lying _RUN_STEP px right of feature k, or twice
    that where bit k + 1 of `wide` is set: each feature adds only the window columns the one
    before lacks, the others are that one's registers. Every chunk is computed (no all-rejected
    shortcut: its values and counts come out the same). Same values."""
    cols = 2 * (h + sx) + 1
    step = _RUN_STEP

    @intrinsic
    def window_run(
        typingctx, src, dst, sum_src, sum_dst, out, state, x, y, xs0, t0, i, n_d, t_lo, sign,
        thr, inv_n, adjusted, first, wide, track,
    ):  # fmt: skip
        _require_rows(src, dst, sum_src, sum_dst, out, state)
        i8, f4 = types.int64, types.float32
        sig = types.int64(src, dst, sum_src, sum_dst, out, state, i8, i8, i8, i8, i8, i8, i8, i8,
                          f4, f4, types.boolean, i8, i8, types.boolean)  # fmt: skip

        def codegen(context, builder, signature, args):
            tys = signature.args
            ar = [context.make_array(tys[k])(context, builder, args[k]) for k in range(6)]
            (x, y, xs0, t0, i, n_d, t_lo, sign, thr, inv_n, adjusted, first, wide) = args[6:19]
            track = _as_i1(builder, args[19])
            code = _WindowCode(context, builder, tys, ar, h, sx, adjusted, inv_n)
            total = code.const(0)
            xk, xs0k = x, xs0
            acc = code.columns(xk, y, xs0k, t0, range(cols))
            for k in range(n):
                if k > 0:
                    bit = builder.and_(builder.lshr(wide, code.const(k)), code.const(1))
                    two = builder.icmp_unsigned("!=", bit, code.const(0))
                    off = builder.select(two, code.const(2 * step), code.const(step))
                    xk = builder.add(xk, off)
                    xs0k = builder.add(xs0k, off)
                    # columns the one before holds at c + step (and, two steps over, at c + 2 step)
                    nxt = {
                        c: builder.select(two, acc[c + 2 * step], acc[c + step])
                        for c in range(cols - 2 * step)
                    }
                    middle = range(cols - 2 * step, cols - step)
                    with builder.if_else(two) as (then, otherwise):
                        with then:
                            fresh = code.columns(xk, y, xs0k, t0, middle)
                            then_end = builder.block
                        with otherwise:
                            else_end = builder.block
                    for c in middle:
                        phi = builder.phi(code.vec)
                        phi.add_incoming(fresh[c], then_end)
                        phi.add_incoming(acc[c + step], else_end)
                        nxt[c] = phi
                    nxt.update(code.columns(xk, y, xs0k, t0, range(cols - step, cols)))
                    acc = nxt
                bst = code.lowest_over_shifts(acc, xk, y, xs0k, t0)
                sd_c = code.vload(3, [y, builder.add(xs0k, t0)])
                sa = code.sload(2, [y, xk])
                e_c = builder.fsub(_splat(builder, sa, _CHUNK), sd_c)
                res = _finish_chunk(
                    context, builder, tys[4], ar[4], tys[5], ar[5], bst, sd_c, e_c, thr, inv_n,
                    first, sign, t_lo, t0, n_d, builder.add(i, code.const(k)),
                    state_at=(code.const(k),), track=track,
                )  # fmt: skip
                total = builder.add(total, res)
            return total

        return sig, codegen

    return window_run


# 7 x 7 windows centred (the pipeline's) and shifted by up to 3 columns; 9 x 9 windows centred
# (the back-check's) and shifted by up to 4 columns (the stereo service's defaults)
_window_chunk_3_0 = _make_window_chunk(3, 0)
_window_chunk_3_3 = _make_window_chunk(3, 3)
_window_chunk_4_0 = _make_window_chunk(4, 0)
_window_chunk_4_4 = _make_window_chunk(4, 4)
# runs of 2 .. 4 features of the defaults' 9 x 9 windows: shifted (the search), centred (the
# back-check, whose start pixels keep the features' spacing where their disparities agree)
_window_run_4_0_2 = _make_window_run(4, 0, 2)
_window_run_4_0_3 = _make_window_run(4, 0, 3)
_window_run_4_0_4 = _make_window_run(4, 0, 4)
_window_run_4_4_2 = _make_window_run(4, 4, 2)
_window_run_4_4_3 = _make_window_run(4, 4, 3)
_window_run_4_4_4 = _make_window_run(4, 4, 4)
_RUN_MAX = 4


@intrinsic
def _lowest_lane(typingctx, state):
    """The k of the lowest value over the chunk lanes' running lowest (state rows 0: value, NaN
    never lowest; 1: its k as float32; ties: the lower k), or -1 when no lane has a value."""
    _require_rows(state)
    sig = types.int64(state)

    def codegen(context, builder, signature, args):
        from numba.core import cgutils

        ty = signature.args[0]
        ary = context.make_array(ty)(context, builder, args[0])
        L = _CHUNK
        f32, i64 = ir.FloatType(), ir.IntType(64)
        vec = ir.VectorType(f32, L)
        inf_v = ir.Constant(vec, [float("inf")] * L)

        def row(r):
            p_ = cgutils.get_item_pointer(
                context, builder, ty, ary, [ir.Constant(i64, r), ir.Constant(i64, 0)]
            )
            return builder.load(builder.bitcast(p_, vec.as_pointer()), align=4)

        v = row(0)
        v = builder.select(builder.fcmp_ordered("==", v, v), v, inf_v)
        low = _lowest_of(builder, v)
        at_low = builder.fcmp_ordered("==", v, _splat(builder, low, L))
        k = _lowest_of(builder, builder.select(at_low, row(1), inf_v))
        none = builder.fcmp_ordered("==", low, ir.Constant(f32, float("inf")))
        return builder.select(none, ir.Constant(i64, -1), builder.fptosi(k, i64))

    return sig, codegen


@njit(cache=True, inline="always")
def _column_sums_chunked(src, dst, x, y, h, rx, cols, xs0, nt, colq):
    """colq[c, t] for t < nt (>= _CHUNK), _CHUNK candidates at a time; the last chunk ends at nt,
    overlapping the one before it (each value is computed whole, so twice gives the same)."""
    ws = 2 * h + 1
    for c in range(cols):
        t0 = 0
        while t0 < nt:
            if t0 + _CHUNK > nt:
                t0 = nt - _CHUNK
            _column_chunk(src, dst, colq, x - rx + c, y - h, ws, xs0 - rx + c, c, t0)
            t0 += _CHUNK


# no "reassoc": the optimiser would order a run member's sums and a lone feature's differently
@njit(cache=True, fastmath={"contract", "arcp", "nsz"})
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
    runs=True,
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
    disparity curve_argmin gives; in a separate pass: read back here, right after the vector
    stores, the values cost more, 0.87 -> 0.91 ms for the office pair's back-check).

    slide=True: each shifted window's sum from the previous one (one column in, one out) rather
    than from its 2h+1 columns, for every feature whose windows hold no unknown pixel (all the box
    sums of its shifted windows finite: a NaN column would poison the running sum); the others
    are summed directly. Same values (exact for integer images).

    runs=True: consecutive features of one row spaced _RUN_STEP or twice that apart, each with its
    whole search inside the image, go through the 9 x 9 window's chunks (shifted by 4 or centred)
    up to _RUN_MAX together (_make_window_run: each shares the one before's window columns). Same
    values.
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
    state = np.empty((2, _CHUNK), dtype=np.float32)  # _centred_chunk's lowest value per lane
    state_run = np.empty((_RUN_MAX, 2, _CHUNK), dtype=np.float32)  # the same, per run member
    skip_to = 0  # the features before it went through a run
    track = best_k is not None  # the chunks keep each lane's running lowest
    thr = np.float32(thr_sum)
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
        vector = nt >= _CHUNK
        # the unrolled sizes' chunks sum their window columns themselves; the others read colq
        unrolled = vector and (h == 3 or h == 4) and (sx == 0 or sx == h)
        if not (unrolled and t_lo == 0 and nt == n_d):  # else its chunks write every position
            out[i, :] = np.nan
        n_run = 1
        wide = 0  # bit j: run member j lies two steps right of member j - 1
        if runs and vector and h == 4 and (sx == 4 or sx == 0) and t_lo == 0 and nt == n_d:
            xr = x
            while n_run < _RUN_MAX and i + n_run < px.shape[0]:
                dx = px[i + n_run] - xr
                if not (
                    py[i + n_run] == y
                    and (dx == _RUN_STEP or dx == 2 * _RUN_STEP)
                    and xr + dx < src.shape[1] - rx
                    and W - rx - (x0 + xr + dx - x) >= n_d
                    and not math.isnan(sum_src[y, xr + dx])
                ):
                    break
                if dx == 2 * _RUN_STEP:
                    wide |= 1 << n_run
                xr += dx
                n_run += 1
        if n_run > 1:
            if track:  # else the chunks' running lowest is never read
                for j in range(n_run):
                    for m in range(_CHUNK):
                        state_run[j, 0, m] = np.inf
                        state_run[j, 1, m] = -1.0
            t0 = 0
            counted = 0
            while t0 < nt:
                if t0 + _CHUNK > nt:
                    t0 = nt - _CHUNK
                first = counted - t0
                if sx == 0 and n_run == 2:
                    r = _window_run_4_0_2(
                        src, dst, sum_src, sum_dst, out, state_run, x, y, xs0, t0, i, n_d, t_lo,
                        sign, thr, inv_n, adjusted, first, wide, track,
                    )  # fmt: skip
                elif sx == 0 and n_run == 3:
                    r = _window_run_4_0_3(
                        src, dst, sum_src, sum_dst, out, state_run, x, y, xs0, t0, i, n_d, t_lo,
                        sign, thr, inv_n, adjusted, first, wide, track,
                    )  # fmt: skip
                elif sx == 0:
                    r = _window_run_4_0_4(
                        src, dst, sum_src, sum_dst, out, state_run, x, y, xs0, t0, i, n_d, t_lo,
                        sign, thr, inv_n, adjusted, first, wide, track,
                    )  # fmt: skip
                elif n_run == 2:
                    r = _window_run_4_4_2(
                        src, dst, sum_src, sum_dst, out, state_run, x, y, xs0, t0, i, n_d, t_lo,
                        sign, thr, inv_n, adjusted, first, wide, track,
                    )  # fmt: skip
                elif n_run == 3:
                    r = _window_run_4_4_3(
                        src, dst, sum_src, sum_dst, out, state_run, x, y, xs0, t0, i, n_d, t_lo,
                        sign, thr, inv_n, adjusted, first, wide, track,
                    )  # fmt: skip
                else:
                    r = _window_run_4_4_4(
                        src, dst, sum_src, sum_dst, out, state_run, x, y, xs0, t0, i, n_d, t_lo,
                        sign, thr, inv_n, adjusted, first, wide, track,
                    )  # fmt: skip
                rejected += r >> 32
                computed += r & 0xFFFFFFFF
                counted = t0 + _CHUNK
                t0 += _CHUNK
            if best_k is not None:
                for j in range(n_run):
                    best_k[i + j] = _lowest_lane(state_run[j])
            skip_to = i + n_run
            continue
        if vector and not unrolled and sx > 0:
            _column_sums_chunked(src, dst, x, y, h, rx, cols, xs0, nt, colq)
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
            # _CHUNK candidates at a time, the last chunk overlapping the one before (its lanes
            # already counted are masked off): the defaults unrolled, other sizes in general chunks
            if track:
                for m in range(_CHUNK):
                    state[0, m] = np.inf
                    state[1, m] = -1.0
            t0 = 0
            counted = 0
            while t0 < nt:
                if t0 + _CHUNK > nt:
                    t0 = nt - _CHUNK
                first = counted - t0
                if h == 3 and sx == 0:
                    r = _window_chunk_3_0(
                        src, dst, sum_src, sum_dst, out, state, x, y, xs0, t0, i, n_d, t_lo,
                        sign, sa, thr, inv_n, adjusted, first, track,
                    )  # fmt: skip
                elif h == 3 and sx == 3:
                    r = _window_chunk_3_3(
                        src, dst, sum_src, sum_dst, out, state, x, y, xs0, t0, i, n_d, t_lo,
                        sign, sa, thr, inv_n, adjusted, first, track,
                    )  # fmt: skip
                elif h == 4 and sx == 0:
                    r = _window_chunk_4_0(
                        src, dst, sum_src, sum_dst, out, state, x, y, xs0, t0, i, n_d, t_lo,
                        sign, sa, thr, inv_n, adjusted, first, track,
                    )  # fmt: skip
                elif h == 4 and sx == 4:
                    r = _window_chunk_4_4(
                        src, dst, sum_src, sum_dst, out, state, x, y, xs0, t0, i, n_d, t_lo,
                        sign, sa, thr, inv_n, adjusted, first, track,
                    )  # fmt: skip
                elif sx == 0:
                    r = _centred_chunk(
                        src, dst, sum_dst, out, state, x, y, h, xs0, t0, i, n_d, t_lo, sign, sa,
                        thr, inv_n, adjusted, first,
                    )  # fmt: skip
                else:
                    r = _shifted_chunk(
                        colq, sum_src, sum_dst, out, state, x, y, sx, ws, xs0, t0, i, n_d, t_lo,
                        sign, sa, thr, inv_n, adjusted, known, first,
                    )  # fmt: skip
                rejected += r >> 32
                computed += r & 0xFFFFFFFF
                counted = t0 + _CHUNK
                t0 += _CHUNK
            if best_k is not None:
                best_k[i] = _lowest_lane(state)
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


@njit(cache=True)
def curve_argmin(curves, d_lo, subpixel, out):
    """The best (lowest) position of each match curve as a disparity (parabolic sub-pixel when
    asked and both neighbours exist); NaN for a curve with no value. The same disparity as
    extract_peaks' first hypothesis."""
    N, D = curves.shape
    for i in range(N):
        best = np.inf
        kb = -1
        for k in range(D):
            v = curves[i, k]
            if v < best:
                best = v
                kb = k
        if kb < 0:
            out[i] = np.nan
            continue
        out[i] = _subpixel_d(curves, i, kb, best, d_lo, subpixel)


@njit(cache=True)
def argmin_disparity(curves, best_k, d_lo, subpixel, out):
    """curve_argmin's disparities from positions already known (match_curves_strip's best_k)."""
    for i in range(curves.shape[0]):
        kb = best_k[i]
        if kb < 0:
            out[i] = np.nan
            continue
        out[i] = _subpixel_d(curves, i, kb, float(curves[i, kb]), d_lo, subpixel)


@njit(cache=True)
def matched_best(count, disparity):
    """The features with a hypothesis (count > 0), ascending (int64), and their best one's
    disparity (slot 0, float32): where the left-right check starts."""
    n = 0
    for i in range(count.shape[0]):
        n += 1 if count[i] > 0 else 0
    idx = np.empty(n, np.int64)
    d = np.empty(n, np.float32)
    j = 0
    for i in range(count.shape[0]):
        if count[i] > 0:
            idx[j] = i
            d[j] = disparity[i, 0]
            j += 1
    return idx, d


@njit(cache=True)
def back_check_pixels(px, idx, d_best, sign, W):
    """The left-right check's start pixels: for the features px[idx] (x, y) with best disparity
    d_best (float32), xb = x + sign * round(d_best) (numpy's round half to even), or x itself
    where that leaves the 0 .. W - 1 columns or d_best is not finite (inside False). Returns
    (xb, y, inside)."""
    n = idx.shape[0]
    xb = np.empty(n, np.int64)
    y = np.empty(n, np.int64)
    inside = np.empty(n, np.bool_)
    for j in range(n):
        x = np.int64(px[idx[j], 0])
        d = d_best[j]
        finite = abs(d) <= 1e15  # NaN and inf fail; a finite d converts without overflow
        v = x + sign * np.int64(np.round(d)) if finite else x
        ok = finite & (v >= 0) & (v < W)
        inside[j] = ok
        xb[j] = v if ok else x
        y[j] = px[idx[j], 1]
    return xb, y, inside


@njit(cache=True)
def back_check_drop(d_back, d_best, inside, tol, idx, disparity, weight, measure, count):
    """The left-right check's verdict: feature idx[j] keeps its hypotheses when inside[j] and
    |d_back[j] - d_best[j]| <= tol (NaN fails); the others' rows are cleared in place (d, m NaN,
    w 0, count 0). Returns the number dropped."""
    dropped = 0
    K = disparity.shape[1]
    for j in range(idx.shape[0]):
        if inside[j] and abs(d_back[j] - np.float64(d_best[j])) <= tol:
            continue
        i = idx[j]
        for s in range(K):
            disparity[i, s] = np.nan
            weight[i, s] = 0.0
            measure[i, s] = np.nan
        count[i] = 0
        dropped += 1
    return dropped


@njit(cache=True)
def gather_hypotheses(d_l, w_l, m_l, px_l, d_r, w_r, m_r, px_r):
    """The hypotheses of both images' features as rows: the (F, K) slots holding a finite
    disparity, the left image's features first, each feature's in slot order (np.nonzero's
    order over the stacked arrays). Returns feature_id (uint32, its row among the stacked
    features), feature_px ((N, 2) float32: the rectified left-image pixel, x + d for a right-image
    feature), disparity, weight, measure (float32) and rank (uint8, the slot)."""
    F_l, K = d_l.shape
    F_r = d_r.shape[0]
    n = 0
    for i in range(F_l):
        for k in range(K):
            n += 1 if math.isfinite(d_l[i, k]) else 0
    for i in range(F_r):
        for k in range(K):
            n += 1 if math.isfinite(d_r[i, k]) else 0
    fid = np.empty(n, np.uint32)
    fpx = np.empty((n, 2), np.float32)
    disp = np.empty(n, np.float32)
    wgt = np.empty(n, np.float32)
    meas = np.empty(n, np.float32)
    rank = np.empty(n, np.uint8)
    j = 0
    for side in range(2):
        d, w, m, px = (d_l, w_l, m_l, px_l) if side == 0 else (d_r, w_r, m_r, px_r)
        for i in range(d.shape[0]):
            for k in range(K):
                v = d[i, k]
                if not math.isfinite(v):
                    continue
                fid[j] = i + (F_l if side else 0)
                x = np.float32(px[i, 0])
                fpx[j, 0] = x + v if side else x
                fpx[j, 1] = np.float32(px[i, 1])
                disp[j] = v
                wgt[j] = w[i, k]
                meas[j] = m[i, k]
                rank[j] = k
                j += 1
    return fid, fpx, disp, wgt, meas, rank


# ---------------------------------------------------------------- triangulation


@njit(cache=True)
def triangulate_rows(px, d, fx, fy, cx, cy, baseline, T_wl):
    """Each hypothesis (pixel px (N, 2), disparity d (N,)) as a point of the left rectified
    camera, x = (u - cx) z / fx, y = (v - cy) z / fy, z = fx b / d, moved into the world by T_wl
    (4 x 4); and its depth at d + 1 and d - 1 px (inf where d - 1 <= 0).

    Rows without a finite positive disparity or a finite pixel are left out. Returns (kept row
    indices, endpoints (M, 3), depth (M,), depth bounds (M, 2)), float64.
    """
    N = d.shape[0]
    keep = np.empty(N, dtype=np.int64)
    m = 0
    for i in range(N):
        u = px[i, 0]
        v = px[i, 1]
        di = d[i]
        if math.isfinite(di) and di > 0.0 and math.isfinite(u) and math.isfinite(v):
            keep[m] = i
            m += 1
    keep = keep[:m]
    ends = np.empty((m, 3))
    depth = np.empty(m)
    bounds = np.empty((m, 2))
    fb = fx * baseline
    for j in range(m):
        i = keep[j]
        di = float(d[i])
        z = fb / di
        x = (float(px[i, 0]) - cx) * z / fx
        y = (float(px[i, 1]) - cy) * z / fy
        for r in range(3):
            ends[j, r] = T_wl[r, 0] * x + T_wl[r, 1] * y + T_wl[r, 2] * z + T_wl[r, 3]
        depth[j] = z
        bounds[j, 0] = fb / (di + 1.0)
        bounds[j, 1] = fb / max(di - 1.0, 1e-12) if di > 1.0 else np.inf
    return keep, ends, depth, bounds


# ---------------------------------------------------------------- rectification (bilinear remap)
#
# For each rectified pixel, its source point (x, y) in the raw image: the bilinear blend of the
# four pixels around it, NaN when one of them lies outside the image (cv2.remap's rule with a NaN
# border) or the point is not finite. Sixteen neighbouring rectified pixels draw on a narrow band
# of the raw image (a calibration's maps vary slowly), so on AVX-512 a chunk's taps are picked out
# of three or four rows' 32-pixel spans by two-source permutes instead of gathered one by one.

_REMAP_SPAN = 2 * _CHUNK  # source pixels a chunk's permutes pick from, per row


@functools.cache  # the host does not change; the feature query takes about 0.2 ms
def host_has_avx512() -> bool:
    """Whether numba compiles for this machine's own CPU and it has AVX-512F (the permutes of
    remap_bilinear_avx512 exist nowhere else)."""
    import platform

    from numba.core import config

    if platform.machine().lower() not in ("x86_64", "amd64"):
        return False
    if config.CPU_NAME not in (None, "", "host"):  # a generic or named target: maybe not
        return False
    if config.CPU_FEATURES and "+avx512f" not in config.CPU_FEATURES:
        return False
    try:
        import llvmlite.binding as llvm

        return bool(llvm.get_host_cpu_features().get("avx512f", False))
    except Exception:  # no feature list: take the portable path
        return False


@njit(cache=True, inline="always")
def _bilinear_px(src, x, y):
    """One rectified pixel from its float32 source point (x, y) (src float32 or uint8)."""
    H, W = src.shape
    xf = np.floor(x)
    yf = np.floor(y)
    if not (xf >= 0 and yf >= 0 and xf <= W - 2 and yf <= H - 2):  # NaN fails every test
        return np.float32(np.nan)
    i = int(xf)
    j = int(yf)
    u = x - xf
    v = y - yf
    a = np.float32(src[j, i])
    b = np.float32(src[j, i + 1])
    c = np.float32(src[j + 1, i])
    d = np.float32(src[j + 1, i + 1])
    top = a + u * (b - a)
    bot = c + u * (d - c)
    return top + v * (bot - top)


def _make_bilinear_chunk(n_rows):
    """The intrinsic for a chunk whose valid taps lie in source rows by .. by + n_rows - 1 and
    columns lb .. lb + _REMAP_SPAN - 1: the same float32 operations as _bilinear_px, lane-wise."""

    @intrinsic
    def bilinear_chunk(typingctx, src, mx, my, r, c0, lb, by, out):
        from numba.core.errors import TypingError

        _require_rows(src, mx, my, out)
        if src.dtype not in (types.float32, types.uint8):
            raise TypingError(f"the remap reads float32 or uint8 images, got {src.dtype}")
        i8 = types.int64
        sig = types.void(src, mx, my, i8, i8, i8, i8, out)

        def codegen(context, builder, signature, args):
            from numba.core import cgutils

            s_ty, mx_ty, my_ty, _, _, _, _, o_ty = signature.args
            s = context.make_array(s_ty)(context, builder, args[0])
            ma = context.make_array(mx_ty)(context, builder, args[1])
            na = context.make_array(my_ty)(context, builder, args[2])
            oa = context.make_array(o_ty)(context, builder, args[7])
            r, c0, lb, by = args[3:7]
            L = _CHUNK
            f32, i32, i64 = ir.FloatType(), ir.IntType(32), ir.IntType(64)
            vf, vi = ir.VectorType(f32, L), ir.VectorType(i32, L)

            def vload(ty, ary, inds):
                p_ = cgutils.get_item_pointer(context, builder, ty, ary, inds)
                ety = context.get_data_type(ty.dtype)
                v_ = builder.load(builder.bitcast(p_, ir.VectorType(ety, L).as_pointer()), align=1)
                return v_ if ety == f32 else builder.uitofp(v_, vf)  # uint8: exact

            x = vload(mx_ty, ma, [r, c0])
            y = vload(my_ty, na, [r, c0])
            floor = _vec_intrinsic(builder, f"llvm.floor.v{L}f32", vf, 1)
            xf = builder.call(floor, [x])
            yf = builder.call(floor, [y])
            u = builder.fsub(x, xf)
            v = builder.fsub(y, yf)
            H, W = cgutils.unpack_tuple(builder, s.shape, 2)
            two = ir.Constant(i64, 2)
            zero = ir.Constant(vf, [0.0] * L)
            w_max = _splat(builder, builder.sitofp(builder.sub(W, two), f32), L)
            h_max = _splat(builder, builder.sitofp(builder.sub(H, two), f32), L)
            valid = builder.and_(
                builder.and_(
                    builder.fcmp_ordered(">=", xf, zero), builder.fcmp_ordered("<=", xf, w_max)
                ),
                builder.and_(
                    builder.fcmp_ordered(">=", yf, zero), builder.fcmp_ordered("<=", yf, h_max)
                ),
            )
            # invalid lanes (NaN, far outside) point at the span's first pixel: converted
            # safely, their result replaced by NaN below
            lb32 = _splat(builder, builder.trunc(lb, i32), L)
            by32 = _splat(builder, builder.trunc(by, i32), L)
            col = builder.sub(builder.fptosi(builder.select(valid, xf, zero), vi), lb32)
            col = builder.select(valid, col, ir.Constant(vi, [0] * L))
            row = builder.sub(builder.fptosi(builder.select(valid, yf, zero), vi), by32)
            row = builder.select(valid, row, ir.Constant(vi, [0] * L))
            col1 = builder.add(col, ir.Constant(vi, [1] * L))
            name = "llvm.x86.avx512.vpermi2var.ps.512"
            try:
                perm = builder.module.get_global(name)
            except KeyError:
                perm = ir.Function(builder.module, ir.FunctionType(vf, [vf, vi, vf]), name=name)
            left_tap, right_tap = [], []  # per source row: each lane's pixel at col, col + 1
            for k in range(n_rows):
                yy = builder.add(by, ir.Constant(i64, k))
                lo = vload(s_ty, s, [yy, lb])
                hi = vload(s_ty, s, [yy, builder.add(lb, ir.Constant(i64, L))])
                left_tap.append(builder.call(perm, [lo, col, hi]))
                right_tap.append(builder.call(perm, [lo, col1, hi]))

            def pick(taps, first):  # each lane's tap from row `row + first` of the span
                out_v = taps[first]
                for k in range(1, n_rows - 1):
                    at = builder.icmp_signed("==", row, ir.Constant(vi, [k] * L))
                    out_v = builder.select(at, taps[first + k], out_v)
                return out_v

            a, b = pick(left_tap, 0), pick(right_tap, 0)
            c, d = pick(left_tap, 1), pick(right_tap, 1)
            top = builder.fadd(a, builder.fmul(u, builder.fsub(b, a)))
            bot = builder.fadd(c, builder.fmul(u, builder.fsub(d, c)))
            res = builder.fadd(top, builder.fmul(v, builder.fsub(bot, top)))
            res = builder.select(valid, res, ir.Constant(vf, [float("nan")] * L))
            p_ = cgutils.get_item_pointer(context, builder, o_ty, oa, [r, c0])
            builder.store(res, builder.bitcast(p_, vf.as_pointer()), align=4)
            return context.get_dummy_value()

        return sig, codegen

    return bilinear_chunk


_bilinear_chunk2 = _make_bilinear_chunk(2)  # every lane's taps on the same two source rows
_bilinear_chunk3 = _make_bilinear_chunk(3)
_bilinear_chunk4 = _make_bilinear_chunk(4)


@njit(cache=True)
def remap_bilinear_avx512(src, map_x, map_y, span_x, span_y, span_rows, out):
    """out[r, c] = src (float32, or uint8: the same values as its float32 copy, without making
    it) bilinear at (map_x[r, c], map_y[r, c]): _CHUNK pixels at a time
    where remap_spans found a span, the others one by one (the same float32 operations either
    way). AVX-512 only (host_has_avx512): elsewhere the permutes do not compile."""
    Ho, Wo = map_x.shape
    for r in range(Ho):
        for ch in range(span_x.shape[1]):
            c0 = ch * _CHUNK
            n = span_rows[r, ch]
            if n == 2:
                _bilinear_chunk2(src, map_x, map_y, r, c0, np.int64(span_x[r, ch]),
                                 np.int64(span_y[r, ch]), out)  # fmt: skip
            elif n == 3:
                _bilinear_chunk3(src, map_x, map_y, r, c0, np.int64(span_x[r, ch]),
                                 np.int64(span_y[r, ch]), out)  # fmt: skip
            elif n == 4:
                _bilinear_chunk4(src, map_x, map_y, r, c0, np.int64(span_x[r, ch]),
                                 np.int64(span_y[r, ch]), out)  # fmt: skip
            else:
                for c in range(c0, min(c0 + _CHUNK, Wo)):
                    out[r, c] = _bilinear_px(src, map_x[r, c], map_y[r, c])


@njit(cache=True)
def remap_spans(map_x, map_y, W, H):
    """Per chunk of _CHUNK rectified pixels (row r, columns ch * _CHUNK ..): the source span its
    valid taps lie in, span_x (first column of _REMAP_SPAN), span_y (first row), span_rows (2, 3
    or 4 rows, the fewest that hold them; 0: no span fits, or a partial chunk: pixel by pixel) for
    a W x H source."""
    Ho, Wo = map_x.shape
    nch = (Wo + _CHUNK - 1) // _CHUNK
    # int32: the three tables in about half the memory of int64 ones, read again every frame
    span_x = np.zeros((Ho, nch), np.int32)
    span_y = np.zeros((Ho, nch), np.int32)
    span_rows = np.zeros((Ho, nch), np.int8)
    if W < _REMAP_SPAN or H < 4:
        return span_x, span_y, span_rows
    for r in range(Ho):
        for ch in range(Wo // _CHUNK):
            x_lo = W
            x_hi = -1
            y_lo = H
            y_hi = -1
            for c in range(ch * _CHUNK, ch * _CHUNK + _CHUNK):
                xf = np.floor(map_x[r, c])
                yf = np.floor(map_y[r, c])
                if xf >= 0 and yf >= 0 and xf <= W - 2 and yf <= H - 2:
                    i = int(xf)
                    j = int(yf)
                    x_lo = min(x_lo, i)
                    x_hi = max(x_hi, i)
                    y_lo = min(y_lo, j)
                    y_hi = max(y_hi, j)
            if x_hi < 0:  # no valid tap: every lane NaN
                x_lo = 0
                x_hi = 0
                y_lo = 0
                y_hi = 0
            x0 = min(x_lo, W - _REMAP_SPAN)
            if x_hi + 1 - x0 >= _REMAP_SPAN:
                continue
            for n in (2, 3, 4):
                y0 = min(y_lo, H - n)
                if y_hi + 1 - y0 <= n - 1:
                    span_x[r, ch] = x0
                    span_y[r, ch] = y0
                    span_rows[r, ch] = n
                    break
    return span_x, span_y, span_rows
