"""Draw docs/architecture.png: the layers and packages (left) and the processes on the bus (right).

    .venv/bin/python tools/draw_architecture.py [OUT.png]

Arrows on the left are the imports the contracts in pyproject.toml allow (``lint-imports``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

DEPLOYABLE = "#dbeafe"
LAB = "#fde68a"
PROCESS = "#dcfce7"
BUS = "#e5e7eb"

# name -> (x, y, width, height, colour, label)
BOXES = {
    "law": (0.4, 0.4, 3.0, 1.0, DEPLOYABLE, "controller_service.law\nthe paper's law: pure math, stdlib only"),
    "protocol": (4.0, 0.4, 3.0, 1.0, DEPLOYABLE, "can_protocol\nrobot.dbc, E2E profile 1, codec"),
    "service": (2.2, 2.1, 3.0, 1.0, DEPLOYABLE, "controller_service.service\nloop, states, config, CLI"),
    "model": (7.6, 0.4, 2.6, 1.0, DEPLOYABLE, "fmu_plant.model\nplant (2), (16): stdlib only"),
    "fmu": (7.6, 2.1, 2.6, 1.0, DEPLOYABLE, "fmu_plant\nRobotPlant.fmu builder"),
    "sim": (0.4, 4.0, 3.0, 1.0, LAB, "robot_sim\nscenarios, simulation,\nmetrics, plots, paper"),
    "hil": (4.0, 4.0, 3.0, 1.0, LAB, "robot_hil\ndrive emulator (FMU), rig"),
    "cosim": (7.6, 4.0, 2.6, 1.0, LAB, "co-simulation, sweeps\n(lab packages)"),
}
IMPORTS = [
    ("service", "law"),
    ("service", "protocol"),
    ("fmu", "model"),
    ("sim", "law"),
    ("sim", "model"),
    ("hil", "service"),
    ("hil", "protocol"),
    ("hil", "sim"),
    ("hil", "fmu"),
    ("cosim", "fmu"),
    ("cosim", "sim"),
]
PROCESSES = [
    (12.0, 4.0, "onboard computer\n`controller-service run`\n(bare install: python-can, cantools)", PROCESS),
    (15.2, 4.0, "motor drives\nnative / ODrive / CiA 402\nor `robot-hil drive` (FMU)", PROCESS),
]


def _box(ax: plt.Axes, x: float, y: float, w: float, h: float, colour: str, label: str) -> None:
    ax.add_patch(FancyBboxPatch((x, y), w, h, boxstyle="round,pad=0.05", fc=colour, ec="#374151", lw=1.0))
    ax.text(x + w / 2, y + h / 2, label, ha="center", va="center", fontsize=7.5)


def _arrow(ax: plt.Axes, start: tuple[float, float], end: tuple[float, float], colour: str = "#374151", rad: float = 0.0) -> None:
    ax.add_patch(
        FancyArrowPatch(
            start,
            end,
            arrowstyle="-|>",
            mutation_scale=10,
            color=colour,
            lw=0.9,
            shrinkA=2,
            shrinkB=2,
            connectionstyle=f"arc3,rad={rad}",
        )
    )


def draw(out: Path) -> Path:
    fig, ax = plt.subplots(figsize=(13, 5.6))
    for x, y, w, h, colour, label in BOXES.values():
        _box(ax, x, y, w, h, colour, label)
    for src, dst in IMPORTS:
        x0, y0, w0, h0, *_ = BOXES[src]
        x1, y1, w1, h1, *_ = BOXES[dst]
        if y0 == y1:  # same row: an arc over the boxes, top to top
            _arrow(ax, (x0 + w0 / 2, y0 + h0), (x1 + w1 / 2, y1 + h1), rad=0.25)
        else:
            _arrow(ax, (x0 + w0 / 2, y0), (x1 + w1 / 2, y1 + h1))
    ax.text(0.4, 6.35, "layers and imports (arrow: may import; contracts checked by lint-imports)", fontsize=9, weight="bold")
    ax.text(0.4, 3.55, "lab layers (extras [sim] [hil] ...): never imported by the deployable ones", fontsize=8, style="italic")
    ax.text(0.4, 1.65, "deployable layers", fontsize=8, style="italic")

    ax.text(11.6, 6.35, "processes and the bus", fontsize=9, weight="bold")
    for x, y, label, colour in PROCESSES:
        _box(ax, x, y, 2.8, 1.1, colour, label)
    _box(ax, 11.6, 2.2, 6.8, 0.6, BUS, "CAN bus: can0 on the robot, vcan0 in the HIL suite, python-can virtual in one process")
    for x in (13.4, 16.6):
        _arrow(ax, (x, 4.0), (x, 2.8), colour="#2563eb")
        _arrow(ax, (x - 0.3, 2.8), (x - 0.3, 4.0), colour="#2563eb")
    ax.text(
        11.6,
        1.1,
        "torque commands out, encoder feedback, pose, drive status in;\n"
        "the same service binary drives real drives and the FMU-backed emulator",
        fontsize=7.5,
    )
    ax.set_xlim(0, 18.6)
    ax.set_ylim(0, 6.6)
    ax.axis("off")
    fig.tight_layout()
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return out


if __name__ == "__main__":
    print(draw(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parents[1] / "docs" / "architecture.png"))
