"""Plans on each variant's final map: the replayed route driven again leg by leg (from each pair's
pose to the next), the robot's body carved free along the route (the planner node's
free_where_driven), with the graph's planner settings. Scored against the log's truth grid: whether
a planned path's swept volume meets a truly occupied cell, and the plans' clearance (the widest
margin by which the robot's box can grow on every side with no path meeting one, to 1 cm)."""

from __future__ import annotations

import itertools

import numpy as np

from stereogrid.geometry import GridSpec, yaw_of
from stereogrid.planner import Checker, CollisionMap, Path, RobotShape, plan
from stereogrid.planner.check import truth_map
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


class TruthPaths:
    """Paths (each (N, 3) poses) against a truth occupancy grid, for robots grown by a margin."""

    def __init__(self, paths: list[np.ndarray], cfg: PlannerConfig, occupied, spec: GridSpec):
        self.cmap = truth_map(occupied, spec, ground_z=cfg.ground_z)
        self.paths, self.cfg = paths, cfg

    def meets(self, margin: float = 0.0) -> list[bool]:
        """Per path: does the robot grown by margin meet a truly occupied cell."""
        t = _shape(self.cfg, margin).templates(self.cmap.spec.cell_size, self.cfg.n_headings,
                                               self.cfg.levels)  # fmt: skip
        ch = Checker(self.cmap, t)
        out = []
        for poses in self.paths:
            if len(poses) == 1:
                out.append(not ch.check_poses(poses, 0.5, exact=True).collision_free)
            else:
                out.append(not ch.check_path(Path.through(poses), 0.5, exact=True).collision_free)
        return out

    def clearance(self) -> float:
        """The widest margin (m, to CLEARANCE_STEP_M; CLEARANCE_MAX_M at most) with no path
        meeting a truly occupied cell; 0 when the robot itself meets one."""
        if not self.paths or any(self.meets(0.0)):
            return 0.0
        lo, hi = 0.0, CLEARANCE_MAX_M
        if not any(self.meets(hi)):
            return hi
        while hi - lo > CLEARANCE_STEP_M:
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if any(self.meets(mid)) else (mid, hi)
        return round(lo, 3)


def plan_figures(evidence, scale: float, spec: GridSpec, route: np.ndarray, cfg: PlannerConfig,
                 truth=None) -> dict:  # fmt: skip
    """The route's legs planned on this map, and (with truth) their verdict."""
    if evidence is None or len(route) < 2:
        return {"legs": 0, "found": 0, "reason": "no map" if evidence is None else "one pose"}
    cm = CollisionMap.from_evidence(evidence, spec, scale, unknown_prior=cfg.unknown_prior,
                                    ground_z=cfg.ground_z)  # fmt: skip
    checker = Checker(cm, _shape(cfg).templates(spec.cell_size, cfg.n_headings, cfg.levels))
    checker = checker.driven(route)
    found, lengths, reasons = [], [], {}
    for a, b in itertools.pairwise(route):
        r = plan(checker, tuple(a), tuple(b), cfg.plan)
        if r.found:
            found.append(np.asarray(r.poses, dtype=np.float64))
            lengths.append(float(r.length_m))
        else:
            reasons[r.reason] = reasons.get(r.reason, 0) + 1
    row = {
        "legs": len(route) - 1,
        "found": len(found),
        "length_m": round(sum(lengths), 3) if found else None,
        "driven_m": round(float(np.linalg.norm(np.diff(route[:, :2], axis=0), axis=1).sum()), 3),
        "why_not": reasons,
    }
    if found and truth is not None:
        paths = TruthPaths(found, cfg, truth.occupied, spec)
        row["meeting_obstacles"] = int(sum(paths.meets(0.0)))
        row["clearance_m"] = paths.clearance()
    return row
