"""``robot-cosim``: the controller as an FMU and the closed loop as an SSP package.

* ``robot-cosim build [-o DIR] [--scenario NAME] [--controller KIND] [--plant FMU]`` writes
  DIR/RobotPlant.fmu (unless ``--plant`` gives one), DIR/RobotController.fmu and
  DIR/RobotClosedLoop.ssp (both FMUs, the scenario's parameters).
* ``robot-cosim run SSP --master libcosim|fmpy [--stop-time-s S] [--out DIR]`` runs the SSP's
  closed loop and writes DIR/metrics.json and DIR/cosim.png.
"""

from __future__ import annotations

import argparse
import sys
import zipfile
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from fmpy.fmi1 import FMICallException

from controller_service.law.validation import ValidationError
from robot_cosim.build import build_all
from robot_cosim.master import MASTERS, check_parameters, read_ssp, run
from robot_cosim.report import summary, write_outputs
from robot_sim.run_limits import MAX_DURATION_S, MIN_PERIOD_S, check_duration, check_out_dir, check_step
from robot_sim.scenario import SCENARIO_PRESETS, scenario_preset


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0.0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r} is out of range: allowed finite > 0")
    return value


def _check_run_timing(ssp: Path, stop_time_s: float | None, step_size_s: float | None) -> None:
    """Refuse (ValidationError naming the option, or the SSP's value it defaults to) a step below
    MIN_PERIOD_S or above the control period, and a stop time less than one control period after the
    start, or more than MAX_DURATION_S / MAX_STEPS steps after it; before any FMU starts.
    Other defects of the SSP are left to the master's own checks (ValueError, KeyError, BadZipFile)."""
    system = read_ssp(ssp)
    period = check_parameters(system).control_period_s
    if step_size_s is not None:
        step = check_step("--step-size-s", step_size_s, period)
    elif system.step_size_s:
        step = check_step("the SSP's baseStepSize", system.step_size_s, period)
    else:
        step = period
    if stop_time_s is not None:
        check_duration("--stop-time-s", stop_time_s, period, step, system.start_time_s)
    elif system.stop_time_s is not None:
        check_duration("the SSP's DefaultExperiment stopTime", system.stop_time_s, period, step, system.start_time_s)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="robot-cosim", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build", help="build both FMUs and RobotClosedLoop.ssp")
    b.add_argument("-o", "--out-dir", type=Path, default=Path("build"), help="output directory (default: build)")
    b.add_argument("--scenario", choices=sorted(SCENARIO_PRESETS), default="paper-circle", help="parameter set of the SSP")
    b.add_argument("--controller", choices=["adaptive", "known-offset", "fierro-lewis"], default="adaptive")
    b.add_argument(
        "--duration-s",
        type=_positive_float,
        help=f"DefaultExperiment stop time [s] (default: the scenario's; allowed: one control period to {MAX_DURATION_S:g} s)",
    )
    b.add_argument("--plant", type=Path, help="package this RobotPlant.fmu instead of building one")
    r = sub.add_parser("run", help="run an SSP closed loop with libcosim or fmpy")
    r.add_argument("ssp", type=Path, help="the SSP package (e.g. build/RobotClosedLoop.ssp)")
    r.add_argument("--master", choices=MASTERS, default="libcosim", help="co-simulation master (default: libcosim)")
    r.add_argument(
        "--stop-time-s",
        type=_positive_float,
        help=f"simulated time [s] (default: the SSP's DefaultExperiment; allowed: one control period to {MAX_DURATION_S:g} s)",
    )
    r.add_argument(
        "--step-size-s",
        type=_positive_float,
        help=f"communication step [s] (default: the SSP's base step; allowed: {MIN_PERIOD_S:g} s to the control period)",
    )
    r.add_argument("--out", type=Path, default=Path("out/cosim"), help="output directory (default: out/cosim)")
    r.add_argument("--no-plot", action="store_true", help="metrics.json only")
    args = parser.parse_args(argv)
    if args.command == "build":
        scenario = scenario_preset(args.scenario, args.controller)
        try:
            if args.duration_s is not None:
                duration = check_duration("--duration-s", args.duration_s, scenario.control_period_s)
                scenario = replace(scenario, duration_s=duration)
            check_out_dir("--out-dir", args.out_dir)
        except ValidationError as error:
            parser.error(str(error))
        if args.plant is not None and not args.plant.is_file():
            parser.error(f"plant = {str(args.plant)!r} is not a file")
        for path in build_all(args.out_dir, scenario, args.plant):
            print(path)
        return 0
    if not args.ssp.is_file():
        parser.error(f"ssp = {str(args.ssp)!r} is not a file (build it with `robot-cosim build`)")
    try:
        check_out_dir("--out", args.out)
    except ValidationError as error:
        parser.error(str(error))
    try:
        _check_run_timing(args.ssp, args.stop_time_s, args.step_size_s)
    except ValidationError as error:
        parser.error(str(error) if error.field.startswith("--") else f"{args.ssp}: {error}")
    except (ValueError, KeyError, zipfile.BadZipFile) as exc:
        parser.error(f"{args.ssp}: {exc}")
    try:
        result = run(args.ssp, args.master, args.stop_time_s, args.step_size_s)
    except (ValueError, KeyError, zipfile.BadZipFile) as exc:
        parser.error(f"{args.ssp}: {exc}")
    except (RuntimeError, FMICallException) as exc:
        print(f"robot-cosim: the co-simulation of {args.ssp} failed: {exc}", file=sys.stderr)
        return 1
    metrics = write_outputs(result, args.ssp, args.out, plots=not args.no_plot)
    print(summary(metrics, args.out, plots=not args.no_plot))
    return 0


if __name__ == "__main__":
    sys.exit(main())
