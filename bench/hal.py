"""Benchmark of the motor backends: the cost of one read + write cycle at the 1 kHz control period.

The simulated drive back to back (goal: at most 20 us median), and beside it in the same run the
canopen backend over python-can's virtual bus with two emulated CiA 402 drives, paced at 1 kHz as the
loop calls it (no goal; figures only): (a) the emulator in lockstep, as `wristctl run --emulate-drives`
runs it: RPDOs and SYNC out, both drives' work (physics, state machine, TPDOs) in the caller's thread,
TPDOs drained; (b) the emulator in its own thread: the loop's share only, though it contends with
that thread for the interpreter.
Run with `make bench` or `.venv/bin/python bench/hal.py`.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

# This script's folder would shadow the `hal` package: drop it from the path.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.append(str(_HERE.parent))
from bench.common import baseline_us, machine, per_call_us  # noqa: E402
from wristctl.config import load_config  # noqa: E402
from wristctl.hal import MotorCommand, create_backend  # noqa: E402


def cycler(b, dt: float = 0.001):
    """One read + write of a 0.5 mm circle at 1 rad/s, on the backend's clock."""
    state = {"t": 0.0}

    def cycle() -> None:
        state["t"] += dt
        t = state["t"]
        b.read(t, dt)
        b.write(t, dt, MotorCommand((0.5 * math.sin(t), 0.5 * math.cos(t)), (0.5 * math.cos(t), -0.5 * math.sin(t))))

    return cycle


def paced_us(cycle, n: int, period: float = 0.001) -> dict[str, float]:
    """Median and 99th percentile of `cycle` (us) called on absolute 1 kHz deadlines, as the loop does."""
    t = np.empty(n)
    clock = time.perf_counter_ns
    deadline = time.monotonic()
    for i in range(n):
        deadline += period
        delay = deadline - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        t0 = clock()
        cycle()
        t[i] = clock() - t0
    t /= 1000.0
    return {"p50_us": float(np.median(t)), "p99_us": float(np.percentile(t, 99))}


def canopen_paced(cfg, lockstep: bool, n: int = 3000) -> tuple[dict[str, float], str]:
    """read + write of the canopen backend paced at 1 kHz; and how the drives are at the end."""
    b = create_backend(cfg.hal, cfg.wrist.limits, "canopen", emulate_drives=True, lockstep=lockstep)
    try:
        b.enable()
        cycle = cycler(b)
        paced_us(cycle, 100)  # through the state machine to operation enabled
        r = paced_us(cycle, n)
        st = b.read(b.t + 0.001, 0.001)
        health = st.fault_text or ("operation enabled" if all(a.enabled for a in st.axes) else st.lifecycle.value)
    finally:
        b.close()
    return r, health


def main() -> int:
    cfg = load_config()
    b = create_backend(cfg.hal, cfg.wrist.limits)
    b.enable()
    dt = 0.001
    cycle = cycler(b, dt)

    print(f"machine: {machine()}")
    base = baseline_us()
    r = per_call_us(cycle, n=20000)
    substeps = math.ceil(dt / cfg.hal.sim.substep_s)
    print(f"baseline (empty call in the same timer loop): p50 {base['p50_us']:.2f} us")
    print(
        f"sim read+write at dt = 1 ms ({substeps} sub-steps per axis): p50 {r['p50_us']:.2f} us, p99 {r['p99_us']:.2f} us"
    )
    for lockstep, how in (
        (True, "drives in lockstep, their work included (wristctl run --emulate-drives)"),
        (False, "drives in their own thread, their work not included"),
    ):
        c, health = canopen_paced(cfg, lockstep)
        print(
            f"canopen read+write over the virtual bus at 1 kHz, {how}: p50 {c['p50_us']:.1f} us, "
            f"p99 {c['p99_us']:.1f} us; drives at the end: {health}"
        )
    met = r["p50_us"] <= 20.0
    print(f"goal read+write <= 20 us median: {'met' if met else 'NOT MET'}")
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())
