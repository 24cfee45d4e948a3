"""The ``odrive`` profile: two ODrive axes (one node per wheel) over CAN Simple.

Bring-up (``start``, no answer awaited; the heartbeat shows the result): Clear_Errors,
Set_Controller_Mode (TORQUE_CONTROL, PASSTHROUGH), Set_Input_Torque 0, Set_Axis_State
CLOSED_LOOP_CONTROL, per axis. Cyclic: one Set_Input_Torque per axis per torque set (it also
feeds the axis watchdog). Feedback: each axis's Get_Encoder_Estimates, streamed by the drive at
its configured rate; the two wheels' estimates make one feedback set when the second arrives
within ``max_pair_skew_s`` of the first (by frame timestamp): a wheel's estimate superseded by a
newer one of the same wheel before its partner came is dropped (counted ``unpaired``). Sets are
not ``ready`` (zero torque, no law update) until both heartbeats show CLOSED_LOOP_CONTROL; an armed
axis whose heartbeat shows it idle without error (it booted after the bring-up) is asked again.

Health: the heartbeat's axis error non-zero, an axis out of closed loop once it was in it (or
not in it within ``closed_loop_timeout_s`` of the request), or a heartbeat older than
``heartbeat_timeout_s`` is a fault. On SAFE_STOP: zero torque, then IDLE. In a recoverable
SAFE_STOP the axes are re-armed (Clear_Errors, CLOSED_LOOP_CONTROL) ``rearm_after_s`` after the
stop while their heartbeats show no error other than WATCHDOG_TIMER_EXPIRED (caused by the
controller itself); the loop's recovery then counts valid sets as usual.

The protocol has no integrity protection beyond the CAN CRC, so every frame is checked for
length, finiteness and plausibility (``max_speed_radps``); a refused frame is counted with its
reason and dropped. Estimates or heartbeats from a node that is not one of the two wheels are
counted as ``unexpected node``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import can

from can_protocol import EncoderFeedback, FrameReceiver
from can_protocol.messages import ControllerState
from controller_service.service.config import ODriveConfig
from controller_service.service.drives import odrive_can as od
from controller_service.service.drives.base import (
    HEALTHY,
    DriveBringUpError,
    DriveCondition,
    DriveEvent,
    DrivePair,
    localization_event,
)

WHEELS = ("right", "left")
_SELF_INFLICTED = od.ODriveError.WATCHDOG_TIMER_EXPIRED
_DRIVE_TO_HOST = (od.Cmd.HEARTBEAT, od.Cmd.GET_ENCODER_ESTIMATES)
_HOST_TO_DRIVE = (od.Cmd.CLEAR_ERRORS, od.Cmd.SET_CONTROLLER_MODE, od.Cmd.SET_INPUT_TORQUE, od.Cmd.SET_AXIS_STATE)


class _Axis:
    """What the pair knows of one wheel's axis."""

    def __init__(self, wheel: str, node_id: int, direction: int, gear_ratio: float) -> None:
        self.wheel = wheel
        self.node_id = node_id
        self.torque_scale = direction / gear_ratio  # motor torque per wheel torque
        self.tau_max_Nm = od.F32_MAX * gear_ratio
        """The wheel torque [N·m] of the largest finite float32 motor torque."""
        self.speed_scale = direction * 2.0 * math.pi / gear_ratio  # wheel rad/s per motor rev/s
        self.beat: od.Heartbeat | None = None
        self.beat_s = -math.inf
        self.closed_loop_since_arming = False
        self.idle_since_arming_s: float | None = None
        """When a heartbeat first showed the axis idle (no error) after arming: the request is repeated."""
        self.repeat_request = False
        self.speed: float | None = None
        """The latest estimate not yet paired [rad/s at the wheel], and its timestamp."""
        self.speed_stamp = 0.0

    def name(self) -> str:
        return f"{self.wheel} wheel (node {self.node_id})"


