"""StereoEvidence ⇄ protobuf, validated, and the joining of a pair sent in parts.

A pair's evidence is N hypotheses: endpoint (world frame), weight in [0, 1], disparity > 0 px,
and optionally the feature's pixel, its id and the depth bounds at disparity ± 1 px. Producers
that only feed the grid (tests, benches, tools) may leave the optional arrays out.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from stereogrid.messages import codec
from stereogrid.messages.codec import MessageError
from stereogrid.v1 import evidence_pb2, header_pb2

# (field, columns or None for a vector, dtype, required)
_ARRAYS = (
    ("endpoint", 3, np.float32, True),
    ("weight", None, np.float32, True),
    ("disparity", None, np.float32, True),
    ("feature_px", 2, np.float32, False),
    ("feature_id", None, np.uint32, False),
    ("depth_bounds", 2, np.float32, False),
)
# the dataclass's name of each wire array
_NAMES = {
    "endpoint": "endpoints",
    "weight": "weights",
    "disparity": "disparities",
    "feature_px": "feature_px",
    "feature_id": "feature_id",
    "depth_bounds": "depth_bounds",
}


@dataclass(frozen=True)
class StereoEvidence:
    """A decoded StereoEvidence: one pair's (or one part's) hypotheses, validated."""

    left_origin: np.ndarray  # (3,) world-frame camera centres, float64
    right_origin: np.ndarray
    endpoints: np.ndarray  # (N, 3) world frame
    weights: np.ndarray  # (N,) in [0, 1]
    disparities: np.ndarray  # (N,) > 0 px
    feature_px: np.ndarray | None = None  # (N, 2) rectified left pixel
    feature_id: np.ndarray | None = None  # (N,) uint32, counted across a pair's parts
    depth_bounds: np.ndarray | None = None  # (N, 2) depth at disparity + 1 and - 1 px
    T_world_rig: np.ndarray | None = None  # the odometry pose the evidence was placed at
    stamp_ns: int = 0
    frame_index: int = 0
    rig_id: str = ""
    part: int = 0
    parts: int = 1
    frame_published_ns: int = 0

    def __len__(self) -> int:
        return int(self.endpoints.shape[0])

    def moved(self, T_new_old: np.ndarray) -> StereoEvidence:
        """The same evidence with its camera centres and endpoints moved by the rigid T_new_old."""
        R, t = T_new_old[:3, :3], T_new_old[:3, 3]
        return dataclasses.replace(
            self,
            left_origin=R @ self.left_origin + t,
            right_origin=R @ self.right_origin + t,
            endpoints=np.asarray(self.endpoints, np.float64) @ R.T + t,
        )


def _check(ev: dict, where: str) -> None:
    """One row per hypothesis in every array; weights in [0, 1]; disparities positive."""
    n = len(ev["endpoint"])
    for name, a in ev.items():
        if a is not None and len(a) != n:
            raise MessageError(f"{where}: {name} has {len(a)} rows, expected {n}")
    w, d = ev["weight"], ev["disparity"]
    if len(w) and ((w < 0) | (w > 1)).any():
        raise MessageError(
            f"{where}: weight has {int(((w < 0) | (w > 1)).sum())} values outside [0, 1]"
        )
    if len(d) and (d <= 0).any():
        raise MessageError(
            f"{where}: disparity has {int((d <= 0).sum())} values that are not positive"
        )


def evidence_to_msg(
    left_origin,
    right_origin,
    endpoints,
    weights,
    disparities,
    *,
    header: header_pb2.Header,
    feature_px=None,
    feature_id=None,
    depth_bounds=None,
    T_world_rig: np.ndarray | None = None,
    rig_id: str = "",
    frame_index: int = 0,
    part: int = 0,
    parts: int = 1,
    frame_published_ns: int = 0,
) -> evidence_pb2.StereoEvidence:
    """A StereoEvidence of N hypotheses, part `part` of a pair's `parts`; MessageError if malformed."""
    arrays = {
        "endpoint": endpoints, "weight": weights, "disparity": disparities,
        "feature_px": feature_px, "feature_id": feature_id, "depth_bounds": depth_bounds,
    }  # fmt: skip
    for name, cols, dtype, required in _ARRAYS:
        a = arrays[name]
        if a is None:
            if required:
                raise MessageError(f"stereo evidence: {name} is required")
            continue
        a = np.asarray(a).astype(dtype, copy=False)
        a = a.reshape(-1) if cols is None else a.reshape(-1, cols)
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            raise MessageError(f"stereo evidence: {name} holds NaN or infinite values")
        arrays[name] = a
    _check(arrays, "stereo evidence")
    if not 0 <= part < max(1, parts):
        raise MessageError(f"stereo evidence: part {part} of a pair in {parts} parts")
    msg = evidence_pb2.StereoEvidence(
        header=header,
        rig_id=rig_id,
        left_origin=codec.vector_to_msg(left_origin),
        right_origin=codec.vector_to_msg(right_origin),
        frame_index=int(frame_index),
        part=int(part),
        parts=int(parts),
        frame_published_ns=int(frame_published_ns),
    )
    if T_world_rig is not None:
        msg.t_world_rig.CopyFrom(codec.matrix_to_transform(T_world_rig))
    for name, _, _, _ in _ARRAYS:
        if arrays[name] is not None:
            getattr(msg, name).CopyFrom(codec.array_to_msg(arrays[name]))
    return msg


