"""The fitted model: a smooth series calibrated over the whole joint square, D4-symmetric by construction.

The model has no mechanics in it. It maps q = (dl1, dl2) to the tip by three tensor Chebyshev
series in x = q / L (L the half-width of the fitted square, 3 mm):

- the bending vector b = theta (cos phi, sin phi): b_x(q1, q2) = sum c_ij T_i(x1) T_j(x2) over
  odd i and even j, and b_y(q1, q2) = b_x(q2, q1);
- the disk centre p: p_x likewise (odd in q1, even in q2), p_y(q1, q2) = p_x(q2, q1), and p_z
  a series over even i and j with c_ij = c_ji.

These parities are the symmetry of the four-wire layout (the dihedral group D4 of the square:
swapping the motors mirrors the wrist about the diagonal, reversing one motor mirrors it about
an axis), so every term respects it and the model is exactly symmetric whatever the
coefficients. The tip rotation is the turn by |b| about (-b_y, b_x, 0) (Rodrigues, smooth at
b = 0), i.e. Rz(phi) Ry(theta) Rz(-phi); the tool point is p + h R e_z.

The coefficients are fitted by linear least squares to tip poses, from the Cosserat twin or from
a tracker (`fit`, `wristctl kin identify --model fitted`), and kept in a JSON file
(`FittedCoefficients.write` / `load`).

Inverse kinematics, in CasADi like the other models: the desired direction phi is reduced by the
symmetry to [0, 45] degrees; there, the boundary of the square q1 = dl_max is searched (Newton,
1-D) for the point bending along phi, which gives theta_max(phi); a reachable theta is then solved
by Newton's method on b(q) = theta (cos phi, sin phi) (2-D, clamped to the square), an
unreachable one saturates at the boundary point, along the same phi, and says so. The solution
is mapped back by the same symmetry. The plain path solves both equations with CasADi's Newton
rootfinder instead of the unrolled, clamped iteration of the fast path.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from wristctl.config import DEFAULT_DIR, WristConfig
from wristctl.kinematics import native
from wristctl.kinematics import twin as twin_module
from wristctl.kinematics.errors import KinematicsError
from wristctl.kinematics.model import _CSE, WristModel
from wristctl.kinematics.registry import register_model

SX = ca.SX
MX = ca.MX

FORMAT = "wristctl-fitted-1"
#: The coefficient file shipped with wristctl, fitted to the twin of the default geometry.
SHIPPED = DEFAULT_DIR / "fitted-twin.json"
#: Newton steps of the unrolled IK: on the boundary (1-D) and inside (2-D). From the guesses below
#: both reach machine precision in 4-5 steps over the workspace (the tests check 1e-12).
BOUNDARY_NEWTON_STEPS = 5
INTERIOR_NEWTON_STEPS = 6
_HALF_PI = math.pi / 2.0
_QUARTER_PI = math.pi / 4.0
_SMALL = 1e-8


# ------------------------------------------------------------------ series
@dataclass(frozen=True)
class Series:
    """f(x1, x2) = sum_k c[k] T_i[k](x1) T_j[k](x2), Chebyshev polynomials of the first kind."""

    i: np.ndarray
    j: np.ndarray
    c: np.ndarray

    @property
    def degree(self) -> int:
        return int(max(self.i.max(initial=0), self.j.max(initial=0)))

    def numpy(self, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
        """Evaluate on arrays of x = q / L."""
        n = self.degree
        A = np.polynomial.chebyshev.chebvander(np.asarray(x1, dtype=float), n)
        B = np.polynomial.chebyshev.chebvander(np.asarray(x2, dtype=float), n)
        out: np.ndarray = np.einsum("nk,nk,k->n", A[:, self.i], B[:, self.j], self.c)
        return out

    def casadi(self, ta: list[Any], tb: list[Any]) -> Any:
        """Evaluate on CasADi expressions given T_0..T_n of x1 (ta) and of x2 (tb): grouped by i."""
        total: Any = 0.0
        for i in sorted(set(self.i.tolist())):
            sel = self.i == i
            inner: Any = 0.0
            for j, c in zip(self.j[sel].tolist(), self.c[sel].tolist()):
                inner = inner + float(c) * tb[j]
            total = total + ta[i] * inner
        return total

    def to_json(self) -> list[list[float]]:
        return [[int(a), int(b), float(c)] for a, b, c in zip(self.i, self.j, self.c)]


def _chebyshev_casadi(x: Any, n: int) -> list[Any]:
    t: list[Any] = [1.0 + 0.0 * x, x]
    while len(t) <= n:
        t.append(2.0 * x * t[-1] - t[-2])
    return t[: n + 1]


def odd_even_terms(degree: int) -> tuple[np.ndarray, np.ndarray]:
    """(i, j) with i odd, j even, both <= degree: the terms of b_x and p_x."""
    pairs = [(i, j) for i in range(1, degree + 1, 2) for j in range(0, degree + 1, 2)]
    return np.array([p[0] for p in pairs], dtype=int), np.array([p[1] for p in pairs], dtype=int)


def even_pairs(degree: int) -> list[tuple[int, int]]:
    """(i, j) with i <= j, both even, <= degree: the independent terms of p_z."""
    return [(i, j) for i in range(0, degree + 1, 2) for j in range(i, degree + 1, 2)]


# ------------------------------------------------------------ coefficients
@dataclass(frozen=True)
class FittedCoefficients:
    """The fitted model's coefficients and where they came from.

    Attributes
    ----------
    half_width : float
        L (mm): the series are in x = q / L; the model is valid on |q_i| <= L.
    geometry : dict
        l0, r and wire_diameter (mm) of the wrist they were fitted to (checked when loaded).
    bending, position_xy, position_z : Series
        b_x, p_x and p_z (see the module docstring); b in rad, p in mm.
    info : dict
        The source, the number of samples, the residuals of the fit.
    """

    half_width: float
    geometry: dict[str, float]
    bending: Series
    position_xy: Series
    position_z: Series
    info: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "model": "fitted",
            "half_width_mm": self.half_width,
            "geometry": self.geometry,
            "info": self.info,
            "series": "terms [i, j, c]: c T_i(dl1 / L) T_j(dl2 / L); b_y and p_y are b_x and p_x with dl1 and dl2 swapped",
            "bending_x_rad": self.bending.to_json(),
            "position_x_mm": self.position_xy.to_json(),
            "position_z_mm": self.position_z.to_json(),
        }

    def write(self, path: Path | str) -> Path:
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(self.to_json(), indent=1) + "\n")
        return out

    @classmethod
    def load(cls, path: Path | str) -> FittedCoefficients:
        """Read and validate a coefficient file; KinematicsError naming the file and the key."""
        p = Path(path)
        try:
            data = json.loads(p.read_text())
        except OSError as e:
            raise KinematicsError(f"{p}: cannot read the fitted model's coefficients ({e.strerror})") from None
        except json.JSONDecodeError as e:
            raise KinematicsError(f"{p}: not JSON: {e}") from None
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise KinematicsError(
                f"{p}: format: expected {FORMAT!r}, got {data.get('format') if isinstance(data, dict) else data!r}"
            )

        def number(key: str, d: dict[str, Any], where: str) -> float:
            v = d.get(key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise KinematicsError(f"{p}: {where}{key}: must be a positive number, got {v!r}")
            return float(v)

        def series(key: str, parity: str) -> Series:
            rows = data.get(key)
            if not isinstance(rows, list) or not rows:
                raise KinematicsError(f"{p}: {key}: must be a non-empty list of [i, j, c]")
            out = []
            for n, r in enumerate(rows):
                ok = (
                    isinstance(r, list)
                    and len(r) == 3
                    and all(isinstance(x, int) and not isinstance(x, bool) and 0 <= x <= 64 for x in r[:2])
                    and isinstance(r[2], (int, float))
                    and not isinstance(r[2], bool)
                    and math.isfinite(r[2])
                )
                if not ok:
                    raise KinematicsError(
                        f"{p}: {key}[{n}]: must be [i, j, c] with 0 <= i, j <= 64 and c finite, got {r!r}"
                    )
                i, j = r[0], r[1]
                good = (i % 2 == 1 and j % 2 == 0) if parity == "odd-even" else (i % 2 == 0 and j % 2 == 0)
                if not good:
                    raise KinematicsError(
                        f"{p}: {key}[{n}]: T_{i} T_{j} breaks the wrist's symmetry (needs i {'odd' if parity == 'odd-even' else 'even'}, j even)"
                    )
                out.append(r)
            s = Series(
                np.array([r[0] for r in out]), np.array([r[1] for r in out]), np.array([float(r[2]) for r in out])
            )
            if parity == "even-even":
                terms = {(int(a), int(b)): float(c) for a, b, c in zip(s.i, s.j, s.c)}
                for (a, b), c in terms.items():
                    if terms.get((b, a)) != c:
                        raise KinematicsError(
                            f"{p}: {key}: the term T_{a} T_{b} needs T_{b} T_{a} with the same coefficient (p_z is symmetric in dl1, dl2)"
                        )
            return s

        geo = data.get("geometry")
        if not isinstance(geo, dict):
            raise KinematicsError(f"{p}: geometry: must be a table with l0, r and wire_diameter")
        geometry = {k: number(k, geo, "geometry.") for k in ("l0", "r", "wire_diameter")}
        info = data.get("info", {})
        return cls(
            half_width=number("half_width_mm", data, ""),
            geometry=geometry,
            bending=series("bending_x_rad", "odd-even"),
            position_xy=series("position_x_mm", "odd-even"),
            position_z=series("position_z_mm", "even-even"),
            info=info if isinstance(info, dict) else {},
        )

    def evaluate(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(b, p) at Q (N, 2) mm, in numpy: bending vectors (N, 2) rad and disk centres (N, 3) mm."""
        Q = np.asarray(Q, dtype=float)
        x1, x2 = Q[:, 0] / self.half_width, Q[:, 1] / self.half_width
        b = np.stack([self.bending.numpy(x1, x2), self.bending.numpy(x2, x1)], axis=1)
        p = np.stack(
            [self.position_xy.numpy(x1, x2), self.position_xy.numpy(x2, x1), self.position_z.numpy(x1, x2)], axis=1
        )
        return b, p


