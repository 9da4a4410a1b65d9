"""Each numba kernel against a plain numpy reference, on ordinary and hostile inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stereogrid import geometry
from stereogrid.camera import _kernels as K
from stereogrid.camera.scene import Material, SceneBuilder

# ---------------------------------------------------------------------- numpy references


def ref_hash(ix, iy, seed):
    ix, iy = np.asarray(ix, dtype=np.int64), np.asarray(iy, dtype=np.int64)
    with np.errstate(over="ignore"):
        h = (ix * 374761393 + iy * 668265263 + np.int64(seed) * 1442695041) & 0xFFFFFFFF
        h = ((h ^ (h >> 13)) * 1274126177) & 0xFFFFFFFF
    h = h ^ (h >> 16)
    return (h & 0xFFFFFF) / 16777216.0


def ref_value_noise(x, y, seed):
    fx, fy = np.floor(x), np.floor(y)
    ix, iy = fx.astype(np.int64), fy.astype(np.int64)
    tx, ty = x - fx, y - fy
    sx, sy = tx * tx * (3 - 2 * tx), ty * ty * (3 - 2 * ty)
    a, b = ref_hash(ix, iy, seed), ref_hash(ix + 1, iy, seed)
    c, d = ref_hash(ix, iy + 1, seed), ref_hash(ix + 1, iy + 1, seed)
    top = a + (b - a) * sx
    return top + (c + (d - c) * sx - top) * sy


def ref_fbm(x, y, seed, octaves, footprint):
    total = np.zeros_like(x)
    norm = 0.0
    amp, freq = 1.0, 1.0
    for o in range(octaves):
        q = (1.0 / freq) / max(footprint, 1e-12)
        w = min(1.0, max(0.0, (q - 2.0) / 2.0))
        n = ref_value_noise(x * freq + 17.0 * o, y * freq - 31.0 * o, seed + o)
        total += amp * (w * n + (1 - w) * 0.5)
        norm += amp
        amp *= 0.5
        freq *= 2.0
    return total / norm


def ref_hit(prim, o, d):
    """Distance along unit rays d (N, 3) from o (N, 3) to one primitive row, inf on a miss."""
    c = prim[K.CX : K.CZ + 1]
    R = prim[K.R00 : K.R00 + 9].reshape(3, 3)
    h = prim[K.HX : K.HZ + 1]
    lo = (o - c) @ R
    ld = d @ R
    kind = int(prim[K.KIND])
    n = len(o)
    if kind == K.BOX:
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (-h - lo) / ld
            t2 = (h - lo) / ld
        par = np.abs(ld) < 1e-15
        inside_slab = np.abs(lo) <= h
        # a ray parallel to a slab: the whole line inside it, or none of it (an empty interval)
        t1 = np.where(par, np.where(inside_slab, -np.inf, np.inf), t1)
        t2 = np.where(par, np.inf, t2)
        tmin = np.max(np.minimum(t1, t2), axis=1)
        tmax = np.min(np.maximum(t1, t2), axis=1)
        hit = (tmin <= tmax) & (tmin > K.EPS_T)
        return np.where(hit, tmin, np.inf)
    if kind == K.SPHERE:
        r = h[0]
        b = np.sum(lo * ld, axis=1)
        cc = np.sum(lo * lo, axis=1) - r * r
        disc = b * b - cc
        with np.errstate(invalid="ignore"):
            t = -b - np.sqrt(disc)
        return np.where((disc >= 0) & (t > K.EPS_T), t, np.inf)
    r, hz = h[0], h[2]
    best = np.full(n, np.inf)
    a = ld[:, 0] ** 2 + ld[:, 1] ** 2
    b = lo[:, 0] * ld[:, 0] + lo[:, 1] * ld[:, 1]
    cc = lo[:, 0] ** 2 + lo[:, 1] ** 2 - r * r
    disc = b * b - a * cc
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (-b - np.sqrt(disc)) / a
    z = lo[:, 2] + t * ld[:, 2]
    ok = (a > 1e-18) & (disc >= 0) & (t > K.EPS_T) & (np.abs(z) <= hz)
    best = np.where(ok, t, best)
    for zc in (-hz, hz):
        with np.errstate(invalid="ignore", divide="ignore"):
            t = (zc - lo[:, 2]) / ld[:, 2]
            x = lo[:, 0] + t * ld[:, 0]
            y = lo[:, 1] + t * ld[:, 1]
        ok = (np.abs(ld[:, 2]) > 1e-15) & (t > K.EPS_T) & (t < best) & (x * x + y * y <= r * r)
        best = np.where(ok, t, best)
    return best


def ref_inside(prim, pts, tol=1e-9):
    c = prim[K.CX : K.CZ + 1]
    R = prim[K.R00 : K.R00 + 9].reshape(3, 3)
    h = prim[K.HX : K.HZ + 1]
    lp = (pts - c) @ R
    kind = int(prim[K.KIND])
    if kind == K.BOX:
        return np.all(np.abs(lp) <= h + tol, axis=-1)
    if kind == K.CYLINDER:
        return (lp[..., 0] ** 2 + lp[..., 1] ** 2 <= (h[0] + tol) ** 2) & (
            np.abs(lp[..., 2]) <= h[2] + tol
        )
    return np.sum(lp * lp, axis=-1) <= (h[0] + tol) ** 2


def ref_occupied(prims, origin, cell, dims, samples=9):
    """Brute force: a cell is occupied when dense samples of it (faces included) hold points both
    inside and outside the union... of one primitive, and it is not fully inside any primitive."""
    nx, ny, nz = dims
    occ = np.zeros(dims, dtype=bool)
    s = np.linspace(0.0, 1.0, samples)
    gx, gy, gz = np.meshgrid(s, s, s, indexing="ij")
    local = np.stack([gx.ravel(), gy.ravel(), gz.ravel()], axis=1) * cell
    corners = (
        np.array([[a, b, c] for a in (0, 1) for b in (0, 1) for c in (0, 1)], dtype=float) * cell
    )
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                base = np.asarray(origin) + np.array([i, j, k]) * cell
                pts = base + local
                any_surface = False
                full = False
                for p in prims:
                    ins = ref_inside(p, pts)
                    if ref_inside(p, base + corners).all():
                        full = True
                        break
                    if ins.any() and not ins.all():
                        any_surface = True
                occ[i, j, k] = any_surface and not full
    return occ


# ---------------------------------------------------------------------- textures


def test_value_noise_and_fbm_match_numpy():
    rng = np.random.default_rng(1)
    x = np.concatenate([rng.uniform(-50, 50, 400), [0.0, -1e-12, 1e6, -1e6 + 0.5, 3.0]])
    y = np.concatenate([rng.uniform(-50, 50, 400), [0.0, 1e-12, -1e6, 7.0, -3.0]])
    for seed in (0, 12345, 2_147_483_646):
        got = np.array([K.value_noise(a, b, seed) for a, b in zip(x, y, strict=True)])
        np.testing.assert_allclose(got, ref_value_noise(x, y, seed), atol=1e-12)
        assert (got >= 0).all() and (got < 1).all()
        for fp in (1e-4, 0.1, 0.6, 10.0):
            got = np.array([K.fbm(a, b, seed, 5, fp) for a, b in zip(x, y, strict=True)])
            np.testing.assert_allclose(got, ref_fbm(x, y, seed, 5, fp), atol=1e-12)


def test_fbm_fades_to_its_mean_beyond_the_pixel_footprint():
    x = np.linspace(0, 100, 500)
    coarse = np.array(
        [K.fbm(a, 0.3, 3, 5, 100.0) for a in x]
    )  # footprint far larger than the pattern
    np.testing.assert_allclose(coarse, 0.5, atol=1e-12)
    fine = np.array([K.fbm(a, 0.3, 3, 5, 0.001) for a in x])
    assert fine.std() > 0.05


def _fade(wavelength, footprint):
    return min(1.0, max(0.0, (wavelength / max(footprint, 1e-12) - 2.0) / 2.0))


def ref_texture(kind, u, v, contrast, scale, seed, param, footprint):
    """numpy twin of _kernels.texture, vectorised over (u, v)."""
    s = max(scale, 1e-6)
    fp = footprint / s
    x, y = u / s, v / s
    if kind == K.TEX_PLAIN:
        return 1.0 + contrast * 2.0 * (ref_fbm(x, y, seed, 3, fp) - 0.5)
    if kind == K.TEX_NOISE:
        return 1.0 + contrast * 2.0 * (ref_fbm(x, y, seed, 5, fp) - 0.5)
    if kind in (K.TEX_CARPET, K.TEX_CARPET_TEXTURED):
        if kind == K.TEX_CARPET:
            fine = ref_fbm(x, y, seed, 4, fp) - 0.5
        else:
            fine = ref_fbm(x * 0.25, y * 0.25, seed, 6, fp * 0.25) - 0.5
        coarse = ref_fbm(x * 0.05, y * 0.05, seed + 7, 2, fp * 0.05) - 0.5
        return 1.0 + contrast * 2.0 * fine + contrast * 0.6 * coarse
    if kind == K.TEX_TILES:
        ix, iy = np.floor(x), np.floor(y)
        tile = ref_hash(ix.astype(np.int64), iy.astype(np.int64), seed) - 0.5
        grout = param / s
        fx, fy = x - ix, y - iy
        dxg, dyg = np.minimum(fx, 1 - fx), np.minimum(fy, 1 - fy)
        half = 0.5 * max(fp, 1e-9)
        gx = np.clip((grout * 0.5 - (dxg - half)) / (2 * half), 0, 1)
        gy = np.clip((grout * 0.5 - (dyg - half)) / (2 * half), 0, 1)
        g = np.maximum(gx, gy)
        body = (
            1.0 + contrast * 2.0 * tile + 0.05 * (ref_fbm(x * 4, y * 4, seed + 3, 3, fp * 4) - 0.5)
        )
        return body * (1 - g) + 0.55 * g
    if kind == K.TEX_COAT:
        band = 0.5 * _fade(1.0, fp) * np.sin(2 * np.pi * x) + 0.5 * _fade(0.7, fp) * np.sin(
            2 * np.pi * y / 0.7
        )
        n = ref_fbm(x * 3, y * 3, seed, 5, fp * 3) - 0.5
        return 1.0 + contrast * (0.8 * band + 1.6 * n)
    if kind == K.TEX_WOOD:
        warp = ref_fbm(x, y * 0.4, seed, 3, fp)
        strength = 0.4 + ref_fbm(x * 0.5, y * 0.3, seed + 2, 2, fp * 0.5)
        grain = _fade(0.3, fp) * strength * np.sin(2 * np.pi * (x + 0.8 * warp))
        n = ref_fbm(x * 3, y * 6, seed + 1, 4, fp * 6) - 0.5
        return 1.0 + contrast * (0.5 * grain + 1.2 * n)
    cell = ref_hash(np.floor(x).astype(np.int64), np.floor(y).astype(np.int64), seed) - 0.5
    n = ref_fbm(x * 3, y * 3, seed + 5, 3, fp * 3) - 0.5
    return 1.0 + contrast * 2.0 * cell + 0.3 * contrast * n


ALL_TEXTURES = [
    K.TEX_PLAIN,
    K.TEX_NOISE,
    K.TEX_CARPET,
    K.TEX_CARPET_TEXTURED,
    K.TEX_TILES,
    K.TEX_COAT,
    K.TEX_WOOD,
    K.TEX_CHECKER,
]


@pytest.mark.parametrize("kind", ALL_TEXTURES)
def test_every_texture_matches_its_numpy_twin(kind):
    rng = np.random.default_rng(100 + kind)
    # ordinary points, lattice points, negative and far-away coordinates
    u = np.concatenate([rng.uniform(-3, 3, 300), np.arange(-3, 4) * 0.05, [1e5, -1e5, 0.0]])
    v = np.concatenate([rng.uniform(-3, 3, 300), np.arange(-3, 4) * 0.05, [-1e5, 3e4, 0.0]])
    for footprint in (1e-5, 0.003, 0.05, 5.0):
        got = K._texture_grid(kind, u, v, 0.3, 0.05, 11, 0.006, footprint)
        want = ref_texture(kind, u, v, 0.3, 0.05, 11, 0.006, footprint)
        np.testing.assert_allclose(got, want, atol=1e-9)


@pytest.mark.parametrize(
    "kind",
    ALL_TEXTURES,
)
def test_textures_are_finite_deterministic_and_bounded(kind):
    rng = np.random.default_rng(kind)
    u, v = rng.uniform(-10, 10, 300), rng.uniform(-10, 10, 300)
    a = K._texture_grid(kind, u, v, 0.3, 0.05, 7, 0.006, 0.002)
    b = K._texture_grid(kind, u, v, 0.3, 0.05, 7, 0.006, 0.002)
    c = K._texture_grid(kind, u, v, 0.3, 0.05, 8, 0.006, 0.002)
    assert np.isfinite(a).all() and (a == b).all()
    assert (a > 0).all() and (a < 2.5).all()
    assert not np.allclose(a, c)  # the seed matters


def test_texture_strength_ranks_coat_over_carpet_over_walls():
    rng = np.random.default_rng(0)
    u, v = rng.uniform(0, 3, 4000), rng.uniform(0, 3, 4000)
    from stereogrid.camera.scene import CARPET, COAT, WALL

    def spread(m):
        return K._texture_grid(m.texture, u, v, m.contrast, m.scale, 5, m.param, 0.002).std()

    assert spread(COAT) > 3 * spread(CARPET) > 3 * spread(WALL)


def test_the_textured_carpet_keeps_its_texture_at_the_pixel_sizes_the_office_cameras_see():
    """The office cameras see the floor at 0.5-1.5 cm per pixel (2-6 m away, obliquely). The weak
    carpet's pattern lives below that scale and renders nearly plain (~800 floor cells with
    stereo evidence over 20 pairs against the report's ~11,000); the textured one keeps it."""
    rng = np.random.default_rng(0)
    u, v = rng.uniform(0, 3, 4000), rng.uniform(0, 3, 4000)
    from stereogrid.camera.scene import CARPET, CARPET_TEXTURED

    def spread(m, footprint):
        return K._texture_grid(m.texture, u, v, m.contrast, m.scale, 5, m.param, footprint).std()

    assert spread(CARPET_TEXTURED, 0.01) > 0.8 * spread(CARPET_TEXTURED, 0.001)
    assert spread(CARPET_TEXTURED, 0.01) > 0.04  # about +-10 grey levels on a mid-grey floor
    assert spread(CARPET, 0.01) < 0.5 * spread(CARPET, 0.001)


