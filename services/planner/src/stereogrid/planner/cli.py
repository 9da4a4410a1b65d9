"""The planner's commands: `stereogrid planner` (the node), `stereogrid plan` and `stereogrid
check-path` (ask a running planner over the bus), `stereogrid navigate` (the navigator node),
`eval planner`, `bench planner`."""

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


def node_settings(args: argparse.Namespace, config=None):
    """The planner node's settings: the defaults, then config (a file or a table), then --set."""
    from stereogrid.planner.config import PlannerConfig
    from stereogrid.runtime.config import resolve

    return resolve(PlannerConfig(), config, args.set)


def _cmd_node(args: argparse.Namespace) -> int:
    from stereogrid.planner.node import PlannerNode
    from stereogrid.runtime.cli_common import node_config

    return PlannerNode(node_config(args), node_settings(args, args.config)).run()


def _session(args):
    from stereogrid.runtime import bus
    from stereogrid.runtime.cli_common import bus_config

    return bus.open_session(bus_config(args))


def _cmd_plan(args: argparse.Namespace) -> int:
    """Ask the planner for a path; exit 0 when one is found, 1 when not, 2 on an error."""
    import time

    from stereogrid.planner import client
    from stereogrid.runtime.bus import RpcError
    from stereogrid.runtime.cli_common import print_json

    robot = args.robot or "robot1"
    try:
        goal = client.parse_pose(args.goal, name="--goal", yaw_default=None)
        start = client.parse_pose(args.start, name="--start") if args.start else None
    except ValueError as exc:
        raise SystemExit(f"plan: {exc}") from None
    with _session(args) as session:
        start_from = "--start"
        if start is None:
            got = client.latest_pose(session, robot, args.pose_wait)
            if got is None:
                raise SystemExit(
                    f"plan: no --start, and no pose from {robot}'s localize or evidence within "
                    f"{args.pose_wait:g} s"
                )
            start, start_from = client.pose2_of(got[0]), got[1]
        goal = client.facing(start, goal)
        t0 = time.perf_counter()
        try:
            reply = client.ask_plan(
                session,
                robot,
                client.plan_request(start, goal, threshold=args.threshold, timeout_s=args.timeout),
                args.rpc_timeout,
            )
        except RpcError as exc:
            print(f"plan: {_rpc_failure(exc, robot)}", file=sys.stderr)
            return 2
        d = client.plan_to_dict(reply, start, goal, (time.perf_counter() - t0) * 1e3, start_from)
    if args.json:
        print_json(d)
    else:
        print(client.format_plan(d))
    return 0 if d["found"] else 1


def _rpc_failure(exc, robot: str) -> str:
    if exc.code == "timeout":
        return (
            f"no planner answered ({exc.message}): is {robot}'s planner running and reachable? "
            "`stereogrid status` lists the live services"
        )
    return f"the planner answered {exc.code}: {exc.message}"


def _cmd_check_path(args: argparse.Namespace) -> int:
    """Check a path; exit 0 when collision free, 1 when in conflict, 2 on an error."""
    import time

    from stereogrid.planner import client
    from stereogrid.runtime.bus import RpcError
    from stereogrid.runtime.cli_common import print_json

    robot = args.robot or "robot1"
    try:
        path = client.parse_path(args.path)
    except ValueError as exc:
        raise SystemExit(f"check-path: {exc}") from None
    with _session(args) as session:
        t0 = time.perf_counter()
        try:
            reply = client.ask_check(session, robot,
                                     client.path_query(path, threshold=args.threshold),
                                     args.rpc_timeout)  # fmt: skip
        except RpcError as exc:
            print(f"check-path: {_rpc_failure(exc, robot)}", file=sys.stderr)
            return 2
        d = client.check_to_dict(reply, (time.perf_counter() - t0) * 1e3)
    if args.json:
        print_json(d)
    else:
        print(client.format_check(d))
    return 0 if d["collision_free"] else 1


def _cmd_navigate(args: argparse.Namespace) -> int:
    from stereogrid.planner.navigator import NavigatorConfig, NavigatorNode
    from stereogrid.runtime.cli_common import node_config
    from stereogrid.runtime.config import resolve

    settings = resolve(NavigatorConfig(), args.config, args.set)
    return NavigatorNode(node_config(args), settings).run()


