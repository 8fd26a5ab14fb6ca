"""`wristctl demo` (what `make demo` runs): the whole system on the embedded default.

Starts the controller on the sim backend in the background (a `wristctl run` process on a
free loopback port), runs the `esd-marking` and `esd-dissection` scenarios through it over
zenoh, prints the metrics table and where the reports and plots are, draws the workspace of
both kinematic models, and stops the controller.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from wristctl.config import load_config
from wristctl.controller.client import WristClient
from wristctl.controller.launcher import free_endpoint, start_controller
from wristctl.controller.scenario_runner import print_metrics_table, run_scenario
from wristctl.kinematics import load_model
from wristctl.kinematics.workspace import plot_workspace

SCENARIOS = ("esd-marking", "esd-dissection")


def run_demo(args: argparse.Namespace) -> int:
    t_start = time.monotonic()
    out = Path(args.out)
    endpoint = free_endpoint()
    print(f"starting the controller (sim backend) on {endpoint}; its log goes to wristctl-controller.log")
    ctl = start_controller(endpoint)
    rows = []
    try:
        with WristClient(connect=[endpoint]) as client:
            info = client.wait_connected(30.0)
            print(f"controller up: model {info['model']}, {info['rate_hz']:g} Hz, backend {info['backend']}")
            for name in SCENARIOS:
                print(f"running {name} ...")
                rows.append(run_scenario(name, endpoint, report=out / name, client=client, progress=args.progress))
    finally:
        ctl.stop()
    print_metrics_table(rows)
    for m in rows:
        print(f"{m['scenario']}: " + ", ".join(m["files"]))
    wrist = load_config().wrist
    path = plot_workspace([load_model(wrist, "inconstant"), load_model(wrist, "constant")], out / "workspace.png")
    print(f"workspace of both models: {path}")
    bad = [m["scenario"] for m in rows if m["joints"]["limit_violations"] or m["joints"]["motion_limit_exceeded"]]
    print(
        f"demo finished in {time.monotonic() - t_start:.0f} s; controller stopped"
        + (f"; LIMITS VIOLATED in {', '.join(bad)}" if bad else "; no limit violations")
    )
    return 1 if bad else 0
