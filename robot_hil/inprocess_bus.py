"""``inprocess``: a python-can bus between objects of one process, handing frames over without deep copies.

python-can's ``virtual`` interface deep-copies every frame for every receiver (``copy.deepcopy``
of a ``can.Message``, the largest single cost of a lockstep HIL cycle). Here ``send`` makes one
``FrozenMessage`` per frame, a slot-by-slot copy whose attributes cannot be set and whose payload
is ``bytes``, and puts that same object on every receiver's queue: a receiver cannot change what
another receiver (or the sender, who keeps its own message) sees, so sharing it is safe by
construction, and the sender may reuse or change its message after ``send``.

Registered as python-can interface ``inprocess`` (entry point ``can.interface`` in pyproject),
so ``can.Bus(interface="inprocess", channel=...)`` and ``robot-hil run -i inprocess`` select it.
Buses of the same channel (any hashable) see each other's frames, as on ``virtual``. Receive
queues are unbounded and ``send`` never blocks; ``recv`` with a timeout waits on a condition
that ``send`` signals only when the receiver is waiting. Filters are python-can's (software).
Timestamps are the wall time of ``send`` (``time.time()``), as on ``virtual``.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Hashable
from typing import Any, NoReturn, cast

import can
from can.exceptions import CanOperationError


class _Channel:
    """The buses of one channel: a tuple replaced (under ``_channels_lock``) when one joins or leaves,
    so that ``send`` iterates a snapshot without a lock."""

    __slots__ = ("buses",)

    def __init__(self) -> None:
        self.buses: tuple[InProcessBus, ...] = ()


_channels: dict[Hashable, _Channel] = {}
_channels_lock = threading.Lock()

_SLOTS = (
    "arbitration_id",
    "bitrate_switch",
    "channel",
    "data",
    "dlc",
    "error_state_indicator",
    "is_error_frame",
    "is_extended_id",
    "is_fd",
    "is_remote_frame",
    "is_rx",
    "timestamp",
)
"""The fields of a can.Message (its __slots__ but __weakref__), in the order FrozenMessage.of copies them."""
if set(_SLOTS) != set(can.Message.__slots__) - {"__weakref__"}:  # pragma: no cover - a python-can with other fields
    raise ImportError(f"robot_hil.inprocess_bus: can.Message slots {can.Message.__slots__} differ from {_SLOTS}")


def _slot_setter(name: str) -> Callable[[can.Message, Any], None]:
    """The setter of can.Message's slot ``name`` (its member descriptor)."""
    return cast(Callable[[can.Message, Any], None], vars(can.Message)[name].__set__)


# The slots' own setters (FrozenMessage's __setattr__ refuses every assignment).
_set_arbitration_id = _slot_setter("arbitration_id")
_set_bitrate_switch = _slot_setter("bitrate_switch")
_set_channel = _slot_setter("channel")
_set_data = _slot_setter("data")
_set_dlc = _slot_setter("dlc")
_set_error_state_indicator = _slot_setter("error_state_indicator")
_set_is_error_frame = _slot_setter("is_error_frame")
_set_is_extended_id = _slot_setter("is_extended_id")
_set_is_fd = _slot_setter("is_fd")
_set_is_remote_frame = _slot_setter("is_remote_frame")
_set_is_rx = _slot_setter("is_rx")
_set_timestamp = _slot_setter("timestamp")


