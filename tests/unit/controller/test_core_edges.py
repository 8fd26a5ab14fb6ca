"""The core at its edges: the state period restarted by every kind of change, power removed in the tick of a
disable at rest, a shutdown that stops rather than finishes, the setpoint that follows a homing, a refused
setpoint kept as the one published, tip feedback that really corrects the goal, the drive's refusals said in
full. Oracles of the tests' own, as in test_core_answers.py."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from tests.unit.controller.conftest import Harness
from tests.unit.controller.test_core_answers import (
    CFG,
    LIMIT,
    MOTION,
    STATE_PERIOD,
    _errors,
    _homing,
    _moving,
    _send_state,
    _tracker,
    _tracker_said,
)
from wristctl.controller import protocol as P

OFF_BEAT = 0.4 * STATE_PERIOD  # a change this long after a periodic message, so that the two schedules differ


def _states_since(h: Harness, t: float) -> list[tuple[float, dict]]:
    return [(tm, m) for tm, name, m in h.out if name == P.OPERATING_STATE and tm >= t]


def _assert_period_restarts(h: Harness, what: str) -> None:
    """The latest change of state was published at once and the next message comes a state period later."""
    t_change = max(tm for tm, name, m in h.out if name == P.OPERATING_STATE)
    h.run(STATE_PERIOD * 1.2)
    seen = _states_since(h, t_change)
    assert len(seen) == 2, (what, [(tm, m["state"]) for tm, m in seen])
    assert seen[1][0] - seen[0][0] == pytest.approx(STATE_PERIOD, abs=1.5 * h.dt), (what, seen)


def test_every_kind_of_change_restarts_the_state_period_at_its_own_time(ready):
    h = ready
    for what, act in [
        ("pause", lambda: _send_state(h, "pause")),
        ("resume", lambda: _send_state(h, "resume")),
        ("disable at rest", lambda: _send_state(h, "disable")),
        ("enable", lambda: _send_state(h, "enable")),
        ("a fault of the drive", lambda: h.send(P.SIM_INJECT, {"fault": "limit_trip", "axis": 1, "on": True})),
        (
            "reset",
            lambda: (h.send(P.SIM_INJECT, {"fault": "limit_trip", "axis": 1, "on": False}), _send_state(h, "reset")),
        ),
        ("enable again", lambda: _send_state(h, "enable")),
    ]:
        h.run(OFF_BEAT)
        act()
        h.step(2)
        _assert_period_restarts(h, what)


def test_a_disable_that_brakes_first_restarts_the_period_when_power_goes(ready):
    h = ready
    h.run(OFF_BEAT)
    _moving(h)
    _send_state(h, "disable")
    for _ in range(2000):
        h.step()
        if h.core.state == "DISABLED":
            break
    _assert_period_restarts(h, "disable after braking")


def test_a_new_cause_while_faulted_restarts_the_period():
    h = Harness().ready()
    h.core.internal_error("first")
    h.step()
    h.run(OFF_BEAT)
    h.send(P.SIM_INJECT, {"fault": "limit_trip", "axis": 0, "on": True})  # the drive's cause replaces it
    h.step(2)
    assert h.core.fault.startswith("axis 1: limit switch tripped")
    _assert_period_restarts(h, "a new cause")


def test_a_disable_at_rest_removes_power_in_its_own_tick(ready):
    h = ready
    for state in ("ENABLED", "PAUSED"):
        if state == "PAUSED":
            _send_state(h, "enable")
            h.step()
            _send_state(h, "pause")
            h.step()
        assert h.core.state == state
        _send_state(h, "disable")
        h.step()
        assert h.core.state == "DISABLED" and not h.core.disabling


def test_a_shutdown_stops_within_the_braking_time_not_at_the_end_of_the_motion(ready):
    h = ready
    _moving(h, P.SERVO_JP)
    v0 = max(abs(v) for v in h.core.setpoint.velocity)
    t0 = h.now
    h.core.begin_shutdown(h.now)
    while not h.core.at_rest() and h.now - t0 < 3.0:
        h.step()
    a, j = MOTION.max_acceleration[0], MOTION.max_jerk[0]
    assert h.now - t0 <= v0 / a + 2 * a / j + 0.02, (h.now - t0, v0)
    assert max(abs(h.core.setpoint.position[i] - (2.5, -2.5)[i]) for i in range(2)) > 0.1


def test_while_the_drive_homes_the_setpoint_is_what_it_measures_at_zero_acceleration():
    h = _homing()
    k0 = len(h.samples)
    h.run(0.1)
    _send_state(h, "pause")
    h.step()
    for t, sp in h.samples[k0:]:
        assert sp.acceleration == (0.0, 0.0), (t, sp)
    assert h.core.setpoint.position == h.core.measured.position
    assert h.core.setpoint.velocity == h.core.measured.velocity


def test_the_setpoint_a_fault_refused_is_the_one_published_and_the_period_restarts(ready):
    h = ready
    h.run(OFF_BEAT)
    bad = (LIMIT[0] + 0.02, 0.0)
    h.core.smoother.hold(bad)
    h.step()
    assert h.core.state == "FAULT" and h.core.fault.startswith(f"internal error: setpoint {bad[0]!r} mm on axis 1")
    assert h.core.setpoint.position == bad
    _assert_period_restarts(h, "the setpoint guard")


def test_tip_feedback_corrects_the_goal_by_what_the_tracker_measures(ready):
    """A tracker that sees the tip 1 deg further than the model: the loop closes, its correction grows, and
    the joint goal of a Cartesian command is no longer the model's plain inverse for it."""
    h = ready
    h.send(P.MOVE_CP, {"theta": 0.5, "phi": 0.3})
    h.run(1.0)
    for _ in range(100):  # 100 Hz for 1 s, the goal held by a stream beside it
        m = h.latest(P.MEASURED_CP)
        h.send(P.TRACKER_MEASURED_CP, {"stamp": h.now, "theta": m["theta"] + math.radians(1.0), "phi": m["phi"]})
        h.send(P.SERVO_CP, {"theta": 0.5, "phi": 0.3})
        h.step(10)
    stats = h.core.tip_stats()
    assert stats["tip_feedback"] == "closed" and 0.5 < stats["tip_correction_deg"] <= 1.5, stats
    h.send(P.SERVO_CP, {"theta": 0.5, "phi": 0.3})
    h.step()
    plain = h.core.model.inverse_angles(0.5, 0.3).q
    off = max(abs(h.core.goal.q[i] - float(plain[i])) for i in range(2))
    assert 1e-3 < off < 0.2, off  # corrected by about a degree's worth, not another goal altogether
    assert not [e for e in h.errors() if "internal error" in e]


