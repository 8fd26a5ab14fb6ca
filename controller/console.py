"""`wristctl console`: the web console of one wrist, served to a browser on this machine.

A local HTTP server (aiohttp; bound to 127.0.0.1 unless told otherwise) that joins the zenoh
network as a client of the controller through `WristClient`, so that with ``--secrets`` it is
the operator or a monitor of the secured profile. The page (``console_static/``, the project's
own HTML, CSS and JavaScript: nothing is fetched from anywhere else) shows the operating state,
live plots (theta and phi commanded against measured, q1 and q2 against the joint limits, the
tracking error, the loop rate and late ticks), a 3D view of the four wires and the end disk at
the measured pose with the commanded direction as an arrow, the built-in scenarios and the
error log. An operator's page also has the state buttons, a jog pad and a 2D target picker
(``move_cp`` or a ``servo_cp`` stream) and a run button for each scenario; a monitor's page
has no controls, and its console refuses commands with 403.

Data reach the page over one WebSocket per browser at `PUSH_HZ`: each message carries the
newest values of every key, the scene, and the plot samples and log entries that browser has
not had yet (from bounded rings). The page answers each message it has applied with "ack",
and a browser is sent a frame only while fewer than `MAX_INFLIGHT` are unanswered: a page
that falls behind gets fewer frames, each the newest, never a backlog queued in the sockets.
Every browser is served by its own task: a slow one waits on its own socket and holds up no
one else. The scene is `scenarios.scene.scene_update` (the one the recordings and
the Foxglove live view draw), at the pose the controller measures: the model's, or the
twin's tip seen by its tracker under ``--plant twin``.

HTTP API (JSON bodies; a bad request is answered 4xx with ``{"error": "..."}`` naming what was
wrong): ``GET /api/info``; ``POST /api/command`` ``{"command": "enable"}``; ``POST /api/move_cp``
and ``POST /api/servo_cp`` ``{"theta": rad, "phi": rad}`` or ``{"direction": [x, y, z]}``
(a servo target is streamed at `SERVO_HZ` while the page renews it within `SERVO_LEASE_S`);
``POST /api/servo_cp/stop``; ``POST /api/scenarios/NAME/run``; ``GET /reports/RUN/``. Refusals
by the controller come back on its ``error`` key and appear in the page's log.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import contextlib
import functools
import html
import json
import logging
import math
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from wristctl.config import WristctlError, load_config
from wristctl.controller import options
from wristctl.controller import protocol as P
from wristctl.controller.client import ERRORS_KEPT, ClientError, WristClient, angle_between
from wristctl.controller.signals import stop_on_signals

log = logging.getLogger(__name__)

STATIC_DIR = Path(__file__).resolve().with_name("console_static")
DEFAULT_PORT = 8750
#: Messages a second to each browser.
PUSH_HZ = 25.0
#: Rate of the servo_cp stream the console sends for a page.
SERVO_HZ = 100.0
#: A servo target is streamed only while the page renewed it within this long.
SERVO_LEASE_S = 1.0
#: Plot samples kept for a browser that (re)connects or falls behind: 5 s of 200 Hz feedback.
ROWS_KEPT = 1000
#: Once-a-second loop figures kept (2 minutes).
LOOP_KEPT = 120
#: Log entries kept; entries of one source beyond LOG_PER_SECOND in a second are counted, then summarised.
LOG_KEPT = 200
LOG_PER_SECOND = 5
#: The report files a browser shows as text (Python's mimetypes knows none of .md, and .csv as a download).
_TEXT_TYPES = {
    ".md": "text/plain; charset=utf-8",
    ".csv": "text/plain; charset=utf-8",
    ".log": "text/plain; charset=utf-8",
}
#: Largest request body (bytes) and most browsers at once.
MAX_BODY = 4096
MAX_BROWSERS = 16
#: Frames sent to a page before it says it applied them: beyond, it is sent nothing until it does (then the newest).
MAX_INFLIGHT = 2
#: With all MAX_BROWSERS slots taken, a page that has applied no frame for this long (s) while frames waited for
#: it gives its slot to a new one: a stuck or silent socket holds no page out.
STALE_S = 5.0
#: Points of each disk face drawn.
DISK_SEGMENTS = 24
USERS = ("operator", "monitor")


class RequestError(Exception):
    """A request the console refuses: its HTTP status and what was wrong."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.message = message


class Ring:
    """The newest `size` items, each with a running index; thread-safe."""

    def __init__(self, size: int) -> None:
        self._items: collections.deque[tuple[int, Any]] = collections.deque(maxlen=size)
        self._next = 0
        self._lock = threading.Lock()

    def append(self, item: Any) -> None:
        with self._lock:
            self._items.append((self._next, item))
            self._next += 1

    def since(self, index: int) -> tuple[list[Any], int]:
        """The items from `index` on that are still kept, and the index to ask from next time."""
        with self._lock:
            nxt = self._next
            if index >= nxt:
                return [], nxt
            return [it for i, it in self._items if i >= index], nxt

    @property
    def next_index(self) -> int:
        with self._lock:
            return self._next


