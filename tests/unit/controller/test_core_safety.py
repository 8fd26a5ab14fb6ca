"""Safety of the state machine on a stepped clock: every fault and state change published, pause holds every
motion, disable stops within the motion limits, seq names what was applied, errors name the right key,
stamps outside their window, one message never reaches another."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from tests.support.states import PUBLISHED_PAIRS
from tests.support.trajectory import Track, assert_within
from tests.unit.controller.conftest import Harness
from wristctl.config import load_config
from wristctl.controller import protocol as P
from wristctl.controller import states
from wristctl.controller.core import STAMP_WINDOW_S, ControllerCore, Incoming
from wristctl.controller.states import TRANSITIONS, Event, OperatingState, needs
from wristctl.hal import SimBackend, create_backend

CFG = load_config()
MOTION = CFG.controller.motion


def _pairs_ok(states: list[str]) -> None:
    for a, b in zip(states, states[1:]):
        assert a == b or (a, b) in PUBLISHED_PAIRS, f"unpublished change between {a} and {b} in {states}"


def test_the_table_is_the_one_the_published_pairs_come_from():
    assert (OperatingState.FAULT, Event.RESET) in TRANSITIONS
    assert ("FAULT", "ENABLED") not in PUBLISHED_PAIRS  # only reset leaves FAULT, and only to DISABLED
    assert ("DISABLED", "PAUSED") not in PUBLISHED_PAIRS
    assert states.PUBLISHED_PAIRS == PUBLISHED_PAIRS  # the code's table is the wire contract's (tests/support)


def test_a_refusal_names_every_state_the_event_needs():
    assert needs(Event.PAUSE) == "ENABLED" and needs(Event.RESUME) == "PAUSED"
    assert needs(Event.DISABLE) == "DISABLED or ENABLED or PAUSED"
    assert needs(Event.FAULT) == "DISABLED or ENABLED or PAUSED"
    # every event but home is allowed from some state; home never changes the state
    assert all(needs(e) != "no state" for e in Event if e is not Event.HOME) and needs(Event.HOME) == "no state"


def test_a_fault_cleared_in_the_same_tick_is_still_published_with_its_cause_and_one_error(h):
    h.step()
    n = len(h.out)
    h.core.internal_error("internal error in the control loop: boom")
    h.send(P.STATE_COMMAND, {"command": "reset"})
    h.step()
    states = [(m["state"], m["fault"]) for _, name, m in h.out[n:] if name == P.OPERATING_STATE]
    assert ("FAULT", "internal error in the control loop: boom") in states
    assert states[-1] == ("DISABLED", None)
    errs = [e for e in h.errors(n) if "boom" in e]
    assert len(errs) == 1 and errs[0].startswith("FAULT: ")
    assert h.latest(P.ERROR)["key"] == "wrist/operating_state" or any(
        m["key"] == "wrist/operating_state" for _, name, m in h.out[n:] if name == P.ERROR
    )


def test_a_drive_fault_and_its_reset_in_one_tick_are_both_published(ready):
    h = ready
    n = len(h.out)
    h.backend.inject_limit_trip(0)
    h.step()  # the drive faults in this tick
    h.backend.inject_limit_trip(0, False)
    h.send(P.STATE_COMMAND, {"command": "reset"})
    h.step()
    states = [m["state"] for _, name, m in h.out[n:] if name == P.OPERATING_STATE]
    assert "FAULT" in states and states[-1] == "DISABLED"
    assert len([e for e in h.errors(n) if e.startswith("FAULT: ") and "limit switch" in e]) == 1
    _pairs_ok(states)


def test_several_state_changes_in_one_tick_are_published_in_order(h):
    h.step()
    n = len(h.out)
    for c in ("enable", "pause", "resume", "pause", "disable"):
        h.send(P.STATE_COMMAND, {"command": c})
    h.step()
    states = [m["state"] for _, name, m in h.out[n:] if name == P.OPERATING_STATE]
    assert states[:5] == ["ENABLED", "PAUSED", "ENABLED", "PAUSED", "DISABLED"]
    _pairs_ok(states)


def _homing(at: tuple[float, float] = (2.0, -2.5)) -> Harness:
    """Enabled and homing for 0.3 s from `at`: far from the home flags, the drive's homing still moves."""
    sim = dataclasses.replace(CFG.hal.sim, initial_position=at)
    h = Harness(dataclasses.replace(CFG, hal=dataclasses.replace(CFG.hal, sim=sim)))
    h.send(P.STATE_COMMAND, {"command": "enable"})
    h.step()
    h.send(P.STATE_COMMAND, {"command": "home"})
    h.run(0.3)
    assert h.core.homing
    return h


