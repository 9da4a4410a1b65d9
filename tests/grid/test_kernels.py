"""The ray kernels against the plain numpy references in reference.py: exact equality, on both
builds of the kernels (kernel_path: the vector operations and their portable twins)."""

from __future__ import annotations

import numpy as np
import pytest

from stereogrid.grid import EvidenceGrid, GridSpec, SensorModel, plan_model_rays, traverse
from stereogrid.grid._kernels import arguments, fat, thin
from stereogrid.grid._kernels.arguments import NO_MARK
from stereogrid.grid._kernels.plan import ORDER_BINS, ORDER_MIN, ray_order

from . import reference as ref

SPEC = GridSpec((-0.5, -0.6, -0.1), 0.05, (24, 22, 20))


def random_segments(rng, n, spec, spread=1.4):
    dims = np.array(spec.dims, float)
    g0 = rng.uniform(-0.2, 1.2, (n, 3)) * dims
    g1 = g0 + rng.normal(0, 1, (n, 3)) * dims * spread / 2
    return g0, g1


def test_traversal_visits_exactly_the_reference_cells():
    rng = np.random.default_rng(1)
    g0, g1 = random_segments(rng, 400, SPEC)
    nonempty = 0
    for a, b in zip(g0, g1, strict=True):
        origin = SPEC.origin + a * SPEC.cell_size
        end = SPEC.origin + b * SPEC.cell_size
        got = traverse(SPEC, origin, end)
        want = ref.traverse(
            SPEC.to_cell_units(origin[None])[0], SPEC.to_cell_units(end[None])[0], SPEC.dims
        )
        np.testing.assert_array_equal(got, want)
        nonempty += len(want) > 0
        if len(got) > 1:  # face neighbours, one axis step at a time
            assert (np.abs(np.diff(got, axis=0)).sum(axis=1) == 1).all()
    assert nonempty > 200


def test_traversal_axis_aligned_and_tie_cases():
    spec = GridSpec((0, 0, 0), 1.0, (10, 10, 10))
    np.testing.assert_array_equal(
        traverse(spec, (0.5, 0.5, 0.5), (3.5, 0.5, 0.5)),
        [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]],
    )
    # Going down from exactly a cell boundary starts in the cell below, with no zero-length visit.
    np.testing.assert_array_equal(
        traverse(spec, (2.0, 0.5, 0.5), (0.5, 0.5, 0.5)), [[1, 0, 0], [0, 0, 0]]
    )
    # An exact diagonal through a cell corner: ties break x first, so (1, 0) comes before (1, 1).
    np.testing.assert_array_equal(
        traverse(spec, (0.5, 0.5, 0.5), (1.5, 1.5, 0.5)), [[0, 0, 0], [1, 0, 0], [1, 1, 0]]
    )
    # Entering from outside and leaving: clipped to the grid.
    got = traverse(spec, (-5.0, 4.5, 4.5), (15.0, 4.5, 4.5))
    np.testing.assert_array_equal(got[:, 0], np.arange(10))
    # Entirely outside, or zero length outside.
    assert len(traverse(spec, (-1, -1, -1), (-5, 20, -1))) == 0
    assert len(traverse(spec, (20, 0, 0), (20, 0, 0))) == 0
    np.testing.assert_array_equal(traverse(spec, (3.2, 4.7, 9.9), (3.2, 4.7, 9.9)), [[3, 4, 9]])


def _points(path, grid, g0, g1, miss, hit, lo=-32767, hi=32767, mark=NO_MARK, keep=65536,
            stamp=0, hit_ok=None, x_bounds=None):  # fmt: skip
    """thin_points of the kernel_path's build, slab after slab (default: one slab)."""
    cells = arguments.cells(grid, mark, lo, hi, keep, stamp)
    hit_ok = np.ones(len(g1), bool) if hit_ok is None else hit_ok
    rays = arguments.point_rays(g0, g1, hit_ok, miss, hit)
    n = 0
    for x_lo, x_hi in x_bounds or [(0, grid.shape[0])]:
        n += thin.POINTS[path](cells, rays, x_lo, x_hi)
    return n


def test_points_kernel_equals_reference_and_any_slab_split(kernel_path):
    rng = np.random.default_rng(2)
    g0, g1 = random_segments(rng, 300, SPEC)
    hit_ok = rng.random(300) > 0.2
    want = np.zeros(SPEC.dims, np.int16)
    ref.insert_points(want, g0, g1, -104, 217, hit_ok)
    assert (want != 0).sum() > 1000
    nx = SPEC.dims[0]
    for bounds in ([(0, nx)], [(0, 7), (7, nx)], [(0, 1), (1, 2), (2, 13), (13, 23), (23, nx)]):
        got = np.zeros(SPEC.dims, np.int16)
        _points(kernel_path, got, g0, g1, -104, 217, hit_ok=hit_ok, x_bounds=bounds)
        np.testing.assert_array_equal(got, want)


