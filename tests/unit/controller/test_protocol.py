"""The command codec: `protocol.parse` is total and strict, and every rejection names the field.

Classes of failure from the hostile review, each covered here:
numbers beyond a float and integers beyond any bound (item 1), parse's totality over any input
(item 1), extreme angles and extreme direction/orientation components (item 8), the bool/float/int
confusion of sim/inject's `axis` and every other field (item 15), and the Oversized marker (item 2).
"""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wristctl.config import load_config
from wristctl.controller import protocol as P

NINES = "9" * 420  # an integer literal beyond a float (1e420)
DIGITS = "9" * 5000  # beyond Python's int-digit limit (4300)


def _rejects(name: str, payload: bytes | str, *needles: str, max_bytes: int = P.MAX_PAYLOAD_BYTES) -> str:
    raw = payload.encode() if isinstance(payload, str) else payload
    with pytest.raises(P.ProtocolError) as e:
        P.parse(name, raw, max_bytes)
    text = str(e.value)
    for n in needles:
        assert n in text, text
    assert "rejected" in text, text
    return text


# ------------------------------------------------------------------ item 1: numbers beyond a float
@pytest.mark.parametrize(
    "name, payload, field",
    [
        (P.SERVO_JP, f'{{"position": [{NINES}, 0]}}', "position[0]"),
        (P.MOVE_JP, f'{{"position": [0, -{NINES}]}}', "position[1]"),
        (P.MOVE_CP, f'{{"theta": {NINES}, "phi": 0}}', "'theta'"),
        (P.SERVO_CP, f'{{"theta": 0.5, "phi": {NINES}}}', "'phi'"),
        (P.SERVO_CP, f'{{"direction": [0, {NINES}, 1]}}', "direction[1]"),
        (P.SERVO_CP, f'{{"orientation": [{NINES}, 0, 0, 0]}}', "orientation[0]"),
        (P.SERVO_CP, f'{{"direction": [0, 0, 1], "stamp": {NINES}}}', "'stamp'"),
        (P.SIM_INJECT, f'{{"fault": "encoder_noise", "counts": {NINES}}}', "'counts'"),
        (P.SERVO_JP, '{"position": [1e999, 0]}', "position[0]"),
        (P.SERVO_CP, '{"theta": 1E400, "phi": 0}', "'theta'"),
    ],
)
def test_numbers_beyond_a_float_are_rejected_naming_the_field(name, payload, field):
    _rejects(name, payload, f"field {field}")


@pytest.mark.parametrize(
    "name, payload, field",
    [
        (P.SERVO_CP, f'{{"direction": [0, 0, 1], "seq": {DIGITS}}}', "'seq'"),
        (P.SERVO_JP, f'{{"position": [0, 0], "seq": -{DIGITS}}}', "'seq'"),
        (P.STATE_COMMAND, f'{{"command": {DIGITS}}}', "'command'"),
        (P.SERVO_JP, f'{{"position": [{DIGITS}, 0]}}', "position[0]"),
        (P.SIM_INJECT, f'{{"fault": "stall", "axis": {DIGITS}}}', "'axis'"),
        (P.SERVO_CP, f'{{"x": {DIGITS}}}', "'x'"),
    ],
)
def test_integers_of_thousands_of_digits_are_rejected_naming_the_field(name, payload, field):
    assert field in _rejects(name, payload)


@pytest.mark.parametrize(
    "seq, ok",
    [
        (2**63 - 1, True),
        (-(2**63 - 1), True),
        (0, True),
        (2**63, False),
        (-(2**63), False),
        (10**19, False),
    ],
)
def test_seq_is_a_signed_64_bit_integer(seq, ok):
    payload = json.dumps({"position": [0.0, 0.0], "seq": seq})
    if ok:
        assert P.parse(P.SERVO_JP, payload.encode()).seq == seq
    else:
        _rejects(P.SERVO_JP, payload, "field 'seq'", "out of range")


@pytest.mark.parametrize("seq", ["1.0", "1e3", "true", '"1"', "[1]"])
def test_seq_must_be_a_json_integer(seq):
    _rejects(P.SERVO_JP, f'{{"position": [0, 0], "seq": {seq}}}', "field 'seq' must be an integer")


def test_large_integers_that_fit_a_float_are_read_as_numbers():
    g = P.parse(P.SERVO_JP, b'{"position": [123456789012345678901234567890, 0]}')
    assert g.position == (1.2345678901234568e29, 0.0)  # clamped later by the core, like any large position


