"""The backend against an independent CiA 402 drive in another process (tests/support/cia402_drive.py).

The drive is written from CiA 301 / CiA 402, not from wristctl's emulator: PDO mappings changed only the
standard's way (SDO abort otherwise), the power state machine's exact bit patterns (bit 5 set in switch on
disabled), a heartbeat consumer counting real time, EMCY with the error register. It runs on python-can's
udp_multicast bus, as drives beside the controller do, with a Nanotec drive's identity (profile "nanotec").
"""

from __future__ import annotations

import json
import os
import random
import re
import select
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from wristctl.config import DEFAULT_DIR, load_config
from wristctl.controller.launcher import config_on_host_bus
from wristctl.hal import Lifecycle, MotorCommand, create_backend

ROOT = Path(__file__).resolve().parents[2]
DT = 0.001


class IndependentDrives:
    """The drive process: `command` sends it one JSON line, `wait` reads its events until one matches."""

    def __init__(self, cfg, *args: str) -> None:
        port = cfg.hal.canopen.bus_options["port"]
        argv = [sys.executable, "-m", "tests.support.cia402_drive", "--channel", cfg.hal.canopen.channel]
        self.p = subprocess.Popen(
            [*argv, "--port", str(port), *args], cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
        )  # (its stdout is read raw, by _read)
        self.events: list[dict] = []
        self._buf = b""
        self.wait(lambda e: e["event"] == "ready", 30.0)

    def command(self, **c) -> None:
        assert self.p.stdin is not None
        self.p.stdin.write(json.dumps(c) + "\n")
        self.p.stdin.flush()

    def _read(self, timeout: float) -> bool:
        """Take what the drive wrote within `timeout` (raw reads: no buffer hides a line from select)."""
        assert self.p.stdout is not None
        fd = self.p.stdout.fileno()
        if not select.select([fd], [], [], max(timeout, 0.0))[0]:
            return False
        data = os.read(fd, 65536)
        if not data:
            return False
        self._buf += data
        *lines, self._buf = self._buf.split(b"\n")
        self.events += [json.loads(line) for line in lines if line.strip()]
        return True

    def wait(self, match, timeout: float) -> dict:
        deadline, seen = time.monotonic() + timeout, 0
        while True:
            for e in self.events[seen:]:
                if match(e):
                    return e
            seen = len(self.events)
            if not self._read(deadline - time.monotonic()):
                raise AssertionError(f"no such event from the drive within {timeout} s: {self.events[-5:]}")

    def poll(self) -> None:
        while self._read(0.0):
            pass

    def stop(self) -> None:
        if self.p.stdin:
            self.p.stdin.close()
        try:
            self.p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.p.kill()
            self.p.wait()


@pytest.fixture()
def host_config(tmp_path):
    random.seed(29)
    folder = config_on_host_bus(DEFAULT_DIR, tmp_path / "cfg")
    hal = folder / "hal.toml"
    text = hal.read_text().replace('eds = ["cia402-emulator.eds", "cia402-emulator.eds"]', 'profile = "nanotec"')
    # a loaded test host's loop runs late: the watchdogs are given room (they are tested on the emulator)
    for key, value in (("rpdo_timeout_s", "1.0"), ("heartbeat_timeout_s", "1.0"), ("stale_syncs", "1000")):
        text, n = re.subn(rf"(?m)^{key} = \S+", f"{key} = {value}", text, count=1)
        assert n == 1, key
    text = text.replace("homing_method = 21 ", "homing_method = 37 ")
    hal.write_text(text)
    return load_config(folder)


def run(b, t, seconds_or_until, hold=None, write=True, limit=20000):
    """The loop of the controller: a period every DT of real time at most (drives count real time)."""
    st, tick, due = b.read(t[0], DT), threading.Event(), time.monotonic()
    for _ in range(limit):
        due = max(due + DT, time.monotonic())  # a late period is not caught up in a burst of SYNCs
        tick.wait(due - time.monotonic())  # (never set: the period's pacing)
        t[0] += DT
        st = b.read(t[0], DT)
        if write:
            b.write(t[0], DT, MotorCommand(hold if hold is not None else st.position))
        if seconds_or_until(st):
            break
    return st


