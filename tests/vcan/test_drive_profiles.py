"""The ODrive and CiA 402 profiles over SocketCAN: the service and the emulated drives (the plant
FMU behind them) as two OS processes on vcan0, lockstep (the native profile: test_hil_closed_loop,
test_hil_faults).

Per profile: the closed loop converges with an IAE within 10 % of the in-process simulation at the
same rate and replays to the service's own torques; the candump log reads back with the profile's
tool (cantools + odrive_cansimple.dbc; canopen); killing the service leaves the drives at zero
torque within their watchdog (ODrive: ``watchdog_timeout``, counted in drive periods) or heartbeat
consumer time (CiA 402: 0x1016, wall time between the service's last heartbeat and the drive's
EMCY in the log's kernel timestamps); a drive fault (EMCY, axis error) is a SAFE_STOP (DRIVE_FAULT).
"""

from __future__ import annotations

import math
import signal
from collections import Counter
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from can_protocol import CanProtocol, ControllerHeartbeat, ControllerState, DriveState, StopReason
from controller_service.service.config import ServiceConfig
from controller_service.service.drives import odrive_can as od
from robot_hil.canopen_log import read_log
from robot_hil.config import RigConfig
from robot_hil.drive_emulator import DriveTrace
from robot_hil.drive_options import default_drive_config
from robot_hil.emulated_drives import CONSUMER_TIME_MIN_S
from robot_hil.frame_log import FRAME_LOG
from robot_hil.processes import SERVICE_LOG, ProcessRig, run_processes, stop_process
from robot_hil.result import RigResult
from robot_sim.metrics import posture_error_norm, tracking_metrics
from robot_sim.scenario import scenario_preset
from robot_sim.simulation import simulate

SCENARIO = replace(scenario_preset("slow-circle"), duration_s=6.0, control_period_s=0.01)
LONG = replace(SCENARIO, duration_s=600.0)
"""Long enough that the drive still runs when a fault test acts; the test ends it."""
PROFILES = ("odrive", "cia402")
RUNNING_COMMANDS = 50
STEP_TIMEOUT_S = 120.0
"""Upper bound of each wait; only reached when the test fails."""
KILL_WAIT_S = 0.5
"""Lockstep wait of the kill tests: each cycle without an answer lasts this long (wall time)."""


def rig(
    fmu_path: Path, channel: str, profile: str, scenario=SCENARIO, lockstep_wait_s: float = 5.0, **drive: object
) -> RigConfig:
    return RigConfig(
        scenario,
        fmu_path,
        default_drive_config(scenario, **drive),
        clock="lockstep",
        lockstep_wait_s=lockstep_wait_s,
        interface="socketcan",
        channel=channel,
        feedback_timeout_s=3.0,
        drive_profile=profile,
    )


@pytest.fixture(scope="module")
def runs(fmu_path: Path, vcan_channel: str, tmp_path_factory: pytest.TempPathFactory):
    done: dict[str, tuple[RigResult, Path]] = {}

    def run(profile: str) -> tuple[RigResult, Path]:
        if profile not in done:
            out = tmp_path_factory.mktemp(f"vcan-{profile}")
            done[profile] = run_processes(rig(fmu_path, vcan_channel, profile), out), out
        return done[profile]

    return run


@pytest.mark.parametrize("profile", PROFILES)
def test_closed_loop_converges_within_ten_percent_of_the_simulation(runs, profile: str) -> None:
    result, _ = runs(profile)
    n = round(SCENARIO.duration_s / SCENARIO.control_period_s)
    assert len(result.drive.rows) == n
    # Every cycle in which the drives applied torque but the first, whose status was still on the
    # wire: the bring-up cycles depend on when the drive process came up (the service repeats the
    # bring-up on the drives' first heartbeat), so they are counted from the drive's own trace.
    enabled = np.count_nonzero(result.drive.column("state") == DriveState.ENABLED)
    assert enabled >= n - 20
    assert len(result.controller) >= enabled - 1
    e = posture_error_norm(result.controller.load())
    assert e[-1] < 0.35 * e[0]
    assert result.extra["replay_max_torque_mismatch_Nm"] == 0.0
    hil = tracking_metrics(result.controller)["iae_posture"]
    sim = tracking_metrics(simulate(SCENARIO))["iae_posture"]
    assert hil == pytest.approx(sim, rel=0.10)
    assert result.service_rejected == {} and dict(result.drive.rejected) == {}


