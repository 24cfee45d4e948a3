"""The service's CiA 402 profile against the emulated CiA 402 pair (canopen LocalNode), on the virtual bus.

Bring-up by SDO (the emulator answering from a thread, as a drive would), then the cyclic exchange
in this thread with a fake service clock: the emulator is the SYNC producer (each cycle: SYNC,
TPDO1 and TPDO2 of both drives), the service answers each complete set with one RPDO1 per drive.
Checked against CiA 301/402: COB-IDs of the predefined connection set (RPDO1 0x200 + node, TPDO1
0x180 + node, EMCY 0x80 + node, heartbeat 0x700 + node), controlwords 0x06 -> 0x07 -> 0x0F to
OPERATION ENABLED (statusword & 0x6F == 0x27), target torque in per mille of 0x6076, quick stop
(0x02) then disable voltage (0x00) on SAFE_STOP, fault reset on bit 7's rising edge.
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Iterator
from typing import Any

import can
import pytest

from can_protocol import StopReason
from controller_service.service.config import ServiceConfig
from controller_service.service.drives.cia402 import drive_state, next_controlword
from controller_service.service.loop import ControlLoop
from controller_service.service.states import ControllerState
from robot_hil.emulated_cia402 import EMCY_HEARTBEAT, Cia402Pair, next_state

T = 0.01


class FakeClock:
    def __init__(self) -> None:
        self.t_s = 50.0

    def __call__(self) -> float:
        return self.t_s


def service_config(period_s: float = T, **cia402: Any) -> ServiceConfig:
    return ServiceConfig.from_dict(
        {
            "control": {"period_s": period_s, "check_period": False, "reference": "slow-circle"},
            "pose": {"source": "odometry", "initial_axle_x_m": -0.2, "initial_axle_y_m": 0.05},
            "logging": {"status_interval_s": 0},
            "safety": {"feedback_timeout_s": 0.5, "recovery_sets": 3},
            "drive": {
                "profile": "cia402",
                "cia402": {"sync": "external", "heartbeat_timeout_s": 10.0, "sdo_timeout_s": 5.0, **cia402},
            },
        }
    )


class Bench:
    """The service loop and the two emulated drives on one virtual channel."""

    def __init__(self, loop: ControlLoop, emulator: Cia402Pair, service_bus: can.BusABC, drive_bus: can.BusABC) -> None:
        self.loop, self.emulator = loop, emulator
        self.service_bus, self.drive_bus = service_bus, drive_bus
        self.clock: FakeClock = loop.clock  # type: ignore[assignment]
        self.log: list[can.Message] = []

    def bring_up(self, boot_delay_s: float = 0.0) -> None:
        """loop.start() (blocking SDO) while a thread plays the drives, which ignore everything
        for the first ``boot_delay_s`` (they boot after the service)."""
        done = threading.Event()
        booted_s = time.monotonic() + boot_delay_s

        def answer() -> None:
            while not done.is_set():
                msg = self.drive_bus.recv(0.01)
                if msg is not None and time.monotonic() >= booted_s:
                    self.log.append(msg)
                    self.emulator.handle(msg, 0.0)

        drives = threading.Thread(target=answer, daemon=True)
        drives.start()
        try:
            self.loop.start()
        finally:
            done.set()
            drives.join()

    def drain_drive(self) -> int:
        """The emulator handles what the service sent; returns how many complete commands came."""
        commands = 0
        while (msg := self.drive_bus.recv(0.0)) is not None:
            self.log.append(msg)
            commands += self.emulator.handle(msg, self.clock.t_s) == "command"
        return commands

    def cycle(self, w_right: float = 2.0, w_left: float = 2.0) -> int:
        """One SYNC cycle; returns the complete torque commands the drives received."""
        for _, frame in self.emulator.feedback(w_right, w_left, 0.0, 0.0):
            frame.timestamp = self.clock.t_s
            self.loop.handle(frame)
        self.loop.poll()
        commands = self.drain_drive()
        self.emulator.applied(self.clock.t_s)
        for _, frame in self.emulator.status(None, False, False, self.clock.t_s):  # type: ignore[arg-type]
            self.loop.handle(frame)
        self.clock.t_s += T
        return commands

    def deliver(self, msg: can.Message) -> None:
        self.loop.handle(msg)
        self.loop.poll()


@pytest.fixture
def bench() -> Iterator[Any]:
    made: list[can.BusABC] = []

    def make(boot_delay_s: float = 0.0, period_s: float = T, **cia402: Any) -> Bench:
        channel = f"cia402-{uuid.uuid4().hex}"
        service_bus = can.Bus(interface="virtual", channel=channel)
        drive_bus = can.Bus(interface="virtual", channel=channel)
        made.extend((service_bus, drive_bus))
        emulator = Cia402Pair(cmd_timeout_s=0.25, tau_max_Nm=float("inf"), period_s=T, sync_producer=True)
        emulator.attach(drive_bus)
        clock = FakeClock()
        loop = ControlLoop.from_config(service_config(period_s, **cia402), service_bus, clock=clock, wall_clock=clock)
        b = Bench(loop, emulator, service_bus, drive_bus)
        b.bring_up(boot_delay_s)
        return b

    yield make
    for bus in made:
        bus.shutdown()


def operation_enabled(b: Bench) -> None:
    for _ in range(6):
        b.cycle()
    assert all(d.state == "OPERATION ENABLED" for d in b.emulator.drives)
    assert b.loop.state is ControllerState.RUNNING


def test_bring_up_maps_the_pdos_and_starts_the_nodes(bench) -> None:
    b = bench()
    for d in b.emulator.drives:
        assert d.node.nmt.state == "OPERATIONAL" and d.mapped
        assert [v.index for v in d.node.rpdo[1].map] == [0x6040, 0x6071]
        assert [v.index for v in d.node.tpdo[1].map] == [0x6041, 0x606C]
        assert [v.index for v in d.node.tpdo[2].map] == [0x6064]
        assert d.node.rpdo[1].trans_type == 1 and d.node.tpdo[1].trans_type == 1
        assert not d.node.rpdo[2].enabled
        assert d.od(0x6060) == 10 and d.od(0x6061) == 10
        assert d.od(0x1016, 1) == 127 << 16 | 50  # master 127, consumer time 50 ms
        assert d.od(0x1017) == 100
        assert (d.od(0x60C2, 1), d.od(0x60C2, 2)) == (100, -4)  # 100 x 10^-4 s = T
    sdo_requests = [m for m in b.log if 0x601 <= m.arbitration_id <= 0x602]
    assert len(sdo_requests) > 20  # by SDO, not from the EDS
    assert b.loop.drives.rated_torques_Nm == (1.0, 1.0)  # 0x6076 read: 1000 mN·m


@pytest.mark.parametrize(("period_s", "written"), [(0.001, (10, -4)), (0.0005, (5, -4)), (0.00125, (125, -5)), (0.02, (200, -4))])
def test_bring_up_writes_the_control_period_to_0x60c2_exactly(bench, period_s: float, written: tuple[int, int]) -> None:
    """0x60C2: sub1 mantissa (u8), sub2 index (i8), period = mantissa x 10**index s, never rounded."""
    b = bench(period_s=period_s)
    for d in b.emulator.drives:
        mantissa, index = d.od(0x60C2, 1), d.od(0x60C2, 2)
        assert (mantissa, index) == written
        assert mantissa * 10.0**index == pytest.approx(period_s, rel=1e-12)


def test_the_torque_range_follows_the_rated_torque_read_at_bring_up(bench) -> None:
    b = bench()
    assert b.loop.drives.rated_torques_Nm == (1.0, 1.0)
    assert b.loop.drives.tau_max_Nm == 32.767  # int16 per mille of 1 N·m, gear 1
    operation_enabled(b)
    right, left = b.loop.drives.torque_frames(100.0, -100.0)
    assert b.loop.drives.torque_values(right) == [32.767] and b.loop.drives.torque_values(left) == [-32.767]


def test_drives_that_boot_after_the_service_are_brought_up(bench) -> None:
    """Drives silent for longer than an SDO timeout (powered later than the onboard computer, a slow
    emulator process): the bring-up is retried until they answer, within ``boot_timeout_s``."""
    b = bench(boot_delay_s=0.6, sdo_timeout_s=0.2, boot_timeout_s=5.0)
    for d in b.emulator.drives:
        assert d.node.nmt.state == "OPERATIONAL" and d.mapped
    operation_enabled(b)


def test_the_state_machine_reaches_operation_enabled_then_torque_flows(bench) -> None:
    b = bench()
    states = []
    for _ in range(6):
        b.cycle()
        states.append(tuple(d.state for d in b.emulator.drives))
    assert states[:4] == [
        ("READY TO SWITCH ON",) * 2,
        ("SWITCHED ON",) * 2,
        ("OPERATION ENABLED",) * 2,
        ("OPERATION ENABLED",) * 2,
    ]
    assert b.loop.state is ControllerState.RUNNING and b.loop.updates >= 2
    out = b.loop.last_output
    assert out is not None
    right, left = b.emulator.drives
    assert right.target_per_mille == round(out.tau_right_Nm * 1000)  # rated 1 N·m, direction +1
    assert left.target_per_mille == round(-out.tau_left_Nm * 1000)  # mirrored
    applied = b.emulator.applied(b.clock.t_s)
    assert applied.tau_right_Nm == pytest.approx(out.tau_right_Nm, abs=1e-3)


def test_an_emcy_is_a_drive_fault_with_its_code_then_quick_stop_and_disable(bench) -> None:
    b = bench()
    operation_enabled(b)
    right = b.emulator.drives[0]
    b.emulator._fault(right, 0x2310, 0x03)  # the drive reports a continuous over-current
    b.drain_drive()
    frame = b.service_bus.recv(0.1)
    assert frame is not None and frame.arbitration_id == 0x081
    b.deliver(frame)
    assert b.loop.state is ControllerState.SAFE_STOP and b.loop.reason is StopReason.DRIVE_FAULT
    detail = b.loop.state_machine.transitions[-1].detail
    assert "EMCY 0x2310" in detail and "right wheel (node 1)" in detail and "error register 0x03" in detail
    b.drain_drive()
    for _ in range(3):
        b.cycle()
    left = b.emulator.drives[1]
    assert left.state == "SWITCH ON DISABLED"  # quick stop, then disable voltage
    assert right.state == "FAULT"
    assert b.emulator.command.tau_right_Nm == 0.0 and b.emulator.command.tau_left_Nm == 0.0


def test_recovery_resets_the_fault_and_re_enables(bench) -> None:
    """A fault the master caused (its heartbeat lost, EMCY 0x8130) is reset and the drives re-enabled;
    one the drive reports on its own (over-current) is not (test_drive_profiles)."""
    b = bench(rearm_after_s=0.05)
    operation_enabled(b)
    b.emulator._fault(b.emulator.drives[1], EMCY_HEARTBEAT, 0x11)
    b.drain_drive()
    while (frame := b.service_bus.recv(0.05)) is not None:
        b.deliver(frame)
    assert b.loop.reason is StopReason.DRIVE_FAULT
    for _ in range(20):
        b.cycle()
        while (frame := b.service_bus.recv(0.0)) is not None:  # the EMCY reset (code 0)
            b.deliver(frame)
    assert all(d.state == "OPERATION ENABLED" for d in b.emulator.drives)
    assert b.loop.state is ControllerState.RUNNING
    resets = [m for m in b.log if m.arbitration_id == 0x202 and m.data[0] & 0x80]
    assert resets  # controlword bit 7: fault reset


def test_no_master_heartbeat_within_the_consumer_time_faults_the_drive(bench) -> None:
    b = bench()
    operation_enabled(b)
    for d in b.emulator.drives:
        assert d.master_beat_s is not None  # the service's heartbeat (0x77F) arrived
    time.sleep(0.06)  # consumer time 50 ms (wall clock), no heartbeat meanwhile
    applied = b.emulator.applied(b.clock.t_s)
    assert applied.tau_right_Nm == 0.0 and applied.tau_left_Nm == 0.0
    assert all(d.state == "FAULT" and d.fault_code == EMCY_HEARTBEAT for d in b.emulator.drives)
    assert b.emulator.consumer_expired_after_s is not None and b.emulator.consumer_expired_after_s < 0.5


@pytest.mark.parametrize(
    ("frame", "reason"),
    [
        (can.Message(arbitration_id=0x181, data=bytes(4), is_extended_id=False), "wrong PDO length 4 (expected 6)"),
        (can.Message(arbitration_id=0x082, data=bytes(3), is_extended_id=False), "wrong EMCY length 3 (expected 8)"),
        (can.Message(arbitration_id=0x185, data=bytes(6), is_extended_id=False), "unexpected node 5"),
        (can.Message(arbitration_id=0x709, data=bytes([5]), is_extended_id=False), "unexpected node 9"),
        (
            can.Message(arbitration_id=0x181, data=bytes.fromhex("2702ffffff7f"), is_extended_id=False),
            "implausible velocity actual value",
        ),
    ],
)
def test_a_bad_frame_is_counted_with_its_reason(bench, frame: can.Message, reason: str) -> None:
    b = bench()
    operation_enabled(b)
    updates = b.loop.updates
    b.deliver(frame)
    assert b.loop.rejected() == {reason: 1}
    assert b.loop.updates == updates and b.loop.state is ControllerState.RUNNING


def test_a_heartbeat_showing_stopped_is_a_fault(bench) -> None:
    b = bench()
    operation_enabled(b)
    b.deliver(can.Message(arbitration_id=0x702, data=bytes([0x04]), is_extended_id=False))
    assert b.loop.reason is StopReason.DRIVE_FAULT
    assert "NMT state STOPPED" in b.loop.state_machine.transitions[-1].detail


@pytest.mark.parametrize(
    ("statusword", "state"),
    [
        (0x0240, "SWITCH ON DISABLED"),
        (0x0221, "READY TO SWITCH ON"),
        (0x0223, "SWITCHED ON"),
        (0x0227, "OPERATION ENABLED"),
        (0x0207, "QUICK STOP ACTIVE"),
        (0x0208, "FAULT"),
        (0x0000, "NOT READY TO SWITCH ON"),
    ],
)
def test_statusword_states(statusword: int, state: str) -> None:
    assert drive_state(statusword) == state


def test_controlwords_walk_both_state_machines_to_the_target() -> None:
    """The master's next_controlword and the emulated device's next_state agree on every path."""
    for start in ("SWITCH ON DISABLED", "READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED", "QUICK STOP ACTIVE", "FAULT"):
        for target in ("OPERATION ENABLED", "SWITCH ON DISABLED"):
            state, cw = start, 0
            for _ in range(6):
                cw = next_controlword(state, target, cw)
                state = next_state(state, cw, 0 if cw & 0x80 else cw)
            assert state == (start if start == "FAULT" and target != "OPERATION ENABLED" else target), (start, target)


def test_the_service_produces_sync_every_period_and_its_heartbeat(bench) -> None:
    b = bench(sync="service", master_heartbeat_period_s=0.02)
    b.emulator.sync_producer = False  # the drives answer the service's SYNC
    b.drain_drive()
    sent: list[can.Message] = []
    for _ in range(10):
        b.loop.poll()
        while (msg := b.drive_bus.recv(0.0)) is not None:
            sent.append(msg)
            if msg.arbitration_id == 0x080:
                b.emulator.handle(msg, b.clock.t_s)  # answered with TPDOs on the spot
        b.clock.t_s += T
    syncs = [m for m in sent if m.arbitration_id == 0x080]
    beats = [m for m in sent if m.arbitration_id == 0x77F]
    assert len(syncs) == 10 and all(m.dlc == 0 for m in syncs)
    assert len(beats) == 5 and all(bytes(m.data) == b"\x05" for m in beats)  # OPERATIONAL, every 20 ms
    answers = []
    while (msg := b.service_bus.recv(0.0)) is not None:
        answers.append(msg.arbitration_id)
    assert answers.count(0x181) == answers.count(0x182) == 10  # TPDO1 of each drive on each SYNC


def test_without_the_position_pdo_only_tpdo1_goes_out(bench) -> None:
    b = bench(position_pdo=False)
    for d in b.emulator.drives:
        assert not d.node.tpdo[2].enabled
    kinds = [kind for kind, _ in b.emulator.feedback(1.0, 1.0, 0.0, 0.0)]
    assert kinds == ["SYNC", "TPDO1", "TPDO1"]
    operation_enabled(b)
