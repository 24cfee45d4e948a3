"""The plain model against closed forms of (2) and (16), and its input validation."""

from __future__ import annotations

import dataclasses
import math

import pytest

from fmu_plant.model import OUTPUT_NAMES, PlantParams, PlantState, RobotModel

TOL = 1e-9


def run(model: RobotModel, duration_s: float, dt_s: float, tau_right: float, tau_left: float) -> None:
    for _ in range(round(duration_s / dt_s)):
        model.do_step(dt_s, tau_right, tau_left)


@pytest.mark.parametrize(
    ("tau", "dt_s", "max_step_s", "params"),
    [
        (1.0, 1e-3, 1e-3, PlantParams()),
        (-2.5, 1e-2, 1e-3, PlantParams()),  # 10 substeps per call
        (0.3, 5e-3, 2e-3, PlantParams(m_kg=7.0, I_kgm2=1.0, d_m=0.1, R_m=0.3, r_m=0.05)),
    ],
)
def test_equal_torques_from_rest_accelerate_straight(tau: float, dt_s: float, max_step_s: float, params: PlantParams) -> None:
    """v(t) = (tau_r + tau_l) t / (r m), omega = 0, x = v t / 2 along theta = 0."""
    p = dataclasses.replace(params, max_step_s=max_step_s)
    model = RobotModel(p)
    duration = 2.0
    run(model, duration, dt_s, tau, tau)
    s = model.state
    v_expected = 2.0 * tau * duration / (p.r_m * p.m_kg)
    assert s.v_mps == pytest.approx(v_expected, abs=TOL)
    assert s.w_radps == pytest.approx(0.0, abs=TOL)
    assert s.theta_rad == pytest.approx(0.0, abs=TOL)
    assert s.x_m == pytest.approx(0.5 * v_expected * duration, abs=TOL)
    assert s.y_m == pytest.approx(0.0, abs=TOL)
    assert model.t_s == pytest.approx(duration, abs=1e-12)


@pytest.mark.parametrize(("tau_right", "tau_left"), [(1.0, -1.0), (-0.4, 0.4), (2.0, -2.0)])
@pytest.mark.parametrize("d_m", [0.0, 0.25, -0.1])
def test_opposite_torques_spin_in_place(tau_right: float, tau_left: float, d_m: float) -> None:
    """omega(t) = R (tau_r - tau_l) t / (r (I - m d^2)), v = 0; the axle center C stays put."""
    p = PlantParams(d_m=d_m)
    model = RobotModel(p)
    duration = 1.5
    run(model, duration, 1e-3, tau_right, tau_left)
    s = model.state
    w_expected = p.R_m * (tau_right - tau_left) * duration / (p.r_m * (p.I_kgm2 - p.m_kg * d_m**2))
    assert s.w_radps == pytest.approx(w_expected, abs=TOL)
    assert s.v_mps == pytest.approx(0.0, abs=TOL)
    assert s.theta_rad == pytest.approx(0.5 * w_expected * duration, abs=TOL)
    out = model.outputs()
    assert (out["x_c"], out["y_c"]) == pytest.approx((-d_m, 0.0), abs=TOL)


@pytest.mark.parametrize(
    ("v0", "w0", "theta0", "d_m"),
    [(1.0, 0.5, 0.0, 0.25), (10.0, 10.0, 0.1, 0.25), (0.7, -1.3, -2.0, 0.1), (2.0, 0.8, 1.0, 0.0)],
)
def test_constant_velocity_moves_mass_center_on_circle(v0: float, w0: float, theta0: float, d_m: float) -> None:
    """No torque, no friction: theta = theta0 + w t, C on a circle of radius v/w, M = C + d (cos, sin)."""
    x0, y0 = 0.1, -0.1
    model = RobotModel(PlantParams(d_m=d_m), PlantState(x0, y0, theta0, v0, w0))
    dt = 1e-3
    for k in range(1, 3001):
        model.do_step(dt, 0.0, 0.0)
        if k % 500:
            continue
        t = k * dt
        th = theta0 + w0 * t
        xc0, yc0 = x0 - d_m * math.cos(theta0), y0 - d_m * math.sin(theta0)
        xc = xc0 + v0 / w0 * (math.sin(th) - math.sin(theta0))
        yc = yc0 - v0 / w0 * (math.cos(th) - math.cos(theta0))
        out = model.outputs()
        assert out["theta"] == pytest.approx(th, abs=TOL)
        assert (out["x_c"], out["y_c"]) == pytest.approx((xc, yc), abs=TOL)
        assert (out["x"], out["y"]) == pytest.approx((xc + d_m * math.cos(th), yc + d_m * math.sin(th)), abs=TOL)
        assert (out["v"], out["omega"]) == pytest.approx((v0, w0), abs=TOL)


