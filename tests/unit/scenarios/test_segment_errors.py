"""Per-segment tracking errors (`metrics.segment_errors`): together they are the run's tracking error (the same
samples, the same lag), searched by hypothesis over generated runs; a segment without a counted sample says why."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wristctl.kinematics import angles_to_direction
from wristctl.scenarios import RunRecord
from wristctl.scenarios.metrics import segment_errors, summary_markdown, tracking
from wristctl.scenarios.scenario import Scenario
from wristctl.scenarios.segments import Hold, Move, Sinusoid, Step


def run(segments: tuple, lag: float, noise_deg: float, seed: int, rate: float = 200.0) -> RunRecord:
    """Commands at `rate` along the scenario, and measured_cp at 500 Hz: the command `lag` s earlier plus noise."""
    sc = Scenario("s", "generated", segments)
    cmds = [(float(t), float(th), float(ph)) for _, t, th, ph in sc.commands()]
    ct = np.array([c[0] for c in cmds])
    rng = np.random.default_rng(seed)
    fb = []
    # the samples fall between the commands' instants (0.37 ms after a 2 ms grid): at a tie, the lag given in
    # ms and the one tracking found in s could pick different commands by the last bit of a float
    for t in np.arange(0.00037, sc.duration, 1 / 500):
        k = max(0, int(np.searchsorted(ct, t - lag)) - 1)
        th = cmds[k][1] + math.radians(noise_deg) * abs(rng.standard_normal())
        fb.append(
            ("measured_cp", {"stamp": float(t), "direction": [float(x) for x in angles_to_direction(th, cmds[k][2])]})
        )
    return RunRecord(sc, 0.0, cmds, fb, {})


segment = st.one_of(
    st.builds(Hold, st.floats(0.3, 1.0)),
    st.builds(Move, st.floats(0.3, 1.0), theta=st.floats(0.0, 1.0), phi=st.floats(-3.0, 3.0)),
    st.builds(Step, st.floats(0.5, 1.0), settle=st.floats(0.0, 0.4), theta=st.floats(0.0, 1.0), phi=st.floats(-3, 3)),
    st.builds(
        Sinusoid,
        st.floats(0.3, 1.0),
        theta=st.floats(0.2, 0.8),
        phi=st.floats(-3.0, 3.0),
        amplitude=st.floats(0.0, 0.2),
        frequency=st.floats(0.5, 3.0),
        axis=st.sampled_from(["theta", "phi"]),
    ),
)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(
    st.lists(segment, min_size=1, max_size=4).map(tuple),
    st.floats(0.0, 0.1),
    st.floats(0.0, 0.5),
    st.integers(0, 2**16),
)
def test_the_segments_errors_together_are_the_runs(segments, lag, noise, seed):
    rec = run(segments, lag, noise, seed)
    whole = tracking(rec)
    parts = segment_errors(rec, whole["lag_ms"])
    assert [p["index"] for p in parts] == list(range(1, len(segments) + 1))
    counted = [p for p in parts if p["rms_deg"] is not None]
    assert sum(p["samples"] for p in parts) == whole["samples"]
    if whole["samples"] == 0:
        assert not counted and all(p["note"] for p in parts)
        return
    rms = math.sqrt(sum(p["samples"] * p["rms_deg"] ** 2 for p in counted) / whole["samples"])
    assert rms == pytest.approx(whole["rms_deg"], rel=1e-9, abs=1e-12)
    assert max(p["max_deg"] for p in counted) == pytest.approx(whole["max_deg"], rel=1e-9, abs=1e-12)
    for p, seg in zip(parts, segments, strict=True):
        assert p["end_s"] - p["start_s"] == pytest.approx(seg.duration)


def test_a_segment_of_settling_only_says_why_and_the_summary_has_a_row_each():
    rec = run((Hold(0.5), Step(0.6, settle=0.6, theta=0.4, phi=0.0), Hold(0.5)), 0.01, 0.0, 1)
    parts = segment_errors(rec, tracking(rec)["lag_ms"])
    assert parts[1]["rms_deg"] is None and "left out of the metrics" in parts[1]["note"], parts[1]
    assert parts[1]["type"] == "step" and parts[2]["rms_deg"] is not None
    m = {
        "scenario": "s",
        "description": "d",
        "tracking": tracking(rec),
        "joints": {
            k: [0.0, 0.0]
            for k in ("peak_velocity", "peak_acceleration", "peak_jerk", "max_velocity", "max_acceleration", "max_jerk")
        }
        | {"limit_violations": 0},
        "time_saturated_s": 0.0,
        "watchdog_events": 0,
        "stopped_after_stream": False,
        "errors": 0,
        "loop": {},
        "segments": parts,
    }
    text = summary_markdown(m)
    assert "segment 2 (step, 0.50 to 1.10 s): tracking error (deg) | - (" in text
    assert "segment 3 (hold, 1.10 to 1.60 s): tracking error (deg) | RMS " in text
