"""The pythonfmu co-simulation slave `RobotController`: the service's tracking law as a sampled-data FMU.

Shipped as the FMU's script with ``controller_service/law`` (the law itself, not a copy of its
equations), ``controller_service/service/odometry.py`` (the service's dead reckoning) and
``robot_cosim/controller_interface.py`` in resources/; standard library only otherwise.

Sampled-data semantics (control period T, control instants t_k = t_start + k T):

* At a communication point that is a control instant, the inputs the host sets are the sample
  of t_k: the outputs then show the torque the law computes from them (direct feedthrough,
  declared in ModelStructure), held until t_(k+1). Until the host sets inputs at t_k, the
  outputs keep the torque of the previous instant.
* ``doStep`` from t over h runs every control instant in [t, t + h) once, in order: the first
  with the sample taken at t (or the inputs present at t if none was taken), the later ones
  with the same inputs (held by the host over its step); each one advances the estimates by T.
  So one step of n T is the same as n steps of T with the inputs unchanged, bit for bit.
  Communication points between control instants change nothing but the time.
* The outputs are ``calculated`` initial unknowns: in initialization mode, and at t_start before
  the first step, they are the law's for the current variables (start values where none was
  set), whether or not the host set any.
* A Gauss-Seidel host (set inputs, get outputs, pass them on, step) closes the loop without delay;
  a Jacobi host (outputs read right after each step, as libcosim's fixed-step algorithm does)
  applies each torque one communication step late.

Robustness: ``do_step`` never raises. A non-finite input or torque is logged and the step
returns False (fmi2Discard) with every state (estimates, odometry, time) unchanged; outputs
requested with such an input keep the last torque (fmi2OK, noted at status OK: logAll). Invalid
parameters are refused when initialization ends: ``exit_initialization_mode`` logs the parameter
and its allowed range and raises, which the project's binary (``fmu_plant/native``) returns as
fmi2Error; ``do_step`` is refused until then.

FMU states: every state ``_get_fmu_state`` returns restores (also with non-finite inputs set, which
the next step refuses, and before initialization with any parameter values, checked when it
ends); only what no state of this FMU can be is refused. A message carries the status of the call
that logs it.
"""

from __future__ import annotations

import copy
import json
import math
from dataclasses import replace
from typing import Any

from pythonfmu import Boolean, DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real, String
from pythonfmu.enums import Fmi2Status

from controller_service.law import (
    AdaptiveConfig,
    ControllerConfig,
    ControlOutput,
    KnownOffsetConfig,
    Measurement,
    Reference,
    TrackingController,
    make_controller,
)
from controller_service.law.validation import check, check_choice, check_real
from controller_service.service.odometry import Pose, PoseEstimator
from robot_cosim.controller_interface import INPUT_VRS, OUTPUT_VRS, VARIABLES, VR, controller_setup

_KINDS = {"Real": Real, "Boolean": Boolean, "String": String}
_CAUSALITY = {"input": Fmi2Causality.input, "output": Fmi2Causality.output, "parameter": Fmi2Causality.parameter}
_VARIABILITY = {"input": Fmi2Variability.continuous, "output": Fmi2Variability.discrete, "parameter": Fmi2Variability.fixed}
_INPUTS = frozenset(INPUT_VRS)
_PARAMETERS = frozenset(i for i, v in enumerate(VARIABLES) if v.causality == "parameter")
_OUT_FIRST = OUTPUT_VRS[0]
_OUT_END = OUTPUT_VRS[-1] + 1
_OUTPUT_LIST = list(OUTPUT_VRS)
_IN_X, _IN_Y, _IN_THETA, _IN_WR, _IN_WL = INPUT_VRS
_INSTANT_TOLERANCE = 1e-6
"""A communication point within this fraction of T of a control instant is that instant."""
MAX_INSTANTS_PER_STEP = 1_000_000
"""Most control instants one doStep may run (a longer step is refused with fmi2Discard)."""
_PYTHON_TYPES: dict[str, type | tuple[type, ...]] = {"Real": (int, float), "Boolean": bool, "String": str}
_STATE_KEYS = ("values", "t_s", "t_start_s", "k", "estimates", "odometry", "pose_d_m", "fresh", "initialized")


