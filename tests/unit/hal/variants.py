"""The emulated drives' variants the contract runs against: how real drives read CiA 301 / CiA 402.

Each is a ``[canopen.emulation]`` table (config.hal.parse_emulation; docs/canopen.md). Together they
take every value of every variant at least once, some of them different on the two nodes. Two more are
the profiled drive families (config/drive-*.eds: their identity, ranges and quirks, among them RPDOs
without an event timer, so that the drives watch the master's heartbeat instead).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from wristctl.config import HalConfig
from wristctl.config.hal import parse_emulation
from wristctl.config.reader import Section

VARIANTS: dict[str, dict[str, Any]] = {
    # the standards' own reading: RPDO deadline in NMT operational, EMCY 0x0000 when the cause clears
    "cia301": {},
    # EMCY 0x0000 only at the fault reset, 0x60C2 in ms only, homing attained kept, quick stop held (6)
    "reset-clears": {
        "emcy_clear": "reset",
        "interpolation_index": -3,
        "homing_attained": "kept",
        "quick_stop_option": 6,
    },
    # the deadline watched only in operation enabled; each node its own quick stop and EMCY reading
    "enabled-only": {
        "rpdo_deadline": "enabled",
        "emcy_clear": ["cause", "reset"],
        "homing_attained": ["kept", "cleared"],
        "quick_stop_option": [0, 1],
    },
    # the profiled families' EDS files (FAMILIES), each as its vendor's EDS and manuals say it reads the standards
    "maxon-epos4": {"quick_stop_option": 6},
    "nanotec": {"interpolation_index": -3},
}
#: the variants whose drives present a profiled family's EDS (config/)
FAMILIES = {"maxon-epos4": "drive-maxon-epos4.eds", "nanotec": "drive-nanotec.eds"}


def with_variant(hal: HalConfig, name: str) -> HalConfig:
    """`hal` with its emulated drives in variant `name`."""
    assert hal.canopen is not None
    emulation = parse_emulation(Section(dict(VARIANTS[name]), "variants.py", f"{name}.emulation"))
    canopen = dataclasses.replace(hal.canopen, emulation=emulation)
    if name in FAMILIES:
        eds = hal.canopen.eds[0].with_name(FAMILIES[name])
        canopen = dataclasses.replace(canopen, eds=(eds, eds))
    return dataclasses.replace(hal, canopen=canopen)
