"""The sparse grid on real evidence: the same int16 evidence as the dense grid in every cell, on
the office sim's ground-truth stereo rays (fat and thin, with and without forgetting) and on
KITTI pairs through the whole stereo pipeline."""

from __future__ import annotations

import numpy as np
import pytest

from stereogrid import camera
from stereogrid.grid import EvidenceGrid, Forgetting, GridSpec, SensorModel
from stereogrid.grid.sparse import SparseEvidenceGrid
from tests.conftest import SHARED_DATA

from .test_forgetting_sim import view

KITTI = SHARED_DATA / "kitti_odom_a"
OFFICE = GridSpec((0.0, 0.0, 0.0), 0.05, (120, 120, 40))


@pytest.mark.parametrize(
    "forgetting",
    [Forgetting(), Forgetting(enabled=True, per_sensing=0.2, unsensed=0.02)],
    ids=["batch", "forgetting"],
)
def test_office_sim_evidence_is_identical(forgetting):
    src = camera.open_source("sim:office", width=160, height=120)
    scene = src.scene_at(0)
    model = SensorModel(focal_px=src.rig.fx, baseline_m=src.rig.baseline_m, window_px=7)
    dense = EvidenceGrid(OFFICE, forgetting=Forgetting(**vars(forgetting)))
    sparse = SparseEvidenceGrid(OFFICE, forgetting=Forgetting(**vars(forgetting)))
    rng = np.random.default_rng(0)
    poses = range(0, len(src), max(1, len(src) // 6))
    for n, i in enumerate(poses):
        lo, ro, p, d = view(src, scene, i)
        w = rng.uniform(0.2, 1.0, len(p))
        rays = "fat" if n % 2 == 0 else "thin"
        for g in (dense, sparse):
            g.insert_stereo(lo, ro, p, w, d, model, rays=rays)
            g.insert_points(lo, p[::3])
    got = sparse.to_dense()
    assert (got > 0).sum() > 2000 and (got < 0).sum() > 20000
    np.testing.assert_array_equal(got, dense.data)
    assert sparse.counts() == dense.counts()
    # a room seen all round fills most of its bricks (the dense grid stays for rooms): the
    # sparse grid costs about the box, its hash and the edge bricks' cells past the box
    assert sparse.memory_bytes < 1.25 * dense.memory_bytes


def test_kitti_pairs_through_the_pipeline_are_identical():
    if not KITTI.exists():
        pytest.fail(f"KITTI data missing at {KITTI} (see ../shared/data/README)")
    from stereogrid.pipeline import Mapper, PipelineConfig
    from stereogrid.pipeline.grids import parse_grid

    source = camera.open_source(f"kitti:{KITTI}")
    cfg = PipelineConfig(grid="0.1")
    spec = parse_grid(cfg.grid, source, cfg)
    mapper = Mapper(source.rig, spec, cfg)
    sparse = SparseEvidenceGrid(spec)
    n = 0
    for pair in source:
        if n == 2:
            break
        step = mapper.add_pair(pair)
        ev = step.evidence
        sparse.insert_stereo(
            ev.left_origin, ev.right_origin, ev.endpoints, np.clip(ev.weight, 0.0, 1.0),
            ev.disparity, mapper.model, rays=cfg.rays,
        )  # fmt: skip
        n += 1
    assert n == 2
    dense = mapper.grid
    assert (dense.data != 0).sum() > 10000
    np.testing.assert_array_equal(sparse.to_dense(), dense.data)
    assert sparse.memory_bytes < dense.memory_bytes / 4, (sparse.memory_bytes, dense.memory_bytes)
