"""RobotPlant.fmu through fmpy, against the plain model."""

from __future__ import annotations

import importlib.metadata
import json
import math
import struct
import sys
import zipfile
from collections.abc import Iterator
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2Discard, fmi2Error
from fmpy.model_description import ModelDescription
from fmpy.validation import validate_fmu

from fmu_plant.interface import QUANTITY_UNITS, VARIABLES, VR
from fmu_plant.model import OUTPUT_NAMES, PlantParams, PlantState, RobotModel

TOL = 1e-9
OUT_VRS = [VR[name] for name in OUTPUT_NAMES]

# Start values (FMU names) of the scenarios, and the model each one means.
SCENARIOS: dict[str, dict[str, float]] = {
    "defaults": {},
    "friction-disturbance-noise": {
        "viscous": 0.05,
        "coulomb": 0.2,
        "coulomb_smoothing": 0.05,
        "dist_force": 0.3,
        "dist_moment": -0.1,
        "dist_amplitude_force": 1.0,
        "dist_amplitude_moment": 0.2,
        "dist_frequency": 1.5,
        "dist_noise_std": 0.5,
        "dist_seed": 42,
        "v0": 0.5,
        "omega0": 0.2,
    },
    "paper-initial-state-saturated": {
        "x0": 0.1,
        "y0": -0.1,
        "theta0": 0.1,
        "v0": 10.0,
        "omega0": 10.0,
        "tau_max": 0.8,
        "m": 25.0,
        "d": 0.2,
        "phi_right0": 1.0,
        "phi_left0": -1.0,
    },
}


def model_for(start: dict[str, float]) -> RobotModel:
    """The plain model the FMU start values describe (field mapping from fmu_plant.interface)."""
    params = {v.field: start[v.name] for v in VARIABLES if v.name in start and v.field in PlantParams.__dataclass_fields__}
    state = {v.field: start[v.name] for v in VARIABLES if v.name in start and v.field in PlantState.__dataclass_fields__}
    return RobotModel(PlantParams(**params), PlantState(**state))


class Plant:
    """One FMU2Slave instance, initialized with the given start values."""

    def __init__(self, unzipped: Path, md: ModelDescription, name: str, start: dict[str, float], logging: bool = False) -> None:
        self.fmu: FMU2Slave | None = FMU2Slave(
            guid=md.guid, unzipDirectory=str(unzipped), modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name
        )
        self.fmu.instantiate(loggingOn=logging)
        self.initialize(start)

    def initialize(self, start: dict[str, float]) -> None:
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        for name, value in start.items():
            if name == "dist_seed":
                self.fmu.setInteger([VR[name]], [int(value)])
            else:
                self.fmu.setReal([VR[name]], [value])
        self.fmu.exitInitializationMode()

    def step(self, t: float, dt: float, tau_right: float, tau_left: float) -> None:
        self.fmu.setReal([VR["tau_right"], VR["tau_left"]], [tau_right, tau_left])
        self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=dt)

    def outputs(self) -> list[float]:
        return self.fmu.getReal(OUT_VRS)

    def close(self) -> None:
        if self.fmu is not None:
            self.fmu.terminate()
            self.fmu.freeInstance()
            self.fmu = None


@pytest.fixture
def plant_factory(unzipped: Path, md: ModelDescription) -> Iterator:
    plants: list[Plant] = []

    def make(start: dict[str, float], name: str = "plant", logging: bool = False) -> Plant:
        plants.append(Plant(unzipped, md, name, start, logging))
        return plants[-1]

    yield make
    for plant in plants:
        plant.close()


def torques(t: float) -> tuple[float, float]:
    """A test input: both wheels driven, turning both ways."""
    return 1.0 + 0.5 * math.sin(3.0 * t), 0.8 * math.cos(2.0 * t)


def test_fmpy_validation_reports_no_problems(fmu_path: Path) -> None:
    assert validate_fmu(str(fmu_path)) == []


