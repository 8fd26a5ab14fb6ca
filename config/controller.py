"""Configuration of the controller (``controller.toml``): loop, feedback, watchdog, motion limits, zenoh."""

from __future__ import annotations

from dataclasses import dataclass, fields, is_dataclass
from pathlib import Path
from typing import Any

from wristctl.config.errors import ConfigError
from wristctl.config.reader import Section, read_toml


@dataclass(frozen=True)
class MotionLimits:
    """Per-motor limits of the smoothed setpoint: velocity (mm/s), acceleration (mm/s^2), jerk (mm/s^3)."""

    max_velocity: tuple[float, float]
    max_acceleration: tuple[float, float]
    max_jerk: tuple[float, float]


@dataclass(frozen=True)
class ZenohSettings:
    """Defaults of the zenoh session (each can be overridden on the command line)."""

    prefix: str
    mode: str
    listen: tuple[str, ...]
    connect: tuple[str, ...]
    multicast_scouting: bool


@dataclass(frozen=True)
class TremorFilter:
    """The teleoperation's tremor filter: kind, inverse-Chebyshev design (Hz, dB), 1-euro parameters."""

    kind: str
    stopband_hz: tuple[float, float]
    stopband_db: float
    order: int
    min_cutoff_hz: float
    beta: float
    d_cutoff_hz: float


@dataclass(frozen=True)
class CameraFrame:
    """The endoscope's image, where the operator steers (``[teleop.camera]``), as two rotation vectors (deg).

    Attributes
    ----------
    registration_deg : tuple of 3 floats
        The rotation from the master's frame to the camera's (x to the image's right, y down it, z
        along the view): how the master is held relative to the image. Captured by holding the
        master as the camera looks (``wristctl teleop register-camera``).
    mount_deg : tuple of 3 floats
        The rotation from the camera's frame to the wrist's base frame: how the camera sits on the
        endoscope relative to the wrist.

    Both zero (the default) take the master as aligned with the wrist's base frame.
    """

    registration_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mount_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class TeleopConfig:
    """A master device driving the wrist (``[teleop]``): stream rate, scale, timeouts, rate devices, filter, camera."""

    rate_hz: float
    scale: float
    master_timeout_s: float
    max_rate_deg_s: float
    deadband: float
    filter: TremorFilter
    camera: CameraFrame = CameraFrame()


#: Bounds of the values a safety depends on (docs/configuration.md gives the reason of each).
#: The control loop's rate (Hz).
RATE_HZ = (50.0, 10000.0)
#: The feedback's (measured_*, setpoint_*) lowest rate (Hz).
FEEDBACK_RATE_MIN_HZ = 10.0
#: operating_state's publication rate (Hz).
STATE_RATE_HZ = (1.0, 100.0)
#: Homing that takes longer is a fault (s).
HOMING_TIMEOUT_S = (1.0, 120.0)
#: The teleoperation's stream rate (Hz): at least 10 Hz (a stream slower than that no watchdog of at most 1 s
#: tells from a lost one) and at most 2 kHz (twice the loop's 1 kHz).
TELEOP_RATE_HZ = (10.0, 2000.0)
#: A master silent this long (s) stops the stream: at most 1 s, as the controller's own command_timeout_s.
MASTER_TIMEOUT_MAX_S = 1.0
#: The tilt rate of a rate device at full deflection, and the tip correction's rate (deg/s): at least 1 deg/s,
#: at most 90 deg/s (the wrist's bending, 77 to 94 deg by direction, crossed in a second at the fastest; 18 deg in a
#: person's 0.2 s reaction).
TILT_RATE_DEG_S = (1.0, 90.0)


#: A rotation vector's largest turn (deg): every rotation is one of at most half a turn, about some axis.
MAX_TURN_DEG = 180.0


def _rotation_deg(c: Section, key: str) -> tuple[float, float, float]:
    """A rotation vector in degrees: 3 finite numbers whose norm (the turn) is at most MAX_TURN_DEG."""
    x, y, z = c.numbers(key, 3, minimum=-MAX_TURN_DEG, maximum=MAX_TURN_DEG)
    turn = (x * x + y * y + z * z) ** 0.5
    if turn > MAX_TURN_DEG + 1e-9:
        raise ConfigError(
            f"{c.where(key)}: {[x, y, z]!r} deg is a turn of {turn:.6g} deg, beyond {MAX_TURN_DEG:g} deg: write the same "
            f"rotation as the turn of {360.0 - turn:.6g} deg the other way about the same axis"
        )
    return (x, y, z)


