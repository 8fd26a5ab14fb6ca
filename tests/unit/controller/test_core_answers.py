"""What the core answers, word for word and key for key: each refusal on `error` under the key of the message
it refuses, each state change published once and then at the state rate, what a fault injection does to the
drive, a tracker's samples, a shutdown, the figures of `stats`. The expected texts and keys are written here
from the wire contract (../shared/PROTOCOL.md) and the drive's documented behaviour (hal/sim.py), not taken
from the code under test; the harness checks every published state and error against the contract too."""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np
import pytest

from tests.support.trajectory import Track, assert_within
from tests.unit.controller.conftest import Harness
from wristctl.config import load_config
from wristctl.controller import protocol as P
from wristctl.controller.core import ControllerCore, Incoming
from wristctl.hal import MotorBackend, SimBackend, Status

CFG = load_config()
MOTION = CFG.controller.motion
LIMIT = CFG.wrist.limits.dl_max
STATE_PERIOD = 1.0 / CFG.controller.state_rate_hz
CORE_LOG = "wristctl.controller.core"


def _errors(h: Harness, since: int) -> list[tuple[str, str]]:
    """(key, message) of every error published since `since`."""
    return [(m["key"], m["message"]) for _, n, m in h.out[since:] if n == P.ERROR]


def _on(backend: type, cfg=CFG) -> Harness:
    """The harness on a variant of the simulated drive (`backend`, a subclass made by the test)."""
    h = Harness(cfg)
    h.backend = backend(cfg.hal, cfg.wrist.limits)
    h.core = ControllerCore(cfg, h.backend, h.model, h._publish, wall=lambda: h.now, clock=lambda: h.now)
    return h


def _send_state(h: Harness, command: str) -> None:
    h.send(P.STATE_COMMAND, {"command": command})


def _answer(h: Harness, command: str) -> None:
    """A state command, handled in the next tick."""
    _send_state(h, command)
    h.step()


def _homing(at: tuple[float, float] = (2.0, -2.5)) -> Harness:
    """Enabled and homing for 0.3 s from `at`, where the drive's homing still moves."""
    sim = dataclasses.replace(CFG.hal.sim, initial_position=at)
    h = Harness(dataclasses.replace(CFG, hal=dataclasses.replace(CFG.hal, sim=sim)))
    _send_state(h, "enable")
    h.step()
    _send_state(h, "home")
    h.run(0.3)
    assert h.core.homing
    return h


def _moving(h: Harness, name: str = P.MOVE_JP, ticks: int = 60) -> None:
    for _ in range(ticks if name == P.SERVO_JP else 1):
        h.send(name, {"position": [2.5, -2.5]})
        h.step()
    if name == P.MOVE_JP:
        h.step(ticks - 1)
    assert max(abs(v) for v in h.core.setpoint.velocity) > 1.0


# ------------------------------------------------------------------------------------------------ error


def test_an_error_carries_the_wall_clock_its_key_and_its_words_and_is_logged_at_debug_only(h, caplog):
    caplog.set_level(logging.DEBUG, logger=CORE_LOG)
    h.send(P.SERVO_CP, {"theta": 0.1, "phi": 0.0})
    h.step()
    text = "servo_cp rejected: state is DISABLED (motion needs ENABLED and homed)"
    assert h.latest(P.ERROR) == {"stamp": h.now, "key": "wrist/servo_cp", "message": text}
    said = [(r.levelno, r.getMessage()) for r in caplog.records if r.name == CORE_LOG]
    assert said == [(logging.DEBUG, f"servo_cp: {text}")]


def test_a_payload_the_parser_refuses_is_answered_under_its_own_key(h):
    n = len(h.out)
    h.send(P.SERVO_JP, b"{not json")
    h.step()
    (key, message), *_ = _errors(h, n)
    assert key == "wrist/servo_jp" and message


# ------------------------------------------------------------------------------------- state commands


@pytest.mark.parametrize(
    "setup, command, expected",
    [
        ([], "home", "home rejected: state is DISABLED (needs ENABLED, idle, at rest)"),
        ([], "pause", "pause rejected: state is DISABLED (needs ENABLED)"),
        ([], "resume", "resume rejected: state is DISABLED (needs PAUSED)"),
        ([], "reset", "reset ignored: state is DISABLED, not FAULT"),
        (["enable"], "enable", "enable ignored: already ENABLED"),
        (["enable", "pause"], "pause", "pause rejected: state is PAUSED (needs ENABLED)"),
        (["enable", "pause"], "enable", "enable ignored: already PAUSED"),
        (["enable", "pause"], "home", "home rejected: state is PAUSED (needs ENABLED, idle, at rest)"),
    ],
)
def test_a_state_command_in_the_wrong_state_is_refused_in_these_words_and_changes_nothing(h, setup, command, expected):
    h.step()  # the first tick publishes the initial state
    for c in setup:
        _send_state(h, c)
        h.step()
    before = h.core.state
    n = len(h.out)
    _answer(h, command)
    assert _errors(h, n) == [("wrist/state_command", expected)]
    assert h.core.state == before
    assert [m["state"] for _, name, m in h.out[n:] if name == P.OPERATING_STATE] == []


def test_each_transition_is_published_once_with_its_own_time_then_at_the_state_rate(h):
    """The contract: operating_state on every change and at 1 Hz. A change publishes at once and starts the
    period again: the next message of the same state comes one state period after the change, not sooner."""
    h.step()
    changes = ["enable", "pause", "resume", "pause", "disable"]
    for c in changes:
        _send_state(h, c)
        h.step()
        t_change = h.now
        h.run(STATE_PERIOD * 1.5)
        seen = [(t, m["state"]) for t, name, m in h.out if name == P.OPERATING_STATE and t >= t_change]
        assert len(seen) == 2, (c, seen)
        assert seen[1][0] - seen[0][0] == pytest.approx(STATE_PERIOD, abs=1.5 * h.dt), (c, seen)
        assert seen[0][1] == seen[1][1] == h.core.state
    assert [s["state"] for s in h.states() if True][-1] == "DISABLED"


