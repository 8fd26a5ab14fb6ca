"""What every streamed device's command shares: its options, the checked configuration, and the stream's run.

`drive(args, source, attach)` opens the wrist's client and a status publisher, lets the device
attach itself to the `TeleopRunner` (`attach(runner, bus, stop)`), and runs the stream until a
signal, ``--duration`` or the device stops it; its last status says what the stream did.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import signal
import threading
import time
from collections.abc import Callable
from typing import Any

from wristctl.config import load_config
from wristctl.config.controller import TeleopConfig, check_teleop
from wristctl.controller import options
from wristctl.controller import protocol as P
from wristctl.controller.client import ERRORS_KEPT, ClientError, WristClient
from wristctl.controller.signals import stop_on_signals
from wristctl.controller.transport import Bus
from wristctl.teleop.mapping import MasterMapping, TeleopState
from wristctl.teleop.runner import TELEOP_STATUS, TeleopRunner, master_session

log = logging.getLogger(__name__)

#: What a device does once the stream is set up: start handing its samples to the runner.
Attach = Callable[[TeleopRunner, Bus, threading.Event], None]


def teleop_options(p: argparse.ArgumentParser) -> None:
    options.add_connect(p)
    add_config(p)
    p.add_argument("--prefix", metavar="WRIST", help="the wrist's key prefix (default wrist)")
    p.add_argument("--scale", type=float, metavar="S", help="motion scaling in (0, 1] (default: controller.toml's)")
    p.add_argument(
        "--filter",
        choices=("bandstop", "lowpass", "one_euro", "none"),
        help="tremor filter (default: controller.toml's)",
    )
    p.add_argument("--rate", type=float, metavar="HZ", help="stream rate (default: controller.toml's)")
    p.add_argument("--enable", action="store_true", help="enable and home the wrist first if it is not ready")
    p.add_argument("--duration", type=float, metavar="S", help="stop after this long (default: until SIGINT)")
    p.add_argument(
        "--status-prefix",
        metavar="NAME",
        help="publish NAME/teleop_status (default: the master's prefix, or spacemouse / gamepad)",
    )


def add_config(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config",
        metavar="DIR",
        help="configuration directory: its controller.toml's [teleop] and [teleop.camera] (default: the embedded one)",
    )


def served_timeout(served: dict[str, Any] | None, prefix: str, config: str | None = None) -> tuple[float, str]:
    """The command_timeout_s a stream must keep to, and whose it is: the running controller's, as it answers on
    `config`; the configuration's (the embedded default, or the `config` directory's) only when none answered or
    the answer lacks it (said on the log)."""
    whose = "the embedded default configuration's" if config is None else f"the configuration {config}'s"
    if served is not None:
        t = served.get("command_timeout_s")
        if isinstance(t, (int, float)) and not isinstance(t, bool) and math.isfinite(t) and t > 0:
            return float(t), f"the running controller's command_timeout_s (served on {prefix}/config)"
        log.warning(
            "the controller's answer on %s/config gives no usable command_timeout_s (%r): the stream rate is "
            "checked against %s",
            prefix,
            t,
            whose,
        )
    default = load_config(config).controller.command_timeout_s
    if served is None:
        log.warning(
            "no controller answered on %s/config: the stream rate is checked against %s command_timeout_s (%g ms), "
            "which the controller that comes may not run",
            prefix,
            whose,
            default * 1e3,
        )
    return default, f"{whose} command_timeout_s (no controller said its own)"


def teleop_config(args: argparse.Namespace, served: dict[str, Any] | None = None) -> TeleopConfig:
    """controller.toml's [teleop] with the command line's --filter and --rate, checked by its rules and the
    stream rate against the command_timeout_s of the controller that answered on config (`served`)."""
    c = load_config(getattr(args, "config", None)).controller
    cfg = c.teleop
    given = []
    if args.filter is not None:
        given.append(f"--filter {args.filter}")
        cfg = dataclasses.replace(cfg, filter=dataclasses.replace(cfg.filter, kind=args.filter))
    if args.rate is not None:
        given.append(f"--rate {args.rate!r}")
        cfg = dataclasses.replace(cfg, rate_hz=args.rate)
    timeout, whose = served_timeout(
        served, getattr(args, "prefix", None) or c.zenoh.prefix, getattr(args, "config", None)
    )
    check_teleop(cfg, timeout, source=", ".join(given) or "controller.toml", timeout_of=whose)
    return cfg


def connect(client: WristClient, args: argparse.Namespace, wait_s: float = 15.0) -> dict[str, Any] | None:
    """The controller's answer on config (None if none came within `wait_s`: said, and waited for by the
    stream; with --enable, an error, since nobody could enable it)."""
    try:
        return client.wait_connected(wait_s)
    except ClientError:
        if getattr(args, "enable", False):
            raise
        return None


def drive(args: argparse.Namespace, source: str, attach: Attach) -> int:
    """Open the wrist client and a status publisher, attach the source (`attach(runner, bus, stop)`), run."""
    try:
        return _drive_on(args, source, attach)
    except KeyboardInterrupt:  # before the stream's own signal handling: while waiting for the controller
        log.info("%s: received SIGINT before streaming: teleoperation stopped; it sent no goal", source)
        return 0


def _drive_on(args: argparse.Namespace, source: str, attach: Attach) -> int:
    settings = load_config(getattr(args, "config", None)).controller.zenoh
    status_prefix = args.status_prefix or source
    with WristClient(connect=[args.connect], prefix=args.prefix, keep_errors=ERRORS_KEPT) as client:
        served = connect(client, args)
        cfg = teleop_config(args, served)
        try:
            mapping = MasterMapping(cfg, scale=args.scale)
        except ValueError as e:
            print(f"wristctl: --scale: {e}")
            return 2
        if args.enable:
            st = client.latest(P.OPERATING_STATE)
            if st is None or st.value["state"] != "ENABLED":
                client.enable()
            st = client.latest(P.OPERATING_STATE)
            if st is None or not st.value["is_homed"]:
                client.home()
        endpoints = getattr(args, "master_connect", None) or [args.connect]
        with master_session(settings, endpoints) as bus:
            pub = bus.publisher(f"{status_prefix}/{TELEOP_STATUS}", reliable=True)
            runner = TeleopRunner(client, mapping, cfg, status=lambda m: pub.put(json.dumps(m).encode()), source=source)
            stop = runner.stop_event
            received = stop_on_signals(stop)
            attach(runner, bus, stop)
            started = time.monotonic()
            runner.run(args.duration)
            if received:
                why = f"received {signal.Signals(received[0]).name}"
            elif stop.is_set():  # neither a signal nor the clock: the device ended its samples
                why = f"the {source} device stopped the stream"
            elif args.duration is not None and time.monotonic() - started >= args.duration:
                why = f"--duration {args.duration:g} s over"
            else:
                why = "stopped"
            stop.set()
            was = runner.mapping.state
            if runner.sent == 0:
                what = "it sent no goal"
            elif was is TeleopState.WAITING:
                what = f"{runner.sent} goals sent, none since streaming stopped"
            else:
                what = (
                    f"{runner.sent} goals sent; the stream ends here: the controller's watchdog brakes the wrist to "
                    "rest and it holds"
                )
            runner.report(TeleopState.WAITING, f"{why}: teleoperation stopped ({was.value}); {what}")
    return 0
