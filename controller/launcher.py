"""Starting a controller process when none answers, and finding a free loopback endpoint for one.

`connect` returns a client of the controller on an endpoint, starting `wristctl run` on the
sim backend there first when nothing answers (the scenario runner and `wristctl demo` use it);
the `Controller` it hands back stops that process again (SIGTERM, then SIGKILL after 15 s).
"""

from __future__ import annotations

import logging
import signal
import socket
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from wristctl.controller.client import ClientError, WristClient

log = logging.getLogger(__name__)


@dataclass
class Controller:
    """A controller this runner started (None when one was already running)."""

    process: subprocess.Popen[bytes] | None

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()


def start_controller(endpoint: str, prefix: str | None = None, plant: str = "motors") -> Controller:
    """Start `wristctl run` on the sim backend listening on `endpoint`, logging to wristctl-controller.log."""
    cmd = [str(Path(sys.executable).with_name("wristctl")), "run", "--listen", endpoint, "--plant", plant]
    if prefix:
        cmd += ["--prefix", prefix]
    logf = open(Path("wristctl-controller.log"), "ab")  # noqa: SIM115  (the process writes to it after we return)
    return Controller(subprocess.Popen(cmd, stdout=logf, stderr=logf))


def connect(
    endpoint: str,
    prefix: str | None,
    on_message: Callable[[str, dict[str, Any], float], None] | None,
    start_if_missing: bool = True,
    probe_s: float = 2.0,
    secrets: str | None = None,
    plant: str = "motors",
) -> tuple[WristClient, Controller]:
    """A client connected to a controller on `endpoint`; start one there if none answers."""
    client = WristClient(connect=[endpoint], prefix=prefix, on_message=on_message, secrets=secrets)
    try:
        client.wait_connected(probe_s)
        return client, Controller(None)
    except ClientError:
        if not start_if_missing:
            client.close()
            raise
    log.info("no controller answered on %s: starting one on the sim backend", endpoint)
    ctl = start_controller(endpoint, prefix, plant)
    try:
        client.wait_connected(30.0)
    except ClientError:
        ctl.stop()
        client.close()
        raise
    return client, ctl


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def free_endpoint() -> str:
    """A zenoh endpoint on a free loopback port."""
    return f"tcp/127.0.0.1:{free_port()}"
