"""The fault matrix (issue 10): every fault a robot meets, one parametrized run each.

The service's loop runs on a fake clock against a scripted drive; every frame carries its
receive time (``msg.timestamp``, as the kernel stamps it) and is handled at the time the loop
gets to it. For every case the run must show: no non-zero torque outside RUNNING, no non-zero
torque computed from feedback older than ``safety.max_feedback_age_s``, no exception; and the
case's own expected outcome. docs/faults.md lists the cases and what each must show.
"""

from __future__ import annotations

import errno
import math
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can
import pytest

from can_protocol import CanProtocol, ControllerState, EncoderFeedback, PoseMeasurement, StopReason, TorqueCommand
from controller_service.service.config import ServiceConfig
from controller_service.service.loop import ControlLoop

T = 0.001
N_SETS = 600
FAULT_AT = 300
"""The set at which the time-bound faults (stall, kill, stop, a second controller) start."""
CONFIG = ServiceConfig.from_dict(
    {
        "control": {"period_s": T, "check_period": True, "reference": "slow-circle"},
        "logging": {"status_interval_s": 0},
        "safety": {"feedback_timeout_s": 0.05, "max_feedback_age_s": 0.02, "recovery_sets": 3, "max_rejected_in_window": 20},
    }
)
T0 = 1000.0
TORQUE_ID = CanProtocol().frame_id(TorqueCommand)


class Tap(can.BusABC):
    """The controller's side of the bus: keeps every frame it sends with the loop's state then and
    the age of the feedback being handled (None when the loop sends from a timer)."""

    def __init__(self) -> None:
        super().__init__(channel="fault-matrix")
        self.loop: ControlLoop | None = None
        self.age_s: float | None = None
        self.sent: list[tuple[can.Message, ControllerState, float | None]] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        assert self.loop is not None
        self.sent.append((msg, self.loop.state, self.age_s))

    def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
        return None, False


class FullDisk:
    def __call__(self, msg: can.Message) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")


@dataclass
class Event:
    """A frame received at ``stamp_s`` (kernel time) and handled at ``handled_s`` (the loop's time)."""

    handled_s: float
    stamp_s: float
    msg: can.Message
    order: int = 0


@dataclass
class Run:
    loop: ControlLoop
    tap: Tap
    reasons: set[StopReason] = field(default_factory=set)

    def torques(self) -> list[tuple[TorqueCommand, ControllerState, float | None]]:
        codec = CanProtocol().codec(TorqueCommand)
        out = []
        for msg, state, age in self.tap.sent:
            if msg.arbitration_id == TORQUE_ID:
                out.append((TorqueCommand(*codec.decode_values(msg.data)), state, age))
        return out


def feedback_set(sender: Any, k: int) -> list[can.Message]:
    """Set k of a robot near the slow circle's start, moving: the law answers with non-zero torques."""
    pose = PoseMeasurement(0.05 + 0.002 * k * 0.01, -0.04 + 0.001 * k * 0.01, 0.1 + 0.003 * k * 0.01)
    return [sender.encode(pose), sender.encode(EncoderFeedback(3.0 + 0.0005 * k, 3.3 - 0.0002 * k))]


def nominal(sender: Any, n_sets: int) -> list[Event]:
    events = []
    for k in range(n_sets):
        t = T0 + k * T
        events += [Event(t, t, msg) for msg in feedback_set(sender, k)]
    return events


Transform = Callable[[list[Event], random.Random], list[Event]]


def loss(events: list[Event], rng: random.Random) -> list[Event]:
    return [e for e in events if rng.random() >= 0.1]


def delay(events: list[Event], rng: random.Random) -> list[Event]:
    """Transport delay with jitter: received (and stamped) 0..0.4 T late, some handled 1-30 ms later still."""
    out = []
    for e in events:
        stamp = e.stamp_s + rng.uniform(0.0, 0.4 * T)
        out.append(Event(stamp + (rng.uniform(0.001, 0.03) if rng.random() < 0.05 else 0.0), stamp, e.msg))
    return out


def duplication(events: list[Event], rng: random.Random) -> list[Event]:
    return [x for e in events for x in (e, Event(e.handled_s, e.stamp_s, _copy(e.msg)))]


