"""The command line of scenarios and recordings: `wristctl scenario list|show|run|sweep` and `wristctl replay`."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from wristctl.controller import options, replay
from wristctl.controller.scenario_runner import invalid_lines, print_metrics_table, run_scenario
from wristctl.kinematics.figures import FORMATS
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
    run.add_argument(
        "--reset-faults",
        action="store_true",
        help="reset a FAULT the controller is in before the run, and say so in the report (without it a run "
        "refuses to start on a FAULT)",
    )
    options.add_secrets(run)
    options.add_plant(run, started=True)
    options.add_tracker_noise(run)
    run.add_argument(
        "--sim-time",
        action="store_true",
        help="run on simulated time in this process (no zenoh, deterministic, faster than real time)",
    )
    run.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="with --sim-time: override a configuration or operator key (repeatable), e.g. motion.max_jerk=5e4",
    )
    run.set_defaults(func=cmd_run)
    sw = ss.add_parser("sweep", help="run variants of a scenario on simulated time, in parallel, and tabulate them")
    sw.add_argument("name", help="a built-in name or a TOML file")
    sw.add_argument(
        "--set",
        action="append",
        metavar="KEY=V1,V2,...",
        required=True,
        help="a key and its values (repeatable; a grid over all of them); with --random, LO..HI is a range",
    )
    sw.add_argument("--random", type=int, metavar="N", help="N variants drawn at random instead of the grid")
    sw.add_argument("--seed", type=int, default=0, help="seed of --random (default 0)")
    sw.add_argument("--jobs", type=int, metavar="J", help="parallel processes (default: the number of CPUs)")
    sw.add_argument("--dask", metavar="SCHEDULER_ADDRESS", help="run the variants on a dask.distributed cluster")
    sw.add_argument("--out", metavar="DIR", help="output folder (default reports/sweep-NAME)")
    sw.add_argument("--reports", action="store_true", help="also write each variant's full report (plots, MCAP)")
    sw.add_argument("--plant", choices=("motors", "twin"), default="motors", help="the plant of every variant")
    sw.add_argument(
        "--include-invalid",
        action="store_true",
        help="draw invalid variants (a FAULT, a watchdog stop, ...) in the figures too, marked; by default they "
        "are only in the table",
    )
    sw.add_argument(
        "--figures",
        action="append",
        choices=FORMATS,
        default=[],
        help="also write each figure in this format beside its PNG (repeatable): svg or pdf",
    )
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")
    sw.set_defaults(func=cmd_sweep)
    replay.add_arguments(
        sub.add_parser("replay", help="republish a recording's feedback (MCAP) on zenoh, or describe it (replay info)")
    )


def cmd_list(args: argparse.Namespace) -> int:
    for name in builtin_names():
        print(f"{name:20s} {load_scenario(name).description}")
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    s = load_scenario(args.name)
    print(f"{s.name}: {s.duration:.1f} s, {len(s.commands())} commands at {s.operator.rate_hz:g} Hz")
    print(f"wrote {plot_commanded(s, Path(args.plot))}")
    return 0


def _verdict(m: dict[str, Any]) -> int:
    """0 for a valid run; 1, said last again, for an invalid one (its reasons were said first)."""
    if m.get("valid", True):
        return 0
    print(f"{m['scenario']}: INVALID RUN ({'; '.join(m['reasons'])}): exit 1")
    return 1


def cmd_run(args: argparse.Namespace) -> int:
    if args.set and not args.sim_time:
        raise SystemExit("--set needs --sim-time")
    if (args.tracker_noise_mm or args.tracker_noise_deg) and not args.sim_time:
        raise SystemExit(
            "--tracker-noise-mm/--tracker-noise-deg need --sim-time (or go to `wristctl run --plant twin`)"
        )
    if args.reset_faults and args.sim_time:
        raise SystemExit("--reset-faults resets a running controller's FAULT; --sim-time starts a fresh one")
    if args.sim_time:
        from wristctl.controller.simtime import parse_sets, run_scenario_sim

        m = run_scenario_sim(
            args.name,
            args.rate,
            Path(args.report) if args.report else None,
            args.prefix,
            plant=args.plant,
            overrides=parse_sets(args.set),
            tracker_noise_mm=args.tracker_noise_mm,
            tracker_noise_deg=args.tracker_noise_deg,
            progress=not args.no_progress,
        )
        for line in invalid_lines(m):
            print(line)
        print_metrics_table([m])
        te, ol = m.get("tip_error"), (m.get("open_loop") or {}).get("tip_error")
        for label, e in (
            ("tip feedback" if m.get("tip_feedback", {}).get("enabled") else "open loop", te),
            ("open loop", ol),
        ):
            if e:
                print(
                    f"true tip, steady state ({label}): direction RMS {e['direction_rms_deg']:.3f} deg, "
                    f"position RMS {e.get('position_rms_mm', float('nan')):.3f} mm"
                )
        sim = m.get("simulated", {})
        print(f"simulated time: {sim.get('seconds', 0.0):.2f} s in {sim.get('ticks', 0)} ticks")
        print("report: " + ", ".join(m["files"]))
        return _verdict(m)
    m = run_scenario(
        args.name,
        args.connect,
        args.prefix,
        args.rate,
        Path(args.report) if args.report else None,
        progress=not args.no_progress,
        start_if_missing=not args.no_start,
        secrets=args.secrets,
        plant=args.plant,
        reset_faults=args.reset_faults,
    )
    for line in invalid_lines(m):
        print(line)
    if m.get("fault_reset"):
        print(f"a FAULT was reset before the run (--reset-faults): {m['fault_reset']['fault']}")
    print_metrics_table([m])
    print("report: " + ", ".join(m["files"]))
    return _verdict(m)


def cmd_sweep(args: argparse.Namespace) -> int:
    from wristctl.controller.sweep import parse_axes, print_table, sweep

    result = sweep(
        args.name,
        parse_axes(args.set, random=args.random is not None),
        random=args.random,
        seed=args.seed,
        jobs=args.jobs,
        dask=args.dask,
        out=Path(args.out) if args.out else None,
        plant=args.plant,
        reports=args.reports,
        include_invalid=args.include_invalid,
        progress=not args.no_progress,
        figures=tuple(dict.fromkeys(args.figures)),
    )
    print_table(result)
    print("wrote " + ", ".join(str(p) for p in result.files))
    bad = [r for r in result.rows if not r["valid"]]
    if bad:
        print(
            f"{len(bad)} of {len(result.rows)} variants INVALID (variant {', '.join(str(r['variant']) for r in bad)}): "
            + (
                "drawn in the figures, marked"
                if args.include_invalid
                else "left out of the figures (--include-invalid)"
            )
        )
    return 0
