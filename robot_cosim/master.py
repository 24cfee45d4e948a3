"""Run RobotClosedLoop.ssp with an independent co-simulation master: libcosim (from the SSP file itself) or fmpy.

Both read the SSP package: its FMUs, connections, parameter sets and DefaultExperiment.

* ``libcosim``: ``CosimExecution.from_ssp_file`` (libcosimpy), the Open Simulation Platform's
  fixed-step algorithm. It is a Jacobi master: every FMU steps from the values exchanged after
  the previous step, so the controller's torque reaches the plant one communication step late
  (the controller's feedthrough is not used).
* ``fmpy``: fmpy's ``FMU2Slave`` per component, stepped by this module's fixed-step Gauss-Seidel
  loop: at each communication point the outputs of the components without direct feedthrough
  (the plant) go to the others' inputs first, their outputs (the controller's torques, computed
  from those inputs) then go on, and every component steps. The loop has no delay.

Both return a :class:`CosimRun` whose trace has one row per control instant, as the in-process
simulation's.
"""

from __future__ import annotations

import math
import shutil
import tempfile
import time
import zipfile
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

from controller_service.law import ControlOutput, Measurement
from fmu_plant import interface as plant_interface
from fmu_plant.model import PlantParams, PlantState
from robot_cosim import controller_interface
from robot_cosim.controller_interface import ControllerSetup
from robot_cosim.ssp import CONTROLLER, PLANT, SSD
from robot_sim.simulation import Trace

MASTERS = ("libcosim", "fmpy")
_SSD_NS = "{http://ssp-standard.org/SSP1/SystemStructureDescription}"
_SSV_NS = "{http://ssp-standard.org/SSP1/SystemStructureParameterValues}"
PLANT_OUTPUTS = ("x", "y", "theta", "v", "omega")
CONTROLLER_OUTPUTS = (
    "tau_right",
    "tau_left",
    "e1",
    "e2",
    "e3",
    "eta1",
    "eta2",
    "d_hat",
    "phi_hat[0]",
    "phi_hat[1]",
    "phi_hat[2]",
)


@dataclass(frozen=True)
class Component:
    """One SSP component: its FMU inside the package and its parameter values (by FMU variable name)."""

    name: str
    source: str
    parameters: dict[str, Any]


@dataclass(frozen=True)
class SspSystem:
    """What a master needs from the SSP package."""

    components: dict[str, Component]
    connections: tuple[tuple[str, str, str, str], ...]
    start_time_s: float
    stop_time_s: float | None
    step_size_s: float | None


@dataclass(frozen=True)
class CosimRun:
    """A co-simulation run: the trace (one row per control instant), the master and its timing."""

    master: str
    trace: Trace
    step_size_s: float
    simulated_s: float
    loop_wall_s: float
    """Wall time of the stepping loop (instantiation and initialization excluded)."""
    wall_s: float
    """Wall time of the whole run, loading the FMUs included."""

    @property
    def real_time_factor(self) -> float:
        return self.simulated_s / self.loop_wall_s if self.loop_wall_s > 0 else math.inf


def one_step_late() -> Callable[[float, float], tuple[float, float]]:
    """The ``actuate`` hook of ``robot_sim.simulation.simulate`` that gives the loop a Jacobi master runs.

    Under libcosim the plant applies the torque of instant k over [t_(k+1), t_(k+2)); over the first
    step it applies the torque of instant 0 (exchanged at initialization).
    """
    held: list[tuple[float, float]] = []

    def actuate(tau_right: float, tau_left: float) -> tuple[float, float]:
        applied = held[0] if held else (tau_right, tau_left)
        held[:] = [(tau_right, tau_left)]
        return applied

    return actuate


def _ssv_values(xml: bytes) -> dict[str, Any]:
    values: dict[str, Any] = {}
    for parameter in ET.fromstring(xml).iter(f"{_SSV_NS}Parameter"):
        typed = parameter[0]
        kind, text = typed.tag.removeprefix(_SSV_NS), typed.get("value", "")
        name = parameter.get("name", "")
        if kind == "Real":
            values[name] = float(text)
        elif kind == "Integer":
            values[name] = int(text)
        elif kind == "Boolean":
            values[name] = text in ("true", "1")
        else:
            values[name] = text
    return values


