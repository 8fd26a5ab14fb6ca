"""The controller and clients in separate zenoh sessions over loopback, one controller as a separate process."""

from __future__ import annotations

import math
import signal

import numpy as np
import pytest

from wristctl.config import load_config
from wristctl.controller import protocol as P
from wristctl.controller.client import angle_between
from tests.sim.conftest import Recorder, Stream, direction

_M = load_config().controller.motion
VMAX, AMAX, JMAX = _M.max_velocity[0], _M.max_acceleration[0], _M.max_jerk[0]
CONE_THETA = math.radians(45.0)
CONE_HZ = 0.5
#: Worst angle between the measured tip and the command one smoothing lag earlier, past a 1 s warm-up.
#: It comes from the smoothing (a jerk-limited chase of a moving target) and from the creases of the
#: model's q path at the diagonals; measured 1.5 deg on a stepped clock, more with zenoh's jitter.
TRACKING_TOL_DEG = 2.0


def _check_setpoint_limits(setpoints):
    for _, m in setpoints:
        for i in range(2):
            assert abs(m["position"][i]) <= 3.0 + 1e-9
            assert abs(m["velocity"][i]) <= VMAX * (1 + 1e-9)
            assert abs(m["acceleration"][i]) <= AMAX * (1 + 1e-9)
    for (_, a), (_, b) in zip(setpoints, setpoints[1:]):
        dt = b["stamp"] - a["stamp"]
        if dt <= 0:
            continue
        for i in range(2):
            jerk = abs(b["acceleration"][i] - a["acceleration"][i]) / dt
            assert jerk <= JMAX * 1.05, f"jerk {jerk:.0f} mm/s^3 over {dt * 1e3:.2f} ms"


@pytest.mark.slow
def test_process_follows_a_cone_stops_on_watchdog_resumes_and_shuts_down(process, client_of):
    proc, endpoint = process
    rec = Recorder()
    c = client_of(endpoint, on_message=rec)
    assert c.config()["model"] == "inconstant"
    c.enable()
    c.home()
    stream = Stream(c, 500.0)
    stream.run(4.0, lambda t: (CONE_THETA, 2 * math.pi * CONE_HZ * t))
    t_stop = stream.sent[-1][0]

    # Tracking: measured tip (by its stamp) against the command stamped one smoothing lag earlier,
    # after a 1 s warm-up; the lag is the one that fits best.
    sent = np.array(stream.sent)
    # leave out where the sending process itself stalled (a loaded machine), and the catch-up after it
    stalls = [(sent[k, 3], sent[k + 1, 3] + 0.2) for k in range(len(sent) - 1) if sent[k + 1, 0] - sent[k, 0] > 0.02]
    meas = [m for t, m in rec.of(P.MEASURED_CP) if sent[0, 3] + 1.0 < m["stamp"] <= sent[-1, 3]
            and not any(a <= m["stamp"] <= b for a, b in stalls)]
    assert len(meas) > 400
    best = None
    for lag in np.arange(0.0, 0.1, 0.001):
        errs = []
        for m in meas:
            k = int(np.searchsorted(sent[:, 3], m["stamp"] - lag)) - 1
            if k >= 0:
                errs.append(math.degrees(angle_between(m["direction"], direction(sent[k, 1], sent[k, 2]))))
        worst = max(errs)
        pct = np.percentile(errs, [50, 99])
        if best is None or pct[1] < best[2][1]:  # the lag that fits best, by the 99th percentile
            best = (lag, worst, pct)
    lag, worst, pcts = best
    print(f"cone tracking: best lag {lag * 1e3:.0f} ms, error p50 {pcts[0]:.3f} p99 {pcts[1]:.3f} max {worst:.3f} deg")
    # the 99th percentile within the tolerance, the single worst sample (a loop stall on a shared
    # machine) within 2.5 times it
    assert pcts[1] <= TRACKING_TOL_DEG, f"tracking error p99 {pcts[1]:.3f} deg at the best lag {lag * 1e3:.0f} ms"
    assert worst <= 2.5 * TRACKING_TOL_DEG, f"tracking error {worst:.3f} deg at the best lag {lag * 1e3:.0f} ms"
    assert lag <= 0.06

    # Watchdog: one error, the setpoint at rest within the timeout plus the braking time.
    c.wait_for(P.ERROR, lambda m: "watchdog" in m["message"], timeout=2.0, after=t_stop)
    t_brake = VMAX / AMAX + AMAX / JMAX
    c.wait_for(P.SETPOINT_JS, lambda m: max(map(abs, m["velocity"])) == 0.0, timeout=2.0, after=t_stop)
    sps = rec.of(P.SETPOINT_JS, t_stop)
    moving = [t for t, m in sps if max(map(abs, m["velocity"])) > 0.0]
    assert not moving or moving[-1] - t_stop <= 0.05 + t_brake + 0.05
    held = sps[-1][1]["position"]

    # Resume: tracking restarts from where the wrist holds, without a jump.
    t_resume = stream.sent[-1][0] + 0.3
    c.wait_for(P.SETPOINT_JS, timeout=2.0, after=t_resume)
    stream.run(0.5, lambda t: (0.3, 1.0))
    after = rec.of(P.SETPOINT_JS, t_resume)
    first = next(m for _, m in after if max(map(abs, m["velocity"])) > 0.0)
    assert max(abs(first["position"][i] - held[i]) for i in range(2)) <= VMAX * 0.01
    sent_all = np.array(stream.sent)
    stalls_near_timeout = int((np.diff(sent_all[:, 0]) > 0.035).sum())  # a stalled sender may trip it too
    n_wd = len([m for _, m in rec.of(P.ERROR) if "watchdog" in m["message"]])
    assert 1 <= n_wd <= 1 + stalls_near_timeout

    _check_setpoint_limits(rec.of(P.SETPOINT_JS))
    for _, m in rec.of(P.MEASURED_JS):
        assert all(abs(x) <= 3.0 for x in m["position"])
        assert m["wires"] == [m["position"][0], m["position"][1], -m["position"][0], -m["position"][1]]

    # SIGTERM: motors brought to rest and disabled, exit code 0.
    proc.send_signal(signal.SIGTERM)
    c.wait_for(P.OPERATING_STATE, lambda s: s["state"] == "DISABLED", timeout=10.0)
    assert proc.wait(timeout=15) == 0
    stderr = proc.log.read_text()
    assert "received SIGTERM: stopping" in stderr and "controller stopped" in stderr


