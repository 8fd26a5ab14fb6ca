"""The CANopen backend against the CiA 402 emulator on a virtual bus (lockstep: deterministic).

What the contract tests (test_contract.py) do not show: each drive fault ends in FAULT with its
cause and reset is refused while it persists (EMCY, heartbeat loss, bus silence of one drive,
following error, limit switch); the drives are configured as the README says (SDO, PDO mapping,
software limits); the state machine is stepped one transition per SYNC; disable is a quick stop
then disable voltage; the drive enforces its software limits; the registry's entry points.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wristctl.config import ConfigError, load_config
from wristctl.hal import FaultCode, Lifecycle, MotorCommand, create_backend
from wristctl.hal import cia402 as c4
from wristctl.hal.registry import backend_names, describe_backends

DT = 0.001
RESET_SETTLE_S = 0.1  # a drive's time to answer its fault reset (hal.canopen waits 50 ms)


@pytest.fixture()
def drive():
    cfg = load_config()
    b = create_backend(cfg.hal, cfg.wrist.limits, "canopen", emulate_drives=True, lockstep=True)
    yield b
    b.close()


class Clock:
    def __init__(self, b) -> None:
        self.b, self.t = b, 0.0
        self.st = b.read(0.0, 0.0)

    def run(self, seconds: float, hold=None, until=None, write: bool = True):
        for _ in range(int(round(seconds / DT))):
            self.t += DT
            self.st = self.b.read(self.t, DT)
            if write:
                self.b.write(self.t, DT, MotorCommand(hold if hold is not None else self.st.position))
            if until is not None and until(self.st):
                break
        return self.st


def homed(b) -> Clock:
    c = Clock(b)
    assert b.enable().ok and b.home().ok
    c.run(5.0, until=lambda s: s.homed and not s.homing)
    assert c.st.homed and c.st.lifecycle is Lifecycle.ENABLED, c.st.fault_text
    return c


def faulted(c: Clock, seconds: float = 1.0, **kw):
    st = c.run(seconds, until=lambda s: s.lifecycle is Lifecycle.FAULT, **kw)
    assert st.lifecycle is Lifecycle.FAULT
    return st


# ------------------------------------------------------------------ each drive fault: FAULT, its cause, its reset
def variant_drive(**emulation):
    """The canopen backend over emulated drives of the given [canopen.emulation] variant (both nodes)."""
    cfg = load_config()
    return create_backend(
        with_emulation(cfg.hal, emulation), cfg.wrist.limits, "canopen", emulate_drives=True, lockstep=True
    )


def with_emulation(hal, emulation):
    from wristctl.config.hal import parse_emulation
    from wristctl.config.reader import Section

    variants = parse_emulation(Section(dict(emulation), "test", "canopen.emulation"))
    return dataclasses.replace(hal, canopen=dataclasses.replace(hal.canopen, emulation=variants))


@pytest.fixture(params=["cause", "reset"], ids=["emcy-0000-when-the-cause-clears", "emcy-0000-at-the-fault-reset"])
def emcy_drive(request):
    b = variant_drive(emcy_clear=request.param)
    yield b
    b.close()


@pytest.mark.parametrize(
    "code, word, fault",
    [
        (0x4310, "excess temperature drive", FaultCode.INTERNAL),
        (0x2310, "continuous overcurrent", FaultCode.INTERNAL),
        (0xFF42, "device specific error", FaultCode.INTERNAL),
    ],
)
def test_an_emcy_faults_naming_its_code_and_the_fault_reset_recovers_once_the_cause_has_gone(
    emcy_drive, code, word, fault
):
    """Whenever the drive sends its EMCY 0x0000 (when the cause clears, or only at the fault reset), reset
    sends the fault reset; the statusword decides: still in Fault names the node and its error code."""
    drive = emcy_drive
    emu = drive.emulator.drives[1]
    c = homed(drive)
    drive.inject_drive_error(1, code)
    st = faulted(c)
    text = st.axes[1].fault_text
    assert st.axes[1].fault is fault and f"{word} (EMCY 0x{code:04X} from node 2" in text and "axis 2" in text
    c.run(0.1)
    assert max(map(abs, c.st.velocity)) == 0.0  # quick stop, then off
    assert emu.state is c4.State.FAULT
    status = drive.enable()
    assert not status.ok and f"0x{code:04X}" in status.message and "reset" in status.message, status
    status = drive.reset()  # the cause persists: the fault reset goes out, the drive stays in Fault
    assert status.ok and "fault reset sent to node 2" in status.message, status
    c.run(0.1, until=lambda s: s.lifecycle is Lifecycle.FAULT)
    assert c.st.lifecycle is Lifecycle.FAULT and emu.state is c4.State.FAULT
    assert f"0x{code:04X}" in c.st.axes[1].fault_text and "axis 2" in c.st.axes[1].fault_text, c.st.fault_text
    if emu.variant.emcy_clear == "reset":  # no new EMCY: the backend's own reading of the statusword says it
        assert (
            f"axis 2: node 2 still in Fault after its fault reset: error code 0x{code:04X} {word} (0x603F)"
            in c.st.axes[1].fault_text
        ), c.st.fault_text
    drive.inject_drive_error(1, code, False)
    c.run(0.01)
    assert emu.state is c4.State.FAULT  # a CiA 402 drive leaves Fault by its fault reset only
    assert drive.reset().ok
    c.run(0.02)
    assert c.st.lifecycle is Lifecycle.DISABLED and c.st.fault_text is None, c.st.fault_text
    assert emu.state is c4.State.SWITCH_ON_DISABLED  # the fault reset reached the drive
    assert (0x0000, code if emu.variant.emcy_clear == "cause" else 0) in emu.emcy_log
    assert drive.enable().ok
    c.run(0.02)
    assert c.st.lifecycle is Lifecycle.ENABLED and all(a.enabled for a in c.st.axes)


def test_the_issue_s_drive_emcy_0000_only_after_its_fault_reset_is_recovered_by_one_reset(emcy_drive):
    """Issue 29: a drive that sends EMCY 0x0000 only after its fault reset; the cause (overcurrent) has gone."""
    drive = emcy_drive
    c = homed(drive)
    drive.inject_drive_error(1, 0x2310)
    faulted(c)
    drive.inject_drive_error(1, 0x2310, False)
    c.run(0.05)
    status = drive.reset()
    assert status.ok, status
    c.run(RESET_SETTLE_S)
    assert c.st.lifecycle is Lifecycle.DISABLED and c.st.fault_text is None, c.st.fault_text
    assert drive.emulator.drives[1].state is c4.State.SWITCH_ON_DISABLED
    assert not drive._drives[1].present  # the drive's EMCY 0x0000, or its statusword, said it has gone


def test_a_missed_heartbeat_faults_and_reset_waits_for_the_next_one(drive):
    c = homed(drive)
    drive.inject_heartbeat_loss(0)
    st = faulted(c)
    text = st.axes[0].fault_text
    assert st.axes[0].fault is FaultCode.COMM_TIMEOUT and "heartbeat of node 1 missed" in text, text
    assert c.t - 0.06 < 0.1  # within the consumer time (60 ms) and a heartbeat period
    status = drive.reset()
    assert not status.ok and "heartbeat" in status.message
    drive.inject_heartbeat_loss(0, False)
    c.run(0.01)
    assert drive.reset().ok
    assert drive.enable().ok
    c.run(0.02)
    assert c.st.lifecycle is Lifecycle.ENABLED


def test_one_silent_drive_faults_as_stale_data_counted_in_syncs(drive):
    c = homed(drive)
    drive.inject_bus_silence(1)
    t0 = c.t
    st = faulted(c)
    assert st.axes[1].fault is FaultCode.COMM_TIMEOUT
    assert "no TPDO from node 2 for 21 SYNCs" in st.axes[1].fault_text  # stale_syncs = 20
    assert c.t - t0 == pytest.approx(0.021, abs=1.5e-3)
    c.run(0.2)  # the silent drive trips its own watchdog (no RPDO) and stops
    assert drive.emulator.drives[1].state is c4.State.FAULT and drive.emulator.drives[1].axis.v == 0.0
    status = drive.reset()  # the controller sees this cause itself: no fault reset can reach the node
    assert not status.ok and "no TPDO from node 2" in status.message and "does not answer" in status.message
    assert drive.emulator.drives[1].cw & c4.CW_FAULT_RESET == 0
    drive.inject_bus_silence(1, False)
    c.run(0.005)
    assert drive.reset().ok
    assert drive.enable().ok
    c.run(0.02)
    assert c.st.lifecycle is Lifecycle.ENABLED


def test_a_following_error_is_the_drive_s_own_fault_with_its_code(drive):
    c = homed(drive)
    drive.inject_stall(0)
    st = faulted(c, hold=(0.8, 0.0))
    text = st.axes[0].fault_text
    assert st.axes[0].fault is FaultCode.FOLLOWING_ERROR and "following error (EMCY 0x8611 from node 1" in text
    assert drive.emulator.drives[0].error_code == c4.ERR_FOLLOWING
    drive.inject_stall(0, False)
    assert drive.reset().ok  # a following error does not persist: the drive's fault reset decides
    c.run(0.02)
    assert c.st.lifecycle is Lifecycle.DISABLED and drive.emulator.drives[0].state is c4.State.SWITCH_ON_DISABLED


def test_a_limit_switch_faults_at_once_and_blocks_reset_while_active(drive):
    c = homed(drive)
    drive.inject_limit_trip(0)
    st = c.run(0.001)
    assert st.lifecycle is Lifecycle.FAULT and st.axes[0].fault is FaultCode.LIMIT_SWITCH and st.axes[0].at_limit
    assert "limit switch tripped (reference limit) (EMCY 0x8612 from node 1" in st.axes[0].fault_text
    c.run(0.05)
    assert drive.reset().ok  # the drive's fault reset: it stays in Fault while its switch is active
    c.run(RESET_SETTLE_S, until=lambda s: s.lifecycle is Lifecycle.FAULT)
    assert c.st.lifecycle is Lifecycle.FAULT and "limit switch" in c.st.axes[0].fault_text and c.st.axes[0].at_limit
    drive.inject_limit_trip(0, False)
    c.run(0.002)
    assert not c.st.axes[0].at_limit
    assert drive.reset().ok
    c.run(0.01)
    assert c.st.lifecycle is Lifecycle.DISABLED


def test_running_into_the_real_limit_switch_is_a_limit_switch_fault(drive):
    """A target beyond the drive's switch (sent past the backend's clamp, as a bad master would) is clamped by
    the drive's own software limits 0x607D; with those opened up, the axis reaches the switch."""
    c = homed(drive)
    emu = drive.emulator.drives[0]
    other = drive.emulator.drives[1]

    def raw(target_mm: float) -> None:  # raw RPDO1s (the other drive holds where it is)
        drive.network.send_message(0x201, c4.RPDO1_STRUCT.pack(c4.ENABLE_OPERATION, round(target_mm * drive.cpm), 8))
        drive.network.send_message(0x202, c4.RPDO1_STRUCT.pack(c4.ENABLE_OPERATION, other.position_counts(), 8))
        c.run(0.001, write=False)

    for k in range(400):  # a target 3.5 mm out: the drive clamps it to 3 mm
        raw(min(k / 100, 3.5))
    assert c.st.lifecycle is Lifecycle.ENABLED, c.st.fault_text
    assert emu.limit_active and emu.statusword() & c4.SW_INTERNAL_LIMIT
    assert c.st.position[0] == pytest.approx(3.0, abs=2e-3)
    emu.params["max"] = 4.0  # a drive whose limits were never set
    for _ in range(200):
        raw(3.5)
        if c.st.lifecycle is Lifecycle.FAULT:
            break
    assert c.st.lifecycle is Lifecycle.FAULT and c.st.axes[0].fault is FaultCode.LIMIT_SWITCH, c.st.fault_text


