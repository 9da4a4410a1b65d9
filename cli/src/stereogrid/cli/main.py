"""The stereogrid command."""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

log = logging.getLogger("stereogrid.cli")


def record_settings(args: argparse.Namespace, config=None):
    """The recorder's settings: the defaults, then config (a file or a table), then the command
    line (the output file, --keys, --flush-period, then --set)."""
    import json

    from stereogrid.recorder.config import RecorderConfig
    from stereogrid.runtime.config import resolve

    given = {"output": args.output, "key_expr": args.keys, "flush_period_s": args.flush_period}
    flags = [f"{k}={json.dumps(v)}" for k, v in given.items() if v is not None]
    return resolve(RecorderConfig(), config, flags + list(args.set))


def _cmd_record(args: argparse.Namespace) -> int:
    from stereogrid.recorder import RecorderNode
    from stereogrid.runtime.cli_common import node_config

    recorder = record_settings(args, args.config)
    config = node_config(args)
    # The resolved config goes beside the result unless told otherwise.
    config.resolved_config_path = config.resolved_config_path or f"{recorder.output}.config.json"
    return RecorderNode(config, recorder).run()


def _cmd_replay(args: argparse.Namespace) -> int:
    from stereogrid.recorder import replay
    from stereogrid.runtime.bus import open_session
    from stereogrid.runtime.cli_common import bus_config
    from stereogrid.runtime.signals import stop_on_signals

    stop = stop_on_signals()
    with open_session(bus_config(args)) as session:
        time.sleep(args.wait)  # let subscribers' declarations arrive before the first message
        result = replay(
            session,
            args.input,
            rate=args.rate,
            fast=args.fast,
            loop=args.loop,
            key_expr=args.keys,
            stop=stop,
        )
    print(f"replayed {result.messages} messages on {result.keys} keys in {result.seconds:.2f} s")
    if result.ended_early is not None:
        print(f"stopped early: {result.ended_early.describe()}", flush=True)
    return 0


def service_settings(spec):
    """A graph service's resolved settings, as its command would resolve them at start (its own
    command line, then the graph's config table); None for a program other than stereogrid.
    GraphError when the command does not exist, is not a node command, or the settings do not
    fit (naming the wrong key or value)."""
    import contextlib
    import io
    import shlex
    import shutil

    from stereogrid.runtime.config import ConfigError
    from stereogrid.runtime.graph import GraphError

    command = list(spec.command)
    shown = shlex.join(command) or "(empty)"
    if not command:
        raise GraphError(f"service {spec.id!r}: no command")
    if command[0] != "stereogrid":
        # another program: it must exist; its settings are its own business
        if shutil.which(command[0]) is None:
            raise GraphError(f"service {spec.id!r}: command {shown}: {command[0]!r} is not found")
        return None
    argv = command[1:]
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            args = build_parser(plugins_for(argv)).parse_args(argv)
    except SystemExit:
        lines = [line for line in err.getvalue().splitlines() if line.strip()]
        why = lines[-1].partition("error: ")[2] or lines[-1] if lines else "it does not parse"
        raise GraphError(f"service {spec.id!r}: command {shown} does not exist ({why})") from None
    settings = getattr(args, "settings", None)
    if settings is None:
        raise GraphError(f"service {spec.id!r}: {shown} is not a node command (no settings)")
    try:
        return settings(args, spec.config or None)
    except ConfigError as exc:
        raise GraphError(f"service {spec.id!r}: {exc}") from None


def graph_problems(graph) -> list[str]:
    """What `stereogrid validate` finds: the graph's wiring, then each service's command and
    settings."""
    from stereogrid.runtime import graph as g

    problems = g.validate(graph)
    for spec in graph.services:
        try:
            service_settings(spec)
        except g.GraphError as exc:
            problems.append(str(exc))
    return problems


