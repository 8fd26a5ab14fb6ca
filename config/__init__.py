"""wristctl's configuration: the data files in this folder and their strict, typed loader.

`load_config(directory)` reads every file once into frozen dataclasses; the result is
passed down through constructors. The files shipped here are the embedded default.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from wristctl.config.controller import ControllerConfig, MotionLimits, ZenohSettings, load_controller
from wristctl.config.errors import ConfigError, WristctlError
from wristctl.config.hal import HalConfig, SimDriveConfig, load_hal
from wristctl.config.wrist import CoefficientTables, Geometry, JointLimits, WristConfig, load_wrist

DEFAULT_DIR = Path(__file__).resolve().parent

__all__ = [
    "DEFAULT_DIR",
    "CoefficientTables",
    "ControllerConfig",
    "MotionLimits",
    "ZenohSettings",
    "load_controller",
    "Config",
    "ConfigError",
    "Geometry",
    "HalConfig",
    "SimDriveConfig",
    "JointLimits",
    "WristConfig",
    "WristctlError",
    "load_config",
    "load_wrist",
]


@dataclass(frozen=True)
class Config:
    """The whole configuration of one wristctl instance."""

    wrist: WristConfig
    hal: HalConfig
    controller: ControllerConfig


def load_config(directory: Path | str | None = None) -> Config:
    """Load every configuration file from `directory` (default: the embedded one).

    Raises
    ------
    ConfigError
        A file is missing or malformed, or a value is invalid; the message names the
        file, the key path and the value.
    """
    d = Path(directory) if directory is not None else DEFAULT_DIR
    if not d.is_dir():
        raise ConfigError(f"{d}: configuration directory not found")
    return Config(
        wrist=load_wrist(d / "wrist.toml"),
        hal=load_hal(d / "hal.toml"),
        controller=load_controller(d / "controller.toml"),
    )
