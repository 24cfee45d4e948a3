"""The HIL rig: the drive emulator around the plant FMU and the controller service, closed over CAN.

Two arrangements, one result (``RigResult``):

* ``interface="virtual"``: one process, python-can's in-process ``virtual`` bus; the drive
  emulator runs in the calling thread, and the service's ``ControlLoop`` in lockstep takes its
  turns in the same thread (``serve_pending``), in real time in a thread of its own.
* any other python-can interface (``socketcan`` on ``vcan0``): each side is its own OS process,
  ``controller-service run --config <generated toml>`` and ``robot-hil drive``; they share
  nothing but CAN frames. The rig process only listens (the frame log).

Both write the candump-format log of every frame on the bus (``frames.log``). The controller's
internal signals (errors, eta, d_hat, phi_hat), which never go on the bus, come from a recording
wrapper around the law in the one-process arrangement, and in the multi-process one from
replaying the logged frames through a second ``ControlLoop`` with the same configuration
(``replay_controller``): the same code on the same frames, checked by comparing its torques with
the torque frames the service sent.

python-can's virtual bus trap: a receiver queue with ``rx_queue_size`` set makes ``send()``
block (or drop the newest frame) once it is full. Both virtual buses here are unbounded
(``rx_queue_size=0``, python-can's default) and each side drains its own queue every cycle:
in lockstep at most one cycle of frames is in flight, so no side can stall the other or lose a
frame. On SocketCAN the rig's listening socket gets an 8 MiB receive buffer, so a slow frame
log cannot drop frames under a run's burst.
"""

from __future__ import annotations

import gc
import itertools
import json
import logging
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from can_protocol import CanProtocol, ControllerHeartbeat, FrameReceiver, TorqueCommand
from controller_service.law.types import (
    ControlOutput,
    Measurement,
    ReferenceSample,
    TrackingController,
)
from controller_service.service.config import ServiceConfig
from controller_service.service.loop import ControlLoop
from robot_hil.clocks import Clock, LockstepClock, make_clock
from robot_hil.drive_emulator import DriveConfig, DriveEmulator, DriveTrace
from robot_hil.emulated_drives import DRIVE_PROFILES, make_emulated_pair, service_drive_table
from robot_sim.scenario import Scenario
from robot_sim.simulation import Trace

PROGRESS_CYCLES = 100
CONTROLLER_WAIT_S = 30.0
"""How long the drive waits for the controller's first heartbeat (wall time; the VM is slow to start)."""
FRAME_LOG = "frames.log"
_virtual_channels = itertools.count()


@dataclass(frozen=True)
class RigConfig:
    """One HIL run: scenario, drive behaviour, clock, bus and the FMU."""

    scenario: Scenario
    fmu_path: Path
    drive: DriveConfig
    clock: str = "lockstep"
    """"lockstep" or "realtime" (robot_hil.clocks)."""
    lockstep_wait_s: float = 1.0
    """Lockstep: wall time [s] the drive waits for the answer to a feedback frame."""
    interface: str = "virtual"
    """python-can interface; "virtual" runs both sides in this process."""
    drive_profile: str = "native"
    """The protocol the drives speak and the service talks: "native", "odrive" or "cia402"."""
    channel: str | None = None
    """python-can channel (e.g. "vcan0"); None on the virtual bus (a private channel is made)."""
    feedback_timeout_s: float | None = None
    """The service's stale-feedback timeout [s]; None: 5 s in lockstep, else max(5 T, 0.05 s).
    In lockstep on the virtual bus the service's timers run on the drive's simulated time; as
    separate processes they run on the wall clock, where a lockstep cycle may take any time (a
    loaded machine, a VM), hence the long default."""

    def __post_init__(self) -> None:
        if self.clock not in ("lockstep", "realtime"):
            raise ValueError(f"clock = {self.clock!r} is out of range (allowed: 'lockstep', 'realtime')")
        if self.drive.control_period_s != self.scenario.control_period_s:
            raise ValueError(
                f"drive.control_period_s = {self.drive.control_period_s!r} differs from the scenario's "
                f"control_period_s = {self.scenario.control_period_s!r}"
            )
        if self.drive_profile not in DRIVE_PROFILES:
            raise ValueError(f"drive_profile = {self.drive_profile!r} is out of range (allowed: {', '.join(DRIVE_PROFILES)})")
        if self.interface != "virtual" and not self.channel:
            raise ValueError(f"channel = {self.channel!r}: a channel is needed for interface {self.interface!r}")

    @property
    def n_cycles(self) -> int:
        return round(self.scenario.duration_s / self.scenario.control_period_s)

    def make_clock(self) -> Clock:
        return make_clock(self.clock, self.lockstep_wait_s)


