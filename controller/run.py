"""`wristctl run`: the controller as a long-running service that stops cleanly on SIGINT and SIGTERM."""

from __future__ import annotations

import argparse
import dataclasses
import faulthandler
import gc
import json
import logging
import os
import signal
import threading
from pathlib import Path
from typing import Any

from wristctl.config import Config, ConfigError, HalConfig, load_config
from wristctl.config.controller import check_controller
from wristctl.controller.realtime import RealtimeSettings
from wristctl.controller.service import ControllerService
from wristctl.controller.signals import stop_on_signals
from wristctl.controller.transport import SessionConfig, session_config
from wristctl.hal import create_backend
from wristctl.kinematics import load_model

log = logging.getLogger("wristctl.run")


@dataclasses.dataclass(frozen=True)
class RunOptions:
    """What `wristctl run` (and `wristctl router`) are asked for on the command line, typed.

    Build one directly (tests, embedding) or from parsed arguments with `from_args`; every field
    has the default the command line has.
    """

    config: str | None = None
    backend: str | None = None
    rate: float | None = None
    prefix: str | None = None
    listen: list[str] | None = None
    connect: list[str] | None = None
    mode: str | None = None
    zenoh_config: str | None = None
    secure: bool = False
    secrets: str | None = None
    allow_insecure_permissions: bool = False
    plant: str = "motors"
    tracker_noise_mm: float = 0.0
    tracker_noise_deg: float = 0.0
    fault_injection: bool = False
    realtime: bool | None = None
    rt_priority: int | None = None
    cpus: list[int] | None = None
    emulate_drives: bool = False
    bus_log: str | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> RunOptions:
        """The options of a parsed command line (the fields its parser does not declare keep their defaults)."""
        given = vars(args)
        return cls(**{f.name: given[f.name] for f in dataclasses.fields(cls) if f.name in given})


def configured(opts: RunOptions) -> Config:
    """The configuration with the options that change it (--rate, --prefix, --realtime, --rt-priority,
    --cpus) applied, checked by the rules of controller.toml (`check_controller`) as a --set is:
    ConfigError naming the option, the key and the value."""
    cfg = load_config(opts.config)
    c = cfg.controller
    given = []
    if opts.rate is not None:
        given.append(f"--rate {opts.rate!r}")
        c = dataclasses.replace(c, rate_hz=opts.rate, feedback_rate_hz=min(c.feedback_rate_hz, opts.rate))
    if opts.prefix is not None:
        given.append(f"--prefix {opts.prefix!r}")
        c = dataclasses.replace(c, zenoh=dataclasses.replace(c.zenoh, prefix=opts.prefix))
    rt = c.realtime
    if opts.realtime is not None:
        given.append("--realtime")
        rt = dataclasses.replace(rt, enabled=opts.realtime)
    if opts.rt_priority is not None:
        given.append(f"--rt-priority {opts.rt_priority!r}")
        rt = dataclasses.replace(rt, priority=opts.rt_priority)
    if opts.cpus is not None:
        given.append(f"--cpus {' '.join(map(str, opts.cpus))}")
        rt = dataclasses.replace(rt, cpus=tuple(opts.cpus))
    c = dataclasses.replace(c, realtime=rt)
    for flag, noise, largest in (
        ("--tracker-noise-mm", opts.tracker_noise_mm, 1.0),
        ("--tracker-noise-deg", opts.tracker_noise_deg, 10.0),
    ):  # as scenario run's --set tracker.noise_mm, tracker.noise_deg
        if not 0.0 <= noise <= largest:
            raise ConfigError(f"{flag} {noise!r}: out of range [0, {largest:g}] (a standard deviation)")
    hal = cfg.hal if opts.bus_log is None else _with_bus_log(cfg, opts)
    if given:
        try:
            check_controller(c, source=", ".join(given))
        except ConfigError as e:
            raise ConfigError(
                f"{e} (the other values are controller.toml's: change them in a copy given with --config DIR)"
            ) from None
    return dataclasses.replace(cfg, controller=c, hal=hal)


def _with_bus_log(cfg: Config, opts: RunOptions) -> HalConfig:
    """--bus-log FILE: hal.toml's [canopen] bus_log, for this run (python-can's logger, the suffix its format)."""
    from wristctl.config.hal import LOG_SUFFIXES, with_canopen

    assert opts.bus_log is not None
    backend = opts.backend or cfg.hal.backend
    if backend != "canopen":
        raise ConfigError(
            f"--bus-log {opts.bus_log!r}: records the canopen backend's bus; this run's is {backend!r}: nothing was started"
        )
    path = Path(opts.bus_log)
    if path.suffix.lower() not in LOG_SUFFIXES:
        raise ConfigError(
            f"--bus-log {opts.bus_log!r}: the suffix chooses the format, {path.suffix or 'none'!r} is not one of "
            f"{', '.join(LOG_SUFFIXES)} (.log is candump's); nothing was started"
        )
    return with_canopen(cfg.hal, "--bus-log", bus_log=path)


