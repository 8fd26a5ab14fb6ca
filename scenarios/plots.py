"""Pictures of a run: theta and Phi commanded vs measured and the tracking error, q1 and q2 with their limits,
and the tip path.

An invalid run (`metrics.troubles`) says so at the top of every figure, and the time plots shade the
span of each trouble (a FAULT, a watchdog stop, a stall, lost feedback, the part never streamed). The
tip path is drawn in a window at least as large as the commanded bending could reach, so a wrist
that hardly moved looks like one, not like a result magnified to fill the frame.
"""

from __future__ import annotations

import math
import textwrap
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from wristctl.kinematics.figures import pyplot, save_figure
from wristctl.scenarios.metrics import RunRecord, Trouble, reasons, tracking, troubles
from wristctl.scenarios.scenario import Scenario

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

#: The smallest half-width of a tip-path window, as a fraction of the wrist's length (a straight wrist's
#: commands still get a window of this size).
MIN_PATH_HALF_WIDTH = 0.1


#: Below this bending (deg) Phi is not drawn: the wrist is nearly straight and its direction means nothing.
STRAIGHT_DEG = 2.0
#: Nor below this fraction of the largest bending the scenario commands: Phi's scatter is the sideways
#: scatter (tremor, noise) over theta, so near straight, relative to the motion, it is spikes, not tracking.
STRAIGHT_FRACTION = 0.15
#: Nor where the operator's tremor would scatter Phi by more than this (deg): below theta = tremor / this.
PHI_SCATTER_DEG = 2.0


def straight_deg(theta: np.ndarray, tremor: float = 0.0) -> float:
    """The bending (deg) below which a figure of a motion commanding `theta` (rad), with a tremor of amplitude
    `tremor` (rad) across it, draws no Phi."""
    largest = STRAIGHT_FRACTION * float(np.degrees(np.max(np.abs(theta)))) if len(theta) else 0.0
    return max(STRAIGHT_DEG, largest, math.degrees(tremor / math.radians(PHI_SCATTER_DEG)))


#: A stretch of bending above STRAIGHT_DEG shorter than this (s), between stretches of a straight wrist, is a
#: blip (a wrist that shivers as it is enabled, noise about straight): its Phi would be a meaningless spike.
BLIP_S = 0.1


def _phi_deg(
    theta: np.ndarray, phi: np.ndarray, t: np.ndarray | None = None, straight: float = STRAIGHT_DEG
) -> np.ndarray:
    """Unwrapped Phi in degrees, blank where the wrist is nearly straight (theta below `straight` deg: Phi is
    undefined there, or its scatter) and, given the times `t` (s), over any blip out of straight shorter than
    BLIP_S."""
    out = np.full(len(phi), np.nan)
    valid = np.degrees(theta) >= straight
    if t is not None and valid.any():
        edges = np.flatnonzero(np.diff(np.concatenate([[0], valid.astype(np.int8), [0]])))
        for a, b in zip(edges[::2], edges[1::2]):  # each stretch [a, b) of bending
            if t[b - 1] - t[a] < BLIP_S:
                valid[a:b] = False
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


#: How each kind of trouble is drawn: (colour, hatch).
_TROUBLE_STYLE = {
    "fault": ("crimson", "//"),
    "state": ("crimson", "\\\\"),
    "watchdog": ("darkviolet", "xx"),
    "stall": ("saddlebrown", "||"),
    "feedback": ("black", "--"),
    "ended_early": ("dimgray", "\\\\"),
    "rejected": ("darkorange", ".."),
    "limits": ("red", "++"),
}


def _shade_troubles(ax: Axes, bad: list[Trouble]) -> None:
    """Hatch each trouble's span (its kind in the legend, once) and mark where it began."""
    seen = set()
    for b in bad:
        colour, hatch = _TROUBLE_STYLE.get(b.kind, ("crimson", "//"))
        label = None if b.kind in seen else f"INVALID: {b.kind.replace('_', ' ')}"
        seen.add(b.kind)
        ax.axvspan(
            b.start,
            max(b.end, b.start + 0.02),
            facecolor="none",
            edgecolor=colour,
            hatch=hatch,
            lw=0.0,
            alpha=0.5,
            label=label,
        )
        ax.axvline(b.start, color=colour, lw=1.0)


