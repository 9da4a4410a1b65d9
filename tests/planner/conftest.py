from __future__ import annotations

import numpy as np
import pytest

from stereogrid.grid import GridSpec
from stereogrid.planner import CollisionMap, RobotShape


@pytest.fixture(scope="session")
def small_spec() -> GridSpec:
    return GridSpec((0.0, 0.0, 0.0), 0.05, (40, 36, 20))


@pytest.fixture(scope="session")
def random_prob(small_spec) -> np.ndarray:
    """Random probabilities with unknown (0.5), saturated (1.0) and empty (0.0) cells."""
    rng = np.random.default_rng(7)
    p = (rng.uniform(0, 1, small_spec.dims) ** 6).astype(np.float32)
    u = rng.uniform(size=small_spec.dims)
    p[u < 0.05] = 0.5
    p[(u > 0.05) & (u < 0.07)] = 1.0
    p[(u > 0.5) & (u < 0.7)] = 0.0
    return p


@pytest.fixture(scope="session")
def small_robot() -> RobotShape:
    return RobotShape(
        boxes=np.array(
            [[-0.15, -0.1, 0.05, 0.15, 0.1, 0.4, 1.0], [0.0, -0.05, 0.4, 0.1, 0.05, 0.6, 0.7]]
        ),
        cylinders=np.array([[-0.1, 0.0, 0.1, 0.08, 0.2, 0.9]]),
        name="small",
    )


@pytest.fixture(scope="session")
def small_templates(small_robot, small_spec):
    return small_robot.templates(small_spec.cell_size, n_headings=16, levels=3)


@pytest.fixture(scope="session")
def random_cmap(random_prob, small_spec) -> CollisionMap:
    return CollisionMap(random_prob, small_spec, unknown_prior=0.3)
