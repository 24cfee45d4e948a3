"""Fixtures for the service tests: a fake monotonic clock and a private virtual bus pair."""

from __future__ import annotations

import uuid
from collections.abc import Iterator

import can
import pytest


class FakeClock:
    """A monotonic clock the test advances by hand."""

    def __init__(self, t_s: float = 1000.0) -> None:
        self.t_s = t_s

    def __call__(self) -> float:
        return self.t_s

    def advance(self, dt_s: float) -> None:
        self.t_s += dt_s


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def buses() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    """(controller side, drive side) on a virtual channel no other test uses; unbounded queues."""
    channel = f"svc-{uuid.uuid4().hex}"
    ctl = can.Bus(interface="virtual", channel=channel)
    drv = can.Bus(interface="virtual", channel=channel)
    yield ctl, drv
    ctl.shutdown()
    drv.shutdown()
