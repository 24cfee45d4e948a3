"""The sweep spec is validated like the service config: every error names the key."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from robot_sweep.sample import draw_samples, scenario_for
from robot_sweep.spec import SpecError, SweepSpec

FIXED = {"distribution": "fixed", "value": 1.0}
EXAMPLES = sorted((Path(__file__).resolve().parents[2] / "examples").glob("*.toml"))


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_the_examples_are_valid_specs(path: Path) -> None:
    spec = SweepSpec.from_toml(path)
    assert spec.samples >= 1 and spec.parameters


def _set(doc: dict[str, Any], dotted: str, value: Any) -> None:
    *parents, leaf = dotted.split("/")
    node = doc
    for p in parents:
        node = node.setdefault(p, {})
    node[leaf] = value


@pytest.mark.parametrize(
    ("path", "value", "key"),
    [
        ("sweep/samples", 0, "sweep.samples"),
        ("sweep/samples", 2.5, "sweep.samples"),
        ("sweep/sampling", "grid", "sweep.sampling"),
        ("sweep/backend", "gpu", "sweep.backend"),
        ("sweep/colour", "red", "sweep.colour"),
        ("scenario/preset", "moon", "scenario.preset"),
        ("scenario/duration_s", -1.0, "scenario.duration_s"),
        ("scenario/control_period_s", 0.0, "scenario.control_period_s"),
        ("controller/preset", "fastest", "controller.preset"),
        ("controller/gains", {"k1": -2.0}, "controller.gains.k1"),
        ("criteria/threshold", 0.0, "criteria.threshold"),
        ("criteria/tau_bound_Nm", math.inf, "criteria.tau_bound_Nm"),
        ("parameters/plant.mass", {"distribution": "fixed", "value": 1.0}, "parameters.plant.mass"),
        ("parameters/wheel.m_kg", {"distribution": "fixed", "value": 1.0}, "parameters.wheel.m_kg"),
        ("parameters/plant.m_kg", {"distribution": "beta", "low": 1.0}, "parameters.plant.m_kg.distribution"),
        ("parameters/plant.m_kg", {"distribution": "uniform", "low": 3.0}, "parameters.plant.m_kg.high"),
        ("parameters/plant.m_kg", {"distribution": "uniform", "low": 3.0, "high": 2.0}, "parameters.plant.m_kg.high"),
        ("parameters/plant.m_kg", {"distribution": "normal", "mean": 20.0, "std": -1.0}, "parameters.plant.m_kg.std"),
        ("parameters/plant.m_kg", {"distribution": "choice", "values": []}, "parameters.plant.m_kg.values"),
        ("parameters/plant.m_kg", {"distribution": "fixed", "value": 1.0, "extra": 2}, "parameters.plant.m_kg.extra"),
        ("parameters/link.loss_probability", {"distribution": "fixed", "value": 1.5}, "parameters.link.loss_probability.value"),
        ("tune/bounds", {}, "tune.bounds"),
        ("tune/bounds", {"gains.k1": [2.0]}, "tune.bounds.gains.k1"),
        ("tune/quantile", 1.5, "tune.quantile"),
        ("extra/x", 1, "extra"),
        ("sweep/samples", 10_000_000, "sweep.samples"),
        ("parameters/controller.gains.kk1", FIXED, "parameters.controller.gains.kk1"),
        ("parameters/controller.gains.gamma.3.0", FIXED, "parameters.controller.gains.gamma.3.0"),
        ("parameters/controller.gains", FIXED, "parameters.controller.gains"),
        ("parameters/controller.gains.k1.x", FIXED, "parameters.controller.gains.k1.x"),
        ("parameters/controller.d_hat_law", FIXED, "parameters.controller.d_hat_law"),
        ("tune/bounds", {"gains.zz": [1.0, 2.0]}, "tune.bounds.gains.zz"),
        ("tune/bounds", {"gains.k1": [1.0, 2.0], "robust.N": [0.1, 1.0]}, "tune.bounds.robust.N"),
        ("scenario/control_period_s", 1e-12, "scenario.control_period_s"),
        ("scenario/control_period_s", 2.0, "scenario.control_period_s"),
        ("scenario/control_period_s", 0.9, "scenario.control_period_s"),  # > duration_s = 0.5 (set below)
        ("scenario/duration_s", 2000.0, "scenario.duration_s"),  # 2 10^6 cycles at 1 ms
    ],
)
def test_a_bad_entry_names_its_key(make_doc: Callable[..., dict[str, Any]], path: str, value: Any, key: str) -> None:
    doc = make_doc()
    if path.startswith("tune/") and path != "tune/bounds":
        doc["tune"] = {"bounds": {"gains.k1": [1.0, 2.0]}}
    _set(doc, path, value)
    if value == 0.9:
        doc["scenario"]["duration_s"] = 0.5
    with pytest.raises(SpecError) as info:
        SweepSpec.from_dict(doc)
    assert info.value.field == key
    assert key in str(info.value)


def test_an_unreadable_or_malformed_file_is_a_spec_error(tmp_path: Path) -> None:
    with pytest.raises(SpecError, match="readable"):
        SweepSpec.from_toml(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[sweep\n")
    with pytest.raises(SpecError, match="valid TOML"):
        SweepSpec.from_toml(bad)


@pytest.mark.parametrize("sampling", ["random", "lhs", "sobol"])
def test_samples_follow_their_distributions_and_are_reproducible(make_doc: Callable[..., dict[str, Any]], sampling: str) -> None:
    spec = SweepSpec.from_dict(make_doc(samples=64, sampling=sampling))
    samples = draw_samples(spec)
    assert samples == draw_samples(spec)  # same seed, same samples
    assert draw_samples(SweepSpec.from_dict(make_doc(samples=64, sampling=sampling, seed=2))) != samples
    m = [dict(s.values)["plant.m_kg"] for s in samples]
    assert min(m) >= 14.0 and max(m) <= 26.0 and max(m) - min(m) > 9.0
    assert {dict(s.values)["plant.viscous_Nms"] for s in samples} == {0.0, 0.001, 0.002}
    assert {dict(s.values)["sensor.position_noise_std_m"] for s in samples} == {0.0003}
    if sampling == "lhs":  # one point per stratum of each coordinate
        assert sorted(int((x - 14.0) / 12.0 * 64) for x in m) == list(range(64))
    assert len({s.seed for s in samples}) == 64


def test_a_sample_sets_plant_controller_sensor_and_link(make_doc: Callable[..., dict[str, Any]]) -> None:
    spec = SweepSpec.from_dict(make_doc())
    values = (
        ("plant.m_kg", 21.0),
        ("initial_state.theta_rad", 0.2),
        ("controller.gains.k1", 7.0),
        ("controller.gains.gamma.1.1", 3.0),
        ("sensor.speed_noise_std", 0.01),
        ("link.loss_probability", 0.1),
    )
    scenario, sensor, link = scenario_for(spec, values, 5)
    law: Any = scenario.controller_config
    assert scenario.plant.m_kg == 21.0 and scenario.plant.dist_seed == 5
    assert scenario.initial_state.theta_rad == 0.2
    assert law.gains.k1 == 7.0 and law.gains.gamma[1][1] == 3.0
    assert sensor.speed_noise_std == 0.01 and link.loss_probability == 0.1
    assert scenario.duration_s == 1.0


def test_known_controller_paths_are_listed_when_one_is_unknown(make_doc: Callable[..., dict[str, Any]]) -> None:
    doc = make_doc()
    doc["parameters"]["controller.gains.kk1"] = {"distribution": "fixed", "value": 1.0}
    with pytest.raises(SpecError, match="known: k1, k2, k3, k4, a, gamma"):
        SweepSpec.from_dict(doc)


@pytest.mark.parametrize(
    ("scenario", "key", "allowed"),
    [
        ({"control_period_s": 1e-5, "duration_s": 1.0}, "scenario.control_period_s", "[0.0001, 1]"),
        ({"control_period_s": 0.001}, None, None),  # the hil example's 1 kHz: accepted
    ],
)
def test_the_hil_backend_needs_a_period_the_service_accepts(
    make_doc: Callable[..., dict[str, Any]], scenario: dict[str, Any], key: str | None, allowed: str | None
) -> None:
    doc = make_doc(backend="hil")
    doc["parameters"] = {k: v for k, v in doc["parameters"].items() if k.startswith(("plant.", "initial_state."))}
    doc["scenario"].update(scenario)
    if key is None:
        assert SweepSpec.from_dict(doc).backend == "hil"
        return
    with pytest.raises(SpecError) as info:
        SweepSpec.from_dict(doc)
    assert info.value.field == key and allowed is not None and allowed in str(info.value)


def test_a_preset_period_and_duration_are_checked_too(make_doc: Callable[..., dict[str, Any]]) -> None:
    doc = make_doc()
    del doc["scenario"]["duration_s"]  # the preset's 100 s
    doc["scenario"]["control_period_s"] = 1e-5  # 10^7 cycles
    with pytest.raises(SpecError) as info:
        SweepSpec.from_dict(doc)
    assert info.value.field == "scenario.control_period_s" and "1000000 cycles" in str(info.value)
