"""The hand-over from zenoh to the control loop.

Samples wait inside zenoh's own channels, so no Python code runs on zenoh's threads and the
loop never waits for one to give the interpreter back. Each tick the loop polls them: servo
keys from a ring (when the loop is slow, the oldest samples are overwritten: a stream where
the newest wins), every other key from a FIFO (nothing dropped; a full FIFO pushes back on
the sender). Every sample taken is parsed, so a malformed one is reported even when a newer
sample supersedes it; of the valid servo samples only the newest is applied. State commands
come first in a tick, then moves, then the servo stream.
"""

from __future__ import annotations

import time
from typing import Callable

from wristctl.controller import protocol as P
from wristctl.controller.core import Incoming

SERVO = (P.SERVO_CP, P.SERVO_JP)
ORDER = (P.SIM_INJECT, P.STATE_COMMAND, P.MOVE_CP, P.MOVE_JP, P.SERVO_CP, P.SERVO_JP)

Poll = Callable[[], "bytes | None"]


class Inbox:
    """Polls one source per command key and turns payloads into `Incoming` commands.

    Parameters
    ----------
    sources : dict
        Command key name -> non-blocking poll returning the next payload or None.
    max_bytes : int
        Payloads above this are rejected unread.
    per_take : int
        Most samples taken from one key in one tick, so a flood cannot stall the loop (the rest
        wait for the next tick, or are overwritten in a servo ring).
    """

    def __init__(self, sources: dict[str, Poll], max_bytes: int, per_take: int = 64) -> None:
        self._sources = [(name, sources[name]) for name in ORDER if name in sources]
        self._max_bytes = max_bytes
        self._per_take = per_take
        self.replaced = 0      # valid servo samples superseded within a tick
        self.received = 0

    def take(self) -> list[Incoming]:
        """Everything that has arrived, in the order the loop handles it."""
        now = time.monotonic()
        items: list[Incoming] = []
        newest_servo: Incoming | None = None
        for name, poll in self._sources:
            for _ in range(self._per_take):
                payload = poll()
                if payload is None:
                    break
                self.received += 1
                try:
                    cmd: P.Command | P.ProtocolError = P.parse(name, payload, self._max_bytes)
                except P.ProtocolError as e:
                    cmd = e
                inc = Incoming(name, cmd, now)
                if name in SERVO and not isinstance(cmd, P.ProtocolError):
                    if newest_servo is not None:
                        self.replaced += 1
                    newest_servo = inc
                else:
                    items.append(inc)
        if newest_servo is not None:
            items.append(newest_servo)
        return items
