"""The one trajectory checker of the suite: what every test that checks the motion limits holds a run to.

A trajectory is a list of `Sample`s (a setpoint, the operating state it was published with, and the
measured velocity of the motors at that moment). `violations` lists every rule a trajectory breaks;
`assert_within` fails a test with the first of them. The rules, per motor:

- position: |p| <= dl_max;
- velocity, acceleration: |v| <= v_max, |a| <= a_max;
- between two samples dt apart (0 < dt <= max_gap) while powered:
  - jerk: |delta a| <= j_max * dt;
  - dv: |delta v| <= a_max * dt (the velocity changes no faster than the acceleration limit allows,
    whatever the acceleration field says);
  - dp: delta p within j_max * dt^3 / 12 of the trapezoid (v0 + v1) / 2 * dt (the position moves as the
    velocity says; a jerk-limited profile is never farther from the trapezoid than that);
- rest: a controlled disable removes power only at rest: on the first DISABLED sample after a powered
  one, the previous setpoint's velocity and the measured velocity (of both samples) are within
  a_max * dt, what the acceleration limit takes away in one sample period.

A pair across more than `max_gap` (a controller restart, a lost stretch of feedback) has no continuity to
check. A FAULT cuts power by design, so the pair into a FAULT sample and the samples while unpowered
are held to the absolute bounds only; so are the samples of a homing, which the drive runs on its own
(the setpoint follows what the drive measures; see `Sample.homing`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from wristctl.config import load_config

POWERED = ("ENABLED", "PAUSED")
#: relative slack of the bounds (floating-point rounding of exact profiles), and absolute slack (mm, mm/s, ...)
REL = 1e-6
ABS = 1e-9


@dataclass(frozen=True)
class Limits:
    """The joint limits (mm) and the motion limits (mm/s, mm/s^2, mm/s^3) of each motor."""

    position: tuple[float, ...]
    velocity: tuple[float, ...]
    acceleration: tuple[float, ...]
    jerk: tuple[float, ...]

    @classmethod
    def of(cls, cfg=None) -> Limits:
        cfg = cfg or load_config()
        m = cfg.controller.motion
        return cls(tuple(cfg.wrist.limits.dl_max), tuple(m.max_velocity), tuple(m.max_acceleration), tuple(m.max_jerk))


@dataclass(frozen=True)
class Sample:
    """One setpoint at loop time `t`; `state` and `measured_velocity` when the run knows them."""

    t: float
    position: Sequence[float]
    velocity: Sequence[float]
    acceleration: Sequence[float]
    state: str | None = None
    measured_velocity: Sequence[float] | None = None
    homing: bool = False  # the drive's own homing (or its halt) moves the motors; the setpoint follows it


@dataclass(frozen=True)
class Violation:
    rule: str  # position, velocity, acceleration, jerk, dv, dp, rest
    index: int  # of the sample that breaks it (the later one of a pair)
    axis: int
    message: str

    def __str__(self) -> str:
        return f"{self.rule} (sample {self.index}, motor {self.axis + 1}): {self.message}"


def _planned(s: Sample) -> bool:
    """Powered (or of a run that does not say) and following the controller's own plan."""
    return (s.state is None or s.state in POWERED) and not s.homing


def violations(
    samples: Sequence[Sample],
    limits: Limits | None = None,
    *,
    max_gap: float = 0.1,
    rest_at_disable: bool = True,
    rel: float = REL,
) -> list[Violation]:
    """Every rule of the module docstring that `samples` break, in order. `rel` is the relative slack of the
    rules between samples (their dt: stamps mapped to the wall clock carry a rounding of their own); the
    absolute bounds always have only floating-point slack."""
    lim = limits or Limits.of()
    out: list[Violation] = []
    n = len(lim.position)
    for k, s in enumerate(samples):
        for i in range(n):
            for rule, x, bound in (
                ("position", s.position[i], lim.position[i]),
                ("velocity", s.velocity[i], lim.velocity[i]),
                ("acceleration", s.acceleration[i], lim.acceleration[i]),
            ):
                if not math.isfinite(x) or abs(x) > bound * (1 + REL) + ABS:
                    out.append(Violation(rule, k, i, f"|{x!r}| > {bound!r} at t={s.t:.6f}"))
    for k in range(1, len(samples)):
        a, b = samples[k - 1], samples[k]
        dt = b.t - a.t
        if not 1e-9 < dt <= max_gap:
            continue
        if rest_at_disable and b.state == "DISABLED" and a.state in POWERED:
            tol = max(lim.acceleration) * dt * (1 + rel) + ABS
            moving = [("setpoint", a.velocity)]
            moving += [("measured", s.measured_velocity) for s in (a, b) if s.measured_velocity is not None]
            for what, v in moving:
                for i in range(n):
                    if abs(v[i]) > tol:
                        out.append(
                            Violation(
                                "rest",
                                k,
                                i,
                                f"power removed (DISABLED at t={b.t:.6f}) with the {what} velocity {v[i]!r} mm/s, "
                                f"more than the {tol:.3g} mm/s the acceleration limit stops in {dt * 1e3:.3g} ms",
                            )
                        )
        if not (_planned(a) and _planned(b)):
            continue
        for i in range(n):
            da = b.acceleration[i] - a.acceleration[i]
            if abs(da) > lim.jerk[i] * dt * (1 + rel) + ABS:
                out.append(Violation("jerk", k, i, f"|delta a| {abs(da)!r} > j_max*dt over {dt * 1e3:.4g} ms"))
            dv = b.velocity[i] - a.velocity[i]
            if abs(dv) > lim.acceleration[i] * dt * (1 + rel) + ABS:
                out.append(
                    Violation("dv", k, i, f"|delta v| {abs(dv)!r} > a_max*dt over {dt * 1e3:.4g} ms at t={b.t:.6f}")
                )
            dp = b.position[i] - a.position[i]
            trapezoid = 0.5 * (a.velocity[i] + b.velocity[i]) * dt
            slack = lim.jerk[i] * dt**3 / 12 * (1 + rel) + 1e-9 + rel * abs(dp)
            if abs(dp - trapezoid) > slack:
                out.append(
                    Violation(
                        "dp",
                        k,
                        i,
                        f"delta p {dp!r} mm against {trapezoid!r} mm from the velocity over {dt * 1e3:.4g} ms "
                        f"at t={b.t:.6f}",
                    )
                )
    return out