class LogBook:
    """The log the pages show: state changes, the controller's errors and the console's own notes, rate-limited
    per source (at most `per_second` a second each; the rest counted and summarised in one entry)."""

    def __init__(self, per_second: int = LOG_PER_SECOND, kept: int = LOG_KEPT) -> None:
        self.ring = Ring(kept)
        self.per_second = per_second
        self._lock = threading.Lock()
        self._window: dict[str, tuple[float, int, int]] = {}  # source -> (window start, shown, suppressed)

    def add(self, level: str, source: str, text: str, stamp: float | None = None) -> None:
        now = time.monotonic()
        summary = None
        with self._lock:
            start, shown, suppressed = self._window.get(source, (now, 0, 0))
            if now - start >= 1.0:
                if suppressed:
                    summary = suppressed
                start, shown, suppressed = now, 0, 0
            if shown < self.per_second:
                shown += 1
                show = True
            else:
                suppressed += 1
                show = False
            self._window[source] = (start, shown, suppressed)
        if summary:
            self._summary(source, summary)
        if show:
            self.ring.append(
                {"t": time.time() if stamp is None else stamp, "level": level, "source": source, "text": text}
            )

    def flush(self) -> None:
        """Summarise what was held back in windows that have ended."""
        now = time.monotonic()
        done = []
        with self._lock:
            for source, (start, _shown, suppressed) in list(self._window.items()):
                if now - start >= 1.0:
                    del self._window[source]
                    if suppressed:
                        done.append((source, suppressed))
        for source, n in done:
            self._summary(source, n)

    def _summary(self, source: str, n: int) -> None:
        self.ring.append(
            {
                "t": time.time(),
                "level": "warning",
                "source": source,
                "text": f"{n} more message(s) from {source} within one second not shown (at most {self.per_second} a second)",
            }
        )


def _deg(x: Any) -> float:
    return round(math.degrees(float(x)), 4)


def _r(x: Any, digits: int = 5) -> float:
    return round(float(x), digits)


class Telemetry:
    """What the controller says, as the pages need it: fed on zenoh's threads by `on_message`."""

    def __init__(self, book: LogBook) -> None:
        self.book = book
        self.rows = Ring(ROWS_KEPT)
        self.loop = Ring(LOOP_KEPT)
        self._lock = threading.Lock()
        self.latest: dict[str, dict[str, Any]] = {}
        self.received: dict[str, float] = {}
        self._state_key: tuple[Any, ...] | None = None
        self._late: tuple[int, int] | None = None
        # operating_state messages that did not allow motion (not ENABLED, or not homed): a stream that saw
        # this count change was interrupted, even if the newest state is ready again by the time it looks
        self.interruptions = 0

    def on_message(self, name: str, msg: dict[str, Any], received: float) -> None:
        # a message without the fields shown adds nothing; the other keys go on
        with contextlib.suppress(KeyError, TypeError, ValueError, IndexError, ZeroDivisionError):
            self._feed(name, msg, received)

    def _feed(self, name: str, msg: dict[str, Any], received: float) -> None:
        with self._lock:
            self.latest[name] = msg
            self.received[name] = received
            if name == P.SETPOINT_CP:
                row = self._row(msg)
                if row is not None:
                    self.rows.append(row)
            elif name == P.STATS:
                late, skipped = int(msg.get("late_ticks", 0)), int(msg.get("skipped_deadlines", 0))
                prev = self._late
                self._late = (late, skipped)
                if prev is not None and late >= prev[0] and skipped >= prev[1]:
                    dl, ds = late - prev[0], skipped - prev[1]
                else:
                    dl, ds = 0, 0
                self.loop.append([_r(msg["stamp"], 3), _r(msg.get("rate_hz", 0.0), 2), dl, ds])
        if name == P.OPERATING_STATE:
            if msg["state"] != "ENABLED" or not msg["is_homed"]:
                self.interruptions += 1
            key = (msg["state"], msg["is_homed"], msg["is_busy"], msg.get("fault"))
            if key != self._state_key:
                self._state_key = key
                text = msg["state"] + (", homed" if msg["is_homed"] else ", not homed")
                text += ", busy" if msg["is_busy"] else ""
                text += f": {msg['fault']}" if msg.get("fault") else ""
                self.book.add("error" if msg["state"] == "FAULT" else "info", "state", text, float(msg["stamp"]))
        elif name == P.ERROR:
            self.book.add("warning", str(msg.get("key", "error")), str(msg.get("message", "")), float(msg["stamp"]))

    def _row(self, goal: dict[str, Any]) -> list[float] | None:
        """One plot sample at a setpoint_cp (the last of a feedback tick's four messages)."""
        m, js, sp = self.latest.get(P.MEASURED_CP), self.latest.get(P.MEASURED_JS), self.latest.get(P.SETPOINT_JS)
        if m is None or js is None:
            return None
        q = js["position"]
        qs = sp["position"] if sp is not None else [math.nan, math.nan]
        err = math.degrees(angle_between(m["direction"], goal["direction"]))
        return [
            _r(goal["stamp"], 4),
            _deg(goal["theta"]),
            _deg(goal["phi"]),
            _deg(m["theta"]),
            _deg(m["phi"]),
            _r(q[0]),
            _r(q[1]),
            _r(qs[0]) if math.isfinite(qs[0]) else None,  # type: ignore[list-item]
            _r(qs[1]) if math.isfinite(qs[1]) else None,  # type: ignore[list-item]
            round(err, 4),
        ]

    def snapshot(self) -> tuple[dict[str, dict[str, Any]], dict[str, float]]:
        with self._lock:
            return dict(self.latest), dict(self.received)


_CIRCLE = np.array([(math.cos(a), math.sin(a)) for a in np.linspace(0.0, 2 * math.pi, DISK_SEGMENTS, endpoint=False)])