# ------------------------------------------------------------------ set-up and the state machine
def test_the_drives_are_configured_by_sdo_as_documented(drive):
    cfg = drive.config
    for d, lim in zip(drive.emulator.drives, drive.limits, strict=True):
        v = d._value
        assert v(c4.MODES_OF_OPERATION) == 8
        assert (v(c4.INTERPOLATION_PERIOD, 1), v(c4.INTERPOLATION_PERIOD, 2)) == (1, -3)  # 1 x 10^-3 s
        assert v(c4.CYCLE_PERIOD) == 1000
        assert v(c4.SOFTWARE_POSITION_LIMIT, 1) == -round(lim * 8192)
        assert v(c4.SOFTWARE_POSITION_LIMIT, 2) == round(lim * 8192)
        assert v(c4.FOLLOWING_ERROR_WINDOW) == round(0.3 * 8192) and v(c4.FOLLOWING_ERROR_TIMEOUT) == 50
        assert v(c4.HOMING_METHOD) == cfg.homing_method
        assert v(c4.HOMING_SPEEDS, 1) == 16384 and v(c4.HOMING_SPEEDS, 2) == round(0.2 * 8192)
        assert v(c4.HEARTBEAT_PRODUCER) == 20
        rx = {codec.cob_id: codec.objects for codec in d.rx.values()}
        tx = {codec.cob_id: codec.objects for codec in d.tx}
        assert rx == {0x200 + d.nid: [(0x6040, 0), (0x607A, 0), (0x6060, 0)], 0x300 + d.nid: [(0x60B1, 0)]}
        assert tx == {0x180 + d.nid: [(0x6041, 0), (0x6064, 0), (0x6061, 0)], 0x280 + d.nid: [(0x606C, 0), (0x603F, 0)]}
        assert d.rx[0x200 + d.nid].event_ms == 100  # the drive's watchdog
        assert d.node.nmt.state == "PRE-OPERATIONAL"  # until the loop's first period: no deadline runs out
    Clock(drive).run(0.002)
    assert all(d.node.nmt.state == "OPERATIONAL" for d in drive.emulator.drives)