def test_pause_halts_homing_within_the_braking_distance_and_resume_needs_a_new_home():
    h = _homing()
    x0 = h.backend.truth().screw
    v0 = max(abs(v) for v in h.core.measured.velocity)
    assert v0 > 1.0, "homing should be moving when paused"
    n = len(h.out)
    h.send(P.STATE_COMMAND, {"command": "pause"})
    h.step()
    assert h.core.state == "PAUSED" and not h.core.homing and not h.core.homed
    h.run(1.0)
    x1 = h.backend.truth().screw
    sim = CFG.hal.sim
    braking = sim.homing_speed**2 / (2 * sim.max_acceleration) + 0.01
    assert max(abs(x1[i] - x0[i]) for i in range(2)) <= braking
    assert max(abs(v) for v in h.core.measured.velocity) < 1e-3
    h.run(0.5)
    assert max(abs(h.backend.truth().screw[i] - x1[i]) for i in range(2)) < 1e-6  # holds
    assert any("homing halted" in e for e in h.errors(n))
    h.send(P.STATE_COMMAND, {"command": "resume"})
    h.step()
    assert h.core.state == "ENABLED" and not h.core.homed
    h.send(P.MOVE_JP, {"position": [1.0, 0.0]})
    h.step()
    assert "not homed" in h.errors()[-1]
    h.send(P.STATE_COMMAND, {"command": "home"})
    for _ in range(5000):
        h.step()
        if h.core.homed and not h.core.busy:
            break
    assert h.core.homed


@pytest.mark.parametrize(
    "command",
    [
        {"name": P.MOVE_JP, "payload": {"position": [2.5, -2.5]}},
        {"name": P.SERVO_JP, "payload": {"position": [2.5, -2.5]}},
    ],
)
def test_disable_during_motion_brakes_within_the_motion_limits_then_removes_power(ready, command):
    h = ready
    track = Track(h)
    for _ in range(60):
        h.send(command["name"], command["payload"])
        h.step()
    assert max(abs(v) for v in h.core.setpoint.velocity) > 1.0
    h.send(P.STATE_COMMAND, {"command": "disable"})
    for _ in range(2000):
        h.step()
        if h.core.state == "DISABLED":
            break
    assert h.core.state == "DISABLED"
    h.run(0.05)
    assert_within(track.samples)  # braked within the motion limits, and at rest when the power went off
    assert h.states()[-1]["state"] == "DISABLED"


def test_a_servo_target_refused_by_the_guard_does_not_claim_to_be_applied(ready):
    h = ready
    h.send(P.SERVO_JP, {"position": [2.0, 0.0], "seq": 1})
    h.run(1.0)
    n = len(h.out)
    h.send(P.SERVO_JP, {"position": [2.0, 0.0], "seq": 2})
    h.step()
    h.send(P.SERVO_JP, {"position": [3.0, 0.0], "seq": 3})  # 1000 mm/s implied: its stop would pass 3 mm
    h.step(3)
    assert any("following the previous plan" in e for e in h.errors(n)), h.errors(n)
    assert h.latest(P.MEASURED_JS)["seq"] == 2
    assert h.latest(P.SETPOINT_CP)["seq"] == 2


