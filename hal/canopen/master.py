"""The CANopen backend: two CiA 402 servo drives in cyclic synchronous position mode (CSP, mode 8).

Built on `canopen` (object dictionaries from EDS/DCF, SDO, PDO mapping, NMT, EMCY) and
`python-can` (the bus: socketcan, pcan, kvaser, virtual, ...). Configuration: hal.toml
[canopen] (config.hal.CanOpenConfig). One drive (one node) per axis.

Set-up (the constructor; SDO, may block, raises HalError naming the node and the object):
each node is put pre-operational and configured by SDO: the communication cycle period 0x1006
and interpolation period 0x60C2 (the SYNC period), CSP in 0x6060, the software position limits
0x607D at the joint limits (the drive enforces them too), the following-error window 0x6065 and
time 0x6066, the homing method 0x6098, speeds 0x6099 and acceleration 0x609A, the heartbeat
producer 0x1017, and the PDO mapping (hal.cia402: RPDO1 controlword 0x6040, target position
0x607A, mode 0x6060; RPDO2 velocity offset 0x60B1; TPDO1 statusword 0x6041, position actual
0x6064, mode display 0x6061; TPDO2 velocity actual 0x606C, error code 0x603F; all synchronous,
the RPDO1 deadline 0x1400:05 as the drive's watchdog; 0x60C2 as 1 x 10^-3 s where the period
is whole ms). A drive whose RPDOs have no event timer (maxon's EPOS4, Nanotec's, by their EDS) watches
the master's heartbeat instead: its consumer 0x1016:01 is set to master_node_id's heartbeat within
rpdo_timeout_s, its 0x6007 (where it has one) to fault, and the master's heartbeat goes out every
heartbeat_period_s from the loop's first period, with the RPDOs and only with them; `close` turns the
consumer off. A drive with neither is refused. 0x6066 is not written where the EDS fixes it at 0.
Then the nodes are started, the first TPDOs awaited, and the nodes put back in pre-operational
until the loop's first period starts them (NMT operational only while the cyclic exchange runs:
CiA 301 watches the RPDO deadline there; docs/canopen.md). From then on nothing blocks and no thread
of ours runs:

- Every SYNC in operational has both drives' RPDOs before it, except a read's SYNC of a period
  without a write while ENABLED (so that the drive's deadline stops a controller that stops
  writing), which carries RPDO1 only when the controlword changes.
- `read` sends the SYNC of the previous period if that period had no write, drains the frames
  received since (non-blocking), and returns the latest TPDOs. Stale data is found by counting
  SYNCs: `stale_syncs` SYNCs in a row without a TPDO from a drive is a communication fault; so
  is a heartbeat missed for `heartbeat_timeout_s` (the heartbeat consumer counts SYNC periods).
- `write` sends each drive's RPDOs, then the SYNC: one SYNC per control period.
- The CiA 402 state machine (switch on disabled -> ready to switch on -> switched on ->
  operation enabled) is stepped one transition per period through the controlword of the
  cyclic exchange, from the statusword the drive last reported; `enable` only asks for it
  (the lifecycle is ENABLED at once, AxisState.enabled once the drive is in operation enabled).
  A lifecycle request whose controlword changes goes out with the read's SYNC when the
  controller does not write in that period (it writes only while powered).
- `disable` is a quick stop (controlword 0x02), then disable voltage (0x00) once the drive
  reports it has stopped (target reached in quick stop active).
- `home` switches to homing mode (6), starts the configured method (controlword bit 4) and,
  once the drive reports homing attained, returns to CSP holding the measured position;
  `halt` sets the halt bit (8), waits for the drive to stop and returns to CSP.

Faults, each latched per the contract (hal.interface) with the axis and the cause:
the statusword's fault bit (the error code 0x603F named), an EMCY message (its error code
named; hal.cia402.ERRORS maps it to a FaultCode), a heartbeat missed, stale TPDOs, a bus error,
a drive that does not reach operation enabled within `enable_timeout_s` or leaves it. Whether
a cause persists (enable refused, the fault text): an EMCY cause until the drive's EMCY 0x0000
"error reset" says it has gone (the cleared code in manufacturer bytes 0-1, or all of the
node's if they are zero) or its statusword leaves Fault after a fault reset; a communication
cause while the node is silent (stale TPDOs or no heartbeat); a following error never.
`reset` sends each drive in Fault the controlword fault reset (bit 7 rising edge, held while in
Fault) whether or not its EMCY has cleared, and is refused only while a node is silent or the
bus broken (the controller's own sight); a drive still in Fault 50 ms after its fault reset
faults again, naming the node and its error code.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
import struct
import time
from typing import Any

import can
import canopen

from wristctl.config import HalConfig, JointLimits
from wristctl.config.hal import CanOpenConfig
from wristctl.hal import cia402 as c4
from wristctl.hal.canopen.bus import NMT_NAMES, NMT_OPERATIONAL, LoggedBus, open_bus, open_logger
from wristctl.hal.causes import FaultLatch, Persists, enable_refused
from wristctl.hal.checks import clamp_setpoint, plain_setpoint, setpoint
from wristctl.hal.interface import (
    AxisState,
    FaultCode,
    HalError,
    Lifecycle,
    MotorBackend,
    MotorCommand,
    MotorState,
    Status,
    WriteStatus,
)
from wristctl.hal.registry import register_backend

log = logging.getLogger("wristctl.hal.canopen")

_NONE, _REQUEST, _MODE, _START, _RUNNING, _FINISH, _HALTING, _LEAVING = range(8)
_HOMING_PHASES = (_REQUEST, _MODE, _START, _RUNNING, _FINISH)
_RESET_GRACE_SYNCS = 5  # after a fault reset, a fault statusword this recent may predate it ...
_RESET_GRACE_S = 0.05  # ... and at least this long: a drive's own time to leave Fault
_START_GRACE_SYNCS = 5  # after the NMT start, a heartbeat this recent may still say pre-operational
_ATTAINED_AFTER_SYNCS = 3  # a homing attained at once is believed after this many SYNCs ...
_HOMING_HERE = (35, 37)  # ... for the methods that home where the axis is (no motion)
_MAX_FRAMES_PER_DRAIN = 2000


def has_no_following_error_time(od: Any) -> bool:
    """The drive's EDS fixes 0x6066 at 0 (maxon's EPOS4): it faults as soon as the window is exceeded."""
    obj = od.get(c4.FOLLOWING_ERROR_TIMEOUT) if od is not None else None
    return obj is not None and obj.max == 0


def has_rpdo_deadline(od: Any) -> bool:
    """Whether RPDO1's communication parameter has its event timer (0x1400:05), the drive's RPDO deadline."""
    com = od.get(0x1400) if od is not None else None
    return com is not None and 5 in com


def watches_heartbeat(od: Any) -> bool:
    """A drive without an RPDO deadline that consumes a heartbeat (0x1016:01): its watchdog is the master's."""
    consumer = od.get(c4.CONSUMER_HEARTBEAT) if od is not None else None
    return not has_rpdo_deadline(od) and consumer is not None and 1 in consumer


