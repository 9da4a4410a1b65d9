"""Collision probability at poses and along paths: the dense kernel against numpy, the coarse-to-fine
bounds and verdicts against dense, and hostile inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stereogrid.grid import GridSpec
from stereogrid.planner import (
    KIND_EXACT,
    KIND_LOWER,
    KIND_NONE,
    KIND_UPPER,
    Checker,
    CollisionMap,
    Line,
    Path,
)

from . import reference as ref


def _reference(cm: CollisionMap, t, poses):
    spec = cm.spec
    out = []
    for x, y, yaw in poses:
        i = math.floor((x - spec.origin[0]) / spec.cell_size)
        j = math.floor((y - spec.origin[1]) / spec.cell_size)
        h = ref.heading_index(yaw, t.n_headings)
        out.append(
            ref.pose_log_free(cm.p, cm.prior, t.dense(h), t.radius_cells, t.kz0, cm.kg, i, j)
        )
    return np.array(out)


def _poses(spec: GridSpec, n, rng, border=False):
    lo, hi = spec.min_corner[:2], spec.max_corner[:2]
    p = np.column_stack([rng.uniform(lo[0], hi[0], n), rng.uniform(lo[1], hi[1], n),
                         rng.uniform(-4, 4, n)])  # fmt: skip
    if border:  # on the first and last cells and at the exact lower corner
        p[: n // 4, 0] = lo[0]
        p[n // 4 : n // 2, 1] = hi[1] - 1e-9
        p[n // 2 : 3 * n // 4, 0] = hi[0] - spec.cell_size / 3
    return p


@pytest.mark.parametrize("border", [False, True])
def test_dense_matches_numpy(random_cmap, small_templates, border):
    ch = Checker(random_cmap, small_templates)
    poses = _poses(random_cmap.spec, 60, np.random.default_rng(3), border)
    got = ch.check_poses(poses, 0.5, method="dense")
    want = _reference(random_cmap, small_templates, poses)
    assert np.all(got.kind == KIND_EXACT)
    finite = np.isfinite(want)
    np.testing.assert_allclose(got.log_free[finite], want[finite], rtol=1e-9, atol=1e-12)
    assert np.all(got.log_free[~finite] == -np.inf)
    np.testing.assert_allclose(got.probabilities, -np.expm1(want), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("threshold", [1e-6, 0.01, 0.3, 0.9, 0.999999, 1.0])
@pytest.mark.parametrize("prior", [0.0, 0.3, 1.0])
def test_coarse_to_fine_never_misses_and_bounds_hold(random_prob, small_spec, small_templates,
                                                     threshold, prior):  # fmt: skip
    # a sparser map so that every level decides some poses
    p = random_prob.copy()
    p[p < 0.4] *= 1e-4
    cm = CollisionMap(p, small_spec, unknown_prior=prior)
    ch = Checker(cm, small_templates)
    poses = _poses(
        small_spec, 300, np.random.default_rng(int(threshold * 1e6) + int(prior * 10)), True
    )
    dense = ch.check_poses(poses, threshold, method="dense")
    with np.errstate(divide="ignore"):
        dense_conflict = dense.log_free <= (math.log1p(-threshold) if threshold < 1 else -math.inf)
    for exact in (False, True):
        c = ch.check_poses(poses, threshold, exact=exact)
        np.testing.assert_array_equal(c.conflict, dense_conflict)
        up = c.kind == KIND_UPPER
        lo = c.kind == KIND_LOWER
        ex = c.kind == KIND_EXACT
        assert np.all(c.probabilities[up] >= dense.probabilities[up] - 1e-12)
        t_log = math.log1p(-threshold) if threshold < 1 else -math.inf
        assert np.all(c.log_free[up] > t_log)
        assert np.all(c.probabilities[lo] <= dense.probabilities[lo] + 1e-12)
        assert np.all(c.log_free[lo] <= t_log)
        np.testing.assert_allclose(
            c.probabilities[ex], dense.probabilities[ex], rtol=1e-9, atol=1e-12
        )
        if exact:
            assert not lo.any()
        assert c.first_conflict == (int(np.argmax(dense_conflict)) if dense_conflict.any() else -1)


def test_levels_are_used(random_prob, small_spec, small_templates):
    p = np.full(small_spec.dims, 1e-9, dtype=np.float32)
    p[20, 10:20, 2:8] = 0.99  # one wall piece
    cm = CollisionMap(p, small_spec, unknown_prior=0.5)
    ch = Checker(cm, small_templates)
    poses = _poses(small_spec, 400, np.random.default_rng(0))
    r = ch.check_poses(poses, 0.5)
    levels = set(np.unique(r.level[r.kind == KIND_UPPER]).tolist())
    assert small_templates.levels in levels  # most of the free space at the top level
    assert r.conflict.any() and not r.conflict.all()


def test_all_unknown_and_saturated_maps(small_spec, small_templates):
    zeros = np.zeros(small_spec.dims, dtype=np.float32)
    unknown = np.full(small_spec.dims, 0.5, dtype=np.float32)
    ones = np.ones(small_spec.dims, dtype=np.float32)
    poses = _poses(small_spec, 20, np.random.default_rng(5), True)
    r = Checker(CollisionMap(zeros, small_spec, unknown_prior=0.0), small_templates).check_poses(
        poses, 0.5
    )
    assert np.all(r.probabilities == 0.0) and r.collision_free
    # the same empty map, but outside the grid is unknown (prior 0.5): robots over the border
    # collide, robots inside do not
    r = Checker(CollisionMap(zeros, small_spec, unknown_prior=0.5), small_templates).check_poses(
        poses, 0.5
    )
    R = small_templates.radius_m
    lo, hi = small_spec.min_corner[:2], small_spec.max_corner[:2]
    deep = np.all((poses[:, :2] > lo + R + 0.06) & (poses[:, :2] < hi - R - 0.06), axis=1)
    assert deep.any() and (~deep).any()
    assert not r.conflict[deep].any()
    assert r.conflict[: len(poses) * 3 // 4].all()  # the border poses
    # all unknown with prior q: P = 1 - prod(1 - q r), the same everywhere for one heading
    cm = CollisionMap(unknown, small_spec, unknown_prior=0.01)
    ch = Checker(cm, small_templates)
    d = ch.check_poses(poses, 0.999, method="dense")
    for q, (_, _, yaw) in enumerate(poses):
        _, rr = small_templates.voxels(small_templates.heading_index(yaw))
        assert d.probabilities[q] == pytest.approx(
            -np.expm1(np.log1p(-np.float32(0.01) * rr).sum())
        )
    c = ch.check_poses(poses, 0.999)
    np.testing.assert_array_equal(c.conflict, d.probabilities >= 0.999)
    assert Checker(CollisionMap(unknown, small_spec, unknown_prior=0.0),
                   small_templates).check_poses(poses, 0.5).collision_free  # fmt: skip
    # saturated: every pose is certain to collide
    s = Checker(CollisionMap(ones, small_spec), small_templates)
    for method, exact in (("c2f", False), ("c2f", True), ("dense", False)):
        r = s.check_poses(poses, 0.5, method=method, exact=exact)
        assert r.conflict.all() and r.first_conflict == 0
        assert not np.isnan(r.probabilities).any()
    assert s.probability(poses[0]) == 1.0


def test_hostile_poses_are_refused(random_cmap, small_templates):
    ch = Checker(random_cmap, small_templates)
    with pytest.raises(ValueError, match="NaN"):
        ch.check_poses([[0.5, 0.5, np.nan]], 0.5)
    with pytest.raises(ValueError, match="NaN"):
        ch.check_poses([[np.inf, 0.5, 0.0]], 0.5)
    hi = random_cmap.spec.max_corner
    with pytest.raises(ValueError, match="outside the grid"):
        ch.check_poses([[hi[0], 0.5, 0.0]], 0.5)  # the far edge is outside: cells are [i, i + 1)
    with pytest.raises(ValueError, match="outside the grid"):
        ch.check_poses([[0.5, -1e-9, 0.0]], 0.5)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        ch.check_poses(np.zeros((4, 2)), 0.5)
    for thr in (0.0, -0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="threshold"):
            ch.check_poses([[0.5, 0.5, 0.0]], thr)
    with pytest.raises(ValueError, match="method"):
        ch.check_poses([[0.5, 0.5, 0.0]], 0.5, method="sparse")
    r = ch.check_poses(np.zeros((0, 3)), 0.5)
    assert len(r.probabilities) == 0 and r.collision_free and r.max_probability == 0.0


def test_path_check_sweeps_and_stops(small_spec, small_templates):
    p = np.full(small_spec.dims, 1e-9, dtype=np.float32)
    p[25, :, :] = 0.99  # a wall across x = 1.25 .. 1.30 m
    cm = CollisionMap(p, small_spec)
    ch = Checker(cm, small_templates)
    path = Path((0.3, 0.9, 0.0), [Line((1.9, 0.9, 0.0))])
    r = ch.check_path(path, 0.5)
    assert not r.collision_free
    assert np.all(np.diff(r.poses[:, 0]) <= small_spec.cell_size + 1e-12)
    # the first conflict is where the robot's front (x + 0.15 m) reaches the wall
    x_first = r.poses[r.first_conflict, 0]
    assert 1.25 - 0.15 - 2 * small_spec.cell_size <= x_first <= 1.25 - 0.15 + small_spec.cell_size
    assert np.all(~r.conflict[: r.first_conflict])
    s = ch.check_path(path, 0.5, stop_at_first=True)
    assert s.first_conflict == r.first_conflict
    assert np.all(s.kind[s.first_conflict + 1 :] == KIND_NONE)
    assert s.evaluated == s.first_conflict + 1
    # empty path: the start pose alone
    e = ch.check_path(Path((0.3, 0.9, 0.0)), 0.5)
    assert len(e.poses) == 1 and e.collision_free
    d = ch.check_path(path, 0.5, method="dense")
    assert d.first_conflict == r.first_conflict
    assert d.max_probability == pytest.approx(1.0)


def test_swept_volume_covers_the_path(small_spec, small_templates):
    cm = CollisionMap(np.zeros(small_spec.dims, np.float32), small_spec)
    ch = Checker(cm, small_templates)
    r = ch.check_path(Path((0.5, 0.9, 0.0), [Line((1.5, 0.9, 0.0))]), 0.5)
    cells, occ, prob = ch.swept_volume(r.poses, r.probabilities)
    x = small_spec.cell_to_world(cells)[:, 0]
    assert x.min() < 0.5 - 0.1 and x.max() > 1.5 + 0.1
    assert np.all(occ > 0) and np.all(prob == 0)
    assert len(np.unique(cells, axis=0)) == len(cells)