def test_errors_name_the_key_under_the_service_prefix():
    out = []
    backend = create_backend(CFG.hal, CFG.wrist.limits)
    from tests.unit.controller.conftest import _model

    now = [0.0]
    core = ControllerCore(
        CFG,
        backend,
        _model(CFG.controller.model),
        lambda n, m: out.append((n, m)),
        wall=lambda: now[0],
        clock=lambda: now[0],
        prefix="rv",
    )
    now[0] = 0.001
    core.tick(now[0], 0.001, [Incoming(P.SERVO_CP, P.parse(P.SERVO_CP, b'{"theta": 0.1, "phi": 0}'), now[0])])
    keys = [m["key"] for n, m in out if n == P.ERROR]
    assert keys == ["rv/servo_cp"]


@pytest.mark.parametrize("offset", [86400.0, -86400.0, 1e11])
def test_a_stamp_outside_the_window_is_reported_once_and_left_out_of_the_figures(ready, offset):
    h = ready
    n = len(h.out)
    h.core.times.latency.clear()
    for k in range(20):
        h.send(P.SERVO_CP, {"theta": 0.3, "phi": 0.0, "stamp": h.now + offset})
        h.step()
    errs = [e for e in h.errors(n) if "outside the window" in e or "beyond +/-" in e]
    assert len(errs) == 1 and f"{STAMP_WINDOW_S:g} s" in errs[0]
    assert all(abs(x) < 1.0 for x in h.core.times.latency)
    json.dumps(h.core.times.latency, allow_nan=False)
    h.send(P.SERVO_CP, {"theta": 0.3, "phi": 0.0, "stamp": h.now})
    h.step()
    assert "stamp outside the window ended after 20 command(s)" in h.errors(n)[-1]


def test_an_injection_the_backend_refuses_is_reported_and_the_next_command_applies(ready):
    h = ready
    n = len(h.out)
    # bypass the parser: an axis no drive has, as a parser bug would let through
    h.pending.append(Incoming(P.SIM_INJECT, P.InjectFault("stall", 7, True, 0.0), h.now))
    h.send(P.STATE_COMMAND, {"command": "pause"})
    h.step()
    assert h.core.state == "PAUSED"
    errs = [m for _, name, m in h.out[n:] if name == P.ERROR]
    assert errs and errs[0]["key"] == "wrist/sim/inject" and "not injected" in errs[0]["message"]
    assert not any(m["state"] == "FAULT" for m in h.states())


class _DriverWithABug(SimBackend):
    """The simulated drive with a bug in one request: `home` raises (a driver's own defect)."""

    def home(self):
        raise RuntimeError("driver bug in home()")


def test_a_message_whose_handling_raises_is_rejected_alone_and_the_next_one_applies():
    h = Harness()
    h.backend = _DriverWithABug(CFG.hal, CFG.wrist.limits)
    h.core = ControllerCore(CFG, h.backend, h.model, h._publish, wall=lambda: h.now, clock=lambda: h.now)
    h.send(P.STATE_COMMAND, {"command": "enable"})
    h.step()
    n = len(h.out)
    for c in ("home", "pause"):
        h.send(P.STATE_COMMAND, {"command": c})
    h.step()
    assert h.core.state == "PAUSED"
    errs = [m for _, name, m in h.out[n:] if name == P.ERROR]
    assert len(errs) == 1 and errs[0]["key"] == "wrist/state_command"
    assert "rejected: internal error while handling it" in errs[0]["message"] and "driver bug" in errs[0]["message"]
    assert not any(m["state"] == "FAULT" for m in h.states())


def test_disable_in_fault_keeps_fault_until_reset(ready):
    h = ready
    h.core.internal_error("x")
    h.send(P.STATE_COMMAND, {"command": "disable"})
    h.step(3)
    assert h.core.state == "FAULT"
    assert any("disable ignored: in FAULT" in e for e in h.errors())
    h.send(P.STATE_COMMAND, {"command": "reset"})
    h.step()
    assert h.core.state == "DISABLED"


