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
EZ = np.array([0.0, 0.0, 1.0])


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
    # a distribution whose module registers no device of its name: left out, and said
    broken = tmp_path / "broken"
    info = broken / "lab_broken-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: lab-broken\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[wristctl.devices]\nlab-pedal = tests.sim.no_such_module\n")
    env2 = dict(env, PYTHONPATH=os.pathsep.join([str(broken), env["PYTHONPATH"]]))
    out = subprocess.run([WRISTCTL, "teleop", "--help"], capture_output=True, text=True, timeout=60, env=env2)
    assert out.returncode == 0 and "lab-tilt" in out.stdout and "lab-pedal" not in out.stdout
    assert "entry point wristctl.devices:lab-pedal = 'tests.sim.no_such_module' cannot be imported" in out.stderr
    assert "left out of wristctl teleop" in out.stderr, out.stderr
    # without the distribution there is no such device, and the choices are said
    bare = subprocess.run([WRISTCTL, "teleop", "lab-tilt"], capture_output=True, text=True, timeout=60)
    assert bare.returncode == 2 and "invalid choice: 'lab-tilt'" in bare.stderr, bare.stderr


def _matrix(rotvec_deg) -> np.ndarray:
    """Rodrigues: the rotation matrix of a rotation vector in degrees."""
    r = np.radians(np.asarray(rotvec_deg, dtype=float))
    a = float(np.linalg.norm(r))
    if a < 1e-15:
        return np.eye(3)
    k = r / a
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(a) * K + (1.0 - math.cos(a)) * (K @ K)


#: no camera (the master taken as aligned), and a camera rolled and tipped on the endoscope with the master
#: held turned against it: (registration_deg, mount_deg)
CAMERAS = {"aligned": None, "rotated camera": ((0.0, 0.0, -40.0), (15.0, 0.0, 90.0))}


@pytest.mark.slow
@pytest.mark.parametrize("camera", list(CAMERAS))
def test_a_device_from_outside_the_package_drives_the_wrist(inproc, client_of, tmp_path, cfgdir, camera):
    """The tip turns the way the hand turned; with a rotated camera, the way it turned in the camera's image."""
    _, endpoint = inproc
    env = _distribution(tmp_path / "dist")
    client = client_of(endpoint)
    tilt, axis = 20.0, 30.0
    config: list[str] = []
    registration, mount = CAMERAS[camera] or ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    if CAMERAS[camera] is not None:
        p = cfgdir / "controller.toml"
        text = p.read_text()
        for key, value in (("registration_deg", registration), ("mount_deg", mount)):
            old = next(line for line in text.splitlines() if line.startswith(f"{key} = "))
            text = text.replace(old, f"{key} = [{', '.join(map(str, value))}]")
        p.write_text(text)
        config = ["--config", str(cfgdir)]
    status: list[dict] = []
    with master_session(load_config().controller.zenoh, [endpoint]) as bus:
        bus.subscribe("lab/teleop_status", lambda key, payload: status.append(json.loads(payload)))
        out = subprocess.run(
            [WRISTCTL, "teleop", "lab-tilt", "--connect", endpoint, "--tilt-deg", str(tilt), "--axis-deg", str(axis)]
            + ["--scale", "1", "--enable", "--duration", "40", *config],
            capture_output=True,
            text=True,
            timeout=90,
            env=env,
        )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "lab: FOLLOWING" in out.stderr, out.stderr
    assert "the lab device stopped the stream" in out.stderr, "the device did not see the wrist arrive:\n" + out.stderr
    # the oracle (rotation matrices, here): the hand's axis, seen in the camera's frame, turns from a0 to a1;
    # the straight tip, seen there too, turns by the smallest rotation that takes a0 to a1 (scale 1)
    u = np.array([math.cos(math.radians(axis)), math.sin(math.radians(axis)), 0.0])
    R_cm, R_bc = _matrix(registration), _matrix(mount)
    a0, a1 = R_cm @ EZ, R_cm @ _matrix(u * tilt) @ EZ
    n = np.cross(a0, a1)
    S_c = _matrix(np.degrees(n / np.linalg.norm(n) * math.atan2(np.linalg.norm(n), np.dot(a0, a1))))
    expected = R_bc @ S_c @ R_bc.T @ EZ
    measured = np.asarray(client.wait_for(P.MEASURED_CP, timeout=5.0).value["direction"], dtype=float)
    err = math.degrees(math.acos(min(1.0, float(np.dot(measured / np.linalg.norm(measured), expected)))))
    assert err < 0.2, f"the tip points {err:.3f} deg from where the hand turned it ({measured} vs {expected})"
    following = [m for m in status if m["state"] == "FOLLOWING" and m["source"] == "lab"]
    assert following, status
    assert following[-1]["camera"] == {"registration_deg": list(registration), "mount_deg": list(mount)}