def _cmd_validate(args: argparse.Namespace) -> int:
    from stereogrid.runtime import graph as g

    try:
        graph = g.load(args.graph)
    except g.GraphError as exc:
        print(f"invalid: {exc}")
        return 1
    problems = graph_problems(graph)
    for p in problems:
        print(f"problem: {p}")
    if problems:
        return 1
    hosts = sorted({s.host for s in graph.services})
    print(
        f"{args.graph}: {len(graph.services)} services on {', '.join(hosts)}; every input has a "
        "producer, every command and its settings resolve"
    )
    for name, h in graph.hosts.items():
        ids = ", ".join(s.id for s in graph.for_host(name))
        dials = f"; dials {', '.join(h.connect)}" if h.connect else ""
        listens = f"; link on {', '.join(h.listen)}" if h.listen else ""
        print(f"host {name}: {ids} (router {h.router}{listens}{dials})")
    crossing = g.crossings(graph)
    if crossing:
        link = graph.link
        how = "mutual TLS" if link.certs else "plain tcp"
        how += ", access control" if link.access_control else ""
        print(f"crossing the link ({how}):")
        for c in crossing:
            rate = f", at most {link.frames_hz:g} Hz" if c.output == "frames" and link.certs else ""
            print(
                f"  {c.source_host} -> {c.target_host}  {c.key(graph.robot)}  "
                f"{c.message_type.removeprefix('stereogrid.v1.')}  for {', '.join(c.consumers)}{rate}"
            )
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from stereogrid.runtime import graph as g
    from stereogrid.runtime.host import HostRunner

    try:
        graph = g.load(args.graph)
    except g.GraphError as exc:
        print(f"invalid: {exc}", file=sys.stderr)
        return 1
    problems = graph_problems(graph)
    if problems:
        for p in problems:
            print(f"problem: {p}", file=sys.stderr)
        return 1
    host = args.host or (next(iter(graph.hosts)) if len(graph.hosts) == 1 else "localhost")
    if graph.hosts and host not in graph.hosts:
        print(
            f"problem: {args.graph} has no host {host!r}; run it with --host "
            + " or --host ".join(graph.hosts),
            file=sys.stderr,
        )
        return 1
    where = graph.router_for(host)
    if not args.no_router:
        from stereogrid.runtime import routers

        holder = next((r for r in routers.running() if r.endpoint == where), None)
        if holder is not None:
            print(
                f"stereogrid run: error: {where} is held by the `stereogrid run` of graph "
                f"{holder.graph} (host {holder.host}, pid {holder.pid}); stop that one first "
                "(Ctrl-C where it runs), or give this graph another router port",
                file=sys.stderr,
            )
            return 2
    from stereogrid.runtime.signals import stop_on_signals

    stop = stop_on_signals()
    try:
        runner = HostRunner(graph, host, run_dir=args.run_dir, open_router=not args.no_router)
        runner.start()
    except (g.GraphError, ValueError) as exc:
        print(f"problem: {exc}", file=sys.stderr)
        return 1
    print(
        f"running {len(runner.supervisor.children)} services of {graph.name} on {host} "
        f"(router {where}; logs in {args.run_dir}); Ctrl-C stops them",
        flush=True,
    )
    codes = runner.run(stop, args.duration)
    print("stopped: " + ", ".join(f"{k} exit {v}" for k, v in codes.items()), flush=True)
    return 0


def _cmd_status(args: argparse.Namespace) -> int:
    from stereogrid.runtime import keys, routers
    from stereogrid.runtime.bus import BusConfig, BusError, alive_keys, fetch_all, open_session
    from stereogrid.runtime.cli_common import bus_config
    from stereogrid.v1 import status_pb2

    config = bus_config(args)
    flags = args.zenoh or args.connect or args.listen or args.mode or args.multicast
    if not flags:
        # the routers `stereogrid run` opened on this machine: through them, every host
        found = routers.running()
        if not found:
            print(
                "no stereogrid graph runs on this machine (no router registered in "
                f"{routers.registry_dir()}); give --connect ENDPOINT to ask another one"
            )
            return 1
        config = BusConfig(
            mode="client", connect=[r.endpoint for r in found], listen=[], multicast_scouting=False
        )
        print("through " + ", ".join(f"{r.graph}/{r.host} at {r.endpoint}" for r in found))
    with open_session(config) as session:
        time.sleep(0.3)
        alive = alive_keys(session, keys.liveliness_all(args.robot or "*"), timeout=args.timeout)
        statuses = fetch_all(
            session, keys.status_all(args.robot or "*"), status_pb2.NodeStatus, timeout=args.timeout
        )
        linked = list(session.info.peers_zid()) + list(session.info.routers_zid())
    by_node = {(s.service, s.node_id): s for _, s in statuses}
    if not alive and config.connect and not linked:
        raise BusError(
            f"nothing answers at {', '.join(config.connect)}: start the router or graph there "
            "first (`stereogrid run GRAPH`), or check the address and port"
        )
    if not alive:
        print("no live stereogrid services found")
        return 1
    rows = [(keys.parse(key), by_node.get(keys.parse(key).service_node)) for key in alive]
    hosts = [(k, s) for k, s in rows if k.service == "host"]
    for k, s in sorted(hosts, key=lambda r: r[0].name):
        if s is None:
            print(f"host {k.name:8} (no status yet)")
            continue
        m = s.metrics
        link = "up" if m.get("link_up") else "DOWN"
        if not m.get("link_changes") and not m.get("link_up"):
            link = "none (one host)" if not m.get("link_down_s") else "DOWN"
        print(
            f"host {k.name:8} link {link:5} (changes {m.get('link_changes', 0):.0f}, down "
            f"{m.get('link_down_s', 0):.1f} s); in from other hosts "
            f"{m.get('crossing_bytes_per_s', 0) / 1e3:.1f} kB/s, {m.get('crossing_messages', 0):.0f} "
            f"messages, {m.get('crossing_bytes', 0) / 1e6:.2f} MB; {m.get('services', 0):.0f} "
            f"services, {m.get('restarts', 0):.0f} restarts"
        )
    print(
        f"{'robot':8} {'host':8} {'service':10} {'node':18} {'state':9} {'recv':>7} {'done':>7} "
        f"{'drop':>5} {'rej':>5} {'p50 ms':>7}  last error"
    )
    for k, s in sorted(rows, key=lambda r: ((r[1].host if r[1] else ""), r[0].service)):
        if k.service == "host":
            continue
        if s is None:
            print(f"{k.robot:8} {'?':8} {k.service:10} {k.name:18} {'(no status yet)'}")
            continue
        state = status_pb2.NodeState.Name(s.state).removeprefix("NODE_STATE_").lower()
        print(
            f"{k.robot:8} {s.host or '-':8} {k.service:10} {k.name:18} {state:9} {s.received:7d} "
            f"{s.processed:7d} {s.dropped:5d} {s.rejected:5d} {s.latency_ms_p50:7.2f}  "
            f"{s.last_error}"
        )
    return 0


