"""The protocols the emulated drive pair speaks: one interface, a profile per protocol.

The drive emulator (``robot_hil.drive_emulator``) owns the plant FMU, the cycle, the clock and
the wire effects (loss, delay); a profile turns the plant's wheel speeds into the frames its
drives send, takes the torque frames its drives receive, and says what torque the drives apply
(their watchdog, their state machine). The profiles mirror the service's
(``controller_service.service.drives``): ``native``, ``odrive`` (here) and ``cia402``
(``robot_hil.emulated_cia402``, on canopen's LocalNode).

The trace keeps one vocabulary for all: ``DriveState`` (READY, ENABLED, FAULT) and ``DriveFault``
flags, CMD_TIMEOUT for any watchdog (command timeout, ODrive watchdog, CiA 402 heartbeat consumer).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import Counter, deque
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import can

from can_protocol import CanProtocol, DriveFault, DriveState, DriveStatus, E2EStatus, EncoderFeedback, TorqueCommand
from controller_service.service.drives import odrive_can as od

if TYPE_CHECKING:
    from robot_hil.drive_emulator import DriveConfig

Frames = list[tuple[str, can.Message]]
"""Frames to send, each with the name it is counted under."""

DRIVE_PROFILES = ("native", "odrive", "cia402")
INTERLEAVED_LIMIT = 3
"""Out-of-sequence torque frames (good CRC, counter REPEATED or WRONGSEQUENCE) that mean two senders ..."""
INTERLEAVED_WINDOW_CYCLES = 10
"""... when they come within this many control periods (one source with loss or one duplicate does not reach it)."""
_OUT_OF_SEQUENCE = frozenset({E2EStatus.REPEATED, E2EStatus.WRONGSEQUENCE})
LOCKSTEP_HEARTBEAT_TIMEOUT_S = 60.0
"""The service's drive-heartbeat and enable timeouts in lockstep [s] (the largest allowed): see ``service_drive_table``."""
SDO_TIMEOUT_S = 2.0
"""The rig's SDO timeout [s]: the emulated drives answer from a Python process that a loaded machine or a VM may stall."""
BOOT_TIMEOUT_S = 120.0
"""The rig's drive process may start long after the service (an FMU and a CANopen stack in a slow VM)."""
MASTER_HEARTBEAT_S = 0.01
"""The CiA 402 master heartbeat period the rig configures [s] (a common 10 ms)."""
CONSUMER_TIME_MIN_S = 0.25
"""The shortest CiA 402 heartbeat consumer time the rig configures [s]: the consumer runs on wall
time even in lockstep, where a slow machine (a VM) may delay the service's heartbeat."""


@dataclass(frozen=True)
class Applied:
    """The torque the drives apply over the next step [N·m at the wheel], their state and flags."""

    tau_right_Nm: float
    tau_left_Nm: float
    state: int
    flags: int


def limit(tau_right_Nm: float, tau_left_Nm: float, limit_Nm: float, state: int, flags: int) -> Applied:
    """Each wheel clamped to ±limit_Nm (TORQUE_LIMITED when it bit)."""
    tau_r = min(max(tau_right_Nm, -limit_Nm), limit_Nm)
    tau_l = min(max(tau_left_Nm, -limit_Nm), limit_Nm)
    if tau_r != tau_right_Nm or tau_l != tau_left_Nm:
        flags |= DriveFault.TORQUE_LIMITED
    return Applied(tau_r, tau_l, state, flags)