def default_drive_config(scenario: Scenario, **overrides: Any) -> DriveConfig:
    """Drive settings for ``scenario``: its control period, a watchdog of 2 periods (zero torque
    from the third period without a valid command), then ``overrides`` (DriveConfig fields)."""
    T = scenario.control_period_s
    return DriveConfig(**{"control_period_s": T, "cmd_timeout_s": 2.0 * T, **overrides})


def service_config_dict(cfg: RigConfig) -> dict[str, Any]:
    """The service configuration (TOML document as a dict) that runs ``cfg.scenario``'s controller."""
    sc = cfg.scenario
    T = sc.control_period_s
    x0, y0, th0 = sc.reference_pose0 if sc.reference_pose0 is not None else (0.0, 0.0, 0.0)
    timeout = cfg.feedback_timeout_s
    if timeout is None:
        timeout = 5.0 if cfg.clock == "lockstep" else max(5.0 * T, 0.05)
    doc: dict[str, Any] = {
        "controller": {"kind": sc.controller, **sc.controller_config.to_dict()},  # type: ignore[union-attr]
        "control": {
            "period_s": T,
            "check_period": cfg.clock == "realtime",
            "reference": sc.reference,
            "reference_d_m": sc.plant.d_m if sc.reference_d_m is None else sc.reference_d_m,
            "reference_x0_m": x0,
            "reference_y0_m": y0,
            "reference_theta0_rad": th0,
        },
        "pose": {"source": "frames", "max_propagation_s": max(0.1, 5.0 * cfg.drive.pose_every_n_cycles * T)},
        "safety": {"feedback_timeout_s": max(timeout, T)},
        "logging": {"level": "warning", "status_interval_s": 0.0},
        "drive": service_drive_table(cfg.drive_profile, cfg.drive, cfg.clock, max(timeout, T)),
    }
    if cfg.interface != "virtual":
        doc["bus"] = {"interface": cfg.interface, "channel": cfg.channel}
    return doc


def to_toml(doc: Mapping[str, Any]) -> str:
    """A TOML document for nested mappings of numbers, booleans, strings and (nested) lists."""

    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf") if not math.isnan(v) else "nan"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        raise ValueError(f"cannot write {v!r} to TOML")

    lines: list[str] = []

    def table(path: str, t: Mapping[str, Any]) -> None:
        scalars = {k: v for k, v in t.items() if not isinstance(v, Mapping)}
        if path and scalars:
            lines.append(f"[{path}]")
        lines.extend(f"{k} = {value(v)}" for k, v in scalars.items())
        if scalars:
            lines.append("")
        for k, v in t.items():
            if isinstance(v, Mapping):
                table(f"{path}.{k}" if path else k, v)

    table("", doc)
    return "\n".join(lines)


class RecordingController:
    """A TrackingController that records every update of the one it wraps (for the rig's trace)."""

    def __init__(self, inner: TrackingController, dt_s: float) -> None:
        self.inner = inner
        self.name = inner.name
        self.dt_s = dt_s
        self.references: list[ReferenceSample] = []
        self.measurements: list[Measurement] = []
        self.outputs: list[ControlOutput] = []

    def update(self, ref: ReferenceSample, meas: Measurement, dt_s: float) -> ControlOutput:
        out = self.inner.update(ref, meas, dt_s)
        self.references.append(ref)
        self.measurements.append(meas)
        self.outputs.append(out)
        return out

    def reset(self) -> None:
        self.inner.reset()

    def trace(self) -> Trace:
        """The controller's view, one row per law update at its reference time k T."""
        n = len(self.outputs)
        return Trace.from_samples(self.name, [k * self.dt_s for k in range(n)], self.measurements, self.references, self.outputs)


