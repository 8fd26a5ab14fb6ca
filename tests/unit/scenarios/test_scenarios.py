"""Scenario definitions: generators, realism, validation of files, recordings."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from wristctl.kinematics import angles_to_direction, direction_to_angles
from wristctl.scenarios import ScenarioError, builtin_names, load_scenario
from wristctl.scenarios.recording import read_mcap, write_mcap

BUILTIN = [
    "esd-marking",
    "esd-incision",
    "esd-dissection",
    "workspace-boundary",
    "step-response",
    "tremor-hold",
    "stream-dropout",
]


def test_library_has_every_builtin_with_a_description():
    assert sorted(BUILTIN) == builtin_names()
    for n in BUILTIN:
        s = load_scenario(n)
        assert s.name == n and len(s.description) > 20 and s.duration > 3


def test_generators_are_continuous_except_steps():
    for n in BUILTIN:
        s = load_scenario(n)
        t = np.arange(0, s.duration, 0.001)
        d = s.sample(t)
        jumps = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", d[1:], d[:-1]), -1, 1)))
        if n == "step-response":
            assert (jumps > 5).sum() == 4  # the four steps
        else:
            assert jumps.max() < 0.5, n


def test_cone_keeps_theta_and_sweeps_phi():
    s = load_scenario("esd-incision")
    t0 = s.segments[0].duration
    for t in np.linspace(t0, t0 + s.segments[1].duration - 1e-6, 50):
        th, ph = direction_to_angles(s.direction(t))
        assert th == pytest.approx(math.radians(40.0), abs=1e-9)
    _, ph0 = direction_to_angles(s.direction(t0))
    _, ph1 = direction_to_angles(s.direction(t0 + s.segments[1].duration / 2))
    assert math.degrees(ph0) == pytest.approx(-45.0, abs=1e-6)
    assert math.degrees(ph1) == pytest.approx(90.0, abs=1e-6)


def test_marking_dwells_on_each_dot():
    s = load_scenario("esd-marking")
    dots = s.segments[1]
    t0 = s.segments[0].duration
    for k in range(dots.count):
        t = t0 + k * (dots.move + dots.dwell) + dots.move + dots.dwell / 2
        th, ph = direction_to_angles(s.direction(t))
        assert th == pytest.approx(dots.theta, abs=1e-9)
        assert math.cos(ph - 2 * math.pi * k / dots.count) == pytest.approx(1.0, abs=1e-9)


def test_operator_realism_rate_tremor_jitter_dropouts():
    s = load_scenario("stream-dropout")
    c = np.array(s.commands())
    gaps = np.diff(c[:, 1])
    assert np.median(gaps) == pytest.approx(1 / 200.0, rel=1e-6)
    big = gaps[gaps > 0.1]
    assert sorted(big) == pytest.approx([0.2 + 1 / 200.0, 0.5 + 1 / 200.0], abs=1e-9)
    tremor = load_scenario("tremor-hold")
    c = np.array(tremor.commands())
    assert np.all(c[:, 0] >= c[:, 1]) and 0 < np.max(c[:, 0] - c[:, 1]) < 0.01  # sent a little after sampling
    hold = c[(c[:, 1] > 1.5) & (c[:, 1] < 4.5)]
    d = np.array([angles_to_direction(th, ph) for th, ph in hold[:, 2:]])
    dev = np.degrees(np.arccos(np.clip(d @ angles_to_direction(math.radians(30), math.radians(30)), -1, 1)))
    assert 0.3 < dev.max() <= 0.5 * math.sqrt(2) + 1e-6  # two 0.5 deg components
    spectrum = np.abs(np.fft.rfft(hold[:, 2] - hold[:, 2].mean()))
    freqs = np.fft.rfftfreq(len(hold), 1 / 500.0)
    assert 8.0 <= freqs[np.argmax(spectrum)] <= 12.0
    assert tremor.commands() == tremor.commands()  # seeded


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    return p


GOOD = """name = "t"
description = "a test scenario"
[[segment]]
type = "move"
theta_deg = 20.0
phi_deg = 0.0
duration_s = 1.0
"""


@pytest.mark.parametrize(
    "edit, match",
    [
        (("theta_deg = 20.0", ""), r"segment\[0\] \(move\): theta_deg: missing key"),
        (
            ("theta_deg = 20.0", "theta_deg = 200.0"),
            r"segment\[0\] \(move\): theta_deg: 200.0 is above the maximum 180.0",
        ),
        (('type = "move"', 'type = "teleport"'), r"segment\[0\] \(teleport\): type: 'teleport' is not one of"),
        (("duration_s = 1.0", "duration_s = -1.0"), r"segment\[0\] \(move\): duration_s: must be positive, got -1.0"),
        (("duration_s = 1.0", "duration_s = 1.0\nspeed = 3"), r"segment\[0\] \(move\): speed: unknown key"),
        (
            ("duration_s = 1.0", "duration_s = 1.0\n[operator]\ndropouts = [[1.0]]"),
            r"operator.dropouts: must be a list of \[start_s, duration_s\]",
        ),
        (("duration_s = 1.0", "duration_s = 1.0\n[operator]\nrate_hz = 0"), r"operator.rate_hz: must be positive"),
    ],
)
def test_bad_files_name_the_segment_and_the_key(tmp_path, edit, match):
    with pytest.raises(ScenarioError, match=match):
        load_scenario(_write(tmp_path, GOOD.replace(*edit)))


def test_no_segments_and_unknown_name(tmp_path):
    with pytest.raises(ScenarioError, match="needs at least one"):
        load_scenario(_write(tmp_path, 'name = "t"\ndescription = "x"\n'))
    with pytest.raises(ScenarioError, match="neither a built-in scenario"):
        load_scenario("no-such-scenario")


def test_mcap_round_trip(tmp_path):
    msgs = [
        (1000.0 + i * 0.005, "/wrist/measured_js", {"stamp": 1000.0 + i * 0.005, "position": [i * 0.1, -i * 0.1]})
        for i in range(50)
    ]
    msgs.append((1000.1, "/wrist/operating_state", {"stamp": 1000.1, "state": "ENABLED"}))
    write_mcap(tmp_path / "r.mcap", msgs)
    back = list(read_mcap(tmp_path / "r.mcap"))
    assert len(back) == 51
    assert [m for m in back if m[1] == "/wrist/operating_state"][0][2]["state"] == "ENABLED"
    js = [m for m in back if m[1] == "/wrist/measured_js"]
    assert js[10][2]["position"] == [1.0, -1.0] and js[10][0] == pytest.approx(1000.05, abs=1e-6)
