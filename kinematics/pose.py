"""Poses of the tip and the angle helpers every model, the twin and the wire share.

A direction is a 3-vector (any positive norm); (theta, phi) are the bending angle from the base
z axis and the bending direction from the base x axis (rad). Pure: numpy only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from wristctl.kinematics.errors import KinematicsError


@dataclass(frozen=True)
class Pose:
    """Pose of the tool point.

    Attributes
    ----------
    position : ndarray, shape (3,)
        Tool point in the base frame (mm); the distal-disk centre when h = 0.
    rotation : ndarray, shape (3, 3)
        Orientation of the tip frame, R = Rz(phi) Ry(theta) Rz(-phi).
    theta : float
        Bending angle (rad), the angle between the base z axis and the tip z axis.
    phi : float
        Bending direction (rad), from the base x axis; 0 when straight.
    """

    position: np.ndarray
    rotation: np.ndarray
    theta: float
    phi: float

    @property
    def direction(self) -> np.ndarray:
        """Unit tip z axis in the base frame, shape (3,)."""
        return self.rotation[:, 2].copy()

    @property
    def quaternion(self) -> np.ndarray:
        """Orientation as a unit quaternion (w, x, y, z)."""
        return quaternion(self.theta, self.phi)


@dataclass(frozen=True)
class PoseArrays:
    """Poses of N configurations: position (N, 3) mm, rotation (N, 3, 3), theta (N,) rad, phi (N,) rad."""

    position: np.ndarray
    rotation: np.ndarray
    theta: np.ndarray
    phi: np.ndarray


def quaternion(theta: float, phi: float) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of Rz(phi) Ry(theta) Rz(-phi): a turn by theta about (-sin phi, cos phi, 0)."""
    s = math.sin(theta / 2.0)
    return np.array([math.cos(theta / 2.0), -math.sin(phi) * s, math.cos(phi) * s, 0.0])


def angles_to_direction(theta: float, phi: float) -> np.ndarray:
    """Unit tip direction of bending angle theta and bending direction phi (rad), shape (3,)."""
    s = math.sin(theta)
    return np.array([s * math.cos(phi), s * math.sin(phi), math.cos(theta)])


def direction_to_angles(direction: Sequence[float] | np.ndarray) -> tuple[float, float]:
    """(theta, phi) of a direction vector, which need not be unit; raise KinematicsError if unusable."""
    try:
        x, y, z = (float(c) for c in direction)
    except (TypeError, ValueError):
        raise KinematicsError(f"direction must be 3 numbers, got {direction!r}") from None
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise KinematicsError(f"direction must be finite, got {[x, y, z]!r}")
    rxy = math.hypot(x, y)
    if rxy == 0.0 and z == 0.0:
        raise KinematicsError("direction must be non-zero, got [0, 0, 0]")
    return math.atan2(rxy, z), (math.atan2(y, x) if rxy > 0.0 else 0.0)  # phi is 0 when straight
