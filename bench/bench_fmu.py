"""Cost of one 1 ms plant step through the FMU, against the host's floor, in one run.

The floor is what a host pays anyway: the same FMI calls (setReal, doStep, getReal) on a trivial C
FMU with the plant's variables (bench/native/trivial_fmu.c, a model that does next to nothing),
plus the bare Python model step. Our FMU's step through fmpy and through raw ctypes is compared
with the floor of the same path. Also: FMU/bare ratio (for continuity), FMU size, instantiate time.
"""

from __future__ import annotations

import ctypes
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

from bench.common import Row, median_per_call_s
from fmu_plant.interface import VR
from fmu_plant.model import OUTPUT_NAMES, PlantParams, RobotModel

REPO = Path(__file__).resolve().parents[1]
TRIVIAL_SOURCE = REPO / "bench" / "native" / "trivial_fmu.c"
STEP_TIMER_SOURCE = REPO / "bench" / "native" / "step_timer.c"
DEBIAN_PYTHON = Path("/usr/bin/python3.11")
"""The CPython build the FMU's binary embeds (Debian's), as an executable."""
C_HOST_STEPS = 5000
FMI2_HEADERS = REPO / "fmu_plant" / "native" / "fmi2"
DT_S = 1e-3
CALLS = 10_000
ROUNDS = 7
TARGET_FLOOR_RATIO = 1.15
TARGET_RATIO = 1.5
TARGET_RATE = 40_000.0
TAU = (1.0, 0.5)
IN_VRS = [VR["tau_right"], VR["tau_left"]]
OUT_VRS = [VR[name] for name in OUTPUT_NAMES]
COLD_RUNS = 5

_COLD_INSTANTIATE = """
import sys, time
t0 = time.perf_counter()
from fmpy.fmi2 import FMU2Slave
fmu = FMU2Slave(guid=sys.argv[2], unzipDirectory=sys.argv[1], modelIdentifier="RobotPlant", instanceName="cold")
t1 = time.perf_counter()
fmu.instantiate()
t2 = time.perf_counter()
print(t2 - t1)
"""


_BARE_IN_DEBIAN_PYTHON = """
import sys, time
sys.path.insert(0, sys.argv[1])
from fmu_plant.model import PlantParams, RobotModel
model, n = RobotModel(PlantParams()), int(sys.argv[2])
model.do_step(1e-3, 1.0, 0.5)
t0 = time.perf_counter()
for _ in range(n):
    model.do_step(1e-3, 1.0, 0.5)
print((time.perf_counter() - t0) / n * 1e6)
"""


def _fmu_file(tmp: Path) -> Path:
    built = REPO / "build" / "RobotPlant.fmu"
    if built.exists():
        return built
    from fmu_plant.build import build_fmu

    return build_fmu(tmp)


def _trivial_fmu(tmp: Path) -> Path:
    """An unzipped FMU directory holding the trivial C FMU under the plant's model identifier."""
    root = tmp / "trivial"
    binary = root / "binaries" / "linux64" / "RobotPlant.so"
    binary.parent.mkdir(parents=True)
    (root / "resources").mkdir()
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        raise RuntimeError("bench_fmu needs gcc for the trivial C FMU")
    subprocess.run([cc, "-O2", "-shared", "-fPIC", f"-I{FMI2_HEADERS}", "-o", str(binary), str(TRIVIAL_SOURCE)], check=True)
    return root


class Stepper:
    """One initialized instance of an unzipped FMU, stepped through fmpy and through raw ctypes."""

    def __init__(self, root: Path, guid: str, name: str) -> None:
        from fmpy.fmi2 import FMU2Slave, fmi2Real, fmi2ValueReference

        self.fmu = FMU2Slave(guid=guid, unzipDirectory=str(root), modelIdentifier="RobotPlant", instanceName=name)
        self.fmu.instantiate()
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        self.t = 0.0
        self.c_in_vrs = (fmi2ValueReference * 2)(*IN_VRS)
        self.c_tau = (fmi2Real * 2)(*TAU)
        self.c_out_vrs = (fmi2ValueReference * len(OUT_VRS))(*OUT_VRS)
        self.c_out = (fmi2Real * len(OUT_VRS))()

    def fmpy_step(self) -> None:
        self.fmu.setReal(IN_VRS, list(TAU))
        self.fmu.doStep(currentCommunicationPoint=self.t, communicationStepSize=DT_S)
        self.t += DT_S
        self.fmu.getReal(OUT_VRS)

    def raw_step_fn(self) -> Callable[[], None]:
        dll, c = self.fmu.dll, self.fmu.component
        set_real, do_step, get_real = dll.fmi2SetReal, dll.fmi2DoStep, dll.fmi2GetReal
        c_in, c_tau, c_out_vrs, c_out, n_out = self.c_in_vrs, self.c_tau, self.c_out_vrs, self.c_out, len(OUT_VRS)
        dt = ctypes.c_double(DT_S)

        def raw_step() -> None:
            set_real(c, c_in, 2, c_tau)
            if do_step(c, ctypes.c_double(self.t), dt, 1) != 0:
                raise RuntimeError("doStep failed")
            self.t += DT_S
            get_real(c, c_out_vrs, n_out, c_out)

        return raw_step

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()


