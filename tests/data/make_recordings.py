"""Writes the device recordings in this folder: `python tests/data/make_recordings.py`.

No SpaceMouse or gamepad is attached to the machines this project is built on, so these are
synthetic: byte-exact HID reports and evdev events in the formats the devices send (the report
layout of 3Dconnexion devices; linux/input-event-codes.h for evdev), laid out as an operator
would use them. Each file is JSON lines: a header naming the device (and, for evdev, the axes'
ranges as `InputDevice.absinfo` gives them), then one report or event per line with its time (s).
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _sm(rid: int, *axes: int) -> str:
    return (bytes([rid]) + struct.pack(f"<{len(axes)}h", *axes)).hex()


def spacemouse(path: Path, combined: bool) -> None:
    """Button 1 pressed at 0.2 s; the cap tilted (rx up to +210 counts, a little ry and rz) and back; released at 2.0 s.
    `combined`: translation and rotation in one 13-byte report 1 (SpaceMouse Wireless, Compact);
    else report 1 translation and report 2 rotation (SpaceNavigator, SpaceMouse Pro)."""
    lines = [
        {
            "device": "3Dconnexion SpaceMouse (synthetic)",
            "vendor_id": 0x256F,
            "report_layout": "combined" if combined else "separate",
        }
    ]
    t = 0.0
    lines.append({"t": 0.2, "report": bytes([3, 0x01, 0x00]).hex()})
    for k in range(0, 170):  # 100 Hz, 0.3 s .. 2.0 s
        t = 0.3 + 0.01 * k
        s = min(1.0, (t - 0.3) / 0.3) if t < 1.3 else max(0.0, 1.0 - (t - 1.3) / 0.3)
        rx, ry, rz = round(210 * s), round(-12 * s), round(80 * s)  # rz: twisting the cap (roll): ignored
        tx, ty, tz = round(5 * s), 0, round(-3 * s)
        if combined:
            lines.append({"t": round(t, 4), "report": _sm(1, tx, ty, tz, rx, ry, rz)})
        else:
            lines.append({"t": round(t, 4), "report": _sm(1, tx, ty, tz)})
            lines.append({"t": round(t + 0.001, 4), "report": _sm(2, rx, ry, rz)})
    lines.append({"t": 2.05, "report": bytes([3, 0x00, 0x00]).hex()})
    path.write_text("".join(json.dumps(x) + "\n" for x in lines))


def gamepad(path: Path) -> None:
    """Right trigger pulled (presence) at 0.2 s, A pressed (clutch in) at 0.4 s, left stick up (-20000) for 1 s,
    back to centre, A again (clutch out) at 2.0 s, trigger released at 2.3 s. Xbox-pad ranges (xpad driver)."""
    EV_SYN, EV_KEY, EV_ABS = 0, 1, 3
    ABS_X, ABS_Y, ABS_RZ = 0, 1, 5
    BTN_SOUTH = 0x130
    absinfo = {
        0: [-32768, 32767],
        1: [-32768, 32767],
        2: [0, 1023],
        3: [-32768, 32767],
        4: [-32768, 32767],
        5: [0, 1023],
    }
    lines: list[dict] = [{"device": "Microsoft X-Box 360 pad (synthetic)", "absinfo": absinfo}]

    def ev(t: float, etype: int, code: int, value: int) -> None:
        lines.append({"t": round(t, 4), "type": etype, "code": code, "value": value})
        lines.append({"t": round(t, 4), "type": EV_SYN, "code": 0, "value": 0})

    for k, v in enumerate((200, 600, 1023)):
        ev(0.2 + 0.01 * k, EV_ABS, ABS_RZ, v)
    ev(0.4, EV_KEY, BTN_SOUTH, 1)
    ev(0.5, EV_KEY, BTN_SOUTH, 0)
    for k in range(0, 150):  # 100 Hz stick motion 0.6 .. 2.1 s
        t = 0.6 + 0.01 * k
        s = min(1.0, (t - 0.6) / 0.2) if t < 1.6 else max(0.0, 1.0 - (t - 1.6) / 0.2)
        ev(t, EV_ABS, ABS_Y, round(-20000 * s))
        ev(t, EV_ABS, ABS_X, round(900 * s))  # a little sideways, inside the deadband
    ev(2.2, EV_KEY, BTN_SOUTH, 1)
    ev(2.25, EV_KEY, BTN_SOUTH, 0)
    ev(2.3, EV_ABS, ABS_RZ, 0)
    path.write_text("".join(json.dumps(x) + "\n" for x in lines))


if __name__ == "__main__":
    spacemouse(HERE / "spacemouse-separate.jsonl", combined=False)
    spacemouse(HERE / "spacemouse-combined.jsonl", combined=True)
    gamepad(HERE / "gamepad-xbox.jsonl")
