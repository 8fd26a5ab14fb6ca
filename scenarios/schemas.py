"""JSON Schemas of every channel a wristctl recording or live view carries (pure data, no I/O).

One schema per wire key of PROTOCOL.md (commands and feedback, titled ``wristctl.<key>``), the
channels wristctl derives for Foxglove (``wristctl.joint_limits``, ``wristctl.rejected``), and the
subset of Foxglove's well-known schemas it writes (``foxglove.SceneUpdate``,
``foxglove.FrameTransforms``, ``foxglove.Log``), in their JSON form: the same field names, types and
enumerations as Foxglove's definitions, so Foxglove's 3D, log and plot panels recognise them by
their title. Every field is typed and described; units are mm, rad and s as on the wire.

Commands forbid fields of their own (the controller rejects unknown fields, so an accepted command
has none); feedback allows fields beyond those listed, as PROTOCOL.md lets the implementation add
them (the tests check that every field the controller publishes today is listed).
"""

from __future__ import annotations

import copy
from typing import Any

from wristctl.controller.protocol import STATE_COMMANDS

Schema = dict[str, Any]

#: The wire keys (without prefix), as in controller.protocol; repeated here so that this module stays pure.
COMMAND_KEYS = ("state_command", "servo_cp", "servo_jp", "move_cp", "move_jp", "tracker/measured_cp")
FEEDBACK_KEYS = ("operating_state", "measured_js", "setpoint_js", "measured_cp", "setpoint_cp", "error", "stats")

#: Channels wristctl derives from the wire for Foxglove (topic suffix -> schema title).
DERIVED = {
    "scene": "foxglove.SceneUpdate",
    "tf": "foxglove.FrameTransforms",
    "log": "foxglove.Log",
    "joint_limits": "wristctl.joint_limits",
    "rejected": "wristctl.rejected",
}


# --------------------------------------------------------------------------- building blocks
def _num(description: str, **kw: Any) -> Schema:
    return {"type": "number", "description": description, **kw}


def _int(description: str, **kw: Any) -> Schema:
    return {"type": "integer", "description": description, **kw}


def _str(description: str, **kw: Any) -> Schema:
    return {"type": "string", "description": description, **kw}


def _bool(description: str) -> Schema:
    return {"type": "boolean", "description": description}


def _array(n: int, description: str, item: str = "number") -> Schema:
    return {"type": "array", "items": {"type": item}, "minItems": n, "maxItems": n, "description": description}


def _obj(
    title: str | None,
    description: str,
    properties: dict[str, Schema],
    required: list[str] | None = None,
    additional: bool = True,
) -> Schema:
    s: Schema = {
        "type": "object",
        "description": description,
        "properties": properties,
        "required": list(properties) if required is None else required,
    }
    if title is not None:
        s = {"title": title, **s}
    if not additional:
        s["additionalProperties"] = False
    return s


_STAMP = _num("the sender's wall-clock time (s, Unix epoch): when the values were sampled")
_SEQ_OUT = {
    "type": ["integer", "null"],
    "description": "seq of the last command the controller applied (null before any)",
}
_SEQ_IN = _int("client-chosen sequence number, echoed back in the feedback once applied")


def _cartesian_command(title: str, description: str) -> Schema:
    """servo_cp / move_cp: exactly one of direction, theta with phi, or orientation."""
    props = {
        "direction": _array(3, "desired tip z axis in the base frame (any positive finite norm)"),
        "theta": _num("desired bending angle (rad), from the base z axis", minimum=0.0, maximum=3.141592653589793),
        "phi": _num("desired bending direction (rad), from the base x axis"),
        "orientation": _array(4, "desired tip orientation as a quaternion [w, x, y, z]; roll is ignored"),
        "seq": _SEQ_IN,
        "stamp": _num("the sender's wall-clock time (s, Unix epoch) when the console sampled it"),
    }
    s = _obj(title, description, props, required=[], additional=False)
    s["oneOf"] = [{"required": ["direction"]}, {"required": ["theta", "phi"]}, {"required": ["orientation"]}]
    return s


def _tracker_sample() -> Schema:
    """tracker/measured_cp: a tip tracker's sample, the direction as servo_cp gives it, and when it was measured."""
    s = _cartesian_command(
        "wristctl.tracker_measured_cp",
        "a tip tracker's measurement of the tip (tracker -> controller), which tip feedback closes its loop on",
    )
    del s["properties"]["seq"]
    s["properties"]["stamp"] = _num("the wall-clock time (s, Unix epoch) at which the tip was measured")
    s["required"] = ["stamp"]
    return s


def _joint_command(title: str, description: str) -> Schema:
    props = {
        "position": _array(2, "desired lead-screw displacements [dl1, dl2] (mm)"),
        "seq": _SEQ_IN,
        "stamp": _num("the sender's wall-clock time (s, Unix epoch)"),
    }
    return _obj(title, description, props, required=["position"], additional=False)