def test_enable_refused_by_the_drive_says_why_under_state_command(h):
    h.send(P.SIM_INJECT, {"fault": "comm_loss", "on": True})
    h.step()
    n = len(h.out)
    _answer(h, "enable")
    assert _errors(h, n) == [("wrist/state_command", "enable failed: drive communication lost: enable not delivered")]
    assert h.core.state == "DISABLED"
    h.send(P.SIM_INJECT, {"fault": "comm_loss", "on": False})
    _send_state(h, "enable")
    h.step()
    assert h.core.state == "ENABLED"


def test_home_refused_by_the_drive_says_why_and_nothing_starts(h):
    _send_state(h, "enable")
    h.step()
    n = len(h.out)
    h.send(P.SIM_INJECT, {"fault": "comm_loss", "on": True})
    _send_state(h, "home")
    h.step()
    assert ("wrist/state_command", "home failed: drive communication lost: home not delivered") in _errors(h, n)
    assert not h.core.homing and not h.core.busy


def test_home_is_refused_while_homing_and_while_a_stream_holds_the_setpoint(ready):
    h = ready
    n = len(h.out)
    h.send(P.SERVO_JP, {"position": list(h.core.setpoint.position)})  # a stream at rest: still a stream
    h.step(2)
    _send_state(h, "home")
    h.step()
    want = "home rejected: state is ENABLED and the setpoint is moving (needs ENABLED, idle, at rest)"
    assert _errors(h, n) == [("wrist/state_command", want)]
    assert not h.core.homing
    h.run(0.2)  # the stream ends (the watchdog), the wrist at rest: home is accepted now, and then busy
    _send_state(h, "home")
    h.step()
    assert h.core.homing
    n = len(h.out)
    _answer(h, "home")
    assert _errors(h, n) == [
        ("wrist/state_command", "home rejected: state is ENABLED and busy (needs ENABLED, idle, at rest)")
    ]


def test_resume_from_pause_is_published_at_once(ready):
    h = ready
    _send_state(h, "pause")
    h.step()
    n = len(h.out)
    _answer(h, "resume")
    published = [m for t, name, m in h.out[n:] if name == P.OPERATING_STATE]
    assert [m["state"] for m in published] == ["ENABLED"] and published[0]["is_homed"] is True
    assert _errors(h, n) == []


# --------------------------------------------------------------------------------------------- motion


@pytest.mark.parametrize(
    "state, expected",
    [
        ("homing", "move_jp rejected: homing is running (motion needs ENABLED and homed)"),
        ("halting", "move_jp rejected: the drive is halting (motion needs ENABLED and homed)"),
        ("disabling", "move_jp rejected: disable is stopping the wrist (motion needs ENABLED and homed)"),
        ("paused", "move_jp rejected: state is PAUSED (motion needs ENABLED and homed)"),
    ],
)
def test_motion_is_refused_with_what_the_wrist_is_busy_with(state, expected):
    if state in ("homing", "halting"):
        h = _homing()
        if state == "halting":  # paused and resumed in one tick: the drive still brakes its homing
            _send_state(h, "pause")
            _send_state(h, "resume")
    else:
        h = Harness().ready()
        if state == "disabling":
            _moving(h)
            _send_state(h, "disable")
            h.step()
            assert h.core.disabling
        else:
            _send_state(h, "pause")
            h.step()
    n = len(h.out)
    h.send(P.MOVE_JP, {"position": [-1.0, 1.0]})
    h.step()
    assert [e for e in _errors(h, n) if e[0] == "wrist/move_jp"] == [("wrist/move_jp", expected)]


def test_a_move_during_a_disable_is_refused_and_the_disable_still_ends_at_rest(ready):
    h = ready
    track = Track(h)
    _moving(h)
    _send_state(h, "disable")
    h.step()
    n = len(h.out)
    sent = 0
    while h.core.disabling and sent < 2000:
        h.send(P.MOVE_JP, {"position": [-2.5, 2.5]})
        h.send(P.SERVO_JP, {"position": [-2.5, 2.5]})
        sent += 2
        h.step()
    h.run(0.05)
    assert h.core.state == "DISABLED"
    assert_within(track.samples)
    refused = h.errors(n)
    assert sent > 10 and len(refused) == sent, refused
    assert all(e.endswith("rejected: disable is stopping the wrist (motion needs ENABLED and homed)") for e in refused)


def test_disable_during_motion_stops_the_wrist_where_the_brake_can_not_at_the_target(ready):
    """A disable is a stop, not the end of the motion: the setpoint brakes from where it is, and power goes
    within the time the limits need to stop (v/a + a/j), well before the motion would have arrived."""
    h = ready
    _moving(h)
    v0 = max(abs(v) for v in h.core.setpoint.velocity)
    t0 = h.now
    _send_state(h, "disable")
    for _ in range(3000):
        h.step()
        if h.core.state == "DISABLED":
            break
    a, j = MOTION.max_acceleration[0], MOTION.max_jerk[0]
    assert h.now - t0 <= v0 / a + 2 * a / j + 0.01, (h.now - t0, v0)
    assert max(abs(h.core.setpoint.position[i] - (2.5, -2.5)[i]) for i in range(2)) > 0.1


