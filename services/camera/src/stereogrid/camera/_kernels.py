# ruff: noqa: RUF046  (int() around math.floor keeps numba types explicit)
"""numba kernels of the synthetic world: ray casting, procedural textures, exact ground truth.

Private: the public numpy API (scene.py, render.py) validates inputs before calling these.
A primitive is one row of a float64 table (columns below); rows are grouped by object and each
group has a world bounding box that rays test first.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# primitive table columns
KIND, CX, CY, CZ, R00 = 0, 1, 2, 3, 4  # R: world_from_local, row-major, columns 4..12
HX, HY, HZ = 13, 14, 15
ALBEDO, TEX, CONTRAST, SCALE, SEED, PARAM = 16, 17, 18, 19, 20, 21
NCOL = 22

BOX, CYLINDER, SPHERE = 0, 1, 2
TEX_PLAIN, TEX_NOISE, TEX_CARPET, TEX_TILES, TEX_COAT, TEX_WOOD, TEX_CHECKER = 0, 1, 2, 3, 4, 5, 6
TEX_CARPET_TEXTURED = 7

EPS_T = 1e-7


# --------------------------------------------------------------------- intersection


@njit(cache=True, inline="always")
def _to_local(p, i, x, y, z):
    dx, dy, dz = x - p[i, CX], y - p[i, CY], z - p[i, CZ]
    # local = R^T (world - c)
    lx = p[i, R00 + 0] * dx + p[i, R00 + 3] * dy + p[i, R00 + 6] * dz
    ly = p[i, R00 + 1] * dx + p[i, R00 + 4] * dy + p[i, R00 + 7] * dz
    lz = p[i, R00 + 2] * dx + p[i, R00 + 5] * dy + p[i, R00 + 8] * dz
    return lx, ly, lz


@njit(cache=True, inline="always")
def _dir_local(p, i, x, y, z):
    lx = p[i, R00 + 0] * x + p[i, R00 + 3] * y + p[i, R00 + 6] * z
    ly = p[i, R00 + 1] * x + p[i, R00 + 4] * y + p[i, R00 + 7] * z
    lz = p[i, R00 + 2] * x + p[i, R00 + 5] * y + p[i, R00 + 8] * z
    return lx, ly, lz


@njit(cache=True)
def _hit_t(p, i, ox, oy, oz, dx, dy, dz):
    """Distance along the (unit) ray to primitive i's surface, inf when it misses."""
    lox, loy, loz = _to_local(p, i, ox, oy, oz)
    ldx, ldy, ldz = _dir_local(p, i, dx, dy, dz)
    kind = int(p[i, KIND])
    inf = np.inf
    if kind == BOX:
        tmin, tmax = -inf, inf
        o3 = (lox, loy, loz)
        d3 = (ldx, ldy, ldz)
        h3 = (p[i, HX], p[i, HY], p[i, HZ])
        for a in range(3):
            o, d, h = o3[a], d3[a], h3[a]
            if abs(d) < 1e-15:
                if o < -h or o > h:
                    return inf
            else:
                t1 = (-h - o) / d
                t2 = (h - o) / d
                if t1 > t2:
                    t1, t2 = t2, t1
                if t1 > tmin:
                    tmin = t1
                if t2 < tmax:
                    tmax = t2
                if tmin > tmax:
                    return inf
        if tmin > EPS_T:
            return tmin
        return inf
    if kind == CYLINDER:
        r, hz = p[i, HX], p[i, HZ]
        best = inf
        a = ldx * ldx + ldy * ldy
        if a > 1e-18:
            b = lox * ldx + loy * ldy
            c = lox * lox + loy * loy - r * r
            disc = b * b - a * c
            if disc >= 0.0:
                sq = math.sqrt(disc)
                t = (-b - sq) / a
                if t > EPS_T:
                    z = loz + t * ldz
                    if -hz <= z <= hz:
                        best = t
        if abs(ldz) > 1e-15:
            for zc in (-hz, hz):
                t = (zc - loz) / ldz
                if EPS_T < t < best:
                    x = lox + t * ldx
                    y = loy + t * ldy
                    if x * x + y * y <= r * r:
                        best = t
        return best
    # sphere
    r = p[i, HX]
    b = lox * ldx + loy * ldy + loz * ldz
    c = lox * lox + loy * loy + loz * loz - r * r
    disc = b * b - c
    if disc < 0.0:
        return inf
    t = -b - math.sqrt(disc)
    if t > EPS_T:
        return t
    return inf


