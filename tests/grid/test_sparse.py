"""The sparse grid (bricks in a hash) against the dense grid and the numpy references: the same
int16 evidence in every cell, for thin points rays, thin and fat model rays, forgetting and its
passes, on random, hostile and real (office sim) rays; its queries, dirty-brick snapshots and
checkpoints."""

from __future__ import annotations

import numpy as np
import pytest

from stereogrid.grid import EvidenceGrid, Forgetting, GridSpec, SensorModel, plan_model_rays
from stereogrid.grid._kernels import bricks
from stereogrid.grid.persist import CheckpointError
from stereogrid.grid.sparse import SparseEvidenceGrid, load_any

from . import reference as ref

SPEC = GridSpec((-0.5, -0.6, -0.1), 0.05, (24, 22, 20))  # not a whole number of bricks
MODEL = SensorModel(
    focal_px=400.0, baseline_m=0.12, window_px=9, levels=8, max_range_m=2.0, min_range_m=0.1
)


def world(spec, g):
    return np.asarray(spec.origin) + np.asarray(g) * spec.cell_size


def random_segments(rng, n, spec, spread=1.4):
    dims = np.array(spec.dims, float)
    g0 = rng.uniform(-0.2, 1.2, (n, 3)) * dims
    g1 = g0 + rng.normal(0, 1, (n, 3)) * dims * spread / 2
    return g0, g1


def model_rays(rng, n, spec, model=MODEL):
    dims = np.array(spec.dims, float)
    o = spec.origin + rng.uniform(0.0, 1.0, (n, 3)) * dims * spec.cell_size
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    dist = rng.uniform(0.15, 0.5, n)
    p = o + direction * dist[:, None]
    disp = model.fb / dist * rng.uniform(0.8, 1.2, n)
    w = rng.uniform(0.0, 1.0, n)
    return o, p, w, disp


def both(spec=SPEC, brick=8, **kwargs):
    return EvidenceGrid(spec, **kwargs), SparseEvidenceGrid(spec, brick=brick, **kwargs)


def assert_same(dense, sparse):
    np.testing.assert_array_equal(sparse.to_dense(), dense.data)


# ---------------------------------------------------------------- the hash


def test_hash_finds_every_key_after_growth_and_rehash():
    from stereogrid.grid.sparse import Bricks

    rng = np.random.default_rng(0)
    coords = np.unique(rng.integers(0, 2**21, (5000, 3)), axis=0)
    keys = (coords[:, 0] << 42) | (coords[:, 1] << 21) | coords[:, 2]
    b = Bricks(8, False, capacity=1)
    for part in np.array_split(keys, 7):
        b.reserve(len(part))
        bricks.allocate(b.store, part)
    assert b.n == len(keys) and 2 * b.n <= b.store.keys.size
    slots = bricks.find_many(b.store.keys, b.store.vals, keys)
    np.testing.assert_array_equal(slots, np.arange(len(keys)))  # slots in allocation order
    np.testing.assert_array_equal(b.coords(), coords)
    absent = keys + (1 << 42) * 3  # other bricks
    absent = absent[~np.isin(absent, keys)]
    assert (bricks.find_many(b.store.keys, b.store.vals, absent) == -1).all()


# ---------------------------------------------------------------- rays against the references


@pytest.mark.parametrize("brick", [8, 16])
def test_points_equal_reference_and_dense(brick):
    rng = np.random.default_rng(2)
    g0, g1 = random_segments(rng, 300, SPEC)
    want = np.zeros(SPEC.dims, np.int16)
    dense, sparse = both(brick=brick)
    miss, hit = dense.miss, dense.hit
    for r in range(0, 300, 30):  # one origin per call: insert_points' rays share one
        o = g0[r]
        ref.insert_points(want, np.broadcast_to(o, (30, 3)), g1[r : r + 30], miss, hit)
        for g in (dense, sparse):
            g.insert_points(world(SPEC, o), world(SPEC, g1[r : r + 30]))
    assert (want != 0).sum() > 1000
    np.testing.assert_array_equal(dense.data, want)
    np.testing.assert_array_equal(sparse.to_dense(), want)


