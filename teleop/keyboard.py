"""The keyboard as a master (``wristctl teleop keyboard``): the arrow keys set the tip's tilt, in a terminal.

Arrow keys tilt the tip (up/down towards +x/-x, right/left towards +y/-y, 2 degrees a press);
`e` enable, `h` home, `p` pause, `r` resume, `d` disable, `x` reset, `c` straight, `q` quit.
The tilt is absolute ('c' points the tip straight along the base axis). The keyboard drives the
wrist through the same clutch mapping as every master (scale 1, no filter, the clutch engaged
whenever the wrist accepts motion). While the wrist is ENABLED and homed the console streams
servo_cp at 100 Hz, so releasing the keys holds the pose and closing the console trips the
watchdog; while it cannot move, the keys that move it do nothing and say why, and the tilt is
where the wrist is, so that following starts from there. The screen shows the state, the
commanded and measured orientation, the lead-screw positions and the latest errors.
"""

from __future__ import annotations

import argparse
import curses
import dataclasses
import math
import threading
import time
from collections.abc import Callable
from typing import Any

from wristctl.config import load_config
from wristctl.config.controller import CameraFrame, check_teleop
from wristctl.controller import options
from wristctl.controller import protocol as P
from wristctl.controller.client import ERRORS_KEPT, WristClient
from wristctl.kinematics import direction_to_angles, quaternion
from wristctl.teleop.device import register_device
from wristctl.teleop.drive import served_timeout
from wristctl.teleop.mapping import MasterMapping, TeleopState
from wristctl.teleop.runner import TeleopRunner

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


#: The keys that move the wrist: the tilt (deg) each adds; 'c' sets it straight.
MOVES = {
    curses.KEY_UP: (STEP_DEG, 0.0),
    curses.KEY_DOWN: (-STEP_DEG, 0.0),
    curses.KEY_RIGHT: (0.0, STEP_DEG),
    curses.KEY_LEFT: (0.0, -STEP_DEG),
}
STRAIGHT = ord("c")
_KEY_NAMES = {curses.KEY_UP: "up", curses.KEY_DOWN: "down", curses.KEY_RIGHT: "right", curses.KEY_LEFT: "left"}
#: The console's largest tilt (deg): beyond the wrist's bending, which the controller saturates.
MAX_TILT_DEG = 120.0


class Console:
    """The console's state: the tilt it commands (deg) and what it shows.

    The tilt is absolute: the wrist is to point where it says, 'c' straight. While the wrist cannot move
    (not ENABLED, homed and idle) the keys that move it do nothing and say so, and the tilt is where the
    wrist is, so that following starts from there: the keyboard's clutch engages on the wrist's own
    direction, and tilt and wrist agree from the first goal on.
    """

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
        if k in MOVES or k == STRAIGHT:
            if not self.streaming():
                name = "c (straight)" if k == STRAIGHT else _KEY_NAMES[k]
                self.note = f"{name} ignored: the wrist cannot move now ({self._why_not()}); e enable, h home"
                return True
            if k == STRAIGHT:
                self.tx = self.ty = 0.0
            else:
                self.tx += MOVES[k][0]
                self.ty += MOVES[k][1]
        elif k in KEYS:
            self.client.command(KEYS[k], wait=False)
            self.note = f"sent {KEYS[k]}"
        r = math.hypot(self.tx, self.ty)
        if r > MAX_TILT_DEG:
            self.tx, self.ty = self.tx * MAX_TILT_DEG / r, self.ty * MAX_TILT_DEG / r
        return True

    def _why_not(self) -> str:
        if self.runner is None:
            return "not connected"
        m = self.runner.mapping
        return m.not_ready_why or f"not following yet ({m.state.value})"

    def follow_wrist(self) -> None:
        """The tilt set to where the wrist points (while it is not following the keys)."""
        d = self.runner.mapping.wrist_direction if self.runner is not None else None
        if d is None:
            return
        th, ph = direction_to_angles(d)
        self.tx, self.ty = math.degrees(th) * math.cos(ph), math.degrees(th) * math.sin(ph)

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
            (
                f"commanded: theta {math.degrees(th):6.1f} deg  phi {math.degrees(ph):7.1f} deg"
                if self.streaming()
                else "commanded: - (the keys move the wrist once it is ENABLED and homed)"
            ),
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
    """The keyboard as a master: its tilt is the master orientation, scale 1, no filter, and its clutch engaged
    whenever the wrist accepts motion (its words speak of no clutch)."""
    cfg = load_config().controller.teleop
    # its tilt is absolute, in the wrist's base frame (the screen shows it so): no camera's frame between
    cfg = dataclasses.replace(
        cfg, rate_hz=RATE_HZ, scale=1.0, filter=dataclasses.replace(cfg.filter, kind="none"), camera=CameraFrame()
    )

    def note(status: dict[str, Any]) -> None:
        console.note = status["message"]

    return TeleopRunner(client, MasterMapping(cfg, clutch=False), cfg, status=note, source="keyboard", log_events=False)


def keyboard_loop(
    console: Console,
    read_key: Callable[[], int],
    draw: Callable[[], None] | None = None,
    stop: threading.Event | None = None,
) -> None:
    """The keyboard console's loop: keys as `read_key` gives them (-1: none waiting), the stream at RATE_HZ,
    the screen redrawn at 20 Hz; until 'q' (or `stop`)."""
    runner = console.runner
    assert runner is not None
    runner.push("present", True)
    period = 1.0 / RATE_HZ
    next_send = time.monotonic()
    next_draw = 0.0
    while stop is None or not stop.is_set():
        k = read_key()
        while k != -1:
            if not console.key(k):
                return
            k = read_key()
        now = time.monotonic()
        if now >= next_send:
            next_send += period
            if now > next_send:
                next_send = now + period
            if not console.streaming():
                console.follow_wrist()  # following starts from where the wrist is, not from keys pressed before
            th, ph = console.theta_phi
            runner.push("orientation", quaternion(th, ph))
            # the clutch is held whenever the controller is ready (as the mapping judged it at the last tick)
            runner.push("clutch", runner.mapping.ready)
            runner.tick(now)
        if draw is not None and now >= next_draw:
            next_draw = now + 0.05
            draw()
        wake = min(next_send, next_draw) if draw is not None else next_send
        time.sleep(max(0.0, wake - time.monotonic()))


def run(scr: curses.window, client: WristClient) -> None:
    curses.curs_set(0)
    scr.nodelay(True)
    scr.keypad(True)
    console = Console(client)
    console.runner = keyboard_runner(client, console)
    keyboard_loop(console, scr.getch, lambda: console.draw(scr))


def cmd_keyboard(args: argparse.Namespace) -> int:
    with WristClient(
        connect=[args.connect], prefix=args.prefix, secrets=args.secrets, keep_errors=ERRORS_KEPT
    ) as client:
        served = client.wait_connected(15.0)
        timeout, whose = served_timeout(served, args.prefix or load_config().controller.zenoh.prefix)
        cfg = load_config().controller.teleop
        check_teleop(dataclasses.replace(cfg, rate_hz=RATE_HZ), timeout, "the keyboard's stream", timeout_of=whose)
        curses.wrapper(run, client)
    return 0


@register_device("keyboard")
class Keyboard:
    """The terminal's keys as a master (see the module docstring)."""

    summary = "drive the wrist from the terminal"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        options.add_connect(parser)
        options.add_prefix(parser)
        options.add_secrets(parser)

    def run(self, args: argparse.Namespace) -> int:
        return cmd_keyboard(args)
