"""A figure drawn by a helper process that has loaded the plotting stack while the caller worked.

Importing matplotlib and drawing a first figure (its fonts, the mathtext parser, the PNG encoder)
takes a second or more, about as long as 10 s of ``make demo``'s loop. A run's figure needs the
run's data, so it can only be drawn at the end; the loading need not wait. ``PlotProcess`` starts
a Python process that imports matplotlib and the modules named, draws a throwaway figure at once
(at a lower CPU priority), then waits for one job: a function named by module and name, and its
arguments (pickled: small, e.g. decimated arrays). On a machine with a core to spare the loading
then costs the caller nothing (``bench/bench_hil.py``: the HIL run's time outside its loop).

Whatever goes wrong with the helper (it cannot start, dies, or gives up on the job), ``draw``
draws in the caller's process instead, so a figure is never lost to it, and an error of the job
itself shows there as it would without the helper. ``close`` (or leaving the ``with`` block)
ends the helper; a helper whose caller died ends when its input closes.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import os
import pickle
import signal
import subprocess
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

from robot_sim.memory import rss_mb

DONE = b"done "
"""What the helper writes when the job ran, followed by its peak RSS [MB] and a newline."""
JOB_TIMEOUT_S = 300.0
"""Longest wait for the helper's job [s], warm-up included; then it is killed and the caller draws."""
NICE = 10
"""The helper's CPU priority below the caller's (``os.nice``): the caller's work comes first."""
_PACKAGE_ROOT = Path(__file__).resolve().parents[1]


def warm_up() -> None:
    """Load what a first figure loads and renders: matplotlib and its Agg renderer, the fonts and
    their glyphs at the usual sizes, mathtext, log axes, legends, the PNG writer."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 8))
    for ax in fig.subplots(2, 2).flat:
        ax.semilogy([0.0, 50.0, 100.0], [1e-3, 1.0, 10.0], label=r"$\hat d\ \|\eta\|\ \tau_R$ (8)")
        ax.set(xlabel="t [s] x y", ylabel="[m] N", title="Warm-up (as a figure)")
        ax.legend(fontsize=8)
    fig.suptitle("HIL: warm-up, 1000 Hz")
    fig.savefig(io.BytesIO(), format="png", dpi=110)


class PlotProcess:
    """One helper process for one job (see the module docstring).

    ``preload``: modules the helper imports while it warms up (the job's module and what it
    imports). ``enabled`` False: no helper; ``draw`` draws in the caller's process.
    """

    def __init__(self, preload: Sequence[str] = (), enabled: bool = True) -> None:
        self._proc: subprocess.Popen[bytes] | None = None
        if not enabled:
            return
        path = (str(_PACKAGE_ROOT), os.environ.get("PYTHONPATH", ""))  # this code first, then the caller's
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in path if p)}
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", __name__, *preload],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                env=env,
            )
        except OSError:  # no process to be had: the caller draws
            self._proc = None

    @property
    def pid(self) -> int | None:
        """The helper's process id until ``draw`` or ``close`` ends it; None without one."""
        return None if self._proc is None else self._proc.pid

    def draw(self, function: Callable[..., object], *args: object) -> float | None:
        """``function(*args)`` in the helper (``function`` a module-level function, ``args`` picklable),
        waiting for it to end; in this process if the helper is gone or fails. Ends the helper.

        Returns the helper's peak RSS [MB] (its VmHWM, NaN where unknown) when it drew, else None.
        """
        proc, self._proc = self._proc, None
        job = (function.__module__, function.__qualname__, args)
        if proc is not None and (peak_mb := _run_job(proc, pickle.dumps(job, pickle.HIGHEST_PROTOCOL))) is not None:
            return peak_mb
        function(*args)
        return None

    def close(self) -> None:
        """End the helper without a job (idempotent)."""
        proc, self._proc = self._proc, None
        if proc is not None:
            proc.kill()
            proc.communicate()

    def __enter__(self) -> PlotProcess:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


def _run_job(proc: subprocess.Popen[bytes], job: bytes) -> float | None:
    """Hand ``job`` to the helper and wait for it (its DONE, then its exit, at once after it: see
    ``main``); its peak RSS [MB] when it ran, None if it failed or did not finish within
    JOB_TIMEOUT_S (then it is killed)."""
    try:
        out, _ = proc.communicate(job, timeout=JOB_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        return None
    except OSError:  # gone before it read the job
        proc.kill()
        proc.wait()
        return None
    if proc.returncode != 0 or not out.startswith(DONE) or not out.endswith(b"\n"):
        return None
    try:
        return float(out[len(DONE) :])
    except ValueError:
        return None


def main(preload: Sequence[str]) -> int:
    """The helper: warm up, then run the one job read from stdin; write DONE when it ran.

    Ctrl-C reaches the whole foreground process group: the caller ends this process, so it
    ignores SIGINT. A failure (in the warm-up or the job) is not reported here: the caller then
    runs the job itself, where its error shows once, with the caller's traceback.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with contextlib.suppress(OSError):
        os.nice(NICE)
    result, sys.stdout = sys.stdout.buffer, sys.stderr  # what the job prints cannot pass for DONE
    try:
        warm_up()
        for name in preload:
            importlib.import_module(name)
        job = sys.stdin.buffer.read()
        if not job:  # closed without a job
            return 0
        module, qualname, args = pickle.loads(job)  # the caller's own pipe
        function: Any = importlib.import_module(module)
        for part in qualname.split("."):
            function = getattr(function, part)
        function(*args)
    except Exception:  # see the docstring
        return 1
    result.write(DONE + f"{rss_mb(peak=True)}\n".encode())
    result.flush()
    os._exit(0)  # the figure is written: nothing to tear down (matplotlib's is most of a second)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