class FrozenMessage(can.Message):
    """A ``can.Message`` that no one can change: setting an attribute raises, the payload is ``bytes``."""

    __slots__ = ()

    def __setattr__(self, name: str, value: object) -> NoReturn:
        raise AttributeError(f"a received frame is read-only (tried to set {name!r}); copy it with can.Message(...) first")

    def __delattr__(self, name: str) -> NoReturn:
        raise AttributeError(f"a received frame is read-only (tried to delete {name!r})")

    @classmethod
    def of(cls, msg: can.Message, timestamp: float, channel: Any, is_rx: bool = True) -> FrozenMessage:
        """A frozen copy of ``msg`` as received on ``channel`` at ``timestamp`` (about 1 us)."""
        frozen = object.__new__(cls)
        _set_arbitration_id(frozen, msg.arbitration_id)
        _set_bitrate_switch(frozen, msg.bitrate_switch)
        _set_channel(frozen, channel)
        _set_data(frozen, bytes(msg.data))
        _set_dlc(frozen, msg.dlc)
        _set_error_state_indicator(frozen, msg.error_state_indicator)
        _set_is_error_frame(frozen, msg.is_error_frame)
        _set_is_extended_id(frozen, msg.is_extended_id)
        _set_is_fd(frozen, msg.is_fd)
        _set_is_remote_frame(frozen, msg.is_remote_frame)
        _set_is_rx(frozen, is_rx)
        _set_timestamp(frozen, timestamp)
        return frozen

    def __copy__(self) -> can.Message:
        return can.Message(**{s: getattr(self, s) for s in _SLOTS})

    def __deepcopy__(self, memo: dict[int, Any] | None = None) -> can.Message:
        return self.__copy__()


class InProcessBus(can.BusABC):
    """One party on an in-process channel (see the module docstring)."""

    def __init__(self, channel: Hashable = "inprocess", receive_own_messages: bool = False, **kwargs: Any) -> None:
        super().__init__(channel=channel, receive_own_messages=receive_own_messages, **kwargs)  # type: ignore[arg-type]
        self.channel_id = channel
        self.channel_info = f"in-process bus channel {channel!r}"
        self.receive_own_messages = receive_own_messages
        self._queue: deque[FrozenMessage] = deque()
        self._ready = threading.Condition(threading.Lock())
        self._waiting = False
        self._open = True
        with _channels_lock:
            self._channel = _channels.setdefault(channel, _Channel())
            self._channel.buses += (self,)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Queue one frozen copy of ``msg`` for every other bus of the channel (and this one, with
        ``receive_own_messages``). Never blocks; ``timeout`` is accepted for the interface's sake."""
        if not self._open:
            raise CanOperationError("Cannot operate on a closed bus")
        now = time.time()
        frozen = FrozenMessage.of(msg, now, self.channel_id)
        for peer in self._channel.buses:
            if peer is self:
                if self.receive_own_messages:
                    peer._put(FrozenMessage.of(msg, now, self.channel_id, is_rx=False))
                continue
            peer._put(frozen)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """python-can's ``recv``, with a fast path for an unfiltered bus: a queued frame, or None at once
        for ``timeout`` 0 (the lockstep rig's poll)."""
        if self._filters is None and self._open:
            if self._queue:
                return self._queue.popleft()
            if timeout is not None and timeout <= 0.0:
                return None
        return super().recv(timeout)

    def _pop_matching(self) -> FrozenMessage | None:
        """The oldest queued frame that passes the filters; the ones before it are dropped."""
        queue = self._queue
        while queue:
            msg = queue.popleft()
            if self._filters is None or self._matches_filters(msg):
                return msg
        return None

    def _put(self, msg: FrozenMessage) -> None:
        self._queue.append(msg)
        if self._waiting:
            with self._ready:
                self._ready.notify()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self._open:
            raise CanOperationError("Cannot operate on a closed bus")
        # Filtered here, over everything queued: python-can's recv(0) would give up after the first
        # frame that does not match, leaving matching frames behind it in the queue.
        msg = self._pop_matching()
        if msg is not None or (timeout is not None and timeout <= 0.0):
            return msg, True
        queue = self._queue
        with self._ready:
            self._waiting = True
            try:
                self._ready.wait_for(lambda: queue or not self._open, timeout)
            finally:
                self._waiting = False
        return self._pop_matching(), True

    @property
    def pending(self) -> int:
        """Frames queued for this bus, not yet received."""
        return len(self._queue)

    def shutdown(self) -> None:
        if self._open:
            self._open = False
            with _channels_lock:
                self._channel.buses = tuple(b for b in self._channel.buses if b is not self)
                if not self._channel.buses and _channels.get(self.channel_id) is self._channel:
                    del _channels[self.channel_id]
            with self._ready:
                self._ready.notify_all()
        super().shutdown()
