"""``controller-service run``: the control loop on a CAN bus, until a signal asks it to stop;
``controller-service check``: the same validation of a config, without the bus (``--print``: the
effective configuration, every default written out, as a TOML file of its own).

Every signal the process can catch whose default action would end it (SIGTERM, SIGINT, SIGHUP,
SIGQUIT, SIGUSR1/2, SIGALRM, SIGVTALRM, SIGPROF, SIGPOLL, SIGPWR, SIGSTKFLT, SIGXCPU, SIGSYS,
SIGTRAP, SIGABRT, the real-time signals; not those Python already ignores, SIGPIPE and SIGXFSZ)
ends it through the zero-torque exit. Left alone: SIGKILL and SIGSTOP (cannot be caught; the
drives' watchdogs cover them), the stop/continue signals, and the synchronous faults SIGSEGV,
SIGBUS, SIGFPE, SIGILL (a handler cannot return from them).

Exit codes: 0 after a clean stop (zero torque commanded, frame log flushed, bus closed), or for
a valid config (``check``); 2 for a bad configuration, the drive profile's own checks included
(reported before the bus is touched); 1 when the drive profile's library is not installed, the
bus or the frame log cannot be opened, or the loop fails.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import gc
import logging
import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path

import can

from controller_service.law.validation import ValidationError
from controller_service.service import toml_text
from controller_service.service.config import ServiceConfig
from controller_service.service.drives import DriveBringUpError, check_drive_config, drive_can_filters
from controller_service.service.frame_log import open_writer
from controller_service.service.logs import configure_logging, log_event
from controller_service.service.loop import ControlLoop
from controller_service.service.netlink import LinkState, link_state
from controller_service.service.systemd import Notifier

EXIT_OK, EXIT_FAILURE, EXIT_CONFIG = 0, 1, 2

# Signals whose default action does not end the process, or that cannot be caught or returned from.
_NOT_TERMINATING = {"SIGCHLD", "SIGCONT", "SIGSTOP", "SIGTSTP", "SIGTTIN", "SIGTTOU", "SIGURG", "SIGWINCH", "SIGKILL"}
_SYNCHRONOUS_FAULTS = {"SIGSEGV", "SIGBUS", "SIGFPE", "SIGILL"}


def terminating_signals() -> list[int]:
    """The catchable signals that would end the process by default (and are not ignored already)."""
    out = []
    for number in sorted(signal.valid_signals()):
        if _signal_name(number) in _NOT_TERMINATING | _SYNCHRONOUS_FAULTS:
            continue
        handler = signal.getsignal(number)
        if handler is not signal.SIG_DFL and handler is not signal.default_int_handler:
            continue  # Python's own choices (SIGPIPE, SIGXFSZ ignored) and handlers installed by others
        out.append(int(number))
    return out


def _signal_name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"SIG{signum}"


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    """Register ``run`` and ``check`` on the dispatcher's subparsers; returns ``run``'s parser."""
    parser = subparsers.add_parser(
        "run",
        help="run the controller over CAN",
        description=(
            "Run the tracking controller over CAN. The bus comes from [bus] in the config, "
            "overridden by -i/-c/-b; keys left unset fall back to python-can's own config file "
            "(~/.canrc, ./can.ini) and environment (CAN_INTERFACE, CAN_CHANNEL, CAN_BITRATE)."
        ),
    )
    _add_config_arguments(parser)
    parser.set_defaults(func=run)
    checker = subparsers.add_parser(
        "check",
        help="validate a config without touching the bus",
        description=(
            "Validate the config (and the command-line overrides) exactly as `run` does before it opens "
            "the bus, the drive profile's own checks included (a CiA 402 EDS as canopen reads it), and "
            "exit: 0 for a valid config (`run` may still fail to open the bus or the frame log), 2 naming "
            "the first bad key, 1 when the drive profile's library is not installed. Nothing is sent or opened."
        ),
    )
    _add_config_arguments(checker)
    checker.add_argument(
        "--print",
        action="store_true",
        help="print the effective configuration (every key, defaults included) as TOML, a config file of its own",
    )
    checker.set_defaults(func=check)
    return parser


def _add_config_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, required=True, help="service TOML file (see packaging/service.toml)")
    parser.add_argument("-i", "--interface", help="python-can interface, e.g. socketcan, virtual")
    parser.add_argument("-c", "--channel", help="python-can channel, e.g. can0, vcan0")
    parser.add_argument("-b", "--bitrate", type=int, help="bitrate in bit/s (for interfaces that set it)")
    parser.add_argument("--log-format", choices=("human", "json"), help="override [logging] format")
    parser.add_argument("--log-level", choices=("debug", "info", "warning", "error"), help="override [logging] level")
    parser.add_argument("--frame-log", help="log every frame to this .log (candump), .asc or .blf file")


def _with_overrides(config: ServiceConfig, args: argparse.Namespace) -> ServiceConfig:
    """The config with the command-line overrides applied (and validated like the file)."""
    bus = {k: getattr(args, k) for k in ("interface", "channel", "bitrate") if getattr(args, k) is not None}
    logs = {
        k: v for k, v in (("format", args.log_format), ("level", args.log_level), ("frame_log", args.frame_log)) if v is not None
    }
    try:
        return dataclasses.replace(
            config,
            bus=dataclasses.replace(config.bus, **bus),
            logging=dataclasses.replace(config.logging, **logs),
        )
    except ValidationError as error:
        raise error.within("bus" if error.field in bus else "logging") from None


def _channel_name(bus: can.BusABC) -> str | None:
    """The network interface a bus is on (``can0``) where the bus says so (SocketCAN), else None:
    what a channel left to python-can's own configuration turned out to be."""
    channel = getattr(bus, "channel", None)
    return channel if isinstance(channel, str) else None