def assert_within(samples: Sequence[Sample], limits: Limits | None = None, **kw) -> None:
    """Fail with the trajectory's first violations (see `violations`)."""
    v = violations(samples, limits, **kw)
    assert samples, "no samples to check"
    assert not v, f"trajectory breaks the motion limits ({len(v)} violations):\n  " + "\n  ".join(map(str, v[:8]))


# ------------------------------------------------------------------------------ building trajectories
def of_setpoints(samples: Iterable[tuple[float, object]], state: str | None = None) -> list[Sample]:
    """(t, Setpoint) pairs, as JointSmoother.sample or the harness's `samples` give them."""
    return [Sample(t, sp.position, sp.velocity, sp.acceleration, state) for t, sp in samples]  # type: ignore[attr-defined]


_RANK = {"operating_state": 0, "measured_js": 1, "setpoint_js": 2}


#: How much later than its tick's feedback an operating_state may be stamped: the feedback carries the
#: tick's time (the loop's clock mapped to the wall clock), a state change the wall clock's when the tick
#: publishes it, a tick's compute later; one 1 kHz period covers it.
STATE_STAMP_LAG_S = 0.001


def of_messages(messages: Iterable[tuple[str, dict]]) -> list[Sample]:
    """Published feedback, (name, message): one sample per setpoint_js, with the latest operating_state and
    measured_js velocity before it. Ordered by the controller's stamps, not by arrival (another key may
    arrive later than it was sampled); at one stamp, the state and the measured come first, as the loop
    publishes them in a tick. A state is placed `STATE_STAMP_LAG_S` earlier than its stamp, so that a change
    made in a tick (a FAULT, which holds the setpoint where the motors are) heads that tick's setpoint
    rather than following it (feedback goes out at most every few ms, never twice within the lag)."""
    known = sorted(
        (
            (m["stamp"] - (STATE_STAMP_LAG_S if name == "operating_state" else 0.0), _RANK[name], k, name, m)
            for k, (name, m) in enumerate(messages)
            if name in _RANK
        ),
        key=lambda r: r[:3],
    )
    out: list[Sample] = []
    state: str | None = None
    homing = False
    measured: Sequence[float] | None = None
    for _, _, _, name, m in known:
        if name == "operating_state":
            state = m["state"]
            homing = state in POWERED and m["is_busy"] and not m["is_homed"]
        elif name == "measured_js":
            measured = m["velocity"]
        else:
            out.append(Sample(m["stamp"], m["position"], m["velocity"], m["acceleration"], state, measured, homing))
    return out


def measured_positions_within(messages: Iterable[tuple[str, dict]], limits: Limits | None = None) -> None:
    """Every measured_js position within the joint limits."""
    lim = limits or Limits.of()
    for name, m in messages:
        if name == "measured_js":
            for i, x in enumerate(m["position"]):
                assert abs(x) <= lim.position[i] + ABS, f"measured position {m['position']} beyond the joint limits"


class Track:
    """Records a `Sample` after every tick of a stepped-clock harness (tests/unit/controller/conftest.Harness):
    its setpoint, state and measured velocity. `Track(h)` wraps `h.step`; `track.samples[k0:]` is the run."""

    def __init__(self, h) -> None:
        self.h = h
        self.samples: list[Sample] = []
        step = h.step

        def tracked(n: int = 1, dt: float | None = None) -> None:
            for _ in range(n):
                step(1, dt)
                core = h.core
                sp = core.setpoint
                mv = core.measured.velocity if core.measured is not None else None
                self.samples.append(
                    Sample(
                        h.now,
                        sp.position,
                        sp.velocity,
                        sp.acceleration,
                        str(core.state),
                        mv,
                        core.homing or core.halting,
                    )
                )

        h.step = tracked

    def since(self, k0: int) -> list[Sample]:
        return self.samples[k0:]

    def __len__(self) -> int:
        return len(self.samples)
