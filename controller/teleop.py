"""`wristctl teleop keyboard`: an operator's console in the terminal.

Arrow keys tilt the tip (up/down towards +x/-x, right/left towards +y/-y, 2 degrees a press);
`e` enable, `h` home, `p` pause, `r` resume, `d` disable, `x` reset, `c` straight, `q` quit.
While the wrist is ENABLED and homed the console streams servo_cp at 100 Hz, so releasing the
keys holds the pose and closing the console trips the watchdog. The screen shows the state,
the commanded and measured orientation, the lead-screw positions and the latest errors.
"""

from __future__ import annotations

import argparse
import curses
import math
import time

from wristctl.controller import options
from wristctl.controller import protocol as P
from wristctl.controller.client import WristClient

STEP_DEG = 2.0
RATE_HZ = 100.0
KEYS = {ord("e"): "enable", ord("h"): "home", ord("p"): "pause", ord("r"): "resume", ord("d"): "disable",
        ord("x"): "reset"}


class Console:
    """The console's state: the tilt it commands (deg) and what it shows."""

    def __init__(self, client: WristClient) -> None:
        self.client = client
        self.tx = 0.0
        self.ty = 0.0
        self.note = ""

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
        st = self.client.latest(P.OPERATING_STATE)
        return st is not None and st.value["state"] == "ENABLED" and st.value["is_homed"] and not st.value["is_busy"]

    def draw(self, scr) -> None:
        scr.erase()
        c = self.client
        st = c.latest(P.OPERATING_STATE)
        mc = c.latest(P.MEASURED_CP)
        mj = c.latest(P.MEASURED_JS)
        th, ph = self.theta_phi
        lines = [
            "wristctl teleop: arrows tilt, e enable, h home, p pause, r resume, d disable, x reset, c straight, q quit",
            "",
            (f"state: {st.value['state']}  homed: {st.value['is_homed']}  busy: {st.value['is_busy']}  "
             f"fault: {st.value['fault']}" if st else "state: (waiting for the controller)"),
            f"streaming: {'yes' if self.streaming() else 'no'}   {self.note}",
            f"commanded: theta {math.degrees(th):6.1f} deg  phi {math.degrees(ph):7.1f} deg",
            (f"measured:  theta {math.degrees(mc.value['theta']):6.1f} deg  phi {math.degrees(mc.value['phi']):7.1f} deg"
             f"  (age {mc.age * 1e3:.0f} ms)" if mc else "measured:  -"),
            (f"q: dl1 {mj.value['position'][0]:+.3f} mm  dl2 {mj.value['position'][1]:+.3f} mm" if mj else "q: -"),
            "",
            "errors:",
        ] + [f"  {e}" for e in c.recent_errors(4)]
        h, w = scr.getmaxyx()
        for i, line in enumerate(lines[: h - 1]):
            scr.addnstr(i, 0, line, w - 1)
        scr.refresh()


def run(scr, client: WristClient) -> None:
    curses.curs_set(0)
    scr.nodelay(True)
    scr.keypad(True)
    console = Console(client)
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
            if console.streaming():
                th, ph = console.theta_phi
                client.servo_cp(theta=th, phi=ph)
        if now >= next_draw:
            next_draw = now + 0.05
            console.draw(scr)
        time.sleep(max(0.0, min(next_send, next_draw) - time.monotonic()))


def add_parser(sub) -> None:
    t = sub.add_parser("teleop", help="operator consoles")
    ts = t.add_subparsers(dest="teleop_kind", required=True)
    kb = ts.add_parser("keyboard", help="drive the wrist from the terminal")
    options.add_connect(kb)
    options.add_prefix(kb)
    options.add_secrets(kb)
    kb.set_defaults(func=cmd_keyboard)


def cmd_keyboard(args: argparse.Namespace) -> int:
    with WristClient(connect=[args.connect], prefix=args.prefix, secrets=args.secrets) as client:
        client.wait_connected(15.0)
        curses.wrapper(run, client)
    return 0
