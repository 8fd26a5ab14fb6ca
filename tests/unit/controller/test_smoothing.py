"""JointSmoother on its own: holds, plans within the joint and motion limits, refuses what would overshoot
and keeps the previous plan, brakes, and samples any time without a jump."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from tests.support.trajectory import Limits, assert_within, of_setpoints
from wristctl.config import load_config
from wristctl.controller.smoothing import JointSmoother

MOTION = load_config().controller.motion
LIMITS = (3.0, 3.0)
V, A, J = MOTION.max_velocity[0], MOTION.max_acceleration[0], MOTION.max_jerk[0]
LIMITS_OF = Limits(LIMITS, MOTION.max_velocity, MOTION.max_acceleration, MOTION.max_jerk)


def _smoother() -> JointSmoother:
    s = JointSmoother(MOTION, LIMITS)
    s.hold((0.0, 0.0))
    return s


def _samples(s: JointSmoother, t0: float, t1: float, dt: float = 1e-3):
    return [(t, s.sample(t)) for t in np.arange(t0, t1, dt)]


def _within_limits(samples) -> None:
    assert_within(of_setpoints(samples), LIMITS_OF)


def test_hold_is_still_and_not_busy():
    s = _smoother()
    s.hold((1.0, -0.5))
    sp = s.sample(12.3)
    assert sp.position == (1.0, -0.5) and sp.velocity == (0.0, 0.0) and sp.acceleration == (0.0, 0.0)
    assert not s.busy(12.3)


def test_a_plan_reaches_its_target_within_the_limits_and_is_busy_until_then():
    s = _smoother()
    assert s.plan(0.0, (2.0, -1.0)).accepted
    assert s.busy(0.01)
    samples = _samples(s, 0.0, 2.0)
    _within_limits(samples)
    end = s.sample(2.0)
    np.testing.assert_allclose(end.position, (2.0, -1.0), atol=1e-12)
    assert not s.busy(2.0)
    # both axes arrive together (time synchronisation)
    moving = [t for t, sp in samples if max(abs(v) for v in sp.velocity) > 1e-9]
    last = [max(t for t, sp in samples if abs(sp.velocity[i]) > 1e-9) for i in range(2)]
    assert abs(last[0] - last[1]) < 2e-3 and moving


def test_a_target_beyond_the_joint_limits_is_refused_and_the_previous_plan_goes_on():
    s = _smoother()
    s.plan(0.0, (1.0, 0.0))
    before = [s.sample(t) for t in (0.1, 0.2, 0.5)]
    r = s.plan(0.05, (3.5, 0.0))
    assert not r.accepted and "beyond the joint limit" in r.reason and s.refused == 1
    assert [s.sample(t) for t in (0.1, 0.2, 0.5)] == before


def test_a_plan_whose_stop_would_pass_the_limit_is_refused():
    s = _smoother()
    r = s.plan(0.0, (2.95, 0.0), velocity=(V, 0.0))  # arriving at full speed 0.05 mm short of the limit
    assert not r.accepted and "would reach" in r.reason
    ok = s.plan(0.0, (2.0, 0.0), velocity=(1.0, 0.0))
    assert ok.accepted
    _within_limits(_samples(s, 0.0, 3.0))  # the plan and its braking tail


def test_brake_stops_within_the_motion_limits_and_the_braking_distance():
    s = _smoother()
    s.plan(0.0, (-2.5, 2.5))
    t_brake = 0.25
    v0 = s.sample(t_brake).velocity
    x0 = s.sample(t_brake).position
    assert max(abs(v) for v in v0) > 0.5 * V
    before = _samples(s, 0.0, t_brake)
    assert s.brake(t_brake).accepted
    samples = _samples(s, t_brake, t_brake + 1.0)
    _within_limits(before + samples)  # from the motion into the stop: no step in velocity
    x1 = s.sample(t_brake + 1.0).position
    assert not s.busy(t_brake + 1.0)
    for i in range(2):
        bound = v0[i] ** 2 / (2 * A) + abs(v0[i]) * A / J + 1e-6  # the jerk-limited stop's distance, bounded
        assert abs(x1[i] - x0[i]) <= bound


def test_sampling_late_continues_the_plan_without_a_jump():
    s = _smoother()
    s.plan(0.0, (2.0, 0.0))
    a, b = s.sample(0.100), s.sample(0.107)  # a 7 ms late tick
    assert abs(b.position[0] - a.position[0]) <= V * 0.007 + 1e-12


@settings(max_examples=40, deadline=None, derandomize=True)
@given(
    st.lists(
        st.tuples(st.floats(-4, 4), st.floats(-4, 4), st.floats(-12, 12), st.floats(-12, 12), st.integers(1, 80)),
        min_size=1,
        max_size=20,
    )
)
def test_any_sequence_of_plans_keeps_the_setpoint_within_the_limits(plans):
    s = _smoother()
    t = 0.0
    samples = []
    for p1, p2, v1, v2, ticks in plans:
        vel = (max(-V, min(V, v1)), max(-V, min(V, v2)))
        tgt = (max(-3.0, min(3.0, p1)), max(-3.0, min(3.0, p2)))
        s.plan(t, tgt, vel)
        for _ in range(ticks):
            t += 1e-3
            samples.append((t, s.sample(t)))
    samples += _samples(s, t + 1e-3, t + 1.0)
    _within_limits(samples)


@pytest.mark.parametrize("target", [(3.0, 3.0), (-3.0, 3.0), (0.0, -3.0)])
def test_targets_on_the_limit_are_reached_exactly_and_never_passed(target):
    s = _smoother()
    assert s.plan(0.0, target).accepted
    samples = _samples(s, 0.0, 2.0)
    _within_limits(samples)
    np.testing.assert_allclose(s.sample(2.0).position, target, atol=1e-12)


@settings(max_examples=80, deadline=None, derandomize=True)
@given(
    at=st.tuples(st.floats(-2.9, 2.9), st.floats(-2.9, 2.9)),
    d=st.tuples(st.floats(-1e-6, 1e-6), st.floats(-1e-6, 1e-6)),
    v=st.tuples(st.floats(-1e-3, 1e-3), st.floats(-1e-3, 1e-3)),
)
@example(at=(0.4, 0.2), d=(5e-8, 4e-8), v=(-0.0003, -0.0002))  # a tip-feedback hold met it
def test_a_stream_sample_a_hair_away_with_a_tiny_velocity_is_planned_not_refused(at, d, v):
    """Holding still, a stream's goal can move by a rounding and its velocity estimate be a hair off zero; no
    profile may reach that velocity in that distance, and the plan then arrives at rest instead of being refused."""
    s = _smoother()
    s.hold(at)
    r = s.plan(1.0, (at[0] + d[0], at[1] + d[1]), v)
    assert r.accepted, r.reason
    _within_limits(_samples(s, 1.0, 1.2))


def _stop_distance(v: float) -> float:
    """The time-optimal stop of a jerk-limited axis from speed v at zero acceleration: v*sqrt(v/j) while the
    acceleration limit is not reached (v <= a^2/j), v/2*(v/a + a/j) beyond."""
    return v * (v / J) ** 0.5 if v <= A * A / J else v / 2 * (v / A + A / J)


@pytest.mark.parametrize("axis, sign", [(0, 1.0), (1, -1.0), (0, -1.0), (1, 1.0)])
def test_a_plan_whose_stop_passes_a_limit_names_the_axis_and_how_far_the_stop_would_reach(axis, sign):
    s = _smoother()
    target = [0.0, 0.0]
    target[axis] = sign * 2.99
    velocity = [0.0, 0.0]
    velocity[axis] = sign * 5.0
    result = s.plan(0.0, tuple(target), tuple(velocity))
    reach = sign * (2.99 + _stop_distance(5.0))
    assert not result.accepted
    assert result.reason == f"axis {axis + 1} would reach {reach:.4f} mm, beyond the joint limit 3.0 mm"
    assert s.refused == 1 and not s.busy(0.0) and s.sample(0.5).position == (0.0, 0.0)


def test_a_target_beyond_a_limit_is_refused_naming_it_and_each_refusal_is_counted():
    s = _smoother()
    assert s.plan(0.0, (0.0, -3.5)).reason == "target[1] = -3.5 mm is beyond the joint limit 3.0 mm"
    assert s.plan(0.0, (3.25, 0.0)).reason == "target[0] = 3.25 mm is beyond the joint limit 3.0 mm"
    assert s.refused == 2
    assert s.plan(0.0, (3.0, -3.0)).accepted and s.refused == 2


def test_the_target_is_the_accepted_plan_s_and_a_brake_s_is_where_it_stops():
    s = _smoother()
    assert s.plan(0.0, (1.0, -2.0)).accepted
    assert s.target == (1.0, -2.0) and all(type(x) is float for x in s.target)
    assert not s.plan(0.1, (0.0, 4.0)).accepted
    assert s.target == (1.0, -2.0)  # a refused plan changes nothing
    assert s.brake(0.1).accepted
    end = s.sample(1.0).position
    assert s.target == pytest.approx(end, abs=1e-12)
    assert not s.busy(1.0) and s.sample(1.0).velocity == (0.0, 0.0)


def test_a_brake_while_holding_is_accepted_and_nothing_moves():
    s = _smoother()
    s.hold((0.5, -0.25))
    assert s.brake(1.0).accepted and s.refused == 0
    assert s.sample(1.0) == s.sample(2.0)
    assert s.sample(2.0).position == (0.5, -0.25) and not s.busy(1.0)
    assert s.target == (0.5, -0.25)


def test_a_stream_plan_arrives_at_its_target_with_its_velocity_and_then_stops_within_the_limits():
    s = _smoother()
    assert s.plan(0.0, (1.0, -0.5), (2.0, -1.0)).accepted
    samples = _samples(s, 0.0, 1.0)
    _within_limits(samples)
    # it passes the target moving (the stream's velocity), and the tail brakes from it to rest beyond
    end = samples[-1][1]
    assert end.velocity == pytest.approx((0.0, 0.0), abs=1e-9) and not s.busy(1.0)
    assert 1.0 < end.position[0] <= 1.0 + _stop_distance(2.0) + 1e-9  # the axis of the longest stop: optimal
    t_stop = 2 * (2.0 / J) ** 0.5  # its duration (the acceleration limit not reached); the other axis keeps it
    assert -0.5 - 1.0 * t_stop - 1e-9 <= end.position[1] < -0.5  # slowing all along: less than |v| * t_stop


@pytest.mark.parametrize("v", [(1.0, 1.0), (1.0, -1.0), (0.5, 0.0)])
def test_a_plan_arriving_moving_brakes_after_its_target_without_a_step_in_velocity(v):
    s = _smoother()
    assert s.plan(0.0, (0.5, -0.5), v).accepted
    _within_limits(_samples(s, 0.0, 0.5))


def test_a_new_smoother_holds_zero_until_told_otherwise():
    """Before any hold or plan: at rest at (0, 0), not busy, its target there too."""
    s = JointSmoother(MOTION, LIMITS)
    assert s.sample(5.0) == s.sample(0.0)
    assert s.sample(5.0).position == (0.0, 0.0) and s.sample(5.0).velocity == (0.0, 0.0)
    assert s.target == (0.0, 0.0) and not s.busy(0.0) and not s.busy(5.0)


def test_a_plan_arriving_moving_is_busy_until_its_stop_ends():
    s = _smoother()
    assert s.plan(0.0, (0.5, -0.5), (2.0, -1.0)).accepted
    for t, sp in _samples(s, 0.0, 0.5):
        if max(abs(v) for v in sp.velocity) > 1e-9:
            assert s.busy(t), (t, sp)
    assert not s.busy(0.5)
