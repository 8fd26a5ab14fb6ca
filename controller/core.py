"""One tick of the control loop as plain logic: state machine, commands, IK, smoothing, watchdog, feedback.

`ControllerCore.tick(now, dt, commands)` does everything a tick does, with time given by the
caller and messages handed to a `publish(name, message)` callable: no threads, no zenoh, no
sleeping. The service (`controller.service`) calls it on a real-time clock; the logic tests
call it on a stepped one.

Outputs before the first command: operating_state DISABLED, and feedback of the measured
position held as the setpoint.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

from wristctl.config import Config
from wristctl.controller import protocol as P
from wristctl.controller.smoothing import JointSmoother, Setpoint
from wristctl.hal import Lifecycle, MotorBackend, MotorCommand, MotorState, wire_displacements
from wristctl.kinematics import KinematicsError, WristModel, quaternion

log = logging.getLogger(__name__)

Publish = Callable[[str, dict], None]

#: Span of a stream over which its velocity is estimated (s).
VELOCITY_WINDOW_S = 0.01


@dataclass(frozen=True)
class Incoming:
    """A command taken from the wire: its key name, the parsed command (or the parse error), when it arrived."""

    name: str
    command: P.Command | P.ProtocolError
    received: float  # monotonic time (s)


@dataclass
class Goal:
    """What the setpoint is heading for: joint target, and the Cartesian goal after saturation."""

    q: tuple[float, float]
    saturated: bool = False
    theta: float | None = None
    phi: float | None = None


@dataclass
class TickTimes:
    """Durations measured inside ticks (s), drained by the service for `stats`."""

    ik: list[float] = field(default_factory=list)
    latency: list[float] = field(default_factory=list)


class ControllerCore:
    """The controller's logic (see the module docstring).

    Parameters
    ----------
    cfg : Config
        The whole configuration.
    backend : MotorBackend
        The motors.
    model : WristModel
        The kinematic model for IK and for measured_cp.
    publish : callable
        ``publish(name, message)`` hands a feedback message (a dict) to the transport.
    wall : callable
        Wall-clock time for stamps (default time.time).
    clock : callable
        The loop's clock (default time.monotonic), to map loop times onto the wall clock.
    prefix : str
        The device prefix of every key (default: controller.toml's); errors name keys under it.
    """

    def __init__(self, cfg: Config, backend: MotorBackend, model: WristModel, publish: Publish,
                 wall: Callable[[], float] = time.time, tracker=None,
                 clock: Callable[[], float] = time.monotonic, prefix: str | None = None) -> None:
        self.cfg = cfg
        self.prefix = prefix or cfg.controller.zenoh.prefix  # the device prefix errors name keys under
        self.c = cfg.controller
        self.backend = backend
        self.model = model
        self.publish = publish
        self.wall = wall
        self.clock = clock  # the loop's clock, whose times `tick` receives
        self.limits = (float(cfg.wrist.limits.dl_max[0]), float(cfg.wrist.limits.dl_max[1]))
        self.smoother = JointSmoother(self.c.motion, self.limits)
        self.state = "DISABLED"
        self.fault: str | None = None
        self.homed = False
        self.homing = False
        self.homing_since = 0.0
        self.moving = False          # a move_* is running
        self.streaming = False       # following a servo_* stream (the watchdog is armed)
        self.last_servo = 0.0        # arrival of the newest servo command (monotonic s)
        self.stream_history: deque[tuple[float, tuple[float, float]]] = deque()  # (time, q) of the stream
        self.seq: int | None = None
        self.goal = Goal((0.0, 0.0))
        self.measured: MotorState | None = None
        self.setpoint: Setpoint | None = None
        self.times = TickTimes()
        self.tracker = tracker  # a controller.plant.TwinTracker, or None: measured_cp is the model's
        self._spans: dict[str, int] = {}      # key of an ongoing altered-command span -> commands in it
        self._said_roll = False
        self._next_feedback = 0.0
        self._next_state = 0.0
        self._published_state: tuple | None = None
        self._wall_offset: float | None = None   # wall clock minus the loop's clock, resynchronised each second
        self._next_sync = 0.0
        self._feedback_period = 1.0 / self.c.feedback_rate_hz
        self._state_period = 1.0 / self.c.state_rate_hz

    # ------------------------------------------------------------ helpers
    def error(self, name: str, message: str) -> None:
        """Publish on `error` about a message of key `name` (logged at debug only: a flood of bad
        commands must not turn into blocking writes to stderr on the loop's thread)."""
        log.debug("%s: %s", name, message)
        self.publish(P.ERROR, {"stamp": self.wall(), "key": P.key(self.prefix, name), "message": message})

    def _span(self, span: str, name: str, active: bool, start_message: str | None) -> None:
        """Report an altered stream once when it starts, and once with a count when it ends."""
        if active:
            if span not in self._spans:
                self._spans[span] = 0
                if start_message:
                    self.error(name, start_message)
            self._spans[span] += 1
        elif span in self._spans:
            n = self._spans.pop(span)
            self.error(name, f"{span} ended after {n} command(s)")

    def _set_state(self, state: str, fault: str | None = None) -> None:
        self.state = state
        self.fault = fault

    def _enter_fault(self, why: str) -> None:
        log.warning("FAULT: %s", why)
        self.backend.disable()
        self._set_state("FAULT", why)
        self.homing = False
        self.moving = False
        self.streaming = False

    def _hold_measured(self) -> None:
        if self.measured is not None:
            self.smoother.hold(self.measured.position)
            self.goal = Goal(self.measured.position)

    @property
    def busy(self) -> bool:
        return self.homing or self.moving

    def internal_error(self, why: str) -> None:
        """Something inside the controller failed: FAULT, motors stopped."""
        self._enter_fault(why)

    # ----------------------------------------------------------- shutdown
    def begin_shutdown(self, now: float) -> None:
        """Start bringing the wrist to rest: no more commands, the setpoint brakes."""
        self.streaming = self.moving = False
        if self.state in ("ENABLED", "PAUSED"):
            self.smoother.brake(now)

    def at_rest(self) -> bool:
        """The setpoint and the motors have stopped."""
        st = self.measured
        still = st is None or all(abs(v) < 1e-6 for v in st.velocity)
        return still and not self.smoother.busy(time.monotonic() if st is None else st.t)

    def finish_shutdown(self, now: float) -> None:
        """Disable the motors and publish the final state."""
        self.backend.disable()
        self.homing = False
        self._set_state("DISABLED")
        self.publish(P.OPERATING_STATE, self.operating_state())

    # --------------------------------------------------------------- tick
    def tick(self, now: float, dt: float, commands: list[Incoming]) -> None:
        """Run one control period ending at monotonic time `now`, `dt` (s) after the previous one."""
        st = self.backend.read(now, dt)
        self.measured = st
        self._follow_backend(now, st)
        if self.moving and not self.smoother.busy(now):
            self.moving = False  # checked before new commands: every accepted move is busy for a tick at least
        for inc in commands:
            self._handle(now, inc)
        if self.state in ("ENABLED", "PAUSED"):
            if self.streaming and now - self.last_servo > self.c.command_timeout_s:
                self._watchdog(now)
            sp = self.smoother.sample(now)
            for i in range(2):
                if not abs(sp.position[i]) <= self.limits[i] + 1e-9:
                    self._enter_fault(f"internal error: setpoint {sp.position[i]!r} mm on axis {i + 1} beyond the joint limit")
                    break
            else:
                if not self.homing:
                    status = self.backend.write(now, dt, MotorCommand(sp.position, sp.velocity))
                    self._span("drive refusing setpoints", "setpoint_js", not status.accepted, status.message)
                else:
                    self.backend.write(now, dt, MotorCommand(st.position))
            self.setpoint = sp
        else:
            self._hold_measured()
            self.setpoint = self.smoother.sample(now)
        self._feedback(now, st)

    def _follow_backend(self, now: float, st: MotorState) -> None:
        if st.lifecycle is Lifecycle.FAULT and self.state != "FAULT":
            self._enter_fault(st.fault_text or "motor fault")
        elif self.state in ("ENABLED", "PAUSED") and st.lifecycle is Lifecycle.DISABLED:
            self._set_state("DISABLED")
        if self.homing:
            if st.homed and not st.homing:
                self.homing = False
                self.homed = True
                self.smoother.hold(st.position)
                self.goal = Goal(st.position)
            elif now - self.homing_since > self.c.homing_timeout_s:
                self._enter_fault(f"homing did not finish within {self.c.homing_timeout_s} s")
        self.homed = self.homed and st.homed

    # ----------------------------------------------------------- commands
    def _handle(self, now: float, inc: Incoming) -> None:
        cmd = inc.command
        if isinstance(cmd, P.ProtocolError):
            self.error(inc.name, str(cmd))
            return
        if isinstance(cmd, P.StateCommand):
            self._state_command(now, inc.name, cmd.command)
            return
        if isinstance(cmd, P.InjectFault):
            self._inject(inc.name, cmd)
            return
        if self.state != "ENABLED" or not self.homed or self.homing:
            why = ("homing is running" if self.homing else
                   f"state is {self.state}" + ("" if self.homed or self.state != "ENABLED" else " but not homed"))
            self.error(inc.name, f"{inc.name} rejected: {why} (motion needs ENABLED and homed)")
            return
        try:
            goal = self._goal(inc.name, cmd)
        except KinematicsError as e:
            self._enter_fault(f"inverse kinematics failed for {inc.name}: {e}")
            return
        if inc.name in (P.SERVO_CP, P.SERVO_JP):
            velocity = self._stream_velocity(goal, cmd.stamp if cmd.stamp is not None else inc.received, inc.received)
            result = self.smoother.plan(now, goal.q, velocity)
            self._span("servo target refused by the limit guard", inc.name, not result.accepted,
                       f"{inc.name}: {result.reason}: following the previous plan" if not result.accepted else None)
            self.streaming = True
            self.moving = False
            self.last_servo = inc.received
        else:
            result = self.smoother.plan(now, goal.q)
            if not result.accepted:
                self.error(inc.name, f"{inc.name} rejected: {result.reason}")
                return
            self.moving = True
            self.streaming = False
            self.stream_history.clear()
        self.goal = goal
        if cmd.seq is not None:
            self.seq = cmd.seq
        if cmd.stamp is not None:
            self.times.latency.append(self.wall() - cmd.stamp)
        else:
            self.times.latency.append(time.monotonic() - inc.received)

    def _inject(self, name: str, f: P.InjectFault) -> None:
        method = getattr(self.backend, f"inject_{f.fault}", None)
        if method is None:
            self.error(name, f"{type(self.backend).__name__} cannot inject {f.fault}: ignored")
            return
        if f.fault == "comm_loss":
            method(f.on)
        elif f.fault == "encoder_noise":
            method(f.axis, f.counts if f.on else 0.0)
        else:
            method(f.axis, f.on)
        log.warning("fault injection: %s on axis %d %s", f.fault, f.axis + 1, "on" if f.on else "off")

    def _goal(self, name: str, cmd: P.CartesianGoal | P.JointGoal) -> Goal:
        if isinstance(cmd, P.CartesianGoal):
            if cmd.note and not self._said_roll:
                self._said_roll = True
                self.error(name, cmd.note)
            t0 = time.perf_counter()
            res = self.model.inverse_angles(cmd.theta, cmd.phi)
            self.times.ik.append(time.perf_counter() - t0)
            q = (float(res.q[0]), float(res.q[1]))
            self._span(f"{name} saturation", name, res.saturated,
                       f"{name}: theta {math.degrees(cmd.theta):.2f} deg is beyond reach along phi "
                       f"{math.degrees(cmd.phi):.2f} deg: saturated at theta_max {math.degrees(res.theta_goal):.2f} deg "
                       "(setpoint_cp.saturated is true while this lasts)")
            return Goal(q, res.saturated, res.theta_goal, cmd.phi)
        q = list(cmd.position)
        clamped = []
        for i in range(2):
            if abs(q[i]) > self.limits[i]:
                clamped.append(f"position[{i}] = {q[i]!r} mm clamped to {math.copysign(self.limits[i], q[i])!r} mm")
                q[i] = math.copysign(self.limits[i], q[i])
        self._span(f"{name} clamping", name, bool(clamped),
                   f"{name}: " + "; ".join(clamped) + " (beyond the joint limits)" if clamped else None)
        return Goal((q[0], q[1]), bool(clamped))

    def _stream_velocity(self, goal: Goal, t: float, received: float) -> tuple[float, float]:
        """Velocity of the commanded stream (mm/s), the smoother's feed-forward: the slope over the
        stream's last VELOCITY_WINDOW_S, robust to jitter in how samples are timed."""
        hist = self.stream_history
        if not self.streaming or goal.saturated:
            hist.clear()
        hist.append((t, goal.q))
        while len(hist) > 2 and t - hist[0][0] > VELOCITY_WINDOW_S:
            hist.popleft()
        if len(hist) < 2:
            return (0.0, 0.0)
        t0, q0 = hist[0]
        dt = t - t0
        if not 1e-4 < dt <= self.c.command_timeout_s:
            hist.clear()
            hist.append((t, goal.q))
            return (0.0, 0.0)
        vmax = self.c.motion.max_velocity
        v = [(goal.q[i] - q0[i]) / dt for i in range(2)]
        return (max(-vmax[0], min(vmax[0], v[0])), max(-vmax[1], min(vmax[1], v[1])))

    def _state_command(self, now: float, name: str, c: str) -> None:
        s = self.state
        if c == "disable":
            self.backend.disable()
            self.homing = self.moving = self.streaming = False
            self._set_state("DISABLED")
            self._hold_measured()
            return
        if c == "reset":
            if s != "FAULT":
                self.error(name, f"reset ignored: state is {s}, not FAULT")
                return
            status = self.backend.reset()
            if not status.ok:
                self.error(name, f"reset refused: {status.message}; staying in FAULT")
                return
            self._set_state("DISABLED")
            return
        if s == "FAULT":
            self.error(name, f"{c} rejected in FAULT ({self.fault}): reset first")
            return
        if c == "enable":
            if s != "DISABLED":
                self.error(name, f"enable ignored: already {s}")
                return
            status = self.backend.enable()
            if not status.ok:
                self.error(name, f"enable failed: {status.message}")
                return
            self._hold_measured()
            self._set_state("ENABLED")
        elif c == "home":
            if s != "ENABLED" or self.busy:
                self.error(name, f"home rejected: state is {s}" + (" and busy" if self.busy else "") + " (needs ENABLED, idle)")
                return
            status = self.backend.home()
            if not status.ok:
                self.error(name, f"home failed: {status.message}")
                return
            self.homing, self.homed, self.streaming = True, False, False
            self.homing_since = now
        elif c == "pause":
            if s != "ENABLED":
                self.error(name, f"pause rejected: state is {s} (needs ENABLED)")
                return
            self.smoother.brake(now)
            self.moving = self.streaming = False
            self._set_state("PAUSED")
        elif c == "resume":
            if s != "PAUSED":
                self.error(name, f"resume rejected: state is {s} (needs PAUSED)")
                return
            self._set_state("ENABLED")

    def _watchdog(self, now: float) -> None:
        gap = now - self.last_servo
        self.streaming = False
        self.stream_history.clear()
        result = self.smoother.brake(now)
        self.error(P.SERVO_CP, f"watchdog: no servo command for {gap * 1e3:.0f} ms (command_timeout_s "
                   f"{self.c.command_timeout_s * 1e3:.0f} ms): stopping within the motion limits and holding"
                   + ("" if result.accepted else f" (stop plan refused: {result.reason}; finishing the previous plan)"))

    # ------------------------------------------------------------ feedback
    def operating_state(self) -> dict:
        return {"stamp": self.wall(), "state": self.state, "is_homed": self.homed,
                "is_busy": self.busy, "fault": self.fault}

    def stamp(self, now: float) -> float:
        """Wall-clock time of the loop time `now`: feedback carries the time its values were sampled."""
        if self._wall_offset is None or now >= self._next_sync:
            # both clocks read together: any delay since the tick began must not leak into the offset
            self._wall_offset = self.wall() - self.clock()
            self._next_sync = now + 1.0
        return now + self._wall_offset

    def _feedback(self, now: float, st: MotorState) -> None:
        key = (self.state, self.homed, self.busy, self.fault)
        if key != self._published_state or now >= self._next_state:
            self._published_state = key
            self._next_state = now + self._state_period
            self.publish(P.OPERATING_STATE, self.operating_state())
        if now < self._next_feedback:
            return
        self._next_feedback = max(self._next_feedback + self._feedback_period, now)
        stamp = self.stamp(now)
        q = st.position
        sp = self.setpoint
        self.publish(P.MEASURED_JS, {"stamp": stamp, "seq": self.seq, "position": list(q),
                                     "velocity": list(st.velocity), "wires": list(wire_displacements(q))})
        if sp is not None:
            self.publish(P.SETPOINT_JS, {"stamp": stamp, "seq": self.seq, "position": list(sp.position),
                                         "velocity": list(sp.velocity), "acceleration": list(sp.acceleration)})
        m = self._pose(q)
        m.update(stamp=stamp, seq=self.seq, source="model")
        if self.tracker is not None:
            truth = self.tracker.measure(self.backend.load_positions())  # type: ignore[attr-defined]
            if truth is not None:
                m = {"stamp": stamp, "seq": self.seq, "source": "tracker",
                     "position": truth.position.tolist(), "orientation": quaternion(truth.theta, truth.phi).tolist(),
                     "direction": truth.rotation[:, 2].tolist(), "theta": truth.theta, "phi": truth.phi,
                     "model_position": m["position"], "model_direction": m["direction"],
                     "model_theta": m["theta"], "model_phi": m["phi"]}
        self.publish(P.MEASURED_CP, m)
        g = self._pose(self.goal.q)
        g.update(stamp=stamp, seq=self.seq, saturated=self.goal.saturated)
        self.publish(P.SETPOINT_CP, g)

    def _pose(self, q: tuple[float, float]) -> dict:
        """Cartesian feedback of q, clipped into the joint limits the model is defined on."""
        qc = (max(-self.limits[0], min(self.limits[0], q[0])), max(-self.limits[1], min(self.limits[1], q[1])))
        pose = self.model.forward(qc)
        d = pose.rotation[:, 2]
        return {"position": pose.position.tolist(), "orientation": quaternion(pose.theta, pose.phi).tolist(),
                "direction": d.tolist(), "theta": pose.theta, "phi": pose.phi}
