"""Service configuration: a TOML file parsed into frozen, validated dataclasses.

Every section and key is documented in ``packaging/service.toml``. Unknown sections and keys
are errors, and so are wrong types and out-of-range values: ``ValidationError``
(``controller_service.law.validation``, the one error type of the project) names the key
(``section.key``), the value and what is allowed. The ``[controller]`` table (minus ``kind``)
is the law's own config (``controller_service.law.params``), validated by the law, whose errors
carry the key's path within the table (the service prefixes ``controller.``).

The file itself is refused unless it is a regular file of at most ``MAX_CONFIG_BYTES`` of UTF-8
TOML (a FIFO would block the start, ``/dev/zero`` would be read until memory runs out).
"""

from __future__ import annotations

import copy
import math
import os
import stat
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar, Literal

from can_protocol import CanProtocol, FrameReceiver, ProtocolError
from can_protocol.e2e import MAX_DELTA_COUNTER_LIMIT
from controller_service.law import CONFIG_TYPES, controller_config
from controller_service.law.params import (
    PROJECTION_OFF,
    AdaptiveConfig,
    ControllerConfig,
    KnownOffsetConfig,
    RobotGeometry,
    plain_table,
)
from controller_service.law.presets import CONTROLLER_PRESETS
from controller_service.law.reference import REFERENCE_PRESETS
from controller_service.law.validation import (
    ValidationError,
    check,
    check_choice,
    check_keys,
    check_real,
    check_table,
)

FRAME_LOG_SUFFIXES = (".log", ".asc", ".blf")
LOG_LEVELS = ("debug", "info", "warning", "error")
MAX_CONFIG_BYTES = 1 << 20
"""Largest config file read [bytes]; the documented example (packaging/service.toml) is about 14 KiB."""
MIN_PERIOD_S = 1e-4
"""Shortest control period [s] (10 kHz). A classic CAN bus could not carry a feedback set and its
torque frame that fast (270 us at 1 Mbit/s); the bound refuses only periods no loop can run at
(1e-310 would overflow the supervisor's rates)."""
OdometryOffset = Literal["fitted", "d_hat"]
ODOMETRY_OFFSETS: tuple[str, ...] = typing.get_args(OdometryOffset)
"""The values of ``pose.odometry_offset`` (``PoseConfig``)."""
CONFIG_FILE = "--config"
"""The field name under which a problem with the config file itself (not one key) is reported."""


def _type_ok(value: object, hint: Any) -> bool:
    origin = typing.get_origin(hint)
    if origin is Literal:
        return value in typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return any(_type_ok(value, arg) for arg in typing.get_args(hint))
    if hint is type(None):
        return value is None
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, hint)


def _describe(hint: Any) -> str:
    origin = typing.get_origin(hint)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(hint))
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_describe(a) for a in typing.get_args(hint) if a is not type(None))
    return {float: "a number", int: "an integer", bool: "true or false", str: "a string"}.get(hint, str(hint))


def _is_utf8(text: str) -> bool:
    """False for a str holding bytes that were not UTF-8 (the surrogates Python decodes
    ``sys.argv`` into), which neither TOML nor a UTF-8 log can carry."""
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


_PROBES: dict[Any, float] = {float: math.nan, int: -(1 << 70)}
"""Values of each numeric type that every range refuses (``_Section._allowed``)."""


def _in_range(key: str, value: float, lo: float, hi: float, lo_open: bool = False) -> None:
    check_real(key, value, lo, hi, lo_open=lo_open, integer=isinstance(value, int))


class _Section:
    """Base of the config sections: checks field types, then ``_check`` checks ranges."""

    NAME: ClassVar[str]

    def __post_init__(self) -> None:
        hints = typing.get_type_hints(type(self))
        for f in fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            if not _type_ok(value, hints[f.name]):
                raise ValidationError(f.name, value, self._allowed(f.name, hints[f.name]))
            if isinstance(value, str) and not _is_utf8(value):  # a command-line override of bytes that are not UTF-8
                raise ValidationError(f.name, value, "text that is valid UTF-8")
            if hints[f.name] is float:  # NaN, -inf, 10**400: refused with the field's own range
                try:
                    object.__setattr__(self, f.name, check_real(f.name, value, allow_inf=True))
                except ValidationError:
                    raise ValidationError(f.name, value, self._allowed(f.name, float)) from None
        self._check()

    def _allowed(self, name: str, hint: Any) -> str:
        """What ``name`` allows, for a value of the wrong type: its range as ``_check`` words it (a
        number no range holds, put in its place, draws that message out), else its type."""
        numeric = [arg for arg in typing.get_args(hint) or (hint,) if arg in _PROBES]  # int | None: int's
        if numeric:
            probe = _PROBES[numeric[0]]
            section = copy.copy(self)
            object.__setattr__(section, name, probe)
            try:
                section._check()
            except ValidationError as refused:
                if refused.field == name:
                    return refused.allowed
        return _describe(hint)

    def _check(self) -> None:
        """Range checks of the section; raise ValidationError naming the field."""

    @classmethod
    def from_table(cls, table: object) -> Any:
        """Build the section from its TOML table; errors are reported as ``NAME.key``."""
        check_keys(check_table(cls.NAME, table), [f.name for f in fields(cls)], prefix=cls.NAME)  # type: ignore[arg-type]
        try:
            return cls(**table)  # type: ignore[arg-type]
        except ValidationError as error:
            raise error.within(cls.NAME) from None


