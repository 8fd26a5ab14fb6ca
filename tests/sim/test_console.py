"""The web console (`wristctl console`) in a real browser: headless Chromium (Debian's package) driven by
Playwright, against a real controller over zenoh on loopback. The page shows the state, its buttons
enable and home the wrist, a jog moves it (the 3D view and the plots follow), a servo_cp stream from the
page moves it, a scenario runs from the page and links its report, a monitor's page has no controls,
and bad requests are answered with what was wrong."""

from __future__ import annotations

import json
import math
import signal
import urllib.error
import urllib.request

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.support.console import (
    CANVAS_HASH,
    Console,
    browser_tests,
    changed,
    log_has,
    open_console,
    plotted_near,
    text_is,
)
from wristctl.controller import protocol as P
from wristctl.controller.client import WristClient

pytestmark = pytest.mark.slow


@browser_tests
def test_operator_page_enables_homes_jogs_and_streams(controller, client_of, console, browser, tmp_path):
    _, endpoint = controller
    watcher = client_of(endpoint)
    con = console(endpoint)
    foreign: list[str] = []
    page = open_console(browser, con, foreign)

    text_is(page, "state", "DISABLED")
    assert page.locator("#controls").count() == 1
    # a command the controller refuses shows on the page's log, with the controller's reason
    page.click("#btn-home")
    log_has(page, "home rejected")
    page.click("#btn-enable")
    text_is(page, "state", "ENABLED")
    page.click("#btn-home")
    text_is(page, "homed", "yes")
    text_is(page, "busy", "no")
    watcher.wait_for(P.MEASURED_CP, lambda m: m["theta"] < math.radians(0.2), timeout=10.0)
    text_is(page, "m-theta", "0.0")
    view_before = page.evaluate(CANVAS_HASH, ["view3d", 60])
    theta_before = page.evaluate(CANVAS_HASH, ["plot-theta", 0])

    # two jogs of 10 degrees towards +x: move_cp to theta 20, phi 0
    page.select_option("#jog-step", "10")
    page.click("#jog-px")
    page.click("#jog-px")
    text_is(page, "t-theta", "20.0")
    m = watcher.wait_for(
        P.MEASURED_CP,
        lambda m: abs(math.degrees(m["theta"]) - 20.0) < 0.3 and abs(math.degrees(m["phi"])) < 1.0,
        timeout=15.0,
    )
    assert abs(math.degrees(m.value["phi"])) < 1.0
    text_is(page, "m-theta", "20.0")
    plotted_near(page, "plot-theta", 1, 20.0, 0.3)  # the measured series
    plotted_near(page, "plot-theta", 0, 20.0, 0.3)  # the commanded one
    changed(page, "view3d", 60, view_before)
    changed(page, "plot-theta", 0, theta_before)

    # servo_cp: the console streams the page's target; two jogs towards +y lead to theta 28.3, phi 45
    page.check("#mode-servo")
    page.click("#jog-py")
    page.click("#jog-py")
    page.wait_for_function("() => document.getElementById('servo-state').textContent.includes('(this page) streaming')")
    watcher.wait_for(
        P.MEASURED_CP,
        lambda m: abs(math.degrees(m["phi"]) - 45.0) < 0.5 and abs(math.degrees(m["theta"]) - math.hypot(20, 20)) < 0.5,
        timeout=15.0,
    )
    plotted_near(page, "plot-phi", 1, 45.0, 0.5)
    page.check("#mode-move")  # the stream stops, the controller's watchdog holds the wrist and says so
    page.wait_for_function("() => document.getElementById('servo-state').textContent.startsWith('not streaming')")
    log_has(page, "watchdog")
    page.screenshot(path=str(tmp_path / "console.png"), full_page=True)

    # the built-in scenarios are listed, each with its run button (running one: the test below, in make test-long)
    page.wait_for_selector("#run-tremor-hold")
    assert page.locator("button.run").count() == len(con.info["scenarios"]) >= 7

    assert foreign == [], f"the page asked for something from elsewhere: {foreign}"
    page.close()
    assert con.stop() == 0, con.log.read_text()


