"""The twin's native equations release the interpreter's lock: a thread beside them (the loop) runs meanwhile."""

from __future__ import annotations

import sys
import threading
import time

import numpy as np
import pytest

from wristctl.kinematics.twin import Twin

SWITCH_S = 0.05  # a long switch interval: each hand-over of the lock to the busy thread costs up to this


def _calls_beside_a_busy_thread(call, n: int) -> tuple[float, int]:
    """Time n calls while another Python thread spins; and how far the busy thread got meanwhile (held
    through the calls, the lock goes to it only at the switch interval, longer than the n calls take)."""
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
        c0 = count
        t0 = time.perf_counter()
        for _ in range(n):
            call()
        elapsed = time.perf_counter() - t0
        ran = count - c0
    finally:
        stop = True
        th.join()
        sys.setswitchinterval(old)
    return elapsed, ran


def test_the_twin_releases_the_lock_through_its_equations(cfg):
    """The twin's equations take up to 0.2 ms: released, a thread beside them (the loop) runs meanwhile."""
    twin = Twin(cfg.wrist)
    if not twin.fast:
        pytest.skip("no C compiler: the twin runs on the CasADi virtual machine")
    x = twin.solve([1.0, 0.5]).x
    q, w = np.array([1.0, 0.5]), np.zeros(6)
    _, ran = _calls_beside_a_busy_thread(lambda: twin._native(x, q, w), 20)
    assert ran > 0, "the busy thread never ran during 20 evaluations of the twin's equations"