class FrameRecorder:
    """Writes every frame it is given to a candump log and counts them by message type."""

    def __init__(self, path: Path, protocol: CanProtocol) -> None:
        self.path = path
        self._writer = can.Logger(str(path))
        self._names = {protocol.frame_id(t): t.__name__ for t in protocol.message_types}
        self.by_type: Counter[str] = Counter()

    def __call__(self, msg: can.Message) -> None:
        self._writer(msg)
        self.by_type["error_frame" if msg.is_error_frame else self._names.get(msg.arbitration_id, "other")] += 1

    def drain(self, bus: can.BusABC, idle_s: float = 0.0) -> None:
        """Record what ``bus`` has received, until it stays quiet for ``idle_s`` [s]."""
        while (msg := bus.recv(idle_s)) is not None:
            self(msg)

    def close(self) -> None:
        self._writer.stop()


@dataclass(frozen=True)
class RigResult:
    """What a run produced: the drive's trace, the controller's trace and the counters."""

    config: RigConfig
    drive: DriveTrace
    controller: Trace
    frames_by_type: Counter[str]
    service_rejected: dict[str, int]
    service_transitions: list[dict[str, str]]
    """The service's state changes: old, new, reason, detail (and the law update count k)."""
    wall_s: float
    extra: dict[str, Any] = field(default_factory=dict)


def transitions(loop: ControlLoop) -> list[dict[str, str]]:
    """The loop's state changes, JSON-ready."""
    return [
        {"old": t.old.name, "new": t.new.name, "reason": t.reason.name, "detail": t.detail}
        for t in loop.state_machine.transitions
    ]


def quiet_logger() -> logging.Logger:
    """The in-process service's logger: its events end up in metrics.json, not on the terminal."""
    log = logging.getLogger("robot_hil.service")
    log.propagate = False
    if not log.handlers:
        log.addHandler(logging.NullHandler())
    return log


def progress_bar(total: int, enabled: bool) -> tuple[Callable[[int], None], Callable[[], None]]:
    """A tqdm bar over ``total`` cycles (updated every PROGRESS_CYCLES; off when stderr is no terminal), and its close."""
    if not enabled:
        return (lambda k: None), (lambda: None)
    from tqdm import tqdm

    bar = tqdm(total=total, unit="cycle", unit_scale=True, mininterval=0.5, desc="HIL", leave=False, disable=None)

    def update(k: int) -> None:
        if k % PROGRESS_CYCLES == 0:
            bar.update(k + 1 - bar.n)

    return update, bar.close


def serve_pending(loop: ControlLoop) -> None:
    """Handle every frame queued on ``loop``'s bus and run its timers when due, without waiting.

    One pass of ``ControlLoop.run`` with nothing left to wait for: the one-thread lockstep rig
    calls it where the drive would wait for the answer to its feedback.
    """
    bus, step = loop.bus, loop.step
    while (msg := bus.recv(0.0)) is not None:
        step(msg)
    step(None)


