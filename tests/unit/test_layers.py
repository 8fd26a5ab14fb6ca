"""The import graph: no circle between modules, and no import that runs back up the layers.

Every module of every package that pyproject.toml installs is parsed with `ast`; every import in
it counts, at the top, inside a function or under ``if TYPE_CHECKING``, since a lazy import is a
dependency all the same. The layers, each importing only those below it or its own:

    configuration (and the compiled-build tooling)
    kinematics and hal
    the wire (protocol, transport, client, security, launcher, options, signals)
    the controller (the loop)
    recording and scenario running
    teleoperation and the consoles
    the command line

`kinematics/` and the scenarios' generators import neither zenoh nor hal (nor anything that
does); hal never imports kinematics. What cannot hold yet is listed in KNOWN_CIRCLES and
KNOWN_UPWARD with its reason, so the lists can only shrink: an entry that no longer happens
fails the test until it is taken out (both are empty since hal/canopen/ became a package).
"""

from __future__ import annotations

import ast
import tomllib
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

CONFIG, MODELS, WIRE, LOOP, RUNNING, OPERATORS, COMMANDS = range(7)
LAYER_NAMES = (
    "configuration",
    "kinematics and hal",
    "the wire",
    "the controller",
    "recording and scenarios",
    "teleoperation and the consoles",
    "the command line",
)

#: A module's layer: the longest prefix of its name listed here decides.
LAYERS = {
    "wristctl.config": CONFIG,
    "wristctl.compiled": CONFIG,
    "wristctl.kinematics": MODELS,
    "wristctl.hal": MODELS,
    # controller/ holds several layers until they have rooms of their own
    "wristctl.controller": LOOP,
    **{
        f"wristctl.controller.{m}": WIRE
        for m in ("protocol", "transport", "client", "security", "launcher", "options", "signals")
    },
    **{
        f"wristctl.controller.{m}": RUNNING
        for m in ("record", "recorder", "replay", "foxglove_live", "scenario_runner", "simtime", "sweep")
    },
    "wristctl.scenarios": RUNNING,
    "wristctl.teleop": OPERATORS,
    **{f"wristctl.controller.{m}": OPERATORS for m in ("console", "introspect", "commission")},
    **{f"wristctl.controller.{m}": COMMANDS for m in ("cli", "demo", "rig", "scenario_cli")},
}

#: Modules that must stay pure: no zenoh and no hal, directly or through what they import.
PURE = (
    "wristctl.kinematics",
    "wristctl.scenarios.scenario",
    "wristctl.scenarios.segments",
    "wristctl.scenarios.loader",
    "wristctl.scenarios.metrics",
)

#: Circles that cannot be broken yet, as the set of their modules, with the reason.
KNOWN_CIRCLES: dict[frozenset[str], str] = {}

#: Imports that run up the layers and cannot be turned yet, (importer, imported): reason.
KNOWN_UPWARD: dict[tuple[str, str], str] = {}


