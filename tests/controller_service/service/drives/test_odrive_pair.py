"""The service's ODrive CAN Simple profile: bring-up, paired estimates, health, SAFE_STOP, re-arm and
bad frames, through the unchanged ControlLoop on the virtual bus with a fake clock.

Frames are built with the codec (``odrive_can``), whose bytes ``test_odrive_can`` checks against the
specification; the fake drive side reads back what the service sent.
"""

from __future__ import annotations

import math
import uuid
from collections.abc import Iterator
from typing import Any

import can
import pytest

from can_protocol import CanProtocol, ControllerHeartbeat, PoseMeasurement, StopReason
from controller_service.service.config import ServiceConfig
from controller_service.service.drives import drive_can_filters
from controller_service.service.drives import odrive_can as od
from controller_service.service.loop import ControlLoop
from controller_service.service.states import ControllerState

T = 0.01
RIGHT, LEFT = 0, 1


class FakeClock:
    def __init__(self) -> None:
        self.t_s = 100.0

    def __call__(self) -> float:
        return self.t_s


def config(**odrive: Any) -> ServiceConfig:
    return ServiceConfig.from_dict(
        {
            "control": {"period_s": T, "check_period": False, "reference": "slow-circle"},
            "pose": {"source": "odometry", "initial_axle_x_m": -0.2, "initial_axle_y_m": 0.05},
            "logging": {"status_interval_s": 0},
            "safety": {"feedback_timeout_s": 0.1, "recovery_sets": 3},
            "drive": {"profile": "odrive", "odrive": {"gear_ratio": 2.0, "max_pair_skew_s": 0.002, **odrive}},
        }
    )


class Axes:
    """Both ODrive axes as the service sees them, and what the service sent to them."""

    def __init__(self, bus: can.BusABC, loop: ControlLoop, clock: FakeClock) -> None:
        self.bus, self.loop, self.clock = bus, loop, clock

    def deliver(self, *frames: can.Message) -> None:
        for frame in frames:
            frame.timestamp = self.clock.t_s
            self.loop.handle(frame)
        self.loop.poll()

    def beats(self, state: int = od.AxisState.CLOSED_LOOP_CONTROL, error_right: int = 0, error_left: int = 0) -> None:
        self.deliver(
            od.heartbeat(RIGHT, od.Heartbeat(error_right, state, 0, False)),
            od.heartbeat(LEFT, od.Heartbeat(error_left, state, 0, False)),
        )

    def estimates(self, wheel_speed_right_radps: float = 3.0, wheel_speed_left_radps: float = 3.0) -> None:
        """One set: each wheel's Get_Encoder_Estimates (motor side: gear 2, left mirrored)."""
        to_motor = 2.0 / (2.0 * math.pi)
        self.deliver(
            od.encoder_estimates(RIGHT, 0.0, wheel_speed_right_radps * to_motor),
            od.encoder_estimates(LEFT, 0.0, -wheel_speed_left_radps * to_motor),
        )
        self.clock.t_s += T

    def sent(self) -> list[tuple[int, int, bytes]]:
        """(node, cmd, data) of every ODrive frame the service sent since the last call."""
        out = []
        while (msg := self.bus.recv(0.0)) is not None:
            node, cmd = od.split_id(msg.arbitration_id)
            if msg.arbitration_id < 0x100:
                out.append((node, cmd, bytes(msg.data)))
        return out

    def torques(self) -> list[tuple[float, float]]:
        """The motor torques of each Set_Input_Torque pair sent since the last call."""
        values = [(node, od.decode_f32(data)) for node, cmd, data in self.sent() if cmd == od.Cmd.SET_INPUT_TORQUE]
        return [(values[i][1], values[i + 1][1]) for i in range(0, len(values), 2)]


@pytest.fixture
def axes() -> Iterator[Any]:
    channel = f"odrive-{uuid.uuid4().hex}"
    service_bus = can.Bus(interface="virtual", channel=channel)
    drive_bus = can.Bus(interface="virtual", channel=channel)
    clock = FakeClock()

    def make(**odrive: Any) -> Axes:
        loop = ControlLoop.from_config(config(**odrive), service_bus, clock=clock, wall_clock=clock)
        loop.start()
        return Axes(drive_bus, loop, clock)

    yield make
    service_bus.shutdown()
    drive_bus.shutdown()


