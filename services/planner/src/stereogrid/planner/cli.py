"""The planner's commands: `stereogrid planner` (the node), `eval planner`, `bench planner`."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _progress(done: int, total: int) -> None:
    sys.stderr.write(f"\rpaths {done}/{total}")
    if done >= total:
        sys.stderr.write("\n")
    sys.stderr.flush()


def _cmd_node(args: argparse.Namespace) -> int:
    from stereogrid.planner.node import PlannerConfig, PlannerNode
    from stereogrid.runtime.cli_common import node_config
    from stereogrid.runtime.config import resolve

    planner = resolve(PlannerConfig(), args.config, args.set)
    return PlannerNode(node_config(args), planner).run()


def _cmd_eval(args: argparse.Namespace) -> int:
    from stereogrid.planner.evaluate import EvalConfig, run_eval
    from stereogrid.runtime.cli_common import print_json
    from stereogrid.runtime.config import write_resolved

    cfg = EvalConfig(paths=args.paths, seed=args.seed, threshold=args.threshold,
                     unknown_prior=args.unknown_prior, ray_map=not args.no_ray_map,
                     random_plans=args.random_plans, sweep_paths=args.sweep_paths)  # fmt: skip
    result = run_eval(cfg, progress=None if args.json else _progress)
    plans = result.pop("_plans")
    if args.rerun:
        _log_eval(args.rerun, result, plans, cfg)
    if args.out:
        write_resolved({"config": cfg, "result": result}, Path(args.out) / "eval_planner.json")
    if args.json:
        print_json(result)
    else:
        print(json.dumps(result, indent=2, sort_keys=True))
    return 0 if result["false_negatives_all_settings"] == 0 else 1


def _log_eval(sink: str, result: dict, plans: dict, cfg) -> None:
    """The table scenario in rerun: each plan's path, swept volume and A*'s explored states."""
    from stereogrid.planner import office, viz
    from stereogrid.planner.check import Checker
    from stereogrid.planner.cmap import CollisionMap
    from stereogrid.planner.evaluate import LOW, TALL
    from stereogrid.runtime import recording

    if not sink.startswith("file:") and not sink.startswith("grpc:"):
        raise SystemExit(f"--rerun {sink!r}: expected file:PATH or grpc:URL")
    kind, _, where = sink.partition(":")
    conf = recording.RecordingConfig(sink=kind, path=where if kind == "file" else "",
                                     url=where if kind == "grpc" else recording.RecordingConfig.url)  # fmt: skip
    rec = recording.open_recording(conf)
    truth = office.truth_map()
    cm = CollisionMap(truth.probability, truth.spec, unknown_prior=cfg.unknown_prior,
                      unknown=truth.unknown)  # fmt: skip
    for n, shape in (("low", LOW), ("tall", TALL)):
        ch = Checker(cm, shape.templates(truth.spec.cell_size))
        if n == "low":
            viz.log_occupied(rec, ch)
        r = plans[n]
        viz.log_explored(rec, r.explored, 0.01, prefix=f"world/plan/{n}")
        if r.found:
            c = ch.check_path(r.path(), cfg.threshold, exact=True)
            viz.log_path_check(rec, ch, c.poses, c.probabilities, cfg.threshold, c.first_conflict,
                               prefix=f"world/plan/{n}")  # fmt: skip
    rec.flush()
    rec.disconnect()


def _cmd_bench(args: argparse.Namespace) -> int:
    from stereogrid.planner.evaluate import BenchConfig, run_bench
    from stereogrid.runtime.cli_common import print_json

    result = run_bench(BenchConfig(paths=args.paths, seed=args.seed, repeats=args.repeats))
    if args.json:
        print_json(result)
    else:
        print(json.dumps(result, indent=2, sort_keys=True))
    return 0


def register(commands, bench, evals) -> None:
    from stereogrid.runtime.cli_common import add_json_arg, add_node_args

    p = commands.add_parser(
        "planner", help="the planner node: check_path and plan against the latest grid snapshot"
    )
    add_node_args(p)
    p.set_defaults(func=_cmd_node)

    p = evals.add_parser(
        "planner", help="coarse to fine vs dense on random office paths; the tall-table plans"
    )
    add_json_arg(p)
    p.add_argument("--paths", type=int, default=10_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threshold", type=float, default=0.5)
    p.add_argument("--unknown-prior", type=float, default=0.5)
    p.add_argument("--random-plans", type=int, default=8,
                   help="plans between random free poses per robot, for plan_ms_median")  # fmt: skip
    p.add_argument("--sweep-paths", type=int, default=1000,
                   help="paths per extra (threshold, prior) setting of the no-miss check")  # fmt: skip
    p.add_argument("--no-ray-map", action="store_true", help="skip the ray-inserted office map")
    p.add_argument("--rerun", metavar="SINK", help="file:PATH.rrd or grpc:URL: log the table plans")
    p.add_argument("--out", default="", help="folder for eval_planner.json (config + result)")
    p.set_defaults(func=_cmd_eval)

    p = bench.add_parser(
        "planner", help="0.5 x 0.5 x 1.2 m box on 3 m office paths against python-fcl's OcTree"
    )
    add_json_arg(p)
    p.add_argument("--paths", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeats", type=int, default=3)
    p.set_defaults(func=_cmd_bench)