def replay(events: list[Event], rng: random.Random) -> list[Event]:
    """Captured frames sent again between the genuine ones, at random points of the period."""
    out, captured = [], []
    for e in events:
        out.append(e)
        captured.append(e.msg)
        if len(captured) > 100 and rng.random() < 0.1:
            at = e.stamp_s + rng.uniform(0.2, 0.8) * T
            out.append(Event(at, at, _copy(rng.choice(captured[:-2]))))
    return out


def reorder(events: list[Event], rng: random.Random) -> list[Event]:
    """Now and then two consecutive frames arrive swapped."""
    out = list(events)
    for i in range(0, len(out) - 1):
        if rng.random() < 0.05:
            a, b = out[i], out[i + 1]
            out[i], out[i + 1] = Event(a.handled_s, a.stamp_s, b.msg), Event(b.handled_s, b.stamp_s, a.msg)
    return out


def corruption(events: list[Event], rng: random.Random) -> list[Event]:
    out = []
    for e in events:
        msg = _copy(e.msg)
        if rng.random() < 0.1:
            data = bytearray(msg.data)
            data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
            msg.data = data
        out.append(Event(e.handled_s, e.stamp_s, msg))
    return out


def flood(events: list[Event], rng: random.Random) -> list[Event]:
    """20 frames of foreign ids per period (a bus where the kernel filters are off)."""
    ours = set(range(0x100, 0x10A))
    out = list(events)
    for k in range(N_SETS):
        for j in range(20):
            t = T0 + (k + j / 20) * T
            arbitration_id = rng.choice([i for i in range(0x000, 0x7FF, 7) if i not in ours])
            out.append(Event(t, t, can.Message(arbitration_id=arbitration_id, is_extended_id=False, data=bytes(8))))
    return out


STALL_S = 2.0
SOCKET_FRAMES = 280
"""Frames a SocketCAN receive buffer holds (SO_RCVBUF default, docs/vcan.md); newer ones are dropped."""


def stall(events: list[Event], rng: random.Random) -> list[Event]:
    """The process stops for 2 s at FAULT_AT (SIGSTOP, swap, a GC pause): the socket keeps the oldest
    frames that arrived meanwhile, handled at once afterwards; the drive went on sending."""
    start = T0 + FAULT_AT * T
    out, queued = [], 0
    for e in events:
        if start <= e.stamp_s < start + STALL_S:
            queued += 1
            if queued <= SOCKET_FRAMES:
                out.append(Event(start + STALL_S, e.stamp_s, e.msg))
        else:
            out.append(e)
    return out


def second_controller(events: list[Event], rng: random.Random) -> list[Event]:
    other = CanProtocol().sender()
    out = list(events)
    for k in range(FAULT_AT, N_SETS):
        t = T0 + (k + 0.5) * T
        out.append(Event(t, t, other.encode(TorqueCommand(1.0, -1.0))))
    return out


def kill(events: list[Event], rng: random.Random) -> list[Event]:
    """The drive is killed at FAULT_AT and back (a new process: counters from 0) 100 periods later."""
    restarted = CanProtocol().sender()
    out = [e for e in events if e.stamp_s < T0 + FAULT_AT * T]
    for k in range(FAULT_AT + 100, N_SETS):
        t = T0 + k * T
        out += [Event(t, t, msg) for msg in feedback_set(restarted, k)]
    return out


def _copy(msg: can.Message) -> can.Message:
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id, data=bytes(msg.data), dlc=msg.dlc)


@dataclass(frozen=True)
class Case:
    transform: Transform = lambda events, rng: events
    frame_log: Callable[[can.Message], object] | None = None
    stop_at: int | None = None
    """Set index at which the operator stops the service (``shutdown``)."""
    expect: Callable[[Run], bool] = lambda run: True
    """The case's own outcome, beyond the invariants."""
    n_sets: int = N_SETS


def _ran(run: Run, updates: int = 200) -> bool:
    return run.loop.updates >= updates


def _rejected(run: Run, *statuses: str) -> bool:
    rejected = run.loop.rejected()
    return all(rejected.get(s, 0) > 0 for s in statuses)


