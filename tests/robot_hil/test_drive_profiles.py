"""Each drive profile closed over the virtual bus (one process, lockstep) against the plant FMU:
the same scenario converges like the in-process simulation, the log replays to the service's own
torques, and the log reads back with the profile's tool (cantools + the ODrive DBC; canopen).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import replace
from pathlib import Path

import can
import pytest

from controller_service.service.config import ServiceConfig
from controller_service.service.drives import odrive_can as od
from robot_hil.canopen_log import read_log
from robot_hil.cli import main as cli_main
from robot_hil.config import RigConfig, service_config_dict
from robot_hil.drive_options import default_drive_config
from robot_hil.frame_log import FRAME_LOG
from robot_hil.in_process import run_in_process
from robot_hil.replay import replay_controller
from robot_hil.result import RigResult
from robot_sim.metrics import posture_error_norm, tracking_metrics
from robot_sim.scenario import scenario_preset
from robot_sim.simulation import simulate

SCENARIO = replace(scenario_preset("slow-circle"), duration_s=6.0, control_period_s=0.01)
PROFILES = ("native", "odrive", "cia402")
BRING_UP_CYCLES = {"native": 0, "odrive": 1, "cia402": 3}
"""Cycles before the first law update: ODrive's first heartbeat, CiA 402's 0x06 -> 0x07 -> 0x0F."""


def profile_rig(fmu_path: Path, profile: str) -> RigConfig:
    return RigConfig(SCENARIO, fmu_path, default_drive_config(SCENARIO), drive_profile=profile)


@pytest.fixture(scope="module")
def runs(fmu_path: Path, tmp_path_factory: pytest.TempPathFactory):
    """``runs(profile)``: the run of that profile (once per module) and its output directory."""
    done: dict[str, tuple[RigResult, Path]] = {}

    def run(profile: str) -> tuple[RigResult, Path]:
        if profile not in done:
            out = tmp_path_factory.mktemp(f"hil-{profile}")
            done[profile] = run_in_process(profile_rig(fmu_path, profile), out), out
        return done[profile]

    return run


@pytest.mark.parametrize("profile", PROFILES)
def test_every_profile_converges_like_the_simulation(runs, profile: str) -> None:
    result, _ = runs(profile)
    e = posture_error_norm(result.controller.load())
    assert e[-1] < 0.35 * e[0]
    n = round(SCENARIO.duration_s / SCENARIO.control_period_s)
    assert len(result.controller) == n - BRING_UP_CYCLES[profile]
    hil = tracking_metrics(result.controller)["iae_posture"]
    sim = tracking_metrics(simulate(SCENARIO))["iae_posture"]
    assert hil == pytest.approx(sim, rel=0.10)
    assert [t["new"] for t in result.service_transitions] == ["RUNNING", "SAFE_STOP"]
    assert result.service_rejected == {} and dict(result.drive.rejected) == {}


@pytest.mark.parametrize("profile", PROFILES)
def test_the_log_replays_to_the_services_own_torques(runs, profile: str) -> None:
    result, out = runs(profile)
    config = ServiceConfig.from_dict(service_config_dict(result.config))
    replayed, loop, mismatch = replay_controller(can.LogReader(str(out / FRAME_LOG)), config, SCENARIO)
    assert mismatch == 0.0
    assert len(replayed) == len(result.controller) and loop.rejected() == {}


def test_an_odrive_log_decodes_with_cantools_and_the_dbc(runs, cantools_decode) -> None:
    result, out = runs("odrive")
    dbc = Path(od.__file__).with_name("odrive_cansimple.dbc")
    lines = cantools_decode(out / FRAME_LOG, dbc)
    names = Counter(line.split("::")[1].split("(")[0].strip() for line in lines if "::" in line)
    n = len(result.drive.rows)
    assert names["Axis0_Get_Encoder_Estimates"] == names["Axis1_Get_Encoder_Estimates"] == n
    assert names["Axis0_Set_Input_Torque"] == names["Axis1_Set_Input_Torque"] >= n
    assert names["Axis0_Set_Axis_State"] == 2 and names["Axis0_Set_Controller_Mode"] == 1  # closed loop, then idle at shutdown
    assert names["Axis0_Heartbeat"] >= round(SCENARIO.duration_s / 0.1)
    assert any("Axis_State: CLOSED_LOOP_CONTROL" in line for line in lines)


def test_a_cia402_log_reads_as_canopen(runs, capsys: pytest.CaptureFixture[str]) -> None:
    result, out = runs("cia402")
    assert cli_main(["canopen-log", str(out / FRAME_LOG)]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert any("EMCY" not in line and "RPDO1 node 2: Controlword=15, Target torque=" in line for line in printed)
    frames = list(read_log(can.LogReader(str(out / FRAME_LOG))))
    services = Counter(f.service for f in frames)
    n = len(result.drive.rows)
    assert services["SYNC"] == n and services["TPDO1"] == services["TPDO2"] == 2 * n
    assert services["RPDO1"] >= 2 * n and services["SDO request"] == services["SDO response"] > 20
    assert services["not CANopen"] == 0
    assert [f.content for f in frames if f.service == "NMT"] == ["PRE-OPERATIONAL", "OPERATIONAL"] * 2
    enabled = [f for f in frames if f.service == "TPDO1" and "Statusword=551" in f.content]  # 0x0227
    assert len(enabled) >= 2 * (n - 3)


@pytest.mark.parametrize(
    ("profile", "detail"),
    [
        ("native", "drive FAULT flags=OVERCURRENT"),
        ("odrive", "axis error 0x1000 (CURRENT_LIMIT_VIOLATION)"),
        ("cia402", "EMCY 0x2310"),
    ],
)
def test_a_drive_fault_is_a_safe_stop_with_the_drives_reason(fmu_path: Path, tmp_path: Path, profile: str, detail: str) -> None:
    """Fault injection at 2 s: the drives report over-current in their protocol; the service stops
    (DRIVE_FAULT, the protocol's reason in the detail), commands zero torque and stays stopped
    (a fault the drive does not clear is not re-armed)."""
    cfg = replace(profile_rig(fmu_path, profile), drive=default_drive_config(SCENARIO, fault_at_s=2.0))
    result = run_in_process(cfg, tmp_path)
    stops = [t for t in result.service_transitions if t["new"] == "SAFE_STOP"]
    assert stops[0]["reason"] == "DRIVE_FAULT" and detail in stops[0]["detail"]
    assert [t["new"] for t in result.service_transitions] == ["RUNNING", "SAFE_STOP", "SAFE_STOP"]  # then the shutdown
    t = result.drive.column("t_s")
    applied = result.drive.rows[:, [12, 13]]
    # The faulted drive applies nothing from then on; a healthy one of the pair until the service's zero.
    assert not applied[t >= 2.0 + SCENARIO.control_period_s].any()
    commanded = result.drive.rows[:, [10, 11]]
    assert not commanded[t >= 2.1].any()  # and the service commands zero from the next sets on