def test_one_origin_on_cell_boundaries_equals_reference(kernel_path):
    # One (1, 3) origin for every ray, on exact cell boundaries and the grid's corner and faces:
    # rays going down from a boundary start in the cell below.
    rng = np.random.default_rng(4)
    dims = np.array(SPEC.dims, float)
    for origin in ([5.0, 7.0, 3.0], [0.0, 0.0, 0.0], [23.5, 0.0, 19.0], [11.3, 21.0, 0.25]):
        o = np.array([origin])
        g1 = o + rng.normal(0, 1, (300, 3)) * dims * 0.6
        # along one axis, both ways (exact corner diagonals are ties, where the reference's
        # "middle of each interval" and the kernel's x-first order differ by definition)
        for a in range(3):
            rows = slice(10 * a, 10 * a + 10)
            g1[rows] = o
            g1[rows, a] += np.round(rng.normal(0, 6, 10)) + 0.5
        g1 = np.ascontiguousarray(g1)
        want = np.zeros(SPEC.dims, np.int16)
        ref.insert_points(want, np.broadcast_to(o, g1.shape), g1, -104, 217)
        got = np.zeros(SPEC.dims, np.int16)
        _points(kernel_path, got, o, g1, -104, 217, x_bounds=[(0, 9), (9, SPEC.dims[0])])
        np.testing.assert_array_equal(got, want, err_msg=f"origin {origin}")
        assert (want != 0).sum() > 300


def test_points_saturation_matches_reference(kernel_path):
    rng = np.random.default_rng(3)
    g0, g1 = random_segments(rng, 200, SPEC)
    g1 = np.ascontiguousarray(g1[rng.integers(0, 10, 200)])  # shared endpoints pile up hits
    # Huge values and a tight clamp: order of saturating adds matters, and must match.
    want = np.zeros(SPEC.dims, np.int16)
    ref.insert_points(want, g0, g1, -9000, 20000, None, lo=-30000, hi=25000)
    got = np.zeros(SPEC.dims, np.int16)
    _points(kernel_path, got, g0, g1, -9000, 20000, lo=-30000, hi=25000)
    np.testing.assert_array_equal(got, want)
    assert (got == 25000).any() and (got == -30000).any()


def test_points_cell_hit_and_crossed_in_one_call_ends_occupied(kernel_path):
    # Ray 0 ends in cell (5, 2, 2); ray 1, later, crosses it. The misses come first, so the hit
    # saturates the cell whatever the order (OctoMap's insertPointCloud also lets occupied win).
    g0 = np.array([[0.5, 2.5, 2.5], [0.5, 2.5, 2.5]])
    g1 = np.array([[5.5, 2.5, 2.5], [12.5, 2.5, 2.5]])
    for rays in ([0, 1], [1, 0]):
        got = np.zeros(SPEC.dims, np.int16)
        got[5, 2, 2] = 990
        _points(kernel_path, got, g0[rays], g1[rays], -104, 217, lo=-1000, hi=1000)
        assert got[5, 2, 2] == 1000
        assert got[6, 2, 2] == -104 and got[12, 2, 2] == 217


