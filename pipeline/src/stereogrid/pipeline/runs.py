"""The measured runs behind `eval map`, `eval heldout` and `bench pipeline`."""

from __future__ import annotations

import contextlib
import dataclasses
import time
from pathlib import Path

import cv2
import numpy as np

from stereogrid.pipeline.config import PipelineConfig, defaults_for
from stereogrid.pipeline.core import STAGES, Mapper, map_pairs, pose_of, warm_up
from stereogrid.pipeline.evaluate import (
    baseline_map,
    heldout_scores,
    score_map,
    sgbm_matcher,
    sgbm_points,
)
from stereogrid.pipeline.grids import parse_grid
from stereogrid.stereo import search_range


def eval_map(seed: int = 0, poses: str = "odometry", config: PipelineConfig | None = None,
             frames: int = 0, width: int = 0, carpet: str = "weak") -> dict:  # fmt: skip
    """Our map and the SGBM + OctoMap map of the synthetic office against its exact ground truth
    (carpet: the office floor, the sim's option)."""
    from stereogrid.camera import open_source

    config = dataclasses.replace(config or PipelineConfig(), poses=poses)
    options = {"carpet": carpet}
    if frames:
        options["frames"] = frames
    if width:
        options.update(width=width, height=width * 3 // 4)
    source = open_source("sim:office", seed=seed, **options)
    spec = parse_grid(config.grid, source, config)
    pairs = list(source)
    warm_up()
    t0 = time.perf_counter()
    mapper = Mapper(source.rig, spec, config)
    run = map_pairs(mapper, pairs)
    ours_s = time.perf_counter() - t0
    occ, free, vis = source.scene.ground_truth_grid(spec.origin, spec.cell_size, spec.dims)
    c = mapper.classes()
    ours = score_map(c == 1, c == -1, occ, free, vis)
    t1 = time.perf_counter()
    base, base_ms = baseline_map(
        pairs,
        source.rig,
        spec,
        [pose_of(p, poses) for p in pairs],
        search_range(source.rig, config.stereo),
        config.model.max_range_m,
    )
    bc = base.classes()
    baseline = score_map(bc == 1, bc == -1, occ, free, vis)
    base_s = time.perf_counter() - t1
    return {
        "scene": "office",
        "seed": seed,
        "poses": poses,
        "carpet": carpet,
        "pairs": len(pairs),
        "grid": spec.to_dict(),
        "f1": ours["f1"],
        "precision": ours["precision"],
        "recall": ours["recall"],
        "free_acc": ours["free_acc"],
        "free_coverage": ours["free_coverage"],
        "occupied_cells": ours["occupied_cells"],
        "truth_occupied_cells": ours["truth_occupied_cells"],
        "baseline": "opencv_sgbm+octomap_insertPointCloud",
        "baseline_f1": baseline["f1"],
        "baseline_precision": baseline["precision"],
        "baseline_recall": baseline["recall"],
        "baseline_free_acc": baseline["free_acc"],
        "baseline_free_coverage": baseline["free_coverage"],
        "baseline_occupied_cells": baseline["occupied_cells"],
        "f1_margin": ours["f1"] - baseline["f1"],
        "goal_f1_margin": 0.05,
        "goal_met": bool(ours["f1"] >= baseline["f1"] + 0.05),
        "ms_per_pair": run.ms_per_pair(),
        "baseline_ms_per_pair": base_ms,
        "ours_s": ours_s,
        "baseline_s": base_s,
    }


def eval_heldout(source_spec: str, config: PipelineConfig | None = None, every: int = 5,
                 frames: int = 0) -> dict:  # fmt: skip
    """Leave every `every`-th frame out of the map; score SGBM points of those frames against our
    map and against the SGBM + OctoMap map of the other frames."""
    from stereogrid.camera import open_source

    config = config or dataclasses.replace(defaults_for(source_spec), poses="truth")
    source = open_source(source_spec)
    n = len(source) if not frames else min(frames, len(source))
    pairs = [source[i] for i in range(n)]
    spec = parse_grid(config.grid, source, config)
    held = [p for p in pairs if p.index % every == 0]
    mapped = [p for p in pairs if p.index % every != 0]
    if not held or not mapped:
        raise ValueError(f"{source_spec}: {n} frames leave nothing to hold out every {every}")
    warm_up()
    mapper = Mapper(source.rig, spec, config)
    run = map_pairs(mapper, mapped)
    d_range = search_range(source.rig, config.stereo)
    max_range = config.model.max_range_m
    base, base_ms = baseline_map(
        mapped, source.rig, spec, [pose_of(p, config.poses) for p in mapped], d_range, max_range
    )
    matcher = sgbm_matcher(d_range)
    points = [
        sgbm_points(matcher, p.left, p.right, source.rig, pose_of(p, config.poses), max_range)[0]
        for p in held
    ]
    pts = np.concatenate(points) if points else np.zeros((0, 3))
    ours = heldout_scores(pts, mapper.classes(), spec)
    theirs = heldout_scores(pts, base.classes(), spec)
    ms = run.ms_per_pair()
    return {
        "source": source_spec,
        "frames": n,
        "mapped": len(mapped),
        "heldout": len(held),
        "grid": spec.to_dict(),
        "heldout_hit": ours["hit"],
        "heldout_contradict": ours["contradict"],
        "heldout_points": ours["points"],
        "baseline_hit": theirs["hit"],
        "baseline_contradict": theirs["contradict"],
        "ms_per_frame": ms.get("total", 0.0),
        "ms_per_frame_stages": {k: v for k, v in ms.items() if k in STAGES},
        "baseline_ms_per_frame": base_ms["sgbm_ms"] + base_ms["octomap_ms"],
        "cells": mapper.counts(),
    }


def _one_core():
    """Pin OpenCV and numba to one thread for the in-process figures; return a restore function."""
    import numba

    cv_threads = cv2.getNumThreads()
    nb_threads = numba.get_num_threads()
    cv2.setNumThreads(1)
    numba.set_num_threads(1)

    def restore():
        cv2.setNumThreads(cv_threads)
        numba.set_num_threads(nb_threads)

    return restore


def time_in_process(
    source, config: PipelineConfig, count: int, repeat: int = 1, rate_hz: float = 0.0, spec=None
) -> dict:
    """Median ms per pair of each stage over `count` pairs, one core; the pairs are read (or
    rendered) first, and that time is reported apart as `source`. rate_hz > 0 paces the pairs
    as a camera at that rate would (the core idles between them, as the services do). spec: the
    grid (default: config.grid for this source)."""
    t0 = time.perf_counter()
    pairs = [source[i] for i in range(min(count, len(source)))]
    source_ms = (time.perf_counter() - t0) * 1e3 / max(1, len(pairs))
    if spec is None:
        spec = parse_grid(config.grid, source, config)
    restore = _one_core()
    try:
        best = None
        for _ in range(repeat):
            mapper = Mapper(source.rig, spec, config)
            run = map_pairs(mapper, _paced(pairs, rate_hz))
            ms = run.ms_per_pair()
            if best is None or ms["total"] < best["total"]:
                best = ms
    finally:
        restore()
    best["source"] = source_ms
    return {**best, "pairs": len(pairs), "size": [source.rig.width, source.rig.height]}


def _paced(pairs, rate_hz: float):
    """The pairs, each handed out no sooner than 1 / rate_hz after the one before."""
    next_due = time.monotonic()
    for pair in pairs:
        if rate_hz > 0:
            time.sleep(max(0.0, next_due - time.monotonic()))
            next_due = time.monotonic() + 1.0 / rate_hz
        yield pair


def interleaved_round(
    files, config: PipelineConfig, spec, configs: dict, n: int, out: Path
) -> dict:
    """One graph run in which every pair goes over the bus and then, while the services wait, the
    same pair through the same cores in this process: the camera is paced by this process, which
    passes each grid update on once it has mapped that pair itself. Bus and in-process pair i
    (the i-th update, in the order both saw them) are the same images, timed milliseconds apart,
    so a slow spell of the machine falls on both. Returns both timings per pair and the median
    ratio (bus latency / in-process ms) minus 1."""
    import queue
    import threading

    from stereogrid.pipeline import bus_run
    from stereogrid.runtime import keys
    from stereogrid.runtime.bus import Publisher, Subscriber
    from stereogrid.v1 import grid_pb2

    pairs = [files[i] for i in range(min(n, len(files)))]
    pace = keys.topic(bus_run.ROBOT, "bench", "pace")
    configs = {**configs, "camera": {**configs["camera"], "pace_topic": pace}}
    in_ms: list[float] = []
    failed: list[BaseException] = []

    def attach(session):
        updates: queue.Queue = queue.Queue()
        done = threading.Event()
        pub = Publisher(session, pace, grid_pb2.GridUpdate)
        sub = Subscriber(
            session, keys.topic(bus_run.ROBOT, "grid", "updates"), grid_pb2.GridUpdate,
            callback=lambda item: updates.put(item.message),
        )  # fmt: skip

        def work() -> None:
            restore = _one_core()
            try:
                mapper = Mapper(files.rig, spec, config)
                while not done.is_set():
                    try:
                        update = updates.get(timeout=0.05)
                    except queue.Empty:
                        continue
                    if len(in_ms) < len(pairs):
                        in_ms.append(mapper.add_pair(pairs[len(in_ms)]).total_ms)
                    pub.put(update)  # the camera's go-ahead for the next frame
            except BaseException as exc:  # reported by the round, not lost on this thread
                failed.append(exc)
            finally:
                restore()

        worker = threading.Thread(target=work, name="bench-interleave", daemon=True)
        worker.start()

        def detach() -> None:
            done.set()
            worker.join(30)
            for endpoint in (sub, pub):
                # the session may be gone already (a failed run)
                with contextlib.suppress(Exception):
                    endpoint.close()

        return detach

    run = bus_run.run_graph(
        out, configs, expected=len(pairs), recorder=False, rerun=False, attach=attach
    )
    if failed:
        raise failed[0]
    lat = list(run.latencies_ms)
    m = min(len(lat), len(in_ms))
    ratios = [lat[i] / in_ms[i] for i in range(m)]
    return {
        "pairs": m,
        "bus_latency_p50_ms": float(np.median(lat)) if lat else float("nan"),
        "in_process_p50_ms": float(np.median(in_ms)) if in_ms else float("nan"),
        "overhead_fraction": float(np.median(ratios)) - 1.0 if ratios else float("nan"),
        "latencies_ms": lat[:m],
        "in_process_ms": in_ms[:m],
    }


def bench_pipeline(kitti: str | None, bus: bool = True, count: int = 10, bus_pairs: int = 20,
                   out: Path = Path("out/bench_pipeline"), lock_rounds: int = 5,
                   progress: bool = True, compare_one_part: bool = True,
                   interleaved_rounds: int = 3) -> dict:  # fmt: skip
    from tqdm import tqdm

    from stereogrid.camera import open_source

    phases = 1 + bool(kitti) + (max(1, lock_rounds) + max(0, interleaved_rounds) + 2 if bus else 0)
    bar = tqdm(total=phases, desc="bench pipeline", unit="phase", disable=not progress)

    def phase(name: str) -> None:
        bar.set_postfix_str(name)

    warm_up()
    result: dict = {}
    office = open_source("sim:office", seed=0)
    sim_cfg = PipelineConfig()
    phase("office in process")
    sim = time_in_process(office, sim_cfg, count, repeat=2)
    bar.update()
    result["sim_ms_per_pair"] = sim["total"]
    result["sim_stages_ms"] = {k: sim[k] for k in STAGES}
    result["sim_render_ms_per_pair"] = sim.get("source")
    result["goal_sim_ms_per_pair"] = 50.0
    if kitti:
        phase("kitti in process")
        src = open_source(kitti)
        k = time_in_process(src, defaults_for(kitti), count)
        bar.update()
        result["kitti_ms_per_pair"] = k["total"]
        result["kitti_stages_ms"] = {s: k[s] for s in STAGES}
        result["kitti_pairs_per_s"] = 1000.0 / k["total"] if k["total"] > 0 else 0.0
        result["goal_kitti_pairs_per_s"] = 10.0
    if bus:
        from stereogrid.camera import write_folder
        from stereogrid.pipeline import bus_run

        # the camera serves the office from files, so that the rate measured is the pipeline's,
        # not the renderer's; no rerun logging (the in-process figures have none either)
        folder = out / "office_folder"
        if not (folder / "rig.yaml").exists():
            write_folder(office, folder)
        spec = parse_grid(sim_cfg.grid, office, sim_cfg)
        n = min(bus_pairs, len(office))
        src = f"folder:{folder}"
        files = open_source(src)  # the same pairs as the camera's, read in 3 ms instead of 300
        files.truth = False
        # Lock-step: each frame goes out once the grid's update for the one before it is out, so
        # the services map pairs back to back, as the in-process figure does: the latency from
        # frame published to grid updated, against that figure, is what the bus costs. Snapshots
        # at the grid node's default period (1 s), as a live graph runs. The load on this VM
        # drifts by a quarter within minutes, so the two are measured in turn (in process before
        # each bus round and after the last) and compared as medians.
        step = bus_run.node_configs(
            sim_cfg, spec, office.rig, source=src, count=n, lockstep=True, snapshot_period_s=1.0
        )

        def in_process_ms() -> float:  # the same pairs as a bus round
            return time_in_process(files, sim_cfg, n, spec=spec)["total"]

        rounds = []
        for i in range(max(1, lock_rounds)):
            phase(f"lock-step round {i + 1} of {max(1, lock_rounds)}")
            before = in_process_ms()
            lock = bus_run.run_graph(
                out / "lockstep", step, expected=n, recorder=False, rerun=False
            )
            # the services' own compute per pair (received -> done, p50, from their NodeStatus)
            compute = [
                lock.statuses[s].latency_ms_p50 for s in ("stereo", "grid") if s in lock.statuses
            ]
            stereo = lock.statuses.get("stereo")
            # The same round with each pair's evidence in one message: what the parts save.
            whole = None
            if compare_one_part:
                one = {**step, "stereo": {**step["stereo"], "evidence_parts": 1}}
                whole = bus_run.run_graph(
                    out / "lockstep_one_part", one, expected=n, recorder=False, rerun=False
                )
            rounds.append(
                {
                    "in_process_ms": before,
                    "bus_latency_p50_ms": lock.latency_p50_ms,
                    "bus_compute_ms": sum(compute) if len(compute) == 2 else float("nan"),
                    "bus_pairs_per_s": lock.pairs_per_s,
                    "samples": len(lock.latencies_ms),
                    "folded": lock.sensings,
                    "published": lock.frames_published,
                    "stereo_dropped": int(stereo.dropped) if stereo is not None else 0,
                    "bus_latency_one_part_p50_ms": (
                        whole.latency_p50_ms if whole is not None else float("nan")
                    ),
                }
            )
            bar.update()
        after = in_process_ms()
        # Each round against the in-process runs on either side of it (the one before it and the
        # one before the next round, or after the last): a slow spell of the machine that falls
        # on one round and its neighbours then cancels, where the medians of each keep it.
        around = [r["in_process_ms"] for r in rounds[1:]] + [after]
        for r, next_ms in zip(rounds, around, strict=True):
            r["in_process_around_ms"] = 0.5 * (r["in_process_ms"] + next_ms)
            r["overhead_fraction"] = r["bus_latency_p50_ms"] / r["in_process_around_ms"] - 1.0

        def median(key: str) -> float:
            return float(np.median([r[key] for r in rounds]))

        in_process = float(np.median([r["in_process_ms"] for r in rounds] + [after]))
        result["bus_rounds"] = rounds
        result["bus_in_process_ms"] = in_process
        result["bus_in_process_after_ms"] = after
        result["bus_latency_p50_ms"] = median("bus_latency_p50_ms")
        from stereogrid.stereo.config import StereoNodeConfig

        result["evidence_parts"] = StereoNodeConfig().evidence_parts  # the graph runs the default
        result["bus_latency_one_part_p50_ms"] = median("bus_latency_one_part_p50_ms")
        result["bus_overhead_one_part_fraction"] = (
            result["bus_latency_one_part_p50_ms"] - in_process
        ) / in_process
        result["bus_overhead_ms"] = result["bus_latency_p50_ms"] - in_process
        # the lock-step rounds' overhead: the median of the rounds' own (each against its
        # neighbouring in-process runs); and the medians' (the goal's figure until 2026-12-13)
        result["bus_overhead_lockstep_fraction"] = median("overhead_fraction")
        result["bus_overhead_medians_fraction"] = result["bus_overhead_ms"] / in_process
        # Interleaved: each pair over the bus, then the same pair in process, ms apart.
        # Minutes-long slow spells of this VM swing the lock-step figures by ±20 %; here they
        # fall on both sides of each ratio. The goal's figure: the median over every pair.
        inter = []
        for i in range(max(0, interleaved_rounds)):
            phase(f"interleaved round {i + 1} of {interleaved_rounds}")
            inter.append(interleaved_round(files, sim_cfg, spec, step, n, out / "interleaved"))
            bar.update()
        if inter:
            lat = [x for r in inter for x in r["latencies_ms"]]
            own = [x for r in inter for x in r["in_process_ms"]]
            ratios = [a / b for a, b in zip(lat, own, strict=True)]
            result["bus_interleaved_rounds"] = [
                {k: v for k, v in r.items() if k not in ("latencies_ms", "in_process_ms")}
                for r in inter
            ]
            result["bus_interleaved_latency_p50_ms"] = float(np.median(lat))
            result["bus_interleaved_in_process_p50_ms"] = float(np.median(own))
            result["bus_overhead_interleaved_fraction"] = float(np.median(ratios)) - 1.0
            result["bus_overhead_fraction"] = result["bus_overhead_interleaved_fraction"]
        else:
            result["bus_overhead_fraction"] = result["bus_overhead_lockstep_fraction"]
        result["bus_pairs_per_s"] = median("bus_pairs_per_s")
        result["bus_latency_samples"] = sum(r["samples"] for r in rounds)
        result["bus_pairs_folded"] = sum(r["folded"] for r in rounds)
        result["bus_pairs_published"] = sum(r["published"] for r in rounds)
        result["bus_stereo_dropped"] = sum(r["stereo_dropped"] for r in rounds)
        # ... and its parts: the services' compute, and the rest (delivery, queues, wake-ups)
        result["bus_compute_ms"] = median("bus_compute_ms")
        result["bus_transport_ms"] = result["bus_latency_p50_ms"] - result["bus_compute_ms"]
        result["bus_transport_fraction"] = result["bus_transport_ms"] / result["bus_compute_ms"]
        # A camera that publishes as fast as it reads: stereo takes the newest frame and drops
        # what queued up behind it, and stereo and grid overlap on the two cores.
        # The camera loops over the files, so that enough pairs fold in for a rate.
        phase("flood")
        flood = bus_run.node_configs(
            sim_cfg, spec, office.rig, source=src, rate_hz=0.0, count=4 * n
        )
        flood["camera"]["loop"] = True
        flood["stereo"]["in_order"] = False  # a live robot's stereo: the newest frame first
        rate = bus_run.run_graph(
            out / "flood", flood, expected=4 * n, recorder=False, rerun=False, idle_s=2.0
        )
        result["bus_flood_pairs_per_s"] = rate.pairs_per_s
        result["bus_flood_pairs_folded"] = rate.sensings
        st = rate.statuses.get("stereo")
        result["bus_flood_stereo_dropped"] = int(st.dropped) if st is not None else None
        bar.update()
        # A camera at 2 Hz: the services idle between pairs, and on this VM a core that idles
        # computes each pair slower (caches, with or without a bus), so that latency is set
        # beside the same pipeline in process at the same pace.
        phase("2 Hz camera")
        paced = bus_run.node_configs(sim_cfg, spec, office.rig, source=src, rate_hz=2.0, count=n)
        lat = bus_run.run_graph(out / "paced", paced, expected=n, recorder=False, rerun=False)
        result["bus_paced_latency_p50_ms"] = lat.latency_p50_ms
        # the same frames to their snapshot's arrival (zstd of the whole grid, every 50 ms at most)
        result["bus_paced_snapshot_latency_p50_ms"] = lat.snapshot_latency_p50_ms
        paced_in = time_in_process(files, sim_cfg, n, rate_hz=2.0, spec=spec)
        result["sim_paced_ms_per_pair"] = paced_in["total"]
        result["bus_overhead_vs_paced_fraction"] = (
            result["bus_paced_latency_p50_ms"] - paced_in["total"]
        ) / paced_in["total"]
        result["goal_bus_overhead_fraction"] = 0.10
        bar.update()
    bar.close()
    return result
