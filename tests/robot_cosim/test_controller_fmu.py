"""RobotController.fmu on its own: the modelDescription, the shipped law, sampled-data semantics, state, bad input."""

from __future__ import annotations

import json
import math
import struct
import zipfile
from pathlib import Path

import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import fmi2Discard, fmi2Error
from fmpy.validation import validate_fmu

from robot_cosim.controller_interface import OUTPUTS, PARAMETERS, VARIABLES, config_from_parameters, parameters_from_config
from robot_sim.scenario import scenario_preset

REPO = Path(__file__).resolve().parents[2]
OUT = [v.name for v in OUTPUTS]
T = 1e-3
# The paper's initial state: pose of M, and the wheel speeds of v = 10 m/s, omega = 10 rad/s (R = 0.75 m, r = 0.15 m).
INPUTS = {"x": 0.1, "y": -0.1, "theta": 0.1, "wheel_speed_right": (10.0 + 7.5) / 0.15, "wheel_speed_left": (10.0 - 7.5) / 0.15}


def test_validates_clean_with_fmpy(controller_fmu: Path) -> None:
    assert validate_fmu(str(controller_fmu)) == []


def test_model_description_declares_units_feedthrough_and_sampled_outputs(controller_fmu: Path) -> None:
    md = read_model_description(str(controller_fmu))
    by_name = {v.name: v for v in md.modelVariables}
    assert [v.name for v in md.modelVariables] == [v.name for v in VARIABLES]
    for var in VARIABLES:
        declared = by_name[var.name]
        assert declared.description
        assert declared.unit == var.unit
    inputs = [v for v in md.modelVariables if v.causality == "input"]
    assert [v.name for v in inputs] == ["x", "y", "theta", "wheel_speed_right", "wheel_speed_left"]
    assert [u.variable.name for u in md.outputs] == OUT
    for unknown in md.outputs:
        assert unknown.variable.variability == "discrete"
        assert sorted(d.name for d in unknown.dependencies) == sorted(v.name for v in inputs)  # direct feedthrough
    assert [u.variable.name for u in md.initialUnknowns] == OUT
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    assert by_name["tau_max_Nm"].start == "INF"


def test_ships_the_law_itself(controller_fmu: Path) -> None:
    """The FMU's resources hold the service's law modules (and the odometry with the protocol's angle
    helpers it imports) byte for byte: no copy of the equations."""
    shipped = [*(REPO / "controller_service" / "law").glob("*.py")]
    shipped += [REPO / "controller_service" / "service" / "odometry.py", REPO / "can_protocol" / "angles.py"]
    with zipfile.ZipFile(controller_fmu) as fmu:
        for source in shipped:
            assert fmu.read(f"resources/{source.relative_to(REPO)}") == source.read_bytes(), source


@pytest.mark.parametrize("kind", ["adaptive", "known-offset", "fierro-lewis"])
def test_parameters_round_trip_the_law_config(kind: str) -> None:
    config = scenario_preset("slow-circle", kind).resolved_controller_config()
    assert config_from_parameters(parameters_from_config(config)) == config


def test_outputs_feed_through_at_a_control_instant_and_hold_until_the_next(controller_factory) -> None:
    c = controller_factory()
    c.set_inputs(**INPUTS)
    tau0 = c.get("tau_right", "tau_left")
    assert tau0 != [0.0, 0.0]
    c.fmu.doStep(0.0, T / 2)  # the instant t = 0 is run; t = T/2 is between instants
    assert c.get("tau_right", "tau_left") == tau0
    c.set_inputs(**(INPUTS | {"x": 0.2}))  # not a control instant: held
    assert c.get("tau_right", "tau_left") == tau0
    c.fmu.doStep(T / 2, T / 2)
    assert c.get("tau_right", "tau_left") == tau0  # t = T, no new sample yet
    c.set_inputs(**(INPUTS | {"x": 0.2}))
    assert c.get("tau_right", "tau_left") != tau0  # the sample of t = T


@pytest.mark.parametrize("multiple", [2, 5, 10])
def test_a_step_of_n_periods_equals_n_steps_of_one_period(controller_factory, multiple: int) -> None:
    one, many = controller_factory(name="one"), controller_factory(name="many")
    for c in (one, many):
        c.set_inputs(**INPUTS)
    for k in range(3):
        many.fmu.doStep(k * multiple * T, multiple * T)
        for j in range(multiple):
            one.fmu.doStep((k * multiple + j) * T, T)
        assert one.get(*OUT) == many.get(*OUT)
    assert one.get("phi_hat[0]") != [0.8]  # the estimates moved


