"""``controller-service run``: the control loop on a CAN bus, until SIGTERM or SIGINT.

Exit codes: 0 after a clean stop (zero torque commanded, frame log flushed, bus closed);
2 for a bad configuration (reported before the bus is touched); 1 when the bus or the frame
log cannot be opened, or the loop fails.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import signal
import socket
import sys
import threading
from pathlib import Path

import can

from controller_service.law.validation import ValidationError
from controller_service.service.config import ServiceConfig
from controller_service.service.drives import DriveBringUpError
from controller_service.service.logs import configure_logging, log_event
from controller_service.service.loop import ControlLoop

EXIT_OK, EXIT_FAILURE, EXIT_CONFIG = 0, 1, 2


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    """Register ``run`` on the dispatcher's subparsers."""
    parser = subparsers.add_parser(
        "run",
        help="run the controller over CAN",
        description=(
            "Run the tracking controller over CAN. The bus comes from [bus] in the config, "
            "overridden by -i/-c/-b; keys left unset fall back to python-can's own config file "
            "(~/.canrc, ./can.ini) and environment (CAN_INTERFACE, CAN_CHANNEL, CAN_BITRATE)."
        ),
    )
    parser.add_argument("--config", type=Path, required=True, help="service TOML file (see packaging/service.toml)")
    parser.add_argument("-i", "--interface", help="python-can interface, e.g. socketcan, virtual")
    parser.add_argument("-c", "--channel", help="python-can channel, e.g. can0, vcan0")
    parser.add_argument("-b", "--bitrate", type=int, help="bitrate in bit/s (for interfaces that set it)")
    parser.add_argument("--log-format", choices=("human", "json"), help="override [logging] format")
    parser.add_argument("--log-level", choices=("debug", "info", "warning", "error"), help="override [logging] level")
    parser.add_argument("--frame-log", help="log every frame to this .log (candump), .asc or .blf file")
    parser.set_defaults(func=run)
    return parser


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


def _sd_notify(state: str) -> None:
    """Tell systemd (Type=notify) about ``state``; a no-op when not started by systemd."""
    address = os.environ.get("NOTIFY_SOCKET")
    if not address:
        return
    if address.startswith("@"):
        address = "\0" + address[1:]
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
            sock.connect(address)
            sock.sendall(state.encode())
    except OSError as error:
        logging.getLogger(__name__).debug("sd_notify failed: %s", error)


def run(args: argparse.Namespace) -> int:
    """Load and validate the config, open the bus, run the loop until SIGTERM/SIGINT."""
    try:
        config = _with_overrides(ServiceConfig.from_toml(args.config), args)
    except ValidationError as error:
        print(f"controller-service: config error: {error}", file=sys.stderr)
        return EXIT_CONFIG
    log = configure_logging(config.logging.format, config.logging.level)

    stop = threading.Event()

    def request_stop(signum: int, _frame: object) -> None:
        log_event(log, "signal", signal=signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGTERM, request_stop)
    signal.signal(signal.SIGINT, request_stop)

    try:
        bus = can.Bus(**config.bus.can_kwargs())
    except (can.CanError, OSError, ValueError, ImportError) as error:
        log_event(log, "bus_open_failed", logging.ERROR, error=str(error), **config.bus.can_kwargs())
        return EXIT_FAILURE
    frame_log: can.Listener | None = None
    try:
        if config.logging.frame_log is not None:
            frame_log = can.Logger(config.logging.frame_log)
        loop = ControlLoop.from_config(config, bus, frame_log=frame_log, logger=log)
        _sd_notify("READY=1")
        loop.run(stop)
    except (OSError, DriveBringUpError) as error:  # the frame log, or the drives' bring-up (e.g. no SDO answer)
        log_event(log, "failed", logging.ERROR, error=str(error))
        return EXIT_FAILURE
    finally:
        _sd_notify("STOPPING=1")
        if frame_log is not None:
            frame_log.stop()
        bus.shutdown()
    log_event(log, "exit", code=EXIT_OK)
    return EXIT_OK