def _link_of(bus: can.BusABC) -> Callable[[], LinkState | None] | None:
    """The kernel's state of a SocketCAN bus's interface (None for other interfaces)."""
    channel = _channel_name(bus)
    if type(bus).__name__ != "SocketcanBus" or channel is None:
        return None
    return functools.partial(link_state, channel)


def settle_heap() -> int:
    """Collect once, then keep every object alive now (the imported modules, the config, the loop)
    out of the cyclic collector's scans (``gc.freeze``): a full collection during the run then
    scans only what the run made since. The loop's steady state allocates nothing that outlives a
    frame, so one seldom comes; when one does (after a burst of log records, say), it must not
    scan the 30,000 objects of the imports: 5 ms on the bench's machine, five control periods
    at 1 kHz (``bench/bench_service.py``). Returns the number of objects kept out (frozen)."""
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()


def _config(args: argparse.Namespace) -> ServiceConfig | int:
    """The validated config of ``--config`` and the overrides (the drive pair built once, without a
    bus: ``check_drive_config``), or the exit code after its error is printed."""
    try:
        config = _with_overrides(ServiceConfig.from_toml(args.config), args)
        check_drive_config(config)
    except ValidationError as error:
        print(f"controller-service: config error: {error}", file=sys.stderr)
        return EXIT_CONFIG
    except DriveBringUpError as error:  # the profile's library is not installed
        print(f"controller-service: {error}", file=sys.stderr)
        return EXIT_FAILURE
    return config


def check(args: argparse.Namespace) -> int:
    """Validate the config as ``run`` does before the bus opens; print a summary (or, with
    ``--print``, the effective configuration as TOML)."""
    config = _config(args)
    if isinstance(config, int):
        return config
    if args.print:
        sys.stdout.write(toml_text.dumps(config.to_dict()))
        return EXIT_OK
    bus = " ".join(f"{k}={v}" for k, v in config.bus.can_kwargs().items()) or "from python-can's config"
    print(
        f"controller-service: {args.config}: valid ({config.controller_kind} law, reference {config.control.reference}, "
        f"period {config.control.period_s:g} s, {config.drive.profile} drives, bus {bus})"
    )
    return EXIT_OK


def run(args: argparse.Namespace) -> int:
    """Load and validate the config, open the bus, run the loop until SIGTERM/SIGINT."""
    config = _config(args)
    if isinstance(config, int):
        return config
    log = configure_logging(config.logging.format, config.logging.level)

    stop = threading.Event()
    systemd = Notifier.from_environment()
    stopping = threading.Event()

    def announce_stop() -> None:
        """STOPPING=1 once, when the stop begins: systemd disarms its watchdog for the zero-torque exit."""
        if not stopping.is_set():
            stopping.set()
            systemd.notify("STOPPING=1")

    def request_stop(signum: int, _frame: object) -> None:
        log_event(log, "signal", signal=_signal_name(signum))
        stop.set()
        announce_stop()

    for sig in terminating_signals():
        signal.signal(sig, request_stop)

    protocol = config.protocol.make_protocol()
    filters = drive_can_filters(config, protocol) if config.bus.receive_filters else None
    try:
        bus = can.Bus(**config.bus.can_kwargs(), can_filters=filters)
    except (can.CanError, OSError, ValueError, ImportError) as error:
        log_event(log, "bus_open_failed", logging.ERROR, error=str(error), **config.bus.can_kwargs())
        return EXIT_FAILURE
    loop: ControlLoop | None = None
    writer: can.Listener | None = None
    try:
        if config.logging.frame_log is not None:
            channel = config.bus.channel or _channel_name(bus)
            writer = open_writer(config.logging.frame_log, config.logging.frame_log_max_bytes, channel)
        loop = ControlLoop.from_config(
            config,
            bus,
            protocol=protocol,
            frame_log=writer,
            logger=log,
            link_state=_link_of(bus),
            keepalive=systemd.keepalive if systemd.watched else None,
            keepalive_interval_s=systemd.keepalive_interval_s,
        )
        log_event(log, "heap_settled", frozen_objects=settle_heap())
        loop.run(stop, on_ready=lambda: systemd.notify("READY=1"))
    except (OSError, DriveBringUpError) as error:  # the frame log, or the drives' bring-up (e.g. no SDO answer)
        log_event(log, "failed", logging.ERROR, error=str(error))
        return EXIT_FAILURE
    finally:
        announce_stop()
        if loop is not None and loop.frame_log is not None:
            loop.frame_log.stop()
        elif writer is not None:
            writer.stop()
        bus.shutdown()
    log_event(log, "exit", code=EXIT_OK)
    return EXIT_OK
