"""Identification of the coefficient tables v(dl_c, psi) and k(dl_c, psi) from measured tip poses.

Each sample (motor displacements and the tip's bending angle and position, from the twin or from a
tracker) gives v directly from the bending law, v = 4 theta / (l0 - dl_c)^2, and k as the value
whose disk centre in the bending plane (the model's own geometry, `disk_centre_function`) lies
nearest the measured one. Samples are taken on rows of constant psi; the result is written as a
coefficient file in the form of wrist.toml's [coefficients], which `coefficients_file` points to.
"""

from __future__ import annotations

import csv
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from wristctl.config import CoefficientTables, WristConfig
from wristctl.kinematics.errors import KinematicsError
from wristctl.kinematics.profiles import disk_centre_function


def grid(rows: int, columns: int, dl_max: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """psi rows in [0, pi/4] and dl_c columns in [0.5, dl_max] (the paper's grid is 3 x 6)."""
    if rows < 2 or columns < 5:
        raise KinematicsError(f"identification needs at least 2 rows and 5 columns, got {rows} x {columns}")
    return np.linspace(0.0, math.pi / 4, rows), np.linspace(0.5, dl_max, columns)


def samples_from_twin(twin: Any, psi: np.ndarray, dl: np.ndarray) -> list[dict[str, float]]:
    """The twin's tip at every grid point: q, theta (rad), position (mm)."""
    out = []
    for p in psi:
        for d in dl:
            q = (d, d * math.tan(p))
            pose = twin.solve(q).pose
            out.append(
                {
                    "dl1": q[0],
                    "dl2": q[1],
                    "theta": pose.theta,
                    "x": pose.position[0],
                    "y": pose.position[1],
                    "z": pose.position[2],
                }
            )
    return out


def samples_from_csv(path: Path | str) -> list[dict[str, float]]:
    """Samples from a CSV with columns dl1, dl2 (mm), theta_deg, x, y, z (mm) (e.g. from a tracker)."""
    rows = []
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        need = {"dl1", "dl2", "theta_deg", "x", "y", "z"}
        if reader.fieldnames is None or not need <= set(reader.fieldnames):
            raise KinematicsError(f"{path}: needs columns {sorted(need)}, has {reader.fieldnames}")
        for i, r in enumerate(reader, start=2):
            try:
                vals = {k: float(r[k]) for k in need}
            except ValueError:
                raise KinematicsError(f"{path}: line {i}: not a number in {r}") from None
            if not all(math.isfinite(v) for v in vals.values()):
                raise KinematicsError(f"{path}: line {i}: non-finite value in {r}")
            vals["theta"] = math.radians(vals.pop("theta_deg"))
            rows.append(vals)
    if not rows:
        raise KinematicsError(f"{path}: no samples")
    return rows


def fit_sample(s: dict[str, float], wrist: WristConfig, centre: ca.Function) -> tuple[float, float, float, float]:
    """(psi, dl_c, v, k) of one sample."""
    l0 = wrist.geometry.l0
    d = max(abs(s["dl1"]), abs(s["dl2"]))
    psi = math.atan2(min(abs(s["dl1"]), abs(s["dl2"])), d)
    phi = math.atan2(s["dl2"], s["dl1"])
    theta = s["theta"]
    v = 4.0 * theta / (l0 - d) ** 2
    rho_m = s["x"] * math.cos(phi) + s["y"] * math.sin(phi)
    z_m = s["z"]

    def miss(logk: float) -> float:
        c = math.exp(-2.0 * logk)
        rho, z, _ = centre(theta, c, d, psi)
        return (float(rho) - rho_m) ** 2 + (float(z) - z_m) ** 2

    lo, hi = math.log(0.5), math.log(100.0)  # golden-section search over log k
    g = (math.sqrt(5) - 1) / 2
    a, b = hi - g * (hi - lo), lo + g * (hi - lo)
    fa, fb = miss(a), miss(b)
    for _ in range(80):
        if fa < fb:
            hi, b, fb = b, a, fa
            a = hi - g * (hi - lo)
            fa = miss(a)
        else:
            lo, a, fa = a, b, fb
            b = lo + g * (hi - lo)
            fb = miss(b)
    return psi, d, v, math.exp((lo + hi) / 2)


def identify(
    samples: list[dict[str, float]], wrist: WristConfig, rows: np.ndarray, columns: np.ndarray
) -> CoefficientTables:
    """Tables of v and k on the grid (rows psi, columns dl_c) from samples taken on it."""
    centre = disk_centre_function(wrist.geometry)
    V = np.full((len(rows), len(columns)), np.nan)
    K = np.full_like(V, np.nan)
    for s in samples:
        psi, d, v, k = fit_sample(s, wrist, centre)
        i = int(np.argmin(np.abs(rows - psi)))
        j = int(np.argmin(np.abs(columns - d)))
        if abs(rows[i] - psi) < 1e-6 and abs(columns[j] - d) < 1e-6:
            V[i, j], K[i, j] = v, k
    if np.isnan(V).any():
        i, j = np.argwhere(np.isnan(V))[0]
        raise KinematicsError(f"no sample at psi = {math.degrees(rows[i]):.2f} deg, dl_c = {columns[j]:.3f} mm")
    base = wrist.coefficients
    return replace(
        base,
        psi=tuple(rows),
        dl_c=tuple(columns),
        v=tuple(map(tuple, V)),
        k=tuple(map(tuple, K)),
        v_degree=min(base.v_degree, len(columns) - 1),
        k_degree=min(base.k_degree, len(columns) - 1),
    )


def write_coefficients(tables: CoefficientTables, path: Path | str, note: str) -> Path:
    """A coefficient file in the form of wrist.toml's [coefficients] (point `coefficients_file` at it)."""
    ratios = ", ".join(repr(math.tan(p)) for p in tables.psi)

    def mat(m: tuple[tuple[float, ...], ...]) -> str:
        return "[\n" + "".join("    [" + ", ".join(f"{x:.6g}" for x in row) + "],\n" for row in m) + "]"

    text = (
        f"# {note}\n[coefficients]\ndl2_over_dl1 = [{ratios}]\n"
        f"dl_c = [{', '.join(f'{d:.6g}' for d in tables.dl_c)}]\n"
        f"v = {mat(tables.v)}\nk = {mat(tables.k)}\n"
        f"v_degree = {tables.v_degree}\nk_degree = {tables.k_degree}\nblend_below = {tables.blend_below!r}\n"
    )
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    return out


def model_errors(model: Any, samples: list[dict[str, float]]) -> dict[str, Any]:
    """Tip position error (mm) of a model against the samples."""
    Q = np.array([[s["dl1"], s["dl2"]] for s in samples])
    P = np.array([[s["x"], s["y"], s["z"]] for s in samples])
    err = np.linalg.norm(np.asarray(model.forward_many(Q).position) - P, axis=1)
    return {"max_mm": float(err.max()), "rms_mm": float(np.sqrt(np.mean(err**2)))}
