"""The Inbox: its work per tick is bounded by time as well as by count, and `take` never raises.

Item 2 of the hostile review (a burst of large payloads gave a 5 s tick): the time budget, the
lowered payload bound and its `Oversized` marker, and the `parse_budget_s` configuration key; and
item 1's last line at the boundary: a poll that raises or hands over junk is reported, not raised.
"""

from __future__ import annotations

import collections
import json
import re

import pytest

from wristctl.config import ConfigError, load_config
from wristctl.controller import protocol as P
from wristctl.controller.inbox import Inbox


class Fifo:
    """A source: payloads polled in order; `cost` advances a fake clock per poll (the work of a sample)."""

    def __init__(self, items=(), clock=None, cost: float = 0.0) -> None:
        self.q = collections.deque(items)
        self.clock, self.cost = clock, cost
        self.polls = 0

    def __call__(self):
        self.polls += 1
        if self.clock is not None:
            self.clock.t += self.cost
        return self.q.popleft() if self.q else None


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _inbox(sources, **kw) -> Inbox:
    """An Inbox whose budget never runs out (a frozen clock), for the tests that are not about it."""
    kw.setdefault("clock", Clock())
    return Inbox(sources, max_bytes=4096, **kw)


def _jp(k: int) -> bytes:
    return json.dumps({"position": [0.001 * k, 0.0], "seq": k}).encode()


def _state(c: str) -> bytes:
    return json.dumps({"command": c}).encode()


# --------------------------------------------------------------------------- the time budget
def test_a_burst_of_large_payloads_is_spread_over_ticks_by_the_time_budget():
    """942 payloads of ~4 kB on a FIFO: one take parses only what fits its budget, on the real clock."""
    burst = [_jp(k) + b" " * 3900 for k in range(942)]  # valid moves, padded with JSON whitespace
    assert all(len(b) <= 4096 for b in burst)
    src = Fifo(burst)
    inbox = Inbox({P.MOVE_JP: src}, max_bytes=4096, per_take=10_000, budget_s=0.00025)
    first = inbox.take()
    assert 1 <= len(first) < 942  # 942 parses of 4 kB never fit in 0.25 ms
    assert inbox.deferred == 1
    taken = list(first)
    for _ in range(2000):
        more = inbox.take()
        if not more:
            break
        taken += more
    assert [i.command.seq for i in taken] == list(range(942))  # nothing lost: the rest waited, in order
    assert inbox.received == 942


def test_the_budget_is_shared_so_a_flood_on_one_key_cannot_starve_the_others():
    clock = Clock()
    u = 2.0**-10  # one sample's cost (s): a binary fraction, so the sums below are exact
    flood = Fifo([_state("pause")] * 1000, clock, cost=u)
    moves = Fifo([_jp(k) for k in range(10)], clock, cost=u)
    servo = Fifo([_jp(k) for k in range(10)], clock, cost=u)
    inbox = Inbox(
        {P.STATE_COMMAND: flood, P.MOVE_JP: moves, P.SERVO_JP: servo},
        max_bytes=4096,
        per_take=64,
        budget_s=6 * u,
        clock=clock,
    )
    items = inbox.take()
    names = [i.name for i in items]
    # a budget of 6 sample costs over three keys: the flood may use it up to 2, moves up to 4, the servo stream
    # up to 6; a key stopped by the budget takes one look further (a poll, no parse: one cost too) and keeps
    # what it saw for the next tick
    assert names.count(P.STATE_COMMAND) == 2
    assert names.count(P.MOVE_JP) == 1
    assert names[-1] == P.SERVO_JP and items[-1].command.seq == 0
    assert len(flood.q) == 997 and len(moves.q) == 8 and len(servo.q) == 8
    assert inbox.deferred == 3
    # the samples looked at come first in the next take, in their keys' order: nothing lost, nothing reordered
    clock.t = 0.0
    nxt = inbox.take()
    assert [i.command.seq for i in nxt if i.name == P.MOVE_JP][:1] == [1]
    assert [i.command.seq for i in nxt if i.name == P.SERVO_JP and not isinstance(i.command, P.ProtocolError)] == [2]
    assert inbox.replaced == 1  # the kept servo sample (seq 1) was parsed, then superseded by seq 2


