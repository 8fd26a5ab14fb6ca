"""The JSON Schemas of the recordings, the derived Foxglove channels and the MCAP writer (no zenoh)."""

from __future__ import annotations

import json
import math

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from wristctl.config import load_config
from wristctl.controller import protocol as P
from wristctl.controller.feedback import Feedback
from wristctl.controller.recorder import Session, SessionWriter, local_answer
from wristctl.kinematics import load_model
from wristctl.scenarios import schemas
from wristctl.scenarios.recording import RecordingWriter, read_mcap, write_mcap
from wristctl.scenarios.scene import Derive, SceneGeometry, rotation, scene_update, wire_curves


def _validator(schema: dict) -> jsonschema.protocols.Validator:
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema)


def _properties(schema: dict, path: str = ""):
    """(path, property schema) of every property of every object in a schema."""
    for name, sub in schema.get("properties", {}).items():
        yield f"{path}.{name}", sub
        yield from _properties(sub, f"{path}.{name}")
        if isinstance(sub.get("items"), dict):
            yield from _properties(sub["items"], f"{path}.{name}[]")


def test_every_schema_is_a_valid_json_schema_whose_fields_are_typed_and_described():
    assert set(schemas.WIRE) == set(P.COMMAND_KEYS + P.FEEDBACK_KEYS)
    for title in schemas.titles():
        s = schemas.by_title(title)
        _validator(s)
        assert s["title"] == title and s["type"] == "object" and s["description"]
        for path, sub in _properties(s):
            assert sub.get("description"), f"{title}{path}: no description"
            assert "type" in sub or "oneOf" in sub, f"{title}{path}: no type"


def _feedback_messages() -> list[tuple[str, dict]]:
    """What the controller's Feedback publishes in a few ticks (the real code path)."""
    from wristctl.controller.smoothing import Setpoint
    from wristctl.hal import AxisState, FaultCode, Lifecycle, MotorState

    cfg = load_config()
    model = load_model(cfg.wrist, "inconstant")
    out: list[tuple[str, dict]] = []
    fb = Feedback(
        model,
        tuple(cfg.wrist.limits.dl_max),
        lambda n, m: out.append((n, m)),
        wall=lambda: 1.8e9,
        clock=lambda: 0.0,
        feedback_rate_hz=200.0,
        state_rate_hz=1.0,
    )
    fb.state("ENABLED", True, False, None, 0.0)
    axes = (
        AxisState(1.0, 0.1, True, True, False, False, FaultCode.NONE, None),
        AxisState(0.5, 0.0, True, True, False, False, FaultCode.NONE, None),
    )
    st = MotorState(0.0, Lifecycle.ENABLED, axes)
    sp = Setpoint(position=(1.0, 0.5), velocity=(0.1, 0.0), acceleration=(0.0, 0.0))
    fb.joints_and_pose(0.0, st, sp, (1.0, 0.5), False, 7)
    return out


def test_the_controllers_feedback_validates_and_every_field_it_publishes_is_described():
    msgs = _feedback_messages()
    assert {n for n, _ in msgs} == {"operating_state", "measured_js", "setpoint_js", "measured_cp", "setpoint_cp"}
    for name, msg in msgs:
        s = schemas.for_key(name)
        _validator(s).validate(json.loads(P.encode(msg)))
        assert set(msg) <= set(s["properties"]), f"{name}: fields not in its schema: {set(msg) - set(s['properties'])}"


@pytest.mark.parametrize(
    "name,payload",
    [
        ("servo_cp", {"theta": 0.3, "phi": 1.0, "seq": 4, "stamp": 1.8e9}),
        ("servo_cp", {"direction": [0.1, 0.0, 1.0]}),
        ("move_cp", {"orientation": [1.0, 0.0, 0.0, 0.0]}),
        ("servo_jp", {"position": [1.0, -2.0], "seq": 1}),
        ("move_jp", {"position": [0.0, 0.0]}),
        ("state_command", {"command": "home"}),
    ],
)
def test_commands_the_controller_accepts_validate(name, payload):
    P.parse(name, json.dumps(payload).encode())
    _validator(schemas.for_key(name)).validate(payload)


@pytest.mark.parametrize(
    "name,payload",
    [
        ("servo_cp", {"theta": 0.3}),
        ("servo_cp", {"direction": [0, 0, 1], "theta": 0.1, "phi": 0.0}),
        ("servo_cp", {"direction": [0, 0, 1], "speed": 3}),
        ("servo_jp", {"position": [1.0]}),
        ("state_command", {"command": "jump"}),
    ],
)
def test_commands_the_controller_rejects_do_not_validate(name, payload):
    with pytest.raises(P.ProtocolError):
        P.parse(name, json.dumps(payload).encode())
    with pytest.raises(jsonschema.ValidationError):
        _validator(schemas.for_key(name)).validate(payload)


