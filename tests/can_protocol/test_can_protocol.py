"""CanProtocol: ids and base offset, sender counters, receiver rejections and counts, fuzzing, quantize."""

from __future__ import annotations

import math
import random

import can
import pytest

from can_protocol import (
    DBC_BASE_ID,
    MESSAGE_TYPES,
    CanProtocol,
    ControllerHeartbeat,
    ControllerState,
    Decoded,
    DriveFault,
    DriveState,
    DriveStatus,
    E2EStatus,
    EncoderFeedback,
    PoseMeasurement,
    ProtocolError,
    StopReason,
    TorqueCommand,
    p01_crc,
    quantize,
    unwrap_angle,
)

SAMPLES = {
    TorqueCommand: TorqueCommand(12.5, -0.0123),
    EncoderFeedback: EncoderFeedback(116.6667, 16.6667),
    PoseMeasurement: PoseMeasurement(-12.345, 200.001, -1.2),
    DriveStatus: DriveStatus(DriveState.ENABLED, DriveFault.CMD_TIMEOUT | DriveFault.TORQUE_LIMITED),
    ControllerHeartbeat: ControllerHeartbeat(ControllerState.SAFE_STOP, StopReason.FEEDBACK_TIMEOUT),
}


@pytest.fixture
def proto() -> CanProtocol:
    return CanProtocol()


def _frame(frame_id: int, data: bytes, dlc: int | None = None) -> can.Message:
    return can.Message(arbitration_id=frame_id, is_extended_id=False, data=data, dlc=len(data) if dlc is None else dlc)


def test_default_ids_are_the_dbc_ids(proto: CanProtocol) -> None:
    assert {t.__name__: proto.frame_id(t) for t in MESSAGE_TYPES} == {
        "TorqueCommand": 0x100,
        "EncoderFeedback": 0x101,
        "PoseMeasurement": 0x102,
        "DriveStatus": 0x108,
        "ControllerHeartbeat": 0x109,
    }


@pytest.mark.parametrize("base_id", [0x000, 0x240, 0x7F6])
def test_base_id_shifts_every_frame_id(base_id: int) -> None:
    proto = CanProtocol(base_id)
    default = CanProtocol()
    for t in MESSAGE_TYPES:
        assert proto.frame_id(t) == default.frame_id(t) - DBC_BASE_ID + base_id
        assert proto.frame_id(t) <= 0x7FF


@pytest.mark.parametrize("base_id", [-1, 0x7F7, 0x800, 1.5, True, "0x100"])
def test_base_id_must_keep_every_id_in_11_bits(base_id: object) -> None:
    with pytest.raises(ProtocolError, match=r"base_id=.* out of range 0\.\.0x7f6"):
        CanProtocol(base_id)  # type: ignore[arg-type]


def test_two_robots_on_one_bus_ignore_each_other() -> None:
    robot_a, robot_b = CanProtocol(0x100), CanProtocol(0x200)
    frame = robot_a.sender().encode(SAMPLES[TorqueCommand])
    assert robot_b.receiver().decode(frame) is None
    assert robot_a.receiver().decode(frame).value == quantize(SAMPLES[TorqueCommand])


def test_shifted_database_decodes_shifted_frames() -> None:
    proto = CanProtocol(0x300)
    frame = proto.sender().encode(SAMPLES[EncoderFeedback])
    decoded = proto.database().decode_message(frame.arbitration_id, bytes(frame.data))
    assert decoded["wheel_speed_right_radps"] == pytest.approx(116.6667)


@pytest.mark.parametrize("message_type", MESSAGE_TYPES, ids=lambda t: t.__name__)
def test_round_trip_through_sender_and_receiver(proto: CanProtocol, message_type: type) -> None:
    frame = proto.sender().encode(SAMPLES[message_type], timestamp=12.5)
    assert (frame.arbitration_id, frame.is_extended_id, frame.dlc, frame.timestamp) == (
        proto.frame_id(message_type),
        False,
        8,
        12.5,
    )
    decoded = proto.receiver().decode(frame)
    assert decoded == Decoded(quantize(SAMPLES[message_type]), E2EStatus.INITIAL, message_type)


def test_sender_counter_runs_0_to_14_per_message_type(proto: CanProtocol) -> None:
    tx = proto.sender()
    torque = [tx.encode(SAMPLES[TorqueCommand]).data[1] & 0x0F for _ in range(31)]
    pose = tx.encode(SAMPLES[PoseMeasurement]).data[1] & 0x0F
    assert torque == [*range(15), *range(15), 0]
    assert pose == 0


def test_refused_message_does_not_consume_a_counter(proto: CanProtocol) -> None:
    tx, rx = proto.sender(), proto.receiver(max_delta_counter=1)
    assert rx.decode(tx.encode(TorqueCommand(1.0, 1.0))).status is E2EStatus.INITIAL
    with pytest.raises(ProtocolError, match="tau_left_Nm=nan"):
        tx.encode(TorqueCommand(1.0, math.nan))
    assert rx.decode(tx.encode(TorqueCommand(2.0, 1.0))).status is E2EStatus.OK


