"""`wristctl run --plant twin` keeps its loop free of twin solves and stops on SIGTERM, even after a
motion through the workspace boundary (cold solves, corners of the joint square)."""

from __future__ import annotations

import math
import signal
import subprocess
import time

import pytest

from tests.sim.conftest import WRISTCTL, Recorder, Stream, free_port
from wristctl.controller.client import WristClient

EXIT_DEADLINE_S = 15.0


@pytest.mark.slow
def test_twin_plant_stops_on_sigterm_after_a_motion_through_the_boundary(tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    log = tmp_path / "controller.log"
    with open(log, "w") as f:  # a file, never an unread pipe that could fill and block the process
        proc = subprocess.Popen([WRISTCTL, "run", "--plant", "twin", "--listen", ep], stdout=f, stderr=f)
    try:
        rec = Recorder()
        with WristClient(connect=[ep], on_message=rec) as c:
            c.wait_connected(60.0)
            c.enable()
            c.home(timeout=30.0)
            stream = Stream(c, 200.0)
            # theta swings from 0 to 110 deg (beyond the workspace: IK saturates at the boundary) while
            # phi turns once a second, so the wires run along the edges and corners of the square
            stream.run(3.0, lambda t: (math.radians(55 + 55 * math.sin(2 * math.pi * t / 1.5)), 2 * math.pi * t))
            stream.run(0.5, lambda t: (0.0, 0.0))
            c.wait_for("measured_cp", lambda m: m.get("source") == "tracker", timeout=5.0)
        # the motion did reach the boundary, and the tracker measured the twin along it
        assert any(m.get("saturated") for _, m in rec.of("setpoint_cp"))
        assert max(max(map(abs, m["position"])) for _, m in rec.of("measured_js")) > 2.0  # far out along the edges
        assert sum(m.get("source") == "tracker" for _, m in rec.of("measured_cp")) > 200
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=EXIT_DEADLINE_S)
        exit_s = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    text = log.read_text()
    assert rc == 0, text[-3000:]
    assert exit_s < EXIT_DEADLINE_S
    assert "received SIGTERM: stopping" in text and "controller stopped" in text
    assert "Traceback" not in text, text[-3000:]