# ---------------------------------------------------------------------- ray casting


def _scene():
    b = SceneBuilder(3)
    m = Material(0.6, K.TEX_NOISE, 0.2, 0.05)
    b.begin("a")
    b.box((0, 0, 0), (0.5, 0.3, 0.2), m)
    b.box((1.2, 0.4, 0.1), (0.2, 0.2, 0.6), m, R=geometry.rot_z(0.7) @ geometry.rot_x(0.3))
    b.begin("b")
    b.cylinder((-1.0, 0.5, 0.0), 0.3, 0.4, m)
    b.sphere((0.2, -1.0, 0.3), 0.35, m)
    b.begin("floor")
    b.box_between((-5, -5, -1.0), (5, 5, -0.8), m)
    return b.build([(0, 0, 3, 1.0)], 0.3)


def test_primitive_intersection_matches_numpy_on_random_and_hostile_rays():
    sc = _scene()
    rng = np.random.default_rng(5)
    n = 300
    o = rng.uniform(-3, 3, (n, 3))
    d = rng.normal(size=(n, 3))
    # hostile: axis-aligned rays (zero direction components), rays along faces, origins on surfaces
    hostile_o = np.array(
        [
            [-3, 0, 0],
            [0, -3, 0],
            [0, 0, 3],
            [-3, 0.3, 0],
            [-3, 0.3 + 1e-12, 0.2],
            [0.5, 0, 0],
            [0, 0, 0],
            [-1.0, 0.5, 2.0],
            [-1.3, 0.5, 2.0],
            [0.2, -1.0, 3.0],
            [0.55, -1.0, 3.0],
        ]
    )
    hostile_d = np.array(
        [
            [1, 0, 0],
            [0, 1, 0],
            [0, 0, -1],
            [1, 0, 0],
            [1, 0, 0],
            [1, 0, 0],
            [0, 0, 1],
            [0, 0, -1],
            [0, 0, -1],
            [0, 0, -1],
            [0, 0, -1],
        ],
        dtype=float,
    )
    o = np.concatenate([o, hostile_o])
    d = np.concatenate([d, hostile_d])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    for i, prim in enumerate(sc.prims):
        ref = ref_hit(prim, o, d)
        got = np.array([K._hit_t(sc.prims, i, *o[k], *d[k]) for k in range(len(o))])
        both_inf = np.isinf(ref) & np.isinf(got)
        assert (np.isinf(ref) == np.isinf(got)).all(), f"primitive {i}: hit/miss differ"
        np.testing.assert_allclose(got[~both_inf], ref[~both_inf], rtol=1e-9, atol=1e-9)


