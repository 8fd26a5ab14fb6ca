"""The Cosserat twin as the simulated plant: a simulated tracker that measures the wrist's true tip.

With `wristctl run --plant twin`, the tip the controller publishes as `measured_cp` (with
`"source": "tracker"`) comes from the twin at the wires' true positions behind the simulated
drives (backlash included), with optional Gaussian tracker noise, while the controller's own
model estimate stays in the same message as `model_position`, `model_direction`, `model_theta`
and `model_phi`. Scenario reports then show the model's real error.

The twin is solved on a thread of its own, never on the control loop's: `measure(q)` hands the
newest wire positions to that thread and returns at once with the newest solved sample (a
`TrackedPose`, which names the q and the time it was measured at), like a real tracker whose
samples arrive with a latency. A warm solve takes a few milliseconds, a solve by continuation
(after a jump of the wires, e.g. when the loop was late) up to a hundred or more; the loop keeps
its rate either way. A sample older than `max_age_s` is not returned (no sample, as in a tracker
dropout), nor is one the twin could not solve. The compiled twin releases the interpreter lock
while it evaluates; the CasADi virtual machine (no C compiler) does not, which a warning says.
"""

from __future__ import annotations

import logging
import math
import random
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from wristctl.config import HalConfig
from wristctl.config.hal import PlantSettings, parse_plant
from wristctl.config.reader import Section
from wristctl.kinematics import Pose
from wristctl.kinematics.twin import Twin, TwinSolveError

log = logging.getLogger(__name__)

#: At most one warning about failed solves in this many seconds (with the count held back).
WARN_EVERY_S = 5.0


def plant_settings(hal: HalConfig, source: str = "hal.toml") -> PlantSettings:
    """hal.toml's ``[plant]`` table, validated (defaults: no difference, no load, a 40 Hz tracker 10 ms late)."""
    raw = hal.tables.get("plant")
    if raw is None:
        return PlantSettings()
    return parse_plant(Section(raw, source, "plant"))


@dataclass(frozen=True)
class TrackedPose(Pose):
    """A tracker sample: the pose, the wire positions `q` (mm) it was measured at, the time.monotonic()
    `sampled` at which `measure` was given them, and the `token` given with them (or None)."""

    q: tuple[float, float] = (0.0, 0.0)
    sampled: float = 0.0
    token: object = None


