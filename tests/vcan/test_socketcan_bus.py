"""What the product relies on from python-can's `socketcan` interface, established on a real vcan bus.

Every fact here is also written down in docs/vcan.md (for the controller service and the HIL rig).
"""

from __future__ import annotations

import errno
import socket
import time
from collections.abc import Callable

import can
import pytest

BusFactory = Callable[..., can.BusABC]  # the `open_bus` fixture
NetAdmin = Callable[..., None]  # the `net_admin` fixture

RECV_TIMEOUT_S = 5.0  # generous: the guest runs under software emulation

# Linux include/uapi/linux/can/error.h
CAN_ERR_CRTL = 0x004
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_BUSOFF = 0x040


def _std(arbitration_id: int, data: bytes = b"") -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)


def _ext(arbitration_id: int, data: bytes = b"") -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=True)


def _recv(bus: can.BusABC) -> can.Message:
    """The next frame on ``bus``; fails the test when none arrives within RECV_TIMEOUT_S."""
    msg = bus.recv(RECV_TIMEOUT_S)
    assert msg is not None, f"no frame on {bus.channel_info} within {RECV_TIMEOUT_S} s"
    return msg


def _drain(bus: can.BusABC) -> list[can.Message]:
    """Every frame already queued on ``bus``."""
    frames = []
    while (msg := bus.recv(0)) is not None:
        frames.append(msg)
    return frames


def _key(msg: can.Message) -> tuple[int, bool, bool, int, bytes]:
    return msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, msg.dlc, bytes(msg.data)


@pytest.mark.parametrize(
    "frame",
    [
        pytest.param(_std(0x000), id="std-0x000-dlc0"),
        pytest.param(_std(0x7FF, bytes(range(8))), id="std-0x7ff-dlc8"),
        pytest.param(_std(0x123, b"\xa5"), id="std-0x123-dlc1"),
        pytest.param(_ext(0x123, b"\x01\x02\x03"), id="ext-0x123-dlc3"),
        pytest.param(_ext(0x1FFFFFFF, b"\xff" * 8), id="ext-0x1fffffff-dlc8"),
        pytest.param(can.Message(arbitration_id=0x321, is_extended_id=False, is_remote_frame=True, dlc=4), id="rtr-dlc4"),
    ],
)
def test_frames_cross_in_both_directions_unchanged(frame: can.Message, vcan_channel: str, open_bus: BusFactory) -> None:
    """ID, ID format, RTR, DLC and data arrive as sent, each way; the kernel's receive timestamp is on the
    wall clock (time.time(), CLOCK_REALTIME), not on time.monotonic()."""
    a, b = open_bus(vcan_channel), open_bus(vcan_channel)
    for sender, receiver in ((a, b), (b, a)):
        before_s = time.time()
        sender.send(frame)
        got = _recv(receiver)
        after_s = time.time()
        assert _key(got) == _key(frame)
        assert not got.is_error_frame
        assert got.channel == vcan_channel
        assert before_s - 1e-3 <= got.timestamp <= after_s + 1e-3


def test_bursts_keep_order_and_timestamps_never_decrease(vcan_channel: str, open_bus: BusFactory) -> None:
    """Interleaved traffic both ways keeps each sender's order, and receive timestamps never go backwards."""
    a, b = open_bus(vcan_channel), open_bus(vcan_channel)
    n = 100
    for i in range(n):
        a.send(_std(0x100, i.to_bytes(2, "little")))
        b.send(_std(0x200, i.to_bytes(2, "little")))
    for receiver, arbitration_id in ((b, 0x100), (a, 0x200)):
        frames = [_recv(receiver) for _ in range(n)]
        assert [(m.arbitration_id, int.from_bytes(m.data, "little")) for m in frames] == [(arbitration_id, i) for i in range(n)]
        stamps = [m.timestamp for m in frames]
        assert stamps == sorted(stamps)
        assert _drain(receiver) == []


@pytest.mark.parametrize("receive_own_messages", [False, True])
def test_own_frames_come_back_only_when_asked_and_is_rx_is_always_false(
    receive_own_messages: bool, vcan_channel: str, open_bus: BusFactory
) -> None:
    """A bus sees its own frames only with receive_own_messages=True. On vcan every frame is created on the
    local host, so python-can's ``is_rx`` is False for every received frame, also those of other sockets:
    ``is_rx`` cannot tell our own echoes from other nodes' frames here."""
    sender, other = open_bus(vcan_channel, receive_own_messages=receive_own_messages), open_bus(vcan_channel)
    sender.send(_std(0x0AA, b"\x01"))
    sender.send(_std(0x0BB, b"\x02"))
    assert [(m.arbitration_id, m.is_rx) for m in (_recv(other), _recv(other))] == [(0x0AA, False), (0x0BB, False)]
    # `other` has both frames, so the kernel is done delivering them to `sender` as well
    assert [(m.arbitration_id, m.is_rx) for m in _drain(sender)] == (
        [(0x0AA, False), (0x0BB, False)] if receive_own_messages else []
    )


