"""The localize node: StereoEvidence (with its odometry pose) and a map in, PoseEstimate out.

    in   keys.topic(robot, "stereo", "evidence")   StereoEvidence (t_world_rig = odometry)
         keys.topic(robot, "grid", "snapshot")     GridSnapshot (whole map or regions), unless
                                                   a map file is given
    out  keys.topic(robot, "localize", "pose")     PoseEstimate per frame
    rpc  keys.procedure(robot, "localize", "relocalize")   RelocalizeRequest -> PoseEstimate

A snapshot whose spec or evidence scale differs from the map's, an empty map, or evidence that does
not decode is rejected with its reason and counted; the node keeps running. A pair whose evidence
comes in parts is localized once all its parts are in (a pair missing parts is skipped, and
counted in the metric pairs_incomplete). The relocalize procedure
searches around the request's prior (its window, or the defaults) or, without a prior, the whole
map at every heading, from the newest local grid; the continuous track restarts from its answer.
"""

from __future__ import annotations

import collections
import logging
import math
import threading
import time

import numpy as np

from stereogrid.geometry import GridSpec
from stereogrid.grid import EVIDENCE_SCALE, EvidenceGrid, SensorModel, SensorModelConfig
from stereogrid.localize import viz
from stereogrid.localize.config import LocalizeNodeConfig
from stereogrid.localize.continuous import ContinuousLocalizer, Estimate
from stereogrid.localize.local import FrameEvidence
from stereogrid.localize.pyramid import MapPyramid
from stereogrid.localize.search import global_localize, register, score_surfaces
from stereogrid.messages import codec
from stereogrid.messages.codec import MessageError
from stereogrid.messages.evidence import (
    EvidenceJoiner,
    StereoEvidence,
    check_pair_order,
    msg_to_evidence,
)
from stereogrid.messages.grid import msg_to_snapshot
from stereogrid.messages.pose import pose_estimate_to_msg
from stereogrid.runtime import bus, keys, recording
from stereogrid.runtime.bus import BadRequest, RpcError
from stereogrid.runtime.node import Node, NodeConfig
from stereogrid.v1 import evidence_pb2, grid_pb2, pose_pb2

log = logging.getLogger("stereogrid.localize")

# A pair whose camera centres are further off the sensor model's baseline than this fraction is
# refused (the grid's default tolerance).
BASELINE_TOLERANCE = 0.2


def model_from_evidence(
    ev: StereoEvidence, constants: SensorModelConfig | None = None
) -> SensorModel:
    """The stereo sensor model implied by a StereoEvidence: baseline from the camera origins,
    focal length from the depth at disparity + 1 px (depth_bounds[:, 0] = f b / (d + 1)); the
    other constants from `constants` (default: the grid's defaults)."""
    b = float(np.linalg.norm(ev.right_origin - ev.left_origin))
    if not (b > 0 and math.isfinite(b)):
        raise MessageError("evidence: left and right camera origins coincide (no baseline)")
    if ev.depth_bounds is None:
        raise MessageError("evidence: no depth_bounds, so no focal length to read the model from")
    d = ev.disparities.astype(np.float64)
    near = ev.depth_bounds[:, 0].astype(np.float64)
    ok = (d > 0) & (near > 0) & np.isfinite(near)
    if not ok.any():
        raise MessageError("evidence: no hypothesis with a positive disparity and depth bound")
    fb = float(np.median(near[ok] * (d[ok] + 1.0)))
    return (constants or SensorModelConfig()).for_rig(fb / b, b)


def estimate_message(est: Estimate, *, seq: int, source: str, map_id: str) -> pose_pb2.PoseEstimate:
    # prior = the frame's odometry (the contract's "where odometry put it"), so that the message's
    # correction, estimate · prior⁻¹, is T_world_odom: what moves odometry-placed evidence onto
    # the map. The filter's prediction would give only this frame's innovation.
    return pose_estimate_to_msg(
        est.odometry, est.pose, header=codec.header(est.stamp_ns, seq, "world", source),
        score=est.score, covariance=est.covariance, converged=est.converged, map_id=map_id,
        frame_index=est.frame_index,
    )  # fmt: skip


