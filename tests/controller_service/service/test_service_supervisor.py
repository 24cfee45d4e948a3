"""The service against a diverging law (docs/adaptation.md): the adaptation freezes while the drive
does not apply the commanded torque, the supervisor latches StopReason.SUPERVISOR (recovery needs
an operator's restart), the reference resumes after a stop where the robot is, and the service
never adapts unbounded."""

from __future__ import annotations

import math
import uuid
from collections.abc import Iterator
from typing import Any

import can
import pytest

from can_protocol import CanProtocol, ControllerHeartbeat, DriveFault, DriveState, DriveStatus, EncoderFeedback, PoseMeasurement
from can_protocol.messages import ControllerState, StopReason, TorqueCommand
from controller_service.law import make_controller, make_reference
from controller_service.law.types import ControlOutput, Measurement, ReferenceSample, TrackingController
from controller_service.law.validation import ValidationError
from controller_service.service.config import ServiceConfig, SupervisorConfig
from controller_service.service.loop import ControlLoop
from controller_service.service.resume import nearest_sample, posture_distance
from controller_service.service.supervisor import Supervisor
from robot_sim.scenario import scenario_preset

T = 0.001
SMALL = scenario_preset("slow-circle")
LAW: dict[str, Any] = SMALL.resolved_controller_config().to_dict()  # type: ignore[union-attr]
R_M, r_M = SMALL.plant.R_m, SMALL.plant.r_m


class Recorder:
    """The law, recording the dt_s and the reference time of every update."""

    def __init__(self, inner: TrackingController) -> None:
        self.inner, self.name = inner, inner.name
        self.calls: list[tuple[float, float]] = []

    def update(self, ref: ReferenceSample, meas: Measurement, dt_s: float) -> ControlOutput:
        self.calls.append((ref.x_m, dt_s))
        return self.inner.update(ref, meas, dt_s)

    def reset(self) -> None:
        self.inner.reset()


class Clock:
    def __init__(self) -> None:
        self.t_s = 100.0

    def __call__(self) -> float:
        return self.t_s


class Rig:
    """A ControlLoop fed by hand on a private virtual bus; ``drive`` reads what it sends."""

    def __init__(self, law: dict[str, Any] | None = None, **sections: dict[str, Any]) -> None:
        doc: dict[str, Any] = {
            "controller": {"kind": "adaptive", **(LAW if law is None else law)},
            "control": {"period_s": T, "check_period": False, "reference": "slow-circle", "reference_d_m": SMALL.plant.d_m},
            "logging": {"status_interval_s": 0},
            "safety": {"feedback_timeout_s": 0.05, "recovery_sets": 3},
        }
        for name, table in sections.items():
            doc.setdefault(name, {}).update(table)
        self.config = ServiceConfig.from_dict(doc)
        channel = f"sup-{uuid.uuid4().hex}"
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.drive = can.Bus(interface="virtual", channel=channel)
        self.clock = Clock()
        self.reference = make_reference("slow-circle", SMALL.plant.d_m)
        self.law = Recorder(make_controller("adaptive", self.config.controller))
        self.loop = ControlLoop(self.config, self.bus, self.law, self.reference, clock=self.clock, wall_clock=self.clock)
        self.sender = CanProtocol().sender()
        self.receiver = CanProtocol().receiver()
        self.t_plant = 0  # periods of plant time fed so far

    def feed(self, n: int, offset_m: float = 0.0, coast: bool = True) -> None:
        """n feedback sets of a robot on the reference (``offset_m`` beside it); ``coast=False``:
        a robot standing still at its last pose (plant time still passes)."""
        for _ in range(n):
            s = self.reference.sample(self.t_plant * T if coast else self.t_stand)
            if coast:
                self.t_stand = self.t_plant * T
            w_r = (s.v_mps + R_M * s.w_radps) / r_M if coast else 0.0
            w_l = (s.v_mps - R_M * s.w_radps) / r_M if coast else 0.0
            for value in (PoseMeasurement(s.x_m + offset_m, s.y_m, s.theta_rad), EncoderFeedback(w_r, w_l)):
                self.loop.handle(self.sender.encode(value, self.clock.t_s))
            self.t_plant += 1
            self.clock.t_s += T

    def status(self, state: int, flags: int = 0) -> None:
        self.loop.handle(self.sender.encode(DriveStatus(state, flags), self.clock.t_s))

    def sent(self, kind: type) -> list[Any]:
        out = []
        while (msg := self.drive.recv(0.0)) is not None:
            decoded = self.receiver.decode(msg)
            if decoded is not None and isinstance(decoded.value, kind):
                out.append(decoded.value)
        return out

    def close(self) -> None:
        self.bus.shutdown()
        self.drive.shutdown()


