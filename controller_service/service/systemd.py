"""The service's side of systemd's notification protocol, standard library only.

``sd_notify(3)``: state lines (``READY=1``, ``STOPPING=1``, ``WATCHDOG=1``) as datagrams to the
AF_UNIX socket in ``$NOTIFY_SOCKET`` (a path, or an abstract name written with a leading ``@``).
``sd_watchdog_enabled(3)``: with ``WatchdogSec=`` in the unit, systemd sets ``$WATCHDOG_USEC`` (and
``$WATCHDOG_PID``, the process meant); a service that sends no ``WATCHDOG=1`` within that time once
it is ready is killed (``WatchdogSignal``, then SIGKILL) and, with ``Restart=on-failure``,
restarted. The service sends it from its loop's timers (``ControlLoop(keepalive=...)``) at half the
interval, as sd_watchdog_enabled(3) advises, so a loop that stops turning (a call that never
returns) stops the pings. Outside systemd every call is a no-op.
"""

from __future__ import annotations

import logging
import math
import os
import socket
from collections.abc import Mapping
from dataclasses import dataclass

log = logging.getLogger(__name__)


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
        usec, meant_for = environ.get("WATCHDOG_USEC", ""), environ.get("WATCHDOG_PID", "")
        for_us = not meant_for or (meant_for.isdigit() and int(meant_for) == (os.getpid() if pid is None else pid))
        watched = address is not None and usec.isdigit() and int(usec) > 0 and for_us
        return cls(address, int(usec) / 1e6 if watched else math.inf)

    @property
    def keepalive_interval_s(self) -> float:
        """How often to send ``WATCHDOG=1`` [s]: half the watchdog's time (inf: never)."""
        return self.watchdog_s / 2.0

    def notify(self, state: str) -> None:
        """Send ``state`` (e.g. ``"READY=1"``); a failure is logged at debug level, never raised:
        the service controls the robot whether or not systemd hears it."""
        if self.address is None:
            return
        address = "\0" + self.address[1:] if self.address.startswith("@") else self.address
        try:
            with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
                sock.connect(address)
                sock.sendall(state.encode())
        except OSError as error:
            log.debug("sd_notify %s failed: %s", state, error)

    def keepalive(self) -> None:
        """Tell the watchdog the loop is turning."""
        self.notify("WATCHDOG=1")
