"""The hand-over from zenoh's callback threads to the control loop.

Callbacks parse the payload (cheap, never blocking) and put the result here under a lock:
servo commands in a single slot where the newest wins (a stale sample is simply replaced),
everything else (state commands, moves, and every rejected message) in a FIFO that the loop
drains in order. If a flood ever fills the FIFO, the overflow is counted and reported, never
dropped silently.
"""

from __future__ import annotations

import threading
import time
from collections import deque

from controller import protocol as P
from controller.core import Incoming

SERVO = (P.SERVO_CP, P.SERVO_JP)


class Inbox:
    """Thread-safe slot and queue between callbacks and the loop.

    Parameters
    ----------
    max_bytes : int
        Payloads above this are rejected unread.
    capacity : int
        Most queued messages; beyond it the overflow is counted and reported.
    per_take : int
        Most queued messages handed to one tick, so a flood cannot stall the loop.
    """

    def __init__(self, max_bytes: int, capacity: int = 100_000, per_take: int = 64) -> None:
        self._lock = threading.Lock()
        self._queue: deque[Incoming] = deque()
        self._servo: Incoming | None = None
        self._max_bytes = max_bytes
        self._capacity = capacity
        self._per_take = per_take
        self.replaced = 0      # servo samples superseded before a tick took them
        self.overflow = 0      # queued messages refused because the queue was full
        self.received = 0

    def put(self, name: str, payload: bytes) -> None:
        """Called on zenoh's thread: parse and hand over."""
        received = time.monotonic()
        try:
            cmd: P.Command | P.ProtocolError = P.parse(name, payload, self._max_bytes)
        except P.ProtocolError as e:
            cmd = e
        inc = Incoming(name, cmd, received)
        with self._lock:
            self.received += 1
            if name in SERVO and not isinstance(cmd, P.ProtocolError):
                if self._servo is not None:
                    self.replaced += 1
                self._servo = inc
            elif len(self._queue) < self._capacity:
                self._queue.append(inc)
            else:
                self.overflow += 1

    def take(self) -> list[Incoming]:
        """Called by the loop: queued messages (up to `per_take`) and the newest servo command, in arrival order."""
        with self._lock:
            n = min(len(self._queue), self._per_take)
            items = [self._queue.popleft() for _ in range(n)]
            servo, self._servo = self._servo, None
            overflow, self.overflow = self.overflow, 0
        if servo is not None:
            items.append(servo)
            items.sort(key=lambda i: i.received)
        if overflow:
            items.insert(0, Incoming(P.STATE_COMMAND, P.ProtocolError(
                f"{overflow} queued command(s) refused: the inbox was full ({self._capacity}) under a flood"), time.monotonic()))
        return items