def running(axes: Axes) -> None:
    axes.sent()
    axes.beats()
    axes.estimates()
    assert axes.loop.state is ControllerState.RUNNING
    axes.sent()


def test_bring_up_clears_errors_sets_torque_mode_and_requests_closed_loop(axes) -> None:
    a = axes()
    per_axis = [
        (od.Cmd.CLEAR_ERRORS, b"\x00"),
        (od.Cmd.SET_CONTROLLER_MODE, bytes.fromhex("0100000001000000")),
        (od.Cmd.SET_INPUT_TORQUE, bytes(4)),
        (od.Cmd.SET_AXIS_STATE, bytes.fromhex("08000000")),
    ]
    assert a.sent() == [(n, c, d) for n in (RIGHT, LEFT) for c, d in per_axis]


def test_sets_are_incomplete_until_both_axes_are_in_closed_loop(axes) -> None:
    a = axes()
    a.sent()
    a.estimates()
    assert a.torques() == [(0.0, 0.0)] and a.loop.state is ControllerState.INIT
    a.deliver(od.heartbeat(RIGHT, od.Heartbeat(0, od.AxisState.CLOSED_LOOP_CONTROL, 0, False)))
    a.estimates()
    assert a.torques() == [(0.0, 0.0)] and a.loop.incomplete_sets == 2
    a.beats()
    a.estimates()
    assert a.loop.state is ControllerState.RUNNING and a.loop.updates == 1
    [(m_right, m_left)] = a.torques()
    out = a.loop.last_output
    assert out is not None
    # Motor torque = direction * wheel torque / gear ratio (float32 on the wire).
    assert m_right == pytest.approx(out.tau_right_Nm / 2.0, rel=1e-6)
    assert m_left == pytest.approx(-out.tau_left_Nm / 2.0, rel=1e-6)


def test_the_two_wheels_estimates_pair_into_one_set(axes) -> None:
    a = axes()
    running(a)
    updates = a.loop.updates
    to_motor = 2.0 / (2.0 * math.pi)
    a.deliver(od.encoder_estimates(RIGHT, 0.0, 3.0 * to_motor))
    a.deliver(od.encoder_estimates(RIGHT, 0.0, 3.0 * to_motor))  # the first right one is superseded
    assert a.loop.updates == updates and a.torques() == []
    a.clock.t_s += 0.003  # later than max_pair_skew_s: no pair with the stale right estimate
    a.deliver(od.encoder_estimates(LEFT, 0.0, -3.0 * to_motor))
    assert a.loop.updates == updates
    a.deliver(od.encoder_estimates(RIGHT, 0.0, 3.0 * to_motor))
    assert a.loop.updates == updates + 1 and len(a.torques()) == 1
    assert a.loop.drives.unpaired == 2


def test_an_axis_error_is_a_drive_fault_then_zero_torque_then_idle(axes) -> None:
    a = axes()
    running(a)
    a.sent()
    a.beats(error_left=od.ODriveError.DC_BUS_UNDER_VOLTAGE)
    assert a.loop.state is ControllerState.SAFE_STOP and a.loop.reason is StopReason.DRIVE_FAULT
    detail = a.loop.state_machine.transitions[-1].detail
    assert "left wheel (node 1)" in detail and "DC_BUS_UNDER_VOLTAGE" in detail
    sent = a.sent()
    zero = (od.Cmd.SET_INPUT_TORQUE, bytes(4))
    idle = (od.Cmd.SET_AXIS_STATE, bytes.fromhex("01000000"))
    assert sent == [(RIGHT, *zero), (LEFT, *zero), (RIGHT, *idle), (LEFT, *idle)]
    a.estimates()
    assert a.torques() == [(0.0, 0.0)]