def test_model_description_is_complete(md: ModelDescription) -> None:
    assert [(v.name, v.valueReference) for v in md.modelVariables] == [(v.name, i) for i, v in enumerate(VARIABLES)]
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    assert float(md.defaultExperiment.stepSize) == 1e-3
    units = {u.name for u in md.unitDefinitions}
    for v, spec in zip(md.modelVariables, VARIABLES):
        assert v.description
        if spec.quantity is not None:
            assert v.unit == QUANTITY_UNITS[spec.quantity] and v.unit in units and v.declaredType is not None
    assert {v.name for v in md.modelVariables if v.causality == "input"} == {"tau_right", "tau_left"}
    assert [v.variable.name for v in md.outputs] == list(OUTPUT_NAMES)
    assert [u.variable.name for u in md.initialUnknowns] == list(OUTPUT_NAMES)
    x_c = next(u for u in md.initialUnknowns if u.variable.name == "x_c")
    assert {v.name for v in x_c.dependencies} == {"d", "x0", "theta0"}
    variables = {v.name: v for v in md.modelVariables}
    # A finite start meaning "no limit" (importers count an INF start as an error).
    assert float(variables["tau_max"].start) == sys.float_info.max
    # Quantities that must be > 0 have a positive min, so a tool cannot accept 0.
    for name in ("m", "I", "R", "r", "coulomb_smoothing", "max_step", "tau_max"):
        assert float(variables[name].min) > 0.0, name
    for name in ("viscous", "coulomb", "dist_noise_std"):
        assert float(variables[name].min) == 0.0, name
    assert [c for c in md.logCategories] and {"logStatusError", "logAll"} <= {c.name for c in md.logCategories}
    assert md.coSimulation.needsExecutionTool is False


def test_simulate_fmu_with_input_signals_matches_model(fmu_path: Path) -> None:
    start = SCENARIOS["friction-disturbance-noise"]
    sig_t = np.linspace(0.0, 3.0, 301)
    sig = np.array([torques(t) for t in sig_t])
    signals = np.array(
        list(zip(sig_t, sig[:, 0], sig[:, 1])), dtype=[("time", np.float64), ("tau_right", np.float64), ("tau_left", np.float64)]
    )
    result = simulate_fmu(
        str(fmu_path),
        start_time=0.0,
        stop_time=3.0,
        step_size=1e-3,
        output_interval=1e-3,
        input=signals,
        output=list(OUTPUT_NAMES),
        start_values=start,
        fmi_type="CoSimulation",
    )
    times = result["time"]
    assert len(times) == 3001
    model = model_for(start)
    for k in range(len(times)):
        expected = model.output_values()
        for name, value in zip(OUTPUT_NAMES, expected):
            assert result[name][k] == pytest.approx(value, abs=TOL), (name, times[k])
        if k + 1 < len(times):
            model.t_s = times[k]
            tau_r = np.interp(times[k], sig_t, sig[:, 0])
            tau_l = np.interp(times[k], sig_t, sig[:, 1])
            model.do_step(times[k + 1] - times[k], tau_r, tau_l)


@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
@pytest.mark.parametrize("dt", [1e-3, 1e-2])
def test_step_by_step_matches_model(plant_factory, scenario: str, dt: float) -> None:
    start = SCENARIOS[scenario]
    plant = plant_factory(start)
    model = model_for(start)
    assert plant.outputs() == pytest.approx(model.output_values(), abs=TOL)
    for k in range(round(2.0 / dt)):
        t = k * dt
        plant.step(t, dt, *torques(t))
        model.t_s = t
        model.do_step(dt, *torques(t))
        assert plant.outputs() == pytest.approx(model.output_values(), abs=TOL)


def test_two_instances_at_once_stay_independent(plant_factory) -> None:
    starts = [SCENARIOS["defaults"], {**SCENARIOS["paper-initial-state-saturated"], "tau_max": 5.0}]
    plants = [plant_factory(s, name=f"plant{i}") for i, s in enumerate(starts)]
    models = [model_for(s) for s in starts]
    for k in range(500):
        t = k * 1e-3
        for sign, plant, model in zip((1.0, -1.0), plants, models):
            plant.step(t, 1e-3, sign * 2.0, 0.5)
            model.do_step(1e-3, sign * 2.0, 0.5)
    for plant, model in zip(plants, models):
        assert plant.outputs() == pytest.approx(model.output_values(), abs=TOL)
    assert plants[0].outputs() != pytest.approx(plants[1].outputs(), abs=1e-3)


def run_trajectory(plant: Plant, t0: float, steps: int) -> list[list[float]]:
    rows = []
    for k in range(steps):
        t = t0 + k * 1e-3
        plant.step(t, 1e-3, *torques(t))
        rows.append(plant.outputs())
    return rows


def test_reset_and_reinstantiate_start_over(plant_factory) -> None:
    start = SCENARIOS["friction-disturbance-noise"]
    plant = plant_factory(start)
    first = run_trajectory(plant, 0.0, 300)
    plant.fmu.reset()
    plant.initialize(start)
    assert run_trajectory(plant, 0.0, 300) == first
    plant.close()
    again = plant_factory(start, name="again")
    assert run_trajectory(again, 0.0, 300) == first


