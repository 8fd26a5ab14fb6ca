"""Backlash compensation: the motor crosses the dead band on each reversal, at its slew, within the limits,
and the loop of the wires' bending angle against the commanded one shrinks."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from wristctl.config import load_config
from wristctl.controller.backlash import BacklashCompensation, backlash_of
from wristctl.controller.simtime import measure_hysteresis


def test_the_offset_follows_the_direction_of_motion_at_its_slew_and_never_jumps():
    bc = BacklashCompensation(0.02, 5.0, (3.0, 3.0))
    dt = 0.001
    offsets = []
    for k in range(200):
        v = 1.0 if k < 100 else -1.0  # a reversal at 100 ms
        (p, _), vel = bc.apply((0.5, -0.5), (v, -v), dt)
        offsets.append(p - 0.5)
    o = np.array(offsets)
    assert abs(o[50] - 0.01) < 1e-12 and abs(o[-1] + 0.01) < 1e-12  # +w/2 moving up, -w/2 moving down
    assert np.abs(np.diff(o)).max() <= 5.0 * dt + 1e-12  # crossed at the slew: 4 ms for 0.02 mm
    assert np.count_nonzero((o > -0.01) & (o < 0.01)) <= 6


def test_the_compensated_setpoint_stays_within_the_joint_limits():
    bc = BacklashCompensation(0.02, 5.0, (3.0, 3.0))
    for _ in range(10):
        (p1, p2), _ = bc.apply((3.0, -3.0), (1.0, -1.0), 0.001)
    assert p1 == 3.0 and p2 == -3.0


def test_at_rest_the_last_direction_is_kept():
    bc = BacklashCompensation(0.02, 5.0, (3.0, 3.0))
    for _ in range(10):
        bc.apply((0.0, 0.0), (-1.0, 1.0), 0.001)
    (p1, p2), _ = bc.apply((0.0, 0.0), (0.0, 0.0), 0.001)
    assert (p1, p2) == (-0.01, 0.01)


def test_the_hysteresis_loop_shrinks_with_compensation():
    cfg = load_config()
    width, _ = backlash_of(cfg.hal)
    assert width == cfg.hal.sim.backlash  # hal.toml compensates the simulated drive's dead band
    off = dataclasses.replace(
        cfg,
        hal=dataclasses.replace(
            cfg.hal, tables={**cfg.hal.tables, "mechanics": {"backlash": 0.0, "backlash_slew": 5.0}}
        ),
    )
    with_, without = measure_hysteresis(cfg), measure_hysteresis(off)
    print(f"hysteresis loop area: {without['area_deg2']:.2f} deg^2 without, {with_['area_deg2']:.2f} with compensation")
    assert with_["area_deg2"] < 0.3 * without["area_deg2"], (with_, without)
    assert math.isfinite(with_["width_deg"]) and with_["width_deg"] < 0.5 * without["width_deg"]