def _camera(c: Section) -> CameraFrame:
    cfg = CameraFrame(registration_deg=_rotation_deg(c, "registration_deg"), mount_deg=_rotation_deg(c, "mount_deg"))
    c.finish()
    return cfg


def _teleop(t: Section) -> TeleopConfig:
    f = t.section("filter")
    band = f.numbers("stopband_hz", 2, positive=True, increasing=True)
    rate = t.number("rate_hz", minimum=TELEOP_RATE_HZ[0], maximum=TELEOP_RATE_HZ[1])
    if band[1] >= rate / 2:
        raise ConfigError(f"{f.where('stopband_hz')}: {band[1]!r} Hz is not below half the stream rate {rate!r} Hz")
    tf = TremorFilter(
        kind=f.string("kind", choices=("bandstop", "lowpass", "one_euro", "none")),
        stopband_hz=band,  # type: ignore[arg-type]
        stopband_db=f.number("stopband_db", minimum=3.0, maximum=80.0),
        order=f.integer("order", minimum=1, maximum=8),
        min_cutoff_hz=f.number("min_cutoff_hz", positive=True),
        beta=f.number("beta", nonnegative=True),
        d_cutoff_hz=f.number("d_cutoff_hz", positive=True),
    )
    f.finish()
    cfg = TeleopConfig(
        rate_hz=rate,
        scale=t.number("scale", positive=True, maximum=1.0),
        # two stream periods at least (one late sample is not a lost master), at most 1 s
        master_timeout_s=t.number("master_timeout_s", minimum=2.0 / rate, maximum=MASTER_TIMEOUT_MAX_S),
        max_rate_deg_s=t.number("max_rate_deg_s", minimum=TILT_RATE_DEG_S[0], maximum=TILT_RATE_DEG_S[1]),
        deadband=t.number("deadband", nonnegative=True, maximum=0.9),
        filter=tf,
        # a controller.toml written before the camera's frame takes the master as aligned, as it did
        camera=_camera(t.section("camera")) if t.has("camera") else CameraFrame(),
    )
    t.finish()
    return cfg


@dataclass(frozen=True)
class RealtimeConfig:
    """Real-time operation of the loop (``[realtime]``): SCHED_FIFO priority, locked memory, CPUs (empty: any)."""

    enabled: bool
    priority: int
    lock_memory: bool
    cpus: tuple[int, ...]


def _realtime(r: Section) -> RealtimeConfig:
    cpus = r.raw("cpus")
    if not isinstance(cpus, list) or not all(isinstance(c, int) and not isinstance(c, bool) and c >= 0 for c in cpus):
        raise ConfigError(f"{r.where('cpus')}: {cpus!r} is not a list of CPU numbers (integers >= 0)")
    cfg = RealtimeConfig(
        enabled=r.boolean("enabled"),
        priority=r.integer("priority", minimum=1, maximum=99),
        lock_memory=r.boolean("lock_memory"),
        cpus=tuple(cpus),
    )
    r.finish()
    return cfg


@dataclass(frozen=True)
class TipFeedbackConfig:
    """Closing the loop on a tip tracker (``[tip_feedback]``; controller.tip_feedback)."""

    enabled: bool
    gain: float
    max_rate_deg_s: float
    max_correction_deg: float
    timeout_s: float
    history_s: float
    calibrate_wires: bool
    calibration_forgetting: float
    max_sample_rate_hz: float


