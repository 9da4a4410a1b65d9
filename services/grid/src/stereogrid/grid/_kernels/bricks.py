"""The sparse grid's kernels: bricks of B^3 int16 cells (B = 2^shift) in one pool, found through
an open-addressing hash of brick coordinates, and the ray kernels that write into them.

A brick's key packs its coordinates (bi, bj, bk), each in [0, 2^21), as bi << 42 | bj << 21 | bk;
the table (power-of-two size, at most half full, linear probing) maps a key to the brick's slot,
and slot s holds cells pool[s * B^3 : (s + 1) * B^3] in C order (local i, j, k). A brick is
allocated (zeroed) the first time a ray writes one of its cells; slots never move.

The ray kernels reuse the dense kernels' geometry (traverse.ray_start, the fat sweep's
expressions), clipped to the same GridSpec dims, so they visit the same cells with the same
values in the same order: the evidence is identical to the dense grid's. Only the address of a
cell differs; the brick is looked up when the walk enters another brick and kept while it stays.

Kernels never grow arrays: before each ray a kernel checks that the pool and the table have room
for the bricks the ray could allocate (a bound from its length and radius) and, if not, returns
the ray's position; the caller grows the store (Bricks.reserve in stereogrid.grid.sparse) and calls
again from there. Nothing of that ray has been written yet, so a resumed call gives the grid one
uninterrupted call gives.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from stereogrid.grid._kernels.cells import add_forgetting, add_plain, decayed
from stereogrid.grid._kernels.fat import _OFF
from stereogrid.grid._kernels.traverse import INF, origin_starts, ray_start

EMPTY = -1  # a free table entry
KEY_BITS = 21
KEY_MASK = (1 << KEY_BITS) - 1


class Store(NamedTuple):
    """The bricks (numba passes it as a record)."""

    pool: np.ndarray  # (capacity * B^3,) int16 evidence
    # (capacity, B^3) uint8 forgetting's sensing stamps, or (1,) without: the kernels compile
    # each case on its own (mark.ndim), so the plain one has no per-cell branch
    mark: np.ndarray
    slot_keys: np.ndarray  # (capacity,) int64 the key of each slot's brick
    dirty: np.ndarray  # (capacity,) uint8 1 = written since the last dirty snapshot
    keys: np.ndarray  # (table size,) int64 brick keys, EMPTY where free
    vals: np.ndarray  # (table size,) int64 the slot of each key
    meta: np.ndarray  # int64 [bricks in use, shift, room a stopped kernel asked for]


class Update(NamedTuple):
    """How a cell's update goes (as the dense kernels' Cells, without the arrays)."""

    lo: np.int32
    hi: np.int32
    keep: np.int64
    stamp: np.int64  # this sensing's stamp (0 without forgetting)


def update(lo=-32767, hi=32767, keep=65536, stamp=0) -> Update:
    return Update(np.int32(lo), np.int32(hi), np.int64(keep), np.int64(stamp))


# ---------------------------------------------------------------- the hash


@njit(cache=True, nogil=True, inline="always")
def pack(bi, bj, bk):
    return (np.int64(bi) << 42) | (np.int64(bj) << 21) | np.int64(bk)


@njit(cache=True, nogil=True, inline="always")
def unpack(key):
    return (key >> 42) & KEY_MASK, (key >> 21) & KEY_MASK, key & KEY_MASK


@njit(cache=True, nogil=True, inline="always")
def hash_of(key, mask):
    h = key ^ (key >> 29)
    h = h * np.int64(-7046029254386353131)  # 0x9E3779B97F4A7C15, wrapping
    h = h ^ (h >> 32)
    return h & mask


@njit(cache=True, nogil=True, inline="always")
def find(keys, vals, key):
    """The slot of brick key, or -1."""
    mask = keys.size - 1
    h = hash_of(key, mask)
    while True:
        k = keys[h]
        if k == key:
            return vals[h]
        if k == EMPTY:
            return -1
        h = (h + 1) & mask


@njit(cache=True, nogil=True)
def get_slot(keys, vals, slot_keys, dirty, meta, key):
    """The slot of brick key, allocated if new (the caller made room), marked dirty."""
    mask = keys.size - 1
    h = hash_of(key, mask)
    while True:
        k = keys[h]
        if k == key:
            s = vals[h]
            break
        if k == EMPTY:
            s = meta[0]
            if s >= slot_keys.size or 2 * (s + 1) > keys.size:
                # a kernel's room bound fell short: refuse rather than write past the pool
                raise RuntimeError("sparse grid: brick pool full (a room bound fell short)")
            meta[0] = s + 1
            keys[h] = key
            vals[h] = s
            slot_keys[s] = key
            break
        h = (h + 1) & mask
    dirty[s] = 1
    return s


@njit(cache=True, nogil=True, inline="always")
def slot_of(keys, vals, slot_keys, dirty, meta, key):
    """get_slot, with the lookup of a brick already there inlined (the common case: a call
    costs as much as the lookup)."""
    s = find(keys, vals, key)
    if s < 0:
        return get_slot(keys, vals, slot_keys, dirty, meta, key)
    dirty[s] = 1
    return s


@njit(cache=True, nogil=True)
def rehash(slot_keys, n, keys, vals):
    """Fill an empty table (keys all EMPTY) with the first n slots' keys."""
    mask = keys.size - 1
    for s in range(n):
        key = slot_keys[s]
        h = hash_of(key, mask)
        while keys[h] != EMPTY:
            h = (h + 1) & mask
        keys[h] = key
        vals[h] = s


