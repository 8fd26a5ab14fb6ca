"""The values that cross the motor backend contract: lifecycle, fault codes, states, setpoints, statuses.

Frozen dataclasses, built twice a tick by the loop and the drive: this module is compiled with the
loop (wristctl.compiled), where each is a native class with a native constructor. The contract that
exchanges them is `wristctl.hal.interface`, which re-exports them.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from mypy_extensions import mypyc_attr


class Lifecycle(enum.Enum):
    """State of a drive (both axes together)."""

    DISABLED = "DISABLED"  #: configured, power off
    ENABLED = "ENABLED"  #: power on, servoing
    FAULT = "FAULT"  #: stopped by a fault; `reset` clears it to DISABLED


class FaultCode(enum.IntEnum):
    """Why an axis faulted (0 = none)."""

    NONE = 0
    FOLLOWING_ERROR = 1
    COMM_TIMEOUT = 2
    LIMIT_SWITCH = 3
    ENCODER = 4
    HARD_STOP = 5
    INTERNAL = 6


@dataclass(frozen=True)
class AxisState:
    """What one axis reports.

    Attributes
    ----------
    position : float
        Encoder position (mm), relative to home once homed, to the power-on position before.
    velocity : float
        Estimated velocity (mm/s).
    enabled : bool
        Power on and servoing.
    homed : bool
        The position is referenced to the home flag.
    homing : bool
        A homing motion is running.
    at_limit : bool
        A limit switch is active.
    fault : FaultCode
        The first cause latched since the last reset, NONE if there is none.
    fault_text : str or None
        Every cause latched since the last reset, each naming the axis, as it is now.
    """

    position: float
    velocity: float
    enabled: bool
    homed: bool
    homing: bool
    at_limit: bool
    fault: FaultCode
    fault_text: str | None


@dataclass(frozen=True)
class MotorState:
    """The state of the drive at time t (s): lifecycle and one AxisState per motor."""

    t: float
    lifecycle: Lifecycle
    axes: tuple[AxisState, AxisState]

    @property
    def position(self) -> tuple[float, float]:
        return (self.axes[0].position, self.axes[1].position)

    @property
    def velocity(self) -> tuple[float, float]:
        return (self.axes[0].velocity, self.axes[1].velocity)

    @property
    def homed(self) -> bool:
        return all(a.homed for a in self.axes)

    @property
    def homing(self) -> bool:
        return any(a.homing for a in self.axes)

    @property
    def fault_text(self) -> str | None:
        texts = [a.fault_text for a in self.axes if a.fault_text]
        return "; ".join(texts) if texts else None


@mypyc_attr(native_class=False)  # a caller may build one of anything: `write` rejects it, as the contract says
@dataclass(frozen=True)
class MotorCommand:
    """Position setpoints (mm) and optional velocity feed-forward (mm/s) of both motors."""

    position: tuple[float, float]
    velocity: tuple[float, float] | None = None


@dataclass(frozen=True)
class WriteStatus:
    """The result of a write: `accepted` false means nothing changed; `clamped[i]` the setpoint of axis i was limited."""

    accepted: bool
    clamped: tuple[bool, bool] = (False, False)
    message: str | None = None


#: The status of a setpoint accepted as it was (one object: it is frozen).
ACCEPTED = WriteStatus(True)


@dataclass(frozen=True)
class Status:
    """The result of a lifecycle request (enable, disable, home, reset)."""

    ok: bool
    message: str | None = None
