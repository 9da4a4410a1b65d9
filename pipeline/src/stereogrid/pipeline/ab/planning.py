"""A plan on each variant's final map: from the replayed route's first pose to its last, the
robot's body carved free along the route (the planner node's free_where_driven), with the graph's
planner settings. Scored against the log's truth grid: whether the path's swept volume meets a
truly occupied cell, and its clearance (the widest margin by which the robot's box can grow on
every side and still meet none, to 1 cm)."""

from __future__ import annotations

import numpy as np

from stereogrid.geometry import GridSpec, yaw_of
from stereogrid.planner import Checker, CollisionMap, RobotShape, plan
from stereogrid.planner.check import check_against_truth
from stereogrid.planner.config import PlannerConfig
from stereogrid.runtime.config import validated

from .log import ABError

CLEARANCE_MAX_M = 0.5
CLEARANCE_STEP_M = 0.01


def planner_settings(configs: dict[str, dict]) -> PlannerConfig:
    """The graph's planner service's settings (its defaults where the graph has none)."""
    try:
        return validated(PlannerConfig, dict(configs.get("planner") or {}), "--graph planner")
    except ValueError as exc:
        raise ABError(str(exc)) from None


def route_of(log, stamps: list[int]) -> np.ndarray:
    """(N, 3) x, y, yaw of the replayed pairs: their truth where the log has it, else odometry."""
    out = []
    for s in stamps:
        got = log.truth_poses.get(s)
        if got is not None:
            T = got[1] if got[1] is not None else got[0]
            out.append((float(T[0, 3]), float(T[1, 3]), float(yaw_of(T))))
    return np.array(out, dtype=np.float64).reshape(-1, 3)


def _shape(cfg: PlannerConfig, margin: float = 0.0) -> RobotShape:
    lx, ly, lz = cfg.robot_box
    return RobotShape.box(lx + 2 * margin, ly + 2 * margin, lz, clearance=cfg.robot_clearance)


def clearance(poses: np.ndarray, cfg: PlannerConfig, occupied: np.ndarray, spec: GridSpec) -> float:
    """The widest margin (m, to CLEARANCE_STEP_M; CLEARANCE_MAX_M at most) by which the robot's box
    grows on every side and its swept volume along poses meets no truly occupied cell; 0 when the
    robot itself meets one."""

    def meets(margin: float) -> bool:
        return check_against_truth(poses, _shape(cfg, margin), occupied, spec,
                                   ground_z=cfg.ground_z).meets_obstacle  # fmt: skip

    if meets(0.0):
        return 0.0
    lo, hi = 0.0, CLEARANCE_MAX_M
    if not meets(hi):
        return hi
    while hi - lo > CLEARANCE_STEP_M:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if meets(mid) else (mid, hi)
    return round(lo, 3)


def plan_figures(evidence, scale: float, spec: GridSpec, route: np.ndarray, cfg: PlannerConfig,
                 truth=None) -> dict:  # fmt: skip
    """The plan from route[0] to route[-1] on this map, and (with truth) its verdict."""
    if evidence is None or len(route) < 2:
        return {"found": False, "reason": "no map" if evidence is None else "a route of one pose"}
    cm = CollisionMap.from_evidence(evidence, spec, scale, unknown_prior=cfg.unknown_prior,
                                    ground_z=cfg.ground_z)  # fmt: skip
    checker = Checker(cm, _shape(cfg).templates(spec.cell_size, cfg.n_headings, cfg.levels))
    checker = checker.driven(route)
    start, goal = tuple(route[0]), tuple(route[-1])
    r = plan(checker, start, goal, cfg.plan)
    row = {
        "start": [round(v, 3) for v in start],
        "goal": [round(v, 3) for v in goal],
        "found": bool(r.found),
        "length_m": round(float(r.length_m), 3) if r.found else None,
        "max_probability": float(r.max_probability),
        "reason": r.reason,
    }
    if r.found and truth is not None:
        poses = np.asarray(r.poses, dtype=np.float64)
        check = check_against_truth(poses, _shape(cfg), truth.occupied, spec, ground_z=cfg.ground_z)
        row["meets_obstacle"] = bool(check.meets_obstacle)
        row["clearance_m"] = clearance(poses, cfg, truth.occupied, spec)
    return row