def ref_detail(prim, o, d, t):
    """World normal and texture coordinates at distance t (numpy twin of _hit_detail)."""
    c = prim[K.CX : K.CZ + 1]
    R = prim[K.R00 : K.R00 + 9].reshape(3, 3)
    h = prim[K.HX : K.HZ + 1]
    lp = (o + t[:, None] * d - c) @ R
    n = np.zeros_like(lp)
    uv = np.zeros((len(lp), 2))
    kind = int(prim[K.KIND])
    if kind == K.BOX:
        e = np.abs(np.abs(lp) - h)
        ax = np.where(
            (e[:, 0] <= e[:, 1]) & (e[:, 0] <= e[:, 2]), 0, np.where(e[:, 1] <= e[:, 2], 1, 2)
        )
        rows = np.arange(len(lp))
        n[rows, ax] = np.where(lp[rows, ax] > 0, 1.0, -1.0)
        other = np.array([[1, 2], [0, 2], [0, 1]])[ax]
        uv = np.stack([lp[rows, other[:, 0]], lp[rows, other[:, 1]]], axis=1)
    elif kind == K.CYLINDER:
        rr = np.hypot(lp[:, 0], lp[:, 1])
        cap = np.abs(np.abs(lp[:, 2]) - h[2]) < np.abs(rr - h[0])
        n[:, 2] = np.where(cap, np.sign(lp[:, 2]), 0.0)
        n[:, 0] = np.where(cap, 0.0, lp[:, 0] / np.maximum(rr, 1e-12))
        n[:, 1] = np.where(cap, 0.0, lp[:, 1] / np.maximum(rr, 1e-12))
        uv[:, 0] = np.where(cap, lp[:, 0], np.arctan2(lp[:, 1], lp[:, 0]) * h[0])
        uv[:, 1] = np.where(cap, lp[:, 1], lp[:, 2])
    else:
        n = lp / h[0]
        uv[:, 0] = np.arctan2(lp[:, 1], lp[:, 0]) * h[0]
        uv[:, 1] = np.arcsin(np.clip(lp[:, 2] / h[0], -1, 1)) * h[0]
    return n @ R.T, uv