def test_a_recoverable_stop_re_arms_the_axes_and_recovers(axes) -> None:
    a = axes(rearm_after_s=0.05)
    running(a)
    a.beats(od.AxisState.IDLE, error_right=od.ODriveError.WATCHDOG_TIMER_EXPIRED)
    assert a.loop.reason is StopReason.DRIVE_FAULT
    a.sent()
    for _ in range(3):  # idle, error cleared by nobody yet: only the self-inflicted watchdog error
        a.estimates()
    a.clock.t_s += 0.05
    a.loop.poll()
    rearm = [(n, c) for n, c, _ in a.sent() if c != od.Cmd.SET_INPUT_TORQUE]
    assert rearm == [
        (n, c) for n in (RIGHT, LEFT) for c in (od.Cmd.CLEAR_ERRORS, od.Cmd.SET_CONTROLLER_MODE, od.Cmd.SET_AXIS_STATE)
    ]
    a.beats()  # back in closed loop, no error
    for _ in range(3):
        a.estimates()
    assert a.loop.state is ControllerState.RUNNING


def test_leaving_closed_loop_and_a_silent_heartbeat_are_faults(axes) -> None:
    a = axes()
    running(a)
    a.beats(od.AxisState.IDLE)
    assert a.loop.reason is StopReason.DRIVE_FAULT
    assert "left closed loop (state IDLE)" in a.loop.state_machine.transitions[-1].detail
    b = axes()
    running(b)
    b.clock.t_s += 0.31  # heartbeat_timeout_s = 0.3: the next set finds both heartbeats stale
    b.estimates()
    assert b.loop.reason in (StopReason.DRIVE_FAULT, StopReason.FEEDBACK_TIMEOUT)
    assert any("no heartbeat" in t.detail for t in b.loop.state_machine.transitions)


@pytest.mark.parametrize(
    ("frame", "reason"),
    [
        (
            can.Message(arbitration_id=od.frame_id(RIGHT, od.Cmd.GET_ENCODER_ESTIMATES), data=bytes(4), is_extended_id=False),
            "wrong length: DLC 4, 4 data bytes (expected 8)",
        ),
        (od.encoder_estimates(LEFT, 0.0, math.nan), "implausible velocity estimate"),
        (od.encoder_estimates(LEFT, 0.0, 1e4), "implausible velocity estimate"),
        (od.heartbeat(5, od.Heartbeat(0, od.AxisState.IDLE, 0, False)), "unexpected node 5"),
        (od.encoder_estimates(9, 0.0, 1.0), "unexpected node 9"),
        (
            can.Message(arbitration_id=od.frame_id(LEFT, od.Cmd.HEARTBEAT), data=bytes(7), is_extended_id=False),
            "wrong length: DLC 7, 7 data bytes (expected 8)",
        ),
        (
            can.Message(arbitration_id=od.frame_id(LEFT, od.Cmd.HEARTBEAT), data=bytes(8), dlc=7, is_extended_id=False),
            "wrong length: DLC 7, 8 data bytes (expected 8)",
        ),
    ],
)
def test_a_bad_frame_is_counted_with_its_reason_and_never_drives_a_torque(axes, frame: can.Message, reason: str) -> None:
    a = axes()
    running(a)
    a.sent()
    updates = a.loop.updates
    a.deliver(frame)
    assert a.loop.rejected() == {reason: 1}
    assert a.loop.updates == updates and a.torques() == []
    assert a.loop.state is ControllerState.RUNNING


def test_an_axis_that_booted_after_the_bring_up_is_asked_again(axes) -> None:
    a = axes(closed_loop_timeout_s=0.5)
    a.sent()
    a.clock.t_s += 2.0  # the drives come up long after the service
    a.beats(od.AxisState.IDLE)  # idle, no error: it never saw the bring-up
    again = [(n, c) for n, c, _ in a.sent()]
    assert again == [
        (n, c) for n in (RIGHT, LEFT) for c in (od.Cmd.SET_CONTROLLER_MODE, od.Cmd.SET_INPUT_TORQUE, od.Cmd.SET_AXIS_STATE)
    ]
    assert a.loop.state is ControllerState.INIT  # not a fault: the timeout counts from this heartbeat
    a.beats()
    a.estimates()
    assert a.loop.state is ControllerState.RUNNING
    b = axes(closed_loop_timeout_s=0.5)
    b.beats(od.AxisState.IDLE)
    b.clock.t_s += 0.6
    b.beats(od.AxisState.IDLE)  # still idle after the timeout: a fault
    assert b.loop.reason is StopReason.DRIVE_FAULT
    assert "not in closed loop 0.5 s after the request" in b.loop.state_machine.transitions[-1].detail


