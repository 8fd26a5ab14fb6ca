"""`wristctl replay FILE`: republish a recording's feedback (MCAP) on zenoh, in order and at its pace (or faster).

A replay is for feedback by default: a console, `wristctl foxglove` or a plot follows it as if the
session were live. What it refuses, before it publishes anything:

- the command keys (servo_cp, move_cp, state_command, ...), unless ``--commands`` and ``--force``
  are both given: republished, they drive whatever controller listens on the prefix;
- feedback onto a prefix where a controller is live (it answers ``config``, or feedback arrives
  there), unless ``--force``: its own feedback and the recording's would mix; ``--prefix`` replays
  elsewhere;
- a channel whose topic is not ``/{prefix}/{key}`` of one prefix without wildcards (a topic
  ``/*/state_command`` would reach every wrist on the network) or whose schema is not the key's
  (``wristctl.<key>``, JSON Schema, JSON messages);
- with ``--commands``, a command message the controller's own parser refuses.

The file is streamed, a chunk at a time: memory does not grow with the recording's length.
Derived channels (scene, tf, log, joint_limits, rejected) are not wire keys and are skipped.

``--remap FROM=TO`` publishes a prefix, a key or one prefix's key elsewhere; ``--start``/``--end``
republish a window of the recording (seconds from its first message); ``--loop`` plays it (or the
window) again until Ctrl-C. The refusals above hold for where the messages go after the remaps.
`describe` (``wristctl replay info FILE``) says what a recording holds without publishing anything.
"""

from __future__ import annotations

import argparse
import json
import math
import struct
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, SeekingReader
from mcap.records import Channel, Schema
from mcap.summary import Summary

from wristctl.controller import options
from wristctl.controller import protocol as P
from wristctl.scenarios import ScenarioError, schemas
from wristctl.scenarios.recording import schema_title

TOPICS = ("feedback", "commands", "all")
#: How long the replay looks for a live controller on its prefix before it publishes feedback (s).
LIVE_WINDOW_S = 2.0
#: What the mcap reader raises on a file it cannot read (cut short, or not an MCAP file).
_BROKEN = (McapError, OSError, ValueError, EOFError, struct.error)
#: Characters that make a key expression match more than one key, or that zenoh forbids in one.
_WILD = ("*", "$", "?", "#")


class ReplayError(ScenarioError):
    """An option of a replay that cannot be followed (a remap without '=', a window outside the recording, ...)."""


class ReplayRefused(ScenarioError):
    """The recording, or what it would be published onto, is not replayed; the message says why and what would."""


@dataclass
class Plan:
    """What a recording holds, channel by channel, as checked against the wire contract."""

    prefix: str
    #: channel id -> wire key, for the channels of wire keys
    wire: dict[int, str] = field(default_factory=dict)
    #: messages per wire key (from the summary; None when the file has none)
    counts: dict[str, int] | None = None
    #: derived channels' topics (skipped)
    derived: list[str] = field(default_factory=list)

    def keys(self, kind: tuple[str, ...]) -> list[str]:
        return sorted({k for k in self.wire.values() if k in kind})


def _names() -> list[str]:
    """Wire keys and derived channels, longest first (``tracker/measured_cp`` before ``measured_cp``)."""
    return sorted([*P.COMMAND_KEYS, *P.FEEDBACK_KEYS, *schemas.DERIVED], key=len, reverse=True)


def split_topic(topic: str) -> tuple[str, str]:
    """(prefix, key) of a recording's topic ``/{prefix}/{key}``; ReplayRefused for any other."""
    for name in _names():
        if topic.startswith("/") and topic.endswith("/" + name) and len(topic) > len(name) + 2:
            prefix = topic[1 : -len(name) - 1]
            bad = [c for c in _WILD if c in prefix]
            if bad or any(not chunk for chunk in prefix.split("/")):
                raise ReplayRefused(
                    f"topic {topic!r}: its prefix {prefix!r} is not one device's"
                    + (f" (it holds {''.join(bad)!r}, a wildcard or a character zenoh forbids in a key)" if bad else "")
                    + "; published, it would reach every device it matches. Nothing was published"
                )
            return prefix, name
    raise ReplayRefused(
        f"topic {topic!r} is not a wristctl topic (/PREFIX/KEY with KEY one of "
        f"{', '.join(sorted([*P.COMMAND_KEYS, *P.FEEDBACK_KEYS]))} or a derived channel); nothing was published"
    )


