"""Logging for the service: human-readable lines by default, JSON lines with ``--log-format json``.

Events carry structured fields: ``log_event(logger, "status", state="RUNNING", ...)``. The human
format renders them as ``key=value`` after the event name; the JSON format emits one object per
line with ``ts`` (UNIX seconds), ``level``, ``logger``, ``event`` and the fields.
"""

from __future__ import annotations

import json
import logging
import math
import sys
from typing import Any, Literal, TextIO

LogFormat = Literal["human", "json"]
LOGGER_NAME = "controller_service"


def _fields(record: logging.LogRecord) -> dict[str, Any]:
    return getattr(record, "fields", {})


def _human_value(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, dict):
        return "{" + ",".join(f"{k}:{_human_value(v)}" for k, v in value.items()) + "}"
    return str(value)


class HumanFormatter(logging.Formatter):
    """``2024-01-01 12:00:00,000 INFO status state=RUNNING rate_hz=1000 ...``"""

    def __init__(self) -> None:
        super().__init__("%(asctime)s %(levelname)s %(message)s")

    def format(self, record: logging.LogRecord) -> str:
        line = super().format(record)
        fields = _fields(record)
        if fields:
            line += " " + " ".join(f"{k}={_human_value(v)}" for k, v in fields.items())
        return line


class JsonFormatter(logging.Formatter):
    """One JSON object per line; non-finite floats become null so every line is valid JSON."""

    def format(self, record: logging.LogRecord) -> str:
        obj: dict[str, Any] = {
            "ts": round(record.created, 6),
            "level": record.levelname,
            "logger": record.name,
            "event": record.getMessage(),
        }
        obj.update(_fields(record))
        if record.exc_info:
            obj["exc"] = self.formatException(record.exc_info)
        return json.dumps(_finite(obj), separators=(",", ":"))


def _finite(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    return value


def configure_logging(fmt: LogFormat, level: str = "INFO", stream: TextIO | None = None) -> logging.Logger:
    """Install one handler on the service's logger and return it."""
    logger = logging.getLogger(LOGGER_NAME)
    logger.handlers.clear()
    handler = logging.StreamHandler(stream if stream is not None else sys.stderr)
    handler.setFormatter(JsonFormatter() if fmt == "json" else HumanFormatter())
    logger.addHandler(handler)
    logger.setLevel(level.upper())
    logger.propagate = False
    return logger


def log_event(logger: logging.Logger, event: str, level: int = logging.INFO, **fields: Any) -> None:
    """Log ``event`` with structured ``fields``."""
    if logger.isEnabledFor(level):
        logger.log(level, event, extra={"fields": fields})
