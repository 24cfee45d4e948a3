"""HIL over SocketCAN: drive emulator (the plant FMU) and controller service as two OS processes on vcan0.

Lockstep clock and a short slow-circle run at 100 Hz, so nothing depends on how fast the machine
(or the VM, where Python runs about 18x slower) is; no wall-clock assertions.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import can
import pytest

from can_protocol import CanProtocol, EncoderFeedback, TorqueCommand
from robot_hil.config import RigConfig
from robot_hil.drive_options import default_drive_config
from robot_hil.frame_log import FRAME_LOG
from robot_hil.processes import run_processes
from robot_hil.result import RigResult
from robot_sim.metrics import posture_error_norm, tracking_metrics
from robot_sim.scenario import scenario_preset
from robot_sim.simulation import simulate

SCENARIO = replace(scenario_preset("slow-circle"), duration_s=6.0, control_period_s=0.01)


def socketcan_rig(fmu_path: Path, channel: str, **drive: object) -> RigConfig:
    """Lockstep over SocketCAN with generous wall-time margins (a slow VM must not trip a timeout)."""
    return RigConfig(
        SCENARIO,
        fmu_path,
        default_drive_config(SCENARIO, **drive),
        clock="lockstep",
        lockstep_wait_s=5.0,
        interface="socketcan",
        channel=channel,
        # The service's timers run on its wall clock: an emulated guest on a loaded host stalls for
        # seconds (4 s seen at a host load of 20), which must not end the run in FEEDBACK_TIMEOUT.
        feedback_timeout_s=30.0,
    )


@pytest.fixture(scope="module")
def clean_run(fmu_path: Path, vcan_channel: str, tmp_path_factory: pytest.TempPathFactory) -> tuple[RigResult, Path]:
    out = tmp_path_factory.mktemp("hil-vcan")
    return run_processes(socketcan_rig(fmu_path, vcan_channel), out), out


def test_closed_loop_converges(clean_run) -> None:
    result, _ = clean_run
    e = posture_error_norm(result.controller.load())
    assert len(result.drive.rows) == round(SCENARIO.duration_s / SCENARIO.control_period_s)
    assert len(result.controller) == len(result.drive.rows)  # one law update per cycle
    assert e[-1] < 0.35 * e[0]
    assert result.drive.frames_received["TorqueCommand"] == result.drive.frames_sent["EncoderFeedback"]


def test_iae_within_ten_percent_of_the_in_process_simulation(clean_run) -> None:
    result, _ = clean_run
    # The replayed controller is the service's own computation: its torques equal the logged frames.
    assert result.extra["replay_max_torque_mismatch_Nm"] == 0.0
    hil = tracking_metrics(result.controller)["iae_posture"]
    # Lockstep applies each answer over [t_k, t_k + T] like the simulation's zero-order hold, so the
    # only difference is the protocol's quantization (no sample of delay to model).
    sim = tracking_metrics(simulate(SCENARIO))["iae_posture"]
    assert hil == pytest.approx(sim, rel=0.10)


def test_sigterm_to_the_service_puts_a_zero_torque_frame_on_the_bus(clean_run) -> None:
    result, out = clean_run
    protocol = CanProtocol()
    receiver = protocol.receiver()
    frames = can.LogReader(str(out / FRAME_LOG))
    values = [d.value for f in frames if (d := receiver.decode(f)) is not None and d.value is not None]
    last_feedback = max(i for i, v in enumerate(values) if isinstance(v, EncoderFeedback))
    torques = [v for v in values[last_feedback + 1 :] if isinstance(v, TorqueCommand)]
    # The answer to the last feedback, then the shutdown's zero torque (the rig stops the service with SIGTERM).
    assert torques[-1] == TorqueCommand(0.0, 0.0)
    assert any(t != TorqueCommand(0.0, 0.0) for t in torques[:-1])
    assert result.extra["service_exit_code"] == 0


def test_every_frame_is_in_the_log(clean_run) -> None:
    result, _ = clean_run
    for kind in ("EncoderFeedback", "PoseMeasurement", "DriveStatus"):
        assert result.frames_by_type[kind] == result.drive.frames_sent[kind]
    assert result.frames_by_type["TorqueCommand"] == result.drive.frames_sent["EncoderFeedback"] + 1
    assert result.service_rejected == {} and dict(result.drive.rejected) == {}


def test_five_percent_frame_loss_still_converges(fmu_path: Path, vcan_channel: str, tmp_path: Path) -> None:
    result = run_processes(socketcan_rig(fmu_path, vcan_channel, loss_probability=0.05, seed=1), tmp_path)
    assert sum(result.drive.frames_lost.values()) > 0
    e = posture_error_norm(result.controller.load())
    assert e[-1] < 0.5 * e[0]
    during = [t for t in result.service_transitions if t["reason"] != "OPERATOR"]
    assert during[-1]["new"] == "RUNNING"
    assert {t["reason"] for t in during if t["new"] == "SAFE_STOP"} <= {"DRIVE_FAULT"}


ROBOT_HIL = str(Path(sys.executable).with_name("robot-hil"))


def _group(pgid: int) -> list[str]:
    """The processes of process group ``pgid``."""
    return subprocess.run(["pgrep", "-g", str(pgid)], capture_output=True, text=True).stdout.split()


def test_ctrl_c_stops_both_processes_with_zero_torque_and_leaves_no_partial_output(
    fmu_path: Path, vcan_channel: str, tmp_path: Path, open_bus
) -> None:
    """``robot-hil run`` over vcan0, two processes, interrupted while it runs by SIGINT to the rig
    alone (a terminal's Ctrl-C signals the whole group, whose members each stop on SIGINT too: the
    rig's own part is that it stops both). Both sides stop, the service's last torque frame is zero,
    the rig exits 130 without a traceback and removes the partial outputs. About 50 s in the VM
    (mostly three interpreters starting); the group's Ctrl-C passed the same test (2026-12-25)."""
    out = tmp_path / "out"
    argv = [ROBOT_HIL, "run", "-i", "socketcan", "-c", vcan_channel, "--preset", "slow-circle", "--control-rate-hz", "100"]
    argv += ["--duration-s", "3600", "--lockstep-wait-s", "5", "--no-plots", "--no-progress", "--fmu", str(fmu_path)]
    torque_id = CanProtocol().frame_id(TorqueCommand)
    listener = open_bus(vcan_channel, can_filters=[{"can_id": torque_id, "can_mask": 0x7FF, "extended": False}])
    receiver = CanProtocol().receiver()
    torques: list[TorqueCommand] = []

    def listen(timeout_s: float) -> bool:
        msg = listener.recv(timeout_s)
        if msg is not None and (decoded := receiver.decode(msg)) is not None and decoded.value is not None:
            torques.append(decoded.value)
        return msg is not None

    stderr_path = tmp_path / "stderr.txt"  # a file, not a pipe: nothing the processes write can block them
    with stderr_path.open("w") as stderr:
        rig = subprocess.Popen([*argv, "--out", str(out)], stderr=stderr, start_new_session=True)
    try:
        deadline = time.monotonic() + 120.0  # the VM starts three interpreters slowly
        while not listen(1.0):  # until the service answers the drive: the run is under way
            assert rig.poll() is None and time.monotonic() < deadline, "the run never started"
        rig.send_signal(signal.SIGINT)
        deadline = time.monotonic() + 60.0
        while rig.poll() is None and time.monotonic() < deadline:  # read on, so no torque frame is dropped
            listen(0.1)
        while listen(0.2):
            pass
        assert rig.poll() is not None, "the rig did not stop within 60 s of SIGINT"
    finally:
        if rig.poll() is None:
            os.killpg(rig.pid, signal.SIGKILL)
            rig.wait()
    err = stderr_path.read_text()
    assert rig.returncode == 130, err
    assert "interrupted (SIGINT)" in err and "Traceback" not in err, err
    assert list(out.iterdir()) == []
    assert _group(rig.pid) == []  # neither the service nor the drive is left behind
    assert torques and torques[-1] == TorqueCommand(0.0, 0.0)
