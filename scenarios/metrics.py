"""How well a run followed its scenario, computed from what was sent and what was published (pure).

Times are the scenario's: seconds since the first streamed command, from the stamps of the
commands and of the feedback (both wall-clock on the sending side).

A run is valid only when nothing went wrong that its figures would hide (`troubles`): a FAULT, the
controller leaving ENABLED, a watchdog stop inside the stream that no declared dropout explains, a
sender's stall beyond the command timeout, commands the controller rejected, a gap in its feedback,
a stream that ended before its last command, or a joint or motion limit exceeded. `compute` says
``valid`` and the ``reasons``; the plots shade each trouble's span.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from wristctl.scenarios.scenario import Scenario, Span


@dataclass
class RunRecord:
    """Everything a run produced.

    Attributes
    ----------
    scenario : Scenario
    t0 : float
        Wall-clock stamp of the first streamed command (s).
    commands : list of (stamp, theta, phi)
        What was streamed (wall-clock stamps, rad).
    feedback : list of (name, message)
        Every feedback message received, in arrival order.
    limits : dict
        The controller's `config` answer (joint and motion limits).
    """

    scenario: Scenario
    t0: float
    commands: list[tuple[float, float, float]]
    feedback: list[tuple[str, dict[str, Any]]]
    limits: dict[str, Any]
    extra: dict[str, Any] = field(default_factory=dict)
    sent_at: list[float] = field(default_factory=list)  # when each command really went out (s from the start)
    #: the model's tip position (mm) of each command, where the tip should stand for it (tip_error)
    command_positions: list[tuple[float, float, float]] = field(default_factory=list)
    #: stamp (the feedback's clock) from which the controller's states count for the run: once it was
    #: prepared (a FAULT reset before, with --reset-faults, is the report's `fault_reset`, not the run's)
    started: float | None = None

    def stream_gaps(self, longer_than: float) -> list[tuple[float, float]]:
        """(start, length) of the gaps in what was really sent (scenario seconds), longer than `longer_than`."""
        t = self.sent_at
        return [(a, b - a) for a, b in zip(t, t[1:]) if b - a > longer_than]

    def input_gaps(self, longer_than: float) -> list[tuple[float, float]]:
        """`input_gaps` of this run's measured_js while the stream ran."""
        end = self.commands[-1][0] if self.commands else self.t0
        return input_gaps(self.of("measured_js"), longer_than, end)

    def feedback_period(self) -> float:
        """The median interval of the measured_js samples (s; 0 with fewer than two)."""
        t = np.diff(sorted(m["stamp"] for m in self.of("measured_js")))
        return float(np.median(t)) if len(t) else 0.0

    def spans(self) -> list[Span]:
        """The scenario's own spans, plus the stream's unplanned gaps (a stalled sender) and their recovery."""
        planned = self.scenario.spans()
        period = 1.0 / self.scenario.operator.rate_hz
        extra = [
            Span(a, a + w + 0.3, "stall")
            for a, w in self.stream_gaps(max(0.02, 3 * period))
            if not any(s.kind == "dropout" and s.start - 0.01 <= a <= s.end for s in planned)
        ]
        return planned + extra

    def of(self, name: str) -> list[dict[str, Any]]:
        return [m for n, m in self.feedback if n == name]


def input_gaps(
    measured_js: list[dict[str, Any]], longer_than: float, end: float = math.inf
) -> list[tuple[float, float]]:
    """(start, length) of the gaps in what the controller applied up to `end` (stamps on its clock):
    between the measured_js samples at which the `seq` of its last servo command changed, longer than
    `longer_than`. A sample's seq is of a command taken within its feedback period, so a gap the
    controller saw shows up to one feedback period shorter or longer."""
    changes: list[float] = []
    seq = None
    for m in sorted(measured_js, key=lambda m: m["stamp"]):
        if m["stamp"] > end:
            break
        if m.get("seq") is not None and m["seq"] != seq:
            seq = m["seq"]
            changes.append(m["stamp"])
    return [(a, b - a) for a, b in zip(changes, changes[1:]) if b - a > longer_than]


