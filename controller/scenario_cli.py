"""The command line of scenarios and recordings: `wristctl scenario list|show|run` and `wristctl replay`."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from wristctl.controller import options, replay
from wristctl.controller.scenario_runner import print_metrics_table, run_scenario
from wristctl.scenarios import builtin_names, load_scenario
from wristctl.scenarios.plots import plot_commanded


def add_parsers(sub: Any) -> None:
    sc = sub.add_parser("scenario", help="scripted surgical motion: list, show, run")
    ss = sc.add_subparsers(dest="scenario_command", required=True)
    ss.add_parser("list", help="the built-in scenarios").set_defaults(func=cmd_list)
    show = ss.add_parser("show", help="draw a scenario's commanded path without running it")
    show.add_argument("name")
    show.add_argument("--plot", metavar="FILE.png", required=True)
    show.set_defaults(func=cmd_show)
    run = ss.add_parser("run", help="run a scenario against a controller and write a report")
    run.add_argument("name", help="a built-in name or a TOML file")
    run.add_argument("--rate", type=float, metavar="HZ", help="stream rate (default: the scenario's)")
    run.add_argument("--report", metavar="DIR", help="report folder (default reports/NAME)")
    options.add_connect(run)
    options.add_prefix(run)
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    run.add_argument("--no-start", action="store_true", help="never start a controller when none answers")
    options.add_secrets(run)
    options.add_plant(run, started=True)
    run.set_defaults(func=cmd_run)
    rp = sub.add_parser("replay", help="republish a recording (MCAP) on zenoh")
    rp.add_argument("file")
    rp.add_argument("--speed", type=float, default=1.0, help="playback speed factor")
    options.add_connect(rp)
    rp.add_argument("--topics", choices=replay.TOPICS, default="all",
                    help="what to republish (commands drive a running controller)")
    rp.set_defaults(func=replay.cmd_replay)


def cmd_list(args: argparse.Namespace) -> int:
    for name in builtin_names():
        print(f"{name:20s} {load_scenario(name).description}")
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    s = load_scenario(args.name)
    print(f"{s.name}: {s.duration:.1f} s, {len(s.commands())} commands at {s.operator.rate_hz:g} Hz")
    print(f"wrote {plot_commanded(s, Path(args.plot))}")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    m = run_scenario(args.name, args.connect, args.prefix, args.rate,
                     Path(args.report) if args.report else None, progress=not args.no_progress,
                     start_if_missing=not args.no_start, secrets=args.secrets, plant=args.plant)
    print_metrics_table([m])
    print("report: " + ", ".join(m["files"]))
    return 0
