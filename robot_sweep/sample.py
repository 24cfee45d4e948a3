"""One sample of a sweep: its inputs, its closed loop (in process or on the plant FMU), its result row.

``draw_samples`` maps the unit cube (independent uniform draws, a Latin hypercube or a scrambled
Sobol sequence, all seeded by ``sweep.seed``) through each distribution's quantile function.
``run_sample`` never raises for a bad sample: a sample whose plant is invalid, whose law or plant
reports a non-finite value, or that diverges is a row whose ``status`` and ``reason`` say so.
"""

from __future__ import annotations

import copy
import math
import os
import tempfile
import threading
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controller_service.law import Measurement
from controller_service.law.presets import controller_preset
from controller_service.law.validation import ValidationError
from fmu_plant.model import PlantParams, PlantState
from robot_sim.metrics import tracking_metrics
from robot_sim.scenario import Scenario, scenario_preset
from robot_sim.simulation import PlantPose, Trace, simulate
from robot_sweep.spec import LinkModel, SensorModel, SpecError, SweepSpec

STATUS_OK, STATUS_ERROR, STATUS_DIVERGED = "ok", "error", "diverged"


@dataclass(frozen=True)
class Sample:
    """Sample ``index`` of a sweep: the value of each uncertain quantity (by target) and its own seed
    (plant noise, sensor noise and frame loss of this sample)."""

    index: int
    values: tuple[tuple[str, float], ...]
    seed: int


def unit_cube(spec: SweepSpec, n: int, dimensions: int, seed: int) -> np.ndarray:
    """``n`` points in [0, 1)^dimensions by the spec's sampling method."""
    if dimensions == 0:
        return np.zeros((n, 0))
    if spec.sampling == "random":
        return np.random.default_rng(seed).random((n, dimensions))
    from scipy.stats import qmc

    if spec.sampling == "lhs":
        return np.asarray(qmc.LatinHypercube(d=dimensions, rng=seed).random(n))
    with warnings.catch_warnings():  # Sobol's balance needs n = 2^k; any n is still a valid low-discrepancy set
        warnings.simplefilter("ignore", UserWarning)
        return np.asarray(qmc.Sobol(d=dimensions, scramble=True, rng=seed).random(n))


def sample_seed(seed: int, index: int) -> int:
    """The seed of sample ``index`` (an fmi2Integer-sized int), independent of how many samples there are."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0]) & 0x7FFFFFFF


def draw_samples(spec: SweepSpec, n: int | None = None, seed: int | None = None) -> list[Sample]:
    """The sweep's ``n`` (default ``spec.samples``) samples for ``seed`` (default ``spec.seed``)."""
    n = spec.samples if n is None else n
    seed = spec.seed if seed is None else seed
    varying = [p for p in spec.parameters if p.dimensions]
    cube = unit_cube(spec, n, len(varying), seed)
    samples = []
    for i in range(n):
        u = iter(cube[i])
        values = tuple((p.target, float(p.ppf(float(next(u))) if p.dimensions else p.ppf(0.0))) for p in spec.parameters)
        samples.append(Sample(i, values, sample_seed(seed, i)))
    return samples


def _set_path(doc: Any, path: str, value: float, key: str) -> None:
    """Set ``doc[a][b]...`` for the dotted ``path`` (numbers index lists); the path must exist."""
    parts = path.split(".")
    node = doc
    for depth, part in enumerate(parts):
        ok = (isinstance(node, dict) and part in node) or (isinstance(node, list) and part.isdigit() and int(part) < len(node))
        if not ok:
            raise ValueError(f"{key} = {path!r}: {part!r} is unknown here")
        index: Any = int(part) if isinstance(node, list) else part
        if depth == len(parts) - 1:
            node[index] = value
        else:
            node = node[index]


def _merge(base: dict[str, Any], overrides: Any, key: str) -> None:
    """Deep-merge the ``[controller]`` overrides into the preset's config dict."""
    for k, v in overrides.items():
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            _merge(base[k], v, f"{key}.{k}")
        else:
            base[k] = v


