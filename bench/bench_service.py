"""Service latency: feedback set sent -> its torque frame back.

Target: the service's added latency per feedback set (its round trip minus the bare echo's, same
run, same bus) is at most 0.25 (p50) and 1.0 (p99) of one 8-byte frame's worst-case wire time at
1 Mbit/s (135 us): what the service costs, against the physical limit of the bus.

Two responders answer the same scripted drive: a bare python-can echo (receive the pose and
encoder frames, send a pre-built torque frame) and the controller service's ``ControlLoop.run``
(decode + E2E check, odometry, one law update, encode, send). The drive measures each round trip
from sending the encoder frame to receiving the torque frame; both responders pay the same bus
hops, so the difference is the service's cost over the bare receive-then-send. Rounds alternate
echo and service to share machine noise. Two arrangements:

* **own process** (the target): the responder in a process of its own
  (``bench.service_responder``), as the service runs on a robot, over python-can's
  ``udp_multicast`` (kernel sockets between processes; this host has no SocketCAN);
* **one process**: the responder in a thread beside the drive, on python-can's virtual bus: the
  two share one interpreter lock, so every hand-off also waits for the other thread to let go of it.

The service's own loop time (encoder frame in ``handle`` -> torque frame sent, one process) is
reported too, and its cost per set in one thread without a bus, split by part.
"""

from __future__ import annotations

import json
import logging
import math
import socket
import statistics
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path

import can

from bench.common import NullBus, Row, percentile
from bench.service_responder import SERVICE_CONFIG, Responder, echo, open_bus, quiet_logger
from can_protocol import CanProtocol, EncoderFeedback, PoseMeasurement, TorqueCommand
from can_protocol.protocol import FrameSender
from controller_service.law import make_controller, make_reference
from controller_service.law.types import Measurement
from controller_service.service.config import ServiceConfig
from controller_service.service.loop import ControlLoop
from controller_service.service.odometry import Pose, PoseEstimator
from robot_hil.bus_load import frame_bits

FRAME_US = frame_bits(8) / 1.0  # bits at 1 Mbit/s = microseconds: 135 us
"""One 8-byte frame's worst-case wire time at 1 Mbit/s [us]: the physical floor of a CAN round trip's hop."""
ADDED_P50_TARGET = 0.25
ADDED_P99_TARGET = 1.0
CYCLES = 2000
ROUNDS = 3
WARMUP = 200
REPO = Path(__file__).resolve().parents[1]
TORQUE_ID = CanProtocol().frame_id(TorqueCommand)
START_TIMEOUT_S = 30.0
QUIET_S = 0.2
"""After the start-up probe: the responder has answered every probe once it stays quiet this long [s]."""


def _drive(bus: can.BusABC, cycles: int, sender: FrameSender | None = None) -> list[float]:
    """Publish pose + encoder frames, wait for each answer; round-trip times [s] after warm-up."""
    sender = sender if sender is not None else CanProtocol().sender()
    samples = []
    for k in range(cycles + WARMUP):
        t = k * 1e-3
        bus.send(sender.encode(PoseMeasurement(0.5 * math.sin(0.5 * t), 1.0 - 0.5 * math.cos(0.5 * t), 0.5 * t)))
        encoder = sender.encode(EncoderFeedback(3.4 + 0.01 * math.sin(t), 3.3))
        t0 = time.perf_counter()
        bus.send(encoder)
        while True:
            msg = bus.recv(2.0)
            if msg is None:
                raise RuntimeError(f"no answer to feedback set {k}")
            if msg.arbitration_id == TORQUE_ID:
                break
        if k >= WARMUP:
            samples.append(time.perf_counter() - t0)
    return samples


def _round(responder: Responder) -> list[float]:
    """One round with the responder in a thread of this process, on a private virtual bus."""
    channel = f"bench-service-{uuid.uuid4().hex}"
    side, drive = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
    stop, ready = threading.Event(), threading.Event()
    thread = threading.Thread(target=responder, args=(side, stop, ready.set))
    thread.start()
    try:
        if not ready.wait(START_TIMEOUT_S):
            raise RuntimeError(f"the responder did not start within {START_TIMEOUT_S} s")
        return _drive(drive, CYCLES)
    finally:
        stop.set()
        thread.join()
        side.shutdown()
        drive.shutdown()


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("", 0))
        return int(sock.getsockname()[1])


