"""Running a scenario against a controller over zenoh, recording everything, and writing the report.

`run_scenario(NAME|FILE)` connects to a controller (or starts `wristctl run` on the sim
backend when none answers, `controller.launcher`), enables and homes it, moves to the
scenario's first orientation, streams its servo_cp commands at their send times on absolute
deadlines, records every command and all feedback, and writes metrics (JSON), a Markdown
summary, PNG plots and an MCAP recording.
"""

from __future__ import annotations

import contextlib
import gc
import json
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from wristctl.controller import protocol as P
from wristctl.controller.client import WristClient
from wristctl.controller.launcher import Controller, connect
from wristctl.controller.options import DEFAULT_ENDPOINT
from wristctl.controller.recorder import Recorder, SessionWriter
from wristctl.scenarios import RunRecord, Scenario, ScenarioError, compute, load_scenario, summary_markdown
from wristctl.scenarios.loader import resolve
from wristctl.scenarios.plots import plot_run

if TYPE_CHECKING:
    from rich.progress import Progress, TaskID


def prepare(client: WristClient) -> None:
    """Bring the controller to ENABLED and homed, whatever state it is in."""
    st = client.latest(P.OPERATING_STATE)
    state = st.value if st else client.wait_for(P.OPERATING_STATE).value
    if state["state"] == "FAULT":
        client.reset()
        st = client.latest(P.OPERATING_STATE)
        assert st is not None  # one has arrived (above), and the newest is always kept
        state = st.value
    if state["state"] == "PAUSED":
        client.resume()
    elif state["state"] != "ENABLED":
        client.enable()
    st = client.latest(P.OPERATING_STATE)
    assert st is not None  # one has arrived (above), and the newest is always kept
    if not st.value["is_homed"]:
        client.home()


def stream(
    client: WristClient,
    scenario: Scenario,
    recorder: Recorder,
    progress: bool = True,
    stop: threading.Event | None = None,
) -> RunRecord:
    """Stream the scenario's commands at their send times; return what happened. `stop` set ends the stream
    where it is (ScenarioError: the controller's watchdog then brings the wrist to rest)."""
    theta0, phi0 = scenario.initial()
    client.move_cp(theta=theta0, phi=phi0, timeout=15.0)
    commands = scenario.commands()
    sent: list[tuple[float, float, float]] = []
    sent_at: list[float] = []  # when each command really went out (monotonic), to see the stream's own gaps
    start = time.monotonic()
    wall0 = time.time()
    bar = _progress(progress, scenario)
    # a full garbage collection over a big heap stalls the stream by tens of milliseconds, enough to
    # trip the controller's watchdog: the collector waits until the stream is over
    collecting = gc.isenabled()
    gc.disable()
    try:
        for k, (ts, tsample, theta, phi) in enumerate(commands):
            delay = start + ts - time.monotonic()
            if stop is not None and stop.wait(max(0.0, delay)):
                raise ScenarioError(f"{scenario.name}: stopped after {k} of {len(commands)} commands")
            if stop is None and delay > 0:
                time.sleep(delay)  # pacing on absolute deadlines, as a console's clock would
            stamp = wall0 + tsample
            seq = client.servo_cp(theta=theta, phi=phi, stamp=stamp)
            recorder.command(P.SERVO_CP, {"theta": theta, "phi": phi, "seq": seq, "stamp": stamp})
            sent.append((stamp, theta, phi))
            sent_at.append(time.monotonic() - start)
            if bar is not None and k % 20 == 0:
                bar[0].update(bar[1], completed=min(ts, scenario.duration))
    finally:
        if collecting:
            gc.enable()
        if bar is not None:
            bar[0].update(bar[1], completed=scenario.duration)
            bar[0].stop()
    end = sent[-1][0] if sent else time.time()
    # the feedback of the last commands: wait until a measured_js stamped 0.5 s after the end arrives
    client.wait_for(P.MEASURED_JS, lambda m: m["stamp"] >= end + 0.5, timeout=10.0)
    client.wait_for(P.STATS, lambda m: m["stamp"] >= end, timeout=6.0)  # stats come once a second
    with recorder.lock:
        feedback = list(recorder.feedback)
    rec = RunRecord(scenario=scenario, t0=wall0, commands=sent, feedback=feedback, limits=client.config())
    rec.sent_at = sent_at
    return rec


def _progress(enabled: bool, scenario: Scenario) -> tuple[Progress, TaskID] | None:
    if not enabled:
        return None
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    p = Progress(
        TextColumn(f"[bold]{scenario.name}"),
        BarColumn(),
        TextColumn("{task.completed:.1f}/{task.total:.1f} s"),
        TimeRemainingColumn(),
        transient=True,
    )
    p.start()
    return p, p.add_task(scenario.name, total=scenario.duration)


