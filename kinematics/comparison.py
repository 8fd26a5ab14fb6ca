"""The kinematic models against a reference (the Cosserat twin): the paper's grid, a dense grid, a map."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from wristctl.kinematics.workspace import paper_grid


def serpentine(n: int, lim: np.ndarray) -> np.ndarray:
    """An n x n grid of the joint square in boustrophedon order (each point next to the last: warm starts)."""
    a = np.linspace(-lim[0], lim[0], n)
    b = np.linspace(-lim[1], lim[1], n)
    return np.array([[x, y] for i, x in enumerate(a) for y in (b if i % 2 == 0 else b[::-1])])


def compare_with_twin(models: list[Any], twin: Any, grid: int = 25, labels: list[str] | None = None) -> dict[str, Any]:
    """Tip position error (mm) and bending-angle error (deg) of each model against the twin.

    `labels` names the models in the result (default: their names; two models of one kind, e.g. the
    inconstant model with the paper's and with identified tables, need labels of their own). The
    dense grid's twin poses come from `fitted.twin_on_grid` (solved once per symmetric class of
    points, cached).
    """
    from wristctl.kinematics.fitted import twin_on_grid

    names = labels if labels is not None else [m.name for m in models]
    Q = paper_grid()
    ref = [twin.solve(q).pose for q in Q]
    table = []
    for q, r in zip(Q, ref):
        row: dict[str, Any] = {
            "q": q.tolist(),
            "twin_theta_deg": float(np.degrees(r.theta)),
            "twin_position_mm": r.position.tolist(),
        }
        for name, m in zip(names, models):
            p = m.forward(q)
            row[f"{name}_mm"] = float(np.linalg.norm(p.position - r.position))
            row[f"{name}_theta_deg"] = float(np.degrees(abs(p.theta - r.theta)))
        table.append(row)
    D = serpentine(grid, twin.dl_max)
    P_ref, N_ref = twin_on_grid(twin, D)
    T_ref = np.arctan2(np.hypot(N_ref[:, 0], N_ref[:, 1]), N_ref[:, 2])
    summary, dense = {}, {"q": D.tolist()}
    for name, m in zip(names, models):
        pa = m.forward_many(D)
        err = np.linalg.norm(np.asarray(pa.position) - P_ref, axis=1)
        dth = np.degrees(np.abs(np.asarray(pa.theta) - T_ref))
        summary[name] = {
            "max_mm": float(err.max()),
            "rms_mm": float(np.sqrt(np.mean(err**2))),
            "theta_max_deg": float(dth.max()),
            "theta_rms_deg": float(np.sqrt(np.mean(dth**2))),
        }
        dense[name] = err.tolist()
    return {"table": table, "summary": summary, "dense": dense}


def plot_errors(result: dict[str, Any], path: Path | str) -> Path:
    """Tip position error of each model over the joint square, as colour maps."""
    from wristctl.kinematics.figures import pyplot, save_figure

    plt = pyplot()

    dense = result["dense"]
    Q = np.array(dense["q"])
    names = [k for k in dense if k != "q"]
    vmax = max(max(dense[n]) for n in names)
    fig, axes = plt.subplots(1, len(names), figsize=(5 * len(names), 4.6))
    for ax, n in zip(np.atleast_1d(axes), names):
        sc = ax.tricontourf(Q[:, 0], Q[:, 1], dense[n], levels=20, vmin=0, vmax=vmax, cmap="viridis")
        ax.set_title(f"{n} model vs Cosserat twin\nmax {max(dense[n]):.3f} mm")
        ax.set_xlabel("dl1 (mm)")
        ax.set_ylabel("dl2 (mm)")
        ax.set_aspect("equal")
        fig.colorbar(sc, ax=ax, label="tip position error (mm)")
    return save_figure(fig, path, dpi=100)