def test_a_servo_stream_ended_by_a_disable_is_not_a_watchdog_trip(ready):
    h = ready
    _moving(h, P.SERVO_JP)
    n = len(h.out)
    _send_state(h, "disable")
    h.run(1.0)
    assert h.core.state == "DISABLED"
    assert not [e for e in h.errors(n) if "watchdog" in e]


def test_the_clamping_of_a_joint_goal_is_said_naming_each_value_and_its_limit(ready):
    h = ready
    n = len(h.out)
    h.send(P.MOVE_JP, {"position": [5.0, -4.0]})
    h.step()
    lim0, lim1 = float(LIMIT[0]), float(LIMIT[1])
    want = (
        f"move_jp: position[0] = 5.0 mm clamped to {lim0!r} mm; position[1] = -4.0 mm clamped to {-lim1!r} mm "
        "(beyond the joint limits)"
    )
    assert _errors(h, n) == [("wrist/move_jp", want)]
    h.run(1.5)
    assert h.core.setpoint.position == pytest.approx((lim0, -lim1), abs=1e-9)
    assert h.latest(P.SETPOINT_JS)["position"] == pytest.approx([lim0, -lim1], abs=1e-9)
    h.send(P.MOVE_JP, {"position": [0.5, 0.5]})
    h.step()
    assert _errors(h, n)[-1] == ("wrist/move_jp", "move_jp clamping ended after 1 command(s)")


def test_a_watchdog_trip_says_the_gap_and_the_timeout_in_ms_under_servo_cp(ready):
    h = ready
    h.send(P.SERVO_CP, {"theta": 0.2, "phi": 0.0})
    h.step()
    n = len(h.out)
    h.run(0.2)
    timeout_ms = CFG.controller.command_timeout_s * 1e3
    errs = [(k, m) for k, m in _errors(h, n) if "watchdog" in m]
    assert len(errs) == 1 and errs[0][0] == "wrist/servo_cp"
    gap = float(errs[0][1].split("no servo command for ")[1].split(" ms")[0])
    assert timeout_ms < gap <= timeout_ms + 2 * h.dt * 1e3
    assert f"(command_timeout_s {timeout_ms:.0f} ms): stopping within the motion limits and holding" in errs[0][1]
    assert errs[0][1].endswith("holding")
    assert not h.core.streaming


# ------------------------------------------------------------------------------------------ fault causes


def test_a_new_cause_while_faulted_is_published_said_and_logged_once_a_latched_one_never_again(ready, caplog):
    h = ready
    caplog.set_level(logging.WARNING, logger=CORE_LOG)
    h.core.internal_error("first cause")
    h.step(3)
    n = len(h.out)
    h.core.internal_error("first cause")  # latched: seen again, nothing new
    h.step()
    assert _errors(h, n) == [] and [m for _, name, m in h.out[n:] if name == P.OPERATING_STATE] == []
    h.core.internal_error("second cause")
    published = [m for _, name, m in h.out[n:] if name == P.OPERATING_STATE]
    assert [(m["state"], m["is_homed"], m["is_busy"], m["fault"]) for m in published] == [
        ("FAULT", False, False, "second cause")
    ]
    assert _errors(h, n) == [("wrist/operating_state", "FAULT cause now: second cause")]
    warned = [r.getMessage() for r in caplog.records if r.name == CORE_LOG and r.levelno == logging.WARNING]
    assert warned == ["FAULT: first cause", "FAULT: second cause"]
    assert h.core.fault == "second cause" and not h.core.homed


def test_a_fault_is_published_with_its_time_so_the_next_periodic_state_is_a_period_later(ready):
    h = ready
    h.send(P.SIM_INJECT, {"fault": "limit_trip", "axis": 0, "on": True})
    h.step(2)
    assert h.core.state == "FAULT"
    t = next(tm for tm, name, m in h.out if name == P.OPERATING_STATE and m["state"] == "FAULT")
    h.run(STATE_PERIOD * 1.5)
    seen = [tm for tm, name, m in h.out if name == P.OPERATING_STATE and tm >= t]
    assert len(seen) == 2, seen and seen[1] - seen[0] == pytest.approx(STATE_PERIOD, abs=1.5 * h.dt)


def test_a_setpoint_beyond_the_joint_limit_is_an_internal_fault_naming_the_axis_and_nothing_is_written(ready):
    h = ready
    h.core.smoother.hold((0.0, LIMIT[1] + 0.01))  # as a smoother's bug would leave it
    before = h.backend.truth().setpoint
    n = len(h.out)
    h.step()
    assert h.core.state == "FAULT"
    assert h.core.fault == f"internal error: setpoint {LIMIT[1] + 0.01!r} mm on axis 2 beyond the joint limit"
    assert h.backend.truth().setpoint == before
    assert any(m.startswith("FAULT: internal error: setpoint") for _, m in _errors(h, n))


def test_a_drive_refusing_setpoints_is_said_once_under_setpoint_js_and_its_end_with_a_count(ready):
    h = ready
    n = len(h.out)
    h.send(P.SIM_INJECT, {"fault": "comm_loss", "on": True})
    h.step(5)
    h.send(P.SIM_INJECT, {"fault": "comm_loss", "on": False})
    h.step(2)
    errs = [(k, m) for k, m in _errors(h, n) if k == "wrist/setpoint_js"]
    assert errs == [
        ("wrist/setpoint_js", "drive communication lost: setpoint not delivered"),
        ("wrist/setpoint_js", "drive refusing setpoints ended after 5 command(s)"),  # the ticks 1 to 5
    ]


# ---------------------------------------------------------------------------------------------- disable