def _direction(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=-1)


def _excluded(t: np.ndarray, spans: list[Span]) -> np.ndarray:
    mask = np.zeros(len(t), dtype=bool)
    for s in spans:
        mask |= (t >= s.start) & (t < s.end)
    return mask


def tracking(rec: RunRecord, max_lag: float = 0.15) -> dict[str, float]:
    """Angle between measured tip and the command one lag earlier (best-fitting lag), outside excluded spans."""
    cmd = np.array(rec.commands)
    meas = rec.of("measured_cp")
    if len(cmd) < 2 or not meas:
        return {"rms_deg": math.nan, "p99_deg": math.nan, "max_deg": math.nan, "lag_ms": math.nan, "samples": 0}
    ct = cmd[:, 0] - rec.t0
    cd = _direction(cmd[:, 1], cmd[:, 2])
    mt = np.array([m["stamp"] for m in meas]) - rec.t0
    md = np.array([m["direction"] for m in meas])
    keep = (mt > ct[0] + 0.2) & (mt <= ct[-1]) & ~_excluded(mt, rec.spans())
    mt, md = mt[keep], md[keep]
    if len(mt) == 0:
        return {"rms_deg": math.nan, "p99_deg": math.nan, "max_deg": math.nan, "lag_ms": math.nan, "samples": 0}
    return best_lag_error(ct, cd, mt, md, max_lag)


def best_lag_error(
    cmd_t: np.ndarray,
    cmd_dir: np.ndarray,
    meas_t: np.ndarray,
    meas_dir: np.ndarray,
    max_lag: float = 0.15,
    step: float = 0.001,
) -> dict[str, float]:
    """The tracking error at the best-fitting lag: the angle (deg) between each measured direction and the
    direction commanded `lag` earlier (the newest command at or before it), for the lag in [0, max_lag)
    that minimises the RMS. Times in s, directions as rows of unit vectors (commands sorted by time)."""
    cmd_t, meas_t = np.asarray(cmd_t, dtype=float), np.asarray(meas_t, dtype=float)
    cmd_dir, meas_dir = np.asarray(cmd_dir, dtype=float), np.asarray(meas_dir, dtype=float)
    if len(cmd_t) == 0 or len(meas_t) == 0:
        return {"rms_deg": math.nan, "p99_deg": math.nan, "max_deg": math.nan, "lag_ms": math.nan, "samples": 0}
    best: tuple[float, float, float, float] | None = None
    for lag in np.arange(0.0, max_lag, step):
        k = np.clip(np.searchsorted(cmd_t, meas_t - lag) - 1, 0, len(cmd_t) - 1)
        err = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", meas_dir, cmd_dir[k]), -1.0, 1.0)))
        rms = float(np.sqrt(np.mean(err**2)))
        if best is None or rms < best[0]:
            best = (rms, float(err.max()), float(lag), float(np.percentile(err, 99)))
    assert best is not None
    return {
        "rms_deg": best[0],
        "p99_deg": best[3],
        "max_deg": best[1],
        "lag_ms": best[2] * 1e3,
        "samples": int(len(meas_t)),
    }


