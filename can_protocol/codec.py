"""Fast table-driven codec built at load time from the cantools description of each DBC message.

Nothing about a layout is written here: start bits, lengths, signedness, byte order, scale,
offset and limits come from cantools' parsed :class:`cantools.database.can.Message`. The payload
is packed and unpacked with :mod:`struct` as little-endian 16-bit words, so a signal is a few
shifts and masks of small ints (Motorola signals use one big-endian payload integer); the E2E CRC
is computed, and checked, as the XOR of one table lookup per word (the linearity of the CRC over
GF(2), :func:`can_protocol.e2e.p01_word_tables`) instead of a byte-by-byte register chain. Tests check every result
bit-exact against cantools' strict encode and its decode, and the word tables against the specified chaining.

Conversion rules (the same arithmetic as cantools, so the bytes are identical):

- physical signals (scale != 1 or offset != 0): ``raw = round((value - offset) / scale)`` after
  saturating ``value`` to the DBC [minimum, maximum]; non-finite values are refused. Signals
  with the DBC attribute ``AngleWrap = 1`` are first wrapped into (-pi, pi]
  (``can_protocol.angles.wrap_angle``; an angle is periodic, not out of range). Decoding: ``raw * scale + offset``.
- discrete signals (scale 1, offset 0: states, flags): the value must be an ``int`` inside the
  DBC [minimum, maximum]; anything else is refused (saturating a state would forge another one).
"""

from __future__ import annotations

import functools
import numbers
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from cantools.database.can import Message as DbcMessage
from cantools.database.can import Signal as DbcSignal

from can_protocol.angles import wrap_angle
from can_protocol.e2e import COUNTER_MODULO, p01_check_constant, p01_seed, p01_word_format, p01_word_tables
from can_protocol.errors import ProtocolError

CRC_SIGNAL = "crc"
COUNTER_SIGNAL = "counter"
DATA_ID_ATTRIBUTE = "E2E_DataID"
ANGLE_WRAP_ATTRIBUTE = "AngleWrap"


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


def _attribute(attributes: dict[str, Any], name: str, default: int) -> int:
    attribute = attributes.get(name)
    return default if attribute is None else attribute.value


class MessageCodec:
    """Encoder/decoder of one E2E-protected DBC message (AUTOSAR E2E P01 variant 1A layout).

    ``fields`` names the DBC signals (in order) that make up the message value; the DBC must also
    hold ``crc`` (bits 0..7) and ``counter`` (bits 8..11), little-endian, unsigned. At construction
    the layout table is turned into straight-line Python functions (no per-signal loop or
    dispatch at run time); their text is kept in ``source`` for inspection.
    """

    __slots__ = (
        "_seed",
        "crc_ok",
        "cycle_time_s",
        "data_id",
        "decode_checked",
        "decode_values",
        "encode",
        "fields",
        "frame_id",
        "layouts",
        "length",
        "name",
        "source",
    )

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
        if payload != set(fields) or len(fields) != len(payload):
            raise ValueError(f"message {message.name!r}: DBC signals {sorted(payload)} differ from the fields {list(fields)}")
        self.fields: tuple[str, ...] = tuple(fields)
        self.layouts: tuple[SignalLayout, ...] = tuple(SignalLayout.from_dbc(signals[f], message.length) for f in fields)
        self._seed = p01_seed(self.data_id)
        self.source, namespace = _generate(self.name, self.length, self.data_id, self.layouts)
        exec(compile(self.source, f"<codec {self.name}>", "exec"), namespace)
        self.encode: Callable[[Sequence[float | int], int], bytes] = namespace["encode"]
        """encode(values, counter) -> payload: ``values`` in ``fields`` order, CRC filled in.
        Raises :class:`ProtocolError` for a non-finite physical value, an invalid discrete one or a
        counter outside the alive counter's 0..14."""
        self.decode_values: Callable[[bytes | bytearray], tuple[float | int, ...]] = namespace["decode_values"]
        """decode_values(payload) -> values in ``fields`` order (payload of the DBC length; no E2E check)."""
        self.decode_checked: Callable[[bytes | bytearray], tuple[float | int, ...] | None] = namespace["decode_checked"]
        """decode_checked(payload) -> values in ``fields`` order when byte 0 is the E2E P01 CRC of
        ``payload`` (of the DBC length), else None; the counter is not checked here."""
        self.crc_ok: Callable[[bytes | bytearray], bool] = namespace["crc_ok"]
        """crc_ok(payload) -> True when byte 0 is the E2E P01 CRC of ``payload`` (of the DBC length)."""