def ref_radiance(sc, o, d, t, ids, pix_angle):
    out = np.zeros(len(d))
    for i in np.unique(ids[ids >= 0]):
        sel = ids == i
        p = sc.prims[i]
        n, uv = ref_detail(p, o[sel], d[sel], t[sel])
        cosi = np.sum(n * d[sel], axis=1)
        n = np.where((cosi > 0)[:, None], -n, n)
        cosi = -np.abs(cosi)
        fp = t[sel] * pix_angle / np.maximum(-cosi, 0.2)
        tex = np.array(
            [
                K.texture(
                    int(p[K.TEX]), u, v, p[K.CONTRAST], p[K.SCALE], int(p[K.SEED]), p[K.PARAM], f
                )
                for (u, v), f in zip(uv, fp, strict=True)
            ]
        )
        hit = o[sel] + t[sel][:, None] * d[sel]
        light = np.full(len(hit), sc.ambient)
        for lx, ly, lz, power in sc.lights:
            L = np.array([lx, ly, lz]) - hit
            d2 = np.sum(L * L, axis=1)
            ndl = np.sum(n * L, axis=1) / np.sqrt(d2)
            light += np.where(ndl > 0, power * ndl / (1 + d2 / 9.0), 0.0)
        out[sel] = p[K.ALBEDO] * np.maximum(tex, 0) * light
    return out


