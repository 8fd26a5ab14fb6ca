"""The controller as a running service: the fixed-rate loop on absolute deadlines, wired to zenoh.

Three threads of its own beside zenoh's: commands wait in zenoh's channels until the loop
thread polls them (`Inbox`); the loop thread ticks `ControllerCore` at
`rate_hz` on absolute deadlines (a late tick is counted, missed deadlines are skipped, never
caught up in a burst, and the tick's dt is the time that really passed); two publisher threads
encode and send what the core publishes, so a slow network never stalls the loop: one for the
streams (measured_*, setpoint_*: dropping puts, and under a backlog only the newest message of
each is sent) and one for the reliable keys (operating_state, error, stats: blocking puts). A
subscriber that stops reading can make a blocking put wait, but only on the reliable thread
and on the reliable keys' own zenoh priority, so the streams to everyone else go on; after
`BLOCK_TIMEOUT_S` zenoh closes that subscriber's link and the reliable keys go on too.
Errors are rate-limited per key: beyond `errors_per_second`, a summary says how many were held
back.

Memory the command channels can hold: zenoh refuses every message larger than `max_message`
(the smallest power of two >= max_payload_bytes + 1 KiB, so 8 KiB for 4096-byte payloads)
before it is copied, the links' batches and receive buffers are that size too, and a payload
between max_payload_bytes and that is handed to the inbox as `Oversized`, never copied. A
sample waiting in a channel keeps at most two receive buffers alive (a message split across
two batches) plus zenoh's own record of it, about 2 KiB: `sample_bound = 2 * max_message +
2 KiB` (18 KiB). Every channel gets `capacity = CHANNEL_MEMORY // (channels * sample_bound)`
samples: 16 MiB / (6 * 18 KiB) = 151 each with fault injection's channel, 182 without, so all
of them together never hold more than 16 MiB however they are flooded.
"""

from __future__ import annotations

import gc
import logging
import math
import os
import queue
import threading
import time
from dataclasses import asdict
from typing import Any

import numpy as np

from wristctl import compiled
from wristctl.config import Config
from wristctl.controller import protocol as P
from wristctl.controller.core import ControllerCore
from wristctl.controller.feedback import Tracker
from wristctl.controller.inbox import RINGS, Inbox
from wristctl.controller.realtime import (
    MIN_SLEEP_FRACTION,
    ZENOH_OFFSET,
    RaisedThreads,
    RealtimeSettings,
    RealtimeStatus,
    enter_helper_realtime,
    enter_realtime,
    raise_python_threads,
)
from wristctl.controller.transport import Bus, SessionConfig, limit_session
from wristctl.hal import MotorBackend
from wristctl.kinematics import WristModel

log = logging.getLogger(__name__)

_RELIABLE = (P.OPERATING_STATE, P.ERROR, P.STATS)
CHANNEL_MEMORY = 16 * 2**20  # what all command channels together may hold (bytes; see the module docstring)
SAMPLE_OVERHEAD = 2048  # zenoh's record of one waiting sample, beside its buffers (bytes, measured ~1.3 KiB)
PER_TICK = 128  # most samples parsed per key in one tick: a tick stays short while a backlog drains
BLOCK_TIMEOUT_S = 0.1  # a reliable put waits this long on a subscriber that stopped reading, then
# zenoh closes that subscriber's link (zenoh's default: 5 s)
DROP_TIMEOUT_S = 0.0002  # a stream put waits this long on a full queue before it is dropped (default 1 ms)
_SANE_S = 86400.0  # a measured duration beyond a day is no measurement (a stamp from elsewhere)
HELPER_NICE = 5  # zenoh's threads and the publishers run this much nicer than the loop
_STOP = object()


def max_message(max_payload_bytes: int) -> int:
    """The largest zenoh message the controller receives: the smallest power of two >= payload + 1 KiB."""
    return 1 << (int(max_payload_bytes) + 1024 - 1).bit_length()


