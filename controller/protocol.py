"""The wire contract of PROTOCOL.md: key expressions, and the codec between JSON payloads and typed messages.

Parsing is strict: unknown fields, wrong types, non-finite numbers and unusable directions
raise `ProtocolError` with a message that names the field and says what was done. Nothing
here touches zenoh; `controller.transport` carries the bytes.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

from wristctl.config.errors import WristctlError

PROTOCOL_VERSION = "1.0"

STATE_COMMAND = "state_command"
SERVO_CP = "servo_cp"
SERVO_JP = "servo_jp"
MOVE_CP = "move_cp"
MOVE_JP = "move_jp"
COMMAND_KEYS = (STATE_COMMAND, SERVO_CP, SERVO_JP, MOVE_CP, MOVE_JP)

OPERATING_STATE = "operating_state"
MEASURED_JS = "measured_js"
SETPOINT_JS = "setpoint_js"
MEASURED_CP = "measured_cp"
SETPOINT_CP = "setpoint_cp"
ERROR = "error"
STATS = "stats"
CONFIG = "config"
FEEDBACK_KEYS = (OPERATING_STATE, MEASURED_JS, SETPOINT_JS, MEASURED_CP, SETPOINT_CP, ERROR, STATS)

#: Added to PROTOCOL.md: fault injection into a simulated backend, declared only by
#: `wristctl run --fault-injection` (tests); {"fault": one of INJECTABLE, "axis": 0|1, "on": bool, "counts": float}.
SIM_INJECT = "sim/inject"
INJECTABLE = ("stall", "encoder_dropout", "encoder_noise", "comm_loss", "limit_trip")

STATE_COMMANDS = ("enable", "disable", "home", "pause", "resume", "reset")
STATES = ("DISABLED", "ENABLED", "PAUSED", "FAULT")


class ProtocolError(WristctlError, ValueError):
    """A command payload was rejected; the message names the field and what was done."""


def key(prefix: str, name: str) -> str:
    """The key expression of `name` under the device prefix."""
    return f"{prefix}/{name}"


@dataclass(frozen=True)
class StateCommand:
    command: str


@dataclass(frozen=True)
class CartesianGoal:
    """A desired tip direction, as (theta, phi) in rad; `note` reports what parsing changed (e.g. roll ignored)."""

    theta: float
    phi: float
    seq: int | None = None
    stamp: float | None = None
    note: str | None = None


@dataclass(frozen=True)
class JointGoal:
    """Desired motor displacements (mm), not yet clamped."""

    position: tuple[float, float]
    seq: int | None = None
    stamp: float | None = None


@dataclass(frozen=True)
class InjectFault:
    """A fault to inject into a simulated backend (tests only)."""

    fault: str
    axis: int
    on: bool
    counts: float


Command = StateCommand | CartesianGoal | JointGoal | InjectFault


def parse(name: str, payload: bytes, max_bytes: int = 65536) -> Command:
    """Decode the payload of command key `name` (without prefix) into a typed command.

    Raises
    ------
    ProtocolError
        The payload is not a JSON object of the key's schema; nothing is applied.
    """
    if len(payload) > max_bytes:
        raise ProtocolError(f"payload of {len(payload)} bytes exceeds {max_bytes}: rejected unread")
    try:
        text = payload.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ProtocolError(f"payload is not UTF-8 ({e.reason} at byte {e.start}): rejected") from None
    try:
        obj = json.loads(text, parse_constant=_reject_constant)
    except RecursionError:
        raise ProtocolError("payload nests too deeply: rejected") from None
    except json.JSONDecodeError as e:
        raise ProtocolError(f"malformed JSON ({e.msg} at line {e.lineno} column {e.colno}): rejected") from None
    if not isinstance(obj, dict):
        raise ProtocolError(f"payload must be a JSON object, got {type(obj).__name__}: rejected")
    if name == STATE_COMMAND:
        return _state_command(obj)
    if name in (SERVO_CP, MOVE_CP):
        return _cartesian(obj)
    if name in (SERVO_JP, MOVE_JP):
        return _joint(obj)
    if name == SIM_INJECT:
        return _inject(obj)
    raise ProtocolError(f"unknown command key {name!r}: rejected")


def _reject_constant(name: str) -> Any:
    raise ProtocolError(f"{name} is not a finite number: rejected")


def _unknown(obj: dict[str, Any], allowed: tuple[str, ...]) -> None:
    extra = sorted(set(obj) - set(allowed))
    if extra:
        raise ProtocolError(f"unknown field {extra[0]!r}" + (f" (and {', '.join(map(repr, extra[1:]))})" if extra[1:] else "")
                            + f"; allowed: {', '.join(allowed)}: rejected")


def _number(obj: dict[str, Any], field: str) -> float:
    v = obj[field]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ProtocolError(f"field {field!r} must be a number, got {v!r}: rejected")
    x = float(v)
    if not math.isfinite(x):
        raise ProtocolError(f"field {field!r} = {v!r} is not finite: rejected")
    return x


def _vector(obj: dict[str, Any], field: str, n: int) -> tuple[float, ...]:
    v = obj[field]
    if not isinstance(v, list) or len(v) != n:
        raise ProtocolError(f"field {field!r} must be a list of {n} numbers, got {_short(v)}: rejected")
    out = []
    for i, x in enumerate(v):
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise ProtocolError(f"field {field}[{i}] must be a number, got {_short(x)}: rejected")
        f = float(x)
        if not math.isfinite(f):
            raise ProtocolError(f"field {field}[{i}] = {x!r} is not finite: rejected")
        out.append(f)
    return tuple(out)


def _short(v: Any) -> str:
    r = repr(v)
    return r if len(r) <= 60 else r[:57] + "..."


def _meta(obj: dict[str, Any]) -> tuple[int | None, float | None]:
    seq = obj.get("seq")
    if seq is not None and (isinstance(seq, bool) or not isinstance(seq, int)):
        raise ProtocolError(f"field 'seq' must be an integer, got {_short(seq)}: rejected")
    stamp = _number(obj, "stamp") if "stamp" in obj else None
    return seq, stamp


def _state_command(obj: dict[str, Any]) -> StateCommand:
    _unknown(obj, ("command",))
    if "command" not in obj:
        raise ProtocolError("field 'command' is missing: rejected")
    c = obj["command"]
    if c not in STATE_COMMANDS:
        raise ProtocolError(f"field 'command' = {_short(c)} is not one of {', '.join(STATE_COMMANDS)}: rejected")
    return StateCommand(c)


def _cartesian(obj: dict[str, Any]) -> CartesianGoal:
    _unknown(obj, ("direction", "theta", "phi", "orientation", "seq", "stamp"))
    seq, stamp = _meta(obj)
    forms = [f for f in ("direction", "orientation") if f in obj] + (["theta/phi"] if "theta" in obj or "phi" in obj else [])
    if len(forms) != 1:
        raise ProtocolError(
            "exactly one of 'direction', 'theta' with 'phi', or 'orientation' is needed, got "
            + (", ".join(forms) if forms else "none") + ": rejected"
        )
    note = None
    if "direction" in obj:
        x, y, z = _vector(obj, "direction", 3)
        norm = math.sqrt(x * x + y * y + z * z)
        if not norm > 0.0 or not math.isfinite(norm):
            raise ProtocolError(f"field 'direction' = {[x, y, z]!r} has no usable norm: rejected")
        theta, phi = math.atan2(math.hypot(x, y), z), math.atan2(y, x)
    elif "orientation" in obj:
        w, qx, qy, qz = _vector(obj, "orientation", 4)
        n2 = w * w + qx * qx + qy * qy + qz * qz
        if not n2 > 0.0 or not math.isfinite(n2):
            raise ProtocolError(f"field 'orientation' = {[w, qx, qy, qz]!r} is not a usable quaternion: rejected")
        # The tip's z axis R e_z of the normalised quaternion; roll about it cannot be controlled.
        x = 2.0 * (qx * qz + w * qy) / n2
        y = 2.0 * (qy * qz - w * qx) / n2
        z = 1.0 - 2.0 * (qx * qx + qy * qy) / n2
        theta, phi = math.atan2(math.hypot(x, y), z), math.atan2(y, x)
        note = "field 'orientation': roll about the tip axis cannot be controlled by this wrist and is ignored"
    else:
        for f in ("theta", "phi"):
            if f not in obj:
                raise ProtocolError(f"field {f!r} is missing (theta and phi go together): rejected")
        theta, phi = _number(obj, "theta"), _number(obj, "phi")
        if not 0.0 <= theta <= math.pi:
            raise ProtocolError(f"field 'theta' = {theta!r} rad is outside [0, pi]: rejected")
    return CartesianGoal(theta=theta, phi=phi, seq=seq, stamp=stamp, note=note)


def _joint(obj: dict[str, Any]) -> JointGoal:
    _unknown(obj, ("position", "seq", "stamp"))
    seq, stamp = _meta(obj)
    if "position" not in obj:
        raise ProtocolError("field 'position' is missing: rejected")
    p = _vector(obj, "position", 2)
    return JointGoal(position=(p[0], p[1]), seq=seq, stamp=stamp)


def _inject(obj: dict[str, Any]) -> InjectFault:
    _unknown(obj, ("fault", "axis", "on", "counts"))
    fault = obj.get("fault")
    if fault not in INJECTABLE:
        raise ProtocolError(f"field 'fault' = {_short(fault)} is not one of {', '.join(INJECTABLE)}: rejected")
    axis = obj.get("axis", 0)
    if axis not in (0, 1) or isinstance(axis, bool):
        raise ProtocolError(f"field 'axis' = {_short(axis)} must be 0 or 1: rejected")
    on = obj.get("on", True)
    if not isinstance(on, bool):
        raise ProtocolError(f"field 'on' = {_short(on)} must be true or false: rejected")
    counts = _number(obj, "counts") if "counts" in obj else 0.0
    return InjectFault(fault, axis, on, counts)


def encode(message: dict[str, Any]) -> bytes:
    """JSON bytes of a feedback message (NaN and inf are refused: they must never reach the wire)."""
    return json.dumps(message, allow_nan=False, separators=(",", ":")).encode()


def decode(payload: bytes) -> dict[str, Any]:
    """Parse a feedback payload (for clients)."""
    return json.loads(payload)
