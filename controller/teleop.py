"""`wristctl teleop keyboard | master | spacemouse | gamepad | simulate-master`: operator consoles.

All four sources drive the wrist through the same clutch mapping (`controller.clutch`): the
keyboard as a master whose tilt the keys set (scale 1, no filter, the clutch engaged whenever the
wrist accepts motion), a CRTK master on zenoh, a SpaceMouse and a gamepad (`controller.masters`).
`simulate-master` publishes a simulated hand on a master's keys (`controller.simulated_master`).

The keyboard: arrow keys tilt the tip (up/down towards +x/-x, right/left towards +y/-y, 2 degrees a press);
`e` enable, `h` home, `p` pause, `r` resume, `d` disable, `x` reset, `c` straight, `q` quit.
While the wrist is ENABLED and homed the console streams servo_cp at 100 Hz, so releasing the
keys holds the pose and closing the console trips the watchdog. The screen shows the state,
the commanded and measured orientation, the lead-screw positions and the latest errors.
"""

from __future__ import annotations

import argparse
import curses
import dataclasses
import json
import logging
import math
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

from wristctl.config import load_config
from wristctl.config.controller import TeleopConfig
from wristctl.controller import options
from wristctl.controller import protocol as P
from wristctl.controller.client import ERRORS_KEPT, WristClient
from wristctl.controller.clutch import MasterMapping, TeleopState
from wristctl.controller.masters import (
    TELEOP_STATUS,
    GamepadDecoder,
    SpaceMouseDecoder,
    TeleopRunner,
    ZenohMaster,
    feed_device,
    master_session,
)
from wristctl.controller.signals import stop_on_signals
from wristctl.controller.transport import Bus
from wristctl.kinematics import quaternion

log = logging.getLogger(__name__)

STEP_DEG = 2.0
RATE_HZ = 100.0
KEYS = {
    ord("e"): "enable",
    ord("h"): "home",
    ord("p"): "pause",
    ord("r"): "resume",
    ord("d"): "disable",
    ord("x"): "reset",
}


class Console:
    """The console's state: the tilt it commands (deg) and what it shows."""

    def __init__(self, client: WristClient) -> None:
        self.client = client
        self.tx = 0.0
        self.ty = 0.0
        self.note = ""
        self.runner: TeleopRunner | None = None

    @property
    def theta_phi(self) -> tuple[float, float]:
        return math.radians(math.hypot(self.tx, self.ty)), math.atan2(self.ty, self.tx)

    def key(self, k: int) -> bool:
        """Handle one key; False to quit."""
        if k in (ord("q"), 27):
            return False
        if k == curses.KEY_UP:
            self.tx += STEP_DEG
        elif k == curses.KEY_DOWN:
            self.tx -= STEP_DEG
        elif k == curses.KEY_RIGHT:
            self.ty += STEP_DEG
        elif k == curses.KEY_LEFT:
            self.ty -= STEP_DEG
        elif k == ord("c"):
            self.tx = self.ty = 0.0
        elif k in KEYS:
            self.client.command(KEYS[k], wait=False)
            self.note = f"sent {KEYS[k]}"
        limit = 120.0
        r = math.hypot(self.tx, self.ty)
        if r > limit:
            self.tx, self.ty = self.tx * limit / r, self.ty * limit / r
        return True

    def streaming(self) -> bool:
        """Whether the wrist follows the keys: the clutch engaged on a ready controller."""
        return self.runner is not None and self.runner.mapping.state is TeleopState.FOLLOWING

    def draw(self, scr: curses.window) -> None:
        scr.erase()
        c = self.client
        st = c.latest(P.OPERATING_STATE)
        mc = c.latest(P.MEASURED_CP)
        mj = c.latest(P.MEASURED_JS)
        th, ph = self.theta_phi
        lines = [
            "wristctl teleop: arrows tilt, e enable, h home, p pause, r resume, d disable, x reset, c straight, q quit",
            "",
            (
                f"state: {st.value['state']}  homed: {st.value['is_homed']}  busy: {st.value['is_busy']}  "
                f"fault: {st.value['fault']}"
                if st
                else "state: (waiting for the controller)"
            ),
            f"streaming: {'yes' if self.streaming() else 'no'}   {self.note}",
            f"commanded: theta {math.degrees(th):6.1f} deg  phi {math.degrees(ph):7.1f} deg",
            (
                f"measured:  theta {math.degrees(mc.value['theta']):6.1f} deg  phi {math.degrees(mc.value['phi']):7.1f} deg"
                f"  (age {mc.age * 1e3:.0f} ms)"
                if mc
                else "measured:  -"
            ),
            (f"q: dl1 {mj.value['position'][0]:+.3f} mm  dl2 {mj.value['position'][1]:+.3f} mm" if mj else "q: -"),
            "",
            "errors:",
        ] + [f"  {e}" for e in c.recent_errors(4)]
        h, w = scr.getmaxyx()
        for i, line in enumerate(lines[: h - 1]):
            scr.addnstr(i, 0, line, w - 1)
        scr.refresh()