def channel_capacity(max_payload_bytes: int, channels: int) -> int:
    """Samples each command channel holds, so that all `channels` together hold at most CHANNEL_MEMORY."""
    bound = 2 * max_message(max_payload_bytes) + SAMPLE_OVERHEAD
    return max(8, CHANNEL_MEMORY // (channels * bound))


class ErrorLimiter:
    """At most `per_second` error messages per key in each one-second window; the rest are held back and
    counted, and one summary per key says how many, when the window ends (or at `flush`): nothing is
    dropped in silence.

    Parameters
    ----------
    per_second : int
        Errors admitted per key and window.
    """

    WHY = "in the last second (flood); each of those commands was rejected or altered as above"

    def __init__(self, per_second: int) -> None:
        self.per_second = per_second
        self._window_start: float | None = None
        self._sent: dict[str, int] = {}
        self._held: dict[str, int] = {}

    def admit(self, key: str) -> bool:
        """Whether an error on `key` may go out now (else it is counted as held back)."""
        if self._sent.get(key, 0) >= self.per_second:
            self._held[key] = self._held.get(key, 0) + 1
            return False
        self._sent[key] = self._sent.get(key, 0) + 1
        return True

    def tick(self, now: float, stamp: float) -> list[dict[str, Any]]:
        """At monotonic time `now`: when a window has ended, its summaries (stamped `stamp`), and a new window."""
        if self._window_start is None:
            self._window_start = now
        if now - self._window_start < 1.0:
            return []
        self._window_start = now
        self._sent.clear()
        return self._summaries(stamp, self.WHY)

    def flush(self, stamp: float) -> list[dict[str, Any]]:
        """The summaries of what is held back now (at shutdown)."""
        return self._summaries(stamp, "(flood)")

    def _summaries(self, stamp: float, why: str) -> list[dict[str, Any]]:
        out = [
            {"stamp": stamp, "key": k, "message": f"{n} more error(s) on {k} held back {why}"}
            for k, n in self._held.items()
        ]
        self._held.clear()
        return out


class LoopStats:
    """Figures of the loop over one stats window; with `keep_history`, every tick's figures are kept (benchmarks)."""

    def __init__(self) -> None:
        self.periods: list[float] = []
        self.compute: list[float] = []
        self.late_ticks = 0
        self.skipped = 0
        self.ticks = 0
        self.history: dict[str, list[float]] | None = None

    def keep_history(self) -> None:
        # per tick: lateness (s), compute (s), commands taken, its loop time (s); per command: latency (s)
        self.history = {"lateness": [], "compute": [], "commands": [], "t": [], "latency": []}

    def reset_window(self) -> None:
        self.periods.clear()
        self.compute.clear()


def _pct(values: list[float], p: float) -> float:
    return float(np.percentile(values, p)) if values else 0.0


class ControllerService:
    """The running controller (see the module docstring).

    Parameters
    ----------
    cfg : Config
        Configuration (its controller.rate_hz is the loop rate).
    backend : MotorBackend
        The motors.
    model : WristModel
        The kinematic model.
    zenoh_config : SessionConfig
        The session configuration (see `controller.transport.session_config`).
    prefix : str
        The device prefix of every key.
    demote_helpers : bool
        Run zenoh's threads and the publishers HELPER_NICE below the loop (`wristctl run` does; an
        embedding program may not want the thread that starts the service lowered).
    realtime : RealtimeSettings, optional
        Real-time operation of the loop thread (default: controller.toml's [realtime]); what was
        granted is `realtime_status`, logged, and carried by `stats`.
    """

    def __init__(
        self,
        cfg: Config,
        backend: MotorBackend,
        model: WristModel,
        zenoh_config: SessionConfig,
        prefix: str | None = None,
        fault_injection: bool = False,
        tracker: Tracker | None = None,
        realtime: RealtimeSettings | None = None,
        demote_helpers: bool = False,
    ) -> None:
        self.cfg = cfg
        self.c = cfg.controller
        self.prefix = prefix or self.c.zenoh.prefix
        self.backend = backend
        self.model = model
        self._zconf = zenoh_config
        self._streams: queue.SimpleQueue[Any] = queue.SimpleQueue()  # a list of (name, message), or _STOP
        self._reliable: queue.SimpleQueue[Any] = queue.SimpleQueue()  # a list of (name, message), or _STOP
        # what the loop's thread publishes during a tick, handed over when the tick is done (see _enqueue)
        self._tick_streams: list[tuple[str, dict[str, Any]]] = []
        self._tick_reliable: list[tuple[str, dict[str, Any]]] = []
        self._loop_ident: int | None = None
        self.core = ControllerCore(cfg, backend, model, self._enqueue, tracker=tracker, prefix=self.prefix)
        self.inbox: Inbox | None = None
        self.stats = LoopStats()
        self._stop = threading.Event()
        self._stopped = threading.Event()
        self._bus: Bus | None = None
        self._loop_thread: threading.Thread | None = None
        self._pub_threads: list[threading.Thread] = []
        self.published = 0
        self.fault_injection = fault_injection
        self._said: set[str] = set()  # figures already logged as unusable (once each)
        self._limiter = ErrorLimiter(self.c.errors_per_second)  # used on the loop's thread only
        self._go = threading.Event()  # the session is open (or failed): the loop may start
        self.demote_helpers = demote_helpers
        rt = self.c.realtime
        self.realtime = realtime or RealtimeSettings(rt.enabled, rt.priority, rt.lock_memory, rt.cpus)
        self.realtime_status = RealtimeStatus(requested=self.realtime.enabled)  # what the loop thread was granted
        self._loop_ready = threading.Event()
        self._raised = RaisedThreads()  # the program's own threads raised with the loop (put back at stop)

    # ------------------------------------------------------------ lifecycle
    def start(self) -> ControllerService:
        """Open the session, declare every key, start the publisher and the loop.

        The loop thread is made first. With `demote_helpers` or real-time operation, the session is
        opened and the publishers started from a thread of their own, which first lowers its
        priority by HELPER_NICE (or enters SCHED_FIFO ZENOH_OFFSET below the loop), so that
        zenoh's threads and the publishers, which inherit it, run below the loop; the calling
        thread's own priority is left as it was.
        """
        self._loop_thread = threading.Thread(target=self._loop, name="wristctl loop", daemon=True)
        self._loop_thread.start()
        try:
            if self.realtime.enabled or self.demote_helpers:
                self._open_in_thread()
            else:
                self._open()
        finally:
            self._go.set()
        self._loop_ready.wait(5.0)  # the loop has asked for its scheduling: realtime_status says what it got
        if self.realtime_status.fifo and self._loop_thread is not None:
            self._raised = raise_python_threads(self.realtime, exclude=[self._loop_thread])
            if self._raised.refused:
                log.warning(
                    "threads left at the normal policy (SCHED_FIFO refused): %s", ", ".join(self._raised.refused)
                )
        log.info(
            "controller up: prefix %r, model %s, %g Hz, backend %s",
            self.prefix,
            self.model.name,
            self.c.rate_hz,
            type(self.backend).__name__,
        )
        built = compiled.status()
        (log.info if built.compiled else log.warning)("the loop's modules: %s", built.describe())
        return self

    def _open_in_thread(self) -> None:
        """`_open` from a thread HELPER_NICE nicer than the caller (`demote_helpers`) and under SCHED_FIFO
        ZENOH_OFFSET below the loop (real-time operation), so that the threads zenoh and `_open` start
        inherit it (see controller.realtime); its exception, if any, is raised here."""
        failure: list[BaseException] = []

        def run() -> None:
            if self.demote_helpers:
                try:  # lowering one's own priority is always permitted
                    os.setpriority(os.PRIO_PROCESS, 0, os.getpriority(os.PRIO_PROCESS, 0) + HELPER_NICE)
                except OSError as e:
                    log.warning("could not lower the priority of zenoh's threads and the publishers: %s", e)
            if self.realtime.enabled and not enter_helper_realtime(self.realtime, ZENOH_OFFSET):
                log.warning("zenoh's threads run at the normal policy (SCHED_FIFO refused for them)")
            try:
                self._open()
            except BaseException as e:  # re-raised on the calling thread
                failure.append(e)

        th = threading.Thread(target=run, name="wristctl zenoh opener", daemon=True)
        th.start()
        th.join()
        if failure:
            raise failure[0]

    def _open(self) -> None:
        limit_session(
            self._zconf,
            max_message_bytes=max_message(self.c.max_payload_bytes),
            block_timeout_s=BLOCK_TIMEOUT_S,
            drop_timeout_s=DROP_TIMEOUT_S,
        )
        self._bus = bus = Bus(self._zconf)
        self._pubs = {
            name: bus.publisher(P.key(self.prefix, name), reliable=name in _RELIABLE) for name in P.FEEDBACK_KEYS
        }
        names = P.COMMAND_KEYS + ((P.SIM_INJECT,) if self.fault_injection else ())
        capacity = channel_capacity(self.c.max_payload_bytes, len(names))
        self.inbox = Inbox(
            {
                name: bus.channel(
                    P.key(self.prefix, name), capacity, ring=name in RINGS, max_bytes=self.c.max_payload_bytes
                )
                for name in names
            },
            self.c.max_payload_bytes,
            per_take=PER_TICK,
            budget_s=self.c.parse_budget_s,
            ring_capacity=capacity,
        )
        if self.fault_injection:
            log.warning("fault injection is on: %s accepts faults for the backend", P.key(self.prefix, P.SIM_INJECT))
        info = P.encode(self.describe())
        bus.serve(P.key(self.prefix, P.CONFIG), lambda: info)
        self._pub_threads = [
            threading.Thread(target=self._stream_publisher, name="wristctl stream publisher", daemon=True),
            threading.Thread(target=self._reliable_publisher, name="wristctl reliable publisher", daemon=True),
        ]
        for th in self._pub_threads:
            th.start()

    @property
    def bus(self) -> Bus | None:
        """The zenoh session while the service runs (None before `start` and after `stop`)."""
        return self._bus

    def stop(self, timeout: float = 5.0) -> None:
        """Bring the motors to rest, disable them, flush the last messages and close the session."""
        self._stop.set()
        if self._loop_thread is not None:
            self._loop_thread.join(timeout)
        self._summaries(self._limiter.flush(time.time()))  # what the rate limit still holds back
        self._streams.put(_STOP)
        self._reliable.put(_STOP)
        for th in self._pub_threads:
            th.join(timeout)
        if self._bus is not None:
            self._bus.close()
            self._bus = None
        self._raised.restore()
        self._stopped.set()
        log.info("controller stopped")

    def __enter__(self) -> ControllerService:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def describe(self) -> dict[str, Any]:
        """The `config` queryable's answer."""
        w = self.cfg.wrist
        return {
            "protocol_version": P.PROTOCOL_VERSION,
            "prefix": self.prefix,
            "model": self.model.name,
            "rate_hz": self.c.rate_hz,
            "feedback_rate_hz": self.c.feedback_rate_hz,
            "command_timeout_s": self.c.command_timeout_s,
            **P.wrist_description(w),
            "motion_limits": {k: list(v) for k, v in asdict(self.c.motion).items()},
            "backend": type(self.backend).__name__,
        }

    # ---------------------------------------------------------------- loop
    def _loop(self) -> None:
        self._loop_ident = threading.get_ident()
        try:
            self._run_loop()
        finally:
            self._loop_ident = None
            self._hand_over()

    def _run_loop(self) -> None:
        self.realtime_status = enter_realtime(self.realtime)
        self._loop_ready.set()
        self._go.wait()
        if self.inbox is None:  # the session could not be opened: start() raises
            return
        # what start-up left for the collector, collected once before the first tick; then everything alive
        # (the model, the session, the modules) is kept out of its sight, so that a full collection, when the
        # tick's allocations trigger one, walks only what was made since instead of the whole heap
        gc.collect()
        gc.freeze()
        fifo = self.realtime_status.fifo
        period = 1.0 / self.c.rate_hz
        min_sleep = MIN_SLEEP_FRACTION * period
        core, st = self.core, self.stats
        inbox = self.inbox
        assert inbox is not None
        clock = time.monotonic
        start = clock()
        core.backend.read(start, 0.0)
        prev = start
        deadline = start + period
        next_stats = start + 1.0 / self.c.stats_rate_hz
        stopping_since: float | None = None
        taken: list[Any] = []
        while True:
            delay = deadline - clock()
            if delay > 0:
                time.sleep(delay)
            elif fifo:  # a real-time loop that overruns still leaves the machine a share of each period
                time.sleep(min_sleep)
            now = clock()
            lateness = now - deadline
            if lateness > self.c.late_tick_s:
                st.late_ticks += 1
            dt = now - prev
            prev = now
            t0 = time.perf_counter()
            try:
                if self._stop.is_set():
                    taken = []
                    if stopping_since is None:
                        stopping_since = now
                        core.begin_shutdown(now)
                    core.tick(now, dt, [])
                    if core.at_rest() or now - stopping_since > 3.0:
                        core.finish_shutdown(now)
                        break
                else:
                    taken = inbox.take()
                    core.tick(now, dt, taken)
            except Exception as e:  # the loop must survive anything a tick raises
                log.exception("tick failed")
                core.internal_error(f"internal error in the control loop: {e!r}")
            compute = time.perf_counter() - t0
            st.compute.append(compute)
            st.periods.append(dt)
            st.ticks += 1
            if st.history is not None:
                st.history["lateness"].append(lateness)
                st.history["compute"].append(compute)
                st.history["commands"].append(float(len(taken)))
                st.history["t"].append(now)
            deadline += period
            if now > deadline:  # missed deadlines are skipped, not caught up
                missed = math.floor((now - deadline) / period) + 1
                st.skipped += missed
                deadline += missed * period
            self._summaries(self._limiter.tick(now, time.time()))
            if now >= next_stats:
                next_stats += 1.0 / self.c.stats_rate_hz
                self._publish_stats(now)
            self._hand_over()

    def _publish_stats(self, now: float) -> None:
        st, times = self.stats, self.core.times
        window = sum(st.periods)
        us = 1e6
        ik = self._sane(times.ik, "ik")
        latency = self._sane(times.latency, "command_latency")
        figures = {
            "stamp": time.time(),
            "rate_hz": len(st.periods) / window if window > 0 else 0.0,
            "period_p50_us": _pct(st.periods, 50) * us,
            "period_p99_us": _pct(st.periods, 99) * us,
            "late_ticks": st.late_ticks,
            "skipped_deadlines": st.skipped,
            "ticks": st.ticks,
            "tick_compute_p50_us": _pct(st.compute, 50) * us,
            "tick_compute_p99_us": _pct(st.compute, 99) * us,
            "ik_p50_us": _pct(ik, 50) * us,
            "command_latency_p50_us": _pct(latency, 50) * us,
            "command_latency_p99_us": _pct(latency, 99) * us,
            "commands_received": self.inbox.received if self.inbox else 0,
            "servo_replaced": self.inbox.replaced if self.inbox else 0,
            "servo_backlog_ticks": self.inbox.backlog_ticks if self.inbox else 0,
            "plans_refused": self.core.smoother.refused,
            **self.core.tip_stats(),
            **self.realtime_status.as_stats(),
            "compiled": compiled.status().compiled,
        }
        for k, v in figures.items():  # whatever went into a figure, the message is published
            if isinstance(v, float) and not math.isfinite(v):
                self._say_once(k, f"stats figure {k} was {v!r}: published as 0")
                figures[k] = 0.0
        self._enqueue(P.STATS, figures)
        st.reset_window()
        if st.history is not None:
            st.history["latency"].extend(latency)
        times.ik.clear()
        times.latency.clear()

    def _sane(self, values: list[float], what: str) -> list[float]:
        """The measured durations (s) that can be: finite and within a day (the rest is logged once)."""
        ok = [v for v in values if math.isfinite(v) and -_SANE_S <= v <= _SANE_S]
        if len(ok) != len(values):
            bad = next(v for v in values if not (math.isfinite(v) and -_SANE_S <= v <= _SANE_S))
            self._say_once(what, f"{len(values) - len(ok)} {what} sample(s) left out of stats, e.g. {bad!r} s")
        return ok

    def _say_once(self, what: str, message: str) -> None:
        if what not in self._said:
            self._said.add(what)
            log.warning("%s (said once)", message)

    # ------------------------------------------------------------ publisher
    def _enqueue(self, name: str, message: dict[str, Any]) -> None:
        """Hand a message to its publisher. Errors beyond the rate limit are only counted here, so a flood
        of bad commands costs the publisher (and the interpreter) nothing.

        On the loop's thread the messages of a tick are collected and handed over together when the tick
        is done (`_hand_over`): a publisher woken in the middle of a tick would take the interpreter's
        lock from the loop to encode; woken after it, it encodes while the loop sleeps."""
        if name == P.ERROR and not self._limiter.admit(message["key"]):
            return
        self._enqueue_admitted(name, message)

    def _hand_over(self) -> None:
        """Give the publishers what the loop's thread published since the last hand-over, in its order."""
        if self._tick_streams:
            self._streams.put(self._tick_streams)
            self._tick_streams = []
        if self._tick_reliable:
            self._reliable.put(self._tick_reliable)
            self._tick_reliable = []

    def _summaries(self, messages: list[dict[str, Any]]) -> None:
        for m in messages:
            self._enqueue_admitted(P.ERROR, m)

    def _enqueue_admitted(self, name: str, message: dict[str, Any]) -> None:
        """`_enqueue` past the rate limiter (its own summaries, and what it admitted)."""
        reliable = name in _RELIABLE
        if threading.get_ident() == self._loop_ident:
            (self._tick_reliable if reliable else self._tick_streams).append((name, message))
        else:
            (self._reliable if reliable else self._streams).put([(name, message)])

    def _stream_publisher(self) -> None:
        """Sends the streams; when it has fallen behind, only the newest message of each stream."""
        enter_helper_realtime(self.realtime)  # below the loop, but never preempted while holding the GIL
        q = self._streams
        while True:
            items = [q.get()]
            while True:  # whatever else is waiting: a backlog is coalesced, newest wins
                try:
                    items.append(q.get_nowait())
                except queue.Empty:
                    break
            newest: dict[str, dict[str, Any]] = {}
            stop = False
            for item in items:
                if item is _STOP:
                    stop = True
                    continue
                for name, message in item:
                    newest.pop(name, None)
                    newest[name] = message
            for name, message in newest.items():
                self._send(name, message)
            if stop:
                return

    def _reliable_publisher(self) -> None:
        """Sends operating_state, error and stats in order (errors already rate-limited by `_enqueue`)."""
        enter_helper_realtime(self.realtime)  # below the loop, but never preempted while holding the GIL
        while True:
            item = self._reliable.get()
            if item is _STOP:
                return
            for name, message in item:
                self._send(name, message)

    def _send(self, name: str, message: dict[str, Any]) -> None:
        try:
            self._pubs[name].put(P.encode(message))
            self.published += 1
        except ValueError as e:  # a non-finite number: must never reach the wire
            log.error("not published on %s: %s (%r)", name, e, message)
        except Exception as e:  # the session is closing
            log.debug("publish on %s failed: %s", name, e)
