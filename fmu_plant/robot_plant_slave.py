"""The pythonfmu co-simulation slave `RobotPlant` around :class:`fmu_plant.model.RobotModel`.

Shipped as the FMU's script; only the standard library, pythonfmu (embedded by its builder)
and the ``fmu_plant`` model modules (shipped in resources/) are imported.

Robustness: pythonfmu turns a Python exception into fmi2Fatal *and frees the Python instance*,
so nothing here may raise. Bad input (a non-finite torque, a step that would diverge, invalid
parameters) is logged and ``do_step`` returns False, which pythonfmu reports as fmi2Discard
with the state unchanged.

Speed: every variable's current value lives in one list indexed by value reference, so the
getters and setters are list look-ups (pythonfmu's defaults go through a lambda per variable).
"""

from __future__ import annotations

import contextlib
import json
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
_STATE_KEYS = ("values", "t_s", "state", "initialized")


class RobotPlant(Fmi2Slave):
    """Two-wheeled robot of Hu & Wang (2011): kinematics (2) of the mass center, dynamics (16)."""

    author = "robot-adaptive-tracking"
    description = (
        "Two-wheeled nonholonomic robot of Hu & Wang (2011): kinematics (2) of the mass center M, "
        "reduced dynamics (16) with per-wheel friction, bounded disturbance and torque saturation; "
        "fixed-step RK4. Inputs: wheel torques; outputs: pose of M and of the axle center C, V, wheel speeds and angles."
    )
    version = "0.1.0"
    license = "MIT"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=10.0, step_size=1e-3)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._values: list[float | int] = [v.start for v in VARIABLES]
        self._initialized = False
        self._start_time = 0.0
        self._error: str | None = None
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
        self._start_time = start_time

    def exit_initialization_mode(self) -> None:
        self._initialized = True
        self._build_model(self._start_time)

    def do_step(self, current_time: float, step_size: float) -> bool:
        if self._error is not None:
            self.log(self._error, Fmi2Status.error)
            return False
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
        }

    def _set_fmu_state(self, state: dict[str, Any] | None) -> None:
        # A malformed state (e.g. from a corrupt serialized blob) is reported and ignored: an
        # exception here would be fmi2Fatal for the host.
        try:
            if not (isinstance(state, dict) and set(state) == set(_STATE_KEYS)):
                raise TypeError("wrong keys")
            values = list(state["values"])
            if len(values) != len(VARIABLES) or not all(isinstance(v, (int, float)) for v in values):
                raise ValueError(f"values must be {len(VARIABLES)} numbers")
            plant_state = PlantState(*(float(v) for v in state["state"]))
            t_s = float(state["t_s"])
        except (TypeError, ValueError) as error:
            self.log(f"fmi2SetFMUstate: not a RobotPlant state ({error}); ignored", Fmi2Status.error)
            return
        self._values = values
        self._initialized = bool(state["initialized"])
        self._build_model(t_s, plant_state)

    @staticmethod
    def _fmu_state_to_bytes(state: dict[str, Any]) -> bytes:
        return json.dumps(state).encode("utf-8")

    @staticmethod
    def _fmu_state_from_bytes(state: bytes) -> dict[str, Any] | None:
        try:
            return json.loads(state.decode("utf-8"))
        except (UnicodeDecodeError, ValueError):
            return None  # reported by _set_fmu_state: an exception here would be fatal

    # ---- helpers -------------------------------------------------------------------------------

    def _build_model(self, t_s: float, state: PlantState | None = None) -> None:
        """(Re)build the model from the parameter values; the initial state unless ``state`` is given."""
        try:
            self._model = self._model_of_values(t_s, state)
        except (ValueError, TypeError) as exc:
            self._error = f"invalid parameters, every doStep will be rejected: {exc}"
            self.log(self._error, Fmi2Status.error)
            return
        self._error = None
        self._publish()

    def _model_of_values(self, t_s: float, state: PlantState | None = None) -> RobotModel:
        """The model of the parameter values (raises ValueError/TypeError if they are invalid)."""
        values = self._values
        params = PlantParams(**{field: values[vr] for vr, field in PARAM_FIELDS})
        if state is None:
            state = PlantState(**{field: values[vr] for vr, field in STATE_FIELDS})
        return RobotModel(params, state, t_s)

    def _publish_start(self) -> None:
        """Outputs of the current parameter values (before initialization ends; unchanged if they are invalid)."""
        with contextlib.suppress(ValueError, TypeError):  # invalid values are reported when initialization ends
            self._values[_OUT_FIRST:_OUT_END] = self._model_of_values(self._start_time).output_values()

    def _publish(self) -> None:
        self._values[_OUT_FIRST:_OUT_END] = self._model.output_values()
