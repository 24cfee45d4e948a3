"""Fixtures of the co-simulation tests: the controller FMU, one instance of it, SSP packages of scenarios."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from robot_cosim.ssp import write_ssp
from robot_sim.scenario import Scenario

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def controller_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """build/RobotController.fmu when it is newer than every source it is built from, else a fresh build."""
    built = REPO / "build" / "RobotController.fmu"
    sources = [*(REPO / "controller_service" / "law").glob("*.py"), *(REPO / "robot_cosim").glob("*.py")]
    sources += [REPO / "controller_service" / "service" / "odometry.py", REPO / "fmu_plant" / "build.py"]
    if built.exists() and all(src.stat().st_mtime <= built.stat().st_mtime for src in sources):
        return built
    from robot_cosim.build import build_controller_fmu

    return build_controller_fmu(tmp_path_factory.mktemp("controller-fmu"))


@pytest.fixture
def ssp_for(tmp_path: Path, fmu_path: Path, controller_fmu: Path) -> Callable[..., Path]:
    """RobotClosedLoop.ssp of a scenario (both FMUs as built for this session), with optional controller overrides."""

    def make(scenario: Scenario, controller_overrides: dict[str, Any] | None = None) -> Path:
        return write_ssp(tmp_path / "RobotClosedLoop.ssp", fmu_path, controller_fmu, scenario, None, controller_overrides)

    return make


class Controller:
    """One RobotController instance through fmpy's FMU2Slave, set up and initialized with ``parameters``."""

    def __init__(self, unzipped: Path, name: str, parameters: dict[str, Any], logging: bool) -> None:
        md = read_model_description(str(unzipped))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.types = {v.name: v.type for v in md.modelVariables}
        self.fmu = FMU2Slave(
            guid=md.guid, unzipDirectory=str(unzipped), modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name
        )
        self.fmu.instantiate(loggingOn=logging)
        self.fmu.setupExperiment(startTime=0.0)
        for key, value in parameters.items():
            setter = {"Real": self.fmu.setReal, "Boolean": self.fmu.setBoolean, "String": self.fmu.setString}[self.types[key]]
            setter([self.vr[key]], [value])
        self.fmu.enterInitializationMode()

    def initialize(self) -> None:
        self.fmu.exitInitializationMode()

    def set_inputs(self, **values: float) -> None:
        self.fmu.setReal([self.vr[k] for k in values], list(values.values()))

    def get(self, *names: str) -> list[float]:
        return self.fmu.getReal([self.vr[n] for n in names])


@pytest.fixture
def controller_factory(controller_fmu: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Callable[..., Controller]]:
    """Makes initialized controller instances (``initialize=False``: left in initialization mode); frees them after the test."""
    unzipped = Path(extract(str(controller_fmu), str(tmp_path_factory.mktemp("controller"))))
    made: list[Controller] = []

    def make(
        parameters: dict[str, Any] | None = None, name: str = "controller", logging: bool = False, initialize: bool = True
    ) -> Controller:
        c = Controller(unzipped, name, parameters or {}, logging)
        made.append(c)
        if initialize:
            c.initialize()
        return c

    yield make
    for c in made:
        c.fmu.freeInstance()
