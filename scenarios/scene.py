"""What Foxglove shows of a session, derived from the wire: a 3D scene of the wrist, frames, a log (pure).

`Derive` turns the feedback a controller publishes into the channels of `scenarios.schemas.DERIVED`:

- ``scene`` (foxglove.SceneUpdate): entity ``wires``, the four wires as line strips (wire i is
  line i); entity ``disks``, the distal disk as a cylinder at the measured pose, then the base
  plate; entity ``goal``, the commanded tip direction (setpoint_cp) as a line from the disk.
  Each wire runs from its base hole, tangent to the base z axis, to its hole in the disk,
  tangent to the disk normal (a clamped cubic between the two ends the model's pose places; the
  model itself gives the ends, not the curve between).
- ``tf`` (foxglove.FrameTransforms): ``base`` to ``tip`` (measured) and ``base`` to ``goal`` (setpoint).
- ``log`` (foxglove.Log): state changes (INFO, FAULT as ERROR) and every ``error`` message (WARNING).
- ``joint_limits`` (wristctl.joint_limits): the limits beside q, with every operating_state.

Scene and frames follow measured_cp, throttled to `scene_rate_hz` of the messages' stamps. Units
are the wire's: mm (Foxglove shows them as metres: the 10 mm wrist fills its default view).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

#: Thickness of the disks drawn (mm): the geometry does not say, this is for the picture.
DISK_THICKNESS = 0.5
#: Points per wire line strip.
WIRE_POINTS = 10
#: Length of the commanded-direction line (mm).
GOAL_LENGTH = 4.0
_WIRE_COLORS = ((0.90, 0.30, 0.25), (0.25, 0.70, 0.35), (0.25, 0.50, 0.90), (0.95, 0.75, 0.20))
_LEVEL = {"INFO": 2, "WARNING": 3, "ERROR": 4}


@dataclass(frozen=True)
class SceneGeometry:
    """What the scene needs of the wrist: l0, r, wire diameter, tool offset h (mm), wire angles (rad), limits."""

    l0: float
    r: float
    wire_diameter: float
    h: float
    wire_angles: tuple[float, ...]
    dl_max: tuple[float, ...]

    @classmethod
    def from_answer(cls, answer: dict[str, Any]) -> SceneGeometry:
        """From the controller's ``config`` answer (its ``geometry`` and ``joint_limits``)."""
        g, lim = answer["geometry"], answer["joint_limits"]
        return cls(
            float(g["l0"]),
            float(g["r"]),
            float(g["wire_diameter"]),
            float(g.get("h", 0.0)),
            tuple(float(a) for a in g["wire_angles"]),
            tuple(float(x) for x in lim["dl_max"]),
        )

    @classmethod
    def from_config(cls, wrist: Any) -> SceneGeometry:
        """From a `config.WristConfig`."""
        g = wrist.geometry
        return cls(g.l0, g.r, g.wire_diameter, g.h, tuple(g.wire_angles), tuple(wrist.limits.dl_max))


def time_of(stamp: float) -> dict[str, int]:
    """A wall-clock time (s) as Foxglove's {sec, nsec}."""
    ns = max(0, int(round(stamp * 1e9)))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


Vec = tuple[float, float, float]


def rotation(wxyz: Any) -> list[list[float]]:
    """Rotation matrix (rows) of a quaternion [w, x, y, z], normalised here."""
    w, x, y, z = (float(a) for a in wxyz)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]


def _apply(R: list[list[float]], v: Vec) -> Vec:
    return (
        R[0][0] * v[0] + R[0][1] * v[1] + R[0][2] * v[2],
        R[1][0] * v[0] + R[1][1] * v[1] + R[1][2] * v[2],
        R[2][0] * v[0] + R[2][1] * v[1] + R[2][2] * v[2],
    )


def _xyz(v: Any) -> dict[str, float]:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _quat(wxyz: Any) -> dict[str, float]:
    w, x, y, z = (float(a) for a in wxyz)
    return {"x": x, "y": y, "z": z, "w": w}


def _color(rgb: tuple[float, ...], a: float = 1.0) -> dict[str, float]:
    return {"r": rgb[0], "g": rgb[1], "b": rgb[2], "a": a}


_IDENTITY = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def _entity(stamp: float, eid: str, **primitives: list[dict[str, Any]]) -> dict[str, Any]:
    e: dict[str, Any] = {
        "timestamp": time_of(stamp),
        "frame_id": "base",
        "id": eid,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [],
    }
    for name in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"):
        e[name] = primitives.get(name, [])
    return e