@dataclass(frozen=True)
class BusConfig(_Section):
    """python-can bus arguments; a missing key falls back to python-can's config file and
    environment (``~/.canrc``, ``CAN_INTERFACE``, ``CAN_CHANNEL``, ``CAN_BITRATE``)."""

    NAME: ClassVar[str] = "bus"
    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = None
    receive_filters: bool = True

    def _check(self) -> None:
        if self.bitrate is not None:
            _in_range("bitrate", self.bitrate, 1, 1_000_000)

    def can_kwargs(self) -> dict[str, Any]:
        """The keys that are set, as ``can.Bus`` keyword arguments."""
        return {
            k: v
            for k, v in (("interface", self.interface), ("channel", self.channel), ("bitrate", self.bitrate))
            if v is not None
        }


@dataclass(frozen=True)
class ProtocolConfig(_Section):
    """Frame ids and E2E checking; None keeps ``can_protocol``'s defaults."""

    NAME: ClassVar[str] = "protocol"
    base_id: int | None = None
    max_delta_counter: int | None = None

    def _check(self) -> None:
        if self.base_id is not None:
            _in_range("base_id", self.base_id, 0, 0x7FF)
            try:
                CanProtocol(self.base_id)
            except ProtocolError as error:
                raise ValidationError("base_id", self.base_id, str(error)) from None
        if self.max_delta_counter is not None:
            _in_range("max_delta_counter", self.max_delta_counter, 1, MAX_DELTA_COUNTER_LIMIT)

    def make_protocol(self) -> CanProtocol:
        """The protocol with this base id (the DBC's ids when unset)."""
        return CanProtocol() if self.base_id is None else CanProtocol(self.base_id)

    def make_receiver(self, protocol: CanProtocol) -> FrameReceiver:
        """A receiver with this E2E counter tolerance (the protocol's default when unset)."""
        if self.max_delta_counter is None:
            return protocol.receiver()
        return protocol.receiver(self.max_delta_counter)


@dataclass(frozen=True)
class ControlConfig(_Section):
    """Sample time, reference trajectory and heartbeat.

    ``period_s`` is the law's sample time T; the reference is sampled at t = k T where k counts
    law updates since the first RUNNING update (paused in SAFE_STOP, resumed on recovery).
    The reference preset is placed with M_r(0) at (reference_x0_m, reference_y0_m) heading
    reference_theta0_rad, for a reference robot of mass-center offset reference_d_m (see (7)).
    After a SAFE_STOP or incomplete sets the reference resumes (``resume_reference``) at the
    sample nearest the robot's posture among those the pause spanned ("nearest", see
    ``service.resume``) or at the sample after the last update ("pause").
    Feedback frames spaced by more than ``(1 + period_tolerance) T`` or less than
    ``(1 - period_tolerance) T`` count as period violations when ``check_period`` is set (turn it
    off for lockstep simulation, where frames come as fast as the simulator runs).
    """

    NAME: ClassVar[str] = "control"
    period_s: float = 0.001
    check_period: bool = True
    period_tolerance: float = 0.5
    rate_window_sets: int = 50
    reference: str = "paper-circle"
    reference_d_m: float = 0.25
    reference_x0_m: float = 0.0
    reference_y0_m: float = 0.0
    reference_theta0_rad: float = 0.0
    heartbeat_period_s: float = 0.1
    resume_reference: Literal["nearest", "pause"] = "nearest"

    def _check(self) -> None:
        _in_range("period_s", self.period_s, MIN_PERIOD_S, 1.0)
        _in_range("period_tolerance", self.period_tolerance, 0.0, 10.0, lo_open=True)
        _in_range("rate_window_sets", self.rate_window_sets, 2, 100_000)
        _in_range("reference_d_m", self.reference_d_m, -10.0, 10.0)
        for name in ("reference_x0_m", "reference_y0_m", "reference_theta0_rad"):
            _in_range(name, getattr(self, name), -1e6, 1e6)
        _in_range("heartbeat_period_s", self.heartbeat_period_s, 0.001, 60.0)
        check_choice("reference", self.reference, sorted(REFERENCE_PRESETS))


