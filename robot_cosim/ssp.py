"""RobotClosedLoop.ssp: the plant and the controller FMUs, their connections, the scenario as parameter sets (SSP 1.0).

Layout of the package (a zip)::

    SystemStructure.ssd          the system: two components, 7 connections, DefaultExperiment
    resources/RobotPlant.fmu     the plant
    resources/RobotController.fmu
    resources/plant.ssv          parameter set of the plant (the scenario's robot and initial state)
    resources/controller.ssv     parameter set of the controller (law, gains, estimates, reference, period)

Both parameter sets are named after the scenario (``paper-circle`` for the paper's Section 4).

SSP 1.0 (namespaces ``http://ssp-standard.org/SSP1/...``), the version libcosim and OMSimulator
read. The DefaultExperiment carries the control period as libcosim's fixed-step base step
(an ``com.opensimulationplatform`` annotation, ignored by other tools).
"""

from __future__ import annotations

import math
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any
from xml.dom.minidom import parseString
from xml.etree import ElementTree as ET

from fmu_plant import interface as plant_interface
from robot_cosim import controller_interface
from robot_sim.scenario import Scenario

SSP_NAME = "RobotClosedLoop.ssp"
SSD = "SystemStructure.ssd"
PLANT = "plant"
CONTROLLER = "controller"
_NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "https://opensimulationplatform.com/xsd/OspSystemStructure",
}

CONNECTIONS: tuple[tuple[str, str, str, str], ...] = (
    (CONTROLLER, "tau_right", PLANT, "tau_right"),
    (CONTROLLER, "tau_left", PLANT, "tau_left"),
    (PLANT, "x", CONTROLLER, "x"),
    (PLANT, "y", CONTROLLER, "y"),
    (PLANT, "theta", CONTROLLER, "theta"),
    (PLANT, "wheel_speed_right", CONTROLLER, "wheel_speed_right"),
    (PLANT, "wheel_speed_left", CONTROLLER, "wheel_speed_left"),
)
"""(start element, start connector, end element, end connector): torques to the plant, its outputs to the controller."""


def plant_parameters(scenario: Scenario) -> dict[str, Any]:
    """Plant FMU parameter values (by name) of the scenario's robot and initial state."""
    fields = {**vars(scenario.plant), **vars(scenario.initial_state)}
    return {v.name: fields[v.field] for v in plant_interface.VARIABLES if v.field is not None}


def controller_parameters(scenario: Scenario) -> dict[str, Any]:
    """Controller FMU parameter values (by name): the scenario's law and config, reference and period."""
    values = controller_interface.parameters_from_config(scenario.resolved_controller_config())
    x0, y0, th0 = scenario.reference_pose0 or (0.0, 0.0, 0.0)
    values.update(
        {
            "control_period_s": scenario.control_period_s,
            "reference": scenario.reference,
            "reference_pose0[0]": x0,
            "reference_pose0[1]": y0,
            "reference_pose0[2]": th0,
            "reference_d_m": scenario.plant.d_m if scenario.reference_d_m is None else scenario.reference_d_m,
        }
    )
    return values


def _q(prefix: str, tag: str) -> str:
    return f"{{{_NS[prefix]}}}{tag}"


def _typed(value: Any, kind: str | None = None) -> tuple[str, str]:
    """(SSP type element, value text)."""
    if isinstance(value, bool) or kind == "Boolean":
        return "Boolean", "true" if value else "false"
    if isinstance(value, str):
        return "String", value
    if isinstance(value, int) and kind != "Real":
        return "Integer", str(value)
    return "Real", repr(float(value))


def parameter_set_xml(name: str, values: Mapping[str, Any], kinds: Mapping[str, str]) -> bytes:
    """An .ssv ParameterSet ``name``; infinite values (the FMUs' "off") are left to the FMU's start value."""
    root = ET.Element(_q("ssv", "ParameterSet"), {"version": "1.0", "name": name})
    params = ET.SubElement(root, _q("ssv", "Parameters"))
    for name, value in values.items():
        if isinstance(value, float) and math.isinf(value):
            continue
        kind, text = _typed(value, kinds.get(name))
        parameter = ET.SubElement(params, _q("ssv", "Parameter"), {"name": name})
        ET.SubElement(parameter, _q("ssv", kind), {"value": text})
    return _pretty(root)


