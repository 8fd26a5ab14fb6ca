"""The teleoperation stream: `TeleopRunner` drives the wrist from a master device through `MasterMapping`.

Any device (`teleop.device`) hands its samples to `TeleopRunner.push` from its own thread; the
runner drains them into the mapping (`teleop.mapping`) at each tick, streams the mapping's goals to
the controller at ``[teleop] rate_hz`` and publishes each change on ``{source}/teleop_status``.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from wristctl.config.controller import TeleopConfig, ZenohSettings
from wristctl.controller import protocol as P
from wristctl.controller.client import WristClient
from wristctl.controller.transport import Bus, session_config
from wristctl.teleop.mapping import MasterMapping, Step, TeleopState

log = logging.getLogger(__name__)

#: Keys under a master's prefix (docs/protocol.md, "Master devices").
MASTER_MEASURED_CP = "measured_cp"
MASTER_OPERATOR_PRESENT = "operator_present"
MASTER_CLUTCH = "clutch"
TELEOP_STATUS = "teleop_status"

#: A controller whose operating_state is older than this counts as silent (it publishes at 1 Hz).
STATE_STALE_S = 3.0


def master_session(settings: ZenohSettings, connect: Sequence[str], listen: Sequence[str] | None = None) -> Bus:
    """A session for master keys, connected to `connect` and listening on `listen` (default: an
    ephemeral loopback port, so that peers it meets through the controller can reach it directly;
    a fixed endpoint there and ``--master-connect`` on the other side do not depend on that)."""
    return Bus(
        session_config(
            settings, mode="peer", listen=list(listen) if listen else ["tcp/127.0.0.1:0"], connect=list(connect)
        )
    )


def controller_ready(st: dict[str, Any] | None, age: float) -> tuple[bool, str]:
    """Whether servo commands are accepted now, from the newest operating_state, and why not."""
    if st is None:
        return False, "no operating_state from the controller yet"
    if age > STATE_STALE_S:
        return False, f"controller silent for {age:.1f} s"
    if st["state"] != "ENABLED" or not st["is_homed"] or st["is_busy"]:
        return False, f"state {st['state']}, homed {st['is_homed']}, busy {st['is_busy']}"
    return True, ""


def _deg(r: Sequence[float]) -> str:
    return "[" + ", ".join(f"{x:.6g}" for x in r) + "]"


def _state_key(st: dict[str, Any]) -> tuple[Any, ...]:
    return st["state"], st["is_homed"], st["is_busy"], st["fault"]


class TeleopRunner:
    """Streams `MasterMapping`'s goals to a controller at the configured rate; reports on `status_key`.

    Inputs arrive through `push(kind, value, wall_stamp)` from any thread (a zenoh callback, a
    device reader): "orientation", "rate", "present", "clutch". The loop (`run`) drains them into
    the mapping at each tick, so the mapping itself is only ever touched by one thread.
    """

    def __init__(
        self,
        client: WristClient,
        mapping: MasterMapping,
        cfg: TeleopConfig,
        status: Callable[[dict[str, Any]], None] | None = None,
        source: str = "master",
        log_events: bool = True,
    ) -> None:
        self.client = client
        self.mapping = mapping
        self.period = 1.0 / cfg.rate_hz
        self.status = status
        self.source = source
        self.log_events = log_events
        self._lock = threading.Lock()
        self._pending: list[tuple[str, Any, float, float | None]] = []
        self._master_wall: float | None = None
        self.stop_event = threading.Event()
        self.ready = threading.Event()  # set once the controller first accepts a stream (a replay starts then)
        self.sent = 0
        self.events: list[tuple[float, str, str]] = []  # (monotonic, state, message)
        self._state_seen: tuple[Any, ...] | None = None
        self._state_changed_stamp = -math.inf
        self.refused = 0  # master samples refused (unreadable, or refused by the mapping), all told
        self._refused_new = 0  # ... since they were last said
        self._refused_last = ""
        self._refused_said = -math.inf

    def push(self, kind: str, value: Any, wall: float | None = None) -> None:
        with self._lock:
            self._pending.append((kind, value, time.monotonic(), wall))

    def _drain(self) -> None:
        with self._lock:
            pending, self._pending = self._pending, []
        m = self.mapping
        for kind, value, t, wall in pending:
            try:
                if kind == "refused":
                    self._refuse(str(value))
                elif kind == "orientation":
                    stamp = wall if wall is not None else time.time() - (time.monotonic() - t)
                    m.master(t, value, sampled=stamp)
                    self._master_wall = stamp
                elif kind == "rate":
                    m.rate(t, value)
                elif kind == "present":
                    m.operator_present(t, value)
                elif kind == "clutch":
                    m.clutch(t, value)
            except ValueError as e:
                self._refuse(f"{kind}: {e}")

    def _refuse(self, why: str) -> None:
        self.refused += 1
        self._refused_new += 1
        self._refused_last = why

    def _say_refused(self, now: float) -> None:
        """The samples refused since the last time, said at most once a second (a flood costs one line)."""
        if self._refused_new and now - self._refused_said >= 1.0:
            n, self._refused_new, self._refused_said = self._refused_new, 0, now
            self.report(self.mapping.state, f"{n} master sample(s) refused, the last: {self._refused_last}")

    def _feedback(self, now: float) -> None:
        c, m = self.client, self.mapping
        st = c.latest(P.OPERATING_STATE)
        ok, why = controller_ready(st.value if st else None, st.age if st else 0.0)
        mc = c.latest(P.MEASURED_CP)
        if st is not None and (key := _state_key(st.value)) != self._state_seen:
            self._state_seen, self._state_changed_stamp = key, float(st.value["stamp"])
        # the clutch must not engage on a measurement older than the state change that made the
        # controller ready (the states and the streams travel on different priorities: right after
        # a homing, the newest measured_cp here may still be from before it)
        if ok and (mc is None or float(mc.value["stamp"]) < self._state_changed_stamp):
            ok, why = False, "waiting for a measurement newer than the controller's state change"
        m.controller_ready(now, ok, why)
        if ok:
            self.ready.set()
        if mc is not None:
            # where the wrist is, in the space its goals are met in: the tracked tip once tip feedback closes
            # the loop on it (the controller then drives the tracked tip to the goal), else the model's
            stats = c.latest(P.STATS)
            closed = stats is not None and stats.value.get("tip_feedback") == "closed"
            m.wrist(now, mc.value["direction"] if closed else mc.value.get("model_direction") or mc.value["direction"])
        sc = c.latest(P.SETPOINT_CP)
        if sc is not None:
            m.saturated(now, bool(sc.value.get("saturated")))

    def tick(self, now: float) -> Step:
        """One step of the stream at monotonic time `now` (`run` calls it on absolute deadlines)."""
        self._drain()
        self._say_refused(now)
        self._feedback(now)
        step = self.mapping.step(now)
        if step.goal is not None:
            if step.stamp is not None and self._master_wall is not None and not self.mapping.rate_mode:
                stamp = self._master_wall
            else:
                stamp = time.time()
            self.client.servo_cp(theta=step.goal[0], phi=step.goal[1], stamp=stamp)
            self.sent += 1
        for e in step.events:
            self.report(step.state, e)
        return step

    def report(self, state: TeleopState, message: str) -> None:
        self.events.append((time.monotonic(), state.value, message))
        if self.log_events:
            log.info("%s: %s: %s", self.source, state.value, message)
        if self.status is not None:
            msg = {
                "stamp": time.time(),
                "source": self.source,
                "state": state.value,
                "message": message,
                "saturated": self.mapping.is_saturated,
                "scale": self.mapping.scale,
                # the frame the master's motion is mapped in (deg): master to camera, camera to the wrist's base
                "camera": {
                    "registration_deg": list(self.mapping.cfg.camera.registration_deg),
                    "mount_deg": list(self.mapping.cfg.camera.mount_deg),
                },
            }
            if state is TeleopState.FOLLOWING:
                msg["master_at_engage"], msg["wrist_at_engage"] = self.mapping.engaged_at
            self.status(msg)

    def run(self, seconds: float | None = None) -> None:
        """Tick on absolute deadlines until `stop_event` is set (or for `seconds`)."""
        start = time.monotonic()
        cam = self.mapping.cfg.camera
        frame = (
            "the master taken as aligned with the wrist's base"
            if not any(cam.registration_deg) and not any(cam.mount_deg)
            else f"in the camera's frame: registration {_deg(cam.registration_deg)} deg, mount {_deg(cam.mount_deg)} deg"
        )
        self.report(
            self.mapping.state,
            f"started: waiting for {'the clutch' if self.mapping.has_clutch else 'the wrist'} "
            f"(scale {self.mapping.scale:g}, {1.0 / self.period:g} Hz, {frame})",
        )
        k = 0
        while not self.stop_event.is_set():
            due = start + k * self.period
            now = time.monotonic()
            if seconds is not None and now - start > seconds:
                break
            if due > now:
                if self.stop_event.wait(due - now):
                    break
            elif now - due > self.period:  # late: skip the missed deadlines, never catch up in a burst
                k = int((now - start) / self.period)
            self.tick(time.monotonic())
            k += 1
