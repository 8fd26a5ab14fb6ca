"""Helpers shared by the benchmarks: per-call timing against a bare-loop baseline, and a machine line."""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable

import numpy as np


def machine() -> str:
    """One line naming the machine the figures come from."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}"


def per_call_us(fn: Callable[[], object], n: int = 20000, warmup: int = 500) -> dict[str, float]:
    """Median and 99th percentile of single calls (us), each timed on its own."""
    for _ in range(warmup):
        fn()
    t = np.empty(n)
    clock = time.perf_counter_ns
    for i in range(n):
        t0 = clock()
        fn()
        t[i] = clock() - t0
    t /= 1000.0
    return {"p50_us": float(np.median(t)), "p99_us": float(np.percentile(t, 99))}


def baseline_us(n: int = 20000) -> dict[str, float]:
    """The same timer loop around an empty call: what the figures above include of the harness."""
    return per_call_us(lambda: None, n)


class Steal:
    """The share of the CPUs' time the hypervisor gave to others (steal, /proc/stat) since `start`:
    on a virtual machine, time in which no thread of this one runs, whatever its priority."""

    def __init__(self) -> None:
        self._first = self._read()

    @staticmethod
    def _read() -> tuple[int, int] | None:
        try:
            with open("/proc/stat") as f:
                fields = [int(v) for v in f.readline().split()[1:]]
        except (OSError, ValueError):
            return None
        return (fields[7] if len(fields) > 7 else 0), sum(fields[:8])

    def percent(self) -> float:
        """Steal since construction, in percent of all CPUs' time (nan where /proc/stat is not there)."""
        now = self._read()
        if now is None or self._first is None or now[1] <= self._first[1]:
            return float("nan")
        return 100.0 * (now[0] - self._first[0]) / (now[1] - self._first[1])
