"""`wristctl run`: the controller as a long-running service that stops cleanly on SIGINT and SIGTERM."""

from __future__ import annotations

import argparse
import dataclasses
import faulthandler
import gc
import logging
import signal
import threading
from pathlib import Path
from typing import Any

from wristctl.config import Config, ConfigError, load_config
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

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> RunOptions:
        """The options of a parsed command line (the fields its parser does not declare keep their defaults)."""
        given = vars(args)
        return cls(**{f.name: given[f.name] for f in dataclasses.fields(cls) if f.name in given})


def build_service(opts: RunOptions) -> ControllerService:
    """Configuration, backend, model and zenoh session settings from the options."""
    cfg = load_config(opts.config)
    if opts.rate is not None:
        if not 0 < opts.rate <= 10000:
            raise ConfigError(f"--rate {opts.rate!r}: must be in (0, 10000] Hz")
        c = cfg.controller
        cfg = dataclasses.replace(
            cfg,
            controller=dataclasses.replace(c, rate_hz=opts.rate, feedback_rate_hz=min(c.feedback_rate_hz, opts.rate)),
        )
    backend = create_backend(cfg.hal, cfg.wrist.limits, opts.backend, emulate_drives=opts.emulate_drives)
    model = load_model(cfg.wrist, cfg.controller.model)
    zconf = zenoh_config(opts, cfg, "controller")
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
    realtime = RealtimeSettings(
        enabled=rt.enabled if opts.realtime is None else opts.realtime,
        priority=rt.priority if opts.rt_priority is None else opts.rt_priority,
        lock_memory=rt.lock_memory,
        cpus=rt.cpus if opts.cpus is None else tuple(opts.cpus),
    )
    return ControllerService(
        cfg,
        backend,
        model,
        zconf,
        prefix=opts.prefix,
        fault_injection=opts.fault_injection,
        tracker=tracker,
        realtime=realtime,
        demote_helpers=True,
    )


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
    service = build_service(RunOptions.from_args(args))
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
