"""An evdev gamepad (Linux): rate control, the right trigger is presence, A toggles the clutch
(``wristctl teleop gamepad``).

The left stick gives the tilt rate, the right trigger held past half-way means the operator is
present, button A toggles the clutch. The decoder is pure: the device (`open_gamepad`, importing
python-evdev only when called) and the recordings in ``tests/data`` feed it the same events.
"""

from __future__ import annotations

import argparse
import math
import threading
from collections.abc import Iterable, Iterator
from typing import Any

from wristctl.controller.transport import Bus
from wristctl.teleop.device import StreamedDevice, register_device
from wristctl.teleop.rate import DeviceState, deadband, device_thread, paced, read_recording, tilt_rate
from wristctl.teleop.runner import TeleopRunner

#: Linux input event types and codes (linux/input-event-codes.h).
EV_SYN, EV_KEY, EV_ABS = 0, 1, 3
ABS_X, ABS_Y, ABS_Z, ABS_RX, ABS_RY, ABS_RZ = 0, 1, 2, 3, 4, 5
BTN_SOUTH, BTN_TR2 = 0x130, 0x139


class GamepadDecoder:
    """Linux evdev gamepad events -> tilt rate, presence and clutch (see the module docstring).

    Parameters
    ----------
    absinfo : dict
        ``{code: (minimum, maximum)}`` of the absolute axes, as the device reports them
        (``InputDevice.absinfo(code)``); sticks are centred between the two.
    max_rate, deadband : float
        As for `teleop.spacemouse.SpaceMouseDecoder`.

    Left stick up (ABS_Y below centre) tilts the tip towards +x, right (ABS_X) towards +y; the
    right trigger (ABS_RZ, or the digital BTN_TR2) held past half-way is presence; BTN_SOUTH (A)
    toggles the clutch, which is released when presence is lost.
    """

    def __init__(self, absinfo: dict[int, tuple[int, int]], max_rate: float, deadband: float) -> None:
        self.absinfo = dict(absinfo)
        self.max_rate = max_rate
        self.deadband = deadband
        self.axes: dict[int, float] = {}
        self.trigger_button = False
        self.clutch = False
        self._present = False

    def _norm(self, code: int, value: int, centred: bool) -> float:
        lo, hi = self.absinfo.get(code, (-32768, 32767))
        if hi <= lo:
            return 0.0
        if centred:
            return (value - (lo + hi) / 2.0) / ((hi - lo) / 2.0)
        return (value - lo) / (hi - lo)

    def feed(self, etype: int, code: int, value: int) -> None:
        """Decode one input event."""
        if etype == EV_ABS:
            self.axes[code] = self._norm(code, value, centred=code not in (ABS_Z, ABS_RZ))
        elif etype == EV_KEY:
            if code == BTN_TR2:
                self.trigger_button = value != 0
            elif code == BTN_SOUTH and value == 1 and self.present:
                self.clutch = not self.clutch
        else:
            return
        present = self.present
        if present != self._present:
            self._present = present
            if not present:
                self.clutch = False

    @property
    def present(self) -> bool:
        return self.trigger_button or self.axes.get(ABS_RZ, 0.0) > 0.5

    def state(self) -> DeviceState:
        ux = deadband(-self.axes.get(ABS_Y, 0.0), self.deadband)
        uy = deadband(self.axes.get(ABS_X, 0.0), self.deadband)
        return DeviceState(tilt_rate(ux, uy, self.max_rate), self.clutch, self.present)

    def feed_input(self, item: tuple[int, int, int]) -> bool:
        """`feed` one event (type, code, value)."""
        self.feed(*item)
        return True

    @property
    def rate_samples(self) -> int:
        """0: its events are its changes, each handed on as it changes."""
        return 0


def gamepad_events(records: Iterable[dict[str, Any]]) -> Iterator[tuple[float, int, int, int]]:
    """(t, type, code, value) of a gamepad recording."""
    for r in records:
        yield float(r["t"]), int(r["type"]), int(r["code"]), int(r["value"])


def gamepad_absinfo(header: dict[str, Any]) -> dict[int, tuple[int, int]]:
    """The absinfo of a gamepad recording's header, ``{code: (minimum, maximum)}``."""
    return {int(k): (int(v[0]), int(v[1])) for k, v in header.get("absinfo", {}).items()}


def open_gamepad(path: str | None = None) -> tuple[dict[int, tuple[int, int]], Iterator[tuple[int, int, int]]]:
    """The absinfo and the events of an evdev gamepad (`path`, or the first with sticks), through python-evdev."""
    try:
        import evdev
    except ImportError:
        raise RuntimeError("the gamepad needs python-evdev (Linux): pip install 'wristctl[devices]'") from None
    if path is None:
        for p in evdev.list_devices():
            d = evdev.InputDevice(p)
            if EV_ABS in d.capabilities() and ABS_X in [c for c, *_ in d.capabilities().get(EV_ABS, [])]:
                path = p
                break
        if path is None:
            raise RuntimeError("no evdev device with sticks found (is a gamepad plugged in? /dev/input permissions?)")
    dev = evdev.InputDevice(path)
    absinfo = {}
    for code, info in dev.capabilities(absinfo=True).get(EV_ABS, []):
        absinfo[int(code)] = (int(info.min), int(info.max))

    def events() -> Iterator[tuple[int, int, int]]:
        for e in dev.read_loop():
            yield int(e.type), int(e.code), int(e.value)

    return absinfo, events()


@register_device("gamepad")
class Gamepad(StreamedDevice):
    """Rate control from an evdev gamepad, or a recording of one."""

    summary = "rate control from an evdev gamepad (right trigger: present, A: clutch)"

    def add_device_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument(
            "--device", metavar="PATH", help="/dev/input/eventN (default: the first device with sticks)"
        )
        parser.add_argument("--replay", metavar="FILE", help="feed a recording (tests/data) instead of a device")

    def source(self, args: argparse.Namespace) -> str:
        return "gamepad"

    def attach(self, args: argparse.Namespace, runner: TeleopRunner, bus: Bus, stop: threading.Event) -> None:
        cfg = runner.mapping.cfg
        inputs: Iterable[Any]
        if args.replay:
            header, records = read_recording(args.replay)
            absinfo, inputs = gamepad_absinfo(header), paced(gamepad_events(records), stop, after=runner.ready)
        else:
            absinfo, inputs = open_gamepad(args.device)
        decoder = GamepadDecoder(absinfo, math.radians(cfg.max_rate_deg_s), cfg.deadband)
        device_thread(runner, decoder, inputs, stop)
