"""The wrist's configuration: geometry, joint limits and coefficient tables, as frozen dataclasses.

Read from ``wrist.toml`` by `load_wrist`, validated strictly (see `config.reader`), and
passed down to `kinematics.load_model`. Units: mm and rad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

from wristctl.config.errors import ConfigError
from wristctl.config.reader import Section, read_toml


@dataclass(frozen=True)
class Geometry:
    """Geometry of the wrist.

    Attributes
    ----------
    l0 : float
        Free length of every wire at rest (mm).
    r : float
        Radius of the wire holes in the proximal and distal disks (mm).
    wire_diameter : float
        NiTi wire diameter (mm).
    wire_angles : tuple of 4 float
        alpha_i, the angle of wire i's hole from the base x axis (rad).
    h : float
        Tool offset along the tip z axis (mm); the reported position is the tool point.
    """

    l0: float
    r: float
    wire_diameter: float
    wire_angles: tuple[float, float, float, float]
    h: float


@dataclass(frozen=True)
class JointLimits:
    """Joint limits: motor i keeps |dl_i| <= dl_max[i] (mm)."""

    dl_max: tuple[float, float]


@dataclass(frozen=True)
class CoefficientTables:
    """Tables I (v, rad/mm^2) and II (k, sqrt(mm)) of the paper and how they are fitted.

    Attributes
    ----------
    psi : tuple of float
        Direction of each row: psi = atan(dl2/dl1) (rad), strictly increasing in [0, pi/4].
    dl_c : tuple of float
        Displacement of the chosen wire for each column (mm), strictly increasing.
    v, k : tuple of tuple of float
        One row per psi, one column per dl_c.
    v_degree, k_degree : int
        Degree of the least-squares polynomial in dl_c fitted to each row.
    blend_below : float
        Below this dl_c (mm) the model blends from the constant-curvature slope into the fits.
    """

    psi: tuple[float, ...]
    dl_c: tuple[float, ...]
    v: tuple[tuple[float, ...], ...]
    k: tuple[tuple[float, ...], ...]
    v_degree: int
    k_degree: int
    blend_below: float


@dataclass(frozen=True)
class WristConfig:
    """Everything the kinematic models need to know about the wrist."""

    geometry: Geometry
    limits: JointLimits
    coefficients: CoefficientTables
    #: The fitted model's coefficient file (``fitted_coefficients_file``, relative to wrist.toml);
    #: None: the one shipped with wristctl, fitted to the Cosserat twin of the default geometry.
    fitted_coefficients: Path | None = None


def load_wrist(path: Path) -> WristConfig:
    """Load and validate ``wrist.toml``; raise ConfigError naming the key path and the value.

    ``coefficients_file = "FILE"`` (relative to wrist.toml) takes the [coefficients] table from
    another file, e.g. one written by `wristctl kin identify`, instead of wrist.toml's own.
    ``fitted_coefficients_file = "FILE.json"`` names the fitted model's coefficients (written by
    `wristctl kin identify --model fitted`); it is read when that model is loaded, not here.
    """
    top = read_toml(path)
    coeffs = None
    if top.has("coefficients_file"):
        if top.has("coefficients"):
            raise ConfigError(
                f"{top.where('coefficients_file')}: give either coefficients_file or [coefficients], not both"
            )
        other = (path.parent / top.string("coefficients_file")).resolve()
        coeffs = read_toml(other)
    cfg = parse_wrist(top, coeffs)
    if top.has("fitted_coefficients_file"):
        cfg = replace(cfg, fitted_coefficients=(path.parent / top.string("fitted_coefficients_file")).resolve())
    top.finish()
    if coeffs is not None:
        coeffs.finish()
    return cfg


def parse_wrist(top: Section, coefficients: Section | None = None) -> WristConfig:
    """Build a WristConfig from the top-level section of ``wrist.toml`` (and a coefficient file's)."""
    g = top.section("geometry")
    angles = g.numbers("wire_angles_deg", 4)
    geometry = Geometry(
        l0=g.number("l0", positive=True),
        r=g.number("r", positive=True),
        wire_diameter=g.number("wire_diameter", positive=True),
        wire_angles=tuple(math.radians(a) for a in angles),  # type: ignore[arg-type]
        h=g.number("h"),
    )
    expected = (0.0, 90.0, 180.0, 270.0)
    if any(abs(a - e) > 1e-9 for a, e in zip(angles, expected)):
        raise ConfigError(
            f"{g.where('wire_angles_deg')}: the models assume wires at {list(expected)} degrees, got {list(angles)}"
        )
    g.finish()

    lim = top.section("limits")
    dl_max = lim.numbers("dl_max", 2, positive=True)
    lim.finish()

    c = (coefficients or top).section("coefficients")
    ratios = c.numbers("dl2_over_dl1", nonnegative=True, increasing=True, maximum=1.0)
    if len(ratios) < 2:
        raise ConfigError(f"{c.where('dl2_over_dl1')}: needs at least two directions, got {list(ratios)}")
    dl_c = c.numbers("dl_c", positive=True, increasing=True)
    v = c.matrix("v", len(ratios), len(dl_c), positive=True)
    k = c.matrix("k", len(ratios), len(dl_c), positive=True)
    v_degree = c.integer("v_degree", minimum=1)
    k_degree = c.integer("k_degree", minimum=1)
    for name, deg in (("v_degree", v_degree), ("k_degree", k_degree)):
        if deg >= len(dl_c):
            raise ConfigError(
                f"{c.where(name)}: degree {deg} needs more than {len(dl_c)} columns for a least-squares fit"
            )
    blend_below = c.number("blend_below", positive=True)
    if not blend_below <= dl_c[0]:
        raise ConfigError(
            f"{c.where('blend_below')}: {blend_below!r} must not exceed the first tabulated dl_c {dl_c[0]!r}"
        )
    c.finish()
    for i, m in enumerate(dl_max):
        if m > dl_c[-1] + 1e-12:
            raise ConfigError(
                f"{lim.where('dl_max')}[{i}]: {m!r} mm is beyond the coefficient tables, which end at "
                f"dl_c = {dl_c[-1]!r} mm"
            )
    if geometry.l0 <= 2 * max(dl_max):
        raise ConfigError(f"{g.where('l0')}: {geometry.l0!r} mm is too short for dl_max {list(dl_max)}")
    tables = CoefficientTables(
        psi=tuple(math.atan(x) for x in ratios),
        dl_c=dl_c,
        v=v,
        k=k,
        v_degree=v_degree,
        k_degree=k_degree,
        blend_below=blend_below,
    )
    return WristConfig(geometry=geometry, limits=JointLimits(dl_max=dl_max), coefficients=tables)  # type: ignore[arg-type]
