"""The drives in a process of their own: the bus configuration that crosses processes, and what is refused."""

from __future__ import annotations

import threading

import pytest

from wristctl.config import DEFAULT_DIR, ConfigError, load_config
from wristctl.controller.launcher import config_on_host_bus
from wristctl.hal.canopen import open_bus, serve
from wristctl.hal.interface import HalError


def test_the_host_bus_configuration_is_udp_multicast_kept_on_this_host(tmp_path):
    cfg = load_config(config_on_host_bus(DEFAULT_DIR, tmp_path)).hal.canopen
    assert cfg is not None and cfg.interface == "udp_multicast" and cfg.channel.startswith("239.74.")
    assert isinstance(cfg.bus_options["port"], int)
    bus = open_bus(cfg)
    try:
        assert bus._multicast.hop_limit == 0  # time to live 0: no datagram leaves the machine
        assert bus._multicast.port == cfg.bus_options["port"]
    finally:
        bus.shutdown()


def test_bus_options_must_be_a_table(tmp_path):
    folder = config_on_host_bus(DEFAULT_DIR, tmp_path)
    hal = folder / "hal.toml"
    hal.write_text(hal.read_text().replace("[canopen.bus_options]\nport =", "[canopen.x]\nport ="))
    with pytest.raises(ConfigError, match="canopen.x"):  # an unknown key of [canopen], named
        load_config(folder)


def test_a_virtual_bus_cannot_be_served_to_another_process():
    cfg = load_config()
    with pytest.raises(HalError, match="lives inside one process.*--emulate-drives"):
        serve(cfg.hal, cfg.wrist.limits, threading.Event())
