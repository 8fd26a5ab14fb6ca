"""Benchmark of the controller: loop timing, end-to-end command latency and per-tick compute.

(1) Loop timing at 1 kHz beside a bare timer loop (the same absolute-deadline sleep, no work)
    run in this process in the same run: lateness p50/p99 and late ticks, with the ratio.
(2) End-to-end latency from a client's servo_cp publish (its stamp) to the tick that applies
    it, beside the bare zenoh one-way latency between the same two processes in the same run.
(3) Per-tick compute time.
A client process streams a 45-degree cone at 500 Hz to the controller during (1)-(3).
Goals: late ticks and p99 lateness at most 1.5 x the bare loop's; end-to-end p50 at most the
bare zenoh latency + 0.7 ms and p99 at most 3 ms; tick compute p50 at most 30 us in a tick with no
new command and 80 us in one that takes a servo command, p99 at most 150 us.
Run with `make bench` or `.venv/bin/python bench/controller.py [--seconds S] [--backend canopen]`;
`--realtime` runs both loops under SCHED_FIFO 80 with memory locked (as `wristctl run --realtime`);
with canopen the emulated drives run in a process of their own on a bus of this host
(`--drives process`, udp_multicast), or in lockstep in the loop's thread (`--drives lockstep`).

`--load N --realtime` instead runs four runs side by side: the bare timer loop quiet and with N
busy processes (bounded in time) on all cores, and the controller with the same load and a
200 Hz operator stream from another process, without and with real-time scheduling; it prints
rate, p99 lateness, late ticks, skipped deadlines and watchdog trips. Goals with --realtime and
the load: rate >= 999 Hz, p99 lateness <= 2 x the quiet bare loop's, no watchdog trip from a
healthy stream, the rate within 5 Hz of a bare SCHED_FIFO loop beside the same load and late ticks
at most twice its; at the normal policy: the lowest one-second rate >= 0.98 x the bare loop's beside
the same load, late ticks at most twice its, no watchdog trip. The operator console of the --realtime run runs under SCHED_FIFO 50
(`--operator-priority`, 0 for the normal policy): at the normal policy beside two busy processes
its own sends can pause for longer than the watchdog's timeout, and the trip is then the
watchdog doing its job. The operator's longest gap between two sends is printed beside the trips.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.append(str(_HERE.parent))
from bench.common import Steal, machine  # noqa: E402
from wristctl import compiled  # noqa: E402
from wristctl.config import DEFAULT_DIR, load_config  # noqa: E402
from wristctl.controller.launcher import DriveEmulatorProcess, config_on_host_bus, free_port  # noqa: E402
from wristctl.controller.realtime import RealtimeSettings, enter_realtime  # noqa: E402
from wristctl.controller.service import ControllerService  # noqa: E402
from wristctl.controller.transport import Bus, session_config  # noqa: E402
from wristctl.hal import create_backend  # noqa: E402
from wristctl.kinematics import load_model  # noqa: E402

CLIENT = r"""
import json, math, random, sys, time
from wristctl.controller.client import WristClient
from wristctl.controller.transport import Bus, session_config
from wristctl.config import load_config
endpoint, seconds, mode = sys.argv[1], float(sys.argv[2]), sys.argv[3]
period = 1 / 500.0
rng = random.Random(1)
# An operator console runs on its own clock: each send falls at a random phase of the
# controller's 1 ms period instead of locking onto it.
def due(start, k):
    return start + k * period + rng.uniform(0.0, 1e-3)
if mode == "bare":
    conf = session_config(load_config().controller.zenoh, listen=[], connect=[endpoint])
    bus = Bus(conf)
    pub = bus.publisher("bench/ping", reliable=False, express=True)
    time.sleep(1.0)  # let the link come up before timing
    start = time.monotonic(); k = 0
    while time.monotonic() - start < seconds:
        t = due(start, k)
        d = t - time.monotonic()
        if d > 0: time.sleep(d)
        pub.put(json.dumps({"stamp": time.time()}).encode()); k += 1
    bus.close()
