"""The planner contract's kit (proto/contracts/planner.md): a map with a wall and a passage on
grid/snapshot, then the check_path and plan procedures, whose answers the kit knows."""

from __future__ import annotations

import time
from typing import ClassVar

import numpy as np

from stereogrid.geometry import GridSpec
from stereogrid.geometry.path2d import Line, Path
from stereogrid.messages import codec
from stereogrid.messages.grid import snapshot_to_msg
from stereogrid.messages.path import path_to_msg
from stereogrid.runtime import bus
from stereogrid.v1 import geometry_pb2, grid_pb2, planner_pb2

from . import kit
from .base import Contract
from .stereo import STEREOGRID

SPEC = GridSpec((0.0, 0.0, 0.0), 0.05, (60, 44, 24))  # 3 x 2.2 x 1.2 m
SCALE = 256.0
WALL_X = (1.5, 1.6)  # a full-height wall across the room ...
PASSAGE_Y = (1.4, 2.2)  # ... but for a passage 0.8 m wide at its far end
START, GOAL = (0.5, 0.6, 0.0), (2.5, 0.6, 0.0)


def wall_map() -> np.ndarray:
    ev = np.full(SPEC.dims, -8 * int(SCALE), np.int16)
    ev[:, :, 0] = 8 * int(SCALE)  # the floor layer
    i0, i1 = (round(x / SPEC.cell_size) for x in WALL_X)
    j0 = round(PASSAGE_Y[0] / SPEC.cell_size)
    ev[i0:i1, :j0, 1:] = 8 * int(SCALE)
    return ev


def robot() -> planner_pb2.RobotModel:
    m = planner_pb2.RobotModel(robot_id="conform_box")
    m.boxes.add(min_corner=geometry_pb2.Vector3(x=-0.15, y=-0.15, z=0.05),
                max_corner=geometry_pb2.Vector3(x=0.15, y=0.15, z=0.45), probability=1.0)  # fmt: skip
    return m


def _query(end_x: float, threshold: float = 0.5) -> planner_pb2.PathQuery:
    path = Path(START, [Line((end_x, START[1], 0.0))])
    return planner_pb2.PathQuery(header=codec.header(1_000), path=path_to_msg(path), robot=robot(),
                                 threshold=threshold, unknown_prior=0.5)  # fmt: skip


