"""The in-process pipeline on the synthetic office and on KITTI, and its commands."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from stereogrid.camera import open_source
from stereogrid.grid import EvidenceGrid, GridSpec
from stereogrid.pipeline import Mapper, PipelineConfig, PipelineError, map_pairs, score_map
from stereogrid.pipeline.grids import parse_grid
from stereogrid.runtime import recording
from tests.conftest import SHARED_DATA, require_pyoctomap

STEREOGRID = str(Path(sys.executable).with_name("stereogrid"))
KITTI = SHARED_DATA / "kitti_odom_a"


def run_cli(*args, timeout=240):
    result = subprocess.run([STEREOGRID, *args], capture_output=True, text=True, timeout=timeout)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return result


def last_json(stdout: str) -> dict:
    return json.loads(stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def small_office():
    return open_source("sim:office", seed=0, width=320, height=240, frames=4)


def test_mapper_builds_an_office_map_that_matches_the_ground_truth(small_office):
    cfg = PipelineConfig(grid="0.1")
    spec = parse_grid(cfg.grid, small_office, cfg)
    mapper = Mapper(small_office.rig, spec, cfg)
    run = map_pairs(mapper, small_office)
    assert len(run.steps) == 4
    ms = run.ms_per_pair()
    assert set(ms) >= {"rectify", "match", "triangulate", "grid", "total"}
    assert all(s["hypotheses"] > 200 for s in run.steps), run.steps
    counts = mapper.counts()
    assert counts["occupied"] > 200 and counts["free"] > 2 * counts["occupied"]
    occ, free, vis = small_office.scene.ground_truth_grid(spec.origin, spec.cell_size, spec.dims)
    c = mapper.classes()
    s = score_map(c == 1, c == -1, occ, free, vis)
    assert s["precision"] > 0.5, s
    assert s["free_acc"] > 0.95, s
    # a map of noise scores far worse: the scoring separates good maps from bad ones
    rng = np.random.default_rng(0)
    noise = rng.uniform(size=spec.dims) < (c == 1).mean()
    assert score_map(noise, c == -1, occ, free, vis)["precision"] < s["precision"] - 0.2


def test_mapper_with_true_poses_and_a_missing_pose(small_office):
    cfg = PipelineConfig(grid="0.1", poses="truth")
    spec = parse_grid(cfg.grid, small_office, cfg)
    mapper = Mapper(small_office.rig, spec, cfg)
    pair = small_office[0]
    step = mapper.add_pair(pair)
    np.testing.assert_allclose(step.T_world_rig, pair.T_world_rig_truth)
    assert not np.allclose(pair.T_world_rig_truth, pair.T_world_rig), "placement noise exists"
    pair.T_world_rig_truth = None
    with pytest.raises(PipelineError, match="no truth pose"):
        mapper.add_pair(pair)
    with pytest.raises(ValueError, match="poses"):
        Mapper(small_office.rig, spec, PipelineConfig(poses="guess"))


def test_stereogrid_map_writes_every_output(tmp_path):
    out = tmp_path / "map"
    result = run_cli(
        "map", "sim:office", "--frames", "3", "--width", "320", "--grid", "0.1",
        "--out", str(out), "--quiet",
    )  # fmt: skip
    assert "vs ground truth" in result.stdout and f"rerun {out / 'map.rrd'}" in result.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["pairs"] == 3
    assert summary["cells"]["occupied"] > 0
    assert 0 < summary["quality"]["f1"] <= 1
    assert summary["ms_per_pair"]["total"] > 0
    config = json.loads((out / "config.json").read_text())
    assert config["grid"]["cell_size"] == 0.1 and config["pipeline"]["rays"] == "thin"
    for name in ("slices_x.png", "slices_y.png", "slices_z.png", "occupied.ply"):
        assert (out / name).stat().st_size > 0, name
    grid = EvidenceGrid.load(out / "map.sggrid")
    assert grid.spec == GridSpec((0.0, 0.0, 0.0), 0.1, (60, 60, 20))
    assert grid.counts(0.51, 0.3) == summary["cells"]
    rrd = out / "map.rrd"
    assert recording.verify_rrd(rrd).returncode == 0
    ids, paths = recording.rrd_contents(rrd)
    assert len(ids) == 1
    for path in (
        "/world/rig", "/world/rig/left/image", "/world/rig/right/features", "/world/evidence",
        "/world/grid/occupied", "/stats/stereo/match_ms", "/stats/grid/grid_ms",
        "/stats/grid/occupied_cells",
    ):  # fmt: skip
        assert path in paths, f"{path} missing from {sorted(paths)}"


def test_stereogrid_map_refuses_a_bad_source_and_grid(tmp_path):
    for args, words in (
        (["map", "kitti:/no/such/folder"], "KITTI folder is missing"),
        (["map", "sim:office", "--grid", "huge"], "not a grid name"),
    ):
        result = subprocess.run(
            [STEREOGRID, *args, "--out", str(tmp_path / "x")],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert result.returncode == 2 and words in result.stderr, result.stderr


def test_eval_map_reports_ours_and_the_baseline(tmp_path):
    require_pyoctomap()
    result = run_cli("eval", "map", "--json", "--frames", "3", "--width", "320", "--seed", "1")
    r = last_json(result.stdout)
    for key in ("f1", "precision", "recall", "free_acc", "baseline_f1", "baseline_free_acc"):
        assert 0.0 < r[key] <= 1.0, (key, r)
    assert r["pairs"] == 3 and r["seed"] == 1 and r["poses"] == "odometry"
    assert r["carpet"] == "weak"
    assert r["f1_margin"] == pytest.approx(r["f1"] - r["baseline_f1"])


def test_bench_pipeline_in_process():
    result = run_cli("bench", "pipeline", "--json", "--no-bus", "--count", "2", "--kitti",
                     f"kitti:{KITTI}")  # fmt: skip
    r = last_json(result.stdout)
    assert r["sim_ms_per_pair"] > 0 and r["kitti_ms_per_pair"] > 0
    assert set(r["sim_stages_ms"]) == {"rectify", "match", "triangulate", "grid"}
    assert r["sim_ms_per_pair"] == pytest.approx(sum(r["sim_stages_ms"].values()), rel=0.3)


@pytest.mark.parametrize(
    ("flag", "value", "message"),
    [
        ("--rounds", "0", "--rounds: 0 is out of range: at least 1"),
        ("--interleaved-rounds", "-1", "--interleaved-rounds: -1 is out of range: at least 0"),
    ],
)
def test_bench_pipeline_refuses_bad_round_counts(flag, value, message):
    result = subprocess.run(
        [STEREOGRID, "bench", "pipeline", "--json", flag, value],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert result.returncode == 2
    assert message in result.stderr


@pytest.mark.timeout(400)
def test_eval_heldout_on_kitti_and_on_a_ros2_bag_of_its_frames(tmp_path):
    """The bag (tests/camera/test_ros2bag.py's: real ROS 2 messages, a mount that is not the
    identity, odometry on /odom) of KITTI's first 6 frames, evaluated at road scale on the same
    grid: the same held-out figures as the kitti: source's, to 0.01."""
    from tests.camera.test_ros2bag import LEFT, RIGHT, write_bag

    require_pyoctomap()
    assert KITTI.is_dir(), f"the shared KITTI sequence is missing at {KITTI}"
    src = open_source(f"kitti:{KITTI}")
    bag = write_bag(tmp_path / "bag", src.rig, [src[i] for i in range(6)])
    grid = "--grid=-20,-20,-3:0.2:200,120,35"
    common = ["eval", "heldout", "--json", "--poses", "odometry", "--every", "3", grid]
    k = last_json(run_cli(*common, f"kitti:{KITTI}", "--frames", "6").stdout)
    b = last_json(run_cli(*common, "--scale", "road",
                          f"ros2bag:{bag}?left={LEFT}&right={RIGHT}&odom=/odom").stdout)  # fmt: skip
    assert (b["mapped"], b["heldout"]) == (k["mapped"], k["heldout"]) == (4, 2)
    assert k["heldout_points"] > 10_000 and b["heldout_points"] > 10_000
    # the map explains the unseen frames: more of their points land on occupied cells than in
    # cells it calls empty
    assert k["heldout_hit"] > k["heldout_contradict"]
    assert 0 <= k["baseline_hit"] <= 1 and 0 <= k["baseline_contradict"] <= 1
    assert k["ms_per_frame"] > 0
    for name in ("heldout_hit", "heldout_contradict"):
        assert b[name] == pytest.approx(k[name], abs=0.01), (name, b[name], k[name])
