"""The ODrive CAN Simple codec against the specification and against the shipped DBC (cantools).

Hand-checked frames (ODrive docs, page ``can-protocol``, "Messages"; id = node_id << 5 | cmd_id,
little-endian, IEEE-754 float32):

* Set_Input_Torque, node 1, 0.5 N·m: id 0x02E, 00 00 00 3F (0.5f = 0x3F000000).
* Set_Axis_State, node 0, CLOSED_LOOP_CONTROL (8): id 0x007, 08 00 00 00.
* Set_Controller_Mode, node 1, TORQUE_CONTROL (1) / PASSTHROUGH (1): id 0x02B, 01 00 00 00 01 00 00 00.
* Clear_Errors, node 0: id 0x018, 00.
* Heartbeat, node 1, axis error WATCHDOG_TIMER_EXPIRED (0x01000000), state IDLE (1): id 0x021,
  00 00 00 01 01 00 00 00.
* Get_Encoder_Estimates, node 0, 1.5 rev, -2 rev/s: id 0x009, 00 00 C0 3F 00 00 00 C0.
"""

from __future__ import annotations

import math

import can
import pytest

from controller_service.service.drives import odrive_can as od


@pytest.mark.parametrize(
    ("frame", "arbitration_id", "data"),
    [
        (od.set_input_torque(1, 0.5), 0x02E, "0000003f"),
        (od.set_axis_state(0, od.AxisState.CLOSED_LOOP_CONTROL), 0x007, "08000000"),
        (od.set_controller_mode(1, od.ControlMode.TORQUE_CONTROL, od.InputMode.PASSTHROUGH), 0x02B, "0100000001000000"),
        (od.clear_errors(0), 0x018, "00"),
        (
            od.heartbeat(1, od.Heartbeat(od.ODriveError.WATCHDOG_TIMER_EXPIRED, od.AxisState.IDLE, 0, False)),
            0x021,
            "0000000101000000",
        ),
        (od.encoder_estimates(0, 1.5, -2.0), 0x009, "0000c03f000000c0"),
    ],
)
def test_frames_match_the_specification(frame: can.Message, arbitration_id: int, data: str) -> None:
    assert frame.arbitration_id == arbitration_id and not frame.is_extended_id
    assert bytes(frame.data).hex() == data and frame.dlc == len(bytes.fromhex(data))


@pytest.mark.parametrize("node", [0, 1, 7])
@pytest.mark.parametrize("pos_rev, vel_rev_s", [(0.0, 0.0), (12.25, -3.5), (-1e4, 123.456)])
def test_estimates_agree_with_the_dbc(node: int, pos_rev: float, vel_rev_s: float) -> None:
    db = od.load_database()
    frame = od.encoder_estimates(node, pos_rev, vel_rev_s)
    decoded = db.decode_message(frame.arbitration_id, frame.data)
    assert decoded["Pos_Estimate"] == pytest.approx(pos_rev, rel=1e-6)
    assert decoded["Vel_Estimate"] == pytest.approx(vel_rev_s, rel=1e-6)
    assert od.decode_encoder_estimates(frame.data) == pytest.approx((decoded["Pos_Estimate"], decoded["Vel_Estimate"]))


@pytest.mark.parametrize("node", [0, 5])
def test_commands_and_heartbeat_agree_with_the_dbc(node: int) -> None:
    db = od.load_database()
    torque = db.decode_message(*_id_data(od.set_input_torque(node, -1.25)))
    assert torque == {"Input_Torque": -1.25}
    mode = db.decode_message(*_id_data(od.set_controller_mode(node, od.ControlMode.TORQUE_CONTROL, od.InputMode.PASSTHROUGH)))
    assert mode == {"Control_Mode": "TORQUE_CONTROL", "Input_Mode": "PASSTHROUGH"}
    state = db.decode_message(*_id_data(od.set_axis_state(node, od.AxisState.IDLE)))
    assert state == {"Axis_Requested_State": "IDLE"}
    beat = od.Heartbeat(0x1000 | 0x20, od.AxisState.CLOSED_LOOP_CONTROL, 0, True)
    decoded = db.decode_message(*_id_data(od.heartbeat(node, beat)), decode_choices=False)
    assert decoded == {"Axis_Error": 0x1020, "Axis_State": 8, "Procedure_Result": 0, "Trajectory_Done_Flag": 1}
    assert od.decode_heartbeat(db.encode_message(f"Axis{node}_Heartbeat", decoded)) == beat


def _id_data(frame: can.Message) -> tuple[int, bytes]:
    return frame.arbitration_id, bytes(frame.data)


def test_every_dbc_message_has_the_specified_id_and_length() -> None:
    names = {
        "Heartbeat": od.Cmd.HEARTBEAT,
        "Set_Axis_State": od.Cmd.SET_AXIS_STATE,
        "Get_Encoder_Estimates": od.Cmd.GET_ENCODER_ESTIMATES,
        "Set_Controller_Mode": od.Cmd.SET_CONTROLLER_MODE,
        "Set_Input_Torque": od.Cmd.SET_INPUT_TORQUE,
        "Clear_Errors": od.Cmd.CLEAR_ERRORS,
    }
    db = od.load_database()
    assert len(db.messages) == 8 * len(names)
    for message in db.messages:
        axis, _, name = message.name.partition("_")
        node = int(axis.removeprefix("Axis"))
        assert message.frame_id == od.frame_id(node, names[name])
        assert message.length == od.LENGTHS[names[name]]


def test_error_names_name_each_bit() -> None:
    assert od.error_names(0) == "none"
    assert od.error_names(od.ODriveError.WATCHDOG_TIMER_EXPIRED | od.ODriveError.DRV_FAULT) == "DRV_FAULT|WATCHDOG_TIMER_EXPIRED"
    assert od.error_names(0x80000000) == "0x80000000"
    assert od.split_id(0x02E) == (1, od.Cmd.SET_INPUT_TORQUE)
    assert math.isnan(od.decode_f32(od.set_input_torque(0, math.nan).data))