@njit(cache=True, nogil=True)
def find_many(keys, vals, query):
    """The slot of each key in query (-1 where absent)."""
    out = np.empty(query.size, np.int64)
    for q in range(query.size):
        out[q] = find(keys, vals, query[q])
    return out


@njit(cache=True, nogil=True)
def allocate(store, query):
    """Allocate the bricks of keys query (the caller made room); returns their slots."""
    slot_keys, dirty, keys, vals, meta = store[2:]
    out = np.empty(query.size, np.int64)
    for q in range(query.size):
        out[q] = get_slot(keys, vals, slot_keys, dirty, meta, query[q])
    return out


@njit(cache=True, nogil=True, inline="always")
def room(meta, slot_keys, keys, need):
    """Whether need more bricks fit the pool and keep the table at most half full; if not,
    meta[2] = need (for the caller's growth)."""
    n = meta[0] + need
    if n <= slot_keys.size and 2 * n <= keys.size:
        return True
    meta[2] = need
    return False


@njit(cache=True, nogil=True, inline="always")
def local(i, j, k, m, s, s2):
    return ((i & m) << s2) | ((j & m) << s) | (k & m)


@njit(cache=True, nogil=True, inline="always")
def put(pool, mark, idx, value, upd, forgetting):
    """Add value to cell idx (mark: the flat marks)."""
    lo, hi, keep, stamp = upd
    if forgetting:
        add_forgetting(pool, mark, idx, value, lo, hi, keep, stamp)
    else:
        add_plain(pool, mark, idx, value, lo, hi, keep, stamp)


# ---------------------------------------------------------------- thin rays


@njit(cache=True, nogil=True)
def points(store, upd, rays, dims, order, q0, hits, counters):
    """Plain thin rays (arguments.PointRays) in order[q0:]; as thin.thin_points: every visited
    cell but the last gets the miss, the last the hit when the ray ends inside the grid (hit_ok),
    all misses before any hit (hits collects the hit cells' pool indices, counters holds
    [updates, hits so far] across resumed calls). Returns where it stopped: len(order) when done
    (and the hits are added), else the ray that needs more room."""
    pool, mark, slot_keys, dirty, keys, vals, meta = store
    g0s, g1s, hit_ok, miss, hit = rays
    nx, ny, nz = dims
    forgetting = mark.ndim == 2
    mark = mark.reshape(-1)
    sh = meta[1]
    m = (1 << sh) - 1
    s2 = 2 * sh
    s3 = 3 * sh
    n = order.size
    one_origin = g0s.shape[0] == 1
    o_in, starts = origin_starts(g0s, nx, ny, nz)
    updates = counters[0]
    n_hits = counters[1]
    cur = np.int64(-1)
    base = np.int64(0)
    for q in range(q0, n):
        r = order[q]
        ro = 0 if one_origin else r
        ox = g0s[ro, 0]
        oy = g0s[ro, 1]
        oz = g0s[ro, 2]
        ex = g1s[r, 0]
        ey = g1s[r, 1]
        ez = g1s[r, 2]
        ok_hit = hit_ok[r]
        if ex == ox and ey == oy and ez == oz:
            ci = math.floor(ox)
            cj = math.floor(oy)
            ck = math.floor(oz)
            if ok_hit and 0 <= ci < nx and 0 <= cj < ny and 0 <= ck < nz:
                if not room(meta, slot_keys, keys, 1):
                    counters[0] = updates
                    counters[1] = n_hits
                    return q
                key = pack(ci >> sh, cj >> sh, ck >> sh)
                if key != cur:
                    cur = key
                    base = slot_of(keys, vals, slot_keys, dirty, meta, key) << s3
                hits[n_hits] = base + local(ci, cj, ck, m, sh, s2)
                n_hits += 1
                updates += 1
            continue
        ok, i, j, k, steps, hit_here, dx, dy, dz, invx, invy, invz = ray_start(
            ox, oy, oz, ex, ey, ez, nx, ny, nz, 0, nx, o_in, starts
        )
        if not ok:
            continue
        if not room(meta, slot_keys, keys, (steps >> sh) + 4):
            counters[0] = updates
            counters[1] = n_hits
            return q
        updates += steps + 1
        sx = 1 if dx > 0.0 else -1
        sy = 1 if dy > 0.0 else -1
        sz = 1 if dz > 0.0 else -1
        bx = i + (1 if dx > 0.0 else 0)
        by = j + (1 if dy > 0.0 else 0)
        bz = k + (1 if dz > 0.0 else 0)
        tx = (bx - ox) * invx if dx != 0.0 else INF
        ty = (by - oy) * invy if dy != 0.0 else INF
        tz = (bz - oz) * invz if dz != 0.0 else INF
        # The cell's pool index moves with the walk; a step that leaves the brick (its local
        # coordinate wraps) looks the next one up.
        dix = sx << s2
        diy = sy << sh
        diz = sz
        wx = 0 if sx > 0 else m
        wy = 0 if sy > 0 else m
        wz = 0 if sz > 0 else m
        stale = True
        idx = np.int64(0)
        for s in range(steps + 1):
            if stale:
                key = pack(i >> sh, j >> sh, k >> sh)
                if key != cur:
                    cur = key
                    base = slot_of(keys, vals, slot_keys, dirty, meta, key) << s3
                idx = base + local(i, j, k, m, sh, s2)
                stale = False
            if s == steps:
                if hit_here and ok_hit:
                    hits[n_hits] = idx
                    n_hits += 1
                else:
                    put(pool, mark, idx, miss, upd, forgetting)
                break
            put(pool, mark, idx, miss, upd, forgetting)
            if tx <= ty and tx <= tz:
                i += sx
                bx += sx
                tx = (bx - ox) * invx
                idx += dix
                stale = (i & m) == wx
            elif ty <= tz:
                j += sy
                by += sy
                ty = (by - oy) * invy
                idx += diy
                stale = (j & m) == wy
            else:
                k += sz
                bz += sz
                tz = (bz - oz) * invz
                idx += diz
                stale = (k & m) == wz
    for h in range(n_hits):
        put(pool, mark, hits[h], hit, upd, forgetting)
    counters[0] = updates
    counters[1] = 0
    return n