def _line(points: list[Vec], thickness: float, color: dict[str, float]) -> dict[str, Any]:
    return {
        "type": 0,
        "pose": _IDENTITY,
        "thickness": thickness,
        "scale_invariant": False,
        # rounded to 10 nm: finer than anything drawn, and a shorter message
        "points": [{"x": round(x, 5), "y": round(y, 5), "z": round(z, 5)} for x, y, z in points],
        "color": color,
        "colors": [],
        "indices": [],
    }


def _cylinder(centre: Vec, wxyz: Any, diameter: float, height: float, color: dict[str, float]) -> dict[str, Any]:
    return {
        "pose": {"position": _xyz(centre), "orientation": _quat(wxyz)},
        "size": {"x": diameter, "y": diameter, "z": height},
        "bottom_scale": 1.0,
        "top_scale": 1.0,
        "color": color,
    }


_HERMITE: dict[int, list[tuple[float, float, float, float]]] = {}


def _hermite(n: int) -> list[tuple[float, float, float, float]]:
    """The cubic Hermite basis (h00, h10, h01, h11) at n points of [0, 1]."""
    if n not in _HERMITE:
        ss = [k / (n - 1) for k in range(n)]
        _HERMITE[n] = [(2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2) for s in ss]
    return _HERMITE[n]


def _disk(geometry: SceneGeometry, position: Any, R: list[list[float]]) -> tuple[Vec, Vec]:
    """The distal disk's centre and normal (the tip z axis): the tool point less h along the normal."""
    normal = (R[0][2], R[1][2], R[2][2])
    h = geometry.h
    return (
        float(position[0]) - h * normal[0],
        float(position[1]) - h * normal[1],
        float(position[2]) - h * normal[2],
    ), normal


def _curves(geometry: SceneGeometry, centre: Vec, normal: Vec, R: list[list[float]], n: int) -> list[list[Vec]]:
    out = []
    basis = _hermite(n)
    for a in geometry.wire_angles:
        hole = (geometry.r * math.cos(a), geometry.r * math.sin(a), 0.0)
        rh = _apply(R, hole)
        end = (centre[0] + rh[0], centre[1] + rh[1], centre[2] + rh[2])
        m = math.dist(end, hole)  # tangent magnitude: the chord
        t0, t1 = (0.0, 0.0, m), (m * normal[0], m * normal[1], m * normal[2])
        out.append(
            [
                tuple(h00 * hole[i] + h10 * t0[i] + h01 * end[i] + h11 * t1[i] for i in range(3))
                for h00, h10, h01, h11 in basis
            ]
        )
    return out  # type: ignore[return-value]


def wire_curves(geometry: SceneGeometry, position: Any, wxyz: Any, n: int = WIRE_POINTS) -> np.ndarray:
    """The wires' points, shape (4, n, 3) in mm: from each base hole to its hole in the disk (see the module doc)."""
    R = rotation(wxyz)
    centre, normal = _disk(geometry, position, R)
    return np.array(_curves(geometry, centre, normal, R, n))


def scene_update(
    geometry: SceneGeometry, measured: dict[str, Any], goal: dict[str, Any] | None = None, wires: Any = None
) -> dict[str, Any]:
    """A foxglove.SceneUpdate of the wrist at a measured_cp message (and the goal direction of a setpoint_cp)."""
    stamp = float(measured["stamp"])
    wxyz = measured["orientation"]
    R = rotation(wxyz)
    centre, normal = _disk(geometry, measured["position"], R)
    colors = [_color(_WIRE_COLORS[i % 4]) for i in range(len(geometry.wire_angles))]
    curves = _curves(geometry, centre, normal, R, WIRE_POINTS)
    wires_entity = _entity(
        stamp, "wires", lines=[_line(p, geometry.wire_diameter, c) for p, c in zip(curves, colors, strict=True)]
    )
    if wires is not None:
        wires_entity["metadata"] = [{"key": f"dl{i + 1}_mm", "value": f"{float(w):+.4f}"} for i, w in enumerate(wires)]
    diameter = 2.0 * (geometry.r + geometry.wire_diameter)
    half = DISK_THICKNESS / 2
    disk_centre = (centre[0] + normal[0] * half, centre[1] + normal[1] * half, centre[2] + normal[2] * half)
    grey, dark = _color((0.75, 0.75, 0.78)), _color((0.45, 0.45, 0.50))
    disk = _cylinder(disk_centre, wxyz, diameter, DISK_THICKNESS, grey)
    base = _cylinder((0.0, 0.0, -half), (1.0, 0.0, 0.0, 0.0), diameter, DISK_THICKNESS, dark)
    entities = [wires_entity, _entity(stamp, "disks", cylinders=[disk, base])]
    if goal is not None:
        d = [float(x) for x in goal["direction"]]
        tip = tuple(centre[i] + normal[i] * DISK_THICKNESS for i in range(3))
        far = tuple(tip[i] + GOAL_LENGTH * d[i] for i in range(3))
        color = _color((0.95, 0.25, 0.25) if goal.get("saturated") else (0.20, 0.85, 0.95))
        entities.append(_entity(stamp, "goal", lines=[_line([tip, far], 0.1, color)]))  # type: ignore[list-item]
    return {"deletions": [], "entities": entities}


