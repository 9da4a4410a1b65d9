"""The pipeline over the bus: camera, stereo and grid as processes on a loopback router build the
same map as the cores in one process; deploy/local.json5 runs the same settings."""

from __future__ import annotations

import numpy as np

from stereogrid.camera import open_source
from stereogrid.cli.demo import _grid_from_snapshot
from stereogrid.pipeline import Mapper, PipelineConfig, bus_run, map_pairs
from stereogrid.pipeline.grids import parse_grid
from stereogrid.runtime import graph
from tests.conftest import REPO


def test_the_services_build_the_in_process_map(tmp_path):
    cfg = PipelineConfig(grid="0.1")
    src = open_source("sim:office", seed=0, width=320, height=240, frames=3)
    spec = parse_grid(cfg.grid, src, cfg)
    # lock-step: each frame once the last is in the grid (every frame mapped, none dropped)
    configs = bus_run.node_configs(cfg, spec, src.rig, count=3, width=320, lockstep=True)
    configs["camera"]["source"] = "sim:office"
    run = bus_run.run_graph(tmp_path / "bus", configs, expected=3, recorder=False, timeout_s=200)
    logs = {p.name: p.read_text()[-1500:] for p in (tmp_path / "bus" / "run").glob("*.log")}
    assert run.sensings == 3, logs
    assert run.frames_published == 3
    assert len(run.latencies_ms) == 3 and all(0 < ms < 60_000 for ms in run.latencies_ms)
    assert run.statuses["camera"].metrics["pace_timeouts"] == 0, run.statuses["camera"]
    assert run.statuses["stereo"].dropped == 0
    assert set(run.exit_codes) == {"camera", "stereo", "grid"}
    assert all(code == 0 for code in run.exit_codes.values()), (run.exit_codes, logs)
    over_bus = _grid_from_snapshot(run.snapshot)
    assert over_bus.spec == spec and over_bus.updates == 3
    # the same frames through the same cores in this process (the first 3 of a 3-frame source)
    local = Mapper(src.rig, spec, cfg)
    map_pairs(local, src)
    a = over_bus.classify(cfg.thresholds.occupied, cfg.thresholds.free)
    b = local.classes()
    assert (b == 1).sum() > 100
    agree = float((a == b).mean())
    assert agree > 0.99, f"bus and in-process maps agree on {agree:.4f} of the cells"
    occ_a, occ_b = (a == 1), (b == 1)
    jaccard = (occ_a & occ_b).sum() / max((occ_a | occ_b).sum(), 1)
    assert jaccard > 0.8, f"occupied cells overlap {jaccard:.3f}"
    assert np.isfinite(run.latency_p50_ms)


def test_deploy_local_graph_runs_the_pipeline_settings():
    shipped = graph.load(REPO / "deploy" / "local.json5")
    assert graph.validate(shipped) == []
    src = open_source("sim:office", frames=1, width=64, height=48)
    cfg = PipelineConfig()
    spec = parse_grid(cfg.grid, src, cfg)
    full = open_source("sim:office", frames=1)
    expected = bus_run.node_configs(cfg, spec, full.rig)
    built = bus_run.local_graph("tcp/127.0.0.1:1", REPO / "out", expected)
    by_id = {s.id: s for s in shipped.services}
    # the mapping chain the pipeline builds, and the planner that follows its map
    assert set(by_id) == {s.id for s in built.services} | {"planner"}
    for service in built.services:
        got = by_id[service.id]
        assert got.inputs == service.inputs, service.id
        assert set(service.outputs) <= set(got.outputs), service.id
    grid = by_id["grid"].config
    assert (grid["origin"], grid["cell_size"], grid["dims"]) == (
        list(spec.origin),
        spec.cell_size,
        list(spec.dims),
    )
    assert grid["rays"] == cfg.rays
    assert grid["thresholds"] == {"occupied": cfg.thresholds.occupied, "free": cfg.thresholds.free}
    model = grid["model"]
    assert (
        abs(model["focal_px"] - full.rig.fx) < 1e-6 and model["baseline_m"] == full.rig.baseline_m
    )
    for key in ("beam_px", "disparity_sigma_px"):
        assert model[key] == getattr(cfg.model, key), key
    assert model["empty_log_odds"] == cfg.model.empty_log_odds
    stereo = by_id["stereo"].config["stereo"]
    assert stereo["interest"] == {
        "scheme": cfg.stereo.interest.scheme,
        "window": cfg.stereo.interest.window,
    }
    for key, value in stereo["correlator"].items():
        assert getattr(cfg.stereo.correlator, key) == value, key
    assert by_id["camera"].config["truth_grid_cell_m"] == spec.cell_size


