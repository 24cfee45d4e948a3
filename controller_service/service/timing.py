"""Receive-time checks of the encoder feedback: age, plausibility (replays) and rate.

Every check uses the kernel's receive time of the frame (``msg.timestamp``: SocketCAN stamps it
on the wall clock, ``SO_TIMESTAMPNS``; python-can's virtual bus on ``time.time()``), never the
time at which the loop gets round to it, so frames that waited in the socket (a stalled process,
an overloaded loop) are seen for what they are:

* **age**: ``wall_now - msg.timestamp`` above ``max_age_s`` is stale feedback; it never produces
  a torque (STALE_FEEDBACK, also the fault of a loop that cannot keep its period).
* **plausibility** (``check_period``): an encoder frame that claims ``1 + lost`` periods since the
  previous accepted one (its E2E counter jump) but arrives more than ``tolerance`` periods
  earlier is not the drive's next frame: a replay of a captured frame (or a second drive). It is
  rejected without moving the E2E state, so the genuine frame that follows is still in sequence.
* **rate** (``check_period``): over the last ``window`` accepted encoder frames, the periods they
  claim (lost frames included) against the receive time they span; a ratio outside
  [1 - tolerance, 1 + tolerance] is a feedback rate fault (FEEDBACK_RATE), not a faster clock.
"""

from __future__ import annotations

from collections import deque


class FeedbackTiming:
    """The receive times of the accepted encoder frames and the checks on them (all times in s)."""

    def __init__(self, period_s: float, tolerance: float, window: int, max_age_s: float, check_period: bool) -> None:
        self.period_s = period_s
        self.tolerance = tolerance
        self.max_age_s = max_age_s
        self.check_period = check_period
        self._size = window
        self._window: deque[tuple[float, int]] = deque(maxlen=window)
        """(receive time, periods claimed since the previous accepted frame) of the latest accepted frames."""
        self._claimed = 0
        self.last_stamp_s: float | None = None

    def stale(self, stamp_s: float, wall_now_s: float) -> bool:
        """True when a frame received at ``stamp_s`` is older than the bound at ``wall_now_s``."""
        return wall_now_s - stamp_s > self.max_age_s

    def plausible(self, stamp_s: float, lost: int) -> bool:
        """False when an encoder frame claiming ``1 + lost`` periods came too early to be the next one."""
        if not self.check_period or self.last_stamp_s is None:
            return True
        return stamp_s - self.last_stamp_s >= (1 + lost - self.tolerance) * self.period_s

    def accept(self, stamp_s: float, lost: int) -> str | None:
        """Record an accepted encoder frame; the rate fault's detail when the rate is out of tolerance."""
        self.last_stamp_s = stamp_s
        window = self._window
        if len(window) == self._size:
            self._claimed -= window[0][1]
        window.append((stamp_s, 1 + lost))
        self._claimed += 1 + lost
        if not self.check_period or len(window) < self._size:
            return None
        span_s = stamp_s - window[0][0]
        claimed = self._claimed - window[0][1]  # the first frame's periods lie before the span
        expected = span_s / self.period_s
        if abs(claimed - expected) > self.tolerance * expected:
            return f"{claimed} periods of feedback in {span_s:.4g} s (expected {expected:.4g})"
        return None

    def restart(self) -> None:
        """Forget the rate window (after a gap or a stop: the next frames start a new measurement)."""
        self._window.clear()
        self._claimed = 0
        self.last_stamp_s = None
