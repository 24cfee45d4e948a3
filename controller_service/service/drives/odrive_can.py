"""ODrive "CAN Simple": the frames the drive pair uses, encoded and decoded from the specification.

Written from the ODrive documentation, page ``can-protocol`` (firmware v0.6, "CAN Simple"):
the 11-bit id is ``node_id << 5 | cmd_id`` (node 0..63, one node per axis), payloads are
little-endian, floats IEEE-754 float32. The same layouts are data in ``odrive_cansimple.dbc``
(nodes 0..7, cantools reads logs with it; tests check the two agree). No CRC, no counter: the
CAN CRC is the only integrity check, so the pair adds plausibility and timing checks.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass
from importlib import resources

import can
import cantools

MAX_NODE_ID = 0x3F


class Cmd(enum.IntEnum):
    """Command ids (``can-protocol``, "Messages")."""

    HEARTBEAT = 0x001  # drive -> host: axis error u32 @0, axis state u8 @32, procedure result u8 @40, trajectory done @48
    ESTOP = 0x002
    GET_ERROR = 0x003  # v0.6: active errors u32, disarm reason u32
    SET_AXIS_STATE = 0x007  # host -> drive: requested state u32 @0
    GET_ENCODER_ESTIMATES = 0x009  # drive -> host: position float32 [rev] @0, velocity float32 [rev/s] @32
    SET_CONTROLLER_MODE = 0x00B  # control mode u32 @0, input mode u32 @32
    SET_INPUT_TORQUE = 0x00E  # input torque float32 [N·m] @0 (motor side)
    CLEAR_ERRORS = 0x018  # identify u8 @0


class AxisState(enum.IntEnum):
    """``ODrive.Axis.AxisState``."""

    UNDEFINED = 0
    IDLE = 1
    STARTUP_SEQUENCE = 2
    FULL_CALIBRATION_SEQUENCE = 3
    MOTOR_CALIBRATION = 4
    ENCODER_INDEX_SEARCH = 6
    ENCODER_OFFSET_CALIBRATION = 7
    CLOSED_LOOP_CONTROL = 8
    LOCKIN_SPIN = 9
    ENCODER_DIR_FIND = 10
    HOMING = 11
    ENCODER_HALL_POLARITY_CALIBRATION = 12
    ENCODER_HALL_PHASE_CALIBRATION = 13


class ControlMode(enum.IntEnum):
    VOLTAGE_CONTROL = 0
    TORQUE_CONTROL = 1
    VELOCITY_CONTROL = 2
    POSITION_CONTROL = 3


class InputMode(enum.IntEnum):
    INACTIVE = 0
    PASSTHROUGH = 1


class ODriveError(enum.IntFlag):
    """``ODrive.Error`` (v0.6), the axis error of the heartbeat."""

    INITIALIZING = 0x1
    SYSTEM_LEVEL = 0x2
    TIMING_ERROR = 0x4
    MISSING_ESTIMATE = 0x8
    BAD_CONFIG = 0x10
    DRV_FAULT = 0x20
    MISSING_INPUT = 0x40
    DC_BUS_OVER_VOLTAGE = 0x100
    DC_BUS_UNDER_VOLTAGE = 0x200
    DC_BUS_OVER_CURRENT = 0x400
    DC_BUS_OVER_REGEN_CURRENT = 0x800
    CURRENT_LIMIT_VIOLATION = 0x1000
    MOTOR_OVER_TEMP = 0x2000
    INVERTER_OVER_TEMP = 0x4000
    VELOCITY_LIMIT_VIOLATION = 0x8000
    POSITION_LIMIT_VIOLATION = 0x10000
    WATCHDOG_TIMER_EXPIRED = 0x1000000
    ESTOP_REQUESTED = 0x2000000
    SPINOUT_DETECTED = 0x4000000
    BRAKE_RESISTOR_DISARMED = 0x8000000
    THERMISTOR_DISCONNECTED = 0x10000000
    CALIBRATION_ERROR = 0x40000000


def error_names(error: int) -> str:
    """The set bits of an axis error by name (unknown bits in hex)."""
    names = [e.name or "" for e in ODriveError if error & e]
    unknown = error & ~sum(ODriveError)
    return "|".join(names + ([f"{unknown:#x}"] if unknown else [])) or "none"


def frame_id(node_id: int, cmd: int) -> int:
    """The arbitration id of ``cmd`` for axis ``node_id``."""
    return node_id << 5 | cmd


def split_id(arbitration_id: int) -> tuple[int, int]:
    """(node_id, cmd_id) of an 11-bit id."""
    return arbitration_id >> 5, arbitration_id & 0x1F


_U32 = struct.Struct("<I")
_U32U32 = struct.Struct("<II")
_F32 = struct.Struct("<f")
F32_MAX = 3.4028234663852886e38
"""Largest finite float32: the largest set-point a Set_Input_Torque frame carries."""
_F32F32 = struct.Struct("<ff")
_HEARTBEAT = struct.Struct("<IBBBx")

LENGTHS = {
    Cmd.HEARTBEAT: 8,
    Cmd.GET_ENCODER_ESTIMATES: 8,
    Cmd.SET_AXIS_STATE: 4,
    Cmd.SET_CONTROLLER_MODE: 8,
    Cmd.SET_INPUT_TORQUE: 4,
    Cmd.CLEAR_ERRORS: 1,
}
"""DLC of each frame used here (``can-protocol``, "Messages")."""


def _frame(node_id: int, cmd: Cmd, data: bytes) -> can.Message:
    return can.Message(arbitration_id=frame_id(node_id, cmd), is_extended_id=False, dlc=len(data), data=data)


def set_input_torque(node_id: int, torque_Nm: float) -> can.Message:
    """Set_Input_Torque: the motor-side torque set-point [N·m] (float32)."""
    return _frame(node_id, Cmd.SET_INPUT_TORQUE, _F32.pack(torque_Nm))


def set_axis_state(node_id: int, state: AxisState) -> can.Message:
    return _frame(node_id, Cmd.SET_AXIS_STATE, _U32.pack(state))


def set_controller_mode(node_id: int, control_mode: ControlMode, input_mode: InputMode) -> can.Message:
    return _frame(node_id, Cmd.SET_CONTROLLER_MODE, _U32U32.pack(control_mode, input_mode))


def clear_errors(node_id: int) -> can.Message:
    return _frame(node_id, Cmd.CLEAR_ERRORS, b"\x00")


@dataclass(frozen=True, slots=True)
class Heartbeat:
    axis_error: int
    axis_state: int
    procedure_result: int
    trajectory_done: bool


def heartbeat(node_id: int, beat: Heartbeat) -> can.Message:
    data = _HEARTBEAT.pack(beat.axis_error, beat.axis_state, beat.procedure_result, int(beat.trajectory_done))
    return _frame(node_id, Cmd.HEARTBEAT, data)


def decode_heartbeat(data: bytes | bytearray) -> Heartbeat:
    error, state, result, done = _HEARTBEAT.unpack(data)
    return Heartbeat(error, state, result, bool(done & 1))


def encoder_estimates(node_id: int, pos_rev: float, vel_rev_s: float) -> can.Message:
    return _frame(node_id, Cmd.GET_ENCODER_ESTIMATES, _F32F32.pack(pos_rev, vel_rev_s))


def decode_encoder_estimates(data: bytes | bytearray) -> tuple[float, float]:
    """(position [rev], velocity [rev/s])."""
    pos, vel = _F32F32.unpack(data)
    return pos, vel


def decode_u32(data: bytes | bytearray) -> int:
    value: int = _U32.unpack_from(data)[0]
    return value


def decode_u32_u32(data: bytes | bytearray) -> tuple[int, int]:
    a, b = _U32U32.unpack(data)
    return a, b


def decode_f32(data: bytes | bytearray) -> float:
    value: float = _F32.unpack(data)[0]
    return value


def load_database() -> cantools.database.can.Database:
    """``odrive_cansimple.dbc`` (nodes 0..7), for reading logs with cantools."""
    text = resources.files("controller_service.service.drives").joinpath("odrive_cansimple.dbc").read_text(encoding="utf-8")
    db = cantools.database.load_string(text, database_format="dbc", strict=True)
    assert isinstance(db, cantools.database.can.Database)
    return db
