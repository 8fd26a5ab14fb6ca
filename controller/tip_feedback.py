"""Tip feedback: a tracker's samples of the tip correct the goals the controller solves the IK for.

A tip tracker (an electromagnetic tracker's program, or the twin plant's simulated one) publishes
the measured tip direction with the time it was measured (`{prefix}/tracker/measured_cp`,
docs/protocol.md "Tip feedback"). Each sample is set against the drive positions measured at the
sample's stamp (looked up in the history of the last `history_s` of measured positions, so that
the tracker's latency does not count as error). Two estimates follow from it:

- a calibration of the transmission (`WireCalibration`): the wire positions the model needs to
  produce the measured tip (its IK of the measurement), against the drive positions, fit an
  affine map by recursive least squares with forgetting (the wires' gain, slack and coupling as
  the model sees them, locally: the model's error field is not affine over the whole square);
- an integral correction of what the calibrated model still gets wrong: a direction offset that
  takes the fraction `gain` of each sample's remaining error.

Both become one direction offset added to each Cartesian goal before its IK: the calibration's
share is how far it would move the model's tip at that goal. That total offset is what is bounded
and rate-limited: never larger than `max_correction_deg`, never changing faster than
`max_rate_deg_s`, whatever the tracker says (a tracker that lies can move the goal by that much
and no more). Anti-windup: while the corrected goal is beyond reach, a sample may shrink the
integral correction but never grow it. At most one sample per 1 / max_sample_rate_hz is used
(the newest): a flood of samples costs the loop no more than a fast tracker does.

When no sample has come for `timeout_s`, the loop is open again: said once, and the corrections
are ramped out (within the same rate limit: no jump; the smoother's jerk limits the rest); the
next sample closes it again, said once too. Pure: no zenoh, no clock of its own.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any, Protocol

import numpy as np

from wristctl.config.controller import TipFeedbackConfig
from wristctl.kinematics.pose import angles_to_direction, direction_to_angles


class _Model(Protocol):
    def forward(self, q: tuple[float, float]) -> Any: ...

    def inverse_angles(self, theta: float, phi: float) -> Any: ...


class WireCalibration:
    """An affine map from where the drives are to where the model sees the wires, learned online.

    ``apparent = A q + b`` is fitted by recursive least squares with forgetting, one sample at a
    time; it starts at the identity, and its covariance is bounded, so that a wrist held still (no
    excitation) cannot wind it up.
    """

    def __init__(self, forgetting: float = 0.9, p0: float = 1.0, p_max: float = 100.0) -> None:
        self.theta = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])  # rows q1, q2, 1; columns apparent 1, 2
        self.P = np.eye(3) * p0
        self.lam = forgetting
        self.p_max = p_max

    def update(self, q: tuple[float, float], apparent: tuple[float, float]) -> None:
        x = np.array([q[0], q[1], 1.0])
        px = self.P @ x
        k = px / (self.lam + x @ px)
        self.theta += np.outer(k, np.asarray(apparent) - x @ self.theta)
        P = self.P - np.outer(k, px)
        self.P = P / self.lam if np.trace(P) / self.lam < self.p_max else P

    def apparent(self, q: tuple[float, float]) -> tuple[float, float]:
        """Where the model sees the wires when the drives are at q."""
        a = np.array([q[0], q[1], 1.0]) @ self.theta
        return float(a[0]), float(a[1])

    def drives(self, q_model: tuple[float, float]) -> tuple[float, float]:
        """The drive positions at which the model sees its wires at `q_model`; `q_model` itself where the map
        cannot be inverted (a fit driven singular, or not finite, by samples that lie)."""
        (a00, a10), (a01, a11), (b0, b1) = self.theta.tolist()  # apparent = A q + b, A = theta[:2].T
        det = a00 * a11 - a01 * a10
        if not (math.isfinite(det) and abs(det) > 1e-6 and math.isfinite(b0) and math.isfinite(b1)):
            return q_model
        y0, y1 = q_model[0] - b0, q_model[1] - b1
        return (a11 * y0 - a01 * y1) / det, (a00 * y1 - a10 * y0) / det


def _turn(g: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """The angle (rad) between the directions g + a and g + b."""
    u, v = g + a, g + b
    c = float(u @ v) / math.sqrt(float(u @ u) * float(v @ v))
    return math.acos(max(-1.0, min(1.0, c)))


def _within(g: np.ndarray, start: np.ndarray, target: np.ndarray, limit: float) -> np.ndarray:
    """The offset on the way from `start` to `target` whose direction g + offset turns at most `limit` (rad)
    from g + start: `target` itself when it is within, else a point short of it (scaled until it is)."""
    if _turn(g, start, target) <= limit:
        return target
    step, s = target - start, 1.0
    for _ in range(8):  # the angle grows about linearly with s: a few rescalings reach the limit from below
        s *= 0.999 * limit / max(_turn(g, start, start + s * step), 1e-300)
        if _turn(g, start, start + s * step) <= limit:
            break
    out = start + s * step
    return out if _turn(g, start, out) <= limit else start


class TipFeedback:
    """The correction of the goals from a tracker's samples (see the module docstring).

    Parameters
    ----------
    cfg : TipFeedbackConfig
    model : WristModel
        The controller's model: its IK of the measured tip and of the goals, its FK.
    rate_hz : float
        The loop rate at which `record` is called (sizes the history).
    limits : (float, float)
        The joint limits (mm): the model is evaluated within them.
    """

    def __init__(
        self, cfg: TipFeedbackConfig, model: _Model, rate_hz: float, limits: tuple[float, float] = (3.0, 3.0)
    ) -> None:
        self.cfg = cfg
        self.model = model
        self.limits = limits
        self._history: deque[tuple[float, float, float]] = deque(maxlen=int(cfg.history_s * rate_hz * 2) + 2)
        self.correction = np.zeros(3)  # the integral correction (a direction offset)
        self.applied = np.zeros(3)  # the total offset given to the newest goal: bounded, rate-limited
        self._applied_at: float | None = None
        self.calibration = WireCalibration(cfg.calibration_forgetting)
        self.weight = 0.0  # how much of the calibration is used: 1 while the loop is closed, ramped in and out
        self.closed = False  # a sample came within timeout_s
        self.saturated = False  # the last corrected goal was beyond reach
        self.samples = 0  # samples taken into the corrections
        self._last_sample: float | None = None  # the loop time of the newest sample taken
        self._max_rate = math.radians(cfg.max_rate_deg_s)
        self._max = math.radians(cfg.max_correction_deg)
        self._ramp_s = cfg.max_correction_deg / cfg.max_rate_deg_s

    @property
    def correction_deg(self) -> float:
        """The size of the total offset given to the newest goal (deg)."""
        return math.degrees(float(np.linalg.norm(self.applied)))

    def record(self, stamp: float, q: tuple[float, float]) -> None:
        """The drive positions (mm) measured at the wall-clock `stamp` (s): once per tick."""
        self._history.append((stamp, q[0], q[1]))

    def q_at(self, stamp: float) -> tuple[float, float] | None:
        """The measured drive positions at `stamp`, interpolated; None outside the last `history_s`."""
        h = self._history
        if not h or stamp > h[-1][0] or stamp < max(h[0][0], h[-1][0] - self.cfg.history_s):
            return None
        later = h[-1]
        for earlier in reversed(h):
            if earlier[0] <= stamp:
                span = later[0] - earlier[0]
                w = (stamp - earlier[0]) / span if span > 0 else 0.0
                return (earlier[1] + w * (later[1] - earlier[1]), earlier[2] + w * (later[2] - earlier[2]))
            later = earlier
        return None

    def _clip(self, q: tuple[float, float]) -> tuple[float, float]:
        lim = self.limits
        return (max(-lim[0], min(lim[0], q[0])), max(-lim[1], min(lim[1], q[1])))

    def _direction(self, q: tuple[float, float]) -> np.ndarray:
        return np.asarray(self.model.forward(self._clip(q)).rotation)[:, 2]

    def due(self, now: float) -> bool:
        """Whether a sample arriving now would be used (at most one per 1 / max_sample_rate_hz)."""
        return self._last_sample is None or now - self._last_sample >= 1.0 / self.cfg.max_sample_rate_hz - 1e-9

    def observe(self, now: float, theta: float, phi: float, stamp: float) -> tuple[bool, str | None]:
        """Take a sample of the tip (theta, phi, rad) measured at the wall-clock `stamp`, at loop time
        `now`. Returns whether it was used, and what to say: why not, or that the loop is closed again."""
        q = self.q_at(stamp)
        if q is None:
            h = self._history
            where = (
                "no wire positions measured yet"
                if not h
                else f"{stamp - h[-1][0]:.3f} s ahead of the newest measured positions"
                if stamp > h[-1][0]
                else f"{h[-1][0] - stamp:.3f} s old, beyond the {self.cfg.history_s:g} s of measured positions kept"
            )
            return False, f"tracker sample at stamp {stamp!r} not used: {where} (tip feedback: history_s)"
        seen = self.model.inverse_angles(theta, phi)  # the wires the model needs for the measured tip
        if self.cfg.calibrate_wires and not seen.saturated:
            self.calibration.update(q, (float(seen.q[0]), float(seen.q[1])))
        error = self._direction(self.calibration.apparent(q)) - angles_to_direction(theta, phi)
        dt = now - self._last_sample if self._last_sample is not None else self.cfg.timeout_s
        step = self.cfg.gain * (error - self.correction)
        bound = self._max_rate * max(dt, 0.0)
        n = float(np.linalg.norm(step))
        if n > bound:
            step *= bound / n
        new = self.correction + step
        size = float(np.linalg.norm(new))
        if size > self._max:
            new *= self._max / size
        if not (self.saturated and np.linalg.norm(new) > np.linalg.norm(self.correction)):
            self.correction = new  # anti-windup: beyond reach, a sample may shrink it, never grow it
        self.samples += 1
        self._last_sample = now
        if not self.closed:
            self.closed = True
            return True, "tracker samples arriving: tip feedback closes the loop on them"
        return True, None

    def tick(self, now: float, dt: float) -> str | None:
        """Once per tick: the loop opens when the tracker falls silent, and the corrections ramp out."""
        if not self.closed and self.weight == 0.0 and not any(self.correction.tolist()):
            return None  # no tracker, or its corrections all ramped out: nothing to do on this tick
        said = None
        if self.closed and self._last_sample is not None and now - self._last_sample > self.cfg.timeout_s:
            self.closed = False
            said = (
                f"tracker silent for {self.cfg.timeout_s:g} s: open loop, the correction of "
                f"{self.correction_deg:.2f} deg ramped out at {self.cfg.max_rate_deg_s:g} deg/s"
            )
        if not self.closed:
            size = float(np.linalg.norm(self.correction))
            if size > 0.0:
                self.correction *= max(0.0, size - self._max_rate * dt) / size
        step = dt / self._ramp_s
        self.weight = min(1.0, self.weight + step) if self.closed else max(0.0, self.weight - step)
        return said

    def corrected(self, now: float, theta: float, phi: float) -> tuple[float, float]:
        """The goal (theta, phi, rad) to solve the IK for, so that the measured tip reaches (theta, phi):
        the goal plus the total offset, bounded by max_correction_deg and changed by at most
        max_rate_deg_s since the previous goal."""
        if self.weight == 0.0 and not any(self.applied.tolist()) and not any(self.correction.tolist()):
            self._applied_at = now  # no tracker, or its corrections all ramped out: the goal as it is
            return theta, phi
        g = angles_to_direction(theta, phi)
        want = self.correction.copy()
        if self.weight > 0.0:  # the calibration's share: how far it moves the model's tip at this goal
            q = tuple(float(v) for v in self.model.inverse_angles(theta, phi).q)
            moved = self._direction(self.calibration.drives(q)) - self._direction(q)  # type: ignore[arg-type]
            want += self.weight * moved
        # both limits in angles at this goal: the offset turns g by at most max_correction_deg, and the goal
        # turns by at most max_rate_deg_s x dt against the previous offset applied to this goal
        want = _within(g, np.zeros(3), want, self._max)
        dt = now - self._applied_at if self._applied_at is not None else self._ramp_s
        self.applied = _within(g, self.applied, want, self._max_rate * max(dt, 0.0))
        self._applied_at = now
        if not self.applied.any():
            return theta, phi
        d = g + self.applied
        t, p = direction_to_angles(d / np.linalg.norm(d))
        if t < 1e-9:
            p = phi  # straight: the bending plane is any; keep the goal's
        return float(t), float(p)
