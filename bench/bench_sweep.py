"""``robot-sweep`` throughput: samples/s with 1 and 2 Dask workers (in-process and FMU backends),
the scaling ratio, and Dask's per-sample overhead against calling the simulation directly, one run.

Each sample is the paper circle for 2 s at 1 kHz (examples/sweep-small.toml's plants). Each figure
is the median of ``ROUNDS`` sweeps into fresh directories on an already started, warmed-up cluster
(cluster start-up is not in the rate); the direct figure runs ``run_sample`` in this process.
"""

from __future__ import annotations

import statistics
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

from bench.common import Row

REPO = Path(__file__).resolve().parents[1]
ROUNDS = 3
SAMPLES = {"inprocess": 48, "fmu": 16}
TARGET_SCALING = 1.7


def _spec(backend: str, fmu: Path) -> Any:
    from robot_sweep.spec import SweepSpec

    doc = tomllib.loads((REPO / "examples" / "sweep-small.toml").read_text())
    doc["sweep"].update(samples=SAMPLES[backend], backend=backend, fmu=str(fmu))
    doc["scenario"]["duration_s"] = 2.0
    return SweepSpec.from_dict(doc)


def _sweep_rate(spec: Any, client: Any, tmp: Path) -> float:
    from robot_sweep.engine import run_sweep

    rates = []
    for i in range(ROUNDS):
        t0 = time.perf_counter()
        rows = run_sweep(spec, tmp / f"{spec.backend}-{len(client.nthreads())}-{i}", client, progress=False)
        rates.append(len(rows) / (time.perf_counter() - t0))
    return statistics.median(rates)


def _direct_rate(spec: Any) -> float:
    from robot_sweep.sample import draw_samples, run_sample

    samples = draw_samples(spec)
    run_sample(spec, samples[0])  # warm-up (imports, the FMU instance)
    rates = []
    for _ in range(ROUNDS):
        t0 = time.perf_counter()
        for s in samples:
            run_sample(spec, s)
        rates.append(len(samples) / (time.perf_counter() - t0))
    return statistics.median(rates)


def run() -> list[Row]:
    from robot_sweep.engine import dask_client, run_sweep

    fmu = REPO / "build" / "RobotPlant.fmu"
    backends = ["inprocess", "fmu"] if fmu.exists() else ["inprocess"]
    rows: list[Row] = []
    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp_name:
        tmp = Path(tmp_name)
        specs = {b: _spec(b, fmu) for b in backends}
        rates: dict[tuple[str, int], float] = {}
        direct = {b: _direct_rate(specs[b]) for b in backends}
        for workers in (1, 2):
            with dask_client(workers=workers) as client:
                for b in backends:
                    run_sweep(specs[b], tmp / f"warm-{b}-{workers}", client, progress=False)  # imports, FMU instances
                    rates[(b, workers)] = _sweep_rate(specs[b], client, tmp)
        for b in backends:
            one, two = rates[(b, 1)], rates[(b, 2)]
            label = "in-process plant" if b == "inprocess" else "plant FMU via fmpy"
            rows.append(
                Row(f"sweep samples/s, {label}, direct (no dask)", direct[b], "samples/s", note="2 s of paper circle at 1 kHz")
            )
            rows.append(Row(f"sweep samples/s, {label}, 1 dask worker", one, "samples/s"))
            rows.append(Row(f"sweep samples/s, {label}, 2 dask workers", two, "samples/s"))
            rows.append(
                Row(
                    f"sweep scaling 2 vs 1 workers, {label}",
                    two / one,
                    "x",
                    target=f">= {TARGET_SCALING}",
                    ok=two / one >= TARGET_SCALING,
                    note="same run; 2-core machine shared with other jobs",
                )
            )
            overhead_s = 1.0 / one - 1.0 / direct[b]
            rows.append(
                Row(
                    f"dask per-sample overhead, {label} (1 worker vs direct)",
                    overhead_s * 1e3,
                    "ms",
                    note=f"{100 * overhead_s * direct[b]:.1f} % of a sample; includes storing the row",
                )
            )
    return rows