def _c_host_rounds(root: Path, guid: str, tmp: Path) -> list[tuple[float, float]]:
    """Per round: (our FMU's step in a plain C host, the bare step in Debian's python3.11), in us.

    In a C host the embedded interpreter is alone in the process, and Debian's python3.11 is the
    same CPython build: the difference is what the binary and the slave add, nothing else.
    """
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None or not DEBIAN_PYTHON.exists():
        return []
    timer = tmp / "step_timer"
    subprocess.run([cc, "-O2", f"-I{FMI2_HEADERS}", "-o", str(timer), str(STEP_TIMER_SOURCE), "-ldl"], check=True)
    uri = (root / "resources").as_uri()
    rounds = []
    for _ in range(ROUNDS):
        fmu_us = subprocess.run(
            [str(timer), str(root / "binaries/linux64/RobotPlant.so"), guid, uri, str(C_HOST_STEPS)],
            check=True,
            capture_output=True,
            text=True,
        ).stdout
        bare_us = subprocess.run(
            [str(DEBIAN_PYTHON), "-I", "-c", _BARE_IN_DEBIAN_PYTHON, str(REPO), str(C_HOST_STEPS)],
            check=True,
            capture_output=True,
            text=True,
        ).stdout
        rounds.append((float(fmu_us), float(bare_us)))
    return rounds


def _cold_instantiate_s(root: Path, guid: str) -> float:
    """Median time of the first fmi2Instantiate in a fresh process (starts the embedded interpreter)."""
    times = [
        float(
            subprocess.run(
                [sys.executable, "-c", _COLD_INSTANTIATE, str(root), guid], check=True, capture_output=True, text=True
            ).stdout
        )
        for _ in range(COLD_RUNS)
    ]
    return statistics.median(times)


def _warm_instantiate_s(root: Path, guid: str) -> float:
    """Median time of fmi2Instantiate + fmi2FreeInstance once the interpreter runs."""
    from fmpy.fmi2 import FMU2Slave

    fmu = FMU2Slave(guid=guid, unzipDirectory=str(root), modelIdentifier="RobotPlant", instanceName="warm")
    fmu.instantiate()
    first = fmu.component
    uri = (root / "resources").as_uri().encode()
    samples = []
    for i in range(20):
        t0 = time.perf_counter()
        c = fmu.fmi2Instantiate(f"w{i}".encode(), 1, guid.encode(), uri, ctypes.byref(fmu.callbacks), 0, 0)
        fmu.fmi2FreeInstance(c)
        samples.append(time.perf_counter() - t0)
    fmu.component = first
    fmu.freeInstance()
    return statistics.median(samples)


def bare_model_step() -> Callable[[], object]:
    """One call = one DT_S RK4 step of the bare Python model (default parameters, torques TAU): the
    "bare" step of the FMU rows, and the HIL bench's machine reference (bench_hil)."""
    model = RobotModel(PlantParams())
    return lambda: model.do_step(DT_S, *TAU)


def _in_a_thread(fn: Callable[[], object], calls: int) -> float:
    """``median_per_call_s(fn, calls, 1)`` measured in a new thread (a host's worker thread)."""
    result: list[float] = []
    worker = threading.Thread(target=lambda: result.append(median_per_call_s(fn, calls, repeats=1)))
    worker.start()
    worker.join()
    return result[0]


