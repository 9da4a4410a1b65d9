"""Map scoring, held-out scoring, the grid specs and the OctoMap baseline's cell alignment."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from stereogrid.grid import GridSpec
from stereogrid.pipeline import GridSpecError, PipelineConfig, dilate1, heldout_scores, score_map
from stereogrid.pipeline.grids import NAMED, parse_grid
from tests.conftest import require_pyoctomap


def dilate1_reference(mask: np.ndarray) -> np.ndarray:
    """Brute force: a cell is set when any cell of its 3 x 3 x 3 neighbourhood is."""
    out = np.zeros_like(mask)
    for i, j, k in itertools.product(*(range(n) for n in mask.shape)):
        out[i, j, k] = mask[
            max(i - 1, 0) : i + 2, max(j - 1, 0) : j + 2, max(k - 1, 0) : k + 2
        ].any()
    return out


def test_dilate1_matches_the_brute_force_reference():
    rng = np.random.default_rng(3)
    mask = rng.uniform(size=(7, 6, 5)) > 0.93
    assert mask.any()
    np.testing.assert_array_equal(dilate1(mask), dilate1_reference(mask))


def test_score_map_counts_one_cell_tolerance_inside_the_mask():
    shape = (10, 10, 10)
    truth = np.zeros(shape, bool)
    truth[5, 5, 5] = truth[2, 2, 2] = True
    vis = np.ones(shape, bool)
    vis[0] = False
    pred = np.zeros(shape, bool)
    pred[5, 6, 5] = True  # next to a true cell: counts
    pred[8, 8, 8] = True  # far from any: a false positive
    pred[0, 0, 0] = True  # outside the mask: not scored
    free = ~truth & vis
    empty = np.zeros(shape, bool)
    empty[9, 9, 9] = True  # truly free
    empty[2, 2, 2] = True  # occupied: wrong
    s = score_map(pred, empty, truth, free, vis)
    assert s["occupied_cells"] == 2
    assert s["precision"] == pytest.approx(0.5)
    assert s["recall"] == pytest.approx(0.5)  # (2,2,2) has no prediction near it
    assert s["f1"] == pytest.approx(0.5)
    assert s["free_acc"] == pytest.approx(0.5)
    assert s["free_coverage"] == pytest.approx(1 / free.sum())
    with pytest.raises(ValueError, match="shape"):
        score_map(pred[:5], empty, truth, free, vis)


def test_heldout_scores_hit_contradict_and_outside_points():
    spec = GridSpec((1.0, 1.0, 0.0), 0.5, (4, 4, 4))
    classes = np.zeros(spec.dims, np.int8)
    classes[1, 1, 1] = 1
    classes[3, 3, 3] = -1
    pts = np.array(
        [
            [1.75, 1.75, 0.75],  # in the occupied cell
            [2.25, 1.75, 0.75],  # next to it
            [2.75, 2.75, 1.75],  # in the empty cell
            [9.0, 9.0, 9.0],  # outside the grid: not scored
        ]
    )
    s = heldout_scores(pts, classes, spec)
    assert s["points"] == 3
    assert s["hit"] == pytest.approx(2 / 3)
    assert s["contradict"] == pytest.approx(1 / 3)


def test_parse_grid_names_explicit_cells_and_errors():
    from stereogrid.camera import open_source

    cfg = PipelineConfig()
    assert parse_grid("office") is NAMED["office"]
    spec = parse_grid("0,-1,0:0.25:8,8,4")
    assert spec == GridSpec((0.0, -1.0, 0.0), 0.25, (8, 8, 4))
    office = open_source("sim:office", width=64, height=48, frames=1)
    auto = parse_grid("auto", office, cfg)
    assert auto == NAMED["office"], "auto on the office is its 6 x 6 x 2 m bounds at 4.7 cm"
    coarse = parse_grid("0.1", office, cfg)
    assert coarse.cell_size == 0.1 and coarse.dims == (60, 60, 20)
    for bad in ("0,0:0.1:2,2,2", "nonsense", "-0.5", "0,0,0:0.001:2000,2000,2000"):
        with pytest.raises(GridSpecError):
            parse_grid(bad, office, cfg)


def test_octomap_baseline_voxels_are_the_grid_cells():
    require_pyoctomap()
    from stereogrid.pipeline.evaluate import OctomapBaseline

    # an origin off the octree's own lattice: the baseline must shift into grid coordinates
    spec = GridSpec((0.3, -0.7, 0.1), 0.1, (20, 10, 10))
    base = OctomapBaseline(spec, max_range_m=5.0)
    sensor = spec.cell_to_world(np.array([[0, 5, 5]]))[0]
    target = spec.cell_to_world(np.array([[15, 5, 5]]))
    for _ in range(3):
        base.insert(target, sensor)
    c = base.classes()
    assert c[15, 5, 5] == 1
    assert (c[1:15, 5, 5] == -1).all(), "the cells along the ray are empty"
    assert c[16:, 5, 5].tolist() == [0] * 4, "nothing is known beyond the endpoint"
    assert (c == 1).sum() == 1
