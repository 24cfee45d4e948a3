"""ControlLoop on python-can's virtual bus with a scripted fake drive (no FMU).

Frames reach the loop through ``loop.handle`` (deterministic, with a fake clock) or through the
bus with ``loop.run`` in a thread; torque and heartbeat frames are read back on the drive side.
Expected torques come from the pure law, called directly on the same (bus-quantized) signals.
"""

from __future__ import annotations

import errno
import io
import json
import math
import random
import struct
import threading
import uuid
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import can
import pytest
from can.interfaces.udp_multicast import UdpMulticastBus
from can.interfaces.virtual import VirtualBus

from can_protocol import (
    CanProtocol,
    ControllerHeartbeat,
    DriveFault,
    DriveState,
    DriveStatus,
    E2EStatus,
    EncoderFeedback,
    FrameSender,
    PoseMeasurement,
    StopReason,
    TorqueCommand,
    quantize,
)
from controller_service.law import make_controller, make_reference
from controller_service.law.types import ControlOutput, Measurement, ReferenceSample
from controller_service.service.bus_faults import ErrorClass
from controller_service.service.config import ServiceConfig
from controller_service.service.drives import DriveBringUpError
from controller_service.service.frame_log import open_writer
from controller_service.service.logs import configure_logging
from controller_service.service.loop import ControlLoop, echoes_own_frames
from controller_service.service.odometry import Pose, integrate_unicycle, mass_center
from controller_service.service.states import ControllerState


class FakeClock:
    """A monotonic clock the test advances by hand."""

    def __init__(self, t_s: float = 1000.0) -> None:
        self.t_s = t_s

    def __call__(self) -> float:
        return self.t_s

    def advance(self, dt_s: float) -> None:
        self.t_s += dt_s


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def buses() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    """(controller side, drive side) on a virtual channel no other test uses; unbounded queues."""
    channel = f"svc-{uuid.uuid4().hex}"
    ctl = can.Bus(interface="virtual", channel=channel)
    drv = can.Bus(interface="virtual", channel=channel)
    yield ctl, drv
    ctl.shutdown()
    drv.shutdown()


T = 0.001
BASE: dict[str, dict[str, Any]] = {
    "control": {"period_s": T, "check_period": False, "reference": "slow-circle"},
    "logging": {"status_interval_s": 0},
    "safety": {"feedback_timeout_s": 0.05, "recovery_sets": 3, "max_rejected_in_window": 5},
}


def make_config(**sections: dict[str, Any]) -> ServiceConfig:
    data = {name: dict(table) for name, table in BASE.items()}
    for name, table in sections.items():
        data.setdefault(name, {}).update(table)
    return ServiceConfig.from_dict(data)


def set_frames(sender: FrameSender, pose: Pose | None, wheel_speed_right: float, wheel_speed_left: float) -> list[can.Message]:
    """One feedback set as the drive sends it: the pose frame (if any) first, then the encoder frame."""
    out = [] if pose is None else [sender.encode(PoseMeasurement(*pose))]
    return [*out, sender.encode(EncoderFeedback(wheel_speed_right, wheel_speed_left))]


class FakeDrive:
    """The drive and localization side: encodes feedback, reads back what the controller sent."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        protocol = CanProtocol()
        self.sender = protocol.sender()
        self.receiver = protocol.receiver()

    def frames(self, pose: Pose | None, wheel_speed_right: float, wheel_speed_left: float) -> list[can.Message]:
        return set_frames(self.sender, pose, wheel_speed_right, wheel_speed_left)

    def received(self) -> list[Any]:
        values = []
        while (msg := self.bus.recv(0.0)) is not None:
            decoded = self.receiver.decode(msg)
            assert decoded is not None and decoded.value is not None
            values.append(decoded.value)
        return values

    def torques(self) -> list[TorqueCommand]:
        return [v for v in self.received() if isinstance(v, TorqueCommand)]


def script(k: int) -> tuple[Pose, float, float]:
    """A deterministic feedback set k: pose of M near the reference start, wheel speeds [rad/s]."""
    return Pose(0.05 + 0.002 * k, -0.04 + 0.001 * k, 0.1 + 0.003 * k), 3.0 + 0.05 * k, 3.3 - 0.02 * k


class Twin:
    """The pure law fed exactly what crossed the bus: the expected torque of every update."""

    def __init__(self, config: ServiceConfig) -> None:
        self.controller = make_controller(config.controller_kind, config.controller)
        c = config.control
        self.reference = make_reference(
            c.reference, c.reference_d_m, (c.reference_x0_m, c.reference_y0_m, c.reference_theta0_rad)
        )
        self.geometry = config.geometry
        self.k = 0

    def measurement(self, pose: Pose, wheel_speed_right: float, wheel_speed_left: float) -> Measurement:
        p = quantize(PoseMeasurement(*pose))
        e = quantize(EncoderFeedback(wheel_speed_right, wheel_speed_left))
        g = self.geometry
        return Measurement.from_wheel_speeds(
            p.x_m, p.y_m, p.theta_rad, e.wheel_speed_right_radps, e.wheel_speed_left_radps, g.r_m, g.R_m
        )

    def update(self, meas: Measurement) -> tuple[TorqueCommand, ControlOutput]:
        """The next update of an unbroken clock: reference at k T, adaptation step T."""
        expected = self.law(meas, self.k * T, T)
        self.k += 1
        return expected

    def law(self, meas: Measurement, t_s: float, dt_s: float) -> tuple[TorqueCommand, ControlOutput]:
        """The pure law's update with the reference at ``t_s`` and adaptation step ``dt_s``."""
        out = self.controller.update(self.reference.sample(t_s), meas, dt_s)
        return quantize(TorqueCommand(out.tau_right_Nm, out.tau_left_Nm)), out


def feed(loop: ControlLoop, clock: FakeClock, frames: Iterable[can.Message]) -> None:
    """Hand ``frames`` to the loop as received now (kernel receive time = the fake clock), run its timers, advance T."""
    for msg in frames:
        msg.timestamp = clock.t_s
        loop.handle(msg)
    loop.poll()
    clock.advance(T)


@pytest.fixture
def rig(buses: tuple[can.BusABC, can.BusABC], clock: FakeClock):
    def build(config: ServiceConfig | None = None, **kwargs: Any) -> tuple[ControlLoop, FakeDrive]:
        loop = ControlLoop.from_config(config or make_config(), buses[0], clock=clock, wall_clock=clock, **kwargs)
        return loop, FakeDrive(buses[1])

    return build


def run_sets(loop: ControlLoop, drive: FakeDrive, clock: FakeClock, twin: Twin, ks: range) -> None:
    """Feed sets ``ks`` while RUNNING; each must give one torque frame equal to the twin's."""
    for k in ks:
        pose, w_r, w_l = script(k)
        feed(loop, clock, drive.frames(pose, w_r, w_l))
        expected, _ = twin.update(twin.measurement(pose, w_r, w_l))
        assert drive.torques() == [expected], f"set {k}"
        assert loop.state is ControllerState.RUNNING


def test_one_torque_frame_per_set_equal_to_the_pure_law(rig, clock: FakeClock) -> None:
    loop, drive = rig()
    twin = Twin(loop.config)
    run_sets(loop, drive, clock, twin, range(60))
    assert loop.k == 60 and loop.tx["TorqueCommand"] == 60
    assert loop.last_output is not None and loop.last_output.d_hat != loop.config.d_hat0_m  # it adapts


def test_init_waits_for_a_complete_set_then_runs(rig, clock: FakeClock) -> None:
    loop, drive = rig()
    assert loop.state is ControllerState.INIT
    feed(loop, clock, drive.frames(None, 3.0, 3.0))  # encoder only, no pose yet: incomplete
    assert loop.state is ControllerState.INIT and loop.incomplete_sets == 1
    received = drive.received()
    assert TorqueCommand(0.0, 0.0) in received
    assert ControllerHeartbeat(ControllerState.INIT, StopReason.NONE) in received
    pose, w_r, w_l = script(0)
    feed(loop, clock, drive.frames(pose, w_r, w_l))
    assert loop.state is ControllerState.RUNNING
    received = drive.received()
    assert ControllerHeartbeat(ControllerState.RUNNING, StopReason.NONE) in received
    twin = Twin(loop.config)
    assert [v for v in received if isinstance(v, TorqueCommand)] == [twin.update(twin.measurement(pose, w_r, w_l))[0]]


@pytest.mark.parametrize(
    ("stale", "reason"),
    [("silence", StopReason.FEEDBACK_TIMEOUT), ("encoder-only", StopReason.POSE_TIMEOUT)],
)
def test_stale_feedback_stops_with_zero_torque(rig, clock: FakeClock, stale: str, reason: StopReason) -> None:
    loop, drive = rig(make_config(pose={"max_propagation_s": 0.0045}))
    twin = Twin(loop.config)
    run_sets(loop, drive, clock, twin, range(5))
    answers: list[TorqueCommand] = []
    for _ in range(60):  # 60 ms > feedback_timeout_s = 50 ms
        feed(loop, clock, drive.frames(None, 3.0, 3.0) if stale == "encoder-only" else [])
        answers += drive.torques()
    assert loop.state is ControllerState.SAFE_STOP and loop.reason is reason
    assert loop.stops == {reason.name: 1} and loop.status()["stops"] == {reason.name: 1}
    assert answers and answers[-1] == TorqueCommand(0.0, 0.0)
    if stale == "silence":
        assert answers == [TorqueCommand(0.0, 0.0)]  # exactly one zero frame, no feedback to answer
    else:
        assert len(answers) == 60 and all(a == TorqueCommand(0.0, 0.0) for a in answers[4:])
    assert loop.k == 5 + (4 if stale == "encoder-only" else 0)  # 4 sets bridged by odometry ran the law
    assert ControllerHeartbeat(ControllerState.SAFE_STOP, reason) in [
        *drive.received(),
        *heartbeats_after_poll(loop, drive, clock),
    ]


