"""The device registry and protocol: names held once, a class that lacks the contract refused, and the rate
reader driving any decoder that offers RateDecoder (not only the built-in ones)."""

from __future__ import annotations

import argparse
import threading

import pytest

from wristctl.teleop import device_class, device_names, register_device
from wristctl.teleop.device import MasterDevice
from wristctl.teleop.rate import DeviceState, feed_device


def test_the_built_in_devices_are_registered_and_offer_the_contract():
    assert {"keyboard", "master", "spacemouse", "gamepad", "simulate-master"} <= set(device_names())
    for name in device_names():
        device = device_class(name)()
        assert isinstance(device, MasterDevice), name
        parser = argparse.ArgumentParser()
        device.add_arguments(parser)  # each builds its options without a clash


def test_an_unknown_device_names_itself_and_the_choices():
    with pytest.raises(ValueError, match=r"'haptic' is not a registered master device \(.*keyboard.*\)"):
        device_class("haptic")


def test_a_class_without_a_summary_or_a_run_is_refused_with_what_it_lacks():
    class NoRun:
        summary = "a device that cannot run"

        def add_arguments(self, parser):
            pass

    with pytest.raises(ValueError, match=r"device 'no-run': .*NoRun lacks run"):
        register_device("no-run")(NoRun)

    class NoSummary(NoRun):
        summary = ""

        def run(self, args):
            return 0

    with pytest.raises(ValueError, match=r"NoSummary lacks a summary"):
        register_device("no-summary")(NoSummary)
    assert "no-run" not in device_names() and "no-summary" not in device_names()


def test_a_name_held_by_another_class_is_refused():
    class Other:
        summary = "another keyboard"

        def add_arguments(self, parser):
            pass

        def run(self, args):
            return 0

    with pytest.raises(ValueError, match=r"'keyboard' is already registered by wristctl\.teleop\.keyboard\.Keyboard"):
        register_device("keyboard")(Other)


class _Pushes:
    def __init__(self) -> None:
        self.got: list[tuple[str, object]] = []

    def push(self, kind, value, wall=None):
        self.got.append((kind, value))


class _Foot:
    """A decoder from outside: a foot pedal whose inputs are (pressed, tilt); every input carries the rate."""

    def __init__(self) -> None:
        self.pressed = False
        self.tilt = 0.0
        self.samples = 0

    def feed_input(self, item):
        if item is None:
            return False  # a read timeout
        self.pressed, self.tilt = item
        self.samples += 1
        return True

    def state(self):
        return DeviceState((0.0, self.tilt, 0.0), self.pressed, True)

    @property
    def rate_samples(self):
        return self.samples


def test_the_rate_reader_drives_any_decoder_that_offers_the_protocol():
    pushes = _Pushes()
    feed_device(pushes, _Foot(), [None, (False, 0.0), (True, 0.1), (True, 0.1), None], threading.Event())
    assert pushes.got[:3] == [("present", True), ("clutch", False), ("rate", (0.0, 0.0, 0.0))]
    assert ("clutch", True) in pushes.got
    # the same rate twice is handed on twice: it reports all the while (its rate_samples grew)
    assert pushes.got.count(("rate", (0.0, 0.1, 0.0))) == 2
    assert pushes.got[-2:] == [("present", False), ("rate", (0.0, 0.0, 0.0))]
