"""A* over (x, y, heading) with the 3D swept-volume check on every edge.

The lattice is anchored at the start position with `step` metres between states and 16 headings
(the directions (1, 0), (2, 1), (1, 1), (1, 2), ... so that a forward step lands on the lattice).
Motion primitives: one step forward, or a turn in place by one heading. Edge cost = length +
turn_cost * |turn| + risk_weight * (-log(1 - P_max of the edge)); edges with a pose at or above
the threshold are not taken. The heuristic is the straight-line distance (admissible: every edge
costs at least its length). A state within goal_tolerance of the goal ends the search if the
final connection (face the goal, drive straight to it, turn to its heading) is free.

Because the check is 3D, a plan can pass under a table the robot fits beneath and through gaps that
fit its shape, and is stopped by an overhang that a 2D map would miss.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from stereogrid.geometry.path2d import Path, path_length
from stereogrid.planner import _kernels as K
from stereogrid.planner.check import Checker, _slack, _t_log, validate_threshold

_DIRS = np.array(
    [(1, 0), (2, 1), (1, 1), (1, 2), (0, 1), (-1, 2), (-1, 1), (-2, 1),
     (-1, 0), (-2, -1), (-1, -1), (-1, -2), (0, -1), (1, -2), (1, -1), (2, -1)],
    dtype=np.int64,
)  # fmt: skip
_YAWS = np.arctan2(_DIRS[:, 1], _DIRS[:, 0]).astype(np.float64)


@dataclass
class PlanOptions:
    threshold: float = 0.5
    risk_weight: float = 1.0  # metres per unit of -log(1 - P)
    turn_cost: float = 0.05  # metres per radian turned in place
    step: float = 0.0  # lattice step in metres (0: 4 cells)
    heuristic_weight: float = 1.0  # > 1: weighted A*, faster, within this factor of optimal
    # "euclid": straight distance; "lattice": shortest lattice distance through positions where
    # the robot's heading-independent core is free (tighter, fails fast on unreachable goals,
    # costs one core check per lattice position up front)
    heuristic: str = "euclid"
    goal_tolerance: float = 0.0  # metres (0: 0.75 lattice steps)
    max_expansions: int = 500_000
    timeout_s: float = 5.0  # search wall clock, checked every 4000 expansions (a first call, which
    # may compile the kernel, gets at least half of it again after its first chunk)

    def validate(self) -> None:
        validate_threshold(self.threshold)
        for name in ("risk_weight", "turn_cost", "step", "goal_tolerance"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        if not (math.isfinite(self.heuristic_weight) and self.heuristic_weight >= 1.0):
            raise ValueError(f"heuristic_weight must be >= 1, got {self.heuristic_weight!r}")
        if not (isinstance(self.max_expansions, int) and self.max_expansions > 0):
            raise ValueError(
                f"max_expansions must be a positive integer, got {self.max_expansions!r}"
            )
        if self.heuristic not in ("euclid", "lattice"):
            raise ValueError(f"heuristic must be 'euclid' or 'lattice', got {self.heuristic!r}")
        if not (math.isfinite(self.timeout_s) and self.timeout_s > 0):
            raise ValueError(f"timeout_s must be positive, got {self.timeout_s!r}")


@dataclass
class PlanResult:
    found: bool
    poses: np.ndarray  # (N, 3) waypoints: start, lattice states, goal
    length_m: float
    cost: float
    max_probability: float
    expanded: int
    poses_checked: int
    reason: str
    seconds: float
    explored: np.ndarray = field(
        default_factory=lambda: np.zeros((0, 3))
    )  # closed states x, y, yaw

    def path(self) -> Path:
        return Path.through(self.poses)


def plan(checker: Checker, start, goal, options: PlanOptions | None = None) -> PlanResult:
    """Plan from start (x, y, yaw) to goal (x, y, yaw) for the checker's robot and map."""
    opt = options or PlanOptions()
    opt.validate()
    t0 = time.perf_counter()
    ends = checker.validate_poses(np.array([start, goal], dtype=np.float64))
    sx, sy, sth = (float(v) for v in ends[0])
    gx, gy, gth = (float(v) for v in ends[1])
    cm, tp, b = checker.cmap, checker.t, checker.band
    cs = cm.spec.cell_size
    step = opt.step if opt.step > 0 else 4 * cs
    tol = opt.goal_tolerance if opt.goal_tolerance > 0 else 0.75 * step
    lo = cm.spec.min_corner
    hi = cm.spec.max_corner
    u0 = math.floor((sx - lo[0]) / step)
    v0 = math.floor((sy - lo[1]) / step)
    nu = u0 + math.floor((hi[0] - sx) / step) + 1
    nv = v0 + math.floor((hi[1] - sy) / step) + 1
    n_states = nu * nv * len(_DIRS)
    if n_states > 50_000_000:
        raise ValueError(f"lattice of {n_states} states is too large; use a larger step")
    thr = opt.threshold
    t = _t_log(thr)
    slack = _slack(t)
    eps = checker.eps_col(t)
    # the start pose itself
    first = checker.check_poses(ends[:1], thr)
    if not first.collision_free:
        return PlanResult(False, ends[:1], 0.0, math.inf, float(first.probabilities[0]), 0, 1,
                          f"the start pose is in conflict (P >= {first.probabilities[0]:.3g})",
                          time.perf_counter() - t0)  # fmt: skip
    goal_check = checker.check_poses(ends[1:], thr)
    if not goal_check.collision_free:
        return PlanResult(False, ends[:1], 0.0, math.inf, float(goal_check.probabilities[0]), 0, 1,
                          f"the goal pose is in conflict (P >= {goal_check.probabilities[0]:.3g})",
                          time.perf_counter() - t0)  # fmt: skip
    g = np.full(n_states, np.inf)
    parent = np.full(n_states, -1, dtype=np.int64)
    closed = np.zeros(n_states, dtype=np.uint8)
    cap = 3 * n_states + 64
    hf = np.empty(cap, dtype=np.float64)
    hs = np.empty(cap, dtype=np.int64)
    state = np.zeros(6, dtype=np.int64)
    if opt.heuristic == "lattice":
        htab = lattice_heuristic(checker, nu, nv, u0, v0, step, (sx, sy), (gx, gy), tol, thr)
    else:
        us = sx + (np.arange(nu) - u0) * step
        vs = sy + (np.arange(nv) - v0) * step
        htab = np.hypot(gx - us[:, None], gy - vs[None, :]).reshape(-1)
    chunk = 4000
    status = 0
    deadline = t0 + opt.timeout_s
    first_chunk = True
    while True:
        budget = min(chunk, opt.max_expansions - int(state[1]))
        status = K.astar(
            sx, sy, sth, gx, gy, gth, step, nu, nv, u0, v0, _DIRS, _YAWS,
            checker.spacing, checker.radius, t, slack, eps, opt.risk_weight, opt.turn_cost,
            opt.heuristic_weight, tol, budget, lo[0], lo[1], cs, lo[0], lo[1], hi[0], hi[1],
            cm.L, cm.p, cm.prior, cm.kg,
            tp.col_start, tp.col_di, tp.col_dj, tp.col_k0, tp.col_n, tp.col_rs, tp.col_m, tp.r,
            b.band, b.lv_off, b.lv_ny, b.pad, b.levels,
            tp.c_base, tp.c_start, tp.c_ci, tp.c_cj, tp.c_m, tp.n_headings,
            g, parent, closed, hf, hs, state, htab,
        )  # fmt: skip
        if status != 3:
            break
        if first_chunk:  # the first call may have compiled the kernel: restart the clock
            deadline = max(deadline, time.perf_counter() + opt.timeout_s * 0.5)
            first_chunk = False
        if int(state[1]) >= opt.max_expansions or time.perf_counter() > deadline:
            break
    nd = len(_DIRS)
    idx = np.nonzero(closed)[0]
    d = idx % nd
    uv = idx // nd
    explored = np.stack([sx + (uv // nv - u0) * step, sy + (uv % nv - v0) * step, _YAWS[d]], axis=1)
    expanded, checked = int(state[1]), int(state[4])
    if status != 1:
        reason = {
            2: "no path: every reachable lattice state was expanded",
            3: f"search stopped after {expanded} expansions "
            f"({'timeout' if time.perf_counter() > deadline else 'expansion limit'})",
        }.get(status, "search failed")
        return PlanResult(False, ends[:1], 0.0, math.inf, 0.0, expanded, checked, reason,
                          time.perf_counter() - t0, explored)  # fmt: skip
    chain = []
    s = int(state[2])
    while s >= 0:
        chain.append(s)
        s = int(parent[s])
    chain.reverse()
    pts = [(sx, sy, sth)]
    for s in chain:
        dd = s % nd
        u, v = divmod(s // nd, nv)
        pts.append((sx + (u - u0) * step, sy + (v - v0) * step, float(_YAWS[dd])))
    last = pts[-1]
    if math.hypot(gx - last[0], gy - last[1]) > 1e-9:
        face = math.atan2(gy - last[1], gx - last[0])
        pts.append((last[0], last[1], face))
        pts.append((gx, gy, face))
    pts.append((gx, gy, gth))
    poses = _dedupe(np.asarray(pts, dtype=np.float64))
    cost = float(g[int(state[2])])
    check = checker.check_path(Path.through(poses), thr)
    return PlanResult(
        True, poses, path_length(poses), cost, check.max_probability, expanded, checked, "",
        time.perf_counter() - t0, explored,
    )  # fmt: skip


def lattice_heuristic(checker: Checker, nu: int, nv: int, u0: int, v0: int, step: float,
                      start, goal, tol: float, threshold: float) -> np.ndarray:  # fmt: skip
    """Admissible cost-to-go per lattice position (u * nv + v): shortest lattice distance to the goal
    through positions where the robot's heading-independent core does not conflict (a position
    where the core conflicts is blocked at every heading), never below the straight distance."""
    sx, sy = start
    cm = checker.cmap
    lo, hi = cm.spec.min_corner, cm.spec.max_corner
    us, vs = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    xs = sx + (us - u0) * step
    ys = sy + (vs - v0) * step
    free = (xs >= lo[0]) & (xs < hi[0]) & (ys >= lo[1]) & (ys < hi[1])
    core = checker.core()
    if core is not None:
        poses = np.column_stack([xs[free], ys[free], np.zeros(int(free.sum()))])
        free[free] = ~core.check_poses(poses, threshold).conflict
    out = np.empty(nu * nv, dtype=np.float64)
    cap = 17 * nu * nv + 16
    K.lattice_heuristic(free, _DIRS, step, sx, sy, u0, v0, goal[0], goal[1], tol, out,
                        np.empty(cap), np.empty(cap, dtype=np.int64))  # fmt: skip
    return out


def _dedupe(p: np.ndarray) -> np.ndarray:
    keep = np.ones(len(p), dtype=bool)
    for q in range(1, len(p)):
        same = np.abs(p[q, :2] - p[q - 1, :2]).max() < 1e-12
        dth = abs((p[q, 2] - p[q - 1, 2] + math.pi) % (2 * math.pi) - math.pi)
        if same and dth < 1e-12:
            keep[q] = False
    return p[keep]
