"""Drive profiles: bus load per profile (worst-case stuffing) and the service's feedback-to-torque
latency per profile against a bare echo, same run.

* Bus load: the frames of a lockstep HIL run of each profile on the virtual bus (the plant FMU
  behind the emulated drives), counted from its frame log, 1 s of simulated time after a 0.2 s
  bring-up, each frame at its worst-case length (``bench_protocol.frame_bits_worst_case``), over
  1 Mbit/s. The localization unit's pose frames are left out (the same for every profile, and
  at its own rate on a robot); everything the controller and the drives send is in, heartbeats and
  CiA 402's SYNC and master heartbeat included. At 1 kHz and at the rates an ODrive can stream
  its estimates at in practice (the default 10 ms, and 2 ms / 4 ms).
* Latency: a scripted drive of each profile (the HIL's emulated pair, no FMU) sends each feedback
  set and times from its set-completing frame sent to the last torque frame of the answer
  received; the responder is either the service's ``ControlLoop.run`` or a bare python-can echo
  answering that frame with pre-built frames of the same count (1 native, 2 odrive, 2 cia402),
  alternating rounds, same process, same virtual bus.
"""

from __future__ import annotations

import itertools
import logging
import math
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from tempfile import TemporaryDirectory

import can

from bench.bench_protocol import frame_bits_worst_case
from bench.common import Row, percentile
from can_protocol import CanProtocol, ControllerHeartbeat, PoseMeasurement
from controller_service.service.config import ServiceConfig
from controller_service.service.loop import ControlLoop
from robot_hil.config import RigConfig, service_config_dict
from robot_hil.drive_options import default_drive_config
from robot_hil.emulated_drives import DRIVE_PROFILES, EmulatedPair, make_emulated_pair
from robot_hil.frame_log import FRAME_LOG
from robot_hil.in_process import run_in_process
from robot_sim.scenario import scenario_preset

REPO = Path(__file__).resolve().parents[1]
FMU = REPO / "build" / "RobotPlant.fmu"
BITRATE = 1_000_000
RATES_HZ = (1000, 500, 250, 100)
SIM_S, SKIP_S = 1.2, 0.2
CYCLES, WARMUP, ROUNDS = 1000, 100, 3
TRIGGER = {"native": 0, "odrive": 1, "cia402": 2}
"""Index, in the emulated pair's feedback frames, of the frame that completes a set."""


def _bus_load(profile: str, rate_hz: int) -> tuple[float, float, float]:
    """(bus load [%] at BITRATE, frames per control period, load without CiA 402's TPDO2 [%]) of one
    lockstep run of ``profile`` (the last: what ``position_pdo = false`` leaves, from the same frames)."""
    scenario = replace(scenario_preset("slow-circle"), duration_s=SIM_S, control_period_s=1.0 / rate_hz)
    cfg = RigConfig(scenario, FMU, default_drive_config(scenario), drive_profile=profile)
    pose_id = CanProtocol().frame_id(PoseMeasurement)
    with TemporaryDirectory() as out:
        run_in_process(cfg, Path(out))
        frames = [m for m in can.LogReader(str(Path(out) / FRAME_LOG)) if m.arbitration_id != pose_id]
    # Simulated time: in lockstep the frames' wall timestamps mean nothing; count by cycles instead.
    n_cycles = round(SIM_S * rate_hz)
    skip = round(SKIP_S * rate_hz)
    cycle_of = _cycle_index(frames, profile)
    kept = [m for m, k in zip(frames, cycle_of) if k >= skip]
    seconds = (n_cycles - skip) / rate_hz
    bits = sum(frame_bits_worst_case(len(m.data)) for m in kept)
    tpdo2 = sum(frame_bits_worst_case(len(m.data)) for m in kept if profile == "cia402" and 0x281 <= m.arbitration_id <= 0x2FF)
    return 100.0 * bits / seconds / BITRATE, len(kept) / (n_cycles - skip), 100.0 * (bits - tpdo2) / seconds / BITRATE


def _cycle_index(frames: list[can.Message], profile: str) -> list[int]:
    """The control cycle of each frame: the count of the profile's cycle-opening frames so far."""
    opener = {"native": 0x101, "odrive": 0x009, "cia402": 0x080}[profile]
    k, out = -1, []
    for m in frames:
        k += m.arbitration_id == opener
        out.append(k)
    return out


