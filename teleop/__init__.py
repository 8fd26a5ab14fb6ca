"""Teleoperation: the clutch mapping (`mapping`), the stream (`runner`), and the master devices, one
module each and registered by name (`device`): the keyboard, a CRTK master on zenoh, the
SpaceMouse, the gamepad and the simulated hand. The built-in devices register themselves here,
so that every one is known once the package is imported.
"""

from wristctl.teleop import gamepad as _gamepad  # noqa: F401  # each device module registers itself
from wristctl.teleop import keyboard as _keyboard  # noqa: F401
from wristctl.teleop import simulated as _simulated  # noqa: F401
from wristctl.teleop import spacemouse as _spacemouse  # noqa: F401
from wristctl.teleop import zenoh_master as _zenoh_master  # noqa: F401
from wristctl.teleop.device import MasterDevice, StreamedDevice, device_class, device_names, register_device
from wristctl.teleop.mapping import MasterMapping, TeleopState
from wristctl.teleop.runner import TeleopRunner

__all__ = [
    "MasterDevice",
    "MasterMapping",
    "StreamedDevice",
    "TeleopRunner",
    "TeleopState",
    "device_class",
    "device_names",
    "register_device",
]
