"""SIGINT and SIGTERM stop a program even when they arrive while its main thread holds the stop event's lock."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import threading

import pytest

from wristctl.controller.signals import stop_on_signals

# The main thread holds the event's lock, as it does for a moment inside every `stop.wait(timeout)`, when
# the signal comes: Python runs the handler right there, on that thread. A handler that set the event
# itself would wait for that lock for ever (the old handlers did: `lambda *_: stop.set()`).
_HELD = textwrap.dedent("""
    import signal, sys, threading
    from wristctl.controller.signals import stop_on_signals
    sig = getattr(signal, sys.argv[1])
    stop = threading.Event()
    received = stop_on_signals(stop)
    with stop._cond:
        signal.raise_signal(sig)
        held = True
    assert received == [sig], received
    print("stopped" if stop.wait(5.0) else "not stopped", flush=True)
""")


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_a_signal_while_the_main_thread_holds_the_events_lock_still_stops_the_program(sig):
    out = subprocess.run([sys.executable, "-c", _HELD, sig], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "stopped"


def test_the_watcher_ends_when_the_program_stops_without_a_signal():
    stop = threading.Event()
    before = {t.ident for t in threading.enumerate()}
    received = stop_on_signals(stop, signals=())
    watcher = next(t for t in threading.enumerate() if t.ident not in before)
    stop.set()
    watcher.join(5.0)
    assert not watcher.is_alive() and received == []