def _look_at(eye, target):
    f = np.subtract(target, eye, dtype=float)
    f /= np.linalg.norm(f)
    x = np.cross(f, (0.0, 0.0, 1.0))
    x /= np.linalg.norm(x)
    return geometry.transform(np.stack([x, np.cross(f, x), f], axis=1), eye)


def test_render_depth_and_ids_match_a_numpy_ray_caster():
    sc = _scene()
    cam = geometry.pinhole(60, 45, 80)
    T = _look_at((0.4, -3.2, 2.2), (0.0, 0.0, 0.0))
    z, rad, pid = sc.render(T, cam)
    assert set(np.unique(pid)) >= {0, 1, 2, 3, 4}  # every primitive is in view
    rays, _ = cam.pixel_rays()
    rc = rays.reshape(-1, 3)
    dw = rc @ T[:3, :3].T
    ow = np.broadcast_to(T[:3, 3], dw.shape)
    ts = np.stack([ref_hit(p, ow, dw) for p in sc.prims], axis=1)
    best = ts.min(axis=1)
    ids = np.where(np.isfinite(best), ts.argmin(axis=1), -1)
    zref = np.where(np.isfinite(best), best * rc[:, 2], np.nan)
    np.testing.assert_array_equal(pid.ravel(), ids)
    np.testing.assert_allclose(z.ravel(), zref, rtol=1e-5, equal_nan=True)
    assert (rad.ravel()[ids >= 0] > 0).all() and (rad.ravel()[ids < 0] == 0).all()
    # shading: normals, texture coordinates, band-limited texture and lights, as numpy does it
    want = ref_radiance(sc, ow, dw, np.where(np.isfinite(best), best, 0.0), ids, 1.0 / cam.fx)
    np.testing.assert_allclose(rad.ravel(), want, rtol=1e-4, atol=1e-6)
    # a NaN ray (outside a lens's field) is skipped, not cast
    bad = rays.copy()
    bad[0, 0] = np.nan
    valid = np.ones(bad.shape[:2], dtype=bool)
    valid[0, 0] = False
    c = sc._cache
    z2, _, p2 = K.render(
        T[:3, 3].copy(),
        T[:3, :3].copy(),
        np.nan_to_num(bad),
        valid,
        sc.prims,
        c["glo"],
        c["ghi"],
        c["gstart"],
        c["gend"],
        sc.lights,
        0.3,
        0.01,
        False,
    )
    assert p2[0, 0] == -1 and math.isnan(z2[0, 0])


