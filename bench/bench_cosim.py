"""Real-time factor of the SSP closed loop (paper circle, 1 ms) under libcosim and under fmpy, and of the same loop in-process.

One run of each per round, rounds interleaved; medians over the rounds, ratios from the same run.
"""

from __future__ import annotations

import dataclasses
import statistics
import tempfile
import time
from pathlib import Path

from bench.common import Row

REPO = Path(__file__).resolve().parents[1]
SIMULATED_S = 5.0
ROUNDS = 3


def _ssp(tmp: Path) -> Path:
    from robot_cosim.build import build_all
    from robot_sim.scenario import scenario_preset

    built = REPO / "build" / "RobotClosedLoop.ssp"
    if built.exists():
        return built
    return build_all(tmp, scenario_preset("paper-circle"))[2]


def run() -> list[Row]:
    from robot_cosim.master import run as run_ssp
    from robot_sim.scenario import scenario_preset
    from robot_sim.simulation import simulate

    scenario = dataclasses.replace(scenario_preset("paper-circle"), duration_s=SIMULATED_S)
    rtf: dict[str, list[float]] = {"libcosim": [], "fmpy": [], "in-process": []}
    with tempfile.TemporaryDirectory(prefix="bench_cosim_") as tmp:
        ssp = _ssp(Path(tmp))
        for _ in range(ROUNDS):
            for master in ("libcosim", "fmpy"):
                rtf[master].append(run_ssp(ssp, master, stop_time_s=SIMULATED_S).real_time_factor)
            started = time.perf_counter()
            simulate(scenario)
            rtf["in-process"].append(SIMULATED_S / (time.perf_counter() - started))
    med = {k: statistics.median(v) for k, v in rtf.items()}
    note = f"paper circle, 1 ms, {SIMULATED_S:g} s simulated, median of {ROUNDS}"
    return [
        Row("cosim real-time factor, libcosim (SSP file)", med["libcosim"], "x", ">= 1", med["libcosim"] >= 1.0, note),
        Row("cosim real-time factor, fmpy master", med["fmpy"], "x", ">= 1", med["fmpy"] >= 1.0, note),
        Row("same loop in-process (robot_sim)", med["in-process"], "x", "", None, note),
        Row("in-process / libcosim", med["in-process"] / med["libcosim"], "x", "", None, "same run"),
        Row("in-process / fmpy", med["in-process"] / med["fmpy"], "x", "", None, "same run"),
    ]
