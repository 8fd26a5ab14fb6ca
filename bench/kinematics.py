"""Benchmark of the kinematic models through the public API: single FK, IK and Jacobian calls, and bulk throughput.

Goals: a single IK call at most 20 us median (the inconstant and the fitted model); bulk FK and
IK of the inconstant model at least 2 million points per second on one core. Run with `make bench` or `.venv/bin/python bench/kinematics.py`.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

# This script's folder would shadow the `kinematics` package: drop it from the path.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.append(str(_HERE.parent))
from bench.common import baseline_us, machine, per_call_us  # noqa: E402
from wristctl.config import load_config  # noqa: E402
from wristctl.kinematics import load_model  # noqa: E402

N_BULK = 1_000_000


def main() -> int:
    wrist = load_config().wrist
    print(f"machine: {machine()}")
    base = baseline_us()
    print(f"baseline (empty call in the same timer loop): p50 {base['p50_us']:.2f} us")
    ok = True
    for name in ("inconstant", "constant", "fitted"):
        model = load_model(wrist, name)
        q = np.array([1.3, -0.7])
        direction = model.forward(q).direction
        fk = per_call_us(lambda: model.forward(q))
        ik = per_call_us(lambda: model.inverse(direction))
        jac = per_call_us(lambda: model.jacobian(q))
        print(f"[{name}] fast path: {model.fast}")
        for label, r in (("forward", fk), ("inverse", ik), ("jacobian", jac)):
            print(f"  {label:9s} p50 {r['p50_us']:6.2f} us   p99 {r['p99_us']:6.2f} us")
        rng = np.random.default_rng(0)
        Q = rng.uniform(-3, 3, (N_BULK, 2))
        model.forward_many(Q[:10000])
        t0 = time.perf_counter()
        P = model.forward_many(Q)
        t_fk = time.perf_counter() - t0
        D = np.ascontiguousarray(P.rotation[:, :, 2])
        model.inverse_many(D[:10000])
        t0 = time.perf_counter()
        R = model.inverse_many(D)
        t_ik = time.perf_counter() - t0
        err = float(np.abs(R.q - Q).max())
        print(
            f"  forward_many {N_BULK / t_fk / 1e6:5.2f} M points/s   inverse_many {N_BULK / t_ik / 1e6:5.2f} M points/s"
            f"   (round-trip max |dq| {err:.1e} mm)"
        )
        if name == "inconstant":
            goals = [
                ("single IK <= 20 us median", ik["p50_us"] <= 20.0),
                ("bulk FK >= 2 M points/s", N_BULK / t_fk >= 2e6),
                ("bulk IK >= 2 M points/s", N_BULK / t_ik >= 2e6),
            ]
            for label, met in goals:
                print(f"  goal {label}: {'met' if met else 'NOT MET'}")
                ok = ok and met
        if name == "fitted":
            met = ik["p50_us"] <= 20.0
            print(f"  goal single IK <= 20 us median: {'met' if met else 'NOT MET'}")
            ok = ok and met
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