def heartbeats_after_poll(loop: ControlLoop, drive: FakeDrive, clock: FakeClock) -> list[Any]:
    clock.advance(loop.config.control.heartbeat_period_s)
    loop.poll()
    return drive.received()


@pytest.mark.parametrize("allow_recovery", [True, False])
def test_recovery_resumes_law_and_reference_where_they_stopped(rig, clock: FakeClock, allow_recovery: bool) -> None:
    loop, drive = rig(make_config(safety={"allow_recovery": allow_recovery}, control={"resume_reference": "pause"}))
    twin = Twin(loop.config)
    run_sets(loop, drive, clock, twin, range(5))
    clock.advance(0.1)
    loop.poll()
    assert loop.state is ControllerState.SAFE_STOP
    drive.received()
    for k in range(5, 7):  # recovery_sets = 3: two zero answers, the law frozen
        feed(loop, clock, drive.frames(*script(k)))
        assert drive.torques() == [TorqueCommand(0.0, 0.0)]
        assert loop.k == 5
    pose, w_r, w_l = script(7)
    feed(loop, clock, drive.frames(pose, w_r, w_l))
    if allow_recovery:
        assert loop.state is ControllerState.RUNNING
        # The twin skipped sets 5 and 6 too: same adaptation state, reference at t = 5 T.
        assert drive.torques() == [twin.update(twin.measurement(pose, w_r, w_l))[0]]
        assert loop.k == 6
    else:
        assert loop.state is ControllerState.SAFE_STOP
        assert drive.torques() == [TorqueCommand(0.0, 0.0)]


class Recording:
    """The config's law and reference, recording the (t, dt, measurement) and output of every law update."""

    def __init__(self, config: ServiceConfig) -> None:
        twin = Twin(config)
        self.controller, self.reference = twin.controller, twin.reference
        self.name = self.controller.name
        self.calls: list[tuple[float, float, Measurement]] = []
        self.outputs: list[ControlOutput] = []
        self._t_s = math.nan

    def sample(self, t_s: float) -> ReferenceSample:
        self._t_s = t_s
        return self.reference.sample(t_s)

    def update(self, ref: ReferenceSample, meas: Measurement, dt_s: float) -> ControlOutput:
        self.calls.append((self._t_s, dt_s, meas))
        self.outputs.append(self.controller.update(ref, meas, dt_s))
        return self.outputs[-1]

    def reset(self) -> None:
        self.controller.reset()


def recording_rig(
    buses: tuple[can.BusABC, can.BusABC], clock: FakeClock, config: ServiceConfig
) -> tuple[ControlLoop, FakeDrive, Recording]:
    recording = Recording(config)
    loop = ControlLoop(config, buses[0], recording, recording, clock=clock, wall_clock=clock)
    return loop, FakeDrive(buses[1]), recording


def lose(drive: FakeDrive, n: int) -> None:
    """``n`` feedback sets sent by the drive and lost on the bus (their alive counters advance)."""
    for _ in range(n):
        drive.frames(*script(0))


@pytest.mark.parametrize(
    ("lost_before", "t_periods", "dt_periods", "violations"),
    [
        ((0, 0, 1, 0, 2, 0), (0, 1, 3, 4, 7, 8), (1, 1, 2, 1, 3, 1), 0),
        ((1, 0), (0, 1), (1, 1), 0),  # lost before the first update: no clock yet
        # 3 lost > max_delta_counter - 1: set 2 is a WRONGSEQUENCE (rejected, unanswered) and
        # set 3 is in sequence again: its place in the schedule says 5 periods passed since set 1
        # (a period violation against the counter's claim, which the rate check keeps).
        ((0, 0, 3, 0), (0, 1, 6), (1, 1, 5), 1),
    ],
    ids=["lost-1-and-2", "lost-before-first", "gap-beyond-max-delta"],
)
def test_lost_encoder_frames_advance_the_reference_clock_and_the_adaptation_step(
    buses,
    clock: FakeClock,
    lost_before: tuple[int, ...],
    t_periods: tuple[int, ...],
    dt_periods: tuple[int, ...],
    violations: int,
) -> None:
    config = make_config(control={"check_period": True, "period_tolerance": 0.1}, protocol={"max_delta_counter": 3})
    loop, drive, recording = recording_rig(buses, clock, config)
    twin = Twin(config)
    sent = 0
    answered: list[tuple[int, TorqueCommand, Measurement]] = []
    for k, lost in enumerate(lost_before):
        lose(drive, lost)
        sent += lost
        frames = drive.frames(*script(k))
        clock.t_s = 1000.0 + sent * T  # received at the drive's send time: one frame per period
        sent += 1
        feed(loop, clock, frames)
        answered += [(k, torque, twin.measurement(*script(k))) for torque in drive.torques()]
    assert [t for t, _, _ in recording.calls] == pytest.approx([n * T for n in t_periods], abs=1e-15)
    assert [dt for _, dt, _ in recording.calls] == pytest.approx([n * T for n in dt_periods], abs=1e-15)
    assert len(answered) == len(recording.calls) == len(t_periods) == loop.updates
    for (k, torque, sent_meas), (_, _, meas), t_n, dt_n in zip(answered, recording.calls, t_periods, dt_periods):
        assert meas == pytest.approx(sent_meas, rel=1e-14, abs=1e-15), f"set {k}"  # heading unwrapping: ulps
        assert torque == twin.law(meas, t_n * T, dt_n * T)[0], f"set {k}"
    assert loop.k == t_periods[-1] + 1
    assert loop.period_violations == violations
    assert loop.status()["lost_frames"] == sum(dt_periods) - len(dt_periods)  # every counted loss was credited here


def test_reference_clock_pauses_in_safe_stop_whatever_was_lost_and_runs_again_after_recovery(buses, clock: FakeClock) -> None:
    config = make_config(control={"resume_reference": "pause"})
    loop, drive, recording = recording_rig(buses, clock, config)
    for k in range(3):
        feed(loop, clock, drive.frames(*script(k)))
    clock.advance(0.1)
    loop.poll()
    assert loop.state is ControllerState.SAFE_STOP
    for k, lost in zip(range(3, 6), (2, 1, 2)):  # recovery_sets = 3: the third set recovers
        lose(drive, lost)
        feed(loop, clock, drive.frames(*script(k)))
    assert loop.state is ControllerState.RUNNING
    lose(drive, 1)
    feed(loop, clock, drive.frames(*script(6)))
    # Frozen at k = 3 through SAFE_STOP; the recovering update resumes at the next sample with
    # dt = T; a loss after it counts again.
    assert [(round(t / T), round(dt / T)) for t, dt, _ in recording.calls] == [(0, 1), (1, 1), (2, 1), (3, 1), (5, 2)]
    assert loop.k == 6 and loop.updates == 5
    assert sum(dt for _, dt, _ in recording.calls) == pytest.approx(loop.k * T)


def test_odometry_propagates_over_the_lost_periods(buses, clock: FakeClock) -> None:
    config = make_config(pose={"source": "odometry", "initial_axle_x_m": -0.2, "initial_axle_y_m": 0.05})
    loop, drive, recording = recording_rig(buses, clock, config)
    g = config.geometry
    speeds = [quantize(EncoderFeedback(*script(k)[1:])) for k in range(2)]
    feed(loop, clock, drive.frames(None, *script(0)[1:]))
    lose(drive, 2)
    feed(loop, clock, drive.frames(None, *script(1)[1:]))
    (v0, w0), (v1, w1) = (
        (
            0.5 * g.r_m * (e.wheel_speed_right_radps + e.wheel_speed_left_radps),
            0.5 * g.r_m * (e.wheel_speed_right_radps - e.wheel_speed_left_radps) / g.R_m,
        )
        for e in speeds
    )
    axle = integrate_unicycle(Pose(-0.2, 0.05, 0.0), 0.5 * (v0 + v1), 0.5 * (w0 + w1), 3 * T)
    m = mass_center(axle, recording.outputs[0].d_hat)  # M placed with the d_hat of the update before
    meas = recording.calls[1][2]
    assert (meas.x_m, meas.y_m, meas.theta_rad) == pytest.approx(m, rel=1e-12)


def corrupt(msg: can.Message, how: str) -> can.Message:
    data = bytearray(msg.data)
    if how == "crc":
        data[3] ^= 0x40
    elif how == "dlc":
        data = data[:5]
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, dlc=len(data), data=data)


def test_rejected_frames_are_counted_by_reason_then_stop(rig, clock: FakeClock) -> None:
    loop, drive = rig()
    twin = Twin(loop.config)
    run_sets(loop, drive, clock, twin, range(2))
    _pose, w_r, w_l = script(2)
    good = drive.sender.encode(EncoderFeedback(w_r, w_l))
    for _ in range(5):
        drive.sender.encode(EncoderFeedback(w_r, w_l))  # lost on the way: the counter jumps by 6
    jumped = drive.sender.encode(EncoderFeedback(w_r, w_l))
    feed(loop, clock, [corrupt(good, "crc"), corrupt(good, "dlc"), good, good, jumped])
    assert loop.rejected() == {"WRONGCRC": 1, "WRONGDLC": 1, "REPEATED": 1, "WRONGSEQUENCE": 1}
    assert loop.state is ControllerState.RUNNING  # 4 rejected <= max_rejected_in_window = 5
    assert len(drive.torques()) == 1  # only `good` was accepted
    feed(loop, clock, [corrupt(good, "crc"), corrupt(good, "crc")])
    assert loop.state is ControllerState.SAFE_STOP and loop.reason is StopReason.E2E_ERROR
    assert loop.rejected()["WRONGCRC"] == 3


