"""HIL rig: `make demo`'s real-time factor, memory over long runs, the per-cycle split, and the vcan per-cycle cost.

* ``run()`` (``make bench``, host): ``make demo``'s ``robot-hil run`` (paper circle, 100 s at 1 kHz,
  lockstep, in-process bus, plots), timed from outside, median of 5, interleaved with the same
  command on python-can's ``virtual`` bus (ratios from the same bench run). Targets: >= 12x real
  time for the whole process, >= 14x for the drive loop. Then the start-up (imports), the
  per-cycle split (``bench.cycle_split``) and the max RSS of a 100 s and a 1,000 s run.
* ``run_long()`` (``make bench-long``): max RSS of a 1,000 s and a 10,000 s run. Targets: both
  under 150 MB, within 10 % of each other.
* ``run_vcan()`` (``make bench-vcan``, in the vcan VM or wherever vcan0 exists): the same loop with
  each side its own process on vcan0; per-cycle cost = the drive's loop wall time / cycles, once
  as ``robot-hil run`` does it (a third process logs every frame) and once the two processes
  alone, against the bare python-can echo round trip (``bench.vcan_echo``, thread mode) measured
  in the same machine right after. Target (two processes alone): at most 2x.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from bench.__main__ import HEADER
from bench.bench_fmu import bare_model_step
from bench.common import Row, median_per_call_s
from bench.cycle_split import cycle_split_rows
from robot_hil.config import RigConfig
from robot_hil.drive_emulator import DriveTrace
from robot_hil.drive_options import default_drive_config
from robot_hil.processes import drive_command, one_core, python_command, run_processes, stop_process, write_run_files
from robot_sim.scenario import scenario_preset

REPO = Path(__file__).resolve().parents[1]
FMU = REPO / "build" / "RobotPlant.fmu"
WHOLE_RTF_TARGET = 12.0
LOOP_RTF_TARGET = 14.0
RSS_TARGET_MB = 150.0
RSS_GROWTH_TARGET = 0.10
VCAN_RATIO_TARGET = 2.0
DEMO_S = 100.0
REPEATS = 5
RSS_DURATIONS_S = (100.0, 1000.0)
LONG_RSS_DURATIONS_S = (1000.0, 10_000.0)
VCAN_CYCLES = 1000
REFERENCE_CALLS = 5000


def demo_command(
    out: Path, bus: str = "inprocess", duration_s: float = DEMO_S, plots: bool = True, plant_thread: str = "auto"
) -> list[str]:
    """``make demo``'s ``robot-hil run`` (paper circle at 1 kHz, lockstep), on ``bus``, for ``duration_s``:
    its progress bar too (tqdm imported, a callback every cycle; it draws nothing on a pipe)."""
    cmd = [sys.executable, "-m", "robot_hil.cli", "run", "--preset", "paper-circle", "--duration-s", repr(duration_s)]
    cmd += ["--bus", bus, "--clock", "lockstep", "--fmu", str(FMU), "--out", str(out)]
    return cmd + ["--plant-thread", plant_thread] + ([] if plots else ["--no-plots"])


@dataclass(frozen=True)
class Run:
    """One ``robot-hil run`` process: its wall time measured from outside, its metrics.json."""

    wall_s: float
    metrics: dict[str, Any]

    @property
    def peak_rss_mb(self) -> float:
        """The process's own peak RSS (VmHWM, written into metrics.json at its end, plot included);
        not wait4's ru_maxrss, which Linux carries across exec from this bench's large process."""
        return float(self.metrics["peak_rss_mb"])

    @property
    def plot_process_peak_rss_mb(self) -> float:
        """The plot process's own peak RSS (NaN: the run's process drew the figure itself)."""
        helper = self.metrics.get("plot_process_peak_rss_mb")
        return math.nan if helper is None else float(helper)

    @property
    def simulated_s(self) -> float:
        return float(self.metrics["simulated_s"])

    @property
    def whole_rtf(self) -> float:
        return self.simulated_s / self.wall_s

    @property
    def loop_rtf(self) -> float:
        return float(self.metrics["real_time_factor"])

    @property
    def outside_loop_s(self) -> float:
        return self.wall_s - float(self.metrics["loop_wall_s"])

    @property
    def per_cycle_us(self) -> float:
        return float(self.metrics["loop_wall_s"]) / int(self.metrics["cycles"]) * 1e6


def run_process(cmd: list[str], out: Path) -> Run:
    """Run ``cmd`` (a ``robot-hil run`` writing into ``out``); its wall time and metrics."""
    t0 = time.perf_counter()
    done = subprocess.run(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, check=False)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited with {done.returncode}: {done.stderr.decode()}")
    return Run(wall, json.loads((out / "metrics.json").read_text()))


def demo_rows(runs_inprocess: list[Run], runs_virtual: list[Run], runs_here: list[Run]) -> list[Row]:
    """``runs_here``: the in-process runs with the plant in the drive's thread (``--plant-thread off``)."""
    med = statistics.median
    whole, loop = med(r.whole_rtf for r in runs_inprocess), med(r.loop_rtf for r in runs_inprocess)
    v_whole, v_loop = med(r.whole_rtf for r in runs_virtual), med(r.loop_rtf for r in runs_virtual)
    h_whole, h_loop = med(r.whole_rtf for r in runs_here), med(r.loop_rtf for r in runs_here)
    threaded = all(r.metrics.get("plant_thread") for r in runs_inprocess)
    what = (
        f"`make demo` ({DEMO_S:g} s paper circle, 1 kHz, lockstep, plots), median of {len(runs_inprocess)}, "
        f"plant thread {'on' if threaded else 'off (not available here)'}"
    )
    return [
        Row(
            "HIL `make demo` RTF, whole process, inprocess bus",
            whole,
            "x",
            f">= {WHOLE_RTF_TARGET:g}",
            whole >= WHOLE_RTF_TARGET,
            what,
        ),
        Row(
            "HIL `make demo` RTF, drive loop only, inprocess bus",
            loop,
            "x",
            f">= {LOOP_RTF_TARGET:g}",
            loop >= LOOP_RTF_TARGET,
            "same runs",
        ),
        Row(
            "HIL `make demo` RTF, whole process, virtual bus",
            v_whole,
            "x",
            "",
            None,
            "same command with --bus virtual, interleaved",
        ),
        Row("HIL `make demo` RTF, drive loop only, virtual bus", v_loop, "x", "", None, "same runs"),
        Row(
            "HIL `make demo` RTF, whole process, plant in the drive's thread",
            h_whole,
            "x",
            "",
            None,
            "same command with --plant-thread off, interleaved",
        ),
        Row("HIL `make demo` RTF, drive loop only, plant in the drive's thread", h_loop, "x", "", None, "same runs"),
        Row(
            "HIL drive loop, plant thread over plant in the drive's thread",
            loop / h_loop,
            "x",
            "",
            None,
            "ratio of the medians, same bench run",
        ),
        Row(
            "HIL inprocess over virtual bus, whole process",
            whole / v_whole,
            "x",
            "",
            None,
            "ratio of the medians, same bench run",
        ),
        Row(
            "HIL process wall time outside the drive loop",
            med(r.outside_loop_s for r in runs_inprocess),
            "s",
            "",
            None,
            "interpreter, imports, FMU set-up, metrics.json and the plot",
        ),
        Row("HIL `make demo` max RSS", med(r.peak_rss_mb for r in runs_inprocess), "MB", "", None, "whole process (VmHWM)"),
        Row(
            "HIL `make demo` plot process max RSS",
            med(r.plot_process_peak_rss_mb for r in runs_inprocess),
            "MB",
            "",
            None,
            "its own VmHWM (robot_sim.plot_process: matplotlib, the figure); NaN: the run drew it",
        ),
    ]


