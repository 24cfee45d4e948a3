"""The controller's view of a run: every law update, stamped with the reference time the loop used.

The controller's internal signals (errors, eta, d_hat, phi_hat) never go on the bus. The rig
wraps the loop's law and reference (``recording``): the reference remembers the instant of the
sample it gave last, and the law's wrapper records each update with that instant. That is the
loop's own reference clock (k T, with the periods of lost encoder frames credited, see
``controller_service.service.loop``), not a count of updates: under frame loss the n-th update
is not at n T.

Each update is one ``TRACE_COLUMNS`` row, appended to a ``RowWriter``: in memory, or streamed to
an .npy file (``NpyRowWriter``: a bounded buffer, so a run's memory does not grow with its length).
An update's parts (immutable tuples) are kept and made into rows in batches of ``PENDING_UPDATES``,
or at ``flush``: the lockstep rig calls it while the plant steps on its own thread.
"""

from __future__ import annotations

import math

from controller_service.law.reference import Reference
from controller_service.law.types import ControlOutput, Measurement, ReferenceSample, TrackingController
from robot_sim.simulation import TRACE_COLUMNS, TraceTable, trace_row
from robot_sim.table import MemoryRowWriter, RowWriter

PENDING_UPDATES = 256
"""Updates kept before they become rows (``RecordingController.flush``)."""


class RecordingReference:
    """A Reference that remembers the last sample it gave and its instant ``t_s`` [s]."""

    def __init__(self, inner: Reference) -> None:
        self.inner = inner
        self.t_s = math.nan
        self.last: ReferenceSample | None = None

    def sample(self, t_s: float) -> ReferenceSample:
        self.last = self.inner.sample(t_s)
        self.t_s = t_s
        return self.last


class RecordingController:
    """A TrackingController that records every update of the one it wraps at its reference instant."""

    def __init__(self, inner: TrackingController, reference: RecordingReference, rows: RowWriter | None = None) -> None:
        self.inner = inner
        self.name = inner.name
        self.reference = reference
        self.rows = MemoryRowWriter(TRACE_COLUMNS) if rows is None else rows
        if self.rows.columns != TRACE_COLUMNS:
            raise ValueError(f"rows columns {self.rows.columns} differ from TRACE_COLUMNS")
        self._pending: list[tuple[float, Measurement, ReferenceSample, ControlOutput]] = []

    def update(self, ref: ReferenceSample, meas: Measurement, dt_s: float) -> ControlOutput:
        if ref is not self.reference.last:
            raise ValueError("update with a reference sample that the recorded reference did not give last")
        out = self.inner.update(ref, meas, dt_s)
        pending = self._pending
        pending.append((self.reference.t_s, meas, ref, out))
        if len(pending) >= PENDING_UPDATES:
            self.flush()
        return out

    def flush(self) -> None:
        """Make the updates kept so far into rows."""
        pending, self._pending = self._pending, []
        append = self.rows.append
        for t_s, meas, ref, out in pending:
            append(trace_row(t_s, meas, ref, out))

    def reset(self) -> None:
        self.inner.reset()

    def trace(self) -> TraceTable:
        """The controller's view, one row per law update at the reference time it used (closes the rows)."""
        self.flush()
        return TraceTable(self.name, self.rows.close())


def recording(
    controller: TrackingController, reference: Reference, rows: RowWriter | None = None
) -> tuple[RecordingController, RecordingReference]:
    """The law and the reference to hand a ControlLoop so that its updates are recorded (into ``rows``)."""
    ref = RecordingReference(reference)
    return RecordingController(controller, ref, rows), ref
