"""numba kernels of the localize service. Private: the public functions in pyramid.py, score.py and
search.py validate their inputs (shapes, dtypes, finiteness) before they call these.

Conventions shared by every kernel:
- grids are float32 [i, j, k] (x, y, z), C order; a value belongs to the cell's centre;
- "cell units" are world coordinates minus the grid origin, divided by the cell size, so cell
  (i, j, k) spans [i, i+1) and its centre sits at i + 0.5;
- outside a grid every field is 0 (unknown: no agreement, no disagreement).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# ---------------------------------------------------------------- fields and pyramids


@njit(cache=True)
def fields_from_evidence(evidence, occ_lo, occ_hi, free_lo, free_hi, occ, free, box):
    """occ = ramp(evidence; occ_lo..occ_hi), free = ramp(-evidence; free_lo..free_hi), in [0, 1],
    over the cells of box (i0, i1, j0, j1, k0, k1) (evidence units, int16 in; float32 out)."""
    so = 1.0 / (occ_hi - occ_lo)
    sf = 1.0 / (free_hi - free_lo)
    for i in range(box[0], box[1]):
        for j in range(box[2], box[3]):
            for k in range(box[4], box[5]):
                e = float(evidence[i, j, k])
                o = (e - occ_lo) * so
                f = (-e - free_lo) * sf
                occ[i, j, k] = 0.0 if o <= 0.0 else (1.0 if o >= 1.0 else o)
                free[i, j, k] = 0.0 if f <= 0.0 else (1.0 if f >= 1.0 else f)


@njit(cache=True)
def soften(src, out, neighbour, box):
    """out = max(src, neighbour * max of the 26 neighbours of src) over box: a surface one cell
    thin keeps its peak and gains a shoulder (a wider basin for search and refinement)."""
    nx, ny, nz = src.shape
    for i in range(box[0], box[1]):
        for j in range(box[2], box[3]):
            for k in range(box[4], box[5]):
                m = 0.0
                for a in range(max(i - 1, 0), min(i + 2, nx)):
                    for b in range(max(j - 1, 0), min(j + 2, ny)):
                        for c in range(max(k - 1, 0), min(k + 2, nz)):
                            v = src[a, b, c]
                            if v > m:
                                m = v
                v = neighbour * m
                s = src[i, j, k]
                out[i, j, k] = s if s > v else v


@njit(cache=True)
def pool2_xy(src, out, box):
    """A max step in x and y only (z kept): the branch-and-bound pyramid."""
    sx, sy = src.shape[0], src.shape[1]
    for i in range(box[0], box[1]):
        for j in range(box[2], box[3]):
            for k in range(box[4], box[5]):
                m = 0.0
                for a in range(2):
                    x = 2 * i + a
                    if x >= sx:
                        continue
                    for b in range(2):
                        y = 2 * j + b
                        if y >= sy:
                            continue
                        v = src[x, y, k]
                        if v > m:
                            m = v
                out[i, j, k] = m


@njit(cache=True)
def pool2(src, out, use_max, box):
    """One pyramid step over the output cells of box: each takes the max (use_max) or the mean of
    the (up to) 2 x 2 x 2 source cells it covers; cells beyond the source are left out of the max
    and count as 0 (unknown) in the mean."""
    sx, sy, sz = src.shape
    for i in range(box[0], box[1]):
        for j in range(box[2], box[3]):
            for k in range(box[4], box[5]):
                m = 0.0
                s = 0.0
                for a in range(2):
                    x = 2 * i + a
                    if x >= sx:
                        continue
                    for b in range(2):
                        y = 2 * j + b
                        if y >= sy:
                            continue
                        for c in range(2):
                            z = 2 * k + c
                            if z >= sz:
                                continue
                            v = src[x, y, z]
                            s += v
                            if v > m:
                                m = v
                out[i, j, k] = m if use_max else s * 0.125


@njit(cache=True)
def dilate_xy(src, out, box):
    """The branch-and-bound table of one level: out[I + 1, J + 1, K] = max of src over
    I..I+1 x J..J+1 (cells beyond src left out) for I in -1..nx-1, so out has one more row and
    column than src. Fills the out cells of box."""
    nx, ny = src.shape[0], src.shape[1]
    for oi in range(box[0], box[1]):
        for oj in range(box[2], box[3]):
            for k in range(box[4], box[5]):
                m = 0.0
                for a in range(2):
                    x = oi - 1 + a
                    if x < 0 or x >= nx:
                        continue
                    for b in range(2):
                        y = oj - 1 + b
                        if y < 0 or y >= ny:
                            continue
                        v = src[x, y, k]
                        if v > m:
                            m = v
                out[oi, oj, k] = m


# ---------------------------------------------------------------- scores


@njit(cache=True)
def _nearest(field, x, y, z):
    i = math.floor(x)
    j = math.floor(y)
    k = math.floor(z)
    if i < 0 or j < 0 or k < 0 or i >= field.shape[0] or j >= field.shape[1] or k >= field.shape[2]:
        return 0.0
    return float(field[i, j, k])


@njit(cache=True)
def _trilinear(field, x, y, z, grad):
    """Trilinear value at cell units (x, y, z) (centres at +0.5) and its gradient (per cell unit)
    into grad; 0 and no gradient outside."""
    u = x - 0.5
    v = y - 0.5
    w = z - 0.5
    i = math.floor(u)
    j = math.floor(v)
    k = math.floor(w)
    fu = u - i
    fv = v - j
    fw = w - k
    nx, ny, nz = field.shape
    val = 0.0
    gx = 0.0
    gy = 0.0
    gz = 0.0
    for a in range(2):
        ii = i + a
        if ii < 0 or ii >= nx:
            continue
        wa = fu if a == 1 else 1.0 - fu
        da = 1.0 if a == 1 else -1.0
        for b in range(2):
            jj = j + b
            if jj < 0 or jj >= ny:
                continue
            wb = fv if b == 1 else 1.0 - fv
            db = 1.0 if b == 1 else -1.0
            for c in range(2):
                kk = k + c
                if kk < 0 or kk >= nz:
                    continue
                wc = fw if c == 1 else 1.0 - fw
                dc = 1.0 if c == 1 else -1.0
                f = float(field[ii, jj, kk])
                if f == 0.0:
                    continue
                val += wa * wb * wc * f
                gx += da * wb * wc * f
                gy += wa * db * wc * f
                gz += wa * wb * dc * f
    grad[0] = gx
    grad[1] = gy
    grad[2] = gz
    return val


@njit(cache=True)
def score_points(occ, free, pts, weights, kinds, R, t, lam, trilinear, free_reward, per_point):
    """Agreement of points (rig frame) with the fields under x_world = R p + t, where t is already in
    cell units and R includes the 1 / cell_size scale. kinds: 1 occupied, 0 free. An occupied point
    scores occ - lam * free at its position, a free point free - lam * occ (without free_reward
    only -lam * occ). Returns the weighted sum; per_point (len N, or len 0) receives each point's
    unweighted value."""
    g = np.zeros(3)
    total = 0.0
    store = per_point.shape[0] == pts.shape[0]
    for n in range(pts.shape[0]):
        px, py, pz = pts[n, 0], pts[n, 1], pts[n, 2]
        x = R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz + t[0]
        y = R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz + t[1]
        z = R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz + t[2]
        if trilinear:
            o = _trilinear(occ, x, y, z, g)
            f = _trilinear(free, x, y, z, g)
        else:
            o = _nearest(occ, x, y, z)
            f = _nearest(free, x, y, z)
        if kinds[n] == 1:
            v = o - lam * f
        elif free_reward:
            v = f - lam * o
        else:
            v = -lam * o
        if store:
            per_point[n] = v
        total += weights[n] * v
    return total


@njit(cache=True)
def gauss_newton_system(occ, free, pts, weights, kinds, R, t, lam, free_reward, H, g):
    """Residuals r_n = target_n - value_n of every point under (R, t) (cell units, as in
    score_points; target 1, or 0 for a free sample without free_reward) and
    the normal equations of a left perturbation (dt, dw) about the rig position t: x' = x + dt +
    dw x (x - t). Fills H (6 x 6) = sum w J^T J and g (6) = sum w J^T r with J = -dvalue/d(dt, dw),
    returns (sum w r^2, score = sum w value, points with a gradient)."""
    for a in range(6):
        g[a] = 0.0
        for b in range(6):
            H[a, b] = 0.0
    go = np.zeros(3)
    gf = np.zeros(3)
    J = np.zeros(6)
    sse = 0.0
    score = 0.0
    active = 0
    for n in range(pts.shape[0]):
        px, py, pz = pts[n, 0], pts[n, 1], pts[n, 2]
        x = R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz + t[0]
        y = R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz + t[1]
        z = R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz + t[2]
        o = _trilinear(occ, x, y, z, go)
        f = _trilinear(free, x, y, z, gf)
        if kinds[n] == 1:
            v = o - lam * f
            dx = go[0] - lam * gf[0]
            dy = go[1] - lam * gf[1]
            dz = go[2] - lam * gf[2]
        elif free_reward:
            v = f - lam * o
            dx = gf[0] - lam * go[0]
            dy = gf[1] - lam * go[1]
            dz = gf[2] - lam * go[2]
        else:
            v = -lam * o
            dx = -lam * go[0]
            dy = -lam * go[1]
            dz = -lam * go[2]
        w = weights[n]
        score += w * v
        r = (1.0 if kinds[n] == 1 or free_reward else 0.0) - v
        sse += w * r * r
        if dx == 0.0 and dy == 0.0 and dz == 0.0:
            continue
        active += 1
        qx = x - t[0]
        qy = y - t[1]
        qz = z - t[2]
        # d x'/d dw = -[q]x ; value gradient (dx, dy, dz): dvalue/ddw = q x grad
        J[0] = -dx
        J[1] = -dy
        J[2] = -dz
        J[3] = -(qy * dz - qz * dy)
        J[4] = -(qz * dx - qx * dz)
        J[5] = -(qx * dy - qy * dx)
        for a in range(6):
            g[a] += w * J[a] * r
            for b in range(a, 6):
                H[a, b] += w * J[a] * J[b]
    for a in range(6):
        for b in range(a):
            H[a, b] = H[b, a]
    return sse, score, active


# ---------------------------------------------------------------- branch and bound


@njit(cache=True)
def _base_cells(pts, kinds, weights, c, s, t0, W, bx, by, bz):
    """Cells (rotated by yaw (c, s) about the rig, shifted to the window's first offset) of every
    point: floor(Rz p + t0) - (W, W, 0)."""
    for n in range(pts.shape[0]):
        x = c * pts[n, 0] - s * pts[n, 1] + t0[0]
        y = s * pts[n, 0] + c * pts[n, 1] + t0[1]
        z = pts[n, 2] + t0[2]
        bx[n] = math.floor(x) - W
        by[n] = math.floor(y) - W
        bz[n] = math.floor(z)


@njit(cache=True)
def _level_list(bx, by, bz, kinds, weights, h, hz, occ_only, lx, ly, lz, lk, lw, acc):
    """The points' cells at a level (x, y shifted by h, z by hz), merged per (cell, kind) with
    summed weights when their bounding box is small enough for acc (dense accumulation), else one
    row per point; occ_only leaves the free samples out. Returns the rows written into lx, ly, lz,
    lk, lw."""
    n = bx.shape[0]
    if n == 0:
        return 0
    x0 = bx[0] >> h
    y0 = by[0] >> h
    z0 = bz[0] >> hz
    x1, y1, z1 = x0, y0, z0
    for m in range(n):
        qx = bx[m] >> h
        qy = by[m] >> h
        qz = bz[m] >> hz
        x0 = min(x0, qx)
        x1 = max(x1, qx)
        y0 = min(y0, qy)
        y1 = max(y1, qy)
        z0 = min(z0, qz)
        z1 = max(z1, qz)
    sx = x1 - x0 + 1
    sy = y1 - y0 + 1
    sz = z1 - z0 + 1
    vol = float(sx) * float(sy) * float(sz)  # in floats: an int64 product can wrap negative
    rows = 0
    if h == 0 or 2 * vol > acc.shape[0]:
        for m in range(n):
            if occ_only and kinds[m] != 1:
                continue
            lx[rows] = bx[m] >> h
            ly[rows] = by[m] >> h
            lz[rows] = bz[m] >> hz
            lk[rows] = kinds[m]
            lw[rows] = weights[m]
            rows += 1
        return rows
    for m in range(n):
        if occ_only and kinds[m] != 1:
            continue
        qx = (bx[m] >> h) - x0
        qy = (by[m] >> h) - y0
        qz = (bz[m] >> hz) - z0
        idx = 2 * ((qx * sy + qy) * sz + qz) + kinds[m]
        if acc[idx] == 0.0:
            lx[rows] = qx + x0
            ly[rows] = qy + y0
            lz[rows] = qz + z0
            lk[rows] = kinds[m]
            lw[rows] = idx  # remember the slot; replaced by the weight below
            rows += 1
        acc[idx] += weights[m]
    for r in range(rows):
        idx = int(lw[r])
        lw[r] = acc[idx]
        acc[idx] = 0.0
    return rows


@njit(cache=True)
def _bound(lx, ly, lz, lk, lw, rows, mx, my, b_occ, b_free, off, dims):
    """Upper bound of a node at a level: sum of w * table[cell + (mx, my) + 1] (tables padded by
    one row and column at the low side, see dilate_xy)."""
    nx, ny, nz = dims[0], dims[1], dims[2]
    total = 0.0
    for r in range(rows):
        i = lx[r] + mx + 1
        j = ly[r] + my + 1
        k = lz[r]
        if i < 0 or j < 0 or k < 0 or i >= nx or j >= ny or k >= nz:
            continue
        a = off + (i * ny + j) * nz + k
        total += lw[r] * (b_occ[a] if lk[r] == 1 else b_free[a])
    return total


@njit(cache=True)
def _leaf(lx, ly, lz, lk, lw, rows, mx, my, occ, free, lam, free_reward):
    """Exact score of a leaf: nearest-cell lookups in the leaf level's mean fields. Without
    free_reward a free sample only counts against occupied map cells (search mode)."""
    nx, ny, nz = occ.shape
    total = 0.0
    for r in range(rows):
        i = lx[r] + mx
        j = ly[r] + my
        k = lz[r]
        if i < 0 or j < 0 or k < 0 or i >= nx or j >= ny or k >= nz:
            continue
        if lk[r] == 1:
            total += lw[r] * (occ[i, j, k] - lam * free[i, j, k])
        elif free_reward:
            total += lw[r] * (free[i, j, k] - lam * occ[i, j, k])
        else:
            total -= lw[r] * lam * occ[i, j, k]
    return total


@njit(cache=True)
def _insert_best(best, score, r, mx, my):
    """Keep the K best leaves (rows of best: score, rotation, mx, my), best first."""
    K = best.shape[0]
    if score <= best[K - 1, 0]:
        return
    p = K - 1
    while p > 0 and best[p - 1, 0] < score:
        best[p, 0] = best[p - 1, 0]
        best[p, 1] = best[p - 1, 1]
        best[p, 2] = best[p - 1, 2]
        best[p, 3] = best[p - 1, 3]
        p -= 1
    best[p, 0] = score
    best[p, 1] = r
    best[p, 2] = mx
    best[p, 3] = my


@njit(cache=True)
def branch_and_bound(
    pts, kinds, weights, cos_t, sin_t, t0, W, leaf_level, top_level,
    b_occ, b_free, b_off, b_dims, leaf_occ, leaf_free, lam, best, stats,
):  # fmt: skip
    """Best leaves of a 3-DoF search (yaw from cos_t/sin_t, x and y offsets 0..2W cells at level 0).

    A node (level h, mx, my) covers offsets [mx 2^h, (mx+1) 2^h) on both axes; its bound is the sum
    of the occupied samples' weights times the dilated max table of level h (pooled over 2^h in x
    and y, full resolution in z) at their cells (free samples only ever lower a score); a leaf
    (level leaf_level) is scored exactly with the leaf level's mean fields. Rotations are visited
    in order of their top-level bound, children in order of theirs (likeliest first, depth first),
    and a node whose bound cannot beat the K-th best leaf is cut. best: (K, 4) rows (score,
    rotation, mx, my) initialised by the caller (score -inf). stats: [nodes bounded, leaves scored,
    rotations expanded]."""
    n = pts.shape[0]
    R = cos_t.shape[0]
    H = top_level
    L = leaf_level
    span = 2 * W + 1
    bx = np.empty(n, np.int64)
    by = np.empty(n, np.int64)
    bz = np.empty(n, np.int64)
    lx = np.empty((H + 1, n), np.int64)
    ly = np.empty((H + 1, n), np.int64)
    lz = np.empty((H + 1, n), np.int64)
    lk = np.empty((H + 1, n), np.int8)
    lw = np.empty((H + 1, n), np.float64)
    rows = np.zeros(H + 1, np.int64)
    have = np.zeros(H + 1, np.bool_)
    acc = np.zeros(max(8 * n, 1 << 16), np.float64)
    # top-level bounds of every rotation
    ntop = (span + (1 << H) - 1) >> H
    top = np.empty(R)
    for r in range(R):
        _base_cells(pts, kinds, weights, cos_t[r], sin_t[r], t0, W, bx, by, bz)
        rows[H] = _level_list(
            bx,
            by,
            bz,
            kinds,
            weights,
            H,
            H if H == L else 0,
            H != L,
            lx[H],
            ly[H],
            lz[H],
            lk[H],
            lw[H],
            acc,
        )
        m = -1e300
        for mx in range(ntop):
            for my in range(ntop):
                if H == L:
                    v = _leaf(
                        lx[H],
                        ly[H],
                        lz[H],
                        lk[H],
                        lw[H],
                        rows[H],
                        mx,
                        my,
                        leaf_occ,
                        leaf_free,
                        lam,
                        False,
                    )
                else:
                    v = _bound(
                        lx[H],
                        ly[H],
                        lz[H],
                        lk[H],
                        lw[H],
                        rows[H],
                        mx,
                        my,
                        b_occ,
                        b_free,
                        b_off[H],
                        b_dims[H],
                    )
                stats[0] += 1
                if v > m:
                    m = v
        top[r] = m
    order = np.argsort(-top)
    K = best.shape[0]
    # explicit DFS stack
    cap = 4 * (H + 2) * (ntop * ntop + 4)
    sh = np.empty(cap, np.int64)
    sx = np.empty(cap, np.int64)
    sy = np.empty(cap, np.int64)
    sb = np.empty(cap, np.float64)
    cb = np.empty(4)
    cx = np.empty(4, np.int64)
    cy = np.empty(4, np.int64)
    for oi in range(R):
        r = order[oi]
        if top[r] <= best[K - 1, 0]:
            break  # sorted: no later rotation can do better
        stats[2] += 1
        _base_cells(pts, kinds, weights, cos_t[r], sin_t[r], t0, W, bx, by, bz)
        for h in range(H + 1):
            have[h] = False
        rows[H] = _level_list(
            bx,
            by,
            bz,
            kinds,
            weights,
            H,
            H if H == L else 0,
            H != L,
            lx[H],
            ly[H],
            lz[H],
            lk[H],
            lw[H],
            acc,
        )
        have[H] = True
        # top nodes of this rotation, likeliest last on the stack
        nt = ntop * ntop
        tb = np.empty(nt)
        tx = np.empty(nt, np.int64)
        ty = np.empty(nt, np.int64)
        q = 0
        for mx in range(ntop):
            for my in range(ntop):
                if H == L:
                    v = _leaf(
                        lx[H],
                        ly[H],
                        lz[H],
                        lk[H],
                        lw[H],
                        rows[H],
                        mx,
                        my,
                        leaf_occ,
                        leaf_free,
                        lam,
                        False,
                    )
                    stats[1] += 1
                    _insert_best(best, v, r, mx, my)
                    continue
                tb[q] = _bound(
                    lx[H],
                    ly[H],
                    lz[H],
                    lk[H],
                    lw[H],
                    rows[H],
                    mx,
                    my,
                    b_occ,
                    b_free,
                    b_off[H],
                    b_dims[H],
                )
                tx[q] = mx
                ty[q] = my
                q += 1
        if H == L:
            continue
        o2 = np.argsort(tb[:q])
        top_n = 0
        for a in range(q):
            e = o2[a]
            sh[top_n] = H
            sx[top_n] = tx[e]
            sy[top_n] = ty[e]
            sb[top_n] = tb[e]
            top_n += 1
        while top_n > 0:
            top_n -= 1
            h = sh[top_n]
            mx = sx[top_n]
            my = sy[top_n]
            if sb[top_n] <= best[K - 1, 0]:
                continue
            c = h - 1
            if not have[c]:
                rows[c] = _level_list(
                    bx,
                    by,
                    bz,
                    kinds,
                    weights,
                    c,
                    c if c == L else 0,
                    c != L,
                    lx[c],
                    ly[c],
                    lz[c],
                    lk[c],
                    lw[c],
                    acc,
                )
                have[c] = True
            nc = 0
            for a in range(2):
                for b in range(2):
                    ux = 2 * mx + a
                    uy = 2 * my + b
                    if (ux << c) >= span or (uy << c) >= span:
                        continue
                    if c == L:
                        v = _leaf(
                            lx[c],
                            ly[c],
                            lz[c],
                            lk[c],
                            lw[c],
                            rows[c],
                            ux,
                            uy,
                            leaf_occ,
                            leaf_free,
                            lam,
                            False,
                        )
                        stats[1] += 1
                        _insert_best(best, v, r, ux, uy)
                    else:
                        v = _bound(
                            lx[c],
                            ly[c],
                            lz[c],
                            lk[c],
                            lw[c],
                            rows[c],
                            ux,
                            uy,
                            b_occ,
                            b_free,
                            b_off[c],
                            b_dims[c],
                        )
                        stats[0] += 1
                        if v > best[K - 1, 0]:
                            cb[nc] = v
                            cx[nc] = ux
                            cy[nc] = uy
                            nc += 1
            # push the children, the highest bound last (popped first)
            for a in range(nc):
                for b in range(a + 1, nc):
                    if cb[b] < cb[a]:
                        cb[a], cb[b] = cb[b], cb[a]
                        cx[a], cx[b] = cx[b], cx[a]
                        cy[a], cy[b] = cy[b], cy[a]
            for a in range(nc):
                sh[top_n] = c
                sx[top_n] = cx[a]
                sy[top_n] = cy[a]
                sb[top_n] = cb[a]
                top_n += 1
    return 0


@njit(cache=True)
def score_surface(pts, kinds, weights, c, s, t0, W, level, occ_l, free_l, lam, out):
    """The leaf score of every node of one level for one yaw (nearest lookups in that level's mean
    fields): out[mx, my] for mx, my < ceil((2W + 1) / 2^level)."""
    n = pts.shape[0]
    bx = np.empty(n, np.int64)
    by = np.empty(n, np.int64)
    bz = np.empty(n, np.int64)
    _base_cells(pts, kinds, weights, c, s, t0, W, bx, by, bz)
    lx = np.empty(n, np.int64)
    ly = np.empty(n, np.int64)
    lz = np.empty(n, np.int64)
    lk = np.empty(n, np.int8)
    lw = np.empty(n, np.float64)
    acc = np.zeros(max(8 * n, 1 << 16), np.float64)
    rows = _level_list(bx, by, bz, kinds, weights, level, level, False, lx, ly, lz, lk, lw, acc)
    for mx in range(out.shape[0]):
        for my in range(out.shape[1]):
            out[mx, my] = _leaf(lx, ly, lz, lk, lw, rows, mx, my, occ_l, free_l, lam, True)
