"""`wristctl teleop register-camera`: capture the registration of a master to the endoscope camera's frame.

The operator holds the master as the camera looks (its axis along the camera's view, its x to
the image's right) and presses Enter; the master's orientation then is the camera's frame in the
master's, and the registration (`teleop.mapping.registration_from`) of its first sample after the key
is printed as the lines of
``[teleop.camera]`` that controller.toml takes. Nothing is written: the operator puts them in the
configuration the teleoperation runs with (``--config DIR``).
"""

from __future__ import annotations

import argparse
import sys
import threading
from typing import Any

from wristctl.config import load_config
from wristctl.controller import options
from wristctl.teleop.drive import add_config
from wristctl.teleop.mapping import registration_from
from wristctl.teleop.runner import master_session
from wristctl.teleop.zenoh_master import ZenohMaster

SUMMARY = "capture the master's registration to the camera: hold it as the camera looks, press Enter"


def add_parser(ts: Any) -> None:
    """``wristctl teleop register-camera`` under `ts`, the teleop subcommands."""
    p = ts.add_parser("register-camera", help=SUMMARY, description=SUMMARY)
    p.add_argument("--from", dest="master", required=True, metavar="PREFIX", help="the master's key prefix")
    options.add_connect(p)
    p.add_argument("--master-connect", action="append", metavar="EP", help="endpoint(s) where the master is reachable")
    add_config(p)
    p.set_defaults(func=cmd_register_camera)


#: After Enter, the master's next sample is taken, if it comes within this long (s): one taken while it is held.
CAPTURE_WAIT_S = 2.0


def cmd_register_camera(args: argparse.Namespace) -> int:
    cfg = load_config(args.config).controller
    lock = threading.Lock()
    pressed = threading.Event()
    captured = threading.Event()
    taken: list[list[float]] = []
    refused: list[str] = []

    def inbox(kind: str, value: Any, wall: float | None) -> None:
        with lock:
            if kind == "orientation" and pressed.is_set() and not taken:
                taken.append(value)
                captured.set()
            elif kind == "refused":
                refused.append(str(value))

    with master_session(cfg.zenoh, args.master_connect or [args.connect]) as bus:
        ZenohMaster(bus, args.master, inbox)
        print(
            f"Hold the master {args.master} as the camera looks: its axis along the camera's view, its x to the "
            "image's right. Press Enter to capture (Ctrl-D to give up).",
            flush=True,
        )
        line = sys.stdin.readline()
        if not line:
            print("wristctl: register-camera: no key pressed (input closed): nothing captured", file=sys.stderr)
            return 1
        pressed.set()
        captured.wait(CAPTURE_WAIT_S)
        with lock:
            got = list(taken)
            bad = list(refused)
    if not got:
        said = f"; {len(bad)} sample(s) refused, the last: {bad[-1]}" if bad else ""
        print(
            f"wristctl: register-camera: no {args.master}/measured_cp within {CAPTURE_WAIT_S:g} s of Enter{said}: "
            "nothing captured (is the master publishing, and reachable from --connect / --master-connect?)",
            file=sys.stderr,
        )
        return 1
    reg = registration_from(got[0])
    print(f"captured from {args.master}/measured_cp; put these lines in controller.toml (keep its mount_deg):")
    print("[teleop.camera]")
    print("registration_deg = [" + ", ".join(f"{x:.4f}" for x in reg) + "]")
    return 0
