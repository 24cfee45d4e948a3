"""RobotController.fmu's variables: one table in value-reference order, and the parameter -> config map.

Shipped in the FMU (standard library and the law only). The slave registers the variables in
this order, so pythonfmu gives variable ``i`` the value reference ``i``; the build step
(``fmu_plant.build``) reads the same table for units, types, bounds and the model structure.

Parameter names are the law's config fields (``gains.k1`` is ``AdaptiveConfig.gains.k1``), so a
refusal from the law's validation names the FMU parameter. Vectors and Gamma are structured
arrays indexed from 0 as in the law's field paths (``phi_hat0[0]`` is phi_hat(0)_1 = m; Gamma is
``gains.gamma[i,j]`` for i <= j, symmetric).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from controller_service.law import (
    CONFIG_TYPES,
    REFERENCE_PRESETS,
    AdaptiveConfig,
    ControllerConfig,
    FierroLewisConfig,
    KnownOffsetConfig,
    Projection,
    Reference,
    controller_config,
    make_reference,
)
from controller_service.law.params import PROJECTION_OFF
from controller_service.law.validation import ValidationError, check_choice, check_real

QUANTITY_UNITS: dict[str, str] = {
    "Length": "m",
    "Angle": "rad",
    "Velocity": "m/s",
    "AngularVelocity": "rad/s",
    "Mass": "kg",
    "MomentOfInertia": "kg.m2",
    "Force": "N",
    "Torque": "N.m",
    "Time": "s",
}
"""Physical quantities of the variables and their SI unit (FMI unit names)."""

POSE_SOURCES = ("frames", "odometry")
"""``pose.source``: the pose inputs (a localization unit), or dead reckoning of the wheel speeds."""


@dataclass(frozen=True)
class ControllerVariable:
    """One scalar variable of RobotController.fmu.

    ``kind`` is the FMI type (Real, Integer, Boolean, String). Outputs are discrete (they change
    at control instants only) and ``feedthrough`` names the inputs they depend on directly (a
    torque is computed from the inputs sampled at its control instant); ``depends_on`` lists what
    their initial value is computed from (ModelStructure/InitialUnknowns).
    """

    name: str
    causality: str
    quantity: str | None
    description: str
    start: float | int | bool | str = 0.0
    kind: str = "Real"
    min: float | None = None
    max: float | None = None
    depends_on: tuple[str, ...] = ()
    feedthrough: tuple[str, ...] = ()

    @property
    def unit(self) -> str | None:
        return None if self.quantity is None else QUANTITY_UNITS[self.quantity]

    @property
    def is_integer(self) -> bool:
        return self.kind == "Integer"


_ADAPTIVE = AdaptiveConfig()
_FIERRO = FierroLewisConfig()
_KNOWN = KnownOffsetConfig()
_PROJECTION_DEFAULTS = Projection()

INPUTS: tuple[ControllerVariable, ...] = (
    ControllerVariable(
        "x", "input", "Length", "Measured x of the mass center M (world frame); unused with pose.source = odometry"
    ),
    ControllerVariable(
        "y", "input", "Length", "Measured y of the mass center M (world frame); unused with pose.source = odometry"
    ),
    ControllerVariable(
        "theta", "input", "Angle", "Measured heading, not wrapped (continuous); unused with pose.source = odometry"
    ),
    ControllerVariable("wheel_speed_right", "input", "AngularVelocity", "Measured right wheel speed (the drive's encoder)"),
    ControllerVariable("wheel_speed_left", "input", "AngularVelocity", "Measured left wheel speed (the drive's encoder)"),
)
_INPUT_NAMES = tuple(v.name for v in INPUTS)

_PARAMETER_ROWS: tuple[tuple[str, str | None, str, Any, dict[str, Any]], ...] = (
    # (name, quantity, description, start, extra) ; extra: kind, min, max
    (
        "controller",
        None,
        "Law: adaptive (the paper's (21), (27)-(29)), known-offset ([18]) or fierro-lewis",
        "adaptive",
        {"kind": "String"},
    ),
    (
        "control_period_s",
        "Time",
        "Control period T: the law updates at t = k T and holds its torque in between (> 0)",
        1e-3,
        {"min": 0.0},
    ),
    (
        "pose.source",
        None,
        "Pose of M (the service's pose.source): frames (the inputs x, y, theta) or odometry (dead reckoning)",
        "frames",
        {"kind": "String"},
    ),
    ("reference", None, f"Reference preset: {', '.join(sorted(REFERENCE_PRESETS))}", "paper-circle", {"kind": "String"}),
    ("reference_pose0[0]", "Length", "x of the reference's mass center M_r at t = 0", 0.0, {}),
    ("reference_pose0[1]", "Length", "y of the reference's mass center M_r at t = 0", 0.0, {}),
    ("reference_pose0[2]", "Angle", "Heading of the reference at t = 0", 0.0, {}),
    ("reference_d_m", "Length", "Offset d of the reference robot (7) (the plant's d, as in the paper)", 0.25, {}),
    ("geometry.r_m", "Length", "Wheel radius r (> 0)", _ADAPTIVE.geometry.r_m, {"min": 0.0}),
    ("geometry.R_m", "Length", "Half track R, wheel to axle center C (> 0)", _ADAPTIVE.geometry.R_m, {"min": 0.0}),
    ("gains.k1", None, "k1 of the virtual control (21) [1/s] (> 0)", _ADAPTIVE.gains.k1, {"min": 0.0}),
    ("gains.k2", None, "k2 of the virtual control (21) (> 0)", _ADAPTIVE.gains.k2, {"min": 0.0}),
    ("gains.k3", None, "k3 of the velocity loop (27) [N.s/m] (> 0)", _ADAPTIVE.gains.k3, {"min": 0.0}),
    ("gains.k4", None, "k4 of the velocity loop (27) [N.m.s/rad] (> 0)", _ADAPTIVE.gains.k4, {"min": 0.0}),
    ("gains.a", None, "a of the d_hat adaptation (29), larger = slower (> 0)", _ADAPTIVE.gains.a, {"min": 0.0}),
    *(
        (
            f"gains.gamma[{i},{j}]",
            None,
            f"Gamma_{i + 1}{j + 1} of the phi_hat adaptation (28) (symmetric positive definite)",
            _ADAPTIVE.gains.gamma[i][j],
            {},
        )
        for i in range(3)
        for j in range(i, 3)
    ),
    ("d_hat0_m", "Length", "Initial estimate d_hat(0) of the offset d", _ADAPTIVE.d_hat0_m, {}),
    ("phi_hat0[0]", "Mass", "Initial estimate of phi_1 = m", _ADAPTIVE.phi_hat0[0], {}),
    ("phi_hat0[1]", "MomentOfInertia", "Initial estimate of phi_2 = I", _ADAPTIVE.phi_hat0[1], {}),
    ("phi_hat0[2]", "MomentOfInertia", "Initial estimate of phi_3 = m d^2", _ADAPTIVE.phi_hat0[2], {}),
    ("robust.N_force_N", "Force", "Bound N of the robust term of (27), forward channel (>= 0; 0 = off)", 0.0, {"min": 0.0}),
    ("robust.N_moment_Nm", "Torque", "Bound N of the robust term of (27), yaw channel (>= 0; 0 = off)", 0.0, {"min": 0.0}),
    ("robust.boundary_layer_v_mps", "Velocity", "Boundary layer of sgn(eta1) (>= 0; 0 = sgn)", 0.0, {"min": 0.0}),
    ("robust.boundary_layer_w_radps", "AngularVelocity", "Boundary layer of sgn(eta2) (>= 0; 0 = sgn)", 0.0, {"min": 0.0}),
    ("tau_max_Nm", "Torque", "Torque limit per wheel (> 0; INF = off)", math.inf, {"min": 0.0}),
    ("projection.enabled", None, "Clip the estimates to the box below after each adaptation step", False, {"kind": "Boolean"}),
    ("projection.d_min_m", "Length", "Lower bound of d_hat", _PROJECTION_DEFAULTS.d_min_m, {}),
    ("projection.d_max_m", "Length", "Upper bound of d_hat", _PROJECTION_DEFAULTS.d_max_m, {}),
    (
        "projection.yaw_inertia_min_kgm2",
        "MomentOfInertia",
        "Lower bound of phi_hat_2 - phi_hat_3 (I - m d^2, > 0)",
        _PROJECTION_DEFAULTS.yaw_inertia_min_kgm2,
        {"min": 0.0},
    ),
    *(
        (
            f"projection.phi_{side}[{i}]",
            q,
            f"{'Lower' if side == 'min' else 'Upper'} bound of phi_hat_{i + 1}",
            getattr(_PROJECTION_DEFAULTS, f"phi_{side}")[i],
            {},
        )
        for side in ("min", "max")
        for i, q in enumerate(("Mass", "MomentOfInertia", "MomentOfInertia"))
    ),
    ("d_hat_law", None, "(29) as derived (derived) or as printed (printed, comparison only)", "derived", {"kind": "String"}),
    ("known_offset.d_m", "Length", "The known offset d of the known-offset law ([18])", _KNOWN.d_m, {}),
    ("fierro_lewis.m_kg", "Mass", "Known mass m of the fierro-lewis law (> 0)", _FIERRO.m_kg, {"min": 0.0}),
    ("fierro_lewis.I_kgm2", "MomentOfInertia", "Known inertia I of the fierro-lewis law (> m d^2)", _FIERRO.I_kgm2, {"min": 0.0}),
    ("fierro_lewis.d_m", "Length", "Known offset d of the fierro-lewis law", _FIERRO.d_m, {}),
    ("fierro_lewis.kx", None, "Kanayama gain kx [1/s] (> 0)", _FIERRO.kx, {"min": 0.0}),
    ("fierro_lewis.ky", None, "Kanayama gain ky [1/m^2] (> 0)", _FIERRO.ky, {"min": 0.0}),
    ("fierro_lewis.kth", None, "Kanayama gain kth [1/m] (> 0)", _FIERRO.kth, {"min": 0.0}),
    ("fierro_lewis.k4_v", None, "Velocity-loop gain on v [1/s] (> 0)", _FIERRO.k4_v, {"min": 0.0}),
    ("fierro_lewis.k4_w", None, "Velocity-loop gain on omega [1/s] (> 0)", _FIERRO.k4_w, {"min": 0.0}),
    (
        "pose.initial_axle_x_m",
        "Length",
        "Initial x of the axle center C for dead reckoning (pose.source = odometry)",
        0.0,
        {},
    ),
    (
        "pose.initial_axle_y_m",
        "Length",
        "Initial y of the axle center C for dead reckoning (pose.source = odometry)",
        0.0,
        {},
    ),
    ("pose.initial_theta_rad", "Angle", "Initial heading for dead reckoning (pose.source = odometry)", 0.0, {}),
)

PARAMETERS: tuple[ControllerVariable, ...] = tuple(
    ControllerVariable(name, "parameter", quantity, description, start=start, **extra)
    for name, quantity, description, start, extra in _PARAMETER_ROWS
)
_PARAMETER_NAMES = tuple(v.name for v in PARAMETERS)


def _output(name: str, quantity: str | None, description: str) -> ControllerVariable:
    return ControllerVariable(
        name, "output", quantity, description, depends_on=_INPUT_NAMES + _PARAMETER_NAMES, feedthrough=_INPUT_NAMES
    )


OUTPUTS: tuple[ControllerVariable, ...] = (
    _output("tau_right", "Torque", "Right wheel torque tau_1 of (27), held over the control period"),
    _output("tau_left", "Torque", "Left wheel torque tau_2 of (27), held over the control period"),
    _output("e1", "Length", "Posture error e1 of (8) at the last control instant"),
    _output("e2", "Length", "Posture error e2 of (8) at the last control instant"),
    _output("e3", "Angle", "Posture error e3 of (8), wrapped to (-pi, pi], at the last control instant"),
    _output("eta1", "Velocity", "Velocity error eta1 = v - v_c of (17) at the last control instant"),
    _output("eta2", "AngularVelocity", "Velocity error eta2 = omega - omega_c of (17) at the last control instant"),
    _output("d_hat", "Length", "Estimate d_hat of d (29) used at the last control instant"),
    _output("phi_hat[0]", "Mass", "Estimate of phi_1 = m (28) used at the last control instant"),
    _output("phi_hat[1]", "MomentOfInertia", "Estimate of phi_2 = I (28) used at the last control instant"),
    _output("phi_hat[2]", "MomentOfInertia", "Estimate of phi_3 = m d^2 (28) used at the last control instant"),
)

VARIABLES: tuple[ControllerVariable, ...] = INPUTS + OUTPUTS + PARAMETERS
VR: dict[str, int] = {v.name: i for i, v in enumerate(VARIABLES)}
"""Value reference of each variable, by name."""

INPUT_VRS: tuple[int, ...] = tuple(VR[v.name] for v in INPUTS)
OUTPUT_VRS: tuple[int, ...] = tuple(VR[v.name] for v in OUTPUTS)
PARAMETER_VRS: tuple[int, ...] = tuple(VR[v.name] for v in PARAMETERS)


def _vector(values: Mapping[str, Any], name: str) -> list[float]:
    return [values[f"{name}[{i}]"] for i in range(3)]


def _adaptive_dict(values: Mapping[str, Any]) -> dict[str, Any]:
    gamma = [[values[f"gains.gamma[{min(i, j)},{max(i, j)}]"] for j in range(3)] for i in range(3)]
    out: dict[str, Any] = {
        "geometry": {"r_m": values["geometry.r_m"], "R_m": values["geometry.R_m"]},
        "gains": {**{k: values[f"gains.{k}"] for k in ("k1", "k2", "k3", "k4", "a")}, "gamma": gamma},
        "d_hat0_m": values["d_hat0_m"],
        "phi_hat0": _vector(values, "phi_hat0"),
        "robust": {
            k: values[f"robust.{k}"] for k in ("N_force_N", "N_moment_Nm", "boundary_layer_v_mps", "boundary_layer_w_radps")
        },
        "tau_max_Nm": values["tau_max_Nm"],
        "d_hat_law": values["d_hat_law"],
    }
    if values["projection.enabled"]:
        out["projection"] = {
            "d_min_m": values["projection.d_min_m"],
            "d_max_m": values["projection.d_max_m"],
            "phi_min": _vector(values, "projection.phi_min"),
            "phi_max": _vector(values, "projection.phi_max"),
            "yaw_inertia_min_kgm2": values["projection.yaw_inertia_min_kgm2"],
        }
    else:
        out["projection"] = PROJECTION_OFF
    return out


def config_from_parameters(values: Mapping[str, Any]) -> ControllerConfig:
    """The law's config from the FMU parameter values (by name).

    Raises ValidationError naming the FMU parameter (the law's own validation, its field path
    translated to the parameter's name) and the allowed range.
    """
    kind = values["controller"]
    check_choice("controller", kind, sorted(CONFIG_TYPES))
    if kind == "fierro-lewis":
        data: dict[str, Any] = {
            "geometry": {"r_m": values["geometry.r_m"], "R_m": values["geometry.R_m"]},
            **{k: values[f"fierro_lewis.{k}"] for k in _FIERRO_FIELDS},
            "tau_max_Nm": values["tau_max_Nm"],
        }
    elif kind == "known-offset":
        data = {"law": _adaptive_dict(values), "d_m": values["known_offset.d_m"]}
    else:
        data = _adaptive_dict(values)
    try:
        return controller_config(kind, data)
    except ValidationError as error:
        raise ValidationError(parameter_name(kind, error.field), error.value, error.allowed) from None


_GAMMA_ENTRY = re.compile(r"\[(\d)\]\[(\d)\]$")
_FIERRO_FIELDS = ("m_kg", "I_kgm2", "d_m", "kx", "ky", "kth", "k4_v", "k4_w")


def parameter_name(kind: str, field: str) -> str:
    """The FMU parameter a field path of the ``kind``'s config is set by (``law.gains.k1`` -> ``gains.k1``)."""
    entry = _GAMMA_ENTRY.search(field)
    if entry is not None:  # the law's gamma[i][j] is the symmetric entry gamma[min, max]
        i, j = sorted((int(entry[1]), int(entry[2])))
        field = f"{field[: entry.start()]}[{i},{j}]"
    if kind == "known-offset":
        return "known_offset.d_m" if field == "d_m" else field.removeprefix("law.")
    if kind == "fierro-lewis" and field.split("[")[0] in _FIERRO_FIELDS:
        return f"fierro_lewis.{field}"
    return field


@dataclass(frozen=True)
class ControllerSetup:
    """What the parameters make: the law's kind and config, the reference, the control period."""

    kind: str
    config: ControllerConfig
    reference: Reference
    control_period_s: float


def controller_setup(values: Mapping[str, Any]) -> ControllerSetup:
    """Validate every parameter value (by name) and build what they make.

    Raises ValidationError naming the FMU parameter and its allowed range: the slave refuses
    initialization with it, and a master refuses an SSP with it before any FMU starts.
    """
    period = check_real("control_period_s", values["control_period_s"], 0.0, lo_open=True)
    check_choice("pose.source", values["pose.source"], POSE_SOURCES)
    for name in ("reference_d_m", "reference_pose0[0]", "reference_pose0[1]", "reference_pose0[2]"):
        check_real(name, values[name])
    if values["pose.source"] == "odometry":
        for name in ("pose.initial_axle_x_m", "pose.initial_axle_y_m", "pose.initial_theta_rad"):
            check_real(name, values[name])
    config = config_from_parameters(values)
    pose0 = (values["reference_pose0[0]"], values["reference_pose0[1]"], values["reference_pose0[2]"])
    reference = make_reference(values["reference"], values["reference_d_m"], pose0)
    return ControllerSetup(values["controller"], config, reference, float(period))


def start_values() -> dict[str, Any]:
    """Every parameter's start value, by name."""
    return {v.name: v.start for v in PARAMETERS}


def parameters_from_config(config: ControllerConfig) -> dict[str, Any]:
    """FMU parameter values (by name) that give ``config``: the inverse of :func:`config_from_parameters`
    on the config's own fields (the ones of the other kinds keep their start values)."""
    values = start_values()
    if isinstance(config, FierroLewisConfig):
        values["controller"] = "fierro-lewis"
        values["geometry.r_m"], values["geometry.R_m"] = config.geometry.r_m, config.geometry.R_m
        for k in _FIERRO_FIELDS:
            values[f"fierro_lewis.{k}"] = getattr(config, k)
        values["tau_max_Nm"] = config.tau_max_Nm
        return values
    law = config.law if isinstance(config, KnownOffsetConfig) else config
    values["controller"] = "known-offset" if isinstance(config, KnownOffsetConfig) else "adaptive"
    if isinstance(config, KnownOffsetConfig):
        values["known_offset.d_m"] = config.d_m
    values["geometry.r_m"], values["geometry.R_m"] = law.geometry.r_m, law.geometry.R_m
    for k in ("k1", "k2", "k3", "k4", "a"):
        values[f"gains.{k}"] = getattr(law.gains, k)
    for i in range(3):
        for j in range(i, 3):
            values[f"gains.gamma[{i},{j}]"] = law.gains.gamma[i][j]
        values[f"phi_hat0[{i}]"] = law.phi_hat0[i]
    values["d_hat0_m"] = law.d_hat0_m
    for k in ("N_force_N", "N_moment_Nm", "boundary_layer_v_mps", "boundary_layer_w_radps"):
        values[f"robust.{k}"] = getattr(law.robust, k)
    values["tau_max_Nm"] = law.tau_max_Nm
    values["d_hat_law"] = law.d_hat_law
    values["projection.enabled"] = law.projection is not None
    if law.projection is not None:
        p = law.projection
        values["projection.d_min_m"], values["projection.d_max_m"] = p.d_min_m, p.d_max_m
        values["projection.yaw_inertia_min_kgm2"] = p.yaw_inertia_min_kgm2
        for i in range(3):
            values[f"projection.phi_min[{i}]"] = p.phi_min[i]
            values[f"projection.phi_max[{i}]"] = p.phi_max[i]
    return values
