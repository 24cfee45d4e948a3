"""A run logged by python-can's logger decodes with the `cantools decode` CLI and the shipped DBC."""

from __future__ import annotations

import math
import re
from importlib import resources
from pathlib import Path

import can
import pytest

from can_protocol import CanProtocol, DriveState, DriveStatus, EncoderFeedback, PoseMeasurement, TorqueCommand


def test_cantools_cli_decodes_a_python_can_log(tmp_path: Path, cantools_decode) -> None:
    proto = CanProtocol()
    tx = proto.sender()
    log = tmp_path / "run.log"
    sent = []
    with can.Logger(str(log)) as logger:  # .log = candump -l format (CanutilsLogWriter)
        for k in range(20):
            t = 0.001 * k
            sent.append(TorqueCommand(10.0 * math.sin(k), -3.25 + k))
            logger.on_message_received(tx.encode(sent[-1], timestamp=t))
            logger.on_message_received(tx.encode(EncoderFeedback(116.6667, 16.6667 - k), timestamp=t))
        logger.on_message_received(tx.encode(PoseMeasurement(-12.345, 250.5, 7.0), timestamp=0.02))
        logger.on_message_received(tx.encode(DriveStatus(DriveState.ENABLED, 0x0005), timestamp=0.02))
    dbc = resources.files("can_protocol").joinpath("robot.dbc")
    lines = cantools_decode(log, dbc)
    torque = [_signals(line) for line in lines if "TorqueCommand(" in line]
    assert [t["counter"] for t in torque] == [k % 15 for k in range(20)]
    for decoded, command in zip(torque, sent, strict=True):
        assert decoded["tau_right_Nm"] == pytest.approx(command.tau_right_Nm, abs=5e-5)
        assert decoded["tau_left_Nm"] == pytest.approx(command.tau_left_Nm, abs=5e-5)
    encoder = [_signals(line) for line in lines if "EncoderFeedback(" in line]
    assert [e["wheel_speed_left_radps"] for e in encoder] == pytest.approx([16.6667 - k for k in range(20)], abs=5e-5)
    (pose,) = [_signals(line) for line in lines if "PoseMeasurement(" in line]
    assert (pose["x_m"], pose["y_m"]) == pytest.approx((-12.345, 250.5))
    assert pose["theta_rad"] == pytest.approx(7.0 - 2 * math.pi, abs=2e-4)
    (status,) = [line for line in lines if "DriveStatus(" in line]
    assert "state: ENABLED" in status and "fault_flags: 5" in status


def _signals(line: str) -> dict[str, float]:
    body = line[line.index("(", line.index("::")) + 1 : line.rindex(")")]
    return {name: float(value) for name, value in re.findall(r"(\w+): (-?[\d.e+-]+)", body)}