def build_service(opts: RunOptions, announce: bool = False) -> ControllerService:
    """Configuration, backend, model and zenoh session settings from the options; `announce`: say at once,
    before anything starts, where and how this controller is to run (`wristctl run`'s first line)."""
    cfg = configured(opts)
    zconf = zenoh_config(opts, cfg, "controller")
    prefix = cfg.controller.zenoh.prefix
    if announce:
        _announce(opts, cfg, zconf)
    if opts.rate is not None and (filed := load_config(opts.config).controller.feedback_rate_hz) > opts.rate:
        log.info("--rate %r: feedback_rate_hz lowered from controller.toml's %g Hz to the loop's", opts.rate, filed)
    if opts.secure or (opts.zenoh_config is not None and _is_template(opts.zenoh_config)):
        from wristctl.controller import security

        if not (opts.connect or opts.mode == "client"):
            security.say_commanders(zconf, prefix)
        else:
            log.info(
                "secured profile: this controller connects to a router, whose access control says who may command %r",
                prefix,
            )
    backend = create_backend(cfg.hal, cfg.wrist.limits, opts.backend, emulate_drives=opts.emulate_drives)
    model = load_model(cfg.wrist, cfg.controller.model)
    tracker = None
    if opts.plant == "twin":
        from wristctl.controller.plant import TwinTracker, plant_settings
        from wristctl.kinematics.twin import Twin

        if not hasattr(backend, "load_positions"):
            raise ConfigError(f"--plant twin needs a simulated backend, not {type(backend).__name__}")
        tracker = TwinTracker(
            Twin(cfg.wrist), opts.tracker_noise_mm, opts.tracker_noise_deg, plant=plant_settings(cfg.hal)
        )
    rt = cfg.controller.realtime
    realtime = RealtimeSettings(enabled=rt.enabled, priority=rt.priority, lock_memory=rt.lock_memory, cpus=rt.cpus)
    return ControllerService(
        cfg,
        backend,
        model,
        zconf,
        prefix=prefix,
        fault_injection=opts.fault_injection,
        tracker=tracker,
        realtime=realtime,
        demote_helpers=True,
    )


def _is_template(path: str) -> bool:
    from wristctl.controller import security

    return security.is_template(path)


def _endpoints(conf: SessionConfig, key: str) -> str:
    try:
        value = json.loads(conf.get_json(key))
    except Exception:  # zenoh's error for a key the configuration lacks
        return "none"
    if isinstance(value, list):
        return ", ".join(map(str, value)) or "none"
    return json.dumps(value) if value else "none"  # per mode: {"router": [...], "peer": [...]}


def busy(load: float, cores: int) -> str | None:
    """The warning for the normal mode on a machine already busy (load average at or above its cores), or None."""
    if load < cores:
        return None
    return (
        f"this machine is already busy (load average {load:.2f} over the last minute, {cores} core(s)) and the "
        "loop runs in normal mode: ticks will be late and the watchdogs may trip under a moving wrist; run it "
        "with --realtime (config/wristctl.service grants it) or on a quieter machine"
    )


def _load() -> tuple[float, int]:
    """The 1-minute load average and the cores this process may run on."""
    return os.getloadavg()[0], len(os.sched_getaffinity(0))


def start_line(opts: RunOptions, cfg: Config, conf: SessionConfig) -> str:
    """`wristctl run`'s first log line: endpoints, prefix, mode (and, for the normal mode, why)."""
    c = cfg.controller
    rt = c.realtime
    if rt.enabled:
        mode = (
            f"real-time requested (SCHED_FIFO {rt.priority}, "
            f"{'memory locked' if rt.lock_memory else 'memory not locked'}, "
            f"{'CPUs ' + str(list(rt.cpus)) if rt.cpus else 'any CPU'}): what the system grants is said next"
        )
    else:
        mode = "normal: real-time scheduling not requested (--realtime, or controller.toml [realtime] enabled)"
    secure = opts.secure or (opts.zenoh_config is not None and _is_template(opts.zenoh_config))
    return (
        f"wristctl run: prefix {c.zenoh.prefix!r}, listening on {_endpoints(conf, 'listen/endpoints')}, "
        f"connecting to {_endpoints(conf, 'connect/endpoints')}"
        f"{' (secured profile)' if secure else ''}, backend {opts.backend or cfg.hal.backend}, "
        f"{c.rate_hz:g} Hz; mode {mode}"
    )


def _announce(opts: RunOptions, cfg: Config, conf: SessionConfig) -> None:
    log.info("%s", start_line(opts, cfg, conf))
    if not cfg.controller.realtime.enabled:
        warning = busy(*_load())
        if warning:
            log.warning("%s", warning)


