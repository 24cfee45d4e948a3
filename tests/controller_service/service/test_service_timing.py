"""Receive-time arithmetic of the encoder feedback (controller_service.service.timing)."""

from __future__ import annotations

import pytest

from can_protocol.e2e import COUNTER_MODULO
from controller_service.service.timing import (
    EARLY_AGREEMENT,
    LATE_AGREEMENT,
    StreamPeriod,
    counter_agreeing_with_place,
    periods_matching_counter,
)


@pytest.mark.parametrize(
    ("estimate", "residue", "periods"),
    [
        (7, 7, 7),  # the place agrees with the counter
        (8, 7, 7),  # a frame late by most of a period: its place one too many
        (6, 7, 7),  # a phase estimated from delayed frames: one too few
        (17, 1, 16),  # a silence that wrapped the counter: 16 reads as 1
        (31, 1, 31),
        (14, 0, 15),  # 15 reads as 0
        (3, 11, -4),  # the nearest, even below zero: the caller bounds it
    ],
)
def test_the_counter_gives_the_periods_modulo_15_and_the_place_the_turns(estimate: int, residue: int, periods: int) -> None:
    assert periods_matching_counter(estimate, residue, COUNTER_MODULO) == periods


def test_the_result_has_the_counters_residue_within_half_its_range() -> None:
    for estimate in range(-20, 40):
        for residue in range(COUNTER_MODULO):
            periods = periods_matching_counter(estimate, residue, COUNTER_MODULO)
            assert periods % COUNTER_MODULO == residue and abs(periods - estimate) <= COUNTER_MODULO // 2, (estimate, residue)


@pytest.mark.parametrize(
    ("place", "residue", "periods"),
    [
        (8, 7, 7),  # late by most of a period: the counter corrects the place
        (9, 7, 7),  # late by most of two
        (6, 7, 7),  # a phase from frames that were all late: the place one too few
        (17, 1, 16),
        (14, 1, None),  # a frame in sequence held up 14 periods: 16 would be two periods early
        (5, 7, None),
        (101, 1, None),  # a sender that paused with its counter: 106 or 91 would be 5 periods off
        (7, None, None),  # no counter (another profile, an invalid counter value)
    ],
)
def test_the_counter_corrects_a_place_only_where_they_agree(place: int, residue: int | None, periods: int | None) -> None:
    assert counter_agreeing_with_place(place, residue, COUNTER_MODULO) == periods
    assert LATE_AGREEMENT + EARLY_AGREEMENT < COUNTER_MODULO // 2


def test_a_streams_period_is_its_median_interval_per_counted_period() -> None:
    stream = StreamPeriod(window=5)
    assert stream.periods_since_last(0.0) is None
    for stamp, periods in [(0.0, 1), (0.013, 1), (0.020, 1), (0.040, 2)]:  # one frame 3 ms late, one lost
        stream.accept(stamp, periods)
    assert stream.periods_since_last(0.040 + 0.050) == pytest.approx(5.0)  # the median of 13, 7 and 20 / 2 ms
