"""`wristctl canopen`: the commissioning command a lab runs first on a CANopen bus (docs/canopen.md).

It scans each node of hal.toml's [canopen] (NMT state and heartbeat, device type 0x1000, identity
0x1018, supported modes 0x6502), writes what `wristctl run` would write at set-up (unless
``--read-only``) and reads it all back, comparing with hal.toml, and, only with ``--jog``, moves each
axis a little (enabled, at low speed, there and back) to check that it moves the way and the distance
hal.toml's counts per mm say. It prints one line per check: ``ok``, ``note`` (a difference set-up
mends) or ``FAIL`` with the fix. ``--bus-log FILE`` records the bus with python-can's loggers (the
suffix chooses: .asc, .blf, .log candump, .csv, .trc). Nothing moves without ``--jog``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from wristctl.config import HalConfig, JointLimits

_SCAN_HEARTBEATS = 4  # heartbeats awaited to measure the period
_SUPPORTED_HOMING = 0x60E3  # CiA 402 supported homing methods (an array of INTEGER8)


@dataclass(frozen=True)
class Line:
    """One line of the report: `level` ok | note | FAIL, what was found, and for a FAIL the fix."""

    level: str
    text: str
    fix: str | None = None

    def render(self) -> str:
        return f"{self.level:<5} {self.text}" + (f"\n      fix: {self.fix}" if self.fix else "")


@dataclass
class Report:
    lines: list[Line] = dataclasses.field(default_factory=list)

    def ok(self, text: str) -> None:
        self.lines.append(Line("ok", text))

    def note(self, text: str) -> None:
        self.lines.append(Line("note", text))

    def fail(self, text: str, fix: str) -> None:
        self.lines.append(Line("FAIL", text, fix))

    @property
    def failed(self) -> bool:
        return any(line.level == "FAIL" for line in self.lines)

    def render(self) -> str:
        return "\n".join(line.render() for line in self.lines)


class Commissioning:
    """The bus of [canopen], its nodes, and (`emulate`) two emulated drives on it in a thread of their own.

    Blocking SDO is fine here: no control loop runs. The bus is clocked by SYNCs at cycle_period_s, as
    `wristctl run` clocks it, only while heartbeats are awaited (an emulated drive's time and heartbeat
    count SYNCs); the SDO transfers go on a quiet bus.
    """

    def __init__(self, hal: HalConfig, limits: JointLimits, emulate: bool = False, bus_log: Path | None = None):
        import can
        import canopen

        from wristctl.hal import HalError
        from wristctl.hal import cia402 as c4
        from wristctl.hal.canopen import open_bus

        if hal.canopen is None:
            raise HalError("hal.toml: `wristctl canopen` needs a [canopen] table (docs/canopen.md)")
        self.hal, self.cfg, self.limits = hal, hal.canopen, (float(limits.dl_max[0]), float(limits.dl_max[1]))
        self.jl = limits
        self.emulator: Any = None
        self._log_notifier: Any = None
        self._log_bus: Any = None
        self._logger: Any = None
        cfg = self.cfg
        try:
            if emulate:
                from wristctl.hal.canopen import DriveEmulator

                # on a virtual bus in lockstep (answered in the sender's thread: never starved by this process)
                self.emulator = DriveEmulator(hal, limits, lockstep=cfg.interface == "virtual")
            if bus_log is not None:  # a bus handle of its own: it hears this process's frames too
                self._logger = can.Logger(str(bus_log))
                self._log_bus = open_bus(cfg)
                self._log_notifier = can.Notifier(self._log_bus, [self._logger], 0.1)
            self.network = canopen.Network(open_bus(cfg))
            self.network.connect()
        except (can.CanError, OSError, ValueError, ImportError) as e:
            self.close()
            raise HalError(f"canopen: cannot open the {cfg.interface} bus {cfg.channel!r}: {e}") from e
        self.nodes = []
        self.heartbeats: dict[int, list[tuple[float, int]]] = {}
        for i in range(2):
            nid = cfg.node_ids[i]
            node = canopen.RemoteNode(nid, c4.load_od(cfg.eds[i], nid))
            node.sdo.RESPONSE_TIMEOUT = cfg.sdo_timeout_s
            self.network.add_node(node)
            self.nodes.append(node)
            self.heartbeats[nid] = []
            node.nmt.add_heartbeat_callback(self._heard(nid))

    # ------------------------------------------------------------ helpers
    def _heard(self, nid: int) -> Any:
        def on(state: int) -> None:
            self.heartbeats[nid].append((time.monotonic(), state))

        return on

    def _read(self, node: Any, index: int, sub: int | None = None) -> int:
        od = node.object_dictionary
        if index in od:
            var = node.sdo[index] if sub is None else node.sdo[index][sub]
            return int(var.raw)
        return int.from_bytes(node.sdo.upload(index, sub or 0), "little")

    @contextlib.contextmanager
    def _clocked(self) -> Iterator[None]:
        self.network.sync.start(self.cfg.cycle_period_s)
        try:
            yield
        finally:
            self.network.sync.stop()  # type: ignore[no-untyped-call]

    def _wait_heartbeats(self, nid: int, since: float, count: int, timeout: float) -> list[tuple[float, int]]:
        with self._clocked():
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                seen = [h for h in self.heartbeats[nid] if h[0] >= since]
                if len(seen) >= count:
                    return seen
                time.sleep(0.005)
            return [h for h in self.heartbeats[nid] if h[0] >= since]

    # ------------------------------------------------------------ the checks
    def run(self, read_only: bool = False, jog: bool = False, jog_mm: float = 0.1, jog_speed: float = 0.5) -> Report:
        cfg = self.cfg
        r = Report()
        r.ok(
            f"bus {cfg.interface} {cfg.channel!r} at {cfg.bitrate} bit/s; nodes {cfg.node_ids[0]} (axis 1) and "
            f"{cfg.node_ids[1]} (axis 2); SYNC every {cfg.cycle_period_s * 1e3:g} ms"
        )
        profile = cfg.profile
        if profile is not None:
            r.ok(f"drive profile {profile.key!r}: {profile.name} ({profile.source.name})")
            for text in profile.notes:
                r.note(f"{profile.name}: {text}")
        present = []
        for i, node in enumerate(self.nodes):
            if self._scan(r, i, node):
                present.append(i)
        for i in present:
            self._setup(r, i, self.nodes[i], read_only)
        if jog:
            if len(present) == 2 and not r.failed:
                self._jog(r, jog_mm, jog_speed)
            else:
                r.fail("jog not done: a check above failed", "mend the failures above, then run --jog again")
        r.lines.append(
            Line("FAIL" if r.failed else "ok", "commissioning " + ("found problems (above)" if r.failed else "passed"))
        )
        return r

    def _scan(self, r: Report, i: int, node: Any) -> bool:
        import canopen

        from wristctl.hal import cia402 as c4

        cfg, nid = self.cfg, node.id
        who = f"node {nid} (axis {i + 1})"
        try:
            device = self._read(node, c4.DEVICE_TYPE)
        except (canopen.SdoAbortedError, canopen.SdoCommunicationError) as e:
            r.fail(
                f"{who}: no answer to an SDO read of the device type 0x1000 ({e})",
                f"check the drive is powered and on the bus, its node id is {nid} (node_ids in hal.toml) and its "
                f"bit rate {cfg.bitrate}, and the bus is terminated (120 ohm at both ends)",
            )
            return False
        if device & 0xFFFF == 402:
            r.ok(f"{who}: device type 0x{device:08X}: CiA 402 drive")
        else:
            r.fail(
                f"{who}: device type 0x{device:08X} is not a CiA 402 drive (profile {device & 0xFFFF})",
                f"node_ids in hal.toml: is node {nid} the drive of axis {i + 1}?",
            )
        ident, read = [], {}
        for sub, name in ((1, "vendor"), (2, "product"), (3, "revision"), (4, "serial")):
            try:
                read[sub] = self._read(node, 0x1018, sub)
                ident.append(f"{name} 0x{read[sub]:08X}")
            except (canopen.SdoAbortedError, canopen.SdoCommunicationError, KeyError):
                ident.append(f"{name} unreadable")
        vendor, product = read.get(1), read.get(2)
        r.ok(f"{who}: identity 0x1018: {', '.join(ident)}")
        profile = cfg.profile
        if profile is not None and profile.product_code is not None and profile.vendor_id in (None, vendor):
            if product == profile.product_code:
                r.ok(f"{who}: product 0x{product:08X} is the profiled model's ({profile.source.name})")
            else:
                r.note(
                    f"{who}: product {_hex(product)} is not the profiled model's 0x{profile.product_code:08X} "
                    f"({profile.source.name}): another {profile.name} model; its EDS may differ from the profile's"
                )
        if profile is not None and profile.vendor_id is not None:
            if vendor == profile.vendor_id:
                r.ok(f"{who}: vendor 0x{vendor:08X} is {profile.name}'s (profile {profile.key!r})")
            else:
                r.fail(
                    f"{who}: vendor {_hex(vendor)} is not {profile.name}'s 0x{profile.vendor_id:08X} "
                    f"(hal.toml profile = {profile.key!r})",
                    f"set profile in hal.toml to this drive's family (or remove it); if the drive is a {profile.name}, "
                    f"correct vendor_id in {profile.source.name}",
                )
        try:
            modes = self._read(node, c4.SUPPORTED_MODES)
            names = [n for bit, n in ((7, "CSP"), (5, "homing"), (8, "CSV"), (9, "CST"), (0, "PP")) if modes >> bit & 1]
            if modes & c4.SUPPORTED_CSP and modes & c4.SUPPORTED_HOMING:
                r.ok(f"{who}: supported modes 0x6502 = 0x{modes:08X} ({', '.join(names)})")
            else:
                r.fail(
                    f"{who}: supported modes 0x6502 = 0x{modes:08X} lack cyclic synchronous position (bit 7) or "
                    "homing (bit 5)",
                    "wristctl drives CSP (mode 8) and homes in mode 6: use a drive (or firmware) that has both",
                )
        except (canopen.SdoAbortedError, canopen.SdoCommunicationError) as e:
            r.note(f"{who}: supported modes 0x6502 unreadable ({e}); set-up then assumes CSP and homing")
        self._homing_methods(r, who, node)
        try:
            hb_ms = self._read(node, c4.HEARTBEAT_PRODUCER)
        except (canopen.SdoAbortedError, canopen.SdoCommunicationError) as e:
            r.fail(
                f"{who}: producer heartbeat time 0x1017 unreadable ({e})", "a drive without heartbeat is not supported"
            )
            return True
        if hb_ms == 0:
            r.note(f"{who}: heartbeat off (0x1017 = 0): set-up turns it on")
        else:
            seen = self._wait_heartbeats(nid, time.monotonic(), 2, 3 * hb_ms / 1000 + 0.2)
            state = seen[-1][1] if seen else None
            r.ok(f"{who}: heartbeat every {hb_ms} ms (0x1017), NMT state {_nmt(state)}") if seen else r.fail(
                f"{who}: 0x1017 = {hb_ms} ms but no heartbeat heard", "check the drive's heartbeat producer"
            )
        return True

    def _homing_methods(self, r: Report, who: str, node: Any) -> None:
        """The homing methods the drive offers (0x60E3, where its EDS has it) against hal.toml's and the profile's."""
        import canopen

        cfg, profile = self.cfg, self.cfg.profile
        method = cfg.homing_method
        if _SUPPORTED_HOMING not in node.object_dictionary:
            if profile is not None:
                listed = "" if profile.homing_methods is None else f" against {profile.source.name}'s list only"
                r.note(
                    f"{who}: the drive does not list its homing methods (no 0x60E3 in its EDS): homing_method = "
                    f"{method} checked{listed or ' against nothing'}; its manual's 0x6098 table says"
                )
            return
        try:
            count = self._read(node, _SUPPORTED_HOMING, 0)
            offered = [self._signed8(self._read(node, _SUPPORTED_HOMING, k)) for k in range(1, count + 1)]
        except (canopen.SdoAbortedError, canopen.SdoCommunicationError, KeyError) as e:
            r.note(f"{who}: supported homing methods 0x60E3 unreadable ({e}): homing_method = {method} unchecked")
            return
        text = f"{who}: supported homing methods 0x60E3: {', '.join(map(str, offered))}"
        if method in offered:
            r.ok(f"{text}; homing_method = {method} among them")
        else:
            r.fail(
                f"{text}; not homing_method = {method} (hal.toml)",
                "set homing_method in hal.toml to one the drive offers, for the switches the axes have",
            )
        if profile is not None and profile.homing_methods is not None and set(profile.homing_methods) != set(offered):
            r.note(
                f"{who}: {profile.source.name} lists homing methods {', '.join(map(str, profile.homing_methods))}, "
                f"the drive offers others: correct homing_methods in {profile.source.name} (its firmware's)"
            )

    @staticmethod
    def _signed8(v: int) -> int:
        return v - 256 if v > 127 else v

    def _setup(self, r: Report, i: int, node: Any, read_only: bool) -> None:
        import canopen

        from wristctl.hal import HalError
        from wristctl.hal import cia402 as c4
        from wristctl.hal.canopen import (
            configure_pdos,
            has_no_following_error_time,
            has_rpdo_deadline,
            no_following_error_time,
            no_watchdog,
            pdo_layout,
            settings,
            watches_heartbeat,
            write_interpolation_period,
        )

        cfg, nid = self.cfg, node.id
        who = f"node {nid} (axis {i + 1})"
        errors = (canopen.SdoAbortedError, canopen.SdoCommunicationError, KeyError)
        if not read_only:
            node.nmt.state = "PRE-OPERATIONAL"

            def sdo(index: int, sub: int | None, value: int) -> None:
                try:
                    var = node.sdo[index] if sub is None else node.sdo[index][sub]
                    var.raw = value
                except errors as e:
                    raise HalError(
                        f"{who}: cannot write 0x{index:04X}{'' if sub is None else f':{sub:02X}'} = {value}: {e}"
                    ) from e

            writes: list[tuple[str, Any]] = []
            if c4.CYCLE_PERIOD in node.object_dictionary:
                writes.append(("0x1006", lambda: sdo(c4.CYCLE_PERIOD, None, round(cfg.cycle_period_s * 1e6))))
            writes.append(("0x60C2", lambda: write_interpolation_period(node, who, cfg, sdo)))
            for index, sub, value, _ in settings(cfg, self.limits[i], node.object_dictionary):
                writes.append((f"0x{index:04X}", lambda index=index, sub=sub, value=value: sdo(index, sub, value)))
            writes.append(("PDO mapping", lambda: configure_pdos(node, nid, cfg)))
            for what, write in writes:
                try:
                    note = write()
                    if isinstance(note, str):
                        r.note(note)
                except HalError as e:
                    r.fail(f"{e}", _fix_of_write(what))
                except errors as e:
                    r.fail(f"{who}: cannot write the {what}: {e}", _fix_of_write(what))

        # read back and compare with hal.toml
        def compare(text: str, drive: int | None, wanted: int, fix: str) -> None:
            if drive == wanted:
                r.ok(f"{who}: {text} = {wanted}")
            elif read_only:
                r.note(f"{who}: {text}: the drive holds {drive}, set-up writes {wanted}")
            else:
                r.fail(f"{who}: {text}: the drive holds {drive} after set-up wrote {wanted}", fix)

        def read(index: int, sub: int | None = None) -> int | None:
            try:
                return self._read(node, index, sub)
            except errors:
                return None

        period = cfg.cycle_period_s
        ip_value, ip_index = read(c4.INTERPOLATION_PERIOD, 1), read(c4.INTERPOLATION_PERIOD, 2)
        if ip_index is not None and ip_index > 127:
            ip_index -= 256
        have = None if ip_value is None or ip_index is None else ip_value * 10.0**ip_index
        text = f"{who}: interpolation period 0x60C2 = {ip_value} x 10^{ip_index} s"
        if have is not None and math.isclose(have, period, rel_tol=1e-9):
            r.ok(f"{text} (cycle_period_s = {period:g})")
        elif read_only:
            r.note(f"{text}, not cycle_period_s = {period:g} s: set-up writes it")
        else:
            r.fail(
                f"{text}, not cycle_period_s = {period:g} s",
                "set cycle_period_s to a period the drive's 0x60C2 unit expresses",
            )
        od = node.object_dictionary
        if has_no_following_error_time(od):
            r.note(no_following_error_time(who, cfg))
        for idx, sub, wanted, text in settings(cfg, self.limits[i], od):
            compare(f"0x{idx:04X}{'' if sub is None else f':{sub:02X}'} {text}", read(idx, sub), wanted, _fix_of(idx))
        for com, mapping, cob, objects in pdo_layout(nid):
            kind = "RPDO" if com < 0x1800 else "TPDO"
            name = f"{kind}{(com & 0xFF) + 1}"
            entries = [read(mapping, k) for k in range(1, (read(mapping, 0) or 0) + 1)]
            want = [(idx << 16) | (sub << 8) | bits for idx, sub, bits in objects]
            cob_have = read(com, 1)
            ok = entries == want and cob_have is not None and cob_have & 0x7FF == cob and not cob_have >> 31
            ok = ok and read(com, 2) == 1
            if com == 0x1400 and has_rpdo_deadline(od):
                ok = ok and read(com, 5) == round(cfg.rpdo_timeout_s * 1000)
            elif com == 0x1400:
                ok = ok and watches_heartbeat(od)
            mapped = ", ".join(f"0x{e >> 16:04X}" for e in entries if e is not None) or "nothing"
            if ok:
                extra = f", event timer {round(cfg.rpdo_timeout_s * 1000)} ms" if com == 0x1400 else ""
                if com == 0x1400 and not has_rpdo_deadline(od):
                    extra = ", no event timer (0x1400:05): the drive watches the master's heartbeat (0x1016:01)"
                r.ok(f"{who}: {name} COB-ID 0x{cob:03X}, synchronous, maps {mapped}{extra}")
            elif com == 0x1400 and entries == want and not watches_heartbeat(od) and not has_rpdo_deadline(od):
                r.fail(
                    no_watchdog(who).removesuffix("; nothing was moved"),
                    "use a drive (or firmware, or EDS) whose RPDO1 has an event timer (0x1400:05) or that consumes "
                    "a heartbeat (0x1016): `wristctl run` refuses this one",
                )
            elif read_only:
                r.note(f"{who}: {name}: the drive maps {mapped}; set-up maps it (hal.cia402)")
            else:
                r.fail(
                    f"{who}: {name}: the drive maps {mapped} (COB-ID {_hex(cob_have)}) after set-up",
                    "the EDS must list these objects as PDO-mappable and the drive accept dynamic mapping "
                    "(docs/canopen.md); a drive with fixed mappings needs its own layout",
                )
        if not read_only:
            since = time.monotonic()
            window = max(1.0, 10 * cfg.heartbeat_period_s)
            seen = self._wait_heartbeats(nid, since, _SCAN_HEARTBEATS, window)
            if len(seen) >= 2:
                mean = (seen[-1][0] - seen[0][0]) / (len(seen) - 1)
                r.ok(
                    f"{who}: heartbeat heard, {len(seen)} in {seen[-1][0] - since:.2f} s (0x1017 = "
                    f"{round(cfg.heartbeat_period_s * 1000)} ms), NMT state {_nmt(seen[-1][1])}"
                )
                if self.emulator is None and not 0.5 <= mean / cfg.heartbeat_period_s <= 1.5:
                    r.note(
                        f"{who}: heartbeats {mean * 1e3:.0f} ms apart on average, not the {cfg.heartbeat_period_s * 1e3:g} ms written"
                    )
            else:
                r.fail(
                    f"{who}: {'one heartbeat' if seen else 'no heartbeat'} heard within {window:g} s of "
                    f"0x1017 = {round(cfg.heartbeat_period_s * 1000)} ms",
                    "the drive's heartbeat producer does not run: check 0x1017 in its manual (wristctl watches it "
                    f"for heartbeat_timeout_s = {cfg.heartbeat_timeout_s:g} s)",
                )

    def _jog(self, r: Report, jog_mm: float, speed: float) -> None:
        """Enable both axes and move each by `jog_mm` at `speed` (mm/s) and back, with the backend itself."""
        from wristctl.hal import Lifecycle, MotorCommand
        from wristctl.hal.canopen import CanOpenBackend

        cfg = self.cfg
        backend = CanOpenBackend(self.hal, self.jl)
        dt = cfg.cycle_period_s
        t0 = time.monotonic()
        k = 0

        def tick(target: tuple[float, float] | None) -> Any:
            nonlocal k
            k += 1
            delay = t0 + k * dt - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            st = backend.read(k * dt, dt)
            backend.write(k * dt, dt, MotorCommand(target if target is not None else st.position))
            return st

        try:
            st = tick(None)
            backend.enable()
            for _ in range(round(max(2.0, 4 * cfg.enable_timeout_s) / dt)):
                st = tick(None)
                if st.lifecycle is Lifecycle.ENABLED and all(a.enabled for a in st.axes):
                    break
            if not (st.lifecycle is Lifecycle.ENABLED and all(a.enabled for a in st.axes)):
                r.fail(
                    f"jog: the drives did not reach operation enabled ({st.lifecycle.value}: {st.fault_text})",
                    "check the drives' power stage supply and safe torque off (STO) inputs",
                )
                return
            for axis in range(2):
                p0 = st.position
                steps = max(1, round(jog_mm / speed / dt))
                for way in (1, -1):
                    start = st.position[axis]
                    for n in range(1, steps + 1):
                        target = list(p0)
                        frac = n / steps if way == 1 else 1 - n / steps
                        target[axis] = p0[axis] + jog_mm * (3 * frac**2 - 2 * frac**3)
                        st = tick((target[0], target[1]))
                    for _ in range(round(0.1 / dt)):  # settle
                        st = tick((target[0], target[1]))
                    if st.lifecycle is not Lifecycle.ENABLED:
                        r.fail(f"jog axis {axis + 1}: FAULT ({st.fault_text})", "see the fault's cause above")
                        return
                    moved = st.position[axis] - start
                    self._judge(r, axis, way * jog_mm, moved)
        finally:
            with contextlib.suppress(Exception):
                backend.disable()
                for _ in range(round(0.05 / dt)):
                    tick(None)
            backend.close()

    def _judge(self, r: Report, axis: int, wanted: float, moved: float) -> None:
        what = f"jog axis {axis + 1} {wanted:+.3f} mm: measured {moved:+.4f} mm"
        tol = max(0.005, 0.05 * abs(wanted))
        if abs(moved - wanted) <= tol:
            r.ok(what)
        elif abs(moved) < tol:
            r.fail(what + ": it did not move", "check the motor's power, its brake and the drive's software limits")
        elif moved * wanted < 0:
            r.fail(
                what + ": it moved the other way",
                "reverse the drive's direction (its polarity object, 0x607E on CiA 402 drives) or the motor wiring",
            )
        else:
            ratio = moved / wanted
            r.fail(
                what + f": {ratio:.3f} times what was asked",
                f"counts per mm (encoder_counts x gear_ratio / pitch = {self.cfg.counts_per_mm:g}) look off by "
                f"{ratio:.3f}: check the three against the drive and the screw",
            )

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.network.sync.stop()  # type: ignore[no-untyped-call]
        with contextlib.suppress(Exception):
            self.network.disconnect()
        if self._log_notifier is not None:
            with contextlib.suppress(Exception):
                self._log_notifier.stop(1.0)
            with contextlib.suppress(Exception):
                self._logger.stop()
            with contextlib.suppress(Exception):
                self._log_bus.shutdown()
        if self.emulator is not None:
            self.emulator.close()


def _nmt(state: int | None) -> str:
    return {None: "unknown", 0: "boot-up", 4: "STOPPED", 5: "OPERATIONAL", 127: "PRE-OPERATIONAL"}.get(
        state, f"{state}"
    )


def _hex(v: int | None) -> str:
    return "unreadable" if v is None else f"0x{v:08X}"


def _fix_of(index: int) -> str:
    from wristctl.hal import cia402 as c4

    fixes = {
        c4.MODES_OF_OPERATION: "the drive refuses CSP (8): check 0x6502 and its firmware",
        c4.SOFTWARE_POSITION_LIMIT: "the drive keeps its own limits: widen its range limits (0x607B) or wrist.toml's",
        c4.FOLLOWING_ERROR_WINDOW: "the drive clamps the window: set following_error to a value within its range",
        c4.FOLLOWING_ERROR_TIMEOUT: "the drive clamps the time: set following_error_time_s within its range",
        c4.HOMING_METHOD: "the drive lacks this homing method: set homing_method to one its manual lists",
        c4.HOMING_SPEEDS: "the drive clamps the speed (or counts it in other units): see its velocity unit (0x60A9)",
        c4.HOMING_ACCELERATION: "the drive clamps it (or counts in other units): see its acceleration unit",
        c4.HEARTBEAT_PRODUCER: "the drive refuses this heartbeat time: set heartbeat_period_s to one it takes",
    }
    return fixes.get(index, "see the drive's manual for the object's range")


def _fix_of_write(what: str) -> str:
    if what == "0x60C2":
        return "set cycle_period_s (and controller.toml rate_hz) to a whole number of the drive's 0x60C2 units"
    if what == "PDO mapping":
        return "the EDS must list the mapped objects as PDO-mappable (docs/canopen.md)"
    return _fix_of(int(what, 16)) if what.startswith("0x") else "see the drive's manual"


# ------------------------------------------------------------------ the command line
def add_parser(sub: Any) -> None:
    p = sub.add_parser("canopen", help="commission the CANopen drives of hal.toml: scan, set up, read back, --jog")
    p.add_argument("--config", metavar="DIR", help="configuration directory (default: the embedded one)")
    p.add_argument("--interface", help="python-can interface (default: [canopen]'s)")
    p.add_argument("--channel", help="bus channel (default: [canopen]'s)")
    p.add_argument("--emulate-drives", action="store_true", help="two emulated drives on the bus, in this process")
    p.add_argument("--read-only", action="store_true", help="write nothing: compare what the drives hold")
    p.add_argument("--jog", action="store_true", help="enable and move each axis a little, there and back")
    p.add_argument("--jog-mm", type=float, default=0.1, metavar="MM", help="jog distance (default 0.1 mm, at most 0.5)")
    p.add_argument("--jog-speed", type=float, default=0.5, metavar="MM/S", help="jog speed (default 0.5, at most 2)")
    p.add_argument("--bus-log", metavar="FILE", help="record the bus (python-can: .asc, .blf, .log candump, .csv)")
    p.set_defaults(func=run_commission)


def run_commission(args: Any) -> int:
    from wristctl.config import ConfigError, load_config
    from wristctl.config.hal import with_canopen

    if not 0.0 < args.jog_mm <= 0.5:
        raise ConfigError(f"--jog-mm {args.jog_mm!r}: must be in (0, 0.5] mm; nothing was done")
    if not 0.0 < args.jog_speed <= 2.0:
        raise ConfigError(f"--jog-speed {args.jog_speed!r}: must be in (0, 2] mm/s; nothing was done")
    import logging

    logging.getLogger("canopen").setLevel(logging.WARNING)  # (its INFO is every SDO transfer)
    config = load_config(args.config)
    hal = with_canopen(config.hal, "`wristctl canopen`", interface=args.interface, channel=args.channel)
    c = Commissioning(hal, config.wrist.limits, args.emulate_drives, Path(args.bus_log) if args.bus_log else None)
    try:
        report = c.run(args.read_only, args.jog, args.jog_mm, args.jog_speed)
    finally:
        c.close()
    print(report.render(), flush=True)
    return 1 if report.failed else 0
