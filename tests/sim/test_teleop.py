"""The keyboard console driven in a real terminal (tmux): keys enable, home and tilt the wrist."""

from __future__ import annotations

import math
import shutil
import subprocess
import time

import pytest

from tests.sim.conftest import WRISTCTL
from wristctl.controller import protocol as P

pytestmark = pytest.mark.skipif(shutil.which("tmux") is None, reason="tmux is not installed (.ci/run installs it)")


def _pane(session: str) -> str:
    return subprocess.run(["tmux", "capture-pane", "-p", "-t", session], capture_output=True, text=True).stdout


def _wait_screen(session: str, text: str, timeout: float = 15.0) -> str:
    deadline = time.monotonic() + timeout
    while True:
        screen = _pane(session)
        if text in screen:
            return screen
        if time.monotonic() > deadline:
            raise AssertionError(f"{text!r} not on screen within {timeout} s:\n{screen}")
        time.sleep(0.05)  # polling the terminal's screen, with a deadline


def _keys(session: str, *keys: str) -> None:
    subprocess.run(["tmux", "send-keys", "-t", session, *keys], check=True)


@pytest.mark.slow
def test_keyboard_console_enables_homes_and_tilts_the_wrist(inproc, client_of):
    _, endpoint = inproc
    monitor = client_of(endpoint)
    session = f"wristctl-teleop-{int(time.time() * 1000) % 100000}"
    subprocess.run(
        [
            "tmux",
            "new-session",
            "-d",
            "-s",
            session,
            "-x",
            "130",
            "-y",
            "30",
            f"{WRISTCTL} teleop keyboard --connect {endpoint}",
        ],
        check=True,
    )
    try:
        _wait_screen(session, "state: DISABLED")
        _keys(session, "e")
        _wait_screen(session, "state: ENABLED")
        _keys(session, "h")
        _wait_screen(session, "homed: True  busy: False")
        _wait_screen(session, "streaming: yes")
        for _ in range(10):
            _keys(session, "Up")
        _wait_screen(session, "commanded: theta   20.0 deg")
        # up tilts towards +x: the wrist comes to rest at theta 20 deg along phi 0
        m = monitor.wait_for(
            P.MEASURED_CP,
            lambda m: abs(math.degrees(m["theta"]) - 20.0) < 0.2 and abs(math.degrees(m["phi"])) < 1.0,
            timeout=10.0,
        )
        assert abs(math.degrees(m.value["phi"])) < 1.0
        for _ in range(5):
            _keys(session, "Right")
        m = monitor.wait_for(
            P.MEASURED_CP, lambda m: abs(math.degrees(m["phi"]) - math.degrees(math.atan2(10, 20))) < 0.5, timeout=10.0
        )
        screen = _wait_screen(session, "measured:  theta   22.4 deg")
        assert "dl1 +" in screen and "dl2 +" in screen
        _keys(session, "d")
        _wait_screen(session, "state: DISABLED")
        _keys(session, "q")
        deadline = time.monotonic() + 10
        while subprocess.run(["tmux", "has-session", "-t", session], capture_output=True).returncode == 0:
            assert time.monotonic() < deadline, "the console did not quit on q"
            time.sleep(0.05)
    finally:
        subprocess.run(["tmux", "kill-session", "-t", session], capture_output=True)
