"""The simulated lead-screw drive: two position servos with the imperfections real drives have.

Per axis (the physics is hal.physics.AxisModel, which the CiA 402 emulator drives too): a
motor with an encoder (``encoder_counts`` per revolution) turning a lead screw (``pitch`` mm
per revolution), so reported positions are quantised to pitch / counts; a
position servo of finite bandwidth (velocity = feed-forward + 2 pi f_bw * error) with
velocity and acceleration saturation, integrated in fixed sub-steps; backlash between screw
and wire; software limits (setpoints clamped), limit switches and mechanical hard stops beyond
them; following-error detection; a drive watchdog; and a homing motion that searches the
home flag, latches its edge slowly and settles there (`halt` abandons it).

Time advances only by the dt given to `read` (the watchdog counts it; `t` is only reported;
a dt over 1 s is integrated as 1 s, a non-finite or negative one as 0), so tests run faster
than real time. Faults can be injected (`FaultInjectable`) and latch by the contract's rules
(hal.interface); per cause, when it is detected and how long it persists (blocking enable and
reset):

- encoder dropout: in any state, DISABLED too (-> FAULT, not homed); while the signal is lost.
- limit switch: a level, in any state; while the switch reads active.
- drive watchdog: ENABLED and no setpoint for ``watchdog_timeout_s``; while communication is lost.
- following error: ENABLED, not homing or halting; never (a jam at rest cannot be seen; it
  faults again at the next motion).

While communication is lost, enable, reset, home and halt are not delivered (refused, saying
so; a DISABLED drive expects no setpoints and does not fault); disable acts through the drive's
hard-wired enable input and always works.
"""

from __future__ import annotations

import functools
import math
import random
from dataclasses import dataclass

from mypy_extensions import mypyc_attr

from wristctl.config import HalConfig, JointLimits, SimDriveConfig
from wristctl.hal.causes import FaultLatch, Persists, enable_refused, reset_refused
from wristctl.hal.checks import axis_arg as _axis
from wristctl.hal.checks import clamp_setpoint
from wristctl.hal.checks import finite as _finite
from wristctl.hal.checks import on_arg as _on
from wristctl.hal.checks import plain_setpoint as _plain_setpoint
from wristctl.hal.checks import setpoint as _setpoint
from wristctl.hal.interface import (
    ACCEPTED,
    AxisState,
    FaultCode,
    HalError,
    Lifecycle,
    MotorBackend,
    MotorState,
    Status,
    WriteStatus,
)
from wristctl.hal.physics import SEARCH, AxisModel
from wristctl.hal.registry import register_backend

_MAX_DT_S = 1.0  # a longer read period is integrated as this (the watchdog has tripped long before)


@dataclass(frozen=True)
class SimTruth:
    """Ground truth of the simulated drive, in true coordinates (the home flags' edges at 0), mm."""

    screw: tuple[float, float]
    load: tuple[float, float]
    encoder_zero: tuple[float, float]
    setpoint: tuple[float, float]
    hard_stop: tuple[float, float]


class _Axis(AxisModel):
    """One axis of the simulated drive: its physics, and the faults the drive latched on it."""

    __slots__ = ("causes", "switch")

    def __init__(self, c: SimDriveConfig, x0: float, stop: float) -> None:
        super().__init__(c, x0, stop)
        self.causes = FaultLatch()  # every cause latched since the last reset, in order
        self.switch = False  # limit switch state at the last check


