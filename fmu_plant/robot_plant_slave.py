"""The pythonfmu co-simulation slave `RobotPlant` around :class:`fmu_plant.model.RobotModel`.

Shipped as the FMU's script; only the standard library, pythonfmu (embedded by its builder)
and the ``fmu_plant`` model modules (shipped in resources/) are imported.

Robustness: bad input in a step (a non-finite torque, a step that would diverge) is logged and
``do_step`` returns False: fmi2Discard with the state unchanged. A call that cannot be done at all
raises ValueError before anything changes: ending initialization with invalid parameters (the
instance stays in initialization mode, so they can be corrected), restoring a state that is not
one of this FMU's. The project's linux64 binary (:mod:`fmu_plant.embedded`) reports that as
fmi2Error and the instance stays usable. (pythonfmu's win64 binary turns any exception into
fmi2Fatal.)

FMU states: every state ``_get_fmu_state`` returns restores, also with a NaN torque set (the next
step refuses it) or parameters that are invalid for the moment (before initialization ends they
are only values; they are checked when it ends). Only what no state of this FMU can be is refused.

Speed: every variable's current value lives in one list indexed by value reference, so the
getters and setters are list look-ups (pythonfmu's defaults go through a lambda per variable).
"""

from __future__ import annotations

import contextlib
import json
import math
from typing import Any

from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Status

from fmu_plant.interface import INPUT_VRS, OUTPUT_VRS, PARAM_FIELDS, STATE_FIELDS, VARIABLES
from fmu_plant.model import PlantParams, PlantState, RobotModel

_CAUSALITY = {"input": Fmi2Causality.input, "output": Fmi2Causality.output, "parameter": Fmi2Causality.parameter}
_VARIABILITY = {"input": Fmi2Variability.continuous, "output": Fmi2Variability.continuous, "parameter": Fmi2Variability.fixed}
_INPUTS = frozenset(INPUT_VRS)
_PARAMETERS = frozenset(i for i, v in enumerate(VARIABLES) if v.causality == "parameter")
_OUT_FIRST = OUTPUT_VRS[0]
_OUT_END = OUTPUT_VRS[-1] + 1
_VR_TAU_RIGHT, _VR_TAU_LEFT = INPUT_VRS
_INPUT_LIST = list(INPUT_VRS)
_OUTPUT_LIST = list(OUTPUT_VRS)
_STATE_KEYS = ("values", "t_s", "state", "initialized", "start_time")


class RobotPlant(Fmi2Slave):  # type: ignore[misc]  # pythonfmu has no type information
    """Two-wheeled robot of Hu & Wang (2011): kinematics (2) of the mass center, dynamics (16)."""

    author = "robot-adaptive-tracking"
    description = (
        "Two-wheeled nonholonomic robot of Hu & Wang (2011): kinematics (2) of the mass center M, "
        "reduced dynamics (16) with per-wheel friction, bounded disturbance and torque saturation; "
        "fixed-step RK4. Inputs: wheel torques; outputs: pose of M and of the axle center C, V, wheel speeds and angles."
    )
    license = "MIT"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=10.0, step_size=1e-3)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._values: list[float | int] = [v.start for v in VARIABLES]
        self._initialized = False
        self._start_time = 0.0
        self._model = RobotModel(PlantParams())
        self._publish()
        for vr, var in enumerate(VARIABLES):
            kind = Integer if var.is_integer else Real
            self.register_variable(
                kind(
                    var.name,
                    causality=_CAUSALITY[var.causality],
                    variability=_VARIABILITY[var.causality],
                    description=var.description,
                    getter=lambda vr=vr: self._values[vr],
                    setter=lambda value, vr=vr: self.set_real([vr], [value]),
                )
            )

    # ---- lifecycle -------------------------------------------------------------------------

    def setup_experiment(self, start_time: float, stop_time: float | None, tolerance: float | None) -> None:
        # stop_time is the binary's to enforce (a doStep past it is fmi2Error before the slave sees
        # it, with the state unchanged; fmu_plant/native); fixed-step RK4 has no tolerance.
        self._start_time = start_time

    def exit_initialization_mode(self) -> None:
        """Build the model from the parameters. Invalid ones raise ValueError naming the parameter,
        which the project's binary returns as fmi2Error: the instance stays in initialization mode,
        where the parameters may be set again (FMI 2.0, 2.1.3: the simulation cannot go on)."""
        try:
            model = self._model_of_values(self._start_time)
        except (ValueError, TypeError) as exc:
            message = f"invalid parameters, initialization refused: {exc}"
            self.log(message, Fmi2Status.error)
            raise ValueError(message) from None
        self._model = model
        self._initialized = True
        self._publish()

    def do_step(self, current_time: float, step_size: float) -> bool:
        values = self._values
        model = self._model
        try:
            if current_time != model.t_s:
                model.t_s = current_time
            model.do_step(step_size, values[_VR_TAU_RIGHT], values[_VR_TAU_LEFT])
        except (ValueError, TypeError) as exc:
            self.log(f"doStep at t = {current_time!r} s rejected, state unchanged: {exc}", Fmi2Status.discard)
            return False
        values[_OUT_FIRST:_OUT_END] = model.output_values()
        return True

    # ---- variable access (value reference = index in VARIABLES) --------------------------------

    def get_real(self, vrs: list[int]) -> list[float]:
        values = self._values
        if not self._initialized:  # initial unknowns: the outputs of the parameters set so far
            self._publish_start()
        if vrs == _OUTPUT_LIST:  # the usual request: every output, one slice
            return values[_OUT_FIRST:_OUT_END]
        return [values[vr] for vr in vrs]

    get_integer = get_real

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        store = self._values
        if vrs == _INPUT_LIST:  # the usual request: both torques
            store[_VR_TAU_RIGHT], store[_VR_TAU_LEFT] = values
            return
        for vr, value in zip(vrs, values):
            if vr in _INPUTS or (vr in _PARAMETERS and not self._initialized):
                store[vr] = value
            else:
                self.log(f"{VARIABLES[vr].name} cannot be set now (ignored)", Fmi2Status.warning)

    def set_integer(self, vrs: list[int], values: list[int]) -> None:
        self.set_real(vrs, [int(v) for v in values])

    # ---- FMU state: every model state, the time, every variable ---------------------------------

    def _get_fmu_state(self) -> dict[str, Any]:
        s = self._model.state
        return {
            "values": list(self._values),
            "t_s": self._model.t_s,
            "state": [getattr(s, name) for name in PlantState.__dataclass_fields__],
            "initialized": self._initialized,
            "start_time": self._start_time,
        }

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        # Validated completely before anything is adopted: a bad state raises ValueError, which
        # the binary reports as fmi2Error with this instance unchanged.
        values, model, initialized, start_time = _validated_state(state)
        self._values = values
        self._initialized = initialized
        self._model = model
        self._start_time = start_time
        if initialized:  # the outputs are the model's (before, those of the parameters, see get_real)
            self._publish()

    @staticmethod
    def _fmu_state_to_bytes(state: dict[str, Any]) -> bytes:
        return json.dumps(state).encode("utf-8")

    @staticmethod
    def _fmu_state_from_bytes(state: bytes) -> dict[str, Any]:
        try:
            decoded: dict[str, Any] = json.loads(state.decode("utf-8"))
        except (UnicodeDecodeError, ValueError, RecursionError) as error:
            raise ValueError(f"not a RobotPlant state: not the JSON this FMU writes ({error})") from None
        _validated_state(decoded)
        return decoded

    # ---- helpers -------------------------------------------------------------------------------

    def _model_of_values(self, t_s: float, state: PlantState | None = None) -> RobotModel:
        """The model of the parameter values (raises ValueError/TypeError if they are invalid)."""
        values = self._values
        fields: dict[str, Any] = {field: values[vr] for vr, field in PARAM_FIELDS}
        params = PlantParams(**fields)
        if state is None:
            state = PlantState(**{field: values[vr] for vr, field in STATE_FIELDS})
        return RobotModel(params, state, t_s)

    def _publish_start(self) -> None:
        """Outputs of the current parameter values (before initialization ends; unchanged if they are invalid)."""
        with contextlib.suppress(ValueError, TypeError):  # invalid values are reported when initialization ends
            self._values[_OUT_FIRST:_OUT_END] = self._model_of_values(self._start_time).output_values()

    def _publish(self) -> None:
        self._values[_OUT_FIRST:_OUT_END] = self._model.output_values()


