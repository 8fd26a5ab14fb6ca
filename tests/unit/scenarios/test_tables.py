"""`scenarios.tables.read_tables` over generated recordings: every message is a row in log-time order, every
number is in its column (NaN where a message lacks it), every text in `text`, and what is neither is named."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wristctl.scenarios.recording import write_mcap
from wristctl.scenarios.tables import TablesError, read_tables

T0 = 1_800_000_000.0
number = st.floats(-1e6, 1e6, allow_nan=False)
message = st.fixed_dictionaries(
    {},
    optional={
        "x": number,
        "flag": st.booleans(),
        "position": st.lists(number, min_size=3, max_size=3),
        "nested": st.fixed_dictionaries({"a": number}),
        "state": st.sampled_from(["ENABLED", "FAULT"]),
    },
)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 10.0), st.sampled_from(["/w/measured_js", "/w/stats"]), message), min_size=1))
def test_every_message_and_number_is_in_its_table(tmp_path_factory, msgs):
    path = write_mcap(tmp_path_factory.mktemp("t") / "r.mcap", [(T0 + t, topic, m) for t, topic, m in msgs])
    tables = read_tables(path)
    first = min(round((T0 + t) * 1e9) for t, _, _ in msgs)
    for topic in {topic for _, topic, _ in msgs}:
        mine = sorted(((round((T0 + t) * 1e9), m) for t, tp, m in msgs if tp == topic), key=lambda r: r[0])
        table = tables[topic]
        assert len(table) == len(mine) and table.columns[0] == "t" and table.t0_ns == first
        for i, (t_ns, m) in enumerate(mine):
            assert table["t"][i] == (t_ns - first) / 1e9
            flat = {"x": m.get("x"), "flag": None if "flag" not in m else float(m["flag"])}
            flat |= {f"position.{k}": m["position"][k] for k in range(3)} if "position" in m else {}
            flat |= {"nested.a": m["nested"]["a"]} if "nested" in m else {}
            for name, value in flat.items():
                if name in table.columns:
                    got = table[name][i]
                    assert (value is None and math.isnan(got)) or got == value, (name, value, got)
                else:
                    assert value is None
            if "state" in table.text:
                assert table.text["state"][i] == m.get("state")


def test_what_cannot_be_a_column_is_named_and_a_bad_file_is_refused(tmp_path):
    path = write_mcap(
        tmp_path / "r.mcap",
        [(T0, "/w/scene", {"entities": [{"id": "a"}], "fault": None, "stamp": 1.0})],
    )
    (table,) = read_tables(path).values()
    assert table.skipped == {"entities": "a list of 1 tables or mixed values", "fault": "null in every message"}
    with pytest.raises(KeyError, match="no column 'nope'"):
        table["nope"]
    with pytest.raises(TablesError, match="no table for /w/other"):
        read_tables(path, topics=["/w/other"])
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file")
    with pytest.raises(TablesError, match="junk.mcap: not a readable MCAP file"):
        read_tables(tmp_path / "junk.mcap")
