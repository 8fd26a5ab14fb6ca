"""Shared fixtures: the embedded configuration, a copy of its folder to edit, and the models built from it."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from wristctl.config import DEFAULT_DIR, load_config


def copy_config(to: Path) -> Path:
    """A copy of every data file of the embedded configuration folder (TOML, JSON5, EDS, coefficients) in `to`."""
    for f in DEFAULT_DIR.iterdir():
        if f.is_file() and f.suffix not in (".py", ".pyc"):
            shutil.copy(f, to / f.name)
    return to


@pytest.fixture()
def cfgdir(tmp_path: Path) -> Path:
    """An editable copy of the embedded configuration folder."""
    return copy_config(tmp_path)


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
