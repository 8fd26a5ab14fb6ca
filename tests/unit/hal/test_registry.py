"""Backends by name: the entry point is the one registration, for the built-in backends and for one added
from outside the package (tests/unit/hal/lab_backend.py, declared by a distribution made here)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from wristctl.hal import MotorBackend, register_backend
from wristctl.hal.registry import backend_names, describe_backends

ROOT = Path(__file__).resolve().parents[3]
WRISTCTL = str(Path(sys.executable).with_name("wristctl"))


def lab_distribution(folder: Path, value: str = "tests.unit.hal.lab_backend:LabBackend") -> dict[str, str]:
    """A lab's installed distribution declaring its backend `lab` (its dist-info), and the environment that finds it."""
    info = folder / "lab_drive-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: lab-drive\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[wristctl.backends]\nlab = {value}\n")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(folder), str(ROOT), env.get("PYTHONPATH", "")])
    return env


def test_the_built_in_backends_are_their_entry_points_and_the_package_says_so():
    assert {"sim", "canopen"} <= set(backend_names())
    origins = {name: origin for name, origin, _ in describe_backends()}
    assert origins["sim"] == "entry point wristctl.hal.sim:SimBackend of wristctl 0.1.0", origins


def test_a_class_whose_name_no_entry_point_declares_is_refused_with_what_to_add():
    class Orphan(MotorBackend):  # never built: the decorator refuses it first
        pass

    with pytest.raises(
        ValueError, match=r"'orphan' .* is declared by no entry point of wristctl.backends: add orphan = "
    ):
        register_backend("orphan")(Orphan)


def test_a_backend_from_outside_the_package_is_listed_built_and_drives_its_axes(tmp_path):
    env = lab_distribution(tmp_path)
    out = subprocess.run([WRISTCTL, "backends"], capture_output=True, text=True, timeout=60, env=env)
    assert out.returncode == 0, out.stderr
    assert (
        "A lab's drive" in out.stdout
        and "entry point tests.unit.hal.lab_backend:LabBackend of lab-drive 0.1" in out.stdout
    )
    # the contract's own path: built by name with its emulated drives, enabled, homed, and following setpoints
    script = textwrap.dedent(
        """
        from wristctl.config import load_config
        from wristctl.hal import Lifecycle, MotorCommand, create_backend
        cfg = load_config()
        b = create_backend(cfg.hal, cfg.wrist.limits, "lab", emulate_drives=True)
        t, dt = 0.0, 0.001
        st = b.read(t, dt)
        assert b.enable().ok
        assert b.home().ok
        while not b.read(t, dt).homed:
            t += dt
            b.write(t, dt, MotorCommand(b.read(t, 0.0).position))
            assert t < 30.0, "never homed"
        for k in range(2000):
            t += dt
            st = b.read(t, dt)
            b.write(t, dt, MotorCommand((min(0.5, k * 0.0005), 0.0)))
        print(type(b).__name__, b.writes, round(st.position[0], 3), st.lifecycle is Lifecycle.ENABLED)
        b.close()
        """
    )
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, env=env)
    assert run.returncode == 0, run.stderr
    name, writes, x, enabled = run.stdout.split()
    assert name == "LabBackend" and int(writes) > 2000 and enabled == "True"
    assert abs(float(x) - 0.5) < 0.01, run.stdout


def test_an_entry_point_that_names_no_backend_class_is_said_by_name(tmp_path):
    env = lab_distribution(tmp_path, "tests.unit.hal.lab_backend:MotorState")
    out = subprocess.run([WRISTCTL, "backends"], capture_output=True, text=True, timeout=60, env=env)
    assert "lab" in out.stdout and "is not a MotorBackend class" in out.stdout, out.stdout
