"""Benchmark of the controller under hostile load: floods, oversized payloads and a stopped subscriber.

A real `wristctl run` process on loopback zenoh; a monitor session in this process records
stats, errors and states; each load comes from a client process of its own:
(a) a burst of payloads of exactly max_payload_bytes (rejected: not a command), then 24
    payloads of 16 MiB;
(b) small invalid payloads at the fastest rate one client process can send;
(c) a subscriber to every feedback key that is stopped (SIGSTOP) while a client sends bad commands.
Baselines in the same run: the bare timer loop (the controller's pacing with no work) and bare
zenoh (the same client process flooding a bare subscriber: the fastest rate it can send).
Per phase: loop rate (from stats), period p99, late ticks and skipped deadlines, controller RSS,
messages sent against rejections reported (errors + the counts in held-back summaries), and for
(c) the gaps in measured_js at the monitor.
Goals: rate p50 >= 990 Hz in every phase, no FAULT, RSS growth <= 50 MB, every rejection counted.
Exits non-zero only on a crash (the controller died, a client failed), never on a missed goal.
Run with `.venv/bin/python bench/flood.py [--seconds S]` (S per phase, default 5).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path

import numpy as np

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.append(str(_HERE.parent))
from bench.common import machine  # noqa: E402
from bench.controller import bare_loop, free_port  # noqa: E402
from wristctl.config import load_config  # noqa: E402
from wristctl.controller import protocol as P  # noqa: E402
from wristctl.controller.client import ClientError, WristClient  # noqa: E402
from wristctl.controller.transport import Bus, session_config  # noqa: E402

WRISTCTL = str(Path(sys.executable).with_name("wristctl"))
_HELD = re.compile(r"^(\d+) more error\(s\) on (\S+) held back")

#: A client process on plain zenoh: puts `payload` (one of: max, huge, small) on each key, as fast as
#: it can for `seconds` (or `count` times), blocking congestion control so every put counted was sent;
#: prints {"key": sent} as JSON.
SENDER = textwrap.dedent("""
    import json, sys, time, zenoh
    endpoint, keys, kind = sys.argv[1], sys.argv[2].split(","), sys.argv[3]
    size, seconds, count = int(sys.argv[4]), float(sys.argv[5]), int(sys.argv[6])
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", "[]")
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    s = zenoh.open(c)
    pubs = [(k, s.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK)) for k in keys]
    time.sleep(1.0)  # let the link and the subscriptions come up before sending
    body = b'{"x": 1}' if kind == "small" else b'{"command": "' + b"x" * (size - 15) + b'"}'
    sent = {k: 0 for k in keys}
    start = time.monotonic()
    n = 0
    while (count and n < count) or (not count and time.monotonic() - start < seconds):
        for k, p in pubs:
            p.put(body)
            sent[k] += 1
        n += 1
    elapsed = time.monotonic() - start
    time.sleep(3.0)  # what zenoh still queues for the controller goes out before the session closes
    print(json.dumps({"sent": sent, "seconds": elapsed}), flush=True)
    s.close()
""")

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


def rss_mib(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


class Monitor:
    """Records every feedback message with its arrival time; samples the controller's RSS."""

    def __init__(self, endpoint: str, pid: int) -> None:
        self.lock = threading.Lock()
        self.msgs: list[tuple[float, str, dict]] = []
        self.rss: list[tuple[float, float]] = []
        self.pid = pid
        self.client = WristClient(connect=[endpoint], on_message=self._on)
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._sample, daemon=True)
        self._th.start()

    def _on(self, name: str, msg: dict, t: float) -> None:
        with self.lock:
            self.msgs.append((t, name, msg))

    def _sample(self) -> None:
        while not self._stop.wait(0.1):
            try:
                self.rss.append((time.monotonic(), rss_mib(self.pid)))
            except OSError:
                return

    def of(self, name: str, t0: float, t1: float = float("inf")) -> list[tuple[float, dict]]:
        with self.lock:
            return [(t, m) for t, n, m in self.msgs if n == name and t0 <= t <= t1]

    def reported(self, t0: float) -> dict[str, int]:
        out: dict[str, int] = {}
        for _, e in self.of(P.ERROR, t0):
            m = _HELD.match(e["message"])
            out[e["key"]] = out.get(e["key"], 0) + (int(m.group(1)) if m else 1)
        return out

    def close(self) -> None:
        self._stop.set()
        self.client.close()


