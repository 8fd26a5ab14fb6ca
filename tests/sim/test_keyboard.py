"""The keyboard console's loop (teleop.keyboard.keyboard_loop) against a real controller: keys pressed
while the wrist cannot move do nothing and say so, 'c' straight is straight, and its words speak of no
clutch. The keys come from a queue instead of a terminal; everything else is what `wristctl teleop
keyboard` runs."""

from __future__ import annotations

import curses
import math
import queue
import random
import threading
import time

import pytest

from wristctl.controller import protocol as P
from wristctl.teleop.keyboard import Console, keyboard_loop, keyboard_runner


class Keys:
    """Keys for the loop; `press` returns once the loop has handled the key (it asked for the next)."""

    def __init__(self) -> None:
        self.q: queue.Queue[int] = queue.Queue()
        self.handled = threading.Event()

    def read(self) -> int:
        try:
            return self.q.get_nowait()
        except queue.Empty:
            self.handled.set()
            return -1

    def press(self, *keys: int) -> None:
        for k in keys:
            self.handled.clear()
            self.q.put(k)
            assert self.handled.wait(5.0), "the loop did not take the key"


def _until(what, timeout: float = 15.0) -> None:
    deadline = time.monotonic() + timeout
    while not what():
        assert time.monotonic() < deadline, "not within the deadline"
        time.sleep(0.01)  # a condition of the loop's thread, polled with a deadline


@pytest.fixture()
def keyboard(inproc, client_of):
    _, endpoint = inproc
    client = client_of(endpoint)
    console = Console(client)
    console.runner = keyboard_runner(client, console)
    keys = Keys()
    stop = threading.Event()
    th = threading.Thread(target=keyboard_loop, args=(console, keys.read, None, stop), daemon=True)
    th.start()
    yield console, keys, client_of(endpoint)
    stop.set()
    th.join(5.0)


ARROWS = (curses.KEY_UP, curses.KEY_DOWN, curses.KEY_LEFT, curses.KEY_RIGHT)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2])
def test_keys_while_the_wrist_cannot_move_do_nothing_and_straight_is_straight(keyboard, seed):
    """Arrows pressed while DISABLED pre-loaded the tilt, the engage took it as its zero, and 'c' then drove
    the wrist to 10 deg at -90 deg while the screen said theta 0.0."""
    console, keys, monitor = keyboard
    rng = random.Random(seed)
    _until(lambda: monitor.latest(P.OPERATING_STATE) is not None)
    pressed = [rng.choice(ARROWS) for _ in range(rng.randint(3, 12))]
    keys.press(*pressed)  # DISABLED: each does nothing, and says so
    assert (console.tx, console.ty) == (0.0, 0.0) or math.hypot(console.tx, console.ty) < 0.05
    assert "ignored: the wrist cannot move now" in console.note and "e enable, h home" in console.note
    keys.press(ord("c"))
    assert "c (straight) ignored" in console.note
    keys.press(ord("e"))
    monitor.wait_for(P.OPERATING_STATE, lambda s: s["state"] == "ENABLED", timeout=10.0)
    keys.press(*pressed)  # enabled, not homed: still nothing
    keys.press(ord("h"))
    monitor.wait_for(P.OPERATING_STATE, lambda s: s["is_homed"] and not s["is_busy"], timeout=20.0)
    _until(console.streaming)
    # nothing pressed since: the wrist stays straight
    m = monitor.wait_for(P.MEASURED_CP, after=time.monotonic() + 0.3, timeout=5.0)
    assert math.degrees(m.value["theta"]) < 0.2, m.value
    keys.press(*[curses.KEY_UP] * 5, *[curses.KEY_LEFT] * 3)  # 10 deg towards +x, 6 towards -y
    want_phi = math.atan2(-6.0, 10.0)
    monitor.wait_for(
        P.MEASURED_CP,
        lambda m: abs(math.degrees(m["theta"]) - math.hypot(10, 6)) < 0.3 and abs(m["phi"] - want_phi) < 0.02,
        timeout=10.0,
    )
    keys.press(ord("c"))
    assert console.theta_phi[0] == 0.0
    m = monitor.wait_for(P.MEASURED_CP, lambda m: math.degrees(m["theta"]) < 0.1, timeout=10.0)
    t = time.monotonic()
    held = monitor.wait_for(P.MEASURED_CP, after=t + 0.5, timeout=5.0)  # and it stays there
    assert math.degrees(held.value["theta"]) < 0.1, held.value
    said = [msg for _, _, msg in console.runner.events] + [console.note]
    assert said and not [s for s in said if "clutch" in s], said


def test_the_keyboard_s_words_speak_of_no_clutch():
    """The keyboard's status said 'engage the clutch to follow'; a keyboard has no clutch."""
    from wristctl.config import load_config
    from wristctl.teleop.mapping import MasterMapping

    m = MasterMapping(load_config().controller.teleop, scale=1.0, clutch=False)
    said: list[str] = []
    m.operator_present(0.0, True)
    m.clutch(0.0, True)
    said += m.step(0.0).events  # present; engaged, but the controller is not ready
    m.controller_ready(0.01, True)
    m.master(0.01, [1.0, 0.0, 0.0, 0.0])
    m.wrist(0.01, [0.0, 0.0, 1.0])
    m.clutch(0.01, False)
    m.clutch(0.02, True)
    said += m.step(0.02).events  # following
    m.controller_ready(0.03, False, "state DISABLED")
    said += m.step(0.03).events  # stopped
    assert len(said) >= 4, said
    assert not [s for s in said if "clutch" in s], said
    assert any("it follows once the wrist is ENABLED and homed" in s for s in said), said
