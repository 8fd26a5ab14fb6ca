"""Fixtures of the kinematics tests: the fitted model (from the shipped coefficients), built once per session."""

from __future__ import annotations

import pytest

from wristctl.kinematics import load_model


@pytest.fixture(scope="session")
def fitted(cfg):
    return load_model(cfg.wrist, "fitted")
