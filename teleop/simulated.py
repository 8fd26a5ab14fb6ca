"""A simulated master device: a seeded, human-like hand orientation with physiological tremor, and clutch and
presence events, published on a master's keys (``{prefix}/measured_cp``, ``operator_present``, ``clutch``).

`HandPath` is a pure function of time: slow voluntary motion (a few sinusoids per axis between
0.05 and 0.5 Hz with seeded phases, tens of degrees, roll included so that dropping it is
visible) plus tremor (a sinusoid near 10 Hz whose amplitude wanders slowly). `Schedule` says
when the operator is present and the clutch in. `publish` sends both at a fixed rate; the flags
go out on every change and twice a second (a late subscriber learns them).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from wristctl.config import load_config
from wristctl.controller import options
from wristctl.controller.signals import stop_on_signals
from wristctl.teleop.device import register_device
from wristctl.teleop.mapping import q_from_rotvec, q_mul
from wristctl.teleop.runner import master_session

log = logging.getLogger(__name__)

#: The demo's cycle (s): (time in the cycle, operator present, clutch in).
DEMO_CYCLE = (
    (0.0, False, False),
    (0.5, True, False),
    (1.0, True, True),
    (9.0, True, False),
    (11.0, True, True),
    (18.0, False, False),
)
DEMO_PERIOD_S = 20.0


@dataclass(frozen=True)
class HandPath:
    """A hand's orientation over time (see the module docstring).

    Parameters
    ----------
    seed : int
    amplitude_deg : float
        Peak voluntary rotation about x and y, roughly (deg); roll is a third of it.
    tremor_deg : float
        Tremor amplitude (deg) about x and y.
    tremor_hz : float
        Tremor frequency (Hz).
    """

    seed: int = 1
    amplitude_deg: float = 25.0
    tremor_deg: float = 0.5
    tremor_hz: float = 9.5
    _terms: tuple[Any, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        rng = np.random.default_rng(self.seed)
        terms = []
        for axis, share in ((0, 1.0), (1, 1.0), (2, 1.0 / 3.0)):
            freqs = np.array([0.07, 0.16, 0.31, 0.47]) * rng.uniform(0.85, 1.15, 4)
            amps = np.array([0.55, 0.28, 0.12, 0.05]) * share
            phases = rng.uniform(0.0, 2 * math.pi, 4)
            terms.append((axis, freqs, amps, phases))
        object.__setattr__(self, "_terms", (tuple(terms), rng.uniform(0, 2 * math.pi, 2)))

    def voluntary(self, t: float) -> np.ndarray:
        """Rotation vector (rad) of the voluntary motion at time t (s)."""
        terms, _ = self._terms
        r = np.zeros(3)
        a = math.radians(self.amplitude_deg)
        for axis, freqs, amps, phases in terms:
            r[axis] = a * float(np.sum(amps * (np.sin(2 * math.pi * freqs * t + phases) - np.sin(phases))))
        return r

    def tremor(self, t: float) -> np.ndarray:
        """Rotation vector (rad) of the tremor at time t (s): about x and y, amplitude wandering +/-30 %."""
        _, ph = self._terms
        a = math.radians(self.tremor_deg) * (1.0 + 0.3 * math.sin(2 * math.pi * 0.23 * t + ph[0]))
        w = 2 * math.pi * self.tremor_hz * t
        return np.array([a * math.sin(w + ph[1]), a * math.cos(w + 0.7 * ph[1]), 0.0])

    def orientation(self, t: float) -> np.ndarray:
        """The hand's orientation [w, x, y, z] at time t: tremor on top of the voluntary motion."""
        return q_mul(q_from_rotvec(self.tremor(t)), q_from_rotvec(self.voluntary(t)))


@dataclass(frozen=True)
class Schedule:
    """Operator presence and clutch over time: steps (t, present, clutch), repeated every `period` if given."""

    steps: tuple[tuple[float, bool, bool], ...] = DEMO_CYCLE
    period: float | None = DEMO_PERIOD_S

    def at(self, t: float) -> tuple[bool, bool]:
        if self.period is not None:
            t = t % self.period
        present, clutch = False, False
        for ts, p, c in self.steps:
            if t >= ts:
                present, clutch = p, c
        return present, clutch


