"""Parameter validation, config round trips and the controller factory."""

from __future__ import annotations

import json
import math

import pytest

from controller_service.law import (
    CONFIG_TYPES,
    AdaptiveConfig,
    AdaptiveGains,
    FierroLewisConfig,
    KnownOffsetConfig,
    Projection,
    RobotGeometry,
    RobustTerm,
    make_controller,
)
from controller_service.law.params import cholesky3
from robot_sim.scenario import SCENARIO_PRESETS, Scenario, scenario_preset


@pytest.mark.parametrize(
    ("build", "field"),
    [
        (lambda: RobotGeometry(r_m=0.0), "r_m"),
        (lambda: RobotGeometry(R_m=-1.0), "R_m"),
        (lambda: AdaptiveGains(k1=0.0), "k1"),
        (lambda: AdaptiveGains(k2=-0.5), "k2"),
        (lambda: AdaptiveGains(k3=math.nan), "k3"),
        (lambda: AdaptiveGains(k4=math.inf), "k4"),
        (lambda: AdaptiveGains(a=0.0), "a"),
        (lambda: AdaptiveGains(gamma=(1.0, -1.0, 1.0)), "gamma"),
        (lambda: AdaptiveGains(gamma=((1.0, 2.0, 0.0), (2.0, 1.0, 0.0), (0.0, 0.0, 1.0))), "gamma"),
        (lambda: AdaptiveGains(gamma=((1.0, 0.1, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))), "gamma"),
        (lambda: AdaptiveGains(gamma=((1.0, 0.0), (0.0, 1.0))), "gamma"),
        (lambda: RobustTerm(N_force_N=-1.0), "N_force_N"),
        (lambda: RobustTerm(boundary_layer_w_radps=math.nan), "boundary_layer_w_radps"),
        (lambda: Projection(d_min_m=0.3, d_max_m=0.2), "d_max_m"),
        (lambda: Projection(phi_min=(1.0, 1.0, 1.0), phi_max=(2.0, 0.5, 2.0)), "phi_max[1]"),
        (lambda: AdaptiveConfig(tau_max_Nm=0.0), "tau_max_Nm"),
        (lambda: AdaptiveConfig(d_hat_law="typo"), "d_hat_law"),  # type: ignore[arg-type]
        (lambda: AdaptiveConfig(phi_hat0=(1.0, 2.0)), "phi_hat0"),
        (lambda: AdaptiveConfig(d_hat0_m=0.9, projection=Projection()), "d_hat0_m"),
        (lambda: KnownOffsetConfig(d_m=math.inf), "d_m"),
        (lambda: FierroLewisConfig(m_kg=20.0, I_kgm2=1.0, d_m=0.25), "I_kgm2"),
        (lambda: FierroLewisConfig(ky=0.0), "ky"),
    ],
)
def test_bad_value_raises_naming_the_field(build, field: str) -> None:
    with pytest.raises(ValueError, match=r"out of range|allowed") as info:
        build()
    assert str(info.value).startswith(field)


def test_gamma_diagonal_shorthand_and_cholesky() -> None:
    gains = AdaptiveGains(gamma=(0.8, 1.5, 0.3))
    assert gains.gamma == ((0.8, 0.0, 0.0), (0.0, 1.5, 0.0), (0.0, 0.0, 0.3))
    a = ((4.0, 2.0, 0.4), (2.0, 5.0, 1.0), (0.4, 1.0, 3.0))
    L = cholesky3(a)
    assert L is not None
    for i in range(3):
        for j in range(3):
            assert sum(L[i][k] * L[j][k] for k in range(3)) == pytest.approx(a[i][j])
    assert cholesky3(((1.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 1.0))) is None


@pytest.mark.parametrize("kind", sorted(CONFIG_TYPES))
def test_config_round_trips_through_json(kind: str) -> None:
    cls = CONFIG_TYPES[kind]
    config = cls()
    assert cls.from_dict(json.loads(json.dumps(config.to_dict()))) == config
    controller = make_controller(kind, config.to_dict())
    assert controller.name == kind


def test_config_with_projection_and_saturation_round_trips() -> None:
    config = AdaptiveConfig(tau_max_Nm=5.0, projection=Projection(), gains=AdaptiveGains(gamma=(2.0, 1.0, 0.5)))
    assert AdaptiveConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config


def test_unknown_keys_and_kinds_are_rejected() -> None:
    with pytest.raises(ValueError, match="known keys"):
        AdaptiveConfig.from_dict({"k1": 2.0})
    with pytest.raises(ValueError, match="known keys"):
        AdaptiveConfig.from_dict({"gains": {"k5": 1.0}})
    with pytest.raises(ValueError, match="kind = "):
        make_controller("pid")
    with pytest.raises(ValueError, match="a FierroLewisConfig"):
        make_controller("fierro-lewis", AdaptiveConfig())


@pytest.mark.parametrize("name", sorted(SCENARIO_PRESETS))
@pytest.mark.parametrize("kind", sorted(CONFIG_TYPES))
def test_scenario_round_trips_through_json(name: str, kind: str) -> None:
    scenario = scenario_preset(name, kind)
    assert Scenario.from_dict(json.loads(json.dumps(scenario.to_dict()))) == scenario
    assert scenario.make_controller().name == kind


def test_scenario_validation() -> None:
    with pytest.raises(ValueError, match="control_period_s"):
        Scenario(control_period_s=0.0)
    with pytest.raises(ValueError, match="reference"):
        Scenario(reference="square")
    with pytest.raises(ValueError, match="known keys"):
        Scenario.from_dict({"plant": {"mass": 3.0}})
    with pytest.raises(ValueError, match="kind = "):
        Scenario(controller="pid")
