"""The fast codec against cantools (the DBC is the truth), range ends, saturation, refusals."""

from __future__ import annotations

import dataclasses
import itertools
import math
import re

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from can_protocol import (
    MESSAGE_TYPES,
    CanProtocol,
    ControllerState,
    DriveFault,
    DriveState,
    MessageCodec,
    PoseMeasurement,
    ProtocolError,
    StopReason,
    TorqueCommand,
    load_database,
    p01_crc,
    wrap_angle,
)

PROTO = CanProtocol()
DB = load_database()


def _dbc_message(message_type: type) -> cantools.database.can.Message:
    return DB.get_message_by_name(message_type.__name__)


def _expected_on_wire(signal: cantools.database.can.Signal, value: float | int) -> float | int:
    """What the DBC says a sender puts on the bus for ``value``: wrapped angle, saturated."""
    if signal.dbc.attributes.get("AngleWrap") is not None and signal.dbc.attributes["AngleWrap"].value:
        value = wrap_angle(value)
    return min(max(value, signal.minimum), signal.maximum)


def _cantools_frame(message: cantools.database.can.Message, values: dict, counter: int, data_id: int) -> bytes:
    """cantools' strict encode of the signals, with the E2E P01 CRC put in byte 0."""
    wire = {name: _expected_on_wire(message.get_signal_by_name(name), v) for name, v in values.items()}
    raw = bytearray(message.encode({"crc": 0, "counter": counter, **wire}, strict=True))
    raw[0] = p01_crc(data_id, bytes(raw))
    return bytes(raw)


def _value_strategy(signal: cantools.database.can.Signal) -> st.SearchStrategy:
    if signal.scale == 1 and signal.offset == 0:
        return st.integers(int(signal.minimum), int(signal.maximum))
    span = max(abs(signal.minimum), abs(signal.maximum))
    edges = st.sampled_from([signal.minimum, signal.maximum, 0.0, signal.scale, -signal.scale, signal.scale / 2])
    inside = st.floats(signal.minimum, signal.maximum)
    beyond = st.floats(-3 * span, 3 * span)
    return st.one_of(edges, inside, beyond, st.floats(allow_nan=False, allow_infinity=False))


def _message_values(message_type: type) -> st.SearchStrategy[dict]:
    message = _dbc_message(message_type)
    fields = [f.name for f in dataclasses.fields(message_type)]
    return st.fixed_dictionaries({f: _value_strategy(message.get_signal_by_name(f)) for f in fields})


@pytest.mark.parametrize("message_type", MESSAGE_TYPES, ids=lambda t: t.__name__)
@settings(max_examples=300, deadline=None)
@given(data=st.data(), counter=st.integers(0, 14))
def test_encode_is_bit_exact_with_cantools_strict(message_type: type, data: st.DataObject, counter: int) -> None:
    values = data.draw(_message_values(message_type))
    codec = PROTO.codec(message_type)
    fast = codec.encode(tuple(values[f] for f in codec.fields), counter)
    assert fast == _cantools_frame(_dbc_message(message_type), values, counter, codec.data_id)


@pytest.mark.parametrize("message_type", MESSAGE_TYPES, ids=lambda t: t.__name__)
@settings(max_examples=300, deadline=None)
@given(payload=st.binary(min_size=8, max_size=8))
def test_decode_is_bit_exact_with_cantools(message_type: type, payload: bytes) -> None:
    codec = PROTO.codec(message_type)
    reference = _dbc_message(message_type).decode(payload, decode_choices=False, scaling=True)
    fast = codec.decode_values(payload)
    assert fast == tuple(reference[f] for f in codec.fields)
    assert [type(v) for v in fast] == [type(reference[f]) for f in codec.fields]


def _physical_signals() -> list[tuple[type, cantools.database.can.Signal]]:
    return [
        (t, s)
        for t in MESSAGE_TYPES
        for s in _dbc_message(t).signals
        if s.name not in ("crc", "counter") and not (s.scale == 1 and s.offset == 0)
    ]


PHYSICAL = _physical_signals()


