"""A master device from outside the package, as a lab would write one: a hand that tilts by a set angle.

It is one module and one registration (`register_device`); a distribution declares it as an entry
point of ``wristctl.devices`` (tests/sim/test_teleop_device.py makes one in a temporary folder). Once
the wrist is ready it presses the clutch, turns the hand from rest by ``--tilt-deg`` about the
horizontal axis at ``--axis-deg`` from the master's x axis over one second, and holds it; it stops
the stream once the wrist has held still for half a second, or at ``--duration``.
"""

from __future__ import annotations

import argparse
import math
import threading
import time

from wristctl.controller.transport import Bus
from wristctl.teleop import StreamedDevice, TeleopRunner, TeleopState, register_device

#: The hand's sample rate (Hz), and how still the wrist must hold to count as arrived (rad per sample).
RATE_HZ = 100.0
STILL_RAD = 2e-5


def hand(tilt: float, axis: float, progress: float) -> list[float]:
    """The hand's orientation [w, x, y, z]: `progress` (0 to 1) of the turn by `tilt` about (cos axis, sin axis, 0)."""
    a = tilt * min(1.0, max(0.0, progress))
    s = math.sin(a / 2.0)
    return [math.cos(a / 2.0), math.cos(axis) * s, math.sin(axis) * s, 0.0]


@register_device("lab-tilt")
class LabTilt(StreamedDevice):
    """A hand that tilts by a set angle once the wrist is ready."""

    summary = "a hand that tilts by a set angle once the wrist is ready (a lab's own device)"

    def add_device_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--tilt-deg", type=float, required=True, help="how far the hand turns (deg)")
        parser.add_argument("--axis-deg", type=float, default=0.0, help="the turn's axis, from the master's x (deg)")

    def source(self, args: argparse.Namespace) -> str:
        return "lab"

    def attach(self, args: argparse.Namespace, runner: TeleopRunner, bus: Bus, stop: threading.Event) -> None:
        tilt, axis = math.radians(args.tilt_deg), math.radians(args.axis_deg)

        def play() -> None:
            period = 1.0 / RATE_HZ
            runner.push("present", True)
            runner.push("clutch", False)
            engaged_at: float | None = None
            last = None
            still_since: float | None = None
            while not stop.wait(period):
                now = time.monotonic()
                progress = 0.0 if engaged_at is None else (now - engaged_at)
                runner.push("orientation", hand(tilt, axis, progress))
                if engaged_at is None:
                    if runner.ready.is_set():
                        runner.push("clutch", True)
                        if runner.mapping.state is TeleopState.FOLLOWING:
                            engaged_at = now
                    continue
                d = runner.mapping.wrist_direction
                if progress > 1.0 and d is not None and last is not None:
                    moved = float(sum((a - b) ** 2 for a, b in zip(d, last)) ** 0.5)
                    still_since = (still_since or now) if moved < STILL_RAD else None
                    if still_since is not None and now - still_since > 0.5:
                        stop.set()  # arrived and held: the stream ends, the wrist holds where it is
                last = d

        threading.Thread(target=play, name="lab-tilt", daemon=True).start()