# ---------------------------------------------------------------------- exact occupancy


def _grid_scene():
    b = SceneBuilder(0)
    m = Material()
    b.begin("floor")
    b.box_between((-1, -1, -0.3), (2, 2, 0.0), m)  # top exactly on a cell boundary
    b.begin("things")
    b.box((0.33, 0.41, 0.27), (0.12, 0.05, 0.1), m, R=geometry.rot_z(0.5) @ geometry.rot_y(0.4))
    b.cylinder((0.7, 0.25, 0.2), 0.09, 0.15, m)
    b.sphere((0.25, 0.75, 0.45), 0.11, m)
    b.box((0.8, 0.8, 0.3), (0.01, 0.01, 0.01), m)  # smaller than a cell
    b.box((5.0, 5.0, 5.0), (0.2, 0.2, 0.2), m)  # outside the grid
    b.box_between((0.5, 0.5, 0.0), (0.7, 0.6, 0.2), m)  # abuts the floor
    return b.build([(0, 0, 3, 1)], 0.3)


def test_occupied_cells_match_brute_force_sampling():
    sc = _grid_scene()
    origin, cell, dims = np.array([0.0, 0.0, -0.1]), 0.1, (10, 10, 7)
    got = sc.occupied(origin, cell, dims)
    ref = ref_occupied(sc.prims, origin, cell, dims)
    # dense sampling can miss a surface that only grazes a cell: allow disagreement only on
    # cells the kernel marks that sampling did not see, and only a few
    missing = ref & ~got
    assert not missing.any(), f"kernel misses {missing.sum()} cells sampling finds occupied"
    extra = got & ~ref
    assert extra.sum() <= 0.05 * got.sum(), f"{extra.sum()} of {got.sum()} cells only in the kernel"
    # the floor top (z = 0) lies in layer k = 1 (z from 0 to 0.1), not in the solid layer below;
    # the cells inside the box standing on the floor (x 0.5..0.7, y 0.5..0.6) hold no surface
    layer = got[:, :, 1].copy()
    assert not layer[5:7, 5].any()
    layer[5:7, 5] = True
    assert layer.all() and not got[:, :, 0].any()