@njit(cache=True)
def _hit_detail(p, i, ox, oy, oz, dx, dy, dz, t):
    """World normal and surface texture coordinates (u, v in metres) at distance t."""
    lx, ly, lz = _to_local(p, i, ox + t * dx, oy + t * dy, oz + t * dz)
    kind = int(p[i, KIND])
    nx, ny, nz = 0.0, 0.0, 0.0
    u, v = 0.0, 0.0
    if kind == BOX:
        hx, hy, hz = p[i, HX], p[i, HY], p[i, HZ]
        ex, ey, ez = abs(abs(lx) - hx), abs(abs(ly) - hy), abs(abs(lz) - hz)
        if ex <= ey and ex <= ez:
            nx = 1.0 if lx > 0 else -1.0
            u, v = ly, lz
        elif ey <= ez:
            ny = 1.0 if ly > 0 else -1.0
            u, v = lx, lz
        else:
            nz = 1.0 if lz > 0 else -1.0
            u, v = lx, ly
    elif kind == CYLINDER:
        r, hz = p[i, HX], p[i, HZ]
        rr = math.sqrt(lx * lx + ly * ly)
        if abs(abs(lz) - hz) < abs(rr - r):
            nz = 1.0 if lz > 0 else -1.0
            u, v = lx, ly
        else:
            nx, ny = lx / max(rr, 1e-12), ly / max(rr, 1e-12)
            u, v = math.atan2(ly, lx) * r, lz
    else:
        r = p[i, HX]
        nx, ny, nz = lx / r, ly / r, lz / r
        u = math.atan2(ly, lx) * r
        v = math.asin(max(-1.0, min(1.0, lz / r))) * r
    # normal to world
    wx = p[i, R00 + 0] * nx + p[i, R00 + 1] * ny + p[i, R00 + 2] * nz
    wy = p[i, R00 + 3] * nx + p[i, R00 + 4] * ny + p[i, R00 + 5] * nz
    wz = p[i, R00 + 6] * nx + p[i, R00 + 7] * ny + p[i, R00 + 8] * nz
    # per-face offset so that faces do not share one texture
    return wx, wy, wz, u, v


@njit(cache=True, inline="always")
def _slab(lo, hi, g, ox, oy, oz, ix, iy, iz):
    t1 = (lo[g, 0] - ox) * ix
    t2 = (hi[g, 0] - ox) * ix
    tmin = min(t1, t2)
    tmax = max(t1, t2)
    t1 = (lo[g, 1] - oy) * iy
    t2 = (hi[g, 1] - oy) * iy
    tmin = max(tmin, min(t1, t2))
    tmax = min(tmax, max(t1, t2))
    t1 = (lo[g, 2] - oz) * iz
    t2 = (hi[g, 2] - oz) * iz
    tmin = max(tmin, min(t1, t2))
    tmax = min(tmax, max(t1, t2))
    return tmin, tmax


@njit(cache=True)
def _cast(p, glo, ghi, gstart, gend, ox, oy, oz, dx, dy, dz):
    ix = 1.0 / dx if dx != 0.0 else 1e300
    iy = 1.0 / dy if dy != 0.0 else 1e300
    iz = 1.0 / dz if dz != 0.0 else 1e300
    best = np.inf
    bi = -1
    for g in range(glo.shape[0]):
        tmin, tmax = _slab(glo, ghi, g, ox, oy, oz, ix, iy, iz)
        if tmax < 0.0 or tmin > tmax or tmin > best:
            continue
        for i in range(gstart[g], gend[g]):
            t = _hit_t(p, i, ox, oy, oz, dx, dy, dz)
            if t < best:
                best = t
                bi = i
    return best, bi


# --------------------------------------------------------------------- textures


@njit(cache=True, inline="always")
def _hash(ix, iy, seed):
    h = (ix * 374761393 + iy * 668265263 + seed * 1442695041) & 0xFFFFFFFF
    h = ((h ^ (h >> 13)) * 1274126177) & 0xFFFFFFFF
    h = h ^ (h >> 16)
    return (h & 0xFFFFFF) / 16777216.0


