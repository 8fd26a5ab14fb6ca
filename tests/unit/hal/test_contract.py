"""The backend contract (hal.interface's rules), checked on every registered backend.

Each backend runs with its own drive emulator (the sim is its own; canopen drives two emulated
CiA 402 drives over a virtual CAN bus, in lockstep: hal.canopen.emulator), canopen once per variant of the
emulated drives (tests/unit/hal/variants.py: the RPDO deadline, the EMCY reset, 0x60C2's index,
homing attained, the quick-stop option). Tests that need a fault skip backends that do not
implement `FaultInjectable`.
"""

from __future__ import annotations

import math

import pytest

from wristctl.config import load_config
from wristctl.hal import (
    FaultCode,
    FaultInjectable,
    Lifecycle,
    MotorBackend,
    MotorCommand,
    MotorState,
    Status,
    WriteStatus,
    backend_names,
    create_backend,
)

from .variants import VARIANTS, with_variant

DT = 0.001
#: a drive's time to answer its fault reset (hal.canopen waits 50 ms for the statusword to leave Fault)
RESET_SETTLE_S = 0.1

_BACKENDS = [
    pytest.param((name, variant), id=name if variant is None else f"{name}-{variant}")
    for name in backend_names()
    for variant in ((None,) if name != "canopen" else tuple(VARIANTS))
]


@pytest.fixture(params=_BACKENDS)
def backend(request) -> MotorBackend:
    name, variant = request.param
    cfg = load_config()
    hal = cfg.hal if variant is None else with_variant(cfg.hal, variant)
    b = create_backend(hal, cfg.wrist.limits, name, emulate_drives=True, lockstep=True)
    yield b
    b.close()


class Clock:
    """Reads and writes a backend at a fixed period, as the controller does."""

    def __init__(self, b: MotorBackend) -> None:
        self.b, self.t = b, 0.0
        self.st = b.read(0.0, 0.0)

    def run(self, seconds: float, hold=None, until=None, write: bool = True) -> list[MotorState]:
        """Advance; each tick writes `hold` (a position), or the measured position when None."""
        states = []
        for _ in range(int(round(seconds / DT))):
            self.t += DT
            self.st = self.b.read(self.t, DT)
            states.append(self.st)
            if write:
                self.b.write(self.t, DT, MotorCommand(hold if hold is not None else self.st.position))
            if until is not None and until(self.st):
                break
        return states


def injectable(b: MotorBackend) -> FaultInjectable:
    if not isinstance(b, FaultInjectable):
        pytest.skip(f"{type(b).__name__} does not implement FaultInjectable")
    return b


def reset_kept_in_fault(b: MotorBackend, c: Clock, word: str, absent: str | None = None) -> None:
    """A reset while the cause persists leaves FAULT naming it (and not `absent`, a cause gone): refused at
    once where the backend knows (the sim; a silent CANopen node), or sent as the drive's fault reset and
    FAULT again once the drive, still in fault, has answered (a CiA 402 drive: its statusword decides)."""
    status = b.reset()
    if not status.ok:
        assert word in status.message, status
        assert absent is None or absent not in status.message, status
        return
    c.run(RESET_SETTLE_S, until=lambda s: s.lifecycle is Lifecycle.FAULT)
    assert c.st.lifecycle is Lifecycle.FAULT, "a reset while the cause persists recovered"
    assert word in c.st.fault_text, c.st.fault_text
    assert absent is None or absent not in c.st.fault_text, c.st.fault_text


def homed(b: MotorBackend) -> Clock:
    c = Clock(b)
    assert b.enable().ok
    assert b.home().ok
    c.run(5.0, until=lambda s: s.homed and not s.homing)
    assert c.st.homed and c.st.lifecycle is Lifecycle.ENABLED, c.st.fault_text
    return c


