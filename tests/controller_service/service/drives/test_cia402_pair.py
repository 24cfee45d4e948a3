"""The service's CiA 402 profile without a drive: the first heartbeat after bring-up, non-finite
velocities, the target torque's saturation, and what ``Cia402Pair`` refuses when it is built (a
control period 0x60C2 cannot carry, an EDS the canopen library cannot read).

The loop runs on the virtual bus with a fake clock; the pair takes the state of a bring-up from a
(possibly empty) frame log (``replay_start``), so no SDO is exchanged. Frames are the drives' as
CiA 301/402 lay them out: TPDO1 0x180 + node {statusword u16, velocity actual i32}, heartbeat
0x700 + node {NMT state}, RPDO1 0x200 + node {controlword u16, target torque i16 [per mille]}.
"""

from __future__ import annotations

import math
import struct
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import pytest

from can_protocol import StopReason
from controller_service.law.validation import ValidationError
from controller_service.service.config import ServiceConfig
from controller_service.service.drives.cia402 import shipped_eds
from controller_service.service.loop import ControlLoop
from controller_service.service.states import ControllerState

T = 0.01
OPERATION_ENABLED = 0x0027
NMT_OPERATIONAL = 0x05
HEARTBEAT_TIMEOUT_S = 0.35
NODES = (1, 2)


class FakeClock:
    def __init__(self) -> None:
        self.t_s = 1000.0

    def __call__(self) -> float:
        return self.t_s


def service_config(period_s: float = T, **cia402: Any) -> dict[str, Any]:
    return {
        "control": {"period_s": period_s, "check_period": False, "reference": "slow-circle"},
        "pose": {"source": "odometry"},
        "logging": {"status_interval_s": 0},
        "safety": {"feedback_timeout_s": max(0.05, period_s), "max_feedback_age_s": max(0.02, period_s)},
        "drive": {
            "profile": "cia402",
            "cia402": {"rated_torque_mNm": 1000, "heartbeat_timeout_s": HEARTBEAT_TIMEOUT_S, **cia402},
        },
    }


def tpdo1(node: int, statusword: int = OPERATION_ENABLED, velocity: int = 0) -> can.Message:
    return can.Message(arbitration_id=0x180 + node, data=struct.pack("<Hi", statusword, velocity), is_extended_id=False)


def heartbeat(node: int) -> can.Message:
    return can.Message(arbitration_id=0x700 + node, data=bytes([NMT_OPERATIONAL]), is_extended_id=False)


def nmt_start(node: int, timestamp: float) -> can.Message:
    """The bring-up's last frame: NMT start remote node (CiA 301, COB-ID 0)."""
    return can.Message(arbitration_id=0x000, data=bytes([0x01, node]), is_extended_id=False, timestamp=timestamp)


def rated_torque_response(node: int, rated_mNm: int, timestamp: float) -> can.Message:
    """The SDO expedited upload response of 0x6076:00 (4 bytes) that a bring-up logs."""
    data = bytes([0x43, 0x76, 0x60, 0x00]) + rated_mNm.to_bytes(4, "little")
    return can.Message(arbitration_id=0x580 + node, data=data, is_extended_id=False, timestamp=timestamp)


class Drives:
    """The two drives as the loop sees them: what they send, cycle by cycle."""

    def __init__(self, loop: ControlLoop, clock: FakeClock) -> None:
        self.loop, self.clock = loop, clock

    def send(self, *frames: can.Message) -> None:
        for frame in frames:
            frame.timestamp = self.clock.t_s
            self.loop.step(frame)

    def cycle(self, beating: tuple[int, ...] = (), statusword: int = OPERATION_ENABLED, velocity: int = 0) -> None:
        """One control period: both TPDO1 (OPERATION ENABLED), a heartbeat of each node in ``beating``."""
        self.send(*(heartbeat(node) for node in beating), *(tpdo1(node, statusword, velocity) for node in NODES))
        self.clock.t_s += T

    def run(self, duration_s: float, beating: tuple[int, ...] = ()) -> None:
        for _ in range(round(duration_s / T)):
            self.cycle(beating)

    @property
    def detail(self) -> str:
        return self.loop.state_machine.transitions[-1].detail


@pytest.fixture
def drives() -> Iterator[Any]:
    buses: list[can.BusABC] = []

    def make(logged: tuple[can.Message, ...] = (), bring_up_s: float = 0.0, **cia402: Any) -> Drives:
        """The loop after a bring-up that the log ``logged`` shows and that blocked for ``bring_up_s``."""
        bus = can.Bus(interface="virtual", channel=f"cia402-{uuid.uuid4().hex}")
        buses.append(bus)
        clock = FakeClock()
        loop = ControlLoop.from_config(ServiceConfig.from_dict(service_config(**cia402)), bus, clock=clock, wall_clock=clock)
        loop.replay_start(list(logged))
        clock.t_s += bring_up_s
        return Drives(loop, clock)

    yield make
    for bus in buses:
        bus.shutdown()


