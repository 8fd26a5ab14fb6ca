"""Shared fixtures: the embedded configuration and the models built from it (built once per session)."""

from __future__ import annotations

import pytest

from wristctl.config import load_config
from wristctl.kinematics import load_model


@pytest.fixture(scope="session")
def cfg():
    return load_config()


@pytest.fixture(scope="session")
def inconstant(cfg):
    return load_model(cfg.wrist, "inconstant")


@pytest.fixture(scope="session")
def constant(cfg):
    return load_model(cfg.wrist, "constant")


@pytest.fixture(scope="session")
def inconstant_plain(cfg):
    return load_model(cfg.wrist, "inconstant", fast=False)
