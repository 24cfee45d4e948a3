"""Sweeps on Dask: same rows as one by one in process, failures are rows, nothing lost, resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import tomli_w

from robot_sweep.engine import ROWS_FILE, ResultStore, run_sweep
from robot_sweep.sample import STATUS_ERROR, STATUS_OK, draw_samples, run_sample
from robot_sweep.spec import SpecError, SweepSpec


def test_two_workers_give_the_rows_of_running_each_sample_in_process(
    client: Any, tmp_path: Path, make_spec: Callable[..., SweepSpec], comparable: Callable[[dict[str, Any]], dict[str, Any]]
) -> None:
    spec = make_spec(samples=40)
    rows = run_sweep(spec, tmp_path, client, progress=False)
    expected = [run_sample(spec, s) for s in draw_samples(spec)]
    assert [comparable(r) for r in rows] == [comparable(r) for r in expected]
    assert len({r["worker"] for r in rows}) == 2  # both worker processes took samples
    assert all(r["status"] == STATUS_OK for r in rows)


def test_a_sample_that_raises_is_a_row_with_its_reason(
    client: Any, tmp_path: Path, make_doc: Callable[..., dict[str, Any]]
) -> None:
    doc = make_doc(samples=8, sampling="random")
    # I = 0.5 kg m^2 < m d^2 for every plant: PlantParams refuses it; the other half runs.
    doc["parameters"]["plant.I_kgm2"] = {"distribution": "choice", "values": [5.0, 0.5]}
    spec = SweepSpec.from_dict(doc)
    rows = run_sweep(spec, tmp_path, client, progress=False)
    assert [r["index"] for r in rows] == list(range(8))
    bad = [r for r in rows if r["plant.I_kgm2"] == 0.5]
    good = [r for r in rows if r["plant.I_kgm2"] == 5.0]
    assert bad and good
    for r in bad:
        assert r["status"] == STATUS_ERROR and not r["passed"]
        assert "I_kgm2" in r["reason"] and "ValueError" in r["reason"]
    assert all(r["status"] == STATUS_OK for r in good)


def test_killing_a_worker_mid_sweep_loses_no_sample(client: Any, tmp_path: Path, make_spec: Callable[..., SweepSpec]) -> None:
    spec = make_spec(samples=30)
    pids = list(client.run(os.getpid).values())
    killed: list[int] = []

    def kill_one(row: dict[str, Any]) -> None:
        if not killed:  # the first finished sample: both workers are busy with the next ones
            killed.append(pids[0])
            os.kill(pids[0], signal.SIGKILL)

    rows = run_sweep(spec, tmp_path, client, progress=False, on_row=kill_one)
    assert killed
    assert [r["index"] for r in rows] == list(range(30))
    assert all(r["status"] == STATUS_OK for r in rows)
    lines = (tmp_path / ROWS_FILE).read_text().splitlines()
    assert len(lines) == 30  # each sample stored once
    client.wait_for_workers(2, timeout=60)  # the nanny restarted it, for the next tests


def test_a_results_directory_refuses_another_spec(tmp_path: Path, make_spec: Callable[..., SweepSpec]) -> None:
    ResultStore(tmp_path, make_spec(samples=4)).close()
    with pytest.raises(SpecError) as info:
        ResultStore(tmp_path, make_spec(samples=5))
    assert info.value.field == "--out"


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "robot_sweep.cli", *args]


def _stored(out: Path) -> list[dict[str, Any]]:
    path = out / ROWS_FILE
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


@pytest.mark.slow
def test_an_interrupted_sweep_resumes_without_redoing_finished_samples(
    tmp_path: Path, make_doc: Callable[..., dict[str, Any]]
) -> None:
    doc = make_doc(samples=40)
    doc["scenario"]["duration_s"] = 3.0
    spec_path = tmp_path / "spec.toml"
    spec_path.write_text(tomli_w.dumps(doc))
    out = tmp_path / "out"
    proc = subprocess.Popen(_cli("run", str(spec_path), "--out", str(out), "--workers", "1", "--no-progress"))
    deadline = time.monotonic() + 120
    while len(_stored(out)) < 5 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)  # Ctrl-C
    assert proc.wait(timeout=60) == 130
    first = _stored(out)
    assert 5 <= len(first) < 40
    assert not (out / "results.parquet").exists()

    done = subprocess.run(_cli("run", str(spec_path), "--out", str(out), "--workers", "2", "--no-progress"), timeout=300)
    assert done.returncode == 0
    rows = _stored(out)
    assert sorted(r["index"] for r in rows) == list(range(40))  # every sample exactly once
    assert rows[: len(first)] == first  # the finished ones were not redone
    import pyarrow.parquet as pq

    table = pq.read_table(out / "results.parquet")
    assert table.num_rows == 40 and table.column("index").to_pylist() == list(range(40))


@pytest.mark.slow
def test_the_sweep_runs_on_a_separate_dask_scheduler_and_workers(tmp_path: Path, make_doc: Callable[..., dict[str, Any]]) -> None:
    """`dask scheduler` and `dask worker` as their own processes (the cluster path, not LocalCluster)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    dask = str(Path(sys.executable).with_name("dask"))
    scheduler = subprocess.Popen(
        [dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--dashboard-address", "127.0.0.1:0"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    workers = None
    try:
        workers = subprocess.Popen(
            [dask, "worker", address, "--nworkers", "2", "--nthreads", "1", "--host", "127.0.0.1", "--no-dashboard"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        from distributed import Client

        with Client(address, timeout=60) as c:
            c.wait_for_workers(2, timeout=120)
            worker_pids = set(c.run(os.getpid).values())
        doc = make_doc(samples=12)
        spec_path = tmp_path / "spec.toml"
        spec_path.write_text(tomli_w.dumps(doc))
        out = tmp_path / "out"
        result = subprocess.run(
            _cli("run", str(spec_path), "--out", str(out), "--scheduler", address, "--no-progress"),
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert result.returncode == 0, result.stderr
        assert "12 samples" in result.stdout
        rows = _stored(out)
        assert sorted(r["index"] for r in rows) == list(range(12))
        assert {int(r["worker"].rsplit(":", 1)[1]) for r in rows} <= worker_pids  # run by the cluster's workers
    finally:
        for p in (workers, scheduler):
            if p is not None:
                p.terminate()
                try:
                    p.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    p.kill()
