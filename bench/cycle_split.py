"""Where one lockstep HIL cycle goes: bus, protocol, FMU, law, frame log, recorder, service, drive.

The split is measured inside a run: one lockstep run of the demo's scenario in this process
(``run_in_process``, in-process bus, the rig's defaults) with a timer around every call of each
part's functions, each part's time exclusive of the other parts it calls (the service's loop
calls the protocol, the law and the frame log; the recorder calls the law). The service is
``serve_pending`` (the loop's code less those parts), the drive emulator what is left of the
instrumented cycle. The timers cost about 0.2 us per call and make the instrumented cycle longer
than the measured one (both are printed); parts, not the sum, are what the split is for.
Beside it, the pieces the in-process bus and the frame log replaced are timed alone, taking turns
with their replacements: python-can's virtual bus, its deepcopy and ``can.Logger``.
"""

from __future__ import annotations

import copy
import statistics
import tempfile
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any, Protocol

import can

from bench.common import Row
from can_protocol import CanProtocol, EncoderFeedback, TorqueCommand
from can_protocol.protocol import FrameReceiver, FrameSender
from robot_hil import in_process
from robot_hil.cli import plant_thread_wanted
from robot_hil.config import RigConfig
from robot_hil.drive_options import default_drive_config
from robot_hil.fmu import FmuPlant
from robot_hil.frame_log import CandumpWriter, FrameRecorder
from robot_hil.inprocess_bus import FrozenMessage, InProcessBus
from robot_hil.recorder import RecordingController, RecordingReference
from robot_sim.scenario import scenario_preset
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


def bus_us(frames_per_cycle: float) -> tuple[float, float]:
    """One cycle's bus work on ``inprocess`` and on ``virtual``: every frame sent and received once,
    plus the two empty polls that end a lockstep turn."""
    msg = CanProtocol().sender().encode(EncoderFeedback(1.0, 2.0))
    pairs = []
    for interface in ("inprocess", "virtual"):
        channel = in_process.private_channel("bench-bus")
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


def log_us(frames_per_cycle: float) -> tuple[float, float]:
    """One cycle's frame log by the writers alone, taking turns: the rig's ``CandumpWriter`` and
    python-can's ``can.Logger``."""
    msg = CanProtocol().sender().encode(TorqueCommand(0.05, -0.07), timestamp=time.time())
    with tempfile.TemporaryDirectory() as tmp:
        ours = CandumpWriter(Path(tmp) / "ours.log")
        theirs = can.Logger(str(Path(tmp) / "theirs.log"))
        try:
            a, b = _medians_us(lambda i: ours(msg), lambda i: theirs(msg))
        finally:
            ours.stop()
            theirs.stop()
    return a * frames_per_cycle, b * frames_per_cycle


