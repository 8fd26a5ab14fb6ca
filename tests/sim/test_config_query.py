"""The `config` queryable over real zenoh: a get ends as soon as the controller has replied, with that
one reply and no error (the query is finalised right after its reply, not left to time out)."""

from __future__ import annotations

import json
import time

import zenoh

from wristctl.config import load_config
from wristctl.controller import protocol as P
from wristctl.controller.transport import Bus, session_config

TIMEOUT = 10.0


def _raw_session(endpoint: str) -> zenoh.Session:
    """A plain zenoh session, as any other client (z_get) would open it."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    return zenoh.open(conf)


def test_a_raw_get_on_config_ends_with_one_ok_reply_and_no_error(inproc):
    service, endpoint = inproc
    with _raw_session(endpoint) as s:
        deadline = time.monotonic() + 15.0
        while True:  # until the controller's queryable is known to this new session
            t0 = time.monotonic()
            replies = list(s.get(P.key(service.prefix, P.CONFIG), timeout=TIMEOUT))
            elapsed = time.monotonic() - t0
            if replies or time.monotonic() > deadline:
                break
        oks = [r.ok for r in replies if r.ok is not None]
        errs = [r.err.payload.to_string() for r in replies if r.ok is None]
        assert len(oks) == 1 and errs == [], (len(oks), errs)
        assert json.loads(oks[0].payload.to_bytes())["protocol_version"] == P.PROTOCOL_VERSION
        assert str(oks[0].key_expr) == P.key(service.prefix, P.CONFIG)
        assert elapsed < 0.5 * TIMEOUT, elapsed  # ended by the controller, not by the timeout
        # a glob query gets the same single reply, on the concrete key
        t0 = time.monotonic()
        replies = list(s.get(f"{service.prefix}/**", timeout=TIMEOUT))
        assert time.monotonic() - t0 < 0.5 * TIMEOUT
        assert [str(r.ok.key_expr) for r in replies if r.ok is not None] == [P.key(service.prefix, P.CONFIG)]
        assert all(r.ok is not None for r in replies)


def test_bus_query_returns_as_soon_as_the_reply_arrives(inproc):
    service, endpoint = inproc
    with Bus(session_config(load_config().controller.zenoh, listen=[], connect=[endpoint])) as bus:
        deadline = time.monotonic() + 15.0
        while not bus.query(P.key(service.prefix, P.CONFIG), timeout=1.0):
            assert time.monotonic() < deadline, "the controller never answered"
        times = []
        for _ in range(5):
            t0 = time.monotonic()
            out = bus.query(P.key(service.prefix, P.CONFIG), timeout=TIMEOUT)
            times.append(time.monotonic() - t0)
            assert len(out) == 1 and json.loads(out[0])["prefix"] == service.prefix
        assert max(times) < 0.5 * TIMEOUT, times
