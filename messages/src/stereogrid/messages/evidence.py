"""StereoEvidence ⇄ protobuf, validated, and the joining of a pair sent in parts.

A pair's evidence is N hypotheses: endpoint (world frame), weight in [0, 1], disparity > 0 px,
and optionally the feature's pixel, its id and the depth bounds at disparity ± 1 px. Producers
that only feed the grid (tests, benches, tools) may leave the optional arrays out.

The compact form (`compact_rig=`, what the stereo node sends over a robot's link) carries the
rectified left camera instead of endpoint and depth_bounds, which the decoder recomputes from
feature_px and disparity, and sends feature_px, disparity and weight in fixed point (uint16 in
FEATURE_PX_STEP, DISPARITY_STEP and WEIGHT_STEP): 10 bytes a hypothesis instead of 40.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from stereogrid.geometry import StereoRig, back_project
from stereogrid.messages import codec
from stereogrid.messages.codec import MessageError
from stereogrid.v1 import evidence_pb2, header_pb2

FAR_CAP_M = 1.0e6  # depth_bounds' far value where disparity - 1 px <= 0 (an unbounded ray)
# the compact form's fixed-point steps (uint16: pixels to 2048, disparities to 512 px; a value
# beyond goes as float32)
FEATURE_PX_STEP = 1.0 / 32.0
DISPARITY_STEP = 1.0 / 128.0
WEIGHT_STEP = 1.0 / 65535.0
_STEPS = {"feature_px": FEATURE_PX_STEP, "disparity": DISPARITY_STEP, "weight": WEIGHT_STEP}

# (field, columns or None for a vector, dtype, required)
# A pair comes in at most this many parts (the stereo node sends a handful); more is a sender's
# mistake that would keep a consumer's pair open for good.
MAX_PARTS = 4096

_ARRAYS = (
    ("endpoint", 3, np.float32, True),
    ("weight", None, np.float32, True),
    ("disparity", None, np.float32, True),
    ("feature_px", 2, np.float32, False),
    ("feature_id", None, (np.uint32, np.uint16), False),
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
    compact_rig: StereoRig | None = None,
) -> evidence_pb2.StereoEvidence:
    """A StereoEvidence of N hypotheses, part `part` of a pair's `parts`; MessageError if malformed.

    With `compact_rig` (the rig whose rectified geometry the hypotheses were triangulated in,
    placed by T_world_rig) the compact form: endpoints and depth bounds left out, feature_px,
    disparity and weight in fixed point, feature ids as uint16 where they fit."""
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
        a = np.asarray(a).astype(dtype if isinstance(dtype, type) else dtype[0], copy=False)
        a = a.reshape(-1) if cols is None else a.reshape(-1, cols)
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            raise MessageError(f"stereo evidence: {name} holds NaN or infinite values")
        arrays[name] = a
    _check(arrays, "stereo evidence")
    if not 0 <= part < max(1, parts) or parts > MAX_PARTS:
        raise MessageError(f"stereo evidence: part {part} of a pair in {parts} parts "
                           f"(at most {MAX_PARTS})")  # fmt: skip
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
    if compact_rig is not None:
        _compact(msg, arrays, compact_rig, T_world_rig)
        return msg
    for name, _, _, _ in _ARRAYS:
        if arrays[name] is not None:
            getattr(msg, name).CopyFrom(codec.array_to_msg(arrays[name]))
    return msg


def _compact(msg, arrays: dict, rig: StereoRig, T_world_rig) -> None:
    if T_world_rig is None or arrays["feature_px"] is None:
        raise MessageError("compact stereo evidence needs T_world_rig and feature_px")
    T_world_left = np.asarray(T_world_rig, np.float64) @ rig.T_rig_left
    msg.camera.CopyFrom(
        evidence_pb2.EvidenceCamera(
            fx=rig.fx, fy=rig.fy, cx=rig.cx, cy=rig.cy,
            t_world_left=codec.matrix_to_transform(T_world_left),
        )
    )  # fmt: skip
    for name in ("weight", "disparity", "feature_px"):
        fixed = codec.fixed_point_to_msg(arrays[name], _STEPS[name])
        getattr(msg, name).CopyFrom(fixed or codec.array_to_msg(arrays[name]))
    ids = arrays["feature_id"]
    if ids is not None:
        small = len(ids) == 0 or int(ids.max()) <= np.iinfo(np.uint16).max
        msg.feature_id.CopyFrom(codec.array_to_msg(ids.astype(np.uint16) if small else ids))


def _expand(msg, out: dict) -> None:
    """Endpoints and depth bounds of a compact StereoEvidence, from its camera."""
    px, d = out["feature_px"], out["disparity"]
    if px is None or d is None or len(px) != len(d):
        raise MessageError("compact stereo evidence: feature_px and disparity must have one row "
                           "per hypothesis")  # fmt: skip
    if len(d) and (d <= 0).any():
        raise MessageError(f"stereo evidence: disparity has {int((d <= 0).sum())} values that "
                           "are not positive")  # fmt: skip
    cam = msg.camera
    T = codec.transform_to_matrix(cam.t_world_left, name="camera.t_world_left")
    left = codec.msg_to_vector(msg.left_origin, name="left_origin")
    right = codec.msg_to_vector(msg.right_origin, name="right_origin")
    b = float(np.linalg.norm(right - left))
    k = np.array([cam.fx, cam.fy, cam.cx, cam.cy], np.float64)
    if not (np.isfinite(k).all() and cam.fx > 0 and cam.fy > 0 and b > 0):
        raise MessageError(f"compact stereo evidence: camera fx {cam.fx}, fy {cam.fy}, cx "
                           f"{cam.cx}, cy {cam.cy} with a baseline of {b} m")  # fmt: skip
    if np.linalg.norm(T[:3, 3] - left) > 1e-4:
        raise MessageError("compact stereo evidence: camera.t_world_left is not at left_origin")
    p = back_project(px, d, cam.fx, cam.fy, cam.cx, cam.cy, b)
    out["endpoint"] = (p @ T[:3, :3].T + T[:3, 3]).astype(np.float32)
    fb = cam.fx * b
    d64 = d.astype(np.float64)
    far = np.full_like(d64, FAR_CAP_M)
    np.divide(fb, d64 - 1.0, out=far, where=d64 > 1.0)
    out["depth_bounds"] = np.stack([fb / (d64 + 1.0), np.minimum(far, FAR_CAP_M)], 1).astype(
        np.float32
    )


def msg_to_evidence(msg: evidence_pb2.StereoEvidence) -> StereoEvidence:
    """The validated content of a StereoEvidence; MessageError says what is wrong."""
    out: dict = {}
    compact = msg.HasField("camera")
    for name, cols, dtype, required in _ARRAYS:
        if not msg.HasField(name):
            if required and not (compact and name == "endpoint"):
                raise MessageError(f"stereo evidence: {name} array is missing")
            out[name] = None
            continue
        shape = (None,) if cols is None else (None, cols)
        a = codec.msg_to_array(getattr(msg, name), name=name, dtype=dtype, shape=shape, finite=True)
        out[name] = a if name != "feature_id" else a.astype(np.uint32, copy=False)
    if not msg.HasField("left_origin") or not msg.HasField("right_origin"):
        raise MessageError("stereo evidence: left_origin or right_origin is missing")
    if compact and out["endpoint"] is None:
        _expand(msg, out)
    _check(out, "stereo evidence")
    parts = max(1, int(msg.parts))
    if parts > MAX_PARTS:
        raise MessageError(f"stereo evidence: a pair in {parts} parts (at most {MAX_PARTS})")
    if msg.part >= parts:
        raise MessageError(f"stereo evidence: part {msg.part} of a pair in {parts} parts")
    if msg.header.frame_id not in ("", "world"):
        raise MessageError(
            f"stereo evidence: header.frame_id is {msg.header.frame_id!r}; evidence is in 'world'"
        )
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


def check_pair_order(last: tuple[int, int] | None, stamp_ns: int, frame_index: int,
                     taken: str) -> None:  # fmt: skip
    """MessageError for a pair that must not follow `last` ((stamp_ns, frame_index) of the pair
    a consumer just took; `taken` says how, e.g. "folded"): the same pair again, or a stamp that
    runs backwards while the frame_index goes forward. A stream that starts over (both going
    back) is taken; an unstamped pair (0) is not judged."""
    if last is None or stamp_ns <= 0:
        return
    if (stamp_ns, frame_index) == last:
        raise MessageError(f"frame {frame_index} (stamp {stamp_ns}) again: it was just {taken}")
    if stamp_ns < last[0] and frame_index > last[1]:
        raise MessageError(
            f"frame {frame_index} is stamped {stamp_ns}, before frame {last[1]}'s "
            f"{last[0]}: its stamp runs backwards while its frame_index goes forward"
        )


def join_evidence(msgs: list[evidence_pb2.StereoEvidence]) -> evidence_pb2.StereoEvidence:
    """The parts of one pair's evidence, in order, as one message (part 0 of 1)."""
    if not msgs:
        raise MessageError("no evidence parts to join")
    decoded = [msg_to_evidence(m) for m in msgs]
    out = evidence_pb2.StereoEvidence()
    out.CopyFrom(msgs[0])
    out.part, out.parts = 0, 1
    out.ClearField("camera")  # the joined pair carries its endpoints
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
        if part >= parts or parts > MAX_PARTS:
            raise MessageError(f"part {part} of a pair in {parts} parts (at most {MAX_PARTS})")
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
