"""What the web console's tests share: `wristctl console` as a user starts it (`Console`), a controller in a
process of its own (`_controller`, and the `controller` and `secured` fixtures), the headless browser and the
helpers that wait on a page. Used by tests/sim/test_console*.py; tests/conftest.py registers it as a plugin,
so its fixtures (`console`, `controller`, `secured`, `browser`) need no import."""

from __future__ import annotations

import gc
import json
import re
import shutil
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from wristctl.config import DEFAULT_DIR
from wristctl.controller.launcher import free_port, terminate
from wristctl.controller.security import init_secrets

WRISTCTL = str(Path(sys.executable).with_name("wristctl"))

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
try:
    import playwright.sync_api as pw
except ImportError:  # the test extra was not installed
    pw = None  # type: ignore[assignment]

browser_tests = pytest.mark.skipif(
    CHROMIUM is None or pw is None,
    reason="headless Chromium is not installed (.ci/run and `make install` install Debian's chromium) "
    "or the playwright package is missing",
)
#: A pixel hash of a canvas below its first rows (the 3D view writes the measured angles there as text).
_HASH_BODY = """
  const c = document.getElementById(id);
  const d = c.getContext('2d').getImageData(0, top, c.width, c.height - top).data;
  let hash = 0;
  for (let i = 0; i < d.length; i += 4) hash = (Math.imul(hash, 31) + d[i] + 7 * d[i + 1] + 13 * d[i + 2] + 17 * d[i + 3]) | 0;
"""
CANVAS_HASH = "([id, top]) => {" + _HASH_BODY + "return hash; }"
CANVAS_CHANGED = "([id, top, before]) => {" + _HASH_BODY + "return hash !== before; }"


class Console:
    """`wristctl console` as a user starts it, on a free port, its output in a file."""

    def __init__(self, tmp_path: Path, endpoint: str, *extra: str) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}/"
        self.log = tmp_path / f"console-{self.port}.log"
        self.token_file = tmp_path / f"console-{self.port}.token"
        cmd = [WRISTCTL, "console", "--connect", endpoint, "--port", str(self.port)]
        cmd += ["--reports", str(tmp_path / "reports"), "--token-file", str(self.token_file)]
        if "--stale-s" not in extra:
            # a page on this shared two-core machine often falls 0.5 s behind (and is then STALE, its controls
            # disabled): the tests of other things must not depend on the load; the STALE test sets its bound
            cmd += ["--stale-s", "10"]
        cmd += extra
        with open(self.log, "wb") as f:
            self.proc = subprocess.Popen(cmd, stdout=f, stderr=f)
        deadline = time.monotonic() + 30.0
        self.token = ""
        while True:
            try:
                self.token = self.token or self.token_file.read_text().strip()
                req = urllib.request.Request(self.url + "api/info", headers=self.auth)
                with urllib.request.urlopen(req, timeout=2.0) as r:
                    self.info = json.loads(r.read())
                    break
            except OSError:
                pass
            assert self.proc.poll() is None, f"the console exited: {self.log.read_text()}"
            assert time.monotonic() < deadline, f"the console did not serve within 30 s: {self.log.read_text()}"
            time.sleep(0.1)  # polling the port until the server is up, with a deadline
        self.login_url = f"{self.url}?token={self.token}"

    @property
    def auth(self) -> dict[str, str]:
        """The header of a client that holds the console's token (read from its 0600 file, as its user can)."""
        return {"Authorization": f"Bearer {self.token}"}

    def request(
        self,
        method: str,
        path: str,
        body: bytes | None = None,
        ctype: str | None = "application/json",
        headers: dict[str, str] | None = None,
    ):
        """(status, decoded JSON body) of one request, with the token unless `headers` say otherwise."""
        req = urllib.request.Request(self.url + path.lstrip("/"), data=body, method=method)
        for k, v in (self.auth if headers is None else headers).items():
            req.add_header(k, v)
        if ctype:
            req.add_header("Content-Type", ctype)
        try:
            with urllib.request.urlopen(req, timeout=10.0) as r:
                return r.status, json.loads(r.read() or b"null")
        except urllib.error.HTTPError as e:
            return e.code, json.loads(e.read() or b"null")

    def stop(self) -> int:
        return terminate(self.proc)


@pytest.fixture()
def console(tmp_path):
    made: list[Console] = []

    def start(endpoint: str, *extra: str) -> Console:
        c = Console(tmp_path, endpoint, *extra)
        made.append(c)
        return c

    yield start
    for c in made:
        c.stop()


