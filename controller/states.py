"""The CRTK operating states and the one transition table that drives the controller's state machine.

`ControllerCore` changes state only through `TRANSITIONS`: a state command (or an event from
the drive) that has no entry for the present state is refused, and the refusal names the
states it needs. Every change is published at once, in order, so a client that sees two
successive `operating_state` messages sees a pair listed here (or the same state twice).
"""

from __future__ import annotations

import enum

from wristctl.controller import protocol as P


class OperatingState(str, enum.Enum):
    """The operating state published on `operating_state` (a str, so it compares and encodes as its name)."""

    DISABLED = "DISABLED"  #: motors unpowered (the initial state)
    ENABLED = "ENABLED"  #: motors powered and holding; motion accepted once homed
    PAUSED = "PAUSED"  #: motors powered and holding; motion (homing included) held
    FAULT = "FAULT"  #: a fault stopped the motors; `reset` clears it once its cause is gone

    def __str__(self) -> str:
        return self.value


class Event(str, enum.Enum):
    """What can change the state: the six state commands and two drive events. `home` is a state command
    that never changes the state (no transition has it: the drive's homing runs in ENABLED)."""

    ENABLE = "enable"
    DISABLE = "disable"
    HOME = "home"
    PAUSE = "pause"
    RESUME = "resume"
    RESET = "reset"
    FAULT = "fault"  #: a drive fault, a failed solve or an internal error
    DRIVE_OFF = "drive_off"  #: the drive reports it is no longer powered

    def __str__(self) -> str:
        return self.value


S, E = OperatingState, Event

#: The events a client sends on `state_command`, one for each of the wire's names (an event missing for one
#: fails here, at import); the two others come from the drive and the controller only.
STATE_COMMANDS: tuple[Event, ...] = tuple(Event(c) for c in P.STATE_COMMANDS)

#: (state, event) -> next state. Anything absent is refused.
TRANSITIONS: dict[tuple[OperatingState, Event], OperatingState] = {
    (S.DISABLED, E.ENABLE): S.ENABLED,
    (S.DISABLED, E.DISABLE): S.DISABLED,
    (S.ENABLED, E.DISABLE): S.DISABLED,
    (S.PAUSED, E.DISABLE): S.DISABLED,
    (S.ENABLED, E.PAUSE): S.PAUSED,
    (S.PAUSED, E.RESUME): S.ENABLED,
    (S.FAULT, E.RESET): S.DISABLED,
    (S.DISABLED, E.FAULT): S.FAULT,
    (S.ENABLED, E.FAULT): S.FAULT,
    (S.PAUSED, E.FAULT): S.FAULT,
    (S.ENABLED, E.DRIVE_OFF): S.DISABLED,
    (S.PAUSED, E.DRIVE_OFF): S.DISABLED,
}

#: Pairs of successive published states that a client may see (a state repeated is always allowed).
PUBLISHED_PAIRS: frozenset[tuple[str, str]] = frozenset(
    (a.value, b.value) for (a, _), b in TRANSITIONS.items() if a is not b
)

#: The states in which powered motion (the smoother driving the motors) happens.
POWERED = (S.ENABLED, S.PAUSED)


def needs(event: Event) -> str:
    """The states from which `event` is allowed, for refusal messages ("ENABLED or PAUSED")."""
    states = [a.value for (a, e) in TRANSITIONS if e is event]
    return " or ".join(states) if states else "no state"
