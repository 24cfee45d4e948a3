"""The frame log writer: candump -L lines that python-can and `cantools decode` read back."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import can

from can_protocol import CanProtocol, EncoderFeedback, TorqueCommand
from robot_hil.frame_log import CandumpWriter


def frames() -> list[can.Message]:
    tx = CanProtocol().sender()
    out = []
    for k in range(30):
        t = 1_797_000_000.0 + 0.001 * k
        msg = tx.encode(TorqueCommand(0.01 * k, -0.02 * k) if k % 2 else EncoderFeedback(10.0 + k, 9.0 - k), timestamp=t)
        msg.is_rx = bool(k % 3)
        out.append(msg)
    out.append(can.Message(timestamp=out[-1].timestamp, arbitration_id=0x1ABCDEF0, is_extended_id=True, data=b"\x01\x02"))
    out.append(can.Message(timestamp=out[-1].timestamp, is_error_frame=True, data=bytes(8)))
    out.append(can.Message(timestamp=out[-1].timestamp, arbitration_id=0x123, is_extended_id=False, is_remote_frame=True, dlc=2))
    return out


def test_python_can_reads_back_every_frame(tmp_path: Path) -> None:
    sent = frames()
    writer = CandumpWriter(tmp_path / "frames.log", channel="vcan0")
    for msg in sent:
        writer(msg)
    writer.stop()
    back = list(can.LogReader(str(tmp_path / "frames.log")))
    assert len(back) == len(sent)
    for a, b in zip(sent, back, strict=True):
        assert (b.arbitration_id, b.is_extended_id, b.is_error_frame, b.is_remote_frame) == (
            a.arbitration_id,
            a.is_extended_id,
            a.is_error_frame,
            a.is_remote_frame,
        )
        assert abs(b.timestamp - a.timestamp) < 1e-6
        if not (a.is_error_frame or a.is_remote_frame):
            assert (bytes(b.data), b.is_rx, b.channel) == (bytes(a.data), a.is_rx, "vcan0")


def test_the_same_lines_as_python_cans_writer(tmp_path: Path) -> None:
    sent = frames()
    ours = CandumpWriter(tmp_path / "ours.log", channel="vcan0")
    with can.Logger(str(tmp_path / "theirs.log")) as theirs:
        for msg in sent:
            ours(msg)
            theirs.on_message_received(msg)
    ours.stop()
    assert (tmp_path / "ours.log").read_text() == (tmp_path / "theirs.log").read_text()


def test_cantools_decode_reads_it(tmp_path: Path, cantools_decode) -> None:
    writer = CandumpWriter(tmp_path / "frames.log")
    for msg in frames()[:30]:
        writer(msg)
    writer.stop()
    dbc = resources.files("can_protocol").joinpath("robot.dbc")
    lines = cantools_decode(tmp_path / "frames.log", dbc)
    assert sum("TorqueCommand(" in line for line in lines) == 15
    assert sum("EncoderFeedback(" in line for line in lines) == 15