else:
    with WristClient(connect=[endpoint]) as c:
        c.wait_connected(15); c.enable(); c.home()
        start = time.monotonic(); k = 0
        while time.monotonic() - start < seconds:
            t = due(start, k)
            d = t - time.monotonic()
            if d > 0: time.sleep(d)
            c.servo_cp(theta=math.radians(45), phi=2 * math.pi * 0.5 * (t - start)); k += 1
"""


def wake_penalty(rate: float, n: int = 2000) -> tuple[float, float]:
    """A fixed reference workload (three parses of a servo_cp payload, the compiled protocol's, about a
    tick's share of Python), timed back to back and then right after the loop's own absolute-deadline
    sleep at `rate`: p50 of each (s). Their ratio is what waking from a 1 ms sleep costs work on this
    machine (cold caches, an idle vCPU woken), which the loop's tick pays and a stepped clock does not."""
    from wristctl.controller import protocol as P

    payload = b'{"stamp": 1797941032.9859478, "seq": 5, "theta": 0.7853981633974483, "phi": 1.0}'

    def work() -> float:
        t0 = time.perf_counter()
        for _ in range(3):
            P.parse(P.SERVO_CP, payload, 4096)
        return time.perf_counter() - t0

    hot = [work() for _ in range(n)]
    period = 1.0 / rate
    deadline = time.monotonic() + period
    paced = []
    for _ in range(n):
        d = deadline - time.monotonic()
        if d > 0:
            time.sleep(d)
        paced.append(work())
        deadline += period
    return pct(np.array(hot), 50), pct(np.array(paced), 50)


def bare_loop(seconds: float, rate: float, late_s: float, times: list[float] | None = None) -> np.ndarray:
    """The controller's pacing with no work: lateness of every tick (s); each tick's time into `times`."""
    period = 1.0 / rate
    start = time.monotonic()
    deadline = start + period
    out = []
    while deadline - start < seconds:
        d = deadline - time.monotonic()
        if d > 0:
            time.sleep(d)
        now = time.monotonic()
        out.append(now - deadline)
        if times is not None:
            times.append(now)
        deadline += period
        if now > deadline:
            deadline += (int((now - deadline) / period) + 1) * period
    return np.array(out)


def lowest_rate(times: list[float] | np.ndarray) -> float:
    """The fewest ticks in any whole one-second window from the first tick (Hz)."""
    t = np.asarray(times, dtype=float)
    if len(t) < 2 or t[-1] - t[0] < 1.0:
        return float("nan")
    edges = np.arange(t[0], t[-1], 1.0)
    counts = np.histogram(t, bins=edges)[0] if len(edges) > 1 else np.array([len(t)])
    return float(counts.min())


def bare_fifo_loop(seconds: float, rate: float, late_s: float, times: list[float]) -> np.ndarray:
    """`bare_loop` in a thread of its own under SCHED_FIFO 80 with memory locked, as `--realtime` runs the loop."""
    import threading

    out: list[np.ndarray] = []

    def run() -> None:
        status = enter_realtime(RealtimeSettings(enabled=True, priority=80, lock_memory=True))
        if status.problems:
            print("bare SCHED_FIFO loop refused: " + "; ".join(status.problems))
        out.append(bare_loop(seconds, rate, late_s, times))

    th = threading.Thread(target=run, name="bare fifo loop")
    th.start()
    th.join()
    return out[0]


# The operator's console: with a priority (argv[3] > 0, --operator-priority) it runs under SCHED_FIFO, set
# before its zenoh session so that zenoh's threads inherit it; by default it is one more normal process
# beside the busy ones. It reports the watchdog errors it saw (its stream ends with a move, so that the end is not
# one) and its own longest gap between two sends (a stream with a gap beyond command_timeout_s is not healthy).
OPERATOR_200HZ = r"""
import math, os, sys, time
from wristctl.controller.client import WristClient
endpoint, seconds, priority = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
if priority > 0:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
trips = 0
def on_message(name, msg, _t):
    global trips
    if name == "error" and "watchdog" in msg.get("message", ""):
        trips += 1
with WristClient(connect=[endpoint], on_message=on_message) as c:
    c.wait_connected(15); c.enable(); c.home()
    print("STREAMING", flush=True)
    start = time.monotonic(); k = 0; last = None; gap = 0.0
    while time.monotonic() - start < seconds:
        t = start + k / 200.0
        d = t - time.monotonic()
        if d > 0: time.sleep(d)
        phi = 2 * math.pi * 0.25 * (t - start)
        c.servo_cp(theta=math.radians(40), phi=phi); k += 1
        now = time.monotonic()
        if last is not None: gap = max(gap, now - last)
        last = now
    # the stream ends with a move to where it was heading, sent one stream period after its last sample:
    # a stream that just stops is what the watchdog is for, and its stop would count as a trip
    time.sleep(0.005)
    c.move_cp(theta=math.radians(40), phi=phi, wait=True)
    time.sleep(0.2)
print(f"GAP {gap * 1e3:.1f}", flush=True)
print(f"WATCHDOG {trips}", flush=True)
"""

BUSY = "import time\nend = time.monotonic() + float(__import__('sys').argv[1])\nwhile time.monotonic() < end: pass\n"


def _busy(n: int, seconds: float) -> list[subprocess.Popen]:
    """n processes spinning for `seconds` (bounded in time), on whatever cores the scheduler gives them."""
    return [subprocess.Popen([sys.executable, "-c", BUSY, str(seconds)]) for _ in range(n)]


def _controller_under_load(cfg, seconds: float, load: int, realtime: bool, operator_priority: int = 0) -> dict:
    """The controller (in this process) with `load` busy processes and a 200 Hz operator from another."""
    from wristctl.controller.realtime import RealtimeSettings

    c = cfg.controller
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    service = ControllerService(
        cfg,
        create_backend(cfg.hal, cfg.wrist.limits),
        load_model(cfg.wrist, c.model),
        session_config(c.zenoh, listen=[endpoint]),
        realtime=RealtimeSettings(enabled=realtime, priority=80, lock_memory=realtime),
    )
    service.stats.keep_history()
    service.start()
    op = subprocess.Popen(
        [sys.executable, "-c", OPERATOR_200HZ, endpoint, str(seconds), str(operator_priority)],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert op.stdout is not None
    assert op.stdout.readline().strip() == "STREAMING"
    ticks0, skipped0, t0 = service.stats.ticks, service.stats.skipped, time.monotonic()
    n0 = len(service.stats.history["lateness"])
    hogs = _busy(load, seconds)
    out = op.stdout.read()
    t1, ticks1, skipped1 = time.monotonic(), service.stats.ticks, service.stats.skipped
    for h in hogs:
        h.wait()
    op.wait()
    mode = service.realtime_status.describe()
    service.stop()
    late = np.array(service.stats.history["lateness"][n0:])
    compute = np.array(service.stats.history["compute"][n0:])
    times = [t for t in service.stats.history["t"][n0:] if t <= t1]
    trips = int(out.split("WATCHDOG")[-1]) if "WATCHDOG" in out else -1
    gap = float(out.split("GAP")[-1].split()[0]) if "GAP" in out else float("nan")
    return {
        "rate": (ticks1 - ticks0) / (t1 - t0),
        "lowest": lowest_rate(times),
        "p99": pct(late, 99),
        "late": int((late > c.late_tick_s).sum()),
        "skipped": skipped1 - skipped0,
        "compute_p50": pct(compute, 50),
        "compute_p99": pct(compute, 99),
        "trips": trips,
        "gap_ms": gap,
        "mode": mode,
    }


def realtime_comparison(seconds: float, load: int, operator_priority: int = 0) -> int:
    """Four runs side by side: the bare loop quiet and loaded, the controller loaded without and with --realtime."""
    cfg = load_config()
    c = cfg.controller
    print(f"machine: {machine()}")
    print(
        f"load: {load} busy process(es) on all cores, {seconds:g} s each run; a 200 Hz operator stream "
        "from another process during the controller runs"
    )
    steal: dict[str, float] = {}
    s = Steal()
    quiet = bare_loop(seconds, c.rate_hz, c.late_tick_s)
    steal["bare loop, quiet"], s = s.percent(), Steal()
    hogs = _busy(load, seconds)
    loaded_t: list[float] = []
    loaded = bare_loop(seconds, c.rate_hz, c.late_tick_s, loaded_t)
    for h in hogs:
        h.wait()
    steal["bare loop, loaded"], s = s.percent(), Steal()
    hogs = _busy(load, seconds)
    fifo_t: list[float] = []
    fifo = bare_fifo_loop(seconds, c.rate_hz, c.late_tick_s, fifo_t)
    for h in hogs:
        h.wait()
    steal["bare SCHED_FIFO loop, loaded"], s = s.percent(), Steal()
    normal = _controller_under_load(cfg, seconds, load, realtime=False)
    steal["controller, loaded"], s = s.percent(), Steal()
    rt = _controller_under_load(cfg, seconds, load, realtime=True, operator_priority=operator_priority)
    steal["controller, loaded, --realtime"] = s.percent()
    us = 1e6
    print(
        f"{'run':34s} {'rate (Hz)':>10s} {'lowest 1 s':>11s} {'p99 late (us)':>14s} {'late ticks':>11s} "
        f"{'skipped':>8s} {'watchdog':>9s} {'stream gap (ms)':>16s}"
    )
    bare_late = {}
    for name, a, t in (
        ("bare loop, quiet", quiet, None),
        ("bare loop, loaded", loaded, loaded_t),
        ("bare SCHED_FIFO loop, loaded", fifo, fifo_t),
    ):
        late = bare_late[name] = int((a > c.late_tick_s).sum())
        low = f"{lowest_rate(t):11.0f}" if t else f"{'-':>11s}"
        print(
            f"{name:34s} {len(a) / seconds:10.1f} {low} {pct(a, 99) * us:14.1f} {late:11d} {'-':>8s} {'-':>9s} "
            f"{'-':>16s}"
        )
    for name, r in (("controller, loaded", normal), ("controller, loaded, --realtime", rt)):
        print(
            f"{name:34s} {r['rate']:10.1f} {r['lowest']:11.0f} {r['p99'] * us:14.1f} {r['late']:11d} "
            f"{r['skipped']:8d} {r['trips']:9d} {r['gap_ms']:16.1f}"
        )
    for name, r in (("controller, loaded", normal), ("controller, loaded, --realtime", rt)):
        print(f"    {name}: tick compute p50 {r['compute_p50'] * us:.0f} us, p99 {r['compute_p99'] * us:.0f} us")
    console = f"SCHED_FIFO {operator_priority}" if operator_priority > 0 else "the normal policy"
    print(f"    --realtime ran in: {rt['mode']}; its operator console under {console}")
    print(
        "    the hypervisor's steal (no thread of this machine runs, whatever its priority), % of the CPUs' time: "
        + ", ".join(f"{name} {v:.1f}" for name, v in steal.items())
    )
    print("    stream gap: the operator's own longest time between two sends")
    healthy = rt["gap_ms"] < c.command_timeout_s * 1e3
    bare_low, fifo_rate = lowest_rate(loaded_t), len(fifo) / seconds
    goals = [
        (
            "normal policy loaded: lowest one-second rate >= 0.98 x the loaded bare loop's",
            normal["lowest"] >= 0.98 * bare_low,
        ),
        (
            "normal policy loaded: late ticks <= 2 x the loaded bare loop's",
            normal["late"] <= 2 * max(bare_late["bare loop, loaded"], 1),
        ),
        ("normal policy loaded: no watchdog trip", normal["trips"] == 0),
        (
            "--realtime loaded: rate within 5 Hz of the loaded bare SCHED_FIFO loop's",
            abs(rt["rate"] - fifo_rate) <= 5.0,
        ),
        (
            "--realtime loaded: late ticks <= 2 x the loaded bare SCHED_FIFO loop's",
            rt["late"] <= 2 * max(bare_late["bare SCHED_FIFO loop, loaded"], 1),
        ),
        ("--realtime loaded: rate >= 999 Hz", rt["rate"] >= 999.0),
        ("--realtime loaded: p99 lateness <= 2 x the quiet bare loop's", rt["p99"] <= 2 * pct(quiet, 99)),
        ("--realtime loaded: the operator's stream healthy (no gap >= command_timeout_s)", healthy),
        ("--realtime loaded: no watchdog trip from the healthy 200 Hz stream", rt["trips"] == 0),
    ]
    for label, met in goals:
        print(f"    goal {label}: {'met' if met else 'NOT MET'}")
    return 0 if all(m for _, m in goals) else 1


def pct(a, q) -> float:
    return float(np.percentile(a, q)) if len(a) else float("nan")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument(
        "--backend",
        metavar="NAME",
        help="motor backend, with its drive emulator (canopen: two emulated "
        "CiA 402 drives on the virtual bus); default: hal.toml's, sim",
    )
    ap.add_argument(
        "--drives",
        choices=("process", "lockstep"),
        default="process",
        help="canopen: the emulated drives in a process of their own on a bus of this host (udp_multicast), "
        "as real drives stand beside the controller (default), or in lockstep on the virtual bus, their "
        "work done in the loop's thread",
    )
    ap.add_argument(
        "--load",
        type=int,
        metavar="N",
        help="instead: N busy processes beside the loop, four runs side by side (quiet and loaded bare "
        "loop, controller loaded with and without --realtime)",
    )
    ap.add_argument(
        "--realtime",
        action="store_true",
        help="with --load: the comparison includes --realtime (always on; kept for the command line of the README); "
        "without: the bare loop and the controller's loop both under SCHED_FIFO 80 with memory locked, as "
        "`wristctl run --realtime` runs it",
    )
    ap.add_argument(
        "--operator-priority",
        type=int,
        default=50,
        metavar="P",
        help="with --load: the operator console of the --realtime run under SCHED_FIFO P, below the loop's 80 "
        "(default 50: a healthy stream beside busy processes needs it; 0: the normal policy)",
    )
    args = ap.parse_args()
    if args.load is not None:
        return realtime_comparison(args.seconds, args.load, args.operator_priority)
    cfg = load_config()
    c = cfg.controller
    print(f"machine: {machine()}")

    # (2a) bare zenoh one-way latency between a client process and this one
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    bus = Bus(session_config(c.zenoh, listen=[endpoint]))
    bare_lat: list[float] = []
    import json

    bus.subscribe("bench/ping", lambda _k, b: bare_lat.append(time.time() - json.loads(b)["stamp"]))
    subprocess.run([sys.executable, "-c", CLIENT, endpoint, str(args.seconds / 2), "bare"], check=True)
    bus.close()
    bare_lat_a = np.array(bare_lat[100:])

    # (1a) bare timer loop
    rt = RealtimeSettings(enabled=args.realtime, priority=80, lock_memory=args.realtime)
    if args.realtime:
        status = enter_realtime(rt)  # this thread, for the bare loop; the service's loop enters it itself
        if status.problems:
            print("--realtime refused: " + "; ".join(status.problems))
            return 1
    bare = bare_loop(args.seconds, c.rate_hz, c.late_tick_s)
    if args.realtime:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))

    # (1b, 2b, 3) the controller under a 500 Hz stream from a client process
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    drives = None
    if args.backend == "canopen" and args.drives == "process":
        folder = config_on_host_bus(DEFAULT_DIR, Path(tempfile.mkdtemp(prefix="wristctl-bench-")))
        cfg = load_config(folder)
        drives = DriveEmulatorProcess(folder, rt_priority=1)
        backend = create_backend(cfg.hal, cfg.wrist.limits, args.backend)
    else:
        backend = create_backend(cfg.hal, cfg.wrist.limits, args.backend, emulate_drives=True)
    model = load_model(cfg.wrist, c.model)
    service = ControllerService(cfg, backend, model, session_config(c.zenoh, listen=[endpoint]), realtime=rt)
    service.stats.keep_history()
    service.start()
    client = subprocess.Popen([sys.executable, "-c", CLIENT, endpoint, str(args.seconds), "servo"])
    sync0, ticks0, w0 = getattr(backend, "_syncs", None), service.stats.ticks, time.monotonic()
    client.wait()
    sync1, ticks1, w1 = getattr(backend, "_syncs", None), service.stats.ticks, time.monotonic()
    granted = service.realtime_status.describe()
    service.stop()
    backend.close()
    if drives is not None:
        drives.stop()
    h = service.stats.history
    # the same number of ticks as the bare loop, from the end of the run (past start-up and homing)
    late = np.array(h["lateness"])[-len(bare) :]
    compute = np.array(h["compute"])[-len(bare) :]
    lat = np.array(h["latency"])
    thr = c.late_tick_s

    us = 1e6
    bare_late = int((bare > thr).sum())
    ctl_late = int((late > thr).sum())
    where = {
        "process": "the emulated drives in their own process, udp_multicast on this host",
        "lockstep": "the emulated drives in lockstep on the virtual bus, in the loop's thread",
    }
    print(f"backend: {type(backend).__name__}" + (f" ({where[args.drives]})" if args.backend == "canopen" else ""))
    print(
        f"scheduling: {'SCHED_FIFO 80, memory locked, both loops' if args.realtime else 'the normal policy'}; the service: {granted}"
    )
    print(f"(1) loop at {c.rate_hz:g} Hz, {args.seconds:g} s each; a tick is late beyond {thr * 1e3:g} ms")
    print(
        f"    bare timer loop : lateness p50 {pct(bare, 50) * us:7.1f} us  p99 {pct(bare, 99) * us:7.1f} us  "
        f"late {bare_late} of {len(bare)}"
    )
    print(
        f"    controller loop : lateness p50 {pct(late, 50) * us:7.1f} us  p99 {pct(late, 99) * us:7.1f} us  "
        f"late {ctl_late} of {len(late)}"
    )
    r_p99 = pct(late, 99) / pct(bare, 99)
    r_late = (ctl_late + 1) / (bare_late + 1)
    print(f"    ratio controller/bare: p99 lateness {r_p99:.2f}, late ticks {r_late:.2f} (counts + 1)")
    print(
        f"(2) servo_cp publish -> applying tick: p50 {pct(lat, 50) * 1e3:.3f} ms  p99 {pct(lat, 99) * 1e3:.3f} ms "
        f"({len(lat)} commands)"
    )
    print(
        f"    bare zenoh one-way             : p50 {pct(bare_lat_a, 50) * 1e3:.3f} ms  p99 {pct(bare_lat_a, 99) * 1e3:.3f} ms"
    )
    taken = np.array(h["commands"])[-len(bare) :]
    idle, busy = compute[taken == 0], compute[taken > 0]
    print(
        f"(3) tick compute: p50 {pct(compute, 50) * us:.1f} us  p99 {pct(compute, 99) * us:.1f} us; "
        f"ticks with no command p50 {pct(idle, 50) * us:.1f} us ({len(idle)}), "
        f"ticks that take a command p50 {pct(busy, 50) * us:.1f} us ({len(busy)}); the loop's modules "
        + ("compiled" if compiled.status().compiled else f"interpreted ({compiled.status().reason})")
    )
    if sync0 is not None and sync1 is not None:
        sync_hz, loop_hz = (sync1 - sync0) / (w1 - w0), (ticks1 - ticks0) / (w1 - w0)
        print(
            f"    SYNC sent at {sync_hz:.1f} Hz over the stream, the loop at {loop_hz:.1f} Hz "
            f"(goal: within 5 Hz of the loop's {c.rate_hz:g} Hz: {'met' if abs(sync_hz - c.rate_hz) <= 5 else 'NOT MET'})"
        )
    hot, paced = wake_penalty(c.rate_hz)
    print(
        f"    baseline, the same run: a reference workload (3 servo_cp parses) p50 {hot * us:.1f} us back to back, "
        f"{paced * us:.1f} us right after the loop's 1 ms sleep: work after a wake-up costs {paced / hot:.1f}x here"
    )
    goals = [
        ("late ticks <= 1.5 x bare", r_late <= 1.5),
        ("p99 lateness <= 1.5 x bare", r_p99 <= 1.5),
        ("end-to-end p50 <= bare zenoh + 0.7 ms", pct(lat, 50) <= pct(bare_lat_a, 50) + 0.7e-3),
        ("end-to-end p99 <= 3 ms", pct(lat, 99) <= 3e-3),
        ("tick compute p50 <= 30 us in a tick with no new command", pct(idle, 50) <= 30e-6),
        ("tick compute p50 <= 80 us in a tick that takes a servo command", pct(busy, 50) <= 80e-6),
        ("tick compute p99 <= 150 us", pct(compute, 99) <= 150e-6),
    ]
    for label, met in goals:
        print(f"    goal {label}: {'met' if met else 'NOT MET'}")
    return 0 if all(m for _, m in goals) else 1


if __name__ == "__main__":
    sys.exit(main())