@dataclass(frozen=True)
class PoseConfig(_Section):
    """Where the pose of M comes from (see ``controller_service.service.odometry``).

    ``max_propagation_s``: in "frames" mode, how long the pose may be propagated by odometry
    after the last pose frame before feedback sets count as incomplete. ``odometry_offset``: in
    "frames" mode, the d that places M on the propagated axle center between frames: "fitted" (d
    fitted to the pose frames and the wheels' displacement, within the law's projection bounds of
    d_hat, once the turns have excited it; the law's d_hat before) or "d_hat" (always the law's).
    The initial axle-center pose is the start of dead reckoning in "odometry" mode (unused in
    "frames" mode).
    """

    NAME: ClassVar[str] = "pose"
    source: Literal["frames", "odometry"] = "frames"
    max_propagation_s: float = 0.1
    odometry_offset: OdometryOffset = "fitted"
    initial_axle_x_m: float = 0.0
    initial_axle_y_m: float = 0.0
    initial_theta_rad: float = 0.0

    def _check(self) -> None:
        _in_range("max_propagation_s", self.max_propagation_s, 0.0, 3600.0)
        for name in ("initial_axle_x_m", "initial_axle_y_m", "initial_theta_rad"):
            _in_range(name, getattr(self, name), -1e6, 1e6)


@dataclass(frozen=True)
class SafetyConfig(_Section):
    """When to enter SAFE_STOP and how to leave it."""

    NAME: ClassVar[str] = "safety"
    feedback_timeout_s: float = 0.05
    reject_window_s: float = 1.0
    max_rejected_in_window: int = 20
    bus_error_window_s: float = 1.0
    max_bus_errors_in_window: int = 10
    stop_on_error_passive: bool = True
    allow_recovery: bool = True
    recovery_sets: int = 10
    send_timeout_s: float = 0.0002
    max_feedback_age_s: float = 0.02

    def _check(self) -> None:
        _in_range("feedback_timeout_s", self.feedback_timeout_s, 0.0, 60.0, lo_open=True)
        _in_range("reject_window_s", self.reject_window_s, 0.0, 3600.0, lo_open=True)
        _in_range("max_rejected_in_window", self.max_rejected_in_window, 0, 1_000_000)
        _in_range("bus_error_window_s", self.bus_error_window_s, 0.0, 3600.0, lo_open=True)
        _in_range("max_bus_errors_in_window", self.max_bus_errors_in_window, 0, 1_000_000)
        _in_range("recovery_sets", self.recovery_sets, 1, 1_000_000)
        _in_range("send_timeout_s", self.send_timeout_s, 0.0, 0.1)
        _in_range("max_feedback_age_s", self.max_feedback_age_s, 0.0, 60.0, lo_open=True)


@dataclass(frozen=True)
class SupervisorConfig(_Section):
    """The adaptation supervisor (``controller_service.service.supervisor``; docs/adaptation.md):
    when it latches a SUPERVISOR stop (recovery: an operator restarts the service), and whether the
    adaptation freezes while the drive reports that it does not apply the commanded torque."""

    NAME: ClassVar[str] = "supervisor"
    enabled: bool = True
    freeze_on_drive_status: bool = True
    saturation_window_s: float = 1.0
    max_saturated_share: float = 0.5
    bounds_hold_s: float = 5.0
    error_window_s: float = 1.0
    growth_windows: int = 5
    growth_floor: float = 0.05
    max_posture_error: float = math.inf

    def _check(self) -> None:
        _in_range("saturation_window_s", self.saturation_window_s, 0.0, 3600.0, lo_open=True)
        _in_range("max_saturated_share", self.max_saturated_share, 0.0, 1.0)
        _in_range("bounds_hold_s", self.bounds_hold_s, 0.0, 3600.0, lo_open=True)
        _in_range("error_window_s", self.error_window_s, 0.0, 3600.0, lo_open=True)
        _in_range("growth_windows", self.growth_windows, 2, 1000)
        _in_range("growth_floor", self.growth_floor, 0.0, 1e6)
        check_real("max_posture_error", self.max_posture_error, 0.0, lo_open=True, allow_inf=True)


