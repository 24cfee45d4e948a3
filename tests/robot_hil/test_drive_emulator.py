"""The drive emulator around the plant FMU, against a scripted controller on python-can's virtual bus."""

from __future__ import annotations

import itertools
import math
import random
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import can
import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import fmi2Discard

from can_protocol import (
    CanProtocol,
    ControllerHeartbeat,
    DriveFault,
    DriveState,
    DriveStatus,
    EncoderFeedback,
    PoseMeasurement,
    TorqueCommand,
)
from can_protocol.e2e import MAX_DELTA_COUNTER_LIMIT
from fmu_plant.model import PlantState, RobotModel
from robot_hil.clocks import Clock, Listen, LockstepClock, RealtimeClock
from robot_hil.drive_emulator import DriveConfig, DriveEmulator, DriveTrace
from robot_hil.emulated_drives import INTERLEAVED_WINDOW_CYCLES
from robot_hil.fmu import FmuPlant
from robot_hil.plant_thread import PlantThread
from robot_sim.scenario import SMALL_ROBOT

T = 0.01
"""Control period of these tests [s]."""
START = PlantState(0.1, -0.1, 0.1, 0.2, 0.1)

_channels = itertools.count()

Answer = TorqueCommand | can.Message
TorqueScript = Callable[[int, EncoderFeedback], Answer | tuple[Answer, ...] | None]
"""What to send for the n-th accepted encoder frame: a torque command, a raw frame, several, or nothing."""


class ScriptedController:
    """A thread that sends one heartbeat, then answers encoder frames as ``script`` says and keeps
    every accepted frame it received (type name, value) in ``received``."""

    def __init__(self, bus: can.BusABC, script: TorqueScript) -> None:
        self.bus = bus
        self.script = script
        protocol = CanProtocol()
        self.sender = protocol.sender()
        self.receiver = protocol.receiver(MAX_DELTA_COUNTER_LIMIT)  # counts every loss the counter can
        self.received: list[object] = []
        self.lost: Counter[str] = Counter()
        """Frames lost before an accepted one (E2E counter jumps), per type name."""
        self.answers: list[TorqueCommand] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> ScriptedController:
        self.bus.send(self.sender.encode(ControllerHeartbeat(1, 0)))
        self._thread.start()
        return self

    def _run(self) -> None:
        n = 0
        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is None:
                self.bus.send(self.sender.encode(ControllerHeartbeat(1, 0)))
                continue
            decoded = self.receiver.decode(msg)
            if decoded is None or decoded.value is None:
                continue
            self.received.append(decoded.value)
            self.lost[type(decoded.value).__name__] += decoded.lost
            if isinstance(decoded.value, EncoderFeedback):
                answer = self.script(n, decoded.value)
                n += 1
                for item in answer if isinstance(answer, tuple) else () if answer is None else (answer,):
                    if isinstance(item, TorqueCommand):
                        self.answers.append(item)
                        item = self.sender.encode(item)
                    self.bus.send(item)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()

    def of_type(self, cls: type) -> list:
        return [v for v in self.received if isinstance(v, cls)]


@pytest.fixture
def drive_against(fmu_path: Path) -> Iterator[Callable[..., tuple[DriveTrace, ScriptedController]]]:
    """``drive_against(script, n_cycles, clock=None, plant_thread=False, **drive_config)``: run a drive
    emulator (small robot, T = 10 ms, lockstep) for ``n_cycles`` against a ScriptedController on a fresh
    virtual channel."""
    buses: list[can.BusABC] = []

    def run(
        script: TorqueScript, n_cycles: int, clock: Clock | None = None, plant_thread: bool = False, **config: object
    ) -> tuple[DriveTrace, ScriptedController]:
        channel = f"hil-test-{next(_channels)}"
        drive_bus, ctl_bus = (can.Bus(interface="virtual", channel=channel) for _ in range(2))
        buses.extend((drive_bus, ctl_bus))
        ctl = ScriptedController(ctl_bus, script).start()
        try:
            cfg = DriveConfig(**{"control_period_s": T, "cmd_timeout_s": 2 * T, **config})
            clock = clock or LockstepClock(wait_s=1.0)
            drive = DriveEmulator(fmu_path, SMALL_ROBOT, START, drive_bus, clock, cfg, plant_thread=plant_thread)
            drive.wait_for_controller(5.0)
            return drive.run(n_cycles), ctl
        finally:
            ctl.stop()

    yield run
    for bus in buses:
        bus.shutdown()


def constant(tau_right: float, tau_left: float):
    return lambda n, fb: TorqueCommand(tau_right, tau_left)