# -- the first heartbeat ------------------------------------------------------------------------


@pytest.mark.parametrize(("beating", "silent"), [((), (1, 2)), ((1,), (2,)), ((2,), (1,))])
def test_a_drive_that_never_sends_a_heartbeat_is_a_drive_fault(drives, beating: tuple[int, ...], silent: tuple[int, ...]) -> None:
    """TPDO1 showing OPERATION ENABLED but no heartbeat ever: a DRIVE_FAULT once heartbeat_timeout_s
    has passed after the bring-up, naming the silent drives; no law update before."""
    d = drives()
    d.run(2 * HEARTBEAT_TIMEOUT_S, beating)
    assert d.loop.state is ControllerState.SAFE_STOP and d.loop.reason is StopReason.DRIVE_FAULT
    for node in NODES:
        assert (f"(node {node}): no heartbeat within heartbeat_timeout_s" in d.detail) is (node in silent)
    assert d.loop.updates == 0


@pytest.mark.parametrize("beating", [(), (1,), (2,)])
def test_no_torque_is_applied_before_both_first_heartbeats(drives, beating: tuple[int, ...]) -> None:
    d = drives()
    d.run(HEARTBEAT_TIMEOUT_S / 2, beating)
    assert d.loop.updates == 0 and d.loop.reason is not StopReason.DRIVE_FAULT
    d.run(0.2, NODES)
    assert d.loop.state is ControllerState.RUNNING and d.loop.updates > 0


@pytest.mark.parametrize("bring_up_s", [0.0, 3.0, 9.0])
def test_the_first_heartbeat_is_awaited_from_the_end_of_a_slow_bring_up(drives, bring_up_s: float) -> None:
    """``start`` blocks (SDO; drives that boot late, ``boot_timeout_s``): the heartbeat deadline (and
    the enable timeout) count from the loop's first turn after it, not from the clock before it."""
    d = drives(bring_up_s=bring_up_s)
    d.run(HEARTBEAT_TIMEOUT_S - 2 * T)
    assert d.loop.reason is not StopReason.DRIVE_FAULT
    d.run(0.2, NODES)
    assert d.loop.state is ControllerState.RUNNING and d.loop.updates > 0


@pytest.mark.parametrize(("started_before_s", "faulted"), [(0.4, True), (0.3, False)])
def test_a_replay_awaits_the_first_heartbeat_from_the_logged_nmt_start(drives, started_before_s: float, faulted: bool) -> None:
    t_start = FakeClock().t_s
    logged = tuple(nmt_start(node, t_start) for node in NODES)
    d = drives(logged=logged, bring_up_s=started_before_s)
    d.cycle()
    assert (d.loop.reason is StopReason.DRIVE_FAULT) is faulted


# -- velocities ---------------------------------------------------------------------------------


@pytest.mark.parametrize("velocity", [0, 1, -1, 0x7FFFFFFF])
def test_a_velocity_that_scales_to_a_non_finite_speed_is_refused(drives, velocity: int) -> None:
    """A velocity unit the config refuses today (1e-320 made the speed scale infinite): the decode
    still counts NaN and infinite speeds as rejected, never as a feedback set."""
    bus = can.Bus(interface="virtual", channel=f"cia402-{uuid.uuid4().hex}")
    try:
        config = ServiceConfig.from_dict(service_config())
        object.__setattr__(config.drive.cia402, "velocity_units_per_rev_s", 1e-320)  # past the validation
        clock = FakeClock()
        loop = ControlLoop.from_config(config, bus, clock=clock, wall_clock=clock)
        loop.replay_start([])
        d = Drives(loop, clock)
        for _ in range(3):
            d.cycle(NODES, velocity=velocity)
        assert loop.rejected() == {"implausible velocity actual value": 6}
        assert loop.updates == 0
    finally:
        bus.shutdown()


# -- the target torque's range ------------------------------------------------------------------


@pytest.mark.parametrize(("rated_mNm", "gear_ratio"), [(1000, 1.0), (100, 2.0), (2500, 0.5), (4_000_000, 12.5)])
def test_torque_saturates_exactly_at_the_int16_per_mille_range(drives, rated_mNm: int, gear_ratio: float) -> None:
    d = drives(rated_torque_mNm=rated_mNm, gear_ratio=gear_ratio)
    pair = d.loop.drives
    tau_max_Nm = 32.767 * rated_mNm / 1000.0 * gear_ratio
    assert pair.tau_max_Nm == pytest.approx(tau_max_Nm, rel=1e-15)
    for sign in (1.0, -1.0):
        for tau_Nm in (pair.tau_max_Nm, 2.0 * pair.tau_max_Nm, 1e300):
            right, left = pair.torque_frames(sign * tau_Nm, sign * tau_Nm)
            assert pair.torque_values(right) == [sign * pair.tau_max_Nm]
            assert pair.torque_values(left) == [sign * pair.tau_max_Nm]
            per_mille = [struct.unpack_from("<h", bytes(f.data), 2)[0] for f in (right, left)]
            assert per_mille == [round(sign) * 32767, -round(sign) * 32767]  # the left wheel mirrored
        right, _ = pair.torque_frames(sign * 0.5 * pair.tau_max_Nm, 0.0)
        assert pair.torque_values(right) == [pytest.approx(sign * 0.5 * pair.tau_max_Nm, abs=rated_mNm / 1e6 * gear_ratio)]