def _pretty(root: ET.Element) -> bytes:
    for prefix, uri in _NS.items():
        ET.register_namespace(prefix, uri)
    return parseString(ET.tostring(root, "UTF-8")).toprettyxml(indent="  ", encoding="UTF-8")


def _component(elements: ET.Element, name: str, fmu: str, variables: Any, kinds: Mapping[str, str], ssv: str) -> None:
    comp = ET.SubElement(
        elements, _q("ssd", "Component"), {"name": name, "type": "application/x-fmu-sharedlibrary", "source": f"resources/{fmu}"}
    )
    connectors = ET.SubElement(comp, _q("ssd", "Connectors"))
    for var in variables:
        kind = kinds[var.name]
        ET.SubElement(
            ET.SubElement(connectors, _q("ssd", "Connector"), {"name": var.name, "kind": var.causality}), _q("ssc", kind)
        )
    bindings = ET.SubElement(comp, _q("ssd", "ParameterBindings"))
    ET.SubElement(
        bindings, _q("ssd", "ParameterBinding"), {"type": "application/x-ssp-parameter-set", "source": f"resources/{ssv}"}
    )


def system_structure_xml(scenario: Scenario, stop_time_s: float) -> bytes:
    """SystemStructure.ssd of the closed loop."""
    root = ET.Element(_q("ssd", "SystemStructureDescription"), {"version": "1.0", "name": "RobotClosedLoop"})
    system = ET.SubElement(
        root,
        _q("ssd", "System"),
        {
            "name": "RobotClosedLoop",
            "description": f"Two-wheeled robot (Hu & Wang 2011), {scenario.controller} tracking controller: {scenario.name}",
        },
    )
    elements = ET.SubElement(system, _q("ssd", "Elements"))
    _component(elements, PLANT, "RobotPlant.fmu", plant_interface.VARIABLES, _plant_kinds(), "plant.ssv")
    _component(elements, CONTROLLER, "RobotController.fmu", controller_interface.VARIABLES, _controller_kinds(), "controller.ssv")
    connections = ET.SubElement(system, _q("ssd", "Connections"))
    for start, start_connector, end, end_connector in CONNECTIONS:
        ET.SubElement(
            connections,
            _q("ssd", "Connection"),
            {"startElement": start, "startConnector": start_connector, "endElement": end, "endConnector": end_connector},
        )
    experiment = ET.SubElement(root, _q("ssd", "DefaultExperiment"), {"startTime": "0.0", "stopTime": repr(float(stop_time_s))})
    annotations = ET.SubElement(experiment, _q("ssd", "Annotations"))
    annotation = ET.SubElement(annotations, _q("ssc", "Annotation"), {"type": "com.opensimulationplatform"})
    algorithm = ET.SubElement(annotation, _q("osp", "Algorithm"))
    ET.SubElement(algorithm, _q("osp", "FixedStepAlgorithm"), {"baseStepSize": repr(scenario.control_period_s)})
    return _pretty(root)


def _plant_kinds() -> dict[str, str]:
    return {v.name: "Integer" if v.is_integer else "Real" for v in plant_interface.VARIABLES}


def _controller_kinds() -> dict[str, str]:
    return {v.name: v.kind for v in controller_interface.VARIABLES}


def write_ssp(
    path: Path,
    plant_fmu: Path,
    controller_fmu: Path,
    scenario: Scenario,
    stop_time_s: float | None = None,
    controller_overrides: Mapping[str, Any] | None = None,
) -> Path:
    """Write the SSP package to ``path`` (atomically) and return it.

    ``controller_overrides`` are controller parameters beyond the scenario (e.g. ``pose.source``).
    """
    path = Path(path)
    partial = path.with_suffix(".ssp.part")
    with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as ssp:
        ssp.writestr(SSD, system_structure_xml(scenario, scenario.duration_s if stop_time_s is None else stop_time_s))
        ssp.write(plant_fmu, "resources/RobotPlant.fmu")
        ssp.write(controller_fmu, "resources/RobotController.fmu")
        ssp.writestr("resources/plant.ssv", parameter_set_xml(scenario.name, plant_parameters(scenario), _plant_kinds()))
        ssp.writestr(
            "resources/controller.ssv",
            parameter_set_xml(
                scenario.name, controller_parameters(scenario) | dict(controller_overrides or {}), _controller_kinds()
            ),
        )
    partial.replace(path)
    return path
