"""Named controller presets: the law's presets, and the service config takes one by name."""

from __future__ import annotations

import pytest

from controller_service.law.presets import CONTROLLER_PRESETS, controller_preset
from controller_service.law.validation import ValidationError
from controller_service.service.config import ServiceConfig


def test_the_presets_are_the_same_law_with_positive_gains() -> None:
    assert CONTROLLER_PRESETS["paper"].gains.k1 == 2.0 and CONTROLLER_PRESETS["paper"].robust.N_force_N == 0.0
    tuned = controller_preset("tuned")
    assert all(getattr(tuned.gains, k) > 0 for k in ("k1", "k2", "k3", "k4", "a"))
    assert tuned.d_hat0_m == 0.2 and tuned.phi_hat0 == (0.8, 1.5, 0.3)  # the paper's initial estimates
    with pytest.raises(ValueError, match="allowed"):
        controller_preset("fastest")


def test_the_service_config_takes_a_preset_and_overrides_on_top() -> None:
    config = ServiceConfig.from_dict({"controller": {"preset": "tuned"}})
    assert config.controller == CONTROLLER_PRESETS["tuned"]
    config = ServiceConfig.from_dict({"controller": {"preset": "tuned", "tau_max_Nm": 5.0, "gains": {"k1": 3.0}}})
    assert config.controller.tau_max_Nm == 5.0  # type: ignore[union-attr]
    assert config.controller.gains.k1 == 3.0  # type: ignore[union-attr]
    assert config.controller.gains.k3 == CONTROLLER_PRESETS["tuned"].gains.k3  # type: ignore[union-attr]


@pytest.mark.parametrize(
    ("table", "key"),
    [
        ({"preset": "fastest"}, "controller.preset"),
        ({"kind": "fierro-lewis", "preset": "tuned"}, "controller.preset"),
        ({"preset": "tuned", "gains": {"k1": -1.0}}, "controller.gains.k1"),
    ],
)
def test_a_bad_preset_entry_names_its_key(table: dict[str, object], key: str) -> None:
    with pytest.raises(ValidationError) as info:
        ServiceConfig.from_dict({"controller": table})
    assert info.value.field == key