FILTER_PROBES = [_std(0x123), _std(0x124), _std(0x223), _ext(0x123), _ext(0x10000123)]


@pytest.mark.parametrize(
    ("can_filters", "expected"),
    [
        pytest.param([{"can_id": 0x123, "can_mask": 0x7FF, "extended": False}], [_std(0x123)], id="exact-std"),
        pytest.param([{"can_id": 0x123, "can_mask": 0x1FFFFFFF, "extended": True}], [_ext(0x123)], id="exact-ext"),
        pytest.param(
            [{"can_id": 0x123, "can_mask": 0x7FF}],
            [_std(0x123), _ext(0x123), _ext(0x10000123)],
            id="without-extended-key-also-passes-29-bit-ids",
        ),
        pytest.param([{"can_id": 0x120, "can_mask": 0x7F0, "extended": False}], [_std(0x123), _std(0x124)], id="mask-range"),
        pytest.param(
            [{"can_id": 0x124, "can_mask": 0x7FF, "extended": False}, {"can_id": 0x223, "can_mask": 0x7FF, "extended": False}],
            [_std(0x124), _std(0x223)],
            id="union-of-two",
        ),
    ],
)
def test_receive_filters_deliver_only_the_configured_ids(
    can_filters: list[dict[str, int | bool]], expected: list[can.Message], vcan_channel: str, open_bus: BusFactory
) -> None:
    """can_filters are applied in the kernel (CAN_RAW_FILTER). A filter without ``"extended"`` ignores the ID
    format, so an 11-bit filter also passes every 29-bit ID whose low 11 bits match."""
    sender, witness = open_bus(vcan_channel), open_bus(vcan_channel)
    filtered = open_bus(vcan_channel, can_filters=can_filters)
    for probe in FILTER_PROBES:
        sender.send(probe)
    assert [_key(_recv(witness)) for _ in FILTER_PROBES] == [_key(p) for p in FILTER_PROBES]
    assert [_key(m) for m in _drain(filtered)] == [_key(e) for e in expected]


ERROR_FRAMES = [
    can.Message(
        arbitration_id=CAN_ERR_CRTL,
        is_error_frame=True,
        is_extended_id=False,
        data=bytes([0, CAN_ERR_CRTL_TX_PASSIVE, 0, 0, 0, 0, 0, 0]),
    ),
    can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True, is_extended_id=False, data=bytes(8)),
]


@pytest.mark.parametrize(
    ("receiver_kwargs", "sees_error_frames"),
    [
        pytest.param({}, True, id="default"),
        pytest.param({"ignore_rx_error_frames": True}, False, id="ignore_rx_error_frames"),
        pytest.param(
            {"can_filters": [{"can_id": 0x7FF, "can_mask": 0x7FF, "extended": False}]}, True, id="can_filters-do-not-stop-them"
        ),
    ],
)
def test_error_frames_reach_receivers_unless_ignored(
    receiver_kwargs: dict[str, object], sees_error_frames: bool, vcan_channel: str, open_bus: BusFactory
) -> None:
    """vcan has no controller and never raises error frames itself, but an error frame sent on it (CAN_ERR_FLAG
    in the ID, here through python-can's ``is_error_frame``) is delivered through the kernel's error-frame path
    as a real driver's are: python-can subscribes to all error classes by default, ``ignore_rx_error_frames``
    drops them, and ``can_filters`` do NOT stop them. The error class arrives in ``arbitration_id``, details
    in ``data``."""
    sender, receiver = open_bus(vcan_channel), open_bus(vcan_channel, **receiver_kwargs)
    trailer = _std(0x7FF, b"\x55")
    for frame in (*ERROR_FRAMES, trailer):
        sender.send(frame)
    expected = [*ERROR_FRAMES, trailer] if sees_error_frames else [trailer]
    got = [_recv(receiver) for _ in expected]
    assert [(*_key(m), m.is_error_frame) for m in got] == [(*_key(e), e.is_error_frame) for e in expected]
    assert _drain(receiver) == []


def test_a_reader_that_falls_behind_keeps_the_oldest_frames_and_silently_loses_the_newest(
    vcan_channel: str, open_bus: BusFactory
) -> None:
    """When a socket's receive buffer (SO_RCVBUF, 212992 bytes by default: about 280 classical frames) is full,
    the kernel drops further frames for that socket without any error to the sender or the reader."""
    sender = open_bus(vcan_channel)
    witness = open_bus(vcan_channel, can_filters=[{"can_id": 0x101, "can_mask": 0x7FF, "extended": False}])
    slow = open_bus(vcan_channel, can_filters=[{"can_id": 0x100, "can_mask": 0x7FF, "extended": False}])
    slow.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 16384)  # the kernel doubles it; small on any host
    n = 1000
    for i in range(n):
        sender.send(_std(0x100, i.to_bytes(2, "little")))
    sender.send(_std(0x101))
    _recv(witness)  # delivered after all 0x100 frames, so `slow` has had each of them offered
    kept = [int.from_bytes(m.data, "little") for m in _drain(slow)]
    assert 0 < len(kept) < n
    assert kept == list(range(len(kept)))