def run(c, t0: float, steps: int) -> list[list[float]]:
    """Steps of T with inputs that depend on time (a host feeding a moving robot); the outputs after each sample."""
    rows = []
    for k in range(steps):
        t = t0 + k * T
        c.set_inputs(**(INPUTS | {"x": 0.1 + 10.0 * t, "theta": 0.1 + 10.0 * t}))
        rows.append(c.get(*OUT))
        c.fmu.doStep(t, T)
    return rows


def test_state_round_trip_mid_run_is_bit_identical(controller_factory) -> None:
    c = controller_factory()
    run(c, 0.0, 200)
    state = c.fmu.getFMUstate()
    first = run(c, 0.2, 100)
    c.fmu.setFMUstate(state)
    assert run(c, 0.2, 100) == first
    # Serialized, restored in another instance.
    c.fmu.setFMUstate(state)
    blob = c.fmu.serializeFMUstate(state)
    c.fmu.freeFMUstate(state)
    twin = controller_factory(name="twin")
    restored = twin.fmu.deSerializeFMUstate(blob)
    twin.fmu.setFMUstate(restored)
    twin.fmu.freeFMUstate(restored)
    assert run(twin, 0.2, 100) == first


def test_a_corrupt_serialized_state_is_refused(controller_factory) -> None:
    c, twin = controller_factory(), controller_factory(name="twin")
    run(c, 0.0, 20)
    run(twin, 0.0, 20)
    state = c.fmu.getFMUstate()
    blob = bytes(c.fmu.serializeFMUstate(state))
    header, payload = blob[:32], json.loads(blob[32:])
    payload["estimates"] = ["a", 1.0, 1.0, 1.0]
    forged = json.dumps(payload).encode()
    forged = header[:24] + struct.pack("<Q", len(forged)) + forged  # a well-formed header around a bad payload
    before = c.get(*OUT)
    for bad in (b"garbage", forged):
        with pytest.raises(FMICallException) as info:
            c.fmu.setFMUstate(c.fmu.deSerializeFMUstate(bad))
        assert info.value.status == fmi2Error
        assert c.get(*OUT) == before
    c.fmu.freeFMUstate(state)
    assert run(c, 0.02, 10) == run(twin, 0.02, 10)


def test_state_round_trip_with_a_pending_sample(controller_factory) -> None:
    c = controller_factory()
    run(c, 0.0, 50)
    c.set_inputs(**INPUTS)
    pending = c.get(*OUT)
    state = c.fmu.getFMUstate()
    c.fmu.doStep(0.05, T)
    after = run(c, 0.051, 20)
    c.fmu.setFMUstate(state)
    assert c.get(*OUT) == pending
    c.fmu.doStep(0.05, T)
    assert run(c, 0.051, 20) == after


@pytest.mark.parametrize(
    ("parameters", "named"),
    [
        ({"gains.k1": -1.0}, "gains.k1 = -1.0"),
        ({"gains.a": 0.0}, "gains.a = 0.0"),
        ({"control_period_s": 0.0}, "control_period_s = 0.0"),
        ({"geometry.r_m": -0.15}, "geometry.r_m = -0.15"),
        ({"gains.gamma[0,0]": -1.0}, "gains.gamma = "),
        ({"gains.gamma[0,1]": math.nan}, "gains.gamma[0,1] = nan"),
        ({"controller": "pid"}, "controller = 'pid'"),
        ({"reference": "square"}, "reference = 'square'"),
        ({"pose.source": "gps"}, "pose.source = 'gps'"),
        ({"controller": "fierro-lewis", "fierro_lewis.kx": -2.0}, "fierro_lewis.kx = -2.0"),
        ({"controller": "known-offset", "gains.k3": -2.0}, "gains.k3 = -2.0"),
        ({"projection.enabled": True, "d_hat0_m": 0.9}, "d_hat0_m = 0.9"),
    ],
    ids=[
        "k1",
        "a",
        "period",
        "r",
        "gamma",
        "gamma-nan",
        "kind",
        "reference",
        "pose-source",
        "fierro-lewis-kx",
        "known-offset-k3",
        "projection",
    ],
)
def test_bad_parameters_refuse_initialization_naming_the_field(controller_factory, capsys, parameters, named: str) -> None:
    c = controller_factory(parameters, logging=True, initialize=False)
    with pytest.raises(FMICallException) as info:
        c.initialize()
    assert info.value.status == fmi2Error
    out = capsys.readouterr().out
    assert f"invalid parameters, initialization refused: {named}" in out
    assert out.count("[ERROR]") == 1 and "Traceback" not in out  # said once, not as a crash
    with pytest.raises(FMICallException) as info:  # and nothing runs
        c.fmu.doStep(0.0, T)
    assert info.value.status == fmi2Error


