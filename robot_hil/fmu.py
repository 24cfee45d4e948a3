"""The plant FMU (``RobotPlant.fmu``) driven through fmpy's ``FMU2Slave``: the FMU itself, not the Python model.

The hot path (``step`` then ``outputs``) calls the FMU's C functions (the ctypes functions fmpy
loaded, with its argument types) on ctypes arrays allocated once, so one control cycle costs one
``fmi2SetReal``, one ``fmi2DoStep`` and one ``fmi2GetReal``, checked for status as fmpy checks it,
without fmpy's per-call logging wrapper. With ``own_thread`` the three calls of a step run on a
thread of their own (``robot_hil.plant_thread``): the same calls in the same order, on another core.
"""

from __future__ import annotations

import math
import shutil
import tempfile
from ctypes import c_double, c_uint
from pathlib import Path
from types import TracebackType
from typing import NamedTuple

import fmpy
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2Warning

from fmu_plant.interface import VARIABLES
from fmu_plant.model import PlantParams, PlantState
from robot_hil.plant_thread import PlantThread


class PlantOutputs(NamedTuple):
    """The FMU outputs used by a drive: pose of M, body velocities, wheel speeds and angles (SI)."""

    x_m: float
    y_m: float
    theta_rad: float
    v_mps: float
    w_radps: float
    wheel_speed_right_radps: float
    wheel_speed_left_radps: float
    phi_right_rad: float
    phi_left_rad: float


_OUTPUT_NAMES = ("x", "y", "theta", "v", "omega", "wheel_speed_right", "wheel_speed_left", "phi_right", "phi_left")


