"""An independent CiA 402 drive, written from CiA 301 and CiA 402 (not from wristctl's emulator), run in a
process of its own on python-can's udp_multicast bus.

It is a test tool: a drive maker's reading of the standards that the backend must work with. It uses canopen's
LocalNode for NMT and the SDO server, with an object dictionary built here (a Nanotec C5-E's identity by
default, as config/drive-nanotec.toml expects), and does the rest itself:

- PDOs: received RPDOs are applied at the next SYNC (synchronous transmission types), TPDOs of types 1..240
  go out every n-th SYNC; mappings follow CiA 301's rules (changed only with the PDO invalid, COB-ID bit 31
  set, and sub-index 0 at 0; the number of entries written last and checked then; SDO abort otherwise);
- heartbeat producer 0x1017 (canopen's NmtSlave) and consumer 0x1016 (armed by the first heartbeat, CiA 301);
- EMCY on 0x80 + node id with the error register 0x1001, EMCY 0x0000 once the error is reset;
- the CiA 402 power state machine on 0x6040/0x6041 with the standard's bit patterns, CSP (8) and homing (6),
  homing methods 19..22 (home switch) and 35, 37 (here), software position limits 0x607D (a target beyond them
  is clamped and statusword bit 11 set), quick stop option code 0x605A, fault reaction, 0x60C2 fixed at -3.

Commands on stdin, one JSON object a line, each for one node: ``{"node": 1, "emcy": 8976}`` (a fault with that
error code; ``"persist": true`` keeps its cause until ``{"node": 1, "clear": true}``), ``{"node": 1, "quick_stop":
true}`` (the drive's own quick stop), ``{"node": 1, "heartbeat": false}`` (its heartbeat stops), ``{"node": 1,
"drop_to": "switch_on_disabled"}`` (leaves operation enabled by itself), ``{"node": 1, "manufacturer_bits": 16384}``
(statusword bits 14/15 changed). Events on stdout, one JSON object a line: ``{"event": "ready"}``, ``{"event":
"state", "node": 1, "state": "operation_enabled"}``, ``{"event": "emcy", ...}``, ``{"event": "limit", ...}``.

Run: python -m tests.support.cia402_drive --channel 239.74.1.2 --port 43113 --nodes 1 2
[--sdo-abort 0x6065] [--sdo-delay 0.3] [--vendor 0x26C]
"""

from __future__ import annotations

import argparse
import json
import struct
import sys
import threading
import time

import can
import canopen
from canopen import objectdictionary as od
from canopen.objectdictionary import datatypes as dt
from canopen.sdo import SdoAbortedError

U8, U16, U32, I8, I16, I32 = dt.UNSIGNED8, dt.UNSIGNED16, dt.UNSIGNED32, dt.INTEGER8, dt.INTEGER16, dt.INTEGER32

NANOTEC_VENDOR, NANOTEC_PRODUCT = 0x0000026C, 0x00000011
MASTER_ID = 127

# CiA 402 statusword patterns (value, mask) as the standard's table gives them
SOD, RTSO, SO, OE, QSA, FRA, FAULT, NRTSO = (
    "switch_on_disabled",
    "ready_to_switch_on",
    "switched_on",
    "operation_enabled",
    "quick_stop_active",
    "fault_reaction_active",
    "fault",
    "not_ready_to_switch_on",
)
STATUS = {  # bits 0..3, 5, 6
    NRTSO: 0x0000,
    SOD: 0x0040 | 0x0020,  # bit 5 is "x" in switch on disabled: this drive reports quick stop not active
    RTSO: 0x0021,
    SO: 0x0023,
    OE: 0x0027,
    QSA: 0x0007,
    FRA: 0x000F,
    FAULT: 0x0008,
}


def _var(name, index, sub, dtype, access="rw", default=0, mappable=False):
    v = od.ODVariable(name, index, sub)
    v.data_type, v.access_type, v.default, v.pdo_mappable = dtype, access, default, mappable
    return v


