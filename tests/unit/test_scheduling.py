"""The test run's scheduling policy (tests/conftest.py): SCHED_RR 1 where permitted, inherited by what it starts."""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import pytest

from tests.conftest import TEST_RR_PRIORITY, normal_policy

pytestmark = pytest.mark.skipif(
    os.environ.get("WRISTCTL_TEST_POLICY", "") == "normal" or os.sched_getscheduler(0) != os.SCHED_RR,
    reason="the test run is at the normal policy (asked for, or SCHED_RR refused)",
)

CHILD = "import os; print(os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)"


def test_threads_and_processes_started_by_a_test_inherit_the_run_policy():
    seen = []
    t = threading.Thread(target=lambda: seen.append((os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)))
    t.start()
    t.join()
    assert seen == [(os.SCHED_RR, TEST_RR_PRIORITY)]
    child = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, check=True)
    assert child.stdout.split() == [str(os.SCHED_RR), str(TEST_RR_PRIORITY)]


def test_normal_policy_starts_a_process_at_the_normal_policy():
    child = subprocess.run(
        [sys.executable, "-c", CHILD], capture_output=True, text=True, check=True, preexec_fn=normal_policy
    )
    assert child.stdout.split() == [str(os.SCHED_OTHER), "0"]
