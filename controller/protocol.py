"""The wire contract of PROTOCOL.md: key expressions, and the codec between JSON payloads and typed messages.

Parsing is strict and total: whatever `parse` is given, it returns a typed command or raises
`ProtocolError` (never any other exception), with a message that names the field and says what
was done. Unknown or repeated fields, wrong types (a bool is not a number, a float is not an
integer), non-finite numbers, numbers beyond a float, integers beyond their field's range,
deep nesting and unusable directions are all rejected before anything is applied. Nothing here
touches zenoh; `controller.transport` carries the bytes.

Bounds (each documented where it is checked):

- a payload has at most `max_bytes` bytes (the service passes ``controller.toml``'s
  ``max_payload_bytes``) and at most `MAX_CONTAINERS` arrays and objects;
- an integer literal longer than `MAX_INT_DIGITS` digits is never converted to an int (Python
  refuses ints of more than 4300 digits, and a float() of a huge int overflows); it is kept as
  text and rejected, or read as the float its digits spell where a number is expected;
- ``seq``: an integer with ``|seq| < 2**63``; ``stamp``: ``|stamp| <= STAMP_MAX`` s;
- ``phi``: ``|phi| <= PHI_MAX`` rad; ``theta`` in [0, pi];
- ``sim/inject``: ``axis`` a JSON integer 0 or 1, ``on`` a bool, ``counts`` in [0, COUNTS_MAX].
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from typing import Any

from wristctl.config.errors import WristctlError
from wristctl.config.wrist import WristConfig
from wristctl.kinematics.pose import direction_to_angles

PROTOCOL_VERSION = "1.0"

STATE_COMMAND = "state_command"
SERVO_CP = "servo_cp"
SERVO_JP = "servo_jp"
MOVE_CP = "move_cp"
MOVE_JP = "move_jp"
#: Added to PROTOCOL.md: a tip tracker's samples (docs/protocol.md "Tip feedback"): {"stamp", and the
#: direction as servo_cp gives it}; the controller closes its loop on them (controller.tip_feedback).
TRACKER_MEASURED_CP = "tracker/measured_cp"
COMMAND_KEYS = (STATE_COMMAND, SERVO_CP, SERVO_JP, MOVE_CP, MOVE_JP, TRACKER_MEASURED_CP)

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
_PARSED_KEYS = COMMAND_KEYS + (SIM_INJECT,)  # the keys `parse` reads
INJECTABLE = ("stall", "encoder_dropout", "encoder_noise", "comm_loss", "limit_trip")

STATE_COMMANDS = ("enable", "disable", "home", "pause", "resume", "reset")
STATES = ("DISABLED", "ENABLED", "PAUSED", "FAULT")

#: `parse`'s default size bound (bytes); the service passes controller.toml's max_payload_bytes (smaller).
MAX_PAYLOAD_BYTES = 65536
#: Most arrays and objects in one payload (a valid command has at most 2), which also bounds the nesting:
#: the JSON decoder never recurses deeply and no error message has to print a deep structure.
MAX_CONTAINERS = 32
#: Integer literals with more digits are kept as text (never int()), see the module docstring.
MAX_INT_DIGITS = 19
#: ``seq`` is a signed 64-bit integer: |seq| < SEQ_LIMIT, so any client language can echo it.
SEQ_LIMIT = 2**63
#: Bound of |phi| (rad). The model reduces phi by 2 pi in floating point; up to 1e6 rad (about 159,000
#: turns: 88 hours of a 0.5 Hz cone) that reduction errs by less than 1e-9 rad (measured: 1e-11 mm on q),
#: beyond it the error grows with |phi| (2e-5 mm at 1e12 rad, 0.08 mm and 3 degrees of the tip at 1e15).
PHI_MAX = 1e6
#: Bound of |stamp| (s, about 31,700 years from the epoch), so that every figure derived from a stamp
#: (latencies in us, the stream's velocity estimate) stays finite.
STAMP_MAX = 1e12
#: Bound of an injected encoder noise (counts of standard deviation; 1e6 counts are 120 mm of noise).
COUNTS_MAX = 1e6


class ProtocolError(WristctlError, ValueError):
    """A command payload was rejected; the message names the field and what was done."""


def key(prefix: str, name: str) -> str:
    """The key expression of `name` under the device prefix."""
    return f"{prefix}/{name}"


@dataclass(frozen=True)
class Oversized:
    """What a transport hands over instead of a payload larger than allowed: only its size, never the bytes.

    `parse` (and so `controller.inbox.Inbox`) turns it into the same rejection as an over-long payload.
    """

    size: int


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
class TrackerSample:
    """A tracker's measurement of the tip direction (rad), taken at `stamp` (wall clock, s)."""

    theta: float
    phi: float
    stamp: float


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


