"""The run's counters from the drive's rows, read in pieces; the run's summary."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import robot_sim.table
from can_protocol import DriveFault
from robot_hil.cli import main as robot_hil
from robot_hil.drive_emulator import TRACE_COLUMNS, DriveTrace
from robot_hil.report import METRICS_FILE, drive_counts, summary
from robot_sim.table import ArrayTable


def trace(latency_s: np.ndarray, flags: np.ndarray) -> DriveTrace:
    rows = np.zeros((latency_s.size, len(TRACE_COLUMNS)))
    rows[:, TRACE_COLUMNS.index("latency_s")] = latency_s
    rows[:, TRACE_COLUMNS.index("fault_flags")] = flags
    empty: Counter[str] = Counter()
    return DriveTrace(ArrayTable(TRACE_COLUMNS, rows), empty, empty, empty, empty, 1.0, 0)


def test_latency_quantiles_to_about_one_percent_and_flag_counts(monkeypatch) -> None:
    monkeypatch.setattr(robot_sim.table, "CHUNK_ROWS", 1000)
    rng = np.random.default_rng(4)
    latency = rng.lognormal(np.log(60e-6), 0.5, 20_000)
    latency[::10] = np.nan  # cycles without an answer
    flags = np.where(np.arange(latency.size) % 7 == 0, DriveFault.CMD_TIMEOUT, 0) | np.where(
        np.arange(latency.size) % 5 == 0, DriveFault.TORQUE_LIMITED, 0
    )
    counts = drive_counts(trace(latency, flags))
    answered = latency[np.isfinite(latency)]
    assert counts["loop_latency_us"]["answered_cycles"] == answered.size
    for q, key in ((50, "p50"), (99, "p99")):
        assert counts["loop_latency_us"][key] == pytest.approx(np.percentile(answered, q) * 1e6, rel=0.015)
    assert counts["watchdog_cycles"] == int(np.count_nonzero(flags & DriveFault.CMD_TIMEOUT))
    assert counts["torque_limited_cycles"] == int(np.count_nonzero(flags & DriveFault.TORQUE_LIMITED))


def test_no_answer_no_quantile() -> None:
    counts = drive_counts(trace(np.full(10, np.nan), np.zeros(10)))
    assert counts["loop_latency_us"] == {"p50": None, "p99": None, "answered_cycles": 0}


@pytest.fixture(scope="module")
def run_metrics(fmu_path: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Path]:
    out = tmp_path_factory.mktemp("summary")
    argv = ["run", "--duration-s", "0.05", "--no-plots", "--no-progress", "--fmu", str(fmu_path), "--out", str(out)]
    assert robot_hil(argv) == 0
    return json.loads((out / METRICS_FILE).read_text()), out


@pytest.mark.parametrize(("mismatch_Nm", "warned"), [(None, False), (0.0, False), (0.2908, True)])
def test_the_summary_warns_when_the_replay_is_not_the_services_computation(
    run_metrics: tuple[dict[str, Any], Path], mismatch_Nm: float | None, warned: bool
) -> None:
    """Two processes: the controller's trace is a replay of the logged frames; where its torques are
    not the logged ones (a service that stopped for a reason the log does not show), the summary says so."""
    metrics, out = run_metrics
    if mismatch_Nm is not None:
        metrics = {**metrics, "replay_max_torque_mismatch_Nm": mismatch_Nm}
    text = summary(metrics, out, plots=False)
    assert ("WARNING: the replay's torque frames differ from the service's by up to 0.2908 N.m" in text) is warned
