"""What a HIL run produced, whichever arrangement ran it."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from controller_service.service.loop import ControlLoop
from robot_hil.config import RigConfig
from robot_hil.drive_emulator import DriveTrace
from robot_sim.simulation import TraceTable

DRIVE_TRACE = "drive.npy"
"""The drive's rows (robot_hil.drive_emulator.TRACE_COLUMNS) in a run's output directory."""
CONTROLLER_TRACE = "controller.npy"
"""The controller's rows (robot_sim.simulation.TRACE_COLUMNS), one per law update."""


@dataclass(frozen=True)
class RigResult:
    """What a run produced: the drive's trace, the controller's trace (both streamed to the output
    directory as they were recorded) and the counters."""

    config: RigConfig
    drive: DriveTrace
    controller: TraceTable
    frames_by_type: Counter[str]
    service_rejected: dict[str, int]
    service_transitions: list[dict[str, str]]
    """The service's state changes: old, new, reason, detail."""
    wall_s: float
    extra: dict[str, Any] = field(default_factory=dict)


def transitions(loop: ControlLoop) -> list[dict[str, str]]:
    """The loop's state changes, JSON-ready."""
    return [
        {"old": t.old.name, "new": t.new.name, "reason": t.reason.name, "detail": t.detail}
        for t in loop.state_machine.transitions
    ]
