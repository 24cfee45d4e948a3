"""The drive options are declared once: every DriveConfig field survives the CLI and the two-process argv."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import replace
from pathlib import Path

import pytest

from robot_hil.cli import build_parser
from robot_hil.config import RigConfig
from robot_hil.drive_emulator import DriveConfig
from robot_hil.drive_options import DRIVE_OPTIONS, FROM_SCENARIO, check_declared, default_drive_config, drive_config_from_args
from robot_hil.processes import drive_command
from robot_sim.scenario import scenario_preset

SCENARIO = replace(scenario_preset("slow-circle"), duration_s=1.0, control_period_s=0.01)


def every_field_changed() -> DriveConfig:
    """A DriveConfig whose every optional field differs from its default (and from the rig's default)."""
    base = default_drive_config(SCENARIO)
    changed = {}
    for f in dataclasses.fields(DriveConfig):
        if f.name in FROM_SCENARIO:
            continue
        value = getattr(base, f.name)
        if isinstance(value, int):
            changed[f.name] = value + 5 if f.name != "encoder_cpr" else 4096
        elif f.name == "loss_probability":
            changed[f.name] = 0.125
        else:
            changed[f.name] = 0.7 if math.isinf(value) else value * 3.0 + 0.1
    drive = replace(base, **changed)
    assert all(getattr(drive, name) != getattr(base, name) for name in changed)
    return drive


def test_every_drive_config_field_is_declared() -> None:
    check_declared()
    fields = {f.name for f in dataclasses.fields(DriveConfig)}
    assert {o.field for o in DRIVE_OPTIONS} == fields - FROM_SCENARIO


def test_every_drive_config_field_survives_the_two_process_path(fmu_path: Path, tmp_path: Path) -> None:
    drive = every_field_changed()
    cfg = RigConfig(SCENARIO, fmu_path, drive, interface="socketcan", channel="vcan0")
    argv = drive_command(cfg, tmp_path / "scenario.json", tmp_path / "drive.npz")
    args = build_parser().parse_args(argv[argv.index("drive") :])
    assert drive_config_from_args(args, SCENARIO) == drive


def test_unset_flags_take_the_rig_defaults() -> None:
    args = build_parser().parse_args(["drive", "--scenario", "s.json", "-i", "socketcan", "-c", "vcan0", "--trace", "t.npz"])
    assert drive_config_from_args(args, SCENARIO) == default_drive_config(SCENARIO)


@pytest.mark.parametrize(("flag", "field"), [("--loss", "loss_probability"), ("--pose-every", "pose_every_n_cycles")])
def test_short_spellings_still_work(flag: str, field: str) -> None:
    args = build_parser().parse_args(["run", flag, "0" if field == "loss_probability" else "3"])
    drive = drive_config_from_args(args, SCENARIO)
    assert getattr(drive, field) == (0.0 if field == "loss_probability" else 3)


@pytest.mark.parametrize(("rate_hz", "every"), [(1000.0, 10), (100.0, 1), (50.0, 1), (400.0, 4)])
def test_the_default_pose_rate_is_the_protocols_100_hz(rate_hz: float, every: int) -> None:
    scenario = replace(SCENARIO, control_period_s=1.0 / rate_hz)
    assert default_drive_config(scenario).pose_every_n_cycles == every
