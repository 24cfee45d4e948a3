"""Service latency: feedback set sent -> its torque frame back, on python-can's virtual bus.

Target: the service's added latency per feedback set (its round trip minus the bare echo's, same
run, same bus) is at most 0.25 (p50) and 1.0 (p99) of one 8-byte frame's worst-case wire time at
1 Mbit/s (135 us): what the service costs, against the physical limit of the bus.

Two responders answer the same scripted drive in the same process and run: a bare python-can
echo (receive the pose and encoder frames, send a pre-built torque frame) and the controller
service's ``ControlLoop.run`` (decode + E2E check, odometry, one law update, encode, send).
The drive measures each round trip from sending the encoder frame to receiving the torque
frame; both responders pay the same two virtual-bus hops, so the ratio is the service's cost
over the bare receive-then-send. Rounds alternate echo and service to share machine noise.
The service's own loop time (encoder frame in ``handle`` -> torque frame sent) is reported too.
"""

from __future__ import annotations

import logging
import math
import statistics
import threading
import time
import uuid
from collections.abc import Callable

import can

from bench.common import NullBus, Row, percentile
from can_protocol import CanProtocol, EncoderFeedback, PoseMeasurement, TorqueCommand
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


def _drive(bus: can.BusABC, cycles: int) -> list[float]:
    """Publish pose + encoder frames, wait for each answer; round-trip times [s] after warm-up."""
    sender = CanProtocol().sender()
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
            if msg.arbitration_id == 0x100:
                break
        if k >= WARMUP:
            samples.append(time.perf_counter() - t0)
    return samples


def _echo(bus: can.BusABC, stop: threading.Event) -> None:
    """The bare baseline: receive, and answer every encoder frame with a fixed torque frame."""
    reply = CanProtocol().sender().encode(TorqueCommand(0.0, 0.0))
    while not stop.is_set():
        msg = bus.recv(0.1)
        if msg is not None and msg.arbitration_id == 0x101:
            bus.send(reply)


def _round(responder: Callable[[can.BusABC, threading.Event], None]) -> list[float]:
    channel = f"bench-service-{uuid.uuid4().hex}"
    side, drive = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()
    thread = threading.Thread(target=responder, args=(side, stop))
    thread.start()
    try:
        return _drive(drive, CYCLES)
    finally:
        stop.set()
        thread.join()
        side.shutdown()
        drive.shutdown()


def _feedback_frames(n: int) -> list[tuple[can.Message, can.Message]]:
    sender = CanProtocol().sender()
    frames = []
    for k in range(n):
        t = k * 1e-3
        pose = PoseMeasurement(0.5 * math.sin(0.5 * t), 1.0 - 0.5 * math.cos(0.5 * t), 0.5 * t)
        frames.append((sender.encode(pose), sender.encode(EncoderFeedback(3.4 + 0.01 * math.sin(t), 3.3))))
    return frames


def _split_us(config: ServiceConfig, logger: logging.Logger) -> tuple[float, float, float, float]:
    """Median per-set cost [us] in one thread: whole ``handle``, protocol codec, law + reference, pose estimator."""
    n = CYCLES

    def handle() -> float:
        with NullBus() as bus:
            loop = ControlLoop.from_config(config, bus, logger=logger)
            frames = _feedback_frames(n)
            t0 = time.perf_counter()
            for pose, encoder in frames:
                loop.handle(pose)
                loop.handle(encoder)
            return (time.perf_counter() - t0) / n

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


def run() -> list[Row]:
    config = ServiceConfig.from_dict(
        {
            "control": {"check_period": False, "reference": "slow-circle"},
            "safety": {"feedback_timeout_s": 1.0},
            "logging": {"status_interval_s": 0},
        }
    )
    loop_times: list[float] = []

    quiet = logging.getLogger("bench.service")
    quiet.addHandler(logging.NullHandler())
    quiet.propagate = False
    handle_us, codec_us, law_us, odometry_us = _split_us(config, quiet)

    def service(bus: can.BusABC, stop: threading.Event) -> None:
        loop = ControlLoop.from_config(config, bus, logger=quiet)
        loop.run(stop)
        loop_times.extend(list(loop.loop_times.samples)[WARMUP:])

    echo_s: list[float] = []
    service_s: list[float] = []
    for _ in range(ROUNDS):
        echo_s += _round(_echo)
        service_s += _round(service)
    echo50, echo99 = percentile(echo_s, 50) * 1e6, percentile(echo_s, 99) * 1e6
    svc50, svc99 = percentile(service_s, 50) * 1e6, percentile(service_s, 99) * 1e6
    note = f"virtual bus, {ROUNDS}x{CYCLES} cycles, round trip seen by the drive"
    return [
        Row("service: echo round trip p50", echo50, "us", note="bare python-can recv -> send"),
        Row("service: echo round trip p99", echo99, "us"),
        Row("service: round trip p50", svc50, "us", note=note),
        Row("service: round trip p99", svc99, "us"),
        Row("service: p50 over echo p50", svc50 / echo50, "x", note="same run, same bus"),
        Row("service: p99 over echo p99", svc99 / echo99, "x", note="same run, same bus"),
        Row(
            "service: added latency p50 / one 8-byte frame at 1 Mbit/s",
            (svc50 - echo50) / FRAME_US,
            "",
            f"<= {ADDED_P50_TARGET:g}",
            (svc50 - echo50) / FRAME_US <= ADDED_P50_TARGET,
            f"(round trip p50 - echo p50) = {svc50 - echo50:.1f} us over {FRAME_US:g} us (worst-case wire time)",
        ),
        Row(
            "service: added latency p99 / one 8-byte frame at 1 Mbit/s",
            (svc99 - echo99) / FRAME_US,
            "",
            f"<= {ADDED_P99_TARGET:g}",
            (svc99 - echo99) / FRAME_US <= ADDED_P99_TARGET,
            f"(round trip p99 - echo p99) = {svc99 - echo99:.1f} us over {FRAME_US:g} us",
        ),
        Row("service: loop time p50", percentile(loop_times, 50) * 1e6, "us", note="encoder frame in -> torque frame sent"),
        Row("service: loop time p99", percentile(loop_times, 99) * 1e6, "us"),
        Row("service: handle() per feedback set, one thread", handle_us, "us", note="pose + encoder frame, no bus"),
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
