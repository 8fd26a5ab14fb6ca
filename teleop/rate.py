"""Rate devices (a SpaceMouse, a gamepad): what their decoders give the mapping, and the reader that feeds it.

A rate device's decoder is pure: it takes the device's inputs (HID reports, evdev events) one at a
time, as the device or a recording in ``tests/data`` gives them, and says the tilt rate, the clutch
and the operator's presence (`RateDecoder`). `feed_device` hands its changes to a `TeleopRunner`.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from wristctl.teleop.runner import TeleopRunner

log = logging.getLogger(__name__)


def deadband(u: float, band: float) -> float:
    """Deflection u in [-1, 1] with |u| <= band ignored and the rest rescaled to reach 1 again."""
    u = max(-1.0, min(1.0, u))
    m = abs(u)
    if m <= band:
        return 0.0
    return math.copysign((m - band) / (1.0 - band), u)


def tilt_rate(ux: float, uy: float, max_rate: float) -> tuple[float, float, float]:
    """Angular velocity (rad/s, base frame) that tilts the tip towards +x at ux and towards +y at uy.

    Tilting the z axis towards +x is a turn about +y; towards +y, a turn about -x. There is no
    roll component: the wrist cannot roll.
    """
    return (-uy * max_rate, ux * max_rate, 0.0)


@dataclass(frozen=True)
class DeviceState:
    """What a rate device's decoder gives the mapping: angular rate (rad/s), clutch, presence."""

    rate: tuple[float, float, float]
    clutch: bool
    present: bool


class RateDecoder(Protocol):
    """A rate device's decoder, as `feed_device` drives it."""

    def feed_input(self, item: Any) -> bool:
        """Decode one input as the device yields it; False when it carried nothing (a read timeout)."""
        ...

    def state(self) -> DeviceState:
        """The rate, clutch and presence the inputs so far give."""
        ...

    @property
    def rate_samples(self) -> int:
        """How many inputs carried the rate so far, for a device that reports the rate all the while it is
        deflected (each is handed on, so that the mapping's `rate_hold_s` tells a silent device from a steady
        hand); a device whose inputs are only its changes keeps this at 0."""
        ...


def feed_device(runner: TeleopRunner, decoder: RateDecoder, inputs: Iterable[Any], stop: threading.Event) -> None:
    """Feed reports or events to a decoder and its state to the runner (a device reader's thread).

    A SpaceMouse reports all the while its cap is deflected, so each report that carries the
    rotation hands the rate on (the mapping's `rate_hold_s` then tells a device whose rotation
    has fallen silent from a steady hand; its translation and button reports are no sign of the
    rotation's life); a gamepad's events are its changes, handed on as they change. However the
    input ends (its end, an error), the operator is gone and the rate is zero."""
    last: DeviceState | None = None
    rotations = 0
    try:
        for item in inputs:
            if stop.is_set():
                return
            if not decoder.feed_input(item):
                continue
            s = decoder.state()
            if last is None or s.present != last.present:
                runner.push("present", s.present)
            if last is None or s.clutch != last.clutch:
                runner.push("clutch", s.clutch)
            fresh = False
            if decoder.rate_samples != rotations:
                rotations, fresh = decoder.rate_samples, True
            if last is None or s.rate != last.rate or fresh:
                runner.push("rate", s.rate)
            last = s
    finally:
        runner.push("present", False)  # the device went away
        runner.push("rate", (0.0, 0.0, 0.0))


def device_thread(runner: TeleopRunner, decoder: RateDecoder, inputs: Iterable[Any], stop: threading.Event) -> None:
    """`feed_device` on a thread of its own; a device that fails is said on the log and the operator is gone."""

    def read() -> None:
        try:
            feed_device(runner, decoder, inputs, stop)
        except (OSError, RuntimeError) as e:
            log.error("device: %s", e)
            runner.push("present", False)

    threading.Thread(target=read, name="device reader", daemon=True).start()


def read_recording(path: str | Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """A device recording (JSON lines: a header object, then one object per report or event)."""
    lines = [json.loads(s) for s in Path(path).read_text().splitlines() if s.strip()]
    if not lines or "device" not in lines[0]:
        raise ValueError(f"{path}: not a device recording (the first line must name the device)")
    return lines[0], lines[1:]


def paced(
    items: Iterable[tuple[Any, ...]],
    stop: threading.Event,
    speed: float = 1.0,
    after: threading.Event | None = None,
    wait_s: float = 15.0,
) -> Iterator[Any]:
    """A recording's items at their recorded times (the first at once); yields each without its time.
    With `after`, the recording starts once it is set (at most `wait_s` later), as an operator waits
    for the wrist to be ready before touching the device."""
    deadline = time.monotonic() + wait_s
    while after is not None and not after.is_set() and time.monotonic() < deadline:
        if stop.wait(0.01):
            return
    start = time.monotonic()
    t0: float | None = None
    for item in items:
        t = item[0]
        if t0 is None:
            t0 = t
        due = start + (t - t0) / speed
        left = due - time.monotonic()
        if left > 0 and stop.wait(left):
            return
        rest = item[1:]
        yield rest[0] if len(rest) == 1 else rest