class EmulatedPair(ABC):
    """One protocol of the emulated drive pair (both wheels)."""

    profile: str = ""
    command_name: str = ""
    """What a torque frame is counted as."""
    feedback_names: frozenset[str] = frozenset()
    """What the feedback frames are counted as (a delayed one still triggers an answer)."""

    def __init__(self, cmd_timeout_s: float, tau_max_Nm: float) -> None:
        self.cmd_timeout_s = cmd_timeout_s
        self.tau_max_Nm = tau_max_Nm
        self.received: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()
        self.sent: Counter[str] = Counter()
        """Frames the profile sent itself (answers, frames on events), besides those the emulator sends."""
        self.reply: can.BusABC | None = None
        """The bus answers go to directly (``attach``)."""
        self.command = TorqueCommand(0.0, 0.0)
        """The latest torque set-points received [N·m at the wheel] (the trace's cmd columns)."""

    @abstractmethod
    def is_command(self, msg: can.Message) -> bool:
        """True for a frame that carries torque set-points to these drives (the wire may lose it)."""

    @abstractmethod
    def handle(self, msg: can.Message, now_s: float) -> str | None:
        """One received frame at drive time ``now_s``: "command" when it completed this cycle's torque
        command, else None. Sends any answer (e.g. SDO) itself through ``reply``."""

    @abstractmethod
    def feedback(
        self, wheel_speed_right_radps: float, wheel_speed_left_radps: float, phi_right_rad: float, phi_left_rad: float
    ) -> Frames:
        """The frames that carry the measured wheel speeds [rad/s] and angles [rad] (the controller's trigger)."""

    @abstractmethod
    def applied(self, now_s: float) -> Applied:
        """What the drives apply over the next step (watchdog, state machine, limits)."""

    @abstractmethod
    def status(self, applied: Applied, changed: bool, periodic: bool, now_s: float) -> Frames:
        """Status frames for this cycle: ``changed`` when state or flags changed, ``periodic`` at the status period."""

    def on_plant_fault(self) -> Frames:
        """Frames to send when the plant refused a step (the drives' fault report)."""
        return []

    @abstractmethod
    def inject_fault(self) -> Frames:
        """A hardware fault (over-current) from now on, latched until the protocol resets it; the frames that report it."""

    def attach(self, bus: can.BusABC) -> None:
        """The bus the drives are on (the emulator's)."""
        self.reply = bus


class NativePair(EmulatedPair):
    """The project's own protocol: TorqueCommand in, EncoderFeedback and DriveStatus out (E2E).

    Torque frames from two senders (their alive counters interleave: ``INTERLEAVED_LIMIT``
    out-of-sequence frames within ``INTERLEAVED_WINDOW_CYCLES`` periods) latch zero torque with
    INTERLEAVED_COMMANDS, as a drive must not follow two controllers.
    """

    profile = "native"
    command_name = "TorqueCommand"
    feedback_names = frozenset({"EncoderFeedback"})

    def __init__(self, cmd_timeout_s: float, tau_max_Nm: float, protocol: CanProtocol, period_s: float) -> None:
        super().__init__(cmd_timeout_s, tau_max_Nm)
        self._interleave_window_s = INTERLEAVED_WINDOW_CYCLES * period_s
        self._out_of_sequence: deque[float] = deque(maxlen=INTERLEAVED_LIMIT)
        """Drive times of the latest out-of-sequence torque frames."""
        self.interleaved = False
        """Latched: torque frames from more than one sender were seen."""
        self._sender = protocol.sender()
        self._receiver = protocol.receiver()
        self._torque_id = protocol.frame_id(TorqueCommand)
        self._t_cmd_s: float | None = None
        self._e2e_error = False
        self._overcurrent = False

    def is_command(self, msg: can.Message) -> bool:
        return msg.arbitration_id == self._torque_id and not msg.is_extended_id

    def handle(self, msg: can.Message, now_s: float) -> str | None:
        decoded = self._receiver.decode(msg)
        if decoded is None:
            return None
        value = decoded.value
        if value is None:
            self._e2e_error = True
            self.rejected[decoded.status.name] += 1
            if decoded.message_type is TorqueCommand and decoded.status in _OUT_OF_SEQUENCE:
                self._on_out_of_sequence(now_s)
            return None
        self.received[type(value).__name__] += 1
        if isinstance(value, TorqueCommand):
            self.command, self._t_cmd_s = value, now_s
            return "command"
        return None

    def feedback(
        self, wheel_speed_right_radps: float, wheel_speed_left_radps: float, phi_right_rad: float, phi_left_rad: float
    ) -> Frames:
        return [("EncoderFeedback", self._sender.encode(EncoderFeedback(wheel_speed_right_radps, wheel_speed_left_radps)))]

    def _on_out_of_sequence(self, now_s: float) -> None:
        seen = self._out_of_sequence
        seen.append(now_s)
        if len(seen) == INTERLEAVED_LIMIT and now_s - seen[0] < self._interleave_window_s - 1e-9:
            self.interleaved = True

    def applied(self, now_s: float) -> Applied:
        flags = DriveFault.E2E_ERROR if self._e2e_error else 0
        self._e2e_error = False
        if self.interleaved:
            return Applied(0.0, 0.0, DriveState.FAULT, flags | DriveFault.INTERLEAVED_COMMANDS)
        if self._overcurrent:
            return Applied(0.0, 0.0, DriveState.FAULT, flags | DriveFault.OVERCURRENT)
        if self._t_cmd_s is None:
            return Applied(0.0, 0.0, DriveState.READY, flags)
        # The tolerance keeps k*T - j*T == timeout (lockstep time) from tripping on rounding.
        if now_s - self._t_cmd_s > self.cmd_timeout_s + 1e-9:
            return Applied(0.0, 0.0, DriveState.FAULT, flags | DriveFault.CMD_TIMEOUT)
        return limit(self.command.tau_right_Nm, self.command.tau_left_Nm, self.tau_max_Nm, DriveState.ENABLED, flags)

    def status(self, applied: Applied, changed: bool, periodic: bool, now_s: float) -> Frames:
        if not (changed or periodic):
            return []
        return [("DriveStatus", self._sender.encode(DriveStatus(applied.state, applied.flags)))]

    def on_plant_fault(self) -> Frames:
        return []  # the status frame of that cycle carries PLANT_ERROR

    def inject_fault(self) -> Frames:
        self._overcurrent = True  # the native drive has no reset command: latched for the run
        return []