def _record(name, index, entries, array=False):
    r = (od.ODArray if array else od.ODRecord)(name, index)
    r.add_member(_var(f"{name} count", index, 0, U8, "ro", len(entries)))
    for i, (n, dtype, access, default) in enumerate(entries, 1):
        r.add_member(_var(n, index, i, dtype, access, default))
    return r


def object_dictionary(node_id: int, vendor: int, product: int, rpdo_event_timer: bool) -> od.ObjectDictionary:
    d = od.ObjectDictionary()
    for v in (
        _var("device type", 0x1000, 0, U32, "ro", 0x00060192),
        _var("error register", 0x1001, 0, U8, "ro", 0, True),
        _var("COB-ID SYNC", 0x1005, 0, U32, "rw", 0x80),
        _var("communication cycle period", 0x1006, 0, U32, "rw", 0),
        _var("COB-ID EMCY", 0x1014, 0, U32, "rw", 0x80 + node_id),
        _var("producer heartbeat time", 0x1017, 0, U16, "rw", 0),
        _var("error code", 0x603F, 0, U16, "ro", 0, True),
        _var("controlword", 0x6040, 0, U16, "rw", 0, True),
        _var("statusword", 0x6041, 0, U16, "ro", 0, True),
        _var("quick stop option code", 0x605A, 0, I16, "rw", 2),
        _var("modes of operation", 0x6060, 0, I8, "rw", 0, True),
        _var("modes of operation display", 0x6061, 0, I8, "ro", 0, True),
        _var("position actual value", 0x6064, 0, I32, "ro", 0, True),
        _var("following error window", 0x6065, 0, U32, "rw", 10000),
        _var("following error time out", 0x6066, 0, U16, "rw", 100),
        _var("velocity actual value", 0x606C, 0, I32, "ro", 0, True),
        _var("target position", 0x607A, 0, I32, "rw", 0, True),
        _var("home offset", 0x607C, 0, I32, "rw", 0),
        _var("quick stop deceleration", 0x6085, 0, U32, "rw", 1_000_000),
        _var("homing method", 0x6098, 0, I8, "rw", 35),
        _var("homing acceleration", 0x609A, 0, U32, "rw", 100_000),
        _var("velocity offset", 0x60B1, 0, I32, "rw", 0, True),
        _var("digital inputs", 0x60FD, 0, U32, "ro", 0, True),
        _var("supported drive modes", 0x6502, 0, U32, "ro", 0x000003EF),
    ):
        d.add_object(v)
    d.add_object(_record("consumer heartbeat time", 0x1016, [("consumer 1", U32, "rw", 0)], array=True))
    d.add_object(
        _record(
            "identity",
            0x1018,
            [
                ("vendor-ID", U32, "ro", vendor),
                ("product code", U32, "ro", product),
                ("revision", U32, "ro", 0x0807),
                ("serial number", U32, "ro", 0x00A5C0DE + node_id),
            ],
        )
    )
    for n in range(4):
        comm = [
            ("COB-ID", U32, "rw", (0x200 + 0x100 * n + node_id) | (0 if n == 0 else 0x80000000)),
            ("transmission type", U8, "rw", 255),
        ]
        if rpdo_event_timer:
            comm += [("inhibit", U16, "rw", 0), ("compat", U8, "rw", 0), ("event timer", U16, "rw", 0)]
        d.add_object(_record(f"RPDO{n + 1} communication", 0x1400 + n, comm))
        r = _record(f"RPDO{n + 1} mapping", 0x1600 + n, [(f"entry {i}", U32, "rw", 0) for i in range(1, 9)])
        r[0].default, r[0].access_type = (1 if n == 0 else 0), "rw"
        r[1].default = 0x60400010 if n == 0 else 0
        d.add_object(r)
        t = [
            ("COB-ID", U32, "rw", (0x180 + 0x100 * n + node_id) | (0 if n == 0 else 0x80000000)),
            ("transmission type", U8, "rw", 255),
            ("inhibit time", U16, "rw", 0),
            ("reserved", U8, "rw", 0),
            ("event timer", U16, "rw", 0),
            ("SYNC start value", U8, "rw", 0),
        ]
        d.add_object(_record(f"TPDO{n + 1} communication", 0x1800 + n, t))
        r = _record(f"TPDO{n + 1} mapping", 0x1A00 + n, [(f"entry {i}", U32, "rw", 0) for i in range(1, 9)])
        r[0].default, r[0].access_type = (1 if n == 0 else 0), "rw"
        r[1].default = 0x60410010 if n == 0 else 0
        d.add_object(r)
    d.add_object(
        _record("software position limit", 0x607D, [("min", I32, "rw", -(2**31)), ("max", I32, "rw", 2**31 - 1)])
    )
    d.add_object(_record("homing speeds", 0x6099, [("switch", U32, "rw", 10000), ("zero", U32, "rw", 1000)]))
    d.add_object(_record("interpolation time period", 0x60C2, [("value", U8, "rw", 1), ("index", I8, "rw", -3)]))
    # 0x60C2 is a record of two different types; the helper made sub 0 U8 as CiA 301 asks
    return d


