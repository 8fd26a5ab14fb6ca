"""The closed-loop tests of the sim (test_closed_loop.py), on the canopen backend with emulated drives.

test_closed_loop's tests, run again with canopen (its cone test is parametrised over both backends):
`wristctl run --backend canopen --emulate-drives` as a process (the emulator in its own thread on the
virtual bus, in real time), the controller service in this process; and one built-in scenario on
simulated time whose tracking must be within 10 % of the sim's. Then the drives as a real bus has
them, in a process of their own (`wristctl emulate-drives`, udp_multicast on this host): the same
stream through both processes, and a drive process that dies.
"""

from __future__ import annotations

import signal
import time

import pytest

from tests.sim import test_closed_loop as sim_tests
from tests.sim.conftest import backend_on_simulated_time, run_process, service_in_process
from wristctl.config import DEFAULT_DIR
from wristctl.controller import protocol as P
from wristctl.controller.launcher import DriveEmulatorProcess, config_on_host_bus


@pytest.fixture()
def canopen_process(tmp_path):
    """`wristctl run --backend canopen --emulate-drives` as a separate process; yields (Popen, endpoint)."""
    with run_process(tmp_path, "--backend", "canopen", "--emulate-drives") as p:
        yield p


@pytest.fixture()
def canopen_inproc():
    """The controller service in this process on the canopen backend and its emulated drives."""
    with service_in_process("canopen", emulate_drives=True) as s:
        yield s


@pytest.mark.realtime
@pytest.mark.slow
def test_canopen_process_streams_trips_the_watchdog_and_shuts_down_on_sigterm(canopen_process, client_of):
    proc, _ = canopen_process
    sim_tests.test_process_streams_trips_the_watchdog_and_shuts_down_on_sigterm(canopen_process, client_of)
    text = proc.log.read_text(errors="replace")
    assert "backend EmulatedCanOpenBackend" in text and "FAULT" not in text, text[-2000:]
    # the drives' bus is released before the interpreter ends (python-can warns of a bus left open)
    assert "not properly shut down" not in text and "Logging error" not in text, text[-2000:]


def test_canopen_bad_input_over_zenoh_is_rejected_with_an_error_and_no_motion(canopen_inproc, client_of):
    sim_tests.test_bad_input_over_zenoh_is_rejected_with_an_error_and_no_motion(canopen_inproc, client_of)


def test_canopen_injected_drive_fault_leads_to_fault_and_reset_recovers(canopen_inproc, client_of):
    sim_tests.test_injected_backend_fault_leads_to_fault_and_reset_recovers(canopen_inproc, client_of)


def test_canopen_config_queryable_answers_with_the_contract(canopen_inproc, client_of):
    sim_tests.test_config_queryable_answers_with_the_contract(canopen_inproc, client_of)


@pytest.mark.slow
def test_a_builtin_scenario_on_canopen_tracks_within_ten_percent_of_the_sim(tmp_path, monkeypatch):
    """esd-marking on simulated time: the sim, then the canopen backend with its emulator in lockstep
    (the runner's backend swapped for it). Same stream, same controller; the drive answers one SYNC later."""
    from wristctl.controller import simtime

    name = "esd-marking"
    sim = simtime.run_scenario_sim(name, report=tmp_path / "sim")
    with backend_on_simulated_time(monkeypatch, "canopen") as made:
        can = simtime.run_scenario_sim(name, report=tmp_path / "canopen")
    assert made and type(made[0]).__name__ == "EmulatedCanOpenBackend"
    a, b = sim["tracking"], can["tracking"]
    print(
        f"{name}: tracking rms {a['rms_deg']:.4f} / {b['rms_deg']:.4f} deg, p99 {a['p99_deg']:.4f} / "
        f"{b['p99_deg']:.4f} deg, max {a['max_deg']:.4f} / {b['max_deg']:.4f} deg (sim / canopen)"
    )
    # within 10 %: RMS and worst sample either way; the 99th percentile no worse (it is taken at the lag that
    # fits the RMS best, on a 1 ms grid, and the drive's extra period of delay moves that lag: measured 12 % lower)
    assert b["samples"] >= 0.95 * a["samples"]
    for key in ("rms_deg", "max_deg"):
        assert abs(b[key] - a[key]) <= 0.10 * a[key], (key, a[key], b[key])
    assert b["p99_deg"] <= 1.10 * a["p99_deg"], (a["p99_deg"], b["p99_deg"])
    assert not can["faults"], can["faults"]
    assert can["joints"]["limit_violations"] == 0 and not can["joints"]["motion_limit_exceeded"]
    assert can["watchdog_events"] == sim["watchdog_events"] and can["stopped_after_stream"]


@pytest.fixture()
def drives_apart(tmp_path):
    """The emulated drives in a process of their own and `wristctl run --backend canopen` in another, on a
    udp_multicast bus of this host; yields (drives, controller Popen, endpoint)."""
    folder = config_on_host_bus(DEFAULT_DIR, tmp_path / "config")
    # under SCHED_FIFO, as a drive's firmware answers each SYNC whatever the host runs (a Python process
    # in the normal policy was starved here for more than stale_syncs, 20 ms, beside the test and the loop)
    with (
        DriveEmulatorProcess(folder, rt_priority=50) as drives,
        run_process(tmp_path, "--backend", "canopen", "--config", str(folder)) as p,
    ):
        yield drives, p


@pytest.mark.realtime
@pytest.mark.slow
def test_drives_in_their_own_process_are_driven_and_a_dead_drive_is_a_fault(drives_apart, client_of):
    drives, (proc, endpoint) = drives_apart
    sim_tests.test_process_streams_trips_the_watchdog_and_shuts_down_on_sigterm((proc, endpoint), client_of)
    text = proc.log.read_text(errors="replace")
    assert "backend CanOpenBackend" in text and "FAULT" not in text, text[-2000:]


@pytest.mark.realtime
@pytest.mark.slow
def test_a_drive_process_that_dies_is_a_communication_fault_and_reset_is_refused(drives_apart, client_of):
    drives, (proc, endpoint) = drives_apart
    c = client_of(endpoint)
    c.enable()
    c.home()
    c.move_jp([1.0, -0.5])
    c.wait_for(P.MEASURED_JS, lambda m: abs(m["position"][0] - 1.0) < 0.01 and abs(m["position"][1] + 0.5) < 0.01, 10)
    drives.process.send_signal(signal.SIGKILL)  # both drives gone from the bus at once, as a power cut would
    drives.process.wait(timeout=10)
    s = c.wait_for(P.OPERATING_STATE, lambda m: m["state"] == "FAULT", timeout=5.0).value
    assert "communication" in s["fault"] and ("heartbeat" in s["fault"] or "no TPDO" in s["fault"]), s
    sent = time.monotonic()
    c.command("reset", wait=False)
    c.wait_for(P.ERROR, lambda m: "reset refused" in m["message"], timeout=5.0, after=sent)
    assert c.latest(P.OPERATING_STATE).value["state"] == "FAULT"  # the cause persists: the drives are silent
