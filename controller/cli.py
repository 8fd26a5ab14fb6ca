"""The `wristctl` command line: one entry point whose subcommands live with the code they drive."""

from __future__ import annotations

import argparse
import logging
import logging.handlers
import queue
import sys
import time
from collections.abc import Callable

from wristctl.config import ConfigError, WristctlError


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("wristctl")
    except PackageNotFoundError:  # run from a source tree that was not installed
        return "unknown (not installed)"


def _emulate_drives(args: argparse.Namespace) -> int:
    import threading

    from wristctl.controller.signals import stop_on_signals
    from wristctl.hal.canopen import run_emulator

    stop = threading.Event()
    stop_on_signals(stop)
    return run_emulator(args, stop)


def build_parser() -> argparse.ArgumentParser:
    from wristctl.controller import options
    from wristctl.kinematics import cli as kin_cli

    parser = argparse.ArgumentParser(
        prog="wristctl",
        description="Teleoperation control of a miniature parallel continuum wrist.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages to stderr")
    parser.add_argument("--version", action="version", version=f"wristctl {_version()}")
    sub = parser.add_subparsers(dest="command", required=True)
    kin_cli.add_parser(sub)
    from wristctl.controller import scenario_cli

    scenario_cli.add_parsers(sub)
    from wristctl.teleop import cli as teleop

    teleop.add_parser(sub)
    from wristctl.controller import foxglove_live, record  # wristctl record, wristctl foxglove

    record.add_parser(sub)
    foxglove_live.add_parser(sub)
    from wristctl.controller import console  # wristctl console

    console.add_parser(sub)
    from wristctl.controller import commission  # wristctl canopen

    commission.add_parser(sub)
    from wristctl.controller import introspect  # wristctl topic, wristctl status, wristctl config

    introspect.add_parsers(sub)
    from wristctl.controller import rig  # wristctl launch

    rig.add_parser(sub)
    run = sub.add_parser("run", help="run the controller as a service (sim backend by default)")
    run.add_argument("--backend", help="motor backend (default: hal.toml's, sim)")
    run.add_argument(
        "--emulate-drives",
        action="store_true",
        help="start the backend's drive emulator on its bus in this process (canopen: two CiA 402 drives)",
    )
    run.add_argument(
        "--bus-log",
        metavar="FILE",
        help="canopen: record every frame of the backend's bus (python-can: .asc, .blf, .log candump, .csv, .trc)",
    )
    run.add_argument("--rate", type=float, metavar="HZ", help="loop rate (default: controller.toml's, 1000)")
    options.add_prefix(run)
    run.add_argument("--listen", action="append", metavar="EP", help="zenoh endpoint to listen on (repeatable)")
    options.add_connect(run, repeatable=True)
    run.add_argument("--mode", choices=("peer", "client"), help="zenoh session mode")
    run.add_argument("--zenoh-config", metavar="FILE", help="zenoh JSON5 configuration file")
    run.add_argument("--config", metavar="DIR", help="configuration directory (default: the embedded one)")
    run.add_argument("--secure", action="store_true", help="the secured profile: TLS, user/password, access control")
    options.add_secrets(run, role="controller")
    options.add_plant(run)
    options.add_tracker_noise(run)
    run.add_argument(
        "--allow-insecure-permissions",
        action="store_true",
        help="only warn (instead of refusing to start) when its key, password or credentials file "
        "is accessible by group or others",
    )
    run.add_argument(
        "--realtime",
        action="store_true",
        default=None,
        help="run the loop thread under SCHED_FIFO with locked memory (controller.toml [realtime]); "
        "where the system refuses, normal mode, said on the log and in stats",
    )
    run.add_argument("--rt-priority", type=int, metavar="P", help="SCHED_FIFO priority of the loop (1-99, default 80)")
    run.add_argument("--cpus", type=int, nargs="+", metavar="N", help="pin the loop thread to these CPUs")
    run.add_argument(
        "--fault-injection",
        action="store_true",
        help="accept {prefix}/sim/inject (tests of the safety behaviour; never on a real wrist)",
    )
    run.set_defaults(func=_run)
    sub.add_parser("backends", help="list the registered motor backends (entry points wristctl.backends)").set_defaults(
        func=lambda a: __import__("wristctl.hal.registry", fromlist=["print_backends"]).print_backends()
    )
    emu = sub.add_parser(
        "emulate-drives",
        help="emulate the two CiA 402 drives of hal.toml's [canopen] on its bus, in this process, until a signal",
    )
    emu.add_argument("--config", metavar="DIR", help="configuration directory (default: the embedded one)")
    emu.add_argument("--interface", help="python-can interface (default: [canopen]'s; udp_multicast between processes)")
    emu.add_argument("--channel", help="bus channel (default: [canopen]'s)")
    emu.add_argument("--rt-priority", type=int, default=0, metavar="P", help="run the drives under SCHED_FIFO P")
    emu.set_defaults(func=_emulate_drives)
    router = sub.add_parser("router", help="run a zenoh router for multi-host deployments")
    router.add_argument("--listen", action="append", metavar="EP", help="endpoint to listen on (repeatable)")
    router.add_argument(
        "--secure", action="store_true", help="the secured profile (TLS, user/password, access control)"
    )
    router.add_argument("--secrets", metavar="DIR", help="secrets folder (default $WRISTCTL_SECRETS or ./secrets)")
    router.add_argument("--zenoh-config", metavar="FILE", help="zenoh JSON5 configuration file")
    router.add_argument("--config", metavar="DIR", help="configuration directory")
    router.add_argument(
        "--allow-insecure-permissions",
        action="store_true",
        help="only warn (instead of refusing to start) when its key, password or credentials file "
        "is accessible by group or others",
    )
    router.set_defaults(func=lambda a: __import__("wristctl.controller.run", fromlist=["run_router"]).run_router(a))
    secure = sub.add_parser("secure", help="credentials of the secured profile")
    ss = secure.add_subparsers(dest="secure_command", required=True)
    init = ss.add_parser("init", help="create a development CA, certificates and credentials")
    init.add_argument("dir")
    init.add_argument(
        "--host", action="append", help="host name or address the certificates are valid for (repeatable)"
    )
    init.add_argument(
        "--operator",
        action="append",
        metavar="WRIST",
        help="also make the principal operator-WRIST, which may command the prefix WRIST only (repeatable)",
    )
    init.set_defaults(
        func=lambda a: __import__("wristctl.controller.run", fromlist=["run_secure_init"]).run_secure_init(a)
    )
    demo = sub.add_parser("demo", help="show the whole system working on the simulated backend")
    demo.add_argument("--out", default="reports/demo", help="folder for the pictures and reports")
    demo.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bars")
    demo.set_defaults(func=_demo)
    return parser


