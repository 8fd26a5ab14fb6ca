"""Who may move the wrist through the web console (issue 34): only the user who started it (its per-start token,
then the page's cookie), one owner of the servo stream at a time, and after any change of the controller's state
nothing moves until someone commands anew. Real console, real controller (`wristctl run`), real zenoh."""

from __future__ import annotations

import json
import math
import os
import re
import stat
import threading
import urllib.error
import urllib.request

import pytest

from tests.support.console import _controller, _stop, browser_tests, open_console, text_is
from wristctl.controller import protocol as P
from wristctl.controller.client import angle_between
from wristctl.controller.launcher import free_port

pytestmark = pytest.mark.slow


def _raw(con, method: str, path: str, body: bytes | None = None, headers: dict[str, str] | None = None):
    """(status, headers, body) of a request with exactly these headers (no token unless given)."""
    req = urllib.request.Request(con.url + path.lstrip("/"), data=body, method=method, headers=headers or {})
    opener = urllib.request.build_opener(_NoRedirect)
    try:
        with opener.open(req, timeout=10.0) as r:
            return r.status, r.headers, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.headers, e.read()


class _NoRedirect(urllib.request.HTTPRedirectHandler):
    def redirect_request(self, *args, **kwargs):  # the 303 itself is what is looked at
        return None


def theta_near(deg: float, tol: float):
    return lambda m: abs(math.degrees(m["theta"]) - deg) < tol


def test_the_secured_console_lets_in_only_the_holder_of_its_token(secured, console, client_of, tmp_path):
    """Issue 34's reproduction: a local process without the secrets POSTed enable, home and move_cp to an operator's
    console, and the wrist moved. Now every route but the page's static files wants the token: without it (no
    Origin, as curl sends) nothing acts; the token's file is this user's only; the page's cookie is HttpOnly and
    SameSite=Strict, and a request that carries it without an Origin is no page's."""
    _, ep, secrets = secured
    con = console(ep, "--secrets", str(secrets))
    from wristctl.controller.client import WristClient

    with WristClient(connect=[ep], secrets=str(secrets), principal="monitor") as mon:
        mon.wait_connected(15.0)
        enable = json.dumps({"command": "enable"}).encode()
        json_ct = {"Content-Type": "application/json"}
        for method, path, body in (
            ("POST", "api/command", enable),
            ("POST", "api/move_cp", b'{"theta": 0.5, "phi": 0}'),
            ("POST", "api/servo_cp", b'{"theta": 0.5, "phi": 0}'),
            ("POST", "api/servo_cp/stop", b"{}"),
            ("POST", "api/scenarios/step-response/run", b"{}"),
            ("GET", "api/info", None),
            ("GET", "api/scenarios", None),
            ("GET", "reports/x/", None),
            ("GET", "ws", None),
        ):
            for headers in (json_ct, {**json_ct, "Authorization": "Bearer not-the-token"}):
                status, _, answer = _raw(con, method, path, body, headers)
                assert status == 401, (method, path, status, answer)
                assert "token" in json.loads(answer)["error"]
        status, _, page = _raw(con, "GET", "/")  # the page itself: a form asking for the token, no data
        assert status == 401 and b"token" in page and b'id="state"' not in page
        status, _, _ = _raw(con, "GET", "/?token=wrong")
        assert status == 401
        # the console's file: this user's only; the URL printed once carries the same token
        mode = stat.S_IMODE(os.stat(con.token_file).st_mode)
        assert mode == 0o600, oct(mode)
        printed = re.findall(r"open (http://\S+)", con.log.read_text())
        assert printed == [con.login_url], printed
        # the token, exchanged for the page's cookie
        status, headers, _ = _raw(con, "GET", f"/?token={con.token}")
        assert status == 303 and headers["Location"] == "/"
        cookie = headers["Set-Cookie"]
        assert "HttpOnly" in cookie and "SameSite=Strict" in cookie and "Path=/" in cookie, cookie
        jar = cookie.split(";", 1)[0]
        # with the cookie, a request without Origin is not a page's; with the page's own Origin it acts
        status, _, answer = _raw(con, "POST", "api/command", enable, {**json_ct, "Cookie": jar})
        assert status == 403 and "no Origin" in json.loads(answer)["error"], answer
        assert mon.latest(P.OPERATING_STATE).value["state"] == "DISABLED"
        origin = f"http://127.0.0.1:{con.port}"
        status, _, answer = _raw(con, "POST", "api/command", enable, {**json_ct, "Cookie": jar, "Origin": origin})
        assert status == 202, answer
        mon.wait_for(P.OPERATING_STATE, lambda m: m["state"] == "ENABLED", 10.0)
    assert con.stop() == 0
    assert not con.token_file.exists(), "the token outlived its console"