def scenario_for(spec: SweepSpec, values: tuple[tuple[str, float], ...], seed: int) -> tuple[Scenario, SensorModel, LinkModel]:
    """The closed loop of one sample: the scenario preset with the sample's plant, initial-state and
    controller values, and its sensor and link models. Raises ValueError for an invalid sample."""
    base = scenario_preset(spec.scenario_preset)
    data = base.to_dict()
    if spec.duration_s is not None:
        data["duration_s"] = spec.duration_s
    if spec.control_period_s is not None:
        data["control_period_s"] = spec.control_period_s
    # The controller knows the nominal geometry of the preset's robot, whatever the sampled plant.
    law = copy.deepcopy(controller_preset(spec.controller_preset).to_dict())
    law["geometry"] = {"r_m": base.plant.r_m, "R_m": base.plant.R_m}
    _merge(law, spec.controller_overrides, "controller")
    data["controller"] = "adaptive"
    data["controller_config"] = law
    data["plant"]["dist_seed"] = seed
    sensor: dict[str, float] = {}
    link: dict[str, float] = {}
    for target, value in values:
        section, _, name = target.partition(".")
        if section == "controller":
            _set_path(law, name, value, f"parameters.{target}")
        else:
            {"plant": data["plant"], "initial_state": data["initial_state"], "sensor": sensor, "link": link}[section][name] = (
                value
            )
    return Scenario.from_dict(data), SensorModel(**sensor), LinkModel(**link)


def nominal_scenario(spec: SweepSpec) -> Scenario:
    """The scenario with no uncertain quantity applied: validates the spec's scenario and controller
    sections (a bad controller override is a SpecError naming ``controller.<its path>``)."""
    try:
        return scenario_for(spec, (), 0)[0]
    except ValidationError as error:
        field = error.field.removeprefix("controller_config.")
        raise SpecError(f"controller.{field}", error.value, error.allowed) from None
    except (ValueError, TypeError) as error:
        raise SpecError("controller", dict(spec.controller_overrides), str(error)) from None


class _FmuAdapter:
    """The plant FMU seen as a ``robot_sim.simulation.Plant``."""

    def __init__(self, fmu: Any) -> None:
        self._fmu = fmu
        self.state: PlantPose = fmu.outputs()

    def do_step(self, dt_s: float, tau_right_Nm: float, tau_left_Nm: float) -> PlantPose:
        self._fmu.step(dt_s, tau_right_Nm, tau_left_Nm)
        state: PlantPose = self._fmu.outputs()
        return state


_FMU_LOCK = threading.Lock()
_FMU: dict[str, Any] = {}


def _fmu_plant(path: str, params: PlantParams, initial: PlantState) -> Any:
    """This process's one instance of the plant FMU at ``path``, reset to ``params`` and ``initial``
    (pythonfmu FMUs are not safe with several instances across threads in one process)."""
    from robot_hil.fmu import FmuPlant

    key = str(Path(path).resolve())
    fmu = _FMU.get(key)
    if fmu is None:
        fmu = _FMU[key] = FmuPlant(Path(path), params, initial)
    else:
        fmu.reset(params, initial)
    return fmu


def hil_rig_config(spec: SweepSpec, scenario: Scenario) -> Any:
    """The ``robot_hil.config.RigConfig`` of a sample of the ``hil`` backend (raises ValueError if the rig refuses it)."""
    from robot_hil.config import RigConfig
    from robot_hil.drive_options import default_drive_config

    # A pose frame every cycle (1 kHz, as the in-process loop sees the pose); the drive's default is 100 Hz.
    return RigConfig(scenario=scenario, fmu_path=Path(spec.fmu), drive=default_drive_config(scenario, pose_every_n_cycles=1))


def _hil_trace(spec: SweepSpec, scenario: Scenario) -> Trace:
    """The law's trace of a HIL run: the plant FMU as the drives, the service over CAN frames (their
    quantization included) on a private in-process bus, lockstep at the scenario's rate."""
    from robot_hil.in_process import run_in_process

    cfg = hil_rig_config(spec, scenario)
    with _FMU_LOCK, tempfile.TemporaryDirectory(prefix="robot-sweep-hil-") as tmp:
        trace: Trace = run_in_process(cfg, Path(tmp)).controller.load()
        return trace