class TwinTracker:
    """Measures the twin's tip at given wire positions (mm), like an electromagnetic tracker would.

    Parameters
    ----------
    twin : Twin
        Owned by the tracker from now on (its solver keeps state and buffers: one caller at a time).
    noise_mm : float
        Standard deviation of the position noise per axis (mm).
    noise_deg : float
        Standard deviation of the direction noise (deg).
    seed : int
    background : bool
        Solve on the tracker's own thread (the default); False: `measure` solves before returning.
    max_age_s : float
        Samples older than this are not returned (background only).
    time_budget_s : float or None
        Wall-time bound of one solve (beyond it the solve fails and is counted in `failures`);
        None: only the twin's bound in evaluations (deterministic, as simulated time needs).
    clock : callable
        The clock of `sampled` (default time.monotonic; simulated time passes its own).
    plant : PlantSettings
        How the wires really are placed for a drive position (`PlantSettings.wires`): the twin is
        solved there. The sample names the drive positions it was given (`q`).
    """

    def __init__(
        self,
        twin: Twin,
        noise_mm: float = 0.0,
        noise_deg: float = 0.0,
        seed: int = 0,
        background: bool = True,
        max_age_s: float = 0.1,
        time_budget_s: float | None = 1.0,
        clock: Callable[[], float] = time.monotonic,
        plant: PlantSettings | None = None,
    ) -> None:
        self.twin = twin
        self.plant = plant or PlantSettings()
        self._load = self.plant.tip_load if any(self.plant.tip_load) else None  # the twin's load on the tip
        self.noise_mm = noise_mm
        self.noise_rad = math.radians(noise_deg)
        self.background = background
        self.max_age_s = max_age_s
        self.time_budget_s = time_budget_s
        self.clock = clock
        self._rng = random.Random(seed)
        self.failures = 0  # solves that failed (no solution, or over their bound)
        self.solves = 0  # solves done
        self.stale = 0  # measure calls that found no sample recent enough
        self.slowest_s = 0.0  # the longest solve so far
        self._cv = threading.Condition()
        self._request: tuple[tuple[float, float], float, object] | None = None
        self._result: TrackedPose | None = None
        self._thread: threading.Thread | None = None
        self._closed = False
        self._busy = False
        self._next_warning = 0.0
        self._held = 0
        if not twin.fast:
            log.warning(
                "tracker: the twin runs on the CasADi virtual machine, which holds the interpreter lock "
                "for each evaluation (about 10 ms): the control loop will be late while it solves"
            )

    def measure(self, q: tuple[float, float], token: object = None) -> TrackedPose | None:
        """The newest tracker sample (at most `max_age_s` old), or None; hands q over for the next one.
        Without `background`, the sample at q itself (None when the twin cannot be solved there)."""
        lim = self.twin.dl_max
        qc = (max(-lim[0], min(lim[0], float(q[0]))), max(-lim[1], min(lim[1], float(q[1]))))
        now = self.clock()
        if not self.background:
            return self._solve(qc, now, token)
        with self._cv:
            if self._closed:
                return None
            if self._thread is None:
                self._thread = threading.Thread(target=self._worker, name="wristctl tracker", daemon=True)
                self._thread.start()
            self._request = (qc, now, token)
            self._cv.notify()
            result = self._result
        if result is None or now - result.sampled > self.max_age_s:
            self.stale += 1
            return None
        return result

    def newest(self) -> TrackedPose | None:
        """The newest solved sample (background), without handing over a new q."""
        with self._cv:
            return self._result

    def wait_idle(self, timeout: float = 5.0) -> bool:
        """Wait until the thread has solved every request handed to it (tests)."""
        end = time.monotonic() + timeout
        with self._cv:
            while self._request is not None or self._busy:
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(left)
        return True

    def close(self, timeout: float = 1.0) -> None:
        """Stop the tracker's thread (it finishes the solve it is in, which is bounded)."""
        with self._cv:
            self._closed = True
            self._cv.notify_all()
            thread = self._thread
        if thread is not None:
            thread.join(timeout)

    # ------------------------------------------------------------ internals
    def _worker(self) -> None:
        while True:
            with self._cv:
                while self._request is None and not self._closed:
                    self._cv.wait()
                if self._closed:
                    return
                assert self._request is not None  # not closed: the loop above waited for one
                q, sampled, token = self._request
                self._request = None
                self._busy = True
            try:
                sample = self._solve(q, sampled, token)
            except Exception as e:  # the thread must outlive anything one solve raises
                self.failures += 1
                self._warn(f"unexpected error solving the twin at q = {q}: {e!r}", exc_info=True)
                sample = None
            with self._cv:
                self._result = sample
                self._busy = False
                self._cv.notify_all()

    def _solve(self, q: tuple[float, float], sampled: float, token: object) -> TrackedPose | None:
        t0 = time.perf_counter()
        lim = self.twin.dl_max
        w = self.plant.wires(q)
        wires = (max(-lim[0], min(lim[0], w[0])), max(-lim[1], min(lim[1], w[1])))
        try:
            pose = self.twin.solve(wires, wext=self._load, time_budget_s=self.time_budget_s).pose
        except TwinSolveError as e:
            self.failures += 1
            self._warn(str(e))
            return None
        finally:
            self.solves += 1
            self.slowest_s = max(self.slowest_s, time.perf_counter() - t0)
        if self.noise_mm != 0.0 or self.noise_rad != 0.0:
            pose = self._noisy(pose)
        return TrackedPose(pose.position, pose.rotation, pose.theta, pose.phi, q, sampled, token)

    def _warn(self, what: str, exc_info: bool = False) -> None:
        """One warning per `WARN_EVERY_S` at most (a flood of log lines could fill a pipe and block)."""
        now = time.monotonic()
        if now < self._next_warning:
            self._held += 1
            return
        more = f" ({self._held} more failed solve(s) since the last warning)" if self._held else ""
        log.warning("tracker: %s%s", what, more, exc_info=exc_info)
        self._held = 0
        self._next_warning = now + WARN_EVERY_S

    def _noisy(self, pose: Pose) -> Pose:
        g = self._rng.gauss
        pos = pose.position + np.array([g(0, self.noise_mm) for _ in range(3)])
        theta = max(0.0, pose.theta + g(0, self.noise_rad))
        phi = pose.phi + (g(0, self.noise_rad) / max(math.sin(pose.theta), 1e-3) if pose.theta > 1e-6 else 0.0)
        return Pose(pos, _rotation(theta, phi), theta, phi)


