"""Property test of the simulated drive: any sequence of calls, arguments and injected faults.

Nothing raises, every lifecycle change is one the contract allows, the screws stay within the
hard stops, and a drive with a persisting fault cause is never enabled.
"""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from tests.unit.hal.conftest import make_sim
from wristctl.hal import FaultCode, Lifecycle, MotorCommand, MotorState, Status, WriteStatus

_number = st.one_of(
    st.floats(-4.0, 4.0),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([3.0, -3.0, 3.0000001, 10**400, True]),
)
_junk = st.one_of(st.none(), st.text(max_size=3), st.integers(), st.just(object()))
_pair = st.one_of(
    st.tuples(_number, _number),
    st.lists(_number, max_size=3),
    _junk,
    st.tuples(_junk, _number),
)
_command = st.one_of(
    st.builds(
        MotorCommand,
        st.tuples(st.floats(-3.5, 3.5), st.floats(-3.5, 3.5)),
        st.one_of(st.none(), st.tuples(st.floats(-30, 30), st.floats(-30, 30))),
    ),
    st.builds(MotorCommand, _pair, st.one_of(st.none(), _pair)),
    _junk,
)
_dt = st.one_of(
    st.floats(0.0, 0.02),
    st.sampled_from([math.nan, math.inf, -math.inf, -0.001, 0.3, 1e300, "0.001", None]),
)
_INJECT = ("stall", "encoder_dropout", "encoder_noise", "comm_loss", "limit_trip")
_op = st.one_of(
    st.tuples(st.just("read"), _dt),
    st.tuples(st.just("read"), _dt),
    st.tuples(st.just("read"), st.floats(0.0, 0.005)),
    st.tuples(st.just("write"), _command),
    st.tuples(st.just("write"), _command),
    st.tuples(st.sampled_from(["enable", "disable", "reset", "home", "halt"])),
    st.tuples(st.just("inject"), st.sampled_from(_INJECT), st.sampled_from([0, 1]), st.booleans(), st.floats(0.0, 5.0)),
)


@settings(max_examples=150, deadline=None, derandomize=True, database=None)
@given(ops=st.lists(_op, min_size=1, max_size=80), initial=st.tuples(st.floats(-3.15, 3.15), st.floats(-3.15, 3.15)))
def test_any_call_sequence_keeps_the_contract(ops, initial):
    b = make_sim(initial_position=initial)
    t = 0.0
    dropout, trip, comm = [False, False], [False, False], False
    for op in ops:
        before = b.lifecycle
        result = None
        name = op[0]
        if name == "read":
            dt = op[1]
            t += dt if isinstance(dt, float) and math.isfinite(dt) and dt > 0 else 0.0
            result = b.read(t, dt)
            assert isinstance(result, MotorState)
            assert all(math.isfinite(x) for x in result.position + result.velocity)
            assert (result.lifecycle is Lifecycle.FAULT) == any(a.fault is not FaultCode.NONE for a in result.axes)
            assert (result.lifecycle is Lifecycle.FAULT) == (result.fault_text is not None)
            if any(dropout) or any(trip):  # a persisting cause: the drive is in FAULT once it has looked
                assert result.lifecycle is Lifecycle.FAULT
        elif name == "write":
            sp = b.truth().setpoint
            result = b.write(t, 0.001, op[1])
            assert isinstance(result, WriteStatus)
            if result.accepted:
                assert all(abs(b.truth().setpoint[i]) <= b.limits[i] for i in range(2))
            else:
                assert b.truth().setpoint == sp
        elif name == "inject":
            _, fault, axis, on, counts = op
            if fault == "comm_loss":
                b.inject_comm_loss(on)
                comm = on
            elif fault == "encoder_noise":
                b.inject_encoder_noise(axis, counts if on else 0.0)
            else:
                getattr(b, f"inject_{fault}")(axis, on)
                if fault == "encoder_dropout":
                    dropout[axis] = on
                elif fault == "limit_trip":
                    trip[axis] = on
        else:
            result = getattr(b, name)()
            assert isinstance(result, Status)
            if name in ("enable", "reset") and (any(dropout) or any(trip) or comm):
                assert not result.ok and result.message
        after = b.lifecycle
        # the lifecycle changes only as the contract allows
        if after is not before and after is not Lifecycle.FAULT:
            allowed = {
                (Lifecycle.DISABLED, Lifecycle.ENABLED): "enable",
                (Lifecycle.ENABLED, Lifecycle.DISABLED): "disable",
                (Lifecycle.FAULT, Lifecycle.DISABLED): "reset",
            }.get((before, after))
            assert allowed == name and result.ok, f"{before} -> {after} by {op}"
        truth = b.truth()
        for i in range(2):
            assert abs(truth.screw[i]) <= truth.hard_stop[i] + 1e-12
