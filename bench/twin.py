"""Benchmark of the Cosserat twin: warm-started solves along a stream, and cold solves by continuation.

Goals: a warm-started solve at most 2 ms median; a cold solve anywhere in the +/-3 mm square by
continuation at most 300 ms. Run with `make bench` or `.venv/bin/python bench/twin.py`.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.append(str(_HERE.parent))
from bench.common import baseline_us, machine  # noqa: E402
from wristctl.config import load_config  # noqa: E402
from wristctl.kinematics.twin import Twin  # noqa: E402


def main() -> int:
    print(f"machine: {machine()}")
    print(f"baseline (empty call in the same timer loop): p50 {baseline_us()['p50_us']:.2f} us")
    t0 = time.perf_counter()
    twin = Twin(load_config().wrist)
    print(
        f"build (and compile, or load from the cache): {time.perf_counter() - t0:.2f} s; native: {twin.fast}; "
        f"{twin.params.steps} RK4 steps per rod"
    )
    # warm: a 500 Hz stream along a cone (q moves about 0.01 mm between solves)
    warm, iters, jacobians = [], [], []
    for k in range(2000):
        a = 2 * math.pi * k / 1000
        q = [1.5 * math.cos(a), 1.5 * math.sin(a)]
        t = time.perf_counter()
        s = twin.solve(q)
        warm.append(time.perf_counter() - t)
        iters.append(s.iterations)
        jacobians.append(s.jacobians)
    warm_ms = np.array(warm[10:]) * 1e3
    print(
        f"warm solve: p50 {np.median(warm_ms):.3f} ms, p99 {np.percentile(warm_ms, 99):.3f} ms "
        f"({np.median(iters):.0f} steps median, Newton and chord; {np.mean(jacobians):.2f} Jacobians per solve)"
    )
    cold = []
    for a in np.linspace(-3, 3, 7):
        for b in np.linspace(-3, 3, 7):
            twin._last = None
            t = time.perf_counter()
            twin.solve([a, b])
            cold.append(time.perf_counter() - t)
    cold_ms = np.array(cold) * 1e3
    print(
        f"cold solve by continuation over a 7x7 grid of the square: p50 {np.median(cold_ms):.1f} ms, "
        f"max {cold_ms.max():.1f} ms"
    )
    goals = [("warm solve <= 2 ms median", np.median(warm_ms) <= 2.0), ("cold solve <= 300 ms", cold_ms.max() <= 300.0)]
    for label, met in goals:
        print(f"goal {label}: {'met' if met else 'NOT MET'}")
    return 0 if all(m for _, m in goals) else 1


if __name__ == "__main__":
    sys.exit(main())
