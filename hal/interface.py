"""The motor backend contract: lifecycle, cyclic read/write, and the typed data they exchange.

In the spirit of ros2_control's hardware interface. A backend is built from its configuration
(`configure` happens in the constructor's caller, outside the loop), then cycles through
DISABLED -> `enable` -> ENABLED -> `disable` -> DISABLED; any fault puts it in FAULT, which
only an explicit `reset` clears. Inside the loop, `read(t, dt)` and `write(t, dt, command)`
never raise: they report through `MotorState` and `WriteStatus`. Positions are lead-screw
displacements of the two motors in mm (motor i moves wire i by dl_i and wire i+2 by -dl_i).
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from dataclasses import dataclass

from wristctl.config.errors import WristctlError

N_AXES = 2


class HalError(WristctlError, RuntimeError):
    """A backend cannot be built or configured (raised at set-up, never inside the loop)."""


class Lifecycle(enum.Enum):
    """State of a drive (both axes together)."""

    DISABLED = "DISABLED"   #: configured, power off
    ENABLED = "ENABLED"     #: power on, servoing
    FAULT = "FAULT"         #: stopped by a fault; `reset` clears it to DISABLED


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
        Why the axis faulted, NONE if it did not.
    fault_text : str or None
        A sentence naming the axis and the cause.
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


@dataclass(frozen=True)
class Status:
    """The result of a lifecycle request (enable, disable, home, reset)."""

    ok: bool
    message: str | None = None


class MotorBackend(ABC):
    """The contract every motor backend implements (see the module docstring).

    A backend for a real drive subclasses this, registers itself with
    `hal.registry.register_backend("name")`, and is chosen by ``backend = "name"`` in
    ``hal.toml``; its constructor receives `(hal_config, joint_limits)`.
    """

    #: Software joint limits, |position_i| <= limits[i] (mm).
    limits: tuple[float, float]

    @abstractmethod
    def enable(self) -> Status:
        """Power the motors and hold the present position. Refused in FAULT."""

    @abstractmethod
    def disable(self) -> Status:
        """Bring the motors to rest and power them off."""

    @abstractmethod
    def reset(self) -> Status:
        """Clear a fault to DISABLED once its cause is gone; refused (with the reason) while it persists."""

    @abstractmethod
    def home(self) -> Status:
        """Start the homing motion (ENABLED only); `homed` becomes true when it has finished."""

    @abstractmethod
    def read(self, t: float, dt: float) -> MotorState:
        """The drive's state at time t (s); dt (s) is the time since the previous read."""

    @abstractmethod
    def write(self, t: float, dt: float, command: MotorCommand) -> WriteStatus:
        """Send setpoints; non-finite values are rejected, values beyond the limits clamped."""

    def close(self) -> None:
        """Release the hardware (default: nothing to release)."""
