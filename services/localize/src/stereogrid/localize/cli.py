"""stereogrid commands of the localize service: `localize` (the node), `eval localize`, `bench localize`."""

from __future__ import annotations

import argparse
import json
import sys


def _log(quiet: bool):
    if quiet:
        return None
    return lambda text: print(text, file=sys.stderr, flush=True)


def _cmd_eval(args: argparse.Namespace) -> int:
    from stereogrid.localize import evaluate
    from stereogrid.runtime.cli_common import print_json

    log = _log(args.json)
    result = {}
    rec = None
    if args.rerun:
        from stereogrid.runtime import recording

        rec = recording.open_recording(recording.RecordingConfig(sink="file", path=args.rerun))
    if not args.skip_office:
        result.update(
            evaluate.office_eval(
                trials=args.trials,
                seed=args.seed,
                route_seed=args.route_seed,
                log=log,
                rec=rec,
                carpet=args.carpet,
                floor_z_m=args.floor_z,
            )
        )
    if rec is not None:
        rec.flush()
    for source in args.sources:
        kind, _, path = source.partition(":")
        if kind != "kitti" or not path:
            raise SystemExit(f"eval localize: source {source!r} must be kitti:PATH")
        result.update(evaluate.kitti_eval(path, seed=args.seed, log=log))
    result["local_grids"] = "stereo (match_pair + triangulate) thrown by the grid's SensorModel"
    if args.json:
        print_json(result)
    else:
        print(json.dumps(result, indent=2, sort_keys=True))
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from stereogrid.localize import evaluate
    from stereogrid.runtime.cli_common import print_json

    result = evaluate.bench(repeats=args.repeats, log=_log(args.json))
    if args.json:
        print_json(result)
    else:
        print(json.dumps(result, indent=2, sort_keys=True))
    return 0


def node_settings(args: argparse.Namespace, config=None):
    """The localize node's settings: the defaults, then config (a file or a table), then --map
    and --set."""
    from stereogrid.localize.config import LocalizeNodeConfig
    from stereogrid.runtime.config import resolve

    overrides = ([f"map_file={json.dumps(args.map)}"] if args.map else []) + list(args.set)
    return resolve(LocalizeNodeConfig(), config, overrides)


def _cmd_node(args: argparse.Namespace) -> int:
    from stereogrid.localize.node import LocalizeNode
    from stereogrid.runtime.cli_common import node_config

    return LocalizeNode(node_config(args), node_settings(args, args.config)).run()


def gicp_node_settings(args: argparse.Namespace, config=None):
    """The small_gicp localize node's settings (the localize node's, plus `gicp`)."""
    from stereogrid.localize.gicp_node import GicpNodeConfig
    from stereogrid.runtime.config import resolve

    overrides = ([f"map_file={json.dumps(args.map)}"] if args.map else []) + list(args.set)
    return resolve(GicpNodeConfig(), config, overrides)


def _cmd_gicp_node(args: argparse.Namespace) -> int:
    from stereogrid.localize.gicp_node import GicpLocalizeNode
    from stereogrid.runtime.cli_common import node_config

    return GicpLocalizeNode(node_config(args), gicp_node_settings(args, args.config)).run()


def register(commands, bench, evals) -> None:
    from stereogrid.runtime.cli_common import (
        add_carpet_arg,
        add_json_arg,
        add_node_args,
        seed,
        whole,
    )

    p = evals.add_parser(
        "localize", help="continuous localization, grid-to-grid vs GICP, KITTI teach and repeat"
    )
    add_json_arg(p)
    p.add_argument("sources", nargs="*", default=[], help="extra real sequences: kitti:PATH")
    p.add_argument("--trials", type=whole(1), default=40, help="random grid-to-grid registrations")
    p.add_argument("--seed", type=seed, default=0, help="draws the pairs and the KITTI guesses")
    p.add_argument(
        "--route-seed",
        type=seed,
        default=1,
        help="sim:office seed of the driven route (the map is seed 0)",
    )
    p.add_argument("--skip-office", action="store_true", help="only the sources given")
    add_carpet_arg(p)
    p.add_argument(
        "--floor-z", type=float, default=None, metavar="METRES",
        help="leave out occupied samples within 15 cm of this world height (the office floor: 0)",
    )  # fmt: skip
    p.add_argument("--rerun", metavar="PATH.rrd", help="log the office run (with its truth) here")
    p.set_defaults(func=_cmd_eval)

    p = bench.add_parser("localize", help="c2f 3-DoF search and 6-DoF refinement vs small_gicp")
    add_json_arg(p)
    p.add_argument("--repeats", type=whole(1), default=12)
    p.set_defaults(func=_cmd_bench)

    p = commands.add_parser(
        "localize", help="the localize node: StereoEvidence + map in, PoseEstimate out"
    )
    p.add_argument("--map", help="a map file (.sggrid) instead of the grid service's snapshots")
    add_node_args(p)
    p.set_defaults(func=_cmd_node, settings=node_settings)

    p = commands.add_parser(
        "localize-gicp", help="the localize contract with small_gicp on the map's occupied cells"
    )
    p.add_argument("--map", help="a map file (.sggrid) instead of the grid service's snapshots")
    add_node_args(p)
    p.set_defaults(func=_cmd_gicp_node, settings=gicp_node_settings)
