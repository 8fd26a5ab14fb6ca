"""Teleoperation through a clutch: a master device's motion mapped onto the wrist's two degrees of freedom.

Pure logic on a stepped clock (no zenoh, no devices, no real time): `MasterMapping` takes the
master's orientation (a CRTK master) or angular rate (a SpaceMouse, a gamepad), the clutch,
operator presence, the controller's readiness and the wrist's measured tip direction, and
returns at each `step(t)` the servo_cp goal to stream, or nothing.

As dVRK's MTM -> PSM teleoperation does for position, the motion is *relative*: when the clutch
engages, the master's orientation ``q_m0`` and the wrist's tip direction ``d0`` are captured;
from then on the master's rotation since engage, ``q_rel = q_m q_m0^-1`` (in the base frame),
is filtered (tremor), split into swing and twist about ``d0`` (the twist is master roll, which
this wrist cannot perform, and is dropped), the swing angle is scaled by `scale`, and the goal is
the captured direction turned by the scaled swing. At engage ``q_rel`` is the identity and the
filter starts at rest, so the first goal is ``d0`` itself: no jump at engage or re-engage.

The master's motion is mapped in the endoscope camera's frame, where the operator sees it
(``[teleop.camera]``): every orientation (and a rate device's rate) is first turned from the
master's frame to the camera's by the registration, then to the wrist's base frame by the camera's
mount (`camera_rotation`), so that the tip moves in the image the way the hand moves there. Both
zero take the master as aligned with the wrist's base frame.

Outputs before any input: nothing to stream (state WAITING). Streaming rules:

- FOLLOWING (present, controller ready, clutch in): the mapped goal.
- CLUTCHED (the clutch released after following): the last goal again, so the wrist holds
  without tripping the controller's watchdog while the operator re-centres the hand.
- WAITING: nothing. Entered when the operator leaves, the master falls silent or the controller
  is not ready (not ENABLED, homed and idle); the controller's watchdog then brakes the wrist to
  rest within its motion limits and it holds. One event says why. Leaving WAITING needs a new
  clutch engagement (a rising edge while present and ready): a clutch already held when the
  operator returns moves nothing.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from wristctl.config.controller import CameraFrame, TeleopConfig
from wristctl.kinematics import angles_to_direction, direction_to_angles

#: A gap in the master's samples (s) beyond which the filter's grid restarts instead of interpolating.
MAX_GAP_S = 0.1
#: A master's stamp beyond this (s, on its own clock: over 300 years) is refused: the filter's grid steps
#: along that clock, and far enough out a step of a period no longer changes a double.
MAX_STAMP_S = 1e10
#: A master's stamp further than this (s) ahead of its clock (its newest stamp plus the time since it
#: arrived), or behind its newest stamp, while that clock is live is refused: one sample off the clock
#: must not stop the stream, nor make every sample after it look out of order.
MAX_CLOCK_STEP_S = 1.0

#: A 3- or 4-vector: a sequence of floats or a numpy array.
Vec = Sequence[float] | np.ndarray

#: A master's own axis in its frame (its tool's z): where it points.
_EZ = (0.0, 0.0, 1.0)

# ------------------------------------------------------------------------ quaternions (w, x, y, z)


# Plain floats rather than numpy: these run on 4-vectors a few times per tick, where numpy's call
# overhead is most of the cost.


def q_mul(a: Vec, b: Vec) -> np.ndarray:
    """Hamilton product a * b (apply b, then a)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def q_conj(q: Vec) -> np.ndarray:
    """The inverse of a unit quaternion."""
    return np.array([q[0], -q[1], -q[2], -q[3]])


def q_unit(q: Vec) -> np.ndarray:
    """`q` normalised; raises ValueError if it is not 4 finite numbers of positive norm."""
    try:
        w, x, y, z = (float(c) for c in q)
    except (TypeError, ValueError):
        raise ValueError(f"orientation must be 4 numbers [w, x, y, z], got {q!r}") from None
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n):
        raise ValueError(f"orientation must be finite, got {[w, x, y, z]!r}")
    if not n > 1e-9:
        raise ValueError(f"orientation must have a positive norm, got {[w, x, y, z]!r}")
    return np.array([w / n, x / n, y / n, z / n])


