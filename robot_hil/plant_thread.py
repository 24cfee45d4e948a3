"""The plant FMU's steps on a thread of its own (``native/plant_thread.c``), for the lockstep HIL on two cores.

In the lockstep HIL the drive emulator, the service and the protocol run in this process's
interpreter and the plant in the interpreter the FMU's binary embeds. On one core the two evict
each other's code and data from the caches at every step; with the FMU's set-step-get handed to a
thread on the other core, the host spins for the few microseconds of the step and both keep their
caches (``bench/bench_hil.py`` measures the cycle with and without). The FMI calls are the same,
in the same order, one at a time: results are bit-identical (``tests/robot_hil/test_plant_thread.py``).

The helper is plain C with no Python in it, compiled on first use with the system's C compiler
(``cc``, which the FMU build needs anyway) into a cache keyed by the source's digest
(``$ROBOT_HIL_CACHE``, else ``$XDG_CACHE_HOME/robot-hil``, else ``~/.cache/robot-hil``). It spins
a core while steps keep coming, so it is for a machine with a core to spare: ``robot-hil run``
uses it in lockstep where the process may run on two CPUs or more (``--plant-thread``).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import shutil
import subprocess
import tempfile
from ctypes import POINTER, byref, c_double, c_int, c_size_t, c_uint, c_void_p
from importlib import resources
from pathlib import Path
from typing import Any

from fmpy.fmi1 import FMICallException

SOURCE = "native/plant_thread.c"
CFLAGS = ("-O2", "-std=c11", "-Wall", "-Wextra", "-Werror", "-fPIC", "-shared", "-pthread")
CALL_NAMES = ("fmi2SetReal", "fmi2DoStep", "fmi2GetReal")
"""The FMI calls of one step, in order: the index ``wait`` gets back for a failed one."""


class PlantThreadUnavailable(RuntimeError):
    """The helper cannot be built or loaded here (no C compiler, a compile error, a read-only cache)."""


def cache_dir() -> Path:
    """Where the compiled helper is kept."""
    explicit = os.environ.get("ROBOT_HIL_CACHE")
    if explicit:
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME")
    return (Path(base) if base else Path.home() / ".cache") / "robot-hil"


def cpus_available() -> int:
    """CPUs this process may run on (its affinity, not the machine's count)."""
    return len(os.sched_getaffinity(0))


@functools.cache
def library() -> ctypes.CDLL:
    """The helper, compiled into the cache if it is not there yet. Raises PlantThreadUnavailable."""
    source = resources.files("robot_hil").joinpath(SOURCE).read_bytes()
    digest = hashlib.sha256(source + " ".join(CFLAGS).encode()).hexdigest()[:16]
    try:
        target = cache_dir() / f"plant_thread-{digest}.so"
    except RuntimeError as error:  # no home directory to put the cache in
        raise PlantThreadUnavailable(f"no cache directory for the plant thread's helper: {error}") from None
    if not target.is_file():
        _compile(source, target)
    try:
        lib = ctypes.CDLL(str(target))
    except OSError as error:
        raise PlantThreadUnavailable(f"cannot load {target}: {error}") from None
    lib.plant_thread_start.restype = c_void_p
    lib.plant_thread_start.argtypes = [c_void_p, c_void_p, c_void_p, c_void_p, POINTER(c_uint), POINTER(c_uint), c_size_t]
    lib.plant_thread_post.restype = c_int
    lib.plant_thread_post.argtypes = [c_void_p, c_double, c_double, c_double, c_double]
    lib.plant_thread_wait.restype = c_int
    lib.plant_thread_wait.argtypes = [c_void_p, POINTER(c_double), POINTER(c_int)]
    lib.plant_thread_in_caller.restype = ctypes.c_ulong
    lib.plant_thread_in_caller.argtypes = [c_void_p]
    lib.plant_thread_stop.restype = None
    lib.plant_thread_stop.argtypes = [c_void_p]
    return lib


def _compile(source: bytes, target: Path) -> None:
    """Compile ``source`` to ``target`` atomically (a concurrent build of the same digest is harmless)."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise PlantThreadUnavailable("no C compiler (cc or gcc) to build the plant thread's helper")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
            c_file, so_file = Path(tmp) / "plant_thread.c", Path(tmp) / "plant_thread.so"
            c_file.write_bytes(source)
            done = subprocess.run([cc, *CFLAGS, "-o", str(so_file), str(c_file)], capture_output=True, text=True)
            if done.returncode != 0:
                raise PlantThreadUnavailable(f"{cc} failed on the plant thread's helper: {done.stderr.strip()[-2000:]}")
            os.replace(so_file, target)
    except OSError as error:
        raise PlantThreadUnavailable(f"cannot build the plant thread's helper in {target.parent}: {error}") from None


class PlantThread:
    """One FMU instance's steps on a thread of its own: a step (``post``, then ``wait``) is fmi2SetReal
    of the two torques, fmi2DoStep, fmi2GetReal of the outputs, run there meanwhile (or here, when that
    thread has not taken the step up within 20 us: a loaded machine costs that much a step at most;
    after too many such steps the next thousands run here, and the thread sleeps).

    ``dll`` is the FMU's loaded binary (its ``fmi2SetReal``, ``fmi2DoStep``, ``fmi2GetReal``),
    ``component`` the instance; ``in_vr`` the two torques' value references, ``out_vr`` the outputs'.
    """

    def __init__(self, dll: Any, component: int | None, in_vr: ctypes.Array[c_uint], out_vr: ctypes.Array[c_uint]) -> None:
        lib = library()
        functions = [ctypes.cast(getattr(dll, name), c_void_p).value for name in CALL_NAMES]
        handle = lib.plant_thread_start(*functions, component, in_vr, out_vr, len(out_vr))
        if not handle:
            raise PlantThreadUnavailable("the plant thread did not start (pthread_create failed)")
        self._handle: int | None = handle
        self._post = lib.plant_thread_post
        self._wait = lib.plant_thread_wait
        self._stop = lib.plant_thread_stop
        self._in_caller = lib.plant_thread_in_caller
        self.steps_in_caller = 0
        """Steps run in the caller's thread: taken back (the thread had not taken them up within
        20 us: it slept after a pause, or another process had its core) or while backing off (more
        than a tenth of 256 steps taken back: the next 4,096 run here); known once ``stop`` ran."""
        self._status = c_int()
        self._status_ref = byref(self._status)

    def post(self, tau_right_Nm: float, tau_left_Nm: float, t_s: float, dt_s: float) -> None:
        """Start one step from ``t_s`` by ``dt_s`` under these torques [N.m]; ``wait`` for it (the
        caller may do its own work meanwhile, nothing that calls this FMU). Raises RuntimeError when a
        step is posted already, or the thread is stopped."""
        if self._handle is None:
            raise RuntimeError("the plant thread is stopped")
        if self._post(self._handle, tau_right_Nm, tau_left_Nm, t_s, dt_s) != 0:
            raise RuntimeError("a plant step is posted already: wait for it first")

    def wait(self, out: ctypes.Array[c_double]) -> None:
        """The posted step's end, its outputs into ``out``. Raises fmpy's FMICallException for a call
        whose status is worse than fmi2Warning (``out`` is then unchanged)."""
        if self._handle is None:
            raise RuntimeError("the plant thread is stopped")
        failed = self._wait(self._handle, out, self._status_ref)
        if failed == -2:
            raise RuntimeError("no plant step is posted")
        if failed >= 0:
            raise FMICallException(function=CALL_NAMES[failed], status=self._status.value)

    def stop(self) -> None:
        """End the thread, after a step still posted (idempotent)."""
        if self._handle is not None:
            self.steps_in_caller = int(self._in_caller(self._handle))
            self._stop(self._handle)
            self._handle = None
