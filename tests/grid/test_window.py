"""The robot's rolling window (grid.window) and the base's hand-off addition (add_block): the
add kernel against a numpy reference on ordinary and hostile blocks, brick removal, the window's
moves, and the base's map of every hand-off equal, cell for cell, to one sparse grid fed every ray
on a closed route that leaves and re-enters the window."""

from __future__ import annotations

import numpy as np
import pytest

from stereogrid.geometry.grid_spec import GridSpec
from stereogrid.grid import bench_window
from stereogrid.grid.model import SensorModel
from stereogrid.grid.sparse import SparseEvidenceGrid
from stereogrid.grid.window import WindowedEvidenceGrid, lattice_offset

SPEC = GridSpec((0.0, 0.0, 0.0), 0.1, (45, 37, 29))  # dims off every brick multiple


def reference_add(dense: np.ndarray, offset, block, lo=-32767, hi=32767) -> np.ndarray:
    """numpy: the block added cell by cell into the dense box, saturating, the part outside the
    grid left out."""
    out = dense.astype(np.int64)
    padded = np.zeros(dense.shape, np.int64)
    o = np.asarray(offset)
    for i in range(block.shape[0]):
        for j in range(block.shape[1]):
            for k in range(block.shape[2]):
                c = o + np.array((i, j, k))
                if (c >= 0).all() and (c < dense.shape).all():
                    padded[tuple(c)] = block[i, j, k]
    return np.clip(out + padded, lo, hi).astype(np.int16)


def brick_set(grid: SparseEvidenceGrid) -> set[tuple[int, int, int]]:
    return {tuple(int(v) for v in c) for c in grid.bricks.coords()}


