"""A* in 3D: through an opening under an overhang when the robot fits, around it when not; what a
2D footprint map gets wrong; failures and limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stereogrid.grid import GridSpec
from stereogrid.planner import Checker, CollisionMap, PlanOptions, RobotShape, plan

SPEC = GridSpec((0.0, 0.0, 0.0), 0.05, (60, 44, 24))  # 3 x 2.2 x 1.2 m
START, GOAL = (0.5, 1.0, 0.0), (2.5, 1.0, 0.0)


def _wall_map() -> np.ndarray:
    """A wall at x 1.5-1.6 m: an opening 0.4 m wide under an overhang at 0.6 m (y 0.8-1.2), and a
    full-height passage far away (y 1.6-2.2)."""
    p = np.full(SPEC.dims, 1e-9, dtype=np.float32)
    p[:, :, 0] = 0.99  # the floor layer
    p[30:32, :, :] = 0.99
    p[30:32, 16:24, 1:12] = 1e-9  # the opening, z 0.05-0.6 m
    p[30:32, 32:44, 1:] = 1e-9  # the passage, y 1.6-2.2 m
    return p


@pytest.fixture(scope="module")
def world():
    cm = CollisionMap(_wall_map(), SPEC, unknown_prior=0.5)
    low = Checker(cm, RobotShape.box(0.3, 0.3, 0.4, clearance=0.05).templates(0.05, 32, 3))
    tall = Checker(cm, RobotShape.box(0.3, 0.3, 0.8, clearance=0.05).templates(0.05, 32, 3))
    return cm, low, tall


def _through_opening(poses):
    at_wall = (poses[:, 0] > 1.45) & (poses[:, 0] < 1.65)
    return bool(at_wall.any()) and bool(np.all(np.abs(poses[at_wall, 1] - 1.0) < 0.2))


def _dense_free(checker, result, thr=0.5):
    r = checker.check_path(result.path(), thr, method="dense")
    return r.collision_free


def test_low_robot_goes_under_the_overhang(world):
    _, low, _ = world
    r = plan(low, START, GOAL)
    assert r.found, r.reason
    assert _through_opening(r.poses)
    assert np.allclose(r.poses[0], START) and np.allclose(r.poses[-1], GOAL)
    assert r.length_m == pytest.approx(2.0, abs=0.05)
    assert _dense_free(low, r)
    assert r.max_probability < 0.5 and r.expanded > 0 and len(r.explored) == r.expanded


def test_tall_robot_goes_around(world):
    _, _, tall = world
    r = plan(tall, START, GOAL)
    assert r.found, r.reason
    assert not _through_opening(r.poses)
    assert r.poses[:, 1].max() > 1.7  # through the far passage
    assert r.length_m > 2.5
    assert _dense_free(tall, r)


def test_a_2d_footprint_map_sends_the_low_robot_around(world):
    cm, _, _ = world
    flat = cm.projected(0.05, SPEC.max_corner[2])
    shape = RobotShape.box(0.3, 0.3, 0.4, clearance=0.05)
    r = plan(Checker(flat, shape.footprint(0.05).templates(0.05, 32, 3)), START, GOAL)
    assert r.found and not _through_opening(r.poses)


def test_risk_weight_keeps_away_from_uncertain_cells():
    p = np.full(SPEC.dims, 1e-9, dtype=np.float32)
    p[20:40, 14:30, 1:10] = 2e-4  # a faintly uncertain patch on the straight line
    cm = CollisionMap(p, SPEC)
    ch = Checker(cm, RobotShape.box(0.3, 0.3, 0.4).templates(0.05, 32, 3))
    straight = plan(ch, START, GOAL, PlanOptions(risk_weight=0.0))
    careful = plan(ch, START, GOAL, PlanOptions(risk_weight=200.0))
    assert straight.found and careful.found
    assert careful.max_probability < straight.max_probability
    assert careful.length_m > straight.length_m


def test_failures_say_why(world):
    _, low, _ = world
    r = plan(low, (1.55, 0.4, 0.0), GOAL)
    assert not r.found and "start pose" in r.reason
    r = plan(low, START, (1.55, 0.4, 0.0))
    assert not r.found and "goal pose" in r.reason
    r = plan(low, START, GOAL, PlanOptions(max_expansions=5))
    assert not r.found and "expansion limit" in r.reason and r.expanded == 5
    # a goal walled in on every side
    p = _wall_map()
    p[44:56, 14:26, :] = 0.99
    p[46:54, 16:24, 1:] = 1e-9
    boxed = Checker(CollisionMap(p, SPEC), low.t)
    r = plan(boxed, START, (2.5, 1.0, 0.0), PlanOptions(step=0.1))
    assert not r.found and "no path" in r.reason
    with pytest.raises(ValueError, match="outside the grid"):
        plan(low, START, (3.5, 1.0, 0.0))
    with pytest.raises(ValueError, match="NaN"):
        plan(low, (math.nan, 1.0, 0.0), GOAL)
    with pytest.raises(ValueError, match="threshold"):
        plan(low, START, GOAL, PlanOptions(threshold=0.0))


def test_lattice_heuristic_is_admissible_and_fails_fast(world):
    _, low, tall = world
    for ch in (low, tall):
        a = plan(ch, START, GOAL)
        b = plan(ch, START, GOAL, PlanOptions(heuristic="lattice"))
        assert a.found and b.found
        assert b.cost == pytest.approx(a.cost, rel=1e-9)  # both optimal on the lattice
        assert b.expanded <= a.expanded
    # the lattice heuristic never exceeds the true cost-to-go from the start
    from stereogrid.planner.astar import lattice_heuristic

    step = 4 * SPEC.cell_size
    nu, nv = 15, 11
    h = lattice_heuristic(tall, nu, nv, 2, 5, step, START[:2], GOAL[:2], 0.75 * step, 0.5)
    assert h[2 * nv + 5] <= plan(tall, START, GOAL).cost + 1e-9
    assert h[2 * nv + 5] > math.hypot(GOAL[0] - START[0], GOAL[1] - START[1]) + 0.3
    p = _wall_map()
    p[44:56, 14:26, :] = 0.99
    p[46:54, 16:24, 1:] = 1e-9
    boxed = Checker(CollisionMap(p, SPEC), low.t)
    r = plan(boxed, START, (2.5, 1.0, 0.0), PlanOptions(heuristic="lattice"))
    assert not r.found and r.expanded == 0 and "no path" in r.reason
    with pytest.raises(ValueError, match="heuristic"):
        plan(low, START, GOAL, PlanOptions(heuristic="manhattan"))
