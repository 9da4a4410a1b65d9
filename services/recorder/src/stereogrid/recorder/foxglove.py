"""Our messages as Foxglove's well-known schemas (foxglove-schemas-protobuf), for logs that Foxglove
shows as images, point clouds, poses and paths rather than as raw messages.

`views(schema, payload)` gives the Foxglove messages one of our messages becomes, each with the
topic it goes on; a message with no view (statuses, procedures) gives none. The views sit beside
our channels in the same MCAP (the recorder with `foxglove: true`, or `stereogrid export-foxglove`),
marked as views so that replay and scoring skip them.

| our message (key)              | Foxglove view (topic)                                       |
|--------------------------------|-------------------------------------------------------------|
| StereoCalibration              | CameraCalibration `/{robot}/camera/calibration/left`, right |
|                                | (a rectified rig); `/tf` rig_odometry -> left -> right      |
| StereoFrame (camera/frames)    | RawImage `/{robot}/camera/frames/left` and `.../right`;     |
|                                | FrameTransforms `/tf` world -> rig_odometry                 |
| StereoEvidence                 | PointCloud `/{robot}/stereo/evidence` (x, y, z, weight)     |
| GridSnapshot                   | PointCloud `/{robot}/grid/snapshot` (occupied cell centres, |
|                                | p >= `occupied`; a region snapshot: that region's)          |
| PoseEstimate (localize/pose,   | PoseInFrame `/{robot}/localize/pose`; FrameTransforms `/tf` |
| camera/truth_pose)             | world -> rig (rig_truth for the truth)                      |
| Plan                           | PosesInFrame `/{robot}/navigator/plan`; SceneUpdate         |
|                                | `.../plan/scene` (the path as a line, green when found)     |

Frames: `world` (z up), `rig_odometry`, `rig` (localized), `rig_truth`; images in `left`/`right`.
"""

from __future__ import annotations

import math

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.Point3_pb2 import Point3
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.timestamp_pb2 import Timestamp

from stereogrid.geometry.transforms import rotation_to_quaternion
from stereogrid.messages import codec
from stereogrid.messages.calibration import msg_to_calibration
from stereogrid.messages.evidence import msg_to_evidence
from stereogrid.messages.grid import msg_to_snapshot
from stereogrid.recorder.config import OCCUPIED
from stereogrid.runtime import keys
from stereogrid.v1 import (
    calibration_pb2,
    evidence_pb2,
    grid_pb2,
    image_pb2,
    planner_pb2,
    pose_pb2,
    stereo_frame_pb2,
)

VIEW = "foxglove"  # a view channel's mark (mcap_log.VIEW in its metadata): not one of ours
TF_TOPIC = "/tf"

_ENCODINGS = {  # our pixel formats as Foxglove's (ROS) encodings, with bytes per pixel
    image_pb2.PIXEL_FORMAT_MONO8: ("mono8", 1),
    image_pb2.PIXEL_FORMAT_MONO16: ("mono16", 2),
    image_pb2.PIXEL_FORMAT_RGB8: ("rgb8", 3),
    image_pb2.PIXEL_FORMAT_BGR8: ("bgr8", 3),
    image_pb2.PIXEL_FORMAT_MONO32F: ("32FC1", 4),
}
_F32 = PackedElementField.FLOAT32


def _stamp(ns: int) -> Timestamp:
    ns = max(0, int(ns))
    return Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)


def _topic(key: str, *suffix: str) -> str:
    """sg/@v1/robot1/camera/frames -> /robot1/camera/frames[/suffix...] (ROS-style topic names)."""
    try:
        k = keys.parse(key)
        base = f"/{k.robot}/{k.service}/{k.name}"
    except keys.KeySpaceError:
        base = "/" + key.strip("/")
    return "/".join([base, *suffix])


def _quaternion(R: np.ndarray) -> Quaternion:
    w, x, y, z = rotation_to_quaternion(R)
    return Quaternion(x=x, y=y, z=z, w=w)


def _pose(T: np.ndarray) -> Pose:
    t = T[:3, 3]
    return Pose(position=Vector3(x=t[0], y=t[1], z=t[2]), orientation=_quaternion(T[:3, :3]))


def _transform(stamp: Timestamp, parent: str, child: str, T: np.ndarray) -> FrameTransforms:
    t = T[:3, 3]
    return FrameTransforms(
        transforms=[
            FrameTransform(
                timestamp=stamp,
                parent_frame_id=parent,
                child_frame_id=child,
                translation=Vector3(x=t[0], y=t[1], z=t[2]),
                rotation=_quaternion(T[:3, :3]),
            )
        ]
    )


def _cloud(stamp: Timestamp, points: np.ndarray, value: np.ndarray, value_name: str) -> PointCloud:
    """x, y, z and one value per point, float32, packed."""
    packed = np.empty((len(points), 4), dtype="<f4")
    packed[:, :3] = points
    packed[:, 3] = value
    fields = [
        PackedElementField(name=n, offset=4 * i, type=_F32)
        for i, n in enumerate(("x", "y", "z", value_name))
    ]
    return PointCloud(timestamp=stamp, frame_id="world", pose=_pose(np.eye(4)), point_stride=16,
                      fields=fields, data=packed.tobytes())  # fmt: skip


def _image(stamp: Timestamp, img: image_pb2.Image, frame_id: str) -> RawImage:
    encoding, bpp = _ENCODINGS.get(img.pixel_format, (None, 0))
    if encoding is None or len(img.data) != img.width * img.height * bpp:
        raise ValueError(f"{frame_id} image: pixel format {img.pixel_format} or size unreadable")
    return RawImage(timestamp=stamp, frame_id=frame_id, width=img.width, height=img.height,
                    encoding=encoding, step=img.width * bpp, data=img.data)  # fmt: skip


