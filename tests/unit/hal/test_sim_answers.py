"""What the simulated drive answers to each request in each state, in words, and what its ground truth
reports: the behaviour hal/sim.py's docstring and hal/interface.py promise, spelled out here."""

from __future__ import annotations

import pytest

from tests.unit.hal.conftest import Runner, make_sim
from wristctl.hal import FaultCode, Lifecycle, MotorCommand


def _hold(r: Runner):
    return lambda t: MotorCommand(r.states[-1].position) if r.states else MotorCommand((0.0, 0.0))


def _homing(at=(1.0, -1.0)):
    b = make_sim(initial_position=at)
    r = Runner(b)
    assert b.enable().ok and b.home().ok
    r.run(0.2, _hold(r))
    assert r.states[-1].homing
    return b, r


@pytest.mark.parametrize("request_", ["enable", "reset", "home", "halt"])
def test_while_communication_is_lost_no_request_is_delivered_and_each_says_so(request_):
    b = make_sim(initial_position=(0.0, 0.0))
    b.inject_comm_loss(True)
    status = getattr(b, request_)()
    assert not status.ok and status.message == f"drive communication lost: {request_} not delivered"
    assert b.read(0.0, 0.001).lifecycle is Lifecycle.DISABLED


def test_a_reset_not_delivered_in_fault_says_the_fault_is_kept(homed):
    b = homed.b
    b.inject_limit_trip(0)
    homed.run(0.01, MotorCommand((0.0, 0.0)))
    b.inject_limit_trip(0, False)
    b.inject_comm_loss(True)
    status = b.reset()
    assert not status.ok and status.message == "drive communication lost: reset not delivered; fault kept"
    assert b.read(homed.t, 0.0).lifecycle is Lifecycle.FAULT
    b.inject_comm_loss(False)
    assert b.reset().ok and b.read(homed.t, 0.0).lifecycle is Lifecycle.DISABLED


def test_disable_always_works_even_without_communication(homed):
    b = homed.b
    b.inject_comm_loss(True)
    assert b.disable().ok
    assert b.read(homed.t, 0.001).lifecycle is Lifecycle.DISABLED


def test_disable_of_a_faulted_drive_keeps_the_fault(homed):
    b = homed.b
    b.inject_limit_trip(1)
    homed.run(0.01, MotorCommand((0.0, 0.0)))
    assert b.disable().ok
    st = b.read(homed.t, 0.001)
    assert st.lifecycle is Lifecycle.FAULT and st.axes[1].fault is FaultCode.LIMIT_SWITCH


def test_disable_during_a_homing_ends_it_unhomed_and_the_screws_come_to_rest():
    b, r = _homing()
    assert b.disable().ok
    r.run(0.2, _hold(r))
    last = r.states[-1]
    assert last.lifecycle is Lifecycle.DISABLED and not last.homing and not last.homed
    assert last.velocity == (0.0, 0.0)
    x = b.truth().screw
    r.run(0.1)
    assert b.truth().screw == x
    assert b.enable().ok and not b.read(r.t, 0.0).homed  # a new enable does not resume the homing


def test_reset_when_not_faulted_is_accepted_and_changes_nothing(sim):
    assert sim.reset().ok and sim.read(0.0, 0.0).lifecycle is Lifecycle.DISABLED
    assert sim.enable().ok and sim.reset().ok and sim.read(0.0, 0.0).lifecycle is Lifecycle.ENABLED


def test_a_following_error_does_not_persist_so_reset_clears_it_at_once(homed):
    b = homed.b
    b.inject_stall(0)
    homed.run(0.5, MotorCommand((1.0, 0.0)))
    st = b.read(homed.t, 0.0)
    assert st.lifecycle is Lifecycle.FAULT and st.axes[0].fault is FaultCode.FOLLOWING_ERROR
    assert b.reset().ok  # still jammed: a jam at rest cannot be seen, so nothing blocks the reset
    st = b.read(homed.t, 0.0)
    assert st.lifecycle is Lifecycle.DISABLED and st.axes[0].fault is FaultCode.NONE and st.axes[0].fault_text is None


@pytest.mark.parametrize(
    "inject, clear, words",
    [
        (lambda b: b.inject_encoder_dropout(1), lambda b: b.inject_encoder_dropout(1, False), "encoder signal lost"),
        (lambda b: b.inject_limit_trip(1), lambda b: b.inject_limit_trip(1, False), "limit switch tripped"),
    ],
)
def test_a_cause_that_persists_blocks_the_reset_until_it_is_gone(homed, inject, clear, words):
    b = homed.b
    inject(b)
    homed.run(0.01, MotorCommand((0.0, 0.0)))
    refused = b.reset()
    assert not refused.ok and words in refused.message
    assert b.read(homed.t, 0.0).lifecycle is Lifecycle.FAULT
    clear(b)
    b.read(homed.t, 0.001)
    assert b.reset().ok and b.read(homed.t, 0.0).lifecycle is Lifecycle.DISABLED


