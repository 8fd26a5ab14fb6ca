"""The secured profile's access control against real `wristctl run --secure` processes, over loopback,
with the controllers listening directly and behind a `wristctl router`: only the controller speaks
for the controller (feedback keys, the answer on config), and an operator bound to one wrist cannot
drive another. Plus the client's rule for config answers, which holds in any profile.

"Never reaches" is decided after a barrier, not a sleep: the forbidden messages are followed, on
the same link and the same zenoh priority, by a query whose reply has to come back through the
node that enforces the rules; zenoh keeps the order of one link and one priority, so once the
victim has its own reply, anything the node had passed on would have arrived before it.
"""

from __future__ import annotations

import json
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest
import zenoh

from tests.sim.conftest import WRISTCTL, free_port
from wristctl.config import load_config
from wristctl.controller import protocol as P
from wristctl.controller.client import ClientError, WristClient
from wristctl.controller.security import init_secrets, secure_config
from wristctl.controller.transport import Bus, query_replies, session_config

RATE = "250"  # Hz: six controller processes over the module on a shared two-core machine
FORGED = {
    "stamp": 0.0,
    "state": "FAULT",
    "is_homed": False,
    "is_busy": False,
    "fault": "forged",
    "position": [3.0, -3.0],
    "message": "forged",
    "dl_max": 30.0,
}