def _error(signal: cantools.database.can.Signal, decoded: float, value: float) -> float:
    """|decoded - value|, modulo 2 pi for a wrapped angle."""
    if signal.dbc.attributes.get("AngleWrap"):
        return abs(math.remainder(decoded - value, 2 * math.pi))
    return abs(decoded - value)


def _round_trip(message_type: type, field: str, value: float) -> float:
    codec = PROTO.codec(message_type)
    values = tuple(value if f == field else 0.0 for f in codec.fields)
    return codec.decode_values(codec.encode(values, 0))[codec.fields.index(field)]


@pytest.mark.parametrize(("message_type", "signal"), PHYSICAL, ids=lambda x: getattr(x, "name", getattr(x, "__name__", "")))
@pytest.mark.parametrize("where", ["minimum", "maximum", "zero", "+1 lsb", "-1 lsb"])
def test_round_trip_at_range_ends(message_type: type, signal: cantools.database.can.Signal, where: str) -> None:
    value = {
        "minimum": signal.minimum,
        "maximum": signal.maximum,
        "zero": 0.0,
        "+1 lsb": signal.scale,
        "-1 lsb": -signal.scale,
    }[where]
    error = _error(signal, _round_trip(message_type, signal.name, value), value)
    if signal.dbc.attributes.get("AngleWrap"):
        # The limits +-3.1416 lie beyond +-pi: the angle is wrapped first, then rounded.
        assert error <= signal.scale / 2
    else:
        assert error <= 1e-9 * max(1.0, abs(value))


@pytest.mark.parametrize(("message_type", "signal"), PHYSICAL, ids=lambda x: getattr(x, "name", getattr(x, "__name__", "")))
@settings(max_examples=50, deadline=None)
@given(fraction=st.floats(-1.0, 1.0))
def test_quantization_error_is_at_most_half_a_step(message_type: type, signal, fraction: float) -> None:
    value = fraction * min(abs(signal.minimum), abs(signal.maximum))
    assert _error(signal, _round_trip(message_type, signal.name, value), value) <= signal.scale / 2 + 1e-12


@pytest.mark.parametrize(
    ("message_type", "signal"),
    [(t, s) for t, s in PHYSICAL if not s.dbc.attributes.get("AngleWrap")],
    ids=lambda x: getattr(x, "name", getattr(x, "__name__", "")),
)
@pytest.mark.parametrize("factor", [1.0001, 2.0, 1e6, 1e300])
def test_out_of_range_saturates_never_wraps(message_type: type, signal, factor: float) -> None:
    assert _round_trip(message_type, signal.name, factor * signal.maximum) == pytest.approx(signal.maximum)
    assert _round_trip(message_type, signal.name, factor * signal.minimum) == pytest.approx(signal.minimum)


@pytest.mark.parametrize("turns", [-3, -1, 0, 1, 7])
@pytest.mark.parametrize("theta", [0.0, 1.0, -2.5, math.pi - 1e-4, -math.pi])
def test_heading_is_sent_modulo_two_pi(theta: float, turns: int) -> None:
    sent = _round_trip(PoseMeasurement, "theta_rad", theta + turns * 2 * math.pi)
    assert -math.pi - 2e-4 <= sent <= math.pi + 2e-4
    assert math.remainder(sent - theta, 2 * math.pi) == pytest.approx(0.0, abs=2.1e-4)


@pytest.mark.parametrize("message_type", [t for t in MESSAGE_TYPES if t is not TorqueCommand], ids=lambda t: t.__name__)
def test_other_messages_refuse_nan_and_invalid_discrete_values(message_type: type) -> None:
    codec = PROTO.codec(message_type)
    physical = [lo for lo in codec.layouts if lo.physical]
    discrete = [lo for lo in codec.layouts if not lo.physical]
    for bad_layout, bad in itertools.chain(
        ((lo, math.nan) for lo in physical), ((lo, -1) for lo in discrete), ((lo, 1.5) for lo in discrete)
    ):
        values = tuple(bad if lo is bad_layout else (0.0 if lo.physical else 0) for lo in codec.layouts)
        with pytest.raises(ProtocolError, match=re.escape(f"{codec.name}.{bad_layout.name}=")):
            codec.encode(values, 0)