@pytest.mark.parametrize("rays", ["thin", "fat"])
@pytest.mark.parametrize("brick", [8, 16])
def test_model_rays_equal_reference_and_dense(rays, brick):
    rng = np.random.default_rng(4)
    o, p, w, disp = model_rays(rng, 150, SPEC)
    plan = plan_model_rays(SPEC, MODEL, o, p, w, disp)
    want = np.zeros(SPEC.dims, np.int16)
    (ref.insert_thin_model if rays == "thin" else ref.insert_fat_model)(want, plan)
    assert (want > 0).sum() > 40 and (want < 0).sum() > 500
    dense, sparse = both(brick=brick)
    s1 = dense.insert_rays(o, p, w, disp, MODEL, rays=rays)
    s2 = sparse.insert_rays(o, p, w, disp, MODEL, rays=rays)
    assert s1 == s2
    np.testing.assert_array_equal(sparse.to_dense(), want)
    assert_same(dense, sparse)


def test_fat_rays_in_azimuth_order_with_a_tight_clamp_equal_dense():
    # From ORDER_MIN rays on the fat kernels go in azimuth order; with a tight clamp the order
    # shows, so this checks the sparse kernel keeps the dense one's.
    rng = np.random.default_rng(14)
    o, p, w, disp = model_rays(rng, 2600, SPEC)
    dense, sparse = both(clamp=(-300, 300))
    dense.insert_rays(o, p, w, disp, MODEL, rays="fat")
    sparse.insert_rays(o, p, w, disp, MODEL, rays="fat")
    assert (dense.data == 300).sum() > 20
    assert_same(dense, sparse)


def test_hostile_rays_equal_dense():
    """Rays leaving the grid, starting outside it, missing it, of zero length, along axes and
    on cell and brick boundaries, and from origins on the grid's faces."""
    rng = np.random.default_rng(5)
    dims = np.array(SPEC.dims, float)
    dense, sparse = both()
    for origin in ([5.0, 7.0, 3.0], [0.0, 0.0, 0.0], [24.0, 8.0, 16.0], [-3.0, 30.0, 2.5]):
        o = np.array(origin)
        g1 = o + rng.normal(0, 1, (400, 3)) * dims * 0.9  # many leave the grid
        g1[:20] = o  # zero length
        for a in range(3):  # along one axis, ending on a cell boundary or a brick boundary
            rows = slice(20 + 10 * a, 30 + 10 * a)
            g1[rows] = o
            g1[rows, a] = np.round(rng.uniform(-8, 32, 10) / 8) * 8
        g1[50:60] = np.floor(g1[50:60])  # endpoints on cell corners
        for g in (dense, sparse):
            g.insert_points(world(SPEC, o), world(SPEC, g1))
            g.insert_points(world(SPEC, o), world(SPEC, g1), max_range=0.4)
    assert_same(dense, sparse)
    # whole stereo pairs with both kinds, origins outside the grid
    o, p, w, disp = model_rays(rng, 200, SPEC)
    o = o + rng.normal(0, 0.5, o.shape)
    for rays in ("thin", "fat"):
        dense.insert_rays(o, p, w, disp, MODEL, rays=rays)
        sparse.insert_rays(o, p, w, disp, MODEL, rays=rays)
    assert_same(dense, sparse)
    # no brick outside the grid
    c = sparse.bricks.coords()
    assert (c >= 0).all() and (c * 8 < np.array(SPEC.dims)).all()


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_nan_and_infinite_inputs_are_refused(bad):
    sparse = SparseEvidenceGrid(SPEC)
    pts = np.zeros((3, 3))
    pts[1, 2] = bad
    with pytest.raises(ValueError, match="NaN or infinite"):
        sparse.insert_points((0, 0, 0), pts)
    with pytest.raises(ValueError, match="three finite numbers"):
        sparse.insert_points((0, bad, 0), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="NaN or infinite"):
        sparse.insert_stereo((0, 0, 0), (0.1, 0, 0), pts, np.ones(3), np.ones(3) * 20, MODEL)
    with pytest.raises(ValueError, match="NaN or infinite"):
        sparse.insert_rays(np.zeros(3), np.ones((3, 3)), [1, 1, bad], np.ones(3) * 20, MODEL)
    with pytest.raises(ValueError, match="NaN or infinite"):
        sparse.probability(pts)
    with pytest.raises(ValueError, match="brick"):
        SparseEvidenceGrid(SPEC, brick=4)
    assert sparse.n_bricks == 0  # nothing was written