def consumer_heartbeat(cfg: CanOpenConfig) -> int:
    """0x1016:01 of a drive watching the master: its node id << 16 | rpdo_timeout_s in ms."""
    return (cfg.master_node_id << 16) | int(round(cfg.rpdo_timeout_s * 1000))


def settings(cfg: CanOpenConfig, limit_mm: float, od: Any = None) -> list[tuple[int, int | None, int, str]]:
    """What set-up writes to a drive by SDO besides 0x1006, 0x60C2 and the PDOs, from hal.toml:
    (index, subindex or None, value, what it is with the key it comes from). `od`, the drive's object
    dictionary: 0x6066 is left out where its EDS fixes it at 0 (`has_no_following_error_time`)."""
    cpm = cfg.counts_per_mm
    lim = math.floor(limit_mm * cpm)
    items = [
        (c4.MODES_OF_OPERATION, None, c4.MODE_CSP, "modes of operation: cyclic synchronous position"),
        (c4.SOFTWARE_POSITION_LIMIT, 1, -lim, f"software position limit min (counts; -{limit_mm:g} mm, wrist.toml)"),
        (c4.SOFTWARE_POSITION_LIMIT, 2, lim, f"software position limit max (counts; {limit_mm:g} mm, wrist.toml)"),
        (
            c4.FOLLOWING_ERROR_WINDOW,
            None,
            int(round(cfg.following_error * cpm)),
            f"following error window (counts; following_error = {cfg.following_error:g} mm)",
        ),
        (
            c4.FOLLOWING_ERROR_TIMEOUT,
            None,
            int(round(cfg.following_error_time_s * 1000)),
            f"following error time out (ms; following_error_time_s = {cfg.following_error_time_s:g})",
        ),
        (c4.HOMING_METHOD, None, cfg.homing_method, f"homing method (homing_method = {cfg.homing_method})"),
        (
            c4.HOMING_SPEEDS,
            1,
            int(round(cfg.homing_speed * cpm)),
            f"homing speed, switch (counts/s; homing_speed = {cfg.homing_speed:g} mm/s)",
        ),
        (
            c4.HOMING_SPEEDS,
            2,
            int(round(cfg.homing_latch_speed * cpm)),
            f"homing speed, zero (counts/s; homing_latch_speed = {cfg.homing_latch_speed:g} mm/s)",
        ),
        (
            c4.HOMING_ACCELERATION,
            None,
            int(round(cfg.homing_acceleration * cpm)),
            f"homing acceleration (counts/s^2; homing_acceleration = {cfg.homing_acceleration:g} mm/s^2)",
        ),
        (
            c4.HEARTBEAT_PRODUCER,
            None,
            int(round(cfg.heartbeat_period_s * 1000)),
            f"producer heartbeat time (ms; heartbeat_period_s = {cfg.heartbeat_period_s:g})",
        ),
    ]
    if has_no_following_error_time(od):
        items = [item for item in items if item[0] != c4.FOLLOWING_ERROR_TIMEOUT]
    if watches_heartbeat(od):
        ms = int(round(cfg.rpdo_timeout_s * 1000))
        items.append(
            (
                c4.CONSUMER_HEARTBEAT,
                1,
                consumer_heartbeat(cfg),
                f"consumer heartbeat time: node {cfg.master_node_id}'s within {ms} ms, the drive's watchdog "
                f"(master_node_id, rpdo_timeout_s = {cfg.rpdo_timeout_s:g})",
            )
        )
        if c4.ABORT_CONNECTION_OPTION in od:
            items.append((c4.ABORT_CONNECTION_OPTION, None, 1, "abort connection option code: fault"))
    return items


def write_interpolation_period(node: Any, where: str, cfg: CanOpenConfig, sdo: Any) -> str | None:
    """0x60C2 = the SYNC period: index -3 (ms) where the period is whole ms; a drive that refuses the
    index gets the period in the unit it has fixed (read back; the returned note says so), or a HalError
    when that unit cannot express it. `sdo(index, sub, value)` writes (raising HalError)."""
    period = cfg.cycle_period_s
    value, index = c4.interpolation_period(period)
    sdo(c4.INTERPOLATION_PERIOD, 1, value)
    try:
        node.sdo[c4.INTERPOLATION_PERIOD][2].raw = index
        return None
    except canopen.SdoAbortedError as e:
        refused = e
    try:
        fixed = int(node.sdo[c4.INTERPOLATION_PERIOD][2].raw)
    except (canopen.SdoAbortedError, canopen.SdoCommunicationError) as e:
        raise HalError(f"{where}: 0x60C2:02 = {index} refused ({refused}) and unreadable ({e})") from e
    try:
        value, _ = c4.interpolation_period(period, fixed)
    except ValueError:
        raise HalError(
            f"{where}: 0x60C2:02 is fixed at {fixed} (units of 10^{fixed} s; {index} refused: {refused}), "
            f"which cannot express cycle_period_s = {period!r} s: choose a whole number of those units"
        ) from None
    sdo(c4.INTERPOLATION_PERIOD, 1, value)
    return f"{where}: 0x60C2 index fixed at {fixed}: the period written as {value} x 10^{fixed} s"


