"""Shared fixtures: the built plant FMU, `cantools decode` of a frame log; default signal dispositions
for the processes the tests start."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def fmu_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The FMU built by `make fmu` (build/RobotPlant.fmu), or a fresh build when it is missing or
    older than any source in fmu_plant/ (so a bare `pytest` never tests a stale FMU)."""
    built = REPO / "build" / "RobotPlant.fmu"
    sources = [p for p in (REPO / "fmu_plant").rglob("*") if p.suffix in (".py", ".c", ".h")]
    if built.exists() and all(src.stat().st_mtime <= built.stat().st_mtime for src in sources):
        return built
    from fmu_plant.build import build_fmu

    return build_fmu(tmp_path_factory.mktemp("fmu"))


CantoolsDecode = Callable[[Path, object], list[str]]


@pytest.fixture(scope="session")
def cantools_decode() -> CantoolsDecode:
    """``decode(log, dbc)``: the lines ``python -m cantools decode --single-line DBC < LOG`` prints for a
    candump log (the check an integrator runs on a frame log: a format cantools reads, a DBC it decodes)."""

    def decode(log: Path, dbc: object) -> list[str]:
        with Path(log).open() as stdin:
            done = subprocess.run(
                [sys.executable, "-m", "cantools", "decode", "--single-line", str(dbc)],
                stdin=stdin,
                capture_output=True,
                text=True,
                check=True,
                timeout=600,
            )
        return done.stdout.splitlines()

    return decode


def _register_hypothesis_profiles() -> None:
    """CI runs the property tests derandomized (reproducible); elsewhere they explore new examples.
    No per-example deadline anywhere: that is a timed assertion, and the machines are shared
    (a first call that builds a table took 335 ms at load 18)."""
    import os

    from hypothesis import settings

    settings.register_profile("shared-machine", deadline=None)
    settings.register_profile("ci", derandomize=True, print_blob=True, deadline=None)
    settings.load_profile("ci" if os.environ.get("CI") else "shared-machine")


_register_hypothesis_profiles()


def _restore_default_signals() -> None:
    """SIGHUP, SIGINT and SIGQUIT back to their defaults in this process, so that the services and
    CLIs the tests start (and signal) inherit them: a suite started under ``nohup`` or as a
    background job of a non-interactive shell inherits them ignored, and a process keeps an ignored
    signal ignored across exec (the service rightly leaves it so: ``nohup controller-service`` is
    meant to survive a hang-up)."""
    import signal

    defaults = {signal.SIGINT: signal.default_int_handler, signal.SIGHUP: signal.SIG_DFL, signal.SIGQUIT: signal.SIG_DFL}
    for signum, handler in defaults.items():
        if signal.getsignal(signum) == signal.SIG_IGN:
            signal.signal(signum, handler)


_restore_default_signals()
