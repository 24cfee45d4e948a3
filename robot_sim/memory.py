"""Memory of a process (a rig, the plot process), from Linux's /proc (NaN elsewhere).

The peak is the kernel's VmHWM of the process's own address space: unlike ``getrusage``'s
``ru_maxrss``, which Linux carries across ``execve`` from the process that forked it (a large
parent makes every child look large), it counts only what this program touched.
"""

from __future__ import annotations

import math


def rss_mb(pid: int | None = None, peak: bool = False) -> float:
    """Resident set size [MB] of ``pid`` (this process by default); ``peak``: its high-water mark."""
    key = "VmHWM:" if peak else "VmRSS:"
    try:
        with open(f"/proc/{pid or 'self'}/status") as f:
            for line in f:
                if line.startswith(key):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return math.nan