def test_fmu_plant_matches_the_python_model(fmu_path: Path) -> None:
    model = RobotModel(SMALL_ROBOT, START)
    rng = random.Random(1)
    with FmuPlant(fmu_path, SMALL_ROBOT, START) as fmu:
        for _ in range(50):
            tau = (rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2))
            fmu.step(T, *tau)
            model.do_step(T, *tau)
        out = fmu.outputs()
    expected = model.outputs()
    for name, value in zip(
        ("x", "y", "theta", "v", "omega", "wheel_speed_right", "wheel_speed_left", "phi_right", "phi_left"), out
    ):
        assert value == pytest.approx(expected[name], rel=1e-12, abs=1e-12), name


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_torque_never_reaches_the_fmu(fmu_path: Path, bad: float) -> None:
    with FmuPlant(fmu_path, SMALL_ROBOT, START) as fmu:
        fmu.step(T, 0.1, 0.1)
        before = fmu.outputs()
        with pytest.raises(ValueError, match="finite"):
            fmu.step(T, bad, 0.0)
        assert fmu.outputs() == before
        assert fmu.t_s == pytest.approx(T)
        fmu.step(T, 0.1, 0.1)
        assert all(math.isfinite(v) for v in fmu.outputs())


@pytest.mark.parametrize("plant_thread", [False, True], ids=["drive's thread", "plant thread"])
def test_a_step_the_fmu_refuses_ends_the_run_with_every_row_and_plant_error(
    drive_against, monkeypatch, plant_thread: bool
) -> None:
    """The trace row of a cycle is written during the next cycle's step; when that step fails, the
    row is still written, and the failed cycle's own row carries PLANT_ERROR."""
    steps = itertools.count()
    # Where the refusal surfaces: at once in the drive's thread; at the step's end with the plant thread.
    owner, name = (PlantThread, "wait") if plant_thread else (FmuPlant, "begin_step")
    original = getattr(owner, name)

    def refusing(*args: object) -> None:
        original(*args)
        if next(steps) == 20:
            raise FMICallException(function="fmi2DoStep", status=fmi2Discard)

    monkeypatch.setattr(owner, name, refusing)
    trace, _ = drive_against(constant(0.05, 0.05), 50, plant_thread=plant_thread)
    assert len(trace) == 21
    flags = trace.column("fault_flags")
    assert int(flags[20]) & DriveFault.PLANT_ERROR and not np.any(flags[:20].astype(int) & DriveFault.PLANT_ERROR)
    np.testing.assert_array_equal(trace.column("t_s"), T * np.arange(21))


def test_feedback_carries_the_fmu_outputs_and_lockstep_applies_each_answer(drive_against) -> None:
    trace, ctl = drive_against(lambda n, fb: TorqueCommand(0.01 * n, -0.005 * n), 30)
    proto = CanProtocol()
    poses, encoders = ctl.of_type(PoseMeasurement), ctl.of_type(EncoderFeedback)
    assert len(poses) == len(encoders) == 30
    kinds = [type(v) for v in ctl.received if isinstance(v, (PoseMeasurement, EncoderFeedback))]
    assert kinds == [PoseMeasurement, EncoderFeedback] * 30  # the pose of t_k comes before its trigger
    for k, (pose, enc) in enumerate(zip(poses, encoders)):
        row = dict(zip(("x", "y", "theta", "wr", "wl"), trace.rows[k, [1, 2, 3, 6, 7]]))
        sent = proto.quantize(PoseMeasurement(row["x"], row["y"], row["theta"]))
        assert (pose.x_m, pose.y_m) == (sent.x_m, sent.y_m)
        assert pose.theta_rad == pytest.approx(math.remainder(sent.theta_rad, 2 * math.pi), abs=1e-12)
        assert enc == proto.quantize(EncoderFeedback(row["wr"], row["wl"]))
    # Lockstep: the answer to the feedback of t_k is applied over [t_k, t_k + T].
    np.testing.assert_allclose(trace.column("tau_right_Nm"), [a.tau_right_Nm for a in ctl.answers], atol=1e-4)
    np.testing.assert_allclose(trace.column("tau_left_Nm"), [a.tau_left_Nm for a in ctl.answers], atol=1e-4)
    assert set(trace.column("state")) == {DriveState.ENABLED}
    assert np.all(np.isfinite(trace.column("latency_s")))


