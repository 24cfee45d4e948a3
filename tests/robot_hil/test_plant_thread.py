"""The plant FMU's steps on a thread of its own (robot_hil.plant_thread): the same results as steps in the caller's thread."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import fmi2Discard

from robot_hil import plant_thread
from robot_hil.cli import plant_thread_wanted
from robot_hil.config import RigConfig
from robot_hil.drive_options import default_drive_config
from robot_hil.fmu import FmuPlant
from robot_sim.scenario import scenario_preset

SCENARIO = scenario_preset("paper-circle")
STEPS = 2000


def trajectory(plant: FmuPlant, steps: int, first: int = 0) -> list[tuple[float, ...]]:
    """Outputs before each of ``steps`` 1 ms steps under a torque that changes every step, then after the last."""
    outputs = []
    for i in range(first, first + steps):
        outputs.append(tuple(plant.outputs()))
        plant.step(1e-3, 0.05 * (i % 7) - 0.1, 0.02 + 1e-5 * i)
    return [*outputs, tuple(plant.outputs())]


@pytest.fixture
def plants(fmu_path: Path):
    """``make(own_thread)``: a plant of the paper circle, closed after the test."""
    made: list[FmuPlant] = []

    def make(own_thread: bool) -> FmuPlant:
        made.append(FmuPlant(fmu_path, SCENARIO.plant, SCENARIO.initial_state, own_thread=own_thread))
        return made[-1]

    yield make
    for plant in made:
        plant.close()


def test_steps_on_the_thread_are_bit_identical_to_steps_in_the_caller(plants) -> None:
    assert trajectory(plants(True), STEPS) == trajectory(plants(False), STEPS)


def test_a_discarded_step_raises_as_in_the_caller_and_the_plant_goes_on(plants) -> None:
    outcomes = []
    for own_thread in (False, True):
        plant = plants(own_thread)
        before = trajectory(plant, 10)[-1]
        with pytest.raises(FMICallException) as info:
            plant.step(1e-3, 1e308, 0.0)  # the model diverges: fmi2Discard, state unchanged
        assert (info.value.function, info.value.status) == ("fmi2DoStep", fmi2Discard)
        assert tuple(plant.outputs()) == before and plant.t_s == pytest.approx(0.01)
        outcomes.append(trajectory(plant, 50, first=10))
    assert outcomes[0] == outcomes[1]


def test_a_stopped_plant_thread_refuses_steps_instead_of_crashing(plants) -> None:
    plant = plants(True)
    thread = plant._thread
    assert thread is not None
    thread.stop()
    thread.stop()  # idempotent
    with pytest.raises(RuntimeError, match="stopped"):
        thread.post(0.0, 0.0, 0.0, 1e-3)
    with pytest.raises(RuntimeError, match="stopped"):
        thread.wait(plant._out_val)
    plant._thread = None  # the plant closes without it


def test_reset_forgets_the_outputs_of_the_last_step(plants) -> None:
    plant = plants(True)
    start = tuple(plant.outputs())
    trajectory(plant, 100)
    plant.reset(SCENARIO.plant, SCENARIO.initial_state)
    assert tuple(plant.outputs()) == start
    assert trajectory(plant, 100) == trajectory(plants(False), 100)


def test_an_idle_plant_thread_sleeps(plants) -> None:
    """While steps come the thread spins; 2 ms after the last one it sleeps (no CPU while a run pauses).
    CPU time of the whole process over 0.5 s of idling: a spinning thread would use all of it."""
    plant = plants(True)
    trajectory(plant, 10)
    time.sleep(0.05)
    cpu0, wall0 = time.process_time(), time.monotonic()
    time.sleep(0.5)
    cpu_s, wall_s = time.process_time() - cpu0, time.monotonic() - wall0
    assert cpu_s < 0.2 * wall_s, f"{cpu_s:.3f} s of CPU in {wall_s:.3f} s idle"
    assert len(trajectory(plant, 10)) == 11  # and it wakes up for the next step


def test_with_no_core_to_spare_the_steps_run_in_the_caller(fmu_path: Path) -> None:
    """The process on one CPU: the plant's thread cannot take a step up while the caller waits, so
    the caller takes each back after 20 us, and after a window of them backs off to stepping itself
    (the thread sleeps). Same results; a loaded machine costs little more than no thread at all."""
    affinity = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(affinity)})
    try:
        plant = FmuPlant(fmu_path, SCENARIO.plant, SCENARIO.initial_state, own_thread=True)
        try:
            outputs = trajectory(plant, 3000)
        finally:
            plant.close()
    finally:
        os.sched_setaffinity(0, affinity)
    assert plant.steps_in_caller > 2500
    reference = FmuPlant(fmu_path, SCENARIO.plant, SCENARIO.initial_state)
    try:
        assert outputs == trajectory(reference, 3000)
    finally:
        reference.close()


def test_without_a_c_compiler_the_helper_is_unavailable_with_the_reason(monkeypatch, tmp_path: Path) -> None:
    monkeypatch.setenv("ROBOT_HIL_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(plant_thread.shutil, "which", lambda name: None)
    plant_thread.library.cache_clear()
    try:
        with pytest.raises(plant_thread.PlantThreadUnavailable, match="no C compiler"):
            plant_thread.library()
    finally:
        plant_thread.library.cache_clear()


def test_the_helper_is_built_once_into_the_cache(monkeypatch, tmp_path: Path) -> None:
    monkeypatch.setenv("ROBOT_HIL_CACHE", str(tmp_path))
    plant_thread.library.cache_clear()
    try:
        plant_thread.library()
        built = {p.name: p.stat().st_mtime_ns for p in tmp_path.iterdir()}
        plant_thread.library.cache_clear()
        plant_thread.library()
        assert built == {p.name: p.stat().st_mtime_ns for p in tmp_path.iterdir()}
        (name,) = built
        assert name.startswith("plant_thread-") and name.endswith(".so")
    finally:
        plant_thread.library.cache_clear()


def _unavailable() -> None:
    raise plant_thread.PlantThreadUnavailable("no C compiler")


@pytest.mark.parametrize(
    ("choice", "clock", "cpus", "builds", "wanted"),
    [
        ("auto", "lockstep", 2, True, True),
        ("auto", "lockstep", 1, True, False),  # one CPU: a spinning thread would take the drive's core
        ("auto", "realtime", 2, True, False),
        ("auto", "lockstep", 2, False, False),  # no helper: the plant in this thread, as before
        ("on", "lockstep", 1, True, True),
        ("off", "lockstep", 2, True, False),
    ],
)
def test_robot_hil_run_chooses_the_plant_thread(
    monkeypatch, fmu_path: Path, choice: str, clock: str, cpus: int, builds: bool, wanted: bool
) -> None:
    monkeypatch.setattr(plant_thread, "cpus_available", lambda: cpus)
    monkeypatch.setattr(plant_thread, "library", (lambda: None) if builds else _unavailable)
    cfg = RigConfig(SCENARIO, fmu_path, default_drive_config(SCENARIO), clock=clock)
    assert plant_thread_wanted(choice, cfg) is wanted


def test_robot_hil_run_with_the_plant_thread_on_says_why_it_cannot(monkeypatch, fmu_path: Path) -> None:
    monkeypatch.setattr(plant_thread, "library", _unavailable)
    cfg = RigConfig(SCENARIO, fmu_path, default_drive_config(SCENARIO))
    with pytest.raises(plant_thread.PlantThreadUnavailable, match="no C compiler"):
        plant_thread_wanted("on", cfg)
