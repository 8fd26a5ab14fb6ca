"""`wristctl teleop simulate-master` says when it is ready and when it stopped; Ctrl-C of `wristctl teleop
master` says it stopped, on its log and on its teleop_status. Each runs as a user starts it."""

from __future__ import annotations

import json
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest

from tests.sim.conftest import WRISTCTL
from wristctl.config import load_config
from wristctl.controller.launcher import free_port
from wristctl.teleop.runner import master_session


def _wait_log(p: subprocess.Popen, log: Path, text: str, timeout: float = 30.0) -> str:
    deadline = time.monotonic() + timeout
    while True:
        out = log.read_text()
        if text in out:
            return out
        assert p.poll() is None, f"exited with {p.returncode} before saying {text!r}:\n{out}"
        assert time.monotonic() < deadline, f"{text!r} not said within {timeout} s:\n{out}"
        time.sleep(0.05)  # polling the process's log file, with a deadline


@pytest.mark.slow
def test_simulate_master_says_when_it_is_ready_and_when_it_stopped(tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    log = tmp_path / "sim.log"
    with open(log, "wb") as f:
        p = subprocess.Popen(
            [
                WRISTCTL,
                "teleop",
                "simulate-master",
                "--prefix",
                "hand",
                "--listen",
                ep,
                "--connect",
                ep,
                "--rate",
                "50",
            ],
            stdout=f,
            stderr=f,
        )
    try:
        out = _wait_log(p, log, "ready")
        line = next(s for s in out.splitlines() if "ready" in s)
        assert "simulated master hand ready: publishing hand/measured_cp at 50 Hz" in line, line
        assert f"listening on {ep}" in line and "until SIGINT" in line
        # ready means publishing: a subscriber that connects to it receives the samples
        got = threading.Event()
        with master_session(load_config().controller.zenoh, [ep]) as bus:
            bus.subscribe(
                "hand/measured_cp", lambda key, payload: got.set() if "orientation" in json.loads(payload) else None
            )
            assert got.wait(15.0), "no sample after the ready line"
        p.send_signal(signal.SIGINT)
        assert p.wait(timeout=30) == 0
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert "simulated master hand stopped (received SIGINT):" in log.read_text(), log.read_text()


@pytest.mark.slow
def test_ctrl_c_of_teleop_master_says_it_stopped(inproc, tmp_path):
    _, endpoint = inproc
    log = tmp_path / "teleop.log"
    status: list[dict] = []
    with master_session(load_config().controller.zenoh, [endpoint]) as bus:
        bus.subscribe("mtm/teleop_status", lambda key, payload: status.append(json.loads(payload)))
        with open(log, "wb") as f:
            p = subprocess.Popen(
                [WRISTCTL, "teleop", "master", "--from", "mtm", "--connect", endpoint], stdout=f, stderr=f
            )
        try:
            _wait_log(p, log, "started: waiting for the clutch")
            p.send_signal(signal.SIGINT)
            assert p.wait(timeout=30) == 0, log.read_text()
        finally:
            if p.poll() is None:
                p.kill()
                p.wait()
        deadline = time.monotonic() + 10
        while not any("stopped" in m["message"] for m in status):
            assert time.monotonic() < deadline, status
            time.sleep(0.02)  # the last status crossing the session, with a deadline
    out = log.read_text()
    assert "mtm: WAITING: received SIGINT: teleoperation stopped (WAITING); it sent no goal" in out, out
    assert [m for m in status if "received SIGINT: teleoperation stopped" in m["message"]], status


@pytest.mark.slow
def test_teleop_checks_its_rate_against_the_running_controller_s_watchdog(tmp_path):
    """`wristctl teleop --rate` was checked against the embedded default's command_timeout_s (50 ms): a
    controller run with a 20 ms watchdog took a 60 Hz stream, whose every late sample tripped it."""
    import dataclasses

    from wristctl.controller.service import ControllerService
    from wristctl.controller.transport import session_config
    from wristctl.hal import create_backend
    from wristctl.kinematics import load_model

    cfg = load_config()
    cfg = dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, command_timeout_s=0.02))
    ep = f"tcp/127.0.0.1:{free_port()}"
    motors = create_backend(cfg.hal, cfg.wrist.limits)
    service = ControllerService(
        cfg, motors, load_model(cfg.wrist, cfg.controller.model), session_config(cfg.controller.zenoh, listen=[ep])
    ).start()
    try:
        out = subprocess.run(
            [WRISTCTL, "teleop", "master", "--from", "mtm", "--connect", ep, "--rate", "60", "--duration", "1"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert out.returncode == 2, out.stdout + out.stderr
        assert (
            "--rate 60.0: teleop.rate_hz: 60.0 Hz: its period of 16.7 ms is more than half of 20 ms, the running "
            "controller's command_timeout_s (served on wrist/config): one late or lost sample would trip the watchdog"
            in out.stderr
        ), out.stderr
        assert "use at least 100 Hz" in out.stderr
        ok = subprocess.run(
            [WRISTCTL, "teleop", "master", "--from", "mtm", "--connect", ep, "--rate", "100", "--duration", "1"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert ok.returncode == 0, ok.stdout + ok.stderr
        assert "--duration 1 s over: teleoperation stopped (WAITING); it sent no goal" in ok.stderr
        assert "embedded default" not in ok.stderr
    finally:
        service.stop()
        motors.close()