def frame_transforms(stamp: float, transforms: list[tuple[str, dict[str, Any]]]) -> dict[str, Any]:
    """foxglove.FrameTransforms of base -> each (child frame, pose message with position and orientation)."""
    return {
        "transforms": [
            {
                "timestamp": time_of(stamp),
                "parent_frame_id": "base",
                "child_frame_id": child,
                "translation": _xyz(m["position"]),
                "rotation": _quat(m["orientation"]),
            }
            for child, m in transforms
        ]
    }


def log_entry(stamp: float, level: str, message: str, name: str = "wristctl") -> dict[str, Any]:
    """A foxglove.Log message (level INFO, WARNING or ERROR)."""
    return {
        "timestamp": time_of(stamp),
        "level": _LEVEL[level],
        "message": message,
        "name": name,
        "file": "",
        "line": 0,
    }


class Derive:
    """Turns wire messages into the derived channels, in order (see the module docstring).

    ``feed(name, message)`` returns ``[(channel, message), ...]`` with channel one of ``scene``,
    ``tf``, ``log`` and ``joint_limits``.
    """

    def __init__(self, geometry: SceneGeometry, scene_rate_hz: float = 30.0, name: str = "wristctl") -> None:
        self.geometry = geometry
        self.period = 1.0 / scene_rate_hz
        self.name = name
        self._next_scene = -math.inf
        self._goal: dict[str, Any] | None = None
        self._wires: Any = None
        self._state: tuple[Any, ...] | None = None

    def feed(self, name: str, msg: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
        try:
            return self._feed(name, msg)
        except (KeyError, TypeError, ValueError, IndexError, ZeroDivisionError):
            return []  # a message without what the scene needs (e.g. a partial one) adds nothing

    def _feed(self, name: str, msg: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
        if name == "measured_js":
            self._wires = msg.get("wires")
        elif name == "setpoint_cp":
            self._goal = msg
        elif name == "measured_cp":
            stamp = float(msg["stamp"])
            if stamp < self._next_scene:
                return []
            # on the cadence while messages keep coming; after a gap, anew from this message
            self._next_scene = (
                self._next_scene + self.period if stamp - self._next_scene < self.period else stamp + self.period
            )
            tf = [("tip", msg)] + ([("goal", self._goal)] if self._goal is not None else [])
            return [
                ("scene", scene_update(self.geometry, msg, self._goal, self._wires)),
                ("tf", frame_transforms(stamp, tf)),
            ]
        elif name == "operating_state":
            stamp = float(msg["stamp"])
            out: list[tuple[str, dict[str, Any]]] = [
                (
                    "joint_limits",
                    {"stamp": stamp, "lower": [-x for x in self.geometry.dl_max], "upper": list(self.geometry.dl_max)},
                )
            ]
            key = (msg["state"], msg["is_homed"], msg["is_busy"], msg.get("fault"))
            if key != self._state:
                self._state = key
                text = (
                    f"{msg['state']}"
                    + (", homed" if msg["is_homed"] else ", not homed")
                    + (", busy" if msg["is_busy"] else "")
                )
                if msg.get("fault"):
                    text += f": {msg['fault']}"
                out.append(("log", log_entry(stamp, "ERROR" if msg["state"] == "FAULT" else "INFO", text, self.name)))
            return out
        elif name == "error":
            return [("log", log_entry(float(msg["stamp"]), "WARNING", f"{msg['key']}: {msg['message']}", self.name))]
        return []