def test_each_key_gets_its_first_sample_even_when_the_budget_is_spent():
    clock = Clock()
    srcs = {
        name: Fifo([_state("home") if name == P.STATE_COMMAND else _jp(1)] * 3, clock, cost=1.0)
        for name in (P.STATE_COMMAND, P.MOVE_JP, P.SERVO_JP)
    }
    inbox = Inbox(srcs, max_bytes=4096, per_take=64, budget_s=0.00025, clock=clock)
    items = [i for i in inbox.take() if not isinstance(i.command, P.ProtocolError)]
    assert [i.name for i in items] == [P.STATE_COMMAND, P.MOVE_JP, P.SERVO_JP]
    assert all(len(s.q) == 1 for s in srcs.values())  # one taken, one looked at and kept for the next tick


def test_a_servo_ring_left_full_is_reported_once_when_it_starts_and_once_when_it_clears():
    """Samples a ring may overwrite unread are never lost in silence: the backlog is said on the key."""
    src = Fifo([_jp(k) for k in range(25)])
    inbox = _inbox({P.SERVO_JP: src}, per_take=10)
    notes = []
    for _ in range(3):  # 10, 10, then the last 5 and an empty ring
        items = inbox.take()
        notes += [str(i.command) for i in items if isinstance(i.command, P.ProtocolError)]
        assert [i.command.seq for i in items if not isinstance(i.command, P.ProtocolError)][-1:]  # newest applied
    assert len(notes) == 2, notes
    assert "arrive faster than the loop parses them" in notes[0] and "overwritten unread" in notes[0]
    assert "backlog cleared after 25 sample(s)" in notes[1]
    assert inbox.backlog_ticks == 2
    assert not [i for i in inbox.take() if isinstance(i.command, P.ProtocolError)]  # quiet once drained


def test_a_backlog_too_short_to_overflow_its_ring_is_not_reported():
    """A ring of 30 cannot have lost a sample while fewer than 30 were taken since it was last empty."""
    src = Fifo([_jp(k) for k in range(25)])
    inbox = _inbox({P.SERVO_JP: src}, per_take=10, ring_capacity=30)
    notes = []
    for _ in range(3):
        notes += [str(i.command) for i in inbox.take() if isinstance(i.command, P.ProtocolError)]
    assert notes == [] and inbox.backlog_ticks == 2
    src.q.extend(_jp(k) for k in range(100, 140))  # 40 waiting: a run of takes reaches the capacity
    for _ in range(5):
        notes += [str(i.command) for i in inbox.take() if isinstance(i.command, P.ProtocolError)]
    assert len(notes) == 2 and "ring of 30 may be overwritten unread" in notes[0], notes
    assert "backlog cleared after 40 sample(s)" in notes[1]


def test_the_count_bound_still_holds():
    src = Fifo([_state("home")] * 100)
    inbox = _inbox({P.STATE_COMMAND: src}, per_take=7)
    assert len(inbox.take()) == 7 and len(src.q) == 92  # the eighth is looked at and kept for the next tick
    assert len(inbox.take()) == 7 and len(src.q) == 85


# ------------------------------------------------------------------ the payload bound and Oversized
def test_oversized_marker_is_rejected_unread_for_its_key():
    inbox = _inbox({P.SERVO_CP: Fifo([P.Oversized(65536)]), P.MOVE_CP: Fifo([b" " * 5000])})
    items = inbox.take()
    assert [(i.name, str(i.command)) for i in items] == [
        (P.MOVE_CP, "payload of 5000 bytes exceeds 4096: rejected unread"),
        (P.SERVO_CP, "payload of 65536 bytes exceeds 4096: rejected unread"),
    ]
    assert inbox.received == 2


def test_a_malformed_servo_sample_is_reported_even_when_a_newer_one_supersedes_it():
    inbox = _inbox({P.SERVO_JP: Fifo([_jp(1), b"{bad", _jp(2), P.Oversized(10**6), _jp(3)])})
    items = inbox.take()
    assert [type(i.command).__name__ for i in items] == ["ProtocolError", "ProtocolError", "JointGoal"]
    assert items[-1].command.seq == 3 and inbox.replaced == 2


# --------------------------------------------------------------------- take never raises
class Broken:
    def __init__(self, exc: BaseException) -> None:
        self.exc = exc
        self.calls = 0

    def __call__(self):
        self.calls += 1
        raise self.exc


@pytest.mark.parametrize("exc", [RuntimeError("channel closed"), ValueError(), MemoryError(), KeyError("x")])
def test_a_poll_that_raises_is_reported_on_its_key_and_the_others_go_on(exc):
    broken = Broken(exc)
    inbox = _inbox({P.STATE_COMMAND: broken, P.SERVO_JP: Fifo([_jp(5)])})
    items = inbox.take()
    assert items[0].name == P.STATE_COMMAND and isinstance(items[0].command, P.ProtocolError)
    assert type(exc).__name__ in str(items[0].command) and "reading the key failed" in str(items[0].command)
    assert items[1].name == P.SERVO_JP and items[1].command.seq == 5
    assert broken.calls == 1  # not polled again in the same tick
    inbox.take()
    assert broken.calls == 2  # but again in the next


