"""The controller as a running service: the fixed-rate loop on absolute deadlines, wired to zenoh.

Two threads of its own beside zenoh's: commands wait in zenoh's channels until the loop
thread polls them (`Inbox`); the loop thread ticks `ControllerCore` at
`rate_hz` on absolute deadlines (a late tick is counted, missed deadlines are skipped, never
caught up in a burst, and the tick's dt is the time that really passed); a publisher thread
encodes and sends what the core publishes, so a slow network never stalls the loop. Errors
are rate-limited per key: beyond `errors_per_second`, a summary says how many were held back.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from dataclasses import asdict
from typing import Any

import numpy as np

from wristctl.config import Config
from wristctl.controller import protocol as P
from wristctl.controller.core import ControllerCore
from wristctl.controller.inbox import SERVO, Inbox
from wristctl.controller.transport import Bus, SessionConfig
from wristctl.hal import MotorBackend
from wristctl.kinematics import WristModel

log = logging.getLogger(__name__)

_RELIABLE = (P.OPERATING_STATE, P.ERROR, P.STATS)
SERVO_RING = 1024     # servo samples kept between two ticks (older ones are overwritten): 50 ms of a 20 kHz flood
QUEUE = 10000         # state and move commands kept between two ticks (then zenoh pushes back)
PER_TICK = 128        # most samples parsed per key in one tick: a tick stays short while a backlog drains
_STOP = object()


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
        self.history = {"lateness": [], "compute": [], "latency": []}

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
    """

    def __init__(self, cfg: Config, backend: MotorBackend, model: WristModel, zenoh_config: SessionConfig,
                 prefix: str | None = None, fault_injection: bool = False, tracker=None) -> None:
        self.cfg = cfg
        self.c = cfg.controller
        self.prefix = prefix or self.c.zenoh.prefix
        self.backend = backend
        self.model = model
        self._zconf = zenoh_config
        self._out: queue.SimpleQueue = queue.SimpleQueue()
        self.core = ControllerCore(cfg, backend, model, self._enqueue, tracker=tracker, prefix=self.prefix)
        self.inbox: Inbox | None = None
        self.stats = LoopStats()
        self._stop = threading.Event()
        self._stopped = threading.Event()
        self._bus: Bus | None = None
        self._loop_thread: threading.Thread | None = None
        self._pub_thread: threading.Thread | None = None
        self.published = 0
        self.fault_injection = fault_injection

    # ------------------------------------------------------------ lifecycle
    def start(self) -> "ControllerService":
        """Open the session, declare every key, start the publisher and the loop."""
        self._bus = bus = Bus(self._zconf)
        self._pubs = {name: bus.publisher(P.key(self.prefix, name), reliable=name in _RELIABLE)
                      for name in P.FEEDBACK_KEYS}
        names = P.COMMAND_KEYS + ((P.SIM_INJECT,) if self.fault_injection else ())
        self.inbox = Inbox({name: bus.channel(P.key(self.prefix, name), SERVO_RING if name in SERVO else QUEUE,
                                              ring=name in SERVO)
                            for name in names}, self.c.max_payload_bytes, per_take=PER_TICK)
        if self.fault_injection:
            log.warning("fault injection is on: %s accepts faults for the backend", P.key(self.prefix, P.SIM_INJECT))
        info = P.encode(self.describe())
        bus.serve(P.key(self.prefix, P.CONFIG), lambda: info)
        self._pub_thread = threading.Thread(target=self._publisher, name="wristctl publisher", daemon=True)
        self._pub_thread.start()
        self._loop_thread = threading.Thread(target=self._loop, name="wristctl loop", daemon=True)
        self._loop_thread.start()
        log.info("controller up: prefix %r, model %s, %g Hz, backend %s",
                 self.prefix, self.model.name, self.c.rate_hz, type(self.backend).__name__)
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Bring the motors to rest, disable them, flush the last messages and close the session."""
        self._stop.set()
        if self._loop_thread is not None:
            self._loop_thread.join(timeout)
        self._out.put(_STOP)
        if self._pub_thread is not None:
            self._pub_thread.join(timeout)
        if self._bus is not None:
            self._bus.close()
            self._bus = None
        self._stopped.set()
        log.info("controller stopped")

    def __enter__(self) -> "ControllerService":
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
            "geometry": {"l0": w.geometry.l0, "r": w.geometry.r, "wire_diameter": w.geometry.wire_diameter,
                         "wire_angles": list(w.geometry.wire_angles), "h": w.geometry.h},
            "joint_limits": {"dl_max": list(w.limits.dl_max)},
            "motion_limits": {k: list(v) for k, v in asdict(self.c.motion).items()},
            "backend": type(self.backend).__name__,
        }

    # ---------------------------------------------------------------- loop
    def _loop(self) -> None:
        period = 1.0 / self.c.rate_hz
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
        while True:
            delay = deadline - clock()
            if delay > 0:
                time.sleep(delay)
            now = clock()
            lateness = now - deadline
            if lateness > self.c.late_tick_s:
                st.late_ticks += 1
            dt = now - prev
            prev = now
            t0 = time.perf_counter()
            try:
                if self._stop.is_set():
                    if stopping_since is None:
                        stopping_since = now
                        core.begin_shutdown(now)
                    core.tick(now, dt, [])
                    if core.at_rest() or now - stopping_since > 3.0:
                        core.finish_shutdown(now)
                        break
                else:
                    core.tick(now, dt, inbox.take())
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
            deadline += period
            if now > deadline:  # missed deadlines are skipped, not caught up
                missed = math.floor((now - deadline) / period) + 1
                st.skipped += missed
                deadline += missed * period
            if now >= next_stats:
                next_stats += 1.0 / self.c.stats_rate_hz
                self._publish_stats(now)

    def _publish_stats(self, now: float) -> None:
        st, times = self.stats, self.core.times
        window = sum(st.periods)
        us = 1e6
        self._enqueue(P.STATS, {
            "stamp": time.time(),
            "rate_hz": len(st.periods) / window if window > 0 else 0.0,
            "period_p50_us": _pct(st.periods, 50) * us,
            "period_p99_us": _pct(st.periods, 99) * us,
            "late_ticks": st.late_ticks,
            "skipped_deadlines": st.skipped,
            "ticks": st.ticks,
            "tick_compute_p50_us": _pct(st.compute, 50) * us,
            "tick_compute_p99_us": _pct(st.compute, 99) * us,
            "ik_p50_us": _pct(times.ik, 50) * us,
            "command_latency_p50_us": _pct(times.latency, 50) * us,
            "command_latency_p99_us": _pct(times.latency, 99) * us,
            "commands_received": self.inbox.received if self.inbox else 0,
            "servo_replaced": self.inbox.replaced if self.inbox else 0,
            "plans_refused": self.core.smoother.refused,
        })
        st.reset_window()
        if st.history is not None:
            st.history["latency"].extend(times.latency)
        times.ik.clear()
        times.latency.clear()

    # ------------------------------------------------------------ publisher
    def _enqueue(self, name: str, message: dict) -> None:
        self._out.put((name, message))

    def _publisher(self) -> None:
        limit = self.c.errors_per_second
        window_start = time.monotonic()
        sent: dict[str, int] = {}
        held: dict[str, int] = {}
        while True:
            try:
                item = self._out.get(timeout=0.2)
            except queue.Empty:
                item = None
            now = time.monotonic()
            if now - window_start >= 1.0:
                self._report_held(held, "in the last second (flood); each of those commands was rejected or altered as above")
                sent.clear()
                window_start = now
            if item is None:
                continue
            if item is _STOP:
                self._report_held(held, "(flood)")
                return
            name, message = item
            if name == P.ERROR:
                k = message["key"]
                if sent.get(k, 0) >= limit:
                    held[k] = held.get(k, 0) + 1
                    continue
                sent[k] = sent.get(k, 0) + 1
            self._send(name, message)

    def _report_held(self, held: dict[str, int], why: str) -> None:
        """One summary per key of the errors the rate limit held back, with their count; then forget them."""
        for k, n in held.items():
            self._send(P.ERROR, {"stamp": time.time(), "key": k, "message": f"{n} more error(s) on {k} held back {why}"})
        held.clear()

    def _send(self, name: str, message: dict) -> None:
        try:
            self._pubs[name].put(P.encode(message))
            self.published += 1
        except ValueError as e:  # a non-finite number: must never reach the wire
            log.error("not published on %s: %s (%r)", name, e, message)
        except Exception as e:  # the session is closing
            log.debug("publish on %s failed: %s", name, e)
