"""Robot voxel templates: the rasterization kernel against numpy, the column layout, the coarse
block masses, voxel files, and bad shapes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stereogrid.planner import RobotShape, RobotTemplates
from stereogrid.planner import _kernels as K

from . import reference as ref


def _dense_kernel(shape: RobotShape, cs, nh, sxy=4, sz=2):
    rad, zlo, zhi = shape.extent()
    R = math.ceil(rad / cs) + 1
    kz0 = math.floor(zlo / cs)
    nzr = max(1, math.ceil(zhi / cs) - kz0)
    out = np.zeros((nh, 2 * R + 1, 2 * R + 1, nzr), dtype=np.float32)
    K.rasterize(0, shape.boxes, shape.cylinders, np.zeros((1, 1, 1), np.float32), np.zeros(3), 1.0,
                cs, nh, R, kz0, nzr, sxy, sz, out)  # fmt: skip
    return out, R, kz0, nzr


@pytest.mark.parametrize("nh", [1, 6, 16])
def test_rasterize_matches_numpy(small_robot, nh):
    cs = 0.05
    got, R, kz0, nzr = _dense_kernel(small_robot, cs, nh)
    want = ref.rasterize(small_robot.boxes, small_robot.cylinders, cs, nh, R, kz0, nzr, 4, 2)
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert got.max() == pytest.approx(1.0)
    assert (got > 0).sum() > 100


def test_box_mass_is_its_volume_at_every_heading():
    cs = 0.02
    shape = RobotShape.box(0.3, 0.2, 0.4, clearance=0.04)
    t = shape.templates(cs, n_headings=12, levels=2, subsamples=(6, 2))
    vol_cells = 0.3 * 0.2 * 0.4 / cs**3
    for h in range(t.n_headings):
        a, b = t.col_start[h], t.col_start[h + 1]
        assert t.col_m[a:b].sum() == pytest.approx(vol_cells, rel=0.02)
    # the box starts two cells above the ground layer and ends at 0.44 m
    assert t.k_band == (2, 22)


def test_columns_reproduce_the_dense_template(small_robot):
    cs, nh = 0.05, 8
    t = small_robot.templates(cs, n_headings=nh, levels=2, subsamples=(4, 2))
    dense, R, kz0, nzr = _dense_kernel(small_robot, cs, nh)
    assert (t.radius_cells, t.kz0, t.nz) == (R, kz0, nzr)
    for h in range(nh):
        np.testing.assert_array_equal(t.dense(h), dense[h])
        a, b = t.col_start[h], t.col_start[h + 1]
        for c in range(a, b):
            run = t.r[t.col_rs[c] : t.col_rs[c] + t.col_n[c]]
            assert run[0] > 0 and run[-1] > 0  # runs are trimmed
            assert t.col_m[c] == pytest.approx(run.sum())


@pytest.mark.parametrize("level", [1, 2, 3])
def test_coarse_block_masses_match_numpy(small_templates, level):
    t: RobotTemplates = small_templates
    side = 1 << level
    rng = np.random.default_rng(level)
    for h in rng.choice(t.n_headings, 5, replace=False):
        a, b = t.col_start[h], t.col_start[h + 1]
        di, dj, m = t.col_di[a:b].astype(int), t.col_dj[a:b].astype(int), t.col_m[a:b]
        for px in range(side):
            for py in range(side):
                want = {}
                for x, y, mm in zip(di, dj, m, strict=True):
                    key = ((px + x) // side, (py + y) // side)
                    want[key] = want.get(key, 0.0) + mm
                idx = t.c_base[level] + h * side * side + px * side + py
                e0, e1 = t.c_start[idx], t.c_start[idx + 1]
                got = {(int(t.c_ci[e]), int(t.c_cj[e])): float(t.c_m[e]) for e in range(e0, e1)}
                assert got.keys() == want.keys()
                for k in want:
                    assert got[k] == pytest.approx(want[k])
                assert all(v > 0 for v in got.values())


def test_heading_index_rounds_to_the_nearest_template():
    nh = 64
    for yaw in np.linspace(-10, 10, 97):
        assert K.heading_index(yaw, nh) == ref.heading_index(yaw, nh)
    assert K.heading_index(2 * math.pi - 1e-9, nh) == 0
    assert K.heading_index(-math.pi, nh) == 32


def test_voxel_file_round_trip(tmp_path, small_robot):
    cs = 0.05
    path = tmp_path / "robot.npz"
    small_robot.save(path, cs)
    loaded = RobotShape.load(path)
    a = small_robot.templates(cs, n_headings=1, levels=1)
    b = loaded.templates(cs, n_headings=1, levels=1)
    # heading 0 sampled from the saved voxels is the saved template (masses agree)
    assert b.col_m.sum() == pytest.approx(a.col_m.sum(), rel=1e-6)
    ma, mb = a.dense(0).sum(axis=2), b.dense(0).sum(axis=2)
    d = b.radius_cells - a.radius_cells
    assert d >= 0
    np.testing.assert_allclose(mb[d : mb.shape[0] - d, d : mb.shape[1] - d], ma, atol=1e-5)
    # rotated copies of a voxel robot keep its mass roughly
    c = loaded.templates(cs, n_headings=8, levels=1)
    for h in range(8):
        m = c.col_m[c.col_start[h] : c.col_start[h + 1]].sum()
        assert m == pytest.approx(a.col_m.sum(), rel=0.08)


def test_footprint_is_one_layer(small_robot):
    f = small_robot.footprint(0.05).templates(0.05, n_headings=4, levels=1)
    assert f.k_band == (0, 1)
    assert f.nz == 1


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(boxes=np.array([[0, 0, 0, 1, 1, np.nan, 1]])), "NaN"),
        (dict(boxes=np.array([[0, 0, 0, -1, 1, 1, 1]])), "max_corner"),
        (dict(boxes=np.array([[0, 0, 0, 1, 1, 1, 1.5]])), r"\(0, 1\]"),
        (dict(cylinders=np.array([[0, 0, 0, -0.1, 1, 1]])), "radius"),
        (dict(), "at least one"),
        (dict(voxels=np.zeros((2, 2, 2)), voxel_size=0.1), "empty"),
        (dict(voxels=np.ones((2, 2, 2)), voxel_size=0.0), "voxel_size"),
    ],
)
def test_bad_shapes_are_refused(kw, match):
    with pytest.raises(ValueError, match=match):
        RobotShape(**kw)


def test_bad_template_requests_are_refused(small_robot):
    with pytest.raises(ValueError, match="below the ground"):
        RobotShape(boxes=np.array([[0, 0, -0.1, 1, 1, 1, 1]])).templates(0.05)
    with pytest.raises(ValueError, match="cell_size"):
        small_robot.templates(float("nan"))
    with pytest.raises(ValueError, match="n_headings"):
        small_robot.templates(0.05, n_headings=0)
    # a denormal cell made the cell counts infinite: an OverflowError (found by tests/properties)
    with pytest.raises(ValueError, match="too large for cells"):
        small_robot.templates(2.2250738585e-313)
    with pytest.raises(ValueError, match="does not exist"):
        RobotShape.load("/nonexistent/robot.npz")
