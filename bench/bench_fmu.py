"""Cost of one 1 ms plant step through the FMU (fmpy FMU2Slave) against the bare model, same run."""

from __future__ import annotations

import statistics
import tempfile
from pathlib import Path

from bench.common import Row, median_per_call_s
from fmu_plant.interface import VR
from fmu_plant.model import OUTPUT_NAMES, PlantParams, RobotModel

REPO = Path(__file__).resolve().parents[1]
DT_S = 1e-3
CALLS = 20_000
ROUNDS = 7
TARGET_RATIO = 1.5
TARGET_RATE = 40_000.0
TAU = (1.0, 0.5)


def _fmu_file(tmp: Path) -> Path:
    built = REPO / "build" / "RobotPlant.fmu"
    if built.exists():
        return built
    from fmu_plant.build import build_fmu

    return build_fmu(tmp)


def run() -> list[Row]:
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave, fmi2Real, fmi2ValueReference

    model = RobotModel(PlantParams())

    def bare_step() -> None:
        model.do_step(DT_S, *TAU)

    with tempfile.TemporaryDirectory(prefix="bench_fmu_") as tmp:
        fmu_file = _fmu_file(Path(tmp))
        md = read_model_description(str(fmu_file))
        fmu = FMU2Slave(
            guid=md.guid,
            unzipDirectory=extract(str(fmu_file), unzipdir=str(Path(tmp) / "x")),
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName="bench",
        )
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        in_vrs = [VR["tau_right"], VR["tau_left"]]
        out_vrs = [VR[name] for name in OUTPUT_NAMES]
        clock = [0.0]

        def fmu_step() -> list[float]:
            fmu.setReal(in_vrs, list(TAU))
            fmu.doStep(currentCommunicationPoint=clock[0], communicationStepSize=DT_S)
            clock[0] += DT_S
            return list(fmu.getReal(out_vrs))

        # Interleaved rounds, so load from other processes hits both sides alike.
        samples = [
            (median_per_call_s(bare_step, CALLS, repeats=1), median_per_call_s(fmu_step, CALLS, repeats=1)) for _ in range(ROUNDS)
        ]
        bare_s = statistics.median(b for b, _ in samples)
        fmu_s = statistics.median(f for _, f in samples)
        ratio = statistics.median(f / b for b, f in samples)

        # The same three FMI calls on preallocated ctypes arrays: what fmpy's wrappers cost on top.
        c = fmu.component
        set_real, do_step, get_real = fmu.dll.fmi2SetReal, fmu.dll.fmi2DoStep, fmu.dll.fmi2GetReal
        c_in_vrs = (fmi2ValueReference * 2)(*in_vrs)
        c_tau = (fmi2Real * 2)(*TAU)
        c_out_vrs = (fmi2ValueReference * len(out_vrs))(*out_vrs)
        c_out = (fmi2Real * len(out_vrs))()
        n_out = len(out_vrs)

        def raw_step() -> None:
            set_real(c, c_in_vrs, 2, c_tau)
            do_step(c, clock[0], DT_S, 1)
            clock[0] += DT_S
            get_real(c, c_out_vrs, n_out, c_out)

        raw_s = median_per_call_s(raw_step, CALLS)
        fmu.terminate()
        fmu.freeInstance()

    rate = 1.0 / fmu_s
    return [
        Row("plant step, bare model do_step (1 ms, RK4)", bare_s * 1e6, "us"),
        Row("plant step via FMU (fmpy setReal+doStep+getReal)", fmu_s * 1e6, "us"),
        Row(
            "FMU step / bare model step",
            ratio,
            "x",
            f"<= {TARGET_RATIO}",
            ratio <= TARGET_RATIO,
            "same run; the fixed cost is pythonfmu's C++/Python crossing x3 and fmpy's ctypes wrappers",
        ),
        Row("FMU steps per second (fmpy)", rate, "steps/s", f">= {TARGET_RATE:.0f}", rate >= TARGET_RATE),
        Row(
            "plant step via FMU, raw ctypes calls",
            raw_s * 1e6,
            "us",
            "",
            None,
            f"same FMI calls without fmpy's wrappers: {raw_s / bare_s:.2f}x bare",
        ),
    ]