def _generate(name: str, length: int, data_id: int, layouts: Sequence[SignalLayout]) -> tuple[str, dict[str, Any]]:
    """Source of ``encode``/``decode_values``/``decode_checked``/``crc_ok`` and the namespace it runs in.

    The frame is handled as its little-endian 16-bit words (``struct``): the words the E2E check
    tables are indexed by (:func:`can_protocol.e2e.p01_word_tables`), and small ints, which CPython
    shifts and masks much faster than one 64-bit payload int. A little-endian signal is split
    into its pieces in each word; Motorola (big-endian) signals go through one big-endian payload
    int instead. Every constant goes through the namespace (never formatted into the text), so the
    generated arithmetic uses exactly the floats cantools parsed. Steps that cannot change a
    result for this layout are left out at generation time: the raw clamp when the saturated value
    always rounds inside the raw range, ``- offset`` / ``+ offset`` for a zero offset (with a
    positive scale, so not even the sign of a zero changes).
    """
    tables = p01_word_tables(length)
    widths = [min(16, 8 * length - 16 * j) for j in range(len(tables))]
    words = [f"u{j}" for j in range(len(tables))]
    layout = p01_word_format(length)
    # A signed signal in the frame's top bits is read through a signed last word, whose sign
    # extension is then free; its check-table index is negative, and Python's negative index
    # into the 2**width-entry table is the same entry as the unsigned word's.
    top_signed = any(lo.is_signed and not lo.big_endian and lo.shift + lo.length == 8 * length for lo in layouts)
    namespace: dict[str, Any] = {
        "_K": p01_check_constant(data_id, length),
        "_pack": struct.Struct(layout).pack,
        "_unsigned_words": struct.Struct(layout).unpack,
        "_words": struct.Struct(layout[:-1] + layout[-1].lower() if top_signed else layout).unpack,
        **{f"_W{j}": table for j, table in enumerate(tables)},
        "_wrap_angle": wrap_angle,
        "_real": functools.partial(_as_real, name),
        "_refusal": functools.partial(_refusal, name),
    }
    crc = " ^ ".join(f"_W{j}[{u}]" for j, u in enumerate(words))
    unpack = f"    {', '.join(words)}, = _words(data)"
    motorola = any(lo.big_endian for lo in layouts)
    args = ", ".join(f"v{i}" for i in range(len(layouts)))
    enc = [
        "def encode(values, counter):",
        f"    if type(counter) is not int or not 0 <= counter < {COUNTER_MODULO}:",
        f"        raise _refusal('{COUNTER_SIGNAL}', counter, 'must be an int in 0..{COUNTER_MODULO - 1} (the alive counter)')",
        f"    {args}, = values",
    ]
    pieces: list[list[str]] = [["counter << 8"]] + [[] for _ in words[1:]]
    big_parts: list[str] = []
    outs = []
    for i, lo in enumerate(layouts):
        v = f"v{i}"
        namespace.update(
            {
                f"_name{i}": lo.name,
                f"_lo{i}": lo.minimum,
                f"_hi{i}": lo.maximum,
                f"_scale{i}": lo.scale,
                f"_offset{i}": lo.offset,
                f"_rawlo{i}": lo.raw_min,
                f"_rawhi{i}": lo.raw_max,
                f"_saturate{i}": functools.partial(_saturate, name, lo.name, lo.minimum, lo.maximum),
            }
        )
        zero_offset = lo.offset == 0 and lo.scale > 0
        if lo.physical:
            enc.append(f"    if type({v}) is not float: {v} = _real(_name{i}, {v})")
            if lo.wraps_angle:  # wrapping turns +-inf into NaN: refuse before, naming the value sent
                enc += [
                    f"    if {v} - {v} != 0.0: raise _refusal(_name{i}, {v}, 'is not finite')",
                    f"    {v} = _wrap_angle({v})",
                ]
            enc.append(f"    if not _lo{i} <= {v} <= _hi{i}: {v} = _saturate{i}({v})")  # NaN/inf raise there
            enc.append(
                f"    r{i} = round({v} / _scale{i})" if zero_offset else f"    r{i} = round(({v} - _offset{i}) / _scale{i})"
            )
            if not _rounds_inside_raw_range(lo):
                enc += [f"    if r{i} < _rawlo{i}: r{i} = _rawlo{i}", f"    elif r{i} > _rawhi{i}: r{i} = _rawhi{i}"]
        else:
            enc += [
                f"    if type({v}) is bool or not isinstance({v}, int) or not _lo{i} <= {v} <= _hi{i}:",
                f"        raise _refusal(_name{i}, {v}, 'must be an int in {int(lo.minimum)}..{int(lo.maximum)}')",
                f"    r{i} = int({v})",
            ]
        if lo.big_endian:
            big_parts.append(f"(r{i} & {lo.mask}) << {lo.shift}")
            raw = f"(big >> {lo.shift} & {lo.mask})"
        else:
            raw_pieces = []
            for j, (u, width) in enumerate(zip(words, widths)):
                first, last = max(lo.shift, 16 * j), min(lo.shift + lo.length, 16 * j + width)
                if first >= last:
                    continue
                bits = (1 << (last - first)) - 1
                at = first - 16 * j  # bit of the piece in word j; first - lo.shift: its bit in the signal
                pieces[j].append(_shifted(f"({_shifted(f'r{i}', lo.shift - first)} & {bits})", at))
                taken = _shifted(u, -at) if at + last - first == width else f"({_shifted(u, -at)} & {bits})"
                raw_pieces.append(_shifted(taken, first - lo.shift))
            raw = f"({' | '.join(raw_pieces)})"
        if lo.is_signed and not (top_signed and lo.shift + lo.length == 8 * length):
            sign = 1 << (lo.length - 1)
            raw = f"(({raw} ^ {sign}) - {sign})"  # two's complement sign extension
        if not lo.physical:
            outs.append(raw)
        else:
            outs.append(f"{raw} * _scale{i}" if zero_offset else f"{raw} * _scale{i} + _offset{i}")
    if motorola:
        little = " | ".join(_shifted(f"({' | '.join(p)})", 16 * j) for j, p in enumerate(pieces) if p)
        enc += [
            f"    little = {little} | int.from_bytes(({' | '.join(big_parts)}).to_bytes({length}, 'big'), 'little')",
            f"    {', '.join(words)}, = _unsigned_words(little.to_bytes({length}, 'little'))",
        ]
    else:
        enc += [f"    {u} = {' | '.join(p) or '0'}" for u, p in zip(words, pieces)]
    enc.append(f"    return _pack(u0 | (_K ^ {crc}), {', '.join(words[1:])})")
    values = (["    big = int.from_bytes(data, 'big')"] if motorola else []) + [f"    return ({', '.join(outs)},)"]
    dec = ["def decode_values(data):", unpack, *values]
    checked = ["def decode_checked(data):", unpack, f"    if {crc} != _K:", "        return None", *values]
    check = ["def crc_ok(data):", unpack, f"    return {crc} == _K"]
    return "\n".join(enc + [""] + dec + [""] + checked + [""] + check) + "\n", namespace


