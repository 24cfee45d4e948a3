"""Build RobotController.fmu with the plant's builder (``fmu_plant.build``), and the whole co-simulation set.

The FMU ships the law package ``controller_service/law`` itself (every module of it), the
service's dead reckoning (``controller_service/service/odometry.py``, with the protocol's
``can_protocol/angles.py`` it imports, behind an ``__init__`` exposing only that) and the variable table;
pythonfmu packaging, the modelDescription post-processing and the binary are the plant's.
"""

from __future__ import annotations

from pathlib import Path

from fmu_plant.build import FmuSpec, build_fmu
from robot_cosim import controller_interface
from robot_cosim.ssp import SSP_NAME, write_ssp
from robot_sim.scenario import Scenario

PACKAGE_DIR = Path(__file__).resolve().parent
SERVICE_DIR = PACKAGE_DIR.parent / "controller_service"
MODEL_IDENTIFIER = "RobotController"


PROTOCOL_DIR = PACKAGE_DIR.parent / "can_protocol"
PROTOCOL_INIT = '''"""The protocol's angle helpers only (can_protocol/angles.py, standard library), which the shipped
controller_service/service/odometry.py imports; the full package needs python-can and cantools."""

from can_protocol.angles import unwrap_angle, wrap_angle

__all__ = ["unwrap_angle", "wrap_angle"]
'''


def _law_modules() -> tuple[str, ...]:
    law = sorted(f"law/{p.name}" for p in (SERVICE_DIR / "law").glob("*.py"))
    return ("__init__.py", *law, "service/__init__.py", "service/odometry.py")


def controller_spec() -> FmuSpec:
    """What RobotController.fmu is built from."""
    return FmuSpec(
        model_identifier=MODEL_IDENTIFIER,
        slave_script=PACKAGE_DIR / "robot_controller_slave.py",
        resources=(
            (SERVICE_DIR, _law_modules()),
            (PROTOCOL_DIR, ("angles.py",)),
            (PACKAGE_DIR, ("__init__.py", "controller_interface.py")),
        ),
        variables=controller_interface.VARIABLES,
        quantity_units=controller_interface.QUANTITY_UNITS,
        generated=(("can_protocol/__init__.py", PROTOCOL_INIT),),
    )


def build_controller_fmu(out_dir: Path) -> Path:
    """Write ``out_dir/RobotController.fmu`` and return its path."""
    return build_fmu(out_dir, controller_spec())


def build_all(out_dir: Path, scenario: Scenario, plant_fmu: Path | None = None) -> tuple[Path, Path, Path]:
    """RobotPlant.fmu, RobotController.fmu and RobotClosedLoop.ssp (holding both, with ``scenario``'s parameters).

    ``plant_fmu``: an already built RobotPlant.fmu to package (default: build it into ``out_dir``).
    """
    plant = build_fmu(out_dir) if plant_fmu is None else Path(plant_fmu)
    controller = build_controller_fmu(out_dir)
    ssp = write_ssp(Path(out_dir) / SSP_NAME, plant, controller, scenario)
    return plant, controller, ssp
