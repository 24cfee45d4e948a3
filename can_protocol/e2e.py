"""AUTOSAR E2E profile 1 (variant 1A): CRC-8/SAE-J1850 chaining, alive counter and the receiver check.

References (AUTOSAR Classic Platform, "Specification of SW-C End-to-End Communication Protection
Library", SWS E2ELibrary, and "Specification of CRC Routines", SWS CRCLibrary):

- ``Crc_CalculateCRC8`` is CRC-8/SAE-J1850: polynomial 0x1D, start value 0xFF, final XOR 0xFF,
  check value 0x4B over ``b"123456789"``. Called with ``IsFirstCall = FALSE`` its start value is
  the result of the previous call, so calls chain.
- Profile 1 builds its CRC by chaining that routine over the data ID (mode ``E2E_P01_DATAID_BOTH``:
  low byte, then high byte, with start value 0xFF and ``IsFirstCall = FALSE``), then over every data
  byte except the CRC byte, and XORs the result with 0xFF (SWS_E2E_00070, SWS_E2E_00082,
  SWS_E2E_00083, SWS_E2E_00163). The net effect is a 0x1D CRC register started at 0x00 with no
  final XOR; the chaining keeps the result identical to every conforming implementation.
- Variant 1A (SWS_E2E_00227): CRC in byte 0, alive counter in the low nibble of byte 1, data ID
  mode BOTH.
- The alive counter runs 0..14: the sender increments it modulo 15, so 14 wraps to 0 and the
  value 15 (0xF) is never sent (SWS_E2E_00075). A received 15 can only come from a faulty sender.
- Receiver (E2E_P01Check, SWS_E2E_00196): delta = (received - last valid) mod 15;
  delta 0 -> REPEATED, 1 -> OK, 2..MaxDeltaCounter -> OKSOMELOST, larger -> WRONGSEQUENCE; the
  first frame after initialisation is INITIAL (its counter cannot be checked). On WRONGSEQUENCE
  the receiver re-synchronises on the received counter (SWS_E2E_00196 with SyncCounterInit > 0),
  without the SYNC confirmation period: the next in-sequence frame is OK again.
"""

from __future__ import annotations

import enum
import functools
from collections.abc import Iterable

CRC8_POLY = 0x1D
CRC8_START_VALUE = 0xFF
CRC8_XOR_VALUE = 0xFF
COUNTER_MODULO = 15
"""The profile 1 alive counter takes the values 0..14 (SWS_E2E_00075); 15 is never used."""
MAX_DELTA_COUNTER_LIMIT = COUNTER_MODULO - 1


def _crc8_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        reg = byte
        for _ in range(8):
            reg = ((reg << 1) ^ poly) & 0xFF if reg & 0x80 else (reg << 1) & 0xFF
        table.append(reg)
    return tuple(table)


CRC8_TABLE = _crc8_table(CRC8_POLY)
"""Register update table of the 0x1D polynomial: next = CRC8_TABLE[register ^ byte]."""


def crc8_register(data: Iterable[int], register: int) -> int:
    """Run the raw 0x1D CRC register over ``data`` from ``register`` (no start value, no final XOR)."""
    table = CRC8_TABLE
    for byte in data:
        register = table[register ^ byte]
    return register


def crc8_sae_j1850(data: bytes, start_value: int = CRC8_START_VALUE, is_first_call: bool = True) -> int:
    """AUTOSAR ``Crc_CalculateCRC8``: CRC-8/SAE-J1850 (poly 0x1D, start 0xFF, final XOR 0xFF).

    With ``is_first_call=False`` ``start_value`` is the result of a previous call and the
    computation continues from it, so ``crc8(a + b) == crc8(b, crc8(a), False)``.
    """
    register = CRC8_START_VALUE if is_first_call else (start_value ^ CRC8_XOR_VALUE)
    return crc8_register(data, register) ^ CRC8_XOR_VALUE