def joint_peaks(rec: RunRecord) -> dict[str, Any]:
    """Peak setpoint speed, acceleration and jerk per motor, beside the limits, and limit violations."""
    sp = rec.of("setpoint_js")
    ms = rec.of("measured_js")
    lim = rec.limits
    dl_max = np.array(lim["joint_limits"]["dl_max"])
    out: dict[str, Any] = {"dl_max": dl_max.tolist()}
    for k in ("max_velocity", "max_acceleration", "max_jerk"):
        out[k] = lim["motion_limits"][k]
    if not sp:  # no setpoints recorded: the measured positions still say whether a limit was passed
        q = np.array([m["position"] for m in ms]) if ms else np.zeros((0, 2))
        return out | {
            "peak_velocity": [0, 0],
            "peak_acceleration": [0, 0],
            "peak_jerk": [0, 0],
            "peak_position": np.abs(q).max(axis=0).tolist() if len(q) else [0.0, 0.0],
            "limit_violations": int((np.abs(q) > dl_max + 1e-9).any(axis=1).sum()),
        }
    t = np.array([m["stamp"] for m in sp])
    v = np.array([m["velocity"] for m in sp])
    a = np.array([m["acceleration"] for m in sp])
    p = np.array([m["position"] for m in sp])
    dt = np.diff(t)
    ok = dt > 1e-6
    jerk = np.abs(np.diff(a, axis=0)[ok] / dt[ok, None]) if ok.any() else np.zeros((1, 2))
    q = np.array([m["position"] for m in ms]) if ms else np.zeros((0, 2))
    tol = 1e-9
    violations = int((np.abs(p) > dl_max + tol).any(axis=1).sum() + (np.abs(q) > dl_max + tol).any(axis=1).sum())
    out.update(
        peak_velocity=np.abs(v).max(axis=0).tolist(),
        peak_acceleration=np.abs(a).max(axis=0).tolist(),
        peak_jerk=jerk.max(axis=0).tolist(),
        peak_position=np.abs(q).max(axis=0).tolist() if len(q) else [0.0, 0.0],
        limit_violations=violations,
        motion_limit_exceeded=bool(
            (np.abs(v) > np.array(out["max_velocity"]) * (1 + 1e-9)).any()
            or (np.abs(a) > np.array(out["max_acceleration"]) * (1 + 1e-9)).any()
            or (jerk > np.array(out["max_jerk"]) * 1.05).any()
        ),
    )
    return out


def model_error(rec: RunRecord) -> dict[str, Any] | None:
    """With a tracker (the twin as plant): the controller's model against the measured tip."""
    meas = [m for m in rec.of("measured_cp") if m.get("source") == "tracker" and "model_position" in m]
    if not meas:
        return None
    pos = np.linalg.norm(
        np.array([m["position"] for m in meas]) - np.array([m["model_position"] for m in meas]), axis=1
    )
    ang = np.degrees(
        np.arccos(
            np.clip(
                np.einsum(
                    "ij,ij->i", np.array([m["direction"] for m in meas]), np.array([m["model_direction"] for m in meas])
                ),
                -1,
                1,
            )
        )
    )
    return {
        "position_rms_mm": float(np.sqrt(np.mean(pos**2))),
        "position_max_mm": float(pos.max()),
        "direction_rms_deg": float(np.sqrt(np.mean(ang**2))),
        "direction_max_deg": float(ang.max()),
        "samples": len(meas),
    }


def tip_error(rec: RunRecord, settle: float = 0.25) -> dict[str, Any] | None:
    """With a tracker of the true tip (the twin plant): the tip's steady-state error, in the scenario's still
    spans (holds, dwells, `settle` s after each begins). Direction: the angle between the measured tip and
    the command at the best-fitting lag; position: the distance from the measured tip to the model's tip
    position of that command (`rec.command_positions`; omitted without them)."""
    meas = [m for m in rec.of("measured_cp") if m.get("source") == "tracker"]
    cmd = np.array(rec.commands)
    still = rec.scenario.still_spans(settle)
    if not meas or len(cmd) < 2 or not still:
        return None
    ct = cmd[:, 0] - rec.t0
    mt = np.array([m["stamp"] for m in meas]) - rec.t0
    keep = np.zeros(len(mt), dtype=bool)
    for a, b in still:
        keep |= (mt >= a) & (mt < b)
    keep &= (mt <= ct[-1]) & ~_excluded(mt, rec.spans())
    if not keep.any():
        return None
    md = np.array([m["direction"] for m in meas])[keep]
    d = best_lag_error(ct, _direction(cmd[:, 1], cmd[:, 2]), mt[keep], md)
    out: dict[str, Any] = {
        "direction_rms_deg": d["rms_deg"],
        "direction_max_deg": d["max_deg"],
        "lag_ms": d["lag_ms"],
        "samples": d["samples"],
        "settle_s": settle,
    }
    if len(rec.command_positions) == len(cmd):
        k = np.clip(np.searchsorted(ct, mt[keep] - d["lag_ms"] * 1e-3) - 1, 0, len(ct) - 1)
        pos = np.array([m["position"] for m in meas])[keep]
        err = np.linalg.norm(pos - np.array(rec.command_positions)[k], axis=1)
        out.update(position_rms_mm=float(np.sqrt(np.mean(err**2))), position_max_mm=float(err.max()))
    return out


