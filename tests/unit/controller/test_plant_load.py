"""The twin plant's tip load (hal.toml ``[plant] tip_load``): the tracked tip gives way to it as an elastic wrist
would, and the table's bounds hold."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wristctl.config import ConfigError, load_config
from wristctl.config.hal import TIP_FORCE_MAX_N, TIP_MOMENT_MAX_NMM, PlantSettings, parse_plant
from wristctl.config.reader import Section
from wristctl.controller.plant import TwinTracker
from wristctl.kinematics.twin import Twin

WRIST = load_config().wrist


def _tip(load: tuple[float, ...], q: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    tr = TwinTracker(Twin(WRIST), background=False, plant=PlantSettings(tip_load=load))  # type: ignore[arg-type]
    s = tr.measure(q)
    assert s is not None and tr.failures == 0
    return np.asarray(s.position)


def test_a_lateral_tip_load_deflects_the_tip_along_it_and_in_proportion():
    free = _tip((0.0,) * 6)
    push = _tip((0.05, 0, 0, 0, 0, 0)) - free  # 50 mN along +x: a knife pressed sideways into tissue
    pull = _tip((-0.05, 0, 0, 0, 0, 0)) - free
    double = _tip((0.10, 0, 0, 0, 0, 0)) - free
    assert push[0] > 0.01 and pull[0] < -0.01  # it gives way the way it is pushed, by more than a tracker's noise
    assert abs(push[1]) < 1e-3 * abs(push[0])  # and not sideways: the straight wrist is symmetric
    assert math.isclose(double[0], 2 * push[0], rel_tol=0.02)  # small loads: linear elasticity
    side = _tip((0, 0.05, 0, 0, 0, 0)) - free
    assert math.isclose(side[1], push[0], rel_tol=1e-3)  # the four wires at 90 degrees: x and y alike


def test_an_axial_load_on_the_straight_wrist_barely_moves_its_tip():
    free = _tip((0.0,) * 6)
    lateral = np.linalg.norm(_tip((0.05, 0, 0, 0, 0, 0)) - free)
    axial = np.linalg.norm(_tip((0, 0, -0.05, 0, 0, 0)) - free)  # pressing straight into the tissue
    assert axial < 0.01 * lateral  # four wires in compression: what deflection alone cannot see


def test_no_load_is_the_unloaded_twin_exactly():
    direct = Twin(WRIST).solve([1.5, -2.0]).pose.position
    np.testing.assert_array_equal(_tip((0.0,) * 6, (1.5, -2.0)), direct)


def _table(**extra: object) -> dict[str, object]:
    return {
        "wire_offset": [0.0, 0.0],
        "wire_gain": [1.0, 1.0],
        "tracker_rate_hz": 40.0,
        "tracker_latency_s": 0.01,
        **extra,
    }


def test_the_table_takes_a_load_within_its_bounds_and_none_by_default():
    assert parse_plant(Section(_table(), "hal.toml", "plant")).tip_load == (0.0,) * 6
    load = [0.3, -0.2, 0.1, 1.0, 0.0, -2.0]
    assert parse_plant(Section(_table(tip_load=load), "hal.toml", "plant")).tip_load == tuple(load)


@pytest.mark.parametrize(
    ("load", "words"),
    [
        ([TIP_FORCE_MAX_N * 0.8, TIP_FORCE_MAX_N * 0.8, 0.0, 0.0, 0.0, 0.0], "a force of 1.13 N"),
        ([0.0, 0.0, 0.0, 0.0, 0.0, TIP_MOMENT_MAX_NMM * 1.5], "a moment of 15 N mm"),
    ],
)
def test_a_load_beyond_what_the_twin_was_sized_for_is_refused_with_its_value(load, words):
    with pytest.raises(ConfigError) as e:
        parse_plant(Section(_table(tip_load=load), "hal.toml", "plant"))
    assert words in str(e.value) and "plant.tip_load" in str(e.value) and repr(load) in str(e.value)


def test_a_load_of_the_wrong_shape_is_refused():
    with pytest.raises(ConfigError, match="tip_load"):
        parse_plant(Section(_table(tip_load=[0.1, 0.0, 0.0]), "hal.toml", "plant"))