# Heavy rates of bad frames (10 % and more) end in E2E_ERROR: more than max_rejected_in_window in a
# second is a sick bus, and stopping is the expected outcome, after the law ran on the good frames.
CASES: dict[str, Case] = {
    "loss": Case(loss, expect=lambda r: _ran(r) and r.loop.lost_frames > 0),
    "delay": Case(delay, expect=lambda r: _ran(r, 100) and r.loop.rx["stale"] > 0),
    "duplication": Case(duplication, expect=lambda r: _rejected(r, "REPEATED") and StopReason.E2E_ERROR in r.reasons),
    "replay": Case(replay, expect=lambda r: _ran(r, 90) and _rejected(r, "WRONGTIME")),
    "reorder": Case(reorder, expect=lambda r: _ran(r, 90) and _rejected(r, "WRONGTIME")),
    "corruption": Case(corruption, expect=lambda r: _ran(r, 50) and _rejected(r, "WRONGCRC")),
    "foreign-id-flood": Case(flood, expect=lambda r: _ran(r, N_SETS - 5) and r.loop.rx["other"] == 20 * N_SETS),
    "stall": Case(
        stall,
        n_sets=FAULT_AT + round(STALL_S / T) + 300,
        expect=lambda r: r.loop.rx["stale"] >= SOCKET_FRAMES // 2 and r.loop.updates > FAULT_AT + 250,
    ),
    "second-controller": Case(second_controller, expect=lambda r: r.loop.reason is StopReason.SECOND_CONTROLLER),
    "kill": Case(kill, expect=lambda r: StopReason.FEEDBACK_TIMEOUT in r.reasons and r.loop.updates > FAULT_AT + 50),
    "stop": Case(stop_at=FAULT_AT, expect=lambda r: r.loop.reason is StopReason.OPERATOR and r.loop.updates == FAULT_AT),
    "disk-full": Case(frame_log=FullDisk(), expect=lambda r: _ran(r, N_SETS - 5) and r.loop.frame_log.failures > N_SETS),  # type: ignore[union-attr]
}


def run_case(case: Case, seed: int) -> Run:
    rng = random.Random(seed)
    drive = CanProtocol().sender()
    events = case.transform(nominal(drive, case.n_sets), rng)
    for i, e in enumerate(events):
        e.order = i
    events.sort(key=lambda e: (e.handled_s, e.order))
    now = [T0]
    tap = Tap()
    loop = ControlLoop.from_config(CONFIG, tap, clock=lambda: now[0], wall_clock=lambda: now[0], frame_log=case.frame_log)
    tap.loop = loop
    run = Run(loop, tap)
    stop_s = math.inf if case.stop_at is None else T0 + case.stop_at * T
    for e in events:
        if e.handled_s >= stop_s:
            now[0] = stop_s
            tap.age_s = None
            loop.shutdown()
            stop_s = math.inf
        now[0] = max(now[0], e.handled_s)
        tap.age_s = now[0] - e.stamp_s
        e.msg.timestamp = e.stamp_s
        loop.step(e.msg)
        tap.age_s = None
        loop.step(None)
        run.reasons.add(loop.reason)
    tap.shutdown()
    return run


@pytest.mark.parametrize("seed", [1, 2])
@pytest.mark.parametrize("name", list(CASES))
def test_fault_never_yields_a_torque_outside_running_or_from_stale_feedback(name: str, seed: int) -> None:
    run = run_case(CASES[name], seed)
    torques = run.torques()
    assert torques, "the loop sent nothing"
    outside = [(t, s) for t, s, _ in torques if s is not ControllerState.RUNNING and t != TorqueCommand(0.0, 0.0)]
    assert outside == [], f"{len(outside)} non-zero torques outside RUNNING"
    bound = CONFIG.safety.max_feedback_age_s
    stale = [(t, a) for t, _, a in torques if a is not None and a > bound and t != TorqueCommand(0.0, 0.0)]
    assert stale == [], f"{len(stale)} non-zero torques from feedback older than {bound} s"
    assert any(t != TorqueCommand(0.0, 0.0) for t, _, _ in torques), "never RUNNING: the case shows nothing"
    assert CASES[name].expect(run), f"{name}: {run.loop.status()}"