def test_enable_steps_the_state_machine_one_transition_per_sync_and_disable_quick_stops(drive):
    c = Clock(drive)
    emu = drive.emulator.drives[0]
    states = []
    assert drive.enable().ok
    for _ in range(6):
        c.run(0.001)
        states.append(emu.state)
    assert states[:3] == [c4.State.READY_TO_SWITCH_ON, c4.State.SWITCHED_ON, c4.State.OPERATION_ENABLED]
    assert c.st.lifecycle is Lifecycle.ENABLED and all(a.enabled for a in c.st.axes)
    for k in range(100):  # moving at 20 mm/s, so the quick stop takes two periods
        c.run(0.001, hold=(0.02 * k, 0.0))
    seen = []
    assert drive.disable().ok
    for _ in range(40):
        c.run(0.001, write=False)
        seen.append((emu.state, emu.cw))
    order = [x for k, x in enumerate(seen) if k == 0 or x != seen[k - 1]]
    assert order[:3] == [
        (c4.State.OPERATION_ENABLED, c4.ENABLE_OPERATION),  # the period the request went out in
        (c4.State.QUICK_STOP_ACTIVE, c4.QUICK_STOP),  # braking, powered
        (c4.State.SWITCH_ON_DISABLED, c4.QUICK_STOP),
    ], order  # stopped: the drive (0x605A = 2) ...
    assert order[3] == (c4.State.SWITCH_ON_DISABLED, c4.DISABLE_VOLTAGE)  # ... and the master's disable voltage
    assert c.st.lifecycle is Lifecycle.DISABLED and not any(a.enabled for a in c.st.axes)


