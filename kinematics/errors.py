"""Errors of the kinematics package."""

from __future__ import annotations

from wristctl.config.errors import WristctlError


class KinematicsError(WristctlError, ValueError):
    """Bad input to a kinematic model (non-finite, wrong shape, outside the joint limits, zero direction)."""