@pytest.mark.parametrize("state", [PlantState(), PlantState(1.0, -2.0, 0.7, 3.0, -0.4, 5.0, 6.0)])
def test_outputs_relate_c_m_and_wheel_speeds(state: PlantState) -> None:
    """M = C + d (cos theta, sin theta); wheel_speed_right/left = (v +- R w) / r; names follow OUTPUT_NAMES."""
    p = PlantParams()
    out = RobotModel(p, state).outputs()
    assert tuple(out) == OUTPUT_NAMES
    assert out["x"] == pytest.approx(out["x_c"] + p.d_m * math.cos(state.theta_rad), abs=1e-12)
    assert out["y"] == pytest.approx(out["y_c"] + p.d_m * math.sin(state.theta_rad), abs=1e-12)
    assert out["wheel_speed_right"] == pytest.approx((state.v_mps + p.R_m * state.w_radps) / p.r_m, abs=1e-12)
    assert out["wheel_speed_left"] == pytest.approx((state.v_mps - p.R_m * state.w_radps) / p.r_m, abs=1e-12)
    assert (out["phi_right"], out["phi_left"]) == (state.phi_right_rad, state.phi_left_rad)


def test_wheel_angles_integrate_wheel_speeds() -> None:
    """From rest under equal torques, phi = x_c / r for both wheels (no slip)."""
    p = PlantParams()
    model = RobotModel(p)
    run(model, 1.0, 1e-3, 0.8, 0.8)
    out = model.outputs()
    assert out["phi_right"] == pytest.approx(out["x_c"] / p.r_m + p.d_m / p.r_m, abs=TOL)
    assert out["phi_left"] == pytest.approx(out["phi_right"], abs=TOL)


@pytest.mark.parametrize(("force", "moment"), [(3.0, 0.0), (0.0, 0.5), (-1.0, 0.25)])
def test_constant_disturbance_opposes_drive(force: float, moment: float) -> None:
    """(16) with tau_d = const: v' = (2 tau / r - F) / m, w' = (-N) / (I - m d^2)."""
    p = PlantParams(dist_force_N=force, dist_moment_Nm=moment)
    model = RobotModel(p)
    run(model, 1.0, 1e-3, 1.0, 1.0)
    assert model.state.v_mps == pytest.approx((2.0 / p.r_m - force) / p.m_kg, abs=TOL)
    assert model.state.w_radps == pytest.approx(-moment / p.inertia_bar_kgm2, abs=TOL)


def test_sinusoidal_disturbance_integrates_in_closed_form() -> None:
    """v(t) = -(A / (m 2 pi f)) (1 - cos 2 pi f t) for a sinusoidal force on a robot at rest."""
    amp, f = 4.0, 0.5
    p = PlantParams(dist_amplitude_N=amp, dist_frequency_hz=f)
    model = RobotModel(p)
    run(model, 1.3, 1e-3, 0.0, 0.0)
    om = 2.0 * math.pi * f
    assert model.state.v_mps == pytest.approx(-amp / (p.m_kg * om) * (1.0 - math.cos(om * 1.3)), abs=TOL)


def test_viscous_friction_decays_speed_exponentially() -> None:
    """Per-wheel viscous torque c w_i maps through B_bar: v' = -2 c v / (r^2 m)."""
    p = PlantParams(viscous_Nms=0.05)
    model = RobotModel(p, PlantState(v_mps=2.0))
    run(model, 2.0, 1e-3, 0.0, 0.0)
    rate = 2.0 * p.viscous_Nms / (p.r_m**2 * p.m_kg)
    assert model.state.v_mps == pytest.approx(2.0 * math.exp(-rate * 2.0), abs=TOL)


def test_coulomb_friction_opposes_motion_and_stops_the_robot() -> None:
    p = PlantParams(coulomb_Nm=0.5)
    model = RobotModel(p, PlantState(v_mps=0.5))
    run(model, 0.2, 1e-3, 0.0, 0.0)
    # Far from standstill tanh ~ 1: decelerates at 2 coulomb / (r m).
    assert model.state.v_mps == pytest.approx(0.5 - 2.0 * p.coulomb_Nm / (p.r_m * p.m_kg) * 0.2, abs=1e-6)
    run(model, 5.0, 1e-3, 0.0, 0.0)
    assert abs(model.state.v_mps) < 1e-3


def test_torque_saturation_clips_each_wheel() -> None:
    p = PlantParams(tau_max_Nm=0.5)
    model = RobotModel(p)
    run(model, 1.0, 1e-3, 3.0, -0.2)
    assert model.state.v_mps == pytest.approx((0.5 - 0.2) / (p.r_m * p.m_kg), abs=TOL)
    assert model.state.w_radps == pytest.approx(p.R_m * (0.5 + 0.2) / (p.r_m * p.inertia_bar_kgm2), abs=TOL)