def _modules() -> dict[str, Path]:
    """Every installed module's name and file, from pyproject.toml's package-dir."""
    dirs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    found = {}
    for package, folder in dirs.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = list(path.relative_to(ROOT / folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join([package, *parts])] = path
    return found


def _imports(name: str, path: Path, modules: dict[str, Path]) -> Iterator[str]:
    """The names a module imports: an internal module where the name is one, else the name itself."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                yield sub if sub in modules else base


def _graph() -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    """(internal edges, every imported name) of each module."""
    modules = _modules()
    internal: dict[str, set[str]] = {}
    every: dict[str, set[str]] = {}
    for name, path in modules.items():
        names = set(_imports(name, path, modules))
        every[name] = names
        internal[name] = {_owner(n, modules) for n in names if n.startswith("wristctl")} - {name, None}
    return internal, every


def _owner(imported: str, modules: dict[str, Path]) -> str | None:
    """The module an imported name lives in (`wristctl.kinematics.Pose` is `wristctl.kinematics`)."""
    while imported and imported not in modules:
        imported = imported.rpartition(".")[0]
    return imported or None


def _layer(module: str) -> int:
    best = max((p for p in LAYERS if module == p or module.startswith(p + ".")), key=len, default=None)
    if best is None:
        raise AssertionError(
            f"{module} is in no layer: add its package or module to LAYERS in tests/unit/test_layers.py"
        )
    return LAYERS[best]


def circles(graph: dict[str, set[str]]) -> list[frozenset[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[frozenset[str]] = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in graph:
                    continue
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = set()
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.add(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(frozenset(component))
    return found


def upward(graph: dict[str, set[str]]) -> dict[tuple[str, str], str]:
    """Every import of a module from a higher layer, with the two layers named."""
    return {
        (a, b): f"{a} ({LAYER_NAMES[_layer(a)]}) imports {b} ({LAYER_NAMES[_layer(b)]})"
        for a, targets in graph.items()
        for b in targets
        if _layer(b) > _layer(a)
    }


def _reach(graph: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = {start}, [start]
    while todo:
        for nxt in graph.get(todo.pop(), ()):
            if nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    return seen


GRAPH, IMPORTS = _graph()


def _covers(known: frozenset[str], circle: frozenset[str]) -> bool:
    return known <= circle


def test_every_module_is_parsed_and_in_a_layer():
    assert {"wristctl.kinematics.pose", "wristctl.hal.registry", "wristctl.controller.core"} <= set(GRAPH)
    for module in GRAPH:
        _layer(module)


def test_no_import_circle_between_modules():
    found = circles(GRAPH)
    new = [c for c in found if not any(_covers(k, c) for k in KNOWN_CIRCLES)]
    assert not new, "import circles: " + "; ".join(" <-> ".join(sorted(c)) for c in new)


def test_no_import_runs_back_up_the_layers():
    new = {k: v for k, v in upward(GRAPH).items() if k not in KNOWN_UPWARD}
    assert not new, "imports up the layers:\n" + "\n".join(sorted(new.values()))


def test_the_known_exceptions_still_happen_or_are_taken_out():
    modules = set(GRAPH)
    found = circles(GRAPH)
    ups = upward(GRAPH)
    gone = []
    for known, reason in KNOWN_CIRCLES.items():
        if not known <= modules:
            # renamed by the move that breaks it: said in the run's summary (-ra), until the entry goes
            pytest.skip(
                f"KNOWN_CIRCLES names modules that no longer exist ({', '.join(sorted(known - modules))}): "
                f"take the entry out ({reason})"
            )
        if not any(_covers(known, c) for c in found):
            gone.append(" <-> ".join(sorted(known)))
    gone += [f"{a} -> {b}" for (a, b) in KNOWN_UPWARD if (a, b) not in ups]
    assert not gone, "these known exceptions no longer happen; take them out of the lists: " + "; ".join(gone)


@pytest.mark.parametrize("pure", PURE)
def test_kinematics_and_the_scenario_generators_import_neither_zenoh_nor_hal(pure):
    members = [m for m in GRAPH if m == pure or m.startswith(pure + ".")]
    assert members, pure
    for module in members:
        for reached in _reach(GRAPH, module):
            assert not reached.startswith("wristctl.hal"), f"{module} reaches {reached}"
            bad = sorted(n for n in IMPORTS[reached] if n == "zenoh" or n.startswith("zenoh."))
            assert not bad, f"{module} reaches {reached}, which imports {bad}"


def test_hal_never_imports_kinematics():
    for module in (m for m in GRAPH if m.startswith("wristctl.hal")):
        reached = sorted(r for r in _reach(GRAPH, module) if r.startswith("wristctl.kinematics"))
        assert not reached, f"{module} reaches {reached}"


# ----------------------------------------------------------------- the checker itself
def test_the_circle_finder_finds_a_circle_and_only_circles():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set(), "e": {"d"}}
    assert circles(graph) == [frozenset({"a", "b", "c"})]
    assert circles({"a": {"b"}, "b": set()}) == []


def test_a_lazy_import_inside_a_function_counts(tmp_path):
    pkg = tmp_path / "p"
    pkg.mkdir()
    (pkg / "one.py").write_text("def f():\n    from wristctl.two import x\n")
    modules = {"wristctl.one": pkg / "one.py", "wristctl.two": pkg / "two.py"}
    assert set(_imports("wristctl.one", pkg / "one.py", modules)) == {"wristctl.two"}


def test_an_upward_import_is_named_with_its_layers():
    graph = {"wristctl.hal.sim": {"wristctl.controller.core"}, "wristctl.controller.core": {"wristctl.hal"}}
    assert upward(graph) == {
        (
            "wristctl.hal.sim",
            "wristctl.controller.core",
        ): "wristctl.hal.sim (kinematics and hal) imports wristctl.controller.core (the controller)"
    }
