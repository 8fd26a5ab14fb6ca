"""docs/recording.md's example of `scenarios.tables.read_tables`, run on a recording `wristctl record` made of a
running controller, and its tables checked against the file as the mcap library reads it."""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import re
from collections import Counter
from pathlib import Path

from mcap.reader import make_reader

from tests.sim.test_replay_options import session  # noqa: F401 (the fixture: a recording of a running controller)
from wristctl.scenarios.tables import read_tables

DOC = Path(__file__).resolve().parents[2] / "docs" / "recording.md"


def _example() -> str:
    text = DOC.read_text()
    part = text[text.index("## A recording as arrays") :]
    return re.search(r"```python\n(.*?)```", part, re.S).group(1)


def test_the_documented_example_runs_on_the_recording_it_names():
    """The example reads docs/data/session.mcap, which `wristctl record` took of a homed controller, from the
    repository's root (tests/unit/test_docs.py runs every example so too); here its output is checked."""
    root = DOC.parents[1]
    out = io.StringIO()
    cwd = os.getcwd()
    os.chdir(root)
    try:
        with contextlib.redirect_stdout(out):
            exec(compile(_example(), "docs/recording.md", "exec"), {})
    finally:
        os.chdir(cwd)
    text = out.getvalue()
    n = sum(1 for _ in _messages(root / "docs" / "data" / "session.mcap", "/wrist/measured_js"))
    assert re.search(rf"^{n} samples of \('stamp', .*\) over 1\.\d+ s, q1 within \[", text, re.M), text
    assert "operating states: ['ENABLED']" in text and "'entities'" in text, text
    meta = read_metadata(root / "docs" / "data" / "session.mcap")
    assert meta["wristctl"]["recorded_by"] == "wristctl record"


def _messages(path: Path, topic: str):
    with open(path, "rb") as f:
        for _s, c, m in make_reader(f).iter_messages():
            if c.topic == topic:
                yield m


def read_metadata(path: Path) -> dict:
    with open(path, "rb") as f:
        return {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}


def test_the_tables_hold_every_message_and_number_of_the_recording(session):  # noqa: F811
    tables = read_tables(session)
    with open(session, "rb") as f:
        msgs = [
            (c.topic, m.log_time, json.loads(m.data)) for _s, c, m in make_reader(f).iter_messages(log_time_order=True)
        ]
    assert {k: len(t) for k, t in tables.items()} == dict(Counter(topic for topic, _, _ in msgs))
    t0 = msgs[0][1]
    js = tables["/wrist/measured_js"]
    mine = [(t, m) for topic, t, m in msgs if topic == "/wrist/measured_js"]
    assert js.t0_ns == t0
    for row, (t, m) in zip(js.data, mine, strict=True):
        assert row[0] == (t - t0) / 1e9
        assert row[js.columns.index("stamp")] == m["stamp"]
        assert [row[js.columns.index(f"position.{i}")] for i in range(2)] == m["position"]
        seq = row[js.columns.index("seq")] if "seq" in js.columns else math.nan
        assert (math.isnan(seq) and m.get("seq") is None) or seq == m["seq"]
    if all(m.get("seq") is None for _t, m in mine):  # no command was streamed: said, not dropped unsaid
        assert js.skipped == {"seq": "null in every message"}
    state = tables["/wrist/operating_state"].text["state"]
    assert state == [m["state"] for topic, _t, m in msgs if topic == "/wrist/operating_state"]
