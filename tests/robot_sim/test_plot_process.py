"""The plot process: a job runs in the helper, and in the caller whenever the helper cannot run it."""

from __future__ import annotations

import os
import sys
import textwrap
from pathlib import Path

import pytest

import robot_sim.plot_process
from robot_sim.plot_process import PlotProcess

JOBS = '''
import os, sys, time
from pathlib import Path

def record_pid(path):
    Path(path).write_text(str(os.getpid()))

def record_pid_in(path, pid):
    """Runs to the end only in process ``pid``; any other process dies in it."""
    if os.getpid() != pid:
        os._exit(3)
    record_pid(path)

def slow_elsewhere(path, pid):
    if os.getpid() != pid:
        time.sleep(60)
    record_pid(path)

def refuse(path):
    print("not DONE")
    raise ValueError(f"no figure for {path}")
'''


@pytest.fixture
def jobs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """A module of jobs, importable here and in the helper (PYTHONPATH)."""
    (tmp_path / "plot_jobs.py").write_text(textwrap.dedent(JOBS))
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    monkeypatch.syspath_prepend(str(tmp_path))
    import plot_jobs

    yield plot_jobs
    sys.modules.pop("plot_jobs", None)


def ran_in(path: Path) -> int:
    return int(path.read_text())


def assert_reaped(pid: int) -> None:
    """The helper ``pid`` has ended and was waited for (not left behind)."""
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


def test_a_job_runs_in_the_helper_which_then_ends(jobs, tmp_path: Path) -> None:
    out = tmp_path / "pid"
    plotter = PlotProcess(preload=("plot_jobs",))
    helper = plotter.pid
    assert helper is not None and helper != os.getpid()
    peak_mb = plotter.draw(jobs.record_pid, str(out))
    assert ran_in(out) == helper
    assert peak_mb is not None and 10.0 < peak_mb < 1000.0  # its own VmHWM: an interpreter with matplotlib
    assert plotter.pid is None
    assert_reaped(helper)


@pytest.mark.parametrize("job", ["record_pid_in", "slow_elsewhere"])
def test_a_helper_that_dies_or_hangs_in_the_job_leaves_it_to_the_caller(jobs, tmp_path: Path, monkeypatch, job: str) -> None:
    monkeypatch.setattr(robot_sim.plot_process, "JOB_TIMEOUT_S", 3.0)
    out = tmp_path / "pid"
    plotter = PlotProcess()
    helper = plotter.pid
    assert helper is not None
    assert plotter.draw(getattr(jobs, job), str(out), os.getpid()) is None  # drawn here
    assert ran_in(out) == os.getpid()
    assert_reaped(helper)


def test_an_error_of_the_job_raises_in_the_caller_once(jobs, tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    with PlotProcess() as plotter, pytest.raises(ValueError, match="no figure for"):
        plotter.draw(jobs.refuse, str(tmp_path / "x.png"))
    assert "Traceback" not in capfd.readouterr().err  # the helper stays quiet: the caller shows it


@pytest.mark.parametrize("how", ["disabled", "cannot start"])
def test_without_a_helper_the_caller_runs_the_job(jobs, tmp_path: Path, monkeypatch, how: str) -> None:
    if how == "cannot start":
        monkeypatch.setattr(sys, "executable", str(tmp_path / "no-such-python"))
    plotter = PlotProcess(enabled=how != "disabled")
    assert plotter.pid is None
    assert plotter.draw(jobs.record_pid, str(tmp_path / "pid")) is None
    assert ran_in(tmp_path / "pid") == os.getpid()


def test_closing_without_a_job_ends_the_helper(jobs) -> None:
    with PlotProcess() as plotter:
        helper = plotter.pid
        assert helper is not None
    assert plotter.pid is None
    assert_reaped(helper)
    plotter.close()  # idempotent
