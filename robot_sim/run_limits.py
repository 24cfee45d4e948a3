"""The limits of a run the lab's command lines accept, checked before any work starts.

``robot-sim paper`` and ``robot-cosim build`` / ``robot-cosim run`` refuse, naming the option
(:class:`~controller_service.law.validation.ValidationError`, exit 2): a period or step below
:data:`MIN_PERIOD_S` (a hang, not a run), a duration shorter than one period (a zero-length run)
or longer than :data:`MAX_DURATION_S`, more than :data:`MAX_STEPS` periods in one run, and an
output directory that cannot be one (an existing file, or a path under a file), so that no
computed result is lost when it is written.
"""

from __future__ import annotations

import os
from pathlib import Path

from controller_service.law.validation import ValidationError, check_real, describe_range

MIN_PERIOD_S = 1e-5
"""Shortest control period / communication step [s] (100 kHz)."""
MAX_DURATION_S = 1e6
"""Longest simulated time [s] (about 11.6 days)."""
MAX_STEPS = 10_000_000
"""Most periods (steps) in one run: 100 s at 10 us, 10,000 s at 1 ms."""

_STEPS_NOTE = f" (one to {MAX_STEPS} periods per run)"


def _in_range(field: str, value: object, lo: float, hi: float, note: str = _STEPS_NOTE) -> float:
    """``check_real`` with ``note`` after the allowed range."""
    try:
        return float(check_real(field, value, lo, hi))
    except ValidationError:
        raise ValidationError(field, value, describe_range(lo, hi, False, False, False, False) + note) from None


def check_timing(period_field: str, period_s: object, duration_field: str, duration_s: object) -> tuple[float, float]:
    """(period, duration) of a run: the duration in [:data:`MIN_PERIOD_S`, :data:`MAX_DURATION_S`],
    then the period in [max(:data:`MIN_PERIOD_S`, duration / :data:`MAX_STEPS`), duration]."""
    duration = _in_range(duration_field, duration_s, MIN_PERIOD_S, MAX_DURATION_S)
    period = _in_range(period_field, period_s, max(MIN_PERIOD_S, duration / MAX_STEPS), duration)
    return period, duration


def check_duration(field: str, value: object, period_s: float, step_s: float | None = None, start_s: float = 0.0) -> float:
    """A duration (or, with ``start_s``, a stop time) for a fixed ``period_s``: at least one period
    after ``start_s``, at most :data:`MAX_DURATION_S` and :data:`MAX_STEPS` steps of ``step_s``
    (default: the period) after it."""
    step = period_s if step_s is None else step_s
    return _in_range(field, value, start_s + period_s, start_s + min(MAX_DURATION_S, MAX_STEPS * step))


def check_step(field: str, value: object, period_s: float) -> float:
    """A communication step (or period) in [:data:`MIN_PERIOD_S`, ``period_s``]."""
    return _in_range(field, value, MIN_PERIOD_S, max(MIN_PERIOD_S, period_s), f" (at most the control period {period_s:g} s)")


def check_out_dir(field: str, path: Path | str) -> Path:
    """``path`` usable as an output directory: an existing directory, or one that can be created (its
    first existing ancestor is a writable directory). Creates nothing; returns the path."""
    out = Path(path)
    allowed = "a directory, or a path where one can be created"
    if out.exists() and not out.is_dir():
        raise ValidationError(field, str(out), f"{allowed} (it is an existing file)")
    ancestor = out.absolute()
    while not ancestor.exists() and ancestor.parent != ancestor:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise ValidationError(field, str(out), f"{allowed} ({str(ancestor)!r} is a file)")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise ValidationError(field, str(out), f"{allowed} ({str(ancestor)!r} is not writable)")
    return out
