"""Configuration of the motor backend (``hal.toml``): which backend, and the simulated drive's parameters."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from wristctl.config.errors import ConfigError
from wristctl.config.reader import Section, read_toml


@dataclass(frozen=True)
class SimDriveConfig:
    """Parameters of the simulated lead-screw drive (one set for both axes).

    Attributes
    ----------
    pitch : float
        Lead-screw pitch (mm per revolution).
    encoder_counts : int
        Encoder counts per motor revolution; positions are quantised to pitch / encoder_counts.
    servo_bandwidth_hz : float
        Closed-loop bandwidth of the position servo (Hz).
    max_velocity, max_acceleration : float
        Saturation of the motor (mm/s, mm/s^2).
    backlash : float
        Dead band between motor and wire (mm).
    limit_switch_margin, hard_stop_margin : float
        Limit switches and hard stops beyond the software limit (mm); the stop is beyond the switch.
    following_error, following_error_time_s : float
        A following error above the threshold (mm) for longer than the time (s) is a fault.
    watchdog_timeout_s : float
        Enabled with no write for longer than this: the drive holds and faults.
    homing_speed : float
        Search speed of the homing motion (mm/s).
    substep_s : float
        Internal integration step (s).
    initial_position : tuple of 2 float
        Screw positions at power-on relative to the home flags (mm).
    seed : int
        Seed of injected encoder noise.
    """

    pitch: float
    encoder_counts: int
    servo_bandwidth_hz: float
    max_velocity: float
    max_acceleration: float
    backlash: float
    limit_switch_margin: float
    hard_stop_margin: float
    following_error: float
    following_error_time_s: float
    watchdog_timeout_s: float
    homing_speed: float
    substep_s: float
    initial_position: tuple[float, float]
    seed: int


@dataclass(frozen=True)
class HalConfig:
    """Which backend to build, and its own configuration table (parsed by the backend's class)."""

    backend: str
    sim: SimDriveConfig
    tables: dict[str, Any]


def parse_sim(s: Section) -> SimDriveConfig:
    cfg = SimDriveConfig(
        pitch=s.number("pitch", positive=True),
        encoder_counts=s.integer("encoder_counts", minimum=1),
        servo_bandwidth_hz=s.number("servo_bandwidth_hz", positive=True),
        max_velocity=s.number("max_velocity", positive=True),
        max_acceleration=s.number("max_acceleration", positive=True),
        backlash=s.number("backlash", nonnegative=True),
        limit_switch_margin=s.number("limit_switch_margin", positive=True),
        hard_stop_margin=s.number("hard_stop_margin", positive=True),
        following_error=s.number("following_error", positive=True),
        following_error_time_s=s.number("following_error_time_s", positive=True),
        watchdog_timeout_s=s.number("watchdog_timeout_s", positive=True),
        homing_speed=s.number("homing_speed", positive=True),
        substep_s=s.number("substep_s", positive=True, maximum=0.01),
        initial_position=s.numbers("initial_position", 2),  # type: ignore[arg-type]
        seed=s.integer("seed", minimum=0),
    )
    if not cfg.hard_stop_margin > cfg.limit_switch_margin:
        raise ConfigError(
            f"{s.where('hard_stop_margin')}: {cfg.hard_stop_margin!r} mm must exceed limit_switch_margin "
            f"{cfg.limit_switch_margin!r} mm (the switch trips before the stop)"
        )
    s.finish()
    return cfg


def load_hal(path: Path) -> HalConfig:
    """Load and validate ``hal.toml``."""
    top = read_toml(path)
    backend = top.string("backend")
    sim = parse_sim(top.section("sim"))
    # Tables of other backends are kept raw for their own classes to validate.
    others = {k: top.raw_table(k) for k in top.keys() if k not in ("backend", "sim")}
    top.finish()
    return HalConfig(backend=backend, sim=sim, tables=others)
