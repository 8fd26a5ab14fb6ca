"""Teleoperation with a master device over loopback zenoh, against a real `wristctl run` and a real
`wristctl teleop master` process: the master (this test, or `wristctl teleop simulate-master`) publishes
on its keys; the wrist follows through the clutch, scaled; holds while clutched; does not jump on
re-engage; brakes and holds when the operator leaves; the tremor is filtered."""

from __future__ import annotations

import gc
import json
import math
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from tests.sim.conftest import WRISTCTL, Recorder
from wristctl.config import load_config
from wristctl.controller import protocol as P
from wristctl.kinematics import angles_to_direction
from wristctl.scenarios.metrics import best_lag_error
from wristctl.teleop.mapping import MasterMapping, q_from_rotvec, q_mul
from wristctl.teleop.runner import master_session
from wristctl.teleop.simulated import HandPath

pytestmark = pytest.mark.slow

DATA = Path(__file__).resolve().parents[1] / "data"
MASTER = "mtm"
SCALE = 0.5
RATE = 250.0


def deg(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    c = float(a @ b) / float(np.linalg.norm(a) * np.linalg.norm(b))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


class MasterSide:
    """This test as the master: measured_cp at 250 Hz from `orientation(t)`, flags on demand; it also
    records teleop_status and the servo_cp goals the teleoperation process sends."""

    def __init__(self, endpoint: str, listen: str, wrist_prefix: str = "wrist") -> None:
        self.endpoint = endpoint
        self.bus = master_session(load_config().controller.zenoh, [endpoint], [listen])
        self.cp = self.bus.publisher(f"{MASTER}/measured_cp", reliable=False, express=True)
        self.cond = threading.Condition()
        self.status: list[tuple[float, dict]] = []
        self.goals: list[tuple[float, dict]] = []
        self.sent: list[tuple[float, np.ndarray]] = []
        self.sent_wall: list[float] = []  # the stamp each sample carried
        self.bus.subscribe(f"{MASTER}/teleop_status", lambda _k, b: self._keep(self.status, b))
        self.bus.subscribe(f"{wrist_prefix}/servo_cp", lambda _k, b: self._keep(self.goals, b))
        self.orientation = lambda t: np.array([1.0, 0.0, 0.0, 0.0])
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._stream, daemon=True)
        self.thread.start()

    def _keep(self, into: list, payload: bytes) -> None:
        with self.cond:
            into.append((time.monotonic(), json.loads(payload)))
            self.cond.notify_all()

    def _stream(self) -> None:
        start = time.monotonic()
        k = 0
        while not self.stop.is_set():
            due = start + k / RATE
            if due > time.monotonic() and self.stop.wait(due - time.monotonic()):
                return
            # sampled on the master's clock at `due` (as a device samples), sent when this thread runs
            wall = time.time() - (time.monotonic() - due)
            q = np.asarray(self.orientation(due), dtype=float)
            self.cp.put(json.dumps({"stamp": wall, "orientation": q.tolist()}).encode())
            self.sent.append((due, q))
            self.sent_wall.append(wall)
            k += 1

    def flag(self, name: str, value: bool) -> None:
        self.bus.put(f"{MASTER}/{name}", json.dumps({"value": value}).encode())

    def wait_status(self, predicate, after: float, timeout: float = 10.0) -> tuple[float, dict]:
        deadline = time.monotonic() + timeout
        with self.cond:
            while True:
                for t, m in self.status:
                    if t > after and predicate(m):
                        return t, m
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"no such teleop_status within {timeout} s; got {[m for _, m in self.status]}")
                self.cond.wait(left)

    def present(self) -> None:
        """Operator present, once the teleoperation has said so (flags on different keys may arrive
        in any order, as a human's presence and clutch never come at once)."""
        with self.cond:
            here = [m for _, m in self.status if m["message"].startswith("operator")]
            known = bool(here) and here[-1]["message"].startswith("operator present")
        if not known:
            t = time.monotonic()
            self.flag("operator_present", True)
            self.wait_status(lambda m: m["message"].startswith("operator present"), t)

    def engage(self, tries: int = 20) -> tuple[float, dict]:
        """Clutch out then in; returns the FOLLOWING status (with what was captured). A press the teleoperation
        ignores (the controller not ready yet, e.g. no measurement newer than its last state change) is
        pressed again, as an operator would, once the status says it was ignored."""
        self.present()
        for _ in range(tries):
            t = time.monotonic()
            self.flag("clutch", False)
            self.flag("clutch", True)
            t_s, m = self.wait_status(
                lambda m: (m["state"] == "FOLLOWING" and "engaged" in m["message"]) or "ignored" in m["message"], t
            )
            if "ignored" not in m["message"]:
                return t_s, m
        raise AssertionError(f"the clutch was ignored {tries} times: {m['message']}")

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2.0)
        self.bus.close()


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """`wristctl run`, enabled and homed; `wristctl teleop master --from mtm`; this test as the master."""
    from wristctl.controller.client import WristClient
    from wristctl.controller.launcher import free_port

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    # this process is the master: a full garbage collection over the suite's heap would stall its 250 Hz
    # stream by hundreds of milliseconds (the teleop then stops as for a silent master); collect now, not then
    gc.collect()
    collecting = gc.isenabled()
    gc.disable()
    ctl_log = tmp_path_factory.mktemp("master") / "controller.log"
    with open(ctl_log, "wb") as f:  # a file, never an unread pipe that could fill and block the controller
        ctl = subprocess.Popen([WRISTCTL, "run", "--listen", endpoint], stdout=f, stderr=f)
    rec = Recorder()
    client = WristClient(connect=[endpoint], on_message=rec)
    teleop = None
    master = None
    try:
        client.wait_connected(20.0)
        client.enable()
        client.home()
        master_ep = f"tcp/127.0.0.1:{free_port()}"
        master = MasterSide(endpoint, master_ep)
        teleop = subprocess.Popen(
            [
                WRISTCTL,
                "teleop",
                "master",
                "--from",
                MASTER,
                "--connect",
                endpoint,
                "--master-connect",
                master_ep,
                "--scale",
                str(SCALE),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        # engage until the teleoperation answers (its sessions are up), then release the clutch
        deadline = time.monotonic() + 30.0
        while True:
            t = time.monotonic()
            master.flag("operator_present", True)
            master.flag("clutch", False)
            master.flag("clutch", True)
            try:
                master.wait_status(lambda m: m["state"] == "FOLLOWING", t, timeout=1.0)
                break
            except AssertionError:
                if time.monotonic() > deadline or teleop.poll() is not None:
                    teleop.terminate()
                    said = teleop.communicate()[1][-2000:]
                    st = client.latest(P.OPERATING_STATE)
                    raise AssertionError(
                        f"the teleoperation never answered; it said: {said}; the controller: "
                        f"{st.value if st else None}, {client.recent_errors(5)}; its log: "
                        f"{ctl_log.read_text()[-2000:]}"
                    ) from None
        t = time.monotonic()
        master.flag("clutch", False)
        master.wait_status(lambda m: m["state"] == "CLUTCHED", t)
        yield client, rec, master
    finally:
        for p in (teleop, ctl):
            if p is not None and p.poll() is None:
                p.terminate()
                try:
                    p.communicate(timeout=15)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.communicate()
        if master is not None:
            master.close()
        client.close()
        if collecting:
            gc.enable()


_MAPPING = MasterMapping(load_config().controller.teleop, scale=SCALE)


def expected_direction(q, engaged: dict) -> np.ndarray:
    """What the wrist should point at for master orientation q (the swing of the rotation since engage, scaled)."""
    return angles_to_direction(*_MAPPING.expected(q, engaged["master_at_engage"], engaged["wrist_at_engage"]))


def tracking_rms(rec: Recorder, master: MasterSide, engaged: dict, t0: float, t1: float) -> tuple[float, float]:
    """RMS angle (deg) between the measured tip and the expected one at the best lag (0..150 ms); and that lag."""
    sent = [(t, q) for t, q in master.sent if t0 - 0.3 <= t <= t1]
    ts = np.array([t for t, _ in sent])
    exp = np.array([expected_direction(q, engaged) for _, q in sent])
    meas = [(t, m["direction"]) for t, m in rec.of(P.MEASURED_CP, t0) if t <= t1]
    r = best_lag_error(ts, exp, np.array([t for t, _ in meas]), np.array([d for _, d in meas]), 0.151, 0.005)
    return r["rms_deg"], r["lag_ms"] / 1e3


def test_follows_the_master_scaled_holds_when_clutched_and_does_not_jump(rig):
    client, rec, master = rig
    hand = HandPath(seed=7, amplitude_deg=30.0, tremor_deg=0.3)
    t_start = time.monotonic()
    master.orientation = lambda t: hand.orientation(t - t_start)
    t_eng, engaged = master.engage()
    # follow 6 s of a human-like hand with tremor
    deadline = t_eng + 6.0
    client.wait_for(P.MEASURED_CP, lambda m: time.monotonic() >= deadline, timeout=15.0)
    st = client.latest(P.OPERATING_STATE).value
    assert st["state"] == "ENABLED", (st["fault"], [e["message"] for e in client.errors][:5])

    # clutch out: the master turns 30 deg more; the wrist holds
    t_out = time.monotonic()
    master.flag("clutch", False)
    t_cl, _ = master.wait_status(lambda m: m["state"] == "CLUTCHED", t_out)
    q_hold = hand.orientation(t_cl - t_start)
    t_turn = time.monotonic()
    master.orientation = lambda t: q_mul(
        q_from_rotvec([0.0, math.radians(min(30.0, 30.0 * (t - t_turn))), 0.0]), q_hold
    )
    ref = client.wait_for(P.MEASURED_CP, timeout=5.0, after=t_cl + 0.15)  # past the last goal's settling
    done = t_turn + 1.3
    client.wait_for(P.MEASURED_CP, lambda m: time.monotonic() >= done, timeout=10.0)
    drift = max(deg(m["direction"], ref.value["direction"]) for _, m in rec.of(P.MEASURED_CP, ref.received))
    print(f"clutched while the master turned 30 deg: the wrist moved {drift:.3f} deg")
    assert drift < 0.2

    # clutch back in: no jump (the first goal after engage against the goal streamed while clutched)
    before = [g for t, g in master.goals if t <= time.monotonic()][-1]
    t_in, engaged2 = master.engage()
    first = client.wait_for(P.MEASURED_CP, timeout=5.0, after=t_in)
    with master.cond:
        after = [g for t, g in master.goals if g["seq"] > before["seq"]]
    g0 = after[0]
    jump = deg(angles_to_direction(g0["theta"], g0["phi"]), angles_to_direction(before["theta"], before["phi"]))
    meas_jump = deg(first.value["direction"], ref.value["direction"])
    print(f"re-engage: first goal {jump:.4f} deg from the held one; measured {meas_jump:.4f} deg")
    assert jump < 0.5 and meas_jump < 0.5
    # analysed last: a long computation here would starve this process's master stream
    rms, lag = tracking_rms(rec, master, engaged, t_eng + 0.3, deadline)
    moved = max(
        deg(m["direction"], engaged["wrist_at_engage"]) for t, m in rec.of(P.MEASURED_CP, t_eng) if t <= deadline
    )
    print(f"tracking: {rms:.3f} deg RMS at lag {lag * 1e3:.0f} ms over 6 s (the wrist moved up to {moved:.1f} deg)")
    assert moved > 5.0 and rms < 1.0


def test_operator_leaving_stops_the_stream_with_one_message_and_the_wrist_holds(rig):
    client, rec, master = rig
    c = load_config().controller
    hand = HandPath(seed=11, amplitude_deg=40.0, tremor_deg=0.0)
    t_start = time.monotonic()
    master.orientation = lambda t: hand.orientation(t - t_start + 3.0)
    t_eng, _ = master.engage()
    client.wait_for(P.MEASURED_CP, lambda m: time.monotonic() > t_eng + 1.5, timeout=10.0)
    n_err = len(client.errors)
    t_off = time.monotonic()
    master.flag("operator_present", False)
    t_w, st = master.wait_status(lambda m: m["state"] == "WAITING", t_off)
    assert st["message"].startswith("operator left: streaming stopped")
    # the controller's watchdog brakes the wrist: one error, then the setpoint comes to rest
    errs = client.wait_errors(1, timeout=5.0, start=n_err)
    assert "watchdog" in errs[0]["message"]
    rest = client.wait_for(P.SETPOINT_JS, lambda m: max(abs(v) for v in m["velocity"]) < 1e-6, timeout=5.0, after=t_w)
    # from the tick that applied the last goal the teleoperation sent (its seq echoed in setpoint_js), the
    # wrist may travel on that goal until the watchdog trips (its timeout, plus a feedback period and
    # 10 ms for the tick's own timing), then the jerk-limited stop v^2/(2a) + a v / j, per motor, at the
    # highest speed seen in between
    with master.cond:
        last_seq = max(g["seq"] for _, g in master.goals)
    sps = [m for _, m in rec.of(P.SETPOINT_JS, t_off - 2.0) if m["stamp"] <= rest.value["stamp"]]
    applied = next(m for m in sps if m["seq"] is not None and m["seq"] >= last_seq)
    after = [m for m in sps if m["stamp"] >= applied["stamp"]]
    a, j = c.motion.max_acceleration[0], c.motion.max_jerk[0]
    travel = [abs(rest.value["position"][i] - applied["position"][i]) for i in range(2)]
    bound, vmax = [], []
    for i in range(2):
        v = max(max(abs(m["velocity"][i]) for m in after), 1e-3)
        vmax.append(v)
        bound.append(v * (c.command_timeout_s + 1.0 / c.feedback_rate_hz + 0.01) + v * v / (2 * a) + a * v / j)
    print(
        f"\npresence lost: status after {(t_w - t_off) * 1e3:.0f} ms; from the last goal's tick the setpoint "
        f"travelled {travel[0]:.4f} / {travel[1]:.4f} mm at up to {vmax[0]:.3f} / {vmax[1]:.3f} mm/s "
        f"(bound {bound[0]:.4f} / {bound[1]:.4f} mm)"
    )
    assert all(travel[i] <= bound[i] for i in range(2))
    # the wrist holds: nothing more streams; one status message said why
    n_goals = len(master.goals)
    later = client.wait_for(P.SETPOINT_JS, timeout=5.0, after=rest.received + 0.5)
    assert max(abs(later.value["position"][i] - rest.value["position"][i]) for i in range(2)) < 1e-6
    assert len(master.goals) == n_goals
    assert len([m for t, m in master.status if t > t_off]) == 1
    # back, with the clutch still held: nothing moves until it engages again
    t_back = time.monotonic()
    master.flag("operator_present", True)
    quiet = client.wait_for(P.SETPOINT_JS, timeout=5.0, after=t_back + 0.5)
    assert len(master.goals) == n_goals
    assert quiet.value["position"] == pytest.approx(rest.value["position"], abs=1e-6)


def _phasors(t: np.ndarray, x: np.ndarray, freqs=(1.0, 10.0)) -> list[complex]:
    """Least-squares complex amplitudes of `freqs` in x(t), fitted together (with an offset and a slope),
    so that the large slow motion does not leak into the small tremor's estimate."""
    cols = [np.ones_like(t), t - t.mean()]
    for f in freqs:
        cols += [np.cos(2 * math.pi * f * t), np.sin(2 * math.pi * f * t)]
    c = np.linalg.lstsq(np.column_stack(cols), x, rcond=None)[0]
    return [complex(c[2 + 2 * i], -c[3 + 2 * i]) for i in range(len(freqs))]


def _inverse_chebyshev_bandstop_gain(f: float, f1: float, f2: float, stop_db: float, order: int, rate: float) -> float:
    """|H| at f of the tremor filter as its configuration specifies it, computed here from the textbook
    formulas rather than from teleop/mapping.py's sections: an inverse Chebyshev (type II) low-pass prototype
    of `order` with `stop_db` in its stopband, |H(jW)|^2 = 1 / (1 + 1 / (e^2 T_n(1/W)^2)) where
    e^2 = 1 / (10^(stop_db/10) - 1), turned into a band-stop over [f1, f2] by W = bw w / (w0^2 - w^2), every
    frequency pre-warped for the bilinear transform at `rate` (w = 2 rate tan(pi f / rate))."""

    def warp(x: float) -> float:
        return 2 * rate * math.tan(math.pi * x / rate)

    w1, w2, w = warp(f1), warp(f2), warp(f)
    big_w = (w2 - w1) * w / (w1 * w2 - w * w)
    x = 1.0 / abs(big_w) if big_w else math.inf
    t = math.cosh(order * math.acosh(x)) if x >= 1.0 else math.cos(order * math.acos(x))
    eps2 = 1.0 / (10 ** (stop_db / 10) - 1)
    return 0.0 if t == 0.0 else math.sqrt(1.0 / (1.0 + 1.0 / (eps2 * t * t)))


def test_tremor_at_10hz_is_filtered_with_little_lag_at_1hz(rig):
    client, rec, master = rig
    t = time.monotonic()
    master.flag("operator_present", False)  # the teleoperation stops streaming (if it was), so the wrist
    with master.cond:  # can be moved straight for this test
        following = master.status and master.status[-1][1]["state"] != "WAITING"
    if following:
        master.wait_status(lambda m: m["state"] == "WAITING", t)
    client.wait_for(P.OPERATING_STATE, lambda m: not m["is_busy"], timeout=5.0)
    client.move_cp(theta=0.0, phi=0.0)
    t_start = time.monotonic()

    def motion(t: float) -> np.ndarray:
        s = t - t_start
        a = math.radians(10.0) * math.sin(2 * math.pi * 1.0 * s) + math.radians(0.5) * math.sin(2 * math.pi * 10.0 * s)
        return q_from_rotvec([0.0, a, 0.0])

    master.orientation = motion
    t_eng, engaged = master.engage()
    t0, t1 = t_eng + 1.5, t_eng + 5.5
    client.wait_for(P.MEASURED_CP, lambda m: time.monotonic() >= t1, timeout=15.0)
    d0 = np.array(engaged["wrist_at_engage"])
    n = len(master.sent)
    sent_all = [(t, w, q) for (t, q), w in zip(master.sent[:n], master.sent_wall[:n], strict=True)]
    sent = np.array([t for t, _, _ in sent_all if t0 <= t <= t1])
    sent_w = np.array([(w, 2 * math.degrees(math.atan2(q[2], q[0]))) for t, w, q in sent_all if t0 <= t <= t1])
    with master.cond:
        goals = [(t, g) for t, g in master.goals if t0 <= t <= t1]
    tilt = lambda g: math.degrees(g["theta"]) * math.cos(g["phi"])  # noqa: E731
    by_stamp = np.array([(g["stamp"], tilt(g)) for _, g in goals])  # the master sample each goal came from
    # on their stamps (when sampled, on this machine's one wall clock), not on arrival here: this process
    # shares the machine and receives in bursts
    meas = np.array(
        [(m["stamp"], math.degrees(m["theta"]) * math.cos(m["phi"])) for t, m in rec.of(P.MEASURED_CP, t0) if t <= t1]
    )
    assert deg(d0, [0, 0, 1]) < 0.5  # engaged near straight: the tilt about y is the signed theta
    st = client.latest(P.OPERATING_STATE).value
    assert st["state"] == "ENABLED", (st, [e["message"] for e in client.errors][-5:])
    assert len(sent) > 500 and len(by_stamp) > 500, (
        len(sent),
        len(by_stamp),
        [m["message"] for _, m in master.status][-3:],
    )
    out = {}
    for name, ref, series in (
        ("servo_cp goal vs the master sample it came from", sent_w, by_stamp),
        ("wrist measured_cp vs the master", sent_w, meas),
    ):
        origin = ref[0, 0]  # the same origin for both (wall-clock stamps would lose the phase's precision)
        ref = np.column_stack([ref[:, 0] - origin, ref[:, 1]])
        series = np.column_stack([series[:, 0] - origin, series[:, 1]])
        x1, x10 = _phasors(ref[:, 0], ref[:, 1])
        y1, y10 = _phasors(series[:, 0], series[:, 1])
        att = abs(x10) * SCALE / abs(y10)
        lag = -np.angle(y1 / x1) / (2 * math.pi)
        out[name] = (att, lag, abs(y1) / abs(x1) / SCALE)
        print(f"\n{name}: 10 Hz attenuated {att:.1f}x; 1 Hz gain {out[name][2]:.3f}, lag {lag * 1e3:.1f} ms")
    att, lag, gain = out["servo_cp goal vs the master sample it came from"]
    assert att >= 10.0 and lag <= 0.030 and abs(gain - 1) < 0.03
    # the attenuation the filter's specification gives at 10 Hz, from a model of the tests' own
    tf = load_config().controller.teleop
    g = tf.filter
    assert g.kind == "bandstop"
    model = 1.0 / _inverse_chebyshev_bandstop_gain(10.0, *g.stopband_hz, g.stopband_db, g.order, tf.rate_hz)
    print(f"the filter's model: 10 Hz attenuated {model:.1f}x")
    assert model >= 10 ** (g.stopband_db / 20)  # inside the stopband: at least its attenuation
    assert 0.8 * model <= att <= 1.25 * model, (att, model)  # the goals: the filter, within the fit's noise
    # at the wrist: the filter's attenuation, the smoother's and the servo's barely more at 10 Hz, and a
    # residual of 0.007 deg at 10 Hz, about the encoders' resolution at the tip, so the fit there carries the
    # quantisation's noise, and on the real clock the loop's timing too: 7.8-57x measured beside the filter's
    # 34.9x from one run to the next, the low end with another test run on the cores. The filter's figure is
    # held above, on the goals; the wrist is held to a floor that tells a filter from none (the tremor's
    # 10 Hz motion lies well inside the smoother's limits, which pass it: without a filter it reaches the wrist)
    wrist, _, _ = out["wrist measured_cp vs the master"]
    assert wrist >= 3.0, (wrist, model)


def _run_teleop(args: list[str], endpoint: str, client, after: float, seconds: float) -> dict:
    p = subprocess.run(
        [WRISTCTL, "teleop", *args, "--connect", endpoint, "--duration", str(seconds)],
        capture_output=True,
        text=True,
        timeout=seconds + 60,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    return client.wait_for(P.MEASURED_CP, timeout=5.0, after=after).value


def test_simulated_master_and_a_spacemouse_recording_drive_the_wrist_from_the_command_line(rig):
    from wristctl.teleop import rate as R
    from wristctl.teleop import spacemouse as S

    client, rec, master = rig
    t = time.monotonic()
    master.flag("operator_present", False)  # this module's own master steps aside
    endpoint = master.endpoint
    # (1) wristctl teleop simulate-master + wristctl teleop master
    from wristctl.controller.launcher import free_port

    sim_ep = f"tcp/127.0.0.1:{free_port()}"
    sim = subprocess.Popen(
        [
            WRISTCTL,
            "teleop",
            "simulate-master",
            "--prefix",
            "sim",
            "--connect",
            endpoint,
            "--listen",
            sim_ep,
            "--always-engaged",
            "--duration",
            "14",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        before = client.latest(P.MEASURED_CP).value
        _run_teleop(["master", "--from", "sim", "--master-connect", sim_ep], endpoint, client, t, 8.0)
        moved = max(deg(m["direction"], before["direction"]) for _, m in rec.of(P.MEASURED_CP, t))
        print(f"\nsimulate-master -> teleop master: the wrist moved up to {moved:.1f} deg")
        assert moved > 2.0
    finally:
        sim.terminate()
        try:
            _, err = sim.communicate(timeout=45)  # its zenoh session may take up to ~10 s to close
        except subprocess.TimeoutExpired:
            sim.kill()
            _, err = sim.communicate()
            raise AssertionError(f"simulate-master did not exit within 45 s of SIGTERM; its stderr:\n{err}") from None
    assert sim.returncode in (0, -15), (
        f"simulate-master exited with {sim.returncode}:\n{err}"
    )  # -15: before its handler
    # (2) a SpaceMouse recording through the device path: the tip tilts towards +x by scale x the integral
    client.move_cp(theta=0.0, phi=0.0)
    cfg = load_config().controller.teleop
    _, records = R.read_recording(DATA / "spacemouse-separate.jsonl")
    dec = S.SpaceMouseDecoder(math.radians(cfg.max_rate_deg_s), cfg.deadband)
    turned, last_t, rate = 0.0, None, 0.0
    for tr, report in S.spacemouse_reports(records):
        if last_t is not None:
            turned += rate * (tr - last_t)
        dec.feed(report)
        rate, last_t = dec.state().rate[1] if dec.state().clutch else 0.0, tr
    t = time.monotonic()
    end = _run_teleop(["spacemouse", "--replay", str(DATA / "spacemouse-separate.jsonl")], endpoint, client, t, 4.0)
    expect = math.degrees(turned) * cfg.scale
    print(
        f"spacemouse replay: theta {math.degrees(end['theta']):.2f} deg (expected {expect:.2f}), "
        f"phi {math.degrees(end['phi']):.2f} deg"
    )
    assert abs(math.degrees(end["theta"]) - expect) < 1.0 and abs(end["phi"]) < math.radians(2.0)


def test_master_samples_that_cannot_be_read_are_said_on_teleop_status_with_their_count(rig):
    _client, _rec, master = rig
    t = time.monotonic()
    bad = (
        b"{not json",
        b'{"orientation": [0, 0, 0, 0]}',
        b'{"orientation": "up"}',
        b'{"orientation": ["1", 0, 0, 0]}',
        b'{"orientation": [1, 0, 0, 0], "stamp": true}',
        b'{"orientation": [1, 0, 0, 0], "stamp": ' + b"9" * 400 + b"}",
    )
    for payload in bad:
        master.bus.put(f"{MASTER}/measured_cp", payload)
    master.bus.put(f"{MASTER}/clutch", b'{"value": 3}')

    def said() -> list[str]:
        return [m["message"] for ts, m in master.status if ts > t and "master sample(s) refused" in m["message"]]

    deadline = time.monotonic() + 10.0
    with master.cond:  # every one counted, said at most once a second (a flood costs a line a second)
        while sum(int(m.split()[0]) for m in said()) < len(bad) + 1:
            assert master.cond.wait(max(0.0, deadline - time.monotonic())), said()
        messages = said()
    assert len(messages) <= 2, messages
    assert any("clutch" in m for m in messages) or any("measured_cp" in m for m in messages), messages