def nonzero_bricks(dense: np.ndarray, brick: int) -> set[tuple[int, int, int]]:
    return {tuple(int(v) for v in c) for c in np.argwhere(dense != 0) // brick}


@pytest.mark.parametrize("brick", [8, 16])
def test_add_block_matches_the_numpy_reference_on_ordinary_and_hostile_blocks(brick):
    rng = np.random.default_rng(brick)
    g = SparseEvidenceGrid(SPEC, brick=brick, clamp=(-30000, 20000))
    want = np.zeros(SPEC.dims, np.int16)
    cases = [
        ((3, 5, 7), rng.integers(-300, 300, (10, 9, 8)).astype(np.int16)),  # ordinary, unaligned
        ((0, 0, 0), rng.integers(-32767, 32768, (16, 16, 16)).astype(np.int16)),  # saturates
        ((-5, 30, 20), rng.integers(-50, 50, (12, 12, 12)).astype(np.int16)),  # past two edges
        ((40, -3, -2), np.full((9, 6, 5), 32767, np.int16)),  # past the far edge, at the clamp
        ((0, 0, 0), np.full((45, 37, 29), -32767, np.int16)),  # the whole grid, to the floor
        ((8, 8, 8), np.zeros((8, 8, 8), np.int16)),  # nothing: allocates nothing
        ((1, 1, 1), rng.integers(-128, 128, (4, 40, 3)).astype(np.int8)),  # int8 block
        ((20, 2, 2), rng.integers(-9000, 9000, (5, 5, 30)).astype(np.int32)),  # int32 block
        ((50, 50, 50), np.ones((3, 3, 3), np.int16)),  # wholly outside: nothing
    ]
    met_hi = met_lo = False
    for offset, block in cases:
        before = brick_set(g)
        sparse_block = np.zeros_like(want)
        sparse_block = reference_add(sparse_block, offset, block, -32767, 32767)
        got = g.add_block(offset, block)
        want_next = reference_add(want, offset, block, -30000, 20000)
        np.testing.assert_array_equal(g.to_dense(), want_next)
        # a brick is allocated only where the block brought evidence
        assert brick_set(g) == before | nonzero_bricks(sparse_block, brick)
        assert got["cells_changed"] == int(np.count_nonzero(want_next != want))
        inside = int(np.count_nonzero(sparse_block))
        assert got["cells_outside"] == int(np.count_nonzero(block)) - inside
        met_hi |= bool((want_next == 20000).any())
        met_lo |= bool((want_next == -30000).any())
        want = want_next
    assert met_hi and met_lo  # both clamps were met
    for bad in (np.zeros((2, 2), np.int16), np.zeros((2, 2, 2), np.float32),
                np.full((2, 2, 2), 40000, np.int32)):  # fmt: skip
        with pytest.raises(ValueError):
            g.add_block((0, 0, 0), bad)
    with pytest.raises(ValueError):
        g.add_block((0, 0), np.zeros((2, 2, 2), np.int16))


def test_add_block_marks_changed_bricks_dirty_and_grows_the_store():
    g = SparseEvidenceGrid(SPEC, brick=8)
    g.add_block((0, 0, 0), np.ones((45, 37, 29), np.int16))  # every brick: past the first pool
    assert g.n_bricks == 6 * 5 * 4
    blocks = g.dirty_blocks()
    got = np.zeros(SPEC.dims, np.int16)
    for (i, j, k), b in blocks:
        got[i : i + b.shape[0], j : j + b.shape[1], k : k + b.shape[2]] = b
    np.testing.assert_array_equal(got, 1)
    assert g.dirty_blocks() == []
    g.add_block((9, 9, 9), np.zeros((3, 3, 3), np.int16))
    assert g.dirty_blocks() == []  # nothing changed, nothing dirty


@pytest.mark.parametrize("forgetting", [False, True])
def test_removing_bricks_keeps_the_others_and_frees_room_zeroed(forgetting):
    from stereogrid.grid.grid import Forgetting

    f = Forgetting(enabled=True, per_sensing=0.1) if forgetting else None
    rng = np.random.default_rng(5)
    g = SparseEvidenceGrid(SPEC, brick=8, forgetting=f)
    pts = rng.uniform(0.2, 3.5, (400, 3)) * [1, 1, 0.8]
    g.insert_points((0.05, 0.05, 0.05), pts)
    before = g.to_dense()
    coords = g.bricks.coords()
    gone = rng.choice(g.n_bricks, g.n_bricks // 2, replace=False)
    g.bricks.remove(gone)
    want = before.copy()
    for bi, bj, bk in coords[gone]:
        want[bi * 8 : bi * 8 + 8, bj * 8 : bj * 8 + 8, bk * 8 : bk * 8 + 8] = 0
    np.testing.assert_array_equal(g.to_dense(), want)
    assert g.n_bricks == len(coords) - len(gone)
    # the same rays again: removed bricks start from zero, kept ones add on
    g.insert_points((0.05, 0.05, 0.05), pts)
    twin = SparseEvidenceGrid(SPEC, brick=8, forgetting=f)
    twin.insert_points((0.05, 0.05, 0.05), pts)
    twin_first = twin.to_dense()
    twin.insert_points((0.05, 0.05, 0.05), pts)
    again = np.where(want != 0, twin.to_dense(), 0) + np.where(want == 0, twin_first, 0)
    if not forgetting:  # without forgetting: kept cells hold two inserts, removed ones one
        np.testing.assert_array_equal(g.to_dense(), again)
    else:
        assert (g.to_dense() != 0).sum() == (twin.to_dense() != 0).sum()
    g.bricks.remove(np.arange(g.n_bricks))
    assert g.n_bricks == 0 and not g.to_dense().any()


def test_lattice_offset():
    a = GridSpec((1.0, -2.0, 0.5), 0.1, (10, 10, 10))
    b = GridSpec((-3.0, -2.5, 0.0), 0.1, (100, 100, 20))
    np.testing.assert_array_equal(lattice_offset(a, b), [40, 5, 5])
    with pytest.raises(ValueError, match="cells of"):
        lattice_offset(GridSpec((0, 0, 0), 0.05, (4, 4, 4)), b)
    with pytest.raises(ValueError, match="whole number"):
        lattice_offset(GridSpec((0.03, 0, 0), 0.1, (4, 4, 4)), b)


def test_window_moves_in_whole_bricks_past_the_margin_and_refuses_bad_settings():
    spec = GridSpec((-20.0, -20.0, 0.0), 0.1, (400, 400, 30))
    w = WindowedEvidenceGrid(spec, size_m=(8.0, 8.0, 2.0), margin_m=2.0, brick=8, centre=(0, 0, 1))
    np.testing.assert_array_equal(w.extent, [10, 10, 3])
    lo, hi = w.window_box_m
    np.testing.assert_allclose(lo, [-4.0, -4.0, 0.0])
    np.testing.assert_allclose(hi, [4.0, 4.0, 2.4])
    assert not w.follow((1.99, -1.99, 1.0))  # 2.01 m from the edges: stays
    assert w.follow((2.1, 0.0, 1.0))  # within 2 m of the +x edge: re-centred
    lo, hi = w.window_box_m
    np.testing.assert_allclose(lo, [-1.6, -4.0, 0.0])  # centre 2.4: the brick corner nearest 2.1
    assert w.recentres == 1
    assert w.follow((-19.5, 19.5, 5.0))  # at the grid's corner: the window stops at its edge
    lo, hi = w.window_box_m
    np.testing.assert_allclose(lo, [-20.0, 12.0, 0.0])
    assert not w.follow((-19.9, 19.9, 1.0))  # cannot go further
    w.begin_sensing()
    with pytest.raises(RuntimeError):
        w.follow((0, 0, 1))
    w.end_sensing()
    for kwargs in (
        {"size_m": (8.0, 8.0)},
        {"size_m": (8.0, -1.0, 2.0)},
        {"margin_m": 3.5},  # more than half the window less a brick
        {"margin_m": float("nan")},
        {"outside": "drop"},
    ):
        with pytest.raises(ValueError):
            WindowedEvidenceGrid(spec, **({"size_m": (8.0, 8.0, 2.0), "brick": 8} | kwargs))
    with pytest.raises(ValueError):
        w.follow((np.nan, 0, 0))


def _route(length_m, step_m, rays, max_range, seed=0):
    pos, head = bench_window.corridor_route(length_m, step_m)
    rng = np.random.default_rng(seed)
    return [
        (p, bench_window.corridor_rays(p, h, rays, rng, max_range))
        for p, h in zip(pos, head, strict=True)
    ]


def _saturated(grid) -> int:
    _, u = grid._cells_where(lambda v: v != 0)
    return int(np.count_nonzero((u <= grid.clamp[0]) | (u >= grid.clamp[1])))


@pytest.mark.parametrize(
    ("outside", "max_range", "rays"),
    [("clip", 2.5, "points"), ("handoff", 6.0, "points"), ("clip", 2.5, "fat")],
)
def test_base_of_every_handoff_equals_one_sparse_grid_of_every_ray(outside, max_range, rays):
    """A closed 40 m square (legs of 10 m): the window (8 m, margin 3 m) leaves the start and
    comes back to it. With rays that stay in the window (2.5 m), or any rays handed off as they
    leave it, the base's map equals one sparse grid fed every ray, exactly."""
    route = _route(40.0, 0.5 if rays == "points" else 1.0, 300 if rays == "points" else 60,
                   max_range)  # fmt: skip
    spec = bench_window.route_spec(np.array([p for p, _ in route]), 0.1)
    base_spec = GridSpec(
        tuple(np.asarray(spec.origin) - [1.6, 0.8, 0.0]),
        0.1,
        (spec.dims[0] + 20, spec.dims[1] + 12, spec.dims[2]),
    )  # fmt: skip: another box of the same lattice
    shift = lattice_offset(spec, base_spec)
    window = WindowedEvidenceGrid(spec, size_m=(8.0, 8.0, 3.0), margin_m=3.0, brick=8,
                                  outside=outside, centre=route[0][0])  # fmt: skip
    single = SparseEvidenceGrid(spec, brick=8)
    base = SparseEvidenceGrid(base_spec, brick=8)
    model = SensorModel(focal_px=665.0, baseline_m=0.156, window_px=7)
    times = np.zeros(base_spec.dims, np.int64)  # how often each cell's evidence was handed off

    def hand(blocks):
        for offset, block in blocks:
            i, j, k = np.asarray(offset) + shift
            times[i : i + block.shape[0], j : j + block.shape[1], k : k + block.shape[2]] += (
                block != 0
            )
            base.add_block((i, j, k), block)

    for pos, ends in route:
        window.follow(pos)
        for g in (window, single):
            if rays == "points":
                g.insert_points(pos, ends)
            else:
                right = pos + np.array([0.0, -0.156, 0.0])
                depth = np.linalg.norm(ends - pos, axis=1)
                g.insert_stereo(pos, right, ends, np.full(len(ends), 0.8), model.fb / depth,
                                model, rays="fat")  # fmt: skip
        hand(window.take_handoff())
        assert window.n_bricks <= int(np.prod(window.extent))
    hand(window.handoff_all())
    assert window.n_bricks == 0
    assert window.recentres >= 6
    # the route left the start's cells and came back to them: some were handed off twice
    assert (times >= 2).sum() > 100
    assert _saturated(single) == 0  # saturating additions commute only short of the clamp
    if outside == "clip":
        assert window.clipped_cells == 0  # the rays kept inside the window
    else:
        assert window.clipped_cells == 0 and window.handed_off_bricks > 0
    got = base._box(shift, shift + np.asarray(spec.dims))  # the robot grid's box in the base's
    want = single.to_dense()
    assert np.count_nonzero(want) > 10_000
    np.testing.assert_array_equal(got, want)
    assert base.observed_cells() == single.observed_cells()


def test_clipped_rays_leave_exactly_the_evidence_outside_the_window():
    """Rays of 6 m from a robot 3 m from the window's edge: what each sensing put outside the
    window is dropped; the base holds each sensing's evidence inside the window at the time
    (numpy reference: a fresh grid per sensing, cut to the window, added)."""
    route = _route(40.0, 1.0, 200, 6.0, seed=2)
    spec = bench_window.route_spec(np.array([p for p, _ in route]), 0.1)
    window = WindowedEvidenceGrid(spec, size_m=(8.0, 8.0, 3.0), margin_m=3.0, brick=8,
                                  centre=route[0][0])  # fmt: skip
    base = SparseEvidenceGrid(spec, brick=8)
    want = np.zeros(spec.dims, np.int64)
    for pos, ends in route:
        window.follow(pos)
        window.insert_points(pos, ends)
        for offset, block in window.take_handoff():
            base.add_block(offset, block)
        one = SparseEvidenceGrid(spec, brick=8)
        one.insert_points(pos, ends)
        lo, hi = window.window_cells
        cut = np.zeros(spec.dims, np.int64)
        cut[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]] = one.to_dense()[
            lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]
        ]
        want += cut
    for offset, block in window.handoff_all():
        base.add_block(offset, block)
    assert window.clipped_cells > 1000
    assert np.abs(want).max() < 32767
    np.testing.assert_array_equal(base.to_dense(), want)


