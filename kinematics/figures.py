"""Pictures the project draws: pyplot on the Agg backend (no screen needed), and one way to save a figure.

Shared by the kinematics' plots, the scenarios' reports and the sweeps, so every PNG is written
the same way: laid out, its folder made, the figure closed so that long runs do not pile them up.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


def pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend (imported on first use: the models never need it)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: str | Path, dpi: int = 100) -> Path:
    """Lay `fig` out, write it to `path` (making its folder), close it, and return the path."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out, dpi=dpi)
    pyplot().close(fig)
    return out
