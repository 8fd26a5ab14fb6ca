"""The `stats` message over real zenoh: its figures measure what they name, and no figure, however
absurd what went into it, keeps the message from being published."""

from __future__ import annotations

import math
import time

import pytest

from tests.sim.conftest import Recorder, Stream
from wristctl.controller import protocol as P

pytestmark = pytest.mark.slow


def _finite(m: dict) -> bool:
    return all(math.isfinite(v) for v in m.values() if isinstance(v, float))


def test_ik_time_is_measured_while_a_servo_cp_stream_is_applied(inproc, client_of):
    service, endpoint = inproc
    rec = Recorder()
    c = client_of(endpoint, on_message=rec)
    c.enable()
    c.home()
    t0 = time.monotonic()
    Stream(c, 500.0).run(3.0, lambda t: (0.5, 2 * math.pi * 0.5 * t))
    c.wait_for(P.STATS, timeout=5.0, after=time.monotonic())
    # the windows in which servo_cp commands were applied (each applied one adds a latency sample)
    applied = [m for _, m in rec.of(P.STATS, t0) if m["command_latency_p50_us"] != 0.0]
    assert applied, f"no stats window with an applied command; state {c.latest(P.OPERATING_STATE).value}"
    assert all(0 < m["ik_p50_us"] < 10_000 for m in applied), [m["ik_p50_us"] for m in applied]


def test_a_servo_cp_stamped_1e303_does_not_drop_stats(inproc, client_of):
    service, endpoint = inproc
    c = client_of(endpoint)
    c.enable()
    c.home()
    t0 = time.time()
    Stream(c, 200.0).run(0.1, lambda t: (0.3, 0.0))
    deadline = time.monotonic() + 2.5
    while time.monotonic() < deadline:  # a stream whose stamps are absurd: every stats window holds them
        c.servo_cp(theta=0.3, phi=0.0, stamp=1e303)
        time.sleep(0.005)  # pacing, not synchronisation
    m = c.wait_for(P.STATS, lambda m: m["stamp"] > t0 + 2.0, timeout=5.0).value
    assert _finite(m), m
    assert m["command_latency_p99_us"] < 1e6  # the absurd samples are left out of the figure


def test_non_finite_samples_never_drop_the_stats_message(inproc, client_of):
    service, endpoint = inproc
    c = client_of(endpoint)
    period = 1.0 / service.c.stats_rate_hz
    prev = c.wait_for(P.STATS, timeout=5.0).value
    for _ in range(3):  # whatever the core measured, however it came about
        times = service.core.times
        for x in (math.inf, -math.inf, math.nan, 1e308, -1e303):
            times.latency.append(x)
            times.ik.append(x)
        deadline = time.monotonic() + 5.0
        while any(not math.isfinite(x) for x in list(times.latency)):  # until a stats window has taken them
            assert time.monotonic() < deadline
            time.sleep(0.01)  # polling the loop's progress, with a deadline
        taken = time.time()
        m = c.wait_for(P.STATS, lambda m, after=prev["stamp"]: m["stamp"] > after, timeout=5.0).value
        assert _finite(m), m
        # the message of the window that held those samples, not the next window's: it was not dropped
        assert m["stamp"] <= taken + 0.5 * period, (m["stamp"], taken)
        prev = m
