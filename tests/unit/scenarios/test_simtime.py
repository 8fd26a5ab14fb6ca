"""Scenarios on simulated time (controller.simtime): lockstep, deterministic, the real-time runner's report."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import pytest

from tests.support.scenarios import write_short
from wristctl.config import ConfigError, load_config
from wristctl.controller import protocol as P
from wristctl.controller.simtime import Lockstep, apply_overrides, parse_sets, run_scenario_sim, simulate
from wristctl.scenarios import compute, load_scenario
from wristctl.scenarios.recording import read_mcap


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    return write_short(tmp_path_factory.mktemp("scenario"), tremor_deg=0.2)


def _same(a, b) -> bool:
    return json.dumps(a, sort_keys=True, default=str) == json.dumps(b, sort_keys=True, default=str)


def test_a_run_is_bit_for_bit_the_same_for_a_seed_and_differs_for_another(short):
    sc = load_scenario(short)
    a, b = simulate(sc), simulate(sc)
    assert a.record.feedback == b.record.feedback  # every message, every float
    assert _same(compute(a.record), compute(b.record))
    other = simulate(replace(sc, operator=replace(sc.operator, seed=12)))
    assert other.record.feedback != a.record.feedback


def test_a_stall_of_the_delivery_is_a_gap_in_the_input_and_not_in_the_stream(short):
    """Commands sent without a gap but delivered together after 120 ms (a stalled transport): the watchdog
    trips once; the sender's gaps say 0 and the gaps in what the controller applied (its feedback's seq) 1."""
    from wristctl.scenarios import RunRecord

    sc = load_scenario(short)
    ls = Lockstep(load_config())
    rec = RunRecord(sc, 0.0, [], [], ls.describe())
    ls.on_publish = lambda name, msg, received: rec.feedback.append((name, msg))
    ls.prepare()
    ls.move_cp(0.2, 0.0)
    start = ls.now
    for k in range(200):  # 250 Hz for 0.8 s; those sent in [0.3, 0.42) arrive at 0.42
        t = start + k * 0.004
        msg = {"theta": 0.2 + 0.05 * k / 200, "phi": 0.0, "seq": k + 1, "stamp": t}
        ls.send(P.SERVO_CP, msg, at=start + 0.42 if start + 0.3 <= t < start + 0.42 else t)
        rec.commands.append((t, msg["theta"], 0.0))
        rec.sent_at.append(t - start)
    ls.run_until(start + 0.8)
    m = compute(rec)
    assert m["stream_gaps"] == {"over_timeout": 0, "near_timeout": 0}
    assert m["watchdog_events"] == 1 and m["input_gaps_over_timeout"] == 1


def test_the_run_has_the_real_time_runners_record_with_exact_counts(short):
    sc = load_scenario(short)
    run = simulate(sc)
    m = compute(run.record)
    assert m["commands_sent"] == len(sc.commands())
    assert m["clock"] == "simulated" and m["loop"]["late_ticks"] == 0 and m["loop"]["rate_hz"] == 1000.0
    assert m["watchdog_events"] == 1 and m["stream_gaps"] == {"over_timeout": 1, "near_timeout": 0}
    assert m["input_gaps_over_timeout"] == 1  # the controller saw the same gap in what it applied
    assert m["stopped_after_stream"]
    assert m["joints"]["limit_violations"] == 0 and not m["joints"]["motion_limit_exceeded"]
    assert m["tracking"]["samples"] > 150 and m["tracking"]["max_deg"] < 2.0
    # the watchdog trips one tick after command_timeout_s without a command, to the tick
    wd = [e for e in run.record.of(P.ERROR) if "watchdog" in e["message"]][0]
    gap_start = run.record.t0 + max(t for t, *_ in sc.commands() if t < 1.4)
    assert wd["stamp"] == pytest.approx(gap_start + 0.05 + 0.001, abs=1.5e-3)
    # feedback at 200 Hz, stamped on the simulated clock's ticks (a few periods are a tick off: the core's
    # feedback deadline is a running float sum, compared with the tick time without a tolerance)
    js = run.record.of(P.MEASURED_JS)
    gaps = [round((b["stamp"] - a["stamp"]) * 1e3, 6) for a, b in zip(js, js[1:], strict=False)]
    assert set(gaps) <= {4.0, 5.0, 6.0} and gaps.count(5.0) >= 0.99 * len(gaps)
    assert js[-1]["stamp"] - js[0]["stamp"] == pytest.approx(0.005 * len(gaps), abs=0.0011)


def test_transport_delay_is_simulated_and_decides_which_tick_takes_a_command():
    cfg = load_config()
    ls = Lockstep(cfg)
    ls.prepare()
    ls.send(P.SERVO_CP, {"theta": 0.3, "phi": 0.0, "seq": 1, "stamp": ls.now}, at=ls.now + 0.0034)
    start = ls.now
    while ls.core.seq is None:
        ls.step()
    assert ls.now - start == pytest.approx(0.004, abs=1e-9)  # arrived at 3.4 ms, taken by the tick at 4 ms
    # a superseded servo sample in the ring is parsed and counted, and only the newest is applied
    for k in (2, 3):
        ls.send(P.SERVO_CP, {"theta": 0.3, "phi": 0.01 * k, "seq": k, "stamp": ls.now})
    ls.step()
    assert ls.core.seq == 3 and ls.inbox.replaced == 1
    # a malformed one is reported on error, as over the wire
    n = len(ls.core.times.latency)
    ls.send(P.SERVO_CP, b"{not json")
    errors = []
    ls.on_publish = lambda name, msg, t: errors.append(msg) if name == P.ERROR else None
    ls.step()
    assert "malformed JSON" in errors[0]["message"] and len(ls.core.times.latency) == n


def test_operator_delay_shows_as_the_command_latency(short):
    sc = load_scenario(short)
    sc = replace(sc, operator=replace(sc.operator, delay_s=0.0023, jitter_s=0.0))
    run = simulate(sc)
    stats = run.record.of(P.STATS)
    # stamped when the console sampled it, taken by the tick after it arrived: 2.3 ms plus up to one tick
    assert all(2300 <= s["command_latency_p50_us"] <= 3300 for s in stats if s["commands_received"] > 100)


def test_overrides_change_the_configuration_and_the_operator_and_refuse_what_is_not_a_key(short):
    cfg, sc = load_config(), load_scenario(short)
    s = apply_overrides(
        cfg,
        sc,
        parse_sets(
            [
                "motion.max_jerk=5e4",
                "controller.command_timeout_s=0.03",
                "operator.tremor_amplitude_deg=0.5",
                "model=constant",
                "operator.seed=4",
                "plant=twin",
                "hal.sim.seed=3",
            ]
        ),
    )
    assert s.cfg.controller.motion.max_jerk == (5e4, 5e4)
    assert s.cfg.controller.command_timeout_s == 0.03 and s.cfg.controller.model == "constant"
    assert s.scenario.operator.tremor_amplitude == pytest.approx(math.radians(0.5)) and s.scenario.operator.seed == 4
    assert s.plant == "twin" and s.cfg.hal.sim.seed == 3
    for bad, why in [
        ({"motion.max_speed": 1}, "unknown key"),
        ({"motion.max_jerk": -1}, "positive"),
        ({"controller.rate_hz": "fast"}, "not a value"),
        ({"operator.colour": 1}, "unknown operator"),
        ({"nothing": 1}, "unknown key"),
        ({"controller.feedback_rate_hz": 5000}, "exceeds"),
        # what controller.toml and hal.toml refuse, a --set refuses with the same rule, naming key and value
        ({"controller.rate_hz": "99999999999999999999999999999"}, "controller.rate_hz: 1e.29 is above the maximum"),
        ({"controller.rate_hz": "1e9"}, "controller.rate_hz: 1000000000.0 is above"),
        ({"controller.errors_per_second": -5}, "controller.errors_per_second: -5 is below the minimum 1"),
        ({"controller.feedback_rate_hz": 1e-9}, "controller.feedback_rate_hz: 1e-09 is below the minimum"),
        ({"hal.sim.max_velocity": -5}, "hal.sim.max_velocity: must be positive, got -5.0"),
        ({"hal.sim.substep_s": 1e-12}, "hal.sim.substep_s: 1e-12 is below the minimum"),
        ({"tracker.noise_mm": -1}, "tracker.noise_mm=-1: out of range"),
        ({"operator.seed": "true"}, "operator.seed='true': not a non-negative integer"),
        ({"operator.seed": "1e30"}, "operator.seed='1e30': not a non-negative integer"),
        ({"operator.delay_s": "1e9"}, "operator.delay_s='1e9': out of range"),
        ({"operator.rate_hz": "1e-9"}, "operator.rate_hz='1e-9': out of range"),
        ({"motion.max_velocity": "1e-12"}, "motion.max_velocity.0.: 1e-12 is below the minimum"),
        ({"motion.max_jerk": "1e300"}, "motion.max_jerk.0.: 1e.300 is above the maximum"),
        ({"motion.max_velocity": "500"}, "exceeds the simulated drive's hal.sim.max_velocity 20.0"),
        ({"controller.command_timeout_s": "1e-9"}, "shorter than two loop periods"),
        ({"controller.command_timeout_s": "1e9"}, "command_timeout_s: 1000000000.0 is above the maximum 1.0"),
        ({"hal.sim.servo_bandwidth_hz": "1e9"}, "too fast for substep_s"),
        ({"hal.sim.following_error_time_s": "1e9"}, "following_error_time_s: 1000000000.0 is above"),
    ]:
        with pytest.raises(ConfigError, match=why):
            apply_overrides(cfg, sc, bad)


def test_a_slower_jerk_limit_is_seen_in_the_metrics(short):
    slow = run_scenario_sim(str(short), overrides={"motion.max_jerk": 1e4}, write=False)
    fast = run_scenario_sim(str(short), write=False)
    assert slow["joints"]["peak_jerk"][0] <= 1e4 * 1.05 < fast["joints"]["peak_jerk"][0]
    assert slow["tracking"]["lag_ms"] > fast["tracking"]["lag_ms"]


def test_the_report_is_the_real_time_runners(short, tmp_path):
    from wristctl.controller.cli import main

    assert (
        main(
            [
                "scenario",
                "run",
                str(short),
                "--sim-time",
                "--report",
                str(tmp_path / "r"),
                "--set",
                "operator.delay_s=0.001",
            ]
        )
        == 0
    )
    files = {p.name for p in (tmp_path / "r").iterdir()}
    assert files == {"metrics.json", "summary.md", "tracking.png", "joints.png", "path.png", "recording.mcap"}
    m = json.loads((tmp_path / "r" / "metrics.json").read_text())
    rec = list(read_mcap(tmp_path / "r" / "recording.mcap"))
    sent = [msg for _, t, msg in rec if t == "/wrist/servo_cp"]
    assert len(sent) == m["commands_sent"] and m["simulated"]["transport_delay_s"] == 0.001
    assert {
        "/wrist/measured_js",
        "/wrist/setpoint_js",
        "/wrist/measured_cp",
        "/wrist/operating_state",
        "/wrist/stats",
        "/wrist/error",
    } <= {t for _, t, _ in rec}


def test_set_without_sim_time_is_refused(short):
    from wristctl.controller.cli import main

    with pytest.raises(SystemExit, match="--sim-time"):
        main(["scenario", "run", str(short), "--set", "motion.max_jerk=5e4"])


@pytest.mark.slow
def test_the_twin_plant_on_simulated_time_is_deterministic_and_reports_the_model_error(short):
    sc = load_scenario(short)
    a, b = simulate(sc, plant="twin"), simulate(sc, plant="twin")
    ma = compute(a.record)
    assert _same(ma, compute(b.record)) and a.record.feedback == b.record.feedback
    me = ma["model_error"]
    assert me is not None and me["samples"] > 200 and 0.005 < me["position_rms_mm"] < 1.0
    assert ma["simulated"]["tracker_failures"] == 0
    cp = a.record.of(P.MEASURED_CP)
    # the tracker's sample is one feedback period old: its stamp is that of the previous feedback tick
    assert all(m["source"] == "tracker" for m in cp[1:])
