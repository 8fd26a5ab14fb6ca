"""The CANopen backend: two CiA 402 servo drives in cyclic synchronous position mode, and their emulator.

- `bus`: what both ends of the bus share (the python-can bus, its log, the NMT states);
- `master`: the backend, `CanOpenBackend` (registered as ``canopen``), and its SDO set-up;
- `emulator`: the emulated drives, `DriveEmulator` (CANopen slave nodes moving hal.physics' axes);
- `emulated`: the backend with its emulated drives on its bus (``--emulate-drives``).

`master` and `emulator` import `bus` and never each other (as canopen's ``node/{base,local,remote}``);
`emulated` imports both, and this package all four (tests/unit/hal/test_canopen_imports.py holds it).
"""

from wristctl.hal.canopen.bus import LightVirtualBus, LoggedBus, open_bus, open_logger
from wristctl.hal.canopen.emulated import EmulatedCanOpenBackend, with_emulated_drives
from wristctl.hal.canopen.emulator import DriveEmulator, EmulatedDrive, run_emulator, serve
from wristctl.hal.canopen.master import (
    CanOpenBackend,
    configure_pdos,
    has_no_following_error_time,
    has_rpdo_deadline,
    no_following_error_time,
    no_watchdog,
    pdo_layout,
    settings,
    watches_heartbeat,
    write_interpolation_period,
)

__all__ = [
    "CanOpenBackend",
    "DriveEmulator",
    "EmulatedCanOpenBackend",
    "EmulatedDrive",
    "LightVirtualBus",
    "LoggedBus",
    "configure_pdos",
    "has_no_following_error_time",
    "has_rpdo_deadline",
    "watches_heartbeat",
    "no_following_error_time",
    "no_watchdog",
    "open_bus",
    "open_logger",
    "pdo_layout",
    "write_interpolation_period",
    "run_emulator",
    "serve",
    "settings",
    "with_emulated_drives",
]