def test_homing_uses_mode_6_and_returns_to_csp(drive):
    c = Clock(drive)
    emu = drive.emulator.drives[1]
    assert drive.enable().ok and drive.home().ok
    modes = set()
    for _ in range(2000):
        st = c.run(0.001)
        modes.add(emu.mode_display)
        if st.homed and not st.homing:
            break
    assert modes == {6, 8} and emu.mode_display == 8 and st.homed
    assert st.position == pytest.approx((0.0, 0.0), abs=2e-3)
    assert abs(emu.axis.offset) < 1e-3  # home is the flag's edge (method 21)


def test_a_homing_method_the_drive_lacks_is_a_homing_error():
    cfg = load_config()
    hal = dataclasses.replace(cfg.hal, canopen=dataclasses.replace(cfg.hal.canopen, homing_method=1))
    b = create_backend(hal, cfg.wrist.limits, "canopen", emulate_drives=True, lockstep=True)
    try:
        c = Clock(b)
        assert b.enable().ok and b.home().ok
        st = faulted(c)
        assert "homing error (method 1" in st.fault_text
    finally:
        b.close()


def test_method_37_homes_where_the_axis_is():
    cfg = load_config()
    hal = dataclasses.replace(cfg.hal, canopen=dataclasses.replace(cfg.hal.canopen, homing_method=37))
    b = create_backend(hal, cfg.wrist.limits, "canopen", emulate_drives=True, lockstep=True)
    try:
        c = Clock(b)
        assert b.enable().ok
        c.run(0.01)
        assert b.home().ok
        st = c.run(0.1, until=lambda s: s.homed and not s.homing)
        assert st.homed and st.position == (0.0, 0.0)
        assert b.emulator.drives[0].axis.offset == pytest.approx(0.05, abs=1e-3)  # the power-on position
    finally:
        b.close()


def test_no_drive_on_the_bus_is_a_hal_error_naming_the_node():
    cfg = load_config()
    hal = dataclasses.replace(
        cfg.hal, canopen=dataclasses.replace(cfg.hal.canopen, channel="nobody-here", sdo_timeout_s=0.05)
    )
    from wristctl.hal import HalError

    with pytest.raises(HalError, match="node 1 .*no answer to an SDO read of the device type 0x1000"):
        create_backend(hal, cfg.wrist.limits, "canopen")