def test_the_backend_drives_an_independent_cia402_drive_in_another_process(host_config):
    cfg = host_config
    drives = IndependentDrives(cfg)
    try:
        b = create_backend(cfg.hal, cfg.wrist.limits, "canopen")  # set-up: SDO, the PDO mapping CiA 301's way
        try:
            t = [0.0]
            st = run(b, t, lambda s: True)
            assert st.lifecycle is Lifecycle.DISABLED and st.fault_text is None, st.fault_text
            assert b.enable().ok
            st = run(b, t, lambda s: all(a.enabled for a in s.axes) or s.lifecycle is Lifecycle.FAULT)
            assert all(a.enabled for a in st.axes), st.fault_text
            assert b.home().ok  # method 37: here
            st = run(b, t, lambda s: (s.homed and not s.homing) or s.lifecycle is Lifecycle.FAULT)
            assert st.homed and st.lifecycle is Lifecycle.ENABLED, st.fault_text
            goal = (0.5, -0.5)
            st = run(b, t, lambda s: max(abs(p - g) for p, g in zip(s.position, goal, strict=True)) < 1e-3, goal)
            assert max(abs(p - g) for p, g in zip(st.position, goal, strict=True)) < 1e-3, st.position
            drives.command(node=2, emcy=0x4310)  # the drive's own fault, while operation enabled
            st = run(b, t, lambda s: s.lifecycle is Lifecycle.FAULT)
            assert "EMCY 0x4310 from node 2" in st.fault_text, st.fault_text

            def in_fault(_s) -> bool:  # its fault reaction over (a reset during it: see docs/canopen.md)
                drives.poll()
                return any(e == {"event": "state", "node": 2, "state": "fault"} for e in drives.events)

            run(b, t, in_fault, limit=3000)
            run(b, t, lambda s: False, limit=20)  # (and its statusword seen)
            assert b.reset().ok

            def cleared(_s) -> bool:  # the drive left Fault: its EMCY 0x0000 (the backend is DISABLED at once)
                drives.poll()
                return [e["code"] for e in drives.events if e["event"] == "emcy" and e["node"] == 2][-1] == 0

            st = run(b, t, cleared, limit=3000)
            st = run(b, t, lambda s: True)
            assert cleared(st) and st.lifecycle is Lifecycle.DISABLED, (st.fault_text, drives.events[-6:])
            assert b.enable().ok
            st = run(b, t, lambda s: all(a.enabled for a in s.axes) or s.lifecycle is Lifecycle.FAULT)
            assert all(a.enabled for a in st.axes), st.fault_text
            assert b.disable().ok
            st = run(b, t, lambda s: s.lifecycle is Lifecycle.DISABLED and not any(a.enabled for a in s.axes))
            assert st.lifecycle is Lifecycle.DISABLED, st.fault_text
        finally:
            b.close()
        drives.poll()
        assert not [e for e in drives.events if e["event"] == "sdo_abort"], drives.events  # set-up kept CiA 301's rules
        assert not [e for e in drives.events if e["event"] == "limit"]  # no target beyond 0x607D
    finally:
        drives.stop()


def test_an_sdo_abort_at_set_up_is_a_hal_error_naming_the_node_and_the_object(host_config):
    cfg = host_config
    drives = IndependentDrives(cfg, "--sdo-abort", "0x6065")  # the following error window refused
    try:
        with pytest.raises(Exception, match=r"node 1 \(axis 1\): cannot write 0x6065 = 2458: Code 0x08000020"):
            create_backend(cfg.hal, cfg.wrist.limits, "canopen")
    finally:
        drives.stop()


def test_the_drive_s_own_quick_stop_and_its_manufacturer_bits(host_config):
    """Statusword bits 14 and 15 (manufacturer specific) changing are nothing; the drive's own quick stop
    (an input of its own) leaves operation enabled: FAULT naming it, and reset recovers."""
    cfg = host_config
    drives = IndependentDrives(cfg)  # 0x605A = 2: quick stop, then switch on disabled by itself
    try:
        b = create_backend(cfg.hal, cfg.wrist.limits, "canopen")
        try:
            t = [0.0]
            run(b, t, lambda s: True)
            assert b.enable().ok
            st = run(b, t, lambda s: all(a.enabled for a in s.axes) or s.lifecycle is Lifecycle.FAULT)
            assert all(a.enabled for a in st.axes), st.fault_text
            drives.command(node=1, manufacturer_bits=0xC000)
            drives.wait(lambda e: e["event"] == "done", 10.0)
            st = run(b, t, lambda s: s.lifecycle is Lifecycle.FAULT, limit=200)
            assert st.lifecycle is Lifecycle.ENABLED, st.fault_text
            drives.command(node=1, quick_stop=True)
            st = run(b, t, lambda s: s.lifecycle is Lifecycle.FAULT)
            assert "axis 1: the drive left operation enabled (now " in st.fault_text, st.fault_text  # (QS or SOD)
            assert b.reset().ok
            st = run(b, t, lambda s: s.lifecycle is not Lifecycle.DISABLED, limit=200)
            assert st.lifecycle is Lifecycle.DISABLED, st.fault_text
        finally:
            b.close()
    finally:
        drives.stop()
