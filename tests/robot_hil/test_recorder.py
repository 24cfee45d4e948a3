"""The controller's trace is on the loop's reference clock, also when encoder frames are lost."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from controller_service.law.types import Measurement
from robot_hil.config import RigConfig
from robot_hil.drive_options import default_drive_config
from robot_hil.in_process import run_in_process
from robot_hil.recorder import PENDING_UPDATES, recording
from robot_sim.scenario import scenario_preset
from robot_sim.simulation import TRACE_COLUMNS
from robot_sim.table import MemoryRowWriter

SCENARIO = replace(scenario_preset("slow-circle"), duration_s=12.0, control_period_s=0.01)


def test_each_update_is_stamped_with_the_reference_instant_it_used(fmu_path: Path, tmp_path: Path) -> None:
    cfg = RigConfig(SCENARIO, fmu_path, default_drive_config(SCENARIO, loss_probability=0.05, seed=1))
    result = run_in_process(cfg, tmp_path)
    trace = result.controller.load()
    assert result.drive.frames_lost["EncoderFeedback"] > 0
    # The recorded reference sample is the reference at the recorded time.
    reference = SCENARIO.make_reference()
    expected = np.array([reference.sample(t)[:3] for t in trace.t_s])
    np.testing.assert_array_equal(np.column_stack([trace.x_r_m, trace.y_r_m, trace.theta_r_rad]), expected)
    # The periods of lost encoder frames are reference time: the n-th update is later than n T.
    T = SCENARIO.control_period_s
    assert trace.t_s[-1] > (len(trace.t_s) - 1) * T + 10 * T
    assert np.all(np.diff(trace.t_s) >= T - 1e-12)


def test_an_update_with_a_sample_the_reference_did_not_give_is_refused() -> None:
    controller, reference = recording(SCENARIO.make_controller(), SCENARIO.make_reference())
    meas = Measurement(0.0, 0.0, 0.0, 0.0, 0.0)
    ref = reference.sample(0.5)
    controller.update(ref, meas, 0.01)
    with pytest.raises(ValueError, match="reference"):
        controller.update(SCENARIO.make_reference().sample(0.5), meas, 0.01)
    assert controller.trace().load().t_s.tolist() == [0.5]


def test_updates_are_kept_in_a_bounded_batch_and_all_reach_the_trace() -> None:
    rows = MemoryRowWriter(TRACE_COLUMNS)
    controller, reference = recording(SCENARIO.make_controller(), SCENARIO.make_reference(), rows)
    meas = Measurement(0.0, 0.0, 0.0, 0.0, 0.0)
    n = 3 * PENDING_UPDATES + 5
    for k in range(n):
        controller.update(reference.sample(0.01 * k), meas, 0.01)
        assert len(rows) > k - PENDING_UPDATES  # at most a batch is kept back
    assert len(rows) == 3 * PENDING_UPDATES
    controller.flush()
    assert len(rows) == n
    np.testing.assert_array_equal(controller.trace().load().t_s, 0.01 * np.arange(n))
