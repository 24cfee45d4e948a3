"""CAN frame protocol between the controller and the motor drivers, defined by one DBC file.

Typical use::

    proto = CanProtocol(base_id=0x100)
    tx = proto.sender()
    bus.send(tx.encode(TorqueCommand(tau_right_Nm=1.5, tau_left_Nm=-0.2)))

    rx = proto.receiver(max_delta_counter=3)
    d = rx.decode(frame)          # None: not ours; d.value None: rejected (d.status says why)
    if d is not None and d.value is not None: ...

See docs/can-protocol.md for the frame layouts, rates, timeouts and the E2E rules.
"""

from can_protocol.angles import unwrap_angle, wrap_angle
from can_protocol.codec import MessageCodec, SignalLayout
from can_protocol.e2e import E2EStatus, crc8_sae_j1850, next_counter, p01_crc
from can_protocol.errors import ProtocolError
from can_protocol.messages import (
    MESSAGE_TYPES,
    ControllerHeartbeat,
    ControllerState,
    DriveFault,
    DriveState,
    DriveStatus,
    EncoderFeedback,
    Message,
    PoseMeasurement,
    StopReason,
    TorqueCommand,
)
from can_protocol.protocol import (
    DBC_BASE_ID,
    DEFAULT_MAX_DELTA_COUNTER,
    CanProtocol,
    Decoded,
    FrameReceiver,
    FrameSender,
    load_database,
    quantize,
)

__all__ = [
    "DBC_BASE_ID",
    "DEFAULT_MAX_DELTA_COUNTER",
    "MESSAGE_TYPES",
    "CanProtocol",
    "ControllerHeartbeat",
    "ControllerState",
    "Decoded",
    "DriveFault",
    "DriveState",
    "DriveStatus",
    "E2EStatus",
    "EncoderFeedback",
    "FrameReceiver",
    "FrameSender",
    "Message",
    "MessageCodec",
    "PoseMeasurement",
    "ProtocolError",
    "SignalLayout",
    "StopReason",
    "TorqueCommand",
    "crc8_sae_j1850",
    "load_database",
    "next_counter",
    "p01_crc",
    "quantize",
    "unwrap_angle",
    "wrap_angle",
]