def check_channel(channel: Channel, schema: Schema | None, key: str) -> None:
    """ReplayRefused unless `channel` carries `key`'s messages as wristctl writes them."""
    want = schema_title(key)
    got = "no schema" if schema is None else f"schema {schema.name!r} ({schema.encoding or 'no encoding'})"
    if schema is None or schema.name != want or schema.encoding != "jsonschema" or channel.message_encoding != "json":
        raise ReplayRefused(
            f"channel {channel.topic!r} has {got} with {channel.message_encoding!r} messages, where key {key!r} "
            f"takes {want!r} (jsonschema) with json messages; nothing was published"
        )


def plan(summary_channels: dict[int, Channel], summary_schemas: dict[int, Schema]) -> Plan:
    """Check every channel of a recording; its one prefix and which channels carry which wire key."""
    prefixes: dict[str, str] = {}
    out = Plan(prefix="")
    for cid, ch in sorted(summary_channels.items()):
        prefix, key = split_topic(ch.topic)
        prefixes.setdefault(prefix, ch.topic)
        if key in schemas.DERIVED:
            out.derived.append(ch.topic)
            continue
        check_channel(ch, summary_schemas.get(ch.schema_id), key)
        out.wire[cid] = key
    if len(prefixes) > 1:
        raise ReplayRefused(
            "the recording's topics are of more than one prefix ("
            + ", ".join(f"{p!r} in {t!r}" for p, t in sorted(prefixes.items()))
            + "); nothing was published"
        )
    out.prefix = next(iter(prefixes), "")
    return out


