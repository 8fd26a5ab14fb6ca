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