def test_memory_stays_bounded_along_the_route_while_a_plain_grid_grows():
    r = bench_window.run(120.0, step_m=0.5, rays=400, cell_size=0.1, size_m=(16.0, 16.0, 3.0),
                         margin_m=6.0, sample_every=4)  # fmt: skip
    assert r["bricks_max"] <= np.prod(r["window_bricks"])
    q = r["bytes_by_quarter"]
    assert max(q[1:]) / min(q[1:]) - 1 < 0.25  # flat once the window has filled
    assert r["plain_growth"] > 2.0
    assert r["growth"] < r["plain_growth"] / 4
    assert r["base_cells_differing"] <= r["plain_cells_saturated"]
    assert r["recentres"] > 10 and r["clipped_cells"] == 0


def test_a_restored_grid_hands_off_what_the_window_cannot_hold():
    route = _route(40.0, 1.0, 200, 2.5)
    spec = bench_window.route_spec(np.array([p for p, _ in route]), 0.1)
    plain = SparseEvidenceGrid(spec, brick=8)
    for pos, ends in route:
        plain.insert_points(pos, ends)
    w = WindowedEvidenceGrid.from_sparse(plain.copy(), size_m=(8.0, 8.0, 3.0), margin_m=3.0)
    assert w.n_bricks <= int(np.prod(w.extent))
    base = SparseEvidenceGrid(spec, brick=8)
    for offset, block in w.handoff_all():
        base.add_block(offset, block)
    np.testing.assert_array_equal(base.to_dense(), plain.to_dense())