@dataclass
class _Axis:
    """One emulated ODrive axis."""

    node_id: int
    direction: int
    state: int = od.AxisState.IDLE
    error: int = 0
    control_mode: int = od.ControlMode.POSITION_CONTROL
    input_mode: int = od.InputMode.PASSTHROUGH
    input_torque_Nm: float = 0.0
    fed_s: float = -math.inf
    """Drive time of the latest frame addressed to this axis (feeds the watchdog)."""
    torque_fresh: bool = False


class ODrivePair(EmulatedPair):
    """Two ODrive axes (CAN Simple): bring-up by Set_Controller_Mode/Set_Axis_State, Set_Input_Torque
    per axis, Get_Encoder_Estimates per axis each cycle, a heartbeat per axis at ``heartbeat_period_s``
    and on every change, and the axis watchdog (``cmd_timeout_s``: any frame addressed to the axis
    feeds it; on expiry WATCHDOG_TIMER_EXPIRED and IDLE). An axis applies torque only in
    CLOSED_LOOP_CONTROL with TORQUE_CONTROL; ``gear_ratio`` motor turns per wheel turn."""

    profile = "odrive"
    command_name = "Set_Input_Torque"
    feedback_names = frozenset({"Get_Encoder_Estimates"})

    def __init__(
        self,
        cmd_timeout_s: float,
        tau_max_Nm: float,
        node_ids: tuple[int, int] = (0, 1),
        directions: tuple[int, int] = (1, -1),
        gear_ratio: float = 1.0,
        heartbeat_period_s: float = 0.1,
    ) -> None:
        super().__init__(cmd_timeout_s, tau_max_Nm)
        self.gear_ratio = gear_ratio
        self.heartbeat_period_s = heartbeat_period_s
        self.axes = (_Axis(node_ids[0], directions[0]), _Axis(node_ids[1], directions[1]))
        self._by_node = {a.node_id: a for a in self.axes}
        self._last_beat_s = -math.inf
        self._beats: tuple[tuple[int, int], ...] = ()
        self._torque_ids = {od.frame_id(a.node_id, od.Cmd.SET_INPUT_TORQUE) for a in self.axes}

    def is_command(self, msg: can.Message) -> bool:
        return msg.arbitration_id in self._torque_ids and not msg.is_extended_id

    def handle(self, msg: can.Message, now_s: float) -> str | None:
        if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            return None
        node, cmd = od.split_id(msg.arbitration_id)
        axis = self._by_node.get(node)
        if axis is None:
            return None
        axis.fed_s = now_s
        data = msg.data
        try:
            name = od.Cmd(cmd).name
        except ValueError:
            return None
        if cmd in od.LENGTHS and len(data) != od.LENGTHS[od.Cmd(cmd)]:
            self.rejected[f"{name} wrong length"] += 1
            return None
        self.received[name] += 1
        if cmd == od.Cmd.SET_INPUT_TORQUE:
            axis.input_torque_Nm = od.decode_f32(data)
            axis.torque_fresh = True
            self.command = TorqueCommand(*(a.input_torque_Nm * a.direction * self.gear_ratio for a in self.axes))
            if all(a.torque_fresh for a in self.axes):
                for a in self.axes:
                    a.torque_fresh = False
                return "command"
        elif cmd == od.Cmd.SET_AXIS_STATE:
            requested = od.decode_u32(data)
            if requested == od.AxisState.IDLE:
                axis.state = od.AxisState.IDLE
            elif requested == od.AxisState.CLOSED_LOOP_CONTROL and axis.error == 0:
                axis.state = od.AxisState.CLOSED_LOOP_CONTROL
        elif cmd == od.Cmd.SET_CONTROLLER_MODE:
            axis.control_mode, axis.input_mode = od.decode_u32_u32(data)
        elif cmd == od.Cmd.CLEAR_ERRORS:
            axis.error = 0
        return None

    def feedback(
        self, wheel_speed_right_radps: float, wheel_speed_left_radps: float, phi_right_rad: float, phi_left_rad: float
    ) -> Frames:
        frames: Frames = []
        for axis, w, phi in zip(self.axes, (wheel_speed_right_radps, wheel_speed_left_radps), (phi_right_rad, phi_left_rad)):
            scale = axis.direction * self.gear_ratio / (2.0 * math.pi)  # motor rev per wheel rad
            frames.append(("Get_Encoder_Estimates", od.encoder_estimates(axis.node_id, phi * scale, w * scale)))
        return frames

    def applied(self, now_s: float) -> Applied:
        flags = 0
        for axis in self.axes:
            if axis.state == od.AxisState.CLOSED_LOOP_CONTROL and now_s - axis.fed_s > self.cmd_timeout_s + 1e-9:
                axis.error |= od.ODriveError.WATCHDOG_TIMER_EXPIRED
                axis.state = od.AxisState.IDLE
            if axis.error & od.ODriveError.WATCHDOG_TIMER_EXPIRED:
                flags |= DriveFault.CMD_TIMEOUT
        torques = [
            a.input_torque_Nm * a.direction * self.gear_ratio
            if a.state == od.AxisState.CLOSED_LOOP_CONTROL and a.control_mode == od.ControlMode.TORQUE_CONTROL
            else 0.0
            for a in self.axes
        ]
        if any(a.error for a in self.axes):
            state = DriveState.FAULT
        elif all(a.state == od.AxisState.CLOSED_LOOP_CONTROL for a in self.axes):
            state = DriveState.ENABLED
        else:
            state = DriveState.READY
        return limit(torques[0], torques[1], self.tau_max_Nm, state, flags)

    def status(self, applied: Applied, changed: bool, periodic: bool, now_s: float) -> Frames:
        beats = tuple((a.error, a.state) for a in self.axes)
        if beats == self._beats and now_s - self._last_beat_s < self.heartbeat_period_s - 1e-9:
            return []
        self._beats, self._last_beat_s = beats, now_s
        return [("Heartbeat", od.heartbeat(a.node_id, od.Heartbeat(a.error, a.state, 0, False))) for a in self.axes]

    def on_plant_fault(self) -> Frames:
        self._disarm(od.ODriveError.SYSTEM_LEVEL)
        return []

    def inject_fault(self) -> Frames:
        """Both axes: CURRENT_LIMIT_VIOLATION, IDLE (Clear_Errors resets it)."""
        self._disarm(od.ODriveError.CURRENT_LIMIT_VIOLATION)
        return []  # the next heartbeat (on the change) reports it

    def _disarm(self, error: int) -> None:
        for axis in self.axes:
            axis.error |= error
            axis.state = od.AxisState.IDLE