@pytest.mark.parametrize("n", [40, 5000])  # the lanes alone, and with the azimuth ordering
def test_points_result_does_not_depend_on_the_rays_order(kernel_path, n):
    rng = np.random.default_rng(11)
    dims = np.array(SPEC.dims, float)
    g0 = rng.uniform(0.1, 0.9, (n, 3)) * dims
    g1 = rng.uniform(0.2, 0.8, (n // 20, 3))[rng.integers(0, n // 20, n)] * dims  # shared ends
    grids = []
    for perm in (np.arange(n), rng.permutation(n)):
        got = np.zeros(SPEC.dims, np.int16)
        g0p, g1p = np.ascontiguousarray(g0[perm]), np.ascontiguousarray(g1[perm])
        _points(kernel_path, got, g0p, g1p, -9000, 20000, lo=-30000, hi=25000)
        grids.append(got)
    np.testing.assert_array_equal(grids[0], grids[1])
    assert (grids[0] == 25000).any() and (grids[0] == -30000).any()


def test_points_forgetting_equals_reference(kernel_path):
    """Each touched cell's old evidence is trimmed once, on its first touch, before any addition,
    in the vector lanes as in the one-ray walk."""
    rng = np.random.default_rng(12)
    o = np.array([[11.3, 10.2, 9.7]])
    g1 = np.ascontiguousarray(o + rng.normal(0, 1, (3000, 3)) * np.array(SPEC.dims) * 0.5)
    old = rng.integers(-5000, 5000, SPEC.dims).astype(np.int16)
    keep = 50000
    touched = np.zeros(SPEC.dims, bool)
    for e in g1:
        c = ref.traverse(o[0], e, SPEC.dims)
        if len(c):
            touched[c[:, 0], c[:, 1], c[:, 2]] = True
    want = old.astype(np.int64)
    want[touched] = np.sign(want[touched]) * ((np.abs(want[touched]) * keep) >> 16)
    want = want.astype(np.int16)
    ref.insert_points(want, np.broadcast_to(o, g1.shape), g1, -104, 217, lo=-6000, hi=6000)
    got = old.copy()
    mark = np.zeros(SPEC.dims, np.uint8)
    _points(kernel_path, got, o, g1, -104, 217, lo=-6000, hi=6000, mark=mark, keep=keep, stamp=7)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(mark == 7, touched)


def test_ray_order_is_a_permutation_grouped_by_azimuth():
    rng = np.random.default_rng(13)
    g0 = np.zeros((1, 3))
    g1 = np.concatenate([rng.normal(0, 1, (5000, 3)), np.zeros((3, 3)), [[0, 0, 1.0]]])
    order = ray_order(g0, g1)
    np.testing.assert_array_equal(order, ref.ray_order(g1))
    np.testing.assert_array_equal(np.sort(order), np.arange(len(g1)))
    key = ref.ray_bins(g1, ORDER_BINS)[order]
    assert (np.diff(key) >= 0).all() and len(np.unique(key)) == ORDER_BINS
    same = np.diff(key) == 0
    assert (np.diff(order)[same] > 0).all()  # stable inside a bin
    # the bins follow the azimuth: each bin's rays lie within its sector (diamond angle
    # is monotone in the angle) and the sectors go round once
    az = np.arctan2(g1[order, 1], g1[order, 0]) % (2 * np.pi)
    moving = np.hypot(g1[order, 0], g1[order, 1]) > 0
    lo = np.array([az[moving & (key == b)].min() for b in range(ORDER_BINS)])
    assert (np.diff(lo) > 0).all()


def _model_rays(rng, n, spec, model):
    dims = np.array(spec.dims, float)
    o = spec.origin + rng.uniform(0.0, 1.0, (n, 3)) * dims * spec.cell_size
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    dist = rng.uniform(0.15, 0.5, n)
    p = o + direction * dist[:, None]
    disp = model.fb / dist * rng.uniform(0.8, 1.2, n)
    w = rng.uniform(0.0, 1.0, n)
    return o, p, w, disp


MODEL = SensorModel(
    focal_px=400.0, baseline_m=0.12, window_px=9, levels=8, max_range_m=2.0, min_range_m=0.1
)


@pytest.mark.parametrize("rays", ["thin", "fat"])
def test_model_rays_equal_reference(kernel_path, rays):
    rng = np.random.default_rng(4)
    o, p, w, disp = _model_rays(rng, 150, SPEC, MODEL)
    plan = plan_model_rays(SPEC, MODEL, o, p, w, disp)
    assert len(plan.g0) > 100
    want = np.zeros(SPEC.dims, np.int16)
    (ref.insert_thin_model if rays == "thin" else ref.insert_fat_model)(want, plan)
    assert (want > 0).sum() > 40 and (want < 0).sum() > 500
    for threads in (1, 2):
        grid = EvidenceGrid(SPEC)
        stats = grid.insert_rays(o, p, w, disp, MODEL, rays=rays, threads=threads)
        assert stats.rays == len(plan.g0)
        np.testing.assert_array_equal(grid.data, want)


def test_fat_rays_in_the_kernels_azimuth_order_equal_reference(kernel_path):
    # From _ORDER_MIN rays on, a call's rays go in azimuth order; a tight clamp makes the order
    # matter, so the reference goes in the same order.
    rng = np.random.default_rng(14)
    o, p, w, disp = _model_rays(rng, ORDER_MIN + 400, SPEC, MODEL)
    plan = plan_model_rays(SPEC, MODEL, o, p, w, disp)
    assert len(plan.g0) >= ORDER_MIN
    order = ref.ray_order(plan.dirs)
    np.testing.assert_array_equal(ray_order(np.zeros((1, 3)), plan.dirs), order)
    want = np.zeros(SPEC.dims, np.int16)
    ref.insert_fat_model(want, plan, lo=-300, hi=300, order=order)
    got = np.zeros(SPEC.dims, np.int16)
    _run_fat(kernel_path, got, plan, plan.tables, lo=-300, hi=300)
    np.testing.assert_array_equal(got, want)
    plain = np.zeros(SPEC.dims, np.int16)
    ref.insert_fat_model(plain, plan, lo=-300, hi=300)
    assert (plain != want).any()  # the order does matter here


def test_fat_slab_split_equals_one_slab(kernel_path):
    rng = np.random.default_rng(5)
    o, p, w, disp = _model_rays(rng, 120, SPEC, MODEL)
    plan = plan_model_rays(SPEC, MODEL, o, p, w, disp)

    def run(bounds):
        g = np.zeros(SPEC.dims, np.int16)
        _run_fat(kernel_path, g, plan, plan.tables, x_bounds=bounds)
        return g

    one = run([(0, SPEC.dims[0])])
    np.testing.assert_array_equal(run([(0, 5), (5, 6), (6, 17), (17, SPEC.dims[0])]), one)


def test_fat_ray_covers_every_cell_its_thin_ray_crosses():
    rng = np.random.default_rng(6)
    o, p, w, disp = _model_rays(rng, 60, SPEC, MODEL)
    w[:] = 1.0
    plan = plan_model_rays(SPEC, MODEL, o, p, w, disp)
    for r in range(len(plan.g0)):
        cells, _ = ref.fat_cells(SPEC.dims, plan, r)
        fat = {tuple(c) for c in cells}
        g1 = plan.g0[r] + plan.dirs[r] * plan.lengths[r]
        thin = ref.traverse(plan.g0[r], g1, SPEC.dims)
        c = thin.astype(float) + 0.5 - plan.g0[r]
        d = c @ plan.dirs[r]
        # cells whose centre lies ahead of the origin and inside the pattern
        inside = (d >= 0) & (np.floor(d * plan.kd[r]) < plan.row_len[r])
        missing = [tuple(x) for x in thin[inside] if tuple(x) not in fat]
        assert not missing, f"ray {r}: fat ray misses thin cells {missing[:3]}"


def test_parallel_points_equal_serial_on_a_stereo_cloud(kernel_path):
    rng = np.random.default_rng(7)
    spec = GridSpec((-0.1, -1.5, -0.1), 0.03, (110, 100, 60))
    o = np.array([0.0, 0.0, 1.25])
    n = 3000
    az = rng.uniform(-0.5, 0.5, n)
    el = rng.uniform(-0.6, 0.2, n)
    r = rng.uniform(0.5, 3.5, n)
    p = o + np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], 1) * r[:, None]
    grids = []
    for threads in (1, 2, 3):
        g = EvidenceGrid(spec)
        g.insert_points(o, p, threads=threads)
        grids.append(g.data)
    want = np.zeros(spec.dims, np.int16)
    ref.insert_points(
        want,
        np.broadcast_to(spec.to_cell_units(o[None]), p.shape),
        spec.to_cell_units(p),
        EvidenceGrid(spec).miss,
        EvidenceGrid(spec).hit,
    )
    for g in grids:
        np.testing.assert_array_equal(g, want)