def run_virtual(cfg: RigConfig, out_dir: Path, progress: bool = False, service_thread: bool | None = None) -> RigResult:
    """Both sides in this process on a private virtual bus.

    ``service_thread``: run the service's ``ControlLoop.run`` in a thread of its own (default: in
    real time only). In lockstep the two sides strictly take turns, so by default they share this
    thread: after publishing its feedback the drive runs ``serve_pending`` (the loop's ``handle``
    and ``poll`` on every queued frame, answering the encoder frame) and then reads the answer
    from its queue; the same frames through the same code, without two thread hand-offs per cycle.

    The service sees every frame the drive sends, so its frame log (``ControlLoop(frame_log=)``,
    frames received and sent) is the log of every frame on this two-party bus; a third bus to
    listen would add one copy of every frame to the virtual bus's fan-out.
    """
    if service_thread is None:
        service_thread = cfg.clock != "lockstep"
    out_dir.mkdir(parents=True, exist_ok=True)
    channel = f"robot-hil-{os.getpid()}-{next(_virtual_channels)}"
    sc = cfg.scenario
    protocol = CanProtocol()
    config = ServiceConfig.from_dict(service_config_dict(cfg))
    service_bus = can.Bus(interface="virtual", channel=channel)
    drive_bus = can.Bus(interface="virtual", channel=channel)
    # ``loop`` is bound below, before the drive runs and the clock calls ``serve``.
    clock = cfg.make_clock() if service_thread else LockstepClock(cfg.lockstep_wait_s, serve=lambda: serve_pending(loop))
    pair = make_emulated_pair(cfg.drive_profile, cfg.drive, protocol)
    drive = DriveEmulator(cfg.fmu_path, sc.plant, sc.initial_state, drive_bus, clock, cfg.drive, protocol, pair)
    # Lockstep: the service's timers (feedback timeout, heartbeat) run on simulated time, so that a
    # stall of this machine cannot change the run; real time: the wall clock, as on a robot.
    service_clock = (lambda: drive.sim_time_s) if cfg.clock == "lockstep" else time.monotonic
    recorder = FrameRecorder(out_dir / FRAME_LOG, protocol)
    controller = RecordingController(sc.make_controller(), sc.control_period_s)
    loop = ControlLoop(
        config,
        service_bus,
        controller,
        sc.make_reference(),
        protocol=protocol,
        frame_log=recorder,
        clock=service_clock,
        logger=quiet_logger(),
    )
    stop = threading.Event()
    service = threading.Thread(target=loop.run, args=(stop,), name="controller-service", daemon=True)
    tick, close_bar = progress_bar(cfg.n_cycles, progress)
    affinity = os.sched_getaffinity(0)
    # The loop makes no reference cycles, but the controller's records (NamedTuples, which the
    # cyclic collector never untracks) grow by three per cycle, and each full collection re-scans
    # them all: about 8 % of a 100 s run at 1 kHz. So no cyclic collection while it runs.
    collecting = gc.isenabled()
    gc.disable()
    try:
        wall0 = time.perf_counter()
        if service_thread:
            # Both threads on one core (the service thread inherits this thread's affinity): under
            # the GIL they alternate anyway, and a same-core hand-off avoids a cross-core wake-up
            # per frame (on a 2-core VM: 2.6x -> 6.9x real time at 1 kHz in lockstep).
            os.sched_setaffinity(0, {min(affinity)})
            service.start()
        else:
            # The drives' bring-up (which may wait for answers, e.g. SDO) and the first heartbeat,
            # while this thread's drive answers.
            def bring_up() -> None:
                loop.start()
                loop.poll()

            starting = threading.Thread(target=bring_up, name="bring-up", daemon=True)
            starting.start()
        drive.wait_for_controller(CONTROLLER_WAIT_S)
        if not service_thread:
            starting.join()
        trace = drive.run(cfg.n_cycles, on_cycle=tick)
        if not service_thread:
            serve_pending(loop)  # the last cycle's status frame
            loop.shutdown()
        wall = time.perf_counter() - wall0
    finally:
        stop.set()
        close_bar()
        if service.is_alive():
            service.join()
        os.sched_setaffinity(0, affinity)
        if collecting:
            gc.enable()
        recorder.close()
        drive_bus.shutdown()
        service_bus.shutdown()
    return RigResult(cfg, trace, controller.trace(), recorder.by_type, loop.rejected(), transitions(loop), wall)


def python_command(module: str, *args: str) -> list[str]:
    """``python -m module args``, with this interpreter (PATH is not carried into the VM)."""
    return [sys.executable, "-m", module, *args]