def write_report(rec: RunRecord, recorder: Recorder, out: Path, source: str | None = None) -> dict[str, Any]:
    """metrics.json, summary.md, tracking.png, joints.png, path.png and recording.mcap in `out`.

    `source`: the scenario's name or file as given (its TOML is attached to the recording).
    """
    out.mkdir(parents=True, exist_ok=True)
    metrics = compute(rec)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, default=_plain))
    (out / "summary.md").write_text(summary_markdown(metrics))
    plots = plot_run(rec, out)
    with recorder.lock:
        timeline = sorted(recorder.timeline, key=lambda m: m[0])
    mcap = _write_recording(rec, recorder.prefix, timeline, out / "recording.mcap", source)
    metrics["files"] = [str(p) for p in [out / "metrics.json", out / "summary.md", *plots, mcap]]
    return metrics


def _write_recording(
    rec: RunRecord, prefix: str, timeline: list[tuple[int, str, dict[str, Any]]], path: Path, source: str | None
) -> Path:
    """The run's MCAP: typed channels, the scene, the controller's configuration, versions, the scenario and its seed."""
    sc = rec.scenario
    scenario = {
        "name": sc.name,
        "description": sc.description,
        "seed": sc.operator.seed,
        "rate_hz": sc.operator.rate_hz,
        "duration_s": sc.duration,
        "source": source or sc.name,
    }
    files: list[Path] = []
    with contextlib.suppress(ScenarioError):  # a scenario made in code has no file
        files.append(resolve(source or sc.name))
    answer = rec.limits if isinstance(rec.limits, dict) and "geometry" in rec.limits else None
    with SessionWriter(
        path,
        prefix,
        "wristctl scenario run",
        answer=answer,
        scenario=scenario,
        attachments=[f for f in files if f.is_file()],
    ) as w:
        for t, name, msg in timeline:
            w.feed(name, msg, t)
    return path


def _plain(o: Any) -> Any:
    """numpy scalars and arrays as plain JSON values."""
    if hasattr(o, "tolist"):
        return o.tolist()
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def run_scenario(
    name: str,
    endpoint: str = DEFAULT_ENDPOINT,
    prefix: str | None = None,
    rate: float | None = None,
    report: Path | None = None,
    progress: bool = True,
    client: WristClient | None = None,
    start_if_missing: bool = True,
    secrets: str | None = None,
    plant: str = "motors",
    stop: threading.Event | None = None,
) -> dict[str, Any]:
    """Run one scenario end to end and write its report; return the metrics (`stop`: as `stream`'s)."""
    scenario = load_scenario(name)
    if rate is not None:
        if not 0 < rate <= 5000:
            raise ScenarioError(f"--rate {rate!r}: must be in (0, 5000] Hz")
        scenario = replace(scenario, operator=replace(scenario.operator, rate_hz=rate))
    recorder = Recorder(prefix or "wrist")
    ctl = Controller(None)
    own = client is None
    if client is None:
        client, ctl = connect(
            endpoint,
            prefix,
            recorder,
            start_if_missing=start_if_missing and secrets is None,
            secrets=secrets,
            plant=plant,
        )
    else:
        client.set_on_message(recorder)  # a shared client: record through it from now on
    try:
        prepare(client)
        rec = stream(client, scenario, recorder, progress, stop)
        rec.extra["controller_started_by_runner"] = ctl.process is not None
    finally:
        if own:
            client.close()
        ctl.stop()
    return write_report(rec, recorder, report or Path("reports") / scenario.name, source=name)


def print_metrics_table(rows: list[dict[str, Any]]) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(title="scenario metrics (tracking error outside declared saturation, settling and dropouts)")
    for col in (
        "scenario",
        "RMS err (deg)",
        "p99 err (deg)",
        "max err (deg)",
        "lag (ms)",
        "peak |v| (mm/s)",
        "peak |a| (mm/s^2)",
        "limit viol.",
        "saturated (s)",
        "watchdog",
        "errors",
    ):
        t.add_column(col, justify="right")
    for m in rows:
        tr, j = m["tracking"], m["joints"]
        t.add_row(
            m["scenario"],
            f"{tr['rms_deg']:.3f}",
            f"{tr['p99_deg']:.3f}",
            f"{tr['max_deg']:.3f}",
            f"{tr['lag_ms']:.0f}",
            f"{max(j['peak_velocity']):.2f}",
            f"{max(j['peak_acceleration']):.0f}",
            str(j["limit_violations"]),
            f"{m['time_saturated_s']:.2f}",
            str(m["watchdog_events"]),
            str(m["errors"]),
        )
    Console(width=150).print(t)
