"""The real-time soak: the HIL closed loop on the wall clock for an hour or more, reported every minute.

``robot-hil soak`` (``make soak``: 1 h on the virtual bus; ``make soak-vcan``: shorter, over vcan0
in the VM) runs a scenario with the real-time clock and the unchanged service, and every
``interval_s`` of wall time prints and appends to ``soak.jsonl`` one line: posture error (peak and
latest ||(e1, e2, e3)|| of (8) over the interval), torque saturation share (law updates whose
torque was at the limit), drive watchdog cycles, real-time overruns, the drive's longest stall
(how late a cycle started after its tick: what the machine put the loop through), state
transitions and the SAFE_STOPs among them by reason, the adaptation's frozen updates, d_hat,
phi_hat and the process RSS. Nothing is kept per cycle, so
memory stays flat however long it runs.

Verdict (exit 0 / 1): converged and stayed converged: every interval that starts after
``settle_s`` has a posture-error peak <= ``threshold`` and no saturated update, and the service
never latched a stop (SUPERVISOR, NON_FINITE_OUTPUT). Watchdog cycles, overruns and transitions
(short SAFE_STOPs on a machine that stalls the process beyond the feedback timeout) are reported,
not judged: they are the jitter the soak exposes the loop to.

Arrangements: ``interface="virtual"`` runs both sides in this process (the service's ControlLoop
in a thread of its own, as ``run_virtual`` in real time); any other interface runs
``controller-service run`` and ``robot-hil drive`` as processes (``ProcessRig``), the per-interval
figures then come from the service's JSON status lines and the drive's trace at the end.
"""

from __future__ import annotations

import json
import math
import queue
import threading
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TextIO

import can
import tomli_w

from can_protocol import CanProtocol, DriveFault, DriveStatus
from controller_service.service.config import ServiceConfig
from controller_service.service.loop import ControlLoop
from robot_hil.clocks import RealtimeClock
from robot_hil.config import RigConfig, service_config_dict
from robot_hil.drive_emulator import CONTROLLER_WAIT_S, TRACE_COLUMNS, DriveEmulator, DriveTrace, late
from robot_hil.in_process import private_channel, service_logger
from robot_hil.processes import ProcessRig
from robot_sim.memory import rss_mb
from robot_sim.table import MemoryRowWriter, RowTable

SOAK_FILE = "soak.jsonl"
LATCHED = ("SUPERVISOR", "NON_FINITE_OUTPUT")
STATUS_MARGIN_S = 1.0
"""Processes: each interval is read this long after the service's status line is due."""
_FLAGS = TRACE_COLUMNS.index("fault_flags")
LATE_POSE = late("PoseMeasurement")
"""The drive's count of pose frames lost to a stall (with their cycle's feedback)."""


@dataclass
class Interval:
    """One report interval's figures."""

    wall_s: float
    sim_s: float
    posture_error_peak: float
    posture_error: float
    saturation_share: float
    watchdog_cycles: int
    overruns: int
    transitions: int
    frozen_updates: int
    state: str
    reason: str
    d_hat_m: float
    phi_hat: list[float]
    rss_mb: float
    stops: dict[str, int] = field(default_factory=dict)
    """Entries into SAFE_STOP in the interval, by reason (what the transitions were)."""
    max_late_ms: float = math.nan
    """The drive's longest stall in the interval [ms]: the latest a cycle started after its tick
    (in-process; NaN from processes). What the machine put the loop through."""
    extra: dict[str, Any] = field(default_factory=dict)

    def line(self) -> str:
        stops = "".join(f" {reason}:{n}" for reason, n in sorted(self.stops.items()))
        stops = f" (stops{stops})" if stops else ""
        return (
            f"{self.wall_s / 60:6.1f} min  sim {self.sim_s:8.1f} s  |e| peak {self.posture_error_peak:.3g} "
            f"last {self.posture_error:.3g}  sat {self.saturation_share:.1%}  watchdog {self.watchdog_cycles}  "
            f"overruns {self.overruns}  late max {self.max_late_ms:.3g} ms  transitions {self.transitions}{stops}  "
            f"frozen {self.frozen_updates}  {self.state}/{self.reason}  d_hat {self.d_hat_m:.4g}  RSS {self.rss_mb:.1f} MB"
        )


def stops_since(stops: dict[str, int], mark: dict[str, int]) -> dict[str, int]:
    """SAFE_STOP entries by reason since ``mark`` (both running totals), the reasons with any."""
    return {reason: n - mark.get(reason, 0) for reason, n in stops.items() if n > mark.get(reason, 0)}