def p01_crc(data_id: int, data: bytes) -> int:
    """Profile 1 CRC of ``data`` (the whole frame; byte 0 is the CRC and is skipped), mode BOTH.

    Spelled out as the chained ``Crc_CalculateCRC8`` calls of the specification; the codec's hot
    path uses the equivalent precomputed :func:`p01_seed` instead.
    """
    if not 0 <= data_id <= 0xFFFF:
        raise ValueError(f"data_id={data_id!r} out of range 0..0xFFFF")
    crc = crc8_sae_j1850(bytes([data_id & 0xFF]), CRC8_XOR_VALUE, is_first_call=False)
    crc = crc8_sae_j1850(bytes([data_id >> 8]), crc, is_first_call=False)
    crc = crc8_sae_j1850(data[1:], crc, is_first_call=False)
    return crc ^ CRC8_XOR_VALUE


def p01_seed(data_id: int) -> int:
    """CRC register after the data ID bytes (mode BOTH): ``p01_crc`` = register run over data[1:] from it."""
    return crc8_register((data_id & 0xFF, data_id >> 8), 0x00)


def p01_check_constant(data_id: int, length: int) -> int:
    """K of :func:`p01_word_tables` for ``data_id`` and ``length``-byte frames: the register after
    the data ID and ``length - 1`` zero bytes, i.e. the CRC of an all-zero frame body."""
    return crc8_register(bytes(length - 1), p01_seed(data_id))


@functools.cache
def p01_word_tables(length: int) -> tuple[tuple[int, ...], ...]:
    """Per-position tables of the profile 1 check of a ``length``-byte frame, 16 bits at a time.

    The CRC register is linear over GF(2) in its start value and its data (one step,
    ``CRC8_TABLE[register ^ byte]``, is: the table of a linear shift register is linear), so the
    register run over data[1:] from the data-ID seed is the XOR of the register run over zeros from
    the seed (:func:`p01_check_constant`) and of one term per data byte, that byte's own
    contribution with zeros elsewhere. Grouping the frame's bytes into little-endian 16-bit words
    w_j = f[2j] | f[2j+1] << 8 (an odd last byte is a word of its own) and letting byte 0, the CRC,
    contribute itself:

        f[0] ^ crc8_register(f[1:], seed) == K ^ tables[0][w_0] ^ tables[1][w_1] ^ ...

    So a frame's CRC is right iff the XOR of the looked-up words equals K, and the CRC of a frame
    whose byte 0 is zero is K ^ that XOR: ceil(length / 2) lookups without a data-dependent chain
    instead of length - 1 chained steps. Tuples of small ints (the fastest subscript in CPython);
    a 16-bit table is 64 Ki entries (512 KiB of references), built once per frame length.
    """
    if not 2 <= length <= 8:
        raise ValueError(f"length={length!r} out of range 2..8 bytes")
    per_byte = [tuple(range(256))]  # byte 0 (the CRC) enters the check as itself
    for position in range(1, length):
        zeros_before, zeros_after = bytes(position - 1), bytes(length - 1 - position)
        per_byte.append(tuple(crc8_register(zeros_before + bytes((b,)) + zeros_after, 0x00) for b in range(256)))
    tables = []
    for j in range(0, length, 2):
        low = per_byte[j]
        if j + 1 == length:
            tables.append(low)
        else:
            tables.append(tuple([high ^ lo for high in per_byte[j + 1] for lo in low]))
    return tuple(tables)