def _frame_views(key: str, msg: stereo_frame_pb2.StereoFrame):
    stamp = _stamp(msg.header.stamp_ns)
    for side in ("left", "right"):
        if msg.HasField(side):
            yield _topic(key, side), _image(stamp, getattr(msg, side), side)
    if msg.HasField("t_world_rig"):
        T = codec.transform_to_matrix(msg.t_world_rig, name="t_world_rig")
        yield TF_TOPIC, _transform(stamp, "world", "rig_odometry", T)


def _calibration_views(key: str, msg: calibration_pb2.StereoCalibration):
    """A rectified rig's pinhole pair (a raw rig's frames are not rectified: no calibration of
    Foxglove's pinhole kind fits them) and the cameras' place on the rig."""
    rig = msg_to_calibration(msg)
    stamp = _stamp(msg.header.stamp_ns)
    if rig.rectified:
        K = [rig.fx, 0.0, rig.cx, 0.0, rig.fy, rig.cy, 0.0, 0.0, 1.0]
        for side, tx in (("left", 0.0), ("right", -rig.fx * rig.baseline_m)):
            P = [rig.fx, 0.0, rig.cx, tx, 0.0, rig.fy, rig.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
            yield _topic(key, side), CameraCalibration(
                timestamp=stamp, frame_id=side, width=rig.width, height=rig.height,
                distortion_model="plumb_bob", D=[0.0] * 5, K=K, R=[1, 0, 0, 0, 1, 0, 0, 0, 1], P=P,
            )  # fmt: skip
    T_left_right = np.eye(4)
    T_left_right[0, 3] = rig.baseline_m  # rectified: the right camera along the left's +x
    yield (
        TF_TOPIC,
        FrameTransforms(
            transforms=[
                *_transform(stamp, "rig_odometry", "left", rig.T_rig_left).transforms,
                *_transform(stamp, "left", "right", T_left_right).transforms,
            ]
        ),
    )


def _evidence_views(key: str, msg: evidence_pb2.StereoEvidence):
    ev = msg_to_evidence(msg)
    yield _topic(key), _cloud(_stamp(ev.stamp_ns), ev.endpoints, ev.weights, "weight")


def _snapshot_views(key: str, msg: grid_pb2.GridSnapshot, occupied: float):
    snap = msg_to_snapshot(msg)
    threshold = math.log(occupied / (1.0 - occupied)) * snap.evidence_scale
    cells = np.argwhere(snap.evidence >= threshold) + np.asarray(snap.offset)
    log_odds = snap.evidence[tuple((cells - np.asarray(snap.offset)).T)] / snap.evidence_scale
    points = snap.spec.cell_to_world(cells) if len(cells) else np.zeros((0, 3))
    yield _topic(key), _cloud(_stamp(snap.stamp_ns), points, log_odds, "log_odds")


def _pose_views(key: str, msg: pose_pb2.PoseEstimate):
    stamp = _stamp(msg.header.stamp_ns)
    T = codec.transform_to_matrix(msg.estimate, name="estimate")
    yield _topic(key), PoseInFrame(timestamp=stamp, frame_id="world", pose=_pose(T))
    child = "rig_truth" if key.endswith("/truth_pose") else "rig"
    yield TF_TOPIC, _transform(stamp, "world", child, T)


def _plan_views(key: str, msg: planner_pb2.Plan):
    stamp = _stamp(msg.header.stamp_ns)
    poses = []
    for p in msg.poses:
        if not all(math.isfinite(v) for v in (p.x, p.y, p.yaw)):
            raise ValueError("plan: a pose is not finite")
        T = np.eye(4)
        c, s = math.cos(p.yaw), math.sin(p.yaw)
        T[:2, :2] = [[c, -s], [s, c]]
        T[:2, 3] = p.x, p.y
        poses.append(_pose(T))
    yield _topic(key), PosesInFrame(timestamp=stamp, frame_id="world", poses=poses)
    line = LinePrimitive(
        type=LinePrimitive.LINE_STRIP, pose=_pose(np.eye(4)), thickness=0.03,
        points=[Point3(x=q.position.x, y=q.position.y, z=0.02) for q in poses],
        color=Color(r=0.1, g=0.8, b=0.2, a=1.0) if msg.found else Color(r=0.9, g=0.2, b=0.1, a=1.0),
    )  # fmt: skip
    entity = SceneEntity(timestamp=stamp, frame_id="world", id="plan", lines=[line])
    yield _topic(key, "scene"), SceneUpdate(entities=[entity])


_VIEWS = {
    "stereogrid.v1.StereoFrame": (stereo_frame_pb2.StereoFrame, _frame_views),
    "stereogrid.v1.StereoCalibration": (calibration_pb2.StereoCalibration, _calibration_views),
    "stereogrid.v1.StereoEvidence": (evidence_pb2.StereoEvidence, _evidence_views),
    "stereogrid.v1.GridSnapshot": (grid_pb2.GridSnapshot, _snapshot_views),
    "stereogrid.v1.PoseEstimate": (pose_pb2.PoseEstimate, _pose_views),
    "stereogrid.v1.Plan": (planner_pb2.Plan, _plan_views),
}


def views(key: str, schema: str, payload: bytes, *, occupied: float = OCCUPIED):
    """[(topic, Foxglove message)] for one of our messages; [] when it has no view. A message
    that does not decode or validate raises codec.MessageError or ValueError."""
    if schema not in _VIEWS:
        return []
    cls, convert = _VIEWS[schema]
    msg = codec.decode(cls, payload, schema)
    if schema == "stereogrid.v1.GridSnapshot":
        return list(convert(key, msg, occupied))
    return list(convert(key, msg))
