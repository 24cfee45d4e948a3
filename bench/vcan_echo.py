"""Bare python-can socketcan echo round trip on a vcan bus: the baseline for the HIL's per-cycle cost.

One round trip: bus A sends a frame, bus B receives it and sends it back, A receives the echo (two sends and
two receives, as in one control cycle: feedback out, torque back). ``--mode thread`` runs the echoing side B in
a second thread of this process, ``--mode inline`` does all four steps in one thread (no wake-up cost).

Needs a vcan0: run it where the HIL numbers are taken, e.g. in the same VM as the vcan suite::

    tools/vcan-exec.sh .venv/bin/python -m bench.vcan_echo --n 2000

Not a ``bench_*`` module on purpose: ``python -m bench`` runs on hosts without CAN.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import threading
import time
from typing import Literal

import can

from bench.__main__ import HEADER
from bench.common import Row, percentile

Mode = Literal["inline", "thread"]
RECV_TIMEOUT_S = 5.0
PING_ID, PONG_ID = 0x0E0, 0x0E1


def _recv(bus: can.BusABC) -> can.Message:
    msg = bus.recv(RECV_TIMEOUT_S)
    if msg is None:
        raise TimeoutError(f"no frame on {bus.channel_info} within {RECV_TIMEOUT_S} s")
    return msg


def echo_round_trips_s(channel: str = "vcan0", n: int = 2000, mode: Mode = "thread", warmup: int = 50) -> list[float]:
    """``n`` round-trip times in seconds (after ``warmup`` unrecorded ones) between two socketcan buses."""
    if n < 1:
        raise ValueError(f"n={n} must be at least 1")
    a = can.Bus(interface="socketcan", channel=channel, can_filters=[{"can_id": PONG_ID, "can_mask": 0x7FF, "extended": False}])
    b = can.Bus(interface="socketcan", channel=channel, can_filters=[{"can_id": PING_ID, "can_mask": 0x7FF, "extended": False}])
    total = warmup + n

    def echo(count: int) -> None:
        for _ in range(count):
            ping = _recv(b)
            b.send(can.Message(arbitration_id=PONG_ID, data=ping.data, is_extended_id=False))

    echoer = threading.Thread(target=echo, args=(total,), daemon=True) if mode == "thread" else None
    samples: list[float] = []
    try:
        if echoer is not None:
            echoer.start()
        for i in range(total):
            ping = can.Message(arbitration_id=PING_ID, data=i.to_bytes(4, "little") + bytes(4), is_extended_id=False)
            t0 = time.perf_counter()
            a.send(ping)
            if echoer is None:
                echo(1)
            pong = _recv(a)
            t1 = time.perf_counter()
            if pong.data != ping.data:
                raise RuntimeError(f"echo {i} came back as {pong.data.hex()}, sent {ping.data.hex()}")
            if i >= warmup:
                samples.append(t1 - t0)
        if echoer is not None:
            echoer.join(RECV_TIMEOUT_S)
    finally:
        a.shutdown()
        b.shutdown()
    return samples


def rows(channel: str, n: int) -> list[Row]:
    """Median and p99 of the echo round trip in both modes, as bench rows (a baseline: no target)."""
    out = []
    for mode in ("inline", "thread"):
        samples = echo_round_trips_s(channel, n, mode)
        note = f"n={n}, p99 {percentile(samples, 99) * 1e3:.3g} ms, {channel}"
        out.append(Row(f"vcan echo round trip ({mode})", statistics.median(samples) * 1e3, "ms", note=note))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--channel", default="vcan0")
    parser.add_argument("--n", type=int, default=2000, help="recorded round trips per mode (default 2000)")
    args = parser.parse_args(argv)
    for cells in (HEADER, ["---"] * len(HEADER), *(r.cells() for r in rows(args.channel, args.n))):
        print("| " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
