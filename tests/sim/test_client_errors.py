"""A long-running client keeps the newest errors, bounded; by default it keeps every one, in order."""

from __future__ import annotations

import pytest

from wristctl.controller import protocol as P
from wristctl.controller.client import ClientError, WristClient
from wristctl.controller.launcher import free_port


def _errors(client: WristClient, n: int) -> None:
    for k in range(n):  # as the zenoh thread delivers them
        client._receive(P.ERROR, P.encode({"stamp": float(k), "key": "wrist/servo_cp", "message": f"error {k}"}))


def test_keep_errors_bounds_them_to_the_newest():
    with WristClient(connect=[f"tcp/127.0.0.1:{free_port()}"], keep_errors=10) as c:
        _errors(c, 1000)
        kept = [e["message"] for e in c.errors]
        assert 10 <= len(kept) < 20
        assert kept == [f"error {k}" for k in range(1000 - len(kept), 1000)]  # the newest, in order


def test_by_default_every_error_is_kept_in_order():
    with WristClient(connect=[f"tcp/127.0.0.1:{free_port()}"]) as c:
        _errors(c, 1000)
        assert [e["message"] for e in c.errors] == [f"error {k}" for k in range(1000)]


def test_keep_errors_below_one_is_refused_naming_the_value():
    with pytest.raises(ClientError, match="keep_errors must be at least 1.*got 0"):
        WristClient(connect=[f"tcp/127.0.0.1:{free_port()}"], keep_errors=0)
