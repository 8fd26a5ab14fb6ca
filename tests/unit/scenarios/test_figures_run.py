"""A run's figures (scenarios.plots): the tracking figure has a tracking-error panel (the angle at the run's best
lag), no Phi where the wrist is straight nor over a blip out of straight, and nothing over a title."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wristctl.kinematics import angles_to_direction
from wristctl.kinematics.figures import layout_problems, pyplot
from wristctl.scenarios import RunRecord, builtin_names, load_scenario
from wristctl.scenarios.metrics import tracking
from wristctl.scenarios.plots import BLIP_S, PHI_SCATTER_DEG, STRAIGHT_DEG, _phi_deg, run_figures, straight_deg
from wristctl.scenarios.scenario import Scenario
from wristctl.scenarios.segments import Hold, Move, Step


def record(lag: float = 0.02, offset_deg: float = 0.0) -> RunRecord:
    """Commands at 200 Hz along a scenario; feedback at 500 Hz that follows them `lag` s late, bent `offset_deg`
    more, with a blip of 3 deg for 50 ms while it holds straight."""
    sc = Scenario("s", "generated", (Hold(0.3), Move(0.6, theta=0.5, phi=1.0), Step(0.6, theta=0.2, phi=-2.0)))
    cmds = [(float(t), float(th), float(ph)) for _, t, th, ph in sc.commands()]
    ct = np.array([c[0] for c in cmds])
    fb = []
    for t in np.arange(0.00037, sc.duration, 1 / 500):
        k = max(0, int(np.searchsorted(ct, t - lag)) - 1)
        _, th, ph = cmds[k]
        th += math.radians(offset_deg) + (math.radians(3.0) if 0.1 <= t < 0.15 else 0.0)  # a blip while held
        d = [float(x) for x in angles_to_direction(th, ph)]
        q = [2.0 * th, -th]
        fb.append(("measured_cp", {"stamp": float(t), "theta": th, "phi": ph, "direction": d, "position": d}))
        fb.append(("measured_js", {"stamp": float(t), "position": q}))
        fb.append(
            ("setpoint_js", {"stamp": float(t), "position": q, "velocity": [0.0, 0.0], "acceleration": [0.0, 0.0]})
        )
    motion = {k: [1e9, 1e9] for k in ("max_velocity", "max_acceleration", "max_jerk")}
    return RunRecord(sc, 0.0, cmds, fb, {"joint_limits": {"dl_max": [3.0, 3.0]}, "motion_limits": motion})


def test_the_tracking_figure_has_a_tracking_error_panel_at_the_best_lag():
    rec = record(lag=0.02, offset_deg=0.5)
    figs = run_figures(rec)
    fig = figs["tracking.png"]
    panel = next(a for a in fig.axes if a.get_ylabel() == "tracking error (deg)")
    (line,) = [ln for ln in panel.lines if ln.get_label().startswith("measured vs commanded")]
    lag_ms = tracking(rec)["lag_ms"]
    assert 15 <= lag_ms <= 20 and f"{lag_ms:.0f} ms earlier" in line.get_label()  # commands hold 5 ms each
    err = np.asarray(line.get_ydata())
    # at the best lag the measured direction is the command's bent 0.5 deg more, bar the samples where the 1 ms
    # the lag is off by meets the command's moving
    assert np.mean(np.abs(err - 0.5) < 1e-6) > 0.85  # and the blip
    assert line.get_xdata()[0] < 0.05 and line.get_xdata()[-1] > 1.45
    phi = next(a for a in fig.axes if a.get_ylabel().startswith("Phi"))
    (measured,) = [ln for ln in phi.lines if ln.get_label() == "measured"]
    x, y = np.asarray(measured.get_xdata()), np.asarray(measured.get_ydata())
    assert np.isnan(y[(x >= 0.1) & (x < 0.15)]).all()  # the blip draws no Phi
    assert not np.isnan(y[(x > 0.6) & (x < 0.9)]).any()  # the bend does
    for name, f in figs.items():
        assert layout_problems(f) == [], name
        pyplot().close(f)


@settings(max_examples=100, deadline=None)
@given(st.floats(0.0, BLIP_S * 0.9), st.floats(BLIP_S * 1.2, 1.0), st.floats(STRAIGHT_DEG + 0.1, 30.0))
def test_phi_is_not_drawn_over_a_blip_out_of_straight_but_is_over_a_bend(blip, bend, theta_deg):
    t = np.arange(0.0, 3.0, 0.002)
    theta = np.zeros_like(t)
    theta[(t >= 0.5) & (t < 0.5 + blip)] = math.radians(theta_deg)  # the blip
    theta[(t >= 1.5) & (t < 1.5 + bend)] = math.radians(theta_deg)  # a bend
    phi = np.full_like(t, 1.0)
    out = _phi_deg(theta, phi, t)
    assert np.isnan(out[t < 1.5]).all()
    assert not np.isnan(out[(t >= 1.5) & (t < 1.5 + bend)]).any()
    assert out[(t >= 1.5) & (t < 1.5 + bend)] == pytest.approx(math.degrees(1.0))
    assert not np.isnan(_phi_deg(theta, phi)[(t >= 0.5) & (t < 0.5 + blip)]).all() or blip < 0.002  # without t: drawn


def test_a_runs_figures_are_written_in_svg_and_pdf_beside_their_png(tmp_path):
    from wristctl.scenarios.plots import plot_run

    files = plot_run(record(), tmp_path, also=("svg", "pdf"))
    names = {p.name for p in files}
    assert names == {f"{n}.{x}" for n in ("tracking", "joints", "path") for x in ("png", "svg", "pdf")}
    assert (tmp_path / "tracking.pdf").read_bytes().startswith(b"%PDF")
    with pytest.raises(ValueError, match="figure formats \\['eps'\\]"):
        plot_run(record(), tmp_path, also=("eps",))


@pytest.mark.parametrize("name", builtin_names())
def test_the_phi_a_figure_draws_is_the_motions_not_the_tremors_scatter_near_straight(name):
    """Phi as the figures draw it for each built-in scenario is within PHI_SCATTER_DEG (and a little) of the Phi
    of the same scenario without tremor or jitter: near straight, the tremor's scatter over a small theta drew
    spikes of 4 to 14 deg."""
    sc = load_scenario(name)
    clean = replace(sc, operator=replace(sc.operator, tremor_amplitude=0.0, jitter_s=0.0))
    c, k = np.array(sc.commands()), np.array(clean.commands())
    straight = straight_deg(c[:, 2], sc.operator.tremor_amplitude)
    drawn, ideal = _phi_deg(c[:, 2], c[:, 3], c[:, 1], straight), _phi_deg(k[:, 2], k[:, 3], k[:, 1], straight)
    both = ~np.isnan(drawn) & ~np.isnan(ideal)
    d = np.abs(drawn - ideal)[both] % 360.0
    assert both.sum() > 0.3 * len(c) or not np.degrees(c[:, 2]).max() > 10
    assert float(np.minimum(d, 360.0 - d).max(initial=0.0)) < PHI_SCATTER_DEG * 1.5