def test_the_repeated_bring_up_goes_out_right_after_the_heartbeat_that_asks_for_it(axes) -> None:
    """Through ``ControlLoop.step``, as ``run`` and the replay drive the loop: not at the loop's next
    timer (up to a heartbeat period later), so that live run and replay send it in the same place."""
    a = axes(closed_loop_timeout_s=0.5)
    a.loop.poll()
    a.sent()
    a.clock.t_s += 0.01
    assert a.loop.deadline_s > a.clock.t_s  # none of the loop's own timers is due
    beat = od.heartbeat(RIGHT, od.Heartbeat(0, od.AxisState.IDLE, 0, False))
    beat.timestamp = a.clock.t_s
    a.loop.step(beat)
    assert [(n, c) for n, c, _ in a.sent()] == [
        (RIGHT, c) for c in (od.Cmd.SET_CONTROLLER_MODE, od.Cmd.SET_INPUT_TORQUE, od.Cmd.SET_AXIS_STATE)
    ]


def test_odrive_commands_from_another_sender_are_a_second_controller(axes) -> None:
    a = axes()
    running(a)
    a.deliver(od.set_input_torque(LEFT, 0.7))  # a frame only this service should send
    assert a.loop.reason is StopReason.SECOND_CONTROLLER
    assert "SET_INPUT_TORQUE frame from another sender" in a.loop.state_machine.transitions[-1].detail


def test_the_kernel_filters_pass_both_axes_and_the_projects_frames() -> None:
    protocol = CanProtocol()
    filters = drive_can_filters(config(), protocol)
    passes = lambda can_id: any(can_id & f["can_mask"] == f["can_id"] & f["can_mask"] for f in filters)  # noqa: E731
    assert all(passes(od.frame_id(n, c)) for n in (RIGHT, LEFT) for c in od.Cmd)
    assert passes(protocol.frame_id(PoseMeasurement)) and passes(protocol.frame_id(ControllerHeartbeat))
    assert not passes(od.frame_id(5, od.Cmd.HEARTBEAT))


@pytest.mark.parametrize("gear_ratio", [0.01, 2.0, 1000.0])
@pytest.mark.parametrize(("tau_right_Nm", "tau_left_Nm"), [(1e40, -1e40), (-1e300, 3.0), (0.0, -0.0)])
def test_the_motor_torque_on_the_wire_is_a_finite_float32_whatever_the_wheel_torque(
    axes, gear_ratio: float, tau_right_Nm: float, tau_left_Nm: float
) -> None:
    """Set_Input_Torque carries a float32: beyond its range the wheel torque saturates (counted as
    saturated by the loop, which freezes the adaptation) instead of raising out of the loop."""
    a = axes(gear_ratio=gear_ratio)
    drives = a.loop.drives
    assert drives.tau_max_Nm == od.F32_MAX * gear_ratio
    assert a.loop.application.tau_max_Nm == min(drives.tau_max_Nm, a.loop.config.law.tau_max_Nm)
    motor = [od.decode_f32(bytes(f.data)) for f in drives.torque_frames(tau_right_Nm, tau_left_Nm)]
    signed = ((tau_right_Nm, 1), (tau_left_Nm, -1))  # the left axis is mirrored
    expected = [max(-od.F32_MAX, min(od.F32_MAX, tau / gear_ratio)) * sign for tau, sign in signed]
    assert all(math.isfinite(m) for m in motor)
    assert motor == pytest.approx(expected, rel=1e-6)
    assert [math.copysign(1.0, m) for m in motor if m == 0.0] == [1.0] * sum(m == 0.0 for m in motor)  # no -0.0