@pytest.mark.parametrize("serialize", [False, True], ids=["get-set", "serialize-deserialize"])
def test_state_round_trip_restores_every_state(plant_factory, serialize: bool) -> None:
    """From a saved state the same inputs give bit-identical outputs (noise and wheel angles included)."""
    start = SCENARIOS["friction-disturbance-noise"]
    plant = plant_factory(start)
    run_trajectory(plant, 0.0, 400)
    state = plant.fmu.getFMUstate()
    continued = run_trajectory(plant, 0.4, 300)
    if serialize:
        data = plant.fmu.serializeFMUstate(state)
        other = plant_factory(SCENARIOS["defaults"], name="restored")  # other parameters until restored
        restored_state = other.fmu.deSerializeFMUstate(data)
        other.fmu.setFMUstate(restored_state)
        assert run_trajectory(other, 0.4, 300) == continued
        other.fmu.freeFMUstate(restored_state)
    else:
        plant.fmu.setFMUstate(state)
        assert run_trajectory(plant, 0.4, 300) == continued
    plant.fmu.freeFMUstate(state)


def split_serialized(blob: bytes) -> tuple[bytes, bytes]:
    """(header, the slave's JSON) of the binary's serialized state (fmu_plant/native): the header is
    magic 8, format version 4, mode 4, time 8, payload length 8."""
    return blob[:32], blob[32:]


def serialized_now(plant: Plant) -> bytes:
    state = plant.fmu.getFMUstate()
    blob = bytes(plant.fmu.serializeFMUstate(state))
    plant.fmu.freeFMUstate(state)
    return blob


@pytest.mark.parametrize("tau_right", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
@pytest.mark.parametrize("serialize", [False, True], ids=["get-set", "serialize-deserialize"])
def test_a_state_with_a_non_finite_torque_restores_and_its_step_is_refused(
    plant_factory, serialize: bool, tau_right: float
) -> None:
    """FMI 2.0, 2.1.8: the state the FMU returned restores as it was, the torque set for the next
    step with it, which the step refuses again (nothing non-finite reaches the integrator)."""
    start = SCENARIOS["friction-disturbance-noise"]
    plant, twin = plant_factory(start), plant_factory(start, name="twin")
    run_trajectory(plant, 0.0, 50)
    expected = run_trajectory(twin, 0.0, 80)[50:]
    plant.fmu.setReal([VR["tau_right"], VR["tau_left"]], [tau_right, 0.5])
    state = plant.fmu.getFMUstate()
    with pytest.raises(FMICallException) as info:
        plant.fmu.doStep(0.05, 1e-3)
    assert info.value.status == fmi2Discard
    target = plant
    if serialize:
        target = plant_factory(SCENARIOS["defaults"], name="restored")
        restored = target.fmu.deSerializeFMUstate(plant.fmu.serializeFMUstate(state))
        target.fmu.setFMUstate(restored)
        assert serialized_now(target) == bytes(plant.fmu.serializeFMUstate(state))  # exactly, bytes and all
        target.fmu.freeFMUstate(restored)
    else:
        plant.fmu.setFMUstate(state)
    plant.fmu.freeFMUstate(state)
    assert target.fmu.getReal([VR["tau_right"]]) == [pytest.approx(tau_right, nan_ok=True)]
    with pytest.raises(FMICallException) as info:
        target.fmu.doStep(0.05, 1e-3)
    assert info.value.status == fmi2Discard
    assert run_trajectory(target, 0.05, 30) == expected


def test_a_state_with_inconsistent_parameters_before_initialization_restores(unzipped: Path, md: ModelDescription) -> None:
    """Parameters set one by one are inconsistent for a moment (m = 100 before I = 10: I < m d^2);
    a state taken then restores them as they were, and initialization refuses them until I is set."""
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(unzipped), modelIdentifier="RobotPlant", instanceName="params")
    fmu.instantiate()
    try:
        fmu.setReal([VR["m"]], [100.0])
        state = fmu.getFMUstate()
        fmu.setReal([VR["I"]], [10.0])
        fmu.setFMUstate(fmu.deSerializeFMUstate(fmu.serializeFMUstate(state)))
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        assert fmu.getReal([VR["m"], VR["I"]]) == [100.0, 5.0]
        with pytest.raises(FMICallException) as info:
            fmu.exitInitializationMode()
        assert info.value.status == fmi2Error
        fmu.setReal([VR["I"]], [10.0])
        fmu.exitInitializationMode()
        model = RobotModel(PlantParams(m_kg=100.0, I_kgm2=10.0))
        fmu.setReal([VR["tau_right"], VR["tau_left"]], [1.0, 0.5])
        fmu.doStep(0.0, 1e-3)
        model.do_step(1e-3, 1.0, 0.5)
        assert fmu.getReal(OUT_VRS) == list(model.output_values())
        fmu.terminate()
    finally:
        fmu.freeInstance()


