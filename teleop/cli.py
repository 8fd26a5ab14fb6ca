"""`wristctl teleop NAME`: one subcommand per registered master device (`teleop.device`).

keyboard, master (a CRTK master on zenoh), spacemouse, gamepad and simulate-master are built in;
each device's options and run are its own (docs/teleop.md, docs/howto-device.md). Beside them,
register-camera captures how a master is held relative to the camera's image (`teleop.camera`).
"""

from __future__ import annotations

from typing import Any

from wristctl.teleop import camera
from wristctl.teleop.device import device_class, device_names


def add_parser(sub: Any) -> None:
    """``wristctl teleop`` and a subcommand for every registered device."""
    t = sub.add_parser("teleop", help="operator consoles and master devices")
    ts = t.add_subparsers(dest="teleop_kind", required=True)
    for name in device_names():
        device = device_class(name)()
        p = ts.add_parser(name, help=device.summary, description=device.summary)
        device.add_arguments(p)
        p.set_defaults(func=device.run)
    camera.add_parser(ts)