@dataclass(frozen=True)
class LoggingConfig(_Section):
    """Log format and level, status-line interval (0 = off), optional log of every frame.

    The frame log's buffer is written out every ``frame_log_flush_interval_s`` of the loop's
    clock (0: after every frame, one write call per frame).
    """

    NAME: ClassVar[str] = "logging"
    format: Literal["human", "json"] = "human"
    level: Literal["debug", "info", "warning", "error"] = "info"
    status_interval_s: float = 1.0
    frame_log: str | None = None
    frame_log_max_bytes: int = 0
    frame_log_flush_interval_s: float = 0.1
    on_frame_log_failure: Literal["continue", "stop"] = "continue"

    def _check(self) -> None:
        if self.status_interval_s != 0.0:
            interval = self.status_interval_s
            check("status_interval_s", interval, 0.01 <= interval <= 86400.0, "0 (off) or a finite number in [0.01, 86400]")
        if self.frame_log is not None:
            ok = "\0" not in self.frame_log and Path(self.frame_log).suffix.lower() in FRAME_LOG_SUFFIXES
            check("frame_log", self.frame_log, ok, "a path ending in " + ", ".join(FRAME_LOG_SUFFIXES))
        max_bytes = self.frame_log_max_bytes
        ok = max_bytes == 0 or 4096 <= max_bytes <= 1 << 40
        check("frame_log_max_bytes", max_bytes, ok, "0 (no rotation) or an integer in [4096, 2**40]")
        _in_range("frame_log_flush_interval_s", self.frame_log_flush_interval_s, 0.0, 60.0)


DRIVE_PROFILES = ("native", "odrive", "cia402")


def _check_sign(key: str, value: int) -> None:
    check(key, value, value in (1, -1), "1 or -1")


def _check_wheel_pair(section: ODriveConfig | Cia402Config, node_lo: int, node_hi: int) -> None:
    """The settings both real-drive profiles share: two distinct node ids in [node_lo, node_hi], the
    wheels' directions and gear, the heartbeat and re-arm times, the speed bound."""
    right, left = section.node_id_right, section.node_id_left
    _in_range("node_id_right", right, node_lo, node_hi)
    _in_range("node_id_left", left, node_lo, node_hi)
    check("node_id_left", left, right != left, f"a node id other than node_id_right = {right}")
    _check_sign("direction_right", section.direction_right)
    _check_sign("direction_left", section.direction_left)
    _in_range("gear_ratio", section.gear_ratio, 0.01, 1000.0)
    _in_range("heartbeat_timeout_s", section.heartbeat_timeout_s, 0.0, 60.0, lo_open=True)
    _in_range("rearm_after_s", section.rearm_after_s, 0.0, 3600.0)
    _in_range("max_speed_radps", section.max_speed_radps, 0.0, 1e5, lo_open=True)


@dataclass(frozen=True)
class ODriveConfig(_Section):
    """ODrive CAN Simple: one node (axis) per wheel; see docs/drives.md.

    Wheel torque tau = direction * gear_ratio * motor torque; wheel speed w = direction * 2 pi *
    motor speed [rev/s] / gear_ratio. ``heartbeat_timeout_s``: a wheel's heartbeat older than
    this is a DRIVE_FAULT. ``max_pair_skew_s``: the two wheels' estimates pair into one feedback
    set when they arrive within this time of each other. ``closed_loop_timeout_s``: how long an
    axis may take to enter CLOSED_LOOP_CONTROL after it was requested. ``rearm_after_s``: in a
    recoverable SAFE_STOP the idle axes are re-armed (clear errors, closed loop) after this time.
    """

    NAME: ClassVar[str] = "odrive"
    node_id_right: int = 0
    node_id_left: int = 1
    direction_right: int = 1
    direction_left: int = -1
    gear_ratio: float = 1.0
    heartbeat_timeout_s: float = 0.3
    max_pair_skew_s: float = 0.0005
    closed_loop_timeout_s: float = 1.0
    rearm_after_s: float = 0.5
    max_speed_radps: float = 200.0

    def _check(self) -> None:
        _check_wheel_pair(self, 0, 0x3F)
        _in_range("max_pair_skew_s", self.max_pair_skew_s, 0.0, 1.0)
        _in_range("closed_loop_timeout_s", self.closed_loop_timeout_s, 0.0, 60.0, lo_open=True)