class LocalizeNode(Node):
    service = "localize"

    def __init__(self, config: NodeConfig, settings: LocalizeNodeConfig | None = None):
        settings = settings or LocalizeNodeConfig()
        super().__init__(config, settings)
        self.settings = settings
        settings.localize.validate()
        self._lock = threading.Lock()
        self.pyramid: MapPyramid | None = None
        self.localizer: ContinuousLocalizer | None = None
        self.model: SensorModel | None = None
        self._pending_snapshots: list[grid_pb2.GridSnapshot] = []
        self._evidence: bus.Subscriber | None = None
        self._joiner = EvidenceJoiner()
        self._held: list[evidence_pb2.StereoEvidence] = []  # pairs before the first map
        # pairs waiting for the map that holds the pair before them (wait_for_own_map), each
        # with the deadline set when it came to the head of the line
        self._waiting: collections.deque[list] = collections.deque()
        self._map_stamp_ns = 0  # the newest applied snapshot's stamp: the last pair it folds
        self._last_pair_stamp_ns = 0  # the last pair localized
        self._map_waits_timed_out = 0
        self._map_stalled = False  # a wait ran out and no snapshot came since
        self._pairs_incomplete = 0
        self._snapshots: bus.Subscriber | None = None
        self._pose: bus.Publisher | None = None
        self._rpc: bus.Procedure | None = None
        self._seq = 0
        self.frames_done = 0
        self.trails: dict[str, list[np.ndarray]] = {"odometry": [], "corrected": []}
        # distance driven (odometry) since the first evidence seen, for bootstrap_from_odometry
        self._driven_m = 0.0
        self._last_odometry: np.ndarray | None = None
        self.last_estimate: Estimate | None = None

    # keys
    @property
    def evidence_key(self) -> str:
        s = self.settings
        return keys.topic(self.robot, s.evidence_service, s.evidence_output)

    @property
    def snapshot_key(self) -> str:
        s = self.settings
        return keys.topic(self.robot, s.grid_service, s.snapshot_output)

    @property
    def pose_key(self) -> str:
        return self.topic("pose")

    # ------------------------------------------------------------ lifecycle
    def warm_up(self) -> None:
        from stereogrid.localize import warm_up

        warm_up()
        if self.settings.map_file:
            grid = EvidenceGrid.load(self.settings.map_file)
            self.set_map(grid.spec, grid.data, map_id=self.settings.map_file)

    def start(self) -> None:
        self._pose = bus.Publisher(self.session, self.pose_key, pose_pb2.PoseEstimate)
        self._evidence = bus.Subscriber(
            self.session, self.evidence_key, evidence_pb2.StereoEvidence,
            counters=self.counters, queue_size=self.settings.queue_size, wake=self.wake,
            recover=self.settings.recover_evidence,
        )  # fmt: skip
        if not self.settings.map_file:
            self._snapshots = bus.Subscriber(
                self.session, self.snapshot_key, grid_pb2.GridSnapshot, counters=self.counters,
                callback=self._on_snapshot,
            )  # fmt: skip
        self._rpc = bus.Procedure(
            self.session, self.procedure("relocalize"), pose_pb2.RelocalizeRequest,
            pose_pb2.PoseEstimate, self._relocalize, counters=self.counters,
        )  # fmt: skip

    def stop(self) -> None:
        for h in (self._rpc, self._snapshots, self._evidence, self._pose):
            if h is not None:
                h.close()

    # ------------------------------------------------------------ the map
    @property
    def has_map(self) -> bool:
        """Whether there is a map to localize against (a subclass may hold it otherwise)."""
        return self.pyramid is not None

    def set_map(
        self,
        spec: GridSpec,
        evidence: np.ndarray,
        offset=(0, 0, 0),
        map_id: str = "",
        scale: float = EVIDENCE_SCALE,
    ) -> None:
        """Fold a map (or a region of it at offset in the map `spec`) in; raises ValueError for an
        empty or mismatched map."""
        with self._lock:
            if self.pyramid is None:
                if tuple(offset) != (0, 0, 0) or evidence.shape != spec.dims:
                    raise ValueError(
                        f"the first snapshot must hold the whole map ({spec.dims}), got a region "
                        f"{evidence.shape} at {tuple(offset)}"
                    )
                if not (evidence != 0).any():
                    raise ValueError("map is empty: every cell holds zero evidence")
                self.pyramid = MapPyramid(spec, evidence, map_id=map_id, scale=scale)
                self.localizer = None  # made at the next frame, with its prior's covariance
                viz.log_map(self.rec, self.pyramid)
                log.info("map %s: %s", map_id or "(unnamed)", spec.describe())
                return
            if spec != self.pyramid.spec:
                raise ValueError(
                    f"map mismatch: snapshot spec {spec.describe()} at origin {spec.origin} differs "
                    f"from the map's {self.pyramid.spec.describe()} at {self.pyramid.spec.origin}"
                )
            if scale != self.pyramid.scale:
                raise ValueError(
                    f"map mismatch: snapshot evidence scale {scale} differs from the map's "
                    f"{self.pyramid.scale} units per nat"
                )
            self.pyramid.update(evidence, offset)
            if map_id:
                self.pyramid.map_id = map_id

    def _on_snapshot(self, item) -> None:
        with self._lock:
            self._pending_snapshots.append(item.message)

    def _apply_snapshots(self) -> bool:
        with self._lock:
            pending, self._pending_snapshots = self._pending_snapshots, []
        for msg in pending:
            try:
                snap = msg_to_snapshot(msg)
                self.set_map(
                    snap.spec, snap.evidence, snap.offset, snap.map_id, snap.evidence_scale
                )
                self._map_stamp_ns = max(self._map_stamp_ns, msg.header.stamp_ns)
                self._map_stalled = False
            except (MessageError, ValueError) as exc:
                self.counters.reject(f"{self.snapshot_key}: {exc}")
        return bool(pending)

    # ------------------------------------------------------------ frames
    def step(self) -> bool:
        worked = self._apply_snapshots()
        if self._held and self.has_map:
            self._release_held()
        worked |= self._drain_waiting()
        item = self._evidence.get(timeout=0.0) if self._evidence is not None else None
        if item is None:
            return worked
        try:
            whole = self._joiner.add(item.message)  # a pair's evidence may come in parts
            if self._joiner.dropped:  # its parts fell out of the queue, or were lost
                self._pairs_incomplete += 1
                self.metrics["pairs_incomplete"] = float(self._pairs_incomplete)
                log.info("localize: %s", self._joiner.dropped)
            if whole is not None:
                if not self.has_map and self.settings.hold_before_map:
                    self._hold(whole)
                else:
                    self._localize_in_turn(whole)
        except MessageError as exc:
            self.counters.reject(f"{self.evidence_key}: {exc}")
        return True

    def _hold(self, msg: evidence_pb2.StereoEvidence) -> None:
        """A pair before the first map: kept (the oldest refused past hold_before_map)."""
        msg_to_evidence(msg)  # refused now if malformed, not when the map comes
        self._held.append(msg)
        if len(self._held) > self.settings.hold_before_map:
            old = self._held.pop(0)
            self.counters.reject(
                f"{self.evidence_key}: frame {old.frame_index}: no map yet after "
                f"{self.settings.hold_before_map} pairs held"
            )
        self.metrics["pairs_held_for_map"] = float(len(self._held))

    def _release_held(self) -> None:
        """The pairs held for the first map, in order, now that it is here."""
        held, self._held = self._held, []
        for msg in held:
            try:
                self._localize_in_turn(msg)
            except MessageError as exc:
                self.counters.reject(f"{self.evidence_key}: {exc}")
        self.metrics["pairs_held_for_map"] = 0.0

    def _localize_in_turn(self, msg: evidence_pb2.StereoEvidence) -> None:
        """Localize a whole pair now, or (wait_for_own_map) once the map holds the one before."""
        if not self.settings.wait_for_own_map or self.settings.map_file:
            self.handle_evidence(msg)
            return
        msg_to_evidence(msg)  # refused now if malformed, not after its wait
        self._waiting.append([msg, None])
        self._drain_waiting()

    def _drain_waiting(self) -> bool:
        """Localize the waiting pairs whose map has come (or whose wait ran out), in order."""
        worked = False
        while self._waiting:
            head = self._waiting[0]
            # after a wait ran out, none until a snapshot comes again (a stopped grid must not
            # hold every later pair map_wait_s)
            behind = self._map_stamp_ns < self._last_pair_stamp_ns and not self._map_stalled
            if behind:
                now = time.monotonic()
                if head[1] is None:
                    head[1] = now + self.settings.map_wait_s
                if now < head[1]:
                    break
                self._map_waits_timed_out += 1
                self._map_stalled = True
                self.metrics["map_waits_timed_out"] = float(self._map_waits_timed_out)
                log.info("localize: frame %d against a map without the pair before it (no "
                         "snapshot of it in %.1f s)", head[0].frame_index,
                         self.settings.map_wait_s)  # fmt: skip
            self._waiting.popleft()
            worked = True
            try:
                self.handle_evidence(head[0])
            except MessageError as exc:
                self.counters.reject(f"{self.evidence_key}: {exc}")
        self.metrics["pairs_waiting_for_map"] = float(len(self._waiting))
        return worked

    def handle_evidence(self, msg: evidence_pb2.StereoEvidence) -> Estimate | None:
        ev = msg_to_evidence(msg)
        if ev.T_world_rig is None:
            raise MessageError("evidence has no t_world_rig (odometry pose)")
        # the track must not step twice on one pair, nor back in time
        check_pair_order(self._last_pair_key, ev.stamp_ns, ev.frame_index, "localized")
        frame = FrameEvidence(
            ev.endpoints, ev.left_origin, ev.right_origin, ev.weights, ev.disparities,
            ev.T_world_rig, ev.stamp_ns, ev.frame_index,
        )  # fmt: skip
        with self._lock:
            if self.model is not None:
                # the sensor model came from the first pair: a pair from cameras set apart
                # otherwise would be registered with the wrong geometry
                b = float(np.linalg.norm(ev.right_origin - ev.left_origin))
                want = self.model.baseline_m
                if not abs(b - want) <= BASELINE_TOLERANCE * want:
                    raise MessageError(
                        f"camera centres are {b:.4f} m apart; the sensor model's baseline (from "
                        f"the first pair) is {want:.4f} m"
                    )
            if self._last_odometry is not None:
                self._driven_m += float(
                    np.linalg.norm(ev.T_world_rig[:3, 3] - self._last_odometry[:3, 3])
                )
            self._last_odometry = ev.T_world_rig
            if self.model is None and len(frame):
                self.model = model_from_evidence(ev, self.settings.model)
            if self.pyramid is None:
                raise MessageError("no map yet: waiting for a grid snapshot (or a map file)")
            if self.localizer is None:
                self.localizer = ContinuousLocalizer(
                    self.pyramid, self.model, self.settings.localize,
                    initial_covariance=self._bootstrap_covariance(),
                )  # fmt: skip
            est = self.localizer.step(frame)
            map_id = self.pyramid.map_id
            self._last_pair_key = (ev.stamp_ns, ev.frame_index)
        self._pose.put(estimate_message(est, seq=self._seq, source=self.source, map_id=map_id))
        self._last_pair_stamp_ns = max(self._last_pair_stamp_ns, ev.stamp_ns)
        self._seq += 1
        self.frames_done += 1
        self.counters.add(processed=1)
        self.counters.latency(est.ms)
        self.metrics["score"] = est.score
        self.metrics["converged"] = float(est.converged)
        self.last_estimate = est
        self._log(est)
        return est

    _last_pair_key: tuple[int, int] | None = None

    def _bootstrap_covariance(self) -> np.ndarray | None:
        """The first prior's (x, y, yaw) covariance on a live map: the odometry error model over
        the distance driven since the first evidence (None: unknown)."""
        if self.settings.map_file or not self.settings.bootstrap_from_odometry:
            return None
        c = self.settings.localize
        st = max(c.odom_sigma_frac * self._driven_m, c.odom_floor_m)
        sy = math.radians(max(c.odom_sigma_deg_per_m * self._driven_m, c.odom_floor_deg))
        return np.diag([st * st, st * st, sy * sy])

    def _log(self, est: Estimate) -> None:
        if self.rec is None:
            return
        self.trails["odometry"].append(est.odometry)
        self.trails["corrected"].append(est.pose)
        recording.set_time(self.rec, est.stamp_ns, est.frame_index)
        cloud = None
        if self.localizer.builder.last_grid is not None:
            from stereogrid.localize.cloud import cloud_from_grid

            g = self.localizer.builder.last_grid
            cloud = cloud_from_grid(g.spec, g.data, free_weight=0.0)
        viz.log_estimate(self.rec, est, self.pyramid, cloud, trails=self.trails)
        every = self.settings.surfaces_every
        if every and cloud is not None and cloud.n_occupied and (self.frames_done - 1) % every == 0:
            viz.log_surfaces(self.rec, score_surfaces(self.pyramid, cloud, est.pose, window_m=0.5))

    # ------------------------------------------------------------ relocalize
    def _relocalize(self, req: pose_pb2.RelocalizeRequest) -> pose_pb2.PoseEstimate:
        with self._lock:
            if self.pyramid is None:
                raise RpcError("no_map", "no map yet: the localize node has had no grid snapshot")
            if self.localizer is None or not self.localizer.builder.frames:
                raise RpcError("no_evidence", "no stereo evidence yet: nothing to match to the map")
            _, cloud = self.localizer.builder.build()
            if cloud.n_occupied == 0:
                raise RpcError("no_evidence", "the newest local grid has no occupied cells")
            frame = self.localizer.builder.frames[-1]
            s = self.settings
            if req.HasField("prior"):
                try:
                    prior = codec.transform_to_matrix(req.prior, name="prior")
                except MessageError as exc:
                    raise BadRequest(str(exc)) from None
                wm = req.window_m or s.relocalize_window_m
                wd = req.window_deg or s.relocalize_window_deg
                if not (
                    math.isfinite(wm) and 0 < wm <= 1e3 and math.isfinite(wd) and 0 < wd <= 180
                ):
                    raise BadRequest(
                        f"window {wm} m / {wd} deg must be positive and finite (<= 180 deg)"
                    )
                reg = register(self.pyramid, cloud, prior, window_m=wm, window_deg=wd)
            else:
                reg = global_localize(self.pyramid, cloud, hint=frame.T_world_rig)
            odo = self.localizer.last_odometry
            odo = frame.T_world_rig if odo is None else odo
            # the older buffered frames sat on the old track: only the newest stays, at the answer
            self.localizer.reset(reg.pose)
            self.localizer.builder.add(frame.moved(reg.pose @ np.linalg.inv(frame.T_world_rig)))
            self.localizer.last_estimate = reg.pose
            self.localizer.last_odometry = odo
            est = Estimate(
                frame_index=frame.frame_index, stamp_ns=frame.stamp_ns, prior=reg.prior,
                pose=reg.pose, odometry=odo, score=reg.score,
                covariance=reg.covariance, converged=reg.converged, registration=reg,
                local_points=len(cloud), ms=0.0,
            )  # fmt: skip
            map_id = self.pyramid.map_id
        return estimate_message(est, seq=self._seq, source=self.source, map_id=map_id)
