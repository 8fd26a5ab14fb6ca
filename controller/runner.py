"""Running scenarios against a controller over zenoh, recording everything, and writing the report.

`wristctl scenario run NAME|FILE` connects to a controller (or starts `wristctl run` on the
sim backend when none answers), enables and homes it, moves to the scenario's first
orientation, streams its servo_cp commands at their send times on absolute deadlines,
records every command and all feedback, and writes metrics (JSON), a Markdown summary,
PNG plots and an MCAP recording. `wristctl replay FILE` republishes a recording.
"""

from __future__ import annotations

import argparse
import gc
import json
import logging
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from wristctl.controller import protocol as P
from wristctl.controller.client import ClientError, WristClient
from wristctl.scenarios import RunRecord, Scenario, ScenarioError, builtin_names, compute, load_scenario, summary_markdown
from wristctl.scenarios.plots import plot_commanded, plot_run
from wristctl.scenarios.recording import read_mcap, write_mcap

log = logging.getLogger(__name__)

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


class Recorder:
    """Keeps every feedback message (for the report) and every message with its time (for MCAP)."""

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix
        self.lock = threading.Lock()
        self.feedback: list[tuple[str, dict]] = []
        self.timeline: list[tuple[float, str, dict]] = []

    def __call__(self, name: str, msg: dict, received: float) -> None:
        with self.lock:
            self.feedback.append((name, msg))
            self.timeline.append((msg.get("stamp", time.time()), f"/{self.prefix}/{name}", msg))

    def command(self, name: str, msg: dict) -> None:
        with self.lock:
            self.timeline.append((msg.get("stamp", time.time()), f"/{self.prefix}/{name}", msg))


@dataclass
class Controller:
    """A controller this runner started (None when one was already running)."""

    process: subprocess.Popen | None

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()


def start_controller(endpoint: str, prefix: str | None = None, plant: str = "motors") -> Controller:
    """Start `wristctl run` on the sim backend listening on `endpoint`, logging to wristctl-controller.log."""
    cmd = [str(Path(sys.executable).with_name("wristctl")), "run", "--listen", endpoint, "--plant", plant]
    if prefix:
        cmd += ["--prefix", prefix]
    logf = open(Path("wristctl-controller.log"), "ab")
    return Controller(subprocess.Popen(cmd, stdout=logf, stderr=logf))


def connect(endpoint: str, prefix: str | None, on_message, start_if_missing: bool = True,
            probe_s: float = 2.0, secrets: str | None = None, plant: str = "motors") -> tuple[WristClient, Controller]:
    """A client connected to a controller on `endpoint`; start one there if none answers."""
    client = WristClient(connect=[endpoint], prefix=prefix, on_message=on_message, secrets=secrets)
    try:
        client.wait_connected(probe_s)
        return client, Controller(None)
    except ClientError:
        if not start_if_missing:
            client.close()
            raise
    log.info("no controller answered on %s: starting one on the sim backend", endpoint)
    ctl = start_controller(endpoint, prefix, plant)
    try:
        client.wait_connected(30.0)
    except ClientError:
        ctl.stop()
        client.close()
        raise
    return client, ctl


def prepare(client: WristClient) -> None:
    """Bring the controller to ENABLED and homed, whatever state it is in."""
    st = client.latest(P.OPERATING_STATE)
    state = st.value if st else client.wait_for(P.OPERATING_STATE).value
    if state["state"] == "FAULT":
        client.reset()
        state = client.latest(P.OPERATING_STATE).value
    if state["state"] == "PAUSED":
        client.resume()
    elif state["state"] != "ENABLED":
        client.enable()
    if not client.latest(P.OPERATING_STATE).value["is_homed"]:
        client.home()


def stream(client: WristClient, scenario: Scenario, recorder: Recorder, progress: bool = True) -> RunRecord:
    """Stream the scenario's commands at their send times; return what happened."""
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
            if delay > 0:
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


def _progress(enabled: bool, scenario: Scenario):
    if not enabled:
        return None
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    p = Progress(TextColumn(f"[bold]{scenario.name}"), BarColumn(), TextColumn("{task.completed:.1f}/{task.total:.1f} s"),
                 TimeRemainingColumn(), transient=True)
    p.start()
    return p, p.add_task(scenario.name, total=scenario.duration)


def write_report(rec: RunRecord, recorder: Recorder, out: Path) -> dict[str, Any]:
    """metrics.json, summary.md, tracking.png, joints.png, path.png and recording.mcap in `out`."""
    out.mkdir(parents=True, exist_ok=True)
    metrics = compute(rec)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, default=_plain))
    (out / "summary.md").write_text(summary_markdown(metrics))
    plots = plot_run(rec, out)
    with recorder.lock:
        timeline = list(recorder.timeline)
    mcap = write_mcap(out / "recording.mcap", timeline)
    metrics["files"] = [str(p) for p in [out / "metrics.json", out / "summary.md", *plots, mcap]]
    return metrics


