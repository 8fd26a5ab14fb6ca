"""The closed-loop tests of the sim (test_closed_loop.py), on the canopen backend with emulated drives.

Each of test_closed_loop's tests, run again with canopen: the cone on simulated time (the emulator in
lockstep), `wristctl run --backend canopen --emulate-drives` as a process (the emulator in its own
thread on the virtual bus, in real time), the controller service in this process; and one built-in
scenario on simulated time whose tracking must be within 10 % of the sim's.
"""

from __future__ import annotations

import os
import signal
import subprocess

import pytest

from tests.sim import test_closed_loop as sim_tests
from tests.sim.conftest import WRISTCTL
from wristctl.config import load_config
from wristctl.controller.launcher import free_port
from wristctl.controller.service import ControllerService
from wristctl.controller.transport import session_config
from wristctl.hal import create_backend
from wristctl.kinematics import load_model


@pytest.fixture()
def canopen_process(tmp_path):
    """`wristctl run --backend canopen --emulate-drives` on a free port; yields (Popen, endpoint)."""
    port = free_port()
    log = tmp_path / "wristctl-run.log"
    with open(log, "wb") as f:
        p = subprocess.Popen(
            [WRISTCTL, "run", "--backend", "canopen", "--emulate-drives", "--listen", f"tcp/127.0.0.1:{port}"],
            stdout=f,
            stderr=f,
            env=dict(os.environ),
        )
    p.log = log  # type: ignore[attr-defined]
    try:
        yield p, f"tcp/127.0.0.1:{port}"
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)


@pytest.fixture()
def canopen_inproc():
    """The controller service in this process on the canopen backend and its emulated drives."""
    cfg = load_config()
    port = free_port()
    backend = create_backend(cfg.hal, cfg.wrist.limits, "canopen", emulate_drives=True)
    model = load_model(cfg.wrist, cfg.controller.model)
    zconf = session_config(cfg.controller.zenoh, listen=[f"tcp/127.0.0.1:{port}"])
    service = ControllerService(cfg, backend, model, zconf).start()
    try:
        yield service, f"tcp/127.0.0.1:{port}"
    finally:
        service.stop()
        backend.close()


@pytest.fixture()
def canopen_on_simulated_time(monkeypatch):
    """The simulated-time runner (controller.simtime) with its backend swapped for canopen and its emulated
    drives in lockstep; yields the backends it made."""
    from wristctl.controller import simtime

    made = []

    def canopen_backend(hal, limits, name=None, **kw):
        b = create_backend(hal, limits, "canopen", emulate_drives=True, lockstep=True)
        made.append(b)
        return b

    monkeypatch.setattr(simtime, "create_backend", canopen_backend)
    try:
        yield made
    finally:
        for b in made:
            b.close()


def test_canopen_cone_tracking_watchdog_and_resume_on_simulated_time(canopen_on_simulated_time):
    """test_closed_loop's cone test, with one difference: the watchdog's error may come one tick earlier.

    Homing on the canopen drives ends 4 ms later than on the sim, so the stream starts at 0.047 s instead
    of 0.043 s, and there the controller's `now - last_servo > command_timeout_s` is true at exactly
    50 ms in floating point (4.097 - 4.047 > 0.05): the watchdog trips a tick early. That is the
    controller's comparison, not the backend's (the sim trips early too for such a start)."""
    import math

    import numpy as np

    from wristctl.controller import protocol as P
    from wristctl.controller.client import angle_between

    ls, sent, out = sim_tests._cone_on_simulated_time()
    assert type(canopen_on_simulated_time[0]).__name__ == "EmulatedCanOpenBackend"
    of = lambda name, since=0.0: [(t, m) for t, n, m in out if n == name and t >= since]  # noqa: E731
    t_stop = sent[-1][0]
    s = np.array(sent)
    meas = [m for _, m in of(P.MEASURED_CP) if s[0, 0] + 1.0 < m["stamp"] <= s[-1, 0]]
    assert len(meas) == 600
    best = None
    for lag in np.arange(0.0, 0.1, 0.001):
        k = np.searchsorted(s[:, 0], np.array([m["stamp"] for m in meas]) - lag) - 1
        errs = [
            math.degrees(angle_between(m["direction"], sim_tests.direction(s[i, 1], s[i, 2])))
            for m, i in zip(meas, k, strict=True)
        ]
        pct = np.percentile(errs, [50, 99])
        if best is None or pct[1] < best[2][1]:
            best = (lag, max(errs), pct)
    lag, worst, pcts = best
    print(
        f"canopen cone tracking: best lag {lag * 1e3:.0f} ms, p50 {pcts[0]:.3f} p99 {pcts[1]:.3f} max {worst:.3f} deg"
    )
    assert pcts[1] <= sim_tests.TRACKING_TOL_DEG and worst <= sim_tests.TRACKING_TOL_DEG, (lag, pcts, worst)
    assert lag <= 0.06
    ls.run_until(t_stop + 0.3)
    wd = [(t, m) for t, m in of(P.ERROR) if "watchdog" in m["message"]]
    assert len(wd) == 1
    assert t_stop + 0.05 - 1e-6 <= wd[0][0] <= t_stop + 0.05 + 0.001 + 1e-6
    t_brake = sim_tests.VMAX / sim_tests.AMAX + sim_tests.AMAX / sim_tests.JMAX
    moving = [t for t, m in of(P.SETPOINT_JS, t_stop) if max(map(abs, m["velocity"])) > 0.0]
    assert moving and moving[-1] - wd[0][0] <= t_brake + 0.006
    held = of(P.SETPOINT_JS)[-1][1]["position"]
    t_resume = ls.now
    for k in range(250):
        ls.send(
            P.SERVO_CP, {"theta": 0.3, "phi": 1.0, "seq": 10000 + k, "stamp": t_resume + k / 500}, at=t_resume + k / 500
        )
    ls.run_until(t_resume + 0.5)
    first = next(m for _, m in of(P.SETPOINT_JS, t_resume) if max(map(abs, m["velocity"])) > 0.0)
    assert max(abs(first["position"][i] - held[i]) for i in range(2)) <= sim_tests.VMAX * 0.01
    assert len([m for _, m in of(P.ERROR) if "watchdog" in m["message"]]) == 1
    sim_tests._check_setpoint_limits(of(P.SETPOINT_JS))
    for _, m in of(P.MEASURED_JS):
        assert all(abs(x) <= 3.0 for x in m["position"])
    assert not [m for _, m in of(P.OPERATING_STATE) if m["state"] == "FAULT"]


@pytest.mark.realtime
@pytest.mark.slow
def test_canopen_process_streams_trips_the_watchdog_and_shuts_down_on_sigterm(canopen_process, client_of):
    proc, _ = canopen_process
    sim_tests.test_process_streams_trips_the_watchdog_and_shuts_down_on_sigterm(canopen_process, client_of)
    text = proc.log.read_text(errors="replace")
    assert "backend EmulatedCanOpenBackend" in text and "FAULT" not in text, text[-2000:]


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
    made = []

    def canopen_backend(hal, limits, name=None, **kw):
        b = create_backend(hal, limits, "canopen", emulate_drives=True, lockstep=True)
        made.append(b)
        return b

    monkeypatch.setattr(simtime, "create_backend", canopen_backend)
    try:
        can = simtime.run_scenario_sim(name, report=tmp_path / "canopen")
    finally:
        for b in made:
            b.close()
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
