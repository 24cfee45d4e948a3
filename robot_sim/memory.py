"""Memory of a process (a rig, the plot process), from Linux's /proc (NaN elsewhere).

The peak is the kernel's VmHWM of the process's own address space: unlike ``getrusage``'s
``ru_maxrss``, which Linux carries across ``execve`` from the process that forked it (a large
parent makes every child look large), it counts only what this program touched.
"""

from __future__ import annotations

import math

KIB_PER_MB = 1e6 / 1024
"""/proc counts kibibytes; MB here are 10^6 bytes (until 2026-12-25 the figures were MiB, 4.9 % lower)."""


def rss_mb(pid: int | None = None, peak: bool = False) -> float:
    """Resident set size [MB, 10^6 bytes] of ``pid`` (this process by default); ``peak``: its high-water mark."""
    key = "VmHWM:" if peak else "VmRSS:"
    try:
        with open(f"/proc/{pid or 'self'}/status") as f:
            for line in f:
                if line.startswith(key):
                    return int(line.split()[1]) / KIB_PER_MB
    except OSError:
        pass
    return math.nan