def test_disable_in_fault_says_the_cause_and_changes_nothing(ready):
    h = ready
    h.core.internal_error("boom")
    h.step()
    n = len(h.out)
    _answer(h, "disable")
    want = "disable ignored: in FAULT (boom) the motors are already off; reset clears it"
    assert _errors(h, n) == [("wrist/state_command", want)]
    assert h.core.state == "FAULT"


def test_a_disable_whose_halt_the_drive_refuses_removes_power_at_once_and_says_so():
    h = _homing()
    h.send(P.SIM_INJECT, {"fault": "comm_loss", "on": True})
    h.step()
    n = len(h.out)
    _answer(h, "disable")
    want = "disable: the homing could not be halted (drive communication lost: halt not delivered): power removed"
    assert _errors(h, n) == [("wrist/state_command", want)]
    assert h.core.state == "DISABLED" and not h.core.busy and not h.core.homed


def test_a_disable_during_a_homing_forgets_the_homing_and_motion_waits_for_a_new_home():
    h = _homing()
    _send_state(h, "disable")
    h.step()
    assert h.core.disabling and h.core.halting and not h.core.homing and not h.core.homed
    h.run(1.2)
    assert h.core.state == "DISABLED" and not h.core.homed
    assert h.states()[-1]["is_homed"] is False
    _send_state(h, "enable")
    h.step()
    n = len(h.out)
    h.send(P.MOVE_JP, {"position": [0.5, 0.5]})
    h.step()
    assert _errors(h, n) == [
        ("wrist/move_jp", "move_jp rejected: state is ENABLED but not homed (motion needs ENABLED and homed)")
    ]


def test_a_second_disable_during_the_stop_changes_nothing(ready):
    h = ready
    _moving(h)
    _send_state(h, "disable")
    h.step()
    since = h.core.disabling_since
    n = len(h.out)
    _answer(h, "disable")
    assert h.core.disabling and h.core.disabling_since == since and _errors(h, n) == []


@pytest.mark.parametrize("command", ["enable", "home", "pause", "resume"])
def test_a_state_command_during_the_stop_of_a_disable_is_refused(ready, command):
    h = ready
    _moving(h)
    _send_state(h, "disable")
    h.step()
    n = len(h.out)
    _answer(h, command)
    assert _errors(h, n) == [("wrist/state_command", f"{command} rejected: disable is stopping the wrist")]
    assert h.core.disabling


class _HaltIgnored(SimBackend):
    """A drive that acknowledges `halt` and goes on homing (a drive's defect)."""

    def halt(self):
        return Status(True)


def test_a_stop_that_outlasts_its_timeout_removes_power_anyway():
    """A drive that never stops its homing cannot keep the wrist powered: DISABLE_STOP_TIMEOUT_S (1 s)
    after the disable the power goes, and not before."""
    sim = dataclasses.replace(CFG.hal.sim, initial_position=(2.9, -2.9))  # far from home: 1.5 s of homing
    cfg = dataclasses.replace(CFG, hal=dataclasses.replace(CFG.hal, sim=sim))
    h = _on(_HaltIgnored, cfg)
    _send_state(h, "enable")
    h.step()
    _send_state(h, "home")
    h.run(0.05)
    _send_state(h, "disable")
    h.step()
    t0 = h.now
    while h.core.state != "DISABLED" and h.now - t0 < 2.0:
        h.step()
    assert h.core.state == "DISABLED"
    assert 1.0 - 2 * h.dt <= h.now - t0 <= 1.0 + 2 * h.dt


# ------------------------------------------------------------------------------------------------ pause


def test_pause_of_a_homing_the_drive_cannot_halt_is_a_fault_naming_why():
    h = _homing()
    h.send(P.SIM_INJECT, {"fault": "comm_loss", "on": True})
    _send_state(h, "pause")
    h.step()
    assert h.core.state == "FAULT"
    assert h.core.fault == "pause could not halt the homing: drive communication lost: halt not delivered"
    assert not h.core.homed


def test_pause_of_a_homing_says_it_under_state_command_and_the_setpoint_follows_the_halt():
    h = _homing()
    n = len(h.out)
    _answer(h, "pause")
    assert ("wrist/state_command", "pause: homing halted and abandoned; after resume, home again") in _errors(h, n)
    assert h.core.state == "PAUSED" and h.core.halting and not h.core.homing and not h.core.homed
    published = [m for _, name, m in h.out[n:] if name == P.OPERATING_STATE]
    assert published[0]["state"] == "PAUSED" and published[0]["is_homed"] is False
    assert published[0]["is_busy"] is True  # the drive still stops its homing
    for _ in range(1000):
        h.step()
        sp, st = h.core.setpoint, h.core.measured
        assert sp.position == st.position and sp.velocity == st.velocity and sp.acceleration == (0.0, 0.0)
        if not h.core.halting:
            break
    assert not h.core.halting and max(abs(v) for v in h.core.measured.velocity) < 1e-3
    h.step(3)
    assert h.states()[-1]["is_busy"] is False


def test_pause_during_a_stream_brakes_within_the_limits_and_the_stream_no_longer_moves_it(ready):
    h = ready
    track = Track(h)
    _moving(h, P.SERVO_JP)
    _send_state(h, "pause")
    h.step()
    assert not h.core.streaming and not h.core.moving
    h.run(1.0)
    assert_within(track.samples)
    assert max(abs(v) for v in h.core.setpoint.velocity) == 0.0
    n = len(h.out)
    h.run(0.2)
    assert not [e for e in h.errors(n) if "watchdog" in e]  # the pause ended the stream: no watchdog trip


# ------------------------------------------------------------------------------------------ injections


