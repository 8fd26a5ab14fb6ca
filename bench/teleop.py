"""Teleoperation latency: from a master sample to the wrist's setpoint, beside bare zenoh.

This process is the master (a simulated hand at 250 Hz on ``bench/measured_cp``, each sample
stamped when it is taken); `wristctl teleop master --from bench` maps it through the clutch and
the tremor filter and streams servo_cp stamped with the master sample's stamp; `wristctl run`
applies it. Figures:

- master sample -> servo_cp arrival here (one zenoh hop past the teleoperation process, which
  resamples the master at its own 250 Hz tick: half a period on average);
- master sample -> the controller's applying tick (the controller's own `stats`
  command_latency, per second: the median of the seconds' p50 and p99, and the worst p99);
- bare zenoh one-way between two processes in the same run.

The filter's own lag (22 ms at 1 Hz for the default band-stop) is a phase lag of the motion, not
a delay of the samples, and is not in these figures.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from wristctl.config import load_config
from wristctl.controller.client import WristClient
from wristctl.controller.launcher import free_port
from wristctl.teleop.runner import master_session
from wristctl.teleop.simulated import HandPath

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from bench.common import machine  # noqa: E402

WRISTCTL = str(Path(sys.executable).with_name("wristctl"))

PINGER = """
import json, sys, time
from wristctl.config import load_config
from wristctl.teleop.runner import master_session
bus = master_session(load_config().controller.zenoh, [sys.argv[1]])
pub = bus.publisher("bench/ping", reliable=False, express=True)
time.sleep(1.0)  # let the subscriber's session find this one (start-up, not measurement)
start = time.monotonic()
for k in range(int(float(sys.argv[2]) * 250)):
    due = start + k / 250
    if due > time.monotonic():
        time.sleep(due - time.monotonic())
    pub.put(json.dumps({"stamp": time.time()}).encode())
bus.close()
"""


def pct(a, q: float) -> float:
    return float(np.percentile(np.asarray(a), q)) if len(a) else float("nan")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    args = ap.parse_args()
    settings = load_config().controller.zenoh
    port, mport = free_port(), free_port()
    endpoint, master_ep = f"tcp/127.0.0.1:{port}", f"tcp/127.0.0.1:{mport}"
    ctl = subprocess.Popen(
        [WRISTCTL, "run", "--listen", endpoint], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    teleop = None
    try:
        stats: list[dict] = []
        client = WristClient(connect=[endpoint], on_message=lambda n, m, _t: stats.append(m) if n == "stats" else None)
        client.wait_connected(30.0)
        client.enable()
        client.home()
        bus = master_session(settings, [endpoint], [master_ep])
        # (1) bare zenoh one-way, process to process
        bare: list[float] = []
        bus.subscribe("bench/ping", lambda _k, b: bare.append(time.time() - json.loads(b)["stamp"]))
        subprocess.run([sys.executable, "-c", PINGER, master_ep, str(args.seconds / 2)], check=True)
        # (2) the teleoperation chain
        hop: list[float] = []
        bus.subscribe("wrist/servo_cp", lambda _k, b: hop.append(time.time() - json.loads(b)["stamp"]))
        status = threading.Event()
        bus.subscribe("bench/teleop_status", lambda _k, b: status.set() if b"FOLLOWING" in b else None)
        teleop = subprocess.Popen(
            [WRISTCTL, "teleop", "master", "--from", "bench", "--connect", endpoint, "--master-connect", master_ep],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        cp = bus.publisher("bench/measured_cp", reliable=False, express=True)
        hand = HandPath(seed=5)
        start = time.monotonic()
        k = 0
        engaged_at = None
        while True:
            now = time.monotonic()
            if engaged_at is None and k % 250 == 0:  # until the teleoperation answers: present, clutch in
                for key, v in (("operator_present", True), ("clutch", False), ("clutch", True)):
                    bus.put(f"bench/{key}", json.dumps({"value": v}).encode())
            if engaged_at is None and status.is_set():
                engaged_at = now
                hop.clear()
                stats.clear()
            if engaged_at is not None and now - engaged_at > args.seconds:
                break
            if now - start > args.seconds + 60:
                teleop.terminate()
                st = client.latest("operating_state")
                raise RuntimeError(
                    f"the teleoperation never engaged: {teleop.communicate()[1][-1500:]}; "
                    f"controller {st.value if st else None}"
                )
            due = start + k / 250
            if due > now:
                time.sleep(due - now)
            q = hand.orientation(time.monotonic() - start)
            cp.put(json.dumps({"stamp": time.time(), "orientation": q.tolist()}).encode())
            k += 1
        st = [s for s in stats if "command_latency_p50_us" in s][1:]  # the first second straddles the engage
        bus.close()
        client.close()
    finally:
        for p in (teleop, ctl):
            if p is not None and p.poll() is None:
                p.terminate()
                p.wait(15)
    bare_a, hop_a = np.array(bare[50:]), np.array(hop[50:])
    p50s = [s["command_latency_p50_us"] / 1e3 for s in st]
    p99s = [s["command_latency_p99_us"] / 1e3 for s in st]
    print(
        f"teleoperation latency ({machine()}; {args.seconds:.0f} s of a 250 Hz master, teleop at "
        f"{load_config().controller.teleop.rate_hz:.0f} Hz)"
    )
    print(
        f"    master sample -> servo_cp arrival (1 hop past teleop): p50 {pct(hop_a, 50) * 1e3:.2f} ms  "
        f"p99 {pct(hop_a, 99) * 1e3:.2f} ms  ({len(hop_a)} goals)"
    )
    print(
        f"    master sample -> applying tick (controller stats): p50 {np.median(p50s):.2f} ms  "
        f"p99 {np.median(p99s):.2f} ms (worst second {max(p99s):.2f} ms; {len(st)} s)"
    )
    print(
        f"    bare zenoh one-way                                : p50 {pct(bare_a, 50) * 1e3:.3f} ms  "
        f"p99 {pct(bare_a, 99) * 1e3:.3f} ms  ({len(bare_a)} messages)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
