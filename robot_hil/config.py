"""One HIL run's configuration, and the controller service configuration generated from it."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tomli_w

from controller_service.service.config import ODOMETRY_OFFSETS
from robot_hil.clocks import Clock, make_clock
from robot_hil.drive_emulator import DriveConfig
from robot_hil.emulated_drives import DRIVE_PROFILES, service_drive_table
from robot_sim.scenario import Scenario

IN_PROCESS_INTERFACES = ("inprocess", "virtual")
"""python-can interfaces on which both sides run in this process (any other: one OS process each):
``inprocess`` (robot_hil.inprocess_bus, the default) and python-can's ``virtual``."""


@dataclass(frozen=True)
class RigConfig:
    """One HIL run: scenario, drive behaviour, clock, bus and the FMU."""

    scenario: Scenario
    fmu_path: Path
    drive: DriveConfig
    clock: str = "lockstep"
    """"lockstep" or "realtime" (robot_hil.clocks)."""
    lockstep_wait_s: float = 1.0
    """Lockstep: wall time [s] the drive waits for the answer to a feedback frame."""
    interface: str = "inprocess"
    """python-can interface; an IN_PROCESS_INTERFACES one runs both sides in this process."""
    drive_profile: str = "native"
    """The protocol the drives speak and the service talks: "native", "odrive" or "cia402"."""
    channel: str | None = None
    """python-can channel (e.g. "vcan0"); None in process (a private channel is made)."""
    feedback_timeout_s: float | None = None
    """The service's stale-feedback timeout [s]; None: 5 s in lockstep, else max(5 T, 0.05 s).
    In lockstep in one process the service's timers run on the drive's simulated time; as
    separate processes they run on the wall clock, where a lockstep cycle may take any time (a
    loaded machine, a VM), hence the long default."""

    odometry_offset: str = "fitted"
    """The service's ``pose.odometry_offset``: "fitted" (d fitted to the pose frames and the wheels
    between frames) or "d_hat" (the law's estimate; docs/deployment.md)."""

    plant_thread: bool = False
    """Lockstep in one process: the plant FMU steps on a thread of its own (``robot_hil.plant_thread``),
    which another core runs while this one waits. Off by default: it keeps a core busy during the
    run, which a machine running many rigs at once (a sweep) does not have to spare."""

    def __post_init__(self) -> None:
        if self.clock not in ("lockstep", "realtime"):
            raise ValueError(f"clock = {self.clock!r} is out of range (allowed: 'lockstep', 'realtime')")
        if self.drive.control_period_s != self.scenario.control_period_s:
            raise ValueError(
                f"drive.control_period_s = {self.drive.control_period_s!r} differs from the scenario's "
                f"control_period_s = {self.scenario.control_period_s!r}"
            )
        if self.odometry_offset not in ODOMETRY_OFFSETS:
            allowed = ", ".join(repr(o) for o in ODOMETRY_OFFSETS)
            raise ValueError(f"odometry_offset = {self.odometry_offset!r} is out of range (allowed: {allowed})")
        if self.drive_profile not in DRIVE_PROFILES:
            raise ValueError(f"drive_profile = {self.drive_profile!r} is out of range (allowed: {', '.join(DRIVE_PROFILES)})")
        if self.plant_thread and not self.plant_thread_allowed:
            raise ValueError(
                f"plant_thread = True needs clock = 'lockstep' on an in-process interface "
                f"(got clock = {self.clock!r}, interface = {self.interface!r})"
            )
        if not self.in_process and not self.channel:
            raise ValueError(f"channel = {self.channel!r}: a channel is needed for interface {self.interface!r}")

    @property
    def plant_thread_allowed(self) -> bool:
        """The plant may step on a thread of its own: lockstep with both sides in this process."""
        return self.clock == "lockstep" and self.in_process

    @property
    def in_process(self) -> bool:
        """Both sides in this process (an in-process bus), else one OS process each."""
        return self.interface in IN_PROCESS_INTERFACES

    @property
    def n_cycles(self) -> int:
        return round(self.scenario.duration_s / self.scenario.control_period_s)

    def make_clock(self) -> Clock:
        return make_clock(self.clock, self.lockstep_wait_s)


def service_config_dict(cfg: RigConfig) -> dict[str, Any]:
    """The service configuration (TOML document as a dict) that runs ``cfg.scenario``'s controller."""
    sc = cfg.scenario
    T = sc.control_period_s
    x0, y0, th0 = sc.reference_pose0 if sc.reference_pose0 is not None else (0.0, 0.0, 0.0)
    timeout = cfg.feedback_timeout_s
    if timeout is None:
        timeout = 5.0 if cfg.clock == "lockstep" else max(5.0 * T, 0.05)
    doc: dict[str, Any] = {
        "controller": {"kind": sc.controller, **sc.resolved_controller_config().to_dict()},
        "control": {
            "period_s": T,
            "check_period": cfg.clock == "realtime",
            "reference": sc.reference,
            "reference_d_m": sc.plant.d_m if sc.reference_d_m is None else sc.reference_d_m,
            "reference_x0_m": x0,
            "reference_y0_m": y0,
            "reference_theta0_rad": th0,
        },
        "pose": {
            "source": "frames",
            "max_propagation_s": max(0.1, 5.0 * cfg.drive.pose_every_n_cycles * T),
            "odometry_offset": cfg.odometry_offset,
        },
        # Lockstep: frames wait for a slow simulator (or VM) by design, their age bounded by the timeout;
        # real time: the service default (20 ms), at least two periods.
        "safety": {
            "feedback_timeout_s": max(timeout, T),
            "max_feedback_age_s": max(timeout, T) if cfg.clock == "lockstep" else max(0.02, 2.0 * T),
        },
        "logging": {"level": "warning", "status_interval_s": 0.0},
        "drive": service_drive_table(cfg.drive_profile, cfg.drive, cfg.clock),
    }
    if not cfg.in_process:
        doc["bus"] = {"interface": cfg.interface, "channel": cfg.channel}
    return doc


def service_toml(cfg: RigConfig) -> str:
    """``service_config_dict(cfg)`` as a TOML document (``controller-service run --config``)."""
    return tomli_w.dumps(service_config_dict(cfg))