HEADER_CORRUPTIONS = {
    "magic": lambda h: b"FMI2PyX\0" + h[8:],
    "format-version-2": lambda h: h[:8] + (2).to_bytes(4, "little") + h[12:],
    "payload-length": lambda h: h[:24] + (int.from_bytes(h[24:32], "little") + 1).to_bytes(8, "little"),
    "mode": lambda h: h[:12] + (7).to_bytes(4, "little") + h[16:],
    "nan-time": lambda h: h[:16] + struct.pack("<d", math.nan) + h[24:],
    "truncated": lambda h: h[:20],
}


@pytest.mark.parametrize("corruption", sorted(HEADER_CORRUPTIONS))
def test_serialized_state_of_another_format_is_an_error(plant_factory, capsys, corruption: str) -> None:
    """The binary's header: another format or version, or lengths and fields no state has, are
    refused with fmi2Error before the slave sees the bytes; nothing changes."""
    plant = plant_factory(SCENARIOS["defaults"], logging=True)
    run_trajectory(plant, 0.0, 20)
    header, payload = split_serialized(serialized_now(plant))
    before = plant.outputs()
    with pytest.raises(FMICallException) as info:
        plant.fmu.deSerializeFMUstate(HEADER_CORRUPTIONS[corruption](header) + payload)
    assert info.value.status == fmi2Error
    assert "fmi2DeSerializeFMUstate" in capsys.readouterr().out
    assert plant.outputs() == before
    run_trajectory(plant, 0.02, 5)  # still usable


@pytest.mark.parametrize(
    "corrupt",
    [
        lambda s: s | {"values": "abc"},
        lambda s: s | {"values": s["values"][:-1]},
        lambda s: s | {"state": s["state"] + [0.0, 0.0]},
        lambda s: s | {"state": 7},
        lambda s: s | {"t_s": [1.0]},
        lambda s: {k: v for k, v in s.items() if k != "t_s"},
        lambda s: [1, 2, 3],
        lambda s: s | {"start_time": math.nan},
        lambda s: s | {"values": [*s["values"][:13], math.inf, *s["values"][14:]]},
        lambda s: s | {"values": [True, *s["values"][1:]]},
        lambda s: s | {"values": ["1.0", *s["values"][1:]]},
        lambda s: s | {"state": [math.nan, *s["state"][1:]]},
        lambda s: s | {"initialized": 1},
        lambda s: s | {"values": [*s["values"][:13], -1.0, *s["values"][14:]]},
    ],
    ids=[
        "values-not-a-list",
        "values-short",
        "state-long",
        "state-not-iterable",
        "time-not-a-number",
        "key-missing",
        "not-a-dict",
        "nan-start-time",
        "inf-mass",
        "bool-value",
        "string-value",
        "nan-state",
        "initialized-not-bool",
        "negative-mass",
    ],
)
def test_corrupt_serialized_state_is_an_error_and_changes_nothing(plant_factory, capsys, corrupt) -> None:
    plant = plant_factory(SCENARIOS["friction-disturbance-noise"], logging=True)
    run_trajectory(plant, 0.0, 50)
    saved = plant.fmu.getFMUstate()
    blob = bytes(plant.fmu.serializeFMUstate(saved))
    plant.fmu.freeFMUstate(saved)
    header, payload = split_serialized(blob)
    good = json.loads(payload.decode("utf-8"))
    before = plant.outputs()
    payload = json.dumps(corrupt(good)).encode("utf-8")
    bad = header[:24] + len(payload).to_bytes(8, "little") + payload
    with pytest.raises(FMICallException) as info:
        plant.fmu.deSerializeFMUstate(bad)
    assert info.value.status == fmi2Error
    assert "not a RobotPlant state" in capsys.readouterr().out
    assert plant.outputs() == before
    expected = run_trajectory(plant_factory(SCENARIOS["friction-disturbance-noise"], name="twin"), 0.0, 60)[50:]
    assert run_trajectory(plant, 0.05, 10) == expected