def publish(
    put: Callable[[str, bytes], None],
    prefix: str,
    path: HandPath,
    schedule: Schedule,
    rate_hz: float = 250.0,
    seconds: float | None = None,
    stop: threading.Event | None = None,
    orientation: Callable[[float], np.ndarray] | None = None,
) -> int:
    """Publish the path and the schedule on the master keys until `stop` (or for `seconds`); returns samples sent.

    `put(key, payload)` sends one message; `orientation(t)` replaces the path (tests script it).
    """
    stop = stop or threading.Event()
    period = 1.0 / rate_hz
    start = time.monotonic()
    last_flags: tuple[bool, bool] | None = None
    next_flags = start
    k = 0
    while not stop.is_set():
        due = start + k * period
        now = time.monotonic()
        if seconds is not None and now - start > seconds:
            break
        if due > now and stop.wait(due - now):
            break
        t = due - start  # sampled on the master's clock, as a device samples (sent late if this thread was)
        flags = schedule.at(t)
        if flags != last_flags or time.monotonic() >= next_flags:
            put(f"{prefix}/operator_present", json.dumps({"value": flags[0]}).encode())
            put(f"{prefix}/clutch", json.dumps({"value": flags[1]}).encode())
            last_flags = flags
            next_flags = time.monotonic() + 0.5
        q = (orientation or path.orientation)(t)
        stamp = time.time() - (time.monotonic() - due)
        put(
            f"{prefix}/measured_cp",
            json.dumps(
                {"stamp": stamp, "seq": k, "position": [0.0, 0.0, 0.0], "orientation": [float(x) for x in q]}
            ).encode(),
        )
        k += 1
    return k


def cmd_simulate_master(args: argparse.Namespace) -> int:
    settings = load_config().controller.zenoh
    path = HandPath(
        seed=args.seed, amplitude_deg=args.amplitude_deg, tremor_deg=args.tremor_deg, tremor_hz=args.tremor_hz
    )
    # always engaged: present throughout, the clutch pressed again every 5 s, so that a teleoperation
    # started later engages at the next press (a clutch already held when it starts moves nothing)
    schedule = Schedule(((0.0, True, False), (0.3, True, True)), 5.0) if args.always_engaged else Schedule()
    stop = threading.Event()
    received = stop_on_signals(stop)
    with master_session(settings, [args.connect], args.listen) as bus:
        pubs = {
            k: bus.publisher(f"{args.prefix}/{k}", reliable=k != "measured_cp")
            for k in ("measured_cp", "operator_present", "clutch")
        }
        log.info(
            "simulated master %s ready: publishing %s/measured_cp at %g Hz and %s/operator_present, %s/clutch "
            "(%s), connected to %s, listening on %s%s",
            args.prefix,
            args.prefix,
            args.rate,
            args.prefix,
            args.prefix,
            "present and engaged throughout, re-pressed every 5 s" if args.always_engaged else "the 20 s demo cycle",
            args.connect,
            ", ".join(args.listen) if args.listen else "an ephemeral loopback port",
            f", for {args.duration:g} s" if args.duration is not None else ", until SIGINT",
        )
        n = publish(
            lambda key, b: pubs[key.rsplit("/", 1)[1]].put(b),
            args.prefix,
            path,
            schedule,
            rate_hz=args.rate,
            seconds=args.duration,
            stop=stop,
        )
    log.info(
        "simulated master %s stopped (%s): %d samples published",
        args.prefix,
        f"received {signal.Signals(received[0]).name}" if received else "its --duration over",
        n,
    )
    return 0


@register_device("simulate-master")
class SimulatedMaster:
    """A simulated hand on a master's keys, for a teleoperation (``wristctl teleop master``) to follow."""

    summary = "publish a simulated hand, clutch and presence on a master's keys"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument(
            "--prefix", default="master", metavar="PREFIX", help="the master's key prefix (default master)"
        )
        options.add_connect(parser)
        parser.add_argument(
            "--listen",
            action="append",
            metavar="EP",
            help="endpoint to listen on for the teleoperation (its --master-connect); default an ephemeral one",
        )
        parser.add_argument("--seed", type=int, default=1)
        parser.add_argument("--rate", type=float, default=250.0, metavar="HZ", help="measured_cp rate (default 250)")
        parser.add_argument(
            "--amplitude-deg", type=float, default=25.0, help="voluntary motion, roughly its peak (deg)"
        )
        parser.add_argument("--tremor-deg", type=float, default=0.5, help="tremor amplitude (deg)")
        parser.add_argument("--tremor-hz", type=float, default=9.5, help="tremor frequency (Hz)")
        parser.add_argument("--duration", type=float, metavar="S", help="stop after this long (default: until SIGINT)")
        parser.add_argument(
            "--always-engaged",
            action="store_true",
            help="present throughout and the clutch in, re-pressed every 5 s, instead of the 20 s demo cycle",
        )

    def run(self, args: argparse.Namespace) -> int:
        return cmd_simulate_master(args)
