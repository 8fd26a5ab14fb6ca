"""Master devices by name: the contract a device offers, and its registration.

A device is one class and one registration: `register_device("name")` on a class that offers
`MasterDevice` makes ``wristctl teleop name`` a subcommand, with the options the class adds and
its `run` as the command. A device whose samples go through the clutch mapping (every master so
far but the simulated hand) derives from `StreamedDevice`, which gives it the common options
(``--connect``, ``--prefix``, ``--scale``, ``--filter``, ``--rate``, ``--enable``, ``--duration``,
``--status-prefix``) and the stream's run, so that it only says how to start its samples
(`StreamedDevice.attach`). docs/howto-device.md walks through adding one.

The built-in devices register themselves when `wristctl.teleop` is imported; a package outside
this tree declares the module that registers its device as an entry point of the group
``wristctl.devices`` (``name = "package.module"``), which `device_names` and `device_class` import.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import threading
from collections.abc import Callable
from importlib.metadata import entry_points
from typing import ClassVar, Protocol, TypeVar, runtime_checkable

from wristctl.controller.transport import Bus
from wristctl.teleop.drive import drive, teleop_options
from wristctl.teleop.runner import TeleopRunner

GROUP = "wristctl.devices"
log = logging.getLogger(__name__)


@runtime_checkable
class MasterDevice(Protocol):
    """What ``wristctl teleop NAME`` needs of a device: a one-line summary, its options, and its run.

    The class is built with no arguments when the command line is; `run` gets the parsed options
    and returns the process's exit status (0, or 2 for an option the run refuses).
    """

    #: One line for ``wristctl teleop --help`` and ``wristctl teleop NAME --help``.
    summary: ClassVar[str]

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        """Add the device's options to its subcommand's parser."""
        ...

    def run(self, args: argparse.Namespace) -> int:
        """Drive the wrist from the device until it is stopped; the exit status."""
        ...


class StreamedDevice:
    """A device whose samples go through the clutch mapping and the stream (`TeleopRunner`).

    A subclass sets `summary`, may add options in `add_device_arguments`, and starts handing its
    samples to the runner in `attach` (`runner.push(kind, value, wall_stamp)` from any thread:
    "orientation" [w, x, y, z], "rate" (rad/s, 3), "present" and "clutch" (bool), "refused" (why)).
    `attach` returns at once; the stream runs until a signal, ``--duration`` or `stop` is set.
    """

    summary: ClassVar[str] = ""

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        self.add_device_arguments(parser)
        teleop_options(parser)

    def add_device_arguments(self, parser: argparse.ArgumentParser) -> None:
        """The device's own options (none by default)."""

    def source(self, args: argparse.Namespace) -> str:
        """The name its status is published under (``{source}/teleop_status``) without --status-prefix."""
        return type(self).__name__.lower()

    def attach(self, args: argparse.Namespace, runner: TeleopRunner, bus: Bus, stop: threading.Event) -> None:
        """Start handing the device's samples to `runner` (on `bus`, a session for master keys)."""
        raise NotImplementedError(f"{type(self).__name__} does not say how its samples reach the stream (attach)")

    def run(self, args: argparse.Namespace) -> int:
        return drive(args, self.source(args), lambda runner, bus, stop: self.attach(args, runner, bus, stop))


D = TypeVar("D", bound=type)
_DEVICES: dict[str, type] = {}
_SAID: set[str] = set()  # the entry points' problems already said


def register_device(name: str) -> Callable[[D], D]:
    """Class decorator: make the device available as ``wristctl teleop name``.

    ValueError if the class does not offer `MasterDevice` or another class holds the name.
    """

    def deco(cls: D) -> D:
        missing = [a for a in ("summary", "add_arguments", "run") if not hasattr(cls, a)]
        if missing or not getattr(cls, "summary", ""):
            what = ", ".join(missing) if missing else "a summary"
            raise ValueError(f"device {name!r}: {cls.__qualname__} lacks {what} (teleop.device.MasterDevice)")
        held = _DEVICES.get(name)
        if held is not None and held is not cls:
            raise ValueError(f"device name {name!r} is already registered by {held.__module__}.{held.__qualname__}")
        _DEVICES[name] = cls
        return cls

    return deco


def _load_entry_points() -> list[str]:
    """Import the modules the installed packages declare (each registers its device); what failed, said."""
    failed = []
    for ep in entry_points(group=GROUP):
        if ep.name in _DEVICES:
            continue
        try:
            importlib.import_module(ep.value.partition(":")[0])
        except ImportError as e:
            failed.append(f"entry point {GROUP}:{ep.name} = {ep.value!r} cannot be imported: {e}")
            continue
        if ep.name not in _DEVICES:
            failed.append(f"entry point {GROUP}:{ep.name} = {ep.value!r}: its module registers no device of that name")
    return failed


def device_names() -> list[str]:
    """The registered devices' names, sorted; an installed entry point that registers none is said on the log."""
    for problem in _load_entry_points():
        if problem not in _SAID:
            _SAID.add(problem)
            log.warning("%s: it is left out of wristctl teleop", problem)
    return sorted(_DEVICES)


def device_class(name: str) -> type:
    """The class of the device `name` (ValueError naming the choices if there is none)."""
    problems = _load_entry_points() if name not in _DEVICES else []
    cls = _DEVICES.get(name)
    if cls is None:
        said = "; ".join(problems)
        raise ValueError(
            f"{name!r} is not a registered master device ({', '.join(_DEVICES)})" + (f"; {said}" if said else "")
        )
    return cls