def _process_round(kind: str) -> list[float]:
    """One round with the responder ``kind`` in a process of its own, on udp_multicast."""
    port = _free_udp_port()
    cmd = [sys.executable, "-m", "bench.service_responder", kind, str(port)]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, text=True)
    bus = open_bus(port, TorqueCommand)
    try:
        assert proc.stdout is not None
        if proc.stdout.readline().strip() != "ready":
            raise RuntimeError(f"{' '.join(cmd)} did not start (exit {proc.wait()})")
        sender = CanProtocol().sender()
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:  # until the responder's socket has joined the group and answers
            bus.send(sender.encode(EncoderFeedback(0.0, 0.0)))
            if bus.recv(0.05) is not None:
                break
            if time.monotonic() > deadline:
                raise RuntimeError(f"{kind} responder on udp port {port}: no answer within {START_TIMEOUT_S} s")
        # Every probe sent is answered once: the answers to those before the first one must not be
        # taken for the answers to the round's first sets (each would be timed one answer early).
        while bus.recv(QUIET_S) is not None:
            pass
        return _drive(bus, CYCLES, sender)
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        bus.shutdown()


def _feedback_frames(n: int) -> list[tuple[can.Message, can.Message]]:
    sender = CanProtocol().sender()
    frames = []
    for k in range(n):
        t = k * 1e-3
        pose = PoseMeasurement(0.5 * math.sin(0.5 * t), 1.0 - 0.5 * math.cos(0.5 * t), 0.5 * t)
        frames.append((sender.encode(pose), sender.encode(EncoderFeedback(3.4 + 0.01 * math.sin(t), 3.3))))
    return frames


def handle_feedback_sets(config: ServiceConfig, logger: logging.Logger, frames: list[tuple[can.Message, can.Message]]) -> float:
    """``ControlLoop.handle`` of every (pose, encoder) pair of ``frames`` on a bus that takes the
    torque frames and hands nothing back; the seconds the handling took. The frames are stamped 1 ms
    apart and the loop's clocks follow them (a frame stamped 0 would be stale on the wall clock:
    refused before the law, which is not what a feedback set costs). Raises RuntimeError unless
    every set reached the law."""
    now = [0.0]
    for pose, encoder in frames:
        pose.timestamp = encoder.timestamp = now[0] = now[0] + 1e-3
    with NullBus() as bus:
        loop = ControlLoop.from_config(config, bus, logger=logger, clock=lambda: now[0], wall_clock=lambda: now[0])
        loop.start()
        loop.poll()
        handle = loop.handle
        t0 = time.perf_counter()
        for pose, encoder in frames:
            now[0] = encoder.timestamp
            handle(pose)
            handle(encoder)
        elapsed_s = time.perf_counter() - t0
    if loop.updates != len(frames):
        raise RuntimeError(f"{loop.updates} of {len(frames)} feedback sets reached the law (stops: {dict(loop.stops)})")
    return elapsed_s


def _split_us(config: ServiceConfig, logger: logging.Logger) -> tuple[float, float, float, float]:
    """Median per-set cost [us] in one thread: whole ``handle``, protocol codec, law + reference, pose estimator."""
    n = CYCLES

    def handle() -> float:
        return handle_feedback_sets(config, logger, _feedback_frames(n)) / n

    def codec() -> float:
        protocol = CanProtocol()
        receiver, sender = protocol.receiver(), protocol.sender()
        frames = _feedback_frames(n)
        t0 = time.perf_counter()
        for pose, encoder in frames:
            receiver.decode(pose)
            receiver.decode(encoder)
            sender.encode(TorqueCommand(1.0, -1.0))
        return (time.perf_counter() - t0) / n

    def law() -> float:
        controller = make_controller(config.controller_kind, config.controller)
        reference = make_reference(config.control.reference, config.control.reference_d_m)
        meas = [Measurement(0.5 * math.sin(0.5e-3 * k), 1.0 - 0.5 * math.cos(0.5e-3 * k), 0.5e-3 * k, 0.5, 0.5) for k in range(n)]
        t0 = time.perf_counter()
        for k, m in enumerate(meas):
            controller.update(reference.sample(k * 1e-3), m, 1e-3)
        return (time.perf_counter() - t0) / n

    def odometry() -> float:
        pose = config.pose
        estimator = PoseEstimator(
            pose.source, pose.max_propagation_s, Pose(pose.initial_axle_x_m, pose.initial_axle_y_m, pose.initial_theta_rad)
        )
        poses = [PoseMeasurement(0.5 * math.sin(0.5e-3 * k), 1.0 - 0.5 * math.cos(0.5e-3 * k), 0.5e-3 * k) for k in range(n)]
        t0 = time.perf_counter()
        for m in poses:
            estimator.on_pose_frame(m)
            estimator.advance(0.5, 0.5, 1e-3, 0.1)
        return (time.perf_counter() - t0) / n

    return tuple(statistics.median(f() for _ in range(5)) * 1e6 for f in (handle, codec, law, odometry))  # type: ignore[return-value]


