"""A/B replay: a recorded run through two (or more) variants of the graph, each with one service's
implementation swapped, compared on the same inputs (`stereogrid ab LOG.mcap --swap ...`).

    from stereogrid.pipeline import ab
    figures = ab.run("out/demo/bus.mcap", ["stereo=ours", "stereo=sgbm"], out=Path("out/ab"))
    figures["deterministic"], figures["variants"]["b"]["f1"]

Each variant runs under its own robot name (ab_a, ab_b, ...) on a loopback router of its own, one
after another, its services as processes with the log's graph's settings (--graph); the inputs
are replayed in lock-step (replay.py). The report (report.py): per variant, per-stage latency
p50 / p99, CPU seconds, messages in / out and drops, the map's F1 and free-space accuracy against
the truth the log carries (after every frame), the route planned again on each final map
(planning.py), the cells where the maps disagree, whether the first variant gives identical
outputs twice; report.json, report.md, PNG plots and ab.rrd.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from .log import ABError, RecordedRun, read_run
from .variants import Variant, parse_swaps, service_configs, stages_to_run

__all__ = ["ABError", "RecordedRun", "Variant", "parse_swaps", "read_run", "run"]


def run(
    log_path: str | Path,
    swaps: list[str],
    *,
    graph: str | Path = "deploy/local.json5",
    out: Path = Path("out/ab"),
    frames: int = 0,
    check_determinism: bool = True,
    progress: bool = True,
    rerun: bool = True,
    grid_at_localized_poses: bool = False,
    heldout: int = 0,
) -> dict:
    """Run the A/B replay and write its report under out; return the report's figures.
    grid_at_localized_poses: with localize in the replay, the grid folds each pair in at
    localize's estimate (use_localized_poses), so each variant's map is its own; otherwise at the
    graph's setting (deploy/local.json5: the odometry, one map for every variant).
    heldout N: every N-th frame is left out of the replay and each map scored against those
    frames' SGBM points (eval heldout's held-out image agreement; heldout.py)."""
    from tqdm import tqdm

    from . import report
    from .replay import run_variant

    t0 = time.monotonic()
    variants = parse_swaps(list(swaps))
    configs = service_configs(graph)
    log = read_run(log_path)
    if frames < 0:
        raise ABError(f"--frames must be >= 0, got {frames}")
    stages = stages_to_run(variants, bool(log.evidence))
    if grid_at_localized_poses:
        if "localize" not in stages:
            raise ABError("--grid-at-localized-poses needs localize in the replay "
                          "(e.g. --swap localize=ours --swap localize=gicp)")  # fmt: skip
        configs["grid"]["use_localized_poses"] = True
    if "localize" in stages and not log.truth_poses:
        raise ABError(f"{log.describe()}: no camera/truth_pose messages, so the localize "
                      "variants' poses could not be scored")  # fmt: skip
    n_inputs = len(log.frames) if "stereo" in stages else len(log.evidence)
    n = min(frames, n_inputs) if frames else n_inputs
    held_pts = held_info = None
    replay_log = log
    if heldout < 0:
        raise ABError(f"--heldout must be >= 0, got {heldout}")
    if heldout:
        from . import heldout as heldout_mod

        if "stereo" not in stages:
            raise ABError("--heldout leaves camera frames out: it needs stereo in the replay "
                          "(e.g. --swap stereo=ours --swap stereo=sgbm)")  # fmt: skip
        kept, held = heldout_mod.split(log, frames, heldout)
        replay_log = dataclasses.replace(log, frames=kept)
        n = len(kept)
    if n == 0:
        raise ABError(f"{log.describe()}: nothing to replay")
    truth = log.truth
    if truth is not None:
        want = configs["grid"]
        spec = (tuple(want.get("origin", ())), want.get("cell_size"), tuple(want.get("dims", ())))
        have = (tuple(truth.spec.origin), truth.spec.cell_size, tuple(truth.spec.dims))
        if spec != have:
            raise ABError(f"the log's truth grid is {truth.spec.describe()} at {truth.spec.origin}, "
                          f"but the graph's grid is {spec}: the maps could not be scored "
                          "against it")  # fmt: skip
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if heldout:
        held_pts, held_info = heldout_mod.points(log, held, configs)
    score = report.scorer(truth, configs["grid"])
    plan = [(v, v.robot) for v in variants]
    if check_determinism:
        plan.append((variants[0], f"{variants[0].robot}_again"))
    runs = {}
    bar = tqdm(total=n * len(plan), unit="frame", disable=not progress, desc="A/B replay")
    for variant, robot in plan:
        bar.set_postfix_str(f"{variant.label}: {variant.describe()}")
        runs[robot] = run_variant(
            replay_log, variant, stages, configs, out, robot=robot, frames=n, score=score,
            on_frame=lambda _r: bar.update(1),
        )  # fmt: skip
    bar.close()
    main = [runs[v.robot] for v in variants]
    figures: dict = {
        "log": str(log.path),
        "robot": log.robot,
        "graph": str(graph),
        "frames": n,
        "stages": list(stages),
        "grid_poses": "localized" if configs["grid"].get("use_localized_poses") else "odometry",
        "replayed_from_log": "camera frames + calibration" if "stereo" in stages
        else "stereo evidence",
        "truth": None if truth is None else {"grid": truth.spec.describe(),
                                             "visible_cells": int(truth.visible.sum())},
        "variants": {r.variant.label: report.variant_figures(r, log, n) for r in main},
    }  # fmt: skip
    units = {r.variant.label: r.classify_units
             or report.classify_units(configs["grid"], r.evidence_scale) for r in main}  # fmt: skip
    if held_pts is not None:
        figures["heldout"] = {"every": heldout, "points": len(held_pts), **held_info}
        for r in main:
            f = figures["variants"][r.variant.label]
            f["heldout"] = None if r.evidence is None else heldout_mod.score(
                held_pts, r.evidence, units[r.variant.label], r.spec)  # fmt: skip
    from . import planning

    planner_cfg = planning.planner_settings(configs)
    for r in main:
        route = planning.route_of(log, [f.stamp_ns for f in r.frames])
        figures["variants"][r.variant.label]["plan"] = planning.plan_figures(
            r.evidence, r.evidence_scale, r.spec, route, planner_cfg, truth
        )
    figures["diff"] = {}
    ref = main[0]
    for other in main[1:]:
        if ref.evidence is not None and other.evidence is not None:
            lab = other.variant.label
            figures["diff"][lab] = report.grid_diff(
                ref, other, units[ref.variant.label], units[lab], out / f"diff_{ref.variant.label}_{lab}.png"
            )  # fmt: skip
    det = None
    if check_determinism:
        det = report.determinism(runs[variants[0].robot], runs[f"{variants[0].robot}_again"])
    figures["determinism"] = det
    figures["deterministic"] = bool(det and det["deterministic"])
    files = ["report.md", "report.json", *report.plots(out, figures)]
    files += [d["image"] for d in figures["diff"].values() if d["image"]]
    if rerun:
        report.write_rerun(out / "ab.rrd", main, truth, log.truth_poses)
        files.append("ab.rrd")
    figures["files"] = files
    figures["run_s"] = time.monotonic() - t0
    report.write(out, figures)
    return figures


def summary(figures: dict) -> dict:
    """The figures `stereogrid ab --json` prints last."""
    return {
        "deterministic": figures["deterministic"],
        "frames": figures["frames"],
        "stages": figures["stages"],
        "run_s": round(figures["run_s"], 1),
        "variants": {
            k: {
                "impls": v["impls"],
                "f1": v["f1"],
                "free_acc": v["free_acc"],
                "latency_ms_p50": v["latency_ms"]["total"]["p50"],
                "latency_ms_p99": v["latency_ms"]["total"]["p99"],
                "cpu_s": v["cpu_s_total"],
                "dropped": v["lockstep"]["dropped"],
                "lockstep_ok": v["lockstep"]["ok"],
                **(
                    {
                        "pose_t_cm_p50": pe["t_cm_p50"],
                        "pose_t_cm_max": pe["t_cm_max"],
                        "pose_rot_deg_p50": pe["rot_deg_p50"],
                        "pose_rot_deg_max": pe["rot_deg_max"],
                        "poses_estimated": pe["estimated"],
                    }
                    if (pe := v.get("pose_error"))
                    else {}
                ),
                **(
                    {"heldout_hit": ho["hit"], "heldout_contradict": ho["contradict"]}
                    if (ho := v.get("heldout"))
                    else {}
                ),
                **(
                    {
                        "plan_legs_found": pl["found"],
                        "plan_legs": pl["legs"],
                        "plan_length_m": pl.get("length_m"),
                        "plan_clearance_m": pl.get("clearance_m"),
                        "plans_meeting_obstacles": pl.get("meeting_obstacles"),
                    }
                    if (pl := v.get("plan"))
                    else {}
                ),
            }
            for k, v in figures["variants"].items()
        },
        "diff": {
            k: {
                "occupied_in_a_free_in_b": d["occupied_in_a_free_in_b"],
                "free_in_a_occupied_in_b": d["free_in_a_occupied_in_b"],
            }
            for k, d in figures["diff"].items()
        },
        "out": figures.get("out"),
    }