@browser_tests
@pytest.mark.long
def test_a_scenario_runs_from_the_page_and_its_report_is_linked(controller, console, browser):
    _, endpoint = controller
    con = console(endpoint)
    foreign: list[str] = []
    page = open_console(browser, con, foreign)
    text_is(page, "state", "DISABLED")
    page.click("#run-tremor-hold")  # the run enables and homes the wrist itself
    text_is(page, "last-tremor-hold", "running\u2026")
    link = page.wait_for_selector("#last-tremor-hold a.report-link", timeout=120_000)
    href = link.get_attribute("href")
    report = page.context.request.get(con.url.rstrip("/") + href)
    assert report.status == 200
    body = report.text()
    assert "tremor-hold" in body and '<img src="tracking.png"' in body
    image = page.context.request.get(con.url.rstrip("/") + href + "tracking.png")
    assert image.status == 200 and image.body()[:4] == b"\x89PNG"
    summary = page.context.request.get(con.url.rstrip("/") + href + "summary.md")  # shown, not downloaded
    assert summary.status == 200 and summary.headers["content-type"].startswith("text/plain")
    assert "tremor-hold" in summary.text()
    log_has(page, "tremor-hold: done")
    status, body = con.request("POST", "api/scenarios/tremor-hold/run", b"{}")
    assert status == 202 and body["state"] == "running"
    status, body = con.request("POST", "api/scenarios/step-response/run", b"{}")
    assert status == 409 and "tremor-hold is running" in body["error"]
    assert foreign == []
    page.close()


@browser_tests
def test_a_monitors_page_shows_no_controls(secured, console, browser):
    _, ep, secrets = secured
    con = console(ep, "--secrets", str(secrets), "--user", "monitor")
    assert con.info["user"] == "monitor" and con.info["commands"] == []
    foreign: list[str] = []
    page = open_console(browser, con, foreign)
    text_is(page, "state", "DISABLED")
    page.wait_for_selector("#scenario-tremor-hold")  # the scenarios are listed, without a run button
    assert page.locator("button").count() == 0
    for absent in ("#controls", "#picker", "#jog", "input", "select"):
        assert page.locator(absent).count() == 0, absent
    # the console refuses a monitor's command itself; the state changes only when the operator commands
    status, body = con.request("POST", "api/command", json.dumps({"command": "enable"}).encode())
    assert status == 403 and "monitor" in body["error"]
    status, body = con.request("POST", "api/scenarios/tremor-hold/run", b"{}")
    assert status == 403
    with WristClient(connect=[ep], secrets=str(secrets), principal="operator") as op:
        op.wait_connected(15.0)
        assert op.latest(P.OPERATING_STATE).value["state"] == "DISABLED"
        op.enable()
        text_is(page, "state", "ENABLED")
    assert foreign == []
    page.close()


_FIELDS = st.sampled_from(
    [
        "command",
        "theta",
        "phi",
        "direction",
        "orientation",
        "seq",
        "stamp",
        "rate_hz",
        "x",
        "",
        "stream",
        "take_over",
        "reset_faults",
    ]
)
_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=12),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=10,
)
_BODIES = st.one_of(
    st.binary(max_size=300),
    st.dictionaries(_FIELDS, _VALUES, max_size=4).map(lambda d: json.dumps(d).encode()),
    st.sampled_from([b"NaN", b"[1e999]", b'{"theta": -Infinity, "phi": 0}', b"{}", b"null", b'"x"']),
    st.tuples(st.sampled_from(["stream", "take_over", "reset_faults"]), _VALUES).map(
        lambda kv: json.dumps({"theta": 0.1, "phi": 0.0, kv[0]: kv[1]}).encode()
    ),
)


