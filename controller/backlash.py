"""Backlash compensation: the motor is driven across the lead screw's dead band on each reversal.

A two-way screw with a dead band of width w leaves the wire behind its motor by w/2 in the
direction of the last motion: on a reversal the motor travels w before the wire moves again.
`BacklashCompensation` adds +w/2 to each motor's setpoint while it moves one way and -w/2 while it
moves the other, so that the wire, not the motor, follows the setpoint. On a reversal the offset
crosses the band at `slew_mm_s` (a few milliseconds for 0.02 mm: the dead band is taken up
quickly, never as a step), and the offset's rate is added to the velocity feed-forward. The
compensated setpoint is kept within the joint limits. The controller works in wire positions
throughout: `wires` takes the offset back out of what the encoders measure, so that measured_js,
the tip and the holds are the wires' (the encoder minus the motor's lead over its wire). The width comes from hal.toml's
``[mechanics] backlash`` (0: no compensation). Pure.
"""

from __future__ import annotations

from wristctl.config import ConfigError, HalConfig
from wristctl.config.reader import Section
from wristctl.hal import AxisState, MotorState

#: Below this setpoint speed (mm/s) an axis is not moving: its last direction is kept.
MOVING_MM_S = 1e-3


def backlash_of(hal: HalConfig, source: str = "hal.toml") -> tuple[float, float]:
    """hal.toml's ``[mechanics]``: the dead band to compensate (mm) and the slew across it (mm/s)."""
    raw = hal.tables.get("mechanics")
    if raw is None:
        return 0.0, 5.0
    s = Section(raw, source, "mechanics")
    width = s.number("backlash", minimum=0.0, maximum=0.5)
    slew = s.number("backlash_slew", positive=True)
    s.finish()
    if width > 0 and width / slew > 0.05:
        raise ConfigError(f"{source}: mechanics.backlash_slew {slew!r} mm/s takes over 50 ms across {width!r} mm")
    return width, slew


class BacklashCompensation:
    """The offset added to both motors' setpoints (see the module docstring)."""

    def __init__(self, width_mm: float, slew_mm_s: float, limits: tuple[float, float]) -> None:
        self.half = 0.5 * width_mm
        self.slew = slew_mm_s
        self.limits = limits
        self.offset = [0.0, 0.0]
        self.direction = [0, 0]

    def reset(self) -> None:
        """Forget the last direction (after a homing, or when the drive moved by itself)."""
        self.offset = [0.0, 0.0]
        self.direction = [0, 0]

    def wires(self, state: MotorState) -> MotorState:
        """What the drives measure, at the wires: each axis's position less the motor's present lead."""
        o = self.offset
        if o[0] == 0.0 and o[1] == 0.0:
            return state
        return MotorState(state.t, state.lifecycle, (_less(state.axes[0], o[0]), _less(state.axes[1], o[1])))

    def apply(
        self, position: tuple[float, float], velocity: tuple[float, float] | None, dt: float
    ) -> tuple[tuple[float, float], tuple[float, float] | None]:
        """The motor setpoint (position, velocity feed-forward) for the wire setpoint given."""
        if self.half == 0.0:
            return position, velocity
        v = velocity or (0.0, 0.0)
        pos, vel = [0.0, 0.0], [0.0, 0.0]
        for i in range(2):
            if v[i] > MOVING_MM_S:
                self.direction[i] = 1
            elif v[i] < -MOVING_MM_S:
                self.direction[i] = -1
            target = self.direction[i] * self.half
            room = self.slew * dt
            step = max(-room, min(room, target - self.offset[i]))
            self.offset[i] += step
            lim = self.limits[i]
            pos[i] = max(-lim, min(lim, position[i] + self.offset[i]))
            vel[i] = v[i] + (step / dt if dt > 0 else 0.0)
        return (pos[0], pos[1]), ((vel[0], vel[1]) if velocity is not None else None)


def _less(a: AxisState, lead: float) -> AxisState:
    """`a` with its position less `lead` (built directly: dataclasses.replace costs a tick's share)."""
    return AxisState(a.position - lead, a.velocity, a.enabled, a.homed, a.homing, a.at_limit, a.fault, a.fault_text)