#: A gap in the controller's measured_js longer than this during the stream means the run does not know
#: what the wrist did then (s; the feedback comes every 5 ms at its default 200 Hz).
FEEDBACK_GAP_S = 0.25
#: The key of the commands a scenario streams (the controller's errors about them carry it).
SERVO_KEY = "servo_cp"
#: A watchdog stop this long after a declared dropout ends is still that dropout's (s).
DROPOUT_SLACK_S = 0.1


#: The settling band of `step_response`: within this fraction of the step's size of the target (2 %).
SETTLING_BAND = 0.02


def step_response(rec: RunRecord, band: float = SETTLING_BAND) -> list[dict[str, Any]]:
    """Rise time (10 to 90 % of the step), settling time (into and staying within `band` of the step's
    size around the target), overshoot (% of the step, past the target along the step's great circle)
    and the final error (deg, mean over the segment's last fifth) of each step segment, from measured_cp.

    The progress of a sample is the angle it has turned from the step's start direction towards the
    target, in the plane of the great circle between them, over the step's size; a step of less than
    0.1 deg, or with fewer than 3 samples, is reported without figures (None) and says why.
    """
    from wristctl.scenarios.segments import Step

    meas = rec.of("measured_cp")
    mt = np.array([m["stamp"] for m in meas]) - rec.t0 if meas else np.zeros(0)
    md = np.array([m["direction"] for m in meas], dtype=float) if meas else np.zeros((0, 3))
    out: list[dict[str, Any]] = []
    for (t0, d0), seg in zip(rec.scenario._starts(), rec.scenario.segments):
        if not isinstance(seg, Step):
            continue
        d1 = seg.end(d0)
        size = math.acos(max(-1.0, min(1.0, float(d0 @ d1))))
        row: dict[str, Any] = {"start_s": t0, "size_deg": math.degrees(size), "band": band}
        keep = (mt >= t0) & (mt < t0 + seg.duration)
        t, d = mt[keep] - t0, md[keep]
        if size < math.radians(0.1) or len(t) < 3:
            row |= {"rise_time_s": None, "settling_time_s": None, "overshoot_pct": None, "final_error_deg": None}
            row["note"] = "step smaller than 0.1 deg" if size < math.radians(0.1) else f"{len(t)} samples"
            out.append(row)
            continue
        u = d1 - (d0 @ d1) * d0  # towards the target, perpendicular to the start direction
        u = u / np.linalg.norm(u)
        progress = np.arctan2(d @ u, d @ d0) / size
        error = np.degrees(np.arccos(np.clip(d @ d1, -1.0, 1.0)))
        t10 = t[np.argmax(progress >= 0.1)] if np.any(progress >= 0.1) else None
        t90 = t[np.argmax(progress >= 0.9)] if np.any(progress >= 0.9) else None
        outside = np.nonzero(error > band * math.degrees(size))[0]
        settled = None if len(outside) and outside[-1] == len(t) - 1 else (t[outside[-1] + 1] if len(outside) else t[0])
        tail = t >= 0.8 * seg.duration
        row |= {
            "rise_time_s": None if t10 is None or t90 is None else float(t90 - t10),
            "settling_time_s": None if settled is None else float(settled),
            "overshoot_pct": float(max(0.0, progress.max() - 1.0) * 100.0),
            "final_error_deg": float(error[tail].mean()) if tail.any() else float(error[-1]),
        }
        out.append(row)
    return out


