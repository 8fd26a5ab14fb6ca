"""A stepped-clock harness around ControllerCore: real sim backend, real model, no zenoh, no real time."""

from __future__ import annotations

import functools
import json

import pytest

from wristctl.config import load_config
from wristctl.controller import protocol as P
from wristctl.controller.core import ControllerCore, Incoming
from wristctl.hal import create_backend
from wristctl.kinematics import load_model


@functools.cache
def _model(name: str):
    return load_model(load_config().wrist, name)


class Harness:
    def __init__(self, cfg=None, dt: float = 0.001) -> None:
        self.cfg = cfg or load_config()
        self.backend = create_backend(self.cfg.hal, self.cfg.wrist.limits)
        self.model = _model(self.cfg.controller.model)
        self.out: list[tuple[float, str, dict]] = []
        self.now = 0.0
        self.dt = dt
        self.core = ControllerCore(
            self.cfg, self.backend, self.model, self._publish, wall=lambda: self.now, clock=lambda: self.now
        )
        self.pending: list[Incoming] = []
        self.samples: list[tuple[float, object]] = []  # (t, Setpoint) of every tick

    def _publish(self, name: str, msg: dict) -> None:
        json.dumps(msg, allow_nan=False)  # what the wire would refuse, the harness refuses too
        self.out.append((self.now, name, msg))

    def send(self, name: str, payload: dict | bytes) -> None:
        raw = payload if isinstance(payload, bytes) else json.dumps(payload).encode()
        try:
            cmd = P.parse(name, raw)
        except P.ProtocolError as e:
            cmd = e
        self.pending.append(Incoming(name, cmd, self.now))

    def step(self, n: int = 1, dt: float | None = None) -> None:
        for _ in range(n):
            d = self.dt if dt is None else dt
            self.now += d
            cmds, self.pending = self.pending, []
            for c in cmds:
                object.__setattr__(c, "received", self.now)
            self.core.tick(self.now, d, cmds)
            self.samples.append((self.now, self.core.setpoint))

    def run(self, seconds: float) -> None:
        self.step(int(round(seconds / self.dt)))

    def errors(self, since: int = 0) -> list[str]:
        return [m["message"] for _, n, m in self.out[since:] if n == P.ERROR]

    def states(self) -> list[dict]:
        return [m for _, n, m in self.out if n == P.OPERATING_STATE]

    def latest(self, name: str) -> dict:
        return next(m for _, n, m in reversed(self.out) if n == name)

    def ready(self) -> Harness:
        self.send(P.STATE_COMMAND, {"command": "enable"})
        self.step()
        self.send(P.STATE_COMMAND, {"command": "home"})
        for _ in range(5000):
            self.step()
            if self.core.homed and not self.core.busy:
                return self
        raise AssertionError("homing did not finish")


@pytest.fixture()
def h() -> Harness:
    return Harness()


@pytest.fixture()
def ready() -> Harness:
    return Harness().ready()
