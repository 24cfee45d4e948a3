"""Service latency on vcan under a flood of foreign ids: kernel filters keep the flood out of Python.

A scripted drive (this process, main thread) sends a pose and an encoder frame and waits for the
torque frame; the service's ``ControlLoop.run`` answers from a thread of this process on its own
socketcan bus. A second process floods the bus with foreign 11-bit ids as fast as it can (raw
socket, no python-can). Three conditions, measured in the same run and alternated in rounds to
share the machine's noise: idle; flood with the service's kernel filters (``CanProtocol.can_filters``,
the service default); flood without filters. Reported: round-trip p50/p99 per condition, the
flood rate, and p99 under flood (filtered) over idle p99 (target <= 2).

Needs a vcan0 (natively or in the VM)::

    tools/vcan-exec.sh .venv/bin/python -m bench.vcan_flood --n 2000

Not a ``bench_*`` module on purpose: ``python -m bench`` runs on hosts without CAN.
"""

from __future__ import annotations

import argparse
import logging
import subprocess
import sys
import threading
import time

import can

from bench.__main__ import HEADER
from bench.common import Row, percentile
from can_protocol import CanProtocol, EncoderFeedback, PoseMeasurement, TorqueCommand
from controller_service.service.config import ServiceConfig
from controller_service.service.loop import ControlLoop

TARGET_RATIO = 2.0
WARMUP = 100
ANSWER_WAIT_S = 0.1
"""How long the scripted drive waits for a set's torque frame before counting it unanswered: a
hundred times the idle round trip, and short enough that an overflowing socket (the unfiltered
flood loses sets) does not stretch the bench to hours."""
FLOODER = """
import socket, struct, sys, time
s = socket.socket(socket.PF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
s.bind((sys.argv[1],))
frames = [struct.pack("=IB3x8s", i, 8, bytes(8)) for i in range(0x200, 0x7FF)]
print("ready", flush=True)
n, t0 = 0, time.monotonic()
try:
    while True:
        for f in frames:
            try:
                s.send(f)
                n += 1
            except OSError:
                pass
except KeyboardInterrupt:
    pass
print(n / (time.monotonic() - t0), flush=True)
"""


def _round_trips(channel: str, n: int, filters: bool) -> tuple[list[float], int, int]:
    """(round trips [s], frames the loop handled that were not the protocol's, sets never answered)
    for one condition. A set is unanswered when the service's socket overflowed and the kernel
    dropped its encoder frame (a reader that falls behind loses frames silently, docs/vcan.md)."""
    protocol = CanProtocol()
    config = ServiceConfig.from_dict(
        {
            "control": {"check_period": False, "reference": "slow-circle"},
            "safety": {"feedback_timeout_s": 1.0, "max_feedback_age_s": 1.0},
            "logging": {"status_interval_s": 0},
        }
    )
    quiet = logging.getLogger("bench.vcan_flood")
    quiet.addHandler(logging.NullHandler())
    quiet.propagate = False
    service_bus = can.Bus(interface="socketcan", channel=channel, can_filters=protocol.can_filters() if filters else None)
    torque_only = [{"can_id": protocol.frame_id(TorqueCommand), "can_mask": 0x7FF, "extended": False}]
    drive = can.Bus(interface="socketcan", channel=channel, can_filters=torque_only)
    loop = ControlLoop.from_config(config, service_bus, protocol=protocol, logger=quiet)
    stop = threading.Event()
    thread = threading.Thread(target=loop.run, args=(stop,))
    thread.start()
    sender = protocol.sender()
    samples = []
    unanswered = 0
    try:
        for k in range(n + WARMUP):
            while drive.recv(0.0) is not None:  # a late answer to an earlier set
                pass
            drive.send(sender.encode(PoseMeasurement(0.05, -0.04, 0.1)))
            t0 = time.perf_counter()
            drive.send(sender.encode(EncoderFeedback(3.0, 3.3)))
            if drive.recv(ANSWER_WAIT_S) is None:
                unanswered += 1
            elif k >= WARMUP:
                samples.append(time.perf_counter() - t0)
    finally:
        stop.set()
        thread.join()
        service_bus.shutdown()
        drive.shutdown()
    return samples, loop.rx["other"], unanswered


def run(channel: str = "vcan0", n: int = 2000, rounds: int = 3) -> list[Row]:
    results: dict[str, list[float]] = {"idle": [], "flood, filtered": [], "flood, unfiltered": []}
    foreign = {k: 0 for k in results}
    lost = {k: 0 for k in results}
    rates = []
    for _ in range(rounds):
        for name in results:
            flooder = None
            if name != "idle":
                flooder = subprocess.Popen([sys.executable, "-c", FLOODER, channel], stdout=subprocess.PIPE, text=True)
                assert flooder.stdout is not None and flooder.stdout.readline().strip() == "ready"
                time.sleep(0.2)
            try:
                samples, other, unanswered = _round_trips(channel, n, filters=name != "flood, unfiltered")
            finally:
                if flooder is not None:
                    flooder.send_signal(2)
                    out, _ = flooder.communicate(timeout=30)
                    rates.append(float(out.strip() or "nan"))
            results[name] += samples
            foreign[name] += other
            lost[name] += unanswered
    idle99 = percentile(results["idle"], 99)
    rows = []
    for name, samples in results.items():
        rows.append(
            Row(f"service on vcan, {name}: round trip p50", percentile(samples, 50) * 1e6, "us", note=f"{rounds}x{n} sets")
        )
        rows.append(
            Row(
                f"service on vcan, {name}: round trip p99",
                percentile(samples, 99) * 1e6,
                "us",
                note=f"foreign frames in the loop: {foreign[name]}, sets unanswered: {lost[name]}",
            )
        )
    ratio = percentile(results["flood, filtered"], 99) / idle99
    rows.append(
        Row("service on vcan: flood (filtered) p99 over idle p99", ratio, "x", f"<= {TARGET_RATIO}", ratio <= TARGET_RATIO)
    )
    rows.append(
        Row(
            "service on vcan: foreign-id flood rate (median)",
            sorted(rates)[len(rates) // 2],
            "frames/s",
            note="raw socket, one process",
        )
    )
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--channel", default="vcan0")
    parser.add_argument("--n", type=int, default=2000)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    lines = [HEADER, ["---"] * len(HEADER), *(r.cells() for r in run(args.channel, args.n, args.rounds))]
    for cells in lines:
        print("| " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
