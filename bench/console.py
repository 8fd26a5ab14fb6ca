"""The web console in a browser: how often the page updates, and how late it shows what the controller said.

A `wristctl run --realtime` process (its simulated drive's watchdog at 1 s: a stall of a shared
machine must not FAULT the wrist while the page is measured), a `wristctl console` process in front of it, and the page open in headless
Chromium (Debian's, driven by Playwright) while this process streams a 30-degree cone at 200 Hz to
the controller. Figures over the measured window:

- the page's update rate: frames the page applied to its DOM and canvases per second (goal >= 20 Hz);
- the delay from a feedback message to the DOM: for each new measured_cp the page shows, the time
  from the message's stamp (when the controller sampled it) to the end of that frame's DOM update,
  p50 and p99 (the same machine's clock on both sides);
- beside them, the feedback rate of measured_cp as a client of the controller receives it;
- the CPU the console process used (fraction of one core).

``--screenshots DIR`` also saves DIR/console.png (the operator's page) and DIR/console-monitor.png (a
monitor's page, a second console with ``--user monitor``). Skipped when Chromium is not installed.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np

from wristctl.config import DEFAULT_DIR
from wristctl.controller import protocol as P
from wristctl.controller.client import WristClient
from wristctl.controller.launcher import free_port, terminate

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from bench.common import machine  # noqa: E402

WRISTCTL = str(Path(sys.executable).with_name("wristctl"))
GOAL_HZ = 20.0


def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def start_console(endpoint: str, log, *extra: str) -> tuple[subprocess.Popen, str]:
    """A `wristctl console` process and the URL that logs a browser in (with its per-start token, read from
    the token file the console writes, as an operator's browser is given it)."""
    port = free_port()
    url = f"http://127.0.0.1:{port}/"
    token_file = Path(tempfile.mkdtemp(prefix="wristctl-bench-console-")) / "token"
    p = subprocess.Popen(
        [WRISTCTL, "console", "--connect", endpoint, "--port", str(port), "--token-file", str(token_file), *extra],
        stdout=log,
        stderr=log,
    )
    deadline = time.monotonic() + 30.0
    while True:
        try:
            try:
                with urllib.request.urlopen(url + "api/info", timeout=2.0):
                    pass
            except urllib.error.HTTPError:
                pass  # an answer (the API asks for the token): the server is up
            return p, f"{url}?token={token_file.read_text().strip()}"
        except OSError:
            if p.poll() is not None or time.monotonic() > deadline:
                raise SystemExit(f"the console did not start (exit {p.poll()})") from None
            time.sleep(0.1)  # polling the port until the server is up


def stop(p: subprocess.Popen | None) -> None:
    if p is not None:
        terminate(p)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=15.0, help="measured window (default 15)")
    ap.add_argument("--screenshots", metavar="DIR", help="save console.png and console-monitor.png there")
    args = ap.parse_args()
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        print("skipped: chromium is not installed (apt-get install chromium)")
        return 0
    from playwright.sync_api import sync_playwright

    print(f"machine: {machine()}")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log_path = Path(tempfile.gettempdir()) / "wristctl-bench-console.log"
    log = open(log_path, "wb")  # the processes' output, to read when something fails
    # the simulated drive's watchdog at 1 s instead of 0.1 s: a stall of a shared machine must not FAULT the
    # wrist while the page is measured (the loop's own figures are bench/controller.py's)
    config = Path(tempfile.mkdtemp()) / "config"
    shutil.copytree(DEFAULT_DIR, config, ignore=shutil.ignore_patterns("*.py", "__pycache__"))
    hal = config / "hal.toml"
    hal.write_text(re.sub(r"(?m)^watchdog_timeout_s = 0\.1 ", "watchdog_timeout_s = 1.0 ", hal.read_text()))
    ctl = subprocess.Popen(
        [WRISTCTL, "run", "--realtime", "--config", str(config), "--listen", endpoint], stdout=log, stderr=log
    )
    con = mon = None
    client = None
    stop_stream = threading.Event()
    try:
        arrivals: list[float] = []
        client = WristClient(
            connect=[endpoint], on_message=lambda n, m, t: arrivals.append(t) if n == P.MEASURED_CP else None
        )
        client.wait_connected(30.0)
        con, url = start_console(endpoint, log)
        client.enable()
        client.home()
        client.move_cp(theta=math.radians(30), phi=0.0, timeout=15.0)

        def cone() -> None:
            start = time.monotonic()
            k = 0
            while not stop_stream.is_set():
                due = start + k / 200.0
                now = time.monotonic()
                if due > now:
                    time.sleep(due - now)  # pacing on absolute deadlines
                t = due - start
                client.servo_cp(theta=math.radians(30), phi=2 * math.pi * 0.25 * t)
                k += 1

        streamer = threading.Thread(target=cone, daemon=True)
        streamer.start()
        with sync_playwright() as pw:
            browser = pw.chromium.launch(
                executable_path=chromium,
                headless=True,
                args=["--no-sandbox", "--disable-dev-shm-usage", "--disable-gpu"],
            )
            page = browser.new_page(viewport={"width": 1400, "height": 1150})
            page.goto(url, timeout=60_000)  # a loaded machine can take long to load a page
            page.wait_for_function("() => document.getElementById('state').textContent !== '-'", timeout=30_000)
            page.wait_for_function("() => window.wristctlConsole.delays.length > 50", timeout=30_000)
            m0 = page.evaluate("() => [window.wristctlConsole.frames, window.wristctlConsole.delays.length]")
            n0, c0, t0 = len(arrivals), cpu_seconds(con.pid), time.monotonic()
            page.wait_for_timeout(args.seconds * 1000)  # the measured window
            elapsed = time.monotonic() - t0
            n1, c1 = len(arrivals), cpu_seconds(con.pid)
            state = page.evaluate("() => document.getElementById('state').textContent")
            frames, delays = page.evaluate(
                "([f0, d0]) => [window.wristctlConsole.frames - f0, window.wristctlConsole.delays.slice(d0)]", m0
            )
            if args.screenshots:
                out = Path(args.screenshots)
                out.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(out / "console.png"), full_page=True)
                page.close()
                mon, murl = start_console(endpoint, log, "--user", "monitor")
                mpage = browser.new_page(viewport={"width": 1400, "height": 1000})
                mpage.goto(murl, timeout=60_000)
                mpage.wait_for_function("() => window.wristctlConsole.frames > 50", timeout=60_000)
                mpage.screenshot(path=str(out / "console-monitor.png"), full_page=True)
                print(f"wrote {out / 'console.png'} and {out / 'console-monitor.png'}")
            browser.close()
    finally:
        stop_stream.set()
        if client is not None:
            client.close()
        stop(mon)
        stop(con)
        stop(ctl)
    d = np.asarray(delays) * 1e3
    rate = frames / elapsed
    print(f"measured window: {elapsed:.1f} s, a 30-degree cone streamed at 200 Hz; the page showed {state}")
    print(f"page update rate: {rate:.1f} Hz ({frames} frames; the console pushes at 25 Hz)")
    print(f"feedback rate (measured_cp at a client): {(n1 - n0) / elapsed:.1f} Hz")
    print(
        f"feedback message -> DOM delay: p50 {np.percentile(d, 50):.1f} ms, p99 {np.percentile(d, 99):.1f} ms "
        f"({len(d)} measured_cp shown; the feedback period is 5 ms, the push period 40 ms)"
    )
    print(f"console process CPU: {(c1 - c0) / elapsed * 100:.0f} % of one core")
    print(f"goal: page update rate >= {GOAL_HZ:g} Hz: {'met' if rate >= GOAL_HZ else 'NOT MET'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
