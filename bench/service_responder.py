"""The latency bench's responder in a process of its own, as the service runs on a robot.

``python -m bench.service_responder {echo,service} PORT`` listens on python-can's
``udp_multicast`` bus (IPv4 group ``UdpMulticastBus.DEFAULT_GROUP_IPv4``, UDP ``PORT``: kernel
sockets between processes, with kernel receive timestamps, as SocketCAN on a host without CAN) and
answers every encoder frame: ``echo`` with a fixed torque frame, ``service`` with the controller
service's ``ControlLoop.run``. It receives only the drive's frames (multicast loops every frame
back to its sender, so its own torque frames would look like another controller's), and it ends
on SIGTERM (the service through its shutdown).

``python -m bench.service_responder gc`` prints, as JSON, a full cyclic collection's pause [ms] in
the service's process before and after ``settle_heap`` (``collection_pauses_ms``).
"""

from __future__ import annotations

import gc
import json
import logging
import signal
import statistics
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import can
from can.interfaces.udp_multicast import UdpMulticastBus

from can_protocol import CanProtocol, EncoderFeedback, PoseMeasurement, TorqueCommand
from controller_service.service.cli import settle_heap
from controller_service.service.config import ServiceConfig
from controller_service.service.loop import ControlLoop

GROUP = UdpMulticastBus.DEFAULT_GROUP_IPv4
PROTOCOL = CanProtocol()
SERVICE_CONFIG: dict[str, Any] = {
    "control": {"check_period": False, "reference": "slow-circle"},
    "safety": {"feedback_timeout_s": 1.0},
    "logging": {"status_interval_s": 0},
}
"""The service as the bench runs it (in-process and here): a scripted drive, no period check."""


def only(*types: type) -> list[dict[str, int | bool]]:
    """python-can filters that pass the frames of the protocol's ``types`` only."""
    return [{"can_id": PROTOCOL.frame_id(t), "can_mask": 0x7FF, "extended": False} for t in types]


def open_bus(port: int, *types: type) -> can.BusABC:
    """This host's udp_multicast bus on ``port``, receiving the frames of ``types``."""
    return can.Bus(interface="udp_multicast", channel=GROUP, port=port, can_filters=only(*types))


Responder = Callable[[can.BusABC, threading.Event, Callable[[], object]], None]
"""``echo`` and ``service``: answer the drive on the bus until the event is set; call the third
argument once they answer (the round's drive starts then)."""


def echo(bus: can.BusABC, stop: threading.Event, ready: Callable[[], object]) -> None:
    """The bare baseline: receive, and answer every encoder frame with a fixed torque frame."""
    reply = PROTOCOL.sender().encode(TorqueCommand(0.0, 0.0))
    encoder_id = PROTOCOL.frame_id(EncoderFeedback)
    ready()
    while not stop.is_set():
        msg = bus.recv(0.1)
        if msg is not None and msg.arbitration_id == encoder_id:
            bus.send(reply)


def quiet_logger() -> logging.Logger:
    log = logging.Logger("bench.service")
    log.disabled = True
    return log


def service_loop(bus: can.BusABC) -> ControlLoop:
    """The service's loop on ``bus`` as the bench runs it (``SERVICE_CONFIG``, no log)."""
    return ControlLoop.from_config(ServiceConfig.from_dict(SERVICE_CONFIG), bus, logger=quiet_logger())


def service(bus: can.BusABC, stop: threading.Event, ready: Callable[[], object]) -> None:
    loop = service_loop(bus)
    settle_heap()  # as `controller-service run` does
    loop.run(stop, on_ready=ready)


def collection_pauses_ms(repeats: int = 7) -> tuple[float, float]:
    """A full cyclic collection [ms] in this process with the service's loop built, before and after
    ``settle_heap`` (medians of ``repeats``); run in a fresh process (``main``'s ``gc``)."""

    def pause_ms() -> float:
        pauses = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            gc.collect()
            pauses.append(time.perf_counter() - t0)
        return statistics.median(pauses) * 1e3

    bus = can.Bus(interface="virtual", channel="bench-gc")
    try:
        service_loop(bus)
        before = pause_ms()
        settle_heap()
        return before, pause_ms()
    finally:
        bus.shutdown()


def main(argv: list[str]) -> int:
    if argv == ["gc"]:
        print(json.dumps(collection_pauses_ms()))
        return 0
    kind, port = argv[0], int(argv[1])
    responder = {"echo": echo, "service": service}[kind]
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda signum, frame: stop.set())
    bus = open_bus(port, PoseMeasurement, EncoderFeedback)
    try:  # "ready" once the responder answers: the service's loop built, its heap settled, its drives up
        responder(bus, stop, lambda: print("ready", flush=True))
    finally:
        bus.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
