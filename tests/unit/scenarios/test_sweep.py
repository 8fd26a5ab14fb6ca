"""Parameter sweeps on simulated time (controller.sweep): a grid and a seeded random sample, on a process
pool and on dask.distributed (a LocalCluster), with the same worker function and the same results."""

from __future__ import annotations

import csv
import json

import pytest

from wristctl.config import ConfigError, load_config
from wristctl.controller.sweep import parse_axes, run_tasks, run_variant, sweep, sweep_figure, tasks_for, variants
from wristctl.scenarios import load_scenario

#: A small scenario: a step and a hold with tremor (1.2 s of stream).
SMALL = """name = "small-step"
description = "one step and a hold with tremor"
[operator]
rate_hz = 200.0
tremor_amplitude_deg = 0.2
jitter_s = 0.0005
seed = 9
[[segment]]
type = "step"
theta_deg = 25.0
phi_deg = 30.0
duration_s = 0.6
[[segment]]
type = "hold"
duration_s = 0.6
"""


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    p = tmp_path_factory.mktemp("scenario") / "small.toml"
    p.write_text(SMALL)
    return p


def test_axes_grid_and_random_sample():
    axes = parse_axes(["motion.max_jerk=1e4,5e4", "model=inconstant,constant", "operator.seed=1,2,3"])
    grid = variants(axes)
    assert len(grid) == 12 and grid[0] == {"motion.max_jerk": 1e4, "model": "inconstant", "operator.seed": 1}
    r = parse_axes(["motion.max_jerk=1e4..1e5", "model=inconstant,constant"], random=True)
    a, b = variants(r, random=5, seed=3), variants(r, random=5, seed=3)
    assert a == b and len(a) == 5 and all(1e4 <= v["motion.max_jerk"] <= 1e5 for v in a)
    assert variants(r, random=5, seed=4) != a
    with pytest.raises(ConfigError, match="needs --random"):
        parse_axes(["motion.max_jerk=1e4..1e5"])
    with pytest.raises(ConfigError, match="KEY=V1"):
        parse_axes(["motion.max_jerk"])