def test_noise_is_bounded_seeded_and_a_function_of_time() -> None:
    p = PlantParams(dist_noise_std=2.0, dist_seed=7)

    def trajectory(params: PlantParams) -> list[float]:
        model = RobotModel(params)
        return [model.do_step(1e-3, 0.0, 0.0).v_mps for _ in range(500)]

    a, b = trajectory(p), trajectory(p)
    assert a == b
    assert a != trajectory(dataclasses.replace(p, dist_seed=8))
    # Uniform noise with std 2 N is bounded by 2 sqrt(3) N: |v'| <= that / m.
    accel = [(y - x) / 1e-3 for x, y in zip([0.0, *a], a)]
    assert max(abs(x) for x in accel) <= 2.0 * math.sqrt(3.0) / p.m_kg + 1e-9
    assert max(abs(x) for x in accel) > 0.5 * 2.0 * math.sqrt(3.0) / p.m_kg  # it is really on


def test_splitting_a_step_into_substeps_matches_a_finer_grid() -> None:
    """One 10 ms call equals ten 1 ms calls (same RK4 substeps)."""
    p = PlantParams(viscous_Nms=0.1, coulomb_Nm=0.2, dist_amplitude_Nm=0.3, dist_frequency_hz=2.0)
    coarse = RobotModel(p, PlantState(v_mps=1.0, w_radps=0.5))
    fine = RobotModel(p, PlantState(v_mps=1.0, w_radps=0.5))
    for _ in range(50):
        coarse.do_step(1e-2, 1.0, -0.5)
        run(fine, 1e-2, 1e-3, 1.0, -0.5)
    for a, b in zip(dataclasses.astuple(coarse.state), dataclasses.astuple(fine.state)):
        assert a == pytest.approx(b, abs=1e-9)


@pytest.mark.parametrize(
    ("dt_s", "tau_right", "tau_left"),
    [
        (1e-3, math.nan, 0.0),
        (1e-3, 0.0, math.inf),
        (1e-3, -math.inf, 0.0),
        (math.nan, 0.0, 0.0),
        (0.0, 1.0, 1.0),
        (-1e-3, 1.0, 1.0),
        (1e-3, 1e308, 1e308),  # finite input, non-finite result
        (1e308, 0.0, 0.0),  # dt_s / max_step_s overflows
        (1e4, 0.0, 0.0),  # 1e7 substeps: would run for many seconds (a host would hang)
    ],
)
def test_bad_step_raises_and_leaves_state_unchanged(dt_s: float, tau_right: float, tau_left: float) -> None:
    model = RobotModel(PlantParams(), PlantState(1.0, 2.0, 0.3, 0.5, 0.1))
    before, t_before = model.state, model.t_s
    with pytest.raises(ValueError):
        model.do_step(dt_s, tau_right, tau_left)
    assert model.state == before
    assert model.t_s == t_before


@pytest.mark.parametrize(
    ("field", "value", "allowed"),
    [
        ("m_kg", 0.0, "> 0"),
        ("m_kg", -1.0, "> 0"),
        ("I_kgm2", 1.0, "> m_kg * d_m^2 = 1.25"),
        ("r_m", 0.0, "> 0"),
        ("R_m", -0.75, "> 0"),
        ("d_m", math.nan, "finite"),
        ("m_kg", math.inf, "finite"),
        ("viscous_Nms", -0.1, ">= 0"),
        ("coulomb_smoothing_radps", 0.0, "> 0"),
        ("dist_amplitude_N", -1.0, ">= 0"),
        ("dist_noise_std", math.nan, ">= 0"),
        ("tau_max_Nm", 0.0, "> 0"),
        ("max_step_s", 0.0, "> 0"),
        ("dist_seed", -1, "integer in [0, 2147483647]"),
        ("dist_seed", 1.5, "integer in [0, 2147483647]"),
        ("m_kg", "20", "> 0"),
    ],
)
def test_invalid_parameters_name_field_value_and_range(field: str, value: object, allowed: str) -> None:
    with pytest.raises(ValueError) as info:
        PlantParams(**{field: value})
    message = str(info.value)
    assert f"PlantParams.{field} = {value!r}" in message
    assert allowed in message


def test_saturation_may_be_infinite_but_state_must_be_finite() -> None:
    assert PlantParams(tau_max_Nm=math.inf).tau_max_Nm == math.inf
    with pytest.raises(ValueError, match=r"PlantState.v_mps = nan"):
        RobotModel(PlantParams(), PlantState(v_mps=math.nan))
    with pytest.raises(ValueError, match=r"RobotModel.t_s = inf"):
        RobotModel(PlantParams(), t_s=math.inf)
