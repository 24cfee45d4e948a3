"""The frame log as the loop sees it: control outlives its log.

``FrameLog`` wraps a python-can writer (``can.Logger``, or ``can.SizedRotatingLogger`` when the
log rotates by size). A failed write (full disk, I/O error, the file gone) is counted and
reported, never raised into the loop: with ``on_failure = "continue"`` control goes on and the
log keeps trying (writes succeed again once there is room); with ``"stop"`` the loop latches a
stop with reason FRAME_LOG. The writer's buffer is flushed every ``flush_interval_s`` of the
loop's clock (0: after every frame), which bounds what a SIGKILL loses to that interval (plus what
the kernel has not written back: a crash of the machine is not covered).
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import can

from controller_service.service.logs import log_event

OnFailure = Literal["continue", "stop"]
WRITE_ERRORS = (OSError, ValueError, struct.error)
"""What a python-can writer raises for a write it cannot do: I/O errors, a file closed after a
failure (ValueError), a frame its format cannot hold (the BLF writer's struct.error)."""
REPORT_EVERY = 1000
"""After the first failure, one log line per this many further failures."""


def _file_of(writer: Any) -> Any:
    """The open file object a python-can writer (or the rotating logger's current writer) writes to."""
    inner = getattr(writer, "writer", writer)  # SizedRotatingLogger keeps the current one in .writer
    return getattr(inner, "file", None)


class FrameLog:
    """Counts and reports the failures of ``writer``; flushes it every ``flush_interval_s``."""

    def __init__(
        self,
        writer: Callable[[can.Message], object],
        flush_interval_s: float,
        on_failure: OnFailure,
        log: logging.Logger,
        on_stop: Callable[[str], None] | None = None,
    ) -> None:
        self.writer = writer
        self.flush_interval_s = flush_interval_s
        self.on_failure = on_failure
        self.log = log
        self.on_stop = on_stop
        self.failures = 0
        self.written = 0
        self.last_error: str | None = None
        self._next_flush_s = -float("inf")

    def __call__(self, msg: can.Message) -> None:
        try:
            self.writer(msg)
        except WRITE_ERRORS as error:
            self._failed(error)
        else:
            self.written += 1
            if not self.flush_interval_s:
                self._flush()

    @property
    def flush_deadline_s(self) -> float:
        """When ``flush`` is due next on the loop's clock (inf with a zero interval: every frame is flushed as written)."""
        return self._next_flush_s if self.flush_interval_s else float("inf")

    def flush(self, now_s: float) -> None:
        """Write the buffered frames out when the flush interval has passed (``now_s``: the loop's clock)."""
        if now_s < self._next_flush_s or not self.flush_interval_s:
            return
        self._next_flush_s = now_s + self.flush_interval_s
        self._flush()

    def _flush(self) -> None:
        file = _file_of(self.writer)
        if file is None:
            return
        try:
            file.flush()
        except WRITE_ERRORS as error:
            self._failed(error)

    def _failed(self, error: Exception) -> None:
        self.failures += 1
        self.last_error = f"{type(error).__name__}: {error}"
        if self.failures == 1 or self.failures % REPORT_EVERY == 0:
            log_event(self.log, "frame_log_failed", logging.ERROR, failures=self.failures, error=self.last_error)
        if self.on_failure == "stop" and self.on_stop is not None:
            self.on_stop(self.last_error)

    def stop(self) -> None:
        """Close the writer (if it can be closed); a failure here is reported like any other."""
        stop = getattr(self.writer, "stop", None)
        if stop is None:
            return
        try:
            stop()
        except WRITE_ERRORS as error:
            self._failed(error)


def open_writer(path: str, max_bytes: int, channel: str | None = None) -> can.Listener:
    """python-can's writer for ``path`` (by suffix); rotating by size when ``max_bytes`` > 0. In a
    candump ``.log`` every line names ``channel`` (the bus's interface, e.g. can0) but where a frame
    says its own; python-can's writer would name the frames that do not say (the sent ones) vcan0."""
    kwargs: dict[str, Any] = {"channel": channel} if channel is not None and Path(path).suffix == ".log" else {}
    if max_bytes > 0:
        return can.SizedRotatingLogger(path, max_bytes=max_bytes, **kwargs)
    return can.Logger(path, **kwargs)