@mypyc_attr(allow_interpreted_subclasses=True)  # a lab's or a test's variant of the drive subclasses it
class SimBackend(MotorBackend):
    """Simulated two-axis lead-screw drive (see the module docstring); implements `FaultInjectable`.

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
        for i, x in enumerate(c.initial_position):
            if not abs(x) <= self._stop[i]:
                raise HalError(
                    f"hal.toml: sim.initial_position[{i}] = {x!r} mm is beyond the hard stop at +/-{self._stop[i]!r} mm"
                )
        self._rng = random.Random(c.seed)
        self._axes = [_Axis(c, float(x), stop) for x, stop in zip(c.initial_position, self._stop, strict=True)]
        for a in self._axes:
            a.reading = self._encoder(a)
        self.lifecycle = Lifecycle.DISABLED
        self._stopping = False
        self._comm_lost = False
        self.t = 0.0
        self._quiet = 0.0  # time since the last setpoint reached the drive, while ENABLED (s)

    @classmethod
    def with_emulated_drives(cls, hal: HalConfig, limits: JointLimits, lockstep: bool | None = None) -> SimBackend:
        """The simulated drive is its own emulator (`--emulate-drives` changes nothing)."""
        return cls(hal, limits)

    # ------------------------------------------------------------ lifecycle
    def enable(self) -> Status:
        if self._comm_lost:
            return Status(False, "drive communication lost: enable not delivered")
        self._sense()
        if self.lifecycle is Lifecycle.FAULT:
            return enable_refused(self._latches())
        if self.lifecycle is Lifecycle.ENABLED:
            return Status(True)
        for a in self._axes:
            a.sp = a.sp0 = a.reading
            a.ff = a.ff0 = 0.0
            a.fe_time = 0.0
            a.braking = False
        self.lifecycle = Lifecycle.ENABLED
        self._stopping = False
        self._quiet = 0.0
        return Status(True)

    def disable(self) -> Status:
        for a in self._axes:
            a.homing = 0
            a.braking = False
        if self.lifecycle is Lifecycle.ENABLED:
            self.lifecycle = Lifecycle.DISABLED
            self._stopping = True
        return Status(True)

    def reset(self) -> Status:
        if self._comm_lost:
            return Status(
                False,
                "drive communication lost: reset not delivered"
                + ("; fault kept" if self.lifecycle is Lifecycle.FAULT else ""),
            )
        self._sense()
        if self.lifecycle is not Lifecycle.FAULT:
            return Status(True)
        refused = reset_refused(self._latches())
        if refused is not None:
            return refused
        for a in self._axes:
            a.causes.clear()
            a.fe_time = 0.0
        self.lifecycle = Lifecycle.DISABLED
        return Status(True)

    def home(self) -> Status:
        if self._comm_lost:
            return Status(False, "drive communication lost: home not delivered")
        self._sense()
        if self.lifecycle is not Lifecycle.ENABLED:
            return Status(False, f"homing needs the drive ENABLED, it is {self.lifecycle.value}")
        for a in self._axes:
            a.homing = SEARCH
            a.homed = False
            a.braking = False
        return Status(True)

    def halt(self) -> Status:
        """Brake a homing motion at max_acceleration, abandon it (not homed) and hold where it stops."""
        if self._comm_lost:
            return Status(False, "drive communication lost: halt not delivered")
        if self.lifecycle is not Lifecycle.ENABLED:
            return Status(True)
        stopped = []
        for i, a in enumerate(self._axes):
            if a.homing:
                a.homing, a.homed, a.braking = 0, False, True
                stopped.append(str(i + 1))
        return Status(True, f"homing abandoned on axis {', '.join(stopped)}" if stopped else None)

    # ---------------------------------------------------------- fault injection
    def inject_stall(self, axis: object, on: object = True) -> None:
        """Jam axis `axis` (0 or 1): the screw stops moving whatever the motor does."""
        self._axes[_axis(axis)].stalled = _on(on)

    def inject_encoder_dropout(self, axis: object, on: object = True) -> None:
        """Lose the encoder signal of `axis`: the drive faults and the reading freezes."""
        self._axes[_axis(axis)].dropout = _on(on)

    def inject_encoder_noise(self, axis: object, counts: object) -> None:
        """Add Gaussian noise of `counts` standard deviation to the readings of `axis` (0 turns it off)."""
        i = _axis(axis)
        sd = _finite(counts) if not isinstance(counts, bool) else None
        if sd is None or not sd >= 0.0:
            raise ValueError(f"counts = {counts!r} must be a finite number >= 0")
        self._axes[i].noise = sd

    def inject_comm_loss(self, on: object = True) -> None:
        """Setpoints and lifecycle requests no longer reach the drive (its watchdog then trips)."""
        self._comm_lost = _on(on)

    def inject_limit_trip(self, axis: object, on: object = True) -> None:
        """Make the limit switch of `axis` read active."""
        self._axes[_axis(axis)].trip = _on(on)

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
    def write(self, t: object, dt: object, command: object) -> WriteStatus:
        """Send setpoints (t and dt are not used: the watchdog counts the dt given to `read`)."""
        if self._comm_lost:
            return WriteStatus(False, message="drive communication lost: setpoint not delivered")
        self._quiet = 0.0
        values = _plain_setpoint(command) or _setpoint(command)
        if isinstance(values, str):
            return WriteStatus(False, message=values)
        if self.lifecycle is not Lifecycle.ENABLED:
            return WriteStatus(False, message=f"drive is {self.lifecycle.value}: setpoint ignored")
        clamped = [False, False]
        notes = []
        for i, a in enumerate(self._axes):
            if a.homing or a.braking:
                notes.append(f"axis {i + 1} {'homing' if a.homing else 'halting'}: setpoint ignored")
                continue
            p, clamped[i] = clamp_setpoint(i, values[i], self.limits[i], notes)
            if clamped[i]:
                values[2 + i] = 0.0  # no feed-forward into the limit
            a.sp = p
            a.ff = max(-self.config.max_velocity, min(self.config.max_velocity, values[2 + i]))
        if not notes and not clamped[0] and not clamped[1]:
            return ACCEPTED
        return WriteStatus(True, (clamped[0], clamped[1]), "; ".join(notes) or None)

    def read(self, t: object, dt: object) -> MotorState:
        # t and dt are taken as whatever they are: a call with anything is answered, never raised on
        c = self.config
        if type(dt) is float and 0.0 <= dt <= _MAX_DT_S:  # the common case costs one test
            period: float = dt
        else:
            f = _finite(dt)
            period = 0.0 if f is None or f < 0.0 else min(f, _MAX_DT_S)
        if period > 0.0:
            n = max(1, math.ceil(period / c.substep_s - 1e-9))
            powered = self.lifecycle is Lifecycle.ENABLED
            for a in self._axes:
                a.advance(period, n, powered, self._stopping)
        if type(t) is float and math.isfinite(t):
            self.t = t
        else:
            f = _finite(t)
            self.t = self.t if f is None else f
        self._check(period)
        return self._state()

    # ------------------------------------------------------------ internals
    def _sense(self) -> None:
        """Sample the level-sensitive fault inputs (encoder signal, limit switches); latch the active ones."""
        for i, a in enumerate(self._axes):
            a.switch = a.trip or abs(a.x) >= self._switch[i]  # true coordinates, like the stops
            if a.dropout and FaultCode.ENCODER not in a.causes:
                self._latch(a, FaultCode.ENCODER, f"axis {i + 1}: encoder signal lost")
                a.homed = False
            if a.switch and FaultCode.LIMIT_SWITCH not in a.causes:
                self._latch(a, FaultCode.LIMIT_SWITCH, f"axis {i + 1}: limit switch tripped at {a.x - a.offset:.4f} mm")

    def _check(self, dt: float) -> None:
        c = self.config
        if self.lifecycle is Lifecycle.ENABLED:
            self._quiet += dt
        for i, a in enumerate(self._axes):
            if not a.dropout:
                a.reading = self._encoder(a)
            if a.dropout or a.trip or abs(a.x) >= self._switch[i] or a.switch:
                self._sense()
        for i, a in enumerate(self._axes):
            a.settle_homing()
            if self.lifecycle is Lifecycle.ENABLED and not a.homing and not a.braking:
                err = a.following(dt, c.following_error, c.following_error_time_s)
                if err is not None:
                    self._latch(
                        a,
                        FaultCode.FOLLOWING_ERROR,
                        f"axis {i + 1}: following error {err:+.3f} mm beyond "
                        f"{c.following_error} mm for {a.fe_time * 1e3:.0f} ms",
                    )
        if self.lifecycle is Lifecycle.ENABLED and self._quiet > c.watchdog_timeout_s:
            for i, a in enumerate(self._axes):
                self._latch(
                    a,
                    FaultCode.COMM_TIMEOUT,
                    f"axis {i + 1}: no setpoint for {self._quiet * 1e3:.0f} ms "
                    f"(drive watchdog {c.watchdog_timeout_s * 1e3:.0f} ms): holding",
                )
        if self._stopping and all(abs(a.v) < 1e-12 for a in self._axes):
            self._stopping = False

    def _latch(self, a: _Axis, code: FaultCode, text: str) -> None:
        """Record a fault cause on axis `a` and put the drive in FAULT (from any state)."""
        a.causes.latch(code, text)
        for b in self._axes:  # the drive faults as a whole: a homing of either axis is abandoned, not resumed
            b.homing = 0
            b.braking = False
        if self.lifecycle is Lifecycle.ENABLED:
            self._stopping = True  # quick stop at the acceleration limit, then power off
        self.lifecycle = Lifecycle.FAULT

    def _persists(self, a: _Axis, code: FaultCode) -> bool:
        if code is FaultCode.ENCODER:
            return a.dropout
        if code is FaultCode.LIMIT_SWITCH:
            return a.switch
        if code is FaultCode.COMM_TIMEOUT:
            return self._comm_lost
        return False

    def _latches(self) -> list[tuple[FaultLatch, Persists]]:
        return [(a.causes, functools.partial(self._persists, a)) for a in self._axes]

    def _encoder(self, a: _Axis) -> float:
        return a.encoder(self._rng)

    def _state(self) -> MotorState:
        enabled = self.lifecycle is Lifecycle.ENABLED
        a, b = self._axes
        return MotorState(self.t, self.lifecycle, (self._axis_state(a, enabled), self._axis_state(b, enabled)))

    def _axis_state(self, a: _Axis, enabled: bool) -> AxisState:
        causes = a.causes
        text = causes.text(functools.partial(self._persists, a)) if causes else None
        return AxisState(a.reading, a.v, enabled, a.homed, a.homing != 0, a.switch, causes.fault, text)


# registered here, not by decorator: mypyc keeps a decorated class closed to interpreted subclasses
register_backend("sim")(SimBackend)
