"""The A/B report's plan figures: the clearance of a path between two walls, against the gap."""

from __future__ import annotations

import numpy as np
import pytest

from stereogrid.geometry import GridSpec
from stereogrid.pipeline.ab.log import ABError
from stereogrid.pipeline.ab.planning import TruthPaths, plan_figures, planner_settings
from stereogrid.planner.config import PlannerConfig

SPEC = GridSpec((0.0, 0.0, 0.0), 0.02, (150, 100, 50))


def _corridor(gap_m: float) -> np.ndarray:
    occ = np.zeros(SPEC.dims, bool)
    half = gap_m / 2 / SPEC.cell_size
    j0, j1 = round(50 - half), round(50 + half)
    occ[:, :j0, 5:40] = True  # walls along x, the corridor's centre at y = 1.0
    occ[:, j1:, 5:40] = True
    return occ


@pytest.mark.parametrize("gap", [0.6, 0.8])
def test_clearance_is_the_gap_less_the_robot_to_a_cell(gap):
    cfg = PlannerConfig(robot_box=(0.3, 0.3, 0.5), robot_clearance=0.05, n_headings=16, levels=2)
    poses = np.array([(0.5 + 0.02 * i, 1.0, 0.0) for i in range(60)])
    got = TruthPaths([poses], cfg, _corridor(gap), SPEC).clearance()
    want = (gap - 0.3) / 2
    assert abs(got - want) <= SPEC.cell_size + 0.011, (got, want)


def test_a_robot_in_the_wall_has_no_clearance_and_a_bare_room_the_most():
    cfg = PlannerConfig(robot_box=(0.3, 0.3, 0.5), n_headings=16, levels=2)
    poses = np.array([(1.0, 1.0, 0.0), (2.0, 1.0, 0.0)])  # 0.7 m or more from the grid's edge
    assert TruthPaths([poses], cfg, _corridor(0.2), SPEC).clearance() == 0.0
    assert TruthPaths([poses], cfg, np.zeros(SPEC.dims, bool), SPEC).clearance() == 0.5
    assert TruthPaths([], cfg, np.zeros(SPEC.dims, bool), SPEC).clearance() == 0.0


def test_no_map_or_a_one_pose_route_is_said_not_raised():
    cfg = PlannerConfig()
    assert plan_figures(None, 256.0, SPEC, np.zeros((3, 3)), cfg)["reason"] == "no map"
    ev = np.zeros(SPEC.dims, np.int16)
    assert plan_figures(ev, 256.0, SPEC, np.zeros((1, 3)), cfg)["found"] == 0
    with pytest.raises(ValueError, match="shape"):
        TruthPaths([], cfg, np.zeros((3, 3, 3), bool), SPEC)


def test_the_legs_of_a_route_in_an_empty_room_are_planned_and_clear():
    cfg = PlannerConfig(robot_box=(0.3, 0.3, 0.5), n_headings=16, levels=2, unknown_prior=0.001)
    ev = np.full(SPEC.dims, -200, np.int16)  # all seen free
    route = np.array([(1.0, 1.0, 0.0), (1.5, 1.0, 0.0), (2.0, 1.0, 0.0)])
    truth = type("T", (), {"occupied": np.zeros(SPEC.dims, bool)})()
    row = plan_figures(ev, 256.0, SPEC, route, cfg, truth)
    assert (row["legs"], row["found"], row["meeting_obstacles"]) == (2, 2, 0)
    assert row["driven_m"] == 1.0 and row["length_m"] >= 1.0 and row["clearance_m"] > 0.3


def test_bad_planner_settings_in_the_graph_are_an_aberror():
    with pytest.raises(ABError, match="unknown_prior"):
        planner_settings({"planner": {"unknown_prior": 7}})
