"""The reachable workspace of a model: theta_max(phi), sampled tip positions, and the paper's grid.

Plots use matplotlib's Agg backend, so they render without a screen.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from wristctl.kinematics.model import WristModel

#: The paper's evaluation grid: driving ratios dl2/dl1 (psi = 0, 30, 45 degrees) x dl_c.
GRID_RATIOS = (0.0, 1.0 / math.sqrt(3.0), 1.0)
GRID_DL = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0)


def paper_grid() -> np.ndarray:
    """The 18 configurations of Tables I-III, shape (18, 2) mm, rows by ratio then dl1."""
    return np.array([[d, d * ratio] for ratio in GRID_RATIOS for d in GRID_DL])


def theta_max_curve(model: WristModel, n: int = 721) -> tuple[np.ndarray, np.ndarray]:
    """(phi, theta_max(phi)) on n points of [-pi, pi] (rad)."""
    phi = np.linspace(-math.pi, math.pi, n)
    return phi, np.asarray(model.theta_max(phi))


def sample_positions(model: WristModel, n: int = 81) -> np.ndarray:
    """Tool positions over an n x n grid of the joint square, shape (n*n, 3) mm."""
    lim = model.dl_max
    g1, g2 = np.meshgrid(np.linspace(-lim[0], lim[0], n), np.linspace(-lim[1], lim[1], n))
    return np.asarray(model.forward_many(np.stack([g1.ravel(), g2.ravel()], axis=1)).position)


def plot_workspace(models: list[WristModel], path: Path | str, n: int = 61) -> Path:
    """Draw the reachable tip positions of each model (from above and from the side) and theta_max(phi)."""
    from wristctl.kinematics.figures import save_figure

    return save_figure(workspace_figure(models, n), path, dpi=110)


def workspace_figure(models: list[WristModel], n: int = 61) -> Any:
    """The figure of `plot_workspace`, not yet saved."""
    from wristctl.kinematics.figures import pyplot

    plt = pyplot()

    colours = {"inconstant": "tab:blue", "constant": "tab:orange"}
    fig = plt.figure(figsize=(16, 5.5))
    top = fig.add_subplot(1, 3, 1)
    side = fig.add_subplot(1, 3, 2)
    polar = fig.add_subplot(1, 3, 3, projection="polar")
    for m in reversed(models):  # the first model is drawn last, on top
        p = sample_positions(m, n)
        c = colours.get(m.name)
        top.scatter(p[:, 0], p[:, 1], s=2, alpha=0.4, color=c, label=f"{m.name} curvature")
        side.scatter(p[:, 0], p[:, 2], s=2, alpha=0.4, color=c, label=f"{m.name} curvature")
        phi, tmax = theta_max_curve(m)
        polar.plot(phi, np.degrees(tmax), color=c, label=f"{m.name} curvature")
    top.set(title="Tip positions seen from above", xlabel="x (mm)", ylabel="y (mm)", aspect="equal")
    side.set(title="Tip positions seen from the side (x-z)", xlabel="x (mm)", ylabel="z (mm)", aspect="equal")
    polar.set_title("Largest bending angle theta_max(phi) (deg)", pad=18)  # clear of the 90 deg label
    for ax in (top, side):
        ax.grid(True, alpha=0.3)
    # one legend for the three panels, below them: inside a panel it hid points, beside the polar one it ran
    # over the title and off the figure
    handles, labels = polar.get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=9, bbox_to_anchor=(0.5, -0.04))
    fig.suptitle(f"Workspace of the wrist within the joint limits |dl_i| <= {models[0].dl_max.tolist()} mm")
    return fig
