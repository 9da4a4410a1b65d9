"""The planner node's settings: the search's defaults (PlanOptions), the collision map's and the
robot templates', and the robot a request without one gets."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated

from annotated_types import Ge, Gt

from stereogrid.planner.astar import PlanOptions
from stereogrid.planner.cmap import UNKNOWN_PRIOR
from stereogrid.planner.robot import LEVELS, N_HEADINGS


@dataclass
class PlannerConfig:
    grid_robot: str = ""  # whose grid snapshots to follow ("" = this node's robot)
    # The search: a request's fields left at 0 take these (threshold, risk_weight, timeout_s);
    # the rest (turn cost, lattice step, heuristic, expansions) are the node's alone.
    plan: PlanOptions = field(default_factory=PlanOptions)
    unknown_prior: float = UNKNOWN_PRIOR  # a request's 0 takes this
    n_headings: int = N_HEADINGS
    levels: int = LEVELS
    ground_z: float = 0.0  # world z of the floor the robot stands on
    # The robot used when a request's RobotModel is empty: a voxel file, or a box.
    robot_file: str = ""
    robot_box: tuple[Annotated[float, Gt(0)], Annotated[float, Gt(0)], Annotated[float, Gt(0)]] = (
        0.4,
        0.4,
        0.75,
    )
    robot_clearance: Annotated[float, Ge(0)] = 0.05
    max_path_poses: Annotated[int, Ge(1)] = 200_000
    # Carve the robot's body free along the poses it has been at (localize's estimates on
    # pose_topic): the rig never sees the floor it stands on or has driven over, and there a
    # map holds unknown cells or range smear that put the start pose "in conflict".
    free_where_driven: bool = False
    pose_topic: str = ""  # "" = sg/@v1/{robot}/localize/pose
    driven_poses_max: Annotated[int, Ge(1)] = 10_000  # the newest kept
    # A query's path of more segments is refused before it is sampled (100 000 empty segments
    # held the planner for 5 s).
    max_path_segments: Annotated[int, Ge(1)] = 10_000
    log_swept_volume: bool = True

    def validate(self) -> None:
        self.plan.validate()
        if not (0.0 <= self.unknown_prior <= 1.0):
            raise ValueError(f"unknown_prior must lie in [0, 1], got {self.unknown_prior!r}")
        if not (1 <= self.n_headings <= 1024 and 0 <= self.levels <= 8):
            raise ValueError("n_headings must lie in 1..1024 and levels in 0..8")
        if not math.isfinite(self.ground_z):
            raise ValueError(f"ground_z must be finite, got {self.ground_z!r}")


@dataclass
class NavigatorConfig:
    """The navigator node's settings (planner/navigator.py)."""

    # Goals in turn, (x, y, yaw) in world metres and radians; the navigator plans to the first
    # until the robot comes within advance_within_m of it, then to the next.
    goals: list[tuple[float, float, float]] = field(default_factory=list)
    advance_within_m: Annotated[float, Ge(0)] = 0.3
    loop_goals: bool = False  # after the last goal, the first again (else: stop asking)
    every_frames: Annotated[int, Ge(1)] = 5  # ask for a plan every this many frames (the first too)
    # Where the robot is: "auto" (localize's estimate; the newest evidence's odometry moved by
    # localize's last correction while localize is silent for localize_silent_s), "localize"
    # (its estimates only) or "odometry" (the evidence's, uncorrected)
    pose_source: str = "auto"
    localize_silent_s: Annotated[float, Gt(0)] = 2.0
    planner_robot: str = ""  # whose planner to ask ("" = this node's robot)
    threshold: Annotated[float, Ge(0)] = 0.0  # 0: the planner's default
    plan_timeout_s: Annotated[float, Ge(0)] = 0.0  # search seconds (0: the planner's)
    rpc_timeout_s: Annotated[float, Gt(0)] = 30.0

    def validate(self) -> None:
        if self.pose_source not in ("auto", "localize", "odometry"):
            raise ValueError(
                f"pose_source must be 'auto', 'localize' or 'odometry', got {self.pose_source!r}"
            )
        for n, g in enumerate(self.goals):
            if len(g) != 3 or not all(math.isfinite(float(v)) for v in g):
                raise ValueError(f"goal {n} {g!r}: expected three finite numbers x, y, yaw")
        if not 0.0 <= self.threshold < 1.0:
            raise ValueError(f"threshold must lie in [0, 1), got {self.threshold!r}")