# ------------------------------------------------------------------ lifecycle and cyclic calls
def test_lifecycle_disabled_enabled_disabled(backend):
    c = Clock(backend)
    assert c.st.lifecycle is Lifecycle.DISABLED
    assert not backend.home().ok  # ENABLED only
    assert backend.enable().ok
    c.run(0.01)
    assert c.st.lifecycle is Lifecycle.ENABLED and all(a.enabled for a in c.st.axes)
    assert backend.disable().ok
    c.run(0.05, write=False)
    assert c.st.lifecycle is Lifecycle.DISABLED and not any(a.enabled for a in c.st.axes)


class _Broken:
    def __float__(self) -> float:
        raise RuntimeError("no number here")


_BAD_COMMANDS = [
    None,
    42,
    "0.1, 0.2",
    object(),
    MotorCommand(None),  # type: ignore[arg-type]
    MotorCommand((0.1,)),  # type: ignore[arg-type]
    MotorCommand((0.1, 0.2, 0.3)),  # type: ignore[arg-type]
    MotorCommand("12"),  # type: ignore[arg-type]
    MotorCommand((math.nan, 0.0)),
    MotorCommand((0.0, math.inf)),
    MotorCommand((-math.inf, 0.0)),
    MotorCommand((0.0, 0.0), (math.nan, 0.0)),
    MotorCommand((0.0, 0.0), (0.0,)),  # type: ignore[arg-type]
    MotorCommand((10**400, 0.0)),
    MotorCommand((True, False)),  # type: ignore[arg-type]
    MotorCommand(("0.1", 0.0)),
    MotorCommand((None, 0.0)),  # type: ignore[arg-type]
    MotorCommand((_Broken(), 0.0)),
    MotorCommand((0.0, 0.0), "ab"),  # type: ignore[arg-type]
]
_BAD_TIMES = [math.nan, math.inf, -math.inf, -1.0, "0.001", None, True, 10**400, 1e300]


@pytest.mark.parametrize("lifecycle", ["DISABLED", "ENABLED"])
def test_read_and_write_never_raise_whatever_the_arguments(backend, lifecycle):
    c = Clock(backend)
    if lifecycle == "ENABLED":
        assert backend.enable().ok
    c.run(0.01)
    for cmd in _BAD_COMMANDS:
        status = backend.write(c.t, DT, cmd)  # type: ignore[arg-type]
        assert isinstance(status, WriteStatus) and not status.accepted and status.message, cmd
    for bad in _BAD_TIMES:
        for t, dt in ((bad, DT), (c.t, bad), (bad, bad)):
            st = backend.read(t, dt)  # type: ignore[arg-type]
            assert isinstance(st, MotorState)
            assert all(math.isfinite(x) for x in st.position + st.velocity)
            assert isinstance(backend.write(t, dt, MotorCommand(st.position)), WriteStatus)  # type: ignore[arg-type]
    c.run(0.05)
    assert all(math.isfinite(x) for x in c.st.position + c.st.velocity)


# ------------------------------------------------------------------ faults latch with their cause
#: fault -> (inject(b, axis, on), FaultCode, a word the texts name it by)
_FAULTS = {
    "encoder_dropout": (lambda b, i, on: b.inject_encoder_dropout(i, on), FaultCode.ENCODER, "encoder"),
    "limit_trip": (lambda b, i, on: b.inject_limit_trip(i, on), FaultCode.LIMIT_SWITCH, "limit switch"),
    "comm_loss": (lambda b, i, on: b.inject_comm_loss(on), FaultCode.COMM_TIMEOUT, "communication"),
}


