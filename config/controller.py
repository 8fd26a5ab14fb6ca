"""Configuration of the controller (``controller.toml``): loop, feedback, watchdog, motion limits, zenoh."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from wristctl.config.errors import ConfigError
from wristctl.config.reader import read_toml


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


def load_controller(path: Path) -> ControllerConfig:
    """Load and validate ``controller.toml``."""
    top = read_toml(path)
    model = top.string("model", choices=("inconstant", "constant"))
    rate = top.number("rate_hz", positive=True, maximum=10000.0)
    feedback = top.number("feedback_rate_hz", positive=True)
    if feedback > rate:
        raise ConfigError(f"{top.where('feedback_rate_hz')}: {feedback!r} Hz exceeds the loop rate {rate!r} Hz")
    budget = top.number("parse_budget_s", positive=True)
    if budget >= 1.0 / rate:
        raise ConfigError(f"{top.where('parse_budget_s')}: {budget!r} s is not shorter than the loop period "
                          f"{1.0 / rate!r} s")
    m = top.section("motion")
    motion = MotionLimits(
        max_velocity=m.numbers("max_velocity", 2, positive=True),  # type: ignore[arg-type]
        max_acceleration=m.numbers("max_acceleration", 2, positive=True),  # type: ignore[arg-type]
        max_jerk=m.numbers("max_jerk", 2, positive=True),  # type: ignore[arg-type]
    )
    m.finish()
    z = top.section("zenoh")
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
    cfg = ControllerConfig(
        model=model,
        rate_hz=rate,
        feedback_rate_hz=feedback,
        state_rate_hz=top.number("state_rate_hz", positive=True),
        stats_rate_hz=top.number("stats_rate_hz", positive=True),
        command_timeout_s=top.number("command_timeout_s", positive=True),
        late_tick_s=top.number("late_tick_s", positive=True),
        homing_timeout_s=top.number("homing_timeout_s", positive=True),
        max_payload_bytes=top.integer("max_payload_bytes", minimum=64, maximum=65536),
        parse_budget_s=budget,
        errors_per_second=top.integer("errors_per_second", minimum=1),
        motion=motion,
        zenoh=zs,
    )
    top.finish()
    return cfg

