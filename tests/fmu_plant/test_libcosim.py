"""An independent importer: libcosim (Open Simulation Platform, via libcosimpy) runs the FMU."""

from __future__ import annotations

from pathlib import Path

import pytest
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimObserver import CosimObserver
from libcosimpy.CosimSlave import CosimLocalSlave

from fmu_plant.interface import VR
from fmu_plant.model import OUTPUT_NAMES, PlantParams, RobotModel

TOL = 1e-9
STEP_NS = 1_000_000  # 1 ms
DURATION_NS = 10_000_000_000  # 10 s
TAU = (1.5, -0.5)


def test_libcosim_runs_10_s_at_1_ms_like_the_plain_model(fmu_path: Path) -> None:
    execution = CosimExecution.from_step_size(step_size=STEP_NS)
    plant = execution.add_local_slave(CosimLocalSlave(fmu_path=str(fmu_path), instance_name="plant"))
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    assert execution.real_initial_value(plant, VR["tau_right"], TAU[0])
    assert execution.real_initial_value(plant, VR["tau_left"], TAU[1])
    assert execution.simulate_until(target_time=DURATION_NS)
    got = observer.last_real_values(plant, [VR[name] for name in OUTPUT_NAMES])

    model = RobotModel(PlantParams())
    for _ in range(DURATION_NS // STEP_NS):
        model.do_step(STEP_NS * 1e-9, *TAU)
    assert got == pytest.approx(list(model.output_values()), abs=TOL)
    assert execution.status().current_time == DURATION_NS