def test_watchdog_zeroes_torque_within_three_periods_and_recovers(drive_against) -> None:
    silent = range(10, 14)
    trace, ctl = drive_against(lambda n, fb: None if n in silent else TorqueCommand(0.05, 0.04), 20, LockstepClock(0.05))
    tau = trace.column("tau_right_Nm")
    state = trace.column("state")
    flags = trace.column("fault_flags").astype(int)
    # Last command at cycle 9: held at 10 and 11 (age T, 2T), zero from cycle 12 (3 periods later).
    assert np.all(tau[:12] == pytest.approx(0.05, abs=1e-4))
    assert np.all(tau[12:14] == 0.0)
    assert np.all(state[12:14] == DriveState.FAULT) and np.all(flags[12:14] & DriveFault.CMD_TIMEOUT)
    assert np.all(tau[14:] == pytest.approx(0.05, abs=1e-4)) and np.all(state[14:] == DriveState.ENABLED)
    statuses = ctl.of_type(DriveStatus)
    assert DriveStatus(DriveState.FAULT, DriveFault.CMD_TIMEOUT) in statuses
    assert statuses[-1] == DriveStatus(DriveState.ENABLED, 0)


def test_torque_limit_clamps_and_reports(drive_against) -> None:
    trace, ctl = drive_against(constant(1.0, -1.0), 10, tau_max_Nm=0.05)
    assert np.all(trace.column("tau_right_Nm") == 0.05) and np.all(trace.column("tau_left_Nm") == -0.05)
    assert np.all(trace.column("cmd_tau_right_Nm") == 1.0)
    assert np.all(trace.column("fault_flags").astype(int) & DriveFault.TORQUE_LIMITED)
    assert DriveStatus(DriveState.ENABLED, DriveFault.TORQUE_LIMITED) in ctl.of_type(DriveStatus)


def test_encoder_quantization_reports_count_differences(drive_against) -> None:
    cpr = 1024
    trace, _ = drive_against(constant(0.05, 0.02), 40, encoder_cpr=cpr)
    step = 2 * math.pi / cpr / T  # one count per period [rad/s]
    for side in ("right", "left"):
        meas = trace.column(f"meas_wheel_speed_{side}_radps")
        counts = meas / step
        np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)
        # The count difference is the mean speed over the last period: within one count of it.
        true = trace.column(f"wheel_speed_{side}_radps")
        assert np.max(np.abs(meas[1:] - 0.5 * (true[1:] + true[:-1]))) <= step + 1e-9
        assert np.any(meas != true)


@pytest.mark.parametrize("fault", [{"speed_noise_std_radps": 0.5}, {"loss_probability": 0.2}])
def test_noise_and_loss_are_seeded(drive_against, fault) -> None:
    same, again, other = (drive_against(constant(0.05, 0.05), 60, LockstepClock(0.2), seed=s, **fault)[0] for s in (3, 3, 4))
    np.testing.assert_array_equal(np.nan_to_num(same.rows[:, :-1]), np.nan_to_num(again.rows[:, :-1]))
    assert same.frames_lost == again.frames_lost
    assert not np.array_equal(same.rows[:, 8:10], other.rows[:, 8:10]) or same.frames_lost != other.frames_lost


def test_lost_frames_are_the_only_missing_ones(drive_against) -> None:
    n = 300
    trace, ctl = drive_against(constant(0.05, 0.05), n, LockstepClock(0.5), loss_probability=0.1, seed=7)
    sent, lost = trace.frames_sent, trace.frames_lost
    for cls in (PoseMeasurement, EncoderFeedback, DriveStatus):
        assert len(ctl.of_type(cls)) == sent[cls.__name__]
    assert sent["EncoderFeedback"] + lost["EncoderFeedback"] == n
    # Binomial(n, 0.1) for the encoder frames, and the drive's share of lost commands: within 5 sigma.
    assert abs(lost["EncoderFeedback"] - 0.1 * n) < 5 * math.sqrt(n * 0.09)
    answered = sent["EncoderFeedback"]
    assert abs(lost["TorqueCommand"] - 0.1 * answered) < 5 * math.sqrt(answered * 0.09) + 1
    # Every answer that reached the drive is the last command somewhere; lost ones never are applied.
    assert trace.frames_received["TorqueCommand"] == answered


def test_transport_delay_shifts_feedback_and_answers(drive_against) -> None:
    trace, ctl = drive_against(lambda n, fb: TorqueCommand(0.001 * (n + 1), 0.0), 20, delay_periods=2)
    proto = CanProtocol()
    encoders = ctl.of_type(EncoderFeedback)
    assert len(encoders) == 18  # the last two are still in flight
    for n, enc in enumerate(encoders):
        assert enc == proto.quantize(EncoderFeedback(*trace.rows[n, 8:10]))
    tau = trace.column("tau_right_Nm")
    assert np.all(tau[:2] == 0.0) and set(trace.column("state")[:2]) == {DriveState.READY}
    np.testing.assert_allclose(tau[2:], 0.001 * np.arange(1, 19), atol=1e-4)