def _shifted(term: str, left: int) -> str:
    """``term`` shifted left by ``left`` bits (right for a negative count), as source text."""
    if left == 0:
        return term
    return f"({term} << {left})" if left > 0 else f"({term} >> {-left})"


def _rounds_inside_raw_range(lo: SignalLayout) -> bool:
    """True when every value saturated to [minimum, maximum] rounds to a raw value in range.

    Subtraction, division and ``round`` are monotonic, so the two range ends bound every result.
    """
    ends = [round((x - lo.offset) / lo.scale) for x in (lo.minimum, lo.maximum)]
    return lo.raw_min <= min(ends) and max(ends) <= lo.raw_max


def _saturate(message: str, name: str, minimum: float, maximum: float, value: float) -> float:
    """``value`` (outside [minimum, maximum] or NaN) saturated; non-finite values are refused."""
    if value - value != 0.0:  # NaN and +-inf
        raise _refusal(message, name, value, "is not finite")
    return minimum if value < minimum else maximum


def _as_real(message: str, name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise _refusal(message, name, value, "is not a real number")
    try:
        return float(value)
    except OverflowError:
        raise _refusal(message, name, value, "is not a finite float") from None


def _refusal(message: str, name: str, value: object, why: str) -> ProtocolError:
    return ProtocolError(f"{message}.{name}={value!r} {why}; refusing to encode it")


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
