"""RobotClosedLoop.ssp: layout, SSP 1.0 schema validity, connections, parameter sets, DefaultExperiment."""

from __future__ import annotations

import dataclasses
import zipfile
from importlib.resources import files
from pathlib import Path

import pytest
from lxml import etree

from fmu_plant import interface as plant_interface
from robot_cosim import controller_interface
from robot_cosim.master import check_parameters, read_ssp
from robot_cosim.ssp import CONNECTIONS, SSD, controller_parameters, plant_parameters
from robot_sim.scenario import scenario_preset

SCHEMAS = files("pyssp_standard") / "resources"


@pytest.fixture
def scenario():
    return dataclasses.replace(scenario_preset("slow-circle", "known-offset"), duration_s=12.5)


def test_layout(ssp_for, scenario, fmu_path: Path, controller_fmu: Path) -> None:
    with zipfile.ZipFile(ssp_for(scenario)) as ssp:
        assert sorted(ssp.namelist()) == [
            SSD,
            "resources/RobotController.fmu",
            "resources/RobotPlant.fmu",
            "resources/controller.ssv",
            "resources/plant.ssv",
        ]
        assert ssp.read("resources/RobotPlant.fmu") == fmu_path.read_bytes()
        assert ssp.read("resources/RobotController.fmu") == controller_fmu.read_bytes()


@pytest.mark.parametrize(
    ("member", "schema"),
    [
        (SSD, "SystemStructureDescription.xsd"),
        ("resources/plant.ssv", "SystemStructureParameterValues.xsd"),
        ("resources/controller.ssv", "SystemStructureParameterValues.xsd"),
    ],
)
def test_valid_against_the_ssp_1_0_schemas(ssp_for, scenario, member: str, schema: str) -> None:
    xsd = etree.XMLSchema(etree.parse(str(SCHEMAS / schema)))
    with zipfile.ZipFile(ssp_for(scenario)) as ssp:
        document = etree.fromstring(ssp.read(member))
    assert xsd.validate(document), xsd.error_log
    assert document.get("version") == "1.0"
    assert document.get("name") == ("RobotClosedLoop" if member == SSD else scenario.name)


def test_connections_close_the_loop(ssp_for, scenario) -> None:
    system = read_ssp(ssp_for(scenario))
    assert system.connections == CONNECTIONS
    inputs = {(end, connector) for _, _, end, connector in system.connections}
    assert inputs == {("plant", v.name) for v in plant_interface.VARIABLES if v.causality == "input"} | {
        ("controller", v.name) for v in controller_interface.INPUTS
    }


def test_parameter_sets_and_default_experiment_are_the_scenario(ssp_for, scenario) -> None:
    system = read_ssp(ssp_for(scenario))
    assert system.components["plant"].parameters == {k: v for k, v in plant_parameters(scenario).items() if v != float("inf")}
    controller = system.components["controller"].parameters
    assert controller == {k: v for k, v in controller_parameters(scenario).items() if v != float("inf")}
    values = {v.name: v.start for v in controller_interface.PARAMETERS} | controller
    assert controller_interface.config_from_parameters(values) == scenario.resolved_controller_config()
    assert controller["reference"] == "slow-circle"
    assert controller["control_period_s"] == scenario.control_period_s
    assert (system.start_time_s, system.stop_time_s, system.step_size_s) == (0.0, 12.5, scenario.control_period_s)


@pytest.mark.parametrize(
    ("component", "parameters", "message"),
    [
        ("controller", {"control_period_s": 0.0}, "controller: control_period_s = 0.0 is out of range"),
        ("controller", {"gains.kk": 1.0}, "controller: unknown parameter(s) ['gains.kk']"),
        ("plant", {"m": -1.0}, "plant: PlantParams.m_kg = -1.0"),
        ("plant", {"mass": 1.0}, "plant: unknown parameter(s) ['mass']"),
    ],
)
def test_a_master_refuses_parameters_the_fmus_would_refuse(ssp_for, scenario, component, parameters, message) -> None:
    system = read_ssp(ssp_for(scenario))
    comp = system.components[component]
    bad = dataclasses.replace(
        system, components={**system.components, component: dataclasses.replace(comp, parameters=comp.parameters | parameters)}
    )
    with pytest.raises(ValueError) as info:
        check_parameters(bad)
    assert message in str(info.value)