def segment_errors(rec: RunRecord, lag_ms: float) -> list[dict[str, Any]]:
    """The tracking error of each segment: the angle (deg) between each measured direction and the direction
    commanded `lag_ms` earlier (the run's best-fitting lag, as `tracking` finds it), over the segment's
    samples that `tracking` counts (outside the settling, saturated and dropout spans, after the stream's
    first 0.2 s and up to its last command), as RMS and max: together they are the run's tracking error.

    A segment with no sample left says how many it had and why none counts (figures None).
    """
    from wristctl.scenarios.segments import KINDS

    names = {cls: name for name, cls in KINDS.items()}
    cmd = np.array(rec.commands, dtype=float).reshape(-1, 3)
    meas = rec.of("measured_cp")
    mt = np.array([m["stamp"] for m in meas]) - rec.t0 if meas else np.zeros(0)
    md = np.array([m["direction"] for m in meas], dtype=float) if meas else np.zeros((0, 3))
    lag = (lag_ms if math.isfinite(lag_ms) else 0.0) / 1e3
    excluded = _excluded(mt, rec.spans())
    ct = cmd[:, 0] - rec.t0
    cd = _direction(cmd[:, 1], cmd[:, 2])
    out: list[dict[str, Any]] = []
    for i, ((t0, _d0), seg) in enumerate(zip(rec.scenario._starts(), rec.scenario.segments)):
        row: dict[str, Any] = {"index": i + 1, "type": names.get(type(seg), type(seg).__name__.lower())}
        row |= {"start_s": t0, "end_s": t0 + seg.duration}
        inside = (mt >= t0) & (mt < t0 + seg.duration)
        # the samples `tracking` counts, so that the segments' errors together are the run's
        keep = inside & ~excluded & (mt > ct[0] + 0.2) & (mt <= ct[-1]) if len(ct) >= 2 else np.zeros_like(inside)
        row["samples"] = int(keep.sum())
        if not keep.any():
            row |= {"rms_deg": None, "max_deg": None}
            row["note"] = (
                "fewer than two commands were sent"
                if len(ct) < 2
                else f"{int(inside.sum())} samples, each left out of the metrics (a settling, saturated or "
                "dropout span, the stream's first 0.2 s or after its end)"
                if inside.any()
                else "no measured sample"
            )
            out.append(row)
            continue
        k = np.clip(np.searchsorted(ct, mt[keep] - lag) - 1, 0, len(ct) - 1)
        err = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", md[keep], cd[k]), -1.0, 1.0)))
        row |= {"rms_deg": float(np.sqrt(np.mean(err**2))), "max_deg": float(err.max())}
        out.append(row)
    return out


@dataclass(frozen=True)
class Trouble:
    """Something that makes a run invalid: its span (scenario seconds), kind, and what happened, in words."""

    start: float
    end: float
    kind: str  # fault, state, watchdog, stall, rejected, feedback, ended_early, limits
    reason: str

    def as_dict(self) -> dict[str, Any]:
        return {"start": self.start, "end": self.end, "kind": self.kind, "reason": self.reason}


def _is_watchdog(e: dict[str, Any]) -> bool:
    return str(e.get("message", "")).startswith("watchdog")


def _when(t: float) -> str:
    return f"{t:.2f} s" if t >= 0 else f"{t:.2f} s (before the stream)"