@pytest.mark.parametrize(
    "stamp, ok", [(1.7e9, True), (0.0, True), (-1e12, True), (1e12, True), (1.0000001e12, False), (-1e300, False)]
)
def test_stamp_is_bounded(stamp, ok):
    payload = json.dumps({"theta": 0.1, "phi": 0.0, "stamp": stamp})
    if ok:
        assert P.parse(P.SERVO_CP, payload.encode()).stamp == stamp
    else:
        _rejects(P.SERVO_CP, payload, "field 'stamp'", "out of range")


# ----------------------------------------------------------------- item 1: everything else is refused
def test_duplicate_fields_are_rejected_naming_the_field():
    _rejects(P.SERVO_CP, '{"theta": 0.1, "phi": 0, "theta": 0.2}', "field 'theta' appears more than once")
    _rejects(P.STATE_COMMAND, '{"command": "enable", "command": "disable"}', "field 'command' appears more than once")
    _rejects(P.SIM_INJECT, '{"fault": "stall", "on": true, "on": false}', "field 'on' appears more than once")


@pytest.mark.parametrize(
    "payload",
    [
        b"[" * 100_000 + b"]" * 100_000,  # beyond the recursion limit
        b"[" * 900 + b"]" * 900,  # within it, but a deep structure to print
        b'{"position": ' + b"[" * 40 + b"0" + b"]" * 40 + b"}",
        b'{"a": ' * 40 + b"1" + b"}" * 40,
    ],
)
def test_deep_nesting_is_rejected_before_decoding(payload):
    _rejects(P.SERVO_JP, payload, "nests too deeply", max_bytes=len(payload))


def test_brackets_inside_strings_are_not_containers():
    _rejects(P.STATE_COMMAND, json.dumps({"command": "[" * 100}), "field 'command'", "is not one of")


def test_huge_strings_are_rejected_with_a_short_message():
    for payload in (json.dumps({"command": "a" * 60000}), json.dumps({"a" * 60000: 1, "b" * 60000: 2})):
        text = _rejects(P.STATE_COMMAND, payload, max_bytes=len(payload))
        assert len(text) < 400, len(text)


@pytest.mark.parametrize(
    "payload, needle",
    [
        (b"[1, 2]", "must be a JSON object, got list"),
        (b'"enable"', "must be a JSON object, got str"),
        (b"null", "must be a JSON object, got NoneType"),
        (DIGITS.encode(), "must be a JSON object, got int"),
        (b"", "malformed JSON"),
        (b"\xff", "not UTF-8"),
        (b'{"theta": NaN, "phi": 0}', "NaN is not a finite number"),
    ],
)
def test_payloads_that_are_no_object_are_rejected(payload, needle):
    _rejects(P.SERVO_CP, payload, needle)


@pytest.mark.parametrize(
    "name, payload, needle",
    [
        (P.SERVO_CP, "text", "payload must be bytes, got str"),
        (P.SERVO_CP, None, "payload must be bytes, got NoneType"),
        (P.SERVO_CP, 42, "payload must be bytes, got int"),
        ("servo_cq", b"{}", "unknown command key 'servo_cq'"),
        (None, b"{}", "unknown command key None"),
        (["servo_cp"], b"{}", "unknown command key"),
    ],
)
def test_parse_refuses_what_is_not_a_payload_of_a_command_key(name, payload, needle):
    with pytest.raises(P.ProtocolError, match="rejected") as e:
        P.parse(name, payload)  # type: ignore[arg-type]
    assert needle in str(e.value)


def test_bytearray_and_memoryview_are_payloads():
    assert P.parse(P.STATE_COMMAND, bytearray(b'{"command": "home"}')) == P.StateCommand("home")
    assert P.parse(P.STATE_COMMAND, memoryview(b'{"command": "home"}')) == P.StateCommand("home")


@pytest.mark.parametrize(
    "name, payload, needle",
    [
        (P.STATE_COMMAND, '{"command": true}', "field 'command' = True is not one of"),
        (P.STATE_COMMAND, '{"command": ["enable"]}', "field 'command' = ['enable'] is not one of"),
        (P.SERVO_CP, '{"theta": true, "phi": 0}', "field 'theta' must be a number"),
        (P.SERVO_CP, '{"theta": "0.5", "phi": 0}', "field 'theta' must be a number"),
        (P.SERVO_CP, '{"direction": [0, false, 1]}', "field direction[1] must be a number"),
        (P.SERVO_CP, '{"direction": {"x": 1}}', "field 'direction' must be a list of 3 numbers"),
        (P.SERVO_CP, '{"orientation": [1, 0, 0, "0"]}', "field orientation[3] must be a number"),
        (P.SERVO_JP, '{"position": [0, [0]]}', "field position[1] must be a number"),
        (P.SERVO_JP, '{"position": [0, 0], "stamp": true}', "field 'stamp' must be a number"),
        (P.SERVO_JP, '{"position": [0, 0], "seq": false}', "field 'seq' must be an integer"),
    ],
)
def test_wrong_types_are_rejected_naming_the_field(name, payload, needle):
    _rejects(name, payload, needle)


_JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=10), inner, max_size=5),
    max_leaves=10,
)
_LITERALS = st.sampled_from(
    [
        NINES,
        "-" + NINES,
        DIGITS,
        "1e999",
        "NaN",
        "-Infinity",
        "5e-324",
        "2e308",
        '"\\ud800"',
        "9223372036854775808",
        "[" * 50 + "]" * 50,
        '{"a":1,"a":2}',
        "-0",
    ]
)
_FIELDS = st.sampled_from(
    [
        "command",
        "direction",
        "theta",
        "phi",
        "orientation",
        "position",
        "seq",
        "stamp",
        "fault",
        "axis",
        "on",
        "counts",
        "x",
    ]
)


def _fieldwise():
    """JSON objects of the commands' field names with arbitrary values and extreme literals, as raw text."""
    scalar = st.one_of(_LITERALS, _JSON.map(json.dumps))
    value = st.one_of(scalar, st.lists(scalar, max_size=4).map(lambda v: f"[{','.join(v)}]"))
    return st.lists(st.tuples(_FIELDS, value), max_size=5).map(
        lambda kv: ("{" + ",".join(f'"{k}":{v}' for k, v in kv) + "}").encode()
    )


@settings(max_examples=400, deadline=None, derandomize=True, database=None, suppress_health_check=list(HealthCheck))
@given(
    name=st.sampled_from(P.COMMAND_KEYS + (P.SIM_INJECT,)),
    payload=st.one_of(st.binary(max_size=300), _JSON.map(lambda v: json.dumps(v).encode()), _fieldwise()),
)
def test_parse_is_total(name, payload):
    """Whatever the payload, parse returns a command or raises ProtocolError (never anything else)."""
    try:
        cmd = P.parse(name, payload)
    except P.ProtocolError as e:
        assert str(e).endswith(("rejected", "rejected unread")), str(e)
        return
    assert isinstance(cmd, (P.StateCommand, P.CartesianGoal, P.JointGoal, P.InjectFault))
    if isinstance(cmd, P.CartesianGoal):
        assert 0.0 <= cmd.theta <= math.pi and abs(cmd.phi) <= P.PHI_MAX
    if isinstance(cmd, P.JointGoal):
        assert all(math.isfinite(x) for x in cmd.position)
    if getattr(cmd, "seq", None) is not None:
        assert type(cmd.seq) is int and abs(cmd.seq) < 2**63


# ------------------------------------------------------------------------- item 2: the size bound
def test_oversized_marker_and_long_payloads_are_rejected_unread():
    assert P.Oversized(70000) == P.Oversized(70000)
    with pytest.raises(AttributeError):
        P.Oversized(1).size = 2  # type: ignore[misc]  # frozen
    marker: object = P.Oversized(70000)
    _rejects(P.SERVO_CP, marker, "payload of 70000 bytes exceeds 4096: rejected unread", max_bytes=4096)  # type: ignore
    _rejects(P.SERVO_CP, b" " * 4097, "payload of 4097 bytes exceeds 4096: rejected unread", max_bytes=4096)


def test_default_payload_bound_is_generous_for_any_valid_command():
    cfg = load_config().controller
    assert cfg.max_payload_bytes == 4096
    longest = json.dumps(
        {"orientation": [-1.2345678901234567e-100] * 4, "seq": -(2**63 - 1), "stamp": -9.876543210987654e11}
    )
    assert len(longest) < 300
    assert isinstance(P.parse(P.SERVO_CP, longest.encode(), cfg.max_payload_bytes), P.CartesianGoal)


# ---------------------------------------------------------------------------- item 8: extreme angles
@pytest.mark.parametrize("phi", [1e15, -1e15, 1e6 * (1 + 1e-12), -2e6, 1.7976931348623157e308])
def test_phi_beyond_its_bound_is_rejected_naming_the_field(phi):
    _rejects(P.SERVO_CP, json.dumps({"theta": 0.5, "phi": phi}), "field 'phi'", "1e+06")
    _rejects(P.MOVE_CP, json.dumps({"theta": 0.5, "phi": phi}), "field 'phi'")