def _cmd_export_foxglove(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from stereogrid.recorder import foxglove
    from stereogrid.recorder.export import check_log, export_foxglove

    if not Path(args.input).is_file():
        print(f"export-foxglove: {args.input} is not a file", file=sys.stderr)
        return 2
    occupied = foxglove.OCCUPIED if args.occupied is None else args.occupied
    with tqdm(desc="messages", unit="msg") as bar:
        result = export_foxglove(args.input, args.output, ours=not args.views_only,
                                 occupied=occupied, progress=lambda n: bar.update(n - bar.n))  # fmt: skip
    print(f"{args.output}: {result.views_out} Foxglove messages from {result.messages_in} of ours")
    for reason, n in result.skipped.items():
        print(f"  {n} without a view: {reason}")
    rows = check_log(args.output)
    print(f"{'topic':44} {'schema':32} {'messages':>8} {'parsed':>8}")
    for r in rows:
        print(f"{r.topic:44} {r.schema:32} {r.messages:8d} {r.decoded:8d}")
    bad = [r for r in rows if r.decoded != r.messages]
    if bad:
        print(f"problem: {len(bad)} channels hold messages their schema does not parse",
              file=sys.stderr)  # fmt: skip
    return 1 if bad else 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from stereogrid.cli import demo

    return demo.main(args)


def build_parser(plugins: tuple[str, ...] | None = None) -> argparse.ArgumentParser:
    """The whole command line; `plugins` limits which service modules are imported (all by default)."""
    from stereogrid.runtime import keys
    from stereogrid.runtime.cli_common import (
        add_bus_args,
        add_json_arg,
        add_node_args,
        number,
        whole,
    )

    parser = argparse.ArgumentParser(
        prog="stereogrid", description="stereo vision into 3D evidence grids"
    )
    parser.add_argument("-v", "--verbose", action="store_true")
    parser.add_argument(
        "--debug",
        action="store_true",
        help="a traceback instead of the one-line error (also STEREOGRID_DEBUG=1)",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser(
        "demo", help="the main job: the synthetic office mapped by the real services over the bus"
    )
    p.add_argument("--out", default="out/demo", help="output folder")
    p.add_argument(
        "--frames", type=whole(1, 20), default=20, help="office pairs to map (at most 20)"
    )
    p.add_argument(
        "--graph",
        help="run this single-host graph instead (e.g. deploy/local.json5); default: the robot + "
        "base deployment, deploy/robot_base.json5",
    )
    p.add_argument(
        "--fisheye",
        action="store_true",
        help="the office through a raw fisheye rig, calibrated on the bus by the calibrate "
        "service (flatfish) first",
    )
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("record", help="record bus messages to an MCAP file")
    p.add_argument(
        "output", nargs="?", help="the .mcap file to write (default: its output setting)"
    )
    p.add_argument("--keys", help=f"key expression to record (default {keys.ALL})")
    p.add_argument("--flush-period", type=float, help="close a chunk at least this often (s)")
    add_node_args(p)
    p.set_defaults(func=_cmd_record, settings=record_settings)

    p = sub.add_parser("replay", help="publish an MCAP file back on its keys")
    p.add_argument("input", help="the .mcap file to replay")
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--rate",
        type=number(0, above=True),
        default=1.0,
        help="speed factor against the recorded spacing",
    )
    g.add_argument("--fast", action="store_true", help="as fast as possible")
    p.add_argument("--loop", action="store_true", help="start again at the end")
    p.add_argument("--keys", default=None, help="replay only keys that intersect this expression")
    p.add_argument(
        "--wait", type=number(0), default=0.5, help="seconds to wait for subscribers first"
    )
    add_bus_args(p)
    p.set_defaults(func=_cmd_replay)

    p = sub.add_parser(
        "export-foxglove",
        help="a bus log with Foxglove's well-known schemas beside ours (images, clouds, poses)",
    )
    p.add_argument("input", help="a bus log (.mcap) that `stereogrid record` or a demo wrote")
    p.add_argument("output", help="the .mcap file to write")
    p.add_argument("--views-only", action="store_true", help="leave our own channels out")
    p.add_argument(
        "--occupied",
        type=float,
        default=None,
        help="probability from which a grid cell is shown (default: the grid's, 0.7)",
    )
    p.set_defaults(func=_cmd_export_foxglove)

    p = sub.add_parser("run", help="start a deploy graph's services for one host")
    p.add_argument("graph", help="graph file, e.g. deploy/local.json5")
    p.add_argument(
        "--host", default="", help="which of the graph's hosts this machine is (e.g. robot, base)"
    )
    p.add_argument("--run-dir", default="out/run", help="logs, pids and per-service configs")
    p.add_argument(
        "--duration", type=number(0), default=0.0, help="stop after this many seconds (0 = never)"
    )
    p.add_argument(
        "--no-router", action="store_true", help="do not open the graph's router endpoint here"
    )
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser(
        "validate",
        help="check a graph: every input has a producer of its type, every service's command "
        "exists and its settings resolve",
    )
    p.add_argument("graph")
    p.set_defaults(func=_cmd_validate)

    p = sub.add_parser("status", help="list live services and their last NodeStatus")
    p.add_argument("--timeout", type=number(0, above=True), default=1.0)
    add_bus_args(p)
    p.set_defaults(func=_cmd_status)

    bench = sub.add_parser(
        "bench", help="speed against a peer measured in the same run; last line JSON"
    ).add_subparsers(dest="stage", required=True, metavar="STAGE")
    evals = sub.add_parser(
        "eval", help="accuracy against ground truth; last line JSON"
    ).add_subparsers(dest="stage", required=True, metavar="STAGE")

    from stereogrid.cli import bench_bus, certs

    p = bench.add_parser(
        "deploy", help="robot + base over TLS: link bytes per pair, latency, a cut link"
    )
    add_json_arg(p)
    p.add_argument("--out", default="out/bench_deploy")
    p.add_argument("--frames", type=whole(1), default=20)
    p.add_argument(
        "--rate", type=number(0, above=True), default=10.0, help="the camera's rate (Hz)"
    )
    p.add_argument(
        "--cut-s", type=number(0), default=30.0, help="cut the link this long (0 = no cut)"
    )
    p.set_defaults(
        func=lambda a: __import__("stereogrid.cli.deployment").cli.deployment.bench_main(a)
    )

    p = bench.add_parser(
        "soak", help="robot + base for a long run: memory, descriptors, drops, latency per minute"
    )
    add_json_arg(p)
    p.add_argument("--out", default="out/bench_soak")
    p.add_argument("--minutes", type=number(0.0, above=True), default=60.0)
    p.add_argument(
        "--rate", type=number(0.0, above=True), default=3.0, help="the camera's rate (Hz)"
    )
    p.add_argument(
        "--sample-s", type=number(0.5), default=10.0, help="seconds between process samples"
    )
    p.add_argument("--no-rerun", action="store_true", help="the services log nothing to rerun")
    p.set_defaults(func=lambda a: __import__("stereogrid.cli.soak").cli.soak.bench_main(a))

    p = bench.add_parser("bus", help="a 640×480 StereoFrame between two processes over zenoh")
    add_json_arg(p)
    p.add_argument("--count", type=whole(1), default=1000)
    p.add_argument(
        "--rate",
        type=number(0, above=True),
        default=30.0,
        help="paced rate for the latency phase (Hz)",
    )
    p.add_argument("--no-shm", action="store_true", help="skip the shared-memory phase")
    p.set_defaults(func=bench_bus.main)
    certs.register(sub)
    from stereogrid.cli.conform.cli import add_parser as add_conform

    add_conform(sub)
    from stereogrid.cli.fuzz.cli import add_parser as add_fuzz

    add_fuzz(sub)

    for module in _plugins(PLUGIN_MODULES if plugins is None else plugins):
        module.register(sub, bench, evals)
    return parser


# Each service contributes its commands through `stereogrid.<service>.cli.register(commands, bench,
# evals)`; a service that is not installed (or not built yet) contributes none.
PLUGIN_MODULES = (
    "stereogrid.camera.cli",
    "stereogrid.calibrate.cli",
    "stereogrid.stereo.cli",
    "stereogrid.grid.cli",
    "stereogrid.localize.cli",
    "stereogrid.planner.cli",
    "stereogrid.pipeline.cli",
)


# Which plugin provides which command, so that a command imports only its own service (the services
# import numba, OpenCV and SciPy, seconds of start-up). tests/cli/test_startup.py keeps it true.
PLUGIN_COMMANDS: dict[str, tuple[str, ...]] = {
    "stereogrid.camera.cli": ("camera", "sim"),
    "stereogrid.calibrate.cli": ("calibrate",),
    "stereogrid.stereo.cli": ("stereo", "stereo-sgbm"),
    "stereogrid.grid.cli": ("grid", "grid-octomap", "grid-export", "grid-model"),
    "stereogrid.localize.cli": ("localize", "localize-gicp"),
    "stereogrid.planner.cli": ("planner", "plan", "check-path", "navigate"),
    "stereogrid.pipeline.cli": ("map", "ab"),
}
PLUGIN_STAGES: dict[str, tuple[str, ...]] = {  # "bench STAGE" and "eval STAGE"
    "stereogrid.camera.cli": ("bench sim", "bench camera", "eval sim"),
    "stereogrid.calibrate.cli": ("bench calibrate", "eval calibrate"),
    "stereogrid.stereo.cli": ("bench stereo", "eval stereo"),
    "stereogrid.grid.cli": ("bench rays", "bench sparse", "bench window"),
    "stereogrid.localize.cli": ("bench localize", "eval localize"),
    "stereogrid.planner.cli": ("bench planner", "eval planner"),
    "stereogrid.pipeline.cli": ("bench pipeline", "eval heldout", "eval map", "eval floor"),
}
CORE_COMMANDS = (
    "demo",
    "record",
    "replay",
    "export-foxglove",
    "run",
    "validate",
    "status",
    "certs",
    "conform",
    "fuzz",
)


def plugins_for(argv: list[str]) -> tuple[str, ...] | None:
    """The plugin modules a command line needs: () for core commands, None (all) when unsure."""
    words = [a for a in argv if not a.startswith("-")]
    if not words or any(a in ("-h", "--help") for a in argv):
        return None
    command = words[0]
    if command in ("bench", "eval"):
        if len(words) < 2:
            return None
        stage = f"{command} {words[1]}"
        if stage in ("bench bus", "bench deploy", "bench soak"):
            return ()
        return tuple(m for m, stages in PLUGIN_STAGES.items() if stage in stages) or None
    if command in CORE_COMMANDS:
        return ()
    return tuple(m for m, commands in PLUGIN_COMMANDS.items() if command in commands) or None


def _plugins(names: tuple[str, ...]):
    import importlib

    for name in names:
        try:
            yield importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name is None or not name.startswith(exc.name):
                raise


def main(argv: list[str] | None = None) -> int:
    from stereogrid.runtime.cli_common import setup_logging
    from stereogrid.runtime.memory import keep_freed_memory

    # every command maps frame after frame (the services too): no fresh pages for each one
    keep_freed_memory()
    argv = sys.argv[1:] if argv is None else argv
    args = build_parser(plugins_for(argv)).parse_args(argv)
    setup_logging(args.verbose)
    from stereogrid.cli.errors import command_name

    command = command_name(args)
    if args.command == "bench":  # every bench names the kernels' path and the CPU it ran on
        from stereogrid import simd
        from stereogrid.runtime import cli_common

        cli_common.RESULT_FIELDS.update(simd.describe())
    try:
        return int(args.func(args) or 0)
    except Exception as exc:
        # An operator's mistake is one line that says what to do; a bug keeps its traceback.
        from stereogrid.cli import errors

        message = None if errors.debug_wanted(argv) else errors.describe(exc, command)
        if message is None:
            raise
        print(f"stereogrid {command}: error: {message}", file=sys.stderr, flush=True)
        return errors.EXIT_CODE


if __name__ == "__main__":
    sys.exit(main())