def test_unknown_message_type_is_refused(proto: CanProtocol) -> None:
    with pytest.raises(ProtocolError, match="tuple is not a message"):
        proto.sender().encode((1.0, 2.0))  # type: ignore[arg-type]


def test_in_sequence_frames_are_ok_across_the_counter_wrap(proto: CanProtocol) -> None:
    tx, rx = proto.sender(), proto.receiver(max_delta_counter=1)
    statuses = [rx.decode(tx.encode(SAMPLES[EncoderFeedback])).status for _ in range(40)]
    assert statuses == [E2EStatus.INITIAL] + [E2EStatus.OK] * 39


def _sequence(proto: CanProtocol, n: int) -> list[can.Message]:
    tx = proto.sender()
    return [tx.encode(EncoderFeedback(float(i), -float(i))) for i in range(n)]


def _corrupt(frame: can.Message, byte: int) -> can.Message:
    data = bytearray(frame.data)
    data[byte] ^= 0x10
    return _frame(frame.arbitration_id, bytes(data))


@pytest.mark.parametrize(
    ("make_frame", "status"),
    [
        (lambda f: f[2], E2EStatus.OKSOMELOST),  # frame 1 lost: delta 2
        (lambda f: f[4], E2EStatus.OKSOMELOST),  # delta 4 = max
        (lambda f: f[5], E2EStatus.WRONGSEQUENCE),  # delta 5 > 4
        (lambda f: f[0], E2EStatus.REPEATED),
        (lambda f: _corrupt(f[1], 5), E2EStatus.WRONGCRC),  # payload bit flip
        (lambda f: _corrupt(f[1], 0), E2EStatus.WRONGCRC),  # CRC bit flip
        (lambda f: _frame(f[1].arbitration_id, bytes(f[1].data)[:7]), E2EStatus.WRONGDLC),
        (lambda f: _frame(f[1].arbitration_id, bytes(f[1].data) + b"\x00"), E2EStatus.WRONGDLC),
        (lambda f: _frame(f[1].arbitration_id, b""), E2EStatus.WRONGDLC),
    ],
    ids=["lost-1", "lost-3", "jump-5", "repeated", "payload-flip", "crc-flip", "dlc-7", "dlc-9", "dlc-0"],
)
def test_every_rejection_reason_is_reported_and_counted(proto: CanProtocol, make_frame, status: E2EStatus) -> None:
    frames = _sequence(proto, 8)
    rx = proto.receiver(max_delta_counter=4)
    assert rx.decode(frames[0]).status is E2EStatus.INITIAL
    decoded = rx.decode(make_frame(frames))
    assert decoded.status is status
    assert decoded.message_type is EncoderFeedback
    assert (decoded.value is not None) == status.accepted
    assert rx.counts == {E2EStatus.INITIAL: 1, status: 1}
    assert rx.counts_by_type[EncoderFeedback] == rx.counts
    assert sum(rx.counts_by_type[TorqueCommand].values()) == 0


@pytest.mark.parametrize(
    ("received", "lost"),
    [
        ((0, 1, 2), (0, 0, 0)),
        ((0, 2, 3), (0, 1, 0)),  # frame 1 lost, then in sequence again
        ((0, 4, 6), (0, 3, 1)),  # delta 4 = max, then delta 2
        ((0, 1, 6, 7), (0, 0, 0, 0)),  # delta 5 > max: WRONGSEQUENCE (loss unknown), resynchronised
    ],
    ids=["in-sequence", "lost-1", "lost-3-then-1", "jump-beyond-max"],
)
def test_decoded_lost_counts_the_frames_missing_before_this_one(
    proto: CanProtocol, received: tuple[int, ...], lost: tuple[int, ...]
) -> None:
    frames = _sequence(proto, 8)
    rx = proto.receiver(max_delta_counter=4)
    decoded = [rx.decode(frames[i]) for i in received]
    assert tuple(d.lost for d in decoded) == lost
    assert all(d.status is E2EStatus.OKSOMELOST for d in decoded if d.lost)


def test_frame_of_one_message_under_the_id_of_another_fails_the_crc(proto: CanProtocol) -> None:
    torque = proto.sender().encode(SAMPLES[TorqueCommand])
    forged = _frame(proto.frame_id(EncoderFeedback), bytes(torque.data))
    assert proto.receiver().decode(forged).status is E2EStatus.WRONGCRC


def test_counter_15_with_a_valid_crc_is_a_wrong_sequence(proto: CanProtocol) -> None:
    codec = proto.codec(TorqueCommand)
    rx = proto.receiver()
    rx.decode(_frame(proto.frame_id(TorqueCommand), codec.encode((0.0, 0.0), 14)))
    faulty = bytearray(codec.encode((0.0, 0.0), 0))  # what a faulty sender puts out: counter 15, its CRC right
    faulty[1] |= 0x0F
    faulty[0] = p01_crc(codec.data_id, bytes(faulty))
    decoded = rx.decode(_frame(proto.frame_id(TorqueCommand), bytes(faulty)))
    assert decoded == Decoded(None, E2EStatus.WRONGSEQUENCE, TorqueCommand)