def test_growth_mid_call_gives_the_grid_one_call_gives():
    # A store that starts with room for one brick grows many times inside one call (each time
    # the kernel stops before a ray and is called again from it).
    rng = np.random.default_rng(6)
    o, p, w, disp = model_rays(rng, 300, SPEC)
    for rays in ("thin", "fat"):
        dense, sparse = both()
        sparse.bricks = type(sparse.bricks)(8, False, capacity=1)
        dense.insert_rays(o, p, w, disp, MODEL, rays=rays)
        sparse.insert_rays(o, p, w, disp, MODEL, rays=rays)
        assert_same(dense, sparse)
    dense, sparse = both()
    sparse.bricks = type(sparse.bricks)(8, False, capacity=1)
    g0, g1 = random_segments(rng, 500, SPEC)
    dense.insert_points(world(SPEC, g0[0]), world(SPEC, g1))
    sparse.insert_points(world(SPEC, g0[0]), world(SPEC, g1))
    assert_same(dense, sparse)


# ---------------------------------------------------------------- forgetting


def test_forgetting_sensings_decay_and_blur_equal_dense():
    rng = np.random.default_rng(9)
    f = Forgetting(enabled=True, per_sensing=0.2, unsensed=0.05, blur=0.3, blur_every=2)
    dense, sparse = both(forgetting=f, clamp=(-6000, 6000))
    for step in range(5):
        o, p, w, disp = model_rays(rng, 80, SPEC)
        rays = "fat" if step % 2 else "thin"
        dense.insert_rays(o, p, w, disp, MODEL, rays=rays)
        sparse.insert_rays(o, p, w, disp, MODEL, rays=rays)
        g0, g1 = random_segments(rng, 60, SPEC)
        with dense.sensing(), sparse.sensing():  # one sensing in two parts
            for g in (dense, sparse):
                g.insert_points(world(SPEC, g0[0]), world(SPEC, g1[:30]))
                g.insert_points(world(SPEC, g0[0]), world(SPEC, g1[30:]))
        assert_same(dense, sparse)
    assert dense.updates == sparse.updates == 10
    for g in (dense, sparse):
        g.decay(0.3)
        g.blur(0.7)
    assert_same(dense, sparse)
    for g in (dense, sparse):
        g.decay(1.0)
    assert_same(dense, sparse)
    assert not sparse.to_dense().any()


def test_blur_reaches_cells_of_bricks_no_ray_touched():
    spec = GridSpec((0, 0, 0), 1.0, (20, 20, 20))
    dense, sparse = both(spec)
    for g in (dense, sparse):  # one ray ending on brick faces: its neighbours get a share
        g.insert_points((8.5, 8.5, 7.5), [(8.5, 8.5, 8.5)])
        g.insert_points((8.5, 8.5, 7.5), [(15.5, 15.5, 15.5), (7.5, 7.5, 7.5)])
    before = sparse.n_bricks
    for g in (dense, sparse):
        g.blur(1.0)
    assert_same(dense, sparse)
    assert sparse.n_bricks > before


# ---------------------------------------------------------------- queries, snapshots, files


def filled(rng, brick=8, spec=SPEC):
    dense, sparse = both(spec, brick=brick)
    o, p, w, disp = model_rays(rng, 150, spec)
    for g in (dense, sparse):
        g.insert_rays(o, p, w, disp, MODEL, rays="fat")
    return dense, sparse


