"""Stopping a program on SIGINT and SIGTERM without taking a lock in the signal handler.

Python runs a signal handler on the main thread between two of its bytecodes, also while that
thread holds a lock. A handler that calls `threading.Event.set` takes the event's lock; if the
main thread was holding it, inside its own `stop.wait(timeout)` (a loop paced by the event takes
it hundreds of times a second), the handler waits for it for ever and the program never stops.
So the handler only appends the signal's number to a list, and a daemon thread sets the event.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterable

#: How often the watcher looks for a signal received (s): the longest delay from a signal to `stop`.
POLL_S = 0.02


def stop_on_signals(
    stop: threading.Event, signals: Iterable[signal.Signals] = (signal.SIGINT, signal.SIGTERM)
) -> list[int]:
    """Set `stop` within POLL_S of any of `signals`; returns the list their numbers are appended to.

    Call it from the main thread (only it may install handlers). The watcher thread ends once
    `stop` is set, by a signal or by anyone else.
    """
    received: list[int] = []

    def handler(signum: int, _frame: object) -> None:
        received.append(signum)  # no lock: see the module docstring

    def watch() -> None:
        while not received and not stop.wait(POLL_S):
            pass
        stop.set()

    for sig in signals:
        signal.signal(sig, handler)
    threading.Thread(target=watch, name="signal-watcher", daemon=True).start()
    return received