def _collection_pauses_ms() -> tuple[float, float]:
    """``bench.service_responder.collection_pauses_ms`` in a fresh process."""
    cmd = [sys.executable, "-m", "bench.service_responder", "gc"]
    before, after = json.loads(subprocess.run(cmd, capture_output=True, text=True, check=True, cwd=REPO).stdout)
    return float(before), float(after)


def _latency_rows(arrangement: str, echo_s: list[float], service_s: list[float], note: str, judged: bool) -> list[Row]:
    """Round trips of the echo and the service [us], and the service's added latency in frame times
    (against the targets when ``judged``)."""
    echo50, echo99 = percentile(echo_s, 50) * 1e6, percentile(echo_s, 99) * 1e6
    svc50, svc99 = percentile(service_s, 50) * 1e6, percentile(service_s, 99) * 1e6
    name = f"service ({arrangement})"
    added = []
    for q, svc, ech, target in (("p50", svc50, echo50, ADDED_P50_TARGET), ("p99", svc99, echo99, ADDED_P99_TARGET)):
        ratio = (svc - ech) / FRAME_US
        added.append(
            Row(
                f"{name}: added latency {q} / one 8-byte frame at 1 Mbit/s",
                ratio,
                "",
                f"<= {target:g}" if judged else "",
                ratio <= target if judged else None,
                f"(round trip {q} - echo {q}) = {svc - ech:.1f} us over {FRAME_US:g} us (worst-case wire time)",
            )
        )
    return [
        Row(f"{name}: echo round trip p50", echo50, "us", note=f"bare python-can recv -> send; {note}"),
        Row(f"{name}: echo round trip p99", echo99, "us"),
        Row(f"{name}: round trip p50", svc50, "us", note="round trip seen by the drive, same run, same bus"),
        Row(f"{name}: round trip p99", svc99, "us"),
        Row(f"{name}: round trip p50 over echo p50", svc50 / echo50, "x", note="same run, same bus"),
        Row(f"{name}: round trip p99 over echo p99", svc99 / echo99, "x", note="same run, same bus"),
        *added,
    ]


def run() -> list[Row]:
    config = ServiceConfig.from_dict(SERVICE_CONFIG)
    loop_times: list[float] = []
    quiet = quiet_logger()
    handle_us, codec_us, law_us, odometry_us = _split_us(config, quiet)

    def service(bus: can.BusABC, stop: threading.Event, ready: Callable[[], object]) -> None:
        loop = ControlLoop.from_config(config, bus, logger=quiet)
        loop.run(stop, on_ready=ready)
        loop_times.extend(list(loop.loop_times.samples)[WARMUP:])

    echo_s: list[float] = []
    service_s: list[float] = []
    own_echo_s: list[float] = []
    own_service_s: list[float] = []
    for _ in range(ROUNDS):
        own_echo_s += _process_round("echo")
        own_service_s += _process_round("service")
        echo_s += _round(echo)
        service_s += _round(service)
    before_ms, after_ms = _collection_pauses_ms()
    own = f"udp_multicast, responder in its own process, {ROUNDS}x{CYCLES} cycles"
    one = f"virtual bus, responder in a thread beside the drive, {ROUNDS}x{CYCLES} cycles"
    return [
        *_latency_rows("own process", own_echo_s, own_service_s, own, judged=True),
        *_latency_rows("one process", echo_s, service_s, one, judged=False),
        Row(
            "service: loop time p50",
            percentile(loop_times, 50) * 1e6,
            "us",
            note="one process: encoder frame in -> torque frame sent",
        ),
        Row("service: loop time p99", percentile(loop_times, 99) * 1e6, "us"),
        Row("service: handle() per feedback set, one thread", handle_us, "us", note="pose + encoder frame, no bus"),
        Row(
            "service process: a full cyclic collection, heap as imported",
            before_ms,
            "ms",
            note="the loop built, as `controller-service run`; fresh process, median of 7",
        ),
        Row("service process: a full cyclic collection, after settle_heap", after_ms, "ms", note="same process, gc.freeze"),
        Row("service: of which protocol codec", codec_us, "us", note="2 decodes + 1 encode (can_protocol)"),
        Row("service: of which law update + reference", law_us, "us"),
        Row("service: of which pose estimator", odometry_us, "us", note="pose frame + advance (odometry)"),
        Row(
            "service: of which service glue",
            handle_us - codec_us - law_us - odometry_us,
            "us",
            note="loop code: states, counters, clocks, Measurement",
        ),
    ]