class Recording:
    """An MCAP file opened for a replay: its channels checked, its messages streamed."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        #: why the file ends before its footer (a recording cut short), if it does
        self.cut_short: str | None = None
        #: log times (ns) of the file's first and last messages, of every channel; None for a file without any
        self.span: tuple[int, int] | None = None
        try:
            self._file: IO[bytes] = open(self.path, "rb")  # noqa: SIM115 (closed by close())
        except OSError as e:
            raise ReplayRefused(f"{self.path}: cannot be read: {e.strerror or e}") from None
        try:
            self.summary: Summary | None = SeekingReader(self._file).get_summary()
        except _BROKEN:  # no footer or summary: a file cut short
            self.summary = None
        channels, schemas_ = self._channels()
        stats = self.summary.statistics if self.summary is not None else None
        if stats is not None and stats.message_count:
            self.span = (stats.message_start_time, stats.message_end_time)
        self.plan = plan(channels, schemas_)
        if self.summary is not None and self.summary.statistics is not None:
            counts: dict[str, int] = {}
            for cid, n in self.summary.statistics.channel_message_counts.items():
                if cid in self.plan.wire:
                    counts[self.plan.wire[cid]] = counts.get(self.plan.wire[cid], 0) + n
            self.plan.counts = counts

    def _channels(self) -> tuple[dict[int, Channel], dict[int, Schema]]:
        if self.summary is not None:
            return dict(self.summary.channels), dict(self.summary.schemas)
        # no summary (a file cut short): one pass over its records, a chunk at a time, for the channels
        channels: dict[int, Channel] = {}
        found: dict[int, Schema] = {}
        self._file.seek(0)
        try:
            for record in NonSeekingReader(self._file).iter_messages(log_time_order=False):
                schema, channel, msg = record
                channels.setdefault(channel.id, channel)
                lo, hi = self.span or (msg.log_time, msg.log_time)
                self.span = (min(lo, msg.log_time), max(hi, msg.log_time))
                if schema is not None:
                    found.setdefault(schema.id, schema)
        except _BROKEN as e:
            if not channels:
                raise ReplayRefused(
                    f"{self.path}: not a readable MCAP file ({str(e) or type(e).__name__}); nothing was published"
                ) from None
            self.cut_short = str(e) or type(e).__name__
        return channels, found

    @property
    def ordered(self) -> bool:
        """True where `messages` reads in log-time order (the file has its chunk index)."""
        return bool(self.summary is not None and self.summary.chunk_indexes)

    def messages(self, keys: set[str]) -> Iterator[tuple[int, str, bytes]]:
        """(log time ns, key, payload) of the messages of `keys`, in log-time order, read a chunk at a time."""
        wanted = {cid for cid, k in self.plan.wire.items() if k in keys}
        self._file.seek(0)
        ordered = self.ordered
        # without an index, the file's order (a wristctl recording is written in receive order)
        reader: Any = SeekingReader(self._file) if ordered else NonSeekingReader(self._file)
        try:
            for _schema, channel, message in reader.iter_messages(log_time_order=ordered):
                if channel.id in wanted:
                    yield message.log_time, self.plan.wire[channel.id], message.data
        except _BROKEN as e:
            if ordered:
                raise ReplayRefused(f"{self.path}: unreadable part ({str(e) or type(e).__name__})") from None
            self.cut_short = (
                str(e) or type(e).__name__
            )  # a file cut short: what was whole before is published, and this is said

    def close(self) -> None:
        self._file.close()


def live(bus: Any, prefix: str, window: float = LIVE_WINDOW_S) -> str | None:
    """What shows a controller live on `prefix` within `window` s (its config answer, or feedback), or None."""
    seen: list[str] = []
    got = threading.Event()

    def on(k: str, payload: bytes) -> None:
        if not seen:
            try:
                state = json.loads(payload).get("state") if k.endswith(P.OPERATING_STATE) else None
            except (ValueError, AttributeError):
                state = None
            seen.append(f"{k} arrived" + (f" (state {state})" if state else ""))
        got.set()

    for name in P.FEEDBACK_KEYS:
        bus.subscribe(P.key(prefix, name), on)
    end = time.monotonic() + window
    while not got.is_set() and time.monotonic() < end:
        try:
            if bus.query(P.key(prefix, P.CONFIG), timeout=min(0.5, max(0.05, end - time.monotonic()))):
                return f"a controller answers on {P.key(prefix, P.CONFIG)}"
        except Exception:  # a malformed or refused answer: no answer
            pass
        got.wait(0.05)
    return seen[0] if seen else None


def _selected(topics: str | None, commands: bool) -> str:
    return topics or ("commands" if commands else "feedback")


@dataclass(frozen=True)
class Remap:
    """``FROM=TO``: a key expression ``FROM`` (one prefix's key, a prefix, or a key of any prefix) published as
    ``TO`` instead."""

    source: str
    target: str

    def apply(self, key: str, name: str) -> str | None:
        """Where `key` (of wire key `name`) goes under this remap, or None if the remap does not touch it."""
        if key == self.source:  # one prefix's key: wrist/measured_js=bench/measured_js
            return self.target
        if key.startswith(self.source + "/"):  # a prefix: wrist=bench
            return self.target + key[len(self.source) :]
        if self.source == name:  # a key of any prefix: measured_js=measured_js_old
            return key[: -len(name)] + self.target
        return None


def _expression(value: str, what: str, item: str) -> str:
    """`value` as one key expression of one key: no wildcard, no empty chunk, no leading or trailing '/'."""
    bad = [c for c in _WILD if c in value]
    if not value or bad or any(not chunk for chunk in value.split("/")):
        raise ReplayError(
            f"--remap {item!r}: its {what} {value!r} is not one key expression of one key"
            + (f" (it holds {''.join(bad)!r})" if bad else " (an empty chunk, or a '/' at an end)" if value else "")
            + "; nothing was published"
        )
    return value


def parse_remaps(items: list[str] | None) -> list[Remap]:
    """``--remap FROM=TO`` options as remaps, in the order given (the first that matches a key applies)."""
    out: list[Remap] = []
    for item in items or []:
        source, sep, target = item.partition("=")
        if not sep:
            raise ReplayError(
                f"--remap {item!r}: expected FROM=TO (a prefix, a key or PREFIX/KEY, e.g. wrist=bench); "
                "nothing was published"
            )
        remap = Remap(_expression(source.strip(), "FROM", item), _expression(target.strip(), "TO", item))
        if any(r.source == remap.source for r in out):
            raise ReplayError(f"--remap {item!r}: {remap.source!r} is remapped twice; nothing was published")
        out.append(remap)
    return out


def destinations(prefix: str, keys: set[str], remaps: list[Remap]) -> dict[str, str]:
    """wire key -> the key expression its messages are published on, after the first remap that matches it.

    ReplayRefused where a remap would turn a key into a command it is not (feedback published as servo_cp
    would drive the wrist), or a command into another command.
    """
    out: dict[str, str] = {}
    for name in sorted(keys):
        key = P.key(prefix, name)
        dest = next((d for r in remaps if (d := r.apply(key, name)) is not None), key)
        try:
            _p, dest_name = split_topic("/" + dest)
        except ReplayRefused:
            dest_name = ""  # not a wristctl key: no controller takes it
        if dest_name in P.COMMAND_KEYS and dest_name != name:
            raise ReplayRefused(
                f"--remap: {key} would be published as {dest}, a {dest_name} command, from {name} messages: "
                "a remap never makes a command of what the recording holds as something else; nothing was published"
            )
        out[name] = dest
    return out


def _prefix_of(dest: str) -> str:
    try:
        return split_topic("/" + dest)[0]
    except ReplayRefused:
        return dest.rsplit("/", 1)[0] if "/" in dest else dest


@dataclass(frozen=True)
class Window:
    """The part of a recording replayed: log times (ns) from `start_ns` to `end_ns`, both included."""

    start_ns: int
    end_ns: int

    @property
    def seconds(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9


def window(span: tuple[int, int] | None, start: float | None, end: float | None, file: str) -> Window | None:
    """The window of ``--start``/``--end`` (s from the recording's first message) within `span`; None for a
    recording without messages. ReplayError for a window that is empty or reaches outside the recording."""
    for name, v in (("--start", start), ("--end", end)):
        if v is not None and not (math.isfinite(v) and v >= 0):
            raise ReplayError(f"{name} {v!r}: seconds from the recording's start, finite and not negative")
    if start is not None and end is not None and start >= end:
        raise ReplayError(f"--start {start:g} is not before --end {end:g}: nothing would be replayed")
    if span is None:
        return None
    length = (span[1] - span[0]) / 1e9
    for name, v in (("--start", start), ("--end", end)):
        if v is not None and v > length:
            raise ReplayError(
                f"{name} {v:g} s is beyond the recording: {file} spans {length:.3f} s (from its first message "
                "to its last, of every channel); nothing was published"
            )
    if start is not None and start == length:
        raise ReplayError(f"--start {start:g} s is the recording's last instant: nothing would be replayed")
    lo = span[0] + round((start or 0.0) * 1e9)
    hi = span[0] + round(end * 1e9) if end is not None else span[1]
    return Window(lo, hi)


@dataclass
class Replayed:
    """What a replay did: messages published, passes over the file, where each key went, and why the file
    ended before its footer if it did."""

    messages: int
    passes: int
    destinations: dict[str, str]
    cut_short: str | None
    window: Window | None
    #: the log time (ns) the window's seconds count from: the recording's first message
    origin_ns: int = 0
    #: the replay was stopped (a signal) before its last pass ended
    stopped: bool = False

    @property
    def target(self) -> str:
        """The one prefix everything went onto, or the prefixes, comma separated."""
        return ", ".join(sorted({_prefix_of(d) for d in self.destinations.values()}))

    @property
    def onto(self) -> str:
        """Where it all went, as the replay says it: ``bench/*, lab/*``."""
        return ", ".join(f"{p}/*" for p in sorted({_prefix_of(d) for d in self.destinations.values()}))


def replay(
    file: str,
    endpoint: str,
    speed: float = 1.0,
    topics: str | None = None,
    *,
    commands: bool = False,
    force: bool = False,
    prefix: str | None = None,
    remaps: list[Remap] | None = None,
    start: float | None = None,
    end: float | None = None,
    loop: bool = False,
    stop: threading.Event | None = None,
) -> Replayed:
    """Republish `file` on `endpoint` at `speed` times its pace.

    `topics`: feedback (the default), commands or all; command keys need `commands` and `force`.
    `prefix` replays onto another prefix, then `remaps` apply (the first that matches a key). `start` and
    `end` (s from the recording's first message) cut a window; `loop` plays it again until `stop` is set.
    Raises ReplayRefused or ReplayError, naming why, before anything is published.
    """
    from wristctl.config import load_config
    from wristctl.controller.transport import Bus, session_config

    if not speed > 0:
        raise ScenarioError(f"--speed {speed!r}: must be positive")
    what = _selected(topics, commands)
    if what not in TOPICS:
        raise ScenarioError(f"--topics {what!r}: one of {', '.join(TOPICS)}")
    if commands and what == "feedback":
        raise ScenarioError("--commands with --topics feedback: no command would go out; drop one of them")
    if prefix is not None:
        split_topic(f"/{prefix}/{P.STATS}")  # the same rule as the recording's: one device, no wildcard
    rec = Recording(file)
    try:
        p = rec.plan
        cut = window(rec.span, start, end, file)
        keys: set[str] = set()
        if what in ("feedback", "all"):
            keys |= set(p.keys(P.FEEDBACK_KEYS))
        if what in ("commands", "all"):
            keys |= set(p.keys(P.COMMAND_KEYS))
        dest = destinations(prefix or p.prefix, keys, remaps or [])
        has_commands = bool(keys & set(P.COMMAND_KEYS))
        if has_commands and not (commands and force):
            many = "" if p.counts is None else f"{sum(p.counts.get(k, 0) for k in P.COMMAND_KEYS)} "
            onto = ", ".join(sorted({dest[k] for k in keys & set(P.COMMAND_KEYS)}))
            raise ReplayRefused(
                f"{file} holds {many}command messages ({', '.join(p.keys(P.COMMAND_KEYS))}): republished onto "
                f"{onto}, they drive whatever controller listens there. Give --commands --force to republish "
                "them; nothing was published"
            )
        if has_commands:
            _check_commands(rec, keys & set(P.COMMAND_KEYS))
        if not keys:
            raise ReplayRefused(f"{file}: no messages of {what} keys; nothing was published")
        conf = session_config(load_config().controller.zenoh, listen=[], connect=[endpoint])
        feedback = keys & set(P.FEEDBACK_KEYS)
        if feedback and not force:
            with Bus(conf) as probe:  # a session of its own: its subscriptions end with the check
                for onto in sorted({_prefix_of(dest[k]) for k in feedback}):
                    why = live(probe, onto)
                    if why is not None:
                        raise ReplayRefused(
                            f"a controller is live on {onto}: {why}. The recording's feedback "
                            f"({', '.join(sorted(k for k in feedback if _prefix_of(dest[k]) == onto))}) would "
                            "mix with its own: replay onto another prefix (--prefix NAME or --remap), or give "
                            "--force; nothing was published"
                        )
        stop = stop or threading.Event()
        n = passes = 0
        with Bus(conf) as bus:
            while not stop.is_set():
                n += _publish(bus, rec, keys, dest, speed, cut, stop)
                passes += 1
                if not loop or rec.cut_short:
                    break
        origin = rec.span[0] if rec.span else 0
        return Replayed(n, passes, dest, rec.cut_short, cut, origin_ns=origin, stopped=stop.is_set())
    finally:
        rec.close()


def _check_commands(rec: Recording, keys: set[str]) -> None:
    """ReplayRefused, naming the first, if any command message is one the controller's parser refuses."""
    for i, (_t, key, data) in enumerate(rec.messages(keys)):
        try:
            P.parse(key, data)
        except P.ProtocolError as e:
            raise ReplayRefused(
                f"{rec.path}: command {i + 1} ({key}) is not one the controller takes: {e}; nothing was published"
            ) from None


def _publish(
    bus: Any,
    rec: Recording,
    keys: set[str],
    dest: dict[str, str],
    speed: float,
    cut: Window | None,
    stop: threading.Event,
) -> int:
    """One pass over the recording (or its window), paced to its clock; ends early once `stop` is set."""
    n = 0
    t0: int | None = None
    start = time.monotonic()
    for t, key, data in rec.messages(keys):
        if cut is not None and not cut.start_ns <= t <= cut.end_ns:
            if rec.ordered and t > cut.end_ns:
                break  # in log-time order: nothing after this is inside the window
            continue
        if t0 is None:
            t0, start = t, time.monotonic()
        delay = start + (t - t0) / 1e9 / speed - time.monotonic()
        if delay > 0 and stop.wait(delay):  # pacing to the recording's clock, and a signal ends it at once
            break
        if stop.is_set():
            break
        bus.put(dest[key], bytes(data), reliable=key not in (P.SERVO_CP, P.SERVO_JP))
        n += 1
    return n


def cmd_replay(args: argparse.Namespace) -> int:
    if args.info_file is not None or args.file == "info":
        return _cmd_info(args)
    if args.json:
        raise ReplayError("--json is an option of `wristctl replay info FILE`; a replay prints one line")
    from wristctl.controller.signals import stop_on_signals

    stop = threading.Event()
    stop_on_signals(stop)
    done = replay(
        args.file,
        args.connect,
        args.speed,
        args.topics,
        commands=args.commands,
        force=args.force,
        prefix=args.prefix,
        remaps=parse_remaps(args.remap),
        start=args.start,
        end=args.end,
        loop=args.loop,
        stop=stop,
    )
    if done.messages == 0:
        where = f" between --start and --end ({done.window.seconds:.3f} s)" if done.window else ""
        print(f"{args.file}: no messages to republish{where}", flush=True)
        return 1
    cut = done.window
    part = (
        f" ({(cut.start_ns - done.origin_ns) / 1e9:.3f} to {(cut.end_ns - done.origin_ns) / 1e9:.3f} s)"
        if cut is not None and (args.start is not None or args.end is not None)
        else ""
    )
    passes = f" in {done.passes} passes" if args.loop else ""
    # the keys that went elsewhere than the others, each said (a prefix remap moves them all: none is)
    common = Counter(_prefix_of(d) for d in done.destinations.values()).most_common(1)[0][0]
    moved = {k: d for k, d in done.destinations.items() if d != P.key(common, k)}
    print(
        f"republished {done.messages} messages from {args.file}{part} onto {done.onto} at {args.speed:g}x"
        f"{passes}"
        + ("" if not moved else " (" + ", ".join(f"{k} as {d}" for k, d in sorted(moved.items())) + ")")
        + (", stopped by a signal" if done.stopped else ""),
        flush=True,
    )
    if done.cut_short:
        print(
            f"wristctl: {args.file} ends before its footer ({done.cut_short}): the messages of its whole chunks were "
            "republished, in the file's order" + (", once (--loop plays a whole file only)" if args.loop else ""),
            file=sys.stderr,
            flush=True,
        )
    return 0


def _kind(topic: str) -> str:
    try:
        _prefix, key = split_topic(topic)
    except ReplayRefused:
        return "other"
    return "command" if key in P.COMMAND_KEYS else "feedback" if key in P.FEEDBACK_KEYS else "derived"


@dataclass
class _Channel:
    topic: str
    schema: str
    encoding: str
    kind: str
    messages: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    largest_gap_ns: int = 0

    def add(self, t: int) -> None:
        if self.last_ns is not None:
            self.largest_gap_ns = max(self.largest_gap_ns, t - self.last_ns)
        self.first_ns = t if self.first_ns is None else min(self.first_ns, t)
        self.last_ns = t if self.last_ns is None else max(self.last_ns, t)
        self.messages += 1


def describe(file: str) -> dict[str, Any]:
    """What `file` holds, for ``wristctl replay info``: its channels (kind, schema, messages, first and last
    message in s from the recording's first, rate, largest gap), duration, metadata records, attachments, and
    what a replay would do with it. One streamed pass over the messages; nothing is published.

    A file without summary (cut short) is read as far as its chunks are whole, and says so.
    """
    path = Path(file)
    try:
        size = path.stat().st_size
        f: IO[bytes] = open(path, "rb")  # noqa: SIM115 (closed below)
    except OSError as e:
        raise ReplayError(f"{file}: cannot be read: {e.strerror or e}") from None
    try:
        try:
            summary: Summary | None = SeekingReader(f).get_summary()
        except _BROKEN:
            summary = None
        ordered = bool(summary is not None and summary.chunk_indexes)
        f.seek(0)
        reader: Any = SeekingReader(f) if ordered else NonSeekingReader(f)
        chans: dict[int, _Channel] = {}
        cut_short: str | None = None
        try:
            for schema, channel, message in reader.iter_messages(log_time_order=ordered):
                ch = chans.get(channel.id)
                if ch is None:
                    ch = chans[channel.id] = _Channel(
                        channel.topic,
                        schema.name if schema is not None else "(none)",
                        channel.message_encoding,
                        _kind(channel.topic),
                    )
                ch.add(message.log_time)
        except _BROKEN as e:
            if not chans and summary is None:
                raise ReplayError(f"{file}: not a readable MCAP file ({str(e) or type(e).__name__})") from None
            cut_short = str(e) or type(e).__name__
        if summary is None and cut_short is None:
            cut_short = "no summary section"
        for cid, channel in (summary.channels if summary is not None else {}).items():
            if cid not in chans:  # a channel that never got a message
                sch = summary.schemas.get(channel.schema_id) if summary is not None else None
                chans[cid] = _Channel(
                    channel.topic, sch.name if sch else "(none)", channel.message_encoding, _kind(channel.topic)
                )
        f.seek(0)
        meta_reader: Any = SeekingReader(f) if summary is not None else NonSeekingReader(f)
        metadata: dict[str, dict[str, str]] = {}
        attachments: list[dict[str, Any]] = []
        try:
            for m in meta_reader.iter_metadata():
                metadata[m.name] = dict(m.metadata)
            f.seek(0)
            meta_reader = SeekingReader(f) if summary is not None else NonSeekingReader(f)
            for a in meta_reader.iter_attachments():
                attachments.append({"name": a.name, "media_type": a.media_type, "bytes": len(a.data)})
        except _BROKEN as e:
            cut_short = cut_short or str(e) or type(e).__name__
    finally:
        f.close()
    times = [t for c in chans.values() for t in (c.first_ns, c.last_ns) if t is not None]
    t0 = min(times) if times else None
    duration = (max(times) - min(times)) / 1e9 if times else 0.0

    def rel(t: int | None) -> float | None:
        return None if t is None or t0 is None else (t - t0) / 1e9

    channels = []
    for c in sorted(chans.values(), key=lambda c: c.topic):
        span = (c.last_ns - c.first_ns) / 1e9 if c.first_ns is not None and c.last_ns is not None else 0.0
        channels.append(
            {
                "topic": c.topic,
                "kind": c.kind,
                "schema": c.schema,
                "encoding": c.encoding,
                "messages": c.messages,
                "first_s": rel(c.first_ns),
                "last_s": rel(c.last_ns),
                "rate_hz": (c.messages - 1) / span if c.messages > 1 and span > 0 else None,
                "largest_gap_s": c.largest_gap_ns / 1e9 if c.messages > 1 else None,
            }
        )
    return {
        "file": str(path),
        "bytes": size,
        "whole": cut_short is None,
        "cut_short": cut_short,
        "start": None if t0 is None else _iso(t0),
        "duration_s": duration,
        "messages": sum(c.messages for c in chans.values()),
        "channels": channels,
        "metadata": metadata,
        "attachments": attachments,
        "replay": _would(file, channels),
    }


def _iso(t_ns: int) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(t_ns / 1e9)) + f".{t_ns % 1_000_000_000 // 1_000_000:03d}Z"


def _would(file: str, channels: list[dict[str, Any]]) -> str:
    """What `wristctl replay FILE` would do with the file, or why it refuses it, in one sentence."""
    try:
        rec = Recording(file)
    except ReplayRefused as e:
        return f"refused: {e}"
    rec.close()
    fb = [c for c in channels if c["kind"] == "feedback"]
    cmd = [c for c in channels if c["kind"] == "command"]
    out = (
        f"republishes {sum(c['messages'] for c in fb)} messages of {len(fb)} feedback "
        f"key{'s' if len(fb) > 1 else ''} onto {rec.plan.prefix}/*"
        if fb
        else "has no feedback to republish"
    )
    if cmd:
        out += (
            f"; its {sum(c['messages'] for c in cmd)} command messages "
            f"({', '.join(c['topic'].rsplit('/', 1)[-1] for c in cmd)}) only with --commands --force"
        )
    return out


def print_info(info: dict[str, Any], out: IO[str] | None = None) -> None:
    """`describe`'s answer as `wristctl replay info` prints it."""
    import textwrap

    w = out or sys.stdout
    state = "a whole recording" if info["whole"] else f"CUT SHORT ({info['cut_short']}): its whole chunks are read"
    w.write(f"{info['file']}: {info['bytes'] / 1e6:.2f} MB, {state}\n")
    w.write(
        f"starts {info['start'] or '-'} (log time: receive time), lasts {info['duration_s']:.3f} s, "
        f"{info['messages']} messages on {len(info['channels'])} channels\n\n"
    )
    head = ("topic", "kind", "messages", "rate (Hz)", "first (s)", "last (s)", "largest gap (s)", "schema")
    rows = [
        (
            c["topic"],
            c["kind"],
            str(c["messages"]),
            *("-" if c[k] is None else f"{c[k]:.{d}f}" for k, d in (("rate_hz", 1), ("first_s", 3), ("last_s", 3))),
            "-" if c["largest_gap_s"] is None else f"{c['largest_gap_s']:.3f}",
            c["schema"],
        )
        for c in info["channels"]
    ]
    width = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    for r in [head, *rows]:
        w.write("  ".join(v.ljust(width[i]) if i in (0, 1, 7) else v.rjust(width[i]) for i, v in enumerate(r)).rstrip())
        w.write("\n")
    w.write("\n")
    for name, values in info["metadata"].items():
        text = ", ".join(f"{k}={v}" for k, v in values.items())
        w.write(textwrap.shorten(f"metadata {name}: {text}", 200, placeholder=" ... (--json has every value)") + "\n")
    if not info["metadata"]:
        w.write("metadata: none\n")
    if info["attachments"]:
        w.write(
            "attachments: "
            + ", ".join(f"{a['name']} ({a['media_type']}, {a['bytes']} B)" for a in info["attachments"])
            + "\n"
        )
    w.write(f"replay: {info['replay']}\n")


def _cmd_info(args: argparse.Namespace) -> int:
    if args.file != "info" or args.info_file is None:
        raise ReplayError(
            f"replay takes one FILE, and info FILE to describe one: {args.file!r} {args.info_file!r} is neither "
            "(a recording named info is ./info)"
        )
    given = [opt for opt, dest, default in _PLAY_OPTIONS if getattr(args, dest) != default]
    if given:
        raise ReplayError(f"{', '.join(given)}: options of a replay, not of `replay info FILE` (it takes --json)")
    info = describe(args.info_file)
    try:
        if args.json:
            print(json.dumps(info, indent=1))
        else:
            print_info(info)
        sys.stdout.flush()
    except BrokenPipeError:  # read by `head` or the like, which stopped reading: what it read is what it wanted
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit's flush
    return 0


#: The options of a replay that `replay info` refuses: (option, dest, default).
_PLAY_OPTIONS = (
    ("--speed", "speed", 1.0),
    ("--topics", "topics", None),
    ("--commands", "commands", False),
    ("--force", "force", False),
    ("--prefix", "prefix", None),
    ("--remap", "remap", None),
    ("--start", "start", None),
    ("--end", "end", None),
    ("--loop", "loop", False),
)


def add_arguments(rp: argparse.ArgumentParser) -> None:
    """The options of `wristctl replay` (and of `wristctl replay info FILE`)."""
    rp.description = (
        "Republish a recording's feedback (MCAP) on zenoh at its pace. `wristctl replay info FILE [--json]` "
        "describes a recording instead: its channels, counts, rates, duration, metadata and what a replay "
        "would do with it."
    )
    rp.add_argument("file", metavar="FILE", help="the recording (MCAP), or `info` followed by the recording")
    rp.add_argument("info_file", nargs="?", metavar="INFO_FILE", help="after `info`: the recording to describe")
    rp.add_argument("--json", action="store_true", help="with info: everything as JSON, every metadata value whole")
    rp.add_argument("--speed", type=float, default=1.0, help="playback speed factor")
    options.add_connect(rp)
    rp.add_argument(
        "--topics",
        choices=TOPICS,
        help="what to republish (default feedback; commands drive a running controller and need --commands --force)",
    )
    rp.add_argument(
        "--commands",
        action="store_true",
        help="republish the command keys (alone unless --topics all); they drive whatever controller listens; "
        "needs --force too",
    )
    rp.add_argument(
        "--force",
        action="store_true",
        help="publish even where a controller is live on the prefix, and (with --commands) command it",
    )
    rp.add_argument("--prefix", metavar="NAME", help="publish onto this device prefix (default: the recording's)")
    rp.add_argument(
        "--remap",
        action="append",
        metavar="FROM=TO",
        help="publish a prefix (wrist=bench), a key (measured_js=old_js) or one prefix's key elsewhere "
        "(repeatable; the first that matches applies, after --prefix)",
    )
    rp.add_argument("--start", type=float, metavar="S", help="begin S seconds after the recording's first message")
    rp.add_argument("--end", type=float, metavar="S", help="end S seconds after the recording's first message")
    rp.add_argument("--loop", action="store_true", help="play the recording (or its window) again until Ctrl-C")
    rp.set_defaults(func=cmd_replay)
