"""``robot-hil``: the hardware-in-the-loop rig.

* ``robot-hil run``: a closed-loop run of a scenario, drive emulator (the plant FMU) against the
  controller service over CAN; writes the frame log, metrics.json and the plot into ``--out``.
* ``robot-hil drive``: the drive-emulator side alone, as its own process (``run`` starts it on a
  real bus such as vcan0, next to ``controller-service run``).

Exit codes: 0 done; 2 bad arguments or parameters (the message names the option and its range);
1 the run failed (also: it ended before its duration because the plant refused a step);
130 interrupted (SIGINT; the partial outputs are removed).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import gc
import json
import os
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import can

from controller_service.law.presets import CONTROLLER_PRESETS, controller_preset
from controller_service.law.validation import ValidationError, check, check_real
from controller_service.service.config import ODOMETRY_OFFSETS
from fmu_plant.model import MAX_SUBSTEPS, PlantState
from robot_hil import plant_thread
from robot_hil.clocks import make_clock
from robot_hil.config import IN_PROCESS_INTERFACES, RigConfig
from robot_hil.drive_emulator import CONTROLLER_WAIT_S, TRACE_COLUMNS, DriveEmulator
from robot_hil.drive_options import add_drive_options, drive_config_from_args
from robot_hil.emulated_drives import DRIVE_PROFILES, make_emulated_pair
from robot_hil.progress import progress_bar
from robot_sim.scenario import SCENARIO_PRESETS, Scenario, scenario_preset
from robot_sim.table import NpyRowWriter

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
DEFAULT_FMU = Path("build/RobotPlant.fmu")
MAX_DURATION_S = 7 * 24 * 3600.0
"""Longest ``--duration-s`` [s]: a week of simulated time (docs/hil.md)."""
MAX_CONTROL_RATE_HZ = 1e6
"""Highest ``--control-rate-hz`` [Hz]."""
NODE_IDS = (1, 127)
"""CANopen node ids (``canopen-log --nodes``)."""
_STATE_FIELDS = tuple(f.name for f in dataclasses.fields(PlantState))
_RENAMED = (
    ("PlantParams.", "--plant "),
    ("plant.", "--plant "),
    ("PlantState.", "--initial "),
    ("initial_state.", "--initial "),
    ("controller_config.", "--controller-param "),
)


def _assignment(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` with VALUE read as JSON (numbers, true/false, lists), else kept as a string."""
    key, sep, raw = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"{text!r} is not KEY=VALUE")
    try:
        return key, json.loads(raw)
    except json.JSONDecodeError:
        return key, raw


