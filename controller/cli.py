"""The `wristctl` command line: one entry point whose subcommands live with the code they drive."""

from __future__ import annotations

import argparse
import logging
import sys

from config import ConfigError


def build_parser() -> argparse.ArgumentParser:
    from kinematics import cli as kin_cli

    parser = argparse.ArgumentParser(
        prog="wristctl",
        description="Teleoperation control of a miniature parallel continuum wrist.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages to stderr")
    sub = parser.add_subparsers(dest="command", required=True)
    kin_cli.add_parser(sub)
    demo = sub.add_parser("demo", help="show the whole system working on the simulated backend")
    demo.add_argument("--out", default="reports/demo", help="folder for the pictures and reports")
    demo.set_defaults(func=_demo)
    return parser


def _demo(args: argparse.Namespace) -> int:
    from controller.demo import run_demo

    return run_demo(args)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    try:
        if args.command == "kin":
            from kinematics import cli as kin_cli

            return kin_cli.run(args)
        return args.func(args)
    except ConfigError as e:
        print(f"wristctl: configuration error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
