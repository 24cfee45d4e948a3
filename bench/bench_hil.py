"""HIL rig: closed-loop real-time factor on the virtual bus, and per-cycle cost over vcan against a bare echo.

* ``run()`` (``make bench``, host): the whole ``robot-hil run`` process, timed from outside, for the
  paper's circle at 1 kHz in lockstep on the virtual bus (drive emulator and service loop taking
  turns in one thread, frame log on, no plot). Real-time factor = simulated time / wall time of
  the process, start-up included. Target: at least 10x.
* ``run_vcan()`` (``make bench-vcan``, in the vcan VM or wherever vcan0 exists): the same loop with
  each side its own process on vcan0; per-cycle cost = the drive's loop wall time / cycles, once
  as ``robot-hil run`` does it (a third process logs every frame) and once the two processes
  alone, against the bare python-can echo round trip (``bench.vcan_echo``, thread mode) measured
  in the same machine right after. Target (two processes alone): at most 2x.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from bench.__main__ import HEADER
from bench.common import Row
from robot_hil.config import RigConfig
from robot_hil.drive_emulator import DriveTrace
from robot_hil.drive_options import default_drive_config
from robot_hil.processes import drive_command, one_core, python_command, run_processes, stop_process, write_run_files
from robot_sim.scenario import scenario_preset

REPO = Path(__file__).resolve().parents[1]
FMU = REPO / "build" / "RobotPlant.fmu"
RTF_TARGET = 10.0
VCAN_RATIO_TARGET = 2.0
SIM_S = 20.0
REPEATS = 5
VCAN_CYCLES = 1000


def _rtf_once(out: Path) -> tuple[float, float, float]:
    """(whole-process RTF, in-loop RTF from metrics.json, process wall time outside the loop [s])
    of one paper-circle run at 1 kHz."""
    cmd = [
        sys.executable,
        "-m",
        "robot_hil.cli",
        "run",
        "--preset",
        "paper-circle",
        "--duration-s",
        str(SIM_S),
        "--bus",
        "virtual",
        "--clock",
        "lockstep",
        "--fmu",
        str(FMU),
        "--out",
        str(out),
        "--no-plots",
        "--no-progress",
    ]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, cwd=REPO)
    wall = time.perf_counter() - t0
    metrics = json.loads((out / "metrics.json").read_text())
    return SIM_S / wall, float(metrics["real_time_factor"]), wall - float(metrics["loop_wall_s"])


def run() -> list[Row]:
    with tempfile.TemporaryDirectory() as tmp:
        samples = [_rtf_once(Path(tmp) / f"run{i}") for i in range(REPEATS)]
    whole = statistics.median(s[0] for s in samples)
    loop = statistics.median(s[1] for s in samples)
    outside = statistics.median(s[2] for s in samples)
    return [
        Row(
            "HIL lockstep RTF, virtual bus, 1 kHz (whole `robot-hil run` process)",
            whole,
            "x real time",
            f">= {RTF_TARGET:g}x",
            whole >= RTF_TARGET,
            f"paper-circle {SIM_S:g} s, median of {REPEATS}, start-up included",
        ),
        Row(
            "HIL lockstep RTF, same runs, drive loop only",
            loop,
            "x real time",
            "",
            None,
            "from metrics.json: cycles / loop wall time",
        ),
        Row(
            "HIL process wall time outside the drive loop, same runs",
            outside,
            "s",
            "",
            None,
            "interpreter, imports, FMU set-up, trace and metrics.json",
        ),
    ]


def _loop_alone_per_cycle_s(cfg: RigConfig, out: Path) -> float:
    """Drive loop wall time per cycle of the two processes with nothing else on the bus (no rig listener)."""
    scenario_path, service_path = write_run_files(cfg, out)
    trace_path = out / "drive.npz"
    service = subprocess.Popen(
        python_command("controller_service.cli", "run", "--config", str(service_path)),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        preexec_fn=one_core(),
    )
    try:
        subprocess.run(drive_command(cfg, scenario_path, trace_path), check=True, preexec_fn=one_core())
    finally:
        stop_process(service)
    trace = DriveTrace.load(trace_path)
    return trace.wall_s / len(trace.rows)


def run_vcan(channel: str = "vcan0") -> list[Row]:
    """Per-cycle cost of the two-process HIL on ``channel`` against the bare echo, same machine, same run."""
    from bench.vcan_echo import echo_round_trips_s

    sc = replace(scenario_preset("paper-circle"), duration_s=VCAN_CYCLES * 1e-3)
    cfg = RigConfig(
        sc,
        FMU,
        default_drive_config(sc),
        clock="lockstep",
        lockstep_wait_s=5.0,
        interface="socketcan",
        channel=channel,
        feedback_timeout_s=3.0,
    )
    with tempfile.TemporaryDirectory() as tmp:
        result = run_processes(cfg, Path(tmp) / "logged", same_core=True)
        alone_ms = _loop_alone_per_cycle_s(cfg, Path(tmp) / "alone") * 1e3
    logged_ms = result.drive.wall_s / len(result.drive.rows) * 1e3
    echo_ms = statistics.median(echo_round_trips_s(channel, n=VCAN_CYCLES, mode="thread")) * 1e3
    # The echo's two threads on one core too, as the lockstep HIL's two processes (processes.one_core).
    affinity = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(affinity)})
    try:
        echo_one_core_ms = statistics.median(echo_round_trips_s(channel, n=VCAN_CYCLES, mode="thread")) * 1e3
    finally:
        os.sched_setaffinity(0, affinity)
    ratio = alone_ms / echo_one_core_ms
    what = f"{VCAN_CYCLES} cycles of paper-circle at 1 kHz, pose every cycle, both on one core; drive loop wall / cycles"
    return [
        Row("HIL per cycle over vcan, 2 processes + the rig's frame log", logged_ms, "ms", "", None, what),
        Row("HIL per cycle over vcan, 2 processes alone", alone_ms, "ms", "", None, what),
        Row("bare python-can echo round trip over vcan (2 threads)", echo_ms, "ms", "", None, f"median of {VCAN_CYCLES}"),
        Row(
            "bare python-can echo round trip over vcan (2 threads, one core)",
            echo_one_core_ms,
            "ms",
            "",
            None,
            f"median of {VCAN_CYCLES}",
        ),
        Row(
            "HIL per cycle (alone) / bare echo round trip (one core)",
            ratio,
            "x",
            f"<= {VCAN_RATIO_TARGET:g}x",
            ratio <= VCAN_RATIO_TARGET,
            "same machine, same run",
        ),
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vcan", action="store_true", help="the vcan part (needs vcan0: run it via tools/vcan-exec.sh)")
    parser.add_argument("--channel", default="vcan0")
    args = parser.parse_args(argv)
    rows = run_vcan(args.channel) if args.vcan else run()
    for cells in (HEADER, ["---"] * len(HEADER), *(r.cells() for r in rows)):
        print("| " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