@njit(cache=True, nogil=True)
def thin_model(store, upd, rays, table, dims, q0, counters):
    """Sensor-model thin rays (arguments.ModelRays) from ray q0 on, as thin.thin_model: a cell
    whose centre projects to d >= 0 along the ray gets table[level, row_start + floor(d * kd)]
    inside the ray's row. counters[0] accumulates the updates. Returns where it stopped."""
    pool, mark, slot_keys, dirty, keys, vals, meta = store
    g0s = rays.g0s
    g1s = rays.g1s
    dirs = rays.dirs
    lvl = rays.level
    row_start = rays.row_start
    row_len = rays.row_len
    kd = rays.kd
    nx, ny, nz = dims
    forgetting = mark.ndim == 2
    mark = mark.reshape(-1)
    sh = meta[1]
    m = (1 << sh) - 1
    s2 = 2 * sh
    s3 = 3 * sh
    updates = counters[0]
    one_origin = g0s.shape[0] == 1
    o_in, starts = origin_starts(g0s, nx, ny, nz)
    cur = np.int64(-1)
    base = np.int64(0)
    n = g1s.shape[0]
    for r in range(q0, n):
        ro = 0 if one_origin else r
        ox = g0s[ro, 0]
        oy = g0s[ro, 1]
        oz = g0s[ro, 2]
        if g1s[r, 0] == ox and g1s[r, 1] == oy and g1s[r, 2] == oz:
            continue
        ok, i, j, k, steps, _, dx, dy, dz, invx, invy, invz = ray_start(
            ox, oy, oz, g1s[r, 0], g1s[r, 1], g1s[r, 2], nx, ny, nz, 0, nx, o_in, starts
        )
        if not ok:
            continue
        if not room(meta, slot_keys, keys, (steps >> sh) + 4):
            counters[0] = updates
            return r
        sx = 1 if dx > 0.0 else -1
        sy = 1 if dy > 0.0 else -1
        sz = 1 if dz > 0.0 else -1
        bx = i + (1 if dx > 0.0 else 0)
        by = j + (1 if dy > 0.0 else 0)
        bz = k + (1 if dz > 0.0 else 0)
        tx = (bx - ox) * invx if dx != 0.0 else INF
        ty = (by - oy) * invy if dy != 0.0 else INF
        tz = (bz - oz) * invz if dz != 0.0 else INF
        ux = dirs[r, 0]
        uy = dirs[r, 1]
        uz = dirs[r, 2]
        rs = row_start[r]
        rl = row_len[r]
        kr = kd[r]
        q = lvl[r]
        px = (i + 0.5 - ox) * ux
        py = (j + 0.5 - oy) * uy
        pz = (k + 0.5 - oz) * uz
        dix = sx << s2
        diy = sy << sh
        diz = sz
        wx = 0 if sx > 0 else m
        wy = 0 if sy > 0 else m
        wz = 0 if sz > 0 else m
        stale = True  # idx is the cell's pool index unless the walk left its brick since
        idx = np.int64(0)
        for s in range(steps + 1):
            dd = px + py + pz
            if dd >= 0.0:
                db = int(dd * kr)
                if db < rl:
                    value = table[q, rs + db]
                    if value != 0:
                        if stale:
                            key = pack(i >> sh, j >> sh, k >> sh)
                            if key != cur:
                                cur = key
                                base = slot_of(keys, vals, slot_keys, dirty, meta, key) << s3
                            idx = base + local(i, j, k, m, sh, s2)
                            stale = False
                        put(pool, mark, idx, value, upd, forgetting)
                        updates += 1
            if s == steps:
                break
            if tx <= ty and tx <= tz:
                i += sx
                bx += sx
                tx = (bx - ox) * invx
                px = (i + 0.5 - ox) * ux
                idx += dix
                stale = stale or (i & m) == wx
            elif ty <= tz:
                j += sy
                by += sy
                ty = (by - oy) * invy
                py = (j + 0.5 - oy) * uy
                idx += diy
                stale = stale or (j & m) == wy
            else:
                k += sz
                bz += sz
                tz = (bz - oz) * invz
                pz = (k + 0.5 - oz) * uz
                idx += diz
                stale = stale or (k & m) == wz
    counters[0] = updates
    return n