@pytest.fixture
def make_rig() -> Iterator[Any]:
    rigs: list[Rig] = []

    def make(law: dict[str, Any] | None = None, **sections: dict[str, Any]) -> Rig:
        rigs.append(Rig(law, **sections))
        return rigs[-1]

    yield make
    for rig in rigs:
        rig.close()


def dts(rig: Rig) -> list[float]:
    return [dt for _, dt in rig.law.calls]


# ------------------------------------------------------------------ adaptation freeze (c)


@pytest.mark.parametrize(
    ("state", "flags"),
    [
        (DriveState.ENABLED, DriveFault.TORQUE_LIMITED),
        (DriveState.ENABLED, DriveFault.E2E_ERROR),
        (DriveState.READY, 0),
        (DriveState.INIT, 0),
    ],
)
def test_adaptation_freezes_while_the_drive_says_it_does_not_apply_the_torque(make_rig, state: int, flags: int) -> None:
    rig = make_rig()
    rig.status(DriveState.ENABLED)
    rig.feed(3)
    rig.status(state, flags)
    rig.feed(4)
    rig.status(DriveState.ENABLED)
    rig.feed(2)
    assert rig.loop.state is ControllerState.RUNNING  # none of these is a FAULT: the torque goes on
    assert dts(rig) == [T] * 3 + [0.0] * 4 + [T] * 2
    assert rig.loop.status()["adaptation_frozen_updates"] == 4


def test_a_watchdog_fault_stops_and_the_adaptation_stays_frozen_until_the_drive_is_enabled(make_rig) -> None:
    rig = make_rig()
    rig.feed(3)
    rig.status(DriveState.FAULT, DriveFault.CMD_TIMEOUT)
    assert rig.loop.state is ControllerState.SAFE_STOP and rig.loop.reason is StopReason.DRIVE_FAULT
    rig.feed(5)  # no law update in SAFE_STOP
    assert dts(rig) == [T] * 3


def test_freeze_on_drive_status_can_be_turned_off(make_rig) -> None:
    rig = make_rig(supervisor={"freeze_on_drive_status": False})
    rig.feed(2)
    rig.status(DriveState.ENABLED, DriveFault.TORQUE_LIMITED)
    rig.feed(2)
    assert dts(rig) == [T] * 4


def test_the_update_after_a_torque_at_the_limit_is_frozen(make_rig) -> None:
    rig = make_rig({**LAW, "tau_max_Nm": 1e-6}, supervisor={"enabled": False})
    rig.feed(4, offset_m=0.2)  # every torque saturates: the law freezes its own update, the service the next
    assert all(abs(t.tau_right_Nm) <= 1e-6 + 1e-4 for t in rig.sent(TorqueCommand))
    assert dts(rig) == [T] + [0.0] * 3
    law = rig.law.inner
    assert (law.d_hat, law.phi_hat) == (LAW["d_hat0_m"], tuple(LAW["phi_hat0"]))  # type: ignore[attr-defined]
    assert rig.loop.status()["saturated_updates"] == 4


# ----------------------------------------------------------------------- supervisor (d)


def latched(rig: Rig) -> bool:
    return rig.loop.state is ControllerState.SAFE_STOP and rig.loop.reason is StopReason.SUPERVISOR


def test_supervisor_latches_on_persistent_saturation_and_only_a_restart_clears_it(make_rig) -> None:
    rig = make_rig({**LAW, "tau_max_Nm": 1e-6}, supervisor={"saturation_window_s": 0.05})
    rig.feed(40, offset_m=0.2)
    assert not latched(rig)  # the window is not full yet
    for _ in range(20):
        rig.sent(object)
        rig.feed(1, offset_m=0.2)
        if latched(rig):
            break
    assert latched(rig)
    assert "saturation" in rig.loop.state_machine.transitions[-1].detail
    # the diverging update is answered with zero before the stop is announced
    assert rig.sent(object) == [TorqueCommand(0.0, 0.0), ControllerHeartbeat(ControllerState.SAFE_STOP, StopReason.SUPERVISOR)]
    rig.feed(200)  # healthy feedback, allow_recovery = true: a supervisor stop does not recover
    assert latched(rig)
    assert rig.sent(object) == [TorqueCommand(0.0, 0.0)] * 200  # every set answered with zero, no state change
    rig.clock.t_s += rig.config.control.heartbeat_period_s
    rig.loop.poll()  # the heartbeat's timer: it still announces the supervisor's stop
    assert rig.sent(object) == [ControllerHeartbeat(ControllerState.SAFE_STOP, StopReason.SUPERVISOR)]


def test_supervisor_latches_on_an_estimate_held_at_its_bound(make_rig) -> None:
    d0 = LAW["d_hat0_m"]
    law = {**LAW, "projection": {**LAW["projection"], "d_min_m": d0, "d_max_m": d0}}  # d_hat can only sit on its bound
    rig = make_rig(law, supervisor={"bounds_hold_s": 0.02})
    rig.feed(15)
    assert not latched(rig)
    rig.feed(10)
    assert latched(rig)
    assert "d_hat" in rig.loop.state_machine.transitions[-1].detail