class _ExclusiveTimers:
    """Timers around methods: each call's time, less the time of the timed calls it makes, is added
    to its part; ``restore`` puts the original functions back."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = dict.fromkeys(PARTS, 0.0)
        self._children: list[float] = []
        self._patched: list[tuple[object, str, object]] = []

    def time(self, part: str, owner: object, name: str) -> None:
        original = getattr(owner, name)
        seconds, children, clock = self.seconds, self._children, time.perf_counter

        def timed(*args: Any, **kwargs: Any) -> Any:
            children.append(0.0)
            t0 = clock()
            try:
                return original(*args, **kwargs)
            finally:
                spent = clock() - t0
                seconds[part] += spent - children.pop()
                if children:
                    children[-1] += spent

        self._patched.append((owner, name, original))
        setattr(owner, name, timed)

    def restore(self) -> None:
        while self._patched:
            owner, name, original = self._patched.pop()
            setattr(owner, name, original)


PARTS = (
    "bus (inprocess)",
    "protocol (E2E encode + decode)",
    "FMU (set, step, get)",
    "law (reference + update)",
    "frame log",
    "recorder (controller + drive rows)",
    "service loop (the rest of serve_pending)",
)
SPLIT_S = 10.0
"""Simulated time of the instrumented run [s]."""


def in_run_split(duration_s: float = SPLIT_S) -> tuple[dict[str, float], float]:
    """Each part's exclusive time per cycle [us] in one instrumented lockstep run of the demo's
    scenario (rig defaults, in-process bus, the plant thread where ``make demo`` uses it: the FMU's
    part is then the wait for its step), the drive emulator as the rest; the instrumented cycle [us]."""
    sc = replace(scenario_preset("paper-circle"), duration_s=duration_s)
    cfg = RigConfig(sc, FMU, default_drive_config(sc), clock="lockstep", interface="inprocess")
    cfg = replace(cfg, plant_thread=plant_thread_wanted("auto", cfg))  # as `make demo` runs it
    timers = _ExclusiveTimers()
    for part, owner, names in (
        ("bus (inprocess)", InProcessBus, ("send", "recv")),
        ("protocol (E2E encode + decode)", FrameSender, ("encode",)),
        ("protocol (E2E encode + decode)", FrameReceiver, ("decode",)),
        ("FMU (set, step, get)", FmuPlant, ("begin_step", "end_step", "outputs")),
        ("law (reference + update)", type(sc.make_controller()), ("update",)),
        ("law (reference + update)", type(sc.make_reference()), ("sample",)),
        ("frame log", FrameRecorder, ("__call__", "flush_pending")),
        ("recorder (controller + drive rows)", RecordingController, ("update", "flush")),
        ("recorder (controller + drive rows)", RecordingReference, ("sample",)),
        ("recorder (controller + drive rows)", NpyRowWriter, ("append",)),
        ("service loop (the rest of serve_pending)", in_process, ("serve_pending",)),
    ):
        for name in names:
            timers.time(part, owner, name)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            result = in_process.run_in_process(cfg, Path(tmp))
    finally:
        timers.restore()
    cycles = cfg.n_cycles
    parts = {part: s / cycles * 1e6 for part, s in timers.seconds.items()}
    cycle_us = result.drive.wall_s / cycles * 1e6
    parts["drive emulator (the rest of the cycle)"] = cycle_us - sum(parts.values())
    return parts, cycle_us


def cycle_split_rows(run: Measured) -> list[Row]:
    """The split of a cycle (inside an instrumented run), beside ``run``'s measured cycle (a demo run
    on the in-process bus), and the bus and frame log against what they replaced."""
    parts, instrumented_us = in_run_split()
    frames_per_cycle = sum(run.metrics["frames_by_type"].values()) / int(run.metrics["cycles"])
    bus, virtual = bus_us(frames_per_cycle)
    writer, python_can_log = log_us(frames_per_cycle)
    frozen, deep = copy_us()
    note = f"exclusive time per cycle inside one instrumented {SPLIT_S:g} s run, {frames_per_cycle:.2f} frames per cycle"
    rows = [
        Row("HIL cycle, measured (drive loop wall / cycles)", run.per_cycle_us, "us", "", None, "the median demo run"),
        Row("HIL cycle, instrumented (the split's run)", instrumented_us, "us", "", None, "timers around every part's calls"),
    ]
    rows += [Row(f"HIL cycle: {name}", us, "us", "", None, note if i == 0 else "") for i, (name, us) in enumerate(parts.items())]
    rows += [
        Row(
            "HIL bus alone: inprocess, per cycle", bus, "us", "", None, "same traffic, send + receive, taking turns with virtual"
        ),
        Row("HIL bus alone: python-can virtual, per cycle", virtual, "us", "", None, "for comparison"),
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
        Row("HIL cycle: frame log writer alone, CandumpWriter", writer, "us", "", None, "taking turns with can.Logger"),
        Row("HIL cycle: frame log writer alone, python-can's can.Logger", python_can_log, "us", "", None, "taking turns"),
        Row("HIL frame log: CandumpWriter / can.Logger", writer / python_can_log, "x", "", None, "same run"),
    ]
    return rows