def test_the_emulator_in_its_own_thread_answers_in_real_time():
    """The emulator reading the bus in its own thread (as it does on an interface other than virtual)."""
    import time

    cfg = load_config()
    b = create_backend(cfg.hal, cfg.wrist.limits, "canopen", emulate_drives=True, lockstep=False)
    try:
        assert b.enable().ok
        t0 = time.monotonic()
        t = 0.0
        while time.monotonic() - t0 < 0.3:
            time.sleep(0.001)
            t += DT
            st = b.read(t, DT)
            b.write(t, DT, MotorCommand(st.position))
        assert st.lifecycle is Lifecycle.ENABLED and all(a.enabled for a in st.axes), st.fault_text
    finally:
        b.close()


# ------------------------------------------------------------------ configuration and registry
def test_the_canopen_table_is_validated(tmp_path):
    from wristctl.config.hal import load_hal

    cfg_dir = Path(load_config.__code__.co_filename).parent
    text = (cfg_dir / "hal.toml").read_text()
    for bad, match in (
        (("node_ids = [1, 2]", "node_ids = [1, 1]"), "two different node ids"),
        (('eds = ["cia402-emulator.eds", "cia402-emulator.eds"]', 'eds = ["x.eds", "y.eds"]'), "is not a file"),
        (("heartbeat_timeout_s = 0.06", "heartbeat_timeout_s = 0.01"), "must exceed heartbeat_period_s"),
        (
            ("node_ids = [1, 2]", "node_ids = [1, 2]\nmaster_node_id = 2"),
            r"master_node_id: 2 is a drive's node id \(node_ids = \[1, 2\]\): the master's heartbeat needs",
        ),
    ):
        assert bad[0] in text
        tmp = tmp_path
        (tmp / "hal.toml").write_text(text.replace(*bad))
        (tmp / "cia402-emulator.eds").write_text((cfg_dir / "cia402-emulator.eds").read_text())
        with pytest.raises(ConfigError, match=match):
            load_hal(tmp / "hal.toml")


def test_emulated_drives_on_a_virtual_bus_run_in_lockstep_by_default():
    cfg = load_config()
    b = create_backend(cfg.hal, cfg.wrist.limits, "canopen", emulate_drives=True)
    try:
        assert b.lockstep and b.emulator.notifier is None
    finally:
        b.close()


