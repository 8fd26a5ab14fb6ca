"""The fault causes a drive latches on each axis, shared by the backends.

A backend latches a cause when it sees it (a following error, a lost encoder, a tripped limit
switch, a silent bus) and keeps it until a reset. A reset is refused while any cause persists;
the fault text lists every cause since the last reset, marking those that are gone. Whether a
cause persists is the backend's to say (a switch still pressed, an EMCY code not yet cleared).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

from wristctl.hal.interface import FaultCode, Status

#: Whether a latched cause is still present on its axis.
Persists = Callable[[FaultCode], bool]


class FaultLatch:
    """One axis's causes since its last reset: `fault` is the first one's code; texts in order."""

    __slots__ = ("fault", "_causes")

    def __init__(self) -> None:
        self.fault = FaultCode.NONE
        self._causes: dict[FaultCode, str] = {}

    def latch(self, code: FaultCode, text: str) -> bool:
        """Record a cause (its first text is kept); True when it is new since the last reset."""
        if self.fault is FaultCode.NONE:
            self.fault = code
        if code in self._causes:
            return False
        self._causes[code] = text
        return True

    def __contains__(self, code: FaultCode) -> bool:
        return code in self._causes

    def __bool__(self) -> bool:
        return bool(self._causes)

    def clear(self) -> None:
        self.fault = FaultCode.NONE
        self._causes.clear()

    def present(self, persists: Persists) -> list[str]:
        """The texts of the causes still present."""
        return [text for code, text in self._causes.items() if persists(code)]

    def text(self, persists: Persists) -> str | None:
        """Every cause since the last reset, "(gone since)" after those no longer present; None if none.
        A following error is an event, never "gone"."""
        if not self._causes:
            return None
        return "; ".join(
            text if code is FaultCode.FOLLOWING_ERROR or persists(code) else f"{text} (gone since)"
            for code, text in self._causes.items()
        )


def present_causes(axes: Iterable[tuple[FaultLatch, Persists]]) -> list[str]:
    """The causes still present on any axis."""
    return [text for latch, persists in axes for text in latch.present(persists)]


def fault_summary(axes: Iterable[tuple[FaultLatch, Persists]]) -> str:
    """Every axis's fault text, or "no cause recorded"."""
    return "; ".join(t for latch, persists in axes if (t := latch.text(persists))) or "no cause recorded"


def enable_refused(axes: list[tuple[FaultLatch, Persists]]) -> Status:
    """The answer to an enable while the drive is in FAULT."""
    present = present_causes(axes)
    if present:
        return Status(
            False,
            f"drive in FAULT and the cause persists ({'; '.join(present)}): enable refused; reset once it is gone",
        )
    return Status(False, f"drive in FAULT ({fault_summary(axes)}): reset first")


def reset_refused(axes: list[tuple[FaultLatch, Persists]]) -> Status | None:
    """The refusal of a reset while a cause persists, or None when the reset may go ahead."""
    present = present_causes(axes)
    if present:
        return Status(False, f"reset refused: the cause persists ({'; '.join(present)}): fault kept")
    return None
