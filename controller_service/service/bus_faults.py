"""Bus-fault detection from SocketCAN error frames and failed sends.

python-can's ``bus.state`` stays ACTIVE on socketcan whatever the controller does, so the only
reliable source is the error frames the kernel delivers (python-can's socketcan bus enables
them with ``CAN_RAW_ERR_FILTER``). Their layout is ``linux/can/error.h``: the error class is
in the CAN id (``msg.arbitration_id`` once python-can has stripped ``CAN_ERR_FLAG``), the
details are in the 8 data bytes (data[1] controller status, data[2..3] protocol violation,
data[4] transceiver, data[6]/data[7] TX/RX error counters when ``CAN_ERR_CNT`` is set).

``BusHealth`` turns them into a condition (error-active, error-passive, bus-off) and a windowed
count of bus errors, failed sends and failed receives; the loop stops with reason BUS_ERROR when it reports one.
"""

from __future__ import annotations

import enum
import errno
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import can

from controller_service.service.netlink import CanState, LinkState
from controller_service.service.stats import WindowCounter


class ErrorClass(enum.IntFlag):
    """Error classes in the CAN id of an error frame (``CAN_ERR_*`` of linux/can/error.h)."""

    TX_TIMEOUT = 0x001
    LOSTARB = 0x002
    CRTL = 0x004
    PROT = 0x008
    TRX = 0x010
    ACK = 0x020
    BUSOFF = 0x040
    BUSERROR = 0x080
    RESTARTED = 0x100
    CNT = 0x200


class ControllerProblem(enum.IntFlag):
    """Controller status in data[1] when CAN_ERR_CRTL is set (``CAN_ERR_CRTL_*``)."""

    RX_OVERFLOW = 0x01
    TX_OVERFLOW = 0x02
    RX_WARNING = 0x04
    TX_WARNING = 0x08
    RX_PASSIVE = 0x10
    TX_PASSIVE = 0x20
    ACTIVE = 0x40


# Classes that are a symptom of a sick bus (counted in the bus-error window). Lost arbitration
# is normal operation and the state-change classes are handled as conditions, not counted.
_BUS_ERROR_CLASSES = ErrorClass.TX_TIMEOUT | ErrorClass.PROT | ErrorClass.TRX | ErrorClass.ACK | ErrorClass.BUSERROR
_OVERFLOWS = ControllerProblem.RX_OVERFLOW | ControllerProblem.TX_OVERFLOW
_PASSIVE = ControllerProblem.RX_PASSIVE | ControllerProblem.TX_PASSIVE


class BusCondition(enum.Enum):
    """Fault-confinement state of our CAN controller (ISO 11898-1)."""

    ERROR_ACTIVE = "error-active"
    ERROR_PASSIVE = "error-passive"
    BUS_OFF = "bus-off"


@dataclass(frozen=True)
class ErrorFrame:
    """A decoded SocketCAN error frame."""

    classes: ErrorClass
    controller: ControllerProblem
    tx_error_count: int | None
    rx_error_count: int | None

    @classmethod
    def from_message(cls, msg: can.Message) -> ErrorFrame:
        """Decode ``msg`` (``msg.is_error_frame`` must be True); short data is zero-padded."""
        data = bytes(msg.data).ljust(8, b"\0")
        classes = ErrorClass(msg.arbitration_id & 0x3FF)
        controller = ControllerProblem(data[1] & 0x7F) if ErrorClass.CRTL in classes else ControllerProblem(0)
        counted = ErrorClass.CNT in classes
        return cls(classes, controller, data[6] if counted else None, data[7] if counted else None)

    @property
    def label(self) -> str:
        """Short name for counters and logs, e.g. ``BUSOFF`` or ``CRTL:RX_PASSIVE|TX_WARNING``."""
        names = "|".join(c.name or "" for c in ErrorClass if c in self.classes) or "NONE"
        if self.controller:
            names += ":" + "|".join(p.name or "" for p in ControllerProblem if p in self.controller)
        return names


_SEVERITY = {BusCondition.ERROR_ACTIVE: 0, BusCondition.ERROR_PASSIVE: 1, BusCondition.BUS_OFF: 2}
# The kernel's state as a condition; STOPPED and SLEEPING (interface down) count as off the bus.
_FROM_CAN_STATE = {
    CanState.ERROR_ACTIVE: BusCondition.ERROR_ACTIVE,
    CanState.ERROR_WARNING: BusCondition.ERROR_ACTIVE,
    CanState.ERROR_PASSIVE: BusCondition.ERROR_PASSIVE,
    CanState.BUS_OFF: BusCondition.BUS_OFF,
}