def _tip_feedback(t: Section) -> TipFeedbackConfig:
    # a tracker silent this long opens the loop: at least 10 ms (a 100 Hz tracker's period), at most 1 s
    timeout = t.number("timeout_s", minimum=0.01, maximum=1.0)
    cfg = TipFeedbackConfig(
        enabled=t.boolean("enabled"),
        gain=t.number("gain", positive=True, maximum=1.0),
        max_rate_deg_s=t.number("max_rate_deg_s", minimum=TILT_RATE_DEG_S[0], maximum=TILT_RATE_DEG_S[1]),
        max_correction_deg=t.number("max_correction_deg", positive=True, maximum=30.0),
        timeout_s=timeout,
        history_s=t.number("history_s", positive=True, maximum=10.0),
        calibrate_wires=t.boolean("calibrate_wires"),
        calibration_forgetting=t.number("calibration_forgetting", positive=True, maximum=1.0),
        # at least two of the samples it uses within timeout_s, or the loop opens between them; at most the loop's
        max_sample_rate_hz=t.number("max_sample_rate_hz", minimum=2.0 / timeout, maximum=1000.0),
    )
    t.finish()
    return cfg


@dataclass(frozen=True)
class ControllerConfig:
    """The controller's settings; see ``controller.toml`` for each one's meaning."""

    model: str
    rate_hz: float
    feedback_rate_hz: float
    state_rate_hz: float
    stats_rate_hz: float
    command_timeout_s: float
    late_tick_s: float
    homing_timeout_s: float
    max_payload_bytes: int
    parse_budget_s: float
    errors_per_second: int
    motion: MotionLimits
    zenoh: ZenohSettings
    teleop: TeleopConfig
    realtime: RealtimeConfig
    tip_feedback: TipFeedbackConfig


def load_controller(path: Path) -> ControllerConfig:
    """Load and validate ``controller.toml``."""
    return _parse(read_toml(path))


def _parse(top: Section) -> ControllerConfig:
    """Every table of controller.toml, each checked, and the rules between them."""
    cfg = ControllerConfig(
        **_settings(top),
        motion=_motion(top.section("motion")),
        zenoh=_zenoh(top.section("zenoh")),
        teleop=_teleop(top.section("teleop")),
        realtime=_realtime(top.section("realtime")),
        tip_feedback=_tip_feedback(top.section("tip_feedback")),
    )
    top.finish()
    _stream_rule(f"{top.where('teleop')}.rate_hz", cfg.teleop.rate_hz, cfg.command_timeout_s, "command_timeout_s")
    return cfg


def _stream_rule(where: str, rate_hz: float, command_timeout_s: float, timeout_of: str) -> None:
    """An operator's stream whose period is more than half the controller's watchdog trips it on one late or
    lost sample: refused, naming the rate, the timeout and the rate that would do."""
    if 1.0 / rate_hz > command_timeout_s / 2:
        raise ConfigError(
            f"{where}: {rate_hz!r} Hz: its period of {1e3 / rate_hz:.3g} ms is more than half of "
            f"{command_timeout_s * 1e3:.3g} ms, {timeout_of}: one late or lost sample would trip the watchdog; "
            f"use at least {2.0 / command_timeout_s:g} Hz"
        )


def check_teleop(t: TeleopConfig, command_timeout_s: float, source: str, timeout_of: str = "command_timeout_s") -> None:
    """Check a [teleop] made in code (the command line's --rate, --filter) by controller.toml's rules, and its
    stream rate against a controller's `command_timeout_s` (the running one's, said by `timeout_of`)."""
    _teleop(Section(_as_toml(t), source, "teleop"))
    _stream_rule(f"{source}: teleop.rate_hz", t.rate_hz, command_timeout_s, timeout_of)


#: The fields of ControllerConfig that are tables of their own in controller.toml.
_TABLES = ("motion", "zenoh", "teleop", "realtime", "tip_feedback")


def _as_toml(value: Any) -> Any:
    """A dataclass's values as the TOML reader gives them: tables as dicts, arrays as lists."""
    if is_dataclass(value) and not isinstance(value, type):
        return {f.name: _as_toml(getattr(value, f.name)) for f in fields(value)}
    if isinstance(value, (tuple, list)):
        return [_as_toml(v) for v in value]
    return value


def check_controller(c: ControllerConfig, source: str = "--set") -> None:
    """Check settings made in code (the overrides of a run or a sweep, `wristctl run --rate`) by the rules of
    controller.toml, every table and the rules between them; ConfigError naming `source`, the key and the value."""
    _parse(Section(_as_toml(c), source, "controller"))