def _banner(fig: Figure, name: str, bad: list[Trouble], title: str | None = None) -> None:
    """The figure's title; for an invalid run, first and in red, that it is invalid and why."""
    if not bad:
        if title:
            fig.suptitle(title)
        return
    text = textwrap.shorten(
        f"INVALID RUN: {'; '.join(reasons(bad))}", 300, placeholder=" ... (summary.md has every reason)"
    )
    fig.suptitle("\n".join(textwrap.wrap(text, 130)), color="crimson", fontsize=10, fontweight="bold")


def _path_window(ax: Axes, points: list[np.ndarray], min_half: float) -> None:
    """Equal axes on a square window around the points, at least `min_half` (mm) each way from its centre."""
    pts = np.concatenate([p for p in points if len(p)]) if any(len(p) for p in points) else np.zeros((1, 2))
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre = (lo + hi) / 2
    half = max(float(np.max(hi - lo)) / 2 * 1.1, min_half)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal", adjustable="box")


def _reach(rec: RunRecord) -> float:
    """How far (mm) the tip moves sideways at the largest bending the scenario commands (all of it, sent or
    not), by a constant-curvature estimate over the wrist's length (at least MIN_PATH_HALF_WIDTH of it; 1 mm
    when the length is not known)."""
    length = float((rec.limits.get("geometry") or {}).get("l0", 0.0))
    if length <= 0:
        return 1.0
    planned = [c[2] for c in rec.scenario.commands()]
    theta = min(math.pi, max((abs(t) for t in [*planned, *(c[1] for c in rec.commands)]), default=0.0))
    lateral = length * (1 - math.cos(theta)) / theta if theta > 1e-9 else 0.0
    return max(lateral, MIN_PATH_HALF_WIDTH * length)


def _tracking_error(rec: RunRecord) -> tuple[float, np.ndarray, np.ndarray]:
    """(lag ms, times s, angle deg) between each measured direction and the direction commanded the run's
    best-fitting lag earlier (`metrics.tracking`'s), at every sample of the stream; the metrics leave out the
    shaded spans, the figure shows them."""
    cmd = np.array(rec.commands, dtype=float).reshape(-1, 3)
    meas = rec.of("measured_cp")
    if len(cmd) < 2 or not meas:
        return math.nan, np.zeros(0), np.zeros(0)
    lag_ms = tracking(rec)["lag_ms"]
    lag = lag_ms / 1e3 if math.isfinite(lag_ms) else 0.0
    ct = cmd[:, 0] - rec.t0
    mt = np.array([m["stamp"] for m in meas]) - rec.t0
    md = np.array([m["direction"] for m in meas], dtype=float)
    keep = (mt - lag >= ct[0]) & (mt <= ct[-1] + lag)
    mt, md = mt[keep], md[keep]
    k = np.clip(np.searchsorted(ct, mt - lag) - 1, 0, len(ct) - 1)
    cd = np.stack([np.sin(cmd[k, 1]) * np.cos(cmd[k, 2]), np.sin(cmd[k, 1]) * np.sin(cmd[k, 2]), np.cos(cmd[k, 1])], 1)
    return lag_ms, mt, np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", md, cd), -1.0, 1.0)))


def plot_run(rec: RunRecord, out: Path, also: tuple[str, ...] = ()) -> list[Path]:
    """Write tracking.png, joints.png and path.png into `out`, and each in the formats of `also` (svg, pdf)
    beside it; return their paths."""
    out.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    for name, fig in run_figures(rec).items():
        png = save_figure(fig, out / name, also=also)
        files += [png, *(png.with_suffix(f".{fmt}") for fmt in also)]
    return files


