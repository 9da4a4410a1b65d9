"""Forgetting on a synthetic scene: a static wall and a panel that moves between sensings.

(The camera service's simulated office is not used here: the scene is made of rays cast against
boxes, sensing by sensing, which is enough to show vacated cells turning free, a fading streak
behind a moving object and static structure staying.)
"""

from __future__ import annotations

import itertools

import numpy as np

from stereogrid.grid import EvidenceGrid, Forgetting, GridSpec

SPEC = GridSpec((0.0, -1.5, 0.0), 0.05, (70, 60, 30))
ORIGIN = np.array([0.1, 0.0, 0.75])
WALL = (np.array([3.0, -1.5, 0.0]), np.array([3.1, 1.5, 1.5]))


def panel(y, half=0.15):
    return np.array([1.8, y - half, 0.2]), np.array([1.9, y + half, 1.3])


def first_hits(origin, targets, boxes):
    """Each ray origin -> target stops at the first box it enters (slab test)."""
    d = targets - origin
    best = np.ones(len(d))
    for lo, hi in boxes:
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (lo - origin) / d
            t2 = (hi - origin) / d
        tmin = np.nanmax(np.minimum(t1, t2), axis=1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=1)
        hit = (tmax >= tmin) & (tmin > 0) & (tmin < best)
        best[hit] = tmin[hit] + 1e-6
    return origin + d * best[:, None]


def sense(grid, rng, panel_y, n=3000, half=0.15):
    targets = np.stack(
        [np.full(n, 3.05), rng.uniform(-1.4, 1.4, n), rng.uniform(0.1, 1.4, n)], axis=1
    )
    grid.insert_points(ORIGIN, first_hits(ORIGIN, targets, [WALL, panel(panel_y, half)]))


def footprint(y, half=0.15):
    """The panel's cells in the band of heights that rays through it reach."""
    lo, hi = panel(y, half)
    lo[2], hi[2] = 0.45, 1.05
    cells = SPEC.world_to_cell(np.array([lo + 1e-3, hi - 1e-3]))
    return (slice(cells[0, 0], cells[1, 0] + 1), slice(cells[0, 1], cells[1, 1] + 1),
            slice(cells[0, 2], cells[1, 2] + 1))  # fmt: skip


def wall_cells(grid):
    return grid.classify()[60, 2:58, 4:26]


def test_vacated_cells_turn_free_within_the_configured_sensings():
    forgetting = Forgetting(enabled=True, per_sensing=0.3)
    results = {}
    for name, f in (("forgetting", forgetting), ("batch", Forgetting())):
        rng = np.random.default_rng(0)
        g = EvidenceGrid(SPEC, forgetting=f)
        for _ in range(10):
            sense(g, rng, -0.6)
        old = footprint(-0.6)
        surface = g.classify()[old][0]  # the panel's near face
        assert (surface == 1).mean() > 0.9
        history = []
        for _ in range(6):
            sense(g, rng, 0.6)
            history.append((g.classify()[old][0] == -1).mean())
        results[name] = history
        # Static structure stays: the wall remains occupied where the panel never hid it.
        assert (wall_cells(g)[20:, :] == 1).mean() > 0.9
        results[name + "_new_place"] = (g.classify()[footprint(0.6)][0] == 1).mean()
    # With forgetting the vacated face is free (p <= 0.3) within 4 sensings ...
    assert results["forgetting"][3] > 0.95, results
    # ... without it, 10 sensings of positive evidence still outweigh 6 sensings of misses.
    assert results["batch"][5] < 0.2, results
    # And the panel shows at its new place with forgetting; without, old misses hold it back.
    assert results["forgetting_new_place"] > 0.9 > results["batch_new_place"], results


def test_a_moving_object_leaves_a_fading_streak():
    rng = np.random.default_rng(1)
    # Weak misses (like a stereo model's empty evidence) so that decay, not misses, dominates.
    g = EvidenceGrid(
        SPEC, forgetting=Forgetting(enabled=True, per_sensing=0.25), miss_log_odds=-0.05
    )
    ys = [-0.7 + 0.2 * i for i in range(8)]  # a 20 cm panel moves its width per sensing
    for y in ys:
        sense(g, rng, y, half=0.1)
    # Evidence left on the panel's near face at each past position, newest first.
    left = [float(g.data[footprint(y, 0.1)][0].clip(min=0).mean()) for y in reversed(ys)]
    assert left[0] > 0  # where it is now
    # The streak fades with age: each older position holds less than the next newer one ...
    assert all(a > b for a, b in itertools.pairwise(left[1:6])), left
    # ... and positions left 5 or more moves ago have mostly faded out.
    occupied_now = (g.classify()[footprint(ys[-1], 0.1)][0] == 1).mean()
    assert occupied_now > 0.8
    for age, y in enumerate(reversed(ys[:-5]), start=5):
        assert left[age] < 0.15 * left[0], left
        assert (g.classify()[footprint(y, 0.1)][0] == 1).mean() < 0.2


def test_unsensed_decay_and_blur():
    g = EvidenceGrid(SPEC, forgetting=Forgetting(enabled=True, per_sensing=0.0, unsensed=0.5))
    g.data[5, 5, 5] = 1000
    g.data[6, 6, 6] = -999
    g.insert_points(ORIGIN, np.zeros((0, 3)))  # a sensing that touches nothing
    assert g.data[5, 5, 5] == 500 and g.data[6, 6, 6] == -499
    # Cells the sensing touches are left to per-sensing decay (0 here), the rest halve.
    g.data[40, 30, 15] = 800  # beyond the ray's end: unsensed
    g.insert_points(ORIGIN, [[1.02, 0.02, 0.77]])
    touched = g.data[2, 30, 15]
    assert touched == g.miss and g.data[5, 5, 5] == 250 and g.data[40, 30, 15] == 400
    assert g.data[20, 30, 15] == g.hit
    b = EvidenceGrid(SPEC)
    b.data[10, 10, 10] = 600
    b.blur(1.0)
    assert b.data[10, 10, 10] == 0 and b.data[11, 10, 10] == 100 and b.data.sum() == 600
    d = EvidenceGrid(SPEC)
    d.data[1, 1, 1] = -3
    d.data[2, 2, 2] = 3
    for _ in range(3):
        d.decay(0.5)
    assert d.data[1, 1, 1] == 0 and d.data[2, 2, 2] == 0  # trimmed toward zero, never past it
