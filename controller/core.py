"""One tick of the control loop as plain logic: state machine, commands, IK, smoothing, watchdog, feedback.

`ControllerCore.tick(now, dt, commands)` does everything a tick does, with time given by the
caller and messages handed to a `publish(name, message)` callable: no threads, no zenoh, no
sleeping. The service (`controller.service`) calls it on a real-time clock; the logic tests
call it on a stepped one. States change only through `controller.states.TRANSITIONS`, and each
change is published at once; the feedback messages are assembled by `controller.feedback`.

What a message can do is bounded to that message: a command that cannot be applied is
rejected on `error` (naming its key) and nothing else changes; only the drive, the setpoint
guard or the loop itself can bring the controller to FAULT.

Outputs before the first command: operating_state DISABLED, and feedback of the measured
position held as the setpoint.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from wristctl.config import Config
from wristctl.controller import protocol as P
from wristctl.controller.backlash import BacklashCompensation, backlash_of
from wristctl.controller.feedback import Feedback, Publish, Tracker
from wristctl.controller.smoothing import JointSmoother, Setpoint
from wristctl.controller.states import POWERED, TRANSITIONS, Event, OperatingState, needs
from wristctl.controller.stream import StreamVelocity
from wristctl.controller.tip_feedback import TipFeedback
from wristctl.hal import FaultInjectable, Lifecycle, MotorBackend, MotorCommand, MotorState, Status
from wristctl.kinematics import KinematicsError, WristModel

log = logging.getLogger(__name__)

S = OperatingState

#: A command's `stamp` (the sender's wall clock, s) further than this from the controller's wall
#: clock is reported once per run of such stamps and left out of the latency figures and the
#: stream's velocity estimate (the arrival time is used instead).
STAMP_WINDOW_S = 60.0
#: Longest controlled stop before `disable` removes power anyway (s).
DISABLE_STOP_TIMEOUT_S = 1.0
#: A drive halting its own motion (an interrupted homing) is at rest below this speed (mm/s).
HALTED_MM_S = 1e-3
#: Two clock readings this close are one instant (s): far below a tick, far above a double's rounding.
_CLOCK_EPS_S = 1e-9
#: A homed axis measured further than this beyond its joint limit (mm) is where no screw can be (the
#: limit switches and hard stops are closer, and the setpoint never passes the limit): FAULT, as a sensor
#: or drive fault, whatever the drive says.
MEASURED_MARGIN_MM = 0.5


@dataclass(frozen=True)
class Incoming:
    """A command taken from the wire: its key name, the parsed command (or the parse error), when it arrived."""

    name: str
    command: P.Command | P.ProtocolError
    received: float  # the loop's clock (s)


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
    tracker : Tracker, optional
        A tip tracker (`controller.plant.TwinTracker`); then measured_cp is what it measures.
    clock : callable
        The loop's clock (default time.monotonic), whose times `tick` receives.
    prefix : str
        The device prefix of every key (default: controller.toml's); errors name keys under it.
    """

    def __init__(
        self,
        cfg: Config,
        backend: MotorBackend,
        model: WristModel,
        publish: Publish,
        wall: Callable[[], float] = time.time,
        tracker: Tracker | None = None,
        clock: Callable[[], float] = time.monotonic,
        prefix: str | None = None,
    ) -> None:
        self.cfg = cfg
        self.c = cfg.controller
        self.prefix = prefix or cfg.controller.zenoh.prefix  # the device prefix errors name keys under
        self.backend = backend
        self.model = model
        self.publish = publish
        self.wall = wall
        self.clock = clock
        self.limits = (float(cfg.wrist.limits.dl_max[0]), float(cfg.wrist.limits.dl_max[1]))
        self.smoother = JointSmoother(self.c.motion, self.limits)
        self.stream = StreamVelocity(self.c.motion.max_velocity, self.c.command_timeout_s)
        truth = getattr(backend, "load_positions", None) if tracker is not None else None
        self.feedback = Feedback(
            model, self.limits, publish, wall, clock, self.c.feedback_rate_hz, self.c.state_rate_hz, tracker, truth
        )
        self.state = S.DISABLED
        self.fault: str | None = None
        self.homed = False
        self.homing = False
        self.homing_since = 0.0
        self.halting = False  # the drive is stopping a motion of its own (an interrupted homing)
        self.halting_since = 0.0
        self.moving = False  # a move_* is running
        self.streaming = False  # following a servo_* stream (the watchdog is armed)
        self.disabling = False  # `disable` is braking the setpoint before power is removed
        self.disabling_since = 0.0
        self.last_servo = 0.0  # arrival of the newest servo command (the loop's clock, s)
        self.seq: int | None = None
        self.goal = Goal((0.0, 0.0))
        self.measured: MotorState | None = None
        self.setpoint: Setpoint | None = None
        self.times = TickTimes()
        self._spans: dict[str, int] = {}  # key of an ongoing altered-command span -> commands in it
        self._said_roll = False
        self.backlash = BacklashCompensation(*backlash_of(cfg.hal), self.limits)
        tf = self.c.tip_feedback
        self.tip = TipFeedback(tf, model, self.c.rate_hz, self.limits) if tf.enabled else None
        self._said_tip_off = False
        self._tracker_flood_at = -math.inf  # the loop time a tracker sample was last superseded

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

    def tip_stats(self) -> dict[str, Any]:
        """The tip feedback's mode and correction, for `stats`."""
        tip = self.tip
        return {
            "tip_feedback": "off" if tip is None else "closed" if tip.closed else "open",
            "tip_correction_deg": tip.correction_deg if tip is not None else 0.0,
        }

    @property
    def busy(self) -> bool:
        return self.homing or self.halting or self.moving or self.disabling

    def _transition(self, event: Event, fault: str | None = None, now: float | None = None) -> bool:
        """Take the transition of `event` from the present state; publish the new state at once."""
        new = TRANSITIONS.get((self.state, event))
        if new is None:
            return False
        changed = new is not self.state or fault != self.fault
        self.state, self.fault = new, fault
        if changed:
            self.feedback.state(self.state, self.homed, self.busy, self.fault, now)
        return True

    def _stop_motion_flags(self) -> None:
        self.homing = self.halting = self.moving = self.streaming = self.disabling = False
        self.stream.clear()

    def _enter_fault(self, why: str, now: float | None = None) -> None:
        """FAULT: power off at once (the drive stops at its own deceleration limit), published with its cause.

        Every FAULT forgets the homing: a drive fault, a lost encoder, a stop at the drive's own deceleration
        or a reading where no screw can be may each leave the screws where the encoder no longer says, so
        after the reset motion waits for a new `home` (is_homed false)."""
        if self.state is not S.FAULT or why != self.fault:
            log.warning("FAULT: %s", why)  # only a new fault or a new cause: a latched one is seen every tick
        self.backend.disable()
        self._stop_motion_flags()
        self.homed = False
        if self.state is S.FAULT:
            if why != self.fault:  # a new cause while faulted: the published cause follows it
                self.fault = why
                self.feedback.state(self.state, self.homed, self.busy, self.fault, now)
                self.error(P.OPERATING_STATE, f"FAULT cause now: {why}")
            return
        self._transition(Event.FAULT, why, now)
        self.error(
            P.OPERATING_STATE, f"FAULT: {why}; motors stopped and powered off; reset clears it once the cause is gone"
        )

    def _hold_measured(self) -> None:
        if self.measured is not None:
            self.smoother.hold(self.measured.position)
            self.goal = Goal(self.measured.position)

    def _power_off(self, now: float) -> None:
        self.backend.disable()
        self._stop_motion_flags()
        self._transition(Event.DISABLE, None, now)
        self._hold_measured()

    def internal_error(self, why: str) -> None:
        """Something inside the controller failed: FAULT, motors stopped."""
        self._enter_fault(why)

    # ----------------------------------------------------------- shutdown
    def begin_shutdown(self, now: float) -> None:
        """Start bringing the wrist to rest: no more commands, the setpoint brakes."""
        self.streaming = self.moving = False
        if self.state in POWERED:
            self.smoother.brake(now)

    def at_rest(self) -> bool:
        """The setpoint and the motors have stopped."""
        st = self.measured
        still = st is None or all(abs(v) < 1e-6 for v in st.velocity)
        return still and not self.smoother.busy(self.clock() if st is None else st.t)

    def finish_shutdown(self, now: float) -> None:
        """Disable the motors and publish the final state."""
        self.backend.disable()
        self._stop_motion_flags()
        if self.state is not S.FAULT:
            self._transition(Event.DISABLE, None, now)
        self.feedback.state(self.state, self.homed, self.busy, self.fault, now)

    # --------------------------------------------------------------- tick
    def tick(self, now: float, dt: float, commands: list[Incoming]) -> None:
        """Run one control period ending at the loop time `now`, `dt` (s) after the previous one."""
        st = self.backlash.wires(self.backend.read(now, dt))
        self.measured = st
        self._follow_backend(now, st)
        if self.tip is not None:
            self.tip.record(self.feedback.stamp(now), st.position)
            said = self.tip.tick(now, dt)
            if said:
                self.error(P.TRACKER_MEASURED_CP, said)
        if self.moving and not self.smoother.busy(now):
            self.moving = False  # checked before new commands: every accepted move is busy for a tick at least
        newest = self._newest_tracker_sample(commands)
        for k, inc in enumerate(commands):
            if k < newest and inc.name == P.TRACKER_MEASURED_CP and isinstance(inc.command, P.TrackerSample):
                self._tracker_superseded(now, inc.name)  # a newer one came in the same tick: only it is used
                continue
            try:
                self._handle(now, inc)
            except Exception as e:  # a bug met by one message must not reach the tick or the next message
                log.exception("handling %s", inc.name)
                self.error(
                    inc.name,
                    f"{inc.name} rejected: internal error while handling it ({e!r}); the previous motion goes on",
                )
        if self.state in POWERED:
            self._powered(now, dt, st)
        else:
            self._hold_measured()
            self.setpoint = self.smoother.sample(now)
        self.feedback.state_if_due(now, self.state, self.homed, self.busy, self.fault)
        self.feedback.joints_and_pose(now, st, self.setpoint, self.goal.q, self.goal.saturated, self.seq)

    def _powered(self, now: float, dt: float, st: MotorState) -> None:
        # more than command_timeout_s: a gap equal to it up to rounding (4.097 - 4.047 > 0.05 in doubles) is not
        if self.streaming and now - self.last_servo > self.c.command_timeout_s + _CLOCK_EPS_S:
            self._watchdog(now)
        if self.disabling and (
            (not self.halting and not self.smoother.busy(now)) or now - self.disabling_since > DISABLE_STOP_TIMEOUT_S
        ):
            self._power_off(now)
            self.setpoint = self.smoother.sample(now)
            return
        if self.halting and (
            all(abs(v) < HALTED_MM_S for v in st.velocity) or now - self.halting_since > DISABLE_STOP_TIMEOUT_S
        ):
            self.halting = False
        if self.homing or self.halting:
            # the drive moves by itself (homing, or stopping it): the setpoint follows what it measures, so
            # that whatever comes next (pause, disable, the end of the homing) starts from where it really is
            self._hold_measured()
            self.backlash.reset()
            sp = Setpoint(st.position, st.velocity, (0.0, 0.0))
            self.backend.write(now, dt, MotorCommand(st.position))
            self.setpoint = sp
            return
        sp = self.smoother.sample(now)
        for i in range(2):
            if not abs(sp.position[i]) <= self.limits[i] + 1e-9:
                self._enter_fault(
                    f"internal error: setpoint {sp.position[i]!r} mm on axis {i + 1} beyond the joint limit", now
                )
                break
        else:
            status = self.backend.write(now, dt, MotorCommand(*self.backlash.apply(sp.position, sp.velocity, dt)))
            self._span("drive refusing setpoints", "setpoint_js", not status.accepted, status.message)
        self.setpoint = sp

    def _follow_backend(self, now: float, st: MotorState) -> None:
        impossible = self._impossible(st)
        if st.lifecycle is Lifecycle.FAULT:
            self._enter_fault(st.fault_text or "motor fault", now)
        elif impossible is not None:
            self._enter_fault(impossible, now)
        elif self.state in POWERED and st.lifecycle is Lifecycle.DISABLED:
            self._stop_motion_flags()
            self._transition(Event.DRIVE_OFF, None, now)
            self.error(P.OPERATING_STATE, "the drive reports it is no longer powered: DISABLED")
        if self.homing:
            if st.homed and not st.homing:
                self.homing = False
                self.homed = True
                self.smoother.hold(st.position)
                self.goal = Goal(st.position)
            elif now - self.homing_since > self.c.homing_timeout_s:
                self._enter_fault(f"homing did not finish within {self.c.homing_timeout_s} s", now)
        self.homed = self.homed and st.homed

    def _impossible(self, st: MotorState) -> str | None:
        """Why the measured position cannot be a position of the screws, if it cannot (homed axes only:
        before homing, encoder coordinates start wherever the screw was at power-on)."""
        if not st.homed:
            return None
        for i in range(2):
            p = st.position[i]
            if not abs(p) <= self.limits[i] + MEASURED_MARGIN_MM:
                return (
                    f"axis {i + 1}: measured position {p!r} mm is beyond the joint limit +/-{self.limits[i]:g} mm "
                    f"by more than {MEASURED_MARGIN_MM:g} mm, where the screw cannot be: a sensor or drive fault"
                )
        return None

    # ----------------------------------------------------------- commands
    def _handle(self, now: float, inc: Incoming) -> None:
        cmd = inc.command
        if isinstance(cmd, P.ProtocolError):
            self.error(inc.name, str(cmd))
            return
        if isinstance(cmd, P.StateCommand):
            self._state_command(now, inc.name, Event(cmd.command))  # one of STATE_COMMANDS: the parser saw to it
            return
        if isinstance(cmd, P.InjectFault):
            self._inject(inc.name, cmd)
            return
        if isinstance(cmd, P.TrackerSample):
            self._tracker_sample(now, inc.name, cmd)
            return
        if self.state is not S.ENABLED or not self.homed or self.homing or self.halting or self.disabling:
            why = (
                "homing is running"
                if self.homing
                else "the drive is halting"
                if self.halting
                else "disable is stopping the wrist"
                if self.disabling
                else f"state is {self.state}" + ("" if self.homed or self.state is not S.ENABLED else " but not homed")
            )
            self.error(inc.name, f"{inc.name} rejected: {why} (motion needs ENABLED and homed)")
            return
        try:
            goal = self._goal(now, inc.name, cmd)
        except KinematicsError as e:
            self.error(inc.name, f"{inc.name} rejected: inverse kinematics failed ({e}); the previous motion goes on")
            return
        stamp = self._stamp(inc.name, cmd.stamp)
        if inc.name in (P.SERVO_CP, P.SERVO_JP):
            if not self.streaming or goal.saturated:
                self.stream.clear()
            t = stamp if stamp is not None else inc.received
            result = self.smoother.plan(now, goal.q, self.stream.update(t, goal.q))
            self._span(
                "servo target refused by the limit guard",
                inc.name,
                not result.accepted,
                f"{inc.name}: {result.reason}: following the previous plan" if not result.accepted else None,
            )
            self.streaming = True
            self.moving = False
            self.last_servo = inc.received
            if not result.accepted:
                return
        else:
            result = self.smoother.plan(now, goal.q)
            if not result.accepted:
                self.error(inc.name, f"{inc.name} rejected: {result.reason}")
                return
            self.moving = True
            self.streaming = False
            self.stream.clear()
        self.goal = goal
        if cmd.seq is not None:
            self.seq = cmd.seq
        if stamp is not None:
            self.times.latency.append(self.wall() - stamp)
        else:
            self.times.latency.append(self.clock() - inc.received)

    @staticmethod
    def _newest_tracker_sample(commands: list[Incoming]) -> int:
        """The index of the tick's newest valid tracker sample (-1: none)."""
        for k in range(len(commands) - 1, -1, -1):
            inc = commands[k]
            if inc.name == P.TRACKER_MEASURED_CP and isinstance(inc.command, P.TrackerSample):
                return k
        return -1

    def _tracker_superseded(self, now: float, name: str) -> None:
        if self.tip is not None:
            self._tracker_flood_at = now
            self._span(
                "tracker samples superseded",
                name,
                True,
                f"tracker samples arrive faster than max_sample_rate_hz ({self.tip.cfg.max_sample_rate_hz:g} Hz) "
                "or several in one tick: only the newest is used",
            )

    def _tracker_sample(self, now: float, name: str, s: P.TrackerSample) -> None:
        if self.tip is None:
            if not self._said_tip_off:
                self._said_tip_off = True
                self.error(
                    name, "tip feedback is off (controller.toml [tip_feedback] enabled = false): tracker samples unused"
                )
            return
        if not self.tip.due(now):
            self._tracker_superseded(now, name)
            return
        if now - self._tracker_flood_at > 1.0:  # a second at the tracker's own pace: the flood is over
            self._span("tracker samples superseded", name, False, None)
        used, said = self.tip.observe(now, s.theta, s.phi, s.stamp)
        self._span("tracker samples not used", name, not used, said if not used else None)
        if used and said:
            self.error(name, said)

    def _stamp(self, name: str, stamp: float | None) -> float | None:
        """The command's stamp if it lies within STAMP_WINDOW_S of the wall clock; else None, reported once."""
        if stamp is None:
            return None
        off = stamp - self.wall()
        bad = not abs(off) <= STAMP_WINDOW_S
        self._span(
            f"{name} stamp outside the window",
            name,
            bad,
            f"{name}: stamp {stamp!r} is {off:+.3g} s from the controller's clock, beyond "
            f"+/-{STAMP_WINDOW_S:g} s: left out of the latency figures and the velocity estimate"
            if bad
            else None,
        )
        return None if bad else stamp

    def _inject(self, name: str, f: P.InjectFault) -> None:
        b = self.backend
        if not isinstance(b, FaultInjectable):
            self.error(name, f"{type(b).__name__} cannot inject faults: {f.fault} ignored")
            return
        try:
            if f.fault == "comm_loss":
                b.inject_comm_loss(f.on)
            elif f.fault == "encoder_noise":
                b.inject_encoder_noise(f.axis, f.counts if f.on else 0.0)
            elif f.fault == "stall":
                b.inject_stall(f.axis, f.on)
            elif f.fault == "encoder_dropout":
                b.inject_encoder_dropout(f.axis, f.on)
            elif f.fault == "limit_trip":
                b.inject_limit_trip(f.axis, f.on)
            else:
                self.error(name, f"unknown fault {f.fault!r}: ignored")
                return
        except ValueError as e:
            self.error(name, f"{f.fault} not injected: {e}")
            return
        log.warning("fault injection: %s on axis %d %s", f.fault, f.axis + 1, "on" if f.on else "off")

    def _goal(self, now: float, name: str, cmd: P.CartesianGoal | P.JointGoal) -> Goal:
        if isinstance(cmd, P.CartesianGoal):
            if cmd.note and not self._said_roll:
                self._said_roll = True
                self.error(name, cmd.note)
            theta, phi = cmd.theta, cmd.phi
            if self.tip is not None:  # the goal for the measured tip: the model's error added (tip feedback)
                theta, phi = self.tip.corrected(now, theta, phi)
            t0 = time.perf_counter()
            res = self.model.inverse_angles(theta, phi)
            self.times.ik.append(time.perf_counter() - t0)
            q = (float(res.q[0]), float(res.q[1]))
            if self.tip is not None:
                self.tip.saturated = bool(res.saturated)
            if not (math.isfinite(q[0]) and math.isfinite(q[1])):
                raise KinematicsError(f"the solution {q!r} is not finite")
            self._span(
                f"{name} saturation",
                name,
                res.saturated,
                f"{name}: theta {math.degrees(cmd.theta):.2f} deg is beyond reach along phi "
                f"{math.degrees(cmd.phi):.2f} deg: saturated at theta_max {math.degrees(res.theta_goal):.2f} deg "
                "(setpoint_cp.saturated is true while this lasts)"
                if res.saturated
                else None,
            )
            return Goal(q, res.saturated, res.theta_goal, cmd.phi)
        pos = list(cmd.position)
        clamped = []
        for i in range(2):
            if abs(pos[i]) > self.limits[i]:
                clamped.append(f"position[{i}] = {pos[i]!r} mm clamped to {math.copysign(self.limits[i], pos[i])!r} mm")
                pos[i] = math.copysign(self.limits[i], pos[i])
        self._span(
            f"{name} clamping",
            name,
            bool(clamped),
            f"{name}: " + "; ".join(clamped) + " (beyond the joint limits)" if clamped else None,
        )
        return Goal((pos[0], pos[1]), bool(clamped))

    def _state_command(self, now: float, name: str, c: Event) -> None:
        """A state command, dispatched on its event: `disable` and `reset` in any state, the others neither in
        FAULT nor while disable stops the wrist; pause and resume where the table has them."""
        if c is Event.DISABLE:
            self._disable(now, name)
        elif c is Event.RESET:
            self._reset(now, name)
        elif self.state is S.FAULT:
            self.error(name, f"{c} rejected in FAULT ({self.fault}): reset first")
        elif self.disabling:
            self.error(name, f"{c} rejected: disable is stopping the wrist")
        elif c is Event.ENABLE:
            self._enable(now, name)
        elif c is Event.HOME:
            self._home(now, name)
        elif c is Event.PAUSE or c is Event.RESUME:
            if (self.state, c) not in TRANSITIONS:
                self.error(name, f"{c} rejected: state is {self.state} (needs {needs(c)})")
            elif c is Event.PAUSE:
                self._pause(now)
            else:
                self._transition(Event.RESUME, None, now)
        else:  # the drive's and the controller's own events never come from a client (protocol.STATE_COMMANDS)
            self.error(name, f"{c} rejected: not a state command")

    def _reset(self, now: float, name: str) -> None:
        s = self.state
        if s is not S.FAULT:
            self.error(name, f"reset ignored: state is {s}, not FAULT")
            return
        impossible = self._impossible(self.measured) if self.measured is not None else None
        if impossible is not None:
            self.error(name, f"reset refused: {impossible}; staying in FAULT")
            return
        status = self.backend.reset()
        if not status.ok:
            self.error(name, f"reset refused: {status.message}; staying in FAULT")
            return
        self._transition(Event.RESET, None, now)

    def _enable(self, now: float, name: str) -> None:
        s = self.state
        if s is not S.DISABLED:
            self.error(name, f"enable ignored: already {s}")
            return
        status = self.backend.enable()
        if not status.ok:
            self.error(name, f"enable failed: {status.message}")
            return
        self._hold_measured()
        self._transition(Event.ENABLE, None, now)

    def _home(self, now: float, name: str) -> None:
        s = self.state
        moving = self.streaming or self.smoother.busy(now)  # homing takes over from a setpoint at rest only
        if s is not S.ENABLED or self.busy or moving:
            self.error(
                name,
                f"home rejected: state is {s}"
                + (" and busy" if self.busy else "")
                + (" and the setpoint is moving" if moving and not self.busy else "")
                + " (needs ENABLED, idle, at rest)",
            )
            return
        status = self.backend.home()
        if not status.ok:
            self.error(name, f"home failed: {status.message}")
            return
        self.homing, self.homed, self.streaming = True, False, False
        self.homing_since = now

    def _halt_homing(self, now: float) -> Status:
        """Stop the drive's own homing motion at its deceleration limit; the homing is abandoned (not homed)."""
        status = self.backend.halt()
        self.homing = self.homed = False
        self.halting, self.halting_since = True, now
        return status

    def _end_commands(self) -> None:
        """No move and no stream is followed any more (the setpoint goes on with the plan it has: a stop)."""
        self.moving = self.streaming = False
        self.stream.clear()

    def _pause(self, now: float) -> None:
        """Hold every motion: the setpoint brakes; a homing is halted by the drive and abandoned."""
        if self.homing:
            status = self._halt_homing(now)
            if not status.ok:
                self._enter_fault(f"pause could not halt the homing: {status.message}", now)
                return
            self.error(P.STATE_COMMAND, "pause: homing halted and abandoned; after resume, home again")
        self.smoother.brake(now)
        self._end_commands()
        self._transition(Event.PAUSE, None, now)

    def _disable(self, now: float, name: str) -> None:
        """Remove power after a controlled stop: a moving setpoint first brakes within the motion limits."""
        s = self.state
        if s is S.FAULT:
            self.error(name, f"disable ignored: in FAULT ({self.fault}) the motors are already off; reset clears it")
            return
        if self.disabling:
            return
        if s in POWERED and (self.homing or self.halting):
            # the drive moves by itself: it halts at its own deceleration limit, and power goes once at rest
            if self.homing:
                status = self._halt_homing(now)
                if not status.ok:
                    self.error(name, f"disable: the homing could not be halted ({status.message}): power removed")
                    self._power_off(now)
                    return
        elif s in POWERED and self.smoother.busy(now):
            self.smoother.brake(now)
        else:
            self._power_off(now)
            return
        self._end_commands()
        self.disabling, self.disabling_since = True, now

    def _watchdog(self, now: float) -> None:
        gap = now - self.last_servo
        self._end_commands()  # a stream was being followed, so no move was
        result = self.smoother.brake(now)
        self.error(
            P.SERVO_CP,
            f"watchdog: no servo command for {gap * 1e3:.0f} ms (command_timeout_s "
            f"{self.c.command_timeout_s * 1e3:.0f} ms): stopping within the motion limits and holding"
            + ("" if result.accepted else f" (stop plan refused: {result.reason}; finishing the previous plan)"),
        )