def no_watchdog(where: str) -> str:
    return (
        f"{where}: RPDO1 has no event timer (0x1400:05) and the drive consumes no heartbeat (0x1016:01), in its EDS: "
        "it cannot watch the setpoint stream, and wristctl drives a drive only with a watchdog (rpdo_timeout_s); "
        "nothing was moved"
    )


def no_following_error_time(where: str, cfg: CanOpenConfig) -> str:
    return (
        f"{where}: 0x6066 following error time out is fixed at 0 on this drive: it faults as soon as the following "
        f"error exceeds the window (following_error_time_s = {cfg.following_error_time_s:g} not written)"
    )


#: the PDO layout set-up maps: (communication parameter index, mapping index, COB-ID, [(index, sub, bits)])
def pdo_layout(nid: int) -> list[tuple[int, int, int, tuple[tuple[int, int, int], ...]]]:
    return [
        (0x1400, 0x1600, 0x200 + nid, c4.RPDO1),
        (0x1401, 0x1601, 0x300 + nid, c4.RPDO2),
        (0x1800, 0x1A00, 0x180 + nid, c4.TPDO1),
        (0x1801, 0x1A01, 0x280 + nid, c4.TPDO2),
    ]


def configure_pdos(node: Any, nid: int, cfg: CanOpenConfig) -> None:
    """Map the PDOs of hal.cia402 (all synchronous, transmission type 1; RPDO1's event timer the drive's
    watchdog, rpdo_timeout_s) and disable every other PDO of the node. SDO: raises canopen's errors."""
    layout = {1: c4.RPDO1, 2: c4.RPDO2}, {1: c4.TPDO1, 2: c4.TPDO2}
    for maps, pdos, base in ((node.rpdo, layout[0], 0x200), (node.tpdo, layout[1], 0x180)):
        for n, m in (maps.map or {}).items():
            m.clear()
            m.cob_id = base + 0x100 * (n - 1) + nid if n <= 4 else (m.predefined_cob_id or 0)
            m.enabled = n in pdos
            m.trans_type = 1
            for idx, sub, bits in pdos.get(n, ()):
                m.add_variable(idx, sub, bits)
            if maps is node.rpdo and n == 1 and has_rpdo_deadline(node.object_dictionary):
                m.event_timer = int(round(cfg.rpdo_timeout_s * 1000))
            if m.cob_id:
                m.save()


def _poll_for_responses(sdo: Any, poll: Any) -> None:
    """Make an SDO client wait for its answer by reading the bus itself (no receive thread)."""
    import time

    original = sdo.read_response

    def read_response() -> Any:
        deadline = time.monotonic() + sdo.RESPONSE_TIMEOUT
        while sdo.responses.empty() and time.monotonic() < deadline:
            poll()
        if sdo.responses.empty():
            raise canopen.SdoCommunicationError("No SDO response received")
        return original()

    sdo.read_response = read_response


class _Drive:
    """What the master knows of one drive (one axis, one node)."""

    def __init__(self, i: int, nid: int, node: canopen.RemoteNode) -> None:
        self.i = i
        self.node = node
        self.nid = nid
        self.sw = 0
        self.state = c4.State.NOT_READY
        self.pos = 0  # position actual (counts)
        self.vel = 0  # velocity actual (counts/s)
        self.mode_display = 0
        self.error_code = 0
        self.tpdo1 = self.tpdo2 = False  # received at least once
        self.tpdo_age = 0  # SYNCs since the last TPDO1
        self.hb_age = 0  # SYNCs since the last heartbeat
        self.hb_started = False  # its heartbeat has said operational since the last NMT start
        self.present: dict[int, str] = {}  # EMCY codes not yet reported gone
        self.causes = FaultLatch()
        self.homed = False
        self.phase = _NONE
        self.phase_sync = 0
        self.target = 0  # counts
        self.voff = 0  # counts/s
        self.following = False  # the target is the controller's setpoint (else the measured position)
        self.sent: tuple[int, int] | None = None
        self.reset_edge = False
        self.resetting = False  # a fault reset has gone out: the statusword decides
        self.grace_until = 0
        self.error_register = 0  # 0x1001 as the drive's last EMCY gave it
        self.was_enabled = False
        self.cw = 0
        self.watchdog = "rpdo"  # the drive's: its RPDO deadline (0x1400:05), or "heartbeat" (the master's, 0x1016)


