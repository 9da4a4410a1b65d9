"""CollisionMap: priors, clamps, the band map and its max-pooled pyramid against numpy."""

from __future__ import annotations

import numpy as np
import pytest

from stereogrid.grid import GridSpec
from stereogrid.planner import CollisionMap
from stereogrid.planner import _kernels as K

from . import reference as ref


def test_unknown_cells_take_the_prior(random_prob, small_spec):
    cm = CollisionMap(random_prob, small_spec, unknown_prior=0.2)
    unknown = random_prob == 0.5
    assert unknown.any()
    assert np.all(cm.p[unknown] == np.float32(0.2))
    assert np.all(cm.p[~unknown] == random_prob[~unknown])
    saturated = random_prob == 1.0
    assert saturated.any() and np.all(cm.L[saturated] == -np.inf)
    np.testing.assert_array_equal(cm.L[~saturated], np.log1p(-cm.p[~saturated].astype(np.float64)))
    # an explicit mask instead of p == 0.5
    mask = np.zeros(small_spec.dims, dtype=bool)
    mask[0] = True
    cm2 = CollisionMap(random_prob, small_spec, unknown_prior=0.9, unknown=mask)
    assert np.all(cm2.p[0] == np.float32(0.9))
    assert np.all(cm2.p[1:][random_prob[1:] == 0.5] == np.float32(0.5))


def test_from_evidence_uses_log_odds(small_spec):
    ev = np.zeros(small_spec.dims, dtype=np.int16)
    ev[1, 2, 3] = 256 * 2
    ev[2, 2, 3] = -256 * 3
    cm = CollisionMap.from_evidence(ev, small_spec, 256.0, unknown_prior=0.1)
    assert cm.p[1, 2, 3] == pytest.approx(1 / (1 + np.exp(-2.0)), rel=1e-6)
    assert cm.p[2, 2, 3] == pytest.approx(1 / (1 + np.exp(3.0)), rel=1e-6)
    assert cm.p[0, 0, 0] == pytest.approx(0.1)
    assert cm.unknown[0, 0, 0] and not cm.unknown[1, 2, 3]


@pytest.mark.parametrize("k_lo, k_hi", [(2, 9), (0, 20), (-3, 5), (15, 26), (7, 8)])
def test_band_max_matches_numpy(random_cmap, k_lo, k_hi):
    p = random_cmap.p
    pad, prior = 3, np.float32(random_cmap.prior)
    out = np.empty((p.shape[0] + 2 * pad, p.shape[1] + 2 * pad), dtype=np.float32)
    K.band_max(p, k_lo, k_hi, prior, pad, out)
    want = np.full_like(out, prior)
    inner = p[:, :, max(k_lo, 0) : min(k_hi, p.shape[2])].max(axis=2)
    if k_lo < 0 or k_hi > p.shape[2]:
        inner = np.maximum(inner, prior)
    want[pad:-pad, pad:-pad] = inner
    np.testing.assert_array_equal(out, want)


@pytest.mark.parametrize("shape", [(9, 7), (8, 8), (1, 5), (1, 1)])
def test_max_pool_matches_numpy(shape):
    a = np.random.default_rng(1).uniform(size=shape).astype(np.float32)
    out = np.empty(((shape[0] + 1) // 2, (shape[1] + 1) // 2), dtype=np.float32)
    K.max_pool2(a, out)
    np.testing.assert_array_equal(out, ref.max_pool2(a))


def test_pyramid_levels_bound_the_level_below(random_cmap, small_templates):
    b = random_cmap.band(small_templates)
    assert b is random_cmap.band(small_templates)  # cached
    for lv in range(1, b.levels + 1):
        fine, coarse = b.level(lv - 1), b.level(lv)
        # log(1 - max p): each coarse value is <= the values it covers
        up = np.repeat(np.repeat(coarse, 2, axis=0), 2, axis=1)[: fine.shape[0], : fine.shape[1]]
        assert np.all(up <= fine)


def test_projected_map_ignores_unknown_cells(small_spec):
    p = np.full(small_spec.dims, 0.5, dtype=np.float32)
    p[:, :, 5] = 1e-4
    p[3, 3, 7] = 0.9
    cm = CollisionMap(p, small_spec, unknown_prior=0.5)
    flat = cm.projected(0.05, 1.0)
    assert flat.dims == (40, 36, 1)
    assert flat.p[3, 3, 0] == pytest.approx(0.9)
    assert flat.p[0, 0, 0] == pytest.approx(1e-4)
    nothing_known = cm.projected(0.5, 0.6)  # layers 10, 11: all unknown
    assert np.all(nothing_known.p == np.float32(0.5)) and nothing_known.unknown.all()


@pytest.mark.parametrize(
    "prob, kw, match",
    [
        (np.full((40, 36, 20), np.nan, np.float32), {}, "NaN"),
        (np.full((40, 36, 19), 0.1, np.float32), {}, "shape"),
        (np.full((40, 36, 20), 1.5, np.float32), {}, r"\[0, 1\]"),
        (np.zeros((40, 36, 20), np.int16), {}, "floating"),
        (np.zeros((40, 36, 20), np.float32), {"unknown_prior": -0.1}, "unknown_prior"),
        (np.zeros((40, 36, 20), np.float32), {"ground_z": float("inf")}, "ground_z"),
    ],
)
def test_bad_maps_are_refused(prob, kw, match, small_spec):
    with pytest.raises(ValueError, match=match):
        CollisionMap(prob, small_spec, **kw)


def test_templates_at_another_cell_size_are_refused(random_cmap, small_robot):
    t = small_robot.templates(0.04, n_headings=2, levels=1)
    with pytest.raises(ValueError, match="cells"):
        random_cmap.band(t)


def test_spec_must_be_a_gridspec():
    with pytest.raises(ValueError, match="GridSpec"):
        CollisionMap(np.zeros((2, 2, 2), np.float32), ((0, 0, 0), 0.1, (2, 2, 2)))
    assert GridSpec((0, 0, 0), 0.1, (2, 2, 2)).dims == (2, 2, 2)
