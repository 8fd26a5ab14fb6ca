"""The 3Dconnexion SpaceMouse: rate control, button 1 held is the clutch (``wristctl teleop spacemouse``).

HID reports: report 1 translation, 2 rotation, 3 buttons; int16 little-endian axes; newer
devices send translation and rotation together in report 1. The cap's tilt gives the tip's tilt
rate; the device sending reports is the operator's presence. The decoder is pure: the device
(`open_spacemouse`, importing hidapi only when called) and the recordings in ``tests/data`` feed
it the same bytes.
"""

from __future__ import annotations

import argparse
import math
import struct
import threading
from collections.abc import Iterable, Iterator, Sequence
from typing import Any

from wristctl.controller.transport import Bus
from wristctl.teleop.device import StreamedDevice, register_device
from wristctl.teleop.rate import DeviceState, deadband, device_thread, paced, read_recording, tilt_rate
from wristctl.teleop.runner import TeleopRunner


class SpaceMouseDecoder:
    """3Dconnexion SpaceMouse HID reports -> tilt rate and clutch (see the module docstring).

    Parameters
    ----------
    max_rate : float
        Tilt rate at full deflection (rad/s).
    deadband : float
        Deflection (fraction of `full_scale`) ignored around rest.
    full_scale : float
        Axis counts at full deflection (about 350 on the SpaceMouse family).

    Axes: rotation rx (the cap tilted about the device's x axis) tilts the tip towards +x, ry
    towards +y; rz (twisting the cap: roll) and the translations are ignored.
    """

    def __init__(self, max_rate: float, deadband: float, full_scale: float = 350.0) -> None:
        self.max_rate = max_rate
        self.deadband = deadband
        self.full_scale = full_scale
        self.translation = (0, 0, 0)
        self.rotation = (0, 0, 0)
        self.buttons = 0
        self.reports = 0
        self.rotation_reports = 0  # the reports that carried the rotation (the rate)

    def feed(self, report: bytes | Sequence[int]) -> None:
        """Decode one HID report (report id first); unknown ids and short reports are ignored."""
        data = bytes(report)
        if not data:
            return
        rid, body = data[0], data[1:]
        if rid == 1 and len(body) >= 6:
            self.translation = struct.unpack_from("<3h", body, 0)
            if len(body) >= 12:  # newer devices: translation and rotation in one report
                self.rotation = struct.unpack_from("<3h", body, 6)
                self.rotation_reports += 1
        elif rid == 2 and len(body) >= 6:
            self.rotation = struct.unpack_from("<3h", body, 0)
            self.rotation_reports += 1
        elif rid == 3 and len(body) >= 1:
            self.buttons = int.from_bytes(body[:4], "little")
        else:
            return
        self.reports += 1

    def state(self) -> DeviceState:
        ux = deadband(self.rotation[0] / self.full_scale, self.deadband)
        uy = deadband(self.rotation[1] / self.full_scale, self.deadband)
        return DeviceState(tilt_rate(ux, uy, self.max_rate), bool(self.buttons & 1), self.reports > 0)

    def feed_input(self, item: bytes | Sequence[int]) -> bool:
        """`feed` one report; False for an empty read (the device's read timeout)."""
        if not item:
            return False
        self.feed(item)
        return True

    @property
    def rate_samples(self) -> int:
        """The reports that carried the rotation: it reports all the while the cap is deflected."""
        return self.rotation_reports


def spacemouse_reports(records: Iterable[dict[str, Any]]) -> Iterator[tuple[float, bytes]]:
    """(t, report bytes) of a SpaceMouse recording."""
    for r in records:
        yield float(r["t"]), bytes.fromhex(r["report"])


#: USB vendor ids of 3Dconnexion devices (Logitech-era and current).
SPACEMOUSE_VENDORS = (0x046D, 0x256F)


def open_spacemouse(path: str | None = None) -> Iterator[bytes]:
    """Reports from the first 3Dconnexion device (or the hidraw `path`), through hidapi (``pip install hidapi``)."""
    try:
        import hid
    except ImportError:
        raise RuntimeError("the SpaceMouse needs hidapi: pip install 'wristctl[devices]'") from None
    dev = hid.device()
    if path is not None:
        dev.open_path(path.encode())
    else:
        found = [d for d in hid.enumerate() if d["vendor_id"] in SPACEMOUSE_VENDORS]
        if not found:
            raise RuntimeError("no 3Dconnexion device found (is it plugged in, and readable by this user?)")
        dev.open_path(found[0]["path"])
    try:
        while True:
            data = dev.read(64, 100)
            if data:
                yield bytes(data)
            else:
                yield b""  # a read timeout: lets the caller notice a stop request
    finally:
        dev.close()


@register_device("spacemouse")
class SpaceMouse(StreamedDevice):
    """Rate control from a 3Dconnexion SpaceMouse, or a recording of one."""

    summary = "rate control from a 3Dconnexion SpaceMouse (button 1 is the clutch)"

    def add_device_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--device", metavar="PATH", help="hidraw path (default: the first 3Dconnexion device)")
        parser.add_argument("--replay", metavar="FILE", help="feed a recording (tests/data) instead of a device")

    def source(self, args: argparse.Namespace) -> str:
        return "spacemouse"

    def attach(self, args: argparse.Namespace, runner: TeleopRunner, bus: Bus, stop: threading.Event) -> None:
        cfg = runner.mapping.cfg
        decoder = SpaceMouseDecoder(math.radians(cfg.max_rate_deg_s), cfg.deadband)
        runner.mapping.rate_hold_s = cfg.master_timeout_s  # it reports all the while it is deflected
        inputs: Iterable[Any]
        if args.replay:
            _header, records = read_recording(args.replay)
            inputs = paced(spacemouse_reports(records), stop, after=runner.ready)
        else:
            inputs = open_spacemouse(args.device)
        device_thread(runner, decoder, inputs, stop)
