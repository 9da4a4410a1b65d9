"""`stereogrid conform SERVICE [--robot R] [--start IMPL] [--json]`: the command over the kit."""

from __future__ import annotations

import argparse
import sys


def add_parser(sub) -> None:
    from stereogrid.runtime.cli_common import add_bus_args, add_json_arg

    from . import CONTRACTS

    p = sub.add_parser(
        "conform",
        help="check a service (running, or started with --start) against its contract "
        "(proto/contracts/SERVICE.md); a pass/fail table",
    )
    p.add_argument("service", choices=CONTRACTS)
    p.add_argument(
        "--start", metavar="IMPL", nargs="?", const="ours",
        help="start this implementation first (bare --start: ours): a name the contract knows (ours; stereo: sgbm, example; "
        "grid: octomap; localize: gicp) or a command line; it is given SG_CONNECT and SG_ROBOT",
    )  # fmt: skip
    p.add_argument("--startup-timeout", type=float, default=120.0, metavar="S",
                   help="seconds for the service to announce itself and answer its first input")  # fmt: skip
    p.add_argument("--step-timeout", type=float, default=60.0, metavar="S",
                   help="seconds for each later input's output")  # fmt: skip
    add_json_arg(p)
    add_bus_args(p)
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from stereogrid.runtime.cli_common import bus_config, print_json

    from . import run

    try:
        report = run(
            args.service, robot=args.robot or "robot1", start=args.start,
            bus_config=None if args.start else bus_config(args),
            startup_s=args.startup_timeout, step_s=args.step_timeout,
        )  # fmt: skip
    except ValueError as exc:
        print(f"stereogrid conform: {exc}", file=sys.stderr)
        return 2
    print(report.table(), flush=True)
    if args.json:
        print_json({**report.summary(), "figures": report.figures})
    return 0 if report.passed else 1
