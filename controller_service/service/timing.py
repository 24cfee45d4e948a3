"""Receive-time checks of the encoder feedback: age, plausibility (replays) and rate.

Every check uses the kernel's receive time of the frame (``msg.timestamp``: SocketCAN stamps it
on the wall clock, ``SO_TIMESTAMPNS``; python-can's virtual bus on ``time.time()``), never the
time at which the loop gets round to it, so frames that waited in the socket (a stalled process,
an overloaded loop) are seen for what they are:

* **age**: ``wall_now - msg.timestamp`` above ``max_age_s`` is stale feedback; it never produces
  a torque (STALE_FEEDBACK, also the fault of a loop that cannot keep its period).
* **plausibility** (``check_period``): the accepted encoder frames follow the drive's schedule,
  one frame per period, lost frames (E2E counter jumps) included; a frame is never earlier than
  its place in that schedule by more than ``tolerance`` periods. The schedule's phase is the
  earliest arrival, less its place, over the last ``window`` frames: bus arbitration and scheduling
  only ever delay a frame, so a late frame does not make the next one look early (as a check
  against the previous frame alone would), and a frame that does come early is not the drive's
  next one: a replay of a captured frame (or a second drive). It is rejected without moving the
  E2E state, so the genuine frame that follows is still in sequence.
* **rate** (``check_period``): the median, over the last ``window`` accepted frames, of each
  frame's interval per period it claims; outside [1 - tolerance, 1 + tolerance] it is a feedback
  rate fault (FEEDBACK_RATE), not a faster or slower clock. The median is the rate of the stream:
  a single gap (a stalled drive, frames lost beyond the counter's reach) does not move it, a
  drive that runs at another rate does; a gap is the feedback timeout's matter.
"""

from __future__ import annotations

import math
from collections import deque
from statistics import median

PLACE_MARGIN = 0.25
"""Periods added before rounding a frame's place in the schedule down (``periods_since_last``)."""


def periods_matching_counter(estimate: int, residue: int, modulo: int) -> int:
    """The number of periods n with n = ``residue`` (mod ``modulo``) nearest ``estimate``.

    An alive counter counts periods exactly but only modulo its range; a frame's place in the
    schedule counts them approximately (a frame late by most of a period, a phase estimated from
    delayed frames) but without bound. Together, exactly, as long as the place is off by less than
    half the counter's range (7 periods for the modulo-15 counter).
    """
    half = modulo // 2
    return estimate + (residue - estimate + half) % modulo - half


LATE_AGREEMENT = 2
"""Periods a frame's place in the schedule may exceed its counter's count and still agree with it:
the frame came late by up to two periods (the first frame after a stall comes late by most of one)."""
EARLY_AGREEMENT = 1
"""Periods the counter's count may exceed the frame's place and still agree: a frame is never
received before its tick, but the schedule's phase comes from frames that may all have been late
(by up to a period, with ``PLACE_MARGIN``), which places a frame up to one period early."""


def counter_agreeing_with_place(place: int, residue: int | None, modulo: int) -> int | None:
    """The periods that the counter's jump ``residue`` (modulo ``modulo``) and the frame's ``place``
    agree on (``place - LATE_AGREEMENT`` to ``place + EARLY_AGREEMENT``), else None: the counter did not
    count periods (a sender that paused its counter with its frames), the frame is not the drive's (a
    replay, a second sender), or it was held up long enough for a count a turn of the counter on to
    look early."""
    if residue is None:
        return None
    periods = periods_matching_counter(place, residue, modulo)
    return periods if -LATE_AGREEMENT <= periods - place <= EARLY_AGREEMENT else None