def _cmd_eval(args: argparse.Namespace) -> int:
    from stereogrid.planner.evaluate import EvalConfig, run_eval
    from stereogrid.runtime.cli_common import print_json
    from stereogrid.runtime.config import write_resolved

    given = {"threshold": args.threshold, "unknown_prior": args.unknown_prior}
    cfg = EvalConfig(paths=args.paths, seed=args.seed, ray_map=not args.no_ray_map,
                     random_plans=args.random_plans, sweep_paths=args.sweep_paths,
                     **{k: v for k, v in given.items() if v is not None})  # fmt: skip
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


def _navigator_settings(args, config=None):
    from stereogrid.planner.navigator import NavigatorConfig
    from stereogrid.runtime.config import resolve

    return resolve(NavigatorConfig(), config, args.set)


def register(commands, bench, evals) -> None:
    from stereogrid.runtime.cli_common import (
        add_bus_args,
        add_json_arg,
        add_node_args,
        number,
        seed,
        whole,
    )

    p = commands.add_parser(
        "plan", help="ask the running planner for a path to a goal (start: --start, else the "
        "robot's latest localize pose, else its odometry)",
    )  # fmt: skip
    add_bus_args(p)
    add_json_arg(p)
    p.add_argument(
        "--goal",
        required=True,
        metavar="X,Y[,YAW]",
        help="metres, radians (no yaw: facing the way from the start)",
    )
    p.add_argument(
        "--start",
        metavar="X,Y[,YAW]",
        help="default: the robot's latest pose (a negative X: --start=-1,2)",
    )
    p.add_argument(
        "--pose-wait",
        type=number(0),
        default=3.0,
        metavar="S",
        help="how long to wait for the robot's pose without --start",
    )
    p.add_argument("--threshold", type=float, default=0.0, help="0: the planner's default")
    p.add_argument(
        "--timeout", type=number(0), default=0.0, help="search seconds (0: the planner's)"
    )
    p.add_argument(
        "--rpc-timeout",
        type=number(0, above=True),
        default=60.0,
        help="seconds to wait for the answer",
    )
    p.set_defaults(func=_cmd_plan)  # fmt: skip

    p = commands.add_parser("check-path", help="ask the running planner to check a path")
    add_bus_args(p)
    add_json_arg(p)
    p.add_argument(
        "--path",
        required=True,
        metavar="X,Y[,YAW];X,Y;...",
        help="straight lines through the points (no yaw: facing the next point)",
    )
    p.add_argument("--threshold", type=float, default=0.0, help="0: the planner's default")
    p.add_argument("--rpc-timeout", type=number(0, above=True), default=60.0)
    p.set_defaults(func=_cmd_check_path)  # fmt: skip

    p = commands.add_parser(
        "navigate", help="the navigator node: follows the robot's pose, asks the planner for a "
        "path to its goals every N frames, publishes each answer on navigator/plan",
    )  # fmt: skip
    add_node_args(p)
    p.set_defaults(func=_cmd_navigate, settings=_navigator_settings)

    p = commands.add_parser(
        "planner", help="the planner node: check_path and plan against the latest grid snapshot"
    )
    add_node_args(p)
    p.set_defaults(func=_cmd_node, settings=node_settings)

    p = evals.add_parser(
        "planner", help="coarse to fine vs dense on random office paths; the tall-table plans"
    )
    add_json_arg(p)
    p.add_argument("--paths", type=whole(1), default=10_000)
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--threshold", type=float, help="default: the planner's (PlanOptions)")
    p.add_argument("--unknown-prior", type=float, help="default: the planner's")
    p.add_argument("--random-plans", type=whole(0), default=8,
                   help="plans between random free poses per robot, for plan_ms_median")  # fmt: skip
    p.add_argument("--sweep-paths", type=whole(0), default=1000,
                   help="paths per extra (threshold, prior) setting of the no-miss check")  # fmt: skip
    p.add_argument("--no-ray-map", action="store_true", help="skip the ray-inserted office map")
    p.add_argument("--rerun", metavar="SINK", help="file:PATH.rrd or grpc:URL: log the table plans")
    p.add_argument("--out", default="", help="folder for eval_planner.json (config + result)")
    p.set_defaults(func=_cmd_eval)

    p = bench.add_parser(
        "planner", help="0.5 x 0.5 x 1.2 m box on 3 m office paths against python-fcl's OcTree"
    )
    add_json_arg(p)
    p.add_argument("--paths", type=whole(1), default=200)
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--repeats", type=whole(1), default=3)
    p.set_defaults(func=_cmd_bench)
