"""A CiA 402 drive emulator: two CANopen slave nodes on a python-can bus, moving the axes of hal.physics.

Each axis is one drive: a canopen `LocalNode` whose object dictionary comes from the shipped EDS
(config/cia402-emulator.eds), so the master configures it by SDO as it would a vendor's drive
(PDO mapping, interpolation period, following-error window, software limits, homing, heartbeat).
Each drive implements the CiA 402 power state machine (stepped by the controlword), cyclic
synchronous position (mode 8) and homing (mode 6, methods 21 and 37), the heartbeat producer,
EMCY messages, RPDO deadline monitoring (its watchdog) and the following-error window. The axis
it moves is a `hal.physics.AxisModel`, the simulated drive's own physics (hal.sim), with the
[sim] table's parameters; its encoder must be the one [canopen] counts in.

Timing. The emulator has no clock of its own: each SYNC it receives advances every drive by one
interpolation period (0x60C2, which the master sets to its SYNC period): the drive applies the
newest RPDO, integrates its axis over the period, checks its faults, sends its heartbeat when
its emulated time says so, and answers with its TPDOs. Time on the bus is therefore counted in
SYNCs, by both sides: the emulated drives' physics, heartbeats and watchdog here, the master's
stale-data and heartbeat-consumer monitoring in hal.canopen. A master that sends one SYNC per
control period (hal.canopen does, from read or write) sees the same physics at any speed: the
contract tests run faster than real time, `wristctl run` in real time. A late SYNC stretches
the emulated time instead of letting it run on (a real drive's clock would not wait).

Two ways to receive, chosen at construction:

- ``lockstep=True`` (a virtual bus only): every frame sent on the bus is handled at once, in the
  sender's thread (the emulator's bus stands in a receive queue that dispatches instead of
  queueing). A SYNC's TPDOs are thus on the master's queue when its `send` returns:
  deterministic. The tests use it, and so does `wristctl run --emulate-drives` on a virtual bus:
  the drives' work is done in the control loop's thread, as it sends.
- ``lockstep=False``: the emulator reads its bus in its own thread (a python-can Notifier), like
  a device on a real bus (on a vcan, say); frames cross between threads. In one Python process
  that thread contends with the loop for the interpreter: on a loaded machine it was starved
  for more than `stale_syncs` SYNCs, which the master rightly reports as a dead drive.

In a process of its own (`wristctl emulate-drives`, `serve`): the drives on a bus that crosses
processes (python-can's ``udp_multicast`` on this host, or socketcan on a vcan), answering in
real time in their own thread, as a device on a real bus would; the controller then drives them
as it would real ones (`wristctl run --backend canopen`, no --emulate-drives), and its loop pays
the backend's share of the bus work only. A virtual bus lives inside one process and is refused.

Variants ([canopen.emulation], config.hal.DriveVariant, per node; docs/canopen.md): where real
drives read CiA 301 / CiA 402 differently, each drive reads them as its variant says: the RPDO
deadline watched in NMT operational from the first RPDO (CiA 301) or only in operation enabled;
EMCY 0x0000 when the cause clears or only at the fault reset (then a failed fault reset sends no
new EMCY: the statusword stays Fault); 0x60C2:02 taking any index or fixed at one (another is
refused with SDO abort 0x06090030; a value outside its EDS's LowLimit..HighLimit is refused as a drive
refuses it, 0x06090031 or 0x06090032); homing attained cleared at a homing's start or the previous
one's bits 12 and 10 kept for 10 SYNCs before the search begins; 0x605A at power-on (0 disables
at once). Every EMCY sent is kept in `EmulatedDrive.emcy_log` for the tests. The EDS is a variant
too (config/drive-*.eds, the profiled families'): a drive whose RPDOs have no event timer and that
consumes a heartbeat (0x1016:01) watches its producer from the first heartbeat heard, as CiA 301
says, and on a miss sends EMCY 0x8130 and does what its 0x6007 says (1 fault, 2 disable voltage,
3 quick stop, 0 nothing more); one without 0x6007 faults (Nanotec's EDS has none: a real one does
what its error behaviour 0x1029 says).

Fault injection (the `FaultInjectable` protocol, plus a few CANopen ones): a stall, an encoder
loss, a limit switch, bus silence (all drives, or one), a lost heartbeat, and any EMCY code.
A level-sensitive cause (encoder, limit switch, an injected error) sends its EMCY the moment it
appears, from the injecting thread (a drive's inputs are interrupt-driven) and an EMCY 0x0000
naming the code (manufacturer bytes 0-1) when it is gone. Bus silence cuts a drive off: it
hears nothing but keeps counting the SYNCs on the wire as its clock (its watchdog then trips),
sends nothing, and sends its overdue heartbeat as soon as the bus is back.
"""

from __future__ import annotations

import logging
import os
import queue
import random
import struct
import threading
import time
from collections.abc import Callable
from typing import Any

import can
import canopen
from can.interfaces import virtual

from wristctl.config import HalConfig, JointLimits
from wristctl.config.hal import CanOpenConfig, DriveVariant
from wristctl.hal import cia402 as c4
from wristctl.hal.canopen.bus import NMT_OPERATIONAL, NMT_PRE_OPERATIONAL, LightVirtualBus, open_bus
from wristctl.hal.checks import axis_arg, on_arg
from wristctl.hal.interface import HalError
from wristctl.hal.physics import SEARCH, AxisModel

