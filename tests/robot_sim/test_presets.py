"""The ``tuned`` preset on the paper's circle, and ``robot-sim paper --controller-preset``."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

from controller_service.law.presets import CONTROLLER_PRESETS
from robot_sim.cli import main as robot_sim
from robot_sim.metrics import tracking_metrics
from robot_sim.scenario import scenario_preset
from robot_sim.simulation import simulate


def test_the_tuned_preset_settles_the_paper_circle_within_2_5_s() -> None:
    """On the paper's own plant (the one where the printed gains take 26.6 s)."""
    base = scenario_preset("paper-circle")
    law = CONTROLLER_PRESETS["tuned"]
    m = tracking_metrics(simulate(replace(base, controller_config=law, duration_s=5.0)))
    assert m["posture_settling_s"] is not None and m["posture_settling_s"] <= 2.5
    assert max(m["peak_tau_right_Nm"], m["peak_tau_left_Nm"]) <= 5.0


def test_robot_sim_paper_takes_a_preset(tmp_path: Path) -> None:
    out = tmp_path / "paper"
    assert robot_sim(["paper", "--out", str(out), "--duration-s", "3.0", "--controller-preset", "tuned", "--no-sweep"]) == 0
    report = json.loads((out / "metrics.json").read_text())
    assert report["assumptions"]["reading"]["controller_preset"] == "tuned"
    assert report["assumptions"]["robust_bound_N"] == [
        CONTROLLER_PRESETS["tuned"].robust.N_force_N,
        CONTROLLER_PRESETS["tuned"].robust.N_moment_Nm,
    ]
    assert report["controllers"]["adaptive"]["metrics"]["posture_settling_s"] <= 2.5