@pytest.mark.parametrize("phi", [1e6, -1e6, 2 * math.pi * 1e5 + 1.0, 0.0, -math.pi])
def test_phi_within_its_bound_is_kept(phi):
    assert P.parse(P.SERVO_CP, json.dumps({"theta": 0.5, "phi": phi}).encode()).phi == phi


def test_phi_bound_keeps_the_model_exact(inconstant):
    """Within PHI_MAX the model's reduction of phi by 2 pi errs by far less than 1e-9 (here on q, in mm)."""
    k = round(P.PHI_MAX / (2 * math.pi))
    phi = 1.0 + 2 * math.pi * k
    exact = math.atan2(math.sin(phi), math.cos(phi))  # libm's sin and cos reduce exactly
    a, b = inconstant.inverse_angles(0.6, phi), inconstant.inverse_angles(0.6, exact)
    assert max(abs(a.q - b.q)) < 1e-9


@pytest.mark.parametrize(
    "direction, theta, phi",
    [
        ([1e300, 0, 1e300], math.pi / 4, 0.0),
        ([0, 1.7976931348623157e308, 1.7976931348623157e308], math.pi / 4, math.pi / 2),
        ([1.7976931348623157e308] * 3, math.atan(math.sqrt(2)), math.pi / 4),
        ([5e-324, 0, 5e-324], math.pi / 4, 0.0),
        ([1e-320, -1e-320, 0], math.pi / 2, -math.pi / 4),
        ([-1e300, 0, 0], math.pi / 2, math.pi),
    ],
)
def test_directions_of_extreme_magnitude_give_the_right_angles(direction, theta, phi):
    g = P.parse(P.SERVO_CP, json.dumps({"direction": direction}).encode())
    assert g.theta == pytest.approx(theta, abs=1e-12) and g.phi == pytest.approx(phi, abs=1e-12)


@pytest.mark.parametrize("scale", [1e300, 1.7976931348623157e308, 1e-300, 5e-324 * 2**20])
def test_quaternions_of_extreme_magnitude_give_the_right_axis(scale):
    # rotation of 60 degrees about x: the tip axis R e_z = (0, -sin 60, cos 60): theta 60 deg, phi -90 deg
    w, x = math.cos(math.pi / 6), math.sin(math.pi / 6)
    g = P.parse(P.SERVO_CP, json.dumps({"orientation": [w * scale, x * scale, 0.0, 0.0]}).encode())
    assert g.theta == pytest.approx(math.pi / 3, abs=1e-6) and g.phi == pytest.approx(-math.pi / 2, abs=1e-9)


def test_zero_directions_and_quaternions_stay_rejected():
    _rejects(P.SERVO_CP, '{"direction": [0, -0.0, 0]}', "field 'direction'", "no usable norm")
    _rejects(P.SERVO_CP, '{"orientation": [0, 0, 0, 0]}', "field 'orientation'", "not a usable quaternion")


# ---------------------------------------------------------------- item 15: bool/float/int confusion
@pytest.mark.parametrize("axis", ["1.0", "0.0", "true", "false", '"1"', "2", "-1", "1e0", "null", "[1]"])
def test_inject_axis_must_be_the_integer_0_or_1(axis):
    _rejects(P.SIM_INJECT, f'{{"fault": "stall", "axis": {axis}}}', "field 'axis'", "must be the integer 0 or 1")


def test_inject_accepts_its_valid_forms():
    assert P.parse(P.SIM_INJECT, b'{"fault": "stall", "axis": 1}') == P.InjectFault("stall", 1, True, 0.0)
    assert P.parse(P.SIM_INJECT, b'{"fault": "encoder_noise", "axis": 0, "on": false, "counts": 3}') == P.InjectFault(
        "encoder_noise", 0, False, 3.0
    )
    assert type(P.parse(P.SIM_INJECT, b'{"fault": "stall", "axis": 1}').axis) is int


@pytest.mark.parametrize(
    "payload, needle",
    [
        ('{"fault": "stall", "on": 1}', "field 'on'"),
        ('{"fault": "stall", "on": "true"}', "field 'on'"),
        ('{"fault": "encoder_noise", "counts": true}', "field 'counts' must be a number"),
        ('{"fault": "encoder_noise", "counts": -1}', "field 'counts' = -1.0 is outside"),
        ('{"fault": "encoder_noise", "counts": 1e300}', "field 'counts' = 1e+300 is outside"),
        ('{"fault": true}', "field 'fault'"),
        ('{"fault": ["stall"]}', "field 'fault'"),
        ('{"axis": 0}', "field 'fault' is missing"),
    ],
)
def test_inject_fields_have_their_own_types(payload, needle):
    _rejects(P.SIM_INJECT, payload, needle)