class _PlainDrive(MotorBackend):
    """A drive without fault injection (as a real one is): the simulated drive behind the MotorBackend
    methods only."""

    def __init__(self) -> None:
        self._d = SimBackend(CFG.hal, CFG.wrist.limits)

    def enable(self):
        return self._d.enable()

    def disable(self):
        return self._d.disable()

    def reset(self):
        return self._d.reset()

    def home(self):
        return self._d.home()

    def halt(self):
        return self._d.halt()

    def read(self, t, dt):
        return self._d.read(t, dt)

    def write(self, t, dt, command):
        return self._d.write(t, dt, command)


def test_a_drive_without_fault_injection_says_so_and_ignores_it():
    h = Harness()
    h.backend = _PlainDrive()
    h.core = ControllerCore(CFG, h.backend, h.model, h._publish, wall=lambda: h.now, clock=lambda: h.now)
    n = len(h.out)
    h.send(P.SIM_INJECT, {"fault": "stall", "axis": 1, "on": True})
    h.step()
    assert _errors(h, n) == [("wrist/sim/inject", "_PlainDrive cannot inject faults: stall ignored")]


def test_an_unknown_fault_past_the_parser_is_said_and_ignored(ready, caplog):
    h = ready
    caplog.set_level(logging.WARNING, logger=CORE_LOG)
    n = len(h.out)
    h.pending.append(Incoming(P.SIM_INJECT, P.InjectFault("meltdown", 0, True, 0.0), h.now))
    h.step()
    assert _errors(h, n) == [("wrist/sim/inject", "unknown fault 'meltdown': ignored")]
    assert not [r for r in caplog.records if r.name == CORE_LOG]


@pytest.mark.parametrize("axis", [0, 1])
@pytest.mark.parametrize("fault", ["encoder_dropout", "limit_trip"])
def test_a_latching_fault_injected_on_an_axis_faults_the_drive_on_that_axis(ready, caplog, fault, axis):
    h = ready
    caplog.set_level(logging.WARNING, logger=CORE_LOG)
    h.send(P.SIM_INJECT, {"fault": fault, "axis": axis, "on": True})
    h.step(2)
    assert h.core.state == "FAULT"
    words = "encoder signal lost" if fault == "encoder_dropout" else "limit switch tripped"
    assert f"axis {axis + 1}: {words}" in h.core.fault and f"axis {2 - axis}:" not in h.core.fault
    assert f"fault injection: {fault} on axis {axis + 1} on" in [r.getMessage() for r in caplog.records]
    h.send(P.SIM_INJECT, {"fault": fault, "axis": axis, "on": False})
    _send_state(h, "reset")
    h.step(2)
    assert h.core.state == "DISABLED"
    assert f"fault injection: {fault} on axis {axis + 1} off" in [r.getMessage() for r in caplog.records]


@pytest.mark.parametrize("axis", [0, 1])
def test_a_stall_injected_on_an_axis_jams_that_axis_only(ready, axis):
    h = ready
    x0 = h.backend.truth().screw
    h.send(P.SIM_INJECT, {"fault": "stall", "axis": axis, "on": True})
    h.send(P.MOVE_JP, {"position": [1.0, 1.0]})
    h.run(0.1)
    x1 = h.backend.truth().screw
    assert abs(x1[axis] - x0[axis]) < 1e-9 and abs(x1[1 - axis] - x0[1 - axis]) > 0.01


@pytest.mark.parametrize("axis", [0, 1])
def test_encoder_noise_injected_on_an_axis_is_of_the_counts_asked_and_turned_off_by_on_false(h, axis):
    sim = CFG.hal.sim
    mm_per_count = sim.pitch / sim.encoder_counts
    h.send(P.SIM_INJECT, {"fault": "encoder_noise", "axis": axis, "on": True, "counts": 50.0})
    readings = []
    for _ in range(400):
        h.step()
        readings.append(h.core.measured.position)
    r = np.array(readings)
    assert np.std(r[:, 1 - axis]) == 0.0
    assert 40.0 * mm_per_count < np.std(r[:, axis]) < 60.0 * mm_per_count
    h.send(P.SIM_INJECT, {"fault": "encoder_noise", "axis": axis, "on": False, "counts": 50.0})
    h.step()
    quiet = []
    for _ in range(20):
        h.step()
        quiet.append(h.core.measured.position[axis])
    assert np.std(quiet) == 0.0


def test_comm_loss_injected_keeps_the_drive_from_the_setpoints_until_it_is_off(ready, caplog):
    h = ready
    caplog.set_level(logging.WARNING, logger=CORE_LOG)
    h.send(P.SIM_INJECT, {"fault": "comm_loss", "on": True})
    h.step()
    sp = h.backend.truth().setpoint
    h.send(P.MOVE_JP, {"position": [0.5, 0.5]})
    h.step(20)
    assert h.backend.truth().setpoint == sp
    assert "fault injection: comm_loss on axis 1 on" in [r.getMessage() for r in caplog.records]
    h.send(P.SIM_INJECT, {"fault": "comm_loss", "on": False})
    h.step(2)
    assert h.backend.truth().setpoint != sp


# --------------------------------------------------------------------------------------------- tracker


def _tracker(h: Harness, stamp: float | None = None) -> None:
    m = h.latest(P.MEASURED_CP)
    h.send(P.TRACKER_MEASURED_CP, {"stamp": h.now if stamp is None else stamp, "theta": m["theta"], "phi": m["phi"]})


def _tracking(h: Harness) -> tuple[int, int]:
    """Three samples 10 ms apart (the loop closed); returns where the output stands and the samples used."""
    for _ in range(3):
        _tracker(h)
        h.step(10)
    return len(h.out), h.core.tip.samples


