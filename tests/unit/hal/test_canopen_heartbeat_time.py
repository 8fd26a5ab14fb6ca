"""The master's heartbeat against a drive whose consumer (0x1016) counts real time, as drive firmware does.

CiA 301 gives the consumer heartbeat time in ms: a drive faults when no heartbeat of the master's came for that
long, whatever the SYNCs did. The backend counted its heartbeat period in SYNCs, so a loop that overran its period
(a loaded host: 12 ms periods for 1 ms) spaced its heartbeats 20 SYNCs = 240 ms apart, and the independent drive of
tests/support/cia402_drive.py faulted with EMCY 0x8130 one second after start, DISABLED and written to every period.
"""

from __future__ import annotations

import dataclasses
import threading

from wristctl.config import load_config
from wristctl.config.hal import parse_emulation
from wristctl.config.reader import Section
from wristctl.hal import Lifecycle, MotorCommand, create_backend

DT = 0.001
OVERRUN_S = 0.012  # each period of the loop lasts this long in real time: a loop twelve times late


def drives_counting_ms(eds: str):
    cfg = load_config()
    path = cfg.hal.canopen.eds[0].with_name(eds)
    variants = parse_emulation(Section({"heartbeat_consumer": "time"}, "test", "canopen.emulation"))
    hal = dataclasses.replace(
        cfg.hal, canopen=dataclasses.replace(cfg.hal.canopen, eds=(path, path), emulation=variants)
    )
    return create_backend(hal, cfg.wrist.limits, "canopen", emulate_drives=True, lockstep=True)


def test_a_late_loop_still_sends_its_heartbeat_within_the_drive_s_consumer_time():
    b = drives_counting_ms("drive-nanotec.eds")
    late = threading.Event()  # never set: each wait is the period's overrun
    try:
        assert [d.variant.heartbeat_consumer for d in b.emulator.drives] == ["time", "time"]
        t, st = 0.0, b.read(0.0, 0.0)
        for _ in range(40):  # 40 late periods, 0.48 s: the old backend's heartbeat was 240 ms apart
            late.wait(OVERRUN_S)
            t += DT
            st = b.read(t, DT)
            b.write(t, DT, MotorCommand(st.position))
        assert st.lifecycle is Lifecycle.DISABLED and st.fault_text is None, st.fault_text
        assert [d.consumer_age is not None for d in b.emulator.drives] == [True, True]  # heard, and watching
    finally:
        b.close()


def test_a_drive_counting_ms_still_stops_a_controller_that_stops_writing():
    """The heartbeat still goes only with the RPDOs: a loop that reads without writing while ENABLED is stopped
    by the drive's consumer, in real time."""
    b = drives_counting_ms("drive-maxon-epos4.eds")
    done = threading.Event()
    try:
        t, st = 0.0, b.read(0.0, 0.0)
        assert b.enable().ok
        for _ in range(2000):
            t += DT
            st = b.read(t, DT)
            b.write(t, DT, MotorCommand(st.position))
            if all(a.enabled for a in st.axes):
                break
        assert all(a.enabled for a in st.axes), st.fault_text
        for _ in range(400):  # reads only, each period 1 ms late: within 0.4 s the drive's 100 ms run out
            done.wait(DT)
            t += DT
            st = b.read(t, DT)
            if st.lifecycle is Lifecycle.FAULT:
                break
        assert st.lifecycle is Lifecycle.FAULT, st.fault_text
        assert "the master's heartbeat missed" in st.fault_text
    finally:
        b.close()


def test_a_drive_slow_to_become_operational_after_the_nmt_start_is_not_a_restarted_node():
    """CiA 301 bounds no time for an NMT start to take effect: a drive whose heartbeats still say pre-operational
    for 12 SYNCs after it (heartbeat every 5) is not a node that restarted, and once it has said operational, a
    heartbeat saying otherwise still faults naming it."""
    cfg = load_config()
    variants = parse_emulation(Section({"nmt_start_syncs": 12}, "test", "canopen.emulation"))
    hal = dataclasses.replace(
        cfg.hal, canopen=dataclasses.replace(cfg.hal.canopen, heartbeat_period_s=0.005, emulation=variants)
    )
    b = create_backend(hal, cfg.wrist.limits, "canopen", emulate_drives=True, lockstep=True)
    try:
        t, st = 0.0, b.read(0.0, 0.0)
        for _ in range(200):
            t += DT
            st = b.read(t, DT)
            b.write(t, DT, MotorCommand(st.position))
        assert st.lifecycle is Lifecycle.DISABLED and st.fault_text is None, st.fault_text
        b.emulator.drives[1].node.nmt._state = 127  # node 2 drops to pre-operational by itself
        for _ in range(20):
            t += DT
            st = b.read(t, DT)
            b.write(t, DT, MotorCommand(st.position))
        assert st.lifecycle is Lifecycle.FAULT
        assert "axis 2: node 2 reports NMT state PRE-OPERATIONAL" in st.fault_text, st.fault_text
    finally:
        b.close()