@settings(max_examples=150, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(
    path=st.sampled_from(["api/command", "api/move_cp", "api/servo_cp", "api/servo_cp/stop", "api/scenarios/x/run"]),
    body=_BODIES,
)
def test_any_body_is_answered_with_an_accept_or_an_error_that_names_what_was_wrong(served_console, path, body):
    """The README's promise, searched by hypothesis: whatever a request's body, the answer is 202 or a 4xx whose
    JSON names what was wrong, never a server error and never a dropped connection."""
    status, answer = served_console.request("POST", path, body)
    assert status in (200, 202, 400, 404, 409, 413, 415), (status, answer, body)
    if status >= 400:
        assert isinstance(answer, dict) and isinstance(answer.get("error"), str) and answer["error"], answer


@pytest.fixture(scope="module")
def served_console(tmp_path_factory):
    """A controller in this process and `wristctl console` on it, shared by the examples of the property test."""
    from tests.sim.conftest import service_in_process

    with service_in_process() as (_, endpoint):
        con = Console(tmp_path_factory.mktemp("console"), endpoint)
        yield con
        assert con.stop() == 0


def test_bad_requests_are_answered_with_what_was_wrong(inproc, console):
    _, endpoint = inproc  # in this process: no browser here
    con = console(endpoint)

    def post(path: str, payload, ctype: str | None = "application/json"):
        body = payload if isinstance(payload, bytes) else json.dumps(payload).encode()
        return con.request("POST", path, body, ctype)

    cases = [
        (post("api/command", {"command": "fly"}), 400, "'fly' is not one of enable"),
        (post("api/command", {"command": "enable", "now": True}), 400, '{"command": NAME}'),
        (post("api/command", b"{enable"), 400, "malformed JSON"),
        (post("api/move_cp", b'{"theta": ' + b"9" * 4000 + b', "phi": 0}'), 400, "theta: an integer of 4000 digits"),
        (post("api/move_cp", b"[" * 2000 + b"]" * 2000), 400, "nests too deeply"),
        (post("api/move_cp", b'{"theta": NaN, "phi": 0}'), 400, "NaN is not a finite number"),
        (post("api/command", {"command": "enable"}, ctype="text/plain"), 415, "application/json"),
        (post("api/move_cp", {"theta": "a", "phi": 0}), 400, "theta: must be a number"),
        (post("api/move_cp", {"theta": 4.0, "phi": 0}), 400, "theta: 4.0 is outside"),
        (post("api/move_cp", {"theta": 0.1, "phi": 0, "roll": 1}), 400, "unknown field(s) roll"),
        (post("api/servo_cp", {"direction": [0, 0, 0]}), 400, "no finite, non-zero length"),
        (post("api/servo_cp", [1, 2]), 400, "must be a JSON object"),
        (post("api/scenarios/nope/run", {}), 404, "no built-in scenario 'nope'"),
        (post("api/command", b"x" * 10000), 413, "larger than 4096 bytes"),
        (con.request("GET", "api/nothing"), 404, "no such path /api/nothing"),
        (con.request("GET", "api/command"), 405, "GET is not allowed"),
        (con.request("GET", "reports/nothing/"), 404, "no scenario run 'nothing'"),
    ]
    for (status, body), want_status, fragment in cases:
        assert status == want_status, (status, body, fragment)
        assert fragment in body["error"], (body, fragment)
    # a request from another origin is refused on every route that acts, whatever its body: a web page
    # elsewhere can neither drive the wrist through the browser nor stop the console's stream (a form or a
    # "no-cors" fetch sends text/plain or a form's body without asking first)
    for path in ("api/command", "api/move_cp", "api/servo_cp", "api/servo_cp/stop", "api/scenarios/step-response/run"):
        for ctype, data in (
            ("application/json", b'{"command": "enable"}'),
            ("text/plain", b"x"),
            ("application/x-www-form-urlencoded", b"a=b"),
        ):
            req = urllib.request.Request(con.url + path, data=data, method="POST", headers=con.auth)
            req.add_header("Content-Type", ctype)
            for origin in ("http://example.invalid", f"HTTP://127.0.0.1:{con.port}", f"ftp://127.0.0.1:{con.port}"):
                req.remove_header("Origin")
                req.add_header("Origin", origin)
                with pytest.raises(urllib.error.HTTPError) as e:
                    urllib.request.urlopen(req, timeout=10.0)
                assert e.value.code == 403 and "another origin" in json.loads(e.value.read())["error"], (path, origin)
    # nor may another site's page read the telemetry or take a browser's slot
    req = urllib.request.Request(con.url + "ws", headers={"Origin": "http://example.invalid", **con.auth})
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(req, timeout=10.0)
    assert e.value.code == 403
    # a request addressed to another name (a rebound DNS name resolving to 127.0.0.1) is refused too
    for path, data in (("api/info", None), ("api/command", b'{"command": "enable"}')):
        req = urllib.request.Request(con.url + path, data=data, method="POST" if data else "GET", headers=con.auth)
        req.add_header("Content-Type", "application/json")
        req.add_header("Host", f"rebound.example.invalid:{con.port}")
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(req, timeout=10.0)
        assert e.value.code == 403 and "is refused" in json.loads(e.value.read())["error"]
    # a good one is accepted
    status, body = post("api/command", {"command": "enable"})
    assert status == 202 and body == {"sent": "enable"}
    assert con.stop() == 0


def test_a_servo_stream_the_controllers_state_ended_does_not_set_off_again_once_it_is_ready(
    controller, client_of, console
):
    """Another operator disables the wrist while a page streams; after enable and home the page's renewals of its
    old target must not move the wrist: only a new target starts a stream."""
    import threading

    _, endpoint = controller
    con = console(endpoint)
    other = client_of(endpoint)
    other.enable()
    other.home()
    stop = threading.Event()
    answered = threading.Condition()
    answers: list[int] = []
    target = {"theta": math.radians(20.0), "phi": 0.0}

    def page() -> None:  # a page in servo mode picks a target, then renews its stream every 250 ms, as console.js does
        stream = None
        while not stop.is_set():
            body = target if stream is None else {**target, "stream": stream}
            status, answer = con.request("POST", "api/servo_cp", json.dumps(body).encode())
            stream = stream or answer.get("stream")
            with answered:
                answers.append(status)
                answered.notify_all()
            stop.wait(0.25)

    def theta_near(deg: float, tol: float):
        return lambda m: abs(math.degrees(m["theta"]) - deg) < tol

    th = threading.Thread(target=page, daemon=True)
    th.start()
    try:
        other.wait_for(P.MEASURED_CP, theta_near(20.0, 0.5), 15.0)
        other.disable()
        with answered:  # the console sees the state and drops the target: its renewals are refused from then on
            assert answered.wait_for(lambda: 409 in answers, 15.0), answers
            k = answers.index(409)
        other.enable()
        other.home()
        with answered:  # two seconds of renewals after it is ready again
            n = len(answers)
            assert answered.wait_for(lambda: len(answers) >= n + 8, 15.0), answers[k:]
            after = answers[k:]
        assert set(after) == {409}, after
        theta = math.degrees(other.latest(P.MEASURED_CP).value["theta"])
        assert theta < 1.0, f"the wrist set off again by itself to theta {theta:.1f} deg"
    finally:
        stop.set()
        th.join(5.0)
    # a new target is a new stream
    status, _ = con.request("POST", "api/servo_cp", json.dumps({"theta": math.radians(10.0), "phi": 0.0}).encode())
    assert status == 202
    other.wait_for(P.MEASURED_CP, theta_near(10.0, 1.0), 15.0)
    assert con.stop() == 0


def test_sockets_that_never_apply_a_frame_give_their_slots_to_a_new_page(inproc, console):
    """All MAX_BROWSERS slots taken by sockets that never acknowledge a frame: a new page is refused only until
    the oldest of them has been silent STALE_S, then it takes that one's slot and is sent frames."""
    import asyncio

    import aiohttp

    from wristctl.controller.console import MAX_BROWSERS, MAX_INFLIGHT, STALE_S

    _, endpoint = inproc
    con = console(endpoint)
    ws_url = con.url + "ws"

    async def main() -> None:
        async with aiohttp.ClientSession() as s:
            hogs = [await s.ws_connect(ws_url, headers=con.auth) for _ in range(MAX_BROWSERS)]
            got = [0] * MAX_BROWSERS
            every = asyncio.Event()

            async def drain(k: int) -> None:  # reads (so the console's pings are answered), never acknowledges
                async for msg in hogs[k]:
                    if msg.type == aiohttp.WSMsgType.TEXT:
                        got[k] += 1
                        if min(got) >= MAX_INFLIGHT:
                            every.set()

            drains = [asyncio.create_task(drain(k)) for k in range(MAX_BROWSERS)]
            await asyncio.wait_for(every.wait(), 20.0)  # each is sent MAX_INFLIGHT frames, then nothing
            t_full = asyncio.get_running_loop().time()
            with pytest.raises(aiohttp.WSServerHandshakeError) as e:
                await s.ws_connect(ws_url, headers=con.auth)
            assert e.value.status == 503
            await asyncio.sleep(max(0.0, t_full + STALE_S + 0.5 - asyncio.get_running_loop().time()))
            page = await s.ws_connect(ws_url, headers=con.auth)  # a slot is given up for it
            for _ in range(3):  # and it is sent frames as it applies them
                msg = await asyncio.wait_for(page.receive(), 10.0)
                assert msg.type == aiohttp.WSMsgType.TEXT
                await page.send_str("ack " + json.loads(msg.data)["nonce"])
            done, _ = await asyncio.wait(drains, timeout=2.0)
            assert len(done) == 1 and sum(w.closed for w in hogs) == 1  # the one whose slot it took, closed
            assert max(got) == MAX_INFLIGHT
            for w in [*hogs, page]:
                await w.close()
            await asyncio.gather(*drains, return_exceptions=True)

    # in a thread of its own: the browser tests' Playwright keeps an event loop running on this one
    import concurrent.futures

    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        pool.submit(asyncio.run, main()).result(timeout=120.0)
    assert con.stop() == 0


def test_the_console_stops_cleanly_on_sigint_while_a_scenario_it_started_runs(controller, client_of, console):
    """The scenario's stream is stopped and its thread joined before the interpreter ends: a zenoh session cut off
    in native code at exit aborted the process (exit 134, "FATAL: exception not rethrown")."""
    _, endpoint = controller
    con = console(endpoint)
    other = client_of(endpoint)
    other.enable()
    other.home()
    status, run = con.request("POST", "api/scenarios/step-response/run", b"{}")
    assert status == 202 and run["state"] == "running"
    other.wait_for(P.SETPOINT_JS, lambda m: max(abs(v) for v in m["velocity"]) > 0.1, 15.0)  # it streams
    con.proc.send_signal(signal.SIGINT)
    assert con.proc.wait(timeout=30.0) == 0, con.log.read_text()[-2000:]
    assert "FATAL" not in con.log.read_text()