def _tracker_said(h: Harness, since: int) -> list[str]:
    return [m for k, m in _errors(h, since) if k == "wrist/tracker/measured_cp"]


def test_tracker_samples_close_the_loop_once_and_stats_say_so(ready):
    h = ready
    assert h.core.tip_stats() == {"tip_feedback": "open", "tip_correction_deg": 0.0}
    n = len(h.out)
    for _ in range(20):  # 100 Hz, below max_sample_rate_hz
        _tracker(h)
        h.step(10)
    assert _tracker_said(h, n) == ["tracker samples arriving: tip feedback closes the loop on them"]
    assert h.core.tip.samples == 20
    stats = h.core.tip_stats()
    assert stats["tip_feedback"] == "closed"
    assert 0.0 <= stats["tip_correction_deg"] <= CFG.controller.tip_feedback.max_correction_deg
    assert stats["tip_correction_deg"] == h.core.tip.correction_deg
    h.run(CFG.controller.tip_feedback.timeout_s + 0.05)  # the tracker falls silent: open loop, said once
    said = _tracker_said(h, n)
    assert len(said) == 2 and said[1].startswith(f"tracker silent for {CFG.controller.tip_feedback.timeout_s:g} s")
    assert h.core.tip_stats()["tip_feedback"] == "open"


def test_tracker_samples_faster_than_their_rate_are_superseded_said_once_and_the_end_with_a_count(ready):
    h = ready
    n, used = _tracking(h)
    for _ in range(3):  # three in one tick: the newest is used, two superseded
        _tracker(h)
    h.step()
    _tracker(h)  # one tick later, 1 ms after the one used: superseded
    h.step()
    rate = CFG.controller.tip_feedback.max_sample_rate_hz
    assert _tracker_said(h, n) == [
        f"tracker samples arrive faster than max_sample_rate_hz ({rate:g} Hz) or several in one tick: "
        "only the newest is used"
    ]
    assert h.core.tip.samples == used + 1
    for _ in range(60):  # then at 50 Hz: the flood is over a second after its last superseded sample
        h.step(19)
        _tracker(h)
        h.step()
    said = _tracker_said(h, n)
    assert said[1:] == ["tracker samples superseded ended after 3 command(s)"]
    assert h.core.tip.samples == used + 1 + 60


def test_tracker_samples_outside_the_history_are_not_used_said_once_and_the_end_with_a_count(ready):
    h = ready
    n, used = _tracking(h)
    stamp = h.now - 5.0
    _tracker(h, stamp)
    h.step(10)
    _tracker(h, h.now - 5.0)
    h.step(10)
    _tracker(h)
    h.step(10)
    history = CFG.controller.tip_feedback.history_s
    said = _tracker_said(h, n)
    assert said[0].startswith(f"tracker sample at stamp {stamp!r} not used: ")
    assert said[0].endswith(f"s old, beyond the {history:g} s of measured positions kept (tip feedback: history_s)")
    assert said[1:] == ["tracker samples not used ended after 2 command(s)"]
    assert h.core.tip.samples == used + 1


def test_with_tip_feedback_off_tracker_samples_are_refused_once_and_stats_say_off():
    tf = dataclasses.replace(CFG.controller.tip_feedback, enabled=False)
    h = Harness(dataclasses.replace(CFG, controller=dataclasses.replace(CFG.controller, tip_feedback=tf))).ready()
    assert h.core.tip_stats() == {"tip_feedback": "off", "tip_correction_deg": 0.0}
    n = len(h.out)
    for _ in range(3):
        _tracker(h)
        _tracker(h)
        h.step(10)
    assert _tracker_said(h, n) == [
        "tip feedback is off (controller.toml [tip_feedback] enabled = false): tracker samples unused"
    ]


# -------------------------------------------------------------------------------------------- shutdown


def test_a_shutdown_brakes_within_the_limits_is_at_rest_only_when_stopped_and_ends_disabled(ready):
    h = ready
    track = Track(h)
    _moving(h, P.SERVO_JP)
    h.core.begin_shutdown(h.now)
    assert not h.core.streaming and not h.core.moving
    assert not h.core.at_rest()
    for _ in range(2000):
        h.step()
        if h.core.at_rest():
            break
    assert h.core.at_rest()
    assert max(abs(v) for v in h.core.setpoint.velocity) == 0.0
    assert max(abs(v) for v in h.core.measured.velocity) < 1e-6
    h.core.finish_shutdown(h.now)
    assert h.core.state == "DISABLED"
    last = h.states()[-1]
    assert (last["state"], last["is_homed"], last["is_busy"], last["fault"]) == ("DISABLED", True, False, None)
    h.step(2)
    assert_within(track.samples)
    assert h.backend.read(h.now, 0.0).lifecycle.value == "DISABLED"


def test_at_rest_needs_the_motors_still_too_not_only_the_setpoint(ready):
    h = ready
    _moving(h)
    h.core.smoother.hold(h.core.setpoint.position)  # the plan stops dead, the motors are still moving
    h.step()
    assert max(abs(v) for v in h.core.measured.velocity) > 1e-6
    assert not h.core.at_rest()


def test_at_rest_before_any_tick_asks_the_loop_clock():
    h = Harness()
    assert h.core.measured is None
    assert h.core.at_rest()


def test_a_shutdown_in_fault_keeps_fault_and_publishes_it_with_its_cause(ready):
    h = ready
    h.core.internal_error("boom")
    h.step()
    h.core.begin_shutdown(h.now)
    assert h.core.at_rest()
    n = len(h.out)
    h.core.finish_shutdown(h.now)
    published = [m for _, name, m in h.out[n:] if name == P.OPERATING_STATE]
    assert [(m["state"], m["fault"]) for m in published] == [("FAULT", "boom")]


