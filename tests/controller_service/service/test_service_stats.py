"""The loop's counters: events in a sliding window, bounded in memory whatever the flood."""

from __future__ import annotations

import random

import pytest

from controller_service.service.stats import WindowCounter


def reference_count(times: list[float], t_s: float, window_s: float) -> int:
    return sum(t_s - window_s < t <= t_s for t in times)


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("limit", [1, 3, 50])
def test_a_threshold_check_agrees_with_an_unbounded_count(seed: int, limit: int) -> None:
    """``count > limit - 1`` is the same answer as counting every event (bursts and gaps, random)."""
    rng = random.Random(seed)
    counter, times, t_s = WindowCounter(0.5, limit), [], 0.0
    for _ in range(2000):
        t_s += rng.choice((0.0005, 0.001, 0.01, 0.3))
        counter.add(t_s)
        times.append(t_s)
        exact = reference_count(times, t_s, 0.5)
        assert counter.count(t_s) == min(exact, limit)
        assert (counter.count(t_s) > limit - 1) == (exact > limit - 1)


def test_a_flood_keeps_at_most_limit_times() -> None:
    counter = WindowCounter(3600.0, 101)
    for k in range(100_000):  # every frame bad for 100 s at 1 kHz, within an hour's window
        counter.add(k * 0.001)
    assert len(counter._times) == 101
    assert counter.count(100.0) == 101


@pytest.mark.parametrize(("window_s", "limit"), [(0.0, 1), (-1.0, 1), (1.0, 0)])
def test_a_window_or_limit_that_counts_nothing_is_refused(window_s: float, limit: int) -> None:
    with pytest.raises(ValueError):
        WindowCounter(window_s, limit)