def test_the_plain_profile_says_at_start_up_what_it_trusts(controller, console):
    _, endpoint = controller
    con = console(endpoint)
    text = con.log.read_text()
    assert "plain profile" in text and "every local user" in text, text
    status, _, _ = _raw(con, "POST", "api/command", b'{"command": "enable"}', {"Content-Type": "application/json"})
    assert status == 401  # the token is asked on loopback too
    assert con.stop() == 0


class _Page:
    """A page as console.js drives the API: its own id, a new pick starts a stream, renewals every 250 ms carry
    the stream's id; a refused renewal drops its target (the page stops)."""

    def __init__(self, con, target: dict[str, float]) -> None:
        self.con = con
        self.id = os.urandom(16).hex()
        self.target = target
        self.stream: str | None = None
        self.answers: list[tuple[int, dict]] = []
        self.cond = threading.Condition()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._renew, daemon=True)

    def post(self, body: dict) -> tuple[int, dict]:
        return self.con.request(
            "POST", "api/servo_cp", json.dumps(body).encode(), headers={**self.con.auth, "X-Wristctl-Page": self.id}
        )

    def pick(self, take_over: bool = False) -> tuple[int, dict]:
        status, answer = self.post({**self.target, **({"take_over": True} if take_over else {})})
        if status == 202:
            self.stream = answer.get("stream", "")
        return status, answer

    def _renew(self) -> None:
        while not self.stop.wait(0.25):
            if self.stream is None:
                continue
            status, answer = self.post({**self.target, **({"stream": self.stream} if self.stream else {})})
            with self.cond:
                self.answers.append((status, answer))
                if status != 202:
                    self.stream = None  # as console.js: a refused renewal drops the target
                self.cond.notify_all()

    def wait(self, pred, timeout: float = 15.0):
        with self.cond:
            assert self.cond.wait_for(lambda: pred(self.answers), timeout), self.answers[-5:]

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5.0)


def test_two_pages_one_owner_and_another_operators_pause_ends_every_stream(controller, client_of, console):
    """Issue 34, item 2: two pages streaming different targets flipped the wrist at 4 Hz, a pause by another
    operator left their renewals accepted, and after the resume the fight came back by itself."""
    _, endpoint = controller
    con = console(endpoint)
    other = client_of(endpoint)
    other.enable()
    other.home()
    a = _Page(con, {"theta": math.radians(20.0), "phi": 0.0})
    b = _Page(con, {"theta": math.radians(20.0), "phi": math.pi / 2})
    a.thread.start()
    b.thread.start()
    try:
        assert a.pick()[0] == 202
        other.wait_for(P.MEASURED_CP, lambda m: theta_near(20.0, 0.5)(m) and abs(m["phi"]) < 0.02, 15.0)
        status, answer = b.pick()  # another page may not stream over the first
        assert status == 409 and answer.get("owner") == "page 1", answer
        a.wait(lambda ans: len(ans) >= 4 and all(s == 202 for s, _ in ans))  # the first streams on
        status, answer = b.pick(take_over=True)  # an explicit take-over
        assert status == 202 and answer["owner"] == "page 2", answer
        a.wait(lambda ans: ans[-1][0] == 409)  # the first page is told, and stops
        assert "taken over by page 2" in a.answers[-1][1]["error"], a.answers[-1]
        other.wait_for(P.MEASURED_CP, lambda m: theta_near(20.0, 0.5)(m) and abs(m["phi"] - math.pi / 2) < 0.02, 15.0)
        # another operator pauses: every stream ends
        old = {a: a.answers[0][1]["stream"], b: b.stream}
        other.pause()
        b.wait(lambda ans: ans[-1][0] == 409)
        assert b.stream is None and a.stream is None
        other.resume()
        # a renewal of either page's stream, after the resume, revives nothing
        for page, stream in old.items():
            status, answer = page.post({**page.target, "stream": stream})
            assert status == 409 and "ended" in answer["error"], answer
        # over 400 feedback ticks (2 s) after the resume, the wrist stays where the pause held it
        held = other.latest(P.MEASURED_CP).value
        seen = 0

        def still(m) -> bool:
            nonlocal seen
            seen += 1
            moved = math.degrees(angle_between(m["direction"], held["direction"]))
            assert moved < 1.0, f"the wrist set off again by itself: {moved:.1f} deg"
            return seen >= 400

        other.wait_for(P.MEASURED_CP, still, 15.0)
    finally:
        a.close()
        b.close()
    assert con.stop() == 0