def _run_fat(path, grid, plan, tables, mark=NO_MARK, keep=65536, stamp=0, lo=-32767, hi=32767,
             x_bounds=None):  # fmt: skip
    """fat_rays of the kernel_path's build, slab after slab (default: one slab)."""
    cells = arguments.cells(grid, mark, lo, hi, keep, stamp)
    rays = arguments.model_rays(plan)
    n = 0
    for x_lo, x_hi in x_bounds or [(0, grid.shape[0])]:
        n += fat.FAT[path](cells, rays, arguments.fat_tables(tables), x_lo, x_hi)
    return n


def test_run_tables_mark_r_constant_runs():
    t = MODEL.tables(SPEC.cell_size)
    d = 40
    s, n = int(t.row_start[d]), int(t.row_len[d])
    ends = t.run_end[s : s + n]
    assert (ends >= np.arange(s, s + n)).all() and (ends <= s + n - 1).all()
    for i in range(s, s + n):  # every bin of a run has the run's profile and values
        j = int(t.run_end[i])
        assert (t.nr_prof[i : j + 1] == t.nr_prof[i]).all()
        assert (t.flat_value[:, i : j + 1] == t.flat_value[:, i : i + 1]).all()
        assert (t.fat[:, i, : t.nr_prof[i]] == t.flat_value[:, i : i + 1]).all()