def read_ssp(path: Path) -> SspSystem:
    """Components, connections and DefaultExperiment of an SSP package (component-level .ssv bindings)."""
    with zipfile.ZipFile(path) as ssp:
        root = ET.fromstring(ssp.read(SSD))
        components: dict[str, Component] = {}
        for comp in root.iter(f"{_SSD_NS}Component"):
            parameters: dict[str, Any] = {}
            for binding in comp.iter(f"{_SSD_NS}ParameterBinding"):
                parameters.update(_ssv_values(ssp.read(binding.get("source", ""))))
            name = comp.get("name", "")
            components[name] = Component(name, comp.get("source", ""), parameters)
    connections = tuple(
        (c.get("startElement", ""), c.get("startConnector", ""), c.get("endElement", ""), c.get("endConnector", ""))
        for c in root.iter(f"{_SSD_NS}Connection")
    )
    experiment = root.find(f"{_SSD_NS}DefaultExperiment")
    start = float(experiment.get("startTime", "0")) if experiment is not None else 0.0
    stop = experiment.get("stopTime") if experiment is not None else None
    step = None
    if experiment is not None:
        for element in experiment.iter():
            if element.tag.endswith("FixedStepAlgorithm"):
                step = float(element.get("baseStepSize", "nan"))
    return SspSystem(components, connections, start, None if stop is None else float(stop), step)


def check_parameters(system: SspSystem) -> ControllerSetup:
    """Refuse an SSP whose parameter sets the FMUs would refuse, before any FMU starts (ValueError
    naming the component and the parameter); the controller's setup (law, reference, period)."""
    for name in (PLANT, CONTROLLER):
        if name not in system.components:
            raise ValueError(f"component {name!r} is missing (components: {sorted(system.components)})")
    plant = system.components[PLANT].parameters
    field_of = {v.name: v.field for v in plant_interface.VARIABLES if v.field is not None}
    unknown = sorted(set(plant) - set(field_of))
    if unknown:
        raise ValueError(f"plant: unknown parameter(s) {unknown}")
    fields: dict[str, Any] = {v.field: v.start for v in plant_interface.VARIABLES if v.field is not None}
    fields |= {field_of[k]: v for k, v in plant.items()}
    try:
        PlantParams(**{k: v for k, v in fields.items() if k in PlantParams.__dataclass_fields__})
        PlantState(**{k: v for k, v in fields.items() if k in PlantState.__dataclass_fields__})
    except (TypeError, ValueError) as error:
        raise ValueError(f"plant: {error}") from None
    controller = system.components[CONTROLLER].parameters
    unknown = sorted(set(controller) - set(controller_interface.start_values()))
    if unknown:
        raise ValueError(f"controller: unknown parameter(s) {unknown}")
    try:
        return controller_interface.controller_setup(controller_interface.start_values() | controller)
    except ValueError as error:
        raise ValueError(f"controller: {error}") from None


def build_trace(
    system: SspSystem, t0: float, h: float, plant_rows: list[list[float]], controller_rows: list[list[float]]
) -> Trace:
    """A Trace of the control instants t0 + k T from the rows of the communication points t0 + n h.

    ``plant_rows[n]`` are the plant's (x, y, theta, v, omega) at t0 + n h, ``controller_rows[n]``
    the controller's outputs sampled at t0 + n h (or held, between control instants). T is a
    multiple of h (see :func:`_run_plan`), so every control instant is a communication point.
    """
    period = _control_period(system)
    stride = round(period / h)
    reference = check_parameters(system).reference
    n = len(controller_rows[::stride])
    times = [t0 + k * period for k in range(n)]
    nan = math.nan
    outputs = [
        ControlOutput(c[0], c[1], c[2], c[3], c[4], c[5], c[6], nan, nan, c[7], (c[8], c[9], c[10]), nan, nan)
        for c in controller_rows[::stride]
    ]
    measurements = [Measurement(*row) for row in plant_rows[::stride][:n]]
    kind = str(system.components[CONTROLLER].parameters.get("controller", "adaptive"))
    return Trace.from_samples(kind, times, measurements, [reference.sample(t) for t in times], outputs)


