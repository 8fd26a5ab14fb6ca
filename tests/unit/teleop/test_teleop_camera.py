"""Teleoperation in the endoscope camera's frame: with a rotated camera and a registered master, the tip moves in
the image the way the master's hand moves there.

The oracle is computed here from rotation matrices (Rodrigues' formula, numpy), independently of the mapping's
quaternions: the hand's axis (its z) moves, seen in the camera's frame, from a0 to a1; the tip is turned by the
smallest rotation taking a0 to a1, that rotation brought from the camera's frame to the wrist's base frame.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wristctl.config import ConfigError, load_config
from wristctl.config.controller import CameraFrame
from wristctl.kinematics import angles_to_direction
from wristctl.teleop.mapping import MasterMapping, TeleopState, registration_from
from wristctl.teleop.runner import TeleopRunner

RATE = 250.0
EZ = np.array([0.0, 0.0, 1.0])


def matrix(rotvec_deg) -> np.ndarray:
    """Rodrigues: the rotation matrix of a rotation vector in degrees."""
    r = np.radians(np.asarray(rotvec_deg, dtype=float))
    a = float(np.linalg.norm(r))
    if a < 1e-15:
        return np.eye(3)
    k = r / a
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(a) * K + (1.0 - math.cos(a)) * (K @ K)


def quaternion_of(R: np.ndarray) -> list[float]:
    """[w, x, y, z] of a rotation matrix (what a master publishes), by Shepperd's method."""
    t = np.trace(R)
    cands = [t, R[0, 0], R[1, 1], R[2, 2]]
    i = int(np.argmax(cands))
    if i == 0:
        w = math.sqrt(1.0 + t) / 2.0
        return [w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)]
    j, k = (i % 3) + 1, ((i + 1) % 3) + 1
    a, b, c = i - 1, j - 1, k - 1
    s = math.sqrt(1.0 + R[a, a] - R[b, b] - R[c, c]) * 2.0
    q = [0.0, 0.0, 0.0, 0.0]
    q[0] = (R[c, b] - R[b, c]) / s
    q[i] = s / 4.0
    q[j] = (R[b, a] + R[a, b]) / s
    q[k] = (R[c, a] + R[a, c]) / s
    return q


