"""`wristctl teleop register-camera` over real zenoh: a master held as the camera looks, Enter, and the
registration printed is the one that maps the master's frame onto the camera's (checked by rotation matrices)."""

from __future__ import annotations

import json
import math
import queue
import subprocess
import threading

import numpy as np
import pytest

from tests.sim.conftest import WRISTCTL
from wristctl.config import load_config
from wristctl.controller.launcher import free_port
from wristctl.teleop.runner import master_session


def _matrix(rotvec_deg) -> np.ndarray:
    r = np.radians(np.asarray(rotvec_deg, dtype=float))
    a = float(np.linalg.norm(r))
    k = r / a
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(a) * K + (1.0 - math.cos(a)) * (K @ K)


def _lines(p: subprocess.Popen) -> tuple[queue.Queue, threading.Thread]:
    """The process's stdout, a line at a time, read on a thread (the prompt comes before the process ends)."""
    q: queue.Queue = queue.Queue()
    reader = threading.Thread(target=lambda: [q.put(line) for line in p.stdout], daemon=True)
    reader.start()
    return q, reader


def _register(ep: str, publish: list[float] | None, enter: bool = True) -> tuple[int, str, str]:
    """Run register-camera against a master on `ep` that publishes `publish` (or nothing); press Enter."""
    stop = threading.Event()
    with master_session(load_config().controller.zenoh, [], [ep]) as bus:
        pub = bus.publisher("hand/measured_cp", reliable=False)
        if publish is not None:
            body = json.dumps({"orientation": publish}).encode()
            threading.Thread(
                target=lambda: [pub.put(body) for _ in iter(lambda: stop.wait(0.02), True)], daemon=True
            ).start()
        p = subprocess.Popen(
            [WRISTCTL, "teleop", "register-camera", "--from", "hand", "--connect", ep],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            lines, reader = _lines(p)
            prompt = lines.get(timeout=30)
            assert "as the camera looks" in prompt and "Press Enter" in prompt, prompt
            p.stdin.write("\n" if enter else "")
            p.stdin.close()
            code, err = p.wait(timeout=30), p.stderr.read()
            reader.join(timeout=10)  # to the end of its output
            out = []
            while not lines.empty():
                out.append(lines.get())
            return code, "".join(out), err
        finally:
            stop.set()
            if p.poll() is None:
                p.kill()
                p.wait()


@pytest.mark.slow
def test_a_master_held_as_the_camera_looks_gives_the_registration_that_aligns_it():
    reg = np.array([30.0, -50.0, 70.0])
    held = _matrix(reg).T  # the camera's frame in the master's: the inverse of master -> camera
    w = math.sqrt(1.0 + np.trace(held)) / 2.0
    q = [
        w,
        (held[2, 1] - held[1, 2]) / (4 * w),
        (held[0, 2] - held[2, 0]) / (4 * w),
        (held[1, 0] - held[0, 1]) / (4 * w),
    ]
    code, out, err = _register(f"tcp/127.0.0.1:{free_port()}", q)
    assert code == 0, out + err
    line = next(s for s in out.splitlines() if s.startswith("registration_deg = "))
    captured = json.loads(line.split("=", 1)[1])
    assert "[teleop.camera]" in out
    assert np.allclose(_matrix(captured), _matrix(reg), atol=1e-3), (captured, reg)


@pytest.mark.slow
def test_no_master_or_no_key_captures_nothing_and_says_why():
    code, out, err = _register(f"tcp/127.0.0.1:{free_port()}", None)
    assert code == 1 and "no hand/measured_cp within 2 s of Enter" in err, err
    assert "registration_deg" not in out
    code, out, err = _register(f"tcp/127.0.0.1:{free_port()}", None, enter=False)
    assert code == 1 and "no key pressed (input closed): nothing captured" in err, err
