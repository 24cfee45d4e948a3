"""The drive emulator's two clocks: lockstep (deterministic, as fast as possible) and real time.

One control cycle k of the drive is: publish the feedback of the plant at t_k, then step the
plant from t_k to t_k + T. A clock decides where the drive listens for torque commands:

* ``LockstepClock``: between publishing and stepping, wait for the command that answers this
  feedback (or ``wait_s`` of wall time if none comes); or, with ``serve``, run the other side in
  this thread and take its answer from the queue. The command computed from the feedback
  of t_k is applied over [t_k, t_k + T]: no sample of delay, like a zero-order-hold simulation.
  Wall time never enters the result, so a run is reproducible bit for bit.
* ``RealtimeClock``: step at once with the latest valid command, then listen until the next
  wall-clock tick t0 + (k + 1) T. The command computed from the feedback of t_k arrives during
  that window and is applied over [t_{k+1}, t_{k+2}]: one sample of delay, as on a real drive
  that latches its set-point at the next tick. After a stall of the drive's own process (the
  machine is loaded; a real drive does not stall), the cycles whose tick passed more than a period
  ago are caught up without publishing (``behind``): the plant is stepped with the held command,
  as the physical robot would have moved, and their frames are encoded but not sent (to the
  controller: frames lost on the bus, counted by their E2E counters), so no burst of stale
  feedback floods the controller; publishing resumes at the current tick. A frame whose cycle the
  process stalled past in the middle of it is not sent either (``on_time``): every frame that goes
  out does so within its period, as a drive's.

Drive time (``now_s``), which the command watchdog uses, is simulated time k T in lockstep and
the wall clock since ``start`` in real time.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

Listen = Callable[[float, bool], None]
"""``listen(deadline, until_command)``: handle frames until the ``time.monotonic()`` deadline,
returning early at the first valid torque command when ``until_command``."""


class Clock(Protocol):
    """Where the drive listens in a cycle, and what time its watchdog sees."""

    @property
    def name(self) -> str: ...

    def start(self) -> None: ...

    def now_s(self, k: int, period_s: float) -> float: ...

    def before_step(self, listen: Listen, k: int, period_s: float, answer_expected: bool) -> None: ...

    def after_step(self, listen: Listen, k: int, period_s: float) -> None: ...

    def behind(self, k: int, period_s: float) -> bool:
        """True when cycle k's tick passed more than a period ago: step it, publish nothing."""
        ...

    def on_time(self, k: int, period_s: float) -> bool:
        """True while cycle k is within its period: a frame of the cycle may still go out."""
        ...


def _check_positive(owner: str, name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
        raise ValueError(f"{owner}.{name} = {value!r} is out of range (allowed: > 0, finite)")


@dataclass(frozen=True)
class LockstepClock:
    """Wait for the answer to each feedback before stepping; drive time is k * period."""

    wait_s: float = 1.0
    """Wall time [s] to wait for the command that answers a feedback before stepping without it."""
    serve: Callable[[], None] | None = None
    """The other side of the bus, run in the drive's thread (the one-process rig): called where
    the drive would wait, after which its answer is queued already, so the drive only drains its
    queue. None: the other side runs elsewhere and the drive waits up to ``wait_s``."""
    name: str = field(default="lockstep", init=False)

    def __post_init__(self) -> None:
        _check_positive(type(self).__name__, "wait_s", self.wait_s)

    def start(self) -> None:
        """Nothing to do: lockstep time does not depend on the wall clock."""

    def now_s(self, k: int, period_s: float) -> float:
        return k * period_s

    def before_step(self, listen: Listen, k: int, period_s: float, answer_expected: bool) -> None:
        if self.serve is not None:
            self.serve()
            listen(0.0, answer_expected)
            return
        # With no answer expected (its trigger frame was lost on purpose), only drain what is there.
        listen(time.monotonic() + (self.wait_s if answer_expected else 0.0), answer_expected)

    def after_step(self, listen: Listen, k: int, period_s: float) -> None:
        """Nothing to do: the next cycle publishes at once."""

    def behind(self, k: int, period_s: float) -> bool:
        """Never: lockstep time waits for the drive."""
        return False

    def on_time(self, k: int, period_s: float) -> bool:
        """Always: lockstep time waits for the drive."""
        return True


@dataclass
class RealtimeClock:
    """Step on the wall clock at the control rate, with whatever command has arrived by then."""

    name: str = field(default="realtime", init=False)
    t0_s: float = field(default=0.0, init=False)
    overruns: int = field(default=0, init=False)
    """Cycles whose work ended after their tick: the machine could not hold the rate."""
    caught_up: int = field(default=0, init=False)
    """Cycles stepped without publishing because their tick had passed by more than a period."""
    max_late_s: float = field(default=0.0, init=False)
    """The latest a cycle started after its tick [s] (since ``start``, or since a reader cleared it):
    how long this process was stalled (a loaded machine, a hypervisor's pause)."""

    def start(self) -> None:
        self.t0_s = time.monotonic()
        self.overruns = 0
        self.caught_up = 0
        self.max_late_s = 0.0

    def now_s(self, k: int, period_s: float) -> float:
        return time.monotonic() - self.t0_s

    def before_step(self, listen: Listen, k: int, period_s: float, answer_expected: bool) -> None:
        listen(0.0, False)

    def after_step(self, listen: Listen, k: int, period_s: float) -> None:
        deadline = self.t0_s + (k + 1) * period_s
        if time.monotonic() > deadline:
            self.overruns += 1
        listen(deadline, False)

    def behind(self, k: int, period_s: float) -> bool:
        late_s = time.monotonic() - self.t0_s - k * period_s
        self.max_late_s = max(self.max_late_s, late_s)
        late = late_s > period_s
        self.caught_up += late
        return late

    def on_time(self, k: int, period_s: float) -> bool:
        """False once the process stalled past cycle k's period after ``behind`` let it publish: its
        remaining frames would go out a period or more late, which no drive does."""
        return time.monotonic() - self.t0_s <= (k + 1) * period_s


def make_clock(name: str, lockstep_wait_s: float = 1.0) -> Clock:
    """The clock called ``name``: "lockstep" (waiting ``lockstep_wait_s`` for each answer) or "realtime"."""
    if name == "lockstep":
        return LockstepClock(lockstep_wait_s)
    if name == "realtime":
        return RealtimeClock()
    raise ValueError(f"clock = {name!r} is out of range (allowed: 'lockstep', 'realtime')")