def q_from_rotvec(r: Vec) -> np.ndarray:
    """The unit quaternion of a rotation vector (axis * angle, rad)."""
    rx, ry, rz = r
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    if angle < 1e-12:
        n = math.sqrt(1.0 + 0.25 * angle * angle)
        return np.array([1.0 / n, 0.5 * rx / n, 0.5 * ry / n, 0.5 * rz / n])
    s = math.sin(0.5 * angle) / angle
    return np.array([math.cos(0.5 * angle), rx * s, ry * s, rz * s])


def q_to_rotvec(q: Vec) -> np.ndarray:
    """The rotation vector (rad) of a unit quaternion, angle in [0, pi]."""
    w, x, y, z = q
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return np.array([2.0 * x, 2.0 * y, 2.0 * z])
    k = 2.0 * math.atan2(s, w) / s
    return np.array([x * k, y * k, z * k])


def rotate(q: Vec, v: Vec) -> np.ndarray:
    """The vector v turned by the unit quaternion q."""
    w, ux, uy, uz = q
    vx, vy, vz = v
    tx, ty, tz = 2.0 * (uy * vz - uz * vy), 2.0 * (uz * vx - ux * vz), 2.0 * (ux * vy - uy * vx)
    return np.array(
        [vx + w * tx + (uy * tz - uz * ty), vy + w * ty + (uz * tx - ux * tz), vz + w * tz + (ux * ty - uy * tx)]
    )


def swing(q: Vec, axis: Vec) -> np.ndarray:
    """The swing part of q about a unit axis: q = swing * twist with twist about `axis`.

    The twist is the roll about `axis`; the swing turns `axis` exactly as q does, through the
    smallest rotation (its rotation vector is perpendicular to `axis`).
    """
    ax, ay, az = axis
    p = q[1] * ax + q[2] * ay + q[3] * az
    n = math.sqrt(q[0] * q[0] + p * p)
    if n < 1e-12:  # a half turn about an axis perpendicular to `axis`: q is all swing
        return np.asarray(q, dtype=float)
    return q_mul(q, (q[0] / n, -p * ax / n, -p * ay / n, -p * az / n))


# ------------------------------------------------------------------------ tremor filters


def _inverse_chebyshev_prototype(order: int, stopband_db: float) -> tuple[list[complex], list[complex]]:
    """Zeros and poles of the analog inverse-Chebyshev (type II) low-pass whose stopband starts at 1 rad/s."""
    eps = 1.0 / math.sqrt(10.0 ** (stopband_db / 10.0) - 1.0)
    mu = math.asinh(1.0 / eps) / order
    zeros, poles = [], []
    for k in range(1, order + 1):
        th = (2 * k - 1) * math.pi / (2 * order)
        p1 = complex(-math.sinh(mu) * math.sin(th), math.cosh(mu) * math.cos(th))
        poles.append(1.0 / p1)
        if abs(math.cos(th)) > 1e-12:
            zeros.append(complex(0.0, 1.0 / math.cos(th)))
    return zeros, poles


def design_sos(
    kind: str, order: int, stopband_hz: tuple[float, float], stopband_db: float, rate_hz: float
) -> np.ndarray:
    """Second-order sections (rows b0 b1 b2 a0 a1 a2, DC gain 1) of an inverse-Chebyshev filter.

    ``kind`` "bandstop": at least `stopband_db` of attenuation between the two edges (Hz) and a
    flat passband on both sides; "lowpass": from the first edge up. Analog design, then the
    bilinear transform with the edges pre-warped, at the sample rate `rate_hz`.
    """
    zeros, poles = _inverse_chebyshev_prototype(order, stopband_db)

    def warp(f: float) -> float:
        return 2.0 * rate_hz * math.tan(math.pi * f / rate_hz)

    if kind == "lowpass":
        ws = warp(stopband_hz[0])
        az = [z * ws for z in zeros]
        ap = [p * ws for p in poles]
        n_inf = len(ap) - len(az)
    elif kind == "bandstop":
        w1, w2 = warp(stopband_hz[0]), warp(stopband_hz[1])
        w0sq, bw = w1 * w2, w2 - w1
        az, ap = [], []
        for src, out in ((zeros, az), (poles, ap)):
            for x in src:
                b = bw / x
                d = complex(b * b - 4.0 * w0sq) ** 0.5
                out += [(b + d) / 2.0, (b - d) / 2.0]
        for _ in range(order - len(zeros)):  # the prototype's zeros at infinity land on the centre
            az += [complex(0.0, math.sqrt(w0sq)), complex(0.0, -math.sqrt(w0sq))]
        n_inf = 0
    else:
        raise ValueError(f"filter kind {kind!r} has no sections")
    k2 = 2.0 * rate_hz
    dz = [(k2 + z) / (k2 - z) for z in az] + [-1.0 + 0j] * n_inf
    dp = [(k2 + p) / (k2 - p) for p in ap]
    return _pair_sections(dz, dp)


