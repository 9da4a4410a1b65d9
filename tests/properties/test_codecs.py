"""Property tests of the message layer: every msg_to_* decoder, given any message of its type
(fields drawn at random, extremes included), returns a valid result or raises the
MessageError it documents; never another exception. A valid result is checked too."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from stereogrid.messages import codec
from stereogrid.messages.calibration import calibration_to_msg, msg_to_calibration
from stereogrid.messages.codec import MessageError
from stereogrid.messages.evidence import MAX_PARTS, EvidenceJoiner, evidence_to_msg, msg_to_evidence
from stereogrid.messages.frame import msg_to_stereo_frame
from stereogrid.messages.grid import msg_to_region_query, msg_to_snapshot, snapshot_to_msg
from stereogrid.messages.path import msg_to_path
from stereogrid.messages.pose import msg_to_pose_estimate
from stereogrid.v1 import array_pb2, geometry_pb2, grid_pb2, image_pb2, planner_pb2, pose_pb2

from .common import SETTINGS

floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
small_floats = st.one_of(
    st.floats(-10, 10), st.sampled_from([0.0, -0.0, math.nan, math.inf, -math.inf, 1e300])
)
u32 = st.one_of(st.integers(0, 64), st.sampled_from([2**31, 2**32 - 1]))
u64 = st.one_of(st.integers(0, 64), st.sampled_from([2**32, 2**63, 2**64 - 1]))


def decoded(fn, msg):
    """fn(msg), or None for the documented MessageError; any other exception fails the test."""
    try:
        return fn(msg)
    except MessageError as exc:
        assert str(exc)  # a reason
        return None


@st.composite
def nd_arrays(draw):
    dtype = draw(st.sampled_from([*range(0, 13), 99]))
    shape = draw(
        st.lists(st.one_of(st.integers(0, 6), st.sampled_from([2**40, 2**62])), max_size=4)
    )
    n = draw(st.integers(0, 200))
    data = draw(st.binary(min_size=n, max_size=n))
    compression = draw(st.sampled_from([0, 1, 2, 3, 77]))
    scale = draw(st.one_of(st.just(0.0), small_floats))
    return array_pb2.NdArray(
        dtype=dtype, shape=shape, data=data, compression=compression, scale=scale
    )


@SETTINGS
@given(nd_arrays(), st.booleans())
def test_msg_to_array(msg, finite):
    a = decoded(lambda m: codec.msg_to_array(m, finite=finite), msg)
    if a is not None:
        assert a.shape == tuple(msg.shape)
        if finite and a.dtype.kind == "f":
            assert np.isfinite(a).all()


@SETTINGS
@given(st.sampled_from(sorted(codec.MESSAGE_TYPES)), st.binary(max_size=300))
def test_decode_any_bytes_as_any_type(name, payload):
    cls = codec.message_type(name)
    m = decoded(lambda p: codec.decode(cls, p, name), payload)
    assert m is None or isinstance(m, cls)


@SETTINGS
@given(st.integers(0, 7), u32, u32, st.binary(max_size=64))
def test_msg_to_image(fmt, w, h, data):
    msg = image_pb2.Image(pixel_format=fmt, width=w, height=h, data=data)
    img = decoded(codec.msg_to_image, msg)
    if img is not None:
        assert img.shape[:2] == (h, w)


@SETTINGS
@given(st.lists(floats, min_size=7, max_size=7))
def test_transform_to_matrix(v):
    msg = geometry_pb2.Transform(translation=geometry_pb2.Vector3(x=v[0], y=v[1], z=v[2]),
                                 rotation=geometry_pb2.Quaternion(w=v[3], x=v[4], y=v[5], z=v[6]))  # fmt: skip
    T = decoded(codec.transform_to_matrix, msg)
    if T is not None:
        assert np.isfinite(T).all()
        np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)


def _good_evidence(n=5):
    rng = np.random.default_rng(0)
    return evidence_to_msg(
        (0, 0, 0), (0.1, 0, 0), rng.uniform(1, 2, (n, 3)), np.full(n, 0.5), np.full(n, 10.0),
        header=codec.header(1000, 0, "world"), feature_px=rng.uniform(0, 50, (n, 2)),
        feature_id=np.arange(n), depth_bounds=np.ones((n, 2)), T_world_rig=np.eye(4),
    )  # fmt: skip


EVIDENCE_ARRAYS = ("endpoint", "weight", "disparity", "feature_px", "feature_id", "depth_bounds")


@SETTINGS
@given(st.sampled_from(EVIDENCE_ARRAYS), nd_arrays(), u32, u32, small_floats,
       st.sampled_from(["", "world", "rig"]))  # fmt: skip
def test_msg_to_evidence(name, array, part, parts, x, frame_id):
    msg = _good_evidence()
    getattr(msg, name).CopyFrom(array)
    msg.part, msg.parts = part, parts
    msg.left_origin.x = x
    msg.header.frame_id = frame_id
    ev = decoded(msg_to_evidence, msg)
    if ev is not None:
        n = len(ev)
        assert ev.weights.shape == (n,) and ev.disparities.shape == (n,)
        assert ((ev.weights >= 0) & (ev.weights <= 1)).all() and (ev.disparities > 0).all()
        assert ev.part < ev.parts <= MAX_PARTS and frame_id != "rig"
    # the joiner, fed the same, refuses with a MessageError or holds the part
    decoded(EvidenceJoiner().add, msg)


@st.composite
def snapshots(draw):
    spec = grid_pb2.GridSpec(
        cell_size_m=draw(small_floats), nx=draw(u32), ny=draw(u32), nz=draw(u32)
    )
    spec.origin.CopyFrom(geometry_pb2.Vector3(x=draw(small_floats), y=0.0, z=0.0))
    msg = grid_pb2.GridSnapshot(spec=spec, evidence=draw(nd_arrays()), evidence_scale=draw(small_floats),
                                offset_i=draw(u32), offset_j=draw(u32), offset_k=draw(u32))  # fmt: skip
    if draw(st.booleans()):  # a well-formed block, so that the checks past the arrays run too
        dims = (spec.nx % 5 + 1, spec.ny % 5 + 1, spec.nz % 5 + 1)
        spec.nx, spec.ny, spec.nz = dims
        msg.evidence.CopyFrom(codec.array_to_msg(np.zeros((2, 2, 2), np.int16)))
    return msg


@SETTINGS
@given(snapshots())
def test_msg_to_snapshot(msg):
    snap = decoded(msg_to_snapshot, msg)
    if snap is not None:
        assert snap.evidence.ndim == 3 and snap.evidence_scale > 0
        assert all(
            o + s <= d
            for o, s, d in zip(snap.offset, snap.evidence.shape, snap.spec.dims, strict=True)
        )


@SETTINGS
@given(st.booleans(), st.booleans(), st.lists(floats, min_size=6, max_size=6), st.integers(0, 9))
def test_msg_to_region_query(has_lo, has_hi, v, compression):
    msg = grid_pb2.GridRegionQuery(compression=compression)
    if has_lo:
        msg.min_corner.CopyFrom(geometry_pb2.Vector3(x=v[0], y=v[1], z=v[2]))
    if has_hi:
        msg.max_corner.CopyFrom(geometry_pb2.Vector3(x=v[3], y=v[4], z=v[5]))
    q = decoded(msg_to_region_query, msg)
    if q is not None and not q.whole:
        assert (np.asarray(q.max_corner) >= np.asarray(q.min_corner)).all()


@SETTINGS
@given(st.lists(small_floats, min_size=3, max_size=3),
       st.lists(st.tuples(st.sampled_from(["line", "arc", "none"]), small_floats, small_floats), max_size=5))  # fmt: skip
def test_msg_to_path(start, segments):
    msg = planner_pb2.Path(start=geometry_pb2.Pose2(x=start[0], y=start[1], yaw=start[2]))
    for kind, a, b in segments:
        seg = msg.segments.add()
        if kind == "line":
            seg.line.end.CopyFrom(geometry_pb2.Pose2(x=a, y=b, yaw=0.0))
        elif kind == "arc":
            seg.arc.length_m, seg.arc.turn_rad = a, b
    try:
        path = msg_to_path(msg)
    except ValueError as exc:  # documented: MessageError, or the Path's own ValueError
        assert str(exc)
        return
    assert len(path.segments) == len(segments)


@SETTINGS
@given(st.lists(floats, min_size=8, max_size=8), st.lists(floats, max_size=40))
def test_msg_to_pose_estimate(v, covariance):
    msg = pose_pb2.PoseEstimate(covariance=covariance, score=v[7])
    msg.prior.rotation.w = 1.0
    msg.estimate.translation.CopyFrom(geometry_pb2.Vector3(x=v[0], y=v[1], z=v[2]))
    msg.estimate.rotation.CopyFrom(geometry_pb2.Quaternion(w=v[3], x=v[4], y=v[5], z=v[6]))
    est = decoded(msg_to_pose_estimate, msg)
    if est is not None:
        assert np.isfinite(est.estimate).all()


@SETTINGS
@given(
    u32, u32, small_floats, small_floats, small_floats, small_floats, small_floats, st.booleans()
)
def test_msg_to_calibration(w, h, fx, cx, baseline, shift, tlr_w, raw):
    from stereogrid.geometry import StereoRig

    rig = StereoRig(64, 48, 50.0, 50.0, 31.5, 23.5, 0.1)
    msg = calibration_to_msg(rig)
    msg.rectified.width, msg.rectified.height = w, h
    msg.rectified.fx, msg.rectified.cx = fx, cx
    msg.baseline_m, msg.vertical_shift_px = baseline, shift
    msg.t_left_right.rotation.w = tlr_w
    if raw:
        msg.left.fx = fx
    back = decoded(msg_to_calibration, msg)
    if back is not None:
        assert (back.width, back.height) == (w, h) and math.isfinite(back.vertical_shift_px)


@SETTINGS
@given(st.integers(0, 7), u32, u32, st.integers(0, 3000), st.booleans(), small_floats)
def test_msg_to_stereo_frame(fmt, w, h, n, same, qw):
    from stereogrid.v1 import stereo_frame_pb2

    left = image_pb2.Image(pixel_format=fmt, width=w, height=h, data=bytes(n))
    right = left if same else image_pb2.Image(pixel_format=1, width=8, height=8, data=bytes(64))
    msg = stereo_frame_pb2.StereoFrame(left=left, right=right)
    msg.t_world_rig.rotation.w = qw
    f = decoded(msg_to_stereo_frame, msg)
    if f is not None:
        assert f["left"].shape[:2] == f["right"].shape[:2]


def test_a_good_snapshot_still_decodes():
    """The strategies above can produce valid messages: the valid path is exercised."""
    from stereogrid.geometry import GridSpec

    spec = GridSpec((0, 0, 0), 0.1, (2, 2, 2))
    msg = snapshot_to_msg(spec, np.ones((2, 2, 2), np.int16), evidence_scale=256.0,
                          header=codec.header(1), updates=1)  # fmt: skip
    assert msg_to_snapshot(msg).evidence.sum() == 8
    assert len(msg_to_evidence(_good_evidence())) == 5