class FeedbackTiming:
    """The receive times of the accepted encoder frames and the checks on them (all times in s)."""

    def __init__(self, period_s: float, tolerance: float, window: int, max_age_s: float, check_period: bool) -> None:
        self.period_s = period_s
        self.tolerance = tolerance
        self.max_age_s = max_age_s
        self.check_period = check_period
        self._size = window
        self._phase: deque[tuple[int, float]] = deque()
        """The schedule's phase over the latest ``window`` accepted frames, as a sliding minimum: (number
        of the frame, its receive time less its place ``_periods`` T) for the frames whose offset no
        later frame undercuts, ascending; the first is the phase (the earliest arrival less its place)."""
        self._accepted = 0
        self._ratios: deque[float] = deque(maxlen=window)
        """Interval to the previous accepted frame per period claimed, of the latest accepted frames."""
        self._periods = 0
        """Periods claimed since the measurement (re)started."""
        self.last_stamp_s: float | None = None

    def stale(self, stamp_s: float, wall_now_s: float) -> bool:
        """True when a frame received at ``stamp_s`` is older than the bound at ``wall_now_s``."""
        return wall_now_s - stamp_s > self.max_age_s

    def plausible(self, stamp_s: float, lost: int) -> bool:
        """False when an encoder frame claiming ``1 + lost`` periods came too early for its place in the schedule."""
        if not self.check_period or not self._phase:
            return True
        offset_s = stamp_s - (self._periods + 1 + lost) * self.period_s
        return offset_s >= self._phase[0][1] - self.tolerance * self.period_s

    def periods_since_last(self, stamp_s: float) -> int | None:
        """Periods from the last accepted frame to a frame received at ``stamp_s``, by its place in the
        schedule (None before there is one). The place is rounded down with a quarter-period margin:
        frames are only ever delayed, so a late frame is not taken for the next period's, and a late
        previous frame does not shorten the count (as its own receive time would)."""
        if not self._phase:
            return None
        place = math.floor((stamp_s - self._phase[0][1]) / self.period_s + PLACE_MARGIN)
        return place - self._periods

    def accept(self, stamp_s: float, lost: int, counted_lost: int, confirmed: bool = True) -> str | None:
        """Record an accepted encoder frame ``1 + lost`` periods after the previous one (its place in
        the schedule); the rate is judged on what its counter claimed (``counted_lost``). A frame whose
        periods its counter and its place did not confirm (``confirmed`` False) counts them but does not
        set the schedule's phase: a count a turn of the counter off would move the phase by that turn
        (which the next frames' places then inherit). Returns the rate fault's detail when the rate is
        out of tolerance."""
        claimed = 1 + counted_lost
        if self.last_stamp_s is not None:
            self._ratios.append((stamp_s - self.last_stamp_s) / (claimed * self.period_s))
        self.last_stamp_s = stamp_s
        self._periods += 1 + lost
        self._accepted += 1
        phase = self._phase
        if confirmed or not phase:
            offset_s = stamp_s - self._periods * self.period_s
            while phase and phase[-1][1] >= offset_s:
                phase.pop()
            phase.append((self._accepted, offset_s))
        if phase[0][0] <= self._accepted - self._size:
            phase.popleft()
        if not self.check_period or len(self._ratios) < self._size:
            return None
        ratio = median(self._ratios)
        if abs(ratio - 1.0) > self.tolerance:
            return (
                f"median feedback interval {ratio:.4g} periods per period claimed over the last {self._size} sets "
                f"(allowed {1.0 - self.tolerance:.4g}..{1.0 + self.tolerance:.4g})"
            )
        return None

    def restart(self) -> None:
        """Forget the schedule and the rate (after a gap or a stop: the next frames start a new measurement)."""
        self._phase.clear()
        self._ratios.clear()
        self._periods = 0
        self.last_stamp_s = None


class StreamPeriod:
    """The period of a stream whose schedule the service is not told (the pose source's), from the
    receive times of its accepted frames [s]: the median interval per counted period over the last
    ``window`` (a late frame lengthens one interval and shortens the next; the median is neither)."""

    def __init__(self, window: int) -> None:
        self._intervals: deque[float] = deque(maxlen=window)
        self.last_stamp_s: float | None = None

    def accept(self, stamp_s: float, periods: int) -> None:
        """An accepted frame ``periods`` periods (1 + frames lost, by its counter) after the previous one."""
        if self.last_stamp_s is not None:
            self._intervals.append((stamp_s - self.last_stamp_s) / periods)
        self.last_stamp_s = stamp_s

    def periods_since_last(self, stamp_s: float) -> float | None:
        """Periods from the last accepted frame to a frame received at ``stamp_s`` (None before a period is known)."""
        if self.last_stamp_s is None or not self._intervals:
            return None
        period_s = median(self._intervals)
        return (stamp_s - self.last_stamp_s) / period_s if period_s > 0.0 else None