class Seen:
    """Every feedback message a client received, with a condition to wait on (an on_message callback)."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.messages: list[tuple[float, str, dict]] = []

    def __call__(self, name: str, msg: dict, received: float) -> None:
        with self.cond:
            self.messages.append((received, name, msg))
            self.cond.notify_all()

    def wait(self, what: str, predicate, timeout: float = 10.0) -> tuple[float, str, dict]:
        deadline = time.monotonic() + timeout
        with self.cond:
            while True:
                for m in self.messages:
                    if predicate(*m):
                        return m
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"no {what} within {timeout} s; last: {self.messages[-5:]}")
                self.cond.wait(left)

    def forged(self) -> list[tuple[float, str, dict]]:
        with self.cond:
            return [
                m
                for m in self.messages
                if m[2].get("fault") == "forged" or m[2].get("message") == "forged" or m[2].get("forged")
            ]


@pytest.fixture(scope="module")
def secrets(tmp_path_factory) -> Path:
    return init_secrets(tmp_path_factory.mktemp("acl-secrets"), operators=("left", "right"))


class Wrists:
    def __init__(self, topology: str, endpoints: dict[str, str], secrets: Path) -> None:
        self.topology, self.endpoints, self.secrets = topology, endpoints, secrets

    def client(self, wrist: str, principal: str | None, **kw) -> WristClient:
        return WristClient(
            connect=[self.endpoints[wrist]], prefix=wrist, secrets=str(self.secrets), principal=principal, **kw
        )

    def session(self, wrist: str, principal: str) -> zenoh.Session:
        return zenoh.open(secure_config(self.secrets, principal, "client", connect=[self.endpoints[wrist]]))


@pytest.fixture(scope="module", params=["direct", "router"])
def wrists(request, secrets, tmp_path_factory):
    """Two wrists, `left` and `right`, each a `wristctl run --secure` process: listening on endpoints of
    their own ("direct"), or both clients of one `wristctl router` ("router")."""
    logdir = tmp_path_factory.mktemp(f"procs-{request.param}")
    procs: list[tuple[str, subprocess.Popen, object]] = []

    def start(name: str, argv: list[str]) -> None:
        log = open(logdir / f"{name}.log", "wb")
        procs.append((name, subprocess.Popen([WRISTCTL, *argv], stdout=log, stderr=log), log))

    common = ["--secure", "--secrets", str(secrets)]
    try:
        if request.param == "router":
            ep = f"tls/127.0.0.1:{free_port()}"
            start("router", ["router", *common, "--listen", ep])
            endpoints = {"left": ep, "right": ep}
            for w in endpoints:
                start(w, ["run", *common, "--prefix", w, "--rate", RATE, "--connect", ep])
        else:
            endpoints = {w: f"tls/127.0.0.1:{free_port()}" for w in ("left", "right")}
            for w, ep in endpoints.items():
                start(w, ["run", *common, "--prefix", w, "--rate", RATE, "--listen", ep])
        w = Wrists(request.param, endpoints, secrets)
        deadline = time.monotonic() + 60
        for wrist in endpoints:
            with w.client(wrist, "monitor") as mon:
                try:
                    mon.wait_connected(max(1.0, deadline - time.monotonic()))
                except ClientError as e:
                    logs = {n: (logdir / f"{n}.log").read_text(errors="replace")[-2000:] for n, _, _ in procs}
                    raise AssertionError(f"{wrist} did not come up: {e}; logs: {logs}") from None
        yield w
    finally:
        for _, p, _ in reversed(procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for _, p, log in reversed(procs):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=10)
            log.close()


def _barrier(session: zenoh.Session, wrist: str) -> None:
    """A query from `session` answered by the controller: whatever `session` sent before it, on the
    data priority, has been handled by the node that enforces the rules."""
    replies = [
        r
        for r in session.get(
            f"{wrist}/config", target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE, timeout=10.0
        )
        if r.ok is not None
    ]
    assert any(b'"backend"' in r.ok.payload.to_bytes() for r in replies), "the controller did not answer the barrier"


def _forge_feedback(session: zenoh.Session, wrist: str) -> None:
    for name in P.FEEDBACK_KEYS:
        session.put(
            f"{wrist}/{name}",
            json.dumps(FORGED | {"stamp": time.time()}),
            encoding="application/json",
            priority=zenoh.Priority.DATA,
            congestion_control=zenoh.CongestionControl.BLOCK,
        )


@pytest.mark.parametrize(
    "forger, victims",
    [
        ("monitor", ("operator-left", "operator")),
        ("operator-left", ("monitor", "operator")),
        ("operator", ("monitor", "operator-left")),
    ],
)
def test_only_the_controller_publishes_feedback(wrists, forger, victims):
    """A monitor's or an operator's put on each feedback key never reaches another principal, who
    meanwhile receives the controller's own feedback on that path."""
    seen = {v: Seen() for v in victims}
    clients = [wrists.client("left", v, on_message=seen[v]) for v in victims]
    forging = wrists.session("left", forger)
    try:
        for c in clients:
            c.wait_connected(15.0)
        _forge_feedback(forging, "left")
        _barrier(forging, "left")
        for v, c in zip(victims, clients, strict=True):
            t = time.monotonic()
            c.config(5.0)  # the victim's own round trip through the same node, after the forgeries
            seen[v].wait("controller feedback after the barrier", lambda r, n, m, t=t: n == P.MEASURED_JS and r > t)
            assert seen[v].forged() == [], f"{forger}'s forged feedback reached {v}"
    finally:
        forging.close()
        for c in clients:
            c.close()


def test_only_the_controller_answers_config(wrists):
    """Queryables on left/config declared by a monitor and by operators answer nobody: each client gets
    exactly one reply, the controller's, and the forged queryables never see a query."""
    asked: dict[str, int] = {}
    lock = threading.Lock()

    def forged_answer(who: str):
        def answer() -> bytes:
            with lock:
                asked[who] = asked.get(who, 0) + 1
            return json.dumps(FORGED).encode()

        return answer

    forgers = {}
    try:
        for who in ("monitor", "operator-left", "operator"):
            bus = Bus(secure_config(wrists.secrets, who, "client", connect=[wrists.endpoints["left"]]))
            forgers[who] = bus
            bus.serve("left/config", forged_answer(who))
            _barrier(bus.session, "left")  # its declaration reached the node before this query
        with lock:
            before = dict(asked)  # each forger's own barrier query was answered by its local queryable
        for who in ("operator-left", "monitor", "operator"):
            with wrists.client("left", who) as c:
                replies = query_replies(c._bus, "left/config", 5.0)
                assert len(replies) == 1, f"{who} got {len(replies)} replies: {replies}"
                _, ok, data = replies[0]
                answer = json.loads(data)
                assert ok and answer["prefix"] == "left" and "backend" in answer and "fault" not in answer
                assert c.config(5.0) == answer
        with lock:
            assert asked == before, "a forged queryable was asked"
    finally:
        for bus in forgers.values():
            bus.close()


