"""Tip feedback: the correction converges on a plant that differs from the model, is blind to the tracker's
latency, is rate-limited and bounded, does not wind up beyond reach, and ramps out when the tracker is silent."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from wristctl.config import load_config
from wristctl.controller.tip_feedback import TipFeedback
from wristctl.kinematics import load_model
from wristctl.kinematics.model import angles_to_direction, direction_to_angles

CFG = load_config()
MODEL = load_model(CFG.wrist, "inconstant")
RATE = CFG.controller.rate_hz


def _rot_x(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


BIAS = _rot_x(1.5)  # the plant's tip is the model's turned by 1.5 deg: a model error to correct


def _true_angles(q):
    return direction_to_angles(BIAS @ MODEL.forward(q).rotation[:, 2])


def _angle_deg(a, b) -> float:
    return math.degrees(math.acos(min(1.0, float(np.dot(a, b)))))


def _fb(**kw) -> TipFeedback:
    return TipFeedback(dataclasses.replace(CFG.controller.tip_feedback, **kw), MODEL, RATE)


def test_the_measured_tip_converges_to_the_goal_on_a_plant_that_differs_from_the_model():
    fb = _fb(gain=0.2, max_rate_deg_s=20.0)
    goal = (math.radians(30.0), math.radians(40.0))
    t, open_loop = 0.0, None
    for k in range(200):  # 40 Hz for 5 s, the goal held
        q = fb.drives(tuple(MODEL.inverse_angles(*fb.corrected(*goal)).q))  # as the core sends it
        err = _angle_deg(angles_to_direction(*_true_angles(q)), angles_to_direction(*goal))
        open_loop = err if open_loop is None else open_loop
        for _ in range(25):
            t += 1.0 / RATE
            fb.record(t, q)
            fb.tick(t, 1.0 / RATE)
        fb.observe(t, *_true_angles(q), stamp=t - 0.010)  # measured 10 ms before it arrives
    assert open_loop > 1.0  # the plant's error before any sample
    assert err < 0.02, (open_loop, err)
    assert fb.closed and fb.weight == 1.0


def test_latency_is_not_error_the_sample_is_set_against_the_positions_at_its_stamp():
    fb = _fb(calibrate_wires=False)
    t = 0.0
    for k in range(2000):  # a fast sweep; the tracker is the model itself, 10 ms late
        t = k / RATE
        q = (2.5 * math.sin(2 * math.pi * 1.0 * t), 2.5 * math.cos(2 * math.pi * 1.0 * t))
        fb.record(t, q)
        if k % 25 == 0 and k > 20:
            ts = t - 0.010
            qs = (2.5 * math.sin(2 * math.pi * ts), 2.5 * math.cos(2 * math.pi * ts))
            pose = MODEL.forward(qs)
            said = fb.observe(t, pose.theta, pose.phi, stamp=ts)
            assert said is None or "closes the loop" in said, said
    assert fb.correction_deg < 0.01, fb.correction_deg  # interpolation error only


def test_the_wire_calibration_learns_a_gain_and_a_slack():
    fb = _fb(gain=0.2)
    rng = np.random.default_rng(3)
    t = 0.0
    for k in range(400):  # samples over the workspace of a plant whose wires are 0.95 q + 0.05 mm
        q = (float(rng.uniform(-2.5, 2.5)), float(rng.uniform(-2.5, 2.5)))
        t += 0.025
        fb.record(t, q)
        true = MODEL.forward((0.95 * q[0] + 0.05, 0.95 * q[1] + 0.05))
        fb.observe(t, true.theta, true.phi, stamp=t)
        fb.tick(t, 0.025)
    assert np.allclose(fb.calibration.theta, [[0.95, 0.0], [0.0, 0.95], [0.05, 0.05]], atol=2e-3), fb.calibration.theta
    goal = MODEL.forward((1.0, -0.5))
    q = fb.drives(tuple(MODEL.inverse_angles(*fb.corrected(goal.theta, goal.phi)).q))
    reached = MODEL.forward((0.95 * q[0] + 0.05, 0.95 * q[1] + 0.05))
    assert _angle_deg(reached.rotation[:, 2], goal.rotation[:, 2]) < 0.01


def test_the_correction_is_rate_limited_and_bounded():
    fb = _fb(gain=1.0, max_rate_deg_s=20.0, max_correction_deg=5.0, calibrate_wires=False)
    q = (1.0, 0.5)
    fb.record(0.0, q)
    fb.record(1.0, q)
    far = direction_to_angles(_rot_x(40.0) @ MODEL.forward(q).rotation[:, 2])  # 40 deg off
    fb.observe(0.5, *far, stamp=0.5)  # the first sample: at most rate x timeout_s
    assert fb.correction_deg <= 20.0 * CFG.controller.tip_feedback.timeout_s + 1e-6
    before = fb.correction_deg
    fb.observe(0.525, *far, stamp=0.5)  # 25 ms later: at most 0.5 deg more
    assert fb.correction_deg - before <= 20.0 * 0.025 + 1e-6
    for k in range(100):
        fb.observe(0.55 + 0.025 * k, *far, stamp=0.5)
    assert abs(fb.correction_deg - 5.0) < 1e-6  # never beyond max_correction_deg


def test_beyond_reach_a_sample_never_grows_the_correction():
    fb = _fb(gain=0.5, calibrate_wires=False)
    q = (1.0, 0.5)
    fb.record(0.0, q)
    fb.record(1.0, q)
    fb.observe(0.2, *_true_angles(q), stamp=0.5)
    grown = fb.correction_deg
    fb.saturated = True
    for k in range(10):
        fb.observe(0.3 + 0.025 * k, *_true_angles(q), stamp=0.5)
    assert fb.correction_deg == pytest.approx(grown)


def test_a_silent_tracker_opens_the_loop_once_and_the_correction_ramps_out_without_a_jump():
    fb = _fb(gain=1.0, max_rate_deg_s=20.0, timeout_s=0.25, calibrate_wires=False)
    q = (1.0, 0.5)
    t = 0.0
    for k in range(40):
        t += 0.025
        fb.record(t, q)
        fb.observe(t, *_true_angles(q), stamp=t)
    assert fb.closed and fb.correction_deg > 1.0
    said, sizes = [], []
    for k in range(1000):  # 1 s of silence
        t += 1.0 / RATE
        fb.record(t, q)
        s = fb.tick(t, 1.0 / RATE)
        if s:
            said.append(s)
        sizes.append(fb.correction_deg)
    assert len(said) == 1 and "open loop" in said[0] and not fb.closed
    steps = np.abs(np.diff(sizes))
    assert steps.max() <= 20.0 / RATE + 1e-9  # ramped at the rate, never a jump
    assert sizes[-1] == 0.0 and fb.weight == 0.0
    t += 0.025
    fb.record(t, q)
    assert "closes the loop" in fb.observe(t, *_true_angles(q), stamp=t)


def test_a_sample_outside_the_history_is_not_used_and_says_why():
    fb = _fb()
    assert "no wire positions" in fb.observe(0.0, 0.1, 0.0, stamp=0.0)
    for k in range(1000):
        fb.record(k / RATE, (0.0, 0.0))
    assert "old, beyond" in fb.observe(1.0, 0.1, 0.0, stamp=-5.0)
    assert "ahead of" in fb.observe(1.0, 0.1, 0.0, stamp=5.0)
    assert fb.samples == 0 and not fb.correction.any()
