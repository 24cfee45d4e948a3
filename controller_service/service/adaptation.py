"""Whether the drives apply the torque the law commands: the condition for the law to adapt.

The adaptation (28), (29) attributes every velocity error eta to the parameter errors, which
holds only while the torque (27) acts on the robot. A drive that zeroes its torque (command
watchdog), clamps it (torque limit) or is not enabled (fault, not yet armed) breaks that, and
adapting on would drive the estimates away (docs/adaptation.md). The service learns the drive's
condition from its ``DriveStatus`` frames (sent on every change and at a low rate) and freezes the
adaptation (the law's update with ``dt_s = 0``: torque from the current estimates, no step of
(28), (29)) while the latest status says the commanded torque is not applied, and for the update
after a torque at the frame's or the law's own limit (its eta is the answer to a torque that was
not the law's; the law itself freezes the update that saturates).

A bus with no ``DriveStatus`` frames (a drive profile without a status message) leaves the
adaptation on: the freeze then rests on the saturation check alone.
"""

from __future__ import annotations

from can_protocol.messages import DriveFault, DriveState, DriveStatus

NOT_APPLIED_FLAGS = (
    DriveFault.CMD_TIMEOUT
    | DriveFault.TORQUE_LIMITED
    | DriveFault.E2E_ERROR
    | DriveFault.OVERCURRENT
    | DriveFault.OVERVOLTAGE
    | DriveFault.UNDERVOLTAGE
    | DriveFault.OVERTEMPERATURE
    | DriveFault.ENCODER
    | DriveFault.PLANT_ERROR
)
"""Drive flags under which the torque on the wheels is not the one commanded (every defined flag:
E2E_ERROR means the drive rejected commands and held an older one)."""


class TorqueApplication:
    """Tracks, from the drive's status frames and the law's torques, whether adaptation may run."""

    def __init__(self, tau_max_Nm: float, use_drive_status: bool = True) -> None:
        self.tau_max_Nm = tau_max_Nm
        """Largest torque [N.m] that is applied as commanded: the smaller of the law's tau_max_Nm
        and the drive profile's torque frames' range (``DrivePair.tau_max_Nm``: they saturate beyond it)."""
        self.use_drive_status = use_drive_status
        """False: the drive's status frames do not freeze the adaptation (saturation still does)."""
        self.drive_detail: str | None = None
        """Why the latest drive status says the torque is not applied (None: it is, or no status yet)."""
        self.last_saturated = False
        """The latest torque command was at the limit."""
        self.drive_limited = False
        """The latest drive status reports TORQUE_LIMITED (the drive clamps what it is sent)."""
        self.frozen_updates = 0
        """Law updates made with the adaptation frozen, by any cause."""

    def on_drive_status(self, status: DriveStatus) -> None:
        """Latch the drive's condition until its next status frame."""
        self.drive_limited = bool(status.fault_flags & DriveFault.TORQUE_LIMITED)
        if not self.use_drive_status:
            return
        flags = status.fault_flags & NOT_APPLIED_FLAGS
        if status.state == DriveState.ENABLED and not flags:
            self.drive_detail = None
            return
        names = "|".join(f.name or "" for f in DriveFault if flags & f)
        state = DriveState(status.state).name if status.state in DriveState._value2member_map_ else str(status.state)
        self.drive_detail = f"drive {state}" + (f" {names}" if names else "")

    def on_command(self, tau_right_Nm: float, tau_left_Nm: float) -> bool:
        """Record a law torque about to be sent; True when a wheel is at (or beyond) the limit."""
        limit = self.tau_max_Nm
        self.last_saturated = abs(tau_right_Nm) >= limit or abs(tau_left_Nm) >= limit
        return self.last_saturated

    def adapt(self) -> bool:
        """True when the next law update may advance the estimates (the drive applies its torque)."""
        if self.drive_detail is None and not self.last_saturated:
            return True
        self.frozen_updates += 1
        return False
