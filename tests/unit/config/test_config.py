"""Strict validation of the configuration: every kind of bad value is named with its key path."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from wristctl.config import ConfigError, load_config


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert re.search(old, text, flags=re.M), old
    path.write_text(re.sub(old, new, text, count=1, flags=re.M))


def test_embedded_default_loads():
    c = load_config()
    assert c.wrist.geometry.l0 == 10.0
    assert c.wrist.limits.dl_max == (3.0, 3.0)
    assert len(c.wrist.coefficients.v) == 3 and len(c.wrist.coefficients.v[0]) == 6


@pytest.mark.parametrize(
    "old, new, match",
    [
        (r"^h = 0.0", "h = 0.0\nlength = 3", r"wrist.toml: geometry.length: unknown key \(value 3\)"),
        (r"^l0 = 10.0.*$", "", r"geometry.l0: missing key"),
        (r"^l0 = 10.0", "l0 = -10.0", r"geometry.l0: must be positive, got -10.0"),
        (r"^r = 1.5", "r = 0", r"geometry.r: must be positive, got 0"),
        (r"^r = 1.5", 'r = "1.5"', r"geometry.r: must be a number, got '1.5'"),
        (r"^dl_max = \[3.0, 3.0\]", "dl_max = [3.0]", r"limits.dl_max: must have 2 elements, got 1"),
        (
            r"^dl_max = \[3.0, 3.0\]",
            "dl_max = [3.5, 3.0]",
            r"limits.dl_max\[0\]: 3.5 mm is beyond the coefficient tables",
        ),
        (
            r"^dl_c = \[0.5, 1.0,",
            "dl_c = [0.5, 0.4,",
            r"coefficients.dl_c: must be strictly increasing, but \[0\] = 0.5 >= \[1\] = 0.4",
        ),
        (
            r"^    \[0.0146, 0.0318, 0.0498, 0.0721, 0.0965, 0.1260\],",
            "    [0.0146, 0.0318],",
            r"coefficients.v\[0\]: must be an array of 6 numbers",
        ),
        (r"^    \[7.200, 4.805,", "    [7.200, -4.805,", r"coefficients.k\[0\]\[1\]: must be positive, got -4.805"),
        (r"^k_degree = 4", "k_degree = 6", r"coefficients.k_degree: degree 6 needs more than 6 columns"),
        (r"^\[limits\]", "[limitz]", r"limits: missing key"),
    ],
)
def test_bad_values_name_key_and_value(cfgdir, old, new, match):
    _edit(cfgdir / "wrist.toml", old, new)
    with pytest.raises(ConfigError, match=match):
        load_config(cfgdir)


def test_malformed_toml_and_missing_file(cfgdir):
    (cfgdir / "wrist.toml").write_text("[geometry\nl0 = 1")
    with pytest.raises(ConfigError, match="wrist.toml: not valid TOML"):
        load_config(cfgdir)
    (cfgdir / "wrist.toml").unlink()
    with pytest.raises(ConfigError, match="wrist.toml: file not found"):
        load_config(cfgdir)


def test_config_is_frozen():
    c = load_config()
    with pytest.raises(AttributeError):
        c.wrist.geometry.l0 = 5.0  # type: ignore[misc]