def _pose_feedback() -> dict[str, Schema]:
    return {
        "stamp": _STAMP,
        "seq": _SEQ_OUT,
        "position": _array(3, "tool point in the base frame [x, y, z] (mm)"),
        "orientation": _array(4, "tip orientation as a quaternion [w, x, y, z]"),
        "direction": _array(3, "unit tip z axis in the base frame"),
        "theta": _num("bending angle (rad)"),
        "phi": _num("bending direction (rad), from the base x axis"),
    }


_STATS_FIELDS = {
    "rate_hz": "loop ticks per second over the last window",
    "period_p50_us": "median tick period (us)",
    "period_p99_us": "99th percentile of the tick period (us)",
    "late_ticks": "ticks that started later than late_tick_s after their deadline, since start",
    "skipped_deadlines": "deadlines skipped (never caught up in a burst), since start",
    "ticks": "ticks since start",
    "tick_compute_p50_us": "median compute time of a tick (us)",
    "tick_compute_p99_us": "99th percentile of the compute time of a tick (us)",
    "ik_p50_us": "median inverse-kinematics time (us)",
    "command_latency_p50_us": "median time from a command's stamp to the tick that applied it (us)",
    "command_latency_p99_us": "99th percentile of that latency (us)",
    "commands_received": "commands taken from the inbox, since start",
    "servo_replaced": "servo commands superseded by a newer one before a tick took them, since start",
    "plans_refused": "smoother plans refused because they would leave the joint limits, since start",
}
_INTEGER_STATS = {"late_ticks", "skipped_deadlines", "ticks", "commands_received", "servo_replaced", "plans_refused"}

WIRE: dict[str, Schema] = {
    # ---------------------------------------------------------------- commands
    "state_command": _obj(
        "wristctl.state_command",
        "an operating-state change (client -> controller)",
        {"command": _str("the state command", enum=list(STATE_COMMANDS))},
        additional=False,
    ),
    "servo_cp": _cartesian_command(
        "wristctl.servo_cp", "one sample of a stream of desired tip orientations; the newest wins"
    ),
    "move_cp": _cartesian_command("wristctl.move_cp", "go to this orientation with a complete jerk-limited motion"),
    "servo_jp": _joint_command("wristctl.servo_jp", "one sample of a stream of desired lead-screw displacements"),
    "move_jp": _joint_command("wristctl.move_jp", "go to these displacements with a complete jerk-limited motion"),
    "tracker/measured_cp": _tracker_sample(),
    # ---------------------------------------------------------------- feedback
    "operating_state": _obj(
        "wristctl.operating_state",
        "the CRTK operating state, on every change and at 1 Hz",
        {
            "stamp": _STAMP,
            "state": _str("operating state", enum=["DISABLED", "ENABLED", "PAUSED", "FAULT"]),
            "is_homed": _bool("homing has completed"),
            "is_busy": _bool("a homing or move_* motion is running"),
            "fault": {"type": ["string", "null"], "description": "what faulted (axis and cause), or null"},
        },
    ),
    "measured_js": _obj(
        "wristctl.measured_js",
        "measured joint state at feedback_rate_hz",
        {
            "stamp": _STAMP,
            "seq": _SEQ_OUT,
            "position": _array(2, "measured lead-screw displacements [dl1, dl2] (mm)"),
            "velocity": _array(2, "measured lead-screw velocities (mm/s)"),
            "wires": _array(4, "wire displacements [dl1, dl2, dl3, dl4] (mm): dl3 = -dl1, dl4 = -dl2"),
        },
    ),
    "setpoint_js": _obj(
        "wristctl.setpoint_js",
        "the smoothed setpoint sent to the motors, at feedback_rate_hz",
        {
            "stamp": _STAMP,
            "seq": _SEQ_OUT,
            "position": _array(2, "setpoint displacements [dl1, dl2] (mm)"),
            "velocity": _array(2, "setpoint velocities (mm/s)"),
            "acceleration": _array(2, "setpoint accelerations (mm/s^2)"),
        },
    ),
    "measured_cp": _obj(
        "wristctl.measured_cp",
        "the measured tip pose (model of the measured q, or a tracker)",
        {
            **_pose_feedback(),
            "source": _str("where the pose comes from", enum=["model", "tracker"]),
            "model_position": _array(3, "tracker only: the model's tool point (mm)"),
            "model_direction": _array(3, "tracker only: the model's unit tip z axis"),
            "model_theta": _num("tracker only: the model's bending angle (rad)"),
            "model_phi": _num("tracker only: the model's bending direction (rad)"),
        },
        required=["stamp", "seq", "position", "orientation", "direction", "theta", "phi", "source"],
    ),
    "setpoint_cp": _obj(
        "wristctl.setpoint_cp",
        "the commanded tip pose after saturation (the IK goal)",
        {
            **_pose_feedback(),
            "saturated": _bool("the command was beyond reach and saturated at the workspace boundary"),
        },
    ),
    "error": _obj(
        "wristctl.error",
        "what was wrong with a message and what was done",
        {
            "stamp": _STAMP,
            "key": _str("the key of the offending message"),
            "message": _str("what was wrong and what was done"),
        },
    ),
    "stats": _obj(
        "wristctl.stats",
        "loop figures at stats_rate_hz",
        {
            "stamp": _STAMP,
            **{k: (_int(v, minimum=0) if k in _INTEGER_STATS else _num(v)) for k, v in _STATS_FIELDS.items()},
            "tip_feedback": _str(
                "tip feedback: off (disabled), open (no tracker sample within timeout_s) or closed",
                enum=["off", "open", "closed"],
            ),
            "tip_correction_deg": _num("the size of tip feedback's direction correction (deg)", minimum=0.0),
        },
        required=[
            "stamp",
            "rate_hz",
            "period_p50_us",
            "period_p99_us",
            "late_ticks",
            "tick_compute_p50_us",
            "ik_p50_us",
            "command_latency_p50_us",
            "command_latency_p99_us",
        ],
    ),
}

