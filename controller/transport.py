"""The zenoh session and its endpoints: the only module that imports zenoh.

`session_config` builds a zenoh configuration from the defaults in ``controller.toml``, a
JSON5 file and command-line overrides; `limit_session` adds the controller's receive limits
and congestion settings to it. `Bus` wraps an open session with what wristctl needs: JSON
publishers (reliable and blocking for states and errors, dropping for streams, each kind on a
zenoh priority of its own), subscribers that buffer inside zenoh for the loop to poll (or, for
clients, callbacks that only hand bytes on), a queryable served from its own thread, and a
one-shot query.

Receive limits (zenoh 1.x, measured with eclipse-zenoh 1.10): a message larger than
``transport/link/rx/max_message_size`` arrives in fragments and zenoh drops it while
reassembling, before any of it reaches a subscriber (its defragmentation buffer is that size);
the link and the sender's session stay up and its next messages arrive. A message that fits
one batch is never fragmented, so the batch is bounded too: the batch size is negotiated as the
smaller of the two sides' ``transport/link/tx/batch_size``, and the receive buffer
(``transport/link/rx/buffer_size``), which a waiting sample keeps alive, is the same size.
Shared memory is off: between two local processes zenoh would otherwise hand over payloads above
3 KiB through a shared segment that none of these limits sees.

Congestion (zenoh's transmission pipeline): each priority of each link has its own queue and
lock; a blocking put on a link whose peer stopped reading holds that queue's lock for up to
``congestion_control/block/wait_before_close`` and then zenoh closes that link; a dropping put
waits up to ``congestion_control/drop/wait_before_drop`` once, and while that queue stays
congested, later dropping puts are dropped at once. So streams and reliable keys must be
on different priorities, or a stream put waits behind a blocked reliable one.
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import zenoh

from wristctl.config import ConfigError, ZenohSettings
from wristctl.controller.protocol import Oversized

log = logging.getLogger(__name__)

_JSON = zenoh.Encoding.APPLICATION_JSON
#: The priorities of the two kinds of publication (separate transmission queues on every link).
_STREAM_PRIORITY = zenoh.Priority.DATA
_RELIABLE_PRIORITY = zenoh.Priority.DATA_HIGH
_MAX_BATCH = 65535  # zenoh's largest batch (a 16-bit length)


def session_config(
    settings: ZenohSettings,
    *,
    mode: str | None = None,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
    config_file: str | Path | None = None,
) -> zenoh.Config:
    """A zenoh configuration: the file if given (else the defaults of `settings`), then the overrides.

    Raises
    ------
    ConfigError
        The file cannot be read or is not a valid zenoh configuration.
    """
    if config_file is not None:
        path = Path(config_file)
        if not path.is_file():
            raise ConfigError(f"{path}: zenoh configuration file not found")
        try:
            conf = zenoh.Config.from_file(str(path))
        except Exception as e:  # zenoh raises its own ZError for any invalid file
            raise ConfigError(f"{path}: not a valid zenoh configuration ({e})") from None
    else:
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(settings.mode))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast_scouting))
        if settings.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
        if settings.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
    try:
        if mode is not None:
            conf.insert_json5("mode", json.dumps(mode))
        if mode == "client" and config_file is None:
            # a client started before its router waits for it (up to 30 s) instead of failing at once
            conf.insert_json5("connect/timeout_ms", "30000")
        if listen is not None:
            conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
        if connect is not None:
            conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    except Exception as e:
        raise ConfigError(f"zenoh configuration override rejected: {e}") from None
    return conf


SessionConfig = zenoh.Config


def limit_session(conf: zenoh.Config, *, max_message_bytes: int, block_timeout_s: float, drop_timeout_s: float) -> None:
    """Receive limits and congestion settings for the controller's session (see the module docstring).

    Parameters
    ----------
    max_message_bytes : int
        No message larger than this is received (whole zenoh message: payload, key and
        headers); it is also the batch size and the receive buffer of every link.
    block_timeout_s : float
        How long a blocking put waits on a peer that stopped reading before zenoh closes that
        peer's link (zenoh's default is 5 s).
    drop_timeout_s : float
        How long a dropping put waits on a full queue before it is dropped (zenoh's default 1 ms).
    """
    batch = min(_MAX_BATCH, int(max_message_bytes))
    settings = {
        "transport/link/rx/max_message_size": int(max_message_bytes),
        "transport/link/rx/buffer_size": batch,
        "transport/link/tx/batch_size": batch,
        "transport/shared_memory/enabled": False,
        "transport/link/tx/queue/congestion_control/block/wait_before_close": max(1, round(block_timeout_s * 1e6)),
        "transport/link/tx/queue/congestion_control/drop/wait_before_drop": max(1, round(drop_timeout_s * 1e6)),
    }
    try:
        for key, value in settings.items():
            conf.insert_json5(key, json.dumps(value))
    except Exception as e:
        raise ConfigError(f"zenoh configuration rejected the controller's limits: {e}") from None


def config_from_json5(text: str) -> zenoh.Config:
    """A zenoh configuration from JSON5 text (raises zenoh's error when invalid)."""
    return zenoh.Config.from_json5(text)


def set_json5(conf: zenoh.Config, key: str, value_json5: str) -> None:
    """Set one key of a zenoh configuration (e.g. ``access_control``) from JSON5 text."""
    conf.insert_json5(key, value_json5)


class Bus:
    """An open zenoh session with JSON endpoints. Use as a context manager or call `close`."""

    def __init__(self, conf: zenoh.Config) -> None:
        try:
            self.session = zenoh.open(conf)
        except Exception as e:  # ZError: e.g. the endpoint is in use
            raise ConnectionError(f"cannot open the zenoh session: {e}") from None
        self._declared: list[zenoh.Publisher | zenoh.Subscriber[Any] | zenoh.Queryable[Any]] = []
        self._threads: list[threading.Thread] = []

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def publisher(self, key: str, *, reliable: bool, express: bool = False) -> zenoh.Publisher:
        """A JSON publisher. `reliable`: blocking congestion control (never dropped), on a priority of
        its own; else stale samples may drop (a stream), on the data priority."""
        pub = self.session.declare_publisher(
            key,
            encoding=_JSON,
            congestion_control=zenoh.CongestionControl.BLOCK if reliable else zenoh.CongestionControl.DROP,
            priority=_RELIABLE_PRIORITY if reliable else _STREAM_PRIORITY,
            reliability=zenoh.Reliability.RELIABLE,
            express=express,
        )
        self._declared.append(pub)
        return pub

    def subscribe(self, key: str, callback: Callable[[str, bytes], None]) -> None:
        """Call ``callback(key, payload)`` on zenoh's thread for every sample; it must not block."""

        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.payload.to_bytes())

        self._declared.append(self.session.declare_subscriber(key, on_sample))

    def channel(
        self, key: str, capacity: int, *, ring: bool, max_bytes: int | None = None
    ) -> Callable[[], bytes | Oversized | None]:
        """Buffer samples of `key` inside zenoh (no Python runs on zenoh's threads); returns a
        non-blocking poll giving the next payload, or None when nothing waits.

        `ring`: when full, the oldest sample is overwritten (a stream where the newest wins);
        otherwise a FIFO that pushes back on the sender when full (nothing dropped).
        `max_bytes`: a payload longer than this is never copied out of zenoh; the poll gives
        ``Oversized(size)`` for it instead.
        """
        handler: zenoh.handlers.RingChannel[zenoh.Sample] | zenoh.handlers.FifoChannel[zenoh.Sample] = (
            zenoh.handlers.RingChannel(capacity) if ring else zenoh.handlers.FifoChannel(capacity)
        )
        sub = self.session.declare_subscriber(key, handler)
        self._declared.append(sub)
        limit = max_bytes

        def poll() -> bytes | Oversized | None:
            sample = sub.try_recv()
            if sample is None:
                return None
            payload = sample.payload
            if limit is not None:
                n = len(payload)  # the length of zenoh's buffer, read without copying it
                if n > limit:
                    return Oversized(n)
            return payload.to_bytes()

        return poll

    def serve(self, key: str, answer: Callable[[], bytes]) -> None:
        """Answer queries on `key` with ``answer()`` from a thread of its own.

        Each query is finalised (dropped) as soon as it has its reply, so the querier's get ends
        then, with that one reply, instead of waiting for its timeout (a zenoh Query that is
        still referenced keeps the get open, and Python's finaliser of a loop variable is no
        prompt release).
        """
        queryable = self.session.declare_queryable(key)
        self._declared.append(queryable)
        reply_key = key

        def loop() -> None:
            try:
                for query in queryable:
                    with query:  # drops the query on exit: the get is finalised right after the reply
                        try:
                            query.reply(reply_key, answer(), encoding=_JSON)
                        except Exception as e:  # the querier went away; the next query is served as usual
                            log.debug("reply on %s failed: %s", key, e)
            except Exception as e:  # the queryable is undeclared at close
                log.debug("queryable %s stopped: %s", key, e)

        th = threading.Thread(target=loop, name=f"queryable {key}", daemon=True)
        th.start()
        self._threads.append(th)

    def query(self, key: str, timeout: float) -> list[bytes]:
        """Payloads of the replies to a query on `key` within `timeout` seconds."""
        out = []
        for reply in self.session.get(key, timeout=timeout):
            if reply.ok is not None:
                out.append(reply.ok.payload.to_bytes())
        return out

    def put(self, key: str, payload: bytes, *, reliable: bool = True) -> None:
        """One-off publication (clients; the controller uses declared publishers)."""
        self.session.put(
            key,
            payload,
            encoding=_JSON,
            congestion_control=zenoh.CongestionControl.BLOCK if reliable else zenoh.CongestionControl.DROP,
        )

    def close(self) -> None:
        for d in reversed(self._declared):
            try:
                d.undeclare()
            except Exception as e:  # already undeclared, or the session is gone
                log.debug("undeclare: %s", e)
        self._declared.clear()
        try:
            self.session.close()  # type: ignore[no-untyped-call]  # zenoh's stub leaves Session.close unannotated
        except Exception as e:
            log.debug("session close: %s", e)
        for th in self._threads:
            th.join(timeout=1.0)


def query_replies(bus: Bus, key: str, timeout: float) -> list[tuple[str | None, bool, bytes]]:
    """Every reply to a query on `key` within `timeout` seconds, from every matching queryable and
    none merged (target ALL, no consolidation: by default zenoh asks only the "best" queryable and
    keeps one reply per key, which can hide a second replier): ``(replier, ok, payload)`` each, the
    replier being the zenoh id of the session that answered (None if zenoh does not say)."""
    out: list[tuple[str | None, bool, bytes]] = []
    for reply in bus.session.get(
        key, target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout
    ):
        try:
            rid = reply.replier_id  # unstable in zenoh-python 1.x
            replier = None if rid is None else str(rid.zid)
        except Exception:  # an older zenoh without it
            replier = None
        if reply.ok is not None:
            out.append((replier, True, reply.ok.payload.to_bytes()))
        else:
            err = reply.err
            assert err is not None  # a reply is either ok or an error
            out.append((replier, False, err.payload.to_bytes()))
    return out
