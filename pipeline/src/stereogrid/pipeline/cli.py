"""The pipeline's commands: `stereogrid map`, `ab`, `eval map`, `eval heldout`, `eval floor`,
`bench pipeline`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

KITTI_DEFAULT = "kitti:data:kitti_odom_a"


def _config(args, source: str):
    from stereogrid.pipeline.config import defaults_for
    from stereogrid.runtime.config import resolve

    start = defaults_for(source, getattr(args, "scale", "auto"))
    cfg = resolve(start, getattr(args, "config", None), getattr(args, "set", []))
    if getattr(args, "grid", None):
        cfg.grid = args.grid
    if getattr(args, "poses", None):
        cfg.poses = args.poses
    cfg.validate()
    return cfg


def _cmd_map(args: argparse.Namespace) -> int:
    from stereogrid.camera import SourceError
    from stereogrid.pipeline.core import PipelineError
    from stereogrid.pipeline.grids import GridSpecError
    from stereogrid.pipeline.mapping import format_summary, run_map
    from stereogrid.runtime.config import ConfigError

    try:
        cfg = _config(args, args.source)
        out = Path(args.out or f"out/map/{args.source.replace(':', '_').replace('/', '_')}")
        summary = run_map(
            args.source,
            out,
            cfg,
            seed=args.seed,
            frames=args.frames,
            width=args.width,
            progress=not args.quiet,
            rerun=not args.no_rerun,
        )
    except (SourceError, PipelineError, GridSpecError, ConfigError, ValueError) as exc:
        print(f"map: {exc}", file=sys.stderr)
        return 2
    print(format_summary(summary))
    print(f"took {summary['wall_s']:.1f} s; summary in {out / 'summary.json'}")
    return 0


def _cmd_ab(args: argparse.Namespace) -> int:
    from stereogrid.pipeline import ab
    from stereogrid.runtime.cli_common import print_json

    out = Path(args.out)
    try:
        figures = ab.run(args.log, args.swap, graph=args.graph, out=out, frames=args.frames,
                         check_determinism=not args.no_determinism, progress=not args.quiet,
                         rerun=not args.no_rerun,
                         grid_at_localized_poses=args.grid_at_localized_poses,
                         heldout=args.heldout)  # fmt: skip
    except ab.ABError as exc:
        print(f"stereogrid ab: {exc}", file=sys.stderr)
        return 2
    figures["out"] = str(out)
    if not args.json:
        print((out / "report.md").read_text())
    print(f"report in {out / 'report.md'} ({figures['run_s']:.1f} s)")
    if args.json:
        print_json(ab.summary(figures))
    return 0


def _cmd_eval_map(args: argparse.Namespace) -> int:
    from stereogrid.pipeline.runs import eval_map
    from stereogrid.runtime.cli_common import print_json

    cfg = _config(args, "sim:office")
    result = eval_map(
        args.seed,
        args.poses or "odometry",
        cfg,
        frames=args.frames,
        width=args.width,
        carpet=args.carpet,
    )
    if not args.json:
        print(
            f"office seed {result['seed']} ({result['poses']} poses, {result['pairs']} pairs): "
            f"F1 {result['f1']:.3f} vs SGBM+OctoMap {result['baseline_f1']:.3f}; free-space "
            f"accuracy {result['free_acc']:.3f} vs {result['baseline_free_acc']:.3f}"
        )
    print_json(result)
    return 0


def _cmd_eval_floor(args: argparse.Namespace) -> int:
    from stereogrid.pipeline.floor import eval_floor
    from stereogrid.runtime.cli_common import print_json

    cfg = _config(args, "sim:floor")
    result = eval_floor(
        cell_m=args.cell, merge_cell_m=args.merge_cell, seeds=args.seeds,
        f1_seeds=args.f1_seeds, frames=args.frames, robot_frames=args.robot_frames,
        width=args.width, merge_width=args.merge_width, robot_step_m=args.robot_step,
        f1_tiles=args.f1_tiles, config=cfg, single=not args.no_single, progress=not args.quiet,
    )  # fmt: skip
    if not args.json:
        lines = []
        if "f1" in result:
            lines.append(f"floor, long route, sparse grid at {args.cell} m: map "
                         f"{result['map_rss_mb']:.1f} MB, F1 {result['f1']:.3f}")  # fmt: skip
        if "merge_success" in result:
            lines.append(f"two robots over {result['seeds']} seeds: merge success "
                         f"{result['merge_success']:.2f}, residual "
                         f"{result['merge_residual_cells']:.2f} cells"
                         + (f", merged F1 {result['merged_f1']:.3f} vs best single "
                            f"{result['best_single_f1']:.3f}" if "merged_f1" in result else ""))  # fmt: skip
        print("\n".join(lines))
    print_json(result)
    return 0


def _cmd_eval_heldout(args: argparse.Namespace) -> int:
    from stereogrid.pipeline.runs import eval_heldout
    from stereogrid.runtime.cli_common import print_json

    cfg = _config(args, args.source)
    if not args.poses:
        cfg.poses = "truth"  # a dataset's poses are its ground truth
    result = eval_heldout(args.source, cfg, every=args.every, frames=args.frames)
    if not args.json:
        print(
            f"{args.source}: held-out points in/next to occupied {result['heldout_hit']:.3f} "
            f"(SGBM+OctoMap {result['baseline_hit']:.3f}), in empty cells "
            f"{result['heldout_contradict']:.3f} ({result['baseline_contradict']:.3f}); "
            f"{result['ms_per_frame']:.1f} ms per frame"
        )
    print_json(result)
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from stereogrid.pipeline.runs import bench_pipeline
    from stereogrid.runtime.cli_common import print_json

    kitti = None if args.no_kitti else args.kitti
    if args.rounds < 1 or args.interleaved_rounds < 0:
        print(
            f"stereogrid bench pipeline: --rounds {args.rounds} must be at least 1 and "
            f"--interleaved-rounds {args.interleaved_rounds} at least 0",
            file=sys.stderr,
        )
        return 2
    result = bench_pipeline(
        kitti, bus=not args.no_bus, count=args.count, out=Path(args.out),
        lock_rounds=args.rounds, compare_one_part=not args.no_one_part,
        interleaved_rounds=args.interleaved_rounds,
    )  # fmt: skip
    if not args.json:
        for k, v in result.items():
            print(f"{k:28} {v}")
    print_json(result)
    return 0


def _add_config_args(p) -> None:
    p.add_argument(
        "--scale", choices=["auto", "road", "room"], default="auto",
        help="the settings to start from: road (KITTI's: 0.2 m cells, 4-40 m depth), room (the "
        "office's); auto: road for kitti: sources, room for the rest (a ros2bag: of a car: road)",
    )  # fmt: skip
    p.add_argument("--config", metavar="FILE", help="pipeline config (json5) over the defaults")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")


def _metres(lo: float, hi: float):
    """An argparse type: a number of metres in [lo, hi]."""

    def parse(text: str) -> float:
        import math

        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number of metres") from None
        if not (math.isfinite(v) and lo <= v <= hi):
            raise argparse.ArgumentTypeError(f"{text} is out of range ({lo:g} to {hi:g} m)")
        return v

    return parse


def register(commands, bench, evals) -> None:
    from stereogrid.runtime.cli_common import add_carpet_arg, add_json_arg, seed, whole

    p = commands.add_parser(
        "ab", help="replay a recorded run through variants with one service swapped; a report"
    )
    p.add_argument("log", help="an MCAP bus log of a run (e.g. out/demo/bus.mcap)")
    p.add_argument(
        "--swap", action="append", default=[], metavar="SERVICE=IMPL[,SERVICE=IMPL]",
        help="one variant (give two or more): e.g. --swap stereo=ours --swap stereo=sgbm; "
        "stereo: ours, sgbm; grid: ours, octomap; localize: ours, gicp",
    )  # fmt: skip
    p.add_argument("--graph", default="deploy/local.json5", help="the services' settings")
    p.add_argument("--out", default="out/ab", help="report folder")
    p.add_argument("--frames", type=whole(0), default=0, help="first N inputs only (0: all)")
    p.add_argument("--no-determinism", action="store_true",
                   help="skip the second run of the first variant")  # fmt: skip
    p.add_argument("--no-rerun", action="store_true", help="skip ab.rrd")
    p.add_argument("--grid-at-localized-poses", action="store_true",
                   help="with a localize swap: the grid folds each pair in at localize's "
                   "estimate (default: the graph's setting, the odometry)")  # fmt: skip
    p.add_argument("--heldout", type=whole(0), default=0, metavar="N",
                   help="leave every N-th frame out of the replay and score each map against "
                   "its SGBM points, as eval heldout does (real logs; 0: off)")  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_json_arg(p)
    p.set_defaults(func=_cmd_ab)

    p = commands.add_parser(
        "map", help="camera -> stereo -> grid in one process: grid, slices, PLY, .rrd, summary"
    )
    p.add_argument("source", help="sim:office, sim:lab, kitti:PATH, folder:PATH ... (data:NAME)")
    p.add_argument(
        "--grid", default=None, help="auto, a name, a cell size, or x0,y0,z0:CELL:nx,ny,nz"
    )
    p.add_argument("--poses", choices=["odometry", "truth", "none"], default=None)
    p.add_argument("--out", default=None, help="output folder (default out/map/SOURCE)")
    p.add_argument("--seed", type=seed, default=0, help="sim scenes: textures, placement, noise")
    p.add_argument(
        "--frames", type=whole(0), default=0, help="sim scenes: number of poses (0: all)"
    )
    p.add_argument("--width", type=int, default=0, help="sim scenes: image width (0: 640)")
    p.add_argument("--no-rerun", action="store_true", help="skip the .rrd")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_config_args(p)
    p.set_defaults(func=_cmd_map)

    p = evals.add_parser(
        "map", help="office map vs exact ground truth, beside OpenCV SGBM + OctoMap"
    )
    add_json_arg(p)
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--poses", choices=["odometry", "truth"], default=None)
    p.add_argument("--frames", type=whole(0), default=0, help="office poses to use (0: all 20)")
    p.add_argument("--width", type=int, default=0, help="image width (0: 640)")
    add_carpet_arg(p)
    p.add_argument("--grid", default=None, help="grid (default: the office at 4.7 cm cells)")
    _add_config_args(p)
    p.set_defaults(func=_cmd_eval_map)

    p = evals.add_parser(
        "floor", help="the multi-room floor in the sparse grid (memory, F1) and two robots' "
        "maps merged from unknown start poses, over seeds",
    )  # fmt: skip
    add_json_arg(p)
    p.add_argument("--cell", type=_metres(0.005, 0.5), default=0.02,
                   help="the long route's cell size in metres (default 0.02)")  # fmt: skip
    p.add_argument("--merge-cell", type=_metres(0.01, 0.5), default=0.04,
                   help="the two robots' maps' cell size (default 0.04)")  # fmt: skip
    p.add_argument("--seeds", type=whole(0), default=10, help="two-robot seeds (0: none)")
    p.add_argument("--frames", type=whole(0), default=0,
                   help="the long route's first N poses (0: all)")  # fmt: skip
    p.add_argument("--robot-frames", type=whole(0), default=0,
                   help="each robot route's first N poses (0: all)")  # fmt: skip
    p.add_argument("--robot-step", type=_metres(0.05, 5.0), default=0.0,
                   help="the robot routes' pose step in metres (default the sim's 0.5)")  # fmt: skip
    p.add_argument("--width", type=whole(0), default=0, help="long route image width (0: 640)")
    p.add_argument("--merge-width", type=whole(0), default=640,
                   help="robot routes' image width (default 640; 320 is 4x faster and merges "
                   "less well: pipeline README)")  # fmt: skip
    p.add_argument("--no-single", action="store_true", help="skip the long route")
    p.add_argument(
        "--f1-seeds",
        type=whole(0),
        default=3,
        help="score the merged and single maps' F1 on the first N seeds (default 3)",
    )
    p.add_argument(
        "--f1-tiles",
        type=whole(0),
        default=0,
        help="score the long route's F1 on N random tiles of 128^2 cells (0: all)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    _add_config_args(p)
    p.set_defaults(func=_cmd_eval_floor)

    p = evals.add_parser(
        "heldout", help="a real sequence: held-out frames' SGBM points against the map"
    )
    add_json_arg(p)
    p.add_argument("source", nargs="?", default=KITTI_DEFAULT, help="e.g. kitti:PATH")
    p.add_argument("--every", type=whole(2), default=5, help="hold out every N-th frame")
    p.add_argument("--frames", type=whole(0), default=0, help="first N frames only (0: all)")
    p.add_argument("--poses", choices=["odometry", "truth"], default=None)
    p.add_argument("--grid", default=None)
    _add_config_args(p)
    p.set_defaults(func=_cmd_eval_heldout)

    p = bench.add_parser(
        "pipeline", help="ms per pair per stage in process (office, KITTI) and over the bus"
    )
    add_json_arg(p)
    p.add_argument("--kitti", default=KITTI_DEFAULT)
    p.add_argument("--no-kitti", action="store_true")
    p.add_argument("--no-bus", action="store_true")
    p.add_argument(
        "--no-one-part", action="store_true",
        help="skip the lock-step rounds that send each pair's evidence in one message",
    )  # fmt: skip
    p.add_argument("--count", type=whole(1), default=10, help="pairs timed in process")
    p.add_argument(
        "--rounds", type=whole(1), default=5,
        help="lock-step rounds, each beside the in-process runs before and after it",
    )  # fmt: skip
    p.add_argument(
        "--interleaved-rounds", type=whole(0), default=3,
        help="rounds in which each pair goes over the bus, then through the cores in process "
        "(the goal's overhead; 0: the lock-step rounds' instead)",
    )  # fmt: skip
    p.add_argument("--out", default="out/bench_pipeline")
    p.set_defaults(func=_cmd_bench)
