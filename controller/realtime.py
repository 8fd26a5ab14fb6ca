"""Real-time operation of the control loop: SCHED_FIFO for its thread, locked memory, CPU affinity.

`enter_realtime(settings)` is called by the loop thread itself before its first tick. It asks
the kernel for what `settings` name and returns a `RealtimeStatus` saying what was granted;
whatever is refused is named with its fix (the rtprio or memlock limit, CAP_SYS_NICE or
CAP_IPC_LOCK, or the systemd unit in ``config/wristctl.service``). The controller then runs in
normal mode, says so on its log and in `stats`, and never falls back in silence.

The loop thread is raised to `priority`. The controller's other Python threads (the publishers,
the queryable) hold the interpreter's lock while they encode a message; left at the normal
policy, any busy process could preempt them while they hold it and so stall the loop behind
them (a priority inversion through the GIL). They are therefore raised too, by
`enter_helper_realtime` (the publishers) and `raise_python_threads` (every other Python thread
running when the service starts: the main thread, the log writer, a backend's bus reader; put back
when it stops), but `HELPER_OFFSET` below the loop, and the interpreter's switch
interval is shortened to `SWITCH_INTERVAL_S`, so the loop gets the lock back within a fraction of
a period. zenoh's own threads never take the lock, but they carry the commands in: a busy process
preempting them would delay a healthy stream past the command watchdog. The session is therefore
opened from a thread raised `ZENOH_OFFSET` below the loop, and zenoh's threads (its runtime, then
each link's) inherit that policy. The loop sleeps to each deadline (it never
spins), and `MIN_SLEEP_FRACTION` of every period is left to the rest of the machine even when
a tick overruns, so a real-time loop cannot starve a one-core machine.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import sys
import threading
from collections.abc import Iterable
from dataclasses import dataclass, field

log = logging.getLogger(__name__)

#: Share of each period the loop sleeps at least, whatever its ticks cost (the busy fraction is
#: at most 1 - this; Linux's own RT throttling, sched_rt_runtime_us, bounds it at 95 % as well).
MIN_SLEEP_FRACTION = 0.1

#: How far below the loop the controller's other Python threads run under SCHED_FIFO.
HELPER_OFFSET = 10
#: How far below the loop zenoh's threads run under SCHED_FIFO (they carry the commands in).
ZENOH_OFFSET = 20
#: The interpreter's switch interval in real-time mode (s; Python's default is 5 ms, five periods).
SWITCH_INTERVAL_S = 2e-4

_MCL_CURRENT, _MCL_FUTURE = 1, 2
_RESET_ON_FORK = getattr(os, "SCHED_RESET_ON_FORK", 0x40000000)


@dataclass(frozen=True)
class RealtimeSettings:
    """What to ask for: SCHED_FIFO at `priority` (1-99), memory locked, the loop pinned to `cpus` (empty: any)."""

    enabled: bool = False
    priority: int = 80
    lock_memory: bool = True
    cpus: tuple[int, ...] = ()


@dataclass
class RealtimeStatus:
    """What the kernel granted; `problems` names each refusal with its fix."""

    requested: bool
    fifo: bool = False
    priority: int = 0
    memory_locked: bool = False
    cpus: tuple[int, ...] = ()
    problems: list[str] = field(default_factory=list)

    @property
    def mode(self) -> str:
        """ "realtime" when everything asked for was granted, "normal" otherwise."""
        return "realtime" if self.requested and not self.problems else "normal"

    def describe(self) -> str:
        if not self.requested:
            return "normal mode (real-time scheduling not requested)"
        parts = [
            f"SCHED_FIFO {self.priority}" if self.fifo else "SCHED_OTHER",
            "memory locked" if self.memory_locked else "memory not locked",
            f"CPUs {list(self.cpus)}" if self.cpus else "any CPU",
        ]
        text = ", ".join(parts)
        if self.problems:
            return f"NORMAL MODE ({text}): " + "; ".join(self.problems)
        return f"real-time mode: {text}"

    def as_stats(self) -> dict[str, object]:
        """The fields `stats` carries about it."""
        return {
            "mode": self.mode,
            "sched_fifo": self.fifo,
            "rt_priority": self.priority,
            "memory_locked": self.memory_locked,
            "cpus": list(self.cpus),
        }


_FIX_RTPRIO = (
    "grant CAP_SYS_NICE or raise the rtprio limit (`ulimit -r 99`, limits.conf `@wristctl - rtprio 99`, "
    "or LimitRTPRIO=99 in config/wristctl.service)"
)
_FIX_MEMLOCK = (
    "grant CAP_IPC_LOCK or raise the memlock limit (`ulimit -l unlimited`, limits.conf "
    "`@wristctl - memlock unlimited`, or LimitMEMLOCK=infinity in config/wristctl.service)"
)


def _mlockall() -> int:
    """mlockall(MCL_CURRENT | MCL_FUTURE); 0 or the errno."""
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
        return 0
    return ctypes.get_errno()


def enter_realtime(settings: RealtimeSettings) -> RealtimeStatus:
    """Apply `settings` to the calling thread (and lock the process's memory); never raises."""
    status = RealtimeStatus(requested=settings.enabled)
    if not settings.enabled:
        return status
    if settings.cpus:
        try:
            os.sched_setaffinity(0, set(settings.cpus))  # 0: the calling thread on Linux
            status.cpus = tuple(sorted(os.sched_getaffinity(0)))
        except (OSError, ValueError) as e:
            status.problems.append(
                f"pinning to CPUs {list(settings.cpus)} refused ({e}): name CPUs this machine "
                f"has, of {sorted(os.sched_getaffinity(0))}"
            )
    if settings.lock_memory:
        err = _mlockall()
        if err == 0:
            status.memory_locked = True
        else:
            status.problems.append(f"mlockall refused ({os.strerror(err)}): {_FIX_MEMLOCK}")
    try:
        lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
        prio = max(lo, min(hi, settings.priority))
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))  # 0: the calling thread on Linux
        status.fifo = os.sched_getscheduler(0) == os.SCHED_FIFO
        status.priority = os.sched_getparam(0).sched_priority
    except PermissionError as e:
        status.problems.append(f"SCHED_FIFO refused ({e.strerror}): {_FIX_RTPRIO}")
    except (OSError, AttributeError) as e:
        status.problems.append(f"SCHED_FIFO unavailable ({e})")
    if status.fifo:
        sys.setswitchinterval(SWITCH_INTERVAL_S)
    (log.info if status.mode == "realtime" else log.warning)("control loop: %s", status.describe())
    return status