def test_occupied_handles_empty_and_tiny_grids():
    sc = _grid_scene()
    occ = sc.occupied((10.0, 10.0, 10.0), 0.5, (3, 3, 3))
    assert occ.shape == (3, 3, 3) and not occ.any()
    occ = sc.occupied((0.78, 0.78, 0.28), 0.04, (1, 1, 1))  # one cell around the tiny box
    assert occ.all()
    with pytest.raises(ValueError, match="cell size"):
        sc.occupied((0, 0, 0), 0.0, (2, 2, 2))
    with pytest.raises(ValueError, match="dims"):
        sc.occupied((0, 0, 0), 0.1, (2, 0, 2))
    with pytest.raises(ValueError, match="origin"):
        sc.occupied((0, np.nan, 0), 0.1, (2, 2, 2))


def ref_seen(origin, cell, dims, Rcw, tcw, intr, depth):
    nx, ny, nz = dims
    idx = np.stack(
        np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"), -1
    ).reshape(-1, 3)
    pts = np.asarray(origin) + (idx + 0.5) * cell
    margin = 0.5 * math.sqrt(3) * cell
    vis = np.zeros(len(pts), bool)
    free = np.zeros(len(pts), bool)
    H, W = depth.shape[1:]
    for k in range(len(Rcw)):
        pc = pts @ Rcw[k].T + tcw[k]
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.floor(intr[k, 0] * pc[:, 0] / z + intr[k, 2] + 0.5)
            v = np.floor(intr[k, 1] * pc[:, 1] / z + intr[k, 3] + 0.5)
        ok = (z > 1e-3) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        d = np.full(len(pts), np.inf)
        d[ok] = depth[k, v[ok].astype(int), u[ok].astype(int)]
        d = np.where(np.isnan(d), np.inf, d)
        vis |= ok & (z <= d + margin)
        free |= ok & (z < d - margin)
    return vis.reshape(dims), free.reshape(dims)


def test_seen_cells_match_numpy_reference():
    sc = _grid_scene()
    cam = geometry.pinhole(32, 24, 60)
    poses = [
        geometry.transform(geometry.rot_x(-2.3), (0.5, -0.8, 1.0)),
        geometry.transform(geometry.rot_z(0.4) @ geometry.rot_x(-2.0), (1.2, -0.5, 0.8)),
    ]
    Rcw, tcw, intr, depth = [], [], [], []
    for T in poses:
        T[:3, :3] = geometry.orthonormalize(T[:3, :3])
        z, _, _ = sc.render(T, cam, shade=False)
        z[0, :3] = np.nan  # hostile: rays that left the scene
        Ti = geometry.invert(T)
        Rcw.append(Ti[:3, :3])
        tcw.append(Ti[:3, 3])
        intr.append((cam.fx, cam.fy, cam.cx, cam.cy))
        depth.append(z)
    args = (
        np.array([0.0, 0.0, -0.1]),
        0.1,
        np.array([10, 10, 7]),
        np.array(Rcw),
        np.array(tcw),
        np.array(intr),
        np.array(depth, dtype=np.float32),
    )
    vis, free = K.seen_cells(*args)
    rvis, rfree = ref_seen(*args)
    np.testing.assert_array_equal(vis, rvis)
    np.testing.assert_array_equal(free, rfree)
    assert vis.any() and free.any() and not vis.all()