def _add_drive_options(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("drive emulator and faults")
    add_drive_options(g)
    g.add_argument(
        "--drive-profile",
        choices=DRIVE_PROFILES,
        default="native",
        help="the protocol of the drives: native (the project's), odrive (CAN Simple), cia402 (CANopen; docs/drives.md)",
    )
    g.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep")
    g.add_argument(
        "--lockstep-wait-s", type=float, default=1.0, help="lockstep: wall time to wait for the answer to a feedback frame [s]"
    )
    g.add_argument("--fmu", type=Path, default=DEFAULT_FMU, help=f"the plant FMU (default {DEFAULT_FMU}; `make fmu`)")
    g.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")


@contextlib.contextmanager
def tuned_process(cfg: RigConfig) -> Iterator[None]:
    """What the ``robot-hil run`` and ``soak`` processes set for a run, and restore after it.

    * No cyclic garbage collection: the rig makes no reference cycles, and a full collection
      re-scans everything the run keeps alive.
    * In one process with the service in a thread of its own (real time), both threads on one
      core (the thread inherits it): under the GIL they alternate anyway, and a same-core hand-off
      avoids a cross-core wake-up per frame.
    """
    collecting = gc.isenabled()
    affinity = os.sched_getaffinity(0)
    gc.disable()
    try:
        if cfg.in_process and cfg.clock != "lockstep":
            os.sched_setaffinity(0, {min(affinity)})
        yield
    finally:
        os.sched_setaffinity(0, affinity)
        if collecting:
            gc.enable()


def _set_path(doc: dict[str, Any], dotted: str, value: Any, what: str) -> None:
    """Set ``doc[a][b]... = value`` for ``dotted`` = "a.b..."; the key must exist already."""
    *parents, leaf = dotted.split(".")
    node = doc
    for part in parents:
        child = node.get(part)
        if not isinstance(child, dict):
            raise ValueError(f"{what} {dotted!r}: {part!r} is not a table")
        node = child
    if leaf not in node:
        raise ValueError(f"{what} {dotted!r} is unknown; known here: {sorted(node)}")
    node[leaf] = value


def _add_controller_preset(group: argparse._ArgumentGroup) -> None:
    group.add_argument(
        "--controller-preset",
        choices=sorted(CONTROLLER_PRESETS),
        help="the adaptive law's gains from a named preset (controller_service.law.presets); --controller-param applies on top",
    )


def _option_named(text: str) -> str:
    """``text`` (a field, or a message that starts with one) with the field named as the option that
    set it (``plant.m_kg`` -> ``--plant m_kg``); unchanged when no option sets it."""
    for prefix, option in _RENAMED:
        if text.startswith(prefix):
            return option + text[len(prefix) :]
    return text


def _as_option(error: ValidationError) -> ValidationError:
    """``error`` with its field named as the option that set it."""
    if error.field in ("duration_s", "Scenario.duration_s"):
        return ValidationError("--duration-s", error.value, error.allowed)
    field = _option_named(error.field)
    return error if field == error.field else ValidationError(field, error.value, error.allowed)


def check_initial_state(state: PlantState, prefix: str) -> None:
    """Every initial state a finite number (the FMU refuses NaN, a boolean is no number), named ``prefix + field``."""
    for name in _STATE_FIELDS:
        check_real(f"{prefix}{name}", getattr(state, name))


def check_max_step(scenario: Scenario, field: str = "--plant max_step_s") -> None:
    """The plant's ``max_step_s`` allows a control period in at most ``MAX_SUBSTEPS`` substeps
    (``fmu_plant.model``: else the plant refuses the first step)."""
    T, max_step = scenario.control_period_s, scenario.plant.max_step_s
    lo = T / MAX_SUBSTEPS
    allowed = f"a finite number >= {lo:.15g} (the control period {T:g} s / {MAX_SUBSTEPS} substeps)"
    check(field, max_step, T / max_step <= MAX_SUBSTEPS, allowed)


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """The preset with the duration, rate, plant, initial-state, controller-preset and controller overrides applied
    (through ``Scenario.to_dict``/``from_dict``, so every value is validated as in a scenario file); errors
    name the option (``--duration-s``, ``--plant FIELD``, ``--initial FIELD``)."""
    data = scenario_preset(args.preset, args.controller).to_dict()
    if args.control_rate_hz is not None:
        rate = check_real("--control-rate-hz", args.control_rate_hz, 0.0, MAX_CONTROL_RATE_HZ, lo_open=True)
        data["control_period_s"] = 1.0 / rate
    T = data["control_period_s"]
    if args.duration_s is not None:
        check(
            "--duration-s",
            args.duration_s,
            isinstance(args.duration_s, float) and T <= args.duration_s <= MAX_DURATION_S,
            f"a finite number in [{T:g}, {MAX_DURATION_S:g}] (at least one control period, at most a week)",
        )
        data["duration_s"] = args.duration_s
    data["plant"].update(args.plant or ())
    for key, value in args.initial or ():
        if key in _STATE_FIELDS:
            check_real(f"--initial {key}", value)
    data["initial_state"].update(args.initial or ())
    if args.controller_preset is not None:
        if args.controller != "adaptive":
            raise ValueError(f"--controller-preset needs --controller adaptive (got {args.controller!r})")
        geometry = data["controller_config"]["geometry"]  # the preset's gains on this scenario's robot
        data["controller_config"] = {**controller_preset(args.controller_preset).to_dict(), "geometry": geometry}
    for key, value in args.controller_param or ():
        _set_path(data["controller_config"], key, value, "--controller-param")
    try:
        scenario = Scenario.from_dict(data)
    except ValidationError as error:
        raise _as_option(error) from None
    except ValueError as error:  # fmu_plant.model's own checks (same format, not a ValidationError)
        named = _option_named(str(error))
        if named != str(error):
            raise ValueError(named) from None
        raise
    check_max_step(scenario)
    return scenario


def check_fmu(path: Path, option: str = "--fmu") -> None:
    """``path`` is an FMU whose model description reads (a zip with a valid modelDescription.xml)."""
    from fmpy import read_model_description

    if not path.is_file():
        raise ValueError(f"{option} = {str(path)!r} is not a file (build it with `make fmu`)")
    try:
        read_model_description(str(path))
    except Exception as error:  # BadZipFile, KeyError (no modelDescription.xml), XMLSyntaxError, fmpy's own checks
        raise ValueError(
            f"{option} = {str(path)!r} is not an FMU (a zip archive with a valid modelDescription.xml): "
            f"{type(error).__name__}: {error}"
        ) from None


def check_lockstep_wait(args: argparse.Namespace) -> None:
    check_real("--lockstep-wait-s", args.lockstep_wait_s, 0.0, lo_open=True)


def check_delay(drive_delay_periods: int, n_cycles: int) -> None:
    """``--delay-periods``: shorter than the run (else no delayed frame ever arrives)."""
    check(
        "--delay-periods",
        drive_delay_periods,
        0 <= drive_delay_periods < n_cycles,
        f"an integer in [0, {n_cycles - 1}] (shorter than the run's {n_cycles} cycles)",
    )


def run_outputs(out_dir: Path) -> list[Path]:
    """Every file a ``robot-hil run`` writes into ``out_dir`` (either arrangement)."""
    from robot_hil.frame_log import FRAME_LOG
    from robot_hil.processes import SERVICE_LOG
    from robot_hil.report import METRICS_FILE, PLOT_FILE
    from robot_hil.result import CONTROLLER_TRACE, DRIVE_TRACE

    names = [FRAME_LOG, DRIVE_TRACE, CONTROLLER_TRACE, METRICS_FILE, PLOT_FILE, SERVICE_LOG, "scenario.json", "service.toml"]
    return [out_dir / n for n in names] + [(out_dir / DRIVE_TRACE).with_suffix(".json")]


def remove_outputs(out_dir: Path) -> None:
    """Remove a previous (or this, partial) run's files, so that none is left beside another run's."""
    for path in run_outputs(out_dir):
        path.unlink(missing_ok=True)


@contextlib.contextmanager
def sigint_sets(stop: threading.Event) -> Iterator[None]:
    """While inside: SIGINT (Ctrl-C) sets ``stop`` instead of raising KeyboardInterrupt."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, lambda signum, frame: stop.set())
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def plant_thread_wanted(choice: str, cfg: RigConfig) -> bool:
    """``--plant-thread``: "on" where the run allows it (else ValueError) and the helper builds (else
    PlantThreadUnavailable); "auto" where both hold and the process may use two CPUs; "off" never."""
    if choice == "off":
        return False
    if choice == "on":
        if not cfg.plant_thread_allowed:
            raise ValueError("--plant-thread on needs --clock lockstep with both sides in this process (--bus)")
        plant_thread.library()
        return True
    if not cfg.plant_thread_allowed or plant_thread.cpus_available() < 2:
        return False
    try:
        plant_thread.library()
    except plant_thread.PlantThreadUnavailable:
        return False
    return True


def cmd_run(args: argparse.Namespace) -> int:
    """Run a scenario closed-loop: the drive emulator (plant FMU) against the controller service over CAN,
    then write frames.log, metrics.json and hil.png into --out and print a summary."""
    from robot_hil.report import plot_process, summary, write_outputs
    from robot_hil.rig import run_rig  # the service's loop and the rigs: not what `robot-hil drive` loads

    interface = args.interface or args.bus
    if args.bus not in IN_PROCESS_INTERFACES and args.interface is None:
        allowed = ", ".join(repr(i) for i in IN_PROCESS_INTERFACES)
        raise ValueError(f"--bus = {args.bus!r} is out of range (allowed: {allowed}; else give --interface)")
    check_lockstep_wait(args)
    scenario = scenario_from_args(args)
    cfg = RigConfig(
        scenario=scenario,
        fmu_path=args.fmu,
        drive=drive_config_from_args(args, scenario),
        clock=args.clock,
        lockstep_wait_s=args.lockstep_wait_s,
        interface=interface,
        channel=args.channel,
        drive_profile=args.drive_profile,
        odometry_offset=args.odometry_offset,
    )
    check_delay(cfg.drive.delay_periods, cfg.n_cycles)
    check_fmu(cfg.fmu_path)
    cfg = dataclasses.replace(cfg, plant_thread=plant_thread_wanted(args.plant_thread, cfg))
    args.out.mkdir(parents=True, exist_ok=True)
    remove_outputs(args.out)  # no file of a previous run stays beside this one's
    stop = threading.Event()
    try:
        # plot_process loads the plotting stack while the run goes
        with sigint_sets(stop), plot_process(cfg, enabled=args.plots) as plotter:
            with tuned_process(cfg):
                result = run_rig(
                    cfg,
                    args.out,
                    progress=args.progress and cfg.n_cycles >= 5000,
                    same_core=cfg.clock == "lockstep",
                    stop=stop,
                )
            if not stop.is_set():
                metrics = write_outputs(result, args.out, plots=args.plots, plotter=plotter)
    except KeyboardInterrupt:
        stop.set()
    if stop.is_set():
        remove_outputs(args.out)
        print(f"robot-hil: interrupted (SIGINT): no result; removed the partial outputs in {args.out}", file=sys.stderr)
        return EXIT_INTERRUPTED
    print(summary(metrics, args.out, plots=args.plots))
    if len(result.drive) < cfg.n_cycles:
        print(
            f"robot-hil: failed: the run ended after {len(result.drive)} of {cfg.n_cycles} cycles: the plant refused a "
            f'step (PLANT_ERROR; see {args.out / "metrics.json"}, "complete": false)',
            file=sys.stderr,
        )
        return EXIT_FAILURE
    return EXIT_OK


def cmd_soak(args: argparse.Namespace) -> int:
    """The real-time soak: the closed loop on the wall clock for --duration-s, a report line every
    --interval-s (robot_hil.soak); exit 0 when it converged and stayed converged, 1 otherwise."""
    from robot_hil.soak import longest_judged_interval_s, run_soak

    interface = args.interface or args.bus
    if args.bus != "virtual" and args.interface is None:
        raise ValueError(f"--bus = {args.bus!r} is out of range (allowed: 'virtual'; else give --interface)")
    scenario = scenario_from_args(args)
    check_real("--interval-s", args.interval_s, scenario.control_period_s, MAX_DURATION_S)
    check_real("--settle-s", args.settle_s, 0.0)
    check_real("--threshold", args.threshold, 0.0, lo_open=True)
    # A soak with nothing to judge would run its hours for a verdict of FAILED: refused before it starts.
    duration_s = scenario.duration_s
    check("--settle-s", args.settle_s, args.settle_s < duration_s, f"< --duration-s ({duration_s:g} s)")
    longest_s = longest_judged_interval_s(duration_s, args.settle_s)
    judged = f"<= {longest_s:g} (half of --duration-s minus --settle-s, so that an interval after the settling is judged)"
    check("--interval-s", args.interval_s, args.interval_s <= longest_s, judged)
    cfg = RigConfig(
        scenario=scenario,
        fmu_path=args.fmu,
        drive=drive_config_from_args(args, scenario),
        clock="realtime",
        interface=interface,
        channel=args.channel,
    )
    check_delay(cfg.drive.delay_periods, cfg.n_cycles)
    check_fmu(cfg.fmu_path)
    args.out.mkdir(parents=True, exist_ok=True)
    with tuned_process(cfg):  # as ``robot-hil run`` in real time: one core, no cyclic GC (in-process)
        summary = run_soak(cfg, args.out, args.interval_s, sys.stdout, args.settle_s, args.threshold)
    print(json.dumps({k: v for k, v in summary.items() if k != "failures"}, allow_nan=True))
    for failure in summary["failures"]:
        print(f"  FAIL {failure}")
    print(f"soak: {'converged and stayed converged' if summary['converged'] else 'FAILED'} (see {args.out / 'soak.jsonl'})")
    return EXIT_OK if summary["converged"] else EXIT_FAILURE


def cmd_drive(args: argparse.Namespace) -> int:
    """The drive emulator alone on a real bus, until the scenario ends or SIGTERM/SIGINT; then write --trace."""
    scenario = read_scenario(args.scenario)
    check_lockstep_wait(args)
    check_fmu(args.fmu)
    drive_cfg = drive_config_from_args(args, scenario)
    n_cycles = round(scenario.duration_s / scenario.control_period_s)
    check_delay(drive_cfg.delay_periods, n_cycles)
    clock = make_clock(args.clock, args.lockstep_wait_s)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda signum, frame: stop.set())
    signal.signal(signal.SIGINT, lambda signum, frame: stop.set())
    tick, close_bar = progress_bar(n_cycles, args.progress and n_cycles >= 5000)
    with can.Bus(interface=args.interface, channel=args.channel) as bus:
        pair = make_emulated_pair(args.drive_profile, drive_cfg, clock=args.clock)
        drive = DriveEmulator(args.fmu, scenario.plant, scenario.initial_state, bus, clock, drive_cfg, pair=pair)
        drive.wait_for_controller(args.wait_for_controller_s)
        try:
            trace = drive.run(n_cycles, stop=stop, on_cycle=tick, rows=NpyRowWriter(args.trace, TRACE_COLUMNS))
        finally:
            close_bar()
    trace.save(args.trace)
    if len(trace) < n_cycles and not stop.is_set():
        print(
            f"robot-hil: failed: the drive ended after {len(trace)} of {n_cycles} cycles: the plant refused a step (PLANT_ERROR)",
            file=sys.stderr,
        )
        return EXIT_FAILURE
    return EXIT_OK


def read_scenario(path: Path) -> Scenario:
    """``robot-hil drive --scenario``: a scenario JSON (``Scenario.to_dict``), every value checked."""
    field = "--scenario"
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ValueError(f"{field} = {str(path)!r} is not a readable scenario JSON file: {error}") from None
    pose0 = data.get("reference_pose0") if isinstance(data, dict) else None
    check(f"{field} reference_pose0", pose0, pose0 is None or isinstance(pose0, list), "null or a list [x_m, y_m, theta_rad]")
    try:
        scenario = Scenario.from_dict(data)
    except ValidationError as error:
        raise error.within(field) from None
    except (TypeError, ValueError) as error:  # e.g. "reference_pose0": 5 (not a list)
        raise ValueError(f"{field} {str(path)!r}: {error}") from None
    check_initial_state(scenario.initial_state, f"{field} initial_state.")
    check_max_step(scenario, f"{field} plant.max_step_s")
    T = scenario.control_period_s
    duration_ok = T <= scenario.duration_s <= MAX_DURATION_S
    check(f"{field} duration_s", scenario.duration_s, duration_ok, f"a finite number in [{T:g}, {MAX_DURATION_S:g}]")
    return scenario


def cmd_canopen_log(args: argparse.Namespace) -> int:
    """Print every frame of a candump log read as CANopen by the canopen library (PDOs through the
    EDS's PDO maps, EMCY descriptions, NMT states, SDO by object name)."""
    from robot_hil.canopen_log import read_log

    if not args.log.is_file():
        raise ValueError(f"log = {str(args.log)!r} is not a file")
    for node in args.nodes:
        check_real("--nodes", node, *NODE_IDS, integer=True)
    for frame in read_log(can.LogReader(str(args.log)), args.nodes, args.eds):
        print(frame)
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="robot-hil", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="closed-loop HIL run of a scenario", description=cmd_run.__doc__)
    s = run.add_argument_group("scenario")
    s.add_argument("--preset", choices=sorted(SCENARIO_PRESETS), default="paper-circle")
    s.add_argument("--controller", choices=("adaptive", "known-offset", "fierro-lewis"), default="adaptive")
    _add_controller_preset(s)
    s.add_argument("--duration-s", type=float, help="simulated time [s] (default: the preset's)")
    s.add_argument("--control-rate-hz", type=float, help="control rate [Hz] (default: the preset's, 1000)")
    s.add_argument(
        "--plant",
        type=_assignment,
        action="append",
        metavar="FIELD=VALUE",
        help="plant parameter (fmu_plant.model.PlantParams field), repeatable",
    )
    s.add_argument(
        "--initial", type=_assignment, action="append", metavar="FIELD=VALUE", help="initial state (PlantState field), repeatable"
    )
    s.add_argument(
        "--controller-param",
        type=_assignment,
        action="append",
        metavar="PATH=VALUE",
        help="controller parameter by dotted path, e.g. gains.k1=3 or d_hat0_m=0.2, repeatable",
    )
    b = run.add_argument_group("bus")
    b.add_argument(
        "--bus",
        default="inprocess",
        help="both sides in this process on this bus: 'inprocess' (default, no copies) or python-can's 'virtual'",
    )
    b.add_argument("-i", "--interface", help="python-can interface (e.g. socketcan): each side its own process")
    b.add_argument("-c", "--channel", help="python-can channel (e.g. vcan0)")
    _add_drive_options(run)
    run.add_argument(
        "--odometry-offset",
        choices=ODOMETRY_OFFSETS,
        default="fitted",
        help="the service's pose.odometry_offset: the d that places M between pose frames, fitted to the frames "
        "and the wheels, or the law's d_hat (docs/deployment.md)",
    )
    run.add_argument(
        "--plant-thread",
        choices=("auto", "on", "off"),
        default="auto",
        help="lockstep in one process: step the plant FMU on a thread of its own, on a second core "
        "(robot_hil.plant_thread); auto (default): where the process may use two CPUs and the helper builds",
    )
    run.add_argument("--out", type=Path, default=Path("out/hil"), help="output directory (default out/hil)")
    run.add_argument("--no-plots", dest="plots", action="store_false", help="do not write the plot")
    run.set_defaults(func=cmd_run)

    soak = sub.add_parser("soak", help="real-time soak with a report every minute", description=cmd_soak.__doc__)
    k = soak.add_argument_group("scenario and verdict")
    k.add_argument("--preset", choices=sorted(SCENARIO_PRESETS), default="paper-circle")
    _add_controller_preset(k)
    k.add_argument("--duration-s", type=float, default=3600.0, help="wall (= simulated) time [s] (default 3600)")
    k.add_argument("--control-rate-hz", type=float, help="control rate [Hz] (default: the preset's, 1000)")
    k.add_argument("--interval-s", type=float, default=60.0, help="report interval [s] (default 60)")
    k.add_argument("--settle-s", type=float, default=60.0, help="settling time before the verdict applies [s] (default 60)")
    k.add_argument("--threshold", type=float, default=0.01, help="posture error bound after settling (default 0.01)")
    kb = soak.add_argument_group("bus")
    kb.add_argument("--bus", default="virtual", help="'virtual': both sides in this process (default)")
    kb.add_argument("-i", "--interface", help="python-can interface (e.g. socketcan): each side its own process")
    kb.add_argument("-c", "--channel", help="python-can channel (e.g. vcan0)")
    _add_drive_options(soak)
    soak.add_argument("--out", type=Path, default=Path("out/soak"), help="output directory (default out/soak)")
    soak.set_defaults(func=cmd_soak, controller="adaptive", plant=None, initial=None, controller_param=None)

    drive = sub.add_parser("drive", help="the drive emulator alone, on a real bus", description=cmd_drive.__doc__)
    drive.add_argument("--scenario", type=Path, required=True, help="scenario JSON (Scenario.to_dict)")
    drive.add_argument("-i", "--interface", required=True, help="python-can interface (e.g. socketcan)")
    drive.add_argument("-c", "--channel", required=True, help="python-can channel (e.g. vcan0)")
    drive.add_argument("--trace", type=Path, required=True, help="write the drive trace here (.npy, and its counters to .json)")
    drive.add_argument(
        "--wait-for-controller-s",
        type=float,
        default=CONTROLLER_WAIT_S,
        help="wall time to wait for the controller's first heartbeat [s]",
    )
    _add_drive_options(drive)
    drive.set_defaults(func=cmd_drive)

    log = sub.add_parser("canopen-log", help="print a CiA 402 run's candump log as CANopen", description=cmd_canopen_log.__doc__)
    log.add_argument("log", type=Path, help="candump log (.log), e.g. a run's frames.log")
    log.add_argument("--nodes", type=int, nargs="+", default=[1, 2], help="the drives' node ids (default 1 2)")
    log.add_argument("--eds", help="the drives' EDS (default: the shipped generic CST drive)")
    log.set_defaults(func=cmd_canopen_log)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except ValueError as error:
        print(f"robot-hil: {error}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("robot-hil: interrupted (SIGINT)", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (RuntimeError, OSError, TimeoutError, can.CanError) as error:
        print(f"robot-hil: failed: {error}", file=sys.stderr)
        return EXIT_FAILURE


if __name__ == "__main__":
    sys.exit(main())