def test_a_comm_timeout_persists_while_communication_is_lost(homed):
    b = homed.b
    homed.run(0.2)  # no setpoint: the drive's watchdog trips
    assert b.read(homed.t, 0.0).axes[0].fault is FaultCode.COMM_TIMEOUT
    assert b.reset().ok  # the cause is gone (setpoints could come again): cleared
    b.enable()
    homed.run(0.2)
    b.inject_comm_loss(True)
    b.inject_comm_loss(False)
    assert b.read(homed.t, 0.0).lifecycle is Lifecycle.FAULT


def test_halt_outside_enabled_or_without_a_homing_has_nothing_to_say(sim):
    status = sim.halt()
    assert status.ok and status.message is None
    assert sim.enable().ok
    status = sim.halt()
    assert status.ok and status.message is None


@pytest.mark.parametrize("at, axes", [((1.0, -1.0), "1, 2")])
def test_halt_of_a_homing_names_the_axes_it_abandoned(at, axes):
    b, r = _homing(at)
    status = b.halt()
    assert status.ok and status.message == f"homing abandoned on axis {axes}"
    assert b.halt().message is None  # nothing left to halt


def test_a_fault_during_a_homing_abandons_it_and_stops_at_the_acceleration_limit():
    b, r = _homing()
    v0 = max(abs(v) for v in r.states[-1].velocity)
    b.inject_limit_trip(0)
    n = len(r.states)
    r.run(0.1, _hold(r))
    after = r.states[n:]
    assert all(s.lifecycle is Lifecycle.FAULT and not s.homing and not s.homed for s in after)
    dv = [abs(a.velocity[1] - b_.velocity[1]) for a, b_ in zip(r.states[n - 1 :], after)]
    assert max(dv) <= b.config.max_acceleration * r.dt * 1.001 and after[-1].velocity == (0.0, 0.0)
    assert v0 > 1.0


def test_encoder_noise_refuses_counts_that_are_not_a_finite_number_at_least_zero(sim):
    for bad in (True, -1.0, float("nan"), float("inf"), "5"):
        with pytest.raises(ValueError, match=r"counts = .* must be a finite number >= 0"):
            sim.inject_encoder_noise(0, bad)
    sim.inject_encoder_noise(1, 0)  # an int zero turns it off


def test_the_truth_reports_each_axis_in_its_own_place():
    b = make_sim(initial_position=(0.3, -0.7))
    t = b.truth()
    assert t.screw == (0.3, -0.7) and t.load[0] != t.load[1]
    margin = b.config.hard_stop_margin
    assert t.hard_stop == (3.0 + margin, 3.0 + margin)
    assert t.encoder_zero == (0.3, -0.7)  # before homing, the encoders count from where the screws were
    r = Runner(b)
    assert b.enable().ok
    r.run(0.05, MotorCommand((0.5, -0.25)))
    assert b.truth().setpoint == (0.5, -0.25)


def test_the_load_positions_are_the_wires_in_encoder_coordinates():
    """The screws start 0.4 and -0.3 mm from the home flags, so the encoders' zero is there until homing, and
    at the flags after it: the wires (past the backlash) are where the readings say, within the backlash and
    a count, in either coordinates."""
    b = make_sim(initial_position=(0.4, -0.3))
    r = Runner(b)
    assert b.enable().ok
    r.run(0.3, MotorCommand((0.5, -0.5)))  # before homing: encoder coordinates from power-on
    tol = b.config.backlash + b.config.pitch / b.config.encoder_counts
    for _ in range(2):
        st = b.read(r.t, 0.0)
        load = b.load_positions()
        assert abs(load[0] - st.position[0]) <= tol and abs(load[1] - st.position[1]) <= tol, (load, st)
        assert abs(load[0] - 0.5) <= tol and abs(load[1] + 0.5) <= tol
        assert b.home().ok
        r.run(3.0, lambda t: MotorCommand(r.states[-1].position), until=lambda s: s.homed)
        r.run(0.5, MotorCommand((0.5, -0.5)))


def test_a_fault_on_one_axis_during_a_homing_abandons_the_homing_of_both_and_enable_moves_nothing():
    """A limit switch on axis 1 while both axes home: the drive faults as a whole. After the reset and a new
    enable the motors hold where they are; the other axis does not go on homing by itself."""
    b, r = _homing()
    b.inject_limit_trip(0)
    r.run(0.01, _hold(r))
    st = b.read(r.t, 0.0)
    assert st.lifecycle is Lifecycle.FAULT and not any(a.homing for a in st.axes)
    b.inject_limit_trip(0, False)
    r.run(0.01)
    assert b.reset().ok and b.enable().ok
    x0 = b.truth().screw
    st = r.run(0.2, _hold(r))
    assert not any(a.homing for a in st.axes) and not st.homed
    count = b.config.pitch / b.config.encoder_counts  # holding the reading: within a count of where it was
    assert max(abs(b.truth().screw[i] - x0[i]) for i in range(2)) <= count