def test_without_a_queueing_discipline_vcan_never_reports_a_full_transmit_queue(
    private_vcan: str, open_bus: BusFactory, net_admin: NetAdmin
) -> None:
    """vcan's default qdisc is `noqueue` and its transmit is synchronous, so even with txqueuelen 1 a burst of
    sends never fails: on vcan, ENOBUFS cannot be provoked through txqueuelen."""
    net_admin("ip", "link", "set", private_vcan, "txqueuelen", "1")
    bus = open_bus(private_vcan)
    for i in range(2000):
        bus.send(_std(0x100, i.to_bytes(2, "little")))


def test_a_full_transmit_queue_raises_can_operation_error_with_enobufs_at_once(
    private_vcan: str, open_bus: BusFactory, net_admin: NetAdmin
) -> None:
    """A slow token-bucket qdisc makes the transmit queue fill as on a real, busy bus. Then python-can's
    socketcan ``send`` raises ``can.CanOperationError`` with ``error_code == errno.ENOBUFS`` ("No buffer space
    available"), and raises at once even with a timeout: the timeout only waits for socket writability, which
    a full qdisc does not affect. Callers must count/drop or retry themselves."""
    net_admin("tc", "qdisc", "add", "dev", private_vcan, "root", "tbf", "rate", "10kbit", "burst", "1600", "limit", "200")
    bus = open_bus(private_vcan)
    frame = _std(0x100, b"\x00" * 8)
    with pytest.raises(can.CanOperationError) as first:
        for _ in range(1000):
            bus.send(frame)
    assert first.value.error_code == errno.ENOBUFS
    # The qdisc drains a frame every ~14 ms, and the emulated guest may be slower than that between
    # two sends: keep sending with a timeout until one is refused, and time that refused call.
    timeout_s = 5.0
    with pytest.raises(can.CanOperationError) as with_timeout:
        for _ in range(1000):
            started_s = time.monotonic()
            bus.send(frame, timeout=timeout_s)
    assert with_timeout.value.error_code == errno.ENOBUFS
    assert time.monotonic() - started_s < timeout_s


def test_a_link_going_down_raises_on_send_and_once_on_receive_and_bus_state_does_not_tell(
    private_vcan: str, open_bus: BusFactory, net_admin: NetAdmin
) -> None:
    """Link down: ``send`` raises CanOperationError ENETDOWN; a waiting ``recv`` raises CanOperationError
    ENETDOWN once, then simply times out. ``bus.state`` stays ACTIVE throughout (python-can's socketcan does
    not report link or controller state). After the link comes back up the same bus objects work again."""
    a, b = open_bus(private_vcan), open_bus(private_vcan)
    net_admin("ip", "link", "set", "down", private_vcan)
    with pytest.raises(can.CanOperationError) as on_send:
        a.send(_std(0x001))
    assert on_send.value.error_code == errno.ENETDOWN
    with pytest.raises(can.CanOperationError) as on_recv:
        b.recv(RECV_TIMEOUT_S)
    assert on_recv.value.error_code == errno.ENETDOWN
    assert b.recv(0.1) is None
    assert (a.state, b.state) == (can.BusState.ACTIVE, can.BusState.ACTIVE)
    net_admin("ip", "link", "set", "up", private_vcan)
    a.send(_std(0x002, b"\x02"))
    assert _key(_recv(b)) == _key(_std(0x002, b"\x02"))


def test_a_deleted_interface_raises_enodev_on_receive_enxio_on_send_and_oserror_on_open(
    private_vcan: str, open_bus: BusFactory, net_admin: NetAdmin
) -> None:
    """The interface vanishes: ``recv`` raises CanOperationError ENODEV, ``send`` CanOperationError ENXIO, and
    opening a bus on a missing channel raises a plain ``OSError`` ENODEV (not a ``can.CanError``)."""
    a, b = open_bus(private_vcan), open_bus(private_vcan)
    net_admin("ip", "link", "del", private_vcan)
    with pytest.raises(can.CanOperationError) as on_recv:
        b.recv(RECV_TIMEOUT_S)
    assert on_recv.value.error_code == errno.ENODEV
    with pytest.raises(can.CanOperationError) as on_send:
        a.send(_std(0x001))
    assert on_send.value.error_code == errno.ENXIO
    with pytest.raises(OSError) as on_open:
        open_bus(private_vcan)
    assert on_open.value.errno == errno.ENODEV
    assert not isinstance(on_open.value, can.CanError)