def _settings(top: Section) -> dict[str, Any]:
    """controller.toml's top-level settings, each checked; the loop rate bounds the feedback rate and the parse budget."""
    # a loop of at least 50 Hz (a 10 mm/s screw moves 0.2 mm between two ticks, a fifteenth of the
    # +/-3 mm joint range) and at most 10 kHz (the drives' SYNC; the parse budget shrinks with the period)
    rate = top.number("rate_hz", minimum=RATE_HZ[0], maximum=RATE_HZ[1])
    # what a person and the teleoperation see of the wrist: at least 10 Hz (the console calls a frame older than
    # 0.5 s stale; a capture needs a measurement newer than the state change), at most once a tick
    feedback = top.number("feedback_rate_hz", minimum=FEEDBACK_RATE_MIN_HZ)
    if feedback > rate:
        raise ConfigError(f"{top.where('feedback_rate_hz')}: {feedback!r} Hz exceeds the loop rate {rate!r} Hz")
    budget = top.number("parse_budget_s", positive=True)
    if budget >= 1.0 / rate:
        raise ConfigError(
            f"{top.where('parse_budget_s')}: {budget!r} s is not shorter than the loop period {1.0 / rate!r} s"
        )
    timeout = top.number("command_timeout_s", positive=True, maximum=1.0)  # a stream that stops brakes soon
    if timeout < 2.0 / rate:
        raise ConfigError(
            f"{top.where('command_timeout_s')}: {timeout!r} s is shorter than two loop periods ({2.0 / rate!r} s)"
        )
    return {
        "model": top.string("model", choices=("inconstant", "constant", "fitted")),
        "rate_hz": rate,
        "feedback_rate_hz": feedback,
        # the state is published on every change and at this rate: at least 1 Hz, so that a silent controller
        # is told from a quiet one (a master's teleoperation counts it silent after 3 s), at most 100 Hz
        "state_rate_hz": top.number("state_rate_hz", minimum=STATE_RATE_HZ[0], maximum=min(STATE_RATE_HZ[1], rate)),
        "stats_rate_hz": top.number("stats_rate_hz", minimum=0.1, maximum=min(100.0, rate)),
        "command_timeout_s": timeout,
        # a tick this late is counted late: never later than the watchdog, whose trip it would hide
        "late_tick_s": top.number("late_tick_s", minimum=1e-6, maximum=timeout),
        # a homing covers the 6 mm stroke and its margins at a few mm/s, then latches at a tenth of
        # that: a few seconds; one of more than 2 minutes is a stalled axis, one under 1 s a false fault
        "homing_timeout_s": top.number("homing_timeout_s", minimum=HOMING_TIMEOUT_S[0], maximum=HOMING_TIMEOUT_S[1]),
        "max_payload_bytes": top.integer("max_payload_bytes", minimum=64, maximum=65536),
        "parse_budget_s": budget,
        "errors_per_second": top.integer("errors_per_second", minimum=1, maximum=1000),
    }


def _motion(m: Section) -> MotionLimits:
    # bounds within which ruckig plans reliably (doubles of mm and s): far outside any lead screw's
    motion = MotionLimits(
        max_velocity=m.numbers("max_velocity", 2, minimum=1e-3, maximum=1e3),  # type: ignore[arg-type]
        max_acceleration=m.numbers("max_acceleration", 2, minimum=1e-2, maximum=1e6),  # type: ignore[arg-type]
        max_jerk=m.numbers("max_jerk", 2, minimum=1.0, maximum=1e9),  # type: ignore[arg-type]
    )
    m.finish()
    return motion


def _zenoh(z: Section) -> ZenohSettings:
    mode = z.string("mode", choices=("peer", "client", "router"))
    prefix = z.string("prefix")
    if not prefix or any(c in prefix for c in "*$?#") or prefix.startswith("/") or prefix.endswith("/"):
        raise ConfigError(f"{z.where('prefix')}: {prefix!r} is not a usable key prefix")
    zs = ZenohSettings(
        prefix=prefix,
        mode=mode,
        listen=tuple(z.strings("listen")),
        connect=tuple(z.strings("connect")),
        multicast_scouting=z.boolean("multicast_scouting"),
    )
    z.finish()
    return zs
