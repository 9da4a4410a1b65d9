"""Two maps merged: the resampling kernel against its numpy reference, saturation, the relative pose
of two real maps of the synthetic floor (different frames, partly overlapping evidence), and the
refusals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stereogrid.geometry import GridSpec, invert, rig_pose
from stereogrid.grid import EvidenceGrid
from stereogrid.grid.sparse import SparseEvidenceGrid
from stereogrid.localize.merge import (
    MergeConfig,
    add_resampled,
    merge_maps,
    relative_pose,
    resample_reference,
)


def _random_sparse(spec: GridSpec, seed: int, fill: float = 0.02) -> SparseEvidenceGrid:
    rng = np.random.default_rng(seed)
    data = np.zeros(spec.dims, np.int16)
    n = int(fill * data.size)
    idx = tuple(rng.integers(0, d, n) for d in spec.dims)
    data[idx] = rng.integers(-3000, 3000, n).astype(np.int16)
    dense = EvidenceGrid(spec)
    dense.data = data
    return SparseEvidenceGrid.from_dense(dense, brick=8)


def _dense_of(grid) -> np.ndarray:
    return grid.to_dense() if isinstance(grid, SparseEvidenceGrid) else grid.data


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kernel_matches_numpy_reference(seed):
    """add_resampled into an empty grid (other origin, other cell size, a rotated frame) holds
    exactly what the per-cell numpy reference reads from the source."""
    rng = np.random.default_rng(seed)
    src = _random_sparse(GridSpec((-0.4, 0.3, -0.2), 0.05, (37, 29, 21)), seed, fill=0.1)
    target_spec = GridSpec((-1.0, -1.0, -0.6), 0.05 * (1.0 + 0.5 * (seed == 2)), (40, 44, 24))
    T = rig_pose(*rng.uniform(-0.3, 0.3, 3), yaw=rng.uniform(-math.pi, math.pi),
                 pitch=rng.uniform(-0.2, 0.2), roll=rng.uniform(-0.2, 0.2))  # fmt: skip
    ref = resample_reference(target_spec, src, T)
    assert np.count_nonzero(ref) > 100  # the test reads real evidence
    for target in (SparseEvidenceGrid(target_spec, brick=16), EvidenceGrid(target_spec)):
        changed = add_resampled(target, src, T)
        got = _dense_of(target)
        np.testing.assert_array_equal(got, ref)
        assert changed == np.count_nonzero(ref)


def test_identity_copies_exactly_and_saturates():
    spec = GridSpec((0.0, 0.0, 0.0), 0.1, (20, 24, 18))
    src = _random_sparse(spec, 5, fill=0.05)
    out = SparseEvidenceGrid(spec)
    add_resampled(out, src, np.eye(4))
    np.testing.assert_array_equal(out.to_dense(), src.to_dense())
    # adding a grid of large values twice saturates at the int16 clamp, both signs
    big = EvidenceGrid(spec)
    big.data[2, 3, 4] = 30000
    big.data[5, 6, 7] = -30000
    add_resampled(out, big, np.eye(4))
    add_resampled(out, big, np.eye(4))
    d = out.to_dense()
    assert d[2, 3, 4] == 32767 and d[5, 6, 7] == -32767
    # a cell the big grid did not touch keeps its own evidence
    keep = src.to_dense()
    assert d[0, 0, 0] == keep[0, 0, 0]


# ---------------------------------------------------------------- real maps of the floor


@pytest.fixture(scope="module")
def floor_maps():
    """Two maps of the floor's robot1 route, where it leaves the corridor for room n2: frames
    28-55 in the frame of frame 28, frames 40-66 in the frame of frame 40 (their evidence
    overlaps in frames 40-55, each holds what the other does not); T_map1_map2 =
    inv(T_world_28) T_world_40 is the truth. (A stretch of corridor alone aliases along it.)"""
    from stereogrid.pipeline.core import warm_up
    from stereogrid.pipeline.floor import floor_config, floor_source, map_route, robot_spec

    warm_up()
    cfg = floor_config()
    src = floor_source("robot1", 3, width=256)
    cell = 0.05
    spec = robot_spec(cell, float(src.poses_truth[0][2, 3]))

    class Part:  # frames a..b of the source
        def __init__(self, a, b):
            self.rig, self.a, self.b = src.rig, a, b

        def __len__(self):
            return self.b - self.a

        def __getitem__(self, i):
            return src[self.a + i]

    maps = []
    for a, b in ((28, 56), (40, 67)):
        T_world_start = src.poses_truth[a]
        maps.append(map_route(Part(a, b), spec, cfg, invert(T_world_start)).grid)
    T_true = invert(src.poses_truth[28]) @ src.poses_truth[40]
    return maps[0], maps[1], T_true, cell, -float(src.poses_truth[0][2, 3])


def _errors(T, T_true):
    E = invert(T_true) @ T
    t = float(np.linalg.norm(T[:3, 3] - T_true[:3, 3]))
    return t, math.degrees(math.acos(min(1.0, (np.trace(E[:3, :3]) - 1) / 2)))


def test_relative_pose_of_two_real_maps(floor_maps):
    map1, map2, T_true, cell, floor_z = floor_maps
    rel = relative_pose(map1, map2, MergeConfig(floor_z_m=floor_z))
    t, r = _errors(rel.T_map1_map2, T_true)
    assert t <= cell, f"translation off by {t / cell:.2f} cells"
    assert r <= 1.0, f"rotation off by {r:.2f} deg"
    assert rel.converged and rel.fine is not None


def test_merged_map_holds_both(floor_maps):
    map1, map2, T_true, _cell, _ = floor_maps
    result = merge_maps(map1, map2, T_true)
    g = result.grid
    # every occupied cell of map2, taken to map1's frame, is occupied in the merged map
    cells, _ = map2.occupied_cells(0.7)
    p = map2.spec.cell_to_world(cells) @ T_true[:3, :3].T + T_true[:3, 3]
    inside = g.spec.contains(p)
    assert inside.all()
    prob = g.probability(p)
    assert np.mean(prob > 0.5) > 0.95
    # more occupied cells than either map alone, fewer than both (they overlap)
    n = [m.counts(0.7, 0.3)["occupied"] for m in (map1, map2, g)]
    assert max(n[0], n[1]) < n[2] < n[0] + n[1]


def test_refusals():
    a = _random_sparse(GridSpec((0.0, 0.0, 0.0), 0.1, (16, 16, 16)), 1)
    b = _random_sparse(GridSpec((0.0, 0.0, 0.0), 0.05, (16, 16, 16)), 2)
    with pytest.raises(ValueError, match="share one cell size"):
        merge_maps(a, b)
    empty = SparseEvidenceGrid(GridSpec((0.0, 0.0, 0.0), 0.1, (16, 16, 16)))
    with pytest.raises(ValueError, match="holds no occupied cells"):
        merge_maps(a, empty)
    with pytest.raises(ValueError, match="must be an EvidenceGrid or a SparseEvidenceGrid"):
        merge_maps(a, np.zeros((16, 16, 16), np.int16))
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(ValueError):
        merge_maps(a, a, bad)
    with pytest.raises(ValueError, match="coarse_cell_m"):
        relative_pose(a, a, MergeConfig(coarse_cell_m=-1.0))
