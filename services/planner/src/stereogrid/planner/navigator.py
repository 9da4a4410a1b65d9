"""navigator node: follows the robot's pose and, every N frames, asks the planner for a path to its
current goal, publishing each answer.

    in   sg/@v1/{robot}/localize/pose         PoseEstimate (its estimate: where the robot is)
         sg/@v1/{robot}/stereo/evidence       StereoEvidence (its t_world_rig: the odometry)
    rpc  sg/@v1/{planner_robot}/planner/@rpc/plan   PlanRequest -> Plan
    out  sg/@v1/{robot}/navigator/plan        Plan, with `request` (start, goal, the frame's stamp)
         sg/@v1/{robot}/navigator/status      NodeStatus (metrics plans_asked, plans_found,
                                              plans_failed, goals_reached, ...)

A frame is a new stamp from localize or, while localize is silent (pose_source "auto"), from the
evidence: its odometry moved by localize's last correction (T_world_odom). A planner that refuses
(no map yet, a start outside the grid) is answered as a Plan with found false and the reason; the
node keeps going. Bad messages are rejected, counted and logged.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque

import numpy as np

from stereogrid.messages import codec
from stereogrid.messages.codec import MessageError
from stereogrid.messages.evidence import msg_to_evidence
from stereogrid.messages.pose import msg_to_pose_estimate
from stereogrid.planner import client
from stereogrid.planner.config import NavigatorConfig
from stereogrid.runtime import bus, keys
from stereogrid.runtime.node import Node, NodeConfig
from stereogrid.v1 import evidence_pb2, planner_pb2, pose_pb2

log = logging.getLogger("stereogrid.navigator")


class NavigatorNode(Node):
    service = "navigator"

    def __init__(self, config: NodeConfig, settings: NavigatorConfig | None = None):
        settings = settings or NavigatorConfig()
        settings.validate()
        super().__init__(config, settings)
        self.settings = settings
        self._lock = threading.Lock()
        self._events: deque = deque(maxlen=256)
        self._pose_sub = self._evidence_sub = self._pub = None
        self._correction: np.ndarray | None = None  # localize's last T_world_odom
        self._last_localize_s = -math.inf
        self._counted: deque = deque(maxlen=64)  # stamps already counted as frames
        self.frames = 0
        self.goal_index = 0
        self.pose: np.ndarray | None = None  # T_world_rig the navigator believes
        self.published: list[planner_pb2.Plan] = []  # the last few answers, newest last
        self.metrics.update(
            plans_asked=0.0, plans_found=0.0, plans_failed=0.0, goals_reached=0.0,
            plans_from_localize=0.0, plans_from_odometry=0.0,
        )  # fmt: skip

    @property
    def plan_key(self) -> str:
        return self.topic("plan")

    def start(self) -> None:
        self._pub = bus.Publisher(self.session, self.plan_key, planner_pb2.Plan)
        if self.settings.pose_source != "odometry":
            self._pose_sub = bus.Subscriber(
                self.session, keys.topic(self.robot, "localize", "pose"), pose_pb2.PoseEstimate,
                counters=self.counters, callback=self._on_pose, validate=msg_to_pose_estimate,
                wake=self.wake,
            )  # fmt: skip
        if self.settings.pose_source != "localize":
            self._evidence_sub = bus.Subscriber(
                self.session, keys.topic(self.robot, "stereo", "evidence"),
                evidence_pb2.StereoEvidence, counters=self.counters, callback=self._on_evidence,
                wake=self.wake,
            )  # fmt: skip

    def stop(self) -> None:
        for h in (self._pose_sub, self._evidence_sub, self._pub):
            if h is not None:
                h.close()

    # ------------------------------------------------------------ inputs (zenoh threads)
    def _on_pose(self, item) -> None:
        est = msg_to_pose_estimate(item.message)  # validated by the subscriber already
        with self._lock:
            self._events.append(("localize", est.stamp_ns, est.estimate, est.correction))

    def _on_evidence(self, item) -> None:
        msg = item.message
        if msg.part != 0:  # every part carries the pair's odometry: one is enough
            return
        try:
            T = msg_to_evidence(msg).T_world_rig
        except MessageError as exc:
            self.counters.reject(f"{item.key}: {exc}")
            return
        if T is None:
            self.counters.reject(f"{item.key}: evidence has no t_world_rig (odometry pose)")
            return
        with self._lock:
            self._events.append(("odometry", int(msg.header.stamp_ns), T, None))

    # ------------------------------------------------------------ frames
    def step(self) -> bool:
        with self._lock:
            events = list(self._events)
            self._events.clear()
        for kind, stamp, T, correction in events:
            if kind == "localize":
                self._correction = correction
                self._last_localize_s = time.monotonic()
                self._frame(stamp, T, "localize")
            elif (
                self.settings.pose_source == "odometry"
                or time.monotonic() - self._last_localize_s > self.settings.localize_silent_s
            ):
                moved = T if self._correction is None else self._correction @ T
                self._frame(stamp, moved, "odometry")  # fmt: skip
        return bool(events)

    def _frame(self, stamp_ns: int, T: np.ndarray, source: str) -> None:
        if stamp_ns in self._counted:
            return
        self._counted.append(stamp_ns)
        self.pose = T
        self.frames += 1
        self.metrics["frames"] = float(self.frames)
        goal = self._current_goal(T)
        if goal is None or (self.frames - 1) % self.settings.every_frames:
            return
        self.ask(stamp_ns, client.pose2_of(T), goal, source)

    def _current_goal(self, T: np.ndarray):
        """The goal to plan to from T, moving on past those within advance_within_m; None when
        there is none left."""
        goals = self.settings.goals
        for _ in range(len(goals)):  # at most one lap, so a robot at every goal ends the loop
            if self.goal_index >= len(goals):
                if not self.settings.loop_goals:
                    return None
                self.goal_index = 0
            g = tuple(float(v) for v in goals[self.goal_index])
            if math.hypot(g[0] - T[0, 3], g[1] - T[1, 3]) > self.settings.advance_within_m:
                return g
            self.goal_index += 1
            self.metrics["goals_reached"] += 1.0
            log.info("navigator: goal %s reached", g)
        return None

    def ask(self, stamp_ns: int, start, goal, source: str) -> planner_pb2.Plan:
        """Ask the planner for start -> goal and publish its answer (or its refusal)."""
        s = self.settings
        req = client.plan_request(start, goal, stamp_ns=stamp_ns, threshold=s.threshold,
                                  timeout_s=s.plan_timeout_s)  # fmt: skip
        req.header.source = self.source
        self.metrics["plans_asked"] += 1.0
        self.metrics[f"plans_from_{source}"] += 1.0
        t0 = time.perf_counter()
        try:
            reply = client.ask_plan(self.session, s.planner_robot or self.robot, req,
                                    s.rpc_timeout_s)  # fmt: skip
        except bus.RpcError as exc:
            reply = planner_pb2.Plan(found=False, reason=f"{exc.code}: {exc}")
        ms = (time.perf_counter() - t0) * 1e3
        reply.header.CopyFrom(codec.header(stamp_ns, int(self.metrics["plans_asked"]), "world",
                                           self.source))  # fmt: skip
        reply.request.CopyFrom(req)
        self.metrics["plans_found" if reply.found else "plans_failed"] += 1.0
        self.metrics["plan_ms"] = ms
        self.counters.add(processed=1)
        self.counters.latency(ms)
        if not reply.found:
            log.info("navigator: no plan to %s: %s", goal, reply.reason)
        self._pub.put(reply)
        self.published = [*self.published[-31:], reply]
        return reply