def dbc_names(log: Path, dbc: Path) -> Counter[str]:
    """The DBC message of every frame of the candump ``log``, read the way ``cantools decode`` reads
    one (``cantools.logreader``) and decoded with ``dbc`` (a frame that does not decode raises); every
    line must parse. In this process: the command itself is run on such a log in the host suite
    (tests/robot_hil/test_drive_profiles.py); in the emulated VM its per-line formatting took 46 s."""
    database = cantools.database.load_file(str(dbc))
    known = {m.frame_id for m in database.messages}
    names: Counter[str] = Counter()
    with log.open() as stream:
        for line, frame in cantools.logreader.Parser(stream).iterlines(keep_unknowns=True):
            assert frame is not None, f"cantools cannot parse {line!r}"
            if frame.frame_id in known:
                message = database.get_message_by_frame_id(frame.frame_id)
                message.decode(frame.data)
                names[message.name] += 1
    return names


def test_the_odrive_candump_log_decodes_with_cantools(runs) -> None:
    result, out = runs("odrive")
    names = dbc_names(out / FRAME_LOG, Path(od.__file__).with_name("odrive_cansimple.dbc"))
    n = len(result.drive.rows)
    assert names["Axis0_Get_Encoder_Estimates"] == names["Axis1_Get_Encoder_Estimates"] == n
    assert names["Axis0_Set_Input_Torque"] >= n and names["Axis1_Set_Input_Torque"] >= n
    assert names["Axis0_Heartbeat"] > 0 and names["Axis1_Set_Controller_Mode"] >= 1


def test_the_cia402_candump_log_reads_as_canopen(runs) -> None:
    result, out = runs("cia402")
    services = Counter(f.service for f in read_log(can.LogReader(str(out / FRAME_LOG))))
    n = len(result.drive.rows)
    assert services["SYNC"] == n and services["TPDO1"] == 2 * n and services["RPDO1"] >= 2 * n
    # Requests sent while the drive process was still booting time out (the service retries them,
    # ``boot_timeout_s``): each aborted transfer leaves its request and the abort unanswered.
    aborts = (out / SERVICE_LOG).read_text().count("Transfer aborted by client")
    assert services["SDO response"] > 20 and services["not CANopen"] == 0
    assert 0 <= services["SDO request"] - services["SDO response"] <= 2 * aborts


def service_sent(profile: str) -> Callable[[can.Message], bool]:
    """A torque frame of the service (ODrive Set_Input_Torque to node 0; CiA 402 RPDO1 of node 1)."""
    torque_id = od.frame_id(0, od.Cmd.SET_INPUT_TORQUE) if profile == "odrive" else 0x201
    return lambda msg: msg.arbitration_id == torque_id


def counted(condition: Callable[[can.Message], bool], n: int) -> Callable[[can.Message], bool]:
    seen = [0]

    def check(msg: can.Message) -> bool:
        seen[0] += condition(msg)
        return seen[0] >= n

    return check


def odrive_watchdog(msg: can.Message) -> bool:
    node, cmd = od.split_id(msg.arbitration_id)
    if cmd != od.Cmd.HEARTBEAT or node not in (0, 1) or len(msg.data) != 8:
        return False
    return bool(od.decode_heartbeat(msg.data).axis_error & od.ODriveError.WATCHDOG_TIMER_EXPIRED)


def cia402_heartbeat_lost(msg: can.Message) -> bool:
    return msg.arbitration_id in (0x081, 0x082) and bytes(msg.data[:2]) == (0x8130).to_bytes(2, "little")