def keyboard_runner(client: WristClient, console: Console) -> TeleopRunner:
    """The keyboard as a master: its tilt is the master orientation, scale 1, no filter, clutch = streaming."""
    cfg = load_config().controller.teleop
    cfg = dataclasses.replace(cfg, rate_hz=RATE_HZ, scale=1.0, filter=dataclasses.replace(cfg.filter, kind="none"))

    def note(status: dict[str, Any]) -> None:
        console.note = status["message"]

    return TeleopRunner(client, MasterMapping(cfg), cfg, status=note, source="keyboard", log_events=False)


def run(scr: curses.window, client: WristClient) -> None:
    curses.curs_set(0)
    scr.nodelay(True)
    scr.keypad(True)
    console = Console(client)
    runner = console.runner = keyboard_runner(client, console)
    runner.push("present", True)
    period = 1.0 / RATE_HZ
    next_send = time.monotonic()
    next_draw = 0.0
    while True:
        k = scr.getch()
        while k != -1:
            if not console.key(k):
                return
            k = scr.getch()
        now = time.monotonic()
        if now >= next_send:
            next_send += period
            if now > next_send:
                next_send = now + period
            th, ph = console.theta_phi
            runner.push("orientation", quaternion(th, ph))
            # the clutch is held whenever the controller is ready (as the mapping judged it at the last tick)
            runner.push("clutch", runner.mapping.ready)
            runner.tick(now)
        if now >= next_draw:
            next_draw = now + 0.05
            console.draw(scr)
        time.sleep(max(0.0, min(next_send, next_draw) - time.monotonic()))


def add_parser(sub: Any) -> None:
    t = sub.add_parser("teleop", help="operator consoles")
    ts = t.add_subparsers(dest="teleop_kind", required=True)
    kb = ts.add_parser("keyboard", help="drive the wrist from the terminal")
    options.add_connect(kb)
    options.add_prefix(kb)
    options.add_secrets(kb)
    kb.set_defaults(func=cmd_keyboard)

    ms = ts.add_parser("master", help="follow a CRTK master on zenoh through a clutch")
    ms.add_argument(
        "--from",
        dest="master",
        required=True,
        metavar="PREFIX",
        help="the master's key prefix: PREFIX/measured_cp, PREFIX/operator_present, PREFIX/clutch",
    )
    ms.add_argument(
        "--master-connect",
        action="append",
        metavar="EP",
        help="endpoint(s) where the master is reachable (default: --connect; peers met there are found)",
    )
    ms.add_argument(
        "--invert-clutch",
        action="store_true",
        help="clutch true means released (a dVRK clutch pedal: pressed frees the master)",
    )
    _teleop_options(ms)
    ms.set_defaults(func=cmd_master)

    sm = ts.add_parser("spacemouse", help="rate control from a 3Dconnexion SpaceMouse (button 1 is the clutch)")
    sm.add_argument("--device", metavar="PATH", help="hidraw path (default: the first 3Dconnexion device)")
    sm.add_argument("--replay", metavar="FILE", help="feed a recording (tests/data) instead of a device")
    _teleop_options(sm)
    sm.set_defaults(func=cmd_spacemouse)

    gp = ts.add_parser("gamepad", help="rate control from an evdev gamepad (right trigger: present, A: clutch)")
    gp.add_argument("--device", metavar="PATH", help="/dev/input/eventN (default: the first device with sticks)")
    gp.add_argument("--replay", metavar="FILE", help="feed a recording (tests/data) instead of a device")
    _teleop_options(gp)
    gp.set_defaults(func=cmd_gamepad)

    sim = ts.add_parser("simulate-master", help="publish a simulated hand, clutch and presence on a master's keys")
    sim.add_argument("--prefix", default="master", metavar="PREFIX", help="the master's key prefix (default master)")
    options.add_connect(sim)
    sim.add_argument(
        "--listen",
        action="append",
        metavar="EP",
        help="endpoint to listen on for the teleoperation (its --master-connect); default an ephemeral one",
    )
    sim.add_argument("--seed", type=int, default=1)
    sim.add_argument("--rate", type=float, default=250.0, metavar="HZ", help="measured_cp rate (default 250)")
    sim.add_argument("--amplitude-deg", type=float, default=25.0, help="voluntary motion, roughly its peak (deg)")
    sim.add_argument("--tremor-deg", type=float, default=0.5, help="tremor amplitude (deg)")
    sim.add_argument("--tremor-hz", type=float, default=9.5, help="tremor frequency (Hz)")
    sim.add_argument("--duration", type=float, metavar="S", help="stop after this long (default: until SIGINT)")
    sim.add_argument(
        "--always-engaged",
        action="store_true",
        help="present throughout and the clutch in, re-pressed every 5 s, instead of the 20 s demo cycle",
    )
    sim.set_defaults(func=cmd_simulate_master)


