"""The velocity of a servo stream (controller/stream.py): the slope of its newest samples over the window,
clipped per axis, restarted at zero after a gap or by samples too close; the expected slopes are those of
the straight lines the tests send."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wristctl.controller.stream import VELOCITY_WINDOW_S, StreamVelocity

VMAX = (5.0, 8.0)
TIMEOUT = 0.05


def _line(v: tuple[float, float], t: float, q0: tuple[float, float] = (0.0, 0.0)) -> tuple[float, float]:
    return (q0[0] + v[0] * t, q0[1] + v[1] * t)


def test_the_first_sample_of_a_stream_has_no_velocity():
    s = StreamVelocity(VMAX, TIMEOUT)
    assert s.update(1.0, (2.0, -1.0)) == (0.0, 0.0)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    v0=st.floats(-4.0, 4.0),
    v1=st.floats(-7.0, 7.0),
    rate=st.sampled_from([200.0, 250.0, 500.0, 1000.0]),
    n=st.integers(2, 40),
)
def test_a_straight_stream_s_velocity_is_its_slope(v0, v1, rate, n):
    s = StreamVelocity(VMAX, TIMEOUT)
    out = [s.update(k / rate, _line((v0, v1), k / rate)) for k in range(n)]
    assert out[0] == (0.0, 0.0)
    for v in out[1:]:
        assert v == pytest.approx((v0, v1), abs=1e-6)


def test_the_slope_is_of_the_window_only_once_the_stream_turns():
    """1 kHz samples of a line of slope 1, then of slope -2: once a whole window has passed since the turn,
    the estimate is the new slope alone; within the window, a mix of both."""
    s = StreamVelocity(VMAX, TIMEOUT)
    dt = 0.001
    k_turn = 50
    q = (0.0, 0.0)
    out = []
    for k in range(120):
        if k:
            slope = 1.0 if k <= k_turn else -2.0
            q = (q[0] + slope * dt, q[1] + slope * dt)
        out.append(s.update(k * dt, q))
    w = round(VELOCITY_WINDOW_S / dt)
    assert out[k_turn][0] == pytest.approx(1.0, abs=1e-9)
    assert -2.0 < out[k_turn + w // 2][0] < 1.0
    for v in out[k_turn + w + 1 :]:
        assert v == pytest.approx((-2.0, -2.0), abs=1e-9)


def test_each_axis_is_clipped_to_its_own_limit():
    s = StreamVelocity(VMAX, TIMEOUT)
    s.update(0.0, (0.0, 0.0))
    assert s.update(0.002, (1.0, -1.0)) == (VMAX[0], -VMAX[1])  # 500 mm/s asked on each axis
    s.clear()
    s.update(0.0, (0.0, 0.0))
    assert s.update(0.002, (-1.0, 1.0)) == (-VMAX[0], VMAX[1])  # and the other way
    s.clear()
    s.update(0.0, (0.0, 0.0))
    assert s.update(0.002, (-0.009, 0.014)) == pytest.approx((-4.5, 7.0), abs=1e-9)  # within both: not clipped


def test_a_gap_longer_than_the_timeout_restarts_the_stream_at_rest():
    s = StreamVelocity(VMAX, TIMEOUT)
    s.update(0.0, (0.0, 0.0))
    assert s.update(0.004, (0.004, 0.0)) == pytest.approx((1.0, 0.0))
    assert s.update(0.004 + TIMEOUT + 0.001, (1.0, 1.0)) == (0.0, 0.0)  # a gap: a new stream
    t = 0.004 + TIMEOUT + 0.001
    assert s.update(t + 0.002, (1.0 + 0.004, 1.0 - 0.002)) == pytest.approx((2.0, -1.0))  # from the restart only


def test_two_samples_a_timeout_apart_still_belong_to_one_stream():
    s = StreamVelocity(VMAX, 0.0625)  # a timeout exact in binary: the span equals it exactly
    s.update(0.0, (0.0, 0.0))
    assert s.update(0.0625, (0.125, 0.0)) == (2.0, 0.0)


def test_samples_closer_than_a_tenth_of_a_millisecond_restart_the_stream():
    s = StreamVelocity(VMAX, TIMEOUT)
    s.update(1.0, (0.0, 0.0))
    assert s.update(1.0 + 5e-5, (0.001, 0.0)) == (0.0, 0.0)  # 20 mm/s from 50 us: not a slope to trust
    assert s.update(1.0 + 5e-5 + 0.002, (0.003, 0.0)) == pytest.approx((1.0, 0.0))


def test_clear_forgets_the_stream():
    s = StreamVelocity(VMAX, TIMEOUT)
    s.update(0.0, (0.0, 0.0))
    s.update(0.002, (0.002, 0.0))
    s.clear()
    assert s.update(0.004, (1.0, 1.0)) == (0.0, 0.0)


def test_the_window_holds_exactly_its_span_of_samples():
    """Samples 1/1024 s apart and a window of 10/1024 s (exact in binary): the slope spans the window's ten
    intervals, no more, no fewer. A line of slope 1 turning to slope -2 at sample 50: the estimate is -2
    alone from the tenth sample after the turn on, and still a mix at the ninth."""
    dt, w = 1 / 1024, 10
    s = StreamVelocity(VMAX, TIMEOUT, window=w * dt)
    q, out = 0.0, []
    for k in range(100):
        if k:
            q += (1.0 if k <= 50 else -2.0) * dt
        out.append(s.update(k * dt, (q, q)))
    assert out[50 + w][0] == -2.0
    assert out[50 + w - 1][0] == pytest.approx((1.0 * 1 + -2.0 * 9) / 10)


def test_samples_further_apart_than_the_window_give_the_slope_of_the_last_two():
    """A stream at 50 Hz (20 ms apart, beyond the 10 ms window): the slope is that of the newest interval."""
    s = StreamVelocity(VMAX, TIMEOUT)
    s.update(0.0, (0.0, 0.0))
    s.update(0.02, (0.02, 0.0))  # 1 mm/s
    assert s.update(0.04, (0.02 + 0.06, 0.0)) == pytest.approx((3.0, 0.0))  # then 3 mm/s: 3, not the mean 2