def test_a_shutdown_of_a_disabled_wrist_publishes_disabled_once(h):
    h.step()
    h.core.begin_shutdown(h.now)
    assert h.core.at_rest()
    n = len(h.out)
    h.core.finish_shutdown(h.now)
    published = [m for _, name, m in h.out[n:] if name == P.OPERATING_STATE]
    assert [m["state"] for m in published] == ["DISABLED"]
    assert math.isfinite(published[0]["stamp"])


# ------------------------------------------------------------------------------------ goals and stamps


def test_a_cartesian_goal_beyond_reach_is_saturated_said_once_and_its_end_with_a_count(ready):
    h = ready
    n = len(h.out)
    for _ in range(5):
        h.send(P.SERVO_CP, {"theta": 3.0, "phi": 0.5})  # 172 deg: far beyond any bending of the wrist
        h.step()
    errs = [m for k, m in _errors(h, n) if k == "wrist/servo_cp"]
    assert len(errs) == 1
    assert errs[0].startswith(f"servo_cp: theta {math.degrees(3.0):.2f} deg is beyond reach along phi ")
    assert f"along phi {math.degrees(0.5):.2f} deg: saturated at theta_max " in errs[0]
    assert errs[0].endswith(" deg (setpoint_cp.saturated is true while this lasts)")
    theta_max = float(errs[0].split("saturated at theta_max ")[1].split(" deg")[0])
    assert 0.0 < theta_max < math.degrees(3.0)
    assert h.latest(P.SETPOINT_CP)["saturated"] is True
    assert h.core.tip.saturated is True
    h.send(P.SERVO_CP, {"theta": 0.2, "phi": 0.5})
    h.step()
    assert _errors(h, n)[-1] == ("wrist/servo_cp", "servo_cp saturation ended after 5 command(s)")
    h.send(P.SERVO_CP, {"theta": 0.2, "phi": 0.5})
    h.step(5)  # a feedback period
    assert h.latest(P.SETPOINT_CP)["saturated"] is False and h.core.tip.saturated is False


def test_a_clamped_joint_goal_is_published_as_saturated_while_it_lasts(ready):
    h = ready
    h.send(P.MOVE_JP, {"position": [0.5, 9.0]})
    h.step(5)  # a feedback period
    assert h.latest(P.SETPOINT_CP)["saturated"] is True
    h.run(1.5)
    h.send(P.MOVE_JP, {"position": [0.5, 0.5]})
    h.step(5)
    assert h.latest(P.SETPOINT_CP)["saturated"] is False


def test_a_roll_the_wrist_cannot_make_is_said_once_under_the_goal_s_key(ready):
    h = ready
    n = len(h.out)
    q = [math.cos(0.4), math.sin(0.4), 0.0, 0.0]  # 46 deg of roll about x: a rotation the tip cannot make all of
    for _ in range(3):
        h.send(P.SERVO_CP, {"orientation": q})
        h.step()
    roll = [m for k, m in _errors(h, n) if "roll" in m]
    assert roll == ["field 'orientation': roll about the tip axis cannot be controlled by this wrist and is ignored"]
    assert [k for k, m in _errors(h, n) if "roll" in m] == ["wrist/servo_cp"]


def test_a_goal_the_model_solves_to_no_finite_position_is_refused_and_the_motion_goes_on(ready):
    """A solve that returns NaN (as a model's bug would) never reaches the smoother."""

    class _NaNModel:
        def __init__(self, model) -> None:
            self._m = model

        def inverse_angles(self, theta, phi):
            res = self._m.inverse_angles(theta, phi)
            return dataclasses.replace(res, q=np.array([res.q[0], math.nan])) if theta > 0.5 else res

        def __getattr__(self, name):
            return getattr(self._m, name)

    h = ready
    h.core.model = _NaNModel(h.core.model)
    h.send(P.MOVE_JP, {"position": [1.0, 1.0]})
    h.step(10)
    n = len(h.out)
    h.send(P.SERVO_CP, {"theta": 0.6, "phi": 0.0})
    h.step()
    (key, message), *_ = _errors(h, n)
    assert key == "wrist/servo_cp" and message.startswith("servo_cp rejected: inverse kinematics failed (the solution ")
    assert "is not finite); the previous motion goes on" in message
    h.run(1.5)
    assert h.core.setpoint.position == pytest.approx((1.0, 1.0), abs=1e-9)


def test_a_stamp_exactly_at_the_window_is_used_and_one_beyond_it_is_said_in_full():
    h = Harness()
    wall = 1_000_000.0
    h.core.wall = lambda: wall  # a wall clock that stands still: the offsets are exact
    h.ready()
    h.core.times.latency.clear()
    n = len(h.out)
    h.send(P.SERVO_JP, {"position": [0.0, 0.0], "stamp": wall - 60.0})
    h.step()
    assert _errors(h, n) == [] and h.core.times.latency == [60.0]
    h.send(P.SERVO_JP, {"position": [0.0, 0.0], "stamp": wall + 61.0})
    h.step()
    want = (
        f"servo_jp: stamp {wall + 61.0!r} is +61 s from the controller's clock, beyond +/-60 s: left out of the "
        "latency figures and the velocity estimate"
    )
    assert _errors(h, n) == [("wrist/servo_jp", want)]
    assert h.core.times.latency[-1] == 0.0  # the arrival time instead: received in this very tick


