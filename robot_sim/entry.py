"""The lab's console scripts, safe to start from any install.

One distribution installs every command, the onboard computer's bare install (``pip install .``:
python-can and cantools) too. A lab command there would die in an ImportError traceback at its first
import of numpy or fmpy; started through here, it says which extra to install and exits 1 (the
service's exit code for a missing profile library). Standard library only until the command's own
module is imported.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence

DISTRIBUTION = "robot-adaptive-tracking"
OWN_PACKAGES = frozenset(
    {"can_protocol", "controller_service", "fmu_plant", "robot_cosim", "robot_hil", "robot_sim", "robot_sweep"}
)
"""A missing module of these is a broken install or a bug, not a missing extra: it is raised as it is."""
COMMANDS: dict[str, tuple[str, str]] = {
    "robot-sim": ("robot_sim.cli", "sim"),
    "robot-hil": ("robot_hil.cli", "hil"),
    "robot-cosim": ("robot_cosim.cli", "cosim"),
    "robot-sweep": ("robot_sweep.cli", "sweep"),
}
"""Each lab command: the module whose ``main`` it runs, and the extra that brings what it imports."""
EXIT_MISSING_EXTRA = 1


def run(command: str, argv: Sequence[str] | None = None) -> int:
    """``command``'s ``main(argv)``, or, where its extra is not installed (found when the command's
    module is imported, or later, when a subcommand imports what it alone needs), a one-line
    message naming the extra and the missing module, and EXIT_MISSING_EXTRA."""
    module, extra = COMMANDS[command]
    try:  # the command's module, and what it imports only when a subcommand needs it (dask, say)
        return int(importlib.import_module(module).main(argv))
    except ModuleNotFoundError as error:
        if error.name is None or error.name.partition(".")[0] in OWN_PACKAGES:
            raise
        print(
            f"{command}: needs the [{extra}] extra ({error.name} is not installed): pip install '{DISTRIBUTION}[{extra}]'",
            file=sys.stderr,
        )
        return EXIT_MISSING_EXTRA


def robot_sim() -> int:
    return run("robot-sim")


def robot_hil() -> int:
    return run("robot-hil")


def robot_cosim() -> int:
    return run("robot-cosim")


def robot_sweep() -> int:
    return run("robot-sweep")
