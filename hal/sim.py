"""The simulated lead-screw drive: two position servos with the imperfections real drives have.

Per axis: a motor with an encoder (``encoder_counts`` per revolution) turning a lead screw
(``pitch`` mm per revolution), so reported positions are quantised to pitch / counts; a
position servo of finite bandwidth (velocity = feed-forward + 2 pi f_bw * error) with
velocity and acceleration saturation, integrated in fixed sub-steps; backlash between screw
and wire; software limits (setpoints clamped), limit switches and mechanical hard stops beyond
them; following-error detection; a drive watchdog; and a homing motion that searches the
home flag, latches its edge slowly and settles there.

Time advances only by the dt given to `read`: the simulation never sleeps, so tests run it
faster than real time. Faults can be injected (`inject_*`) for tests.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from wristctl.config import HalConfig, JointLimits, SimDriveConfig
from wristctl.hal.interface import (
    AxisState,
    FaultCode,
    Lifecycle,
    MotorBackend,
    MotorCommand,
    MotorState,
    Status,
    WriteStatus,
)
from wristctl.hal.registry import register_backend

_SEARCH, _LATCH, _SETTLE = 1, 2, 3
_SETTLED_MM = 2e-3
_SETTLED_MM_S = 0.05


@dataclass(frozen=True)
class SimTruth:
    """Ground truth of the simulated drive, in true coordinates (the home flags' edges at 0), mm."""

    screw: tuple[float, float]
    load: tuple[float, float]
    encoder_zero: tuple[float, float]
    setpoint: tuple[float, float]
    hard_stop: tuple[float, float]


class _Axis:
    """Physical state of one axis, in true coordinates (the home flag's edge at 0)."""

    __slots__ = (
        "x", "v", "load", "sp", "ff", "offset", "homed", "homing", "fault", "fault_text",
        "fe_time", "switch", "stalled", "dropout", "noise", "trip", "reading", "sp0", "ff0", "sp_now", "ff_now",
    )

    def __init__(self, x0: float) -> None:
        self.x = x0            # screw position (mm)
        self.v = 0.0           # screw velocity (mm/s)
        self.load = x0         # wire position after the backlash (mm)
        self.offset = x0       # true position of the encoder's zero (mm)
        self.sp = 0.0          # newest setpoint, encoder coordinates (mm)
        self.ff = 0.0          # newest velocity feed-forward (mm/s)
        self.sp0 = 0.0         # the setpoint the present period interpolates from
        self.ff0 = 0.0
        self.sp_now = 0.0      # the interpolated reference of the present sub-step
        self.ff_now = 0.0
        self.homed = False
        self.homing = 0        # 0 or the homing phase
        self.fault = FaultCode.NONE
        self.fault_text: str | None = None
        self.fe_time = 0.0     # how long the following error has been above threshold (s)
        self.switch = False    # limit switch state at the previous check
        self.stalled = False
        self.dropout = False
        self.noise = 0.0       # encoder noise, standard deviation in counts
        self.trip = False      # an injected limit-switch signal
        self.reading = 0.0     # last encoder reading (mm)


@register_backend("sim")
class SimBackend(MotorBackend):
    """Simulated two-axis lead-screw drive (see the module docstring).

    Parameters
    ----------
    hal : HalConfig
        Its ``sim`` table gives the drive parameters.
    limits : JointLimits
        Software limits of the two motors (mm).
    """

    def __init__(self, hal: HalConfig, limits: JointLimits) -> None:
        c: SimDriveConfig = hal.sim
        self.config = c
        self.limits = (float(limits.dl_max[0]), float(limits.dl_max[1]))
        self._switch = tuple(m + c.limit_switch_margin for m in self.limits)
        self._stop = tuple(m + c.hard_stop_margin for m in self.limits)
        self._quantum = c.pitch / c.encoder_counts
        self._kp = 2.0 * math.pi * c.servo_bandwidth_hz
        self._rng = random.Random(c.seed)
        self._bases: dict[int, list[tuple[float, ...]]] = {}
        self._axes = [_Axis(float(x)) for x in c.initial_position]
        for a in self._axes:
            a.reading = self._encoder(a)
        self.lifecycle = Lifecycle.DISABLED
        self._stopping = False
        self._comm_lost = False
        self.t = 0.0
        self._last_write = 0.0

    # ------------------------------------------------------------ lifecycle
    def enable(self) -> Status:
        if self.lifecycle is Lifecycle.FAULT:
            return Status(False, f"drive in FAULT ({self._fault_summary()}): reset first")
        if self.lifecycle is Lifecycle.ENABLED:
            return Status(True)
        for a in self._axes:
            a.sp = a.sp0 = a.reading
            a.ff = a.ff0 = 0.0
            a.fe_time = 0.0
        self.lifecycle = Lifecycle.ENABLED
        self._stopping = False
        self._last_write = self.t
        return Status(True)

    def disable(self) -> Status:
        for a in self._axes:
            a.homing = 0
        if self.lifecycle is Lifecycle.ENABLED:
            self.lifecycle = Lifecycle.DISABLED
            self._stopping = True
        return Status(True)

    def reset(self) -> Status:
        if self.lifecycle is not Lifecycle.FAULT:
            return Status(True)
        for i, a in enumerate(self._axes):
            if a.dropout:
                return Status(False, f"axis {i + 1}: encoder signal still lost; fault kept")
        for a in self._axes:
            a.fault, a.fault_text, a.fe_time = FaultCode.NONE, None, 0.0
        self.lifecycle = Lifecycle.DISABLED
        return Status(True)

    def home(self) -> Status:
        if self.lifecycle is not Lifecycle.ENABLED:
            return Status(False, f"homing needs the drive ENABLED, it is {self.lifecycle.value}")
        for a in self._axes:
            a.homing = _SEARCH
            a.homed = False
        return Status(True)

    # ---------------------------------------------------------- fault injection
    def inject_stall(self, axis: int, on: bool = True) -> None:
        """Jam axis `axis` (0 or 1): the screw stops moving whatever the motor does."""
        self._axes[axis].stalled = on

    def inject_encoder_dropout(self, axis: int, on: bool = True) -> None:
        """Lose the encoder signal of `axis`: the drive faults and the reading freezes."""
        self._axes[axis].dropout = on

    def inject_encoder_noise(self, axis: int, counts: float) -> None:
        """Add Gaussian noise of `counts` standard deviation to the readings of `axis` (0 turns it off)."""
        self._axes[axis].noise = counts

    def inject_comm_loss(self, on: bool = True) -> None:
        """Writes no longer reach the drive (its watchdog then trips)."""
        self._comm_lost = on

    def inject_limit_trip(self, axis: int, on: bool = True) -> None:
        """Make the limit switch of `axis` read active."""
        self._axes[axis].trip = on

    def load_positions(self) -> tuple[float, float]:
        """Where the wires really are (after the backlash), in encoder coordinates (mm): simulation truth."""
        return tuple(a.load - a.offset for a in self._axes)  # type: ignore[return-value]

    def truth(self) -> SimTruth:
        """The simulation's ground truth, which no real drive reports."""
        ax = self._axes
        return SimTruth(
            screw=(ax[0].x, ax[1].x),
            load=(ax[0].load, ax[1].load),
            encoder_zero=(ax[0].offset, ax[1].offset),
            setpoint=(ax[0].sp, ax[1].sp),
            hard_stop=self._stop,  # type: ignore[arg-type]
        )

    # ------------------------------------------------------------- cyclic
    def write(self, t: float, dt: float, command: MotorCommand) -> WriteStatus:
        if self._comm_lost:
            return WriteStatus(False, message="drive communication lost: setpoint not delivered")
        self._last_write = t
        pos = command.position
        vel = command.velocity if command.velocity is not None else (0.0, 0.0)
        try:
            values = [float(pos[0]), float(pos[1]), float(vel[0]), float(vel[1])]
        except (TypeError, ValueError, IndexError):
            return WriteStatus(False, message=f"setpoint {command!r} is not two positions and two velocities: ignored")
        for i, x in enumerate(values):
            if not math.isfinite(x):
                what = f"position[{i}]" if i < 2 else f"velocity[{i - 2}]"
                return WriteStatus(False, message=f"{what} = {x!r} is not finite: ignored, previous setpoint kept")
        if self.lifecycle is not Lifecycle.ENABLED:
            return WriteStatus(False, message=f"drive is {self.lifecycle.value}: setpoint ignored")
        clamped = [False, False]
        notes = []
        for i, a in enumerate(self._axes):
            if a.homing:
                notes.append(f"axis {i + 1} homing: setpoint ignored")
                continue
            p, lim = values[i], self.limits[i]
            if p > lim or p < -lim:
                clamped[i] = True
                notes.append(f"axis {i + 1}: setpoint {p!r} mm clamped to the software limit {math.copysign(lim, p)!r} mm")
                p = math.copysign(lim, p)
                values[2 + i] = 0.0
            a.sp = p
            a.ff = max(-self.config.max_velocity, min(self.config.max_velocity, values[2 + i]))
        return WriteStatus(True, (clamped[0], clamped[1]), "; ".join(notes) or None)

    def read(self, t: float, dt: float) -> MotorState:
        c = self.config
        if dt > 0.0:
            n = max(1, math.ceil(dt / c.substep_s - 1e-9))
            h = dt / n
            powered = self.lifecycle is Lifecycle.ENABLED
            for a, stop in zip(self._axes, self._stop):
                # Like a cyclic-synchronous drive, interpolate from the previous setpoint to the newest
                # over the period (one period of delay): a cubic Hermite through both positions and
                # velocities, whose own derivative is the feed-forward, so reference and feed-forward
                # agree and a setpoint that stops at the limit is not over-travelled.
                p0, p1, m0, m1 = a.sp0, a.sp, a.ff0 * dt, a.ff * dt
                for b00, b10, b01, b11, d00, d10, d01, d11 in self._basis(n):
                    a.sp_now = b00 * p0 + b10 * m0 + b01 * p1 + b11 * m1
                    a.ff_now = (d00 * p0 + d10 * m0 + d01 * p1 + d11 * m1) / dt
                    self._step(a, stop, h, powered)
                a.sp0, a.ff0 = a.sp, a.ff
        self.t = t
        self._check(dt)
        return self._state()

    # ------------------------------------------------------------ internals
    def _basis(self, n: int) -> list[tuple[float, ...]]:
        """Hermite basis at the start of each of n sub-steps, and its derivative at their middles."""
        cached = self._bases.get(n)
        if cached is None:
            cached = []
            for k in range(n):
                f = k / n            # the position is compared where the sub-step starts ...
                g = (k + 0.5) / n    # ... and the feed-forward taken at its middle, so an Euler step
                f2, f3, g2 = f * f, f * f * f, g * g  # follows the reference without a lag of h r''/(2 kp)
                cached.append((2 * f3 - 3 * f2 + 1, f3 - 2 * f2 + f, 3 * f2 - 2 * f3, f3 - f2,
                               6 * g2 - 6 * g, 3 * g2 - 4 * g + 1, 6 * g - 6 * g2, 3 * g2 - 2 * g))
            self._bases[n] = cached
        return cached

    def _step(self, a: _Axis, stop: float, h: float, powered: bool) -> None:
        c = self.config
        if powered:
            if a.homing == _SEARCH or a.homing == _LATCH:
                # Both phases head for the flag's edge (the flag is on for x < 0): the search
                # fast, the latch slowly back across it after the search has overshot.
                speed = c.homing_speed if a.homing == _SEARCH else 0.1 * c.homing_speed
                v_des = speed if a.x < 0.0 else -speed
            else:
                v_des = a.ff_now + self._kp * (a.sp_now - (a.x - a.offset))
        elif self._stopping:
            v_des = 0.0
        else:
            a.v = 0.0  # lead screws are not back-drivable: unpowered means at rest
            return
        vmax, dvmax = c.max_velocity, c.max_acceleration * h
        v_des = -vmax if v_des < -vmax else (vmax if v_des > vmax else v_des)
        dv = v_des - a.v
        a.v += -dvmax if dv < -dvmax else (dvmax if dv > dvmax else dv)
        if a.stalled:
            a.v = 0.0
        x_prev = a.x
        a.x += a.v * h
        if a.x > stop:  # the mechanical hard stop, in true coordinates
            a.x, a.v = stop, 0.0
        elif a.x < -stop:
            a.x, a.v = -stop, 0.0
        if powered and a.homing and (x_prev < 0.0) != (a.x < 0.0):
            self._homing_edge(a)
        half = 0.5 * c.backlash
        if a.x - a.load > half:
            a.load = a.x - half
        elif a.load - a.x > half:
            a.load = a.x + half

    def _homing_edge(self, a: _Axis) -> None:
        if a.homing == _SEARCH:
            a.homing = _LATCH
        elif a.homing == _LATCH:
            a.offset = a.x  # the encoder's zero is where the edge was latched
            a.sp = a.sp0 = a.sp_now = 0.0
            a.ff = a.ff0 = a.ff_now = 0.0
            a.homing = _SETTLE

    def _check(self, dt: float) -> None:
        c = self.config
        enabled = self.lifecycle is Lifecycle.ENABLED
        for i, a in enumerate(self._axes):
            if a.dropout:
                if a.fault is FaultCode.NONE:
                    self._fault(a, FaultCode.ENCODER, f"axis {i + 1}: encoder signal lost")
                    a.homed = False
            else:
                a.reading = self._encoder(a)
            pos = a.x - a.offset
            switch = a.trip or abs(a.x) >= self._switch[i]  # true coordinates, like the stops
            if switch and not a.switch and enabled:
                self._fault(a, FaultCode.LIMIT_SWITCH, f"axis {i + 1}: limit switch tripped at {pos:.4f} mm")
            a.switch = switch
            if a.homing == _SETTLE and abs(a.sp - pos) < _SETTLED_MM and abs(a.v) < _SETTLED_MM_S:
                a.homing, a.homed = 0, True
            if enabled and not a.homing:
                if abs(a.sp - pos) > c.following_error:
                    a.fe_time += dt
                    if a.fe_time > c.following_error_time_s:
                        self._fault(
                            a, FaultCode.FOLLOWING_ERROR,
                            f"axis {i + 1}: following error {a.sp - pos:+.3f} mm beyond "
                            f"{c.following_error} mm for {a.fe_time * 1e3:.0f} ms",
                        )
                else:
                    a.fe_time = 0.0
        if self.lifecycle is Lifecycle.ENABLED and self.t - self._last_write > c.watchdog_timeout_s:
            quiet = self.t - self._last_write
            for i, a in enumerate(self._axes):
                self._fault(a, FaultCode.COMM_TIMEOUT, f"axis {i + 1}: no setpoint for {quiet * 1e3:.0f} ms (drive watchdog {c.watchdog_timeout_s * 1e3:.0f} ms): holding")
        if self._stopping and all(abs(a.v) < 1e-12 for a in self._axes):
            self._stopping = False

    def _fault(self, a: _Axis, code: FaultCode, text: str) -> None:
        if a.fault is FaultCode.NONE:
            a.fault, a.fault_text = code, text
        a.homing = 0
        if self.lifecycle is Lifecycle.ENABLED:
            self.lifecycle = Lifecycle.FAULT
            self._stopping = True  # quick stop at the acceleration limit, then power off

    def _fault_summary(self) -> str:
        return "; ".join(a.fault_text for a in self._axes if a.fault_text) or "no cause recorded"

    def _encoder(self, a: _Axis) -> float:
        counts = round((a.x - a.offset) / self._quantum)
        if a.noise > 0.0:
            counts += round(self._rng.gauss(0.0, a.noise))
        return counts * self._quantum

    def _state(self) -> MotorState:
        enabled = self.lifecycle is Lifecycle.ENABLED
        axes = tuple(
            AxisState(
                position=a.reading,
                velocity=a.v,
                enabled=enabled,
                homed=a.homed,
                homing=a.homing != 0,
                at_limit=a.switch,
                fault=a.fault,
                fault_text=a.fault_text,
            )
            for a in self._axes
        )
        return MotorState(self.t, self.lifecycle, axes)  # type: ignore[arg-type]