def _closed_loop(spec: SweepSpec, scenario: Scenario, sensor: SensorModel, link: LinkModel, seed: int) -> Trace:
    rng = np.random.default_rng(seed)
    measure = None
    if sensor.position_noise_std_m or sensor.heading_noise_std_rad or sensor.speed_noise_std:
        sd = np.array(
            [sensor.position_noise_std_m] * 2 + [sensor.heading_noise_std_rad] + [sensor.speed_noise_std] * 2, dtype=float
        )

        def measure(meas: Measurement) -> Measurement:
            return Measurement(*(np.asarray(meas) + sd * rng.standard_normal(5)).tolist())

    actuate = None
    if link.loss_probability > 0.0:
        held: list[tuple[float, float]] = []

        def actuate(tau_right: float, tau_left: float) -> tuple[float, float]:
            if held and rng.random() < link.loss_probability:
                return held[0]
            held[:] = [(tau_right, tau_left)]
            return tau_right, tau_left

    if spec.backend == "inprocess":
        return simulate(scenario, measure=measure, actuate=actuate)
    if spec.backend == "hil":
        return _hil_trace(spec, scenario)
    with _FMU_LOCK:
        fmu = _fmu_plant(spec.fmu, scenario.plant, scenario.initial_state)
        return simulate(scenario, measure=measure, actuate=actuate, plant=_FmuAdapter(fmu))


def _none_to_nan(x: float | None) -> float:
    return math.nan if x is None else float(x)


def result_columns(spec: SweepSpec) -> list[str]:
    """The columns of a result row, in order."""
    return [
        "index",
        "seed",
        *spec.targets,
        "status",
        "reason",
        "converged",
        "within_torque_bound",
        "passed",
        "posture_settling_s",
        "velocity_settling_s",
        "iae_posture",
        "max_posture_error",
        "final_posture_error",
        "peak_tau_Nm",
        "peak_tau_right_Nm",
        "peak_tau_left_Nm",
        "final_d_hat_m",
        "final_phi_hat_1",
        "final_phi_hat_2",
        "final_phi_hat_3",
        "worker",
        "wall_time_s",
    ]


def row_from_trace(spec: SweepSpec, sample: Sample, trace: Trace) -> dict[str, Any]:
    """The result columns computed from a finished closed loop (status diverged above ``divergence_error``)."""
    c = spec.criteria
    m = tracking_metrics(trace, c.threshold)
    settle = _none_to_nan(m["posture_settling_s"])
    peak = max(m["peak_tau_right_Nm"], m["peak_tau_left_Nm"])
    diverged = m["max_posture_error"] > c.divergence_error
    converged = bool(not diverged and math.isfinite(settle) and settle <= c.settling_target_s)
    within = bool(peak <= c.tau_bound_Nm)
    return {
        "status": STATUS_DIVERGED if diverged else STATUS_OK,
        "reason": f"max posture error {m['max_posture_error']:.4g} > divergence_error {c.divergence_error:g}" if diverged else "",
        "converged": converged,
        "within_torque_bound": within,
        "passed": converged and within,
        "posture_settling_s": settle,
        "velocity_settling_s": _none_to_nan(m["velocity_settling_s"]),
        "iae_posture": m["iae_posture"],
        "max_posture_error": m["max_posture_error"],
        "final_posture_error": m["final_posture_error"],
        "peak_tau_Nm": peak,
        "peak_tau_right_Nm": m["peak_tau_right_Nm"],
        "peak_tau_left_Nm": m["peak_tau_left_Nm"],
        "final_d_hat_m": m["final_d_hat_m"],
        "final_phi_hat_1": m["final_phi_hat"][0],
        "final_phi_hat_2": m["final_phi_hat"][1],
        "final_phi_hat_3": m["final_phi_hat"][2],
    }


def sample_trace(spec: SweepSpec, sample: Sample) -> Trace:
    """The closed loop of ``sample`` (raises what the sample raises)."""
    scenario, sensor, link = scenario_for(spec, sample.values, sample.seed)
    return _closed_loop(spec, scenario, sensor, link, sample.seed)


def run_sample(spec: SweepSpec, sample: Sample) -> dict[str, Any]:
    """The result row of ``sample`` (see ``result_columns``); a sample that raises is a row with its reason."""
    t0 = time.perf_counter()
    row: dict[str, Any] = {"index": sample.index, "seed": sample.seed, **dict(sample.values)}
    try:
        row.update(row_from_trace(spec, sample, sample_trace(spec, sample)))
    except Exception as error:
        row.update({k: math.nan for k in result_columns(spec) if k not in row})
        row.update(
            status=STATUS_ERROR,
            reason=f"{type(error).__name__}: {error}",
            converged=False,
            within_torque_bound=False,
            passed=False,
        )
    row["worker"] = f"{os.uname().nodename}:{os.getpid()}"
    row["wall_time_s"] = time.perf_counter() - t0
    return {k: row[k] for k in result_columns(spec)}
