"""Plain numpy references for the grid kernels: different algorithms, the same definitions.

Thin rays: the cells of a segment found by sorting every plane crossing and taking the cell at the
middle of each interval between crossings (no incremental stepping). Fat rays: every cell of the
grid tested against the beam (no sweep). Updates are applied ray by ray with saturation.
"""

from __future__ import annotations

import numpy as np


def clip_segment(g0, g1, dims):
    t0, t1 = 0.0, 1.0
    d = g1 - g0
    for a in range(3):
        if d[a] == 0.0:
            if g0[a] < 0 or g0[a] >= dims[a]:
                return None
            continue
        inv = 1.0 / d[a]
        ta, tb = (0.0 - g0[a]) * inv, (dims[a] - g0[a]) * inv
        ta, tb = min(ta, tb), max(ta, tb)
        t0, t1 = max(t0, ta), min(t1, tb)
    if t0 >= t1:
        return None
    return t0, t1


def traverse(g0, g1, dims):
    """Cells (K, 3) of the segment g0 -> g1 (cell units) inside the grid, in order."""
    g0 = np.asarray(g0, float)
    g1 = np.asarray(g1, float)
    d = g1 - g0
    if not d.any():
        c = np.floor(g0).astype(np.int64)
        inside = ((c >= 0) & (c < np.asarray(dims))).all()
        return c[None] if inside else np.zeros((0, 3), np.int64)
    clip = clip_segment(g0, g1, dims)
    if clip is None:
        return np.zeros((0, 3), np.int64)
    t0, t1 = clip
    ts = [t0, t1]
    for a in range(3):
        if d[a] == 0.0:
            continue
        lo, hi = sorted((g0[a] + t0 * d[a], g0[a] + t1 * d[a]))
        planes = np.arange(np.ceil(lo), np.floor(hi) + 1)
        t = (planes - g0[a]) / d[a]
        ts.extend(t[(t > t0) & (t < t1)].tolist())
    ts = np.unique(np.array(ts))
    mids = (ts[:-1] + ts[1:]) / 2
    cells = np.floor(g0[None] + mids[:, None] * d[None]).astype(np.int64)
    cells = np.clip(cells, 0, np.asarray(dims) - 1)
    keep = np.ones(len(cells), bool)
    keep[1:] = (cells[1:] != cells[:-1]).any(axis=1)
    return cells[keep]


def ends_inside(g0, g1, dims):
    clip = clip_segment(np.asarray(g0, float), np.asarray(g1, float), dims)
    inside = bool(((np.asarray(g1) >= 0) & (np.asarray(g1) < np.asarray(dims))).all())
    return clip is not None and clip[1] == 1.0 and inside


def apply(grid, cells, values, lo=-32767, hi=32767):
    if len(cells) == 0:
        return
    i, j, k = cells[:, 0], cells[:, 1], cells[:, 2]
    grid[i, j, k] = np.clip(grid[i, j, k].astype(np.int64) + values, lo, hi)


def insert_points(grid, g0s, g1s, miss, hit, hit_ok=None, lo=-32767, hi=32767):
    """Every ray's misses, ray after ray, then every ray's hit (the kernel's order)."""
    dims = grid.shape
    hits = []
    for r in range(len(g0s)):
        cells = traverse(g0s[r], g1s[r], dims)
        if len(cells) == 0:
            continue
        zero = not (np.asarray(g1s[r]) - np.asarray(g0s[r])).any()
        ok = True if hit_ok is None else bool(hit_ok[r])
        if zero:
            if ok:
                hits.append(cells[-1])
            continue
        if ok and ends_inside(g0s[r], g1s[r], dims):
            hits.append(cells[-1])
            cells = cells[:-1]
        apply(grid, cells, np.full(len(cells), miss, np.int64), lo, hi)  # distinct cells
    for c in hits:
        apply(grid, c[None], np.array([hit]), lo, hi)


def insert_thin_model(grid, plan, lo=-32767, hi=32767):
    t = plan.tables
    dims = grid.shape
    g1s = plan.g0 + plan.dirs * plan.lengths[:, None]
    for r in range(len(plan.g0)):
        o = plan.g0[r]
        cells = traverse(o, g1s[r], dims)
        if len(cells) == 0:
            continue
        u = plan.dirs[r]
        c = cells.astype(np.float64)
        dd = (
            (c[:, 0] + 0.5 - o[0]) * u[0]
            + (c[:, 1] + 0.5 - o[1]) * u[1]
            + (c[:, 2] + 0.5 - o[2]) * u[2]
        )
        ok = dd >= 0
        db = np.floor(np.where(ok, dd, 0) * plan.kd[r]).astype(np.int64)
        ok &= db < plan.row_len[r]
        vals = np.zeros(len(cells), np.int64)
        vals[ok] = t.thin[plan.level[r], plan.row_start[r] + db[ok]]
        nz = vals != 0
        apply(grid, cells[nz], vals[nz], lo, hi)


