"""The log of every frame on the bus, in candump format, counted by message type.

``CandumpWriter`` writes the format of ``candump -L`` (python-can's ``.log``, ``CanutilsLogWriter``):
``(timestamp) channel id#data R|T``, which ``can.LogReader``, ``canplayer`` and ``cantools decode``
read. Its common case, a classic data frame, is one preformatted prefix per id and one write
into a 1 MiB buffer, several times cheaper than python-can's writer (``bench/bench_hil.py``
measures both); error, remote and FD frames go through python-can's writer to the same file.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import can
from can.io.canutils import CanutilsLogWriter

from can_protocol import CanProtocol

FRAME_LOG = "frames.log"
"""Its file name in a run's output directory."""
BUFFER_BYTES = 1 << 20


class CandumpWriter(can.Listener):
    """Writes frames to a candump -L log. Timestamps never decrease in the file (a frame older than
    the last written gets the last timestamp, as python-can's writer does)."""

    def __init__(self, path: Path, channel: str = "can0") -> None:
        self.path = Path(path)
        self.channel = channel
        self._file = open(self.path, "w", buffering=BUFFER_BYTES)  # noqa: SIM115 - closed by stop()
        self._write = self._file.write
        self._prefix: dict[tuple[int, bool], str] = {}
        self._last_s = 0.0
        self._other = CanutilsLogWriter(self._file, channel=channel)

    def on_message_received(self, msg: can.Message) -> None:
        t = msg.timestamp
        if t >= self._last_s:
            self._last_s = t
        else:
            t = self._last_s
        if msg.is_error_frame or msg.is_remote_frame or msg.is_fd:
            self._other.last_timestamp = t
            self._other.on_message_received(msg)
            return
        key = (msg.arbitration_id, msg.is_extended_id)
        prefix = self._prefix.get(key)
        if prefix is None:
            width = 8 if msg.is_extended_id else 3
            prefix = self._prefix[key] = f") {self.channel} {msg.arbitration_id:0{width}X}#"
        self._write(f"({t:f}{prefix}{msg.data.hex().upper()}{' R' if msg.is_rx else ' T'}\n")

    __call__ = on_message_received

    def stop(self) -> None:
        if not self._file.closed:
            self._file.close()


class FrameRecorder(can.Listener):
    """Writes every frame it is given to a candump log and counts them by message type."""

    def __init__(self, path: Path, protocol: CanProtocol, channel: str = "can0") -> None:
        self.path = path
        self._writer = CandumpWriter(path, channel)
        self._names = {protocol.frame_id(t): t.__name__ for t in protocol.message_types}
        self.by_type: Counter[str] = Counter()

    def on_message_received(self, msg: can.Message) -> None:
        self._writer(msg)
        self.by_type["error_frame" if msg.is_error_frame else self._names.get(msg.arbitration_id, "other")] += 1

    __call__ = on_message_received

    def drain(self, bus: can.BusABC, idle_s: float = 0.0) -> None:
        """Record what ``bus`` has received, until it stays quiet for ``idle_s`` [s]."""
        while (msg := bus.recv(idle_s)) is not None:
            self(msg)

    def stop(self) -> None:
        self._writer.stop()
