"""What both ends of the CANopen bus share: the bus itself, its log, and the NMT states.

The master (`wristctl.hal.canopen.master`) and the emulated drives (`wristctl.hal.canopen.emulator`)
each import this module and never each other, as canopen's own ``node/{base,local,remote}.py`` share
a base; `wristctl.hal.canopen.emulated` joins the two. The CiA 402 objects, the PDO layout and the
object dictionaries are `wristctl.hal.cia402`'s.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import can
from can.interfaces import virtual

from wristctl.config.hal import LOG_SUFFIXES, CanOpenConfig

NMT_OPERATIONAL, NMT_PRE_OPERATIONAL = 5, 127
NMT_NAMES = {0: "boot-up", 4: "STOPPED", 5: "OPERATIONAL", 127: "PRE-OPERATIONAL"}


def open_bus(cfg: CanOpenConfig) -> can.BusABC:
    """The python-can bus of [canopen], with its bus_options. ``udp_multicast`` (a bus between processes,
    for an emulator in its own) is kept on this host unless bus_options say otherwise: its datagrams
    go out with a time to live of 0."""
    extra: dict[str, Any] = {"hop_limit": 0} if cfg.interface == "udp_multicast" else {}
    extra.update(cfg.bus_options)
    return can.Bus(interface=cfg.interface, channel=cfg.channel, bitrate=cfg.bitrate, **extra)


def open_logger(path: Path, where: str) -> Any:
    """python-can's logger for `path`, its format by the suffix (.asc, .blf, .log candump, .csv, .trc).

    ValueError naming `where` (the option or key it comes from), the file and the suffixes, when the
    suffix is none of them (python-can would otherwise write a .txt printout without saying so) or
    the file cannot be written; nothing is then recorded."""
    if path.suffix.lower() not in LOG_SUFFIXES:
        raise ValueError(
            f"{where} {str(path)!r}: the suffix chooses the format; {path.suffix or 'none'!r} is not one of "
            f"{', '.join(LOG_SUFFIXES)} (.log is candump's): nothing recorded"
        )
    try:
        return can.Logger(str(path))
    except (OSError, ValueError) as e:
        raise ValueError(f"{where} {str(path)!r}: cannot write it ({e}): nothing recorded") from e


class LoggedBus:
    """A bus whose every frame, sent or received, also goes to a python-can logger (``--bus-log``)."""

    def __init__(self, bus: can.BusABC, logger: Any) -> None:
        self.bus, self.logger = bus, logger

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.bus.send(msg, timeout)
        msg.timestamp = msg.timestamp or time.time()
        msg.is_rx = False
        self.logger.on_message_received(msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        msg = self.bus.recv(timeout)
        if msg is not None:
            self.logger.on_message_received(msg)
        return msg

    def shutdown(self) -> None:
        try:
            self.logger.stop()
        finally:
            self.bus.shutdown()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.bus, name)


class LightVirtualBus(virtual.VirtualBus):
    """python-can's virtual bus, each receiver sent a fresh Message rather than a deep copy of the one sent
    (a third of a tick's time went to those copies): the same frames, delivered the same way."""

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._check_if_open()
        stamp = time.time()
        data = bytes(msg.data)
        for q in self.channel:
            if q is not self.queue or self.receive_own_messages:
                q.put(
                    can.Message(
                        timestamp=stamp,
                        arbitration_id=msg.arbitration_id,
                        data=data,
                        is_extended_id=msg.is_extended_id,
                        is_remote_frame=msg.is_remote_frame,
                        is_error_frame=msg.is_error_frame,
                        dlc=msg.dlc,
                        is_rx=q is not self.queue,
                        channel=self.channel_id,
                    ),
                    block=True,
                    timeout=timeout,
                )
