"""RobotPlant.fmu in initialization mode: its outputs (initial unknowns) follow the parameters set so far.

Masters that propagate initial values before the first step (libcosim iterates over the
connections in initialization mode) read the plant's outputs then; they must be the initial
state's, not the defaults'.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from fmu_plant.model import PlantParams, PlantState, RobotModel

START = {"x0": 0.1, "y0": -0.1, "theta0": 0.1, "v0": 10.0, "omega0": 10.0, "d": 0.2, "r": 0.2}


@pytest.fixture
def plant(fmu_path: Path, tmp_path: Path):
    md = read_model_description(str(fmu_path))
    fmu = FMU2Slave(
        guid=md.guid, unzipDirectory=extract(str(fmu_path), str(tmp_path)), modelIdentifier="RobotPlant", instanceName="p"
    )
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    yield fmu, {v.name: v.valueReference for v in md.modelVariables}, [u.variable.valueReference for u in md.outputs]
    fmu.freeInstance()  # (fmi2Terminate is for step mode)


def test_outputs_in_initialization_mode_are_those_of_the_parameters_set(plant) -> None:
    fmu, vr, outputs = plant
    fmu.setReal([vr[k] for k in START], list(START.values()))
    model = RobotModel(PlantParams(d_m=0.2, r_m=0.2), PlantState(0.1, -0.1, 0.1, 10.0, 10.0))
    assert fmu.getReal(outputs) == list(model.output_values())
    fmu.exitInitializationMode()
    assert fmu.getReal(outputs) == list(model.output_values())


def test_invalid_parameters_leave_the_initial_outputs_alone(plant) -> None:
    fmu, vr, outputs = plant
    before = fmu.getReal(outputs)
    fmu.setReal([vr["m"], vr["x0"]], [-1.0, 5.0])
    assert fmu.getReal(outputs) == before
