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
not had yet (from bounded rings). The page answers each message it has applied with "ack NONCE"
(the message's own nonce: a socket that never reads cannot answer), and a browser is sent a frame
only while fewer than `MAX_INFLIGHT` are unanswered: a page
that falls behind gets fewer frames, each the newest, never a backlog queued in the sockets.
Every browser is served by its own task: a slow one waits on its own socket and holds up no
one else. The scene is `scenarios.scene.scene_update` (the one the recordings and
the Foxglove live view draw), at the pose the controller measures: the model's, or the
twin's tip seen by its tracker under ``--plant twin``.

Only the user who started the console is let in: a per-start token, in a 0600 file and in the URL
printed once, is exchanged for an HttpOnly, SameSite=Strict cookie (or sent as a bearer token);
every route but the static files wants it, and a request with the cookie but no Origin is no
page's. A servo stream has one owner (the page that picked its target); another page takes it
over explicitly; any change of the controller's state, any command and another client's stream
end it, and a renewal of an ended stream is refused: nothing moves again until someone picks anew.

HTTP API (JSON bodies; a bad request is answered 4xx with ``{"error": "..."}`` naming what was
wrong): ``GET /api/info``; ``POST /api/command`` ``{"command": "enable"}``; ``POST /api/move_cp``
and ``POST /api/servo_cp`` ``{"theta": rad, "phi": rad}`` or ``{"direction": [x, y, z]}``, the
latter with ``"stream": ID`` to renew its stream or ``"take_over": true`` (a servo target is
streamed at `SERVO_HZ` while its owner renews it within `SERVO_LEASE_S`); ``POST
/api/servo_cp/stop``; ``POST /api/scenarios/NAME/run`` ``{}`` or ``{"reset_faults": true}``;
``GET /reports/RUN/``. Refusals by the controller come back on its ``error`` key and appear in the
page's log. docs/console.md tells the whole of it.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import contextlib
import functools
import hmac
import html
import json
import logging
import math
import os
import re
import secrets as _secrets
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
#: A page shows STALE (its state greyed, its motion controls disabled) when the newest data it shows is older
#: than this (s): `--stale-s`.
STALE_BOUND_S = 0.5
#: Streams ended that a renewal is still told about (their id and why), newest kept.
ENDED_KEPT = 64
#: A master whose teleop_status says FOLLOWING, or another client's servo_cp, counts as streaming this long (s).
STREAM_SEEN_S = 0.5
#: Commands a second received by the controller beyond the console's own (its stats) that mean another client
#: streams: a master or a keyboard streams at 100 Hz or more.
FOREIGN_RATE_HZ = 20.0
#: A page's own id: what it sends (`X-Wristctl-Page`, `/ws?page=`) to own a stream.
_PAGE_ID = re.compile(r"[A-Za-z0-9_-]{8,64}")


class RequestError(Exception):
    """A request the console refuses: its HTTP status and what was wrong."""

    def __init__(self, status: int, message: str, **extra: Any) -> None:
        super().__init__(message)
        self.status = status
        self.message = message
        self.extra = extra  # said with the error: what a page needs to offer the next step (e.g. a take-over)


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
        # changes of the controller's state (state, homed, fault), every operating_state that did not allow
        # motion, and every command another client sent: a stream or target that saw this count change is
        # ended, even if the newest state is ready again by the time it looks
        self.changes = 0
        self._motion_key: tuple[Any, ...] | None = None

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
            motion = (msg["state"], msg["is_homed"], msg.get("fault"))
            if motion != self._motion_key or msg["state"] != "ENABLED" or not msg["is_homed"]:
                self._motion_key = motion
                self.bump()
            key = (msg["state"], msg["is_homed"], msg["is_busy"], msg.get("fault"))
            if key != self._state_key:
                self._state_key = key
                text = msg["state"] + (", homed" if msg["is_homed"] else ", not homed")
                text += ", busy" if msg["is_busy"] else ""
                text += f": {msg['fault']}" if msg.get("fault") else ""
                self.book.add("error" if msg["state"] == "FAULT" else "info", "state", text, float(msg["stamp"]))
        elif name == P.ERROR:
            self.book.add("warning", str(msg.get("key", "error")), str(msg.get("message", "")), float(msg["stamp"]))

    def bump(self) -> None:
        """Count a change that ends every stream and target (see `changes`)."""
        with self._lock:
            self.changes += 1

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


def _runner_resets_faults() -> bool:
    """Whether `scenario_runner.run_scenario` takes `reset_faults` (a run otherwise refuses a FAULT)."""
    import inspect

    from wristctl.controller.scenario_runner import run_scenario

    return "reset_faults" in inspect.signature(run_scenario).parameters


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
    """One page's WebSocket: the last frame sent to it, and the frames it has not yet said it applied.

    Each frame carries a nonce of its own, and only an "ack NONCE" of a frame sent and not yet answered
    counts: a socket that never reads its frames cannot answer them, whatever it sends."""

    seen: int = -1
    sent: int = 0
    acked: float = field(default_factory=time.monotonic)  # when it last applied a frame (or connected)
    evicted: bool = False
    label: str = "a page"
    pending: dict[str, float] = field(default_factory=dict)  # nonce -> when sent, of the frames not yet applied

    @property
    def inflight(self) -> int:
        return len(self.pending)

    def ack(self, text: str) -> bool:
        """Whether `text` answers a frame sent to this socket (which then counts as applied)."""
        nonce = text[4:] if text.startswith("ack ") else None
        if nonce is None or self.pending.pop(nonce, None) is None:
            return False
        self.acked = time.monotonic()
        return True

    def stale(self, now: float) -> bool:
        """Whether it holds frames it has not applied for longer than STALE_S."""
        oldest = min(self.pending.values(), default=now)
        return now - oldest > STALE_S and now - self.acked > STALE_S


@dataclass
class _Stream:
    """The console's one servo_cp stream: who owns it, where it goes, until when it lives unrenewed, and the
    controller's state changes counted when it started (any change since ends it)."""

    id: str
    owner: str  # the page id that took it, or "api" for a client of the HTTP API
    label: str
    target: tuple[float, float]
    until: float
    mark: int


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
        token_file: Path | str | None = None,
        stale_s: float = STALE_BOUND_S,
    ) -> None:
        if user not in USERS:
            raise WristctlError(f"console: --user {user!r}: must be one of {', '.join(USERS)}")
        if not (isinstance(stale_s, int | float) and math.isfinite(stale_s) and 0.05 <= stale_s <= 60.0):
            raise WristctlError(f"console: --stale-s {stale_s!r}: must be within [0.05, 60] s")
        self.stale_s = float(stale_s)
        # the per-start token: in a file only this user can read, and in the URL printed once; a page that
        # opened that URL holds a cookie for it (HttpOnly, SameSite=Strict), a script sends it as a bearer token
        self.token = _secrets.token_urlsafe(24)
        self._cookie_value = _secrets.token_urlsafe(32)
        self._token_file_arg = Path(token_file) if token_file is not None else None
        self.token_file: Path | None = None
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
        self._stream: _Stream | None = None
        self._ended: collections.OrderedDict[str, str] = collections.OrderedDict()  # stream id -> why it ended
        self._servo_status: dict[str, Any] = {
            "streaming": False,
            "target": None,
            "why": "off",
            "owner": None,
            "stream": None,
        }
        self._page_labels: dict[str, str] = {}  # page id -> "page N"
        # what else streams on this wrist: masters by their teleop_status, other clients by their servo_* seen
        self._masters: dict[str, tuple[dict[str, Any], float]] = {}
        self._masters_lock = threading.Lock()  # fed on zenoh's threads, read by the frames and the servo loop
        self._foreign: collections.deque[float] = collections.deque(maxlen=256)  # arrivals of others' servo_*
        self._own_stamps: collections.deque[float] = collections.deque(maxlen=512)  # of the console's servo_cp
        self._own_stamp_set: set[float] = set()
        self._own_commands: dict[str, list[float]] = collections.defaultdict(list)  # key -> sends not yet seen
        # the controller's count of commands received against the console's own: another client's stream shows
        # in `stats` even where the console cannot see the other clients (the secured profile's router)
        self._sent = 0
        self._counts: tuple[float, int, int] | None = None  # (arrival, commands_received, sent)
        self._foreign_until = 0.0
        self._watch: Any = None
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
                on_message=self._on_feedback,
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
        self._watch_others()
        try:
            self.token_file = self._write_token()
        except OSError as e:
            self.close()
            raise WristctlError(f"console: cannot write its token file: {e}") from None
        for target, name in ((self._servo_loop, "console servo"), (self._configure_loop, "console config")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        return self

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    def trust_warnings(self) -> list[str]:
        """What this console cannot keep out, said at start-up."""
        out = []
        if self.secrets is None:
            out.append(
                "plain profile: the controller takes commands from every process that reaches its zenoh endpoint "
                f"({self.connect}), every local user included; the console's token guards the console only "
                "(the secured profile, `wristctl secure init`, guards the controller)"
            )
        if self.host not in _LOOPBACK:
            out.append(
                f"bound to {self.host}, beyond this machine, over plain HTTP: the token and the page's cookie "
                "cross the network unencrypted; prefer the loopback address and an SSH tunnel"
            )
        return out

    @property
    def login_url(self) -> str:
        """The URL that logs a browser in (once: the console then sets its cookie and drops the token)."""
        return f"{self.url}?token={self.token}"

    @property
    def cookie_name(self) -> str:
        return f"wristctl_console_{self.port}"  # a cookie is per host, not per port: one name per console

    def _write_token(self) -> Path:
        """Write the token where only this user can read it (0600, in a folder of this user's): as Jupyter
        does, whoever can read it may act as this console's user."""
        if self._token_file_arg is not None:
            path = self._token_file_arg
        else:
            runtime = os.environ.get("XDG_RUNTIME_DIR")
            base = Path(runtime) / "wristctl" if runtime else Path.home() / ".local" / "state" / "wristctl"
            path = base / f"console-{self.port}.token"
        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        with contextlib.suppress(FileNotFoundError):
            path.unlink()  # a token of an earlier console on this port, or anything else there: never reused
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o600)
        try:
            os.fchmod(fd, 0o600)
            os.write(fd, (self.token + "\n").encode())
        finally:
            os.close(fd)
        return path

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
        if self._watch is not None:
            self._watch.close()
            self._watch = None
        if self.token_file is not None:
            with contextlib.suppress(OSError):
                self.token_file.unlink()
            self.token_file = None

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
        """Stream the owner's servo target at SERVO_HZ on absolute deadlines, while its lease lasts and the
        controller is ready. Whatever ends the stream (a lapsed lease, a change of the controller's state, a
        command from anyone, another client streaming, a scenario) drops its target: only a new pick streams."""
        assert self.client is not None
        period = 1.0 / SERVO_HZ
        nxt = time.monotonic()
        streaming = False
        while not self._stop.is_set():
            with self._servo_lock:
                stream = self._stream
            now = time.monotonic()
            why: str | None
            end: str | None = None
            if stream is None:
                why = "off"
            elif now >= stream.until:
                why = end = f"{stream.label} stopped renewing the target"
            elif self._running() is not None:
                why = end = "a scenario is running"
            elif self.telemetry.changes != stream.mark:
                why = end = "the controller's state changed, or another client commanded, since the target was picked"
            elif self._others_streaming(now):
                why = end = f"{self._others_streaming(now)} streams on this wrist"
            else:
                why = self._ready(self.telemetry.snapshot()[0], streaming)
            if stream is not None and end is not None:
                self._end_stream(stream, end)
                stream = None
            if why is None and stream is not None:
                stamp = time.time()
                if len(self._own_stamps) == self._own_stamps.maxlen:
                    self._own_stamp_set.discard(self._own_stamps[0])
                self._own_stamps.append(stamp)
                self._own_stamp_set.add(stamp)
                self._sent += 1
                self.client.servo_cp(theta=stream.target[0], phi=stream.target[1], stamp=stamp)
            if streaming != (why is None):
                streaming = why is None
                if streaming:
                    self.book.add("info", "console", f"servo_cp stream started ({stream.label if stream else ''})")
            self._servo_status = {
                "streaming": streaming,
                "target": [_deg(stream.target[0]), _deg(stream.target[1])] if stream is not None else None,
                "why": why,
                "owner": stream.label if stream is not None else None,
                "stream": stream.id if stream is not None else None,
            }
            if stream is None:
                self._servo_wake.clear()
                self._servo_wake.wait(0.25)
                nxt = time.monotonic()
                continue
            nxt += period
            if nxt < time.monotonic():
                nxt = time.monotonic() + period  # deadlines missed are skipped, never caught up in a burst
            self._stop.wait(max(0.0, nxt - time.monotonic()))

    def _end_stream(self, stream: _Stream, why: str) -> None:
        """End `stream` (if it is still the one) for `why`: its renewals are refused from now on, with why."""
        with self._servo_lock:
            if self._stream is not stream:
                return
            self._stream = None
            self._ended[stream.id] = why
            while len(self._ended) > ENDED_KEPT:
                self._ended.popitem(last=False)
        self.book.add("info", "console", f"servo_cp stream of {stream.label} ended: {why}; the target is dropped")
        self._servo_wake.set()

    def end_streams(self, why: str) -> None:
        """End the stream, if any, for `why` (a command, a move, a scenario)."""
        with self._servo_lock:
            stream = self._stream
        if stream is not None:
            self._end_stream(stream, why)

    def _on_feedback(self, name: str, msg: dict[str, Any], received: float) -> None:
        self.telemetry.on_message(name, msg, received)
        if name == P.STATS:
            with contextlib.suppress(KeyError, TypeError, ValueError):
                count, sent = int(msg["commands_received"]), self._sent
                prev, self._counts = self._counts, (received, count, sent)
                if prev is not None and received > prev[0] and count >= prev[1]:
                    others = ((count - prev[1]) - (sent - prev[2])) / (received - prev[0])
                    if others > FOREIGN_RATE_HZ:
                        self._foreign_until = received + 2.5  # until the next stats but one says otherwise

    def _others_streaming(self, now: float) -> str | None:
        """Who else streams to this wrist now: another client's servo_* seen within STREAM_SEEN_S (or counted
        by the controller's stats beyond the console's own), named by the teleop_status of a master FOLLOWING if
        one says so (it says so once, at the change)."""
        seen = bool(self._foreign) and now - self._foreign[-1] < STREAM_SEEN_S
        if not seen and now >= self._foreign_until:
            return None
        with self._masters_lock:
            masters = sorted(self._masters.items())
        following = [source for source, (msg, _) in masters if msg.get("state") == "FOLLOWING"]
        return f"master {following[0]} (FOLLOWING)" if following else "another client"

    def page_label(self, page: str | None) -> str:
        if page is None:
            return "a client of the API"
        label = self._page_labels.get(page)
        if label is None:
            label = self._page_labels[page] = f"page {len(self._page_labels) + 1}"
        return label

    def set_servo(
        self, goal: dict[str, Any] | None, owner: str | None = None, stream: str | None = None, take_over: bool = False
    ) -> dict[str, Any]:
        """Start (no `stream`) or renew (`stream`: its id) a servo target; None: stop the stream. Returns the
        stream's id and label. RequestError 409 for the renewal of a stream that ended (it never comes back),
        for a new target while the wrist cannot move now (it would run once it can), and for a target of a
        page while another owns the stream (unless `take_over`: the other is then told, and stops)."""
        if goal is None:
            self.end_streams("stopped by " + self.page_label(owner))
            return {}
        target = (goal["theta"], goal["phi"])
        label = self.page_label(owner)
        now = time.monotonic()
        with self._servo_lock:
            current = self._stream
            if stream is not None:
                if current is not None and current.id == stream:
                    if current.owner != (owner or "api"):
                        raise RequestError(409, f"the servo stream {stream} is {current.label}'s, not {label}'s")
                    current.target, current.until = target, now + SERVO_LEASE_S
                    self._servo_wake.set()
                    return {"stream": current.id, "owner": current.label}
                why = self._ended.get(stream, "it is not this console's")
                raise RequestError(409, f"the servo stream {stream} ended ({why}): pick a target again", ended=why)
            mark = self.telemetry.changes
        # a new target: only if the wrist can move on it now, and from one owner at a time
        if self._running() is not None:
            raise RequestError(409, "a scenario is running: wait for its end, or pause or disable the wrist")
        other = self._others_streaming(now)
        if other is not None:
            raise RequestError(409, f"{other} streams on this wrist: a page streams only while nothing else does")
        why_not = self._ready(self.telemetry.snapshot()[0], False)
        if why_not is not None and not why_not.startswith("busy"):
            raise RequestError(
                409, f"the wrist cannot move now ({why_not}): the target is not kept; pick it again once it can"
            )
        with self._servo_lock:
            current = self._stream
            taken = current is not None and current.owner != (owner or "api") and now < current.until
            if taken and not take_over:
                assert current is not None
                raise RequestError(
                    409, f"{current.label} is streaming: take the stream over to stream from here", owner=current.label
                )
            new = _Stream(_secrets.token_hex(6), owner or "api", label, target, now + SERVO_LEASE_S, mark)
            self._stream = new
            if current is not None:
                why = f"taken over by {label}" if current.owner != new.owner else f"replaced by a new target of {label}"
                self._ended[current.id] = why
        if current is not None and current.owner != new.owner:
            self.book.add("warning", "console", f"{label} took the servo_cp stream over from {current.label}")
        self._servo_wake.set()
        return {"stream": new.id, "owner": label}

    # ----------------------------------------------------- others on the wire
    def _watch_others(self) -> None:
        """See what else commands this wrist: masters' teleop_status, and other clients' commands (a command
        from anyone else ends the console's stream; a stream of another client means the page may not take one)."""
        assert self.client is not None
        if self.secrets is None:
            # a session of its own that listens on a loopback port, as the teleoperation's does, so that the
            # peers it meets through the controller reach it directly (a peer passes on nothing between others)
            from wristctl.teleop.runner import master_session

            try:
                self._watch = master_session(load_config().controller.zenoh, [self.connect])
            except Exception as e:  # zenoh refused it: the stats' command count is what is left
                self.book.add("warning", "console", f"cannot open a session to watch the other clients ({e!r})")
        bus = self._watch if self._watch is not None else getattr(self.client, "_bus", None)
        if bus is None:
            return
        try:
            bus.subscribe("*/teleop_status", self._on_teleop_status)
            for name in (P.SERVO_CP, P.SERVO_JP, P.MOVE_CP, P.MOVE_JP, P.STATE_COMMAND):
                bus.subscribe(P.key(self.prefix, name), functools.partial(self._on_command, name))
        except Exception as e:  # an access control that refuses it: the console sees its own stream only
            self.book.add("warning", "console", f"cannot watch the other clients' commands ({e!r})")

    def _on_teleop_status(self, key: str, payload: bytes) -> None:
        with contextlib.suppress(ValueError, TypeError, AttributeError):
            msg = P.decode(payload)
            if isinstance(msg, dict) and isinstance(msg.get("state"), str):
                source = key.rsplit("/", 1)[0][:64]
                with self._masters_lock:
                    self._masters[source] = (msg, time.monotonic())
                    while len(self._masters) > 8:
                        del self._masters[min(self._masters, key=lambda k: self._masters[k][1])]

    def _on_command(self, name: str, _key: str, payload: bytes) -> None:
        now = time.monotonic()
        if name in (P.SERVO_CP, P.SERVO_JP):
            stamp = None
            with contextlib.suppress(ValueError, TypeError, AttributeError):
                stamp = P.decode(payload).get("stamp")
            if name == P.SERVO_CP and stamp in self._own_stamp_set:
                return
            self._foreign.append(now)
            return
        sent = self._own_commands[name]
        while sent and now - sent[0] > 2.0:
            sent.pop(0)  # never seen: forgotten, so that it cannot hide another's command for long
        if sent:
            sent.pop(0)  # the console's own command, seen on the wire
            return
        self.telemetry.bump()
        self.book.add("info", "console", f"another client sent {name}: the console's stream, if any, ends")

    def _own_command(self, name: str) -> None:
        self._sent += 1
        self._own_commands[name].append(time.monotonic())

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

    def run_scenario(self, name: str, reset_faults: bool = False) -> ScenarioRun:
        if name not in {s["name"] for s in self.scenarios()}:
            raise RequestError(
                404, f"no built-in scenario {name!r}; there are {', '.join(s['name'] for s in self.scenarios())}"
            )
        st = self.telemetry.snapshot()[0].get(P.OPERATING_STATE)
        if st is not None and st.get("state") == "FAULT":
            # a fault is the operator's to acknowledge: a run never clears one nobody has looked at
            fault = st.get("fault") or "no cause given"
            if not reset_faults:
                raise RequestError(
                    409,
                    f"the wrist is in FAULT ({fault}): acknowledge it (reset) first, or run with reset_faults",
                    fault=fault,
                )
            if not _runner_resets_faults():
                raise RequestError(
                    409,
                    f"the wrist is in FAULT ({fault}) and this scenario runner cannot reset a fault on request: "
                    "reset it with the reset button, then run",
                    fault=fault,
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
        self.end_streams(f"scenario {name} started")
        self.book.add(
            "info",
            "scenario",
            f"{name}: started (report in {run.folder})" + (", resetting the fault first" if reset_faults else ""),
        )
        th = threading.Thread(target=self._run_scenario, args=(run, reset_faults), name=f"scenario {name}", daemon=True)
        self._threads.append(th)  # joined by `close`, which stops the stream first: none is cut off at exit
        th.start()
        return run

    def _run_scenario(self, run: ScenarioRun, reset_faults: bool = False) -> None:
        try:
            from wristctl.controller.scenario_runner import run_scenario

            extra: dict[str, Any] = {"reset_faults": True} if reset_faults and _runner_resets_faults() else {}
            metrics = run_scenario(
                run.name,
                self.connect,
                self.prefix,
                report=run.folder,
                progress=False,
                start_if_missing=False,
                secrets=self.secrets,
                stop=self._stop,
                **extra,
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
        wall = time.time()
        # how old what the page shows is: since the newest message arrived here, or since the controller
        # stamped the measured pose (a console that falls behind receives old messages late), whichever is more
        ages = [now - t for t in received.values()]
        age = min(ages) if ages else None
        if age is not None and m is not None and isinstance(m.get("stamp"), int | float):
            age = max(age, wall - float(m["stamp"]))
        frame: dict[str, Any] = {
            "t": wall,
            "connected": st is not None and now - received.get(P.OPERATING_STATE, -math.inf) < 3.0,
            "age_s": None if age is None else round(max(0.0, age), 3),
            "stale_s": self.stale_s,
            "state": st,
            "state_age_s": None if st is None else round(now - received[P.OPERATING_STATE], 3),
            "streams": self._streams(now),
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

    def _streams(self, now: float) -> dict[str, Any]:
        """Who streams to this wrist, as the console knows: its own stream's owner, the masters by their
        teleop_status, another client's servo_* seen, a scenario run from here."""
        masters = []
        with self._masters_lock:
            known = sorted(self._masters.items())
        for source, (msg, seen) in known:
            masters.append(
                {
                    "source": source,
                    "state": str(msg.get("state"))[:20],
                    "message": str(msg.get("message", ""))[:300],
                    "saturated": bool(msg.get("saturated")),
                    "age_s": round(now - seen, 1),
                }
            )
        run = self._running()
        return {
            "console": self._servo_status.get("owner") if self._servo_status.get("streaming") else None,
            "masters": masters,
            "other": self._others_streaming(now),
            "scenario": run.name if run is not None else None,
        }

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
                self._frame_json = "null"  # what no page was shown is never shown later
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
                "stale_s": self.stale_s,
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
        page_id = request.query.get("page")
        if page_id is not None and not _PAGE_ID.fullmatch(page_id):
            raise RequestError(400, f"page: {page_id[:80]!r} is not a page id (8 to 64 of A-Z a-z 0-9 _ -)")
        ws = web.WebSocketResponse(heartbeat=10.0, max_msg_size=MAX_BODY)
        browser = _Browser(label=self.page_label(page_id) if page_id else "a page")
        self._pages.add(browser)
        try:
            await ws.prepare(request)
        except BaseException:
            self._pages.discard(browser)
            raise

        async def read() -> None:
            # control frames (close, pong) are handled while receiving; "ack NONCE" says the page has applied
            # the frame of that nonce: nothing else counts, so a socket that never reads cannot keep its slot
            async for msg in ws:
                if msg.type in (WSMsgType.ERROR, WSMsgType.CLOSE):
                    break
                if msg.type == WSMsgType.TEXT and browser.ack(msg.data):
                    async with cond:
                        cond.notify_all()

        reader = asyncio.get_running_loop().create_task(read())
        rows, loop_i, log_i = max(0, self.telemetry.rows.next_index - ROWS_KEPT), 0, 0
        you = json.dumps(browser.label)
        # the first frame is built now, from what the controller says now (or says that nothing is known
        # yet): never one cached while an earlier page was connected
        frame: str | None = json.dumps(self.build_frame(), separators=(",", ":"), allow_nan=False)
        browser.seen = self._version
        try:
            while not ws.closed and not reader.done() and not self._stop.is_set():
                if frame is None:
                    async with cond:
                        await cond.wait_for(functools.partial(self._news, browser, reader))
                        browser.seen, frame = self._version, self._frame_json
                if self._stop.is_set() or reader.done() or browser.evicted:
                    break
                nonce = _secrets.token_hex(8)
                browser.pending[nonce] = time.monotonic()
                new_rows, rows = self.telemetry.rows.since(rows)
                new_loop, loop_i = self.telemetry.loop.since(loop_i)
                new_log, log_i = self.book.ring.since(log_i)
                text = (
                    '{"frame":'
                    + frame
                    + ',"nonce":"'
                    + nonce
                    + '","you":'
                    + you
                    + ',"rows":'
                    + json.dumps(new_rows, separators=(",", ":"))
                    + ',"loop":'
                    + json.dumps(new_loop, separators=(",", ":"))
                    + ',"log":'
                    + json.dumps(new_log, separators=(",", ":"), default=str)
                    + "}"
                )
                frame = None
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
        # any command ends the stream and its target: after it nothing moves until someone commands anew
        self.end_streams(f"{c} was sent by {self.page_label(self._page_of(request))}")
        self._own_command(P.STATE_COMMAND)
        client.command(c, wait=False)
        return web.json_response({"sent": c}, status=202)

    def _page_of(self, request: Any) -> str | None:
        """The id of the page that sent `request` (its X-Wristctl-Page header), None for a client of the API."""
        page = request.headers.get("X-Wristctl-Page")
        if page is None:
            return None
        if not _PAGE_ID.fullmatch(page):
            raise RequestError(400, f"X-Wristctl-Page: {page[:80]!r} is not a page id (8 to 64 of A-Z a-z 0-9 _ -)")
        return str(page)

    def _motion_allowed(self) -> None:
        run = self._running()
        if run is not None:
            raise RequestError(409, f"scenario {run.name} is running: wait for its end, or pause or disable the wrist")

    async def _move(self, request: Any) -> Any:
        from aiohttp import web

        client = self._operator()
        goal = parse_goal(await self._body(request))
        self._motion_allowed()
        why_not = self._ready(self.telemetry.snapshot()[0], False)
        if why_not is not None and not why_not.startswith("busy"):
            # a move the controller queued or refused now must not run later by itself
            raise RequestError(409, f"the wrist cannot move now ({why_not}): nothing is sent; move it once it can")
        self.end_streams(f"a move_cp was sent by {self.page_label(self._page_of(request))}")
        self._own_command(P.MOVE_CP)
        client.move_cp(theta=goal["theta"], phi=goal["phi"], wait=False)
        return web.json_response({"sent": "move_cp", "theta": goal["theta"], "phi": goal["phi"]}, status=202)

    async def _servo(self, request: Any) -> Any:
        from aiohttp import web

        self._operator()
        body = await self._body(request)
        stream, take_over = None, False
        if isinstance(body, dict):
            body = dict(body)
            stream = body.pop("stream", None)
            take_over = body.pop("take_over", False)
            if stream is not None and (not isinstance(stream, str) or not re.fullmatch(r"[0-9a-f]{1,32}", stream)):
                raise RequestError(400, f"stream: {str(stream)[:40]!r} is not a stream id (this console's, in hex)")
            if not isinstance(take_over, bool):
                raise RequestError(400, f"take_over: must be true or false, not {type(take_over).__name__}")
        goal = parse_goal(body)
        self._motion_allowed()
        got = self.set_servo(goal, owner=self._page_of(request), stream=stream, take_over=take_over)
        return web.json_response({"target": goal, "lease_s": SERVO_LEASE_S, **got}, status=202)

    async def _servo_stop(self, request: Any) -> Any:
        from aiohttp import web

        self._operator()
        self.set_servo(None, owner=self._page_of(request))
        return web.json_response({"stopped": True})

    async def _scenario_list(self, request: Any) -> Any:
        from aiohttp import web

        return web.json_response({"scenarios": self.scenarios(), "runs": [r.public() for r in self.runs.values()]})

    async def _scenario_run(self, request: Any) -> Any:
        from aiohttp import web

        self._operator()
        body = await self._body(request)
        if (
            not isinstance(body, dict)
            or set(body) - {"reset_faults"}
            or not isinstance(body.get("reset_faults", False), bool)
        ):
            raise RequestError(400, 'the body must be {} or {"reset_faults": true}')
        run = self.run_scenario(request.match_info["name"], reset_faults=bool(body.get("reset_faults", False)))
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
    def _error_response(status: int, message: str, extra: dict[str, Any] | None = None) -> Any:
        from aiohttp import web

        return web.json_response({"error": message, **(extra or {})}, status=status)

    def _authenticated(self, request: Any) -> str | None:
        """How `request` proves it comes from the user who started the console: "cookie" (a page that opened
        the printed URL), "bearer" (a client with the token), or None."""
        auth = request.headers.get("Authorization", "")
        if auth.startswith("Bearer ") and hmac.compare_digest(auth[7:].strip().encode(), self.token.encode()):
            return "bearer"
        cookie = request.cookies.get(self.cookie_name)
        if cookie is not None and hmac.compare_digest(cookie.encode(), self._cookie_value.encode()):
            return "cookie"
        return None

    def _login(self, request: Any) -> Any:
        """GET /?token=T: a right token sets the cookie and sends the browser on to / (the token leaves the
        address bar and the history); a wrong one is refused and said on the log."""
        from aiohttp import web

        offered = request.query.get("token", "")
        if not hmac.compare_digest(offered.encode(), self.token.encode()):
            self.book.add("warning", "console", f"a wrong token was offered from {request.remote}")
            return self._login_page("That token is not this console's.", 401)
        response = web.Response(status=303, headers={**_HEADERS, "Location": "/"})
        response.set_cookie(
            self.cookie_name, self._cookie_value, httponly=True, samesite="Strict", path="/", secure=request.secure
        )
        return response

    def _login_page(self, why: str, status: int = 401) -> Any:
        from aiohttp import web

        page = (
            '<!doctype html><html lang="en"><head><meta charset="utf-8"><title>wristctl console: log in</title>'
            '<link rel="stylesheet" href="/static/console.css"></head><body class="report">'
            f"<h1>wristctl console of {html.escape(self.prefix)}</h1><p>{html.escape(why)}</p>"
            "<p>Open the URL the console printed when it started (it carries the token), or give the token that "
            "it wrote to its token file (readable only by the user who started it):</p>"
            '<form method="get" action="/"><input name="token" id="token" type="password" autocomplete="off" '
            'size="40"> <button type="submit">open</button></form></body></html>'
        )
        return web.Response(text=page, status=status, content_type="text/html", headers=_HEADERS)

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
                acting = request.method != "GET" or request.path == "/ws"
                if acting:
                    _same_origin(request)  # every route that acts, and the telemetry's WebSocket
                if request.path.startswith("/static/"):
                    return await handler(request)  # the page's own code and style: nothing of the wrist
                if request.path == "/" and "token" in request.query:
                    return self._login(request)
                how = self._authenticated(request)
                if how is None:
                    if request.path == "/" and request.method == "GET":
                        return self._login_page("This console lets in only the user who started it.")
                    raise RequestError(
                        401,
                        "this console needs its token: open the URL it printed at start-up (a page then holds "
                        "its cookie), or send Authorization: Bearer TOKEN (the token is in its token file)",
                    )
                if how == "cookie" and acting and not request.headers.getall("Origin", []):
                    # a browser sends its Origin with every POST and WebSocket: a request that carries the
                    # page's cookie but no Origin is not a page's
                    raise RequestError(403, "a request with the page's cookie but no Origin is refused")
                return await handler(request)
            except RequestError as e:
                return self._error_response(e.status, e.message, e.extra)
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
        token_file=args.token_file,
        stale_s=args.stale_s,
    ).start()
    try:
        for warning in srv.trust_warnings():
            log.warning("console: %s", warning)
            print(f"warning: {warning}", flush=True)
        print(
            f"console of {srv.prefix} at {args.connect} as {srv.user}: open {srv.login_url}\n"
            f"  (the token is also in {srv.token_file}, readable only by you; whoever has it acts as "
            f"{srv.user} through this console; Ctrl-C stops)",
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
    c.add_argument(
        "--token-file",
        metavar="PATH",
        help="where to write the per-start token (mode 0600; default $XDG_RUNTIME_DIR/wristctl/console-PORT.token, "
        "or ~/.local/state/wristctl/ without XDG_RUNTIME_DIR)",
    )
    c.add_argument(
        "--stale-s",
        type=float,
        default=STALE_BOUND_S,
        metavar="S",
        help=f"the page says STALE, greys the state and disables its motion controls when what it shows is older "
        f"than S seconds (default {STALE_BOUND_S:g})",
    )
    c.set_defaults(func=cmd_console)
