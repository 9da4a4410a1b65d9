"""Property tests of the public core functions (numpy in, numpy out): for any input of the right
Python type, extremes included (NaN, inf, zero, negative, huge, shapes that disagree, other
dtypes), each returns a valid result or raises the ValueError it documents; never another
exception. A valid result is checked for what it promises."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from stereogrid.geometry import GridSpec, StereoRig
from stereogrid.geometry.path2d import Arc, Line, Path, sample_path
from stereogrid.geometry.transforms import invert, rig_pose

from .common import SETTINGS, valid_or_value_error

EXTREMES = [0.0, -0.0, -1.0, 1e-300, 1e300, -1e300, math.nan, math.inf, -math.inf]
any_float = st.one_of(st.floats(-50, 50), st.sampled_from(EXTREMES))
dims_st = st.one_of(st.integers(-2, 12), st.sampled_from([0, 65536, 2**40]))


def points(n_max: int = 20):
    shape = st.tuples(st.integers(0, n_max), st.one_of(st.just(3), st.integers(0, 4)))
    return hnp.arrays(np.float64, shape, elements=any_float)


# ---------------------------------------------------------------- geometry


@SETTINGS
@given(
    st.lists(any_float, min_size=3, max_size=3),
    any_float,
    st.lists(dims_st, min_size=3, max_size=3),
)
def test_grid_spec(origin, cell, dims):
    spec = valid_or_value_error(GridSpec, tuple(origin), cell, tuple(dims))
    if spec is not None:
        assert spec.cell_size > 0 and all(1 <= d <= 65535 for d in spec.dims)
        assert all(math.isfinite(v) for v in spec.origin)


@SETTINGS
@given(
    st.integers(-2, 700),
    st.integers(-2, 500),
    any_float,
    any_float,
    any_float,
    any_float,
    any_float,
)
def test_stereo_rig(w, h, fx, fy, cx, cy, b):
    rig = valid_or_value_error(StereoRig, w, h, fx, fy, cx, cy, b)
    if rig is not None:
        assert rig.width > 0 and rig.height > 0
        valid_or_value_error(rig.check_metric, "a property test")


@SETTINGS
@given(st.lists(any_float, min_size=3, max_size=3),
       st.lists(st.tuples(st.booleans(), any_float, any_float, any_float), max_size=4),
       st.sampled_from([0.05, 0.0, -1.0, math.nan, 1e-9]), st.sampled_from([0.0, 0.3, -1.0, math.inf]))  # fmt: skip
def test_sample_path(start, segments, spacing, radius):
    segs = [Line((a, b, c)) if line else Arc(a, b) for line, a, b, c in segments]
    path = valid_or_value_error(Path, tuple(start), segs)
    if path is None:
        return
    out = valid_or_value_error(sample_path, path, spacing, radius)
    if out is not None:
        poses, seg = out
        assert poses.ndim == 2 and poses.shape[1] == 3 and np.isfinite(poses).all()
        assert len(seg) == len(poses)


@SETTINGS
@given(any_float, any_float, any_float)
def test_rig_pose_and_invert(x, y, yaw):
    T = valid_or_value_error(rig_pose, x, y, yaw)
    if T is not None and np.isfinite(T).all():
        np.testing.assert_allclose(invert(T) @ T, np.eye(4), atol=1e-6 * max(1.0, abs(x), abs(y)))


# ---------------------------------------------------------------- grid


def _grid():
    from stereogrid.grid import EvidenceGrid

    return EvidenceGrid(GridSpec((0.0, 0.0, 0.0), 0.1, (12, 10, 6)))


@SETTINGS
@given(hnp.arrays(np.float64, st.integers(1, 4), elements=any_float), points(),
       st.sampled_from([None, 0.5, 0.0, -1.0, math.nan, math.inf]), st.sampled_from([1, 2, 0, -1]))  # fmt: skip
def test_grid_insert_points(origin, endpoints, max_range, threads):
    g = _grid()
    before = g.data.copy()
    stats = valid_or_value_error(
        g.insert_points, origin, endpoints, max_range=max_range, threads=threads
    )
    if stats is None:
        assert np.array_equal(g.data, before)  # a refused call leaves the grid as it was
    else:
        assert stats.rays >= 0 and g.data.shape == (12, 10, 6)


@SETTINGS
@given(points(8), hnp.arrays(np.float64, st.integers(0, 9), elements=any_float),
       hnp.arrays(np.float64, st.integers(0, 9), elements=any_float),
       st.sampled_from([(0.0, 0.0, 0.0), (0.1, 0.0, 0.0), (math.nan, 0.0, 0.0)]),
       st.sampled_from(["thin", "fat", "wide"]))  # fmt: skip
def test_grid_insert_stereo(endpoints, weights, disparities, right, rays):
    from stereogrid.grid import SensorModelConfig

    g = _grid()
    model = SensorModelConfig().for_rig(500.0, 0.1)
    before = g.data.copy()
    stats = valid_or_value_error(g.insert_stereo, (0.05, 0.05, 0.05), right, endpoints, weights,
                                 disparities, model, rays=rays)  # fmt: skip
    if stats is None:
        assert np.array_equal(g.data, before)


@SETTINGS
@given(points(10), hnp.arrays(np.int64, st.tuples(st.integers(0, 10), st.sampled_from([2, 3])),
                              elements=st.integers(-(2**62), 2**62)),
       st.floats(-1, 2) | st.sampled_from([math.nan]), st.floats(-1, 2) | st.sampled_from([math.nan]))  # fmt: skip
def test_grid_queries(pts, cells, occ, free):
    g = _grid()
    g.insert_points((0.05, 0.5, 0.3), np.array([[1.0, 0.5, 0.3]]))
    p = valid_or_value_error(g.probability, pts)
    if p is not None:
        assert ((p >= 0) & (p <= 1)).all() and p.shape == (len(pts),)
    p = valid_or_value_error(g.cell_probability, cells)
    if p is not None:
        assert ((p >= 0) & (p <= 1)).all()
    c = valid_or_value_error(g.classify, occ, free)
    if c is not None:
        assert set(np.unique(c)) <= {-1, 0, 1} and 0 < free < occ < 1


@SETTINGS
@given(st.lists(any_float, min_size=3, max_size=3), st.lists(any_float, min_size=3, max_size=3))
def test_grid_region(lo, hi):
    g = _grid()
    out = valid_or_value_error(g.region_cells, lo, hi)
    if out is not None:
        offset, view = out
        assert all(0 <= o <= d for o, d in zip(offset, g.spec.dims, strict=True))
        assert all(o + s <= d for o, s, d in zip(offset, view.shape, g.spec.dims, strict=True))


# ---------------------------------------------------------------- stereo


@SETTINGS
@given(st.sampled_from([np.uint8, np.float32, np.float64, np.int32, np.bool_, np.complex64]),
       st.tuples(st.integers(0, 40), st.integers(0, 56)), st.booleans(),
       st.sampled_from([0.0, math.nan, math.inf]), st.booleans())  # fmt: skip
def test_stereo_match_pair(dtype, shape, same_shape, poison, with_rig):
    from stereogrid.stereo import match_pair, triangulate

    rng = np.random.default_rng(shape[0] * 100 + shape[1])
    left = (rng.uniform(0, 255, shape)).astype(dtype)
    right = left if same_shape else left[:, : max(0, shape[1] - 1)]
    if left.size and poison and left.dtype.kind == "f":
        left = left.copy()
        left.flat[0] = poison
    rig = (
        StereoRig(max(1, shape[1]), max(1, shape[0]), 40.0, 40.0, shape[1] / 2, shape[0] / 2, 0.1)
        if with_rig
        else None
    )
    r = valid_or_value_error(match_pair, left, right, rig)
    if r is None:
        return
    assert len(r.disparity) == len(r.weight) == len(r.feature_id)
    assert np.isfinite(r.disparity).all() and ((r.weight >= 0) & (r.weight <= 1)).all()
    if rig is not None:
        ev = triangulate(r, rig)
        assert np.isfinite(ev.endpoints).all()


@SETTINGS
@given(hnp.arrays(np.float64, st.tuples(st.integers(0, 6), st.sampled_from([1, 2, 3])), elements=any_float),
       hnp.arrays(np.float64, st.integers(0, 6), elements=any_float),
       st.sampled_from([np.eye(4), np.full((4, 4), np.nan), np.zeros((3, 3)), 2 * np.eye(4)]))  # fmt: skip
def test_stereo_triangulate(px, d, T):
    from stereogrid.stereo import triangulate

    class Result:  # what triangulate reads of a MatchResult
        feature_px, disparity = px, d
        weight, feature_id = np.full(len(d), 0.5), np.arange(len(d))

    rig = StereoRig(64, 48, 40.0, 40.0, 32.0, 24.0, 0.1)
    ev = valid_or_value_error(triangulate, Result, rig, T)
    if ev is not None:
        assert np.isfinite(ev.endpoints).all() and len(ev.endpoints) == len(ev.disparity)


# ---------------------------------------------------------------- localize


def _room():
    from stereogrid.grid import EVIDENCE_SCALE
    from stereogrid.localize.pyramid import MapPyramid

    spec = GridSpec((0.0, 0.0, 0.0), 0.1, (30, 30, 8))
    ev = np.full(spec.dims, -int(EVIDENCE_SCALE), np.int16)
    ev[[0, -1], :, :] = ev[:, [0, -1], :] = 4 * int(EVIDENCE_SCALE)
    ev[12:14, 5:9, :] = 4 * int(EVIDENCE_SCALE)
    return MapPyramid(spec, ev)


_ROOM = []


@SETTINGS
@given(points(30), st.sampled_from([np.eye(4), rig_pose(1.5, 1.5, 0.3), np.full((4, 4), np.nan), np.eye(3),
                                    2 * np.eye(4)]),
       st.sampled_from([0.5, 0.0, -1.0, math.nan, math.inf, 1e9]),
       st.sampled_from([10.0, 0.0, -5.0, math.nan, 1000.0]))  # fmt: skip
def test_localize_register(pts, prior, window_m, window_deg):
    from stereogrid.localize.cloud import LocalCloud
    from stereogrid.localize.search import register

    if not _ROOM:
        _ROOM.append(_room())
    cloud = valid_or_value_error(LocalCloud, pts, np.ones(len(pts), np.int8), np.ones(len(pts)))
    if cloud is None:
        return
    reg = valid_or_value_error(
        register, _ROOM[0], cloud, prior, window_m=window_m, window_deg=window_deg
    )
    if reg is not None:
        assert np.isfinite(reg.pose).all() and math.isfinite(reg.score)


# ---------------------------------------------------------------- planner


_CHECKER = []


def _checker():
    if not _CHECKER:
        from stereogrid.planner.check import Checker
        from stereogrid.planner.cmap import CollisionMap
        from stereogrid.planner.robot import RobotShape

        spec = GridSpec((0.0, 0.0, 0.0), 0.05, (40, 30, 12))
        p = np.full(spec.dims, 1e-3, np.float32)
        p[20, :, :] = 0.99
        _CHECKER.append(Checker(CollisionMap(p, spec, unknown_prior=0.5),
                                RobotShape.box(0.2, 0.2, 0.3).templates(0.05, 8, 2)))  # fmt: skip
    return _CHECKER[0]


@SETTINGS
@given(st.lists(any_float, min_size=3, max_size=3),
       st.lists(st.tuples(st.booleans(), any_float, any_float, any_float), max_size=3),
       st.sampled_from([0.5, 0.0, 1.0, -0.1, 1.5, math.nan]), st.sampled_from(["c2f", "dense", "other"]))  # fmt: skip
def test_planner_check_path(start, segments, threshold, method):
    segs = [Line((a, b, c)) if line else Arc(a, b) for line, a, b, c in segments]
    path = valid_or_value_error(Path, tuple(start), segs)
    if path is None:
        return
    ch = _checker()
    r = valid_or_value_error(ch.check_path, path, threshold, method=method)
    if r is not None:
        assert len(r.probabilities) == len(r.poses)
        assert ((r.probabilities >= 0) & (r.probabilities <= 1)).all()
        assert r.collision_free == (r.first_conflict == -1)


@SETTINGS
@given(st.lists(st.tuples(any_float, any_float, any_float), max_size=3), any_float, any_float)
def test_planner_robot_templates(boxes, radius, cell):
    from stereogrid.planner.robot import RobotShape

    b = np.array([[-x, -0.1, 0.0, x, 0.1, z, p] for x, z, p in boxes], np.float64).reshape(-1, 7)
    shape = valid_or_value_error(
        RobotShape, boxes=b, cylinders=np.array([[0, 0, 0, radius, 0.3, 1.0]])
    )
    if shape is not None:
        valid_or_value_error(shape.templates, cell if abs(cell) < 1 else 0.05, 4, 1)
