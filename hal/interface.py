"""The motor backend contract: lifecycle, cyclic read/write, and the typed data they exchange.

In the spirit of ros2_control's hardware interface. A backend is built from its configuration
(in the constructor, outside the loop); positions are lead-screw displacements of the two
motors in mm (motor i moves wire i by dl_i and wire i+2 by -dl_i). The rules every backend
keeps (tests/unit/hal/test_contract.py checks them on every registered backend):

1. Lifecycle: DISABLED -`enable`-> ENABLED -`disable`-> DISABLED. A fault detected in any
   state, DISABLED included, puts the drive in FAULT and stops the motors; only `reset`
   leaves FAULT, to DISABLED.
2. Faults latch with their present cause: every cause detected since the last successful
   `reset` is kept, a new one is added while faulted, and `fault_text` names the axis and each
   cause as it is now (one that has gone says so).
3. `enable` and `reset` are refused (`Status.ok` false, the message naming the cause) while
   any cause persists; `enable` is refused in FAULT.
4. `read` and `write` never raise, whatever their arguments: they report through
   `MotorState` and `WriteStatus`. A malformed or non-finite setpoint is rejected and changes
   nothing; one beyond the software limits is clamped and flagged.
5. `halt` stops the motion the drive makes by itself (homing) at its acceleration limit and
   holds where it stops, ENABLED; the interrupted homing is abandoned (not homed).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Protocol, runtime_checkable

from wristctl.config.errors import WristctlError
from wristctl.hal.values import (
    ACCEPTED,
    AxisState,
    FaultCode,
    Lifecycle,
    MotorCommand,
    MotorState,
    Status,
    WriteStatus,
)

__all__ = [
    "ACCEPTED",
    "N_AXES",
    "AxisState",
    "FaultCode",
    "FaultInjectable",
    "HalError",
    "Lifecycle",
    "MotorBackend",
    "MotorCommand",
    "MotorState",
    "Status",
    "WriteStatus",
]

N_AXES = 2


class HalError(WristctlError, RuntimeError):
    """A backend cannot be built or configured (raised at set-up, never inside the loop)."""


class MotorBackend(ABC):
    """The contract every motor backend implements (see the module docstring).

    A backend for a real drive subclasses this, is declared by its distribution as an entry point of
    the group ``wristctl.backends`` (``name = "package.module:Class"``, the one registration of a
    backend; docs/howto-backend.md), and is chosen by ``backend = "name"`` in ``hal.toml``; its
    constructor receives `(hal_config, joint_limits)`.
    """

    #: Software joint limits, |position_i| <= limits[i] (mm).
    limits: tuple[float, float]
    #: How long a request takes to show in what `read` returns (s): none for the simulated drive,
    #: two SYNC periods on a CANopen bus (it goes out with the next SYNC, its effect comes back with
    #: the TPDOs of the one after).
    latency_s: float = 0.0

    @abstractmethod
    def enable(self) -> Status:
        """Power the motors and hold the present position.

        Refused in FAULT, and refused (naming it) while a fault cause persists; a cause found
        here latches FAULT.
        """

    @abstractmethod
    def disable(self) -> Status:
        """Bring the motors to rest and power them off (FAULT stays FAULT)."""

    @abstractmethod
    def reset(self) -> Status:
        """Clear a FAULT to DISABLED once every cause is gone; refused, naming the cause, while one persists."""

    @abstractmethod
    def home(self) -> Status:
        """Start the homing motion (ENABLED only); `homed` becomes true when it has finished."""

    def halt(self) -> Status:
        """Stop the motion the drive makes by itself (homing) and hold where it stops.

        Braking is at the drive's acceleration limit; the drive stays ENABLED and servoes the
        position where it came to rest, so the next setpoint should be the measured position.
        An interrupted homing is abandoned: `homed` and `homing` are false until `home` runs
        again. Outside ENABLED there is nothing to halt. The default suits a drive that
        never moves by itself: nothing to do.
        """
        return Status(True)

    @abstractmethod
    def read(self, t: float, dt: float) -> MotorState:
        """The drive's state at time t (s); dt (s) is the time since the previous read. Never raises."""

    @abstractmethod
    def write(self, t: float, dt: float, command: MotorCommand) -> WriteStatus:
        """Send setpoints. Never raises: malformed or non-finite values are rejected, beyond the limits clamped."""

    def close(self) -> None:  # noqa: B027  (an optional hook: most backends have nothing to release)
        """Release the hardware (default: nothing to release)."""


@runtime_checkable
class FaultInjectable(Protocol):
    """A backend into which drive faults can be injected (the simulated drive; tests only).

    `axis` is the int 0 or 1 (anything else, bool and float included, raises ValueError);
    `on` is a bool (else ValueError too). Check with ``isinstance(backend, FaultInjectable)``.
    """

    def inject_stall(self, axis: int, on: bool = True) -> None:
        """Jam the axis: it stops moving whatever the motor does."""

    def inject_encoder_dropout(self, axis: int, on: bool = True) -> None:
        """Lose the axis's encoder signal."""

    def inject_encoder_noise(self, axis: int, counts: float) -> None:
        """Add Gaussian noise of `counts` (finite, >= 0) standard deviation to the readings; 0 turns it off."""

    def inject_comm_loss(self, on: bool = True) -> None:
        """Setpoints and lifecycle requests no longer reach the drive."""

    def inject_limit_trip(self, axis: int, on: bool = True) -> None:
        """Make the axis's limit switch read active."""