def _plain(o: Any) -> Any:
    """numpy scalars and arrays as plain JSON values."""
    if hasattr(o, "tolist"):
        return o.tolist()
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def run_scenario(name: str, endpoint: str = DEFAULT_ENDPOINT, prefix: str | None = None, rate: float | None = None,
                 report: Path | None = None, progress: bool = True, client: WristClient | None = None,
                 start_if_missing: bool = True, secrets: str | None = None, plant: str = "motors") -> dict[str, Any]:
    """Run one scenario end to end and write its report; return the metrics."""
    scenario = load_scenario(name)
    if rate is not None:
        if not 0 < rate <= 5000:
            raise ScenarioError(f"--rate {rate!r}: must be in (0, 5000] Hz")
        scenario = replace(scenario, operator=replace(scenario.operator, rate_hz=rate))
    recorder = Recorder(prefix or "wrist")
    ctl = Controller(None)
    own = client is None
    if own:
        client, ctl = connect(endpoint, prefix, recorder, start_if_missing=start_if_missing and secrets is None,
                              secrets=secrets, plant=plant)
    else:
        client.set_on_message(recorder)  # a shared client: record through it from now on
    try:
        prepare(client)
        rec = stream(client, scenario, recorder, progress)
        rec.extra["controller_started_by_runner"] = ctl.process is not None
    finally:
        if own:
            client.close()
        ctl.stop()
    return write_report(rec, recorder, report or Path("reports") / scenario.name)


def print_metrics_table(rows: list[dict[str, Any]]) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(title="scenario metrics (tracking error outside declared saturation, settling and dropouts)")
    for col in ("scenario", "RMS err (deg)", "p99 err (deg)", "max err (deg)", "lag (ms)", "peak |v| (mm/s)",
                "peak |a| (mm/s^2)", "limit viol.", "saturated (s)", "watchdog", "errors"):
        t.add_column(col, justify="right")
    for m in rows:
        tr, j = m["tracking"], m["joints"]
        t.add_row(m["scenario"], f"{tr['rms_deg']:.3f}", f"{tr['p99_deg']:.3f}", f"{tr['max_deg']:.3f}", f"{tr['lag_ms']:.0f}",
                  f"{max(j['peak_velocity']):.2f}", f"{max(j['peak_acceleration']):.0f}", str(j["limit_violations"]),
                  f"{m['time_saturated_s']:.2f}", str(m["watchdog_events"]), str(m["errors"]))
    Console(width=150).print(t)


# ------------------------------------------------------------------ command line
def add_parsers(sub: Any) -> None:
    sc = sub.add_parser("scenario", help="scripted surgical motion: list, show, run")
    ss = sc.add_subparsers(dest="scenario_command", required=True)
    ss.add_parser("list", help="the built-in scenarios").set_defaults(func=cmd_list)
    show = ss.add_parser("show", help="draw a scenario's commanded path without running it")
    show.add_argument("name")
    show.add_argument("--plot", metavar="FILE.png", required=True)
    show.set_defaults(func=cmd_show)
    run = ss.add_parser("run", help="run a scenario against a controller and write a report")
    run.add_argument("name", help="a built-in name or a TOML file")
    run.add_argument("--rate", type=float, metavar="HZ", help="stream rate (default: the scenario's)")
    run.add_argument("--report", metavar="DIR", help="report folder (default reports/NAME)")
    run.add_argument("--connect", metavar="EP", default=DEFAULT_ENDPOINT, help="controller endpoint")
    run.add_argument("--prefix", metavar="NAME", help="device prefix (default wrist)")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    run.add_argument("--no-start", action="store_true", help="never start a controller when none answers")
    run.add_argument("--secrets", metavar="DIR", help="connect in the secured profile as the operator")
    run.add_argument("--plant", choices=("motors", "twin"), default="motors",
                     help="for a controller this runner starts: twin puts the Cosserat twin behind the motors")
    run.set_defaults(func=cmd_run)
    rp = sub.add_parser("replay", help="republish a recording (MCAP) on zenoh")
    rp.add_argument("file")
    rp.add_argument("--speed", type=float, default=1.0, help="playback speed factor")
    rp.add_argument("--connect", metavar="EP", default=DEFAULT_ENDPOINT)
    rp.add_argument("--topics", choices=("all", "commands", "feedback"), default="all",
                    help="what to republish (commands drive a running controller)")
    rp.set_defaults(func=cmd_replay)


def cmd_list(args: argparse.Namespace) -> int:
    for name in builtin_names():
        print(f"{name:20s} {load_scenario(name).description}")
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    s = load_scenario(args.name)
    print(f"{s.name}: {s.duration:.1f} s, {len(s.commands())} commands at {s.operator.rate_hz:g} Hz")
    print(f"wrote {plot_commanded(s, Path(args.plot))}")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    m = run_scenario(args.name, args.connect, args.prefix, args.rate,
                     Path(args.report) if args.report else None, progress=not args.no_progress,
                     start_if_missing=not args.no_start, secrets=args.secrets, plant=args.plant)
    print_metrics_table([m])
    print("report: " + ", ".join(m["files"]))
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from wristctl.controller.transport import Bus, session_config
    from wristctl.config import load_config

    if not args.speed > 0:
        raise ScenarioError(f"--speed {args.speed!r}: must be positive")
    messages = list(read_mcap(args.file))
    if not messages:
        print(f"{args.file}: no messages", file=sys.stderr)
        return 1
    keep = {"all": P.COMMAND_KEYS + P.FEEDBACK_KEYS, "commands": P.COMMAND_KEYS, "feedback": P.FEEDBACK_KEYS}[args.topics]
    conf = session_config(load_config().controller.zenoh, listen=[], connect=[args.connect])
    with Bus(conf) as bus:
        t0, start = messages[0][0], time.monotonic()
        n = 0
        for t, topic, msg in messages:
            name = topic.rsplit("/", 1)[-1]
            if name not in keep:
                continue
            delay = start + (t - t0) / args.speed - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            bus.put(topic.lstrip("/"), P.encode(msg), reliable=name not in (P.SERVO_CP, P.SERVO_JP))
            n += 1
    print(f"republished {n} messages from {args.file} at {args.speed:g}x")
    return 0


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"
