"""Benchmark of the simulated drive: the cost of one read + write cycle at the 1 kHz control period.

Goal: at most 20 us median. Run with `make bench` or `.venv/bin/python bench/hal.py`.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

# This script's folder would shadow the `hal` package: drop it from the path.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.append(str(_HERE.parent))
from bench.common import baseline_us, machine, per_call_us  # noqa: E402

from wristctl.config import load_config  # noqa: E402
from wristctl.hal import MotorCommand, create_backend  # noqa: E402


def main() -> int:
    cfg = load_config()
    b = create_backend(cfg.hal, cfg.wrist.limits)
    b.enable()
    dt = 0.001
    state = {"t": 0.0, "k": 0}

    def cycle() -> None:
        state["t"] += dt
        state["k"] += 1
        t = state["t"]
        b.read(t, dt)
        b.write(t, dt, MotorCommand((0.5 * math.sin(t), 0.5 * math.cos(t)), (0.5 * math.cos(t), -0.5 * math.sin(t))))

    print(f"machine: {machine()}")
    base = baseline_us()
    r = per_call_us(cycle, n=20000)
    substeps = math.ceil(dt / cfg.hal.sim.substep_s)
    print(f"baseline (empty call in the same timer loop): p50 {base['p50_us']:.2f} us")
    print(f"sim read+write at dt = 1 ms ({substeps} sub-steps per axis): p50 {r['p50_us']:.2f} us, p99 {r['p99_us']:.2f} us")
    met = r["p50_us"] <= 20.0
    print(f"goal read+write <= 20 us median: {'met' if met else 'NOT MET'}")
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())
