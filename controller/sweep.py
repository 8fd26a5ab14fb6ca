"""Parameter sweeps of a scenario on simulated time, in parallel processes or on a dask.distributed cluster.

`wristctl scenario sweep NAME --set KEY=V1,V2 ... [--random N --seed S] [--jobs J] [--dask ADDR]`:
the variants are a grid over every ``--set`` (or, with ``--random N``, N variants drawn with a
seeded generator: a value from each list, or uniformly from a ``LO..HI`` range); the keys are
`controller.simtime.apply_overrides`'s (``motion.max_jerk``, ``controller.command_timeout_s``,
``operator.tremor_amplitude_deg``, ``model``, ...). Each variant runs on simulated time
(`controller.simtime.simulate`), deterministic for its seed, so a variant gives the same
metrics wherever it runs.

`run_variant` is the one function that runs a variant: a top-level function of a picklable
dict, mapped over the variants by a local process pool (``--jobs``) or by dask.distributed's
``Client.map`` (``--dask SCHEDULER_ADDRESS``), the same function either way. The sweep writes
``sweep.csv``, ``sweep.json`` and ``sweep.md`` (one row per variant: its parameters, whether it
is valid and why not, and the metrics of `METRICS`) and ``plots/KEY.png`` for each parameter
(each metric against it). An invalid variant (a FAULT, a watchdog stop, an early end, ...:
`scenarios.metrics.troubles`, or a variant that could not run) is marked in the tables and left
out of the figures, unless ``include_invalid`` (``--include-invalid``) draws it, marked.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import multiprocessing
import os
import random as _random
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from wristctl.config import Config, ConfigError, load_config
from wristctl.scenarios import Scenario, compute, load_scenario

#: The table's metric columns: name -> how it is read from a run's metrics (None when it does not apply).
METRICS: dict[str, Callable[[dict[str, Any]], Any]] = {
    "rms_deg": lambda m: m["tracking"]["rms_deg"],
    "p99_deg": lambda m: m["tracking"]["p99_deg"],
    "max_deg": lambda m: m["tracking"]["max_deg"],
    "lag_ms": lambda m: m["tracking"]["lag_ms"],
    "peak_velocity_mm_s": lambda m: max(m["joints"]["peak_velocity"]),
    "peak_acceleration_mm_s2": lambda m: max(m["joints"]["peak_acceleration"]),
    "peak_jerk_mm_s3": lambda m: max(m["joints"]["peak_jerk"]),
    "limit_violations": lambda m: m["joints"]["limit_violations"],
    "time_saturated_s": lambda m: m["time_saturated_s"],
    "watchdog_events": lambda m: m["watchdog_events"],
    "errors": lambda m: m["errors"],
    "faults": lambda m: len(m["faults"]),
    "model_position_rms_mm": lambda m: (m["model_error"] or {}).get("position_rms_mm"),
    # the step segments' figures, the worst of the run's steps (None for a run without a step that has them)
    "step_rise_time_s": lambda m: _worst(m, "rise_time_s"),
    "step_settling_time_s": lambda m: _worst(m, "settling_time_s"),
    "step_overshoot_pct": lambda m: _worst(m, "overshoot_pct"),
    "step_final_error_deg": lambda m: _worst(m, "final_error_deg"),
    # steps that never settled into their band within their segment (their settling time is None)
    "steps_unsettled": lambda m: _unsettled(m),
}

#: Each metric's title and unit, for the figures (a metric without a unit is a count).
LABELS: dict[str, tuple[str, str]] = {
    "rms_deg": ("tracking error, RMS", "deg"),
    "p99_deg": ("tracking error, 99th percentile", "deg"),
    "max_deg": ("tracking error, max", "deg"),
    "lag_ms": ("lag of the best fit", "ms"),
    "peak_velocity_mm_s": ("peak joint speed", "mm/s"),
    "peak_acceleration_mm_s2": ("peak joint acceleration", "mm/s^2"),
    "peak_jerk_mm_s3": ("peak joint jerk", "mm/s^3"),
    "limit_violations": ("joint limit violations", ""),
    "time_saturated_s": ("time saturated", "s"),
    "watchdog_events": ("watchdog stops in the stream", ""),
    "errors": ("error messages", ""),
    "faults": ("faults", ""),
    "model_position_rms_mm": ("model position error, RMS", "mm"),
    "step_rise_time_s": ("step rise time (10-90 %), worst step", "s"),
    "step_settling_time_s": ("step settling time (2 %), worst step", "s"),
    "step_overshoot_pct": ("step overshoot, worst step", "%"),
    "step_final_error_deg": ("step final error, worst step", "deg"),
    "steps_unsettled": ("steps never settled", ""),
}

#: Units of the parameters a sweep may set, by key or by the suffix of its last part.
_PARAMETER_UNITS = {
    "motion.max_velocity": "mm/s",
    "motion.max_acceleration": "mm/s^2",
    "motion.max_jerk": "mm/s^3",
    "operator.tremor_hz": "Hz",
    "operator.rate_hz": "Hz",
}
_SUFFIX_UNITS = {"_s": "s", "_ms": "ms", "_deg": "deg", "_hz": "Hz", "_mm": "mm", "_pct": "%"}


def parameter_unit(key: str) -> str:
    """The unit of a swept parameter (``motion.max_jerk``: mm/s^3, ``controller.command_timeout_s``: s), or ''."""
    if key in _PARAMETER_UNITS:
        return _PARAMETER_UNITS[key]
    last = key.rsplit(".", 1)[-1]
    return next((u for suffix, u in _SUFFIX_UNITS.items() if last.endswith(suffix)), "")


def _steps(m: dict[str, Any], name: str) -> list[float]:
    return [st[name] for st in m.get("steps") or [] if st.get(name) is not None]


def _worst(m: dict[str, Any], name: str) -> float | None:
    values = _steps(m, name)
    if name == "settling_time_s" and _unsettled(m):
        return None  # a step that never settled has no settling time: the worst is not known
    return max(values) if values else None


def _unsettled(m: dict[str, Any]) -> int | None:
    steps = [st for st in m.get("steps") or [] if st.get("overshoot_pct") is not None]  # the steps with figures
    return sum(st.get("settling_time_s") is None for st in steps) if steps else None


def segment_columns(results: list[dict[str, Any]]) -> list[str]:
    """The per-segment error columns (``segment_2_step_rms_deg``, ...) of the variants' scenario, from the first
    variant that has metrics (every variant runs the same segments)."""
    for r in results:
        if r.get("metrics"):
            return [f"segment_{sg['index']}_{sg['type']}_rms_deg" for sg in r["metrics"].get("segments") or []]
    return []


def blind_parameters(rows: list[dict[str, Any]], keys: list[str], columns: list[str]) -> dict[str, str]:
    """The swept parameters no metric sees: KEY -> what the sweep says of it.

    A parameter is blind when, among the valid variants that differ in it alone (the other parameters held),
    every metric of `columns` is the same (bit for bit: simulated time is deterministic). A parameter whose
    variants never differ in it alone (a random sample) is not judged.
    """
    out: dict[str, str] = {}
    valid = [r for r in rows if r["valid"]]
    for key in keys:
        groups: dict[str, list[dict[str, Any]]] = {}
        for r in valid:
            groups.setdefault(repr([r[k] for k in keys if k != key]), []).append(r)
        compared = [g for g in groups.values() if len({repr(r[key]) for r in g}) > 1]
        if not compared:
            continue
        if all(len({repr([r[c] for c in columns]) for r in g}) == 1 for g in compared):
            values = sorted({repr(r[key]) for g in compared for r in g})
            out[key] = (
                f"{key}: no metric changes across its values ({', '.join(values)}): the metrics cannot see this "
                "parameter in this scenario (it may act where nothing is measured, or not at all)"
            )
    return out


@dataclass(frozen=True)
class Axis:
    """One swept key: its values, or (with --random) a range to draw from uniformly."""

    key: str
    values: tuple[Any, ...] = ()
    low: float | None = None
    high: float | None = None


def parse_axes(sets: list[str], random: bool = False) -> list[Axis]:
    """``KEY=V1,V2,...`` (and, for random sampling, ``KEY=LO..HI``) as axes."""
    from wristctl.controller.simtime import parse_value

    axes: list[Axis] = []
    for item in sets:
        key, sep, spec = item.partition("=")
        key, spec = key.strip(), spec.strip()
        if not sep or not key or not spec:
            raise ConfigError(f"--set {item!r}: expected KEY=V1,V2,... or KEY=LO..HI")
        if any(a.key == key for a in axes):
            raise ConfigError(f"--set {key}: given twice")
        if ".." in spec and "," not in spec:
            lo, hi = (parse_value(x) for x in spec.split("..", 1))
            if not random:
                raise ConfigError(f"--set {item}: a range LO..HI needs --random N")
            if (
                not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in (lo, hi))
                or lo > hi
            ):
                raise ConfigError(f"--set {item}: a range needs two finite numbers, LO <= HI")
            axes.append(Axis(key, low=float(lo), high=float(hi)))
        else:
            axes.append(Axis(key, tuple(parse_value(v) for v in spec.split(",") if v.strip())))
    if not axes:
        raise ConfigError("a sweep needs at least one --set KEY=V1,V2,...")
    return axes


def variants(axes: list[Axis], random: int | None = None, seed: int = 0) -> list[dict[str, Any]]:
    """The grid over every axis, or `random` variants drawn with `seed`."""
    if random is None:
        keys = [a.key for a in axes]
        return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*(a.values for a in axes))]
    if random < 1:
        raise ConfigError(f"--random {random}: needs at least 1 variant")
    rng = _random.Random(seed)
    return [
        {
            a.key: (rng.uniform(a.low, a.high) if a.low is not None and a.high is not None else rng.choice(a.values))
            for a in axes
        }
        for _ in range(random)
    ]


def run_variant(task: dict[str, Any]) -> dict[str, Any]:
    """Run one variant on simulated time; the worker function of the local pool and of dask alike.

    `task`: ``index``, ``scenario`` (a Scenario), ``cfg`` (a Config), ``params`` (KEY -> value),
    ``plant``, ``report`` (a folder for the variant's full report, or None), ``source``.
    Returns ``index``, ``params``, ``metrics`` (the run's, as `scenarios.compute` gives them),
    ``error`` (None, or why the variant could not run), ``wall_s``, ``cpu_s`` and ``host``.
    """
    from wristctl.controller.simtime import apply_overrides, simulate

    t0, c0 = time.perf_counter(), time.process_time()
    out: dict[str, Any] = {"index": task["index"], "params": dict(task["params"]), "metrics": None, "error": None}
    try:
        setup = apply_overrides(task["cfg"], task["scenario"], task["params"], plant=task.get("plant", "motors"))
        run = simulate(setup.scenario, setup.cfg, setup.plant, None, setup.tracker_noise_mm, setup.tracker_noise_deg)
        if task.get("report"):
            from wristctl.controller.scenario_runner import write_report

            metrics = write_report(run.record, run.recorder, Path(task["report"]), source=task.get("source"))
        else:
            metrics = compute(run.record)
        out["metrics"] = json.loads(json.dumps(metrics, default=_plain))
    except Exception as e:  # one variant that cannot run is a row saying why, not the end of the sweep
        out["error"] = f"{type(e).__name__}: {e}"
    out.update(wall_s=time.perf_counter() - t0, cpu_s=time.process_time() - c0, host=os.uname().nodename)
    return out


def _plain(o: Any) -> Any:
    if hasattr(o, "tolist"):
        return o.tolist()
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


@dataclass
class SweepResult:
    """The variants' results in variant order, the table's rows, and the files written."""

    results: list[dict[str, Any]]
    rows: list[dict[str, Any]]
    keys: list[str]
    wall_s: float
    files: list[Path] = field(default_factory=list)
    #: the metric columns beyond METRICS: each segment's tracking error
    segment_columns: list[str] = field(default_factory=list)
    #: swept parameters that no metric sees (`blind_parameters`), each with the sentence the sweep says
    blind: dict[str, str] = field(default_factory=dict)

    @property
    def metric_columns(self) -> list[str]:
        return [*METRICS, *self.segment_columns]


def tasks_for(
    scenario: Scenario,
    cfg: Config,
    params: list[dict[str, Any]],
    plant: str = "motors",
    report_root: Path | None = None,
    source: str | None = None,
) -> list[dict[str, Any]]:
    """The picklable tasks of `run_variant`, one per variant."""
    return [
        {
            "index": i,
            "scenario": scenario,
            "cfg": cfg,
            "params": p,
            "plant": plant,
            "source": source,
            "report": str(report_root / f"variant-{i:04d}") if report_root is not None else None,
        }
        for i, p in enumerate(params)
    ]


class _Progress:
    """A rich progress bar of the variants done, and how many of them are invalid (transient)."""

    def __init__(self, total: int, label: str) -> None:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        self.p = Progress(
            TextColumn(f"[bold]{label}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("variants, {task.fields[invalid]} invalid"),
            TimeElapsedColumn(),
            transient=True,
        )
        self.p.start()
        self.task = self.p.add_task(label, total=total, invalid=0)
        self.invalid = 0

    def done(self, result: dict[str, Any]) -> None:
        m = result.get("metrics")
        self.invalid += result.get("error") is not None or not (m or {}).get("valid", True)
        self.p.update(self.task, advance=1, invalid=self.invalid)

    def close(self) -> None:
        self.p.stop()


def run_tasks(
    tasks: list[dict[str, Any]], jobs: int | None = None, dask: str | None = None, progress: bool | str = False
) -> list[dict[str, Any]]:
    """`run_variant` over every task: on a dask.distributed scheduler, in a pool of `jobs` processes, or here
    (jobs 1); in the tasks' order. `progress`: a rich progress bar as the variants finish (a string: its label)."""
    bar = _Progress(len(tasks), progress if isinstance(progress, str) else "sweep") if progress and tasks else None
    results: dict[int, dict[str, Any]] = {}

    def finished(k: int, r: dict[str, Any]) -> None:
        results[k] = r
        if bar is not None:
            bar.done(r)

    try:
        if dask:
            import distributed
            from distributed import Client

            # distributed leaves Client.__init__ unannotated
            with Client(dask) as client:  # type: ignore[no-untyped-call]
                futures = client.map(run_variant, tasks, pure=False)
                index = {f.key: k for k, f in enumerate(futures)}
                for f in distributed.as_completed(futures):  # type: ignore[no-untyped-call]
                    finished(index[f.key], f.result())
            return [results[k] for k in range(len(tasks))]
        jobs = jobs or os.cpu_count() or 1
        if jobs < 1:
            raise ConfigError(f"--jobs {jobs}: needs at least 1")
        if jobs == 1 or len(tasks) == 1:
            for k, t in enumerate(tasks):
                finished(k, run_variant(t))
            return [results[k] for k in range(len(tasks))]
        methods = multiprocessing.get_all_start_methods()
        ctx = multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")
        if ctx.get_start_method() == "forkserver":
            ctx.set_forkserver_preload(["wristctl.controller.simtime"])  # each worker forks with it imported
        with ProcessPoolExecutor(max_workers=min(jobs, len(tasks)), mp_context=ctx) as pool:
            pending = {pool.submit(run_variant, t): k for k, t in enumerate(tasks)}
            for fut in as_completed(pending):
                finished(pending[fut], fut.result())
        return [results[k] for k in range(len(tasks))]
    finally:
        if bar is not None:
            bar.close()


def sweep(
    name: str,
    axes: list[Axis],
    random: int | None = None,
    seed: int = 0,
    jobs: int | None = None,
    dask: str | None = None,
    out: Path | None = None,
    plant: str = "motors",
    reports: bool = False,
    cfg: Config | None = None,
    plots: bool = True,
    include_invalid: bool = False,
    progress: bool = False,
    figures: tuple[str, ...] = (),
) -> SweepResult:
    """Run the variants of scenario `name` and write the table and the plots to `out` (the plots without the
    invalid variants unless `include_invalid`; `progress`: a rich progress bar; `figures`: formats written
    beside each PNG, svg or pdf)."""
    from wristctl.controller.simtime import apply_overrides

    scenario = load_scenario(name)
    cfg = cfg or load_config()
    params = variants(axes, random, seed)
    for p in params:  # a bad key or value is refused before anything runs
        apply_overrides(cfg, scenario, p, plant=plant)
    out = out or Path("reports") / f"sweep-{scenario.name}"
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    tasks = tasks_for(scenario, cfg, params, plant, out if reports else None, name)
    results = run_tasks(tasks, jobs, dask, f"sweep of {scenario.name}" if progress else False)
    wall = time.perf_counter() - t0
    keys = [a.key for a in axes]
    seg = segment_columns(results)
    rows = [_row(r, keys, seg) for r in results]
    res = SweepResult(results, rows, keys, wall, segment_columns=seg)
    res.blind = blind_parameters(rows, keys, res.metric_columns)
    res.files = write_table(res, out, scenario.name)
    if plots:
        res.files += plot_sweep(res, out / "plots", include_invalid, also=figures)
    return res


def _row(r: dict[str, Any], keys: list[str], segment_cols: list[str] | None = None) -> dict[str, Any]:
    row: dict[str, Any] = {"variant": r["index"], **{k: r["params"][k] for k in keys}}
    m = r["metrics"]
    if m is None:  # it could not run: invalid, and why is its error
        row["valid"], row["reasons"] = False, r["error"] or "no metrics"
    else:
        row["valid"], row["reasons"] = bool(m.get("valid", True)), "; ".join(m.get("reasons", []))
    for name, get in METRICS.items():
        row[name] = get(m) if m is not None else None
    by_column = {
        f"segment_{sg['index']}_{sg['type']}_rms_deg": sg.get("rms_deg") for sg in (m or {}).get("segments") or []
    }
    for c in segment_cols or []:
        row[c] = by_column.get(c)
    row["error"] = r["error"] or ""
    row["wall_s"] = round(r["wall_s"], 3)
    return row


def write_table(res: SweepResult, out: Path, name: str) -> list[Path]:
    """sweep.csv, sweep.json (every variant's full metrics too) and sweep.md."""
    cols = list(res.rows[0]) if res.rows else ["variant"]
    with open(out / "sweep.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        w.writerows(res.rows)
    (out / "sweep.json").write_text(
        json.dumps(
            {
                "scenario": name,
                "keys": res.keys,
                "wall_s": res.wall_s,
                "blind": res.blind,
                "rows": res.rows,
                "variants": res.results,
            },
            indent=1,
            default=_plain,
        )
    )
    lines = [f"# sweep of {name}: {len(res.rows)} variants", ""]
    lines += [f"- **{note}**" for note in res.blind.values()] + ([""] if res.blind else [])
    lines += [
        "| " + " | ".join(cols) + " |",
        "|" + "---|" * len(cols),
    ]
    lines += ["| " + " | ".join(_cell(row[c]) for c in cols) + " |" for row in res.rows]
    (out / "sweep.md").write_text("\n".join(lines) + "\n")
    return [out / "sweep.csv", out / "sweep.json", out / "sweep.md"]


def _cell(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def plot_sweep(res: SweepResult, out: Path, include_invalid: bool = False, also: tuple[str, ...] = ()) -> list[Path]:
    """One figure per parameter, `sweep_figure`, as plots/KEY.png (and KEY.svg or KEY.pdf for each of `also`)."""
    from wristctl.kinematics.figures import save_figure

    out.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    for key in res.keys:
        png = save_figure(sweep_figure(res, key, include_invalid), out / f"{key.replace('/', '_')}.png", 80, also)
        files += [png, *(png.with_suffix(f".{fmt}") for fmt in also)]
    return files


def log_spaced(values: list[Any]) -> bool:
    """True for positive numbers spread evenly on a log scale rather than a linear one (1e4, 3e4, 1e5), or over
    two decades or more: the axis to draw them on is logarithmic."""
    xs = sorted({float(v) for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)})
    if len(xs) < 2 or xs[0] <= 0 or len(xs) != len({repr(v) for v in values}):
        return False
    if xs[-1] / xs[0] >= 100:
        return True
    if len(xs) < 3 or xs[-1] / xs[0] < 4:
        return False
    lin, lg = np.diff(xs), np.diff(np.log(xs))
    return float(np.std(lg) / np.mean(lg)) < 0.5 * float(np.std(lin) / np.mean(lin))


def _label(column: str) -> tuple[str, str]:
    if column in LABELS:
        return LABELS[column]
    if column.startswith("segment_") and column.endswith("_rms_deg"):
        index, kind = column[len("segment_") : -len("_rms_deg")].split("_", 1)
        return f"segment {index} ({kind}): tracking error, RMS", "deg"
    return column, ""


def _sortable(v: Any) -> tuple[int, Any]:
    return (0, float(v)) if _numeric(v) else (1, str(v))


def _numeric(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def sweep_figure(res: SweepResult, key: str, include_invalid: bool = False) -> Any:
    """One panel per metric (that has a value) against parameter `key`, each with its unit; a log axis for
    log-spaced values. With more parameters, each combination of the others is a line of its own colour,
    named in the legend. Invalid variants are left out (the figure says how many), or with `include_invalid`
    drawn as red crosses. A parameter no metric sees says so at the top."""
    from wristctl.kinematics.figures import pyplot

    plt = pyplot()
    rows = res.rows if include_invalid else [r for r in res.rows if r["valid"]]
    left_out = len(res.rows) - len(rows)
    invalid = sum(not r["valid"] for r in rows)
    names = [n for n in res.metric_columns if any(_numeric(r.get(n)) for r in rows)]
    xs = [r[key] for r in res.rows]  # the axis of every variant: a figure's ticks do not depend on which are valid
    numeric = all(_numeric(x) for x in xs)
    log = numeric and log_spaced(xs)
    labels = sorted({str(x) for x in xs}) if not numeric else []
    others = [k for k in res.keys if k != key]

    def combo(r: dict[str, Any]) -> str:
        return ", ".join(f"{k} = {r[k]:g}" if _numeric(r[k]) else f"{k} = {r[k]}" for k in others)

    order: dict[str, tuple[Any, ...]] = {combo(r): tuple(_sortable(r[k]) for k in others) for r in res.rows}
    groups = sorted(order, key=lambda g: order[g]) if others else [""]
    legend = 1 < len(groups) <= 10
    colours = plt.get_cmap("tab10")
    ncol = 4
    nrow = max(1, math.ceil(len(names) / ncol))
    # constrained: the title lines above and the legend below take their room instead of covering the panels
    fig, axs = plt.subplots(nrow, ncol, figsize=(4 * ncol, 2.9 * nrow), squeeze=False, layout="constrained")
    distinct = sorted({float(x) for x in xs}) if numeric else []
    unit = parameter_unit(key)
    for ax, n in itertools.zip_longest(axs.flat, names):
        if n is None:
            ax.axis("off")
            continue
        for g, group in enumerate(groups):
            pts = sorted(
                (r[key] if numeric else labels.index(str(r[key])), r[n])
                for r in rows
                if r["valid"] and _numeric(r.get(n)) and (not others or combo(r) == group)
            )
            if pts:  # each line its own colour, dash and marker size: lines that coincide all show
                colour = colours(g % 10) if legend else "tab:blue"
                style = {"ls": ("-", "--", ":", "-.")[g % 4], "ms": max(3.0, 7.0 - 1.5 * (g % 4))}
                ax.plot(
                    [p[0] for p in pts],
                    [p[1] for p in pts],
                    marker="o",
                    ls=style["ls"] if numeric else "none",  # categories are not joined: no order between them
                    ms=style["ms"],
                    lw=1.2,
                    color=colour,
                    label=group if legend else None,
                )
        bad = [
            (r[key] if numeric else labels.index(str(r[key])), r[n])
            for r in rows
            if not r["valid"] and _numeric(r.get(n))
        ]
        if bad:
            ax.scatter([p[0] for p in bad], [p[1] for p in bad], s=28, marker="x", color="crimson", label="invalid")
        title, yunit = _label(n)
        ax.set_title(title, fontsize=9)
        ax.set_ylabel(yunit or "count", fontsize=8)
        ax.set_xlabel(f"{key} ({unit})" if unit else key, fontsize=8)
        if log:
            ax.set_xscale("log")
        if numeric and 0 < len(distinct) <= 8:  # the values swept, as given, instead of ticks between them
            ax.set_xticks(distinct, [f"{x:g}" for x in distinct])
            ax.minorticks_off()
        if numeric and xs and not log:  # every variant's value on the axis, those left out too: the hole shows
            lo, hi = float(min(xs)), float(max(xs))
            pad = 0.05 * (hi - lo) or 1.0
            ax.set_xlim(lo - pad, hi + pad)
        if labels:
            ax.set_xticks(range(len(labels)), labels, fontsize=7)
        ax.tick_params(labelsize=7)
        ax.grid(True, alpha=0.3)
    handles: dict[str, Any] = {}
    for ax in axs.flat:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(lab, h)
    if handles:
        fig.legend(
            list(handles.values()),
            list(handles),
            loc="outside lower center",
            fontsize=8,
            ncol=min(3, len(handles)),
            title="other parameters" if legend else None,
            title_fontsize=8,
        )
    lines = []
    if key in res.blind:
        lines.append(f"the metrics cannot see {key}: no metric changes across its values")
    if left_out:
        lines.append(
            f"{left_out} invalid variant(s) of {len(res.rows)} left out (see sweep.md; --include-invalid draws them)"
        )
    elif invalid:
        lines.append(f"{invalid} invalid variant(s) of {len(res.rows)}, drawn as red crosses")
    if len(groups) > 10:
        lines.append(f"{len(groups)} combinations of the other parameters: drawn in one colour (too many to name)")
    if lines:
        fig.suptitle("\n".join(lines), color="crimson", fontsize=10)
    if not names:
        fig.text(0.5, 0.5, "no valid variant to draw", ha="center", va="center", color="crimson", fontsize=14)
    return fig


def print_table(res: SweepResult) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"{len(res.rows)} variants in {res.wall_s:.1f} s")
    cols = [
        "variant",
        *res.keys,
        "valid",
        "rms_deg",
        "p99_deg",
        "max_deg",
        "lag_ms",
        "peak_velocity_mm_s",
        "step_rise_time_s",
        "step_settling_time_s",
        "step_overshoot_pct",
        "steps_unsettled",
        "watchdog_events",
        "limit_violations",
        "errors",
        "error",
    ]
    for c in cols:
        t.add_column(c, justify="right")
    for row in res.rows:
        t.add_row(*(_cell(row[c]) if c != "valid" else ("yes" if row[c] else "[bold red]NO") for c in cols))
    Console(width=200).print(t)
    for note in res.blind.values():
        Console(width=200).print(f"[bold yellow]{note}[/]", highlight=False)
    for row in res.rows:  # why each invalid variant is, in full (the table has no room for it)
        if not row["valid"]:
            Console(width=200).print(
                f"[bold red]variant {row['variant']} INVALID[/]: {row['reasons']}", highlight=False
            )
