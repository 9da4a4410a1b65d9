"""What a recorded run's MCAP offers an A/B replay: the source's outputs (frames and their
calibration), the stereo evidence, and the truth the sim camera recorded (camera/truth.py)."""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stereogrid.camera.truth import truth_masks
from stereogrid.messages.codec import MessageError
from stereogrid.messages.grid import msg_to_snapshot
from stereogrid.messages.pose import msg_to_pose_estimate
from stereogrid.runtime import keys
from stereogrid.runtime.mcap_log import read_bus_log
from stereogrid.v1 import evidence_pb2, grid_pb2, pose_pb2, stereo_frame_pb2


class ABError(ValueError):
    """An A/B replay that cannot run as asked: the sentence says why."""


@dataclass
class Truth:
    spec: object  # GridSpec
    occupied: np.ndarray
    free: np.ndarray
    visible: np.ndarray


@dataclass
class RecordedRun:
    path: Path
    robot: str
    calibration: bytes | None = None  # StereoCalibration payload
    frames: list[tuple[int, bytes]] = field(default_factory=list)  # (stamp, StereoFrame payload)
    # stamp -> the evidence parts of that pair, in recorded order (StereoEvidence payloads)
    evidence: OrderedDict[int, list[bytes]] = field(default_factory=OrderedDict)
    truth: Truth | None = None
    truth_poses: dict[int, tuple[np.ndarray, np.ndarray]] = field(
        default_factory=dict
    )  # stamp -> (odometry, truth)
    keys: dict[str, int] = field(default_factory=dict)  # "service/output" -> messages

    def describe(self) -> str:
        parts = [f"{len(self.frames)} frames", f"{len(self.evidence)} pairs of evidence"]
        parts.append("a truth grid" if self.truth is not None else "no truth grid")
        parts.append(f"{len(self.truth_poses)} truth poses")
        return f"{self.path} (robot {self.robot}): " + ", ".join(parts)


def _robot_of(names: list[str], path: Path) -> str:
    robots = set()
    for name in names:
        try:
            k = keys.parse(name)
        except (ValueError, keys.KeySpaceError):
            continue
        if k.service == "camera" and k.name == "frames":
            robots.add(k.robot)
    if not robots:
        raise ABError(f"{path}: no camera frames (sg/@v1/ROBOT/camera/frames) in the log")
    if len(robots) > 1:
        raise ABError(f"{path}: frames of several robots ({', '.join(sorted(robots))}); "
                      "an A/B replay takes one")  # fmt: skip
    return robots.pop()


def read_run(path: str | Path) -> RecordedRun:
    """The log's replayable inputs and truth; ABError names what is missing or wrong."""
    path = Path(path)
    if not path.exists():
        raise ABError(f"{path} does not exist")
    try:
        messages = sorted(read_bus_log(path), key=lambda m: (m.log_time_ns, m.sequence))
    except Exception as exc:  # mcap raises its own kinds on a file that is no MCAP at all
        raise ABError(
            f"{path} is not a readable MCAP bus log ({type(exc).__name__}: {exc})"
        ) from None
    if not messages:
        raise ABError(f"{path} holds no messages")
    robot = _robot_of(sorted({m.key for m in messages}), path)
    run = RecordedRun(path=path, robot=robot)
    prefix = f"sg/@v1/{robot}/"
    seen_frames: set[int] = set()
    for m in messages:
        if not m.key.startswith(prefix):
            continue
        what = m.key[len(prefix) :]
        run.keys[what] = run.keys.get(what, 0) + 1
        try:
            if what == "camera/calibration":
                run.calibration = m.payload
            elif what == "camera/frames":
                msg = stereo_frame_pb2.StereoFrame.FromString(m.payload)
                stamp = msg.header.stamp_ns
                if stamp not in seen_frames:  # a frame recorded twice is sent once
                    seen_frames.add(stamp)
                    run.frames.append((stamp, m.payload))
            elif what == "stereo/evidence":
                msg = evidence_pb2.StereoEvidence.FromString(m.payload)
                run.evidence.setdefault(msg.header.stamp_ns, []).append(m.payload)
            elif what == "camera/truth_grid":
                snap = msg_to_snapshot(grid_pb2.GridSnapshot.FromString(m.payload))
                occ, free, vis = truth_masks(snap.evidence)
                run.truth = Truth(snap.spec, occ, free, vis)
            elif what == "camera/truth_pose":
                est = msg_to_pose_estimate(pose_pb2.PoseEstimate.FromString(m.payload))
                run.truth_poses[est.stamp_ns] = (est.prior, est.estimate)
        except (MessageError, ValueError) as exc:
            raise ABError(f"{path}: a {what} message does not decode: {exc}") from None
    if run.calibration is None and run.frames:
        raise ABError(f"{path}: frames but no camera/calibration; stereo cannot rectify them")
    return run
