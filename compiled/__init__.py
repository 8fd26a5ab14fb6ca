"""The control loop's hot modules compiled to C by mypyc, and the finder that loads them.

The modules in `MODULES` (the tick's path: the core, its state machine, protocol, smoothing,
feedback, and the simulated drive) are the same source whether they run compiled or interpreted:
mypyc compiles the typed Python itself, with the same IEEE double arithmetic, so the two give the
same numbers bit for bit (tests/unit/test_compiled.py holds them to it). A build is kept in the
cache (`$WRISTCTL_CACHE`, else `~/.cache/wristctl`) under the digest of every source it was
built from, and of the compiler and interpreter: a build is used only for exactly the sources
it was made of, never for an edited tree. `make install` builds it (`python -m
wristctl.compiled build`); without one, or with `WRISTCTL_COMPILED=0`, the modules run
interpreted, and `status()` says which and why (`wristctl run` logs it, `stats` carries it).

The finder is installed by the packages that hold compiled modules (`wristctl.hal`,
`wristctl.controller`) before they import any of them; it serves only the modules of a
matching build and leaves every other import to Python.
"""

from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import os
import sys
import sysconfig
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

#: The modules compiled, in the packages' own folders (package folder, module).
MODULES = (
    ("hal", "values"),
    ("hal", "checks"),
    ("hal", "physics"),
    ("hal", "sim"),
    ("controller", "states"),
    ("controller", "protocol"),
    ("controller", "stream"),
    ("controller", "smoothing"),
    ("controller", "backlash"),
    ("controller", "inbox"),
    ("controller", "feedback"),
    ("controller", "tip_feedback"),
    ("controller", "core"),
)
#: What the compiled modules import (and so may assume) beside themselves: an edit to any of these makes
#: a new build, so compiled code never runs against sources it was not built with. A folder stands for
#: every source in it.
DEPENDS_ON = (
    "config",
    "kinematics",
    "compiled",
    "hal/__init__.py",
    "hal/interface.py",
    "hal/causes.py",
    "hal/registry.py",
    "hal/wires.py",
    "controller/__init__.py",
)
ROOT = Path(__file__).resolve().parent.parent  # the folder holding the packages' folders
ENV = "WRISTCTL_COMPILED"
GROUP = "wristctl_tick"  # mypyc's name of the build's shared library


def module_names() -> list[str]:
    return [f"wristctl.{pkg}.{mod}" for pkg, mod in MODULES]


def sources(root: Path = ROOT) -> list[Path]:
    """Every source a build depends on, in a fixed order (under `root`, laid out as this tree)."""
    files = {root / pkg / f"{mod}.py" for pkg, mod in MODULES}
    for dep in DEPENDS_ON:
        files.update((root / dep).glob("*.py") if (root / dep).is_dir() else [root / dep])
    return sorted(files)


def digest(root: Path = ROOT) -> str:
    """The build's identity: its sources (under `root`), the interpreter and the compiler's version."""
    h = hashlib.sha256()
    h.update(sys.version.encode())
    h.update(str(sysconfig.get_config_var("EXT_SUFFIX")).encode())
    try:
        from importlib.metadata import version

        h.update(version("mypy").encode())
    except Exception:  # noqa: BLE001  (no mypy: no build can match, and none is needed)
        h.update(b"no mypy")
    for path in sources(root):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:20]


def cache_root() -> Path:
    """Where builds are kept: $WRISTCTL_CACHE, else $XDG_CACHE_HOME/wristctl, else ~/.cache/wristctl."""
    if os.environ.get("WRISTCTL_CACHE"):
        return Path(os.environ["WRISTCTL_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "wristctl"


def build_dir(d: str | None = None) -> Path:
    return cache_root() / f"compiled-{d or digest()}"


@dataclass
class Status:
    """Whether the hot modules run compiled, and why not when they do not."""

    compiled: bool
    reason: str
    build: Path | None = None

    def describe(self) -> str:
        return f"compiled (mypyc, {self.build})" if self.compiled else f"interpreted ({self.reason})"


_status: Status | None = None


def status() -> Status:
    """What `install_finder` found (computed on first use)."""
    global _status
    if _status is None:
        _status = _find()
    return _status


def _find() -> Status:
    if os.environ.get(ENV, "1").strip().lower() in ("0", "no", "false", "off"):
        return Status(False, f"{ENV}={os.environ[ENV]}")
    try:
        d = digest()
    except OSError as e:
        return Status(False, f"the sources could not be read: {e}")
    where = build_dir(d)
    if not (where / "BUILT").exists():
        return Status(
            False,
            f"no build for these sources in {cache_root()}: `make install` or `python -m wristctl.compiled build`",
        )
    return Status(True, "", where)


class _Finder(importlib.abc.MetaPathFinder):
    """Serves the compiled modules of one build; every other import goes on to Python's finders."""

    def __init__(self, where: Path) -> None:
        suffix = sysconfig.get_config_var("EXT_SUFFIX")
        self.files = {f"wristctl.{pkg}.{mod}": where / "wristctl" / pkg / f"{mod}{suffix}" for pkg, mod in MODULES}
        self.files[f"{GROUP}__mypyc"] = where / f"{GROUP}__mypyc{suffix}"

    def find_spec(
        self, fullname: str, path: object = None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        file = self.files.get(fullname)
        if file is None or not file.exists():
            return None
        loader = importlib.machinery.ExtensionFileLoader(fullname, str(file))
        return importlib.util.spec_from_file_location(fullname, str(file), loader=loader)


def install_finder() -> Status:
    """Serve the compiled modules when a build matches the sources (idempotent); what was found."""
    st = status()
    if st.compiled and st.build is not None and not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.insert(0, _Finder(st.build))
    return st
