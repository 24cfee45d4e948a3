"""Fixed workloads for the instruction counts (``bench.bench_instructions``), one per process.

``python -m bench.workloads service N``: the service's ``ControlLoop.handle`` of N feedback sets
(a pose and an encoder frame each: one law update, one torque frame), as bench_service times it
(``handle_feedback_sets``).

``python -m bench.workloads hil N``: N cycles of ``make demo``'s lockstep HIL (paper circle, the
rig's defaults, in-process bus, every frame logged, the trace streamed to disk) in this process as
``robot-hil run`` sets it up (``tuned_process``: no cyclic garbage collection),
the plant stepped in the drive's thread (a count under callgrind, which runs one thread at a
time, must not include a thread spinning for the next step).

Each checks that its work was done (every set reached the law; the run made its N cycles) and
exits 1 otherwise, so that a count is never of a workload that stopped early.
"""

from __future__ import annotations

import sys
import tempfile
from dataclasses import replace
from pathlib import Path

from bench.bench_service import _feedback_frames, handle_feedback_sets
from bench.service_responder import SERVICE_CONFIG, quiet_logger

REPO = Path(__file__).resolve().parents[1]
FMU = REPO / "build" / "RobotPlant.fmu"
CONTROL_RATE_HZ = 1000.0
SERVICE_POOL = 2500
"""Feedback sets built before the service workload starts, whatever its length (building them is not its work)."""


def service(n: int) -> None:
    """``handle`` of ``n`` (<= SERVICE_POOL) feedback sets; raises RuntimeError unless every one reached the law."""
    from controller_service.service.config import ServiceConfig

    if n > SERVICE_POOL:
        raise ValueError(f"n = {n}: at most SERVICE_POOL = {SERVICE_POOL} feedback sets")
    handle_feedback_sets(ServiceConfig.from_dict(SERVICE_CONFIG), quiet_logger(), _feedback_frames(SERVICE_POOL)[:n])


def hil(n: int) -> None:
    """``n`` cycles of the demo's lockstep HIL in this process; raises RuntimeError if fewer ran."""
    from robot_hil import in_process
    from robot_hil.cli import tuned_process
    from robot_hil.config import RigConfig
    from robot_hil.drive_options import default_drive_config
    from robot_sim.scenario import scenario_preset

    sc = replace(scenario_preset("paper-circle"), duration_s=n / CONTROL_RATE_HZ)
    cfg = RigConfig(sc, FMU, default_drive_config(sc), clock="lockstep", interface="inprocess", plant_thread=False)
    if cfg.n_cycles != n:
        raise RuntimeError(f"the rig would run {cfg.n_cycles} cycles, not {n}")
    with tempfile.TemporaryDirectory() as tmp, tuned_process(cfg):  # as `robot-hil run` runs it (no cyclic GC)
        cycles = len(in_process.run_in_process(cfg, Path(tmp)).drive)
    if cycles != n:
        raise RuntimeError(f"the run made {cycles} of {n} cycles")


WORKLOADS = {"service": service, "hil": hil}


def main(argv: list[str]) -> int:
    if len(argv) != 2 or argv[0] not in WORKLOADS or not argv[1].isdigit():
        print(f"usage: python -m bench.workloads {{{','.join(WORKLOADS)}}} N", file=sys.stderr)
        return 2
    WORKLOADS[argv[0]](int(argv[1]))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
