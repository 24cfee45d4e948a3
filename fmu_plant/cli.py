"""Command line: ``fmu-plant build [-o DIR]`` writes DIR/RobotPlant.fmu."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from fmu_plant.build import build_fmu
from fmu_plant.embedded import MissingPrerequisite


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``fmu-plant`` console script; returns the exit code."""
    parser = argparse.ArgumentParser(prog="fmu-plant", description="The robot plant as an FMI 2.0 co-simulation FMU.")
    sub = parser.add_subparsers(dest="command", required=True)
    build = sub.add_parser("build", help="build RobotPlant.fmu")
    build.add_argument("-o", "--out-dir", type=Path, default=Path("build"), help="output directory (default: build)")
    args = parser.parse_args(argv)
    try:
        path = build_fmu(args.out_dir)
    except MissingPrerequisite as error:
        print(f"fmu-plant: {error}", file=sys.stderr)
        return 1
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
