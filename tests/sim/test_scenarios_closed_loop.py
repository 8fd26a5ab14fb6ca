"""Every built-in scenario runs to completion against the real controller over loopback zenoh."""

from __future__ import annotations

import math

import pytest

from wristctl.config import load_config
from wristctl.controller.scenario_runner import run_scenario
from wristctl.scenarios.recording import read_mcap

#: Bounds on the tracking error (deg) outside declared saturation, settling and dropouts: RMS and
#: 99th percentile tight, the single worst sample looser (one disturbed sample on a shared machine
#: must not decide); the figures measured on this machine are in the README.
BOUNDS = {  # name: (rms, p99, max)
    "esd-marking": (0.5, 1.5, 5.0),
    "esd-incision": (0.5, 1.5, 5.0),
    "esd-dissection": (0.6, 2.0, 5.0),
    "workspace-boundary": (1.0, 2.5, 6.0),
    "step-response": (1.0, 3.0, 10.0),
    "tremor-hold": (0.5, 1.5, 4.0),
    "stream-dropout": (0.5, 1.5, 5.0),
}


@pytest.fixture(scope="module")
def shared(tmp_path_factory):
    """One controller (a `wristctl run` process) and one client for all scenarios."""
    from wristctl.controller.client import WristClient
    from wristctl.controller.launcher import free_endpoint, start_controller

    endpoint = free_endpoint()
    ctl = start_controller(endpoint)
    client = WristClient(connect=[endpoint])
    client.wait_connected(30.0)
    yield client, endpoint, tmp_path_factory.mktemp("reports")
    client.close()
    ctl.stop()


@pytest.mark.slow
@pytest.mark.parametrize("name", list(BOUNDS))
def test_builtin_scenario_runs_and_meets_its_bounds(shared, name):
    client, endpoint, reports = shared
    m = run_scenario(name, endpoint, report=reports / name, client=client, progress=False)
    rms, p99, worst = BOUNDS[name]
    tr, j = m["tracking"], m["joints"]
    assert tr["samples"] > 100
    assert tr["rms_deg"] <= rms and tr["p99_deg"] <= p99 and tr["max_deg"] <= worst, tr
    assert j["limit_violations"] == 0 and not j["motion_limit_exceeded"], j
    motion = load_config().controller.motion
    assert max(j["peak_velocity"]) <= motion.max_velocity[0] * (1 + 1e-9)
    assert not m["faults"], m["faults"]
    if name == "workspace-boundary":
        assert m["saturation_reported"] and m["time_saturated_s"] > 3.0
    else:
        assert m["time_saturated_s"] == 0.0 and not m["saturation_reported"]
    # the watchdog trips exactly where the stream had a gap: the declared dropouts, and any stall of
    # the sending process itself on a loaded machine (counted from the real send times)
    gaps = m["stream_gaps"]
    assert gaps["over_timeout"] <= m["watchdog_events"] <= gaps["over_timeout"] + gaps["near_timeout"], (m["watchdog_events"], gaps)
    if name == "stream-dropout":
        assert m["watchdog_events"] >= 2
    files = {p.rsplit("/", 1)[-1] for p in m["files"]}
    assert files == {"metrics.json", "summary.md", "tracking.png", "joints.png", "path.png", "recording.mcap"}
    rec = list(read_mcap(reports / name / "recording.mcap"))
    topics = {t for _, t, _ in rec}
    assert {"/wrist/servo_cp", "/wrist/measured_js", "/wrist/setpoint_js", "/wrist/measured_cp",
            "/wrist/setpoint_cp", "/wrist/operating_state"} <= topics
    sent = [msg for _, t, msg in rec if t == "/wrist/servo_cp"]
    assert len(sent) == m["commands_sent"]
    assert all(math.isfinite(x) for _, t, msg in rec if t == "/wrist/measured_js" for x in msg["position"])
