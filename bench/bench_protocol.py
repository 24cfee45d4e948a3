"""CAN protocol: codec cost per control cycle (fast vs cantools, same run), bus load, quantization cost.

Bus load uses the worst-case length of a classic CAN frame with an 11-bit id and s data bytes,
bit stuffing included (Davis, Burns, Bril, Lukkien, "Controller Area Network (CAN) schedulability
analysis: Refuted, revisited and revised", Real-Time Systems 35(3), 2007, section 3):
C(s) = 34 + 8 s + 13 + floor((34 + 8 s - 1) / 4) bits, 3-bit interframe space included
(135 bits for 8 bytes, 95 bits for 4 bytes).

The ODrive CAN Simple comparison sends one frame per axis: Set_Input_Torque (cmd 0x00E, 4 bytes:
float32 torque) and Get_Encoder_Estimates (cmd 0x009, 8 bytes: float32 position, float32
velocity), i.e. 4 frames per control cycle for two wheels (odrive-cansimple DBC; the
odrive-messages crate's messages.rs lists the same payloads).
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable

from bench.common import Row, median_per_call_s
from can_protocol import (
    CanProtocol,
    ControllerHeartbeat,
    DriveStatus,
    EncoderFeedback,
    PoseMeasurement,
    TorqueCommand,
    load_database,
    quantize,
)
from can_protocol.e2e import crc8_register, p01_seed

CONTROL_RATE_HZ = 1000.0
POSE_RATE_HZ = 100.0
HEARTBEAT_RATE_HZ = 10.0
BITRATES = (1_000_000, 500_000)
TARGET_LOAD = 0.30
TARGET_SPEEDUP = 10.0  # issue 4: "struct-based packing with a table-driven CRC is about ten times cheaper"
CALLS = 5_000
PAIRS = 9
CYCLE = (TorqueCommand(12.3456, -7.25), EncoderFeedback(116.6667, 16.6667), PoseMeasurement(12.345, -3.21, 2.5))
QUANTIZATION_PRESETS = ("paper-circle", "slow-circle")


def frame_bits_worst_case(data_bytes: int) -> int:
    """Worst-case bits on the wire of a standard (11-bit id) data frame, stuffing and IFS included."""
    return 34 + 8 * data_bytes + 13 + (34 + 8 * data_bytes - 1) // 4


def _codec_rows() -> list[Row]:
    proto = CanProtocol()
    db = load_database()
    codecs = [proto.codec(type(m)) for m in CYCLE]
    values = [tuple(getattr(m, f) for f in c.fields) for m, c in zip(CYCLE, codecs)]
    payloads = [c.encode(v, 3) for c, v in zip(codecs, values)]
    dbc = [db.get_message_by_name(c.name) for c in codecs]
    signal_dicts = [dict(zip(c.fields, v)) for c, v in zip(codecs, values)]
    seeds = [p01_seed(c.data_id) for c in codecs]

    def fast_encode() -> None:
        for codec, v in zip(codecs, values):
            codec.encode(v, 3)

    def fast_decode() -> None:
        for codec, payload in zip(codecs, payloads):
            codec.decode_checked(payload)  # E2E CRC check, then the values

    def cantools_encode() -> None:  # cantools packs the signals; the CRC is the specified table loop
        for message, seed, signals in zip(dbc, seeds, signal_dicts):
            raw = bytearray(message.encode({"crc": 0, "counter": 3, **signals}, strict=True))
            raw[0] = crc8_register(raw[1:], seed)

    def cantools_decode() -> None:
        for message, codec, payload in zip(dbc, codecs, payloads):
            if codec.crc_ok(payload):
                message.decode(payload)

    def fast_cycle() -> None:
        for codec, v, payload in zip(codecs, values, payloads):
            codec.encode(v, 3)
            codec.decode_checked(payload)

    def cantools_cycle() -> None:
        for message, codec, seed, signals, payload in zip(dbc, codecs, seeds, signal_dicts, payloads):
            raw = bytearray(message.encode({"crc": 0, "counter": 3, **signals}, strict=True))
            raw[0] = crc8_register(raw[1:], seed)
            if codec.crc_ok(payload):
                message.decode(payload)

    tx, rx = proto.sender(), proto.receiver()

    def frame_cycle() -> None:
        for msg in CYCLE:
            rx.decode(tx.encode(msg))

    fast_s, cantools_s, speedup = _interleaved(fast_cycle, cantools_cycle)
    _, _, encode_speedup = _interleaved(fast_encode, cantools_encode)
    _, _, decode_speedup = _interleaved(fast_decode, cantools_decode)
    frames_s = median_per_call_s(frame_cycle, CALLS)
    return [
        Row("protocol: encode+decode per cycle, fast codec", fast_s * 1e6, "us", note="torque+encoder+pose, E2E CRC"),
        Row("protocol: encode+decode per cycle, cantools", cantools_s * 1e6, "us", note="strict encode, same CRC"),
        Row(
            "protocol: cantools / fast codec",
            speedup,
            "x",
            f">= {TARGET_SPEEDUP:g}x",
            speedup >= TARGET_SPEEDUP,
            f"same run, median of {PAIRS} interleaved pairs",
        ),
        Row("protocol: of which encode, cantools / fast codec", encode_speedup, "x", note="incl. CRC"),
        Row("protocol: of which decode, cantools / fast codec", decode_speedup, "x", note="incl. CRC check"),
        Row(
            "protocol: sender+receiver per cycle (can.Message)",
            frames_s * 1e6,
            "us",
            note="incl. can.Message construction and E2E state",
        ),
    ]


def _interleaved(fast: Callable[[], None], slow: Callable[[], None]) -> tuple[float, float, float]:
    """(fast [s], slow [s], slow/fast): medians of interleaved pairs, so machine load hits both alike."""
    pairs = [(median_per_call_s(fast, CALLS, repeats=1), median_per_call_s(slow, CALLS // 5, repeats=1)) for _ in range(PAIRS)]
    return (
        statistics.median(f for f, _ in pairs),
        statistics.median(s for _, s in pairs),
        statistics.median(s / f for f, s in pairs),
    )


def _bus_load_rows() -> list[Row]:
    proto = CanProtocol()
    db = load_database()
    bits = {t: frame_bits_worst_case(db.get_message_by_name(t.__name__).length) for t in proto.message_types}
    ours_cycle = bits[TorqueCommand] + bits[EncoderFeedback]
    odrive_cycle = 2 * frame_bits_worst_case(4) + 2 * frame_bits_worst_case(8)
    common_bps = bits[PoseMeasurement] * POSE_RATE_HZ + (bits[DriveStatus] + bits[ControllerHeartbeat]) * HEARTBEAT_RATE_HZ
    ours_bps = ours_cycle * CONTROL_RATE_HZ + common_bps
    odrive_bps = odrive_cycle * CONTROL_RATE_HZ + common_bps
    rows = [
        Row("protocol: control bits per cycle, this DBC", ours_cycle, "bit", note="torque + encoder, 2 x 8 bytes"),
        Row(
            "protocol: control bits per cycle, ODrive CAN Simple",
            odrive_cycle,
            "bit",
            note="2 x torque (4 B) + 2 x encoder (8 B)",
        ),
    ]
    for bitrate in BITRATES:
        for name, bps in (("this DBC", ours_bps), ("ODrive CAN Simple", odrive_bps)):
            target = bitrate == 1_000_000 and name == "this DBC"
            rows.append(
                Row(
                    f"protocol: bus load 1 kHz + pose 100 Hz, {name}, {bitrate // 1000} kbit/s",
                    100.0 * bps / bitrate,
                    "%",
                    f"<= {TARGET_LOAD:.0%}" if target else "",
                    (bps / bitrate <= TARGET_LOAD) if target else None,
                    "worst-case stuffing, heartbeats 10 Hz",
                )
            )
    return rows


def _quantization_rows() -> list[Row]:
    """Tracking metrics of each preset's closed loop, exact and with every signal as the frames carry it.

    ``simulate`` with hooks: the law sees the pose (PoseMeasurement, theta keeping its turns as
    a receiver unwraps it) and the wheel speeds (EncoderFeedback) after quantization, and the
    plant gets the torques of the TorqueCommand frame.
    """
    from controller_service.law import Measurement
    from robot_sim.metrics import tracking_metrics
    from robot_sim.scenario import scenario_preset
    from robot_sim.simulation import simulate

    def measured_over_can(r_m: float, R_m: float) -> Callable[[Measurement], Measurement]:
        def measure(meas: Measurement) -> Measurement:
            pose = quantize(PoseMeasurement(meas.x_m, meas.y_m, meas.theta_rad))
            wheels = quantize(EncoderFeedback((meas.v_mps + R_m * meas.w_radps) / r_m, (meas.v_mps - R_m * meas.w_radps) / r_m))
            return Measurement.from_wheel_speeds(
                pose.x_m, pose.y_m, pose.theta_rad, wheels.wheel_speed_right_radps, wheels.wheel_speed_left_radps, r_m, R_m
            )

        return measure

    def torque_over_can(tau_right_Nm: float, tau_left_Nm: float) -> tuple[float, float]:
        frame = quantize(TorqueCommand(tau_right_Nm, tau_left_Nm))
        return frame.tau_right_Nm, frame.tau_left_Nm

    rows = []
    for preset in QUANTIZATION_PRESETS:
        scenario = scenario_preset(preset)
        measure = measured_over_can(scenario.plant.r_m, scenario.plant.R_m)
        exact = tracking_metrics(simulate(scenario))
        over_can = tracking_metrics(simulate(scenario, measure=measure, actuate=torque_over_can))
        rel_iae = (over_can["iae_posture"] - exact["iae_posture"]) / exact["iae_posture"]
        rows.append(
            Row(
                f"protocol: quantization, {preset}: IAE posture change",
                100.0 * rel_iae,
                "%",
                note=f"IAE {exact['iae_posture']:.6g} unquantized -> {over_can['iae_posture']:.6g}",
            )
        )
        rows.append(
            Row(
                f"protocol: quantization, {preset}: final posture error",
                over_can["final_posture_error"],
                "",
                note=f"unquantized {exact['final_posture_error']:.3g}; settling "
                f"{exact['posture_settling_s']} s -> {over_can['posture_settling_s']} s",
            )
        )
    return rows


def run() -> list[Row]:
    rows = _codec_rows() + _bus_load_rows()
    try:
        rows += _quantization_rows()
    except ImportError as exc:  # the closed loop lives in controller_service
        rows.append(Row("protocol: quantization cost", math.nan, "", note=f"closed loop unavailable: {exc}"))
    return rows