def _controller(tmp_path: Path, *args: str):
    """`wristctl run` in a process of its own (the browser's driver shares no interpreter with its loop), under
    SCHED_FIFO where the system allows it (as on a lab PC), with the simulated drive's watchdog at 1 s instead
    of 0.1 s: a stall of this shared machine must not FAULT the wrist while a page is being tested."""
    config = tmp_path / "config"
    if not config.exists():
        shutil.copytree(DEFAULT_DIR, config, ignore=shutil.ignore_patterns("*.py", "__pycache__"))
        hal = config / "hal.toml"
        text, n = re.subn(r"(?m)^watchdog_timeout_s = 0\.1 ", "watchdog_timeout_s = 1.0 ", hal.read_text())
        assert n == 1, "hal.toml: [sim] watchdog_timeout_s not found"
        hal.write_text(text)
    with open(tmp_path / "wristctl-run.log", "ab") as f:
        p = subprocess.Popen([WRISTCTL, "run", "--realtime", "--config", str(config), *args], stdout=f, stderr=f)
    return p


def _stop(p: subprocess.Popen) -> None:
    terminate(p)


@pytest.fixture()
def controller(tmp_path):
    """A controller on the sim backend and its endpoint."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    p = _controller(tmp_path, "--listen", ep)
    yield p, ep
    _stop(p)


@pytest.fixture(scope="module")
def browser():
    with pw.sync_playwright() as p:
        b = p.chromium.launch(
            executable_path=CHROMIUM, headless=True, args=["--no-sandbox", "--disable-dev-shm-usage", "--disable-gpu"]
        )
        yield b
        b.close()
    gc.collect()  # Playwright's objects, collected here rather than in the middle of a later test's stream


def open_page(browser, url: str, foreign: list[str], base: str | None = None):
    """A new page at `url`; what it asks for outside `base` (default `url`) is appended to `foreign`."""
    base = base or url
    page = browser.new_page(viewport={"width": 1400, "height": 1150})
    page.set_default_timeout(20_000)
    page.on(
        "request",
        lambda r: (
            None if r.url.startswith(base) or r.url.startswith(base.replace("http", "ws")) else foreign.append(r.url)
        ),
    )
    page.goto(url, timeout=60_000)  # a loaded machine (make test on two cores) can take long to load a page
    return page


def open_console(browser, con: Console, foreign: list[str]):
    """A page that opened the URL the console printed (with its token): it then holds the console's cookie."""
    page = open_page(browser, con.login_url, foreign, base=con.url)
    page.wait_for_url(
        con.url, timeout=60_000
    )  # the console set its cookie and sent the page on to / (the token left the address)
    return page


def text_is(page, element: str, expected: str, timeout: float = 20_000) -> None:
    page.wait_for_function(
        "([id, t]) => document.getElementById(id).textContent === t", arg=[element, expected], timeout=timeout
    )


def log_has(page, fragment: str, timeout: float = 20_000) -> None:
    page.wait_for_function(
        "(t) => document.getElementById('log').textContent.includes(t)", arg=fragment, timeout=timeout
    )


def changed(page, canvas: str, top: int, before: int, timeout: float = 20_000) -> None:
    """Wait until the canvas's pixels (below row `top`) differ from the hash `before`."""
    page.wait_for_function(CANVAS_CHANGED, arg=[canvas, top, before], timeout=timeout)


def plotted_near(page, chart: str, series: int, value: float, tol: float, timeout: float = 20_000) -> None:
    """The chart's newest sample of `series` is within `tol` of `value`."""
    page.wait_for_function(
        """([id, k, v, tol]) => {
            const last = document.getElementById(id).dataset.last;
            if (!last) return false;
            const x = JSON.parse(last)[k];
            return x !== null && Math.abs(x - v) <= tol;
        }""",
        arg=[chart, series, value, tol],
        timeout=timeout,
    )


@pytest.fixture()
def secured(tmp_path):
    """Credentials made as `wristctl secure init` makes them, and `wristctl run` in the secured profile."""
    secrets = init_secrets(tmp_path / "secrets")
    ep = f"tls/127.0.0.1:{free_port()}"
    p = _controller(tmp_path, "--secure", "--secrets", str(secrets), "--listen", ep)
    yield p, ep, secrets
    _stop(p)
