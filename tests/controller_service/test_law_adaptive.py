"""The adaptive law: Lyapunov functions (23) and (30), analytic V_c', discrete-time adaptation,
robust term, saturation, projection, and convergence of all three controllers."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from controller_service.law import (
    AdaptiveConfig,
    AdaptiveController,
    AdaptiveGains,
    KnownOffsetConfig,
    KnownOffsetController,
    Measurement,
    Projection,
    RobustTerm,
    make_controller,
    make_reference,
)
from controller_service.law.adaptive import d_hat_rate, kinematic_law
from controller_service.law.projection import at_bounds
from fmu_plant.model import PlantParams, PlantState
from robot_sim.metrics import tracking_metrics
from robot_sim.scenario import Scenario, scenario_preset
from robot_sim.simulation import Trace, simulate

# ---------------------------------------------------------------------------------------------
# (23) along the ideal kinematic closed loop: (2) driven by V = V_c of (21), d_hat by (29), eta = 0.


def _kinematic_rates(ref, t, state, d, gains):
    x, y, th, d_hat = state
    kin = kinematic_law(ref.sample(t), x, y, th, d_hat, gains.k1, gains.k2)
    v, w = kin.v_c, kin.w_c
    rates = (
        v * math.cos(th) - d * w * math.sin(th),
        v * math.sin(th) + d * w * math.cos(th),
        w,
        d_hat_rate(kin, d_hat, 0.0, gains.k2, gains.a, "derived"),
    )
    return rates, kin


def kinematic_lyapunov_trace(ref, pose0, d, d_hat0, gains, duration_s, h):
    """L1 of (23) at every RK4 step of the kinematic closed loop."""
    state = (*pose0, d_hat0)
    values = []
    for k in range(round(duration_s / h) + 1):
        t = k * h
        k1, kin = _kinematic_rates(ref, t, state, d, gains)
        values.append(0.5 * (kin.e1**2 + kin.e2**2 + kin.e3**2) + 0.5 * gains.a * (state[3] - d) ** 2)
        k2, _ = _kinematic_rates(ref, t + h / 2, tuple(s + h / 2 * r for s, r in zip(state, k1)), d, gains)
        k3, _ = _kinematic_rates(ref, t + h / 2, tuple(s + h / 2 * r for s, r in zip(state, k2)), d, gains)
        k4, _ = _kinematic_rates(ref, t + h, tuple(s + h * r for s, r in zip(state, k3)), d, gains)
        state = tuple(s + h / 6 * (a + 2 * b + 2 * c + e) for s, a, b, c, e in zip(state, k1, k2, k3, k4))
    return np.array(values)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    preset=st.sampled_from(["paper-circle", "slow-circle"]),
    dx=st.floats(-0.5, 0.5),
    dy=st.floats(-0.5, 0.5),
    dth=st.floats(-1.0, 1.0),
    d=st.floats(-0.3, 0.3),
    d_tilde0=st.floats(-0.2, 0.2),
    k1=st.floats(0.2, 5.0),
    k2=st.floats(0.1, 2.0),
    a=st.floats(0.2, 5.0),
)
@example(preset="paper-circle", dx=0.0, dy=0.0, dth=0.0, d=-0.25, d_tilde0=0.125, k1=1.0, k2=1.0, a=1.0)
def test_kinematic_lyapunov_23_is_non_increasing(preset, dx, dy, dth, d, d_tilde0, k1, k2, a) -> None:
    ref = make_reference(preset, d)
    s0 = ref.sample(0.0)
    gains = AdaptiveGains(k1=k1, k2=k2, a=a)
    h = 1e-3 if preset == "paper-circle" else 1e-2
    L1 = kinematic_lyapunov_trace(ref, (s0.x_m + dx, s0.y_m + dy, s0.theta_rad + dth), d, d + d_tilde0, gains, 2.0, h)
    assert np.all(np.diff(L1) <= 1e-10 * (1.0 + L1[0]))
    posture0 = L1[0] - 0.5 * a * d_tilde0**2  # 1/2 |e(0)|^2
    if posture0 > 1e-12:
        assert L1[-1] < L1[0]
    else:  # e = 0 is invariant under (21), (22): L1 stays at 1/2 a d_tilde^2 (d_tilde is not observable there)
        assert abs(L1[-1] - L1[0]) <= 1e-10 * (1.0 + L1[0])


def _lyapunov_rate_25(law: str, e, d, d_hat, gains):
    """dL1/dt from (10) with V = V_c (eta = 0) at one state, the reference at its start."""
    ref = make_reference("slow-circle", d).sample(0.0)
    c, s = math.cos(ref.theta_rad), math.sin(ref.theta_rad)
    z1r, z2r = ref.x_m * c + ref.y_m * s, -ref.x_m * s + ref.y_m * c
    th = ref.theta_rad + e[2]
    z1, z2 = z1r + e[0], z2r + e[1]
    x, y = z1 * math.cos(th) - z2 * math.sin(th), z1 * math.sin(th) + z2 * math.cos(th)
    kin = kinematic_law(ref, x, y, th, d_hat, gains.k1, gains.k2)
    v, w = kin.v_c, kin.w_c
    de1 = kin.e2 * w + z2r * (w - ref.w_radps) + v - ref.v_mps
    de2 = -kin.e1 * w - z1r * (w - ref.w_radps) + d * (w - ref.w_radps)
    de3 = w - ref.w_radps
    rate = kin.e1 * de1 + kin.e2 * de2 + kin.e3 * de3
    rate += gains.a * (d_hat - d) * d_hat_rate(kin, d_hat, 0.0, gains.k2, gains.a, law)
    return rate, -gains.k2 * kin.S**2 - gains.k1 * kin.e1**2, kin


def test_derived_29_gives_25_and_the_printed_one_does_not() -> None:
    gains = AdaptiveGains()
    d, d_hat = 0.25, 0.1
    rate, bound, _ = _lyapunov_rate_25("derived", (0.1, -0.2, 0.05), d, d_hat, gains)
    assert rate == pytest.approx(bound, rel=1e-9, abs=1e-12)
    # On S = 0, e1 = 0 (25) gives dL1/dt = 0; the printed law leaves d_tilde k2 d_hat e2 (e2 - 1) > 0 here.
    e2 = 0.5
    z1r = make_reference("slow-circle", d).sample(0.0).x_m
    e3 = -e2 * (d_hat - z1r)  # S = e1 Z2r - e2 Z1r + e2 d_hat + e3 = 0 with e1 = 0
    rate_derived, _, kin = _lyapunov_rate_25("derived", (0.0, e2, e3), d, d_hat, gains)
    rate_printed, _, _ = _lyapunov_rate_25("printed", (0.0, e2, e3), d, d_hat, gains)
    assert pytest.approx(0.0, abs=1e-12) == kin.S
    assert rate_derived == pytest.approx(0.0, abs=1e-12)
    assert rate_printed == pytest.approx((d_hat - d) * gains.k2 * d_hat * e2 * (e2 - 1.0), rel=1e-9)
    assert rate_printed > 0.0


# ---------------------------------------------------------------------------------------------
# (30) along the closed loop with the plant, no friction/disturbance.


def lyapunov_30(trace: Trace, plant: PlantParams, a: float | None) -> np.ndarray:
    """L of (30); a = None for the known-d law (no d_tilde term). Gamma = identity."""
    phi = np.array([plant.m_kg, plant.I_kgm2, plant.m_kg * plant.d_m**2])
    L = 0.5 * (trace.e1**2 + trace.e2**2 + trace.e3**2)
    L += 0.5 * (plant.m_kg * trace.eta1**2 + plant.inertia_bar_kgm2 * trace.eta2**2)
    L += 0.5 * np.sum((trace.phi_hat - phi) ** 2, axis=1)
    if a is not None:
        L += 0.5 * a * (trace.d_hat - plant.d_m) ** 2
    return L


@pytest.mark.parametrize(("preset", "period_s", "duration_s"), [("paper-circle", 2.5e-4, 3.0), ("slow-circle", 1e-3, 10.0)])
@pytest.mark.parametrize("kind", ["adaptive", "known-offset"])
def test_full_lyapunov_30_is_non_increasing(preset: str, period_s: float, duration_s: float, kind: str) -> None:
    scenario = replace(scenario_preset(preset, kind), control_period_s=period_s, duration_s=duration_s)
    L = lyapunov_30(simulate(scenario), scenario.plant, 1.0 if kind == "adaptive" else None)
    # Zero-order hold at the control period leaves O(T^2) wiggles; the tolerance is far below the decrease.
    assert np.max(np.diff(L)) <= 1e-7 * L[0]
    assert L[-1] < L[0] - 100 * 1e-7 * L[0]


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    m=st.floats(2.0, 20.0),
    I_ratio=st.floats(1.5, 10.0),
    d=st.floats(0.0, 0.1),
    d_hat0=st.floats(0.0, 0.1),
    phi_scale=st.floats(0.5, 1.5),
    dx=st.floats(-0.3, 0.3),
    dy=st.floats(-0.3, 0.3),
    dth=st.floats(-0.5, 0.5),
    dv=st.floats(-0.3, 0.3),
    k3=st.floats(0.5, 5.0),
    k4=st.floats(0.05, 2.0),
)
def test_full_lyapunov_30_property(m, I_ratio, d, d_hat0, phi_scale, dx, dy, dth, dv, k3, k4) -> None:
    plant = PlantParams(m_kg=m, I_kgm2=I_ratio * max(m * d * d, 0.01), d_m=d, R_m=0.12, r_m=0.035)
    phi = (plant.m_kg, plant.I_kgm2, plant.m_kg * d * d)
    law = AdaptiveConfig(
        geometry=scenario_preset("slow-circle").resolved_controller_config().geometry,
        gains=AdaptiveGains(k3=k3, k4=k4),
        d_hat0_m=d_hat0,
        phi_hat0=tuple(phi_scale * p for p in phi),
        projection=None,  # the paper's law; the projected one: test_projected_lyapunov_30_never_increases
    )
    scenario = Scenario(
        plant=plant,
        initial_state=PlantState(dx, dy, dth, 0.5 + dv, 0.5),
        reference="slow-circle",
        controller_config=law,
        control_period_s=1e-3,
        duration_s=3.0,
    )
    L = lyapunov_30(simulate(scenario), plant, 1.0)
    assert np.max(np.diff(L)) <= 1e-7 * L[0] + 1e-12


def test_projected_lyapunov_30_never_increases_while_the_bound_is_active() -> None:
    """A box with the true (d, phi) inside that the unprojected law leaves: the projection holds
    phi_hat[2] on its bound, and L of (30) still never increases (Theorem 2 unchanged)."""
    base = scenario_preset("slow-circle")
    law = base.resolved_controller_config()
    box = Projection(d_min_m=0.03, d_max_m=0.06, phi_min=(4.0, 0.04, 0.01), phi_max=(5.5, 0.06, 0.013), yaw_inertia_min_kgm2=0.03)
    assert box.contains(base.plant.d_m, (base.plant.m_kg, base.plant.I_kgm2, base.plant.m_kg * base.plant.d_m**2))
    scenario = replace(base, controller_config=replace(law, projection=box), duration_s=10.0)
    trace = simulate(scenario)
    held = [at_bounds(d, tuple(p), box) for d, p in zip(trace.d_hat, trace.phi_hat)]
    assert sum("phi_hat[2]" in names for names in held) > 1000
    unprojected = simulate(replace(scenario, controller_config=replace(law, projection=None)))
    assert unprojected.phi_hat[:, 2].min() < box.phi_min[2]
    L = lyapunov_30(trace, scenario.plant, 1.0)
    assert np.max(np.diff(L)) <= 1e-7 * L[0]
    assert L[-1] < 0.6 * L[0]


# ---------------------------------------------------------------------------------------------
# V_c' and w_c' against a fine finite difference of the closed loop.


@pytest.mark.parametrize("preset", ["paper-circle", "slow-circle"])
@pytest.mark.parametrize("kind", ["adaptive", "known-offset", "fierro-lewis"])
def test_analytic_vc_derivatives_match_finite_differences(preset: str, kind: str) -> None:
    h = 1e-4
    scenario = replace(scenario_preset(preset, kind), control_period_s=h, duration_s=1.0)
    trace = simulate(scenario)
    fd_v = (trace.v_c[2:] - trace.v_c[:-2]) / (2 * h)
    fd_w = (trace.w_c[2:] - trace.w_c[:-2]) / (2 * h)
    dw_c = trace.dw_c
    if kind == "adaptive":
        # Certainty equivalence: the true w_c' differs by -k2 (d_hat - Z1r)(d - d_hat)(w - w_r).
        k2 = scenario.resolved_controller_config().gains.k2
        z1r = trace.x_r_m * np.cos(trace.theta_r_rad) + trace.y_r_m * np.sin(trace.theta_r_rad)
        ce_error = -k2 * (trace.d_hat - z1r) * (scenario.plant.d_m - trace.d_hat) * (trace.w_radps - trace.w_r_radps)
        assert np.max(np.abs(ce_error)) > 1e-4  # the correction is exercised
        dw_c = dw_c + ce_error
    for fd, analytic in ((fd_v, trace.dv_c[1:-1]), (fd_w, dw_c[1:-1])):
        scale = 1e-3 + np.max(np.abs(analytic))
        assert np.max(np.abs(fd - analytic)) <= 1e-4 * scale


# ---------------------------------------------------------------------------------------------
# Convergence and bounded estimates.


@pytest.mark.parametrize(("preset", "duration_s"), [("paper-circle", 60.0), ("slow-circle", 40.0)])
@pytest.mark.parametrize("kind", ["adaptive", "known-offset", "fierro-lewis"])
def test_tracking_converges_with_bounded_estimates(preset: str, duration_s: float, kind: str) -> None:
    scenario = replace(scenario_preset(preset, kind), control_period_s=2e-3, duration_s=duration_s)
    trace = simulate(scenario)
    metrics = tracking_metrics(trace)
    assert metrics["final_posture_error"] < 0.01 < metrics["max_posture_error"]
    assert metrics["final_velocity_error"] < 0.01
    assert metrics["posture_settling_s"] is not None
    assert np.all(np.isfinite(trace.phi_hat)) and np.all(np.isfinite(trace.d_hat))
    d = scenario.plant.d_m
    assert metrics["d_hat_range_m"][0] > d - 0.5 and metrics["d_hat_range_m"][1] < d + 0.5
    phi_true = np.array([scenario.plant.m_kg, scenario.plant.I_kgm2, scenario.plant.m_kg * d * d])
    assert np.all(np.abs(trace.phi_hat - phi_true) <= np.abs(trace.phi_hat[0] - phi_true) + 1.0)


def test_projection_holds_its_bounds() -> None:
    base = scenario_preset("slow-circle")
    law = base.resolved_controller_config()
    box = Projection(d_min_m=0.025, d_max_m=0.035, phi_min=(3.9, 0.039, 0.009), phi_max=(4.1, 0.041, 0.011))
    scenario = replace(
        base,
        plant=replace(base.plant, dist_force_N=0.5, dist_moment_Nm=0.02),
        controller_config=replace(law, projection=box),
        duration_s=20.0,
        control_period_s=2e-3,
    )
    trace = simulate(scenario)
    lo = np.array(box.phi_min)
    hi = np.array(box.phi_max)
    assert np.all((trace.phi_hat >= lo) & (trace.phi_hat <= hi))
    assert np.all((trace.d_hat >= box.d_min_m) & (trace.d_hat <= box.d_max_m))
    touched = np.isclose(trace.phi_hat, lo) | np.isclose(trace.phi_hat, hi)
    assert touched.any(axis=0).sum() >= 2  # the bounds are active, not just unreached
    unprojected = simulate(replace(scenario, controller_config=replace(law, projection=None)))
    assert np.any((unprojected.phi_hat < lo) | (unprojected.phi_hat > hi))


# ---------------------------------------------------------------------------------------------
# One update: order of computation and adaptation, robust term, saturation, bad input.


def _one_state():
    ref = make_reference("slow-circle", 0.05)
    s = ref.sample(0.0)
    return ref.sample(0.0), Measurement(s.x_m + 0.1, s.y_m - 0.05, s.theta_rad + 0.2, 0.3, 0.7)


def test_update_uses_current_estimates_then_advances_them() -> None:
    ref, meas = _one_state()
    config = AdaptiveConfig(d_hat0_m=0.03, phi_hat0=(4.0, 0.04, 0.01))
    controller = AdaptiveController(config)
    dt = 0.01
    out = controller.update(ref, meas, dt)
    assert out.d_hat == 0.03 and out.phi_hat == (4.0, 0.04, 0.01)
    kin = kinematic_law(ref, meas.x_m, meas.y_m, meas.theta_rad, 0.03, config.gains.k1, config.gains.k2)
    assert (out.e1, out.e2, out.e3, out.v_c, out.w_c) == (kin.e1, kin.e2, kin.e3, kin.v_c, kin.w_c)
    eta2 = meas.w_radps - kin.w_c
    assert controller.d_hat == pytest.approx(0.03 + dt * d_hat_rate(kin, 0.03, eta2, config.gains.k2, 1.0, "derived"))
    q1, q2 = out.dv_c * out.eta1, out.dw_c * out.eta2  # Y^T eta = (q1, q2, -q2), Gamma = I
    assert controller.phi_hat == pytest.approx((4.0 - dt * q1, 0.04 - dt * q2, 0.01 + dt * q2))
    # (27) with B_bar^-1 = (r/2) [[1, 1/R], [1, -1/R]].
    r, R = config.geometry.r_m, config.geometry.R_m
    u1 = out.dv_c * 4.0 - out.e1 - config.gains.k3 * out.eta1
    u2 = out.dw_c * (0.04 - 0.01) - kin.S - config.gains.k4 * out.eta2
    assert (out.tau_right_Nm, out.tau_left_Nm) == pytest.approx((r / 2 * (u1 + u2 / R), r / 2 * (u1 - u2 / R)))
    controller.reset()
    assert controller.d_hat == 0.03 and controller.phi_hat == (4.0, 0.04, 0.01)
    assert controller.update(ref, meas, dt) == out


def test_known_offset_keeps_d_fixed() -> None:
    ref, meas = _one_state()
    controller = KnownOffsetController(KnownOffsetConfig(d_m=0.05))
    for _ in range(5):
        assert controller.update(ref, meas, 0.01).d_hat == 0.05
    assert controller.d_hat == 0.05


@pytest.mark.parametrize("eps", [0.0, 0.05, 10.0])
def test_robust_term_is_sgn_or_saturated_in_a_boundary_layer(eps: float) -> None:
    ref, meas = _one_state()
    N1, N2 = 0.4, 0.02
    plain = AdaptiveConfig()
    robust = replace(plain, robust=RobustTerm(N1, N2, eps, eps))
    a = AdaptiveController(plain).update(ref, meas, 0.01)
    b = AdaptiveController(robust).update(ref, meas, 0.01)

    def shape(eta: float) -> float:
        return math.copysign(1.0, eta) if eps == 0.0 else max(-1.0, min(1.0, eta / eps))

    r, R = plain.geometry.r_m, plain.geometry.R_m
    n1, n2 = N1 * shape(a.eta1), N2 * shape(a.eta2)
    assert (a.tau_right_Nm - b.tau_right_Nm, a.tau_left_Nm - b.tau_left_Nm) == pytest.approx(
        (r / 2 * (n1 + n2 / R), r / 2 * (n1 - n2 / R))
    )


@pytest.mark.parametrize("kind", ["adaptive", "known-offset", "fierro-lewis"])
def test_torque_saturation(kind: str) -> None:
    scenario = scenario_preset("slow-circle", kind)
    config = scenario.resolved_controller_config()
    tau_max = 0.02
    if kind == "known-offset":
        config = replace(config, law=replace(config.law, tau_max_Nm=tau_max))
    else:
        config = replace(config, tau_max_Nm=tau_max)
    trace = simulate(replace(scenario, controller_config=config, duration_s=5.0, control_period_s=2e-3))
    taus = np.concatenate([trace.tau_right_Nm, trace.tau_left_Nm])
    assert np.max(np.abs(taus)) == pytest.approx(tau_max)


@pytest.mark.parametrize("kind", ["adaptive", "known-offset", "fierro-lewis"])
@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_input_raises_and_keeps_the_state(kind: str, bad: float) -> None:
    ref, meas = _one_state()
    controller = make_controller(kind)
    before = controller.update(ref, meas, 0.01)
    controller.reset()
    with pytest.raises(ValueError, match="non-finite"):
        controller.update(ref, meas._replace(v_mps=bad), 0.01)
    with pytest.raises(ValueError, match="dt_s"):
        controller.update(ref, meas, -0.01)
    assert controller.update(ref, meas, 0.01) == before