@pytest.mark.parametrize("name", ["x", "y", "theta", "wheel_speed_right", "wheel_speed_left"])
@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_non_finite_input_discards_the_step_with_estimates_unchanged(controller_factory, capsys, name: str, value: float) -> None:
    c, twin = controller_factory(logging=True), controller_factory(name="twin")
    run(c, 0.0, 20)
    run(twin, 0.0, 20)
    before = c.get(*OUT)
    c.set_inputs(**(INPUTS | {name: value}))
    with pytest.raises(FMICallException) as info:
        c.fmu.doStep(0.02, T)
    assert info.value.status == fmi2Discard
    assert c.get(*OUT) == before  # torques, errors and estimates as before the bad sample
    assert f"{name} = {value!r}" in capsys.readouterr().out
    # Usable, and continues as if the bad sample never came.
    assert run(c, 0.02, 10) == run(twin, 0.02, 10)


def test_parameters_cannot_change_after_initialization(controller_factory, capsys) -> None:
    c = controller_factory(logging=True)
    with pytest.raises(FMICallException) as info:
        c.fmu.setReal([c.vr["gains.k1"]], [5.0])
    assert info.value.status == fmi2Error
    assert "gains.k1" in capsys.readouterr().out
    assert c.fmu.getReal([c.vr["gains.k1"]]) == [next(p.start for p in PARAMETERS if p.name == "gains.k1")]


def test_odometry_places_m_with_the_previous_instants_d_hat_as_the_service(controller_factory) -> None:
    """pose.source = odometry: the service's PoseEstimator integrates the wheel speeds, and M is placed
    with the d_hat of the previous law update (d_hat(0) at first), as controller_service's loop does."""
    from controller_service.law import Measurement, make_controller, make_reference
    from controller_service.service.odometry import Pose, PoseEstimator

    axle = {"pose.initial_axle_x_m": 0.05, "pose.initial_axle_y_m": -0.1, "pose.initial_theta_rad": 0.1}
    c = controller_factory({"pose.source": "odometry", **axle})
    law, reference = make_controller("adaptive"), make_reference("paper-circle", 0.25, (0.0, 0.0, 0.0))
    estimator = PoseEstimator("odometry", math.inf, Pose(0.05, -0.1, 0.1), reference.sample(0.0).theta_rad)
    d_hat, moved = 0.2, False
    for k in range(50):
        speeds = {"wheel_speed_right": 110.0 + 0.5 * k, "wheel_speed_left": 20.0 - 0.2 * k}  # omega != omega_r: d_hat moves
        c.set_inputs(x=math.nan, y=math.nan, theta=math.nan, **speeds)  # the pose inputs are unused
        got = c.get(*OUT)
        c.fmu.doStep(k * T, T)
        meas = Measurement.from_wheel_speeds(0.0, 0.0, 0.0, speeds["wheel_speed_right"], speeds["wheel_speed_left"], 0.15, 0.75)
        pose = estimator.advance(meas.v_mps, meas.w_radps, T, d_hat)
        out = law.update(reference.sample(k * T), meas._replace(x_m=pose.x_m, y_m=pose.y_m, theta_rad=pose.theta_rad), T)
        moved |= k > 0 and d_hat != out.d_hat
        d_hat = out.d_hat
        assert got == [out.tau_right_Nm, out.tau_left_Nm, out.e1, out.e2, out.e3, out.eta1, out.eta2, out.d_hat, *out.phi_hat]
    assert moved  # the previous and the current d_hat differ, so the test tells them apart


def test_reset_starts_over(controller_factory) -> None:
    c, fresh = controller_factory(), controller_factory(name="fresh")
    run(c, 0.0, 30)
    c.fmu.reset()
    c.fmu.setupExperiment(startTime=0.0)
    c.fmu.enterInitializationMode()
    c.fmu.exitInitializationMode()
    assert run(c, 0.0, 30) == run(fresh, 0.0, 30)


START_OUTPUTS = {
    "nothing-set": {},
    "parameter-set-to-its-start": {"gains.k1": 2.0},
    "input-set-to-its-start": {"x": 0.0},
}


@pytest.mark.parametrize("preset", START_OUTPUTS.values(), ids=START_OUTPUTS.keys())
def test_outputs_in_initialization_mode_are_calculated_from_the_variables(controller_factory, preset) -> None:
    """Initial unknowns (initial = calculated): the law's outputs of the current variables, start values
    where none was set, the same whether or not the host set any; after initialization too."""
    c = controller_factory(initialize=False)
    for name, value in preset.items():
        c.fmu.setReal([c.vr[name]], [value])
    reference = controller_factory(name="reference", initialize=False)
    reference.set_inputs(x=0.0)  # every variable at its start value, set explicitly
    expected = reference.get(*OUT)
    assert expected[:2] != [0.0, 0.0]
    assert c.get(*OUT) == expected
    c.initialize()
    assert c.get(*OUT) == expected
    c.fmu.doStep(0.0, T)
    assert c.get(*OUT) == expected  # the torque of t = 0, held


