"""Keeping what a session says: every feedback message (for a report) and every message with its time (for MCAP)."""

from __future__ import annotations

import threading
import time


class Recorder:
    """Keeps every feedback message (for the report) and every message with its time (for MCAP)."""

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix
        self.lock = threading.Lock()
        self.feedback: list[tuple[str, dict]] = []
        self.timeline: list[tuple[float, str, dict]] = []

    def __call__(self, name: str, msg: dict, received: float) -> None:
        with self.lock:
            self.feedback.append((name, msg))
            self.timeline.append((msg.get("stamp", time.time()), f"/{self.prefix}/{name}", msg))

    def command(self, name: str, msg: dict) -> None:
        with self.lock:
            self.timeline.append((msg.get("stamp", time.time()), f"/{self.prefix}/{name}", msg))