class FmuPlant:
    """One instance of the plant FMU, initialised with ``params`` and ``initial`` and ready to step.

    ``step`` refuses non-finite torques with ValueError before anything reaches the FMU.
    ``own_thread``: the steps run on a thread of their own (``robot_hil.plant_thread``; raises
    PlantThreadUnavailable where its helper cannot be built). Use as a context manager (or call
    ``close``) to free the instance and its unpacked files.
    """

    def __init__(self, fmu_path: Path, params: PlantParams, initial: PlantState | None = None, own_thread: bool = False) -> None:
        fmu_path = Path(fmu_path)
        if not fmu_path.is_file():
            raise ValueError(f"fmu_path = {str(fmu_path)!r} is not a file (build it with `make fmu`)")
        md = read_model_description(str(fmu_path))
        if md.coSimulation is None:
            raise ValueError(f"{fmu_path} has no co-simulation interface")
        self._vr = {v.name: v for v in md.modelVariables}
        self._unzip = Path(tempfile.mkdtemp(prefix="robot-plant-"))
        # What the FMU needs to run here: its model description, resources and this platform's binary.
        binaries = f"binaries/{fmpy.platform}/"
        extract(
            str(fmu_path), str(self._unzip), include=lambda name: not name.startswith("binaries/") or name.startswith(binaries)
        )
        self._fmu = FMU2Slave(
            guid=md.guid,
            unzipDirectory=str(self._unzip),
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName="drive",
        )
        self._fmu.instantiate()
        self._initialize(params, initial)
        self._in_vr = (c_uint * 2)(*self._refs(("tau_right", "tau_left")))
        self._in_val = (c_double * 2)()
        self._out_vr = (c_uint * len(_OUTPUT_NAMES))(*self._refs(_OUTPUT_NAMES))
        self._out_val = (c_double * len(_OUTPUT_NAMES))()
        dll = self._fmu.dll  # its functions carry the argtypes fmpy set when it loaded them
        self._set_real, self._do_step, self._get_real = dll.fmi2SetReal, dll.fmi2DoStep, dll.fmi2GetReal
        self._thread: PlantThread | None = None
        self.steps_in_caller = 0
        """With ``own_thread``: steps run in this thread after all (``PlantThread.steps_in_caller``);
        known once ``close`` ran."""
        self._dt_posted_s: float | None = None
        """With ``own_thread``: the step begun and not ended yet."""
        self._outputs_fresh = False
        """The thread's last step left the outputs after it in ``_out_val`` (no fmi2GetReal needed)."""
        if own_thread:
            try:
                self._thread = PlantThread(dll, self._fmu.component, self._in_vr, self._out_vr)
            except BaseException:
                self.close()
                raise

    def _initialize(self, params: PlantParams, initial: PlantState | None) -> None:
        self._fmu.setupExperiment(startTime=0.0)
        self._fmu.enterInitializationMode()
        self._apply_start_values(params, PlantState() if initial is None else initial)
        self._fmu.exitInitializationMode()
        self.t_s = 0.0

    def reset(self, params: PlantParams, initial: PlantState | None = None) -> None:
        """Back to t = 0 with new parameters and initial state (fmi2Reset, then initialisation again):
        one instance serves many runs without unpacking and loading the FMU again."""
        self._fmu.reset()
        self._outputs_fresh = False
        self._initialize(params, initial)

    def _refs(self, names: tuple[str, ...]) -> list[int]:
        missing = [n for n in names if n not in self._vr]
        if missing:
            raise ValueError(f"the FMU has no variable(s) {missing}")
        return [self._vr[n].valueReference for n in names]

    def _apply_start_values(self, params: PlantParams, initial: PlantState) -> None:
        """Every parameter and initial state of the FMU from ``params`` and ``initial`` (fmu_plant.interface)."""
        reals: dict[str, float] = {}
        integers: dict[str, int] = {}
        for var in VARIABLES:
            if var.causality != "parameter" or var.field is None:
                continue
            source = initial if var.field in PlantState.__dataclass_fields__ else params
            value = getattr(source, var.field)
            if var.is_integer:
                integers[var.name] = value
            else:
                reals[var.name] = value
        self._fmu.setReal(self._refs(tuple(reals)), list(reals.values()))
        if integers:
            self._fmu.setInteger(self._refs(tuple(integers)), list(integers.values()))

    def step(self, dt_s: float, tau_right_Nm: float, tau_left_Nm: float) -> None:
        """Hold the wheel torques [N.m] for ``dt_s`` [s] and advance the FMU (one fmi2DoStep)."""
        self.begin_step(dt_s, tau_right_Nm, tau_left_Nm)
        self.end_step()

    def begin_step(self, dt_s: float, tau_right_Nm: float, tau_left_Nm: float) -> None:
        """``step`` in two halves: with ``own_thread`` the step runs on its thread until ``end_step``,
        while the caller does work of its own that does not touch this plant; else the whole step
        runs here (and raises here). Call ``end_step`` after it, also when that work raised."""
        if not (math.isfinite(tau_right_Nm) and math.isfinite(tau_left_Nm)):
            raise ValueError(f"torques ({tau_right_Nm!r}, {tau_left_Nm!r}) N.m must be finite")
        if self._thread is not None:
            self._outputs_fresh = False
            self._thread.post(tau_right_Nm, tau_left_Nm, self.t_s, dt_s)
            self._dt_posted_s = dt_s
            return
        self._in_val[0] = tau_right_Nm
        self._in_val[1] = tau_left_Nm
        component = self._fmu.component
        # A status worse than fmi2Warning raises fmpy's FMICallException, as fmpy's wrappers do.
        if (status := self._set_real(component, self._in_vr, 2, self._in_val)) > fmi2Warning:
            raise FMICallException(function="fmi2SetReal", status=status)
        if (status := self._do_step(component, self.t_s, dt_s, 1)) > fmi2Warning:
            raise FMICallException(function="fmi2DoStep", status=status)
        self.t_s += dt_s

    def end_step(self) -> None:
        """The end of the step ``begin_step`` started (nothing to do without ``own_thread``)."""
        if self._thread is None or self._dt_posted_s is None:
            return
        dt_s, self._dt_posted_s = self._dt_posted_s, None
        self._thread.wait(self._out_val)
        self._outputs_fresh = True
        self.t_s += dt_s

    def outputs(self) -> PlantOutputs:
        """The current outputs (one fmi2GetReal; none after a step on the thread, which got them)."""
        if self._outputs_fresh:
            return PlantOutputs._make(self._out_val[:])
        if (status := self._get_real(self._fmu.component, self._out_vr, len(_OUTPUT_NAMES), self._out_val)) > fmi2Warning:
            raise FMICallException(function="fmi2GetReal", status=status)
        return PlantOutputs._make(self._out_val[:])

    def close(self) -> None:
        """Terminate and free the FMU instance, then remove its unpacked files."""
        if self._thread is not None:
            self._thread.stop()  # after a step still begun
            self._dt_posted_s = None
            self.steps_in_caller = self._thread.steps_in_caller
            self._thread = None
            self._outputs_fresh = False
        if self._fmu is not None:
            self._fmu.terminate()
            self._fmu.freeInstance()
            self._fmu = None
            shutil.rmtree(self._unzip, ignore_errors=True)

    def __enter__(self) -> FmuPlant:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()