def is_enobufs(error: can.CanError) -> bool:
    """True for a send that failed because the kernel's transmit queue is full (errno ENOBUFS)."""
    return getattr(error, "error_code", None) == errno.ENOBUFS


class BusHealth:
    """Condition of our CAN controller and a windowed count of bus errors and failed sends.

    Bus-off ends with CAN_ERR_RESTARTED (the kernel's ``restart-ms`` or a manual restart);
    error-passive ends with a CRTL frame that reports a warning or active state without the
    passive bits. ``fault()`` is the SAFE_STOP reason the current condition calls for.

    Error frames can be forged by anyone with a raw socket. A frame that would clear a bus-off or
    an error-passive condition is therefore checked against ``confirm`` (the interface's own state
    from the kernel, ``netlink.link_state``) where the platform gives one: the condition becomes
    the interface's (a forged "restarted" during a real bus-off leaves it bus-off, counted in
    ``unconfirmed``). Without a state (vcan, non-Linux), the frames decide.
    """

    def __init__(
        self,
        window_s: float,
        max_errors_in_window: int,
        stop_on_error_passive: bool,
        confirm: Callable[[], LinkState | None] | None = None,
    ) -> None:
        self.confirm = confirm
        self.unconfirmed = 0
        """Recoveries announced by error frames that the interface's own state contradicted."""
        self.condition = BusCondition.ERROR_ACTIVE
        self.stop_on_error_passive = stop_on_error_passive
        self.max_errors_in_window = max_errors_in_window
        self.errors = WindowCounter(window_s, max_errors_in_window + 1)
        self.error_frames: Counter[str] = Counter()
        self.tx_failures: Counter[str] = Counter()
        self.rx_failures: Counter[str] = Counter()
        self.tx_error_count: int | None = None
        self.rx_error_count: int | None = None

    def on_error_frame(self, frame: ErrorFrame, t_s: float) -> None:
        """Account for one received error frame at monotonic time ``t_s``."""
        self.error_frames[frame.label] += 1
        if frame.tx_error_count is not None:
            self.tx_error_count, self.rx_error_count = frame.tx_error_count, frame.rx_error_count
        if ErrorClass.BUSOFF in frame.classes:
            self.condition = BusCondition.BUS_OFF
        elif ErrorClass.RESTARTED in frame.classes:
            self._recover_to(BusCondition.ERROR_ACTIVE)
        elif ErrorClass.CRTL in frame.classes and frame.controller & ~_OVERFLOWS:
            passive = bool(frame.controller & _PASSIVE)
            self._recover_to(BusCondition.ERROR_PASSIVE if passive else BusCondition.ERROR_ACTIVE)
        if frame.classes & _BUS_ERROR_CLASSES or frame.controller & _OVERFLOWS:
            self.errors.add(t_s)

    def _recover_to(self, announced: BusCondition) -> None:
        """Move to the less severe condition a frame announces, if the interface's own state agrees."""
        if _SEVERITY[announced] >= _SEVERITY[self.condition] or self.confirm is None:
            self.condition = announced
            return
        link = self.confirm()
        if link is None or link.can_state is None:
            self.condition = announced  # no state to check against (vcan): the frames decide
            return
        actual = _FROM_CAN_STATE.get(link.can_state, BusCondition.BUS_OFF)
        if _SEVERITY[actual] > _SEVERITY[announced]:
            self.unconfirmed += 1
        self.condition = actual

    def on_tx_failure(self, error: can.CanError, t_s: float) -> None:
        """Account for one failed send (ENOBUFS or any other CanError): counted, never raised."""
        self.tx_failures["ENOBUFS" if is_enobufs(error) else type(error).__name__] += 1
        self.errors.add(t_s)

    def on_rx_failure(self, error: can.CanError, t_s: float) -> None:
        """Account for one failed receive (e.g. ENETDOWN once when the link goes down, ENODEV when
        the interface is gone), counted by errno name: a bus error, never raised."""
        code = getattr(error, "error_code", None)
        self.rx_failures[errno.errorcode.get(code, type(error).__name__) if isinstance(code, int) else type(error).__name__] += 1
        self.errors.add(t_s)

    def fault(self, t_s: float) -> str | None:
        """What is wrong with the bus (the detail of a BUS_ERROR stop), or None when it is healthy."""
        if self.condition is BusCondition.BUS_OFF:
            return "bus-off"
        if self.condition is BusCondition.ERROR_PASSIVE and self.stop_on_error_passive:
            return "error-passive"
        count = self.errors.count(t_s)
        if count > self.max_errors_in_window:
            return f"{count} bus errors in {self.errors.window_s} s"
        return None