def load_fitted(wrist: WristConfig) -> FittedCoefficients:
    """The coefficients `wrist` names (or the shipped ones), checked against its geometry and limits."""
    path = wrist.fitted_coefficients or SHIPPED
    coeffs = FittedCoefficients.load(path)
    g = wrist.geometry
    for key, value in (("l0", g.l0), ("r", g.r), ("wire_diameter", g.wire_diameter)):
        if abs(coeffs.geometry[key] - value) > 1e-9 * max(1.0, abs(value)):
            raise KinematicsError(
                f"{path}: fitted to a wrist with {key} = {coeffs.geometry[key]!r} mm, but wrist.toml says {value!r} mm: "
                "fit it again with `wristctl kin identify --model fitted`"
            )
    lim = wrist.limits.dl_max
    if abs(lim[0] - lim[1]) > 1e-12:
        raise KinematicsError(
            f"the fitted model needs equal joint limits (a square, as the wrist's symmetry), got dl_max = {list(lim)}"
        )
    if lim[0] > coeffs.half_width + 1e-12:
        raise KinematicsError(
            f"{path}: fitted on |dl| <= {coeffs.half_width!r} mm, but the joint limits are +/-{lim[0]!r} mm"
        )
    return coeffs


# ----------------------------------------------------------------- samples
def bending_vectors(direction: np.ndarray) -> np.ndarray:
    """b = theta (cos phi, sin phi) of unit tip directions (N, 3), shape (N, 2) rad."""
    d = np.asarray(direction, dtype=float)
    rxy = np.hypot(d[:, 0], d[:, 1])
    theta = np.arctan2(rxy, d[:, 2])
    safe = np.where(rxy > 0, rxy, 1.0)
    return np.stack([theta * d[:, 0] / safe, theta * d[:, 1] / safe], axis=1)


