"""Error frames (linux/can/error.h) and failed sends -> bus condition and BUS_ERROR details."""

from __future__ import annotations

import errno
import struct

import can
import pytest

from controller_service.service.bus_faults import BusCondition, BusHealth, ControllerProblem, ErrorClass, ErrorFrame, is_enobufs
from controller_service.service.netlink import (
    IFLA_CAN_STATE,
    IFLA_IFNAME,
    IFLA_INFO_DATA,
    IFLA_INFO_KIND,
    IFLA_LINKINFO,
    CanState,
    LinkState,
    parse_link,
)


def error_frame(classes: int, data1: int = 0, counters: tuple[int, int] | None = None) -> can.Message:
    """An error frame as python-can's socketcan bus delivers it (CAN_ERR_FLAG stripped, 8 bytes)."""
    data = bytearray(8)
    data[1] = data1
    if counters is not None:
        classes |= ErrorClass.CNT
        data[6], data[7] = counters
    return can.Message(arbitration_id=classes, is_extended_id=False, is_error_frame=True, dlc=8, data=data)


def test_decode_classes_controller_bits_and_counters() -> None:
    frame = ErrorFrame.from_message(error_frame(ErrorClass.CRTL | ErrorClass.PROT, 0x30, counters=(130, 7)))
    assert frame.classes == ErrorClass.CRTL | ErrorClass.PROT | ErrorClass.CNT
    assert frame.controller == ControllerProblem.RX_PASSIVE | ControllerProblem.TX_PASSIVE
    assert (frame.tx_error_count, frame.rx_error_count) == (130, 7)
    assert frame.label == "CRTL|PROT|CNT:RX_PASSIVE|TX_PASSIVE"


def test_controller_byte_ignored_without_crtl_class() -> None:
    assert ErrorFrame.from_message(error_frame(ErrorClass.BUSOFF, 0x30)).controller == ControllerProblem(0)


@pytest.mark.parametrize(
    ("frames", "condition", "detail"),
    [
        ([(ErrorClass.BUSOFF, 0)], BusCondition.BUS_OFF, "bus-off"),
        ([(ErrorClass.BUSOFF, 0), (ErrorClass.RESTARTED, 0)], BusCondition.ERROR_ACTIVE, None),
        ([(ErrorClass.CRTL, ControllerProblem.TX_PASSIVE)], BusCondition.ERROR_PASSIVE, "error-passive"),
        (
            [(ErrorClass.CRTL, ControllerProblem.RX_PASSIVE), (ErrorClass.CRTL, ControllerProblem.RX_WARNING)],
            BusCondition.ERROR_ACTIVE,
            None,
        ),
        (
            [(ErrorClass.CRTL, ControllerProblem.TX_PASSIVE), (ErrorClass.CRTL, ControllerProblem.ACTIVE)],
            BusCondition.ERROR_ACTIVE,
            None,
        ),
        ([(ErrorClass.CRTL, ControllerProblem.TX_WARNING)], BusCondition.ERROR_ACTIVE, None),
        ([(ErrorClass.LOSTARB, 0)] * 50, BusCondition.ERROR_ACTIVE, None),
        ([(ErrorClass.PROT, 0)] * 3, BusCondition.ERROR_ACTIVE, "3 bus errors in 1.0 s"),
        ([(ErrorClass.CRTL, ControllerProblem.RX_OVERFLOW)] * 3, BusCondition.ERROR_ACTIVE, "3 bus errors in 1.0 s"),
    ],
)
def test_condition_and_fault(frames: list[tuple[int, int]], condition: BusCondition, detail: str | None) -> None:
    health = BusHealth(window_s=1.0, max_errors_in_window=2, stop_on_error_passive=True)
    for i, (classes, data1) in enumerate(frames):
        health.on_error_frame(ErrorFrame.from_message(error_frame(classes, data1)), 0.01 * i)
    assert health.condition is condition
    assert health.fault(0.5) == detail


