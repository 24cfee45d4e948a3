"""Simulation trace layout and the tracking metrics."""

from __future__ import annotations

from dataclasses import fields, replace

import numpy as np
import pytest

from controller_service.law import ControlOutput, Measurement, ReferenceSample
from fmu_plant.model import RobotModel
from robot_sim.metrics import settling_time_s, tracking_metrics
from robot_sim.scenario import scenario_preset
from robot_sim.simulation import Trace, simulate


def test_simulate_rows_are_the_control_instants() -> None:
    scenario = replace(scenario_preset("slow-circle"), duration_s=0.5, control_period_s=0.01)
    trace = simulate(scenario)
    assert len(trace.t_s) == 51
    assert trace.t_s[-1] == pytest.approx(0.5)
    state = scenario.initial_state
    assert (trace.x_m[0], trace.y_m[0], trace.theta_rad[0], trace.v_mps[0]) == (
        state.x_m,
        state.y_m,
        state.theta_rad,
        state.v_mps,
    )
    ref = scenario.make_reference().sample(0.5)
    assert (trace.x_r_m[-1], trace.y_r_m[-1], trace.theta_r_rad[-1]) == (ref.x_m, ref.y_m, ref.theta_rad)
    assert trace.phi_hat.shape == (51, 3)
    assert trace.controller == "adaptive"


def test_simulate_hooks_change_what_the_law_sees_and_what_the_plant_gets() -> None:
    scenario = replace(scenario_preset("slow-circle"), duration_s=0.2, control_period_s=0.01)
    plain = simulate(scenario)
    identity = simulate(scenario, measure=lambda m: m, actuate=lambda r, l: (r, l))
    for f in fields(Trace):
        assert np.array_equal(getattr(identity, f.name), getattr(plain, f.name)), f.name
    # The law sees x shifted by 0.1 m; the plant gets no torque and coasts.
    hooked = simulate(scenario, measure=lambda m: m._replace(x_m=m.x_m + 0.1), actuate=lambda r, l: (0.0, 0.0))
    plant = RobotModel(scenario.plant, scenario.initial_state)
    coasting = [scenario.initial_state.x_m] + [plant.do_step(0.01, 0.0, 0.0).x_m for _ in range(20)]
    assert hooked.x_m.tolist() == [x + 0.1 for x in coasting]
    assert np.all(np.abs(hooked.tau_right_Nm) > 0.0)  # the trace keeps the law's torques
    assert not np.array_equal(hooked.e1, plain.e1)


def test_trace_from_samples_checks_lengths() -> None:
    meas = Measurement(0.0, 0.0, 0.0, 0.0, 0.0)
    ref = ReferenceSample(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    out = ControlOutput(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, (1.0, 2.0, 3.0))
    trace = Trace.from_samples("x", [0.0, 1.0], [meas, meas], [ref, ref], [out, out])
    assert trace.phi_hat.tolist() == [[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]]
    with pytest.raises(ValueError, match="lengths differ"):
        Trace.from_samples("x", [0.0], [meas, meas], [ref], [out])


@pytest.mark.parametrize(
    ("norm", "expected_index"),
    [
        ([1.0, 0.5, 0.005, 0.02, 0.001, 0.001], 4),  # dips below, comes back, then stays
        ([0.001, 0.002, 0.003], 0),  # below from the start
        ([1.0, 0.5, 0.005, 0.02], None),  # above at the end: never settled
        ([1.0, 0.01, 0.009], 2),  # the threshold itself counts as above
    ],
)
def test_settling_time_is_the_start_of_the_final_stay_below(norm, expected_index) -> None:
    t = np.arange(len(norm)) * 0.5
    result = settling_time_s(t, np.array(norm), 0.01)
    assert result == (None if expected_index is None else t[expected_index])


def test_tracking_metrics_of_a_run() -> None:
    trace = simulate(replace(scenario_preset("slow-circle"), duration_s=20.0, control_period_s=2e-3))
    m = tracking_metrics(trace)
    e = np.sqrt(trace.e1**2 + trace.e2**2 + trace.e3**2)
    assert m["final_posture_error"] == pytest.approx(e[-1])
    assert m["max_posture_error"] == pytest.approx(e.max())
    assert 0.0 < m["iae_posture"] < e.max() * 20.0
    assert m["peak_tau_right_Nm"] == pytest.approx(np.abs(trace.tau_right_Nm).max())
    settle = m["posture_settling_s"]
    assert settle is not None and np.all(e[trace.t_s >= settle] < 0.01) and e[trace.t_s < settle][-1] >= 0.01