@pytest.mark.parametrize("profile", PROFILES)
def test_killing_the_service_zeroes_the_drives_within_their_watchdog(
    fmu_path: Path, vcan_channel: str, tmp_path: Path, profile: str
) -> None:
    cfg = rig(fmu_path, vcan_channel, profile, LONG, lockstep_wait_s=KILL_WAIT_S)
    with ProcessRig(cfg, tmp_path) as hil:
        assert hil.pump(counted(service_sent(profile), RUNNING_COMMANDS), STEP_TIMEOUT_S), "the loop did not start"
        hil.service.send_signal(signal.SIGKILL)
        hil.service.wait()
        reported = odrive_watchdog if profile == "odrive" else cia402_heartbeat_lost
        assert hil.pump(reported, STEP_TIMEOUT_S), "the drives did not report their watchdog"
        # Two more drive cycles, so that the trace holds rows after the watchdog acted.
        feedback_id = od.frame_id(0, od.Cmd.GET_ENCODER_ESTIMATES) if profile == "odrive" else 0x181
        assert hil.pump(counted(lambda msg: msg.arbitration_id == feedback_id, 2), STEP_TIMEOUT_S)
        assert stop_process(hil.drive) == 0
    trace = DriveTrace.load(hil.trace_path)
    last = int(np.flatnonzero(np.isfinite(trace.column("latency_s")))[-1])  # the last cycle answered
    tau = trace.rows[:, [12, 13]]
    # The drives applied the service's torques before the kill (on a slow machine the consumer can
    # already have acted in the last answered cycle: its time is wall time).
    assert np.any(tau[: last + 1] != 0.0)
    if profile == "odrive":
        # watchdog_timeout counts drive time: the last torque held for at most that many more
        # periods, zero from the period after it ran out.
        zero_from = last + math.ceil(cfg.drive.cmd_timeout_s / cfg.drive.control_period_s - 1e-9) + 1
    else:
        # The heartbeat consumer runs on wall time; the first unanswered cycle lasts KILL_WAIT_S >
        # consumer time, so the torque is zero from the first cycle after the last answer.
        zero_from = last + 1
        frames = list(can.LogReader(str(tmp_path / FRAME_LOG)))
        beats = [f.timestamp for f in frames if f.arbitration_id == 0x77F]
        lost = min(f.timestamp for f in frames if cia402_heartbeat_lost(f))
        silence_s = lost - max(t for t in beats if t < lost)
        consumer_s = ServiceConfig.from_toml(hil.service_path).drive.cia402.consumer_time_s
        assert consumer_s == CONSUMER_TIME_MIN_S
        # Detected at the first cycle boundary after the consumer time ran out.
        assert consumer_s <= silence_s <= consumer_s + KILL_WAIT_S + 0.5
    assert len(trace.rows) > zero_from
    assert np.all(tau[zero_from:] == 0.0)
    flags = trace.column("fault_flags").astype(int)
    assert np.all(flags[zero_from:] & 1)  # CMD_TIMEOUT: the trace's name for any watchdog


@pytest.mark.parametrize("profile", PROFILES)
def test_a_drive_fault_puts_the_service_into_safe_stop(fmu_path: Path, vcan_channel: str, tmp_path: Path, profile: str) -> None:
    cfg = rig(fmu_path, vcan_channel, profile, LONG, fault_at_s=1.0)
    receiver = CanProtocol().receiver()
    stopped = ControllerHeartbeat(ControllerState.SAFE_STOP, StopReason.DRIVE_FAULT)

    def safe_stop(msg: can.Message) -> bool:
        d = receiver.decode(msg)
        return d is not None and d.value == stopped

    with ProcessRig(cfg, tmp_path) as hil:
        assert hil.pump(safe_stop, STEP_TIMEOUT_S), "no SAFE_STOP (DRIVE_FAULT) heartbeat"
        assert hil.service.poll() is None
        assert stop_process(hil.service) == 0
    log = (tmp_path / SERVICE_LOG).read_text()
    assert ("EMCY 0x2310" if profile == "cia402" else "CURRENT_LIMIT_VIOLATION") in log
