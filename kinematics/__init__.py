"""Kinematics of the parallel continuum wrist: the paper's inconstant-curvature model and the
constant-curvature baseline, formulated in CasADi. Pure: no zenoh, no hardware.

>>> from wristctl.config import load_config
>>> model = load_model(load_config().wrist, "inconstant")
>>> pose = model.forward([2.0, 0.0])          # q in mm -> Pose (mm, rad)
>>> result = model.inverse(pose.direction)    # direction -> IKResult(q, saturated, residual)

Imports run one way: `pose` (poses and angle helpers), `model` (the graph), `registry` (models by
name), then the model modules that register themselves (`fitted`), imported here so that every
built-in model is registered once the package is.
"""

from wristctl.kinematics import fitted as _fitted  # noqa: F401  # registers "fitted"
from wristctl.kinematics.errors import KinematicsError
from wristctl.kinematics.model import IKArrays, IKResult, WristModel
from wristctl.kinematics.pose import Pose, PoseArrays, angles_to_direction, direction_to_angles, quaternion
from wristctl.kinematics.registry import load_model, model_names, register_model

#: The built-in models' names (`model_names()` also lists those registered later).
MODELS = model_names()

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
    "model_names",
    "quaternion",
    "register_model",
]
