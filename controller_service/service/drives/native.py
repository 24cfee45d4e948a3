"""The ``native`` profile: the project's own DBC protocol (can_protocol, E2E profile 1), the default."""

from __future__ import annotations

from collections.abc import Sequence

import can

from can_protocol import (
    CanProtocol,
    ControllerHeartbeat,
    DriveFault,
    DriveState,
    DriveStatus,
    EncoderFeedback,
    FrameReceiver,
    PoseMeasurement,
    TorqueCommand,
)
from can_protocol.protocol import FrameSender
from controller_service.service.drives.base import HEALTHY, NOT_A_FRAME_OF_OURS, DriveCondition, DriveEvent, DrivePair


def status_condition(status: DriveStatus) -> DriveCondition:
    """A DriveStatus as a condition: state FAULT is a fault named by its flags."""
    if status.state != DriveState.FAULT:
        return HEALTHY
    return DriveCondition("drive FAULT flags=" + "|".join(f.name or "" for f in DriveFault if status.fault_flags & f))


class NativePair(DrivePair):
    """Both wheels in one TorqueCommand frame, both speeds in one EncoderFeedback frame (E2E-checked)."""

    profile = "native"

    def __init__(self, protocol: CanProtocol, sender: FrameSender, receiver: FrameReceiver) -> None:
        super().__init__()
        self._sender = sender
        self._receiver = receiver
        self._torque_id = protocol.frame_id(TorqueCommand)
        self._torque_codec = protocol.codec(TorqueCommand)
        self._own_ids = {self._torque_id, protocol.frame_id(ControllerHeartbeat)}
        self._own_types = (TorqueCommand, ControllerHeartbeat)
        self.tau_max_Nm = min(s.maximum for s in self._torque_codec.layouts if s.name.startswith("tau_"))
        """The TorqueCommand signals' DBC range (the codec saturates to it)."""

    def is_own(self, msg: can.Message) -> bool:
        return msg.arbitration_id in self._own_ids and not msg.is_extended_id and not msg.is_error_frame

    def torque_values(self, msg: can.Message) -> list[float] | None:
        if msg.arbitration_id != self._torque_id or msg.is_extended_id:
            return None
        values = self._torque_codec.decode_checked(bytes(msg.data)) if len(msg.data) == self._torque_codec.length else None
        return list(values) if values is not None else None

    def decode(self, msg: can.Message, now: float) -> DriveEvent | None:
        decoded = self._receiver.decode(msg)
        if decoded is None:
            return None
        if decoded.message_type in self._own_types and decoded.status not in NOT_A_FRAME_OF_OURS:
            name = decoded.message_type.__name__ if decoded.message_type is not None else "?"
            return DriveEvent(name, foreign=(name, decoded.status.name))
        value = decoded.value
        if value is None:  # counted by the receiver
            name = decoded.message_type.__name__ if decoded.message_type is not None else "rejected"
            return DriveEvent(name, rejected=decoded.status.name)
        label = type(value).__name__
        if type(value) is EncoderFeedback:
            return DriveEvent(label, feedback=value, lost=decoded.lost, decoded=decoded)
        if type(value) is DriveStatus:
            return DriveEvent(label, condition=status_condition(value), status=value)
        if type(value) is PoseMeasurement:
            return DriveEvent(label, pose=value, lost=decoded.lost)
        return DriveEvent(label)

    def torque_frames(self, tau_right_Nm: float, tau_left_Nm: float) -> Sequence[can.Message]:
        return (self._sender.encode(TorqueCommand(tau_right_Nm, tau_left_Nm)),)
