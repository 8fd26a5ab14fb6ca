"""The CiA 402 drive profile as hal.canopen (the master and the emulated drives) uses it: objects, PDO layout, state machine, error codes.

Both sides of the bus share these definitions: the backend (the CANopen master) and the drive
emulator (a CANopen slave). Nothing here touches a bus.
"""

from __future__ import annotations

import enum
import struct
from functools import lru_cache
from pathlib import Path
from typing import Any

from wristctl.hal.interface import FaultCode

# ---------------------------------------------------------------- objects (index, subindex)
DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
SYNC_COB_ID = 0x1005
CYCLE_PERIOD = 0x1006  # communication cycle period (us)
CONSUMER_HEARTBEAT = 0x1016  # :01 consumer heartbeat time: producer node id << 16 | time (ms)
HEARTBEAT_PRODUCER = 0x1017  # producer heartbeat time (ms)
ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
ABORT_CONNECTION_OPTION = 0x6007  # what the drive does when its connection is lost: 1 fault, 2 disable, 3 quick stop
QUICK_STOP_OPTION = 0x605A
MODES_OF_OPERATION = 0x6060
MODES_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
FOLLOWING_ERROR_WINDOW = 0x6065  # counts
FOLLOWING_ERROR_TIMEOUT = 0x6066  # ms
VELOCITY_ACTUAL = 0x606C
TARGET_POSITION = 0x607A
SOFTWARE_POSITION_LIMIT = 0x607D  # :01 min, :02 max (counts)
HOMING_METHOD = 0x6098
HOMING_SPEEDS = 0x6099  # :01 search for switch, :02 search for zero (counts/s)
HOMING_ACCELERATION = 0x609A  # counts/s^2
VELOCITY_OFFSET = 0x60B1
INTERPOLATION_PERIOD = 0x60C2  # :01 value, :02 index (period = value * 10**index s)
DIGITAL_INPUTS = 0x60FD
SUPPORTED_MODES = 0x6502

SYNC_ID = 0x80
MODE_HOMING = 6
MODE_CSP = 8
SUPPORTED_CSP, SUPPORTED_HOMING = 1 << 7, 1 << 5  # bits of 0x6502

#: The PDO mapping hal.canopen configures: (pdo number, [(index, subindex, bits), ...], struct).
#: RPDO1 controlword, target position, mode; RPDO2 velocity offset; TPDO1 statusword, position
#: actual, mode display; TPDO2 velocity actual, error code. Each fits a classic 8-byte frame.
RPDO1 = ((CONTROLWORD, 0, 16), (TARGET_POSITION, 0, 32), (MODES_OF_OPERATION, 0, 8))
RPDO2 = ((VELOCITY_OFFSET, 0, 32),)
TPDO1 = ((STATUSWORD, 0, 16), (POSITION_ACTUAL, 0, 32), (MODES_DISPLAY, 0, 8))
TPDO2 = ((VELOCITY_ACTUAL, 0, 32), (ERROR_CODE, 0, 16))
RPDO1_STRUCT = struct.Struct("<Hib")
RPDO2_STRUCT = struct.Struct("<i")
TPDO1_STRUCT = struct.Struct("<Hib")
TPDO2_STRUCT = struct.Struct("<iH")

# ---------------------------------------------------------------- controlword
CW_SWITCH_ON = 0x01
CW_ENABLE_VOLTAGE = 0x02
CW_QUICK_STOP = 0x04  # active low: 0 = quick stop
CW_ENABLE_OPERATION = 0x08
CW_HOMING_START = 0x10  # homing mode: operation start (rising edge), 0 interrupts
CW_FAULT_RESET = 0x80  # rising edge
CW_HALT = 0x100

SHUTDOWN = 0x06
SWITCH_ON = 0x07
ENABLE_OPERATION = 0x0F
DISABLE_VOLTAGE = 0x00
QUICK_STOP = 0x02


class Command(enum.Enum):
    DISABLE_VOLTAGE = "disable voltage"
    QUICK_STOP = "quick stop"
    SHUTDOWN = "shutdown"
    SWITCH_ON = "switch on"
    ENABLE_OPERATION = "enable operation"