class _ScriptedDrive:
    """The emulated pair of ``profile`` (no FMU) on a bus of its own, answered by one responder at a time."""

    def __init__(self, profile: str, torque_ids: set[int]) -> None:
        self.profile, self.torque_ids = profile, torque_ids
        channel = f"bench-drives-{uuid.uuid4().hex}"
        self.side, self.bus = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
        config = default_drive_config(replace(scenario_preset("slow-circle"), control_period_s=1e-3), cmd_timeout_s=10.0)
        self.pair: EmulatedPair = make_emulated_pair(profile, config)
        self.pair.attach(self.bus)
        self.pose = CanProtocol().sender()
        self.heartbeat_id = CanProtocol().frame_id(ControllerHeartbeat)
        self.k = 0

    def close(self) -> None:
        self.side.shutdown()
        self.bus.shutdown()

    def segment(self, responder: Callable[[can.BusABC, threading.Event], None], bring_up: bool) -> list[float]:
        """CYCLES sets against ``responder`` (after its bring-up: until its first heartbeat); times [s]."""
        stop = threading.Event()
        thread = threading.Thread(target=responder, args=(self.side, stop), daemon=True)
        thread.start()
        pair, bus = self.pair, self.bus
        try:
            while bring_up:
                msg = bus.recv(10.0)
                if msg is None:
                    raise RuntimeError(f"{self.profile}: no controller heartbeat")
                pair.handle(msg, 0.0)
                bring_up = msg.arbitration_id != self.heartbeat_id
            for _, frame in pair.status(pair.applied(0.0), True, True, 0.0):
                bus.send(frame)
            while (msg := bus.recv(0.0)) is not None:  # heartbeats are fine; a torque frame would be taken for an answer
                if msg.arbitration_id in self.torque_ids:
                    raise RuntimeError(f"{self.profile}: a torque frame {msg.arbitration_id:#05x} before the first set")
                pair.handle(msg, 0.0)
            samples = []
            for _ in range(CYCLES + WARMUP):
                t = self.k * 1e-3
                self.k += 1
                pose = PoseMeasurement(0.1 + 0.5 * math.sin(0.5 * t), 0.4 - 0.5 * math.cos(0.5 * t), 0.1 + 0.5 * t)
                bus.send(self.pose.encode(pose))
                t0 = 0.0
                for i, (_, frame) in enumerate(pair.feedback(3.4 + 0.01 * math.sin(t), 3.3, 3.4 * t, 3.3 * t)):
                    bus.send(frame)
                    if i == TRIGGER[self.profile]:
                        t0 = time.perf_counter()
                answered = 0
                while answered < len(self.torque_ids):
                    msg = bus.recv(2.0)
                    if msg is None:
                        raise RuntimeError(f"{self.profile}: no answer to feedback set {self.k}")
                    pair.handle(msg, t)
                    answered += msg.arbitration_id in self.torque_ids
                samples.append(time.perf_counter() - t0)
                for _, frame in pair.status(pair.applied(t), False, False, t):
                    bus.send(frame)
            return samples[WARMUP:]
        finally:
            stop.set()
            thread.join()
            # After the responder ended: what it sent on its way out (the service's shutdown sends its
            # zero torque) would otherwise be taken by the next segment for answers to its first sets.
            for side in (self.bus, self.side):
                while side.recv(0.0) is not None:
                    pass


def _service_config(profile: str) -> ServiceConfig:
    scenario = replace(scenario_preset("slow-circle"), control_period_s=1e-3)
    doc = service_config_dict(RigConfig(scenario, FMU, default_drive_config(scenario), drive_profile=profile))
    doc["safety"] = {"feedback_timeout_s": 1.0}
    doc["control"]["check_period"] = False
    if profile == "cia402":
        doc["drive"]["cia402"].update(
            sync="external", master_heartbeat_period_s=0.01, consumer_time_s=5.0, heartbeat_timeout_s=10.0
        )
    if profile == "odrive":
        doc["drive"]["odrive"].update(heartbeat_timeout_s=10.0, max_pair_skew_s=1.0)
    return ServiceConfig.from_dict(doc)


def _latency_rows(profile: str, logger: logging.Logger) -> list[Row]:
    config = _service_config(profile)
    ids = {"native": {0x100}, "odrive": {0x00E, 0x02E}, "cia402": {0x201, 0x202}}[profile]
    trigger_id = {"native": 0x101, "odrive": 0x029, "cia402": 0x182}[profile]
    replies = [
        can.Message(arbitration_id=i, is_extended_id=False, data=bytes(8 if profile == "native" else 4)) for i in sorted(ids)
    ]

    def echo(bus: can.BusABC, stop: threading.Event) -> None:
        while not stop.is_set():
            msg = bus.recv(0.1)
            if msg is not None and msg.arbitration_id == trigger_id:
                for reply in replies:
                    bus.send(reply)

    def service(bus: can.BusABC, stop: threading.Event) -> None:
        ControlLoop.from_config(config, bus, logger=logger).run(stop)

    echo_s: list[float] = []
    service_s: list[float] = []
    drive = _ScriptedDrive(profile, ids)
    try:
        for _ in range(ROUNDS):  # the service first: its bring-up brings the emulated drives up
            service_s += drive.segment(service, bring_up=True)
            echo_s += drive.segment(echo, bring_up=False)
    finally:
        drive.close()
    e50, s50 = percentile(echo_s, 50) * 1e6, percentile(service_s, 50) * 1e6
    e99, s99 = percentile(echo_s, 99) * 1e6, percentile(service_s, 99) * 1e6
    note = f"virtual bus, {ROUNDS}x{CYCLES} sets, set-completing frame -> last torque frame, same run"
    return [
        Row(f"drives {profile}: echo feedback-to-torque p50", e50, "us", note="bare recv -> send of the same frames"),
        Row(f"drives {profile}: service feedback-to-torque p50", s50, "us", note=note),
        Row(f"drives {profile}: service p50 / echo p50", s50 / e50, "x"),
        Row(f"drives {profile}: service p99 / echo p99", s99 / e99, "x", note=f"p99 {s99:.0f} us vs {e99:.0f} us"),
    ]


def run() -> list[Row]:
    rows = []
    for profile, rate in itertools.product(DRIVE_PROFILES, RATES_HZ):
        load, per_cycle, without_position = _bus_load(profile, rate)
        target = "<= 50 %" if rate == 1000 else ""
        rows.append(
            Row(
                f"drives {profile}: bus load at {rate} Hz, 1 Mbit/s",
                load,
                "%",
                target,
                load <= 50.0 if target else None,
                f"worst-case stuffing, {per_cycle:.2f} frames/cycle, no pose frames",
            )
        )
        if profile == "cia402":
            rows.append(
                Row(
                    f"drives cia402 without TPDO2 (position_pdo = false): bus load at {rate} Hz",
                    without_position,
                    "%",
                    target,
                    without_position <= 50.0 if target else None,
                    "same run, the position PDOs left out",
                )
            )
    quiet = logging.Logger("bench.drives")
    quiet.disabled = True
    for profile in DRIVE_PROFILES:
        rows += _latency_rows(profile, quiet)
    return rows