def test_queries_equal_dense():
    rng = np.random.default_rng(10)
    dense, sparse = filled(rng)
    np.testing.assert_array_equal(sparse.classify(), dense.classify())
    np.testing.assert_array_equal(sparse.classify(0.6, 0.45), dense.classify(0.6, 0.45))
    assert sparse.counts() == dense.counts()
    # thresholds that take p = 0.5 count cells of no brick as the dense grid does
    for occ, free in ((0.5, 0.3), (0.7, 0.5), (0.45, 0.4)):
        assert sparse.counts(occ, free) == dense.counts(occ, free)
        for a, b in zip(sparse.occupied_cells(occ), dense.occupied_cells(occ), strict=True):
            np.testing.assert_array_equal(a, b)
        got, classes = sparse.classified_cells(occ, free), dense.classify(occ, free)
        np.testing.assert_array_equal(got[-1], np.argwhere(classes == -1))
    for a, b in zip(sparse.occupied_cells(), dense.occupied_cells(), strict=True):
        np.testing.assert_array_equal(a, b)
    classes = dense.classify()
    cells = sparse.classified_cells()
    np.testing.assert_array_equal(cells[1], np.argwhere(classes == 1))
    np.testing.assert_array_equal(cells[-1], np.argwhere(classes == -1))
    pts = world(SPEC, rng.uniform(-3, 26, (500, 3)))  # some outside the grid
    np.testing.assert_array_equal(sparse.probability(pts), dense.probability(pts))
    for lo, hi in (((-1, -1, -1), (9, 9, 9)), ((0.0, 0.0, 0.2), (0.4, 0.3, 0.5))):
        a, b = sparse.region_cells(lo, hi), dense.region_cells(lo, hi)
        assert a[0] == b[0]
        np.testing.assert_array_equal(a[1], b[1])
        assert sparse.region(lo, hi)[0] == dense.region(lo, hi)[0]
    for axis in range(3):
        for index in (0, 7, SPEC.dims[axis] - 1):
            np.testing.assert_array_equal(sparse.slice(axis, index), dense.slice(axis, index))
    np.testing.assert_array_equal(sparse.log_odds, dense.log_odds)
    copy = sparse.copy()
    sparse.clear()
    assert sparse.n_bricks == 0 and not sparse.to_dense().any()
    assert_same(dense, copy)


@pytest.mark.parametrize("brick", [8, 16])
def test_dirty_blocks_bring_a_copy_up_to_date(brick):
    """The dirty blocks, as GridSnapshot regions through the message layer, applied to the
    receiver's copy, give it the grid; a second call brings only what changed since."""
    from stereogrid.messages import codec
    from stereogrid.messages.grid import msg_to_snapshot, snapshot_to_msg

    rng = np.random.default_rng(11)
    dense, sparse = filled(rng, brick)
    receiver = np.zeros(SPEC.dims, np.int16)

    def apply(blocks):
        for offset, block in blocks:
            header = codec.header(1, sparse.updates, "world", "test")
            msg = snapshot_to_msg(
                SPEC, block, evidence_scale=sparse.scale, header=header, offset=offset
            )
            snap = msg_to_snapshot(type(msg).FromString(msg.SerializeToString()))
            (i, j, k), e = snap.offset, snap.evidence
            receiver[i : i + e.shape[0], j : j + e.shape[1], k : k + e.shape[2]] = e

    first = sparse.dirty_blocks()
    apply(first)
    np.testing.assert_array_equal(receiver, dense.data)
    assert sparse.dirty_blocks() == []
    # a few rays in one corner: only their bricks come again
    o, p, w, disp = model_rays(rng, 3, SPEC)
    for g in (dense, sparse):
        g.insert_rays(o, p, w, disp, MODEL, rays="thin")
    second = sparse.dirty_blocks()
    assert 0 < sum(b.size for _, b in second) < sum(b.size for _, b in first)
    apply(second)
    np.testing.assert_array_equal(receiver, dense.data)


