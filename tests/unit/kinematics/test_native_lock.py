"""The twin's native equations release the interpreter's lock: a thread beside them (the loop) runs meanwhile."""

from __future__ import annotations

import sys
import threading
import time

import numpy as np
import pytest

from wristctl.kinematics.twin import Twin

SWITCH_S = 0.5  # a long switch interval: a lock held through the calls goes to the busy thread only after this


def _busy_thread_runs_beside(call, n: int) -> bool:
    """Up to n calls while another Python thread spins: whether it ran meanwhile. n calls take much less than
    the switch interval: held through them, the lock never goes to the busy thread; released in them, the
    busy thread takes it (the calls stop at the first time it did: on a loaded machine it may wait for a core
    through a few of them)."""
    stop = False
    count = 0

    def busy() -> None:
        nonlocal count
        while not stop:
            count += 1

    old = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_S)
    th = threading.Thread(target=busy, daemon=True)
    try:
        th.start()
        time.sleep(0.01)  # let the busy thread run first (it then holds the lock between our calls)
        c0 = count  # taken once the lock came back to this thread
        t0 = time.perf_counter()
        for _ in range(n):
            call()
            if count != c0:
                break
        ran = count != c0
        assert ran or time.perf_counter() - t0 < SWITCH_S, "the calls took longer than the switch interval"
    finally:
        stop = True
        th.join()
        sys.setswitchinterval(old)
    return ran


def test_the_twin_releases_the_lock_through_its_equations(cfg):
    """The twin's equations take up to 0.2 ms: released, a thread beside them (the loop) runs meanwhile."""
    twin = Twin(cfg.wrist)
    if not twin.fast:
        pytest.skip("no C compiler: the twin runs on the CasADi virtual machine")
    x = twin.solve([1.0, 0.5]).x
    q, w = np.array([1.0, 0.5]), np.zeros(6)
    assert _busy_thread_runs_beside(lambda: twin._native(x, q, w), 500), (
        "the busy thread never ran during 500 evaluations of the twin's equations"
    )


def test_a_call_that_holds_the_lock_keeps_the_busy_thread_out():
    """The check itself can fail: a pure-Python call of the same length never lets the busy thread in."""

    def spin() -> None:
        t = time.perf_counter() + 2e-4
        while time.perf_counter() < t:
            pass

    assert not _busy_thread_runs_beside(spin, 500)
