"""The tracking law of Hu & Wang (2011) and its baselines: pure math, no I/O, no clocks, no CAN.

``make_controller(kind, config)`` builds any of the three controllers behind the one
``TrackingController`` interface:

* ``"adaptive"``: the proposed law (21), (27), (28), (29), config ``AdaptiveConfig``;
* ``"known-offset"``: the law of the paper's reference [18] (d known), config ``KnownOffsetConfig``;
* ``"fierro-lewis"``: Fierro & Lewis (1995) backstepping with known parameters, config ``FierroLewisConfig``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from controller_service.law.adaptive import AdaptiveController, KnownOffsetController
from controller_service.law.baselines import FierroLewisController
from controller_service.law.params import (
    AdaptiveConfig,
    AdaptiveGains,
    ControllerConfig,
    FierroLewisConfig,
    KnownOffsetConfig,
    Projection,
    RobotGeometry,
    RobustTerm,
)
from controller_service.law.reference import REFERENCE_PRESETS, Reference, make_reference
from controller_service.law.types import ControlOutput, Measurement, ReferenceSample, TrackingController
from controller_service.law.validation import ValidationError, check, check_choice

CONFIG_TYPES: dict[str, type[AdaptiveConfig] | type[KnownOffsetConfig] | type[FierroLewisConfig]] = {
    "adaptive": AdaptiveConfig,
    "known-offset": KnownOffsetConfig,
    "fierro-lewis": FierroLewisConfig,
}

_CONTROLLERS: dict[str, Callable[[Any], TrackingController]] = {
    "adaptive": AdaptiveController,
    "known-offset": KnownOffsetController,
    "fierro-lewis": FierroLewisController,
}


def controller_config(kind: str, config: ControllerConfig | Mapping[str, Any] | None = None) -> ControllerConfig:
    """The config object for ``kind``: ``config`` itself, parsed from a mapping (TOML/JSON), or the defaults."""
    check_choice("kind", kind, sorted(CONFIG_TYPES))
    cls = CONFIG_TYPES[kind]
    if config is None:
        return cls()
    if isinstance(config, Mapping):
        return cls.from_dict(config)
    check("config", config, isinstance(config, cls), f"a {cls.__name__} (kind {kind!r})")
    return config


def make_controller(kind: str, config: ControllerConfig | Mapping[str, Any] | None = None) -> TrackingController:
    """A fresh controller of ``kind`` ("adaptive", "known-offset", "fierro-lewis").

    ``config`` is the kind's config dataclass, a mapping of its fields (nested mappings for nested
    configs), or None for the defaults (the paper's Section 4).
    """
    resolved = controller_config(kind, config)
    return _CONTROLLERS[kind](resolved)


__all__ = [
    "CONFIG_TYPES",
    "REFERENCE_PRESETS",
    "AdaptiveConfig",
    "AdaptiveController",
    "AdaptiveGains",
    "ControlOutput",
    "ControllerConfig",
    "FierroLewisConfig",
    "FierroLewisController",
    "KnownOffsetConfig",
    "KnownOffsetController",
    "Measurement",
    "Projection",
    "Reference",
    "ReferenceSample",
    "RobotGeometry",
    "RobustTerm",
    "TrackingController",
    "ValidationError",
    "controller_config",
    "make_controller",
    "make_reference",
]