@njit(cache=True)
def value_noise(x, y, seed):
    """Smooth value noise in [0, 1), unit feature size."""
    fx = math.floor(x)
    fy = math.floor(y)
    ix = np.int64(fx)
    iy = np.int64(fy)
    tx = x - fx
    ty = y - fy
    sx = tx * tx * (3.0 - 2.0 * tx)
    sy = ty * ty * (3.0 - 2.0 * ty)
    a = _hash(ix, iy, seed)
    b = _hash(ix + 1, iy, seed)
    c = _hash(ix, iy + 1, seed)
    d = _hash(ix + 1, iy + 1, seed)
    return (a + (b - a) * sx) + ((c + (d - c) * sx) - (a + (b - a) * sx)) * sy


@njit(cache=True, inline="always")
def _fade(wavelength, footprint):
    """Weight of a pattern component of this wavelength seen at this pixel footprint."""
    q = wavelength / max(footprint, 1e-12)
    return min(1.0, max(0.0, (q - 2.0) / 2.0))


@njit(cache=True)
def fbm(x, y, seed, octaves, footprint):
    """Band-limited fractal noise in [0, 1): octaves above the pixel footprint fade to their mean."""
    total = 0.0
    norm = 0.0
    amp = 1.0
    freq = 1.0
    for o in range(octaves):
        w = _fade(1.0 / freq, footprint)
        n = value_noise(x * freq + 17.0 * o, y * freq - 31.0 * o, seed + o)
        total += amp * (w * n + (1.0 - w) * 0.5)
        norm += amp
        amp *= 0.5
        freq *= 2.0
    return total / norm


@njit(cache=True)
def texture(kind, u, v, contrast, scale, seed, param, footprint):
    """Albedo multiplier (about 1) of a procedural texture at surface coordinates (u, v) metres."""
    s = max(scale, 1e-6)
    fp = footprint / s
    x = u / s
    y = v / s
    if kind == TEX_PLAIN:
        return 1.0 + contrast * 2.0 * (fbm(x, y, seed, 3, fp) - 0.5)
    if kind == TEX_NOISE:
        return 1.0 + contrast * 2.0 * (fbm(x, y, seed, 5, fp) - 0.5)
    if kind in (TEX_CARPET, TEX_CARPET_TEXTURED):
        if kind == TEX_CARPET:
            fine = fbm(x, y, seed, 4, fp) - 0.5
        else:
            # Octaves from 4 texture units (4.8 cm for the office) down: the floor keeps a
            # pattern at the pixel footprints a camera 2-6 m away sees.
            fine = fbm(x * 0.25, y * 0.25, seed, 6, fp * 0.25) - 0.5
        coarse = fbm(x * 0.05, y * 0.05, seed + 7, 2, fp * 0.05) - 0.5
        return 1.0 + contrast * 2.0 * fine + contrast * 0.6 * coarse
    if kind == TEX_TILES:
        ix = math.floor(x)
        iy = math.floor(y)
        tile = _hash(np.int64(ix), np.int64(iy), seed) - 0.5
        grout = param / s  # grout width in tile units
        fx = x - ix
        fy = y - iy
        dxg = min(fx, 1.0 - fx)
        dyg = min(fy, 1.0 - fy)
        # anti-aliased grout: coverage of a footprint-wide box
        half = 0.5 * max(fp, 1e-9)
        gx = min(1.0, max(0.0, (grout * 0.5 - (dxg - half)) / (2.0 * half)))
        gy = min(1.0, max(0.0, (grout * 0.5 - (dyg - half)) / (2.0 * half)))
        g = max(gx, gy)
        body = (
            1.0
            + contrast * 2.0 * tile
            + 0.05 * (fbm(x * 4.0, y * 4.0, seed + 3, 3, fp * 4.0) - 0.5)
        )
        return body * (1.0 - g) + 0.55 * g
    if kind == TEX_COAT:
        w1 = _fade(1.0, fp)
        w2 = _fade(0.7, fp)
        band = 0.5 * w1 * math.sin(2.0 * math.pi * x) + 0.5 * w2 * math.sin(2.0 * math.pi * y / 0.7)
        n = fbm(x * 3.0, y * 3.0, seed, 5, fp * 3.0) - 0.5
        return 1.0 + contrast * (0.8 * band + 1.6 * n)
    if kind == TEX_WOOD:
        # irregular grain: stripes whose spacing and strength wander (not a periodic pattern)
        warp = fbm(x, y * 0.4, seed, 3, fp)
        strength = 0.4 + fbm(x * 0.5, y * 0.3, seed + 2, 2, fp * 0.5)
        w = _fade(0.3, fp)
        grain = w * strength * math.sin(2.0 * math.pi * (x + 0.8 * warp))
        n = fbm(x * 3.0, y * 6.0, seed + 1, 4, fp * 6.0) - 0.5
        return 1.0 + contrast * (0.5 * grain + 1.2 * n)
    # checker: per-cell random albedo (books, boxes, labels)
    cell = _hash(np.int64(math.floor(x)), np.int64(math.floor(y)), seed) - 0.5
    n = fbm(x * 3.0, y * 3.0, seed + 5, 3, fp * 3.0) - 0.5
    return 1.0 + contrast * 2.0 * cell + 0.3 * contrast * n


