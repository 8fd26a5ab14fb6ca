"""The sweep's tables and figures (controller.sweep) from rows whose metrics are known: the step metrics and the
segments' errors are columns, a parameter no metric sees is said to be blind in the table and on its figure,
and each figure has a panel per metric with its unit, a log axis for log-spaced values, a legend naming the
other parameter's values, nothing over its titles, and an SVG beside its PNG when asked."""

from __future__ import annotations

import itertools
import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wristctl.controller.sweep import (
    METRICS,
    SweepResult,
    _row,
    blind_parameters,
    log_spaced,
    parameter_unit,
    plot_sweep,
    segment_columns,
    sweep_figure,
    write_table,
)
from wristctl.kinematics.figures import layout_problems, pyplot

JERKS = (1e4, 3e4, 1e5)
TIMEOUTS = (0.03, 0.05)


def metrics(jerk: float) -> dict:
    """A run's metrics as `scenarios.compute` gives them, where only the step figures depend on the jerk."""
    rise = 0.05 + 1e3 / jerk
    return {
        "valid": True,
        "reasons": [],
        "tracking": {"rms_deg": 0.001, "p99_deg": 0.002, "max_deg": 0.003, "lag_ms": 0.0},
        "joints": {
            "peak_velocity": [10.0, 9.0],
            "peak_acceleration": [jerk / 100, 1.0],
            "peak_jerk": [jerk, 1.0],
            "limit_violations": 0,
        },
        "time_saturated_s": 0.0,
        "watchdog_events": 0,
        "errors": 0,
        "faults": [],
        "model_error": None,
        "steps": [
            {"rise_time_s": rise, "settling_time_s": 2 * rise, "overshoot_pct": 1.0, "final_error_deg": 0.01},
            {"rise_time_s": rise / 2, "settling_time_s": None, "overshoot_pct": 60.0, "final_error_deg": 0.5},
            {"rise_time_s": None, "settling_time_s": None, "overshoot_pct": None, "final_error_deg": None},
        ],
        "segments": [
            {"index": 1, "type": "hold", "rms_deg": 0.0},
            {"index": 2, "type": "step", "rms_deg": rise / 10},
        ],
    }


def result() -> SweepResult:
    keys = ["motion.max_jerk", "controller.command_timeout_s"]
    results = [
        {"index": i, "params": {keys[0]: j, keys[1]: t}, "metrics": metrics(j), "error": None, "wall_s": 1.0}
        for i, (j, t) in enumerate(itertools.product(JERKS, TIMEOUTS))
    ]
    seg = segment_columns(results)
    rows = [_row(r, keys, seg) for r in results]
    res = SweepResult(results, rows, keys, 6.0, segment_columns=seg)
    res.blind = blind_parameters(rows, keys, res.metric_columns)
    return res


def test_the_step_metrics_and_the_segments_errors_are_columns():
    res = result()
    assert res.segment_columns == ["segment_1_hold_rms_deg", "segment_2_step_rms_deg"]
    row = res.rows[0]
    rise = 0.05 + 1e3 / 1e4
    assert row["step_rise_time_s"] == pytest.approx(rise)  # the worst step with figures
    assert row["step_overshoot_pct"] == 60.0 and row["step_final_error_deg"] == 0.5
    assert row["step_settling_time_s"] is None and row["steps_unsettled"] == 1  # one step never settled: unknown
    assert row["segment_2_step_rms_deg"] == pytest.approx(rise / 10)


def test_a_parameter_no_metric_sees_is_said_to_be_blind(tmp_path):
    res = result()
    assert list(res.blind) == ["controller.command_timeout_s"]
    assert "no metric changes across its values (0.03, 0.05)" in res.blind["controller.command_timeout_s"]
    write_table(res, tmp_path, "s")
    assert "the metrics cannot see this parameter" in (tmp_path / "sweep.md").read_text()
    assert json.loads((tmp_path / "sweep.json").read_text())["blind"] == res.blind
    fig = sweep_figure(res, "controller.command_timeout_s")
    assert "the metrics cannot see controller.command_timeout_s" in fig._suptitle.get_text()
    pyplot().close(fig)


def test_a_random_sample_is_not_judged_blind():
    """Variants that never differ in one parameter alone cannot show what it does: no verdict either way."""
    rows = [{"valid": True, "a": 1, "b": 1, "m": 0.0}, {"valid": True, "a": 2, "b": 2, "m": 0.0}]
    assert blind_parameters(rows, ["a", "b"], ["m"]) == {}


def test_each_figure_has_a_panel_per_metric_with_units_a_log_axis_and_a_legend(tmp_path):
    res = result()
    fig = sweep_figure(res, "motion.max_jerk")
    panels = [a for a in fig.axes if a.axison]
    drawn = [n for n in res.metric_columns if any(isinstance(r[n], (int, float)) for r in res.rows)]
    assert len(panels) == len(drawn)
    assert all(a.get_xscale() == "log" for a in panels)
    assert all(a.get_xlabel() == "motion.max_jerk (mm/s^3)" for a in panels)
    assert all(a.get_ylabel() for a in panels)
    by_title = {a.get_title(): a for a in panels}
    assert by_title["step rise time (10-90 %), worst step"].get_ylabel() == "s"
    assert by_title["segment 2 (step): tracking error, RMS"].get_ylabel() == "deg"
    (legend,) = fig.legends
    assert [t.get_text() for t in legend.get_texts()] == [f"controller.command_timeout_s = {t:g}" for t in TIMEOUTS]
    assert layout_problems(fig) == []
    pyplot().close(fig)
    fig = sweep_figure(res, "controller.command_timeout_s")
    assert all(a.get_xscale() == "linear" for a in fig.axes if a.axison)
    assert layout_problems(fig) == []
    pyplot().close(fig)
    files = plot_sweep(res, tmp_path, also=("svg",))
    assert {p.name for p in files} == {f"{k}.{x}" for k in res.keys for x in ("png", "svg")}
    assert all(p.stat().st_size > 0 for p in files)
    assert (tmp_path / "motion.max_jerk.svg").read_text().lstrip().startswith("<?xml")


@settings(max_examples=200, deadline=None)
@given(st.floats(1e-6, 1e6), st.floats(1.5, 10.0), st.integers(3, 8))
def test_geometric_values_are_log_spaced_and_arithmetic_ones_are_not(start, ratio, n):
    """Values in a geometric progression over a factor of 4 or more are drawn on a log axis, evenly spaced ones
    (over less than two decades) on a linear one."""
    geometric = [start * ratio**i for i in range(n)]
    assert log_spaced(geometric) == (ratio ** (n - 1) >= 4)
    assert not log_spaced([start + start * (ratio - 1) * i for i in range(n)]) or 1 + (ratio - 1) * (n - 1) >= 100


def test_units_of_the_parameters():
    assert parameter_unit("motion.max_jerk") == "mm/s^3"
    assert parameter_unit("controller.command_timeout_s") == "s"
    assert parameter_unit("operator.tremor_amplitude_deg") == "deg"
    assert parameter_unit("model") == ""
    assert set(METRICS) >= {"step_rise_time_s", "step_settling_time_s", "step_overshoot_pct"}
