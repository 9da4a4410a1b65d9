"""planner node: serves `check_path` (PathQuery -> PathCheck) and `plan` (PlanRequest -> Plan) on
sg/@v1/{robot}/planner/@rpc/{check_path, plan} against the latest GridSnapshot on
sg/@v1/{grid_robot}/grid/snapshot (evidence: integer log-odds, log-odds = value / evidence_scale,
0 = unknown).

Request fields left at 0 take the node's defaults: threshold, unknown_prior, risk_weight, timeout_s
(pass a tiny positive value to ask for "none"); an empty RobotModel takes the configured robot.
PathCheck.probabilities are exact for poses at or above the threshold and conservative upper
bounds for poses the coarse-to-fine check certified below it. Error replies: `no_map` before the
first snapshot, `bad_request` for NaN or out-of-range values, invalid paths or robots, and poses
outside the grid.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import OrderedDict
from dataclasses import replace

import numpy as np

from stereogrid.geometry import GridSpec
from stereogrid.geometry.path2d import Line, Path
from stereogrid.messages import codec
from stereogrid.messages.codec import MessageError
from stereogrid.messages.grid import msg_to_snapshot
from stereogrid.messages.path import msg_to_path, pose2_to_msg
from stereogrid.planner import client, viz
from stereogrid.planner.astar import PlanOptions, plan
from stereogrid.planner.check import Checker
from stereogrid.planner.cmap import CollisionMap
from stereogrid.planner.config import PlannerConfig
from stereogrid.planner.robot import RobotShape, RobotTemplates
from stereogrid.runtime import bus, keys, recording
from stereogrid.runtime.node import Node, NodeConfig
from stereogrid.v1 import grid_pb2, planner_pb2, pose_pb2

log = logging.getLogger("stereogrid.planner")


# ---------------------------------------------------------------------- messages


def robot_from_msg(msg: planner_pb2.RobotModel) -> RobotShape | None:
    """The shape of a RobotModel; None when it holds no primitive."""
    boxes = []
    for n, b in enumerate(msg.boxes):
        lo = codec.msg_to_vector(b.min_corner, name=f"robot box {n} min_corner")
        hi = codec.msg_to_vector(b.max_corner, name=f"robot box {n} max_corner")
        boxes.append([*lo, *hi, b.probability if b.probability != 0 else 1.0])
    cyls = []
    for n, c in enumerate(msg.cylinders):
        base = codec.msg_to_vector(c.base_centre, name=f"robot cylinder {n} base_centre")
        cyls.append([*base, c.radius_m, c.height_m, c.probability if c.probability != 0 else 1.0])
    if not boxes and not cyls:
        return None
    return RobotShape(
        boxes=np.asarray(boxes, dtype=np.float64).reshape(-1, 7),
        cylinders=np.asarray(cyls, dtype=np.float64).reshape(-1, 6),
        name=msg.robot_id or "robot",
    )


def robot_to_msg(shape: RobotShape, robot_id: str = "") -> planner_pb2.RobotModel:
    msg = planner_pb2.RobotModel(robot_id=robot_id or shape.name)
    for b in shape.boxes:
        msg.boxes.add(min_corner=codec.vector_to_msg(b[:3]), max_corner=codec.vector_to_msg(b[3:6]),
                      probability=float(b[6]))  # fmt: skip
    for c in shape.cylinders:
        msg.cylinders.add(base_centre=codec.vector_to_msg(c[:3]), radius_m=float(c[3]),
                          height_m=float(c[4]), probability=float(c[5]))  # fmt: skip
    return msg


# ---------------------------------------------------------------------- the node


class _LRU(OrderedDict):
    def __init__(self, size: int):
        super().__init__()
        self.size = size

    def get_or(self, key, make):
        if key in self:
            self.move_to_end(key)
            return self[key]
        value = make()
        self[key] = value
        while len(self) > self.size:
            self.popitem(last=False)
        return value


class PlannerNode(Node):
    service = "planner"

    def __init__(self, config: NodeConfig, planner: PlannerConfig | None = None):
        super().__init__(config, planner or PlannerConfig())
        self.cfg: PlannerConfig = self.service_config
        self._lock = threading.RLock()
        self._pending: grid_pb2.GridSnapshot | None = None
        self._map_msg_stamp = 0
        self._map = None  # (spec, evidence, scale, map_id, version)
        self._version = 0
        self._last_described = ""  # the map extent last logged
        self._cmaps = _LRU(4)
        self._templates = _LRU(8)
        self._checkers = _LRU(8)
        self._sub = None
        self._pose_sub = None
        self._driven: dict[int, tuple[float, float, float]] = {}  # stamp -> (x, y, yaw)
        self._procs = []
        self.cfg.validate()
        self._default_robot = self._load_default_robot()
        self.metrics.update(maps=0, checks=0, plans=0)

    def _load_default_robot(self) -> RobotShape:
        if self.cfg.robot_file:
            return RobotShape.load(self.cfg.robot_file)
        lx, ly, lz = self.cfg.robot_box
        return RobotShape.box(lx, ly, lz, clearance=self.cfg.robot_clearance, name="default")

    # ------------------------------------------------------------ lifecycle
    def warm_up(self) -> None:
        """Compile every kernel on a small map before subscribing."""
        spec = GridSpec((0.0, 0.0, 0.0), 0.05, (24, 24, 12))
        p = np.full(spec.dims, 1e-6, dtype=np.float32)
        p[12, :, :] = 0.99
        cm = CollisionMap(p, spec, unknown_prior=0.5)
        ch = Checker(cm, RobotShape.box(0.2, 0.2, 0.3).templates(0.05, 8, 2))
        ch.check_path(Path((0.3, 0.3, 0.0), [Line((0.9, 0.3, 0.0))]), 0.5)
        ch.check_path(Path((0.3, 0.3, 0.0), [Line((0.9, 0.3, 0.0))]), 0.5, method="dense")
        plan(ch, (0.3, 0.3, 0.0), (0.3, 0.9, 0.0), PlanOptions(timeout_s=2.0))

    def start(self) -> None:
        grid_robot = self.cfg.grid_robot or self.robot
        key = keys.topic(grid_robot, "grid", "snapshot")
        self.snapshot_key = key
        self._sub = bus.Subscriber(self.session, key, grid_pb2.GridSnapshot,
                                   counters=self.counters, callback=self._on_snapshot)  # fmt: skip
        if self.cfg.free_where_driven:
            pose_key = self.cfg.pose_topic or keys.topic(self.robot, "localize", "pose")
            self._pose_sub = bus.Subscriber(self.session, pose_key, pose_pb2.PoseEstimate,
                                            counters=self.counters, callback=self._on_pose)  # fmt: skip
        self._procs = [
            bus.Procedure(self.session, self.procedure("check_path"), planner_pb2.PathQuery,
                          planner_pb2.PathCheck, self.handle_check_path, counters=self.counters),
            bus.Procedure(self.session, self.procedure("plan"), planner_pb2.PlanRequest,
                          planner_pb2.Plan, self.handle_plan, counters=self.counters),
        ]  # fmt: skip
        log.info("planner following %s", key)

    def stop(self) -> None:
        for p in self._procs:
            p.close()
        if self._sub is not None:
            self._sub.close()
        if self._pose_sub is not None:
            self._pose_sub.close()

    def step(self) -> bool:
        with self._lock:
            msg, self._pending = self._pending, None
        if msg is None:
            return False
        self._install(msg)
        return True

    def _on_pose(self, item: bus.Received) -> None:
        msg = item.message
        try:
            T = codec.transform_to_matrix(msg.estimate)
        except MessageError as exc:
            self.counters.reject(f"{item.key}: {exc}")
            return
        pose = client.pose2_of(T)
        if not all(math.isfinite(v) for v in pose):
            self.counters.reject(f"{item.key}: a pose estimate that is not finite")
            return
        with self._lock:
            self._driven[msg.header.stamp_ns] = pose
            while len(self._driven) > self.cfg.driven_poses_max:
                del self._driven[min(self._driven)]
            self.metrics["driven_poses"] = float(len(self._driven))

    def driven_poses(self) -> np.ndarray:
        """The poses the robot has been at, in time order ((N, 3) x, y, yaw)."""
        with self._lock:
            return np.array([self._driven[k] for k in sorted(self._driven)]).reshape(-1, 3)

    # ------------------------------------------------------------ maps
    def _on_snapshot(self, item: bus.Received) -> None:
        try:
            msg_to_snapshot(item.message)  # reject bad snapshots at once, with their reason
        except MessageError as exc:
            self.counters.reject(f"{item.key}: {exc}")
            return
        with self._lock:
            self._pending = item.message

    def _install(self, msg: grid_pb2.GridSnapshot) -> None:
        try:
            snap = msg_to_snapshot(msg)
        except MessageError as exc:
            self.counters.reject(f"snapshot: {exc}")
            return
        spec = snap.region_spec  # a region replaces the map by the block it holds
        with self._lock:
            self._version += 1
            self._map = (
                spec,
                np.array(snap.evidence),
                snap.evidence_scale,
                msg.map_id,
                self._version,
            )
            self._map_msg_stamp = msg.header.stamp_ns
            self._cmaps.clear()
            self._checkers.clear()
        self.cmap(self.cfg.unknown_prior)  # prepare the default map now, not at the first query
        self.counters.add(processed=1)
        self.metrics["maps"] += 1
        # said when the map's extent changes; each snapshot (four a second) is counted, not logged
        described = spec.describe()
        if described != self._last_described:
            log.info("map %s: %s", msg.map_id or self._version, described)
            self._last_described = described

    def install_snapshot(self, msg: grid_pb2.GridSnapshot) -> None:
        """Use a snapshot directly (without the bus)."""
        self._install(msg)

    def cmap(self, prior: float) -> CollisionMap:
        with self._lock:
            if self._map is None:
                raise bus.RpcError(
                    "no_map", f"no grid snapshot received yet on {self.snapshot_key}"
                )
            spec, ev, scale, _, version = self._map
            return self._cmaps.get_or(
                (version, prior),
                lambda: CollisionMap.from_evidence(
                    ev, spec, scale, unknown_prior=prior, ground_z=self.cfg.ground_z
                ),
            )

    def templates(self, shape: RobotShape, cell_size: float) -> RobotTemplates:
        key = (shape.key(), cell_size, self.cfg.n_headings, self.cfg.levels)
        with self._lock:
            return self._templates.get_or(
                key, lambda: shape.templates(cell_size, self.cfg.n_headings, self.cfg.levels)
            )

    def checker(self, robot_msg: planner_pb2.RobotModel, prior: float) -> Checker:
        try:
            shape = robot_from_msg(robot_msg) or self._default_robot
        except (ValueError, MessageError) as exc:
            raise bus.BadRequest(f"robot: {exc}") from None
        cm = self.cmap(prior)
        try:
            t = self.templates(shape, cm.spec.cell_size)
        except ValueError as exc:
            raise bus.BadRequest(f"robot: {exc}") from None
        with self._lock:
            key = (id(cm), id(t))
            driven = self.driven_poses() if self.cfg.free_where_driven else np.zeros((0, 3))
            key = (*key, len(driven), driven[-1].tobytes() if len(driven) else b"")
            base, got = self._checkers.get(key, (None, None))
            if got is None or base is not cm or got.t is not t:  # ids can be reused
                got = Checker(cm, t).driven(driven)
                self._checkers[key] = (cm, got)
                while len(self._checkers) > self._checkers.size:
                    self._checkers.popitem(last=False)
            return got

    # ------------------------------------------------------------ request fields
    @staticmethod
    def _field(name: str, value: float, default: float, lo: float, hi: float,
               lo_open: bool = False) -> float:  # fmt: skip
        v = float(value)
        if not math.isfinite(v):
            raise bus.BadRequest(f"{name} is {v}, not a finite number")
        if v == 0.0:
            return default
        if v < lo or v > hi or (lo_open and v <= lo):
            raise bus.BadRequest(f"{name} {v} is outside [{lo}, {hi}]")
        return v

    # ------------------------------------------------------------ procedures
    def handle_check_path(self, q: planner_pb2.PathQuery) -> planner_pb2.PathCheck:
        t0 = time.perf_counter()
        thr = self._field("threshold", q.threshold, self.cfg.plan.threshold, 0.0, 1.0, lo_open=True)
        prior = self._field("unknown_prior", q.unknown_prior, self.cfg.unknown_prior, 0.0, 1.0)
        if not q.HasField("path"):
            raise bus.BadRequest("the query holds no path")
        if len(q.path.segments) > self.cfg.max_path_segments:
            raise bus.BadRequest(
                f"the path has {len(q.path.segments)} segments, over the limit of "
                f"{self.cfg.max_path_segments}"
            )
        try:
            path = msg_to_path(q.path)
        except ValueError as exc:
            raise bus.BadRequest(f"invalid path: {exc}") from None
        ch = self.checker(q.robot, prior)
        try:
            poses, _seg = ch.sample(path)
            if len(poses) > self.cfg.max_path_poses:
                raise ValueError(
                    f"the path samples to {len(poses)} poses, over the limit of "
                    f"{self.cfg.max_path_poses}"
                )
            r = ch.check_path(path, thr, exact=True)
        except ValueError as exc:
            raise bus.BadRequest(str(exc)) from None
        reply = planner_pb2.PathCheck(
            header=codec.header(q.header.stamp_ns or self._map_msg_stamp, 0, "world", self.source),
            max_probability=r.max_probability, first_conflict_index=r.first_conflict,
            collision_free=r.collision_free,
        )  # fmt: skip
        reply.probabilities.extend(r.probabilities.tolist())
        reply.poses.extend(pose2_to_msg(p) for p in r.poses)
        ms = (time.perf_counter() - t0) * 1e3
        self.counters.latency(ms)
        self.metrics["checks"] += 1
        if self.rec is not None:
            recording.set_time(self.rec, reply.header.stamp_ns)
            viz.log_path_check(self.rec, ch, r.poses, r.probabilities, thr, r.first_conflict,
                               swept=self.cfg.log_swept_volume)  # fmt: skip
            recording.log_stat(self.rec, self.service, "check_ms", ms)
        return reply

    def handle_plan(self, q: planner_pb2.PlanRequest) -> planner_pb2.Plan:
        t0 = time.perf_counter()
        thr = self._field("threshold", q.threshold, self.cfg.plan.threshold, 0.0, 1.0, lo_open=True)
        prior = self._field("unknown_prior", q.unknown_prior, self.cfg.unknown_prior, 0.0, 1.0)
        risk = self._field("risk_weight", q.risk_weight, self.cfg.plan.risk_weight, 0.0, 1e6)
        timeout = self._field("timeout_s", q.timeout_s, self.cfg.plan.timeout_s, 0.0, 600.0, True)
        if not (q.HasField("start") and q.HasField("goal")):
            raise bus.BadRequest("a plan request needs a start and a goal")
        start = (q.start.x, q.start.y, q.start.yaw)
        goal = (q.goal.x, q.goal.y, q.goal.yaw)
        ch = self.checker(q.robot, prior)
        opt = replace(self.cfg.plan, threshold=thr, risk_weight=risk, timeout_s=timeout)
        try:
            r = plan(ch, start, goal, opt)
        except ValueError as exc:
            raise bus.BadRequest(str(exc)) from None
        reply = planner_pb2.Plan(
            header=codec.header(q.header.stamp_ns or self._map_msg_stamp, 0, "world", self.source),
            found=r.found, length_m=r.length_m, max_probability=r.max_probability,
            expanded=r.expanded, reason=r.reason,
        )  # fmt: skip
        if r.found:
            reply.poses.extend(pose2_to_msg(p) for p in r.poses)
        ms = (time.perf_counter() - t0) * 1e3
        self.counters.latency(ms)
        self.metrics["plans"] += 1
        if self.rec is not None:
            recording.set_time(self.rec, reply.header.stamp_ns)
            viz.log_explored(self.rec, r.explored, ch.cmap.ground_z + 0.01)
            if r.found:
                c = ch.check_path(r.path(), thr, exact=True)
                viz.log_path_check(self.rec, ch, c.poses, c.probabilities, thr, c.first_conflict,
                                   swept=self.cfg.log_swept_volume)  # fmt: skip
            recording.log_stat(self.rec, self.service, "plan_ms", ms)
            recording.log_stat(self.rec, self.service, "plan_expanded", r.expanded)
        return reply
