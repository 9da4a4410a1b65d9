"""StereoFrame ⇄ numpy, validated: one synchronised pair of images with the rig's odometry prior
(and, for simulated or surveyed sources, its true pose), under a calibration id."""

from __future__ import annotations

import numpy as np

from stereogrid.messages.codec import (
    MessageError,
    image_to_msg,
    matrix_to_transform,
    msg_to_image,
    transform_to_matrix,
)
from stereogrid.v1 import header_pb2, stereo_frame_pb2


def stereo_frame_to_msg(
    left: np.ndarray,
    right: np.ndarray,
    *,
    header: header_pb2.Header,
    T_world_rig: np.ndarray | None = None,
    T_world_rig_truth: np.ndarray | None = None,
    rig_id: str = "",
    calibration_id: str = "",
    frame_index: int = 0,
) -> stereo_frame_pb2.StereoFrame:
    msg = stereo_frame_pb2.StereoFrame(
        rig_id=rig_id, calibration_id=calibration_id, frame_index=frame_index
    )
    msg.header.CopyFrom(header)
    msg.left.CopyFrom(image_to_msg(left, header))
    msg.right.CopyFrom(image_to_msg(right, header))
    if T_world_rig is not None:
        msg.t_world_rig.CopyFrom(matrix_to_transform(T_world_rig))
    if T_world_rig_truth is not None:
        msg.t_world_rig_truth.CopyFrom(matrix_to_transform(T_world_rig_truth))
    return msg


def msg_to_stereo_frame(msg: stereo_frame_pb2.StereoFrame) -> dict:
    """Validated content of a StereoFrame, as a dict: left, right (arrays of one shape),
    T_world_rig and T_world_rig_truth (4×4, None when absent), stamp_ns, frame_index, rig_id,
    calibration_id."""
    if not msg.HasField("left") or not msg.HasField("right"):
        raise MessageError("stereo frame: left or right image is missing")
    left = msg_to_image(msg.left, name="left image")
    right = msg_to_image(msg.right, name="right image")
    if left.shape != right.shape:
        raise MessageError(
            f"stereo frame: left is {left.shape}, right is {right.shape}; they must match"
        )
    T = (
        transform_to_matrix(msg.t_world_rig, name="t_world_rig")
        if msg.HasField("t_world_rig")
        else None
    )
    T_truth = (
        transform_to_matrix(msg.t_world_rig_truth, name="t_world_rig_truth")
        if msg.HasField("t_world_rig_truth")
        else None
    )
    return {
        "left": left,
        "right": right,
        "T_world_rig": T,
        "T_world_rig_truth": T_truth,
        "stamp_ns": msg.header.stamp_ns,
        "frame_index": msg.frame_index,
        "rig_id": msg.rig_id,
        "calibration_id": msg.calibration_id,
    }