def test_an_operator_commands_only_its_own_wrist(wrists):
    """operator-left's (and the plain operator's) state commands on the right wrist have no effect;
    operator-right's do, and operator-left drives the left wrist."""
    seen = Seen()
    with (
        wrists.client("right", "monitor", on_message=seen) as mon,
        wrists.client("right", "operator-left") as left_on_right,
        wrists.client("right", "operator") as plain_on_right,
        wrists.client("right", "operator-right") as right,
    ):
        for c in (mon, left_on_right, plain_on_right, right):
            c.wait_connected(15.0)
        assert mon.wait_for(P.OPERATING_STATE).value["state"] == "DISABLED"
        t0 = time.monotonic()
        for c in (left_on_right, plain_on_right):
            c.command("enable", wait=False)
            c.config(5.0)  # its enable, if passed on at all, is in the right controller's queue before this
        # the control, behind them in the same queue: a pause is rejected only if the wrist is still DISABLED
        right.command("pause", wait=False)
        _, _, err = seen.wait(
            "the pause's rejection", lambda r, n, m: r > t0 and n == P.ERROR and "pause rejected" in m["message"]
        )
        assert "state is DISABLED" in err["message"]
        assert [m for r, n, m in seen.messages if r > t0 and n == P.OPERATING_STATE and m["state"] != "DISABLED"] == []
        assert right.enable()["state"] == "ENABLED"  # operator-right does command the right wrist
        right.disable()
    with wrists.client("left", None) as left:  # by default the principal bound to the prefix: operator-left
        left.wait_connected(15.0)
        assert left.enable()["state"] == "ENABLED"
        left.disable()


def test_the_client_refuses_config_answers_from_more_than_one_replier():
    """In any profile: two queryables on wrist/config (the controller's and an impostor's) make
    config() and wait_connected() refuse, naming both repliers and what each said, whether the
    answers differ or not; one replier is accepted."""
    settings = load_config().controller.zenoh
    ep = f"tcp/127.0.0.1:{free_port()}"
    genuine = Bus(session_config(settings, listen=[ep]))
    genuine.serve("wrist/config", lambda: b'{"backend": "sim", "dl_max": 3.0}')
    genuine_id = str(genuine.session.info.zid())
    try:
        with WristClient(connect=[ep]) as c:
            assert c.config(5.0) == {"backend": "sim", "dl_max": 3.0}
            for forged in (b'{"backend": "sim", "dl_max": 30.0}', b'{"backend": "sim", "dl_max": 3.0}'):
                impostor = Bus(session_config(settings, mode="client", listen=[], connect=[ep]))
                impostor.serve("wrist/config", lambda forged=forged: forged)
                impostor_id = str(impostor.session.info.zid())
                try:
                    # its declaration reached the genuine node before this query, which that node answers
                    assert genuine_id in {r for r, _, _ in query_replies(impostor, "wrist/config", 5.0)}
                    with pytest.raises(ClientError) as e:
                        c.config(5.0)
                    msg = str(e.value)
                    assert "refusing the answer on wrist/config" in msg and "2 replies came from 2 replier(s)" in msg
                    assert genuine_id in msg and impostor_id in msg and forged.decode() in msg, msg
                    with pytest.raises(ClientError, match="refusing the answer on wrist/config"):
                        c.wait_connected(5.0)
                finally:
                    impostor.close()
    finally:
        genuine.close()