def compact_scene(scene: dict[str, Any]) -> dict[str, Any]:
    """What the page draws of a foxglove.SceneUpdate of `scenarios.scene`: the wires as polylines with
    their colours, the two disks as rings (bottom and top faces), the commanded direction as an arrow."""
    from wristctl.scenarios.scene import rotation

    out: dict[str, Any] = {"wires": [], "disks": [], "arrow": None}
    for e in scene["entities"]:
        if e["id"] == "wires":
            for line in e["lines"]:
                out["wires"].append(
                    {
                        "points": [[p["x"], p["y"], p["z"]] for p in line["points"]],
                        "color": _css(line["color"]),
                        "width": line["thickness"],
                    }
                )
        elif e["id"] == "disks":
            for cyl in e["cylinders"]:
                o, pos = cyl["pose"]["orientation"], cyl["pose"]["position"]
                R = np.array(rotation((o["w"], o["x"], o["y"], o["z"])))
                centre = np.array((pos["x"], pos["y"], pos["z"]))
                ring = (cyl["size"]["x"] / 2) * _CIRCLE @ R[:, :2].T
                half = (cyl["size"]["z"] / 2) * R[:, 2]
                faces = [np.round(centre + side + ring, 4).tolist() for side in (-half, half)]
                out["disks"].append({"faces": faces, "color": _css(cyl["color"])})
        elif e["id"] == "goal":
            line = e["lines"][0]
            a, b = line["points"][0], line["points"][-1]
            out["arrow"] = {
                "from": [a["x"], a["y"], a["z"]],
                "to": [b["x"], b["y"], b["z"]],
                "color": _css(line["color"]),
            }
    return out


def _css(c: dict[str, float]) -> str:
    return f"rgba({round(c['r'] * 255)},{round(c['g'] * 255)},{round(c['b'] * 255)},{c.get('a', 1.0):g})"


@dataclass
class ScenarioRun:
    """One scenario run started from the console."""

    id: str
    name: str
    folder: Path
    state: str = "running"  # running | done | failed
    started: float = field(default_factory=time.time)
    error: str | None = None
    files: list[str] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)

    def public(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "name": self.name,
            "state": self.state,
            "started": self.started,
            "error": self.error,
            "report": f"/reports/{self.id}/" if self.state == "done" else None,
            "summary": self.summary,
        }


#: The addresses that bind the console to this machine only, and the names a request may give for them.
_LOOPBACK = ("127.0.0.1", "localhost", "::1")
_LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")


def _same_origin(request: Any) -> None:
    """Refuse a browser request from a page of another origin (a request without Origin is no browser's)."""
    origins = request.headers.getall("Origin", [])
    own = f"{request.scheme}://{request.host}"  # a browser writes its origin in lower case, exactly so
    if any(o != own for o in origins):
        raise RequestError(403, f"a request from another origin ({', '.join(origins)[:200]}) is refused")


def _number(body: dict[str, Any], key: str, low: float, high: float) -> float:
    v = body[key]
    if isinstance(v, P.BigInt):
        raise RequestError(400, f"{key}: an integer of {v.digits} digits is outside [{low:g}, {high:g}]")
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise RequestError(400, f"{key}: must be a number (radians), not {type(v).__name__}")
    x = float(v)
    if not math.isfinite(x) or not low <= x <= high:
        raise RequestError(400, f"{key}: {v!r} is outside [{low:g}, {high:g}]")
    return x


def parse_goal(body: Any) -> dict[str, Any]:
    """A move_cp / servo_cp target of a request: {"theta", "phi"} in rad or {"direction": [x, y, z]}."""
    if not isinstance(body, dict):
        raise RequestError(400, f"the body must be a JSON object, not {type(body).__name__}")
    keys = set(body)
    if keys == {"theta", "phi"}:
        return {"theta": _number(body, "theta", 0.0, math.pi), "phi": _number(body, "phi", -P.PHI_MAX, P.PHI_MAX)}
    if keys == {"direction"}:
        d = body["direction"]
        if (
            not isinstance(d, list)
            or len(d) != 3
            or any(isinstance(x, bool) or not isinstance(x, int | float) for x in d)
        ):
            raise RequestError(400, "direction: must be a list of three numbers")
        v = [float(x) for x in d]
        n = math.hypot(*v)
        if not math.isfinite(n) or n <= 0.0:
            raise RequestError(400, f"direction: {d!r} has no finite, non-zero length")
        theta = math.acos(max(-1.0, min(1.0, v[2] / n)))
        return {"theta": theta, "phi": math.atan2(v[1], v[0])}
    unknown = sorted(keys - {"theta", "phi", "direction"})
    if unknown:
        raise RequestError(400, f"unknown field(s) {', '.join(unknown)}: give theta and phi (rad), or direction")
    raise RequestError(
        400, f"give theta and phi (rad), or direction [x, y, z]; got {', '.join(sorted(keys)) or 'nothing'}"
    )


@dataclass(eq=False)  # one per socket, kept in a set by identity
class _Browser:
    """One page's WebSocket: the last frame sent to it, and the frames it has not yet said it applied."""

    seen: int = -1
    inflight: int = 0
    sent: int = 0
    acked: float = field(default_factory=time.monotonic)  # when it last applied a frame (or connected)
    evicted: bool = False

    def stale(self, now: float) -> bool:
        return self.inflight >= MAX_INFLIGHT and now - self.acked > STALE_S