def law_estimates(law: TrackingController) -> tuple[float, float, float, float] | None:
    """(d_hat, phi_hat) of an adaptive law, None for a law without estimates."""
    d_hat = getattr(law, "d_hat", None)
    return None if d_hat is None else (d_hat, *law.phi_hat)  # type: ignore[attr-defined]


def law_with_estimates(
    kind: str, config: ControllerConfig, estimates: tuple[float, float, float, float] | None
) -> TrackingController:
    """A fresh law of ``kind`` whose current estimates are ``estimates`` (the config's initial ones if None)."""
    if estimates is not None:
        d_hat, *phi = estimates
        if isinstance(config, KnownOffsetConfig):
            config = KnownOffsetConfig(law=_with_phi(config.law, phi), d_m=config.d_m)
        elif isinstance(config, AdaptiveConfig):
            config = _with_phi(config, phi, d_hat)
    return make_controller(kind, config)


def _with_phi(config: AdaptiveConfig, phi: list[float], d_hat: float | None = None) -> AdaptiveConfig:
    return replace(config, phi_hat0=(phi[0], phi[1], phi[2]), d_hat0_m=config.d_hat0_m if d_hat is None else d_hat)


class RobotController(Fmi2Slave):  # type: ignore[misc]
    """The adaptive tracking controller of Hu & Wang (2011) (or a baseline) with its reference."""

    author = "robot-adaptive-tracking"
    description = (
        "Adaptive trajectory-tracking controller of Hu & Wang (2011) for a two-wheeled robot: the service's law "
        "(21), (27), (28), (29) (or the baselines known-offset [18], fierro-lewis) and its reference, sampled every "
        "control period (torques held in between). Inputs: measured pose of M and wheel speeds; outputs: wheel "
        "torques, posture and velocity errors, d_hat, phi_hat."
    )
    version = "0.1.0"
    license = "MIT"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=30.0, step_size=1e-3)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._values: list[Any] = [v.start for v in VARIABLES]
        self._initialized = False
        self._t_start = 0.0
        self._t = 0.0
        self._error: str | None = None
        self._kind = "adaptive"
        self._config: ControllerConfig | None = None
        self._law: TrackingController | None = None
        self._reference: Reference | None = None
        self._period = 1e-3
        self._r_m = self._R_m = 0.0
        self._pose_d_m = 0.0
        """d_hat that places M from the dead-reckoned axle center: the previous instant's, as the service does."""
        self._k = 0
        """Index of the current or next control instant t_k = t_start + k T (the next one not yet run)."""
        self._estimates: tuple[float, float, float, float] | None = None
        """The estimates at instant k (before its adaptation step)."""
        self._estimator: PoseEstimator | None = None
        self._estimator_k: PoseEstimator | None = None
        self._sample: ControlOutput | None = None
        """The law's output for instant k from the current inputs (the law is then at instant k + 1)."""
        self._fresh = True
        """Inputs were set since the last sample (at first: the outputs are not yet computed from the variables)."""
        for vr, var in enumerate(VARIABLES):
            self.register_variable(
                _KINDS[var.kind](
                    var.name,
                    causality=_CAUSALITY[var.causality],
                    variability=_VARIABILITY[var.causality],
                    description=var.description,
                    getter=lambda vr=vr: self._values[vr],
                    setter=lambda value, vr=vr: self._set([vr], [value]),
                ),
                nested=False,
            )

    # ---- lifecycle -------------------------------------------------------------------------

    def setup_experiment(self, start_time: float, stop_time: float | None, tolerance: float | None) -> None:
        self._t_start = start_time
        self._t = start_time

    def exit_initialization_mode(self) -> None:
        """Build the law from the parameters; a bad one raises ValidationError naming it, which the
        project's binary returns as fmi2Error (the instance stays in initialization mode)."""
        try:
            self._build(self._t_start)
        except ValueError as exc:
            self._error = f"invalid parameters, initialization refused: {exc}"
            self.log(self._error, Fmi2Status.error)
            raise ValueError(self._error) from None
        self._error = None
        self._initialized = True

    def do_step(self, current_time: float, step_size: float) -> bool:
        if self._error is not None or not self._initialized:  # fmi2Error from the project's binary
            raise ValueError(self._error or "doStep before initialization")
        T = self._period
        tol = _INSTANT_TOLERANCE * T
        if abs(current_time - self._t) > tol:
            self.log(f"doStep at t = {current_time!r} s but the FMU is at t = {self._t!r} s (discarded)", Fmi2Status.discard)
            return False
        if not (step_size > 0.0 and math.isfinite(step_size)):
            self.log(f"doStep with step size {step_size!r} s (allowed: > 0, finite) discarded", Fmi2Status.discard)
            return False
        end = current_time + step_size
        instants = max(0, math.ceil((end - tol - self._instant_time(self._k)) / T))
        if instants > MAX_INSTANTS_PER_STEP:
            self.log(
                f"doStep of {step_size!r} s spans {instants} control periods (allowed <= {MAX_INSTANTS_PER_STEP})",
                Fmi2Status.discard,
            )
            return False
        undo = (self._k, self._estimates, copy.copy(self._estimator_k), self._pose_d_m, self._values[_OUT_FIRST:_OUT_END])
        try:
            for i in range(instants):
                if i > 0 or self._sample is None or self._fresh:
                    self._take_sample()
                self._commit()
        except ValueError as exc:
            self._k, self._estimates, self._estimator_k, self._pose_d_m, outputs = undo
            self._values[_OUT_FIRST:_OUT_END] = outputs
            self._rewind()
            self._fresh = True  # the next doStep samples again, from whatever the host sets
            self.log(f"doStep at t = {current_time!r} s rejected, state unchanged: {exc}", Fmi2Status.discard)
            return False
        self._t = end
        self._fresh = False  # inputs set before a step belong to its start, not to the next communication point
        return True

    # ---- variable access (value reference = index in VARIABLES) --------------------------------

    def get_real(self, vrs: list[int]) -> list[float]:
        if self._fresh and any(_OUT_FIRST <= vr < _OUT_END for vr in vrs):
            self._sample_now()
        values = self._values
        if vrs == _OUTPUT_LIST:
            return values[_OUT_FIRST:_OUT_END]
        return [values[vr] for vr in vrs]

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        self._set(vrs, values)

    set_boolean = set_real
    set_string = set_real

    def _set(self, vrs: list[int], values: list[Any]) -> None:
        # The project's binary refuses these itself (fmi2Error); the slave does too, with nothing set.
        refused = [VARIABLES[vr].name for vr in vrs if not (vr in _INPUTS or (vr in _PARAMETERS and not self._initialized))]
        if refused:
            raise ValueError(f"{', '.join(refused)} cannot be set now (nothing set)")
        store = self._values
        for vr, value in zip(vrs, values):
            store[vr] = value
        self._fresh = self._fresh or bool(vrs)

    # ---- FMU state: time, instant, estimates, odometry, every variable --------------------------

    def _get_fmu_state(self) -> dict[str, Any]:
        return {
            "values": list(self._values),
            "t_s": self._t,
            "t_start_s": self._t_start,
            "k": self._k,
            "estimates": None if self._estimates is None else list(self._estimates),
            "odometry": _estimator_to_list(self._estimator_k),
            "pose_d_m": self._pose_d_m,
            "fresh": self._fresh or self._sample is not None,
            "initialized": self._initialized,
        }

    def _set_fmu_state(self, state: object) -> None:
        """Adopt a state of ``_get_fmu_state``: validated completely first, a bad one raises ValueError
        ("not a RobotController state: ...") with nothing changed (fmi2Error from the project's binary)."""
        try:
            if not (isinstance(state, dict) and set(state) == set(_STATE_KEYS)):
                raise ValueError(f"keys must be {sorted(_STATE_KEYS)}")
            values = state["values"]
            if not (isinstance(values, list) and len(values) == len(VARIABLES)):
                raise ValueError(f"'values' must be a list of {len(VARIABLES)} values")
            for var, value in zip(VARIABLES, values):
                if not isinstance(value, _PYTHON_TYPES[var.kind]) or (var.kind != "Boolean" and isinstance(value, bool)):
                    raise ValueError(f"{var.name} = {value!r} is not a {var.kind}")
            estimates = state["estimates"]
            if estimates is not None:
                estimates = tuple(check_real(f"estimates[{i}]", x) for i, x in enumerate(estimates))
                check("estimates", estimates, len(estimates) == 4, "(d_hat, phi_hat[0..2])")
            t_s, t_start, pose_d_m = (check_real(k, state[k]) for k in ("t_s", "t_start_s", "pose_d_m"))
            k = check_real("k", state["k"], 0, integer=True)
            check_choice("initialized", state["initialized"], (True, False))
            check_choice("fresh", state["fresh"], (True, False))
            odometry = _estimator_from_list(state["odometry"])
        except (TypeError, ValueError, KeyError) as error:
            raise ValueError(f"not a RobotController state: {error}") from None
        saved, self._values = self._values, list(values)
        try:
            if state["initialized"]:
                self._build(t_start, estimates, odometry, pose_d_m)  # adopts nothing unless all is valid
        except (TypeError, ValueError) as error:
            self._values = saved
            raise ValueError(f"not a RobotController state: {error}") from None
        self._t, self._t_start, self._k = t_s, t_start, k
        self._initialized = state["initialized"]
        self._error = None
        self._fresh = state["fresh"]

    @staticmethod
    def _fmu_state_to_bytes(state: dict[str, Any]) -> bytes:
        return json.dumps(state).encode("utf-8")

    @staticmethod
    def _fmu_state_from_bytes(state: bytes) -> dict[str, Any]:
        try:
            decoded: dict[str, Any] = json.loads(state.decode("utf-8"))
        except (UnicodeDecodeError, ValueError, RecursionError) as error:
            raise ValueError(f"not a RobotController state: not the JSON this FMU writes ({error})") from None
        return decoded

    # ---- the sampled-data law ------------------------------------------------------------------

    def _parameters(self) -> dict[str, Any]:
        return {VARIABLES[vr].name: self._values[vr] for vr in _PARAMETERS}

    def _build(
        self,
        t_start: float,
        estimates: tuple[float, float, float, float] | None = None,
        odometry: PoseEstimator | None = None,
        pose_d_m: float | None = None,
    ) -> None:
        """(Re)build law, reference and odometry from the parameters (raises ValidationError naming a bad one)."""
        values = self._parameters()
        setup = controller_setup(values)
        config, reference, period = setup.config, setup.reference, setup.control_period_s
        kind = values["controller"]
        law = law_with_estimates(kind, config, estimates)
        if values["pose.source"] == "odometry" and odometry is None:
            axle = Pose(values["pose.initial_axle_x_m"], values["pose.initial_axle_y_m"], values["pose.initial_theta_rad"])
            odometry = PoseEstimator("odometry", math.inf, axle, reference.sample(t_start).theta_rad)
        # Everything is valid: adopt it.
        self._kind, self._config, self._reference, self._law = kind, config, reference, law
        geometry = config.law.geometry if isinstance(config, KnownOffsetConfig) else config.geometry
        self._r_m, self._R_m = geometry.r_m, geometry.R_m
        self._period = float(period)
        self._estimates = law_estimates(law)
        if pose_d_m is None:  # the service starts from d_hat(0) (the known d of a law without an estimate)
            pose_d_m = config.d_m if self._estimates is None else self._estimates[0]  # type: ignore[union-attr]
        self._pose_d_m = pose_d_m
        self._estimator_k = odometry if values["pose.source"] == "odometry" else None
        self._estimator = copy.copy(self._estimator_k)
        self._sample = None

    def _instant_time(self, k: int) -> float:
        return self._t_start + k * self._period

    def _rewind(self) -> None:
        """The law and odometry back to instant k (before its sample)."""
        assert self._config is not None
        self._law = law_with_estimates(self._kind, self._config, self._estimates)
        self._estimator = copy.copy(self._estimator_k)
        self._sample = None

    def _measurement(self) -> Measurement:
        v = self._values
        wr, wl = v[_IN_WR], v[_IN_WL]
        x, y, th = v[_IN_X], v[_IN_Y], v[_IN_THETA]
        names = (
            ("wheel_speed_right", "wheel_speed_left")
            if self._estimator is not None
            else ("x", "y", "theta", "wheel_speed_right", "wheel_speed_left")
        )
        bad = [n for n in names if not math.isfinite(v[VR[n]])]
        if bad:
            raise ValueError(f"non-finite input(s) {', '.join(f'{n} = {v[VR[n]]!r}' for n in bad)}")
        meas = Measurement.from_wheel_speeds(x, y, th, wr, wl, self._r_m, self._R_m)
        if self._estimator is not None:
            pose = self._estimator.advance(meas.v_mps, meas.w_radps, self._period, self._pose_d_m)
            if pose is None:
                raise ValueError("odometry has no pose")
            meas = Measurement(pose.x_m, pose.y_m, pose.theta_rad, meas.v_mps, meas.w_radps)
        return meas

    def _take_sample(self) -> None:
        """The law's output for instant k from the current inputs; raises ValueError (law at instant k) on a bad input."""
        if self._sample is not None:
            self._rewind()
        try:
            meas = self._measurement()
            out = self._law.update(self._reference.sample(self._instant_time(self._k)), meas, self._period)  # type: ignore[union-attr]
        except ValueError:
            self._rewind()
            raise
        self._sample = out
        self._fresh = False
        self._values[_OUT_FIRST:_OUT_END] = [
            out.tau_right_Nm,
            out.tau_left_Nm,
            out.e1,
            out.e2,
            out.e3,
            out.eta1,
            out.eta2,
            out.d_hat,
            *out.phi_hat,
        ]

    def _commit(self) -> None:
        """Instant k is done: the law's estimates are those of instant k + 1."""
        self._k += 1
        if self._sample is not None:
            self._pose_d_m = self._sample.d_hat
        self._estimates = law_estimates(self._law)  # type: ignore[arg-type]
        self._estimator_k = copy.copy(self._estimator)
        self._sample = None

    def _sample_now(self) -> None:
        """Outputs requested after new inputs: sample them if this is a control instant (before
        initialization ends: with a provisional law from the current parameters)."""
        if not self._initialized:
            try:
                self._build(self._t_start)
                self._take_sample()
            except ValueError:
                pass  # the parameters are checked when initialization ends
            self._law = None
            return
        if self._error is not None or abs(self._t - self._instant_time(self._k)) > _INSTANT_TOLERANCE * self._period:
            return
        try:
            self._take_sample()
        except ValueError as exc:
            # fmi2GetReal returns fmi2OK (the held torque is a valid output): so does its message.
            self.log(f"outputs at t = {self._t!r} s keep the last torque: {exc}", Fmi2Status.ok)


def _estimator_to_list(estimator: PoseEstimator | None) -> list[Any] | None:
    """The dead-reckoning state: axle pose, heading hint, last body velocities (the service estimator's own fields)."""
    if estimator is None:
        return None
    axle = estimator._axle
    last_v = estimator._last_v
    return [None if axle is None else list(axle), estimator.theta_hint_rad, None if last_v is None else list(last_v)]


def _estimator_from_list(data: list[Any] | None) -> PoseEstimator | None:
    if data is None:
        return None
    axle, hint, last_v = data
    check("odometry[0]", axle, isinstance(axle, list) and len(axle) == 3, "the axle pose (x, y, theta)")
    pose = Pose(*(check_real(f"odometry[0][{i}]", x) for i, x in enumerate(axle)))
    estimator = PoseEstimator("odometry", math.inf, pose, check_real("odometry[1]", hint))
    if last_v is not None:
        check("odometry[2]", last_v, isinstance(last_v, list) and len(last_v) == 2, "(v, omega) or null")
        estimator._last_v = (check_real("odometry[2][0]", last_v[0]), check_real("odometry[2][1]", last_v[1]))
    return estimator