@njit(cache=True)
def _texture_grid(kind, us, vs, contrast, scale, seed, param, footprint):
    out = np.empty(us.shape[0], dtype=np.float64)
    for k in range(us.shape[0]):
        out[k] = texture(kind, us[k], vs[k], contrast, scale, seed, param, footprint)
    return out


# --------------------------------------------------------------------- rendering


@njit(cache=True)
def render(
    origin, R_world_cam, rays, valid, p, glo, ghi, gstart, gend, lights, ambient, pix_angle, shade
):
    """Cast one ray per pixel: z-depth (NaN = no hit), radiance (0 = no hit) and primitive id."""
    H, W = rays.shape[0], rays.shape[1]
    zdepth = np.full((H, W), np.nan, dtype=np.float32)
    radiance = np.zeros((H, W), dtype=np.float32)
    pid = np.full((H, W), -1, dtype=np.int32)
    ox, oy, oz = origin[0], origin[1], origin[2]
    for r in range(H):
        for c in range(W):
            if not valid[r, c]:
                continue
            cxr, cyr, czr = rays[r, c, 0], rays[r, c, 1], rays[r, c, 2]
            dx = R_world_cam[0, 0] * cxr + R_world_cam[0, 1] * cyr + R_world_cam[0, 2] * czr
            dy = R_world_cam[1, 0] * cxr + R_world_cam[1, 1] * cyr + R_world_cam[1, 2] * czr
            dz = R_world_cam[2, 0] * cxr + R_world_cam[2, 1] * cyr + R_world_cam[2, 2] * czr
            t, i = _cast(p, glo, ghi, gstart, gend, ox, oy, oz, dx, dy, dz)
            if i < 0:
                continue
            zdepth[r, c] = t * czr
            pid[r, c] = i
            if not shade:
                continue
            nx, ny, nz, u, v = _hit_detail(p, i, ox, oy, oz, dx, dy, dz, t)
            cosi = nx * dx + ny * dy + nz * dz
            if cosi > 0.0:
                nx, ny, nz = -nx, -ny, -nz
                cosi = -cosi
            footprint = t * pix_angle / max(-cosi, 0.2)
            tex = texture(
                int(p[i, TEX]),
                u,
                v,
                p[i, CONTRAST],
                p[i, SCALE],
                np.int64(p[i, SEED]),
                p[i, PARAM],
                footprint,
            )
            hx, hy, hz = ox + t * dx, oy + t * dy, oz + t * dz
            light = ambient
            for k in range(lights.shape[0]):
                lx, ly, lz = lights[k, 0] - hx, lights[k, 1] - hy, lights[k, 2] - hz
                d2 = lx * lx + ly * ly + lz * lz
                d = math.sqrt(d2)
                ndl = (nx * lx + ny * ly + nz * lz) / d
                if ndl > 0.0:
                    light += lights[k, 3] * ndl / (1.0 + d2 / 9.0)
            radiance[r, c] = p[i, ALBEDO] * max(tex, 0.0) * light
    return zdepth, radiance, pid


# --------------------------------------------------------------------- ground-truth grid


