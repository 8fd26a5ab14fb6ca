"""docs/scenario-format.md against the loader's own rules: every key `scenarios.loader` reads is documented, in its
section, and no documented key is unknown to it; each segment type loads with the keys its row lists, refuses
the file without any of them that is not optional, and refuses a key it does not take."""

from __future__ import annotations

import ast
import inspect
import re
from pathlib import Path

import pytest

from wristctl.scenarios import ScenarioError, load_scenario, loader
from wristctl.scenarios.segments import KINDS

DOC = Path(__file__).resolve().parents[3] / "docs" / "scenario-format.md"
#: the Section methods that read a key, and the loader's helpers that read one (its second argument)
READERS = {"number", "string", "integer", "boolean", "has", "raw", "section", "strings"}
HELPERS = {"_theta", "_deg", "_opt"}


def _read_keys(fn: object, receivers: set[str] | None = None) -> set[str]:
    """The string keys function `fn` of the loader reads: Section.READERS(key) on `receivers` (any when None),
    and the helpers' key arguments (`_theta(s)` reads its default, theta_deg)."""
    tree = ast.parse(inspect.getsource(fn))  # type: ignore[arg-type]
    keys: set[str] = set()
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        if isinstance(f, ast.Attribute) and f.attr in READERS and node.args:
            who = f.value.id if isinstance(f.value, ast.Name) else None
            if (receivers is None or who in receivers) and isinstance(node.args[0], ast.Constant):
                keys.add(node.args[0].value)
        elif isinstance(f, ast.Name) and f.id in HELPERS and node.args:
            who = node.args[0].id if isinstance(node.args[0], ast.Name) else None
            if receivers is not None and who not in receivers:
                continue
            if len(node.args) >= 2 and isinstance(node.args[1], ast.Constant):
                keys.add(node.args[1].value)
            elif f.id == "_theta" and len(node.args) == 1:
                keys.add(inspect.signature(loader._theta).parameters["key"].default)
    return keys


def _doc() -> str:
    return DOC.read_text()


def _part(heading: str) -> str:
    text = _doc()
    start = text.index(heading)
    nxt = text.find("\n## ", start + len(heading))
    return text[start : nxt if nxt > 0 else len(text)]


def _table_rows(part: str) -> list[list[str]]:
    rows = []
    for line in part.splitlines():
        if line.startswith("|") and not re.match(r"^\|[-| ]+\|$", line):
            rows.append([c.strip() for c in line.strip("|").split("|")])
    return rows[1:]  # the header row is not a key


def _names(cell: str) -> list[str]:
    """Backticked identifiers of a cell, quoted values ("theta") and numbers left out."""
    return [m for m in re.findall(r"`([^`]+)`", cell) if re.fullmatch(r"\[*[a-z_][a-z0-9_]*\]*", m)]


def _documented_top() -> set[str]:
    return {n.strip("[]") for row in _table_rows(_part("## The top level")) for n in _names(row[0])}


def _documented_operator() -> set[str]:
    return {n for row in _table_rows(_part("## `[operator]`")) for n in _names(row[0])}


def _type_rows() -> dict[str, tuple[list[str], list[str]]]:
    """segment type -> (its required keys, its optional keys), from the type table's rows."""
    out = {}
    for row in _table_rows(_part("## `[[segment]]`")):
        if len(row) == 3 and _names(row[0]) and _names(row[0])[0] in KINDS:
            required, _sep, optional = row[1].partition("optional")
            no_duration = "no `duration_s`" in row[1]
            req = [n for n in _names(required) if n != "duration_s" or not no_duration]
            out[_names(row[0])[0]] = (req, _names(optional))
    return out


def _documented_segment() -> set[str]:
    common = {n for row in _table_rows(_part("## `[[segment]]`")) if len(row) == 2 for n in _names(row[0])}
    per_type = {n for req, opt in _type_rows().values() for n in (*req, *opt)}
    prose = {"type", "duration_s"}  # "Each segment has a `type` and, except `dots`, a `duration_s`"
    assert "Each segment has a `type` and, except `dots`, a `duration_s`" in _doc()
    return common | per_type | prose


def test_every_key_the_loader_reads_is_documented_in_its_section_and_none_other():
    assert _read_keys(loader._parse, {"top"}) == _documented_top()
    assert _read_keys(loader._parse, {"o"}) == _documented_operator()
    assert _read_keys(loader._parse, {"st"}) == {"theta_deg", "phi_deg"}
    start_row = next(r for r in _table_rows(_part("## The top level")) if "`[start]`" in r[0])
    assert set(_names(start_row[2])) == {"theta_deg", "phi_deg"}
    assert _read_keys(loader._segment) == _documented_segment()


def test_every_segment_type_is_documented():
    assert set(_type_rows()) == set(KINDS)


#: A valid value for each key a segment row may list.
VALUES = {
    "strokes": "2",
    "count": "3",
    "axis": '"theta"',
    "duration_s": "1.0",
    "move_s": "0.5",
    "dwell_s": "0.1",
    "frequency_hz": "1.0",
    "amplitude_deg": "5.0",
    "settle_s": "0.1",
    "saturated": "false",
}


def _file(tmp_path: Path, kind: str, keys: list[str], extra: str = "") -> Path:
    lines = ['name = "t"', 'description = "d"', "[[segment]]", f'type = "{kind}"']
    lines += [f"{k} = {VALUES.get(k, '20.0')}" for k in keys]
    p = tmp_path / f"{kind}.toml"
    p.write_text("\n".join(lines) + "\n" + extra)
    return p


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_each_segment_type_takes_the_keys_its_row_lists(kind, tmp_path):
    required, optional = _type_rows()[kind]
    load_scenario(_file(tmp_path, kind, required))
    if optional:
        load_scenario(_file(tmp_path, kind, [*required, *optional]))
    load_scenario(_file(tmp_path, kind, [*required, "settle_s", "saturated"]))  # the keys every segment may have
    for k in required:
        with pytest.raises(ScenarioError, match=f"{k}: missing key"):
            load_scenario(_file(tmp_path, kind, [x for x in required if x != k]))
    with pytest.raises(ScenarioError, match="unknown key"):
        load_scenario(_file(tmp_path, kind, [*required, "bogus_deg"]))
