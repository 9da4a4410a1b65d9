"""Every localize kernel against its plain numpy reference, on ordinary and hostile inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stereogrid.geometry import rig_pose
from stereogrid.grid import GridSpec
from stereogrid.localize import LocalCloud, MapPyramid, score_pose, search_3dof
from stereogrid.localize import _kernels as K
from stereogrid.localize.pyramid import FieldConfig

from . import reference as ref

BOX = lambda shape: np.array([0, shape[0], 0, shape[1], 0, shape[2]], np.int64)  # noqa: E731


def _random_evidence(shape, seed=0):
    rng = np.random.default_rng(seed)
    ev = rng.integers(-900, 900, shape).astype(np.int16)
    ev[rng.random(shape) < 0.5] = 0
    return ev


@pytest.mark.parametrize("shape", [(7, 5, 3), (1, 1, 1), (16, 9, 4)])
def test_fields_match_reference(shape):
    ev = _random_evidence(shape)
    occ = np.zeros(shape, np.float32)
    free = np.zeros(shape, np.float32)
    K.fields_from_evidence(ev, 10.0, 512.0, 5.0, 256.0, occ, free, BOX(shape))
    ro, rf = ref.fields(ev, 10.0, 512.0, 5.0, 256.0)
    np.testing.assert_allclose(occ, ro, atol=1e-6)
    np.testing.assert_allclose(free, rf, atol=1e-6)
    assert not ((occ > 0) & (free > 0)).any()  # kept apart: a cell is one or the other


@pytest.mark.parametrize("shape", [(8, 8, 4), (7, 5, 3), (1, 2, 1), (9, 1, 5)])
def test_pooling_and_dilation_match_reference(shape):
    rng = np.random.default_rng(1)
    a = rng.random(shape).astype(np.float32)
    out_shape = tuple(-(-s // 2) for s in shape)
    mx = np.zeros(out_shape, np.float32)
    mean = np.zeros(out_shape, np.float32)
    K.pool2(a, mx, True, BOX(out_shape))
    K.pool2(a, mean, False, BOX(out_shape))
    np.testing.assert_allclose(mx, ref.pool(a, "max"), atol=1e-6)
    np.testing.assert_allclose(mean, ref.pool(a, "mean"), atol=1e-6)
    xy_shape = (out_shape[0], out_shape[1], shape[2])
    mxy = np.zeros(xy_shape, np.float32)
    K.pool2_xy(a, mxy, BOX(xy_shape))
    np.testing.assert_allclose(mxy, ref.pool(a, "max", axes=(0, 1)), atol=1e-6)
    d = np.zeros((shape[0] + 1, shape[1] + 1, shape[2]), np.float32)
    K.dilate_xy(a, d, BOX(d.shape))
    np.testing.assert_allclose(d, ref.dilate_xy(a), atol=1e-6)
    s = np.zeros(shape, np.float32)
    K.soften(a, s, 0.5, BOX(shape))
    np.testing.assert_allclose(s, ref.soften(a, 0.5), atol=1e-6)


def test_pyramid_levels_and_incremental_update_equal_a_rebuild():
    spec = GridSpec((0.0, 0.0, 0.0), 0.1, (21, 18, 7))
    ev = _random_evidence(spec.dims, 2)
    pyr = MapPyramid(spec, np.zeros(spec.dims, np.int16))
    assert pyr.empty
    box = pyr.update(ev[3:11, 2:17, 1:6], (3, 2, 1))
    assert box == (3, 11, 2, 17, 1, 6)
    full = np.zeros(spec.dims, np.int16)
    full[3:11, 2:17, 1:6] = ev[3:11, 2:17, 1:6]
    fresh = MapPyramid(spec, full)
    assert not pyr.empty and pyr.updates == 1
    for h in range(pyr.levels):
        np.testing.assert_array_equal(pyr.occ_mean[h], fresh.occ_mean[h])
        np.testing.assert_array_equal(pyr.free_mean[h], fresh.free_mean[h])
        np.testing.assert_array_equal(pyr.occ_max[h], fresh.occ_max[h])
    np.testing.assert_array_equal(pyr.bound_occ, fresh.bound_occ)
    # the levels themselves, against the numpy chain
    c = FieldConfig()
    o, _ = ref.fields(full, 0.0, c.occ_hi * 256, 0.0, c.free_hi * 256)
    o = ref.soften(o, c.shoulder)
    np.testing.assert_allclose(fresh.occ_mean[0], o, atol=1e-6)
    m, bmax = o, o
    for h in range(1, fresh.levels):
        m = ref.pool(m, "mean")
        bmax = ref.pool(bmax, "max", axes=(0, 1))
        np.testing.assert_allclose(fresh.occ_mean[h], m, atol=1e-5)
        np.testing.assert_allclose(fresh.occ_max[h], bmax, atol=1e-6)
        off, dims = fresh.bound_offset[h], tuple(fresh.bound_dims[h])
        table = fresh.bound_occ[off : off + int(np.prod(dims))].reshape(dims)
        np.testing.assert_allclose(table, ref.dilate_xy(bmax), atol=1e-6)


def test_pyramid_rejects_bad_input():
    spec = GridSpec((0.0, 0.0, 0.0), 0.1, (8, 8, 4))
    with pytest.raises(ValueError, match="shape"):
        MapPyramid(spec, np.zeros((8, 8, 3), np.int16))
    with pytest.raises(ValueError, match="integer"):
        MapPyramid(spec, np.zeros(spec.dims, np.float32))
    pyr = MapPyramid(spec, np.zeros(spec.dims, np.int16))
    with pytest.raises(ValueError, match="does not fit"):
        pyr.update(np.zeros((4, 4, 4), np.int16), (6, 0, 0))
    with pytest.raises(ValueError, match="offset"):
        pyr.update(np.zeros((1, 1, 1), np.int16), (-1, 0, 0))


def _cloud(n, seed, spread=(6.0, 6.0, 3.0)):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-1, 1, (n, 3)) * np.array(spread)
    kinds = (rng.random(n) < 0.6).astype(np.int8)
    return LocalCloud(pts, kinds, rng.uniform(0.2, 2.0, n))


@pytest.mark.parametrize("trilinear", [False, True])
def test_scores_match_reference_including_borders(trilinear):
    rng = np.random.default_rng(3)
    occ = rng.random((12, 10, 6)).astype(np.float32)
    free = rng.random((12, 10, 6)).astype(np.float32)
    cloud = _cloud(400, 4)  # many points fall outside the grid and on its faces
    T = rig_pose(6.0, 5.0, 3.0, roll=0.1, pitch=-0.05, yaw=0.7)
    R, t = T[:3, :3], T[:3, 3]
    for free_reward in (True, False):
        out = np.zeros(len(cloud))
        total = K.score_points(
            occ, free, cloud.points, cloud.weights, cloud.kinds, R, t, 0.5, trilinear,
            free_reward, out,
        )  # fmt: skip
        want, v = ref.score(
            occ, free, cloud.points, cloud.weights, cloud.kinds, R, t, 0.5, trilinear
        )
        if not free_reward:
            x = cloud.points @ R.T + t
            look = ref.lookup_trilinear if trilinear else ref.lookup_nearest
            v = np.where(cloud.kinds == 1, v, -0.5 * look(occ, x))
            want = float((cloud.weights * v).sum())
        assert total == pytest.approx(want, rel=1e-9, abs=1e-9)
        np.testing.assert_allclose(out, v, atol=1e-9)


def test_gauss_newton_gradient_matches_finite_differences():
    rng = np.random.default_rng(5)
    occ = rng.random((14, 14, 8)).astype(np.float32)
    free = rng.random((14, 14, 8)).astype(np.float32)
    cloud = _cloud(300, 6, spread=(4.0, 4.0, 2.0))
    T = rig_pose(7.1, 6.9, 4.2, roll=0.02, pitch=0.01, yaw=0.3)
    H = np.zeros((6, 6))
    g = np.zeros(6)
    K.gauss_newton_system(
        occ, free, cloud.points, cloud.weights, cloud.kinds, T[:3, :3], T[:3, 3], 0.5, True, H, g
    )

    def sse(delta):
        from stereogrid.geometry import rotation_from_vector

        R = rotation_from_vector(delta[3:]) @ T[:3, :3]
        t = T[:3, 3] + delta[:3]
        _, v = ref.score(occ, free, cloud.points, cloud.weights, cloud.kinds, R, t, 0.5, True)
        return float((cloud.weights * (1 - v) ** 2).sum())

    eps = 1e-6
    num = np.array([(sse(eps * e) - sse(-eps * e)) / (2 * eps) for e in np.eye(6)])
    # d(sum w r^2)/d delta = 2 J^T W r = 2 g
    np.testing.assert_allclose(2 * g, num, rtol=1e-4, atol=1e-4)
    assert np.allclose(H, H.T) and np.linalg.eigvalsh(H).min() > -1e-9


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_branch_and_bound_finds_the_brute_force_optimum(seed):
    rng = np.random.default_rng(seed)
    spec = GridSpec((0.0, 0.0, 0.0), 0.1, (40, 36, 8))
    ev = np.zeros(spec.dims, np.int16)
    ev[rng.random(spec.dims) < 0.08] = 800
    ev[(ev == 0) & (rng.random(spec.dims) < 0.3)] = -400
    pyr = MapPyramid(spec, ev)
    idx = np.argwhere(ev > 0)[:200]
    pts = spec.cell_to_world(idx) - np.array([2.0, 1.8, 0.0])
    fidx = np.argwhere(ev < 0)[:80]
    fpts = spec.cell_to_world(fidx) - np.array([2.0, 1.8, 0.0])
    cloud = LocalCloud(
        np.concatenate([pts, fpts]),
        np.concatenate([np.ones(len(pts), np.int8), np.zeros(len(fpts), np.int8)]),
        np.concatenate([rng.uniform(0.5, 1.5, len(pts)), np.full(len(fpts), 0.3)]),
    )
    prior = rig_pose(2.0 + 0.13, 1.8 - 0.21, 0.0, yaw=0.05)
    res = search_3dof(pyr, cloud, prior, window_m=0.5, window_deg=8.0)
    assert res.nodes > 0 and res.leaves > 0
    yaws = res.yaws
    assert len(yaws) == res.rotations and yaws.min() == pytest.approx(-math.radians(8.0))
    q = cloud.points @ prior[:3, :3].T / spec.cell_size
    t0 = (prior[:3, 3] - np.asarray(spec.origin)) / spec.cell_size
    want = ref.brute_force_search(
        pyr.occ_mean[0],
        pyr.free_mean[0],
        q,
        cloud.weights,
        cloud.kinds,
        yaws,
        t0,
        res.window_cells,
        0.5,
    )
    assert res.score * cloud.weights.sum() == pytest.approx(want[0], rel=1e-9, abs=1e-9)
    # and the search does not visit every leaf
    assert res.leaves < len(yaws) * (2 * res.window_cells + 1) ** 2


def test_hostile_inputs():
    spec = GridSpec((0.0, 0.0, 0.0), 0.1, (16, 16, 8))
    empty = MapPyramid(spec, np.zeros(spec.dims, np.int16))
    cloud = _cloud(50, 7, spread=(1.0, 1.0, 0.5))
    # all-unknown map: every score is exactly zero, the search still answers
    assert score_pose(empty, cloud, rig_pose(0.8, 0.8, 0.4)) == 0.0
    res = search_3dof(empty, cloud, rig_pose(0.8, 0.8, 0.4), window_m=0.2, window_deg=5)
    assert res.score == 0.0
    # NaN and non-rigid poses, NaN points, bad kinds and weights are refused with a reason
    bad = rig_pose(0.8, 0.8, 0.4)
    bad[0, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        score_pose(empty, cloud, bad)
    with pytest.raises(ValueError, match="rigid"):
        search_3dof(empty, cloud, np.diag([2.0, 1, 1, 1]))
    with pytest.raises(ValueError, match="NaN"):
        LocalCloud(np.array([[np.nan, 0, 0]]), np.ones(1, np.int8), np.ones(1))
    with pytest.raises(ValueError, match="kinds"):
        LocalCloud(np.zeros((1, 3)), np.full(1, 3, np.int8), np.ones(1))
    with pytest.raises(ValueError, match="weights"):
        LocalCloud(np.zeros((1, 3)), np.ones(1, np.int8), np.zeros(1))
    # an empty cloud cannot be registered
    none = LocalCloud(np.zeros((0, 3)), np.zeros(0, np.int8), np.zeros(0))
    with pytest.raises(ValueError, match="no occupied"):
        search_3dof(empty, none, rig_pose())
    with pytest.raises(ValueError, match="window"):
        search_3dof(empty, cloud, rig_pose(), window_m=float("nan"))
    with pytest.raises(ValueError, match="level"):
        score_pose(empty, cloud, rig_pose(), level=99)
