"""A run that went wrong says so (scenarios.metrics.troubles): on simulated time, with faults injected into the
simulated backend as `wristctl run --fault-injection` takes them (`sim/inject`), and through the command line."""

from __future__ import annotations

import json
import math
import os
import pty
import select
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.support.scenarios import write_short
from wristctl.controller.simtime import run_scenario_sim, simulate
from wristctl.scenarios import compute, load_scenario
from wristctl.scenarios.plots import run_figures

WRISTCTL = str(Path(sys.executable).with_name("wristctl"))


def inject(fault: str, on: bool = True) -> dict:
    return {"fault": fault, "axis": 0, "on": on, "counts": 0.0}


@pytest.fixture(scope="module")
def short(tmp_path_factory) -> Path:
    return write_short(tmp_path_factory.mktemp("scenario"))


def test_a_run_without_trouble_is_valid_and_counts_each_message_once_under_its_name(short):
    m = run_scenario_sim(str(short), write=False)
    assert m["valid"] is True and m["reasons"] == [] and m["invalid_spans"] == []
    # the declared dropout's watchdog stop and the stop after the stream are the watchdog's, not "errors"
    assert m["watchdog_events"] == 1 and m["stopped_after_stream"]
    assert m["error_messages_total"] == 2 and m["errors"] == 0


def test_a_fault_in_the_stream_makes_the_run_invalid_and_its_report_says_so_first(short, tmp_path):
    m = run_scenario_sim(str(short), report=tmp_path, faults=[(1.0, inject("comm_loss"))])
    assert m["valid"] is False
    first = m["reasons"][0]
    assert first.startswith("FAULT at 1.1") and "drive watchdog" in first, m["reasons"]
    assert any(r.startswith("ended early: the stream stopped after") for r in m["reasons"]), m["reasons"]
    assert m["commands_sent"] < m["commands_planned"] == len(load_scenario(short).commands())
    span = m["invalid_spans"][0]
    assert span["kind"] == "fault" and 1.0 <= span["start"] <= 1.25 and span["end"] > span["start"]
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    assert on_disk["valid"] is False and on_disk["reasons"] == m["reasons"]
    summary = (tmp_path / "summary.md").read_text().splitlines()
    assert summary[2].startswith("**INVALID RUN**")  # after the title, before anything else
    assert summary.index(f"- {first}") < summary.index("| metric | value |")


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    fault=st.sampled_from(["comm_loss", "limit_trip", "encoder_dropout", "stall"]),
    at=st.floats(min_value=0.7, max_value=1.9),
)
def test_whatever_fault_and_whenever_the_run_is_invalid_and_the_stream_stops_at_it(short, fault, at):
    run = simulate(load_scenario(short), faults=[(at, inject(fault))])
    m = compute(run.record)
    faults = [s for s in m["invalid_spans"] if s["kind"] == "fault"]
    if not faults:  # the fault had not tripped by the end of the stream: the run may not say it did
        assert not m["faults"], m
        return
    assert m["valid"] is False and m["reasons"][0].startswith("FAULT at"), m["reasons"]
    assert faults[0]["start"] >= at - 1e-9
    # as the real-time runner, no command goes out once the controller is in FAULT: the last one sent
    # within two ticks of it (sent a tick ahead of its arrival)
    last_sent = run.record.sent_at[-1]
    assert last_sent <= faults[0]["start"] + 0.002 + 1e-9, (last_sent, faults[0])


def test_a_stream_too_slow_for_the_watchdog_is_invalid_and_each_stop_is_named(short):
    # 15 Hz: every gap between commands (67 ms) is longer than the watchdog's 50 ms
    from wristctl.config import load_config
    from wristctl.controller.simtime import apply_overrides

    setup = apply_overrides(load_config(), load_scenario(short), {"operator.rate_hz": 15})
    m = compute(simulate(setup.scenario, setup.cfg).record)
    assert m["valid"] is False
    stops = [s for s in m["invalid_spans"] if s["kind"] == "watchdog"]
    assert stops and all(r.startswith("watchdog stop at") for r in m["reasons"] if "watchdog stop" in r)
    # the stops within the declared dropout (1.4 s for 0.15 s, and the 0.3 s of its recovery) are its own
    assert not any(1.39 <= s["end"] <= 1.95 for s in stops)
    assert m["watchdog_events"] > len(stops)


