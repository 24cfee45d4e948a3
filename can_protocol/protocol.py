"""The protocol object: frame IDs for a base id, E2E-protected senders and receivers, quantization."""

from __future__ import annotations

import collections
import dataclasses
import functools
import operator
from collections.abc import Callable
from importlib import resources
from typing import Any, Generic, NamedTuple, TypeVar, cast

import can
import cantools

from can_protocol.angles import unwrap_angle
from can_protocol.codec import MessageCodec
from can_protocol.e2e import ACCEPTED_STATUSES, E2EStatus, P01Checker, next_counter
from can_protocol.errors import ProtocolError
from can_protocol.messages import MESSAGE_TYPES, Message

DBC_BASE_ID = 0x100
"""The base id the DBC's frame ids are written for; ``CanProtocol(base_id)`` shifts them."""
MAX_STANDARD_ID = 0x7FF
DEFAULT_MAX_DELTA_COUNTER = 3
"""Accept up to two lost frames in a row as OKSOMELOST (E2E P01 MaxDeltaCounterInit)."""

T = TypeVar("T")


def load_database() -> cantools.database.can.Database:
    """The shipped DBC (``can_protocol/robot.dbc``), parsed by cantools (strict)."""
    text = resources.files("can_protocol").joinpath("robot.dbc").read_text(encoding="utf-8")
    db = cantools.database.load_string(text, database_format="dbc", strict=True)
    assert isinstance(db, cantools.database.can.Database)  # database_format="dbc"
    return db


class Decoded(NamedTuple, Generic[T]):
    """One received frame of a known id: its value (None when rejected), E2E status and type.

    ``lost`` is the number of frames of that type lost just before this one, from the alive
    counter's jump (delta - 1): 0 unless the status is OKSOMELOST. A jump beyond the receiver's
    ``max_delta_counter`` is a rejected WRONGSEQUENCE, whose loss is unknown (counters are modulo 15).
    A NamedTuple (immutable, and built in a third of a frozen dataclass's time: one per frame).
    """

    value: T | None
    status: E2EStatus
    message_type: type | None = None
    lost: int = 0

    @property
    def accepted(self) -> bool:
        return self.value is not None


class CanProtocol:
    """The robot's CAN protocol on one bus for one robot, whose frame ids start at ``base_id``.

    Frame id of a message = its DBC id - 0x100 + ``base_id``; the default keeps the DBC ids.
    Pick different base ids for robots sharing a bus. All ids must fit 11 bits.
    """

    def __init__(self, base_id: int = DBC_BASE_ID, database: cantools.database.can.Database | None = None) -> None:
        db = load_database() if database is None else database
        codecs: dict[type, MessageCodec] = {}
        for message_type in MESSAGE_TYPES:
            fields = tuple(f.name for f in dataclasses.fields(message_type))
            codecs[message_type] = MessageCodec(db.get_message_by_name(message_type.__name__), fields)
        offsets = [c.frame_id - DBC_BASE_ID for c in codecs.values()]
        if min(offsets) < 0:
            raise ProtocolError(f"DBC frame ids must be >= the DBC base id {DBC_BASE_ID:#x}")
        max_base = MAX_STANDARD_ID - max(offsets)
        if isinstance(base_id, bool) or not isinstance(base_id, int) or not 0 <= base_id <= max_base:
            raise ProtocolError(
                f"base_id={base_id!r} out of range 0..{max_base:#x} (frame ids base_id+0..{max(offsets):#x} must fit 11 bits)"
            )
        self.base_id = base_id
        self._codecs = codecs
        self._frame_ids = {t: c.frame_id - DBC_BASE_ID + base_id for t, c in codecs.items()}
        self._by_id = {self._frame_ids[t]: (t, c) for t, c in codecs.items()}

    @property
    def message_types(self) -> tuple[type, ...]:
        return tuple(self._codecs)

    def frame_id(self, message_type: type) -> int:
        """The 11-bit arbitration id of ``message_type`` on this bus."""
        return self._frame_ids[message_type]

    def codec(self, message_type: type) -> MessageCodec:
        """The fast codec of ``message_type`` (payload level, no counters kept)."""
        return self._codecs[message_type]

    def cycle_time_s(self, message_type: type) -> float | None:
        """Nominal period of ``message_type`` from the DBC attribute GenMsgCycleTime."""
        return self._codecs[message_type].cycle_time_s

    def database(self) -> cantools.database.can.Database:
        """A cantools database of this bus: the shipped DBC with the frame ids of ``base_id``."""
        db = load_database()
        for message in db.messages:
            message.frame_id = message.frame_id - DBC_BASE_ID + self.base_id
        db.refresh()
        return db

    def can_filters(self) -> list[dict[str, int | bool]]:
        """python-can ``can_filters`` passing exactly this protocol's frames (11-bit ids only).

        On SocketCAN they become the kernel's ``CAN_RAW_FILTER``: other frames never reach the
        process. Error frames are not filtered by them (``CAN_RAW_ERR_FILTER`` is separate).
        """
        return [{"can_id": i, "can_mask": MAX_STANDARD_ID, "extended": False} for i in sorted(self._by_id)]

    def sender(self) -> FrameSender:
        """A sender keeping one alive counter per message type (each starts at 0)."""
        return FrameSender(self)

    def receiver(self, max_delta_counter: int = DEFAULT_MAX_DELTA_COUNTER) -> FrameReceiver:
        """A receiver with one E2E P01 check state per message type."""
        return FrameReceiver(self, max_delta_counter)

    def quantize(self, msg: T) -> T:
        """``msg`` as a receiver would see it: decode(encode(msg)) (saturated, rounded).

        For the pose, theta keeps its number of turns (it is unwrapped against the input), so a
        simulation's continuous heading stays continuous and only the rounding shows.
        """
        message_type = type(msg)
        codec = self._codecs.get(message_type)
        if codec is None:
            raise ProtocolError(f"{message_type.__name__} is not a message of this protocol")
        values = codec.decode_values(codec.encode(_values_getter(codec.fields)(msg), 0))
        out: Any = message_type(*values)
        theta = getattr(msg, "theta_rad", None)
        if theta is not None:
            out = dataclasses.replace(out, theta_rad=unwrap_angle(theta, out.theta_rad))
        return cast(T, out)


