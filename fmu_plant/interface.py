"""The FMU's variables: one table, in value-reference order (standard library only; shipped in the FMU).

The slave registers the variables in this order, so pythonfmu gives variable ``i`` the value
reference ``i``; the build step reads the same table to add units, types, bounds and the model
structure to modelDescription.xml.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

from fmu_plant.model import OUTPUT_NAMES, PlantParams, PlantState

QUANTITY_UNITS: dict[str, str] = {
    "Length": "m",
    "Angle": "rad",
    "Velocity": "m/s",
    "AngularVelocity": "rad/s",
    "Mass": "kg",
    "MomentOfInertia": "kg.m2",
    "Force": "N",
    "Torque": "N.m",
    "RotationalDampingConstant": "N.m.s/rad",
    "Frequency": "Hz",
    "Time": "s",
}
"""Physical quantities used by the variables and their SI unit (FMI unit names)."""


@dataclass(frozen=True)
class FmuVariable:
    """One FMU scalar variable.

    ``field`` names the PlantParams/PlantState field a parameter sets (its start value is that
    field's default); ``quantity`` is None for dimensionless variables; ``depends_on`` lists,
    for outputs, the parameters the initial value is computed from (ModelStructure/InitialUnknowns).
    """

    name: str
    causality: str
    quantity: str | None
    description: str
    field: str | None = None
    min: float | None = None
    max: float | None = None
    is_integer: bool = False
    depends_on: tuple[str, ...] = ()
    fmu_start: float | None = None

    @property
    def unit(self) -> str | None:
        return None if self.quantity is None else QUANTITY_UNITS[self.quantity]

    @property
    def start(self) -> float | int:
        """Start value: 0 for inputs and outputs, else ``fmu_start`` or the default of the model field."""
        if self.fmu_start is not None:
            return self.fmu_start
        if self.field is None:
            return 0.0
        defaults = PlantState() if self.field in PlantState.__dataclass_fields__ else PlantParams()
        value: float | int = getattr(defaults, self.field)
        return value


def _param(name: str, field: str, quantity: str | None, description: str, **kw: object) -> FmuVariable:
    return FmuVariable(name, "parameter", quantity, description, field=field, **kw)  # type: ignore[arg-type]


def _output(name: str, quantity: str, description: str, *depends_on: str) -> FmuVariable:
    return FmuVariable(name, "output", quantity, description, depends_on=depends_on)


_POSITIVE = {"min": 0.0}
_STRICTLY_POSITIVE = {"min": sys.float_info.min}
"""min of a quantity that must be > 0: the smallest positive double (XSD min is inclusive)."""
NO_TORQUE_LIMIT_NM = sys.float_info.max
"""tau_max's start value: no saturation (finite, because importers reject an INF start)."""

VARIABLES: tuple[FmuVariable, ...] = (
    FmuVariable("tau_right", "input", "Torque", "Drive torque on the right wheel, tau_1 of (16)"),
    FmuVariable("tau_left", "input", "Torque", "Drive torque on the left wheel, tau_2 of (16)"),
    _output("x", "Length", "x of the mass center M (world frame)", "x0"),
    _output("y", "Length", "y of the mass center M (world frame)", "y0"),
    _output("theta", "Angle", "Heading angle, positive anticlockwise (not wrapped)", "theta0"),
    _output("v", "Velocity", "Forward speed v of the axle center C", "v0"),
    _output("omega", "AngularVelocity", "Yaw rate omega", "omega0"),
    _output("x_c", "Length", "x of the axle center C = M - d (cos theta, sin theta)", "d", "x0", "theta0"),
    _output("y_c", "Length", "y of the axle center C = M - d (cos theta, sin theta)", "d", "y0", "theta0"),
    _output("wheel_speed_right", "AngularVelocity", "Right wheel speed (v + R omega) / r", "R", "r", "v0", "omega0"),
    _output("wheel_speed_left", "AngularVelocity", "Left wheel speed (v - R omega) / r", "R", "r", "v0", "omega0"),
    _output("phi_right", "Angle", "Right wheel angle (not wrapped)", "phi_right0"),
    _output("phi_left", "Angle", "Left wheel angle (not wrapped)", "phi_left0"),
    _param("m", "m_kg", "Mass", "Mass m of the robot (> 0)", **_STRICTLY_POSITIVE),
    _param(
        "I", "I_kgm2", "MomentOfInertia", "Moment of inertia I about the vertical through M (I - m d^2 > 0)", **_STRICTLY_POSITIVE
    ),
    _param("d", "d_m", "Length", "Distance d from the axle center C forward to the mass center M"),
    _param("R", "R_m", "Length", "Distance R from C to each wheel center (> 0)", **_STRICTLY_POSITIVE),
    _param("r", "r_m", "Length", "Wheel radius r (> 0)", **_STRICTLY_POSITIVE),
    _param("viscous", "viscous_Nms", "RotationalDampingConstant", "Viscous friction per wheel", **_POSITIVE),
    _param(
        "coulomb", "coulomb_Nm", "Torque", "Coulomb friction per wheel, coulomb * tanh(w_wheel / coulomb_smoothing)", **_POSITIVE
    ),
    _param(
        "coulomb_smoothing",
        "coulomb_smoothing_radps",
        "AngularVelocity",
        "Wheel speed scale of the smooth Coulomb friction (> 0)",
        **_STRICTLY_POSITIVE,
    ),
    _param("dist_force", "dist_force_N", "Force", "Constant disturbance on the force channel of (16), opposing +v"),
    _param("dist_moment", "dist_moment_Nm", "Torque", "Constant disturbance on the moment channel of (16), opposing +omega"),
    _param("dist_amplitude_force", "dist_amplitude_N", "Force", "Amplitude of the sinusoidal force disturbance", **_POSITIVE),
    _param("dist_amplitude_moment", "dist_amplitude_Nm", "Torque", "Amplitude of the sinusoidal moment disturbance", **_POSITIVE),
    _param("dist_frequency", "dist_frequency_hz", "Frequency", "Frequency of the sinusoidal disturbances", **_POSITIVE),
    _param(
        "dist_noise_std",
        "dist_noise_std",
        None,
        "Std. deviation of the bounded uniform noise on each channel, in N (force) and N.m (moment); 0 = off",
        **_POSITIVE,
    ),
    _param("dist_seed", "dist_seed", None, "Seed of the disturbance noise", min=0, max=2**31 - 1, is_integer=True),
    _param(
        "tau_max",
        "tau_max_Nm",
        "Torque",
        "Torque saturation per wheel (> 0; the start value, the largest double, means no limit)",
        fmu_start=NO_TORQUE_LIMIT_NM,
        **_STRICTLY_POSITIVE,
    ),
    _param("max_step", "max_step_s", "Time", "Upper bound of the internal RK4 step (> 0)", **_STRICTLY_POSITIVE),
    _param("x0", "x_m", "Length", "Initial x of the mass center M"),
    _param("y0", "y_m", "Length", "Initial y of the mass center M"),
    _param("theta0", "theta_rad", "Angle", "Initial heading angle"),
    _param("v0", "v_mps", "Velocity", "Initial forward speed of C"),
    _param("omega0", "w_radps", "AngularVelocity", "Initial yaw rate"),
    _param("phi_right0", "phi_right_rad", "Angle", "Initial right wheel angle"),
    _param("phi_left0", "phi_left_rad", "Angle", "Initial left wheel angle"),
)

VR: dict[str, int] = {v.name: i for i, v in enumerate(VARIABLES)}
"""Value reference of each variable, by name."""

INPUT_VRS: tuple[int, int] = (VR["tau_right"], VR["tau_left"])
OUTPUT_VRS: tuple[int, ...] = tuple(VR[name] for name in OUTPUT_NAMES)
PARAM_FIELDS: tuple[tuple[int, str], ...] = tuple(
    (i, v.field) for i, v in enumerate(VARIABLES) if v.field in PlantParams.__dataclass_fields__
)
STATE_FIELDS: tuple[tuple[int, str], ...] = tuple(
    (i, v.field) for i, v in enumerate(VARIABLES) if v.field in PlantState.__dataclass_fields__
)

assert tuple(range(OUTPUT_VRS[0], OUTPUT_VRS[0] + len(OUTPUT_NAMES))) == OUTPUT_VRS, "outputs must be contiguous"
