"""Command-line options that several subcommands share, declared once: endpoints, prefix, secrets, plant."""

from __future__ import annotations

import argparse

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def add_connect(parser: argparse.ArgumentParser, *, repeatable: bool = False) -> None:
    """--connect EP: the controller's endpoint (one, defaulting to loopback), or endpoints (repeatable)."""
    if repeatable:
        parser.add_argument(
            "--connect", action="append", metavar="EP", help="zenoh endpoint to connect to (repeatable)"
        )
    else:
        parser.add_argument(
            "--connect",
            metavar="EP",
            default=DEFAULT_ENDPOINT,
            help=f"the controller's zenoh endpoint (default {DEFAULT_ENDPOINT})",
        )


def add_prefix(parser: argparse.ArgumentParser) -> None:
    """--prefix NAME: the device prefix of every key."""
    parser.add_argument("--prefix", metavar="NAME", help="device prefix of every key (default wrist)")


def add_secrets(parser: argparse.ArgumentParser, role: str = "operator") -> None:
    """--secrets DIR: the secured profile's folder (as `role` for a client)."""
    parser.add_argument(
        "--secrets",
        metavar="DIR",
        help=f"secrets folder of the secured profile ({role}; default $WRISTCTL_SECRETS or ./secrets "
        "where the profile is asked for)",
    )


def add_tracker_noise(parser: argparse.ArgumentParser) -> None:
    """--tracker-noise-mm, --tracker-noise-deg: the twin plant's tracker noise."""
    parser.add_argument("--tracker-noise-mm", type=float, default=0.0, help="tracker position noise (mm, std)")
    parser.add_argument("--tracker-noise-deg", type=float, default=0.0, help="tracker direction noise (deg, std)")


def add_plant(parser: argparse.ArgumentParser, *, started: bool = False) -> None:
    """--plant motors|twin: what stands behind the simulated motors."""
    parser.add_argument(
        "--plant",
        choices=("motors", "twin"),
        default="motors",
        help=("for a controller this command starts: " if started else "")
        + "twin puts the Cosserat twin behind the motors and a simulated tracker publishes its tip",
    )
