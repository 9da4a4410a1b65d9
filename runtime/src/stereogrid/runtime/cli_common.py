"""What every command line shares (each service's cli.py and the `stereogrid` command): bus and
node arguments and their translation into runtime configs, logging, the --json result line."""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys

from stereogrid import simd
from stereogrid.runtime.bus import BusConfig
from stereogrid.runtime.node import NodeConfig, node_config_from_env
from stereogrid.runtime.recording import RecordingConfig


def add_bus_args(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("bus")
    g.add_argument(
        "--zenoh", metavar="FILE", help="zenoh json5 config (e.g. deploy/zenoh/peer_loopback.json5)"
    )
    g.add_argument("--mode", choices=["peer", "client", "router"], help="zenoh mode")
    g.add_argument("--listen", action="append", metavar="ENDPOINT", help="e.g. tcp/127.0.0.1:7447")
    g.add_argument("--connect", action="append", metavar="ENDPOINT", help="e.g. tcp/127.0.0.1:7447")
    g.add_argument(
        "--multicast", action="store_true", help="turn multicast scouting on (off by default)"
    )
    g.add_argument("--robot", default=None, help="robot name in the key space (default robot1)")


def add_node_args(parser: argparse.ArgumentParser) -> None:
    add_bus_args(parser)
    g = parser.add_argument_group("node")
    g.add_argument("--config", metavar="FILE", help="service config (json5) over the defaults")
    g.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="override one config field"
    )
    g.add_argument("--rerun", metavar="SINK", help="off, file:PATH.rrd or grpc:URL")
    g.add_argument("--resolved-config", metavar="FILE", help="write the resolved config here")
    g.add_argument(
        "--simd",
        choices=simd.MODES,
        help=f"vector kernels (auto) or their portable twins (off); default ${simd.ENV} or auto",
    )


def bus_config(args: argparse.Namespace) -> BusConfig:
    return BusConfig(
        config_file=args.zenoh,
        mode=args.mode,
        listen=args.listen,
        connect=args.connect,
        multicast_scouting=True if args.multicast else (None if args.zenoh else False),
    )


def node_config(args: argparse.Namespace) -> NodeConfig:
    rerun = RecordingConfig()
    spec = getattr(args, "rerun", None)
    if spec:
        if spec == "off":
            rerun = RecordingConfig(sink="off")
        elif spec.startswith("file:"):
            rerun = RecordingConfig(sink="file", path=spec[5:])
        elif spec.startswith("grpc:"):
            rerun = RecordingConfig(sink="grpc", url=spec[5:])
        else:
            raise SystemExit(f"--rerun {spec!r}: expected off, file:PATH or grpc:URL")
    config = NodeConfig(
        robot=args.robot or "robot1",
        bus=bus_config(args),
        rerun=rerun,
        resolved_config_path=getattr(args, "resolved_config", None) or "",
        simd=getattr(args, "simd", None) or "",
    )
    resolved = node_config_from_env(config)
    if args.robot:
        resolved.robot = args.robot
    return resolved


def seed(text: str) -> int:
    """An argparse type for --seed: a whole number 0 .. 2**32 - 1 (what numpy's generators take)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not 0 <= value < 2**32:
        raise argparse.ArgumentTypeError(f"{value} is out of range: a seed is 0 .. 4294967295")
    return value


def whole(minimum: int = 0, maximum: int | None = None):
    """An argparse type: a whole number in [minimum, maximum] (a count, a size, a repeat)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if value < minimum or (maximum is not None and value > maximum):
            most = f" and at most {maximum}" if maximum is not None else ""
            raise argparse.ArgumentTypeError(f"{value} is out of range: at least {minimum}{most}")
        return value

    return parse


def number(minimum: float = 0.0, *, above: bool = False):
    """An argparse type: a finite number >= minimum (> minimum with `above`): seconds, rates."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not math.isfinite(value) or value < minimum or (above and value == minimum):
            bound = f"more than {minimum:g}" if above else f"at least {minimum:g}"
            raise argparse.ArgumentTypeError(f"{text} is out of range: {bound}")
        return value

    return parse


def setup_logging(verbose: bool = False) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )


def add_json_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--json",
        action="store_true",
        help="print only the result, as one JSON object on the last line",
    )


# The sim office's floors (stereogrid.camera.worlds.CARPETS; a test keeps the two equal). Here,
# not there, so that a command can offer the flag without importing the camera package.
CARPETS = ("weak", "textured")


def add_carpet_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--carpet", choices=CARPETS, default="weak", help="the sim office's floor")


# Fields every JSON result of this process carries besides its own: `stereogrid bench` puts the
# kernels' path and the CPU here (stereogrid.simd.describe()), so that each bench's figures say
# which code made them, whichever service the bench lives in.
RESULT_FIELDS: dict = {}


def print_json(result: dict) -> None:
    """The last line of every --json command: one JSON object."""
    sys.stdout.flush()
    print(json.dumps({**RESULT_FIELDS, **result}, sort_keys=True), flush=True)
