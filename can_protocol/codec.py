"""Fast table-driven codec built at load time from the cantools description of each DBC message.

Nothing about a layout is written here: start bits, lengths, signedness, byte order, scale,
offset and limits come from cantools' parsed :class:`cantools.database.can.Message`. The payload
is handled as one integer word per byte order (``int.from_bytes``), so a signal is a shift and a
mask; the E2E CRC uses the 256-entry table of :mod:`can_protocol.e2e` started from the
precomputed data-ID seed. Tests check every result bit-exact against cantools' strict encode and
its decode.

Conversion rules (the same arithmetic as cantools, so the bytes are identical):

- physical signals (scale != 1 or offset != 0): ``raw = round((value - offset) / scale)`` after
  saturating ``value`` to the DBC [minimum, maximum]; non-finite values are refused. Signals
  with the DBC attribute ``AngleWrap = 1`` are first wrapped into [-pi, pi) (an angle is
  periodic, not out of range). Decoding: ``raw * scale + offset``.
- discrete signals (scale 1, offset 0: states, flags): the value must be an ``int`` inside the
  DBC [minimum, maximum]; anything else is refused (saturating a state would forge another one).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass

from cantools.database.can import Message as DbcMessage
from cantools.database.can import Signal as DbcSignal

from can_protocol.e2e import CRC8_TABLE, p01_seed
from can_protocol.errors import ProtocolError

CRC_SIGNAL = "crc"
COUNTER_SIGNAL = "counter"
DATA_ID_ATTRIBUTE = "E2E_DataID"
ANGLE_WRAP_ATTRIBUTE = "AngleWrap"
_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True, slots=True)
class SignalLayout:
    """Where one signal sits in the payload word and how its value converts, read from the DBC."""

    name: str
    big_endian: bool
    shift: int
    """Position of the signal's least significant bit in its payload word (bit 0 = LSB of the word)."""
    length: int
    is_signed: bool
    scale: float
    offset: float
    minimum: float
    maximum: float
    physical: bool
    wraps_angle: bool

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1

    @property
    def raw_min(self) -> int:
        return _raw_range(self.length, self.is_signed)[0]

    @property
    def raw_max(self) -> int:
        return _raw_range(self.length, self.is_signed)[1]

    @classmethod
    def from_dbc(cls, signal: DbcSignal, message_length: int) -> SignalLayout:
        """Layout of a cantools signal; raises ValueError for features this codec does not implement."""
        where = f"signal {signal.name!r}"
        if signal.is_float:
            raise ValueError(f"{where}: IEEE float signals are not supported by the fast codec")
        if signal.multiplexer_ids is not None or signal.is_multiplexer:
            raise ValueError(f"{where}: multiplexed signals are not supported by the fast codec")
        width = 8 * message_length
        if signal.byte_order == "big_endian":
            # DBC Motorola start bit = MSB in the byte-wise "sawtooth" numbering.
            msb_from_top = 8 * (signal.start // 8) + (7 - signal.start % 8)
            shift = width - (msb_from_top + signal.length)
        else:
            shift = signal.start
        if shift < 0 or shift + signal.length > width:
            raise ValueError(f"{where}: bits {signal.start}+{signal.length} do not fit {message_length} bytes")
        raw_lo, raw_hi = _raw_range(signal.length, signal.is_signed)
        scaled = (raw_lo * signal.scale + signal.offset, raw_hi * signal.scale + signal.offset)
        return cls(
            name=signal.name,
            big_endian=signal.byte_order == "big_endian",
            shift=shift,
            length=signal.length,
            is_signed=signal.is_signed,
            scale=signal.scale,
            offset=signal.offset,
            minimum=min(scaled) if signal.minimum is None else signal.minimum,
            maximum=max(scaled) if signal.maximum is None else signal.maximum,
            physical=not (signal.scale == 1 and signal.offset == 0),
            wraps_angle=bool(signal.dbc is not None and _attribute(signal.dbc.attributes, ANGLE_WRAP_ATTRIBUTE, 0)),
        )


def _raw_range(length: int, is_signed: bool) -> tuple[int, int]:
    if is_signed:
        return -(1 << (length - 1)), (1 << (length - 1)) - 1
    return 0, (1 << length) - 1


def _attribute(attributes: dict, name: str, default: int) -> int:
    attribute = attributes.get(name)
    return default if attribute is None else attribute.value


class MessageCodec:
    """Encoder/decoder of one E2E-protected DBC message (AUTOSAR E2E P01 variant 1A layout).

    ``fields`` names the DBC signals (in order) that make up the message value; the DBC must also
    hold ``crc`` (bits 0..7) and ``counter`` (bits 8..11), little-endian, unsigned.
    """

    __slots__ = ("name", "frame_id", "length", "data_id", "cycle_time_s", "fields", "layouts",
                 "_seed", "_needs_big", "_encode_specs", "_decode_specs")

    def __init__(self, message: DbcMessage, fields: Sequence[str]) -> None:
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.length: int = message.length
        if message.is_extended_frame:
            raise ValueError(f"message {message.name!r}: extended (29-bit) frames are not used by this protocol")
        if not 2 <= message.length <= 8:
            raise ValueError(f"message {message.name!r}: length {message.length} outside classic CAN 2..8 bytes")
        attributes = message.dbc.attributes if message.dbc is not None else {}
        self.data_id: int = _attribute(attributes, DATA_ID_ATTRIBUTE, -1)
        if not 0 <= self.data_id <= 0xFFFF:
            raise ValueError(f"message {message.name!r}: attribute {DATA_ID_ATTRIBUTE} missing or outside 0..65535")
        self.cycle_time_s: float | None = None if not message.cycle_time else message.cycle_time / 1000.0
        signals = {s.name: s for s in message.signals}
        _require_e2e_signal(message.name, signals, CRC_SIGNAL, start=0, length=8)
        _require_e2e_signal(message.name, signals, COUNTER_SIGNAL, start=8, length=4)
        payload = set(signals) - {CRC_SIGNAL, COUNTER_SIGNAL}
        if payload != set(fields):
            raise ValueError(
                f"message {message.name!r}: DBC signals {sorted(payload)} differ from the fields {sorted(fields)}"
            )
        self.fields: tuple[str, ...] = tuple(fields)
        self.layouts: tuple[SignalLayout, ...] = tuple(SignalLayout.from_dbc(signals[f], message.length) for f in fields)
        self._seed = p01_seed(self.data_id)
        self._needs_big = any(layout.big_endian for layout in self.layouts)
        self._encode_specs = tuple(
            (lo.name, lo.big_endian, lo.shift, lo.mask, lo.physical, lo.wraps_angle, lo.minimum, lo.maximum,
             lo.scale, lo.offset, lo.raw_min, lo.raw_max)
            for lo in self.layouts
        )
        self._decode_specs = tuple(
            (lo.big_endian, lo.shift, lo.mask, (1 << (lo.length - 1)) if lo.is_signed else 0, 1 << lo.length,
             lo.physical, lo.scale, lo.offset)
            for lo in self.layouts
        )

    def encode(self, values: Sequence[float | int], counter: int) -> bytes:
        """The frame payload for ``values`` (in ``fields`` order) with alive ``counter``; CRC filled in.

        Raises :class:`ProtocolError` for a non-finite physical value or an invalid discrete one.
        """
        little = counter << 8
        big = 0
        for value, (name, big_endian, shift, mask, physical, wraps, lo, hi, scale, offset, raw_lo, raw_hi) in zip(
            values, self._encode_specs
        ):
            if physical:
                if type(value) is not float:
                    if isinstance(value, bool) or not isinstance(value, numbers.Real):
                        raise ProtocolError(f"{self.name}.{name}={value!r} is not a real number")
                    try:
                        value = float(value)
                    except OverflowError:
                        raise ProtocolError(f"{self.name}.{name}={value!r} is not a finite float") from None
                if not math.isfinite(value):
                    raise ProtocolError(f"{self.name}.{name}={value!r} is not finite; refusing to encode it")
                if wraps:
                    value = (value + math.pi) % _TWO_PI - math.pi
                if value < lo:
                    value = lo
                elif value > hi:
                    value = hi
                raw = round((value - offset) / scale)
                if raw < raw_lo:
                    raw = raw_lo
                elif raw > raw_hi:
                    raw = raw_hi
            else:
                if not isinstance(value, int) or isinstance(value, bool) or not lo <= value <= hi:
                    raise ProtocolError(
                        f"{self.name}.{name}={value!r} must be an int in {int(lo)}..{int(hi)}"
                    )
                raw = int(value)
            if big_endian:
                big |= (raw & mask) << shift
            else:
                little |= (raw & mask) << shift
        if big:
            little |= int.from_bytes(big.to_bytes(self.length, "big"), "little")
        data = bytearray(little.to_bytes(self.length, "little"))
        register = self._seed
        table = CRC8_TABLE
        for byte in data[1:]:
            register = table[register ^ byte]
        data[0] = register
        return bytes(data)

    def crc_ok(self, data: bytes) -> bool:
        """True when byte 0 is the E2E P01 CRC of ``data`` (which must have the DBC length)."""
        register = self._seed
        table = CRC8_TABLE
        for byte in data[1:]:
            register = table[register ^ byte]
        return register == data[0]

    def decode_values(self, data: bytes) -> tuple[float | int, ...]:
        """Signal values (in ``fields`` order) of a payload of the DBC length; no E2E check."""
        little = int.from_bytes(data, "little")
        big = int.from_bytes(data, "big") if self._needs_big else 0
        values = []
        for big_endian, shift, mask, sign_bit, span, physical, scale, offset in self._decode_specs:
            raw = ((big if big_endian else little) >> shift) & mask
            if raw & sign_bit:
                raw -= span
            values.append(raw * scale + offset if physical else raw)
        return tuple(values)


def _require_e2e_signal(message: str, signals: dict[str, DbcSignal], name: str, start: int, length: int) -> None:
    signal = signals.get(name)
    if (
        signal is None
        or signal.byte_order != "little_endian"
        or signal.start != start
        or signal.length != length
        or signal.is_signed
        or signal.scale != 1
        or signal.offset != 0
    ):
        raise ValueError(
            f"message {message!r}: E2E P01 variant 1A needs an unsigned little-endian signal {name!r} "
            f"at bits {start}..{start + length - 1}"
        )
