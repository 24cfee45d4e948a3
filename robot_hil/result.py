"""What a HIL run produced, whichever arrangement ran it."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from controller_service.service.loop import ControlLoop
from robot_hil.config import RigConfig
from robot_hil.drive_emulator import DriveTrace
from robot_sim.simulation import Trace


@dataclass(frozen=True)
class RigResult:
    """What a run produced: the drive's trace, the controller's trace and the counters."""

    config: RigConfig
    drive: DriveTrace
    controller: Trace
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