def smallest_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rotation matrix of the smallest turn taking unit a to unit b."""
    axis = np.cross(a, b)
    s, c = float(np.linalg.norm(axis)), float(np.dot(a, b))
    if s < 1e-15:
        return np.eye(3)
    return matrix(np.degrees(axis / s * math.atan2(s, c)))


def mapping(camera: CameraFrame) -> MasterMapping:
    cfg = load_config().controller.teleop
    cfg = dataclasses.replace(cfg, rate_hz=RATE, filter=dataclasses.replace(cfg.filter, kind="none"), camera=camera)
    return MasterMapping(cfg, scale=1.0)


def follow(m: MasterMapping, hand0: list[float], hand1: list[float], wrist: np.ndarray) -> np.ndarray:
    """Engage with the hand at hand0 and the wrist at `wrist`, move the hand to hand1: the goal direction."""
    t = 0.0
    m.controller_ready(t, True)
    m.operator_present(t, True)
    m.wrist(t, wrist)
    m.master(t, hand0)
    m.step(t)
    t += 1.0 / RATE
    m.master(t, hand0)
    m.clutch(t, True)
    assert m.step(t).state is TeleopState.FOLLOWING
    for _ in range(3):  # no filter: the goal is the hand's at once
        t += 1.0 / RATE
        m.master(t, hand1)
        step = m.step(t)
    assert step.goal is not None
    return angles_to_direction(*step.goal)


rotations = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).filter(lambda v: 0.05 < np.linalg.norm(v) <= 1.0)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(
    mount=rotations,
    mount_turn=st.floats(0.0, 180.0),
    registration=rotations,
    registration_turn=st.floats(0.0, 180.0),
    held=rotations,
    held_turn=st.floats(0.0, 180.0),
    move_axis=st.floats(0.0, 2 * math.pi),
    move_deg=st.floats(1.0, 60.0),
    roll_deg=st.floats(-90.0, 90.0),
    wrist_theta=st.floats(0.0, 0.6),
    wrist_phi=st.floats(-math.pi, math.pi),
)
def test_with_a_rotated_camera_the_tip_moves_in_the_image_as_the_hand_moves_there(
    mount,
    mount_turn,
    registration,
    registration_turn,
    held,
    held_turn,
    move_axis,
    move_deg,
    roll_deg,
    wrist_theta,
    wrist_phi,
):
    def rotvec(v, turn):
        return tuple(float(x) for x in np.asarray(v) / np.linalg.norm(v) * turn)

    camera = CameraFrame(registration_deg=rotvec(registration, registration_turn), mount_deg=rotvec(mount, mount_turn))
    R_bc, R_cm = matrix(camera.mount_deg), matrix(camera.registration_deg)
    # the hand as held at engage, then turned (in the master's frame) by a swing and a roll about its own axis
    H0 = matrix(rotvec(held, held_turn))
    a0_m = H0 @ EZ
    perp = np.cross(a0_m, [math.cos(move_axis), math.sin(move_axis), 0.3])
    perp /= np.linalg.norm(perp)
    H1 = matrix(np.degrees(perp) * move_deg / np.linalg.norm(perp)) @ H0 @ matrix(EZ * roll_deg)
    d0 = angles_to_direction(wrist_theta, wrist_phi)

    goal = follow(mapping(camera), quaternion_of(H0), quaternion_of(H1), d0)

    # the oracle, in the image: the hand's axis from a0 to a1 as the camera sees it (through the registration)
    a0_c, a1_c = R_cm @ H0 @ EZ, R_cm @ H1 @ EZ
    S_c = smallest_rotation(a0_c, a1_c)
    tip_c0 = R_bc.T @ d0  # the tip at engage, as the camera sees it
    expected_c = S_c @ tip_c0  # ... turned in the image as the hand's axis turned there
    assert np.allclose(R_bc.T @ goal, expected_c, atol=1e-9), (R_bc.T @ goal, expected_c)


def test_a_camera_rolled_a_quarter_turn_turns_a_hand_moving_right_in_the_image_into_the_tip_moving_right_in_it():
    """The case an operator sees: the camera rolled 90 deg about the view; the hand, held as the camera looks,
    tilts towards the image's right; the tip tilts towards the image's right too, which is the base's +y."""
    camera = CameraFrame(registration_deg=(0.0, 0.0, 0.0), mount_deg=(0.0, 0.0, 90.0))
    hand1 = quaternion_of(matrix((0.0, 20.0, 0.0)))  # about the image's y: its axis towards the image's +x
    goal = follow(mapping(camera), [1.0, 0.0, 0.0, 0.0], hand1, EZ)
    image_right = matrix(camera.mount_deg) @ np.array([1.0, 0.0, 0.0])
    assert np.allclose(image_right, [0.0, 1.0, 0.0], atol=1e-12)
    assert np.allclose(goal, [0.0, math.sin(math.radians(20.0)), math.cos(math.radians(20.0))], atol=1e-9), goal
    # taken as aligned (no camera), the same hand would tilt the tip towards the base's +x
    plain = follow(mapping(CameraFrame()), [1.0, 0.0, 0.0, 0.0], hand1, EZ)
    assert plain[0] > 0.3 and abs(plain[1]) < 1e-9


@settings(max_examples=200, deadline=None, derandomize=True)
@given(registration=rotations, turn=st.floats(0.0, 179.0))
def test_a_master_held_as_the_camera_looks_captures_the_registration_that_aligns_it(registration, turn):
    reg = tuple(float(x) for x in np.asarray(registration) / np.linalg.norm(registration) * turn)
    held = matrix(reg).T  # the camera's frame in the master's: the inverse of master -> camera
    captured = registration_from(quaternion_of(held))
    assert np.allclose(matrix(captured), matrix(reg), atol=1e-9), (captured, reg)
    assert np.linalg.norm(captured) <= 180.0 + 1e-9