log = logging.getLogger("wristctl.hal.canopen.emulator")

_STRUCTS = {
    canopen.objectdictionary.INTEGER8: "b",
    canopen.objectdictionary.UNSIGNED8: "B",
    canopen.objectdictionary.INTEGER16: "h",
    canopen.objectdictionary.UNSIGNED16: "H",
    canopen.objectdictionary.INTEGER32: "i",
    canopen.objectdictionary.UNSIGNED32: "I",
}
_HOMING_METHODS = (21, 35, 37)
_EMCY_REGISTER = 0x01
_KEPT_SYNCS = 10  # homing_attained = "kept": the previous homing's bit 12 is reported this many SYNCs into the next
_ABORT_VALUE_RANGE = 0x06090030  # SDO abort: value range of parameter exceeded
_ABORT_VALUE_HIGH, _ABORT_VALUE_LOW = 0x06090031, 0x06090032  # ... value too high, value too low


class _Dispatch:
    """Stands in for a virtual bus's receive queue: a frame put is handled at once, in the sender's thread."""

    def __init__(self, handle: Callable[[can.Message], None]) -> None:
        self.handle = handle

    def put(self, msg: can.Message, block: bool = True, timeout: float | None = None) -> None:
        self.handle(msg)

    def get(self, block: bool = True, timeout: float | None = None) -> can.Message:
        raise queue.Empty


class _Codec:
    """One PDO as this drive's object dictionary maps it: its COB-ID and a struct of its objects."""

    def __init__(self, cob_id: int, trans_type: int, event_ms: int, objects: list[tuple[int, int]], fmt: str):
        self.cob_id = cob_id
        self.trans_type = trans_type
        self.event_ms = event_ms
        self.objects = objects
        self.struct = struct.Struct("<" + fmt)
        self.count = 0


