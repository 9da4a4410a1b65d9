"""stereogrid planner service: the robot's 3D shape swept through the evidence grid (the report's
section 14.1), coarse to fine, inside an A* search over (x, y, heading).

    from stereogrid.planner import CollisionMap, RobotShape, Checker, Path, Line, Arc, plan
    cmap = CollisionMap(probability, spec, unknown_prior=0.5)        # float (nx, ny, nz) in [0, 1]
    robot = RobotShape.box(0.4, 0.4, 0.75).templates(spec.cell_size)  # 64 headings
    checker = Checker(cmap, robot)
    result = checker.check_path(Path(start, [Line(end), Arc(1.0, 0.5)]), threshold=0.5)
    result.probabilities, result.max_probability, result.first_conflict
    found = plan(checker, start, goal, PlanOptions(threshold=0.5))

P (collision at a pose) = 1 - prod(1 - p_map * p_robot) over overlapping cells, summed as logs.
"""

from stereogrid.geometry.path2d import Arc, Line, Path, path_length, sample_path
from stereogrid.planner.astar import PlanOptions, PlanResult, plan
from stereogrid.planner.check import (
    KIND_EXACT,
    KIND_LOWER,
    KIND_NONE,
    KIND_UPPER,
    Checker,
    PathCheckResult,
    PoseChecks,
)
from stereogrid.planner.cmap import Band, CollisionMap
from stereogrid.planner.robot import RobotShape, RobotTemplates

__all__ = [
    "KIND_EXACT",
    "KIND_LOWER",
    "KIND_NONE",
    "KIND_UPPER",
    "Arc",
    "Band",
    "Checker",
    "CollisionMap",
    "Line",
    "Path",
    "PathCheckResult",
    "PlanOptions",
    "PlanResult",
    "PoseChecks",
    "RobotShape",
    "RobotTemplates",
    "path_length",
    "plan",
    "sample_path",
]