def emit(**event) -> None:
    sys.stdout.write(json.dumps(event) + "\n")
    sys.stdout.flush()


class Drive:
    """One node: the object dictionary served by a LocalNode, the PDOs, the state machine, the motion."""

    SWITCH_COUNTS = 3277  # a home switch 0.4 mm (8192 counts per mm) above where the drive powered on

    def __init__(self, network, node_id, args, lock):
        self.id, self.args, self.lock = node_id, args, lock
        self.node = canopen.LocalNode(
            node_id, object_dictionary(node_id, args.vendor, args.product, args.rpdo_event_timer)
        )
        network.add_node(self.node)
        self.network = network
        self.node.add_write_callback(self._on_write)
        network.unsubscribe(self.node.sdo.rx_cobid, self.node.sdo.on_request)
        network.subscribe(self.node.sdo.rx_cobid, self._on_sdo)
        self.state = SOD
        self.physical = 0  # counts, where the screw is; position actual = physical - offset
        self.offset = 0
        self.velocity = 0.0
        self.pending: dict[int, bytes] = {}  # RPDO data received, applied at the next SYNC
        self.last_cw = 0
        self.sync_count = 0
        self.cause = None  # (error code, persists)
        self.homing = None  # None, or a dict of the homing in progress
        self.homing_attained = False
        self.homing_error = False
        self.limit_active = False
        self.manufacturer_bits = 0
        self.heartbeat_on = True
        self.master_seen = None  # monotonic time of the master's last heartbeat, once armed
        self.rpdo_seen = None
        self.fra_syncs = 0
        self.qs_syncs = 0
        self.put(0x605A, 0, args.quick_stop_option)
        self.node.nmt.state = "PRE-OPERATIONAL"  # after its boot-up (Drives sends it); heartbeat at 0x1017's write

    # --- the object dictionary ---
    def raw(self, index, sub=0):
        obj = self.node.object_dictionary[index]
        if not isinstance(obj, od.ODVariable):
            obj = obj[sub]
        return obj.decode_raw(self.node.get_data(index, sub))

    def put(self, index, sub, value):
        obj = self.node.object_dictionary[index]
        if not isinstance(obj, od.ODVariable):
            obj = obj[sub]
        self.node.data_store.setdefault(index, {})[sub] = obj.encode_raw(value)

    def _on_sdo(self, can_id, data, timestamp):
        """The SDO server, answering late (--sdo-delay) or aborting an object (--sdo-abort) when asked."""
        if self.args.sdo_delay:
            time.sleep(self.args.sdo_delay)
        index, sub = struct.unpack_from("<HB", data, 1)
        if data[0] & 0xE0 in (0x20, 0x40) and index in self.args.sdo_abort:
            frame = struct.pack("<BHBL", 0x80, index, sub, 0x08000020)  # data cannot be transferred or stored
            self.network.send_message(0x580 + self.id, frame)
            emit(event="sdo_abort", node=self.id, index=index, sub=sub)
            return
        with self.lock:
            self.node.sdo.on_request(can_id, data, timestamp)

    def _on_write(self, index, subindex, od, data):
        try:
            self._check_write(index, subindex, od, data)
        except SdoAbortedError as e:
            emit(event="sdo_abort", node=self.id, index=index, sub=subindex, code=e.code, value=od.decode_raw(data))
            raise

    def _check_write(self, index, subindex, od, data):
        value = od.decode_raw(data)
        if index == 0x1016:
            self.master_seen = None  # CiA 301: a consumer (re)configured is armed by the next heartbeat
        if 0x1400 <= index <= 0x1403 or 0x1800 <= index <= 0x1803:
            if subindex == 1:
                old = self.raw(index, 1)
                if not old & 0x80000000 and not value & 0x80000000 and (old ^ value) & 0x1FFFFFFF:
                    raise SdoAbortedError(0x06090030)  # CiA 301: the COB-ID may change only while invalid
        elif 0x1600 <= index <= 0x1603 or 0x1A00 <= index <= 0x1A03:
            comm = index - 0x200 if index < 0x1A00 else index - 0x200
            if not self.raw(comm, 1) & 0x80000000:
                raise SdoAbortedError(0x08000022)  # the PDO exists: its mapping may not change
            if subindex == 0:
                bits = 0
                for i in range(1, value + 1):
                    entry = self.raw(index, i)
                    self._check_entry(entry, index < 0x1A00)
                    bits += entry & 0xFF
                if value > 8 or bits > 64:
                    raise SdoAbortedError(0x06040042)  # the mapping exceeds the PDO length
            else:
                if self.raw(index, 0) != 0:
                    raise SdoAbortedError(0x08000022)  # entries change only with sub-index 0 at 0
                self._check_entry(value, index < 0x1A00)
        elif (
            (index == 0x60C2 and subindex == 2 and value != -3)  # this drive's time base is ms only
            or (index == 0x6060 and value not in (0, 6, 8))
            or (index == 0x6098 and value not in (19, 20, 21, 22, 35, 37))
            or (index == 0x605A and not 0 <= value <= 8)
        ):
            raise SdoAbortedError(0x06090030)  # value range exceeded

    def _check_entry(self, entry, receive):
        index, sub, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
        if entry == 0:
            raise SdoAbortedError(0x06040041)
        try:
            obj = self.node._find_object(index, sub)
        except SdoAbortedError:
            raise SdoAbortedError(0x06020000) from None
        if not obj.pdo_mappable or (receive and not obj.writable) or len(obj) != bits:
            raise SdoAbortedError(0x06040041)

    # --- PDOs ---
    def operational(self):
        return self.node.nmt.state == "OPERATIONAL"

    def on_rpdo(self, cob_id, data):
        for n in range(4):
            comm = self.raw(0x1400 + n, 1)
            if comm & 0x80000000 or comm & 0x7FF != cob_id:
                continue
            offset = 0
            for i in range(1, self.raw(0x1600 + n, 0) + 1):
                entry = self.raw(0x1600 + n, i)
                size = (entry & 0xFF) // 8
                self.pending[entry] = bytes(data[offset : offset + size])
                offset += size
            self.rpdo_seen = time.monotonic()

    def tpdos(self):
        frames = []
        for n in range(4):
            comm = self.raw(0x1800 + n, 1)
            ttype = self.raw(0x1800 + n, 2)
            if comm & 0x80000000 or not 1 <= ttype <= 240 or self.sync_count % ttype:
                continue
            payload = b""
            for i in range(1, self.raw(0x1A00 + n, 0) + 1):
                entry = self.raw(0x1A00 + n, i)
                payload += self.node.get_data(entry >> 16, (entry >> 8) & 0xFF)
            frames.append((comm & 0x7FF, payload))
        return frames

    # --- EMCY and faults ---
    def emcy(self, code, register):
        self.put(0x1001, 0, register)
        frame = struct.pack("<HB5s", code, register, b"\0" * 5)
        self.network.send_message(self.raw(0x1014) & 0x7FF, frame)
        emit(event="emcy", node=self.id, code=code, register=register, state=self.state)

    def fault(self, code, persists=False):
        register = 0x01 | {0x2: 0x02, 0x3: 0x04, 0x4: 0x08, 0x8: 0x10}.get(code >> 12, 0x80)
        self.cause = (code, persists)
        self.put(0x603F, 0, code)
        self.emcy(code, register)
        if self.state not in (FRA, FAULT):
            self.set_state(FRA)
            self.fra_syncs = 0

    def set_state(self, state):
        if state != self.state:
            self.state = state
            emit(event="state", node=self.id, state=state)

    # --- the CiA 402 state machine (CiA 402's transitions, numbered as there) ---
    def controlword(self, cw):
        rising_reset = cw & 0x80 and not self.last_cw & 0x80
        self.last_cw = cw
        s = self.state
        if s == FAULT:
            if rising_reset:  # 15
                if self.cause and self.cause[1]:
                    return  # the cause persists: stays in Fault
                self.cause = None
                self.put(0x603F, 0, 0)
                self.emcy(0x0000, 0)
                self.set_state(SOD)
            return
        if s == FRA or cw & 0x80:
            return  # bit 7 set: no command of the table but fault reset, which acts in Fault only
        enable_voltage, quick_stop_off, switch_on, enable_op = cw & 2, cw & 4, cw & 1, cw & 8
        if not enable_voltage:  # disable voltage: 7, 9, 10, 12
            self.set_state(SOD)
        elif not quick_stop_off:  # quick stop: 7, 10, 11
            if s == OE:
                self.quick_stop()
            elif s in (RTSO, SO):
                self.set_state(SOD)
        elif not switch_on:  # shutdown: 2, 6, 8
            if s in (SOD, SO, OE):
                self.set_state(RTSO)
        elif not enable_op:  # switch on: 3; disable operation: 5
            if s in (RTSO, OE):
                self.set_state(SO)
        else:  # switch on + enable operation: 3 + 4; enable operation: 4, 16
            if s == RTSO:
                self.set_state(SO)
            elif s == SO or (s == QSA and self.raw(0x605A) >= 5):
                self.set_state(OE)
                self.hold()

    def quick_stop(self):
        option = self.raw(0x605A)
        if option == 0:
            self.set_state(SOD)
        else:
            self.set_state(QSA)
            self.qs_syncs = 0

    def hold(self):
        actual = self.physical - self.offset
        self.put(0x607A, 0, actual)

    # --- one SYNC: the RPDOs taken, the state machine stepped, the motion advanced, the TPDOs sent ---
    def on_sync(self):
        if not self.operational():
            return []
        self.sync_count += 1
        if self.sync_count % 1000 == 0:
            emit(event="syncs", node=self.id, count=self.sync_count, at=time.monotonic())
        for entry, data in self.pending.items():
            self.node.data_store.setdefault(entry >> 16, {})[(entry >> 8) & 0xFF] = data
        self.pending = {}
        self.controlword(self.raw(0x6040))
        mode = self.raw(0x6060)
        self.put(0x6061, 0, mode)
        period = self.raw(0x60C2, 1) * 10.0 ** self.raw(0x60C2, 2)
        if self.state == FRA:  # fault reaction: the quick stop ramp, then Fault
            self.velocity = 0.0
            self.fra_syncs += 1
            if self.fra_syncs >= 3:
                self.set_state(FAULT)
        elif self.state == QSA:
            self.velocity = 0.0
            self.qs_syncs += 1
            if self.qs_syncs >= 3 and 1 <= self.raw(0x605A) <= 4:
                self.set_state(SOD)
        elif self.state == OE and mode == 8:
            target = self.raw(0x607A) + self.raw(0x60B1) * 0  # the velocity offset is feed-forward only
            lo, hi = self.raw(0x607D, 1), self.raw(0x607D, 2)
            self.limit_active = not lo <= target <= hi
            if self.limit_active:
                emit(event="limit", node=self.id, target=target, min=lo, max=hi)
                target = min(max(target, lo), hi)
            new = target + self.offset
            self.velocity = (new - self.physical) / period
            self.physical = new
        elif self.state == OE and mode == 6:
            self.step_homing(period)
        else:
            self.velocity = 0.0
            self.homing = None
        self.put(0x6064, 0, self.physical - self.offset)
        self.put(0x606C, 0, int(self.velocity))
        self.put(0x6041, 0, self.statusword(mode))
        return self.tpdos()

    def step_homing(self, period):
        cw = self.raw(0x6040)
        if cw & 0x10 and self.homing is None and not self._homing_started:
            method = self.raw(0x6098)
            self.homing_attained = self.homing_error = False
            self.homing = {"method": method, "phase": 0}
        self._homing_started = bool(cw & 0x10)
        if not cw & 0x10:
            self.homing = None
        h = self.homing
        if h is None:
            self.velocity = 0.0
            return
        if cw & 0x100:  # halt: stopped where it is, the homing abandoned
            self.velocity, self.homing = 0.0, None
            return
        if h["method"] in (35, 37):
            self.offset = self.physical - self.raw(0x607C)
            self.homing_attained, self.homing = True, None
            return
        on_switch = self.physical >= self.SWITCH_COUNTS
        speed = self.raw(0x6099, 1) if h["phase"] == 0 else self.raw(0x6099, 2)
        direction = 1 if (h["phase"] == 0) != on_switch else -1
        if h["phase"] == 0 and on_switch:
            h["phase"] = 1
        elif h["phase"] == 1 and not on_switch:
            self.offset = self.physical - self.raw(0x607C)
            self.homing_attained, self.homing, self.velocity = True, None, 0.0
            return
        now = time.monotonic()  # the screw moves in real time, however late the SYNCs come
        elapsed = min(now - h.get("at", now - period), 0.05)
        h["at"] = now
        step = direction * max(1, int(speed * elapsed))
        self.physical += step
        self.velocity = step / period

    _homing_started = False

    def statusword(self, mode):
        sw = STATUS[self.state] | 0x0010 * (self.state not in (SOD, NRTSO)) | 0x0200 | self.manufacturer_bits
        if self.state == OE:
            if mode == 8:
                sw |= 0x1000  # drive follows the command value
            if mode == 6:
                if self.homing_attained:
                    sw |= 0x1400
                elif self.homing is None:
                    sw |= 0x0400
        if self.limit_active:
            sw |= 0x0800
        return sw

    # --- watchdogs, in real time, as a drive's firmware keeps them ---
    def watch(self, now):
        consumer = self.raw(0x1016, 1)
        late = self.master_seen is not None and now - self.master_seen > (consumer & 0xFFFF) / 1000.0
        if consumer and late and self.cause is None:
            emit(
                event="heartbeat_missed",
                node=self.id,
                gap=now - self.master_seen,
                syncs=self.sync_count,
                since_sync=now - self.sync_at,
                since_stamp=self.sync_stamp - self.beat_stamp,
                thread=threading.current_thread().name,
            )
            self.master_seen = None
            self.fault(0x8130)
        timer = self.raw(0x1400, 5) if self.args.rpdo_event_timer else 0
        late = self.rpdo_seen is not None and now - self.rpdo_seen > timer / 1000.0
        if timer and late and self.operational() and self.cause is None:
            self.rpdo_seen = None
            self.fault(0x8250)

    sync_at = sync_stamp = beat_stamp = 0.0

    def on_heartbeat(self, node, state, stamp=0.0):
        consumer = self.raw(0x1016, 1)
        if consumer and (consumer >> 16) & 0x7F == node:
            if self.master_seen is None:
                emit(event="heartbeat_armed", node=self.id, state=state, syncs=self.sync_count)
            self.master_seen = time.monotonic()
            self.beat_stamp = stamp

    def on_nmt(self, command):
        if command in (0x81, 0x82):  # reset node, reset communication: the communication objects' defaults
            for index in [i for i in self.node.data_store if 0x1000 <= i < 0x2000]:
                del self.node.data_store[index]
            if command == 0x81:
                self.node.data_store.clear()
                self.state, self.cause = SOD, None
            self.master_seen = self.rpdo_seen = None
            self.node.nmt.stop_heartbeat()
            self.network.send_message(0x700 + self.id, [0])  # boot-up
            self.node.nmt.state = "PRE-OPERATIONAL"


