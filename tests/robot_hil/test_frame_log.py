"""The frame log writer: candump -L lines that python-can and `cantools decode` read back."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import can
import pytest

from can_protocol import CanProtocol, EncoderFeedback, TorqueCommand
from robot_hil.frame_log import CandumpWriter, FrameRecorder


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


@pytest.mark.parametrize("batch_frames", [1, 7, 256])
def test_the_same_lines_as_python_cans_writer(tmp_path: Path, batch_frames: int) -> None:
    sent = frames()
    ours = CandumpWriter(tmp_path / "ours.log", channel="vcan0", batch_frames=batch_frames)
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


def test_a_message_the_sender_reuses_is_logged_as_it_was_when_logged(tmp_path: Path) -> None:
    writer = CandumpWriter(tmp_path / "frames.log")
    msg = can.Message(timestamp=1.0, arbitration_id=0x101, is_extended_id=False, data=b"\x01\x02")
    writer(msg)
    msg.timestamp, msg.data[0] = 2.0, 0xFF  # the same object, sent again with other contents
    writer(msg)
    writer.stop()
    assert [(m.timestamp, bytes(m.data)) for m in can.LogReader(str(tmp_path / "frames.log"))] == [
        (1.0, b"\x01\x02"),
        (2.0, b"\xff\x02"),
    ]


def test_a_batch_that_fails_to_write_is_raised_by_the_next_frame(tmp_path: Path) -> None:
    recorder = FrameRecorder(tmp_path / "frames.log", CanProtocol())
    sent = frames()[:30]
    for msg in sent[:10]:
        recorder(msg)
    writer = recorder._writer

    def full_disk(text: str) -> int:
        raise OSError(28, "No space left on device")

    write, writer._write = writer._write, full_disk
    recorder.flush_pending()  # while the plant steps: never raises
    writer._write = write
    with pytest.raises(OSError, match="No space left"):
        recorder(sent[10])
    for msg in sent[11:]:
        recorder(msg)
    recorder.stop()
    assert len(list(can.LogReader(str(tmp_path / "frames.log")))) == 19  # the failed batch and its frame are lost
    assert sum(recorder.by_type.values()) == 29  # counted: every frame that reached the log's writer


def test_a_failure_still_pending_at_stop_is_raised_there(tmp_path: Path) -> None:
    writer = CandumpWriter(tmp_path / "frames.log")
    writer(frames()[0])

    def full_disk(text: str) -> int:
        raise OSError(28, "No space left on device")

    writer._write = full_disk
    writer.flush_pending()
    with pytest.raises(OSError, match="No space left"):
        writer.stop()