def import_rows() -> list[Row]:
    """Start-up: the interpreter alone, and with ``import robot_hil.cli`` (median of REPEATS, same run)."""

    def once(code: str) -> float:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)
        return time.perf_counter() - t0

    bare = statistics.median(once("pass") for _ in range(REPEATS))
    cli = statistics.median(once("import robot_hil.cli") for _ in range(REPEATS))
    return [
        Row("HIL start-up: `import robot_hil.cli` beyond the bare interpreter", cli - bare, "s", "", None, f"median of {REPEATS}")
    ]


def rss_rows(durations_s: Sequence[float], plots: bool = True) -> list[Row]:
    """Max RSS of one lockstep demo run per duration, judged on the run as a whole: its process and,
    with plots, its plot process, which lives beside it for the whole run (the sum of the two peaks,
    the most the two can hold together); and the last duration's over the first's, for flat memory
    (a difference either way). MB are 10^6 bytes."""
    runs: dict[float, Run] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for d in durations_s:
            out = Path(tmp) / f"rss{d:g}"
            run = runs[d] = run_process(demo_command(out, duration_s=d, plots=plots), out)
            print(f"  {d:g} s run: max RSS {run.peak_rss_mb:.1f} MB, {run.whole_rtf:.1f}x real time", file=sys.stderr, flush=True)
            shutil.rmtree(out)
    helper = {d: 0.0 if math.isnan(run.plot_process_peak_rss_mb) else run.plot_process_peak_rss_mb for d, run in runs.items()}
    rss = {d: run.peak_rss_mb + helper[d] for d, run in runs.items()}  # no plot process: the run drew the figure itself
    rows = []
    for d, mb in rss.items():
        parts = f"the run's process {runs[d].peak_rss_mb:.1f} MB"
        if helper[d]:
            parts += f" + its plot process {helper[d]:.1f} MB"
        what = "the run and its plot process" if helper[d] else "the run's process"
        target = f"< {RSS_TARGET_MB:g}"
        rows.append(Row(f"HIL max RSS, {d:g} s lockstep run ({what})", mb, "MB", target, mb < RSS_TARGET_MB, parts))
    first, last = durations_s[0], durations_s[-1]
    growth = rss[last] / rss[first] - 1.0
    rows.append(
        Row(
            f"HIL max RSS growth, {last:g} s over {first:g} s",
            100 * growth,
            "%",
            f"within +-{100 * RSS_GROWTH_TARGET:g} %",
            abs(growth) < RSS_GROWTH_TARGET,
            "same bench run, the same sums",
        )
    )
    return rows


