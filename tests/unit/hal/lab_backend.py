"""A motor backend from outside the package, as a lab would write one (docs/howto-backend.md).

It implements the whole contract of `hal.interface.MotorBackend` by handing each call to a drive
of its own (here the simulated one stands in for the lab's hardware) and counts the setpoints it
passed on. Its package declares it as an entry point of ``wristctl.backends``; the tests make that
package in a temporary folder.
"""

from __future__ import annotations

from wristctl.config import HalConfig, JointLimits
from wristctl.hal import MotorBackend, MotorCommand, MotorState, SimBackend, Status, WriteStatus


class LabBackend(MotorBackend):
    """A lab's drive (the simulated one standing in for its hardware), counting the setpoints it passed on."""

    def __init__(self, hal: HalConfig, limits: JointLimits) -> None:
        self._drive = SimBackend(hal, limits)
        self.writes = 0

    @classmethod
    def with_emulated_drives(cls, hal: HalConfig, limits: JointLimits, lockstep: bool | None = None) -> LabBackend:
        """Its drive needs no emulator in this process: the same backend."""
        return cls(hal, limits)

    def enable(self) -> Status:
        return self._drive.enable()

    def disable(self) -> Status:
        return self._drive.disable()

    def reset(self) -> Status:
        return self._drive.reset()

    def home(self) -> Status:
        return self._drive.home()

    def halt(self) -> Status:
        return self._drive.halt()

    def read(self, t: float, dt: float) -> MotorState:
        return self._drive.read(t, dt)

    def write(self, t: float, dt: float, command: MotorCommand) -> WriteStatus:
        self.writes += 1
        return self._drive.write(t, dt, command)

    def close(self) -> None:
        self._drive.close()