def longest_judged_interval_s(duration_s: float, settle_s: float) -> float:
    """The longest report interval [s] a soak of ``duration_s`` that settles for ``settle_s`` (<
    ``duration_s``) accepts: half of what is left after the settling, with which, and with any shorter
    interval, ``verdict`` judges at least one. An interval I reports floor(D / I) times and the first
    judged is the one after the first that ends at or after S; with I <= (D - S) / 2 it ends before D
    (ceil(S / I) + 1 < S / I + 2 <= D / I). Some longer intervals happen to leave one too."""
    return 0.5 * (duration_s - settle_s)


def verdict(intervals: list[Interval], settle_s: float, threshold: float) -> dict[str, Any]:
    """Converged and stayed converged after ``settle_s`` of simulated time (see the module doc)."""
    judged = [iv for i, iv in enumerate(intervals) if i > 0 and intervals[i - 1].sim_s >= settle_s]
    failures = []
    for iv in judged:
        if not iv.posture_error_peak <= threshold:
            failures.append(f"{iv.wall_s / 60:.1f} min: posture error peak {iv.posture_error_peak:.3g} > {threshold:g}")
        if iv.saturation_share > 0.0:
            failures.append(f"{iv.wall_s / 60:.1f} min: saturation share {iv.saturation_share:.2%}")
    for iv in intervals:
        if iv.reason in LATCHED:
            failures.append(f"{iv.wall_s / 60:.1f} min: latched stop {iv.reason}")
            break
    total_transitions = sum(iv.transitions for iv in intervals)
    return {
        "converged": bool(judged) and not failures,
        "judged_intervals": len(judged),
        "settle_s": settle_s,
        "threshold": threshold,
        "failures": failures[:20],
        "max_posture_error_after_settling": max((iv.posture_error_peak for iv in judged), default=None),
        "watchdog_cycles": sum(iv.watchdog_cycles for iv in intervals),
        "overruns": sum(iv.overruns for iv in intervals),
        "transitions": total_transitions,
        "stops": dict(sum((Counter(iv.stops) for iv in intervals), Counter())),
        "max_late_ms": max((iv.max_late_ms for iv in intervals if not math.isnan(iv.max_late_ms)), default=None),
        "rss_mb": [intervals[0].rss_mb, max(iv.rss_mb for iv in intervals)] if intervals else None,
    }


class WatchdogRows:
    """A RowWriter for the drive's trace that keeps no row: it only counts the watchdog cycles
    (CMD_TIMEOUT) since ``cycles`` was last cleared, so an hour's memory stays flat."""

    columns = TRACE_COLUMNS

    def __init__(self) -> None:
        self.cycles = 0
        self._rows = 0

    def append(self, row: Sequence[float]) -> None:
        self._rows += 1
        if int(row[_FLAGS]) & DriveFault.CMD_TIMEOUT:
            self.cycles += 1

    @property
    def buffered_rows(self) -> int:
        return 0

    def __len__(self) -> int:
        return self._rows

    def close(self) -> RowTable:
        return MemoryRowWriter(TRACE_COLUMNS).close()


class _Report:
    """Prints each interval and appends it to soak.jsonl."""

    def __init__(self, path: Path, stream: TextIO | None) -> None:
        self.path = path
        self.stream = stream
        self.intervals: list[Interval] = []
        path.write_text("")

    def add(self, iv: Interval) -> None:
        self.intervals.append(iv)
        with self.path.open("a") as f:
            f.write(json.dumps(iv.__dict__, allow_nan=True) + "\n")
        if self.stream is not None:
            print(iv.line(), file=self.stream, flush=True)