# --------------------------------------------------------------------------- wristctl's derived channels
JOINT_LIMITS = _obj(
    "wristctl.joint_limits",
    "the joint limits in force, beside q in plots (with each operating_state)",
    {
        "stamp": _STAMP,
        "lower": _array(2, "lower limits of [dl1, dl2] (mm)"),
        "upper": _array(2, "upper limits of [dl1, dl2] (mm)"),
    },
    additional=False,
)

REJECTED = _obj(
    "wristctl.rejected",
    "a payload on a wire key that was not a valid message of that key",
    {
        "key": _str("the key it arrived on"),
        "reason": _str("why it is not a valid message"),
        "payload": _str("the payload as text (invalid UTF-8 replaced), at most 1000 characters"),
        "size": _int("the payload's length (bytes)", minimum=0),
    },
    additional=False,
)


# --------------------------------------------------------------------------- Foxglove's well-known schemas
def _time(description: str) -> Schema:
    return {
        "type": "object",
        "title": "time",
        "description": description,
        "properties": {
            "sec": _int("whole seconds since the Unix epoch", minimum=0),
            "nsec": _int("nanoseconds after sec", minimum=0, maximum=999999999),
        },
        "required": ["sec", "nsec"],
    }


def _duration(description: str) -> Schema:
    return {
        "type": "object",
        "title": "duration",
        "description": description,
        "properties": {
            "sec": _int("whole seconds"),
            "nsec": _int("nanoseconds after sec", minimum=0, maximum=999999999),
        },
        "required": ["sec", "nsec"],
    }


def _xyz(title: str, description: str) -> Schema:
    return _obj(title, description, {a: _num(f"{a} component") for a in "xyz"})


def _quat(description: str) -> Schema:
    return _obj("foxglove.Quaternion", description, {a: _num(f"{a} value") for a in "xyzw"})


def _color(description: str) -> Schema:
    return _obj(
        "foxglove.Color",
        description,
        {c: _num(f"{n} value between 0 and 1") for c, n in zip("rgba", ("Red", "Green", "Blue", "Alpha"), strict=True)},
    )


def _pose(description: str) -> Schema:
    return _obj(
        "foxglove.Pose",
        description,
        {"position": _xyz("foxglove.Vector3", "position in 3D space"), "orientation": _quat("orientation in 3D space")},
    )


def _primitive_list(title: str, description: str, props: dict[str, Schema], required: list[str]) -> Schema:
    return {"type": "array", "description": description, "items": _obj(title, description, props, required)}


_LINE = {
    "type": {
        "title": "foxglove.LineType",
        "description": "drawing primitive to use for lines",
        "oneOf": [
            {"title": "LINE_STRIP", "const": 0, "description": "connected segments 0-1, 1-2, ..."},
            {"title": "LINE_LOOP", "const": 1, "description": "closed polygon"},
            {"title": "LINE_LIST", "const": 2, "description": "separate segments 0-1, 2-3, ..."},
        ],
    },
    "pose": _pose("origin of the lines in the entity's frame"),
    "thickness": _num("line thickness"),
    "scale_invariant": _bool("thickness in screen pixels (true) or in world units (false)"),
    "points": {
        "type": "array",
        "description": "points along the line",
        "items": _xyz("foxglove.Point3", "a position in 3D space"),
    },
    "color": _color("solid color of the whole line (ignored if colors is non-empty)"),
    "colors": {"type": "array", "description": "per-point colors", "items": _color("a color in RGBA")},
    "indices": {
        "type": "array",
        "description": "indices into points and colors (empty: no indexing)",
        "items": {"type": "integer", "minimum": 0},
    },
}
_CYLINDER = {
    "pose": _pose("position of the centre and orientation of the cylinder (its axis is z)"),
    "size": _xyz("foxglove.Vector3", "size of the bounding box: diameters in x and y, height in z"),
    "bottom_scale": _num("0-1, ratio of the bottom diameter to size.x/size.y"),
    "top_scale": _num("0-1, ratio of the top diameter to size.x/size.y"),
    "color": _color("color of the cylinder"),
}
_ENTITY_ARRAYS = ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models")