@functools.cache
def _values_getter(fields: tuple[str, ...]) -> Callable[[object], tuple[Any, ...]]:
    """A function returning the ``fields`` of a message as a tuple (``attrgetter``, C speed)."""
    if len(fields) == 1:
        name = fields[0]
        return lambda msg: (getattr(msg, name),)
    return operator.attrgetter(*fields)


class FrameSender:
    """Encodes messages into ``can.Message`` frames with E2E P01 CRC and alive counter."""

    def __init__(self, protocol: CanProtocol) -> None:
        self._routes = {}
        for t in protocol.message_types:
            codec = protocol.codec(t)
            self._routes[t] = (protocol.frame_id(t), codec.encode, codec.length, _values_getter(codec.fields))
        self._counters = dict.fromkeys(self._routes, 0)

    def encode(self, msg: Message, timestamp: float = 0.0) -> can.Message:
        """The frame for ``msg``; advances that message type's counter only on success.

        Raises :class:`ProtocolError` for NaN/infinite values, invalid discrete values or an unknown
        message type. Finite out-of-range physical values saturate at the DBC limits.
        """
        message_type = type(msg)
        route = self._routes.get(message_type)
        if route is None:
            raise ProtocolError(f"{message_type.__name__} is not a message of this protocol")
        frame_id, encode, length, values = route
        counter = self._counters[message_type]
        data = encode(values(msg), counter)
        self._counters[message_type] = next_counter(counter)
        return can.Message(timestamp=timestamp, arbitration_id=frame_id, is_extended_id=False, dlc=length, data=data)


class FrameReceiver:
    """Decodes and E2E-checks received frames; one check state per message type.

    ``decode`` never raises for a received frame: unknown ids (and extended, remote or error
    frames) give None; a known id gives :class:`Decoded` with the value, or None as value and
    the reason as status. ``counts`` counts every status over all message types.
    """

    def __init__(self, protocol: CanProtocol, max_delta_counter: int = DEFAULT_MAX_DELTA_COUNTER) -> None:
        try:
            checkers = {t: P01Checker(max_delta_counter) for t in protocol.message_types}
        except ValueError as exc:
            raise ProtocolError(str(exc)) from None
        self.max_delta_counter = max_delta_counter
        self.last_counter: int | None = None
        """The alive counter of the last decoded frame whose CRC was correct (whatever its status;
        None before one): with the status, what a user needs to place a resynchronising frame."""
        self._checkers = checkers
        self.counts: collections.Counter[E2EStatus] = collections.Counter()
        self.counts_by_type: dict[type, collections.Counter[E2EStatus]] = {
            t: collections.Counter() for t in protocol.message_types
        }
        self._routes = {}
        for t in protocol.message_types:
            codec = protocol.codec(t)
            rejections: dict[E2EStatus, Decoded[Any]] = {s: Decoded(None, s, t) for s in E2EStatus if not s.accepted}  # shared
            self._routes[protocol.frame_id(t)] = (
                t,
                codec.decode_checked,
                codec.length,
                checkers[t],
                self.counts_by_type[t],
                rejections,
            )

    def revoke(self, decoded: Decoded[Any]) -> Decoded[Any]:
        """Refuse the frame just accepted as ``decoded`` after all (WRONGTIME, e.g. received too early
        for its counter: a replay): its type's check state goes back to before it, so the next
        genuine frame is still in sequence, and it is counted as WRONGTIME instead."""
        message_type = decoded.message_type
        assert message_type is not None and decoded.accepted
        self._checkers[message_type].undo()
        type_counts = self.counts_by_type[message_type]
        for counts in (self.counts, type_counts):
            counts[decoded.status] -= 1
            counts[E2EStatus.WRONGTIME] += 1
        return Decoded(None, E2EStatus.WRONGTIME, message_type)

    def reset(self) -> None:
        """Forget every counter: the next valid frame of each type is INITIAL again (counts are kept)."""
        for checker in self._checkers.values():
            checker.reset()

    def decode(self, m: can.Message) -> Decoded[Any] | None:
        if m.is_extended_id or m.is_remote_frame or m.is_error_frame:
            return None
        route = self._routes.get(m.arbitration_id)
        if route is None:
            return None
        message_type, decode_checked, length, checker, type_counts, rejections = route
        data = m.data
        if data is None or len(data) != length or m.dlc != length:
            status = E2EStatus.WRONGDLC
        else:
            values = decode_checked(data)  # None: wrong CRC
            if values is None:
                status = E2EStatus.WRONGCRC
            else:
                self.last_counter = counter = data[1] & 0x0F
                status = checker.check_counter(counter)
        self.counts[status] += 1
        type_counts[status] += 1
        if status not in ACCEPTED_STATUSES:
            return rejections[status]
        assert values is not None  # accepted: the CRC was right
        return Decoded(message_type(*values), status, message_type, checker.lost_data)


@functools.cache
def default_protocol() -> CanProtocol:
    """A shared protocol with the DBC's own ids (base 0x100), for stateless helpers."""
    return CanProtocol()


def quantize(msg: T) -> T:
    """``msg`` after a trip over the bus (saturation and rounding of the shipped DBC); see CanProtocol.quantize."""
    return default_protocol().quantize(msg)
