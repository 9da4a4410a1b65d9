"""Fat rays: a sweep over the cell planes perpendicular to the ray's dominant axis (the one that
makes the sections of the evidence cylinder least eccentric).

On each plane only the rows and columns inside the section's ellipse, bounded by the model's
per-distance radius profile, are visited; each visited cell's (d, r) is computed exactly from its
centre and looked up in the model's (d, r) table. Most planes lie inside one run of d bins whose
evidence does not depend on r (the model's runs, `model.run_tables`): there a cell needs only its
r2 against the run's profile, and the table lookups, the d bin and the square root drop out of the
inner loop (same expressions, same results).

fat_rays is built twice from one source: on vector's hand-written operations (fat_rays) and on
their plain twins (fat_rays_portable); the two give the same grids.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from stereogrid.grid._kernels import portable, vector
from stereogrid.grid._kernels.cells import add_forgetting, add_plain
from stereogrid.grid._kernels.plan import ORDER_MIN, ORIGIN, ray_order

# The cell this many planes further along the ray is prefetched (see traverse.AHEAD_THIN).
AHEAD_FAT = 12

# floor(x) = int(x + _OFF) - _OFF for x > -_OFF and ceil(x) = _OFF - int(_OFF - x) for x < _OFF: one
# truncating conversion instead of a rounding and a conversion. Only used for conservative bounds
# (with margins far above the 2^-28 rounding of the offset), in grids shorter than _OFF.
_OFF = 1 << 24


def _build(ops):
    """fat_rays over ops, the module of the low-level operations (vector or portable)."""

    @njit(cache=True, nogil=True, boundscheck=False)
    def fat_rays(cells, rays, tables, x_lo, x_hi):
        """Throw fat rays (ModelRays: origin g0s, unit direction dirs, a row of the (level, d, r)
        table per ray; tables: FatTables) into the slab [x_lo, x_hi) of cells.grid; returns the
        number of cell updates.

        With the ray's axes ordered (a, b, c) = dominant first (ties to the lower axis) and w =
        the cell centre minus g0 in that order: d = (wa*ua + wb*ub) + wc*uc,
        s = (wa*wa + wb*wb) + wc*wc, r2 = max(s - d*d, 0). The cell is in the beam when 0 <= d,
        db = floor(d * kd) < row_len and r2 * kr^2 < nr_prof[db]^2; it then gets
        table2[level, row_start + db, rb] with rb = min(floor(sqrt(r2 * kr^2)), nr_prof[db] - 1).
        r_prefix (running max of nr_prof along a row) and r_ray (the ray's largest radius, cells)
        bound the sweep.

        Fast path: on a plane whose candidate cells all have d bins inside one run of r-constant
        bins (run_end, model.run_tables), every cell's value is that run's flat_value and the test
        reduces to r2 * kr^2 < prof_sq; a run, once found, serves every following plane of the ray
        it covers (its planes' axis parameter lies in [seg_lo, seg_hi]). The same floating-point
        expressions decide each cell on both paths, so the results equal the general path's
        exactly.

        From ORDER_MIN rays on, the rays go in ray_order's azimuth order (on the bench's stereo
        cloud about 5 % faster than raster order); the order only shows where additions saturate.
        """
        grid, mark, lo, hi, keep, stamp = cells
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
        # Forgetting is decided by mark's type (3D: one stamp per cell; 1D: none), so each case
        # compiles to its own loop without a per-cell branch.
        forgetting = mark.ndim == 3
        nx, ny, nz = grid.shape
        flat = grid.reshape(-1)
        mflat = mark.reshape(-1)
        updates = 0
        n = g0s.shape[0]
        # the rays in azimuth order, as the points kernel walks them (fewer cache lines in flight)
        order = ray_order(ORIGIN, dirs) if n >= ORDER_MIN else np.arange(n)
        for q_ray in range(n):
            r = order[q_ray]
            ux = dirs[r, 0]
            uy = dirs[r, 1]
            uz = dirs[r, 2]
            ax = abs(ux)
            ay = abs(uy)
            az = abs(uz)
            # (a, b, c): the sweep axis first. Strides in cells of the flat C-order grid.
            if ax >= ay and ax >= az:
                ga, gb, gc = g0s[r, 0], g0s[r, 1], g0s[r, 2]
                ua, ub, uc = ux, uy, uz
                na, nb, nc = nx, ny, nz
                sa, sb, sc = ny * nz, nz, 1
                xaxis = 0
            elif ay >= az:
                ga, gb, gc = g0s[r, 1], g0s[r, 0], g0s[r, 2]
                ua, ub, uc = uy, ux, uz
                na, nb, nc = ny, nx, nz
                sa, sb, sc = nz, ny * nz, 1
                xaxis = 1
            else:
                ga, gb, gc = g0s[r, 2], g0s[r, 0], g0s[r, 1]
                ua, ub, uc = uz, ux, uy
                na, nb, nc = nz, nx, ny
                sa, sb, sc = 1, ny * nz, nz
                xaxis = 1
            aua = abs(ua)
            # The cell AHEAD_FAT planes further along the ray (for prefetching).
            ka = AHEAD_FAT / aua
            ahead = (
                AHEAD_FAT * (sa if ua > 0.0 else -sa) + round(ub * ka) * sb + round(uc * ka) * sc
            )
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
            if xaxis == 0:
                p_lo = max(p_lo, x_lo)
                p_hi = min(p_hi, x_hi - 1)
            else:
                # x is the b axis in both other orderings
                b_lo_cap = x_lo
                b_hi_cap = min(b_hi_cap, x_hi - 1)
            # Half-extents of a plane's section ellipse per unit radius: sqrt(1 - u_c^2) / |u_a|
            # along b, sqrt(1 - u_b^2) / |u_a| along c.
            inv_ua = 1.0 / ua
            eb_scale = math.sqrt(max(0.0, 1.0 - uc * uc)) / aua
            ec_scale = math.sqrt(max(0.0, 1.0 - ub * ub)) / aua
            inv_kr = 1.0 / krr
            inv_kd = 1.0 / kdr
            # A candidate cell of plane p has its centre within (eb, ec) (+ margins) of the axis
            # point, whose d is tp, so its d lies within delta of tp.
            delta = (rmax * eb_scale + 1e-6) * abs(ub) + (rmax * ec_scale + 1e-6) * abs(uc) + 1e-6
            klo = 0.0
            khi = 0.0
            seg_lo = 1.0  # the current run serves planes with seg_lo <= tp <= seg_hi (none yet)
            seg_hi = 0.0
            thr = 0.0
            value = np.int32(0)
            eb = 0.0
            ec = 0.0
            eb_lo = eb_hi = ec_lo = ec_hi = 0.0
            # Planes in order of increasing tp (the order of planes within a ray does not matter:
            # each cell is visited once per ray), so that a run, once found, serves the planes
            # after.
            p = p_lo if ua > 0.0 else p_hi
            pstep = 1 if ua > 0.0 else -1
            fp = p + 0.5
            fstep = float(pstep)
            p -= pstep
            for _ in range(p_hi - p_lo + 1):
                p += pstep
                wa = fp - ga  # == p + 0.5 - ga exactly (fp steps by 1.0 through half-integers)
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
                            # r_prefix is non-decreasing along d: its value at the run's far end
                            # bounds every plane the run serves.
                            dbt = math.floor((seg_hi + h) * kdr)
                            if dbt >= rl:
                                dbt = rl - 1
                            R = (r_prefix[rs + dbt] * inv_kr) * (1.0 + 1e-9) + 1e-7
                            eb = R * eb_scale
                            ec = R * ec_scale
                            # Bound offsets for the truncating floor/ceil below.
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
                    # ceil(qb - eb - 0.5 - 1e-6) and floor(qb + eb - 0.5 + 1e-6), to within 1e-8.
                    jb_lo = max(b_lo_cap, _OFF - int(eb_lo - qb))
                    jb_hi = min(b_hi_cap, int(qb + eb_hi) - _OFF)
                    kc_lo = max(0, _OFF - int(ec_lo - qc))
                    kc_hi = min(nc - 1, int(qc + ec_hi) - _OFF)
                    waua = wa * ua
                    wawa = wa * wa
                    fk0 = kc_lo + 0.5
                    fj = jb_lo + 0.5
                    base = p * sa + jb_lo * sb + kc_lo * sc
                    nk = kc_hi - kc_lo
                    if sc == 1 and nk < 4 and not forgetting:
                        # Rows of consecutive cells, four lanes at a time (the same expressions).
                        v32 = np.int32(value)
                        lo32 = np.int32(lo)
                        hi32 = np.int32(hi)
                        whole = kc_lo + 3 < nc  # four cells inside the grid row
                        for _ in range(jb_lo, jb_hi + 1):
                            ops.prefetch(flat, base + ahead)
                            wb = fj - gb
                            fj += 1.0
                            updates += ops.row4(
                                flat, base, waua + wb * ub, wawa + wb * wb, fk0, gc, uc, nk, kr2,
                                thr, v32, lo32, hi32, whole,
                            )  # fmt: skip
                            base += sb
                        continue
                    for _ in range(jb_lo, jb_hi + 1):
                        wb = fj - gb
                        fj += 1.0
                        dab = waua + wb * ub
                        sab = wawa + wb * wb
                        fk = fk0
                        idx = base
                        base += sb
                        for _ in range(kc_lo, kc_hi + 1):
                            wc = fk - gc
                            fk += 1.0
                            dd = dab + wc * uc
                            r2 = (sab + wc * wc) - dd * dd  # r2 < 0 passes, as max(r2, 0) would
                            if forgetting:
                                if r2 * kr2 < thr:
                                    add_forgetting(flat, mflat, idx, value, lo, hi, keep, stamp)
                                    updates += 1
                            else:
                                # Branch-free: a cell outside the beam is written back unchanged.
                                inside = r2 * kr2 < thr
                                old = np.int32(flat[idx])
                                v = min(max(old + value, lo), hi)
                                flat[idx] = v if inside else old
                                updates += inside
                            idx += sc
                    continue
                # Two runs: the plane's cells have d bins in two adjacent runs (d < 0 and bins past
                # the row's end count as runs without evidence); a cell is in the first when
                # d * kd < bnd, i.e. floor(d * kd) < bnd.
                two = False
                bnd = 0.0
                thr_a = 0.0
                thr_b = 0.0
                val_a = np.int32(0)
                val_b = np.int32(0)
                top = int(khi)  # the plane's highest d bin, when khi > 0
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
                if two and (val_a != 0 or val_b != 0):
                    # The section's bounds exactly as on the general path.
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
                        base = p * sa + jb * sb
                        for kc in range(kc_lo, kc_hi + 1):
                            wc = kc + 0.5 - gc
                            dd = dab + wc * uc
                            r2 = (sab + wc * wc) - dd * dd
                            in_a = dd * kdr < bnd
                            th = thr_a if in_a else thr_b
                            val = val_a if in_a else val_b
                            idx = base + kc * sc
                            if forgetting:
                                if r2 * kr2 < th and val != 0:
                                    add_forgetting(flat, mflat, idx, val, lo, hi, keep, stamp)
                                    updates += 1
                            else:
                                inside = (r2 * kr2 < th) & (val != 0)
                                old = np.int32(flat[idx])
                                v = min(max(old + val, lo), hi)
                                flat[idx] = v if inside else old
                                updates += inside
                    continue
                if two:
                    continue
                # General path: each cell's d bin, profile and r bin looked up.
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
                    base = p * sa + jb * sb
                    for kc in range(kc_lo, kc_hi + 1):
                        wc = kc + 0.5 - gc
                        dd = dab + wc * uc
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
                            if forgetting:
                                add_forgetting(
                                    flat, mflat, base + kc * sc, val, lo, hi, keep, stamp
                                )
                            else:
                                add_plain(flat, mflat, base + kc * sc, val, lo, hi, keep, stamp)
                            updates += 1
        return updates

    return fat_rays


fat_rays = _build(vector)
fat_rays_portable = _build(portable)
FAT = {"vector": fat_rays, "portable": fat_rays_portable}
