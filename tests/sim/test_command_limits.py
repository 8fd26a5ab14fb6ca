"""Command payloads beyond the limits, over real zenoh into a controller in this process: nothing
oversized is copied, the command channels hold a bounded amount of memory however they are
flooded, and the sender's link stays up."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time

import pytest

from wristctl.controller import protocol as P
from wristctl.controller.service import CHANNEL_MEMORY, channel_capacity, max_message

pytestmark = pytest.mark.slow

MiB = 2**20

#: A sender process on plain zenoh (any client could be this): `count` payloads of `size` bytes on
#: each key, dropping when the controller pushes back (prints FLOODED); then, on a line from stdin,
#: a valid state command on the same session to show its link is still up (prints SENT).
SENDER = textwrap.dedent("""
    import json, sys, time, zenoh
    endpoint, keys, size, count = sys.argv[1], sys.argv[2].split(","), int(sys.argv[3]), int(sys.argv[4])
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", "[]")
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    s = zenoh.open(c)
    pubs = [s.declare_publisher(k, congestion_control=zenoh.CongestionControl.DROP) for k in keys]
    time.sleep(0.5)  # let the subscriptions of the controller reach this new session
    body = b'{"command": "' + b"x" * max(0, size - 15) + b'"}'
    for _ in range(count):
        for p in pubs:
            p.put(body)
    print("FLOODED", flush=True)
    sys.stdin.readline()
    s.put("wrist/state_command", json.dumps({"command": "enable"}), congestion_control=zenoh.CongestionControl.BLOCK)
    print("SENT", flush=True)
    sys.stdin.read()
""")


def _status_mib(field: str) -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024
    raise RuntimeError(f"no {field} in /proc/self/status")


def _rss_mib() -> float:
    return _status_mib("VmRSS")


def _peak_from_now() -> float:
    """Reset the process's peak resident memory (VmHWM) to what it holds now; that (MiB)."""
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")
    return _rss_mib()


def _peak_mib() -> float:
    """The peak resident memory since `_peak_from_now` (MiB): what a flood cost at its worst, not after it."""
    return _status_mib("VmHWM")


def _send(endpoint: str, keys: list[str], size: int, count: int) -> subprocess.Popen:
    p = subprocess.Popen(
        [sys.executable, "-c", SENDER, endpoint, ",".join(keys), str(size), str(count)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert p.stdout.readline().strip() == "FLOODED"
    return p


def _enable(p: subprocess.Popen) -> None:
    p.stdin.write("go\n")
    p.stdin.flush()
    assert p.stdout.readline().strip() == "SENT"


def _end(p: subprocess.Popen) -> None:
    p.kill()
    p.wait(timeout=10)


def _wait_state(service, state: str, timeout: float = 15.0) -> None:
    deadline = time.monotonic() + timeout
    while service.core.state != state:
        assert time.monotonic() < deadline, f"state {service.core.state}, not {state}"
        time.sleep(0.01)  # polling the controller's state, with a deadline


def test_the_limits_follow_from_max_payload_bytes():
    assert max_message(4096) == 8192
    # every channel full of the largest messages zenoh lets through, and the buffers they keep alive
    for names in (5, 6):
        assert names * channel_capacity(4096, names) * (2 * max_message(4096) + 2048) <= CHANNEL_MEMORY <= 20 * MiB


def test_16_mib_payloads_are_refused_before_they_are_copied_and_the_link_stays_up(inproc):
    service, endpoint = inproc
    rss0 = _peak_from_now()
    keys = [P.key(service.prefix, n) for n in (P.STATE_COMMAND, P.SERVO_CP, P.MOVE_JP)]
    p = _send(endpoint, keys, 16 * MiB, 8)  # 24 payloads of 16 MiB
    try:
        _enable(p)
        _wait_state(service, "ENABLED")  # the barrier: the same session's next command arrived after them, and acts
    finally:
        _end(p)
    grown = _peak_mib() - rss0
    print(f"\n[limits] 24 payloads of 16 MiB: controller peak RSS {rss0:.0f} -> {rss0 + grown:.0f} MiB")
    assert grown < 30, grown  # the reviewer saw +280 MB


def test_payloads_between_the_limits_are_reported_unread(inproc, client_of):
    service, endpoint = inproc
    obs = client_of(endpoint)
    size = (service.c.max_payload_bytes + max_message(service.c.max_payload_bytes)) // 2
    p = _send(endpoint, [P.key(service.prefix, P.MOVE_CP)], size, 3)
    try:
        errs = obs.wait_errors(1, timeout=10.0)  # a put made before the sender's route is up may not arrive
    finally:
        _end(p)
    sizes = {e["message"] for e in errs if e["key"] == P.key(service.prefix, P.MOVE_CP)}
    assert sizes == {f"payload of {size} bytes exceeds {service.c.max_payload_bytes}: rejected unread"}, sizes


def test_flooded_channels_hold_at_most_their_memory_bound(inproc, monkeypatch):
    service, endpoint = inproc
    names = [P.STATE_COMMAND, P.MOVE_CP, P.MOVE_JP, P.SERVO_CP, P.SERVO_JP]
    sources = service.inbox._sources
    monkeypatch.setattr(service.inbox, "_sources", [])  # the loop stops draining: the channels fill
    rss0 = _peak_from_now()
    size = max_message(service.c.max_payload_bytes) - 512  # the largest that zenoh lets through whole
    p = _send(endpoint, [P.key(service.prefix, n) for n in names], size, 2000)
    try:
        received0 = service.inbox.received
        monkeypatch.setattr(service.inbox, "_sources", sources)
        _enable(p)
        _wait_state(service, "ENABLED")  # drained, then the same sender's valid command: the barrier
    finally:
        _end(p)
    grown = _peak_mib() - rss0
    # the payloads did arrive: the channels were full when the loop drained them (the peak holds them all)
    held = service.inbox.received - received0 - 1
    assert held >= len(names) * channel_capacity(service.c.max_payload_bytes, len(names)), held
    print(
        f"\n[limits] 5 keys x 2000 payloads of {size} bytes into channels of "
        f"{channel_capacity(service.c.max_payload_bytes, 5)}: controller peak RSS +{grown:.1f} MiB, {held} held "
        f"(bound {CHANNEL_MEMORY / MiB:.0f} MiB)"
    )
    assert grown <= CHANNEL_MEMORY / MiB + 4, grown
