"""Instructions per unit of work, counted by valgrind's callgrind: a count the machine's load does not move.

The wall-clock rows move by 6-30 % between identical runs on a shared 2-core machine, more than
most single changes to the per-cycle code save. An instruction count of a fixed workload moves by
far less (hash seed fixed, numpy's BLAS threads off; each row is the mean of two counts and says how
far apart they were), so a change of a percent to the work per cycle shows in one run, and two
commits compare across days. Each count is the difference of two runs of a workload
(``bench.workloads``) of N1 and N2 units, divided by N2 - N1: start-up (imports, the FMU's set-up)
cancels. Instructions are not time (a cache miss costs none): these rows judge a change to the
work, the wall-clock rows what it costs.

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
REPEAT_TOLERANCE = 0.01
"""Largest relative difference between two counts per unit of one workload before the rows are refused
(seen: 0 for the service, up to 0.6 % for the HIL cycle, whose FMU and frame timing vary a little)."""


def _command(workload: str, units: int) -> list[str]:
    return [sys.executable, "-m", "bench.workloads", workload, str(units)]


def _run(cmd: list[str], bytecode_dir: Path) -> subprocess.CompletedProcess[str]:
    """``cmd`` with the environment every count shares: a fixed hash seed; numpy's OpenBLAS threads
    off (idle, they spin for a while after start-up: their count would vary); and all bytecode in
    ``bytecode_dir`` (``PYTHONPYCACHEPREFIX``), written there by one run before the counts, so that
    a count does not depend on which ``__pycache__`` files the checkout happens to hold (loading a
    module from source or from its cache leaves a differently laid-out heap: 5 % more instructions
    per feedback set were seen in one checkout than in a fresh copy of the same commit)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env |= {"PYTHONHASHSEED": "0", "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": str(REPO), "PYTHONPYCACHEPREFIX": str(bytecode_dir)}
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed (exit {proc.returncode}):\n{proc.stderr[-2000:]}")
    return proc


def callgrind_instructions(workload: str, units: int, bytecode_dir: Path) -> int:
    """Instructions (callgrind's Ir, every thread) of ``python -m bench.workloads workload units``."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "callgrind.out"
        proc = _run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", *_command(workload, units)], bytecode_dir)
    found = re.search(r"Collected : (\d+)", proc.stderr)
    if found is None:
        raise RuntimeError(f"no instruction count in callgrind's output:\n{proc.stderr[-2000:]}")
    return int(found.group(1))


def per_unit(workload: str, bytecode_dir: Path) -> float:
    """Instructions per unit of ``workload``: (count of its long run - count of its short run) / (N2 - N1)."""
    n1, n2 = WORKLOADS[workload]
    count = callgrind_instructions
    return (count(workload, n2, bytecode_dir) - count(workload, n1, bytecode_dir)) / (n2 - n1)


def run() -> list[Row]:
    if shutil.which("valgrind") is None:
        raise RuntimeError("valgrind not found: `make setup` installs it (tools/ensure-system-deps.sh)")
    rows = []
    for workload, (n1, n2) in WORKLOADS.items():
        with tempfile.TemporaryDirectory() as bytecode:
            _run(_command(workload, 1), Path(bytecode))  # writes the bytecode every count then loads
            first, again = per_unit(workload, Path(bytecode)), per_unit(workload, Path(bytecode))
        spread = abs(again - first) / min(first, again)
        if spread > REPEAT_TOLERANCE:
            raise RuntimeError(f"{workload}: two counts per unit differ by {spread:.2%} (> {REPEAT_TOLERANCE:.1%})")
        note = f"callgrind, (count of {n2} - count of {n1}) / {n2 - n1}, mean of two; they differ by {spread:.2%}"
        rows.append(Row(NAMES[workload], (first + again) / 2.0 / 1000.0, "k instr", note=note))
    return rows