def _control_period(system: SspSystem) -> float:
    return check_parameters(system).control_period_s


def _run_plan(system: SspSystem, stop_time_s: float | None, step_size_s: float | None) -> tuple[float, float, int]:
    """(start time, communication step, number of steps); the step divides the control period."""
    period = _control_period(system)
    h = step_size_s or system.step_size_s or period
    stop = stop_time_s if stop_time_s is not None else system.stop_time_s
    if stop is None:
        raise ValueError("stop time: the SSP has no DefaultExperiment stopTime; give one")
    if not (h > 0.0 and math.isfinite(h)):
        raise ValueError(f"step size = {h!r} s is out of range: allowed finite > 0")
    ratio = period / h
    if not (ratio >= 1.0 - 1e-9 and abs(ratio - round(ratio)) <= 1e-9 * ratio):
        raise ValueError(f"step size = {h!r} s is out of range: allowed the control period {period!r} s divided by an integer")
    t0 = system.start_time_s
    return t0, h, round((stop - t0) / h)


@contextmanager
def _unpacked(ssp_path: Path) -> Iterator[Path]:
    tmp = Path(tempfile.mkdtemp(prefix="robot-cosim-"))
    try:
        with zipfile.ZipFile(ssp_path) as ssp:
            ssp.extractall(tmp)
        yield tmp
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def run_libcosim(ssp_path: Path, stop_time_s: float | None = None, step_size_s: float | None = None) -> CosimRun:
    """Run the SSP with libcosim's fixed-step algorithm, loaded by libcosim from the SSP file itself.

    Steps to one step past the stop time: the controller's outputs after a step are those of the
    control instant that began it, so the last instant's row needs that extra step.
    """
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.WARNING)

    started = time.perf_counter()
    system = read_ssp(ssp_path)
    t0, h, steps = _run_plan(system, stop_time_s, step_size_s)
    step_ns = round(h * 1e9)
    execution = CosimExecution.from_ssp_file(str(Path(ssp_path).resolve()), step_size=step_ns)
    index = {info.name.decode(): info.index for info in execution.slave_infos()}
    refs = {name: {v.name.decode(): v.reference for v in execution.slave_variables(i)} for name, i in index.items()}
    plant_refs = [refs[PLANT][n] for n in PLANT_OUTPUTS]
    controller_refs = [refs[CONTROLLER][n] for n in CONTROLLER_OUTPUTS]
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    p = system.components[PLANT].parameters
    plant_rows = [[p.get(k, 0.0) for k in ("x0", "y0", "theta0", "v0", "omega0")]]
    controller_rows: list[list[float]] = []
    step = execution.step
    plant_values = observer.last_real_values
    plant_index, controller_index = index[PLANT], index[CONTROLLER]
    loop_started = time.perf_counter()
    for _ in range(steps + 1):
        if not step():
            raise RuntimeError(f"libcosim step failed at row {len(controller_rows)}: {execution.status()}")
        plant_rows.append(plant_values(plant_index, plant_refs))
        controller_rows.append(plant_values(controller_index, controller_refs))
    loop_wall = time.perf_counter() - loop_started
    trace = build_trace(system, t0, h, plant_rows, controller_rows)
    del execution
    return CosimRun("libcosim", trace, h, steps * h, loop_wall, time.perf_counter() - started)