@register_backend("canopen")
class CanOpenBackend(MotorBackend):
    """Two CiA 402 drives on a CAN bus in cyclic synchronous position mode (see the module docstring).

    Parameters
    ----------
    hal : HalConfig
        Its ``canopen`` table ([canopen] in hal.toml) gives the bus, the nodes and the drive settings.
    limits : JointLimits
        Software limits of the two motors (mm); also written to the drives' 0x607D.
    """

    def __init__(self, hal: HalConfig, limits: JointLimits) -> None:
        if hal.canopen is None:
            raise HalError("hal.toml: the canopen backend needs a [canopen] table (README: A real drive)")
        cfg: CanOpenConfig = hal.canopen
        self.config = cfg
        self.limits = (float(limits.dl_max[0]), float(limits.dl_max[1]))
        self.cpm = cfg.counts_per_mm
        self.latency_s = 2 * cfg.cycle_period_s
        self._stale = cfg.stale_syncs
        self._hb_syncs = max(1, math.ceil(cfg.heartbeat_timeout_s / cfg.cycle_period_s - 1e-9))
        self._enable_syncs = max(1, math.ceil(cfg.enable_timeout_s / cfg.cycle_period_s - 1e-9))
        self.lifecycle = Lifecycle.DISABLED
        self.t = 0.0
        self._syncs = 0
        self._started = False  # the drives have answered their first SYNC
        self._pending = False  # a period has begun (a read with dt > 0) and had no SYNC yet
        self._enable_sync = 0
        self._bus_error: str | None = None
        try:
            self._bus = self._open_bus(cfg)
        except (can.CanError, OSError, ValueError, ImportError) as e:
            hint = (
                f"; bring it up first: ip link set {cfg.channel} up type can bitrate {cfg.bitrate}"
                if cfg.interface == "socketcan"
                else ""
            )
            raise HalError(f"canopen: cannot open the {cfg.interface} bus {cfg.channel!r}: {e}{hint}") from e
        if cfg.bus_log is not None:
            try:
                logger = open_logger(cfg.bus_log, "bus log")
            except ValueError as e:
                self._bus.shutdown()
                raise HalError(str(e)) from e
            self._bus = LoggedBus(self._bus, logger)  # type: ignore[assignment]
        self.network = canopen.Network(self._bus)  # no thread of its own: the bus is read by us
        try:
            self._drives = []
            for i in range(2):
                node = canopen.RemoteNode(cfg.node_ids[i], c4.load_od(cfg.eds[i], cfg.node_ids[i]))
                node.sdo.RESPONSE_TIMEOUT = cfg.sdo_timeout_s
                _poll_for_responses(node.sdo, self._poll)
                self.network.add_node(node)
                self._drives.append(_Drive(i, cfg.node_ids[i], node))
            for d in self._drives:
                self._configure(d)
        except BaseException:
            self._bus.shutdown()
            raise
        for d in self._drives:
            for m in (d.node.tpdo.map or {}).values():  # canopen's own TPDO handling: not needed, decoded here
                if m.cob_id in self.network.subscribers and m.on_message in self.network.subscribers[m.cob_id]:
                    self.network.unsubscribe(m.cob_id, m.on_message)
            self.network.subscribe(d.node.tpdo[1].cob_id, self._tpdo1_of(d))
            self.network.subscribe(d.node.tpdo[2].cob_id, self._tpdo2_of(d))
            d.node.emcy.add_callback(self._emcy_of(d))
            d.node.nmt.add_heartbeat_callback(self._heartbeat_of(d))
        self._reset_syncs = max(_RESET_GRACE_SYNCS, math.ceil(_RESET_GRACE_S / cfg.cycle_period_s - 1e-9))
        self._operational = False
        self._hb_from = 0
        self._producing = False  # the master's heartbeat: from the loop's first period, with the RPDOs
        self._mhb_syncs = max(1, int(round(cfg.heartbeat_period_s / cfg.cycle_period_s)))
        self._mhb_count = self._mhb_syncs - 1  # (a first heartbeat with the first SYNC it may go with)
        self._mhb_at = -math.inf  # monotonic time of the last: the drive's consumer counts ms, not SYNCs
        self._watched = any(d.watchdog == "heartbeat" for d in self._drives)
        try:
            self._start_nodes()
            self._first_tpdos()
            self._stop_nodes()  # until the loop's first period: no RPDO deadline runs out before it
        except BaseException:
            self._bus.shutdown()
            raise

    def _start_nodes(self) -> None:
        """NMT start: from here an RPDO goes to each drive before every SYNC (CiA 301's RPDO deadline)."""
        for d in self._drives:
            d.node.nmt.state = "OPERATIONAL"
            d.tpdo_age = d.hb_age = 0
            d.hb_started = False
        self._operational = True
        self._hb_from = self._syncs + max(_START_GRACE_SYNCS, self._hb_syncs)

    def _stop_nodes(self) -> None:
        """NMT enter pre-operational: no PDOs, so no RPDO deadline (CiA 301: PDOs live in operational only)."""
        self._operational = False
        for d in self._drives:
            d.node.nmt.state = "PRE-OPERATIONAL"

    def _open_bus(self, cfg: CanOpenConfig) -> can.BusABC:
        return open_bus(cfg)

    # ------------------------------------------------------------ set-up (SDO; outside the loop)
    def _configure(self, d: _Drive) -> None:
        cfg, node = self.config, d.node
        where = f"canopen node {d.nid} (axis {d.i + 1})"

        def sdo(index: int, sub: int | None, value: int) -> None:
            try:
                var = node.sdo[index] if sub is None else node.sdo[index][sub]
                var.raw = value
            except (canopen.SdoAbortedError, canopen.SdoCommunicationError, KeyError) as e:
                raise HalError(
                    f"{where}: cannot write 0x{index:04X}{'' if sub is None else f':{sub:02X}'} = {value!r}: {e}"
                ) from e

        node.nmt.state = "PRE-OPERATIONAL"
        try:
            device = node.sdo[c4.DEVICE_TYPE].raw
        except (canopen.SdoAbortedError, canopen.SdoCommunicationError) as e:
            raise HalError(
                f"{where}: no answer to an SDO read of the device type 0x1000 ({e}); is the drive on "
                f"the bus, powered, at this node id and bit rate?"
            ) from e
        if device & 0xFFFF != 402:
            raise HalError(f"{where}: device type 0x{device:08X} is not a CiA 402 drive")
        if c4.SUPPORTED_MODES in node.object_dictionary:
            modes = node.sdo[c4.SUPPORTED_MODES].raw
            if not modes & c4.SUPPORTED_CSP or not modes & c4.SUPPORTED_HOMING:
                raise HalError(
                    f"{where}: supported drive modes 0x{modes:08X} lack cyclic synchronous position "
                    "(bit 7) or homing (bit 5)"
                )
        if not has_rpdo_deadline(node.object_dictionary) and not watches_heartbeat(node.object_dictionary):
            raise HalError(no_watchdog(where))
        if watches_heartbeat(node.object_dictionary):
            if not cfg.rpdo_timeout_s > cfg.heartbeat_period_s:
                raise HalError(
                    f"{where}: watches the master's heartbeat, sent every heartbeat_period_s = "
                    f"{cfg.heartbeat_period_s:g} s: rpdo_timeout_s = {cfg.rpdo_timeout_s:g} s must exceed it"
                )
            d.watchdog = "heartbeat"
        if c4.CYCLE_PERIOD in node.object_dictionary:
            sdo(c4.CYCLE_PERIOD, None, int(round(cfg.cycle_period_s * 1e6)))
        self._interpolation_period(d, sdo)
        sdo(c4.MODES_OF_OPERATION, None, c4.MODE_CSP)
        for index, sub, value, _what in settings(cfg, self.limits[d.i], node.object_dictionary)[1:]:  # (0x6060 above)
            sdo(index, sub, value)
        if has_no_following_error_time(node.object_dictionary):
            log.info("canopen: %s", no_following_error_time(where, cfg))
        try:
            configure_pdos(node, d.nid, cfg)
        except (canopen.SdoAbortedError, canopen.SdoCommunicationError, KeyError) as e:
            raise HalError(f"{where}: cannot configure the PDO mapping: {e}") from e

    def _interpolation_period(self, d: _Drive, sdo: Any) -> None:
        note = write_interpolation_period(d.node, f"canopen node {d.nid} (axis {d.i + 1})", self.config, sdo)
        if note:
            log.info("canopen: %s", note)

    def _first_tpdos(self) -> None:
        """Clock the bus until every drive has answered with its TPDOs (set-up: may wait)."""
        import time

        deadline = time.monotonic() + max(1.0, 4 * self.config.sdo_timeout_s)
        while not all(d.tpdo1 and d.tpdo2 for d in self._drives):
            if time.monotonic() > deadline:
                missing = [str(d.nid) for d in self._drives if not (d.tpdo1 and d.tpdo2)]
                raise HalError(f"canopen: node {', '.join(missing)} did not answer the SYNC with its TPDOs")
            self._exchange(sync=True)
            self._poll()
        for d in self._drives:
            d.tpdo_age = d.hb_age = 0
            d.target = d.pos
        self._started = True

    # ------------------------------------------------------------ receive (called while draining)
    def _tpdo1_of(self, d: _Drive) -> Any:
        unpack = c4.TPDO1_STRUCT.unpack_from
        size = c4.TPDO1_STRUCT.size

        def on(can_id: int, data: bytes, timestamp: float) -> None:
            if len(data) >= size:
                d.sw, d.pos, d.mode_display = unpack(data)
                d.state = c4.state_of(d.sw)
                d.tpdo1 = True
                d.tpdo_age = 0

        return on

    def _tpdo2_of(self, d: _Drive) -> Any:
        unpack = c4.TPDO2_STRUCT.unpack_from
        size = c4.TPDO2_STRUCT.size

        def on(can_id: int, data: bytes, timestamp: float) -> None:
            if len(data) >= size:
                d.vel, d.error_code = unpack(data)
                d.tpdo2 = True

        return on

    def _emcy_of(self, d: _Drive) -> Any:
        def on(entry: Any) -> None:
            code = entry.code
            d.error_register = entry.register
            if code & 0xFF00 == 0:  # error reset: the cause named in bytes 0-1 (or every cause) has gone
                cleared = struct.unpack_from("<H", bytes(entry.data) + b"\0\0")[0]
                if cleared:
                    d.present.pop(cleared, None)
                else:
                    d.present.clear()
                return
            name = c4.error_name(code)
            if code == c4.ERR_HEARTBEAT and d.watchdog == "heartbeat":  # its consumer: this master's heartbeat
                name = "the master's heartbeat missed: no setpoint (drive watchdog, 0x1016; communication)"
            d.present[code] = name
            self._latch(
                d,
                c4.fault_code(code),
                f"axis {d.i + 1}: {name} (EMCY 0x{code:04X} from node {d.nid}, error register 0x{entry.register:02X})",
            )

        return on

    def _heartbeat_of(self, d: _Drive) -> Any:
        def on(state: int) -> None:
            d.hb_age = 0
            if state == NMT_OPERATIONAL:
                d.hb_started = True
            elif self._operational and (d.hb_started or self._syncs >= self._hb_from):
                # (until the node first says operational, within the heartbeat consumer time: CiA 301 bounds
                # no time for an NMT start to take effect, and one sent before the start may still come)
                self._latch(
                    d,
                    FaultCode.INTERNAL,
                    f"axis {d.i + 1}: node {d.nid} reports NMT state "
                    f"{NMT_NAMES.get(state, state)} (a restart loses its set-up)",
                )

        return on

    def _dispatch(self, msg: can.Message) -> None:
        if not msg.is_error_frame and not msg.is_remote_frame:
            self.network.notify(msg.arbitration_id, msg.data, msg.timestamp)

    def _poll(self) -> None:
        """Set-up only: wait a little for a frame, then handle every one received."""
        msg = self._bus.recv(0.005)
        if msg is not None:
            self._dispatch(msg)
            self._drain()

    def _drain(self) -> None:
        """Handle every frame received so far (never waits)."""
        bus = self._bus
        try:
            for _ in range(_MAX_FRAMES_PER_DRAIN):
                msg = bus.recv(0.0)
                if msg is None:
                    return
                self._dispatch(msg)
        except Exception as e:  # noqa: BLE001  (a bus error must reach the fault, not the loop)
            self._bus_fault(f"cannot receive on the bus: {e}")

    # ------------------------------------------------------------ send
    def _send(self, cob_id: int, data: bytes) -> None:
        try:
            self._bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))
        except Exception as e:  # noqa: BLE001
            self._bus_fault(f"cannot send on the bus: {e}")

    def _bus_fault(self, why: str) -> None:
        if self._bus_error is None:
            self._bus_error = why
            log.error("canopen: %s", why)
        for d in self._drives:
            self._latch(d, FaultCode.COMM_TIMEOUT, f"axis {d.i + 1}: {why} (communication)")

    def _control(self, d: _Drive) -> tuple[int, int]:
        """The controlword and mode of operation for this period: one step of the state machine."""
        if d.reset_edge:
            if d.state is c4.State.FAULT:  # (not in fault reaction: the drive would not take it)
                if not d.resetting:
                    if d.cw & c4.CW_FAULT_RESET:  # bit 7 still high from before: low first, for a rising edge
                        return c4.DISABLE_VOLTAGE, c4.MODE_CSP
                    d.resetting = True
                    d.grace_until = self._syncs + self._reset_syncs
                return c4.CW_FAULT_RESET, c4.MODE_CSP  # held while the drive is in Fault
            if d.resetting and d.state is not c4.State.FAULT_REACTION_ACTIVE:  # out of Fault: the reset worked
                d.reset_edge = d.resetting = False
                d.present.clear()  # the drive says so, whatever its EMCYs said
        st = d.state
        mode = c4.MODE_CSP
        if self.lifecycle is Lifecycle.ENABLED:
            if st is c4.State.SWITCH_ON_DISABLED:
                cw = c4.SHUTDOWN
            elif st is c4.State.READY_TO_SWITCH_ON:
                cw = c4.SWITCH_ON
            elif st is c4.State.SWITCHED_ON or st is c4.State.OPERATION_ENABLED:
                cw = c4.ENABLE_OPERATION
            else:
                cw = c4.DISABLE_VOLTAGE
            if st is c4.State.OPERATION_ENABLED:
                ph = d.phase
                if ph in (_MODE, _START, _RUNNING, _HALTING):
                    mode = c4.MODE_HOMING
                if ph in (_START, _RUNNING):
                    cw |= c4.CW_HOMING_START
                elif ph == _HALTING:
                    cw |= c4.CW_HOMING_START | c4.CW_HALT
        elif st is c4.State.OPERATION_ENABLED or (st is c4.State.QUICK_STOP_ACTIVE and not d.sw & c4.SW_TARGET_REACHED):
            cw = c4.QUICK_STOP  # then, once stopped, disable voltage
        else:
            cw = c4.DISABLE_VOLTAGE
        return cw, mode

    def _exchange(self, sync: bool, rpdos: bool = True) -> None:
        """Each drive's RPDOs (unless not `rpdos`), then the SYNC.

        In NMT operational every SYNC has its RPDOs before it: a CSP drive takes a target each cycle,
        and CiA 301 watches the RPDO deadline (0x1400:05) in operational, whatever the CiA 402 state;
        while not enabled the target is where the drive is. The one exception is read's SYNC of a
        period without a write while ENABLED: it goes without them unless the controlword changes, so
        that a controller that stops writing is stopped by the drive's own deadline (its watchdog)."""
        pack1, pack2 = c4.RPDO1_STRUCT.pack, c4.RPDO2_STRUCT.pack
        for d in self._drives:
            cw, mode = self._control(d)
            d.cw = cw
            if not (d.following and self.lifecycle is Lifecycle.ENABLED):
                d.target, d.voff = d.pos, 0
            if rpdos or (cw, mode) != d.sent:  # (a changed controlword always goes: a halt, a quick stop)
                d.sent = (cw, mode)
                self._send(0x200 + d.nid, pack1(cw, d.target, mode))
                self._send(0x300 + d.nid, pack2(d.voff))
        if sync:
            self._pending = False
            self._syncs += 1
            for d in self._drives:
                d.tpdo_age += 1
                d.hb_age += 1
            if rpdos and self._producing and self._watched:  # the heartbeat goes with the RPDOs, and stops with them
                self._mhb_count += 1
                now = time.monotonic()  # every heartbeat_period_s SYNCs, and at least every heartbeat_period_s
                if self._mhb_count >= self._mhb_syncs or now - self._mhb_at >= self.config.heartbeat_period_s:
                    self._mhb_count, self._mhb_at = 0, now
                    self._send(0x700 + self.config.master_node_id, bytes([NMT_OPERATIONAL]))
            self._send(c4.SYNC_ID, b"")

    # ------------------------------------------------------------ monitoring (after each drain)
    def _monitor(self) -> None:
        enabled = self.lifecycle is Lifecycle.ENABLED
        for d in self._drives:
            if d.tpdo_age > self._stale:
                self._latch(
                    d,
                    FaultCode.COMM_TIMEOUT,
                    f"axis {d.i + 1}: no TPDO from node {d.nid} for {d.tpdo_age} SYNCs: communication lost",
                )
            if d.hb_age > self._hb_syncs:
                self._latch(
                    d,
                    FaultCode.COMM_TIMEOUT,
                    f"axis {d.i + 1}: heartbeat of node {d.nid} missed for "
                    f"{d.hb_age * self.config.cycle_period_s * 1e3:.0f} ms (consumer time "
                    f"{self.config.heartbeat_timeout_s * 1e3:.0f} ms): communication lost",
                )
            st = d.state
            if st in (c4.State.FAULT, c4.State.FAULT_REACTION_ACTIVE) and self._syncs >= d.grace_until:
                code = d.error_code
                said = (
                    f"error code 0x{code:04X} {c4.error_name(code)} (0x603F)" if code else "no error code (0x603F = 0)"
                )
                where = f"statusword 0x{d.sw:04X}, error register 0x{d.error_register:02X}"
                if d.resetting:
                    text = f"axis {d.i + 1}: node {d.nid} still in Fault after its fault reset: {said} ({where})"
                    d.reset_edge = d.resetting = False
                elif code:
                    text = f"axis {d.i + 1}: drive fault, {said} ({where})"
                else:
                    text = f"axis {d.i + 1}: drive in fault without an error code ({where})"
                self._latch(d, c4.fault_code(code) if code else FaultCode.INTERNAL, text)
            if not enabled:
                d.was_enabled = False
                continue
            if st is c4.State.OPERATION_ENABLED:
                d.was_enabled = True
            elif d.was_enabled and st not in (c4.State.FAULT, c4.State.FAULT_REACTION_ACTIVE):
                self._latch(
                    d,
                    FaultCode.INTERNAL,
                    f"axis {d.i + 1}: the drive left operation enabled (now {st.value}, statusword 0x{d.sw:04X})",
                )
            elif not d.was_enabled and self._syncs - self._enable_sync > self._enable_syncs:
                self._latch(
                    d,
                    FaultCode.INTERNAL,
                    f"axis {d.i + 1}: the drive did not reach operation enabled "
                    f"within {self.config.enable_timeout_s} s (it is {st.value}, statusword 0x{d.sw:04X})",
                )
            self._homing(d)

    def _homing(self, d: _Drive) -> None:
        ph, sw, st = d.phase, d.sw, d.state
        if ph == _NONE or self.lifecycle is not Lifecycle.ENABLED:
            return
        if st is not c4.State.OPERATION_ENABLED:
            if d.was_enabled:
                d.phase = _NONE
            return
        homing_mode = d.mode_display == c4.MODE_HOMING
        attained = sw & c4.SW_OMS12 and sw & c4.SW_TARGET_REACHED
        if ph == _REQUEST:
            d.phase = _MODE
        elif ph == _MODE and homing_mode:
            d.phase, d.phase_sync = _START, self._syncs
        elif ph in (_START, _RUNNING) and homing_mode:
            if sw & c4.SW_OMS13:
                d.phase = _LEAVING
                self._latch(
                    d,
                    FaultCode.INTERNAL,
                    f"axis {d.i + 1}: homing error (method {self.config.homing_method}, statusword 0x{sw:04X})",
                )
            elif ph == _START and not sw & c4.SW_OMS12:
                d.phase = _RUNNING
            elif attained and (
                ph == _RUNNING
                or (self.config.homing_method in _HOMING_HERE and self._syncs - d.phase_sync >= _ATTAINED_AFTER_SYNCS)
            ):  # a homing that moves is over once bit 12 has dropped and come back: a drive may keep the
                # previous homing's "attained" while the new one starts; one that homes here may never drop it
                d.phase = _FINISH
        elif ph == _FINISH and d.mode_display == c4.MODE_CSP:
            d.phase, d.homed = _NONE, True
        elif ph == _HALTING and homing_mode and sw & c4.SW_TARGET_REACHED and d.vel == 0:
            d.phase = _LEAVING
        elif ph == _LEAVING and d.mode_display == c4.MODE_CSP:
            d.phase = _NONE

    # ------------------------------------------------------------ faults
    def _latch(self, d: _Drive, code: FaultCode, text: str) -> None:
        if d.causes.latch(code, text):
            log.warning("canopen: %s", text)
        if code is FaultCode.ENCODER:
            d.homed = False
        for x in self._drives:
            if x.phase != _NONE:
                x.phase = _NONE
                x.homed = False
            x.following = False
        self.lifecycle = Lifecycle.FAULT

    def _silent(self, d: _Drive) -> bool:
        """What the controller sees itself: the node does not answer (or the bus is broken)."""
        return d.tpdo_age > self._stale or d.hb_age > self._hb_syncs or self._bus_error is not None

    def _persists(self, d: _Drive, code: FaultCode) -> bool:
        """Whether a cause is present: the node silent, or an EMCY code the drive has not said is gone."""
        if code is FaultCode.FOLLOWING_ERROR:
            return False
        if code is FaultCode.COMM_TIMEOUT and self._silent(d):
            return True
        return any(c4.fault_code(c) is code for c in d.present)

    def _latches(self) -> list[tuple[FaultLatch, Persists]]:
        return [(d.causes, functools.partial(self._persists, d)) for d in self._drives]

    # ------------------------------------------------------------ lifecycle
    def enable(self) -> Status:
        self._drain()
        self._monitor()
        if self.lifecycle is Lifecycle.FAULT:
            return enable_refused(self._latches())
        if self.lifecycle is Lifecycle.ENABLED:
            return Status(True)
        self.lifecycle = Lifecycle.ENABLED
        self._enable_sync = self._syncs
        for d in self._drives:
            d.was_enabled = False
            d.following = False
            d.phase = _NONE
        return Status(True)

    def disable(self) -> Status:
        for d in self._drives:
            if d.phase != _NONE:
                d.phase, d.homed = _NONE, False if d.phase in _HOMING_PHASES else d.homed
            d.following = False
        if self.lifecycle is Lifecycle.ENABLED:
            self.lifecycle = Lifecycle.DISABLED
        return Status(True)

    def reset(self) -> Status:
        """Each drive whose statusword says Fault gets its fault reset (controlword bit 7, rising edge), whether
        or not its EMCY has cleared (many drives send EMCY 0x0000 only at the fault reset): the drive's
        statusword then decides, a drive still in Fault a few SYNCs later faults again naming its error code.
        Refused while a cause the controller sees itself persists: a silent node, a broken bus."""
        self._drain()
        self._monitor()
        if self.lifecycle is not Lifecycle.FAULT:
            return Status(True)

        def is_comm(code: FaultCode) -> bool:
            return code is FaultCode.COMM_TIMEOUT

        silent = [text for d in self._drives if self._silent(d) for text in d.causes.present(is_comm)]
        if silent:
            return Status(
                False,
                f"reset refused: the cause persists ({'; '.join(silent)}): fault kept; a node that does not "
                "answer cannot take its fault reset (check its power and the bus)",
            )
        resets = []
        for d in self._drives:
            d.causes.clear()
            if d.state in (c4.State.FAULT, c4.State.FAULT_REACTION_ACTIVE):
                d.reset_edge, d.resetting = True, False
                d.grace_until = 1 << 62  # until the fault reset has gone out (then the drive's time to act)
                resets.append(f"node {d.nid}")
        self._bus_error = None
        self.lifecycle = Lifecycle.DISABLED
        return Status(
            True, f"fault reset sent to {', '.join(resets)}: the drives' statuswords decide" if resets else None
        )

    def home(self) -> Status:
        self._drain()
        self._monitor()
        if self.lifecycle is not Lifecycle.ENABLED:
            return Status(False, f"homing needs the drive ENABLED, it is {self.lifecycle.value}")
        for d in self._drives:
            d.phase, d.homed, d.following = _REQUEST, False, False
        return Status(True)

    def halt(self) -> Status:
        """Set the halt bit of a homing drive; back in CSP, holding, once it has stopped (not homed)."""
        self._drain()
        if self.lifecycle is not Lifecycle.ENABLED:
            return Status(True)
        stopped = []
        for d in self._drives:
            if d.phase in _HOMING_PHASES:
                d.phase = _HALTING if d.phase in (_START, _RUNNING) else _LEAVING
                d.homed = False
                stopped.append(str(d.i + 1))
        return Status(True, f"homing abandoned on axis {', '.join(stopped)}" if stopped else None)

    # ------------------------------------------------------------ cyclic
    def read(self, t: float, dt: float) -> MotorState:
        try:
            period = type(dt) is float and 0.0 < dt < math.inf
            if not period:
                try:
                    period = bool(0.0 < float(dt) < math.inf) and not isinstance(dt, bool)
                except Exception:  # noqa: BLE001
                    period = False
            if period:
                if not self._operational:
                    self._start_nodes()  # the loop's first period: from now on an RPDO before every SYNC
                    self._producing = True  # and the master's heartbeat with them, the first at once
                    self._mhb_count = self._mhb_syncs - 1
                if self._pending:  # the SYNC of a period without a write (while ENABLED: without RPDOs)
                    fed = self.lifecycle is not Lifecycle.ENABLED or self._syncs - self._enable_sync < 1
                    self._exchange(sync=True, rpdos=fed)
                self._pending = True
            self._drain()
            self._monitor()
            if type(t) is float and math.isfinite(t):
                self.t = t
        except Exception as e:  # noqa: BLE001  (read never raises)
            log.exception("canopen read")
            for d in self._drives:
                self._latch(d, FaultCode.INTERNAL, f"axis {d.i + 1}: internal error in read: {e!r}")
        return self._state()

    def write(self, t: float, dt: float, command: MotorCommand) -> WriteStatus:
        values = plain_setpoint(command) or setpoint(command)
        if isinstance(values, str):
            return WriteStatus(False, message=values)
        if self.lifecycle is not Lifecycle.ENABLED:
            return WriteStatus(False, message=f"drive is {self.lifecycle.value}: setpoint ignored")
        clamped = [False, False]
        notes = []
        cpm = self.cpm
        for i, d in enumerate(self._drives):
            if d.phase != _NONE:
                notes.append(f"axis {i + 1} {'homing' if d.phase in _HOMING_PHASES else 'halting'}: setpoint ignored")
                continue
            p, clamped[i] = clamp_setpoint(i, values[i], self.limits[i], notes)
            if clamped[i]:
                values[2 + i] = 0.0  # no feed-forward into the limit
            if d.state is c4.State.OPERATION_ENABLED and d.mode_display == c4.MODE_CSP and d.was_enabled:
                d.following = True
                d.target = int(round(p * cpm))
                d.voff = int(round(max(-1e9, min(1e9, values[2 + i] * cpm))))
        try:
            self._exchange(sync=self._pending)
        except Exception as e:  # noqa: BLE001
            log.exception("canopen write")
            return WriteStatus(False, message=f"internal error while sending: {e!r}")
        return WriteStatus(True, (clamped[0], clamped[1]), "; ".join(notes) or None)

    def _state(self) -> MotorState:
        cpm = self.cpm
        axes = []
        for d in self._drives:
            axes.append(
                AxisState(
                    position=d.pos / cpm,
                    velocity=d.vel / cpm,
                    enabled=d.state is c4.State.OPERATION_ENABLED and self.lifecycle is Lifecycle.ENABLED,
                    homed=d.homed,
                    homing=d.phase in _HOMING_PHASES,
                    at_limit=any(c4.fault_code(c) is FaultCode.LIMIT_SWITCH for c in d.present),
                    fault=d.causes.fault,
                    fault_text=d.causes.text(functools.partial(self._persists, d)) if d.causes else None,
                )
            )
        return MotorState(self.t, self.lifecycle, (axes[0], axes[1]))

    def close(self) -> None:
        """Disable voltage on both drives, stop them (NMT), release the bus; never raises."""
        bus = getattr(self, "_bus", None)
        if bus is None:
            return
        with contextlib.suppress(Exception):
            for d in self._drives:
                self._send(0x200 + d.nid, c4.RPDO1_STRUCT.pack(c4.DISABLE_VOLTAGE, d.pos, c4.MODE_CSP))
            self._send(c4.SYNC_ID, b"")
        with contextlib.suppress(Exception):  # no more RPDOs: out of operational, where their deadline runs
            for d in self._drives:
                self._send(0x000, bytes([0x80, d.nid]))  # NMT enter pre-operational
        for d in self._drives:  # no more heartbeats of the master's either: its consumer off (SDO, best effort)
            if d.watchdog == "heartbeat":
                with contextlib.suppress(Exception):
                    d.node.sdo[c4.CONSUMER_HEARTBEAT][1].raw = 0
        with contextlib.suppress(Exception):
            bus.shutdown()
        self._bus = None  # type: ignore[assignment]
