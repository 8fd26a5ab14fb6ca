"""Hostile input on every command key, against the real controller process: no crash, no motion, no
limit violation, every rejection reported on `error` (individually or counted in a summary), rate kept."""

from __future__ import annotations

import json
import os
import re
import time

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from tests.faults.conftest import ControllerProcess, check_invariants
from tests.sim.conftest import Recorder, free_port
from wristctl.controller import protocol as P
from wristctl.controller.client import WristClient
from wristctl.controller.inbox import RINGS

pytestmark = pytest.mark.slow

_HELD = re.compile(r"^(\d+) more error\(s\) on (\S+) held back")


@pytest.fixture(scope="module")
def target():
    ctl = ControllerProcess(free_port()).start()
    rec = Recorder()
    c = WristClient(connect=[ctl.endpoint], on_message=rec)
    c.wait_connected(30.0)
    c.enable()
    c.home()
    c.rec = rec  # type: ignore[attr-defined]
    c.sent = {}  # type: ignore[attr-defined]  # key -> invalid messages sent
    yield c, ctl
    c.close()
    assert ctl.alive(), "the controller died"
    assert ctl.stop() == 0
    check_invariants(rec)


def _reported(c: WristClient) -> dict[str, int]:
    """Rejections reported per key: individual errors plus the counts in held-back summaries."""
    out: dict[str, int] = {}
    for e in list(c.errors):
        m = _HELD.match(e["message"])
        n = int(m.group(1)) if m else 1
        out[e["key"]] = out.get(e["key"], 0) + n
    return out


def _overflow_said(c: WristClient) -> set[str]:
    """The keys on which the controller said its ring may have overwritten samples unread."""
    return {e["key"] for e in list(c.errors) if "may be overwritten unread" in e["message"]}


def _wait_all_reported(c: WristClient, timeout: float = 15.0) -> None:
    """Every rejection sent is reported, except on a servo key whose ring overflowed (newest wins there,
    and the controller says so on the key: the samples it overwrote were never read)."""
    deadline = time.monotonic() + timeout
    while True:
        rep, overflowed = _reported(c), _overflow_said(c)
        missing = {
            k: n - rep.get(f"wrist/{k}", 0)
            for k, n in c.sent.items()
            if rep.get(f"wrist/{k}", 0) < n and not (k in RINGS and f"wrist/{k}" in overflowed)
        }
        if not missing:
            return
        if time.monotonic() > deadline:
            raise AssertionError(f"rejections not reported: {missing}")
        time.sleep(0.05)  # polling the recorded errors, with a deadline


_json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)
_fields = st.sampled_from(["command", "direction", "theta", "phi", "orientation", "position", "seq", "stamp", "x"])


