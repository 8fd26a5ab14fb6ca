"""Configuration of the controller (``controller.toml``): loop, feedback, watchdog, motion limits, zenoh."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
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
class TeleopConfig:
    """A master device driving the wrist (``[teleop]``): stream rate, scale, timeouts, rate devices, filter."""

    rate_hz: float
    scale: float
    master_timeout_s: float
    max_rate_deg_s: float
    deadband: float
    filter: TremorFilter


def _teleop(t: Section) -> TeleopConfig:
    f = t.section("filter")
    band = f.numbers("stopband_hz", 2, positive=True, increasing=True)
    rate = t.number("rate_hz", positive=True, maximum=2000.0)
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
        master_timeout_s=t.number("master_timeout_s", positive=True),
        max_rate_deg_s=t.number("max_rate_deg_s", positive=True),
        deadband=t.number("deadband", nonnegative=True, maximum=0.9),
        filter=tf,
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
    cfg = TipFeedbackConfig(
        enabled=t.boolean("enabled"),
        gain=t.number("gain", positive=True, maximum=1.0),
        max_rate_deg_s=t.number("max_rate_deg_s", positive=True),
        max_correction_deg=t.number("max_correction_deg", positive=True, maximum=30.0),
        timeout_s=t.number("timeout_s", positive=True),
        history_s=t.number("history_s", positive=True, maximum=10.0),
        calibrate_wires=t.boolean("calibrate_wires"),
        calibration_forgetting=t.number("calibration_forgetting", positive=True, maximum=1.0),
        max_sample_rate_hz=t.number("max_sample_rate_hz", positive=True, maximum=1000.0),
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
    top = read_toml(path)
    cfg = ControllerConfig(
        **_settings(top),
        motion=_motion(top.section("motion")),
        zenoh=_zenoh(top.section("zenoh")),
        teleop=_teleop(top.section("teleop")),
        realtime=_realtime(top.section("realtime")),
        tip_feedback=_tip_feedback(top.section("tip_feedback")),
    )
    top.finish()
    return cfg


#: The fields of ControllerConfig that are tables of their own in controller.toml.
_TABLES = ("motion", "zenoh", "teleop", "realtime", "tip_feedback")


def check_controller(c: ControllerConfig, source: str = "--set") -> None:
    """Check settings made in code (the overrides of a run or a sweep) as controller.toml's are checked;
    ConfigError naming `source`, the key and the value."""
    top = Section({f.name: getattr(c, f.name) for f in fields(c) if f.name not in _TABLES}, source, "controller")
    _settings(top)
    top.finish()
    _motion(Section({k: list(v) for k, v in asdict(c.motion).items()}, source, "controller.motion"))


def _settings(top: Section) -> dict[str, Any]:
    """controller.toml's top-level settings, each checked; the loop rate bounds the feedback rate and the parse budget."""
    rate = top.number("rate_hz", positive=True, maximum=10000.0)
    feedback = top.number("feedback_rate_hz", minimum=1.0)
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
        "state_rate_hz": top.number("state_rate_hz", positive=True, maximum=rate),
        "stats_rate_hz": top.number("stats_rate_hz", positive=True, maximum=rate),
        "command_timeout_s": timeout,
        "late_tick_s": top.number("late_tick_s", positive=True),
        "homing_timeout_s": top.number("homing_timeout_s", positive=True),
        "max_payload_bytes": top.integer("max_payload_bytes", minimum=64, maximum=65536),
        "parse_budget_s": budget,
        "errors_per_second": top.integer("errors_per_second", minimum=1),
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
