"""Where one lockstep HIL cycle goes: bus, protocol, FMU, drive, service, law, frame log, recorder.

Each part is timed alone (median of 5 repeats), with the traffic of a measured run (its frames per
cycle by type): the bus (send + receive per frame, and the empty polls that end each side's turn),
the protocol (E2E encode + decode per frame), the FMU (one fmi2SetReal/DoStep/GetReal), the law
(reference sample + update), the frame log (one line per frame), the recorder (a controller row
and a drive row), and the service's own code (``ControlLoop.handle`` per feedback set on a null
bus, less its protocol, law and odometry). The drive emulator is what remains of the run's
measured cycle. The virtual bus and python-can's ``can.Logger`` are timed beside their
replacements, in the same run.
"""

from __future__ import annotations

import copy
import logging
import math
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import can

from bench.common import NullBus, Row
from can_protocol import (
    CanProtocol,
    ControllerHeartbeat,
    DriveState,
    DriveStatus,
    EncoderFeedback,
    PoseMeasurement,
    TorqueCommand,
)
from controller_service.service.config import ServiceConfig
from controller_service.service.loop import ControlLoop
from robot_hil.config import RigConfig, service_config_dict
from robot_hil.drive_emulator import TRACE_COLUMNS as DRIVE_COLUMNS
from robot_hil.drive_options import default_drive_config
from robot_hil.fmu import FmuPlant
from robot_hil.frame_log import FrameRecorder
from robot_hil.in_process import private_channel
from robot_hil.inprocess_bus import FrozenMessage
from robot_sim.scenario import scenario_preset
from robot_sim.simulation import TRACE_COLUMNS, trace_row
from robot_sim.table import NpyRowWriter

REPO = Path(__file__).resolve().parents[1]
FMU = REPO / "build" / "RobotPlant.fmu"
CALLS = 5000
REPEATS = 5


class Measured(Protocol):
    """A measured run: its drive loop time per cycle and its metrics.json."""

    @property
    def per_cycle_us(self) -> float: ...

    @property
    def metrics(self) -> dict[str, Any]: ...


def _medians_us(*fns: Callable[[int], object], calls: int = CALLS) -> list[float]:
    """Median over REPEATS of the time per call [us] of each ``fn(i)`` for i in range(calls); the
    functions take turns in every repeat, so that they share the machine's state."""
    samples: list[list[float]] = [[] for _ in fns]
    for _ in range(REPEATS):
        for fn, into in zip(fns, samples):
            t0 = time.perf_counter()
            for i in range(calls):
                fn(i)
            into.append((time.perf_counter() - t0) / calls * 1e6)
    return [statistics.median(x) for x in samples]


def _median_us(fn: Callable[[int], object], calls: int = CALLS) -> float:
    return _medians_us(fn, calls=calls)[0]


def _values() -> dict[type, object]:
    return {
        EncoderFeedback: EncoderFeedback(66.7, 66.6),
        TorqueCommand: TorqueCommand(0.05, -0.07),
        PoseMeasurement: PoseMeasurement(0.4, -0.3, 1.2),
        DriveStatus: DriveStatus(DriveState.ENABLED, 0),
        ControllerHeartbeat: ControllerHeartbeat(1, 0),
    }


def bus_us(frames_per_cycle: float) -> tuple[float, float]:
    """One cycle's bus work on ``inprocess`` and on ``virtual``: every frame sent and received once,
    plus the two empty polls that end a lockstep turn."""
    msg = CanProtocol().sender().encode(EncoderFeedback(1.0, 2.0))
    pairs = []
    for interface in ("inprocess", "virtual"):
        channel = private_channel("bench-bus")
        pairs.append((can.Bus(interface=interface, channel=channel), can.Bus(interface=interface, channel=channel)))

    def frame(pair: tuple[can.BusABC, can.BusABC]) -> Callable[[int], None]:
        def send_recv(i: int) -> None:
            pair[0].send(msg)
            pair[1].recv(0.0)

        return send_recv

    try:
        ours, theirs = _medians_us(frame(pairs[0]), frame(pairs[1]))
        ours_poll, theirs_poll = _medians_us(lambda i: pairs[0][1].recv(0.0), lambda i: pairs[1][1].recv(0.0))
    finally:
        for a, b in pairs:
            a.shutdown()
            b.shutdown()
    return ours * frames_per_cycle + 2 * ours_poll, theirs * frames_per_cycle + 2 * theirs_poll


