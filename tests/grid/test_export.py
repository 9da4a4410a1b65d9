"""Exports: slice montages with metre ticks, coloured PLY with spotlights, OctoMap .bt read back;
the CLI commands that write them; rerun views of the grid."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from stereogrid import simd
from stereogrid.grid import EvidenceGrid, GridSpec, export

SPEC = GridSpec((0.0, -1.0, 0.0), 0.05, (40, 40, 20))


def scene() -> EvidenceGrid:
    g = EvidenceGrid(SPEC)
    rng = np.random.default_rng(0)
    o = np.array([0.1, 0.0, 0.5])
    wall = np.stack(
        [np.full(4000, 1.62), rng.uniform(-0.9, 0.9, 4000), rng.uniform(0.05, 0.95, 4000)], 1
    )
    for _ in range(3):
        g.insert_points(o, wall)
    return g


def test_slice_images_and_montage():
    g = scene()
    img = export.slice_image(g, 2, 10)
    assert img.shape == (40, 40) and img.dtype == np.uint8
    # z slice: x runs right, y up. The wall (x index 32) is a bright column, free space dark.
    assert img[:, 32].mean() > 200 and img[20, 10] < 60 and img[20, 38] == 128
    m = export.slice_montage(g, 2, scale=2)
    assert m.ndim == 2 and m.shape[0] > 80 and m.shape[1] > 4 * 80
    assert (m == 0).any() and (m == 255).any()  # tick labels and margins


def test_ply_with_spotlights(tmp_path):
    g = scene()
    boxes = [
        export.Spotlight.from_dict(
            {"name": "left", "min": [1.5, -1, 0], "max": [1.7, 0, 1], "color": [255, 0, 0]}
        )
    ]
    n = export.export_ply(g, tmp_path / "occ.ply", 0.7, boxes)
    xyz, rgb = export.read_ply(tmp_path / "occ.ply")
    cells, _ = g.occupied_cells(0.7)
    assert n == len(cells) == len(xyz) > 300
    np.testing.assert_allclose(
        np.sort(xyz[:, 0]), np.sort(SPEC.cell_to_world(cells)[:, 0]), atol=1e-6
    )
    red = (rgb == [255, 0, 0]).all(axis=1)
    assert red.any() and (~red).any()
    assert (xyz[red, 1] <= 0).all() and (xyz[~red, 1] > 0).all()


def test_octomap_export_reads_back(tmp_path):
    g = scene()
    counts = export.export_octomap(g, tmp_path / "g.bt")
    tree = export.read_octomap(tmp_path / "g.bt")
    assert tree.getResolution() == SPEC.cell_size
    cls = g.classify()
    assert counts == {"occupied": int((cls == 1).sum()), "free": int((cls == -1).sum())}
    occ = SPEC.cell_to_world(np.argwhere(cls == 1))
    free = SPEC.cell_to_world(np.argwhere(cls == -1))
    for p in occ[::37]:
        assert tree.isNodeOccupied(tree.search(p))
    for p in free[::211]:
        assert not tree.isNodeOccupied(tree.search(p))


def stereogrid(*args, cwd=None):
    exe = Path(sys.executable).with_name("stereogrid")
    return subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=240, cwd=cwd)


def test_cli_export_and_model_picture(tmp_path):
    g = scene()
    g.save(tmp_path / "g.sggrid")
    (tmp_path / "spots.json5").write_text(
        "{spotlights: [{name: 'wall', min: [1.5, -1, 0], max: [1.7, 1, 1], color: [0, 255, 0]}]}"
    )
    r = stereogrid("grid-export", str(tmp_path / "g.sggrid"), "--out", str(tmp_path / "x"),
                   "--spotlights", str(tmp_path / "spots.json5"))  # fmt: skip
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout.strip().splitlines()[-1])
    assert report["ply_points"] == report["occupied"] > 300
    for name in ("slices_x.png", "slices_y.png", "slices_z.png", "occupied.ply", "grid.bt"):
        assert (tmp_path / "x" / name).stat().st_size > 100
    assert cv2.imread(str(tmp_path / "x" / "slices_z.png")) is not None
    _, rgb = export.read_ply(tmp_path / "x" / "occupied.ply")
    assert (rgb == [0, 255, 0]).all(axis=1).mean() > 0.9
    (tmp_path / "bad.sggrid").write_bytes(b"SGGRID 1\n garbage")
    r = stereogrid("grid-export", str(tmp_path / "bad.sggrid"), "--out", str(tmp_path / "y"))
    assert r.returncode == 1 and "truncated" in r.stderr
    r = stereogrid("grid-model", "--out", str(tmp_path / "model.png"))
    assert r.returncode == 0, r.stderr
    pic = cv2.imread(str(tmp_path / "model.png"), cv2.IMREAD_GRAYSCALE)
    assert pic.shape[1] > pic.shape[0] and pic.min() < 100 and pic.max() > 200


def test_rerun_views_of_the_grid(tmp_path):
    from stereogrid.grid.config import GridNodeConfig
    from stereogrid.grid.node import GridNode
    from stereogrid.runtime import recording
    from stereogrid.runtime.node import NodeConfig
    from stereogrid.runtime.recording import RecordingConfig

    cfg = GridNodeConfig(origin=list(SPEC.origin), cell_size=SPEC.cell_size, dims=list(SPEC.dims))
    node = GridNode(NodeConfig(), cfg)
    node.grid = scene()
    rrd = tmp_path / "grid.rrd"
    node.rec = recording.open_recording(RecordingConfig(sink="file", path=str(rrd)))
    node._log_model_picture()
    node._log_rerun()
    node.rec.flush()
    node.rec.disconnect()
    assert node.metrics["occupied_cells"] > 300
    assert recording.verify_rrd(rrd).returncode == 0
    printed = subprocess.run(
        [recording.rerun_cli(), "rrd", "print", str(rrd)],
        capture_output=True,
        text=True,
        timeout=60,
    ).stdout
    for path in (
        "world/grid/occupied",
        "world/grid/slices/z",
        "world/grid/sensor_model",
        "stats/grid/occupied_cells",
    ):
        assert path in printed, printed[:2000]


def test_bench_rays_prints_the_issue_keys():
    r = stereogrid(
        "bench", "rays", "--json", "--rays", "3000", "--rays-large", "6000", "--reps", "1"
    )
    assert r.returncode == 0, r.stderr
    result = json.loads(r.stdout.strip().splitlines()[-1])
    keys = ["rays", "cells_per_ray", "our_thin_rays_per_s", "our_fat_rays_per_s",
            "octomap_rays_per_s", "thin_speedup", "fat_speedup", "bytes_per_cell"]  # fmt: skip
    for key in keys:
        assert result[key] > 0 and result[key + "_200k"] > 0, key
    assert result["rays"] == 3000 and result["rays_200k"] == 6000 and result["threads"] == 1
    assert result["bytes_per_cell"] == 2.0 and result["parallel_identical"] is True
    assert result["thin_speedup"] == pytest.approx(
        result["our_thin_rays_per_s"] / result["octomap_rays_per_s"], rel=0.01
    )
    assert result["example_grids_mib"]["report_office"] == 8.0
    # which kernels ran, on what (the same environment as this process's)
    assert result["simd"] == simd.path() and result["cpu"] == simd.cpu()


def test_bench_rays_refuses_bad_counts():
    r = stereogrid("bench", "rays", "--json", "--rays", "3000", "--rays-large", "50")
    assert r.returncode == 2
    assert "rays_large >= 100" in r.stderr and "Traceback" not in r.stderr
