"""hal's modules import each other one way only: no circle, lazy imports inside functions included.

The graph is read from the sources (every ``import`` and ``from ... import`` anywhere in a module, a
function's body too), so it sees what running a path or two would not. An edge goes to the module
named (``from wristctl.hal import cia402`` to ``wristctl.hal.cia402``); that importing a submodule
first runs its package's ``__init__`` is not an edge of the submodule's own, as in canopen's own
``node/{base,local,remote}.py``, whose package imports the modules that never import each other.
"""

from __future__ import annotations

import ast
import importlib.util
from pathlib import Path

import wristctl.hal

HAL = Path(wristctl.hal.__file__).parent


def module_name(path: Path) -> str:
    rel = path.relative_to(HAL).with_suffix("")
    parts = [p for p in rel.parts if p != "__init__"]
    return ".".join(["wristctl.hal", *parts])


def is_module(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


def imports_of(path: Path) -> set[str]:
    """The wristctl.hal modules `path` imports, wherever in it the import is."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                found.add(sub if is_module(sub) else node.module)
    return {n for n in found if n == "wristctl.hal" or n.startswith("wristctl.hal.")}


def graph() -> dict[str, set[str]]:
    g = {module_name(p): imports_of(p) for p in HAL.rglob("*.py")}
    return {m: {n for n in targets if n != m} for m, targets in g.items()}


def circles(g: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected set of more than one module (Tarjan's), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in g.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            part = []
            while True:
                w = stack.pop()
                on.discard(w)
                part.append(w)
                if w == v:
                    break
            if len(part) > 1:
                out.append(sorted(part))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def test_the_circle_finder_finds_a_lazy_import_circle():
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert circles({"a": {"b"}, "b": set()}) == []


def test_hal_s_modules_import_each_other_in_no_circle():
    g = graph()
    assert "wristctl.hal.canopen.master" in g and "wristctl.hal.canopen.emulator" in g
    assert circles(g) == []


def test_the_backend_and_the_emulated_drives_never_import_each_other():
    g = graph()
    master, emulator = g["wristctl.hal.canopen.master"], g["wristctl.hal.canopen.emulator"]
    assert "wristctl.hal.canopen.bus" in master and "wristctl.hal.canopen.bus" in emulator
    assert not {n for n in master if n.startswith("wristctl.hal.canopen")} - {"wristctl.hal.canopen.bus"}
    assert not {n for n in emulator if n.startswith("wristctl.hal.canopen")} - {"wristctl.hal.canopen.bus"}
    assert {"wristctl.hal.canopen.master", "wristctl.hal.canopen.emulator"} <= g["wristctl.hal.canopen.emulated"]