def troubles(rec: RunRecord) -> list[Trouble]:
    """Everything that makes this run invalid, in the order it happened (empty: a valid run)."""
    out: list[Trouble] = []
    t0 = rec.t0
    end = (rec.commands[-1][0] if rec.commands else t0) - t0  # the last command (scenario seconds)
    tail = max([end] + [m["stamp"] - t0 for n, m in rec.feedback if n == "measured_js"])
    since = -math.inf if rec.started is None else rec.started - t0
    timeout = float(rec.limits.get("command_timeout_s", 0.05))
    planned = [s for s in rec.scenario.spans() if s.kind == "dropout"]

    # the controller's states: a FAULT, or any state but ENABLED, from the start of the run to its last message
    states = [(m["stamp"] - t0, m) for m in rec.of("operating_state") if m["stamp"] - t0 >= since]
    k = 0
    while k < len(states):
        t, m = states[k]
        if m["state"] == "ENABLED":
            k += 1
            continue
        j = k
        causes: list[str] = []
        while j < len(states) and states[j][1]["state"] == m["state"]:
            cause = states[j][1].get("fault")
            if cause and cause not in causes:
                causes.append(cause)
            j += 1
        stop = states[j][0] if j < len(states) else tail
        if m["state"] == "FAULT":
            out.append(Trouble(t, stop, "fault", f"FAULT at {_when(t)}: {'; then '.join(causes) or 'no cause given'}"))
        else:
            out.append(Trouble(t, stop, "state", f"the controller was {m['state']} at {_when(t)}, not ENABLED"))
        k = j

    errors = [(e["stamp"] - t0, e) for e in rec.of("error") if e["stamp"] - t0 >= since]

    def declared(t: float) -> bool:  # within a declared dropout of the stream (or just after it)
        return any(s.start - 0.01 <= t <= s.end + DROPOUT_SLACK_S for s in planned)

    for t, e in errors:
        if _is_watchdog(e) and t <= end + 1e-9 and not declared(t):
            out.append(Trouble(t - timeout, t, "watchdog", f"watchdog stop at {_when(t)}: {e['message']}"))
    # the stream's own commands that the controller refused (another client's refused command is not the run's)
    rejected = [
        (t, e)
        for t, e in errors
        if str(e.get("key", "")).endswith(f"/{SERVO_KEY}") and " rejected" in str(e.get("message", ""))
    ]
    if rejected:
        first = rejected[0]
        out.append(
            Trouble(
                first[0],
                rejected[-1][0],
                "rejected",
                f"{len(rejected)} command(s) rejected by the controller from {_when(first[0])} "
                f"(first: {first[1]['message']})",
            )
        )
    for a, w in rec.stream_gaps(timeout + 0.015):
        if not declared(a):
            out.append(
                Trouble(
                    a,
                    a + w,
                    "stall",
                    f"a gap of {w * 1e3:.0f} ms in the stream sent at {_when(a)} (beyond the "
                    f"command timeout {timeout * 1e3:.0f} ms)",
                )
            )

    js = sorted(m["stamp"] - t0 for m in rec.of("measured_js"))
    inside = [t for t in js if 0.0 <= t <= end]
    marks = [0.0, *inside, end]
    for a, b in zip(marks, marks[1:]):
        if b - a > FEEDBACK_GAP_S:
            out.append(
                Trouble(
                    a,
                    b,
                    "feedback",
                    f"no measured_js for {b - a:.2f} s from {_when(a)}: what the wrist did then is not known",
                )
            )
    if "feedback_lost" in rec.extra:
        out.append(Trouble(end, tail, "feedback", str(rec.extra["feedback_lost"])))

    planned_n = rec.extra.get("commands_planned")
    if "ended_early" in rec.extra or (isinstance(planned_n, int) and len(rec.commands) < planned_n):
        why = rec.extra.get("ended_early") or f"{len(rec.commands)} of {planned_n} commands sent"
        out.append(Trouble(end, rec.scenario.duration, "ended_early", f"ended early: {why}"))

    peaks = joint_peaks(rec)
    if peaks.get("limit_violations"):
        out.append(Trouble(0.0, end, "limits", f"{peaks['limit_violations']} sample(s) beyond the joint limits"))
    if peaks.get("motion_limit_exceeded"):
        out.append(Trouble(0.0, end, "limits", "the setpoint exceeded the motion limits"))
    if not rec.of("measured_cp"):
        out.append(Trouble(0.0, end, "feedback", "no measured_cp received: nothing to judge the run by"))
    # the cause first: a FAULT or a lost state before what followed from it (rejections, the stream's end)
    return sorted(out, key=lambda x: (_PRIORITY.index(x.kind), x.start))


