"""The controller's internal signals of a multi-process run, from its frame log.

The signals (errors, eta, d_hat, phi_hat) never go on the bus, so the logged frames that the
service received are fed to a second ``ControlLoop`` with the same configuration: the same code on
the same frames, checked by comparing its torques with the torque frames the service sent.
"""

from __future__ import annotations

from collections.abc import Iterable

import can

from can_protocol import CanProtocol, ControllerHeartbeat, FrameReceiver, TorqueCommand
from controller_service.service.config import ServiceConfig
from controller_service.service.loop import ControlLoop
from robot_hil.in_process import private_channel, service_logger
from robot_hil.recorder import recording
from robot_sim.scenario import Scenario
from robot_sim.simulation import Trace


def replay_controller(
    frames: Iterable[can.Message], config: ServiceConfig, scenario: Scenario
) -> tuple[Trace, ControlLoop, float]:
    """Feed the logged frames the service received to a second ControlLoop with the same config.

    The loop's clock is the frames' timestamps; ``ControlLoop.step`` runs its timers when due
    before and after each frame, as in ``ControlLoop.run``. Returns the controller's trace, the
    replay loop (its counters) and the largest difference [N.m] between a torque frame of the
    replay and the logged torque frame in the same position (0 when the replay is the service's
    own computation).
    """
    protocol = CanProtocol() if config.protocol.base_id is None else CanProtocol(base_id=config.protocol.base_id)
    own_ids = {protocol.frame_id(TorqueCommand), protocol.frame_id(ControllerHeartbeat)}
    logged_rx, replayed_rx = protocol.receiver(), protocol.receiver()
    logged: list[TorqueCommand] = []
    replayed: list[TorqueCommand] = []

    def torques(msg: can.Message, receiver: FrameReceiver, into: list[TorqueCommand]) -> None:
        decoded = receiver.decode(msg)
        if decoded is not None and isinstance(decoded.value, TorqueCommand):
            into.append(decoded.value)

    controller, reference = recording(scenario.make_controller(), scenario.make_reference())
    now = [0.0]
    channel = private_channel("robot-hil-replay")
    sink = can.Bus(interface="virtual", channel=channel)
    tap = can.Bus(interface="virtual", channel=channel)
    try:
        loop = ControlLoop(config, sink, controller, reference, protocol=protocol, clock=lambda: now[0], logger=service_logger())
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