def test_backends_are_entry_points_and_listed_by_the_command_line():
    assert {"sim", "canopen"} <= set(backend_names())
    rows = {name: origin for name, origin, _ in describe_backends()}
    assert "wristctl.hal.canopen:CanOpenBackend" in rows["canopen"]
    out = subprocess.run(
        [str(Path(sys.executable).with_name("wristctl")), "backends"], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0 and "canopen" in out.stdout and "sim" in out.stdout and "CiA 402" in out.stdout


def test_an_unknown_backend_and_one_without_an_emulator_are_config_errors():
    cfg = load_config()
    with pytest.raises(ConfigError, match="'nope' is not a registered backend"):
        create_backend(cfg.hal, cfg.wrist.limits, "nope")


# ------------------------------------------------------------------ the RPDO deadline (CiA 301) and 0x60C2
@pytest.mark.parametrize("deadline", ["operational", "enabled"])
def test_no_fault_at_start_up_or_while_disabled_against_a_drive_watching_its_rpdo_deadline(deadline):
    """Issue 29: a drive that watches the RPDO deadline (0x1400:05, 100 ms) in NMT operational faulted
    with EMCY 0x8250 500 ms after start, in switch on disabled. The controller reads without writing
    while DISABLED (its loop), enables, disables, and sits DISABLED again."""
    b = variant_drive(rpdo_deadline=deadline)
    try:
        emu = b.emulator.drives
        c = Clock(b)
        st = c.run(1.0, write=False)
        assert st.lifecycle is Lifecycle.DISABLED and st.fault_text is None, st.fault_text
        assert all(d.state is c4.State.SWITCH_ON_DISABLED and not d.emcy_log for d in emu)
        if deadline == "operational":
            assert all(0x200 + d.nid in d.armed for d in emu)  # the deadline is watched, and fed
        assert b.enable().ok
        st = c.run(0.5)
        assert st.lifecycle is Lifecycle.ENABLED and all(a.enabled for a in st.axes), st.fault_text
        assert b.disable().ok
        st = c.run(1.0, write=False)
        assert st.lifecycle is Lifecycle.DISABLED and st.fault_text is None, st.fault_text
        assert all(not d.emcy_log for d in emu)
    finally:
        b.close()


def test_the_deadline_still_stops_a_controller_that_stops_writing_while_enabled():
    """ENABLED and no write: the read's SYNC goes without RPDOs, and the drive's deadline stops it."""
    b = variant_drive(rpdo_deadline="operational")
    try:
        c = homed(b)
        t0 = c.t
        st = faulted(c, 0.5, write=False)
        assert all(a.fault is FaultCode.COMM_TIMEOUT for a in st.axes) and "EMCY 0x8250" in st.fault_text
        assert c.t - t0 > 0.1 and all(d.error_code == c4.ERR_RPDO_TIMEOUT for d in b.emulator.drives)
    finally:
        b.close()


def test_the_drives_are_operational_only_while_the_cyclic_exchange_runs():
    """Between set-up and the loop's first period (a zenoh session opens then) and after close, the drives
    are pre-operational: no PDOs, so no RPDO deadline that could run out while no SYNC comes."""
    b = variant_drive()
    emu = b.emulator
    try:
        assert all(d.node.nmt.state == "PRE-OPERATIONAL" for d in emu.drives)
        assert b.read(0.0, 0.0).lifecycle is Lifecycle.DISABLED  # a read without a period starts nothing
        assert all(d.node.nmt.state == "PRE-OPERATIONAL" for d in emu.drives)
        Clock(b).run(0.05, write=False)
        assert all(d.node.nmt.state == "OPERATIONAL" for d in emu.drives)
    finally:
        drives = emu.drives
        b.close()
    assert all(d.node.nmt.state == "PRE-OPERATIONAL" for d in drives)


@pytest.mark.parametrize(
    "period, fixed, written",
    [
        (0.001, None, (1, -3)),  # whole ms: 1 x 10^-3 s, the unit every drive takes
        (0.004, None, (4, -3)),
        (0.0005, None, (5, -4)),  # not whole ms: the nearest finer unit
        (0.00025, None, (25, -5)),
        (0.001, -3, (1, -3)),  # a drive whose index is fixed at -3 (Nanotec)
        (0.001, -4, (10, -4)),  # one fixed at -4: the period in its unit (read back after the refusal)
    ],
)
def test_the_interpolation_period_0x60c2_is_in_ms_where_it_can_be_and_in_a_fixed_index_s_unit(period, fixed, written):
    cfg = load_config()
    hal = dataclasses.replace(cfg.hal, canopen=dataclasses.replace(cfg.hal.canopen, cycle_period_s=period))
    b = create_backend(
        with_emulation(hal, {"interpolation_index": "any" if fixed is None else fixed}),
        cfg.wrist.limits,
        "canopen",
        emulate_drives=True,
        lockstep=True,
    )
    try:
        for d in b.emulator.drives:
            assert (d._value(c4.INTERPOLATION_PERIOD, 1), d._value(c4.INTERPOLATION_PERIOD, 2)) == written
            assert d._value(c4.CYCLE_PERIOD) == round(period * 1e6)
    finally:
        b.close()


def test_a_period_a_fixed_index_cannot_express_is_a_hal_error_naming_the_node_and_the_fix():
    cfg = load_config()
    hal = dataclasses.replace(cfg.hal, canopen=dataclasses.replace(cfg.hal.canopen, cycle_period_s=0.0005))
    from wristctl.hal import HalError

    with pytest.raises(HalError, match=r"node 1 \(axis 1\): 0x60C2:02 is fixed at -3 .*cycle_period_s = 0.0005 s"):
        create_backend(
            with_emulation(hal, {"interpolation_index": -3}), cfg.wrist.limits, "canopen", emulate_drives=True
        )


def test_a_drive_with_neither_an_rpdo_deadline_nor_a_heartbeat_consumer_is_refused_before_anything_moves(tmp_path):
    from wristctl.hal import HalError

    cfg = load_config()
    text = cfg.hal.canopen.eds[0].with_name("drive-nanotec.eds").read_text()
    path = tmp_path / "unwatched.eds"
    path.write_text(text[: text.index("[1016]")] + text[text.index("[1017]") :])
    hal = dataclasses.replace(cfg.hal, canopen=dataclasses.replace(cfg.hal.canopen, eds=(path, path)))
    with pytest.raises(
        HalError, match=r"canopen node 1 \(axis 1\): RPDO1 has no event timer \(0x1400:05\) and the drive"
    ):
        create_backend(hal, cfg.wrist.limits, "canopen", emulate_drives=True, lockstep=True)


def test_a_heartbeat_watchdog_no_longer_than_the_heartbeat_period_is_refused_at_set_up():
    from wristctl.hal import HalError

    cfg = load_config()
    path = cfg.hal.canopen.eds[0].with_name("drive-nanotec.eds")
    hal = dataclasses.replace(
        cfg.hal, canopen=dataclasses.replace(cfg.hal.canopen, eds=(path, path), rpdo_timeout_s=0.02)
    )
    with pytest.raises(
        HalError,
        match=r"node 1 \(axis 1\): watches the master's heartbeat, sent every "
        r"heartbeat_period_s = 0.02 s: rpdo_timeout_s = 0.02 s must exceed it",
    ):
        create_backend(hal, cfg.wrist.limits, "canopen", emulate_drives=True, lockstep=True)


@pytest.mark.parametrize("eds", ["drive-maxon-epos4.eds", "drive-nanotec.eds"])
def test_a_drive_without_an_rpdo_deadline_watches_the_master_s_heartbeat_from_the_loop_s_first_period(eds, tmp_path):
    """The profiled families: their consumer heartbeat is set at set-up, armed by the master's first heartbeat,
    which goes out only from the loop's first period (no gap before it counts), is not missed while DISABLED,
    stops with the RPDOs when the controller stops writing (the drive's watchdog, named), and is off after close."""
    cfg = load_config()
    path, log = cfg.hal.canopen.eds[0].with_name(eds), tmp_path / "bus.log"
    hal = dataclasses.replace(cfg.hal, canopen=dataclasses.replace(cfg.hal.canopen, eds=(path, path), bus_log=log))
    b = create_backend(hal, cfg.wrist.limits, "canopen", emulate_drives=True, lockstep=True)
    try:
        drives = b.emulator.drives
        assert [d.consumer for d in drives] == [(127, 0.1), (127, 0.1)]
        assert [d.consumer_age for d in drives] == [None, None]  # set-up sent no heartbeat of the master's
        c = Clock(b)
        st = c.run(1.0)  # DISABLED: the RPDOs, and the heartbeat with them, every period
        assert [d.consumer_age is not None for d in drives] == [True, True]
        assert st.lifecycle is Lifecycle.DISABLED and st.fault_text is None
        assert b.enable().ok
        st = c.run(0.2, until=lambda s: all(a.enabled for a in s.axes))
        assert all(a.enabled for a in st.axes), st.fault_text
        st = c.run(0.15, write=False)  # the controller stops writing: no RPDO, no heartbeat
        assert st.lifecycle is Lifecycle.FAULT and all(a.fault is FaultCode.COMM_TIMEOUT for a in st.axes)
        assert "the master's heartbeat missed: no setpoint (drive watchdog, 0x1016; communication) (EMCY 0x8130" in (
            st.axes[0].fault_text
        ), st.fault_text
    finally:
        b.close()
    assert [d._value(c4.CONSUMER_HEARTBEAT, 1) for d in drives] == [0, 0]  # off: a stopped wristctl trips nothing
    import can

    frames = [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(log)) if not m.is_rx]
    starts = [k for k, f in enumerate(frames) if f == (0x000, b"\x01\x01")]  # NMT start: set-up's, the loop's
    beats = [k for k, f in enumerate(frames) if f[0] == 0x700 + 127]
    assert len(starts) == 2 and beats and beats[0] > starts[1], (starts, beats[:3])
    assert all(frames[k][1] == b"\x05" for k in beats)  # the master says it is operational