def write_run_files(cfg: RigConfig, out_dir: Path) -> tuple[Path, Path]:
    """Write the scenario (JSON) and the generated service config (TOML) into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    scenario_path = out_dir / "scenario.json"
    scenario_path.write_text(json.dumps(cfg.scenario.to_dict(), indent=2) + "\n")
    service_path = out_dir / "service.toml"
    service_path.write_text(to_toml(service_config_dict(cfg)))
    return scenario_path, service_path


def one_core(cfg: RigConfig) -> Callable[[], None] | None:
    """For ``subprocess.Popen(preexec_fn=)``: in lockstep, both sides of the loop on one core.

    The lockstep drive and the service strictly alternate, so they never need two cores, and a
    same-core hand-off saves the cross-core wake-up of every frame. None in real time.
    """
    if cfg.clock != "lockstep":
        return None
    cpu = min(os.sched_getaffinity(0))
    return lambda: os.sched_setaffinity(0, {cpu})


def drive_command(cfg: RigConfig, scenario_path: Path, trace_path: Path, progress: bool = False) -> list[str]:
    """The ``robot-hil drive`` command line of ``cfg``'s drive side."""
    d = cfg.drive
    args = [
        "drive",
        "--scenario",
        str(scenario_path),
        "--interface",
        cfg.interface,
        "--channel",
        str(cfg.channel),
        "--clock",
        cfg.clock,
        "--lockstep-wait-s",
        repr(cfg.lockstep_wait_s),
        "--fmu",
        str(cfg.fmu_path),
        "--trace",
        str(trace_path),
        "--cmd-timeout-s",
        repr(d.cmd_timeout_s),
        "--tau-limit-Nm",
        repr(d.tau_limit_Nm),
        "--pose-every",
        str(d.pose_every_n_cycles),
        "--encoder-cpr",
        str(d.encoder_cpr),
        "--speed-noise-std-radps",
        repr(d.speed_noise_std_radps),
        "--loss",
        repr(d.loss_probability),
        "--delay-periods",
        str(d.delay_periods),
        "--seed",
        str(d.seed),
        "--drive-profile",
        cfg.drive_profile,
    ]
    if not progress:
        args.append("--no-progress")
    return python_command("robot_hil.cli", *args)


def open_listener(interface: str, channel: str) -> can.BusABC:
    """A bus that only listens (the frame log), with a large kernel receive buffer on SocketCAN."""
    bus = can.Bus(interface=interface, channel=channel)
    sock = getattr(bus, "socket", None)
    if isinstance(sock, socket.socket):
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    return bus


