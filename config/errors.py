"""The exception family of wristctl: every error the project raises derives from WristctlError."""

from __future__ import annotations


class WristctlError(Exception):
    """Base of every error raised by wristctl."""


class ConfigError(WristctlError, ValueError):
    """A configuration file or value is invalid; the message names the key path and the value."""