def test_the_path_of_a_wrist_that_never_moved_is_drawn_at_the_scale_of_its_commands(short, tmp_path):
    """A FAULT as the stream starts: the measured tip moves a fraction of a millimetre. Its path is drawn in a
    window as wide as the commanded bending reaches (not autoscaled to look like a result), the tracking plot
    shows the commands never sent, and every figure says INVALID RUN first."""
    run = simulate(load_scenario(short), faults=[(0.0, inject("limit_trip"))])
    m = compute(run.record)
    assert not m["valid"]
    figs = run_figures(run.record)
    top, side = figs["path.png"].axes
    measured = [line for line in top.get_lines() if line.get_label() == "measured"][0]
    xs, ys = measured.get_xdata(), measured.get_ydata()
    twitch = max(max(xs) - min(xs), max(ys) - min(ys))
    assert twitch < 0.5
    l0 = run.record.limits["geometry"]["l0"]
    reach = l0 * (1 - math.cos(math.radians(30))) / math.radians(30)  # the cone's sideways reach, ~2.6 mm
    for ax in (top, side):
        lo, hi = ax.get_xlim()
        assert hi - lo >= 2 * reach, (ax.get_title(), lo, hi)
    theta_ax = figs["tracking.png"].axes[0]
    assert theta_ax.get_ylim()[1] >= 30.0  # the planned 30 deg, never sent, is on the axes
    assert any(line.get_label() == "planned, never sent" for line in theta_ax.get_lines())
    for name, fig in figs.items():
        assert fig._suptitle is not None and fig._suptitle.get_text().startswith("INVALID RUN: FAULT"), name


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([WRISTCTL, *args], capture_output=True, text=True, timeout=300, cwd=cwd)


def test_scenario_run_on_simulated_time_exits_non_zero_on_an_invalid_run_and_says_why_first(short, tmp_path):
    ok = _cli("scenario", "run", str(short), "--sim-time", "--no-progress", "--report", "ok", cwd=tmp_path)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert "INVALID" not in ok.stdout
    bad = _cli(
        "scenario", "run", str(short), "--sim-time", "--no-progress", "--report", "bad",
        "--set", "operator.rate_hz=15", cwd=tmp_path,
    )  # fmt: skip
    assert bad.returncode == 1, bad.stdout + bad.stderr
    lines = bad.stdout.splitlines()
    assert lines[0].startswith("INVALID RUN: short") and lines[1].startswith("  - watchdog stop at"), lines[:3]
    assert lines[-1].startswith("short: INVALID RUN (") and lines[-1].endswith("exit 1")
    assert json.loads((tmp_path / "bad" / "metrics.json").read_text())["valid"] is False


def _in_a_terminal(args: list[str], cwd: Path, timeout: float = 300.0) -> tuple[int, str]:
    """Run `wristctl ARGS` on a pseudo-terminal (as a user at a terminal does); its exit code and output."""
    main, sub = pty.openpty()
    env = {**os.environ, "COLUMNS": "120", "TERM": "xterm"}
    p = subprocess.Popen([WRISTCTL, *args], stdin=sub, stdout=sub, stderr=sub, cwd=cwd, env=env, close_fds=True)
    os.close(sub)
    out = b""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ready, _, _ = select.select([main], [], [], 1.0)
        if ready:
            try:
                chunk = os.read(main, 65536)
            except OSError:  # the terminal closed: the process has ended
                break
            if not chunk:
                break
            out += chunk
        elif p.poll() is not None:
            break
    os.close(main)
    return p.wait(timeout=30), out.decode(errors="replace")


def test_scenario_run_on_simulated_time_and_a_sweep_show_progress_bars_at_a_terminal(short, tmp_path):
    code, out = _in_a_terminal(["scenario", "run", str(short), "--sim-time", "--report", "r"], tmp_path)
    assert code == 0, out
    assert "s simulated" in out, out[-2000:]
    code, out = _in_a_terminal(
        ["scenario", "sweep", str(short), "--set", "operator.rate_hz=200,15", "--jobs", "1", "--out", "sw"], tmp_path
    )
    assert code == 0, out
    assert "variants, " in out and "invalid" in out, out[-2000:]
    code, out = _in_a_terminal(
        ["scenario", "run", str(short), "--sim-time", "--no-progress", "--report", "q"], tmp_path
    )
    assert code == 0 and "s simulated" not in out


