"""Closed-loop fixtures: a controller on loopback zenoh, either in this process (to inject faults into
its sim backend) or as a separate `wristctl run` process, and clients in their own sessions."""

from __future__ import annotations

import contextlib
import gc
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from wristctl.config import load_config
from wristctl.controller.client import WristClient
from wristctl.controller.launcher import free_port
from wristctl.controller.service import ControllerService
from wristctl.controller.transport import session_config
from wristctl.hal import create_backend
from wristctl.kinematics import angles_to_direction, load_model

WRISTCTL = str(Path(sys.executable).with_name("wristctl"))


class Recorder:
    """Keeps every feedback message with its arrival time (for on_message)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.messages: list[tuple[float, str, dict]] = []

    def __call__(self, name: str, msg: dict, received: float) -> None:
        with self.lock:
            self.messages.append((received, name, msg))

    def of(self, name: str, since: float = 0.0) -> list[tuple[float, dict]]:
        with self.lock:
            return [(t, m) for t, n, m in self.messages if n == name and t >= since]


class Stream:
    """Streams servo_cp at a fixed rate on absolute deadlines (pacing, not synchronisation)."""

    def __init__(self, client: WristClient, rate_hz: float = 500.0) -> None:
        self.client = client
        self.period = 1.0 / rate_hz
        self.sent: list[tuple[float, float, float, float]] = []  # (monotonic, theta, phi, wall-clock stamp)

    def run(self, seconds: float, fn) -> None:
        collecting = gc.isenabled()
        gc.disable()  # a full collection of the test's big heap would stall the stream (as in the runner)
        try:
            self._run(seconds, fn)
        finally:
            if collecting:
                gc.enable()

    def _run(self, seconds: float, fn) -> None:
        start = time.monotonic()
        k = 0
        while True:
            t = start + k * self.period
            now = time.monotonic()
            if t - start > seconds:
                return
            if t > now:
                time.sleep(t - now)
            theta, phi = fn(t - start)
            wall = time.time()
            self.client.servo_cp(theta=theta, phi=phi, stamp=wall)
            self.sent.append((time.monotonic(), theta, phi, wall))
            k += 1


def direction(theta: float, phi: float) -> tuple[float, float, float]:
    d = angles_to_direction(theta, phi)
    return (float(d[0]), float(d[1]), float(d[2]))


@contextlib.contextmanager
def service_in_process(backend: str | None = None, **backend_options) -> Iterator[tuple[ControllerService, str]]:
    """A controller service in this process (its own zenoh session) on `backend` (the configured one by
    default); yields it and its endpoint, and stops it and closes the backend at the end."""
    cfg = load_config()
    port = free_port()
    motors = create_backend(cfg.hal, cfg.wrist.limits, backend, **backend_options)
    model = load_model(cfg.wrist, cfg.controller.model)
    zconf = session_config(cfg.controller.zenoh, listen=[f"tcp/127.0.0.1:{port}"])
    service = ControllerService(cfg, motors, model, zconf).start()
    try:
        yield service, f"tcp/127.0.0.1:{port}"
    finally:
        service.stop()
        motors.close()


@contextlib.contextmanager
def run_process(tmp_path: Path, *args: str) -> Iterator[tuple[subprocess.Popen, str]]:
    """`wristctl run [args]` as a user starts it, on a free port; yields (Popen, endpoint). Its output goes
    to a file (`p.log`), never to a pipe nobody reads, which would fill and block the controller."""
    port = free_port()
    log = tmp_path / "wristctl-run.log"
    with open(log, "wb") as f:
        p = subprocess.Popen(
            [WRISTCTL, "run", *args, "--listen", f"tcp/127.0.0.1:{port}"], stdout=f, stderr=f, env=dict(os.environ)
        )
    p.log = log  # type: ignore[attr-defined]
    try:
        yield p, f"tcp/127.0.0.1:{port}"
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)


@contextlib.contextmanager
def backend_on_simulated_time(monkeypatch: pytest.MonkeyPatch, name: str) -> Iterator[list]:
    """The simulated-time runner (controller.simtime) with its backend swapped for `name`, its drives
    emulated in lockstep; yields the backends it made (closed at the end)."""
    from wristctl.controller import simtime

    made: list = []

    def make(hal, limits, _name=None, **kw):
        b = create_backend(hal, limits, name, emulate_drives=True, lockstep=True)
        made.append(b)
        return b

    monkeypatch.setattr(simtime, "create_backend", make)
    try:
        yield made
    finally:
        for b in made:
            b.close()


@pytest.fixture()
def inproc():
    """A controller service in this process on the sim backend, and its endpoint."""
    with service_in_process() as s:
        yield s


@pytest.fixture()
def client_of():
    """Make clients connected to an endpoint; all are closed at the end."""
    made = []

    def make(endpoint: str, **kw) -> WristClient:
        c = WristClient(connect=[endpoint], **kw)
        made.append(c)
        c.wait_connected(15.0)
        return c

    yield make
    for c in made:
        c.close()


@pytest.fixture()
def process(tmp_path):
    """`wristctl run` on the sim backend as a separate process; yields (Popen, endpoint)."""
    with run_process(tmp_path) as p:
        yield p
