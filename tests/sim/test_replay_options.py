"""`wristctl replay info`, `--remap`, `--start`/`--end`, `--loop` and the refusal on a live controller's keys, over
real zenoh sessions on loopback with a recording that `wristctl record` made of a running controller (issue 31)."""

from __future__ import annotations

import json
import signal
import subprocess
import threading
from collections import Counter
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from tests.sim.conftest import WRISTCTL, free_port, run_process
from wristctl.config import load_config
from wristctl.controller import protocol as P
from wristctl.controller.replay import (
    Remap,
    ReplayError,
    ReplayRefused,
    destinations,
    parse_remaps,
    split_topic,
    window,
)
from wristctl.controller.transport import Bus, session_config


def _replay(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([WRISTCTL, "replay", *args], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    """A recording of a running controller (the sim backend, enabled and homed) made by `wristctl record`."""
    from wristctl.controller.client import WristClient

    tmp = tmp_path_factory.mktemp("session")
    out = tmp / "session.mcap"
    with run_process(tmp) as (_p, endpoint):
        wrist = WristClient(connect=[endpoint])
        try:
            wrist.wait_connected(15.0)
            wrist.enable()
            wrist.home()
        finally:
            wrist.close()
        r = subprocess.run(
            [WRISTCTL, "record", "--out", str(out), "--duration", "1.5", "--connect", endpoint],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert r.returncode == 0, r.stderr
    return out


def _log_times(path: Path) -> list[tuple[int, str, bytes]]:
    """(log time ns, topic, payload) of every message, read with the mcap library, not with the replay's code."""
    with open(path, "rb") as f:
        return [(m.log_time, c.topic, m.data) for _s, c, m in make_reader(f).iter_messages(log_time_order=True)]


class Listener:
    """A zenoh session that the replay connects to; counts what arrives on `keyexpr`, and sets `done` at `want`."""

    def __init__(self, keyexpr: str = "**", want: int | None = None) -> None:
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.got: list[tuple[str, bytes]] = []
        self.want = want
        self.done = threading.Event()
        self.lock = threading.Lock()
        self.bus = Bus(session_config(load_config().controller.zenoh, listen=[self.endpoint]))
        self.bus.subscribe(keyexpr, self._on)

    def _on(self, key: str, payload: bytes) -> None:
        with self.lock:
            self.got.append((key, payload))
            if self.want is not None and len(self.got) >= self.want:
                self.done.set()

    def keys(self) -> Counter[str]:
        with self.lock:
            return Counter(k for k, _ in self.got)

    def close(self) -> None:
        self.bus.close()


@pytest.fixture()
def listener():
    made: list[Listener] = []

    def make(keyexpr: str = "**", want: int | None = None) -> Listener:
        made.append(Listener(keyexpr, want))
        return made[-1]

    yield make
    for x in made:
        x.close()


def test_info_says_what_a_recording_holds(session):
    r = _replay("info", str(session), "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    msgs = _log_times(session)
    counts = Counter(t for _, t, _ in msgs)
    assert {c["topic"]: c["messages"] for c in info["channels"]} == dict(counts)
    assert info["messages"] == len(msgs) and info["whole"] is True
    assert info["duration_s"] == pytest.approx((msgs[-1][0] - msgs[0][0]) / 1e9)
    js = [t for t, topic, _ in msgs if topic == "/wrist/measured_js"]
    (row,) = [c for c in info["channels"] if c["topic"] == "/wrist/measured_js"]
    assert row["kind"] == "feedback" and row["schema"] == "wristctl.measured_js"
    assert row["rate_hz"] == pytest.approx((len(js) - 1) / ((js[-1] - js[0]) / 1e9))
    assert row["largest_gap_s"] == pytest.approx(max(b - a for a, b in zip(js, js[1:], strict=False)) / 1e9)
    assert row["first_s"] == pytest.approx((js[0] - msgs[0][0]) / 1e9)
    kinds = {c["topic"].rsplit("/", 1)[1]: c["kind"] for c in info["channels"]}
    assert kinds["scene"] == "derived" and kinds["operating_state"] == "feedback"
    assert info["metadata"]["wristctl"]["recorded_by"] == "wristctl record"
    assert "joint_limits" in info["metadata"]["configuration"]
    assert {"config/wrist.toml", "config/controller.toml"} <= {a["name"] for a in info["attachments"]}
    assert info["replay"].startswith("republishes ") and "onto wrist/*" in info["replay"]
    text = _replay("info", str(session))
    assert text.returncode == 0, text.stderr
    assert "/wrist/measured_js" in text.stdout and "metadata wristctl:" in text.stdout
    assert f"{row['messages']}" in text.stdout and "a whole recording" in text.stdout


def test_info_of_a_recording_cut_short_says_so(session, tmp_path):
    data = session.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    r = _replay("info", str(cut), "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["whole"] is False and info["cut_short"]
    assert 0 < info["messages"] < len(_log_times(session))
    assert "CUT SHORT" in _replay("info", str(cut)).stdout


def test_info_refuses_play_options_and_names_them(session):
    r = _replay("info", str(session), "--loop", "--start", "1")
    assert r.returncode == 2 and "--start, --loop" in r.stderr and "Traceback" not in r.stderr, r.stderr
    r = _replay(str(session), str(session))
    assert r.returncode == 2 and "replay takes one FILE" in r.stderr, r.stderr


def _moved(key: str, remaps: list[tuple[str, str]]) -> str:
    """Where `key` goes under `remaps`, worked out here from the documented rule: one prefix's key, a prefix, a key
    of any prefix; the first that matches."""
    for source, target in remaps:
        if key == source:
            return target
        if key.startswith(source + "/"):
            return target + key[len(source) :]
        if key.rsplit("/", 1)[1] == source:
            return key.rsplit("/", 1)[0] + "/" + target
    return key


@pytest.mark.parametrize(
    ("args", "remaps", "says"),
    [
        ([], [("wrist/measured_js", "lab/old_js"), ("wrist", "bench")], "onto bench/*, lab/* at 5x (measured_js as"),
        (["--prefix", "elsewhere"], [("measured_js", "recorded_js")], "onto elsewhere/* at 5x (measured_js as"),
    ],
)
def test_remap_publishes_a_prefix_and_a_key_elsewhere(session, listener, args, remaps, says):
    msgs = _log_times(session)
    feedback = Counter(t for _, t, _ in msgs if t.rsplit("/", 1)[1] in P.FEEDBACK_KEYS)
    prefix = args[1] if args else "wrist"
    want = Counter()
    for topic, n in feedback.items():
        want[_moved(prefix + topic[len("/wrist") :], remaps)] += n
    lis = listener(want=sum(feedback.values()))
    remap_args = [x for source, target in remaps for x in ("--remap", f"{source}={target}")]
    r = _replay(str(session), "--connect", lis.endpoint, "--speed", "5", *args, *remap_args)
    assert r.returncode == 0, r.stderr
    assert lis.done.wait(10), f"received {len(lis.got)} of {sum(feedback.values())}"
    assert lis.keys() == want
    assert says in r.stdout, r.stdout


def test_start_and_end_replay_the_window_and_nothing_else(session, listener):
    msgs = _log_times(session)
    t0 = msgs[0][0]
    start, end = 0.4, 0.9
    inside = [d for t, topic, d in msgs if topic == "/wrist/measured_js" and start * 1e9 <= t - t0 <= end * 1e9]
    assert 10 < len(inside) < sum(1 for _, t, _ in msgs if t == "/wrist/measured_js")
    lis = listener("wrist/measured_js", want=len(inside))
    r = _replay(
        str(session), "--connect", lis.endpoint, "--start", str(start), "--end", str(end), "--topics", "feedback"
    )
    assert r.returncode == 0, r.stderr
    assert lis.done.wait(10), f"received {len(lis.got)} of {len(inside)}"
    assert [json.loads(p)["stamp"] for _, p in lis.got] == [json.loads(d)["stamp"] for d in inside]
    assert "(0.400 to 0.900 s)" in r.stdout, r.stdout


def test_loop_plays_the_recording_again_until_a_signal(session, listener):
    msgs = _log_times(session)
    window_js = [
        json.loads(d)["stamp"] for t, topic, d in msgs if topic == "/wrist/measured_js" and t - msgs[0][0] <= 1e9
    ]
    lis = listener("wrist/measured_js", want=2 * len(window_js) + 1)  # two passes and the start of a third
    p = subprocess.Popen(
        [WRISTCTL, "replay", str(session), "--connect", lis.endpoint, "--loop", "--speed", "20", "--end", "1.0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert lis.done.wait(30), f"received {len(lis.got)}"
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=10)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err
    seqs = [json.loads(x)["stamp"] for _, x in lis.got]
    n = len(window_js)
    assert seqs[:n] == window_js and seqs[n : 2 * n] == window_js and seqs[2 * n] == window_js[0]
    assert "passes" in out and "stopped by a signal" in out, out


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--remap", "wrist"], "--remap 'wrist': expected FROM=TO"),
        (["--remap", "wrist=*"], "its TO '*' is not one key expression"),
        (["--remap", "wrist=a//b"], "its TO 'a//b' is not one key expression"),
        (["--start", "0.8", "--end", "0.3"], "--start 0.8 is not before --end 0.3"),
        (["--start", "100"], "--start 100 s is beyond the recording"),
        (["--end", "100"], "--end 100 s is beyond the recording"),
        (["--start", "-1"], "--start -1.0: seconds from the recording's start"),
        (["--remap", "measured_cp=servo_cp"], "a servo_cp command, from measured_cp messages"),
    ],
)
def test_bad_options_are_refused_naming_the_value(session, listener, args, says):
    lis = listener()
    r = _replay(str(session), "--connect", lis.endpoint, *args)
    assert r.returncode == 2, (args, r.stdout, r.stderr)
    assert says in r.stderr and "Traceback" not in r.stderr, (args, r.stderr)
    assert "nothing" in r.stderr or "--start" in args[0], r.stderr


@pytest.fixture()
def routed(tmp_path):
    """A zenoh router (a session of this process in router mode) and a controller (`wristctl run`, the sim
    backend) connected to it; yields (the router's endpoint, the controller's). A router forwards what a peer
    publishes to its clients (not to other peers, which zenoh expects to reach each other directly)."""
    port = free_port()
    router = f"tcp/127.0.0.1:{port}"
    with (
        Bus(session_config(load_config().controller.zenoh, mode="router", listen=[router])),
        run_process(tmp_path, "--connect", router) as (_p, endpoint),
    ):
        yield router, endpoint


def test_feedback_onto_a_running_controllers_keys_needs_force(session, routed, client_of):
    """A controller runs on wrist. The recording's feedback, onto wrist or remapped onto it from elsewhere, is
    refused; remapped away from it, it goes out; with --force it goes onto wrist, where a monitor sees it."""
    router, endpoint = routed
    wrist = client_of(endpoint)
    assert wrist.latest(P.OPERATING_STATE).value["state"] == "DISABLED"
    r = _replay(str(session), "--connect", endpoint)
    assert r.returncode == 2 and "a controller is live on wrist" in r.stderr, r.stderr
    r = _replay(str(session), "--connect", endpoint, "--prefix", "other", "--remap", "other=wrist")
    assert r.returncode == 2 and "a controller is live on wrist" in r.stderr, r.stderr
    got = threading.Event()

    def on(_k: str, payload: bytes) -> None:
        if json.loads(payload).get("state") == "ENABLED":  # the live controller is DISABLED: this is the recording
            got.set()

    with Bus(session_config(load_config().controller.zenoh, mode="client", listen=[], connect=[router])) as bus:
        bus.subscribe("bench/operating_state", on)
        bus.subscribe("wrist/operating_state", on)
        r = _replay(str(session), "--connect", router, "--remap", "wrist=bench", "--speed", "4")
        assert r.returncode == 0 and "onto bench/*" in r.stdout, r.stderr
        assert got.wait(10), "the recording's operating_state never arrived on bench"
        got.clear()
        r = _replay(str(session), "--connect", router, "--force", "--speed", "4")  # operating_state is at 1 Hz
        assert r.returncode == 0, r.stderr
        assert got.wait(10), "the recording's ENABLED operating_state never arrived on wrist"


@settings(max_examples=300, deadline=None)
@given(
    prefix=st.sampled_from(["wrist", "a/b", "bench"]),
    remaps=st.lists(
        st.tuples(
            st.sampled_from(["wrist", "a", "a/b", "measured_js", "servo_cp", "wrist/stats", "x"]),
            st.sampled_from(["bench", "servo_cp", "move_cp", "c/d", "measured_cp", "wrist/servo_cp", "e"]),
        ),
        max_size=3,
        unique_by=lambda r: r[0],
    ),
    keys=st.sets(st.sampled_from([*P.FEEDBACK_KEYS, *P.COMMAND_KEYS]), min_size=1),
)
def test_a_remap_never_makes_a_command_of_something_else(prefix, remaps, keys):
    """Whatever the remaps, every key goes to one key without wildcard or empty chunk, and a key that lands on a
    command key is that same command (or the remaps are refused)."""
    rs = [Remap(a, b) for a, b in remaps]
    try:
        dest = destinations(prefix, keys, rs)
    except ReplayRefused:
        return
    assert set(dest) == keys
    for name, d in dest.items():
        assert not any(c in d for c in "*$?#") and all(d.split("/"))
        try:
            _p, k = split_topic("/" + d)
        except ReplayRefused:
            continue
        assert k not in P.COMMAND_KEYS or k == name, (name, d)


def test_parse_remaps_and_window_refuse_what_they_cannot_follow():
    assert parse_remaps(["wrist=bench", "measured_js = old"]) == [Remap("wrist", "bench"), Remap("measured_js", "old")]
    with pytest.raises(ReplayError, match="remapped twice"):
        parse_remaps(["wrist=a", "wrist=b"])
    span = (10_000_000_000, 12_000_000_000)
    assert window(span, 0.5, 1.5, "f").start_ns == 10_500_000_000
    assert window(span, None, None, "f").end_ns == span[1]
    for bad in ((float("nan"), None), (None, float("inf")), (2.0, None)):
        with pytest.raises(ReplayError):
            window(span, *bad, "f")


def test_info_of_a_file_replay_refuses_says_why_without_publishing(tmp_path):
    """A wildcard topic: info describes the file, and says the replay's refusal instead of what it would do."""
    from wristctl.controller.replay import describe
    from wristctl.scenarios.recording import write_mcap

    path = write_mcap(tmp_path / "wild.mcap", [(1.8e9, "/*/state_command", {"command": "enable"})])
    info = describe(str(path))
    assert [c["kind"] for c in info["channels"]] == ["other"] and info["messages"] == 1
    assert info["replay"].startswith("refused: topic '/*/state_command'"), info["replay"]
    with pytest.raises(ReplayError, match="not-there.mcap: cannot be read"):
        describe(str(tmp_path / "not-there.mcap"))