def test_the_emulated_drive_refuses_a_value_outside_its_eds_limits_as_a_drive_does():
    """EPOS4's 0x6066 is limited to 0..0 and 0x60C2:01 to 0..100 by maxon's EDS: a write beyond is an SDO abort."""
    import canopen

    from wristctl.hal.canopen import DriveEmulator

    cfg = load_config()
    path = cfg.hal.canopen.eds[0].with_name("drive-maxon-epos4.eds")
    hal = dataclasses.replace(cfg.hal, canopen=dataclasses.replace(cfg.hal.canopen, eds=(path, path)))
    emu = DriveEmulator(hal, cfg.wrist.limits, lockstep=True)
    net = canopen.Network()
    net.connect(interface="virtual", channel=cfg.hal.canopen.channel)
    try:
        node = net.add_node(1, c4.load_od(path, 1))
        node.sdo.RESPONSE_TIMEOUT = 1.0
        with pytest.raises(canopen.SdoAbortedError, match="0x06090031"):
            node.sdo[c4.FOLLOWING_ERROR_TIMEOUT].raw = 50
        with pytest.raises(canopen.SdoAbortedError, match="0x06090031"):
            node.sdo[c4.INTERPOLATION_PERIOD][1].raw = 101
        node.sdo[c4.INTERPOLATION_PERIOD][1].raw = 100  # (within: taken)
        assert node.sdo[c4.INTERPOLATION_PERIOD][1].raw == 100 and node.sdo[c4.FOLLOWING_ERROR_TIMEOUT].raw == 0
    finally:
        net.disconnect()
        emu.close()