def stop_process(proc: subprocess.Popen[bytes], timeout_s: float = 20.0) -> int:
    """SIGTERM ``proc`` and wait for it (SIGKILL after ``timeout_s``); its exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return int(proc.returncode)


class ProcessRig:
    """The two processes of a multi-process run, and this process's listener writing the frame log.

    ``with ProcessRig(cfg, out_dir) as rig:`` starts ``controller-service run`` and then
    ``robot-hil drive`` (which waits for the service's first heartbeat); ``pump`` records frames
    while they run; leaving the block stops whatever still runs (SIGTERM) and closes the log.
    """

    def __init__(self, cfg: RigConfig, out_dir: Path, progress: bool = False) -> None:
        self.cfg = cfg
        self.out_dir = out_dir
        self.scenario_path, self.service_path = write_run_files(cfg, out_dir)
        self.trace_path = out_dir / "drive.npz"
        self.progress = progress
        self.service: subprocess.Popen[bytes]
        self.drive: subprocess.Popen[bytes]

    def __enter__(self) -> ProcessRig:
        self.listener = open_listener(self.cfg.interface, str(self.cfg.channel))
        self.recorder = FrameRecorder(self.out_dir / FRAME_LOG, CanProtocol())
        self._service_log = open(self.out_dir / "service.log", "wb")
        self.service = subprocess.Popen(
            python_command("controller_service.cli", "run", "--config", str(self.service_path)),
            stdout=self._service_log,
            stderr=subprocess.STDOUT,
            preexec_fn=one_core(self.cfg),
        )
        try:
            self.drive = subprocess.Popen(
                drive_command(self.cfg, self.scenario_path, self.trace_path, self.progress), preexec_fn=one_core(self.cfg)
            )
        except BaseException:
            self.__exit__()
            raise
        return self

    def pump(self, until: Callable[[can.Message], bool] | None = None, timeout_s: float = math.inf) -> bool:
        """Record frames until ``until(frame)`` holds (True), or until a process that was running
        when ``pump`` was called exits or ``timeout_s`` passes (False)."""
        running = [p for p in (self.drive, self.service) if p.poll() is None]
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self.listener.recv(0.05)
            if msg is not None:
                self.recorder(msg)
                if until is not None and until(msg):
                    return True
            elif any(p.poll() is not None for p in running):
                return False
        return False

    def __exit__(self, *exc: object) -> None:
        try:
            for proc in (getattr(self, "drive", None), self.service):
                if proc is not None:
                    stop_process(proc)
            self.recorder.drain(self.listener, 0.2)
        finally:
            self.recorder.close()
            self.listener.shutdown()
            self._service_log.close()


def run_processes(cfg: RigConfig, out_dir: Path, progress: bool = False) -> RigResult:
    """Each side its own OS process on ``cfg.interface``/``cfg.channel``; this process logs the bus.

    The drive runs the scenario to its end; then the service gets SIGTERM (it commands zero
    torque and exits 0). The controller's trace comes from ``replay_controller`` on the log.
    """
    with ProcessRig(cfg, out_dir, progress) as rig:
        wall0 = time.perf_counter()
        rig.pump()
        wall = time.perf_counter() - wall0
        if rig.service.poll() is not None:
            raise RuntimeError(f"controller-service exited early with {rig.service.returncode} (see {out_dir / 'service.log'})")
        drive_rc = rig.drive.wait()
        service_rc = stop_process(rig.service)
    if drive_rc != 0:
        raise RuntimeError(f"robot-hil drive exited with {drive_rc}")
    if service_rc != 0:
        raise RuntimeError(f"controller-service exited with {service_rc} (see {out_dir / 'service.log'})")
    config = ServiceConfig.from_toml(rig.service_path)
    replayed, loop, mismatch = replay_controller(can.LogReader(str(out_dir / FRAME_LOG)), config, cfg.scenario)
    return RigResult(
        cfg,
        DriveTrace.load(rig.trace_path),
        replayed,
        rig.recorder.by_type,
        loop.rejected(),
        transitions(loop),
        wall,
        extra={"replay_max_torque_mismatch_Nm": mismatch, "service_exit_code": service_rc},
    )


def replay_controller(
    frames: Iterable[can.Message], config: ServiceConfig, scenario: Scenario
) -> tuple[Trace, ControlLoop, float]:
    """Feed the logged frames the service received to a second ControlLoop with the same config.

    The loop's clock is the frames' timestamps; ``ControlLoop.step`` runs its timers when due before
    and after each frame, as in ``ControlLoop.run``. Returns the controller's trace, the replay loop (its counters) and the
    largest difference [N.m] between a torque frame of the replay and the logged torque frame in
    the same position (0 when the replay is the service's own computation).
    """
    protocol = CanProtocol(**({} if config.protocol.base_id is None else {"base_id": config.protocol.base_id}))
    own_ids = {protocol.frame_id(TorqueCommand), protocol.frame_id(ControllerHeartbeat)}
    logged_rx, replayed_rx = protocol.receiver(), protocol.receiver()
    logged: list[TorqueCommand] = []
    replayed: list[TorqueCommand] = []

    def torques(msg: can.Message, receiver: FrameReceiver, into: list[TorqueCommand]) -> None:
        decoded = receiver.decode(msg)
        if decoded is not None and isinstance(decoded.value, TorqueCommand):
            into.append(decoded.value)

    controller = RecordingController(scenario.make_controller(), scenario.control_period_s)
    now = [0.0]
    channel = f"robot-hil-replay-{os.getpid()}-{next(_virtual_channels)}"
    sink = can.Bus(interface="virtual", channel=channel)
    tap = can.Bus(interface="virtual", channel=channel)
    try:
        loop = ControlLoop(
            config, sink, controller, scenario.make_reference(), protocol=protocol, clock=lambda: now[0], logger=quiet_logger()
        )
        for msg in frames:
            if msg.arbitration_id in own_ids and not msg.is_error_frame:
                torques(msg, logged_rx, logged)
                continue
            now[0] = msg.timestamp
            loop.step(None)
            loop.step(msg)
            while (sent := tap.recv(0.0)) is not None:
                torques(sent, replayed_rx, replayed)
    finally:
        tap.shutdown()
        sink.shutdown()
    mismatch = max(
        (max(abs(a.tau_right_Nm - b.tau_right_Nm), abs(a.tau_left_Nm - b.tau_left_Nm)) for a, b in zip(replayed, logged)),
        default=0.0,
    )
    return controller.trace(), loop, mismatch


def run_rig(cfg: RigConfig, out_dir: Path, progress: bool = False) -> RigResult:
    """Run ``cfg`` in the arrangement its interface calls for."""
    return (run_virtual if cfg.interface == "virtual" else run_processes)(cfg, out_dir, progress)
