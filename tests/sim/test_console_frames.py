"""What a console page is shown, and for how long it may hold a slot (issues 34 and 28): sockets that answer
frames they never read lose their slots; a new page's first frame is the controller's state now; a page whose data
is older than the bound says STALE, greys the state and disables the controls that move the wrist; it shows who
streams and the masters' teleop_status, and the 3D view is the wrist as it is; a run asks before it resets a
FAULT. Real console, real controller, real zenoh."""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import math
import os
import signal
import threading

import pytest

from tests.support.console import _controller, _stop, browser_tests, open_console, text_is
from wristctl.controller import protocol as P
from wristctl.controller.launcher import free_port

pytestmark = pytest.mark.slow


def _in_thread(coro, timeout: float = 120.0):
    """Run `coro` on an event loop of its own thread (Playwright keeps one running on this thread)."""
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        return pool.submit(asyncio.run, coro).result(timeout=timeout)


def test_sockets_that_answer_frames_they_never_read_lose_their_slots(controller, console):
    """Issue 34, item 5: 16 sockets that sent "ack" on a timer and never read held every slot for the whole attack.
    An answer counts only if it names the frame (its nonce): blind acks keep no slot beyond STALE_S."""
    import aiohttp

    from wristctl.controller.console import MAX_BROWSERS, STALE_S

    _, endpoint = controller
    con = console(endpoint)
    ws_url = con.url + "ws"

    async def main() -> None:
        async with aiohttp.ClientSession() as s:
            hogs = [await s.ws_connect(ws_url, headers=con.auth) for _ in range(MAX_BROWSERS)]
            stop = asyncio.Event()

            async def blind(k: int) -> None:  # answers on a timer, whatever it was sent
                while not stop.is_set() and not hogs[k].closed:
                    for text in ("ack", "ack 0000000000000000", "ack ack"):
                        try:
                            await hogs[k].send_str(text)
                        except (ConnectionError, RuntimeError):
                            return
                    await asyncio.sleep(0.04)

            senders = [asyncio.create_task(blind(k)) for k in range(MAX_BROWSERS)]
            loop = asyncio.get_running_loop()
            start = loop.time()
            page = None
            while page is None:  # a real page is let in once the blind ones have been silent STALE_S
                try:
                    page = await s.ws_connect(ws_url, headers=con.auth)
                except aiohttp.WSServerHandshakeError as e:
                    assert e.status == 503
                    assert loop.time() - start < STALE_S + 20.0, "the blind sockets held every slot"
                    await asyncio.sleep(0.25)
            for _ in range(3):  # and it is sent frames as it applies them
                msg = await asyncio.wait_for(page.receive(), 10.0)
                assert msg.type == aiohttp.WSMsgType.TEXT
                await page.send_str("ack " + json.loads(msg.data)["nonce"])
            stop.set()
            for w in [*hogs, page]:
                await w.close()
            await asyncio.gather(*senders, return_exceptions=True)

    _in_thread(main())
    assert con.stop() == 0


def test_a_new_pages_first_frame_is_the_controllers_state_now(controller, client_of, console, tmp_path):
    """Issue 34, item 8: a new page first showed the frame cached when a page was last connected (a FAULT of 222 s
    before, the controller ENABLED). Its first frame is built when it connects; with no controller, it says that
    no state is known yet."""
    import aiohttp

    _, endpoint = controller
    con = console(endpoint)
    watcher = client_of(endpoint)
    watcher.wait_connected(15.0)

    async def first_frame(c) -> dict:
        async with aiohttp.ClientSession() as s, s.ws_connect(c.url + "ws", headers=c.auth) as ws:
            msg = await asyncio.wait_for(ws.receive(), 15.0)
            return json.loads(msg.data)["frame"]

    async def frames_until_disabled(c) -> None:
        async with aiohttp.ClientSession() as s, s.ws_connect(c.url + "ws", headers=c.auth) as ws:
            while True:
                msg = json.loads((await asyncio.wait_for(ws.receive(), 15.0)).data)
                await ws.send_str(("ack " + msg["nonce"]) if "nonce" in msg else "ack")
                if msg["frame"] and (msg["frame"]["state"] or {}).get("state") == "DISABLED":
                    return

    _in_thread(frames_until_disabled(con))  # a page saw DISABLED, and left
    watcher.enable()
    first = watcher.latest(P.OPERATING_STATE).value["stamp"]
    watcher.wait_for(P.OPERATING_STATE, lambda m: m["stamp"] > first, 5.0)  # the console has had it too
    frame = _in_thread(first_frame(con))
    assert frame is not None and frame["state"]["state"] == "ENABLED", frame and frame["state"]
    assert frame["state_age_s"] < 2.0
    # a console with no controller: its first frame says that nothing is known
    lone = console(f"tcp/127.0.0.1:{free_port()}")
    frame = _in_thread(first_frame(lone))
    assert frame is not None and frame["state"] is None and frame["age_s"] is None, frame
    assert con.stop() == 0 and lone.stop() == 0


