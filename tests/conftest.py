"""Shared fixtures: the embedded configuration, a copy of its folder to edit, and the models built from it;
and the scheduling policy of the test run.

Where the system permits it, the test run, and everything it starts (the controllers, clients, drive
emulators, bridges and browsers of the real-time tests, the sweep's workers), runs under SCHED_RR at
priority 1, the lowest real-time priority: set on pytest's main thread before any other thread or
process exists, and inherited by each one started later. The real-time tests then measure the
controller's logic and timing over real zenoh, not how much of the machine other programs leave
them, as a lab runs the controller with `--realtime` on a PC that does other work. SCHED_RR shares
the cores among the run's own busy threads in slices, and the kernel's real-time throttling
(`sched_rt_runtime_us`) leaves at least 5 % of each second to everything else. A test about the
normal policy starts its processes with `normal_policy` (see test_faults.py).
`WRISTCTL_TEST_POLICY=normal` runs the suite at the normal policy; where the system refuses SCHED_RR,
the suite runs at the normal policy and says so in its header.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from wristctl.config import DEFAULT_DIR, load_config

#: SCHED_RR priority of the test run (the lowest real-time one), unless WRISTCTL_TEST_POLICY=normal
TEST_RR_PRIORITY = 1
_policy = "the normal policy"


def pytest_configure(config: pytest.Config) -> None:
    global _policy
    if os.environ.get("WRISTCTL_TEST_POLICY", "") == "normal":
        _policy = "the normal policy (WRISTCTL_TEST_POLICY=normal)"
        return
    try:
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(TEST_RR_PRIORITY))
        _policy = f"SCHED_RR {TEST_RR_PRIORITY}, inherited by every thread and process the tests start"
    except (PermissionError, AttributeError) as e:
        _policy = f"the normal policy (SCHED_RR refused: {e}); the real-time tests share the machine with its load"


def pytest_report_header(config: pytest.Config) -> str:
    return f"scheduling: {_policy}"


def normal_policy() -> None:
    """`preexec_fn` of a process that must run at the normal policy (a test about it, a busy process)."""
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def copy_config(to: Path) -> Path:
    """A copy of every data file of the embedded configuration folder (TOML, JSON5, EDS, coefficients) in `to`."""
    for f in DEFAULT_DIR.iterdir():
        if f.is_file() and f.suffix not in (".py", ".pyc"):
            shutil.copy(f, to / f.name)
    return to


@pytest.fixture()
def cfgdir(tmp_path: Path) -> Path:
    """An editable copy of the embedded configuration folder."""
    return copy_config(tmp_path)


from wristctl.kinematics import load_model


@pytest.fixture(scope="session")
def cfg():
    return load_config()


@pytest.fixture(scope="session")
def inconstant(cfg):
    return load_model(cfg.wrist, "inconstant")


@pytest.fixture(scope="session")
def constant(cfg):
    return load_model(cfg.wrist, "constant")


@pytest.fixture(scope="session")
def inconstant_plain(cfg):
    return load_model(cfg.wrist, "inconstant", fast=False)
