"""The RobotController slave class in process (no FMI binary): what it does with a state it did not write."""

from __future__ import annotations

import math
import re
from typing import Any

import pytest

from robot_cosim.controller_interface import OUTPUT_VRS, VR
from robot_cosim.robot_controller_slave import RobotController

INPUTS = {"x": 0.1, "y": -0.1, "theta": 0.1, "wheel_speed_right": 116.0, "wheel_speed_left": 16.0}


def slave(**parameters: Any) -> RobotController:
    s = RobotController(instance_name="in-process")
    s.setup_experiment(0.0, None, None)
    s.set_real([VR[k] for k in parameters], list(parameters.values()))
    s.exit_initialization_mode()
    return s


def run(s: RobotController, t0: float, steps: int) -> list[list[float]]:
    rows = []
    for k in range(steps):
        s.set_real([VR[k] for k in INPUTS], list(INPUTS.values()))
        rows.append(s.get_real(list(OUTPUT_VRS)))
        assert s.do_step(t0 + k * 1e-3, 1e-3)
    return rows


CORRUPTIONS = {
    "not-a-dict": lambda good: [good],
    "key-missing": lambda good: {k: v for k, v in good.items() if k != "estimates"},
    "estimates-short": lambda good: good | {"estimates": [1.0]},
    "estimates-text": lambda good: good | {"estimates": ["a", 1.0, 1.0, 1.0]},
    "values-short": lambda good: good | {"values": good["values"][:3]},
    "time-text": lambda good: good | {"t_s": "soon"},
    "bad-parameter": lambda good: good | {"values": [-1.0 if i == VR["gains.k1"] else v for i, v in enumerate(good["values"])]},
    "odometry-without-pose": lambda good: (
        good
        | {
            "values": [("odometry" if i == VR["pose.source"] else v) for i, v in enumerate(good["values"])],
            "odometry": [None, 0.0, None],
        }
    ),
}


@pytest.mark.parametrize("corrupt", CORRUPTIONS.values(), ids=CORRUPTIONS.keys())
def test_a_corrupt_state_is_refused_with_nothing_changed(corrupt) -> None:
    s, twin = slave(), slave()
    run(s, 0.0, 30)
    run(twin, 0.0, 30)
    good = s._get_fmu_state()
    before = s.get_real(list(OUTPUT_VRS))
    with pytest.raises(ValueError, match="not a RobotController state"):
        s._set_fmu_state(corrupt(good))
    assert s.get_real(list(OUTPUT_VRS)) == before
    assert run(s, 0.03, 10) == run(twin, 0.03, 10)  # as if nothing happened


def test_state_bytes_round_trip_and_garbage_is_refused() -> None:
    s = slave(**{"tau_max_Nm": math.inf})
    run(s, 0.0, 5)
    state = s._get_fmu_state()
    assert RobotController._fmu_state_from_bytes(RobotController._fmu_state_to_bytes(state)) == state
    with pytest.raises(ValueError, match="not a RobotController state"):
        RobotController._fmu_state_from_bytes(b"\xff not json")


@pytest.mark.parametrize(
    "refused",
    [[VR["tau_right"]], [VR["gains.k1"]], [VR["x"], VR["gains.k1"]]],
    ids=["output", "parameter", "input-and-parameter"],
)
def test_a_variable_that_cannot_be_set_is_refused_with_nothing_set(refused: list[int]) -> None:
    """An error (as the project's binary returns for it), not a warning on a call that returns fmi2OK."""
    s = slave()
    before = [s.get_real([vr])[0] for vr in refused]
    with pytest.raises(ValueError, match="cannot be set now"):
        s.set_real(refused, [7.0] * len(refused))
    assert [s.get_real([vr])[0] for vr in refused] == before
    assert s.log_queue == []


@pytest.mark.parametrize("initialize", [False, True], ids=["instantiated", "refused-initialization"])
def test_do_step_before_initialization_is_an_error_not_a_discard(initialize: bool) -> None:
    s = RobotController(instance_name="in-process")
    s.setup_experiment(0.0, None, None)
    if initialize:
        s.set_real([VR["gains.k1"]], [-1.0])
        with pytest.raises(ValueError, match=re.escape("gains.k1 = -1.0")):
            s.exit_initialization_mode()
    with pytest.raises(ValueError, match="initializ"):
        s.do_step(0.0, 1e-3)
