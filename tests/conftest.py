"""Shared fixtures: the embedded configuration, a copy of its folder to edit, and the models built from it;
and the priority of the test run.

Where the system permits it, the test run, and everything it starts (the controllers, clients, drive
emulators, bridges and browsers of the real-time tests, the sweep's workers), runs at nice
`TEST_NICE`: set on pytest's main thread before any other thread or process exists, and inherited by
each one started later; with the kernel's autogroups, the run's session gets that nice too (put back
when the run ends), so the run also outweighs busy programs of other sessions. Beside two busy
processes, each of the run's threads then gets its turn about 28 times as often as they do, and the
real-time tests measure the controller's logic and timing over real zenoh rather than what the other
programs leave them, as a lab runs the controller with `--realtime` on a PC that does other work.
Among its own threads the run shares the cores as the normal policy does, in fine slices (SCHED_RR
was tried: a thread waited a whole 100 ms slice behind two of the run's own busy ones, a process
starting up, and the drive watchdog tripped).
A test about the normal priority starts its processes with `normal_policy` (see test_faults.py).
`WRISTCTL_TEST_POLICY=normal` runs the suite at the normal priority; where the system refuses it, the
suite runs at the normal priority, and its header says which it got.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
from pathlib import Path

import pytest

from wristctl.config import DEFAULT_DIR, load_config

#: The web console's fixtures (console, controller, secured, browser), shared by tests/sim/test_console*.py.
pytest_plugins = ["tests.support.console"]

#: Nice of the test run, unless WRISTCTL_TEST_POLICY=normal (a weight of 29154 against the 1024 of nice 0)
TEST_NICE = -15
_AUTOGROUP = Path("/proc/self/autogroup")
_policy = "the normal priority"
_autogroup_before: str | None = None


def _autogroup_nice() -> str | None:
    try:
        return _AUTOGROUP.read_text().split("nice")[1].strip()  # "/autogroup-12 nice 0"
    except (OSError, IndexError):
        return None


#: What a run may require to be there (WRISTCTL_REQUIRED_FEATURES, a space- or comma-separated list of these
#: names; .ci/run sets it): a test skipped for want of a required feature fails the run instead, by its reason.
FEATURES = {
    "tmux": r"\btmux\b",
    "chromium": r"chromium|playwright",
    "compiler": r"C compiler",
    "sched_fifo": r"SCHED_FIFO",
    "priority": r"normal priority",
    "tmpfs": r"tmpfs",
}
_required: dict[str, re.Pattern[str]] = {}


def _required_features() -> dict[str, re.Pattern[str]]:
    names = [n for n in re.split(r"[\s,]+", os.environ.get("WRISTCTL_REQUIRED_FEATURES", "")) if n]
    unknown = [n for n in names if n not in FEATURES]
    if unknown:
        raise pytest.UsageError(
            f"WRISTCTL_REQUIRED_FEATURES names {', '.join(map(repr, unknown))}: not one of {', '.join(FEATURES)}"
        )
    return {n: re.compile(FEATURES[n], re.IGNORECASE) for n in names}


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> pytest.TestReport:
    rep: pytest.TestReport = yield
    if rep.skipped and _required and not hasattr(rep, "wasxfail"):
        reason = rep.longrepr[2] if isinstance(rep.longrepr, tuple) else str(rep.longrepr)
        missing = [n for n, pattern in _required.items() if pattern.search(reason)]
        if missing:
            rep.outcome = "failed"
            rep.longrepr = (
                f"skipped for want of {', '.join(missing)}, which this run requires "
                f"(WRISTCTL_REQUIRED_FEATURES={os.environ['WRISTCTL_REQUIRED_FEATURES']!r}): {reason}"
            )
    return rep


def pytest_configure(config: pytest.Config) -> None:
    global _policy, _autogroup_before, _required
    _required = _required_features()
    if os.environ.get("WRISTCTL_TEST_POLICY", "") == "normal":
        _policy = "the normal priority (WRISTCTL_TEST_POLICY=normal)"
        return
    try:
        os.setpriority(os.PRIO_PROCESS, 0, TEST_NICE)  # this thread: the main one, before any other
    except PermissionError as e:
        _policy = f"the normal priority (nice {TEST_NICE} refused: {e}); the real-time tests share the machine"
        return
    _policy = f"nice {TEST_NICE}, inherited by every thread and process the tests start"
    before = _autogroup_nice()
    if before is not None:
        try:
            _AUTOGROUP.write_text(str(TEST_NICE))
            _autogroup_before = before
            _policy += f"; this session's autogroup at nice {TEST_NICE} (was {before})"
        except OSError as e:
            _policy += f"; this session's autogroup left at nice {before} ({e})"


def pytest_unconfigure(config: pytest.Config) -> None:
    if _autogroup_before is not None:
        with contextlib.suppress(OSError):  # the session outlives the run: at worst it keeps the run's priority
            _AUTOGROUP.write_text(_autogroup_before)


def pytest_report_header(config: pytest.Config) -> list[str]:
    required = ", ".join(_required) or "none (WRISTCTL_REQUIRED_FEATURES is empty)"
    return [f"scheduling: {_policy}", f"required features (a skip for want of one fails): {required}"]


def normal_policy() -> None:
    """`preexec_fn` of a process that must run at the normal priority (a test about it, a busy process): nice 0,
    in a session of its own (its own autogroup, at nice 0), as a program started beside the run would be."""
    os.setsid()
    os.setpriority(os.PRIO_PROCESS, 0, 0)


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
