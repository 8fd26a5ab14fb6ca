"""The error rate limiter: at most N errors per key and second go out; the rest are counted, never dropped
in silence, and summarised per key when the second ends or at shutdown."""

from __future__ import annotations

import re

from wristctl.controller.service import ErrorLimiter

_HELD = re.compile(r"^(\d+) more error\(s\) on (\S+) held back")


def test_admits_up_to_the_limit_per_key_and_counts_the_rest():
    lim = ErrorLimiter(3)
    lim.tick(0.0, 100.0)
    assert [lim.admit("wrist/servo_cp") for _ in range(5)] == [True, True, True, False, False]
    assert [lim.admit("wrist/move_jp") for _ in range(2)] == [True, True]  # keys are limited separately
    assert lim.tick(0.5, 100.5) == []  # the window has not ended
    out = lim.tick(1.0, 101.0)
    assert out == [
        {
            "stamp": 101.0,
            "key": "wrist/servo_cp",
            "message": "2 more error(s) on wrist/servo_cp held back " + ErrorLimiter.WHY,
        }
    ]
    assert lim.admit("wrist/servo_cp")  # a new window
    assert lim.tick(2.5, 102.5) == []  # nothing held in it: no summary


def test_the_admitted_and_summarised_counts_add_up_to_what_was_offered():
    lim = ErrorLimiter(50)
    offered, admitted, summarised = 0, 0, 0
    t = 0.0
    lim.tick(t, t)
    for k in range(20_000):  # a 20 kHz flood on one key for one second, then the window ends
        t = k / 20_000
        for s in lim.tick(t, t):
            summarised += int(_HELD.match(s["message"]).group(1))
        offered += 1
        admitted += lim.admit("wrist/servo_cp")
    for s in lim.tick(1.0, 1.0) + lim.flush(1.0):
        summarised += int(_HELD.match(s["message"]).group(1))
    assert admitted == 50 and admitted + summarised == offered


def test_flush_reports_what_is_still_held_at_shutdown():
    lim = ErrorLimiter(1)
    lim.tick(0.0, 0.0)
    lim.admit("a")
    lim.admit("a")
    lim.admit("b")
    lim.admit("b")
    lim.admit("b")
    out = {s["key"]: s["message"] for s in lim.flush(9.0)}
    assert out == {"a": "1 more error(s) on a held back (flood)", "b": "2 more error(s) on b held back (flood)"}
    assert lim.flush(9.0) == []  # said once