@pytest.mark.parametrize("fault", sorted(_FAULTS))
def test_fault_while_enabled_latches_and_blocks_enable_and_reset_while_its_cause_persists(backend, fault):
    b = injectable(backend)
    inject, code, word = _FAULTS[fault]
    c = homed(backend)
    inject(b, 1, True)
    c.run(1.0, until=lambda s: s.lifecycle is Lifecycle.FAULT)
    assert c.st.lifecycle is Lifecycle.FAULT
    assert c.st.axes[1].fault is code and "axis 2" in c.st.axes[1].fault_text
    c.run(0.2)
    assert c.st.lifecycle is Lifecycle.FAULT and max(map(abs, c.st.velocity)) < 1e-9  # stopped
    for request in (backend.enable, backend.reset, backend.enable):
        if request == backend.reset:
            reset_kept_in_fault(backend, c, word)
            continue
        status = request()
        assert not status.ok and word in status.message, status
        c.run(0.05)
        assert c.st.lifecycle is Lifecycle.FAULT
    inject(b, 1, False)
    c.run(0.05)
    assert c.st.lifecycle is Lifecycle.FAULT  # latched: the cause is gone, the fault stays
    assert backend.reset().ok
    c.run(0.01)
    assert c.st.lifecycle is Lifecycle.DISABLED and c.st.fault_text is None
    assert all(a.fault is FaultCode.NONE for a in c.st.axes)
    assert backend.enable().ok


@pytest.mark.parametrize("fault", sorted(_FAULTS))
def test_fault_while_disabled_refuses_enable_naming_the_cause(backend, fault):
    b = injectable(backend)
    inject, code, word = _FAULTS[fault]
    c = Clock(backend)
    c.run(0.01, write=False)
    inject(b, 0, True)
    c.run(0.05, write=False)
    for _ in range(2):
        status = backend.enable()
        assert not status.ok and word in status.message, status
        c.run(0.05)
        assert c.st.lifecycle is not Lifecycle.ENABLED
        assert all(math.isfinite(x) for x in c.st.position)
        if fault == "comm_loss" or c.st.lifecycle is Lifecycle.FAULT:
            reset_kept_in_fault(backend, c, word)
    if fault != "comm_loss":  # the drive itself sees these while DISABLED: they latch FAULT
        assert c.st.lifecycle is Lifecycle.FAULT
        assert c.st.axes[0].fault is code and "axis 1" in c.st.axes[0].fault_text
    inject(b, 0, False)
    c.run(0.01, write=False)
    assert backend.reset().ok
    assert backend.enable().ok
    c.run(0.05)
    assert c.st.lifecycle is Lifecycle.ENABLED


def test_a_limit_switch_active_when_enabling_is_a_fault(backend):
    """Level-sensitive: a switch that is already active, not only one that becomes active."""
    b = injectable(backend)
    c = Clock(backend)
    b.inject_limit_trip(1, True)
    status = backend.enable()
    assert not status.ok and "limit switch" in status.message
    c.run(0.05)
    assert c.st.lifecycle is Lifecycle.FAULT and c.st.axes[1].at_limit


def test_fault_text_is_the_present_cause_never_a_stale_one(backend):
    b = injectable(backend)
    c = homed(backend)
    b.inject_encoder_dropout(0, True)
    c.run(0.01)
    assert c.st.lifecycle is Lifecycle.FAULT and "encoder" in c.st.fault_text
    # a second cause while faulted is named too
    b.inject_limit_trip(1, True)
    c.run(0.01)
    assert "encoder" in c.st.axes[0].fault_text and "limit switch" in c.st.axes[1].fault_text
    b.inject_encoder_dropout(0, False)
    c.run(0.01)
    reset_kept_in_fault(backend, c, "limit switch", absent="encoder")
    b.inject_limit_trip(1, False)
    c.run(0.01)
    assert backend.reset().ok
    c.run(0.01)
    assert c.st.fault_text is None
    # a later, different fault reports its own cause only
    assert backend.enable().ok
    b.inject_stall(0, True)
    c.run(1.0, hold=(0.8, 0.0), until=lambda s: s.lifecycle is Lifecycle.FAULT)
    assert c.st.lifecycle is Lifecycle.FAULT
    assert c.st.axes[0].fault is FaultCode.FOLLOWING_ERROR
    assert "following error" in c.st.fault_text
    assert "encoder" not in c.st.fault_text and "limit switch" not in c.st.fault_text
    b.inject_stall(0, False)
    assert backend.reset().ok