@pytest.mark.parametrize("brick", [8, 16])
def test_checkpoint_round_trip_and_old_dense_checkpoints(tmp_path, brick):
    rng = np.random.default_rng(12)
    dense, sparse = filled(rng, brick)
    sparse.last_stamp_ns = 123
    sparse.save(tmp_path / "s.sggrid")
    back = SparseEvidenceGrid.load(tmp_path / "s.sggrid")
    assert back.brick == brick and back.updates == 1 and back.last_stamp_ns == 123
    assert back.n_bricks == sparse.n_bricks
    assert_same(dense, back)
    assert isinstance(load_any(tmp_path / "s.sggrid"), SparseEvidenceGrid)
    # a dense checkpoint (the old format) loads into either kind
    dense.save(tmp_path / "d.sggrid")
    from_dense = SparseEvidenceGrid.load(tmp_path / "d.sggrid", brick=brick)
    assert_same(dense, from_dense)
    assert from_dense.n_bricks <= sparse.n_bricks
    assert isinstance(load_any(tmp_path / "d.sggrid"), EvidenceGrid)
    # the dense loader refuses a sparse file and says which format it is
    with pytest.raises(CheckpointError, match=r"stereogrid\.grid\.sparse"):
        EvidenceGrid.load(tmp_path / "s.sggrid")
    # damage is refused
    blob = bytearray((tmp_path / "s.sggrid").read_bytes())
    blob[-5] ^= 0xFF
    (tmp_path / "bad.sggrid").write_bytes(bytes(blob))
    with pytest.raises(CheckpointError, match="checksum"):
        SparseEvidenceGrid.load(tmp_path / "bad.sggrid")
    (tmp_path / "short.sggrid").write_bytes(bytes(blob[:40]))
    with pytest.raises(CheckpointError):
        SparseEvidenceGrid.load(tmp_path / "short.sggrid")
    with pytest.raises(CheckpointError, match="does not exist"):
        SparseEvidenceGrid.load(tmp_path / "none.sggrid")


def test_a_sparse_checkpoint_keeps_the_one_before_it(tmp_path):
    """As the node writes them (keep_previous): the replaced checkpoint, sparse or an old dense
    one, becomes NAME.prev; a damaged one never pushes out a good previous one."""
    from stereogrid.grid.persist import previous_path

    rng = np.random.default_rng(14)
    dense, sparse = filled(rng)
    path = tmp_path / "map.sggrid"
    dense.save(path)  # an old dense checkpoint in place
    sparse.save(path, keep_previous=True)
    assert isinstance(load_any(previous_path(path)), EvidenceGrid)
    sparse.updates = 7
    sparse.save(path, keep_previous=True)
    assert SparseEvidenceGrid.load(previous_path(path)).updates == 1
    path.write_bytes(b"damaged")
    sparse.save(path, keep_previous=True)
    assert SparseEvidenceGrid.load(previous_path(path)).updates == 1  # not the damaged file
    assert SparseEvidenceGrid.load(path).updates == 7


def test_exports_take_the_sparse_grid(tmp_path):
    pytest.importorskip("pyoctomap")
    from stereogrid.grid import export

    rng = np.random.default_rng(13)
    dense, sparse = filled(rng)
    n_d = export.export_ply(dense, tmp_path / "d.ply")
    n_s = export.export_ply(sparse, tmp_path / "s.ply")
    assert n_d == n_s > 0
    assert (tmp_path / "d.ply").read_bytes() == (tmp_path / "s.ply").read_bytes()
    assert export.export_octomap(sparse, tmp_path / "s.bt") == export.export_octomap(
        dense, tmp_path / "d.bt"
    )
    a = export.slice_montage(sparse, 2)
    np.testing.assert_array_equal(a, export.slice_montage(dense, 2))


def test_bench_sparse_reports_its_figures():
    from stereogrid.grid import bench_sparse
    from tests.conftest import require_pyoctomap

    require_pyoctomap()
    r = bench_sparse.run(600, reps=1, views=2)
    assert r["identical"] is True
    for key in ("sparse_vs_dense", "sparse_vs_octomap", "bytes_per_observed_cell"):
        assert r[key] > 0, key
    assert r["sparse_vs_dense"] == r[f"sparse_vs_dense_thin_{bench_sparse.CHOSEN}"]
    assert r["bytes_per_observed_cell_thin_8"] >= 2.0  # 2 bytes a cell, and the hash
    with pytest.raises(ValueError, match="rays >= 100"):
        bench_sparse.run(10)
