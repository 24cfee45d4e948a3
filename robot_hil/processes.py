"""The HIL as separate OS processes on a real bus (``socketcan`` on ``vcan0``, any python-can interface).

``controller-service run --config <generated toml>`` and ``robot-hil drive`` share nothing but
CAN frames; this process only listens and writes the frame log. On SocketCAN its listening
socket gets an 8 MiB receive buffer, so a slow frame log cannot drop frames under a run's burst.
The controller's trace comes from replaying the log (``robot_hil.replay``).
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import can

from can_protocol import CanProtocol
from controller_service.service.config import ServiceConfig
from robot_hil.config import RigConfig, service_toml
from robot_hil.drive_emulator import DriveTrace
from robot_hil.drive_options import drive_argv
from robot_hil.frame_log import FRAME_LOG, FrameRecorder
from robot_hil.replay import replay_controller
from robot_hil.result import CONTROLLER_TRACE, DRIVE_TRACE, RigResult, transitions
from robot_sim.simulation import TRACE_COLUMNS as CONTROLLER_COLUMNS
from robot_sim.table import NpyRowWriter

SERVICE_LOG = "service.log"


def python_command(module: str, *args: str) -> list[str]:
    """``python -m module args``, with this interpreter (PATH is not carried into the VM)."""
    return [sys.executable, "-m", module, *args]


def write_run_files(cfg: RigConfig, out_dir: Path) -> tuple[Path, Path]:
    """Write the scenario (JSON) and the generated service config (TOML) into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    scenario_path = out_dir / "scenario.json"
    scenario_path.write_text(json.dumps(cfg.scenario.to_dict(), indent=2) + "\n")
    service_path = out_dir / "service.toml"
    service_path.write_text(service_toml(cfg))
    return scenario_path, service_path


def one_core() -> Callable[[], None]:
    """For ``subprocess.Popen(preexec_fn=)``: the child on this process's first allowed core.

    The lockstep drive and the service strictly alternate, so they never need two cores, and a
    same-core hand-off saves the cross-core wake-up of every frame (on a 2-core VM: 2.6x -> 6.9x
    real time at 1 kHz). The child's affinity only; this process's is left alone.
    """
    cpu = min(os.sched_getaffinity(0))
    return lambda: os.sched_setaffinity(0, {cpu})


def drive_command(cfg: RigConfig, scenario_path: Path, trace_path: Path, progress: bool = False) -> list[str]:
    """The ``robot-hil drive`` command line of ``cfg``'s drive side: every drive option (``drive_argv``)."""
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
        *drive_argv(cfg.drive),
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


POLL_S = 0.05
"""How often ``ProcessRig.pump`` looks whether a process exited [s]."""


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
    ``same_core``: both children on one core (``one_core``; what ``robot-hil run`` does in lockstep).
    """

    def __init__(self, cfg: RigConfig, out_dir: Path, progress: bool = False, same_core: bool = False) -> None:
        self.cfg = cfg
        self.out_dir = out_dir
        self.scenario_path, self.service_path = write_run_files(cfg, out_dir)
        self.trace_path = out_dir / DRIVE_TRACE
        self.progress = progress
        self._preexec = one_core() if same_core else None
        self.service: subprocess.Popen[bytes]
        self.drive: subprocess.Popen[bytes]

    def __enter__(self) -> ProcessRig:
        self.listener = open_listener(self.cfg.interface, str(self.cfg.channel))
        self.recorder = FrameRecorder(self.out_dir / FRAME_LOG, CanProtocol(), channel=str(self.cfg.channel))
        self._service_log = open(self.out_dir / SERVICE_LOG, "wb")
        self.service = subprocess.Popen(
            python_command("controller_service.cli", "run", "--config", str(self.service_path)),
            stdout=self._service_log,
            stderr=subprocess.STDOUT,
            preexec_fn=self._preexec,
        )
        try:
            self.drive = subprocess.Popen(
                drive_command(self.cfg, self.scenario_path, self.trace_path, self.progress), preexec_fn=self._preexec
            )
        except BaseException:
            self.__exit__()
            raise
        return self

    def pump(
        self,
        until: Callable[[can.Message], bool] | None = None,
        timeout_s: float = math.inf,
        stop: threading.Event | None = None,
    ) -> bool:
        """Record frames until ``until(frame)`` holds (True), or until a process that was running
        when ``pump`` was called exits, ``timeout_s`` passes or ``stop`` is set (False)."""
        running = [p for p in (self.drive, self.service) if p.poll() is None]
        deadline = time.monotonic() + timeout_s
        next_poll_s = 0.0
        while (now := time.monotonic()) < deadline:
            # Looked at every POLL_S whatever the traffic: a service that keeps sending (CiA 402
            # heartbeats every 10 ms) must not hide that the drive has exited.
            if now >= next_poll_s:
                if any(p.poll() is not None for p in running) or (stop is not None and stop.is_set()):
                    return False
                next_poll_s = now + POLL_S
            msg = self.listener.recv(POLL_S)
            if msg is not None:
                self.recorder(msg)
                if until is not None and until(msg):
                    return True
        return False

    def __exit__(self, *exc: object) -> None:
        try:
            for proc in (getattr(self, "drive", None), self.service):
                if proc is not None:
                    stop_process(proc)
            self.recorder.drain(self.listener, 0.2)
        finally:
            self.recorder.stop()
            self.listener.shutdown()
            self._service_log.close()


def run_processes(
    cfg: RigConfig, out_dir: Path, progress: bool = False, same_core: bool = False, stop: threading.Event | None = None
) -> RigResult:
    """Each side its own OS process on ``cfg.interface``/``cfg.channel``; this process logs the bus.

    The drive runs the scenario to its end; then the service gets SIGTERM (it commands zero
    torque and exits 0). The controller's trace comes from ``replay_controller`` on the log.
    ``stop`` set (SIGINT): both processes are stopped (SIGTERM) and KeyboardInterrupt is raised.
    """
    with ProcessRig(cfg, out_dir, progress, same_core) as rig:
        wall0 = time.perf_counter()
        rig.pump(stop=stop)
        wall = time.perf_counter() - wall0
        interrupted = stop is not None and stop.is_set()
        if not interrupted and rig.service.poll() is not None:
            raise RuntimeError(f"controller-service exited early with {rig.service.returncode} (see {out_dir / SERVICE_LOG})")
        drive_rc = 0 if interrupted else rig.drive.wait()
        service_rc = stop_process(rig.service)
    if interrupted:
        raise KeyboardInterrupt("stopped")
    if drive_rc != 0:
        raise RuntimeError(f"robot-hil drive exited with {drive_rc}")
    if service_rc != 0:
        raise RuntimeError(f"controller-service exited with {service_rc} (see {out_dir / SERVICE_LOG})")
    config = ServiceConfig.from_toml(rig.service_path)
    replayed, loop, mismatch = replay_controller(
        can.LogReader(str(out_dir / FRAME_LOG)),
        config,
        cfg.scenario,
        NpyRowWriter(out_dir / CONTROLLER_TRACE, CONTROLLER_COLUMNS),
    )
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
