"""``robot-hil run --controller-preset NAME``: the adaptive law's gains from a named preset."""

from __future__ import annotations

import pytest

from controller_service.law.presets import CONTROLLER_PRESETS
from robot_hil.cli import build_parser, scenario_from_args


def test_robot_hil_run_takes_a_preset_then_the_controller_params() -> None:
    args = build_parser().parse_args(["run", "--controller-preset", "tuned", "--controller-param", "gains.k4=7"])
    law = scenario_from_args(args).controller_config
    tuned = CONTROLLER_PRESETS["tuned"]
    assert law.gains.k4 == 7.0 and law.gains.k1 == tuned.gains.k1 and law.robust == tuned.robust  # type: ignore[union-attr]
    bad = build_parser().parse_args(["run", "--controller", "fierro-lewis", "--controller-preset", "tuned"])
    with pytest.raises(ValueError, match="--controller-preset"):
        scenario_from_args(bad)
