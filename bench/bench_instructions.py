"""Instructions per unit of work, counted by valgrind's callgrind: a count the machine's load does not move.

The wall-clock rows move by 6-30 % between identical runs on a shared 2-core machine, more than
most single changes to the per-cycle code save. An instruction count of a fixed workload moves
by far less (hash seed fixed, numpy's BLAS threads off; each count is checked by counting its short run twice), so a change
of a percent to the work per cycle shows in one run, and two commits compare across days.
Each count is the difference of two runs of a workload (``bench.workloads``) of N1 and N2 units,
divided by N2 - N1: start-up (imports, the FMU's set-up) cancels. Instructions are not time (a
cache miss costs none): these rows judge a change to the work, the wall-clock rows what it costs.

* service: ``ControlLoop.handle`` of one feedback set (pose + encoder frame in, one law update,
  one torque frame out), no bus;
* HIL cycle: one cycle of ``make demo``'s lockstep run in one process, both sides and the FMU's
  own interpreter, the plant stepped in the drive's thread (callgrind runs one thread at a time).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from bench.common import Row

REPO = Path(__file__).resolve().parents[1]
WORKLOADS = {"service": (500, 2500), "hil": (1000, 3000)}
"""Units (feedback sets, cycles) of the short and the long run of each workload."""
NAMES = {"service": "service: instructions per feedback set (handle)", "hil": "HIL cycle: instructions per cycle"}
REPEAT_TOLERANCE = 0.0005
"""Largest relative difference allowed between two counts of the same run before the rows are refused."""


def _command(workload: str, units: int) -> list[str]:
    return [sys.executable, "-m", "bench.workloads", workload, str(units)]


def _run(cmd: list[str]) -> subprocess.CompletedProcess[str]:
    # OpenBLAS's threads (numpy's, idle here) spin for a while after start-up: their count would vary.
    env = {**os.environ, "PYTHONHASHSEED": "0", "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed (exit {proc.returncode}):\n{proc.stderr[-2000:]}")
    return proc


def callgrind_instructions(workload: str, units: int) -> int:
    """Instructions (callgrind's Ir, every thread) of ``python -m bench.workloads workload units``."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "callgrind.out"
        proc = _run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", *_command(workload, units)])
    found = re.search(r"Collected : (\d+)", proc.stderr)
    if found is None:
        raise RuntimeError(f"no instruction count in callgrind's output:\n{proc.stderr[-2000:]}")
    return int(found.group(1))


def run() -> list[Row]:
    if shutil.which("valgrind") is None:
        raise RuntimeError("valgrind not found: `make setup` installs it (tools/ensure-system-deps.sh)")
    rows, spreads = [], []
    for workload, (n1, n2) in WORKLOADS.items():
        _run(_command(workload, 1))  # writes what Python caches (bytecode), so that no count includes it
        short, again = (callgrind_instructions(workload, n1) for _ in range(2))
        spreads.append(abs(again - short) / short)
        if spreads[-1] > REPEAT_TOLERANCE:
            raise RuntimeError(f"{workload}: two counts of one run differ by {spreads[-1]:.3%}: not repeatable")
        per_unit = (callgrind_instructions(workload, n2) - short) / (n2 - n1)
        note = f"callgrind, (count of {n2} - count of {n1}) / {n2 - n1}"
        rows.append(Row(NAMES[workload], per_unit / 1000.0, "k instr", note=note))
    rows.append(
        Row(
            "instruction counts: two counts of one run differ by at most",
            max(spreads) * 100.0,
            "%",
            f"<= {REPEAT_TOLERANCE:.2%}",
            max(spreads) <= REPEAT_TOLERANCE,
            "each workload's short run counted twice",
        )
    )
    return rows
