"""numba kernels of the planner (private; the validated API is in robot.py, cmap.py, check.py,
astar.py). Each kernel has a plain numpy reference in tests/planner.

Conventions shared by every kernel:
- S is the log of the no-collision probability of one pose, S = sum log(1 - p_map * p_robot) over
  the robot's voxels; P = 1 - exp(S). Every term is <= 0, so a partial sum is an upper bound on S
  and sum(mass * log(1 - max p)) over blocks is a lower bound (log(1 - p r) >= r log(1 - p) for
  r in [0, 1], by concavity).
- kind of a pose result: 0 = certified below the threshold (S is a lower bound, P an upper bound),
  1 = exact, 2 = certified at or above the threshold (S is an upper bound, P a lower bound),
  -1 = not evaluated.
- mode: 0 = coarse to fine, stop a pose as soon as its verdict is certain; 1 = coarse to fine,
  exact wherever a pose is not certified below the threshold; 2 = dense brute force (every voxel).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

KIND_UPPER = 0
KIND_EXACT = 1
KIND_LOWER = 2
KIND_NONE = -1

# ----------------------------------------------------------------------- robot rasterization


@njit(cache=True)
def rasterize(
    kind, boxes, cyls, vox, vorigin, vcs, cs, nh, R, kz0, nzr, sxy, sz, out
):  # pragma: no cover - compiled
    """out[h, a, b, c]: mean robot occupancy over sxy*sxy*sz subsamples of the voxel at offset
    (a - R, b - R, kz0 + c) cells from the anchor cell, the robot's origin at the anchor cell's
    centre (xy) and on the ground layer's bottom (z), rotated by heading 2 pi h / nh. A subsample's
    occupancy is the largest probability of the primitives holding it (kind 0: boxes, cyls), or of
    the voxel holding it (kind 1: vox with corner vorigin and voxel size vcs)."""
    W = 2 * R + 1
    inv = 1.0 / (sxy * sxy * sz)
    nb = boxes.shape[0]
    nc = cyls.shape[0]
    zlo = np.empty(nb + nc)
    zhi = np.empty(nb + nc)
    pr = np.empty(nb + nc)
    for q in range(nb):
        zlo[q], zhi[q], pr[q] = boxes[q, 2], boxes[q, 5], boxes[q, 6]
    for q in range(nc):
        zlo[nb + q], zhi[nb + q], pr[nb + q] = cyls[q, 2], cyls[q, 2] + cyls[q, 4], cyls[q, 5]
    hold = np.empty(nb + nc, dtype=np.int64)
    out[:, :, :, :] = 0.0
    for h in range(nh):
        th = 2.0 * math.pi * h / nh
        ct = math.cos(th)
        st = math.sin(th)
        for a in range(W):
            for b in range(W):
                x0 = (a - R - 0.5) * cs
                y0 = (b - R - 0.5) * cs
                for u in range(sxy):
                    x = x0 + (u + 0.5) * cs / sxy
                    for v in range(sxy):
                        y = y0 + (v + 0.5) * cs / sxy
                        xr = ct * x + st * y
                        yr = -st * x + ct * y
                        if kind == 0:
                            nh_ = 0
                            for q in range(nb):
                                if (
                                    boxes[q, 0] <= xr < boxes[q, 3]
                                    and boxes[q, 1] <= yr < boxes[q, 4]
                                ):
                                    hold[nh_] = q
                                    nh_ += 1
                            for q in range(nc):
                                dx = xr - cyls[q, 0]
                                dy = yr - cyls[q, 1]
                                if dx * dx + dy * dy <= cyls[q, 3] * cyls[q, 3]:
                                    hold[nh_] = nb + q
                                    nh_ += 1
                            if nh_ == 0:
                                continue
                            for c in range(nzr):
                                z0 = (kz0 + c) * cs
                                acc = 0.0
                                for w in range(sz):
                                    z = z0 + (w + 0.5) * cs / sz
                                    best = 0.0
                                    for e in range(nh_):
                                        q = hold[e]
                                        if zlo[q] <= z < zhi[q] and pr[q] > best:
                                            best = pr[q]
                                    acc += best
                                out[h, a, b, c] += acc * inv
                        else:
                            va = math.floor((xr - vorigin[0]) / vcs)
                            vb = math.floor((yr - vorigin[1]) / vcs)
                            if va < 0 or vb < 0 or va >= vox.shape[0] or vb >= vox.shape[1]:
                                continue
                            for c in range(nzr):
                                z0 = (kz0 + c) * cs
                                acc = 0.0
                                for w in range(sz):
                                    z = z0 + (w + 0.5) * cs / sz
                                    vc = math.floor((z - vorigin[2]) / vcs)
                                    if 0 <= vc < vox.shape[2]:
                                        acc += vox[va, vb, vc]
                                out[h, a, b, c] += acc * inv


# ----------------------------------------------------------------------- map preparation


@njit(cache=True)
def band_max(P3, k_lo, k_hi, prior, pad, out):  # pragma: no cover - compiled
    """out (nx + 2 pad, ny + 2 pad): max of P3[i, j, k_lo:k_hi] (prior where the band leaves the
    grid in z, and everywhere in the padding)."""
    nx, ny, nz = P3.shape
    outside_z = k_lo < 0 or k_hi > nz
    a = max(k_lo, 0)
    b = min(k_hi, nz)
    out[:, :] = prior
    for i in range(nx):
        for j in range(ny):
            m = prior if outside_z else 0.0
            for k in range(a, b):
                v = P3[i, j, k]
                if v > m:
                    m = v
            out[i + pad, j + pad] = m


@njit(cache=True)
def max_pool2(src, out):  # pragma: no cover - compiled
    """out[I, J] = max of src over the 2 x 2 block (2I.., 2J..), ragged edges included."""
    nx, ny = src.shape
    out[:, :] = 0.0
    for i in range(nx):
        for j in range(ny):
            v = src[i, j]
            if v > out[i >> 1, j >> 1]:
                out[i >> 1, j >> 1] = v


# ----------------------------------------------------------------------- one pose


@njit(cache=True)
def _col_exact(L3, P3, prior, i, j, kbase, n, rs, r):  # pragma: no cover - compiled
    nx, ny, nz = L3.shape
    s = 0.0
    if i < 0 or j < 0 or i >= nx or j >= ny:
        for t in range(n):
            s += math.log1p(-prior * r[rs + t])
        return s
    for t in range(n):
        k = kbase + t
        rv = r[rs + t]
        if k < 0 or k >= nz:
            s += math.log1p(-prior * rv)
        elif rv == 1.0:
            s += L3[i, j, k]
        elif rv > 0.0:
            s += math.log1p(-np.float64(P3[i, j, k]) * rv)
    return s


@njit(cache=True)
def pose_eval(
    i, j, h, mode, t_log, slack, eps_col,
    L3, P3, prior, kg,
    col_start, col_di, col_dj, col_k0, col_n, col_rs, col_m, r,
    band, lv_off, lv_ny, pad, nlev,
    c_base, c_start, c_ci, c_cj, c_m, nh,
):  # fmt: skip  # pragma: no cover - compiled
    """(S, kind, level) of the robot with heading template h anchored at fine cell (i, j)."""
    c0 = col_start[h]
    c1 = col_start[h + 1]
    if mode == 2:
        s = 0.0
        for c in range(c0, c1):
            s += _col_exact(
                L3, P3, prior, i + col_di[c], j + col_dj[c], kg + col_k0[c], col_n[c], col_rs[c], r
            )
        return s, KIND_EXACT, 0
    ip = i + pad
    jp = j + pad
    for lv in range(nlev, 0, -1):
        msk = (1 << lv) - 1
        idx = c_base[lv] + (h << (2 * lv)) + ((ip & msk) << lv) + (jp & msk)
        bi = ip >> lv
        bj = jp >> lv
        off = lv_off[lv]
        ny_l = lv_ny[lv]
        s = 0.0
        for e in range(c_start[idx], c_start[idx + 1]):
            s += c_m[e] * band[off + (bi + c_ci[e]) * ny_l + bj + c_cj[e]]
        if s > t_log + slack:
            return s, KIND_UPPER, lv
    ny0 = lv_ny[0]
    s_lo = 0.0
    s_hi = 0.0
    for c in range(c0, c1):
        b = band[(ip + col_di[c]) * ny0 + jp + col_dj[c]]
        if b == 0.0:
            continue
        bound = col_m[c] * b
        if bound > -eps_col:
            s_lo += bound
        else:
            ex = _col_exact(
                L3, P3, prior, i + col_di[c], j + col_dj[c], kg + col_k0[c], col_n[c], col_rs[c], r
            )
            s_lo += ex
            s_hi += ex
            if mode == 0 and s_hi <= t_log - slack:
                return s_hi, KIND_LOWER, 0
    if s_lo > t_log + slack:
        return s_lo, KIND_UPPER, 0
    s = s_hi
    for c in range(c0, c1):
        b = band[(ip + col_di[c]) * ny0 + jp + col_dj[c]]
        if b == 0.0:
            continue
        if col_m[c] * b > -eps_col:
            s += _col_exact(
                L3, P3, prior, i + col_di[c], j + col_dj[c], kg + col_k0[c], col_n[c], col_rs[c], r
            )
    return s, KIND_EXACT, 0


@njit(cache=True)
def heading_index(yaw, nh):
    h = math.floor(yaw * nh / (2.0 * math.pi) + 0.5)
    return ((h % nh) + nh) % nh


@njit(cache=True)
def check_poses(
    poses, ox, oy, cs, mode, stop_at_first, t_log, slack, eps_col,
    L3, P3, prior, kg,
    col_start, col_di, col_dj, col_k0, col_n, col_rs, col_m, r,
    band, lv_off, lv_ny, pad, nlev,
    c_base, c_start, c_ci, c_cj, c_m, nh,
    out_s, out_kind, out_level,
):  # fmt: skip  # pragma: no cover - compiled
    """Evaluate poses (N, 3) in order; returns the index of the first conflict or -1. With
    stop_at_first the poses after the first conflict stay unevaluated (kind -1)."""
    first = -1
    for q in range(poses.shape[0]):
        out_kind[q] = KIND_NONE
    for q in range(poses.shape[0]):
        i = math.floor((poses[q, 0] - ox) / cs)
        j = math.floor((poses[q, 1] - oy) / cs)
        h = heading_index(poses[q, 2], nh)
        s, kind, lv = pose_eval(
            i, j, h, mode, t_log, slack, eps_col, L3, P3, prior, kg,
            col_start, col_di, col_dj, col_k0, col_n, col_rs, col_m, r,
            band, lv_off, lv_ny, pad, nlev, c_base, c_start, c_ci, c_cj, c_m, nh,
        )  # fmt: skip
        out_s[q] = s
        out_kind[q] = kind
        out_level[q] = lv
        conflict = kind == KIND_LOWER or (kind == KIND_EXACT and s <= t_log + slack)
        if conflict and first < 0:
            first = q
            if stop_at_first:
                break
    return first


# ----------------------------------------------------------------------- A*


@njit(cache=True)
def edge_check(
    x0, y0, th0, x1, y1, th1, spacing, radius, t_log, slack, eps_col, ox, oy, cs,
    L3, P3, prior, kg,
    col_start, col_di, col_dj, col_k0, col_n, col_rs, col_m, r,
    band, lv_off, lv_ny, pad, nlev,
    c_base, c_start, c_ci, c_cj, c_m, nh,
):  # fmt: skip  # pragma: no cover - compiled
    """Poses along the line (x0, y0, th0) -> (x1, y1, th1), heading turning evenly by the shorter
    way, first pose excluded. Returns (blocked, lowest S seen, poses evaluated)."""
    dth = (th1 - th0 + math.pi) % (2.0 * math.pi) - math.pi
    dist = math.hypot(x1 - x0, y1 - y0)
    n = math.ceil((dist + radius * abs(dth)) / spacing - 1e-12)
    if n < 1:
        n = 1
    smin = 0.0
    for q in range(1, n + 1):
        f = q / n
        x = x0 + (x1 - x0) * f
        y = y0 + (y1 - y0) * f
        th = th0 + dth * f
        i = math.floor((x - ox) / cs)
        j = math.floor((y - oy) / cs)
        h = heading_index(th, nh)
        s, kind, _lv = pose_eval(
            i, j, h, 0, t_log, slack, eps_col, L3, P3, prior, kg,
            col_start, col_di, col_dj, col_k0, col_n, col_rs, col_m, r,
            band, lv_off, lv_ny, pad, nlev, c_base, c_start, c_ci, c_cj, c_m, nh,
        )  # fmt: skip
        if s < smin:
            smin = s
        if kind == KIND_LOWER or (kind == KIND_EXACT and s <= t_log + slack):
            return True, smin, q
    return False, smin, n


@njit(cache=True)
def _heap_push(hf, hs, size, f, s):
    i = size
    hf[i] = f
    hs[i] = s
    while i > 0:
        p = (i - 1) >> 1
        if hf[p] <= hf[i]:
            break
        hf[p], hf[i] = hf[i], hf[p]
        hs[p], hs[i] = hs[i], hs[p]
        i = p
    return size + 1


@njit(cache=True)
def _heap_pop(hf, hs, size):
    f = hf[0]
    s = hs[0]
    size -= 1
    hf[0] = hf[size]
    hs[0] = hs[size]
    i = 0
    while True:
        a = 2 * i + 1
        if a >= size:
            break
        b = a + 1
        c = b if (b < size and hf[b] < hf[a]) else a
        if hf[i] <= hf[c]:
            break
        hf[c], hf[i] = hf[i], hf[c]
        hs[c], hs[i] = hs[i], hs[c]
        i = c
    return f, s, size


@njit(cache=True)
def astar(
    sx, sy, sth, gx, gy, gth, step, nu, nv, u0, v0, dirs, yaws,
    spacing, radius, t_log, slack, eps_col, risk_weight, turn_cost, h_weight, goal_tol,
    max_expansions, ox, oy, cs, x_lo, y_lo, x_hi, y_hi,
    L3, P3, prior, kg,
    col_start, col_di, col_dj, col_k0, col_n, col_rs, col_m, r,
    band, lv_off, lv_ny, pad, nlev,
    c_base, c_start, c_ci, c_cj, c_m, nh,
    g, parent, closed, hf, hs, state, htab,
):  # fmt: skip  # pragma: no cover - compiled
    """A* over lattice states (u, v, d): position (sx + (u - u0) step, sy + (v - v0) step),
    heading yaws[d] along dirs[d]. Actions: one lattice step forward along dirs[d], or a turn in
    place to d +- 1. Edge cost: length + turn_cost |turn| + risk_weight * (-log(1 - P_max)); an
    edge with a pose at or above the threshold is not taken. htab[u * nv + v]: an admissible
    cost-to-go per lattice position (inf: the goal cannot be reached from there).

    Resumable: `state` holds [heap size, expansions, goal state, status, poses checked, started];
    status 0 running, 1 found, 2 exhausted, 3 budget spent. Returns the status."""
    nd = dirs.shape[0]
    size = state[0]
    exp = state[1]
    if state[5] == 0:
        state[5] = 1
        for d in range(nd):
            blocked, smin, npose = edge_check(
                sx, sy, sth, sx, sy, yaws[d], spacing, radius, t_log, slack, eps_col, ox, oy, cs,
                L3, P3, prior, kg, col_start, col_di, col_dj, col_k0, col_n, col_rs, col_m, r,
                band, lv_off, lv_ny, pad, nlev, c_base, c_start, c_ci, c_cj, c_m, nh,
            )  # fmt: skip
            state[4] += npose
            if blocked:
                continue
            dth = abs((yaws[d] - sth + math.pi) % (2.0 * math.pi) - math.pi)
            cost = turn_cost * dth + risk_weight * (-smin)
            s = (u0 * nv + v0) * nd + d
            if cost < g[s]:
                g[s] = cost
                parent[s] = -1
                hval = h_weight * htab[u0 * nv + v0]
                if hval < math.inf:
                    size = _heap_push(hf, hs, size, cost + hval, s)
    budget = exp + max_expansions
    while size > 0:
        if exp >= budget:
            state[0] = size
            state[1] = exp
            state[3] = 3
            return 3
        _f, s, size = _heap_pop(hf, hs, size)
        if closed[s]:
            continue
        closed[s] = 1
        exp += 1
        d = s % nd
        uv = s // nd
        u = uv // nv
        v = uv % nv
        x = sx + (u - u0) * step
        y = sy + (v - v0) * step
        if math.hypot(gx - x, gy - y) <= goal_tol:
            # final connection: face the goal, drive to it, turn to the goal heading
            ok = True
            cur = yaws[d]
            dist = math.hypot(gx - x, gy - y)
            if dist > 1e-9:
                face = math.atan2(gy - y, gx - x)
                blocked, smin, npose = edge_check(
                    x, y, cur, x, y, face, spacing, radius, t_log, slack, eps_col, ox, oy, cs,
                    L3, P3, prior, kg, col_start, col_di, col_dj, col_k0, col_n, col_rs, col_m, r,
                    band, lv_off, lv_ny, pad, nlev, c_base, c_start, c_ci, c_cj, c_m, nh,
                )  # fmt: skip
                state[4] += npose
                ok = not blocked
                if ok:
                    blocked, smin2, npose = edge_check(
                        x, y, face, gx, gy, face, spacing, radius, t_log, slack, eps_col, ox, oy,
                        cs, L3, P3, prior, kg, col_start, col_di, col_dj, col_k0, col_n, col_rs,
                        col_m, r, band, lv_off, lv_ny, pad, nlev, c_base, c_start, c_ci, c_cj,
                        c_m, nh,
                    )  # fmt: skip
                    state[4] += npose
                    ok = not blocked
                    smin = min(smin, smin2)

                cur = face
            if ok:
                blocked, smin, npose = edge_check(
                    gx, gy, cur, gx, gy, gth, spacing, radius, t_log, slack, eps_col, ox, oy, cs,
                    L3, P3, prior, kg, col_start, col_di, col_dj, col_k0, col_n, col_rs, col_m, r,
                    band, lv_off, lv_ny, pad, nlev, c_base, c_start, c_ci, c_cj, c_m, nh,
                )  # fmt: skip
                state[4] += npose
                if not blocked:
                    state[0] = size
                    state[1] = exp
                    state[2] = s
                    state[3] = 1
                    return 1
        for a in range(3):
            if a == 0:
                nu_ = u + dirs[d, 0]
                nv_ = v + dirs[d, 1]
                nd_ = d
            else:
                nu_ = u
                nv_ = v
                nd_ = (d + (1 if a == 1 else nd - 1)) % nd
            if nu_ < 0 or nv_ < 0 or nu_ >= nu or nv_ >= nv:
                continue
            x1 = sx + (nu_ - u0) * step
            y1 = sy + (nv_ - v0) * step
            if not (x_lo <= x1 < x_hi and y_lo <= y1 < y_hi):
                continue
            s1 = (nu_ * nv + nv_) * nd + nd_
            if closed[s1]:
                continue
            blocked, smin, npose = edge_check(
                x, y, yaws[d], x1, y1, yaws[nd_], spacing, radius, t_log, slack, eps_col, ox, oy,
                cs, L3, P3, prior, kg, col_start, col_di, col_dj, col_k0, col_n, col_rs, col_m, r,
                band, lv_off, lv_ny, pad, nlev, c_base, c_start, c_ci, c_cj, c_m, nh,
            )  # fmt: skip
            state[4] += npose
            if blocked:
                continue
            if a == 0:
                length = math.hypot(x1 - x, y1 - y)
            else:
                length = turn_cost * abs(
                    (yaws[nd_] - yaws[d] + math.pi) % (2.0 * math.pi) - math.pi
                )
            cost = g[s] + length + risk_weight * (-smin)
            if cost < g[s1]:
                g[s1] = cost
                parent[s1] = s
                hval = h_weight * htab[nu_ * nv + nv_]
                if hval < math.inf:
                    size = _heap_push(hf, hs, size, cost + hval, s1)
    state[0] = size
    state[1] = exp
    state[3] = 2
    return 2


@njit(cache=True)
def lattice_heuristic(free, dirs, step, sx, sy, u0, v0, gx, gy, tol, out, hf, hs):
    """Cost-to-go on the relaxed problem: positions (u, v) that `free` marks as possibly free at
    some heading, joined by the lattice's forward moves (length only; turns and intermediate poses
    ignored), from the goal region (positions within tol of the goal, starting at their straight
    distance). A lower bound of every true plan's remaining cost; at least the straight distance."""
    nu, nv = free.shape
    nd = dirs.shape[0]
    out[:] = math.inf
    size = 0
    for u in range(nu):
        for v in range(nv):
            if free[u, v]:
                d = math.hypot(gx - (sx + (u - u0) * step), gy - (sy + (v - v0) * step))
                if d <= tol:
                    out[u * nv + v] = d
                    size = _heap_push(hf, hs, size, d, u * nv + v)
    while size > 0:
        f, s, size = _heap_pop(hf, hs, size)
        if f > out[s]:
            continue
        u = s // nv
        v = s % nv
        for k in range(nd):
            a = u + dirs[k, 0]
            b = v + dirs[k, 1]
            if a < 0 or b < 0 or a >= nu or b >= nv or not free[a, b]:
                continue
            nf = f + step * math.hypot(dirs[k, 0], dirs[k, 1])
            if nf < out[a * nv + b]:
                out[a * nv + b] = nf
                size = _heap_push(hf, hs, size, nf, a * nv + b)
    for u in range(nu):
        for v in range(nv):
            d = math.hypot(gx - (sx + (u - u0) * step), gy - (sy + (v - v0) * step))
            if out[u * nv + v] < d:
                out[u * nv + v] = d
