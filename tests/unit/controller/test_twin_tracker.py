"""The twin tracker solves on its own thread: the caller (the control loop) never waits on a solve."""

from __future__ import annotations

import logging
import threading
import time

import numpy as np
import pytest

from wristctl.controller.plant import TrackedPose, TwinTracker
from wristctl.kinematics import Pose
from wristctl.kinematics.twin import Twin, TwinSolveError


class SlowTwin:
    """Stands in for the twin: each solve waits until released (or raises when told to)."""

    fast = True
    dl_max = np.array([3.0, 3.0])

    def __init__(self) -> None:
        self.release = threading.Event()
        self.fail = False
        self.calls: list[tuple[float, float]] = []

    def solve(self, q, wext=None, time_budget_s=None):
        self.calls.append(tuple(q))
        self.release.wait(10.0)
        if self.fail:
            raise TwinSolveError(f"twin: no solution at q = {list(q)}", 1.0)
        pose = Pose(np.array([q[0], q[1], 10.0]), np.eye(3), 0.0, 0.0)
        return type("S", (), {"pose": pose})()


def test_measure_returns_at_once_while_a_solve_is_in_progress():
    twin = SlowTwin()
    tr = TwinTracker(twin, max_age_s=5.0)  # type: ignore[arg-type]
    try:
        t0 = time.perf_counter()
        assert tr.measure((1.0, 0.5)) is None  # nothing solved yet: no sample
        for k in range(20):  # the loop goes on at its rate; the solve of the first q is still blocked
            assert tr.measure((1.0 + 0.01 * k, 0.5)) is None
        assert time.perf_counter() - t0 < 0.5
        twin.release.set()
        assert tr.wait_idle(5.0)
        # the newest q handed over was solved; the ones in between were skipped, never queued
        assert 1 <= len(twin.calls) <= 2 and twin.calls[-1] == pytest.approx((1.19, 0.5))
        s = tr.measure((2.0, 0.5), token="tick")
        assert isinstance(s, TrackedPose) and s.q == pytest.approx((1.19, 0.5))
        n = len(twin.calls)
        assert tr.wait_idle(5.0)
        s2 = tr.measure((2.0, 0.5))
        assert s2.q == (2.0, 0.5) and s2.token == "tick" and s2.position[0] == 2.0
        assert len(twin.calls) == n + 1  # one solve per q handed over while the thread was free
    finally:
        twin.release.set()
        tr.close()


def test_old_samples_are_not_returned():
    twin = SlowTwin()
    twin.release.set()
    tr = TwinTracker(twin, max_age_s=0.05)  # type: ignore[arg-type]
    try:
        tr.measure((0.5, 0.0))
        assert tr.wait_idle(5.0)
        time.sleep(0.1)
        twin.release.clear()  # the next solve hangs: the only sample there is ages
        assert tr.measure((0.6, 0.0)) is None and tr.stale >= 1
    finally:
        twin.release.set()
        tr.close()


def test_failures_are_counted_and_the_warnings_rate_limited(caplog):
    twin = SlowTwin()
    twin.release.set()
    twin.fail = True
    tr = TwinTracker(twin, background=False)  # type: ignore[arg-type]
    with caplog.at_level(logging.WARNING, logger="wristctl.controller.plant"):
        for _ in range(200):
            assert tr.measure((3.5, -4.0)) is None
    assert tr.failures == 200 and twin.calls[0] == (3.0, -3.0)  # clipped into the joint limits
    assert len([r for r in caplog.records if "no solution" in r.getMessage()]) == 1


def test_the_real_twin_in_the_background_matches_a_direct_solve(cfg):
    tr = TwinTracker(Twin(cfg.wrist), max_age_s=10.0)
    try:
        tr.measure((2.0, -1.0))
        assert tr.wait_idle(10.0)
        s = tr.measure((2.0, -1.0))
        direct = Twin(cfg.wrist).solve([2.0, -1.0]).pose
        np.testing.assert_allclose(s.position, direct.position, atol=1e-9)
        assert tr.failures == 0 and tr.solves >= 1
    finally:
        tr.close()
    assert not tr._thread.is_alive()
