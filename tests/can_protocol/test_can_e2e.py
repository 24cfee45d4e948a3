"""AUTOSAR E2E profile 1: CRC vectors, counter wrap and the receiver's sequence check."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from can_protocol.e2e import (
    COUNTER_MODULO,
    E2EStatus,
    P01Checker,
    crc8_register,
    crc8_sae_j1850,
    next_counter,
    p01_check_constant,
    p01_crc,
    p01_seed,
    p01_word_format,
    p01_word_tables,
)


@pytest.mark.parametrize(
    ("data", "crc"),
    [
        (b"123456789", 0x4B),  # catalogue check value of CRC-8/SAE-J1850
        (b"\x00\xc0\xdf\xac\xaa\x07\x40", 0x6C),  # SAE J1850 CAN example (elektronik-keller.de, checked with reveng)
    ],
)
def test_crc8_sae_j1850_vectors(data: bytes, crc: int) -> None:
    assert crc8_sae_j1850(data) == crc


@given(st.binary(max_size=16), st.binary(max_size=16))
def test_crc8_chains_like_crc_calculatecrc8(a: bytes, b: bytes) -> None:
    assert crc8_sae_j1850(b, crc8_sae_j1850(a), is_first_call=False) == crc8_sae_j1850(a + b)


@pytest.mark.parametrize(
    ("frame", "crc"),
    [
        # E2E P01 variant 1A, data ID 0x123, mode BOTH, 8-byte frame: test vectors of the autosar-e2e
        # package (zariiii9003/autosar-e2e, test/test_p01.py), an independent implementation.
        (b"\x00\x00\x00\x00\x00\x00\x00\x00", 0xCC),
        (b"\x00\x01\x00\x00\x00\x00\x00\x00", 0x91),
    ],
)
def test_p01_crc_matches_independent_vectors(frame: bytes, crc: int) -> None:
    assert p01_crc(0x123, frame) == crc


@given(st.integers(0, 0xFFFF), st.binary(min_size=2, max_size=8))
def test_p01_seed_shortcut_equals_the_specified_chaining(data_id: int, frame: bytes) -> None:
    assert crc8_register(frame[1:], p01_seed(data_id)) == p01_crc(data_id, frame)


@given(st.integers(0, 0xFFFF), st.binary(min_size=2, max_size=8))
def test_p01_word_tables_equal_the_specified_chaining(data_id: int, frame: bytes) -> None:
    # The codec's CRC: XOR of one lookup per 16-bit word (linearity over GF(2)), no chained steps.
    check = p01_check_constant(data_id, len(frame))
    for table, word in zip(p01_word_tables(len(frame)), struct.unpack(p01_word_format(len(frame)), frame), strict=True):
        check ^= table[word]
    assert check == frame[0] ^ p01_crc(data_id, frame)


@pytest.mark.parametrize("length", [1, 9])
def test_p01_word_tables_refuse_lengths_beyond_classic_can(length: int) -> None:
    with pytest.raises(ValueError, match="length"):
        p01_word_tables(length)


def test_p01_crc_rejects_data_id_beyond_16_bits() -> None:
    with pytest.raises(ValueError, match="data_id"):
        p01_crc(0x10000, bytes(8))


def test_counter_runs_0_to_14_and_wraps_to_0() -> None:
    # SWS_E2E_00075: profile 1 counter modulo 15, 0xF never sent.
    sequence = [0]
    for _ in range(30):
        sequence.append(next_counter(sequence[-1]))
    assert sequence[:16] == [*range(15), 0]
    assert 15 not in sequence
    assert next_counter(14) == 0


def _checker_after(first: int, max_delta: int = 3) -> P01Checker:
    checker = P01Checker(max_delta)
    assert checker.check_counter(first) is E2EStatus.INITIAL
    return checker


@pytest.mark.parametrize(
    ("last", "received", "status"),
    [
        (4, 5, E2EStatus.OK),
        (14, 0, E2EStatus.OK),  # wrap 14 -> 0 is delta 1
        (4, 4, E2EStatus.REPEATED),
        (4, 6, E2EStatus.OKSOMELOST),
        (4, 7, E2EStatus.OKSOMELOST),  # delta 3 = max_delta_counter
        (13, 1, E2EStatus.OKSOMELOST),  # delta 3 across the wrap
        (4, 8, E2EStatus.WRONGSEQUENCE),  # delta 4 > 3
        (4, 3, E2EStatus.WRONGSEQUENCE),  # going back one is delta 14
        (4, 15, E2EStatus.WRONGSEQUENCE),  # 15 is not a profile 1 counter value
    ],
)
def test_sequence_check(last: int, received: int, status: E2EStatus) -> None:
    assert _checker_after(last).check_counter(received) is status


def test_oksomelost_reports_lost_frames() -> None:
    checker = _checker_after(4)
    checker.check_counter(7)
    assert checker.lost_data == 2


def test_repeated_frame_does_not_move_the_state() -> None:
    checker = _checker_after(4)
    assert checker.check_counter(4) is E2EStatus.REPEATED
    assert checker.check_counter(5) is E2EStatus.OK


def test_wrong_sequence_resynchronises_on_the_received_counter() -> None:
    checker = _checker_after(4)
    assert checker.check_counter(10) is E2EStatus.WRONGSEQUENCE
    assert checker.check_counter(11) is E2EStatus.OK


def test_counter_15_does_not_resynchronise() -> None:
    checker = _checker_after(4)
    assert checker.check_counter(15) is E2EStatus.WRONGSEQUENCE
    assert checker.check_counter(5) is E2EStatus.OK


def test_reset_makes_the_next_frame_initial() -> None:
    checker = _checker_after(4)
    checker.reset()
    assert checker.check_counter(9) is E2EStatus.INITIAL


@pytest.mark.parametrize("max_delta", [0, COUNTER_MODULO, -1])
def test_max_delta_counter_range(max_delta: int) -> None:
    with pytest.raises(ValueError, match=r"max_delta_counter=.* 1\.\.14"):
        P01Checker(max_delta)


def test_accepted_statuses() -> None:
    assert {s for s in E2EStatus if s.accepted} == {E2EStatus.OK, E2EStatus.INITIAL, E2EStatus.OKSOMELOST}
