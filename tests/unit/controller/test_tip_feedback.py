"""Tip feedback: the correction converges on a plant that differs from the model, is blind to the tracker's
latency, is bounded and rate-limited whatever a tracker says, does not wind up beyond reach, ramps out when
the tracker is silent, and refuses samples outside its history."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from wristctl.config import load_config
from wristctl.controller.tip_feedback import TipFeedback
from wristctl.kinematics import load_model
from wristctl.kinematics.pose import angles_to_direction, direction_to_angles

CFG = load_config()
MODEL = load_model(CFG.wrist, "inconstant")
RATE = CFG.controller.rate_hz
TF = CFG.controller.tip_feedback


def _rot_x(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


BIAS = _rot_x(1.5)  # the plant's tip is the model's turned by 1.5 deg: a model error to correct


def _true_angles(q):
    return direction_to_angles(BIAS @ MODEL.forward(q).rotation[:, 2])


def _angle_deg(a, b) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, float(np.dot(a, b))))))


def _fb(**kw) -> TipFeedback:
    return TipFeedback(dataclasses.replace(TF, **kw), MODEL, RATE)


def _drive(fb: TipFeedback, now: float, goal) -> tuple[float, float]:
    """What the core sends the drives for a Cartesian goal: the IK of the corrected goal."""
    return tuple(float(v) for v in MODEL.inverse_angles(*fb.corrected(now, *goal)).q)


def test_the_measured_tip_converges_to_the_goal_on_a_plant_that_differs_from_the_model():
    fb = _fb()
    goal = (math.radians(30.0), math.radians(40.0))
    t, open_loop = 0.0, None
    for _ in range(200):  # 40 Hz for 5 s, the goal held (and re-sent, as a stream does)
        q = _drive(fb, t, goal)
        err = _angle_deg(angles_to_direction(*_true_angles(q)), angles_to_direction(*goal))
        open_loop = err if open_loop is None else open_loop
        for _ in range(25):
            t += 1.0 / RATE
            fb.record(t, q)
            fb.tick(t, 1.0 / RATE)
        fb.observe(t, *_true_angles(q), stamp=t - 0.010)  # measured 10 ms before it arrives
    assert open_loop > 1.0  # the plant's error before any sample
    assert err < 0.02, (open_loop, err)
    assert fb.closed and fb.weight == 1.0 and fb.correction_deg <= TF.max_correction_deg + 1e-9


def test_latency_is_not_error_the_sample_is_set_against_the_positions_at_its_stamp():
    fb = _fb(calibrate_wires=False)
    for k in range(2000):  # a fast sweep; the tracker is the model itself, 10 ms late
        t = k / RATE
        q = (2.5 * math.sin(2 * math.pi * t), 2.5 * math.cos(2 * math.pi * t))
        fb.record(t, q)
        if k % 25 == 0 and k > 20:
            ts = t - 0.010
            pose = MODEL.forward((2.5 * math.sin(2 * math.pi * ts), 2.5 * math.cos(2 * math.pi * ts)))
            used, _ = fb.observe(t, pose.theta, pose.phi, stamp=ts)
            assert used
    assert math.degrees(np.linalg.norm(fb.correction)) < 0.01  # interpolation error only


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    lies=st.lists(
        st.tuples(st.floats(0.0, math.pi), st.floats(-10.0, 10.0), st.floats(-0.6, 0.05)), min_size=1, max_size=40
    ),
    goal=st.tuples(st.floats(0.0, 1.4), st.floats(-math.pi, math.pi)),
    every=st.integers(1, 50),
)
def test_whatever_a_tracker_says_the_goal_moves_by_at_most_the_bound_and_the_rate(lies, goal, every):
    """A lying tracker (any direction, any stamp within and beyond the history), calibration on: each goal given
    to the IK is within max_correction_deg of the commanded one and moves by at most max_rate_deg_s."""
    fb = _fb()
    g = angles_to_direction(*goal)
    t, prev, prev_t = 0.0, None, None
    q = (0.0, 0.0)
    for k in range(len(lies) * every + 200):
        t += 1.0 / RATE
        fb.record(t, q)
        fb.tick(t, 1.0 / RATE)
        if k % every == 0 and k // every < len(lies):
            theta, phi, age = lies[k // every]
            fb.observe(t, theta, phi, stamp=t + age)
        d = angles_to_direction(*fb.corrected(t, *goal))
        assert _angle_deg(d, g) <= TF.max_correction_deg + 1e-6
        if prev is not None:
            assert _angle_deg(d, prev) <= TF.max_rate_deg_s * (t - prev_t) + 1e-6
        prev, prev_t = d, t
        q = tuple(float(v) for v in MODEL.inverse_angles(*direction_to_angles(d)).q)


def test_beyond_reach_a_sample_never_grows_the_correction():
    fb = _fb(gain=0.5, calibrate_wires=False)
    q = (1.0, 0.5)
    fb.record(0.0, q)
    fb.record(0.4, q)
    fb.observe(0.2, *_true_angles(q), stamp=0.3)
    grown = float(np.linalg.norm(fb.correction))
    fb.saturated = True
    for k in range(10):
        fb.observe(0.3 + 0.025 * k, *_true_angles(q), stamp=0.3)
    assert float(np.linalg.norm(fb.correction)) <= grown + 1e-12


def test_a_silent_tracker_opens_the_loop_once_and_the_correction_ramps_out_without_a_jump():
    fb = _fb(timeout_s=0.25)
    goal = (0.6, 0.5)
    q = _drive(fb, 0.0, goal)
    t = 0.0
    for _ in range(80):
        for _ in range(25):
            t += 1.0 / RATE
            fb.record(t, q)
            fb.tick(t, 1.0 / RATE)
            q = _drive(fb, t, goal)
        fb.observe(t, *_true_angles(q), stamp=t)
    assert fb.closed and fb.correction_deg > 0.5
    said, sizes = [], []
    for _ in range(1000):  # 1 s of silence, the goal still streamed
        t += 1.0 / RATE
        fb.record(t, q)
        s = fb.tick(t, 1.0 / RATE)
        if s:
            said.append(s)
        q = _drive(fb, t, goal)
        sizes.append(fb.correction_deg)
    assert len(said) == 1 and "open loop" in said[0] and not fb.closed
    assert np.abs(np.diff(sizes)).max() <= TF.max_rate_deg_s / RATE + 1e-9  # ramped at the rate, never a jump
    assert sizes[-1] == 0.0 and fb.weight == 0.0
    t += 0.025
    fb.record(t, q)
    used, said_again = fb.observe(t, *_true_angles(q), stamp=t)
    assert used and "closes the loop" in said_again


def test_a_sample_outside_the_history_is_not_used_and_says_why():
    fb = _fb()
    assert fb.observe(0.0, 0.1, 0.0, stamp=0.0) == (False, fb.observe(0.0, 0.1, 0.0, stamp=0.0)[1])
    assert "no wire positions" in fb.observe(0.0, 0.1, 0.0, stamp=0.0)[1]
    for k in range(3000):  # 3 s of positions; only the last history_s (0.5 s) may be used
        fb.record(k / RATE, (0.0, 0.0))
    for stamp, why in ((2.999 - TF.history_s - 0.01, "old, beyond"), (-5.0, "old, beyond"), (5.0, "ahead of")):
        used, said = fb.observe(3.0, 0.1, 0.0, stamp=stamp)
        assert not used and why in said, (stamp, said)
    assert fb.samples == 0 and not fb.correction.any()
    assert fb.observe(3.0, 0.1, 0.0, stamp=2.999 - TF.history_s + 0.01)[0]


def test_the_wire_calibration_learns_a_gain_and_a_slack():
    fb = _fb(calibration_forgetting=0.995)  # over the whole square: an affine plant is affine everywhere
    rng = np.random.default_rng(3)
    t = 0.0
    for _ in range(400):  # samples over the workspace of a plant whose wires are 0.95 q + 0.05 mm
        q = (float(rng.uniform(-2.5, 2.5)), float(rng.uniform(-2.5, 2.5)))
        t += 0.025
        fb.record(t, q)
        true = MODEL.forward((0.95 * q[0] + 0.05, 0.95 * q[1] + 0.05))
        fb.observe(t, true.theta, true.phi, stamp=t)
        fb.tick(t, 0.025)
    assert np.allclose(fb.calibration.theta, [[0.95, 0.0], [0.0, 0.95], [0.05, 0.05]], atol=2e-3), fb.calibration.theta
    goal = MODEL.forward((1.0, -0.5))
    for k in range(100):  # the goal streamed: the offset reaches its value within the rate limit
        q = _drive(fb, t + 0.005 * k, (goal.theta, goal.phi))
    reached = MODEL.forward((0.95 * q[0] + 0.05, 0.95 * q[1] + 0.05))
    assert _angle_deg(reached.rotation[:, 2], goal.rotation[:, 2]) < 0.05


def test_a_calibration_driven_singular_or_not_finite_by_lying_samples_leaves_the_goal_within_the_bound():
    fb = _fb()
    q = (1.0, 0.5)
    for k in range(20):
        fb.record(0.025 * k, q)
        fb.observe(0.025 * k, *_true_angles(q), stamp=0.025 * k)
        fb.tick(0.025 * k, 0.025)
    goal = (0.6, 0.5)
    for bad in (
        [[0.0, 0.0], [0.0, 0.0], [0.1, 0.1]],
        [[1.0, 1.0], [1.0, 1.0], [0.0, 0.0]],
        [[np.nan, 0], [0, 1], [0, 0]],
    ):
        fb.calibration.theta = np.array(bad, dtype=float)
        d = angles_to_direction(*fb.corrected(1.0, *goal))
        assert np.isfinite(d).all() and _angle_deg(d, angles_to_direction(*goal)) <= TF.max_correction_deg + 1e-6