class Drives(can.Listener):
    def __init__(self, args):
        self.lock = threading.RLock()
        self.network = canopen.Network()
        self.network.connect(
            interface="udp_multicast", channel=args.channel, port=args.port, hop_limit=0, receive_own_messages=False
        )
        self.drives = {n: Drive(self.network, n, args, self.lock) for n in args.nodes}
        self.network.notifier.add_listener(self)
        for d in self.drives.values():
            self.network.send_message(0x700 + d.id, [0])  # boot-up

    def on_message_received(self, msg):
        cob = msg.arbitration_id
        with self.lock:
            if cob == 0x80 and not msg.data:  # SYNC
                frames = []
                for d in self.drives.values():
                    d.sync_at, d.sync_stamp = time.monotonic(), msg.timestamp
                    frames += d.on_sync()
                for cob_id, payload in frames:
                    self.network.send_message(cob_id, payload)
                now = time.monotonic()
                for d in self.drives.values():
                    d.watch(now)
            elif cob == 0 and len(msg.data) >= 2:
                for d in self.drives.values():
                    if msg.data[1] in (0, d.id):
                        d.on_nmt(msg.data[0])
            elif 0x700 < cob <= 0x77F and msg.data:
                for d in self.drives.values():
                    d.on_heartbeat(cob - 0x700, msg.data[0], msg.timestamp)
            else:
                for d in self.drives.values():
                    if d.operational() and 0x180 < cob < 0x580:
                        d.on_rpdo(cob, msg.data)

    def watchdog(self, stop):
        while not stop.wait(0.005):
            with self.lock:
                now = time.monotonic()
                for d in self.drives.values():
                    d.watch(now)

    def command(self, line):
        c = json.loads(line)
        d = self.drives[c["node"]]
        with self.lock:
            if "emcy" in c:
                d.fault(int(c["emcy"]), bool(c.get("persist")))
            if c.get("clear"):
                d.cause = (d.cause[0], False) if d.cause else None
            if c.get("quick_stop") and d.state == OE:
                d.quick_stop()
            if "heartbeat" in c:
                if c["heartbeat"]:
                    d.node.nmt.start_heartbeat(d.raw(0x1017))
                else:
                    d.node.nmt.stop_heartbeat()
            if "drop_to" in c:
                d.set_state(c["drop_to"])
            if "manufacturer_bits" in c:
                d.manufacturer_bits = int(c["manufacturer_bits"]) & 0xC000
        emit(event="done", command=c)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--channel", required=True)
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--nodes", type=int, nargs="+", default=[1, 2])
    p.add_argument("--vendor", type=lambda s: int(s, 0), default=NANOTEC_VENDOR)
    p.add_argument("--product", type=lambda s: int(s, 0), default=NANOTEC_PRODUCT)
    p.add_argument("--rpdo-event-timer", action="store_true", help="RPDO communication parameters with sub 5")
    p.add_argument("--sdo-abort", type=lambda s: int(s, 0), action="append", default=[], help="abort SDO of INDEX")
    p.add_argument("--quick-stop-option", type=int, default=2, help="0x605A at power-on (0..8)")
    p.add_argument("--sdo-delay", type=float, default=0.0, help="each SDO answered this late (s)")
    args = p.parse_args(argv)
    drives = Drives(args)
    stop = threading.Event()
    threading.Thread(target=drives.watchdog, args=(stop,), daemon=True).start()
    emit(event="ready", nodes=args.nodes)
    try:
        for line in sys.stdin:
            if line.strip():
                drives.command(line)
    except KeyboardInterrupt:
        pass
    finally:
        stop.set()
        drives.network.disconnect()


if __name__ == "__main__":
    main()
