"""Feedback delivery against the real controller process: a subscriber that stops reading must not
delay feedback to the others, and state changes and errors still reach every live subscriber."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from tests.sim.conftest import WRISTCTL, Recorder, free_port
from wristctl.config import load_config
from wristctl.controller import protocol as P
from wristctl.controller.client import WristClient
from wristctl.controller.launcher import terminate

pytestmark = pytest.mark.slow

FEEDBACK_PERIOD = 1.0 / load_config().controller.feedback_rate_hz
STALL_S = 4.0  # how long the subscriber stays stopped (s); the baseline is as long
_HELD = re.compile(r"^(\d+) more error\(s\) on (\S+) held back")

#: A subscriber to every feedback key that reads into a tiny socket buffer, so that once it is
#: stopped (SIGSTOP) the controller's side of its link fills within a second.
STALLING = textwrap.dedent("""
    import json, sys, threading, zenoh
    endpoint, keys = sys.argv[1], sys.argv[2].split(",")
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", "[]")
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("transport/link/tcp/so_rcvbuf", "4096")
    s = zenoh.open(c)
    seen = threading.Event()
    subs = [s.declare_subscriber(k, lambda _s: seen.set()) for k in keys]
    seen.wait(30)
    print("READY", flush=True)
    sys.stdin.read()
""")


#: The controller's zenoh session as `wristctl run` makes it, but with a small TCP send buffer: the
#: link to a stopped subscriber fills within a second, as it does with large feedback or a slow
#: network, instead of after the kernel's send buffer has grown to megabytes.
ZENOH_CONFIG = """{
  mode: "peer",
  listen: { endpoints: ["tcp/127.0.0.1:%d"] },
  scouting: { multicast: { enabled: false } },
  transport: { link: { tcp: { so_sndbuf: 16384 } } },
}"""


@pytest.fixture()
def controller(tmp_path):
    port = free_port()
    conf = tmp_path / "zenoh.json5"
    conf.write_text(ZENOH_CONFIG % port)
    log = Path(tempfile.gettempdir()) / f"wristctl-delivery-{port}.log"
    with open(log, "ab") as f:  # a file, never an unread pipe
        p = subprocess.Popen([WRISTCTL, "run", "--zenoh-config", str(conf)], stdout=f, stderr=f)
    try:
        yield p, f"tcp/127.0.0.1:{port}"
    finally:
        terminate(p)


def _reported(errors: list[dict]) -> dict[str, int]:
    out: dict[str, int] = {}
    for e in errors:
        m = _HELD.match(e["message"])
        out[e["key"]] = out.get(e["key"], 0) + (int(m.group(1)) if m else 1)
    return out


def _gaps(times: list[float]) -> np.ndarray:
    return np.diff(np.array(times)) if len(times) > 1 else np.array([0.0])


def test_a_stopped_subscriber_does_not_delay_feedback_to_the_others(controller):
    proc, endpoint = controller
    rec = Recorder()
    obs = WristClient(connect=[endpoint], on_message=rec)
    stalled = None
    try:
        obs.wait_connected(30.0)
        obs.enable()
        keys = ",".join(P.key("wrist", n) for n in P.FEEDBACK_KEYS)
        stalled = subprocess.Popen(
            [sys.executable, "-c", STALLING, endpoint, keys], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
        )
        assert stalled.stdout.readline().strip() == "READY"

        # baseline: the gaps between measured_js arrivals at the healthy observer, this run, this machine, over
        # as long a window as the stall's (the longest gap of a window grows with its length)
        t0 = time.monotonic()
        obs.wait_for(P.MEASURED_JS, lambda m: True, timeout=10.0, after=t0 + STALL_S)
        base = _gaps([t for t, _ in rec.of(P.MEASURED_JS, t0)])

        os.kill(stalled.pid, signal.SIGSTOP)
        t_stop = time.monotonic()
        # a burst of rejected commands: errors (rate-limited, then summarised) on every key, reliable
        # puts that fill what the stopped subscriber's link can hold
        sent: dict[str, int] = {}
        while time.monotonic() - t_stop < 1.5:
            for name in P.COMMAND_KEYS:
                obs.put_raw(name, b'{"bad": "' + b"x" * 200 + b'"}')
                sent[name] = sent.get(name, 0) + 1
            time.sleep(0.002)  # pacing of the burst, not synchronisation
        # a state change during the stall reaches the healthy observer (which one depends on the state:
        # on a machine this loaded, a starved loop may have tripped the drive's watchdog into FAULT)
        state = obs.latest(P.OPERATING_STATE).value["state"]
        command, expect = {"ENABLED": ("pause", "PAUSED"), "FAULT": ("reset", "DISABLED")}.get(
            state, ("enable", "ENABLED")
        )
        t_pause = time.monotonic()
        obs.command(command, wait=False)
        seen = obs.wait_for(P.OPERATING_STATE, lambda m: m["state"] == expect, timeout=10.0, after=t_pause)
        pause_delay = seen.received - t_pause
        # the stall goes on; then the first measured_js after its end closes the window
        while time.monotonic() - t_stop < STALL_S:
            time.sleep(0.05)  # the stall's duration, not synchronisation
        t_end = time.monotonic()
        obs.wait_for(P.MEASURED_JS, lambda m: True, timeout=10.0, after=t_end)
        during = _gaps([t for t, _ in rec.of(P.MEASURED_JS, t_stop)])

        # every rejected command is reported to the live observer (singly or counted in a summary)
        deadline = time.monotonic() + 10.0
        while True:
            rep = _reported([m for _, m in rec.of(P.ERROR, t_stop)])
            missing = {
                k: n - rep.get(P.key("wrist", k), 0) for k, n in sent.items() if rep.get(P.key("wrist", k), 0) < n
            }
            if not missing or time.monotonic() > deadline:
                break
            time.sleep(0.05)  # polling the recorded errors, with a deadline
    finally:
        if stalled is not None:
            if stalled.poll() is None:
                os.kill(stalled.pid, signal.SIGCONT)
                stalled.kill()
            stalled.wait(timeout=10)
        obs.close()
    print(
        f"\n[delivery] measured_js gaps at the observer: before the stop p50 {np.median(base) * 1e3:.1f} ms, "
        f"p99 {np.percentile(base, 99) * 1e3:.1f} ms, max {base.max() * 1e3:.1f} ms ({len(base)}); during the stall "
        f"p50 {np.median(during) * 1e3:.1f} ms, p99 {np.percentile(during, 99) * 1e3:.1f} ms, "
        f"max {during.max() * 1e3:.1f} ms ({len(during)}); {command} -> {expect} seen after "
        f"{pause_delay * 1e3:.0f} ms"
    )
    assert not missing, f"rejections not reported to the observer: {missing}"
    # a stalled subscriber delays no one else by more than one feedback period beyond what this machine
    # already shows without it: the typical gap stays the period (a publisher held by the stalled link would
    # move it), the tail within one period and the host's own bursts, which differ between the two windows
    # (10 ms for the 99th percentile, 20 ms for the longest gap, on a shared, loaded machine)
    assert np.median(during) <= np.median(base) + 0.001, (np.median(during), np.median(base))
    assert during.max() <= base.max() + FEEDBACK_PERIOD + 0.02, (during.max(), base.max())
    assert np.percentile(during, 99) <= np.percentile(base, 99) + FEEDBACK_PERIOD + 0.01
    assert len(during) >= 0.8 * (t_end - t_stop) / FEEDBACK_PERIOD
    assert pause_delay < 1.0, pause_delay
    assert proc.poll() is None
