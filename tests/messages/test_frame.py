"""StereoFrame ⇄ numpy: what goes out comes back, and a malformed frame is refused."""

from __future__ import annotations

import numpy as np
import pytest

from stereogrid.geometry import rig_pose
from stereogrid.messages import codec
from stereogrid.messages.codec import MessageError
from stereogrid.messages.frame import msg_to_stereo_frame, stereo_frame_to_msg
from stereogrid.v1 import stereo_frame_pb2


def _frame(**kw):
    rng = np.random.default_rng(0)
    left = rng.integers(0, 256, (4, 6), dtype=np.uint8)
    right = rng.integers(0, 256, (4, 6), dtype=np.uint8)
    header = codec.header(123, 7, "rig", "test")
    return left, right, stereo_frame_to_msg(left, right, header=header, **kw)


def test_a_frame_round_trips():
    T, T_truth = rig_pose(1.0, 2.0, 0.5, yaw=0.3), rig_pose(1.1, 2.0, 0.5, yaw=0.31)
    left, right, msg = _frame(
        T_world_rig=T, T_world_rig_truth=T_truth, rig_id="r", calibration_id="c", frame_index=9
    )
    f = msg_to_stereo_frame(codec.decode(stereo_frame_pb2.StereoFrame, codec.encode(msg)))
    np.testing.assert_array_equal(f["left"], left)
    np.testing.assert_array_equal(f["right"], right)
    np.testing.assert_allclose(f["T_world_rig"], T, atol=1e-12)  # through a quaternion
    np.testing.assert_allclose(f["T_world_rig_truth"], T_truth, atol=1e-12)
    assert (f["stamp_ns"], f["frame_index"], f["rig_id"], f["calibration_id"]) == (123, 9, "r", "c")
    _, _, bare = _frame()
    f = msg_to_stereo_frame(bare)
    assert f["T_world_rig"] is None and f["T_world_rig_truth"] is None


def test_a_malformed_frame_is_refused():
    _, _, msg = _frame()
    msg.right.CopyFrom(codec.image_to_msg(np.zeros((4, 5), np.uint8)))
    with pytest.raises(MessageError, match=r"left is \(4, 6\), right is \(4, 5\)"):
        msg_to_stereo_frame(msg)
    _, _, msg = _frame()
    msg.ClearField("left")
    with pytest.raises(MessageError, match="left or right image is missing"):
        msg_to_stereo_frame(msg)
    _, _, msg = _frame(T_world_rig=np.eye(4))
    msg.t_world_rig.rotation.w = 2.0
    with pytest.raises(MessageError, match="t_world_rig: rotation quaternion has norm"):
        msg_to_stereo_frame(msg)
    z = np.zeros((2, 2), np.uint8)
    with pytest.raises(MessageError, match="finite 4×4"):
        stereo_frame_to_msg(z, z, header=codec.header(0), T_world_rig=np.full((4, 4), np.nan))