def run_sender(endpoint: str, keys: list[str], kind: str, size: int, seconds: float, count: int = 0) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", SENDER, endpoint, ",".join(keys), kind, str(size), str(seconds), str(count)],
        capture_output=True,
        text=True,
        timeout=seconds + 120,
    )
    if out.returncode != 0:
        raise RuntimeError(f"sender failed: {out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def bare_zenoh_rate(seconds: float) -> float:
    """Small puts per second one client process gets into a bare subscriber in this process."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    got = [0]
    bus = Bus(session_config(load_config().controller.zenoh, listen=[endpoint]))
    bus.subscribe("bench/flood", lambda _k, _b: got.__setitem__(0, got[0] + 1))
    res = run_sender(endpoint, ["bench/flood"], "small", 0, seconds)
    bus.close()
    return res["sent"]["bench/flood"] / res["seconds"]


def phase_row(
    mon: Monitor, label: str, t0: float, t1: float, sent: dict[str, int] | None, rss0: float, note: str = ""
) -> dict:
    stats = [m for _, m in mon.of(P.STATS, t0 + 1.0, t1 + 1.0)]  # windows that lie in the phase
    rates = [m["rate_hz"] for m in stats]
    rss = [r for t, r in mon.rss if t0 <= t <= t1 + 1.0]
    row = {
        "phase": label,
        "rate_p50": float(np.median(rates)) if rates else float("nan"),
        "rate_min": min(rates) if rates else float("nan"),
        "period_p99_us": max((m["period_p99_us"] for m in stats), default=float("nan")),
        "late": (stats[-1]["late_ticks"] - stats[0]["late_ticks"]) if len(stats) > 1 else 0,
        "skipped": (stats[-1]["skipped_deadlines"] - stats[0]["skipped_deadlines"]) if len(stats) > 1 else 0,
        "rss_max_growth": (max(rss) - rss0) if rss else float("nan"),
        "note": note,
    }
    if sent is not None:
        deadline = time.monotonic() + 20.0
        while True:  # the summaries of held-back errors come once a second
            rep = mon.reported(t0)
            if all(rep.get(k, 0) >= n for k, n in sent.items()) or time.monotonic() > deadline:
                break
            time.sleep(0.1)  # polling what the monitor recorded, with a deadline
        row["sent"] = sum(sent.values())
        row["reported"] = sum(min(rep.get(k, 0), n) for k, n in sent.items())
    before = [m for _, m in mon.of(P.STATS, 0.0, t0)]
    after = mon.client.wait_for(P.STATS, timeout=5.0).value
    row["received"] = after["commands_received"] - (before[-1]["commands_received"] if before else 0)
    return row


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=5.0, help="length of each phase (s)")
    ap.add_argument("--realtime", action="store_true", help="run the controller with `wristctl run --realtime`")
    args = ap.parse_args()
    S = args.seconds
    cfg = load_config()
    c = cfg.controller
    print(f"machine: {machine()}")

    bare = bare_loop(S, c.rate_hz, c.late_tick_s)
    period = 1.0 / c.rate_hz
    bare_periods = np.diff(np.arange(len(bare)) * period + bare)
    bare_rate = bare_zenoh_rate(S)

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    log = Path(tempfile.gettempdir()) / f"wristctl-flood-{port}.log"
    with open(log, "wb") as f:
        ctl = subprocess.Popen(
            [WRISTCTL, "run", "--listen", endpoint] + (["--realtime"] if args.realtime else []), stdout=f, stderr=f
        )
    mon = None
    rss0 = float("nan")
    rows: list[dict] = []
    crashed = False
    stalled = None
    try:
        mon = Monitor(endpoint, ctl.pid)
        mon.client.wait_connected(30.0)
        mon.client.enable()
        mon.client.home()
        t_start = time.monotonic()
        rss0 = rss_mib(ctl.pid)
        key = lambda n: P.key("wrist", n)  # noqa: E731

        t0 = time.monotonic()
        time.sleep(S)  # the idle phase: the controller's own figures with no load
        rows.append(phase_row(mon, "idle", t0, time.monotonic(), None, rss0))

        t0 = time.monotonic()
        res = run_sender(
            endpoint, [key(P.STATE_COMMAND), key(P.MOVE_CP), key(P.SERVO_CP)], "max", c.max_payload_bytes, S
        )
        rows.append(
            phase_row(
                mon,
                f"(a) {c.max_payload_bytes} B payloads",
                t0,
                time.monotonic(),
                res["sent"],
                rss0,
                f"{sum(res['sent'].values()) / res['seconds']:.0f}/s sent",
            )
        )

        t0 = time.monotonic()
        res = run_sender(endpoint, [key(P.STATE_COMMAND), key(P.MOVE_CP), key(P.MOVE_JP)], "huge", 16 * 2**20, 0, 8)
        time.sleep(1.0)  # what the controller would report has a second to arrive
        rows.append(
            phase_row(
                mon,
                "(a) 16 MiB payloads",
                t0,
                time.monotonic(),
                res["sent"],
                rss0,
                "refused by zenoh's transport (rx max_message_size), never reach the controller",
            )
        )

        t0 = time.monotonic()
        res = run_sender(endpoint, [key(P.SERVO_JP)], "small", 0, S)
        rows.append(
            phase_row(
                mon,
                "(b) small invalid, fastest",
                t0,
                time.monotonic(),
                res["sent"],
                rss0,
                f"{sum(res['sent'].values()) / res['seconds']:.0f}/s sent (bare zenoh {bare_rate:.0f}/s)",
            )
        )

        keys = ",".join(key(n) for n in P.FEEDBACK_KEYS)
        stalled = subprocess.Popen(
            [sys.executable, "-c", STALLING, endpoint, keys], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
        )
        if stalled.stdout.readline().strip() != "READY":
            raise RuntimeError("the stalling subscriber did not start")
        tb = time.monotonic()
        time.sleep(2.0)  # the gaps at the monitor before the stop, as a baseline
        base = np.diff([t for t, _ in mon.of(P.MEASURED_JS, tb)])
        os.kill(stalled.pid, signal.SIGSTOP)
        t0 = time.monotonic()
        res = run_sender(endpoint, [key(P.MOVE_JP)], "max", 256, S)
        t_pause = time.monotonic()
        mon.client.command("pause", wait=False)
        try:
            pause = mon.client.wait_for(
                P.OPERATING_STATE, lambda m: m["state"] == "PAUSED", timeout=10.0, after=t_pause
            )
            paused = f"pause seen after {(pause.received - t_pause) * 1e3:.0f} ms"
        except ClientError:  # e.g. a FAULT earlier in the run: pause is refused there (reported below)
            paused = "pause not seen"
        t1 = time.monotonic()
        mon.client.wait_for(P.MEASURED_JS, timeout=10.0, after=t1)
        gaps = np.diff([t for t, _ in mon.of(P.MEASURED_JS, t0)])
        rows.append(
            phase_row(
                mon,
                "(c) stopped subscriber",
                t0,
                t1,
                res["sent"],
                rss0,
                f"measured_js gap max {gaps.max() * 1e3:.1f} ms "
                f"(before the stop {base.max() * 1e3:.1f}), "
                f"p99 {np.percentile(gaps, 99) * 1e3:.1f} ms; {paused}",
            )
        )
        os.kill(stalled.pid, signal.SIGCONT)
        faults = sorted({m["fault"] or "" for _, m in mon.of(P.OPERATING_STATE, t_start) if m["state"] == "FAULT"})
    except Exception as e:  # a crash: the controller or a client failed
        print(f"CRASH: {e!r}")
        crashed = True
        faults = []
    finally:
        if stalled is not None and stalled.poll() is None:
            os.kill(stalled.pid, signal.SIGCONT)
            stalled.kill()
        if mon is not None:
            mon.close()
        alive = ctl.poll() is None
        code: int | str = ctl.returncode if not alive else 0
        if alive:
            ctl.send_signal(signal.SIGTERM)
            try:
                code = ctl.wait(timeout=20)
            except subprocess.TimeoutExpired:
                ctl.kill()
                ctl.wait()
                code = "none: it did not stop within 20 s of SIGTERM (killed)"
        crashed = crashed or not alive or code != 0

    us = 1e6
    print(
        f"baselines, {S:g} s each: bare timer loop lateness p99 {np.percentile(bare, 99) * us:.0f} us, "
        f"period p99 {np.percentile(bare_periods, 99) * us:.0f} us, skipped "
        f"{int((bare > period).sum())}; bare zenoh: one client process puts {bare_rate:.0f} small messages/s"
    )
    print(
        f"controller `wristctl run` on {endpoint}, RSS at start {rss0:.1f} MiB, max_payload_bytes "
        f"{c.max_payload_bytes}; exit code {code}"
    )
    hdr = (
        f"| {'phase':<28} | rate p50 / min (Hz) | period p99 (us) | late | skipped | RSS growth (MiB) | sent | "
        "received | reported | note"
    )
    print(hdr)
    print("|" + "---|" * 10)
    for r in rows:
        print(
            f"| {r['phase']:<28} | {r['rate_p50']:7.1f} / {r['rate_min']:7.1f} | {r['period_p99_us']:15.0f} | "
            f"{r['late']:4d} | {r['skipped']:7d} | {r['rss_max_growth']:16.1f} | {r.get('sent', '-')!s:>4} | "
            f"{r['received']:>8} | {r.get('reported', '-')!s:>8} | {r['note']}"
        )
    goals = [
        ("rate p50 >= 990 Hz in every phase", all(r["rate_p50"] >= 990 for r in rows)),
        ("no FAULT", not faults),
        ("RSS growth <= 50 MB", all(r["rss_max_growth"] * 1.048576 <= 50 for r in rows)),
        ("every rejection counted", all(r.get("reported", 0) == r.get("sent", 0) for r in rows)),
    ]
    for label, met in goals:
        extra = f" ({faults})" if label == "no FAULT" and faults else ""
        print(f"goal {label}: {'met' if met else 'NOT MET'}{extra}")
    return 1 if crashed else 0


if __name__ == "__main__":
    sys.exit(main())
