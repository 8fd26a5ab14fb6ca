"""The simulated lead-screw drive behaves like a real one: bandwidth, limits, backlash, faults, homing."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.unit.hal.conftest import Runner, make_sim
from wristctl.hal import FaultCode, Lifecycle, MotorCommand, backend_names, wire_displacements


def test_registry_and_wire_mapping():
    assert "sim" in backend_names()
    assert wire_displacements((1.5, -0.5)) == (1.5, -0.5, -1.5, 0.5)


def test_step_response_settles_within_the_bandwidth(homed):
    b = homed.b
    r = Runner(b, dt=0.0002)
    r.t = homed.t
    f_bw = b.config.servo_bandwidth_hz
    tau = 1.0 / (2 * math.pi * f_bw)
    step = 0.04
    t0 = r.t
    r.run(0.1, MotorCommand((step, -step)))
    traj = [(s.t - t0, s.position[0]) for s in r.states if s.t > t0]
    t63 = next(t for t, x in traj if x >= 0.632 * step)
    assert 0.8 * tau <= t63 <= 1.3 * tau, f"63% rise at {t63 * 1e3:.2f} ms, tau = {tau * 1e3:.2f} ms"
    settled = [x for t, x in traj if t >= 4.5 * tau]
    assert all(abs(x - step) <= 0.02 * step for x in settled)
    assert max(x for _, x in traj) <= step * 1.02  # no overshoot for a small step
    # positions are encoder counts
    q = b.config.pitch / b.config.encoder_counts
    assert all(abs(x / q - round(x / q)) < 1e-6 for _, x in traj)


def test_setpoint_beyond_soft_limit_is_clamped_and_flagged(homed):
    r = homed
    r.run(0.01, MotorCommand((3.5, 0.0)))
    assert any(s.clamped[0] and "clamped to the software limit 3.0 mm" in s.message for s in r.statuses)
    assert r.b.truth().setpoint[0] == 3.0


def test_ramped_setpoint_beyond_soft_limit_stops_at_limit(homed):
    r = homed
    start = r.t
    st = r.run(2.0, lambda t: MotorCommand((min(4.0, 2.5 * (t - start)), 0.0)))
    assert st.lifecycle is Lifecycle.ENABLED, st.fault_text
    assert st.position[0] == pytest.approx(3.0, abs=2e-3)
    assert not st.axes[0].at_limit
    assert any(s.clamped == (True, False) for s in r.statuses)


def test_non_finite_setpoints_are_rejected_and_change_nothing(homed):
    r = homed
    b = r.b
    before = b.truth().setpoint
    for bad in ((math.nan, 0.0), (0.0, math.inf), (-math.inf, 1.0)):
        s = b.write(r.t, 0.001, MotorCommand(bad))
        assert not s.accepted and "is not finite" in s.message
        assert b.truth().setpoint == before
    s = b.write(r.t, 0.001, MotorCommand((0.1, 0.1), (math.nan, 0.0)))
    assert not s.accepted and "velocity[0] = nan" in s.message
    assert b.truth().setpoint == before


_values = st.one_of(
    st.floats(min_value=-10.0, max_value=10.0),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, 3.0, -3.0, 3.0000001]),
)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    stream=st.lists(st.tuples(_values, _values, st.floats(0.0, 0.02)), min_size=1, max_size=120),
    initial=st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5)),
)
def test_no_setpoint_stream_passes_a_hard_stop(stream, initial):
    b = make_sim(initial_position=initial)
    b.enable()
    t = 0.0
    for p1, p2, dt in stream:
        t += dt
        st_ = b.read(t, dt)
        before = b.truth().setpoint
        status = b.write(t, dt, MotorCommand((p1, p2)))
        if not (math.isfinite(p1) and math.isfinite(p2)):
            assert not status.accepted and b.truth().setpoint == before
        truth = b.truth()
        for i in range(2):
            assert abs(truth.screw[i]) <= truth.hard_stop[i] + 1e-12
            assert math.isfinite(st_.position[i]) and math.isfinite(st_.velocity[i])
            if status.accepted:
                assert abs(truth.setpoint[i]) <= b.limits[i]
        if st_.lifecycle is Lifecycle.FAULT:
            b.reset()
            b.enable()


def test_following_error_fault(homed):
    r = homed
    b = r.b
    b.inject_stall(1)
    st = r.run(1.0, MotorCommand((0.0, 0.5)), until=lambda s: s.lifecycle is Lifecycle.FAULT)
    assert st.lifecycle is Lifecycle.FAULT
    assert st.axes[1].fault is FaultCode.FOLLOWING_ERROR
    assert "axis 2: following error" in st.axes[1].fault_text
    assert st.axes[0].fault is FaultCode.NONE


def test_communication_timeout_fault(homed):
    r = homed
    b = r.b
    timeout = b.config.watchdog_timeout_s
    b.inject_comm_loss()
    t_lost = r.t
    st = r.run(1.0, MotorCommand((0.2, 0.0)), until=lambda s: s.lifecycle is Lifecycle.FAULT)
    assert st.axes[0].fault is FaultCode.COMM_TIMEOUT
    assert "drive watchdog" in st.axes[0].fault_text
    assert timeout <= st.t - t_lost <= timeout + 0.002
    assert not r.statuses[-1].accepted and "communication lost" in r.statuses[-1].message
    # the drive holds: it comes to rest near where it was
    st = r.run(0.1)
    assert abs(st.velocity[0]) < 1e-9 and abs(st.position[0]) < 0.01


def test_homing_takes_time_and_references_the_encoder():
    b = make_sim(initial_position=(0.4, -0.3))
    r = Runner(b)
    assert not b.home().ok  # needs ENABLED
    b.enable()
    st = r.run(0.01, MotorCommand((0.0, 0.0)))
    assert st.position == pytest.approx((0.0, 0.0), abs=1e-3)  # zero = power-on position
    assert b.home().ok
    st = r.run(3.0, MotorCommand((0.0, 0.0)), until=lambda s: s.homed)
    assert st.homed and not st.homing
    # 0.4 mm at 2 mm/s at least, plus the slow latch
    assert st.t >= 0.4 / b.config.homing_speed
    truth = b.truth()
    for i in range(2):
        assert abs(truth.encoder_zero[i]) < 1e-3  # the flag's edge, to the latch's resolution
        assert abs(truth.screw[i] - truth.encoder_zero[i] - st.position[i]) < 1e-3
    assert any(s.homing for s in r.states)
    assert any("homing: setpoint ignored" in (s.message or "") for s in r.statuses)


def test_backlash_visible_on_reversal(homed):
    r = homed
    b = r.b
    backlash = b.config.backlash
    start = r.t
    r.run(0.6, lambda t: MotorCommand((min(0.3, 1.0 * (t - start)), 0.0)))
    load_fwd = b.load_positions()[0]
    motor_fwd = r.states[-1].position[0]
    assert motor_fwd - load_fwd == pytest.approx(backlash / 2, abs=2e-4)
    start = r.t
    r.run(0.6, lambda t: MotorCommand((max(0.0, 0.3 - 1.0 * (t - start)), 0.0)))
    load_back = b.load_positions()[0]
    motor_back = r.states[-1].position[0]
    assert load_back - motor_back == pytest.approx(backlash / 2, abs=2e-4)
    # the motor travelled 0.3 mm back, the wire only 0.3 - backlash
    assert (load_fwd - load_back) == pytest.approx((motor_fwd - motor_back) - backlash, abs=3e-4)


def test_limit_switch_trip_faults(homed):
    r = homed
    r.b.inject_limit_trip(0)
    st = r.run(0.01, MotorCommand((0.0, 0.0)))
    assert st.lifecycle is Lifecycle.FAULT
    assert st.axes[0].fault is FaultCode.LIMIT_SWITCH and st.axes[0].at_limit
    assert "axis 1: limit switch tripped" in st.axes[0].fault_text


def test_encoder_dropout_faults_and_blocks_reset(homed):
    r = homed
    b = r.b
    b.inject_encoder_dropout(0)
    st = r.run(0.01, MotorCommand((0.0, 0.0)))
    assert st.axes[0].fault is FaultCode.ENCODER and not st.axes[0].homed
    status = b.reset()
    assert not status.ok and "the cause persists (axis 1: encoder signal lost)" in status.message
    b.inject_encoder_dropout(0, False)
    assert b.reset().ok


def test_encoder_noise_is_seeded():
    def noisy():
        b = make_sim(initial_position=(0.0, 0.0))
        r = Runner(b)
        b.enable()
        b.inject_encoder_noise(0, 3.0)
        r.run(0.05, MotorCommand((0.0, 0.0)))
        return [s.position[0] for s in r.states]

    a, c = noisy(), noisy()
    assert a == c and len(set(a)) > 3


def test_faults_cleared_only_by_reset(homed):
    r = homed
    b = r.b
    b.inject_limit_trip(1)
    r.run(0.01, MotorCommand((0.0, 0.0)))
    b.inject_limit_trip(1, False)
    st = r.run(0.5, MotorCommand((0.0, 0.0)))
    assert st.lifecycle is Lifecycle.FAULT  # the cause is gone, the fault stays
    status = b.enable()
    assert not status.ok and "reset first" in status.message
    assert not b.write(r.t, 0.001, MotorCommand((0.1, 0.0))).accepted
    assert b.reset().ok
    st = r.run(0.01)
    assert st.lifecycle is Lifecycle.DISABLED and st.axes[1].fault is FaultCode.NONE
    assert b.enable().ok


def test_fault_stops_the_motors_within_the_acceleration_limit(homed):
    r = homed
    b = r.b
    start = r.t
    r.run(0.5, lambda t: MotorCommand((min(2.0, 8.0 * (t - start)), 0.0), (8.0, 0.0)))
    v0 = r.states[-1].velocity[0]
    b.inject_limit_trip(1)
    n0 = len(r.states)
    r.run(0.1)
    after = r.states[n0:]
    assert after[0].lifecycle is Lifecycle.FAULT
    stop_t = next(s.t for s in after if abs(s.velocity[0]) < 1e-12) - after[0].t
    assert stop_t <= abs(v0) / b.config.max_acceleration + 0.002


def test_identical_results_on_repeated_runs():
    def once():
        b = make_sim()
        r = Runner(b)
        b.enable()
        b.home()
        r.run(0.5, lambda t: MotorCommand((0.5 * math.sin(5 * t), 0.3 * math.cos(3 * t)) if t > 0.3 else (0.0, 0.0)))
        return [(s.position, s.velocity, s.lifecycle) for s in r.states], b.truth()

    assert once() == once()


def test_disable_brings_to_rest_then_powers_off(homed):
    r = homed
    b = r.b
    start = r.t
    r.run(0.3, lambda t: MotorCommand((min(1.0, 4.0 * (t - start)), 0.0), (4.0, 0.0)))
    assert b.disable().ok
    st = r.run(0.1)
    assert st.lifecycle is Lifecycle.DISABLED and abs(st.velocity[0]) < 1e-12
    assert not b.write(r.t, 0.001, MotorCommand((0.0, 0.0))).accepted


def test_a_setpoint_that_stops_at_the_limit_is_not_overtravelled(homed):
    """Jerk-limited arrival at the soft limit: the screw must not pass it (setpoint interpolation)."""
    r = homed
    b = r.b
    start = r.t
    v, a_max = 10.0, 1000.0

    def profile(t: float) -> MotorCommand:
        # cruise at v towards 3 mm, then brake at a_max to rest exactly at the limit
        s = t - start
        t_brake = v / a_max
        d_brake = v * v / (2 * a_max)
        t_cruise = (3.0 - d_brake) / v
        if s < t_cruise:
            return MotorCommand((v * s, 0.0), (v, 0.0))
        u = min(s - t_cruise, t_brake)
        return MotorCommand((v * t_cruise + v * u - 0.5 * a_max * u * u, 0.0), (v - a_max * u, 0.0))

    peak = 0.0
    for _ in range(600):
        r.run(0.001, profile)
        truth = b.truth()
        peak = max(peak, truth.screw[0] - truth.encoder_zero[0])
    assert r.states[-1].lifecycle.value == "ENABLED"
    assert 2.999 < peak <= 3.0 + 1e-9


def test_halt_brakes_homing_at_the_acceleration_limit_and_holds_where_it_stopped():
    """At 20 mm/s^2 braking from 2 mm/s takes 0.1 s and 0.1 mm: neither instant nor slower."""
    b = make_sim(initial_position=(1.0, -1.0), max_acceleration=20.0)
    r = Runner(b)
    assert b.enable().ok and b.home().ok
    r.run(0.3, lambda t: MotorCommand(r.states[-1].position))
    v0 = b.config.homing_speed
    assert r.states[-1].homing and r.states[-1].velocity == pytest.approx((-v0, v0))
    x0 = b.truth().screw
    assert b.halt().ok
    n0 = len(r.states)
    r.run(0.4, lambda t: MotorCommand(r.states[-1].position))
    after = r.states[n0:]
    t_stop = next(s.t for s in after if max(map(abs, s.velocity)) < 1e-12) - r.states[n0 - 1].t
    assert t_stop == pytest.approx(v0 / b.config.max_acceleration, abs=0.002)
    d = v0 * v0 / (2 * b.config.max_acceleration)
    x1 = b.truth().screw
    assert abs(x1[0] - x0[0]) == pytest.approx(d, abs=1e-3) and abs(x1[1] - x0[1]) == pytest.approx(d, abs=1e-3)
    assert all(s.lifecycle is Lifecycle.ENABLED and not s.homing and not s.homed for s in after)
    assert any("halting: setpoint ignored" in (s.message or "") for s in r.statuses[n0:])
    stopped = [s.position for s in after if s.t >= r.states[n0 - 1].t + t_stop + 0.01]
    assert max(abs(p[0] - stopped[0][0]) for p in stopped) < 1e-9  # held, not drifting


def test_watchdog_counts_the_read_periods_whatever_the_timestamps(homed):
    """A stuck or non-finite timestamp must not keep the drive watchdog from tripping."""
    b = homed.b
    for k in range(200):
        st = b.read(math.nan if k % 2 else 5.0, 0.001)
        if st.lifecycle is Lifecycle.FAULT:
            break
    assert st.lifecycle is Lifecycle.FAULT and st.axes[0].fault is FaultCode.COMM_TIMEOUT
    assert 100 <= k + 1 <= 102


def test_initial_position_beyond_the_hard_stop_is_a_set_up_error():
    from wristctl.hal import HalError

    with pytest.raises(HalError, match=r"initial_position\[1\] = -3.5 mm is beyond the hard stop"):
        make_sim(initial_position=(0.0, -3.5))