def test_supervisor_latches_on_a_growing_error(make_rig) -> None:
    rig = make_rig(supervisor={"error_window_s": 0.01, "growth_windows": 3, "growth_floor": 0.01})
    offset = 0.02
    for _ in range(8):
        rig.feed(10, offset_m=offset)
        offset *= 1.5
        if latched(rig):
            break
    assert latched(rig)
    assert "growing posture error" in rig.loop.state_machine.transitions[-1].detail


def _output(e: float, d_hat: float = 0.2) -> ControlOutput:
    return ControlOutput(0.0, 0.0, e, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, d_hat, (1.0, 1.0, 0.1))


def test_supervisor_leaves_a_converging_or_oscillating_error_alone() -> None:
    sup = Supervisor(SupervisorConfig(error_window_s=0.01, growth_windows=3), None, adapt_d=True, period_s=T)
    for k in range(2000):
        t = k * T
        e = 0.5 * math.exp(-t) * (1.0 + 0.5 * math.sin(40.0 * t))
        assert sup.check(_output(e), False, t) is None
    assert 0.5 < sup.posture_error_peak < 0.75


def test_supervisor_off_never_latches() -> None:
    sup = Supervisor(SupervisorConfig(enabled=False, max_posture_error=0.1), None, adapt_d=True, period_s=T)
    assert all(sup.check(_output(1.0), True, k * T) is None for k in range(3000))
    assert sup.saturated_updates == 3000


# -------------------------------------------------------------- resume after a stop


@pytest.mark.parametrize(("mode", "coast"), [("nearest", True), ("nearest", False), ("pause", True)])
def test_reference_resumes_where_the_robot_is_after_a_stop(make_rig, mode: str, coast: bool) -> None:
    rig = make_rig(control={"resume_reference": mode})
    rig.feed(50)
    rig.clock.t_s += 0.06
    rig.loop.poll()
    assert rig.loop.state is ControllerState.SAFE_STOP and rig.loop.reason is StopReason.FEEDBACK_TIMEOUT
    rig.t_plant += 60  # the robot moved on (or stood) through the 60 ms the service saw nothing
    rig.feed(3, coast=coast)  # recovery_sets = 3: the third set is the first law update again
    assert rig.loop.state is ControllerState.RUNNING
    x_ref = rig.law.calls[-1][0]
    if mode == "pause":
        expected = 50
    else:
        expected = rig.t_plant - 1 if coast else 50  # the robot's sample: its time, or the next after where it stopped
    assert x_ref == pytest.approx(rig.reference.sample(expected * T).x_m, abs=1e-12)


def test_nearest_sample_finds_the_robot_on_a_long_stop() -> None:
    ref = make_reference("slow-circle", 0.05)  # one lap is longer than the stops searched here
    for k_true in (1000, 1000 + 3, 1000 + 4567):
        s = ref.sample(k_true * T)
        assert nearest_sample(ref, 1000, 5000, T, s.x_m, s.y_m, s.theta_rad) == k_true
    assert nearest_sample(ref, 1000, 0, T, 5.0, 5.0, 0.0) == 1000
    # On a circle, a later lap is as near: any sample at (almost) the same posture will do.
    circle = make_reference("paper-circle", 0.25)
    s = circle.sample(1003 * T)
    k = nearest_sample(circle, 1000, 5000, T, s.x_m, s.y_m, s.theta_rad)
    assert posture_distance(circle, k * T, s.x_m, s.y_m, s.theta_rad) < 0.01


# --------------------------------------------------------------------- config (b)


def test_the_service_refuses_to_adapt_unbounded() -> None:
    with pytest.raises(ValidationError) as info:
        ServiceConfig.from_dict({"controller": {"kind": "adaptive", "projection": "off"}})
    assert info.value.field == "controller.projection"
    with pytest.raises(ValidationError) as info:
        ServiceConfig.from_dict({"controller": {"kind": "known-offset", "law": {"projection": "off"}}})
    assert info.value.field == "controller.projection"
    assert ServiceConfig().law is not None and ServiceConfig().law.projection is not None  # type: ignore[union-attr]
    assert ServiceConfig.from_dict({"controller": {"kind": "adaptive"}}).law.projection is not None  # type: ignore[union-attr]


@pytest.mark.parametrize(
    ("key", "value"),
    [("max_saturated_share", 1.5), ("growth_windows", 1), ("max_posture_error", 0.0), ("bounds_hold_s", -1.0)],
)
def test_bad_supervisor_values_name_the_key(key: str, value: object) -> None:
    with pytest.raises(ValidationError) as info:
        ServiceConfig.from_dict({"supervisor": {key: value}})
    assert info.value.field == f"supervisor.{key}"