def _stale_shown(page, on: bool, timeout: float = 20_000) -> None:
    page.wait_for_function(
        "(on) => document.body.classList.contains('stale') === on && document.getElementById('stale').hidden === !on",
        arg=on,
        timeout=timeout,
    )


@browser_tests
def test_a_page_whose_data_is_older_than_the_bound_says_stale_and_disables_its_controls(
    controller, client_of, console, browser
):
    """Issue 28: under load a page showed a green ENABLED 64 s behind reality. A controller that falls silent
    (stopped) or a console that does (stopped) makes the page say STALE with the age, grey the state and disable
    every control but pause and disable; --stale-s sets the bound."""
    proc, endpoint = controller
    con = console(endpoint, "--stale-s", "2.5")
    other = client_of(endpoint)
    other.enable()
    other.home()
    foreign: list[str] = []
    page = open_console(browser, con, foreign)
    text_is(page, "state", "ENABLED")
    _stale_shown(page, False)
    assert not page.is_disabled("#btn-home") and not page.is_disabled("#jog-px")
    os.kill(proc.pid, signal.SIGSTOP)  # the controller falls silent
    try:
        _stale_shown(page, True)
        banner = page.text_content("#stale")
        assert banner.startswith("STALE") and "bound 2.5 s" in banner, banner
        assert float(page.get_attribute("#stale", "data-age")) > 2.5
        for control in (
            "#btn-enable",
            "#btn-home",
            "#btn-resume",
            "#btn-reset",
            "#jog-px",
            "#mode-servo",
            "button.run",
        ):
            assert page.is_disabled(control), control
        for control in ("#btn-pause", "#btn-disable"):  # what stops the wrist stays, whatever the page shows
            assert not page.is_disabled(control), control
        assert page.evaluate("() => getComputedStyle(document.getElementById('state-panel')).filter").startswith(
            "grayscale"
        )
    finally:
        os.kill(proc.pid, signal.SIGCONT)
    _stale_shown(page, False)
    os.kill(con.proc.pid, signal.SIGSTOP)  # the console falls silent: the page's own clock says so
    try:
        _stale_shown(page, True)
    finally:
        os.kill(con.proc.pid, signal.SIGCONT)
    _stale_shown(page, False)
    assert foreign == []
    page.close()