def test_the_latency_of_a_stamped_command_is_the_wall_clock_since_its_stamp(ready):
    h = ready
    h.core.times.latency.clear()
    h.send(P.SERVO_JP, {"position": [0.0, 0.0], "stamp": h.now - 0.004})
    h.step()
    assert h.core.times.latency == [pytest.approx(0.005, abs=1e-9)]  # 4 ms before it was sent, 1 ms in the inbox


def test_joint_limits_of_each_axis_are_its_own():
    limits = dataclasses.replace(CFG.wrist.limits, dl_max=(3.0, 2.0))
    h = Harness(dataclasses.replace(CFG, wrist=dataclasses.replace(CFG.wrist, limits=limits))).ready()
    n = len(h.out)
    h.send(P.MOVE_JP, {"position": [2.5, 2.5]})
    h.run(2.0)
    assert _errors(h, n) == [
        ("wrist/move_jp", "move_jp: position[1] = 2.5 mm clamped to 2.0 mm (beyond the joint limits)")
    ]
    assert h.core.setpoint.position == pytest.approx((2.5, 2.0), abs=1e-9)


# ------------------------------------------------------------------------------------------- the tick


def test_is_busy_lasts_the_whole_move_and_ends_when_the_setpoint_arrives(ready):
    h = ready
    h.send(P.MOVE_JP, {"position": [1.0, -1.0]})
    h.step()
    busy = []
    for _ in range(3000):
        h.step()
        busy.append((h.core.busy, h.core.setpoint.velocity != (0.0, 0.0)))
        if not h.core.busy:
            break
    assert all(b for b, _ in busy[:-1]) and not busy[-1][0]
    assert all(moving for _, moving in busy[:-2])  # busy while the setpoint moves, and no longer than that
    assert h.core.setpoint.position == pytest.approx((1.0, -1.0), abs=1e-9)
    published = [m["is_busy"] for _, name, m in h.out if name == P.OPERATING_STATE][-2:]
    assert published == [True, False]


def test_commands_around_superseded_tracker_samples_in_one_tick_all_apply(ready):
    h = ready
    _tracker(h)
    h.step(10)
    used = h.core.tip.samples
    _tracker(h)
    _send_state(h, "pause")
    _tracker(h)
    _tracker(h)
    h.send(P.MOVE_JP, {"position": [1.0, 1.0]})  # after the newest sample: refused in PAUSED, so it was handled
    h.step()
    assert h.core.state == "PAUSED"
    assert h.core.tip.samples == used + 1
    assert h.errors()[-1] == "move_jp rejected: state is PAUSED (motion needs ENABLED and homed)"


def test_a_message_whose_handling_raises_is_logged_with_its_key_and_traceback(caplog):
    class _HomeBug(SimBackend):
        def home(self):
            raise RuntimeError("driver bug in home()")

    h = _on(_HomeBug)
    caplog.set_level(logging.ERROR, logger=CORE_LOG)
    _send_state(h, "enable")
    h.step()
    _send_state(h, "home")
    h.step()
    records = [r for r in caplog.records if r.name == CORE_LOG]
    assert [r.getMessage() for r in records] == ["handling state_command"]
    assert records[0].exc_info is not None and "driver bug" in str(records[0].exc_info[1])


def test_a_drive_that_drops_its_power_by_itself_is_disabled_said_under_operating_state(ready):
    h = ready
    _moving(h)
    n = len(h.out)
    h.backend.disable()  # the drive's own enable input opened: an emergency stop, a cut cable
    h.step()
    assert h.core.state == "DISABLED" and not h.core.busy
    assert _errors(h, n) == [("wrist/operating_state", "the drive reports it is no longer powered: DISABLED")]
    published = [m for _, name, m in h.out[n:] if name == P.OPERATING_STATE]
    assert [(m["state"], m["fault"]) for m in published] == [("DISABLED", None)]
    t = next(tm for tm, name, m in h.out[n:] if name == P.OPERATING_STATE)
    h.run(STATE_PERIOD * 1.5)
    seen = [tm for tm, name, m in h.out if name == P.OPERATING_STATE and tm >= t]
    assert len(seen) == 2 and seen[1] - seen[0] == pytest.approx(STATE_PERIOD, abs=1.5 * h.dt)


class _NeverHomes(SimBackend):
    """A drive that accepts `home` and never starts it (a drive's defect)."""

    def home(self):
        return Status(True)


def test_a_homing_that_never_finishes_is_a_fault_after_homing_timeout_s_and_never_homed():
    cfg = dataclasses.replace(CFG, controller=dataclasses.replace(CFG.controller, homing_timeout_s=0.2))
    h = _on(_NeverHomes, cfg)
    _send_state(h, "enable")
    h.step()
    _send_state(h, "home")
    h.step()
    t0 = h.now
    while h.core.state != "FAULT" and h.now - t0 < 1.0:
        assert not h.core.homed
        h.step()
    assert h.core.fault == "homing did not finish within 0.2 s"
    assert 0.2 <= h.now - t0 <= 0.2 + 2 * h.dt
    assert not h.core.homed


class _Recorder:
    """A tracker that records what it is asked (the true wire positions) and has no sample to give."""

    def __init__(self) -> None:
        self.asked: list[tuple[float, float]] = []

    def measure(self, q, token=None):
        self.asked.append(tuple(q))
        return None


def test_a_tracker_is_asked_with_the_simulation_s_true_wire_positions():
    h = Harness()
    tracker = _Recorder()
    h.core = ControllerCore(
        CFG, h.backend, h.model, h._publish, wall=lambda: h.now, tracker=tracker, clock=lambda: h.now
    )
    h.ready()
    h.send(P.MOVE_JP, {"position": [1.0, -1.0]})
    h.run(0.3)
    assert tracker.asked and tracker.asked[-1] == h.backend.load_positions()