def run_figures(rec: RunRecord) -> dict[str, Figure]:
    """The figures of `plot_run`, by file name (tracking.png, joints.png, path.png), not yet saved."""
    plt = pyplot()
    bad = troubles(rec)
    cmd = np.array(rec.commands, dtype=float).reshape(-1, 3)  # none: a run stopped before its first command
    ct = cmd[:, 0] - rec.t0
    meas = rec.of("measured_cp")
    mt = np.array([m["stamp"] for m in meas]) - rec.t0
    mth = np.array([m["theta"] for m in meas])
    mph = np.array([m["phi"] for m in meas])
    sp = rec.of("setpoint_cp")
    figs: dict[str, Figure] = {}

    fig, (a1, a2, a3) = plt.subplots(3, 1, figsize=(11, 8.5), sharex=True, height_ratios=(1.0, 1.0, 0.8))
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
    planned = np.array(rec.scenario.commands(), dtype=float).reshape(-1, 4)
    straight = straight_deg(planned[:, 2], rec.scenario.operator.tremor_amplitude)
    a2.plot(ct, _phi_deg(cmd[:, 1], cmd[:, 2], straight=straight), color="tab:blue", lw=1.0, label="commanded")
    a2.plot(mt, _phi_deg(mth, mph, mt, straight), color="tab:orange", lw=1.2, ls="--", label="measured")
    rest = planned[len(cmd) :]
    if len(rest):  # the stream ended early: what it would have commanded, so the axes show what was missed
        a1.plot(rest[:, 1], np.degrees(rest[:, 2]), color="tab:gray", lw=1.0, ls=":", label="planned, never sent")
        a2.plot(
            rest[:, 1],
            _phi_deg(rest[:, 2], rest[:, 3], straight=straight),
            color="tab:gray",
            lw=1.0,
            ls=":",
            label="planned, never sent",
        )
    lag, et, err = _tracking_error(rec)
    a3.plot(et, err, color="tab:green", lw=1.0, label=f"measured vs commanded {lag:.0f} ms earlier (best lag)")
    for ax in (a1, a2, a3):
        _shade(ax, rec.scenario)
        _shade_troubles(ax, bad)
        ax.set_xlim(right=max(ax.get_xlim()[1], rec.scenario.duration))  # the part never streamed shows
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    a1.set_ylabel("theta (deg)")
    a2.set_ylabel(f"Phi (deg, unwrapped;\nnot drawn below theta {straight:.2g} deg)", fontsize=9)
    a3.set_ylabel("tracking error (deg)")
    a3.set_ylim(bottom=0.0)
    a3.set_xlabel("time (s)")
    a1.set_title(f"{rec.scenario.name}: bending angle and direction, commanded vs measured")
    _banner(fig, rec.scenario.name, bad)
    figs["tracking.png"] = fig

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
        _shade_troubles(ax, bad)
        ax.set_xlim(right=max(ax.get_xlim()[1], rec.scenario.duration))
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[0].set_title(f"{rec.scenario.name}: lead-screw displacements and their limits")
    axes[1].set_xlabel("time (s)")
    _banner(fig, rec.scenario.name, bad)
    figs["joints.png"] = fig

    fig, (top, side) = plt.subplots(1, 2, figsize=(12, 5.5))
    mp = np.array([m["position"] for m in meas]) if meas else np.zeros((0, 3))
    gp = np.array([m["position"] for m in sp]) if sp else np.zeros((0, 3))
    reach = _reach(rec)
    for ax, (i, j), title in ((top, (0, 1), "seen from above (x-y)"), (side, (0, 2), "seen from the side (x-z)")):
        if len(gp):
            ax.plot(gp[:, i], gp[:, j], color="tab:blue", lw=1.0, label="commanded (goal after saturation)")
        ax.plot(mp[:, i], mp[:, j], color="tab:orange", lw=1.2, ls="--", label="measured")
        _path_window(ax, [mp[:, [i, j]], gp[:, [i, j]]], reach)
        ax.grid(True, alpha=0.3)
        span = float(np.max(np.ptp(mp[:, [i, j]], axis=0))) if len(mp) else 0.0
        ax.set_title(f"tip path {title}; the measured tip spans {span:.2f} mm", fontsize=10)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)" if j == 1 else "z (mm)")
        ax.legend(loc="lower left", fontsize=8)
    _banner(fig, rec.scenario.name, bad, title=rec.scenario.name)
    figs["path.png"] = fig
    return figs


def plot_commanded(scenario: Scenario, path: Path) -> Path:
    """The commanded path of a scenario without running it: theta and Phi over time, and the direction from above."""
    plt = pyplot()
    c = np.array(scenario.commands())
    t, th, ph = c[:, 1], c[:, 2], c[:, 3]
    fig = plt.figure(figsize=(12, 5))
    a1 = fig.add_subplot(1, 2, 1)
    a1.plot(t, np.degrees(th), label="theta (deg)")
    straight = straight_deg(th, scenario.operator.tremor_amplitude)
    a1.plot(t, _phi_deg(th, ph, t, straight), label=f"Phi (deg, unwrapped; not drawn below theta {straight:.2g} deg)")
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