@browser_tests
def test_the_page_shows_who_streams_the_masters_status_and_the_wrist_as_it_is(controller, client_of, console, browser):
    """Issue 28: with a master streaming, the page said "servo_cp: not streaming" (its own stream only), showed no
    teleop_status, and its 3D view was straight while the wrist stood at 41.5 deg."""
    from wristctl.config import load_config
    from wristctl.controller.transport import Bus, session_config

    _, endpoint = controller
    con = console(endpoint)
    other = client_of(endpoint)
    other.enable()
    other.home()
    foreign: list[str] = []
    page = open_console(browser, con, foreign)
    text_is(page, "state", "ENABLED")
    text_is(page, "streamers", "nobody")
    settings = load_config().controller.zenoh
    bus = Bus(session_config(settings, mode="peer", listen=[], connect=[endpoint]))
    stop = threading.Event()
    status = {
        "stamp": 0.0,
        "source": "master",
        "state": "FOLLOWING",
        "message": "clutch engaged: following",
        "saturated": False,
        "scale": 1.0,
    }

    def master() -> None:  # a teleoperation: its status, and its servo_cp stream to theta 40 deg
        k = 0
        while not stop.wait(0.01):
            if k % 50 == 0:
                bus.put("master/teleop_status", P.encode(status))
            other.servo_cp(theta=math.radians(40.0), phi=math.radians(30.0))
            k += 1

    th = threading.Thread(target=master, daemon=True)
    th.start()
    try:
        page.wait_for_function(
            "() => document.getElementById('streamers').textContent.includes('master master (FOLLOWING)')"
        )
        page.wait_for_function("() => document.getElementById('teleop').textContent.includes('clutch engaged')")
        assert "FOLLOWING" in page.text_content("#teleop")
        other.wait_for(P.MEASURED_CP, lambda m: abs(math.degrees(m["theta"]) - 40.0) < 0.5, 15.0)
        text_is(page, "m-theta", "40.0")
        # the 3D view: its end disk is tilted as measured (the normal of its top face, against the measured direction)
        tilt = page.evaluate(
            """() => {
                const f = window.wristctlConsole.frame, top = f.scene.disks[0].faces[1];
                const [a, b, c] = [top[0], top[8], top[16]];
                const u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]], v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
                const n = [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]];
                const len = Math.hypot(...n);
                return [Math.acos(Math.abs(n[2]) / len) * 180 / Math.PI, f.measured_cp.theta];
            }"""
        )
        assert abs(tilt[0] - tilt[1]) < 1.0 and abs(tilt[0] - 40.0) < 1.0, tilt
        # the page may not stream over the master
        status_code, answer = con.request("POST", "api/servo_cp", json.dumps({"theta": 0.1, "phi": 0.0}).encode())
        assert status_code == 409 and "master master (FOLLOWING)" in answer["error"], answer
        # a master that releases its clutch is said too
        status["state"], status["message"] = "CLUTCHED", "clutch released"
        page.wait_for_function("() => document.getElementById('teleop').textContent.includes('clutch released')")
    finally:
        stop.set()
        th.join(5.0)
        bus.close()
    assert foreign == []
    page.close()


@browser_tests
def test_the_run_button_asks_before_it_resets_a_fault(tmp_path, client_of, console, browser):
    """Issue 28: every run from the console's button reset a drive FAULT nobody had looked at. On a FAULT the page
    asks first; declined, nothing runs and the FAULT stays; the console itself refuses a run on a FAULT unless told
    to reset it."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    proc = _controller(tmp_path, "--listen", ep, "--fault-injection")
    try:
        con = console(ep)
        other = client_of(ep)
        other.enable()
        other.inject("comm_loss", on=True)
        other.wait_for(P.OPERATING_STATE, lambda m: m["state"] == "FAULT", 10.0)
        other.inject("comm_loss", on=False)
        status, answer = con.request("POST", "api/scenarios/step-response/run", b"{}")
        assert status == 409 and "FAULT" in answer["error"] and answer.get("fault"), answer
        foreign: list[str] = []
        page = open_console(browser, con, foreign)
        text_is(page, "state", "FAULT")
        asked: list[str] = []

        def decline(dialog) -> None:
            asked.append(dialog.message)
            dialog.dismiss()

        page.on("dialog", decline)
        page.wait_for_selector("#run-step-response", timeout=60_000)  # the list comes with /api/info
        page.click("#run-step-response")
        page.wait_for_function("() => document.getElementById('log').textContent.includes('not run')")
        assert len(asked) == 1 and "FAULT" in asked[0] and "Reset the fault" in asked[0], asked
        assert con.request("GET", "api/scenarios")[1]["runs"] == []
        assert other.latest(P.OPERATING_STATE).value["state"] == "FAULT"
        # accepted: the run resets the fault itself (scenario_runner's reset_faults) and says so
        page.remove_listener("dialog", decline)
        page.once("dialog", lambda dialog: dialog.accept())
        page.click("#run-step-response")
        page.wait_for_function("() => document.getElementById('log').textContent.includes('resetting the fault first')")
        other.wait_for(P.OPERATING_STATE, lambda m: m["state"] == "ENABLED", 30.0)
        assert foreign == []
        page.close()
        assert con.stop() == 0
    finally:
        _stop(proc)
