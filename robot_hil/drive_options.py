"""The drive emulator's options, declared once: ``robot-hil`` flags and the two-process argv derive from here.

Every ``DriveConfig`` field but the control period (which comes from the scenario) is a flag
``--<field-with-dashes>`` of ``robot-hil run`` and ``robot-hil drive``, typed from the field's
annotation. ``drive_argv`` writes a ``DriveConfig`` back as those flags, so the multi-process
rig hands its drive process every field, and ``drive_config_from_args`` reads them: a field
added to ``DriveConfig`` without a declaration here fails ``check_declared`` (and the tests).
"""

from __future__ import annotations

import argparse
import dataclasses
import typing
from dataclasses import dataclass
from typing import Any

from controller_service.law.validation import ValidationError
from robot_hil.drive_emulator import DEFAULT_CMD_TIMEOUT_S, DriveConfig
from robot_sim.scenario import Scenario

FROM_SCENARIO = frozenset({"control_period_s"})
"""DriveConfig fields that the scenario sets, never a flag."""
POSE_RATE_HZ = 100.0
"""The default pose frame rate: the protocol's design (docs/can-protocol.md), odometry in between."""


@dataclass(frozen=True)
class DriveOption:
    """One DriveConfig field as a command-line option."""

    field: str
    help: str
    aliases: tuple[str, ...] = ()
    """Older, shorter spellings still accepted."""

    @property
    def flag(self) -> str:
        return "--" + self.field.replace("_", "-")

    @property
    def type(self) -> type[Any]:
        kind = typing.get_type_hints(DriveConfig)[self.field]
        if kind not in (int, float):
            raise TypeError(f"DriveConfig.{self.field}: type {kind!r} has no command-line form (allowed: int, float)")
        return typing.cast(type[Any], kind)


DRIVE_OPTIONS: tuple[DriveOption, ...] = (
    DriveOption("cmd_timeout_s", f"command watchdog [s] (default {DEFAULT_CMD_TIMEOUT_S:g}, as real drives set theirs)"),
    DriveOption("tau_max_Nm", "drive torque limit per wheel [N.m] (default inf: off)"),
    DriveOption(
        "pose_every_n_cycles",
        f"a pose frame every N cycles (default: {POSE_RATE_HZ:g} Hz, N = round(1 / ({POSE_RATE_HZ:g} Hz T)); 1: every cycle)",
        aliases=("--pose-every",),
    ),
    DriveOption("status_period_s", "a drive status frame at this period [s], and on every change (default 0.1)"),
    DriveOption("encoder_cpr", "encoder counts per wheel revolution (default 0: exact speeds)"),
    DriveOption("speed_noise_std_radps", "Gaussian noise on the measured wheel speeds [rad/s] (default 0)"),
    DriveOption("loss_probability", "probability that a frame to or from the drive is lost (default 0)", aliases=("--loss",)),
    DriveOption("delay_periods", "transport delay of the drive's frames [periods] (default 0)"),
    DriveOption("seed", "seed of noise and loss (default 0)"),
    DriveOption("fault_at_s", "inject a drive hardware fault (over-current) at this drive time [s] (default inf: never)"),
)


def check_declared() -> None:
    """Raise TypeError unless every DriveConfig field is a declared option or set by the scenario."""
    fields = {f.name for f in dataclasses.fields(DriveConfig)}
    declared = {o.field for o in DRIVE_OPTIONS}
    missing, unknown = fields - declared - FROM_SCENARIO, declared - fields
    if missing or unknown:
        raise TypeError(f"robot_hil.drive_options: undeclared DriveConfig fields {sorted(missing)}, unknown {sorted(unknown)}")


def default_drive_config(scenario: Scenario, **overrides: Any) -> DriveConfig:
    """Drive settings for ``scenario``: its control period, the real drives' watchdog
    (``DEFAULT_CMD_TIMEOUT_S``, DriveConfig's default), a pose frame at POSE_RATE_HZ (every cycle at
    that rate or slower), DriveConfig's defaults otherwise, then ``overrides`` (DriveConfig fields)."""
    T = scenario.control_period_s
    defaults = {"control_period_s": T, "pose_every_n_cycles": max(1, round(1.0 / (POSE_RATE_HZ * T)))}
    return DriveConfig(**{**defaults, **overrides})


def add_drive_options(group: argparse._ArgumentGroup | argparse.ArgumentParser) -> None:
    """One flag per DRIVE_OPTIONS entry; unset flags (None) leave the field to ``default_drive_config``."""
    for option in DRIVE_OPTIONS:
        group.add_argument(option.flag, *option.aliases, dest=option.field, type=option.type, help=option.help)


def drive_config_from_args(args: argparse.Namespace, scenario: Scenario) -> DriveConfig:
    """The DriveConfig of the parsed flags (``add_drive_options``) for ``scenario``; a refused value
    is a ValidationError naming its flag (``--loss-probability``), not the field."""
    given = {o.field: getattr(args, o.field) for o in DRIVE_OPTIONS if getattr(args, o.field) is not None}
    try:
        return default_drive_config(scenario, **given)
    except ValidationError as error:
        flags = {f"{DriveConfig.__name__}.{o.field}": o.flag for o in DRIVE_OPTIONS}
        if error.field not in flags:
            raise
        raise ValidationError(flags[error.field], error.value, error.allowed) from None


def drive_argv(drive: DriveConfig) -> list[str]:
    """Every declared field of ``drive`` as flags (repr of floats round-trips exactly)."""
    argv: list[str] = []
    for option in DRIVE_OPTIONS:
        value = getattr(drive, option.field)
        argv += [option.flag, repr(value) if isinstance(value, float) else str(value)]
    return argv


check_declared()
