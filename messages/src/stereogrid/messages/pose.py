"""PoseEstimate ⇄ protobuf, validated.

A PoseEstimate says where localization puts the rig (`estimate`, T_world_rig) against where
odometry put it (`prior`), with a score, a 6×6 covariance (x, y, z, roll, pitch, yaw; absent when
unknown) and whether the search converged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stereogrid.messages import codec
from stereogrid.messages.codec import MessageError
from stereogrid.v1 import header_pb2, pose_pb2


@dataclass(frozen=True)
class PoseEstimate:
    prior: np.ndarray  # T_world_rig from odometry, 4×4
    estimate: np.ndarray  # T_world_rig from localization, 4×4
    score: float
    covariance: np.ndarray | None  # 6×6, None when unknown
    converged: bool
    map_id: str = ""
    frame_index: int = 0
    stamp_ns: int = 0

    @property
    def correction(self) -> np.ndarray:
        """T_world_world that moves what was placed at the prior to where the estimate puts it."""
        return self.estimate @ np.linalg.inv(self.prior)


def pose_estimate_to_msg(
    prior: np.ndarray,
    estimate: np.ndarray,
    *,
    header: header_pb2.Header,
    score: float,
    covariance: np.ndarray | None = None,
    converged: bool = False,
    map_id: str = "",
    frame_index: int = 0,
) -> pose_pb2.PoseEstimate:
    """A PoseEstimate; a covariance holding NaN or infinity is left out (unknown)."""
    if not math.isfinite(score):
        raise MessageError(f"pose estimate: score must be finite, got {score!r}")
    msg = pose_pb2.PoseEstimate(
        header=header,
        prior=codec.matrix_to_transform(prior),
        estimate=codec.matrix_to_transform(estimate),
        score=float(score),
        converged=bool(converged),
        map_id=map_id,
        frame_index=int(frame_index),
    )
    if covariance is not None:
        cov = np.asarray(covariance, dtype=np.float64)
        if cov.shape != (6, 6):
            raise MessageError(f"pose estimate: covariance must be 6×6, got shape {cov.shape}")
        if np.isfinite(cov).all():
            msg.covariance.extend(cov.reshape(-1).tolist())
    return msg


def msg_to_pose_estimate(msg: pose_pb2.PoseEstimate) -> PoseEstimate:
    """The validated content of a PoseEstimate; MessageError says what is wrong."""
    if not msg.HasField("prior") or not msg.HasField("estimate"):
        raise MessageError("pose estimate: prior or estimate is missing")
    prior = codec.transform_to_matrix(msg.prior, name="prior")
    estimate = codec.transform_to_matrix(msg.estimate, name="estimate")
    if not math.isfinite(msg.score):
        raise MessageError(f"pose estimate: score is {msg.score!r}, expected a finite number")
    cov = None
    if len(msg.covariance):
        if len(msg.covariance) != 36:
            raise MessageError(
                f"pose estimate: covariance has {len(msg.covariance)} values, expected 36 (6×6)"
            )
        cov = np.asarray(msg.covariance, dtype=np.float64).reshape(6, 6)
        if not np.isfinite(cov).all():
            raise MessageError("pose estimate: covariance holds NaN or infinite values")
    return PoseEstimate(
        prior, estimate, float(msg.score), cov, bool(msg.converged), msg.map_id,
        int(msg.frame_index), int(msg.header.stamp_ns),
    )  # fmt: skip