def _teleop_options(p: argparse.ArgumentParser) -> None:
    options.add_connect(p)
    p.add_argument("--prefix", metavar="WRIST", help="the wrist's key prefix (default wrist)")
    p.add_argument("--scale", type=float, metavar="S", help="motion scaling in (0, 1] (default: controller.toml's)")
    p.add_argument(
        "--filter",
        choices=("bandstop", "lowpass", "one_euro", "none"),
        help="tremor filter (default: controller.toml's)",
    )
    p.add_argument("--rate", type=float, metavar="HZ", help="stream rate (default: controller.toml's)")
    p.add_argument("--enable", action="store_true", help="enable and home the wrist first if it is not ready")
    p.add_argument("--duration", type=float, metavar="S", help="stop after this long (default: until SIGINT)")
    p.add_argument(
        "--status-prefix",
        metavar="NAME",
        help="publish NAME/teleop_status (default: the master's prefix, or spacemouse / gamepad)",
    )


def _teleop_config(args: argparse.Namespace) -> TeleopConfig:
    c = load_config().controller
    cfg = c.teleop
    if args.filter is not None:
        cfg = dataclasses.replace(cfg, filter=dataclasses.replace(cfg.filter, kind=args.filter))
    if args.rate is not None:
        if not 0 < args.rate <= 2000 or cfg.filter.stopband_hz[1] >= args.rate / 2:
            raise SystemExit(f"wristctl: --rate {args.rate} is not a usable stream rate")
        if 1.0 / args.rate > c.command_timeout_s / 2:
            # one late or lost sample would then trip the controller's watchdog
            raise SystemExit(
                f"wristctl: --rate {args.rate}: a period of {1e3 / args.rate:.0f} ms is more than half the "
                f"controller's command_timeout_s ({c.command_timeout_s * 1e3:.0f} ms); use at least "
                f"{2.0 / c.command_timeout_s:g} Hz"
            )
        cfg = dataclasses.replace(cfg, rate_hz=args.rate)
    return cfg


def _drive(args: argparse.Namespace, source: str, attach: Callable[[TeleopRunner, Bus, threading.Event], None]) -> int:
    """Open the wrist client and a status publisher, attach the source (`attach(runner, bus, stop)`), run."""
    cfg = _teleop_config(args)
    try:
        mapping = MasterMapping(cfg, scale=args.scale)
    except ValueError as e:
        print(f"wristctl: --scale: {e}")
        return 2
    settings = load_config().controller.zenoh
    status_prefix = args.status_prefix or source
    with WristClient(connect=[args.connect], prefix=args.prefix, keep_errors=ERRORS_KEPT) as client:
        client.wait_connected(15.0)
        if args.enable:
            st = client.latest(P.OPERATING_STATE)
            if st is None or st.value["state"] != "ENABLED":
                client.enable()
            st = client.latest(P.OPERATING_STATE)
            if st is None or not st.value["is_homed"]:
                client.home()
        connect = getattr(args, "master_connect", None) or [args.connect]
        with master_session(settings, connect) as bus:
            pub = bus.publisher(f"{status_prefix}/{TELEOP_STATUS}", reliable=True)
            runner = TeleopRunner(client, mapping, cfg, status=lambda m: pub.put(json.dumps(m).encode()), source=source)
            stop = runner.stop_event
            stop_on_signals(stop)
            attach(runner, bus, stop)
            runner.run(args.duration)
            stop.set()
    return 0