def run() -> list[Row]:
    from fmpy import extract, read_model_description

    bare_step = bare_model_step()

    with tempfile.TemporaryDirectory(prefix="bench_fmu_") as tmp_dir:
        tmp = Path(tmp_dir)
        fmu_file = _fmu_file(tmp)
        md = read_model_description(str(fmu_file))
        root = Path(extract(str(fmu_file), unzipdir=str(tmp / "ours")))
        ours = Stepper(root, md.guid, "ours")
        floor = Stepper(_trivial_fmu(tmp), md.guid, "trivial")
        ours_raw, floor_raw = ours.raw_step_fn(), floor.raw_step_fn()

        # Interleaved rounds, so load from other processes hits every side alike; ratios per round.
        samples = []
        for _ in range(ROUNDS):
            bare = median_per_call_s(bare_step, CALLS, repeats=1)
            samples.append(
                {
                    "bare": bare,
                    "ours_fmpy": median_per_call_s(ours.fmpy_step, CALLS, repeats=1),
                    "floor_fmpy": median_per_call_s(floor.fmpy_step, CALLS, repeats=1) + bare,
                    "ours_raw": median_per_call_s(ours_raw, CALLS, repeats=1),
                    "ours_raw_thread": _in_a_thread(ours_raw, CALLS),
                    "floor_raw": median_per_call_s(floor_raw, CALLS, repeats=1) + bare,
                }
            )
        ours.close()
        floor.close()
        c_host = _c_host_rounds(root, md.guid, tmp)
        cold_s = _cold_instantiate_s(root, md.guid)
        warm_s = _warm_instantiate_s(root, md.guid)

    def med(key: str) -> float:
        return statistics.median(s[key] for s in samples)

    def ratio(num: str, den: str) -> float:
        return statistics.median(s[num] / s[den] for s in samples)

    fmpy_ratio, raw_ratio, bare_ratio = (
        ratio("ours_fmpy", "floor_fmpy"),
        ratio("ours_raw", "floor_raw"),
        ratio("ours_fmpy", "bare"),
    )
    size_mb = fmu_file.stat().st_size / 1e6
    rate = 1.0 / med("ours_fmpy")
    c_host_rows = []
    if c_host:
        c_ratio = statistics.median(f / b for f, b in c_host)
        c_host_rows = [
            Row(
                "plant step via FMU in a C host (set+doStep+get)",
                statistics.median(f for f, _ in c_host),
                "us",
                "",
                None,
                "the embedded interpreter alone in the process",
            ),
            Row(
                "bare model step in Debian's python3.11",
                statistics.median(b for _, b in c_host),
                "us",
                "",
                None,
                "the CPython build the binary embeds",
            ),
            Row(
                "FMU step in a C host / bare step, same CPython build",
                c_ratio,
                "x",
                "",
                None,
                "what the binary and the slave add, without a second interpreter in the process",
            ),
        ]
    return [
        Row("plant step, bare model do_step (1 ms, RK4)", med("bare") * 1e6, "us"),
        Row("plant step via FMU (fmpy setReal+doStep+getReal)", med("ours_fmpy") * 1e6, "us"),
        Row("floor: trivial C FMU via fmpy + bare step", med("floor_fmpy") * 1e6, "us"),
        Row(
            "FMU step / floor, fmpy",
            fmpy_ratio,
            "x",
            f"<= {TARGET_FLOOR_RATIO}",
            fmpy_ratio <= TARGET_FLOOR_RATIO,
            "same run, per-round ratios; the floor is what the host and the model cost anyway",
        ),
        Row("plant step via FMU, raw ctypes calls", med("ours_raw") * 1e6, "us"),
        Row("floor: trivial C FMU via raw ctypes + bare step", med("floor_raw") * 1e6, "us"),
        Row(
            "plant step via FMU, raw ctypes, from a new thread",
            med("ours_raw_thread") * 1e6,
            "us",
            "",
            None,
            f"{ratio('ours_raw_thread', 'ours_raw'):.2f}x the main thread's; each host thread keeps its Python state",
        ),
        Row("FMU step / floor, raw ctypes", raw_ratio, "x", f"<= {TARGET_FLOOR_RATIO}", raw_ratio <= TARGET_FLOOR_RATIO),
        Row(
            "FMU step / bare model step (fmpy)",
            bare_ratio,
            "x",
            f"<= {TARGET_RATIO}",
            bare_ratio <= TARGET_RATIO,
            "the old ratio, for continuity",
        ),
        Row("FMU steps per second (fmpy)", rate, "steps/s", f">= {TARGET_RATE:.0f}", rate >= TARGET_RATE),
        *c_host_rows,
        Row("FMU size", size_mb, "MB", "", None, "RobotPlant.fmu, embedded CPython and its stdlib subset included"),
        Row(
            "first fmi2Instantiate in a process",
            cold_s * 1e3,
            "ms",
            "",
            None,
            f"starts the embedded interpreter; median of {COLD_RUNS} fresh processes",
        ),
        Row(
            "fmi2Instantiate + fmi2FreeInstance, interpreter running",
            warm_s * 1e3,
            "ms",
            "",
            None,
            "a new slave object; the free runs a full gc collection",
        ),
    ]