def p01_word_format(length: int) -> str:
    """The :mod:`struct` format splitting a ``length``-byte frame into the words of :func:`p01_word_tables`."""
    return "<" + "H" * (length // 2) + "B" * (length % 2)


def next_counter(counter: int) -> int:
    """The alive counter after ``counter``: 0, 1, ..., 14, 0, ... (modulo 15, SWS_E2E_00075)."""
    return (counter + 1) % COUNTER_MODULO


class E2EStatus(enum.Enum):
    """Result of checking one received frame (E2E_P01CheckStatusType names, plus WRONGDLC)."""

    OK = "OK"
    """CRC correct, counter = last + 1."""
    INITIAL = "INITIAL"
    """CRC correct, first frame since the receiver was created or reset: accepted, counter unchecked."""
    OKSOMELOST = "OKSOMELOST"
    """CRC correct, 1 < counter jump <= max_delta_counter: accepted, some frames were lost."""
    REPEATED = "REPEATED"
    """CRC correct, same counter as the last accepted frame: rejected (no new data)."""
    WRONGSEQUENCE = "WRONGSEQUENCE"
    """CRC correct, counter jump > max_delta_counter or counter 15: rejected, receiver re-synchronised."""
    WRONGCRC = "WRONGCRC"
    """CRC mismatch (corruption or a frame of another message/data ID): rejected, state unchanged."""
    WRONGDLC = "WRONGDLC"
    """Payload length differs from the DBC length: rejected before any other check."""
    WRONGTIME = "WRONGTIME"
    """Accepted by the E2E check but revoked by the receiver's user: received too early for the
    counter jump it carries (receive-time plausibility, a replay); the check state is rolled back."""

    # Members are singletons compared by identity, so identity hashing is consistent with
    # equality; it is a C slot, where Enum's default hashes the name in Python code (the
    # receivers count every frame in Counters keyed by status).
    __hash__ = object.__hash__

    @property
    def accepted(self) -> bool:
        """True when the frame's value may be used (OK, INITIAL, OKSOMELOST)."""
        return self in ACCEPTED_STATUSES


ACCEPTED_STATUSES = frozenset({E2EStatus.OK, E2EStatus.INITIAL, E2EStatus.OKSOMELOST})
"""The statuses whose frame value may be used (:attr:`E2EStatus.accepted`)."""


class P01Checker:
    """Receiver state of one data ID (E2E_P01CheckStateType, event-driven: one call per frame)."""

    __slots__ = ("_before", "last_valid_counter", "lost_data", "max_delta_counter", "wait_for_first_data")

    def __init__(self, max_delta_counter: int) -> None:
        if not 1 <= max_delta_counter <= MAX_DELTA_COUNTER_LIMIT:
            raise ValueError(f"max_delta_counter={max_delta_counter!r} out of range 1..{MAX_DELTA_COUNTER_LIMIT}")
        self.max_delta_counter = max_delta_counter
        self.last_valid_counter = 0
        self.wait_for_first_data = True
        self.lost_data = 0
        """Frames lost just before the last accepted frame, 0 unless it was OKSOMELOST
        (E2E_P01CheckStateType.LostData)."""
        self._before = (0, True, 0)

    def reset(self) -> None:
        """Back to the initial state: the next frame with a correct CRC is INITIAL."""
        self.last_valid_counter = 0
        self.wait_for_first_data = True
        self.lost_data = 0

    def undo(self) -> None:
        """Back to the state before the last ``check_counter`` (a frame its user refused after all)."""
        self.last_valid_counter, self.wait_for_first_data, self.lost_data = self._before

    def check_counter(self, counter: int) -> E2EStatus:
        """Sequence check of a frame whose CRC was correct; updates the state."""
        if counter >= COUNTER_MODULO:
            return E2EStatus.WRONGSEQUENCE
        self._before = (self.last_valid_counter, self.wait_for_first_data, self.lost_data)
        if self.wait_for_first_data:
            self.wait_for_first_data = False
            self.last_valid_counter = counter
            return E2EStatus.INITIAL
        delta = (counter - self.last_valid_counter) % COUNTER_MODULO
        if delta == 0:
            return E2EStatus.REPEATED
        self.last_valid_counter = counter
        if delta == 1:
            self.lost_data = 0
            return E2EStatus.OK
        if delta <= self.max_delta_counter:
            self.lost_data = delta - 1
            return E2EStatus.OKSOMELOST
        return E2EStatus.WRONGSEQUENCE