_PRIORITY = ("fault", "state", "watchdog", "stall", "feedback", "ended_early", "rejected", "limits")


def reasons(bad: list[Trouble]) -> list[str]:
    """Why a run is invalid, in words: one line per kind of trouble, in `troubles`' order (a kind that happened
    many times: its first, and how many more until when)."""
    out: list[str] = []
    for kind in dict.fromkeys(b.kind for b in bad):
        same = [b for b in bad if b.kind == kind]
        if kind in ("fault", "state", "limits") or len(same) == 1:  # each its own line: few, and each different
            out += [b.reason for b in same]
        else:
            out.append(f"{same[0].reason} (and {len(same) - 1} more like it, the last at {_when(same[-1].start)})")
    return out


def compute(rec: RunRecord) -> dict[str, Any]:
    """All metrics of a run, as a JSON-ready dict."""
    errors = rec.of("error")
    spc = rec.of("setpoint_cp")
    sat_t = 0.0
    for a, b in zip(spc, spc[1:]):
        if a.get("saturated"):
            sat_t += max(0.0, b["stamp"] - a["stamp"])
    stats = rec.of("stats")
    states = rec.of("operating_state")
    end = rec.commands[-1][0] if rec.commands else rec.t0
    timeout = float(rec.limits.get("command_timeout_s", 0.05))
    bad = troubles(rec)
    track = tracking(rec)
    return {
        "scenario": rec.scenario.name,
        # first: whether the figures below describe a run that went as it should, and if not, why
        "valid": not bad,
        "reasons": reasons(bad),
        "invalid_spans": [t.as_dict() for t in bad],
        "description": rec.scenario.description,
        "duration_s": rec.scenario.duration,
        "commands_sent": len(rec.commands),
        "tracking": track,
        "segments": segment_errors(rec, track["lag_ms"]),
        "model_error": model_error(rec),
        "tip_error": tip_error(rec),
        "steps": step_response(rec),
        "joints": joint_peaks(rec),
        "time_saturated_s": sat_t,
        "saturation_reported": any("beyond reach" in e["message"] for e in errors),
        # the stop that follows the end of every stream is not counted: only gaps inside it
        "watchdog_events": sum(_is_watchdog(e) and e["stamp"] <= end for e in errors),
        # gaps the stream really had: certain to trip the watchdog, or close enough to it that they may
        "stream_gaps": {
            "over_timeout": len(rec.stream_gaps(timeout + 0.015)),
            "near_timeout": len(rec.stream_gaps(timeout - 0.015)) - len(rec.stream_gaps(timeout + 0.015)),
        },
        # gaps the controller saw in the commands it applied: each watchdog event in the stream is one of
        # them (its feedback samples the seq once per period, so a gap of the timeout shows as one period less)
        "input_gaps_over_timeout": len(rec.input_gaps(timeout - rec.feedback_period() - 1e-9)),
        "stopped_after_stream": any(_is_watchdog(e) and e["stamp"] > end for e in errors),
        # each message counted once, under its name: the watchdog's are watchdog_events (in the stream) and
        # stopped_after_stream (the stop at its end); `errors` are all the others
        "errors": sum(not _is_watchdog(e) for e in errors),
        "error_messages_total": len(errors),
        "error_messages": sorted({e["message"] for e in errors})[:20],
        "faults": sorted({s["fault"] for s in states if s.get("fault")}),
        "loop": stats[-1] if stats else {},
        **rec.extra,
    }