def _validated_state(state: object) -> tuple[list[float | int], RobotModel, bool, float]:
    """(values, model, initialized, start time) of a state from ``_get_fmu_state``; ValueError naming what is wrong.

    Refused is only what no state of this FMU can be: another shape (keys, lengths, a value that is
    not a number, or not an integer where the variable is one; no bools, no strings), a model state
    or time that is not finite (the model never holds one), and an initialized state whose
    parameters are invalid (initialization refuses them, and they are fixed after it). Every value
    the FMU can hold restores: non-finite inputs (the next step refuses them, so they never reach
    the integrator), and before initialization any parameter values (checked when it ends).
    """
    if not (isinstance(state, dict) and set(state) == set(_STATE_KEYS)):
        raise ValueError(f"not a RobotPlant state: keys must be {sorted(_STATE_KEYS)}")
    values, t_s, plant, initialized, start_time = (state[k] for k in _STATE_KEYS)
    if not (isinstance(values, list) and len(values) == len(VARIABLES)):
        raise ValueError(f"not a RobotPlant state: 'values' must be a list of {len(VARIABLES)} numbers")
    for var, value in zip(VARIABLES, values):
        kinds = (int,) if var.is_integer else (int, float)
        if isinstance(value, bool) or not isinstance(value, kinds):
            raise ValueError(
                f"not a RobotPlant state: {var.name} = {value!r} is not {'an integer' if var.is_integer else 'a number'}"
            )
    for name, number in (("t_s", t_s), ("start_time", start_time)):
        if isinstance(number, bool) or not isinstance(number, (int, float)) or not math.isfinite(number):
            raise ValueError(f"not a RobotPlant state: {name} = {number!r} is not a finite number")
    n_state = len(PlantState.__dataclass_fields__)
    if not (
        isinstance(plant, list)
        and len(plant) == n_state
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in plant)
    ):
        raise ValueError(f"not a RobotPlant state: 'state' must be a list of {n_state} numbers")
    if not isinstance(initialized, bool):
        raise ValueError(f"not a RobotPlant state: initialized = {initialized!r} is not a bool")
    try:
        params = PlantParams(**{field: values[vr] for vr, field in PARAM_FIELDS}) if initialized else PlantParams()
        model = RobotModel(params, PlantState(*(float(v) for v in plant)), float(t_s))
    except (TypeError, ValueError, OverflowError) as error:
        raise ValueError(f"not a RobotPlant state: {error}") from None
    return list(values), model, initialized, float(start_time)