@njit(cache=True, inline="always")
def _inside(p, i, x, y, z, tol):
    lx, ly, lz = _to_local(p, i, x, y, z)
    kind = int(p[i, KIND])
    if kind == BOX:
        return abs(lx) <= p[i, HX] + tol and abs(ly) <= p[i, HY] + tol and abs(lz) <= p[i, HZ] + tol
    if kind == CYLINDER:
        r = p[i, HX] + tol
        return lx * lx + ly * ly <= r * r and abs(lz) <= p[i, HZ] + tol
    r = p[i, HX] + tol
    return lx * lx + ly * ly + lz * lz <= r * r


@njit(cache=True)
def _box_aabb_overlap(p, i, cx, cy, cz, e):
    """Separating-axis test between primitive i (a box) and the cube of centre c, half size e."""
    tx, ty, tz = p[i, CX] - cx, p[i, CY] - cy, p[i, CZ] - cz
    h = (p[i, HX], p[i, HY], p[i, HZ])
    R = p[i, R00 : R00 + 9].reshape(3, 3)
    t = (tx, ty, tz)
    tol = 1e-9
    # world axes
    for a in range(3):
        ra = e
        rb = abs(R[a, 0]) * h[0] + abs(R[a, 1]) * h[1] + abs(R[a, 2]) * h[2]
        if abs(t[a]) > ra + rb + tol:
            return False
    # box axes (columns of R)
    for b in range(3):
        ra = e * (abs(R[0, b]) + abs(R[1, b]) + abs(R[2, b]))
        rb = h[b]
        proj = t[0] * R[0, b] + t[1] * R[1, b] + t[2] * R[2, b]
        if abs(proj) > ra + rb + tol:
            return False
    # cross products world axis a × box axis b
    for a in range(3):
        for b in range(3):
            # axis = e_a × R[:, b]
            ax = 0.0
            ay = 0.0
            az = 0.0
            if a == 0:
                ay, az = -R[2, b], R[1, b]
            elif a == 1:
                ax, az = R[2, b], -R[0, b]
            else:
                ax, ay = -R[1, b], R[0, b]
            n2 = ax * ax + ay * ay + az * az
            if n2 < 1e-18:
                continue
            ra = e * (abs(ax) + abs(ay) + abs(az))
            rb = 0.0
            for k in range(3):
                rb += h[k] * abs(ax * R[0, k] + ay * R[1, k] + az * R[2, k])
            proj = abs(t[0] * ax + t[1] * ay + t[2] * az)
            if proj > ra + rb + tol * math.sqrt(n2):
                return False
    return True


@njit(cache=True)
def _prim_cell_overlap(p, i, cx, cy, cz, e):
    kind = int(p[i, KIND])
    if kind == BOX:
        return _box_aabb_overlap(p, i, cx, cy, cz, e)
    if kind == CYLINDER:
        # upright cylinders only (checked by the scene builder)
        if abs(p[i, CZ] - cz) > p[i, HZ] + e + 1e-9:
            return False
        qx = min(max(p[i, CX], cx - e), cx + e) - p[i, CX]
        qy = min(max(p[i, CY], cy - e), cy + e) - p[i, CY]
        return qx * qx + qy * qy <= p[i, HX] * p[i, HX] + 1e-9
    qx = min(max(p[i, CX], cx - e), cx + e) - p[i, CX]
    qy = min(max(p[i, CY], cy - e), cy + e) - p[i, CY]
    qz = min(max(p[i, CZ], cz - e), cz + e) - p[i, CZ]
    return qx * qx + qy * qy + qz * qz <= p[i, HX] * p[i, HX] + 1e-9


@njit(cache=True)
def _corners_inside(p, i, cx, cy, cz, e):
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            for sz in (-1.0, 1.0):
                if not _inside(p, i, cx + sx * e, cy + sy * e, cz + sz * e, 1e-9):
                    return False
    return True


