"""Pictures of a run: theta and Phi commanded vs measured, q1 and q2 with their limits, and the tip path."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from wristctl.kinematics.figures import pyplot, save_figure
from wristctl.scenarios.metrics import RunRecord
from wristctl.scenarios.scenario import Scenario

if TYPE_CHECKING:
    from matplotlib.axes import Axes


def _phi_deg(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Unwrapped Phi in degrees, blank where the wrist is nearly straight (Phi is undefined there)."""
    out = np.full(len(phi), np.nan)
    valid = np.degrees(theta) >= 2.0
    if valid.any():
        u = np.degrees(np.unwrap(phi[valid]))
        out[valid] = u - 360.0 * np.round(np.median(u) / 360.0)  # the bulk of the curve within +/-180
    return out


def _shade(ax: Axes, scenario: Scenario) -> None:
    colours = {"saturated": "tab:red", "settle": "tab:gray", "dropout": "tab:purple"}
    seen = set()
    for s in scenario.spans():
        label = None if s.kind in seen else f"left out of metrics: {s.kind}"
        seen.add(s.kind)
        ax.axvspan(s.start, s.end, color=colours.get(s.kind, "gray"), alpha=0.12, label=label)


def plot_run(rec: RunRecord, out: Path) -> list[Path]:
    """Write tracking.png, joints.png and path.png into `out`; return their paths."""
    plt = pyplot()
    out.mkdir(parents=True, exist_ok=True)
    cmd = np.array(rec.commands)
    ct = cmd[:, 0] - rec.t0
    meas = rec.of("measured_cp")
    mt = np.array([m["stamp"] for m in meas]) - rec.t0
    mth = np.array([m["theta"] for m in meas])
    mph = np.array([m["phi"] for m in meas])
    sp = rec.of("setpoint_cp")
    paths = []

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True)
    a1.plot(ct, np.degrees(cmd[:, 1]), color="tab:blue", lw=1.0, label="commanded")
    a1.plot(mt, np.degrees(mth), color="tab:orange", lw=1.2, ls="--", label="measured")
    if sp:
        st = np.array([m["stamp"] for m in sp]) - rec.t0
        sat = np.array([m["saturated"] for m in sp])
        if sat.any():
            a1.plot(
                st[sat],
                np.degrees([m["theta"] for m in np.array(sp)[sat]]),
                ".",
                ms=2,
                color="tab:red",
                label="goal after saturation",
            )
    a2.plot(ct, _phi_deg(cmd[:, 1], cmd[:, 2]), color="tab:blue", lw=1.0, label="commanded")
    a2.plot(mt, _phi_deg(mth, mph), color="tab:orange", lw=1.2, ls="--", label="measured")
    for ax in (a1, a2):
        _shade(ax, rec.scenario)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    a1.set_ylabel("theta (deg)")
    a2.set_ylabel("Phi (deg, unwrapped)")
    a2.set_xlabel("time (s)")
    a1.set_title(f"{rec.scenario.name}: bending angle and direction, commanded vs measured")
    paths.append(save_figure(fig, out / "tracking.png"))

    js = rec.of("measured_js")
    sj = rec.of("setpoint_js")
    lim = rec.limits["joint_limits"]["dl_max"]
    fig, axes = plt.subplots(2, 1, figsize=(11, 6), sharex=True)
    jt = np.array([m["stamp"] for m in js]) - rec.t0
    st = np.array([m["stamp"] for m in sj]) - rec.t0
    for i, ax in enumerate(axes):
        ax.plot(st, [m["position"][i] for m in sj], color="tab:blue", lw=1.0, label="setpoint")
        ax.plot(jt, [m["position"][i] for m in js], color="tab:orange", lw=1.2, ls="--", label="measured")
        for sgn in (-1, 1):
            ax.axhline(sgn * lim[i], color="tab:red", lw=1.0, ls=":", label="joint limit" if sgn > 0 else None)
        ax.set_ylabel(f"q{i + 1} = dl{i + 1} (mm)")
        ax.set_ylim(-lim[i] * 1.15, lim[i] * 1.15)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[0].set_title(f"{rec.scenario.name}: lead-screw displacements and their limits")
    axes[1].set_xlabel("time (s)")
    paths.append(save_figure(fig, out / "joints.png"))

    fig, (top, side) = plt.subplots(1, 2, figsize=(12, 5.5))
    mp = np.array([m["position"] for m in meas])
    gp = np.array([m["position"] for m in sp]) if sp else np.zeros((0, 3))
    for ax, (i, j), title in ((top, (0, 1), "seen from above (x-y)"), (side, (0, 2), "seen from the side (x-z)")):
        if len(gp):
            ax.plot(gp[:, i], gp[:, j], color="tab:blue", lw=1.0, label="commanded (goal after saturation)")
        ax.plot(mp[:, i], mp[:, j], color="tab:orange", lw=1.2, ls="--", label="measured")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
        ax.set_title(f"tip path {title}")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)" if j == 1 else "z (mm)")
        ax.legend(loc="lower left", fontsize=8)
    fig.suptitle(rec.scenario.name)
    paths.append(save_figure(fig, out / "path.png"))
    return paths


def plot_commanded(scenario: Scenario, path: Path) -> Path:
    """The commanded path of a scenario without running it: theta and Phi over time, and the direction from above."""
    plt = pyplot()
    c = np.array(scenario.commands())
    t, th, ph = c[:, 1], c[:, 2], c[:, 3]
    fig = plt.figure(figsize=(12, 5))
    a1 = fig.add_subplot(1, 2, 1)
    a1.plot(t, np.degrees(th), label="theta (deg)")
    a1.plot(t, _phi_deg(th, ph), label="Phi (deg, unwrapped)")
    _shade(a1, scenario)
    a1.set_xlabel("time (s)")
    a1.grid(True, alpha=0.3)
    a1.legend(fontsize=8)
    a1.set_title(f"{scenario.name}: commanded orientation")
    a2 = fig.add_subplot(1, 2, 2)
    x, y = np.degrees(th) * np.cos(ph), np.degrees(th) * np.sin(ph)
    a2.plot(x, y, lw=0.8)
    a2.plot(x[:1], y[:1], "go", label="start")
    a2.set_aspect("equal", adjustable="datalim")
    a2.set_xlabel("theta cos Phi (deg)")
    a2.set_ylabel("theta sin Phi (deg)")
    a2.grid(True, alpha=0.3)
    a2.legend(fontsize=8)
    a2.set_title("tip direction seen from above")
    fig.suptitle(scenario.description, fontsize=9)
    return save_figure(fig, path)