def reference_step_us() -> float:
    """How fast this machine runs host Python right now: the bare plant model's 1 ms RK4 step in this
    interpreter [us] (bench_fmu's bare step, median of 7 x REFERENCE_CALLS calls). A shared machine's speed changes by tens of
    per cent within an hour; this says how fast it was when a bench ran. It is a rough yardstick: a
    busy neighbour slows the HIL's cycle, whose working set is much larger, more than this small loop
    (18 reference steps a cycle on a fast afternoon, 23 on a slow one, docs/benchmarks.md)."""
    return median_per_call_s(bare_model_step(), REFERENCE_CALLS) * 1e6


def reference_rows(reference_us: Sequence[float], runs: Sequence[Run]) -> list[Row]:
    """The machine's reference step (taken between the demo runs) and the demo's cycle in those units."""
    ref = statistics.median(reference_us)
    cycle = statistics.median(r.per_cycle_us for r in runs)
    return [
        Row(
            "machine reference: bare plant model step, host Python",
            ref,
            "us",
            "",
            None,
            f"before each pair of demo runs, median of {len(reference_us)} "
            f"(range {min(reference_us):.3g}-{max(reference_us):.3g} us)",
        ),
        Row("HIL cycle in reference steps", cycle / ref, "x", "", None, "median demo cycle / median reference step, same run"),
    ]


def run() -> list[Row]:
    variants = {"inprocess": ("inprocess", "auto"), "virtual": ("virtual", "auto"), "here": ("inprocess", "off")}
    runs: dict[str, list[Run]] = {name: [] for name in variants}
    reference_us: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(REPEATS):
            reference_us.append(reference_step_us())
            for name, (bus, plant_thread) in variants.items():  # interleaved: all share the machine's state
                out = Path(tmp) / f"{name}{i}"
                runs[name].append(run_process(demo_command(out, bus, plant_thread=plant_thread), out))
    rows = demo_rows(runs["inprocess"], runs["virtual"], runs["here"])
    rows += reference_rows(reference_us, runs["inprocess"])
    rows += import_rows()
    median_run = sorted(runs["inprocess"], key=lambda r: r.per_cycle_us)[len(runs["inprocess"]) // 2]
    rows += cycle_split_rows(median_run)
    rows += rss_rows(RSS_DURATIONS_S)
    return rows


def run_long() -> list[Row]:
    """``make bench-long``: max RSS of a 1,000 s and a 10,000 s lockstep run."""
    return rss_rows(LONG_RSS_DURATIONS_S)


def _loop_alone_per_cycle_s(cfg: RigConfig, out: Path) -> float:
    """Drive loop wall time per cycle of the two processes with nothing else on the bus (no rig listener)."""
    scenario_path, service_path = write_run_files(cfg, out)
    trace_path = out / "drive.npy"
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
    what = f"{VCAN_CYCLES} cycles of paper-circle at 1 kHz, pose at 100 Hz, both on one core; drive loop wall / cycles"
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
    parser.add_argument("--long", action="store_true", help="max RSS of a 1,000 s and a 10,000 s run (`make bench-long`)")
    parser.add_argument("--split", action="store_true", help="only the per-cycle split (after one 100 s demo run)")
    parser.add_argument("--channel", default="vcan0")
    args = parser.parse_args(argv)
    if args.vcan:
        rows = run_vcan(args.channel)
    elif args.long:
        rows = run_long()
    elif args.split:
        with tempfile.TemporaryDirectory() as tmp:
            rows = cycle_split_rows(run_process(demo_command(Path(tmp)), Path(tmp)))
    else:
        rows = run()
    for cells in (HEADER, ["---"] * len(HEADER), *(r.cells() for r in rows)):
        print("| " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