def msg_to_evidence(msg: evidence_pb2.StereoEvidence) -> StereoEvidence:
    """The validated content of a StereoEvidence; MessageError says what is wrong."""
    out: dict = {}
    for name, cols, dtype, required in _ARRAYS:
        if not msg.HasField(name):
            if required:
                raise MessageError(f"stereo evidence: {name} array is missing")
            out[name] = None
            continue
        shape = (None,) if cols is None else (None, cols)
        a = codec.msg_to_array(getattr(msg, name), name=name, dtype=dtype, shape=shape, finite=True)
        out[name] = a
    _check(out, "stereo evidence")
    if not msg.HasField("left_origin") or not msg.HasField("right_origin"):
        raise MessageError("stereo evidence: left_origin or right_origin is missing")
    parts = max(1, int(msg.parts))
    if msg.part >= parts:
        raise MessageError(f"stereo evidence: part {msg.part} of a pair in {parts} parts")
    T = (
        codec.transform_to_matrix(msg.t_world_rig, name="t_world_rig")
        if msg.HasField("t_world_rig")
        else None
    )
    return StereoEvidence(
        codec.msg_to_vector(msg.left_origin, name="left_origin"),
        codec.msg_to_vector(msg.right_origin, name="right_origin"),
        **{_NAMES[k]: v for k, v in out.items()},
        T_world_rig=T,
        stamp_ns=int(msg.header.stamp_ns),
        frame_index=int(msg.frame_index),
        rig_id=msg.rig_id,
        part=int(msg.part),
        parts=parts,
        frame_published_ns=int(msg.frame_published_ns),
    )


def join_evidence(msgs: list[evidence_pb2.StereoEvidence]) -> evidence_pb2.StereoEvidence:
    """The parts of one pair's evidence, in order, as one message (part 0 of 1)."""
    if not msgs:
        raise MessageError("no evidence parts to join")
    decoded = [msg_to_evidence(m) for m in msgs]
    out = evidence_pb2.StereoEvidence()
    out.CopyFrom(msgs[0])
    out.part, out.parts = 0, 1
    for name, _, _, _ in _ARRAYS:
        parts = [getattr(ev, _NAMES[name]) for ev in decoded]
        if any(p is None for p in parts):
            if not all(p is None for p in parts):
                raise MessageError(f"stereo evidence: {name} is in some parts of the pair only")
            out.ClearField(name)
            continue
        getattr(out, name).CopyFrom(codec.array_to_msg(np.concatenate(parts)))
    return out


class EvidenceJoiner:
    """Whole pairs from a stream of StereoEvidence parts, for consumers that work on whole pairs.

    add() returns the joined pair once its last part is in (a message of one part at once), and
    None before that. A pair whose parts do not arrive all and in order is dropped, and
    `dropped` says why (the caller counts it)."""

    def __init__(self):
        self._pending: list[evidence_pb2.StereoEvidence] = []
        self.dropped: str | None = None

    def add(self, msg: evidence_pb2.StereoEvidence) -> evidence_pb2.StereoEvidence | None:
        self.dropped = None
        parts, part = max(1, msg.parts), msg.part
        if part >= parts:
            raise MessageError(f"part {part} of a pair in {parts} parts")
        key = (msg.header.stamp_ns, msg.frame_index)
        if self._pending:
            first = self._pending[0]
            if (first.header.stamp_ns, first.frame_index) != key or part != len(self._pending):
                self.dropped = (
                    f"frame {first.frame_index} dropped: {len(self._pending)} of its "
                    f"{max(1, first.parts)} parts came"
                )
                self._pending = []
        if part != len(self._pending):
            self.dropped = f"frame {msg.frame_index} dropped: its parts before {part} are missing"
            return None
        if parts == 1:
            return msg
        self._pending.append(msg)
        if len(self._pending) < parts:
            return None
        joined, self._pending = join_evidence(self._pending), []
        return joined