@pytest.mark.parametrize(
    "junk, needle",
    [
        ("text", "payload must be bytes, got str"),
        (42, "payload must be bytes, got int"),
        (["x"], "payload must be bytes, got list"),
        (P.Oversized, "payload must be bytes, got type"),
    ],
)
def test_a_poll_that_returns_junk_is_reported_on_its_key(junk, needle):
    inbox = _inbox({P.MOVE_CP: Fifo([junk, b'{"theta": 0.1, "phi": 0}'])})
    items = inbox.take()
    assert [i.name for i in items] == [P.MOVE_CP, P.MOVE_CP]
    assert needle in str(items[0].command) and isinstance(items[1].command, P.CartesianGoal)


def test_take_survives_a_parser_that_raises():
    """parse is total; should it ever raise something else, the Inbox still reports instead of raising."""

    def bad_parse(name, payload, max_bytes):
        raise OverflowError("boom")

    items = _inbox({P.SERVO_CP: Fifo([b"{}"])}, parse=bad_parse).take()
    assert len(items) == 1 and "internal error while parsing (OverflowError)" in str(items[0].command)


# --------------------------------------------------------------------- configuration
def test_the_embedded_configuration_bounds_payloads_and_parse_time():
    c = load_config().controller
    assert c.max_payload_bytes == 4096
    assert c.parse_budget_s == 0.00025 and c.parse_budget_s < 1.0 / c.rate_hz


@pytest.mark.parametrize(
    "old, new, match",
    [
        (r"^parse_budget_s = .*$", "parse_budget_s = 0.0", r"controller.toml: parse_budget_s: must be positive"),
        (
            r"^parse_budget_s = .*$",
            "parse_budget_s = 0.001",
            r"parse_budget_s: 0.001 s is not shorter than the loop "
            r"period 0.001 s",
        ),
        (r"^parse_budget_s = .*$", 'parse_budget_s = "fast"', r"parse_budget_s: must be a number"),
        (r"^parse_budget_s = .*$", "", r"parse_budget_s: missing key"),
        (
            r"^max_payload_bytes = .*$",
            "max_payload_bytes = 1048576",
            r"max_payload_bytes: 1048576 is above the maximum",
        ),
        (r"^max_payload_bytes = .*$", "max_payload_bytes = 4096.0", r"max_payload_bytes: must be an integer"),
    ],
)
def test_bad_budget_and_payload_bound_are_refused_naming_the_key(cfgdir, old, new, match):
    path = cfgdir / "controller.toml"
    text = path.read_text()
    assert re.search(old, text, flags=re.M), old
    path.write_text(re.sub(old, new, text, count=1, flags=re.M))
    with pytest.raises(ConfigError, match=match):
        load_config(cfgdir)


# --------------------------------------------------------------------- the words said
class _Unprintable(Exception):
    def __str__(self) -> str:
        raise RuntimeError("no text")


@pytest.mark.parametrize(
    "exc, said",
    [
        (RuntimeError("x" * 60), "RuntimeError: " + "x" * 60),  # 60 characters: said whole
        (RuntimeError("y" * 61), "RuntimeError: " + "y" * 57 + "..."),  # longer: cut to 57 and marked
        (_Unprintable(), "_Unprintable: ?"),  # an exception without a text still says what it is
    ],
)
def test_a_poll_that_raises_is_said_in_these_words(exc, said):
    items = _inbox({P.STATE_COMMAND: Broken(exc)}).take()
    assert [(i.name, str(i.command)) for i in items] == [
        (P.STATE_COMMAND, f"reading the key failed ({said}): nothing taken, polled again next tick")
    ]
    assert items[0].received > 0.0


def test_a_backlog_is_said_with_the_bounds_that_made_it():
    src = Fifo([_jp(k) for k in range(25)])
    inbox = Inbox({P.SERVO_JP: src}, max_bytes=4096, per_take=10, budget_s=0.0005, clock=Clock(), ring_capacity=5)
    notes = [str(i.command) for i in inbox.take() if isinstance(i.command, P.ProtocolError)]
    assert notes == [
        "servo_jp: samples arrive faster than the loop parses them (at most 10 per tick within its 500 us "
        "budget): the oldest in the ring of 5 may be overwritten unread while this lasts (the newest sample wins)"
    ]
    for _ in range(3):
        notes += [str(i.command) for i in inbox.take() if isinstance(i.command, P.ProtocolError)]
    assert notes[1:] == ["servo_jp: backlog cleared after 25 sample(s); every sample since was read"]