def _pair_sections(zeros: list[complex], poles: list[complex]) -> np.ndarray:
    """Group conjugate pairs (and real ones) into biquads, each scaled to unit DC gain."""

    def pairs(roots: list[complex]) -> list[tuple[complex, complex]]:
        rest = sorted(roots, key=lambda r: (abs(r.imag) < 1e-9, -abs(r.imag), r.real))
        out: list[tuple[complex, complex]] = []
        used = [False] * len(rest)
        for i, r in enumerate(rest):
            if used[i]:
                continue
            used[i] = True
            best = min(
                (j for j in range(len(rest)) if not used[j]), key=lambda j: abs(rest[j] - r.conjugate()), default=None
            )
            if best is None:
                out.append((r, complex(0.0)))
            else:
                used[best] = True
                out.append((r, rest[best]))
        return out

    zp, pp = pairs(zeros), pairs(poles)
    while len(zp) < len(pp):
        zp.append((complex(0.0), complex(0.0)))
    rows = []
    # poles nearest the unit circle last (they ring most): pair each with the nearest zeros
    pp.sort(key=lambda p: max(abs(p[0]), abs(p[1])))
    for pz, pq in zip(zp, pp, strict=True):
        b = np.real(np.poly([pz[0], pz[1]]))
        a = np.real(np.poly([pq[0], pq[1]]))
        g = a.sum() / b.sum()
        rows.append(np.concatenate([b * g, a]))
    return np.array(rows)


class SosFilter:
    """A cascade of biquads (transposed direct form II) on 3-vectors; starts at rest at zero."""

    def __init__(self, sos: np.ndarray) -> None:
        self.sos = sos
        self._coef = [tuple(float(c) for c in row) for row in sos]
        self.reset()

    def reset(self) -> None:
        self._state = [[[0.0, 0.0] for _ in range(3)] for _ in self._coef]

    def __call__(self, x: Vec) -> np.ndarray:
        y = [float(x[0]), float(x[1]), float(x[2])]
        for (b0, b1, b2, _a0, a1, a2), st in zip(self._coef, self._state, strict=True):
            for i in range(3):
                s = st[i]
                xi = y[i]
                out = b0 * xi + s[0]
                s[0] = b1 * xi - a1 * out + s[1]
                s[1] = b2 * xi - a2 * out
                y[i] = out
        return np.array(y)


class OneEuroFilter:
    """The 1-euro filter (Casiez et al., 2012) on 3-vectors: a low-pass whose cutoff rises with speed.

    cutoff = min_cutoff_hz + beta * |dx/dt| (dx/dt in rad/s, itself low-passed at d_cutoff_hz).
    """

    def __init__(self, rate_hz: float, min_cutoff_hz: float, beta: float, d_cutoff_hz: float) -> None:
        self.dt = 1.0 / rate_hz
        self.min_cutoff = min_cutoff_hz
        self.beta = beta
        self.d_cutoff = d_cutoff_hz
        self.reset()

    def _alpha(self, cutoff: float) -> float:
        tau = 1.0 / (2.0 * math.pi * cutoff)
        return 1.0 / (1.0 + tau / self.dt)

    def reset(self) -> None:
        self.x = np.zeros(3)
        self.dx = np.zeros(3)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        dx = (x - self.x) / self.dt
        self.dx = self.dx + self._alpha(self.d_cutoff) * (dx - self.dx)
        cutoff = self.min_cutoff + self.beta * float(np.linalg.norm(self.dx))
        self.x = np.asarray(self.x + self._alpha(cutoff) * (x - self.x), dtype=float)
        return self.x


