"""The messages on the bus, as frozen dataclasses in SI units, and the enumerations they carry.

Each class name is the DBC message name and each field name a DBC signal name (the E2E signals
``crc`` and ``counter`` are handled by the codec, not carried here). Right wheel first everywhere.
The discrete fields are plain ``int`` on decode (an unknown value from a newer sender must not
crash a receiver); compare them with the enumerations below, which tests keep equal to the DBC's
value tables.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class TorqueCommand:
    """Wheel torques tau = (tau_right, tau_left) [N.m], controller -> drives (the paper's tau)."""

    tau_right_Nm: float
    tau_left_Nm: float


@dataclass(frozen=True, slots=True)
class EncoderFeedback:
    """Wheel angular velocities [rad/s], drives -> controller (v = r (wR + wL)/2, w = r (wR - wL)/(2R))."""

    wheel_speed_right_radps: float
    wheel_speed_left_radps: float


@dataclass(frozen=True, slots=True)
class PoseMeasurement:
    """Pose q = (x, y, theta) of the mass center M [m, m, rad], localization -> controller.

    theta goes on the bus wrapped to (-pi, pi]; use :func:`can_protocol.unwrap_angle` on receipt.
    """

    x_m: float
    y_m: float
    theta_rad: float


@dataclass(frozen=True, slots=True)
class DriveStatus:
    """Drive heartbeat: ``state`` a :class:`DriveState` value, ``fault_flags`` :class:`DriveFault` bits."""

    state: int
    fault_flags: int


@dataclass(frozen=True, slots=True)
class ControllerHeartbeat:
    """Controller heartbeat: ``state`` a :class:`ControllerState`, ``reason`` a :class:`StopReason`."""

    state: int
    reason: int


Message = TorqueCommand | EncoderFeedback | PoseMeasurement | DriveStatus | ControllerHeartbeat
MESSAGE_TYPES: tuple[type, ...] = (TorqueCommand, EncoderFeedback, PoseMeasurement, DriveStatus, ControllerHeartbeat)


class DriveState(enum.IntEnum):
    """DriveStatus.state (DBC value table of DriveStatus.state)."""

    INIT = 0
    READY = 1
    ENABLED = 2
    FAULT = 3


class DriveFault(enum.IntFlag):
    """DriveStatus.fault_flags bits (DBC comment of DriveStatus.fault_flags)."""

    CMD_TIMEOUT = 1 << 0
    """No valid torque command within the drive's command timeout: torques forced to zero."""
    E2E_ERROR = 1 << 1
    """Torque frames rejected by the E2E check since the last status frame."""
    TORQUE_LIMITED = 1 << 2
    """The commanded torque exceeded the drive's limit and was clamped."""
    OVERCURRENT = 1 << 3
    OVERVOLTAGE = 1 << 4
    UNDERVOLTAGE = 1 << 5
    OVERTEMPERATURE = 1 << 6
    ENCODER = 1 << 7
    PLANT_ERROR = 1 << 8
    """HIL only: the plant model refused a step (non-finite input or state)."""
    INTERLEAVED_COMMANDS = 1 << 9
    """Torque frames from more than one sender (interleaved alive counters): torques forced to zero."""


class ControllerState(enum.IntEnum):
    """ControllerHeartbeat.state (DBC value table)."""

    INIT = 0
    RUNNING = 1
    SAFE_STOP = 2


class StopReason(enum.IntEnum):
    """ControllerHeartbeat.reason: why the controller is in its state (DBC value table)."""

    NONE = 0
    FEEDBACK_TIMEOUT = 1
    POSE_TIMEOUT = 2
    E2E_ERROR = 3
    DRIVE_FAULT = 4
    NON_FINITE_OUTPUT = 5
    OPERATOR = 6
    BUS_ERROR = 7
    STALE_FEEDBACK = 8
    """Feedback older than the bound (``safety.max_feedback_age_s``) on receipt: a stall or an overloaded loop."""
    SECOND_CONTROLLER = 9
    """A torque or heartbeat frame on the controller's own id that it did not send (latching)."""
    FEEDBACK_RATE = 10
    """Encoder feedback rate outside ``control.period_tolerance`` of 1/T over the rate window."""
    FRAME_LOG = 11
    """The frame log failed and ``logging.on_frame_log_failure = "stop"`` (latching)."""
    SUPERVISOR = 12
    """The adaptation supervisor latched a stop (saturation, estimates at bounds, growing error)."""