BAD = [
    (P.SERVO_CP, b"{not json", "malformed JSON"),
    (P.SERVO_CP, b'{"theta": "a", "phi": 0}', "field 'theta' must be a number"),
    (P.SERVO_CP, b'{"theta": 0.5, "phi": 0, "gain": 1}', "unknown field 'gain'"),
    (P.SERVO_CP, b'{"direction": [NaN, 0, 1]}', "NaN is not a finite number"),
    (P.SERVO_CP, b'{"direction": [0, 0, 0]}', "has no usable norm"),
    (P.MOVE_JP, b'{"position": [1, 2, 3]}', "must be a list of 2 numbers"),
    (P.STATE_COMMAND, b'{"command": "explode"}', "is not one of"),
]


def test_bad_input_over_zenoh_is_rejected_with_an_error_and_no_motion(inproc, client_of):
    service, endpoint = inproc
    c = client_of(endpoint)
    c.enable()
    c.home()
    held = c.wait_for(P.SETPOINT_JS).value["position"]
    for name, payload, expected in BAD:
        start = len(c.errors)
        c.put_raw(name, payload)
        errs = c.wait_errors(1, timeout=3.0, start=start)
        assert expected in errs[0]["message"] and errs[0]["key"] == f"wrist/{name}"
    # out-of-range q is clamped and said so; a command in the wrong state is rejected
    start = len(c.errors)
    c.pause()
    c.servo_jp([0.5, 0.5])
    errs = c.wait_errors(1, timeout=3.0, start=start)
    assert "servo_jp rejected: state is PAUSED" in errs[0]["message"]
    c.resume()
    sp = c.wait_for(P.SETPOINT_JS, after=c.latest(P.OPERATING_STATE).received).value
    assert sp["position"] == pytest.approx(held, abs=1e-9)
    assert service.core.state == "ENABLED"


def test_injected_backend_fault_leads_to_fault_and_reset_recovers(inproc, client_of):
    service, endpoint = inproc
    c = client_of(endpoint)
    c.enable()
    c.home()
    service.backend.inject_stall(0)
    c.move_jp([1.0, 0.0], wait=False)
    s = c.wait_for(P.OPERATING_STATE, lambda s: s["state"] == "FAULT", timeout=5.0).value
    assert "axis 1: following error" in s["fault"]
    service.backend.inject_stall(0, False)
    assert c.reset()["fault"] is None
    assert c.enable()["state"] == "ENABLED"


def test_config_queryable_answers_with_the_contract(inproc, client_of):
    _, endpoint = inproc
    info = client_of(endpoint).config()
    assert info["protocol_version"] == P.PROTOCOL_VERSION
    assert info["joint_limits"] == {"dl_max": [3.0, 3.0]}
    assert info["motion_limits"]["max_jerk"] == list(_M.max_jerk)
    assert info["rate_hz"] == 1000.0 and info["model"] == "inconstant"
    assert info["geometry"]["l0"] == 10.0