@pytest.mark.parametrize("tau_right", [math.nan, math.inf, -math.inf, 1e308], ids=["nan", "inf", "-inf", "diverges"])
def test_bad_torque_discards_the_step_and_keeps_the_state(plant_factory, capsys, tau_right: float) -> None:
    plant = plant_factory(SCENARIOS["paper-initial-state-saturated"] | {"tau_max": math.inf}, logging=True)
    run_trajectory(plant, 0.0, 10)
    before = plant.outputs()
    with pytest.raises(FMICallException) as info:
        plant.step(0.01, 1e-3, tau_right, 1e308 if tau_right == 1e308 else 0.0)
    assert info.value.status == fmi2Discard
    assert plant.outputs() == before
    assert "state unchanged" in capsys.readouterr().out
    # The instance is still usable and continues as if the bad step never happened.
    model = model_for(SCENARIOS["paper-initial-state-saturated"] | {"tau_max": math.inf})
    for k in range(10):
        model.do_step(1e-3, *torques(k * 1e-3))
    plant.step(0.01, 1e-3, 1.0, 1.0)
    model.do_step(1e-3, 1.0, 1.0)
    assert plant.outputs() == pytest.approx(model.output_values(), abs=TOL)


@pytest.mark.parametrize("dt_s", [1e308, 1e4], ids=["overflows", "too-many-substeps"])
def test_huge_step_size_discards_the_step_and_keeps_the_instance(plant_factory, capsys, dt_s: float) -> None:
    plant = plant_factory(SCENARIOS["defaults"], logging=True)
    run_trajectory(plant, 0.0, 10)
    before = plant.outputs()
    with pytest.raises(FMICallException) as info:
        plant.step(0.01, dt_s, 1.0, 1.0)
    assert info.value.status == fmi2Discard
    assert plant.outputs() == before
    assert "state unchanged" in capsys.readouterr().out
    plant.step(0.01, 1e-3, 1.0, 1.0)  # still usable


@pytest.mark.parametrize("logging", [False, True], ids=["logging-off", "logging-on"])
@pytest.mark.parametrize(("name", "value", "field"), [("m", -1.0, "m_kg"), ("I", 1.0, "I_kgm2"), ("r", 0.0, "r_m")])
def test_invalid_parameter_refuses_initialization_naming_it(
    unzipped: Path, md: ModelDescription, capsys, name: str, value: float, field: str, logging: bool
) -> None:
    """fmi2ExitInitializationMode is fmi2Error (the simulation cannot go on; FMI 2.0, 2.1.3), logged
    as an error also with logging off; nothing steps, and the instance stays in initialization
    mode, where the parameter can be corrected."""
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(unzipped), modelIdentifier="RobotPlant", instanceName="invalid")
    fmu.instantiate(loggingOn=logging)
    try:
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.setReal([VR[name]], [value])
        with pytest.raises(FMICallException) as info:
            fmu.exitInitializationMode()
        assert info.value.status == fmi2Error
        out = capsys.readouterr().out
        assert f"invalid parameters, initialization refused: PlantParams.{field} = {value!r}" in out
        assert out.count("[ERROR]") == 1 and "Traceback" not in out  # said once, not as a crash
        with pytest.raises(FMICallException) as info:
            fmu.doStep(0.0, 1e-3)
        assert info.value.status == fmi2Error
        fmu.setReal([VR[name]], [VARIABLES[VR[name]].start])
        fmu.exitInitializationMode()
        fmu.setReal([VR["tau_right"], VR["tau_left"]], [1.0, 0.5])
        fmu.doStep(0.0, 1e-3)
        model = RobotModel(PlantParams())
        model.do_step(1e-3, 1.0, 0.5)
        assert fmu.getReal(OUT_VRS) == list(model.output_values())
        fmu.terminate()
    finally:
        fmu.freeInstance()


def test_cli_build_writes_a_valid_fmu(tmp_path: Path) -> None:
    from fmu_plant.cli import main

    assert main(["build", "-o", str(tmp_path / "out")]) == 0
    built = tmp_path / "out" / "RobotPlant.fmu"
    assert validate_fmu(str(built)) == []


def test_model_description_carries_the_project_version(fmu_path: Path) -> None:
    """The version is written once (pyproject.toml); the FMU's modelDescription carries it."""
    with zipfile.ZipFile(fmu_path) as fmu:
        root = ET.fromstring(fmu.read("modelDescription.xml"))
    version = importlib.metadata.version("robot-adaptive-tracking")
    assert root.get("version") == version
    assert root.get("generationTool", "").startswith(f"fmu-plant {version} ")