@pytest.mark.parametrize(
    "line, match",
    [
        ("registration_deg = [0.0, 0.0]", r"teleop.camera.registration_deg: must have 3 elements, got 2"),
        ("registration_deg = [0.0, 0.0, 0.0, 0.0]", r"teleop.camera.registration_deg: must have 3 elements, got 4"),
        (
            "registration_deg = [150.0, 150.0, 0.0]",
            r"teleop.camera.registration_deg: \[150.0, 150.0, 0.0\] deg is a turn of 212.132 deg, beyond 180 deg: "
            r"write the same rotation as the turn of 147.868 deg the other way",
        ),
        ("registration_deg = [0.0, 0.0, 200.0]", r"teleop.camera.registration_deg\[2\]: .*200"),
        ('registration_deg = [0.0, "x", 0.0]', r"teleop.camera.registration_deg\[1\]"),
        ("mount_deg = [0.0, 0.0, nan]", r"teleop.camera.mount_deg\[2\]"),
        ("mount_deg = [0.0, 0.0, 0.0]\nroll_deg = 3.0", r"teleop.camera.roll_deg: unknown key"),
    ],
)
def test_the_camera_table_is_bounded_and_its_errors_name_the_key_and_the_value(cfgdir, line, match):
    p = cfgdir / "controller.toml"
    text = p.read_text()
    old = next(s for s in text.splitlines() if s.startswith(line.split(" =")[0] + " = "))
    p.write_text(text.replace(old, line))
    with pytest.raises(ConfigError, match=match):
        load_config(cfgdir)


def test_a_turn_within_half_a_turn_loads_whatever_its_components(cfgdir):
    p = cfgdir / "controller.toml"
    text = p.read_text()
    old = next(s for s in text.splitlines() if s.startswith("registration_deg = "))
    p.write_text(text.replace(old, "registration_deg = [120.0, -120.0, 30.0]"))
    assert load_config(cfgdir).controller.teleop.camera.registration_deg == (120.0, -120.0, 30.0)


def test_a_controller_toml_without_the_camera_table_takes_the_master_as_aligned(cfgdir):
    p = cfgdir / "controller.toml"
    text = p.read_text()
    start = text.index("[teleop.camera]")
    end = text.index("[teleop.filter]")
    p.write_text(text[:start] + text[end:])
    assert load_config(cfgdir).controller.teleop.camera == CameraFrame()


def test_teleop_status_shows_the_rotation_the_master_is_mapped_through():
    camera = CameraFrame(registration_deg=(0.0, 0.0, -30.0), mount_deg=(10.0, 0.0, 90.0))
    m = mapping(camera)
    said: list[dict] = []
    runner = TeleopRunner(None, m, m.cfg, status=said.append, source="mtm", log_events=False)  # type: ignore[arg-type]
    runner.report(m.state, "started")
    assert said[-1]["camera"] == {"registration_deg": [0.0, 0.0, -30.0], "mount_deg": [10.0, 0.0, 90.0]}


def test_a_rate_device_s_rate_is_mapped_through_the_camera_too():
    """A SpaceMouse on the operator's table, registered to a camera rolled a quarter turn: tilting its cap
    towards the image's right tilts the tip towards the image's right (the base's +y)."""
    m = mapping(CameraFrame(mount_deg=(0.0, 0.0, 90.0)))
    t = 0.0
    m.controller_ready(t, True)
    m.operator_present(t, True)
    m.wrist(t, EZ)
    m.rate(t, (0.0, 0.0, 0.0))
    m.step(t)
    t += 1.0 / RATE
    m.clutch(t, True)
    assert m.step(t).state is TeleopState.FOLLOWING
    m.rate(t, (0.0, math.radians(10.0), 0.0))  # about the device's (the image's) y: towards the image's +x
    for _ in range(int(RATE)):  # one second at 10 deg/s, no filter
        t += 1.0 / RATE
        step = m.step(t)
    goal = angles_to_direction(*step.goal)
    assert goal[1] > 0.1 and abs(goal[0]) < 1e-6, goal
