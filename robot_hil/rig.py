"""The HIL rig: the drive emulator around the plant FMU and the controller service, closed over CAN.

Two arrangements, one result (``RigResult``), chosen by the python-can interface:

* an in-process interface (``inprocess``, python-can's ``virtual``): one process (``robot_hil.in_process``);
* any other (``socketcan`` on ``vcan0``): each side its own OS process, sharing nothing but CAN
  frames (``robot_hil.processes``).

Both write the candump-format log of every frame on the bus (``robot_hil.frame_log``) and the
controller's view of every law update (``robot_hil.recorder``; in the multi-process arrangement
from replaying the log, ``robot_hil.replay``).
"""

from __future__ import annotations

import threading
from pathlib import Path

from robot_hil.config import RigConfig
from robot_hil.in_process import run_in_process
from robot_hil.processes import run_processes
from robot_hil.result import RigResult


def run_rig(
    cfg: RigConfig, out_dir: Path, progress: bool = False, same_core: bool = False, stop: threading.Event | None = None
) -> RigResult:
    """Run ``cfg`` in the arrangement its interface calls for (``same_core``: see ``ProcessRig``).

    ``stop``: once set, the run ends at the next cycle (in process: the result holds the cycles
    run; as processes: the children are stopped and KeyboardInterrupt is raised)."""
    if cfg.in_process:
        return run_in_process(cfg, out_dir, progress, stop=stop)
    return run_processes(cfg, out_dir, progress, same_core, stop=stop)
