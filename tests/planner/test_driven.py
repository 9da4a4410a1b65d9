"""The robot's body carved free along the poses it has driven: a start pose whose body column
holds range smear is no longer in conflict with itself; nothing outside the swept body changes."""

from __future__ import annotations

import numpy as np
import pytest

from stereogrid.grid import GridSpec
from stereogrid.planner import Checker, CollisionMap, Path, PlanOptions, RobotShape, plan

SPEC = GridSpec((0.0, 0.0, 0.0), 0.05, (60, 40, 20))


def _map():
    p = np.full(SPEC.dims, 1e-5, np.float32)
    p[10:12, 18:22, 4:8] = 0.9  # smear inside the body at the start (0.55, 1.0)
    p[40, :, :] = 0.99  # a wall across the room beyond the route, with a door
    p[40, 16:24, :] = 1e-5
    return CollisionMap(p, SPEC, unknown_prior=0.5)


def _checker(cm):
    return Checker(cm, RobotShape.box(0.3, 0.3, 0.6).templates(SPEC.cell_size, 16, 2))


def test_the_start_is_in_conflict_until_the_driven_body_is_carved():
    ch = _checker(_map())
    start, goal = (0.55, 1.0, 0.0), (2.6, 1.0, 0.0)
    assert not ch.check_poses(np.array([start]), 0.5).collision_free
    assert not plan(ch, start, goal, PlanOptions(threshold=0.5)).found
    carved = ch.driven(np.array([start, (0.9, 1.0, 0.0)]))
    assert carved.check_poses(np.array([start]), 0.5).collision_free
    found = plan(carved, start, goal, PlanOptions(threshold=0.5))
    assert found.found and found.length_m > 1.9


def test_only_the_swept_body_changes_and_the_wall_stays():
    cm = _map()
    ch = _checker(cm)
    driven = np.array([(0.55, 1.0, 0.0), (1.2, 1.0, 0.5)])
    carved = ch.driven(driven).cmap
    cells, occupancy, _ = ch.swept_volume(ch.sample(Path.through(driven))[0])
    swept = np.zeros(SPEC.dims, bool)
    swept[tuple(cells[occupancy > 0].T)] = True
    assert swept.any()
    assert (carved.p[swept] == 0).all() and not carved.unknown[swept].any()
    np.testing.assert_array_equal(carved.p[~swept], cm.p[~swept])
    assert (carved.p[40, :16] == cm.p[40, :16]).all()


def test_hostile_driven_poses_are_dropped_not_raised():
    ch = _checker(_map())
    same = ch.driven(np.zeros((0, 3)))
    assert same is ch
    outside = ch.driven(np.array([(-5.0, -5.0, 0.0), (np.nan, 1.0, 0.0), (99.0, 1.0, np.inf)]))
    np.testing.assert_array_equal(outside.cmap.p, ch.cmap.p)
    with pytest.raises(ValueError):
        ch.cmap.carved(np.array([[SPEC.dims[0], 0, 0]]))