def test_error_passive_can_be_tolerated() -> None:
    health = BusHealth(1.0, 10, stop_on_error_passive=False)
    health.on_error_frame(ErrorFrame.from_message(error_frame(ErrorClass.CRTL, ControllerProblem.TX_PASSIVE)), 0.0)
    assert health.condition is BusCondition.ERROR_PASSIVE
    assert health.fault(0.0) is None


def test_bus_errors_leave_the_window() -> None:
    health = BusHealth(window_s=1.0, max_errors_in_window=1, stop_on_error_passive=True)
    for t in (0.0, 0.1):
        health.on_error_frame(ErrorFrame.from_message(error_frame(ErrorClass.ACK)), t)
    assert health.fault(0.2) is not None
    assert health.fault(1.05) is None


def test_enobufs_and_other_send_failures_are_counted() -> None:
    health = BusHealth(window_s=1.0, max_errors_in_window=1, stop_on_error_passive=True)
    enobufs = can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS)
    assert is_enobufs(enobufs) and not is_enobufs(can.CanOperationError("Transmit buffer full"))
    health.on_tx_failure(enobufs, 0.0)
    health.on_tx_failure(can.CanOperationError("Transmit buffer full"), 0.0)
    assert dict(health.tx_failures) == {"ENOBUFS": 1, "CanOperationError": 1}
    assert health.fault(0.0) == "2 bus errors in 1.0 s"


# Forged error frames (issue 10, item 9): a recovery is confirmed from the interface's own state.


def rtattr(kind: int, payload: bytes) -> bytes:
    length = 4 + len(payload)
    return struct.pack("=HH", length, kind) + payload + b"\0" * (-length % 4)


def newlink_payload(kind: str, state: CanState | None) -> bytes:
    """An RTM_NEWLINK payload as the kernel sends it for a CAN interface (ifinfomsg + rtattrs)."""
    data = b"" if state is None else rtattr(IFLA_CAN_STATE, struct.pack("=I", state))
    info = rtattr(IFLA_INFO_KIND, kind.encode() + b"\0") + (rtattr(IFLA_INFO_DATA | 0x8000, data) if data else b"")
    return struct.pack("=BxHiII", 0, 280, 3, 0, 0) + rtattr(IFLA_IFNAME, b"can0\0") + rtattr(IFLA_LINKINFO | 0x8000, info)


@pytest.mark.parametrize("state", [*CanState, None])
def test_rtnetlink_link_message_gives_the_can_state(state: CanState | None) -> None:
    assert parse_link(newlink_payload("can", state)) == LinkState("can", state)


@pytest.mark.parametrize(
    ("kernel", "announced", "condition", "unconfirmed"),
    [
        (CanState.BUS_OFF, (ErrorClass.RESTARTED, 0), BusCondition.BUS_OFF, 1),  # forged "restarted"
        (CanState.ERROR_ACTIVE, (ErrorClass.RESTARTED, 0), BusCondition.ERROR_ACTIVE, 0),  # the real restart
        (CanState.ERROR_PASSIVE, (ErrorClass.RESTARTED, 0), BusCondition.ERROR_PASSIVE, 1),
        (CanState.BUS_OFF, (ErrorClass.CRTL, ControllerProblem.ACTIVE), BusCondition.BUS_OFF, 1),  # forged "active"
        (None, (ErrorClass.RESTARTED, 0), BusCondition.ERROR_ACTIVE, 0),  # vcan: no state, the frames decide
    ],
)
def test_a_recovery_announced_by_error_frames_needs_the_interfaces_own_state(
    kernel: CanState | None, announced: tuple[int, int], condition: BusCondition, unconfirmed: int
) -> None:
    health = BusHealth(1.0, 10, True, confirm=lambda: LinkState("can" if kernel is not None else "vcan", kernel))
    health.on_error_frame(ErrorFrame.from_message(error_frame(ErrorClass.BUSOFF)), 0.0)
    health.on_error_frame(ErrorFrame.from_message(error_frame(*announced)), 0.1)
    assert health.condition is condition and health.unconfirmed == unconfirmed
    # A forged bus-off needs no confirmation: stopping is the safe side.
    assert (health.fault(0.2) is None) == (condition is BusCondition.ERROR_ACTIVE)