class _FmpyComponent:
    """One FMU2Slave of the fmpy master, with its variables by name."""

    def __init__(self, unzipped: Path, name: str, parameters: Mapping[str, Any], t0: float) -> None:
        from fmpy import read_model_description
        from fmpy.fmi2 import FMU2Slave

        md = read_model_description(str(unzipped))
        self.name = name
        self.variables = {v.name: v for v in md.modelVariables}
        self.feedthrough = any(u.dependencies for u in md.outputs)
        self.fmu = FMU2Slave(
            guid=md.guid, unzipDirectory=str(unzipped), modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name
        )
        self.fmu.instantiate()
        self.fmu.setupExperiment(startTime=t0)
        for key, value in parameters.items():
            var = self.variables[key]
            setter = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger, "Boolean": self.fmu.setBoolean}.get(var.type)
            if setter is None:
                self.fmu.setString([var.valueReference], [str(value)])
            else:
                setter([var.valueReference], [value])
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def refs(self, names: tuple[str, ...] | list[str]) -> list[int]:
        return [self.variables[n].valueReference for n in names]

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()


def _pair(connections: tuple[tuple[str, str, str, str], ...], src: str, dst: str) -> tuple[list[str], list[str]]:
    """The connectors from component ``src`` to component ``dst``: (outputs of src, inputs of dst)."""
    pairs = [(sc, ec) for s, sc, e, ec in connections if s == src and e == dst]
    return [sc for sc, _ in pairs], [ec for _, ec in pairs]


def run_fmpy(ssp_path: Path, stop_time_s: float | None = None, step_size_s: float | None = None) -> CosimRun:
    """Run the SSP with fmpy's FMU2Slave and this module's fixed-step Gauss-Seidel loop."""
    started = time.perf_counter()
    system = read_ssp(ssp_path)
    t0, h, steps = _run_plan(system, stop_time_s, step_size_s)
    with _unpacked(ssp_path) as root:
        components: dict[str, _FmpyComponent] = {}
        try:
            for name, comp in system.components.items():
                unzipped = root / f"{name}.fmu.d"
                with zipfile.ZipFile(root / comp.source) as fmu:
                    fmu.extractall(unzipped)
                components[name] = _FmpyComponent(unzipped, name, comp.parameters, t0)
            # Gauss-Seidel order: components without feedthrough first, then those fed by them, then their inputs.
            first = [c for c in components.values() if not c.feedthrough]
            then = [c for c in components.values() if c.feedthrough]
            # One (source, target) transfer per pair of components: one fmi2GetReal, one fmi2SetReal.
            transfers = [
                (src.fmu, src.refs(outs), dst.fmu, dst.refs(ins))
                for dst in then + first
                for src in components.values()
                for outs, ins in [_pair(system.connections, src.name, dst.name)]
                if outs
            ]
            plant, controller = components[PLANT], components[CONTROLLER]
            plant_refs, controller_refs = plant.refs(PLANT_OUTPUTS), controller.refs(CONTROLLER_OUTPUTS)
            plant_rows: list[list[float]] = []
            controller_rows: list[list[float]] = []
            loop_started = time.perf_counter()
            for k in range(steps + 1):
                for src, out_refs, dst, in_refs in transfers:
                    dst.setReal(in_refs, src.getReal(out_refs))
                plant_rows.append(plant.fmu.getReal(plant_refs))
                controller_rows.append(controller.fmu.getReal(controller_refs))
                if k < steps:
                    t = t0 + k * h
                    for instance in components.values():
                        instance.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
            loop_wall = time.perf_counter() - loop_started
        finally:
            for instance in components.values():
                instance.close()
    trace = build_trace(system, t0, h, plant_rows, controller_rows)
    return CosimRun("fmpy", trace, h, steps * h, loop_wall, time.perf_counter() - started)


def run(ssp_path: Path, master: str, stop_time_s: float | None = None, step_size_s: float | None = None) -> CosimRun:
    """Run the SSP with ``master`` ("libcosim" or "fmpy")."""
    if master not in MASTERS:
        raise ValueError(f"master = {master!r} is out of range: allowed {list(MASTERS)}")
    runner = run_libcosim if master == "libcosim" else run_fmpy
    return runner(Path(ssp_path), stop_time_s, step_size_s)