def test_an_encoder_dropout_while_disabled_keeps_enable_home_and_moves_from_working(backend):
    """The review's case: dropout while DISABLED, then enable, home and a move all went on."""
    b = injectable(backend)
    c = Clock(backend)
    b.inject_encoder_dropout(1, True)
    c.run(0.01, write=False)
    assert not backend.enable().ok
    assert not backend.home().ok
    assert not backend.write(c.t, DT, MotorCommand((0.5, 0.5))).accepted
    c.run(0.1, hold=(0.5, 0.5))
    assert c.st.lifecycle is Lifecycle.FAULT and not c.st.axes[1].homed
    assert max(map(abs, c.st.velocity)) == 0.0


@pytest.mark.parametrize(
    "method", ["inject_stall", "inject_encoder_dropout", "inject_limit_trip", "inject_encoder_noise"]
)
@pytest.mark.parametrize("axis", [True, False, 0.0, 1.0, 2, -1, "0", None])
def test_injection_rejects_an_axis_that_is_not_the_int_0_or_1(backend, method, axis):
    b = injectable(backend)
    args = (axis, 1.0) if method == "inject_encoder_noise" else (axis, True)
    with pytest.raises(ValueError, match=repr(axis).replace("(", r"\(").replace(")", r"\)")):
        getattr(b, method)(*args)


@pytest.mark.parametrize("counts", [math.nan, math.inf, -1.0, "3", True, None])
def test_injected_noise_must_be_a_finite_non_negative_number(backend, counts):
    b = injectable(backend)
    with pytest.raises(ValueError, match="counts"):
        b.inject_encoder_noise(0, counts)  # type: ignore[arg-type]


@pytest.mark.parametrize("on", [1, 0, "off", None])
def test_injection_switch_must_be_a_bool(backend, on):
    b = injectable(backend)
    for call in (lambda: b.inject_stall(0, on), lambda: b.inject_comm_loss(on)):
        with pytest.raises(ValueError, match="on"):
            call()


# ------------------------------------------------------------------ limits and the drive watchdog
def test_setpoints_beyond_the_limits_are_clamped_and_the_limits_never_exceeded(backend):
    """The setpoint is clamped; the axis overshoots the clamp (a step of the setpoint's velocity) by
    less than a few um, far from the limit switch beyond it."""
    c = homed(backend)
    lim = backend.limits
    for k in range(3000):  # a sweep that asks for 1.5 times the limits
        s = 1.5 * math.sin(2 * math.pi * k / 3000)
        st = backend.read(c.t + DT, DT)
        c.t += DT
        status = backend.write(c.t, DT, MotorCommand((s * lim[0], -s * lim[1])))
        assert status.accepted
        if abs(s) > 1.0:
            assert status.clamped == (True, True) and "clamped" in status.message
        assert all(abs(st.position[i]) <= lim[i] + 0.005 for i in range(2)), st.position
        assert st.lifecycle is Lifecycle.ENABLED, st.fault_text
    assert not backend.write(c.t, DT, MotorCommand((math.nan, 0.0))).accepted


def test_the_drive_watchdog_faults_when_no_setpoint_comes(backend):
    c = homed(backend)
    c.run(0.5, write=False, until=lambda s: s.lifecycle is Lifecycle.FAULT)
    assert c.st.lifecycle is Lifecycle.FAULT
    assert all(a.fault is FaultCode.COMM_TIMEOUT for a in c.st.axes), c.st.fault_text
    assert "watchdog" in c.st.fault_text
    c.run(0.1, write=False)
    assert max(map(abs, c.st.velocity)) < 1e-9
    assert backend.reset().ok  # the controller is back: nothing persists
    assert backend.enable().ok
    c.run(0.05)
    assert c.st.lifecycle is Lifecycle.ENABLED and all(a.enabled for a in c.st.axes)


# ------------------------------------------------------------------ halt
def _limits(b: MotorBackend) -> tuple[float, float]:
    cfg = getattr(b, "config", None)
    speed = getattr(cfg, "homing_speed", None)
    acc = getattr(cfg, "max_acceleration", None) or getattr(cfg, "homing_acceleration", None)
    if speed is None or acc is None:
        pytest.skip(f"{type(b).__name__} does not declare homing_speed and max_acceleration (or homing_acceleration)")
    return float(speed), float(acc)


