"""CAN bus load of a run: the share of the bus's bit time its frames take, worst case and without stuffing.

A classic CAN data frame with an 11-bit id and ``n`` data bytes is 8 n + 47 bits on the wire,
the 3-bit interframe space included; bit stuffing adds at most floor((34 + 8 n - 1) / 4) bits
(one after every 4 bits of the 34 + 8 n stuffed ones, in the worst pattern). So an 8-byte frame
takes 111 to 135 bit times: 135 us at 1 Mbit/s (Davis, Burns, Bril, Lukkien, "Controller Area
Network (CAN) schedulability analysis", Real-Time Systems 35, 2007, eq. 3).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

from can_protocol import (
    CanProtocol,
    ControllerHeartbeat,
    DriveStatus,
    EncoderFeedback,
    PoseMeasurement,
    TorqueCommand,
)
from controller_service.service.config import ServiceConfig
from robot_hil.config import RigConfig, service_config_dict

BITRATES_BPS = (1_000_000, 500_000)


def frame_bits(n_bytes: int, worst_case_stuffing: bool = True) -> int:
    """Bits on the wire of a classic 11-bit-id data frame of ``n_bytes``, interframe space included."""
    if not 0 <= n_bytes <= 8:
        raise ValueError(f"n_bytes = {n_bytes!r} is out of range (allowed: 0..8)")
    stuff = (34 + 8 * n_bytes - 1) // 4 if worst_case_stuffing else 0
    return 8 * n_bytes + 47 + stuff


def configured_rates_hz(cfg: RigConfig) -> dict[str, float]:
    """Frames per second of each message type at ``cfg``'s settings (drive, generated service config)."""
    T = cfg.scenario.control_period_s
    d = cfg.drive
    heartbeat_s = ServiceConfig.from_dict(service_config_dict(cfg)).control.heartbeat_period_s
    return {
        EncoderFeedback.__name__: 1.0 / T,
        TorqueCommand.__name__: 1.0 / T,
        PoseMeasurement.__name__: 1.0 / (d.pose_every_n_cycles * T),
        DriveStatus.__name__: 1.0 / (max(1, round(d.status_period_s / T)) * T),
        ControllerHeartbeat.__name__: 1.0 / heartbeat_s,
    }


@functools.cache
def _lengths() -> dict[str, int]:
    """Data bytes of each message type (the DBC)."""
    protocol = CanProtocol()
    return {t.__name__: protocol.codec(t).length for t in protocol.message_types}


def load(frames_per_s: Mapping[str, float], bitrate_bps: float, worst_case_stuffing: bool = True) -> float:
    """Bus load (0..1, can exceed 1: the bus cannot carry it) of these protocol frames per second
    (other names, e.g. error frames, are not counted)."""
    lengths = _lengths()
    bits = sum(rate * frame_bits(lengths[name], worst_case_stuffing) for name, rate in frames_per_s.items() if name in lengths)
    return bits / bitrate_bps


def bus_load_report(cfg: RigConfig, frames_by_type: Mapping[str, int], simulated_s: float) -> dict[str, Any]:
    """The bus load at each of BITRATES_BPS: of the configured rates (worst case), and of the frames
    that were on the bus over the simulated time (worst case, and without stuffing as the floor)."""
    rates = configured_rates_hz(cfg)
    seen = {name: n / simulated_s for name, n in frames_by_type.items()} if simulated_s > 0 else {}
    return {
        str(bps): {
            "configured_worst_case": load(rates, bps),
            "frames_worst_case": load(seen, bps),
            "frames_no_stuffing": load(seen, bps, worst_case_stuffing=False),
        }
        for bps in BITRATES_BPS
    }
