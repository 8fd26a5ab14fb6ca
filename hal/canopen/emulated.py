"""The canopen backend with its two emulated drives on its bus, in this process (``--emulate-drives``).

This module joins the two ends of the bus, which never import each other: the master
(`wristctl.hal.canopen.master`) and the emulated drives (`wristctl.hal.canopen.emulator`). The
registry builds it for ``create_backend(..., emulate_drives=True)`` (`register_emulation`).
"""

from __future__ import annotations

import can

from wristctl.config import HalConfig, JointLimits
from wristctl.config.hal import CanOpenConfig
from wristctl.hal.canopen.bus import LightVirtualBus
from wristctl.hal.canopen.emulator import DriveEmulator
from wristctl.hal.canopen.master import CanOpenBackend
from wristctl.hal.interface import MotorBackend
from wristctl.hal.registry import register_emulation


class EmulatedCanOpenBackend(CanOpenBackend):
    """The canopen backend and, on its bus, the drive emulator it drives; faults inject into the emulator."""

    def __init__(self, hal: HalConfig, limits: JointLimits, lockstep: bool = False) -> None:
        self.emulator = DriveEmulator(hal, limits, lockstep=lockstep)
        self.lockstep = lockstep
        try:
            super().__init__(hal, limits)
        except BaseException:
            self.emulator.close()
            raise

    def inject_stall(self, axis: int, on: bool = True) -> None:
        self.emulator.inject_stall(axis, on)

    def inject_encoder_dropout(self, axis: int, on: bool = True) -> None:
        self.emulator.inject_encoder_dropout(axis, on)

    def inject_encoder_noise(self, axis: int, counts: float) -> None:
        self.emulator.inject_encoder_noise(axis, counts)

    def inject_comm_loss(self, on: bool = True) -> None:
        self.emulator.inject_comm_loss(on)

    def inject_limit_trip(self, axis: int, on: bool = True) -> None:
        self.emulator.inject_limit_trip(axis, on)

    def inject_bus_silence(self, axis: int, on: bool = True) -> None:
        self.emulator.inject_bus_silence(axis, on)

    def inject_heartbeat_loss(self, axis: int, on: bool = True) -> None:
        self.emulator.inject_heartbeat_loss(axis, on)

    def inject_drive_error(self, axis: int, code: int, on: bool = True) -> None:
        self.emulator.inject_drive_error(axis, code, on)

    def load_positions(self) -> tuple[float, float]:
        return self.emulator.load_positions()

    def _open_bus(self, cfg: CanOpenConfig) -> can.BusABC:
        if cfg.interface == "virtual":  # the emulator's bus class: the same frames without the deep copies
            return LightVirtualBus(channel=cfg.channel)
        return super()._open_bus(cfg)

    def close(self) -> None:
        super().close()
        self.emulator.close()


@register_emulation("canopen")
def with_emulated_drives(hal: HalConfig, limits: JointLimits, lockstep: bool | None = None) -> MotorBackend:
    """The canopen backend with two emulated drives on its bus, in this process.

    `lockstep` None: in lockstep on a virtual bus (the drives' work done in the loop's thread, as it
    sends: no second Python thread to contend with for the interpreter, no answer ever late), in a
    thread of their own on any other interface (a vcan, say).
    """
    if lockstep is None:
        lockstep = hal.canopen is not None and hal.canopen.interface == "virtual"
    return EmulatedCanOpenBackend(hal, limits, lockstep)