def test_receiver_keeps_one_state_per_message_type(proto: CanProtocol) -> None:
    tx, rx = proto.sender(), proto.receiver(max_delta_counter=1)
    for _ in range(3):
        tx.encode(SAMPLES[TorqueCommand])  # torque counter moves on, never received
    for message_type in (EncoderFeedback, TorqueCommand, EncoderFeedback, TorqueCommand):
        rx.decode(tx.encode(SAMPLES[message_type]))
    assert rx.counts_by_type[EncoderFeedback] == {E2EStatus.INITIAL: 1, E2EStatus.OK: 1}
    assert rx.counts_by_type[TorqueCommand] == {E2EStatus.INITIAL: 1, E2EStatus.OK: 1}


def test_reset_accepts_a_restarted_sender(proto: CanProtocol) -> None:
    rx = proto.receiver()
    for frame in _sequence(proto, 6):
        rx.decode(frame)
    restarted = proto.sender().encode(SAMPLES[EncoderFeedback])  # counter 0 again
    rx.reset()
    assert rx.decode(restarted).status is E2EStatus.INITIAL


@pytest.mark.parametrize("max_delta", [0, 15])
def test_receiver_max_delta_counter_range(proto: CanProtocol, max_delta: int) -> None:
    with pytest.raises(ProtocolError, match="max_delta_counter"):
        proto.receiver(max_delta_counter=max_delta)


@pytest.mark.parametrize(
    "frame",
    [
        can.Message(arbitration_id=0x100, is_extended_id=True, data=bytes(8)),
        can.Message(arbitration_id=0x100, is_extended_id=False, is_remote_frame=True, dlc=8),
        can.Message(arbitration_id=0x100, is_extended_id=False, is_error_frame=True),
        can.Message(arbitration_id=0x103, is_extended_id=False, data=bytes(8)),
        can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(3)),
    ],
    ids=["extended", "remote", "error", "gap-id", "other-id"],
)
def test_frames_not_ours_are_ignored(proto: CanProtocol, frame: can.Message) -> None:
    rx = proto.receiver()
    assert rx.decode(frame) is None
    assert not rx.counts


def test_100000_random_frames_never_raise(proto: CanProtocol) -> None:
    rng = random.Random(20110501)
    rx = proto.receiver()
    ours = [proto.frame_id(t) for t in MESSAGE_TYPES]
    known = 0
    for _ in range(100_000):
        frame_id = rng.choice(ours) if rng.random() < 0.7 else rng.randrange(0x0F0, 0x120)
        dlc = rng.randrange(0, 9)
        frame = can.Message(arbitration_id=frame_id, is_extended_id=rng.random() < 0.05, dlc=dlc, data=rng.randbytes(dlc))
        decoded = rx.decode(frame)
        if decoded is not None:
            known += 1
            if decoded.value is not None:
                assert all(math.isfinite(v) for v in _fields_of(decoded.value))
    assert sum(rx.counts.values()) == known
    assert rx.counts[E2EStatus.WRONGDLC] > 0 and rx.counts[E2EStatus.WRONGCRC] > 0


def _fields_of(value: object) -> list[float]:
    return [getattr(value, name) for name in value.__slots__]


def test_random_valid_crc_frames_never_raise(proto: CanProtocol) -> None:
    # Random payloads with a correct CRC reach the sequence check and the value decoding.
    rng = random.Random(7)
    rx = proto.receiver()
    for _ in range(20_000):
        message_type = rng.choice(MESSAGE_TYPES)
        codec = proto.codec(message_type)
        data = bytearray(rng.randbytes(8))
        data[0] = 0
        data[0] = next(c for c in range(256) if codec.crc_ok(bytes([c]) + bytes(data[1:])))
        decoded = rx.decode(_frame(proto.frame_id(message_type), bytes(data)))
        assert decoded.status is not E2EStatus.WRONGCRC
        assert (decoded.value is not None) == decoded.status.accepted
    assert rx.counts[E2EStatus.WRONGSEQUENCE] > 0 and rx.counts[E2EStatus.REPEATED] > 0


def test_quantize_keeps_the_number_of_turns() -> None:
    theta = 10.0 * 7.3  # the paper's reference turns at 10 rad/s
    out = quantize(PoseMeasurement(1.0, 2.0, theta))
    assert out.theta_rad == pytest.approx(theta, abs=2e-4)
    assert quantize(TorqueCommand(5000.0, -1e-5)) == TorqueCommand(838.8607000000001, -0.0)


def test_quantize_refuses_what_the_sender_refuses() -> None:
    with pytest.raises(ProtocolError, match="not finite"):
        quantize(TorqueCommand(math.nan, 0.0))


@pytest.mark.parametrize(
    ("prev", "wrapped", "expected"),
    [
        (0.0, 0.1, 0.1),
        (3.1, -3.1, 2 * math.pi - 3.1),
        (-3.1, 3.1, 3.1 - 2 * math.pi),
        (20.0, 1.2, 1.2 + 6 * math.pi),
    ],
)
def test_unwrap_angle(prev: float, wrapped: float, expected: float) -> None:
    assert unwrap_angle(prev, wrapped) == pytest.approx(expected)