def soak_virtual(cfg: RigConfig, out_dir: Path, interval_s: float = 60.0, stream: TextIO | None = None) -> list[Interval]:
    """Both sides in this process on a private virtual bus, real-time clock; one Interval per ``interval_s``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    sc = cfg.scenario
    T = sc.control_period_s
    protocol = CanProtocol()
    config = ServiceConfig.from_dict(service_config_dict(cfg))
    channel = private_channel("robot-hil-soak")
    service_bus = can.Bus(interface="virtual", channel=channel)
    drive_bus = can.Bus(interface="virtual", channel=channel)
    clock = RealtimeClock()
    drive = DriveEmulator(cfg.fmu_path, sc.plant, sc.initial_state, drive_bus, clock, cfg.drive, protocol)
    controller = sc.make_controller()
    loop = ControlLoop(config, service_bus, controller, sc.make_reference(), protocol=protocol, logger=service_logger())
    report = _Report(out_dir / SOAK_FILE, stream)
    watchdog = WatchdogRows()

    every = max(1, round(interval_s / T))
    wall0 = time.monotonic()
    marks: dict[str, Any] = {"updates": 0, "saturated": 0, "frozen": 0, "transitions": 0, "overruns": 0, "stops": {}}

    # The drive's thread only takes a snapshot of counters (no loop.status(): it sorts the loop
    # times); a thread of its own writes the report, so the soak's I/O never delays a cycle.
    pending: queue.SimpleQueue[Interval | None] = queue.SimpleQueue()

    def write_reports() -> None:
        while (iv := pending.get()) is not None:
            iv.rss_mb = rss_mb()
            report.add(iv)

    def on_cycle(k: int) -> None:
        if (k + 1) % every:
            return
        sm = loop.state_machine
        out = loop.last_output
        sup = loop.supervisor
        stops = dict(loop.stops)  # one copy under the GIL: the service's thread counts on
        updates = loop.updates - marks["updates"]
        saturated = sup.saturated_updates - marks["saturated"]
        pending.put(
            Interval(
                wall_s=time.monotonic() - wall0,
                sim_s=(k + 1) * T,
                posture_error_peak=sup.posture_error_peak,
                posture_error=sup.posture_error,
                saturation_share=saturated / updates if updates else 0.0,
                watchdog_cycles=watchdog.cycles,
                overruns=clock.overruns - marks["overruns"],
                transitions=loop.transition_count - marks["transitions"],
                frozen_updates=loop.application.frozen_updates - marks["frozen"],
                state=sm.state.name,
                reason=sm.reason.name,
                d_hat_m=out.d_hat if out is not None else math.nan,
                phi_hat=list(out.phi_hat) if out is not None else [math.nan] * 3,
                rss_mb=math.nan,
                stops=stops_since(stops, marks["stops"]),
                max_late_ms=clock.max_late_s * 1e3,
                extra={
                    "period_violations": loop.period_violations,
                    "pose_frames_unpaired": loop.estimator.unpaired_frames,
                    "pose_frames_late": drive.frames_lost(LATE_POSE),
                },
            )
        )
        sup.posture_error_peak = 0.0
        watchdog.cycles = 0
        clock.max_late_s = 0.0
        marks.update(
            updates=loop.updates,
            saturated=sup.saturated_updates,
            frozen=loop.application.frozen_updates,
            transitions=loop.transition_count,
            overruns=clock.overruns,
            stops=stops,
        )

    stop = threading.Event()
    service = threading.Thread(target=loop.run, args=(stop,), name="controller-service", daemon=True)
    reporter = threading.Thread(target=write_reports, name="soak-report", daemon=True)
    try:
        reporter.start()
        service.start()
        drive.wait_for_controller(CONTROLLER_WAIT_S)
        drive.run(cfg.n_cycles, on_cycle=on_cycle, rows=watchdog)
    finally:
        stop.set()
        service.join()
        pending.put(None)
        reporter.join()
        drive_bus.shutdown()
        service_bus.shutdown()
    return report.intervals


def soak_processes(cfg: RigConfig, out_dir: Path, interval_s: float = 60.0, stream: TextIO | None = None) -> list[Interval]:
    """``controller-service run`` and ``robot-hil drive`` as processes on ``cfg.interface``/``channel``.

    Per interval: the service's JSON status line (posture error, saturation, transitions, frozen
    updates), the service process's RSS, and the CMD_TIMEOUT DriveStatus frames seen on the bus
    (one per watchdog trip, not per cycle); the drive's watchdog cycles, overruns and pose frames
    lost to stalls are added from its trace at the end, to the last interval.
    """
    report = _Report(out_dir / SOAK_FILE, stream)
    receiver = CanProtocol().receiver()
    T = cfg.scenario.control_period_s
    rig = ProcessRig(cfg, out_dir)
    doc = service_config_dict(cfg)
    doc["logging"] = {"format": "json", "level": "info", "status_interval_s": interval_s}
    rig.service_path.write_text(tomli_w.dumps(doc))
    with rig:
        log_path = out_dir / "service.log"
        wall0 = time.monotonic()
        next_s = wall0 + interval_s + STATUS_MARGIN_S  # just after the service's status line
        trips = [0]
        marks: dict[str, Any] = {"saturated": 0, "updates": 0, "frozen": 0, "transitions": 0, "stops": {}}
        read_at = [0]

        def watch(msg: can.Message) -> bool:
            decoded = receiver.decode(msg)
            value = decoded.value if decoded is not None else None
            if isinstance(value, DriveStatus) and value.fault_flags & DriveFault.CMD_TIMEOUT:
                trips[0] += 1
            return False

        while rig.drive.poll() is None and rig.service.poll() is None:
            rig.pump(watch, timeout_s=max(0.0, next_s - time.monotonic()))
            if time.monotonic() < next_s:
                continue
            status = _last_status(log_path, read_at)
            if status is not None:
                iv = _interval_from_status(status, marks, T, time.monotonic() - wall0, trips[0], rss_mb(rig.service.pid))
                report.add(iv)
            trips[0] = 0
            next_s += interval_s
        drive_rc = rig.drive.wait()
    if drive_rc != 0:
        raise RuntimeError(f"robot-hil drive exited with {drive_rc}")
    trace = DriveTrace.load(rig.trace_path)
    if report.intervals:
        last = report.intervals[-1]
        flags = trace.column("fault_flags").astype(int)
        last.extra["drive_watchdog_cycles_total"] = int((flags & DriveFault.CMD_TIMEOUT).astype(bool).sum())
        last.extra["drive_overruns_total"] = trace.overruns
        last.extra["pose_frames_late_total"] = trace.frames_lost[LATE_POSE]
    return report.intervals


def _last_status(path: Path, read_at: list[int]) -> dict[str, Any] | None:
    """The latest "status" JSON line of the service log written since the previous call."""
    status = None
    with path.open("rb") as f:
        f.seek(read_at[0])
        for raw in f:
            if not raw.endswith(b"\n"):
                break
            read_at[0] += len(raw)
            try:
                obj = json.loads(raw)
            except ValueError:
                continue
            if obj.get("event") == "status":
                status = obj
    return status


def _interval_from_status(
    status: dict[str, Any], marks: dict[str, Any], period_s: float, wall_s: float, trips: int, rss: float
) -> Interval:
    updates = status["updates"] - marks["updates"]
    saturated = status["saturated_updates"] - marks["saturated"]
    iv = Interval(
        wall_s=wall_s,
        sim_s=status["updates"] * period_s,
        posture_error_peak=status["posture_error_peak"],
        posture_error=status["posture_error"] if status["posture_error"] is not None else math.nan,
        saturation_share=saturated / updates if updates else 0.0,
        watchdog_cycles=trips,
        overruns=0,
        transitions=status["transitions"] - marks["transitions"],
        frozen_updates=status["adaptation_frozen_updates"] - marks["frozen"],
        state=status["state"],
        reason=status["reason"],
        d_hat_m=status["d_hat_m"],
        phi_hat=status["phi_hat"] or [math.nan] * 3,
        rss_mb=rss,
        stops=stops_since(status["stops"], marks["stops"]),
        extra={
            "period_violations": status["period_violations"],
            "pose_frames_unpaired": status["pose_frames_unpaired"],
            "rejected": status["rejected"],
        },
    )
    marks.update(
        updates=status["updates"],
        saturated=status["saturated_updates"],
        frozen=status["adaptation_frozen_updates"],
        transitions=status["transitions"],
        stops=status["stops"],
    )
    return iv


def soak_config(cfg: RigConfig) -> RigConfig:
    """``cfg`` with the real-time clock (a soak is real time by definition)."""
    return replace(cfg, clock="realtime")


def run_soak(
    cfg: RigConfig, out_dir: Path, interval_s: float, stream: TextIO | None, settle_s: float, threshold: float
) -> dict[str, Any]:
    """Run the soak in the arrangement ``cfg.interface`` calls for; write and return soak.json's summary."""
    cfg = soak_config(cfg)
    runner = soak_virtual if cfg.in_process else soak_processes
    intervals = runner(cfg, out_dir, interval_s, stream)
    summary = {
        "scenario": cfg.scenario.name,
        "interface": cfg.interface,
        "channel": cfg.channel,
        "duration_s": cfg.scenario.duration_s,
        "interval_s": interval_s,
        "cmd_timeout_s": cfg.drive.cmd_timeout_s,
        **verdict(intervals, settle_s, threshold),
        "extra": intervals[-1].extra if intervals else {},  # counters since the start, and the drive's totals
    }
    (out_dir / "soak.json").write_text(json.dumps(summary, indent=2, allow_nan=True) + "\n")
    return summary
