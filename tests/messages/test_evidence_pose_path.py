"""StereoEvidence, PoseEstimate and Path messages round-trip, and bad ones are refused."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stereogrid.geometry.path2d import Arc, Line, Path
from stereogrid.messages import codec
from stereogrid.messages.codec import MessageError
from stereogrid.messages.evidence import evidence_to_msg, join_evidence, msg_to_evidence
from stereogrid.messages.path import msg_to_path, path_to_msg
from stereogrid.messages.pose import msg_to_pose_estimate, pose_estimate_to_msg
from stereogrid.v1 import evidence_pb2, planner_pb2, pose_pb2


def _pose(x, yaw):
    T = np.eye(4)
    T[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    T[0, 3] = x
    return T


def _evidence(n=7, seed=0, **kw):
    rng = np.random.default_rng(seed)
    return evidence_to_msg(
        [0, 0, 0], [0.1, 0, 0], rng.normal(size=(n, 3)), rng.uniform(0, 1, n),
        rng.uniform(0.5, 60, n), header=codec.header(5, 1, "world", "t"), **kw,
    )  # fmt: skip


def test_evidence_round_trips_with_and_without_the_optional_arrays():
    n = 9
    wire = _evidence(
        n, feature_px=np.ones((n, 2)), feature_id=np.arange(n), depth_bounds=np.ones((n, 2)),
        T_world_rig=_pose(1.0, 0.3), rig_id="r", frame_index=2**40, part=1, parts=3,
        frame_published_ns=77,
    )  # fmt: skip
    ev = msg_to_evidence(codec.decode(evidence_pb2.StereoEvidence, wire.SerializeToString()))
    assert len(ev) == n and ev.feature_id.dtype == np.uint32 and ev.feature_px.shape == (n, 2)
    assert (ev.rig_id, ev.frame_index, ev.part, ev.parts, ev.stamp_ns) == ("r", 2**40, 1, 3, 5)
    np.testing.assert_allclose(ev.T_world_rig, _pose(1.0, 0.3), atol=1e-12)
    bare = msg_to_evidence(_evidence(n))
    assert bare.feature_px is None and bare.depth_bounds is None and bare.T_world_rig is None
    np.testing.assert_array_equal(bare.endpoints, ev.endpoints)
    empty = msg_to_evidence(_evidence(0))
    assert len(empty) == 0


def test_moved_evidence_is_the_rigid_motion_of_the_original():
    ev = msg_to_evidence(_evidence(20))
    T = _pose(0.5, 1.0)
    m = ev.moved(T)
    want = ev.endpoints.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(m.endpoints, want)
    np.testing.assert_allclose(m.right_origin, T[:3, :3] @ ev.right_origin + T[:3, 3])
    np.testing.assert_array_equal(m.weights, ev.weights)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(weights=[0.5, 1.5]), "outside"),
        (dict(disparities=[1.0, 0.0]), "not positive"),
        (dict(endpoints=[[0, 0, np.nan], [0, 0, 1]]), "NaN"),
        (dict(feature_id=[1, 2, 3]), "rows"),
        (dict(part=3, parts=3), "part 3"),
    ],
)
def test_malformed_evidence_is_refused_when_encoded(kw, match):
    args = dict(endpoints=np.ones((2, 3)), weights=[0.5, 0.5], disparities=[1.0, 2.0])
    args.update(kw)
    with pytest.raises(MessageError, match=match):
        evidence_to_msg(
            [0, 0, 0], [0.1, 0, 0], args.pop("endpoints"), args.pop("weights"),
            args.pop("disparities"), header=codec.header(0), **args,
        )  # fmt: skip


def test_malformed_evidence_is_refused_when_decoded():
    good = _evidence(4)
    for mutate, match in [
        (lambda m: m.ClearField("endpoint"), "endpoint array is missing"),
        (lambda m: m.weight.CopyFrom(codec.array_to_msg(np.full(4, 2.0, np.float32))), "outside"),
        (lambda m: m.disparity.CopyFrom(codec.array_to_msg(np.ones(3, np.float32))), "rows"),
        (lambda m: m.ClearField("right_origin"), "right_origin"),
        (lambda m: setattr(m, "part", 2), "part 2"),
        (lambda m: setattr(m.t_world_rig.rotation, "w", 3.0), "norm"),
    ]:
        bad = evidence_pb2.StereoEvidence()
        bad.CopyFrom(good)
        mutate(bad)
        with pytest.raises(MessageError, match=match):
            msg_to_evidence(bad)


def test_joined_parts_hold_every_hypothesis_in_order():
    parts = [
        _evidence(3, seed=s, part=s, parts=3, feature_id=np.arange(3) + 3 * s) for s in range(3)
    ]
    whole = msg_to_evidence(join_evidence(parts))
    assert (whole.part, whole.parts) == (0, 1) and whole.feature_px is None
    assert whole.feature_id.tolist() == list(range(9))
    np.testing.assert_array_equal(
        whole.endpoints, np.concatenate([msg_to_evidence(p).endpoints for p in parts])
    )
    mixed = [parts[0], _evidence(3, seed=1, part=1, parts=3), parts[2]]
    with pytest.raises(MessageError, match="some parts"):
        join_evidence(mixed)


def test_pose_estimates_round_trip_and_give_the_correction():
    cov = np.diag(np.arange(1.0, 7.0))
    msg = pose_estimate_to_msg(
        _pose(1.0, 0.0), _pose(1.2, 0.1), header=codec.header(9), score=0.75, covariance=cov,
        converged=True, map_id="m", frame_index=4,
    )  # fmt: skip
    est = msg_to_pose_estimate(codec.decode(pose_pb2.PoseEstimate, msg.SerializeToString()))
    assert est.converged and est.score == 0.75 and est.map_id == "m" and est.frame_index == 4
    np.testing.assert_allclose(est.covariance, cov)
    np.testing.assert_allclose(est.correction @ est.prior, est.estimate, atol=1e-12)
    unknown = pose_estimate_to_msg(
        np.eye(4), np.eye(4), header=codec.header(0), score=0.0, covariance=np.full((6, 6), np.inf)
    )
    assert msg_to_pose_estimate(unknown).covariance is None
    with pytest.raises(MessageError, match="6×6"):
        pose_estimate_to_msg(
            np.eye(4), np.eye(4), header=codec.header(0), score=0, covariance=np.eye(3)
        )
    with pytest.raises(MessageError, match="score"):
        pose_estimate_to_msg(np.eye(4), np.eye(4), header=codec.header(0), score=float("nan"))
    for mutate, match in [
        (lambda m: m.ClearField("prior"), "prior or estimate"),
        (lambda m: m.covariance.extend([1.0]), "36"),
        (lambda m: setattr(m.estimate.translation, "x", float("inf")), "estimate"),
    ]:
        bad = pose_pb2.PoseEstimate()
        bad.CopyFrom(msg)
        mutate(bad)
        with pytest.raises(MessageError, match=match):
            msg_to_pose_estimate(bad)


def test_paths_round_trip_and_bad_segments_are_refused():
    path = Path((0.5, 0.25, 0.1), [Line((1.5, 0.25, 0.1)), Arc(0.8, 0.5), Line((3.0, 1.0, 0.6))])
    back = msg_to_path(codec.decode(planner_pb2.Path, path_to_msg(path).SerializeToString()))
    assert back.start == path.start and len(back.segments) == 3
    assert isinstance(back.segments[1], Arc) and back.segments[1].length_m == 0.8
    bad = path_to_msg(path)
    bad.segments.add()  # neither a line nor an arc
    with pytest.raises(MessageError, match="segment 3"):
        msg_to_path(bad)
    bad = path_to_msg(path)
    bad.segments[1].arc.turn_rad = float("nan")
    with pytest.raises(MessageError, match="segment 1"):
        msg_to_path(bad)
    bad = path_to_msg(path)
    bad.start.yaw = float("inf")
    with pytest.raises(MessageError, match="path start"):
        msg_to_path(bad)


def _rig():
    from stereogrid.geometry import StereoRig, camera_in_rig

    return StereoRig(640, 480, 420.0, 421.0, 319.5, 241.0, 0.12,
                     T_rig_left=camera_in_rig(0.2, (0.05, 0.0, 0.3)))  # fmt: skip


def _triangulated(n, seed=3):
    """Hypotheses placed as the stereo stage places them (its own triangulation)."""
    from stereogrid.stereo.triangulate import triangulate

    rng = np.random.default_rng(seed)
    rig = _rig()

    class Match:
        feature_px = np.stack([rng.uniform(0, 639, n), rng.uniform(0, 479, n)], 1)
        disparity = np.concatenate([[0.6, 1.0, 1.2, 300.0], rng.uniform(0.3, 90, n - 4)])
        weight = np.concatenate([[0.0, 1.0], rng.uniform(0, 1, n - 2)])
        feature_id = np.arange(n) // 2

    return rig, triangulate(Match, rig, _pose(1.5, 0.7))


def test_the_compact_form_decodes_to_the_full_forms_evidence_within_its_steps():
    from stereogrid.messages.evidence import DISPARITY_STEP, FAR_CAP_M, FEATURE_PX_STEP

    n = 400
    rig, ev = _triangulated(n)
    common = dict(
        header=codec.header(9, 1, "world", "t"), feature_px=ev.feature_px,
        feature_id=ev.feature_id, T_world_rig=_pose(1.5, 0.7), frame_index=4,
    )  # fmt: skip
    full = evidence_to_msg(ev.left_origin, ev.right_origin, ev.endpoints, ev.weight, ev.disparity,
                           depth_bounds=np.minimum(ev.depth_bounds, FAR_CAP_M), **common)  # fmt: skip
    compact = evidence_to_msg(ev.left_origin, ev.right_origin, ev.endpoints, ev.weight,
                              ev.disparity, compact_rig=rig, **common)  # fmt: skip
    size_full, size_compact = full.ByteSize(), compact.ByteSize()
    assert size_compact < 0.3 * size_full, (size_compact, size_full)
    a = msg_to_evidence(full)
    b = msg_to_evidence(codec.decode(evidence_pb2.StereoEvidence, compact.SerializeToString()))
    assert len(b) == n and b.feature_id.dtype == np.uint32
    np.testing.assert_array_equal(b.feature_id, a.feature_id)
    np.testing.assert_allclose(b.feature_px, a.feature_px, atol=FEATURE_PX_STEP / 2 + 1e-6)
    np.testing.assert_allclose(b.disparities, a.disparities, atol=DISPARITY_STEP / 2 + 1e-6)
    np.testing.assert_allclose(b.weights, a.weights, atol=1e-5)
    # each endpoint where the stage's own triangulation of the decoded pixel and disparity puts it
    from stereogrid.stereo.triangulate import triangulate

    class Again:
        feature_px, disparity, weight = b.feature_px, b.disparities, b.weights
        feature_id = b.feature_id

    want = triangulate(Again, rig, _pose(1.5, 0.7))
    np.testing.assert_allclose(b.endpoints, want.endpoints, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(b.depth_bounds, np.minimum(want.depth_bounds, FAR_CAP_M), rtol=1e-5)
    # and within the steps' error of the full form's
    depth = a.depth_bounds[:, 0] * (a.disparities + 1) / a.disparities
    err = np.linalg.norm(b.endpoints - a.endpoints, axis=1)
    assert (err <= 1e-3 + depth * 0.01).all()


def test_the_compact_form_falls_back_to_float_where_a_value_does_not_fit():
    rig, ev = _triangulated(50)
    d = ev.disparity.copy()
    d[5] = 900.0  # beyond 512 px in 1/128 px steps
    msg = evidence_to_msg(ev.left_origin, ev.right_origin, ev.endpoints, ev.weight, d,
                          header=codec.header(1), feature_px=ev.feature_px,
                          T_world_rig=_pose(1.5, 0.7), compact_rig=rig)  # fmt: skip
    assert msg.disparity.scale == 0 and msg.feature_px.scale > 0
    assert msg_to_evidence(msg).disparities[5] == 900.0


@pytest.mark.parametrize(
    "breakage, message",
    [
        (lambda m: setattr(m.camera.t_world_left.translation, "x", 9.0), "not at left_origin"),
        (lambda m: m.camera.ClearField("t_world_left"), "quaternion"),
        (lambda m: setattr(m.camera, "fx", 0.0), "camera fx"),
        (lambda m: setattr(m.camera, "fy", float("nan")), "camera fx"),
        (lambda m: m.ClearField("feature_px"), "feature_px"),
        (lambda m: setattr(m.disparity, "scale", -1.0), "fixed point"),
        (lambda m: setattr(m.disparity, "dtype", 10), "fixed point"),  # float32 with a scale
        (lambda m: setattr(m.disparity, "data", b"\x00\x00" * 30), "not positive"),
        (lambda m: m.feature_px.shape.__setitem__(0, 3), "shape"),
    ],
)
def test_a_broken_compact_form_is_refused_with_a_reason(breakage, message):
    rig, ev = _triangulated(30)
    msg = evidence_to_msg(ev.left_origin, ev.right_origin, ev.endpoints, ev.weight, ev.disparity,
                          header=codec.header(1), feature_px=ev.feature_px,
                          T_world_rig=_pose(1.5, 0.7), compact_rig=rig)  # fmt: skip
    breakage(msg)
    with pytest.raises(MessageError, match=message):
        msg_to_evidence(msg)


def test_compact_parts_join_into_one_full_pair():
    rig, ev = _triangulated(60)
    msgs = [
        evidence_to_msg(ev.left_origin, ev.right_origin, ev.endpoints[s], ev.weight[s],
                        ev.disparity[s], header=codec.header(3), feature_px=ev.feature_px[s],
                        T_world_rig=_pose(1.5, 0.7), compact_rig=rig, part=k, parts=2)
        for k, s in enumerate((slice(0, 25), slice(25, 60)))
    ]  # fmt: skip
    joined = join_evidence(msgs)
    assert not joined.HasField("camera") and joined.HasField("endpoint")
    one = msg_to_evidence(joined)
    parts = [msg_to_evidence(m) for m in msgs]
    np.testing.assert_array_equal(one.endpoints, np.concatenate([p.endpoints for p in parts]))
