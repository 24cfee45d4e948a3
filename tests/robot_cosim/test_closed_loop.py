"""The SSP closed loop (plant FMU + controller FMU) under fmpy and libcosim, against the in-process simulation."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from controller_service.service.odometry import Pose, PoseEstimator, axle_center
from robot_cosim.master import one_step_late, run_fmpy, run_libcosim
from robot_sim.metrics import tracking_metrics
from robot_sim.scenario import scenario_preset
from robot_sim.simulation import Trace, simulate

TOL = 1e-9
COMPARED = (
    "x_m",
    "y_m",
    "theta_rad",
    "v_mps",
    "w_radps",
    "tau_right_Nm",
    "tau_left_Nm",
    "e1",
    "e2",
    "e3",
    "eta1",
    "eta2",
    "d_hat",
    "phi_hat",
)


def assert_same_loop(cosim: Trace, in_process: Trace, tol: float = TOL) -> None:
    assert np.array_equal(cosim.t_s, in_process.t_s)
    for name in COMPARED:
        np.testing.assert_allclose(getattr(cosim, name), getattr(in_process, name), rtol=0, atol=tol, err_msg=name)


@pytest.mark.parametrize(
    ("preset", "controller"),
    [
        ("paper-circle", "adaptive"),
        ("paper-circle", "known-offset"),
        ("slow-circle", "fierro-lewis"),
        ("figure-eight", "adaptive"),
    ],
)
def test_fmpy_closed_loop_is_the_in_process_simulation(ssp_for, preset: str, controller: str) -> None:
    scenario = dataclasses.replace(scenario_preset(preset, controller), duration_s=1.0)
    cosim = run_fmpy(ssp_for(scenario))
    assert cosim.trace.controller == controller
    assert len(cosim.trace.t_s) == 1001
    assert_same_loop(cosim.trace, simulate(scenario))


def test_communication_steps_shorter_than_the_control_period_hold_the_torque(ssp_for) -> None:
    """Control period 2 ms, master step 1 ms: the controller updates every other step, the plant
    integrates under the held torque; the loop is the in-process one at 2 ms."""
    scenario = dataclasses.replace(scenario_preset("paper-circle"), duration_s=0.5, control_period_s=2e-3)
    cosim = run_fmpy(ssp_for(scenario), step_size_s=1e-3)
    assert len(cosim.trace.t_s) == 251
    assert_same_loop(cosim.trace, simulate(scenario))


@pytest.mark.parametrize("step_size_s", [1.5e-3, 4e-3])
def test_a_step_that_does_not_divide_the_control_period_is_refused(ssp_for, step_size_s: float) -> None:
    scenario = dataclasses.replace(scenario_preset("paper-circle"), duration_s=0.1, control_period_s=2e-3)
    with pytest.raises(ValueError, match=r"control period 0\.002 s divided by an integer"):
        run_fmpy(ssp_for(scenario), step_size_s=step_size_s)


def test_fmpy_closed_loop_with_odometry_is_the_service_dead_reckoning(ssp_for) -> None:
    """pose.source = odometry: the FMU integrates the wheel speeds with the service's PoseEstimator."""
    scenario = dataclasses.replace(scenario_preset("slow-circle", "known-offset"), duration_s=1.0)
    d = scenario.resolved_controller_config().d_m  # type: ignore[union-attr]
    start = scenario.initial_state
    axle = axle_center(Pose(start.x_m, start.y_m, start.theta_rad), d)
    overrides = {"pose.source": "odometry", "pose.initial_axle_x_m": axle.x_m, "pose.initial_axle_y_m": axle.y_m}
    overrides["pose.initial_theta_rad"] = axle.theta_rad
    cosim = run_fmpy(ssp_for(scenario, overrides))
    estimator = PoseEstimator("odometry", math.inf, axle, scenario.make_reference().sample(0.0).theta_rad)

    def dead_reckoning(meas):
        pose = estimator.advance(meas.v_mps, meas.w_radps, scenario.control_period_s, d)
        return meas._replace(x_m=pose.x_m, y_m=pose.y_m, theta_rad=pose.theta_rad)

    in_process = simulate(scenario, measure=dead_reckoning)
    for name in ("tau_right_Nm", "tau_left_Nm", "e1", "e2", "e3"):
        np.testing.assert_allclose(getattr(cosim.trace, name), getattr(in_process, name), rtol=0, atol=TOL, err_msg=name)


@pytest.mark.slow
def test_libcosim_runs_the_ssp_file_as_the_in_process_loop(ssp_for) -> None:
    """libcosim loads the SSP itself, 30 s of the paper circle at 1 ms. Its fixed-step algorithm is
    Jacobi (each torque reaches the plant one step late), so the in-process loop it is compared with
    carries the same delay (``one_step_late``)."""
    scenario = dataclasses.replace(scenario_preset("paper-circle"), duration_s=30.0)
    cosim = run_libcosim(ssp_for(scenario))
    in_process = simulate(scenario, actuate=one_step_late())
    got, want = tracking_metrics(cosim.trace), tracking_metrics(in_process)
    assert got["posture_settling_s"] == pytest.approx(want["posture_settling_s"], abs=scenario.control_period_s)
    assert got["iae_posture"] == pytest.approx(want["iae_posture"], rel=1e-3)
    assert_same_loop(cosim.trace, in_process)
