"""Named controller presets: the service config, ``robot-hil run`` and ``robot-sim paper`` accept them by name."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from controller_service.law.presets import CONTROLLER_PRESETS, controller_preset
from controller_service.service.config import ConfigError, ServiceConfig
from robot_hil.cli import build_parser, scenario_from_args
from robot_sim.cli import main as robot_sim
from robot_sim.metrics import tracking_metrics
from robot_sim.scenario import scenario_preset
from robot_sim.simulation import simulate


def test_the_presets_are_the_same_law_with_positive_gains() -> None:
    assert CONTROLLER_PRESETS["paper"].gains.k1 == 2.0 and CONTROLLER_PRESETS["paper"].robust.N_force_N == 0.0
    tuned = controller_preset("tuned")
    assert all(getattr(tuned.gains, k) > 0 for k in ("k1", "k2", "k3", "k4", "a"))
    assert tuned.d_hat0_m == 0.2 and tuned.phi_hat0 == (0.8, 1.5, 0.3)  # the paper's initial estimates
    with pytest.raises(ValueError, match="allowed"):
        controller_preset("fastest")


def test_the_service_config_takes_a_preset_and_overrides_on_top() -> None:
    config = ServiceConfig.from_dict({"controller": {"preset": "tuned"}})
    assert config.controller == CONTROLLER_PRESETS["tuned"]
    config = ServiceConfig.from_dict({"controller": {"preset": "tuned", "tau_max_Nm": 5.0, "gains": {"k1": 3.0}}})
    assert config.controller.tau_max_Nm == 5.0  # type: ignore[union-attr]
    assert config.controller.gains.k1 == 3.0  # type: ignore[union-attr]
    assert config.controller.gains.k3 == CONTROLLER_PRESETS["tuned"].gains.k3  # type: ignore[union-attr]


@pytest.mark.parametrize(
    ("table", "key"),
    [
        ({"preset": "fastest"}, "controller.preset"),
        ({"kind": "fierro-lewis", "preset": "tuned"}, "controller.preset"),
        ({"preset": "tuned", "gains": {"k1": -1.0}}, "controller.gains.k1"),
    ],
)
def test_a_bad_preset_entry_names_its_key(table: dict[str, object], key: str) -> None:
    with pytest.raises(ConfigError) as info:
        ServiceConfig.from_dict({"controller": table})
    assert info.value.key == key


def test_robot_hil_run_takes_a_preset_then_the_controller_params() -> None:
    args = build_parser().parse_args(["run", "--controller-preset", "tuned", "--controller-param", "gains.k4=7"])
    law = scenario_from_args(args).controller_config
    tuned = CONTROLLER_PRESETS["tuned"]
    assert law.gains.k4 == 7.0 and law.gains.k1 == tuned.gains.k1 and law.robust == tuned.robust  # type: ignore[union-attr]
    bad = build_parser().parse_args(["run", "--controller", "fierro-lewis", "--controller-preset", "tuned"])
    with pytest.raises(ValueError, match="--controller-preset"):
        scenario_from_args(bad)


def test_the_tuned_preset_settles_the_paper_circle_within_2_5_s() -> None:
    """On the paper's own plant (the one where the printed gains take 26.6 s)."""
    base = scenario_preset("paper-circle")
    law = CONTROLLER_PRESETS["tuned"]
    from dataclasses import replace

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
