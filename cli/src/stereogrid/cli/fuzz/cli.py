"""`stereogrid fuzz SERVICE [--cases N] [--seed S] [--json]`: the command over the campaign."""

from __future__ import annotations

import argparse
import sys


def add_parser(sub) -> None:
    from stereogrid.runtime.cli_common import add_json_arg, seed

    from . import SERVICES

    p = sub.add_parser(
        "fuzz",
        help="start a service on a loopback bus and throw hostile inputs at it; after each: "
        "alive, the rejection counted, its state unchanged (a pass/fail table)",
    )
    p.add_argument("service", choices=SERVICES)
    p.add_argument(
        "--cases", type=int, default=100, metavar="N", help="how many cases (default 100)"
    )
    p.add_argument("--seed", type=seed, default=0, metavar="S", help="the campaign's seed")
    p.add_argument("--start", metavar="CMD", default=None,
                   help="the implementation to start (a command line; default: ours); it is given "
                   "SG_CONNECT, SG_ROBOT and SG_STATUS_PERIOD_S")  # fmt: skip
    p.add_argument("--startup-timeout", type=float, default=180.0, metavar="S",
                   help="seconds for the service to start and take its first inputs")  # fmt: skip
    p.add_argument("--step-timeout", type=float, default=10.0, metavar="S",
                   help="seconds for each case's count or reply")  # fmt: skip
    add_json_arg(p)
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from stereogrid.runtime.cli_common import print_json

    from . import run

    try:
        command = None
        if args.start:
            from stereogrid.cli.conform.kit import command_for

            command = command_for(args.start, {})
        report = run(args.service, cases=args.cases, seed=args.seed, command=command,
                     startup_s=args.startup_timeout, step_s=args.step_timeout)  # fmt: skip
    except ValueError as exc:
        print(f"stereogrid fuzz: {exc}", file=sys.stderr)
        return 2
    print(report.table(), flush=True)
    if args.json:
        print_json(report.summary())
    return 0 if report.passed else 1
