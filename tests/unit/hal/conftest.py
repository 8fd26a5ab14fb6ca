"""Helpers for the drive tests: build a sim backend, run it for a while at a fixed period."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import pytest

from wristctl.config import load_config
from wristctl.hal import MotorCommand, MotorState, create_backend


class Runner:
    """Drives a backend at a fixed period, like the controller would, and keeps the states."""

    def __init__(self, backend, dt: float = 0.001) -> None:
        self.b = backend
        self.dt = dt
        self.t = 0.0
        self.states: list[MotorState] = []
        self.statuses = []

    def run(
        self,
        seconds: float,
        command: Callable[[float], MotorCommand | None] | MotorCommand | None = None,
        until: Callable[[MotorState], bool] | None = None,
    ) -> MotorState:
        n = int(round(seconds / self.dt))
        st = self.b.read(self.t, 0.0)
        for _ in range(n):
            self.t += self.dt
            st = self.b.read(self.t, self.dt)
            self.states.append(st)
            cmd = command(self.t) if callable(command) else command
            if cmd is not None:
                self.statuses.append(self.b.write(self.t, self.dt, cmd))
            if until is not None and until(st):
                break
        return st

    def hold(self, st: MotorState) -> MotorCommand:
        return MotorCommand(st.position)


def make_sim(**overrides):
    cfg = load_config()
    sim = dataclasses.replace(cfg.hal.sim, **overrides)
    return create_backend(dataclasses.replace(cfg.hal, sim=sim), cfg.wrist.limits)


@pytest.fixture()
def sim():
    return make_sim(initial_position=(0.0, 0.0))


@pytest.fixture()
def homed(sim):
    """An enabled, homed sim and its runner."""
    r = Runner(sim)
    assert sim.enable().ok
    assert sim.home().ok
    st = r.run(2.0, MotorCommand((0.0, 0.0)), until=lambda s: s.homed)
    assert st.homed
    return r
