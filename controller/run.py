"""`wristctl run`: the controller as a long-running service that stops cleanly on SIGINT and SIGTERM."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import signal
import threading

from config import ConfigError, load_config
from controller.service import ControllerService
from controller.transport import session_config
from hal import create_backend
from kinematics import load_model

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
    zconf = session_config(cfg.controller.zenoh, mode=getattr(args, "mode", None),
                           listen=getattr(args, "listen", None), connect=getattr(args, "connect", None),
                           config_file=getattr(args, "zenoh_config", None))
    return ControllerService(cfg, backend, model, zconf, prefix=getattr(args, "prefix", None),
                             fault_injection=getattr(args, "fault_injection", False))


def run_service(args: argparse.Namespace) -> int:
    service = build_service(args)
    stop = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        log.info("received %s: stopping", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        service.start()
    except ConnectionError as e:
        log.error("%s", e)
        return 1
    stop.wait()
    service.stop()
    return 0
