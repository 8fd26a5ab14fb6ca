"""A closed-loop scenario with the Cosserat twin as the plant: the report shows the model's real error."""

from __future__ import annotations

import pytest

from tests.sim.conftest import free_port
from wristctl.controller.client import WristClient
from wristctl.controller.run import RunOptions, build_service
from wristctl.controller.scenario_runner import run_scenario

SCENARIO = """name = "twin-plant"
description = "a cone at theta 45 deg, with the twin as the plant"
[operator]
rate_hz = 200.0
[[segment]]
type = "move"
theta_deg = 45.0
phi_deg = 0.0
duration_s = 1.0
[[segment]]
type = "cone"
theta_deg = 45.0
phi_from_deg = 0.0
phi_to_deg = 90.0
duration_s = 2.0
"""


@pytest.mark.slow
def test_scenario_with_the_twin_as_plant_reports_the_model_error(tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    # the controller `wristctl run --plant twin --listen EP` builds, here in this process
    opts = RunOptions(listen=[ep], plant="twin")
    service = build_service(opts)
    assert service.core.feedback.tracker is not None
    service.start()
    try:
        (tmp_path / "s.toml").write_text(SCENARIO)
        with WristClient(connect=[ep]) as c:
            c.wait_connected(30.0)
            m = run_scenario(str(tmp_path / "s.toml"), ep, report=tmp_path / "report", client=c, progress=False)
            cp = c.latest("measured_cp").value
        assert cp["source"] == "tracker" and "model_position" in cp
        me = m["model_error"]
        # the paper's model against the twin along this cone: tenths of a millimetre, not zero
        assert me is not None and me["samples"] > 200
        assert 0.005 < me["position_rms_mm"] < 1.0 and me["position_max_mm"] < 1.5
        assert "model error against the tracker" in (tmp_path / "report" / "summary.md").read_text()
        assert m["joints"]["limit_violations"] == 0
    finally:
        service.stop()


@pytest.mark.slow
def test_the_twin_plants_tracker_publishes_at_its_rate_and_tip_feedback_closes_the_loop(tmp_path):
    """`wristctl run --plant twin`: the simulated tracker's samples arrive on tracker/measured_cp at about
    40 Hz, stamped when measured (about 10 ms before they arrive), and the controller closes its loop on them."""
    import threading
    import time

    from wristctl.config import load_config
    from wristctl.controller import protocol as P
    from wristctl.controller.run import _plant_tracker
    from wristctl.controller.transport import Bus, session_config

    ep = f"tcp/127.0.0.1:{free_port()}"
    service = build_service(RunOptions(listen=[ep], plant="twin"))
    service.start()
    publisher = _plant_tracker(service)
    got: list[tuple[float, dict]] = []
    enough = threading.Event()

    def on(_k: str, payload: bytes) -> None:
        got.append((time.time(), P.load_json(payload)))
        if len(got) >= 80:
            enough.set()

    try:
        assert publisher is not None
        with Bus(session_config(load_config().controller.zenoh, connect=[ep])) as bus, WristClient(connect=[ep]) as c:
            bus.subscribe(P.key("wrist", P.TRACKER_MEASURED_CP), on)
            c.wait_connected(30.0)
            c.enable()
            c.home()
            assert enough.wait(10.0), len(got)
            said = [e["message"] for e in list(c.errors) if e["key"].endswith(P.TRACKER_MEASURED_CP)]
        t = [a for a, _ in got]
        rate = (len(t) - 1) / (t[-1] - t[0])
        delays = sorted(a - m["stamp"] for a, m in got)
        print(f"tracker: {rate:.1f} Hz, delay p50 {delays[len(delays) // 2] * 1e3:.1f} ms")
        assert 30.0 < rate < 45.0, rate
        assert 0.008 < delays[len(delays) // 2] < 0.05, delays
        assert service.core.tip is not None and service.core.tip.closed and service.core.tip.samples > 20
        # said once, as the loop closed (the client may subscribe after it: then the state says it)
        assert sum("closes the loop" in m for m in said) <= 1 and not any("silent" in m for m in said), said
    finally:
        publisher.close() if publisher is not None else None
        service.stop()
        service.core.feedback.tracker.close()