def make_emulated_pair(
    profile: str, config: DriveConfig, protocol: CanProtocol | None = None, clock: str = "lockstep"
) -> EmulatedPair:
    """The emulated drives of ``profile`` with the settings of ``config`` (watchdog, torque limit),
    at the node ids the service's defaults expect (``service_drive_table``); CiA 402: the SYNC
    producer in lockstep, SYNC-driven (the service's) in real time."""
    if profile == "odrive":
        return ODrivePair(config.cmd_timeout_s, config.tau_max_Nm)
    if profile == "cia402":
        from robot_hil.emulated_cia402 import Cia402Pair

        return Cia402Pair(config.cmd_timeout_s, config.tau_max_Nm, config.control_period_s, sync_producer=clock == "lockstep")
    if profile == "native":
        return NativePair(
            config.cmd_timeout_s, config.tau_max_Nm, protocol if protocol is not None else CanProtocol(), config.control_period_s
        )
    raise ValueError(f"drive_profile = {profile!r} is out of range (allowed: {', '.join(DRIVE_PROFILES)})")


def service_drive_table(profile: str, config: DriveConfig, clock: str) -> dict[str, Any]:
    """The service's ``[drive]`` table that matches the emulated drives of ``profile``.

    CiA 402: in lockstep the emulator is the SYNC producer (each cycle starts with its SYNC), so
    the service's ``sync`` is "external"; in real time the service produces SYNC. The drives'
    heartbeat consumer time is the emulator's watchdog (``cmd_timeout_s``, at least
    CONSUMER_TIME_MIN_S), written by the service. The drives' heartbeats follow drive time, which in
    lockstep is not the service's wall clock (a slow VM spaces them by seconds): their age is then
    not checked (LOCKSTEP_HEARTBEAT_TIMEOUT_S), nor how long the drives take to enable
    (``enable_timeout_s``, ``closed_loop_timeout_s``); a heartbeat's content (errors, states) still is.
    ODrive: the same for its heartbeats, and the pairing of the two wheels' estimates.
    """
    table: dict[str, Any] = {"profile": profile}
    if profile == "cia402":
        hb = MASTER_HEARTBEAT_S
        table["cia402"] = {
            "sync": "external" if clock == "lockstep" else "service",
            "master_heartbeat_period_s": hb,
            "sdo_timeout_s": SDO_TIMEOUT_S,
            "boot_timeout_s": BOOT_TIMEOUT_S,
            "consumer_time_s": max(config.cmd_timeout_s, CONSUMER_TIME_MIN_S),
            "heartbeat_timeout_s": LOCKSTEP_HEARTBEAT_TIMEOUT_S if clock == "lockstep" else 0.35,
            "enable_timeout_s": LOCKSTEP_HEARTBEAT_TIMEOUT_S if clock == "lockstep" else 1.0,
        }
    elif profile == "odrive":
        # The two estimates of a cycle go out back to back; the service pairs them by frame
        # timestamp (wall time). In lockstep a stall of the machine between the two must not
        # split a pair, and the heartbeats follow simulated time.
        T = config.control_period_s
        lockstep = clock == "lockstep"
        table["odrive"] = {
            "max_pair_skew_s": 1.0 if lockstep else 0.5 * T,
            "heartbeat_timeout_s": LOCKSTEP_HEARTBEAT_TIMEOUT_S if lockstep else 0.3,
            "closed_loop_timeout_s": LOCKSTEP_HEARTBEAT_TIMEOUT_S if lockstep else 1.0,
        }
    return table
