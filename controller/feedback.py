"""The feedback messages of one tick: operating_state, measured_js, setpoint_js, measured_cp, setpoint_cp.

`Feedback` assembles them from what the tick measured and decided, stamps them with the
wall-clock time their values were sampled at, and hands them to `publish(name, message)`.
Joint and Cartesian feedback go out at `feedback_rate_hz`; `operating_state` on every change
(the core calls `state` for each transition, in order) and at `state_rate_hz`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Protocol

from wristctl.controller import protocol as P
from wristctl.controller.smoothing import Setpoint
from wristctl.hal import MotorState, wire_displacements
from wristctl.kinematics import WristModel, quaternion

Publish = Callable[[str, dict[str, Any]], None]

#: Poses kept by `Feedback.pose` (the measured and the goal q, with room for a move between them).
_POSES_KEPT = 4


class Tracker(Protocol):
    """A source of the true tip pose (a simulated or real tracker); None when it has no sample."""

    def measure(self, q: tuple[float, float], token: Any = None) -> Any: ...


class Feedback:
    """Assembles and publishes the feedback of each tick (see the module docstring).

    Parameters
    ----------
    model : WristModel
        For the Cartesian feedback of measured and commanded joint positions.
    limits : tuple of 2 float
        Joint limits (mm): the model is evaluated on positions clipped into them.
    publish : callable
        ``publish(name, message)``.
    wall, clock : callable
        The wall clock of stamps, and the loop's clock whose times the tick receives.
    feedback_rate_hz, state_rate_hz : float
        Rates of the joint/Cartesian feedback and of the periodic operating_state.
    tracker : Tracker, optional
        Measures the true tip; then measured_cp carries it (source "tracker") with the model's estimate.
    truth : callable, optional
        Where the wires really are (the tracker's input), e.g. the simulated drive's load positions.
    """

    def __init__(
        self,
        model: WristModel,
        limits: tuple[float, float],
        publish: Publish,
        wall: Callable[[], float],
        clock: Callable[[], float],
        feedback_rate_hz: float,
        state_rate_hz: float,
        tracker: Tracker | None = None,
        truth: Callable[[], tuple[float, float]] | None = None,
    ) -> None:
        self.model = model
        self.limits = limits
        self.publish = publish
        self.wall = wall
        self.clock = clock
        self.tracker = tracker
        self.truth = truth
        self._feedback_period = 1.0 / feedback_rate_hz
        self._state_period = 1.0 / state_rate_hz
        self._next_feedback = 0.0
        self._next_state = 0.0
        self._published: tuple[str, bool, bool, str | None] | None = None
        self._wall_offset: float | None = None  # wall clock minus the loop's clock, resynchronised each second
        self._next_sync = 0.0
        self._poses: dict[
            tuple[float, float, float, float], dict[str, Any]
        ] = {}  # q -> its Cartesian feedback (see pose)

    # ------------------------------------------------------------ operating_state
    def state(self, state: str, homed: bool, busy: bool, fault: str | None, now: float | None = None) -> None:
        """Publish operating_state now (a transition, or a change of homed/busy)."""
        self._published = (state, homed, busy, fault)
        if now is not None:
            self._next_state = now + self._state_period
        self.publish(
            P.OPERATING_STATE,
            {"stamp": self.wall(), "state": str(state), "is_homed": homed, "is_busy": busy, "fault": fault},
        )

    def state_if_due(self, now: float, state: str, homed: bool, busy: bool, fault: str | None) -> None:
        """Publish operating_state if it changed since it was last published, or periodically."""
        if (state, homed, busy, fault) != self._published or now >= self._next_state:
            self.state(state, homed, busy, fault, now)

    # ------------------------------------------------------------------ stamps
    def stamp(self, now: float) -> float:
        """Wall-clock time of the loop time `now`: feedback carries the time its values were sampled."""
        if self._wall_offset is None or now >= self._next_sync:
            self._wall_offset = self._clock_offset()
            self._next_sync = now + 1.0
        return now + self._wall_offset

    def _clock_offset(self, tries: int = 3) -> float:
        """Wall clock minus the loop's clock, read together: the wall clock between two readings of the
        loop's, the tightest of `tries` brackets (a preemption inside one would leak into the offset)."""
        best: tuple[float, float] | None = None
        for _ in range(tries):
            a = self.clock()
            w = self.wall()
            b = self.clock()
            if best is None or b - a < best[0]:
                best = (b - a, w - 0.5 * (a + b))
        assert best is not None
        return best[1]

    # ---------------------------------------------------------- joint, Cartesian
    def joints_and_pose(
        self,
        now: float,
        st: MotorState,
        setpoint: Setpoint | None,
        goal_q: tuple[float, float],
        saturated: bool,
        seq: int | None,
    ) -> None:
        """Publish measured_js, setpoint_js, measured_cp and setpoint_cp, if they are due at `now`."""
        if now < self._next_feedback:
            return
        self._next_feedback = max(self._next_feedback + self._feedback_period, now)
        stamp = self.stamp(now)
        q = st.position
        self.publish(
            P.MEASURED_JS,
            {
                "stamp": stamp,
                "seq": seq,
                "position": list(q),
                "velocity": list(st.velocity),
                "wires": list(wire_displacements(q)),
            },
        )
        if setpoint is not None:
            self.publish(
                P.SETPOINT_JS,
                {
                    "stamp": stamp,
                    "seq": seq,
                    "position": list(setpoint.position),
                    "velocity": list(setpoint.velocity),
                    "acceleration": list(setpoint.acceleration),
                },
            )
        m = self.pose(q)
        m.update(stamp=stamp, seq=seq, source="model")
        if self.tracker is not None and self.truth is not None:
            # the tracker answers with its newest sample, of a q a tick or so old: it carries back the
            # stamp and the model's estimate of the tick it was asked in, so the pair stays consistent
            true_tip = self.tracker.measure(self.truth(), token=(stamp, m))
            if true_tip is not None:
                sampled, est = getattr(true_tip, "token", None) or (stamp, m)
                m = {
                    "stamp": sampled,
                    "seq": seq,
                    "source": "tracker",
                    "position": true_tip.position.tolist(),
                    "orientation": quaternion(true_tip.theta, true_tip.phi).tolist(),
                    "direction": true_tip.rotation[:, 2].tolist(),
                    "theta": true_tip.theta,
                    "phi": true_tip.phi,
                    "model_position": est["position"],
                    "model_direction": est["direction"],
                    "model_theta": est["theta"],
                    "model_phi": est["phi"],
                }
        self.publish(P.MEASURED_CP, m)
        g = self.pose(goal_q)
        g.update(stamp=stamp, seq=seq, saturated=saturated)
        self.publish(P.SETPOINT_CP, g)

    def pose(self, q: tuple[float, float]) -> dict[str, Any]:
        """Cartesian feedback of q, clipped into the joint limits the model is defined on.

        The model is a function of q alone, so the poses of the last few q are kept and a q seen again
        (the wrist at rest, a goal held) is answered from them, the same numbers without the model's
        call; each answer is a new dict (its lists are shared and never changed)."""
        lim = self.limits
        qc = (max(-lim[0], min(lim[0], q[0])), max(-lim[1], min(lim[1], q[1])))
        # -0.0 == 0.0 as keys, but the model's atan2 tells them apart: the signs are part of the key
        key = (qc[0], qc[1], math.copysign(1.0, qc[0]), math.copysign(1.0, qc[1]))
        known = self._poses.get(key)
        if known is not None:
            return dict(known)
        pose = self.model.forward(qc)
        d = pose.rotation[:, 2]
        out: dict[str, Any] = {
            "position": pose.position.tolist(),
            "orientation": quaternion(pose.theta, pose.phi).tolist(),
            "direction": d.tolist(),
            "theta": pose.theta,
            "phi": pose.phi,
        }
        if len(self._poses) >= _POSES_KEPT:
            self._poses.clear()
        self._poses[key] = out
        return dict(out)
