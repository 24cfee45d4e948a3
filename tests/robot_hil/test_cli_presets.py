"""``robot-hil run --controller-preset NAME``: the adaptive law's gains from a named preset."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from controller_service.law.presets import CONTROLLER_PRESETS
from robot_hil.cli import build_parser, scenario_from_args
from robot_hil.cli import main as robot_hil


def test_robot_hil_run_takes_a_preset_then_the_controller_params() -> None:
    args = build_parser().parse_args(["run", "--controller-preset", "tuned", "--controller-param", "gains.k4=7"])
    law = scenario_from_args(args).controller_config
    tuned = CONTROLLER_PRESETS["tuned"]
    assert law.gains.k4 == 7.0 and law.gains.k1 == tuned.gains.k1 and law.robust == tuned.robust  # type: ignore[union-attr]
    bad = build_parser().parse_args(["run", "--controller", "fierro-lewis", "--controller-preset", "tuned"])
    with pytest.raises(ValueError, match="--controller-preset"):
        scenario_from_args(bad)


@pytest.mark.parametrize("pose_every", [1, 10], ids=["pose-1kHz", "pose-100Hz"])
@pytest.mark.parametrize(
    "plant",
    [
        [],  # the paper's plant: the printed gains take 26.6 s here
        ["m_kg=26", "I_kgm2=3.5", "d_m=0.325", "coulomb_Nm=0.2", "viscous_Nms=0.002"],  # a corner of the swept range
    ],
    ids=["paper-plant", "heavy-high-friction"],
)
def test_the_hil_confirms_the_tuned_preset(fmu_path: Path, tmp_path: Path, plant: list[str], pose_every: int) -> None:
    """The FMU as the drives and the service over CAN (frame quantization), 1 kHz, lockstep, a pose frame
    every cycle or at the drive's default 100 Hz with the service's odometry between. At 100 Hz the
    heavy corner (d = 0.325 m, d_hat 0.2 m) settles because the odometry fits d: placed with d_hat, M is
    off by up to 1 cm between frames and the run ends at a posture error of 0.0147."""
    args = ["run", "--controller-preset", "tuned", "--duration-s", "4", "--pose-every", str(pose_every)]
    args += ["--fmu", str(fmu_path), "--out", str(tmp_path)]
    for assignment in plant:
        args += ["--plant", assignment]
    assert robot_hil([*args, "--no-plots", "--no-progress"]) == 0
    tracking = json.loads((tmp_path / "metrics.json").read_text())["tracking"]
    assert tracking["posture_settling_s"] is not None and tracking["posture_settling_s"] <= 2.5
    assert max(tracking["peak_tau_right_Nm"], tracking["peak_tau_left_Nm"]) <= 5.0
