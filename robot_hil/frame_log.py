"""The log of every frame on the bus, in candump format, counted by message type.

``CandumpWriter`` writes the format of ``candump -L`` (python-can's ``.log``, ``CanutilsLogWriter``):
``(timestamp) channel id#data R|T``, which ``can.LogReader``, ``canplayer`` and ``cantools decode``
read. Its common case, a classic data frame, is a snapshot kept until a batch is formatted in one
pass (one preformatted prefix per id) and written into a 1 MiB buffer, several times cheaper than
python-can's writer (``bench/bench_hil.py`` measures both); error, remote and FD frames go
through python-can's writer to the same file, in order.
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
BATCH_FRAMES = 256
"""Data frames kept before they are formatted and written in one pass (``CandumpWriter``)."""


class CandumpWriter(can.Listener):
    """Writes frames to a candump -L log. Timestamps never decrease in the file (a frame older than
    the last written gets the last timestamp, as python-can's writer does).

    A data frame is kept as a snapshot (timestamp, id, payload, direction: a sender may reuse its
    message) and written in batches of ``batch_frames``, formatted in one pass: at the batch's end,
    at ``flush_pending`` (the lockstep rig calls it while the plant steps on its own thread, so the
    formatting costs the cycle nothing) and at ``stop``. A write that fails in ``flush_pending`` is
    raised by the next frame (``__call__``) or by ``stop``, so a caller that counts failures (the
    service's ``FrameLog``) still sees it; the frames of that batch are lost with it.
    """

    def __init__(self, path: Path, channel: str = "can0", batch_frames: int = BATCH_FRAMES) -> None:
        self.path = Path(path)
        self.channel = channel
        self._file = open(self.path, "w", buffering=BUFFER_BYTES)  # noqa: SIM115 - closed by stop()
        self._write = self._file.write
        self._prefix: dict[tuple[int, bool], str] = {}
        self._last_s = 0.0
        self._other = CanutilsLogWriter(self._file, channel=channel)
        self._batch_frames = batch_frames
        self._pending: list[tuple[float, int, bool, bytes, bool]] = []
        self._failure: Exception | None = None

    def on_message_received(self, msg: can.Message) -> None:
        if self._failure is not None:
            failure, self._failure = self._failure, None
            raise failure
        if msg.is_error_frame or msg.is_remote_frame or msg.is_fd:
            self._write_pending()  # the file keeps the frames' order
            t = msg.timestamp
            if t >= self._last_s:
                self._last_s = t
            self._other.last_timestamp = self._last_s
            self._other.on_message_received(msg)
            return
        pending = self._pending
        pending.append((msg.timestamp, msg.arbitration_id, msg.is_extended_id, bytes(msg.data), msg.is_rx))
        if len(pending) >= self._batch_frames:
            self._write_pending()

    __call__ = on_message_received

    def flush_pending(self) -> None:
        """Write the frames kept so far; a failure is raised later (see the class docstring)."""
        try:
            self._write_pending()
        except (OSError, ValueError) as error:  # ValueError: a file closed after a failure
            self._failure = error

    def _write_pending(self) -> None:
        pending = self._pending
        if not pending:
            return
        self._pending = []
        prefixes, last_s, lines = self._prefix, self._last_s, []
        for t, arbitration_id, extended, data, rx in pending:
            if t >= last_s:
                last_s = t
            else:
                t = last_s
            prefix = prefixes.get((arbitration_id, extended))
            if prefix is None:
                width = 8 if extended else 3
                prefix = prefixes[arbitration_id, extended] = f") {self.channel} {arbitration_id:0{width}X}#"
            lines.append(f"({t:f}{prefix}{data.hex().upper()}{' R' if rx else ' T'}\n")
        self._last_s = last_s
        self._write("".join(lines))

    def stop(self) -> None:
        """Write what is kept and close the file; raises a failure still pending."""
        if self._file.closed:
            return
        try:
            self._write_pending()
            if self._failure is not None:
                raise self._failure
        finally:
            self._file.close()


class FrameRecorder(can.Listener):
    """Writes every frame it is given to a candump log and counts them by message type."""

    def __init__(self, path: Path, protocol: CanProtocol, channel: str = "can0") -> None:
        self.path = path
        self._writer = CandumpWriter(path, channel)
        self._names = {protocol.frame_id(t): t.__name__ for t in protocol.message_types}
        self._counts: Counter[int | None] = Counter()
        """Frames by arbitration id (None: error frames); named in ``by_type``."""

    def on_message_received(self, msg: can.Message) -> None:
        self._writer(msg)
        self._counts[None if msg.is_error_frame else msg.arbitration_id] += 1

    __call__ = on_message_received

    @property
    def by_type(self) -> Counter[str]:
        """Frames so far by message type ("error_frame", "other": not this protocol's)."""
        names = self._names
        counts: Counter[str] = Counter()
        for key, n in self._counts.items():
            counts["error_frame" if key is None else names.get(key, "other")] += n
        return counts

    def flush_pending(self) -> None:
        """Write the frames kept so far (``CandumpWriter.flush_pending``)."""
        self._writer.flush_pending()

    def drain(self, bus: can.BusABC, idle_s: float = 0.0) -> None:
        """Record what ``bus`` has received, until it stays quiet for ``idle_s`` [s]."""
        while (msg := bus.recv(idle_s)) is not None:
            self(msg)

    def stop(self) -> None:
        self._writer.stop()