def test_every_state_command_in_every_state_keeps_to_the_table():
    """Each state command from each reachable state: the published sequence only shows table pairs."""
    rng = np.random.default_rng(11)
    commands = ["enable", "disable", "home", "pause", "resume", "reset"]
    h = Harness().ready()
    for _ in range(300):
        c = commands[int(rng.integers(len(commands)))]
        h.send(P.STATE_COMMAND, {"command": c})
        if rng.random() < 0.1:
            h.core.internal_error("injected")
        if rng.random() < 0.3:
            h.send(P.MOVE_JP, {"position": [float(rng.uniform(-3, 3)), float(rng.uniform(-3, 3))]})
        h.step(int(rng.integers(1, 40)))
    _pairs_ok([m["state"] for m in h.states()])


@pytest.mark.parametrize("then", ["pause", "disable"])
def test_the_setpoint_follows_a_homing_so_pausing_or_disabling_it_makes_no_jump(then):
    """While the drive homes by itself the setpoint is where the drive is; stopping the homing steps nothing."""
    h = _homing((2.9, -2.9))
    k0 = len(h.samples) - 1
    h.send(P.STATE_COMMAND, {"command": then})
    h.run(0.5)
    vmax = MOTION.max_velocity[0]
    for (t0, a), (t1, b) in zip(h.samples[k0 - 200 :], h.samples[k0 - 199 :]):
        for i in range(2):
            assert abs(b.position[i] - a.position[i]) <= vmax * (t1 - t0) + 1e-9, (t1, a, b)
    if then == "disable":
        assert h.core.state == "DISABLED"
    else:
        assert h.core.state == "PAUSED" and not h.core.homed


@pytest.mark.parametrize("state", ["ENABLED", "PAUSED", "DISABLED"])
def test_a_homed_axis_measured_where_no_screw_can_be_is_a_fault_until_the_reading_is_possible_again(ready, state):
    h = ready
    if state == "PAUSED":
        h.send(P.STATE_COMMAND, {"command": "pause"})
    elif state == "DISABLED":
        h.send(P.STATE_COMMAND, {"command": "disable"})
    h.step(5)
    assert h.core.state == state
    n = len(h.out)
    h.backend.inject_encoder_noise(0, 100_000.0)  # about 12 mm standard deviation: readings far past the stops
    for _ in range(200):
        h.step()
        if h.core.state == "FAULT":
            break
    assert h.core.state == "FAULT" and "where the screw cannot be" in (h.core.fault or "")
    assert sum("where the screw cannot be" in e for e in h.errors(n)) == 1
    measured = [m["position"] for _, name, m in h.out[n:] if name == P.MEASURED_JS]
    beyond = [p for p in measured if max(abs(x) for x in p) > 3.0 + 0.5]
    assert len(beyond) <= 1  # at most the reading that faulted it is published
    # reset is refused while the readings stay impossible, and clears the fault once they are possible
    k = len(h.out)
    h.send(P.STATE_COMMAND, {"command": "reset"})
    h.step(20)
    assert h.core.state == "FAULT" and all(m["state"] == "FAULT" for m in h.states()[-3:])
    assert any(e.startswith("reset refused: axis 1: measured position") for e in h.errors(k))
    h.backend.inject_encoder_noise(0, 0.0)
    h.send(P.STATE_COMMAND, {"command": "reset"})
    h.step(5)
    assert h.core.state == "DISABLED"


def test_disable_during_a_homing_removes_power_only_at_rest():
    h = _homing()
    track = Track(h)
    h.step()  # a sample of the homing before the disable
    assert max(abs(v) for v in h.core.measured.velocity) > 1.0
    h.send(P.STATE_COMMAND, {"command": "disable"})
    h.run(1.2)
    assert h.core.state == "DISABLED"
    assert_within(track.samples)