def copy_us() -> tuple[float, float]:
    """A received frame's copy: the in-process bus's FrozenMessage, python-can virtual's deepcopy."""
    msg = CanProtocol().sender().encode(EncoderFeedback(1.0, 2.0))
    ours, theirs = _medians_us(lambda i: FrozenMessage.of(msg, 0.0, "bench"), lambda i: copy.deepcopy(msg))
    return ours, theirs


def protocol_us(per_cycle: dict[type, float]) -> float:
    """E2E encode + decode of one cycle's frames."""
    protocol = CanProtocol()
    sender, receiver = protocol.sender(), protocol.receiver()
    values = _values()
    total = 0.0
    for kind, n in per_cycle.items():
        value = values[kind]

        def round_trip(i: int, value: object = value) -> None:
            receiver.decode(sender.encode(value))  # type: ignore[arg-type]

        total += n * _median_us(round_trip)
    return total


def fmu_us() -> float:
    sc = scenario_preset("paper-circle")
    with FmuPlant(FMU, sc.plant, sc.initial_state) as plant:

        def cycle(i: int) -> None:
            plant.step(1e-3, 0.01 * math.sin(i), 0.01)
            plant.outputs()

        return _median_us(cycle)


def law_us() -> float:
    sc = scenario_preset("paper-circle")
    controller, reference = sc.make_controller(), sc.make_reference()
    from controller_service.law.types import Measurement

    def update(i: int) -> None:
        t = 1e-3 * i
        r = reference.sample(t)
        controller.update(r, Measurement(r.x_m + 0.01, r.y_m - 0.01, r.theta_rad + 0.01, r.v_mps, r.w_radps), 1e-3)

    return _median_us(update)


def log_us(frames_per_cycle: float) -> tuple[float, float]:
    """One cycle's frame log: the rig's (candump writer and the count by type), and python-can's can.Logger."""
    msg = CanProtocol().sender().encode(TorqueCommand(0.05, -0.07), timestamp=time.time())
    with tempfile.TemporaryDirectory() as tmp:
        ours = FrameRecorder(Path(tmp) / "ours.log", CanProtocol())
        theirs = can.Logger(str(Path(tmp) / "theirs.log"))
        try:
            a, b = _medians_us(lambda i: ours(msg), lambda i: theirs(msg))
        finally:
            ours.stop()
            theirs.stop()
    return a * frames_per_cycle, b * frames_per_cycle


def recorder_us() -> float:
    """One controller row (built from the law's records) and one drive row, streamed to .npy."""
    sc = scenario_preset("paper-circle")
    controller, reference = sc.make_controller(), sc.make_reference()
    from controller_service.law.types import Measurement

    r = reference.sample(0.0)
    meas = Measurement(r.x_m, r.y_m, r.theta_rad, r.v_mps, r.w_radps)
    out = controller.update(r, meas, 1e-3)
    drive_row = tuple(float(i) for i in range(len(DRIVE_COLUMNS)))
    with tempfile.TemporaryDirectory() as tmp:
        rows = NpyRowWriter(Path(tmp) / "c.npy", TRACE_COLUMNS)
        drive = NpyRowWriter(Path(tmp) / "d.npy", DRIVE_COLUMNS)

        def record(i: int) -> None:
            rows.append(trace_row(1e-3 * i, meas, r, out))
            drive.append(drive_row)

        try:
            return _median_us(record)
        finally:
            rows.close()
            drive.close()