Command = StateCommand | CartesianGoal | JointGoal | InjectFault | TrackerSample


class BigInt:
    """An integer literal of more than MAX_INT_DIGITS digits, kept as its text (never converted to int)."""

    __slots__ = ("text",)

    def __init__(self, text: str) -> None:
        self.text = text

    @property
    def digits(self) -> int:
        return len(self.text.lstrip("-"))

    def __repr__(self) -> str:
        return f"<integer of {self.digits} digits>"


def _parse_int(text: str) -> int | BigInt:
    """The decoder's integer hook: a bounded conversion (a 5000-digit literal must not reach int())."""
    if len(text.lstrip("-")) > MAX_INT_DIGITS:
        return BigInt(text)
    return int(text)


def _reject_constant(name: str) -> Any:
    raise ProtocolError(f"{name} is not a finite number: rejected")


def _object(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """The decoder's object hook: a field given twice is ambiguous (which one counts?), so it is rejected."""
    obj = dict(pairs)
    if len(obj) != len(pairs):
        seen: set[str] = set()
        for k, _ in pairs:
            if k in seen:
                raise ProtocolError(f"field {_short(k)} appears more than once: rejected")
            seen.add(k)
    return obj


_DECODER = json.JSONDecoder(parse_constant=_reject_constant, parse_int=_parse_int, object_pairs_hook=_object)

# A JSON string literal (each character matched by one alternative only: linear, no backtracking blow-up).
_STRING = re.compile(r'"(?:[^"\\]|\\.)*"', re.S)


def parse(name: object, payload: object, max_bytes: int = MAX_PAYLOAD_BYTES) -> Command:
    """Decode the payload of command key `name` (without prefix) into a typed command.

    Total: whatever `name` and `payload` are, the result is a command or a ProtocolError.
    `payload` is the raw bytes (bytearray and memoryview too), or an `Oversized` marker from a
    transport that did not copy a payload beyond `max_bytes`.

    Raises
    ------
    ProtocolError
        The payload is not a JSON object of the key's schema; nothing is applied.
    """
    try:
        return _parse(name, payload, max_bytes)
    except ProtocolError:
        raise
    except Exception as e:  # the last line: no other exception may leave the parser
        try:
            detail = f"{type(e).__name__}: {_short(str(e))}"
        except Exception:
            detail = type(e).__name__
        raise ProtocolError(f"payload could not be parsed ({detail}): rejected") from e


def load_json(payload: bytes | bytearray | memoryview) -> Any:
    """Untrusted JSON, decoded as the commands are (UTF-8, at most MAX_CONTAINERS arrays and objects,
    no duplicate field, integer literals of at most 19 digits); ProtocolError naming what was wrong."""
    try:
        text = bytes(payload).decode("utf-8")
    except UnicodeDecodeError as e:
        raise ProtocolError(f"payload is not UTF-8 ({e.reason} at byte {e.start}): rejected") from None
    containers = text.count("[") + text.count("{")
    if containers > MAX_CONTAINERS:  # then count again without the strings: brackets inside them are no containers
        bare = _STRING.sub('""', text)
        containers = bare.count("[") + bare.count("{")
    if containers > MAX_CONTAINERS:
        raise ProtocolError(
            f"payload nests too deeply or holds too many arrays and objects ({containers}, "
            f"at most {MAX_CONTAINERS}): rejected"
        )
    try:
        return _DECODER.decode(text)
    except RecursionError:
        raise ProtocolError("payload nests too deeply: rejected") from None
    except json.JSONDecodeError as e:
        raise ProtocolError(f"malformed JSON ({e.msg} at line {e.lineno} column {e.colno}): rejected") from None


def _parse(name: Any, payload: Any, max_bytes: int) -> Command:
    if isinstance(payload, Oversized):
        raise ProtocolError(f"payload of {payload.size} bytes exceeds {max_bytes}: rejected unread")
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise ProtocolError(f"payload must be bytes, got {type(payload).__name__}: rejected")
    if len(payload) > max_bytes:
        raise ProtocolError(f"payload of {len(payload)} bytes exceeds {max_bytes}: rejected unread")
    if name not in _PARSED_KEYS:
        raise ProtocolError(f"unknown command key {_short(name)}: rejected")
    obj = load_json(payload)
    if not isinstance(obj, dict):
        raise ProtocolError(f"payload must be a JSON object, got {_json_type(obj)}: rejected")
    if name == STATE_COMMAND:
        return _state_command(obj)
    if name in (SERVO_CP, MOVE_CP):
        return _cartesian(obj)
    if name == TRACKER_MEASURED_CP:
        return _tracker(obj)
    if name in (SERVO_JP, MOVE_JP):
        return _joint(obj)
    return _inject(obj)


def _tracker(obj: dict[str, Any]) -> TrackerSample:
    _unknown(obj, ("direction", "theta", "phi", "orientation", "stamp"))
    g = _cartesian(obj)
    if g.stamp is None:
        raise ProtocolError("missing field 'stamp' (when the tip was measured, s since the epoch): rejected")
    return TrackerSample(g.theta, g.phi, g.stamp)


def _json_type(v: Any) -> str:
    if isinstance(v, BigInt):
        return "int"
    return type(v).__name__


def _unknown(obj: dict[str, Any], allowed: tuple[str, ...]) -> None:
    if all(k in allowed for k in obj):  # the common case: no set is built
        return
    extra = sorted(set(obj) - set(allowed))
    if extra:
        more = ", ".join(_short(k) for k in extra[1:4]) + (f" and {len(extra) - 4} more" if len(extra) > 4 else "")
        raise ProtocolError(
            f"unknown field {_short(extra[0])}"
            + (f" (and {more})" if more else "")
            + f"; allowed: {', '.join(allowed)}: rejected"
        )


def _float(v: Any, label: str) -> float:
    """A JSON number as a finite float; `label` names the field in messages."""
    if isinstance(v, BigInt):
        x = float(v.text)  # the float its digits spell (no int conversion)
        if not math.isfinite(x):
            raise ProtocolError(f"field {label} = {v!r} is beyond the range of a float: rejected")
        return x
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ProtocolError(f"field {label} must be a number, got {_short(v)}: rejected")
    x = float(v)  # an int here has at most MAX_INT_DIGITS digits: no overflow
    if not math.isfinite(x):
        raise ProtocolError(f"field {label} = {v!r} is not finite (beyond the range of a float): rejected")
    return x


def _number(obj: dict[str, Any], field: str) -> float:
    return _float(obj[field], repr(field))


def _vector(obj: dict[str, Any], field: str, n: int) -> tuple[float, ...]:
    v = obj[field]
    if not isinstance(v, list) or len(v) != n:
        raise ProtocolError(f"field {field!r} must be a list of {n} numbers, got {_short(v)}: rejected")
    return tuple(_float(x, f"{field}[{i}]") for i, x in enumerate(v))


def _short(v: Any) -> str:
    r = repr(v)
    return r if len(r) <= 60 else r[:57] + "..."


def _meta(obj: dict[str, Any]) -> tuple[int | None, float | None]:
    """The optional ``seq`` (an integer, |seq| < 2**63) and ``stamp`` (seconds, |stamp| <= STAMP_MAX)."""
    seq = obj.get("seq")
    if isinstance(seq, BigInt):
        raise ProtocolError(f"field 'seq' = {seq!r} is out of range (|seq| < 2**63): rejected")
    if seq is not None:
        if isinstance(seq, bool) or not isinstance(seq, int):
            raise ProtocolError(f"field 'seq' must be an integer, got {_short(seq)}: rejected")
        if not -SEQ_LIMIT < seq < SEQ_LIMIT:
            raise ProtocolError(f"field 'seq' = {seq!r} is out of range (|seq| < 2**63): rejected")
    stamp = None
    if "stamp" in obj:
        stamp = _number(obj, "stamp")
        if not abs(stamp) <= STAMP_MAX:
            raise ProtocolError(f"field 'stamp' = {stamp!r} s is out of range (|stamp| <= {STAMP_MAX:g} s): rejected")
    return seq, stamp


def _state_command(obj: dict[str, Any]) -> StateCommand:
    _unknown(obj, ("command",))
    if "command" not in obj:
        raise ProtocolError("field 'command' is missing: rejected")
    c = obj["command"]
    if not isinstance(c, str) or c not in STATE_COMMANDS:
        raise ProtocolError(f"field 'command' = {_short(c)} is not one of {', '.join(STATE_COMMANDS)}: rejected")
    return StateCommand(c)


def _cartesian(obj: dict[str, Any]) -> CartesianGoal:
    _unknown(obj, ("direction", "theta", "phi", "orientation", "seq", "stamp"))
    seq, stamp = _meta(obj)
    forms: list[str] = [f for f in ("direction", "orientation") if f in obj]
    if "theta" in obj or "phi" in obj:
        forms.append("theta/phi")
    if len(forms) != 1:
        raise ProtocolError(
            "exactly one of 'direction', 'theta' with 'phi', or 'orientation' is needed, got "
            + (", ".join(forms) if forms else "none")
            + ": rejected"
        )
    note = None
    if "direction" in obj:
        x, y, z = _vector(obj, "direction", 3)
        # Scaled by the largest component first: 1e300 must not overflow a norm, 1e-320 must not underflow it.
        m = max(abs(x), abs(y), abs(z))
        if not m > 0.0:
            raise ProtocolError(f"field 'direction' = {[x, y, z]!r} has no usable norm: rejected")
        x, y, z = x / m, y / m, z / m
        theta, phi = direction_to_angles((x, y, z))
    elif "orientation" in obj:
        w, qx, qy, qz = _vector(obj, "orientation", 4)
        m = max(abs(w), abs(qx), abs(qy), abs(qz))
        if not m > 0.0:
            raise ProtocolError(f"field 'orientation' = {[w, qx, qy, qz]!r} is not a usable quaternion: rejected")
        w, qx, qy, qz = w / m, qx / m, qy / m, qz / m  # scaled as the direction is; n2 is then in [1, 4]
        n2 = w * w + qx * qx + qy * qy + qz * qz
        # The tip's z axis R e_z of the normalised quaternion; roll about it cannot be controlled.
        x = 2.0 * (qx * qz + w * qy) / n2
        y = 2.0 * (qy * qz - w * qx) / n2
        z = 1.0 - 2.0 * (qx * qx + qy * qy) / n2
        theta, phi = direction_to_angles((x, y, z))
        note = "field 'orientation': roll about the tip axis cannot be controlled by this wrist and is ignored"
    else:
        for f in ("theta", "phi"):
            if f not in obj:
                raise ProtocolError(f"field {f!r} is missing (theta and phi go together): rejected")
        theta, phi = _number(obj, "theta"), _number(obj, "phi")
        if not 0.0 <= theta <= math.pi:
            raise ProtocolError(f"field 'theta' = {theta!r} rad is outside [0, pi]: rejected")
        if not abs(phi) <= PHI_MAX:
            raise ProtocolError(
                f"field 'phi' = {phi!r} rad is beyond +/-{PHI_MAX:g} rad, where reducing it by "
                "2 pi loses precision (send phi modulo 2 pi): rejected"
            )
    return CartesianGoal(theta=theta, phi=phi, seq=seq, stamp=stamp, note=note)


def _joint(obj: dict[str, Any]) -> JointGoal:
    _unknown(obj, ("position", "seq", "stamp"))
    seq, stamp = _meta(obj)
    if "position" not in obj:
        raise ProtocolError("field 'position' is missing: rejected")
    p = _vector(obj, "position", 2)
    return JointGoal(position=(p[0], p[1]), seq=seq, stamp=stamp)


def _inject(obj: dict[str, Any]) -> InjectFault:
    """``sim/inject``: `axis` must be the JSON integer 0 or 1 (not 1.0, not true), `on` a bool, `counts` a
    number in [0, COUNTS_MAX] (the standard deviation of encoder noise; ignored by the other faults)."""
    _unknown(obj, ("fault", "axis", "on", "counts"))
    if "fault" not in obj:
        raise ProtocolError(f"field 'fault' is missing (one of {', '.join(INJECTABLE)}): rejected")
    fault = obj["fault"]
    if not isinstance(fault, str) or fault not in INJECTABLE:
        raise ProtocolError(f"field 'fault' = {_short(fault)} is not one of {', '.join(INJECTABLE)}: rejected")
    axis = obj.get("axis", 0)
    if type(axis) is not int or axis not in (0, 1):
        raise ProtocolError(f"field 'axis' = {_short(axis)} must be the integer 0 or 1: rejected")
    on = obj.get("on", True)
    if not isinstance(on, bool):
        raise ProtocolError(f"field 'on' = {_short(on)} must be true or false: rejected")
    counts = _number(obj, "counts") if "counts" in obj else 0.0
    if not 0.0 <= counts <= COUNTS_MAX:
        raise ProtocolError(f"field 'counts' = {counts!r} is outside [0, {COUNTS_MAX:g}]: rejected")
    return InjectFault(fault, axis, on, counts)


def wrist_description(w: WristConfig) -> dict[str, Any]:
    """The geometry and joint limits of a `config` answer (docs/protocol.md), from the wrist's configuration."""
    return {
        "geometry": {
            "l0": w.geometry.l0,
            "r": w.geometry.r,
            "wire_diameter": w.geometry.wire_diameter,
            "wire_angles": list(w.geometry.wire_angles),
            "h": w.geometry.h,
        },
        "joint_limits": {"dl_max": list(w.limits.dl_max)},
    }


def encode(message: dict[str, Any]) -> bytes:
    """JSON bytes of a feedback message (NaN and inf are refused: they must never reach the wire)."""
    return json.dumps(message, allow_nan=False, separators=(",", ":")).encode()


def decode(payload: bytes) -> dict[str, Any]:
    """Parse a feedback payload (for clients)."""
    message: dict[str, Any] = json.loads(payload)
    return message
