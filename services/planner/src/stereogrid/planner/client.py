"""Asking a running planner from anywhere on the bus: `stereogrid plan` and `stereogrid check-path`,
and the navigator, use these.

    plan_request(start, goal)            PlanRequest (start/goal: (x, y, yaw), metres, radians)
    ask_plan(session, robot, request)    Plan, via sg/@v1/{robot}/planner/@rpc/plan
    latest_pose(session, robot, wait_s)  where the robot is: localize's newest estimate, else the
                                         newest evidence's odometry (T_world_rig), else None
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from stereogrid.geometry import yaw_of
from stereogrid.geometry.path2d import Line, Path
from stereogrid.messages import codec
from stereogrid.messages.codec import MessageError
from stereogrid.messages.evidence import msg_to_evidence
from stereogrid.messages.path import msg_to_pose2, path_to_msg, pose2_to_msg
from stereogrid.messages.pose import msg_to_pose_estimate
from stereogrid.runtime import bus, keys
from stereogrid.v1 import evidence_pb2, planner_pb2, pose_pb2


def parse_pose(text: str, *, name: str = "pose", yaw_default: float | None = 0.0):
    """'X,Y' or 'X,Y,YAW' (metres, radians) as (x, y, yaw); yaw None when absent and no default.
    ValueError says what is wrong."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) not in (2, 3):
        raise ValueError(f"{name} {text!r}: expected X,Y or X,Y,YAW")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"{name} {text!r}: X, Y and YAW must be numbers") from None
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{name} {text!r}: holds NaN or infinity")
    yaw = vals[2] if len(vals) == 3 else yaw_default
    return (vals[0], vals[1], yaw)


def facing(start, goal):
    """goal with its yaw, when None, set to the heading from start to goal."""
    if goal[2] is not None:
        return goal
    return (goal[0], goal[1], math.atan2(goal[1] - start[1], goal[0] - start[0]))


def parse_path(text: str) -> Path:
    """'X,Y[,YAW];X,Y[,YAW];...': straight lines through the points; a point's missing yaw faces
    the next point (the last keeps the one before). ValueError says what is wrong."""
    items = [t for t in str(text).split(";") if t.strip()]
    if len(items) < 2:
        raise ValueError(f"path {text!r}: needs at least two points X,Y;X,Y")
    pts = [parse_pose(t, name=f"path point {n}", yaw_default=None) for n, t in enumerate(items)]
    out = []
    for n, p in enumerate(pts):
        if p[2] is None:
            q = pts[n + 1] if n + 1 < len(pts) else None
            yaw = math.atan2(q[1] - p[1], q[0] - p[0]) if q else out[-1][2]
            p = (p[0], p[1], yaw)
        out.append(p)
    path = Path(out[0], [Line(p) for p in out[1:]])
    path.validate()
    return path


def pose2_of(T: np.ndarray) -> tuple[float, float, float]:
    return (float(T[0, 3]), float(T[1, 3]), float(yaw_of(T)))


def plan_request(start, goal, *, stamp_ns: int = 0, threshold: float = 0.0,
                 timeout_s: float = 0.0) -> planner_pb2.PlanRequest:  # fmt: skip
    """A PlanRequest (fields left at 0 take the planner's defaults)."""
    return planner_pb2.PlanRequest(
        header=codec.header(stamp_ns or time.time_ns(), 0, "world", "plan_client"),
        start=pose2_to_msg(start), goal=pose2_to_msg(goal), threshold=threshold,
        timeout_s=timeout_s,
    )  # fmt: skip


def path_query(path: Path, *, threshold: float = 0.0) -> planner_pb2.PathQuery:
    return planner_pb2.PathQuery(
        header=codec.header(time.time_ns(), 0, "world", "plan_client"),
        path=path_to_msg(path), threshold=threshold,
    )  # fmt: skip


def _call(session, key: str, request, reply_cls, timeout: float):
    """bus.call, asked again while the answer is an immediate "no reply": a session just opened
    may not yet have the route to the procedure (the query then finds no queryable at once)."""
    deadline = time.monotonic() + timeout
    while True:
        t0 = time.monotonic()
        try:
            return bus.call(session, key, request, reply_cls, timeout=max(deadline - t0, 0.1))
        except bus.RpcError as exc:
            quick = time.monotonic() - t0 < 0.5
            if exc.code != "timeout":
                raise
            if not quick or time.monotonic() + 0.2 > deadline:
                # the whole wait, not the last try's remainder
                raise bus.RpcError("timeout", f"no reply from {key} within {timeout:g} s") from None
        time.sleep(0.2)