@pytest.mark.parametrize("counter", [15, 16, -1, 1.0, True, None])
@pytest.mark.parametrize("message_type", MESSAGE_TYPES, ids=lambda t: t.__name__)
def test_encode_refuses_a_counter_outside_the_alive_counters_range(message_type: type, counter: object) -> None:
    """0..14 only: 15 is never sent (SWS_E2E_00075), 16 would spill into the next signal's bits
    with a valid CRC."""
    codec = PROTO.codec(message_type)
    values = tuple(0.0 if lo.physical else 0 for lo in codec.layouts)
    with pytest.raises(ProtocolError, match=re.escape(f"{codec.name}.counter=")):
        codec.encode(values, counter)  # type: ignore[arg-type]


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, "1.0", None, True, 10**400])
@pytest.mark.parametrize("position", [0, 1])
def test_torque_command_refuses_non_finite_and_non_numbers(bad: object, position: int) -> None:
    codec = PROTO.codec(TorqueCommand)
    values = (bad, 0.0) if position == 0 else (0.0, bad)
    with pytest.raises(ProtocolError, match=codec.fields[position]):
        codec.encode(values, 0)


@pytest.mark.parametrize(
    ("message_name", "signal", "enum_type"),
    [
        ("DriveStatus", "state", DriveState),
        ("ControllerHeartbeat", "state", ControllerState),
        ("ControllerHeartbeat", "reason", StopReason),
    ],
)
def test_enumerations_equal_the_dbc_value_tables(message_name: str, signal: str, enum_type: type) -> None:
    choices = DB.get_message_by_name(message_name).get_signal_by_name(signal).choices
    assert {int(k): str(v) for k, v in choices.items()} == {m.value: m.name for m in enum_type}


def test_fault_flags_equal_the_dbc_comment() -> None:
    comment = DB.get_message_by_name("DriveStatus").get_signal_by_name("fault_flags").comment
    documented = {int(bit): name for bit, name in re.findall(r"bit(\d+) (\w+)", comment)}
    assert documented == {flag.value.bit_length() - 1: flag.name for flag in DriveFault}


def test_data_ids_make_distinct_crc_seeds() -> None:
    # Distinct seeds guarantee that a frame of one message fails the CRC of every other one.
    seeds = {PROTO.codec(t)._seed for t in MESSAGE_TYPES}
    assert len(seeds) == len(MESSAGE_TYPES)


BIG_ENDIAN_DBC = """VERSION ""
BU_: A
BO_ 512 Mixed: 8 A
 SG_ crc : 0|8@1+ (1,0) [0|255] "" A
 SG_ counter : 8|4@1+ (1,0) [0|14] "" A
 SG_ speed : 23|16@0- (0.01,-5) [-300|300] "m/s" A
 SG_ level : 39|10@0+ (0.5,0) [0|511.5] "" A
 SG_ mode : 45|3@0+ (1,0) [0|7] "" A
 SG_ tail : 52|12@1- (0.25,0) [-512|511.75] "" A
BA_DEF_ BO_ "E2E_DataID" INT 0 65535;
BA_DEF_DEF_ "E2E_DataID" 0;
BA_ "E2E_DataID" BO_ 512 777;
"""
MIXED = cantools.database.load_string(BIG_ENDIAN_DBC, database_format="dbc").get_message_by_name("Mixed")
MIXED_FIELDS = ("speed", "level", "mode", "tail")
MIXED_CODEC = MessageCodec(MIXED, MIXED_FIELDS)