def test_fat_rays_with_r_varying_patterns_equal_reference(kernel_path):
    """A table whose evidence varies with r has no fast-path runs: the general path, exactly."""
    import dataclasses

    rng = np.random.default_rng(8)
    o, p, w, disp = _model_rays(rng, 120, SPEC, MODEL)
    plan = plan_model_rays(SPEC, MODEL, o, p, w, disp)
    t = plan.tables
    rb = np.arange(t.fat.shape[2], dtype=np.int32)
    fat = np.clip(t.fat.astype(np.int32) * (1 + rb)[None, None, :] // 2, -32767, 32767)
    varying = dataclasses.replace(
        t, fat=fat.astype(np.int16), prof_sq=None, flat_value=None, run_end=None
    )
    assert (varying.run_end[t.nr_prof > 1] == -1).all()
    plan.tables = varying
    want = np.zeros(SPEC.dims, np.int16)
    ref.insert_fat_model(want, plan)
    got = np.zeros(SPEC.dims, np.int16)
    _run_fat(kernel_path, got, plan, varying)
    np.testing.assert_array_equal(got, want)
    assert len(np.unique(want)) > 10


def test_fat_rays_forgetting_equals_reference(kernel_path):
    """With forgetting, each touched cell's old evidence is trimmed once, before its additions."""
    rng = np.random.default_rng(9)
    o, p, w, disp = _model_rays(rng, 150, SPEC, MODEL)
    plan = plan_model_rays(SPEC, MODEL, o, p, w, disp)
    old = rng.integers(-5000, 5000, SPEC.dims).astype(np.int16)
    keep = 50000
    touched = np.zeros(SPEC.dims, bool)
    for r in range(len(plan.g0)):
        cells, _ = ref.fat_cells(SPEC.dims, plan, r)
        touched[cells[:, 0], cells[:, 1], cells[:, 2]] = True
    want = old.astype(np.int64)
    want[touched] = np.sign(want[touched]) * ((np.abs(want[touched]) * keep) >> 16)
    want = want.astype(np.int16)
    ref.insert_fat_model(want, plan, lo=-6000, hi=6000)
    got = old.copy()
    mark = np.zeros(SPEC.dims, np.uint8)
    _run_fat(kernel_path, got, plan, plan.tables, mark=mark, keep=keep, stamp=5, lo=-6000, hi=6000)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(mark == 5, touched)


def test_fat_rays_at_the_grid_edges_touch_nothing_outside(kernel_path):
    """Rays along the grid's last rows and planes: the vector rows (four lanes, masked) write only
    cells the reference writes, and nothing past the grid's last cell."""
    rng = np.random.default_rng(10)
    spec = GridSpec((0.0, 0.0, 0.0), 0.05, (14, 11, 9))
    ext = np.array(spec.dims) * spec.cell_size
    n = 120
    # Origins near the far corner of the last plane, rays along every axis and diagonals.
    o = ext - rng.uniform(0.005, 0.12, (n, 3))
    direction = rng.normal(size=(n, 3))
    direction[: n // 2] = np.abs(direction[: n // 2]) * [-1.0, 0.05, 0.05]  # along -x, grazing
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    dist = rng.uniform(0.2, 0.5, n)
    p = o + direction * dist[:, None]
    disp = MODEL.fb / dist
    plan = plan_model_rays(spec, MODEL, o, p, np.ones(n), disp)
    assert len(plan.g0) > 100
    want = np.zeros(spec.dims, np.int16)
    ref.insert_fat_model(want, plan)
    size = int(np.prod(spec.dims))
    buf = np.full(size + 64, 1234, np.int16)
    got = buf[:size].reshape(spec.dims)
    got[:] = 0
    _run_fat(kernel_path, got, plan, plan.tables)
    np.testing.assert_array_equal(got, want)
    assert (buf[size:] == 1234).all()
    assert (want[-1, -1, :] != 0).any() and (want[:, -1, -1] != 0).any()


def test_plan_equals_numpy_reference():
    rng = np.random.default_rng(11)
    o, p, w, disp = _model_rays(rng, 400, SPEC, MODEL)
    disp[::7] *= 5.0  # more than 4x off its endpoint: left out
    w[::11] = 0.0  # no evidence: left out
    p[::13] = o[::13]  # zero length: left out
    plan = plan_model_rays(SPEC, MODEL, o, p, w, disp)
    want = ref.plan_model_rays(SPEC, MODEL, o, p, w, disp)
    assert 200 < len(plan.g0) < 400
    got = (plan.g0, plan.dirs, plan.lengths, plan.row_start, plan.row_len, plan.kd, plan.kr,
           plan.r_ray, plan.level)  # fmt: skip
    for a, b in zip(got, want, strict=True):
        np.testing.assert_array_equal(a, b)
