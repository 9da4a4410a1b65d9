"""The stereo node: StereoFrame + latched StereoCalibration in, StereoEvidence out.

Frames are taken newest first: when the node falls behind, the older queued frames are dropped and
counted (`in_order` takes every queued frame in turn instead, for runs that map every pair). A
frame that arrives before any calibration (or with a calibration id the node does not hold) is
rejected with a status that says so. The vertical-alignment check runs on the first frame,
every `alignment.every_n_frames` frames and on demand (procedure `check_alignment`); when its
estimate differs from the calibration's, the correction is applied and reported as the NodeStatus
metric `vertical_shift_px`.

A pair's evidence goes out in `evidence_parts` messages (StereoEvidence.part of .parts): the
features are matched a run at a time and each run is published as soon as it is triangulated, so
the grid throws the first while the rest are matched. The parts together are the whole pair's
evidence, in the same order.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

import numpy as np

from stereogrid.geometry import StereoRig
from stereogrid.messages import codec
from stereogrid.messages.calibration import msg_to_calibration
from stereogrid.messages.codec import MessageError
from stereogrid.messages.evidence import FAR_CAP_M, evidence_to_msg
from stereogrid.messages.frame import msg_to_stereo_frame
from stereogrid.runtime import bus, keys, recording
from stereogrid.runtime.node import Node, NodeConfig
from stereogrid.stereo import warm_up as compile_kernels
from stereogrid.stereo.align import Alignment, check_vertical_alignment
from stereogrid.stereo.config import StereoNodeConfig
from stereogrid.stereo.correlate import RIGHT, MatchResult, match_pair_parts
from stereogrid.stereo.rectify import Rectifier
from stereogrid.stereo.triangulate import Evidence3D, triangulate
from stereogrid.v1 import calibration_pb2, evidence_pb2, status_pb2, stereo_frame_pb2

log = logging.getLogger("stereogrid.stereo")

# ---------------------------------------------------------------- calibration


@dataclass
class Calibration:
    """The calibration the node works under: the rig (its rectified geometry places and
    triangulates the evidence) and the rig's rectifier."""

    calibration_id: str
    rig_id: str
    geometry: StereoRig
    rectifier: Rectifier
    vertical_shift_px: float

    @staticmethod
    def of(rig: StereoRig) -> Calibration:
        """ValueError for a rig without a focal length or a baseline (nothing to triangulate)."""
        rig.check_metric("the stereo node")
        return Calibration(
            rig.calibration_id, rig.rig_id, rig, Rectifier.from_rig(rig), rig.vertical_shift_px
        )


# ---------------------------------------------------------------- the node