def _scene_entity() -> Schema:
    props: dict[str, Schema] = {
        "timestamp": _time("timestamp of the entity"),
        "frame_id": _str("frame of reference"),
        "id": _str("identifier: replaces any prior entity on the same topic with the same id"),
        "lifetime": _duration("time after which the entity is removed (zero: until replaced)"),
        "frame_locked": _bool("follow frame_id as it moves (true) or stay in the fixed frame (false)"),
        "metadata": {
            "type": "array",
            "description": "key/value metadata of the entity",
            "items": _obj("foxglove.KeyValuePair", "a key and its value", {"key": _str("key"), "value": _str("value")}),
        },
    }
    for name in _ENTITY_ARRAYS:
        props[name] = {"type": "array", "description": f"{name} primitives", "items": {"type": "object"}}
    props["lines"] = _primitive_list("foxglove.LinePrimitive", "line primitives", _LINE, list(_LINE))
    props["cylinders"] = _primitive_list(
        "foxglove.CylinderPrimitive", "cylinder primitives", _CYLINDER, list(_CYLINDER)
    )
    return _obj("foxglove.SceneEntity", "a visual element in a 3D scene", props)


SCENE_UPDATE = _obj(
    "foxglove.SceneUpdate",
    "an update to the entities displayed in a 3D scene",
    {
        "deletions": {
            "type": "array",
            "description": "scene entities to delete",
            "items": _obj(
                "foxglove.SceneEntityDeletion",
                "command to remove previously published entities",
                {
                    "timestamp": _time("only matching entities earlier than this are deleted"),
                    "type": {
                        "title": "foxglove.SceneEntityDeletionType",
                        "description": "type of deletion",
                        "oneOf": [
                            {"title": "MATCHING_ID", "const": 0, "description": "the entity with this id"},
                            {"title": "ALL", "const": 1, "description": "all entities of the topic"},
                        ],
                    },
                    "id": _str("identifier which must match if type is MATCHING_ID"),
                },
            ),
        },
        "entities": {"type": "array", "description": "scene entities to add or replace", "items": _scene_entity()},
    },
)

FRAME_TRANSFORMS = _obj(
    "foxglove.FrameTransforms",
    "an array of transforms between frames",
    {
        "transforms": {
            "type": "array",
            "description": "the transforms",
            "items": _obj(
                "foxglove.FrameTransform",
                "a transform between two reference frames in 3D space",
                {
                    "timestamp": _time("timestamp of the transform"),
                    "parent_frame_id": _str("name of the parent frame"),
                    "child_frame_id": _str("name of the child frame"),
                    "translation": _xyz(
                        "foxglove.Vector3", "translation of the child frame's origin in the parent (mm)"
                    ),
                    "rotation": _quat("rotation of the child frame in the parent"),
                },
            ),
        },
    },
)

LOG = _obj(
    "foxglove.Log",
    "a log message",
    {
        "timestamp": _time("timestamp of the log message"),
        "level": {
            "title": "foxglove.LogLevel",
            "description": "log level",
            "oneOf": [
                {"title": t, "const": i, "description": t.lower()}
                for i, t in enumerate(("UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL"))
            ],
        },
        "message": _str("log message"),
        "name": _str("process or node name"),
        "file": _str("filename"),
        "line": _int("line number in the file", minimum=0, maximum=4294967295),
    },
)

_BY_TITLE: dict[str, Schema] = {
    s["title"]: s for s in (*WIRE.values(), JOINT_LIMITS, REJECTED, SCENE_UPDATE, FRAME_TRANSFORMS, LOG)
}


def for_key(name: str) -> Schema:
    """The schema of a wire key (``measured_js``) or a derived channel (``scene``); KeyError otherwise."""
    if name in WIRE:
        return copy.deepcopy(WIRE[name])
    return by_title(DERIVED[name])


def by_title(title: str) -> Schema:
    """A schema by its title (``wristctl.measured_js``, ``foxglove.SceneUpdate``); KeyError otherwise."""
    return copy.deepcopy(_BY_TITLE[title])


def titles() -> list[str]:
    """Every schema title this module defines."""
    return sorted(_BY_TITLE)
