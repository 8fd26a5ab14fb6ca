"""The clutch mapping on a stepped clock (no zenoh, no real time), the tremor filters, and the rate devices'
decoders fed with the recordings in tests/data through the same function the device reader runs."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wristctl.config import ConfigError, load_config
from wristctl.kinematics import angles_to_direction, quaternion
from wristctl.teleop import gamepad as G
from wristctl.teleop import rate as R
from wristctl.teleop import runner as RUN
from wristctl.teleop import spacemouse as S
from wristctl.teleop.mapping import (
    MasterMapping,
    TeleopState,
    frequency_response,
    make_filter,
    q_from_rotvec,
    q_mul,
    q_to_rotvec,
    rotate,
    swing,
)
from wristctl.teleop.simulated import HandPath, Schedule

DATA = Path(__file__).resolve().parents[2] / "data"
RATE = 250.0


def teleop_cfg(kind: str = "none", **kw):
    cfg = load_config().controller.teleop
    return dataclasses.replace(cfg, rate_hz=RATE, filter=dataclasses.replace(cfg.filter, kind=kind), **kw)


class Clock:
    """Steps a mapping at the stream rate; the master orientation is a function of time."""

    def __init__(self, m: MasterMapping, wrist=(0.0, 0.0, 1.0)) -> None:
        self.m = m
        self.t = 0.0
        self.wrist = np.asarray(wrist, dtype=float)
        m.controller_ready(0.0, True)
        m.operator_present(0.0, True)
        m.wrist(0.0, self.wrist)

    def run(self, seconds: float, master, follow_wrist: bool = True):
        """Step for `seconds`; the wrist's measured direction follows the goals when `follow_wrist`."""
        out = []
        for _ in range(round(seconds * RATE)):
            self.t += 1.0 / RATE
            self.m.master(self.t, master(self.t))
            s = self.m.step(self.t)
            if s.goal is not None and follow_wrist:
                self.wrist = angles_to_direction(*s.goal)
                self.m.wrist(self.t, self.wrist)
            out.append((self.t, s))
        return out


def ry(angle_deg: float) -> np.ndarray:
    return q_from_rotvec(np.array([0.0, math.radians(angle_deg), 0.0]))


def along_arc(a, b, fraction: float) -> np.ndarray:
    """The point `fraction` of the way from unit vector a to b on their great circle (scaling the swing)."""
    a, b = np.asarray(a, float) / np.linalg.norm(a), np.asarray(b, float) / np.linalg.norm(b)
    om = math.acos(max(-1.0, min(1.0, float(a @ b))))
    return (math.sin((1 - fraction) * om) * a + math.sin(fraction * om) * b) / math.sin(om)


