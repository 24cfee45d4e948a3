"""The in-process bus: python-can's API, selected by name through the plug-in entry point, frames shared read-only."""

from __future__ import annotations

import copy
import threading
import time
from collections.abc import Iterator

import can
import pytest

from robot_hil.in_process import private_channel
from robot_hil.inprocess_bus import FrozenMessage, InProcessBus


@pytest.fixture
def buses() -> Iterator[tuple[can.BusABC, can.BusABC, can.BusABC]]:
    channel = private_channel("test")
    trio = tuple(can.Bus(interface="inprocess", channel=channel) for _ in range(3))
    yield trio  # type: ignore[misc]
    for bus in trio:
        bus.shutdown()


def frame(data: bytes = b"\x01\x02\x03", arbitration_id: int = 0x101) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)


def test_can_bus_selects_it_by_name(buses) -> None:
    assert all(isinstance(b, InProcessBus) for b in buses)


def test_every_other_bus_of_the_channel_gets_the_frame(buses) -> None:
    a, b, c = buses
    a.send(frame())
    got_b, got_c = b.recv(0.0), c.recv(0.0)
    assert a.recv(0.0) is None  # not its own, by default
    assert got_b is got_c  # one frozen copy, shared
    assert bytes(got_b.data) == b"\x01\x02\x03" and got_b.arbitration_id == 0x101 and got_b.is_rx
    assert got_b.timestamp > 0 and b.recv(0.0) is None


def test_a_received_frame_is_read_only_and_the_sender_keeps_its_own(buses) -> None:
    a, b, _ = buses
    msg = frame()
    a.send(msg)
    msg.data[0] = 0xFF  # the sender reuses its message
    msg.timestamp = 123.0
    got = b.recv(0.0)
    assert isinstance(got, FrozenMessage) and bytes(got.data) == b"\x01\x02\x03" and got.timestamp != 123.0
    with pytest.raises(AttributeError, match="read-only"):
        got.data = bytearray(b"x")
    with pytest.raises(TypeError):
        got.data[0] = 0  # type: ignore[index]
    mine = copy.copy(got)
    mine.data[0] = 7  # a copy is an ordinary, writable can.Message
    assert type(mine) is can.Message and bytes(got.data) == b"\x01\x02\x03"


def test_receive_own_messages_and_filters() -> None:
    channel = private_channel("test")
    a = can.Bus(interface="inprocess", channel=channel, receive_own_messages=True)
    b = can.Bus(interface="inprocess", channel=channel, can_filters=[{"can_id": 0x200, "can_mask": 0x7FF}])
    try:
        a.send(frame(arbitration_id=0x101))
        a.send(frame(arbitration_id=0x200))
        own = a.recv(0.0)
        assert own is not None and not own.is_rx
        got = b.recv(0.0)
        assert got is not None and got.arbitration_id == 0x200 and b.recv(0.0) is None
    finally:
        a.shutdown()
        b.shutdown()


def test_a_blocking_receive_wakes_on_a_send_from_another_thread(buses) -> None:
    a, b, _ = buses
    sender = threading.Timer(0.05, lambda: a.send(frame()))
    sender.start()
    got = b.recv(5.0)
    sender.join()
    assert got is not None
    t0 = time.monotonic()
    assert b.recv(0.05) is None and time.monotonic() - t0 >= 0.04


def test_a_closed_bus_leaves_the_channel_and_refuses_to_send(buses) -> None:
    a, b, c = buses
    c.shutdown()
    a.send(frame())
    assert b.recv(0.0) is not None
    with pytest.raises(can.CanOperationError):
        c.send(frame())