@pytest.mark.parametrize(("rated_mNm", "expected_Nm"), [((800, 800), 26.2136), ((800, 1200), 26.2136), ((3000, 500), 16.3835)])
def test_the_torque_range_of_read_rated_torques_is_the_smaller_drives(rated_mNm: tuple[int, int], expected_Nm: float) -> None:
    """``rated_torque_mNm = 0``: 0x6076 read at bring-up (here from the logged SDO answers); before,
    the range is unknown (inf)."""
    bus = can.Bus(interface="virtual", channel=f"cia402-{uuid.uuid4().hex}")
    try:
        loop = ControlLoop.from_config(ServiceConfig.from_dict(service_config(rated_torque_mNm=0)), bus)
        assert loop.drives.tau_max_Nm == math.inf
        loop.replay_start([rated_torque_response(node, rated, 0.0) for node, rated in zip(NODES, rated_mNm)])
        assert loop.drives.rated_torques_Nm == (rated_mNm[0] / 1000.0, rated_mNm[1] / 1000.0)
        assert loop.drives.tau_max_Nm == pytest.approx(expected_Nm, rel=1e-15)
        for frame in loop.drives.torque_frames(1e6, -1e6):
            (tau_Nm,) = loop.drives.torque_values(frame) or [math.nan]
            assert abs(tau_Nm) <= loop.drives.tau_max_Nm * (1 + 1e-4)  # to the per-mille step of the larger drive
    finally:
        bus.shutdown()


# -- refused when the pair is built ---------------------------------------------------------------


@pytest.mark.parametrize("period_s", [0.0256, 1 / 300, 0.2555, 0.00012345])
@pytest.mark.parametrize("by", ["config", "pair"])
def test_a_control_period_0x60c2_cannot_carry_exactly_is_refused(period_s: float, by: str) -> None:
    """By the config when it is loaded, and by the pair itself when it is given one past the config."""
    bus = can.Bus(interface="virtual", channel=f"cia402-{uuid.uuid4().hex}")
    try:
        with pytest.raises(ValidationError) as refused:
            if by == "config":
                ServiceConfig.from_dict(service_config(period_s))
            else:
                config = ServiceConfig.from_dict(service_config())
                object.__setattr__(config.control, "period_s", period_s)  # past the validation
                ControlLoop.from_config(config, bus)
        assert refused.value.field == "control.period_s"
        assert "cia402" in refused.value.allowed and "0x60C2" in refused.value.allowed
    finally:
        bus.shutdown()


def _without_parameter_name(index: str, tmp_path: Path) -> Path:
    """The shipped EDS with object ``index``'s ParameterName removed: INI, every object there, but
    not an EDS canopen reads (``NoOptionError``)."""
    text = Path(shipped_eds()).read_text()
    head, _, rest = text.partition(f"[{index}]\n")
    section, _, tail = rest.partition("\n[")
    section = "\n".join(line for line in section.splitlines() if not line.startswith("ParameterName="))
    out = tmp_path / "unnamed.eds"
    out.write_text(f"{head}[{index}]\n{section}\n[{tail}")
    return out


@pytest.mark.parametrize("index", ["6040", "1016sub1", "2000"])
def test_an_eds_the_library_cannot_read_is_refused_naming_the_key(index: str, tmp_path: Path) -> None:
    eds = tmp_path / "x.eds"
    if index == "2000":  # a manufacturer object without a name
        eds.write_text(Path(shipped_eds()).read_text() + "\n[2000]\nObjectType=0x7\nDataType=0x0007\nAccessType=rw\n")
    else:
        eds = _without_parameter_name(index, tmp_path)
    config = ServiceConfig.from_dict(service_config(eds=str(eds)))  # the config's own check passes: every object is there
    bus = can.Bus(interface="virtual", channel=f"cia402-{uuid.uuid4().hex}")
    try:
        with pytest.raises(ValidationError) as refused:
            ControlLoop.from_config(config, bus)
        assert refused.value.field == "drive.cia402.eds" and "canopen" in refused.value.allowed
    finally:
        bus.shutdown()


def test_the_shipped_eds_passes_both_checks() -> None:
    config = ServiceConfig.from_dict(service_config(eds=shipped_eds()))
    bus = can.Bus(interface="virtual", channel=f"cia402-{uuid.uuid4().hex}")
    try:
        loop = ControlLoop.from_config(config, bus)
        assert loop.drives.profile == "cia402"
    finally:
        bus.shutdown()