@pytest.mark.parametrize("halt", ["pause", "fault"])
def test_a_target_picked_while_the_wrist_cannot_move_never_runs_once_it_can(halt, tmp_path, client_of, console):
    """Issue 34, item 3: a target picked while PAUSED ran at the resume (45 deg within 0.5 s), one picked in FAULT
    after reset, enable and home (50.6 deg). The console refuses it when it is picked: nothing is kept to run."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    proc = _controller(tmp_path, "--listen", ep, "--fault-injection")
    try:
        con = console(ep)
        other = client_of(ep)
        other.enable()
        other.home()
        if halt == "pause":
            other.pause()
        else:
            other.inject("comm_loss", on=True)
            other.wait_for(P.OPERATING_STATE, lambda m: m["state"] == "FAULT", 10.0)
            other.inject("comm_loss", on=False)
        con_state = halt.upper() if halt == "pause" else "FAULT"
        page = _Page(con, {"theta": math.radians(40.0), "phi": 0.0})
        page.thread.start()
        try:
            status, answer = page.pick()
            assert status == 409 and "cannot move now" in answer["error"] and con_state[:5] in answer["error"], answer
            status, answer = con.request("POST", "api/move_cp", json.dumps(page.target).encode())
            assert status == 409 and "cannot move now" in answer["error"], answer
            if halt == "pause":
                other.resume()
            else:
                other.reset()
                other.enable()
                if not other.latest(P.OPERATING_STATE).value["is_homed"]:
                    other.home()
            # the home is not refused as "setpoint is moving", and nothing moves for 400 ticks (2 s)
            seen = 0

            def still(m) -> bool:
                nonlocal seen
                seen += 1
                assert math.degrees(m["theta"]) < 1.0, f"the wrist set off to theta {math.degrees(m['theta']):.1f} deg"
                return seen >= 400

            other.wait_for(P.MEASURED_CP, still, 15.0)
            assert page.answers == []  # nothing was kept to renew
        finally:
            page.close()
        assert con.stop() == 0
    finally:
        _stop(proc)


@browser_tests
def test_a_page_takes_the_stream_over_explicitly_and_the_first_page_is_told(controller, client_of, console, browser):
    _, endpoint = controller
    con = console(endpoint)
    other = client_of(endpoint)
    other.enable()
    other.home()
    foreign: list[str] = []
    first, second = open_console(browser, con, foreign), open_console(browser, con, foreign)
    for page in (first, second):
        text_is(page, "state", "ENABLED")
    first.check("#mode-servo")
    first.select_option("#jog-step", "10")
    first.click("#jog-px")
    first.wait_for_function(
        "() => document.getElementById('servo-state').textContent.includes('(this page) streaming')"
    )
    other.wait_for(P.MEASURED_CP, theta_near(10.0, 0.5), 15.0)
    second.check("#mode-servo")  # picks the measured pose: refused, and offered a take-over
    second.wait_for_selector("#takeover:not([hidden])")
    assert "page 1" in second.text_content("#takeover")
    second.click("#takeover")
    second.wait_for_function(
        "() => document.getElementById('servo-state').textContent.includes('(this page) streaming')"
    )
    first.wait_for_function(
        "() => document.getElementById('log').textContent.includes('took the stream over')"
        " || document.getElementById('log').textContent.includes('taken over')"
    )
    first.wait_for_function("() => !document.getElementById('servo-state').textContent.includes('(this page)')")
    other.pause()  # another operator's pause: both pages drop their targets
    for page in (first, second):
        text_is(page, "state", "PAUSED")
        page.wait_for_function("() => document.getElementById('servo-state').textContent.startsWith('not streaming')")
    assert foreign == []
    first.close()
    second.close()