class PlannerContract(Contract):
    service = "planner"
    implementations: ClassVar[dict[str, list[str]]] = {
        "ours": [*STEREOGRID, "planner", "--rerun", "off"]
    }

    def prepare(self) -> None:
        self.map_msg = snapshot_to_msg(SPEC, wall_map(), evidence_scale=SCALE,
                                       header=codec.header(5_000, 0, "world", "grid/conform"),
                                       updates=1, map_id="wall")  # fmt: skip
        self.snap_pub = bus.Publisher(
            self.session, self.key("grid", "snapshot"), grid_pb2.GridSnapshot
        )
        ok = self.snap_pub.wait_for_subscribers(timeout=30, settle=0.3)
        self.check("subscribes", ok, f"a subscriber on {self.snap_pub.key}" if ok else
                   f"nobody subscribed to {self.snap_pub.key} within 30 s")  # fmt: skip
        self.snap_pub.put(self.map_msg)

    def _ask(self, name, request, reply_cls, timeout=30.0):
        return kit.call_raw(self.session, self.procedure(name), request, reply_cls, timeout=timeout)

    def drive(self) -> None:
        # the map reaches the service's queue and is installed: a check then answers, not no_map
        deadline = time.monotonic() + self.startup_s
        while True:
            kind, rep = self._ask("check_path", _query(1.0), planner_pb2.PathCheck)
            if kind != "err" or getattr(rep, "code", "") != "no_map" or time.monotonic() > deadline:
                break
            time.sleep(0.2)
        free_ok = (
            kind == "ok"
            and rep.collision_free
            and rep.first_conflict_index == -1
            and len(rep.poses) >= 2
        )
        self.check("check_path: free", free_ok,
                   f"{len(rep.poses)} poses, max P {rep.max_probability:.3g}, collision free" if free_ok else
                   f"a path in the open (x 0.5 -> 1.0 m) answered {kind}: {rep}"[:160])  # fmt: skip
        if kind == "ok":
            self._header("check_path", rep)
        kind, rep = self._ask("check_path", _query(2.5), planner_pb2.PathCheck)
        hit = None
        if (
            kind == "ok"
            and not rep.collision_free
            and 0 <= rep.first_conflict_index < len(rep.poses)
        ):
            hit = rep.poses[rep.first_conflict_index].x
        near = hit is not None and WALL_X[0] - 0.45 <= hit <= WALL_X[1]
        self.check("check_path: wall", near,
                   f"conflict first at x {hit:.2f} m, the wall at {WALL_X[0]} m (P {rep.max_probability:.3g})"
                   if near else f"a path through the wall answered {kind}: "
                   f"{f'first conflict at x {hit:.2f} m' if hit is not None else rep}"[:160])  # fmt: skip
        req = planner_pb2.PlanRequest(
            header=codec.header(2_000), start=geometry_pb2.Pose2(x=START[0], y=START[1], yaw=START[2]),
            goal=geometry_pb2.Pose2(x=GOAL[0], y=GOAL[1], yaw=GOAL[2]), robot=robot(),
            threshold=0.5, unknown_prior=0.5, timeout_s=20.0,
        )  # fmt: skip
        self.plan_request = req
        kind, rep = self._ask("plan", req, planner_pb2.Plan)
        if kind != "ok" or not rep.found:
            self.check("plan", False, f"start {START} -> goal {GOAL} answered {kind}: "
                       f"{getattr(rep, 'reason', rep)}"[:160])  # fmt: skip
            return
        xy = np.array([[p.x, p.y] for p in rep.poses])
        poly = float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()) if len(xy) > 1 else 0.0
        ends = (np.hypot(*(xy[0] - START[:2])) < 0.1) and (np.hypot(*(xy[-1] - GOAL[:2])) < 0.15)
        through = xy[:, 1].max() >= PASSAGE_Y[0]
        length_ok = rep.length_m >= 2.0 and abs(rep.length_m - poly) <= 0.15 * poly + 0.05
        self.report.figures.update(plan_length_m=rep.length_m)
        problems = [w for ok, w in (
            (ends, f"the poses run {np.round(xy[0], 2)} -> {np.round(xy[-1], 2)}, not start -> goal"),
            (through, f"the path never reaches the passage (y >= {PASSAGE_Y[0]} m)"),
            (length_ok, f"length_m {rep.length_m:.2f} m against the poses' {poly:.2f} m"),
            (rep.max_probability < 0.5, f"max_probability {rep.max_probability:.3g} over the threshold"),
        ) if not ok]  # fmt: skip
        self.check("plan", not problems, problems[0] if problems else
                   f"{len(xy)} poses through the passage, {rep.length_m:.2f} m (poses {poly:.2f} m), "
                   f"{rep.expanded} expanded")  # fmt: skip
        self._header("plan", rep)
        bad = _query(1.0, threshold=float("nan"))
        kind, err = self._ask("check_path", bad, planner_pb2.PathCheck)
        code = getattr(err, "code", "")
        self.check("bad request answered", kind == "err" and code == "bad_request",
                   f"a NaN threshold: error reply {code}: {getattr(err, 'message', err)}"[:140]
                   if kind == "err" else f"a NaN threshold answered {kind}")  # fmt: skip

    def _header(self, name: str, rep) -> None:
        ok = rep.header.frame_id == "world" and bool(rep.header.source)
        self.check(
            f"{name}: header", ok, f"frame_id {rep.header.frame_id!r}, source {rep.header.source!r}"
        )

    def bad_key(self):
        return self.key("grid", "snapshot"), grid_pb2.GridSnapshot

    def malformed(self):
        m = grid_pb2.GridSnapshot()
        m.CopyFrom(self.map_msg)
        m.evidence.shape[:] = [60, 44, 25]
        return "a GridSnapshot whose evidence is one layer short of its shape", m

    def good_again(self):
        self.snap_pub.put(self.map_msg)
        time.sleep(0.3)
        kind, rep = self._ask("plan", self.plan_request, planner_pb2.Plan)
        ok = kind == "ok" and rep.found
        return ok, ("after the bad snapshots it still plans on the good map" if ok
                    else f"after the bad snapshots a plan answered {kind}: {getattr(rep, 'reason', rep)}"[:160])  # fmt: skip

    def close(self) -> None:
        if hasattr(self, "snap_pub"):
            self.snap_pub.close()
