"""`wristctl run --realtime`: the loop thread runs under SCHED_FIFO where the system permits it, and where it
does not (a process without CAP_SYS_NICE and CAP_IPC_LOCK, as an unprivileged user is), the controller runs
in normal mode, says so with the fix, and `stats` says which mode runs."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.sim.conftest import WRISTCTL, free_port
from wristctl.controller import protocol as P
from wristctl.controller.client import WristClient
from wristctl.controller.launcher import terminate

SETPRIV = shutil.which("setpriv")
# what an unprivileged account has: no capability to raise its priority or lock its memory, no rtprio limit
UNPRIVILEGED = [SETPRIV or "setpriv", "--inh-caps=-sys_nice,-ipc_lock", "--bounding-set=-sys_nice,-ipc_lock", "--"]


def _fifo_threads(pid: int) -> list[int]:
    """Priorities of the threads of `pid` that run under SCHED_FIFO."""
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            if os.sched_getscheduler(int(task.name)) == os.SCHED_FIFO:
                out.append(os.sched_getparam(int(task.name)).sched_priority)
        except (ProcessLookupError, PermissionError):
            continue
    return out


#: The names zenoh gives its threads: its runtime's, and each link's receiver and transmitter.
ZENOH_THREAD = re.compile(r"(app|net|acc|rx|tx)-\d+")


def _zenoh_threads(pid: int) -> dict[str, tuple[int, int]]:
    """Name -> (policy, priority) of every zenoh thread of `pid`."""
    out = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            name = (task / "comm").read_text().strip()
            if ZENOH_THREAD.fullmatch(name):
                tid = int(task.name)
                out[f"{name}/{tid}"] = (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority)
        except (ProcessLookupError, FileNotFoundError, PermissionError):
            continue
    return out


def _run(tmp_path: Path, prefix: list[str]) -> tuple[subprocess.Popen, str, Path]:
    ep = f"tcp/127.0.0.1:{free_port()}"
    log = tmp_path / "run.log"
    with open(log, "wb") as f:
        proc = subprocess.Popen(prefix + [WRISTCTL, "run", "--realtime", "--listen", ep], stdout=f, stderr=f)
    return proc, ep, log


def _stop(proc: subprocess.Popen) -> int:
    return terminate(proc)


def _can_raise_priority() -> bool:
    try:
        p = os.sched_getparam(0)
        pol = os.sched_getscheduler(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        os.sched_setscheduler(0, pol, p)
        return True
    except PermissionError:
        return False


@pytest.mark.skipif(not _can_raise_priority(), reason="this account may not use SCHED_FIFO")
def test_realtime_is_applied_when_permitted(tmp_path):
    proc, ep, log = _run(tmp_path, [])
    try:
        with WristClient(connect=[ep]) as c:
            c.wait_connected(30.0)
            st = c.wait_for(P.STATS, lambda m: "mode" in m, timeout=10.0).value
            assert st["mode"] == "realtime" and st["sched_fifo"] and st["rt_priority"] == 80 and st["memory_locked"]
            prios = _fifo_threads(proc.pid)
            assert 80 in prios, prios  # the loop
            assert all(p <= 80 for p in prios), prios  # everything else below it
            # zenoh's threads, those of the client's link too, carry the commands in: FIFO, 20 below the loop
            zt = _zenoh_threads(proc.pid)
            assert any(n.startswith("rx-") for n in zt), zt
            assert all(v == (os.SCHED_FIFO, 60) for v in zt.values()), zt
            # the program's other Python threads, the main thread among them, 10 below the loop: none of them
            # may be preempted by a busy process while it holds the interpreter's lock
            assert os.sched_getscheduler(proc.pid) & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO
            assert os.sched_getparam(proc.pid).sched_priority == 70
            c.enable()
            c.home()
    finally:
        assert _stop(proc) == 0
    text = log.read_text()
    assert "control loop: real-time mode: SCHED_FIFO 80, memory locked" in text, text


@pytest.mark.skipif(SETPRIV is None, reason="setpriv (util-linux) is needed to drop the capabilities")
def test_realtime_refused_runs_in_normal_mode_and_names_the_fix(tmp_path):
    proc, ep, log = _run(tmp_path, UNPRIVILEGED)
    try:
        with WristClient(connect=[ep]) as c:
            c.wait_connected(30.0)
            st = c.wait_for(P.STATS, lambda m: "mode" in m, timeout=10.0).value
            assert st["mode"] == "normal" and not st["sched_fifo"] and not st["memory_locked"]
            assert _fifo_threads(proc.pid) == []
            c.enable()  # the controller works in normal mode
            c.home()
            deadline = time.monotonic() + 5.0
            while "NORMAL MODE" not in log.read_text() and time.monotonic() < deadline:
                time.sleep(0.05)  # polling the log file, with a deadline
    finally:
        assert _stop(proc) == 0
    text = log.read_text()
    assert "WARNING" in text and "control loop: NORMAL MODE" in text, text
    assert "SCHED_FIFO refused" in text and "CAP_SYS_NICE" in text and "LimitRTPRIO" in text, text
    assert "mlockall refused" in text and "LimitMEMLOCK" in text, text


@pytest.mark.skipif(not _can_raise_priority(), reason="this account may not use SCHED_FIFO")
def test_the_program_threads_raised_with_the_loop_are_put_back_at_stop():
    """An embedding program's threads (here this test's) are raised 10 below the loop while the service runs
    in real-time mode, and their policy is restored when it stops."""
    import threading

    from wristctl.controller.realtime import RealtimeSettings, raise_python_threads

    done = threading.Event()
    th = threading.Thread(target=done.wait, name="a program's thread", daemon=True)
    th.start()
    before = os.sched_getscheduler(th.native_id)
    raised = raise_python_threads(RealtimeSettings(enabled=True, priority=80), exclude=[])
    try:
        # raised, and reset on fork: what they start (here a process) runs at the normal policy
        assert os.sched_getscheduler(th.native_id) == os.SCHED_FIFO | os.SCHED_RESET_ON_FORK
        assert os.sched_getparam(th.native_id).sched_priority == 70
        assert os.sched_getscheduler(0) == os.SCHED_FIFO | os.SCHED_RESET_ON_FORK  # the caller's thread too
        child = subprocess.run(
            [sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"], capture_output=True, text=True
        )
        assert int(child.stdout) == os.SCHED_OTHER, child
    finally:
        raised.restore()  # never leave this test run at a real-time priority
        after = os.sched_getscheduler(th.native_id)
        done.set()
        th.join()
    assert after == before == os.sched_getscheduler(0)


def test_without_realtime_zenohs_threads_run_nicer_than_the_loop_and_the_main_thread_is_left_as_it_was(tmp_path):
    """`wristctl run` (normal mode): zenoh's threads, those of a client's link too, HELPER_NICE nicer than the
    process started; the main thread, which opened the session, keeps its priority."""
    from wristctl.controller.service import HELPER_NICE

    ep = f"tcp/127.0.0.1:{free_port()}"
    log = tmp_path / "run.log"
    with open(log, "wb") as f:
        proc = subprocess.Popen([WRISTCTL, "run", "--listen", ep], stdout=f, stderr=f)
    started = os.getpriority(os.PRIO_PROCESS, 0)  # the child's, inherited from this thread
    try:
        with WristClient(connect=[ep]) as c:
            c.wait_connected(30.0)
            zt = {n: os.getpriority(os.PRIO_PROCESS, int(n.split("/")[1])) for n in _zenoh_threads(proc.pid)}
            assert any(n.startswith("rx-") for n in zt), zt
            assert set(zt.values()) == {started + HELPER_NICE}, zt
            assert os.getpriority(os.PRIO_PROCESS, proc.pid) == started
    finally:
        assert _stop(proc) == 0
