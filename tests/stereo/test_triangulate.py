"""Triangulation geometry: endpoints, origins, depth bounds, frames."""

from __future__ import annotations

import numpy as np
import pytest

from stereogrid.geometry import StereoRig
from stereogrid.stereo import points_in_left, triangulate
from stereogrid.stereo.correlate import MatchResult


def _rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _result(px, d, w):
    n = len(d)
    return MatchResult(
        feat_px=np.zeros((n, 2), np.int32),
        feat_source=np.zeros(n, np.uint8),
        feat_strength=np.ones(n, np.float32),
        feat_strong=np.zeros(n, bool),
        feature_id=np.arange(n, dtype=np.uint32),
        feature_px=np.asarray(px, np.float32),
        disparity=np.asarray(d, np.float32),
        weight=np.asarray(w, np.float32),
        measure=np.zeros(n, np.float32),
        rank=np.zeros(n, np.uint8),
        d_range=(0, 64),
        k=4,
    )


def test_points_project_back_to_both_cameras():
    g = StereoRig(640, 480, 500.0, 510.0, 320.0, 240.0, 0.156, T_rig_left=np.eye(4))
    rng = np.random.default_rng(1)
    P = np.stack([rng.uniform(-1, 1, 50), rng.uniform(-0.5, 0.5, 50), rng.uniform(1, 8, 50)], 1)
    u = g.fx * P[:, 0] / P[:, 2] + g.cx
    v = g.fy * P[:, 1] / P[:, 2] + g.cy
    d = g.fx * g.baseline_m / P[:, 2]
    np.testing.assert_allclose(points_in_left(np.stack([u, v], 1), d, g), P, rtol=1e-9)
    # the right camera (baseline along +x) sees the point at u - d
    u_r = g.fx * (P[:, 0] - g.baseline_m) / P[:, 2] + g.cx
    np.testing.assert_allclose(u - u_r, d, rtol=1e-9)


def test_world_frame_origins_and_bounds():
    T_rig_left = np.eye(4)
    T_rig_left[:3, 3] = [0.0, 0.0, 1.25]
    g = StereoRig(640, 480, 400.0, 400.0, 320.0, 240.0, 0.2, T_rig_left=T_rig_left)
    T_world_rig = np.eye(4)
    T_world_rig[:3, :3] = _rot_z(0.3)
    T_world_rig[:3, 3] = [2.0, -1.0, 0.0]
    r = _result(
        [[320, 240], [420, 200], [100, 300], [5, 5]], [40.0, 8.0, 0.5, -1.0], [1, 0.5, 0.2, 1]
    )
    ev = triangulate(r, g, T_world_rig)
    assert len(ev) == 3 and ev.dropped == 1  # disparity <= 0 has no depth
    T_wl = T_world_rig @ T_rig_left
    np.testing.assert_allclose(ev.left_origin, T_wl[:3, 3])
    np.testing.assert_allclose(ev.right_origin, T_wl[:3, 3] + T_wl[:3, :3] @ [0.2, 0, 0])
    # the centre pixel at d = 40 lies on the optical axis at z = f b / d = 2 m
    np.testing.assert_allclose(ev.endpoints[0], T_wl[:3, 3] + T_wl[:3, :3] @ [0, 0, 2.0])
    np.testing.assert_allclose(ev.depth, [2.0, 10.0, 160.0])
    assert (ev.depth_bounds[:, 0] < ev.depth).all()
    np.testing.assert_allclose(ev.depth_bounds[:2, 1], [80.0 / 39, 80.0 / 7])
    assert np.isinf(ev.depth_bounds[2, 1])  # d - 1 <= 0: unbounded
    np.testing.assert_allclose(ev.weight, [1, 0.5, 0.2])
    np.testing.assert_array_equal(ev.disparity, [40.0, 8.0, 0.5])
    np.testing.assert_array_equal(ev.feature_px, [[320, 240], [420, 200], [100, 300]])
    np.testing.assert_array_equal(ev.feature_id, [0, 1, 2])
    # each endpoint lies on the ray from either camera through it: distance from the left origin
    # scales with depth along the optical axis
    rays = ev.endpoints - ev.left_origin
    axis = T_wl[:3, :3] @ [0, 0, 1]
    np.testing.assert_allclose(rays @ axis, ev.depth, rtol=1e-9)


def test_evidence_owns_its_arrays_when_every_row_is_kept():
    g = StereoRig(640, 480, 400.0, 400.0, 320.0, 240.0, 0.2, T_rig_left=np.eye(4))
    r = _result([[320, 240], [100, 50]], [10.0, 20.0], [1.0, 0.5])
    r.feature_px = r.feature_px.astype(np.float64)  # already the evidence's dtype
    ev = triangulate(r, g)
    assert ev.dropped == 0 and len(ev) == 2
    for name in ("feature_px", "disparity", "weight", "feature_id"):
        assert not np.shares_memory(getattr(ev, name), getattr(r, name)), name
    np.testing.assert_array_equal(ev.feature_px, r.feature_px)


def test_bad_transform_is_refused():
    g = StereoRig(640, 480, 400.0, 400.0, 320.0, 240.0, 0.2, T_rig_left=np.eye(4))
    r = _result([[320, 240]], [10.0], [1.0])
    with pytest.raises(ValueError, match="rigid"):
        triangulate(r, g, np.diag([2.0, 1, 1, 1]))
    with pytest.raises(ValueError, match="4 x 4"):
        triangulate(r, g, np.eye(3))


def test_a_hypothesis_whose_endpoint_overflows_is_dropped():
    """Found by tests/properties: a pixel 1e300 off the image at a tiny disparity has a finite
    depth but an infinite endpoint, which the evidence message then refused."""
    g = StereoRig(640, 480, 400.0, 400.0, 320.0, 240.0, 0.2, T_rig_left=np.eye(4))
    r = _result([[320, 240], [0, 0], [100, 50]], [10.0, 1e-30, 20.0], [1.0, 0.5, 0.5])
    r.feature_px = r.feature_px.astype(np.float64)
    r.feature_px[1] = (1e300, 0.0)
    r.disparity = r.disparity.astype(np.float64)
    ev = triangulate(r, g)
    assert len(ev) == 2 and ev.dropped == 1 and np.isfinite(ev.endpoints).all()
    assert list(ev.feature_id) == [0, 2] and len(ev.depth) == len(ev.depth_bounds) == 2
