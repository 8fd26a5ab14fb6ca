"""Tip feedback on simulated time, against the twin plant (which differs from the model on purpose: wire
slack and compliance, the screws' dead band) and its tracker (40 Hz, 10 ms late, noisy): the true tip's
steady-state error, closed loop beside open loop; a tracker that falls silent opens the loop once, without
a jump."""

from __future__ import annotations

import pytest

from wristctl.config import load_config
from wristctl.controller import protocol as P
from wristctl.controller import simtime

pytestmark = pytest.mark.slow


def test_closed_loop_brings_the_true_tip_within_its_goals_where_open_loop_is_far_off():
    m = simtime.run_scenario_sim("esd-marking", plant="twin", write=False, tracker_noise_mm=0.05, tracker_noise_deg=0.2)
    closed, opened = m["tip_error"], m["open_loop"]["tip_error"]
    print(f"esd-marking steady state: closed {closed}, open {opened}")
    assert m["tip_feedback"]["enabled"] and m["tip_feedback"]["samples"] > 300 and m["tip_feedback"]["closed"]
    assert closed["direction_rms_deg"] <= 0.2 and closed["position_rms_mm"] <= 0.05, closed
    assert opened["direction_rms_deg"] > 5 * closed["direction_rms_deg"], (opened, closed)
    assert not m["faults"] and not m["joints"]["motion_limit_exceeded"] and m["joints"]["limit_violations"] == 0


def test_a_silent_tracker_opens_the_loop_once_and_the_wrist_moves_without_a_jump():
    cfg = load_config()
    said: list[str] = []
    setpoints: list[list[float]] = []

    def on(name, msg, _t):
        if name == P.ERROR and msg["key"].endswith(P.TRACKER_MEASURED_CP):
            said.append(msg["message"])
        elif name == P.SETPOINT_JS:
            setpoints.append(msg["acceleration"])

    ls = simtime.Lockstep(cfg, "twin", on_publish=on)
    ls.prepare()
    ls.move_cp(0.6, 0.5)
    t0 = ls.now
    for k in range(600):  # a 3 s hold at 200 Hz
        ls.send(P.SERVO_CP, {"theta": 0.6, "phi": 0.5, "stamp": t0 + k / 200}, at=t0 + k / 200)
    ls.run_until(t0 + 1.5)
    assert ls.core.tip.closed and ls.core.tip.weight == 1.0 and ls.core.tip.samples > 40
    ls.em_tracker = None  # the tracker falls silent
    ls.run_until(t0 + 3.0)
    assert not ls.core.tip.closed and ls.core.tip.correction_deg == 0.0 and ls.core.tip.weight == 0.0
    assert sum("closes the loop" in s for s in said) == 1
    assert sum("silent" in s and "open loop" in s for s in said) == 1, said
    amax = cfg.controller.motion.max_acceleration
    assert all(abs(a[i]) <= amax[i] * (1 + 1e-9) for a in setpoints for i in range(2))  # smoothed, no jump
    assert ls.core.state == "ENABLED" and ls.core.fault is None
