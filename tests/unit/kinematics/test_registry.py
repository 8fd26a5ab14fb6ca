"""The model registry: models by name, a model registered from outside the package, names held once."""

import pytest

from wristctl.config import load_config
from wristctl.kinematics import KinematicsError, WristModel, load_model, model_names, register_model
from wristctl.kinematics.model import constant_model


def test_the_built_in_models_are_registered_once_the_package_is_imported():
    assert model_names()[:3] == ("inconstant", "constant", "fitted")


def test_an_unknown_model_is_refused_with_its_name_and_the_choices():
    with pytest.raises(KinematicsError, match=r"unknown kinematic model 'helical'; choose one of inconstant, constant"):
        load_model(load_config().wrist, "helical")


def test_a_model_registered_from_outside_the_package_is_built_by_name():
    built: list[bool] = []

    def stiff_model(wrist, fast=True) -> WristModel:
        built.append(fast)
        return constant_model(wrist, fast=False)

    register_model("test-stiff")(stiff_model)
    model = load_model(load_config().wrist, "test-stiff", fast=True)
    assert built == [True] and model.name == "constant"
    assert "test-stiff" in model_names()
    register_model("test-stiff")(stiff_model)  # the same builder again is no second registration


def test_a_name_held_by_another_builder_is_refused_and_names_the_holder():
    with pytest.raises(KinematicsError, match=r"'constant' is already registered by .*constant_model"):
        register_model("constant")(lambda wrist, fast=True: constant_model(wrist, fast))
