"""A closed-loop scenario: plant, initial state, reference, controller, control period, duration.

Shared by the simulation, the paper reproduction, the service and the HIL rig. ``to_dict`` /
``from_dict`` round-trip through TOML/JSON (unknown keys and bad values raise
``controller_service.law.validation.ValidationError`` naming the key's path).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

from controller_service.law import (
    AdaptiveConfig,
    ControllerConfig,
    FierroLewisConfig,
    KnownOffsetConfig,
    Projection,
    RobotGeometry,
    TrackingController,
    controller_config,
    make_controller,
    make_reference,
)
from controller_service.law.reference import ConstantInputReference, FigureEightReference
from controller_service.law.validation import ValidationError, check_keys, check_real, check_table, check_vector
from fmu_plant.model import PlantParams, PlantState

Pose = tuple[float, float, float]


def default_controller_config(kind: str, plant: PlantParams) -> ControllerConfig:
    """The kind's default config on ``plant``: the paper's gains and estimates, geometry from the plant;
    the baselines' "known" parameters (d for [18]; m, I, d for Fierro-Lewis) are the plant's true ones."""
    geometry = RobotGeometry(r_m=plant.r_m, R_m=plant.R_m)
    law = AdaptiveConfig(geometry=geometry)
    if kind == "adaptive":
        return law
    if kind == "known-offset":
        return KnownOffsetConfig(law=law, d_m=plant.d_m)
    baseline = controller_config(kind)
    if not isinstance(baseline, FierroLewisConfig):
        raise ValueError(f"controller = {kind!r} is out of range (allowed: 'adaptive', 'known-offset', 'fierro-lewis')")
    return replace(baseline, geometry=geometry, m_kg=plant.m_kg, I_kgm2=plant.I_kgm2, d_m=plant.d_m)


@dataclass(frozen=True)
class Scenario:
    """One closed loop.

    ``reference`` names a preset of ``REFERENCE_PRESETS``; ``reference_pose0`` (x [m], y [m],
    theta [rad]) places the reference's mass center at t = 0 (None: the preset's own placement, M_r(0)
    at the origin with heading 0); ``reference_d_m`` is the reference robot's offset (None: the
    plant's d, as in the paper). ``controller_config`` None means ``default_controller_config``.
    ``control_period_s`` is the zero-order-hold period [s], ``duration_s`` the simulated time [s].
    """

    name: str = "paper-circle"
    plant: PlantParams = field(default_factory=PlantParams)
    initial_state: PlantState = field(default_factory=lambda: PlantState(0.1, -0.1, 0.1, 10.0, 10.0))
    reference: str = "paper-circle"
    reference_pose0: Pose | None = None
    reference_d_m: float | None = None
    controller: str = "adaptive"
    controller_config: ControllerConfig | None = None
    control_period_s: float = 1e-3
    duration_s: float = 100.0

    def __post_init__(self) -> None:
        for name in ("control_period_s", "duration_s"):
            object.__setattr__(self, name, check_real(name, getattr(self, name), 0.0, lo_open=True))
        if self.reference_pose0 is not None:
            object.__setattr__(self, "reference_pose0", check_vector("reference_pose0", self.reference_pose0, 3))
        if self.reference_d_m is not None:
            object.__setattr__(self, "reference_d_m", check_real("reference_d_m", self.reference_d_m))
        # Resolves and validates the kind and its config (raises ValueError naming the kind).
        object.__setattr__(self, "controller_config", self.resolved_controller_config())
        self.make_reference()

    def resolved_controller_config(self) -> ControllerConfig:
        """The controller config actually used (the explicit one, or the default for the plant)."""
        if self.controller_config is None:
            controller_config(self.controller)  # validates the kind
            return default_controller_config(self.controller, self.plant)
        return controller_config(self.controller, self.controller_config)

    def make_reference(self) -> ConstantInputReference | FigureEightReference:
        """The reference robot of this scenario."""
        d_ref = self.plant.d_m if self.reference_d_m is None else self.reference_d_m
        return make_reference(self.reference, d_ref, self.reference_pose0)

    def make_controller(self) -> TrackingController:
        """A fresh controller of this scenario."""
        return make_controller(self.controller, self.controller_config)

    def to_dict(self) -> dict[str, Any]:
        """A plain dict (TOML/JSON-ready; inf and None values are left out)."""
        out: dict[str, Any] = {
            "name": self.name,
            "plant": {k: v for k, v in asdict(self.plant).items() if v != math.inf},
            "initial_state": asdict(self.initial_state),
            "reference": self.reference,
            "controller": self.controller,
            "controller_config": self.controller_config.to_dict(),  # type: ignore[union-attr]
            "control_period_s": self.control_period_s,
            "duration_s": self.duration_s,
        }
        if self.reference_pose0 is not None:
            out["reference_pose0"] = list(self.reference_pose0)
        if self.reference_d_m is not None:
            out["reference_d_m"] = self.reference_d_m
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Scenario:
        """Inverse of ``to_dict``; missing keys take the defaults, unknown keys raise ValueError."""
        check_keys(check_table("Scenario", data), [f.name for f in fields(cls)])
        kwargs = dict(data)
        for key, sub in (("plant", PlantParams), ("initial_state", PlantState)):
            if key in kwargs:
                check_keys(check_table(key, kwargs[key]), [f.name for f in fields(sub)], prefix=key)
                kwargs[key] = sub(**kwargs[key])
        if isinstance(kwargs.get("controller_config"), Mapping):
            try:
                kwargs["controller_config"] = controller_config(kwargs.get("controller", "adaptive"), kwargs["controller_config"])
            except ValidationError as error:
                raise error.within("controller_config") from None
        if kwargs.get("reference_pose0") is not None:
            kwargs["reference_pose0"] = tuple(kwargs["reference_pose0"])
        return cls(**kwargs)


# A small indoor robot (order of a TurtleBot-class base): I - m d^2 = 0.0375 kg m^2.
SMALL_ROBOT = PlantParams(m_kg=5.0, I_kgm2=0.05, d_m=0.05, R_m=0.12, r_m=0.035)
_SMALL_GEOMETRY = RobotGeometry(r_m=SMALL_ROBOT.r_m, R_m=SMALL_ROBOT.R_m)
# Plausible for that robot: 0 <= d <= R, 0.5 kg <= m <= 50 kg, I <= 1 kg m^2, m d^2 <= 0.5 kg m^2
# (m_max R^2 = 0.72), I - m d^2 >= 0.001 kg m^2 (Projection; docs/adaptation.md).
_SMALL_PROJECTION = Projection(
    d_min_m=0.0, d_max_m=SMALL_ROBOT.R_m, phi_min=(0.5, 0.001, 0.0), phi_max=(50.0, 1.0, 0.5), yaw_inertia_min_kgm2=0.001
)
_SMALL_LAW = AdaptiveConfig(geometry=_SMALL_GEOMETRY, d_hat0_m=0.03, phi_hat0=(4.0, 0.04, 0.01), projection=_SMALL_PROJECTION)
_SMALL_ROBOT_CONFIGS: dict[str, ControllerConfig] = {
    "adaptive": _SMALL_LAW,
    "known-offset": KnownOffsetConfig(law=_SMALL_LAW, d_m=SMALL_ROBOT.d_m),
    # Kanayama gains for v_r ~ 0.5 m/s: v_r sqrt(ky) = 1 rad/s, critically damped.
    "fierro-lewis": FierroLewisConfig(
        geometry=_SMALL_GEOMETRY, m_kg=SMALL_ROBOT.m_kg, I_kgm2=SMALL_ROBOT.I_kgm2, d_m=SMALL_ROBOT.d_m, ky=4.0, kth=4.0
    ),
}
_SMALL_START = PlantState(0.1, -0.1, 0.1, 0.0, 0.0)

SCENARIO_PRESETS: dict[str, Scenario] = {
    # The paper's Section 4 under the default reading (docs/paper-reproduction.md).
    "paper-circle": Scenario(),
    "slow-circle": Scenario(
        name="slow-circle",
        plant=SMALL_ROBOT,
        initial_state=_SMALL_START,
        reference="slow-circle",
        controller_config=_SMALL_LAW,
        duration_s=60.0,
    ),
    "figure-eight": Scenario(
        name="figure-eight",
        plant=SMALL_ROBOT,
        initial_state=_SMALL_START,
        reference="figure-eight",
        controller_config=_SMALL_LAW,
        duration_s=60.0,
    ),
}
"""Closed loops with the proposed controller; ``scenario_preset`` swaps in a baseline."""


def scenario_preset(name: str, controller: str = "adaptive") -> Scenario:
    """The preset ``name`` with the controller ``controller`` and its config for that preset's robot.

    On the paper's plant the baselines get ``default_controller_config``; on the small robot, the
    configs of ``_SMALL_ROBOT_CONFIGS`` (same gains and estimates as the proposed law, true parameters).
    """
    try:
        base = SCENARIO_PRESETS[name]
    except KeyError:
        raise ValidationError("scenario", name, "one of " + ", ".join(sorted(SCENARIO_PRESETS))) from None
    if base.plant == SMALL_ROBOT:
        controller_config(controller)  # validates the kind
        config = _SMALL_ROBOT_CONFIGS[controller]
    else:
        config = None
    return replace(base, controller=controller, controller_config=config)