def cmd_master(args: argparse.Namespace) -> int:
    def attach(runner: TeleopRunner, bus: Bus, stop: threading.Event) -> None:
        ZenohMaster(bus, args.master, runner.push, invert_clutch=args.invert_clutch)

    return _drive(args, args.master, attach)


def _device_thread(
    runner: TeleopRunner, decoder: SpaceMouseDecoder | GamepadDecoder, inputs: Iterable[Any], stop: threading.Event
) -> None:
    def read() -> None:
        try:
            feed_device(runner, decoder, inputs, stop)
        except (OSError, RuntimeError) as e:
            log.error("device: %s", e)
            runner.push("present", False)

    threading.Thread(target=read, name="device reader", daemon=True).start()


def cmd_spacemouse(args: argparse.Namespace) -> int:
    from wristctl.controller import masters as M

    cfg = _teleop_config(args)

    def attach(runner: TeleopRunner, bus: Bus, stop: threading.Event) -> None:
        decoder = SpaceMouseDecoder(math.radians(cfg.max_rate_deg_s), cfg.deadband)
        runner.mapping.rate_hold_s = cfg.master_timeout_s  # it reports all the while it is deflected
        if args.replay:
            _header, records = M.read_recording(args.replay)
            inputs = M.paced(M.spacemouse_reports(records), stop, after=runner.ready)
        else:
            inputs = M.open_spacemouse(args.device)
        _device_thread(runner, decoder, inputs, stop)

    return _drive(args, "spacemouse", attach)


def cmd_gamepad(args: argparse.Namespace) -> int:
    from wristctl.controller import masters as M

    cfg = _teleop_config(args)

    def attach(runner: TeleopRunner, bus: Bus, stop: threading.Event) -> None:
        if args.replay:
            header, records = M.read_recording(args.replay)
            absinfo, inputs = M.gamepad_absinfo(header), M.paced(M.gamepad_events(records), stop, after=runner.ready)
        else:
            absinfo, inputs = M.open_gamepad(args.device)
        decoder = GamepadDecoder(absinfo, math.radians(cfg.max_rate_deg_s), cfg.deadband)
        _device_thread(runner, decoder, inputs, stop)

    return _drive(args, "gamepad", attach)


def cmd_simulate_master(args: argparse.Namespace) -> int:
    from wristctl.controller.simulated_master import HandPath, Schedule, publish

    settings = load_config().controller.zenoh
    path = HandPath(
        seed=args.seed, amplitude_deg=args.amplitude_deg, tremor_deg=args.tremor_deg, tremor_hz=args.tremor_hz
    )
    # always engaged: present throughout, the clutch pressed again every 5 s, so that a teleoperation
    # started later engages at the next press (a clutch already held when it starts moves nothing)
    schedule = Schedule(((0.0, True, False), (0.3, True, True)), 5.0) if args.always_engaged else Schedule()
    stop = threading.Event()
    stop_on_signals(stop)
    with master_session(settings, [args.connect], args.listen) as bus:
        pubs = {
            k: bus.publisher(f"{args.prefix}/{k}", reliable=k != "measured_cp")
            for k in ("measured_cp", "operator_present", "clutch")
        }
        n = publish(
            lambda key, b: pubs[key.rsplit("/", 1)[1]].put(b),
            args.prefix,
            path,
            schedule,
            rate_hz=args.rate,
            seconds=args.duration,
            stop=stop,
        )
    log.info("simulated master %s: %d samples published", args.prefix, n)
    return 0


def cmd_keyboard(args: argparse.Namespace) -> int:
    with WristClient(
        connect=[args.connect], prefix=args.prefix, secrets=args.secrets, keep_errors=ERRORS_KEPT
    ) as client:
        client.wait_connected(15.0)
        curses.wrapper(run, client)
    return 0
