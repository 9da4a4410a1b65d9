"""The localize contract's kit (proto/contracts/localize.md): the office's exact map on
grid/snapshot, each pair's evidence (the office's exact depth placed at the frame's odometry) on
stereo/evidence, PoseEstimate out, the relocalize procedure."""

from __future__ import annotations

import math
import time
from typing import ClassVar

import numpy as np

from stereogrid.messages import codec
from stereogrid.messages.codec import MessageError
from stereogrid.messages.grid import snapshot_to_msg
from stereogrid.messages.pose import msg_to_pose_estimate
from stereogrid.runtime import bus
from stereogrid.v1 import evidence_pb2, grid_pb2, pose_pb2

from . import inputs, kit
from .base import Contract
from .stereo import STEREOGRID

# what a unit or frame mistake (millimetres, the camera's frame for the rig's) exceeds by far
MAX_POSITION_ERROR_M = 0.3
MAX_YAW_ERROR_DEG = 5.0


def _yaw(T: np.ndarray) -> float:
    """Heading of the rig's forward axis (x, z up) about the world's z."""
    return math.atan2(T[1, 0], T[0, 0])


class LocalizeContract(Contract):
    service = "localize"
    implementations: ClassVar[dict[str, list[str]]] = {
        "ours": [*STEREOGRID, "localize", "--rerun", "off"],
        "gicp": [*STEREOGRID, "localize-gicp", "--rerun", "off"],
    }
    frames = 3

    def prepare(self) -> None:
        o = self.office = inputs.office(self.frames)
        self.evidence = [inputs.truth_evidence(o, i) for i in range(self.frames)]
        ev, scale = inputs.truth_map(o)
        self.map_msg = snapshot_to_msg(
            inputs.OFFICE_SPEC, ev, evidence_scale=scale,
            header=codec.header(o.pairs[0].stamp_ns, 0, "world", "grid/conform"), updates=1,
            map_id="office_truth",
        )  # fmt: skip
        self.snap_pub = bus.Publisher(
            self.session, self.key("grid", "snapshot"), grid_pb2.GridSnapshot
        )
        self.pub = bus.Publisher(self.session, self.key("stereo", "evidence"),
                                 evidence_pb2.StereoEvidence, block_when_congested=True)  # fmt: skip
        self.poses = kit.Capture(self.session, self.key("localize", "pose"))
        ok_ev = self.pub.wait_for_subscribers(timeout=30, settle=0.3)
        ok_map = self.snap_pub.wait_for_subscribers(timeout=5, settle=0.3)
        self.check(
            "subscribes", ok_ev and ok_map,
            f"subscribers on {self.pub.key} and {self.snap_pub.key}" if ok_ev and ok_map else
            f"nobody subscribed to {self.pub.key if not ok_ev else self.snap_pub.key} within 30 s",
        )  # fmt: skip
        self.snap_pub.put(self.map_msg)
        time.sleep(0.5)
        self._seq = 0

    def _send(self, i: int, stamp_offset: int = 0, frame_index: int | None = None) -> int:
        ev = self.evidence[i]
        half = len(ev.disparity) // 2
        for part, rows in enumerate((slice(0, half), slice(half, None))):
            m = inputs.evidence_message(self.office, i, ev, seq=self._seq, part=part, parts=2,
                                        rows=rows)  # fmt: skip
            m.header.stamp_ns += stamp_offset
            if frame_index is not None:
                m.frame_index = frame_index
            self.pub.put(m)
        self._seq += 1
        return self.office.pairs[i].stamp_ns + stamp_offset

    def _pose_for(self, stamp: int, start: int, timeout: float):
        return self.poses.first_with_stamp(pose_pb2.PoseEstimate, stamp, start, timeout)

    def expected_processed(self) -> int:
        return self.frames

    def drive(self) -> None:
        o = self.office
        got, times = [], []
        for i in range(self.frames):
            start = len(self.poses)
            t0 = time.monotonic()
            stamp = self._send(i)
            m = self._pose_for(stamp, start, self.startup_s if i == 0 else self.step_s)
            if m is None:
                break
            times.append(time.monotonic() - t0)
            got.append(m)
        self.check("pose per pair", len(got) == self.frames,
                   f"{len(got)} of {self.frames} pairs (2 parts each) answered by a PoseEstimate in "
                   f"{', '.join(f'{t * 1e3:.0f}' for t in times)} ms")  # fmt: skip
        bad = []
        for s in self.poses.since(0):
            m, why = kit.decode_sample(s, pose_pb2.PoseEstimate)
            if m is None:
                bad.append(why)
                continue
            try:
                msg_to_pose_estimate(m)
            except MessageError as exc:
                bad.append(str(exc))
        self.check("schema", bool(got) and not bad, f"{len(self.poses)} PoseEstimate decode and validate"
                   if not bad else f"{len(bad)} rejected: {bad[0]}")  # fmt: skip
        problems, errors = [], []
        for i, m in enumerate(got):
            p = o.pairs[i]
            if m.header.frame_id != "world" or not m.header.source:
                problems.append(
                    f"pose {i}: frame_id {m.header.frame_id!r} (world) / source {m.header.source!r}"
                )
            if m.frame_index != p.index:
                problems.append(
                    f"pose {i}: frame_index {m.frame_index}, the evidence's is {p.index}"
                )
            if i and m.header.seq <= got[i - 1].header.seq:
                problems.append(f"header.seq went {got[i - 1].header.seq} -> {m.header.seq}")
            try:
                est = msg_to_pose_estimate(m)
            except MessageError:
                continue
            if not np.allclose(est.prior, p.T_world_rig, atol=1e-6):
                problems.append(f"pose {i}: prior is not the evidence's t_world_rig (the odometry)")
            cov = np.asarray(m.covariance, np.float64)
            if cov.size and (cov.size != 36 or (np.diag(cov.reshape(6, 6)) < 0).any()):
                problems.append(
                    f"pose {i}: covariance has {cov.size} values, not none or a 6 x 6 with a non-negative diagonal"
                )
            T, truth = est.estimate, p.T_world_rig_truth
            errors.append((float(np.linalg.norm(T[:3, 3] - truth[:3, 3])),
                           abs(math.degrees((_yaw(T) - _yaw(truth) + math.pi) % (2 * math.pi) - math.pi))))  # fmt: skip
        self.check("header and order", bool(got) and not problems, problems[0] if problems else
                   "stamps carried, frame_id world, frame_index kept, prior = odometry, covariance none or 6 x 6")  # fmt: skip
        if errors:
            dp, dy = max(e[0] for e in errors), max(e[1] for e in errors)
            odo = max(float(np.linalg.norm(p.T_world_rig[:3, 3] - p.T_world_rig_truth[:3, 3]))
                      for p in o.pairs[: len(got)])  # fmt: skip
            self.report.figures.update(max_position_error_m=dp, max_yaw_error_deg=dy,
                                       odometry_position_error_m=odo)  # fmt: skip
            self.check(
                "units and frames", dp <= MAX_POSITION_ERROR_M and dy <= MAX_YAW_ERROR_DEG,
                f"estimates within {dp * 100:.1f} cm and {dy:.2f} deg of the truth (odometry "
                f"{odo * 100:.1f} cm; at most {MAX_POSITION_ERROR_M * 100:.0f} cm, "
                f"{MAX_YAW_ERROR_DEG:g} deg: T_world_rig in metres)",
            )  # fmt: skip
        self._check_relocalize()

    def _check_relocalize(self) -> None:
        o = self.office
        last = o.pairs[self.frames - 1]
        req = pose_pb2.RelocalizeRequest(
            header=codec.header(last.stamp_ns), window_m=0.5, window_deg=10
        )
        req.prior.CopyFrom(codec.matrix_to_transform(last.T_world_rig))
        kind, rep = kit.call_raw(
            self.session, self.procedure("relocalize"), req, pose_pb2.PoseEstimate, timeout=30
        )
        if kind != "ok":
            self.check(
                "relocalize", False, f"{self.procedure('relocalize')} answered {kind}: {rep}"
            )
        else:
            try:
                est = msg_to_pose_estimate(rep)
                dp = float(np.linalg.norm(est.estimate[:3, 3] - last.T_world_rig_truth[:3, 3]))
                self.check("relocalize", dp <= 2 * MAX_POSITION_ERROR_M and rep.header.frame_id == "world",
                           f"answer {dp * 100:.1f} cm from the truth, frame_id {rep.header.frame_id!r}")  # fmt: skip
            except MessageError as exc:
                self.check("relocalize", False, f"the reply does not validate: {exc}")
        bad = pose_pb2.RelocalizeRequest(window_m=0.5, window_deg=10)
        bad.prior.CopyFrom(codec.matrix_to_transform(last.T_world_rig))
        bad.prior.rotation.w = float("nan")
        kind, err = kit.call_raw(
            self.session, self.procedure("relocalize"), bad, pose_pb2.PoseEstimate
        )
        code = getattr(err, "code", "")
        self.check("bad request answered", kind == "err" and code == "bad_request",
                   f"a prior with a NaN rotation: error reply {code}: {getattr(err, 'message', err)}"[:140]
                   if kind == "err" else f"a prior with a NaN rotation answered {kind}")  # fmt: skip

    def bad_key(self):
        return self.key("stereo", "evidence"), evidence_pb2.StereoEvidence

    def malformed(self):
        m = inputs.evidence_message(self.office, 0, self.evidence[0], seq=0)
        m.weight.data = m.weight.data[:-4]
        m.header.stamp_ns += 7
        return "a StereoEvidence whose weight array is one value short", m

    def good_again(self):
        start = len(self.poses)
        stamp = self._send(self.frames - 1, stamp_offset=99)
        m = self._pose_for(stamp, start, self.step_s)
        return m is not None, ("good evidence after the bad ones still gets its PoseEstimate" if m is not None
                               else f"no PoseEstimate within {self.step_s:g} s for good evidence after the bad ones")  # fmt: skip

    def close(self) -> None:
        for x in ("poses", "pub", "snap_pub"):
            if hasattr(self, x):
                getattr(self, x).close()
