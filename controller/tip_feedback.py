"""Tip feedback: a tracker's samples of the tip correct the goals the controller sends to the drives.

A tip tracker (an electromagnetic tracker's program, or the twin plant's simulated one) publishes
the measured tip direction with the time it was measured (`{prefix}/tracker/measured_cp`,
docs/protocol.md "Tip feedback"). Each sample is set against the wire positions measured at the
sample's stamp (looked up in the history of the last `history_s` of measured positions, so that
the tracker's latency does not count as error). Two corrections follow from it:

- a calibration of the transmission (`WireCalibration`): the wire positions the model needs to
  produce the measured tip (its IK of the measurement), against the drive positions, fit an
  affine map by recursive least squares (per-wire gain, slack and coupling, as the model sees
  them); the drives are then sent the positions at which the model's wires stand where the IK put
  them;
- an integral correction of what the calibrated model still gets wrong: a direction offset in the
  base frame that takes the fraction `gain` of each sample's remaining error (it converges to the
  model's bias near the current pose and averages the tracker's noise), changes no faster than
  `max_rate_deg_s` and is never larger than `max_correction_deg`. A Cartesian goal g is solved by
  the IK as g + offset, so that the measured tip, not the model's, reaches g.

Anti-windup: while the corrected goal is beyond reach (the IK saturates, or the drives would
leave their joint limits), a sample may shrink the offset but never grow it. When no sample has
come for `timeout_s`, the loop is open again: said once, and both corrections are ramped out
(the offset at `max_rate_deg_s`, the calibration over max_correction_deg / max_rate_deg_s
seconds: each goal moves a little, and the smoother's jerk limits the rest, no jump); the next
sample closes it again, said once too. Pure: no zenoh, no clock of its own (times are passed in).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any, Protocol

import numpy as np

from wristctl.config.controller import TipFeedbackConfig
from wristctl.kinematics.model import angles_to_direction, direction_to_angles


class _Model(Protocol):
    def forward(self, q: tuple[float, float]) -> Any: ...

    def inverse_angles(self, theta: float, phi: float) -> Any: ...


class WireCalibration:
    """An affine map from where the drives are to where the model sees the wires, learned online.

    ``apparent = A q + b`` is fitted by recursive least squares with forgetting, one sample at a
    time; it starts at the identity, and its covariance is bounded, so that a wrist held still (no
    excitation) cannot wind it up.
    """

    def __init__(self, forgetting: float = 0.995, p0: float = 1.0, p_max: float = 100.0) -> None:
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
        """The drive positions at which the model sees its wires at `q_model`."""
        A, b = self.theta[:2].T, self.theta[2]
        q = np.linalg.solve(A, np.asarray(q_model) - b)
        return float(q[0]), float(q[1])


class TipFeedback:
    """The corrections of the goals from a tracker's samples (see the module docstring).

    Parameters
    ----------
    cfg : TipFeedbackConfig
    model : WristModel
        The controller's model: its IK of the measured tip, its FK at the calibrated wire positions.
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
        self._history: deque[tuple[float, float, float]] = deque(maxlen=int(cfg.history_s * rate_hz) + 2)
        self.correction = np.zeros(3)
        self.calibration = WireCalibration()
        self.weight = 0.0  # how much of the calibration is used: 1 while the loop is closed, ramped in and out
        self.closed = False  # a sample came within timeout_s
        self.saturated = False  # the last corrected goal was beyond reach
        self.samples = 0  # samples taken into the corrections
        self.last_error_deg = 0.0  # the newest sample's error against the calibrated model (deg)
        self._last_sample: float | None = None  # the loop time of the newest sample taken
        self._max_rate = math.radians(cfg.max_rate_deg_s)
        self._max = math.radians(cfg.max_correction_deg)
        self._ramp_s = cfg.max_correction_deg / cfg.max_rate_deg_s

    @property
    def correction_deg(self) -> float:
        return math.degrees(float(np.linalg.norm(self.correction)))

    def record(self, stamp: float, q: tuple[float, float]) -> None:
        """The drive positions (mm) measured at the wall-clock `stamp` (s): once per tick."""
        self._history.append((stamp, q[0], q[1]))

    def q_at(self, stamp: float) -> tuple[float, float] | None:
        """The measured drive positions at `stamp`, interpolated; None outside the history."""
        h = self._history
        if not h or stamp > h[-1][0] or stamp < h[0][0]:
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

    def observe(self, now: float, theta: float, phi: float, stamp: float) -> str | None:
        """Take a sample of the tip (theta, phi, rad) measured at the wall-clock `stamp`, at loop time
        `now`. Returns what to say: why the sample was not used, or that the loop is closed again."""
        q = self.q_at(stamp)
        if q is None:
            h = self._history
            where = (
                "no wire positions measured yet"
                if not h
                else f"{h[-1][0] - stamp:.3f} s old, beyond the {self.cfg.history_s:g} s of measured positions kept"
                if stamp < h[0][0]
                else f"{stamp - h[-1][0]:.3f} s ahead of the newest measured positions"
            )
            return f"tracker sample at stamp {stamp!r} not used: {where} (tip feedback: history_s)"
        seen = self.model.inverse_angles(theta, phi)  # the wires the model needs for the measured tip
        if self.cfg.calibrate_wires and not seen.saturated:
            self.calibration.update(q, (float(seen.q[0]), float(seen.q[1])))
        pose = self.model.forward(self._clip(self.calibration.apparent(q)))
        model_dir = np.asarray(pose.rotation)[:, 2]
        error = model_dir - angles_to_direction(theta, phi)  # what the calibrated model still gets wrong
        self.last_error_deg = math.degrees(float(np.linalg.norm(error)))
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
            return "tracker samples arriving: tip feedback closes the loop on them"
        return None

    def tick(self, now: float, dt: float) -> str | None:
        """Once per tick: the loop opens when the tracker falls silent, and the corrections ramp out."""
        said = None
        if self.closed and self._last_sample is not None and now - self._last_sample > self.cfg.timeout_s:
            self.closed = False
            said = (
                f"tracker silent for {self.cfg.timeout_s:g} s: open loop, the correction of "
                f"{self.correction_deg:.2f} deg and the wire calibration ramped out over {self._ramp_s:g} s"
            )
        if not self.closed:
            size = float(np.linalg.norm(self.correction))
            if size > 0.0:
                self.correction *= max(0.0, size - self._max_rate * dt) / size
        step = dt / self._ramp_s
        self.weight = min(1.0, self.weight + step) if self.closed else max(0.0, self.weight - step)
        return said

    def corrected(self, theta: float, phi: float) -> tuple[float, float]:
        """The goal (theta, phi, rad) to solve the IK for, so that the measured tip reaches (theta, phi)."""
        if not self.correction.any():
            return theta, phi
        d = angles_to_direction(theta, phi) + self.correction
        t, p = direction_to_angles(d / np.linalg.norm(d))
        if t < 1e-9:
            p = phi  # straight: the bending plane is any; keep the goal's
        return float(t), float(p)

    def drives(self, q_model: tuple[float, float]) -> tuple[float, float]:
        """The drive positions (mm) for the model's wire positions `q_model`, through the calibration."""
        w = self.weight
        if w == 0.0:
            return q_model
        c = self.calibration.drives(q_model)
        return ((1 - w) * q_model[0] + w * c[0], (1 - w) * q_model[1] + w * c[1])