def zenoh_config(opts: RunOptions, cfg: Config, principal: str, router: bool = False) -> SessionConfig:
    """The session configuration of the options: the secured profile (--secure, or a --zenoh-config
    template of it) or the plain one."""
    from wristctl.controller import security

    template = opts.zenoh_config
    secure = opts.secure or (template is not None and security.is_template(template))
    if secure:
        role = "router" if router else ("client" if opts.connect or opts.mode == "client" else "listen")
        return security.secure_config(
            security.secrets_dir(opts.secrets),
            principal,
            role,
            listen=opts.listen,
            connect=opts.connect,
            template=Path(template) if template else None,
            allow_insecure_permissions=opts.allow_insecure_permissions,
        )
    mode = "router" if router else opts.mode
    return session_config(
        cfg.controller.zenoh, mode=mode, listen=opts.listen, connect=opts.connect, config_file=template
    )


def run_service(args: argparse.Namespace) -> int:
    service = build_service(RunOptions.from_args(args), announce=True)
    stop = threading.Event()
    received = stop_on_signals(stop)
    # `kill -USR1 PID` dumps every thread's stack to stderr: what a stalled controller is doing
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    # this process is the controller: what exists now (models, config) lives as long as it, so keep it
    # out of every later garbage collection, which then stays short enough not to delay a tick
    gc.collect()
    gc.freeze()
    try:
        service.start()
    except ConnectionError as e:
        log.error("%s", e)
        return 1
    status = service.realtime_status
    if status.requested and status.mode == "normal":
        warning = busy(*_load())  # refused: the normal mode after all
        if warning:
            log.warning("%s", warning)
    plant_tracker = _plant_tracker(service)
    stop.wait()  # set by the signal watcher (controller.signals)
    log.info("received %s: stopping", signal.Signals(received[0]).name if received else "a stop request")
    if plant_tracker is not None:
        plant_tracker.close()
    service.stop()
    service.backend.close()  # the motors are off: release the drives' bus
    tracker = service.core.feedback.tracker
    close = getattr(tracker, "close", None)
    if close is not None:
        close()
    # let the interpreter free what was frozen, so that native objects are released before it exits
    del service, tracker, close
    gc.unfreeze()
    gc.collect()
    return 0


def _plant_tracker(service: ControllerService) -> Any:
    """With --plant twin: its tracker's samples published on {prefix}/tracker/measured_cp (tip feedback)."""
    from wristctl.controller import protocol as P
    from wristctl.controller.plant import TrackerPublisher, TwinTracker, plant_settings

    tracker = service.core.feedback.tracker
    if not isinstance(tracker, TwinTracker) or service.bus is None:
        return None
    pub = service.bus.publisher(P.key(service.prefix, P.TRACKER_MEASURED_CP), reliable=False)
    return TrackerPublisher(tracker, pub.put, plant_settings(service.cfg.hal)).start()


def run_router(args: argparse.Namespace) -> int:
    """`wristctl router`: a zenoh router (a session in router mode) until SIGINT or SIGTERM."""
    from wristctl.controller.transport import Bus

    opts = RunOptions.from_args(args)
    conf = zenoh_config(opts, load_config(opts.config), "router", router=True)
    stop = threading.Event()
    stop_on_signals(stop)
    try:
        bus = Bus(conf)
    except ConnectionError as e:  # the endpoint is in use, a certificate is refused
        log.error("cannot start the router: %s", e)
        return 1
    log.info("router up, listening on %s", ", ".join(args.listen or ["the configured endpoints"]))
    stop.wait()  # set by the signal watcher (controller.signals)
    bus.close()
    log.info("router stopped")
    return 0


def run_secure_init(args: argparse.Namespace) -> int:
    from wristctl.controller.security import PRINCIPALS, init_secrets, operator_principal

    wrists = tuple(getattr(args, "operator", None) or ())
    d = init_secrets(args.dir, tuple(args.host or ("localhost", "127.0.0.1")), operators=wrists)
    names = list(dict.fromkeys(wrists))
    bound = [operator_principal(w) for w in names]
    print(
        f"wrote a development CA, certificates, keys and passwords for {', '.join(PRINCIPALS + tuple(bound))} in {d} "
        "(the folder 0700, keys and passwords 0600)"
    )
    print("keep this folder out of version control; for a real theatre, use certificates from your own CA")
    print(
        "  `operator` commands the default prefix only"
        + "".join(f"; `{b}` commands the prefix {w} only" for b, w in zip(bound, names, strict=True))
    )
    print(f"  controller: wristctl run --secure --secrets {d} --listen tls/0.0.0.0:7447")
    print(f"  operator:   wristctl scenario run esd-marking --secrets {d} --connect tls/ROBOT_HOST:7447")
    print(f"  router:     wristctl router --secure --secrets {d} --listen tls/0.0.0.0:7447")
    return 0
