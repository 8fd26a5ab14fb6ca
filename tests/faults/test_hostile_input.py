"""Hostile input on every command key, against the real controller process: no crash, no motion, no
limit violation, every rejection reported on `error` (individually or counted in a summary), rate kept."""

from __future__ import annotations

import json
import os
import re
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.faults.conftest import ControllerProcess, check_invariants
from tests.sim.conftest import Recorder, free_port
from tests.support.contract import FIELDS as CONTRACT_FIELDS
from wristctl.config import load_config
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
    c.why = {}  # type: ignore[attr-defined]  # key -> the kinds of invalid payload sent on it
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
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)

#: The fields each command key has (tests/support/contract.py, from ../shared/PROTOCOL.md): the generator's own
#: knowledge of what is valid, so that every payload it makes is invalid by construction and labelled with why.
FIELDS = {k: v for k, v in CONTRACT_FIELDS.items() if k in P.COMMAND_KEYS}
#: What a key needs at least (PROTOCOL.md): without it a payload is incomplete whatever else it holds.
REQUIRED = {
    P.STATE_COMMAND: {"command": "enable"},
    P.SERVO_CP: {"theta": 0.1, "phi": 0.0},
    P.MOVE_CP: {"theta": 0.1, "phi": 0.0},
    P.SERVO_JP: {"position": [0.1, 0.0]},
    P.MOVE_JP: {"position": [0.1, 0.0]},
    P.TRACKER_MEASURED_CP: {"theta": 0.1, "phi": 0.0, "stamp": 1.0},
}
MAX_PAYLOAD = load_config().controller.max_payload_bytes  # the service's own bound


def _invalid(key: str):
    """(payload, why it is invalid) for `key`: each kind invalid by the contract, whatever P.parse says."""
    allowed = FIELDS[key]
    other = st.text(min_size=1, max_size=8).filter(lambda f: f not in allowed)
    not_json = st.binary(max_size=200).map(lambda b: (b"\x00" + b, "not JSON: a NUL byte first"))
    not_utf8 = st.binary(max_size=200).map(lambda b: (b"\xff" + b, "not JSON: not UTF-8"))
    not_object = _json_values.filter(lambda v: not isinstance(v, dict)).map(
        lambda v: (json.dumps(v).encode(), "not a JSON object")
    )
    unknown = st.tuples(other, _json_values, st.dictionaries(st.sampled_from(allowed), _json_values, max_size=3)).map(
        lambda t: (json.dumps({**t[2], t[0]: t[1]}).encode(), f"unknown field {t[0]!r}")
    )
    missing = st.sampled_from(sorted(REQUIRED[key])).map(
        lambda f: (json.dumps({k: v for k, v in REQUIRED[key].items() if k != f}).encode(), f"no {f!r}")
    )
    non_finite = st.sampled_from(["NaN", "Infinity", "-Infinity", "1e999"]).flatmap(
        lambda x: st.sampled_from(sorted(REQUIRED[key])).map(
            lambda f: (
                json.dumps({**REQUIRED[key], f: "@"}).replace('"@"', x if f != "position" else f"[{x}, 0]").encode(),
                f"{f} not a finite number ({x})",
            )
        )
    )
    deep = st.integers(1000, 3900).map(lambda n: (b"[" * n + b"]" * n, f"not a JSON object (arrays {n} deep)"))
    # beyond max_payload_bytes but within zenoh's 8 KiB message limit (beyond that zenoh itself refuses it and
    # nothing reaches the controller to report): refused unread, and reported
    huge = st.integers(MAX_PAYLOAD + 100, 7_000).map(
        lambda n: (b'{"position": [' + b"1," * (n // 2 - 8) + b"1]}", f"{n} bytes, over max_payload_bytes")
    )
    kinds = [not_json, not_utf8, not_object, unknown, missing, deep, huge]
    # a state command has no number to make non-finite
    return st.one_of(kinds if key == P.STATE_COMMAND else [*kinds, non_finite])


@settings(max_examples=300, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(data=st.data(), key=st.sampled_from(P.COMMAND_KEYS))
def test_fuzz_every_command_key(target, data, key):
    c, _ = target
    payload, why = data.draw(_invalid(key), label="invalid payload")
    if not c.sent:
        c.fuzz_start = time.time()  # type: ignore[attr-defined]
    c.put_raw(key, payload)
    c.sent[key] = c.sent.get(key, 0) + 1
    c.why.setdefault(key, set()).add(why.split(":")[0].split(" (")[0])  # type: ignore[attr-defined]


def _still_since(c: WristClient, t0: float) -> None:
    """Every setpoint published since the wall time t0 is the one before it: nothing moved."""
    sp = [m for _, m in c.rec.of("setpoint_js") if m["stamp"] >= t0]
    assert sp, "no setpoint published"
    moved = [m for m in sp if m["position"] != sp[0]["position"] or any(m["velocity"])]
    assert not moved, f"{len(moved)} of {len(sp)} setpoints moved, the first {moved[0]}"


def test_fuzz_was_all_reported_and_nothing_moved(target):
    c, ctl = target
    assert sum(c.sent.values()) >= 200
    assert all(len(kinds) >= 4 for kinds in c.why.values()), c.why  # every key had several kinds of invalid
    _wait_all_reported(c)
    s = c.latest(P.OPERATING_STATE).value
    assert s["state"] == "ENABLED" and s["fault"] is None, s
    _still_since(c, c.fuzz_start)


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
    _still_since(c, start_wall)  # every sample of the flood had an unknown field: no motion, during or after
