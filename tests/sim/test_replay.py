"""`wristctl replay` republishes a recording on zenoh, in order and at the recorded pace."""

from __future__ import annotations

import json
import subprocess
import threading
import time

from tests.sim.conftest import WRISTCTL, free_port
from wristctl.config import load_config
from wristctl.controller.transport import Bus, session_config
from wristctl.scenarios.recording import write_mcap


def test_replay_republishes_a_recording(tmp_path):
    t0 = 1_800_000_000.0
    msgs = [
        (t0 + 0.01 * i, "/wrist/measured_js", {"stamp": t0 + 0.01 * i, "seq": i, "position": [0.01 * i, 0.0]})
        for i in range(50)
    ]
    msgs += [(t0 + 0.2, "/wrist/servo_cp", {"theta": 0.2, "phi": 0.0, "seq": 99})]
    path = write_mcap(tmp_path / "r.mcap", msgs)
    port = free_port()
    got: list[tuple[float, str, dict]] = []
    done = threading.Event()

    def on(key: str, payload: bytes) -> None:
        got.append((time.monotonic(), key, json.loads(payload)))
        if len(got) == 51:
            done.set()

    with Bus(session_config(load_config().controller.zenoh, listen=[f"tcp/127.0.0.1:{port}"])) as bus:
        bus.subscribe("wrist/**", on)
        out = subprocess.run(
            [WRISTCTL, "replay", str(path), "--speed", "2", "--connect", f"tcp/127.0.0.1:{port}"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert out.returncode == 0, out.stderr
        assert done.wait(5.0), f"received {len(got)} of 51"
    js = [m for _, k, m in got if k == "wrist/measured_js"]
    assert [m["seq"] for m in js] == list(range(50))
    assert [m for _, k, m in got if k == "wrist/servo_cp"][0]["seq"] == 99
    times = [t for t, k, _ in got if k == "wrist/measured_js"]
    # 0.49 s of recording at 2x: about 0.245 s of replay
    assert 0.2 < times[-1] - times[0] < 0.6
    assert "republished 51 messages" in out.stdout