def angle(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return math.degrees(math.acos(max(-1.0, min(1.0, float(a @ b / np.linalg.norm(a) / np.linalg.norm(b))))))


def test_nothing_streams_before_the_clutch_engages():
    m = MasterMapping(teleop_cfg())
    s = m.step(0.0)
    assert s.state is TeleopState.WAITING and s.goal is None
    c = Clock(m)
    assert all(s.goal is None for _, s in c.run(0.5, lambda t: ry(10 * t)))


def test_follows_the_relative_rotation_scaled_and_holds_while_clutched():
    m = MasterMapping(teleop_cfg(), scale=0.5)
    start = np.array([0.3, 0.1, 1.0])
    c = Clock(m, wrist=start)
    m.master(0.0, ry(20.0))  # the master is somewhere: only its motion since engage counts
    m.clutch(0.0, True)
    out = c.run(1.0, lambda t: q_mul(ry(40.0 * t), ry(20.0)))
    first = out[0][1]
    assert first.events == ("operator present: engage the clutch to follow", first.events[1])
    assert first.events[1].startswith("clutch engaged: following at scale 0.5")
    assert angle(angles_to_direction(*first.goal), start) < 1e-6  # captured at this step: no jump
    # by 1 s the master has turned 40 deg about y since the first step (where it was captured): the
    # tip goes half way along the arc that rotation would take it (the swing, scaled; the part about
    # the tip axis is roll, dropped)
    turned = 40.0 * (1.0 - 1.0 / RATE)
    expect = along_arc(start, rotate(ry(turned), start / np.linalg.norm(start)), 0.5)
    assert angle(angles_to_direction(*out[-1][1].goal), expect) < 1e-6
    # clutch out: the master turns 30 deg more, the wrist holds the last goal
    held = out[-1][1].goal
    m.clutch(c.t, False)
    out = c.run(1.0, lambda t: q_mul(ry(40.0 + 30.0 * (t - 1.0)), ry(20.0)))
    assert out[0][1].state is TeleopState.CLUTCHED and "clutch released" in out[0][1].events[0]
    assert all(s.goal == held for _, s in out)
    # clutch in again: no jump, then the motion since this engage counts
    m.clutch(c.t, True)
    out = c.run(0.5, lambda t: q_mul(ry(70.0 - 20.0 * (t - 2.0)), ry(20.0)))
    assert angle(angles_to_direction(*out[0][1].goal), angles_to_direction(*held)) < 1e-6
    h = angles_to_direction(*held)
    expect = along_arc(h, rotate(ry(-20.0 * (0.5 - 1.0 / RATE)), h), 0.5)
    assert angle(angles_to_direction(*out[-1][1].goal), expect) < 1e-6


def test_master_roll_is_dropped():
    tip = angles_to_direction(math.radians(30.0), math.radians(60.0))
    m = MasterMapping(teleop_cfg(), scale=1.0)
    c = Clock(m, wrist=tip)
    held = q_from_rotvec([math.radians(40.0), 0.0, 0.0])  # the master held at 40 deg from the wrist's axis
    axis = rotate(held, np.array([0.0, 0.0, 1.0]))
    m.master(0.0, held)
    m.clutch(0.0, True)
    # a roll about the master's own axis, a whole turn: the tip does not move
    out = c.run(1.0, lambda t: q_mul(q_from_rotvec(axis * math.radians(360.0 * t)), held))
    assert max(angle(angles_to_direction(*s.goal), tip) for _, s in out) < 1e-6
    # roll plus a swing of the master's axis: only the swing moves the tip, by the swing's angle
    sw = np.cross(axis, [0.0, 1.0, 0.0])
    sw = sw / np.linalg.norm(sw) * math.radians(10.0)
    q = q_mul(q_from_rotvec(sw), q_mul(q_from_rotvec(axis * math.radians(45.0)), held))
    assert np.allclose(q_to_rotvec(swing(q_mul(q, [held[0], -held[1], -held[2], -held[3]]), axis)), sw, atol=1e-9)
    moved = angle(angles_to_direction(*m.expected(q, held, tip)), tip)
    assert 0.0 < moved <= 10.0 + 1e-6  # the swing's rotation turns the tip by at most its angle


@pytest.mark.parametrize("kind", ["bandstop", "lowpass", "one_euro", "none"])
def test_a_master_held_at_an_angle_to_the_wrist_rolls_about_its_own_axis_without_moving_the_tip(kind):
    m = MasterMapping(teleop_cfg(kind), scale=0.5)
    c = Clock(m, wrist=(0.0, 0.0, 1.0))  # the wrist straight
    q0 = q_from_rotvec([math.radians(40.0), 0.0, 0.0])  # the master tilted 40 deg about x
    m.master(0.0, q0)
    m.clutch(0.0, True)
    out = c.run(2.0, lambda t: q_mul(q0, q_from_rotvec([0.0, 0.0, math.radians(45.0 * t)])), follow_wrist=False)
    worst = max(angle(angles_to_direction(*s.goal), (0.0, 0.0, 1.0)) for _, s in out)
    assert worst < 1e-3, f"{kind}: a roll of the master about its own axis moved the tip {worst:.2f} deg"


def test_presence_lost_stops_with_one_event_and_return_needs_a_new_engagement():
    m = MasterMapping(teleop_cfg())
    c = Clock(m)
    m.master(0.0, [1, 0, 0, 0])
    m.clutch(0.0, True)
    c.run(0.5, lambda t: ry(10.0 * t))
    m.operator_present(c.t, False)
    out = c.run(0.5, lambda t: ry(5.0))
    events = [e for _, s in out for e in s.events]
    assert len(events) == 1 and events[0].startswith("operator left: streaming stopped")
    m.operator_present(c.t, False)  # a second report of the same changes nothing
    assert all(s.goal is None and s.state is TeleopState.WAITING for _, s in out)
    m.operator_present(c.t, True)  # back, with the clutch still held: nothing moves
    out = c.run(0.5, lambda t: ry(20.0 * t))
    assert all(s.goal is None for _, s in out)
    assert [e for _, s in out for e in s.events] == ["operator present: engage the clutch to follow"]
    m.clutch(c.t, False)
    m.clutch(c.t, True)
    out = c.run(0.1, lambda t: ry(20.0))
    assert out[0][1].state is TeleopState.FOLLOWING


def test_controller_not_ready_and_silent_master_stop_the_stream():
    m = MasterMapping(teleop_cfg())
    c = Clock(m)
    m.master(0.0, [1, 0, 0, 0])
    m.clutch(0.0, True)
    c.run(0.2, lambda t: ry(t))
    m.controller_ready(c.t, False, "state PAUSED")
    s = m.step(c.t + 0.004)
    assert s.goal is None and "controller not ready (state PAUSED)" in s.events[0]
    # a master that falls silent for longer than master_timeout_s
    m.controller_ready(c.t, True)
    m.clutch(c.t, False)
    m.clutch(c.t, True)
    c.run(0.1, lambda t: ry(t))
    t = c.t
    assert m.step(t + 0.15).goal is not None  # master_timeout_s is 0.2 s
    s = m.step(t + 0.25)
    assert s.goal is None and s.events[0].startswith("master silent for 250 ms")
    # engaging without a wrist direction or master sample is refused with a reason
    m2 = MasterMapping(teleop_cfg())
    m2.operator_present(0.0, True)
    m2.controller_ready(0.0, True)
    m2.clutch(0.0, True)
    s = m2.step(0.0)
    assert s.goal is None and s.events[-1] == "clutch engaged but ignored: no master sample yet"


def test_saturation_is_reported_once_each_way():
    m = MasterMapping(teleop_cfg())
    c = Clock(m)
    m.master(0.0, [1, 0, 0, 0])
    m.clutch(0.0, True)
    c.run(0.1, lambda t: ry(t))
    m.saturated(c.t, True)
    out = c.run(0.2, lambda t: ry(t))
    m.saturated(c.t, False)
    out += c.run(0.2, lambda t: ry(t))
    events = [e for _, s in out for e in s.events]
    assert len(events) == 2 and events[0].startswith("saturated at the workspace boundary")
    assert events[1] == "back within the workspace"


def test_rate_input_integrates_and_starts_without_a_jump():
    m = MasterMapping(teleop_cfg(), scale=0.5)
    m.controller_ready(0.0, True)
    m.operator_present(0.0, True)
    m.wrist(0.0, [0, 0, 1])
    m.rate(0.0, R.tilt_rate(1.0, 0.0, math.radians(20.0)))  # towards +x at 20 deg/s
    m.clutch(0.0, True)
    goals = [m.step(k / RATE).goal for k in range(0, 251)]
    assert goals[0] == pytest.approx((0.0, 0.0), abs=1e-12)
    assert math.degrees(goals[-1][0]) == pytest.approx(10.0, abs=1e-6)  # 1 s x 20 deg/s x 0.5
    assert goals[-1][1] == pytest.approx(0.0, abs=1e-9)


def test_the_keyboard_as_a_master_reproduces_its_tilt_exactly():
    m = MasterMapping(teleop_cfg(), scale=1.0)
    c = Clock(m)
    m.master(0.0, quaternion(0.0, 0.0))
    m.clutch(0.0, True)
    th, ph = math.radians(20.0), math.atan2(10.0, 20.0)
    out = c.run(0.04, lambda t: quaternion(0.0, 0.0) if t < 0.01 else quaternion(th, ph))
    assert out[0][1].goal == (0.0, 0.0)
    assert out[-1][1].goal == pytest.approx((th, ph), abs=1e-12)


# ------------------------------------------------------------------------ tremor filters


def _through_mapping(kind: str, f_hz: float, amp_deg: float, seconds: float = 4.5, **filt):
    cfg = teleop_cfg(kind)
    if filt:
        cfg = dataclasses.replace(cfg, filter=dataclasses.replace(cfg.filter, **filt))
    m = MasterMapping(cfg, scale=1.0)
    c = Clock(m)
    m.master(0.0, [1, 0, 0, 0])
    m.clutch(0.0, True)
    out = c.run(seconds, lambda t: ry(amp_deg * math.sin(2 * math.pi * f_hz * t)), follow_wrist=False)
    t = np.array([t for t, _ in out])
    tilt = np.array([math.degrees(s.goal[0]) * math.cos(s.goal[1]) for _, s in out])  # signed tilt about y
    keep = t > 1.5 + 0.5 / RATE  # a whole number of periods of every frequency tested
    phasor = np.exp(-2j * math.pi * f_hz * t[keep])
    x = (amp_deg * np.sin(2 * math.pi * f_hz * t[keep]) * phasor).mean()
    y = (tilt[keep] * phasor).mean()
    return abs(x / y), -np.angle(y / x) / (2 * math.pi * f_hz)


def test_bandstop_attenuates_tremor_tenfold_with_little_lag_at_1hz():
    for f in (8.0, 9.0, 10.0, 11.0, 12.0):
        att, _ = _through_mapping("bandstop", f, 0.5)
        assert att >= 10.0, (f, att)
    att10, _ = _through_mapping("bandstop", 10.0, 0.5)
    assert att10 >= 30.0
    gain1, lag1 = _through_mapping("bandstop", 1.0, 20.0)
    assert abs(1 / gain1 - 1) < 0.01 and lag1 <= 0.030, (gain1, lag1)
    # the design's own figures agree with the time domain
    f = make_filter(teleop_cfg("bandstop"))
    assert 1 / abs(frequency_response(f, 10.0, RATE)) == pytest.approx(att10, rel=0.02)


def test_lowpass_and_one_euro_trade_off_more_lag_for_the_same_attenuation():
    att, _ = _through_mapping("lowpass", 10.0, 0.5, stopband_hz=(8.0, 12.5), order=4)
    _, lag = _through_mapping("lowpass", 1.0, 20.0, stopband_hz=(8.0, 12.5), order=4)
    assert att >= 10.0 and lag > 0.030  # >= 10x from 8 Hz up costs a low-pass more than 40 ms at 1 Hz
    att_e, _ = _through_mapping("one_euro", 10.0, 0.5)
    assert att_e > 3.0  # a tremor-only hold: at its slowest cutoff


def test_bandstop_step_starts_at_rest_and_settles():
    f = make_filter(teleop_cfg("bandstop"))
    y = np.array([f(np.array([1.0, 0.0, 0.0]))[0] for _ in range(int(RATE))])
    assert abs(y[-1] - 1.0) < 1e-3 and y.max() < 1.25 and y.min() > -0.25


# ------------------------------------------------------------------------ configuration


@pytest.mark.parametrize(
    "old, new, match",
    [
        ('kind = "bandstop"', 'kind = "butter"', r"teleop.filter.kind: 'butter' is not one of"),
        ("scale = 0.5 ", "scale = 1.5 ", r"teleop.scale: must be <= 1.0|teleop.scale: 1.5"),
        ("deadband = 0.08", "deadband = 0.08\nsmoothing = 1", r"teleop.smoothing: unknown key"),
        ("stopband_hz = [7.5, 12.5]", "stopband_hz = [12.5, 7.5]", r"teleop.filter.stopband_hz: must be strictly"),
    ],
)
def test_teleop_table_is_strict(tmp_path, old, new, match):
    from wristctl.config import DEFAULT_DIR

    for f in DEFAULT_DIR.iterdir():
        if f.is_file() and f.suffix != ".py":
            (tmp_path / f.name).write_bytes(f.read_bytes())
    p = tmp_path / "controller.toml"
    text = p.read_text()
    assert old in text
    p.write_text(text.replace(old, new, 1))
    with pytest.raises(ConfigError, match=match):
        load_config(tmp_path)


# ------------------------------------------------------------------------ rate devices, from recordings


class Pushes:
    """Stands in for the runner: keeps what the device reader pushes."""

    def __init__(self) -> None:
        self.items: list[tuple[str, object]] = []

    def push(self, kind, value, wall=None) -> None:
        self.items.append((kind, value))

    def of(self, kind):
        return [v for k, v in self.items if k == kind]


@pytest.mark.parametrize("name", ["spacemouse-separate.jsonl", "spacemouse-combined.jsonl"])
def test_spacemouse_recording_decodes_to_clutch_and_tilt_rate(name):
    cfg = teleop_cfg()
    header, records = R.read_recording(DATA / name)
    dec = S.SpaceMouseDecoder(math.radians(cfg.max_rate_deg_s), cfg.deadband)
    pushes = Pushes()
    R.feed_device(pushes, dec, (r for _, r in S.spacemouse_reports(records)), R.threading.Event())
    assert pushes.of("clutch") == [True, False]
    assert pushes.of("present") == [True, False]  # the last: the recording ended (the device went away)
    rates = np.array(pushes.of("rate"))
    peak = rates[np.argmax(np.abs(rates[:, 1]))]
    # rx 210 of 350 counts, deadband 0.08: (0.6 - 0.08) / 0.92 of 45 deg/s about +y (towards +x); no roll
    assert math.degrees(peak[1]) == pytest.approx(45.0 * (0.6 - 0.08) / 0.92, rel=1e-3)
    assert peak[0] == 0.0 and np.all(rates[:, 2] == 0.0)  # ry -12 counts is inside the deadband; rz dropped
    assert tuple(rates[-1]) == (0.0, 0.0, 0.0)


def test_spacemouse_ignores_unknown_and_short_reports():
    dec = S.SpaceMouseDecoder(1.0, 0.0)
    for r in (b"", bytes([9, 1, 2, 3]), bytes([2, 1])):
        dec.feed(r)
    assert dec.reports == 0 and dec.state() == R.DeviceState((0.0, 0.0, 0.0), False, False)


def test_gamepad_recording_decodes_to_presence_clutch_and_tilt_rate():
    cfg = teleop_cfg()
    header, records = R.read_recording(DATA / "gamepad-xbox.jsonl")
    dec = G.GamepadDecoder(G.gamepad_absinfo(header), math.radians(cfg.max_rate_deg_s), cfg.deadband)
    pushes = Pushes()
    R.feed_device(pushes, dec, ((ty, c, v) for _, ty, c, v in G.gamepad_events(records)), R.threading.Event())
    assert pushes.of("present") == [False, True, False, False]
    assert pushes.of("clutch") == [False, True, False]
    rates = np.array(pushes.of("rate"))
    # stick up -20000 of 32767.5 -> ux 0.610, after the deadband (0.610 - 0.08) / 0.92 of 45 deg/s
    ux = (20000 + 0.5) / 32767.5
    assert math.degrees(rates[:, 1].max()) == pytest.approx(45.0 * (ux - 0.08) / 0.92, rel=1e-3)
    assert np.all(rates[:, 0] == 0.0)  # the small sideways deflection stays inside the deadband


def test_gamepad_clutch_needs_presence_and_drops_with_it():
    dec = G.GamepadDecoder({5: (0, 255)}, 1.0, 0.0)
    dec.feed(G.EV_KEY, G.BTN_SOUTH, 1)
    assert not dec.clutch  # A without the trigger does nothing
    dec.feed(G.EV_KEY, G.BTN_TR2, 1)
    dec.feed(G.EV_KEY, G.BTN_SOUTH, 1)
    assert dec.present and dec.clutch
    dec.feed(G.EV_KEY, G.BTN_TR2, 0)
    assert not dec.present and not dec.clutch


# ------------------------------------------------------------------------ the simulated master


def test_simulated_hand_is_seeded_smooth_and_trembles_near_10hz():
    a, b = HandPath(seed=3), HandPath(seed=3)
    t = np.arange(0.0, 15.0, 1.0 / RATE)
    qa = np.array([a.orientation(x) for x in t[:500]])
    assert np.array_equal(qa, np.array([b.orientation(x) for x in t[:500]]))
    assert not np.array_equal(qa, np.array([HandPath(seed=4).orientation(x) for x in t[:500]]))
    vol = np.array([a.voluntary(x) for x in t])
    assert 10.0 < math.degrees(np.abs(vol[:, :2]).max()) < 45.0
    tr = np.array([a.tremor(x)[0] for x in t])
    spec = np.abs(np.fft.rfft(tr))
    freqs = np.fft.rfftfreq(len(tr), 1.0 / RATE)
    assert 8.0 <= freqs[np.argmax(spec)] <= 12.0
    s = Schedule()
    assert s.at(0.2) == (False, False) and s.at(2.0) == (True, True) and s.at(10.0) == (True, False)
    assert s.at(19.0) == (False, False) and s.at(22.0) == (True, True)


class Latest:
    """What a WristClient holds: the newest message of each feedback key, and the servo goals sent."""

    def __init__(self) -> None:
        self.values: dict[str, dict] = {}
        self.sent: list[tuple[float, float]] = []

    def latest(self, name: str):
        v = self.values.get(name)
        return None if v is None else type("Fb", (), {"value": v, "age": 0.0})()

    def servo_cp(self, theta: float, phi: float, stamp: float) -> None:
        self.sent.append((theta, phi))


def test_the_clutch_never_engages_on_a_measurement_older_than_the_state_that_made_the_controller_ready():
    """Right after a homing the newest measured_cp may be from before it (the streams travel on a lower
    priority than operating_state): an engagement then would offset the wrist by the pre-homing pose."""
    from wristctl.controller import protocol as P

    client = Latest()
    runner = RUN.TeleopRunner(client, MasterMapping(teleop_cfg()), teleop_cfg(), log_events=False)
    tilted = angles_to_direction(math.radians(5.0), math.radians(90.0)).tolist()
    client.values[P.OPERATING_STATE] = {
        "stamp": 10.0,
        "state": "ENABLED",
        "is_homed": False,
        "is_busy": True,
        "fault": None,
    }
    client.values[P.MEASURED_CP] = {"stamp": 10.5, "direction": tilted}
    runner.push("present", True)
    runner.push("orientation", quaternion(0.0, 0.0))
    runner.tick(0.0)
    assert not runner.mapping.ready
    # homed at 11.0; the newest measurement is still the tilted one of 10.5
    client.values[P.OPERATING_STATE] = {
        "stamp": 11.0,
        "state": "ENABLED",
        "is_homed": True,
        "is_busy": False,
        "fault": None,
    }
    runner.tick(0.004)
    assert not runner.mapping.ready
    runner.push("clutch", True)
    runner.tick(0.008)
    assert runner.mapping.state is not TeleopState.FOLLOWING and client.sent == []
    # the heartbeat (same state, a newer stamp) is no change: a measurement of 11.2 is newer than the change
    client.values[P.OPERATING_STATE] = {
        "stamp": 12.0,
        "state": "ENABLED",
        "is_homed": True,
        "is_busy": False,
        "fault": None,
    }
    client.values[P.MEASURED_CP] = {"stamp": 11.2, "direction": [0.0, 0.0, 1.0]}
    runner.tick(0.012)
    assert runner.mapping.ready
    runner.push("clutch", False)
    runner.tick(0.016)
    runner.push("clutch", True)
    runner.push("orientation", quaternion(0.0, 0.0))
    runner.tick(0.020)
    assert runner.mapping.state is TeleopState.FOLLOWING
    theta, _ = client.sent[-1]
    assert abs(theta) < 1e-9  # engaged at the homed pose, not at the 5 deg tilt


@pytest.mark.parametrize("stamp", [math.nan, math.inf, -math.inf, 1e300, 1e17, -1e17])
def test_a_master_sample_stamped_off_any_clock_is_refused_and_the_stream_goes_on(stamp):
    import threading

    m = MasterMapping(teleop_cfg("bandstop"), scale=0.5)
    c = Clock(m)
    m.master(0.0, ry(0.0), sampled=0.0)
    m.clutch(0.0, True)
    for k in range(1, 101):  # following, the master's stamps on its own clock
        c.t = k / RATE
        m.master(c.t, ry(10.0 * c.t), sampled=c.t)
        m.step(c.t)
    before = m.step(c.t + 0.5 / RATE).goal
    raised: list[Exception] = []

    def bad() -> None:
        try:
            m.master(c.t, ry(10.0 * c.t), sampled=stamp)
        except ValueError as e:
            raised.append(e)

    th = threading.Thread(target=bad, daemon=True)  # a grid stepped along such a clock would never end
    th.start()
    th.join(10.0)
    assert not th.is_alive(), f"a sample stamped {stamp!r} did not return"
    assert len(raised) == 1 and "stamp" in str(raised[0])
    assert m.step(c.t + 0.6 / RATE).goal == before  # the refused sample changed nothing
    c.t += 1.0 / RATE
    m.master(c.t, ry(10.0 * c.t), sampled=c.t)
    after = m.step(c.t)
    assert after.state is TeleopState.FOLLOWING and after.goal != before


def test_presence_lost_and_back_between_two_steps_still_stops_and_needs_a_new_engagement():
    m = MasterMapping(teleop_cfg())
    c = Clock(m)
    m.master(0.0, [1, 0, 0, 0])
    m.clutch(0.0, True)
    assert c.run(0.5, lambda t: ry(10.0 * t))[-1][1].state is TeleopState.FOLLOWING
    m.operator_present(c.t, False)
    m.operator_present(c.t + 0.001, True)  # back 1 ms later, before the stream's next step
    out = c.run(0.5, lambda t: ry(10.0 * t))
    events = [e for _, s in out for e in s.events]
    assert events[0].startswith("operator left: streaming stopped")
    assert events[1:] == ["operator present: engage the clutch to follow"]
    assert all(s.goal is None and s.state is TeleopState.WAITING for _, s in out)
    m.clutch(c.t, False)
    m.clutch(c.t, True)
    assert c.run(0.1, lambda t: ry(5.0))[0][1].state is TeleopState.FOLLOWING


@pytest.mark.parametrize("kind", ["bandstop", "lowpass", "one_euro", "none"])
def test_a_master_rolling_about_its_own_axis_past_half_a_turn_does_not_move_the_tip(kind):
    m = MasterMapping(teleop_cfg(kind), scale=1.0)
    c = Clock(m, wrist=(0.0, 0.0, 1.0))
    m.master(0.0, [1, 0, 0, 0])
    m.clutch(0.0, True)
    c.run(0.5, lambda t: ry(20.0 * min(1.0, max(0.0, t - 0.1) / 0.3)), follow_wrist=False)  # engaged at rest
    settled = c.run(1.0, lambda t: ry(20.0), follow_wrist=False)[-1][1].goal  # the filter settles at the tilt
    # then two whole turns about the master's own (tilted) tool axis: its axis, and so the tip's, stays put
    t0 = c.t
    out = c.run(4.0, lambda t: q_mul(ry(20.0), q_from_rotvec([0.0, 0.0, math.pi * (t - t0)])), follow_wrist=False)
    tilted = angles_to_direction(*settled)
    assert math.degrees(settled[0]) == pytest.approx(20.0, abs=0.5)
    worst = max(angle(angles_to_direction(*s.goal), tilted) for _, s in out)
    assert worst < 0.05, f"{kind}: the tip moved {worst:.2f} deg while the master only rolled"


def test_the_clutch_back_in_goes_on_from_the_held_goal_while_the_wrist_still_lags_behind_it():
    m = MasterMapping(teleop_cfg("bandstop"), scale=1.0)
    c = Clock(m, wrist=(0.0, 0.0, 1.0))
    m.master(0.0, [1, 0, 0, 0])
    m.clutch(0.0, True)
    c.run(40.0 / 300.0, lambda t: ry(min(40.0, 300.0 * t)), follow_wrist=False)  # fast: the wrist lags
    c.run(0.02, lambda t: ry(40.0), follow_wrist=False)
    for gap in (0.01, 0.0):  # released and pressed again 10 ms later, then within one step
        held = c.run(1.0 / RATE, lambda t: ry(40.0), follow_wrist=False)[-1][1].goal
        m.clutch(c.t, False)
        if gap:
            out = c.run(gap, lambda t: ry(40.0), follow_wrist=False)
            assert out[0][1].state is TeleopState.CLUTCHED
        m.clutch(c.t, True)
        out = c.run(0.5, lambda t: ry(40.0), follow_wrist=False)  # the master at rest
        assert out[0][1].state is TeleopState.FOLLOWING
        m.wrist(c.t, (0.0, 0.0, 1.0))  # the measured tip, far behind: not where the stream goes on from
        worst = max(angle(angles_to_direction(*s.goal), angles_to_direction(*held)) for _, s in out)
        assert worst < 1e-6, f"gap {gap}: the goal left the held one by {worst:.3f} deg with the master at rest"


def test_a_rate_device_that_falls_silent_while_deflected_stops_turning_the_wrist():
    cfg = teleop_cfg()
    m = MasterMapping(cfg, scale=0.5, rate_hold_s=cfg.master_timeout_s)
    m.controller_ready(0.0, True)
    m.operator_present(0.0, True)
    m.wrist(0.0, [0, 0, 1])
    m.rate(0.0, R.tilt_rate(1.0, 0.0, math.radians(20.0)))  # the last report: deflected, 20 deg/s
    m.clutch(0.0, True)
    steps = [m.step(k / RATE) for k in range(0, 251)]  # 1 s without a report
    theta = [math.degrees(s.goal[0]) for s in steps]
    events = [e for s in steps for e in s.events if "silent" in e]
    assert len(events) == 1 and "rate is taken as zero" in events[0]
    held = cfg.master_timeout_s * 20.0 * 0.5
    assert theta[-1] == pytest.approx(held, abs=20.0 * 0.5 / RATE + 1e-9)  # turned for the hold only, then holds
    assert theta[-1] == theta[-100]


class _Pushes:
    """What a device reader hands the teleoperation runner (its `push`), recorded."""

    def __init__(self) -> None:
        self.items: list[tuple[str, object]] = []

    def push(self, kind: str, value: object, wall: float | None = None) -> None:
        self.items.append((kind, value))


def test_each_spacemouse_report_hands_its_rate_on_and_a_device_that_fails_leaves_the_operator_gone():
    import struct
    import threading

    cfg = load_config().controller.teleop
    tilted = bytes([2]) + struct.pack("<3h", 300, 0, 0)  # the cap held still, deflected: the same report
    moved = bytes([1]) + struct.pack("<3h", 5, 0, 0)  # a translation report: no sign of the rotation's life
    reports = [bytes([3, 1, 0])] + [tilted] * 20 + [moved] * 30

    def failing():
        yield from reports
        raise OSError("the device was unplugged")

    out = _Pushes()
    dec = S.SpaceMouseDecoder(math.radians(cfg.max_rate_deg_s), cfg.deadband)
    with pytest.raises(OSError):
        R.feed_device(out, dec, failing(), threading.Event())  # type: ignore[arg-type]
    rates = [v for k, v in out.items if k == "rate"]
    assert len(rates) == 1 + 20 + 1  # the button report, every rotation report (not the others), the zero at the end
    assert all(r == rates[1] and any(r) for r in rates[1:-1])
    assert out.items[-2:] == [("present", False), ("rate", (0.0, 0.0, 0.0))]


@pytest.mark.parametrize("rate", [26.0, 39.0])
def test_a_stream_rate_whose_period_one_lost_sample_would_trip_the_watchdog_is_refused(rate):
    import argparse

    from wristctl.teleop.drive import teleop_config as _teleop_config

    served = {"command_timeout_s": 0.05}
    with pytest.raises(ConfigError, match="more than half of 50 ms, the running controller's command_timeout_s"):
        _teleop_config(argparse.Namespace(filter=None, rate=rate), served)
    assert _teleop_config(argparse.Namespace(filter=None, rate=40.0), served).rate_hz == 40.0


@settings(max_examples=100, deadline=None, derandomize=True, database=None)
@given(
    timeout=st.floats(min_value=0.002, max_value=1.0),
    rate=st.floats(min_value=1e-3, max_value=1e5, allow_nan=False, allow_infinity=False),
)
def test_the_stream_rate_is_checked_against_the_running_controller_s_timeout(timeout, rate):
    """`wristctl teleop --rate` was checked against the embedded default's command_timeout_s, not the running
    controller's (which it serves on config): a controller run with a 20 ms watchdog took a 60 Hz stream."""
    import argparse

    from wristctl.teleop.drive import teleop_config as _teleop_config

    try:
        cfg = _teleop_config(argparse.Namespace(filter=None, rate=rate, prefix=None), {"command_timeout_s": timeout})
    except ConfigError as e:
        assert str(e).startswith(f"--rate {rate!r}: teleop."), e
        return
    assert 1.0 / cfg.rate_hz <= timeout / 2  # one late or lost sample does not trip the watchdog
    assert 10.0 <= cfg.rate_hz <= 2000.0 and cfg.filter.stopband_hz[1] < cfg.rate_hz / 2


def test_the_default_is_used_only_when_no_controller_said_its_timeout_and_that_is_said(caplog):
    import argparse

    from wristctl.teleop.drive import teleop_config as _teleop_config

    args = argparse.Namespace(filter=None, rate=30.0, prefix=None)
    with pytest.raises(
        ConfigError, match="more than half of 50 ms, the embedded default configuration's command_timeout_s"
    ):
        _teleop_config(args, None)
    assert any("no controller answered on wrist/config" in r.getMessage() for r in caplog.records)
    caplog.clear()
    assert _teleop_config(args, {"command_timeout_s": 0.1}).rate_hz == 30.0  # its own 100 ms allow it
    assert not caplog.records
    with pytest.raises(ConfigError, match="embedded default"):
        _teleop_config(args, {"command_timeout_s": "fast"})
    assert any("gives no usable command_timeout_s ('fast')" in r.getMessage() for r in caplog.records)


@pytest.mark.parametrize("jump", [1000.0, 9.9e9 - 1.0, -1000.0, -5.0])
def test_one_master_sample_off_its_clock_is_refused_and_the_samples_after_it_are_followed(jump):
    m = MasterMapping(teleop_cfg("none"), scale=1.0)
    c = Clock(m)
    m.master(0.0, ry(0.0), sampled=100.0)
    m.clutch(0.0, True)
    for k in range(1, 51):
        c.t = k / RATE
        m.master(c.t, ry(0.0), sampled=100.0 + c.t)
        m.step(c.t)
    with pytest.raises(ValueError, match="of the master's clock|behind the master's newest"):
        m.master(c.t, ry(30.0), sampled=100.0 + c.t + jump)
    for k in range(51, 301):  # the healthy stream goes on: tilting to 20 degrees
        c.t = k / RATE
        m.master(c.t, ry(20.0 * (k - 50) / 250.0), sampled=100.0 + c.t)
        s = m.step(c.t)
    assert s.state is TeleopState.FOLLOWING and math.degrees(s.goal[0]) == pytest.approx(20.0, abs=0.1)
