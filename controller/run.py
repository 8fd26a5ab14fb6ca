"""`wristctl run`: the controller as a long-running service that stops cleanly on SIGINT and SIGTERM."""

from __future__ import annotations

import argparse
import dataclasses
import gc
import logging
import signal
import threading

from wristctl.config import ConfigError, load_config
from wristctl.controller.service import ControllerService
from wristctl.controller.transport import session_config
from wristctl.hal import create_backend
from wristctl.kinematics import load_model

log = logging.getLogger("wristctl.run")


def build_service(args: argparse.Namespace) -> ControllerService:
    """Configuration, backend, model and zenoh session settings from the command line."""
    cfg = load_config(getattr(args, "config", None))
    if getattr(args, "rate", None) is not None:
        if not 0 < args.rate <= 10000:
            raise ConfigError(f"--rate {args.rate!r}: must be in (0, 10000] Hz")
        c = cfg.controller
        cfg = dataclasses.replace(cfg, controller=dataclasses.replace(
            c, rate_hz=args.rate, feedback_rate_hz=min(c.feedback_rate_hz, args.rate)))
    backend = create_backend(cfg.hal, cfg.wrist.limits, getattr(args, "backend", None))
    model = load_model(cfg.wrist, cfg.controller.model)
    zconf = zenoh_config(args, cfg, "controller")
    tracker = None
    if getattr(args, "plant", "motors") == "twin":
        from wristctl.controller.plant import TwinTracker
        from wristctl.kinematics.twin import Twin

        if not hasattr(backend, "load_positions"):
            raise ConfigError(f"--plant twin needs a simulated backend, not {type(backend).__name__}")
        tracker = TwinTracker(Twin(cfg.wrist), args.tracker_noise_mm, args.tracker_noise_deg)
    return ControllerService(cfg, backend, model, zconf, prefix=getattr(args, "prefix", None),
                             fault_injection=getattr(args, "fault_injection", False), tracker=tracker)


def zenoh_config(args: argparse.Namespace, cfg, principal: str, router: bool = False):
    """The session configuration from the command line: the secured profile (--secure, or a
    --zenoh-config template of it) or the plain one."""
    from wristctl.controller import security

    template = getattr(args, "zenoh_config", None)
    secure = getattr(args, "secure", False) or (template is not None and security.is_template(template))
    listen, connect = getattr(args, "listen", None), getattr(args, "connect", None)
    if secure:
        role = "router" if router else ("client" if connect or getattr(args, "mode", None) == "client" else "listen")
        return security.secure_config(security.secrets_dir(getattr(args, "secrets", None)), principal, role,
                                      listen=listen, connect=connect, template=template if template else None)
    mode = "router" if router else getattr(args, "mode", None)
    return session_config(cfg.controller.zenoh, mode=mode, listen=listen, connect=connect, config_file=template)


def run_service(args: argparse.Namespace) -> int:
    service = build_service(args)
    stop = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        log.info("received %s: stopping", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    # this process is the controller: what exists now (models, config) lives as long as it, so keep it
    # out of every later garbage collection, which then stays short enough not to delay a tick
    gc.collect()
    gc.freeze()
    try:
        service.start()
    except ConnectionError as e:
        log.error("%s", e)
        return 1
    stop.wait()
    service.stop()
    return 0


def run_router(args: argparse.Namespace) -> int:
    """`wristctl router`: a zenoh router (a session in router mode) until SIGINT or SIGTERM."""
    from wristctl.controller import security
    from wristctl.controller.transport import Bus

    cfg = load_config(getattr(args, "config", None))
    template = getattr(args, "zenoh_config", None)
    if getattr(args, "allow_insecure_permissions", False) and (
            getattr(args, "secure", False) or (template is not None and security.is_template(template))):
        # what zenoh_config does for the secured profile, with the refusal of private files that others
        # may read turned into a warning, as asked on the command line
        conf = security.secure_config(security.secrets_dir(getattr(args, "secrets", None)), "router", "router",
                                      listen=getattr(args, "listen", None), template=template,
                                      allow_insecure_permissions=True)
    else:
        conf = zenoh_config(args, cfg, "router", router=True)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        bus = Bus(conf)
    except ConnectionError as e:  # the endpoint is in use, a certificate is refused
        log.error("cannot start the router: %s", e)
        return 1
    log.info("router up, listening on %s", ", ".join(args.listen or ["the configured endpoints"]))
    stop.wait()
    bus.close()
    log.info("router stopped")
    return 0


def run_secure_init(args: argparse.Namespace) -> int:
    from wristctl.controller.security import PRINCIPALS, init_secrets, operator_principal

    wrists = tuple(getattr(args, "operator", None) or ())
    d = init_secrets(args.dir, tuple(args.host or ("localhost", "127.0.0.1")), operators=wrists)
    names = list(dict.fromkeys(wrists))
    bound = [operator_principal(w) for w in names]
    print(f"wrote a development CA, certificates, keys and passwords for {', '.join(PRINCIPALS + tuple(bound))} in {d} "
          "(the folder 0700, keys and passwords 0600)")
    print("keep this folder out of version control; for a real theatre, use certificates from your own CA")
    print("  `operator` commands the default prefix only"
          + "".join(f"; `{b}` commands the prefix {w} only" for b, w in zip(bound, names, strict=True)))
    print(f"  controller: wristctl run --secure --secrets {d} --listen tls/0.0.0.0:7447")
    print(f"  operator:   wristctl scenario run esd-marking --secrets {d} --connect tls/ROBOT_HOST:7447")
    print(f"  router:     wristctl router --secure --secrets {d} --listen tls/0.0.0.0:7447")
    return 0
