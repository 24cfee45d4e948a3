"""Small counters for the loop: events in a sliding time window, and loop-time percentiles."""

from __future__ import annotations

from collections import deque


class WindowCounter:
    """Number of events within the last ``window_s`` seconds (times are monotonic seconds), up to ``limit``.

    Only the newest ``limit`` events are kept, so a flood (every frame on the bus bad, for an
    hour's window) holds at most ``limit`` times: a count is exact up to ``limit``, which is all a
    threshold check ``count > max`` needs with ``limit = max + 1``.
    """

    def __init__(self, window_s: float, limit: int) -> None:
        if not window_s > 0.0:
            raise ValueError(f"window_s = {window_s!r}: must be > 0")
        if limit < 1:
            raise ValueError(f"limit = {limit!r}: must be >= 1")
        self.window_s = window_s
        self._times: deque[float] = deque(maxlen=limit)

    def add(self, t_s: float) -> None:
        self._times.append(t_s)

    def count(self, t_s: float) -> int:
        """Events in (t_s - window_s, t_s]; older ones are forgotten."""
        times = self._times
        horizon = t_s - self.window_s
        while times and times[0] <= horizon:
            times.popleft()
        return len(times)


def percentile(values: list[float], q: float) -> float:
    """The q-th percentile (0-100) of ``values`` by nearest rank; NaN for no values."""
    if not values:
        return float("nan")
    ordered = sorted(values)
    k = min(len(ordered) - 1, max(0, round(q / 100.0 * (len(ordered) - 1))))
    return ordered[k]


class LoopTimes:
    """Loop times (feedback set received -> torque frame sent) of the current status interval.

    Only the latest ``max_samples`` are kept, so memory stays bounded when no status line resets it.
    """

    def __init__(self, max_samples: int = 100_000) -> None:
        self.samples: deque[float] = deque(maxlen=max_samples)

    def add(self, seconds: float) -> None:
        self.samples.append(seconds)

    def summary_us(self) -> tuple[float, float]:
        """(p50, p99) in microseconds of the samples since the last ``reset``."""
        values = list(self.samples)
        return percentile(values, 50.0) * 1e6, percentile(values, 99.0) * 1e6

    def reset(self) -> None:
        self.samples.clear()