def directions(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Unit tip directions (N, 3) of bending angles theta and directions phi (rad)."""
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=1)


@dataclass(frozen=True)
class Samples:
    """Measured tips: q (N, 2) mm, tool positions (N, 3) mm, unit tip directions (N, 3)."""

    q: np.ndarray
    position: np.ndarray
    direction: np.ndarray
    source: str = ""

    def __len__(self) -> int:
        return int(self.q.shape[0])


def chebyshev_nodes(n: int, half_width: float) -> np.ndarray:
    """n Chebyshev-Gauss nodes on (-L, L), increasing: dense near the limits, never on them or at 0 for even n."""
    return half_width * np.cos((2 * np.arange(n) + 1) * np.pi / (2 * n))[::-1]


def serpentine(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The grid a x b in boustrophedon order (each point next to the last)."""
    return np.array([[x, y] for i, x in enumerate(a) for y in (b if i % 2 == 0 else b[::-1])])


def twin_on_grid(twin: Any, Q: np.ndarray, cache: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The twin's tool position (N, 3) and tip direction (N, 3) at Q (N, 2).

    The twin is D4-symmetric (its tests check it to 1e-8 mm), so it is solved only at the
    distinct points 0 <= |q2| <= |q1| and each point takes the mirror image of its representative.
    The result is kept in the cache folder (`native.cache_dir()`), keyed by the twin's source, its
    parameters, the geometry and the points.
    """
    Q = np.asarray(Q, dtype=float)
    a, b = np.abs(Q[:, 0]), np.abs(Q[:, 1])
    swap = b > a
    reps = np.round(np.stack([np.maximum(a, b), np.minimum(a, b)], axis=1), 12)
    uniq, inverse = np.unique(reps, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    key = hashlib.sha256()
    key.update(Path(twin_module.__file__).read_bytes())
    key.update(repr((twin.config.geometry, twin.config.limits, twin.params)).encode())
    key.update(np.ascontiguousarray(uniq).tobytes())
    path = native.cache_dir() / f"twin-grid-{key.hexdigest()[:16]}.npz"
    data = None
    if cache and path.exists():
        try:
            with np.load(path) as f:
                data = (f["position"], f["direction"])
        except (OSError, ValueError, KeyError):
            data = None
    if data is None:
        order = np.lexsort((uniq[:, 1], uniq[:, 0]))
        pos = np.zeros((len(uniq), 3))
        dirs = np.zeros((len(uniq), 3))
        prev: tuple[np.ndarray, np.ndarray] | None = None
        for k in order:
            x0 = prev[1] if prev is not None and np.abs(uniq[k] - prev[0]).max() <= 0.5 else None
            s = twin.solve(uniq[k], x0=x0)
            prev = (uniq[k], s.x)
            pos[k], dirs[k] = s.pose.position, s.pose.rotation[:, 2]
        data = (pos, dirs)
        if cache:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                tmp = path.with_suffix(f".tmp{id(data)}.npz")
                np.savez(tmp, position=pos, direction=dirs)
                tmp.replace(path)
            except OSError:
                pass
    pos, dirs = data[0][inverse].copy(), data[1][inverse].copy()
    for arr in (pos, dirs):
        arr[swap, 0], arr[swap, 1] = arr[swap, 1].copy(), arr[swap, 0].copy()
        arr[:, 0] *= np.where(Q[:, 0] < 0, -1.0, 1.0)
        arr[:, 1] *= np.where(Q[:, 1] < 0, -1.0, 1.0)
    return pos, dirs


def samples_from_twin(
    twin: Any, nodes: int = 20, noise_mm: float = 0.0, noise_deg: float = 0.0, seed: int = 0
) -> Samples:
    """The twin on an n x n grid of Chebyshev nodes, optionally with a simulated tracker's noise.

    Noise: each position coordinate gets N(0, noise_mm); the direction is tilted by N(0, noise_deg)
    about each of two axes normal to it.
    """
    L = float(twin.dl_max[0])
    Q = serpentine(chebyshev_nodes(nodes, L), chebyshev_nodes(nodes, L))
    pos, dirs = twin_on_grid(twin, Q)
    source = f"the Cosserat twin on {nodes} x {nodes} Chebyshev nodes"
    if noise_mm > 0 or noise_deg > 0:
        rng = np.random.default_rng(seed)
        pos = pos + rng.normal(0.0, noise_mm, pos.shape)
        e = rng.normal(0.0, math.radians(noise_deg), dirs.shape)
        e -= np.einsum("ij,ij->i", e, dirs)[:, None] * dirs
        dirs = dirs + e
        dirs /= np.linalg.norm(dirs, axis=1)[:, None]
        source += f" with tracker noise {noise_mm:g} mm, {noise_deg:g} deg (seed {seed})"
    return Samples(Q, pos, dirs, source)


def samples_from_csv(path: Path | str) -> Samples:
    """A tracker's CSV: dl1, dl2 (mm), theta_deg, phi_deg, x, y, z (mm) of the tool point.

    Without a phi_deg column the bending direction is taken as the azimuth of the tip position
    (on the twin they agree within 0.001 degrees; with noise, a measured phi is better near straight).
    """
    need = {"dl1", "dl2", "theta_deg", "x", "y", "z"}
    rows: list[list[float]] = []
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames is None or not need <= set(reader.fieldnames):
            raise KinematicsError(f"{path}: needs columns {sorted(need)} (and phi_deg), has {reader.fieldnames}")
        has_phi = "phi_deg" in reader.fieldnames
        cols = ["dl1", "dl2", "theta_deg", "x", "y", "z"] + (["phi_deg"] if has_phi else [])
        for n, r in enumerate(reader, start=2):
            try:
                vals = [float(r[k]) for k in cols]
            except (TypeError, ValueError):
                raise KinematicsError(f"{path}: line {n}: not a number in {r}") from None
            if not all(math.isfinite(v) for v in vals):
                raise KinematicsError(f"{path}: line {n}: non-finite value in {r}")
            rows.append(vals)
    if not rows:
        raise KinematicsError(f"{path}: no samples")
    a = np.array(rows)
    phi = np.radians(a[:, 6]) if has_phi else np.arctan2(a[:, 4], a[:, 3])
    return Samples(a[:, 0:2], a[:, 3:6], directions(np.radians(a[:, 2]), phi), str(path))


# --------------------------------------------------------------------- fit
def _design_odd_even(Q: np.ndarray, L: float, degree: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows for f_x(q1, q2) and f_y = f_x(q2, q1), stacked; and the (i, j) of each column."""
    i, j = odd_even_terms(degree)
    A = np.polynomial.chebyshev.chebvander(Q[:, 0] / L, degree)
    B = np.polynomial.chebyshev.chebvander(Q[:, 1] / L, degree)
    return np.vstack([A[:, i] * B[:, j], B[:, i] * A[:, j]]), i, j


def _design_even(Q: np.ndarray, L: float, degree: int) -> tuple[np.ndarray, list[tuple[int, int]]]:
    pairs = even_pairs(degree)
    A = np.polynomial.chebyshev.chebvander(Q[:, 0] / L, degree)
    B = np.polynomial.chebyshev.chebvander(Q[:, 1] / L, degree)
    cols = [A[:, i] * B[:, j] + (A[:, j] * B[:, i] if i != j else 0.0) for i, j in pairs]
    return np.stack(cols, axis=1), pairs


def _lstsq(A: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, float]:
    """Least squares; also the leave-one-out RMS residual (from the hat matrix)."""
    U, s, Vt = np.linalg.svd(A, full_matrices=False)
    keep = s > s[0] * 1e-12
    U, s, Vt = U[:, keep], s[keep], Vt[keep]
    c = Vt.T @ ((U.T @ y) / s)
    r = y - A @ c
    lev = np.einsum("ij,ij->i", U, U)
    loo = r / np.maximum(1.0 - lev, 1e-9)
    return c, float(np.sqrt(np.mean(loo**2)))


def _fit_odd_even(Q: np.ndarray, L: float, fx: np.ndarray, fy: np.ndarray, degree: int) -> tuple[Series, float]:
    A, i, j = _design_odd_even(Q, L, degree)
    c, loo = _lstsq(A, np.concatenate([fx, fy]))
    return Series(i, j, c), loo


def _fit_even(Q: np.ndarray, L: float, fz: np.ndarray, degree: int) -> tuple[Series, float]:
    A, pairs = _design_even(Q, L, degree)
    c, loo = _lstsq(A, fz)
    terms = {}
    for (i, j), v in zip(pairs, c):
        terms[(i, j)] = v
        terms[(j, i)] = v
    keys = sorted(terms)
    return Series(
        np.array([k[0] for k in keys]), np.array([k[1] for k in keys]), np.array([terms[k] for k in keys])
    ), loo


def _unknowns(degree: int) -> int:
    return len(odd_even_terms(degree)[0])


def fit(samples: Samples, wrist: WristConfig, degree: int | None = None) -> FittedCoefficients:
    """Fit the series to samples by least squares.

    degree : the largest Chebyshev degree in each of q1, q2; None chooses it (4 ... 16) for the
    bending vector and for the position separately by leave-one-out cross-validation, the choice
    for noisy tracker data. The twin's data (no noise) want 12 (see README).
    """
    L = float(wrist.limits.dl_max[0])
    n = len(samples)
    if n < 8:
        raise KinematicsError(f"the fitted model needs at least 8 samples, got {n}")
    Q = samples.q
    if (np.abs(Q) > L + 1e-9).any():
        raise KinematicsError(f"samples beyond the joint limits +/-{L} mm")
    h = wrist.geometry.h
    centre = samples.position - h * samples.direction
    b = bending_vectors(samples.direction)
    if degree is not None:
        if not 1 <= degree <= 40 or _unknowns(degree) > 2 * n:
            raise KinematicsError(f"degree {degree} needs more than {n} samples (or is outside 1 ... 40)")
        candidates = [degree]
    else:
        candidates = [d for d in range(4, 17, 2) if 4 * _unknowns(d) <= 2 * n] or [2]
    fits_b: list[tuple[float, Series, int]] = []
    fits_p: list[tuple[float, Series, Series, int]] = []
    for d in candidates:
        sb, loo_b = _fit_odd_even(Q, L, b[:, 0], b[:, 1], d)
        sx, loo_x = _fit_odd_even(Q, L, centre[:, 0], centre[:, 1], d)
        sz, loo_z = _fit_even(Q, L, centre[:, 2], d)
        fits_b.append((loo_b, sb, d))
        fits_p.append((math.sqrt((2 * loo_x**2 + loo_z**2) / 3), sx, sz, d))
    # position: the lowest degree within 5 % of the best cross-validated residual (a higher one fits
    # the noise a little better on average and swings more at the corners of the square)
    best_b = min(fits_b, key=lambda f: f[0])
    best_p = next(f for f in fits_p if f[0] <= 1.05 * min(x[0] for x in fits_p))
    coeffs = FittedCoefficients(
        half_width=L,
        geometry={"l0": wrist.geometry.l0, "r": wrist.geometry.r, "wire_diameter": wrist.geometry.wire_diameter},
        bending=best_b[1],
        position_xy=best_p[1],
        position_z=best_p[2],
    )
    bb, pp = coeffs.evaluate(Q)
    dir_fit = _rodrigues_z(bb)
    pos_err = np.linalg.norm(pp + h * dir_fit - samples.position, axis=1)
    ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", dir_fit, samples.direction), -1.0, 1.0)))
    info = {
        "source": samples.source,
        "samples": n,
        "bending_degree": best_b[2],
        "position_degree": best_p[3],
        "fit_position_max_mm": float(pos_err.max()),
        "fit_position_rms_mm": float(np.sqrt(np.mean(pos_err**2))),
        "fit_direction_max_deg": float(ang.max()),
        "fit_direction_rms_deg": float(np.sqrt(np.mean(ang**2))),
        "loo_position_rms_mm": best_p[0],
        "loo_bending_rms_deg": math.degrees(best_b[0]),
    }
    return FittedCoefficients(
        coeffs.half_width, coeffs.geometry, coeffs.bending, coeffs.position_xy, coeffs.position_z, info
    )


def _rodrigues_z(b: np.ndarray) -> np.ndarray:
    """Unit tip z axes (N, 3) of bending vectors (N, 2)."""
    th = np.hypot(b[:, 0], b[:, 1])
    safe = np.where(th > 0, th, 1.0)
    s = np.where(th > 0, np.sin(th) / safe, 1.0)
    return np.stack([s * b[:, 0], s * b[:, 1], np.cos(th)], axis=1)


def errors_against(model: Any, Q: np.ndarray, position: np.ndarray, direction: np.ndarray) -> dict[str, float]:
    """Tip position (mm), bending-angle and direction (deg) errors of a model against reference tips at Q."""
    pa = model.forward_many(Q)
    pos = np.linalg.norm(np.asarray(pa.position) - position, axis=1)
    theta_ref = np.arctan2(np.hypot(direction[:, 0], direction[:, 1]), direction[:, 2])
    dth = np.degrees(np.abs(np.asarray(pa.theta) - theta_ref))
    ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", np.asarray(pa.rotation)[:, :, 2], direction), -1.0, 1.0)))
    return {
        "max_mm": float(pos.max()),
        "rms_mm": float(np.sqrt(np.mean(pos**2))),
        "theta_max_deg": float(dth.max()),
        "theta_rms_deg": float(np.sqrt(np.mean(dth**2))),
        "direction_max_deg": float(ang.max()),
    }


def coefficient_errors(
    coeffs: FittedCoefficients, h: float, Q: np.ndarray, position: np.ndarray, direction: np.ndarray
) -> dict[str, float]:
    """As `errors_against`, from the coefficients in numpy (no model built): tool offset h (mm)."""
    b, p = coeffs.evaluate(Q)
    n = _rodrigues_z(b)
    pos = np.linalg.norm(p + h * n - position, axis=1)
    theta_ref = np.arctan2(np.hypot(direction[:, 0], direction[:, 1]), direction[:, 2])
    dth = np.degrees(np.abs(np.hypot(b[:, 0], b[:, 1]) - theta_ref))
    ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", n, direction), -1.0, 1.0)))
    return {
        "max_mm": float(pos.max()),
        "rms_mm": float(np.sqrt(np.mean(pos**2))),
        "theta_max_deg": float(dth.max()),
        "theta_rms_deg": float(np.sqrt(np.mean(dth**2))),
        "direction_max_deg": float(ang.max()),
    }


# ------------------------------------------------------------------- model
def _hat_rotation(bx: Any, by: Any) -> Any:
    """Rodrigues: the turn by |b| about (-b_y, b_x, 0); smooth (and differentiable) at b = 0."""
    t2 = bx * bx + by * by
    small = t2 < _SMALL
    safe = ca.if_else(small, 1.0, t2)
    th = ca.sqrt(safe)
    a = ca.if_else(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, ca.sin(th) / th)
    c = ca.if_else(small, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, (1.0 - ca.cos(th)) / safe)
    wx, wy = -by, bx
    W = ca.vertcat(ca.horzcat(0, 0, wy), ca.horzcat(0, 0, -wx), ca.horzcat(-wy, wx, 0))
    return SX.eye(3) + a * W + c * (W @ W)


class FittedModel(WristModel):
    """The fitted model (see the module docstring), with the interface of every `WristModel`."""

    def __init__(self, wrist: WristConfig, coefficients: FittedCoefficients, fast: bool = True) -> None:
        self.name = "fitted"
        self.config = wrist
        self.coefficients = coefficients
        self.dl_max = np.array(wrist.limits.dl_max, dtype=float)
        self._build_fitted(wrist, coefficients)
        self._compile(fast)

    def _build_fitted(self, wrist: WristConfig, co: FittedCoefficients) -> None:
        L, D, h = co.half_width, float(self.dl_max[0]), wrist.geometry.h
        n = max(co.bending.degree, co.position_xy.degree, co.position_z.degree)
        q = SX.sym("q", 2)
        ta = _chebyshev_casadi(q[0] / L, n)
        tb = _chebyshev_casadi(q[1] / L, n)
        bx, by = co.bending.casadi(ta, tb), co.bending.casadi(tb, ta)
        centre = ca.vertcat(co.position_xy.casadi(ta, tb), co.position_xy.casadi(tb, ta), co.position_z.casadi(ta, tb))
        rot = _hat_rotation(bx, by)
        tool = centre + h * rot[:, 2]
        theta = ca.sqrt(bx * bx + by * by)
        phi = ca.atan2(by, bx)
        out = ca.vertcat(tool, ca.reshape(rot, 9, 1), theta, phi)
        self.fk_function = ca.Function("fk", [q], [out], ["q"], ["pose"], _CSE)
        self.jacobian_function = ca.Function(
            "jacobian", [q], [ca.jacobian(ca.vertcat(tool, rot[:, 2]), q)], ["q"], ["J"], _CSE
        )
        self.residual_function = ca.Function("fk_residual", [q], [SX(0.0)])
        bvec = ca.Function("b", [q], [ca.vertcat(bx, by)], _CSE)
        bjac = ca.Function("b_jac", [q], [ca.jacobian(ca.vertcat(bx, by), q)], _CSE)

        # Reduce the desired phi to [0, pi/4]: phi = k pi/2 + (swap ? pi/2 - f : f).
        th_d, ph_d = SX.sym("theta"), SX.sym("phi")
        kq = ca.floor(ph_d / _HALF_PI)
        phm = ph_d - kq * _HALF_PI
        swap = phm > _QUARTER_PI
        ph_f = ca.fmin(ca.fmax(ca.if_else(swap, _HALF_PI - phm, phm), 0.0), _QUARTER_PI)
        k4 = kq - 4.0 * ca.floor(kq / 4.0)
        cf, sf = ca.cos(ph_f), ca.sin(ph_f)

        # Boundary q1 = D: the point (D, s) whose bending direction is ph_f (cross product = 0).
        s = SX.sym("s")
        pf = SX.sym("ph_f")
        bs = bvec(ca.vertcat(D, s))
        cross = ca.cos(pf) * bs[1] - ca.sin(pf) * bs[0]
        cross_f = ca.Function("boundary", [s, pf], [cross])
        dcross_f = ca.Function("dboundary", [s, pf], [ca.jacobian(cross, s)])
        s_guess = ca.fmin(D * ca.tan(ph_f), D)
        s_k = s_guess
        for _ in range(BOUNDARY_NEWTON_STEPS):
            s_k = ca.fmin(ca.fmax(s_k - cross_f(s_k, ph_f) / dcross_f(s_k, ph_f), 0.0), D)

        def after_boundary(s_b: Any) -> tuple[Any, ...]:
            b_edge = bvec(ca.vertcat(D, s_b))
            theta_max = ca.sqrt(ca.dot(b_edge, b_edge))
            goal = ca.fmin(th_d, theta_max)
            target = goal * ca.vertcat(cf, sf)
            # guess: the boundary point scaled by goal / theta_max (theta grows a little faster than linearly near 0)
            frac = goal / ca.fmax(theta_max, 1e-300)
            guess = frac * ca.vertcat(D, s_b)
            return theta_max, goal, target, guess, th_d > theta_max

        theta_max, goal, target, guess, saturated = after_boundary(s_k)
        u = guess
        for _ in range(INTERIOR_NEWTON_STEPS):
            J = bjac(u)
            F = bvec(u) - target
            det = J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0]
            du = ca.vertcat(J[1, 1] * F[0] - J[0, 1] * F[1], -J[1, 0] * F[0] + J[0, 0] * F[1]) / det
            u = ca.fmin(ca.fmax(u - du, 0.0), D)

        def finish(u_in: Any, s_b: Any, sat: Any, tgt: Any) -> tuple[Any, Any]:
            v = ca.if_else(sat, ca.vertcat(D, s_b), u_in)
            res = ca.norm_2(bvec(v) - tgt)
            v1 = ca.if_else(swap, v[1], v[0])
            v2 = ca.if_else(swap, v[0], v[1])
            ck = ca.if_else(k4 < 0.5, 1.0, ca.if_else(k4 > 1.5, ca.if_else(k4 < 2.5, -1.0, 0.0), 0.0))
            sk = ca.if_else(k4 < 0.5, 0.0, ca.if_else(k4 < 1.5, 1.0, ca.if_else(k4 < 2.5, 0.0, -1.0)))
            return ca.vertcat(ck * v1 - sk * v2, sk * v1 + ck * v2), res

        qv, res = finish(u, s_k, saturated, target)
        self.ik_function = ca.Function(
            "ik",
            [th_d, ph_d],
            [ca.vertcat(qv, saturated, res, goal)],
            ["theta", "phi"],
            ["solution"],
            _CSE,
        )
        self.theta_max_function = ca.Function("theta_max", [ph_d], [theta_max])

        # Plain path: both equations through CasADi's Newton rootfinder.
        opts = {"abstol": 1e-15, "max_iter": 50, "error_on_fail": False}
        rf_boundary = ca.rootfinder("fitted_boundary", "newton", ca.Function("bnd", [s, pf], [cross]), opts)
        uu, tt = SX.sym("u", 2), SX.sym("t", 2)
        rf_inner = ca.rootfinder("fitted_inner", "newton", ca.Function("inner", [uu, tt], [bvec(uu) - tt]), opts)
        setup = ca.Function("fitted_setup", [th_d, ph_d], [ph_f, s_guess])
        sb = SX.sym("s_b")
        tm_b, goal_b, target_b, guess_b, sat_b = after_boundary(sb)
        middle = ca.Function("fitted_middle", [th_d, ph_d, sb], [goal_b, target_b, guess_b, sat_b])
        ub, tgt_s, sat_s = SX.sym("u_b", 2), SX.sym("tgt", 2), SX.sym("sat")
        q_end, res_end = finish(ub, sb, sat_s, tgt_s)
        ending = ca.Function("fitted_end", [th_d, ph_d, ub, sb, sat_s, tgt_s], [q_end, res_end])
        mth, mph = MX.sym("theta"), MX.sym("phi")
        m_pf, m_sg = setup(mth, mph)
        m_s = ca.fmin(ca.fmax(rf_boundary(m_sg, m_pf), 0.0), D)
        m_goal, m_tgt, m_guess, m_sat = middle(mth, mph, m_s)
        m_u = ca.fmin(ca.fmax(rf_inner(m_guess, m_tgt), 0.0), D)
        m_q, m_res = ending(mth, mph, m_u, m_s, m_sat, m_tgt)
        self.ik_plain_function = ca.Function("ik_plain", [mth, mph], [ca.vertcat(m_q, m_sat, m_res, m_goal)])


def grid_points(n: int, half_width: float) -> np.ndarray:
    """An n x n grid of the square [-L, L]^2 in boustrophedon order (the check grid: 49 x 49)."""
    g = np.linspace(-half_width, half_width, n)
    return serpentine(g, g)


def shares_points(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> int:
    """How many points of a lie within tol of a point of b."""
    d = np.abs(a[:, None, :] - b[None, :, :]).max(axis=2)
    return int((d.min(axis=1) <= tol).sum())


@register_model("fitted")
def fitted_model(wrist: WristConfig, fast: bool = True) -> FittedModel:
    """The fitted model of `wrist`, from its coefficient file (`wrist.fitted_coefficients`, else the shipped one)."""
    return FittedModel(wrist, load_fitted(wrist), fast=fast)


__all__: Sequence[str] = [
    "FittedCoefficients",
    "FittedModel",
    "Samples",
    "Series",
    "chebyshev_nodes",
    "coefficient_errors",
    "errors_against",
    "fit",
    "fitted_model",
    "grid_points",
    "load_fitted",
    "samples_from_csv",
    "samples_from_twin",
    "shares_points",
    "twin_on_grid",
]
