"""The short scenario the simulated-time tests run: 2 s of stream, a move to theta 30 deg, a cone at it (the
wires move all along) and a declared dropout in the stream."""

from __future__ import annotations

from pathlib import Path


def short_scenario(tremor_deg: float | None = None) -> str:
    """The scenario's TOML; `tremor_deg` adds the operator's tremor of that amplitude."""
    tremor = "" if tremor_deg is None else f"tremor_amplitude_deg = {tremor_deg!r}\n"
    return f"""name = "short"
description = "a move, a cone and a gap in the stream"
[operator]
rate_hz = 200.0
jitter_s = 0.0005
{tremor}dropouts = [[1.4, 0.15]]
seed = 11
[[segment]]
type = "move"
theta_deg = 30.0
phi_deg = 0.0
duration_s = 0.6
[[segment]]
type = "cone"
theta_deg = 30.0
phi_from_deg = 0.0
phi_to_deg = 120.0
duration_s = 1.4
"""


def write_short(folder: Path, tremor_deg: float | None = None) -> Path:
    """short.toml in `folder`."""
    p = folder / "short.toml"
    p.write_text(short_scenario(tremor_deg))
    return p