@pytest.mark.slow
def test_a_sweep_of_20_variants_on_two_processes_writes_its_table_and_plots(small, tmp_path):
    from wristctl.controller.cli import main

    out = tmp_path / "sweep"
    assert (
        main(
            [
                "scenario",
                "sweep",
                str(small),
                "--set",
                "motion.max_jerk=1e4,3e4,1e5,3e5",
                "--set",
                "controller.command_timeout_s=0.03,0.05",
                "--set",
                "operator.tremor_amplitude_deg=0,0.2,0.5",
                "--random",
                "20",
                "--seed",
                "1",
                "--jobs",
                "2",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    with open(out / "sweep.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 20 and all(r["error"] == "" for r in rows)
    data = json.loads((out / "sweep.json").read_text())
    assert [v["index"] for v in data["variants"]] == list(range(20))
    # each variant ran with its own parameters: the jerk limit is kept, and a lower one lags more
    for v in data["variants"]:
        jmax = v["params"]["motion.max_jerk"]
        assert max(v["metrics"]["joints"]["peak_jerk"]) <= jmax * 1.05
        assert v["metrics"]["joints"]["max_jerk"] == [jmax, jmax]
        assert v["metrics"]["watchdog_events"] == 0 and v["metrics"]["joints"]["limit_violations"] == 0
    assert "| variant |" in (out / "sweep.md").read_text()
    for key in ("motion.max_jerk", "controller.command_timeout_s", "operator.tremor_amplitude_deg"):
        assert (out / "plots" / f"{key}.png").stat().st_size > 1000
    # the same variant run here gives what the pool gave, to the bit
    sc, cfg = load_scenario(small), load_config()
    v = data["variants"][7]
    again = run_variant(tasks_for(sc, cfg, [v["params"]])[0])
    assert json.dumps(again["metrics"], sort_keys=True) == json.dumps(v["metrics"], sort_keys=True)


@pytest.mark.slow
def test_dask_distributed_runs_the_same_worker_function_with_the_same_results(small):
    distributed = pytest.importorskip("distributed")
    sc, cfg = load_scenario(small), load_config()
    params = variants(parse_axes(["motion.max_jerk=2e4,1e5", "model=inconstant,constant"]))
    tasks = tasks_for(sc, cfg, params)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster:
        on_dask = run_tasks(tasks, dask=cluster.scheduler_address, progress="on dask")  # in the order of the tasks
    local = run_tasks(tasks, jobs=2)
    assert [r["error"] for r in on_dask] == [None] * 4
    assert [json.dumps(r["metrics"], sort_keys=True) for r in on_dask] == [
        json.dumps(r["metrics"], sort_keys=True) for r in local
    ]
    # the model is a parameter like any other: the constant-curvature model tracks differently
    assert on_dask[0]["metrics"]["tracking"] != on_dask[1]["metrics"]["tracking"]


def test_a_variant_that_cannot_run_is_a_row_saying_why(small):
    sc, cfg = load_scenario(small), load_config()
    r = run_variant(tasks_for(sc, cfg, [{"model": "no-such-model"}])[0])
    assert r["metrics"] is None and r["error"]


def _drawn(fig) -> dict[str, set[float]]:
    """The x of every point drawn in each panel of a sweep figure, valid and invalid apart."""
    out: dict[str, set[float]] = {"valid": set(), "invalid": set()}
    for ax in fig.axes:
        for c in ax.collections:  # the invalid variants' crosses
            xs = {float(x) for x, _ in c.get_offsets()}
            out["invalid" if c.get_label() == "invalid" else "valid"] |= xs
        for line in ax.lines:  # the valid variants, a line for each combination of the other parameters
            out["valid"] |= {float(x) for x in line.get_xdata()}
    return out


def test_a_sweep_marks_each_invalid_variant_and_leaves_it_out_of_its_figures_unless_asked(small, tmp_path, capsys):
    """At 15 Hz every gap of the stream (67 ms) trips the watchdog: that variant is invalid, said in every table,
    and not drawn as if it were a result; --include-invalid draws it, as a red cross."""
    from wristctl.controller.cli import main

    res = sweep(str(small), parse_axes(["operator.rate_hz=200,15,100"]), jobs=1, out=tmp_path / "s")
    assert [r["valid"] for r in res.rows] == [True, False, True]
    assert res.rows[1]["reasons"].startswith("watchdog stop at") and res.rows[0]["reasons"] == ""
    with open(tmp_path / "s" / "sweep.csv") as f:
        assert [r["valid"] for r in csv.DictReader(f)] == ["True", "False", "True"]
    assert "| valid | reasons |" in (tmp_path / "s" / "sweep.md").read_text()
    fig = sweep_figure(res, "operator.rate_hz")
    assert _drawn(fig) == {"valid": {200.0, 100.0}, "invalid": set()}
    assert fig._suptitle.get_text().startswith("1 invalid variant(s) of 3 left out")
    fig = sweep_figure(res, "operator.rate_hz", include_invalid=True)
    assert _drawn(fig) == {"valid": {200.0, 100.0}, "invalid": {15.0}}
    # the command line: the table marks it, and says why, and where it went
    args = ["scenario", "sweep", str(small), "--set", "operator.rate_hz=200,15", "--jobs", "1", "--no-progress"]
    assert main([*args, "--out", str(tmp_path / "cli")]) == 0
    out = capsys.readouterr().out
    assert "variant 1 INVALID: watchdog stop at" in out
    assert "1 of 2 variants INVALID (variant 1): left out of the figures (--include-invalid)" in out
    assert main([*args, "--out", str(tmp_path / "cli2"), "--include-invalid"]) == 0
    assert "1 of 2 variants INVALID (variant 1): drawn in the figures, marked" in capsys.readouterr().out
