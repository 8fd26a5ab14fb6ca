"""Kinematics of the parallel continuum wrist: the paper's inconstant-curvature model and the
constant-curvature baseline, formulated in CasADi. Pure: no zenoh, no hardware.

>>> from wristctl.config import load_config
>>> model = load_model(load_config().wrist, "inconstant")
>>> pose = model.forward([2.0, 0.0])          # q in mm -> Pose (mm, rad)
>>> result = model.inverse(pose.direction)    # direction -> IKResult(q, saturated, residual)
"""

from wristctl.kinematics.errors import KinematicsError
from wristctl.kinematics.model import (
    MODELS,
    IKArrays,
    IKResult,
    Pose,
    PoseArrays,
    WristModel,
    angles_to_direction,
    direction_to_angles,
    load_model,
    quaternion,
)

__all__ = [
    "MODELS",
    "IKArrays",
    "IKResult",
    "KinematicsError",
    "Pose",
    "PoseArrays",
    "WristModel",
    "angles_to_direction",
    "direction_to_angles",
    "load_model",
    "quaternion",
]