class EmulatedDrive:
    """One CiA 402 drive: a canopen LocalNode, its state machine, and one axis of hal.physics."""

    def __init__(
        self,
        emu: DriveEmulator,
        index: int,
        node_id: int,
        od: Any,
        axis: AxisModel,
        switch: float,
        variant: DriveVariant | None = None,
    ) -> None:
        self.emu = emu
        self.i = index
        self.variant = variant or DriveVariant()
        self.node = canopen.LocalNode(node_id, od)
        # the heartbeat is produced here, on the SYNC-counted clock, not by canopen's timer thread
        self.nid = node_id
        self.node._write_callbacks.remove(self.node.nmt.on_write)
        self.node.add_write_callback(self._on_write)  # type: ignore[no-untyped-call]
        self.node.add_read_callback(self._on_read)  # type: ignore[no-untyped-call]
        self.axis = axis
        self.switch_at = switch
        self.state = c4.State.SWITCH_ON_DISABLED
        self.cw = 0
        self.prev_cw = 0
        self.target = 0
        self.velocity_offset = 0
        self.mode = c4.MODE_CSP
        self.mode_display = c4.MODE_CSP
        self.error_code = 0
        self.conditions: dict[int, str] = {}  # present level-sensitive causes: code -> what
        self.injected: dict[int, bool] = {}  # injected error codes that are on
        self.homing_attained = False
        self.homing_error = False
        self.homing_started = False
        self.limit_active = False
        self.hb_elapsed = 0.0
        self.hb_due = False
        self.rpdo_age: dict[int, float] = {}
        self.silent = False
        self.no_heartbeat = False
        self.dirty = True
        self.rx: dict[int, _Codec] = {}
        self.tx: list[_Codec] = []
        self.params: dict[str, float] = {}
        self.armed: set[int] = set()  # RPDOs whose deadline is watched (rpdo_deadline "operational": since their first)
        self.unacked: set[int] = set()  # emcy_clear "reset": causes gone, their EMCY 0x0000 owed at the fault reset
        self.events: set[int] = set()  # event errors (RPDO timeout, following error) since the last fault reset
        self._attained_before = False
        self.kept_syncs = 0  # homing_attained "kept": SYNCs the previous homing's bit 12 is still reported
        self.emcy_log: list[tuple[int, int]] = []  # (code, cleared) of each EMCY sent, for the tests
        self.consumer: tuple[int, float] | None = None  # 0x1016:01: (producer node id, time s) watched, if set
        self.consumer_age: float | None = None  # since the producer's last heartbeat (None: not yet heard)
        self._heard_at = 0.0  # monotonic time of its last heartbeat (the "time" variant's clock)
        self.starting = 0  # SYNCs until an NMT start takes effect (the nmt_start_syncs variant)
        v = self.variant
        if v.interpolation_index is not None:
            self.node.set_data(c4.INTERPOLATION_PERIOD, 2, struct.pack("<b", v.interpolation_index))
        if v.quick_stop_option is not None:
            self.node.set_data(c4.QUICK_STOP_OPTION, 0, struct.pack("<h", v.quick_stop_option))

    # ------------------------------------------------------------ object dictionary
    def _value(self, index: int, sub: int = 0) -> int:
        obj = self.node.object_dictionary[index]
        if not isinstance(obj, canopen.objectdictionary.ODVariable):
            obj = obj[sub]
        return int(obj.decode_raw(self.node.get_data(index, sub)))

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        if od.min is not None or od.max is not None:  # the EDS's LowLimit / HighLimit, as a drive enforces them
            value = od.decode_raw(bytes(data))
            if od.max is not None and value > od.max:
                raise canopen.SdoAbortedError(_ABORT_VALUE_HIGH)
            if od.min is not None and value < od.min:
                raise canopen.SdoAbortedError(_ABORT_VALUE_LOW)
        fixed = self.variant.interpolation_index
        index_written = index == c4.INTERPOLATION_PERIOD and subindex == 2
        if index_written and fixed is not None and struct.unpack("<b", bytes(data)[:1])[0] != fixed:
            raise canopen.SdoAbortedError(_ABORT_VALUE_RANGE)  # this drive's unit is 10^fixed s, no other
        self.dirty = True

    def _on_read(self, index: int, subindex: int, od: Any) -> int | None:
        live: dict[int, Callable[[], int]] = {
            c4.STATUSWORD: self.statusword,
            c4.POSITION_ACTUAL: self.position_counts,
            c4.VELOCITY_ACTUAL: self.velocity_counts,
            c4.ERROR_CODE: lambda: self.error_code,
            c4.MODES_DISPLAY: lambda: self.mode_display,
            c4.DIGITAL_INPUTS: self.digital_inputs,
            c4.ERROR_REGISTER: self.error_register,
        }
        f = live.get(index)
        return f() if f is not None else None

    def reload(self) -> None:
        """Take the master's configuration from the object dictionary (after its SDO writes)."""
        self.dirty = False
        cpm = self.emu.cpm
        value, index = self._value(c4.INTERPOLATION_PERIOD, 1), self._value(c4.INTERPOLATION_PERIOD, 2)
        self.params = {
            "period": value * 10.0**index,
            "fe_window": self._value(c4.FOLLOWING_ERROR_WINDOW) / cpm,
            "fe_time": self._value(c4.FOLLOWING_ERROR_TIMEOUT) / 1000.0,
            "min": self._value(c4.SOFTWARE_POSITION_LIMIT, 1) / cpm,
            "max": self._value(c4.SOFTWARE_POSITION_LIMIT, 2) / cpm,
            "heartbeat": self._value(c4.HEARTBEAT_PRODUCER) / 1000.0,
            "quick_stop_option": self._value(c4.QUICK_STOP_OPTION),
            "method": self._value(c4.HOMING_METHOD),
        }
        self.axis.search_speed = self._value(c4.HOMING_SPEEDS, 1) / cpm
        self.axis.latch_speed = self._value(c4.HOMING_SPEEDS, 2) / cpm
        self.axis.brake_acc = min(self._value(c4.HOMING_ACCELERATION) / cpm, self.axis.c.max_acceleration)
        for cob in self.rx:
            self.emu.network.unsubscribe(cob, self._on_rpdo)
        self.rx, self.tx = {}, []
        for com, mapping, out in ((0x1400, 0x1600, False), (0x1800, 0x1A00, True)):
            for n in range(512):
                if com + n not in self.node.object_dictionary:
                    break
                cob = self._value(com + n, 1)
                if cob & (1 << 31):
                    continue
                objects, fmt = [], ""
                for k in range(1, self._value(mapping + n, 0) + 1):
                    entry = self._value(mapping + n, k)
                    idx, sub = entry >> 16, (entry >> 8) & 0xFF
                    obj = self.node.object_dictionary[idx]
                    if not isinstance(obj, canopen.objectdictionary.ODVariable):
                        obj = obj[sub]
                    objects.append((idx, sub))
                    if obj.data_type not in _STRUCTS:
                        raise HalError(f"node {self.nid}: 0x{idx:04X}:{sub:02X} cannot be mapped here")
                    fmt += _STRUCTS[obj.data_type]
                record: Any = self.node.object_dictionary[com + n]
                event = self._value(com + n, 5) if 5 in record else 0
                codec = _Codec(cob & 0x7FF, self._value(com + n, 2), event, objects, fmt)
                if out:
                    self.tx.append(codec)
                else:
                    self.rx[codec.cob_id] = codec
                    self.rpdo_age[codec.cob_id] = 0.0
        self.armed &= set(self.rx)
        if self.consumer is not None:
            self.emu.network.unsubscribe(0x700 + self.consumer[0], self._on_heartbeat)
        self.consumer, self.consumer_age = None, None
        watched = self.node.object_dictionary.get(c4.CONSUMER_HEARTBEAT)
        if watched is not None and 1 in watched:
            entry = self._value(c4.CONSUMER_HEARTBEAT, 1)
            producer, ms = (entry >> 16) & 0x7F, entry & 0xFFFF
            if producer and ms:  # CiA 301: watched from the producer's first heartbeat
                self.consumer = (producer, ms / 1000.0)
                self.emu.network.subscribe(0x700 + producer, self._on_heartbeat)
        for cob in self.rx:
            self.emu.network.subscribe(cob, self._on_rpdo)

    # ------------------------------------------------------------ the bus
    def _on_rpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.silent or self.node.nmt._state != NMT_OPERATIONAL:
            return
        codec = self.rx.get(can_id)
        if codec is None or len(data) != codec.struct.size:
            return
        self.rpdo_age[can_id] = 0.0
        self.armed.add(can_id)  # CiA 301: the deadline is watched from the first RPDO received
        for (idx, _sub), v in zip(codec.objects, codec.struct.unpack(data), strict=True):
            if idx == c4.CONTROLWORD:
                self.cw = v
            elif idx == c4.TARGET_POSITION:
                self.target = v
            elif idx == c4.VELOCITY_OFFSET:
                self.velocity_offset = v
            elif idx == c4.MODES_OF_OPERATION:
                self.mode = v

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """The variant of a drive slow to start: still pre-operational for nmt_start_syncs SYNCs."""
        if self.variant.nmt_start_syncs and len(data) >= 2 and data[0] == 0x01 and data[1] in (0, self.nid):
            self.starting = self.variant.nmt_start_syncs
            self.node.nmt._state = NMT_PRE_OPERATIONAL

    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if not self.silent:
            self.consumer_age, self._heard_at = 0.0, time.monotonic()

    def send(self, cob_id: int, data: bytes) -> None:
        if not self.silent:
            self.emu.transmit(cob_id, data)

    def error_register(self) -> int:
        """0x1001: an error is present (a cause, or one gone whose fault reset has not come)."""
        return _EMCY_REGISTER if self.conditions or self.unacked or self.events else 0

    def emcy(self, code: int, cleared: int = 0) -> None:
        register = _EMCY_REGISTER if code else self.error_register()
        extra = struct.pack("<H3x", cleared) if cleared else b"\0" * 5
        self.emcy_log.append((code, cleared))
        self.send(self.node.emcy.cob_id, struct.pack("<HB5s", code, register, extra))

    # ------------------------------------------------------------ live values
    def statusword(self) -> int:
        a = self.axis
        sw = c4.STATE_BITS[self.state] | c4.SW_REMOTE
        if self.state in (
            c4.State.OPERATION_ENABLED,
            c4.State.QUICK_STOP_ACTIVE,
            c4.State.SWITCHED_ON,
            c4.State.FAULT_REACTION_ACTIVE,
        ):
            sw |= c4.SW_VOLTAGE_ENABLED
        if self.limit_active:
            sw |= c4.SW_INTERNAL_LIMIT
        at_rest = a.v == 0.0 and not a.braking
        if self.mode_display == c4.MODE_HOMING:
            if self.homing_attained:
                sw |= c4.SW_OMS12
            if self.homing_error:
                sw |= c4.SW_OMS13
            if (self.homing_attained or not a.homing) and at_rest or self.kept_syncs:
                sw |= c4.SW_TARGET_REACHED  # (kept: the previous homing's "completed", bits 12 and 10)
        else:
            if self.state is c4.State.OPERATION_ENABLED:
                sw |= c4.SW_OMS12 | c4.SW_TARGET_REACHED
            elif self.state is c4.State.QUICK_STOP_ACTIVE and at_rest:
                sw |= c4.SW_TARGET_REACHED
            if a.fe_time > 0.0:
                sw |= c4.SW_OMS13
        return sw

    def position_counts(self) -> int:
        return int(round(self.axis.reading * self.emu.cpm))

    def velocity_counts(self) -> int:
        return int(round(self.axis.v * self.emu.cpm))

    def digital_inputs(self) -> int:
        a = self.axis
        return (
            (1 if self.limit_active and a.x < 0 else 0)
            | (2 if self.limit_active and a.x >= 0 else 0)
            | (4 if a.x < 0.0 else 0)
        )

    # ------------------------------------------------------------ one SYNC
    def sync(self, heard: bool) -> None:
        """Advance one interpolation period; `heard` false: the SYNC only counts time (bus silence)."""
        if self.dirty:
            self.reload()
        p = self.params
        dt = p["period"]
        a = self.axis
        if self.starting > 0:  # (a drive slow to start: nmt_start_syncs)
            self.starting -= 1
            if self.starting == 0 and self.node.nmt._state == NMT_PRE_OPERATIONAL:
                self.node.nmt._state = NMT_OPERATIONAL
        operational = self.node.nmt._state == NMT_OPERATIONAL
        if not operational:  # the deadline starts again with the first RPDO after the next start
            self.armed.clear()
        if heard and operational:
            self._device_control()
        # the setpoint of this period
        enabled = self.state is c4.State.OPERATION_ENABLED
        if enabled and self.mode_display == c4.MODE_CSP and not a.braking:
            sp = self.target / self.emu.cpm
            self.limit_active = not p["min"] <= sp <= p["max"]
            a.sp = min(max(sp, p["min"]), p["max"])
            a.ff = self.velocity_offset / self.emu.cpm if not self.limit_active else 0.0
        stopping = self.state in (c4.State.QUICK_STOP_ACTIVE, c4.State.FAULT_REACTION_ACTIVE)
        a.advance(dt, self.emu.substeps(dt), enabled, stopping)
        if stopping and abs(a.v) < 1e-12:
            a.v = 0.0
            if self.state is c4.State.FAULT_REACTION_ACTIVE:
                self.state = c4.State.FAULT
            elif p["quick_stop_option"] in (1, 2, 3, 4):
                self.state = c4.State.SWITCH_ON_DISABLED
        if not a.dropout:
            a.reading = a.encoder(self.emu.rng)
        a.settle_homing()
        if self.mode_display == c4.MODE_HOMING and self.homing_started and a.homed and not a.homing:
            self.homing_attained, self.homing_started = True, False
        elif self.kept_syncs > 0:
            self.kept_syncs -= 1
            if self.kept_syncs == 0 and self.homing_started:  # the search begins only now
                self.homing_attained = False
                a.homing = SEARCH
        self._checks(dt, heard and operational)
        # heartbeat (owed even while silent: sent once the bus is back)
        if p["heartbeat"] > 0.0 and not self.no_heartbeat:
            self.hb_elapsed += dt
            if self.hb_elapsed >= p["heartbeat"] - 1e-9:
                self.hb_elapsed = 0.0
                self.hb_due = True
        if self.hb_due and not self.silent:
            self.hb_due = False
            self.send(0x700 + self.nid, bytes([self.node.nmt._state]))
        if operational and not self.silent:
            self._transmit()

    def _device_control(self) -> None:
        cw, prev = self.cw, self.prev_cw
        self.prev_cw = cw
        st, a = self.state, self.axis
        if cw & c4.CW_FAULT_RESET and not prev & c4.CW_FAULT_RESET and st is c4.State.FAULT:
            self._sense()
            if not self.conditions:
                self.state = c4.State.SWITCH_ON_DISABLED
                self.error_code = 0
                if self.variant.emcy_clear == "reset" and (self.unacked or self.events):
                    self.unacked.clear()
                    self.events.clear()
                    self.emcy(0x0000)  # error reset: every error gone
                over, self.events = sorted(self.events), set()
                for code in over:  # an event's error is over with its fault reset
                    self.emcy(0x0000, cleared=code)
            elif self.variant.emcy_clear == "cause":  # the cause persists: it says so again
                for code in self.conditions:
                    self.emcy(code)
            return  # (emcy_clear "reset": its EMCY already said it; the statusword stays Fault)
        if st in (c4.State.FAULT, c4.State.FAULT_REACTION_ACTIVE, c4.State.NOT_READY):
            return
        cmd = c4.command_of(cw)
        new = st
        if cmd is c4.Command.DISABLE_VOLTAGE:
            new = c4.State.SWITCH_ON_DISABLED
        elif cmd is c4.Command.QUICK_STOP:
            new = (
                c4.State.QUICK_STOP_ACTIVE
                if st is c4.State.OPERATION_ENABLED and self.params["quick_stop_option"] != 0
                else (st if st is c4.State.QUICK_STOP_ACTIVE else c4.State.SWITCH_ON_DISABLED)
            )  # 0x605A = 0: disable drive function (the screw, self-locking, stops where it is)
        elif cmd is c4.Command.SHUTDOWN:
            if st in (c4.State.SWITCH_ON_DISABLED, c4.State.SWITCHED_ON, c4.State.OPERATION_ENABLED):
                new = c4.State.READY_TO_SWITCH_ON
        elif cmd is c4.Command.SWITCH_ON:
            if st is c4.State.READY_TO_SWITCH_ON or st is c4.State.OPERATION_ENABLED:
                new = c4.State.SWITCHED_ON
        elif cmd is c4.Command.ENABLE_OPERATION:
            if st is c4.State.SWITCHED_ON:
                new = c4.State.OPERATION_ENABLED
            elif st is c4.State.READY_TO_SWITCH_ON:
                new = c4.State.SWITCHED_ON  # one transition per period
            elif st is c4.State.QUICK_STOP_ACTIVE and self.params["quick_stop_option"] in (5, 6, 7, 8):
                new = c4.State.OPERATION_ENABLED
        if new is not st:
            if new is c4.State.OPERATION_ENABLED:
                a.hold_here()  # the drive takes over where the axis is
                a.fe_time = 0.0
                for cob in self.rpdo_age:
                    self.rpdo_age[cob] = 0.0
            if st is c4.State.OPERATION_ENABLED:
                a.homing, a.braking = 0, False
                self.homing_started = False
                self.kept_syncs = 0
            self.state = new
        # the mode of operation, and what it does with the controlword's mode bits
        if self.mode != self.mode_display and self.mode in (c4.MODE_CSP, c4.MODE_HOMING):
            if self.mode == c4.MODE_CSP:
                a.homing, a.braking = 0, False
                self.homing_started = False
                self.kept_syncs = 0
                a.hold_here()
            self.mode_display = self.mode
        if self.state is c4.State.OPERATION_ENABLED and self.mode_display == c4.MODE_HOMING:
            start = cw & c4.CW_HOMING_START and not prev & c4.CW_HOMING_START
            if start and not cw & c4.CW_HALT:
                self._start_homing()
            elif (a.homing or self.kept_syncs) and (cw & c4.CW_HALT or not cw & c4.CW_HOMING_START):
                a.homing, a.homed, a.braking = 0, False, True  # halted or interrupted: brake and hold
                self.homing_started = False
                self.kept_syncs = 0

    def _start_homing(self) -> None:
        a, method = self.axis, self.params["method"]
        self._attained_before = self.homing_attained
        self.homing_attained = self.homing_error = False
        if method not in _HOMING_METHODS:
            self.homing_error = True
            log.warning("node %d: homing method %d is not emulated (21, 37)", self.nid, method)
            return
        a.homed, a.braking = False, False
        if method == 21:
            self.homing_started = True
            if self.variant.homing_attained == "kept" and self._attained_before:
                # the previous homing's attained (bit 12) and target reached (bit 10) stay while it starts
                self.homing_attained = True
                self.kept_syncs = _KEPT_SYNCS
            else:
                a.homing = SEARCH
        else:  # 35, 37: the present position is home
            a.offset = a.x
            a.hold_here()
            a.homed, a.homing = True, 0
            self.homing_attained = True

    def _sense(self) -> None:
        """The level-sensitive causes as they are now: EMCY on the appearance and the end of each."""
        a = self.axis
        now = {}
        if a.dropout:
            now[c4.ERR_ENCODER] = "encoder"
        if a.trip or abs(a.x) >= self.switch_at:
            now[c4.ERR_LIMIT_SWITCH] = "limit switch"
        for code, on in self.injected.items():
            if on:
                now[code] = "injected"
        for code in list(self.conditions):
            if code not in now:
                del self.conditions[code]
                if self.variant.emcy_clear == "cause":
                    self.emcy(0x0000, cleared=code)
                else:  # said at the fault reset
                    self.unacked.add(code)
        for code, what in now.items():
            if code not in self.conditions:
                self.unacked.discard(code)
                self.conditions[code] = what
                if code == c4.ERR_ENCODER:
                    a.homed = False
                self._fault(code)

    def _fault(self, code: int) -> None:
        self.error_code = code
        self.emcy(code)
        a = self.axis
        a.homing = 0
        self.homing_started = False
        self.kept_syncs = 0
        if self.state in (c4.State.OPERATION_ENABLED, c4.State.QUICK_STOP_ACTIVE):
            self.state = c4.State.FAULT_REACTION_ACTIVE
            a.braking = False
        elif self.state is not c4.State.FAULT_REACTION_ACTIVE:
            self.state = c4.State.FAULT

    def _checks(self, dt: float, heard: bool) -> None:
        self._sense()
        a, p = self.axis, self.params
        enabled = self.state is c4.State.OPERATION_ENABLED
        if self.variant.rpdo_deadline == "enabled":
            watched = [c for c in self.rx.values() if c.event_ms] if enabled else []
        elif self.node.nmt._state == NMT_OPERATIONAL and self.state not in (
            c4.State.FAULT,
            c4.State.FAULT_REACTION_ACTIVE,
        ):
            watched = [c for c in self.rx.values() if c.event_ms and c.cob_id in self.armed]
        else:
            watched = []
        for codec in watched:
            self.rpdo_age[codec.cob_id] += dt
            if self.rpdo_age[codec.cob_id] > codec.event_ms / 1000.0 + 1e-9:
                self.rpdo_age[codec.cob_id] = 0.0
                self._event(c4.ERR_RPDO_TIMEOUT)
                return
        if self.consumer is not None and self.consumer_age is not None:
            if self.variant.heartbeat_consumer == "time":  # a firmware's ms, whatever the SYNCs say
                self.consumer_age = time.monotonic() - self._heard_at
            else:
                self.consumer_age += dt
            if self.consumer_age > self.consumer[1] + 1e-9:  # the master's heartbeat missed: 0x6007 says what now
                self.consumer_age = None  # (watched again from its next heartbeat)
                self._connection_lost()
                return
        if not enabled:
            return
        if (
            self.mode_display == c4.MODE_CSP
            and not a.braking
            and a.following(dt, p["fe_window"], p["fe_time"]) is not None
        ):
            self._event(c4.ERR_FOLLOWING)

    def _connection_lost(self) -> None:
        """CiA 402 0x6007 abort connection option code: 1 fault, 2 disable voltage, 3 quick stop, 0 nothing but
        the EMCY (CiA 301's heartbeat error, 0x8130, always said)."""
        option = (
            self._value(c4.ABORT_CONNECTION_OPTION) if c4.ABORT_CONNECTION_OPTION in self.node.object_dictionary else 1
        )
        if option == 1 or self.state in (c4.State.FAULT, c4.State.FAULT_REACTION_ACTIVE):
            self._event(c4.ERR_HEARTBEAT)
            return
        self.events.add(c4.ERR_HEARTBEAT)
        self.emcy(c4.ERR_HEARTBEAT)
        if option == 2:
            self.state = c4.State.SWITCH_ON_DISABLED if self.state is not c4.State.NOT_READY else self.state
        elif option == 3 and self.state is c4.State.OPERATION_ENABLED:
            self.state = c4.State.QUICK_STOP_ACTIVE

    def _event(self, code: int) -> None:
        """An error that is an event (no level to clear): over with the fault reset."""
        self.events.add(code)
        self._fault(code)

    def _transmit(self) -> None:
        values = {
            c4.STATUSWORD: self.statusword(),
            c4.POSITION_ACTUAL: self.position_counts(),
            c4.VELOCITY_ACTUAL: self.velocity_counts(),
            c4.ERROR_CODE: self.error_code,
            c4.MODES_DISPLAY: self.mode_display,
            c4.DIGITAL_INPUTS: self.digital_inputs(),
            c4.ERROR_REGISTER: self.error_register(),
        }
        for codec in self.tx:
            if not 1 <= codec.trans_type <= 240:
                continue
            codec.count += 1
            if codec.count >= codec.trans_type:
                codec.count = 0
                self.send(codec.cob_id, codec.struct.pack(*(values.get(idx, 0) for idx, _ in codec.objects)))