def command_of(cw: int) -> Command:
    """The device-control command a controlword carries (CiA 402 table; fault reset is its edge)."""
    if not cw & CW_ENABLE_VOLTAGE:
        return Command.DISABLE_VOLTAGE
    if not cw & CW_QUICK_STOP:
        return Command.QUICK_STOP
    if not cw & CW_SWITCH_ON:
        return Command.SHUTDOWN
    if not cw & CW_ENABLE_OPERATION:
        return Command.SWITCH_ON
    return Command.ENABLE_OPERATION


# ---------------------------------------------------------------- statusword
SW_READY = 0x01
SW_SWITCHED_ON = 0x02
SW_OPERATION_ENABLED = 0x04
SW_FAULT = 0x08
SW_VOLTAGE_ENABLED = 0x10
SW_QUICK_STOP = 0x20  # active low: 0 = quick stop active
SW_SWITCH_ON_DISABLED = 0x40
SW_WARNING = 0x80
SW_REMOTE = 0x200
SW_TARGET_REACHED = 0x400
SW_INTERNAL_LIMIT = 0x800
SW_OMS12 = 0x1000  # CSP: drive follows the target; homing: homing attained
SW_OMS13 = 0x2000  # CSP: following error; homing: homing error


class State(enum.Enum):
    """The CiA 402 power state machine's states."""

    NOT_READY = "not ready to switch on"
    SWITCH_ON_DISABLED = "switch on disabled"
    READY_TO_SWITCH_ON = "ready to switch on"
    SWITCHED_ON = "switched on"
    OPERATION_ENABLED = "operation enabled"
    QUICK_STOP_ACTIVE = "quick stop active"
    FAULT_REACTION_ACTIVE = "fault reaction active"
    FAULT = "fault"


#: state -> the statusword's state bits
STATE_BITS = {
    State.NOT_READY: 0x00,
    State.SWITCH_ON_DISABLED: SW_SWITCH_ON_DISABLED,
    State.READY_TO_SWITCH_ON: SW_QUICK_STOP | SW_READY,
    State.SWITCHED_ON: SW_QUICK_STOP | SW_SWITCHED_ON | SW_READY,
    State.OPERATION_ENABLED: SW_QUICK_STOP | SW_OPERATION_ENABLED | SW_SWITCHED_ON | SW_READY,
    State.QUICK_STOP_ACTIVE: SW_OPERATION_ENABLED | SW_SWITCHED_ON | SW_READY,
    State.FAULT_REACTION_ACTIVE: SW_FAULT | SW_OPERATION_ENABLED | SW_SWITCHED_ON | SW_READY,
    State.FAULT: SW_FAULT,
}


def state_of(sw: int) -> State:
    """Decode the state from a statusword (CiA 402 table 30)."""
    s4f, s6f = sw & 0x4F, sw & 0x6F
    if s4f == 0x00:
        return State.NOT_READY
    if s4f == 0x40:
        return State.SWITCH_ON_DISABLED
    if s6f == 0x21:
        return State.READY_TO_SWITCH_ON
    if s6f == 0x23:
        return State.SWITCHED_ON
    if s6f == 0x27:
        return State.OPERATION_ENABLED
    if s6f == 0x07:
        return State.QUICK_STOP_ACTIVE
    if s4f == 0x0F:
        return State.FAULT_REACTION_ACTIVE
    return State.FAULT


# ---------------------------------------------------------------- error codes (EMCY, 0x603F)
ERR_FOLLOWING = 0x8611  # CiA 402: following error
ERR_LIMIT_SWITCH = 0x8612  # CiA 402: reference limit (a limit switch)
ERR_ENCODER = 0x7305  # CiA 402: incremental sensor 1 fault
ERR_RPDO_TIMEOUT = 0x8250  # CiA 301: RPDO timeout (the drive's watchdog)
ERR_HEARTBEAT = 0x8130  # CiA 301: life guard error or heartbeat error