class TrackerPublisher:
    """The twin plant's tracker on the wire, in real time (`wristctl run --plant twin`).

    Every 1 / tracker_rate_hz s it takes the tracker's newest sample (the twin at where the wires
    really were, with the tracker's noise) and, `tracker_latency_s` after that sample was measured,
    publishes it with the wall-clock time it was measured: what an electromagnetic tracker's
    program sends on ``{prefix}/tracker/measured_cp``, and tip feedback closes the loop on.
    """

    def __init__(self, tracker: TwinTracker, put: Callable[[bytes], None], settings: PlantSettings) -> None:
        self.tracker = tracker
        self.put = put
        self.settings = settings
        self.published = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="wristctl plant tracker", daemon=True)

    def start(self) -> TrackerPublisher:
        self._thread.start()
        return self

    def close(self, timeout: float = 1.0) -> None:
        self._stop.set()
        self._thread.join(timeout)

    def _run(self) -> None:
        from wristctl.controller import protocol as P

        period, latency = 1.0 / self.settings.tracker_rate_hz, self.settings.tracker_latency_s
        last: float | None = None
        due = time.monotonic()
        while not self._stop.wait(max(0.0, due - time.monotonic())):
            due += period
            s = self.tracker.newest()
            if s is None or s.sampled == last:
                continue
            last = s.sampled
            if self._stop.wait(max(0.0, s.sampled + latency - time.monotonic())):
                return
            stamp = time.time() - (time.monotonic() - s.sampled)
            try:
                self.put(P.encode({"stamp": stamp, "theta": s.theta, "phi": s.phi}))
                self.published += 1
            except Exception as e:  # noqa: BLE001  (a closed session at shutdown: the thread ends)
                log.warning("plant tracker: cannot publish: %s", e)
                return


class LockstepTracker:
    """The twin tracker on simulated time (`controller.simtime`): synchronous and deterministic.

    Each `measure(q)` solves the twin at q before it returns (no thread, no wall-time bound: only
    the twin's bound in evaluations) and returns the sample of the previous call, which is what
    the threaded `TwinTracker` returns when every solve finishes within a feedback period (a warm
    solve takes about 0.5 ms, a period is 5 ms): a sample one period old. A sample older than
    `max_age_s` on the simulated clock is not returned, as in the threaded tracker.

    Parameters
    ----------
    twin : Twin
        Owned from now on; its warm start is forgotten first, so that a run does not depend on
        what the twin solved before it.
    clock : callable
        The simulated clock (s).
    noise_mm, noise_deg, seed, max_age_s, plant
        As `TwinTracker`'s.
    """

    def __init__(
        self,
        twin: Twin,
        clock: Callable[[], float],
        noise_mm: float = 0.0,
        noise_deg: float = 0.0,
        seed: int = 0,
        max_age_s: float = 0.1,
        plant: PlantSettings | None = None,
    ) -> None:
        twin.forget()
        self.tracker = TwinTracker(
            twin,
            noise_mm,
            noise_deg,
            seed,
            background=False,
            max_age_s=max_age_s,
            time_budget_s=None,
            clock=clock,
            plant=plant,
        )
        self.clock = clock
        self.max_age_s = max_age_s
        self.stale = 0
        self._previous: TrackedPose | None = None

    @property
    def failures(self) -> int:
        return self.tracker.failures

    @property
    def solves(self) -> int:
        return self.tracker.solves

    def measure(self, q: tuple[float, float], token: object = None) -> TrackedPose | None:
        """The sample of the previous call (None at the first, after a failed solve, or when too old); solves q now."""
        fresh = self.tracker.measure(q, token)
        out, self._previous = self._previous, fresh
        if out is None or self.clock() - out.sampled > self.max_age_s:
            self.stale += 1
            return None
        return out

    def close(self) -> None:
        """Nothing runs on a thread: nothing to stop."""


def _rotation(theta: float, phi: float) -> np.ndarray:
    c, s = math.cos(phi), math.sin(phi)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    ry = np.array([[math.cos(theta), 0, math.sin(theta)], [0, 1, 0], [-math.sin(theta), 0, math.cos(theta)]])
    out: np.ndarray = rz @ ry @ rz.T
    return out