class DriveEmulator:
    """The emulated drives of both axes on the configured bus (see the module docstring).

    Parameters
    ----------
    hal : HalConfig
        [canopen] gives the bus, the node ids, the EDS and the counts per mm; [sim] the physics.
    limits : JointLimits
        The joint limits: the limit switches and hard stops sit [sim]'s margins beyond them.
    lockstep : bool
        Handle each frame in the sender's thread (deterministic) instead of a thread of its own.
    """

    def __init__(self, hal: HalConfig, limits: JointLimits, lockstep: bool = False) -> None:
        if hal.canopen is None:
            raise HalError("hal.toml: the drive emulator needs a [canopen] table")
        cfg: CanOpenConfig = hal.canopen
        sim = hal.sim
        self.config = cfg
        self.cpm = cfg.counts_per_mm
        if abs(self.cpm * sim.pitch / sim.encoder_counts - 1.0) > 1e-9:
            raise HalError(
                f"hal.toml: [canopen] counts {self.cpm!r} per mm differ from the emulated encoder's "
                f"[sim] encoder_counts / pitch = {sim.encoder_counts / sim.pitch!r}"
            )
        self.rng = random.Random(sim.seed)
        self._substep = sim.substep_s
        self._lock = threading.RLock()
        self.lockstep = lockstep
        self.silent_bus = False
        try:
            if lockstep:
                if cfg.interface != "virtual":
                    raise HalError(f'lockstep emulation needs interface = "virtual", not {cfg.interface!r}')
                bus: can.BusABC = LightVirtualBus(channel=cfg.channel)
                with virtual.channels_lock:  # receive by dispatching in the sender's thread
                    dispatch = _Dispatch(self._on_frame)
                    bus.channel[bus.channel.index(bus.queue)] = dispatch  # type: ignore[attr-defined]
                    bus.queue = dispatch  # type: ignore[attr-defined]
            elif cfg.interface == "virtual":
                bus = LightVirtualBus(channel=cfg.channel)
            else:
                bus = open_bus(cfg)
        except (can.CanError, OSError, ValueError, ImportError) as e:
            raise HalError(f"drive emulator: cannot open the {cfg.interface} bus {cfg.channel!r}: {e}") from e
        self.network = canopen.Network(bus)
        self.drives: list[EmulatedDrive] = []
        for i in range(2):
            od = c4.load_od(cfg.eds[i], cfg.node_ids[i])
            stop = limits.dl_max[i] + sim.hard_stop_margin
            axis = AxisModel(sim, float(sim.initial_position[i]), stop)
            axis.reading = axis.encoder(self.rng)
            drive = EmulatedDrive(
                self, i, cfg.node_ids[i], od, axis, limits.dl_max[i] + sim.limit_switch_margin, cfg.emulation[i]
            )
            self.network.add_node(drive.node)
            self.network.subscribe(0, drive._on_nmt)  # (after the LocalNode's own NMT slave)
            self.drives.append(drive)
        self.network.subscribe(c4.SYNC_ID, self._on_sync)
        self.notifier = None if lockstep else can.Notifier(bus, [_Locked(self)], 0.1)
        for drive in self.drives:
            drive.node.nmt.state = "PRE-OPERATIONAL"
            drive.send(0x700 + drive.nid, b"\x00")  # boot-up

    def transmit(self, cob_id: int, data: bytes) -> None:
        bus = self.network.bus
        if bus is not None:
            bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def substeps(self, dt: float) -> int:
        return max(1, int(dt / self._substep + 1.0 - 1e-9))

    def _on_frame(self, msg: can.Message) -> None:
        with self._lock:
            if msg.is_error_frame or msg.is_remote_frame:
                return
            if self.silent_bus and msg.arbitration_id != c4.SYNC_ID:
                return
            if any(d.silent and msg.arbitration_id == 0x600 + d.nid for d in self.drives):
                return  # a drive cut off hears no SDO request either (so it answers none)
            self.network.notify(msg.arbitration_id, msg.data, msg.timestamp)

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        for d in self.drives:
            d.sync(heard=not (d.silent or self.silent_bus))

    # ------------------------------------------------------------ fault injection
    def _drive(self, axis: object) -> EmulatedDrive:
        return self.drives[axis_arg(axis)]

    def inject_stall(self, axis: int, on: bool = True) -> None:
        """Jam the axis: the screw stops moving whatever the motor does."""
        with self._lock:
            self._drive(axis).axis.stalled = on_arg(on)

    def inject_encoder_dropout(self, axis: int, on: bool = True) -> None:
        """Lose the axis's encoder signal: EMCY 0x7305 at once, the drive faults."""
        with self._lock:
            d = self._drive(axis)
            d.axis.dropout = on_arg(on)
            d._sense()

    def inject_encoder_noise(self, axis: int, counts: float) -> None:
        """Gaussian noise of `counts` standard deviation on the readings (0 turns it off)."""
        import math
        import numbers

        d = self._drive(axis)
        if isinstance(counts, bool) or not isinstance(counts, numbers.Real) or not 0.0 <= counts < math.inf:
            raise ValueError(f"counts = {counts!r} must be a finite number >= 0")
        with self._lock:
            d.axis.noise = float(counts)

    def inject_limit_trip(self, axis: int, on: bool = True) -> None:
        """Make the axis's limit switch read active: EMCY 0x8612 at once, the drive faults."""
        with self._lock:
            d = self._drive(axis)
            d.axis.trip = on_arg(on)
            d._sense()

    def inject_comm_loss(self, on: bool = True) -> None:
        """Bus silence: no drive hears or sends anything (they keep counting SYNCs as their clock)."""
        with self._lock:
            self.silent_bus = on_arg(on)
            for d in self.drives:
                d.silent = self.silent_bus

    def inject_bus_silence(self, axis: int, on: bool = True) -> None:
        """Cut one drive off the bus."""
        with self._lock:
            self._drive(axis).silent = on_arg(on)

    def inject_heartbeat_loss(self, axis: int, on: bool = True) -> None:
        """The drive's heartbeat producer stops (its PDOs go on)."""
        with self._lock:
            d = self._drive(axis)
            d.no_heartbeat = on_arg(on)
            if not on:
                d.hb_due = True

    def inject_drive_error(self, axis: int, code: int, on: bool = True) -> None:
        """A drive error of EMCY `code` (e.g. 0x4310 drive temperature) present while `on`."""
        if isinstance(code, bool) or not isinstance(code, int) or not 0x1000 <= code <= 0xFFFF:
            raise ValueError(f"code = {code!r} must be an EMCY error code 0x1000..0xFFFF")
        with self._lock:
            d = self._drive(axis)
            d.injected[code] = on_arg(on)
            d._sense()

    def truth(self) -> list[AxisModel]:
        """The emulated axes' physics (simulation truth)."""
        return [d.axis for d in self.drives]

    def load_positions(self) -> tuple[float, float]:
        """Where the wires really are (after the backlash), in encoder coordinates (mm)."""
        a, b = (d.axis for d in self.drives)
        return (a.load - a.offset, b.load - b.offset)

    def close(self) -> None:
        if self.notifier is not None:
            self.notifier.stop(1.0)
        bus = self.network.bus
        if bus is not None:
            bus.shutdown()
        self.network.bus = None


