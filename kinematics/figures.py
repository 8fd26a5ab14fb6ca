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


#: The formats a figure may be written in beside its PNG (vector, for papers).
FORMATS = ("svg", "pdf")


def save_figure(fig: Any, path: str | Path, dpi: int = 100, also: tuple[str, ...] = ()) -> Path:
    """Lay `fig` out, write it to `path` (making its folder), and beside it in each format of `also` (svg,
    pdf: the same name with that suffix), close it, and return `path`."""
    out = Path(path)
    bad = [f for f in also if f not in FORMATS]
    if bad:
        raise ValueError(f"figure formats {bad}: not among {', '.join(FORMATS)} (PNG is always written)")
    out.parent.mkdir(parents=True, exist_ok=True)
    if fig.get_layout_engine() is None:  # a figure laid out by its own engine (constrained) keeps it
        fig.tight_layout()
    # the saved area grows to take in what lies outside the axes (a legend below them, a long title) instead
    # of clipping it
    fig.savefig(out, dpi=dpi, bbox_inches="tight")
    for fmt in also:
        fig.savefig(out.with_suffix(f".{fmt}"), bbox_inches="tight")
    pyplot().close(fig)
    return out


def layout_problems(fig: Any) -> list[str]:
    """What a reader would see wrong in `fig`'s layout, once drawn: a title over another (the figure's over a
    panel's), a legend over a title or over a panel that is not its own. Empty for a figure that is fine. (Nothing is clipped at
    the figure's edge: `save_figure` saves whatever lies outside it too.)"""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    legends = [(leg, None) for leg in fig.legends]
    legends += [(a.get_legend(), a) for a in fig.axes if a.get_legend() is not None and a.get_visible()]
    titles = [(t.get_text(), t.get_window_extent(renderer)) for t in _titles(fig) if t.get_text().strip()]
    out: list[str] = []
    for i, (a, abox) in enumerate(titles):
        for b, bbox in titles[i + 1 :]:
            if abox.overlaps(bbox):
                out.append(f"the title {a!r} runs over the title {b!r}")
    panels = [a for a in fig.axes if a.get_visible() and a.axison]
    for leg, own in legends:
        box = leg.get_window_extent(renderer)
        texts = [t.get_text() for t in leg.get_texts()]
        name = ", ".join(texts[:2]) + (", ..." if len(texts) > 2 else "")
        for text, tbox in titles:
            if box.overlaps(tbox):
                out.append(f"the legend ({name}) runs over the title {text!r}")
        for a in panels:
            if a is not own and box.overlaps(a.get_window_extent(renderer)):
                out.append(f"the legend ({name}) runs over the panel {a.get_title() or a.get_label()!r}")
    return out


def _titles(fig: Any) -> list[Any]:
    # matplotlib keeps the suptitle and an axes' left and right titles in private attributes only
    out = [fig._suptitle] if getattr(fig, "_suptitle", None) is not None else []
    for a in fig.axes:
        out += [a.title, a._left_title, a._right_title]
    return out