#: code -> (what the fault text calls it, FaultCode)
ERRORS: dict[int, tuple[str, FaultCode]] = {
    ERR_FOLLOWING: ("following error", FaultCode.FOLLOWING_ERROR),
    ERR_LIMIT_SWITCH: ("limit switch tripped (reference limit)", FaultCode.LIMIT_SWITCH),
    ERR_ENCODER: ("encoder signal lost (incremental sensor 1 fault)", FaultCode.ENCODER),
    ERR_RPDO_TIMEOUT: ("RPDO timeout: no setpoint (drive watchdog; communication)", FaultCode.COMM_TIMEOUT),
    ERR_HEARTBEAT: ("heartbeat error (communication)", FaultCode.COMM_TIMEOUT),
    0x8100: ("communication error", FaultCode.COMM_TIMEOUT),
    0x8110: ("CAN overrun (communication)", FaultCode.COMM_TIMEOUT),
    0x8120: ("CAN error passive (communication)", FaultCode.COMM_TIMEOUT),
    0x8140: ("recovered from bus off (communication)", FaultCode.COMM_TIMEOUT),
    0x2310: ("continuous overcurrent", FaultCode.INTERNAL),
    0x3210: ("DC link overvoltage", FaultCode.INTERNAL),
    0x3220: ("DC link undervoltage", FaultCode.INTERNAL),
    0x4210: ("excess temperature device", FaultCode.INTERNAL),
    0x4310: ("excess temperature drive", FaultCode.INTERNAL),
    0x5530: ("EEPROM / data storage fault", FaultCode.INTERNAL),
    0x7121: ("motor blocked", FaultCode.HARD_STOP),
}

_CLASSES = [  # CiA 301 classes, for a code the table above does not name
    (0x1000, 0xFF00, "generic error"),
    (0x2000, 0xF000, "current"),
    (0x3000, 0xF000, "voltage"),
    (0x4000, 0xF000, "temperature"),
    (0x5000, 0xFF00, "device hardware"),
    (0x6000, 0xF000, "device software"),
    (0x7000, 0xFF00, "additional modules"),
    (0x8000, 0xF000, "monitoring"),
    (0x9000, 0xFF00, "external error"),
    (0xF000, 0xFF00, "additional functions"),
    (0xFF00, 0xFF00, "device specific"),
]


def error_name(code: int) -> str:
    """What an error code means, in words (a vendor's own codes by their CiA 301 class)."""
    known = ERRORS.get(code)
    if known is not None:
        return known[0]
    for base, mask, name in _CLASSES:
        if code & mask == base:
            return f"{name} error"
    return "error"


def fault_code(code: int) -> FaultCode:
    known = ERRORS.get(code)
    return known[1] if known is not None else FaultCode.INTERNAL


def interpolation_period(seconds: float, index: int | None = None) -> tuple[int, int]:
    """0x60C2 (value, index) with value * 10**index == seconds, value in 1..255.

    The index is -3 (ms) whenever the period is a whole number of 1..255 ms: the unit every drive
    takes, and the only one some accept (Nanotec's 0x60C2:02 "must have the value -3"); otherwise the
    nearest finer unit (-4, -5, -6) that expresses it, then the coarser ones. `index` given: that
    unit only (a drive whose index is fixed); ValueError when the period is not a whole number of it.
    """
    for i in (-3, -4, -5, -6, -2, -1, 0) if index is None else (index,):
        value = seconds / 10.0**i
        if abs(value - round(value)) < 1e-6 and 1 <= round(value) <= 255:
            return int(round(value)), i
    unit = "a power of ten" if index is None else f"10^{index} s"
    raise ValueError(f"{seconds!r} s is not a whole number of 1..255 units of {unit}")


def load_od(path: Path, node_id: int) -> Any:
    """The object dictionary of an EDS/DCF for a node id, parsed once per file version (it is only read)."""
    p = Path(path)
    return _load_od(str(p.resolve()), p.stat().st_mtime_ns, node_id)


@lru_cache(maxsize=16)
def _load_od(path: str, mtime: int, node_id: int) -> Any:
    import canopen

    return canopen.import_od(path, node_id)