def test_a_tracker_ring_left_full_is_said_on_its_key_and_each_sample_is_handed_over():
    """The tracker's samples are a ring too (newest wins in the core), but each is handed over: the core,
    not the inbox, keeps the newest of a tick and counts the rest as superseded."""
    sample = json.dumps({"stamp": 1.0, "theta": 0.1, "phi": 0.0}).encode()
    inbox = _inbox({P.TRACKER_MEASURED_CP: Fifo([sample] * 5)}, per_take=3)
    items = inbox.take()
    assert [type(i.command).__name__ for i in items] == ["TrackerSample"] * 3 + ["ProtocolError"]
    assert items[-1].name == P.TRACKER_MEASURED_CP and "ring of 0" in str(items[-1].command)
    assert inbox.replaced == 0


def test_a_take_bound_below_one_still_takes_one_sample_a_tick():
    src = Fifo([_state("home")] * 3)
    inbox = _inbox({P.STATE_COMMAND: src}, per_take=0)
    assert len(inbox.take()) == 1 and len(inbox.take()) == 1


def test_the_default_parser_is_the_protocol_s():
    inbox = Inbox({P.MOVE_JP: Fifo([b'{"position": [0.5, -0.5], "seq": 4}', b"{"])}, max_bytes=4096)
    first, second = inbox.take()
    assert isinstance(first.command, P.JointGoal) and first.command.position == (0.5, -0.5)
    assert isinstance(second.command, P.ProtocolError)
    assert str(second.command) == str(_parse_error(P.MOVE_JP, b"{"))


def _parse_error(name: str, payload: bytes) -> P.ProtocolError:
    try:
        P.parse(name, payload)
    except P.ProtocolError as e:
        return e
    raise AssertionError("parsed")


def test_the_keys_are_taken_in_the_loop_s_order_whatever_the_order_of_the_sources():
    """State commands first, then moves, then the tracker and the stream (the order the inbox's docstring
    promises the loop): a disable sent beside a servo sample is handled before it."""
    sources = {
        P.SERVO_JP: Fifo([_jp(1)]),
        P.MOVE_JP: Fifo([_jp(2)]),
        P.STATE_COMMAND: Fifo([_state("disable")]),
        P.SIM_INJECT: Fifo([b'{"fault": "stall"}']),
    }
    assert [i.name for i in _inbox(sources).take()] == [P.SIM_INJECT, P.STATE_COMMAND, P.MOVE_JP, P.SERVO_JP]


def test_by_default_a_take_reads_64_samples_of_a_key():
    src = Fifo([_state("home")] * 100)
    inbox = Inbox({P.STATE_COMMAND: src}, max_bytes=4096, clock=Clock())
    assert len(inbox.take()) == 64


def test_an_empty_source_is_polled_once_a_take():
    src = Fifo([])
    inbox = _inbox({P.STATE_COMMAND: src, P.SERVO_JP: Fifo([])})
    assert inbox.take() == [] and src.polls == 1


def test_a_ring_emptied_exactly_by_the_count_bound_is_no_backlog():
    src = Fifo([_jp(k) for k in range(10)])
    inbox = _inbox({P.SERVO_JP: src}, per_take=10)
    items = inbox.take()
    assert [i.command.seq for i in items] == [9] and inbox.backlog_ticks == 0


def test_a_source_that_raises_on_the_look_ahead_leaves_nothing_carried_and_is_said_next_tick():
    class TwoThenBroken:
        def __init__(self) -> None:
            self.n = 0

        def __call__(self):
            self.n += 1
            if self.n <= 2:
                return _state("home")
            raise RuntimeError("gone")

    inbox = _inbox({P.STATE_COMMAND: TwoThenBroken()}, per_take=2)
    assert len(inbox.take()) == 2  # the look further raised: nothing kept for the next tick
    (item,) = inbox.take()
    assert str(item.command) == "reading the key failed (RuntimeError: gone): nothing taken, polled again next tick"


def test_every_item_carries_the_loop_time_it_was_taken_at():
    import time

    before = time.monotonic()
    src = Fifo([_jp(k) for k in range(30)])
    items = _inbox({P.SERVO_JP: src, P.MOVE_JP: Fifo([_jp(1), b"{"])}, per_take=10).take()
    after = time.monotonic()
    assert len(items) == 4  # the move, the refused payload, the backlog note, the newest servo sample
    assert all(before <= i.received <= after for i in items)
