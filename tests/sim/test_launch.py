"""`wristctl launch RIG.toml` over real processes: prefixed lines, a process that ends said at once and
handled by the file's policy, one SIGINT stopping everything in the safe order; the shipped rigs and
bad rig files."""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest

from tests.sim.conftest import WRISTCTL
from wristctl.config import ConfigError
from wristctl.controller.cli import build_parser
from wristctl.controller.launcher import free_port
from wristctl.controller.rig import load_rig

RIGS = Path(__file__).resolve().parents[2] / "docs" / "rigs"


class Lines:
    def __init__(self, p: subprocess.Popen[str]) -> None:
        self.q: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=lambda: [self.q.put(x.rstrip("\n")) for x in p.stdout], daemon=True).start()

    def until(self, predicate, timeout: float = 90.0) -> str:
        """The first line, already seen or to come within `timeout`, that satisfies `predicate`."""
        for line in self.seen:
            if predicate(line):
                return line
        deadline = time.monotonic() + timeout
        while True:
            try:
                line = self.q.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                raise AssertionError(f"no such line within {timeout} s; seen: {self.seen[-30:]}") from None
            self.seen.append(line)
            if predicate(line):
                return line

    def rest(self, timeout: float = 30.0) -> list[str]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                self.seen.append(self.q.get(timeout=0.5))
            except queue.Empty:
                break
        return self.seen


def launch(rig: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [WRISTCTL, "launch", str(rig)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=dict(os.environ),
    )


@pytest.mark.parametrize("path", sorted(RIGS.glob("*.toml")), ids=lambda p: p.name)
def test_the_shipped_rigs_load_and_their_commands_parse(path):
    rig = load_rig(path)
    assert sum(p.role == "controller" for p in rig.processes) == 1
    for p in rig.processes:
        build_parser().parse_args(list(p.command))  # an option that is no more would exit here


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "no [[process]]"),
        ('[[process]]\nname = "a"\ncommand = ["run"]\ncolour = 1\n', "unknown key process[0].colour"),
        ('[[process]]\nname = "a"\nrole = "boss"\ncommand = ["run"]\n', "process[0].role = 'boss' is not one of"),
        ('[[process]]\nname = "a"\ncommand = ["run"]\n[[process]]\nname = "a"\ncommand = ["x"]\n', "given twice"),
        ('[[process]]\nname = "a"\ncommand = "run"\n', "process[0].command must be a list"),
        ('[[process]]\nname = "a"\ncommand = ["launch", "x.toml"]\n', "a rig does not launch a rig"),
        ('[rig]\non_exit = "panic"\n[[process]]\nname = "a"\ncommand = ["run"]\n', "rig.on_exit = 'panic'"),
        ('[rig]\nmax_restarts = -1\n[[process]]\nname = "a"\ncommand = ["run"]\n', "rig.max_restarts must be"),
        ("[[process]\n", "not valid TOML"),
    ],
)
def test_a_bad_rig_file_is_refused_naming_the_key(tmp_path, text, message):
    f = tmp_path / "rig.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]").replace("(", r"\(")):
        load_rig(f)


def test_launch_prefixes_each_line_and_stops_in_the_safe_order(tmp_path):
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    rec = tmp_path / "rig.mcap"
    rig = tmp_path / "rig.toml"
    rig.write_text(
        f"""
[rig]
name = "test"
[[process]]
name = "echo"
role = "operator"
command = ["topic", "echo", "operating_state", "--field", "state", "--connect", "{ep}"]
[[process]]
name = "controller"
role = "controller"
command = ["run", "--listen", "{ep}"]
[[process]]
name = "recorder"
role = "recorder"
command = ["record", "--connect", "{ep}", "--out", "{rec}"]
"""
    )
    p = launch(rig)
    try:
        lines = Lines(p)
        lines.until(lambda s: s.startswith("[echo      ] ") and "DISABLED" in s)
        lines.until(lambda s: s.startswith("[recorder  ] ") and "receiving" in s)
        p.send_signal(signal.SIGINT)
        assert p.wait(timeout=120) == 0
        seen = lines.rest()
    finally:
        if p.poll() is None:
            p.kill()
    stops = [s.split("stopping ", 1)[1] for s in seen if s.startswith("[launch    ] stopping ")]
    assert stops == ["echo (operator)", "controller (controller)", "recorder (recorder)"], seen
    assert any(s.startswith("[controller] ") for s in seen)
    assert "[launch    ] recorder stopped (code 0)" in seen
    assert rec.is_file() and rec.stat().st_size > 0


@pytest.mark.parametrize("policy", ["stop", "restart"])
def test_a_process_that_ends_is_said_and_handled_by_the_policy(tmp_path, policy):
    ep = f"tcp/127.0.0.1:{free_port()}"
    rig = tmp_path / "rig.toml"
    rig.write_text(
        f"""
[rig]
max_restarts = 2
[[process]]
name = "waiter"
role = "operator"
command = ["topic", "echo", "nothing", "--connect", "{ep}"]
[[process]]
name = "bad"
on_exit = "{policy}"
command = ["topic", "pub", "measured_cp", "{{}}"]
"""
    )
    p = launch(rig)
    try:
        assert p.wait(timeout=180) == 1
        seen = Lines(p).rest()
    finally:
        if p.poll() is None:
            p.kill()
    said = [s for s in seen if s.startswith("[launch")]
    assert "[launch] bad exited with code 1" in said, seen
    assert any("[bad   ] wristctl: topic pub: wrist/measured_cp is a feedback key" in s for s in seen), seen
    if policy == "restart":
        assert "[launch] restarting bad (2 of at most 2)" in said
        assert said.count("[launch] bad exited with code 1") == 3
        assert "[launch] stopping everything: bad was restarted 2 time(s), the most rig's file allows" in said
    else:
        assert not any("restarting" in s for s in said)
        assert "[launch] stopping everything: bad's policy is to stop the rig" in said
    # the operator is stopped, and said so; its code is whatever SIGINT found it doing (on a loaded machine
    # it may still be starting, before its own handler is in place, when the other process has already ended)
    stop = said.index("[launch] stopping waiter (operator)")
    assert any(s.startswith("[launch] waiter stopped (code ") for s in said[stop + 1 :]), said