def test_bad_command_frames_are_counted_and_dropped(drive_against) -> None:
    rng = random.Random(5)
    cmd_id = CanProtocol().frame_id(TorqueCommand)

    def script(n: int, fb: EncoderFeedback) -> tuple[can.Message, TorqueCommand]:
        garbage = bytes(rng.randrange(256) for _ in range(rng.choice((3, 8))))
        return can.Message(arbitration_id=cmd_id, data=garbage, is_extended_id=False), TorqueCommand(0.02, 0.02)

    trace, _ = drive_against(script, 50)
    assert sum(trace.rejected.values()) >= 45  # a random CRC byte is right 1 time in 256
    assert set(trace.rejected) <= {"WRONGCRC", "WRONGDLC", "REPEATED", "WRONGSEQUENCE"}
    assert np.all(trace.column("fault_flags").astype(int)[1:] & DriveFault.E2E_ERROR)
    assert np.all(np.isfinite(trace.rows[:, :-1]))
    assert np.all(np.abs(trace.column("tau_right_Nm")) <= 838.8607)


def test_realtime_clock_applies_each_answer_one_period_later(drive_against) -> None:
    trace, _ = drive_against(
        lambda n, fb: TorqueCommand(0.001 * (n + 1), 0.0), 15, RealtimeClock(), control_period_s=0.02, cmd_timeout_s=0.2
    )
    tau = np.round(trace.column("tau_right_Nm") / 0.001).astype(int)
    assert tau[0] == 0  # nothing has arrived before the first tick
    # Causal: the torque of cycle k answers feedback j <= k - 1; on time it is exactly k - 1.
    assert np.all(tau[1:] <= np.arange(1, 15))
    assert np.count_nonzero(tau[1:] == np.arange(1, 15)) >= 10


@dataclass
class StallingClock(RealtimeClock):
    """The real-time clock of a drive process that stalls for ``stall_s`` after cycle ``at_k`` (a loaded machine)."""

    at_k: int = 5
    stall_s: float = 0.2

    def after_step(self, listen: Listen, k: int, period_s: float) -> None:
        super().after_step(listen, k, period_s)
        if k == self.at_k:
            time.sleep(self.stall_s)


@dataclass
class StallingMidCycleClock(RealtimeClock):
    """A drive process that stalls for ``stall_s`` in cycle ``at_k`` (or the first published one after
    it) just before sending a frame, after the cycle was found on time (``behind``)."""

    at_k: int = 5
    stall_s: float = 0.05
    _stalled: bool = False

    def on_time(self, k: int, period_s: float) -> bool:
        if k >= self.at_k and not self._stalled:
            self._stalled = True
            time.sleep(self.stall_s)
        return super().on_time(k, period_s)


def test_a_frame_the_drive_stalled_past_is_not_sent_late(drive_against) -> None:
    """Stalled in a cycle before its frames went out, past its period: they are lost late, never sent
    a period or more after their tick (the service's schedule relies on that: no drive does it)."""
    clock = StallingMidCycleClock(at_k=5, stall_s=0.05)
    trace, ctl = drive_against(lambda n, fb: TorqueCommand(0.01, 0.0), 20, clock, control_period_s=0.02, cmd_timeout_s=0.5)
    late = {kind: n for kind, n in trace.frames_lost.items() if kind.endswith(" (late)")}
    assert clock._stalled and sum(late.values()) >= 1, trace.frames_lost
    assert trace.frames_sent["EncoderFeedback"] == len(ctl.of_type(EncoderFeedback))
    assert trace.frames_sent["EncoderFeedback"] + late.get("EncoderFeedback (late)", 0) + trace.caught_up == 20