class NoFilter:
    def reset(self) -> None:
        pass

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return x


def make_filter(cfg: TeleopConfig) -> SosFilter | OneEuroFilter | NoFilter:
    """The tremor filter `cfg.filter` names, at the stream rate."""
    f = cfg.filter
    if f.kind in ("bandstop", "lowpass"):
        return SosFilter(design_sos(f.kind, f.order, f.stopband_hz, f.stopband_db, cfg.rate_hz))
    if f.kind == "one_euro":
        return OneEuroFilter(cfg.rate_hz, f.min_cutoff_hz, f.beta, f.d_cutoff_hz)
    return NoFilter()


def frequency_response(filt: SosFilter, f_hz: float, rate_hz: float) -> complex:
    """The filter's complex gain at `f_hz` (for the figures the documentation states)."""
    z = complex(math.cos(2 * math.pi * f_hz / rate_hz), math.sin(2 * math.pi * f_hz / rate_hz))
    h = complex(1.0)
    for b0, b1, b2, a0, a1, a2 in filt.sos:
        h *= (b0 + b1 / z + b2 / z**2) / (a0 + a1 / z + a2 / z**2)
    return h


# ------------------------------------------------------------------------ the mapping


def camera_rotation(camera: CameraFrame) -> np.ndarray:
    """The rotation from the master's frame to the wrist's base frame through the camera's, as a quaternion:
    the camera's mount (camera to base) after the registration (master to camera)."""
    registration = q_from_rotvec([math.radians(a) for a in camera.registration_deg])
    mount = q_from_rotvec([math.radians(a) for a in camera.mount_deg])
    return q_unit(q_mul(mount, registration))


def registration_from(orientation: Vec) -> tuple[float, float, float]:
    """The registration (master's frame to the camera's, a rotation vector in deg) of a master held as the camera
    looks: its axis (z) along the camera's view, its x to the image's right. Held so, the master's orientation is
    the camera's frame in the master's, and the registration is its inverse."""
    r = q_to_rotvec(q_conj(q_unit(orientation)))
    return (math.degrees(float(r[0])), math.degrees(float(r[1])), math.degrees(float(r[2])))


class TeleopState(enum.StrEnum):
    """What the teleoperation component is doing."""

    WAITING = "WAITING"  # streaming nothing: until the clutch engages while present and ready
    FOLLOWING = "FOLLOWING"  # the wrist follows the master
    CLUTCHED = "CLUTCHED"  # the clutch is out: the wrist holds the last goal


@dataclass(frozen=True)
class Step:
    """One step's output.

    Attributes
    ----------
    state : TeleopState
    goal : (theta, phi) in rad, or None
        The servo_cp goal to stream now; None: stream nothing.
    stamp : float or None
        When the master sample behind the goal was taken (the clock of the samples), or None
        when it holds a goal.
    events : tuple of str
        What changed at this step, in words (state changes, saturation), for the status key.
    """

    state: TeleopState
    goal: tuple[float, float] | None
    stamp: float | None
    events: tuple[str, ...]


