"""A CRTK master on zenoh (``wristctl teleop master --from PREFIX``): its orientation, presence and clutch.

Keys under the master's prefix: ``{master}/measured_cp`` (``orientation`` [w, x, y, z], an
optional ``stamp``), ``{master}/operator_present`` and ``{master}/clutch`` (``{"value": bool}``).
"""

from __future__ import annotations

import argparse
import threading
from collections.abc import Callable
from typing import Any

from wristctl.controller import protocol as P
from wristctl.controller.transport import Bus
from wristctl.teleop.device import StreamedDevice, register_device
from wristctl.teleop.runner import MASTER_CLUTCH, MASTER_MEASURED_CP, MASTER_OPERATOR_PRESENT, TeleopRunner


def _number(v: Any, what: str) -> float:
    """A JSON number of a master sample (not a bool, a string or an integer of many digits)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{what} must be a number, got {str(v)[:40]!r}")
    return float(v)


def _flag(payload: bytes) -> bool:
    msg = P.load_json(payload)
    if not isinstance(msg, dict) or not isinstance(msg.get("value"), bool):
        raise ValueError(f'expected {{"value": bool}}, got {payload[:80]!r}')
    return bool(msg["value"])


class ZenohMaster:
    """Subscribes to a CRTK master's keys and hands their samples to `inbox` (on zenoh's threads).

    `inbox(kind, value, wall_stamp)` gets ("orientation", [w, x, y, z]), ("present", bool) or
    ("clutch", bool), and ("refused", why) for a sample that could not be read. With `invert_clutch`,
    a clutch value of true means released (a dVRK clutch pedal: pressed frees the master).
    """

    def __init__(
        self, bus: Bus, prefix: str, inbox: Callable[[str, Any, float | None], None], invert_clutch: bool = False
    ) -> None:
        self.prefix = prefix
        self.bad = 0
        self.last_bad = ""

        def guard(fn: Callable[[bytes], None]) -> Callable[[str, bytes], None]:
            def cb(key: str, payload: bytes) -> None:
                try:
                    fn(payload)
                except (ValueError, TypeError, KeyError) as e:  # a bad sample is skipped, counted and said
                    self.bad += 1
                    self.last_bad = f"{key}: {type(e).__name__}: {str(e)[:160]}"
                    inbox("refused", self.last_bad, None)

            return cb

        def on_cp(payload: bytes) -> None:
            msg = P.load_json(payload)  # the commands' decoder: bounded digits and nesting, no NaN
            if not isinstance(msg, dict):
                raise ValueError(f"expected a JSON object, got {type(msg).__name__}")
            q = msg["orientation"]
            if not isinstance(q, list):
                raise ValueError(f"orientation must be a list of 4 numbers, got {str(q)[:40]!r}")
            stamp = msg.get("stamp")
            inbox(
                "orientation",
                [_number(x, "orientation") for x in q],
                None if stamp is None else _number(stamp, "stamp"),
            )

        bus.subscribe(f"{prefix}/{MASTER_MEASURED_CP}", guard(on_cp))
        bus.subscribe(f"{prefix}/{MASTER_OPERATOR_PRESENT}", guard(lambda b: inbox("present", _flag(b), None)))
        bus.subscribe(f"{prefix}/{MASTER_CLUTCH}", guard(lambda b: inbox("clutch", _flag(b) != invert_clutch, None)))


@register_device("master")
class ZenohMasterDevice(StreamedDevice):
    """A CRTK master on zenoh, followed through the clutch."""

    summary = "follow a CRTK master on zenoh through a clutch"

    def add_device_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument(
            "--from",
            dest="master",
            required=True,
            metavar="PREFIX",
            help="the master's key prefix: PREFIX/measured_cp, PREFIX/operator_present, PREFIX/clutch",
        )
        parser.add_argument(
            "--master-connect",
            action="append",
            metavar="EP",
            help="endpoint(s) where the master is reachable (default: --connect; peers met there are found)",
        )
        parser.add_argument(
            "--invert-clutch",
            action="store_true",
            help="clutch true means released (a dVRK clutch pedal: pressed frees the master)",
        )

    def source(self, args: argparse.Namespace) -> str:
        return str(args.master)

    def attach(self, args: argparse.Namespace, runner: TeleopRunner, bus: Bus, stop: threading.Event) -> None:
        ZenohMaster(bus, args.master, runner.push, invert_clutch=args.invert_clutch)
