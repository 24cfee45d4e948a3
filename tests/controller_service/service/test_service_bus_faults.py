"""Error frames (linux/can/error.h) and failed sends -> bus condition and BUS_ERROR details."""

from __future__ import annotations

import errno

import can
import pytest

from controller_service.service.bus_faults import BusCondition, BusHealth, ControllerProblem, ErrorClass, ErrorFrame, is_enobufs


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