@dataclass
class RaisedThreads:
    """What `raise_python_threads` changed (to undo with `restore`) and the threads it could not raise."""

    saved: list[tuple[int, int, int]] = field(default_factory=list)  # (thread id, policy, priority) before
    refused: list[str] = field(default_factory=list)

    def restore(self) -> None:
        """Put the raised threads that still run back to their policy."""
        for tid, policy, priority in self.saved:
            try:
                os.sched_setscheduler(tid, policy, os.sched_param(priority))
            except OSError:
                continue  # the thread has ended
        self.saved.clear()


def raise_python_threads(settings: RealtimeSettings, exclude: Iterable[threading.Thread]) -> RaisedThreads:
    """Raise every other running Python thread of this process (the caller's too) to SCHED_FIFO,
    HELPER_OFFSET below the loop: the main thread, the log writer, a backend's bus reader. Any of them
    left at the normal policy could be preempted by a busy process while it holds the interpreter's
    lock, and the loop would wait behind it."""
    out = RaisedThreads()
    if not settings.enabled:
        return out
    skip = {t.native_id for t in exclude}
    lo = os.sched_get_priority_min(os.SCHED_FIFO)
    param = os.sched_param(max(lo, settings.priority - HELPER_OFFSET))
    for t in threading.enumerate():
        tid = t.native_id
        try:
            if tid is None or tid in skip or os.sched_getscheduler(tid) & ~_RESET_ON_FORK == os.SCHED_FIFO:
                continue
            before = (tid, os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority)
            # reset on fork: what these threads start later (a child process, a thread) runs at the normal policy
            os.sched_setscheduler(tid, os.SCHED_FIFO | _RESET_ON_FORK, param)
            out.saved.append(before)
        except OSError:  # refused, or the thread ended meanwhile
            if t.is_alive():
                out.refused.append(t.name)
    return out


def enter_helper_realtime(settings: RealtimeSettings, offset: int = HELPER_OFFSET) -> bool:
    """Raise the calling helper thread to SCHED_FIFO, `offset` below the loop (see the module
    docstring), when real-time operation is asked for; True if granted. Never raises."""
    if not settings.enabled:
        return False
    try:
        lo = os.sched_get_priority_min(os.SCHED_FIFO)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(max(lo, settings.priority - offset)))
        return True
    except (OSError, AttributeError):
        return False  # the loop's own refusal already says why, with its fix
