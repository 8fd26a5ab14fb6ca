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

#: The keys an `error` may name (../shared/PROTOCOL.md): a command's, or the state's, the setpoint's or the
#: watchdog's (servo_cp) for what the controller itself says.
ERROR_KEYS = frozenset(P.COMMAND_KEYS + (P.SIM_INJECT, P.OPERATING_STATE, P.SETPOINT_JS))


def wire_contract(name: str, msg: dict, prefix: str) -> None:
    """The fields and types ../shared/PROTOCOL.md gives `operating_state` and `error`: booleans are JSON
    booleans (not null), a fault's cause is said in FAULT and only there, an error names a key under the prefix."""
    if name == P.OPERATING_STATE:
        assert set(msg) == {"stamp", "state", "is_homed", "is_busy", "fault"}, msg
        assert msg["state"] in P.STATES and type(msg["is_homed"]) is bool and type(msg["is_busy"]) is bool, msg
        if msg["state"] == "FAULT":
            assert isinstance(msg["fault"], str) and msg["fault"], msg
        else:
            assert msg["fault"] is None, msg
    elif name == P.ERROR:
        assert set(msg) == {"stamp", "key", "message"}, msg
        assert isinstance(msg["message"], str) and msg["message"], msg
        key = msg["key"]
        assert key.startswith(prefix + "/") and key[len(prefix) + 1 :] in ERROR_KEYS, msg


@functools.cache
def _model(name: str):
    return load_model(load_config().wrist, name)


class Harness:
    def __init__(self, cfg=None, dt: float = 0.001) -> None:
        self.cfg = cfg or load_config()
        self.backend = create_backend(self.cfg.hal, self.cfg.wrist.limits)
        self.model = _model(self.cfg.controller.model)
        self.out: list[tuple[float, str, dict]] = []
        self.violations: list[str] = []  # messages that broke the wire contract (wire_contract)
        self.now = 0.0
        self.dt = dt
        self.core = ControllerCore(
            self.cfg, self.backend, self.model, self._publish, wall=lambda: self.now, clock=lambda: self.now
        )
        self.pending: list[Incoming] = []
        self.samples: list[tuple[float, object]] = []  # (t, Setpoint) of every tick

    def _publish(self, name: str, msg: dict) -> None:
        json.dumps(msg, allow_nan=False)  # what the wire would refuse, the harness refuses too
        try:
            wire_contract(name, msg, self.core.prefix if hasattr(self, "core") else self.cfg.controller.zenoh.prefix)
        except AssertionError as e:  # kept, and raised after the tick: the core's own guard would swallow it
            self.violations.append(str(e))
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
            assert not self.violations, f"published against the wire contract: {self.violations}"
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
