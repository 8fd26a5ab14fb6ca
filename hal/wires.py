"""The one place that maps the two motors to the four wires: dl3 = -dl1, dl4 = -dl2."""

from __future__ import annotations


def wire_displacements(q: tuple[float, float] | list[float]) -> tuple[float, float, float, float]:
    """Displacements (dl1, dl2, dl3, dl4) of wires 1-4 (mm, positive = pulled) for motor positions q."""
    return (q[0], q[1], -q[0], -q[1])