class _Locked(can.Listener):
    """The emulator's thread: every frame under the emulator's lock."""

    def __init__(self, emu: DriveEmulator) -> None:
        self.emu = emu

    def on_message_received(self, msg: can.Message) -> None:
        self.emu._on_frame(msg)

    def on_error(self, exc: Exception) -> None:
        log.error("drive emulator: bus error: %s", exc)

    def stop(self) -> None:
        pass


def serve(hal: HalConfig, limits: JointLimits, stop: threading.Event, rt_priority: int = 0) -> None:
    """Emulate the drives on the configured bus, in this process, until `stop` is set.

    `rt_priority` > 0 runs the emulator's threads under SCHED_FIFO at that priority (a drive's
    firmware answers in time whatever the host runs; where the system refuses, it says so and runs
    in the normal policy).
    """
    cfg = hal.canopen
    if cfg is None:
        raise HalError("hal.toml: the drive emulator needs a [canopen] table")
    if cfg.interface == "virtual":
        raise HalError(
            f"a virtual bus ({cfg.channel!r}) lives inside one process: emulate the drives there "
            "(wristctl run --backend canopen --emulate-drives), or choose a bus between processes "
            "(--interface udp_multicast, or socketcan on a vcan)"
        )
    if rt_priority > 0:
        try:  # before the emulator's thread starts: it inherits the policy
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
        except (OSError, ValueError) as e:
            log.warning(
                "drive emulator: SCHED_FIFO %d refused (%s): normal policy (needs CAP_SYS_NICE or an rtprio limit)",
                rt_priority,
                e,
            )
    emu = DriveEmulator(hal, limits, lockstep=False)
    try:
        print(
            f"emulating CiA 402 drives, nodes {cfg.node_ids[0]} and {cfg.node_ids[1]}, "
            f"on {cfg.interface} {cfg.channel}",
            flush=True,
        )
        stop.wait()
    finally:
        emu.close()


def run_emulator(args: Any, stop: threading.Event) -> int:
    """`wristctl emulate-drives`: the drives of [canopen] on its bus (or --interface/--channel's), until `stop`
    (the command line sets it on a signal)."""
    from wristctl.config import load_config
    from wristctl.config.hal import with_canopen

    config = load_config(args.config)
    hal = with_canopen(config.hal, "`wristctl emulate-drives`", interface=args.interface, channel=args.channel)
    serve(hal, config.wrist.limits, stop, args.rt_priority)
    return 0