class StereoNode(Node):
    service = "stereo"

    def __init__(self, config: NodeConfig, stereo: StereoNodeConfig | None = None):
        stereo = stereo or StereoNodeConfig()
        super().__init__(config, stereo)
        self.settings = stereo
        stereo.stereo.validate()
        parts = stereo.evidence_parts
        if isinstance(parts, bool) or not isinstance(parts, int) or parts < 1:
            raise ValueError(f"stereo.evidence_parts must be a positive integer, got {parts!r}")
        if not 0.0 < stereo.evidence_taper <= 1.0:
            raise ValueError(
                f"stereo.evidence_taper must lie in (0, 1], got {stereo.evidence_taper!r}"
            )
        self._lock = threading.Lock()
        self._next_refetch = 0.0  # monotonic time of the next calibration refetch
        self.calibration: Calibration | None = None
        self.vertical_correction_px = 0.0  # applied on top of the calibration's shift
        self.last_alignment: Alignment | None = None
        self._frames: bus.Subscriber | None = None
        self._calib_sub: bus.Subscriber | None = None
        self._evidence: bus.Publisher | None = None
        self._align_rpc: bus.Procedure | None = None
        self._frames_done = 0
        self._align_requested = threading.Event()
        self._last_pair: tuple[np.ndarray, np.ndarray] | None = None

    # keys
    @property
    def frames_key(self) -> str:
        s = self.settings
        return keys.topic(self.robot, s.camera_service, s.frames_output)

    @property
    def calibration_key(self) -> str:
        s = self.settings
        return keys.topic(
            self.robot, s.calibration_service or s.camera_service, s.calibration_output
        )

    @property
    def evidence_key(self) -> str:
        return self.topic("evidence")

    # hooks
    def warm_up(self) -> None:
        compile_kernels()

    def start(self) -> None:
        self._evidence = bus.Publisher(
            self.session,
            self.evidence_key,
            evidence_pb2.StereoEvidence,
            block_when_congested=True,
            backlog=self.settings.evidence_backlog,
        )
        self._calib_sub = bus.Subscriber(
            self.session,
            self.calibration_key,
            calibration_pb2.StereoCalibration,
            counters=self.counters,
            callback=lambda item: self.set_calibration(item.message),
        )
        latest = bus.fetch_latest(
            self.session,
            self.calibration_key,
            calibration_pb2.StereoCalibration,
            timeout=self.settings.calibration_fetch_s,
        )
        for msg in latest.values():
            self.set_calibration(msg)
        self._frames = bus.Subscriber(
            self.session,
            self.frames_key,
            stereo_frame_pb2.StereoFrame,
            counters=self.counters,
            queue_size=max(1, self.settings.queue_size),
            policy="drop_oldest",
            wake=self.wake,
            recover=self.settings.recover_frames,
        )
        self._align_rpc = bus.Procedure(
            self.session,
            self.procedure("check_alignment"),
            status_pb2.Empty,
            status_pb2.NodeStatus,
            self._on_check_alignment,
            counters=self.counters,
        )

    def stop(self) -> None:
        for thing in (self._align_rpc, self._frames, self._calib_sub, self._evidence):
            if thing is not None:
                thing.close()

    def _refetch_calibration(self) -> bool:
        """Ask for the latched calibration again (at most once a second): the camera's one put of
        it can reach us before our subscription's route is up, and then never comes again."""
        now = time.monotonic()
        if self.session is None or now < self._next_refetch:
            return False
        self._next_refetch = now + 1.0
        latest = bus.fetch_latest(
            self.session, self.calibration_key, calibration_pb2.StereoCalibration, timeout=0.2
        )
        return any(self.set_calibration(msg) for msg in latest.values())

    def set_calibration(self, msg: calibration_pb2.StereoCalibration) -> bool:
        try:
            calib = Calibration.of(msg_to_calibration(msg))
        except ValueError as exc:  # MessageError, or a rig the node cannot triangulate with
            self.counters.reject(f"{self.calibration_key}: {exc}")
            return False
        with self._lock:
            changed = self.calibration is None or (
                self.calibration.calibration_id != calib.calibration_id
            )
            self.calibration = calib
            if changed:
                self.vertical_correction_px = 0.0
        self.metrics["vertical_shift_px"] = calib.vertical_shift_px
        log.info("calibration %r for rig %r", calib.calibration_id, calib.rig_id)
        return True

    def step(self) -> bool:
        if self._frames is None:
            return False
        item = self._frames.get(timeout=0.05)
        if item is None:
            return False
        # newest first: whatever queued up behind this one is newer; keep only the newest
        skipped = 0
        while not self.settings.in_order:
            newer = self._frames.get(timeout=0)
            if newer is None:
                break
            item = newer
            skipped += 1
        if skipped:
            self.counters.add(dropped=skipped)
        self.process(item.message, item.recv_ns, item.publish_ns)
        return True

    # the work
    def _admit(self, msg: stereo_frame_pb2.StereoFrame):
        """(calibration, decoded frame, where) for a frame this node can take, else None with the
        rejection counted: no calibration yet, another calibration's frame, an undecodable one,
        or images that are not the calibration's rectified size."""
        where = f"{self.frames_key} frame {msg.frame_index}"
        with self._lock:
            calib = self.calibration
        if calib is None and self._refetch_calibration():
            with self._lock:
                calib = self.calibration
        if calib is None:
            self.counters.reject(
                f"{where}: no calibration yet (waiting for {self.calibration_key}); frame rejected"
            )
            return None
        if (
            msg.calibration_id
            and calib.calibration_id
            and msg.calibration_id != calib.calibration_id
        ):
            self.counters.reject(
                f"{where}: taken with calibration {msg.calibration_id!r}, but the node holds "
                f"{calib.calibration_id!r}; frame rejected"
            )
            return None
        try:
            frame = msg_to_stereo_frame(msg)
        except MessageError as exc:
            self.counters.reject(f"{where}: {exc}")
            return None
        g = calib.geometry
        h, w = frame["left"].shape[:2]
        if calib.rectifier.is_identity and (w, h) != (g.width, g.height):
            self.counters.reject(
                f"{where}: images are {w} x {h}, the calibration's rectified size is "
                f"{g.width} x {g.height}; frame rejected"
            )
            return None
        return calib, frame, where

    def process(
        self,
        msg: stereo_frame_pb2.StereoFrame,
        recv_ns: int | None = None,
        published_ns: int | None = None,
    ) -> bool:
        """One frame (published_ns: when the camera published it, carried on in the evidence)."""
        recv_ns = recv_ns or time.monotonic_ns()
        admitted = self._admit(msg)
        if admitted is None:
            return False
        calib, frame, where = admitted
        with self._lock:
            correction = self.vertical_correction_px
        g = calib.geometry
        T_world_rig = frame["T_world_rig"] if frame["T_world_rig"] is not None else np.eye(4)
        cfg = self.settings.stereo
        t0 = time.perf_counter()
        rectifier = calib.rectifier.with_shift(calib.rectifier.vertical_shift_px + correction)
        try:
            left, right = rectifier.rectify(frame["left"], frame["right"])
        except ValueError as exc:
            self.counters.reject(f"{where}: {exc}")
            return False
        t_rect = time.perf_counter()
        every = cfg.alignment.every_n_frames
        if self._frames_done == 0 or (every > 0 and self._frames_done % every == 0):
            self._align_requested.set()
        if self._align_requested.is_set():
            self._align_requested.clear()
            left, right = self._run_alignment(left, right, g, calib, frame["right"], rectifier)
        parts = self.settings.evidence_parts
        pieces, evs = [], []
        match_s = 0.0
        offset = 0
        t_part = time.perf_counter()
        runs = match_pair_parts(
            left, right, g, cfg, parts=parts, taper=self.settings.evidence_taper,
            return_curves=self.rec is not None, check_images=False,  # the rectifier's own pair
        )  # fmt: skip
        for q, piece in enumerate(runs):
            t_matched = time.perf_counter()
            match_s += t_matched - t_part
            ev_q = triangulate(piece, g, T_world_rig)
            ev_q.feature_id = ev_q.feature_id.astype(np.uint32) + np.uint32(offset)
            self._evidence.put(
                evidence_to_msg(
                    ev_q.left_origin,
                    ev_q.right_origin,
                    ev_q.endpoints,
                    ev_q.weight,
                    ev_q.disparity,
                    header=codec.header(frame["stamp_ns"], self._frames_done, "world", self.source),
                    feature_px=ev_q.feature_px,
                    feature_id=ev_q.feature_id,
                    depth_bounds=np.minimum(ev_q.depth_bounds, FAR_CAP_M),
                    T_world_rig=T_world_rig,
                    rig_id=frame["rig_id"] or calib.rig_id,
                    frame_index=frame["frame_index"],
                    part=q,
                    parts=parts,
                    frame_published_ns=published_ns or 0,
                    compact_rig=g if self.settings.compact_evidence else None,
                )
            )
            offset += piece.n_features
            pieces.append(piece)
            evs.append(ev_q)
            t_part = time.perf_counter()
        result = pieces[0] if parts == 1 else MatchResult.concat(pieces)
        ev = evs[0] if parts == 1 else Evidence3D.concat(evs)
        t_end = time.perf_counter()
        self._frames_done += 1
        self._last_pair = (left, right)
        self.counters.add(processed=1)
        self.counters.latency((time.monotonic_ns() - recv_ns) / 1e6)
        self.metrics.update(
            {
                "features": result.n_features,
                "matched_features": result.n_matched,
                "hypotheses": len(ev),
                "rectify_ms": (t_rect - t0) * 1e3,
                "match_ms": match_s * 1e3,
                "stereo_ms": (t_end - t0) * 1e3,
                "rejected_by_means": result.stats["rejected_fraction"],
            }
        )
        if self.rec is not None:
            self._log(frame, left, right, result, ev, g, T_world_rig)
        return True

    def _run_alignment(self, left, right, g, calib, raw_right, rectifier):
        try:
            al = check_vertical_alignment(left, right, g, self.settings.stereo)
        except ValueError as exc:
            self.counters.error(f"vertical alignment check failed: {exc}")
            return left, right
        self.last_alignment = al
        tol = self.settings.stereo.alignment.tolerance_px
        self.metrics["vertical_residual_px"] = al.offset_px if al.ok else float("nan")
        self.metrics["alignment_matches"] = al.used
        if al.differs_from(0.0, tol):
            with self._lock:
                self.vertical_correction_px += al.offset_px
                total = calib.vertical_shift_px + self.vertical_correction_px
            log.info(
                "vertical alignment: residual %.2f rows; right image now shifted %.2f rows "
                "(calibration says %.2f)",
                al.offset_px,
                total,
                calib.vertical_shift_px,
            )
            right = rectifier.with_shift(total).rectify_right(raw_right)
        self.metrics["vertical_shift_px"] = calib.vertical_shift_px + self.vertical_correction_px
        if self.rec is not None:
            rec = self.rec
            import rerun as rr

            rec.log("stats/stereo/vertical_offsets", rr.BarChart(al.histogram.astype(np.float64)))
            recording.log_stat(
                rec, "stereo", "vertical_shift_px", self.metrics["vertical_shift_px"]
            )
        return left, right

    def _on_check_alignment(self, _request: status_pb2.Empty) -> status_pb2.NodeStatus:
        pair = self._last_pair
        with self._lock:
            calib = self.calibration
        if pair is None or calib is None:
            raise bus.RpcError("not_ready", "no frame has been processed yet")
        al = check_vertical_alignment(pair[0], pair[1], calib.geometry, self.settings.stereo)
        self.last_alignment = al
        self._align_requested.set()  # the next frame applies it
        status = self.status_message()
        status.metrics["vertical_residual_px"] = al.offset_px if al.ok else float("nan")
        status.metrics["alignment_matches"] = float(al.used)
        return status

    # rerun
    def _log(self, frame, left, right, result: MatchResult, ev: Evidence3D, g, T_world_rig):
        import rerun as rr

        rec = self.rec
        recording.set_time(rec, frame["stamp_ns"], frame["frame_index"])
        recording.log_pose(rec, "world/rig", T_world_rig)
        recording.log_pose(rec, "world/rig/left", g.T_rig_left)
        recording.log_pose(rec, "world/rig/right", g.T_rig_right)
        for side, img in (("left", left), ("right", right)):
            rec.log(
                f"world/rig/{side}",
                rr.Pinhole(
                    focal_length=[g.fx, g.fy],
                    principal_point=[g.cx, g.cy],
                    resolution=[g.width, g.height],
                ),
            )
            rec.log(f"world/rig/{side}/image", rr.Image(_to_u8(img)))
        for side, src in (("left", 0), ("right", RIGHT)):
            sel = result.feat_source == src
            if not sel.any():
                rec.log(f"world/rig/{side}/features", rr.Clear(recursive=False))
                continue
            strong = result.feat_strong[sel]
            colours = np.where(strong[:, None], [[255, 40, 40]], [[255, 220, 0]]).astype(np.uint8)
            rec.log(
                f"world/rig/{side}/features",
                rr.Points2D(
                    result.feat_px[sel] + 0.5,
                    colors=colours,
                    radii=np.where(strong, 2.5, 1.2),
                ),
            )
        if len(ev):
            rec.log(
                "world/evidence",
                rr.Points3D(ev.endpoints, colors=_weight_colours(ev.weight), radii=0.01),
            )
        self._log_curves(rec, result)
        for name in ("features", "matched_features", "hypotheses", "match_ms", "stereo_ms"):
            recording.log_stat(rec, "stereo", name, self.metrics[name])

    def _log_curves(self, rec, result: MatchResult):
        import rerun as rr

        n = self.settings.rerun_curves
        if n <= 0 or result.curves is None or result.n_features == 0:
            return
        counts = np.bincount(result.feature_id.astype(np.int64), minlength=result.n_features)
        # the most ambiguous features (most hypotheses), then the strongest
        order = np.lexsort((-result.feat_strength, -counts))[:n]
        disparities = np.arange(result.d_range[0], result.d_range[1] + 1, dtype=np.float64)
        for slot, f in enumerate(order):
            curve = result.curves[f].astype(np.float64)
            ok = np.isfinite(curve)
            base = f"stats/stereo/curve_{slot}"
            strips = _runs(disparities, -curve, ok)
            rec.log(f"{base}/match", rr.LineStrips2D(strips, colors=[[200, 200, 200]]))
            rows = result.feature_id == f
            d, w = result.disparity[rows], result.weight[rows]
            m = result.measure[rows]
            labels = [f"d={di:.1f} p={wi:.2f}" for di, wi in zip(d, w, strict=True)]
            rec.log(
                f"{base}/peaks",
                rr.Points2D(np.stack([d, -m], axis=1), labels=labels, colors=_weight_colours(w)),
            )
            prob = np.zeros(disparities.size)
            idx = np.clip(np.round(d - result.d_range[0]).astype(np.int64), 0, prob.size - 1)
            prob[idx] = w
            rec.log(f"{base}/probability", rr.BarChart(prob))


def _to_u8(img: np.ndarray) -> np.ndarray:
    return np.clip(np.nan_to_num(img, nan=0.0), 0, 255).astype(np.uint8)


def _weight_colours(w: np.ndarray) -> np.ndarray:
    """Weight 0 -> dark blue, 1 -> yellow (a short viridis-like ramp)."""
    stops = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]])
    t = np.clip(np.asarray(w, np.float64), 0, 1) * (len(stops) - 1)
    i = np.minimum(t.astype(np.int64), len(stops) - 2)
    f = (t - i)[:, None]
    return (stops[i] * (1 - f) + stops[i + 1] * f).astype(np.uint8)


def _runs(x: np.ndarray, y: np.ndarray, ok: np.ndarray) -> list[np.ndarray]:
    """Contiguous valid stretches of a curve as line strips (gaps: pre-rejected positions)."""
    strips = []
    start = None
    for i, good in enumerate(np.append(ok, False)):
        if good and start is None:
            start = i
        elif not good and start is not None:
            strips.append(np.stack([x[start:i], y[start:i]], axis=1))
            start = None
    return strips