_ORDERS = {0: (0, 1, 2), 1: (1, 0, 2), 2: (2, 0, 1)}


def fat_cells(dims, plan, r):
    """(cells, values) of fat ray r, by testing every cell of the grid."""
    t = plan.tables
    u = plan.dirs[r]
    au = np.abs(u)
    if au[0] >= au[1] and au[0] >= au[2]:
        order = _ORDERS[0]
    elif au[1] >= au[2]:
        order = _ORDERS[1]
    else:
        order = _ORDERS[2]
    a, b, c = order
    idx = np.indices(dims).reshape(3, -1).T
    w = [(idx[:, ax].astype(np.float64) + 0.5 - plan.g0[r][ax]) for ax in range(3)]
    dd = (w[a] * u[a] + w[b] * u[b]) + w[c] * u[c]
    s = (w[a] * w[a] + w[b] * w[b]) + w[c] * w[c]
    r2 = np.maximum(s - dd * dd, 0.0)
    ok = dd >= 0
    db = np.floor(np.where(ok, dd, 0) * plan.kd[r]).astype(np.int64)
    ok &= db < plan.row_len[r]
    rows = plan.row_start[r] + np.where(ok, db, 0)
    nprof = t.nr_prof[rows].astype(np.int64)
    kr = plan.kr[r]
    x2 = r2 * (kr * kr)
    ok &= x2 < nprof * nprof
    rb = np.minimum(np.sqrt(x2).astype(np.int64), np.maximum(nprof - 1, 0))
    vals = np.zeros(len(idx), np.int64)
    vals[ok] = t.fat[plan.level[r], rows[ok], rb[ok]]
    nz = vals != 0
    return idx[nz], vals[nz]


def ray_bins(d, bins=64):
    """Each ray's azimuth bin: of the diamond angle of (dx, dy) in [0, 4), 0 for dx = dy = 0."""
    dx, dy = d[:, 0], d[:, 1]
    h = np.abs(dx) + np.abs(dy)
    with np.errstate(invalid="ignore", divide="ignore"):
        da = np.where(
            dy >= 0, np.where(dx >= 0, dy / h, 1 - dx / h), np.where(dx < 0, 2 - dy / h, 3 + dx / h)
        )
    da = np.where(h == 0, 0.0, da)
    return np.minimum((da * (bins / 4)).astype(np.int64), bins - 1)


def ray_order(d, bins=64):
    """The kernels' ray order: a stable sort by azimuth bin."""
    return np.argsort(ray_bins(d, bins), kind="stable")


def insert_fat_model(grid, plan, lo=-32767, hi=32767, order=None):
    for r in range(len(plan.g0)) if order is None else order:
        cells, vals = fat_cells(grid.shape, plan, r)
        apply(grid, cells, vals, lo, hi)


def plan_model_rays(spec, model, origins, endpoints, weights, disparities):
    """grid.plan_model_rays in numpy: (g0, dirs, lengths, row_start, row_len, kd, kr, r_ray,
    level) of the rays with evidence."""
    t = model.tables(spec.cell_size)
    D = np.maximum(1, np.rint(disparities)).astype(np.int64)
    q = np.rint(weights * (model.levels - 1)).astype(np.int64)
    v = endpoints - origins
    dist = np.sqrt((v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1]) + v[:, 2] * v[:, 2])
    keep = (q > 0) & (t.max_disparity >= D) & (dist > 0)
    D, q, v, dist, o = D[keep], q[keep], v[keep], dist[keep], origins[keep]
    stretch = dist / t.nominal_range_m[D]
    ok = (stretch > 0.25) & (stretch < 4.0)
    D, q, v, dist, stretch, o = D[ok], q[ok], v[ok], dist[ok], stretch[ok], o[ok]
    row_len = t.row_len[D]
    row_start = t.row_start[D]
    kr = t.r_bins_per_cell / stretch
    return (
        (o - np.asarray(spec.origin)) / spec.cell_size,
        v / dist[:, None],
        row_len * stretch,
        row_start,
        row_len,
        1.0 / stretch,
        kr,
        t.r_prefix[row_start + row_len - 1] / kr,
        q,
    )