def _run(args: argparse.Namespace) -> int:
    from wristctl.controller.run import run_service

    return run_service(args)


def _demo(args: argparse.Namespace) -> int:
    from wristctl.controller.demo import run_demo

    return run_demo(args)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    flush = _log_to_stderr(logging.DEBUG if args.verbose else logging.INFO)
    try:
        if args.command == "kin":
            from wristctl.kinematics import cli as kin_cli

            return kin_cli.run(args)
        code: int = args.func(args)
        return code
    except ConfigError as e:
        print(f"wristctl: {e}", file=sys.stderr)
        return 2
    except WristctlError as e:
        print(f"wristctl: {e}", file=sys.stderr)
        return 1
    finally:
        flush()


class _DroppingQueueHandler(logging.handlers.QueueHandler):
    """Hands records to the writer thread; when its bounded queue is full the record is counted, not waited for."""

    def __init__(self, q: queue.Queue[logging.LogRecord]) -> None:
        super().__init__(q)
        self.dropped = 0

    def enqueue(self, record: logging.LogRecord) -> None:
        try:
            self.queue.put_nowait(record)
        except queue.Full:
            self.dropped += 1


def _log_to_stderr(level: int) -> Callable[[], None]:
    """Log to stderr from a writer thread of its own, so that no thread of the controller (the control
    loop above all) ever blocks on a slow or unread stderr; returns a bounded flush for the exit."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    q: queue.Queue[logging.LogRecord] = queue.Queue(maxsize=10000)
    front = _DroppingQueueHandler(q)
    front.setFormatter(logging.Formatter("%(message)s"))  # the writer's handler adds time, level and name
    logging.basicConfig(level=level, handlers=[front], force=True)
    listener = logging.handlers.QueueListener(q, handler)
    listener.start()  # a daemon thread: one stuck in write() never keeps the process from exiting

    def flush(deadline_s: float = 2.0) -> None:
        end = time.monotonic() + deadline_s
        while not q.empty() and time.monotonic() < end:
            time.sleep(0.01)
        if front.dropped:
            print(f"wristctl: {front.dropped} log record(s) dropped while stderr was not read", file=sys.stderr)

    return flush


if __name__ == "__main__":
    sys.exit(main())