def random_frames(n: int, seed: int) -> list[can.Message]:
    rng = random.Random(seed)
    frames = []
    for _ in range(n):
        kind = rng.random()
        dlc = rng.choice([0, 1, 5, 7, 8, 8, 8, 8])
        data = bytes(rng.getrandbits(8) for _ in range(dlc))
        if kind < 0.02:
            frames.append(can.Message(arbitration_id=rng.getrandbits(10), is_error_frame=True, dlc=8, data=data.ljust(8, b"\0")))
        elif kind < 0.04:
            frames.append(can.Message(arbitration_id=rng.randrange(0x100, 0x10A), is_remote_frame=True, dlc=dlc))
        elif kind < 0.06:
            frames.append(can.Message(arbitration_id=rng.getrandbits(29), is_extended_id=True, dlc=dlc, data=data))
        else:
            arbitration_id = rng.randrange(0x100, 0x10A) if kind < 0.9 else rng.getrandbits(11)
            frames.append(can.Message(arbitration_id=arbitration_id, is_extended_id=False, dlc=dlc, data=data))
    return frames


def test_100k_random_frames_never_crash_and_every_accepted_encoder_frame_is_answered(rig, clock: FakeClock) -> None:
    loop, drive = rig()
    run_sets(loop, drive, clock, Twin(loop.config), range(3))
    frames = random_frames(100_000, seed=5)
    for i, msg in enumerate(frames):
        msg.timestamp = clock.t_s
        loop.handle(msg)
        if i % 100 == 0:
            loop.poll()
            clock.advance(T)
    assert sum(loop.rx.values()) == 100_000 + 6
    rejected = loop.rejected()
    assert {"WRONGCRC", "WRONGDLC", "WRONGSEQUENCE"} <= set(rejected) <= {"WRONGCRC", "WRONGDLC", "WRONGSEQUENCE", "REPEATED"}
    assert rejected["WRONGCRC"] > 10_000 and rejected["WRONGDLC"] > 10_000
    # Frames on our own ids with a good CRC are another controller's, not rejections (and latch).
    foreign = loop.rx["foreign_TorqueCommand"] + loop.rx["foreign_ControllerHeartbeat"]
    assert foreign > 0 and loop.reason is StopReason.SECOND_CONTROLLER
    assert 0 <= sum(rejected.values()) - loop.rx["rejected"] <= foreign
    assert loop.rx["error_frame"] > 1000 and loop.rx["other"] > 1000
    assert loop.state is ControllerState.SAFE_STOP
    # One answer per accepted encoder frame (random ones with a valid CRC included), plus at most
    # the single zero frame of a stale-feedback timeout while the last torque was non-zero.
    answered = len(drive.torques()) + 3
    assert answered == loop.tx["TorqueCommand"]
    assert answered - loop.rx["EncoderFeedback"] in (0, 1)


class NaNController:
    """A law gone wrong: finite for ``good`` updates, then NaN torques."""

    name = "nan"

    def __init__(self, good: int) -> None:
        self.good = good
        self.updates = 0

    def update(self, ref: ReferenceSample, meas: Measurement, dt_s: float) -> ControlOutput:
        self.updates += 1
        tau = 1.0 if self.updates <= self.good else math.nan
        return ControlOutput(tau, -tau, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.2, (1.0, 1.0, 1.0))

    def reset(self) -> None:
        self.updates = 0


def error_frame(classes: int, data1: int = 0) -> can.Message:
    return can.Message(arbitration_id=classes, is_error_frame=True, dlc=8, data=bytes([0, data1, 0, 0, 0, 0, 0, 0]))


def test_bus_off_stops_until_the_controller_restarts(rig, clock: FakeClock) -> None:
    loop, drive = rig()
    twin = Twin(loop.config)
    run_sets(loop, drive, clock, twin, range(3))
    feed(loop, clock, [error_frame(ErrorClass.BUSOFF)])
    assert loop.state is ControllerState.SAFE_STOP and loop.reason is StopReason.BUS_ERROR
    for k in range(3, 8):  # bus-off holds: no recovery however good the feedback
        feed(loop, clock, drive.frames(*script(k)))
        assert drive.torques() == [TorqueCommand(0.0, 0.0)]
    feed(loop, clock, [error_frame(ErrorClass.RESTARTED)])
    for k in range(8, 11):
        feed(loop, clock, drive.frames(*script(k)))
    assert loop.state is ControllerState.RUNNING
    assert loop.status()["error_frames"] == {"BUSOFF": 1, "RESTARTED": 1}


class FullQueueBus(can.BusABC):
    """A bus whose transmit queue is always full, as SocketCAN reports it (ENOBUFS)."""

    def __init__(self) -> None:
        super().__init__(channel="full")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("Failed to transmit: No buffer space available", 105)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, False


def test_enobufs_is_a_counted_fault_not_a_crash(clock: FakeClock) -> None:
    with FullQueueBus() as bus:
        loop = ControlLoop.from_config(make_config(safety={"max_bus_errors_in_window": 4}), bus, clock=clock, wall_clock=clock)
        sender = CanProtocol().sender()
        for k in range(3):
            feed(loop, clock, set_frames(sender, *script(k)))
    assert loop.state is ControllerState.SAFE_STOP and loop.reason is StopReason.BUS_ERROR
    assert loop.bus_health.tx_failures["ENOBUFS"] >= 5
    assert loop.tx["TorqueCommand"] == 0


