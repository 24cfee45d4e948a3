"""``robot-sweep tune``: differential evolution on Dask improves on its start and writes a preset."""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from controller_service.law import AdaptiveConfig
from controller_service.law.presets import CONTROLLER_PRESETS
from robot_sweep.sample import draw_samples
from robot_sweep.spec import SweepSpec
from robot_sweep.tune import evaluate, tune, tuned_config, write_preset

REPO = Path(__file__).resolve().parents[2]


def test_the_search_beats_its_start_and_writes_a_preset(
    client: Any, make_doc: Callable[..., dict[str, Any]], tmp_path: Path
) -> None:
    doc = make_doc()
    doc["controller"] = {"preset": "tuned", "gains": {"k1": 1.0, "k2": 1.0}}  # a slow start
    doc["scenario"]["duration_s"] = 3.0
    doc["tune"] = {
        "plants": 2,
        "generations": 2,
        "population": 3,
        "seed": 3,
        "bounds": {"gains.k1": [0.5, 20.0], "gains.k2": [0.5, 20.0]},
    }
    spec = SweepSpec.from_dict(doc)
    assert spec.tune is not None
    plants = draw_samples(spec, n=spec.tune.plants, seed=spec.tune.seed)
    start = evaluate(spec, plants, ())
    best = tune(spec, client, progress=False)
    assert best.score < start.score
    assert {p for p, _ in best.values} == {"gains.k1", "gains.k2"}
    assert all(0.5 <= v <= 20.0 for _, v in best.values)
    config = tuned_config(spec, best)
    assert config.gains.k1 == pytest.approx(dict(best.values)["gains.k1"])
    assert config.gains.k3 == CONTROLLER_PRESETS["tuned"].gains.k3  # untouched gains stay
    written = tomllib.loads(write_preset(spec, best, "mine", tmp_path, source="spec.toml").read_text())
    assert written["name"] == "mine" and written["score"]["score"] == best.score
    assert AdaptiveConfig.from_dict(written["config"]) == config


def test_the_shipped_tuned_preset_is_the_one_the_tuner_wrote() -> None:
    doc = tomllib.loads((REPO / "docs" / "sweep" / "tuned.toml").read_text())
    assert doc["name"] == "tuned"
    assert AdaptiveConfig.from_dict(doc["config"]) == CONTROLLER_PRESETS["tuned"]