SHORT_DBC = """VERSION ""
BU_: A
BO_ 513 Short: 5 A
 SG_ crc : 0|8@1+ (1,0) [0|255] "" A
 SG_ counter : 8|4@1+ (1,0) [0|14] "" A
 SG_ flag : 12|1@1+ (1,0) [0|1] "" A
 SG_ angle : 13|27@1- (1e-06,0) [-60|60] "" A
BA_DEF_ BO_ "E2E_DataID" INT 0 65535;
BA_DEF_DEF_ "E2E_DataID" 0;
BA_ "E2E_DataID" BO_ 513 4242;
"""
SHORT = cantools.database.load_string(SHORT_DBC, database_format="dbc").get_message_by_name("Short")
SHORT_FIELDS = ("flag", "angle")
SHORT_CODEC = MessageCodec(SHORT, SHORT_FIELDS)

# Motorola and offset signals (Mixed); a 5-byte frame whose last 16-bit codec word is a single byte
# and whose signal spans three words (Short).
SYNTHETIC = [(MIXED, MIXED_FIELDS, MIXED_CODEC, 777), (SHORT, SHORT_FIELDS, SHORT_CODEC, 4242)]


@pytest.mark.parametrize(("message", "fields", "codec", "data_id"), SYNTHETIC, ids=["motorola-offset", "odd-length"])
@settings(max_examples=300, deadline=None)
@given(data=st.data(), counter=st.integers(0, 14))
def test_synthetic_layouts_are_bit_exact_with_cantools(
    message, fields: tuple[str, ...], codec: MessageCodec, data_id: int, data, counter: int
) -> None:
    values = data.draw(st.fixed_dictionaries({f: _value_strategy(message.get_signal_by_name(f)) for f in fields}))
    payload = data.draw(st.binary(min_size=message.length, max_size=message.length))
    assert codec.encode(tuple(values[f] for f in fields), counter) == _cantools_frame(message, values, counter, data_id)
    reference = message.decode(payload, decode_choices=False)
    assert codec.decode_values(payload) == tuple(reference[f] for f in fields)


CODECS = [PROTO.codec(t) for t in MESSAGE_TYPES] + [MIXED_CODEC, SHORT_CODEC]


@pytest.mark.parametrize("codec", CODECS, ids=lambda c: c.name)
@settings(max_examples=200, deadline=None)
@given(data=st.data(), crc_right=st.booleans())
def test_checked_decode_is_the_crc_check_then_the_decode(codec: MessageCodec, data: st.DataObject, crc_right: bool) -> None:
    payload = data.draw(st.binary(min_size=codec.length, max_size=codec.length))
    if crc_right:
        payload = bytes([p01_crc(codec.data_id, payload)]) + payload[1:]
    crc_ok = payload[0] == p01_crc(codec.data_id, payload)
    assert codec.crc_ok(payload) is crc_ok
    assert codec.decode_checked(payload) == (codec.decode_values(payload) if crc_ok else None)


@pytest.mark.parametrize(
    ("signal_lines", "match"),
    [
        (' SG_ counter : 8|4@1+ (1,0) [0|14] "" A\n SG_ x : 16|8@1+ (0.5,0) [0|100] "" A\n', "crc"),
        (' SG_ crc : 0|8@1+ (1,0) [0|255] "" A\n SG_ x : 16|8@1+ (0.5,0) [0|100] "" A\n', "counter"),
        (
            ' SG_ crc : 0|8@1+ (1,0) [0|255] "" A\n SG_ counter : 12|4@1+ (1,0) [0|14] "" A\n'
            ' SG_ x : 16|8@1+ (0.5,0) [0|100] "" A\n',
            "counter",
        ),
        (
            ' SG_ crc : 0|8@1+ (1,0) [0|255] "" A\n SG_ counter : 8|4@1+ (1,0) [0|14] "" A\n'
            ' SG_ y : 16|8@1+ (0.5,0) [0|100] "" A\n',
            "differ from the fields",
        ),
    ],
)
def test_codec_refuses_a_dbc_without_the_variant_1a_layout(signal_lines: str, match: str) -> None:
    text = BIG_ENDIAN_DBC.split(" SG_")[0] + signal_lines + BIG_ENDIAN_DBC[BIG_ENDIAN_DBC.index("BA_DEF_") :]
    message = cantools.database.load_string(text, database_format="dbc").get_message_by_name("Mixed")
    with pytest.raises(ValueError, match=match):
        MessageCodec(message, ("x",))