# ---------------------------------------------------------------- fat rays


@njit(cache=True, nogil=True, inline="always")
def cell_of(perm, p, jb, kc):
    """Grid (i, j, k) of the fat sweep's (plane, b, c): perm 0 sweeps x (b y, c z), 1 sweeps y
    (b x, c z), 2 sweeps z (b x, c y)."""
    if perm == 0:
        return p, jb, kc
    if perm == 1:
        return jb, p, kc
    return jb, kc, p


@njit(cache=True, nogil=True, boundscheck=False)
def fat(store, upd, rays, tables, dims, order, q0, counters):
    """Fat rays (arguments.ModelRays, arguments.FatTables) in order[q0:], as fat.fat_rays over
    the whole grid: the same planes, bounds and per-cell expressions on its three paths (one
    run of r-constant d bins, two runs, the general lookup), so each cell gets the same value in
    the same ray order; a brick is allocated only where a cell gets a nonzero value.
    counters[0] accumulates the updates. Returns where it stopped."""
    pool, mark, slot_keys, dirty, keys, vals, meta = store
    g0s = rays.g0s
    dirs = rays.dirs
    lengths = rays.lengths
    lvl = rays.level
    row_start = rays.row_start
    row_len = rays.row_len
    kd = rays.kd
    kr = rays.kr
    r_ray = rays.r_ray
    table2, nr_prof, r_prefix, prof_sq, flat_value, run_end = tables
    nx, ny, nz = dims
    forgetting = mark.ndim == 2
    mark = mark.reshape(-1)
    sh = meta[1]
    bsz = 1 << sh
    m = bsz - 1
    s2 = 2 * sh
    s3 = 3 * sh
    updates = counters[0]
    cur = np.int64(-1)
    base = np.int64(0)
    n = order.size
    for q_ray in range(q0, n):
        r = order[q_ray]
        ux = dirs[r, 0]
        uy = dirs[r, 1]
        uz = dirs[r, 2]
        ax = abs(ux)
        ay = abs(uy)
        az = abs(uz)
        if ax >= ay and ax >= az:
            ga, gb, gc = g0s[r, 0], g0s[r, 1], g0s[r, 2]
            ua, ub, uc = ux, uy, uz
            na, nb, nc = nx, ny, nz
            perm = 0
        elif ay >= az:
            ga, gb, gc = g0s[r, 1], g0s[r, 0], g0s[r, 2]
            ua, ub, uc = uy, ux, uz
            na, nb, nc = ny, nx, nz
            perm = 1
        else:
            ga, gb, gc = g0s[r, 2], g0s[r, 0], g0s[r, 1]
            ua, ub, uc = uz, ux, uy
            na, nb, nc = nz, nx, ny
            perm = 2
        cstride = bsz if perm == 2 else 1  # the c axis's step in a brick's cells
        aua = abs(ua)
        rs = row_start[r]
        rl = row_len[r]
        q = lvl[r]
        kdr = kd[r]
        krr = kr[r]
        kr2 = krr * krr
        length = lengths[r]
        rmax = r_ray[r] * (1.0 + 1e-9) + 1e-7
        sina = math.sqrt(max(0.0, 1.0 - ua * ua))
        h = rmax * sina / aua
        a0 = ga
        a1 = ga + ua * length
        amin = min(a0, a1) - rmax * sina - 1e-7
        amax = max(a0, a1) + rmax * sina + 1e-7
        p_lo = max(0, math.ceil(amin - 0.5))
        p_hi = min(na - 1, math.floor(amax - 0.5))
        b_lo_cap = 0
        b_hi_cap = nb - 1
        inv_ua = 1.0 / ua
        eb_scale = math.sqrt(max(0.0, 1.0 - uc * uc)) / aua
        ec_scale = math.sqrt(max(0.0, 1.0 - ub * ub)) / aua
        if p_hi < p_lo:
            continue
        # Bricks the ray could allocate: per layer of bsz planes, the bricks spanned by the
        # sections' bounding box (their centres move at most bsz cells along b and c per layer).
        ebx = rmax * eb_scale + 2.0
        ecx = rmax * ec_scale + 2.0
        per_b = int((bsz * abs(ub) / aua + 2.0 * ebx) / bsz) + 2
        per_c = int((bsz * abs(uc) / aua + 2.0 * ecx) / bsz) + 2
        need = ((p_hi - p_lo) // bsz + 2) * per_b * per_c
        if not room(meta, slot_keys, keys, need):
            counters[0] = updates
            return q_ray
        inv_kr = 1.0 / krr
        inv_kd = 1.0 / kdr
        delta = (rmax * eb_scale + 1e-6) * abs(ub) + (rmax * ec_scale + 1e-6) * abs(uc) + 1e-6
        klo = 0.0
        khi = 0.0
        seg_lo = 1.0
        seg_hi = 0.0
        thr = 0.0
        value = np.int32(0)
        eb = 0.0
        ec = 0.0
        eb_lo = eb_hi = ec_lo = ec_hi = 0.0
        p = p_lo if ua > 0.0 else p_hi
        pstep = 1 if ua > 0.0 else -1
        fp = p + 0.5
        fstep = float(pstep)
        p -= pstep
        for _ in range(p_hi - p_lo + 1):
            p += pstep
            wa = fp - ga
            fp += fstep
            tp = wa * inv_ua
            if tp + h < 0.0 or tp - h >= length:
                continue
            uniform = seg_lo <= tp <= seg_hi
            if not uniform:
                klo = (tp - delta) * kdr - 1e-6
                khi = (tp + delta) * kdr + 1e-6
                if klo > 0.0 and khi < rl:
                    b0 = int(klo)
                    last = run_end[rs + b0] - rs
                    if int(khi) <= last:
                        uniform = True
                        seg_lo = tp
                        seg_hi = ((last + 1) - 2e-6) * inv_kd - delta
                        dbt = math.floor((seg_hi + h) * kdr)
                        if dbt >= rl:
                            dbt = rl - 1
                        R = (r_prefix[rs + dbt] * inv_kr) * (1.0 + 1e-9) + 1e-7
                        eb = R * eb_scale
                        ec = R * ec_scale
                        eb_lo = (_OFF + 0.5 + 1e-6) + eb
                        eb_hi = (_OFF - 0.5 + 1e-6) + eb
                        ec_lo = (_OFF + 0.5 + 1e-6) + ec
                        ec_hi = (_OFF - 0.5 + 1e-6) + ec
                        thr = prof_sq[rs + b0]
                        value = np.int32(flat_value[q, rs + b0])
            if uniform:
                if value == 0:
                    continue
                qb = gb + tp * ub
                qc = gc + tp * uc
                # fat.fat_rays' truncating floor and ceil, the same expressions
                jb_lo = max(b_lo_cap, _OFF - int(eb_lo - qb))
                jb_hi = min(b_hi_cap, int(qb + eb_hi) - _OFF)
                kc_lo = max(0, _OFF - int(ec_lo - qc))
                kc_hi = min(nc - 1, int(qc + ec_hi) - _OFF)
                waua = wa * ua
                wawa = wa * wa
                fj = jb_lo + 0.5
                for jb in range(jb_lo, jb_hi + 1):
                    wb = fj - gb
                    fj += 1.0
                    dab = waua + wb * ub
                    sab = wawa + wb * wb
                    fk = kc_lo + 0.5
                    # along the row, the pool index steps by cstride until the row leaves the
                    # brick (stale: look the next one up at its first cell in the beam)
                    stale = True
                    idx = np.int64(0)
                    for kc in range(kc_lo, kc_hi + 1):
                        wc = fk - gc
                        fk += 1.0
                        dd = dab + wc * uc
                        r2 = (sab + wc * wc) - dd * dd
                        if r2 * kr2 < thr:
                            if stale:
                                i, j, k = cell_of(perm, p, jb, kc)
                                key = pack(i >> sh, j >> sh, k >> sh)
                                if key != cur:
                                    cur = key
                                    base = slot_of(keys, vals, slot_keys, dirty, meta, key) << s3
                                idx = base + local(i, j, k, m, sh, s2)
                                stale = False
                            put(pool, mark, idx, value, upd, forgetting)
                            updates += 1
                        idx += cstride
                        stale = stale or ((kc + 1) & m) == 0
                continue
            two = False
            bnd = 0.0
            thr_a = 0.0
            thr_b = 0.0
            val_a = np.int32(0)
            val_b = np.int32(0)
            top = int(khi)
            if klo < 0.0:
                if khi > 0.0 and top < rl and top <= run_end[rs] - rs:
                    two = True
                    thr_b = prof_sq[rs]
                    val_b = np.int32(flat_value[q, rs])
            else:
                b0 = int(klo)
                e0 = run_end[rs + b0] - rs
                if e0 >= 0 and top > e0:
                    if e0 + 1 >= rl:
                        two = True
                    elif top < rl and top <= run_end[rs + e0 + 1] - rs:
                        two = True
                        thr_b = prof_sq[rs + e0 + 1]
                        val_b = np.int32(flat_value[q, rs + e0 + 1])
                    if two:
                        bnd = float(e0 + 1)
                        thr_a = prof_sq[rs + b0]
                        val_a = np.int32(flat_value[q, rs + b0])
            if two and val_a == 0 and val_b == 0:
                continue
            dbt = math.floor((tp + h) * kdr)
            if dbt >= rl:
                dbt = rl - 1
            if dbt < 0:
                continue
            rp = r_prefix[rs + dbt]
            if rp == 0:
                continue
            R = (rp * inv_kr) * (1.0 + 1e-9) + 1e-7
            qb = gb + tp * ub
            qc = gc + tp * uc
            ebp = R * eb_scale
            ecp = R * ec_scale
            jb_lo = max(b_lo_cap, math.ceil(qb - ebp - 0.5 - 1e-9))
            jb_hi = min(b_hi_cap, math.floor(qb + ebp - 0.5 + 1e-9))
            kc_lo = max(0, math.ceil(qc - ecp - 0.5 - 1e-9))
            kc_hi = min(nc - 1, math.floor(qc + ecp - 0.5 + 1e-9))
            waua = wa * ua
            wawa = wa * wa
            for jb in range(jb_lo, jb_hi + 1):
                wb = jb + 0.5 - gb
                dab = waua + wb * ub
                sab = wawa + wb * wb
                for kc in range(kc_lo, kc_hi + 1):
                    wc = kc + 0.5 - gc
                    dd = dab + wc * uc
                    val = np.int32(0)
                    if two:
                        r2 = (sab + wc * wc) - dd * dd
                        in_a = dd * kdr < bnd
                        th = thr_a if in_a else thr_b
                        if r2 * kr2 < th:
                            val = val_a if in_a else val_b
                    else:
                        if dd < 0.0:
                            continue
                        db = math.floor(dd * kdr)
                        if db >= rl:
                            continue
                        r2 = (sab + wc * wc) - dd * dd
                        if r2 < 0.0:
                            r2 = 0.0
                        np_ = nr_prof[rs + db]
                        x2 = r2 * kr2
                        if x2 >= np_ * np_:
                            continue
                        rb = int(math.sqrt(x2))
                        if rb >= np_:
                            rb = np_ - 1
                        val = np.int32(table2[q, rs + db, rb])
                    if val != 0:
                        i, j, k = cell_of(perm, p, jb, kc)
                        key = pack(i >> sh, j >> sh, k >> sh)
                        if key != cur:
                            cur = key
                            base = slot_of(keys, vals, slot_keys, dirty, meta, key) << s3
                        put(pool, mark, base + local(i, j, k, m, sh, s2), val, upd, forgetting)
                        updates += 1
    counters[0] = updates
    return n


# ---------------------------------------------------------------- forgetting's passes


@njit(cache=True, nogil=True)
def decay_bricks(pool, mark, dirty, n, shift, keep, stamp, marked):
    """Trim the cells of the first n bricks (with marked, only those whose mark != stamp);
    returns cells changed. A brick with a changed cell is marked dirty."""
    b3 = 1 << (3 * shift)
    changed = 0
    for s in range(n):
        before = changed
        for c in range(s * b3, (s + 1) * b3):
            v = np.int32(pool[c])
            if v != 0 and (not marked or mark[c] != stamp):
                nv = decayed(v, keep)
                if nv != v:
                    pool[c] = nv
                    changed += 1
        if changed != before:
            dirty[s] = 1
    return changed


@njit(cache=True, nogil=True)
def blur_needs(store, dims):
    """Keys of the absent bricks (inside the grid) next to a face of a brick whose face layer
    holds evidence: a blur can move evidence into them."""
    pool, slot_keys, keys, vals, meta = (
        store.pool,
        store.slot_keys,
        store.keys,
        store.vals,
        store.meta,
    )
    nx, ny, nz = dims
    sh = meta[1]
    bsz = 1 << sh
    m = bsz - 1
    s2 = 2 * sh
    b3 = 1 << (3 * sh)
    nb = ((nx + m) >> sh, (ny + m) >> sh, (nz + m) >> sh)
    n = meta[0]
    out = np.empty(6 * n, np.int64)
    count = 0
    for s in range(n):
        bi, bj, bk = unpack(slot_keys[s])
        for axis in range(3):
            for side in range(2):
                nbc = [bi, bj, bk]
                nbc[axis] += -1 if side == 0 else 1
                if nbc[axis] < 0 or nbc[axis] >= nb[axis]:
                    continue
                key = pack(nbc[0], nbc[1], nbc[2])
                if find(keys, vals, key) >= 0:
                    continue
                layer = 0 if side == 0 else m
                any_ = False
                for u in range(bsz):
                    for w in range(bsz):
                        if axis == 0:
                            off = (layer << s2) | (u << sh) | w
                        elif axis == 1:
                            off = (u << s2) | (layer << sh) | w
                        else:
                            off = (u << s2) | (w << sh) | layer
                        if pool[s * b3 + off] != 0:
                            any_ = True
                            break
                    if any_:
                        break
                if any_:
                    out[count] = key
                    count += 1
    return out[:count]


@njit(cache=True, nogil=True, inline="always")
def _neighbour(src, self_base, nb_slot, li, lo_edge, at_grid_edge, v, off_in, off_nb, b3):
    """A face neighbour's value: in this brick (li not at lo_edge), in the next brick (nb_slot,
    0 when absent), or the cell itself at the grid's edge."""
    if at_grid_edge:
        return v
    if li != lo_edge:
        return np.int32(src[self_base + off_in])
    if nb_slot < 0:
        return np.int32(0)
    return np.int32(src[nb_slot * b3 + off_nb])


@njit(cache=True, nogil=True)
def blur_bricks(src, store, dims, weight):
    """store.pool = src blended toward the mean of its 6 face neighbours (decay.blur6 cell for
    cell: missing neighbours beyond the grid count as the cell itself, absent bricks as 0)."""
    pool, slot_keys, dirty, keys, vals, meta = (
        store.pool,
        store.slot_keys,
        store.dirty,
        store.keys,
        store.vals,
        store.meta,
    )
    nx, ny, nz = dims
    sh = meta[1]
    bsz = 1 << sh
    m = bsz - 1
    s2 = 2 * sh
    b3 = 1 << (3 * sh)
    n = meta[0]
    nbs = np.empty(6, np.int64)
    for s in range(n):
        bi, bj, bk = unpack(slot_keys[s])
        nbs[0] = find(keys, vals, pack(bi - 1, bj, bk)) if bi > 0 else -1
        nbs[1] = find(keys, vals, pack(bi + 1, bj, bk))
        nbs[2] = find(keys, vals, pack(bi, bj - 1, bk)) if bj > 0 else -1
        nbs[3] = find(keys, vals, pack(bi, bj + 1, bk))
        nbs[4] = find(keys, vals, pack(bi, bj, bk - 1)) if bk > 0 else -1
        nbs[5] = find(keys, vals, pack(bi, bj, bk + 1))
        sb = s * b3
        changed = False
        for li in range(bsz):
            gi = (bi << sh) + li
            if gi >= nx:
                break
            for lj in range(bsz):
                gj = (bj << sh) + lj
                if gj >= ny:
                    break
                for lk in range(bsz):
                    gk = (bk << sh) + lk
                    if gk >= nz:
                        break
                    off = (li << s2) | (lj << sh) | lk
                    v = np.int32(src[sb + off])
                    t = np.int32(0)
                    t += _neighbour(src, sb, nbs[0], li, 0, gi == 0, v, off - (1 << s2),
                                    (m << s2) | (lj << sh) | lk, b3)  # fmt: skip
                    t += _neighbour(src, sb, nbs[1], li, m, gi == nx - 1, v, off + (1 << s2),
                                    (lj << sh) | lk, b3)  # fmt: skip
                    t += _neighbour(src, sb, nbs[2], lj, 0, gj == 0, v, off - (1 << sh),
                                    (li << s2) | (m << sh) | lk, b3)  # fmt: skip
                    t += _neighbour(src, sb, nbs[3], lj, m, gj == ny - 1, v, off + (1 << sh),
                                    (li << s2) | lk, b3)  # fmt: skip
                    t += _neighbour(src, sb, nbs[4], lk, 0, gk == 0, v, off - 1,
                                    (li << s2) | (lj << sh) | m, b3)  # fmt: skip
                    t += _neighbour(src, sb, nbs[5], lk, m, gk == nz - 1, v, off + 1,
                                    (li << s2) | (lj << sh), b3)  # fmt: skip
                    diff = np.int64(t) - 6 * np.int64(v)
                    step = (
                        diff * weight // (6 * 65536)
                        if diff >= 0
                        else -((-diff) * weight // (6 * 65536))
                    )
                    nv = v + step
                    if nv != v:
                        changed = True
                    pool[sb + off] = nv
        if changed:
            dirty[s] = 1


# ---------------------------------------------------------------- reading


@njit(cache=True, nogil=True)
def gather(store, cells):
    """Evidence of cells (N, 3), all inside the grid (0 in absent bricks)."""
    pool, keys, vals, meta = store.pool, store.keys, store.vals, store.meta
    sh = meta[1]
    m = (1 << sh) - 1
    s2 = 2 * sh
    s3 = 3 * sh
    out = np.zeros(cells.shape[0], np.int16)
    cur = np.int64(-1)
    slot = np.int64(-1)
    for c in range(cells.shape[0]):
        i = cells[c, 0]
        j = cells[c, 1]
        k = cells[c, 2]
        key = pack(i >> sh, j >> sh, k >> sh)
        if key != cur:
            cur = key
            slot = find(keys, vals, key)
        if slot >= 0:
            out[c] = pool[(slot << s3) + local(i, j, k, m, sh, s2)]
    return out


@njit(cache=True, nogil=True)
def fill_box(pool, slot_keys, slots, shift, lo, out):
    """Copy the cells of bricks slots that fall in the box of out (its first cell at lo) into
    out; cells of the box in no listed brick are left as they are."""
    bsz = 1 << shift
    b3 = 1 << (3 * shift)
    s2 = 2 * shift
    ni, nj, nk = out.shape
    for q in range(slots.size):
        s = slots[q]
        bi, bj, bk = unpack(slot_keys[s])
        i0 = (bi << shift) - lo[0]
        j0 = (bj << shift) - lo[1]
        k0 = (bk << shift) - lo[2]
        for li in range(max(0, -i0), min(bsz, ni - i0)):
            for lj in range(max(0, -j0), min(bsz, nj - j0)):
                row = s * b3 + (li << s2) + (lj << shift)
                for lk in range(max(0, -k0), min(bsz, nk - k0)):
                    out[i0 + li, j0 + lj, k0 + lk] = pool[row + lk]


# ---------------------------------------------------------------- adding evidence


@njit(cache=True, nogil=True)
def add_box(store, lo, block, clamp_lo, clamp_hi, counters):
    """Add block (int16, its first cell at lo, inside the grid) cell by cell into the bricks,
    saturating at [clamp_lo, clamp_hi] (independent evidence: log-odds add). A brick is allocated
    (the caller made room for every brick the block overlaps) only where the block holds a
    nonzero cell, and marked dirty where a cell changed. counters: [cells changed, bricks
    allocated]."""
    pool, slot_keys, dirty, keys, vals, meta = (
        store.pool,
        store.slot_keys,
        store.dirty,
        store.keys,
        store.vals,
        store.meta,
    )
    sh = meta[1]
    bsz = np.int64(1) << sh
    s2 = 2 * sh
    s3 = 3 * sh
    ni, nj, nk = block.shape
    for bi in range(lo[0] >> sh, ((lo[0] + ni - 1) >> sh) + 1):
        i0 = max(bi << sh, lo[0])
        i1 = min((bi + 1) << sh, lo[0] + ni)
        for bj in range(lo[1] >> sh, ((lo[1] + nj - 1) >> sh) + 1):
            j0 = max(bj << sh, lo[1])
            j1 = min((bj + 1) << sh, lo[1] + nj)
            for bk in range(lo[2] >> sh, ((lo[2] + nk - 1) >> sh) + 1):
                k0 = max(bk << sh, lo[2])
                k1 = min((bk + 1) << sh, lo[2] + nk)
                nonzero = False
                for i in range(i0, i1):
                    for j in range(j0, j1):
                        for k in range(k0, k1):
                            if block[i - lo[0], j - lo[1], k - lo[2]] != 0:
                                nonzero = True
                                break
                        if nonzero:
                            break
                    if nonzero:
                        break
                if not nonzero:
                    continue
                key = pack(bi, bj, bk)
                s = find(keys, vals, key)
                if s < 0:
                    s = get_slot(keys, vals, slot_keys, dirty, meta, key)
                    counters[1] += 1
                base = s << s3
                changed = False
                for i in range(i0, i1):
                    for j in range(j0, j1):
                        row = base + ((i & (bsz - 1)) << s2) + ((j & (bsz - 1)) << sh)
                        for k in range(k0, k1):
                            b = np.int32(block[i - lo[0], j - lo[1], k - lo[2]])
                            if b == 0:
                                continue
                            idx = row + (k & (bsz - 1))
                            v = np.int32(pool[idx]) + b
                            if v < clamp_lo:
                                v = clamp_lo
                            elif v > clamp_hi:
                                v = clamp_hi
                            if v != pool[idx]:
                                pool[idx] = v
                                changed = True
                                counters[0] += 1
                if changed:
                    dirty[s] = 1