@dataclass(frozen=True)
class Cia402Config(_Section):
    """CiA 402 drives over CANopen (the ``canopen`` library, extra ``[cia402]``); see docs/drives.md.

    ``eds``: the drives' EDS (or DCF) file (empty: the project's generic CST drive,
    ``controller_service/service/drives/cia402_drive.eds``); it must describe every object the
    profile uses (``eds_objects``), checked here when the config is loaded, before the bus is
    opened. ``rated_torque_mNm``: 0x6076, used
    when the drive does not answer it by SDO (0: read it, required). Target torque 0x6071 is
    tau / (direction * gear_ratio) in per-mille of the rated torque. ``velocity_units_per_rev_s``:
    drive velocity units (0x606C) per motor revolution per second (60 for rpm, the counts per
    revolution for increments/s). ``position_pdo``: map position actual 0x6064 to TPDO2 (the law
    does not use it; off saves two frames per cycle). ``sync``: "service" sends SYNC every control period,
    "external" leaves it to another producer. The master produces its NMT heartbeat (node id
    ``master_node_id``) every ``master_heartbeat_period_s`` for the drives' consumer (0x1016,
    ``consumer_time_s``); the drives' own heartbeats (every ``drive_heartbeat_period_s``, 0x1017)
    older than ``heartbeat_timeout_s``, or none within ``heartbeat_timeout_s`` of the bring-up,
    are a DRIVE_FAULT, so the timeout must exceed the period. The control period
    (``control.period_s``) must be one the interpolation period 0x60C2 carries exactly
    (``interpolation_period``); ``Cia402Pair`` refuses another.
    """

    NAME: ClassVar[str] = "cia402"
    EDS_SUFFIXES: ClassVar[tuple[str, ...]] = (".eds", ".dcf")
    """The file names canopen's ``import_od`` reads as an EDS (INI sections)."""
    MIN_VELOCITY_UNITS_PER_REV_S: ClassVar[float] = 1e-3
    """Smallest ``velocity_units_per_rev_s`` (a unit of 1000 rev/s): below it one unit of 0x606C
    is beyond any wheel speed, and a subnormal value makes the speed scale infinite."""
    node_id_right: int = 1
    node_id_left: int = 2
    master_node_id: int = 127
    eds: str = ""
    direction_right: int = 1
    direction_left: int = -1
    gear_ratio: float = 1.0
    rated_torque_mNm: int = 0
    velocity_units_per_rev_s: float = 60.0
    position_pdo: bool = True
    sync: Literal["service", "external"] = "service"
    master_heartbeat_period_s: float = 0.01
    consumer_time_s: float = 0.05
    drive_heartbeat_period_s: float = 0.1
    heartbeat_timeout_s: float = 0.35
    sdo_timeout_s: float = 0.5
    boot_timeout_s: float = 10.0
    enable_timeout_s: float = 1.0
    rearm_after_s: float = 0.5
    max_speed_radps: float = 200.0

    def _check(self) -> None:
        _check_wheel_pair(self, 1, 127)
        _in_range("master_node_id", self.master_node_id, 1, 127)
        check(
            "master_node_id",
            self.master_node_id,
            self.master_node_id not in (self.node_id_right, self.node_id_left),
            "a node id no drive uses",
        )
        check(
            "eds",
            self.eds,
            not self.eds or ("\0" not in self.eds and Path(self.eds).is_file()),
            "a readable EDS file, or empty for the shipped one",
        )
        problem = self._eds_problem() if self.eds else None
        if problem is not None:
            raise ValidationError("eds", self.eds, problem)
        _in_range("rated_torque_mNm", self.rated_torque_mNm, 0, 0xFFFFFFFF)
        _in_range("velocity_units_per_rev_s", self.velocity_units_per_rev_s, self.MIN_VELOCITY_UNITS_PER_REV_S, 1e9)
        _in_range("master_heartbeat_period_s", self.master_heartbeat_period_s, 0.001, 65.535)
        _in_range("consumer_time_s", self.consumer_time_s, 0.001, 65.535)
        allowed = f"> master_heartbeat_period_s = {self.master_heartbeat_period_s}"
        check("consumer_time_s", self.consumer_time_s, self.consumer_time_s > self.master_heartbeat_period_s, allowed)
        _in_range("drive_heartbeat_period_s", self.drive_heartbeat_period_s, 0.001, 65.535)
        allowed = f"> drive_heartbeat_period_s = {self.drive_heartbeat_period_s} (and <= 60)"
        check("heartbeat_timeout_s", self.heartbeat_timeout_s, self.heartbeat_timeout_s > self.drive_heartbeat_period_s, allowed)
        _in_range("sdo_timeout_s", self.sdo_timeout_s, 0.0, 60.0, lo_open=True)
        _in_range("boot_timeout_s", self.boot_timeout_s, 0.0, 600.0)
        _in_range("enable_timeout_s", self.enable_timeout_s, 0.0, 60.0, lo_open=True)

    def eds_objects(self, indices: Mapping[int, object]) -> list[tuple[int, int | None, str]]:
        """The objects the profile's bring-up and PDOs use (``Cia402Pair._bring_up``), as (index,
        sub-index or None for a plain variable, name): what the EDS must describe. ``indices``: the
        indices the EDS has; a PDO there that the bring-up disables needs its COB-ID and mapping count."""
        objects: list[tuple[int, int | None, str]] = [
            (0x6502, None, "supported drive modes"),
            (0x1017, None, "producer heartbeat time"),
            (0x1016, 1, "consumer heartbeat time"),
            (0x6060, None, "modes of operation"),
            (0x6061, None, "modes of operation display"),
            (0x60C2, 1, "interpolation time period value"),
            (0x60C2, 2, "interpolation time index"),
            (0x6040, None, "controlword"),
            (0x6071, None, "target torque"),
            (0x6041, None, "statusword"),
            (0x606C, None, "velocity actual value"),
        ]
        if self.rated_torque_mNm == 0:
            objects.append((0x6076, None, "rated torque"))
        if self.position_pdo:
            objects.append((0x6064, None, "position actual value"))
        # The communication parameter index of each PDO the profile maps -> how many objects it maps.
        mapped = {0x1400: 2, 0x1800: 2, **({0x1801: 1} if self.position_pdo else {})}
        for com in (*range(0x1400, 0x1404), *range(0x1800, 0x1804)):
            name = f"{'RPDO' if com < 0x1800 else 'TPDO'}{com % 0x100 + 1}"
            if com in mapped:
                objects += [(com, 1, f"{name} COB-ID"), (com, 2, f"{name} transmission type")]
                objects += [(com + 0x200, sub, f"{name} mapping entry {sub}") for sub in range(mapped[com] + 1)]
            elif com in indices:  # disabled by the bring-up
                objects += [(com, 1, f"{name} COB-ID"), (com + 0x200, 0, f"{name} number of mapped objects")]
        return objects

    def _eds_problem(self) -> str | None:
        """What the ``eds`` file lacks for this profile (None: nothing). Read as canopen reads an EDS
        (``RawConfigParser``, ``;`` comments, sections ``[6041]``, ``[1016sub1]``) but without importing
        canopen, which the bare service never does; the library's own reading follows in ``Cia402Pair``."""
        import configparser
        import re

        suffix = Path(self.eds).suffix.lower()
        if suffix not in self.EDS_SUFFIXES:
            return f"an EDS file: a name ending in {' or '.join(self.EDS_SUFFIXES)} (canopen's import_od reads no other as one)"
        parser = configparser.RawConfigParser(inline_comment_prefixes=(";",))
        parser.optionxform = str  # type: ignore[assignment,method-assign]  # keys as canopen reads them
        try:
            with open(self.eds) as file:  # canopen opens it with the default encoding too
                parser.read_file(file)
        except (OSError, UnicodeDecodeError, configparser.Error) as error:
            reason = str(error).splitlines()[0] if str(error) else ""
            return f"an EDS file (INI sections such as [6041]); this one does not read as one: {type(error).__name__}: {reason}"
        index_section = re.compile(r"^[0-9A-Fa-f]{4}$")  # canopen's patterns of the object sections
        sub_section = re.compile(r"^([0-9A-Fa-f]{4})[S|s]ub([0-9A-Fa-f]+)$")
        object_types: dict[int, int | None] = {}  # index -> ObjectType (7 VAR, 2 DOMAIN, 8 ARRAY, 9 RECORD)
        compact: set[int] = set()
        subs: set[tuple[int, int]] = set()
        for section in parser.sections():
            if index_section.match(section):
                index = int(section, 16)
                try:
                    object_types[index] = int(parser.get(section, "ObjectType", fallback="0x7"), 0)
                except ValueError:
                    object_types[index] = None
                if parser.has_option(section, "CompactSubObj"):
                    compact.add(index)
            elif match := sub_section.match(section):
                subs.add((int(match[1], 16), int(match[2], 16)))
        orphans = ", ".join(f"[{i:04X}]" for i in sorted({index for index, _ in subs} - object_types.keys()))
        if orphans:
            return f"an EDS file whose sub-index sections have their index's section: none for {orphans}"
        problems = []
        for index, sub, name in self.eds_objects(object_types):
            kind = object_types.get(index, -1)
            if sub is None:
                if kind not in (2, 7):
                    problems.append(f"0x{index:04X} {name}" + ("" if kind == -1 else " (as a variable)"))
            elif kind not in (8, 9) or ((index, sub) not in subs and not (index in compact and sub <= 1)):
                problems.append(f"0x{index:04X}:{sub:02X} {name}")
        if not problems:
            return None
        shown = ", ".join(problems[:6]) + (f" and {len(problems) - 6} more" if len(problems) > 6 else "")
        return f"an EDS file describing the objects the cia402 profile uses; missing: {shown}"

    @staticmethod
    def interpolation_period(period_s: float) -> tuple[int, int] | None:
        """The interpolation period 0x60C2 of a control period ``period_s`` [s]: (sub1 mantissa, u8
        1..255; sub2 index, i8) with mantissa * 10**index = period_s within float rounding, None when
        there is none (0.0256 s, 1/300 s). In units of 100 us (index -4) when exact, else of 1 ms
        (-3), else of the finest exact unit (e.g. 125 x 10**-5 s for 1.25 ms, 50 x 10**-2 s for 0.5 s)."""
        exact: list[tuple[int, int]] = []
        if not (math.isfinite(period_s) and period_s > 0.0):
            return None
        for index in range(-128, 128):
            unit_s = 10.0**index
            ratio = period_s / unit_s
            if 0.5 <= ratio < 255.5 and math.isclose(round(ratio) * unit_s, period_s, rel_tol=1e-12, abs_tol=0.0):
                exact.append((round(ratio), index))
        for preferred in (-4, -3):
            if any(index == preferred for _, index in exact):
                return next(pair for pair in exact if pair[1] == preferred)
        return max(exact, default=None)  # the largest mantissa: the finest unit

    @classmethod
    def check_control_period(cls, period_s: float) -> tuple[int, int]:
        """``interpolation_period`` of ``control.period_s``, or ValidationError naming it: a CST drive
        interpolates over the period it is told, so one written inexactly would be the wrong one."""
        encoded = cls.interpolation_period(period_s)
        if encoded is None:
            allowed = (
                "with drive.profile = 'cia402', a period the interpolation period 0x60C2 carries exactly: "
                "mantissa 1..255 times 10**index s (e.g. 0.001, 0.00125, 0.0025, 0.2; not 0.0256 nor 1/300)"
            )
            raise ValidationError("control.period_s", period_s, allowed)
        return encoded


