"""The test run's priority (tests/conftest.py): nice TEST_NICE where permitted, inherited by what it starts."""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import pytest

from tests.conftest import TEST_NICE, normal_policy

pytestmark = pytest.mark.skipif(
    os.environ.get("WRISTCTL_TEST_POLICY", "") == "normal" or os.getpriority(os.PRIO_PROCESS, 0) != TEST_NICE,
    reason="the test run is at the normal priority (asked for, or refused)",
)

CHILD = "import os; print(os.getpriority(os.PRIO_PROCESS, 0), os.getsid(0) == os.getpid())"


def test_threads_and_processes_started_by_a_test_inherit_the_run_priority():
    seen = []
    t = threading.Thread(target=lambda: seen.append(os.getpriority(os.PRIO_PROCESS, 0)))
    t.start()
    t.join()
    assert seen == [TEST_NICE]
    child = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, check=True)
    assert child.stdout.split() == [str(TEST_NICE), "False"]


def test_normal_policy_starts_a_process_at_nice_0_in_a_session_of_its_own():
    child = subprocess.run(
        [sys.executable, "-c", CHILD], capture_output=True, text=True, check=True, preexec_fn=normal_policy
    )
    assert child.stdout.split() == ["0", "True"]