def test_each_solve_s_duration_is_kept_for_the_stats(ready):
    h = ready
    h.core.times.ik.clear()
    for _ in range(3):
        h.send(P.SERVO_CP, {"theta": 0.3, "phi": 0.1})
        h.step()
    assert len(h.core.times.ik) == 3 and all(0.0 < x < 1.0 for x in h.core.times.ik)


@pytest.mark.parametrize("axis", [0, 1])
def test_a_solve_not_finite_on_either_axis_is_refused(ready, axis):
    class _NaNModel:
        def __init__(self, model) -> None:
            self._m = model

        def inverse_angles(self, theta, phi):
            res = self._m.inverse_angles(theta, phi)
            q = [float(res.q[0]), float(res.q[1])]
            q[axis] = math.inf
            return dataclasses.replace(res, q=np.array(q))

        def __getattr__(self, name):
            return getattr(self._m, name)

    h = ready
    h.core.model = _NaNModel(h.core.model)
    n = len(h.out)
    h.send(P.SERVO_CP, {"theta": 0.6, "phi": 0.0})
    h.step()
    assert [m for _, m in _errors(h, n) if "is not finite" in m]
    assert not h.core.streaming


def test_a_reset_the_drive_refuses_is_said_with_its_reason_and_the_fault_stays(ready):
    h = ready
    h.send(P.SIM_INJECT, {"fault": "encoder_dropout", "axis": 1, "on": True})
    h.step(2)
    assert h.core.state == "FAULT"
    n = len(h.out)
    _send_state(h, "reset")
    h.step()
    (key, message), *_ = _errors(h, n)
    assert key == "wrist/state_command" and message.startswith("reset refused: ")
    assert "axis 2: encoder signal lost" in message and message.endswith("; staying in FAULT")
    assert h.core.state == "FAULT"


@pytest.mark.parametrize("command", ["enable", "home", "pause", "resume"])
def test_a_state_command_in_fault_is_refused_naming_the_fault(ready, command):
    h = ready
    h.core.internal_error("boom")
    h.step()
    n = len(h.out)
    _send_state(h, command)
    h.step()
    assert _errors(h, n) == [("wrist/state_command", f"{command} rejected in FAULT (boom): reset first")]


def test_a_stall_turned_off_frees_the_axis(ready):
    h = ready
    h.send(P.SIM_INJECT, {"fault": "stall", "axis": 0, "on": True})
    h.send(P.SIM_INJECT, {"fault": "stall", "axis": 0, "on": False})
    h.send(P.MOVE_JP, {"position": [0.5, 0.0]})
    h.run(0.5)
    assert h.backend.truth().screw[0] == pytest.approx(0.5, abs=0.05)
    assert h.core.state == "ENABLED"