STATES = ["ENABLED", "FAULT", "PAUSED", "DISABLED"]


def _record(sc, feedback: list) -> object:
    """A run's record of scenario `sc` with `feedback` added to otherwise perfect feedback (0 to 2.095 s)."""
    from wristctl.scenarios import RunRecord

    cmds = [(t, th, ph) for t, _, th, ph in sc.commands()]
    feedback = list(feedback)
    feedback += [("measured_js", {"stamp": k * 0.005, "position": [0.0, 0.0], "seq": k}) for k in range(420)]
    feedback.append(("measured_cp", {"stamp": 0.3, "direction": [0.0, 0.0, 1.0], "theta": 0.0, "phi": 0.0}))
    feedback.sort(key=lambda m: m[1]["stamp"])
    limits = {"command_timeout_s": 1.0, "joint_limits": {"dl_max": [3.0, 3.0]}}
    limits["motion_limits"] = {"max_velocity": [10.0] * 2, "max_acceleration": [1e3] * 2, "max_jerk": [1e5] * 2}
    rec = RunRecord(sc, 0.0, cmds, feedback, limits)
    rec.sent_at = [c[0] for c in cmds]
    return rec


def test_the_streams_rejected_commands_make_a_run_invalid_and_another_clients_do_not(short):
    sc = load_scenario(short)
    other = {"stamp": 1.0, "key": "wrist/state_command", "message": "pause rejected: state is ENABLED (x)"}
    assert compute(_record(sc, [("error", other)]))["valid"]
    mine = {"stamp": 1.0, "key": "wrist/servo_cp", "message": "servo_cp rejected: inverse kinematics failed (x)"}
    m = compute(_record(sc, [("error", other), ("error", mine), ("error", {**mine, "stamp": 1.2})]))
    assert not m["valid"] and m["reasons"] == [
        "2 command(s) rejected by the controller from 1.00 s (first: servo_cp rejected: inverse kinematics failed (x))"
    ]


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    changes=st.lists(
        st.tuples(st.floats(min_value=0.0, max_value=1.9), st.sampled_from(STATES), st.sampled_from(["a", "b"])),
        max_size=8,
    )
)
def test_every_state_but_enabled_in_a_run_is_a_trouble_spanning_exactly_its_time(short, changes):
    """A run's record with generated operating_state changes (and otherwise perfect feedback): the run is
    valid exactly when it stayed ENABLED; each stretch of another state is one trouble from its first message
    to the next change, a FAULT's naming its causes; a FAULT is said first."""
    from wristctl.scenarios.metrics import troubles

    sc = load_scenario(short)
    cmds = [(t, th, ph) for t, _, th, ph in sc.commands()]
    feedback = [("operating_state", {"stamp": 0.0, "state": "ENABLED", "fault": None})]
    for t, state, cause in sorted(changes):
        fault = f"cause {cause}" if state == "FAULT" else None
        feedback.append(("operating_state", {"stamp": t, "state": state, "fault": fault}))
    rec = _record(sc, feedback)
    got = [b for b in troubles(rec) if b.kind in ("fault", "state")]
    # the expected stretches: runs of equal states other than ENABLED, in the order of the messages
    states = [(m["stamp"], m) for n, m in feedback if n == "operating_state"]
    expected = []
    k = 0
    while k < len(states):
        t, m = states[k]
        j = k
        while j < len(states) and states[j][1]["state"] == m["state"]:
            j += 1
        if m["state"] != "ENABLED":
            end = states[j][0] if j < len(states) else max(cmds[-1][0], 419 * 0.005)  # the last feedback
            causes = {s["fault"] for _, s in states[k:j]}
            expected.append(("fault" if m["state"] == "FAULT" else "state", t, end, causes))
        k = j
    assert sorted((b.kind, b.start, b.end) for b in got) == sorted((e[0], e[1], e[2]) for e in expected)
    for b in got:
        if b.kind == "fault":
            causes = next(e[3] for e in expected if e[0] == "fault" and e[1] == b.start)
            assert all(c in b.reason for c in causes), (b.reason, causes)
    m = compute(rec)
    assert m["valid"] is (not expected), m["reasons"]
    if any(e[0] == "fault" for e in expected):
        assert m["reasons"][0].startswith("FAULT at")
