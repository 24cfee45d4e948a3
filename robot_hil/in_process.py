"""Both sides of the HIL in this process: the drive emulator and the service's ``ControlLoop`` on a private bus.

The drive emulator runs in the calling thread; the service's loop in lockstep takes its turns in
the same thread (``serve_pending``), in real time in a thread of its own.

python-can's virtual bus trap: a receiver queue with ``rx_queue_size`` set makes ``send()``
block (or drop the newest frame) once it is full. Both buses here are unbounded (python-can's
default) and each side drains its own queue every cycle: in lockstep at most one cycle of frames
is in flight, so no side can stall the other or lose a frame.

Nothing here touches process-wide state (cyclic GC, CPU affinity, logging configuration): the
``robot-hil`` entry point sets what it wants around the call (``robot_hil.cli``).
"""

from __future__ import annotations

import itertools
import logging
import os
import threading
import time
from pathlib import Path

import can

from can_protocol import CanProtocol
from controller_service.service.config import ServiceConfig
from controller_service.service.loop import ControlLoop
from robot_hil.clocks import LockstepClock
from robot_hil.config import RigConfig, service_config_dict
from robot_hil.drive_emulator import CONTROLLER_WAIT_S, TRACE_COLUMNS, DriveEmulator
from robot_hil.emulated_drives import make_emulated_pair
from robot_hil.frame_log import FRAME_LOG, FrameRecorder
from robot_hil.progress import progress_bar
from robot_hil.recorder import recording
from robot_hil.result import CONTROLLER_TRACE, DRIVE_TRACE, RigResult, transitions
from robot_sim.simulation import TRACE_COLUMNS as CONTROLLER_COLUMNS
from robot_sim.table import NpyRowWriter

_channels = itertools.count()


def private_channel(prefix: str = "robot-hil") -> str:
    """A channel name no other bus in this process uses."""
    return f"{prefix}-{os.getpid()}-{next(_channels)}"


def service_logger() -> logging.Logger:
    """The in-process service's logger, switched off: its state changes end up in metrics.json.

    A logger of its own, outside ``logging``'s registry: no handler of the process sees it, and
    nothing is configured on the process's loggers.
    """
    log = logging.Logger("robot_hil.service")
    log.disabled = True
    return log


def serve_pending(loop: ControlLoop) -> None:
    """Handle every frame queued on ``loop``'s bus and run its timers when due, without waiting.

    One pass of ``ControlLoop.run`` with nothing left to wait for: the one-thread lockstep rig
    calls it where the drive would wait for the answer to its feedback.
    """
    bus, step = loop.bus, loop.step
    while (msg := bus.recv(0.0)) is not None:
        step(msg)
    step(None)


def run_in_process(
    cfg: RigConfig,
    out_dir: Path,
    progress: bool = False,
    service_thread: bool | None = None,
    stop: threading.Event | None = None,
) -> RigResult:
    """Both sides in this process on a private channel of ``cfg.interface``.

    ``service_thread``: run the service's ``ControlLoop.run`` in a thread of its own (default: in
    real time only). In lockstep the two sides strictly take turns, so by default they share this
    thread: after publishing its feedback the drive runs ``serve_pending`` (the loop's ``handle``
    and ``poll`` on every queued frame, answering the encoder frame) and then reads the answer
    from its queue; the same frames through the same code, without two thread hand-offs per cycle.

    The service sees every frame the drive sends, so its frame log (``ControlLoop(frame_log=)``,
    frames received and sent) is the log of every frame on this two-party bus; a third bus to
    listen would add one copy of every frame to the bus's fan-out.

    Both traces stream to ``out_dir`` (``DRIVE_TRACE``, ``CONTROLLER_TRACE``) as the run goes.
    ``stop``: once set, the drive ends the run at its next cycle (the result holds the cycles run).
    """
    if service_thread is None:
        service_thread = cfg.clock != "lockstep"
    out_dir.mkdir(parents=True, exist_ok=True)
    channel = private_channel()
    sc = cfg.scenario
    protocol = CanProtocol()
    config = ServiceConfig.from_dict(service_config_dict(cfg))
    service_bus = can.Bus(interface=cfg.interface, channel=channel)
    drive_bus = can.Bus(interface=cfg.interface, channel=channel)
    try:  # the buses are shut down whatever fails before the run
        # ``loop`` is bound below, before the drive runs and the clock calls ``serve``.
        clock = cfg.make_clock() if service_thread else LockstepClock(cfg.lockstep_wait_s, serve=lambda: serve_pending(loop))
        pair = make_emulated_pair(cfg.drive_profile, cfg.drive, protocol, cfg.clock)
        drive = DriveEmulator(
            cfg.fmu_path, sc.plant, sc.initial_state, drive_bus, clock, cfg.drive, protocol, pair, plant_thread=cfg.plant_thread
        )
        # Lockstep: the service's timers (feedback timeout, heartbeat) run on simulated time, so that a
        # stall of this machine cannot change the run; real time: the wall clock, as on a robot.
        service_clock = drive.sim_time_s if cfg.clock == "lockstep" else time.monotonic
        frames = FrameRecorder(out_dir / FRAME_LOG, protocol, channel=cfg.interface)
        controller, reference = recording(
            sc.make_controller(), sc.make_reference(), NpyRowWriter(out_dir / CONTROLLER_TRACE, CONTROLLER_COLUMNS)
        )
        loop = ControlLoop(
            config,
            service_bus,
            controller,
            reference,
            protocol=protocol,
            frame_log=frames,
            clock=service_clock,
            logger=service_logger(),
        )
    except BaseException:
        drive_bus.shutdown()
        service_bus.shutdown()
        raise
    stop_service = threading.Event()
    service = threading.Thread(target=loop.run, args=(stop_service,), name="controller-service", daemon=True)
    tick, close_bar = progress_bar(cfg.n_cycles, progress)
    try:
        wall0 = time.perf_counter()
        if service_thread:
            service.start()
        else:
            # The drives' bring-up (which may wait for answers, e.g. SDO) and the first heartbeat,
            # in a thread while this one's drive answers.
            def bring_up() -> None:
                loop.start()
                loop.poll()

            starting = threading.Thread(target=bring_up, name="bring-up", daemon=True)
            starting.start()
        drive.wait_for_controller(CONTROLLER_WAIT_S)
        if not service_thread:
            starting.join()

        def while_stepping() -> None:  # what the run records, written while the plant steps
            controller.flush()
            frames.flush_pending()

        # Only where this thread is the service's too: with the service in a thread of its own the
        # recorder and the frame log are that thread's, and flushing them here would race its writes.
        trace = drive.run(
            cfg.n_cycles,
            stop=stop,
            on_cycle=tick,
            rows=NpyRowWriter(out_dir / DRIVE_TRACE, TRACE_COLUMNS),
            while_stepping=None if service_thread else while_stepping,
        )
        if not service_thread:
            serve_pending(loop)  # the last cycle's status frame
            loop.shutdown()
        wall = time.perf_counter() - wall0
    finally:
        stop_service.set()
        close_bar()
        if service.is_alive():
            service.join()
        frames.stop()
        drive_bus.shutdown()
        service_bus.shutdown()
    return RigResult(cfg, trace, controller.trace(), frames.by_type, loop.rejected(), transitions(loop), wall)