@dataclass(frozen=True)
class DriveConfig:
    """Which drives the service talks to (``profile``) and each profile's settings (``[drive.<profile>]``)."""

    NAME: ClassVar[str] = "drive"
    profile: Literal["native", "odrive", "cia402"] = "native"
    odrive: ODriveConfig = field(default_factory=ODriveConfig)
    cia402: Cia402Config = field(default_factory=Cia402Config)

    def __post_init__(self) -> None:
        check_choice("drive.profile", self.profile, DRIVE_PROFILES)

    @classmethod
    def from_table(cls, table: object) -> DriveConfig:
        subsections: dict[str, type[_Section]] = {"odrive": ODriveConfig, "cia402": Cia402Config}
        check_keys(check_table(cls.NAME, table), ["profile", *subsections], prefix=cls.NAME)
        assert isinstance(table, Mapping)
        parts: dict[str, Any] = {}
        for key, section in subsections.items():
            if key in table:
                try:
                    parts[key] = section.from_table(table[key])
                except ValidationError as error:
                    raise error.within(cls.NAME) from None
        return cls(profile=table.get("profile", "native"), **parts)


@dataclass(frozen=True)
class ServiceConfig:
    """The whole service configuration (one TOML file)."""

    controller_kind: str = "adaptive"
    controller: ControllerConfig = field(default_factory=AdaptiveConfig)
    bus: BusConfig = field(default_factory=BusConfig)
    protocol: ProtocolConfig = field(default_factory=ProtocolConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    pose: PoseConfig = field(default_factory=PoseConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    logging: LoggingConfig = field(default_factory=LoggingConfig)
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    drive: DriveConfig = field(default_factory=DriveConfig)

    SECTIONS: ClassVar[dict[str, Any]] = {
        s.NAME: s
        for s in (
            BusConfig,
            ProtocolConfig,
            ControlConfig,
            PoseConfig,
            SafetyConfig,
            LoggingConfig,
            SupervisorConfig,
            DriveConfig,
        )
    }

    def __post_init__(self) -> None:
        check_choice("controller.kind", self.controller_kind, CONFIG_TYPES)
        expected = CONFIG_TYPES[self.controller_kind]
        check("controller", self.controller, isinstance(self.controller, expected), f"a {expected.__name__}")
        law = self.law
        check(
            "controller.projection",
            PROJECTION_OFF,
            law is None or law.projection is not None,
            "bounds of the estimates: the service never adapts unbounded (docs/adaptation.md)",
        )
        period_s = self.control.period_s
        for key in ("feedback_timeout_s", "max_feedback_age_s"):
            value = getattr(self.safety, key)
            check(f"safety.{key}", value, value >= period_s, f">= control.period_s = {period_s}")
        if self.drive.profile == "cia402":
            Cia402Config.check_control_period(period_s)

    @property
    def law(self) -> AdaptiveConfig | None:
        """The adaptive law's config (its own, or the one of the known-offset law); None for Fierro-Lewis."""
        if isinstance(self.controller, KnownOffsetConfig):
            return self.controller.law
        return self.controller if isinstance(self.controller, AdaptiveConfig) else None

    @property
    def geometry(self) -> RobotGeometry:
        """Wheel radius r and half track R the controller assumes (to turn wheel speeds into V)."""
        law = self.controller.law if isinstance(self.controller, KnownOffsetConfig) else self.controller
        return law.geometry

    @property
    def odometry_offset_bounds_m(self) -> tuple[float, float] | None:
        """Where the odometry fits d between pose frames (``pose.odometry_offset = "fitted"``): the law's
        projection bounds of d_hat [m]; None where it places M with the law's d (a law without bounds
        of d, dead reckoning alone, or ``"d_hat"``)."""
        law = self.law
        if self.pose.source != "frames" or self.pose.odometry_offset != "fitted" or law is None or law.projection is None:
            return None
        return (law.projection.d_min_m, law.projection.d_max_m)

    @property
    def d_hat0_m(self) -> float:
        """The mass-center offset the controller assumes before its first update (d_hat(0) or the known d)."""
        return self.controller.d_hat0_m if isinstance(self.controller, AdaptiveConfig) else self.controller.d_m

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ServiceConfig:
        """Build from a parsed TOML document; raises ValidationError naming the first bad key."""
        check_keys(check_table(CONFIG_FILE, data), [*cls.SECTIONS, "controller"])
        sections = {name: section.from_table(data[name]) for name, section in cls.SECTIONS.items() if name in data}
        table = check_table("controller", data.get("controller", {}))
        kind = table.get("kind", "adaptive")
        check_choice("controller.kind", kind, CONFIG_TYPES)
        law_table = {k: v for k, v in table.items() if k not in ("kind", "preset")}
        if "preset" in table:
            law_table = _preset_table(table["preset"], kind, law_table)
        try:
            law_config = controller_config(kind, law_table)
        except ValidationError as error:
            raise error.within("controller") from None
        return cls(controller_kind=kind, controller=law_config, **sections)

    def to_dict(self) -> dict[str, Any]:
        """Every key of the configuration, defaults included (inf written as inf), as the table
        ``from_dict`` reads (``from_dict(to_dict(c)) == c``); unset keys (None) are left out. The
        effective configuration a file and its overrides make (``controller-service check --print``)."""
        sections = {name: plain_table(getattr(self, name), keep_inf=True) for name in self.SECTIONS}
        return {"controller": {"kind": self.controller_kind, **plain_table(self.controller, keep_inf=True)}, **sections}

    @classmethod
    def from_toml(cls, path: str | Path) -> ServiceConfig:
        """Read and validate a TOML file; a file that is not a small regular UTF-8 TOML file is
        refused as ``--config`` (never blocks on a FIFO nor reads a device without end)."""
        return cls.from_dict(read_toml(path))


def _merged(base: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in overrides.items():
        out[key] = _merged(out[key], value) if isinstance(value, Mapping) and isinstance(out.get(key), Mapping) else value
    return out


def _preset_table(name: object, kind: str, overrides: Mapping[str, Any]) -> dict[str, Any]:
    """``[controller] preset = NAME``: the named preset's config, with the table's other keys on top."""
    check("controller.preset", name, kind == "adaptive", "only with kind = 'adaptive' (the presets configure the proposed law)")
    check_choice("controller.preset", name, sorted(CONTROLLER_PRESETS))
    return _merged(CONTROLLER_PRESETS[str(name)].to_dict(), overrides)


def read_toml(path: str | Path) -> dict[str, Any]:
    """The parsed TOML document at ``path``; any problem with the file is a ValidationError of ``--config``."""
    name = str(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY)
    except (OSError, ValueError) as error:  # ValueError: a NUL in the path
        raise ValidationError(CONFIG_FILE, name, f"a readable TOML file ({getattr(error, 'strerror', None) or error})") from None
    try:
        mode = os.fstat(fd).st_mode
        check(CONFIG_FILE, name, stat.S_ISREG(mode), f"a regular file (this is a {_file_kind(mode)})")
        chunks: list[bytes] = []
        size = 0
        while size <= MAX_CONFIG_BYTES and (chunk := os.read(fd, MAX_CONFIG_BYTES + 1 - size)):
            chunks.append(chunk)
            size += len(chunk)
    except OSError as error:
        raise ValidationError(CONFIG_FILE, name, f"a readable TOML file ({error.strerror})") from None
    finally:
        os.close(fd)
    raw = b"".join(chunks)
    check(CONFIG_FILE, name, len(raw) <= MAX_CONFIG_BYTES, f"a file of at most {MAX_CONFIG_BYTES} bytes")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as error:
        raise ValidationError(CONFIG_FILE, name, f"UTF-8 text (byte {raw[error.start]:#04x} at offset {error.start})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ValidationError(CONFIG_FILE, name, f"valid TOML ({error})") from None
    except RecursionError:
        raise ValidationError(CONFIG_FILE, name, "valid TOML nested less deeply (arrays or tables)") from None


def _file_kind(mode: int) -> str:
    for test, kind in (
        (stat.S_ISDIR, "directory"),
        (stat.S_ISFIFO, "FIFO"),
        (stat.S_ISCHR, "character device"),
        (stat.S_ISBLK, "block device"),
        (stat.S_ISSOCK, "socket"),
    ):
        if test(mode):
            return kind
    return "special file"