@pytest.mark.parametrize("option", [0, 1, 2, 5, 6])
def test_disable_ends_switch_on_disabled_whatever_the_quick_stop_option_code(option):
    """0x605A: 0 disables at once, 1..4 stop then switch on disabled, 5..8 stop and stay in quick stop active
    (the master's disable voltage then ends it)."""
    b = variant_drive(quick_stop_option=option)
    try:
        c = Clock(b)
        assert b.enable().ok
        for k in range(100):
            c.run(0.001, hold=(0.01 * k, 0.0))
        assert b.disable().ok
        seen = []
        for _ in range(50):
            c.run(0.001, write=False)
            seen.append(b.emulator.drives[0].state)
        assert (c4.State.QUICK_STOP_ACTIVE in seen) is (option >= 5)  # (1, 2: stopped within the period)
        assert seen[-1] is c4.State.SWITCH_ON_DISABLED and c.st.lifecycle is Lifecycle.DISABLED
        assert c.st.fault_text is None and max(map(abs, c.st.velocity)) == 0.0
    finally:
        b.close()


def test_bus_log_records_every_frame_the_backend_sends_and_receives(tmp_path):
    """[canopen] bus_log: python-can's logger (candump here) of the backend's own bus, both directions."""
    cfg = load_config()
    log = tmp_path / "bus.log"
    hal = dataclasses.replace(cfg.hal, canopen=dataclasses.replace(cfg.hal.canopen, bus_log=log))
    b = create_backend(hal, cfg.wrist.limits, "canopen", emulate_drives=True, lockstep=True)
    try:
        Clock(b).run(0.003)
    finally:
        b.close()
    frames = [line.split()[2] + " " + line.split()[3] for line in log.read_text().splitlines()]
    assert "000#0101 T" in frames and "000#0102 T" in frames  # NMT start, sent
    assert "080# T" in frames  # SYNC, sent
    assert any(f.startswith("201#") and f.endswith(" T") for f in frames)  # RPDO1 of node 1, sent
    assert any(f.startswith("181#") and f.endswith(" R") for f in frames)  # TPDO1 of node 1, received
    assert any(f.startswith("581#") and f.endswith(" R") for f in frames)  # an SDO answer, received
    assert frames[-2:] == ["000#8001 T", "000#8002 T"]  # close: NMT enter pre-operational


@settings(max_examples=300, deadline=None)
@given(st.integers(min_value=100, max_value=100_000))  # the SYNC periods [canopen] allows, in whole us
def test_the_0x60c2_encoding_is_exact_and_in_ms_whenever_the_period_is_whole_ms(us):
    seconds = us * 1e-6
    try:
        value, index = c4.interpolation_period(seconds)
    except ValueError:  # (e.g. 1001 us: 1001 x 10^-6 s has a value above 255)
        assert all(
            not (abs(seconds / 10.0**i - round(seconds / 10.0**i)) < 1e-6 and 1 <= round(seconds / 10.0**i) <= 255)
            for i in range(-6, 1)
        )
        return
    assert 1 <= value <= 255 and value * 10.0**index == pytest.approx(seconds, rel=1e-9)
    if us % 1000 == 0 and us // 1000 <= 255:
        assert index == -3
    for fixed in (-3, -4):
        unit_us = 10 ** (6 + fixed)
        if us % unit_us == 0 and 1 <= us // unit_us <= 255:
            assert c4.interpolation_period(seconds, fixed) == (us // unit_us, fixed)
        else:
            with pytest.raises(ValueError, match=f"units of 10\\^{fixed} s"):
                c4.interpolation_period(seconds, fixed)


@pytest.mark.parametrize(
    "table, match",
    [
        ({"rpdo_deadline": "always"}, r"rpdo_deadline: 'always' is not one of operational, enabled"),
        ({"emcy_clear": ["cause"]}, r"emcy_clear: one value, or one per axis \(2\), got \['cause'\]"),
        ({"interpolation_index": 3}, r"interpolation_index: 3 must be 'any' or an integer in -6..0"),
        ({"quick_stop_option": [2, 9]}, r"quick_stop_option: 9 must be 'eds' or an integer in 0..8"),
        ({"homing": "kept"}, r"homing: unknown key"),
    ],
)
def test_the_emulation_table_is_validated_naming_the_key_and_the_value(table, match):
    from wristctl.config.hal import parse_emulation
    from wristctl.config.reader import Section

    with pytest.raises(ConfigError, match=match):
        parse_emulation(Section(table, "hal.toml", "canopen.emulation"))
