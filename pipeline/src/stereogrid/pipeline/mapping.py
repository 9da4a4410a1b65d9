"""`stereogrid map SOURCE`: a whole source mapped in one process, with its outputs.

Writes into the output folder: map.sggrid (the grid checkpoint), slices_{x,y,z}.png, occupied.ply,
map.rrd (every stage on the capture_time timeline, with the default blueprint), config.json (the
resolved config) and summary.json (pairs, ms per pair per stage, cell counts, and for a sim scene
the map quality against its exact ground truth).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from stereogrid.pipeline import record
from stereogrid.pipeline.config import PipelineConfig
from stereogrid.pipeline.core import Mapper, MapRun, map_pairs, warm_up
from stereogrid.pipeline.evaluate import score_map
from stereogrid.pipeline.grids import parse_grid
from stereogrid.runtime import recording
from stereogrid.runtime.config import write_resolved


def open_source(spec: str, seed: int = 0, frames: int = 0, width: int = 0):
    """A camera source; for sim scenes `frames` poses and `width` x 3/4 width images (0: theirs)."""
    from stereogrid.camera import open_source as camera_open

    options = {}
    if spec.startswith("sim"):
        if frames:
            options["frames"] = frames
        if width:
            options.update(width=width, height=width * 3 // 4)
    return camera_open(spec, seed=seed, **options)


def export_grid(grid, folder: Path, occ_thresh: float) -> dict:
    """The slices, the PLY and the checkpoint of a grid; returns their paths."""
    from stereogrid.grid import export

    folder.mkdir(parents=True, exist_ok=True)
    slices = export.export_slices(grid, folder)
    ply = folder / "occupied.ply"
    export.export_ply(grid, ply, occ_thresh)
    ckpt = folder / "map.sggrid"
    grid.save(ckpt)
    return {"grid": str(ckpt), "ply": str(ply), "slices": [str(p) for p in slices]}


def truth_scores(source, mapper: Mapper) -> dict | None:
    """The map against a sim scene's exact ground truth (None for sources without one)."""
    scene = getattr(source, "scene", None)
    if scene is None or not hasattr(scene, "ground_truth_grid"):
        return None
    spec = mapper.spec
    occ, free, vis = scene.ground_truth_grid(spec.origin, spec.cell_size, spec.dims)
    c = mapper.classes()
    return score_map(c == 1, c == -1, occ, free, vis)


def run_map(
    source_spec: str,
    out: Path,
    config: PipelineConfig,
    *,
    seed: int = 0,
    frames: int = 0,
    width: int = 0,
    progress: bool = True,
    rerun: bool = True,
    recording_id: str | None = None,
) -> dict:
    """Map a source; write every output into out; return the summary."""
    t_start = time.perf_counter()
    config.validate()
    out.mkdir(parents=True, exist_ok=True)
    source = open_source(source_spec, seed=seed, frames=frames, width=width)
    stream = getattr(source, "stream", False)  # a camera or a video file, read in order once
    first = None if stream or not len(source) else source[0]
    if stream or (
        first is not None and first.T_world_rig is None and first.T_world_rig_truth is None
    ):
        # a source without poses (a single stereo pair, a camera): map it in the rig frame
        config = dataclasses.replace(config, poses="none")
    spec = parse_grid(config.grid, source, config)
    warm_up()
    mapper = Mapper(source.rig, spec, config)
    rec = None
    rrd = out / "map.rrd"
    if rerun:
        rrd.unlink(missing_ok=True)
        rec = recording.open_recording(
            recording.RecordingConfig(sink="file", path=str(rrd), recording_id=recording_id or "")
        )
        record.send_blueprint(rec)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=None if stream else len(source), desc=f"mapping {source_spec}",
                   unit="pair")  # fmt: skip

    last = {}

    def on_step(step, pair):
        last.update(stamp_ns=pair.stamp_ns, index=pair.index)
        if rec is not None:
            record.log_step(rec, source.rig, pair, step)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(ms=f"{step.total_ms:.0f}", hyp=len(step.evidence))

    try:
        run = map_pairs(mapper, source, on_step=on_step)
    finally:
        if bar is not None:
            bar.close()
    counts = mapper.counts()
    quality = truth_scores(source, mapper)
    outputs = export_grid(mapper.grid, out, config.thresholds.occupied)
    if rec is not None:
        if last:
            recording.set_time(rec, last["stamp_ns"], last["index"])
        record.log_grid(rec, mapper.grid, config.thresholds.occupied)
        record.log_counts(rec, counts)
        rec.flush()
        rec.disconnect()
        outputs["rerun"] = str(rrd)
    summary = summarize(source_spec, source, spec, run, counts, quality, config)
    summary["outputs"] = outputs
    if stream:
        summary["source_stats"] = source.stats.as_dict()  # pairs read, drops, camera losses
    summary["wall_s"] = time.perf_counter() - t_start
    write_resolved(
        {"source": source_spec, "seed": seed, "grid": spec.to_dict(), "pipeline": config},
        out / "config.json",
    )
    outputs["config"] = str(out / "config.json")
    (out / "summary.json").write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
    return summary


def summarize(source_spec, source, spec, run: MapRun, counts, quality, config) -> dict:
    return {
        "source": source_spec,
        "pairs": len(run.steps),
        "poses": config.poses,
        "grid": spec.to_dict(),
        "grid_describe": spec.describe(),
        "ms_per_pair": run.ms_per_pair(),
        "features_per_pair": float(np.mean([s["features"] for s in run.steps]))
        if run.steps
        else 0.0,
        "hypotheses_per_pair": float(np.mean([s["hypotheses"] for s in run.steps]))
        if run.steps
        else 0.0,
        "cells": counts,
        "quality": quality,
        "thresholds": [config.thresholds.occupied, config.thresholds.free],
    }


def format_summary(summary: dict) -> str:
    ms = summary["ms_per_pair"]
    c = summary["cells"]
    lines = [
        f"pairs            {summary['pairs']} ({summary['source']}, {summary['poses']} poses)",
        f"grid             {summary['grid_describe']}",
        "ms per pair      "
        + ", ".join(f"{k} {v:.1f}" for k, v in ms.items() if k not in ("total", "source"))
        + f"; total {ms.get('total', 0):.1f}"
        + (f" (source read/render {ms['source']:.0f})" if "source" in ms else ""),
        f"cells            occupied {c['occupied']:,}, empty {c['free']:,}, unknown {c['unknown']:,}",
    ]
    q = summary.get("quality")
    if q:
        lines.append(
            f"vs ground truth  F1 {q['f1']:.3f} (precision {q['precision']:.3f}, recall "
            f"{q['recall']:.3f}), free-space accuracy {q['free_acc']:.3f}"
        )
    outs = summary.get("outputs", {})
    lines.append("outputs")
    for key in ("grid", "ply", "config"):
        if key in outs:
            lines.append(f"  {outs[key]}")
    for p in outs.get("slices", []):
        lines.append(f"  {p}")
    if "rerun" in outs:
        lines.append(f"  {outs['rerun']}    open with: rerun {outs['rerun']}")
    return "\n".join(lines)


def with_poses(config: PipelineConfig, poses: str | None) -> PipelineConfig:
    return config if not poses else dataclasses.replace(config, poses=poses)
