"""`wristctl replay FILE`: republish a recording (MCAP) on zenoh, in order and at its pace (or faster)."""

from __future__ import annotations

import argparse
import sys
import time

from wristctl.controller import protocol as P
from wristctl.scenarios import ScenarioError
from wristctl.scenarios.recording import read_mcap

TOPICS = ("all", "commands", "feedback")


def replay(file: str, endpoint: str, speed: float = 1.0, topics: str = "all") -> int:
    """Republish the messages of `file` on `endpoint` at `speed` times their pace; return how many, or -1 if none."""
    from wristctl.config import load_config
    from wristctl.controller.transport import Bus, session_config

    if not speed > 0:
        raise ScenarioError(f"--speed {speed!r}: must be positive")
    messages = list(read_mcap(file))
    if not messages:
        return -1
    keep = {"all": P.COMMAND_KEYS + P.FEEDBACK_KEYS, "commands": P.COMMAND_KEYS, "feedback": P.FEEDBACK_KEYS}[topics]
    conf = session_config(load_config().controller.zenoh, listen=[], connect=[endpoint])
    with Bus(conf) as bus:
        t0, start = messages[0][0], time.monotonic()
        n = 0
        for t, topic, msg in messages:
            name = topic.rsplit("/", 1)[-1]
            if name not in keep:
                continue
            delay = start + (t - t0) / speed - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            bus.put(topic.lstrip("/"), P.encode(msg), reliable=name not in (P.SERVO_CP, P.SERVO_JP))
            n += 1
    return n


def cmd_replay(args: argparse.Namespace) -> int:
    n = replay(args.file, args.connect, args.speed, args.topics)
    if n < 0:
        print(f"{args.file}: no messages", file=sys.stderr)
        return 1
    print(f"republished {n} messages from {args.file} at {args.speed:g}x")
    return 0