def service_us(pose_per_cycle: float, protocol_part_us: float, law_part_us: float) -> float:
    """``ControlLoop.handle`` of one cycle's pose and encoder frames (no bus), less its protocol and law."""
    sc = scenario_preset("paper-circle")
    cfg = RigConfig(sc, FMU, default_drive_config(sc))
    config = ServiceConfig.from_dict(service_config_dict(cfg))
    log = logging.Logger("bench")
    log.disabled = True
    sender = CanProtocol().sender()
    n = CALLS
    frames = []
    pose_every = max(1, round(1.0 / pose_per_cycle))
    for k in range(n):
        t = k * 1e-3
        r = sc.make_reference().sample(t) if k % pose_every == 0 else None
        pose = sender.encode(PoseMeasurement(r.x_m, r.y_m, r.theta_rad)) if r is not None else None
        frames.append((pose, sender.encode(EncoderFeedback(66.7, 66.6))))
    samples = []
    now = [0.0]
    for _ in range(REPEATS):
        with NullBus() as bus:
            loop = ControlLoop(config, bus, sc.make_controller(), sc.make_reference(), clock=lambda: now[0], logger=log)
            t0 = time.perf_counter()
            for k, (pose, encoder) in enumerate(frames):
                now[0] = k * 1e-3
                if pose is not None:
                    loop.handle(pose)
                loop.handle(encoder)
            samples.append((time.perf_counter() - t0) / n * 1e6)
    return statistics.median(samples) - protocol_part_us - law_part_us


def cycle_split_rows(run: Measured) -> list[Row]:
    """The split of ``run``'s measured cycle (a lockstep demo run on the in-process bus)."""
    cycles = int(run.metrics["cycles"])
    by_type = run.metrics["frames_by_type"]
    kinds = {k.__name__: k for k in _values()}
    per_cycle = {kinds[name]: n / cycles for name, n in by_type.items() if name in kinds}
    frames_per_cycle = sum(per_cycle.values())
    # The service decodes pose + encoder and encodes the torque; the drive the reverse, and its status.
    protocol = protocol_us(per_cycle)
    bus, virtual = bus_us(frames_per_cycle)
    log, python_can_log = log_us(frames_per_cycle)
    frozen, deep = copy_us()
    parts = {
        "bus (inprocess)": bus,
        "protocol (E2E encode + decode)": protocol,
        "FMU (set, step, get)": fmu_us(),
        "law (reference + update)": law_us(),
        "frame log": log,
        "recorder (controller + drive rows)": recorder_us(),
    }
    service_protocol = protocol_us({EncoderFeedback: 1.0, PoseMeasurement: per_cycle.get(PoseMeasurement, 0.0)})
    service_protocol += protocol_us({TorqueCommand: 1.0}) / 2  # its encode only, roughly half of encode + decode
    parts["service loop (handle, less protocol and law)"] = service_us(
        per_cycle.get(PoseMeasurement, 1.0), service_protocol, parts["law (reference + update)"]
    )
    measured = run.per_cycle_us
    parts["drive emulator (the rest of the cycle)"] = measured - sum(parts.values())
    note = f"{frames_per_cycle:.2f} frames per cycle; each part alone, median of {REPEATS}"
    rows = [Row("HIL cycle, measured (drive loop wall / cycles)", measured, "us", "", None, "the median demo run")]
    rows += [Row(f"HIL cycle: {name}", us, "us", "", None, note if i == 0 else "") for i, (name, us) in enumerate(parts.items())]
    rows += [
        Row(
            "HIL cycle: bus (python-can virtual), for comparison",
            virtual,
            "us",
            "",
            None,
            "same traffic, taking turns with inprocess",
        ),
        Row("HIL bus: inprocess / virtual per cycle", bus / virtual, "x", "", None, "same run"),
        Row(
            "HIL bus: a received frame's copy, FrozenMessage.of",
            frozen,
            "us",
            "",
            None,
            "slot copy, read-only, shared by receivers",
        ),
        Row("HIL bus: a received frame's copy, copy.deepcopy (virtual)", deep, "us", "", None, "one per receiver"),
        Row("HIL cycle: frame log with python-can's can.Logger, for comparison", python_can_log, "us", "", None, "taking turns"),
        Row("HIL frame log: candump writer / can.Logger", log / python_can_log, "x", "", None, "same run"),
    ]
    return rows