class BusyThenFreeBus(can.BusABC):
    """Refuses the first ``busy`` sends with ENOBUFS, then keeps what it is given."""

    def __init__(self, busy: int) -> None:
        super().__init__(channel="busy")
        self.busy = busy
        self.sent: list[can.Message] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.busy > 0:
            self.busy -= 1
            raise can.CanOperationError("Failed to transmit: No buffer space available", 105)
        self.sent.append(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, False


def test_shutdown_retries_the_zero_torque_frame_with_its_counter_in_sequence(clock: FakeClock) -> None:
    bus = BusyThenFreeBus(busy=0)
    loop = ControlLoop.from_config(make_config(safety={"max_bus_errors_in_window": 100}), bus, clock=clock, wall_clock=clock)
    sender = CanProtocol().sender()
    for k in range(3):
        feed(loop, clock, set_frames(sender, *script(k)))
    receiver = CanProtocol().receiver()
    before = [receiver.decode(m) for m in bus.sent]
    assert [d.value for d in before if isinstance(d.value, TorqueCommand)][-1] != TorqueCommand(0.0, 0.0)
    bus.busy, bus.sent = 5, []
    loop.shutdown()
    (last,) = [d for d in map(receiver.decode, bus.sent) if isinstance(d.value, TorqueCommand)]
    assert last.value == TorqueCommand(0.0, 0.0)
    assert last.status is E2EStatus.OK  # the retried frame kept its counter: the drive accepts it
    assert loop.bus_health.tx_failures["ENOBUFS"] == 5
    bus.shutdown()


def test_shutdown_gives_up_on_a_bus_that_never_takes_the_frame(clock: FakeClock) -> None:
    with FullQueueBus() as bus:
        loop = ControlLoop.from_config(make_config(), bus, clock=clock, wall_clock=clock)
        loop.shutdown()  # returns (bounded by feedback_timeout_s of wall time) instead of hanging
    assert loop.tx["TorqueCommand"] == 0 and loop.bus_health.tx_failures["ENOBUFS"] > 0
    assert loop.state is ControllerState.SAFE_STOP and loop.reason is StopReason.OPERATOR


def test_drive_fault_stops_and_recovers_when_the_drive_is_enabled(rig, clock: FakeClock) -> None:
    loop, drive = rig()
    run_sets(loop, drive, clock, Twin(loop.config), range(2))
    feed(loop, clock, [drive.sender.encode(DriveStatus(DriveState.FAULT, DriveFault.CMD_TIMEOUT))])
    assert loop.state is ControllerState.SAFE_STOP and loop.reason is StopReason.DRIVE_FAULT
    for k in range(2, 6):
        feed(loop, clock, drive.frames(*script(k)))
    assert loop.state is ControllerState.SAFE_STOP
    feed(loop, clock, [drive.sender.encode(DriveStatus(DriveState.ENABLED, 0))])
    for k in range(6, 9):
        feed(loop, clock, drive.frames(*script(k)))
    assert loop.state is ControllerState.RUNNING


@pytest.mark.parametrize("late", [0.0, 0.8], ids=["on-time", "late-0.8T"])
def test_after_a_loss_beyond_the_counter_the_schedule_counts_the_periods(buses, clock: FakeClock, late: float) -> None:
    """The frame before the loss came 0.6 T late; 5 frames are lost (beyond max_delta_counter), the
    next is WRONGSEQUENCE and the one after in sequence again: its place in the drive's schedule, not
    its distance to the late frame, says how many periods passed (7, not 6). That frame ``late`` T late
    (a drive's first frame after a stall): its place alone rounds to one period more; the counters'
    jump, exact modulo 15, keeps the count. The WRONGSEQUENCE encoder and pose frames, which the
    silence explains, are resyncs, not rejected frames toward E2E_ERROR."""
    config = make_config(control={"check_period": True}, protocol={"max_delta_counter": 3})
    loop, drive, _ = recording_rig(buses, clock, config)
    stamps = {k: k * T for k in range(6)} | {6: 6.6 * T, 12: 12 * T, 13: (13 + late) * T}
    for place in range(14):
        frames = drive.frames(*script(place))
        if place in stamps:
            clock.t_s = 1000.0 + stamps[place]
            feed(loop, clock, frames)
        if place == 6:
            assert loop.k == 7
    assert loop.rejected() == {"WRONGSEQUENCE": 2}  # the pose and the encoder frame of place 12
    assert loop.k == 14 and loop.lost_frames == 6
    assert loop.rx["resync"] == 2 and loop.rx["rejected"] == 0  # the encoder's and the pose frame's


def test_a_counter_jump_that_no_silence_explains_is_a_rejected_frame(buses, clock: FakeClock) -> None:
    """Frames whose counters jumped beyond max_delta_counter arriving on time (a second drive, frames
    replayed out of order): a WRONGSEQUENCE that loss does not explain counts toward E2E_ERROR."""
    config = make_config(control={"check_period": True}, protocol={"max_delta_counter": 3})
    loop, drive, _ = recording_rig(buses, clock, config)
    for place in range(6):
        clock.t_s = 1000.0 + place * T
        feed(loop, clock, drive.frames(*script(place)))
    lose(drive, 5)  # the counters move on, no time passes
    clock.t_s = 1000.0 + 6 * T
    feed(loop, clock, drive.frames(*script(6)))
    assert loop.rx["resync"] == 0 and loop.rx["rejected"] == 2


@pytest.mark.parametrize("late", [0.0, 0.8], ids=["on-time", "previous-late-0.8T"])
@pytest.mark.parametrize("silent", [15, 16, 31])
def test_a_silence_that_wraps_the_counter_is_counted_from_the_schedule(buses, clock: FakeClock, silent: int, late: float) -> None:
    """The drive silent for ``silent`` periods (its counter moved on): the modulo-15 counter reads a
    jump of 16 as 1 (or 15 as REPEATED); the frame's place in the schedule adds the turns. The frame
    before the silence ``late`` T late shortens the gap between receive times below 16 periods; the
    place, from the schedule, still sees them."""
    config = make_config(control={"check_period": True}, safety={"feedback_timeout_s": 1.0})
    loop, drive, _ = recording_rig(buses, clock, config)
    for place in range(6 + silent + 2):
        frames = drive.frames(*script(place))
        if not 6 <= place < 6 + silent:
            clock.t_s = 1000.0 + (place + (late if place == 5 else 0.0)) * T
            feed(loop, clock, frames)
    assert loop.k == 6 + silent + 2 and loop.state is ControllerState.RUNNING
    assert loop.unconfirmed_sets == 1  # the first frame after the silence: its periods, not its measurement


def test_period_violations_counted_from_frame_timestamps_and_an_early_frame_is_refused(rig, clock: FakeClock) -> None:
    loop, drive = rig(make_config(control={"check_period": True, "period_tolerance": 0.5}))
    # Frame 3 delayed by 0.8 T (bus arbitration, a busy drive), frame 4 on time, 0.2 T after it;
    # frame 5 half a period before its place in the drive's schedule; frame 6 on time.
    stamps = [0.0, 0.001, 0.002, 0.0038, 0.004, 0.0043, 0.006]
    for k, stamp in enumerate(stamps):
        clock.t_s = 1000.0 + stamp
        feed(loop, clock, drive.frames(*script(k)))
    assert loop.period_violations == 2  # the delayed frame's interval and the next: counted, not acted upon
    # A delay never makes the next on-time frame look early. Frame 5, early for its place, is refused
    # (WRONGTIME), not answered, its counter not taken: frame 6 is accepted as one frame lost (OKSOMELOST).
    assert loop.rejected() == {"WRONGTIME": 1}
    assert loop.updates == len(stamps) - 1 and loop.k == len(stamps) and loop.state is ControllerState.RUNNING


@pytest.mark.parametrize(("refused", "stamp_s", "reason"), [("crc", 0.002, "WRONGCRC"), ("early", 0.0012, "WRONGTIME")])
def test_a_pose_frame_whose_encoder_frame_is_refused_is_dropped_with_it(
    buses, clock: FakeClock, refused: str, stamp_s: float, reason: str
) -> None:
    """A pose frame is the pose of the next feedback set: when that set's encoder frame is refused (its
    E2E check fails; it comes 0.8 T early for its place), the pose goes with it instead of becoming the
    pose of the set after, a period later. The next update sees what it would have seen had neither frame
    arrived, and the status counts the pose."""
    config = make_config(control={"check_period": True, "period_tolerance": 0.5})

    def run(deliver: bool) -> tuple[ControlLoop, Recording]:
        loop, drive, recording = recording_rig(buses, clock, config)
        for k, stamp in enumerate((0.0, 0.001)):
            clock.t_s = 1000.0 + stamp
            feed(loop, clock, drive.frames(*script(k)))
        if deliver:
            pose_frame, encoder_frame = drive.frames(*script(2))
            clock.t_s = 1000.0 + stamp_s
            feed(loop, clock, [pose_frame, corrupt(encoder_frame, "crc") if refused == "crc" else encoder_frame])
        else:
            lose(drive, 1)
        clock.t_s = 1000.003
        feed(loop, clock, drive.frames(None, *script(3)[1:]))
        drive.received()
        return loop, recording

    (loop, refused_run), (neither, neither_run) = run(deliver=True), run(deliver=False)
    assert loop.rejected() == {reason: 1} and neither.rejected() == {}
    assert loop.status()["pose_frames_unpaired"] == 1 and neither.status()["pose_frames_unpaired"] == 0
    assert len(refused_run.calls) == len(neither_run.calls) == 3
    assert refused_run.calls[-1] == neither_run.calls[-1]
    assert refused_run.calls[-1][2].x_m != pytest.approx(quantize(PoseMeasurement(*script(2)[0])).x_m, abs=1e-4)


def test_odometry_source_runs_without_pose_frames(rig, clock: FakeClock) -> None:
    config = make_config(pose={"source": "odometry", "initial_axle_x_m": -0.2, "initial_axle_y_m": 0.05})
    loop, drive = rig(config)
    twin = Twin(config)
    g = config.geometry
    axle = Pose(-0.2, 0.05, 0.0)
    d_hat = config.d_hat0_m
    for _k in range(2):  # zero wheel speeds: C stays put, M = C + d_hat e(theta) moves with d_hat
        feed(loop, clock, drive.frames(None, 0.0, 0.0))
        m = mass_center(axle, d_hat)
        expected, out = twin.update(Measurement.from_wheel_speeds(*m, 0.0, 0.0, g.r_m, g.R_m))
        assert drive.torques() == [expected]
        d_hat = out.d_hat
    assert loop.state is ControllerState.RUNNING


@pytest.mark.parametrize("odometry_offset", ["fitted", "d_hat"])
def test_the_service_fits_d_between_pose_frames_as_configured(rig, clock: FakeClock, odometry_offset: str) -> None:
    """Pose frames every 10 sets of an M 0.3 m ahead of an axle center that turns at 1 m/s and 5 rad/s,
    with the wheel speeds of that motion: the status reports d fitted to them (the law's d_hat starts
    at 0.2 m and stays near it); with ``odometry_offset = "d_hat"`` nothing is fitted."""
    loop, drive = rig(make_config(pose={"odometry_offset": odometry_offset}))
    g = loop.config.geometry
    v, w = 1.0, 5.0
    speeds = ((v + g.R_m * w) / g.r_m, (v - g.R_m * w) / g.r_m)
    axle = Pose(0.0, 0.0, 0.1)
    for k in range(2000):
        axle = integrate_unicycle(axle, v, w, T) if k else axle
        feed(loop, clock, drive.frames(mass_center(axle, 0.3) if k % 10 == 0 else None, *speeds))
    status = loop.status()
    if odometry_offset == "fitted":
        assert status["odometry_offset_m"] == pytest.approx(0.3, abs=2e-3)
        assert status["odometry_offset_pairs"] == 199 and status["odometry_offset_rejected_pairs"] == 0
    else:
        assert status["odometry_offset_m"] is None and status["odometry_offset_pairs"] == 0
    assert loop.updates == 2000


def stop_by_silence(loop: ControlLoop, drive: FakeDrive, clock: FakeClock, gap_s: float = 10.0) -> None:
    clock.advance(gap_s)
    loop.poll()
    assert loop.state is ControllerState.SAFE_STOP and loop.reason is StopReason.FEEDBACK_TIMEOUT
    drive.received()


@pytest.mark.parametrize("stale_pose_waiting", [False, True])
def test_no_recovery_on_a_pose_from_before_a_feedback_gap(rig, clock: FakeClock, stale_pose_waiting: bool) -> None:
    loop, drive = rig(make_config(pose={"max_propagation_s": 1.0}, control={"resume_reference": "pause"}))
    twin = Twin(loop.config)
    run_sets(loop, drive, clock, twin, range(5))
    if stale_pose_waiting:  # a pose frame whose encoder frame never came, then the drive went silent
        feed(loop, clock, drive.frames(script(5)[0], 0.0, 0.0)[:1])
    stop_by_silence(loop, drive, clock)
    for _ in range(10):  # encoder frames resume, no fresh pose: odometry must not resurrect the old pose
        feed(loop, clock, drive.frames(None, 3.0, 3.0))
        assert drive.torques() == [TorqueCommand(0.0, 0.0)]
    assert loop.state is ControllerState.SAFE_STOP and loop.k == 5
    for k in range(6, 9):  # a fresh pose frame with each set: recovery after recovery_sets = 3
        feed(loop, clock, drive.frames(*script(k)))
    assert loop.state is ControllerState.RUNNING and loop.k == 6


def test_recovery_needs_consecutive_valid_sets_an_incomplete_one_restarts_the_count(rig, clock: FakeClock) -> None:
    loop, drive = rig(make_config(pose={"max_propagation_s": 0.0005}))  # < T: a set without pose is incomplete
    run_sets(loop, drive, clock, Twin(loop.config), range(5))
    stop_by_silence(loop, drive, clock)
    pattern = ["valid", "valid", "incomplete", "valid", "valid"]  # recovery_sets = 3
    for k, kind in enumerate(pattern, start=5):
        pose, w_r, w_l = script(k)
        feed(loop, clock, drive.frames(pose if kind == "valid" else None, w_r, w_l))
        assert drive.torques() == [TorqueCommand(0.0, 0.0)]
        assert loop.state is ControllerState.SAFE_STOP
    feed(loop, clock, drive.frames(*script(10)))
    assert loop.state is ControllerState.RUNNING


@pytest.mark.parametrize("resume", ["nearest", "pause"])
@pytest.mark.parametrize("paused_by", ["sets without a pose", "a stop, one recovery set"])
def test_after_sets_without_a_pose_the_reference_resumes_where_the_robot_went(
    buses, clock: FakeClock, resume: str, paused_by: str
) -> None:
    """A pose lost for longer than odometry may bridge (``max_propagation_s``) leaves the sets
    incomplete while RUNNING: zero torque, the reference paused. The robot went on meanwhile: with
    "nearest" the reference resumes at the sample nearest its posture, as after a stop, not at the
    one after the pause (a real-time soak under load: 30 periods behind, 0.43 at once on the paper
    circle, worked off over minutes); with "pause", at the one after the pause. A stop recovered from
    at its first valid set (``recovery_sets = 1``, no encoder frame between) resumes so too."""
    control = {"resume_reference": resume, "reference": "paper-circle"}  # 10 mm a period: poses tell samples apart
    config = make_config(pose={"max_propagation_s": 0.0005}, control=control, safety={"recovery_sets": 1})
    loop, drive, recording = recording_rig(buses, clock, config)
    t0_s = clock.t_s

    def on_reference(c: int) -> Pose:
        s = recording.reference.sample(c * T)
        return Pose(s.x_m, s.y_m, s.theta_rad)

    for c in range(10):
        feed(loop, clock, drive.frames(on_reference(c), 3.0, 3.0))
    drive.received()
    if paused_by == "sets without a pose":
        for _ in range(10, 30):  # 20 ms without a pose frame: below the feedback timeout, no stop
            feed(loop, clock, drive.frames(None, 3.0, 3.0))
            assert drive.torques() == [TorqueCommand(0.0, 0.0)] and loop.state is ControllerState.RUNNING
    else:
        stop_by_silence(loop, drive, clock, gap_s=0.1)
    assert len(recording.calls) == 10
    now = round((clock.t_s - t0_s) / T)  # the sample the robot, on the reference, has reached
    feed(loop, clock, drive.frames(on_reference(now), 3.0, 3.0))
    assert loop.state is ControllerState.RUNNING and len(recording.calls) == 11
    assert round(recording.calls[-1][0] / T) == (now if resume == "nearest" else 10)
    assert recording.calls[-1][1] == T  # the adaptation resumes with one period


def test_odometry_source_does_not_recover_after_a_feedback_gap(rig, clock: FakeClock) -> None:
    loop, drive = rig(make_config(pose={"source": "odometry", "initial_axle_x_m": -0.2, "initial_axle_y_m": 0.05}))
    for _ in range(3):
        feed(loop, clock, drive.frames(None, 3.0, 3.0))
    assert loop.state is ControllerState.RUNNING and loop.k == 3
    stop_by_silence(loop, drive, clock)
    for _ in range(20):  # the robot may have moved during the gap: dead reckoning has lost it for good
        feed(loop, clock, drive.frames(None, 3.0, 3.0))
        assert drive.torques() == [TorqueCommand(0.0, 0.0)]
    assert loop.state is ControllerState.SAFE_STOP and loop.k == 3


def test_a_slow_first_encoder_frame_is_no_gap(rig, clock: FakeClock) -> None:
    loop, drive = rig(make_config(pose={"source": "odometry", "initial_axle_x_m": -0.2, "initial_axle_y_m": 0.05}))
    clock.advance(5.0)  # the drives come up long after the service
    loop.poll()
    feed(loop, clock, drive.frames(None, 3.0, 3.0))
    assert loop.state is ControllerState.RUNNING and loop.k == 1


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_frame_log_holds_every_frame_in_and_out(rig, clock: FakeClock, tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"frames{suffix}"
    writer = can.Logger(path)
    loop, drive = rig(frame_log=writer)
    for k in range(3):
        feed(loop, clock, drive.frames(*script(k)))
    writer.stop()
    logged = list(can.LogReader(path))
    assert len(logged) == sum(loop.rx.values()) + sum(loop.tx.values())
    ids = [m.arbitration_id for m in logged]
    assert ids.count(0x100) == 3 and ids.count(0x101) == 3 and ids.count(0x102) == 3


@pytest.mark.parametrize("flush_interval_s", [0.0, 0.05])
def test_the_frame_log_is_on_disk_within_its_flush_interval_and_the_loop_does_not_spin(
    rig, clock: FakeClock, tmp_path: Path, flush_interval_s: float
) -> None:
    """0: every frame is written out as it is logged, with no timer (a deadline of "now" would spin the loop)."""
    path = tmp_path / "frames.log"
    writer = can.Logger(path)
    loop, drive = rig(make_config(logging={"frame_log_flush_interval_s": flush_interval_s}), frame_log=writer)
    for k in range(100):  # 0.1 s of the loop's clock
        feed(loop, clock, drive.frames(*script(k)))
        loop.poll()
        assert loop.next_deadline_s > clock()  # the timers just ran: the next is later
    on_disk = len(list(can.LogReader(path)))  # read before the writer is stopped (and flushed)
    frames = sum(loop.rx.values()) + sum(loop.tx.values())
    if flush_interval_s:
        assert 0 < on_disk < frames
    else:
        assert on_disk == frames
    writer.stop()


def test_status_line_in_json(rig, clock: FakeClock) -> None:
    stream = io.StringIO()
    logger = configure_logging("json", "info", stream)
    loop, drive = rig(make_config(logging={"status_interval_s": 0.01}), logger=logger)
    for k in range(12):
        feed(loop, clock, drive.frames(*script(k)))
    status = [json.loads(line) for line in stream.getvalue().splitlines() if '"status"' in line]
    assert status, stream.getvalue()
    line = status[0]
    assert line["event"] == "status" and line["state"] == "RUNNING"
    assert line["rate_hz"] == pytest.approx(1000.0, rel=0.15)
    assert line["loop_p50_us"] > 0 and line["loop_p99_us"] >= line["loop_p50_us"]
    assert line["rx"]["EncoderFeedback"] >= 10 and line["rejected"] == {}


def test_the_keepalive_comes_from_the_timers_at_its_interval(rig, clock: FakeClock) -> None:
    """systemd's WATCHDOG=1: called by ``poll`` every interval of the loop's clock, from its first turn."""
    calls: list[float] = []
    loop, drive = rig(keepalive=lambda: calls.append(clock()), keepalive_interval_s=0.25)
    t0 = clock()
    for k in range(1000):  # 1 s of feedback sets, answered as ever
        feed(loop, clock, drive.frames(*script(k)))
        assert loop.deadline_s <= calls[-1] + 0.25
    assert calls[0] == t0 and len(calls) == 4  # at 0, 0.25, 0.5 and 0.75 s, each at the first turn after it
    assert all(-1e-9 <= t - t0 - 0.25 * i <= T + 1e-9 for i, t in enumerate(calls))
    assert loop.tx["TorqueCommand"] == 1000
    clock.advance(10.0)  # a stall: the next turn sends one, not the 40 it missed
    loop.poll()
    assert len(calls) == 5 and calls[-1] == clock()


def test_run_is_ready_once_the_drives_are_up_and_not_when_their_bring_up_fails(rig, monkeypatch: pytest.MonkeyPatch) -> None:
    """``on_ready`` (systemd's READY=1) comes after ``start`` and before the timers' first turn."""
    order: list[str] = []
    stop = threading.Event()
    loop, _ = rig(keepalive=lambda: order.append("keepalive"), keepalive_interval_s=1.0)
    start = loop.start

    def recorded_start() -> None:
        order.append("start")
        start()

    def ready() -> None:
        order.append("ready")
        stop.set()  # one turn of the timers, then the loop ends

    monkeypatch.setattr(loop, "start", recorded_start)
    loop.run(stop, on_ready=ready)
    assert order == ["start", "ready", "keepalive"]

    def no_answer() -> None:
        raise DriveBringUpError("cia402 right wheel: no SDO answer")

    failing, _ = rig()
    monkeypatch.setattr(failing, "start", no_answer)
    with pytest.raises(DriveBringUpError):
        failing.run(threading.Event(), on_ready=lambda: pytest.fail("ready after a failed bring-up"))


@pytest.mark.parametrize("interval_s", [math.inf, 0.0, -1.0, math.nan])
def test_a_keepalive_needs_a_finite_interval(rig, interval_s: float) -> None:
    with pytest.raises(ValueError, match="keepalive_interval_s"):
        rig(keepalive=lambda: None, keepalive_interval_s=interval_s)


def test_run_in_lockstep_then_stop_commands_zero_torque(buses: tuple[can.BusABC, can.BusABC]) -> None:
    """The real loop on the bus: the drive publishes, waits for the answer, steps; then stop."""
    config = make_config(logging={"status_interval_s": 0}, safety={"feedback_timeout_s": 1.0})
    loop = ControlLoop.from_config(config, buses[0])
    drive = FakeDrive(buses[1])
    twin = Twin(config)
    stop = threading.Event()
    thread = threading.Thread(target=loop.run, args=(stop,))
    thread.start()
    try:
        for k in range(200):
            pose, w_r, w_l = script(k)
            for msg in drive.frames(pose, w_r, w_l):
                drive.bus.send(msg)
            while True:
                msg = drive.bus.recv(2.0)
                assert msg is not None, f"no answer to set {k}"
                value = drive.receiver.decode(msg).value
                if isinstance(value, TorqueCommand):
                    break
            assert value == twin.update(twin.measurement(pose, w_r, w_l))[0]
    finally:
        stop.set()
        thread.join(5.0)
    assert not thread.is_alive()
    after = drive.received()
    assert [v for v in after if isinstance(v, TorqueCommand)] == [TorqueCommand(0.0, 0.0)]
    assert after[-1] == ControllerHeartbeat(ControllerState.SAFE_STOP, StopReason.OPERATOR)


class FailingHeartbeatBus(can.BusABC):
    """A bus on which every ControllerHeartbeat send fails (ENOBUFS); other frames go out."""

    def __init__(self) -> None:
        super().__init__(channel="heartbeat-fails")
        self.sent: list[can.Message] = []
        self._heartbeat_id = CanProtocol().frame_id(ControllerHeartbeat)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id == self._heartbeat_id:
            raise can.CanOperationError("Failed to transmit: No buffer space available", 105)
        self.sent.append(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, False


def test_a_fault_raised_by_the_transition_to_running_keeps_torque_zero_and_the_law_frozen(clock: FakeClock) -> None:
    """The heartbeat announcing INIT -> RUNNING fails, and that failure stops the loop (BUS_ERROR):
    the set that triggered the transition gets zero torque and no law update."""
    bus = FailingHeartbeatBus()
    loop = ControlLoop.from_config(make_config(safety={"max_bus_errors_in_window": 0}), bus, clock=clock, wall_clock=clock)
    feed(loop, clock, set_frames(CanProtocol().sender(), *script(0)))
    bus.shutdown()
    assert loop.state is ControllerState.SAFE_STOP and loop.reason is StopReason.BUS_ERROR
    protocol = CanProtocol()
    receiver = protocol.receiver()
    torques = [receiver.decode(m).value for m in bus.sent if m.arbitration_id == protocol.frame_id(TorqueCommand)]
    assert torques == [TorqueCommand(0.0, 0.0)]
    assert loop.updates == 0 and loop.k == 0


class RaisingController(NaNController):
    """A law that refuses a non-finite torque as the shipped laws do (``ValueError``), after ``good`` updates."""

    name = "raising"

    def update(self, ref: ReferenceSample, meas: Measurement, dt_s: float) -> ControlOutput:
        out = super().update(ref, meas, dt_s)
        if not math.isfinite(out.tau_right_Nm):
            raise ValueError(f"non-finite torque ({out.tau_right_Nm}, {out.tau_left_Nm}) from measurement {meas}")
        return out


def test_the_real_law_refuses_a_non_finite_torque_by_raising() -> None:
    """Why RaisingController models the shipped law: a NaN measurement makes update raise, not return NaN."""
    config = make_config()
    c = config.control
    controller = make_controller(config.controller_kind, config.controller)
    with pytest.raises(ValueError, match="non-finite torque"):
        controller.update(make_reference(c.reference, c.reference_d_m).sample(0.0), Measurement(math.nan, 0.0, 0.0, 0.0, 0.0), T)


@pytest.mark.parametrize("law", [NaNController, RaisingController], ids=["returns-nan", "raises"])
def test_non_finite_output_stops_for_good_instead_of_crashing_the_loop(buses, clock: FakeClock, law: type[NaNController]) -> None:
    config = make_config()
    c = config.control
    controller = law(good=2)
    loop = ControlLoop(config, buses[0], controller, make_reference(c.reference, c.reference_d_m), clock=clock, wall_clock=clock)
    drive = FakeDrive(buses[1])
    sent: list[Any] = []
    for k in range(10):
        feed(loop, clock, drive.frames(*script(k)))
        sent += drive.received()
    answers = [v for v in sent if isinstance(v, TorqueCommand)]
    assert answers == [TorqueCommand(1.0, -1.0)] * 2 + [TorqueCommand(0.0, 0.0)] * 8
    assert loop.state is ControllerState.SAFE_STOP and loop.reason is StopReason.NON_FINITE_OUTPUT
    # the refused update is answered with zero before the stop is announced
    stop = sent.index(ControllerHeartbeat(ControllerState.SAFE_STOP, StopReason.NON_FINITE_OUTPUT))
    assert sent[stop - 1] == TorqueCommand(0.0, 0.0) and sent[stop - 2] == TorqueCommand(1.0, -1.0)
    # frozen after the NaN, no recovery despite valid feedback
    assert controller.updates == 3 and loop.updates == 2


class LinkDownBus(can.BusABC):
    """A bus whose receive fails as SocketCAN's does when the link goes down: ``fail`` receives
    raise CanOperationError ENETDOWN, then they just time out. Sends are recorded."""

    def __init__(self, fail: int) -> None:
        super().__init__(channel="link-down")
        self.fail = fail
        self.receives = 0
        self.sent: list[can.Message] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self.receives += 1
        if self.receives <= self.fail:
            raise can.CanOperationError("Error receiving: Network is down", errno.ENETDOWN)
        threading.Event().wait(min(timeout or 0.0, 0.01))
        return None, False


@pytest.mark.parametrize("fail", [1, 1_000_000])
def test_a_failing_receive_is_a_counted_bus_error_not_the_end_of_the_loop(fail: int) -> None:
    bus = LinkDownBus(fail)
    loop = ControlLoop.from_config(make_config(safety={"max_bus_errors_in_window": 0}), bus)
    stop = threading.Event()
    errors: list[BaseException] = []

    def run() -> None:
        try:
            loop.run(stop)
        except BaseException as error:
            errors.append(error)

    thread = threading.Thread(target=run)
    thread.start()
    try:
        for _ in range(500):
            if bus.receives > 5 or not thread.is_alive():
                break
            threading.Event().wait(0.01)
        assert thread.is_alive() and not errors, errors
    finally:
        stop.set()
        thread.join(5.0)
        bus.shutdown()
    assert not thread.is_alive() and not errors, errors
    assert loop.bus_health.rx_failures["ENETDOWN"] == min(fail, bus.receives)
    if fail > 1:  # a receive that keeps failing at once waits like a receive, it does not spin
        assert bus.receives < 200
    assert loop.reason is StopReason.OPERATOR
    protocol = CanProtocol()
    torque_id = protocol.frame_id(TorqueCommand)
    assert [m for m in bus.sent if m.arbitration_id == torque_id], "shutdown commands zero torque"


# ------------------------------------------------------------------------------------------------
# Hardening (issue 10, items 1-3 and 5): receive times, replays, a second controller, the rate.


def realtime_config(**safety: Any) -> ServiceConfig:
    """Checks of a real-time run: period and rate checked, the default bound on feedback age."""
    return make_config(control={"check_period": True}, safety={"max_feedback_age_s": 0.02, **safety})


def test_feedback_older_than_the_bound_never_produces_a_torque_and_recovery_needs_fresh_sets(rig, clock: FakeClock) -> None:
    """A stall of 2 s (SIGSTOP, a GC pause, swap): the frames queued meanwhile arrive at once with their
    kernel receive times; none of them may be answered with a torque or count toward recovery."""
    loop, drive = rig(
        make_config(control={"check_period": True, "resume_reference": "pause"}, safety={"max_feedback_age_s": 0.02})
    )
    twin = Twin(loop.config)
    run_sets(loop, drive, clock, twin, range(5))
    received_s = clock.t_s
    backlog = []
    for k in range(5, 205):  # 200 sets queued in the socket during the stall, stamped on receipt
        frames = drive.frames(*script(k))
        for msg in frames:
            msg.timestamp = received_s + (k - 5) * T
        backlog += frames
    clock.advance(2.0)  # the process runs again
    for msg in backlog:
        loop.handle(msg)
        loop.poll()
    torques = drive.torques()
    assert len(torques) >= 200 and all(t == TorqueCommand(0.0, 0.0) for t in torques)
    # The first timer after the stall sees 2 s without a valid set; stale frames while RUNNING say so.
    assert loop.state is ControllerState.SAFE_STOP
    assert loop.reason in (StopReason.FEEDBACK_TIMEOUT, StopReason.STALE_FEEDBACK)
    assert loop.rx["stale"] == 400 and loop.updates == 5
    # Fresh sets in real time: recovery after recovery_sets of them, the law resumes where it stopped.
    for k in range(205, 205 + loop.config.safety.recovery_sets - 1):
        feed(loop, clock, drive.frames(*script(k)))
        assert drive.torques() == [TorqueCommand(0.0, 0.0)] and loop.state is ControllerState.SAFE_STOP
    feed(loop, clock, drive.frames(*script(300)))
    assert loop.state is ControllerState.RUNNING
    assert drive.torques() == [twin.update(twin.measurement(*script(300)))[0]]


@pytest.mark.parametrize("age_periods", [12, 13, 14, 29])
def test_a_replayed_encoder_frame_is_refused_and_the_genuine_stream_goes_on(rig, clock: FakeClock, age_periods: int) -> None:
    """A captured encoder frame replayed between two genuine ones: its counter fits (modulo 15) but
    it comes too early for it; it is refused (WRONGTIME), unanswered, and the next genuine frame is
    in sequence, so the reference clock does not move."""
    loop, drive = rig(realtime_config())
    twin = Twin(loop.config)
    captured: list[can.Message] = []
    for k in range(40):
        frames = drive.frames(*script(k))
        captured.append(frames[-1])
        feed(loop, clock, frames)
        assert drive.torques() == [twin.update(twin.measurement(*script(k)))[0]]
    clock.advance(-0.6 * T)  # 0.4 T after the last genuine frame
    replay = captured[-1 - age_periods]
    feed(loop, clock, [replay])
    assert drive.torques() == []
    assert loop.rejected() == {"WRONGTIME": 1}
    clock.advance(-0.4 * T)
    for k in range(40, 45):
        feed(loop, clock, drive.frames(*script(k)))
        assert drive.torques() == [twin.update(twin.measurement(*script(k)))[0]], f"set {k}"
    assert loop.state is ControllerState.RUNNING and loop.k == 45


class MarkingBus(VirtualBus):
    """A virtual bus that sets every frame's ``is_rx`` as told: True as python-can's udp_multicast
    leaves its own frames handed back; False as python-can's socketcan marks every frame created on
    this host (MSG_DONTROUTE), another process's too."""

    def __init__(self, channel: str, is_rx: bool, receive_own_messages: bool) -> None:
        super().__init__(channel=channel, receive_own_messages=receive_own_messages)
        self.is_rx = is_rx

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        msg, filtered = super()._recv_internal(timeout)
        if msg is not None:
            msg.is_rx = self.is_rx
        return msg, filtered


def test_udp_multicast_is_a_bus_that_echoes_its_own_frames() -> None:
    assert echoes_own_frames(object.__new__(UdpMulticastBus))  # an instance without its socket
    for own in (True, False):
        with VirtualBus(channel=f"e-{uuid.uuid4().hex}", receive_own_messages=own) as bus:
            assert echoes_own_frames(bus) is own


@pytest.mark.parametrize(
    ("is_rx", "echo"),
    [(True, False), (True, True), (False, True), (False, False)],
    ids=["virtual", "echo-unmarked (udp_multicast)", "echo-marked", "local-frames-marked (socketcan)"],
)
def test_its_own_frames_handed_back_are_its_echo_but_a_second_service_latches_both(
    clock: FakeClock, is_rx: bool, echo: bool
) -> None:
    """Two services on one bus, started together: each sees the other's torque frames on its own
    command id, byte for byte its own, and both latch SECOND_CONTROLLER, on every bus: also where the
    bus hands a sender its own frames back (the service's torques and heartbeats are then its echo,
    whatever ``is_rx`` says) and where python-can marks every frame created on this host as not
    received (socketcan: two services on one computer; vcan0 showed it)."""
    channel = f"svc-{uuid.uuid4().hex}"
    ctl, twin = (MarkingBus(channel, is_rx, receive_own_messages=echo) for _ in range(2))
    drv = VirtualBus(channel=channel)
    try:
        config = realtime_config()
        drive = FakeDrive(drv)

        def run(*loops: ControlLoop) -> None:
            for k in range(20):
                for msg in drive.frames(*script(k)):
                    drv.send(msg)
                for loop in loops:
                    while (msg := loop.bus.recv(0.0)) is not None:
                        msg.timestamp = clock.t_s
                        loop.step(msg)
                clock.advance(T)

        alone = ControlLoop.from_config(config, ctl, clock=clock, wall_clock=clock)
        run(alone)
        assert alone.state is ControllerState.RUNNING and alone.updates == 20
        assert alone.rx["own_echo"] >= (20 + 1 if echo else 0)  # every torque frame and heartbeat sent
        assert not any(key.startswith("foreign_") for key in alone.rx)
        pair = [ControlLoop.from_config(config, bus, clock=clock, wall_clock=clock) for bus in (ctl, twin)]
        run(*pair)
        for loop in pair:
            assert loop.state is ControllerState.SAFE_STOP and loop.reason is StopReason.SECOND_CONTROLLER
            assert loop.rx["foreign_TorqueCommand"] > 0
        assert not pair[0].state_machine.can_recover  # latched: good feedback does not bring them back
    finally:
        for bus in (ctl, twin, drv):
            bus.shutdown()


@pytest.mark.parametrize(("rate", "reason"), [(10.0, StopReason.FEEDBACK_RATE), (0.4, StopReason.FEEDBACK_RATE)])
def test_feedback_at_the_wrong_rate_is_a_fault_not_a_faster_clock(rig, clock: FakeClock, rate: float, reason: StopReason) -> None:
    loop, drive = rig(realtime_config(feedback_timeout_s=1.0, max_feedback_age_s=1.0))
    twin = Twin(loop.config)
    run_sets(loop, drive, clock, twin, range(3))
    k_before = loop.k
    nonzero_after_fault = 0
    for k in range(3, 3 + 200):
        frames = drive.frames(*script(k))
        for msg in frames:
            msg.timestamp = clock.t_s
            loop.handle(msg)
        loop.poll()
        clock.advance(T / rate)
        torques = drive.torques()
        if loop.state is not ControllerState.RUNNING:
            nonzero_after_fault += sum(t != TorqueCommand(0.0, 0.0) for t in torques)
    assert loop.state is ControllerState.SAFE_STOP and loop.reason is reason
    assert nonzero_after_fault == 0
    assert loop.k - k_before < loop.config.control.rate_window_sets + 2  # the reference did not run 10x


def test_a_single_feedback_gap_is_not_a_rate_fault(rig, clock: FakeClock) -> None:
    """A drive that paused for two rate windows (its counter did not move) and goes on at its rate: a gap,
    for the feedback timeout to judge, not a wrong rate; the median interval is still one period. The
    counter says one period: a frame in sequence keeps the counter's claim where the schedule's place
    does not agree with it (a frame held up in a queue looks the same to the receive times)."""
    loop, drive = rig(realtime_config(feedback_timeout_s=1.0, max_feedback_age_s=1.0))
    window = loop.config.control.rate_window_sets
    run_sets(loop, drive, clock, Twin(loop.config), range(window + 5))
    clock.advance(2 * window * T)
    for k in range(window + 5, 2 * window + 10):
        feed(loop, clock, drive.frames(*script(k)))
        assert len(drive.torques()) == 1 and loop.state is ControllerState.RUNNING
    assert loop.period_violations == 1 and loop.k == 2 * window + 10


def test_a_frame_held_up_beyond_the_counters_range_keeps_its_counters_claim(buses, clock: FakeClock) -> None:
    """A frame in sequence (counter + 1) that arrives 22 periods late (held up in a sender's queue, a
    stalled drive process) is one period to the reference, not 22: its place (23) does not agree with
    its counter (1 or 16), and the next frames after it, lost meanwhile, are counted by the counter."""
    config = make_config(control={"check_period": True}, safety={"feedback_timeout_s": 1.0})
    loop, drive, _ = recording_rig(buses, clock, config)
    for place in range(6):
        clock.t_s = 1000.0 + place * T
        feed(loop, clock, drive.frames(*script(place)))
    clock.t_s = 1000.0 + 28 * T  # place 6's frames, 22 periods late
    feed(loop, clock, drive.frames(*script(6)))
    assert loop.k == 7 and loop.lost_frames == 0


def received_as_the_emulator_sends(n: int, stalls: dict[int, tuple[str, float]]) -> list[tuple[int, float]]:
    """(cycle, receive time [periods]) of the encoder frames a drive stalled at ``stalls`` sends, by
    robot_hil's real-time rules: a cycle whose tick passed more than a period ago is caught up
    unsent, and so is a frame whose period passed before it was sent. ``stalls[c] = ("before", s)``:
    the drive stalls s periods before cycle c; ``("held", s)``: cycle c's frame, found on time, waits
    s periods before it goes out (received that late)."""
    sent, now = [], 0.0
    for c in range(n):
        point, s = stalls.get(c, ("", 0.0))
        now += s if point == "before" else 0.0
        if now - c > 1.0:
            continue
        now += s if point == "held" else 0.0
        sent.append((c, now))
        now = max(now + 0.01, c + 1.0)
    return sent


@pytest.mark.parametrize("held", [15.0, 15.4, 16.3])
def test_a_frame_held_up_a_turn_of_the_counter_moves_the_reference_on_without_a_law_update(
    buses, clock: FakeClock, held: float
) -> None:
    """Place 20's frames held up ``held`` periods (sent on time, received late: a drive stalled between
    deciding to send and sending), the cycles whose ticks passed meanwhile not sent, as the drive
    emulator catches up. The held frame's place agrees with a wrap of the counter: it is credited
    those periods but answered with zero torque and no law update (a reference 15 periods ahead of
    its measurement would be a kick); the drive's next frames keep the count right."""
    config = make_config(control={"check_period": True}, safety={"feedback_timeout_s": 1.0})
    loop, drive, _ = recording_rig(buses, clock, config)
    n = 60
    frames = {c: drive.frames(*script(c)) for c in range(n)}  # every cycle's counters move on
    for place, received in received_as_the_emulator_sends(n, {20: ("held", held)}):
        clock.t_s = 1000.0 + received * T
        updates, _ = loop.updates, drive.torques()
        feed(loop, clock, frames[place])
        if place == 20:
            assert loop.unconfirmed_sets == 1 and loop.updates == updates
            assert drive.torques() == [TorqueCommand(0.0, 0.0)]
    assert loop.k == n and loop.unconfirmed_sets == 1 and loop.state is ControllerState.RUNNING


@pytest.mark.parametrize(
    "stalls",
    [
        {40: ("held", 18.4)},  # the next frame wraps the counter (18 reads as 3) soon after the held one
        {40: ("held", 16.2)},
        {40: ("held", 4.5), 41: ("before", 12.0)},  # a frame that came late, then a silence that wraps the counter
        {40: ("before", 17.5), 57: ("held", 10.3)},  # a silence, then a frame held up: place and counter disagree
        {41: ("before", 39.4), 81: ("held", 14.6)},  # a resync after a silence, then a frame held up a turn
        {40: ("before", 13.2)},
        {40: ("before", 15.6)},
    ],
    ids=["held-18.4", "held-16.2", "late-then-silent", "silent-then-held", "resync-then-held", "silent-13.2", "silent-15.6"],
)
def test_every_law_update_uses_the_reference_sample_of_its_frames_cycle(
    buses, clock: FakeClock, stalls: dict[int, tuple[str, float]]
) -> None:
    check_law_updates_against_the_drives_cycles(buses, clock, 100, stalls)


def random_stalls(seed: int, cycles: range, share: float, longest: float) -> dict[int, tuple[str, float]]:
    """Stalls of up to ``longest`` periods at a ``share`` of ``cycles``, before a cycle or holding its frame."""
    rng = random.Random(seed)
    return {c: (rng.choice(("before", "held")), rng.uniform(0.0, longest)) for c in cycles if rng.random() < share}


@pytest.mark.parametrize("seed", range(12))
def test_random_drive_stalls_never_run_the_law_off_its_frames_cycle(buses, clock: FakeClock, seed: int) -> None:
    """The same property under random stalls (3 % of the cycles, up to 20 periods each: far more than
    a loaded machine gives the drive emulator) once the schedule is established, and the last cycles clean."""
    check_law_updates_against_the_drives_cycles(buses, clock, 300, random_stalls(seed, range(60, 260), 0.03, 20.0))


def check_law_updates_against_the_drives_cycles(
    buses: tuple[can.BusABC, can.BusABC], clock: FakeClock, n: int, stalls: dict[int, tuple[str, float]]
) -> None:
    """Whatever a stalled drive held up or never sent, the law never runs with a reference sample
    other than its measurement's: a sample a turn of the counter (15 periods) off is a kick (on the
    paper circle, 10 m/s, an error of 0.2 at once). Frames whose periods the counter and the
    schedule do not confirm are answered with zero torque, without a law update."""
    config = make_config(control={"check_period": True}, safety={"feedback_timeout_s": 1.0})
    loop, drive, recording = recording_rig(buses, clock, config)
    frames = {c: drive.frames(*script(c)) for c in range(n)}  # every cycle's counters move on
    received = received_as_the_emulator_sends(n, stalls)
    for c, t in received:
        clock.t_s = 1000.0 + t * T
        updates = len(recording.calls)
        feed(loop, clock, frames[c])
        torques = drive.torques()
        if len(recording.calls) > updates:
            assert round(recording.calls[-1][0] / T) == c, f"cycle {c}"
        else:  # refused (a resync), or answered with zero
            assert set(torques) <= {TorqueCommand(0.0, 0.0)}, f"cycle {c}"
    # Only the frames around a stall go without a law update (refused in a resync, or unconfirmed).
    assert loop.state is ControllerState.RUNNING and loop.k == n and len(recording.calls) >= len(received) - 4 * len(stalls)


# ------------------------------------------------------------------------------------------------
# The frame log (item 7): its failures never stop control unless configured; rotation by size.


class FailingWriter:
    """A frame log writer whose every write fails with ``error``."""

    def __init__(self, error: Exception) -> None:
        self.calls = 0
        self.error = error

    def __call__(self, msg: can.Message) -> None:
        self.calls += 1
        raise self.error


WRITE_FAILURES = {
    "full-disk": OSError(errno.ENOSPC, "No space left on device"),
    "closed": ValueError("I/O operation on closed file."),
    "format": struct.error("'H' format requires 0 <= number <= 65535"),  # python-can's BLF writer
}


@pytest.mark.parametrize("failure", WRITE_FAILURES)
@pytest.mark.parametrize(("policy", "state"), [("continue", ControllerState.RUNNING), ("stop", ControllerState.SAFE_STOP)])
def test_a_failing_frame_log_is_counted_and_control_goes_on_or_stops_as_configured(
    rig, clock: FakeClock, policy: str, state: ControllerState, failure: str
) -> None:
    writer = FailingWriter(WRITE_FAILURES[failure])
    loop, drive = rig(make_config(logging={"on_frame_log_failure": policy}), frame_log=writer)
    twin = Twin(loop.config)
    if policy == "continue":
        run_sets(loop, drive, clock, twin, range(20))
    else:
        for k in range(20):
            feed(loop, clock, drive.frames(*script(k)))
        assert all(t == TorqueCommand(0.0, 0.0) for t in drive.torques())
        assert loop.reason is StopReason.FRAME_LOG and not loop.state_machine.can_recover
    assert loop.state is state
    assert loop.frame_log is not None and loop.frame_log.failures == writer.calls > 20
    assert loop.status()["frame_log_failures"] == writer.calls


def test_the_frame_log_rotates_by_size_and_keeps_every_frame(rig, clock: FakeClock, tmp_path: Path) -> None:
    path = tmp_path / "frames.log"
    writer = open_writer(str(path), max_bytes=4096)
    loop, drive = rig(make_config(logging={"frame_log_max_bytes": 4096}), frame_log=writer)
    for k in range(300):
        feed(loop, clock, drive.frames(*script(k)))
    assert loop.frame_log is not None
    loop.frame_log.stop()
    files = sorted(tmp_path.glob("frames*.log"))
    assert len(files) >= 5 and all(f.stat().st_size <= 4096 + 100 for f in files)
    frames = [m for f in files for m in can.LogReader(str(f))]
    assert len(frames) == loop.frame_log.written == sum(loop.rx.values()) + sum(loop.tx.values())


class StallingController:
    """The real law, but the process is stopped (SIGSTOP, swap) while it computes."""

    def __init__(self, law: Any, clock: FakeClock, stall_s: float) -> None:
        self.law, self.clock, self.stall_s = law, clock, stall_s
        self.name = law.name

    def update(self, ref: ReferenceSample, meas: Measurement, dt_s: float) -> ControlOutput:
        out = self.law.update(ref, meas, dt_s)
        self.clock.advance(self.stall_s)
        return out

    def reset(self) -> None:
        self.law.reset()


class StallingBus(can.BusABC):
    """A bus whose ``send`` puts the frame out, then the process is stopped for ``stall_s`` (once)."""

    def __init__(self, inner: can.BusABC, clock: FakeClock) -> None:
        super().__init__(channel=inner.channel_info)
        self.inner, self.clock, self.stall_s = inner, clock, 0.0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)
        self.clock.advance(self.stall_s)
        self.stall_s = 0.0

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.inner.recv(timeout), False


@pytest.fixture
def stalling_bus(buses: tuple[can.BusABC, can.BusABC], clock: FakeClock) -> Iterator[StallingBus]:
    bus = StallingBus(buses[0], clock)
    yield bus
    bus.shutdown()


@pytest.mark.parametrize(
    ("stalled", "expected"),
    [
        ("computing", ["zero", "heartbeat"]),  # late before it went out: never sent
        # stopped after the last check, before the send: taken back at once, before the stop is announced
        ("sending", ["torque", "zero", "heartbeat"]),
    ],
)
def test_a_torque_that_is_late_is_not_sent_or_taken_back_at_once(
    buses, stalling_bus: StallingBus, clock: FakeClock, stalled: str, expected: list[str]
) -> None:
    config = realtime_config()
    c = config.control
    law = StallingController(make_controller(config.controller_kind, config.controller), clock, stall_s=0.0)
    loop = ControlLoop(config, stalling_bus, law, make_reference(c.reference, c.reference_d_m), clock=clock, wall_clock=clock)
    drive = FakeDrive(buses[1])
    for k in range(5):
        feed(loop, clock, drive.frames(*script(k)))
    assert all(t != TorqueCommand(0.0, 0.0) for t in drive.torques())
    if stalled == "computing":
        law.stall_s = 2.0
    else:
        stalling_bus.stall_s = 2.0
    feed(loop, clock, drive.frames(*script(5)))
    kinds = {
        ControllerHeartbeat(ControllerState.SAFE_STOP, StopReason.STALE_FEEDBACK): "heartbeat",
        TorqueCommand(0.0, 0.0): "zero",
    }
    sent = [kinds.get(v, "torque") for v in drive.received()]
    assert sent[: len(expected)] == expected and set(sent[len(expected) :]) <= {"heartbeat"}  # then the timer's beats
    assert loop.reason is StopReason.STALE_FEEDBACK