def test_bench_pipeline_over_the_bus_measures_rounds_in_turn(tmp_path):
    """One round of each kind (every graph run costs its services' start-up: the bench's own
    several rounds and their medians are the same code over a list)."""
    from stereogrid.pipeline.runs import bench_pipeline

    r = bench_pipeline(
        None, count=2, bus_pairs=3, lock_rounds=1, interleaved_rounds=1, out=tmp_path / "bench"
    )
    assert len(r["bus_rounds"]) == 1
    (one,) = r["bus_rounds"]
    assert one["folded"] == one["published"] == one["samples"] == 3, one
    assert one["stereo_dropped"] == 0
    assert one["in_process_ms"] > 0 and 0 < one["bus_latency_p50_ms"] < 60_000
    # the services' p50s and the watcher's come from different clocks' views of few pairs:
    # no order between them, both positive
    assert 0 < one["bus_compute_ms"] < 60_000
    assert r["bus_latency_p50_ms"] == one["bus_latency_p50_ms"]  # the median of one
    # the round once more with each pair's evidence in one message
    assert r["evidence_parts"] == 4
    assert 0 < one["bus_latency_one_part_p50_ms"] < 60_000
    # the round against the in-process runs on either side of it (before it, and after)
    assert one["in_process_around_ms"] == 0.5 * (
        one["in_process_ms"] + r["bus_in_process_after_ms"]
    )
    assert one["overhead_fraction"] == one["bus_latency_p50_ms"] / one["in_process_around_ms"] - 1.0
    assert r["bus_overhead_lockstep_fraction"] == one["overhead_fraction"]
    # interleaved: every pair over the bus, then the same pair in process, the round whole
    inter = r["bus_interleaved_rounds"]
    assert len(inter) == 1 and inter[0]["pairs"] == 3, inter
    assert inter[0]["in_process_p50_ms"] > 0 and inter[0]["bus_latency_p50_ms"] > 0
    assert r["bus_overhead_fraction"] == r["bus_overhead_interleaved_fraction"]
    assert -1.0 < r["bus_overhead_fraction"] < 10.0
    assert r["bus_overhead_medians_fraction"] == (
        (r["bus_latency_p50_ms"] - r["bus_in_process_ms"]) / r["bus_in_process_ms"]
    )
    # flood: the camera loops the three files four times; stereo drops what queued up
    assert 0 < r["bus_flood_pairs_folded"] <= 12
    assert r["bus_flood_pairs_folded"] + r["bus_flood_stereo_dropped"] == 12
    assert r["bus_paced_latency_p50_ms"] > 0 and r["sim_paced_ms_per_pair"] > 0


def test_a_raw_rig_maps_to_the_same_grid_over_the_bus(tmp_path):
    """A raw (fisheye, unrectified) rig: the camera publishes its raw calibration, the stereo node
    rectifies with Rectifier.from_rig of the decoded rig, as Mapper does in process."""
    from stereogrid.messages.calibration import calibration_to_msg, msg_to_calibration
    from stereogrid.stereo import Rectifier

    cfg = PipelineConfig(grid="0.1")
    spec_src = "sim:office_fisheye"
    src = open_source(spec_src, seed=0, width=320, height=240, frames=3)
    assert not src.rig.rectified and not src.rig.images_rectified
    # the rig the node decodes rectifies as the one in process does (the rotations cross as
    # quaternions, so the maps agree to float32 rounding, not bit for bit)
    decoded = msg_to_calibration(calibration_to_msg(src.rig))
    here, there = Rectifier.from_rig(src.rig), Rectifier.from_rig(decoded)
    for side in (0, 1):
        for a, b in zip(here.maps[side], there.maps[side], strict=True):
            np.testing.assert_allclose(a, b, atol=1e-3)
    spec = parse_grid(cfg.grid, src, cfg)
    configs = bus_run.node_configs(cfg, spec, src.rig, count=3, width=320, lockstep=True)
    configs["camera"]["source"] = spec_src
    run = bus_run.run_graph(tmp_path / "bus", configs, expected=3, recorder=False, timeout_s=200)
    logs = {p.name: p.read_text()[-1500:] for p in (tmp_path / "bus" / "run").glob("*.log")}
    assert run.sensings == 3, logs
    assert all(code == 0 for code in run.exit_codes.values()), (run.exit_codes, logs)
    over_bus = _grid_from_snapshot(run.snapshot)
    local = Mapper(src.rig, spec, cfg)
    map_pairs(local, src)
    a = over_bus.classify(cfg.thresholds.occupied, cfg.thresholds.free)
    b = local.classes()
    assert (b == 1).sum() > 100
    # the evidence itself (int16 units) may differ where a rounding of the maps moves a match;
    # the classes are required equal, the evidence within a few cells
    assert np.array_equal(a, b), f"{int((a != b).sum())} of {a.size} cells classed apart"
    differ = int((over_bus.data != local.grid.data).sum())
    assert differ <= 0.001 * a.size, f"{differ} cells hold other evidence"
