"""Kinematic models by name: a model module registers its builder with `register_model`, and
`load_model(wrist, name)` builds it.

The base graph (`kinematics.model`) sits below this registry and its two planar profiles are
registered here; every other model module (`kinematics.fitted`, a lab's own) imports the registry
and registers itself, so imports run one way: pose, model, registry, the models.
"""

from __future__ import annotations

from collections.abc import Callable

from wristctl.config import WristConfig
from wristctl.kinematics.errors import KinematicsError
from wristctl.kinematics.model import WristModel, constant_model, inconstant_model

#: A model's builder: (wrist, fast) -> the model, its CasADi graph built and, with fast, compiled.
ModelBuilder = Callable[[WristConfig, bool], WristModel]

_MODELS: dict[str, ModelBuilder] = {}


def register_model(name: str) -> Callable[[ModelBuilder], ModelBuilder]:
    """Decorator: make the builder available as model `name` (KinematicsError if another holds the name)."""

    def deco(builder: ModelBuilder) -> ModelBuilder:
        held = _MODELS.get(name)
        if held is not None and held is not builder:
            raise KinematicsError(
                f"kinematic model name {name!r} is already registered by {held.__module__}.{held.__qualname__}"
            )
        _MODELS[name] = builder
        return builder

    return deco


def model_names() -> tuple[str, ...]:
    """The registered model names, in the order they were registered."""
    return tuple(_MODELS)


def load_model(wrist: WristConfig, name: str = "inconstant", fast: bool = True) -> WristModel:
    """Build the kinematic model `name` for `wrist`: "inconstant" (the paper's), "constant", "fitted"
    (the series calibrated over the whole square, from `wrist.fitted_coefficients`), or any other
    registered one.

    The CasADi graph is built here, once; with `fast`, its functions are compiled to native
    code (cached across runs).
    """
    builder = _MODELS.get(name)
    if builder is None:
        raise KinematicsError(f"unknown kinematic model {name!r}; choose one of {', '.join(_MODELS)}")
    return builder(wrist, fast)


register_model("inconstant")(inconstant_model)
register_model("constant")(constant_model)
