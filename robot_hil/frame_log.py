"""The log of every frame on the bus, in candump format, counted by message type."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import can

from can_protocol import CanProtocol

FRAME_LOG = "frames.log"
"""Its file name in a run's output directory."""


class FrameRecorder(can.Listener):
    """Writes every frame it is given to a candump log and counts them by message type."""

    def __init__(self, path: Path, protocol: CanProtocol) -> None:
        self.path = path
        self._writer = can.Logger(str(path))
        self._names = {protocol.frame_id(t): t.__name__ for t in protocol.message_types}
        self.by_type: Counter[str] = Counter()

    def on_message_received(self, msg: can.Message) -> None:
        self._writer(msg)
        self.by_type["error_frame" if msg.is_error_frame else self._names.get(msg.arbitration_id, "other")] += 1

    def drain(self, bus: can.BusABC, idle_s: float = 0.0) -> None:
        """Record what ``bus`` has received, until it stays quiet for ``idle_s`` [s]."""
        while (msg := bus.recv(idle_s)) is not None:
            self(msg)

    def stop(self) -> None:
        self._writer.stop()