class MasterMapping:
    """The clutch, scaling, presence and tremor filtering between a master and the wrist (see the module docstring).

    Parameters
    ----------
    cfg : TeleopConfig
        Scale, filter, stream rate, master timeout; rate devices' full-scale rate and deadband.
    scale : float, optional
        Overrides ``cfg.scale`` (the command line's --scale).
    rate_hold_s : float, optional
        A rate device's rate is held until its next sample, or for at most this long (s): for a device
        that reports all the while it is deflected (a SpaceMouse), whose silence means it is gone.
        None (default): until the next sample (a gamepad's events are its changes).
    clutch : bool, optional
        Whether the source has a clutch the operator works (default). False for a source whose "clutch"
        is engaged whenever the wrist accepts motion (the keyboard): its events then speak of following
        once the wrist is ready, never of a clutch the operator does not have.
    """

    def __init__(
        self, cfg: TeleopConfig, scale: float | None = None, rate_hold_s: float | None = None, clutch: bool = True
    ) -> None:
        self.cfg = cfg
        self.rate_hold_s = rate_hold_s
        self.has_clutch = clutch
        #: how the operator starts following, in the events' words
        self.to_follow = "engage the clutch" if clutch else "it follows once the wrist is ENABLED and homed"
        self.scale = cfg.scale if scale is None else float(scale)
        if not 0.0 < self.scale <= 1.0:
            raise ValueError(f"scale must be in (0, 1], got {self.scale!r}")
        self.filter = make_filter(cfg)
        #: the master's frame to the wrist's base frame, through the camera: the mount after the registration
        self.registration = camera_rotation(cfg.camera)
        self.state = TeleopState.WAITING
        self.present = False
        self._left = False  # the operator left since the last step (even if back already)
        self._present_reported = False
        self.ready = False
        self._ready_why = "no operating_state from the controller yet"
        self._clutch = False
        self._engage_pending = False
        self._master: np.ndarray | None = None  # latest master orientation (or the integrated rate)
        self._master_t: float | None = None
        self._rate = np.zeros(3)
        self._rate_mode = False
        self._last_step: float | None = None
        self._wrist: np.ndarray | None = None
        self._saturated = False
        self._saturated_reported = False
        self._m0 = np.array([1.0, 0.0, 0.0, 0.0])
        self._d0 = np.array([0.0, 0.0, 1.0])
        self._goal: tuple[float, float] | None = None
        self._filtered = np.zeros(3)  # the filtered rotation since engage (rad), at the newest grid point
        self._master_s: float | None = None  # the newest sample's time on the master's clock
        self._prev: tuple[float, np.ndarray] = (0.0, np.zeros(3))
        self._next_grid = 0.0
        self._events: list[str] = []

    # ------------------------------------------------------------ inputs
    def master(self, t: float, orientation: Vec, sampled: float | None = None) -> None:
        """A master orientation sample [w, x, y, z] that arrived at time `t` (raises ValueError if unusable).

        `sampled`: when the master took it, on the master's own clock (its stamp), if known. While
        following, the rotation since engage is interpolated onto a uniform grid of that clock at
        ``rate_hz`` and filtered there, so samples that arrive in bursts, late or not at all (a
        dropped one is interpolated over) are filtered as the motion they describe.
        """
        q = q_mul(self.registration, q_unit(orientation))  # in the wrist's base frame, through the camera's
        s = t if sampled is None else float(sampled)
        if not abs(s) <= MAX_STAMP_S:
            raise ValueError(f"stamp {sampled!r} s is not a time on a clock (finite, within +/-{MAX_STAMP_S:g} s)")
        live = (
            self._master_s is not None
            and self._master_t is not None
            and t - self._master_t <= self.cfg.master_timeout_s
        )
        if live:
            assert self._master_s is not None and self._master_t is not None
            ahead = s - (self._master_s + (t - self._master_t))
            if ahead > MAX_CLOCK_STEP_S:
                raise ValueError(f"stamp {sampled!r} s is {ahead:.3g} s ahead of the master's clock: refused")
            if self._master_s - s > MAX_CLOCK_STEP_S:
                raise ValueError(
                    f"stamp {sampled!r} s is {self._master_s - s:.3g} s behind the master's newest: refused"
                )
        if self._master_s is not None and s <= self._master_s and self.state is TeleopState.FOLLOWING:
            return  # out of order or repeated: the newer sample stands
        self._master = q
        self._master_t = t
        self._master_s = s
        if self.state is TeleopState.FOLLOWING:
            self._filter_until(s, self._swing_since_engage(q))

    def _swing_since_engage(self, q: np.ndarray) -> np.ndarray:
        """How the master's own axis (its tool's z) has turned since engage, as a rotation vector: what is
        filtered. Its roll about that axis is taken out first, whatever the angle between the master
        and the wrist: a roll changes where neither points, and the rotation vector of a rotation that
        rolls past 180 degrees flips, which a filter (or the grid's interpolation) would smooth into a
        swing of the tip."""
        return q_to_rotvec(swing(q_mul(q, q_conj(self._m0)), rotate(self._m0, _EZ)))

    def _filter_until(self, s: float, r: np.ndarray) -> None:
        """Filter the grid points up to master time `s`, interpolating from the previous sample to (s, r)."""
        h = 1.0 / self.cfg.rate_hz
        ps, pr = self._prev
        if s - ps > MAX_GAP_S:  # a long gap: restart the grid here rather than fill it
            self._next_grid = s
            ps, pr = s, r
        while self._next_grid <= s + 1e-12:
            a = 0.0 if s == ps else (self._next_grid - ps) / (s - ps)
            self._filtered = self.filter(pr + a * (r - pr))
            self._next_grid += h
        self._prev = (s, r)

    def rate(self, t: float, omega: Vec) -> None:
        """A rate device's angular velocity (rad/s, base frame), held until the next sample; integrated by `step`."""
        w = np.asarray(omega, dtype=float)
        if w.shape != (3,) or not np.all(np.isfinite(w)):
            raise ValueError(f"rate must be 3 finite numbers, got {list(omega)!r}")
        self._rate_mode = True
        self._rate = rotate(self.registration, w)  # the device's frame to the wrist's base, through the camera's
        if self._master is None:
            self._master = np.array([1.0, 0.0, 0.0, 0.0])
        self._master_t = t

    def clutch(self, t: float, engaged: bool) -> None:
        """The clutch: True engages it (the wrist follows); a rising edge starts following."""
        if engaged and not self._clutch:
            self._engage_pending = True
        if not engaged:
            self._engage_pending = False
        self._clutch = bool(engaged)

    def operator_present(self, t: float, present: bool) -> None:
        """Operator presence (a head sensor, a dead-man switch)."""
        self.present = bool(present)
        if not present:
            self._left = True  # kept until the next step: a presence lost and back between two steps still stops

    def controller_ready(self, t: float, ready: bool, why: str = "") -> None:
        """Whether the controller accepts servo commands (ENABLED, homed, idle); `why` when it does not."""
        self.ready = bool(ready)
        self._ready_why = why

    def wrist(self, t: float, direction: Vec) -> None:
        """The wrist's measured tip direction (captured when the clutch engages)."""
        try:
            x, y, z = (float(c) for c in direction)
        except (TypeError, ValueError):
            return
        n = math.sqrt(x * x + y * y + z * z)
        if math.isfinite(n) and n > 1e-9:
            self._wrist = np.array([x / n, y / n, z / n])

    def saturated(self, t: float, saturated: bool) -> None:
        """The controller's report that the goal is beyond reach (setpoint_cp.saturated)."""
        self._saturated = bool(saturated)

    # ------------------------------------------------------------ step
    def step(self, t: float) -> Step:
        """Advance to time `t` (the stream's tick): the goal to stream now, if any."""
        dt = 0.0 if self._last_step is None else max(0.0, t - self._last_step)
        self._last_step = t
        self._events = []
        if self._rate_mode and self._master is not None:
            held = t - (self._master_t if self._master_t is not None else t)
            if self.rate_hold_s is not None and held > self.rate_hold_s and any(self._rate):
                self._rate = np.zeros(3)
                self._events.append(
                    f"rate device silent for {held * 1e3:.0f} ms while deflected: its rate is taken as zero, "
                    "the wrist holds"
                )
            self._master = q_unit(q_mul(q_from_rotvec(self._rate * dt), self._master))
        self._supervise(t)
        goal: tuple[float, float] | None = None
        stamp: float | None = None
        if self.state is TeleopState.FOLLOWING:
            goal = self._map()
            stamp = self._master_t if not self._rate_mode else t
            self._goal = goal
            self._report_saturation()
        elif self.state is TeleopState.CLUTCHED:
            goal = self._goal
        return Step(self.state, goal, stamp, tuple(self._events))

    def _supervise(self, t: float) -> None:
        stale = not self._rate_mode and self._master_t is not None and t - self._master_t > self.cfg.master_timeout_s
        left, self._left = self._left, False
        if self.present != self._present_reported:
            self._present_reported = self.present
            if self.state is TeleopState.WAITING:
                self._events.append(
                    f"operator present: {self.to_follow}{' to follow' if self.has_clutch else ''}"
                    if self.present
                    else "operator left"
                )
        if self.state is not TeleopState.WAITING:
            why = None
            if not self.present or left:
                why = "operator left"
            elif not self.ready:
                why = f"controller not ready ({self._ready_why})"
            elif stale:
                why = f"master silent for {(t - (self._master_t or t)) * 1e3:.0f} ms"
            if why is not None:
                again = "engage the clutch again to follow" if self.has_clutch else self.to_follow
                self._to(TeleopState.WAITING, f"{why}: streaming stopped; the wrist brakes to rest and holds; {again}")
                self._engage_pending = False
                if left:  # gone and back between two steps: its return is said at the next one
                    self._present_reported = False
                return
            if self.state is TeleopState.FOLLOWING and not self._clutch:
                self._to(TeleopState.CLUTCHED, "clutch released: the wrist holds; re-centre the master freely")
                return
        if self._engage_pending:
            self._engage_pending = False
            missing = (
                "operator not present"
                if not self.present
                else f"controller not ready ({self._ready_why})"
                if not self.ready
                else "no master sample yet"
                if self._master is None or stale
                else "no measured tip direction yet"
                if self._wrist is None
                else None
            )
            if missing is not None:
                self._events.append(
                    f"clutch engaged but ignored: {missing}" if self.has_clutch else f"not following yet: {missing}"
                )
                return
            self._engage()

    def _engage(self) -> None:
        assert self._master is not None and self._wrist is not None
        self._m0 = self._master.copy()
        # from the clutch (or a release and press between two steps) the wrist is heading for the held
        # goal: that is where it is to go on from, not where it lags behind on its way there
        held = self._goal if self.state in (TeleopState.CLUTCHED, TeleopState.FOLLOWING) else None
        self._d0 = np.asarray(angles_to_direction(*held)) if held is not None else self._wrist.copy()
        self.filter.reset()
        self._filtered = np.zeros(3)
        s0 = self._master_s if self._master_s is not None else 0.0
        self._prev = (s0, np.zeros(3))
        self._next_grid = s0 + 1.0 / self.cfg.rate_hz
        self._saturated_reported = self._saturated
        th, ph = direction_to_angles(self._d0)
        self._to(
            TeleopState.FOLLOWING,
            (f"clutch engaged: following at scale {self.scale:g}" if self.has_clutch else "following")
            + f" from theta {math.degrees(th):.1f} deg, phi {math.degrees(ph):.1f} deg",
        )

    def _map(self) -> tuple[float, float]:
        assert self._master is not None
        if self._rate_mode:  # the integrated rate is a new sample at every step
            r = self.filter(self._swing_since_engage(self._master))
        else:
            r = self._filtered
        s = q_to_rotvec(swing(q_from_rotvec(r), self._d0)) * self.scale
        d = rotate(q_from_rotvec(s), self._d0)
        return direction_to_angles(d)

    def _report_saturation(self) -> None:
        if self._saturated != self._saturated_reported:
            self._saturated_reported = self._saturated
            self._events.append(
                "saturated at the workspace boundary: the wrist stops there along the same bending direction"
                if self._saturated
                else "back within the workspace"
            )

    def _to(self, state: TeleopState, why: str) -> None:
        self.state = state
        self._events.append(why)

    # ------------------------------------------------------------ for reports
    @property
    def wrist_direction(self) -> np.ndarray | None:
        """The wrist's newest measured tip direction (unit), or None before any."""
        return None if self._wrist is None else self._wrist.copy()

    @property
    def not_ready_why(self) -> str:
        """Why the controller does not accept motion now ("" when it does)."""
        return "" if self.ready else self._ready_why

    @property
    def is_saturated(self) -> bool:
        return self._saturated

    @property
    def engaged_at(self) -> tuple[list[float], list[float]]:
        """What the last engagement captured: the master's orientation [w, x, y, z] and the wrist's direction."""
        return [float(x) for x in self._m0], [float(x) for x in self._d0]

    @property
    def rate_mode(self) -> bool:
        """The source is a rate device (its rate is integrated) rather than an orientation."""
        return self._rate_mode

    def expected(self, master: Vec, m0: Vec, d0: Vec) -> tuple[float, float]:
        """The unfiltered goal for a master orientation, given the captured pair (for tests and reports)."""
        d0a = np.asarray(d0, dtype=float) / np.linalg.norm(d0)
        m0u = q_unit(m0)
        r = swing(q_mul(q_unit(master), q_conj(m0u)), rotate(m0u, _EZ))
        s = q_to_rotvec(swing(r, d0a)) * self.scale
        return direction_to_angles(rotate(q_from_rotvec(s), d0a))
