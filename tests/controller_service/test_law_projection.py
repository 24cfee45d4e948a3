"""Bounded estimates (docs/adaptation.md): the projection of (28), (29) onto bounds of physical
plausibility (its effect on the Lyapunov function (30): test_law_adaptive), the freeze on
saturation, and the defaults of every shipped preset."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from controller_service.law import AdaptiveConfig, AdaptiveController, AdaptiveGains, KnownOffsetConfig, Projection
from controller_service.law.params import PROJECTION_OFF
from controller_service.law.projection import at_bounds, project_phi_hat
from controller_service.law.reference import make_reference
from controller_service.law.types import Measurement
from robot_sim.scenario import SCENARIO_PRESETS, scenario_preset

BOX = Projection(d_min_m=0.0, d_max_m=0.5, phi_min=(0.5, 0.2, 0.0), phi_max=(10.0, 4.0, 2.0), yaw_inertia_min_kgm2=0.5)


def _norm(u: tuple[float, ...], v: tuple[float, ...], gamma: tuple[float, ...]) -> float:
    """The Gamma^-1 norm of u - v (the phi part of (30))."""
    return math.sqrt(sum((a - b) ** 2 / g for a, b, g in zip(u, v, gamma)))


FEASIBLE_TOL = 1e-12


def _feasible(p: tuple[float, float, float], box: Projection) -> bool:
    tol = FEASIBLE_TOL
    return all(box.phi_min[i] - tol <= p[i] <= box.phi_max[i] + tol for i in range(3)) and (
        p[1] - p[2] >= box.yaw_inertia_min_kgm2 - tol
    )


coordinate = st.floats(-50.0, 50.0)


@settings(max_examples=300, deadline=None)
@example(x=(1.0, 1.0, -1.175494351e-38), star=(1.0, 1.0, 0.0), gamma=(1.0, 1.0, 1.0))  # found by hypothesis
@given(
    x=st.tuples(coordinate, coordinate, coordinate),
    star=st.tuples(st.floats(0.5, 10.0), st.floats(0.2, 4.0), st.floats(0.0, 2.0)),
    gamma=st.tuples(st.floats(0.01, 100.0), st.floats(0.01, 100.0), st.floats(0.01, 100.0)),
)
def test_projection_is_feasible_and_never_moves_away_from_a_feasible_point(x, star, gamma) -> None:
    """Non-expansive in the Gamma^-1 norm towards every point of the set: with the true phi inside,
    projecting never increases phi_tilde^T Gamma^-1 phi_tilde, the step the proof of Theorem 2 needs."""
    p = project_phi_hat(x, gamma, BOX)
    assert _feasible(p, BOX)
    if _feasible(x, BOX):  # feasible within the tolerance: at most clamped onto the exact bounds
        assert p == pytest.approx(x, rel=0.0, abs=FEASIBLE_TOL)
    if _feasible(star, BOX):
        assert _norm(p, star, gamma) <= _norm(x, star, gamma) + 1e-9


def test_projection_is_the_nearest_feasible_point() -> None:
    """Against a brute-force search on a fine grid of the feasible (phi_2, phi_3) set."""
    gamma = (1.0, 0.5, 3.0)
    grid2, grid3 = np.meshgrid(np.linspace(0.2, 4.0, 381), np.linspace(0.0, 2.0, 201))
    ok = grid2 - grid3 >= BOX.yaw_inertia_min_kgm2
    for x in [(1.0, 0.3, 1.9), (1.0, -3.0, 5.0), (1.0, 0.6, 0.4), (1.0, 9.0, -1.0)]:
        p = project_phi_hat(x, gamma, BOX)
        cost = (grid2 - x[1]) ** 2 / gamma[1] + (grid3 - x[2]) ** 2 / gamma[2]
        best = np.min(np.where(ok, cost, np.inf))
        assert (p[1] - x[1]) ** 2 / gamma[1] + (p[2] - x[2]) ** 2 / gamma[2] <= best + 1e-9


def test_a_saturated_update_freezes_the_adaptation() -> None:
    ref = make_reference("slow-circle", 0.05).sample(0.0)
    meas = Measurement(ref.x_m + 0.3, ref.y_m - 0.2, ref.theta_rad + 0.4, 0.0, 2.0)
    law = scenario_preset("slow-circle").resolved_controller_config()
    free = AdaptiveController(law)
    out = free.update(ref, meas, 1e-3)
    assert (free.d_hat, free.phi_hat) != (law.d_hat0_m, law.phi_hat0)
    limit = 0.5 * max(abs(out.tau_right_Nm), abs(out.tau_left_Nm))
    saturated = AdaptiveController(replace(law, tau_max_Nm=limit))
    clipped = saturated.update(ref, meas, 1e-3)
    assert max(abs(clipped.tau_right_Nm), abs(clipped.tau_left_Nm)) == limit
    assert (saturated.d_hat, saturated.phi_hat) == (law.d_hat0_m, law.phi_hat0)


@pytest.mark.parametrize("name", sorted(SCENARIO_PRESETS))
@pytest.mark.parametrize("kind", ["adaptive", "known-offset"])
def test_every_preset_bounds_its_estimates_around_the_true_robot(name: str, kind: str) -> None:
    scenario = scenario_preset(name, kind)
    config = scenario.resolved_controller_config()
    law = config.law if isinstance(config, KnownOffsetConfig) else config
    assert isinstance(law, AdaptiveConfig) and law.projection is not None
    plant = scenario.plant
    phi = (plant.m_kg, plant.I_kgm2, plant.m_kg * plant.d_m**2)
    assert law.projection.contains(plant.d_m, phi)
    assert law.projection.contains(law.d_hat0_m, law.phi_hat0)
    assert not at_bounds(plant.d_m, phi, law.projection)  # inside, not on a bound


@pytest.mark.parametrize(
    ("d_hat", "phi_hat", "adapt_d", "expected"),
    [
        (0.25, (5.0, 2.0, 1.0), True, ()),  # strictly inside
        (0.0, (5.0, 2.0, 1.0), True, ("d_hat",)),
        (0.5, (5.0, 2.0, 1.0), False, ()),  # d_hat known: its bound is not the law's
        (0.25, (0.5, 2.0, 1.0), True, ("phi_hat[0]",)),
        (0.25, (10.0, 4.0, 2.0), True, ("phi_hat[0]", "phi_hat[1]", "phi_hat[2]")),
        (0.25, (5.0, 1.5, 1.0), True, ("phi_hat[1]-phi_hat[2]",)),  # on the half-plane J_min
        (0.25, (5.0, 1.4, 1.0), True, ("phi_hat[1]-phi_hat[2]",)),  # beyond it
        (0.6, (11.0, 2.0, 1.0), True, ()),  # outside the box is not on a bound (the projection never leaves one there)
        (math.nan, (5.0, 2.0, 1.0), True, ()),
    ],
)
def test_at_bounds_names_the_estimates_on_a_bound(
    d_hat: float, phi_hat: tuple[float, float, float], adapt_d: bool, expected: tuple[str, ...]
) -> None:
    assert at_bounds(d_hat, phi_hat, BOX, adapt_d) == expected


def test_the_default_law_is_bounded_and_off_is_explicit() -> None:
    config = AdaptiveConfig()
    assert config.projection == Projection()
    assert config.projection.contains(0.25, (20.0, 5.0, 1.25))  # the paper's robot
    off = replace(config, projection=None)
    assert off.to_dict()["projection"] == PROJECTION_OFF
    assert AdaptiveConfig.from_dict(json.loads(json.dumps(off.to_dict()))) == off
    assert AdaptiveConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config
    known = KnownOffsetConfig(law=off)
    assert KnownOffsetConfig.from_dict(json.loads(json.dumps(known.to_dict()))) == known


@pytest.mark.parametrize(
    ("build", "field"),
    [
        (lambda: AdaptiveConfig(projection=7), "projection"),  # type: ignore[arg-type]
        (lambda: AdaptiveConfig(gains=AdaptiveGains(gamma=((1.0, 0.1, 0.0), (0.1, 1.0, 0.0), (0.0, 0.0, 1.0)))), "gains.gamma"),
        (lambda: AdaptiveConfig(phi_hat0=(1.0, 0.5, 0.495)), "phi_hat0"),  # I - m d^2 below its bound
        (lambda: Projection(yaw_inertia_min_kgm2=-1.0), "yaw_inertia_min_kgm2"),
        (lambda: Projection(phi_max=(1.0, 1.0, 1.0), yaw_inertia_min_kgm2=2.0), "yaw_inertia_min_kgm2"),
    ],
)
def test_bad_projection_raises_naming_the_field(build, field: str) -> None:
    with pytest.raises(ValueError, match="out of range") as info:
        build()
    assert str(info.value).startswith(field)