def test_a_flood_started_by_a_sample_too_soon_ends_a_second_after_the_last_superseded_one(ready):
    h = ready
    _tracker(h)
    h.step(10)
    n = len(h.out)
    _tracker(h)
    h.step()
    _tracker(h)  # 1 ms after the one used: superseded, not due
    h.step()
    t_last = h.now
    rate = CFG.controller.tip_feedback.max_sample_rate_hz
    assert _tracker_said(h, n)[-1].startswith(f"tracker samples arrive faster than max_sample_rate_hz ({rate:g} Hz)")
    ended = None
    for _ in range(80):
        h.step(19)
        _tracker(h)
        h.step()
        if ended is None and any("superseded ended" in m for m in _tracker_said(h, n)):
            ended = h.now
    assert ended is not None and 1.0 < ended - t_last <= 1.0 + 0.021
    assert _tracker_said(h, n)[-1] == "tracker samples superseded ended after 1 command(s)"


def test_a_servo_target_the_limit_guard_refuses_is_said_once_and_its_end_with_a_count(ready):
    h = ready
    h.send(P.MOVE_JP, {"position": [2.0, 0.0]})
    h.run(1.0)
    n = len(h.out)
    for _ in range(3):  # 3 mm in a millisecond: its stop would pass the limit
        h.send(P.SERVO_JP, {"position": [LIMIT[0], 0.0], "stamp": h.now})
        h.send(P.SERVO_JP, {"position": [2.0, 0.0], "stamp": h.now - 0.001})
        h.step()
    said = [m for k, m in _errors(h, n) if k == "wrist/servo_jp"]
    assert len(said) >= 1 and said[0].startswith("servo_jp: ") and said[0].endswith(": following the previous plan")
    h.send(P.SERVO_JP, {"position": [2.0, 0.0]})
    h.step()
    ended = [m for k, m in _errors(h, n) if k == "wrist/servo_jp" and "ended after" in m]
    assert ended and ended[-1].startswith("servo target refused by the limit guard ended after ")


def test_a_servo_stream_is_not_busy_only_a_move_is(ready):
    """../shared/PROTOCOL.md: a move is busy until it arrives; a stream is followed sample by sample."""
    h = ready
    n = len(h.out)
    _moving(h, P.SERVO_JP)
    assert not h.core.busy
    assert all(m["is_busy"] is False for _, name, m in h.out[n:] if name == P.OPERATING_STATE)


def test_a_stream_s_velocity_comes_from_its_stamps_not_from_when_its_samples_arrive(ready):
    """Two samples 4 ms apart by their stamps (5 mm/s) arriving in one tick, as a bursty network delivers
    them: the setpoint reaches the newest target still moving at about the stream's speed, which an estimate
    from the arrival times (no time between them) would not give."""
    h = ready
    x0 = float(h.core.setpoint.position[0])
    t = h.now
    h.send(P.SERVO_JP, {"position": [x0, 0.0], "stamp": t - 0.004})
    h.send(P.SERVO_JP, {"position": [x0 + 0.02, 0.0], "stamp": t})
    for _ in range(100):
        h.step()
        if h.core.setpoint.position[0] >= x0 + 0.02 - 1e-9:
            break
    assert h.core.setpoint.position[0] >= x0 + 0.02 - 1e-9
    assert h.core.setpoint.velocity[0] > 2.5, h.core.setpoint


@pytest.mark.parametrize("biased_first", [True, False])
def test_of_a_tick_s_tracker_samples_the_newest_is_the_one_used(ready, biased_first):
    """Pairs of samples in one tick, one where the model's tip is and one 1 deg off: the correction follows
    the newest of each pair, so it grows only when the newest is the one off."""
    h = ready
    h.send(P.MOVE_CP, {"theta": 0.5, "phi": 0.3})
    h.run(1.0)
    for _ in range(100):
        m = h.latest(P.MEASURED_CP)
        exact = {"stamp": h.now, "theta": m["theta"], "phi": m["phi"]}
        off = {**exact, "theta": m["theta"] + math.radians(1.0)}
        for s in (off, exact) if biased_first else (exact, off):
            h.send(P.TRACKER_MEASURED_CP, s)
        h.send(P.SERVO_CP, {"theta": 0.5, "phi": 0.3})
        h.step(10)
    deg = h.core.tip_stats()["tip_correction_deg"]
    if biased_first:
        assert deg < 0.1, deg
    else:
        assert deg > 0.5, deg