GEOMETRY = SceneGeometry.from_answer(local_answer())


def _pose_msg(q=(1.5, 0.7), stamp=1.8e9):
    cfg = load_config()
    model = load_model(cfg.wrist, "inconstant")
    p = model.forward(q)
    return {
        "stamp": stamp,
        "seq": 1,
        "position": p.position.tolist(),
        "orientation": p.quaternion.tolist(),
        "direction": p.direction.tolist(),
        "theta": p.theta,
        "phi": p.phi,
        "source": "model",
    }, p


def test_the_wires_run_from_the_base_holes_to_the_disk_holes_tangent_to_both():
    msg, pose = _pose_msg()
    curves = wire_curves(GEOMETRY, msg["position"], msg["orientation"], n=50)
    R = np.array(rotation(msg["orientation"]))
    np.testing.assert_allclose(R, pose.rotation, atol=1e-12)
    for i, a in enumerate(GEOMETRY.wire_angles):
        hole = GEOMETRY.r * np.array([math.cos(a), math.sin(a), 0.0])
        np.testing.assert_allclose(curves[i, 0], hole, atol=1e-12)
        np.testing.assert_allclose(curves[i, -1], pose.position + pose.rotation @ hole, atol=1e-12)
        t0 = curves[i, 1] - curves[i, 0]
        t1 = curves[i, -1] - curves[i, -2]
        assert np.dot(t0 / np.linalg.norm(t0), [0, 0, 1]) > 0.999
        assert np.dot(t1 / np.linalg.norm(t1), pose.direction) > 0.999
    # straight: four vertical wires of the free length
    straight = wire_curves(GEOMETRY, [0.0, 0.0, GEOMETRY.l0], [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(np.linalg.norm(straight[:, -1] - straight[:, 0], axis=1), GEOMETRY.l0)


def test_scene_update_is_a_valid_foxglove_scene_with_four_wires_and_a_disk():
    msg, pose = _pose_msg()
    goal = dict(msg, saturated=False)
    s = scene_update(GEOMETRY, msg, goal, wires=[1.5, 0.7, -1.5, -0.7])
    _validator(schemas.SCENE_UPDATE).validate(s)
    ents = {e["id"]: e for e in s["entities"]}
    assert set(ents) == {"wires", "disks", "goal"}
    assert [line["type"] for line in ents["wires"]["lines"]] == [0, 0, 0, 0]  # LINE_STRIP
    assert ents["wires"]["metadata"][2] == {"key": "dl3_mm", "value": "-1.5000"}
    disk, base = ents["disks"]["cylinders"]
    q = disk["pose"]["orientation"]
    np.testing.assert_allclose([q["w"], q["x"], q["y"], q["z"]], pose.quaternion)
    assert base["pose"]["position"]["z"] < 0 < disk["pose"]["position"]["z"]
    assert ents["disks"]["timestamp"] == {"sec": 1800000000, "nsec": 0}


def test_derive_throttles_the_scene_and_logs_state_changes_and_errors():
    d = Derive(GEOMETRY, scene_rate_hz=30.0)
    msg, _ = _pose_msg()
    out = []
    for k in range(200):  # one second at 200 Hz
        out += d.feed("measured_cp", dict(msg, stamp=1.8e9 + k / 200))
    scenes = [m for c, m in out if c == "scene"]
    assert 29 <= len(scenes) <= 31 and len([c for c, _ in out if c == "tf"]) == len(scenes)
    st = {"stamp": 1.8e9, "state": "ENABLED", "is_homed": False, "is_busy": False, "fault": None}
    a = d.feed("operating_state", st)
    b = d.feed("operating_state", dict(st, stamp=1.8e9 + 1))
    c = d.feed("operating_state", dict(st, state="FAULT", fault="axis 1: encoder signal lost"))
    e = d.feed("error", {"stamp": 1.8e9, "key": "wrist/servo_cp", "message": "stream stopped"})
    assert [x for x, _ in a] == ["joint_limits", "log"] and [x for x, _ in b] == ["joint_limits"]
    assert c[1][1]["level"] == 4 and "encoder signal lost" in c[1][1]["message"]
    assert e[0][1]["level"] == 3 and e[0][1]["message"] == "wrist/servo_cp: stream stopped"
    for ch, m in a + c + e + out[:2]:
        _validator(schemas.for_key(ch)).validate(m)
    assert d.feed("measured_cp", {"stamp": 1.8e9 + 5}) == []  # a partial message adds nothing


def test_session_routes_what_is_no_valid_message_to_rejected():
    s = Session(GEOMETRY)
    ok = s.feed("servo_cp", b'{"theta": 0.2, "phi": 0.0, "seq": 3, "stamp": 1800000000.5}', 1_800_000_000_600_000_000)
    assert ok[0].name == "servo_cp" and ok[0].publish_time == 1_800_000_000_500_000_000
    assert ok[0].log_time == 1_800_000_000_600_000_000
    for payload in (b'{"theta": 9, "phi": 0}', b"\xff\xfe", b"[1, 2]", b'{"direction": [0, 0, 0]}'):
        (r,) = s.feed("servo_cp", payload, 1)
        assert r.name == "rejected" and r.message["key"] == "servo_cp" and r.message["reason"]
        _validator(schemas.REJECTED).validate(r.message)
    (bad_fb,) = s.feed("measured_js", b"not json", 1)
    assert bad_fb.name == "rejected"


def test_a_session_file_validates_against_its_own_schemas_with_metadata_and_attachments(tmp_path):
    path = tmp_path / "s.mcap"
    answer = {**local_answer(), "rate_hz": 1000.0, "model": "inconstant"}
    with SessionWriter(path, "left", "test", answer=answer, scenario={"name": "t", "seed": 42}) as w:
        for name, msg in _feedback_messages():
            w.feed(name, P.encode(msg), int(1.8e18) + 2_000_000)
        w.feed("servo_cp", b'{"theta": 0.2, "phi": 0.0, "seq": 3}', int(1.8e18) + 3_000_000)
    with open(path, "rb") as f:
        r = make_reader(f)
        topics = set()
        for schema, channel, message in r.iter_messages():
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            _validator(json.loads(schema.data)).validate(json.loads(message.data))
            assert channel.topic.startswith("/left/")
            topics.add(channel.topic.rsplit("/", 1)[-1])
            if channel.topic == "/left/measured_js":
                assert message.publish_time == int(1.8e18) and message.log_time == int(1.8e18) + 2_000_000
        meta = {m.name: m.metadata for m in r.iter_metadata()}
        att = {a.name: a for a in r.iter_attachments()}
    assert {"scene", "tf", "log", "joint_limits", "measured_cp", "servo_cp"} <= topics
    assert meta["scenario"] == {"name": "t", "seed": "42"}
    assert json.loads(meta["configuration"]["rate_hz"]) == 1000.0 and meta["wristctl"]["prefix"] == "left"
    assert b"dl_max" in att["config/wrist.toml"].data and att["config/wrist.toml"].media_type == "application/toml"


def test_write_mcap_round_trip_with_receive_and_publish_times(tmp_path):
    msgs = [
        (1000.0 + i * 0.005 + 0.001, "/wrist/measured_js", {"stamp": 1000.0 + i * 0.005, "position": [i, -i]})
        for i in range(20)
    ]
    write_mcap(tmp_path / "r.mcap", msgs)
    back = list(read_mcap(tmp_path / "r.mcap"))
    assert [m for _, _, m in back] == [m for _, _, m in msgs]
    with open(tmp_path / "r.mcap", "rb") as f:
        first = next(iter(make_reader(f).iter_messages()))[2]
    assert first.log_time - first.publish_time == 1_000_000
    with pytest.raises(KeyError, match="no schema"):
        write_mcap(tmp_path / "x.mcap", [(1.0, "/wrist/unknown_key", {})])
    with RecordingWriter(tmp_path / "w.mcap") as w:
        w.write("/a/stats", "wristctl.stats", {"stamp": 1.0}, 5)
    assert w.counts == {"/a/stats": 1}


def test_the_shipped_foxglove_layout_is_the_generated_one_and_plots_channels_that_exist():
    import re

    from wristctl.config import DEFAULT_DIR
    from wristctl.controller.foxglove_live import layout

    shipped = (DEFAULT_DIR / "foxglove-layout.json").read_text()
    assert shipped == layout(), "regenerate: python -c 'from wristctl.controller.foxglove_live import layout; ...'"
    doc = json.loads(shipped)
    panels = re.findall(r'"panelType": "(\w+)"', shipped)
    assert sorted(panels) == ["Log", "Plot", "Plot", "Plot", "ThreeDee"] and doc["version"] == 1
    for path in re.findall(r'"value": "([^"]+)"', shipped):
        name, field = path.split("/")[2].split(".", 1)
        props = schemas.for_key(name)["properties"]
        assert re.split(r"[.\[]", field)[0] in props, path
