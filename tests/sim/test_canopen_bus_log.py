"""`wristctl run --bus-log FILE`: the canopen backend's bus recorded with python-can's loggers, read back.

The controller runs as a user starts it (`wristctl run --backend canopen --emulate-drives`, the drives
emulated on its virtual bus), is enabled over zenoh, stopped by SIGTERM, and its log is read back with
python-can's own reader of that format: the set-up (SDO), the NMT start, the cyclic exchange (SYNC,
RPDOs sent, TPDOs received) and the close (disable voltage, NMT pre-operational) are all in it.
"""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import can
import pytest

from tests.sim.conftest import run_process

WRISTCTL = str(Path(sys.executable).with_name("wristctl"))


@pytest.mark.slow
@pytest.mark.parametrize("suffix", [".asc", ".log", ".blf"])  # ASC, candump, BLF
def test_run_records_its_bus_and_the_log_reads_back(tmp_path, client_of, suffix):
    log = tmp_path / f"bus{suffix}"
    with run_process(tmp_path, "--backend", "canopen", "--emulate-drives", "--bus-log", str(log)) as (p, endpoint):
        c = client_of(endpoint)
        assert c.enable()["state"] == "ENABLED"
        c.home(timeout=30.0)  # homed: the drives were in operation enabled, homing mode and back in CSP
        p.send_signal(signal.SIGTERM)
        assert p.wait(timeout=30) == 0, p.log.read_text(errors="replace")[-2000:]
    frames = list(can.LogReader(str(log)))
    sent = {(m.arbitration_id, bytes(m.data)) for m in frames if not m.is_rx}
    received = {m.arbitration_id for m in frames if m.is_rx}
    ids = [m.arbitration_id for m in frames]
    assert (0x000, b"\x01\x01") in sent and (0x000, b"\x01\x02") in sent  # NMT start of nodes 1 and 2
    assert (0x080, b"") in sent  # SYNC
    assert {0x201, 0x202, 0x301, 0x302} <= {i for i, _ in sent}  # RPDO1 and RPDO2 of both drives
    assert {0x181, 0x182, 0x281, 0x282, 0x581, 0x582, 0x701, 0x702} <= received  # TPDOs, SDO answers, heartbeats
    assert ids.index(0x601) < ids.index(0x080)  # set-up by SDO before the first SYNC
    enabled = [m for m in frames if m.arbitration_id == 0x201 and m.data[0] & 0x0F == 0x0F]
    assert enabled, "no RPDO1 with the controlword enable operation (0x0F)"
    assert [(m.arbitration_id, bytes(m.data)) for m in frames if m.arbitration_id == 0x000][-2:] == [
        (0x000, b"\x80\x01"),
        (0x000, b"\x80\x02"),
    ]  # close: NMT enter pre-operational, after the disable voltage


@pytest.mark.parametrize(
    "args, words",
    [
        (["--backend", "canopen", "--bus-log", "bus.txt"], "'.txt' is not one of .asc, .blf, .log, .csv, .trc"),
        (["--bus-log", "bus.asc"], "records the canopen backend's bus; this run's is 'sim'"),
    ],
)
def test_a_bus_log_the_run_cannot_write_is_refused_before_anything_starts(tmp_path, args, words):
    out = subprocess.run([WRISTCTL, "run", *args], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert out.returncode == 2 and words in out.stderr, out.stderr
    assert not list(tmp_path.iterdir())  # nothing recorded, nothing started