def summary_markdown(m: dict[str, Any]) -> str:
    """A short Markdown summary of the metrics."""
    tr, j, loop = m["tracking"], m["joints"], m["loop"]
    rows = [
        ("tracking error RMS / p99 / max (deg)", f"{tr['rms_deg']:.3f} / {tr['p99_deg']:.3f} / {tr['max_deg']:.3f}"),
        ("lag (ms)", f"{tr['lag_ms']:.0f}"),
        (
            "peak joint speed (mm/s)",
            f"{j['peak_velocity'][0]:.2f}, {j['peak_velocity'][1]:.2f} (limit {j['max_velocity'][0]:g})",
        ),
        (
            "peak acceleration (mm/s^2)",
            f"{j['peak_acceleration'][0]:.0f}, {j['peak_acceleration'][1]:.0f} (limit {j['max_acceleration'][0]:g})",
        ),
        ("peak jerk (mm/s^3)", f"{j['peak_jerk'][0]:.0f}, {j['peak_jerk'][1]:.0f} (limit {j['max_jerk'][0]:g})"),
        ("limit violations", str(j["limit_violations"])),
        ("time saturated (s)", f"{m['time_saturated_s']:.2f}"),
        ("watchdog stops in the stream", str(m["watchdog_events"])),
        ("watchdog stop after the stream", "yes" if m["stopped_after_stream"] else "no"),
        ("other error messages", str(m["errors"])),
        ("loop rate (Hz), late ticks", f"{loop.get('rate_hz', float('nan')):.1f}, {loop.get('late_ticks', '-')}"),
    ]
    for i, st in enumerate(m.get("steps") or []):
        figures = [
            ("rise", st.get("rise_time_s"), "{:.3f} s"),
            (f"settling ({st.get('band', SETTLING_BAND) * 100:g} %)", st.get("settling_time_s"), "{:.3f} s"),
            ("overshoot", st.get("overshoot_pct"), "{:.1f} %"),
            ("final error", st.get("final_error_deg"), "{:.3f} deg"),
        ]
        text = ", ".join(f"{k} " + ("-" if v is None else f.format(v)) for k, v, f in figures)
        rows.append((f"step {i + 1} ({st['size_deg']:.1f} deg at {st['start_s']:.2f} s)", text))
    for sg in m.get("segments") or []:
        text = (
            f"RMS {sg['rms_deg']:.3f}, max {sg['max_deg']:.3f} ({sg['samples']} samples)"
            if sg.get("rms_deg") is not None
            else f"- ({sg.get('note', 'no samples')})"
        )
        span = f"{sg['start_s']:.2f} to {sg['end_s']:.2f} s"
        rows.append((f"segment {sg['index']} ({sg['type']}, {span}): tracking error (deg)", text))
    me = m.get("model_error")
    if me:
        rows.append(
            (
                "model error against the tracker: position RMS / max (mm)",
                f"{me['position_rms_mm']:.3f} / {me['position_max_mm']:.3f}",
            )
        )
        rows.append(
            (
                "model error against the tracker: direction RMS / max (deg)",
                f"{me['direction_rms_deg']:.2f} / {me['direction_max_deg']:.2f}",
            )
        )
    te, ol = m.get("tip_error"), (m.get("open_loop") or {}).get("tip_error")
    if te:
        fb = m.get("tip_feedback") or {}
        mode = "closed loop (tip feedback)" if fb.get("enabled") else "open loop"
        pos = f", position RMS {te['position_rms_mm']:.3f} mm" if "position_rms_mm" in te else ""
        rows.append((f"true tip, steady state, {mode}", f"direction RMS {te['direction_rms_deg']:.3f} deg{pos}"))
        if ol:
            pos = f", position RMS {ol['position_rms_mm']:.3f} mm" if "position_rms_mm" in ol else ""
            rows.append(("true tip, steady state, open loop", f"direction RMS {ol['direction_rms_deg']:.3f} deg{pos}"))
    lines = [f"# {m['scenario']}", ""]
    if not m.get("valid", True):  # said first: the figures below are of a run that did not go as it should
        lines += ["**INVALID RUN**: the figures below do not describe the scenario as it should have run.", ""]
        lines += [f"- {r}" for r in m.get("reasons", [])] + [""]
    reset = m.get("fault_reset")
    if reset:
        lines += [f"A FAULT was reset before this run (--reset-faults): {reset['fault']}", ""]
    lines += [m["description"], "", "| metric | value |", "|---|---|"]
    lines += [f"| {a} | {b} |" for a, b in rows]
    return "\n".join(lines) + "\n"