def round_trip(c, twin) -> None:
    """c's state restored in c (fmi2SetFMUstate) and, serialized, in twin (fmi2DeSerializeFMUstate)."""
    state = c.fmu.getFMUstate()
    c.fmu.setFMUstate(state)
    blob = c.fmu.serializeFMUstate(state)
    c.fmu.freeFMUstate(state)
    restored = twin.fmu.deSerializeFMUstate(blob)
    twin.fmu.setFMUstate(restored)
    twin.fmu.freeFMUstate(restored)


@pytest.mark.parametrize("name", ["x", "theta", "wheel_speed_left"])
@pytest.mark.parametrize("value", [math.nan, -math.inf])
def test_a_state_with_a_non_finite_input_restores_and_the_step_still_refuses_it(controller_factory, name, value) -> None:
    c, twin, clean = controller_factory(), controller_factory(name="twin"), controller_factory(name="clean")
    run(c, 0.0, 20)
    run(clean, 0.0, 20)
    c.set_inputs(**(INPUTS | {name: value}))
    round_trip(c, twin)
    for restored in (c, twin):
        with pytest.raises(FMICallException) as info:
            restored.fmu.doStep(0.02, T)
        assert info.value.status == fmi2Discard  # kept from the law's integrators
    assert run(c, 0.02, 10) == run(twin, 0.02, 10) == run(clean, 0.02, 10)


@pytest.mark.parametrize(
    ("parameters", "named"),
    [
        ({"control_period_s": -1.0}, "control_period_s = -1.0"),
        ({"gains.k1": math.nan}, "gains.k1 = nan"),
        ({"d_hat0_m": math.inf}, "d_hat0_m = inf"),
        ({"controller": "pid"}, "controller = 'pid'"),
        ({"projection.enabled": True, "d_hat0_m": 0.9}, "d_hat0_m = 0.9"),  # consistent once d_hat0_m is set back
    ],
    ids=["period", "k1-nan", "d_hat0-inf", "kind", "projection"],
)
def test_a_state_before_initialization_restores_with_any_parameter_values(controller_factory, capsys, parameters, named) -> None:
    c, twin = controller_factory(logging=True, initialize=False), controller_factory(name="twin", initialize=False)
    for key, value in parameters.items():  # one by one, a state after each
        setter = {"Real": c.fmu.setReal, "Boolean": c.fmu.setBoolean, "String": c.fmu.setString}[c.types[key]]
        setter([c.vr[key]], [value])
        round_trip(c, twin)
    for restored in (c, twin):
        with pytest.raises(FMICallException) as info:
            restored.initialize()
        assert info.value.status == fmi2Error
    assert f"[ERROR] invalid parameters, initialization refused: {named}" in capsys.readouterr().out
    start = {p.name: p.start for p in PARAMETERS}
    for restored in (c, twin):  # still in initialization mode: corrected, it runs
        for key in parameters:
            setter = {"Real": restored.fmu.setReal, "Boolean": restored.fmu.setBoolean, "String": restored.fmu.setString}
            setter[restored.types[key]]([restored.vr[key]], [start[key]])
        restored.initialize()
    assert run(c, 0.0, 10) == run(twin, 0.0, 10) == run(controller_factory(name="fresh"), 0.0, 10)


@pytest.mark.parametrize("logging", [True, False])
def test_messages_carry_the_status_the_call_returns(controller_factory, capsys, logging: bool) -> None:
    """With a NaN input at a control instant: fmi2GetReal returns fmi2OK (the held torque) and its note
    is an OK message; fmi2DoStep returns fmi2Discard with a DISCARD message, and none with logging off."""
    c = controller_factory(logging=logging)
    run(c, 0.0, 5)
    held = c.get(*OUT)
    c.set_inputs(**(INPUTS | {"x": math.nan}))
    assert c.get(*OUT) == held
    with pytest.raises(FMICallException) as info:
        c.fmu.doStep(5 * T, T)
    assert info.value.status == fmi2Discard
    lines = capsys.readouterr().out.splitlines()
    if not logging:
        assert lines == []
        return
    assert [line.split("]")[0] for line in lines] == ["[OK", "[DISCARD"]
    assert "keep the last torque" in lines[0]
    assert "x = nan" in lines[1]