@njit(cache=True)
def occupied_cells(p, aabb, origin, cell, dims):
    """Cells that a primitive's surface passes through (closed cells; cells fully inside any
    primitive are cleared afterwards, so faces shared inside a solid do not count)."""
    nx, ny, nz = dims[0], dims[1], dims[2]
    occ = np.zeros((nx, ny, nz), dtype=np.bool_)
    e = 0.5 * cell
    for i in range(p.shape[0]):
        i0 = max(0, int(math.floor((aabb[i, 0] - origin[0]) / cell)) - 1)
        j0 = max(0, int(math.floor((aabb[i, 1] - origin[1]) / cell)) - 1)
        k0 = max(0, int(math.floor((aabb[i, 2] - origin[2]) / cell)) - 1)
        i1 = min(nx, int(math.floor((aabb[i, 3] - origin[0]) / cell)) + 2)
        j1 = min(ny, int(math.floor((aabb[i, 4] - origin[1]) / cell)) + 2)
        k1 = min(nz, int(math.floor((aabb[i, 5] - origin[2]) / cell)) + 2)
        for a in range(i0, i1):
            cx = origin[0] + (a + 0.5) * cell
            for b in range(j0, j1):
                cy = origin[1] + (b + 0.5) * cell
                for c in range(k0, k1):
                    cz = origin[2] + (c + 0.5) * cell
                    if occ[a, b, c]:
                        continue
                    if _prim_cell_overlap(p, i, cx, cy, cz, e) and not _corners_inside(
                        p, i, cx, cy, cz, e
                    ):
                        occ[a, b, c] = True
    for i in range(p.shape[0]):
        i0 = max(0, int(math.floor((aabb[i, 0] - origin[0]) / cell)))
        j0 = max(0, int(math.floor((aabb[i, 1] - origin[1]) / cell)))
        k0 = max(0, int(math.floor((aabb[i, 2] - origin[2]) / cell)))
        i1 = min(nx, int(math.floor((aabb[i, 3] - origin[0]) / cell)) + 1)
        j1 = min(ny, int(math.floor((aabb[i, 4] - origin[1]) / cell)) + 1)
        k1 = min(nz, int(math.floor((aabb[i, 5] - origin[2]) / cell)) + 1)
        for a in range(i0, i1):
            cx = origin[0] + (a + 0.5) * cell
            for b in range(j0, j1):
                cy = origin[1] + (b + 0.5) * cell
                for c in range(k0, k1):
                    if not occ[a, b, c]:
                        continue
                    cz = origin[2] + (c + 0.5) * cell
                    if _corners_inside(p, i, cx, cy, cz, e):
                        occ[a, b, c] = False
    return occ


@njit(cache=True)
def seen_cells(origin, cell, dims, R_cam_world, t_cam_world, intr, depth, max_depth=np.inf):
    """visible: a cell centre is in some camera's image, at most max_depth in front of it, and not
    behind its first surface by more than half a cell diagonal; free: it is in front of that
    surface by more than that margin."""
    nx, ny, nz = dims[0], dims[1], dims[2]
    visible = np.zeros((nx, ny, nz), dtype=np.bool_)
    free = np.zeros((nx, ny, nz), dtype=np.bool_)
    margin = 0.5 * math.sqrt(3.0) * cell
    nc = R_cam_world.shape[0]
    H, W = depth.shape[1], depth.shape[2]
    for a in range(nx):
        x = origin[0] + (a + 0.5) * cell
        for b in range(ny):
            y = origin[1] + (b + 0.5) * cell
            for c in range(nz):
                z = origin[2] + (c + 0.5) * cell
                for k in range(nc):
                    zc = (
                        R_cam_world[k, 2, 0] * x
                        + R_cam_world[k, 2, 1] * y
                        + R_cam_world[k, 2, 2] * z
                        + t_cam_world[k, 2]
                    )
                    if zc <= 1e-3 or zc > max_depth:
                        continue
                    xc = (
                        R_cam_world[k, 0, 0] * x
                        + R_cam_world[k, 0, 1] * y
                        + R_cam_world[k, 0, 2] * z
                        + t_cam_world[k, 0]
                    )
                    u = intr[k, 0] * xc / zc + intr[k, 2]
                    ui = int(math.floor(u + 0.5))
                    if ui < 0 or ui >= W:
                        continue
                    yc = (
                        R_cam_world[k, 1, 0] * x
                        + R_cam_world[k, 1, 1] * y
                        + R_cam_world[k, 1, 2] * z
                        + t_cam_world[k, 1]
                    )
                    v = intr[k, 1] * yc / zc + intr[k, 3]
                    vi = int(math.floor(v + 0.5))
                    if vi < 0 or vi >= H:
                        continue
                    d = depth[k, vi, ui]
                    if math.isnan(d):  # the ray left the scene
                        d = np.inf
                    if zc <= d + margin:
                        visible[a, b, c] = True
                        if zc < d - margin:
                            free[a, b, c] = True
                            break
    return visible, free