def test_a_cycles_pose_and_feedback_go_out_together_or_not_at_all(drive_against, monkeypatch) -> None:
    """Stalled between a cycle's pose frame and its feedback, past its period: the feedback still
    follows the pose (the service takes a pose frame as the pose of the next feedback set, so a pose
    without its cycle's feedback would pair with another cycle's); the cycles the stall passed send
    neither."""
    transmit = DriveEmulator._transmit
    stalled: list[int] = []

    def stall_after_the_pose(self: DriveEmulator, kind: str, msg: can.Message, k: int) -> bool:
        sent = transmit(self, kind, msg, k)
        if kind == "PoseMeasurement" and k == 5:
            stalled.append(k)
            time.sleep(0.05)
        return sent

    monkeypatch.setattr(DriveEmulator, "_transmit", stall_after_the_pose)
    trace, ctl = drive_against(
        lambda n, fb: TorqueCommand(0.01, 0.0), 20, RealtimeClock(), control_period_s=0.02, cmd_timeout_s=0.5
    )
    assert stalled == [5] and trace.caught_up >= 1
    kinds = [type(v) for v in ctl.received if isinstance(v, (PoseMeasurement, EncoderFeedback))]
    assert kinds == [PoseMeasurement, EncoderFeedback] * (len(kinds) // 2)
    assert trace.frames_sent["PoseMeasurement"] == trace.frames_sent["EncoderFeedback"] == len(kinds) // 2
    late = Counter({kind: n for kind, n in trace.frames_lost.items() if kind.endswith(" (late)")})
    assert late["PoseMeasurement (late)"] == late["EncoderFeedback (late)"]


def test_realtime_clock_catches_up_after_a_stall_without_a_burst(drive_against) -> None:
    """After its own process stalled, the drive steps the missed cycles with the held command but
    publishes nothing for them: the controller sees frames lost (a gap the E2E counter spans), not a
    burst of stale feedback."""
    clock = StallingClock(at_k=5, stall_s=0.12)  # within the E2E counter's reach (max_delta_counter)
    trace, ctl = drive_against(lambda n, fb: TorqueCommand(0.01, 0.0), 30, clock, control_period_s=0.02, cmd_timeout_s=0.5)
    assert len(trace) == 30
    np.testing.assert_allclose(trace.column("t_s"), 0.02 * np.arange(30))
    assert trace.caught_up == clock.caught_up >= 4  # 0.12 s stall at 20 ms: about 6 cycles behind
    assert trace.frames_sent["EncoderFeedback"] == len(ctl.of_type(EncoderFeedback)) == 30 - trace.caught_up
    assert ctl.lost["EncoderFeedback"] == trace.caught_up  # the periods that passed, counted by the E2E counter
    assert 0.12 <= clock.max_late_s < 0.12 + 0.5  # the stall, as the soak reports it (bounded loosely: a loaded machine)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("control_period_s", 0.0),
        ("cmd_timeout_s", -1.0),
        ("tau_max_Nm", 0.0),
        ("pose_every_n_cycles", 0),
        ("encoder_cpr", 2),
        ("speed_noise_std_radps", -0.1),
        ("loss_probability", 1.0),
        ("delay_periods", -1),
        ("seed", -1),
        ("status_period_s", math.nan),
    ],
)
def test_drive_config_rejects_bad_values(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        replace(DriveConfig(control_period_s=T, cmd_timeout_s=2 * T), **{field: value})


def test_interleaved_torque_sources_latch_zero_torque(drive_against) -> None:
    """A second controller sending on the same command id: its alive counters interleave with the
    first's, the drive sees out-of-sequence frames, latches zero torque and reports INTERLEAVED_COMMANDS."""
    second = CanProtocol().sender()
    for _ in range(7):  # its counter is 7 ahead of the first controller's
        second.encode(TorqueCommand(0.0, 0.0))

    def two_controllers(n: int, _: EncoderFeedback) -> Answer | tuple[Answer, ...]:
        mine = TorqueCommand(0.05, 0.02)
        return mine if n < 10 else (mine, second.encode(TorqueCommand(-0.3, 0.3)))

    trace, ctl = drive_against(two_controllers, 30, clock=LockstepClock(wait_s=0.02))
    tau = trace.rows[:, [12, 13]]
    flags = trace.column("fault_flags").astype(int)
    assert np.all(tau[1:10] != 0.0) and not np.any(flags[:10] & DriveFault.INTERLEAVED_COMMANDS)
    latched = np.flatnonzero(flags & DriveFault.INTERLEAVED_COMMANDS)
    assert latched.size and latched[0] <= 10 + INTERLEAVED_WINDOW_CYCLES
    assert np.all(tau[latched[0] :] == 0.0) and np.all(trace.column("state")[latched[0] :] == DriveState.FAULT)
    assert DriveStatus(DriveState.FAULT, DriveFault.INTERLEAVED_COMMANDS | DriveFault.E2E_ERROR) in ctl.of_type(DriveStatus)


def test_one_source_with_loss_is_not_interleaved(drive_against) -> None:
    trace, _ = drive_against(constant(0.05, 0.02), 200, clock=LockstepClock(wait_s=0.02), loss_probability=0.1, seed=3)
    assert not np.any(trace.column("fault_flags").astype(int) & DriveFault.INTERLEAVED_COMMANDS)