def ask_plan(session, robot: str, request: planner_pb2.PlanRequest,
             timeout: float = 30.0) -> planner_pb2.Plan:  # fmt: skip
    """The planner's answer; bus.RpcError (code, message) when it refuses or nobody answers."""
    return _call(session, keys.procedure(robot, "planner", "plan"), request, planner_pb2.Plan,
                 timeout)  # fmt: skip


def ask_check(session, robot: str, query: planner_pb2.PathQuery,
              timeout: float = 30.0) -> planner_pb2.PathCheck:  # fmt: skip
    return _call(session, keys.procedure(robot, "planner", "check_path"), query,
                 planner_pb2.PathCheck, timeout)  # fmt: skip


def latest_pose(session, robot: str, wait_s: float = 3.0):
    """(T_world_rig, "localize" | "odometry") of the first PoseEstimate (its estimate) or, when
    none comes within wait_s, of the newest StereoEvidence's odometry seen meanwhile; None when
    neither came. Poses are not latched: this waits for the next one."""
    got: dict[str, np.ndarray] = {}
    event = threading.Event()

    def on_pose(item):
        try:
            got["localize"] = msg_to_pose_estimate(item.message).estimate
            event.set()
        except MessageError:
            pass

    def on_evidence(item):
        try:
            T = msg_to_evidence(item.message).T_world_rig
        except MessageError:
            return
        if T is not None:
            got["odometry"] = T

    subs = [
        bus.Subscriber(session, keys.topic(robot, "localize", "pose"), pose_pb2.PoseEstimate,
                       callback=on_pose),
        bus.Subscriber(session, keys.topic(robot, "stereo", "evidence"),
                       evidence_pb2.StereoEvidence, callback=on_evidence),
    ]  # fmt: skip
    try:
        event.wait(wait_s)
    finally:
        for s in subs:
            s.close()
    for kind in ("localize", "odometry"):
        if kind in got:
            return got[kind], kind
    return None


def plan_to_dict(reply: planner_pb2.Plan, start, goal, ms: float, start_from: str) -> dict:
    poses = [list(msg_to_pose2(p)) for p in reply.poses]
    return {
        "found": bool(reply.found),
        "start": list(start),
        "start_from": start_from,
        "goal": list(goal),
        "length_m": float(reply.length_m),
        # the largest collision probability of the robot's swept volume along the path
        "max_collision_probability": float(reply.max_probability),
        "expanded": int(reply.expanded),
        "reason": reply.reason,
        "poses": poses,
        "ms": ms,
    }


def format_plan(d: dict) -> str:
    s, g = d["start"], d["goal"]
    head = (f"plan from ({s[0]:.2f}, {s[1]:.2f}, {math.degrees(s[2]):.0f} deg) [{d['start_from']}]"
            f" to ({g[0]:.2f}, {g[1]:.2f}, {math.degrees(g[2]):.0f} deg)")  # fmt: skip
    if not d["found"]:
        return f"{head}: NOT FOUND ({d['reason'] or 'no reason given'}); {d['expanded']} states " \
               f"expanded, {d['ms']:.0f} ms"  # fmt: skip
    lines = [
        f"{head}: found, {d['length_m']:.2f} m, {len(d['poses'])} poses",
        f"  swept-volume risk: max collision probability {d['max_collision_probability']:.3g}",
        f"  {d['expanded']} states expanded, {d['ms']:.0f} ms",
    ]
    lines += [f"  {x:7.3f} {y:7.3f} {math.degrees(a):7.1f} deg" for x, y, a in d["poses"]]
    return "\n".join(lines)


def check_to_dict(reply: planner_pb2.PathCheck, ms: float) -> dict:
    return {
        "collision_free": bool(reply.collision_free),
        "max_collision_probability": float(reply.max_probability),
        "first_conflict_index": int(reply.first_conflict_index),
        "first_conflict_pose": (
            list(msg_to_pose2(reply.poses[reply.first_conflict_index]))
            if reply.first_conflict_index >= 0
            else None
        ),
        "poses": len(reply.poses),
        "ms": ms,
    }


def format_check(d: dict) -> str:
    verdict = "collision free" if d["collision_free"] else "IN CONFLICT"
    out = (f"path: {verdict}; max collision probability {d['max_collision_probability']:.3g} over "
           f"{d['poses']} poses, {d['ms']:.0f} ms")  # fmt: skip
    if d["first_conflict_pose"] is not None:
        x, y, _ = d["first_conflict_pose"]
        out += f"\n  first conflict at pose {d['first_conflict_index']}: ({x:.2f}, {y:.2f})"
    return out
