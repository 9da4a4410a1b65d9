"""`stereogrid certs init DIR`: the CA and the host certificates of a robot + base deployment."""

from __future__ import annotations

import argparse
import sys

DESCRIPTION = """\
Make a CA (DIR/ca.pem, DIR/ca.key) and, for the robot host and the base host, a key and a
certificate signed by it (DIR/HOST.pem, DIR/HOST.key; keys readable by their owner only).

Each certificate's common name is its host's name in the deploy graph (--robot, --base): the
routers' access control lets the other host's router in by that name, so the names given here must
be the ones the graph's TLS/ACL settings use. --robot is the robot host's name, not the robot's name
in the key space (sg/@v1/ROBOT/...).

A router connecting to tls/ADDRESS:PORT checks that ADDRESS is in the server's certificate: give the
base's address with --ip or --dns (both may repeat; localhost and 127.0.0.1 are always included).
Copy ca.pem and a host's own two files to that host; ca.key stays with whoever signs certificates.
"""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("certs", help="TLS certificates for a robot + base deployment")
    commands = p.add_subparsers(dest="certs_command", required=True, metavar="COMMAND")
    init = commands.add_parser(
        "init",
        help="make the CA and the robot's and base's certificates",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    init.add_argument("directory", metavar="DIR", help="folder for the files (made if missing)")
    init.add_argument(
        "--robot", default="robot", help="the robot host's name, its certificate's CN (robot)"
    )
    init.add_argument(
        "--base", default="base", help="the base host's name, its certificate's CN (base)"
    )
    init.add_argument("--days", type=int, default=365, help="validity in days (365)")
    init.add_argument(
        "--ip", action="append", default=[], metavar="ADDRESS", help="an IP for the certificates"
    )
    init.add_argument(
        "--dns", action="append", default=[], metavar="NAME", help="a DNS name for them"
    )
    init.add_argument(
        "--force",
        action="store_true",
        help="replace an existing CA (its certificates stop working)",
    )
    init.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from stereogrid.runtime import security

    try:
        written = security.init_certs(
            args.directory,
            [args.robot, args.base],
            days=args.days,
            dns_names=list(dict.fromkeys(["localhost", *args.dns])),
            ip_addresses=list(dict.fromkeys(["127.0.0.1", *args.ip])),
            force=args.force,
        )
    except security.SecurityError as exc:
        print(f"stereogrid certs init: {exc}", file=sys.stderr)
        return 2
    first = next(iter(written.values()))
    print(f"wrote {first.ca} and {first.ca.with_name(security.CA_KEY)} (the CA)")
    for host, certs in written.items():
        print(f"wrote {certs.cert} and {certs.key} ({host}, valid {args.days} days)")
    return 0
