"""HIL faults over SocketCAN, each side its own process: a dead controller, a stopped drive.

Lockstep drive on vcan0; the checks count control periods and frames, never wall time.
"""

from __future__ import annotations

import signal
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import can
import numpy as np

from can_protocol import (
    CanProtocol,
    ControllerHeartbeat,
    ControllerState,
    DriveFault,
    DriveState,
    DriveStatus,
    StopReason,
    TorqueCommand,
)
from robot_hil.config import RigConfig
from robot_hil.drive_emulator import DriveTrace
from robot_hil.drive_options import default_drive_config
from robot_hil.processes import ProcessRig, stop_process
from robot_sim.scenario import scenario_preset

# Long enough that the drive is still running when the test acts; the test ends it.
SCENARIO = replace(scenario_preset("slow-circle"), duration_s=600.0, control_period_s=0.01)
RUNNING_COMMANDS = 50
"""Torque frames to see before the fault (the loop is RUNNING by then)."""
STEP_TIMEOUT_S = 120.0
"""Upper bound of each wait; only reached when the test fails."""


def fault_rig(fmu_path: Path, channel: str, lockstep_wait_s: float) -> RigConfig:
    return RigConfig(
        SCENARIO,
        fmu_path,
        # A watchdog of 2 periods (not the real drives' 0.1 s) so that a kill shows within three.
        default_drive_config(SCENARIO, cmd_timeout_s=2 * SCENARIO.control_period_s),
        clock="lockstep",
        lockstep_wait_s=lockstep_wait_s,
        interface="socketcan",
        channel=channel,
        feedback_timeout_s=1.0,
    )


def decoded(kind: type, predicate: Callable[[object], bool] = lambda v: True) -> Callable[[can.Message], bool]:
    """A ``ProcessRig.pump`` condition: a valid frame of ``kind`` whose value satisfies ``predicate``."""
    receiver = CanProtocol().receiver()

    def check(msg: can.Message) -> bool:
        d = receiver.decode(msg)
        return d is not None and isinstance(d.value, kind) and predicate(d.value)

    return check


def counted(kind: type, n: int) -> Callable[[can.Message], bool]:
    seen = [0]
    is_kind = decoded(kind)

    def check(msg: can.Message) -> bool:
        seen[0] += is_kind(msg)
        return seen[0] >= n

    return check


def test_killing_the_controller_zeroes_torque_within_three_periods(fmu_path: Path, vcan_channel: str, tmp_path: Path) -> None:
    cfg = fault_rig(fmu_path, vcan_channel, lockstep_wait_s=0.5)
    with ProcessRig(cfg, tmp_path) as rig:
        assert rig.pump(counted(TorqueCommand, RUNNING_COMMANDS), STEP_TIMEOUT_S), "the loop did not start"
        rig.service.send_signal(signal.SIGKILL)
        rig.service.wait()
        timed_out = DriveStatus(DriveState.FAULT, DriveFault.CMD_TIMEOUT)
        assert rig.pump(decoded(DriveStatus, timed_out.__eq__), STEP_TIMEOUT_S), "no CMD_TIMEOUT status on the bus"
        assert stop_process(rig.drive) == 0
    trace = DriveTrace.load(rig.trace_path)
    answered = np.flatnonzero(np.isfinite(trace.column("latency_s")))
    last = int(answered[-1])  # the cycle of the last command the drive received
    assert last >= RUNNING_COMMANDS - 1 and len(trace.rows) >= last + 4
    tau = trace.rows[:, [12, 13]]
    assert np.any(tau[last] != 0.0)
    # Held for at most 2 more periods (the 2-period watchdog), zero from the third period on.
    assert np.all(tau[last + 3 :] == 0.0)
    state = trace.column("state")[last + 3 :]
    assert np.all(state == DriveState.FAULT)
    assert np.all(trace.column("fault_flags").astype(int)[last + 3 :] & DriveFault.CMD_TIMEOUT)


def test_stopping_the_drive_puts_the_service_into_safe_stop(fmu_path: Path, vcan_channel: str, tmp_path: Path) -> None:
    cfg = fault_rig(fmu_path, vcan_channel, lockstep_wait_s=5.0)
    with ProcessRig(cfg, tmp_path) as rig:
        assert rig.pump(counted(TorqueCommand, RUNNING_COMMANDS), STEP_TIMEOUT_S), "the loop did not start"
        assert stop_process(rig.drive) == 0
        safe_stop = ControllerHeartbeat(ControllerState.SAFE_STOP, StopReason.FEEDBACK_TIMEOUT)
        assert rig.pump(decoded(ControllerHeartbeat, safe_stop.__eq__), STEP_TIMEOUT_S), "no SAFE_STOP heartbeat"
        # Right after entering SAFE_STOP the service commands zero torque (its last torque was not zero).
        zero = TorqueCommand(0.0, 0.0)
        assert rig.pump(decoded(TorqueCommand, zero.__eq__), STEP_TIMEOUT_S), "no zero torque after the stop"
        assert rig.service.poll() is None  # still running: the zero torque is the SAFE_STOP's, not a shutdown's
        assert stop_process(rig.service) == 0
    receiver = CanProtocol().receiver()
    torques = [
        d.value
        for f in can.LogReader(str(tmp_path / "frames.log"))
        if (d := receiver.decode(f)) is not None and isinstance(d.value, TorqueCommand)
    ]
    assert torques[-1] == TorqueCommand(0.0, 0.0)
    assert any(t != TorqueCommand(0.0, 0.0) for t in torques)
