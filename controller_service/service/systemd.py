"""The service's side of systemd's notification protocol, standard library only.

``sd_notify(3)``: state lines (``READY=1``, ``STOPPING=1``, ``WATCHDOG=1``) as datagrams to the
AF_UNIX socket in ``$NOTIFY_SOCKET`` (a path, or an abstract name written with a leading ``@``).
``sd_watchdog_enabled(3)``: with ``WatchdogSec=`` in the unit, systemd sets ``$WATCHDOG_USEC`` (and
``$WATCHDOG_PID``, the process meant); a service that sends no ``WATCHDOG=1`` within that time once
it is ready is killed (``WatchdogSignal``, then SIGKILL) and, with ``Restart=on-failure``,
restarted. The service sends it from its loop's timers (``ControlLoop(keepalive=...)``) at half the
interval, as sd_watchdog_enabled(3) advises, so a loop that stops turning (a call that never
returns) stops the pings. Sends never block (a datagram queue to PID 1 that is full drops the line,
logged at debug level: the loop must not wait on systemd). Outside systemd every call is a no-op.
"""

from __future__ import annotations

import logging
import math
import os
import socket
from collections.abc import Mapping
from dataclasses import dataclass

log = logging.getLogger(__name__)

MIN_KEEPALIVE_INTERVAL_S = 1e-3
"""The shortest interval between two ``WATCHDOG=1`` [s]: one control period at 1 kHz (a watchdog
time below 2 ms cannot be kept by any ping rate; it is not a reason to ping on every turn)."""
MAX_USEC_DIGITS = 19
"""``$WATCHDOG_USEC`` is a 64-bit count of microseconds: at most 19 decimal digits."""


@dataclass(frozen=True)
class Notifier:
    """Where the state lines go (``address`` None: not started by systemd) and how often the
    watchdog wants one (``watchdog_s``, inf: no watchdog)."""

    address: str | None = None
    watchdog_s: float = math.inf

    @classmethod
    def from_environment(cls, environ: Mapping[str, str] = os.environ, pid: int | None = None) -> Notifier:
        """The notifier systemd's variables describe for process ``pid`` (this one by default). A
        watchdog meant for another process (``$WATCHDOG_PID``) or malformed is no watchdog."""
        address = environ.get("NOTIFY_SOCKET") or None
        usec = _count(environ.get("WATCHDOG_USEC", ""))
        meant_for = environ.get("WATCHDOG_PID", "")
        for_us = not meant_for or _count(meant_for) == (os.getpid() if pid is None else pid)
        if address is None or not usec or not for_us:  # usec None (malformed) or 0: no watchdog
            return cls(address)
        return cls(address, usec / 1e6)

    @property
    def watched(self) -> bool:
        """systemd's watchdog is armed for this process: ``keepalive`` must come every ``keepalive_interval_s``."""
        return self.watchdog_s < math.inf

    @property
    def keepalive_interval_s(self) -> float:
        """How often to send ``WATCHDOG=1`` [s]: half the watchdog's time, at least
        ``MIN_KEEPALIVE_INTERVAL_S`` (inf: never)."""
        return max(self.watchdog_s / 2.0, MIN_KEEPALIVE_INTERVAL_S)

    def notify(self, state: str) -> None:
        """Send ``state`` (e.g. ``"READY=1"``); a failure is logged at debug level, never raised:
        the service controls the robot whether or not systemd hears it."""
        if self.address is None:
            return
        address = "\0" + self.address[1:] if self.address.startswith("@") else self.address
        try:
            with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
                sock.setblocking(False)
                sock.connect(address)
                sock.sendall(state.encode())
        except OSError as error:
            log.debug("sd_notify %s failed: %s", state, error)

    def keepalive(self) -> None:
        """Tell the watchdog the loop is turning."""
        self.notify("WATCHDOG=1")


def _count(text: str) -> int | None:
    """A non-negative decimal count as systemd writes it (ASCII digits only), else None."""
    if not (0 < len(text) <= MAX_USEC_DIGITS and text.isascii() and text.isdigit()):
        return None
    return int(text)
