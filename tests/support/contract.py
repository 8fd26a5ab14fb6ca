"""The fields of each command key, as the wire contract (../shared/PROTOCOL.md) gives them, written out here
rather than taken from controller/protocol.py: the fuzz tests' knowledge of what is valid."""

from __future__ import annotations

from wristctl.controller import protocol as P

FIELDS: dict[str, tuple[str, ...]] = {
    P.STATE_COMMAND: ("command",),
    P.SERVO_CP: ("direction", "theta", "phi", "orientation", "seq", "stamp"),
    P.MOVE_CP: ("direction", "theta", "phi", "orientation", "seq", "stamp"),
    P.SERVO_JP: ("position", "seq", "stamp"),
    P.MOVE_JP: ("position", "seq", "stamp"),
    P.TRACKER_MEASURED_CP: ("direction", "theta", "phi", "orientation", "stamp"),
    P.SIM_INJECT: ("fault", "axis", "on", "counts"),
}