class ConsoleServer:
    """The console: a WristClient, the web server on its own asyncio thread, the servo stream; `close` stops all.

    Parameters
    ----------
    connect : str
        The controller's zenoh endpoint.
    prefix : str, optional
        Device prefix (default controller.toml's, wrist).
    host, port : str, int
        Where the web server listens (port 0: any free one; `port` tells which after `start`).
    secrets : str, optional
        The secured profile's folder; `user` is then the principal (operator, or monitor).
    user : str
        "operator" (controls) or "monitor" (no controls; commands refused with 403).
    reports : path
        Where the scenario runs started from the page write their reports.
    """

    def __init__(
        self,
        connect: str = options.DEFAULT_ENDPOINT,
        prefix: str | None = None,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        secrets: str | None = None,
        user: str = "operator",
        reports: Path | str = Path("reports") / "console",
        allow_insecure_permissions: bool = False,
    ) -> None:
        if user not in USERS:
            raise WristctlError(f"console: --user {user!r}: must be one of {', '.join(USERS)}")
        self.connect = connect
        self.prefix = prefix or load_config().controller.zenoh.prefix
        self.host = host
        self.port = port
        self.secrets = secrets
        self.user = user
        self.reports = Path(reports)
        self.allow_insecure_permissions = allow_insecure_permissions
        self.book = LogBook()
        self.telemetry = Telemetry(self.book)
        self.answer: dict[str, Any] | None = None
        self._geometry: Any = None
        self._stop = threading.Event()
        self._servo_lock = threading.Lock()
        self._servo_target: tuple[float, float] | None = None
        self._servo_until = 0.0
        self._servo_dropped: tuple[tuple[float, float], str] | None = None  # a target the controller's state ended
        self._servo_status: dict[str, Any] = {"streaming": False, "target": None, "why": "off"}
        self._servo_wake = threading.Event()
        self.runs: dict[str, ScenarioRun] = {}
        self._runs_lock = threading.Lock()
        self._scenarios: list[dict[str, Any]] | None = None
        self._threads: list[threading.Thread] = []
        self._loop: asyncio.AbstractEventLoop | None = None
        self._runner: Any = None
        self._cond: asyncio.Condition | None = None
        self._frame_json = "null"
        self._version = 0
        self._pages: set[_Browser] = set()  # the pages connected (their WebSockets)
        self.frames_built = 0
        self._scene_key: tuple[Any, ...] | None = None
        self._scene: dict[str, Any] | None = None
        self.client: WristClient | None = None

    # ------------------------------------------------------------------ life
    def start(self) -> ConsoleServer:
        from wristctl.controller.recorder import local_answer
        from wristctl.scenarios.scene import SceneGeometry

        self._geometry = SceneGeometry.from_answer(local_answer())
        try:
            self.client = WristClient(
                connect=[self.connect],
                prefix=self.prefix,
                on_message=self.telemetry.on_message,
                secrets=self.secrets,
                principal=None if self.user == "operator" or self.secrets is None else "monitor",
                allow_insecure_permissions=self.allow_insecure_permissions,
                keep_errors=ERRORS_KEPT,  # a console runs for days
            )
        except Exception as e:  # zenoh refuses the configuration or the session
            raise WristctlError(f"console: cannot join zenoh at {self.connect}: {e}") from None
        ready = threading.Event()
        failure: list[BaseException] = []
        web_thread = threading.Thread(target=self._serve, args=(ready, failure), name="console web", daemon=True)
        web_thread.start()
        ready.wait(30.0)
        if failure or not ready.is_set():
            self._stop.set()
            self.client.close()
            why = failure[0] if failure else "the web server did not start within 30 s"
            raise WristctlError(f"console: cannot serve on {self.host}:{self.port}: {why}")
        self._threads.append(web_thread)
        for target, name in ((self._servo_loop, "console servo"), (self._configure_loop, "console config")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        return self

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    def close(self) -> None:
        self._stop.set()
        self._servo_wake.set()
        if self._loop is not None and self._loop.is_running():
            fut = asyncio.run_coroutine_threadsafe(self._shutdown(), self._loop)
            try:
                fut.result(10.0)
            except Exception as e:  # already stopping
                log.debug("console: shutdown: %r", e)
        for t in self._threads:
            t.join(10.0)
        if self.client is not None:
            self.client.close()

    def __enter__(self) -> ConsoleServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------ controller
    def _configure_loop(self) -> None:
        """Ask the controller for its configuration until it answers (the geometry of the scene, the limits)."""
        from wristctl.scenarios.scene import SceneGeometry

        assert self.client is not None
        warned = False
        while not self._stop.is_set():
            try:
                answer = self.client.config(1.0)
            except ClientError as e:
                if "refusing" in str(e) or "error" in str(e):
                    self.book.add("error", "console", str(e))
                elif not warned:
                    warned = True
                    self.book.add(
                        "warning", "console", f"no controller answers on {self.prefix}/config at {self.connect} yet"
                    )
                self._stop.wait(1.0)
                continue
            self.answer = answer
            try:
                self._geometry = SceneGeometry.from_answer(answer)
            except (KeyError, TypeError, ValueError) as e:
                self.book.add("error", "console", f"the controller's config answer lacks the geometry ({e!r})")
            self.book.add("info", "console", f"connected to {self.prefix} at {self.connect} as {self.user}")
            return

    def _ready(self, latest: dict[str, dict[str, Any]], streaming: bool) -> str | None:
        """None when the controller accepts a servo stream now, else why not."""
        st = latest.get(P.OPERATING_STATE)
        if st is None:
            return "no operating_state from the controller yet"
        if st.get("state") != "ENABLED":
            return f"state is {st.get('state')}"
        if not st.get("is_homed"):
            return "not homed"
        if st.get("is_busy") and not streaming:
            return "busy (a move or homing runs)"
        return None

    def _servo_loop(self) -> None:
        """Stream the page's servo target at SERVO_HZ on absolute deadlines, while its lease lasts and the
        controller is ready; a lapsed lease stops the stream (the controller's watchdog then holds the wrist)."""
        assert self.client is not None
        period = 1.0 / SERVO_HZ
        nxt = time.monotonic()
        streaming = False
        mark = 0  # the telemetry's interruptions when the stream started
        while not self._stop.is_set():
            with self._servo_lock:
                target, until = self._servo_target, self._servo_until
            now = time.monotonic()
            why: str | None
            if target is None:
                why = "off"
            elif now >= until:
                why = "the page stopped renewing the target"
            elif self._running() is not None:
                why = "a scenario is running"
            else:
                why = self._ready(self.telemetry.snapshot()[0], streaming)
                if why is None and streaming and self.telemetry.interruptions != mark:
                    why = "the controller left ENABLED and homed meanwhile"
            if why is None and target is not None:
                self.client.servo_cp(theta=target[0], phi=target[1])
            if streaming != (why is None):
                streaming = why is None
                mark = self.telemetry.interruptions
                if not streaming and target is not None and now < until:
                    # ended by the controller's state (or a scenario), not by the page: the target is dropped,
                    # and only a new one starts a stream again; the page's renewals of this one are refused
                    with self._servo_lock:
                        if self._servo_target == target:
                            self._servo_target, self._servo_until = None, 0.0
                            self._servo_dropped = (target, why or "")
                    why = f"{why}: the target is dropped; pick one again to stream"
                    target = None
                self.book.add(
                    "info", "console", "servo_cp stream started" if streaming else f"servo_cp stream stopped: {why}"
                )
            self._servo_status = {
                "streaming": streaming,
                "target": [_deg(target[0]), _deg(target[1])] if target is not None else None,
                "why": why,
            }
            if target is None or now >= until:
                self._servo_wake.clear()
                self._servo_wake.wait(0.25)
                nxt = time.monotonic()
                continue
            nxt += period
            if nxt < time.monotonic():
                nxt = time.monotonic() + period  # deadlines missed are skipped, never caught up in a burst
            self._stop.wait(max(0.0, nxt - time.monotonic()))

    def set_servo(self, goal: dict[str, Any] | None) -> None:
        """Stream `goal` while it is renewed (None: stop). RequestError 409 for the renewal of a target whose
        stream the controller's state ended: the wrist must not set off again by itself once it is ready."""
        with self._servo_lock:
            if goal is None:
                self._servo_target, self._servo_until = None, 0.0
            else:
                target = (goal["theta"], goal["phi"])
                if self._servo_dropped is not None and self._servo_dropped[0] == target:
                    raise RequestError(
                        409,
                        f"the servo stream to this target stopped ({self._servo_dropped[1]}): pick a target again",
                    )
                self._servo_dropped = None
                self._servo_target = target
                self._servo_until = time.monotonic() + SERVO_LEASE_S
        self._servo_wake.set()

    # ------------------------------------------------------------- scenarios
    def scenarios(self) -> list[dict[str, Any]]:
        if self._scenarios is None:
            from wristctl.scenarios import builtin_names, load_scenario

            out = []
            for name in builtin_names():
                s = load_scenario(name)
                out.append({"name": name, "description": s.description, "duration_s": round(s.duration, 2)})
            self._scenarios = out
        return self._scenarios

    def _running(self) -> ScenarioRun | None:
        with self._runs_lock:
            return next((r for r in self.runs.values() if r.state == "running"), None)

    def run_scenario(self, name: str) -> ScenarioRun:
        if name not in {s["name"] for s in self.scenarios()}:
            raise RequestError(
                404, f"no built-in scenario {name!r}; there are {', '.join(s['name'] for s in self.scenarios())}"
            )
        with self._runs_lock:
            busy = next((r for r in self.runs.values() if r.state == "running"), None)
            if busy is not None:
                raise RequestError(409, f"scenario {busy.name} is running: one at a time")
            run_id = time.strftime("%Y%m%d-%H%M%S") + f"-{name}"
            k = 2
            while run_id in self.runs:
                run_id = time.strftime("%Y%m%d-%H%M%S") + f"-{name}-{k}"
                k += 1
            run = ScenarioRun(run_id, name, self.reports / run_id)
            self.runs[run_id] = run
        self.set_servo(None)
        self.book.add("info", "scenario", f"{name}: started (report in {run.folder})")
        th = threading.Thread(target=self._run_scenario, args=(run,), name=f"scenario {name}", daemon=True)
        self._threads.append(th)  # joined by `close`, which stops the stream first: none is cut off at exit
        th.start()
        return run

    def _run_scenario(self, run: ScenarioRun) -> None:
        try:
            from wristctl.controller.scenario_runner import run_scenario

            metrics = run_scenario(
                run.name,
                self.connect,
                self.prefix,
                report=run.folder,
                progress=False,
                start_if_missing=False,
                secrets=self.secrets,
                stop=self._stop,
            )
            tr = metrics.get("tracking", {})
            run.summary = {k: tr.get(k) for k in ("rms_deg", "p99_deg", "max_deg", "lag_ms")}
            run.files = [str(f) for f in metrics.get("files", [])]
            run.state = "done"
            self.book.add(
                "info",
                "scenario",
                f"{run.name}: done, tracking {tr.get('rms_deg', float('nan')):.3f} deg RMS, "
                f"{tr.get('max_deg', float('nan')):.2f} deg max",
            )
        except Exception as e:  # a refusal, a controller gone, a bad report folder: said on the page
            run.error = f"{type(e).__name__}: {e}"
            run.state = "failed"
            self.book.add("error", "scenario", f"{run.name}: failed: {run.error}")

    # ---------------------------------------------------------------- frames
    def build_frame(self) -> dict[str, Any]:
        """The newest of everything a page shows (the rows and the log go with each browser's own cursor)."""
        from wristctl.scenarios.scene import scene_update

        latest, received = self.telemetry.snapshot()
        now = time.monotonic()
        st = latest.get(P.OPERATING_STATE)
        m, g, js, sj = (latest.get(k) for k in (P.MEASURED_CP, P.SETPOINT_CP, P.MEASURED_JS, P.SETPOINT_JS))
        stats = latest.get(P.STATS)
        frame: dict[str, Any] = {
            "t": time.time(),
            "connected": st is not None and now - received.get(P.OPERATING_STATE, -math.inf) < 3.0,
            "state": st,
            "measured_cp": None,
            "setpoint_cp": None,
            "measured_js": None,
            "setpoint_js": None,
            "stats": None,
            "scene": None,
            "servo": self._servo_status,
            "runs": [r.public() for r in list(self.runs.values())[-10:]],
        }
        if m is not None:
            frame["measured_cp"] = {
                "stamp": m.get("stamp"),
                "theta": _deg(m["theta"]),
                "phi": _deg(m["phi"]),
                "source": m.get("source", "model"),
                "age": round(now - received[P.MEASURED_CP], 3),
            }
        if g is not None:
            frame["setpoint_cp"] = {
                "theta": _deg(g["theta"]),
                "phi": _deg(g["phi"]),
                "saturated": bool(g.get("saturated")),
            }
            if m is not None:
                frame["error_deg"] = round(math.degrees(angle_between(m["direction"], g["direction"])), 4)
        if js is not None:
            frame["measured_js"] = {"position": [_r(x) for x in js["position"]]}
        if sj is not None:
            frame["setpoint_js"] = {"position": [_r(x) for x in sj["position"]]}
        if stats is not None:
            frame["stats"] = {
                k: stats.get(k)
                for k in ("rate_hz", "late_ticks", "skipped_deadlines", "period_p99_us", "tick_compute_p50_us", "mode")
            }
        if m is not None and self._geometry is not None:
            # the same pose and goal draw the same scene: a wrist at rest costs nothing here
            key = (
                self._geometry,
                tuple(m.get("position", ())),
                tuple(m.get("orientation", ())),
                tuple(g.get("direction", ())) if g else None,
                bool(g.get("saturated")) if g else None,
            )
            if key != self._scene_key:
                try:
                    self._scene = compact_scene(scene_update(self._geometry, m, g))
                except (KeyError, TypeError, ValueError, IndexError, ZeroDivisionError):
                    self._scene = None
                self._scene_key = key
            frame["scene"] = self._scene
        return frame

    # ------------------------------------------------------------------- web
    def _serve(self, ready: threading.Event, failure: list[BaseException]) -> None:
        loop = asyncio.new_event_loop()
        asyncio.set_event_loop(loop)
        self._loop = loop
        try:
            loop.run_until_complete(self._start_web())
        except BaseException as e:  # the port is taken, or the address is not ours
            failure.append(e)
            ready.set()
            loop.close()
            return
        ready.set()
        try:
            loop.run_forever()
        finally:
            loop.close()

    async def _start_web(self) -> None:
        from aiohttp import web

        self._cond = asyncio.Condition()
        app = web.Application(client_max_size=MAX_BODY, middlewares=[self._errors])
        app.router.add_get("/", self._index)
        app.router.add_static("/static/", STATIC_DIR, append_version=False)
        app.router.add_get("/api/info", self._info)
        app.router.add_get("/ws", self._ws)
        app.router.add_post("/api/command", self._command)
        app.router.add_post("/api/move_cp", self._move)
        app.router.add_post("/api/servo_cp", self._servo)
        app.router.add_post("/api/servo_cp/stop", self._servo_stop)
        app.router.add_post("/api/scenarios/{name}/run", self._scenario_run)
        app.router.add_get("/api/scenarios", self._scenario_list)
        app.router.add_get("/reports/{run}/", self._report)
        app.router.add_get("/reports/{run}/{file}", self._report_file)
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        server = getattr(site, "_server", None)
        if server is not None and server.sockets:
            self.port = int(server.sockets[0].getsockname()[1])
        self._push_task = asyncio.get_running_loop().create_task(self._push())

    async def _shutdown(self) -> None:
        assert self._cond is not None
        async with self._cond:
            self._cond.notify_all()
        self._push_task.cancel()
        if self._runner is not None:
            await self._runner.cleanup()
        asyncio.get_running_loop().call_soon(asyncio.get_running_loop().stop)

    async def _push(self) -> None:
        """Build the frame at PUSH_HZ on absolute deadlines (while a browser is connected) and wake the browsers."""
        assert self._cond is not None
        loop = asyncio.get_running_loop()
        period = 1.0 / PUSH_HZ
        nxt = loop.time()
        while not self._stop.is_set():
            nxt += period
            if nxt < loop.time():
                nxt = loop.time() + period
            await asyncio.sleep(max(0.0, nxt - loop.time()))
            self.book.flush()
            if not self._pages:
                continue
            try:
                frame = json.dumps(self.build_frame(), separators=(",", ":"), allow_nan=False)
            except Exception as e:  # e.g. a non-finite number in what the controller said: this frame is skipped
                log.warning("console: a frame could not be built: %r", e, exc_info=self.frames_built == 0)
                self.book.add("error", "console", f"a frame could not be built: {e!r}")
                continue
            self.frames_built += 1
            async with self._cond:
                self._frame_json = frame
                self._version += 1
                self._cond.notify_all()

    async def _index(self, request: Any) -> Any:
        from aiohttp import web

        page = (STATIC_DIR / "index.html").read_text(encoding="utf-8")
        if self.user != "operator":  # a monitor's page has no controls at all, not hidden ones
            page = re.sub(r"<!--operator-->.*?<!--/operator-->", "", page, flags=re.S)
        page = page.replace("{{role}}", html.escape(self.user)).replace("{{prefix}}", html.escape(self.prefix))
        return web.Response(text=page, content_type="text/html", headers=_HEADERS)

    async def _info(self, request: Any) -> Any:
        from importlib.metadata import PackageNotFoundError, version

        from aiohttp import web

        try:
            ours = version("wristctl")
        except PackageNotFoundError:
            ours = "unknown (not installed)"
        limits = (self.answer or {}).get("joint_limits", {}).get("dl_max")
        if limits is None and self._geometry is not None:
            limits = list(self._geometry.dl_max)
        return web.json_response(
            {
                "prefix": self.prefix,
                "connect": self.connect,
                "user": self.user,
                "secured": self.secrets is not None,
                "version": ours,
                "controller": self.answer,
                "dl_max": limits,
                "push_hz": PUSH_HZ,
                "servo_hz": SERVO_HZ,
                "servo_lease_s": SERVO_LEASE_S,
                "commands": list(P.STATE_COMMANDS) if self.user == "operator" else [],
                "scenarios": self.scenarios(),
            }
        )

    async def _ws(self, request: Any) -> Any:
        from aiohttp import WSMsgType, web

        assert self._cond is not None
        cond = self._cond
        if len(self._pages) >= MAX_BROWSERS:
            now = time.monotonic()
            stale = [b for b in self._pages if b.stale(now) and not b.evicted]
            if not stale:
                raise RequestError(503, f"{MAX_BROWSERS} browsers are connected already")
            oldest = min(stale, key=lambda b: b.acked)
            oldest.evicted = True  # its own task closes its socket
            self._pages.discard(oldest)
            self.book.add(
                "warning",
                "console",
                f"a page that applied no frame for {now - oldest.acked:.0f} s gave its slot to a new one",
            )
            async with cond:
                cond.notify_all()
        ws = web.WebSocketResponse(heartbeat=10.0, max_msg_size=MAX_BODY)
        browser = _Browser()
        self._pages.add(browser)
        try:
            await ws.prepare(request)
        except BaseException:
            self._pages.discard(browser)
            raise

        async def read() -> None:
            # control frames (close, pong) are handled while receiving; "ack" says the page has applied a frame
            async for msg in ws:
                if msg.type in (WSMsgType.ERROR, WSMsgType.CLOSE):
                    break
                if msg.type == WSMsgType.TEXT and msg.data == "ack":
                    async with cond:
                        browser.inflight = max(0, browser.inflight - 1)
                        browser.acked = time.monotonic()
                        cond.notify_all()

        reader = asyncio.get_running_loop().create_task(read())
        rows, loop_i, log_i = max(0, self.telemetry.rows.next_index - ROWS_KEPT), 0, 0
        try:
            while not ws.closed and not reader.done() and not self._stop.is_set():
                async with cond:
                    await cond.wait_for(functools.partial(self._news, browser, reader))
                    browser.seen, frame = self._version, self._frame_json
                    browser.inflight += 1
                if self._stop.is_set() or reader.done() or browser.evicted:
                    break
                new_rows, rows = self.telemetry.rows.since(rows)
                new_loop, loop_i = self.telemetry.loop.since(loop_i)
                new_log, log_i = self.book.ring.since(log_i)
                text = (
                    '{"frame":'
                    + frame
                    + ',"rows":'
                    + json.dumps(new_rows, separators=(",", ":"))
                    + ',"loop":'
                    + json.dumps(new_loop, separators=(",", ":"))
                    + ',"log":'
                    + json.dumps(new_log, separators=(",", ":"), default=str)
                    + "}"
                )
                browser.sent += 1
                await ws.send_str(text)  # waits only on this browser's own socket when it reads slowly
        except (ConnectionError, RuntimeError, asyncio.CancelledError):
            pass  # the browser went away
        finally:
            self._pages.discard(browser)
            reader.cancel()
            if not ws.closed:
                await ws.close()
        return ws

    def _news(self, browser: _Browser, reader: asyncio.Task[None]) -> bool:
        """Whether there is something to do for a browser: a frame newer than its last one while it has applied
        all but MAX_INFLIGHT of those sent (a slow page gets fewer frames, each the newest, never a backlog in
        the sockets), a stop, or its socket closed."""
        fresh = self._version != browser.seen and browser.inflight < MAX_INFLIGHT
        return fresh or self._stop.is_set() or reader.done() or browser.evicted

    def _operator(self) -> WristClient:
        if self.user != "operator":
            raise RequestError(403, "this console joined as monitor: it may watch, not command")
        assert self.client is not None
        return self.client

    async def _body(self, request: Any) -> Any:
        ctype = request.content_type
        if ctype != "application/json":
            raise RequestError(415, f"the body must be JSON (Content-Type: application/json), not {ctype or 'none'}")
        raw = await request.read()
        try:
            return P.load_json(raw)
        except P.ProtocolError as e:
            raise RequestError(400, f"the body: {e}") from None

    async def _command(self, request: Any) -> Any:
        from aiohttp import web

        client = self._operator()
        body = await self._body(request)
        if not isinstance(body, dict) or set(body) != {"command"}:
            raise RequestError(400, 'the body must be {"command": NAME}')
        c = body["command"]
        if c not in P.STATE_COMMANDS:
            raise RequestError(400, f"command: {c!r} is not one of {', '.join(P.STATE_COMMANDS)}")
        if c in ("disable", "pause"):
            self.set_servo(None)
        client.command(c, wait=False)
        return web.json_response({"sent": c}, status=202)

    def _motion_allowed(self) -> None:
        run = self._running()
        if run is not None:
            raise RequestError(409, f"scenario {run.name} is running: wait for its end, or pause or disable the wrist")

    async def _move(self, request: Any) -> Any:
        from aiohttp import web

        client = self._operator()
        goal = parse_goal(await self._body(request))
        self._motion_allowed()
        self.set_servo(None)
        client.move_cp(theta=goal["theta"], phi=goal["phi"], wait=False)
        return web.json_response({"sent": "move_cp", "theta": goal["theta"], "phi": goal["phi"]}, status=202)

    async def _servo(self, request: Any) -> Any:
        from aiohttp import web

        self._operator()
        goal = parse_goal(await self._body(request))
        self._motion_allowed()
        self.set_servo(goal)
        return web.json_response({"target": goal, "lease_s": SERVO_LEASE_S}, status=202)

    async def _servo_stop(self, request: Any) -> Any:
        from aiohttp import web

        self._operator()
        self.set_servo(None)
        return web.json_response({"stopped": True})

    async def _scenario_list(self, request: Any) -> Any:
        from aiohttp import web

        return web.json_response({"scenarios": self.scenarios(), "runs": [r.public() for r in self.runs.values()]})

    async def _scenario_run(self, request: Any) -> Any:
        from aiohttp import web

        self._operator()
        await self._body(request)
        run = self.run_scenario(request.match_info["name"])
        return web.json_response(run.public(), status=202)

    def _run_of(self, request: Any) -> ScenarioRun:
        run = self.runs.get(request.match_info["run"])
        if run is None:
            raise RequestError(404, f"no scenario run {request.match_info['run']!r} in this console")
        return run

    async def _report(self, request: Any) -> Any:
        from aiohttp import web

        run = self._run_of(request)
        if run.state != "done":
            text = f"<p>{html.escape(run.name)}: {html.escape(run.state)} {html.escape(run.error or '')}</p>"
        else:
            names = [Path(f).name for f in run.files]
            summary = run.folder / "summary.md"
            md = summary.read_text(encoding="utf-8") if summary.is_file() else ""
            images = "".join(
                f'<figure><img src="{html.escape(n)}" alt="{html.escape(n)}"><figcaption>{html.escape(n)}</figcaption></figure>'
                for n in names
                if n.endswith(".png")
            )
            links = "".join(f'<li><a href="{html.escape(n)}">{html.escape(n)}</a></li>' for n in names)
            text = f"<pre>{html.escape(md)}</pre>{images}<ul>{links}</ul><p>in {html.escape(str(run.folder))}</p>"
        page = (
            '<!doctype html><html lang="en"><head><meta charset="utf-8">'
            f"<title>{html.escape(run.name)}: report</title>"
            '<link rel="stylesheet" href="/static/console.css"></head>'
            f'<body class="report"><h1>{html.escape(run.name)}</h1><p><a href="/">back to the console</a></p>{text}</body></html>'
        )
        return web.Response(text=page, content_type="text/html", headers=_HEADERS)

    async def _report_file(self, request: Any) -> Any:
        from aiohttp import web

        run = self._run_of(request)
        name = request.match_info["file"]
        for f in run.files:
            if Path(f).name == name:
                text = _TEXT_TYPES.get(Path(f).suffix)  # shown in the browser, not downloaded
                return web.FileResponse(f, headers={"Content-Type": text} if text else None)
        raise RequestError(404, f"no file {name!r} in the report of {run.id}")

    @staticmethod
    def _error_response(status: int, message: str) -> Any:
        from aiohttp import web

        return web.json_response({"error": message}, status=status)

    def _check_host(self, request: Any) -> None:
        """Bound to loopback, the console answers only requests addressed to a loopback name: a page of
        another site whose name was made to resolve to 127.0.0.1 (DNS rebinding) sends its own Host."""
        if self.host not in _LOOPBACK:
            return
        host = request.headers.get("Host", "")
        name, _, port = host.rpartition(":") if not host.endswith("]") else (host, "", "")
        if name not in _LOOPBACK_NAMES or port != str(self.port):
            raise RequestError(403, f"a request for host {host[:100]!r} is refused: this console answers {self.url}")

    @property
    def _errors(self) -> Callable[..., Any]:
        from aiohttp import web

        @web.middleware
        async def errors(request: Any, handler: Callable[[Any], Any]) -> Any:
            try:
                self._check_host(request)
                if request.method != "GET" or request.path == "/ws":
                    _same_origin(request)  # every route that acts, and the telemetry's WebSocket
                return await handler(request)
            except RequestError as e:
                return self._error_response(e.status, e.message)
            except web.HTTPRequestEntityTooLarge:
                return self._error_response(413, f"the body is larger than {MAX_BODY} bytes")
            except web.HTTPException as e:
                if e.status >= 400 and (request.path.startswith("/api/") or request.method != "GET"):
                    what = {
                        404: f"no such path {request.path}",
                        405: f"{request.method} is not allowed on {request.path}",
                    }
                    return self._error_response(e.status, what.get(e.status, e.reason))
                raise

        return errors


#: The page loads its code and style from this server only.
_HEADERS = {
    "Content-Security-Policy": "default-src 'self'; img-src 'self' data:; style-src 'self'; script-src 'self'; "
    "connect-src 'self'; frame-ancestors 'none'",
    "Cache-Control": "no-store",
}


def cmd_console(args: argparse.Namespace) -> int:
    stop = threading.Event()
    stop_on_signals(stop)
    srv = ConsoleServer(
        connect=args.connect,
        prefix=args.prefix,
        host=args.host,
        port=args.port,
        secrets=args.secrets,
        user=args.user,
        reports=args.reports,
        allow_insecure_permissions=args.allow_insecure_permissions,
    ).start()
    try:
        print(
            f"console of {srv.prefix} at {args.connect} as {srv.user}: open {srv.url} (Ctrl-C stops)",
            flush=True,
        )
        while not stop.is_set():
            stop.wait(0.5)
    finally:
        srv.close()
    return 0


def add_parser(sub: Any) -> None:
    c = sub.add_parser("console", help="the web console: state, controls, live plots and a 3D view in the browser")
    c.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"HTTP port (default {DEFAULT_PORT}; 0: any free)")
    c.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1, loopback only)")
    options.add_connect(c)
    options.add_prefix(c)
    options.add_secrets(c)
    c.add_argument(
        "--user",
        choices=USERS,
        default="operator",
        help="operator (the page has controls) or monitor (it only watches; with --secrets, the principal too)",
    )
    c.add_argument(
        "--reports", default=str(Path("reports") / "console"), metavar="DIR", help="folder of the scenario reports"
    )
    c.add_argument(
        "--allow-insecure-permissions",
        action="store_true",
        help="only warn (instead of refusing) when the key or password file is accessible by others",
    )
    c.set_defaults(func=cmd_console)