def test_halt_stops_homing_within_the_braking_distance_holds_and_home_works_again(backend):
    speed, acc = _limits(backend)
    c = Clock(backend)
    assert backend.enable().ok
    c.run(0.01)
    # move 1 mm from the home flag so the search takes a while
    p0, t0 = c.st.position, c.t
    ramp = lambda s: 1.0 * (3 * s * s - 2 * s * s * s)  # noqa: E731  (smoothstep over 1 s)
    for _ in range(1000):
        s = min(1.0, (c.t + DT - t0) / 1.0)
        c.run(DT, hold=(p0[0] + ramp(s), p0[1] - ramp(s)))
    assert c.st.lifecycle is Lifecycle.ENABLED, c.st.fault_text
    assert backend.home().ok
    c.run(0.1)
    assert c.st.homing and c.st.lifecycle is Lifecycle.ENABLED
    assert all(0.9 * speed <= abs(v) <= speed + 1e-9 for v in c.st.velocity)
    at_halt = c.st.position
    status = backend.halt()
    assert isinstance(status, Status) and status.ok
    after = c.run(0.05, write=False)  # no writes: the drive holds by itself (within its watchdog)
    bound = speed * speed / (2 * acc) + speed * backend.latency_s + 2.5e-4
    for st in after:
        assert st.lifecycle is Lifecycle.ENABLED and not st.homing and not st.homed
        for i in range(2):
            assert abs(st.position[i] - at_halt[i]) <= bound, (st.t, st.position, at_halt, bound)
    assert max(map(abs, after[-1].velocity)) < 1e-9
    held = after[-1].position
    c.run(0.3, hold=held)  # the controller then holds the measured position
    assert c.st.lifecycle is Lifecycle.ENABLED and not c.st.homed
    assert c.st.position == pytest.approx(held, abs=1e-6)
    assert backend.home().ok
    c.run(5.0, until=lambda s: s.homed and not s.homing)
    assert c.st.homed and not c.st.homing and c.st.lifecycle is Lifecycle.ENABLED
    assert c.st.position == pytest.approx((0.0, 0.0), abs=2e-3)


def test_halt_without_self_generated_motion_changes_nothing(backend):
    c = Clock(backend)
    assert backend.halt().ok  # DISABLED: nothing to halt
    c.run(0.01, write=False)
    assert c.st.lifecycle is Lifecycle.DISABLED
    c = homed(backend)
    before = c.st
    assert backend.halt().ok
    c.run(0.05, hold=before.position)
    assert c.st.lifecycle is Lifecycle.ENABLED and c.st.homed
    assert c.st.position == pytest.approx(before.position, abs=1e-6)


# ------------------------------------------------------------------ homing again
def test_a_second_homing_searches_again_and_ends_at_home(backend):
    """Homed, moved away, homed again: the second homing ends at home, not where it started (a drive that
    keeps the first homing's "homing attained" while the second starts must not end it at once)."""
    c = homed(backend)
    p0, t0 = c.st.position, c.t
    for _ in range(500):  # 0.5 mm out on both axes, smoothly
        s = min(1.0, (c.t + DT - t0) / 0.5)
        c.run(DT, hold=(p0[0] + 0.5 * (3 * s * s - 2 * s**3), p0[1] - 0.5 * (3 * s * s - 2 * s**3)))
    c.run(0.05, hold=(p0[0] + 0.5, p0[1] - 0.5))
    assert c.st.position == pytest.approx((p0[0] + 0.5, p0[1] - 0.5), abs=5e-3)
    assert backend.home().ok
    states = c.run(5.0, until=lambda s: s.homed and not s.homing)
    assert c.st.homed and not c.st.homing and c.st.lifecycle is Lifecycle.ENABLED, c.st.fault_text
    assert c.st.position == pytest.approx((0.0, 0.0), abs=2e-3)
    assert min(abs(s.position[0]) for s in states) < 2e-3