class ODrivePair(DrivePair):
    profile = "odrive"

    def __init__(self, config: ODriveConfig, localization: FrameReceiver) -> None:
        super().__init__()
        self.config = config
        self._localization = localization
        self._axes = (
            _Axis("right", config.node_id_right, config.direction_right, config.gear_ratio),
            _Axis("left", config.node_id_left, config.direction_left, config.gear_ratio),
        )
        self.tau_max_Nm = min(axis.tau_max_Nm for axis in self._axes)
        self._routes: dict[int, tuple[_Axis, od.Cmd]] = {}
        for axis in self._axes:
            for cmd in _DRIVE_TO_HOST:
                self._routes[od.frame_id(axis.node_id, cmd)] = (axis, cmd)
        self._armed = False
        self._armed_s = -math.inf
        self._stopped_s: float | None = None
        self._can_recover = False
        self.unpaired = 0

    # -- bring-up and arming --------------------------------------------------------------
    def _arm_frames(self, now: float) -> list[can.Message]:
        self._armed, self._armed_s, self._stopped_s = True, now, None
        frames: list[can.Message] = []
        for axis in self._axes:
            axis.closed_loop_since_arming = False
            axis.idle_since_arming_s = None
            axis.repeat_request = False
            frames += [
                od.clear_errors(axis.node_id),
                od.set_controller_mode(axis.node_id, od.ControlMode.TORQUE_CONTROL, od.InputMode.PASSTHROUGH),
                od.set_input_torque(axis.node_id, 0.0),
                od.set_axis_state(axis.node_id, od.AxisState.CLOSED_LOOP_CONTROL),
            ]
        return frames

    def replay_start(self, logged: Sequence[can.Message], now: float) -> Sequence[can.Message]:
        return self._arm_frames(now)

    def is_own(self, msg: can.Message) -> bool:
        node, cmd = od.split_id(msg.arbitration_id)
        return not msg.is_extended_id and cmd in _HOST_TO_DRIVE and any(a.node_id == node for a in self._axes)

    def torque_values(self, msg: can.Message) -> list[float] | None:
        node, cmd = od.split_id(msg.arbitration_id)
        if msg.is_extended_id or cmd != od.Cmd.SET_INPUT_TORQUE or len(msg.data) != 4:
            return None
        for axis in self._axes:
            if axis.node_id == node:
                return [od.decode_f32(msg.data) / axis.torque_scale]
        return None

    def start(self, bus: can.BusABC, now: float, frame_log: Callable[[can.Message], object] | None = None) -> None:
        for frame in self._arm_frames(now):
            try:
                bus.send(frame)
            except can.CanError as error:
                raise DriveBringUpError(f"odrive bring-up: sending {frame.arbitration_id:#05x} failed: {error}") from None
            if frame_log is not None:
                frame_log(frame)

    def on_state(self, new: ControllerState, can_recover: bool, now: float) -> Sequence[can.Message]:
        if new is not ControllerState.SAFE_STOP:
            return ()
        was_armed = self._armed
        self._armed, self._stopped_s, self._can_recover = False, now, can_recover
        self.deadline_s = now + self.config.rearm_after_s if can_recover else math.inf
        if not was_armed:  # idle already (stopped before, or shut down)
            return ()
        return [*self.torque_frames(0.0, 0.0), *(od.set_axis_state(a.node_id, od.AxisState.IDLE) for a in self._axes)]

    def poll(self, now: float, state: ControllerState) -> Sequence[can.Message]:
        if self._armed:
            return self._repeat_requests()
        if state is not ControllerState.SAFE_STOP or not self._can_recover:
            self.deadline_s = math.inf
            return ()
        errors = [a.beat.axis_error & ~_SELF_INFLICTED for a in self._axes if a.beat is not None]
        if len(errors) < len(self._axes) or any(errors):
            self.deadline_s = now + self.config.rearm_after_s
            return ()
        self.deadline_s = math.inf
        return self._arm_frames(now)

    def _repeat_requests(self) -> list[can.Message]:
        """CLOSED_LOOP_CONTROL again for an armed axis whose heartbeat shows it idle without error (it
        booted after the bring-up, or missed the request)."""
        self.deadline_s = math.inf
        frames: list[can.Message] = []
        for axis in self._axes:
            if axis.repeat_request:
                axis.repeat_request = False
                frames += [
                    od.set_controller_mode(axis.node_id, od.ControlMode.TORQUE_CONTROL, od.InputMode.PASSTHROUGH),
                    od.set_input_torque(axis.node_id, 0.0),
                    od.set_axis_state(axis.node_id, od.AxisState.CLOSED_LOOP_CONTROL),
                ]
        return frames

    def stop_frames(self) -> Sequence[can.Message]:
        self._armed = False
        return [od.set_axis_state(a.node_id, od.AxisState.IDLE) for a in self._axes]

    # -- frames out -----------------------------------------------------------------------
    def torque_frames(self, tau_right_Nm: float, tau_left_Nm: float) -> Sequence[can.Message]:
        right, left = self._axes
        limit = self.tau_max_Nm  # a float32 set-point, finite: a torque beyond it would not pack
        tau_right_Nm = max(-limit, min(limit, tau_right_Nm))
        tau_left_Nm = max(-limit, min(limit, tau_left_Nm))
        return (
            od.set_input_torque(right.node_id, tau_right_Nm * right.torque_scale + 0.0),  # + 0.0: no -0.0 on the wire
            od.set_input_torque(left.node_id, tau_left_Nm * left.torque_scale + 0.0),
        )

    # -- frames in ------------------------------------------------------------------------
    def decode(self, msg: can.Message, now: float) -> DriveEvent | None:
        if msg.is_extended_id or msg.is_error_frame:
            return None
        route = self._routes.get(msg.arbitration_id)
        if route is None:
            if self.is_own(msg):
                name = od.Cmd(od.split_id(msg.arbitration_id)[1]).name
                return DriveEvent(f"odrive.{name}", foreign=(name, "not sent by this service"))
            native = localization_event(self._localization, msg)
            if native is not None:
                return native
            node, cmd = od.split_id(msg.arbitration_id)
            if cmd in _DRIVE_TO_HOST and not msg.is_remote_frame:
                return self.reject(f"odrive.{od.Cmd(cmd).name}", f"unexpected node {node}")
            return None
        axis, cmd = route
        label = f"odrive.{cmd.name}"
        if msg.is_remote_frame:
            return DriveEvent(label + " (RTR)")
        data = msg.data
        if len(data) != od.LENGTHS[cmd] or msg.dlc != od.LENGTHS[cmd]:
            return self.reject(label, f"wrong length: DLC {msg.dlc}, {len(data)} data bytes (expected {od.LENGTHS[cmd]})")
        if cmd is od.Cmd.HEARTBEAT:
            return self._on_heartbeat(axis, od.decode_heartbeat(data), now, label)
        return self._on_estimates(axis, data, msg.timestamp, now, label)

    def _on_heartbeat(self, axis: _Axis, beat: od.Heartbeat, now: float, label: str) -> DriveEvent:
        axis.beat, axis.beat_s = beat, now
        if beat.axis_state == od.AxisState.CLOSED_LOOP_CONTROL and self._armed:
            axis.closed_loop_since_arming = True
        elif self._armed and not axis.closed_loop_since_arming and beat.axis_state == od.AxisState.IDLE and not beat.axis_error:
            if axis.idle_since_arming_s is None:
                axis.idle_since_arming_s = now
            axis.repeat_request = True
            self.deadline_s = now
        return DriveEvent(label, condition=self._condition(now))

    def _axis_fault(self, axis: _Axis, now: float) -> str | None:
        beat = axis.beat
        if now - axis.beat_s > self.config.heartbeat_timeout_s:
            return f"odrive {axis.name()}: no heartbeat for {now - axis.beat_s:.3g} s" if beat is not None else None
        assert beat is not None
        state = od.AxisState(beat.axis_state).name if beat.axis_state in od.AxisState._value2member_map_ else beat.axis_state
        if beat.axis_error:
            return f"odrive {axis.name()}: axis error {beat.axis_error:#x} ({od.error_names(beat.axis_error)}), state {state}"
        if self._armed and beat.axis_state != od.AxisState.CLOSED_LOOP_CONTROL:
            if axis.closed_loop_since_arming:
                return f"odrive {axis.name()}: left closed loop (state {state})"
            # Counted from the request, or from the first heartbeat after it (a drive that booted late).
            since = max(self._armed_s, axis.idle_since_arming_s if axis.idle_since_arming_s is not None else -math.inf)
            if now - since > self.config.closed_loop_timeout_s:
                timeout_s = self.config.closed_loop_timeout_s
                return f"odrive {axis.name()}: not in closed loop {timeout_s} s after the request (state {state})"
        return None

    def _condition(self, now: float) -> DriveCondition:
        faults = [f for a in self._axes if (f := self._axis_fault(a, now)) is not None]
        return DriveCondition("; ".join(faults)) if faults else HEALTHY

    def _on_estimates(self, axis: _Axis, data: bytes | bytearray, stamp: float, now: float, label: str) -> DriveEvent:
        _, vel_rev_s = od.decode_encoder_estimates(data)
        speed = vel_rev_s * axis.speed_scale
        if not math.isfinite(speed) or abs(speed) > self.config.max_speed_radps:
            return self.reject(label, "implausible velocity estimate")
        if axis.speed is not None:
            self.unpaired += 1  # superseded before its partner came
        axis.speed, axis.speed_stamp = speed, stamp
        right, left = self._axes
        if right.speed is None or left.speed is None:
            return DriveEvent(label)
        other = left if axis is right else right
        if stamp - other.speed_stamp > self.config.max_pair_skew_s:
            self.unpaired += 1
            other.speed = None
            return DriveEvent(label)
        feedback = EncoderFeedback(right.speed, left.speed)
        right.speed = left.speed = None
        condition = self._condition(now)
        ready = self._armed and all(
            a.beat is not None and a.beat.axis_state == od.AxisState.CLOSED_LOOP_CONTROL for a in self._axes
        )
        return DriveEvent(label, feedback=feedback, ready=ready, condition=condition)