def _payloads():
    raw = st.binary(max_size=200)
    objects = st.dictionaries(_fields, _json_values, max_size=4).map(lambda d: json.dumps(d).encode())
    # within zenoh's 8 KiB message limit (beyond it, zenoh itself refuses the message and nothing reaches the
    # controller to report); above 4096 bytes they are refused unread and reported
    deep = st.integers(1000, 3900).map(lambda n: b"[" * n + b"]" * n)
    # beyond max_payload_bytes (4096) but within zenoh's 8 KiB message limit: refused unread, and reported
    huge = st.integers(4_200, 7_000).map(lambda n: b'{"position": [' + b"1," * (n // 2 - 8) + b"1]}")
    constants = st.sampled_from(
        [
            b'{"direction": [NaN, 0, 1]}',
            b'{"theta": Infinity, "phi": 0}',
            b'{"position": [-Infinity, 0]}',
            b'{"theta": 1e999, "phi": 0}',
        ]
    )
    return st.one_of(raw, objects, deep, huge, constants)


@settings(max_examples=300, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(key=st.sampled_from(P.COMMAND_KEYS), payload=_payloads())
def test_fuzz_every_command_key(target, key, payload):
    c, _ = target
    try:
        P.parse(key, payload)
        assume(False)  # only payloads that must be rejected (valid ones would legitimately act)
    except P.ProtocolError:
        pass
    c.put_raw(key, payload)
    c.sent[key] = c.sent.get(key, 0) + 1


def test_fuzz_was_all_reported_and_nothing_moved(target):
    c, ctl = target
    assert sum(c.sent.values()) >= 200
    _wait_all_reported(c)
    s = c.latest(P.OPERATING_STATE).value
    assert s["state"] == "ENABLED" and s["fault"] is None, s
    sp = [m for _, m in c.rec.of("setpoint_js")]
    assert all(m["position"] == sp[0]["position"] for m in sp[-100:])


def _cpu_per_second(ctl: ControllerProcess, window_s: float = 2.0) -> float:
    """The controller process's CPU time (user and system, in cores) over a window of wall time."""
    assert ctl.proc is not None

    def cpu() -> float:
        fields = open(f"/proc/{ctl.proc.pid}/stat").read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    c0, t0 = cpu(), time.monotonic()
    time.sleep(window_s)  # the measurement window itself, not a synchronisation
    return (cpu() - c0) / (time.monotonic() - t0)


def _wait_drained(c: WristClient, received: int, timeout: float = 15.0) -> None:
    """Wait until the controller's count of received commands stops growing for two stats periods."""
    deadline = time.monotonic() + timeout
    last, steady = received, 0
    while steady < 2:
        now = time.time()
        s = c.wait_for(P.STATS, lambda m, now=now: m["stamp"] > now, timeout=5.0).value
        steady = steady + 1 if s["commands_received"] == last else 0
        last = s["commands_received"]
        assert time.monotonic() < deadline, f"commands still arriving {timeout} s after the flood: {last}"


def test_flood_at_20_khz(target):
    """Every flooded message that reaches the controller is reported (individually or counted in a summary),
    or, where its ring overflowed, the overflow is said on the key. A stream is sent with dropping puts, so
    the sender's own zenoh may drop some before they leave: the controller's count (stats) is the reference."""
    c, ctl = target
    key = f"wrist/{P.SERVO_CP}"
    _wait_all_reported(c)  # the fuzz before this test is all in
    rep0 = _reported(c).get(key, 0)
    recv0 = c.wait_for(P.STATS, lambda m: m["stamp"] > time.time() + 0.01 - 1.0, timeout=5.0).value
    recv0 = c.wait_for(P.STATS, lambda m: m["stamp"] > recv0["stamp"], timeout=5.0).value["commands_received"]
    cpu_before = _cpu_per_second(ctl)
    start = time.monotonic()
    start_wall = time.time()
    sent = 0
    while time.monotonic() - start < 1.0:
        for _ in range(20):  # 20 per millisecond
            c.put_raw(P.SERVO_CP, b'{"theta": 0.5, "phi": 0, "speed": 1}')
            sent += 1
        delay = start + sent / 20_000 - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    end = time.time()
    assert sent >= 15_000
    after = c.wait_for(P.STATS, lambda m: m["stamp"] > end + 1.5, timeout=10.0).value
    received = after["commands_received"] - recv0
    assert received <= sent, (received, sent)
    deadline = time.monotonic() + 20.0
    while _reported(c).get(key, 0) - rep0 < received and time.monotonic() < deadline:
        time.sleep(0.05)  # polling the recorded errors, with a deadline
    said = [e["message"] for e in list(c.errors) if e["key"] == key]
    overflowed = any("may be overwritten unread" in m for m in said)
    print(
        f"flood: {sent} sent, {received} reached the controller, {_reported(c).get(key, 0) - rep0} reported, "
        f"overflow said: {overflowed}, backlog ticks {after.get('servo_backlog_ticks')}"
    )
    # every sample that reached the controller is reported: those its ring may have overwritten unread are
    # covered by the overflow note; the rest of `sent` was dropped by the sender's own zenoh (dropping puts,
    # as a stream's are) and never left that process
    assert _reported(c).get(key, 0) - rep0 >= received, "a rejection that reached the controller went unreported"
    assert received > 0
    during = [m["rate_hz"] for _, m in c.rec.of(P.STATS) if start_wall <= m["stamp"] <= end + 1.0]
    assert during and min(during) > 300, during  # slowed while both cores are busy, never stalled
    # and the flood leaves no work behind once it (and what zenoh still held of it) is over: nothing more
    # arrives, and the controller spends on its loop the CPU time it spent before the flood. CPU time, not
    # the loop's rate: this is a shared virtual machine whose host takes cores away (the idle rate swings
    # between 750 and 1000 Hz here with nothing else running); a process's CPU time is what it alone spends.
    _wait_drained(c, after["commands_received"])
    cpu_after = _cpu_per_second(ctl)
    assert cpu_after < 1.5 * cpu_before + 0.05, (cpu_before, cpu_after)
    assert ctl.alive()
    s = c.latest(P.OPERATING_STATE).value
    assert s["state"] == "ENABLED" and s["fault"] is None, s
