"""Scenario files (TOML): strict loading, and the built-in library shipped in `scenarios/library/`.

A bad file raises `ScenarioError` naming the file, the segment (index and type) and the key,
e.g. ``esd.toml: segment[2] (cone): theta_deg: missing key``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from wristctl.config.errors import ConfigError
from wristctl.config.reader import Section, read_toml
from wristctl.scenarios.scenario import Operator, Scenario
from wristctl.scenarios.segments import KINDS, Arc, Segment

LIBRARY = Path(__file__).resolve().parent / "library"


class ScenarioError(ConfigError):
    """A scenario file is invalid; the message names the segment and the key."""


def builtin_names() -> list[str]:
    """Names of the built-in scenarios."""
    return sorted(p.stem for p in LIBRARY.glob("*.toml"))


def resolve(name_or_file: str) -> Path:
    """A built-in name or a path to a TOML file."""
    p = Path(name_or_file)
    if p.suffix == ".toml" or p.exists():
        return p
    if (LIBRARY / f"{name_or_file}.toml").exists():
        return LIBRARY / f"{name_or_file}.toml"
    raise ScenarioError(f"{name_or_file!r} is neither a built-in scenario ({', '.join(builtin_names())}) nor a file")


def load_scenario(name_or_file: str | Path) -> Scenario:
    """Load a scenario by built-in name or from a TOML file; raise ScenarioError on any invalid value."""
    path = resolve(str(name_or_file))
    try:
        top = read_toml(path)
        return _parse(top, path)
    except ScenarioError:
        raise
    except ConfigError as e:
        raise ScenarioError(str(e)) from None


def _deg(s: Section, key: str, lo: float = -720.0, hi: float = 720.0) -> float:
    return math.radians(s.number(key, minimum=lo, maximum=hi))


def _theta(s: Section, key: str = "theta_deg") -> float:
    return _deg(s, key, 0.0, 180.0)


def _opt(s: Section, key: str, fn: Callable[[Section, str], float]) -> float | None:
    return fn(s, key) if s.has(key) else None


def _segment(s: Section) -> Segment:
    kind = s.string("type", choices=tuple(KINDS))
    duration = s.number("duration_s", positive=True) if kind != "dots" else None
    common: dict[str, Any] = {}
    if s.has("settle_s"):
        common["settle"] = s.number("settle_s", nonnegative=True)
    if s.has("saturated"):
        common["saturated"] = s.boolean("saturated")
    if kind == "hold":
        seg: Segment = KINDS[kind](duration=duration, **common)
    elif kind in ("move", "step"):
        if kind == "step":
            assert duration is not None  # every kind but dots has one
            common.setdefault("settle", min(0.4, duration))
        seg = KINDS[kind](duration=duration, theta=_theta(s), phi=_deg(s, "phi_deg"), **common)
    elif kind == "cone":
        seg = KINDS[kind](
            duration=duration, theta=_theta(s), phi_from=_deg(s, "phi_from_deg"), phi_to=_deg(s, "phi_to_deg"), **common
        )
    elif kind == "arc":
        assert duration is not None  # every kind but dots has one
        arc = Arc(
            duration=duration,
            theta=_theta(s),
            phi=_deg(s, "phi_deg"),
            theta_from=_opt(s, "theta_from_deg", _theta),
            phi_from=_opt(s, "phi_from_deg", _deg),
            **common,
        )
        seg = arc
        if (arc.theta_from is None) != (arc.phi_from is None):
            raise ScenarioError(f"{s.where('theta_from_deg')}: theta_from_deg and phi_from_deg go together")
    elif kind == "zigzag":
        seg = KINDS[kind](
            duration=duration,
            theta_a=_theta(s, "theta_a_deg"),
            phi_a=_deg(s, "phi_a_deg"),
            theta_b=_theta(s, "theta_b_deg"),
            phi_b=_deg(s, "phi_b_deg"),
            strokes=s.integer("strokes", minimum=1),
            **common,
        )
    elif kind == "sinusoid":
        seg = KINDS[kind](
            duration=duration,
            theta=_theta(s),
            phi=_deg(s, "phi_deg"),
            amplitude=_deg(s, "amplitude_deg", 0.0, 90.0),
            frequency=s.number("frequency_hz", positive=True),
            axis=s.string("axis", choices=("theta", "phi")),
            **common,
        )
    else:  # dots
        count = s.integer("count", minimum=1)
        move, dwell = s.number("move_s", positive=True), s.number("dwell_s", nonnegative=True)
        seg = KINDS[kind](
            duration=count * (move + dwell),
            theta=_theta(s),
            phi_from=_deg(s, "phi_from_deg"),
            count=count,
            move=move,
            dwell=dwell,
            **common,
        )
    s.finish()
    return seg


def _parse(top: Section, path: Path) -> Scenario:
    name = top.string("name")
    description = top.string("description")
    start = (0.0, 0.0)
    if top.has("start"):
        st = top.section("start")
        start = (_theta(st), _deg(st, "phi_deg"))
        st.finish()
    op = Operator()
    if top.has("operator"):
        o = top.section("operator")
        drops = []
        if o.has("dropouts"):
            raw = o.raw("dropouts")
            if not isinstance(raw, list) or not all(isinstance(d, list) and len(d) == 2 for d in raw):
                raise ScenarioError(
                    f"{o.where('dropouts')}: must be a list of [start_s, duration_s] pairs, got {raw!r}"
                )
            for i, (a, w) in enumerate(raw):
                if (
                    not all(
                        isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in (a, w)
                    )
                    or a < 0
                    or w <= 0
                ):
                    raise ScenarioError(
                        f"{o.where('dropouts')}[{i}]: [{a!r}, {w!r}] needs start >= 0 and duration > 0 (s)"
                    )
                drops.append((float(a), float(w)))
        op = Operator(
            rate_hz=o.number("rate_hz", positive=True, maximum=5000.0) if o.has("rate_hz") else op.rate_hz,
            jitter_s=o.number("jitter_s", nonnegative=True, maximum=0.1) if o.has("jitter_s") else 0.0,
            tremor_amplitude=_deg(o, "tremor_amplitude_deg", 0.0, 10.0) if o.has("tremor_amplitude_deg") else 0.0,
            tremor_hz=o.number("tremor_hz", positive=True) if o.has("tremor_hz") else 10.0,
            dropouts=tuple(drops),
            seed=o.integer("seed", minimum=0) if o.has("seed") else 0,
            delay_s=o.number("delay_s", nonnegative=True, maximum=1.0) if o.has("delay_s") else 0.0,
            delay_jitter_s=o.number("delay_jitter_s", nonnegative=True, maximum=0.1)
            if o.has("delay_jitter_s")
            else 0.0,
        )
        o.finish()
    raw_segments = top.raw("segment") if top.has("segment") else None
    if not isinstance(raw_segments, list) or not raw_segments:
        raise ScenarioError(f"{path.name}: segment: needs at least one [[segment]] table")
    segments = []
    for i, raw in enumerate(raw_segments):
        kind = raw.get("type", "?") if isinstance(raw, dict) else "?"
        segments.append(_segment(Section(raw, path.name, f"segment[{i}] ({kind})")))
    top.finish()
    return Scenario(name=name, description=description, segments=tuple(segments), operator=op, start=start)
