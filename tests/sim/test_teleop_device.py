"""A master device added from outside the package drives the wrist over real zenoh.

tests/sim/lab_device.py is a lab's device: one module and its registration. A distribution in a
temporary folder declares it as an entry point of ``wristctl.devices``; ``wristctl teleop lab-tilt``
then exists, runs as a user starts it, and the wrist turns the way the hand did.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from tests.sim.conftest import WRISTCTL
from wristctl.config import load_config
from wristctl.controller import protocol as P
from wristctl.teleop.runner import master_session

ROOT = Path(__file__).resolve().parents[2]


def _distribution(folder: Path) -> dict[str, str]:
    """A lab's installed distribution declaring the device (its dist-info only), and the environment that finds it."""
    info = folder / "lab_device-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: lab-device\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[wristctl.devices]\nlab-tilt = tests.sim.lab_device\n")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(folder), str(ROOT), env.get("PYTHONPATH", "")])
    return env


def test_the_device_is_a_subcommand_once_its_distribution_is_installed(tmp_path):
    env = _distribution(tmp_path)
    out = subprocess.run([WRISTCTL, "teleop", "--help"], capture_output=True, text=True, timeout=60, env=env)
    assert out.returncode == 0, out.stderr
    assert "lab-tilt" in out.stdout and "a lab's own device" in out.stdout
    out = subprocess.run([WRISTCTL, "teleop", "lab-tilt", "--help"], capture_output=True, text=True, env=env)
    assert "--tilt-deg" in out.stdout and "--scale" in out.stdout and "--status-prefix" in out.stdout
    # without the distribution there is no such device, and the choices are said
    bare = subprocess.run([WRISTCTL, "teleop", "lab-tilt"], capture_output=True, text=True, timeout=60)
    assert bare.returncode == 2 and "invalid choice: 'lab-tilt'" in bare.stderr, bare.stderr


@pytest.mark.slow
def test_a_device_from_outside_the_package_drives_the_wrist(inproc, client_of, tmp_path):
    _, endpoint = inproc
    env = _distribution(tmp_path)
    client = client_of(endpoint)
    tilt, axis = 20.0, 30.0
    status: list[dict] = []
    with master_session(load_config().controller.zenoh, [endpoint]) as bus:
        bus.subscribe("lab/teleop_status", lambda key, payload: status.append(json.loads(payload)))
        out = subprocess.run(
            [WRISTCTL, "teleop", "lab-tilt", "--connect", endpoint, "--tilt-deg", str(tilt), "--axis-deg", str(axis)]
            + ["--scale", "1", "--enable", "--duration", "40"],
            capture_output=True,
            text=True,
            timeout=90,
            env=env,
        )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "lab: FOLLOWING" in out.stderr, out.stderr
    assert "the lab device stopped the stream" in out.stderr, "the device did not see the wrist arrive:\n" + out.stderr
    # the oracle: the straight tip turned by the hand's rotation (Rodrigues, here), at scale 1
    a, u = math.radians(tilt), np.array([math.cos(math.radians(axis)), math.sin(math.radians(axis)), 0.0])
    ez = np.array([0.0, 0.0, 1.0])
    expected = ez * math.cos(a) + np.cross(u, ez) * math.sin(a) + u * np.dot(u, ez) * (1 - math.cos(a))
    measured = np.asarray(client.wait_for(P.MEASURED_CP, timeout=5.0).value["direction"], dtype=float)
    err = math.degrees(math.acos(min(1.0, float(np.dot(measured / np.linalg.norm(measured), expected)))))
    assert err < 0.2, f"the tip points {err:.3f} deg from where the hand turned it ({measured} vs {expected})"
    assert any(m["state"] == "FOLLOWING" and m["source"] == "lab" for m in status), status
