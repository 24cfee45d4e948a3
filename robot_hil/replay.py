"""The controller's internal signals of a multi-process run, from its frame log.

The signals (errors, eta, d_hat, phi_hat) never go on the bus, so the logged frames that the
service received are fed to a second ``ControlLoop`` with the same configuration: the same code on
the same frames, checked by comparing its torques with the torque frames the service sent.
"""

from __future__ import annotations

from collections.abc import Iterable

import can

from can_protocol import CanProtocol, ControllerHeartbeat
from controller_service.service.config import ServiceConfig
from controller_service.service.loop import ControlLoop
from robot_hil.in_process import private_channel, service_logger
from robot_hil.recorder import recording
from robot_sim.scenario import Scenario
from robot_sim.simulation import TraceTable
from robot_sim.table import RowWriter


def replay_controller(
    frames: Iterable[can.Message], config: ServiceConfig, scenario: Scenario, rows: RowWriter | None = None
) -> tuple[TraceTable, ControlLoop, float]:
    """Feed the logged frames the service received to a second ControlLoop with the same config.

    The loop's clock is the frames' timestamps; ``ControlLoop.step`` runs its timers when due
    before and after each frame, as in ``ControlLoop.run``. Returns the controller's trace, the
    replay loop (its counters) and the largest difference [N.m] between a torque frame of the
    replay and the logged torque frame in the same position (0 when the replay is the service's
    own computation). ``rows``: where the trace's rows go (default: in memory).
    """
    protocol = CanProtocol() if config.protocol.base_id is None else CanProtocol(base_id=config.protocol.base_id)
    logged: list[float] = []
    replayed: list[float] = []
    frames = list(frames)
    own_heartbeat = protocol.frame_id(ControllerHeartbeat)

    controller, reference = recording(scenario.make_controller(), scenario.make_reference(), rows)
    now = [0.0]
    channel = private_channel("robot-hil-replay")
    sink = can.Bus(interface="inprocess", channel=channel)
    tap = can.Bus(interface="inprocess", channel=channel)
    try:
        loop = ControlLoop(
            config,
            sink,
            controller,
            reference,
            protocol=protocol,
            clock=lambda: now[0],
            wall_clock=lambda: now[0],
            logger=service_logger(),
        )
        drives = loop.drives
        now[0] = frames[0].timestamp if frames else 0.0
        for started in loop.replay_start(frames):
            replayed.extend(drives.torque_values(started) or ())
        for msg in frames:
            if drives.is_own(msg) or msg.arbitration_id == own_heartbeat:
                logged.extend(drives.torque_values(msg) or ())
                continue
            now[0] = msg.timestamp
            loop.step(None)
            loop.step(msg)
            while (sent := tap.recv(0.0)) is not None:
                replayed.extend(drives.torque_values(sent) or ())
    finally:
        tap.shutdown()
        sink.shutdown()
    mismatch = max((abs(a - b) for a, b in zip(replayed, logged)), default=0.0)
    return controller.trace(), loop, mismatch
